//! Throughput of the training and inference paths of the networks the trainer uses
//! (obs 30 → 64 → 64 → 4, tanh hidden, identity head, `f32`).
//!
//! Run with `cargo bench -p cppo-nets`. Counters are samples (batch rows) per second.
//! Matrix-product work per sample: forward 2·(30·64 + 64·64 + 64·4) = 12 544 FLOP, backward
//! (weight gradients 12 544 + input gradients of layers 2 and 3: 2·(64·64 + 64·4) = 8 704)
//! 21 248 FLOP, so one forward+backward is ≈ 33 800 FLOP per sample (tanh, bias, loss and the
//! Adam step are extra and not counted). GFLOP/s = samples/s × 33 792 / 1e9. A critic
//! (64 → 1 head) costs 32 640 FLOP per sample.
//!
//! The ceiling: `matmul_peak_*` time the wide matrix products of one minibatch (the 30/64 ×
//! 64 forward, weight-gradient and input-gradient products, which hold 96 % of the FLOP) as
//! bare `f32` GEMMs through the same `matrixmultiply` calls the layers make (ndarray's
//! `general_mat_mul`; the `gemm` crate was measured slower at these shapes, see
//! crates/nets/src/kernels.rs). The counters are FLOP, so divan's `Gitem/s` column reads
//! GFLOP/s. `cppo_update_minibatch` runs the trainer's whole minibatch step (policy
//! and both critics: loss, gradient, clipping, Adam) with the same FLOP counter: its
//! `Gitem/s` over the peak's is the fraction of the matrix-product ceiling the update reaches.

use cppo_nets::{
    clip_grad_norm, fill_standard_normal, tanh_f32, Activation, Adam, GaussianPolicy, Mlp, MlpSpec,
    ValueNet,
};
use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use ndarray::{Array1, Array2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    divan::main();
}

const OBS: usize = 30;
const ACT: usize = 4;

fn spec() -> MlpSpec {
    MlpSpec::new(
        vec![OBS, 64, 64, ACT],
        Activation::Tanh,
        Activation::Identity,
    )
}

fn randn(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> Array2<f32> {
    let mut v = vec![0.0f32; rows * cols];
    fill_standard_normal(rng, &mut v);
    Array2::from_shape_vec((rows, cols), v).unwrap()
}

/// Plain MLP: zero_grad + forward + backward (weight gradients) + Adam step.
#[divan::bench(args = [64, 4096])]
fn mlp_forward_backward_adam(bencher: Bencher, batch: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut mlp = Mlp::<f32>::orthogonal(spec(), 2f64.sqrt(), 0.01, &mut rng).unwrap();
    mlp.reserve(batch);
    let mut adam = Adam::new(mlp.num_params(), 3e-4, 1e-5);
    let x = randn(&mut rng, batch, OBS);
    let g = randn(&mut rng, batch, ACT);
    bencher.counter(ItemsCount::new(batch)).bench_local(|| {
        mlp.zero_grad();
        black_box(mlp.forward(x.view()));
        mlp.backward(g.view());
        adam.step_model(&mut mlp);
    });
}

/// The PPO policy update of one minibatch: zero_grad + clipped loss and gradient (forward,
/// log-probs, backward) + gradient clipping + Adam.
#[divan::bench(args = [64, 4096])]
fn ppo_policy_minibatch(bencher: Bencher, batch: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut policy = GaussianPolicy::<f32>::new(spec(), 0.0, &mut rng).unwrap();
    policy.reserve(batch);
    let mut adam = Adam::new(policy.num_params(), 3e-4, 1e-5);
    let obs = randn(&mut rng, batch, OBS);
    let mut act = Array2::zeros((batch, ACT));
    let mut logp = Array1::zeros(batch);
    policy.act_rng(obs.view(), &mut rng, act.view_mut(), logp.view_mut());
    let adv = randn(&mut rng, batch, 1)
        .into_shape_with_order(batch)
        .unwrap();
    bencher.counter(ItemsCount::new(batch)).bench_local(|| {
        policy.zero_grad();
        let stats =
            policy.ppo_loss_and_grad(obs.view(), act.view(), logp.view(), adv.view(), 0.2, 0.0);
        clip_grad_norm(policy.grads_mut(), 0.5);
        adam.step_model(&mut policy);
        black_box(stats)
    });
}

/// Value-net update of one minibatch: zero_grad + MSE loss and gradient + Adam.
#[divan::bench(args = [64, 4096])]
fn value_minibatch(bencher: Bencher, batch: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut value = ValueNet::<f32>::new(OBS, &[64, 64], Activation::Tanh, &mut rng).unwrap();
    value.reserve(batch);
    let mut adam = Adam::new(value.num_params(), 3e-4, 1e-5);
    let obs = randn(&mut rng, batch, OBS);
    let ret = randn(&mut rng, batch, 1)
        .into_shape_with_order(batch)
        .unwrap();
    bencher.counter(ItemsCount::new(batch)).bench_local(|| {
        value.zero_grad();
        let mse = value.value_loss_and_grad(obs.view(), ret.view(), 0.5);
        adam.step_model(&mut value);
        black_box(mse)
    });
}

/// Rollout inference: sample actions and log-probs for N environments (noise from ChaCha8).
#[divan::bench(args = [16, 64])]
fn policy_act(bencher: Bencher, n_envs: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut policy = GaussianPolicy::<f32>::new(spec(), 0.0, &mut rng).unwrap();
    policy.reserve(n_envs);
    let obs = randn(&mut rng, n_envs, OBS);
    let mut act = Array2::zeros((n_envs, ACT));
    let mut logp = Array1::zeros(n_envs);
    bencher.counter(ItemsCount::new(n_envs)).bench_local(|| {
        policy.act_rng(obs.view(), &mut rng, act.view_mut(), logp.view_mut());
        black_box(&act);
    });
}

/// Rollout inference of a critic.
#[divan::bench(args = [16, 64])]
fn value_forward(bencher: Bencher, n_envs: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut value = ValueNet::<f32>::new(OBS, &[64, 64], Activation::Tanh, &mut rng).unwrap();
    value.reserve(n_envs);
    let obs = randn(&mut rng, n_envs, OBS);
    bencher.counter(ItemsCount::new(n_envs)).bench_local(|| {
        black_box(value.forward(obs.view()));
    });
}

const TANH_N: usize = 64 * 4096;

/// Fast rational tanh over a hidden-layer-sized buffer.
#[divan::bench]
fn tanh_fast(bencher: Bencher) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x = randn(&mut rng, 1, TANH_N).into_raw_vec_and_offset().0;
    let mut y = vec![0.0f32; TANH_N];
    bencher.counter(ItemsCount::new(TANH_N)).bench_local(|| {
        for (o, &i) in y.iter_mut().zip(&x) {
            *o = tanh_f32(i);
        }
        black_box(&y);
    });
}

