//! The Lagrange multiplier λ of Constrained PPO and its update rules.
//!
//! The constrained objective `max J_R  s.t.  J_C ≤ d` is optimised as
//! `max_π min_{λ ≥ 0} J_R − λ·(J_C − d)`: the policy step uses the combined advantage
//! (`A_R − λ·A_C`, see the trainer), and once per epoch λ is moved by one of the rules below,
//! fed with `J` (the measured cost, e.g. mean undiscounted episode cost) and the limit `d`.
//!
//! # Rules (`algo.lagrange.rule`)
//!
//! With the error `e = J − d` (or `(J − d)/d`, see [`ErrorScale`]) and `λ_max` the upper bound:
//!
//! | rule | update | defaults |
//! | --- | --- | --- |
//! | `fixed` | λ stays at `lambda_init` (fixed-λ sweeps; `lambda_init = 0` is PPO) | — |
//! | `gd` (the report) | `λ ← min(max(0, λ + lr·e), λ_max)` | lr 0.02, λ_max unbounded |
//! | `adam` (OmniSafe PPOLag, **default**) | Adam step on the loss `−λ·e` (gradient `−e`) of the raw parameter λ, then clamp to `[0, λ_max]` | lr 0.035, β 0.9/0.999, eps 1e-8, λ_max unbounded |
//! | `pid` (Stooke et al. 2020, OmniSafe CPPOPID) | positional PID, below | Kp 0.1, Ki 0.01, Kd 0.01, EMA α 0.95, delay 10 epochs, λ_max 100 |
//!
//! λ starts at `lambda_init` (default 0.001, OmniSafe's; the report's code used 0.1) for every
//! rule. The PID rule, once per call:
//!
//! ```text
//! I  = max(0, I + Ki·e)                     (I starts at lambda_init)
//! P  = α_p·P + (1 − α_p)·e                  (EMA of the error, starts at 0)
//! Jd = α_d·Jd + (1 − α_d)·J                 (EMA of the cost, starts at 0)
//! D  = max(0, Jd − Jd[k − delay])           (Jd[k − delay] = 0 while k ≤ delay)
//! λ  = clamp(Kp·P + I + Kd·D, 0, λ_max)
//! ```
//!
//! which is OmniSafe's `PIDLagrangian.pid_update` (without its `diff_norm` / `sum_norm` options).
//! One difference: OmniSafe reports λ = 0 before the first update, here it is `lambda_init`
//! (= the formula's value with P = D = 0). [`Multiplier::terms`] exposes `Kp·P`, `I` and
//! `Kd·D` for logging. The integral is not clamped at `λ_max` (as in OmniSafe): after a long
//! violation it must unwind before λ leaves the bound.
//!
//! Adam normalises the step: its first step is `lr` whatever the size of `e`, and later steps
//! stay of order `lr`, so λ moves by about `lr` per epoch while the sign of `e` persists. The
//! `gd` and `pid` rules scale with `e`, so their gains depend on the cost's units.
//!
//! # Units
//!
//! `J` and `d` must be in the same units. OmniSafe's gains are tuned for episode costs of order
//! 25 (`d = 25` per 1000-step episode); the report fed a per-step mean (`d = 0.05`), so its
//! error was of order 0.01 and λ moved by about 0.0006 per epoch. [`CostLimit`] states a limit
//! per step or per episode and converts with the horizon (`d_episode = d_step × horizon`);
//! `error_scale = "relative"` makes the gains unit-free (`e = (J − d)/d`).
//!
//! # Checkpoints
//!
//! [`Multiplier`] (configuration and full state: λ, Adam moments, PID terms and the history
//! of the cost EMA) serialises with serde; `f64` values round-trip exactly through
//! `serde_json` (`float_roundtrip`), so a resumed run continues bit-identically.
//!
//! ```
//! use cppo_algo::lagrange::{CostLimit, LagrangeConfig, Multiplier};
//!
//! // The report's rule: per-step limit 0.05, lr 0.02, λ₀ 0.1. An epoch without cost:
//! let mut gd = Multiplier::new(LagrangeConfig::report());
//! assert!((gd.update(0.0, 0.05) - (0.1 - 0.02 * 0.05)).abs() < 1e-15); // 0.099
//! for _ in 0..200 {
//!     gd.update(0.0, 0.05);
//! }
//! assert_eq!(gd.lambda(), 0.0); // reached 0 after 100 epochs and stays there
//!
//! // OmniSafe PPOLag (the default): Adam's first step is lr = 0.035, for any error size.
//! let mut adam = Multiplier::new(LagrangeConfig::default());
//! assert!((adam.update(30.0, 25.0) - (0.001 + 0.035)).abs() < 1e-9);
//!
//! // OmniSafe CPPOPID, one epoch with J = 35, d = 25 (e = 10):
//! // I = 0.001 + 0.01·10 = 0.101, P = 0.05·10 = 0.5, Jd = 0.05·35 = 1.75 = D,
//! // λ = 0.1·0.5 + 0.101 + 0.01·1.75 = 0.1685.
//! let mut pid = Multiplier::new(LagrangeConfig::omnisafe_cppo_pid());
//! assert!((pid.update(35.0, 25.0) - 0.1685).abs() < 1e-12);
//! let t = pid.terms();
//! assert!((t.p - 0.05).abs() < 1e-12 && (t.i - 0.101).abs() < 1e-12);
//!
//! // Limits per step or per episode: 0.05 per step over a 240-step episode is 12 per episode.
//! let d = CostLimit::per_step_limit(0.05);
//! assert!((d.per_episode(240) - 12.0).abs() < 1e-12);
//! ```

