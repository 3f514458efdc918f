//! `train.threads`: the rollout's network evaluations sharded over the environments and the
//! update data-parallel over each minibatch, with results that do not depend on the thread
//! count.
//!
//! How the numbers stay the same: work is cut into *fixed* pieces — [`UPDATE_CHUNK_ROWS`] rows
//! of a minibatch, [`ROLLOUT_CHUNK_ENVS`] environments of a rollout step — whatever the number
//! of threads. Each piece computes into its own workspace and gradient buffer; the chunk
//! gradients of a network are then added in chunk order (`cppo_nets::parallel`). Which thread
//! ran which piece never enters an operation, so 1, 2 or 3 threads give the same bits (the
//! trainer tests check this). Inference is row-independent (the same rows give the same
//! outputs in any batch), so the rollout shards do not even change the arithmetic.

use std::sync::Arc;

use cppo_nets::parallel::{add_assign, chunk_ranges};
use cppo_nets::{
    GaussianPolicy, PolicyWorkspace, PpoBatch, PpoStats, PpoSums, ValueNet, ValueWorkspace,
};
use ndarray::{ArrayView1, ArrayView2, ArrayViewMut1, ArrayViewMut2, Axis, Slice};
use rayon::prelude::*;

/// Rows of a minibatch per gradient chunk. Part of the arithmetic (the chunk gradients are
/// summed in order), so it is fixed, not derived from the thread count: 32 splits the default
/// 64-row minibatch into two chunks, enough for two cores, while the matrix products stay
/// efficient.
pub const UPDATE_CHUNK_ROWS: usize = 32;

/// Environments per rollout shard (the policy and both critics evaluated on their rows).
pub const ROLLOUT_CHUNK_ENVS: usize = 8;

/// Which network a task works on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Net {
    Policy,
    Reward,
    Cost,
}

/// One piece of work: one network on one chunk of rows.
#[derive(Debug)]
struct Task {
    net: Net,
    chunk: usize,
    pi_ws: PolicyWorkspace<f32>,
    v_ws: ValueWorkspace<f32>,
    grads: Vec<f32>,
    sums: PpoSums,
    sse: f64,
}

/// A rollout shard's workspaces: the policy's and both critics'.
type ShardWorkspaces = (
    PolicyWorkspace<f32>,
    ValueWorkspace<f32>,
    ValueWorkspace<f32>,
);

/// What a rollout shard gets, as the zipped chunk iterators yield it: its index and
/// workspaces, then its rows of the actions, log-probabilities and both critics' values.
type ShardItem<'a> = (
    (
        (
            ((usize, &'a mut ShardWorkspaces), &'a mut [f32]),
            &'a mut [f32],
        ),
        &'a mut [f32],
    ),
    &'a mut [f32],
);

/// The rows of one minibatch.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Minibatch<'a> {
    pub obs: ArrayView2<'a, f32>,
    pub act: ArrayView2<'a, f32>,
    pub logp: ArrayView1<'a, f32>,
    pub adv: ArrayView1<'a, f32>,
    pub ret_r: ArrayView1<'a, f32>,
    pub ret_c: ArrayView1<'a, f32>,
}

/// Which networks a minibatch trains.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Train {
    pub policy: bool,
    pub reward: bool,
    pub cost: bool,
}

/// Losses of one minibatch (`None` for networks not trained).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct MinibatchLosses {
    pub ppo: Option<PpoStats>,
    pub mse_r: Option<f64>,
    pub mse_c: Option<f64>,
}

/// The worker threads and the per-chunk workspaces of a trainer.
#[derive(Debug)]
pub(crate) struct Workers {
    /// `None` for one thread: everything runs on the caller's thread, in the same pieces.
    /// Shared so that a whole epoch can run inside the pool ([`Workers::pool`]).
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Update tasks: for each chunk of the largest minibatch, the policy, reward and cost
    /// critic.
    tasks: Vec<Task>,
    /// Rollout shards.
    shards: Vec<ShardWorkspaces>,
}

