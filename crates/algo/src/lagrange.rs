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
//! `Kd·D` for logging. By default the integral is not clamped at `λ_max` (as in OmniSafe):
//! after a long violation it must unwind before λ leaves the bound. `integral_max` bounds it
//! (anti-windup): `I = min(I, integral_max)` after each step.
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
//! In memory each rule keeps only its own parameters and state (one enum variant per rule:
//! none for `fixed` and `gd`, the moments and step count for `adam`, P, I, D, the cost EMA and
//! its history for `pid`). [`Multiplier`] (configuration and full state) serialises with serde
//! as one flat record, `adam_m`, `adam_v`, `pid_p` (P), `pid_i` (I), `pid_d` (D), `cost_ema`,
//! `cost_history`, where the fields of the rules not configured hold their initial values: the
//! format checkpoints have always had. Reading one checks that the state fits the rule. `f64`
//! values round-trip exactly through `serde_json` (`float_roundtrip`), so a resumed run
//! continues bit-identically.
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
//! let terms = pid.terms();
//! assert!((terms.proportional - 0.05).abs() < 1e-12 && (terms.integral - 0.101).abs() < 1e-12);
//!
//! // Limits per step or per episode: 0.05 per step over a 240-step episode is 12 per episode.
//! let limit = CostLimit::per_step_limit(0.05);
//! assert!((limit.per_episode(240) - 12.0).abs() < 1e-12);
//! ```

use std::collections::VecDeque;

use cppo_env::InvalidSetting;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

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

/// Parameters of the multiplier (`[algo.lagrange]`), as written in the file: every field has a
/// default, unknown keys are rejected, fields a rule does not use are ignored by it (but still
/// validated). The table stays flat, one namespace for every rule, so that stored configs and
/// the run ids hashed from them do not change; [`Multiplier::try_new`] turns it into the rule's
/// own checked parameters and state.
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
    /// Upper bound of the PID integral `I`, dimensionless like λ, ≥ `lambda_init` and finite;
    /// omit for no bound (default: none, as OmniSafe). Anti-windup: while λ sits at
    /// `lambda_max`, an unbounded integral keeps growing (the early crashes of a randomised
    /// training wound it to 4–5 × `lambda_max`), and once the policy is within the limit it
    /// must unwind for as many epochs before λ can fall; set it to `lambda_max` to make λ
    /// leave the bound as soon as the error turns.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub integral_max: Option<f64>,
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
            integral_max: None,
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

    /// Checks every field, also those the rule ignores (a value refused for one rule is
    /// refused for all); the error names the first invalid key and its value.
    pub fn validate(&self) -> Result<(), LagrangeError> {
        self.checked_rule().map(|_| ())
    }

    /// The configured rule with its checked parameters and a fresh state, or the first
    /// invalid key.
    fn checked_rule(&self) -> Result<RuleState, LagrangeError> {
        const NONNEG: &str = ">= 0 and finite";
        const POS: &str = "> 0 and finite";
        const UNIT: &str = "in [0, 1)";
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let unit = |v: f64| (0.0..1.0).contains(&v);
        let init = self.lambda_init;
        require(nonneg(init), "algo.lagrange.lambda_init", init, NONNEG)?;
        if let Some(m) = self.lambda_max {
            let expected = ">= 0 and finite (omit it for the rule's default)";
            require(nonneg(m), "algo.lagrange.lambda_max", m, expected)?;
        }
        let max = self.effective_lambda_max();
        if init > max {
            let expected = format!("<= algo.lagrange.lambda_max ({max})");
            require(false, "algo.lagrange.lambda_init", init, &expected)?;
        }
        if let Some(lr) = self.lr {
            require(pos(lr), "algo.lagrange.lr", lr, POS)?;
        }
        if let Some(m) = self.integral_max {
            let expected =
                format!(">= algo.lagrange.lambda_init ({init}) and finite (omit it for no bound)");
            require(
                m.is_finite() && m >= init,
                "algo.lagrange.integral_max",
                m,
                &expected,
            )?;
        }
        if let Some(c) = self.error_clip {
            require(
                pos(c),
                "algo.lagrange.error_clip",
                c,
                "> 0 and finite (omit it for no bound)",
            )?;
        }
        require(
            unit(self.adam_beta1),
            "algo.lagrange.adam_beta1",
            self.adam_beta1,
            UNIT,
        )?;
        require(
            unit(self.adam_beta2),
            "algo.lagrange.adam_beta2",
            self.adam_beta2,
            UNIT,
        )?;
        require(
            pos(self.adam_eps),
            "algo.lagrange.adam_eps",
            self.adam_eps,
            POS,
        )?;
        require(nonneg(self.kp), "algo.lagrange.kp", self.kp, NONNEG)?;
        require(nonneg(self.ki), "algo.lagrange.ki", self.ki, NONNEG)?;
        require(nonneg(self.kd), "algo.lagrange.kd", self.kd, NONNEG)?;
        require(
            unit(self.ema_alpha_p),
            "algo.lagrange.ema_alpha_p",
            self.ema_alpha_p,
            UNIT,
        )?;
        require(
            unit(self.ema_alpha_d),
            "algo.lagrange.ema_alpha_d",
            self.ema_alpha_d,
            UNIT,
        )?;
        // d_delay is an integer; as f64 it prints the same ("0").
        require(
            self.d_delay >= 1,
            "algo.lagrange.d_delay",
            self.d_delay as f64,
            ">= 1",
        )?;
        Ok(match self.rule {
            UpdateRule::Fixed => RuleState::Fixed,
            UpdateRule::Gd => RuleState::Gd {
                lr: self.effective_lr(),
            },
            UpdateRule::Adam => RuleState::Adam(AdamRule {
                lr: self.effective_lr(),
                beta1: self.adam_beta1,
                beta2: self.adam_beta2,
                eps: self.adam_eps,
                m: 0.0,
                v: 0.0,
                steps: 0,
            }),
            UpdateRule::Pid => {
                // One slot more than the history ever holds: the update pushes before it pops.
                let mut cost_ema_history = VecDeque::with_capacity(self.d_delay + 1);
                cost_ema_history.push_back(0.0);
                RuleState::Pid(PidRule {
                    kp: self.kp,
                    ki: self.ki,
                    kd: self.kd,
                    ema_alpha_p: self.ema_alpha_p,
                    ema_alpha_d: self.ema_alpha_d,
                    d_delay: self.d_delay,
                    integral_max: self.integral_max.unwrap_or(f64::INFINITY),
                    error_ema: 0.0,
                    integral: init,
                    cost_rise: 0.0,
                    cost_ema: 0.0,
                    cost_ema_history,
                })
            }
        })
    }
}

