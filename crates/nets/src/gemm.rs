//! The wide matrix products of the layers (30/64 × 64 weights at 32–64-row chunks), as
//! register-blocked AVX2 + FMA kernels on operands that stay in L1: no packing, no allocation,
//! the bias folded into the accumulators' start and the activation (forward) or its derivative
//! (backward) applied to the tile before it is stored.
//!
//! Why not `matrixmultiply`: at these shapes it packs both operands on every call (about a
//! fifth of its time, measured with `perf` on the trainer) and takes its packing buffer from
//! the allocator; the bias, the activation and the transposed weight of the input gradient
//! each cost a further pass over the output. `crates/nets/benches/nets.rs` times both on the
//! products of one minibatch (`matmul_peak_*`).
//!
//! Arithmetic: every entry of C is one chain of fused multiply-adds over k **in order**,
//! starting from 0, the bias or the old value of C: c = fma(a₀, b₀, c), c = fma(a₁, b₁, c), …
//! A SIMD lane and the scalar loop of the last columns compute exactly that chain, so the bits
//! depend neither on the tile an entry falls in nor on the batch it is part of (inference of a
//! row is the same in any batch). CPUs without AVX2 + FMA keep `matrixmultiply` (the callers
//! fall back when [`sgemm`] returns `false`); the bits then differ from an AVX2 machine's, as
//! they always did with `matrixmultiply`.

use crate::{tanh_f32, Activation};

/// How the entries of C start.
#[derive(Clone, Copy, Debug)]
pub enum Start<'a, F> {
    /// From zero: C = A·B.
    Zero,
    /// From the bias of the column (`n` entries): C = b + A·B.
    Bias(&'a [F]),
    /// From C's old value: C += A·B.
    Accumulate,
}

/// What happens to a tile of C before it is stored.
#[derive(Clone, Copy, Debug)]
pub enum Post<'a, F> {
    /// Nothing.
    None,
    /// The activation ([`Activation::apply`], same bits).
    Activate(Activation),
    /// Multiplication by the activation's derivative at the outputs `y` (`m × n`, the layout
    /// of C): [`Activation::backprop`], same bits.
    Backprop(Activation, &'a [F]),
}

/// One product C (`m × n`, row-major, contiguous) = start + A·B with B (`k × n`, row-major,
/// contiguous) and A either `m × k` row-major (`a_trans = false`) or stored transposed, as a
/// `k × m` row-major matrix (`a_trans = true`: the weight gradient xᵀ·δ reads the layer input
/// x as stored).
#[derive(Debug)]
pub struct Gemm<'a, F> {
    /// Rows of C.
    pub m: usize,
    /// The inner dimension.
    pub k: usize,
    /// Columns of C.
    pub n: usize,
    /// A (`m·k` entries), layout given by `a_trans`.
    pub a: &'a [F],
    /// Whether `a` holds Aᵀ.
    pub a_trans: bool,
    /// B (`k·n` entries).
    pub b: &'a [F],
    /// C (`m·n` entries).
    pub c: &'a mut [F],
    /// Start of the entries.
    pub start: Start<'a, F>,
    /// Applied to C before it is stored.
    pub post: Post<'a, F>,
}

/// Runs the product with the AVX2 + FMA kernels; `false` (nothing written) if the CPU does
/// not have them.
///
/// # Panics
/// If a slice is shorter than the shapes say.
pub fn sgemm(g: Gemm<'_, f32>) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(simd) = pulp::x86::V3::try_new() {
            check(&g);
            simd.vectorize(
                #[inline(always)]
                move || avx::gemm(simd, g),
            );
            return true;
        }
    }
    let _ = g;
    false
}

/// `wt` (`n × k`) = transpose of `w` (`k × n`, row-major), with 8 × 8 register transposes
/// where the CPU has AVX2 (a copy: no arithmetic, the same bits on any path).
///
/// # Panics
/// If a slice is shorter than `k·n`.
pub fn transpose(w: &[f32], k: usize, n: usize, wt: &mut [f32]) {
    assert!(
        w.len() >= k * n && wt.len() >= k * n,
        "transpose: slices shorter than {k}×{n}"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(simd) = pulp::x86::V3::try_new() {
            simd.vectorize(
                #[inline(always)]
                move || avx::transpose(simd, w, k, n, wt),
            );
            return;
        }
    }
    crate::kernels::transpose_into(w, k, n, wt);
}

