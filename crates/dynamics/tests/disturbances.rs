//! Known-answer tests of the disturbances (motor lag and rate limit, external force, per-world
//! airframes), and their agreement between one-by-one and batched stepping.

use cppo_dynamics::{
    quat_from_rpy, DroneParams, DroneState, MotorParams, Physics, SimConfig, World, HOVER_RPM,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn world_with(physics: Physics, params: DroneParams, motor: Option<MotorParams>) -> World {
    let mut cfg = SimConfig::new(physics);
    cfg.motor = motor;
    let mut w = World::new(params, cfg).unwrap();
    w.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
    w
}

#[test]
fn motor_lag_step_response_is_one_minus_exp() {
    let tau = 0.03;
    for physics in [Physics::Dyn, Physics::Pyb, Physics::PybGndDragDw] {
        let motor = MotorParams {
            tau,
            ..MotorParams::default()
        };
        let mut w = world_with(physics, DroneParams::cf2x(), Some(motor));
        let dt = w.config().dt();
        let cmd = 20000.0;
        // From standstill (last_rpm = 0 after a reset), physics step by physics step.
        for k in 1..=48 {
            w.step_physics(&[[cmd; 4]]);
            let expect = cmd * (1.0 - (-(k as f64) * dt / tau).exp());
            for r in w.drone(0).last_rpm {
                assert!(
                    (r - expect).abs() < 1e-9 * cmd,
                    "{physics} step {k}: {r} vs {expect}"
                );
            }
        }
        // Control steps sample every 8th physics step.
        let mut w = world_with(physics, DroneParams::cf2x(), Some(motor));
        for j in 1..=6 {
            w.step_control(&[[cmd; 4]]);
            let expect = cmd * (1.0 - (-(8 * j) as f64 * dt / tau).exp());
            let r = w.drone(0).last_rpm[0];
            assert!((r - expect).abs() < 1e-9 * cmd, "{physics} control {j}");
        }
    }
}

#[test]
fn motor_lag_delays_the_climb() {
    // Same command, with and without lag: the lagged drone is lower after one control step
    // (its thrust builds up), and the unlagged one matches gym-pybullet-drones' instant rotors.
    let lag = MotorParams {
        tau: 0.05,
        ..MotorParams::default()
    };
    let mut fast = world_with(Physics::Pyb, DroneParams::cf2x(), None);
    let mut slow = world_with(Physics::Pyb, DroneParams::cf2x(), Some(lag));
    // Both start at hover speed, then get a 5 % step up.
    for w in [&mut fast, &mut slow] {
        let mut s = *w.drone(0);
        s.last_rpm = [HOVER_RPM; 4];
        w.set_drone(0, s);
        w.step_control(&[[1.05 * HOVER_RPM; 4]]);
    }
    assert!(fast.drone(0).pos[2] > 1.0);
    assert!(slow.drone(0).pos[2] > 1.0);
    assert!(slow.drone(0).vel[2] < 0.6 * fast.drone(0).vel[2]);
}

/// The rotor speeds of a control step are the model's recurrence to the bit, per physics
/// step w ← u + (w − u)·e^(−dt/τ), then (with a rate limit) w + clamp(that − w, ±limit·dt):
/// for four worlds stepped together (each its own lag, so the kernel's lanes differ), with a
/// rate limit in one lane and a world without a model in another, and for one world alone.
#[test]
fn rotor_speeds_follow_the_recurrence_bit_for_bit_in_every_lane() {
    let lag = |tau: f64| MotorParams {
        tau,
        rate_limit: f64::INFINITY,
    };
    let groups: [Vec<Option<MotorParams>>; 3] = [
        vec![
            Some(lag(0.01)),
            Some(lag(0.02)),
            Some(lag(0.03)),
            Some(lag(0.045)),
        ],
        vec![
            Some(lag(0.01)),
            Some(MotorParams {
                tau: 0.02,
                rate_limit: 2.4e4,
            }),
            None,
            Some(lag(0.03)),
        ],
        vec![Some(lag(0.025))],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for models in groups {
        let mut worlds: Vec<World> = models
            .iter()
            .map(|m| {
                let mut w = world_with(Physics::Pyb, DroneParams::cf2x(), None);
                w.set_motor(*m).unwrap();
                let mut s = *w.drone(0);
                s.last_rpm = [HOVER_RPM; 4];
                w.set_drone(0, s);
                w
            })
            .collect();
        let mut expect: Vec<[f64; 4]> = vec![[HOVER_RPM; 4]; worlds.len()];
        let dt = worlds[0].config().dt();
        let substeps = worlds[0].config().substeps();
        for step in 0..30 {
            let rpm = random_rpms(worlds.len(), &mut rng);
            World::step_control_each(worlds.iter_mut().zip(rpm.iter().copied()));
            for ((e, m), u) in expect.iter_mut().zip(&models).zip(&rpm) {
                for _ in 0..substeps {
                    for i in 0..4 {
                        e[i] = match m {
                            None => u[i],
                            Some(m) => {
                                let lagged = u[i] + (e[i] - u[i]) * (-dt / m.tau).exp();
                                if m.rate_limit.is_finite() {
                                    let most = m.rate_limit * dt;
                                    e[i] + (lagged - e[i]).clamp(-most, most)
                                } else {
                                    lagged
                                }
                            }
                        };
                    }
                }
            }
            for (k, (w, e)) in worlds.iter().zip(&expect).enumerate() {
                assert_eq!(
                    w.drone(0).last_rpm,
                    *e,
                    "step {step}, world {k} ({models:?})"
                );
            }
        }
    }
}

#[test]
fn motor_rate_limit_ramps_linearly() {
    let motor = MotorParams {
        tau: 0.0,
        rate_limit: 24_000.0, // RPM/s: 100 RPM per 1/240 s step
    };
    let mut w = world_with(Physics::Pyb, DroneParams::cf2x(), Some(motor));
    for k in 1..=10 {
        w.step_physics(&[[15_000.0, 500.0, 0.0, 15_000.0]]);
        let r = w.drone(0).last_rpm;
        let ramp = 100.0 * k as f64;
        assert!((r[0] - ramp).abs() < 1e-9, "{k}: {r:?}");
        assert!((r[1] - ramp.min(500.0)).abs() < 1e-9, "{k}: {r:?}");
        assert_eq!(r[2], 0.0);
    }
}

#[test]
fn inactive_motor_model_is_bit_identical_to_none() {
    for physics in Physics::ALL {
        let mut a = world_with(physics, DroneParams::cf2x(), None);
        let mut b = world_with(physics, DroneParams::cf2x(), Some(MotorParams::default()));
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..30 {
            let r: [f64; 4] = std::array::from_fn(|_| HOVER_RPM * rng.random_range(0.95..1.05));
            a.step_control(&[r]);
            b.step_control(&[r]);
            assert_eq!(a.drone(0), b.drone(0), "{physics}");
        }
    }
}

#[test]
fn motor_validation_rejects_bad_values() {
    for (tau, rate) in [
        (-0.01, f64::INFINITY),
        (f64::NAN, 1.0),
        (0.02, 0.0),
        (0.02, -5.0),
    ] {
        let mut cfg = SimConfig::new(Physics::Pyb);
        cfg.motor = Some(MotorParams {
            tau,
            rate_limit: rate,
        });
        assert!(
            World::new(DroneParams::cf2x(), cfg).is_err(),
            "{tau} {rate}"
        );
    }
}

#[test]
fn constant_wind_force_gives_f_over_m_in_the_first_step() {
    let force = [0.004, -0.0025, 0.0015]; // N
    for physics in Physics::ALL {
        for mass_scale in [1.0, 1.2] {
            let mut p = DroneParams::cf2x();
            p.mass *= mass_scale;
            let mut calm = world_with(physics, p, None);
            let mut windy = world_with(physics, p, None);
            windy.set_external_force(0, Some(force));
            assert_eq!(windy.external_force(0), Some(force));
            let rpm = [[p.hover_rpm(); 4]];
            calm.step_physics(&rpm);
            windy.step_physics(&rpm);
            let dt = calm.config().dt();
            for i in 0..3 {
                let a = (windy.drone(0).vel[i] - calm.drone(0).vel[i]) / dt;
                let expect = force[i] / p.mass;
                assert!(
                    (a - expect).abs() < 1e-9,
                    "{physics} ×{mass_scale} axis {i}: {a} vs {expect}"
                );
            }
        }
    }
}

#[test]
fn zero_external_force_removed_is_bit_identical() {
    let mut a = world_with(Physics::PybDrag, DroneParams::cf2x(), None);
    let mut b = world_with(Physics::PybDrag, DroneParams::cf2x(), None);
    b.set_external_force(0, Some([0.01, 0.0, 0.0]));
    b.set_external_force(0, None);
    for _ in 0..10 {
        a.step_control(&[[HOVER_RPM * 1.01; 4]]);
        b.step_control(&[[HOVER_RPM * 1.01; 4]]);
    }
    assert_eq!(a.drone(0), b.drone(0));
}

#[test]
fn hover_rpm_scales_with_sqrt_mass_and_holds_the_heavier_drone() {
    let nominal = DroneParams::cf2x();
    for scale in [0.8, 0.9, 1.1, 1.2] {
        let mut p = nominal;
        p.mass *= scale;
        let ratio = p.hover_rpm() / nominal.hover_rpm();
        assert!((ratio - f64::sqrt(scale)).abs() < 1e-12, "{scale}: {ratio}");
        // The scaled airframe hovers at its own hover RPM, and sinks (or climbs) at the
        // nominal one.
        let mut own = world_with(Physics::Pyb, p, None);
        let mut nom = world_with(Physics::Pyb, p, None);
        for _ in 0..30 {
            own.step_control(&[[p.hover_rpm(); 4]]);
            nom.step_control(&[[HOVER_RPM; 4]]);
        }
        assert!((own.drone(0).pos[2] - 1.0).abs() < 1e-9, "{scale}");
        let dz = nom.drone(0).pos[2] - 1.0;
        assert!(
            dz.signum() == (1.0 - scale).signum() && dz.abs() > 0.05,
            "{scale}: {dz}"
        );
    }
}

/// Airframes with every parameter of the spread changed.
fn random_params(rng: &mut ChaCha8Rng) -> DroneParams {
    let mut p = DroneParams::cf2x();
    let mut f = || rng.random_range(0.85..1.15);
    p.mass *= f();
    p.inertia = p.inertia.map(|j| j * f());
    p.kf *= f();
    p.km *= f();
    let arm = f();
    p.arm *= arm;
    p.prop_pos = p.prop_pos.map(|v| v.map(|x| x * arm));
    p
}

/// Seven one-drone worlds, each with its own airframe; with `extras`, each with its own rotor
/// model (lags of 0-30 ms, one with a rate limit, one without a model: worlds drawn per
/// episode) and wind. Starts from the floor (tilted, so that it tips over) up to 1.8 m.
fn mixed_worlds(physics: Physics, extras: bool, rng: &mut ChaCha8Rng) -> Vec<World> {
    (0..7)
        .map(|i| {
            let motor = (extras && i != 3).then_some(MotorParams {
                tau: 0.005 * i as f64,
                rate_limit: if i == 5 { 2.0e6 } else { f64::INFINITY },
            });
            let mut w = world_with(physics, DroneParams::cf2x(), None);
            w.set_motor(motor).unwrap();
            w.set_params(random_params(rng));
            let mut s = *w.drone(0);
            s.pos = [0.1 * i as f64, 0.0, 0.02 + 0.3 * i as f64];
            s.quat = quat_from_rpy([0.3 * (i % 2) as f64, -0.1, 0.2 * i as f64]);
            s.last_rpm = [HOVER_RPM; 4];
            w.set_drone(0, s);
            if extras {
                w.set_external_force(0, Some([0.002 * i as f64, -0.001, 0.0005]));
            }
            w
        })
        .collect()
}

fn random_rpms(n: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 4]> {
    (0..n)
        .map(|_| std::array::from_fn(|_| HOVER_RPM * rng.random_range(0.9..1.1)))
        .collect()
}

#[test]
fn batched_worlds_with_different_airframes_match_one_by_one() {
    for physics in Physics::ALL {
        for extras in [false, true] {
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let mut worlds = mixed_worlds(physics, extras, &mut rng);
            let mut single = worlds.clone();
            let mut contacts = 0;
            for step in 0..40 {
                let rpm = random_rpms(worlds.len(), &mut rng);
                World::step_control_each(worlds.iter_mut().zip(rpm.iter().copied()));
                for (w, r) in single.iter_mut().zip(&rpm) {
                    w.step_control(&[*r]);
                }
                for (i, (a, b)) in worlds.iter().zip(&single).enumerate() {
                    assert_eq!(a.drone(0), b.drone(0), "{physics} {extras} step {step} {i}");
                    contacts += a.drone(0).contact;
                }
            }
            if physics.is_pyb() {
                assert!(contacts > 0, "{physics}: the floor was never touched");
            }
        }
    }
}

/// The kernels compiled for AVX2 + FMA (where the CPU has them) and for the x86-64 baseline
/// give the same bits, in every mode, batched and alone, with floor contact and every
/// disturbance.
#[test]
fn portable_and_simd_kernels_agree_bit_for_bit() {
    for physics in Physics::ALL {
        for extras in [false, true] {
            let run = |portable: bool| {
                cppo_dynamics::set_portable_kernels(portable);
                let mut rng = ChaCha8Rng::seed_from_u64(21);
                let mut worlds = mixed_worlds(physics, extras, &mut rng);
                let mut trace = Vec::new();
                for _ in 0..60 {
                    let rpm = random_rpms(worlds.len(), &mut rng);
                    World::step_control_each(worlds.iter_mut().zip(rpm.iter().copied()));
                    worlds[6].step_physics(&rpm[6..]);
                    trace.extend(worlds.iter().map(|w| *w.drone(0)));
                }
                cppo_dynamics::set_portable_kernels(false);
                trace
            };
            let (simd, portable) = (run(false), run(true));
            for (k, (a, b)) in simd.iter().zip(&portable).enumerate() {
                let bits = |s: &DroneState| {
                    let v = [s.pos, s.vel, s.ang_vel, s.body_rates];
                    (
                        v.map(|x| x.map(f64::to_bits)),
                        s.quat.map(f64::to_bits),
                        s.contact,
                    )
                };
                assert_eq!(bits(a), bits(b), "{physics} {extras}: state {k}");
            }
        }
    }
}

#[test]
fn set_params_changes_the_physics_and_back() {
    let mut a = world_with(Physics::Pyb, DroneParams::cf2x(), None);
    let b = a.clone();
    let mut heavy = DroneParams::cf2x();
    heavy.mass *= 1.1;
    a.set_params(heavy);
    assert_eq!(a.params().mass, heavy.mass);
    assert_eq!(b.params().mass, DroneParams::cf2x().mass);
    a.set_params(DroneParams::cf2x());
    let mut b = b;
    for _ in 0..5 {
        a.step_control(&[[HOVER_RPM * 1.02; 4]]);
        b.step_control(&[[HOVER_RPM * 1.02; 4]]);
    }
    assert_eq!(a.drone(0), b.drone(0));
}

/// `set_params` keeps the floor's collision mesh when the collision body is unchanged and
/// rebuilds it when it is not: either way, a tilted drone dropped onto the floor moves as in a
/// world built with the new parameters, to the bit.
#[test]
fn set_params_is_a_world_built_with_those_params() {
    let mut heavy = DroneParams::cf2x();
    heavy.mass *= 1.1;
    heavy.arm *= 0.95;
    let mut wide = heavy;
    wide.collision_radius *= 1.5;
    wide.collision_height *= 0.7;
    let start = DroneState::new(
        [0.0, 0.0, 0.08],
        quat_from_rpy([0.3, -0.2, 0.1]),
        [0.0, 0.0, -0.5],
        [0.0; 3],
    );
    for to in [heavy, wide] {
        let mut changed = world_with(Physics::Pyb, DroneParams::cf2x(), None);
        changed.set_drone(0, start);
        let shared = changed.clone(); // the setup is shared: set_params must not touch it
        changed.set_params(to);
        assert_eq!(*shared.params(), DroneParams::cf2x());
        let mut built = world_with(Physics::Pyb, to, None);
        built.set_drone(0, start);
        let mut touched = false;
        for _ in 0..30 {
            changed.step_control(&[[0.2 * HOVER_RPM; 4]]);
            built.step_control(&[[0.2 * HOVER_RPM; 4]]);
            assert_eq!(changed.drone(0), built.drone(0));
            touched |= changed.drone(0).contact > 0;
        }
        assert!(touched, "the drone reached the floor");
    }
}

#[test]
fn set_motor_is_a_world_built_with_that_motor() {
    let lag = MotorParams {
        tau: 0.04,
        rate_limit: 3.0e5,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let cmds: Vec<[f64; 4]> = (0..40)
        .map(|_| std::array::from_fn(|_| HOVER_RPM * rng.random_range(0.95..1.05)))
        .collect();
    for physics in [Physics::Dyn, Physics::Pyb] {
        for (from, to) in [(Some(lag), None), (None, Some(lag))] {
            let mut changed = world_with(physics, DroneParams::cf2x(), from);
            let shared = changed.clone(); // the setup is shared: set_motor must not touch it
            changed.set_motor(to).unwrap();
            assert_eq!(changed.config().motor, to);
            assert_eq!(shared.config().motor, from);
            let mut built = world_with(physics, DroneParams::cf2x(), to);
            for c in &cmds {
                changed.step_control(&[*c]);
                built.step_control(&[*c]);
                assert_eq!(changed.drone(0), built.drone(0), "{physics}");
            }
        }
    }
    // An inactive model is stored as none; an invalid one is refused and changes nothing.
    let mut w = world_with(Physics::Pyb, DroneParams::cf2x(), Some(lag));
    w.set_motor(Some(MotorParams::default())).unwrap();
    assert_eq!(w.config().motor, None);
    let bad = MotorParams {
        tau: f64::NAN,
        ..lag
    };
    assert!(w.set_motor(Some(bad)).is_err());
    assert_eq!(w.config().motor, None);
}
