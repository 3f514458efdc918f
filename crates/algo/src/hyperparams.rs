//! Experiment settings: `seed`, `[train]`, `[algo]` (with `[algo.lagrange]`), `[env]`.
//! Raw serde structs with defaults; [`ExperimentConfig::validate`] checks every field and
//! names the key of the first bad one.

use crate::lagrange::{CostLimit, CostPer, LagrangeConfig, LagrangeError, UpdateRule};
use cppo_env::{BudgetObs, EnvConfig, InvalidSetting};
use serde::{Deserialize, Serialize};

/// The algorithm: PPO, CPPO (PPO-Lagrangian) or one of the safe-RL baselines beside it
/// (see [`crate::baselines`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    /// Plain PPO: λ ≡ 0, no cost term in the advantage.
    Ppo,
    /// Constrained PPO with a Lagrange multiplier.
    #[default]
    Cppo,
    /// PPO on the early-terminated MDP (Sun et al. 2021; OmniSafe `PPOEarlyTerminated`): a
    /// training episode is cut (terminated, no bootstrap) once its cost exceeds the limit.
    PpoEarlyTerminated,
    /// Saute RL (Sootla et al., ICML 2022; OmniSafe `PPOSaute`): PPO on the task with the
    /// remaining safety budget observed and the reward replaced once the budget is spent.
    Saute,
    /// Constrained Update Projection (Yang et al., NeurIPS 2022; OmniSafe `CUP`): the PPO step
    /// on the reward, then a first-order projection step on the cost surrogate within a KL
    /// ball around the PPO step's policy.
    Cup,
}

impl AlgoKind {
    /// The name written in files (`algo.kind`).
    pub fn name(self) -> &'static str {
        match self {
            AlgoKind::Ppo => "ppo",
            AlgoKind::Cppo => "cppo",
            AlgoKind::PpoEarlyTerminated => "ppo_early_terminated",
            AlgoKind::Saute => "saute",
            AlgoKind::Cup => "cup",
        }
    }

    /// Whether the kind has a Lagrange multiplier (CPPO, CUP).
    pub fn has_multiplier(self) -> bool {
        matches!(self, AlgoKind::Cppo | AlgoKind::Cup)
    }
}

/// `[algo.saute]`: Saute RL's parameters (used by `algo.kind = "saute"`). The budget is
/// `algo.cost_limit` per episode (OmniSafe: `safety_budget` = the cost limit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SauteConfig {
    /// Discount of the safety state per step, in (0, 1] (default: 0.999, OmniSafe
    /// `PPOSaute.yaml` `saute_gamma`; its navigation tasks use 0.9999).
    pub gamma: f64,
    /// Reward of every step taken with the budget spent (z ≤ 0 after the step's cost),
    /// replacing the task's reward, finite (default: -1.0, OmniSafe `unsafe_reward`; its
    /// navigation tasks use -0.2). A crash step also keeps `env.reward.crash_penalty`
    /// (see [`crate::baselines`]).
    pub unsafe_reward: f64,
}

impl Default for SauteConfig {
    fn default() -> Self {
        Self {
            gamma: 0.999,
            unsafe_reward: -1.0,
        }
    }
}

/// `[algo.early_terminated]`: PPO-EarlyTerminated's parameters (used by
/// `algo.kind = "ppo_early_terminated"`). The cut happens when the episode's cost exceeds
/// `algo.cost_limit` per episode (OmniSafe: `cost_limit`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct EarlyTerminatedConfig {
    /// Penalty subtracted from the reward of the step that is cut, >= 0; omit for
    /// `env.reward.crash_penalty` (a cut ends the episode like a crash does). OmniSafe sets
    /// that step's reward to 0 instead, which in a task with a mostly negative per-step reward
    /// makes overrunning the limit a way out (default: env.reward.crash_penalty).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cut_penalty: Option<f64>,
}

/// `[algo.cup]`: CUP's projection step (used by `algo.kind = "cup"`); its multiplier is
/// `[algo.lagrange]` (OmniSafe `CUP.yaml`: Adam, λ₀ 0.001, lr 0.035, upper bound 2.0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct CupConfig {
    /// Passes over the epoch's data in the projection step, >= 1; omit for
    /// `algo.update_epochs` (OmniSafe uses its `update_iters` for both steps)
    /// (default: algo.update_epochs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    /// KL ball of the projection: it stops after the pass whose exact mean
    /// KL(π_after_PPO ‖ π) over the epoch's data exceeds this, >= 0, 0 = no stop; omit for
    /// `algo.target_kl` (OmniSafe uses its `target_kl` for both steps)
    /// (default: algo.target_kl).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_kl: Option<f64>,
}

