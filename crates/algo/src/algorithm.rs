//! The PPO / CPPO trainer: one epoch is rollout (`rollout.rs`), the measured cost J and
//! the multiplier ([`crate::lagrange`]), advantages, the PPO update (`update.rs`) and
//! the divergence check; checkpoints are in [`crate::checkpoint`].

use crate::baselines::{
    cup_cost_coef, cup_projection, early_terminate_step, saute_step, CupBatch, CupScratch, CupStep,
};
use crate::errors::TrainError;
use crate::hyperparams::{
    AlgoConfig, AlgoKind, CheckedExperiment, CostMeasure, ExperimentConfig, LambdaTiming,
};
use crate::lagrange::Multiplier;
use crate::metrics::EpochMetrics;
use crate::parallel::{UpdateNets, Workers};
use crate::rollout::{EpisodeTotals, RolloutBuffer};
use crate::timing::{EpochTiming, Stamp};
use crate::update::{ppo_update, MinibatchBuffer, UpdateParts, UpdateStats};
use cppo_env::{obs_layout, stream_rng, VecEnv};
use cppo_nets::{
    fill_standard_normal, linear_decay, Activation, Adam, GaussianPolicy, MlpSpec, RunningMeanStd,
    ValueNet,
};
use ndarray::{Axis, Slice};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::time::Instant;

pub use crate::checkpoint::{TrainerState, TRAINER_STATE_VERSION};

/// Stream numbers of the run seed. Environments use streams `0..num_envs` (see
/// [`cppo_env::VecEnv`]); the trainer's own draws use streams far above them.
pub const STREAM_INIT: u64 = 1 << 40;
/// Stream of the policy's action noise.
pub const STREAM_ACTION: u64 = (1 << 40) + 1;
/// Stream of the minibatch shuffles.
pub const STREAM_SHUFFLE: u64 = (1 << 40) + 2;

/// A PPO or CPPO training run. Build with [`Trainer::new`] or [`Trainer::from_checkpoint`],
/// call [`Trainer::run_epoch`] until [`Trainer::done`].
#[derive(Debug)]
pub struct Trainer {
    // Crate-visible for `checkpoint.rs`, which captures and restores every field.
    pub(crate) cfg: ExperimentConfig,
    pub(crate) config_toml: String,
    pub(crate) venv: VecEnv,
    pub(crate) policy: GaussianPolicy<f32>,
    pub(crate) vf_r: ValueNet<f32>,
    pub(crate) vf_c: ValueNet<f32>,
    pub(crate) pi_opt: Adam<f32>,
    pub(crate) vr_opt: Adam<f32>,
    pub(crate) vc_opt: Adam<f32>,
    pub(crate) norm: RunningMeanStd,
    pub(crate) multiplier: Multiplier,
    pub(crate) rng_action: ChaCha8Rng,
    pub(crate) rng_shuffle: ChaCha8Rng,
    pub(crate) epoch: usize,
    pub(crate) env_steps: u64,
    pub(crate) total_cost: f64,
    pub(crate) recent_ep_costs: VecDeque<f64>,
    pub(crate) wall_s: f64,
    pub(crate) rollout: RolloutBuffer,
    pub(crate) minibatch: MinibatchBuffer,
    pub(crate) obs_layout: Vec<String>,
    pub(crate) workers: Workers,
    pub(crate) timing: EpochTiming,
    /// CUP's projection buffers (`algo.kind = "cup"` only).
    pub(crate) cup: Option<CupScratch>,
}

/// The learning rates (policy, critics) of the epoch after `epochs_done` of `epochs`: with
/// `algo.lr_decay`, linear from the configured rates at the first epoch towards 0 after the
/// last; without, `None` (the optimisers keep their rates).
pub(crate) fn decayed_learning_rates(
    algo: &AlgoConfig,
    epochs_done: usize,
    epochs: usize,
) -> Option<(f64, f64)> {
    algo.lr_decay.then(|| {
        let progress = epochs_done as f64 / epochs as f64;
        (
            linear_decay(algo.pi_lr, 0.0, progress),
            linear_decay(algo.vf_lr, 0.0, progress),
        )
    })
}

