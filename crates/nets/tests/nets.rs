//! Integration tests of cppo-nets: gradient checks (f64 finite differences), fast tanh,
//! Adam, initialisation, distribution functions, model-file round trips and corruption.

use std::path::Path;

use cppo_nets::*;
use ndarray::{Array1, Array2, ArrayView2, Axis, Slice};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn randn(r: &mut ChaCha8Rng, shape: (usize, usize), scale: f64) -> Array2<f64> {
    let mut v = vec![0.0; shape.0 * shape.1];
    fill_standard_normal(r, &mut v);
    Array2::from_shape_vec(shape, v).unwrap() * scale
}

fn randn1(r: &mut ChaCha8Rng, n: usize, scale: f64) -> Array1<f64> {
    randn(r, (1, n), scale).into_shape_with_order(n).unwrap()
}

const H: f64 = 1e-6;

/// Central differences of `loss` w.r.t. each entry of the vector selected by `param`.
fn numeric_grad<T>(
    model: &mut T,
    param: impl Fn(&mut T) -> &mut [f64],
    loss: impl Fn(&mut T) -> f64,
) -> Vec<f64> {
    let n = param(model).len();
    (0..n)
        .map(|i| {
            let orig = param(model)[i];
            param(model)[i] = orig + H;
            let lp = loss(model);
            param(model)[i] = orig - H;
            let lm = loss(model);
            param(model)[i] = orig;
            (lp - lm) / (2.0 * H)
        })
        .collect()
}

/// Relative error ‖a − n‖ / (‖a‖ + ‖n‖) < 1e-5, and element-wise
/// |aᵢ − nᵢ| ≤ 1e-5·max(|aᵢ|, |nᵢ|) + 1e-8.
fn assert_grad_close(analytic: &[f64], numeric: &[f64], what: &str) {
    assert_eq!(analytic.len(), numeric.len(), "{what}: length");
    let diff: f64 = analytic
        .iter()
        .zip(numeric)
        .map(|(a, n)| (a - n).powi(2))
        .sum::<f64>()
        .sqrt();
    let scale: f64 = analytic.iter().map(|a| a * a).sum::<f64>().sqrt()
        + numeric.iter().map(|a| a * a).sum::<f64>().sqrt();
    assert!(
        scale > 1e-8,
        "{what}: gradient is identically zero, the check is vacuous"
    );
    let rel = diff / scale;
    assert!(rel < 1e-5, "{what}: relative error {rel:e}");
    for (i, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        assert!(
            (a - n).abs() <= 1e-5 * a.abs().max(n.abs()) + 1e-8,
            "{what}[{i}]: analytic {a} vs numeric {n}"
        );
    }
}

fn random_biases(mlp: &mut Mlp<f64>, r: &mut ChaCha8Rng) {
    for l in 0..mlp.spec().num_layers() {
        let n = mlp.bias(l).len();
        let b = randn1(r, n, 0.3);
        mlp.bias_mut(l).assign(&b);
    }
}

// ---------------------------------------------------------------- gradient checks

/// L = Σ c ⊙ y + ½ Σ y², so ∂L/∂y = c + y.
fn mlp_loss(mlp: &mut Mlp<f64>, x: ArrayView2<f64>, c: &Array2<f64>) -> f64 {
    let y = mlp.forward(x);
    (&y * c).sum() + 0.5 * y.mapv(|v| v * v).sum()
}

fn check_mlp(spec: MlpSpec, batch: usize, seed: u64, what: &str) {
    let mut r = rng(seed);
    let mut mlp = Mlp::<f64>::orthogonal(spec.clone(), 1.0, 1.0, &mut r).unwrap();
    random_biases(&mut mlp, &mut r);
    let x = randn(&mut r, (batch, spec.in_dim()), 1.0);
    let c = randn(&mut r, (batch, spec.out_dim()), 1.0);
    let y = mlp.forward(x.view()).to_owned();
    mlp.zero_grad();
    let gin = mlp.backward_input((&c + &y).view()).to_owned();
    let analytic = mlp.grads().to_vec();
    let numeric = numeric_grad(&mut mlp, |m| m.params_mut(), |m| mlp_loss(m, x.view(), &c));
    assert_grad_close(&analytic, &numeric, &format!("{what} parameters"));
    // Input gradient.
    let mut xs = x.clone();
    let mut num_in = Vec::new();
    for i in 0..xs.len() {
        let orig = xs.as_slice().unwrap()[i];
        xs.as_slice_mut().unwrap()[i] = orig + H;
        let lp = mlp_loss(&mut mlp, xs.view(), &c);
        xs.as_slice_mut().unwrap()[i] = orig - H;
        let lm = mlp_loss(&mut mlp, xs.view(), &c);
        xs.as_slice_mut().unwrap()[i] = orig;
        num_in.push((lp - lm) / (2.0 * H));
    }
    assert_grad_close(gin.as_slice().unwrap(), &num_in, &format!("{what} input"));
}

#[test]
fn grad_check_dense_layer_each_activation() {
    for (k, act) in [Activation::Identity, Activation::Tanh, Activation::Relu]
        .into_iter()
        .enumerate()
    {
        let spec = MlpSpec::new(vec![4, 5], Activation::Identity, act);
        check_mlp(spec, 6, 10 + k as u64, &format!("dense {}", act.name()));
    }
}

#[test]
fn grad_check_mlp() {
    check_mlp(
        MlpSpec::new(vec![5, 7, 6, 3], Activation::Tanh, Activation::Identity),
        9,
        1,
        "tanh mlp",
    );
    check_mlp(
        MlpSpec::new(vec![5, 7, 6, 3], Activation::Relu, Activation::Tanh),
        9,
        2,
        "relu mlp",
    );
    check_mlp(
        MlpSpec::new(vec![3, 4, 4, 4, 2], Activation::Tanh, Activation::Relu),
        5,
        3,
        "deep mlp",
    );
}

