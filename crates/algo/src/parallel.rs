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
//!
//! The rollout's shards run on the rayon pool; the update's tasks on a crew (`crew.rs`) that lives
//! for the whole update (`Workers::update`): per minibatch one crew step, the last
//! minibatch's three chunk sums and optimiser steps side by side, then this minibatch's
//! (chunk, network) gradients (each task gathers its own rows of the rollout and waits only
//! for its own network's optimiser step). Each network's tasks prefer one thread (network
//! k: thread k modulo the threads), which takes them first and the others' when its own run
//! out.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use cppo_env::VecEnv;
use cppo_nets::parallel::{add_assign, chunk_ranges, sum_two_into, zero_add_into};
use cppo_nets::{
    Adam, GaussianPolicy, PolicyWorkspace, PpoBatch, PpoStats, PpoSums, ValueNet, ValueWorkspace,
};

use crate::crew::{wait_until, Crew, CrewRun};
use crate::rollout::RolloutBuffer;
use crate::update::{gather, gather_rows, PassOrder};
use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut1, ArrayViewMut2, Axis, Slice};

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

/// One piece of work: one network on one chunk of a minibatch's rows, which it gathers
/// from the rollout into its own buffers.
#[derive(Debug)]
struct Task {
    net: Net,
    chunk: usize,
    pi_ws: PolicyWorkspace<f32>,
    v_ws: ValueWorkspace<f32>,
    grads: Vec<f32>,
    sums: PpoSums,
    sse: f64,
    obs: Array2<f32>,
    act: Array2<f32>,
    logp: Array1<f32>,
    /// The advantage (policy) or the return (critics) of each row.
    target: Array1<f32>,
}

/// A rollout shard's workspaces: the policy's and both critics'.
type ShardWorkspaces = (
    PolicyWorkspace<f32>,
    ValueWorkspace<f32>,
    ValueWorkspace<f32>,
);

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
    /// critic (task `3 · chunk + net`).
    tasks: Vec<Mutex<Task>>,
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
        let (obs_dim, act_dim) = (policy.obs_dim(), policy.act_dim());
        let chunk_rows = UPDATE_CHUNK_ROWS.min(max_rows.max(1));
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
                tasks.push(Mutex::new(Task {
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
                    obs: Array2::zeros((chunk_rows, obs_dim)),
                    act: Array2::zeros((chunk_rows, act_dim)),
                    logp: Array1::zeros(chunk_rows),
                    target: Array1::zeros(chunk_rows),
                }));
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

    /// Rollout step: actions (from the standard-normal noise already in `act`) and
    /// log-probabilities of the policy, values of both critics, for every environment's row
    /// of `obs`; then `venv` stepped with those actions. On several threads each shard of
    /// [`ROLLOUT_CHUNK_ENVS`] environments evaluates its rows and steps its own environments
    /// in one piece (one fork-join per rollout step). Inference is row-independent and a
    /// shard of environments steps as the whole batch would ([`VecEnv::shards`]), so the
    /// bits are those of one batch.
    pub(crate) fn infer_and_step(
        &mut self,
        nets: (&GaussianPolicy<f32>, &ValueNet<f32>, &ValueNet<f32>),
        obs: ArrayView2<'_, f32>,
        act: ArrayViewMut2<'_, f32>,
        logp: ArrayViewMut1<'_, f32>,
        (v_r, v_c): (&mut [f32], &mut [f32]),
        venv: &mut VecEnv,
    ) {
        let (policy, vf_r, vf_c) = nets;
        let n = obs.nrows();
        let act_dim = act.ncols();
        let act = act.into_slice().expect("contiguous actions");
        let logp = logp.into_slice().expect("contiguous log-probabilities");
        let rows = ROLLOUT_CHUNK_ENVS;
        let shards = &mut self.shards[..n.div_ceil(rows)];
        // Shard `i` owns rows `i · rows ..` of every output (zipped chunks: no allocation).
        let pieces = shards
            .iter_mut()
            .enumerate()
            .zip(act.chunks_mut(rows * act_dim))
            .zip(logp.chunks_mut(rows))
            .zip(v_r.chunks_mut(rows))
            .zip(v_c.chunks_mut(rows))
            .map(|((((s, a), l), r), c)| RolloutPiece {
                ws: s.1,
                first_row: s.0 * rows,
                act: a,
                logp: l,
                v_r: r,
                v_c: c,
            });
        let infer = |p: &mut RolloutPiece<'_>| {
            let (pw, rw, cw) = &mut *p.ws;
            let k = p.logp.len();
            let o = obs.slice_axis(Axis(0), Slice::from(p.first_row..p.first_row + k));
            let a = ArrayViewMut2::from_shape((k, act_dim), &mut *p.act).expect("shard rows");
            policy.act_with(pw, o, a, ArrayViewMut1::from(&mut *p.logp));
            vf_r.predict_with(rw, o, ArrayViewMut1::from(&mut *p.v_r));
            vf_c.predict_with(cw, o, ArrayViewMut1::from(&mut *p.v_c));
        };
        if self.pool.is_none() || n <= rows {
            for mut p in pieces {
                infer(&mut p);
            }
            venv.step(act);
            return;
        }
        // The epoch runs inside the pool (`Workers::pool`), so `rayon::join` forks there.
        run_pieces(pieces.zip(venv.shards(rows)).peekable(), &|(
            mut p,
            mut envs,
        )| {
            infer(&mut p);
            envs.step(p.act);
        });
    }
}

