//! The rollout buffer: one epoch of steps of every environment, time-major (row `t·N + n` is
//! step `t` of environment `n`), and what is computed from it before the update — GAE for
//! reward and cost ([`crate::gae`]) and the policy's advantage ([`combine_advantages`]).
//!
//! The trainer fills the per-step arrays during its rollout; [`RolloutBuffer::advantages`] is
//! a function of the buffer, the `[algo]` settings and λ alone, so it is tested without a
//! trainer.

use crate::advantage::combine_advantages;
use crate::gae::{compute_gae, GaeInputs};
use crate::hyperparams::AlgoConfig;
use cppo_env::StepInfo;
use ndarray::{Array1, Array2};

/// One epoch of experience and its advantages, preallocated once per run.
#[derive(Debug)]
pub(crate) struct RolloutBuffer {
    /// Environments stepped in lockstep (`N`).
    pub n_envs: usize,
    /// Observations the actions were taken from (normalised when `algo.norm_obs`),
    /// `[T·N, obs]`.
    pub obs: Array2<f32>,
    /// Actions taken, `[T·N, act]`.
    pub act: Array2<f32>,
    /// Log-probability of each action under the rollout policy, `[T·N]`.
    pub logp: Array1<f32>,
    /// Reward after each step, `[T·N]`.
    pub rew: Vec<f32>,
    /// Cost after each step, `[T·N]`.
    pub cost: Vec<f32>,
    /// Reward-critic value of each observation, `[T·N]`.
    pub value_r: Vec<f32>,
    /// Cost-critic value of each observation, `[T·N]`.
    pub value_c: Vec<f32>,
    /// The step ended its episode by termination (goal, crash), `[T·N]`.
    pub terminated: Vec<bool>,
    /// The step ended its episode by the time limit, `[T·N]`.
    pub truncated: Vec<bool>,
    /// Reward-critic value of the final observation where the step was truncated, `[T·N]`.
    pub truncation_value_r: Vec<f32>,
    /// Cost-critic value of the final observation where the step was truncated, `[T·N]`.
    pub truncation_value_c: Vec<f32>,
    /// Reward-critic value of each environment's observation after the last step (the epoch
    /// cut-off), `[N]`.
    pub cutoff_value_r: Vec<f32>,
    /// Cost-critic value at the epoch cut-off, `[N]`.
    pub cutoff_value_c: Vec<f32>,
    /// Reward advantages (standardised in place when the combination asks), `[T·N]`.
    pub adv_r: Vec<f32>,
    /// Reward-critic targets, `[T·N]`.
    pub ret_r: Array1<f32>,
    /// Cost advantages (centred in place when the combination asks), `[T·N]`.
    pub adv_c: Vec<f32>,
    /// Cost-critic targets, `[T·N]`.
    pub ret_c: Array1<f32>,
    /// The advantage the policy update uses, `[T·N]`.
    pub adv: Array1<f32>,
    /// One step's observations of every environment, `[N, obs]` (scratch of the rollout).
    pub step_obs: Array2<f32>,
    /// PPO-EarlyTerminated: which environments were cut on the current step, `[N]`.
    pub cut: Vec<bool>,
}

impl RolloutBuffer {
    /// A zeroed buffer of `steps` rows (`steps / n_envs` steps of every environment).
    pub fn new(steps: usize, n_envs: usize, obs_dim: usize, act_dim: usize) -> Self {
        let zeros = |len: usize| vec![0.0f32; len];
        Self {
            n_envs,
            obs: Array2::zeros((steps, obs_dim)),
            act: Array2::zeros((steps, act_dim)),
            logp: Array1::zeros(steps),
            rew: zeros(steps),
            cost: zeros(steps),
            value_r: zeros(steps),
            value_c: zeros(steps),
            terminated: vec![false; steps],
            truncated: vec![false; steps],
            truncation_value_r: zeros(steps),
            truncation_value_c: zeros(steps),
            cutoff_value_r: zeros(n_envs),
            cutoff_value_c: zeros(n_envs),
            adv_r: zeros(steps),
            ret_r: Array1::zeros(steps),
            adv_c: zeros(steps),
            ret_c: Array1::zeros(steps),
            adv: Array1::zeros(steps),
            step_obs: Array2::zeros((n_envs, obs_dim)),
            cut: vec![false; n_envs],
        }
    }