#[test]
fn gradients_accumulate_over_calls() {
    let mut r = rng(4);
    let spec = MlpSpec::new(vec![3, 4, 2], Activation::Tanh, Activation::Identity);
    let mut mlp = Mlp::<f64>::orthogonal(spec, 1.0, 1.0, &mut r).unwrap();
    let x = randn(&mut r, (5, 3), 1.0);
    let g = randn(&mut r, (5, 2), 1.0);
    mlp.forward(x.view());
    mlp.backward(g.view());
    let once = mlp.grads().to_vec();
    mlp.forward(x.view());
    mlp.backward(g.view());
    for (a, b) in mlp.grads().iter().zip(&once) {
        assert!((a - 2.0 * b).abs() < 1e-12);
    }
    mlp.zero_grad();
    assert!(mlp.grads().iter().all(|&g| g == 0.0));
}

#[test]
fn grad_check_gaussian_log_prob() {
    let mut r = rng(5);
    let a = randn1(&mut r, 3, 1.0).to_vec();
    let mut mu = randn1(&mut r, 3, 1.0).to_vec();
    let mut ls = vec![-0.4, 0.1, 0.3];
    let (mut dmu, mut dls) = (vec![0.0; 3], vec![0.0; 3]);
    let lp = gaussian_log_prob_grad(&a, &mu, &ls, 1.0, &mut dmu, &mut dls);
    assert!((lp - gaussian_log_prob(&a, &mu, &ls)).abs() < 1e-14);
    // Closed form check of the value.
    let direct: f64 = (0..3)
        .map(|j| {
            let sd = f64::exp(ls[j]);
            -0.5 * ((a[j] - mu[j]) / sd).powi(2) - sd.ln() - 0.5 * LN_2PI
        })
        .sum();
    assert!((lp - direct).abs() < 1e-13);
    let ls0 = ls.clone();
    let num_mu = numeric_grad(
        &mut mu,
        |m| m.as_mut_slice(),
        |m| gaussian_log_prob(&a, m, &ls0),
    );
    assert_grad_close(&dmu, &num_mu, "log-prob wrt mean");
    let mu0 = mu.clone();
    let num_ls = numeric_grad(
        &mut ls,
        |s| s.as_mut_slice(),
        |s| gaussian_log_prob(&a, &mu0, s),
    );
    assert_grad_close(&dls, &num_ls, "log-prob wrt log-std");
}

fn f64_policy(seed: u64) -> (GaussianPolicy<f64>, ChaCha8Rng) {
    let mut r = rng(seed);
    let spec = MlpSpec::new(vec![4, 6, 5, 2], Activation::Tanh, Activation::Identity);
    // Larger head gain than 0.01 so that the mean network's gradients are not tiny.
    let mut p = GaussianPolicy::<f64>::with_gains(spec, 0.0, 1.0, 1.0, &mut r).unwrap();
    p.log_std_mut().copy_from_slice(&[-0.3, 0.2]);
    (p, r)
}

#[test]
fn grad_check_policy_log_prob_backward() {
    let (mut p, mut r) = f64_policy(6);
    let obs = randn(&mut r, (7, 4), 1.0);
    let act = randn(&mut r, (7, 2), 1.0);
    let w = randn1(&mut r, 7, 1.0);
    let loss = |p: &mut GaussianPolicy<f64>| {
        let mut lp = Array1::zeros(7);
        p.log_prob(obs.view(), act.view(), lp.view_mut());
        (&lp * &w).sum()
    };
    let mut lp = Array1::zeros(7);
    p.zero_grad();
    p.log_prob(obs.view(), act.view(), lp.view_mut());
    p.log_prob_backward(act.view(), w.view());
    let analytic = p.grads().to_vec();
    let numeric = numeric_grad(&mut p, |p| p.params_mut(), loss);
    assert_grad_close(&analytic, &numeric, "policy Σ w·logp");
}

/// Minibatch whose probability ratios are fixed away from the clip kinks (ε = 0.2).
fn ppo_batch(
    p: &mut GaussianPolicy<f64>,
    r: &mut ChaCha8Rng,
) -> (Array2<f64>, Array2<f64>, Array1<f64>, Array1<f64>) {
    let ratios = [0.7, 0.9, 1.1, 1.35, 0.75, 1.05, 1.3, 0.95];
    let adv = Array1::from(vec![1.0, -0.5, 0.8, 1.2, -1.5, -0.3, -0.9, 2.0]);
    let n = ratios.len();
    let obs = randn(r, (n, 4), 1.0);
    let mut act = Array2::zeros((n, 2));
    let mut lp = Array1::zeros(n);
    p.act_rng(obs.view(), r, act.view_mut(), lp.view_mut());
    let old = Array1::from_iter(lp.iter().zip(ratios).map(|(l, q)| l - f64::ln(q)));
    (obs, act, old, adv)
}