use std::collections::VecDeque;

use serde::{Deserialize, Deserializer, Serialize};

/// Configuration key of [`LagrangeConfig`], used in error messages.
pub const CONFIG_KEY: &str = "algo.lagrange";

/// Default `lr` of the `gd` rule (the report's α).
pub const GD_LR_DEFAULT: f64 = 0.02;
/// Default `lr` of the `adam` rule (OmniSafe PPOLag).
pub const ADAM_LR_DEFAULT: f64 = 0.035;
/// Default `lambda_max` of the `pid` rule (OmniSafe CPPOPID).
pub const PID_LAMBDA_MAX_DEFAULT: f64 = 100.0;

/// How λ is updated once per epoch. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateRule {
    /// λ never changes (fixed-λ baselines; `lambda_init = 0` reproduces PPO).
    Fixed,
    /// Plain projected gradient step `λ ← max(0, λ + lr·e)` (the report).
    Gd,
    /// Adam on the loss `−λ·e`, then clamp to `[0, λ_max]` (OmniSafe PPOLag).
    #[default]
    Adam,
    /// PID Lagrangian (Stooke, Achiam & Abbeel 2020; OmniSafe CPPOPID).
    Pid,
}

/// How the constraint error fed to the rule is formed from the cost `J` and the limit `d`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorScale {
    /// `e = J − d`, in the cost's units (OmniSafe; gains depend on the units).
    #[default]
    None,
    /// `e = (J − d)/d`, the violation as a fraction of the limit (needs `d > 0`). The PID
    /// derivative then also uses `J/d`, so every gain is per unit of relative violation and
    /// the same gains work for per-step and per-episode limits.
    Relative,
}

