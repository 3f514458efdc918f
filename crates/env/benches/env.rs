//! Vectorised environment steps per second: [`VecEnv::step`] with 16 environments (PYB
//! physics, 8 physics steps per control step, obstacles, reward, cost, observation and the
//! automatic resets of finished episodes), on the `crossing` scenario and on `random` with 6
//! obstacles. The actions are fixed small random values (seeded), so episodes run to the
//! time limit or drift into a crash as they would early in training.
//!
//! Each iteration is 30 vectorised steps (one simulated second of all 16 environments);
//! throughput is reported in environment steps (16 per vectorised step).
//!
//! `vec_env_step_perturbed` is `vec_env_step` on `crossing` with every robustness effect of
//! `configs/cppo-robust.toml` on (motor lag, action delay, airframe spread, wind with gusts,
//! observation noise): its cost over `vec_env_step` is the price of robust training, and
//! `vec_env_step_one_effect` turns the effects on one at a time to show where it goes.
//!
//! `vec_env_step_hovering` flies the drones instead: every step's actions come from a PD
//! position and attitude controller on the observations (written here, `hover_actions`), so
//! the episodes last their 240 steps as a trained policy's do, on the robust flagship's task
//! (`configs/cppo-robust.toml` without or with its `[env.perturb]` effects: ±25 % authority,
//! the last two actions, the disturbance observer and the action delay observed, no end at the
//! goal). Fixed actions make heavier drones sink
//! into floor crashes and resets that a trained policy does not have; this is the price of the
//! effects in flight. The controller subtracts the observed disturbance estimate from its
//! commanded acceleration, so heavy drones hold their height: no crash in 160 episodes with
//! every effect on. `hover_controller` times the controller alone (the same in every variant).
//!
//! `vec_env_step_flying` sends the same controller along a trained policy's path on `crossing`
//! (start, beside the sphere, goal in 6 s, then held: every episode reaches the goal, none
//! crashes): the attitude of flight instead of an exact hover, whose angles of ~1e-10 rad take
//! libm's shortcuts in the trigonometry of the observer and so flatter the nominal variant.
//! `flying_controller` times its controller alone, to be taken out of both variants.
//!
//! `step_many` does the same work as `vec_env_step` (same episodes, same automatic resets) with
//! [`NavEnv::step_many`], which steps the physics of four environments at a time; it is what
//! `VecEnv::step` achieves once it calls `NavEnv::step_many`.
//!
//! `step_many_random_actions` is the Python benchmark's workload (`python/benchmarks/bench_env.py`,
//! the vector env's step without the Python layer): 64 environments on `crossing`, actions drawn
//! uniformly from [−1, 1] (a pool of 256 batches, cycled), so the drones tumble into tilt and
//! floor crashes after about 27 steps and are reset.
//!
//! `random_reset` times one episode start on `random` (1–6 obstacles, a new layout each),
//! plain, with `obs.waypoint` (one path search per layout) and with both `obs.waypoint` and
//! `reward.distance = "safe_path"` (two more searches): the price of the path options per
//! episode.

use cppo_env::{stream_rng, EnvConfig, NavEnv, RewardDistance, Scenario, StepInfo, VecEnv};
use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use rand::{Rng, RngCore, SeedableRng};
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
        .map(|_| rng.random_range(-0.05f32..0.05))
        .collect()
}