impl CupConfig {
    /// The projection's passes.
    pub fn effective_epochs(&self, a: &AlgoConfig) -> usize {
        self.epochs.unwrap_or(a.update_epochs)
    }

    /// The projection's KL ball.
    pub fn effective_target_kl(&self, a: &AlgoConfig) -> f64 {
        self.target_kl.unwrap_or(a.target_kl)
    }
}

fn is_default<T: Default + PartialEq>(t: &T) -> bool {
    *t == T::default()
}

/// How the reward and cost advantages are combined (CPPO).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AdvCombination {
    /// (Â_R − λ·Ā_C) / (1 + λ): standardised reward advantage, centred cost advantage
    /// (OmniSafe, SafePO, safety-starter-agents).
    #[default]
    Normalized,
    /// Standardise(A_R − λ·A_C) from the raw advantages (the report's code). Written
    /// `"report"` in experiment files (stored configs and run ids keep that value).
    #[serde(rename = "report")]
    StandardizedDifference,
    /// (Â_R − λ·Â_C) / (1 + λ) with both advantages standardised: λ weighs the two in units
    /// of their spread, whatever the size of the cost (a crash charge, an indicator).
    Standardized,
}

/// What J (the measured cost fed to the multiplier) is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CostMeasure {
    /// Mean undiscounted cost of the episodes finished in the last `cost_window` episodes
    /// (OmniSafe); compared with the limit per episode.
    #[default]
    Episodes,
    /// Mean per-step cost of the epoch's steps (the report); compared with the limit per step.
    EpochSteps,
    /// The `cost_quantile` quantile of the costs of the last `cost_window` episodes; compared
    /// with the limit per episode. A chance constraint: J ≤ d means that at most a fraction
    /// 1 − q of the (stochastic policy's) episodes exceed the limit, where the mean constrains
    /// only the average and leaves the tail free.
    EpisodeQuantile,
    /// The larger of the `cost_quantile` quantile and the mean of the last `cost_window`
    /// episode costs: J ≤ d holds only when both do. The quantile alone is blind to rare
    /// crashes (each charged the rest of the horizon): with fewer crashes than a fraction
    /// 1 − q of the episodes, the mean can sit far above the limit while the quantile is below
    /// it.
    EpisodeQuantileAndMean,
}

/// When λ is updated relative to the policy step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LambdaTiming {
    /// Before the policy update, from this epoch's cost (the references).
    #[default]
    Before,
    /// After the policy update (the report's code).
    After,
}

/// Where the KL early stop is checked (see [`crate::kl_stop`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum KlCheck {
    /// After every pass over the data, on the whole batch's approximate KL; the pass is kept
    /// (OmniSafe).
    AfterPass,
    /// Before every minibatch step, on that minibatch's approximate KL against
    /// 1.5 × `target_kl`; the offending step is not applied (Stable-Baselines3).
    #[default]
    BeforeStep,
    /// After every minibatch step, on that minibatch's approximate KL (measured before the
    /// step) against `target_kl`; the offending step is applied (cppo ≤ 0.1).
    Minibatch,
}

/// Hidden activation of all networks: the subset of [`cppo_nets::Activation`] an experiment
/// may name (`identity` is the output layer's, not a hidden choice, so it is not accepted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Act {
    /// tanh (the references).
    #[default]
    Tanh,
    /// ReLU (the report's code).
    Relu,
}

impl From<Act> for cppo_nets::Activation {
    fn from(act: Act) -> Self {
        match act {
            Act::Tanh => Self::Tanh,
            Act::Relu => Self::Relu,
        }
    }
}

/// `[train.curriculum]`: a difficulty ramp over the first epochs. The difficulty of epoch e
/// (from 0) is `d(e) = start + (1 − start) · min(1, e / epochs)` (1 when off), set on the
/// training environments before the epoch's rollout and applied at each episode start (see
/// [`cppo_env::NavEnv::set_difficulty`]: the `[env.perturb]` magnitudes scale with d, a
/// `random` layout has at most `min_obstacles + round(d · (max_obstacles − min_obstacles))`
/// obstacles). Evaluation always runs the full task (d = 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// Length of the ramp, epochs; 0 = off (every epoch at difficulty 1); may exceed
    /// `train.epochs` (default: 0).
    pub epochs: usize,
    /// Difficulty at epoch 0, in [0, 1] (default: 0.0).
    pub start: f64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            epochs: 0,
            start: 0.0,
        }
    }
}

impl CurriculumConfig {
    /// Whether the ramp is on (`epochs` > 0).
    pub fn is_on(&self) -> bool {
        self.epochs > 0
    }