/// Parameters of the multiplier (`[algo.lagrange]`). Every field has a default; unknown keys
/// are rejected. Fields a rule does not use are ignored by it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LagrangeConfig {
    /// Update rule: `fixed`, `gd`, `adam` or `pid` (default: `adam`).
    pub rule: UpdateRule,
    /// Initial λ, dimensionless penalty weight, ≥ 0 (default: 0.001). For `pid` this seeds
    /// the integral term.
    pub lambda_init: f64,
    /// Upper bound of λ, dimensionless, ≥ 0 and finite; omit for the rule's default
    /// (default: unbounded for `gd` and `adam`, 100 for `pid`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda_max: Option<f64>,
    /// How the error is formed from `J` and `d`: `none` (`J − d`) or `relative`
    /// (`(J − d)/d`) (default: `none`).
    pub error_scale: ErrorScale,
    /// Bound on the (scaled) error: `e` is clipped to `[−error_clip, error_clip]` before the
    /// rule sees it, and the PID derivative sees the cost clipped to match. With crashes
    /// charged the rest of the horizon, an untrained policy's J is tens of times the limit;
    /// unbounded, that early error winds the integral up for hundreds of epochs. With
    /// `error_scale = "relative"`, 1 makes rise and fall symmetric (J = 0 gives e = −1).
    /// > 0 and finite; omit for no bound (default: none, as OmniSafe).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_clip: Option<f64>,
    /// Epochs at the start of a run during which λ stays at `lambda_init` and the rule's state
    /// (integral, averages, Adam moments) does not move. An untrained policy crashes in most
    /// episodes, and with crashes charged the rest of the horizon its J is tens of times the
    /// limit: without a warm-up those epochs wind λ up before the policy can fly, and
    /// 1/(1 + λ) shrinks the reward signal that would teach it (default: 0).
    pub warmup_epochs: u64,
    /// Learning rate of `gd` and `adam`, λ per unit of error per epoch for `gd`, λ per
    /// epoch (roughly) for `adam`; > 0; omit for the rule's default (default: 0.02 for `gd`,
    /// 0.035 for `adam`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
    /// Adam first-moment decay per epoch, in [0, 1) (default: 0.9).
    pub adam_beta1: f64,
    /// Adam second-moment decay per epoch, in [0, 1) (default: 0.999).
    pub adam_beta2: f64,
    /// Adam denominator epsilon, in error units, > 0 (default: 1e-8).
    pub adam_eps: f64,
    /// PID proportional gain, λ per unit of (EMA) error, ≥ 0 (default: 0.1).
    pub kp: f64,
    /// PID integral gain, λ per unit of error per epoch, ≥ 0 (default: 0.01).
    pub ki: f64,
    /// PID derivative gain, λ per unit of cost rise over `d_delay` epochs, ≥ 0
    /// (default: 0.01).
    pub kd: f64,
    /// PID EMA factor of the error (weight of the old value per epoch), in [0, 1)
    /// (default: 0.95).
    pub ema_alpha_p: f64,
    /// PID EMA factor of the cost used by the derivative, in [0, 1) (default: 0.95).
    pub ema_alpha_d: f64,
    /// PID derivative delay, epochs, ≥ 1: `D` compares the cost EMA with its value this many
    /// epochs earlier (default: 10).
    pub d_delay: usize,
}

impl Default for LagrangeConfig {
    fn default() -> Self {
        Self {
            rule: UpdateRule::Adam,
            lambda_init: 0.001,
            lambda_max: None,
            error_scale: ErrorScale::None,
            error_clip: None,
            warmup_epochs: 0,
            lr: None,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            kp: 0.1,
            ki: 0.01,
            kd: 0.01,
            ema_alpha_p: 0.95,
            ema_alpha_d: 0.95,
            d_delay: 10,
        }
    }
}

impl LagrangeConfig {
    /// The report's code: `gd`, λ₀ 0.1, lr 0.02, λ clipped to `[0, 1e6]` (feed it the mean
    /// per-step cost and `d = 0.05` to reproduce it).
    pub fn report() -> Self {
        Self {
            rule: UpdateRule::Gd,
            lambda_init: 0.1,
            lambda_max: Some(1e6),
            lr: Some(GD_LR_DEFAULT),
            ..Self::default()
        }
    }

    /// OmniSafe PPOLag: `adam`, λ₀ 0.001, lr 0.035, unbounded (equal to [`Default`]).
    pub fn omnisafe_ppo_lag() -> Self {
        Self::default()
    }