#[test]
fn grad_check_ppo_clipped_loss() {
    let (mut p, mut r) = f64_policy(7);
    let (obs, act, old, adv) = ppo_batch(&mut p, &mut r);
    let (clip, ent) = (0.2, 0.01);
    p.zero_grad();
    let stats = p.ppo_loss_and_grad(obs.view(), act.view(), old.view(), adv.view(), clip, ent);
    let analytic = p.grads().to_vec();
    // Hand-computed statistics.
    let ratios = [0.7, 0.9, 1.1, 1.35, 0.75, 1.05, 1.3, 0.95];
    let surr: f64 = ratios
        .iter()
        .zip(adv.iter())
        .map(|(&q, &a)| f64::min(q * a, q.clamp(0.8, 1.2) * a))
        .sum::<f64>()
        / 8.0;
    assert!((stats.policy_loss + surr).abs() < 1e-12, "{stats:?}");
    assert_eq!(stats.clip_frac, 0.5);
    let kl = ratios.iter().map(|q: &f64| (q - 1.0) - q.ln()).sum::<f64>() / 8.0;
    assert!((stats.approx_kl - kl).abs() < 1e-12);
    let entropy = -0.1 + (1.0 + LN_2PI);
    assert!((stats.entropy - entropy).abs() < 1e-12);
    assert!((stats.loss - (stats.policy_loss - ent * entropy)).abs() < 1e-12);
    let numeric = numeric_grad(
        &mut p,
        |p| p.params_mut(),
        |p| {
            p.ppo_loss_and_grad(obs.view(), act.view(), old.view(), adv.view(), clip, ent)
                .loss
        },
    );
    assert_grad_close(&analytic, &numeric, "PPO clipped loss");
    // Outside the clip range: r = 0.7 with A > 0 and r = 1.3 with A < 0 keep their gradient
    // (the unclipped term is the min); r = 1.35 with A > 0 (sample 3) and r = 0.75 with A < 0
    // (sample 4) are clipped and must not contribute: dropping them leaves the gradient
    // unchanged.
    let keep = [0usize, 1, 2, 5, 6, 7];
    let sub = |a: &Array2<f64>| Array2::from_shape_fn((6, a.ncols()), |(i, j)| a[[keep[i], j]]);
    let sub1 = |a: &Array1<f64>| Array1::from_iter(keep.iter().map(|&i| a[i]));
    p.zero_grad();
    p.ppo_loss_and_grad(
        sub(&obs).view(),
        sub(&act).view(),
        sub1(&old).view(),
        sub1(&adv).view(),
        clip,
        ent,
    );
    // Same objective up to the 1/N factor: 8·g_full = 6·g_sub for the surrogate part (the
    // entropy part, −ent on each log-std, is batch-size independent).
    let nm = p.num_params() - 2;
    for i in 0..nm {
        assert!((8.0 * analytic[i] - 6.0 * p.grads()[i]).abs() < 1e-10);
    }
}

#[test]
fn grad_check_value_loss() {
    let mut r = rng(8);
    let mut v = ValueNet::<f64>::new(4, &[8, 8], Activation::Tanh, &mut r).unwrap();
    random_biases(v.mlp_mut(), &mut r);
    let obs = randn(&mut r, (10, 4), 1.0);
    let t = randn1(&mut r, 10, 1.0);
    v.zero_grad();
    let mse = v.value_loss_and_grad(obs.view(), t.view(), 0.5);
    let vals = v.forward(obs.view()).to_owned();
    assert!((mse - (&vals - &t).mapv(|e| e * e).mean().unwrap()).abs() < 1e-12);
    let analytic = v.grads().to_vec();
    let numeric = numeric_grad(
        &mut v,
        |v| v.params_mut(),
        |v| {
            let vals = v.forward(obs.view()).to_owned();
            0.5 * (&vals - &t).mapv(|e| e * e).mean().unwrap()
        },
    );
    assert_grad_close(&analytic, &numeric, "value loss");
}

// ---------------------------------------------------------------- numerics

#[test]
fn fast_tanh_accuracy() {
    let mut worst = 0.0f64;
    let n = 2_000_000;
    let check = |x: f32, worst: &mut f64| {
        let exact = f64::from(x).tanh();
        let y = f64::from(tanh_f32(x));
        let rel = if exact == 0.0 {
            y.abs()
        } else {
            ((y - exact) / exact).abs()
        };
        *worst = worst.max(rel);
        assert!(y.abs() <= 1.0, "|tanh({x})| > 1");
    };
    for i in 0..=n {
        check(
            (-12.0 + 24.0 * f64::from(i) / f64::from(n)) as f32,
            &mut worst,
        );
    }
    for e in -45..1 {
        for m in [1.0f32, 2.7, 5.5, 9.9] {
            check(m * 10f32.powi(e), &mut worst);
            check(-m * 10f32.powi(e), &mut worst);
        }
    }
    for x in [
        f32::MIN_POSITIVE,
        1e-40,
        4e-4,
        3.999e-4,
        7.9,
        7.91,
        9.0,
        20.0,
        f32::MAX,
    ] {
        check(x, &mut worst);
    }
    assert!(worst < 1e-6, "worst relative error {worst:e}");
    // f32 networks agree with f64 ones (library tanh) to f32 precision.
    let mut r = rng(9);
    let spec = MlpSpec::new(vec![30, 64, 64, 4], Activation::Tanh, Activation::Identity);
    let mut m64 = Mlp::<f64>::orthogonal(spec, HIDDEN_GAIN, 1.0, &mut r).unwrap();
    let mut m32: Mlp<f32> = m64.cast();
    let x = randn(&mut r, (16, 30), 1.0);
    let y64 = m64.forward(x.view()).to_owned();
    let y32 = m32.forward(x.mapv(|v| v as f32).view()).to_owned();
    for (a, b) in y64.iter().zip(y32.iter()) {
        assert!(
            (a - f64::from(*b)).abs() < 1e-4 * (1.0 + a.abs()),
            "{a} vs {b}"
        );
    }
}

#[test]
fn adam_matches_hand_computed_two_steps() {
    let mut adam = Adam::<f64>::new(2, 0.1, 1e-8);
    let mut p = [1.0, -2.0];
    // Step 1: m = 0.1·g, v = 0.001·g², m̂ = g, v̂ = g² ⇒ Δ = lr·g/(|g| + ε).
    adam.step(&mut p, &[0.5, -1.0]);
    assert!((p[0] - (1.0 - 0.1 * 0.5 / (0.5 + 1e-8))).abs() < 1e-15);
    assert!((p[1] - (-2.0 + 0.1 * 1.0 / (1.0 + 1e-8))).abs() < 1e-15);
    assert!((p[0] - 0.900000002).abs() < 1e-15);
    // Step 2 with g = (0.1, 0.2):
    //   m = 0.9·0.05 + 0.1·0.1 = 0.055,        m = 0.9·(−0.1) + 0.1·0.2 = −0.07
    //   v = 0.999·0.00025 + 0.001·0.01 = 0.00025975,  v = 0.999·0.001 + 0.001·0.04 = 0.001039
    //   m̂ = m/0.19, v̂ = v/0.001999,  p −= 0.1·m̂/(√v̂ + 1e-8)
    adam.step(&mut p, &[0.1, 0.2]);
    let p0 = 0.900000002 - 0.1 * (0.055 / 0.19) / ((0.00025975f64 / 0.001999).sqrt() + 1e-8);
    let p1 = -1.900000001 - 0.1 * (-0.07 / 0.19) / ((0.001039f64 / 0.001999).sqrt() + 1e-8);
    assert!(
        (p[0] - p0).abs() < 1e-12 && (p[0] - 0.8196959063846518).abs() < 1e-12,
        "{p:?}"
    );
    assert!(
        (p[1] - p1).abs() < 1e-12 && (p[1] - -1.8488973939904947).abs() < 1e-12,
        "{p:?}"
    );
    assert_eq!(adam.steps(), 2);
    assert!((adam.m()[0] - 0.055).abs() < 1e-15 && (adam.v()[1] - 0.001039).abs() < 1e-15);
}

