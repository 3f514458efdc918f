//! Integration tests: replay of the gym-pybullet-drones reference trajectories, physical
//! invariants, and the floor model.

use std::collections::BTreeMap;
use std::path::PathBuf;

use cppo_dynamics::{
    euler_from_quat, quat_from_rpy, DroneParams, DroneState, FloorParams, Physics, SimConfig,
    World, HOVER_RPM,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------------------------------------
// Reference files
// ---------------------------------------------------------------------------------------------

/// The gym-pybullet-drones recordings shipped with the crate (`tests/data/gpd`). A missing
/// folder fails the tests: the bit-exactness claim must never pass vacuously.
fn reference_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/gpd");
    assert!(
        dir.join("README.md").is_file(),
        "reference folder {} is missing: it ships with the repository",
        dir.display()
    );
    dir
}

/// One reference CSV: column name → index, and the rows.
struct Table {
    cols: BTreeMap<String, usize>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn read(path: &std::path::Path) -> Table {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let cols = lines
            .next()
            .unwrap()
            .split(',')
            .enumerate()
            .map(|(i, c)| (c.to_string(), i))
            .collect();
        let rows = lines
            .filter(|l| !l.is_empty())
            .map(|l| l.split(',').map(|c| c.parse::<f64>().unwrap()).collect())
            .collect();
        Table { cols, rows }
    }

    fn get<const N: usize>(&self, row: usize, names: [&str; N]) -> [f64; N] {
        names.map(|n| self.rows[row][self.cols[n]])
    }
}

/// (physics, ctrl_hz) from `<case>_<physics>_ctrl<hz>.csv`.
fn parse_name(name: &str) -> (Physics, u32) {
    let stem = name.strip_suffix(".csv").unwrap();
    let (head, hz) = stem.rsplit_once("_ctrl").unwrap();
    let mut modes = Physics::ALL;
    modes.sort_by_key(|p| std::cmp::Reverse(p.name().len()));
    let physics = modes
        .into_iter()
        .find(|p| head.ends_with(&format!("_{}", p.name())))
        .unwrap_or_else(|| panic!("no physics mode in {name}"));
    (physics, hz.parse().unwrap())
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn angle_diff(a: &[f64], b: &[f64]) -> f64 {
    use std::f64::consts::{PI, TAU};
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = (x - y).rem_euclid(TAU);
            if d > PI {
                TAU - d
            } else {
                d
            }
        })
        .fold(0.0, f64::max)
}

#[derive(Default, Clone, Copy, Debug)]
struct Errors {
    pos: f64,
    vel: f64,
    quat: f64,
    euler: f64,
    ang_vel: f64,
    rows: usize,
}

impl Errors {
    fn max(self, o: Errors) -> Errors {
        Errors {
            pos: self.pos.max(o.pos),
            vel: self.vel.max(o.vel),
            quat: self.quat.max(o.quat),
            euler: self.euler.max(o.euler),
            ang_vel: self.ang_vel.max(o.ang_vel),
            rows: self.rows + o.rows,
        }
    }
}

/// Replays a reference file up to the first floor contact (in the reference or here).
fn replay(t: &Table, physics: Physics, ctrl_hz: u32) -> Errors {
    let mut cfg = SimConfig::new(physics);
    cfg.ctrl_hz = ctrl_hz;
    let mut world = World::new(DroneParams::cf2x(), cfg).unwrap();
    let pos = t.get(0, ["x", "y", "z"]);
    let quat = t.get(0, ["qx", "qy", "qz", "qw"]);
    let vel = t.get(0, ["vx", "vy", "vz"]);
    let ang = t.get(0, ["wx", "wy", "wz"]);
    world.add_drone(DroneState::new(pos, quat, vel, ang));
    let mut e = Errors::default();
    for k in 1..t.rows.len() {
        let rpm = t.get(k, ["rpm0", "rpm1", "rpm2", "rpm3"]);
        world.step_control(&[rpm]);
        let s = world.drone(0);
        if t.get(k, ["contact"])[0] > 0.0 || s.contact > 0 {
            break;
        }
        e.pos = e.pos.max(max_abs_diff(&s.pos, &t.get(k, ["x", "y", "z"])));
        e.vel = e
            .vel
            .max(max_abs_diff(&s.vel, &t.get(k, ["vx", "vy", "vz"])));
        e.quat = e.quat.max(max_abs_diff(
            &s.reported_quat(),
            &t.get(k, ["qx", "qy", "qz", "qw"]),
        ));
        e.euler = e
            .euler
            .max(angle_diff(&s.rpy(), &t.get(k, ["roll", "pitch", "yaw"])));
        e.ang_vel = e
            .ang_vel
            .max(max_abs_diff(&s.ang_vel, &t.get(k, ["wx", "wy", "wz"])));
        e.rows += 1;
    }
    e
}