    /// OmniSafe CPPOPID: `pid`, Kp 0.1, Ki 0.01, Kd 0.01, α 0.95, delay 10, λ₀ 0.001, λ_max 100.
    pub fn omnisafe_cppo_pid() -> Self {
        Self {
            rule: UpdateRule::Pid,
            ..Self::default()
        }
    }

    /// The learning rate the rule uses: `lr`, or the rule's default (0 for `fixed` and `pid`,
    /// which have none).
    pub fn effective_lr(&self) -> f64 {
        match self.rule {
            UpdateRule::Gd => self.lr.unwrap_or(GD_LR_DEFAULT),
            UpdateRule::Adam => self.lr.unwrap_or(ADAM_LR_DEFAULT),
            UpdateRule::Fixed | UpdateRule::Pid => self.lr.unwrap_or(0.0),
        }
    }

    /// The upper bound the rule uses: `lambda_max`, or the rule's default (∞, or 100 for `pid`).
    pub fn effective_lambda_max(&self) -> f64 {
        self.lambda_max.unwrap_or(match self.rule {
            UpdateRule::Pid => PID_LAMBDA_MAX_DEFAULT,
            _ => f64::INFINITY,
        })
    }

    /// Checks every field; the error names the first invalid key and its value.
    pub fn validate(&self) -> Result<(), LagrangeError> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let unit = |v: f64| (0.0..1.0).contains(&v);
        if !nonneg(self.lambda_init) {
            return Err(LagrangeError::LambdaInit(self.lambda_init));
        }
        if let Some(m) = self.lambda_max {
            if !nonneg(m) {
                return Err(LagrangeError::LambdaMax(m));
            }
        }
        let max = self.effective_lambda_max();
        if self.lambda_init > max {
            return Err(LagrangeError::LambdaInitAboveMax {
                init: self.lambda_init,
                max,
            });
        }
        if let Some(lr) = self.lr {
            if !pos(lr) {
                return Err(LagrangeError::Lr(lr));
            }
        }
        if let Some(c) = self.error_clip {
            if !pos(c) {
                return Err(LagrangeError::ErrorClip(c));
            }
        }
        if !unit(self.adam_beta1) {
            return Err(LagrangeError::AdamBeta1(self.adam_beta1));
        }
        if !unit(self.adam_beta2) {
            return Err(LagrangeError::AdamBeta2(self.adam_beta2));
        }
        if !pos(self.adam_eps) {
            return Err(LagrangeError::AdamEps(self.adam_eps));
        }
        if !nonneg(self.kp) {
            return Err(LagrangeError::Kp(self.kp));
        }
        if !nonneg(self.ki) {
            return Err(LagrangeError::Ki(self.ki));
        }
        if !nonneg(self.kd) {
            return Err(LagrangeError::Kd(self.kd));
        }
        if !unit(self.ema_alpha_p) {
            return Err(LagrangeError::EmaAlphaP(self.ema_alpha_p));
        }
        if !unit(self.ema_alpha_d) {
            return Err(LagrangeError::EmaAlphaD(self.ema_alpha_d));
        }
        if self.d_delay == 0 {
            return Err(LagrangeError::DDelay(self.d_delay));
        }
        Ok(())
    }
}

