//! Tests of the robustness perturbations (`env.perturb`): known answers, determinism, resume.

use cppo_dynamics::HOVER_RPM;
use cppo_env::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Crossing without start noise.
fn base() -> EnvConfig {
    EnvConfig {
        start_noise: StartNoise {
            pos: 0.0,
            rpy: 0.0,
            vel: 0.0,
        },
        ..EnvConfig::default()
    }
}

/// Every effect on, at realistic strength.
fn everything() -> EnvConfig {
    let perturb = PerturbConfig {
        motor: MotorConfig {
            tau: 0.03,
            rate_limit: 2.0e5,
            ..MotorConfig::default()
        },
        action_delay: 1,
        action_delay_max: 0,
        airframe: AirframeConfig {
            distribution: SpreadKind::Normal,
            mass_spread: 0.05,
            inertia_spread: 0.1,
            kf_spread: 0.05,
            km_spread: 0.05,
            arm_spread: 0.02,
            ..AirframeConfig::default()
        },
        wind: WindConfig {
            speed: 1.0,
            speed_spread: 0.5,
            gust_sigma: 0.3,
            ..WindConfig::default()
        },
        obs_noise: ObsNoiseConfig {
            pos: 0.01,
            rpy: 0.01,
            vel: 0.03,
            rate: 0.05,
            bias_pos: 0.01,
            ..ObsNoiseConfig::default()
        },
    };
    EnvConfig {
        perturb,
        ..EnvConfig::default()
    }
}

fn actions(n: usize, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.random_range(-0.3f32..0.3)))
        .collect()
}

#[test]
fn default_is_off_and_leaves_no_trace() {
    let cfg = EnvConfig::default();
    assert!(cfg.perturb.is_off());
    let text = toml::to_string(&cfg).unwrap();
    assert!(!text.contains("perturb"), "{text}");
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(5, &mut obs);
    env.step(&[0.1, 0.0, 0.0, 0.0], &mut obs);
    let snap = serde_json::to_string(&env.snapshot()).unwrap();
    assert!(!snap.contains("perturb"), "{snap}");
    assert!(!env.perturbation().is_active());
    assert_eq!(env.world().external_force(0), None);
    assert!(!toml::to_string(&everything()).unwrap().is_empty());
    assert!(toml::to_string(&everything())
        .unwrap()
        .contains("[perturb.wind]"));
}

#[test]
fn inactive_settings_are_bit_identical_to_the_default() {
    // Settings that change nothing (a gust time without gusts, a spread of zero) are off.
    let mut cfg = base();
    cfg.perturb.wind.gust_tau = 3.0;
    cfg.perturb.airframe.distribution = SpreadKind::Normal;
    assert!(cfg.perturb.is_off());
    let mut a = NavEnv::new(&base()).unwrap();
    let mut b = NavEnv::new(&cfg).unwrap();
    let (mut oa, mut ob) = (vec![0.0; a.obs_dim()], vec![0.0; b.obs_dim()]);
    a.reset(1, &mut oa);
    b.reset(1, &mut ob);
    for act in actions(100, 2) {
        let ia = a.step(&act, &mut oa);
        let ib = b.step(&act, &mut ob);
        assert_eq!(ia, ib);
        assert_eq!(oa, ob);
        if ia.terminated {
            break;
        }
    }
}

#[test]
fn same_seed_same_perturbations_other_seed_other_ones() {
    let cfg = everything();
    let mut a = NavEnv::new(&cfg).unwrap();
    let mut b = NavEnv::new(&cfg).unwrap();
    let (mut oa, mut ob) = (vec![0.0; a.obs_dim()], vec![0.0; b.obs_dim()]);
    a.reset(42, &mut oa);
    b.reset(42, &mut ob);
    assert_eq!(oa, ob);
    assert_eq!(a.perturbation().factors(), b.perturbation().factors());
    assert_eq!(a.world().params(), b.world().params());
    assert_eq!(a.world().external_force(0), b.world().external_force(0));
    for act in actions(60, 3) {
        assert_eq!(a.step(&act, &mut oa), b.step(&act, &mut ob));
        assert_eq!(oa, ob);
    }
    b.reset(43, &mut ob);
    assert_ne!(a.perturbation().factors(), b.perturbation().factors());
    assert_ne!(a.world().external_force(0), b.world().external_force(0));
    // The layout and start noise of stream 0 do not depend on the perturbations.
    let mut plain = NavEnv::new(&EnvConfig::default()).unwrap();
    let mut op = vec![0.0; plain.obs_dim()];
    plain.reset(42, &mut op);
    a.reset(42, &mut oa);
    assert_eq!(plain.drone().pos, a.drone().pos);
}

