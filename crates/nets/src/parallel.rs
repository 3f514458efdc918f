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

#[cfg(test)]
mod tests {
    use super::*;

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