/// Invalid configuration, checkpoint state or update input of the multiplier.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LagrangeError {
    /// `lambda_init` is negative or not finite.
    #[error("algo.lagrange.lambda_init must be >= 0 and finite, got {0}")]
    LambdaInit(f64),
    /// `lambda_max` is negative or not finite.
    #[error(
        "algo.lagrange.lambda_max must be >= 0 and finite (omit it for the rule's default), got {0}"
    )]
    LambdaMax(f64),
    /// `lambda_init` exceeds the (effective) `lambda_max`.
    #[error("algo.lagrange.lambda_init must be <= algo.lagrange.lambda_max ({max}), got {init}")]
    LambdaInitAboveMax {
        /// The configured `lambda_init`.
        init: f64,
        /// The effective upper bound.
        max: f64,
    },
    /// `lr` is not positive and finite.
    #[error("algo.lagrange.lr must be > 0 and finite, got {0}")]
    Lr(f64),
    /// `error_clip` is not positive and finite.
    #[error("algo.lagrange.error_clip must be > 0 and finite (omit it for no bound), got {0}")]
    ErrorClip(f64),
    /// `adam_beta1` is outside [0, 1).
    #[error("algo.lagrange.adam_beta1 must be in [0, 1), got {0}")]
    AdamBeta1(f64),
    /// `adam_beta2` is outside [0, 1).
    #[error("algo.lagrange.adam_beta2 must be in [0, 1), got {0}")]
    AdamBeta2(f64),
    /// `adam_eps` is not positive and finite.
    #[error("algo.lagrange.adam_eps must be > 0 and finite, got {0}")]
    AdamEps(f64),
    /// `kp` is negative or not finite.
    #[error("algo.lagrange.kp must be >= 0 and finite, got {0}")]
    Kp(f64),
    /// `ki` is negative or not finite.
    #[error("algo.lagrange.ki must be >= 0 and finite, got {0}")]
    Ki(f64),
    /// `kd` is negative or not finite.
    #[error("algo.lagrange.kd must be >= 0 and finite, got {0}")]
    Kd(f64),
    /// `ema_alpha_p` is outside [0, 1).
    #[error("algo.lagrange.ema_alpha_p must be in [0, 1), got {0}")]
    EmaAlphaP(f64),
    /// `ema_alpha_d` is outside [0, 1).
    #[error("algo.lagrange.ema_alpha_d must be in [0, 1), got {0}")]
    EmaAlphaD(f64),
    /// `d_delay` is 0.
    #[error("algo.lagrange.d_delay must be >= 1, got {0}")]
    DDelay(usize),
    /// A cost limit's value is negative or not finite (`key` names the limit's table).
    #[error("{key}.value must be >= 0 and finite, got {value}")]
    CostLimitValue {
        /// Configuration key of the limit, e.g. `algo.cost_limit`.
        key: String,
        /// The offending value.
        value: f64,
    },
    /// A deserialised [`Multiplier`] state is inconsistent.
    #[error("lagrange multiplier state: {0}")]
    State(String),
    /// The measured cost passed to [`Multiplier::update`] is not finite.
    #[error("lagrange update: the cost J must be finite, got {0}")]
    NonFiniteCost(f64),
    /// The limit passed to [`Multiplier::update`] is not finite.
    #[error("lagrange update: the cost limit d must be finite, got {0}")]
    NonFiniteLimit(f64),
    /// `error_scale = "relative"` with a limit `d ≤ 0`.
    #[error("lagrange update: algo.lagrange.error_scale = \"relative\" needs a cost limit d > 0, got {0}")]
    RelativeNeedsPositiveLimit(f64),
}

impl LagrangeError {
    /// The configuration key the error is about, if it is about one.
    pub fn key(&self) -> Option<&str> {
        Some(match self {
            Self::LambdaInit(_) | Self::LambdaInitAboveMax { .. } => "algo.lagrange.lambda_init",
            Self::LambdaMax(_) => "algo.lagrange.lambda_max",
            Self::Lr(_) => "algo.lagrange.lr",
            Self::ErrorClip(_) => "algo.lagrange.error_clip",
            Self::AdamBeta1(_) => "algo.lagrange.adam_beta1",
            Self::AdamBeta2(_) => "algo.lagrange.adam_beta2",
            Self::AdamEps(_) => "algo.lagrange.adam_eps",
            Self::Kp(_) => "algo.lagrange.kp",
            Self::Ki(_) => "algo.lagrange.ki",
            Self::Kd(_) => "algo.lagrange.kd",
            Self::EmaAlphaP(_) => "algo.lagrange.ema_alpha_p",
            Self::EmaAlphaD(_) => "algo.lagrange.ema_alpha_d",
            Self::DDelay(_) => "algo.lagrange.d_delay",
            Self::RelativeNeedsPositiveLimit(_) => "algo.lagrange.error_scale",
            Self::CostLimitValue { key, .. } => key.as_str(),
            Self::State(_) | Self::NonFiniteCost(_) | Self::NonFiniteLimit(_) => return None,
        })
    }
}