/// J, the measured cost the multiplier compares with the limit (`algo.cost_measure`).
/// `recent_ep_costs` holds the costs of the latest episodes (newest last), `epoch_episodes`
/// how many of them ended in this epoch (always counted, whatever `algo.cost_window`);
/// `horizon_steps` converts the per-step rate while no episode has ended.
pub(crate) fn measured_cost(
    algo: &AlgoConfig,
    cost_per_step: f64,
    horizon_steps: f64,
    recent_ep_costs: &VecDeque<f64>,
    epoch_episodes: usize,
) -> f64 {
    let window = algo.cost_window.max(epoch_episodes);
    let n = recent_ep_costs.len().min(window);
    let recent = || recent_ep_costs.iter().rev().take(n).copied();
    match algo.cost_measure {
        CostMeasure::EpochSteps => cost_per_step,
        // No episode has finished yet: the per-step rate over a full episode.
        CostMeasure::Episodes
        | CostMeasure::EpisodeQuantile
        | CostMeasure::EpisodeQuantileAndMean
            if n == 0 =>
        {
            cost_per_step * horizon_steps
        }
        CostMeasure::Episodes => recent().sum::<f64>() / n as f64,
        CostMeasure::EpisodeQuantile => {
            let mut costs: Vec<f64> = recent().collect();
            quantile(&mut costs, algo.cost_quantile)
        }
        CostMeasure::EpisodeQuantileAndMean => {
            let mean = recent().sum::<f64>() / n as f64;
            let mut costs: Vec<f64> = recent().collect();
            quantile(&mut costs, algo.cost_quantile).max(mean)
        }
    }
}

impl Trainer {
    /// A fresh run of `cfg`, validated first.
    pub fn new(cfg: ExperimentConfig) -> Result<Self, TrainError> {
        Self::from_checked(cfg.checked()?)
    }

    /// A fresh run of an experiment already validated.
    pub fn from_checked(cfg: CheckedExperiment) -> Result<Self, TrainError> {
        let cfg = cfg.into_inner();
        // The stored experiment leaves out the thread count: it changes no number, and a
        // checkpoint must not depend on it.
        let mut stored = cfg.clone();
        stored.train.threads = 0;
        let config_toml =
            toml::to_string(&stored).map_err(|e| TrainError::Config(e.to_string()))?;
        let train = &cfg.train;
        let algo = &cfg.algo;
        // The task as the policy sees it (Saute observes its budget), with the training-only
        // layout settings.
        let task_env = cfg.train_env();
        let venv = VecEnv::new(&task_env, train.num_envs, cfg.seed)?;
        let obs_dim = venv.obs_dim();
        let act_dim = venv.act_dim();
        let mut init = stream_rng(cfg.seed, STREAM_INIT);
        let mut sizes = vec![obs_dim];
        sizes.extend(&algo.hidden);
        sizes.push(act_dim);
        let act = Activation::from(algo.activation);
        let spec = MlpSpec::new(sizes, act, Activation::Identity);
        let policy = GaussianPolicy::new(spec, algo.log_std_init, &mut init)?;
        let vf_r = ValueNet::new(obs_dim, &algo.hidden, act, &mut init)?;
        let vf_c = ValueNet::new(obs_dim, &algo.hidden, act, &mut init)?;
        let pi_opt = Adam::new(policy.num_params(), algo.pi_lr, algo.adam_eps);
        let vr_opt = Adam::new(vf_r.num_params(), algo.vf_lr, algo.adam_eps);
        let vc_opt = Adam::new(vf_c.num_params(), algo.vf_lr, algo.adam_eps);
        let norm = RunningMeanStd::new(obs_dim).with_clip(algo.obs_clip);
        let multiplier = Multiplier::try_new(algo.lagrange.clone())?;
        let threads = match train.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let workers = Workers::new(
            threads,
            &policy,
            &vf_r,
            &vf_c,
            algo.minibatch_size,
            train.num_envs,
        )
        .map_err(TrainError::Config)?;
        let steps = train.steps_per_epoch;
        let mut tr = Self {
            timing: EpochTiming::default(),
            workers,
            obs_layout: obs_layout(&task_env),
            cup: (algo.kind == AlgoKind::Cup)
                .then(|| CupScratch::new(steps, obs_dim, act_dim, algo.minibatch_size)),
            rollout: RolloutBuffer::new(steps, train.num_envs, obs_dim, act_dim),
            minibatch: MinibatchBuffer::new(steps, algo.minibatch_size),
            config_toml,
            venv,
            policy,
            vf_r,
            vf_c,
            pi_opt,
            vr_opt,
            vc_opt,
            norm,
            multiplier,
            rng_action: stream_rng(cfg.seed, STREAM_ACTION),
            rng_shuffle: stream_rng(cfg.seed, STREAM_SHUFFLE),
            epoch: 0,
            env_steps: 0,
            total_cost: 0.0,
            recent_ep_costs: VecDeque::new(),
            wall_s: 0.0,
            cfg,
        };
        // The first episodes start at epoch 0's difficulty.
        tr.venv
            .set_difficulty(tr.cfg.train.curriculum.difficulty(0));
        tr.venv.reset();
        tr.reserve();
        Ok(tr)
    }

