//! The layer products of the trainer's update, one shape at a time: GFLOP/s of
//! `cppo_nets::gemm` (what the layers call with AVX2 + FMA) and of `matrixmultiply` (through
//! ndarray, the fallback), in CPU time of this thread (Linux `/proc/thread-self/schedstat`,
//! so that a loaded machine's waits do not count), the best of 9 timings of 3000 products.
//!
//! `cargo run --release -p cppo-nets --example gemm_shapes`

use cppo_nets::gemm::{sgemm, transpose, Gemm, Post, Start};
use ndarray::Array2;

/// CPU seconds of this thread.
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("Linux schedstat");
    let ns: f64 = s
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .expect("schedstat starts with the nanoseconds on a CPU");
    ns * 1e-9
}

/// Seconds per call of `f`, the best of 9 timings of `reps` calls.
fn best(mut f: impl FnMut(), reps: usize) -> f64 {
    let mut b = f64::INFINITY;
    for _ in 0..9 {
        let c = cpu();
        for _ in 0..reps {
            f();
        }
        b = b.min(cpu() - c);
    }
    b / reps as f64
}

fn main() {
    let fill = |len: usize, s: usize| -> Vec<f32> {
        (0..len)
            .map(|i| ((i * 7919 + s * 104_729) % 1000) as f32 / 500.0 - 1.0)
            .collect()
    };
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average {}", load.trim());
    // (m, k, n, A stored transposed, B stored transposed): C (m × n) += op(A) · op(B).
    let shapes = [
        (32, 33, 64, false, false), // forward, first layer (33 observations)
        (32, 64, 64, false, false), // forward, second layer
        (33, 32, 64, true, false),  // weight gradient xᵀδ, first layer
        (64, 32, 64, true, false),  // weight gradient, second layer
        (32, 64, 64, false, true),  // input gradient δWᵀ (copy of Wᵀ included)
        (64, 64, 64, false, false), // a whole 64-row minibatch
        (64, 64, 64, true, false),
    ];
    for (m, k, n, ta, tb) in shapes {
        let a = fill(m * k, 1);
        let b = fill(k * n, 2);
        let mut c = vec![0f32; m * n];
        let mut bt = vec![0f32; k * n];
        let flop = (2 * m * k * n) as f64;
        let t_kernels = best(
            || {
                let b: &[f32] = if tb {
                    transpose(&b, n, k, &mut bt);
                    &bt
                } else {
                    &b
                };
                sgemm(Gemm {
                    m,
                    k,
                    n,
                    a: &a,
                    a_trans: ta,
                    b,
                    c: &mut c,
                    start: Start::Accumulate,
                    post: Post::None,
                });
                std::hint::black_box(&c);
            },
            3000,
        );
        let shape = |rows, cols, v: &[f32]| Array2::from_shape_vec((rows, cols), v.to_vec());
        let am = if ta { shape(k, m, &a) } else { shape(m, k, &a) }.expect("sizes");
        let bm = if tb { shape(n, k, &b) } else { shape(k, n, &b) }.expect("sizes");
        let mut cm = Array2::<f32>::zeros((m, n));
        let t_mm = best(
            || {
                let av = if ta { am.t() } else { am.view() };
                let bv = if tb { bm.t() } else { bm.view() };
                ndarray::linalg::general_mat_mul(1.0, &av, &bv, 1.0, &mut cm);
                std::hint::black_box(&cm);
            },
            3000,
        );
        println!(
            "{m}x{k}x{n}{}{}: cppo_nets::gemm {:.1} GFLOP/s, matrixmultiply {:.1} GFLOP/s",
            if ta { " (A transposed)" } else { "" },
            if tb { " (B transposed)" } else { "" },
            flop / t_kernels * 1e-9,
            flop / t_mm * 1e-9
        );
    }
}