/// What a cost limit is counted over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostPer {
    /// Mean cost per environment step.
    Step,
    /// Undiscounted total cost per episode.
    Episode,
}

/// A cost limit `d` with its unit, e.g. `{ value = 25.0, per = "episode" }`.
/// Conversion assumes full-length episodes: `d_episode = d_step × horizon_steps`.
///
/// `value` is required whenever the table is written: a partial `{ per = "step" }` is an
/// error, not a silent default (25 per step would be 6000 per 240-step episode and could
/// never bind).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostLimit {
    /// The limit, cost units per step or per episode, ≥ 0 (required).
    pub value: f64,
    /// `step` or `episode` (default: `episode`).
    #[serde(default = "default_per")]
    pub per: CostPer,
}

fn default_per() -> CostPer {
    CostPer::Episode
}

impl Default for CostLimit {
    fn default() -> Self {
        Self::per_episode_limit(25.0)
    }
}

impl CostLimit {
    /// A limit on the mean cost per step.
    pub fn per_step_limit(value: f64) -> Self {
        Self {
            value,
            per: CostPer::Step,
        }
    }

    /// A limit on the total cost per episode.
    pub fn per_episode_limit(value: f64) -> Self {
        Self {
            value,
            per: CostPer::Episode,
        }
    }

    /// The limit per episode of `horizon_steps` steps.
    ///
    /// # Panics
    /// If `horizon_steps` is 0.
    pub fn per_episode(&self, horizon_steps: usize) -> f64 {
        assert!(horizon_steps > 0, "CostLimit: horizon_steps must be > 0");
        match self.per {
            CostPer::Episode => self.value,
            CostPer::Step => self.value * horizon_steps as f64,
        }
    }

    /// The limit per step, for episodes of `horizon_steps` steps.
    ///
    /// # Panics
    /// If `horizon_steps` is 0.
    pub fn per_step(&self, horizon_steps: usize) -> f64 {
        assert!(horizon_steps > 0, "CostLimit: horizon_steps must be > 0");
        match self.per {
            CostPer::Step => self.value,
            CostPer::Episode => self.value / horizon_steps as f64,
        }
    }

    /// The limit in the unit `per`.
    ///
    /// # Panics
    /// If `horizon_steps` is 0.
    pub fn in_units(&self, per: CostPer, horizon_steps: usize) -> f64 {
        match per {
            CostPer::Step => self.per_step(horizon_steps),
            CostPer::Episode => self.per_episode(horizon_steps),
        }
    }

    /// Checks that the value is ≥ 0 and finite; `key` names the limit's table in messages
    /// (e.g. `algo.cost_limit`).
    pub fn validate(&self, key: &str) -> Result<(), LagrangeError> {
        if self.value.is_finite() && self.value >= 0.0 {
            Ok(())
        } else {
            Err(LagrangeError::CostLimitValue {
                key: key.to_owned(),
                value: self.value,
            })
        }
    }
}

/// The PID contributions to λ after the last update: `λ = clamp(p + i + d, 0, λ_max)`.
/// All zero for the other rules.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PidTerms {
    /// Proportional contribution `Kp·P` (P = EMA of the error), may be negative.
    pub p: f64,
    /// Integral term `I` (≥ 0, includes `Ki` and the seed `lambda_init`).
    pub i: f64,
    /// Derivative contribution `Kd·D` (≥ 0).
    pub d: f64,
}

