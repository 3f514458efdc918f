//! End-to-end training throughput at the default settings (observation 33, 64×64 tanh actor
//! and two critics, 4096 steps per epoch on 16 environments, 10 update epochs of minibatch
//! 64): one epoch (rollout + update) per iteration, on 1 and 2 threads (`train.threads`).
//! The counter is env steps, so divan's `item/s` column is env steps per second (wall clock).
//! The KL early stop is off so that every iteration does the full update (the worst case);
//! `cppo train` prints the real figure of a run.
//!
//! After the benchmarks, a report against the machine's own ceiling:
//!
//! * **peak**: the wide matrix products of one update chunk (`UPDATE_CHUNK_ROWS` rows: each
//!   network's 33/64 × 64 forward, weight-gradient and input-gradient products, the input
//!   gradient's transposed weight copy included) timed bare, with the kernels the layers use
//!   (`cppo_nets::gemm`) and with `matrixmultiply`; the faster is the peak.
//! * per configuration, the epoch split rollout / update / other, env steps/s and the update's
//!   GFLOP/s (matrix-product FLOP of the full update, `Trainer::update_flop`) as a fraction of
//!   that peak (of twice the peak on 2 threads).
//!
//! `robust_epoch_4096_steps` trains the robust flagship (`configs/cppo-robust.toml`) without
//! (`nominal`) and with its `[env.perturb]` effects, one thread, the KL stop off on both sides:
//! with it on, the two updates stop at different iterations and their difference swamps the
//! environment's. So both epochs do the same update work and the difference is the price of
//! the effects in training throughput. The report after the table gives both sides' fastest
//! epoch and fastest rollout of 8 (wall clock).
//!
//! One thread is reported in **CPU time** of the trainer's thread (Linux schedstat): on a
//! shared machine a thread waiting for a core does not count, so the figure is what one core
//! delivers. Two threads are reported in wall-clock time, the fastest of the epochs, next to
//! the load average: they are only meaningful on an otherwise idle machine. One thread's
//! fastest epoch by the wall clock is printed too: some VMs advance the thread CPU clock in
//! scheduler ticks (4 ms on the VM of December 2026), coarse against a 100 ms epoch.

use std::time::Instant;

use cppo_algo::parallel::UPDATE_CHUNK_ROWS;
use cppo_algo::timing::thread_cpu_s;
use cppo_algo::{AlgoKind, ExperimentConfig, Trainer};
use cppo_nets::gemm::{sgemm, transpose, Gemm, Post, Start};
use ndarray::Array2;

fn main() {
    divan::main();
    let cfg = config(AlgoKind::Cppo, 1);
    let d = cppo_env::obs_layout(&cfg.env).len();
    let mut sizes = vec![d];
    sizes.extend(&cfg.algo.hidden);
    let (kernels, mm) = peak(&sizes, UPDATE_CHUNK_ROWS);
    let peak = kernels.max(mm);
    println!(
        "load average {}; matrix-product peak at the update's shapes ({UPDATE_CHUNK_ROWS}-row \
         chunks, sizes {sizes:?}), one core, CPU time: {kernels:.1} GFLOP/s (cppo_nets::gemm), \
         {mm:.1} GFLOP/s (matrixmultiply)",
        loadavg()
    );
    for kind in [AlgoKind::Cppo, AlgoKind::Ppo] {
        for threads in [1, 2] {
            report(kind, threads, peak);
        }
    }
    report_robust();
}

/// The robust flagship's configuration, without its perturbations for `effects = "nominal"`.
fn robust_config(effects: &str) -> ExperimentConfig {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/cppo-robust.toml"
    );
    let text = std::fs::read_to_string(path).expect("configs/cppo-robust.toml");
    let mut cfg: ExperimentConfig = toml::from_str(&text).expect("a valid experiment");
    cfg.train.epochs = usize::MAX / 2;
    cfg.train.wall_clock = false;
    cfg.train.threads = 1;
    // The same update work with and without the effects (see the module docs).
    cfg.algo.target_kl = 0.0;
    match effects {
        "nominal" => cfg.env.perturb = Default::default(),
        "perturbed" => {}
        other => panic!("unknown variant {other}"),
    }
    cfg
}

/// The fastest epoch and the fastest rollout of 8 by the wall clock (seconds), after one
/// warm-up epoch. Wall clock, not the thread's CPU clock: some VMs advance that in scheduler
/// ticks (4 ms here), as long as a rollout.
fn fastest_epoch(tr: &mut Trainer) -> (f64, f64) {
    tr.run_epoch().expect("finite");
    let (mut epoch, mut rollout) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..8 {
        tr.run_epoch().expect("finite");
        let t = tr.last_timing();
        epoch = epoch.min(t.rollout.wall_s + t.update.wall_s + t.other.wall_s);
        rollout = rollout.min(t.rollout.wall_s);
    }
    (epoch, rollout)
}