    pub(crate) fn reserve(&mut self) {
        let n = self.cfg.train.num_envs;
        let mb = self.cfg.algo.minibatch_size;
        let full = self.cfg.train.steps_per_epoch;
        let critic = if self.cfg.algo.critic_full_batch_steps > 0 {
            full
        } else {
            mb.max(n)
        };
        self.policy.reserve(mb.max(n));
        self.vf_r.reserve(critic);
        self.vf_c.reserve(critic);
    }

    /// The experiment.
    pub fn config(&self) -> &ExperimentConfig {
        &self.cfg
    }

    /// Threads the run uses (`train.threads`, 0 resolved to the number of cores).
    pub fn threads(&self) -> usize {
        self.workers.threads()
    }

    /// Runs the following epochs on `threads` threads (at least 1) instead of
    /// `train.threads`, e.g. a share of the cores when runs go side by side. Changes no number.
    pub fn set_threads(&mut self, threads: usize) -> Result<(), TrainError> {
        self.workers = Workers::new(
            threads.max(1),
            &self.policy,
            &self.vf_r,
            &self.vf_c,
            self.cfg.algo.minibatch_size,
            self.cfg.train.num_envs,
        )
        .map_err(TrainError::Config)?;
        Ok(())
    }

    /// Wall-clock and CPU time of the phases of the last epoch (measured whatever
    /// `train.wall_clock` says; never written to an output).
    pub fn last_timing(&self) -> EpochTiming {
        self.timing
    }

    /// Floating-point operations of the matrix products of one complete update (every
    /// minibatch of every update epoch, as without a KL stop): per row, the policy's and the
    /// critics' [`MlpSpec::train_flop_per_row`]. What the update's GFLOP/s are counted in.
    pub fn update_flop(&self) -> f64 {
        let algo = &self.cfg.algo;
        let steps = self.cfg.train.steps_per_epoch as f64;
        let critics = if algo.kind == AlgoKind::Cppo {
            2.0
        } else {
            1.0
        } * self.vf_r.spec().train_flop_per_row() as f64;
        let policy = self.policy.spec().train_flop_per_row() as f64;
        let epochs = algo.update_epochs as f64;
        if algo.critic_full_batch_steps > 0 {
            steps * (epochs * policy + algo.critic_full_batch_steps as f64 * critics)
        } else {
            steps * epochs * (policy + critics)
        }
    }

    /// Epochs completed.
    pub fn epoch(&self) -> usize {
        self.epoch
    }

    /// Whether every epoch of `train.epochs` has run.
    pub fn done(&self) -> bool {
        self.epoch >= self.cfg.train.epochs
    }

    /// The current multiplier λ (0 for PPO).
    pub fn lambda(&self) -> f64 {
        if self.cfg.algo.kind.has_multiplier() {
            self.multiplier.lambda()
        } else {
            0.0
        }
    }

    /// The difficulty of the epoch about to run (`train.curriculum`; 1 when off).
    pub fn difficulty(&self) -> f64 {
        self.cfg.train.curriculum.difficulty(self.epoch)
    }

