//! Random numbers and weight initialisation: hand-written Box–Muller normals and orthogonal
//! matrices (Gram–Schmidt of a Gaussian matrix).

use ndarray::Array2;
use rand::RngCore;

use crate::Float;

/// Uniform `f64` in [0, 1) from the top 53 bits of one `next_u64` (portable: depends only on
/// the generator's `u64` stream, not on `rand`'s distribution code).
#[inline]
pub fn uniform01<R: RngCore + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Two independent standard normals by the Box–Muller transform, consuming two `u64` from
/// `rng`: with u₁ ∈ (0, 1] and u₂ ∈ [0, 1) uniform, r = √(−2 ln u₁), θ = 2πu₂, the pair is
/// (r cos θ, r sin θ).
#[inline]
pub fn standard_normal_pair<R: RngCore + ?Sized>(rng: &mut R) -> (f64, f64) {
    let u1 = 1.0 - uniform01(rng);
    let u2 = uniform01(rng);
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (core::f64::consts::TAU * u2).sin_cos();
    (r * c, r * s)
}

/// Fills `out` with independent standard normals (Box–Muller pairs in order; for odd lengths
/// the second value of the last pair is discarded). Allocates nothing.
pub fn fill_standard_normal<F: Float, R: RngCore + ?Sized>(rng: &mut R, out: &mut [F]) {
    let mut chunks = out.chunks_exact_mut(2);
    for pair in &mut chunks {
        let (a, b) = standard_normal_pair(rng);
        pair[0] = F::from_f64(a);
        pair[1] = F::from_f64(b);
    }
    if let [last] = chunks.into_remainder() {
        *last = F::from_f64(standard_normal_pair(rng).0);
    }
}

/// A `rows × cols` matrix with orthonormal columns (if `rows ≥ cols`) or orthonormal rows
/// (if `rows < cols`), times `gain` — the "orthogonal" initialisation of Saxe et al. used by
/// PyTorch's `nn.init.orthogonal_`, SB3 and CleanRL.
///
/// A Gaussian matrix of shape max(rows, cols) × min(rows, cols) is drawn (row-major, with
/// [`fill_standard_normal`]) and its columns are orthonormalised by modified Gram–Schmidt
/// with one re-orthogonalisation pass; this equals the Q factor of a QR decomposition with
/// the signs fixed so that diag(R) > 0 (which makes the result Haar-distributed). The tall
/// result is transposed when `rows < cols`. Computed in `f64`.
///
/// # Panics
/// If `rows` or `cols` is zero.
pub fn orthogonal<R: RngCore + ?Sized>(
    rows: usize,
    cols: usize,
    gain: f64,
    rng: &mut R,
) -> Array2<f64> {
    assert!(
        rows > 0 && cols > 0,
        "orthogonal: empty shape {rows}×{cols}"
    );
    let (tall, short) = (rows.max(cols), rows.min(cols));
    let mut g = vec![0.0f64; tall * short];
    fill_standard_normal(rng, &mut g);
    // Columns of the tall × short Gaussian matrix, each stored contiguously.
    let mut q: Vec<Vec<f64>> = (0..short)
        .map(|j| (0..tall).map(|i| g[i * short + j]).collect())
        .collect();
    for j in 0..short {
        loop {
            for _pass in 0..2 {
                for k in 0..j {
                    let (done, rest) = q.split_at_mut(j);
                    let dot: f64 = done[k].iter().zip(&rest[0]).map(|(a, b)| a * b).sum();
                    for (x, qk) in rest[0].iter_mut().zip(&done[k]) {
                        *x -= dot * qk;
                    }
                }
            }
            let norm = q[j].iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 1e-10 {
                for x in &mut q[j] {
                    *x /= norm;
                }
                break;
            }
            // Numerically dependent column (probability ~0): draw a fresh one.
            fill_standard_normal(rng, &mut q[j]);
        }
    }
    Array2::from_shape_fn((rows, cols), |(i, j)| {
        let v = if rows >= cols { q[j][i] } else { q[i][j] };
        gain * v
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn normals_have_unit_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut x = vec![0.0f64; 200_001];
        fill_standard_normal(&mut rng, &mut x);
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let kurt = x.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / n / (var * var);
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        assert!(x.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn uniform_in_unit_interval() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let u = uniform01(&mut rng);
            assert!((0.0..1.0).contains(&u));
        }
    }
}