#[test]
fn adam_state_round_trips_exactly() {
    let mut adam = Adam::<f32>::new(3, 1e-3, 1e-5);
    let mut p = [0.3f32, -0.1, 2.0];
    for k in 0..5 {
        adam.step(&mut p, &[0.1 * k as f32, -0.7, 1e-3]);
    }
    let json = serde_json::to_string(&adam.state()).unwrap();
    let state: AdamState = serde_json::from_str(&json).unwrap();
    let mut restored = Adam::<f32>::from_state(&state).unwrap();
    let mut q = p;
    adam.step(&mut p, &[0.2, 0.3, -0.4]);
    restored.step(&mut q, &[0.2, 0.3, -0.4]);
    assert_eq!(p, q);
    assert_eq!(adam.m(), restored.m());
    assert_eq!(adam.v(), restored.v());
    let mut bad = state.clone();
    bad.v[1] = -1.0;
    assert!(matches!(
        Adam::<f32>::from_state(&bad),
        Err(NetsError::State(_))
    ));
    let mut bad = state.clone();
    bad.m.pop();
    assert!(Adam::<f32>::from_state(&bad).is_err());
    let mut bad = state;
    bad.m[0] = 1e300; // overflows f32
    assert!(Adam::<f32>::from_state(&bad).is_err());
}

#[test]
fn grad_clipping_and_lr_decay() {
    let mut g = [3.0f32, 4.0];
    let norm = clip_grad_norm(&mut g, 1.0);
    assert!((norm - 5.0).abs() < 1e-6);
    assert!((grad_norm(&g) - 1.0).abs() < 1e-5);
    let mut g2 = [0.3f64, 0.4];
    assert!((clip_grad_norm(&mut g2, 1.0) - 0.5).abs() < 1e-15);
    assert_eq!(g2, [0.3, 0.4]);
    let (mut a, mut b) = (vec![3.0f64], vec![4.0f64]);
    let n = clip_grad_norm_joint(&mut [&mut a[..], &mut b[..]], 2.5);
    assert!((n - 5.0).abs() < 1e-12 && (a[0] - 1.5).abs() < 1e-6 && (b[0] - 2.0).abs() < 1e-6);
    let mut nan = [f32::NAN, 1.0];
    assert!(clip_grad_norm(&mut nan, 1.0).is_nan());
    assert_eq!(nan[1], 1.0);
    // Adam with built-in clipping: same as clipping then stepping; NaN gradients skip.
    let spec = MlpSpec::new(vec![2, 3, 1], Activation::Tanh, Activation::Identity);
    let mut a = Mlp::<f64>::orthogonal(spec, 1.0, 1.0, &mut rng(30)).unwrap();
    let mut b = a.clone();
    a.grads_mut()
        .iter_mut()
        .enumerate()
        .for_each(|(i, g)| *g = i as f64 - 6.0);
    b.grads_mut().copy_from_slice(a.grads());
    let (mut oa, mut ob) = (
        Adam::new(a.num_params(), 0.01, 1e-8),
        Adam::new(b.num_params(), 0.01, 1e-8),
    );
    let na = oa.step_model_clipped(&mut a, Some(1.0));
    let nb = clip_grad_norm(b.grads_mut(), 1.0);
    ob.step_model(&mut b);
    assert_eq!((na, a.params()), (nb, b.params()));
    let before = a.params().to_vec();
    a.grads_mut()[0] = f64::NAN;
    assert!(oa.step_model_clipped(&mut a, None).is_nan());
    assert_eq!(a.params(), &before[..]);
    assert_eq!(oa.steps(), 1);
    assert_eq!(linear_decay(1.0, 0.0, 0.25), 0.75);
    assert_eq!(linear_decay(1.0, 0.1, 2.0), 0.1);
    assert_eq!(linear_decay(1.0, 0.1, -1.0), 1.0);
}

#[test]
fn orthogonal_init_is_orthonormal() {
    let mut r = rng(11);
    for (rows, cols, gain) in [
        (30, 64, HIDDEN_GAIN),
        (64, 64, 1.0),
        (64, 4, 0.01),
        (64, 1, 1.0),
        (1, 5, 2.0),
        (7, 3, 1.0),
    ] {
        let w = orthogonal(rows, cols, gain, &mut r);
        assert_eq!(w.dim(), (rows, cols));
        let g = if rows >= cols {
            w.t().dot(&w)
        } else {
            w.dot(&w.t())
        };
        for ((i, j), v) in g.indexed_iter() {
            let want = if i == j { gain * gain } else { 0.0 };
            assert!(
                (v - want).abs() < 1e-12 * gain * gain.max(1.0),
                "{rows}×{cols} [{i},{j}] = {v}"
            );
        }
    }
    // Through the policy constructor: √2 hidden, 0.01 head, zero biases, log-std as given.
    let spec = MlpSpec::new(vec![30, 64, 64, 4], Activation::Tanh, Activation::Identity);
    let p = GaussianPolicy::<f64>::new(spec.clone(), -0.5, &mut r).unwrap();
    for (l, gain) in [(0, HIDDEN_GAIN), (1, HIDDEN_GAIN), (2, POLICY_HEAD_GAIN)] {
        let w = p.weight(l);
        let g = if w.nrows() >= w.ncols() {
            w.t().dot(&w)
        } else {
            w.dot(&w.t())
        };
        for ((i, j), v) in g.indexed_iter() {
            let want = if i == j { gain * gain } else { 0.0 };
            assert!((v - want).abs() < 1e-12, "layer {l} [{i},{j}] = {v}");
        }
        assert!(p.bias(l).iter().all(|&b| b == 0.0));
    }
    assert_eq!(p.log_std(), &[-0.5; 4]);
    // Seeded: same seed, same weights.
    let a = GaussianPolicy::<f32>::new(spec.clone(), 0.0, &mut rng(3)).unwrap();
    let b = GaussianPolicy::<f32>::new(spec, 0.0, &mut rng(3)).unwrap();
    assert_eq!(a.params(), b.params());
}