/// A rollout shard's workspaces and rows of the outputs.
struct RolloutPiece<'a> {
    ws: &'a mut ShardWorkspaces,
    first_row: usize,
    act: &'a mut [f32],
    logp: &'a mut [f32],
    v_r: &'a mut [f32],
    v_c: &'a mut [f32],
}

// A shard of environments must be whole lane groups (the physics steps four drones at a time).
const _: () = assert!(ROLLOUT_CHUNK_ENVS % 4 == 0);

/// Runs the first piece here and the rest beside it (recursively: no allocation).
fn run_pieces<T: Send>(
    mut pieces: std::iter::Peekable<impl Iterator<Item = T> + Send>,
    job: &(impl Fn(T) + Sync),
) {
    let Some(first) = pieces.next() else {
        return;
    };
    if pieces.peek().is_none() {
        job(first);
    } else {
        rayon::join(|| job(first), || run_pieces(pieces, job));
    }
}

/// What the update borrows from the trainer: the networks and their optimisers.
#[derive(Debug)]
pub(crate) struct UpdateNets<'a> {
    pub policy: &'a mut GaussianPolicy<f32>,
    pub vf_r: &'a mut ValueNet<f32>,
    pub vf_c: &'a mut ValueNet<f32>,
    pub pi_opt: &'a mut Adam<f32>,
    pub vr_opt: &'a mut Adam<f32>,
    pub vc_opt: &'a mut Adam<f32>,
}

/// Pre-clip gradient norms of the optimiser steps taken (`None`: that network was not
/// stepped).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct StepNorms {
    pub policy: Option<f64>,
    pub reward: Option<f64>,
    pub cost: Option<f64>,
}

/// A minibatch's chunk gradients: rows `start..start + rows` of the pass order.
#[derive(Debug, Clone, Copy)]
struct GradientsJob {
    start: usize,
    rows: usize,
    train: Train,
    clip: f32,
}

/// The optimiser steps of the networks in `train`: each one's chunk gradients summed in
/// chunk order (the policy's with the entropy bonus `ent_coef`), then its clipped Adam step.
#[derive(Debug, Clone, Copy)]
struct StepsJob {
    train: Train,
    chunks: usize,
    max_norm: Option<f64>,
    ent_coef: f32,
}

/// A step of the crew: the optimiser steps of the last minibatch (tasks `0..3`, one per
/// network), then the chunk gradients of the next (the following `3 · chunks` tasks), either
/// of them possibly absent. Both in one hand-over: a network's gradient task waits only for
/// that network's own step, so a thread done with one step goes on to the gradients of the
/// networks already stepped instead of waiting for the slowest step.
#[derive(Debug, Clone, Copy)]
struct Job {
    steps: Option<StepsJob>,
    gradients: Option<GradientsJob>,
}