/// `STEPS` steps of `ENVS` environments of `cfg` with automatic resets, per sample.
fn bench_vec_env(bencher: Bencher, cfg: &EnvConfig) {
    let mut env = VecEnv::new(cfg, ENVS, 1).unwrap();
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

#[divan::bench(args = ["crossing", "random"])]
fn vec_env_step(bencher: Bencher, scenario: &str) {
    bench_vec_env(bencher, &config(scenario));
}

/// `crossing` with the perturbations of `configs/cppo-robust.toml`.
fn perturbed() -> EnvConfig {
    let mut cfg = config("crossing");
    let p = &mut cfg.perturb;
    p.motor.tau = 0.0;
    p.motor.tau_max = 0.03;
    p.action_delay = 0;
    // The flagship draws 0-2 steps; with two the hand-tuned PD controller of
    // `vec_env_step_hovering` crashes (154 episodes of 680), and the delay's ring buffer
    // costs the same at any length.
    p.action_delay_max = 1;
    p.airframe.mass_spread = 0.2;
    p.airframe.inertia_spread = 0.2;
    p.airframe.kf_spread = 0.1;
    p.airframe.km_spread = 0.1;
    p.airframe.arm_spread = 0.02;
    p.wind.speed = 1.0;
    p.wind.speed_spread = 1.0;
    p.wind.gust_sigma = 0.3;
    p.obs_noise.pos = 0.01;
    p.obs_noise.rpy = 0.01;
    p.obs_noise.vel = 0.03;
    p.obs_noise.rate = 0.02;
    p.obs_noise.bias_pos = 0.01;
    cfg
}

#[divan::bench]
fn vec_env_step_perturbed(bencher: Bencher) {
    bench_vec_env(bencher, &perturbed());
}

/// `crossing` with one effect of [`perturbed`] alone: where the price of robust training goes.
fn perturbed_only(effect: &str) -> EnvConfig {
    let all = perturbed().perturb;
    let mut cfg = config("crossing");
    let p = &mut cfg.perturb;
    match effect {
        "motor" => p.motor = all.motor,
        "delay" => (p.action_delay, p.action_delay_max) = (all.action_delay, all.action_delay_max),
        "airframe" => p.airframe = all.airframe,
        "wind" => p.wind = all.wind,
        "noise" => p.obs_noise = all.obs_noise,
        other => panic!("unknown effect {other}"),
    }
    cfg
}

#[divan::bench(args = ["motor", "delay", "airframe", "wind", "noise"])]
fn vec_env_step_one_effect(bencher: Bencher, effect: &str) {
    bench_vec_env(bencher, &perturbed_only(effect));
}

/// The robust flagship's task (`configs/cppo-robust.toml`) without its perturbations.
fn robust_task() -> EnvConfig {
    let mut cfg = config("crossing");
    cfg.action_scale = 0.25;
    cfg.obs.last_actions = 2;
    cfg.obs.disturbance = true;
    cfg.obs.action_delay = true;
    cfg.termination.terminate_on_goal = false;
    cfg
}

/// The robust task with none, all or one of the effects of [`perturbed`].
fn robust_task_with(effects: &str) -> EnvConfig {
    let mut cfg = robust_task();
    cfg.perturb = match effects {
        "nominal" => cfg.perturb,
        "perturbed" => perturbed().perturb,
        one => perturbed_only(one).perturb,
    };
    cfg
}

/// Where the `obs.disturbance` estimate is in the observation.
fn disturbance_index(cfg: &EnvConfig) -> usize {
    cppo_env::obs_layout(cfg)
        .iter()
        .position(|n| n == "disturbance_ax")
        .expect("the robust task observes the disturbance")
}

/// CF2X mixer rows (gym-pybullet-drones' DSLPIDControl): rotor i's share of the roll, pitch
/// and yaw torques.
const MIXER: [[f64; 3]; 4] = [
    [-0.5, -0.5, -1.0],
    [-0.5, 0.5, 1.0],
    [0.5, 0.5, -1.0],
    [0.5, -0.5, 1.0],
];

/// Actions that hold each drone at (0, 0, 1): a PD controller from position and velocity to
/// a tilt and a collective thrust, and from the attitude to mixed torques, on the observed
/// state (rows of `d` entries, the 12 kinematic ones first), minus the `obs.disturbance`
/// estimate at `disturbance` (a disturbance-observer controller: it holds its height on a
/// heavier drone). Gains found by hand, per 0.15 of action authority (`scale`).
fn hover_actions(obs: &[f32], d: usize, scale: f64, disturbance: usize, out: &mut [f32]) {
    const TARGET: [f64; 3] = [0.0, 0.0, 1.0];
    track_actions(obs, d, scale, disturbance, |_| TARGET, out);
}

/// [`hover_actions`] towards a target per drone (`target(i)` for drone `i`).
fn track_actions(
    obs: &[f32],
    d: usize,
    scale: f64,
    disturbance: usize,
    target: impl Fn(usize) -> [f64; 3],
    out: &mut [f32],
) {
    const G: f64 = 9.8;
    let (k_att, k_rate) = (0.15 / scale, 0.0225 / scale);
    for (n, (o, a)) in obs.chunks_exact(d).zip(out.chunks_exact_mut(4)).enumerate() {
        let o = |i: usize| f64::from(o[i]);
        let t = target(n);
        let acc = [0, 1, 2].map(|i| 2.0 * (t[i] - o(i)) - 2.0 * o(6 + i) - o(disturbance + i));
        let collective = (((G + acc[2]) / G).max(0.3).sqrt() - 1.0) / scale;
        let roll = (-acc[1] / G).clamp(-0.3, 0.3);
        let pitch = (acc[0] / G).clamp(-0.3, 0.3);
        let torque = [
            k_att * (roll - o(3)) - k_rate * o(9),
            k_att * (pitch - o(4)) - k_rate * o(10),
            0.3 * (k_att * -o(5) - k_rate * o(11)),
        ];
        for (ai, row) in a.iter_mut().zip(MIXER) {
            *ai =
                (collective + row[0] * torque[0] + row[1] * torque[1] + row[2] * torque[2]) as f32;
        }
    }
}

/// The robust task with `effects` ([`robust_task_with`]), 16 environments after their reset,
/// the observation length and where the disturbance estimate is in it.
fn robust_env(effects: &str) -> (EnvConfig, VecEnv, usize, usize) {
    let cfg = robust_task_with(effects);
    let mut env = VecEnv::new(&cfg, ENVS, 1).unwrap();
    env.reset();
    let d = env.obs_dim();
    let dist = disturbance_index(&cfg);
    (cfg, env, d, dist)
}

#[divan::bench(args = ["nominal", "perturbed", "motor", "delay", "airframe", "wind", "noise"])]
fn vec_env_step_hovering(bencher: Bencher, effects: &str) {
    let (cfg, mut env, d, dist) = robust_env(effects);
    let mut actions = vec![0.0f32; ENVS * 4];
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                hover_actions(env.observations(), d, cfg.action_scale, dist, &mut actions);
                env.step(black_box(&actions));
            }
            black_box(env.rewards()[0])
        });
}