    /// The difficulty of epoch `epoch` (from 0): `start + (1 − start) · min(1, epoch /
    /// epochs)`, exactly 1 once the ramp is over or when it is off.
    ///
    /// ```
    /// use cppo_algo::CurriculumConfig;
    /// let ramp = CurriculumConfig { epochs: 4, start: 0.2 };
    /// assert_eq!(ramp.difficulty(0), 0.2);
    /// assert!((ramp.difficulty(2) - 0.6).abs() < 1e-12);
    /// assert_eq!(ramp.difficulty(4), 1.0);
    /// assert_eq!(CurriculumConfig::default().difficulty(0), 1.0);
    /// ```
    pub fn difficulty(&self, epoch: usize) -> f64 {
        if epoch >= self.epochs {
            return 1.0;
        }
        self.start + (1.0 - self.start) * (epoch as f64 / self.epochs as f64)
    }
}

/// `[train]`: budget and parallelism.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Number of epochs (rollout + update) (default: 100).
    pub epochs: usize,
    /// Environment steps per epoch, all environments together; a multiple of `num_envs`
    /// (default: 4096).
    pub steps_per_epoch: usize,
    /// Vectorised environments stepped in lockstep (default: 16).
    pub num_envs: usize,
    /// Reset every environment at the start of each epoch, dropping partial episodes (the
    /// report's code) (default: false).
    pub reset_each_epoch: bool,
    /// Save a checkpoint every this many epochs, 0 = only at the end (default: 10).
    pub checkpoint_every: usize,
    /// Record the wall clock in the curve (`wall_s`, `steps_per_s`); false writes zeros so
    /// that two runs are byte-identical (default: true).
    pub wall_clock: bool,
    /// Threads of this run: the rollout's network evaluations are sharded over the
    /// environments and each minibatch's gradient is computed in fixed chunks of rows in
    /// parallel; 0 = one per core. Never changes a number (the chunks and their summation
    /// order do not depend on it), so it is not part of the experiment stored in checkpoints
    /// and may change on resume (default: 0; `cppo compare` gives each of its parallel runs
    /// cores / runs, at least 1).
    pub threads: usize,
    /// Difficulty ramp (default: off). Left out of written configs when at its default.
    #[serde(skip_serializing_if = "is_default")]
    pub curriculum: CurriculumConfig,
    /// `env.random.block_line` for the training environments only: the probability that a
    /// training layout has an obstacle on the straight line to the goal; evaluation keeps the
    /// task's own layouts (default: 0). Left out of written configs at 0.
    #[serde(skip_serializing_if = "is_default")]
    pub block_line: f64,
    /// `env.cost.zone_margin` for the training environments only, m: the multiplier and the
    /// cost critic see cost charged within `safe_distance` + this, a conservative surrogate of
    /// the task's constraint; evaluation keeps the task's own cost (default: 0). Left out of
    /// written configs at 0. The training curves' cost columns are of the widened zone.
    #[serde(skip_serializing_if = "is_default")]
    pub cost_zone_margin: f64,
    /// Validate the policy every this many epochs and keep the best one (SB3's
    /// `EvalCallback`): `eval_episodes` mean-action episodes of the task (its perturbations
    /// included) on episode seeds of the run's own validation stream (never those of `cppo
    /// eval` or `cppo robustness`); the best so far is written to `best_checkpoint.json`, every
    /// validation to `validation.json`. Best = within the cost limit before over it, then the
    /// lower crash rate, the higher goal rate, the higher return; over the limit, the lower
    /// cost; ties keep the earlier. Validations run on the multiples of N. 0 = off (default:
    /// 0). Training is unchanged by it, bit for bit, so it may be turned on or changed on
    /// resume — as long as the run's `validation.json` (if any) was written with the same
    /// `eval_every`, `eval_episodes` and `eval_points`. Left out of written configs at 0.
    #[serde(skip_serializing_if = "is_default")]
    pub eval_every: usize,
    /// Episodes per validation, 1..=10000 (default: 20). Left out of written configs at 20.
    #[serde(skip_serializing_if = "is_default_eval_episodes")]
    pub eval_episodes: usize,
    /// More validation settings besides the task, each a point of `cppo robustness`:
    /// `"KEY=VALUE"` with a `--sweep` key (`mass`, `kf`, `km`, `inertia`, `motor_tau`,
    /// `delay`, `wind`, `obs_noise` or a full `env.` key), several joined by `;`. Each point
    /// runs `eval_episodes` episodes of the nominal task (the run's `[env.perturb]` off) with
    /// its keys set, as `cppo robustness` evaluates it, and a validation scores the policy
    /// by its worst setting (the task's included), so that the best checkpoint is the one
    /// that holds up at the ends of a stress set, not only on average (default: none; at
    /// most 64). Left out of written configs when empty.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub eval_points: Vec<String>,
    /// What a validated setting (the task, or a point of `eval_points`) must reach to pass:
    /// with it, the best policy is first the one that passes in the most settings, then the
    /// order of `eval_every` on its worst setting; without it, that order alone (default:
    /// none). The order alone ranks one crash above any shortfall of the goal rate, so that a
    /// policy reaching the goal in 70 % of one setting without a crash beats one at 96 %
    /// everywhere with one crash in the fully randomised task; a criterion of both ranks the
    /// policy that fails in fewer settings first. Left out of written configs when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_pass: Option<EvalPass>,
}

