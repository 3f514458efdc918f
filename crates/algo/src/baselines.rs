//! The safe-RL baselines beside CPPO: PPO-EarlyTerminated, Saute-PPO and CUP.
//!
//! OmniSafe's on-policy benchmark (Safety-Gymnasium, cost limit 25, 10 M steps) keeps the
//! mean cost under the limit on 14/14 tasks with PPO-EarlyTerminated, 12/14 with Saute-PPO,
//! 8/14 with PPO-Lagrangian and CPPO-PID, 7/14 with CUP (`/work/shared/spec/next-capabilities.md`
//! §2.2). These are what a user would pick instead of CPPO; cppo trains them on the same
//! vectorised task, with the same networks, PPO step and evaluation.
//!
//! | `algo.kind` | what changes against PPO | reference |
//! | --- | --- | --- |
//! | `ppo_early_terminated` | a training episode whose cost exceeds `algo.cost_limit` (per episode) is cut: `terminated`, no bootstrap, the reward of that step less `algo.early_terminated.cut_penalty`; the environment restarts with its next episode seed | Sun et al. 2021 (arXiv 2107.04200); OmniSafe `early_terminated_adapter.py`, which runs one environment only |
//! | `saute` | the policy observes the safety state `z` (`env.obs.safety_budget`, [`cppo_env::BudgetObs`]: 1 at reset, `z ← (z − c/B)/γ`); a step that leaves `z ≤ 0` earns `algo.saute.unsafe_reward` instead of the task's reward | Sootla et al., ICML 2022; OmniSafe `saute_adapter.py`, `PPOSaute.yaml` |
//! | `cup` | λ from `[algo.lagrange]`; after the PPO step on the reward advantage, a projection step minimises `λ·(1 − γλ_GAE)/(1 − γ)·r·Ā_C + KL(π ‖ π_PPO)` by Adam on minibatches, stopped once the mean KL(π_PPO ‖ π) over the epoch's data exceeds `algo.cup.target_kl` | Yang et al., NeurIPS 2022; OmniSafe `cup.py`, `CUP.yaml` |
//!
//! Differences from OmniSafe, each for a reason:
//! - **Vectorised early termination.** Every environment has its own cost counter; the cut
//!   episode restarts alone ([`cppo_env::VecEnv::end_episode`]).
//! - **The cut step pays a penalty** (default `env.reward.crash_penalty`) where OmniSafe sets
//!   its reward to 0: this task's per-step reward is mostly negative far from the goal, so a
//!   free cut would make overrunning the limit a way out of the episode.
//! - **Saute keeps the crash penalty.** With the budget spent, a crash step earns
//!   `unsafe_reward − env.reward.crash_penalty`, not `unsafe_reward` alone: a crash spends the
//!   whole budget at once (`env.cost.crash_cost`), and replacing its penalty would make
//!   crashing the cheapest way to end an over-budget episode.
//! - **Evaluation is the plain task for every kind**: no cut, the task's reward; Saute's
//!   policy observes `z` there too (the observation layout stored with it says so).
//!
//! Training curves report the task's episode return and cost (`ep_return`, `ep_cost`);
//! `reward_per_step` is the reward the learner was trained on (Saute's or the cut's).

use crate::hyperparams::SauteConfig;
use crate::update::{gather, gather_rows, PassOrder};
use cppo_env::StepInfo;
use cppo_nets::{Adam, GaussianPolicy};
use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis, Slice};
use rand_chacha::ChaCha8Rng;

/// Saute's training reward of one step: the task's `reward` while the safety state after the
/// step's cost is positive (`z_after > 0`), else `unsafe_reward`, less `crash_penalty` when
/// the step crashed (see the [module docs](self)).
pub fn saute_reward(
    reward: f32,
    z_after: f64,
    crashed: bool,
    unsafe_reward: f64,
    crash_penalty: f64,
) -> f32 {
    if z_after > 0.0 {
        reward
    } else if crashed {
        (unsafe_reward - crash_penalty) as f32
    } else {
        unsafe_reward as f32
    }
}

/// Whether PPO-EarlyTerminated cuts an episode after a step: it has not ended by itself
/// (`ended`: terminated or truncated) and its cost so far exceeds the limit (strictly, as
/// OmniSafe's `cost_logger > cost_limit`).
pub fn early_cut(ep_cost: f64, limit_per_episode: f64, ended: bool) -> bool {
    !ended && ep_cost > limit_per_episode
}