fn report_robust() {
    let mut rows = Vec::new();
    for effects in ["nominal", "perturbed"] {
        let mut tr = Trainer::new(robust_config(effects)).expect("the robust flagship is valid");
        let (epoch, rollout) = fastest_epoch(&mut tr);
        let steps = tr.config().train.steps_per_epoch as f64;
        rows.push((steps / epoch, steps / rollout));
        println!(
            "robust flagship, {effects} [wall clock, fastest of 8 epochs; load {}]: epoch {:.1} ms \
             = {:.0} env steps/s; fastest rollout {:.1} ms",
            loadavg(),
            1e3 * epoch,
            steps / epoch,
            1e3 * rollout,
        );
    }
    println!(
        "robust flagship: the effects cost {:.1} % of training env steps/s ({:.1} % of the \
         rollout's)",
        100.0 * (1.0 - rows[1].0 / rows[0].0),
        100.0 * (1.0 - rows[1].1 / rows[0].1)
    );
}

fn config(kind: AlgoKind, threads: usize) -> ExperimentConfig {
    let mut cfg = ExperimentConfig::default();
    cfg.algo.kind = kind;
    cfg.algo.target_kl = 0.0;
    cfg.train.epochs = usize::MAX / 2;
    cfg.train.wall_clock = false;
    cfg.train.threads = threads;
    cfg
}