/// A task of a crew step ([`Job::task`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TaskKind {
    /// The optimiser step of network `k` of [`NETS`].
    Step(usize),
    /// Network `net`'s gradient on chunk `chunk` of the minibatch.
    Gradient { net: usize, chunk: usize },
}

impl Job {
    /// Tasks before the gradients' first.
    fn step_tasks(&self) -> usize {
        if self.steps.is_some() {
            NETS.len()
        } else {
            0
        }
    }

    /// What task `i` of the step is: the optimiser step of network `k` (of [`NETS`]), or
    /// the gradient of network `net` on chunk `chunk`. The gradients are listed network by
    /// network (the policy's chunks first, then the critics').
    fn task(&self, i: usize) -> TaskKind {
        let steps = self.step_tasks();
        if i < steps {
            return TaskKind::Step(i);
        }
        let chunks = self
            .gradients
            .map_or(1, |g| g.rows.div_ceil(UPDATE_CHUNK_ROWS))
            .max(1);
        let i = i - steps;
        TaskKind::Gradient {
            net: i / chunks,
            chunk: i % chunks,
        }
    }

    /// The thread task `i` prefers (modulo the crew's): its network's index, so that a
    /// network's step, its Adam moments and its chunk gradients stay on one core where the
    /// load allows.
    fn thread_of(self, i: usize) -> usize {
        match self.task(i) {
            TaskKind::Step(k) => k,
            TaskKind::Gradient { net, .. } => net,
        }
    }

    fn tasks(&self) -> usize {
        self.step_tasks()
            + self
                .gradients
                .map_or(0, |g| NETS.len() * g.rows.div_ceil(UPDATE_CHUNK_ROWS))
    }
}

/// Everything the crew's tasks reach, behind locks: a lock is only ever taken by one task at
/// a time (the steps are arranged so), so none is contended.
struct Shared<'a> {
    policy: RwLock<&'a mut GaussianPolicy<f32>>,
    vf_r: RwLock<&'a mut ValueNet<f32>>,
    vf_c: RwLock<&'a mut ValueNet<f32>>,
    pi_opt: Mutex<&'a mut Adam<f32>>,
    vr_opt: Mutex<&'a mut Adam<f32>>,
    vc_opt: Mutex<&'a mut Adam<f32>>,
    tasks: &'a [Mutex<Task>],
    order: RwLock<&'a mut PassOrder>,
    rollout: &'a RolloutBuffer,
    norms: [Mutex<Option<f64>>; 3],
    /// Network `k`'s parameters are final for the current crew step: its optimiser step of
    /// the step is done, or it has none. Its gradient tasks wait for this.
    stepped: [AtomicBool; 3],
}

const NETS: [Net; 3] = [Net::Policy, Net::Reward, Net::Cost];

fn wanted(train: Train, net: Net) -> bool {
    match net {
        Net::Policy => train.policy,
        Net::Reward => train.reward,
        Net::Cost => train.cost,
    }
}