/// `Ok` if `ok`, else the error for `key` and its value.
fn require(ok: bool, key: &'static str, value: f64, expected: &str) -> Result<(), LagrangeError> {
    if ok {
        Ok(())
    } else {
        Err(LagrangeError::Invalid(InvalidSetting::new(
            key, value, expected,
        )))
    }
}

/// Invalid configuration, checkpoint state or update input of the multiplier.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LagrangeError {
    /// A setting of `[algo.lagrange]` or a cost limit is out of its range (the key is
    /// dotted, e.g. `algo.lagrange.kp`, `algo.cost_limit.value`).
    #[error(transparent)]
    Invalid(InvalidSetting),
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
        match self {
            Self::Invalid(e) => Some(&e.key),
            Self::RelativeNeedsPositiveLimit(_) => Some("algo.lagrange.error_scale"),
            Self::State(_) | Self::NonFiniteCost(_) | Self::NonFiniteLimit(_) => None,
        }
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
            Err(LagrangeError::Invalid(InvalidSetting::new(
                format!("{key}.value"),
                self.value,
                ">= 0 and finite",
            )))
        }
    }
}

/// The PID rule's contributions to λ after the last update, each in units of λ:
/// `λ = clamp(proportional + integral + derivative, 0, λ_max)`. All zero for the other
/// rules. (The curve's columns `pid_p`, `pid_i` and `pid_d` are these three.)
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PidTerms {
    /// `Kp·P`: the proportional gain times P, the EMA of the error; may be negative.
    pub proportional: f64,
    /// `I`: the sum of `Ki·e` over the updates, seeded with `lambda_init` and floored at 0 (the
    /// gain is inside the sum, so this is already λ's share); ≥ 0.
    pub integral: f64,
    /// `Kd·D`: the derivative gain times D, the rise of the cost EMA over `d_delay` epochs; ≥ 0.
    pub derivative: f64,
}