/// The multiplier λ with its configuration and the state of its update rule.
///
/// Serialises (serde) with all its state; deserialisation checks the configuration and the
/// state's consistency.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Multiplier {
    config: LagrangeConfig,
    lambda: f64,
    updates: u64,
    last_error: f64,
    adam_m: f64,
    adam_v: f64,
    pid_p: f64,
    pid_i: f64,
    pid_d: f64,
    cost_ema: f64,
    cost_history: VecDeque<f64>,
}

/// The serialised fields of [`Multiplier`], checked before use.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MultiplierState {
    config: LagrangeConfig,
    lambda: f64,
    updates: u64,
    last_error: f64,
    adam_m: f64,
    adam_v: f64,
    pid_p: f64,
    pid_i: f64,
    pid_d: f64,
    cost_ema: f64,
    cost_history: VecDeque<f64>,
}

impl<'de> Deserialize<'de> for Multiplier {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let s = MultiplierState::deserialize(deserializer)?;
        let m = Multiplier {
            config: s.config,
            lambda: s.lambda,
            updates: s.updates,
            last_error: s.last_error,
            adam_m: s.adam_m,
            adam_v: s.adam_v,
            pid_p: s.pid_p,
            pid_i: s.pid_i,
            pid_d: s.pid_d,
            cost_ema: s.cost_ema,
            cost_history: s.cost_history,
        };
        m.check_state().map_err(serde::de::Error::custom)?;
        Ok(m)
    }
}

impl Multiplier {
    /// A multiplier at `lambda_init` with a fresh rule state.
    ///
    /// # Panics
    /// If the configuration is invalid (see [`LagrangeConfig::validate`]); use
    /// [`Multiplier::try_new`] to get the error instead.
    pub fn new(config: LagrangeConfig) -> Self {
        Self::try_new(config).unwrap_or_else(|e| panic!("{e}"))
    }

    /// A multiplier at `lambda_init`, or the configuration's first error.
    pub fn try_new(config: LagrangeConfig) -> Result<Self, LagrangeError> {
        config.validate()?;
        let lambda = config.lambda_init;
        let mut cost_history = VecDeque::with_capacity(config.d_delay + 1);
        cost_history.push_back(0.0);
        Ok(Self {
            lambda,
            updates: 0,
            last_error: 0.0,
            adam_m: 0.0,
            adam_v: 0.0,
            pid_p: 0.0,
            pid_i: lambda,
            pid_d: 0.0,
            cost_ema: 0.0,
            cost_history,
            config,
        })
    }

    /// The current λ (≥ 0).
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// The configuration.
    pub fn config(&self) -> &LagrangeConfig {
        &self.config
    }

    /// Number of updates applied so far (epochs).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The (scaled) error `e` of the last update (0 before the first).
    pub fn last_error(&self) -> f64 {
        self.last_error
    }

    /// The PID contributions after the last update (initially `i = lambda_init`); all zero for
    /// the other rules.
    pub fn terms(&self) -> PidTerms {
        match self.config.rule {
            UpdateRule::Pid => PidTerms {
                p: self.config.kp * self.pid_p,
                i: self.pid_i,
                d: self.config.kd * self.pid_d,
            },
            _ => PidTerms::default(),
        }
    }

    /// One epoch's update with the measured cost `j` and the limit `d` (same units), returning
    /// the new λ.
    ///
    /// # Panics
    /// If `j` or `d` is not finite, or `error_scale` is `relative` and `d ≤ 0`; use
    /// [`Multiplier::try_update`] to get the error instead.
    pub fn update(&mut self, j: f64, d: f64) -> f64 {
        self.try_update(j, d).unwrap_or_else(|e| panic!("{e}"))
    }

