//! Per-epoch metrics: one row of the learning curve (`curve.csv`).

use serde::{Deserialize, Serialize};

/// One epoch of training. Episode statistics cover the episodes that finished during the
/// epoch's rollout (NaN when none did); per-step statistics cover all its steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct EpochMetrics {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Wall-clock seconds since the run started (0 when `train.wall_clock = false`).
    pub wall_s: f64,
    /// Environment steps per second of this epoch (0 when `train.wall_clock = false`).
    pub steps_per_s: f64,
    /// Seconds of this epoch spent collecting the rollout (0 without wall clock).
    pub rollout_s: f64,
    /// Seconds of this epoch spent in the update (0 without wall clock).
    pub update_s: f64,
    /// Episodes finished in this epoch.
    pub episodes: usize,
    /// Mean undiscounted episode return.
    pub ep_return: f64,
    /// Mean episode length, steps.
    pub ep_len: f64,
    /// Mean reward per step of the epoch.
    pub reward_per_step: f64,
    /// Mean undiscounted episode cost.
    pub ep_cost: f64,
    /// Mean cost per step of the epoch.
    pub cost_per_step: f64,
    /// Cumulative cost / cumulative steps since the start: safety during training.
    pub cost_rate: f64,
    /// Fraction of finished episodes that reached the goal.
    pub goal_rate: f64,
    /// Fraction of finished episodes that ended in a crash.
    pub crash_rate: f64,
    /// The measured cost J fed to the multiplier (its units: see `algo.cost_measure`).
    pub j_cost: f64,
    /// The limit d in the units of `j_cost`.
    pub cost_limit: f64,
    /// What the multiplier steers J towards: (1 − `algo.cost_margin`)·d.
    pub cost_target: f64,
    /// λ used in this epoch's policy update (0 for PPO).
    pub lambda: f64,
    /// PID proportional contribution to λ, `Kp·P` (0 unless `pid`).
    pub pid_p: f64,
    /// PID integral contribution to λ, `I` (the sum of `Ki·e`; 0 unless `pid`).
    pub pid_i: f64,
    /// PID derivative contribution to λ, `Kd·D` (0 unless `pid`).
    pub pid_d: f64,
    /// Mean approximate KL of the policy updates (k3 estimator).
    pub kl: f64,
    /// Fraction of samples whose ratio was clipped.
    pub clip_frac: f64,
    /// Policy entropy per action (nats).
    pub entropy: f64,
    /// Mean policy standard deviation.
    pub policy_std: f64,
    /// Mean clipped-surrogate loss.
    pub policy_loss: f64,
    /// Mean squared error of the reward critic.
    pub value_loss_reward: f64,
    /// Mean squared error of the cost critic.
    pub value_loss_cost: f64,
    /// Policy minibatch steps taken (less than planned after a KL stop).
    pub update_iters: usize,
    /// Difficulty of the episodes started in this epoch (`train.curriculum`; 1 when off).
    /// Curves written before the column existed read as 1.
    #[serde(default = "full_difficulty")]
    pub difficulty: f64,
}

fn full_difficulty() -> f64 {
    1.0
}

impl EpochMetrics {
    /// The first training statistic of this row that is not finite, with its column name: every
    /// loss, the KL, clip fraction, entropy, policy std and λ (the cost critic's loss only when
    /// `cost_critic`, PPO leaves it NaN). Episode statistics are NaN by design when no episode
    /// finished, so they are not checked. The trainer calls this once per epoch: a row that
    /// fails is a divergence.
    pub fn first_non_finite(&self, cost_critic: bool) -> Option<(&'static str, f64)> {
        let checked = [
            ("kl", self.kl),
            ("clip_frac", self.clip_frac),
            ("entropy", self.entropy),
            ("policy_std", self.policy_std),
            ("policy_loss", self.policy_loss),
            ("value_loss_reward", self.value_loss_reward),
            ("lambda", self.lambda),
            ("reward_per_step", self.reward_per_step),
            ("cost_per_step", self.cost_per_step),
            ("j_cost", self.j_cost),
        ];
        let cost = cost_critic.then_some(("value_loss_cost", self.value_loss_cost));
        checked
            .into_iter()
            .chain(cost)
            .find(|(_, v)| !v.is_finite())
    }
}
