//! End-to-end training throughput at the default settings (observation 33, 64×64 tanh actor
//! and two critics, 4096 steps per epoch on 16 environments, 10 update epochs of minibatch
//! 64): one epoch (rollout + update) per iteration, on 1 and 2 threads (`train.threads`).
//! The counter is env steps, so divan's `item/s` column is env steps per second. The KL early
//! stop is off so that every iteration does the full update (the worst case); `cppo train`
//! prints the real figure of a run.
//!
//! After the benchmarks, the split of an epoch (rollout / update / rest) is printed for each
//! configuration: the fastest of 10 epochs with the wall clock on.

use cppo_algo::{AlgoKind, ExperimentConfig, Trainer};

fn main() {
    divan::main();
    for kind in [AlgoKind::Cppo, AlgoKind::Ppo] {
        for threads in [1, 2] {
            split(kind, threads);
        }
    }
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

/// Prints the fastest epoch's rollout and update seconds.
fn split(kind: AlgoKind, threads: usize) {
    let mut cfg = config(kind, threads);
    cfg.train.wall_clock = true;
    let mut tr = Trainer::new(cfg).expect("default config is valid");
    let mut best: Option<(f64, f64, f64)> = None;
    for _ in 0..10 {
        let m = tr.run_epoch().expect("finite");
        let epoch = 4096.0 / m.steps_per_s;
        if best.is_none_or(|b| epoch < b.0) {
            best = Some((epoch, m.rollout_s, m.update_s));
        }
    }
    let (e, r, u) = best.expect("ten epochs ran");
    println!(
        "{kind:?} {threads} thread(s): epoch {:.1} ms = {:.0} env steps/s; rollout {:.1} ms ({:.0} %), \
         update incl. GAE and multiplier {:.1} ms ({:.0} %)",
        1e3 * e,
        4096.0 / e,
        1e3 * r,
        100.0 * r / e,
        1e3 * u,
        100.0 * u / e
    );
}

#[divan::bench(args = [1, 2], sample_count = 10, sample_size = 1)]
fn cppo_epoch_4096_steps(bencher: divan::Bencher, threads: usize) {
    let mut tr = trainer(AlgoKind::Cppo, threads);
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