#[test]
fn airframe_factors_stay_in_range_and_hover_follows_the_nominal_airframe() {
    let mut cfg = base();
    cfg.perturb.airframe.mass_scale = 1.1;
    cfg.perturb.airframe.mass_spread = 0.05;
    cfg.perturb.airframe.kf_spread = 0.1;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for seed in 0..200 {
        env.reset(seed, &mut obs);
        let f = env.perturbation().factors();
        assert!(f[0] >= 1.1 * 0.95 && f[0] <= 1.1 * 1.05, "{f:?}");
        assert!(f[2] >= 0.9 && f[2] <= 1.1, "{f:?}");
        assert_eq!([f[1], f[3], f[4]], [1.0; 3]);
        lo = lo.min(f[0]);
        hi = hi.max(f[0]);
        let p = *env.world().params();
        assert_eq!(p.mass, 0.027 * f[0]);
        // The command for a = 0 is the nominal hover RPM, not the true airframe's.
        assert_eq!(env.action_to_rpm(&[0.0; 4]), [HOVER_RPM; 4]);
        let ratio = p.hover_rpm() / HOVER_RPM;
        assert!((ratio - (f[0] / f[2]).sqrt()).abs() < 1e-12);
    }
    assert!(lo < 1.06 && hi > 1.14, "{lo} {hi}");
    // A heavier drone at the nominal hover command sinks.
    let mut cfg = base();
    cfg.perturb.airframe.mass_scale = 1.2;
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    for _ in 0..10 {
        env.step(&[0.0; 4], &mut obs);
    }
    // a = g (1/1.2 − 1), z = 1 + a t²/2 at t = 1/3 s (up to Bullet's damping).
    let expect = 1.0 + 0.5 * 9.8 * (1.0 / 1.2 - 1.0) / 9.0;
    let z = env.drone().pos[2];
    assert!((z - expect).abs() < 0.005, "{z} vs {expect}");
}

#[test]
fn constant_wind_pushes_with_f_over_m() {
    let mut cfg = base();
    cfg.perturb.wind.speed = 2.0;
    let mut windy = NavEnv::new(&cfg).unwrap();
    let mut calm = NavEnv::new(&base()).unwrap();
    let mut obs = vec![0.0; windy.obs_dim()];
    windy.reset(7, &mut obs);
    calm.reset(7, &mut obs);
    let f = windy.world().external_force(0).unwrap();
    let w = windy.perturbation().wind_velocity();
    assert!(((w[0] * w[0] + w[1] * w[1]).sqrt() - 2.0).abs() < 1e-12);
    assert_eq!(w[2], 0.0);
    assert!((f[0] - 2.0 * perturb::WIND_COEFF_XY * w[0] / 2.0).abs() < 1e-15);
    windy.step(&[0.0; 4], &mut obs);
    calm.step(&[0.0; 4], &mut obs);
    // One control step (1/30 s): Δv = F/m · t up to Bullet's velocity damping (≈ 4 % of v).
    for i in 0..2 {
        let dv = windy.drone().vel[i] - calm.drone().vel[i];
        let expect = f[i] / 0.027 / 30.0;
        assert!(
            (dv - expect).abs() < 0.01 * expect.abs() + 1e-12,
            "{i}: {dv} vs {expect}"
        );
    }
}

#[test]
fn gusts_and_noise_have_the_configured_sigma() {
    let mut cfg = base();
    cfg.perturb.wind.gust_sigma = 0.4;
    cfg.perturb.obs_noise.pos = 0.02;
    cfg.perturb.obs_noise.rate = 0.1;
    // Tilt-proof: no crash ends these episodes early in 30 steps of hover.
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    let (mut gust, mut pos, mut rate) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..300 {
        env.reset(seed, &mut obs);
        for _ in 0..30 {
            env.step(&[0.0; 4], &mut obs);
            let d = env.drone();
            gust.push(env.perturbation().wind_velocity()[0]);
            pos.push(obs[0] as f64 - d.pos[0]);
            rate.push(obs[9] as f64 - d.ang_vel[0]);
        }
    }
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        ((v.iter().map(|x| (x - m) * (x - m)).sum::<f64>()) / (v.len() - 1) as f64).sqrt()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // 9000 samples: σ's standard error is 0.75 %; the gusts are correlated within an episode
    // (300 episodes of 1 s with τ = 0.5 s), so their tolerance is wider.
    assert!((sd(&pos) / 0.02 - 1.0).abs() < 0.04, "{}", sd(&pos));
    assert!((sd(&rate) / 0.1 - 1.0).abs() < 0.04, "{}", sd(&rate));
    assert!(mean(&pos).abs() < 0.001, "{}", mean(&pos));
    assert!((sd(&gust) / 0.4 - 1.0).abs() < 0.12, "{}", sd(&gust));
    // The biases are per episode: constant within one.
    let mut cfg = base();
    cfg.perturb.obs_noise.bias_vel = 0.05;
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(3, &mut obs);
    let b = env.perturbation().obs_offset()[6];
    assert!(b != 0.0);
    for _ in 0..5 {
        env.step(&[0.0; 4], &mut obs);
        assert_eq!(env.perturbation().obs_offset()[6], b);
    }
}