    /// GAE for reward and cost, then the policy's advantage `adv` for multiplier `lambda`.
    /// With `algo.bootstrap_truncation = false` a time limit first becomes a termination
    /// (the report's code), so truncated episodes are not bootstrapped.
    pub fn advantages(&mut self, algo: &AlgoConfig, lambda: f64) {
        if !algo.bootstrap_truncation {
            for (term, trunc) in self.terminated.iter_mut().zip(self.truncated.iter_mut()) {
                *term = *term || *trunc;
                *trunc = false;
            }
        }
        compute_gae(
            &GaeInputs {
                n_envs: self.n_envs,
                rewards: &self.rew,
                values: &self.value_r,
                terminated: &self.terminated,
                truncated: &self.truncated,
                bootstrap_values: &self.truncation_value_r,
                last_values: &self.cutoff_value_r,
            },
            algo.gamma as f32,
            algo.gae_lambda as f32,
            &mut self.adv_r,
            self.ret_r.as_slice_mut().expect("contiguous"),
        );
        compute_gae(
            &GaeInputs {
                n_envs: self.n_envs,
                rewards: &self.cost,
                values: &self.value_c,
                terminated: &self.terminated,
                truncated: &self.truncated,
                bootstrap_values: &self.truncation_value_c,
                last_values: &self.cutoff_value_c,
            },
            algo.cost_gamma as f32,
            algo.cost_gae_lambda as f32,
            &mut self.adv_c,
            self.ret_c.as_slice_mut().expect("contiguous"),
        );
        combine_advantages(
            algo.kind,
            algo.adv_combination,
            lambda,
            algo.norm_adv,
            &mut self.adv_r,
            &mut self.adv_c,
            self.adv.as_slice_mut().expect("contiguous"),
        );
    }
}

/// Episode statistics of one rollout.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct EpisodeTotals {
    pub episodes: usize,
    pub ret: f64,
    pub len: f64,
    pub cost: f64,
    pub goals: usize,
    pub crashes: usize,
}

impl EpisodeTotals {
    /// Counts the episode `info` ends (call only for a step that ended one).
    pub fn add(&mut self, info: &StepInfo) {
        self.episodes += 1;
        self.ret += info.ep_return;
        self.len += info.ep_len as f64;
        self.cost += info.ep_cost;
        self.goals += usize::from(info.ep_goal);
        self.crashes += usize::from(info.crash.is_some());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hyperparams::{AdvCombination, AlgoKind};

    /// One environment, three steps; the second ends its episode by the time limit.
    fn buffer() -> RolloutBuffer {
        let mut b = RolloutBuffer::new(3, 1, 1, 1);
        b.rew = vec![1.0, 1.0, 1.0];
        b.cost = vec![0.0, 1.0, 0.0];
        b.value_r = vec![0.5, 0.5, 0.5];
        b.value_c = vec![0.25, 0.25, 0.25];
        b.truncated = vec![false, true, false];
        b.truncation_value_r = vec![0.0, 4.0, 0.0];
        b.truncation_value_c = vec![0.0, 2.0, 0.0];
        b.cutoff_value_r = vec![3.0];
        b.cutoff_value_c = vec![1.0];
        b
    }

    fn algo(bootstrap_truncation: bool) -> AlgoConfig {
        AlgoConfig {
            kind: AlgoKind::Ppo,
            gamma: 0.5,
            gae_lambda: 1.0,
            cost_gamma: 0.5,
            cost_gae_lambda: 1.0,
            norm_adv: false,
            bootstrap_truncation,
            adv_combination: AdvCombination::Normalized,
            ..AlgoConfig::default()
        }
    }

    #[test]
    fn truncation_is_bootstrapped_from_the_final_observation() {
        let mut b = buffer();
        b.advantages(&algo(true), 0.0);
        // t = 2: δ = 1 + 0.5·3 − 0.5 = 2 (cut-off); t = 1: δ = 1 + 0.5·4 − 0.5 = 2.5
        // (truncated, chain cut); t = 0: δ = 1 + 0.5·0.5 − 0.5 = 0.75, A = 0.75 + 0.5·2.5.
        assert_eq!(b.adv_r, [2.0, 2.5, 2.0]);
        assert_eq!(b.ret_r.to_vec(), [2.5, 3.0, 2.5]);
        // Cost: t = 1: 1 + 0.5·2 − 0.25 = 1.75.
        assert_eq!(b.adv_c[1], 1.75);
        assert!(b.truncated[1] && !b.terminated[1]);
        assert_eq!(b.adv.to_vec(), b.adv_r, "PPO without norm_adv: adv = A_R");
    }

    #[test]
    fn without_truncation_bootstrap_the_time_limit_is_terminal() {
        let mut b = buffer();
        b.advantages(&algo(false), 0.0);
        // t = 1 is terminal now: δ = 1 − 0.5 = 0.5 (the value 4 of the final observation is
        // ignored); t = 0: 0.75 + 0.5·0.5 = 1.
        assert_eq!(b.adv_r, [1.0, 0.5, 2.0]);
        assert_eq!(b.adv_c[1], 0.75);
        assert_eq!(b.terminated, [false, true, false]);
        assert_eq!(b.truncated, [false, false, false]);
    }
}
