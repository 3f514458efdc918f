//! Checkpoints: the trainer as a model file of `cppo-nets` whose `extra.trainer` holds
//! [`TrainerState`] (everything besides the networks that a run needs to continue exactly),
//! and the checks a checkpoint passes before a run resumes from it.
//!
//! Resuming rebuilds a fresh trainer from the experiment, checks that every stored piece
//! fits it (networks, normaliser, optimisers, multiplier, environments), then puts the stored
//! pieces in. `f64` values round-trip exactly through `serde_json` (`float_roundtrip`), so a
//! resumed run continues bit for bit like an uninterrupted one.

use crate::algorithm::Trainer;
use crate::errors::TrainError;
use crate::hyperparams::ExperimentConfig;
use crate::lagrange::Multiplier;
use cppo_env::{RngState, VecEnvSnapshot};
use cppo_nets::{Adam, AdamState, GaussianPolicy, ModelFile, ValueNet};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Version of the trainer state stored in a checkpoint's `extra.trainer`.
pub const TRAINER_STATE_VERSION: u32 = 1;

/// Everything besides the networks that a checkpoint needs to resume exactly.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerState {
    /// [`TRAINER_STATE_VERSION`].
    pub version: u32,
    /// The resolved experiment, as TOML text.
    pub config_toml: String,
    /// Epochs completed.
    pub epoch: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Cost summed over all steps so far.
    pub total_cost: f64,
    /// Costs of the most recent episodes (newest last).
    pub recent_ep_costs: Vec<f64>,
    /// Wall-clock seconds of training so far.
    pub wall_s: f64,
    /// Multiplier state.
    pub multiplier: Multiplier,
    /// Policy optimiser.
    pub pi_opt: AdamState,
    /// Reward-critic optimiser.
    pub vr_opt: AdamState,
    /// Cost-critic optimiser.
    pub vc_opt: AdamState,
    /// Action-noise stream.
    pub rng_action: RngState,
    /// Shuffle stream.
    pub rng_shuffle: RngState,
    /// Environments, mid-episode.
    pub envs: VecEnvSnapshot,
}

/// The keys of `[train]` that may change on resume: none of them changes a number of the
/// training (`train.epochs` only without `algo.lr_decay`, whose schedule spans the run).
pub const RESUMABLE_KEYS: [&str; 8] = [
    "train.epochs",
    "train.checkpoint_every",
    "train.wall_clock",
    "train.threads",
    "train.eval_every",
    "train.eval_episodes",
    "train.eval_points",
    "train.eval_pass",
];

/// `stored` with the [`RESUMABLE_KEYS`] of `cfg`: equal to `cfg` exactly when `cfg` may
/// continue a run of `stored`.
pub fn with_resumable_keys(stored: &ExperimentConfig, cfg: &ExperimentConfig) -> ExperimentConfig {
    let mut same = stored.clone();
    // The decayed learning rates are those of epoch / train.epochs: another length is
    // another schedule from the first epoch on.
    if !stored.algo.lr_decay {
        same.train.epochs = cfg.train.epochs;
    }
    same.train.checkpoint_every = cfg.train.checkpoint_every;
    same.train.wall_clock = cfg.train.wall_clock;
    same.train.threads = cfg.train.threads;
    same.train.eval_every = cfg.train.eval_every;
    same.train.eval_episodes = cfg.train.eval_episodes;
    same.train.eval_points = cfg.train.eval_points.clone();
    same.train.eval_pass = cfg.train.eval_pass;
    same
}

impl TrainerState {
    /// Whether a run of `cfg` may continue from this state, stored with the experiment
    /// `stored`: the experiments agree except for the keys allowed to change on resume, and
    /// the counters and totals are consistent.
    pub fn check_resumable(
        &self,
        stored: &ExperimentConfig,
        cfg: &ExperimentConfig,
    ) -> Result<(), TrainError> {
        if &with_resumable_keys(stored, cfg) != cfg {
            return Err(TrainError::Checkpoint(format!(
                "the experiment differs from the one stored in the checkpoint (only {} may \
                 change on resume; train.epochs not with algo.lr_decay)",
                RESUMABLE_KEYS.join(", ")
            )));
        }
        let steps = cfg.train.steps_per_epoch as u64;
        if self.epoch > (1 << 32) || self.env_steps != self.epoch as u64 * steps {
            return Err(TrainError::Checkpoint(format!(
                "epoch {} and env_steps {} do not fit {} steps per epoch",
                self.epoch, self.env_steps, steps
            )));
        }
        // λ is updated at most once per epoch.
        if self.multiplier.updates() > self.epoch as u64 {
            return Err(TrainError::Checkpoint(format!(
                "the multiplier claims {} updates after {} epochs",
                self.multiplier.updates(),
                self.epoch
            )));
        }
        if self.multiplier.config() != &cfg.algo.lagrange {
            return Err(TrainError::Checkpoint(
                "the multiplier state was made with other [algo.lagrange] settings than the \
                 stored experiment"
                    .into(),
            ));
        }
        if !(self.total_cost.is_finite() && self.total_cost >= 0.0 && self.wall_s.is_finite())
            || self.recent_ep_costs.iter().any(|c| !c.is_finite())
        {
            return Err(TrainError::Checkpoint(
                "non-finite totals in the trainer state".into(),
            ));
        }
        Ok(())
    }
}

