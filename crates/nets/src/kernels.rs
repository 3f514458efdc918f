//! The inner loops of the layers: element-wise passes, the matrix products with a narrow side
//! (the 64 → 4 policy head, the 64 → 1 critic heads) and their helpers.
//!
//! Everything here runs inside [`vectorized`], which compiles the loop for the widest
//! instruction set the CPU offers (AVX2 + FMA where present, chosen at run time by `pulp`;
//! the workspace forbids `unsafe`, so we cannot dispatch by hand). The *results* do not depend
//! on that choice: every loop fixes its evaluation order in the source (explicit accumulator
//! lanes for reductions) and Rust never contracts `a * b + c` into a fused multiply-add, so
//! only the speed depends on the CPU.
//!
//! The wide products (64 × 64 and 30 × 64 weights) stay with `matrixmultiply` through
//! `ndarray::linalg::general_mat_mul`: measured at these shapes (64-row minibatch, one core)
//! it beats the `gemm` crate 0.19 (about 51 against 44 GFLOP/s over one network's products;
//! `gemm` cannot be called without `unsafe`, so that comparison lives outside the repository),
//! while for a product with 1 or 4 output
//! columns its 8 × 8 micro-kernel pads the narrow side and spends most of its time packing;
//! the loops below are 2–10× faster there.

use crate::Float;

/// Output widths up to which a layer uses the narrow kernels below instead of `matrixmultiply`.
pub(crate) const NARROW: usize = 8;