// ---------------------------------------------------------------- distributions

#[test]
fn sampling_log_prob_and_kl() {
    let (mut p, mut r) = f64_policy(12);
    let obs = randn(&mut r, (64, 4), 1.0);
    let mut act = Array2::zeros((64, 2));
    let mut lp = Array1::zeros(64);
    p.act_rng(obs.view(), &mut rng(99), act.view_mut(), lp.view_mut());
    let mut lp2 = Array1::zeros(64);
    p.log_prob(obs.view(), act.view(), lp2.view_mut());
    for (a, b) in lp.iter().zip(lp2.iter()) {
        assert!((a - b).abs() < 1e-12);
    }
    // Same seed, same actions; explicit noise gives μ + σ ε.
    let mut act2 = Array2::zeros((64, 2));
    p.act_rng(obs.view(), &mut rng(99), act2.view_mut(), lp2.view_mut());
    assert_eq!(act, act2);
    let mut noise = vec![0.0; 128];
    fill_standard_normal(&mut rng(99), &mut noise);
    let noise = Array2::from_shape_vec((64, 2), noise).unwrap();
    p.act(obs.view(), noise.view(), act2.view_mut(), lp2.view_mut());
    assert_eq!(act, act2);
    let mean = p.mean_action(obs.view()).to_owned();
    let std = p.log_std().iter().map(|s| s.exp()).collect::<Vec<_>>();
    for i in 0..64 {
        for j in 0..2 {
            assert!((act[[i, j]] - (mean[[i, j]] + std[j] * noise[[i, j]])).abs() < 1e-12);
        }
    }
    // Entropy and KL.
    assert!((p.entropy() - (-0.1 + 1.0 + LN_2PI)).abs() < 1e-12);
    let mut q = p.clone();
    assert!(p.kl_divergence(&mut q, obs.view()).abs() < 1e-15);
    q.log_std_mut()[0] += 0.3;
    let (s0, s1) = (-0.3f64, 0.0f64);
    let want = s1 - s0 + (2.0 * s0).exp() / (2.0 * (2.0 * s1).exp()) - 0.5;
    assert!((p.kl_divergence(&mut q, obs.view()) - want).abs() < 1e-12);
    // 1-D closed form with shifted means, checked by Monte Carlo-free formula.
    let mp = ndarray::array![[0.0], [1.0]];
    let mq = ndarray::array![[0.5], [0.0]];
    let kl = diag_gaussian_kl(mp.view(), &[0.0], mq.view(), &[f64::ln(2.0)]);
    let k = |dm: f64| f64::ln(2.0) + (1.0 + dm * dm) / 8.0 - 0.5;
    assert!((kl - 0.5 * (k(0.5) + k(1.0))).abs() < 1e-14);
    // approx_kl is non-negative and second-order small.
    let new = lp.mapv(|l| l + 0.01);
    let ak = approx_kl(lp.view(), new.view());
    assert!(ak > 0.0 && (ak - (0.01f64.exp() - 1.0 - 0.01)).abs() < 1e-12);
}

#[test]
fn value_forward_and_predict_into() {
    let mut r = rng(13);
    let mut v = ValueNet::<f32>::new(30, &[64, 64], Activation::Tanh, &mut r).unwrap();
    v.reserve(64);
    let obs = randn(&mut r, (16, 30), 1.0).mapv(|x| x as f32);
    let vals = v.forward(obs.view()).to_owned();
    let mut out = Array1::zeros(16);
    v.predict_into(obs.view(), out.view_mut());
    assert_eq!(vals, out);
    assert_eq!(v.capacity(), 64);
    assert!(ValueNet::from_mlp(
        Mlp::<f32>::zeros(MlpSpec::new(
            vec![3, 2],
            Activation::Tanh,
            Activation::Identity
        ))
        .unwrap()
    )
    .is_err());
}

// ---------------------------------------------------------------- model files

fn layout(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("obs_{i}")).collect()
}

struct Trained {
    policy: GaussianPolicy<f32>,
    value: ValueNet<f32>,
    cost: ValueNet<f32>,
    norm: RunningMeanStd,
    adam: Adam<f32>,
}

fn trained(seed: u64) -> (Trained, ChaCha8Rng) {
    let mut r = rng(seed);
    let spec = MlpSpec::new(vec![6, 16, 16, 2], Activation::Tanh, Activation::Identity);
    let policy = GaussianPolicy::<f32>::new(spec, -0.5, &mut r).unwrap();
    let value = ValueNet::<f32>::new(6, &[16, 16], Activation::Tanh, &mut r).unwrap();
    let cost = ValueNet::<f32>::new(6, &[8], Activation::Relu, &mut r).unwrap();
    let mut norm = RunningMeanStd::new(6);
    norm.update(randn(&mut r, (100, 6), 3.0).view());
    let adam = Adam::new(policy.num_params(), 3e-4, 1e-5);
    (
        Trained {
            policy,
            value,
            cost,
            norm,
            adam,
        },
        r,
    )
}

fn minibatch(
    t: &mut Trained,
    r: &mut ChaCha8Rng,
) -> (Array2<f32>, Array2<f32>, Array1<f32>, Array1<f32>) {
    let mut obs = randn(r, (32, 6), 2.0).mapv(|x| x as f32);
    t.norm.normalize(obs.view_mut());
    let mut act = Array2::zeros((32, 2));
    let mut lp = Array1::zeros(32);
    t.policy
        .act_rng(obs.view(), r, act.view_mut(), lp.view_mut());
    let adv = randn1(r, 32, 1.0).mapv(|x| x as f32);
    (obs, act, lp.mapv(|l| l + 0.05), adv)
}