/// Where a drone of `vec_env_step_flying` is sent `step` control steps into its episode: from
/// the start (0, 0, 1) around the sphere (centre (1, 0, 1), radius 0.2) by (1, 0.5, 1) to the
/// goal (2, 0, 1) in 6 s, then held there: a trained policy's path on `crossing`.
fn flight_target(step: u32) -> [f64; 3] {
    let s = (f64::from(step) / 180.0).min(1.0);
    let (a, b, u) = if s < 0.5 {
        ([0.0, 0.0, 1.0], [1.0, 0.5, 1.0], 2.0 * s)
    } else {
        ([1.0, 0.5, 1.0], [2.0, 0.0, 1.0], 2.0 * s - 1.0)
    };
    [0, 1, 2].map(|i| a[i] + u * (b[i] - a[i]))
}

/// The actions of `vec_env_step_flying`: drone `i` tracks `flight_target(steps[i])`.
fn flying_actions(
    obs: &[f32],
    d: usize,
    cfg: &EnvConfig,
    dist: usize,
    steps: &[u32],
    out: &mut [f32],
) {
    let target = |i: usize| flight_target(steps[i]);
    track_actions(obs, d, cfg.action_scale, dist, target, out);
}

/// Each drone's step in its episode after a step with `infos` (0 after an episode's end, and
/// after the horizon of 240 steps).
fn advance_steps(steps: &mut [u32], infos: &[StepInfo]) {
    for (n, info) in steps.iter_mut().zip(infos) {
        let ended = info.terminated || info.truncated || *n + 1 >= 240;
        *n = if ended { 0 } else { *n + 1 };
    }
}

/// `vec_env_step_hovering`, but each drone flies `flight_target`'s path to the goal, tilting
/// as it goes: the attitude (and so the trigonometry of the disturbance observer and the
/// observation) is that of flight, not of an exact hover. No crash in 160 episodes with
/// every effect on.
#[divan::bench(args = ["nominal", "perturbed", "motor", "delay", "airframe", "wind", "noise"])]
fn vec_env_step_flying(bencher: Bencher, effects: &str) {
    let (cfg, mut env, d, dist) = robust_env(effects);
    let mut actions = vec![0.0f32; ENVS * 4];
    let mut steps = [0u32; ENVS];
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                flying_actions(env.observations(), d, &cfg, dist, &steps, &mut actions);
                env.step(black_box(&actions));
                advance_steps(&mut steps, env.infos());
            }
            black_box(env.rewards()[0])
        });
}