/// `train.eval_pass`: a validated setting passes when its mean cost is within the limit, its
/// goal rate at least `goal_rate` and its crash rate at most `crash_rate` (the criterion of
/// the robustness results: at least 95 % goals, at most 1 % crashes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalPass {
    /// Smallest goal rate that passes, in [0, 1] (default: 0.95).
    pub goal_rate: f64,
    /// Largest crash rate that passes, in [0, 1] (default: 0.01).
    pub crash_rate: f64,
}

impl Default for EvalPass {
    fn default() -> Self {
        Self {
            goal_rate: 0.95,
            crash_rate: 0.01,
        }
    }
}

/// Default of `train.eval_episodes`.
pub const DEFAULT_EVAL_EPISODES: usize = 20;

fn is_default_eval_episodes(n: &usize) -> bool {
    *n == DEFAULT_EVAL_EPISODES
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 100,
            steps_per_epoch: 4096,
            num_envs: 16,
            reset_each_epoch: false,
            checkpoint_every: 10,
            wall_clock: true,
            threads: 0,
            curriculum: CurriculumConfig::default(),
            block_line: 0.0,
            cost_zone_margin: 0.0,
            eval_every: 0,
            eval_episodes: DEFAULT_EVAL_EPISODES,
            eval_points: Vec::new(),
            eval_pass: None,
        }
    }
}

/// `[algo]`: PPO and CPPO hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlgoConfig {
    /// `ppo` or `cppo` (default: cppo).
    pub kind: AlgoKind,
    /// Reward discount γ (default: 0.99).
    pub gamma: f64,
    /// Reward GAE λ (default: 0.95).
    pub gae_lambda: f64,
    /// Cost discount (default: 0.99).
    pub cost_gamma: f64,
    /// Cost GAE λ (default: 0.95).
    pub cost_gae_lambda: f64,
    /// Bootstrap truncated episodes from the critic (false: treat the time limit as terminal,
    /// the report's bug) (default: true).
    pub bootstrap_truncation: bool,
    /// PPO clip range ε (default: 0.2).
    pub clip: f64,
    /// Passes over the epoch's data (default: 10).
    pub update_epochs: usize,
    /// Minibatch size; equal to `train.steps_per_epoch` for full-batch updates (default: 64).
    pub minibatch_size: usize,
    /// Critic updates per epoch as full-batch Adam steps instead of the minibatch loop
    /// (the report: 10); 0 = the critics follow the policy's minibatches (default: 0).
    pub critic_full_batch_steps: usize,
    /// Entropy bonus coefficient (default: 0).
    pub ent_coef: f64,
    /// Global gradient-norm clip per network, 0 = off (default: 0.5).
    pub max_grad_norm: f64,
    /// KL early-stop threshold on the approximate KL, 0 = off (default: 0.02).
    pub target_kl: f64,
    /// Where the KL stop is checked: `after_pass`, `before_step` or `minibatch` (default:
    /// before_step, measured best on the tuning seeds: results/README.md).
    pub kl_check: KlCheck,
    /// The critics keep training after a KL stop (default: true).
    pub critic_ignores_kl_stop: bool,
    /// Policy learning rate (default: 3e-4).
    pub pi_lr: f64,
    /// Critic learning rate (default: 1e-4).
    pub vf_lr: f64,
    /// Linear learning-rate decay to 0 over the run, `train.epochs` long, which therefore may
    /// not change on resume (default: false).
    pub lr_decay: bool,
    /// Adam epsilon (default: 1e-5).
    pub adam_eps: f64,
    /// Standardise advantages (default: true).
    pub norm_adv: bool,
    /// Running observation normalisation (default: true).
    pub norm_obs: bool,
    /// Clip of normalised observations (default: 5).
    pub obs_clip: f64,
    /// Hidden layer sizes of actor and critics (default: [64, 64]).
    pub hidden: Vec<usize>,
    /// Hidden activation (default: tanh).
    pub activation: Act,
    /// Initial log standard deviation of the policy (default: -0.5).
    pub log_std_init: f64,
    /// Advantage combination of CPPO (default: normalized).
    pub adv_combination: AdvCombination,
    /// The cost limit d and its unit (default: 10 per episode).
    pub cost_limit: CostLimit,
    /// Safety margin in [0, 1): the multiplier steers J towards (1 − margin)·d instead of d.
    /// A Lagrangian run settles with J oscillating around its target, and the deterministic
    /// policy evaluated afterwards lands on either side of it; a margin keeps the evaluated
    /// cost below the limit itself (default: 0, as OmniSafe).
    pub cost_margin: f64,
    /// What J is (default: episodes).
    pub cost_measure: CostMeasure,
    /// Episodes averaged for `cost_measure = "episodes"` (and the window of the other episode
    /// measures), counting back from the newest; the epoch's own episodes are always included
    /// (default: 20).
    pub cost_window: usize,
    /// Quantile q in (0, 1) of the recent episode costs for `cost_measure =
    /// "episode_quantile"` or `"episode_quantile_and_mean"`, linear interpolation between
    /// order statistics (numpy's default) (default: 0.9).
    pub cost_quantile: f64,
    /// When λ is updated (default: before).
    pub lambda_timing: LambdaTiming,
    /// Multiplier rule and its parameters.
    pub lagrange: LagrangeConfig,
    /// Saute RL (`kind = "saute"`).
    #[serde(skip_serializing_if = "is_default")]
    pub saute: SauteConfig,
    /// PPO-EarlyTerminated (`kind = "ppo_early_terminated"`).
    #[serde(skip_serializing_if = "is_default")]
    pub early_terminated: EarlyTerminatedConfig,
    /// CUP's projection step (`kind = "cup"`).
    #[serde(skip_serializing_if = "is_default")]
    pub cup: CupConfig,
}