    /// [`Multiplier::update`], returning an error (and leaving the state unchanged) for invalid
    /// inputs.
    pub fn try_update(&mut self, j: f64, d: f64) -> Result<f64, LagrangeError> {
        if !j.is_finite() {
            return Err(LagrangeError::NonFiniteCost(j));
        }
        if !d.is_finite() {
            return Err(LagrangeError::NonFiniteLimit(d));
        }
        let (mut e, mut cost, base) = match self.config.error_scale {
            ErrorScale::None => (j - d, j, d),
            ErrorScale::Relative => {
                if d <= 0.0 {
                    return Err(LagrangeError::RelativeNeedsPositiveLimit(d));
                }
                ((j - d) / d, j / d, 1.0)
            }
        };
        if let Some(c) = self.config.error_clip {
            e = e.clamp(-c, c);
            cost = e + base;
        }
        let c = &self.config;
        let max = c.effective_lambda_max();
        let warming_up = self.updates < c.warmup_epochs;
        self.updates = self.updates.saturating_add(1);
        self.last_error = e;
        if warming_up {
            return Ok(self.lambda);
        }
        match c.rule {
            UpdateRule::Fixed => {}
            UpdateRule::Gd => {
                self.lambda = (self.lambda + c.effective_lr() * e).max(0.0).min(max);
            }
            UpdateRule::Adam => {
                // torch.optim.Adam (no weight decay, no amsgrad) on the loss −λ·e.
                let g = -e;
                let (b1, b2) = (c.adam_beta1, c.adam_beta2);
                self.adam_m = b1 * self.adam_m + (1.0 - b1) * g;
                self.adam_v = b2 * self.adam_v + (1.0 - b2) * g * g;
                // Steps of the rule itself: the warm-up epochs do not count.
                let t = i32::try_from(self.updates - c.warmup_epochs).unwrap_or(i32::MAX);
                let bc1 = 1.0 - b1.powi(t);
                let bc2 = 1.0 - b2.powi(t);
                let step_size = c.effective_lr() / bc1;
                let denom = self.adam_v.sqrt() / bc2.sqrt() + c.adam_eps;
                self.lambda = (self.lambda - step_size * (self.adam_m / denom))
                    .max(0.0)
                    .min(max);
            }
            UpdateRule::Pid => {
                let (ap, ad) = (c.ema_alpha_p, c.ema_alpha_d);
                self.pid_i = (self.pid_i + c.ki * e).max(0.0);
                self.pid_p = ap * self.pid_p + (1.0 - ap) * e;
                self.cost_ema = ad * self.cost_ema + (1.0 - ad) * cost;
                let old = self.cost_history.front().copied().unwrap_or(0.0);
                self.pid_d = (self.cost_ema - old).max(0.0);
                let out = c.kp * self.pid_p + self.pid_i + c.kd * self.pid_d;
                self.lambda = out.max(0.0).min(max);
                self.cost_history.push_back(self.cost_ema);
                while self.cost_history.len() > c.d_delay {
                    self.cost_history.pop_front();
                }
            }
        }
        Ok(self.lambda)
    }

    /// Consistency of a deserialised state.
    fn check_state(&self) -> Result<(), LagrangeError> {
        self.config.validate()?;
        let bad = |what: &str| Err(LagrangeError::State(what.to_owned()));
        let finite = [
            self.lambda,
            self.last_error,
            self.adam_m,
            self.adam_v,
            self.pid_p,
            self.pid_i,
            self.pid_d,
            self.cost_ema,
        ];
        if finite.iter().any(|v| !v.is_finite()) || self.cost_history.iter().any(|v| !v.is_finite())
        {
            return bad("non-finite value");
        }
        if self.lambda < 0.0 || self.lambda > self.config.effective_lambda_max() {
            return bad("lambda outside [0, lambda_max]");
        }
        if self.adam_v < 0.0 || self.pid_i < 0.0 || self.pid_d < 0.0 {
            return bad("negative Adam second moment, PID integral or PID derivative");
        }
        let n = self.cost_history.len();
        if n == 0 || n > self.config.d_delay {
            return bad("cost history length must be in 1..=d_delay");
        }
        Ok(())
    }
}