    /// What happens before an epoch's rollout: the learning rates of `algo.lr_decay`, the
    /// difficulty of `train.curriculum` (a function of the epoch, so a resumed run sets the
    /// same one) and the environment reset of `train.reset_each_epoch`.
    fn begin_epoch(&mut self) {
        if let Some((pi_lr, vf_lr)) =
            decayed_learning_rates(&self.cfg.algo, self.epoch, self.cfg.train.epochs)
        {
            self.pi_opt.set_lr(pi_lr);
            self.vr_opt.set_lr(vf_lr);
            self.vc_opt.set_lr(vf_lr);
        }
        self.venv.set_difficulty(self.difficulty());
        if self.cfg.train.reset_each_epoch {
            self.venv.reset();
        }
    }

    /// Runs one epoch: rollout, multiplier update, policy and critic updates (inside the
    /// thread pool when `train.threads` > 1: see [`crate::parallel`]).
    pub fn run_epoch(&mut self) -> Result<EpochMetrics, TrainError> {
        match self.workers.pool() {
            Some(pool) => pool.install(|| self.run_epoch_here()),
            None => self.run_epoch_here(),
        }
    }

    /// [`Trainer::run_epoch`] on the current thread.
    fn run_epoch_here(&mut self) -> Result<EpochMetrics, TrainError> {
        let stamp_start = Stamp::now();
        let started = Instant::now();
        let epoch = self.epoch + 1;
        let algo = self.cfg.algo.clone();
        let difficulty = self.difficulty();
        self.begin_epoch();
        let totals = self.collect_rollout(epoch)?;
        let stamp_rolled = Stamp::now();
        let rollout_s = started.elapsed().as_secs_f64();
        let steps = self.cfg.train.steps_per_epoch;
        let reward_per_step =
            self.rollout.rew.iter().map(|&r| r as f64).sum::<f64>() / steps as f64;
        let epoch_cost: f64 = self.rollout.cost.iter().map(|&c| c as f64).sum();
        let cost_per_step = epoch_cost / steps as f64;
        self.total_cost += epoch_cost;
        self.env_steps += steps as u64;

        let j_cost = measured_cost(
            &algo,
            cost_per_step,
            self.cfg.env.horizon_steps() as f64,
            &self.recent_ep_costs,
            totals.episodes,
        );
        let cost_limit = self.cfg.limit_for_multiplier();
        let target = cost_limit * (1.0 - algo.cost_margin);
        let multiplier_active = self.cfg.uses_multiplier();
        if multiplier_active && algo.lambda_timing == LambdaTiming::Before {
            self.multiplier.try_update(j_cost, target)?;
        }
        let lambda = self.lambda();
        let terms = self.multiplier.terms();

        self.rollout.advantages(&algo, lambda);
        let stamp_update = Stamp::now();
        let stats = ppo_update(
            UpdateParts {
                nets: UpdateNets {
                    policy: &mut self.policy,
                    vf_r: &mut self.vf_r,
                    vf_c: &mut self.vf_c,
                    pi_opt: &mut self.pi_opt,
                    vr_opt: &mut self.vr_opt,
                    vc_opt: &mut self.vc_opt,
                },
                rng_shuffle: &mut self.rng_shuffle,
                workers: &mut self.workers,
                mb: &mut self.minibatch,
            },
            &self.rollout,
            &algo,
        );
        let stamp_updated = Stamp::now();
        if algo.kind == AlgoKind::Cup {
            self.cup_step(epoch, lambda)?;
        }
        if multiplier_active && algo.lambda_timing == LambdaTiming::After {
            self.multiplier.try_update(j_cost, target)?;
        }
        self.epoch = epoch;
        let epoch_s = started.elapsed().as_secs_f64();
        self.timing = EpochTiming::from_stamps(
            stamp_start,
            stamp_rolled,
            stamp_update,
            stamp_updated,
            Stamp::now(),
        );
        let wall = self.cfg.train.wall_clock;
        if wall {
            self.wall_s += epoch_s;
        }
        let ep = totals.episodes as f64;
        let per_ep = |v: f64| {
            if totals.episodes > 0 {
                v / ep
            } else {
                f64::NAN
            }
        };
        let pid = matches!(algo.lagrange.rule, crate::lagrange::UpdateRule::Pid)
            && algo.kind.has_multiplier();
        let log_std = self.policy.log_std();
        let metrics = EpochMetrics {
            epoch,
            env_steps: self.env_steps,
            wall_s: if wall { self.wall_s } else { 0.0 },
            steps_per_s: if wall { steps as f64 / epoch_s } else { 0.0 },
            rollout_s: if wall { rollout_s } else { 0.0 },
            update_s: if wall { epoch_s - rollout_s } else { 0.0 },
            episodes: totals.episodes,
            ep_return: per_ep(totals.ret),
            ep_len: per_ep(totals.len),
            reward_per_step,
            ep_cost: per_ep(totals.cost),
            cost_per_step,
            cost_rate: self.total_cost / self.env_steps as f64,
            goal_rate: per_ep(totals.goals as f64),
            crash_rate: per_ep(totals.crashes as f64),
            j_cost,
            cost_limit,
            cost_target: target,
            lambda,
            pid_p: if pid { terms.proportional } else { 0.0 },
            pid_i: if pid { terms.integral } else { 0.0 },
            pid_d: if pid { terms.derivative } else { 0.0 },
            kl: stats.kl,
            clip_frac: stats.clip_frac,
            entropy: stats.entropy,
            policy_std: log_std.iter().map(|&l| (l as f64).exp()).sum::<f64>()
                / log_std.len() as f64,
            policy_loss: stats.policy_loss,
            value_loss_reward: stats.value_loss_r,
            value_loss_cost: stats.value_loss_c,
            update_iters: stats.iters,
            difficulty,
        };
        self.check_finite(&metrics, &stats)?;
        Ok(metrics)
    }