/// Saute on one step of the vectorised environments: each environment's reward
/// (`rewards[k]`, the task's) becomes [`saute_reward`] of its step's `infos[k]`.
pub fn saute_step(infos: &[StepInfo], cfg: SauteConfig, crash_penalty: f64, rewards: &mut [f32]) {
    for (r, info) in rewards.iter_mut().zip(infos) {
        *r = saute_reward(
            *r,
            info.safety_budget,
            info.crash.is_some(),
            cfg.unsafe_reward,
            crash_penalty,
        );
    }
}

/// PPO-EarlyTerminated on one step of the vectorised environments: `cut[k]` says whether
/// environment `k`'s episode is cut ([`early_cut`] of its step's `infos[k]`); a cut step is
/// marked `terminated` (so GAE does not bootstrap it) and its reward loses `cut_penalty`. The
/// caller then restarts the cut environments ([`cppo_env::VecEnv::end_episode`]).
pub fn early_terminate_step(
    infos: &[StepInfo],
    limit_per_episode: f64,
    cut_penalty: f32,
    rewards: &mut [f32],
    terminated: &mut [bool],
    cut: &mut [bool],
) {
    for (k, info) in infos.iter().enumerate() {
        cut[k] = early_cut(
            info.ep_cost,
            limit_per_episode,
            info.terminated || info.truncated,
        );
        if cut[k] {
            terminated[k] = true;
            rewards[k] -= cut_penalty;
        }
    }
}

/// CUP's weight of the cost surrogate: `λ·(1 − γ·λ_GAE)/(1 − γ)` (OmniSafe `cup.py`, with the
/// reward's γ and GAE λ). `gamma < 1` (validated for `kind = "cup"`).
pub fn cup_cost_coef(lambda: f64, gamma: f64, gae_lambda: f64) -> f64 {
    lambda * (1.0 - gamma * gae_lambda) / (1.0 - gamma)
}

/// Statistics of one projection step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CupStats {
    /// Minibatch steps applied.
    pub steps: usize,
    /// Passes completed (the last one may have hit the KL ball).
    pub passes: usize,
    /// Mean projection loss over the steps.
    pub loss: f64,
    /// Mean exact KL(π_PPO ‖ π) over the epoch's data after the last pass.
    pub kl: f64,
    /// The first gradient norm that was not finite, if any.
    pub bad_grad: bool,
}

/// Preallocated buffers of the projection step.
#[derive(Debug, Clone)]
pub struct CupScratch {
    ref_mean: Array2<f32>,
    adv_c: Array1<f32>,
    order: PassOrder,
    mb_obs: Array2<f32>,
    mb_act: Array2<f32>,
    mb_logp: Array1<f32>,
    mb_adv: Array1<f32>,
    mb_ref: Array2<f32>,
    ref_log_std: Vec<f32>,
    cur_log_std: Vec<f32>,
}

impl CupScratch {
    /// Buffers for `steps` rows of `obs_dim` observations, `act_dim` actions, minibatches of
    /// `mb` rows.
    pub fn new(steps: usize, obs_dim: usize, act_dim: usize, mb: usize) -> Self {
        Self {
            ref_mean: Array2::zeros((steps, act_dim)),
            adv_c: Array1::zeros(steps),
            order: PassOrder::new(steps),
            mb_obs: Array2::zeros((mb, obs_dim)),
            mb_act: Array2::zeros((mb, act_dim)),
            mb_logp: Array1::zeros(mb),
            mb_adv: Array1::zeros(mb),
            mb_ref: Array2::zeros((mb, act_dim)),
            ref_log_std: vec![0.0; act_dim],
            cur_log_std: vec![0.0; act_dim],
        }
    }
}

/// The epoch's data the projection step reads (time-major rows, as the rollout wrote them).
#[derive(Debug, Clone, Copy)]
pub struct CupBatch<'a> {
    /// Normalised observations.
    pub obs: ArrayView2<'a, f32>,
    /// Actions taken.
    pub act: ArrayView2<'a, f32>,
    /// Their log-probabilities under the rollout policy.
    pub logp: ArrayView1<'a, f32>,
    /// Raw cost advantages (centred here).
    pub adv_c: &'a [f32],
}

/// Settings of one projection step.
#[derive(Debug, Clone, Copy)]
pub struct CupStep {
    /// [`cup_cost_coef`].
    pub cost_coef: f64,
    /// Passes over the data.
    pub epochs: usize,
    /// Minibatch size.
    pub minibatch: usize,
    /// KL ball (0 = none).
    pub target_kl: f64,
    /// Gradient-norm clip.
    pub max_grad_norm: Option<f64>,
}

