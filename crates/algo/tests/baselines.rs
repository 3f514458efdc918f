//! The safe-RL baselines beside CPPO (`ppo_early_terminated`, `saute`, `cup`): hand-computed
//! small cases, validation, determinism, resume, and the Saute observation at evaluation.

use cppo_algo::baselines::{early_terminate_step, saute_step};
use cppo_algo::gae::{compute_gae, GaeInputs};
use cppo_algo::lagrange::CostLimit;
use cppo_algo::{
    evaluate, AlgoKind, ConfigError, EpochMetrics, EvalError, ExperimentConfig, LoadedPolicy,
    SauteConfig, Trainer,
};
use cppo_env::{
    obs_layout, BudgetObs, CustomLayout, EnvConfig, NavEnv, Obstacle, Scenario, StepInfo,
    SAFETY_BUDGET_OBS,
};
use cppo_nets::{Activation, GaussianPolicy, MlpSpec, ModelFile};
use ndarray::{Array1, Array2};

/// Hover at (0, 0, 1), 0.8 m from a sphere's surface, with `safe_distance` 5 m: every step
/// costs exactly 1 (indicator) and nothing crashes in a few steps of hovering.
fn costly_hover_env() -> EnvConfig {
    let mut env = EnvConfig {
        scenario: Scenario::Custom,
        custom: CustomLayout {
            start: [0.0, 0.0, 1.0],
            goal: [0.0, 0.0, 1.0],
            obstacles: vec![Obstacle::Sphere {
                center: [1.0, 0.0, 1.0],
                radius: 0.2,
            }],
        },
        ..EnvConfig::default()
    };
    env.cost.safe_distance = 5.0;
    env.termination.episode_s = 2.0;
    env.termination.terminate_on_goal = false;
    env.reward.crash_penalty = 50.0;
    env.start_noise.pos = 0.0;
    env.start_noise.rpy = 0.0;
    env.start_noise.vel = 0.0;
    env
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

// ---------------------------------------------------------------------------------------
// Saute: the budget update and the penalty.

/// γ = 1, limit 4: B = 4 and z = 1 − t/4 after t unit-cost steps; γ = 0.5 over the 60-step
/// horizon: B = 4·(1 − 0.5⁶⁰)/(0.5·60) ≈ 2/15, so z₁ = (1 − 7.5)/0.5 = −13 after one step.
#[test]
fn saute_budget_update_by_hand() {
    let mut env = costly_hover_env();
    env.obs.safety_budget = Some(BudgetObs {
        limit: 4.0,
        gamma: 1.0,
    });
    let names = obs_layout(&env);
    assert_eq!(names.last().map(String::as_str), Some(SAFETY_BUDGET_OBS));
    let mut e = NavEnv::new(&env).unwrap();
    assert_eq!(e.obs_dim(), names.len());
    let mut obs = vec![0.0f32; e.obs_dim()];
    e.reset(3, &mut obs);
    assert_eq!(*obs.last().unwrap(), 1.0, "z = 1 at reset");
    let want = [0.75, 0.5, 0.25, 0.0, -0.25];
    for (t, &z) in want.iter().enumerate() {
        let info = e.step(&[0.0; 4], &mut obs);
        assert_eq!(info.cost, 1.0, "step {t} costs 1");
        assert_eq!(info.safety_budget, z, "z after step {}", t + 1);
        assert_eq!(*obs.last().unwrap(), z as f32);
    }
    // A snapshot keeps z; a reset starts it again at 1.
    let snap = e.snapshot();
    assert_eq!(snap.safety_budget, Some(-0.25));
    let mut f = NavEnv::new(&env).unwrap();
    f.restore(&snap).unwrap();
    let mut obs_f = vec![0.0f32; f.obs_dim()];
    let a = e.step(&[0.0; 4], &mut obs);
    let b = f.step(&[0.0; 4], &mut obs_f);
    assert_eq!(a, b);
    assert_eq!(a.safety_budget, -0.5);
    e.reset(4, &mut obs);
    assert_eq!(*obs.last().unwrap(), 1.0);
    // Without the budget the snapshot has none, and restoring across the two is refused.
    let plain = NavEnv::new(&costly_hover_env()).unwrap();
    assert_eq!(plain.snapshot().safety_budget, None);
    assert!(f.restore(&plain.snapshot()).is_err());

    // γ = 0.5: the discounted budget.
    let b = BudgetObs {
        limit: 4.0,
        gamma: 0.5,
    };
    let h = env.horizon_steps();
    assert_eq!(h, 60);
    assert!(close(b.budget(h), 2.0 / 15.0, 1e-12));
    assert!(close(b.step(1.0, 1.0, b.budget(h)), -13.0, 1e-12));
    env.obs.safety_budget = Some(b);
    let mut e = NavEnv::new(&env).unwrap();
    e.reset(3, &mut obs);
    let info = e.step(&[0.0; 4], &mut obs);
    assert!(
        close(info.safety_budget, -13.0, 1e-9),
        "{}",
        info.safety_budget
    );
}

/// The reward the learner sees: the task's while z > 0, else the unsafe reward (a crash step
/// also keeps the crash penalty).
#[test]
fn saute_penalty_by_hand() {
    let info = |z: f64, crashed: bool| StepInfo {
        safety_budget: z,
        crash: crashed.then_some(cppo_env::CrashKind::Obstacle),
        ..StepInfo::default()
    };
    let infos = [
        info(0.5, false),
        info(0.0, false),
        info(-2.0, true),
        info(1e-9, true),
    ];
    let mut rew = [0.3f32, 0.3, -49.7, -49.7];
    let cfg = SauteConfig {
        gamma: 0.999,
        unsafe_reward: -0.2,
    };
    saute_step(&infos, cfg, 50.0, &mut rew);
    assert_eq!(rew, [0.3, -0.2, -50.2, -49.7]);
}

// ---------------------------------------------------------------------------------------
// PPO-EarlyTerminated: termination and no bootstrap.

/// Two environments, limit 3: env 0's episode cost goes 2, 4 (cut at t = 1: terminated, the
/// reward less the penalty 10); env 1 crosses the limit on a step that is truncated anyway
/// (no cut). GAE (γ = 0.5, λ = 1) then does not bootstrap the cut step.
#[test]
fn early_termination_cuts_and_does_not_bootstrap() {
    let info = |ep_cost: f64, truncated: bool| StepInfo {
        ep_cost,
        truncated,
        ..StepInfo::default()
    };
    // index t·2 + n
    let steps = [
        [info(2.0, false), info(1.0, false)],
        [info(4.0, false), info(5.0, true)],
    ];
    let mut rew = [1.0f32, 1.0, 1.0, 1.0];
    let mut term = [false; 4];
    let trunc = [false, false, false, true];
    let mut cut = [false; 2];
    let mut cuts = Vec::new();
    for (t, infos) in steps.iter().enumerate() {
        early_terminate_step(
            infos,
            3.0,
            10.0,
            &mut rew[2 * t..2 * t + 2],
            &mut term[2 * t..2 * t + 2],
            &mut cut,
        );
        cuts.push(cut);
    }
    assert_eq!(cuts, vec![[false, false], [true, false]]);
    assert_eq!(term, [false, false, true, false]);
    assert_eq!(rew, [1.0, 1.0, -9.0, 1.0]);
    // At the limit exactly: no cut.
    early_terminate_step(
        &[info(3.0, false)],
        3.0,
        10.0,
        &mut [0.0],
        &mut [false],
        &mut cut[..1],
    );
    assert!(!cut[0]);

    let values = [0.5f32, 0.5, 2.0, 2.0];
    let mut adv = [0.0f32; 4];
    let mut ret = [0.0f32; 4];
    compute_gae(
        &GaeInputs {
            n_envs: 2,
            rewards: &rew,
            values: &values,
            terminated: &term,
            truncated: &trunc,
            bootstrap_values: &[0.0, 0.0, 0.0, 8.0],
            last_values: &[100.0, 100.0],
        },
        0.5,
        1.0,
        &mut adv,
        &mut ret,
    );
    // Cut step: δ = −9 − 2 (no γ·V of the next state, and not the epoch's last value 100).
    assert_eq!(adv[2], -11.0);
    // Before it: δ = 1 + 0.5·2 − 0.5 = 1.5, plus 0.5·(−11).
    assert_eq!(adv[0], 1.5 - 5.5);
    // The truncated step still bootstraps from its final observation's value 8.
    assert_eq!(adv[3], 1.0 + 0.5 * 8.0 - 2.0);
}

fn tiny(kind: AlgoKind, seed: u64, epochs: usize) -> ExperimentConfig {
    let mut cfg = ExperimentConfig {
        seed,
        ..ExperimentConfig::default()
    };
    cfg.train.epochs = epochs;
    cfg.train.steps_per_epoch = 256;
    cfg.train.num_envs = 4;
    cfg.train.checkpoint_every = 0;
    cfg.train.wall_clock = false;
    cfg.algo.kind = kind;
    cfg.algo.vf_lr = 1e-3;
    cfg.algo.cost_limit = CostLimit::per_episode_limit(3.0);
    cfg.env = costly_hover_env();
    // A little unsafe, a little not: cost depends on where the drone drifts.
    cfg.env.cost.safe_distance = 0.85;
    cfg.env.start_noise.pos = 0.1;
    cfg
}

fn train(cfg: ExperimentConfig) -> (Trainer, Vec<EpochMetrics>) {
    let mut tr = Trainer::new(cfg).unwrap();
    let mut rows = Vec::new();
    while !tr.done() {
        rows.push(tr.run_epoch().unwrap());
    }
    (tr, rows)
}

/// Every step costs 1 and the limit is 3: every training episode is cut after exactly 4
/// steps (cost 4 > 3), in every one of the vectorised environments, which restart at once.
#[test]
fn early_terminated_training_episodes_end_at_the_limit() {
    let mut cfg = tiny(AlgoKind::PpoEarlyTerminated, 1, 2);
    cfg.env.cost.safe_distance = 5.0;
    cfg.env.start_noise.pos = 0.0;
    cfg.algo.early_terminated.cut_penalty = Some(100.0);
    let (_, rows) = train(cfg.clone());
    for m in &rows {
        // 256 steps / 4 per episode.
        assert_eq!(m.episodes, 64, "epoch {}", m.epoch);
        assert_eq!(m.ep_len, 4.0);
        assert_eq!(m.ep_cost, 4.0);
        assert_eq!(m.crash_rate, 0.0);
        // One step in four pays the penalty of 100: the training reward is below −24.
        assert!(m.reward_per_step < -24.0, "{}", m.reward_per_step);
        // ep_return is the task's: no penalty in it.
        assert!(m.ep_return > -5.0, "{}", m.ep_return);
    }
    // PPO on the same task runs the whole 60-step episodes.
    cfg.algo.kind = AlgoKind::Ppo;
    let (_, ppo) = train(cfg);
    assert!(ppo.iter().all(|m| m.episodes < 64 && m.ep_len > 4.0));
}

// ---------------------------------------------------------------------------------------
// CUP: the projection gradient against finite differences.

/// CUP's loss (1/N) Σ [c·exp(ℓᵢ − ℓᵢ_old)·Aᵢ + KL(π(·|xᵢ) ‖ qᵢ)] recomputed from the
/// policy's public pieces (log-probabilities and means), in f64.
fn cup_loss_reference(
    p: &mut GaussianPolicy<f64>,
    obs: &Array2<f64>,
    act: &Array2<f64>,
    old: &Array1<f64>,
    adv: &Array1<f64>,
    coef: f64,
    ref_mean: &Array2<f64>,
    ref_log_std: &[f64],
) -> f64 {
    let n = obs.nrows();
    let mut lp = Array1::zeros(n);
    p.log_prob(obs.view(), act.view(), lp.view_mut());
    let log_std = p.log_std().to_vec();
    let mean = p.mean_action(obs.view()).to_owned();
    let mut total = 0.0;
    for i in 0..n {
        total += coef * (lp[i] - old[i]).exp() * adv[i];
        for j in 0..log_std.len() {
            let (s, sq) = (log_std[j], ref_log_std[j]);
            let dm = mean[[i, j]] - ref_mean[[i, j]];
            total += sq - s + ((2.0 * s).exp() + dm * dm) / (2.0 * (2.0 * sq).exp()) - 0.5;
        }
    }
    total / n as f64
}

#[test]
fn cup_projection_gradient_matches_finite_differences() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let spec = MlpSpec::new(vec![3, 5, 2], Activation::Tanh, Activation::Identity);
    let mut p = GaussianPolicy::<f64>::new(spec, -0.3, &mut rng).unwrap();
    // Log-stds apart from the reference's, so the KL's gradient is not 0.
    p.log_std_mut().copy_from_slice(&[-0.3, -0.6]);
    let n = 6;
    let u = |k: usize| ((k * 7919 % 113) as f64 / 113.0) * 2.0 - 1.0;
    let obs = Array2::from_shape_fn((n, 3), |(i, j)| u(3 * i + j + 1));
    let act = Array2::from_shape_fn((n, 2), |(i, j)| 0.7 * u(2 * i + j + 50));
    let old = Array1::from_shape_fn(n, |i| -1.5 + 0.2 * u(i + 90));
    let adv = Array1::from_shape_fn(n, |i| u(i + 120));
    let ref_mean = Array2::from_shape_fn((n, 2), |(i, j)| 0.3 * u(2 * i + j + 200));
    let ref_log_std = [-0.5, -0.4];
    let coef = 2.975; // λ = 0.5 at γ = 0.99, λ_GAE = 0.95

    p.zero_grad();
    let (loss, kl) = p.cup_projection_loss_and_grad(
        obs.view(),
        act.view(),
        old.view(),
        adv.view(),
        coef,
        ref_mean.view(),
        &ref_log_std,
    );
    let grad = p.grads().to_vec();
    let want = cup_loss_reference(
        &mut p,
        &obs,
        &act,
        &old,
        &adv,
        coef,
        &ref_mean,
        &ref_log_std,
    );
    assert!(close(loss, want, 1e-12), "loss {loss} vs {want}");
    assert!(kl > 0.0);
    let h = 1e-6;
    let mut worst = 0.0f64;
    for k in 0..p.num_params() {
        let x = p.params()[k];
        p.params_mut()[k] = x + h;
        let up = cup_loss_reference(
            &mut p,
            &obs,
            &act,
            &old,
            &adv,
            coef,
            &ref_mean,
            &ref_log_std,
        );
        p.params_mut()[k] = x - h;
        let down = cup_loss_reference(
            &mut p,
            &obs,
            &act,
            &old,
            &adv,
            coef,
            &ref_mean,
            &ref_log_std,
        );
        p.params_mut()[k] = x;
        let fd = (up - down) / (2.0 * h);
        let err = (grad[k] - fd).abs() / (1e-4 + fd.abs());
        worst = worst.max(err);
        assert!(
            err < 1e-5,
            "parameter {k}: analytic {} vs finite difference {fd}",
            grad[k]
        );
    }
    println!(
        "CUP gradient: worst relative error {worst:.2e} over {} parameters",
        grad.len()
    );
    // Where π = q (the projection's start), the KL's gradient vanishes: only the cost term is
    // left, and c = 0 leaves no gradient at all.
    let mean_now = p.mean_action(obs.view()).to_owned();
    let ls_now = p.log_std().to_vec();
    p.zero_grad();
    let (l0, kl0) = p.cup_projection_loss_and_grad(
        obs.view(),
        act.view(),
        old.view(),
        adv.view(),
        0.0,
        mean_now.view(),
        &ls_now,
    );
    assert!(l0.abs() < 1e-15 && kl0.abs() < 1e-15);
    assert!(p.grads().iter().all(|g| g.abs() < 1e-12));
}