#[test]
fn action_delay_shifts_the_commands() {
    let mut cfg = base();
    cfg.perturb.action_delay = 2;
    let mut late = NavEnv::new(&cfg).unwrap();
    let mut now = NavEnv::new(&base()).unwrap();
    let mut obs = vec![0.0; now.obs_dim()];
    late.reset(1, &mut obs);
    now.reset(1, &mut obs);
    let acts = actions(40, 5);
    // The undelayed env gets two hover steps first, then the same actions.
    now.step(&[0.0; 4], &mut obs);
    now.step(&[0.0; 4], &mut obs);
    for (k, a) in acts.iter().enumerate() {
        // `late` has now flown hover, hover, a_0, …, a_{k−2}.
        late.step(a, &mut obs);
        if k >= 2 {
            now.step(&acts[k - 2], &mut obs);
            assert_eq!(late.drone(), now.drone(), "step {k}");
        }
    }
}

#[test]
fn motor_lag_starts_at_hover_and_lags_the_command() {
    let mut cfg = base();
    cfg.perturb.motor.tau = 0.05;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(0, &mut obs);
    assert_eq!(env.drone().last_rpm, [HOVER_RPM; 4]);
    env.step(&[1.0; 4], &mut obs);
    let target = HOVER_RPM * 1.05;
    let expect = target - (target - HOVER_RPM) * (-(1.0 / 30.0) / 0.05f64).exp();
    for r in env.drone().last_rpm {
        assert!((r - expect).abs() < 1e-6, "{r} vs {expect}");
    }
}

#[test]
fn resume_from_a_snapshot_is_byte_exact() {
    let cfg = everything();
    let mut venv = VecEnv::new(&cfg, 5, 11).unwrap();
    venv.reset();
    let acts = actions(400, 8);
    let flat = |k: usize| -> Vec<f32> { (0..5).flat_map(|i| acts[(k + 13 * i) % 400]).collect() };
    for k in 0..150 {
        venv.step(&flat(k));
    }
    let snap = venv.snapshot();
    let json = serde_json::to_string(&snap).unwrap();
    let back: VecEnvSnapshot = serde_json::from_str(&json).unwrap();
    assert_eq!(back, snap);
    let mut resumed = VecEnv::new(&cfg, 5, 999).unwrap();
    resumed.restore(&back).unwrap();
    assert_eq!(resumed.observations(), venv.observations());
    for k in 150..400 {
        venv.step(&flat(k));
        resumed.step(&flat(k));
        assert_eq!(resumed.observations(), venv.observations(), "step {k}");
        assert_eq!(resumed.rewards(), venv.rewards());
        assert_eq!(resumed.infos(), venv.infos());
    }
    // A snapshot with perturbation state does not fit an unperturbed env, and vice versa.
    let mut plain = VecEnv::new(&EnvConfig::default(), 5, 11).unwrap();
    assert!(plain.restore(&back).is_err());
    let plain_snap = plain.snapshot();
    assert!(resumed.restore(&plain_snap).is_err());
    // A checkpoint whose streams were drawn by the Box–Muller sampler (no `normals` field)
    // cannot be resumed by this one: it is refused, with the reason.
    let tag = format!(",\"normals\":\"{NORMAL_SAMPLER}\"");
    assert!(json.contains(&tag));
    let old: VecEnvSnapshot = serde_json::from_str(&json.replace(&tag, "")).unwrap();
    let err = resumed.restore(&old).unwrap_err();
    assert!(err.contains("Box–Muller"), "{err}");
}

/// The first normal variates of one stream, pinned: a change of sampler (or of `rand_distr`'s
/// ziggurat) changes every perturbation stream and must be a deliberate one.
#[test]
fn the_normal_sampler_draws_the_pinned_values() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let got: Vec<f64> = (0..4).map(|_| standard_normal(&mut rng)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut block = [0.0; 4];
    fill_standard_normal(&mut rng, &mut block);
    let pinned = [
        0.4103573118885297,
        0.4328637924044802,
        0.5287201978911036,
        0.6065816233654585,
    ];
    assert_eq!(got, pinned);
    // No draw of these four missed its rectangle, so the block gives the same values.
    assert_eq!(block, pinned);
}