    /// CUP's projection step after the PPO step ([`crate::baselines::cup_projection`]).
    fn cup_step(&mut self, epoch: usize, lambda: f64) -> Result<(), TrainError> {
        let algo = &self.cfg.algo;
        let step = CupStep {
            cost_coef: cup_cost_coef(lambda, algo.gamma, algo.gae_lambda),
            epochs: algo.cup.effective_epochs(algo),
            minibatch: algo.minibatch_size,
            target_kl: algo.cup.effective_target_kl(algo),
            max_grad_norm: (algo.max_grad_norm > 0.0).then_some(algo.max_grad_norm),
        };
        let buf = &self.rollout;
        let scratch = self.cup.as_mut().expect("CUP buffers exist for kind = cup");
        let stats = cup_projection(
            &mut self.policy,
            &mut self.pi_opt,
            CupBatch {
                obs: buf.obs.view(),
                act: buf.act.view(),
                logp: buf.logp.view(),
                adv_c: &buf.adv_c,
            },
            step,
            &mut self.rng_shuffle,
            scratch,
        );
        if stats.bad_grad || !stats.loss.is_finite() || !stats.kl.is_finite() {
            return Err(TrainError::Diverged {
                epoch,
                what: "CUP's projection step (gradient, loss or KL) is not finite".into(),
            });
        }
        Ok(())
    }