impl Shared<'_> {
    fn run(&self, job: Job, i: usize) {
        let (net, chunk) = match job.task(i) {
            TaskKind::Step(k) => {
                if let Some(s) = job.steps {
                    self.step(k, s.train, s.chunks, s.max_norm, s.ent_coef);
                }
                self.stepped[k].store(true, Ordering::Release);
                return;
            }
            TaskKind::Gradient { net, chunk } => (net, chunk),
        };
        let Some(g) = job.gradients else { return };
        // Each thread claims its own network's tasks first (`Job::thread_of`), so a
        // network's weights, gradients and moments stay in one core's cache; the task
        // (3 · chunk + net) owns its buffers whatever claims it, so the order changes no bit.
        if !wanted(g.train, NETS[net]) {
            return;
        }
        // The step writes the parameters this gradient reads and reads the chunk gradients
        // it overwrites.
        wait_until(|| self.stepped[net].load(Ordering::Acquire));
        self.gradient(3 * chunk + net, g.start, g.rows, g.train, g.clip)
    }

    /// Task `i` of a minibatch: its network's gradient on its chunk of the rows.
    fn gradient(&self, i: usize, start: usize, m: usize, train: Train, clip: f32) {
        let mut guard = self.tasks[i].lock().expect("update task lock");
        let t = &mut *guard;
        if !wanted(train, t.net) {
            return;
        }
        let lo = t.chunk * UPDATE_CHUNK_ROWS;
        let hi = ((t.chunk + 1) * UPDATE_CHUNK_ROWS).min(m);
        let k = hi - lo;
        let inv_n = 1.0 / m.max(1) as f32;
        {
            let order = self.order.read().expect("pass order lock");
            let idx = &order.rows()[start + lo..start + hi];
            let r = self.rollout;
            gather_rows(&mut t.obs, r.obs.view(), idx);
            match t.net {
                Net::Policy => {
                    gather_rows(&mut t.act, r.act.view(), idx);
                    gather(&mut t.logp, r.logp.view(), idx);
                    gather(&mut t.target, r.adv.view(), idx);
                }
                Net::Reward => gather(&mut t.target, r.ret_r.view(), idx),
                Net::Cost => gather(&mut t.target, r.ret_c.view(), idx),
            }
        }
        let first = || Slice::from(0..k);
        let obs = t.obs.slice_axis(Axis(0), first());
        let target = t.target.slice_axis(Axis(0), first());
        t.grads.iter_mut().for_each(|g| *g = 0.0);
        match t.net {
            Net::Policy => {
                let policy = self.policy.read().expect("policy lock");
                let batch = PpoBatch {
                    obs,
                    actions: t.act.slice_axis(Axis(0), first()),
                    old_logp: t.logp.slice_axis(Axis(0), first()),
                    adv: target,
                };
                t.sums =
                    policy.ppo_loss_and_grad_with(&mut t.pi_ws, &mut t.grads, batch, clip, inv_n);
            }
            Net::Reward | Net::Cost => {
                let vf = if t.net == Net::Reward {
                    self.vf_r.read()
                } else {
                    self.vf_c.read()
                };
                let vf = vf.expect("critic lock");
                t.sse = vf.value_loss_and_grad_with(&mut t.v_ws, &mut t.grads, obs, target, 1.0, m);
            }
        }
    }

    /// The optimiser step of network `k` (of [`NETS`]): its chunk gradients summed in chunk order into the
    /// network's gradient, then Adam with clipping. The three networks' steps are
    /// independent (own parameters, gradients and moments), so they run side by side.
    fn step(&self, k: usize, train: Train, chunks: usize, max_norm: Option<f64>, ent_coef: f32) {
        let net = NETS[k];
        if !wanted(train, net) {
            return;
        }
        let chunks = self.tasks[..3 * chunks].iter().skip(k).step_by(3);
        let norm = match net {
            Net::Policy => {
                let mut policy = self.policy.write().expect("policy lock");
                // ∂(−c·H)/∂log_std = −c for every log-std entry (the last act_dim parameters).
                let log_std_at = policy.num_params() - policy.act_dim();
                sum_chunks(policy.grads_mut(), chunks);
                policy.grads_mut()[log_std_at..]
                    .iter_mut()
                    .for_each(|x| *x -= ent_coef);
                let mut opt = self.pi_opt.lock().expect("optimiser lock");
                opt.step_model_clipped(&mut **policy, max_norm)
            }
            Net::Reward | Net::Cost => {
                let (vf, opt) = if net == Net::Reward {
                    (&self.vf_r, &self.vr_opt)
                } else {
                    (&self.vf_c, &self.vc_opt)
                };
                let mut vf = vf.write().expect("critic lock");
                sum_chunks(vf.grads_mut(), chunks);
                let mut opt = opt.lock().expect("optimiser lock");
                opt.step_model_clipped(&mut **vf, max_norm)
            }
        };
        *self.norms[k].lock().expect("norm lock") = Some(norm);
    }
}