/// Runs `f` compiled for the best instruction set of this CPU (see the module docs).
#[inline(always)]
pub(crate) fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// Dot product with eight accumulator lanes (lane `l` sums the elements `l, l + 8, …`), the
/// lanes then added as ((0+4)+(2+6)) + ((1+5)+(3+7)). A fixed order: the result does not
/// depend on the vector width.
#[inline(always)]
pub(crate) fn dot<F: Float>(x: &[F], y: &[F]) -> F {
    debug_assert_eq!(x.len(), y.len());
    let mut acc = [F::ZERO; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    for (l, (&a, &b)) in xr.iter().zip(yr).enumerate() {
        acc[l] += a * b;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// Sum of squares in `f64` with eight lanes (same lane order as [`dot`]).
#[inline(always)]
pub(crate) fn sum_sq_f64<F: Float>(x: &[F]) -> f64 {
    let mut acc = [0.0f64; 8];
    let xc = x.chunks_exact(8);
    let xr = xc.remainder();
    for a in xc {
        for l in 0..8 {
            let v = a[l].to_f64();
            acc[l] += v * v;
        }
    }
    for (l, &a) in xr.iter().enumerate() {
        let v = a.to_f64();
        acc[l] += v * v;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// `wt` (`n × k`) = transpose of `w` (`k × n`, row-major).
#[inline(always)]
pub(crate) fn transpose_into<F: Float>(w: &[F], k: usize, n: usize, wt: &mut [F]) {
    for p in 0..k {
        for j in 0..n {
            wt[j * k + p] = w[p * n + j];
        }
    }
}

/// `c` (`m × n`) += `a` (`m × k`) · `w`, given `wt` = `w`ᵀ (`n × k`): one [`dot`] per entry.
#[inline(always)]
pub(crate) fn narrow_forward<F: Float>(
    a: &[F],
    wt: &[F],
    c: &mut [F],
    m: usize,
    k: usize,
    n: usize,
) {
    for i in 0..m {
        let ar = &a[i * k..(i + 1) * k];
        for j in 0..n {
            c[i * n + j] += dot(ar, &wt[j * k..(j + 1) * k]);
        }
    }
}

/// `gw` (`k × n`) += `a`ᵀ (`k × m`) · `d` (`m × n`), accumulating the transpose in `gwt`
/// (`n × k`, overwritten) row by row of `a` (rows in order), then adding it to `gw`.
#[inline(always)]
pub(crate) fn narrow_weight_grad<F: Float>(
    a: &[F],
    d: &[F],
    gw: &mut [F],
    gwt: &mut [F],
    m: usize,
    k: usize,
    n: usize,
) {
    let gwt = &mut gwt[..n * k];
    gwt.iter_mut().for_each(|g| *g = F::ZERO);
    for i in 0..m {
        let ar = &a[i * k..(i + 1) * k];
        for j in 0..n {
            let dij = d[i * n + j];
            for (g, &x) in gwt[j * k..(j + 1) * k].iter_mut().zip(ar) {
                *g += dij * x;
            }
        }
    }
    for p in 0..k {
        for j in 0..n {
            gw[p * n + j] += gwt[j * k + p];
        }
    }
}

/// `dx` (`m × k`) = `d` (`m × n`) · `w`ᵀ given `wt` = `w`ᵀ (`n × k`): per row, Σⱼ dᵢⱼ · wtⱼ
/// with j in order.
#[inline(always)]
pub(crate) fn narrow_input_grad<F: Float>(
    d: &[F],
    wt: &[F],
    dx: &mut [F],
    m: usize,
    k: usize,
    n: usize,
) {
    for i in 0..m {
        let row = &mut dx[i * k..(i + 1) * k];
        let di = &d[i * n..(i + 1) * n];
        for (x, &w) in row.iter_mut().zip(&wt[..k]) {
            *x = di[0] * w;
        }
        for j in 1..n {
            let dij = di[j];
            for (x, &w) in row.iter_mut().zip(&wt[j * k..(j + 1) * k]) {
                *x += dij * w;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_mm(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn data(len: usize, salt: usize) -> Vec<f64> {
        (0..len)
            .map(|i| (((i * 7919 + salt * 104_729) % 1000) as f64 - 500.0) / 250.0)
            .collect()
    }

    #[test]
    fn narrow_kernels_match_naive_products() {
        for (m, k, n) in [(5, 19, 4), (64, 64, 1), (3, 8, 8), (7, 1, 3)] {
            let a = data(m * k, 1);
            let w = data(k * n, 2);
            let d = data(m * n, 3);
            let mut wt = vec![0.0; n * k];
            transpose_into(&w, k, n, &mut wt);
            let mut c = data(m * n, 4);
            let c0 = c.clone();
            narrow_forward(&a, &wt, &mut c, m, k, n);
            let want = naive_mm(&a, &w, m, k, n);
            for i in 0..m * n {
                assert!((c[i] - c0[i] - want[i]).abs() < 1e-9, "forward {m}x{k}x{n}");
            }
            // gw += aᵀ d
            let mut at = vec![0.0; k * m];
            transpose_into(&a, m, k, &mut at);
            let want = naive_mm(&at, &d, k, m, n);
            let mut gw = vec![1.0; k * n];
            let mut gwt = vec![f64::NAN; n * k];
            narrow_weight_grad(&a, &d, &mut gw, &mut gwt, m, k, n);
            for i in 0..k * n {
                assert!(
                    (gw[i] - 1.0 - want[i]).abs() < 1e-9,
                    "weight grad {m}x{k}x{n}"
                );
            }
            // dx = d wᵀ
            let want = naive_mm(&d, &wt, m, n, k);
            let mut dx = vec![f64::NAN; m * k];
            narrow_input_grad(&d, &wt, &mut dx, m, k, n);
            for i in 0..m * k {
                assert!((dx[i] - want[i]).abs() < 1e-9, "input grad {m}x{k}x{n}");
            }
        }
    }

    #[test]
    fn dot_and_sum_sq_cover_the_remainder() {
        let x = data(21, 5);
        let y = data(21, 6);
        let want: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
        assert!((dot(&x, &y) - want).abs() < 1e-12);
        let want: f64 = x.iter().map(|a| a * a).sum();
        assert!((sum_sq_f64(&x) - want).abs() < 1e-12);
        assert_eq!(dot::<f32>(&[], &[]), 0.0);
    }
}