#[test]
fn replay_reference_trajectories() {
    let dir = reference_dir();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv"))
        .collect();
    names.sort();
    assert!(!names.is_empty(), "no CSV files in {}", dir.display());
    let mut per_mode: BTreeMap<&'static str, Errors> = BTreeMap::new();
    let mut failures = Vec::new();
    for name in &names {
        let (physics, hz) = parse_name(name);
        let t = Table::read(&dir.join(name));
        let e = replay(&t, physics, hz);
        println!(
            "{name:45} rows {:3}  pos {:.1e}  vel {:.1e}  quat {:.1e}  euler {:.1e}  angvel {:.1e}",
            e.rows, e.pos, e.vel, e.quat, e.euler, e.ang_vel
        );
        if !(e.pos <= 1e-9
            && e.vel <= 1e-9
            && e.quat <= 1e-10
            && e.euler <= 1e-9
            && e.ang_vel <= 1e-8)
        {
            failures.push(name.clone());
        }
        let m = per_mode.entry(physics.name()).or_default();
        *m = m.max(e);
    }
    println!("largest error per mode (airborne rows):");
    for (mode, e) in &per_mode {
        println!(
            "  {mode:16} rows {:4}  pos {:.1e} m  vel {:.1e} m/s  quat {:.1e}  euler {:.1e} rad  angvel {:.1e} rad/s",
            e.rows, e.pos, e.vel, e.quat, e.euler, e.ang_vel
        );
    }
    assert!(failures.is_empty(), "outside tolerance: {failures:?}");
}

// ---------------------------------------------------------------------------------------------
// Invariants
// ---------------------------------------------------------------------------------------------

fn world(physics: Physics) -> World {
    World::new(DroneParams::cf2x(), SimConfig::new(physics)).unwrap()
}

#[test]
fn derived_constants_match_the_env() {
    let p = DroneParams::cf2x();
    assert_eq!(p.hover_rpm(), HOVER_RPM);
    assert_eq!(HOVER_RPM, 14468.429183500699);
    assert_eq!(p.max_rpm(), cppo_dynamics::MAX_RPM);
    assert_eq!(p.max_thrust(), cppo_dynamics::MAX_THRUST);
    assert_eq!(p.gnd_eff_h_clip(), cppo_dynamics::GND_EFF_H_CLIP);
    assert_eq!(p.weight(), 0.2646);
    assert_eq!(cppo_dynamics::BULLET_DAMPING, 0.03999999910593033);
}

#[test]
fn exact_hover_rpm_holds_position() {
    for physics in [Physics::Dyn, Physics::Pyb, Physics::PybDrag] {
        let mut w = world(physics);
        w.add_drone(DroneState::at_rest([0.3, -0.2, 1.0]));
        for _ in 0..60 {
            w.step_control(&[[HOVER_RPM; 4]]);
        }
        let s = w.drone(0);
        assert_eq!(s.pos, [0.3, -0.2, 1.0], "{physics}");
        assert_eq!(s.quat, [0.0, 0.0, 0.0, 1.0], "{physics}");
        assert!(
            s.vel.iter().all(|v| v.abs() < 1e-14),
            "{physics}: {:?}",
            s.vel
        );
        assert_eq!(s.contact, 0);
    }
}

#[test]
fn dyn_free_fall_follows_the_parabola() {
    let mut w = world(Physics::Dyn);
    w.add_drone(DroneState::at_rest([0.0, 0.0, 0.5]));
    let dt = 1.0 / 240.0;
    let g = 9.8;
    for n in 1..=240 {
        w.step_physics(&[[0.0; 4]]);
        let t = n as f64 * dt;
        let z = w.drone(0).pos[2];
        // Semi-implicit Euler: z_n = z0 - g dt^2 n (n + 1) / 2 (falls through the floor).
        let discrete = 0.5 - g * dt * dt * (n * (n + 1)) as f64 / 2.0;
        assert!((z - discrete).abs() < 1e-12, "step {n}: {z} vs {discrete}");
        let continuous = 0.5 - g * t * t / 2.0;
        assert!((z - continuous).abs() <= g * dt * t / 2.0 + 1e-12);
        assert!((w.drone(0).vel[2] + g * t).abs() < 1e-12);
    }
    assert!(w.drone(0).pos[2] < -4.0, "DYN has no floor");
}