/// `dst` = the sum of the chunk gradients, in chunk order, from zero (the first two chunks
/// in one pass: the same bits as zeroing `dst` and adding each chunk in turn).
fn sum_chunks<'t>(dst: &mut [f32], chunks: impl Iterator<Item = &'t Mutex<Task>>) {
    // Each network's steps lock only its own chunks' tasks: holding two is uncontended.
    let mut chunks = chunks.map(|t| t.lock().expect("update task lock"));
    match (chunks.next(), chunks.next()) {
        (None, _) => dst.fill(0.0),
        (Some(a), None) => zero_add_into(dst, &a.grads),
        (Some(a), Some(b)) => {
            sum_two_into(dst, &a.grads, &b.grads);
            for t in chunks {
                add_assign(dst, &t.grads);
            }
        }
    }
}

/// The update's view of the crew: runs a minibatch's gradients and optimiser steps, and
/// lends the networks and the pass order to the serial parts in between.
pub(crate) struct UpdateCrew<'s, 'a> {
    shared: &'s Shared<'a>,
    run: &'s CrewRun<'s, Job, JobTask<'s>, JobThread>,
}

/// Runs task `i` of a crew step.
type JobTask<'s> = dyn Fn(Job, usize) + Sync + 's;

/// The thread task `i` of a crew step prefers ([`Job::thread_of`]).
type JobThread = dyn Fn(Job, usize) -> usize + Sync;

impl UpdateCrew<'_, '_> {
    /// Shuffles the pass order (the start of a pass).
    pub(crate) fn shuffle(&self, rng: &mut rand_chacha::ChaCha8Rng) {
        self.shared
            .order
            .write()
            .expect("pass order lock")
            .shuffle(rng);
    }

    /// In one hand-over to the crew: the optimiser steps (`steps`: rows, networks, clipping
    /// norm) of the networks on the gradients last computed, then (`next`: start, rows,
    /// networks, clip) each network's gradient on rows `start..start + rows` of the pass
    /// order, kept for the next steps. Returns the steps' pre-clip norms (`None`: not
    /// stepped) and the gradients' losses. The same bits as the steps and the gradients in
    /// two hand-overs.
    pub(crate) fn steps_then_gradients(
        &self,
        steps: Option<(usize, Train, Option<f64>)>,
        next: Option<(usize, usize, Train, f32)>,
        ent_coef: f32,
    ) -> (StepNorms, Option<MinibatchLosses>) {
        let job = Job {
            steps: steps.map(|(rows, train, max_norm)| StepsJob {
                train,
                chunks: rows.div_ceil(UPDATE_CHUNK_ROWS),
                max_norm,
                ent_coef,
            }),
            gradients: next.map(|(start, rows, train, clip)| GradientsJob {
                start,
                rows,
                train,
                clip,
            }),
        };
        for (k, (norm, stepped)) in self
            .shared
            .norms
            .iter()
            .zip(&self.shared.stepped)
            .enumerate()
        {
            *norm.lock().expect("norm lock") = None;
            let steps_now = job.steps.is_some_and(|s| wanted(s.train, NETS[k]));
            // Published to the crew with the step (the crew's claim lock orders it).
            stepped.store(!steps_now, Ordering::Release);
        }
        self.run.run(job, job.tasks());
        let norm = |k: usize| *self.shared.norms[k].lock().expect("norm lock");
        let norms = StepNorms {
            policy: norm(0),
            reward: norm(1),
            cost: norm(2),
        };
        let losses = job
            .gradients
            .map(|g| self.losses(g.rows, g.train, ent_coef));
        (norms, losses)
    }