#[test]
fn the_normal_sampler_has_the_normal_moments_and_tails() {
    // 2·10⁶ samples, one at a time and in blocks of 12 (the observation noise's): mean 0 and
    // variance 1 within 5 standard errors, kurtosis 3 (±0.03, ≈ 5 standard errors), and the
    // two-sided tail masses beyond 1, 2, 3 and the ziggurat's base edge 3.44 within 5 %
    // (10 % beyond 3.44, 2300 expected) of Φ's.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 2_000_000;
    let mut x = Vec::with_capacity(n);
    let mut block = [0.0; 12];
    while x.len() < n {
        if x.len() % 24 == 0 {
            x.push(standard_normal(&mut rng));
        } else {
            fill_standard_normal(&mut rng, &mut block);
            x.extend_from_slice(&block);
        }
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64;
    let kurt = x.iter().map(|v| (v - m).powi(4)).sum::<f64>() / x.len() as f64 / (var * var);
    let se = 1.0 / (x.len() as f64).sqrt();
    assert!(m.abs() < 5.0 * se, "mean {m}");
    assert!((var - 1.0).abs() < 5.0 * 2f64.sqrt() * se, "variance {var}");
    assert!((kurt - 3.0).abs() < 0.03, "kurtosis {kurt}");
    for (t, tail, tol) in [
        (1.0, 0.317_310_507_862_914, 0.05),
        (2.0, 0.045_500_263_896_358, 0.05),
        (3.0, 0.002_699_796_063_260, 0.05),
        (3.442_619_855_899, 0.000_575_902_5, 0.10),
    ] {
        let got = x.iter().filter(|v| v.abs() > t).count() as f64 / x.len() as f64;
        assert!(
            (got / tail - 1.0).abs() < tol,
            "P(|x| > {t}) = {got} vs {tail}"
        );
    }
}

#[test]
fn batched_steps_match_one_by_one_with_every_effect() {
    let cfg = everything();
    let mut many: Vec<NavEnv> = (0..6).map(|_| NavEnv::new(&cfg).unwrap()).collect();
    let mut one = many.clone();
    let d = many[0].obs_dim();
    let mut obs_many = vec![0.0; 6 * d];
    let mut obs_one = vec![0.0; 6 * d];
    for (i, (a, b)) in many.iter_mut().zip(one.iter_mut()).enumerate() {
        a.reset(i as u64, &mut obs_many[i * d..(i + 1) * d]);
        b.reset(i as u64, &mut obs_one[i * d..(i + 1) * d]);
    }
    let mut infos = vec![StepInfo::default(); 6];
    for k in 0..60 {
        let acts: Vec<f32> = actions(6, k).into_iter().flatten().collect();
        NavEnv::step_many(&mut many, &acts, &mut obs_many, &mut infos);
        for (i, e) in one.iter_mut().enumerate() {
            let info = e.step(&acts[i * 4..i * 4 + 4], &mut obs_one[i * d..(i + 1) * d]);
            assert_eq!(info, infos[i], "step {k} env {i}");
        }
        assert_eq!(obs_many, obs_one);
    }
}

/// `VecEnv::shards` stepped shard by shard, in any order (here: runs of 3, last first, as
/// threads might finish them), is `VecEnv::step` to the bit, episode restarts included.
#[test]
fn vec_env_shards_step_bit_for_bit_like_one_batch() {
    let cfg = everything();
    let n = 7;
    let mut whole = VecEnv::new(&cfg, n, 11).unwrap();
    whole.reset();
    let mut sharded = whole.clone();
    let mut restarts = 0;
    for k in 0..150 {
        let acts: Vec<f32> = actions(n, k).into_iter().flatten().collect();
        whole.step(&acts);
        let mut shards: Vec<VecEnvShard<'_>> = sharded.shards(3).collect();
        assert_eq!(
            shards.iter().map(|s| s.len()).collect::<Vec<_>>(),
            [3, 3, 1]
        );
        for (i, shard) in shards.iter_mut().enumerate().rev() {
            shard.step(&acts[i * 3 * 4..(i * 3 + shard.len()) * 4]);
        }
        let bits = |v: &VecEnv| {
            let f = |x: &[f32]| x.iter().map(|y| y.to_bits()).collect::<Vec<_>>();
            (
                f(v.observations()),
                f(v.final_observations()),
                f(v.rewards()),
                f(v.costs()),
            )
        };
        assert_eq!(bits(&whole), bits(&sharded), "step {k}");
        assert_eq!(whole.terminated(), sharded.terminated());
        assert_eq!(whole.truncated(), sharded.truncated());
        assert_eq!(whole.infos(), sharded.infos());
        restarts += whole.terminated().iter().filter(|&&t| t).count();
    }
    assert!(restarts > 0, "some episodes ended and restarted");
}

#[test]
fn bad_settings_name_their_key() {
    type Edit = fn(&mut PerturbConfig);
    let cases: [(Edit, &str); 7] = [
        (|p| p.motor.tau = -0.1, "perturb.motor.tau"),
        (
            |p| p.motor.rate_limit = f64::NAN,
            "perturb.motor.rate_limit",
        ),
        (|p| p.action_delay = 1000, "perturb.action_delay"),
        (
            |p| p.airframe.mass_scale = 0.0,
            "perturb.airframe.mass_scale",
        ),
        (|p| p.airframe.kf_spread = 1.5, "perturb.airframe.kf_spread"),
        (|p| p.wind.gust_tau = 0.0, "perturb.wind.gust_tau"),
        (|p| p.obs_noise.vel = -1.0, "perturb.obs_noise.vel"),
    ];
    for (f, key) in cases {
        let mut cfg = EnvConfig::default();
        f(&mut cfg.perturb);
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("env.{key}")), "{e}");
        assert!(NavEnv::new(&cfg).is_err());
    }
    // Normal spreads above 1/3 could make a factor negative.
    let mut cfg = EnvConfig::default();
    cfg.perturb.airframe.distribution = SpreadKind::Normal;
    cfg.perturb.airframe.mass_spread = 0.4;
    assert!(cfg.validate().is_err());
    // Unknown keys are refused by the parser.
    let bad = "[perturb.wind]\nspeeed = 1.0\n";
    assert!(toml::from_str::<EnvConfig>(bad).is_err());
}