/// The multiplier λ with its configuration and the state of its update rule.
///
/// Each rule keeps its checked parameters and its own state in one variant of a private enum,
/// so a multiplier cannot hold, say, Adam moments under the PID rule. Serialises (serde) as
/// one flat record, the format checkpoints have always had (`adam_m`, `adam_v`, `pid_p`,
/// `pid_i`, `pid_d`, `cost_ema`, `cost_history`, the fields of the other rules at their
/// initial values); deserialisation checks the configuration and that the state fits the rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Multiplier {
    /// The configuration as given, whole (with the fields its rule ignores): checkpoints store
    /// it and resume compares it with the run's.
    config: LagrangeConfig,
    /// The effective upper bound of λ (`lambda_max` or the rule's default).
    lambda_max: f64,
    /// The current λ, in `[0, lambda_max]`.
    lambda: f64,
    /// Updates applied (epochs), warm-up epochs included.
    updates: u64,
    /// The (scaled, clipped) error of the last update; 0 before the first.
    last_error: f64,
    /// The rule's parameters and state.
    rule: RuleState,
}

/// An update rule with its checked parameters and its state.
#[derive(Debug, Clone, PartialEq)]
enum RuleState {
    /// λ never moves: no state.
    Fixed,
    /// Projected gradient step: no state.
    Gd {
        /// λ per unit of error per epoch.
        lr: f64,
    },
    /// Adam on the loss `−λ·e`.
    Adam(AdamRule),
    /// Positional PID on the error.
    Pid(PidRule),
}

/// torch.optim.Adam (no weight decay, no amsgrad) on the single parameter λ and the loss
/// `−λ·e`, whose gradient is `−e`.
#[derive(Debug, Clone, PartialEq)]
struct AdamRule {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// First moment of the gradient.
    m: f64,
    /// Second moment of the gradient, ≥ 0.
    v: f64,
    /// Adam steps taken: the bias-correction step count (warm-up epochs do not count).
    steps: u64,
}

impl AdamRule {
    /// One step from `lambda` with the error `e`; returns λ before the bounds.
    fn step(&mut self, lambda: f64, e: f64) -> f64 {
        let g = -e;
        let (b1, b2) = (self.beta1, self.beta2);
        self.m = b1 * self.m + (1.0 - b1) * g;
        self.v = b2 * self.v + (1.0 - b2) * g * g;
        self.steps = self.steps.saturating_add(1);
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let bias_correction1 = 1.0 - b1.powi(t);
        let bias_correction2 = 1.0 - b2.powi(t);
        let step_size = self.lr / bias_correction1;
        let denom = self.v.sqrt() / bias_correction2.sqrt() + self.eps;
        lambda - step_size * (self.m / denom)
    }
}

/// The PID rule of the [module docs](self): its gains, EMA factors and delay, and its state.
#[derive(Debug, Clone, PartialEq)]
struct PidRule {
    kp: f64,
    ki: f64,
    kd: f64,
    ema_alpha_p: f64,
    ema_alpha_d: f64,
    /// Epochs between the cost EMAs the derivative compares, ≥ 1.
    d_delay: usize,
    /// Upper bound of `integral` (∞: none).
    integral_max: f64,
    /// P, the EMA of the error (starts at 0).
    error_ema: f64,
    /// I, the sum of `Ki·e` seeded with `lambda_init`, ≥ 0.
    integral: f64,
    /// D, the rise of the cost EMA over `d_delay` epochs, ≥ 0 (starts at 0).
    cost_rise: f64,
    /// Jd, the EMA of the cost (starts at 0).
    cost_ema: f64,
    /// The last values of `cost_ema`, oldest first: 1 to `d_delay` of them (starts as `[0]`).
    cost_ema_history: VecDeque<f64>,
}