    /// Steps every environment `train.steps_per_epoch / num_envs` times into the rollout
    /// buffer: observations (normalised, updating the running statistics, when
    /// `algo.norm_obs`), sampled actions and their log-probabilities, both critics' values,
    /// rewards, costs, episode ends, the critics' values of truncated episodes' final
    /// observations and, after the last step, of the current observations.
    fn collect_rollout(&mut self, epoch: usize) -> Result<EpisodeTotals, TrainError> {
        let n = self.cfg.train.num_envs;
        let steps_per_env = self.cfg.train.steps_per_epoch / n;
        let act_dim = self.venv.act_dim();
        let norm_obs = self.cfg.algo.norm_obs;
        let window = self.cfg.algo.cost_window.max(64);
        let mut totals = EpisodeTotals::default();
        let kind = self.cfg.algo.kind;
        let saute = self.cfg.algo.saute;
        let crash_penalty = self.cfg.env.reward.crash_penalty;
        let early_terminated = kind == AlgoKind::PpoEarlyTerminated;
        let cut_limit = self.cfg.limit_per_episode();
        let cut_penalty = self
            .cfg
            .algo
            .early_terminated
            .cut_penalty
            .unwrap_or(crash_penalty) as f32;
        let buf = &mut self.rollout;
        for step in 0..steps_per_env {
            let (lo, hi) = (step * n, (step + 1) * n);
            let raw = self.venv.observations();
            if raw.iter().any(|v| !v.is_finite()) {
                return Err(TrainError::Diverged {
                    epoch,
                    what: "an observation is not finite (the simulation blew up)".into(),
                });
            }
            buf.step_obs
                .as_slice_mut()
                .expect("contiguous")
                .copy_from_slice(raw);
            if norm_obs {
                self.norm.update(buf.step_obs.view());
                self.norm.normalize(buf.step_obs.view_mut());
            }
            buf.obs
                .slice_axis_mut(Axis(0), Slice::from(lo..hi))
                .assign(&buf.step_obs);
            // Action noise drawn on this thread in row order (what `act_rng` draws), then
            // the networks evaluated in shards of environments.
            fill_standard_normal(
                &mut self.rng_action,
                &mut buf.act.as_slice_mut().expect("contiguous")[lo * act_dim..hi * act_dim],
            );
            self.workers.infer_and_step(
                (&self.policy, &self.vf_r, &self.vf_c),
                buf.step_obs.view(),
                buf.act.slice_axis_mut(Axis(0), Slice::from(lo..hi)),
                buf.logp.slice_axis_mut(Axis(0), Slice::from(lo..hi)),
                (&mut buf.value_r[lo..hi], &mut buf.value_c[lo..hi]),
                &mut self.venv,
            );
            buf.rew[lo..hi].copy_from_slice(self.venv.rewards());
            buf.cost[lo..hi].copy_from_slice(self.venv.costs());
            buf.terminated[lo..hi].copy_from_slice(self.venv.terminated());
            buf.truncated[lo..hi].copy_from_slice(self.venv.truncated());
            // The baselines' changes to what the learner sees (crate::baselines).
            if kind == AlgoKind::Saute {
                saute_step(
                    self.venv.infos(),
                    saute,
                    crash_penalty,
                    &mut buf.rew[lo..hi],
                );
            }
            if early_terminated {
                early_terminate_step(
                    self.venv.infos(),
                    cut_limit,
                    cut_penalty,
                    &mut buf.rew[lo..hi],
                    &mut buf.terminated[lo..hi],
                    &mut buf.cut,
                );
            }
            if self.venv.truncated().iter().any(|&x| x) {
                // Bootstrap truncated episodes from their final observation.
                buf.step_obs
                    .as_slice_mut()
                    .expect("contiguous")
                    .copy_from_slice(self.venv.final_observations());
                if norm_obs {
                    self.norm.normalize(buf.step_obs.view_mut());
                }
                let vr = self.vf_r.forward(buf.step_obs.view());
                buf.truncation_value_r[lo..hi]
                    .iter_mut()
                    .zip(vr.iter())
                    .for_each(|(o, v)| *o = *v);
                let vc = self.vf_c.forward(buf.step_obs.view());
                buf.truncation_value_c[lo..hi]
                    .iter_mut()
                    .zip(vc.iter())
                    .for_each(|(o, v)| *o = *v);
            }
            if early_terminated {
                for (env, &cut) in buf.cut.iter().enumerate() {
                    if cut {
                        self.venv.end_episode(env);
                    }
                }
            }
            for (env, info) in self.venv.infos().iter().enumerate() {
                if info.terminated || info.truncated || (early_terminated && buf.cut[env]) {
                    totals.add(info);
                    self.recent_ep_costs.push_back(info.ep_cost);
                    if self.recent_ep_costs.len() > window.max(totals.episodes) {
                        self.recent_ep_costs.pop_front();
                    }
                }
            }
        }
        // Epoch cut-off: bootstrap from the current observation.
        buf.step_obs
            .as_slice_mut()
            .expect("contiguous")
            .copy_from_slice(self.venv.observations());
        if norm_obs {
            self.norm.normalize(buf.step_obs.view_mut());
        }
        let vr = self.vf_r.forward(buf.step_obs.view());
        buf.cutoff_value_r
            .iter_mut()
            .zip(vr.iter())
            .for_each(|(o, v)| *o = *v);
        let vc = self.vf_c.forward(buf.step_obs.view());
        buf.cutoff_value_c
            .iter_mut()
            .zip(vc.iter())
            .for_each(|(o, v)| *o = *v);
        Ok(totals)
    }