/// Library `f32::tanh` for comparison.
#[divan::bench]
fn tanh_std(bencher: Bencher) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x = randn(&mut rng, 1, TANH_N).into_raw_vec_and_offset().0;
    let mut y = vec![0.0f32; TANH_N];
    bencher.counter(ItemsCount::new(TANH_N)).bench_local(|| {
        for (o, &i) in y.iter_mut().zip(&x) {
            *o = i.tanh();
        }
        black_box(&y);
    });
}

/// FLOP per sample of a policy (30 → 64 → 64 → 4) and of a critic (→ 1) forward + backward.
const POLICY_FLOP: usize = 33_792;
const CRITIC_FLOP: usize = 32_640;

/// The wide products of one 64-row minibatch of one network: (m, k, n, transpose a,
/// transpose b) for C (m × n) += op(A) (m × k) · op(B) (k × n).
const WIDE: [(usize, usize, usize, bool, bool); 5] = [
    (64, 30, 64, false, false), // forward layer 1
    (64, 64, 64, false, false), // forward layer 2
    (30, 64, 64, true, false),  // ∂W1 = xᵀ δ
    (64, 64, 64, true, false),  // ∂W2
    (64, 64, 64, false, true),  // ∂h1 = δ W2ᵀ
];

fn wide_flop() -> usize {
    WIDE.iter().map(|&(m, k, n, _, _)| 2 * m * k * n).sum()
}

/// Operands A, B and result C of each product in [`WIDE`].
type Operands = (Vec<Array2<f32>>, Vec<Array2<f32>>, Vec<Array2<f32>>);

fn operands() -> Operands {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut a = Vec::new();
    let mut b = Vec::new();
    let mut c = Vec::new();
    for &(m, k, n, ta, tb) in &WIDE {
        a.push(if ta {
            randn(&mut rng, k, m)
        } else {
            randn(&mut rng, m, k)
        });
        b.push(if tb {
            randn(&mut rng, n, k)
        } else {
            randn(&mut rng, k, n)
        });
        c.push(Array2::zeros((m, n)));
    }
    (a, b, c)
}