impl PidRule {
    /// One update with the error `e` and the cost `cost` (scaled like `e`); returns λ before
    /// the bounds.
    fn step(&mut self, e: f64, cost: f64) -> f64 {
        let (ap, ad) = (self.ema_alpha_p, self.ema_alpha_d);
        self.integral = (self.integral + self.ki * e)
            .max(0.0)
            .min(self.integral_max);
        self.error_ema = ap * self.error_ema + (1.0 - ap) * e;
        self.cost_ema = ad * self.cost_ema + (1.0 - ad) * cost;
        let delayed = self.cost_ema_history.front().copied().unwrap_or(0.0);
        self.cost_rise = (self.cost_ema - delayed).max(0.0);
        self.cost_ema_history.push_back(self.cost_ema);
        while self.cost_ema_history.len() > self.d_delay {
            self.cost_ema_history.pop_front();
        }
        self.kp * self.error_ema + self.integral + self.kd * self.cost_rise
    }

    fn terms(&self) -> PidTerms {
        PidTerms {
            proportional: self.kp * self.error_ema,
            integral: self.integral,
            derivative: self.kd * self.cost_rise,
        }
    }
}

/// The serialised form of [`Multiplier`]: one flat record with every rule's state fields, in
/// the order and under the names checkpoints have always used. The fields of the rules not
/// configured hold their initial values (`pid_i = lambda_init`, `cost_history = [0]`, the
/// others 0).
#[derive(Serialize, Deserialize)]
#[serde(rename = "Multiplier", deny_unknown_fields)]
struct MultiplierRecord {
    config: LagrangeConfig,
    lambda: f64,
    updates: u64,
    last_error: f64,
    /// Adam's first moment.
    adam_m: f64,
    /// Adam's second moment.
    adam_v: f64,
    /// PID: P, the EMA of the error (not times Kp).
    pid_p: f64,
    /// PID: I, the integral.
    pid_i: f64,
    /// PID: D, the rise of the cost EMA (not times Kd).
    pid_d: f64,
    /// PID: the cost EMA.
    cost_ema: f64,
    /// PID: the last cost EMAs, oldest first.
    cost_history: VecDeque<f64>,
}

impl From<&Multiplier> for MultiplierRecord {
    fn from(m: &Multiplier) -> Self {
        let (adam_m, adam_v) = match &m.rule {
            RuleState::Adam(a) => (a.m, a.v),
            _ => (0.0, 0.0),
        };
        let (pid_p, pid_i, pid_d, cost_ema, cost_history) = match &m.rule {
            RuleState::Pid(p) => (
                p.error_ema,
                p.integral,
                p.cost_rise,
                p.cost_ema,
                p.cost_ema_history.clone(),
            ),
            _ => (0.0, m.config.lambda_init, 0.0, 0.0, VecDeque::from([0.0])),
        };
        Self {
            config: m.config.clone(),
            lambda: m.lambda,
            updates: m.updates,
            last_error: m.last_error,
            adam_m,
            adam_v,
            pid_p,
            pid_i,
            pid_d,
            cost_ema,
            cost_history,
        }
    }
}

impl TryFrom<MultiplierRecord> for Multiplier {
    type Error = LagrangeError;