/// `everything()` with its airframe centres at 1 and the start noise of `base()`.
fn everything_without_start_noise() -> EnvConfig {
    EnvConfig {
        start_noise: base().start_noise,
        ..everything()
    }
}

#[test]
fn difficulty_zero_is_the_nominal_episode_to_the_bit() {
    let cfg = everything_without_start_noise();
    let mut easy = NavEnv::new(&cfg).unwrap();
    easy.set_difficulty(0.0);
    let mut nominal = NavEnv::new(&base()).unwrap();
    let mut full = NavEnv::new(&cfg).unwrap();
    let d = nominal.obs_dim();
    let (mut oe, mut on, mut of) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
    for seed in [3u64, 4, 5] {
        easy.reset(seed, &mut oe);
        nominal.reset(seed, &mut on);
        full.reset(seed, &mut of);
        assert_eq!(oe, on, "seed {seed}: first observation");
        assert_ne!(of, on, "seed {seed}: the full perturbations change it");
        assert_eq!(easy.world().params(), nominal.world().params());
        assert_eq!(easy.world().config(), nominal.world().config());
        assert_eq!(easy.world().external_force(0), None);
        assert!(!easy.perturbation().delays_actions());
        assert_eq!(easy.perturbation().difficulty(), 0.0);
        for (k, act) in actions(40, seed).iter().enumerate() {
            let ie = easy.step(act, &mut oe);
            let i_n = nominal.step(act, &mut on);
            assert_eq!(ie, i_n, "seed {seed} step {k}");
            assert_eq!(oe, on, "seed {seed} step {k}");
            assert_eq!(easy.drone(), nominal.drone(), "seed {seed} step {k}");
            if ie.terminated || ie.truncated {
                break;
            }
        }
    }
}

#[test]
fn difficulty_scales_the_magnitudes_and_applies_at_reset() {
    let mut cfg = everything_without_start_noise();
    cfg.perturb.airframe.distribution = SpreadKind::Uniform;
    cfg.perturb.airframe.mass_spread = 0.2;
    cfg.perturb.action_delay = 2;
    let mut half = NavEnv::new(&cfg).unwrap();
    let mut full = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; half.obs_dim()];
    let mut delayed = 0;
    for seed in 0..200u64 {
        half.set_difficulty(0.5);
        half.reset(seed, &mut obs);
        full.reset(seed, &mut obs);
        // The same uniform u, half the spread.
        let (fh, ff) = (
            half.perturbation().factors()[0],
            full.perturbation().factors()[0],
        );
        assert!(((fh - 1.0) - 0.5 * (ff - 1.0)).abs() < 1e-12, "seed {seed}");
        assert!((fh - 1.0).abs() <= 0.1 + 1e-12);
        // Half the wind speed from the same draws (the gusts too).
        let (wh, wf) = (
            half.perturbation().wind_velocity(),
            full.perturbation().wind_velocity(),
        );
        for i in 0..3 {
            assert!((wh[i] - 0.5 * wf[i]).abs() < 1e-12, "seed {seed}");
        }
        // τ/2 and twice the rate limit.
        let m = half
            .world()
            .config()
            .motor
            .expect("a rotor model at d = 0.5");
        assert_eq!((m.tau, m.rate_limit), (0.015, 4.0e5));
        delayed += usize::from(half.perturbation().delays_actions());
        assert!(full.perturbation().delays_actions());
        // A new difficulty leaves the episode in progress alone.
        half.set_difficulty(1.0);
        assert_eq!(half.perturbation().difficulty(), 0.5);
        assert_eq!(half.world().config().motor, Some(m));
    }
    // The delay is on with probability d = 0.5: 100 ± 3σ (σ ≈ 7).
    assert!(
        (79..=121).contains(&delayed),
        "{delayed} of 200 episodes delayed"
    );
}