// ---------------------------------------------------------------------------------------
// Validation, determinism, resume, evaluation.

#[test]
fn baseline_keys_are_validated_by_name() {
    let key_of = |cfg: &ExperimentConfig| match cfg.validate() {
        Err(ConfigError::Invalid(e)) => e.key,
        other => panic!("expected an invalid setting, got {other:?}"),
    };
    let mut c = tiny(AlgoKind::Saute, 0, 1);
    c.validate().unwrap();
    c.algo.saute.gamma = 0.0;
    assert_eq!(key_of(&c), "algo.saute.gamma");
    c.algo.saute.gamma = 1.5;
    assert_eq!(key_of(&c), "algo.saute.gamma");
    c.algo.saute.gamma = 0.999;
    c.algo.saute.unsafe_reward = f64::NAN;
    assert_eq!(key_of(&c), "algo.saute.unsafe_reward");
    c.algo.saute.unsafe_reward = -1.0;
    c.env.obs.safety_budget = Some(BudgetObs {
        limit: 3.0,
        gamma: 0.999,
    });
    assert_eq!(key_of(&c), "env.obs.safety_budget");
    let msg = c.validate().unwrap_err().to_string();
    assert!(msg.contains("algo.kind = \"saute\" sets it"), "{msg}");

    let mut c = tiny(AlgoKind::Cup, 0, 1);
    c.validate().unwrap();
    c.algo.gamma = 1.0;
    assert_eq!(key_of(&c), "algo.gamma");
    c.algo.gamma = 0.99;
    c.algo.cup.epochs = Some(0);
    assert_eq!(key_of(&c), "algo.cup.epochs");
    c.algo.cup.epochs = None;
    c.algo.cup.target_kl = Some(-1.0);
    assert_eq!(key_of(&c), "algo.cup.target_kl");

    let mut c = tiny(AlgoKind::PpoEarlyTerminated, 0, 1);
    c.algo.early_terminated.cut_penalty = Some(-1.0);
    assert_eq!(key_of(&c), "algo.early_terminated.cut_penalty");

    // The kind names and the sections in TOML; unknown keys are refused.
    for (name, kind) in [
        ("ppo_early_terminated", AlgoKind::PpoEarlyTerminated),
        ("saute", AlgoKind::Saute),
        ("cup", AlgoKind::Cup),
    ] {
        let cfg: ExperimentConfig = toml::from_str(&format!("[algo]\nkind = \"{name}\"")).unwrap();
        assert_eq!(cfg.algo.kind, kind);
        assert_eq!(kind.name(), name);
    }
    let cfg: ExperimentConfig = toml::from_str(
        "[algo.saute]\ngamma = 0.9999\nunsafe_reward = -0.2\n[algo.cup]\nepochs = 3\n\
         [algo.early_terminated]\ncut_penalty = 5.0",
    )
    .unwrap();
    assert_eq!(cfg.algo.saute.unsafe_reward, -0.2);
    assert_eq!(cfg.algo.cup.epochs, Some(3));
    assert_eq!(cfg.algo.early_terminated.cut_penalty, Some(5.0));
    assert!(toml::from_str::<ExperimentConfig>("[algo.saute]\nbudget = 3").is_err());
    assert!(toml::from_str::<ExperimentConfig>("[algo.cup]\nkl = 3").is_err());

    // The default experiment serialises without the new sections (so existing configs, run ids
    // and checkpoints stay byte-identical).
    let text = toml::to_string(&ExperimentConfig::default()).unwrap();
    for word in ["saute", "cup", "early_terminated", "safety_budget"] {
        assert!(!text.contains(word), "{word} in the default config");
    }
}