fn ppo_step(t: &mut Trained, mb: &(Array2<f32>, Array2<f32>, Array1<f32>, Array1<f32>)) {
    t.policy.zero_grad();
    t.policy.ppo_loss_and_grad(
        mb.0.view(),
        mb.1.view(),
        mb.2.view(),
        mb.3.view(),
        0.2,
        0.01,
    );
    clip_grad_norm(t.policy.grads_mut(), 0.5);
    t.adam.step_model(&mut t.policy);
}

fn model_of(t: &Trained) -> ModelFile {
    ModelFile::new(&t.policy, &t.norm, layout(6))
        .unwrap()
        .with_value(&t.value)
        .unwrap()
        .with_cost_value(&t.cost)
        .unwrap()
        .with_extra(serde_json::json!({ "pi_adam": t.adam.state(), "epoch": 3 }))
}

#[test]
fn save_load_gives_identical_outputs() {
    let (mut t, mut r) = trained(20);
    let mb = minibatch(&mut t, &mut r);
    ppo_step(&mut t, &mb);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.json");
    let model = model_of(&t);
    model.save(&path).unwrap();
    let loaded = ModelFile::load(&path).unwrap();
    assert_eq!(loaded, model);
    assert_eq!(loaded.obs_layout, layout(6));
    assert_eq!(loaded.extra["epoch"], 3);
    let mut p2: GaussianPolicy<f32> = loaded.policy().unwrap();
    let mut v2: ValueNet<f32> = loaded.value().unwrap().unwrap();
    let mut c2: ValueNet<f32> = loaded.cost_value().unwrap().unwrap();
    let n2 = loaded.normalizer().unwrap();
    assert_eq!(p2.params(), t.policy.params());
    assert_eq!(n2, t.norm);
    let raw = randn(&mut r, (20, 6), 2.0).mapv(|x| x as f32);
    let (mut o1, mut o2) = (raw.clone(), raw.clone());
    t.norm.normalize(o1.view_mut());
    n2.normalize(o2.view_mut());
    assert_eq!(o1, o2);
    assert_eq!(
        t.policy.mean_action(o1.view()).to_owned(),
        p2.mean_action(o2.view()).to_owned()
    );
    assert_eq!(
        t.value.forward(o1.view()).to_owned(),
        v2.forward(o2.view()).to_owned()
    );
    assert_eq!(
        t.cost.forward(o1.view()).to_owned(),
        c2.forward(o2.view()).to_owned()
    );
    let noise = randn(&mut r, (20, 2), 1.0).mapv(|x| x as f32);
    let (mut a1, mut a2) = (Array2::zeros((20, 2)), Array2::zeros((20, 2)));
    let (mut l1, mut l2) = (Array1::zeros(20), Array1::zeros(20));
    t.policy
        .act(o1.view(), noise.view(), a1.view_mut(), l1.view_mut());
    p2.act(o2.view(), noise.view(), a2.view_mut(), l2.view_mut());
    assert_eq!((a1, l1), (a2, l2));
    // Overwriting is atomic: no temporary files left behind.
    model.save(&path).unwrap();
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("model.json")]);
}