#[test]
fn quaternion_stays_unit_over_long_random_runs() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    for physics in Physics::ALL {
        let mut w = world(physics);
        w.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
        for _ in 0..3000 {
            let rpm: [f64; 4] =
                std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.05 * rng.random_range(-1.0..1.0)));
            w.step_control(&[rpm]);
            let q = w.drone(0).quat;
            let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            assert!((n - 1.0).abs() < 1e-14, "{physics}: |q| = {n}");
            let r = w.drone(0).reported_quat();
            let nr = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]).sqrt();
            assert!((nr - 1.0).abs() < 1e-14, "{physics}: |reported q| = {nr}");
            assert!(w.drone(0).pos.iter().all(|x| x.is_finite()));
        }
    }
}

#[test]
fn pure_yaw_command_keeps_roll_and_pitch_zero() {
    for physics in Physics::ALL {
        let mut w = world(physics);
        w.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
        let (lo, hi) = (HOVER_RPM * 0.995, HOVER_RPM * 1.005);
        for _ in 0..30 {
            w.step_control(&[[lo, hi, lo, hi]]);
            let rpy = w.drone(0).rpy();
            assert!(
                rpy[0].abs() < 1e-15 && rpy[1].abs() < 1e-15,
                "{physics}: {rpy:?}"
            );
        }
        // Rotors 1 and 3 push yaw positive.
        assert!(w.drone(0).rpy()[2] > 0.1, "{physics}");
        assert!(w.drone(0).pos[..2].iter().all(|x| x.abs() < 1e-12));
    }
}

/// Mirror about the xz plane (y -> -y): swaps rotors 0 <-> 3 and 1 <-> 2.
fn mirror(s: &DroneState) -> ([f64; 3], [f64; 4], [f64; 3], [f64; 3]) {
    let [x, y, z, w] = s.quat;
    (
        [s.pos[0], -s.pos[1], s.pos[2]],
        [-x, y, -z, w],
        [s.vel[0], -s.vel[1], s.vel[2]],
        [-s.ang_vel[0], s.ang_vel[1], -s.ang_vel[2]],
    )
}

#[test]
fn mirrored_commands_give_mirrored_trajectories() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for physics in Physics::ALL {
        let (mut a, mut b) = (world(physics), world(physics));
        a.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
        b.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
        for _ in 0..30 {
            let r: [f64; 4] =
                std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.01 * rng.random_range(-1.0..1.0)));
            a.step_control(&[r]);
            b.step_control(&[[r[3], r[2], r[1], r[0]]]);
            let (p, q, v, w) = mirror(a.drone(0));
            let s = b.drone(0);
            assert!(max_abs_diff(&p, &s.pos) < 1e-12, "{physics}");
            assert!(max_abs_diff(&q, &s.quat) < 1e-12, "{physics}");
            assert!(max_abs_diff(&v, &s.vel) < 1e-12, "{physics}");
            assert!(max_abs_diff(&w, &s.ang_vel) < 1e-10, "{physics}");
        }
        let rpy_a = a.drone(0).rpy();
        let rpy_b = b.drone(0).rpy();
        assert!((rpy_a[0] + rpy_b[0]).abs() < 1e-12 && (rpy_a[1] - rpy_b[1]).abs() < 1e-12);
    }
}

#[test]
fn same_inputs_give_bit_identical_outputs() {
    let run = || {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut w = world(Physics::PybGndDragDw);
        w.add_drone(DroneState::at_rest([0.0, 0.0, 0.3]));
        w.add_drone(DroneState::at_rest([0.05, 0.0, 1.0]));
        for _ in 0..200 {
            let r = |rng: &mut ChaCha8Rng| -> [f64; 4] {
                std::array::from_fn(|_| HOVER_RPM * (1.0 + 0.05 * rng.random_range(-1.0..1.0)))
            };
            let rpm = [r(&mut rng), r(&mut rng)];
            w.step_control(&rpm);
        }
        w.drones().to_vec()
    };
    assert_eq!(run(), run());
}