fn trainer(kind: AlgoKind, threads: usize) -> Trainer {
    Trainer::new(config(kind, threads)).expect("default config is valid")
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// Seconds of `f` on the calling thread's CPU clock (wall clock where there is none).
fn cpu_seconds(f: impl FnOnce()) -> f64 {
    let (c0, w0) = (thread_cpu_s(), Instant::now());
    f();
    match (c0, thread_cpu_s()) {
        (Some(a), Some(b)) => b - a,
        _ => w0.elapsed().as_secs_f64(),
    }
}

/// GFLOP/s of the wide products of one chunk of `rows` rows through `sizes` (input, hidden…;
/// the narrow heads are left out), with the `gemm` kernels and with matrixmultiply: the best
/// of 7 timings of 400 chunks.
fn peak(sizes: &[usize], rows: usize) -> (f64, f64) {
    let fill = |len: usize, salt: usize| -> Vec<f32> {
        (0..len)
            .map(|i| ((i * 7919 + salt * 104_729) % 1000) as f32 / 500.0 - 1.0)
            .collect()
    };
    // (m, k, n, a_trans, b_trans) for C (m × n) = op(A) · op(B).
    let mut shapes = Vec::new();
    for (l, w) in sizes.windows(2).enumerate() {
        let (din, dout) = (w[0], w[1]);
        shapes.push((rows, din, dout, false, false));
        shapes.push((din, rows, dout, true, false));
        if l > 0 {
            shapes.push((rows, dout, din, false, true));
        }
    }
    let flop: usize = shapes.iter().map(|&(m, k, n, _, _)| 2 * m * k * n).sum();
    let ops: Vec<_> = shapes
        .iter()
        .enumerate()
        .map(|(i, &(m, k, n, _, _))| (fill(m * k, i), fill(k * n, i + 50), vec![0.0f32; m * n]))
        .collect();
    let mut ops_k = ops.clone();
    let mut bt: Vec<Vec<f32>> = shapes
        .iter()
        .map(|&(_, k, n, _, _)| vec![0.0; k * n])
        .collect();
    let mut run_kernels = || {
        for (i, &(m, k, n, ta, tb)) in shapes.iter().enumerate() {
            let (a, b, c) = &mut ops_k[i];
            let b: &[f32] = if tb {
                // b holds Bᵀ (n × k): the transposed copy the input gradient makes.
                transpose(b, n, k, &mut bt[i]);
                &bt[i]
            } else {
                b
            };
            sgemm(Gemm {
                m,
                k,
                n,
                a,
                a_trans: ta,
                b,
                c,
                start: Start::Accumulate,
                post: Post::None,
            });
        }
    };
    let mut ops_m: Vec<_> = shapes
        .iter()
        .zip(&ops)
        .map(|(&(m, k, n, ta, tb), (a, b, _))| {
            let a = if ta {
                Array2::from_shape_vec((k, m), a.clone()).unwrap()
            } else {
                Array2::from_shape_vec((m, k), a.clone()).unwrap()
            };
            let b = if tb {
                Array2::from_shape_vec((n, k), b.clone()).unwrap()
            } else {
                Array2::from_shape_vec((k, n), b.clone()).unwrap()
            };
            (a, b, Array2::<f32>::zeros((m, n)))
        })
        .collect();
    let mut run_mm = || {
        for (&(_, _, _, ta, tb), (a, b, c)) in shapes.iter().zip(ops_m.iter_mut()) {
            let av = if ta { a.t() } else { a.view() };
            let bv = if tb { b.t() } else { b.view() };
            ndarray::linalg::general_mat_mul(1.0, &av, &bv, 1.0, c);
        }
    };
    let best = |run: &mut dyn FnMut()| {
        let reps = 400;
        (0..7)
            .map(|_| {
                cpu_seconds(|| {
                    for _ in 0..reps {
                        run();
                    }
                })
            })
            .fold(f64::INFINITY, f64::min)
            .recip()
            * (reps * flop) as f64
            * 1e-9
    };
    let kernels = best(&mut run_kernels);
    let mm = best(&mut run_mm);
    (kernels, mm)
}

/// Prints the epoch split, env steps/s and the update's GFLOP/s (one thread: CPU time, the
/// median of 8 epochs; two threads: wall clock, the fastest epoch).
fn report(kind: AlgoKind, threads: usize, peak: f64) {
    let mut tr = trainer(kind, threads);
    tr.run_epoch().expect("finite");
    let flop = tr.update_flop();
    let steps = tr.config().train.steps_per_epoch as f64;
    let mut epochs = Vec::new();
    // The fastest epoch by the wall clock too: some VMs advance the thread CPU clock in
    // scheduler ticks (4 ms here), coarse against a 100 ms epoch.
    let mut fastest_wall = f64::INFINITY;
    for _ in 0..8 {
        tr.run_epoch().expect("finite");
        let t = tr.last_timing();
        let phases = [t.rollout, t.update, t.other];
        fastest_wall = fastest_wall.min(phases.iter().map(|p| p.wall_s).sum::<f64>());
        let secs: Vec<f64> = if threads == 1 {
            phases.iter().map(|p| p.cpu_s.unwrap_or(p.wall_s)).collect()
        } else {
            phases.iter().map(|p| p.wall_s).collect()
        };
        epochs.push(secs);
    }
    let total = |e: &Vec<f64>| e.iter().sum::<f64>();
    epochs.sort_by(|a, b| total(a).total_cmp(&total(b)));
    let e = if threads == 1 {
        &epochs[epochs.len() / 2]
    } else {
        &epochs[0]
    };
    let (r, u, o) = (e[0], e[1], e[2]);
    let all = r + u + o;
    let gflops = flop / u * 1e-9;
    let ceiling = peak * threads as f64;
    println!(
        "{kind:?}, {threads} thread(s) [{}; load {}]: epoch {:.1} ms = {:.0} env steps/s; rollout \
         {:.1} ms ({:.0} %), update {:.1} ms ({:.0} %), other {:.1} ms ({:.0} %); update {:.1} \
         GFLOP/s = {:.0} % of {:.1} GFLOP/s ({} × peak)",
        if threads == 1 {
            "CPU time, median of 8 epochs"
        } else {
            "wall clock, fastest of 8 epochs"
        },
        loadavg(),
        1e3 * all,
        steps / all,
        1e3 * r,
        100.0 * r / all,
        1e3 * u,
        100.0 * u / all,
        1e3 * o,
        100.0 * o / all,
        gflops,
        100.0 * gflops / ceiling,
        ceiling,
        threads
    );
    if threads == 1 {
        println!(
            "{kind:?}, 1 thread(s) [wall clock, fastest of the 8 epochs]: epoch {:.1} ms = {:.0} \
             env steps/s",
            1e3 * fastest_wall,
            steps / fastest_wall
        );
    }
}

#[divan::bench(args = [1, 2], sample_count = 10, sample_size = 1)]
fn cppo_epoch_4096_steps(bencher: divan::Bencher, threads: usize) {
    let mut tr = trainer(AlgoKind::Cppo, threads);
    bencher
        .counter(divan::counter::ItemsCount::new(4096usize))
        .bench_local(|| tr.run_epoch().expect("finite"));
}

#[divan::bench(args = ["nominal", "perturbed"], sample_count = 10, sample_size = 1)]
fn robust_epoch_4096_steps(bencher: divan::Bencher, effects: &str) {
    let mut tr = Trainer::new(robust_config(effects)).expect("the robust flagship is valid");
    bencher
        .counter(divan::counter::ItemsCount::new(4096usize))
        .bench_local(|| tr.run_epoch().expect("finite"));
}

#[divan::bench(args = [1, 2], sample_count = 10, sample_size = 1)]
fn ppo_epoch_4096_steps(bencher: divan::Bencher, threads: usize) {
    let mut tr = trainer(AlgoKind::Ppo, threads);
    bencher
        .counter(divan::counter::ItemsCount::new(4096usize))
        .bench_local(|| tr.run_epoch().expect("finite"));
}