impl Default for AlgoConfig {
    fn default() -> Self {
        Self {
            kind: AlgoKind::Cppo,
            gamma: 0.99,
            gae_lambda: 0.95,
            cost_gamma: 0.99,
            cost_gae_lambda: 0.95,
            bootstrap_truncation: true,
            clip: 0.2,
            update_epochs: 10,
            minibatch_size: 64,
            critic_full_batch_steps: 0,
            ent_coef: 0.0,
            max_grad_norm: 0.5,
            target_kl: 0.02,
            kl_check: KlCheck::BeforeStep,
            critic_ignores_kl_stop: true,
            pi_lr: 3e-4,
            vf_lr: 1e-4,
            lr_decay: false,
            adam_eps: 1e-5,
            norm_adv: true,
            norm_obs: true,
            obs_clip: 5.0,
            hidden: vec![64, 64],
            activation: Act::Tanh,
            log_std_init: -0.5,
            adv_combination: AdvCombination::Normalized,
            cost_limit: CostLimit::per_episode_limit(10.0),
            cost_margin: 0.0,
            cost_measure: CostMeasure::Episodes,
            cost_window: 20,
            cost_quantile: 0.9,
            lambda_timing: LambdaTiming::Before,
            lagrange: LagrangeConfig::default(),
            saute: SauteConfig::default(),
            early_terminated: EarlyTerminatedConfig::default(),
            cup: CupConfig::default(),
        }
    }
}

/// A whole experiment: what `cppo train --config FILE` reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Run seed: every random draw of the run derives from it, any u64 (default: 0). TOML
    /// integers stop at 2^63 − 1: larger seeds are written as a string, `seed = "18446744073709551615"`.
    #[serde(with = "seed_serde")]
    pub seed: u64,
    /// Budget and parallelism.
    pub train: TrainConfig,
    /// Algorithm.
    pub algo: AlgoConfig,
    /// Task.
    pub env: EnvConfig,
}

/// An invalid experiment setting: every key of the file is reported as an
/// [`InvalidSetting`] (`key: got value, expected …`), the task's and the multiplier's included.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A setting outside its range, or contradicting another one (`key` is the full dotted
    /// key, e.g. `algo.pi_lr`, `env.action_scale`).
    #[error(transparent)]
    Invalid(#[from] InvalidSetting),
    /// A multiplier setting (`[algo.lagrange]`, `algo.cost_limit`).
    #[error(transparent)]
    Lagrange(#[from] LagrangeError),
}

impl ConfigError {
    /// The dotted key the error names, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Invalid(e) => Some(&e.key),
            Self::Lagrange(e) => e.key(),
        }
    }
}