    /// The losses of the gradients just computed on `rows` rows for the networks in `train`.
    fn losses(&self, rows: usize, train: Train, ent_coef: f32) -> MinibatchLosses {
        let chunks = rows.div_ceil(UPDATE_CHUNK_ROWS);
        let tasks = &self.shared.tasks[..3 * chunks];
        let of = |k: usize| {
            tasks
                .iter()
                .skip(k)
                .step_by(3)
                .map(|t| t.lock().expect("update task lock"))
        };
        let mut out = MinibatchLosses::default();
        if train.policy {
            let mut sums = PpoSums::default();
            for t in of(0) {
                sums.add(&t.sums);
            }
            let entropy = self.shared.policy.read().expect("policy lock").entropy();
            out.ppo = Some(sums.stats(f64::from(entropy), f64::from(ent_coef)));
        }
        for (k, wanted, slot) in [
            (1, train.reward, &mut out.mse_r),
            (2, train.cost, &mut out.mse_c),
        ] {
            if wanted {
                *slot = Some(of(k).map(|t| t.sse).sum::<f64>() / rows.max(1) as f64);
            }
        }
        out
    }

    /// Runs `f` on the policy (no task runs meanwhile).
    pub(crate) fn with_policy<R>(&self, f: impl FnOnce(&mut GaussianPolicy<f32>) -> R) -> R {
        f(&mut self.shared.policy.write().expect("policy lock"))
    }
}

impl Workers {
    /// Runs `body` (an update's passes) with the crew of this trainer's threads: one helper
    /// per thread beyond the caller's, alive for the whole body.
    pub(crate) fn update<R>(
        &mut self,
        nets: UpdateNets<'_>,
        order: &mut PassOrder,
        rollout: &RolloutBuffer,
        body: impl FnOnce(&UpdateCrew<'_, '_>) -> R,
    ) -> R {
        let helpers = self.threads() - 1;
        let shared = Shared {
            policy: RwLock::new(nets.policy),
            vf_r: RwLock::new(nets.vf_r),
            vf_c: RwLock::new(nets.vf_c),
            pi_opt: Mutex::new(nets.pi_opt),
            vr_opt: Mutex::new(nets.vr_opt),
            vc_opt: Mutex::new(nets.vc_opt),
            tasks: &self.tasks,
            order: RwLock::new(order),
            rollout,
            norms: Default::default(),
            stepped: Default::default(),
        };
        let task: &JobTask<'_> = &|job: Job, i: usize| shared.run(job, i);
        let prefer: &JobThread = &Job::thread_of;
        Crew::scope(helpers, task, prefer, |run| {
            body(&UpdateCrew {
                shared: &shared,
                run,
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_tasks_are_the_steps_then_each_networks_chunks() {
        let train = Train {
            policy: true,
            reward: true,
            cost: true,
        };
        let gradients = Some(GradientsJob {
            start: 0,
            rows: 2 * UPDATE_CHUNK_ROWS,
            train,
            clip: 0.2,
        });
        let steps = Some(StepsJob {
            train,
            chunks: 2,
            max_norm: None,
            ent_coef: 0.0,
        });
        let both = Job { steps, gradients };
        assert_eq!(both.tasks(), 9);
        let kinds: Vec<_> = (0..both.tasks()).map(|i| both.task(i)).collect();
        let grad = |net, chunk| TaskKind::Gradient { net, chunk };
        assert_eq!(
            kinds,
            [
                TaskKind::Step(0),
                TaskKind::Step(1),
                TaskKind::Step(2),
                grad(0, 0),
                grad(0, 1),
                grad(1, 0),
                grad(1, 1),
                grad(2, 0),
                grad(2, 1),
            ]
        );
        // Every task of network k prefers thread k; without steps the gradients come first.
        let threads: Vec<_> = (0..9).map(|i| both.thread_of(i)).collect();
        assert_eq!(threads, [0, 1, 2, 0, 0, 1, 1, 2, 2]);
        let first = Job {
            steps: None,
            gradients,
        };
        assert_eq!(first.tasks(), 6);
        assert_eq!(first.task(0), grad(0, 0));
        assert_eq!(first.task(5), grad(2, 1));
        assert_eq!(
            (0..6).map(|i| first.thread_of(i)).collect::<Vec<_>>(),
            [0, 0, 1, 1, 2, 2]
        );
    }
}