impl Workers {
    /// Workers for `threads` threads (at least 1), minibatches of up to `max_rows` rows and
    /// rollouts of `num_envs` environments.
    pub(crate) fn new(
        threads: usize,
        policy: &GaussianPolicy<f32>,
        vf_r: &ValueNet<f32>,
        vf_c: &ValueNet<f32>,
        max_rows: usize,
        num_envs: usize,
    ) -> Result<Self, String> {
        let pool = if threads > 1 {
            Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("cppo-train-{i}"))
                    .build()
                    .map_err(|e| format!("starting {threads} training threads: {e}"))?,
            ))
        } else {
            None
        };
        let mut tasks = Vec::new();
        for chunk in 0..chunk_ranges(max_rows, UPDATE_CHUNK_ROWS).count() {
            for net in [Net::Policy, Net::Reward, Net::Cost] {
                let n = match net {
                    Net::Policy => policy.num_params(),
                    Net::Reward => vf_r.num_params(),
                    Net::Cost => vf_c.num_params(),
                };
                tasks.push(Task {
                    net,
                    chunk,
                    pi_ws: policy.workspace(),
                    v_ws: if net == Net::Cost {
                        vf_c.workspace()
                    } else {
                        vf_r.workspace()
                    },
                    grads: vec![0.0; n],
                    sums: PpoSums::default(),
                    sse: 0.0,
                });
            }
        }
        let shards = chunk_ranges(num_envs, ROLLOUT_CHUNK_ENVS)
            .map(|_| (policy.workspace(), vf_r.workspace(), vf_c.workspace()))
            .collect();
        Ok(Self {
            pool,
            tasks,
            shards,
        })
    }

    /// Threads in use.
    pub(crate) fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// The pool, if there is one. The trainer runs each epoch inside it
    /// (`ThreadPool::install`): the serial parts then run on a pool thread and every parallel
    /// piece is a cheap fork-join within the pool, instead of a hand-over from the caller's
    /// thread and back for each of the thousands of minibatches and rollout steps.
    pub(crate) fn pool(&self) -> Option<Arc<rayon::ThreadPool>> {
        self.pool.clone()
    }

    /// Runs `f` on every item, on the pool if there is one.
    fn for_each<T: Send>(
        pool: &Option<Arc<rayon::ThreadPool>>,
        items: &mut [T],
        f: impl Fn(&mut T) + Sync + Send,
    ) {
        match pool {
            Some(p) => p.install(|| items.par_iter_mut().for_each(f)),
            None => items.iter_mut().for_each(f),
        }
    }

    /// Rollout step: actions (from the standard-normal noise already in `act`) and
    /// log-probabilities of the policy, values of both critics, for every environment's row
    /// of `obs`.
    pub(crate) fn infer(
        &mut self,
        policy: &GaussianPolicy<f32>,
        vf_r: &ValueNet<f32>,
        vf_c: &ValueNet<f32>,
        obs: ArrayView2<'_, f32>,
        act: ArrayViewMut2<'_, f32>,
        logp: ArrayViewMut1<'_, f32>,
        v_r: &mut [f32],
        v_c: &mut [f32],
    ) {
        let n = obs.nrows();
        let act_dim = act.ncols();
        let act = act.into_slice().expect("contiguous actions");
        let logp = logp.into_slice().expect("contiguous log-probabilities");
        let rows_of =
            |shard: usize| shard * ROLLOUT_CHUNK_ENVS..((shard + 1) * ROLLOUT_CHUNK_ENVS).min(n);
        // Shard `i` owns rows `rows_of(i)` of every output (zipped chunks: no allocation).
        let job = |(((((i, ws), a), l), r), c): ShardItem<'_>| {
            let (pw, rw, cw) = ws;
            let rows = rows_of(i);
            let k = rows.len();
            let o = obs.slice_axis(Axis(0), Slice::from(rows));
            let a = ArrayViewMut2::from_shape((k, act_dim), a).expect("shard rows");
            policy.act_with(pw, o, a, ArrayViewMut1::from(l));
            vf_r.predict_with(rw, o, ArrayViewMut1::from(r));
            vf_c.predict_with(cw, o, ArrayViewMut1::from(c));
        };
        let shards = &mut self.shards[..n.div_ceil(ROLLOUT_CHUNK_ENVS)];
        let rows = ROLLOUT_CHUNK_ENVS;
        match &self.pool {
            Some(p) => p.install(|| {
                shards
                    .par_iter_mut()
                    .enumerate()
                    .zip(act.par_chunks_mut(rows * act_dim))
                    .zip(logp.par_chunks_mut(rows))
                    .zip(v_r.par_chunks_mut(rows))
                    .zip(v_c.par_chunks_mut(rows))
                    .for_each(job)
            }),
            None => shards
                .iter_mut()
                .enumerate()
                .zip(act.chunks_mut(rows * act_dim))
                .zip(logp.chunks_mut(rows))
                .zip(v_r.chunks_mut(rows))
                .zip(v_c.chunks_mut(rows))
                .for_each(job),
        }
    }

    /// Gradients of one minibatch: for every network in `train`, its gradient buffer is set
    /// to the minibatch gradient (chunk gradients added in chunk order; the policy's includes
    /// the entropy bonus `ent_coef`). Returns the losses.
    pub(crate) fn minibatch(
        &mut self,
        policy: &mut GaussianPolicy<f32>,
        vf_r: &mut ValueNet<f32>,
        vf_c: &mut ValueNet<f32>,
        mb: Minibatch<'_>,
        train: Train,
        clip: f32,
        ent_coef: f32,
    ) -> MinibatchLosses {
        let m = mb.obs.nrows();
        let n_chunks = m.div_ceil(UPDATE_CHUNK_ROWS);
        // Chunk `c` of the rows, as `chunk_ranges(m, UPDATE_CHUNK_ROWS)` yields it.
        let chunk = |c: usize| c * UPDATE_CHUNK_ROWS..((c + 1) * UPDATE_CHUNK_ROWS).min(m);
        let inv_n = 1.0 / m.max(1) as f32;
        let wanted = |net: Net| match net {
            Net::Policy => train.policy,
            Net::Reward => train.reward,
            Net::Cost => train.cost,
        };
        {
            let (policy, vf_r, vf_c) = (&*policy, &*vf_r, &*vf_c);
            let active = &mut self.tasks[..3 * n_chunks];
            Self::for_each(&self.pool, active, |t| {
                if !wanted(t.net) {
                    return;
                }
                let sl = || Slice::from(chunk(t.chunk));
                let obs = mb.obs.slice_axis(Axis(0), sl());
                t.grads.iter_mut().for_each(|g| *g = 0.0);
                match t.net {
                    Net::Policy => {
                        let batch = PpoBatch {
                            obs,
                            actions: mb.act.slice_axis(Axis(0), sl()),
                            old_logp: mb.logp.slice_axis(Axis(0), sl()),
                            adv: mb.adv.slice_axis(Axis(0), sl()),
                        };
                        t.sums = policy.ppo_loss_and_grad_with(
                            &mut t.pi_ws,
                            &mut t.grads,
                            batch,
                            clip,
                            inv_n,
                        );
                    }
                    Net::Reward => {
                        let ret = mb.ret_r.slice_axis(Axis(0), sl());
                        t.sse = vf_r.value_loss_and_grad_with(
                            &mut t.v_ws,
                            &mut t.grads,
                            obs,
                            ret,
                            1.0,
                            m,
                        );
                    }
                    Net::Cost => {
                        let ret = mb.ret_c.slice_axis(Axis(0), sl());
                        t.sse = vf_c.value_loss_and_grad_with(
                            &mut t.v_ws,
                            &mut t.grads,
                            obs,
                            ret,
                            1.0,
                            m,
                        );
                    }
                }
            });
        }
        let mut out = MinibatchLosses::default();
        let tasks = &self.tasks[..3 * n_chunks];
        let of = |net: Net| tasks.iter().filter(move |t| t.net == net);
        if train.policy {
            // ∂(−c·H)/∂log_std = −c for every log-std entry (the last act_dim parameters).
            let log_std_at = policy.num_params() - policy.act_dim();
            let g = policy.grads_mut();
            g.iter_mut().for_each(|x| *x = 0.0);
            let mut sums = PpoSums::default();
            for t in of(Net::Policy) {
                add_assign(g, &t.grads);
                sums.add(&t.sums);
            }
            g[log_std_at..].iter_mut().for_each(|x| *x -= ent_coef);
            out.ppo = Some(sums.stats(f64::from(policy.entropy()), f64::from(ent_coef)));
        }
        for (net, vf, slot) in [
            (Net::Reward, &mut *vf_r, &mut out.mse_r),
            (Net::Cost, &mut *vf_c, &mut out.mse_c),
        ] {
            if !wanted(net) {
                continue;
            }
            let g = vf.grads_mut();
            g.iter_mut().for_each(|x| *x = 0.0);
            let mut sse = 0.0;
            for t in of(net) {
                add_assign(g, &t.grads);
                sse += t.sse;
            }
            *slot = Some(sse / m.max(1) as f64);
        }
        out
    }
}
