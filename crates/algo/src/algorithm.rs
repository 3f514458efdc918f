//! The PPO / CPPO trainer: rollout, GAE, multiplier, clipped update, checkpoints.

use crate::advantage::combine_advantages;
use crate::baselines::{
    cup_cost_coef, cup_projection, early_terminate_step, saute_step, CupBatch, CupScratch, CupStep,
};
use crate::errors::TrainError;
use crate::gae::{compute_gae, GaeInputs};
use crate::hyperparams::{Act, AlgoKind, CostMeasure, ExperimentConfig, LambdaTiming};
use crate::kl_stop::KlStop;
use crate::lagrange::Multiplier;
use crate::metrics::EpochMetrics;
use crate::parallel::{Minibatch, Train, Workers};
use crate::timing::{EpochTiming, Stamp};
use cppo_env::{obs_layout, stream_rng, RngState, VecEnv, VecEnvSnapshot};
use cppo_nets::{
    approx_kl, fill_standard_normal, linear_decay, Activation, Adam, AdamState, GaussianPolicy,
    MlpSpec, ModelFile, RunningMeanStd, ValueNet,
};
use ndarray::{Array1, Array2, ArrayView2, Axis, Slice};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

/// Stream numbers of the run seed. Environments use streams `0..num_envs` (see
/// [`cppo_env::VecEnv`]); the trainer's own draws use streams far above them.
pub const STREAM_INIT: u64 = 1 << 40;
/// Stream of the policy's action noise.
pub const STREAM_ACTION: u64 = (1 << 40) + 1;
/// Stream of the minibatch shuffles.
pub const STREAM_SHUFFLE: u64 = (1 << 40) + 2;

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

/// Preallocated rollout and minibatch buffers (time-major: row `t·N + n`).
#[derive(Debug)]
struct Buffers {
    obs: Array2<f32>,
    act: Array2<f32>,
    logp: Array1<f32>,
    rew: Vec<f32>,
    cost: Vec<f32>,
    v_r: Vec<f32>,
    v_c: Vec<f32>,
    term: Vec<bool>,
    trunc: Vec<bool>,
    boot_r: Vec<f32>,
    boot_c: Vec<f32>,
    last_r: Vec<f32>,
    last_c: Vec<f32>,
    /// PPO-EarlyTerminated: which environments were cut on the current step.
    cut: Vec<bool>,
    adv_r: Vec<f32>,
    ret_r: Vec<f32>,
    adv_c: Vec<f32>,
    ret_c: Vec<f32>,
    adv: Array1<f32>,
    step_obs: Array2<f32>,
    perm: Vec<usize>,
    mb_obs: Array2<f32>,
    mb_act: Array2<f32>,
    mb_logp: Array1<f32>,
    mb_adv: Array1<f32>,
    mb_ret_r: Array1<f32>,
    mb_ret_c: Array1<f32>,
    ret_r_full: Array1<f32>,
    ret_c_full: Array1<f32>,
}

impl Buffers {
    fn new(steps: usize, n: usize, d: usize, a: usize, mb: usize) -> Self {
        let z = |len: usize| vec![0.0f32; len];
        Self {
            obs: Array2::zeros((steps, d)),
            act: Array2::zeros((steps, a)),
            logp: Array1::zeros(steps),
            rew: z(steps),
            cost: z(steps),
            v_r: z(steps),
            v_c: z(steps),
            term: vec![false; steps],
            trunc: vec![false; steps],
            boot_r: z(steps),
            boot_c: z(steps),
            last_r: z(n),
            last_c: z(n),
            cut: vec![false; n],
            adv_r: z(steps),
            ret_r: z(steps),
            adv_c: z(steps),
            ret_c: z(steps),
            adv: Array1::zeros(steps),
            step_obs: Array2::zeros((n, d)),
            perm: (0..steps).collect(),
            mb_obs: Array2::zeros((mb, d)),
            mb_act: Array2::zeros((mb, a)),
            mb_logp: Array1::zeros(mb),
            mb_adv: Array1::zeros(mb),
            mb_ret_r: Array1::zeros(mb),
            mb_ret_c: Array1::zeros(mb),
            ret_r_full: Array1::zeros(steps),
            ret_c_full: Array1::zeros(steps),
        }
    }
}

