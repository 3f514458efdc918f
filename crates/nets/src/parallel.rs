//! Deterministic data parallelism: a minibatch is cut into chunks of a fixed number of rows
//! (a setting of the run, never derived from the thread count), each chunk's gradient is
//! computed into its own buffer (by whichever thread), and the chunk gradients are added in
//! chunk order. Every floating-point operation is then the same for 1, 2 or 64 threads, so
//! the results are bit-identical; only the wall-clock time changes.

use std::ops::Range;

use crate::{kernels, Float};

/// The row ranges `[0, c)`, `[c, 2c)`, … covering `0..n` (the last one shorter), `c =
/// chunk_rows` (at least 1).
pub fn chunk_ranges(n: usize, chunk_rows: usize) -> impl Iterator<Item = Range<usize>> {
    let c = chunk_rows.max(1);
    (0..n.div_ceil(c)).map(move |i| i * c..((i + 1) * c).min(n))
}

/// `dst[i] += src[i]` for every i.
///
/// # Panics
/// If the lengths differ.
pub fn add_assign<F: Float>(dst: &mut [F], src: &[F]) {
    assert_eq!(dst.len(), src.len(), "add_assign: length mismatch");
    kernels::vectorized(|| {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d += s;
        }
    });
}

/// `dst` = ((0 + `a`) + `b`) entry by entry: the bits of zeroing `dst` and then
/// [`add_assign`] of `a` and of `b`, in one pass instead of three.
///
/// # Panics
/// If the lengths differ.
pub fn sum_two_into<F: Float>(dst: &mut [F], a: &[F], b: &[F]) {
    assert!(
        dst.len() == a.len() && a.len() == b.len(),
        "sum_two_into: length mismatch"
    );
    kernels::vectorized(|| {
        for ((d, &x), &y) in dst.iter_mut().zip(a).zip(b) {
            *d = (F::ZERO + x) + y;
        }
    });
}

/// `dst` = 0 + `src` entry by entry (the bits of zeroing `dst`, then [`add_assign`]: a
/// negative zero becomes a positive one), in one pass.
///
/// # Panics
/// If the lengths differ.
pub fn zero_add_into<F: Float>(dst: &mut [F], src: &[F]) {
    assert_eq!(dst.len(), src.len(), "zero_add_into: length mismatch");
    kernels::vectorized(|| {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = F::ZERO + s;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pass sums have the bits of zeroing, then adding chunk by chunk, signed zeros
    /// included (0 + (−0) = +0, (−0) + (−0) would be −0).
    #[test]
    fn one_pass_sums_are_zero_then_add_assign() {
        let a: Vec<f32> = vec![-0.0, 1.5, -0.0, 3.0e-39, f32::MAX, -2.25, 0.1];
        let b: Vec<f32> = vec![-0.0, -1.5, 0.0, -1.0e-39, f32::MAX, 7.0, 0.2];
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut want = vec![0.0f32; a.len()];
        add_assign(&mut want, &a);
        let mut got = vec![7.0f32; a.len()];
        zero_add_into(&mut got, &a);
        assert_eq!(bits(&got), bits(&want));
        add_assign(&mut want, &b);
        sum_two_into(&mut got, &a, &b);
        assert_eq!(bits(&got), bits(&want));
        assert_eq!(got[0].to_bits(), 0.0f32.to_bits(), "+0, not -0");
        assert!(got[4].is_infinite());
    }

    #[test]
    fn chunks_cover_the_rows_in_order() {
        let r: Vec<_> = chunk_ranges(70, 32).collect();
        assert_eq!(r, vec![0..32, 32..64, 64..70]);
        assert_eq!(chunk_ranges(0, 32).count(), 0);
        assert_eq!(
            chunk_ranges(3, 0).collect::<Vec<_>>(),
            vec![0..1, 1..2, 2..3]
        );
        let mut d = vec![1.0f32, 2.0];
        add_assign(&mut d, &[0.5, -2.0]);
        assert_eq!(d, vec![1.5, 0.0]);
    }
}