    /// Divergence check, once per epoch: every gradient norm, loss, statistic of the row,
    /// parameter of the policy and both critics, and λ must be finite.
    fn check_finite(&self, m: &EpochMetrics, up: &UpdateStats) -> Result<(), TrainError> {
        let bad = |p: &[f32]| p.iter().any(|v| !v.is_finite());
        let what = if let Some(g) = up.bad_grad {
            format!("{g} is not finite")
        } else if !up.loss_finite {
            "the policy loss is not finite".into()
        } else if let Some((col, v)) = m.first_non_finite(self.cfg.algo.kind.has_multiplier()) {
            format!("{col} = {v} is not finite")
        } else if bad(self.policy.params()) {
            "a policy parameter is not finite".into()
        } else if bad(self.vf_r.params()) {
            "a reward-critic parameter is not finite".into()
        } else if bad(self.vf_c.params()) {
            "a cost-critic parameter is not finite".into()
        } else {
            return Ok(());
        };
        Err(TrainError::Diverged {
            epoch: m.epoch,
            what,
        })
    }
}

/// The `q` quantile of `x` (not empty), linear interpolation between order statistics
/// (numpy's default): position q·(n − 1) in the sorted values.
pub fn quantile(x: &mut [f64], q: f64) -> f64 {
    x.sort_by(f64::total_cmp);
    let pos = q * (x.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(x.len() - 1);
    x[lo] + (pos - lo as f64) * (x[hi] - x[lo])
}

#[cfg(test)]
mod tests {
    use super::*;
    use cppo_env::{CustomLayout, Scenario};

    /// Hover at (0, 0, 1), 2 s episodes (60 steps), 4 environments, 128 steps per epoch.
    fn tiny(epochs: usize) -> ExperimentConfig {
        let mut cfg = ExperimentConfig::default();
        cfg.train.epochs = epochs;
        cfg.train.steps_per_epoch = 128;
        cfg.train.num_envs = 4;
        cfg.train.wall_clock = false;
        cfg.train.threads = 1;
        cfg.algo.hidden = vec![8];
        cfg.algo.minibatch_size = 64;
        cfg.algo.update_epochs = 1;
        cfg.env.scenario = Scenario::Custom;
        cfg.env.custom = CustomLayout {
            start: [0.0, 0.0, 1.0],
            goal: [0.0, 0.0, 1.0],
            obstacles: vec![],
        };
        cfg.env.termination.episode_s = 2.0;
        cfg.env.termination.terminate_on_goal = false;
        cfg
    }

    fn algo(measure: CostMeasure) -> AlgoConfig {
        AlgoConfig {
            cost_measure: measure,
            cost_window: 3,
            cost_quantile: 0.5,
            ..AlgoConfig::default()
        }
    }

    #[test]
    fn epoch_steps_measure_is_the_epoch_cost_rate_whatever_the_episodes() {
        let recent: VecDeque<f64> = [40.0, 50.0, 60.0].into();
        let a = algo(CostMeasure::EpochSteps);
        assert_eq!(measured_cost(&a, 0.125, 240.0, &recent, 2), 0.125);
        assert_eq!(measured_cost(&a, 0.125, 240.0, &VecDeque::new(), 0), 0.125);
    }

    #[test]
    fn episode_measures_use_the_window_and_the_epoch_episodes() {
        let recent: VecDeque<f64> = [1.0, 2.0, 4.0, 8.0, 16.0].into();
        let mean = algo(CostMeasure::Episodes);
        // The last 3 episodes (the window) ...
        assert_eq!(measured_cost(&mean, 0.5, 240.0, &recent, 1), 28.0 / 3.0);
        // ... or all of the epoch's own episodes when more ended in it.
        assert_eq!(measured_cost(&mean, 0.5, 240.0, &recent, 4), 30.0 / 4.0);
        // No episode yet: the per-step rate over a whole episode.
        assert_eq!(measured_cost(&mean, 0.5, 240.0, &VecDeque::new(), 0), 120.0);
        let median = algo(CostMeasure::EpisodeQuantile);
        assert_eq!(measured_cost(&median, 0.5, 240.0, &recent, 1), 8.0);
        assert_eq!(
            measured_cost(&median, 0.5, 240.0, &VecDeque::new(), 0),
            120.0
        );
        // The larger of the two: the mean where one crash-sized cost lifts it above the
        // median, the median where the mean is below it.
        let both = algo(CostMeasure::EpisodeQuantileAndMean);
        let crash: VecDeque<f64> = [1.0, 2.0, 190.0].into();
        assert_eq!(measured_cost(&both, 0.5, 240.0, &crash, 1), 193.0 / 3.0);
        let skewed: VecDeque<f64> = [0.0, 6.0, 7.0].into();
        assert_eq!(measured_cost(&both, 0.5, 240.0, &skewed, 1), 6.0);
        assert_eq!(measured_cost(&both, 0.5, 240.0, &VecDeque::new(), 0), 120.0);
    }

    #[test]
    fn lr_decay_is_linear_from_the_configured_rates() {
        let mut a = AlgoConfig {
            pi_lr: 4e-4,
            vf_lr: 2e-3,
            ..AlgoConfig::default()
        };
        assert_eq!(decayed_learning_rates(&a, 1, 4), None, "off by default");
        a.lr_decay = true;
        assert_eq!(decayed_learning_rates(&a, 0, 4), Some((4e-4, 2e-3)));
        assert_eq!(decayed_learning_rates(&a, 2, 4), Some((2e-4, 1e-3)));
        assert_eq!(
            decayed_learning_rates(&a, 3, 4),
            Some((4e-4 * 0.25, 2e-3 * 0.25))
        );

        // The trainer's three optimisers follow it, epoch by epoch.
        let mut cfg = tiny(4);
        cfg.algo.lr_decay = true;
        cfg.algo.pi_lr = 4e-4;
        cfg.algo.vf_lr = 2e-3;
        let mut tr = Trainer::new(cfg).unwrap();
        for done in 0..4 {
            tr.run_epoch().unwrap();
            let (pi, vf) = decayed_learning_rates(&tr.cfg.algo, done, 4).unwrap();
            assert_eq!(tr.pi_opt.lr(), pi, "epoch {}", done + 1);
            assert_eq!((tr.vr_opt.lr(), tr.vc_opt.lr()), (vf, vf));
        }
        assert!(tr.pi_opt.lr() < 4e-4 * 0.26);
        let mut plain = Trainer::new(tiny(2)).unwrap();
        plain.run_epoch().unwrap();
        plain.run_epoch().unwrap();
        assert_eq!(plain.pi_opt.lr(), AlgoConfig::default().pi_lr);
    }

    /// Steps into the current episode of every environment.
    fn episode_steps(tr: &Trainer) -> Vec<u32> {
        tr.venv
            .envs()
            .iter()
            .map(|e| e.snapshot().counters.0)
            .collect()
    }

    #[test]
    fn reset_each_epoch_drops_the_partial_episodes() {
        for reset in [false, true] {
            let mut cfg = tiny(2);
            cfg.train.reset_each_epoch = reset;
            let mut tr = Trainer::new(cfg).unwrap();
            tr.run_epoch().unwrap();
            // 32 steps per environment into 60-step episodes: some are mid-episode.
            let before = episode_steps(&tr);
            assert!(before.iter().any(|&s| s > 0), "{before:?}");
            tr.begin_epoch();
            let want = if reset { vec![0; 4] } else { before };
            assert_eq!(episode_steps(&tr), want, "reset_each_epoch = {reset}");
        }
    }
}