fn range<T: std::fmt::Display>(
    key: &'static str,
    value: T,
    ok: bool,
    expected: &'static str,
) -> Result<(), ConfigError> {
    Ok(InvalidSetting::check(key, value, ok, expected)?)
}

fn pos(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn nonneg(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

fn unit(v: f64) -> bool {
    v.is_finite() && (0.0..=1.0).contains(&v)
}

/// An experiment that passed [`ExperimentConfig::validate`] (linfa's checked parameters):
/// what [`crate::Trainer::from_checked`] takes, so a trainer never validates twice. Built only
/// by [`ExperimentConfig::checked`]; reads like the experiment through `Deref`.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedExperiment(ExperimentConfig);

impl CheckedExperiment {
    /// The experiment.
    pub fn into_inner(self) -> ExperimentConfig {
        self.0
    }
}

impl std::ops::Deref for CheckedExperiment {
    type Target = ExperimentConfig;

    fn deref(&self) -> &ExperimentConfig {
        &self.0
    }
}

impl TryFrom<ExperimentConfig> for CheckedExperiment {
    type Error = ConfigError;

    fn try_from(cfg: ExperimentConfig) -> Result<Self, ConfigError> {
        cfg.checked()
    }
}

impl ExperimentConfig {
    /// The experiment, validated ([`ExperimentConfig::validate`]).
    ///
    /// ```
    /// use cppo_algo::ExperimentConfig;
    /// let mut cfg = ExperimentConfig::default();
    /// assert!(cfg.clone().checked().is_ok());
    /// cfg.algo.pi_lr = -1.0;
    /// let err = cfg.checked().unwrap_err();
    /// assert_eq!(err.key(), Some("algo.pi_lr"));
    /// assert_eq!(err.to_string(), "algo.pi_lr: got -1, expected a finite number > 0");
    /// ```
    pub fn checked(self) -> Result<CheckedExperiment, ConfigError> {
        self.validate()?;
        Ok(CheckedExperiment(self))
    }

    /// Checks every field: raw settings → this → [`CheckedExperiment`] (via
    /// [`ExperimentConfig::checked`]); the first invalid key is the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let train = &self.train;
        range(
            "train.epochs",
            train.epochs,
            train.epochs >= 1,
            "an integer >= 1",
        )?;
        range(
            "train.num_envs",
            train.num_envs,
            train.num_envs >= 1 && train.num_envs <= 4096,
            "an integer in 1..=4096",
        )?;
        range(
            "train.threads",
            train.threads,
            train.threads <= 1024,
            "an integer in 0..=1024 (0 = one per core)",
        )?;
        range(
            "train.steps_per_epoch",
            train.steps_per_epoch,
            train.steps_per_epoch >= train.num_envs && train.steps_per_epoch % train.num_envs == 0,
            "a positive multiple of train.num_envs",
        )?;
        range(
            "train.curriculum.start",
            train.curriculum.start,
            unit(train.curriculum.start),
            "a difficulty in [0, 1]",
        )?;
        range(
            "train.block_line",
            train.block_line,
            unit(train.block_line),
            "a probability in [0, 1]",
        )?;
        range(
            "train.eval_episodes",
            train.eval_episodes,
            (1..=10_000).contains(&train.eval_episodes),
            "an integer in 1..=10000",
        )?;
        if train.eval_points.len() > 64 {
            return Err(InvalidSetting::new(
                "train.eval_points",
                format!("{} points", train.eval_points.len()),
                "at most 64 points",
            )
            .into());
        }
        for (i, p) in train.eval_points.iter().enumerate() {
            let pair = |kv: &str| {
                kv.split_once('=')
                    .is_some_and(|(k, v)| !k.trim().is_empty() && !v.trim().is_empty())
            };
            if !p.split(';').all(pair) {
                return Err(InvalidSetting::new(
                    format!("train.eval_points[{i}]"),
                    format!("{p:?}"),
                    "KEY=VALUE, several joined by ';' (a cppo robustness point such as \"delay=2\")",
                )
                .into());
            }
        }
        if let Some(pass) = train.eval_pass {
            range(
                "train.eval_pass.goal_rate",
                pass.goal_rate,
                unit(pass.goal_rate),
                "a rate in [0, 1]",
            )?;
            range(
                "train.eval_pass.crash_rate",
                pass.crash_rate,
                unit(pass.crash_rate),
                "a rate in [0, 1]",
            )?;
            if train.eval_every == 0 {
                return Err(InvalidSetting::new(
                    "train.eval_pass",
                    format!(
                        "goal_rate = {}, crash_rate = {}",
                        pass.goal_rate, pass.crash_rate
                    ),
                    "none while train.eval_every = 0 (it ranks validations)",
                )
                .into());
            }
        }
        if !train.eval_points.is_empty() && train.eval_every == 0 {
            return Err(InvalidSetting::new(
                "train.eval_points",
                format!("{} points", train.eval_points.len()),
                "none while train.eval_every = 0 (the points are validated only with it)",
            )
            .into());
        }
        range(
            "train.cost_zone_margin",
            train.cost_zone_margin,
            train.cost_zone_margin.is_finite() && train.cost_zone_margin >= 0.0,
            "a finite distance >= 0 (m)",
        )?;
        let algo = &self.algo;
        range(
            "algo.gamma",
            algo.gamma,
            unit(algo.gamma),
            "a number in [0, 1]",
        )?;
        range(
            "algo.gae_lambda",
            algo.gae_lambda,
            unit(algo.gae_lambda),
            "a number in [0, 1]",
        )?;
        range(
            "algo.cost_gamma",
            algo.cost_gamma,
            unit(algo.cost_gamma),
            "a number in [0, 1]",
        )?;
        range(
            "algo.cost_gae_lambda",
            algo.cost_gae_lambda,
            unit(algo.cost_gae_lambda),
            "a number in [0, 1]",
        )?;
        range(
            "algo.clip",
            algo.clip,
            pos(algo.clip) && algo.clip < 1.0,
            "a number in (0, 1)",
        )?;
        range(
            "algo.update_epochs",
            algo.update_epochs,
            algo.update_epochs >= 1,
            "an integer >= 1",
        )?;
        range(
            "algo.minibatch_size",
            algo.minibatch_size,
            algo.minibatch_size >= 1 && algo.minibatch_size <= train.steps_per_epoch,
            "an integer in 1..=train.steps_per_epoch",
        )?;
        range(
            "algo.ent_coef",
            algo.ent_coef,
            nonneg(algo.ent_coef),
            "a finite number >= 0",
        )?;
        range(
            "algo.max_grad_norm",
            algo.max_grad_norm,
            nonneg(algo.max_grad_norm),
            "a finite number >= 0 (0 = off)",
        )?;
        range(
            "algo.target_kl",
            algo.target_kl,
            nonneg(algo.target_kl),
            "a finite number >= 0 (0 = off)",
        )?;
        range(
            "algo.pi_lr",
            algo.pi_lr,
            pos(algo.pi_lr),
            "a finite number > 0",
        )?;
        range(
            "algo.vf_lr",
            algo.vf_lr,
            pos(algo.vf_lr),
            "a finite number > 0",
        )?;
        range(
            "algo.adam_eps",
            algo.adam_eps,
            pos(algo.adam_eps),
            "a finite number > 0",
        )?;
        range(
            "algo.obs_clip",
            algo.obs_clip,
            pos(algo.obs_clip),
            "a finite number > 0",
        )?;
        range(
            "algo.hidden",
            format!("{:?}", algo.hidden),
            !algo.hidden.is_empty()
                && algo.hidden.len() <= 8
                && algo.hidden.iter().all(|&h| (1..=4096).contains(&h)),
            "1 to 8 layer sizes in 1..=4096",
        )?;
        range(
            "algo.log_std_init",
            algo.log_std_init,
            algo.log_std_init.is_finite() && algo.log_std_init.abs() <= 10.0,
            "a finite number in [-10, 10]",
        )?;
        range(
            "algo.cost_limit.value",
            algo.cost_limit.value,
            pos(algo.cost_limit.value),
            "a finite number > 0",
        )?;
        range(
            "algo.cost_margin",
            algo.cost_margin,
            algo.cost_margin.is_finite() && (0.0..1.0).contains(&algo.cost_margin),
            "a number in [0, 1)",
        )?;
        range(
            "algo.cost_window",
            algo.cost_window,
            algo.cost_window >= 1,
            "an integer >= 1",
        )?;
        range(
            "algo.cost_quantile",
            algo.cost_quantile,
            algo.cost_quantile.is_finite() && algo.cost_quantile > 0.0 && algo.cost_quantile < 1.0,
            "a number in (0, 1)",
        )?;
        range(
            "algo.saute.gamma",
            algo.saute.gamma,
            algo.saute.gamma > 0.0 && algo.saute.gamma <= 1.0,
            "a number in (0, 1]",
        )?;
        range(
            "algo.saute.unsafe_reward",
            algo.saute.unsafe_reward,
            algo.saute.unsafe_reward.is_finite(),
            "a finite number",
        )?;
        if let Some(p) = algo.early_terminated.cut_penalty {
            range(
                "algo.early_terminated.cut_penalty",
                p,
                nonneg(p),
                "a finite number >= 0 (omit for env.reward.crash_penalty)",
            )?;
        }
        if let Some(e) = algo.cup.epochs {
            range("algo.cup.epochs", e, e >= 1, "an integer >= 1")?;
        }
        if let Some(k) = algo.cup.target_kl {
            range(
                "algo.cup.target_kl",
                k,
                nonneg(k),
                "a finite number >= 0 (0 = off)",
            )?;
        }
        if algo.kind == AlgoKind::Cup {
            range(
                "algo.gamma",
                algo.gamma,
                algo.gamma < 1.0,
                "a number in [0, 1) for algo.kind = \"cup\" (its cost weight divides by 1 - gamma)",
            )?;
        }
        if algo.kind == AlgoKind::Saute {
            if let Some(b) = self.env.obs.safety_budget {
                return Err(InvalidSetting::new(
                    "env.obs.safety_budget",
                    format!("{{ limit = {}, gamma = {} }}", b.limit, b.gamma),
                    "no value: algo.kind = \"saute\" sets it from algo.cost_limit and \
                     [algo.saute]; leave it out",
                )
                .into());
            }
        }
        algo.lagrange.validate()?;
        self.env.validate()?;
        self.task_env().validate()?;
        Ok(())
    }

    /// The task the policy acts in: `env`, plus for `algo.kind = "saute"` the safety budget
    /// in the observation (`env.obs.safety_budget` from `algo.cost_limit` per episode and
    /// `algo.saute.gamma`). Training, evaluation, export and the Python policy all build
    /// their environments from this, so the budget is observed wherever the policy runs.
    pub fn task_env(&self) -> EnvConfig {
        let mut env = self.env.clone();
        if self.algo.kind == AlgoKind::Saute {
            env.obs.safety_budget = Some(BudgetObs {
                limit: self.limit_per_episode(),
                gamma: self.algo.saute.gamma,
            });
        }
        env
    }

    /// The task of the training environments: [`ExperimentConfig::task_env`] with
    /// `train.block_line` and `train.cost_zone_margin`.
    pub fn train_env(&self) -> EnvConfig {
        let mut env = self.task_env();
        if self.train.block_line > 0.0 {
            env.random.block_line = self.train.block_line;
        }
        if self.train.cost_zone_margin > 0.0 {
            env.cost.zone_margin = self.train.cost_zone_margin;
        }
        env
    }

    /// The cost limit in the units the multiplier compares J with.
    pub fn limit_for_multiplier(&self) -> f64 {
        let h = self.env.horizon_steps() as usize;
        match self.algo.cost_measure {
            CostMeasure::Episodes
            | CostMeasure::EpisodeQuantile
            | CostMeasure::EpisodeQuantileAndMean => {
                self.algo.cost_limit.in_units(CostPer::Episode, h)
            }
            CostMeasure::EpochSteps => self.algo.cost_limit.in_units(CostPer::Step, h),
        }
    }

    /// The cost limit per episode (for reports).
    pub fn limit_per_episode(&self) -> f64 {
        self.algo
            .cost_limit
            .in_units(CostPer::Episode, self.env.horizon_steps() as usize)
    }

    /// Whether λ can change in this experiment.
    pub fn uses_multiplier(&self) -> bool {
        self.algo.kind.has_multiplier() && self.algo.lagrange.rule != UpdateRule::Fixed
    }
}

/// A u64 seed in TOML, whose integers are signed 64-bit: written as an integer up to
/// 2^63 − 1 and as a decimal string above; read from either.
pub mod seed_serde {
    use serde::{de, Deserializer, Serializer};

    /// Integer when it fits TOML, decimal string otherwise.
    pub fn serialize<S: Serializer>(seed: &u64, s: S) -> Result<S::Ok, S::Error> {
        match i64::try_from(*seed) {
            Ok(v) => s.serialize_i64(v),
            Err(_) => s.serialize_str(&seed.to_string()),
        }
    }

    /// A non-negative integer or a decimal string of one.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        struct V;
        impl de::Visitor<'_> for V {
            type Value = u64;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an integer in 0..=18446744073709551615 (a string above 2^63 - 1)")
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<u64, E> {
                Ok(v)
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<u64, E> {
                u64::try_from(v).map_err(|_| E::invalid_value(de::Unexpected::Signed(v), &self))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<u64, E> {
                v.trim()
                    .parse()
                    .map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self))
            }
        }
        d.deserialize_any(V)
    }
}