#[test]
fn resume_after_save_matches_uninterrupted_training() {
    let (mut t, mut r) = trained(21);
    for _ in 0..3 {
        let mb = minibatch(&mut t, &mut r);
        ppo_step(&mut t, &mb);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.json");
    model_of(&t).save(&path).unwrap();
    let mb = minibatch(&mut t, &mut r);
    ppo_step(&mut t, &mb);

    let loaded = ModelFile::load(&path).unwrap();
    let state: AdamState = serde_json::from_value(loaded.extra["pi_adam"].clone()).unwrap();
    let mut t2 = Trained {
        policy: loaded.policy().unwrap(),
        value: loaded.value().unwrap().unwrap(),
        cost: loaded.cost_value().unwrap().unwrap(),
        norm: loaded.normalizer().unwrap(),
        adam: Adam::from_state(&state).unwrap(),
    };
    ppo_step(&mut t2, &mb);
    assert_eq!(t2.policy.params(), t.policy.params());
    assert_eq!(t2.adam.m(), t.adam.m());
    assert_eq!(t2.adam.steps(), 4);
}

fn valid_json() -> Vec<u8> {
    let (t, _) = trained(22);
    model_of(&t).to_json().unwrap().into_bytes()
}

fn load_bytes(b: &[u8]) -> Result<ModelFile, NetsError> {
    ModelFile::from_json_bytes(b, Path::new("fuzz/model.json"))
}

#[test]
fn fuzzed_and_truncated_files_give_errors_not_panics() {
    let good = valid_json();
    assert!(load_bytes(&good).is_ok());
    let mut r = rng(23);
    let end = good.iter().rposition(|&b| b == b'}').unwrap();
    // Truncations: every cut before the final brace is an error.
    for _ in 0..300 {
        let cut = (r.next_u64() % good.len() as u64) as usize;
        let res = load_bytes(&good[..cut]);
        if cut <= end {
            let e = res.expect_err("truncated file accepted");
            assert!(e.to_string().contains("fuzz/model.json"), "{e}");
        }
    }
    // Byte mutations: anything may happen except a panic; accepted files must be usable.
    const SPECIAL: &[u8] = b"[]{},:\"-+.eE0123456789 \nnull";
    let (mut ok, mut err) = (0, 0);
    let obs = Array2::<f32>::ones((3, 6));
    for k in 0..1500 {
        let mut bytes = good.clone();
        let n_mut = 1 + (r.next_u64() % 4) as usize;
        for _ in 0..n_mut {
            let i = (r.next_u64() % bytes.len() as u64) as usize;
            bytes[i] = if k % 2 == 0 {
                SPECIAL[(r.next_u64() % SPECIAL.len() as u64) as usize]
            } else {
                r.next_u64() as u8
            };
        }
        if k % 5 == 0 {
            let cut = (r.next_u64() % bytes.len() as u64) as usize;
            bytes.truncate(cut);
        }
        match load_bytes(&bytes) {
            Ok(m) => {
                ok += 1;
                let mut p: GaussianPolicy<f32> = m.policy().unwrap();
                let v = m.value::<f32>().unwrap();
                let mut o = obs.clone();
                m.normalizer().unwrap().normalize(o.view_mut());
                let a = p.mean_action(o.view());
                assert_eq!(a.dim(), (3, 2));
                if let Some(mut v) = v {
                    v.forward(o.view());
                }
            }
            Err(e) => {
                err += 1;
                assert!(e.to_string().contains("fuzz/model.json"), "{e}");
            }
        }
    }
    assert!(err > 500, "only {err} of 1500 mutations rejected");
    assert!(ok > 0, "no mutation survived (digits in weights should)");
}

#[test]
fn damaged_files_give_specific_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.json");
    let good: serde_json::Value = serde_json::from_slice(&valid_json()).unwrap();
    let write_load = |v: &serde_json::Value| {
        std::fs::write(&path, serde_json::to_vec(v).unwrap()).unwrap();
        let e = ModelFile::load(&path).expect_err("damaged file accepted");
        assert!(e.to_string().contains("bad.json"), "{e}");
        e
    };
    let mut v = good.clone();
    v["format_version"] = serde_json::json!(2);
    assert!(matches!(write_load(&v), NetsError::Version { ref found, .. } if found == "2"));
    let mut v = good.clone();
    v.as_object_mut().unwrap().remove("format_version");
    assert!(matches!(write_load(&v), NetsError::Version { ref found, .. } if found == "missing"));
    let mut v = good.clone();
    v["policy"]["mean_net"]["layers"][1]["weight"]
        .as_array_mut()
        .unwrap()
        .pop();
    let e = write_load(&v);
    assert!(
        matches!(e, NetsError::Invalid { .. })
            && e.to_string().contains("policy.mean_net.layers[1].weight"),
        "{e}"
    );
    let mut v = good.clone();
    v["policy"]["mean_net"]["layers"][0]["weight"][2][1] = serde_json::json!(1e39);
    let e = write_load(&v);
    assert!(
        e.to_string().contains("weight[2][1]") && e.to_string().contains("f32 range"),
        "{e}"
    );
    let mut v = good.clone();
    v["policy"]["mean_net"]["sizes"] = serde_json::json!([6, 16, 15, 2]);
    assert!(matches!(write_load(&v), NetsError::Invalid { .. }));
    let mut v = good.clone();
    v["value"]["sizes"][0] = serde_json::json!(5);
    assert!(matches!(write_load(&v), NetsError::Invalid { .. }));
    let mut v = good.clone();
    v["normalizer"]["var"][3] = serde_json::json!(-1.0);
    assert!(matches!(write_load(&v), NetsError::Invalid { .. }));
    let mut v = good.clone();
    v["obs_layout"].as_array_mut().unwrap().pop();
    assert!(write_load(&v).to_string().contains("obs_layout"));
    let mut v = good.clone();
    v["policy"]["log_std"] = serde_json::json!("wide");
    assert!(matches!(write_load(&v), NetsError::Parse { .. }));
    // Non-finite literals are not JSON.
    let text = String::from_utf8(valid_json()).unwrap().replacen(
        "\"log_std\": [\n      ",
        "\"log_std\": [\n      NaN, ",
        1,
    );
    std::fs::write(&path, text).unwrap();
    assert!(matches!(
        ModelFile::load(&path),
        Err(NetsError::Parse { .. })
    ));
    std::fs::write(&path, b"").unwrap();
    assert!(matches!(
        ModelFile::load(&path),
        Err(NetsError::Parse { .. })
    ));
    std::fs::write(&path, [0xff, 0xfe, 0x00]).unwrap();
    assert!(matches!(
        ModelFile::load(&path),
        Err(NetsError::Parse { .. })
    ));
    let missing = dir.path().join("missing.json");
    let e = ModelFile::load(&missing).unwrap_err();
    assert!(matches!(e, NetsError::Io { .. }) && e.to_string().contains("missing.json"));
    // Non-finite weights are refused at save time, leaving the old file alone.
    let (mut t, _) = trained(24);
    let ok_path = dir.path().join("ok.json");
    model_of(&t).save(&ok_path).unwrap();
    let before = std::fs::read(&ok_path).unwrap();
    let mut m = model_of(&t);
    m.policy.log_std[0] = f64::NAN;
    let e = m.save(&ok_path).unwrap_err();
    assert!(
        e.to_string().contains("ok.json") && e.to_string().contains("log_std[0]"),
        "{e}"
    );
    assert_eq!(std::fs::read(&ok_path).unwrap(), before);
    t.policy.params_mut()[0] = f32::INFINITY;
    assert!(ModelFile::new(&t.policy, &t.norm, layout(6)).is_err());
    assert!(ModelFile::new(&t.policy, &t.norm, layout(5)).is_err());
}

#[test]
fn inference_workspace_is_reused() {
    let (mut t, mut r) = trained(25);
    t.policy.reserve(64);
    let mut act = Array2::zeros((64, 2));
    let mut lp = Array1::zeros(64);
    let obs = randn(&mut r, (64, 6), 1.0).mapv(|x| x as f32);
    for n in [64, 16, 1, 0, 33] {
        let rows = Slice::from(..n);
        t.policy.act_rng(
            obs.slice_axis(Axis(0), rows),
            &mut r,
            act.slice_axis_mut(Axis(0), rows),
            lp.slice_axis_mut(Axis(0), rows),
        );
        assert!(lp.slice_axis(Axis(0), rows).iter().all(|l| l.is_finite()));
    }
    assert_eq!(t.policy.capacity(), 64);
    // Non-contiguous (column-sliced) inputs are accepted.
    let wide = randn(&mut r, (8, 12), 1.0).mapv(|x| x as f32);
    let strided = wide.slice_axis(Axis(1), Slice::new(0, None, 2));
    let contiguous = strided.to_owned();
    let a = t.policy.mean_action(strided).to_owned();
    assert_eq!(a, t.policy.mean_action(contiguous.view()).to_owned());
}