/// Episode statistics of one rollout.
#[derive(Debug, Default, Clone, Copy)]
struct EpisodeTotals {
    episodes: usize,
    ret: f64,
    len: f64,
    cost: f64,
    goals: usize,
    crashes: usize,
}

/// A PPO or CPPO training run. Build with [`Trainer::new`] or [`Trainer::from_checkpoint`],
/// call [`Trainer::run_epoch`] until [`Trainer::done`].
#[derive(Debug)]
pub struct Trainer {
    cfg: ExperimentConfig,
    config_toml: String,
    venv: VecEnv,
    policy: GaussianPolicy<f32>,
    vf_r: ValueNet<f32>,
    vf_c: ValueNet<f32>,
    pi_opt: Adam<f32>,
    vr_opt: Adam<f32>,
    vc_opt: Adam<f32>,
    norm: RunningMeanStd,
    multiplier: Multiplier,
    rng_action: ChaCha8Rng,
    rng_shuffle: ChaCha8Rng,
    epoch: usize,
    env_steps: u64,
    total_cost: f64,
    recent_ep_costs: VecDeque<f64>,
    wall_s: f64,
    buf: Buffers,
    obs_layout: Vec<String>,
    workers: Workers,
    timing: EpochTiming,
    /// CUP's projection buffers (`algo.kind = "cup"` only).
    cup: Option<CupScratch>,
}

fn hidden_act(a: Act) -> Activation {
    match a {
        Act::Tanh => Activation::Tanh,
        Act::Relu => Activation::Relu,
    }
}

fn rows(a: &Array2<f32>, lo: usize, hi: usize) -> ArrayView2<'_, f32> {
    a.slice_axis(Axis(0), Slice::from(lo..hi))
}