impl Trainer {
    /// The run as a model file: networks, normaliser, observation layout, trainer state.
    pub fn to_model_file(&self) -> Result<ModelFile, TrainError> {
        let state = TrainerState {
            version: TRAINER_STATE_VERSION,
            config_toml: self.config_toml.clone(),
            epoch: self.epoch,
            env_steps: self.env_steps,
            total_cost: self.total_cost,
            recent_ep_costs: self.recent_ep_costs.iter().copied().collect(),
            wall_s: self.wall_s,
            multiplier: self.multiplier.clone(),
            pi_opt: self.pi_opt.state(),
            vr_opt: self.vr_opt.state(),
            vc_opt: self.vc_opt.state(),
            rng_action: RngState::capture(&self.rng_action),
            rng_shuffle: RngState::capture(&self.rng_shuffle),
            envs: self.venv.snapshot(),
        };
        let extra = serde_json::json!({ "trainer": state });
        Ok(
            ModelFile::new(&self.policy, &self.norm, self.obs_layout.clone())?
                .with_normalize_obs(self.cfg.algo.norm_obs)
                .with_value(&self.vf_r)?
                .with_cost_value(&self.vf_c)?
                .with_extra(extra),
        )
    }

    /// Writes a checkpoint (atomically: temporary file, then rename).
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        self.to_model_file()?.save(path)?;
        Ok(())
    }

    /// The trainer state stored in a model file, with its experiment.
    pub fn read_state(model: &ModelFile) -> Result<(TrainerState, ExperimentConfig), TrainError> {
        let trainer = model.extra.get("trainer").ok_or_else(|| {
            TrainError::Checkpoint("no trainer state (a policy-only model file?)".into())
        })?;
        let state: TrainerState = serde_json::from_value(trainer.clone())
            .map_err(|e| TrainError::Checkpoint(format!("trainer state: {e}")))?;
        if state.version != TRAINER_STATE_VERSION {
            return Err(TrainError::Checkpoint(format!(
                "trainer state version {} is not supported (expected {TRAINER_STATE_VERSION})",
                state.version
            )));
        }
        let cfg: ExperimentConfig = toml::from_str(&state.config_toml)
            .map_err(|e| TrainError::Checkpoint(format!("stored config: {e}")))?;
        Ok((state, cfg))
    }

    /// Resumes a run from a checkpoint. `cfg` is the experiment to continue (normally the
    /// stored one, possibly with more epochs); everything that shapes the networks and the
    /// environments must match the stored one.
    pub fn from_checkpoint(model: &ModelFile, cfg: ExperimentConfig) -> Result<Self, TrainError> {
        let (state, stored) = Self::read_state(model)?;
        state.check_resumable(&stored, &cfg)?;
        let mut tr = Self::new(cfg)?;
        let bad = |what: &str, e: String| TrainError::Checkpoint(format!("{what}: {e}"));
        let policy: GaussianPolicy<f32> = model.policy()?;
        if policy.spec() != tr.policy.spec() {
            return Err(TrainError::Checkpoint(
                "policy shape does not match the experiment".into(),
            ));
        }
        let vf_r: ValueNet<f32> = model
            .value()?
            .ok_or_else(|| TrainError::Checkpoint("no reward critic".into()))?;
        let vf_c: ValueNet<f32> = model
            .cost_value()?
            .ok_or_else(|| TrainError::Checkpoint("no cost critic".into()))?;
        if vf_r.spec() != tr.vf_r.spec() || vf_c.spec() != tr.vf_c.spec() {
            return Err(TrainError::Checkpoint(
                "critic shape does not match the experiment".into(),
            ));
        }
        let norm = model.normalizer()?;
        if norm.dim() != tr.venv.obs_dim() {
            return Err(TrainError::Checkpoint(
                "normaliser width does not match".into(),
            ));
        }
        let pi_opt = Adam::from_state(&state.pi_opt)?;
        let vr_opt = Adam::from_state(&state.vr_opt)?;
        let vc_opt = Adam::from_state(&state.vc_opt)?;
        if pi_opt.num_params() != policy.num_params()
            || vr_opt.num_params() != vf_r.num_params()
            || vc_opt.num_params() != vf_c.num_params()
        {
            return Err(TrainError::Checkpoint(
                "optimiser sizes do not match the networks".into(),
            ));
        }
        tr.policy = policy;
        tr.vf_r = vf_r;
        tr.vf_c = vf_c;
        tr.norm = norm;
        tr.pi_opt = pi_opt;
        tr.vr_opt = vr_opt;
        tr.vc_opt = vc_opt;
        tr.multiplier = state.multiplier;
        tr.rng_action = state
            .rng_action
            .restore()
            .map_err(|e| bad("action RNG", e))?;
        tr.rng_shuffle = state
            .rng_shuffle
            .restore()
            .map_err(|e| bad("shuffle RNG", e))?;
        tr.venv
            .restore(&state.envs)
            .map_err(|e| bad("environments", e))?;
        tr.epoch = state.epoch;
        tr.env_steps = state.env_steps;
        tr.total_cost = state.total_cost;
        tr.recent_ep_costs = state.recent_ep_costs.into_iter().collect();
        tr.wall_s = state.wall_s;
        tr.reserve();
        Ok(tr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The state and experiment of a tiny run after one epoch.
    fn one_epoch() -> (TrainerState, ExperimentConfig) {
        let mut cfg = ExperimentConfig::default();
        cfg.train.epochs = 2;
        cfg.train.steps_per_epoch = 64;
        cfg.train.num_envs = 2;
        cfg.train.threads = 1;
        cfg.algo.hidden = vec![4];
        cfg.algo.update_epochs = 1;
        let mut tr = Trainer::new(cfg).unwrap();
        tr.run_epoch().unwrap();
        Trainer::read_state(&tr.to_model_file().unwrap()).unwrap()
    }

    fn refused(state: &TrainerState, stored: &ExperimentConfig, cfg: &ExperimentConfig) -> String {
        state
            .check_resumable(stored, cfg)
            .expect_err("expected a refusal")
            .to_string()
    }

    #[test]
    fn resume_accepts_only_the_keys_that_may_change() {
        let (state, stored) = one_epoch();
        assert_eq!(state.epoch, 1);
        assert_eq!(stored.train.threads, 0, "the thread count is not stored");
        let mut more = stored.clone();
        more.train.epochs = 50;
        more.train.checkpoint_every = 3;
        more.train.wall_clock = false;
        more.train.threads = 2;
        more.train.eval_every = 5;
        more.train.eval_points = vec!["delay=2".into()];
        more.train.eval_pass = Some(crate::EvalPass::default());
        state.check_resumable(&stored, &more).unwrap();
        // With a decaying learning rate another length is another schedule.
        let mut decayed = stored.clone();
        decayed.algo.lr_decay = true;
        let mut longer = decayed.clone();
        longer.train.epochs = 50;
        assert!(refused(&state, &decayed, &longer).contains("not with algo.lr_decay"));
        longer.train.epochs = decayed.train.epochs;
        longer.train.checkpoint_every = 3;
        state.check_resumable(&decayed, &longer).unwrap();
        let mut other = stored.clone();
        other.algo.gamma = 0.9;
        assert!(refused(&state, &stored, &other).contains("differs from the one stored"));
        let mut other = stored.clone();
        other.algo.lagrange.lambda_init = 0.5;
        assert!(refused(&state, &stored, &other).contains("differs"));
    }

    #[test]
    fn resume_refuses_inconsistent_counters_and_totals() {
        let (state, stored) = one_epoch();
        let mut s = state.clone();
        s.env_steps += 1;
        assert!(refused(&s, &stored, &stored).contains("do not fit 64 steps per epoch"));
        let mut s = state.clone();
        s.epoch = 0;
        s.env_steps = 0;
        assert!(refused(&s, &stored, &stored).contains("multiplier claims 1 updates after 0"));
        let mut s = state.clone();
        s.total_cost = f64::NAN;
        assert!(refused(&s, &stored, &stored).contains("non-finite totals"));
        let mut s = state.clone();
        s.recent_ep_costs.push(f64::INFINITY);
        assert!(refused(&s, &stored, &stored).contains("non-finite totals"));
        // A multiplier made with other settings than the stored experiment's.
        let mut cfg = stored.clone();
        cfg.algo.lagrange.lambda_init = 0.5;
        assert!(refused(&state, &cfg, &cfg).contains("other [algo.lagrange] settings"));
    }
}