fn check<F>(g: &Gemm<'_, F>) {
    let (m, k, n) = (g.m, g.k, g.n);
    assert!(
        g.a.len() >= m * k && g.b.len() >= k * n && g.c.len() >= m * n,
        "sgemm: operand shorter than {m}×{k}·{k}×{n}"
    );
    if let Start::Bias(b) = g.start {
        assert!(b.len() >= n, "sgemm: bias shorter than {n}");
    }
    if let Post::Backprop(_, y) = g.post {
        assert!(y.len() >= m * n, "sgemm: outputs shorter than {m}×{n}");
    }
}

/// The scalar form of one entry's post-processing (the last columns), same bits as the lanes.
#[inline(always)]
fn post_scalar(post: Post<'_, f32>, v: f32, y_at: usize) -> f32 {
    match post {
        Post::None => v,
        Post::Activate(Activation::Identity) => v,
        Post::Activate(Activation::Tanh) => tanh_f32(v),
        Post::Activate(Activation::Relu) => v.max(0.0),
        Post::Backprop(Activation::Identity, _) => v,
        Post::Backprop(Activation::Tanh, y) => v * (1.0 - y[y_at] * y[y_at]),
        Post::Backprop(Activation::Relu, y) => {
            if y[y_at] <= 0.0 {
                0.0
            } else {
                v
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{post_scalar, Gemm, Post, Start};
    use crate::Activation;
    use core::arch::x86_64::__m256;
    use pulp::x86::V3;
    use pulp::{f32x8, Simd};

    /// Rows of a register tile. 4 rows × 16 columns = 8 accumulators, 2 loads of B and 4
    /// broadcasts of A per 8 FMAs: FMA-bound on Zen (one 256-bit FMA per cycle) and on Intel
    /// cores (two per cycle, 5 cycles latency: 8 independent chains cover most of it).
    const MR: usize = 4;

    #[inline(always)]
    fn ld(s: &[f32]) -> f32x8 {
        let a: [f32; 8] = s[..8].try_into().expect("8 lanes");
        pulp::cast(a)
    }

    #[inline(always)]
    fn st(s: &mut [f32], v: f32x8) {
        let a: [f32; 8] = pulp::cast(v);
        s[..8].copy_from_slice(&a);
    }

    /// [`crate::tanh_f32`] on eight lanes: the same operations in the same order (no fused
    /// multiply-adds), so the same bits.
    #[inline(always)]
    pub(super) fn tanh8(s: V3, x: f32x8) -> f32x8 {
        let k = |v: f32| s.splat_f32s(v);
        // max/min return their second operand when one is NaN: NaN passes like f32::clamp.
        let c = s.min_f32s(k(7.905_311), s.max_f32s(k(-7.905_311), x));
        let x2 = s.mul_f32s(c, c);
        let mut p = k(-2.760_768_4e-16);
        for a in [
            2.000_188e-13,
            -8.604_672e-11,
            5.122_297_3e-8,
            1.485_722_35e-5,
            6.372_619_5e-4,
            4.893_524_6e-3,
        ] {
            p = s.add_f32s(k(a), s.mul_f32s(x2, p));
        }
        let p = s.mul_f32s(c, p);
        let mut q = k(1.198_258_4e-6);
        for b in [1.185_347_1e-4, 2.268_434_7e-3, 4.893_525e-3] {
            q = s.add_f32s(k(b), s.mul_f32s(x2, q));
        }
        let r = s.div_f32s(p, q);
        let small = s.less_than_f32s(s.abs_f32s(x), k(4e-4));
        s.select_f32s(small, x, r)
    }

    #[inline(always)]
    fn post8(s: V3, post: Post<'_, f32>, v: f32x8, y_at: usize) -> f32x8 {
        match post {
            Post::None
            | Post::Activate(Activation::Identity)
            | Post::Backprop(Activation::Identity, _) => v,
            Post::Activate(Activation::Tanh) => tanh8(s, v),
            Post::Activate(Activation::Relu) => s.max_f32s(v, s.splat_f32s(0.0)),
            Post::Backprop(Activation::Tanh, y) => {
                let y = ld(&y[y_at..]);
                s.mul_f32s(v, s.sub_f32s(s.splat_f32s(1.0), s.mul_f32s(y, y)))
            }
            Post::Backprop(Activation::Relu, y) => {
                let y = ld(&y[y_at..]);
                let dead = s.less_than_or_equal_f32s(y, s.splat_f32s(0.0));
                s.select_f32s(dead, s.splat_f32s(0.0), v)
            }
        }
    }

    /// Inner dimensions up to which a row block of A is packed on the stack (beyond, the
    /// tiles read A where it is, with the same arithmetic). The stack buffer is zeroed on every
    /// call: at 512 that was an 8 KB `memset` per product, about 2 % of an update of 64-wide
    /// layers, whose inner dimensions are at most 64 (hidden widths up to 128 still pack).
    const KC: usize = 128;

    /// One k step of a tile: `acc[r][v] = fma(A[r, p], B[p, v-th 8 columns], acc[r][v])`, with
    /// `col(r)` = A[r, p] and `brow` the tile's columns of B's row p.
    #[inline(always)]
    fn step<const R: usize, const V: usize>(
        s: V3,
        acc: &mut [[f32x8; V]; R],
        col: impl Fn(usize) -> f32,
        brow: &[f32],
    ) {
        let mut bv = [s.splat_f32s(0.0); V];
        for v in 0..V {
            bv[v] = ld(&brow[8 * v..]);
        }
        for r in 0..R {
            let av = s.splat_f32s(col(r));
            for v in 0..V {
                acc[r][v] = s.mul_add_f32s(av, bv[v], acc[r][v]);
            }
        }
    }

    /// Rows `i0..i0 + R`, columns `j0..j0 + 8·V` of C; `packed` holds those rows of A as
    /// `k × R` (p-major), if they were packed.
    #[inline(always)]
    fn tile<const R: usize, const V: usize>(
        s: V3,
        g: &mut Gemm<'_, f32>,
        packed: Option<&[f32]>,
        i0: usize,
        j0: usize,
    ) {
        let (m, k, n) = (g.m, g.k, g.n);
        let w = 8 * V;
        let mut acc = [[s.splat_f32s(0.0); V]; R];
        match g.start {
            Start::Zero => {}
            Start::Bias(b) => {
                for v in 0..V {
                    let bv = ld(&b[j0 + 8 * v..]);
                    for row in acc.iter_mut() {
                        row[v] = bv;
                    }
                }
            }
            Start::Accumulate => {
                for (r, row) in acc.iter_mut().enumerate() {
                    for v in 0..V {
                        row[v] = ld(&g.c[(i0 + r) * n + j0 + 8 * v..]);
                    }
                }
            }
        }
        let b = &g.b[..k * n];
        match packed {
            Some(packed) => {
                for (col, brow) in packed.chunks_exact(R).zip(b.chunks_exact(n)) {
                    let col: &[f32; R] = col.try_into().expect("R entries");
                    step::<R, V>(s, &mut acc, |r| col[r], &brow[j0..j0 + w]);
                }
            }
            None if g.a_trans => {
                for (arow, brow) in g.a[..k * m].chunks_exact(m).zip(b.chunks_exact(n)) {
                    let col = &arow[i0..i0 + R];
                    step::<R, V>(s, &mut acc, |r| col[r], &brow[j0..j0 + w]);
                }
            }
            None => {
                let a = g.a;
                for (p, brow) in b.chunks_exact(n).enumerate() {
                    step::<R, V>(s, &mut acc, |r| a[(i0 + r) * k + p], &brow[j0..j0 + w]);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for v in 0..V {
                let at = (i0 + r) * n + j0 + 8 * v;
                let out = post8(s, g.post, row[v], at);
                st(&mut g.c[at..], out);
            }
        }
    }

    /// Rows `i0..i0 + R` of C, all column panels of 16 and 8 (A's rows packed first when
    /// k ≤ [`KC`], so that the tiles read them as one contiguous stream).
    #[inline(always)]
    fn row_block<const R: usize>(s: V3, g: &mut Gemm<'_, f32>, pack: &mut [f32], i0: usize) {
        let (m, k, n) = (g.m, g.k, g.n);
        let packed = if k <= KC {
            let pack = &mut pack[..k * R];
            if g.a_trans {
                for (dst, arow) in pack.chunks_exact_mut(R).zip(g.a.chunks_exact(m)) {
                    dst.copy_from_slice(&arow[i0..i0 + R]);
                }
            } else {
                for r in 0..R {
                    let arow = &g.a[(i0 + r) * k..][..k];
                    for (dst, &x) in pack.chunks_exact_mut(R).zip(arow) {
                        dst[r] = x;
                    }
                }
            }
            Some(&pack[..])
        } else {
            None
        };
        let mut j0 = 0;
        while j0 + 16 <= n {
            tile::<R, 2>(s, g, packed, i0, j0);
            j0 += 16;
        }
        if j0 + 8 <= n {
            tile::<R, 1>(s, g, packed, i0, j0);
        }
    }

    /// `wt` = `w`ᵀ: 8 × 8 blocks through registers (unpack, shuffle, lane permute), the
    /// edges element by element.
    #[inline(always)]
    pub(super) fn transpose(s: V3, w: &[f32], k: usize, n: usize, wt: &mut [f32]) {
        let (k8, n8) = (k - k % 8, n - n % 8);
        for p0 in (0..k8).step_by(8) {
            for j0 in (0..n8).step_by(8) {
                let r: [__m256; 8] =
                    core::array::from_fn(|i| pulp::cast(ld(&w[(p0 + i) * n + j0..])));
                let x = s.avx;
                let t0 = x._mm256_unpacklo_ps(r[0], r[1]);
                let t1 = x._mm256_unpackhi_ps(r[0], r[1]);
                let t2 = x._mm256_unpacklo_ps(r[2], r[3]);
                let t3 = x._mm256_unpackhi_ps(r[2], r[3]);
                let t4 = x._mm256_unpacklo_ps(r[4], r[5]);
                let t5 = x._mm256_unpackhi_ps(r[4], r[5]);
                let t6 = x._mm256_unpacklo_ps(r[6], r[7]);
                let t7 = x._mm256_unpackhi_ps(r[6], r[7]);
                let u0 = x._mm256_shuffle_ps::<0x44>(t0, t2);
                let u1 = x._mm256_shuffle_ps::<0xEE>(t0, t2);
                let u2 = x._mm256_shuffle_ps::<0x44>(t1, t3);
                let u3 = x._mm256_shuffle_ps::<0xEE>(t1, t3);
                let u4 = x._mm256_shuffle_ps::<0x44>(t4, t6);
                let u5 = x._mm256_shuffle_ps::<0xEE>(t4, t6);
                let u6 = x._mm256_shuffle_ps::<0x44>(t5, t7);
                let u7 = x._mm256_shuffle_ps::<0xEE>(t5, t7);
                let o = [
                    x._mm256_permute2f128_ps::<0x20>(u0, u4),
                    x._mm256_permute2f128_ps::<0x20>(u1, u5),
                    x._mm256_permute2f128_ps::<0x20>(u2, u6),
                    x._mm256_permute2f128_ps::<0x20>(u3, u7),
                    x._mm256_permute2f128_ps::<0x31>(u0, u4),
                    x._mm256_permute2f128_ps::<0x31>(u1, u5),
                    x._mm256_permute2f128_ps::<0x31>(u2, u6),
                    x._mm256_permute2f128_ps::<0x31>(u3, u7),
                ];
                for (i, v) in o.into_iter().enumerate() {
                    st(&mut wt[(j0 + i) * k + p0..], pulp::cast(v));
                }
            }
        }
        for p in 0..k {
            let js = if p < k8 { n8 } else { 0 };
            for j in js..n {
                wt[j * k + p] = w[p * n + j];
            }
        }
    }

    #[inline(always)]
    pub(super) fn gemm(s: V3, mut g: Gemm<'_, f32>) {
        let (m, k, n) = (g.m, g.k, g.n);
        let mut pack = [0.0f32; MR * KC];
        let mut i0 = 0;
        while i0 + MR <= m {
            row_block::<MR>(s, &mut g, &mut pack, i0);
            i0 += MR;
        }
        match m - i0 {
            0 => {}
            1 => row_block::<1>(s, &mut g, &mut pack, i0),
            2 => row_block::<2>(s, &mut g, &mut pack, i0),
            _ => row_block::<3>(s, &mut g, &mut pack, i0),
        }
        let j0 = n - n % 8;
        // The last n mod 8 columns: the same chain per entry, one entry at a time.
        for j in j0..n {
            for i in 0..m {
                let at = i * n + j;
                let mut acc = match g.start {
                    Start::Zero => 0.0,
                    Start::Bias(b) => b[j],
                    Start::Accumulate => g.c[at],
                };
                for p in 0..k {
                    let a = if g.a_trans {
                        g.a[p * m + i]
                    } else {
                        g.a[i * k + p]
                    };
                    acc = a.mul_add(g.b[p * n + j], acc);
                }
                g.c[at] = post_scalar(g.post, acc, at);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(len: usize, salt: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i * 7919 + salt * 104_729) % 1000) as f32 - 500.0) / 250.0)
            .collect()
    }

    /// Entry by entry: the fma chain in k order from the start value, then the post step.
    fn reference(g: &Gemm<'_, f32>, c0: &[f32]) -> Vec<f32> {
        let (m, k, n) = (g.m, g.k, g.n);
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut acc = match g.start {
                    Start::Zero => 0.0,
                    Start::Bias(b) => b[j],
                    Start::Accumulate => c0[i * n + j],
                };
                for p in 0..k {
                    let a = if g.a_trans {
                        g.a[p * m + i]
                    } else {
                        g.a[i * k + p]
                    };
                    acc = a.mul_add(g.b[p * n + j], acc);
                }
                c[i * n + j] = post_scalar(g.post, acc, i * n + j);
            }
        }
        c
    }

    #[test]
    fn kernels_compute_the_fma_chain_of_every_entry() {
        if !cfg!(target_arch = "x86_64") || !is_x86_feature_detected_v3() {
            return;
        }
        for (m, k, n) in [
            (7, 5, 19),
            (32, 64, 64),
            (30, 32, 64),
            (5, 3, 8),
            (2, 9, 25),
            // Inner dimensions at and beyond `KC`: packed, then read where A is.
            (6, 128, 16),
            (5, 200, 25),
        ] {
            for a_trans in [false, true] {
                for which in 0..6 {
                    let a = data(m * k, 1);
                    let b = data(k * n, 2);
                    let bias = data(n, 3);
                    let y: Vec<f32> = data(m * n, 4).iter().map(|v| v * 0.5).collect();
                    let c0 = data(m * n, 5);
                    let (start, post) = match which {
                        0 => (Start::Zero, Post::None),
                        1 => (Start::Bias(&bias[..]), Post::Activate(Activation::Tanh)),
                        2 => (Start::Bias(&bias[..]), Post::Activate(Activation::Relu)),
                        3 => (Start::Accumulate, Post::None),
                        4 => (Start::Zero, Post::Backprop(Activation::Tanh, &y[..])),
                        _ => (Start::Zero, Post::Backprop(Activation::Relu, &y[..])),
                    };
                    let mut c = c0.clone();
                    let want = reference(
                        &Gemm {
                            m,
                            k,
                            n,
                            a: &a,
                            a_trans,
                            b: &b,
                            c: &mut c.clone(),
                            start,
                            post,
                        },
                        &c0,
                    );
                    assert!(sgemm(Gemm {
                        m,
                        k,
                        n,
                        a: &a,
                        a_trans,
                        b: &b,
                        c: &mut c,
                        start,
                        post,
                    }));
                    for (i, (x, w)) in c.iter().zip(&want).enumerate() {
                        assert_eq!(
                            x.to_bits(),
                            w.to_bits(),
                            "{m}x{k}x{n} trans {a_trans} case {which} entry {i}: {x} vs {w}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn transpose_moves_every_entry() {
        for (k, n) in [(64, 64), (33, 64), (64, 33), (7, 5), (16, 9), (1, 1)] {
            let w = data(k * n, 7);
            let mut wt = vec![f32::NAN; k * n];
            transpose(&w, k, n, &mut wt);
            for p in 0..k {
                for j in 0..n {
                    assert_eq!(wt[j * k + p].to_bits(), w[p * n + j].to_bits(), "{k}x{n}");
                }
            }
        }
    }

    #[test]
    fn vector_tanh_is_the_scalar_tanh() {
        if !cfg!(target_arch = "x86_64") || !is_x86_feature_detected_v3() {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        {
            let s = pulp::x86::V3::try_new().unwrap();
            let mut xs: Vec<f32> = (-4000..4000).map(|i| i as f32 * 2.7e-3).collect();
            xs.extend([
                0.0,
                -0.0,
                3.9e-4,
                4e-4,
                -4e-4,
                7.9,
                8.0,
                -100.0,
                f32::INFINITY,
                f32::NEG_INFINITY,
                1e-30,
                f32::MIN_POSITIVE / 4.0,
            ]);
            while xs.len() % 8 != 0 {
                xs.push(0.5);
            }
            for ch in xs.chunks_exact(8) {
                let a: [f32; 8] = ch.try_into().unwrap();
                let y: [f32; 8] = s.vectorize(|| pulp::cast(avx::tanh8(s, pulp::cast(a))));
                for (x, y) in ch.iter().zip(y) {
                    assert_eq!(y.to_bits(), tanh_f32(*x).to_bits(), "tanh({x})");
                }
            }
            let y: [f32; 8] = s.vectorize(|| pulp::cast(avx::tanh8(s, pulp::cast([f32::NAN; 8]))));
            assert!(y.iter().all(|v| v.is_nan()));
        }
    }

    fn is_x86_feature_detected_v3() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            pulp::x86::V3::try_new().is_some()
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }
}