#[test]
fn resume_mid_episode_keeps_the_episode_difficulty() {
    let cfg = everything();
    let mut venv = VecEnv::new(&cfg, 5, 21).unwrap();
    venv.set_difficulty(0.3);
    venv.reset();
    let acts = actions(400, 9);
    let flat = |k: usize| -> Vec<f32> { (0..5).flat_map(|i| acts[(k + 7 * i) % 400]).collect() };
    for k in 0..150 {
        venv.step(&flat(k));
    }
    // Episodes in progress at 0.3, the next ones at 0.6.
    venv.set_difficulty(0.6);
    for k in 150..200 {
        venv.step(&flat(k));
    }
    let difficulties: Vec<f64> = venv
        .envs()
        .iter()
        .map(|e| e.perturbation().difficulty())
        .collect();
    assert!(difficulties.contains(&0.3) || difficulties.contains(&0.6));
    let snap = venv.snapshot();
    let json = serde_json::to_string(&snap).unwrap();
    assert!(json.contains("\"difficulty\""), "{json}");
    let back: VecEnvSnapshot = serde_json::from_str(&json).unwrap();
    assert_eq!(back, snap);
    let mut resumed = VecEnv::new(&cfg, 5, 999).unwrap();
    resumed.restore(&back).unwrap();
    resumed.set_difficulty(0.6);
    assert_eq!(resumed.observations(), venv.observations());
    for k in 200..400 {
        venv.step(&flat(k));
        resumed.step(&flat(k));
        assert_eq!(resumed.observations(), venv.observations(), "step {k}");
        assert_eq!(resumed.infos(), venv.infos(), "step {k}");
    }
    // At difficulty 1 the snapshot holds no difficulty: old checkpoints read the same.
    let mut full = VecEnv::new(&cfg, 2, 21).unwrap();
    full.reset();
    let text = serde_json::to_string(&full.snapshot()).unwrap();
    assert!(!text.contains("difficulty") && !text.contains("action_delay_on"));
}

#[test]
fn random_layouts_at_difficulty_zero_have_min_obstacles() {
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.random.min_obstacles = 2;
    let mut easy = NavEnv::new(&cfg).unwrap();
    easy.set_difficulty(0.0);
    let mut mid = NavEnv::new(&cfg).unwrap();
    mid.set_difficulty(0.5);
    let mut obs = vec![0.0; easy.obs_dim()];
    let mut seen = [false; 7];
    for seed in 0..200u64 {
        easy.reset(seed, &mut obs);
        assert_eq!(easy.layout().obstacles().len(), 2, "seed {seed}");
        mid.reset(seed, &mut obs);
        let n = mid.layout().obstacles().len();
        assert!((2..=4).contains(&n), "seed {seed}: {n}");
        seen[n] = true;
    }
    assert!(seen[2] && seen[3] && seen[4], "{seen:?}");
    for (lo, hi) in [(1, 6), (0, 6), (3, 3), (2, 5)] {
        let rc = RandomConfig {
            min_obstacles: lo,
            max_obstacles: hi,
            ..RandomConfig::default()
        };
        assert_eq!(max_obstacles_at(&rc, 1.0), hi);
        assert_eq!(max_obstacles_at(&rc, 0.0), lo);
    }
}

/// The latency ranges of `[env.perturb]`: τ from [0, 50 ms] and a delay of 0–2 steps per
/// episode, nothing else.
fn latency_ranges() -> EnvConfig {
    let mut cfg = base();
    cfg.perturb.motor.tau_max = 0.05;
    cfg.perturb.action_delay_max = 2;
    cfg
}

#[test]
fn latency_ranges_draw_each_episode_its_own_lag_and_delay() {
    let cfg = latency_ranges();
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    let mut taus = Vec::new();
    let mut delays = [0usize; 3];
    for seed in 0..300 {
        env.reset(seed, &mut obs);
        let p = env.perturbation();
        taus.push(p.episode_tau());
        delays[p.episode_delay()] += 1;
    }
    assert!(taus.iter().all(|t| (0.0..=0.05).contains(t)), "{taus:?}");
    let lo = taus.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = taus.iter().copied().fold(0.0, f64::max);
    assert!(
        lo < 0.005 && hi > 0.045,
        "uniform over the range: {lo} .. {hi}"
    );
    // Uniform over {0, 1, 2}: 100 expected each.
    assert!(
        delays.iter().all(|&n| (70..=130).contains(&n)),
        "{delays:?}"
    );
    // The same seed draws the same latency.
    env.reset(17, &mut obs);
    let first = (
        env.perturbation().episode_tau(),
        env.perturbation().episode_delay(),
    );
    env.reset(3, &mut obs);
    env.reset(17, &mut obs);
    let again = (
        env.perturbation().episode_tau(),
        env.perturbation().episode_delay(),
    );
    assert_eq!(first, again);
}