#[divan::bench]
fn hover_controller(bencher: Bencher) {
    let (cfg, env, d, dist) = robust_env("perturbed");
    let obs = env.observations().to_vec();
    let mut actions = vec![0.0f32; ENVS * 4];
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                hover_actions(black_box(&obs), d, cfg.action_scale, dist, &mut actions);
            }
            black_box(actions[0])
        });
}

/// The controller of `vec_env_step_flying` alone (targets and step counters included): what
/// that bench times besides the environment, to subtract from both of its variants.
#[divan::bench]
fn flying_controller(bencher: Bencher) {
    let (cfg, env, d, dist) = robust_env("perturbed");
    let obs = env.observations().to_vec();
    let infos = env.infos().to_vec();
    let mut actions = vec![0.0f32; ENVS * 4];
    let mut steps = [0u32; ENVS];
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                flying_actions(black_box(&obs), d, &cfg, dist, &steps, &mut actions);
                advance_steps(&mut steps, black_box(&infos));
            }
            black_box(actions[0])
        });
}

#[divan::bench(args = ["crossing", "random"])]
fn step_many(bencher: Bencher, scenario: &str) {
    // The environments and episode seeds of `VecEnv::new(cfg, 16, 1)` after its reset.
    let mut venv = VecEnv::new(&config(scenario), ENVS, 1).unwrap();
    venv.reset();
    let mut envs: Vec<NavEnv> = venv.envs().to_vec();
    let mut seeders: Vec<ChaCha8Rng> = (0..ENVS as u64)
        .map(|i| {
            let mut r = stream_rng(1, i);
            r.next_u64();
            r
        })
        .collect();
    let d = venv.obs_dim();
    let mut obs = venv.observations().to_vec();
    let mut infos = vec![StepInfo::default(); ENVS];
    let actions = actions();
    bencher
        .counter(ItemsCount::new(ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                NavEnv::step_many(&mut envs, black_box(&actions), &mut obs, &mut infos);
                for (i, info) in infos.iter().enumerate() {
                    if info.terminated || info.truncated {
                        let s = seeders[i].next_u64();
                        envs[i].reset(s, &mut obs[i * d..(i + 1) * d]);
                    }
                }
            }
            black_box(obs[0])
        });
}

/// Environments of the Python benchmark's vector env.
const PY_ENVS: usize = 64;

#[divan::bench]
fn step_many_random_actions(bencher: Bencher) {
    let cfg = config("crossing");
    let env = NavEnv::new(&cfg).unwrap();
    let d = env.obs_dim();
    let mut envs = vec![env; PY_ENVS];
    let mut seeders: Vec<ChaCha8Rng> = (0..PY_ENVS as u64).map(|i| stream_rng(i, 0)).collect();
    let mut obs = vec![0.0f32; PY_ENVS * d];
    for (i, e) in envs.iter_mut().enumerate() {
        let s = seeders[i].next_u64();
        e.reset(s, &mut obs[i * d..(i + 1) * d]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let pool: Vec<f32> = (0..256 * PY_ENVS * 4)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let mut infos = vec![StepInfo::default(); PY_ENVS];
    let mut t = 0;
    bencher
        .counter(ItemsCount::new(PY_ENVS * STEPS))
        .bench_local(|| {
            for _ in 0..STEPS {
                let b = t % 256 * PY_ENVS * 4;
                t += 1;
                let actions = &pool[b..b + PY_ENVS * 4];
                NavEnv::step_many(&mut envs, black_box(actions), &mut obs, &mut infos);
                for (i, info) in infos.iter().enumerate() {
                    if info.terminated || info.truncated {
                        let s = seeders[i].next_u64();
                        envs[i].reset(s, &mut obs[i * d..(i + 1) * d]);
                    }
                }
            }
            black_box(obs[0])
        });
}

#[divan::bench(args = ["plain", "waypoint", "waypoint+safe_path"])]
fn random_reset(bencher: Bencher, options: &str) {
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.obs.waypoint = options != "plain";
    if options == "waypoint+safe_path" {
        cfg.reward.distance = RewardDistance::SafePath;
    }
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0f32; env.obs_dim()];
    let mut seed = 0u64;
    bencher.bench_local(|| {
        seed += 1;
        env.reset(black_box(seed), &mut obs);
        black_box(obs[0])
    });
}
