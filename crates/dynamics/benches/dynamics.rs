//! Control steps per second for each physics mode: one drone, 240 Hz physics, 30 Hz control
//! (8 physics steps per control step), floor on for the PYB modes as by default.
//!
//! Each iteration flies one second (30 control steps) of a gentle random command from a fresh
//! reset at z = 1 m, tilted and spinning slightly so that every code path (including the sine
//! branch of the exponential map) runs; throughput is reported in control steps.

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