    fn try_from(r: MultiplierRecord) -> Result<Self, LagrangeError> {
        let bad = |what: &str| Err(LagrangeError::State(what.to_owned()));
        let mut m = Multiplier::try_new(r.config)?;
        let scalars = [
            r.lambda,
            r.last_error,
            r.adam_m,
            r.adam_v,
            r.pid_p,
            r.pid_i,
            r.pid_d,
            r.cost_ema,
        ];
        if scalars.iter().any(|v| !v.is_finite()) || r.cost_history.iter().any(|v| !v.is_finite()) {
            return bad("non-finite value");
        }
        if r.lambda < 0.0 || r.lambda > m.lambda_max {
            return bad("lambda outside [0, lambda_max]");
        }
        let adam_initial = r.adam_m == 0.0 && r.adam_v == 0.0;
        let pid_initial = r.pid_p == 0.0
            && r.pid_i == m.config.lambda_init
            && r.pid_d == 0.0
            && r.cost_ema == 0.0
            && r.cost_history == [0.0];
        let warmup_epochs = m.config.warmup_epochs;
        match &mut m.rule {
            RuleState::Fixed | RuleState::Gd { .. } => {
                if !adam_initial || !pid_initial {
                    return bad("the rule keeps no state, but the adam_* or pid_*/cost_* fields are not at their initial values");
                }
            }
            RuleState::Adam(adam) => {
                if !pid_initial {
                    return bad(
                        "rule adam, but the pid_*/cost_* fields are not at their initial values",
                    );
                }
                if r.adam_v < 0.0 {
                    return bad("negative Adam second moment");
                }
                adam.m = r.adam_m;
                adam.v = r.adam_v;
                adam.steps = r.updates.saturating_sub(warmup_epochs);
            }
            RuleState::Pid(pid) => {
                if !adam_initial {
                    return bad("rule pid, but adam_m or adam_v is not 0");
                }
                if r.pid_i < 0.0 || r.pid_d < 0.0 {
                    return bad("negative PID integral or PID derivative");
                }
                if r.pid_i > pid.integral_max {
                    return bad("PID integral above algo.lagrange.integral_max");
                }
                let n = r.cost_history.len();
                if n == 0 || n > pid.d_delay {
                    return bad("cost history length must be in 1..=d_delay");
                }
                pid.error_ema = r.pid_p;
                pid.integral = r.pid_i;
                pid.cost_rise = r.pid_d;
                pid.cost_ema = r.cost_ema;
                pid.cost_ema_history = r.cost_history;
                // Room for the update's push before its pop: no allocation in the epoch loop.
                pid.cost_ema_history.reserve(pid.d_delay + 1 - n);
            }
        }
        m.lambda = r.lambda;
        m.updates = r.updates;
        m.last_error = r.last_error;
        Ok(m)
    }
}