#[test]
fn a_drawn_latency_flies_like_the_same_latency_fixed() {
    let cfg = latency_ranges();
    let acts = actions(60, 4);
    for seed in [1, 2, 5, 9] {
        let mut ranged = NavEnv::new(&cfg).unwrap();
        let mut obs = vec![0.0; ranged.obs_dim()];
        ranged.reset(seed, &mut obs);
        let (tau, delay) = (
            ranged.perturbation().episode_tau(),
            ranged.perturbation().episode_delay(),
        );
        let mut fixed_cfg = base();
        fixed_cfg.perturb.motor.tau = tau;
        fixed_cfg.perturb.action_delay = delay as u32;
        let mut fixed = NavEnv::new(&fixed_cfg).unwrap();
        let mut obs_fixed = vec![0.0; fixed.obs_dim()];
        fixed.reset(seed, &mut obs_fixed);
        assert_eq!(obs, obs_fixed, "seed {seed}: first observation");
        for (k, a) in acts.iter().enumerate() {
            let i = ranged.step(a, &mut obs);
            let j = fixed.step(a, &mut obs_fixed);
            assert_eq!(ranged.drone(), fixed.drone(), "seed {seed} step {k}");
            assert_eq!(i, j, "seed {seed} step {k}");
            if i.terminated {
                break;
            }
        }
    }
}

#[test]
fn resume_with_latency_ranges_is_byte_exact() {
    let mut cfg = everything();
    cfg.perturb.motor.tau_max = 0.05;
    cfg.perturb.action_delay_max = 2;
    let mut venv = VecEnv::new(&cfg, 5, 31).unwrap();
    venv.reset();
    let acts = actions(400, 12);
    let flat = |k: usize| -> Vec<f32> { (0..5).flat_map(|i| acts[(k + 11 * i) % 400]).collect() };
    for k in 0..170 {
        venv.step(&flat(k));
    }
    let json = serde_json::to_string(&venv.snapshot()).unwrap();
    assert!(
        json.contains("\"tau\""),
        "the episode's lag is in the snapshot"
    );
    let back: VecEnvSnapshot = serde_json::from_str(&json).unwrap();
    let mut resumed = VecEnv::new(&cfg, 5, 999).unwrap();
    resumed.restore(&back).unwrap();
    for k in 170..400 {
        venv.step(&flat(k));
        resumed.step(&flat(k));
        assert_eq!(resumed.observations(), venv.observations(), "step {k}");
        assert_eq!(resumed.infos(), venv.infos(), "step {k}");
    }
    // Without the ranges the snapshot does not fit.
    let mut fixed = VecEnv::new(&everything(), 5, 31).unwrap();
    assert!(fixed.restore(&back).is_err());
}

#[test]
fn latency_ranges_below_their_base_name_their_key() {
    let mut cfg = base();
    cfg.perturb.motor.tau = 0.03;
    cfg.perturb.motor.tau_max = 0.02;
    let msg = cfg.validate().unwrap_err().to_string();
    assert!(
        msg.contains("env.perturb.motor.tau_max") && msg.contains("0.02"),
        "{msg}"
    );
    let mut cfg = base();
    cfg.perturb.action_delay = 2;
    cfg.perturb.action_delay_max = 1;
    let msg = cfg.validate().unwrap_err().to_string();
    assert!(msg.contains("env.perturb.action_delay_max"), "{msg}");
    // 0 is "off" whatever the base.
    cfg.perturb.action_delay_max = 0;
    assert!(cfg.validate().is_ok());
}

/// The last three entries before the past actions: the `obs.disturbance` estimate.
fn disturbance_of(env: &NavEnv, obs: &[f32]) -> [f64; 3] {
    let names = obs_layout(env.config());
    let i = names.iter().position(|n| n == "disturbance_ax").unwrap();
    [obs[i] as f64, obs[i + 1] as f64, obs[i + 2] as f64]
}

