//! Control steps per second for each physics mode: 240 Hz physics, 30 Hz control (8 physics
//! steps per control step), floor on for the PYB modes as by default.
//!
//! Each iteration flies one second (30 control steps) of a gentle random command from a fresh
//! reset at z = 1 m, tilted and spinning slightly so that every code path (including the sine
//! branch of the exponential map) runs; throughput is reported in control steps (of one
//! drone).
//!
//! - `control_step`: one drone. Bound by the latency of one physics step's dependency chain
//!   (see the crate docs, "Performance").
//! - `control_step_8_drones_pyb`: eight independent drones in one world, stepped in lanes.
//! - `control_step_each_16_worlds`: sixteen one-drone worlds (as the 16 environments of a
//!   vectorised env) through `World::step_control_each`, stepped in lanes.
//! - `control_step_each_16_worlds_portable`: the same with the kernels for the x86-64 baseline
//!   (`set_portable_kernels`), where the default runs them compiled for AVX2 + FMA.

use cppo_dynamics::{quat_from_rpy, DroneParams, DroneState, Physics, SimConfig, World, HOVER_RPM};
use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 30;

fn main() {
    divan::main();
}

#[divan::bench(args = Physics::ALL.map(|p| p.name()))]
fn control_step(bencher: Bencher, mode: &str) {
    let physics: Physics = mode.parse().unwrap();
    let mut world = World::new(DroneParams::cf2x(), SimConfig::new(physics)).unwrap();
    let start = DroneState::new(
        [0.0, 0.0, 1.0],
        quat_from_rpy([0.02, -0.01, 0.3]),
        [0.1, 0.0, 0.0],
        [0.3, -0.2, 0.5],
    );
    world.add_drone(start);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cmds: Vec<[f64; 4]> = (0..STEPS)
        .map(|_| std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.002 * rng.random_range(-1.0..1.0))))
        .collect();
    bencher.counter(ItemsCount::new(STEPS)).bench_local(|| {
        world.set_drone(0, start);
        for c in &cmds {
            world.step_control(black_box(std::slice::from_ref(c)));
        }
        black_box(world.drone(0).pos)
    });
}

/// Eight independent drones in one world (PYB, no interaction): the out-of-order core overlaps
/// their dependency chains, so throughput per drone is higher than with one drone per world.
#[divan::bench]
fn control_step_8_drones_pyb(bencher: Bencher) {
    const N: usize = 8;
    let mut world = World::new(DroneParams::cf2x(), SimConfig::new(Physics::Pyb)).unwrap();
    let starts: Vec<DroneState> = (0..N)
        .map(|i| {
            DroneState::new(
                [i as f64, 0.0, 1.0],
                quat_from_rpy([0.02, -0.01, 0.3 + 0.1 * i as f64]),
                [0.1, 0.0, 0.0],
                [0.3, -0.2, 0.5],
            )
        })
        .collect();
    for s in &starts {
        world.add_drone(*s);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let cmds: Vec<[[f64; 4]; N]> = (0..STEPS)
        .map(|_| {
            std::array::from_fn(|_| {
                std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.002 * rng.random_range(-1.0..1.0)))
            })
        })
        .collect();
    bencher.counter(ItemsCount::new(STEPS * N)).bench_local(|| {
        for (i, s) in starts.iter().enumerate() {
            world.set_drone(i, *s);
        }
        for c in &cmds {
            world.step_control(black_box(c));
        }
        black_box(world.drone(0).pos)
    });
}

/// Sixteen clones of a one-drone world, one control step each per `World::step_control_each`
/// call: the per-core throughput of the environments of a vectorised env.
#[divan::bench(args = Physics::ALL.map(|p| p.name()))]
fn control_step_each_16_worlds(bencher: Bencher, mode: &str) {
    sixteen_worlds(bencher, mode);
}

#[divan::bench(args = Physics::ALL.map(|p| p.name()))]
fn control_step_each_16_worlds_portable(bencher: Bencher, mode: &str) {
    cppo_dynamics::set_portable_kernels(true);
    sixteen_worlds(bencher, mode);
    cppo_dynamics::set_portable_kernels(false);
}

fn sixteen_worlds(bencher: Bencher, mode: &str) {
    const N: usize = 16;
    let physics: Physics = mode.parse().unwrap();
    let proto = World::new(DroneParams::cf2x(), SimConfig::new(physics)).unwrap();
    let starts: Vec<DroneState> = (0..N)
        .map(|i| {
            DroneState::new(
                [0.0, 0.0, 1.0],
                quat_from_rpy([0.02, -0.01, 0.3 + 0.1 * i as f64]),
                [0.1, 0.0, 0.0],
                [0.3, -0.2, 0.5],
            )
        })
        .collect();
    let mut worlds: Vec<World> = starts
        .iter()
        .map(|s| {
            let mut w = proto.clone();
            w.add_drone(*s);
            w
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let cmds: Vec<[[f64; 4]; N]> = (0..STEPS)
        .map(|_| {
            std::array::from_fn(|_| {
                std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.002 * rng.random_range(-1.0..1.0)))
            })
        })
        .collect();
    bencher.counter(ItemsCount::new(STEPS * N)).bench_local(|| {
        for (w, s) in worlds.iter_mut().zip(&starts) {
            w.set_drone(0, *s);
        }
        for c in &cmds {
            World::step_control_each(worlds.iter_mut().zip(black_box(c).iter().copied()));
        }
        black_box(worlds[0].drone(0).pos)
    });
}
