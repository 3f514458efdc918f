//! The PPO update of one epoch: passes over the shuffled rollout in minibatches, the clipped
//! surrogate step of the policy (with the KL stop of [`crate::kl_stop`]) and the critics'
//! regression on their returns, either in the same minibatches or as full-batch steps
//! afterwards (`algo.critic_full_batch_steps`).
//!
//! [`ppo_update`] borrows what it changes ([`UpdateParts`]) and reads the rollout; it knows
//! nothing of environments, multipliers or checkpoints.

use crate::hyperparams::AlgoConfig;
use crate::kl_stop::KlStop;
use crate::parallel::{MinibatchLosses, StepNorms, Train, UpdateNets, Workers};
use crate::rollout::RolloutBuffer;
use cppo_nets::{approx_kl, Adam, ValueNet};
use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis, Slice};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The row order of an update's passes: a permutation reset to the identity when an update
/// starts and shuffled (Fisher–Yates with the shuffle stream) at the start of every pass, so
/// that the order depends only on the stream (a resumed run shuffles like an uninterrupted
/// one). Shared by the PPO step and CUP's projection step.
#[derive(Debug, Clone)]
pub(crate) struct PassOrder {
    perm: Vec<usize>,
}

impl PassOrder {
    /// The identity order of `rows` rows.
    pub fn new(rows: usize) -> Self {
        Self {
            perm: (0..rows).collect(),
        }
    }

    /// Back to the identity (the start of an update).
    pub fn restart(&mut self) {
        for (i, p) in self.perm.iter_mut().enumerate() {
            *p = i;
        }
    }

    /// Shuffles the current order in place (the start of a pass).
    pub fn shuffle(&mut self, rng: &mut ChaCha8Rng) {
        for i in (1..self.perm.len()).rev() {
            let swap_with = rng.random_range(0..=i);
            self.perm.swap(i, swap_with);
        }
    }

    /// The current order.
    pub fn rows(&self) -> &[usize] {
        &self.perm
    }

    /// The pass's minibatches: consecutive runs of `size` row indices (the last one shorter
    /// when `size` does not divide the rows).
    pub fn minibatches(&self, size: usize) -> std::slice::Chunks<'_, usize> {
        self.perm.chunks(size.max(1))
    }
}

/// Copies rows `idx` of `src` into the first `idx.len()` rows of `dst`.
pub(crate) fn gather_rows(dst: &mut Array2<f32>, src: ArrayView2<'_, f32>, idx: &[usize]) {
    for (row, &i) in idx.iter().enumerate() {
        dst.row_mut(row).assign(&src.row(i));
    }
}

/// Copies entries `idx` of `src` into the first `idx.len()` entries of `dst`.
pub(crate) fn gather(dst: &mut Array1<f32>, src: ArrayView1<'_, f32>, idx: &[usize]) {
    for (row, &i) in idx.iter().enumerate() {
        dst[row] = src[i];
    }
}

/// The pass order and the scratch of the after-pass KL check.
#[derive(Debug)]
pub(crate) struct MinibatchBuffer {
    order: PassOrder,
    logp: Array1<f32>,
}

impl MinibatchBuffer {
    /// Buffers for minibatches of `mb` rows out of `steps`.
    pub fn new(steps: usize, mb: usize) -> Self {
        Self {
            order: PassOrder::new(steps),
            logp: Array1::zeros(mb),
        }
    }
}

/// What the update changes: the networks, their optimisers, the shuffle stream, the workers.
#[derive(Debug)]
pub(crate) struct UpdateParts<'a> {
    pub nets: UpdateNets<'a>,
    pub rng_shuffle: &'a mut ChaCha8Rng,
    pub workers: &'a mut Workers,
    pub mb: &'a mut MinibatchBuffer,
}

/// Aggregates of one update.
#[derive(Debug, Clone, Copy)]
pub(crate) struct UpdateStats {
    /// Policy steps applied.
    pub iters: usize,
    pub kl: f64,
    pub clip_frac: f64,
    pub entropy: f64,
    pub policy_loss: f64,
    pub value_loss_r: f64,
    pub value_loss_c: f64,
    /// The whole batch's approximate KL after the last pass (`kl_check = "after_pass"`).
    pub batch_kl: f64,
    pub loss_finite: bool,
    /// The first gradient whose norm was not finite (Adam skipped that step).
    pub bad_grad: Option<&'static str>,
}

impl UpdateStats {
    fn note_grad_norm(&mut self, norm: f64, what: &'static str) {
        if !norm.is_finite() && self.bad_grad.is_none() {
            self.bad_grad = Some(what);
        }
    }
}

impl Default for UpdateStats {
    fn default() -> Self {
        Self {
            iters: 0,
            kl: 0.0,
            clip_frac: 0.0,
            entropy: 0.0,
            policy_loss: 0.0,
            value_loss_r: 0.0,
            value_loss_c: 0.0,
            batch_kl: f64::NAN,
            loss_finite: true,
            bad_grad: None,
        }
    }
}