/// The wide products of one minibatch with `matrixmultiply` (what the layers call).
#[divan::bench]
fn matmul_peak_matrixmultiply(bencher: Bencher) {
    let (a, b, mut c) = operands();
    bencher
        .counter(ItemsCount::new(wide_flop()))
        .bench_local(|| {
            for (i, &(_, _, _, ta, tb)) in WIDE.iter().enumerate() {
                let av = if ta { a[i].t() } else { a[i].view() };
                let bv = if tb { b[i].t() } else { b[i].view() };
                ndarray::linalg::general_mat_mul(1.0, &av, &bv, 1.0, &mut c[i]);
            }
            black_box(&c);
        });
}

/// The same products with the kernels of `cppo_nets::gemm` (what the layers call on CPUs
/// with AVX2 + FMA): A·B, Aᵀ·B from A as stored, and A·Bᵀ through a transposed copy of B (as
/// the input gradient does, copy included).
#[divan::bench]
fn matmul_peak_simd_kernels(bencher: Bencher) {
    use cppo_nets::gemm::{sgemm, transpose, Gemm, Post, Start};
    let (a, b, mut c) = operands();
    let mut bt: Vec<Vec<f32>> = b.iter().map(|b| vec![0.0; b.len()]).collect();
    if !sgemm(Gemm {
        m: 1,
        k: 1,
        n: 1,
        a: &[0.0],
        a_trans: false,
        b: &[0.0],
        c: &mut [0.0],
        start: Start::Zero,
        post: Post::None,
    }) {
        eprintln!("matmul_peak_simd_kernels: no AVX2 + FMA on this CPU");
        return;
    }
    bencher
        .counter(ItemsCount::new(wide_flop()))
        .bench_local(|| {
            for (i, &(m, k, n, ta, tb)) in WIDE.iter().enumerate() {
                let bs = b[i].as_slice().unwrap();
                let bm: &[f32] = if tb {
                    // b[i] is n × k: its transpose, k × n, row-major.
                    transpose(bs, n, k, &mut bt[i]);
                    &bt[i]
                } else {
                    bs
                };
                sgemm(Gemm {
                    m,
                    k,
                    n,
                    a: a[i].as_slice().unwrap(),
                    a_trans: ta,
                    b: bm,
                    c: c[i].as_slice_mut().unwrap(),
                    start: Start::Accumulate,
                    post: Post::None,
                });
            }
            black_box(&c);
        });
}

/// The trainer's CPPO minibatch step at 64 rows: policy (clipped loss, gradient, clipping,
/// Adam) and both critics (MSE, gradient, clipping, Adam). Counter: matrix-product FLOP.
#[divan::bench]
fn cppo_update_minibatch(bencher: Bencher) {
    let batch = 64;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut policy = GaussianPolicy::<f32>::new(spec(), 0.0, &mut rng).unwrap();
    let mut vr = ValueNet::<f32>::new(OBS, &[64, 64], Activation::Tanh, &mut rng).unwrap();
    let mut vc = ValueNet::<f32>::new(OBS, &[64, 64], Activation::Tanh, &mut rng).unwrap();
    policy.reserve(batch);
    vr.reserve(batch);
    vc.reserve(batch);
    let mut pa = Adam::new(policy.num_params(), 3e-4, 1e-5);
    let mut ra = Adam::new(vr.num_params(), 1e-3, 1e-5);
    let mut ca = Adam::new(vc.num_params(), 1e-3, 1e-5);
    let obs = randn(&mut rng, batch, OBS);
    let mut act = Array2::zeros((batch, ACT));
    let mut logp = Array1::zeros(batch);
    policy.act_rng(obs.view(), &mut rng, act.view_mut(), logp.view_mut());
    let col = |rng: &mut ChaCha8Rng| randn(rng, batch, 1).into_shape_with_order(batch).unwrap();
    let (adv, ret_r, ret_c) = (col(&mut rng), col(&mut rng), col(&mut rng));
    bencher
        .counter(ItemsCount::new(batch * (POLICY_FLOP + 2 * CRITIC_FLOP)))
        .bench_local(|| {
            policy.zero_grad();
            let s =
                policy.ppo_loss_and_grad(obs.view(), act.view(), logp.view(), adv.view(), 0.2, 0.0);
            pa.step_model_clipped(&mut policy, Some(0.5));
            vr.zero_grad();
            let lr = vr.value_loss_and_grad(obs.view(), ret_r.view(), 1.0);
            ra.step_model_clipped(&mut vr, Some(0.5));
            vc.zero_grad();
            let lc = vc.value_loss_and_grad(obs.view(), ret_c.view(), 1.0);
            ca.step_model_clipped(&mut vc, Some(0.5));
            black_box((s, lr, lc))
        });
}