impl Trainer {
    /// A fresh run of a validated experiment.
    pub fn new(cfg: ExperimentConfig) -> Result<Self, TrainError> {
        cfg.validate()?;
        // The stored experiment leaves out the thread count: it changes no number, and a
        // checkpoint must not depend on it.
        let mut stored = cfg.clone();
        stored.train.threads = 0;
        let config_toml =
            toml::to_string(&stored).map_err(|e| TrainError::Config(e.to_string()))?;
        let t = &cfg.train;
        let a = &cfg.algo;
        // The task as the policy sees it (Saute observes its budget).
        let task_env = cfg.task_env();
        let venv = VecEnv::new(&task_env, t.num_envs, cfg.seed)?;
        let d = venv.obs_dim();
        let act_dim = venv.act_dim();
        let mut init = stream_rng(cfg.seed, STREAM_INIT);
        let mut sizes = vec![d];
        sizes.extend(&a.hidden);
        sizes.push(act_dim);
        let spec = MlpSpec::new(sizes, hidden_act(a.activation), Activation::Identity);
        let policy = GaussianPolicy::new(spec, a.log_std_init, &mut init)?;
        let vf_r = ValueNet::new(d, &a.hidden, hidden_act(a.activation), &mut init)?;
        let vf_c = ValueNet::new(d, &a.hidden, hidden_act(a.activation), &mut init)?;
        let pi_opt = Adam::new(policy.num_params(), a.pi_lr, a.adam_eps);
        let vr_opt = Adam::new(vf_r.num_params(), a.vf_lr, a.adam_eps);
        let vc_opt = Adam::new(vf_c.num_params(), a.vf_lr, a.adam_eps);
        let norm = RunningMeanStd::new(d).with_clip(a.obs_clip);
        let multiplier = Multiplier::try_new(a.lagrange.clone())?;
        let threads = match t.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let workers = Workers::new(threads, &policy, &vf_r, &vf_c, a.minibatch_size, t.num_envs)
            .map_err(TrainError::Config)?;
        let mut tr = Self {
            timing: EpochTiming::default(),
            workers,
            obs_layout: obs_layout(&task_env),
            cup: (a.kind == AlgoKind::Cup)
                .then(|| CupScratch::new(t.steps_per_epoch, d, act_dim, a.minibatch_size)),
            buf: Buffers::new(t.steps_per_epoch, t.num_envs, d, act_dim, a.minibatch_size),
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
        tr.venv.reset();
        tr.reserve();
        Ok(tr)
    }

    fn reserve(&mut self) {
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
        let a = &self.cfg.algo;
        let steps = self.cfg.train.steps_per_epoch as f64;
        let critics = if a.kind == AlgoKind::Cppo { 2.0 } else { 1.0 }
            * self.vf_r.spec().train_flop_per_row() as f64;
        let policy = self.policy.spec().train_flop_per_row() as f64;
        let epochs = a.update_epochs as f64;
        if a.critic_full_batch_steps > 0 {
            steps * (epochs * policy + a.critic_full_batch_steps as f64 * critics)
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

    /// Runs one epoch: rollout, multiplier update, policy and critic updates.
    pub fn run_epoch(&mut self) -> Result<EpochMetrics, TrainError> {
        let stamp_start = Stamp::now();
        let started = Instant::now();
        let epoch = self.epoch + 1;
        let a = self.cfg.algo.clone();
        if a.lr_decay {
            let progress = self.epoch as f64 / self.cfg.train.epochs as f64;
            self.pi_opt.set_lr(linear_decay(a.pi_lr, 0.0, progress));
            self.vr_opt.set_lr(linear_decay(a.vf_lr, 0.0, progress));
            self.vc_opt.set_lr(linear_decay(a.vf_lr, 0.0, progress));
        }
        if self.cfg.train.reset_each_epoch {
            self.venv.reset();
        }
        let totals = self.rollout(epoch)?;
        let stamp_rolled = Stamp::now();
        let rollout_s = started.elapsed().as_secs_f64();
        let steps = self.cfg.train.steps_per_epoch;
        let reward_per_step = self.buf.rew.iter().map(|&r| r as f64).sum::<f64>() / steps as f64;
        let epoch_cost: f64 = self.buf.cost.iter().map(|&c| c as f64).sum();
        let cost_per_step = epoch_cost / steps as f64;
        self.total_cost += epoch_cost;
        self.env_steps += steps as u64;

        // J: the measured cost the multiplier compares with the limit.
        let horizon = self.cfg.env.horizon_steps() as f64;
        let window = a.cost_window.max(totals.episodes);
        let n = self.recent_ep_costs.len().min(window);
        let recent = || self.recent_ep_costs.iter().rev().take(n).copied();
        let j = match a.cost_measure {
            CostMeasure::EpochSteps => cost_per_step,
            // No episode has finished yet: the per-step rate over a full episode.
            CostMeasure::Episodes | CostMeasure::EpisodeQuantile if n == 0 => {
                cost_per_step * horizon
            }
            CostMeasure::Episodes => recent().sum::<f64>() / n as f64,
            CostMeasure::EpisodeQuantile => {
                let mut costs: Vec<f64> = recent().collect();
                quantile(&mut costs, a.cost_quantile)
            }
        };
        let d = self.cfg.limit_for_multiplier();
        let target = d * (1.0 - a.cost_margin);
        let multiplier_active = self.cfg.uses_multiplier();
        if multiplier_active && a.lambda_timing == LambdaTiming::Before {
            self.multiplier.try_update(j, target)?;
        }
        let lambda = self.lambda();
        let terms = self.multiplier.terms();

        self.advantages(lambda);
        let stamp_update = Stamp::now();
        let up = self.update();
        let stamp_updated = Stamp::now();
        if a.kind == AlgoKind::Cup {
            self.cup_step(epoch, lambda)?;
        }
        if multiplier_active && a.lambda_timing == LambdaTiming::After {
            self.multiplier.try_update(j, target)?;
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
        let pid =
            matches!(a.lagrange.rule, crate::lagrange::UpdateRule::Pid) && a.kind.has_multiplier();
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
            j_cost: j,
            cost_limit: d,
            cost_target: target,
            lambda,
            pid_p: if pid { terms.proportional } else { 0.0 },
            pid_i: if pid { terms.integral } else { 0.0 },
            pid_d: if pid { terms.derivative } else { 0.0 },
            kl: up.kl,
            clip_frac: up.clip_frac,
            entropy: up.entropy,
            policy_std: log_std.iter().map(|&l| (l as f64).exp()).sum::<f64>()
                / log_std.len() as f64,
            policy_loss: up.policy_loss,
            value_loss_reward: up.value_loss_r,
            value_loss_cost: up.value_loss_c,
            update_iters: up.iters,
        };
        self.check_finite(&metrics, &up)?;
        Ok(metrics)
    }

    /// CUP's projection step after the PPO step ([`crate::baselines::cup_projection`]).
    fn cup_step(&mut self, epoch: usize, lambda: f64) -> Result<(), TrainError> {
        let a = &self.cfg.algo;
        let step = CupStep {
            cost_coef: cup_cost_coef(lambda, a.gamma, a.gae_lambda),
            epochs: a.cup.effective_epochs(a),
            minibatch: a.minibatch_size,
            target_kl: a.cup.effective_target_kl(a),
            max_grad_norm: (a.max_grad_norm > 0.0).then_some(a.max_grad_norm),
        };
        let b = &self.buf;
        let scratch = self.cup.as_mut().expect("CUP buffers exist for kind = cup");
        let st = cup_projection(
            &mut self.policy,
            &mut self.pi_opt,
            CupBatch {
                obs: b.obs.view(),
                act: b.act.view(),
                logp: b.logp.view(),
                adv_c: &b.adv_c,
            },
            step,
            &mut self.rng_shuffle,
            scratch,
        );
        if st.bad_grad || !st.loss.is_finite() || !st.kl.is_finite() {
            return Err(TrainError::Diverged {
                epoch,
                what: "CUP's projection step (gradient, loss or KL) is not finite".into(),
            });
        }
        Ok(())
    }

    fn rollout(&mut self, epoch: usize) -> Result<EpisodeTotals, TrainError> {
        let n = self.cfg.train.num_envs;
        let t_steps = self.cfg.train.steps_per_epoch / n;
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
        let b = &mut self.buf;
        for t in 0..t_steps {
            let (lo, hi) = (t * n, (t + 1) * n);
            let raw = self.venv.observations();
            if raw.iter().any(|v| !v.is_finite()) {
                return Err(TrainError::Diverged {
                    epoch,
                    what: "an observation is not finite (the simulation blew up)".into(),
                });
            }
            b.step_obs
                .as_slice_mut()
                .expect("contiguous")
                .copy_from_slice(raw);
            if norm_obs {
                self.norm.update(b.step_obs.view());
                self.norm.normalize(b.step_obs.view_mut());
            }
            b.obs
                .slice_axis_mut(Axis(0), Slice::from(lo..hi))
                .assign(&b.step_obs);
            // Action noise drawn on this thread in row order (what `act_rng` draws), then
            // the networks evaluated in shards of environments.
            fill_standard_normal(
                &mut self.rng_action,
                &mut b.act.as_slice_mut().expect("contiguous")[lo * act_dim..hi * act_dim],
            );
            self.workers.infer(
                &self.policy,
                &self.vf_r,
                &self.vf_c,
                b.step_obs.view(),
                b.act.slice_axis_mut(Axis(0), Slice::from(lo..hi)),
                b.logp.slice_axis_mut(Axis(0), Slice::from(lo..hi)),
                &mut b.v_r[lo..hi],
                &mut b.v_c[lo..hi],
            );
            let acts = &b.act.as_slice().expect("contiguous")[lo * act_dim..hi * act_dim];
            self.venv.step(acts);
            b.rew[lo..hi].copy_from_slice(self.venv.rewards());
            b.cost[lo..hi].copy_from_slice(self.venv.costs());
            b.term[lo..hi].copy_from_slice(self.venv.terminated());
            b.trunc[lo..hi].copy_from_slice(self.venv.truncated());
            // The baselines' changes to what the learner sees (crate::baselines).
            if kind == AlgoKind::Saute {
                saute_step(self.venv.infos(), saute, crash_penalty, &mut b.rew[lo..hi]);
            }
            if early_terminated {
                early_terminate_step(
                    self.venv.infos(),
                    cut_limit,
                    cut_penalty,
                    &mut b.rew[lo..hi],
                    &mut b.term[lo..hi],
                    &mut b.cut,
                );
            }
            if self.venv.truncated().iter().any(|&x| x) {
                // Bootstrap truncated episodes from their final observation.
                b.step_obs
                    .as_slice_mut()
                    .expect("contiguous")
                    .copy_from_slice(self.venv.final_observations());
                if norm_obs {
                    self.norm.normalize(b.step_obs.view_mut());
                }
                let vr = self.vf_r.forward(b.step_obs.view());
                for (k, v) in vr.iter().enumerate() {
                    b.boot_r[lo + k] = *v;
                }
                let vc = self.vf_c.forward(b.step_obs.view());
                for (k, v) in vc.iter().enumerate() {
                    b.boot_c[lo + k] = *v;
                }
            }
            if early_terminated {
                for (k, &cut) in b.cut.iter().enumerate() {
                    if cut {
                        self.venv.end_episode(k);
                    }
                }
            }
            for (k, info) in self.venv.infos().iter().enumerate() {
                if info.terminated || info.truncated || (early_terminated && b.cut[k]) {
                    totals.episodes += 1;
                    totals.ret += info.ep_return;
                    totals.len += info.ep_len as f64;
                    totals.cost += info.ep_cost;
                    totals.goals += usize::from(info.ep_goal);
                    totals.crashes += usize::from(info.crash.is_some());
                    self.recent_ep_costs.push_back(info.ep_cost);
                    if self.recent_ep_costs.len() > window.max(totals.episodes) {
                        self.recent_ep_costs.pop_front();
                    }
                }
            }
        }
        // Epoch cut-off: bootstrap from the current observation.
        b.step_obs
            .as_slice_mut()
            .expect("contiguous")
            .copy_from_slice(self.venv.observations());
        if norm_obs {
            self.norm.normalize(b.step_obs.view_mut());
        }
        let vr = self.vf_r.forward(b.step_obs.view());
        for (k, v) in vr.iter().enumerate() {
            b.last_r[k] = *v;
        }
        let vc = self.vf_c.forward(b.step_obs.view());
        for (k, v) in vc.iter().enumerate() {
            b.last_c[k] = *v;
        }
        Ok(totals)
    }

    fn advantages(&mut self, lambda: f64) {
        let a = &self.cfg.algo;
        let n = self.cfg.train.num_envs;
        let b = &mut self.buf;
        // Without truncation bootstrap, the time limit counts as termination (the report).
        if !a.bootstrap_truncation {
            for i in 0..b.term.len() {
                b.term[i] = b.term[i] || b.trunc[i];
                b.trunc[i] = false;
            }
        }
        compute_gae(
            &GaeInputs {
                n_envs: n,
                rewards: &b.rew,
                values: &b.v_r,
                terminated: &b.term,
                truncated: &b.trunc,
                bootstrap_values: &b.boot_r,
                last_values: &b.last_r,
            },
            a.gamma as f32,
            a.gae_lambda as f32,
            &mut b.adv_r,
            &mut b.ret_r,
        );
        compute_gae(
            &GaeInputs {
                n_envs: n,
                rewards: &b.cost,
                values: &b.v_c,
                terminated: &b.term,
                truncated: &b.trunc,
                bootstrap_values: &b.boot_c,
                last_values: &b.last_c,
            },
            a.cost_gamma as f32,
            a.cost_gae_lambda as f32,
            &mut b.adv_c,
            &mut b.ret_c,
        );
        combine_advantages(
            a.kind,
            a.adv_combination,
            lambda,
            a.norm_adv,
            &mut b.adv_r,
            &mut b.adv_c,
            b.adv.as_slice_mut().expect("contiguous"),
        );
        b.ret_r_full
            .as_slice_mut()
            .expect("contiguous")
            .copy_from_slice(&b.ret_r);
        b.ret_c_full
            .as_slice_mut()
            .expect("contiguous")
            .copy_from_slice(&b.ret_c);
    }

    fn update(&mut self) -> UpdateStats {
        let a = &self.cfg.algo;
        let total = self.cfg.train.steps_per_epoch;
        let mb = a.minibatch_size;
        let clip = a.clip as f32;
        let ent = a.ent_coef as f32;
        let max_norm = (a.max_grad_norm > 0.0).then_some(a.max_grad_norm);
        let train_cost = a.kind.has_multiplier();
        let critics_in_loop = a.critic_full_batch_steps == 0;
        let mut st = UpdateStats::default();
        let mut vr_n = 0usize;
        let mut vc_n = 0usize;
        let mut policy_stopped = false;
        let kl_stop = KlStop {
            check: a.kl_check,
            target_kl: a.target_kl,
        };
        let b = &mut self.buf;
        // The permutation starts from the identity every epoch, so that the order depends only
        // on the shuffle stream (and a resumed run shuffles like an uninterrupted one).
        for (i, p) in b.perm.iter_mut().enumerate() {
            *p = i;
        }
        'epochs: for _ in 0..a.update_epochs {
            // Fisher–Yates with the shuffle stream.
            for i in (1..total).rev() {
                let j = self.rng_shuffle.random_range(0..=i);
                b.perm.swap(i, j);
            }
            let mut start = 0;
            while start < total {
                let end = (start + mb).min(total);
                let m = end - start;
                for (r, &idx) in b.perm[start..end].iter().enumerate() {
                    b.mb_obs.row_mut(r).assign(&b.obs.row(idx));
                    b.mb_act.row_mut(r).assign(&b.act.row(idx));
                    b.mb_logp[r] = b.logp[idx];
                    b.mb_adv[r] = b.adv[idx];
                    b.mb_ret_r[r] = b.ret_r_full[idx];
                    b.mb_ret_c[r] = b.ret_c_full[idx];
                }
                let mbv = Minibatch {
                    obs: rows(&b.mb_obs, 0, m),
                    act: rows(&b.mb_act, 0, m),
                    logp: b.mb_logp.slice_axis(Axis(0), Slice::from(0..m)),
                    adv: b.mb_adv.slice_axis(Axis(0), Slice::from(0..m)),
                    ret_r: b.mb_ret_r.slice_axis(Axis(0), Slice::from(0..m)),
                    ret_c: b.mb_ret_c.slice_axis(Axis(0), Slice::from(0..m)),
                };
                let train = Train {
                    policy: !policy_stopped,
                    reward: critics_in_loop,
                    cost: critics_in_loop && train_cost,
                };
                let losses = self.workers.minibatch(
                    &mut self.policy,
                    &mut self.vf_r,
                    &mut self.vf_c,
                    mbv,
                    train,
                    clip,
                    ent,
                );
                if let Some(s) = losses.ppo {
                    if kl_stop.skip_step(s.approx_kl) {
                        policy_stopped = true;
                    } else {
                        let norm = self.pi_opt.step_model_clipped(&mut self.policy, max_norm);
                        st.note_grad_norm(norm, "the policy gradient norm");
                        st.iters += 1;
                        st.kl += s.approx_kl;
                        st.clip_frac += s.clip_frac;
                        st.entropy += s.entropy;
                        st.policy_loss += s.policy_loss;
                        st.loss_finite &= s.loss.is_finite();
                        policy_stopped = kl_stop.stop_after_step(s.approx_kl);
                    }
                }
                if let Some(l) = losses.mse_r {
                    st.value_loss_r += l;
                    let norm = self.vr_opt.step_model_clipped(&mut self.vf_r, max_norm);
                    st.note_grad_norm(norm, "the reward-critic gradient norm");
                    vr_n += 1;
                }
                if let Some(l) = losses.mse_c {
                    st.value_loss_c += l;
                    let norm = self.vc_opt.step_model_clipped(&mut self.vf_c, max_norm);
                    st.note_grad_norm(norm, "the cost-critic gradient norm");
                    vc_n += 1;
                }
                if policy_stopped && !(critics_in_loop && a.critic_ignores_kl_stop) {
                    break 'epochs;
                }
                start = end;
            }
            if !policy_stopped && kl_stop.checks_passes() {
                // The whole batch's KL after this pass, in minibatch-sized chunks.
                let mut kl_sum = 0.0;
                let mut lo = 0;
                while lo < total {
                    let hi = (lo + mb).min(total);
                    let m = hi - lo;
                    self.policy.log_prob(
                        rows(&b.obs, lo, hi),
                        rows(&b.act, lo, hi),
                        b.mb_logp.slice_axis_mut(Axis(0), Slice::from(0..m)),
                    );
                    kl_sum += m as f64
                        * approx_kl(
                            b.logp.slice_axis(Axis(0), Slice::from(lo..hi)),
                            b.mb_logp.slice_axis(Axis(0), Slice::from(0..m)),
                        );
                    lo = hi;
                }
                st.batch_kl = kl_sum / total as f64;
                if kl_stop.stop_after_pass(st.batch_kl) {
                    policy_stopped = true;
                    if !(critics_in_loop && a.critic_ignores_kl_stop) {
                        break;
                    }
                }
            }
        }
        if !critics_in_loop {
            for _ in 0..a.critic_full_batch_steps {
                self.vf_r.zero_grad();
                st.value_loss_r +=
                    self.vf_r
                        .value_loss_and_grad(b.obs.view(), b.ret_r_full.view(), 1.0);
                let norm = self.vr_opt.step_model_clipped(&mut self.vf_r, max_norm);
                st.note_grad_norm(norm, "the reward-critic gradient norm");
                vr_n += 1;
                if train_cost {
                    self.vf_c.zero_grad();
                    st.value_loss_c +=
                        self.vf_c
                            .value_loss_and_grad(b.obs.view(), b.ret_c_full.view(), 1.0);
                    let norm = self.vc_opt.step_model_clipped(&mut self.vf_c, max_norm);
                    st.note_grad_norm(norm, "the cost-critic gradient norm");
                    vc_n += 1;
                }
            }
        }
        let k = st.iters.max(1) as f64;
        st.kl /= k;
        st.clip_frac /= k;
        st.entropy /= k;
        st.policy_loss /= k;
        st.value_loss_r /= vr_n.max(1) as f64;
        st.value_loss_c = if vc_n > 0 {
            st.value_loss_c / vc_n as f64
        } else {
            f64::NAN
        };
        st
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
        let mut same = stored.clone();
        same.train.epochs = cfg.train.epochs;
        same.train.checkpoint_every = cfg.train.checkpoint_every;
        same.train.wall_clock = cfg.train.wall_clock;
        same.train.threads = cfg.train.threads;
        if same != cfg {
            return Err(TrainError::Checkpoint(
                "the experiment differs from the one stored in the checkpoint (only train.epochs, \
                 train.checkpoint_every and train.wall_clock may change on resume)"
                    .into(),
            ));
        }
        let steps = cfg.train.steps_per_epoch as u64;
        if state.epoch > (1 << 32) || state.env_steps != state.epoch as u64 * steps {
            return Err(TrainError::Checkpoint(format!(
                "epoch {} and env_steps {} do not fit {} steps per epoch",
                state.epoch, state.env_steps, steps
            )));
        }
        // λ is updated at most once per epoch.
        if state.multiplier.updates() > state.epoch as u64 {
            return Err(TrainError::Checkpoint(format!(
                "the multiplier claims {} updates after {} epochs",
                state.multiplier.updates(),
                state.epoch
            )));
        }
        if state.multiplier.config() != &cfg.algo.lagrange {
            return Err(TrainError::Checkpoint(
                "the multiplier state was made with other [algo.lagrange] settings than the \
                 stored experiment"
                    .into(),
            ));
        }
        if !(state.total_cost.is_finite() && state.total_cost >= 0.0 && state.wall_s.is_finite())
            || state.recent_ep_costs.iter().any(|c| !c.is_finite())
        {
            return Err(TrainError::Checkpoint(
                "non-finite totals in the trainer state".into(),
            ));
        }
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

/// Aggregates of one update.
#[derive(Debug, Clone, Copy)]
struct UpdateStats {
    iters: usize,
    kl: f64,
    clip_frac: f64,
    entropy: f64,
    policy_loss: f64,
    value_loss_r: f64,
    value_loss_c: f64,
    batch_kl: f64,
    loss_finite: bool,
    /// The first gradient whose norm was not finite (Adam skipped that step).
    bad_grad: Option<&'static str>,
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

/// The `q` quantile of `x` (not empty), linear interpolation between order statistics
/// (numpy's default): position q·(n − 1) in the sorted values.
pub fn quantile(x: &mut [f64], q: f64) -> f64 {
    x.sort_by(f64::total_cmp);
    let pos = q * (x.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(x.len() - 1);
    x[lo] + (pos - lo as f64) * (x[hi] - x[lo])
}