fn rows(a: &Array2<f32>, lo: usize, hi: usize) -> ArrayView2<'_, f32> {
    a.slice_axis(Axis(0), Slice::from(lo..hi))
}

/// One epoch's update of the policy (on `rollout.adv`) and the critics (on `rollout.ret_r`,
/// `rollout.ret_c`; the cost critic only for CPPO).
pub(crate) fn ppo_update(
    parts: UpdateParts<'_>,
    rollout: &RolloutBuffer,
    algo: &AlgoConfig,
) -> UpdateStats {
    let UpdateParts {
        nets:
            UpdateNets {
                policy,
                vf_r,
                vf_c,
                pi_opt,
                vr_opt,
                vc_opt,
            },
        rng_shuffle,
        workers,
        mb: batch,
    } = parts;
    let total = rollout.obs.nrows();
    let mb_size = algo.minibatch_size;
    let clip = algo.clip as f32;
    let ent = algo.ent_coef as f32;
    let max_norm = (algo.max_grad_norm > 0.0).then_some(algo.max_grad_norm);
    let train_cost = algo.kind.has_multiplier();
    let critics_in_loop = algo.critic_full_batch_steps == 0;
    let mut stats = UpdateStats::default();
    let mut critic_steps_r = 0usize;
    let mut critic_steps_c = 0usize;
    let mut policy_stopped = false;
    let kl_stop = KlStop {
        check: algo.kl_check,
        target_kl: algo.target_kl,
    };
    batch.order.restart();
    let nets = UpdateNets {
        policy: &mut *policy,
        vf_r: &mut *vf_r,
        vf_c: &mut *vf_c,
        pi_opt: &mut *pi_opt,
        vr_opt: &mut *vr_opt,
        vc_opt: &mut *vc_opt,
    };
    // A minibatch's optimiser steps are handed to the crew together with the next
    // minibatch's gradients (one hand-over instead of two; the same bits): `pending` holds
    // the steps not yet taken, with what their accounting needs.
    struct Pending {
        rows: usize,
        steps: Train,
        losses: MinibatchLosses,
    }
    let mut account = |p: Pending, norms: StepNorms| {
        let losses = p.losses;
        if let (Some(s), Some(norm)) = (losses.ppo, norms.policy) {
            stats.note_grad_norm(norm, "the policy gradient norm");
            stats.iters += 1;
            stats.kl += s.approx_kl;
            stats.clip_frac += s.clip_frac;
            stats.entropy += s.entropy;
            stats.policy_loss += s.policy_loss;
            stats.loss_finite &= s.loss.is_finite();
        }
        if let (Some(l), Some(norm)) = (losses.mse_r, norms.reward) {
            stats.value_loss_r += l;
            stats.note_grad_norm(norm, "the reward-critic gradient norm");
            critic_steps_r += 1;
        }
        if let (Some(l), Some(norm)) = (losses.mse_c, norms.cost) {
            stats.value_loss_c += l;
            stats.note_grad_norm(norm, "the cost-critic gradient norm");
            critic_steps_c += 1;
        }
    };
    let kl_logp = &mut batch.logp;
    let batch_kl = workers.update(nets, &mut batch.order, rollout, |crew| {
        let mut pending: Option<Pending> = None;
        let mut batch_kl = f64::NAN;
        // Takes the pending steps, alone (`next = None`) or with the next gradients.
        let mut flush = |pending: &mut Option<Pending>, next| match pending.take() {
            Some(p) => {
                let steps = Some((p.rows, p.steps, max_norm));
                let (norms, losses) = crew.steps_then_gradients(steps, next, ent);
                account(p, norms);
                losses
            }
            None => crew.steps_then_gradients(None, next, ent).1,
        };
        'epochs: for _ in 0..algo.update_epochs {
            crew.shuffle(rng_shuffle);
            let mut start = 0;
            while start < total {
                let m = mb_size.min(total - start);
                let train = Train {
                    policy: !policy_stopped,
                    reward: critics_in_loop,
                    cost: critics_in_loop && train_cost,
                };
                let losses = flush(&mut pending, Some((start, m, train, clip))).unwrap_or_default();
                start += m;
                let step_policy = match losses.ppo {
                    Some(s) if kl_stop.skip_step(s.approx_kl) => {
                        policy_stopped = true;
                        false
                    }
                    Some(_) => true,
                    None => false,
                };
                if let (true, Some(s)) = (step_policy, losses.ppo) {
                    policy_stopped = kl_stop.stop_after_step(s.approx_kl);
                }
                pending = Some(Pending {
                    rows: m,
                    steps: Train {
                        policy: step_policy,
                        reward: losses.mse_r.is_some(),
                        cost: losses.mse_c.is_some(),
                    },
                    losses,
                });
                if policy_stopped && !(critics_in_loop && algo.critic_ignores_kl_stop) {
                    break 'epochs;
                }
            }
            if !policy_stopped && kl_stop.checks_passes() {
                // The whole batch's KL after this pass (its last step taken), in
                // minibatch-sized chunks.
                flush(&mut pending, None);
                let kl_sum = crew.with_policy(|policy| {
                    let mut kl_sum = 0.0;
                    let mut lo = 0;
                    while lo < total {
                        let hi = (lo + mb_size).min(total);
                        let m = hi - lo;
                        policy.log_prob(
                            rows(&rollout.obs, lo, hi),
                            rows(&rollout.act, lo, hi),
                            kl_logp.slice_axis_mut(Axis(0), Slice::from(0..m)),
                        );
                        kl_sum += m as f64
                            * approx_kl(
                                rollout.logp.slice_axis(Axis(0), Slice::from(lo..hi)),
                                kl_logp.slice_axis(Axis(0), Slice::from(0..m)),
                            );
                        lo = hi;
                    }
                    kl_sum
                });
                batch_kl = kl_sum / total as f64;
                if kl_stop.stop_after_pass(batch_kl) {
                    policy_stopped = true;
                    if !(critics_in_loop && algo.critic_ignores_kl_stop) {
                        break;
                    }
                }
            }
        }
        flush(&mut pending, None);
        batch_kl
    });
    stats.batch_kl = batch_kl;
    if !critics_in_loop {
        // One full-batch regression step of a critic on its targets: (loss, gradient norm).
        let full_batch_step = |vf: &mut ValueNet<f32>, opt: &mut Adam<f32>, ret| {
            vf.zero_grad();
            let loss = vf.value_loss_and_grad(rollout.obs.view(), ret, 1.0);
            (loss, opt.step_model_clipped(vf, max_norm))
        };
        for _ in 0..algo.critic_full_batch_steps {
            let (loss, norm) = full_batch_step(vf_r, vr_opt, rollout.ret_r.view());
            stats.value_loss_r += loss;
            stats.note_grad_norm(norm, "the reward-critic gradient norm");
            critic_steps_r += 1;
            if train_cost {
                let (loss, norm) = full_batch_step(vf_c, vc_opt, rollout.ret_c.view());
                stats.value_loss_c += loss;
                stats.note_grad_norm(norm, "the cost-critic gradient norm");
                critic_steps_c += 1;
            }
        }
    }
    let k = stats.iters.max(1) as f64;
    stats.kl /= k;
    stats.clip_frac /= k;
    stats.entropy /= k;
    stats.policy_loss /= k;
    stats.value_loss_r /= critic_steps_r.max(1) as f64;
    stats.value_loss_c = if critic_steps_c > 0 {
        stats.value_loss_c / critic_steps_c as f64
    } else {
        f64::NAN
    };
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use cppo_env::stream_rng;

    #[test]
    fn pass_order_visits_every_row_once_per_pass_and_restarts_from_the_identity() {
        let mut order = PassOrder::new(10);
        let sizes: Vec<usize> = order.minibatches(4).map(<[usize]>::len).collect();
        assert_eq!(sizes, [4, 4, 2], "the last minibatch is the remainder");
        let mut rng = stream_rng(7, 3);
        order.shuffle(&mut rng);
        let first: Vec<usize> = order.minibatches(4).flatten().copied().collect();
        assert_ne!(first, (0..10).collect::<Vec<_>>(), "shuffled");
        let mut sorted = first.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..10).collect::<Vec<_>>(), "a permutation");
        // A second pass shuffles the current order further; a restart forgets it, so the same
        // stream position gives the same order whatever came before.
        order.shuffle(&mut rng);
        let second: Vec<usize> = order.minibatches(4).flatten().copied().collect();
        assert_ne!(second, first);
        order.restart();
        let mut again = stream_rng(7, 3);
        order.shuffle(&mut again);
        assert_eq!(
            order.minibatches(4).flatten().copied().collect::<Vec<_>>(),
            first
        );
    }

    #[test]
    fn gather_copies_the_indexed_rows_into_the_first_rows() {
        let src = Array2::from_shape_fn((4, 2), |(r, c)| (10 * r + c) as f32);
        let mut dst = Array2::from_elem((3, 2), -1.0f32);
        gather_rows(&mut dst, src.view(), &[3, 1]);
        assert_eq!(dst.row(0).to_vec(), [30.0, 31.0]);
        assert_eq!(dst.row(1).to_vec(), [10.0, 11.0]);
        assert_eq!(
            dst.row(2).to_vec(),
            [-1.0, -1.0],
            "rows past the minibatch untouched"
        );
        let mut flat = Array1::from_elem(3, -1.0f32);
        gather(
            &mut flat,
            Array1::from(vec![5.0f32, 6.0, 7.0]).view(),
            &[2, 2],
        );
        assert_eq!(flat.to_vec(), [7.0, 7.0, -1.0]);
    }
}