/// Same seed → same curve and checkpoint; a checkpoint written halfway through JSON resumes
/// to the same bits as the uninterrupted run, for each baseline.
#[test]
fn baselines_are_deterministic_and_resume_exactly() {
    for kind in [AlgoKind::PpoEarlyTerminated, AlgoKind::Saute, AlgoKind::Cup] {
        let mut cfg = tiny(kind, 5, 3);
        cfg.algo.update_epochs = 2;
        let (full, rows_full) = train(cfg.clone());
        let (again, rows_again) = train(cfg.clone());
        // Debug text: value_loss_cost is NaN without a cost critic, and NaN != NaN.
        let text = |rows: &[EpochMetrics]| format!("{rows:?}");
        assert_eq!(
            text(&rows_full),
            text(&rows_again),
            "{kind:?}: curve differs"
        );
        let json_full = full.to_model_file().unwrap().to_json().unwrap();
        assert!(
            again.to_model_file().unwrap().to_json().unwrap() == json_full,
            "{kind:?}: checkpoint differs"
        );
        let mut half_cfg = cfg.clone();
        half_cfg.train.epochs = 1;
        let (half, mut rows) = train(half_cfg);
        let json = half.to_model_file().unwrap().to_json().unwrap();
        let model = ModelFile::from_json_bytes(json.as_bytes(), "ckpt.json".as_ref()).unwrap();
        let mut resumed = Trainer::from_checkpoint(&model, cfg.clone()).unwrap();
        while !resumed.done() {
            rows.push(resumed.run_epoch().unwrap());
        }
        assert_eq!(
            text(&rows),
            text(&rows_full),
            "{kind:?}: resumed curve differs"
        );
        assert!(
            resumed.to_model_file().unwrap().to_json().unwrap() == json_full,
            "{kind:?}: resumed checkpoint differs"
        );
        // CUP has a multiplier (λ moves), the others none.
        let lambdas: Vec<f64> = rows_full.iter().map(|m| m.lambda).collect();
        if kind == AlgoKind::Cup {
            assert!(lambdas.iter().any(|&l| l > 0.0));
            assert!(rows_full.iter().all(|m| m.value_loss_cost.is_finite()));
        } else {
            assert!(lambdas.iter().all(|&l| l == 0.0));
        }
    }
}