/// The chunked (data-parallel) forms give the whole-minibatch loss and gradient up to the
/// reassociation of the row sums: the only difference is the order in which rows are added.
#[test]
fn chunked_losses_match_the_whole_minibatch() {
    let mut r = rng(31);
    let spec = MlpSpec::new(vec![30, 64, 64, 4], Activation::Tanh, Activation::Identity);
    let mut p = GaussianPolicy::<f32>::with_gains(spec, -0.3, 1.4, 1.0, &mut r).unwrap();
    let n = 70;
    let obs = randn(&mut r, (n, 30), 1.0).mapv(|v| v as f32);
    let mut act = Array2::zeros((n, 4));
    let mut lp = Array1::zeros(n);
    p.act_rng(obs.view(), &mut r, act.view_mut(), lp.view_mut());
    let old = lp.mapv(|l| l + 0.05);
    let adv = randn1(&mut r, n, 1.0).mapv(|v| v as f32);
    let (clip, ent) = (0.2f32, 0.01f32);
    p.zero_grad();
    let whole = p.ppo_loss_and_grad(obs.view(), act.view(), old.view(), adv.view(), clip, ent);
    let want = p.grads().to_vec();
    let mut sums = PpoSums::default();
    let mut total = vec![0.0f32; p.num_params()];
    let mut ws = p.workspace();
    for rows in parallel::chunk_ranges(n, 32) {
        let mut g = vec![0.0f32; p.num_params()];
        let batch = PpoBatch {
            obs: obs.slice_axis(Axis(0), Slice::from(rows.clone())),
            actions: act.slice_axis(Axis(0), Slice::from(rows.clone())),
            old_logp: old.slice_axis(Axis(0), Slice::from(rows.clone())),
            adv: adv.slice_axis(Axis(0), Slice::from(rows)),
        };
        sums.add(&p.ppo_loss_and_grad_with(&mut ws, &mut g, batch, clip, 1.0 / n as f32));
        parallel::add_assign(&mut total, &g);
    }
    p.add_entropy_grad(&mut total, ent);
    let stats = sums.stats(f64::from(p.entropy()), f64::from(ent));
    assert_eq!(sums.rows, n);
    for (a, b) in [
        (stats.loss, whole.loss),
        (stats.approx_kl, whole.approx_kl),
        (stats.clip_frac, whole.clip_frac),
        (stats.ratio_mean, whole.ratio_mean),
    ] {
        assert!((a - b).abs() < 1e-9, "{stats:?} vs {whole:?}");
    }
    let scale = want.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    assert!(scale > 1e-3);
    for (i, (a, b)) in total.iter().zip(&want).enumerate() {
        assert!((a - b).abs() <= 2e-6 * scale, "gradient {i}: {a} vs {b}");
    }

    let mut v = ValueNet::<f32>::new(30, &[64, 64], Activation::Tanh, &mut r).unwrap();
    let targets = randn1(&mut r, n, 2.0).mapv(|v| v as f32);
    v.zero_grad();
    let mse = v.value_loss_and_grad(obs.view(), targets.view(), 0.5);
    let want = v.grads().to_vec();
    let mut total = vec![0.0f32; v.num_params()];
    let mut sse = 0.0;
    let mut ws = v.workspace();
    for rows in parallel::chunk_ranges(n, 32) {
        let mut g = vec![0.0f32; v.num_params()];
        sse += v.value_loss_and_grad_with(
            &mut ws,
            &mut g,
            obs.slice_axis(Axis(0), Slice::from(rows.clone())),
            targets.slice_axis(Axis(0), Slice::from(rows)),
            0.5,
            n,
        );
        parallel::add_assign(&mut total, &g);
    }
    assert!((sse / n as f64 - mse).abs() < 1e-9 * mse.max(1.0));
    let scale = want.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    for (i, (a, b)) in total.iter().zip(&want).enumerate() {
        assert!(
            (a - b).abs() <= 2e-6 * scale,
            "critic gradient {i}: {a} vs {b}"
        );
    }
}

/// Inference is row-independent to the bit: actions and values of a chunk of rows are those
/// of the same rows in a larger batch (what sharding the rollout over environments relies on).
#[test]
fn inference_of_a_chunk_is_bit_identical_to_the_whole_batch() {
    let mut r = rng(32);
    let spec = MlpSpec::new(vec![30, 64, 64, 4], Activation::Tanh, Activation::Identity);
    let mut p = GaussianPolicy::<f32>::with_gains(spec, -0.3, 1.4, 1.0, &mut r).unwrap();
    let mut v = ValueNet::<f32>::new(30, &[64, 64], Activation::Tanh, &mut r).unwrap();
    let n = 16;
    let obs = randn(&mut r, (n, 30), 1.0).mapv(|v| v as f32);
    let noise = randn(&mut r, (n, 4), 1.0).mapv(|v| v as f32);
    let (mut act, mut lp) = (Array2::zeros((n, 4)), Array1::zeros(n));
    p.act(obs.view(), noise.view(), act.view_mut(), lp.view_mut());
    let values = v.forward(obs.view()).to_owned();
    let (mut pws, mut vws) = (p.workspace(), v.workspace());
    for rows in parallel::chunk_ranges(n, 5) {
        let sl = || Slice::from(rows.clone());
        let mut a = noise.slice_axis(Axis(0), sl()).to_owned();
        let mut l = Array1::zeros(rows.len());
        p.act_with(
            &mut pws,
            obs.slice_axis(Axis(0), sl()),
            a.view_mut(),
            l.view_mut(),
        );
        assert_eq!(a, act.slice_axis(Axis(0), sl()));
        assert_eq!(l, lp.slice_axis(Axis(0), sl()));
        let mut out = Array1::zeros(rows.len());
        v.predict_with(&mut vws, obs.slice_axis(Axis(0), sl()), out.view_mut());
        assert_eq!(out, values.slice_axis(Axis(0), sl()));
    }
}