#[test]
fn downwash_pushes_the_lower_drone_down() {
    let run = |physics: Physics| {
        let mut w = world(physics);
        w.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
        w.add_drone(DroneState::at_rest([0.0, 0.0, 1.3]));
        for _ in 0..10 {
            w.step_control(&[[HOVER_RPM; 4]; 2]);
        }
        (w.drone(0).pos[2], w.drone(1).pos[2])
    };
    let (low, high) = run(Physics::PybDw);
    assert!(low < 1.0 - 1e-4, "lower drone sinks: {low}");
    assert_eq!(high, 1.3, "upper drone unaffected");
    assert_eq!(run(Physics::Pyb), (1.0, 1.3));
}

#[test]
fn config_validation_and_names() {
    for p in Physics::ALL {
        assert_eq!(p.name().parse::<Physics>().unwrap(), p);
        assert_eq!(SimConfig::new(p).floor.is_some(), p != Physics::Dyn);
    }
    let err = "pybullet".parse::<Physics>().unwrap_err().to_string();
    assert!(
        err.contains("pyb_gnd_drag_dw") && err.contains("dyn"),
        "{err}"
    );
    let mut c = SimConfig::new(Physics::Pyb);
    assert_eq!(c.substeps(), 8);
    c.ctrl_hz = 7;
    assert!(World::new(DroneParams::cf2x(), c).is_err());
    c.ctrl_hz = 0;
    assert!(c.validate().is_err());
    c.ctrl_hz = 240;
    assert!(c.validate().is_ok());
    c.pyb_hz = 0;
    assert!(c.validate().is_err());
    let mut c = SimConfig::new(Physics::Pyb);
    c.floor = Some(FloorParams {
        erp: 0.0,
        ..FloorParams::default()
    });
    assert!(c.validate().unwrap_err().to_string().contains("erp"));
}

#[test]
fn euler_and_quaternion_helpers_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..1000 {
        let rpy = [
            rng.random_range(-3.0..3.0),
            rng.random_range(-1.5..1.5),
            rng.random_range(-3.0..3.0),
        ];
        let q = quat_from_rpy(rpy);
        let back = euler_from_quat(q);
        assert!(max_abs_diff(&rpy, &back) < 1e-12, "{rpy:?} {back:?}");
        let rq = cppo_dynamics::reported_quat(q);
        let same = max_abs_diff(&rq, &q) < 1e-15;
        let flipped = max_abs_diff(&rq, &q.map(|c| -c)) < 1e-15;
        assert!(same || flipped);
    }
}

// ---------------------------------------------------------------------------------------------
// Floor
// ---------------------------------------------------------------------------------------------

/// (min z, max z after the first contact, final z) of the reference drop, if available.
fn reference_drop() -> (f64, f64, f64) {
    let dir = reference_dir();
    let t = Table::read(&dir.join("g_drop_pyb_ctrl30.csv"));
    let z: Vec<f64> = (0..t.rows.len()).map(|k| t.get(k, ["z"])[0]).collect();
    let first = (0..t.rows.len())
        .find(|&k| t.get(k, ["contact"])[0] > 0.0)
        .unwrap();
    let min = z.iter().copied().fold(f64::INFINITY, f64::min);
    let max_after = z[first..].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (min, max_after, *z.last().unwrap())
}

#[test]
fn drop_comes_to_rest_without_sinking_or_bouncing() {
    let (ref_min, ref_max_after, ref_final) = reference_drop();
    println!(
        "reference drop: min z {ref_min}, max z after impact {ref_max_after}, final {ref_final}"
    );
    for physics in [
        Physics::Pyb,
        Physics::PybGnd,
        Physics::PybDrag,
        Physics::PybGndDragDw,
    ] {
        let mut w = world(physics);
        w.add_drone(DroneState::at_rest([0.0, 0.0, 0.5]));
        let (mut min_z, mut max_after, mut first) = (f64::INFINITY, f64::NEG_INFINITY, None);
        for n in 0..240 * 3 {
            w.step_physics(&[[0.0; 4]]);
            let s = w.drone(0);
            min_z = min_z.min(s.pos[2]);
            if s.contact > 0 && first.is_none() {
                first = Some(n);
            }
            if first.is_some() {
                max_after = max_after.max(s.pos[2]);
            }
        }
        let s = w.drone(0);
        let first = first.expect("touched down");
        println!(
            "{physics}: impact at step {first} (t = {:.4} s), min z {min_z}, max z after impact {max_after}, final z {}, |v| {:.1e}, contact {}",
            first as f64 / 240.0,
            s.pos[2],
            s.vel.iter().map(|v| v.abs()).fold(0.0, f64::max),
            s.contact
        );
        assert!(min_z >= ref_min, "sank below the reference: {min_z}");
        assert!(
            max_after <= ref_max_after,
            "bounced above the reference: {max_after}"
        );
        assert!((s.pos[2] - 0.0135).abs() < 2e-5, "rests at {}", s.pos[2]);
        assert!((s.pos[2] - ref_final).abs() < 2e-6, "rests at {}", s.pos[2]);
        assert!(
            s.vel.iter().chain(&s.ang_vel).all(|v| v.abs() < 1e-9),
            "{s:?}"
        );
        assert_eq!(s.contact, 4);
        assert!(s.rpy()[0].abs() < 1e-9 && s.rpy()[1].abs() < 1e-9);
    }
}

