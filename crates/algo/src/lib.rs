//! PPO and Constrained PPO (PPO-Lagrangian) for the quadrotor navigation task.
//!
//! - [`hyperparams`]: the experiment file (`seed`, `[train]`, `[algo]`, `[algo.lagrange]`,
//!   `[env]`), its defaults and validation.
//! - [`algorithm`]: the [`Trainer`]. Per epoch: a rollout of `train.steps_per_epoch` steps on
//!   `train.num_envs` vectorised environments with batched policy inference into the rollout
//!   buffer (`rollout.rs`); GAE for reward and cost ([`gae`]) and the combined advantage
//!   ([`advantage`]); the multiplier update ([`lagrange`]: `gd`, `adam`, `pid`, `fixed`);
//!   the clipped-surrogate update with KL early stop ([`kl_stop`]) and the critics'
//!   regression on their returns (`update.rs`); the baselines' changes ([`baselines`]).
//! - [`checkpoint`]: the trainer state in a model file, and the checks before a resume.
//! - [`eval`]: deterministic evaluation of a saved policy on held-out episode seeds.
//! - [`parallel`]: `train.threads` (fixed chunks, bit-identical for any thread count);
//!   [`timing`]: where an epoch's time goes.
//!
//! # Episode ends
//! `terminated` (goal, crash) stops the GAE chain with no bootstrap; `truncated` (time limit)
//! bootstraps from the critic's value of the final observation; the epoch cut-off bootstraps
//! from the current observation. `algo.bootstrap_truncation = false` reproduces the report's
//! bug (time limits treated as terminal).
//!
//! # Determinism
//! A run draws from ChaCha8 streams of the run seed (on any number of threads, see
//! [`parallel`]: the work is cut into fixed pieces, so the thread count changes no bit): streams
//! `0..num_envs` for the environments, [`algorithm::STREAM_INIT`], [`algorithm::STREAM_ACTION`]
//! and [`algorithm::STREAM_SHUFFLE`] for initialisation, action noise and minibatch order.
//! Same binary, experiment and seed → identical metrics and checkpoints (the wall-clock
//! columns aside, which `train.wall_clock = false` zeroes). A checkpoint holds every piece of
//! state, so a resumed run continues exactly like an uninterrupted one.

pub mod advantage;
pub mod algorithm;
pub mod baselines;
pub mod checkpoint;
pub(crate) mod crew;
pub mod errors;
pub mod eval;
pub mod gae;
pub mod hyperparams;
pub mod kl_stop;
pub mod lagrange;
pub mod metrics;
pub mod parallel;
pub(crate) mod rollout;
pub mod timing;
pub(crate) mod update;
pub mod validation;

pub use algorithm::{quantile, Trainer, TrainerState};
pub use errors::TrainError;
pub use eval::{evaluate, EpisodeResult, EvalError, LoadedPolicy};
pub use hyperparams::{
    Act, AdvCombination, AlgoConfig, AlgoKind, CheckedExperiment, ConfigError, CostMeasure,
    CupConfig, CurriculumConfig, EarlyTerminatedConfig, EvalPass, ExperimentConfig, KlCheck,
    LambdaTiming, SauteConfig, TrainConfig,
};
pub use metrics::EpochMetrics;
pub use timing::{EpochTiming, Phase};
pub use validation::{validation_seed, Validation, STREAM_VALIDATION};