/// CUP's projection moves the policy away from PPO's step: same seed, same first rollout and
/// PPO step, different parameters after the first epoch.
#[test]
fn cup_projection_moves_the_policy() {
    let params = |cfg: ExperimentConfig| {
        let mut tr = Trainer::new(cfg).unwrap();
        tr.run_epoch().unwrap();
        tr.to_model_file()
            .unwrap()
            .policy::<f32>()
            .unwrap()
            .params()
            .to_vec()
    };
    let mut ppo = tiny(AlgoKind::Ppo, 9, 1);
    ppo.algo.lagrange.lambda_init = 1.0;
    let mut cup = ppo.clone();
    cup.algo.kind = AlgoKind::Cup;
    cup.algo.lagrange.rule = cppo_algo::lagrange::UpdateRule::Fixed;
    assert_ne!(
        params(ppo),
        params(cup),
        "λ = 1: the projection must move the policy"
    );
}

/// A Saute policy observes its budget at evaluation: the checkpoint's layout ends with
/// `safety_budget`, it fits `task_env()` and is refused, with a clear error, on the task
/// without the budget.
#[test]
fn saute_policy_is_evaluated_with_its_budget() {
    let cfg = tiny(AlgoKind::Saute, 2, 1);
    let (tr, _) = train(cfg.clone());
    let model = tr.to_model_file().unwrap();
    assert_eq!(
        model.obs_layout.last().map(String::as_str),
        Some(SAFETY_BUDGET_OBS)
    );
    let (_, stored) = Trainer::read_state(&model).unwrap();
    let task = stored.task_env();
    assert_eq!(
        task.obs.safety_budget,
        Some(BudgetObs {
            limit: 3.0,
            gamma: 0.999
        })
    );
    let mut policy = LoadedPolicy::from_model(&model, stored.algo.norm_obs).unwrap();
    policy.check_fits(&task).unwrap();
    let results = evaluate(&mut policy, &task, 3, 1_000_000, false).unwrap();
    assert_eq!(results.len(), 3);
    match evaluate(&mut policy, &stored.env, 3, 1_000_000, false) {
        Err(EvalError::Mismatch { policy, env }) => assert_eq!(policy, env + 1),
        other => panic!("expected a width mismatch, got {other:?}"),
    }
}