impl Serialize for Multiplier {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        MultiplierRecord::from(self).serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Multiplier {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let record = MultiplierRecord::deserialize(deserializer)?;
        Multiplier::try_from(record).map_err(serde::de::Error::custom)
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
        let rule = config.checked_rule()?;
        Ok(Self {
            lambda_max: config.effective_lambda_max(),
            lambda: config.lambda_init,
            updates: 0,
            last_error: 0.0,
            rule,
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

    /// The PID contributions after the last update (initially `integral = lambda_init`); all
    /// zero for the other rules.
    pub fn terms(&self) -> PidTerms {
        match &self.rule {
            RuleState::Pid(pid) => pid.terms(),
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
        // The error e, and the cost in the same scale (for the PID derivative).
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
        let warming_up = self.updates < self.config.warmup_epochs;
        self.updates = self.updates.saturating_add(1);
        self.last_error = e;
        if warming_up {
            return Ok(self.lambda);
        }
        let unbounded = match &mut self.rule {
            RuleState::Fixed => return Ok(self.lambda),
            RuleState::Gd { lr } => self.lambda + *lr * e,
            RuleState::Adam(adam) => adam.step(self.lambda, e),
            RuleState::Pid(pid) => pid.step(e, cost),
        };
        self.lambda = unbounded.max(0.0).min(self.lambda_max);
        Ok(self.lambda)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_rule(rule: UpdateRule) -> LagrangeConfig {
        LagrangeConfig {
            rule,
            ..LagrangeConfig::default()
        }
    }

    #[test]
    fn fixed_and_gd_keep_no_state_and_write_the_other_rules_fields_initial() {
        for rule in [UpdateRule::Fixed, UpdateRule::Gd] {
            let mut m = Multiplier::new(with_rule(rule));
            m.update(30.0, 25.0);
            assert!(
                matches!(m.rule, RuleState::Fixed | RuleState::Gd { .. }),
                "{:?}",
                m.rule
            );
            let r = MultiplierRecord::from(&m);
            let fields = (r.adam_m, r.adam_v, r.pid_p, r.pid_i, r.pid_d, r.cost_ema);
            assert_eq!(fields, (0.0, 0.0, 0.0, 0.001, 0.0, 0.0), "{rule:?}");
            assert_eq!(r.cost_history, [0.0]);
            assert_eq!((r.updates, r.last_error), (1, 5.0));
        }
    }

    #[test]
    fn adam_moves_its_moments_and_counts_steps_without_the_warmup() {
        // e = 5, gradient −5: m = 0.1·(−5), v = 0.001·25, one step.
        let mut m = Multiplier::new(LagrangeConfig::omnisafe_ppo_lag());
        m.update(30.0, 25.0);
        let RuleState::Adam(a) = &m.rule else {
            panic!("{:?}", m.rule)
        };
        assert!(
            (a.m + 0.5).abs() < 1e-15 && (a.v - 0.025).abs() < 1e-15,
            "{a:?}"
        );
        assert_eq!(a.steps, 1);
        // Two warm-up epochs then three steps; the record has no step count, reading it back
        // derives it from `updates − warmup_epochs`.
        let mut warm = Multiplier::new(LagrangeConfig {
            warmup_epochs: 2,
            ..LagrangeConfig::omnisafe_ppo_lag()
        });
        for j in [30.0, 40.0, 30.0, 20.0, 31.0] {
            warm.update(j, 25.0);
        }
        let RuleState::Adam(a) = &warm.rule else {
            panic!("{:?}", warm.rule)
        };
        assert_eq!(a.steps, 3);
        let json = serde_json::to_string(&warm).unwrap();
        let back: Multiplier = serde_json::from_str(&json).unwrap();
        assert_eq!(back, warm);
    }

    /// 100 epochs at e = +1 wind an unbounded integral to 50 while λ sits at its bound 10;
    /// with `integral_max = 10` the integral stops there. When the error turns (e = −1) the
    /// bounded λ falls at once (10 − 0.5), the unbounded one stays at 10 for 80 more epochs.
    #[test]
    fn pid_integral_max_stops_the_windup() {
        let free_cfg = LagrangeConfig {
            rule: UpdateRule::Pid,
            lambda_init: 0.0,
            lambda_max: Some(10.0),
            kp: 0.0,
            ki: 0.5,
            kd: 0.0,
            ..LagrangeConfig::default()
        };
        let bounded_cfg = LagrangeConfig {
            integral_max: Some(10.0),
            ..free_cfg.clone()
        };
        let (mut free, mut bounded) = (Multiplier::new(free_cfg), Multiplier::new(bounded_cfg));
        for _ in 0..100 {
            free.update(2.0, 1.0);
            bounded.update(2.0, 1.0);
        }
        assert_eq!((free.lambda(), bounded.lambda()), (10.0, 10.0));
        assert_eq!(
            (free.terms().integral, bounded.terms().integral),
            (50.0, 10.0)
        );
        bounded.update(0.0, 1.0);
        assert_eq!(bounded.lambda(), 9.5);
        let stuck = (0..80)
            .take_while(|_| free.update(0.0, 1.0) == 10.0)
            .count();
        assert_eq!(stuck, 80);
        // A record whose integral is above its configuration's bound is refused.
        let json = serde_json::to_string(&free).unwrap();
        assert!(serde_json::from_str::<Multiplier>(&json).is_ok());
        assert_eq!(json.matches(r#""warmup_epochs""#).count(), 1, "{json}");
        let bounded_json = json.replace(
            r#""warmup_epochs""#,
            r#""integral_max":1.0,"warmup_epochs""#,
        );
        let err = serde_json::from_str::<Multiplier>(&bounded_json).unwrap_err();
        assert!(err.to_string().contains("integral_max"), "{err}");
        // The bound may not be below lambda_init.
        let low = LagrangeConfig {
            lambda_init: 2.0,
            integral_max: Some(1.0),
            ..LagrangeConfig::omnisafe_cppo_pid()
        };
        let err = low.validate().unwrap_err().to_string();
        assert!(err.contains("algo.lagrange.integral_max"), "{err}");
    }

    #[test]
    fn pid_state_follows_the_formula_and_the_record_holds_p_not_kp_p() {
        // J = 35, d = 25 (e = 10): I = 0.001 + 0.01·10, P = 0.05·10, Jd = 0.05·35 = D.
        let mut m = Multiplier::new(LagrangeConfig::omnisafe_cppo_pid());
        m.update(35.0, 25.0);
        let RuleState::Pid(p) = &m.rule else {
            panic!("{:?}", m.rule)
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(p.integral, 0.101) && close(p.error_ema, 0.5), "{p:?}");
        assert!(close(p.cost_ema, 1.75) && close(p.cost_rise, 1.75), "{p:?}");
        assert_eq!(p.cost_ema_history.len(), 2);
        let t = m.terms();
        assert!(
            close(t.proportional, 0.05) && close(t.derivative, 0.0175),
            "{t:?}"
        );
        let r = MultiplierRecord::from(&m);
        assert!(close(r.pid_p, 0.5) && close(r.pid_d, 1.75) && close(r.pid_i, 0.101));
        assert_eq!((r.adam_m, r.adam_v), (0.0, 0.0));
        // The history never exceeds d_delay entries (and never reallocates).
        for _ in 0..30 {
            m.update(35.0, 25.0);
        }
        let RuleState::Pid(p) = &m.rule else {
            panic!("{:?}", m.rule)
        };
        assert_eq!(p.cost_ema_history.len(), 10);
        assert!(p.cost_ema_history.capacity() >= 11);
    }

    #[test]
    fn a_record_whose_state_does_not_fit_the_rule_is_refused() {
        let record = |c: LagrangeConfig| {
            let mut m = Multiplier::new(c);
            m.update(30.0, 25.0);
            MultiplierRecord::from(&m)
        };
        let refused = |r: MultiplierRecord| match Multiplier::try_from(r) {
            Err(LagrangeError::State(what)) => what,
            other => panic!("accepted or other error: {other:?}"),
        };
        // Every rule's own record loads.
        for rule in [
            UpdateRule::Fixed,
            UpdateRule::Gd,
            UpdateRule::Adam,
            UpdateRule::Pid,
        ] {
            Multiplier::try_from(record(with_rule(rule))).unwrap();
        }
        let mut r = record(with_rule(UpdateRule::Adam));
        r.pid_i = 0.5;
        assert!(refused(r).contains("rule adam"));
        let mut r = record(with_rule(UpdateRule::Pid));
        r.adam_m = 1.0;
        assert!(refused(r).contains("rule pid"));
        let mut r = record(with_rule(UpdateRule::Gd));
        r.adam_v = 1.0;
        assert!(refused(r).contains("keeps no state"));
        let mut r = record(with_rule(UpdateRule::Fixed));
        r.cost_history.push_back(0.0);
        assert!(refused(r).contains("keeps no state"));
        let mut r = record(with_rule(UpdateRule::Pid));
        r.cost_history = vec![0.0; 11].into();
        assert!(refused(r).contains("1..=d_delay"));
        let mut r = record(with_rule(UpdateRule::Pid));
        r.pid_i = -1.0;
        assert!(refused(r).contains("negative PID integral"));
        let mut r = record(with_rule(UpdateRule::Adam));
        r.adam_v = -1.0;
        assert!(refused(r).contains("negative Adam"));
    }

    /// The checkpoint format is the flat record checkpoints have always had: a fresh default
    /// multiplier, field by field.
    #[test]
    fn the_record_format_is_unchanged() {
        let json = serde_json::to_string(&Multiplier::new(LagrangeConfig::default())).unwrap();
        let want = concat!(
            r#"{"config":{"rule":"adam","lambda_init":0.001,"error_scale":"none","#,
            r#""warmup_epochs":0,"adam_beta1":0.9,"adam_beta2":0.999,"adam_eps":1e-8,"#,
            r#""kp":0.1,"ki":0.01,"kd":0.01,"ema_alpha_p":0.95,"ema_alpha_d":0.95,"#,
            r#""d_delay":10},"lambda":0.001,"updates":0,"last_error":0.0,"adam_m":0.0,"#,
            r#""adam_v":0.0,"pid_p":0.0,"pid_i":0.001,"pid_d":0.0,"cost_ema":0.0,"#,
            r#""cost_history":[0.0]}"#
        );
        assert_eq!(json, want);
    }
}
