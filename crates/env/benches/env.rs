//! Vectorised environment steps per second: [`VecEnv::step`] with 16 environments (PYB
//! physics, 8 physics steps per control step, obstacles, reward, cost, observation and the
//! automatic resets of finished episodes), on the `crossing` scenario and on `random` with 6
//! obstacles. The actions are fixed small random values (seeded), so episodes run to the
//! time limit or drift into a crash as they would early in training.
//!
//! Each iteration is 30 vectorised steps (one simulated second of all 16 environments);
//! throughput is reported in environment steps (16 per vectorised step).

use cppo_env::{EnvConfig, Scenario, VecEnv};
use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ENVS: usize = 16;
const STEPS: usize = 30;

fn main() {
    divan::main();
}

fn config(scenario: &str) -> EnvConfig {
    let mut cfg = EnvConfig::default();
    match scenario {
        "crossing" => cfg.scenario = Scenario::Crossing,
        "random" => {
            cfg.scenario = Scenario::Random;
            cfg.random.min_obstacles = 6;
            cfg.random.max_obstacles = 6;
        }
        other => panic!("unknown scenario {other}"),
    }
    cfg
}

/// Small fixed actions, one row of 4 per environment.
fn actions() -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..ENVS * 4)
        .map(|_| rng.random_range(-0.1f32..0.1))
        .collect()
}

#[divan::bench(args = ["crossing", "random"])]
fn vec_env_step(bencher: Bencher, scenario: &str) {
    let mut env = VecEnv::new(&config(scenario), ENVS, 1).unwrap();
    env.reset();
    let actions = actions();
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                env.step(black_box(&actions));
            }
            black_box(env.rewards()[0])
        });
}