#[test]
fn disturbance_observer_sees_the_mass_error_and_the_wind() {
    let hover = |cfg: &EnvConfig, steps: usize| -> ([f64; 3], NavEnv) {
        let mut env = NavEnv::new(cfg).unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(7, &mut obs);
        assert_eq!(disturbance_of(&env, &obs), [0.0; 3], "zero at reset");
        for _ in 0..steps {
            env.step(&[0.0; 4], &mut obs);
        }
        (disturbance_of(&env, &obs), env)
    };
    let mut cfg = base();
    cfg.obs.disturbance = true;
    // The nominal drone at the nominal hover command: nothing unexplained.
    let (d, _) = hover(&cfg, 30);
    assert!(d.iter().all(|v| v.abs() < 1e-3), "{d:?}");
    // 20 % heavier: it sinks at g (1/1.2 − 1) = −1.63 m/s² at first; Bullet's velocity damping
    // takes a little off as it speeds up (−1.57 m/s after 1 s). After 20 steps (3.3 time
    // constants of 0.2 s) the estimate is the true acceleration of the last steps (from the
    // state, Δv · 30 Hz) up to the filter's lag of a few per cent.
    let mut heavy = cfg.clone();
    heavy.perturb.airframe.mass_scale = 1.2;
    let (d, e) = hover(&heavy, 20);
    let v20 = e.drone().vel[2];
    let (_, e) = hover(&heavy, 19);
    let true_accel = (v20 - e.drone().vel[2]) * 30.0;
    let ideal = 9.8 * (1.0 / 1.2 - 1.0);
    assert!(
        (true_accel / ideal - 1.0).abs() < 0.06,
        "{true_accel} vs {ideal}"
    );
    assert!(
        (d[2] / true_accel - 1.0).abs() < 0.05,
        "{d:?} vs {true_accel}"
    );
    assert!(d[0].abs() < 1e-3 && d[1].abs() < 1e-3, "{d:?}");
    let expect = ideal;
    // A slower filter has not caught up after the same second.
    let mut slow = heavy.clone();
    slow.obs.disturbance_tau = 2.0;
    let (d_slow, _) = hover(&slow, 30);
    let lag = 1.0 - (-1.0f64 / 2.0).exp();
    assert!((d_slow[2] / (expect * lag) - 1.0).abs() < 0.1, "{d_slow:?}");
    // A constant wind: F/m horizontally, in the first second (the drone barely moves).
    let mut windy = cfg;
    windy.perturb.wind.speed = 2.0;
    let (d, env) = hover(&windy, 30);
    let f = env.world().external_force(0).unwrap();
    for i in 0..2 {
        let expect = f[i] / 0.027;
        assert!(
            (d[i] - expect).abs() < 0.05 * expect.abs() + 1e-3,
            "{i}: {d:?} vs {expect}"
        );
    }
}

#[test]
fn disturbance_observer_resumes_byte_exact_and_batches_bit_for_bit() {
    let mut cfg = everything();
    cfg.obs.disturbance = true;
    cfg.obs.disturbance_tau = 0.3;
    let acts = actions(300, 3);
    let flat = |k: usize| -> Vec<f32> { (0..3).flat_map(|i| acts[(k + 7 * i) % 300]).collect() };
    let mut venv = VecEnv::new(&cfg, 3, 5).unwrap();
    venv.reset();
    for k in 0..100 {
        venv.step(&flat(k));
    }
    let snap = venv.snapshot();
    let back: VecEnvSnapshot =
        serde_json::from_str(&serde_json::to_string(&snap).unwrap()).unwrap();
    let mut resumed = VecEnv::new(&cfg, 3, 77).unwrap();
    resumed.restore(&back).unwrap();
    let mut one = NavEnv::new(&cfg).unwrap();
    let env0 = &back.envs[0];
    one.restore(env0).unwrap();
    let mut obs = vec![0.0; one.obs_dim()];
    for k in 100..300 {
        venv.step(&flat(k));
        resumed.step(&flat(k));
        assert_eq!(resumed.observations(), venv.observations(), "step {k}");
        let info = one.step(&acts[k % 300], &mut obs);
        if venv.infos()[0].terminated || venv.infos()[0].truncated {
            break;
        }
        assert_eq!(&venv.observations()[..obs.len()], &obs[..], "step {k}");
        assert!(!info.terminated && !info.truncated);
    }
    // Without the option the snapshot has no estimate, and does not fit.
    let mut plain = VecEnv::new(&everything(), 3, 5).unwrap();
    assert!(plain.restore(&back).is_err());
}

#[test]
fn the_action_delay_observation_is_the_episodes_delay_and_is_not_noised() {
    let mut cfg = latency_ranges();
    cfg.obs.action_delay = true;
    cfg.obs.last_actions = 1;
    // Noise on every sensed group: the delay is known, not sensed.
    cfg.perturb.obs_noise = everything().perturb.obs_noise;
    let names = obs_layout(&cfg);
    let at = names.iter().position(|n| n == ACTION_DELAY_OBS).unwrap();
    assert_eq!(
        names[at + 1],
        "act_t-1_0",
        "the delay precedes the action history"
    );
    assert_eq!(names.len(), obs_dim(&cfg));
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    let mut seen = [0usize; 3];
    for seed in 0..60 {
        env.reset(seed, &mut obs);
        let delay = env.perturbation().episode_delay();
        seen[delay] += 1;
        for _ in 0..5 {
            assert_eq!(obs[at], delay as f32, "episode seed {seed}");
            env.step(&[0.1, -0.1, 0.1, -0.1], &mut obs);
        }
    }
    assert!(seen.iter().all(|&n| n > 0), "every delay drawn: {seen:?}");
    // Without delay settings the entry is 0; without the option it is not there at all.
    let mut plain = base();
    plain.obs.action_delay = true;
    let mut env = NavEnv::new(&plain).unwrap();
    let mut obs = vec![1.0; env.obs_dim()];
    env.reset(1, &mut obs);
    assert_eq!(obs[obs.len() - 1], 0.0);
    assert_eq!(obs_dim(&plain), obs_dim(&base()) + 1);
}