#[test]
fn tilted_and_inverted_drops_settle_on_the_floor() {
    let geometry_min = 0.0125 + 0.001 - 1.1e-5;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for case in 0..12 {
        let rpy = if case == 0 {
            [std::f64::consts::PI, 0.0, 0.0]
        } else {
            [
                rng.random_range(-3.1..3.1),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.1..3.1),
            ]
        };
        let vel = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            -1.0,
        ];
        let ang = [
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            0.0,
        ];
        let mut w = world(Physics::Pyb);
        w.add_drone(DroneState::new(
            [0.0, 0.0, 0.3],
            quat_from_rpy(rpy),
            vel,
            ang,
        ));
        let mut min_z = f64::INFINITY;
        for _ in 0..240 * 4 {
            w.step_physics(&[[0.0; 4]]);
            min_z = min_z.min(w.drone(0).pos[2]);
        }
        let s = w.drone(0);
        let speed = s
            .vel
            .iter()
            .chain(&s.ang_vel)
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        println!(
            "case {case}: rpy0 {rpy:?} final z {:.6} rpy {:?} speed {speed:.1e} min z {min_z:.6}",
            s.pos[2],
            s.rpy()
        );
        assert!(min_z > geometry_min - 1e-3, "case {case}: sank to {min_z}");
        assert!(speed < 1e-3, "case {case}: still moving {speed}");
        assert!(s.contact > 0, "case {case}");
        // Flat on either face, or on the rim.
        assert!(s.pos[2] < 0.062, "case {case}: {}", s.pos[2]);
    }
}

#[test]
fn friction_stops_a_sliding_drone_and_thrust_lifts_it_off() {
    let mut w = world(Physics::Pyb);
    w.add_drone(DroneState::new(
        [0.0, 0.0, 0.0135 - 1.1e-5],
        [0.0, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
        [0.0; 3],
    ));
    for _ in 0..240 {
        w.step_physics(&[[0.0; 4]]);
    }
    let s = *w.drone(0);
    // Coulomb: stops after v^2 / (2 mu g) = 0.102 m.
    assert!(s.vel[0].abs() < 1e-9, "{:?}", s.vel);
    assert!(
        (s.pos[0] - 1.0 / (2.0 * 0.5 * 9.8)).abs() < 0.01,
        "slid {}",
        s.pos[0]
    );
    assert!(s.contact > 0);
    for _ in 0..60 {
        w.step_control(&[[HOVER_RPM * 1.1; 4]]);
    }
    assert!(w.drone(0).pos[2] > 0.1 && w.drone(0).contact == 0);
}

#[test]
fn floor_is_optional() {
    let mut c = SimConfig::new(Physics::Pyb);
    c.floor = None;
    let mut w = World::new(DroneParams::cf2x(), c).unwrap();
    w.add_drone(DroneState::at_rest([0.0, 0.0, 0.1]));
    for _ in 0..30 {
        w.step_control(&[[0.0; 4]]);
    }
    assert!(w.drone(0).pos[2] < -3.0 && w.drone(0).contact == 0);
    // And DYN can have one.
    let mut c = SimConfig::new(Physics::Dyn);
    c.floor = Some(FloorParams::default());
    let mut w = World::new(DroneParams::cf2x(), c).unwrap();
    w.add_drone(DroneState::at_rest([0.0, 0.0, 0.5]));
    for _ in 0..60 {
        w.step_control(&[[0.0; 4]]);
    }
    assert!((w.drone(0).pos[2] - (0.0135 - 1.1e-5)).abs() < 1e-9);
}
