//! End-to-end training throughput at the default settings (observation 33, 64×64 tanh actor
//! and two critics, 4096 steps per epoch on 16 environments, 10 update epochs of minibatch
//! 64): one epoch (rollout + update) per iteration. Divide 4096 by the time per iteration
//! for env steps per second. The KL early stop is off so that every iteration does the full
//! update (the worst case); `cppo train` prints the real figure of a run.

use cppo_algo::{AlgoKind, ExperimentConfig, Trainer};

fn main() {
    divan::main();
}

fn trainer(kind: AlgoKind) -> Trainer {
    let mut cfg = ExperimentConfig::default();
    cfg.algo.kind = kind;
    cfg.algo.target_kl = 0.0;
    cfg.train.epochs = usize::MAX / 2;
    cfg.train.wall_clock = false;
    Trainer::new(cfg).expect("default config is valid")
}

#[divan::bench(args = [AlgoKind::Ppo, AlgoKind::Cppo], sample_count = 10, sample_size = 1)]
fn epoch_4096_steps(bencher: divan::Bencher, kind: AlgoKind) {
    let mut tr = trainer(kind);
    bencher
        .counter(divan::counter::ItemsCount::new(4096usize))
        .bench_local(|| tr.run_epoch().expect("finite"));
}