/// CUP's projection step: from the policy after the PPO step (`policy`, which becomes the
/// reference π_PPO), minibatch Adam steps (`opt`, the policy's optimiser, as OmniSafe) on
/// [`GaussianPolicy::cup_projection_loss_and_grad`] with the centred cost advantage, the
/// minibatch order from `rng` (Fisher–Yates from the identity each pass start, like the PPO
/// step); after each pass the exact mean KL(π_PPO ‖ π) over all rows, and a stop once it
/// exceeds `step.target_kl`.
pub fn cup_projection(
    policy: &mut GaussianPolicy<f32>,
    opt: &mut Adam<f32>,
    data: CupBatch<'_>,
    step: CupStep,
    rng: &mut ChaCha8Rng,
    s: &mut CupScratch,
) -> CupStats {
    let total = data.obs.nrows();
    let mut stats = CupStats::default();
    if total == 0 {
        return stats;
    }
    // The reference distribution: the policy as the PPO step left it.
    s.ref_mean.assign(&policy.mean_action(data.obs));
    s.ref_log_std.copy_from_slice(policy.log_std());
    let ref_log_std = &s.ref_log_std;
    let mean_c = data.adv_c.iter().map(|&c| c as f64).sum::<f64>() / total as f64;
    for (o, &c) in s.adv_c.iter_mut().zip(data.adv_c) {
        *o = (c as f64 - mean_c) as f32;
    }
    s.order.restart();
    let coef = step.cost_coef as f32;
    let mb = step.minibatch.min(total).max(1);
    for _ in 0..step.epochs {
        s.order.shuffle(rng);
        for idx in s.order.minibatches(mb) {
            let m = idx.len();
            gather_rows(&mut s.mb_obs, data.obs, idx);
            gather_rows(&mut s.mb_act, data.act, idx);
            gather(&mut s.mb_logp, data.logp, idx);
            gather(&mut s.mb_adv, s.adv_c.view(), idx);
            gather_rows(&mut s.mb_ref, s.ref_mean.view(), idx);
            policy.zero_grad();
            let (loss, _kl) = policy.cup_projection_loss_and_grad(
                s.mb_obs.slice_axis(Axis(0), Slice::from(0..m)),
                s.mb_act.slice_axis(Axis(0), Slice::from(0..m)),
                s.mb_logp.slice_axis(Axis(0), Slice::from(0..m)),
                s.mb_adv.slice_axis(Axis(0), Slice::from(0..m)),
                coef,
                s.mb_ref.slice_axis(Axis(0), Slice::from(0..m)),
                ref_log_std,
            );
            let norm = opt.step_model_clipped(policy, step.max_grad_norm);
            stats.bad_grad |= !norm.is_finite();
            stats.loss += loss;
            stats.steps += 1;
        }
        stats.passes += 1;
        // KL(π_PPO ‖ π) over the whole batch (OmniSafe: kl_divergence(old, new)).
        s.cur_log_std.copy_from_slice(policy.log_std());
        let mean = policy.mean_action(data.obs);
        stats.kl =
            cppo_nets::diag_gaussian_kl(s.ref_mean.view(), ref_log_std, mean, &s.cur_log_std);
        if step.target_kl > 0.0 && stats.kl > step.target_kl {
            break;
        }
    }
    stats.loss /= stats.steps.max(1) as f64;
    stats
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saute_reward_by_hand() {
        // Budget left: the task's reward, even on a crash (its penalty is in the reward).
        assert_eq!(saute_reward(0.25, 0.5, false, -1.0, 50.0), 0.25);
        assert_eq!(saute_reward(-49.0, 0.01, true, -1.0, 50.0), -49.0);
        // Spent (z <= 0, including exactly 0): the unsafe reward, minus the crash penalty.
        assert_eq!(saute_reward(0.25, 0.0, false, -1.0, 50.0), -1.0);
        assert_eq!(saute_reward(0.25, -3.0, true, -1.0, 50.0), -51.0);
        assert_eq!(saute_reward(0.25, -3.0, false, -0.2, 50.0), -0.2);
    }

    #[test]
    fn early_cut_by_hand() {
        assert!(!early_cut(5.0, 5.0, false)); // at the limit: not exceeded
        assert!(early_cut(5.5, 5.0, false));
        assert!(!early_cut(9.0, 5.0, true)); // ended by itself: no cut on top
    }

    #[test]
    fn cup_coef_by_hand() {
        // (1 − 0.99·0.95)/(1 − 0.99) = 0.0595/0.01 = 5.95
        assert!((cup_cost_coef(1.0, 0.99, 0.95) - 5.95).abs() < 1e-12);
        assert!((cup_cost_coef(0.5, 0.99, 0.95) - 2.975).abs() < 1e-12);
        assert_eq!(cup_cost_coef(0.0, 0.99, 0.95), 0.0);
    }
}
