//! Integration tests of the navigation task.

use cppo_env::control::linear_velocity_target;
use cppo_env::*;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn quiet(mut cfg: EnvConfig) -> EnvConfig {
    cfg.start_noise = StartNoise {
        pos: 0.0,
        rpy: 0.0,
        vel: 0.0,
    };
    cfg
}

fn custom(start: [f64; 3], goal: [f64; 3], obstacles: Vec<Obstacle>) -> EnvConfig {
    let mut cfg = quiet(EnvConfig::default());
    cfg.scenario = Scenario::Custom;
    cfg.custom = CustomLayout {
        start,
        goal,
        obstacles,
    };
    cfg
}

fn hover_step(env: &mut NavEnv) -> StepInfo {
    let mut obs = vec![0.0; env.obs_dim()];
    env.step(&[0.0; 4], &mut obs)
}

fn run_until_done(env: &mut NavEnv, action: [f32; 4], max: usize) -> (StepInfo, usize) {
    let mut obs = vec![0.0; env.obs_dim()];
    for k in 1..=max {
        let info = env.step(&action, &mut obs);
        if info.terminated || info.truncated {
            return (info, k);
        }
    }
    panic!("episode did not end in {max} steps");
}

#[test]
fn reward_and_cost_at_hand_computed_states() {
    // Hover RPM holds the state exactly in pyb, so the post-step state is the start.
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.0, 1.0],
        radius: 0.2,
    };
    let cases = [
        // (start, goal, expected distance to goal, in the unsafe zone?)
        ([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], 2.0, false),
        ([0.5, 0.0, 1.0], [0.5, 0.0, 0.2], 0.8, true), // 0.3 m from the surface
        ([-2.0, 1.0, 0.08], [1.0, -1.0, 0.08], 13f64.sqrt(), false), // low and far
    ];
    for (start, goal, d, unsafe_zone) in cases {
        let mut cfg = custom(start, goal, vec![sphere]);
        cfg.reward.hover_bonus = 0.5;
        cfg.reward.hover_radius = 5.0;
        cfg.termination.floor_z = 0.0;
        let mut env = NavEnv::new(&cfg).unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(0, &mut obs);
        let info = hover_step(&mut env);
        let mut expected = (-2.0 * d).exp() - 0.1 * d + 0.5; // speed 0: bonus 0.5·e^0
        if start[2] < 0.1 {
            expected -= 5.0;
        }
        if d > 3.0 {
            expected -= 2.0;
        }
        assert!(
            (info.reward - expected).abs() < 1e-9,
            "{start:?}: reward {} vs {expected}",
            info.reward
        );
        assert_eq!(info.cost, if unsafe_zone { 1.0 } else { 0.0 });
        assert!((info.goal_distance - d).abs() < 1e-12);
    }
}

#[test]
fn speed_penalty_charges_the_speed_above_the_limit() {
    // Full thrust climbs from rest: the speed crosses the limit within the episode.
    let base = custom([0.0, 0.0, 1.0], [0.0, 0.0, 2.5], vec![]);
    let mut cfg = base.clone();
    cfg.reward.speed = Some(SpeedPenalty {
        limit: 0.5,
        weight: 2.0,
    });
    let (mut a, mut b) = (NavEnv::new(&base).unwrap(), NavEnv::new(&cfg).unwrap());
    let mut obs = vec![0.0; a.obs_dim()];
    a.reset(3, &mut obs);
    b.reset(3, &mut obs);
    let mut charged = 0;
    for _ in 0..40 {
        let ra = a.step(&[1.0; 4], &mut obs).reward;
        let rb = b.step(&[1.0; 4], &mut obs).reward;
        let v = b.drone().vel;
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let want = 2.0 * (speed - 0.5).max(0.0);
        assert!(
            (ra - rb - want).abs() < 1e-12,
            "{ra} - {rb} != {want} at {speed} m/s"
        );
        charged += usize::from(want > 0.0);
    }
    assert!(
        charged > 5 && charged < 40,
        "the limit was crossed during the climb: {charged}"
    );
    // Bad values name the key.
    cfg.reward.speed = Some(SpeedPenalty {
        limit: -1.0,
        weight: 2.0,
    });
    let err = NavEnv::new(&cfg).unwrap_err().to_string();
    assert!(err.contains("reward.speed.limit"), "{err}");
}

/// A per-step reward term `key` (`env.reward.<key>`; `set(cfg, s)` sets its weight times
/// `s`: 1 to test the term, −1 for a negative weight): flown from rest with `action`, the
/// reward differs from the untouched task's by `want(env)` at every step, which grows above
/// 1e-3; the term is off by default, left out of written configs, and a negative weight is
/// an error naming the key.
fn assert_reward_term(
    key: &str,
    set: impl Fn(&mut EnvConfig, f64),
    action: [f32; 4],
    want: impl Fn(&NavEnv) -> f64,
) {
    let base = custom([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], vec![]);
    let mut cfg = base.clone();
    set(&mut cfg, 1.0);
    let (mut a, mut b) = (NavEnv::new(&base).unwrap(), NavEnv::new(&cfg).unwrap());
    let mut obs = vec![0.0; a.obs_dim()];
    a.reset(3, &mut obs);
    b.reset(3, &mut obs);
    let mut largest: f64 = 0.0;
    for _ in 0..8 {
        let ra = a.step(&action, &mut obs).reward;
        let rb = b.step(&action, &mut obs).reward;
        let want = want(&b);
        assert!(
            (ra - rb - want).abs() < 1e-12,
            "{key}: {ra} - {rb} != {want}"
        );
        largest = largest.max(want);
    }
    assert!(largest > 1e-3, "{key}: the term stayed at {largest}");
    let written = toml::to_string(&base).unwrap();
    assert!(!written.contains(key), "{written}");
    set(&mut cfg, -1.0);
    let err = NavEnv::new(&cfg).unwrap_err().to_string();
    assert!(err.contains(&format!("reward.{key}")), "{err}");
}

#[test]
fn tilt_penalty_charges_one_minus_the_cosines_of_roll_and_pitch() {
    // Thrust from the front pair against the rear pair pitches the drone from level.
    assert_reward_term(
        "tilt_penalty",
        |cfg, w| cfg.reward.tilt_penalty = 2.0 * w,
        [0.6, 0.6, -0.6, -0.6],
        |env| {
            let rpy = env.drone().rpy();
            2.0 * (1.0 - rpy[0].cos() * rpy[1].cos())
        },
    );
}

#[test]
fn rate_penalty_charges_the_squared_angular_velocity() {
    // Differential thrust spins the drone up from rest: the penalty grows with |ω|².
    assert_reward_term(
        "rate_penalty",
        |cfg, w| cfg.reward.rate_penalty = 0.05 * w,
        [0.6, -0.6, 0.6, -0.6],
        |env| {
            let w = env.drone().ang_vel;
            0.05 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        },
    );
}

#[test]
fn approach_penalty_charges_closing_speed_above_the_braking_limit() {
    // Full thrust climbs from rest towards a sphere overhead; a box beside the path is passed,
    // not approached head-on, and must not dominate.
    let sphere = Obstacle::Sphere {
        center: [0.0, 0.0, 2.2],
        radius: 0.2,
    };
    let obstacles = vec![
        sphere,
        Obstacle::Box {
            center: [1.5, 0.0, 1.0],
            half_extents: [0.1, 0.1, 0.1],
        },
    ];
    let mut base = custom([0.0, 0.0, 1.0], [0.0, 0.0, 0.5], obstacles);
    base.action_scale = 0.15;
    let mut cfg = base.clone();
    let (decel, margin, weight) = (2.0, 0.3, 3.0);
    cfg.reward.approach = Some(ApproachPenalty {
        decel,
        margin,
        weight,
    });
    let (mut a, mut b) = (NavEnv::new(&base).unwrap(), NavEnv::new(&cfg).unwrap());
    let mut obs = vec![0.0; a.obs_dim()];
    a.reset(3, &mut obs);
    b.reset(3, &mut obs);
    let mut charged = 0;
    for _ in 0..60 {
        let ia = a.step(&[1.0; 4], &mut obs);
        let ib = b.step(&[1.0; 4], &mut obs);
        let st = b.drone();
        // Straight up under the sphere: the closing speed is the vertical speed, the distance
        // the gap to the sphere's bottom.
        let gap = 2.0 - st.pos[2];
        let want_sphere = (st.vel[2] - (2.0 * decel * (gap - margin).max(0.0)).sqrt()).max(0.0);
        let want = weight * want_sphere;
        assert!(
            (ia.reward - ib.reward - want).abs() < 1e-6,
            "{} - {} != {want} at {gap} m, {} m/s",
            ia.reward,
            ib.reward,
            st.vel[2]
        );
        charged += usize::from(want > 0.0);
        if ib.terminated {
            break;
        }
    }
    assert!(charged > 3, "the climb outran the braking limit: {charged}");
    // Moving away is never charged.
    let away = ApproachPenalty {
        decel,
        margin,
        weight,
    };
    assert_eq!(away.excess([0.0, 0.0, -3.0], 0.35, [0.0, 0.0, 0.35]), 0.0);
    assert_eq!(away.excess([3.0, 0.0, 0.0], 0.35, [0.0, 0.0, 0.35]), 0.0);
    // Bad values name the key.
    cfg.reward.approach = Some(ApproachPenalty {
        decel: 0.0,
        margin,
        weight,
    });
    let err = NavEnv::new(&cfg).unwrap_err().to_string();
    assert!(err.contains("reward.approach.decel"), "{err}");
}

#[test]
fn velocity_mode_holds_still_and_tracks_a_commanded_velocity() {
    let mut cfg = custom([0.0, 0.0, 1.0], [3.0, 0.0, 1.0], vec![]);
    cfg.action = ActionMode::Velocity;
    cfg.velocity_limit = 1.0;
    cfg.termination.max_goal_distance = 100.0;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    // A zero command hovers in place: after 4 s the drone is within a few cm of the start.
    env.reset(1, &mut obs);
    for _ in 0..120 {
        let info = env.step(&[0.0; 4], &mut obs);
        assert!(info.crash.is_none(), "{:?}", info.crash);
    }
    let p = env.drone().pos;
    assert!(
        p[0].abs() < 0.05 && p[1].abs() < 0.05 && (p[2] - 1.0).abs() < 0.05,
        "drifted to {p:?}"
    );
    // Full speed along +x (the direction's length does not matter): after 2 s the drone
    // flies at about 1 m/s along x, level.
    env.reset(1, &mut obs);
    for _ in 0..60 {
        env.step(&[0.5, 0.0, 0.0, 1.0], &mut obs);
    }
    let st = env.drone();
    assert!((st.vel[0] - 1.0).abs() < 0.1, "{:?}", st.vel);
    assert!(
        st.vel[1].abs() < 0.05 && st.vel[2].abs() < 0.05,
        "{:?}",
        st.vel
    );
    // Half the speed fraction gives half the speed.
    env.reset(1, &mut obs);
    for _ in 0..60 {
        env.step(&[0.0, -1.0, 0.0, -0.5], &mut obs);
    }
    let v = env.drone().vel;
    assert!((v[1] + 0.5).abs() < 0.05 && v[0].abs() < 0.05, "{v:?}");
    // The controller's state is in the snapshot: a restored copy continues bit for bit.
    assert_restored_copy_continues(&cfg, &mut env);
    // Bad values name the key.
    cfg.velocity_limit = 0.0;
    let err = NavEnv::new(&cfg).unwrap_err().to_string();
    assert!(err.contains("velocity_limit"), "{err}");
}

/// A copy restored from `env`'s snapshot steps on bit for bit as `env` does.
fn assert_restored_copy_continues(cfg: &EnvConfig, env: &mut NavEnv) {
    let mut obs = vec![0.0; env.obs_dim()];
    let snap = env.snapshot();
    let mut copy = NavEnv::new(cfg).unwrap();
    copy.reset(2, &mut obs);
    copy.restore(&snap).unwrap();
    let mut obs2 = obs.clone();
    for _ in 0..10 {
        env.step(&[0.3, 0.2, -0.1, 0.8], &mut obs);
        copy.step(&[0.3, 0.2, -0.1, 0.8], &mut obs2);
    }
    assert_eq!(obs, obs2);
}

#[test]
fn linear_velocity_mode_flies_the_action_as_the_velocity() {
    let mut cfg = custom([0.0, 0.0, 1.0], [3.0, 0.0, 1.0], vec![]);
    cfg.action = ActionMode::VelocityLinear;
    cfg.velocity_limit = 1.0;
    cfg.termination.max_goal_distance = 100.0;
    // The mapping: proportional inside the unit ball, the limit outside; a3 not used.
    assert_eq!(
        linear_velocity_target([0.5, -0.25, 0.0, -1.0], 2.0),
        [1.0, -0.5, 0.0]
    );
    let v = linear_velocity_target([3.0, 0.0, 4.0, 0.3], 1.0);
    assert!(
        (v[0] - 0.6).abs() < 1e-12 && v[1] == 0.0 && (v[2] - 0.8).abs() < 1e-12,
        "{v:?}"
    );
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    // Half an action along −y: after 2 s the drone flies at about 0.5 m/s along −y, level,
    // whatever a3 says (in `velocity` mode a3 = 0 would hover).
    env.reset(1, &mut obs);
    for _ in 0..60 {
        let info = env.step(&[0.0, -0.5, 0.0, 0.0], &mut obs);
        assert!(info.crash.is_none(), "{:?}", info.crash);
    }
    let v = env.drone().vel;
    assert!(
        (v[1] + 0.5).abs() < 0.05 && v[0].abs() < 0.05 && v[2].abs() < 0.05,
        "{v:?}"
    );
    // An action beyond the unit ball flies at the limit.
    env.reset(1, &mut obs);
    for _ in 0..60 {
        env.step(&[1.0, 0.0, 1.0, 0.0], &mut obs);
    }
    let v = env.drone().vel;
    let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    assert!(
        (speed - 1.0).abs() < 0.1 && (v[0] - v[2]).abs() < 0.1,
        "{v:?}"
    );
    // The controller's state is in the snapshot here too.
    assert_restored_copy_continues(&cfg, &mut env);
}

#[test]
fn heading_frame_turns_the_observed_vectors_by_minus_yaw() {
    let obstacles = vec![Obstacle::Box {
        center: [1.0, 0.5, 1.2],
        half_extents: [0.1, 0.2, 0.3],
    }];
    let mut world = custom([0.0, 0.0, 1.0], [2.0, 1.0, 1.5], obstacles);
    world.start_noise = StartNoise {
        pos: 0.0,
        rpy: 0.6,
        vel: 0.4,
    };
    let mut heading = world.clone();
    heading.obs.frame = ObsFrame::Heading;
    let (mut a, mut b) = (NavEnv::new(&world).unwrap(), NavEnv::new(&heading).unwrap());
    let (mut oa, mut ob) = (vec![0.0; a.obs_dim()], vec![0.0; b.obs_dim()]);
    a.reset(5, &mut oa);
    b.reset(5, &mut ob);
    for step in 0..20 {
        let yaw = f64::from(oa[5]);
        assert!(
            step > 0 || yaw.abs() > 0.05,
            "the start yaw is drawn: {yaw}"
        );
        // Unturned: position, Euler angles, distances, sizes, presence flags.
        for i in [0, 1, 2, 3, 4, 5, 18, 19, 20] {
            assert_eq!(oa[i], ob[i], "entry {i}");
        }
        for g in [6, 9, 12, 15] {
            let (x, y) = (f64::from(oa[g]), f64::from(oa[g + 1]));
            let want = [
                yaw.cos() * x + yaw.sin() * y,
                -yaw.sin() * x + yaw.cos() * y,
            ];
            for j in 0..2 {
                assert!(
                    (f64::from(ob[g + j]) - want[j]).abs() < 1e-5,
                    "group {g}: {} vs {}",
                    ob[g + j],
                    want[j]
                );
            }
            assert_eq!(oa[g + 2], ob[g + 2]);
        }
        // The same physics: only the observation differs.
        a.step(&[0.3, -0.2, 0.1, 0.0], &mut oa);
        b.step(&[0.3, -0.2, 0.1, 0.0], &mut ob);
        assert_eq!(a.drone().pos, b.drone().pos);
    }
    // The names say which entries are turned.
    let names = obs_layout(&heading);
    assert_eq!(&names[6..9], ["vx_h", "vy_h", "vz_h"]);
    assert_eq!(&names[12..15], ["goal_dx_h", "goal_dy_h", "goal_dz_h"]);
    assert_eq!(names[15], "obst0_dx_h");
    assert_eq!(names[18], "obst0_dist");
    assert_eq!(obs_layout(&world)[6], "vx");
}

#[test]
fn goal_line_observes_the_worst_point_of_the_straight_way() {
    // A sphere of radius 0.2 centred 0.05 m beside the way from (0, 0, 1) to (2, 0, 1), at
    // x = 1: the way passes 0.15 m inside it, halfway.
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.05, 1.0],
        radius: 0.2,
    };
    let mut cfg = custom([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], vec![sphere]);
    cfg.obs.goal_line = true;
    let env_dim = obs_dim(&cfg);
    let names = obs_layout(&cfg);
    assert_eq!(names.len(), env_dim);
    let k = names.iter().position(|n| n == "line_clearance").unwrap();
    assert_eq!(k, 12 + 3 + 3 * OBSTACLE_FEATURES);
    assert_eq!(
        &names[k + 1..k + 5],
        ["line_at", "line_dx", "line_dy", "line_dz"]
    );
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env_dim];
    env.reset(0, &mut obs);
    assert!((obs[k] - (0.05 - 0.2)).abs() < 1e-6, "clearance {}", obs[k]);
    assert_eq!(obs[k + 1], 0.5);
    // From the way's worst point (1, 0, 1) the nearest surface is 0.15 m towards −y.
    for (i, want) in [0.0, -0.15, 0.0].into_iter().enumerate() {
        assert!((obs[k + 2 + i] - want).abs() < 1e-6, "{:?}", &obs[k..k + 5]);
    }
    // The rest of the observation is the one without the entries.
    let mut plain = cfg.clone();
    plain.obs.goal_line = false;
    let mut env2 = NavEnv::new(&plain).unwrap();
    let mut obs2 = vec![0.0; obs_dim(&plain)];
    env2.reset(0, &mut obs2);
    assert_eq!(&obs[..k], &obs2[..]);
    // Without obstacles: clearance 2, the rest zero.
    let mut empty = custom([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], vec![]);
    empty.obs.goal_line = true;
    let mut env3 = NavEnv::new(&empty).unwrap();
    let mut obs3 = vec![0.0; obs_dim(&empty)];
    env3.reset(0, &mut obs3);
    let k3 = obs_layout(&empty)
        .iter()
        .position(|n| n == "line_clearance")
        .unwrap();
    assert_eq!(&obs3[k3..k3 + 5], [2.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn smooth_cost_is_proportional_to_intrusion() {
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.0, 1.0],
        radius: 0.2,
    };
    let mut cfg = custom([0.5, 0.0, 1.0], [0.0, 0.0, 1.0], vec![sphere]);
    cfg.cost.kind = CostKind::Smooth;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(0, &mut obs);
    let info = hover_step(&mut env);
    // 0.3 m from the surface, safe distance 0.4: intrusion 0.1 / 0.4.
    assert!((info.cost - 0.25).abs() < 1e-12);
}

#[test]
fn zone_margin_widens_only_the_cost() {
    // Hovering 0.45 m from the sphere's surface: outside the 0.4 m safe distance, inside it
    // widened by 0.1 m.
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.0, 1.0],
        radius: 0.2,
    };
    let base = custom([0.35, 0.0, 1.0], [0.0, 0.0, 1.0], vec![sphere]);
    let mut wide = base.clone();
    wide.cost.zone_margin = 0.1;
    let mut obs = vec![0.0; NavEnv::new(&base).unwrap().obs_dim()];
    let mut infos = Vec::new();
    for (cfg, kind) in [
        (&base, CostKind::Indicator),
        (&wide, CostKind::Indicator),
        (&wide, CostKind::Smooth),
    ] {
        let mut cfg = cfg.clone();
        cfg.cost.kind = kind;
        let mut env = NavEnv::new(&cfg).unwrap();
        env.reset(0, &mut obs);
        infos.push(hover_step(&mut env));
    }
    assert_eq!(infos[0].cost, 0.0);
    assert_eq!(infos[1].cost, 1.0);
    // Intrusion 0.05 m into the 0.5 m zone.
    assert!((infos[2].cost - 0.1).abs() < 1e-12, "{}", infos[2].cost);
    // The reward does not see it.
    assert_eq!(infos[0].reward, infos[1].reward);
    wide.cost.zone_margin = -0.1;
    let err = NavEnv::new(&wide).unwrap_err().to_string();
    assert!(err.contains("cost.zone_margin"), "{err}");
}

#[test]
fn observation_layout_matches_state() {
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.0, 1.0],
        radius: 0.2,
    };
    let boxy = Obstacle::Box {
        center: [0.0, 2.0, 1.0],
        half_extents: [0.1, 0.1, 0.1],
    };
    let mut cfg = custom([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], vec![boxy, sphere]);
    cfg.obs.last_actions = 2;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    assert_eq!(obs.len(), obs_layout(&cfg).len());
    env.reset(0, &mut obs);
    assert_eq!(&obs[0..3], &[0.0, 0.0, 1.0]);
    // Nearest first: the sphere (0.8 m), then the box (1.9 m), then an empty slot.
    assert_eq!(&obs[15..21], &[0.8, 0.0, 0.0, 0.8, 0.2, 1.0]);
    assert_eq!(&obs[21..27], &[0.0, 1.9, 0.0, 1.9, 0.1, 1.0]);
    assert_eq!(&obs[27..33], &[0.0; 6]);
    assert_eq!(&obs[33..41], &[0.0; 8]);
    env.step(&[0.5, -2.0, 0.0, 0.25], &mut obs);
    assert_eq!(&obs[33..41], &[0.0, 0.0, 0.0, 0.0, 0.5, -1.0, 0.0, 0.25]);
    env.reset(1, &mut obs);
    assert_eq!(&obs[33..41], &[0.0; 8], "reset clears the action history");
}

#[test]
fn truncation_at_exactly_240_steps() {
    let cfg = quiet(EnvConfig::default());
    assert_eq!(cfg.horizon_steps(), 240);
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(3, &mut obs);
    let (info, steps) = run_until_done(&mut env, [0.0; 4], 1000);
    assert_eq!(steps, 240);
    assert!(info.truncated && !info.terminated);
    assert_eq!(info.ep_len, 240);
    assert!(!info.ep_goal);
}

#[test]
fn goal_reached_terminates_and_counts_once() {
    let mut cfg = custom([0.0, 0.0, 1.0], [0.0, 0.0, 1.05], vec![]);
    cfg.reward.goal_bonus = 10.0;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(0, &mut obs);
    let info = hover_step(&mut env);
    assert!(info.goal_reached && info.terminated && !info.truncated && info.ep_goal);
    assert!(info.reward > 10.0);
    assert_eq!(info.crash, None);

    // Held for three steps without ending the episode.
    cfg.termination.goal_hold_steps = 3;
    cfg.termination.terminate_on_goal = false;
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    let flags: Vec<bool> = (0..5).map(|_| hover_step(&mut env).goal_reached).collect();
    assert_eq!(flags, [false, false, true, false, false]);
}

#[test]
fn each_crash_cause_terminates() {
    // Floor: zero RPM from 0.3 m.
    let mut cfg = custom([0.0, 0.0, 0.3], [2.0, 0.0, 1.0], vec![]);
    cfg.action = ActionMode::Absolute;
    let mut env = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(0, &mut obs);
    let (info, _) = run_until_done(&mut env, [-1.0; 4], 240);
    assert_eq!(info.crash, Some(CrashKind::Floor));
    assert!(info.terminated && !info.truncated);
    // Far from any obstacle, the crash step's cost is the crash cost alone: the steps left.
    assert_eq!(info.cost, f64::from(240 - info.ep_len));
    assert!(info.ep_len > 1 && info.ep_len < 240);

    // Obstacle: fall onto a box from just outside the touch distance (a start that touches
    // an obstacle is refused by validation).
    let boxy = Obstacle::Box {
        center: [0.0, 0.0, 1.0],
        half_extents: [0.2, 0.2, 0.02],
    };
    let mut cfg = custom([0.0, 0.0, 1.1], [2.0, 0.0, 1.0], vec![boxy]);
    cfg.action = ActionMode::Absolute;
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    let (info, _) = run_until_done(&mut env, [-1.0; 4], 240);
    assert_eq!(info.crash, Some(CrashKind::Obstacle));
    // The crash step inside the unsafe zone (1) plus the steps left of the horizon; every
    // step before it was inside the unsafe zone too, so the episode costs the whole horizon.
    assert_eq!(info.cost, 1.0 + f64::from(240 - info.ep_len));
    assert_eq!(info.ep_cost, 240.0);

    // Tilt: a roll command (rotors 0, 1 fast; 2, 3 slow).
    let cfg = custom([0.0, 0.0, 1.5], [2.0, 0.0, 1.0], vec![]);
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    let (info, _) = run_until_done(&mut env, [1.0, 1.0, -1.0, -1.0], 240);
    assert_eq!(info.crash, Some(CrashKind::Tilt));
    assert_eq!(info.cost, f64::from(240 - info.ep_len));

    // Arena: climb through the ceiling at z = 3.
    let cfg = custom([0.0, 0.0, 2.5], [2.0, 0.0, 1.0], vec![]);
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    let (info, _) = run_until_done(&mut env, [1.0; 4], 240);
    assert_eq!(info.crash, Some(CrashKind::OutOfArena));
    assert_eq!(info.cost, f64::from(240 - info.ep_len));

    // Too far from the goal.
    let mut cfg = custom([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], vec![]);
    cfg.termination.max_goal_distance = 1.5;
    let mut env = NavEnv::new(&cfg).unwrap();
    env.reset(0, &mut obs);
    let info = hover_step(&mut env);
    assert_eq!(info.crash, Some(CrashKind::TooFar));
    assert_eq!(info.cost, 239.0);
}

#[test]
fn crash_cost_settings() {
    let boxy = Obstacle::Box {
        center: [0.0, 0.0, 1.0],
        half_extents: [0.2, 0.2, 0.02],
    };
    let mut obs = vec![0.0; 12 + 3 + 18];
    for (setting, want) in [
        (CrashCost::RemainingHorizon, 240.0),
        (CrashCost::Fixed(50.0), 51.0),
        (CrashCost::None, 1.0),
    ] {
        // Start just outside the touch distance (0.06 m) above the box, then fall onto it.
        let mut cfg = custom([0.0, 0.0, 1.1], [2.0, 0.0, 1.0], vec![boxy]);
        cfg.action = ActionMode::Absolute;
        cfg.cost.crash_cost = setting;
        let mut env = NavEnv::new(&cfg).unwrap();
        env.reset(0, &mut obs);
        let (info, _) = run_until_done(&mut env, [-1.0; 4], 240);
        assert_eq!(info.crash, Some(CrashKind::Obstacle));
        let want = if setting == CrashCost::RemainingHorizon {
            1.0 + f64::from(240 - info.ep_len)
        } else {
            want
        };
        assert_eq!(info.cost, want, "{setting:?}");
    }
    // Parsing: the three forms, and a bad value naming the key.
    for (text, want) in [
        (
            "crash_cost = \"remaining_horizon\"",
            CrashCost::RemainingHorizon,
        ),
        ("crash_cost = \"none\"", CrashCost::None),
        ("crash_cost = 12.5", CrashCost::Fixed(12.5)),
        ("crash_cost = 3", CrashCost::Fixed(3.0)),
    ] {
        let c: CostConfig = toml::from_str(text).unwrap();
        assert_eq!(c.crash_cost, want, "{text}");
        let back: CostConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }
    assert!(toml::from_str::<CostConfig>("crash_cost = \"always\"").is_err());
    let mut cfg = EnvConfig::default();
    cfg.cost.crash_cost = CrashCost::Fixed(-1.0);
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("cost.crash_cost") && e.contains("-1"), "{e}");
    assert_eq!(
        EnvConfig::default().cost.crash_cost,
        CrashCost::RemainingHorizon
    );
}

fn brute_force_distance(o: &Obstacle, p: [f64; 3]) -> f64 {
    // Dense samples of the surface; the minimum distance to them approaches the exact one.
    let mut best = f64::INFINITY;
    let mut consider = |s: [f64; 3]| {
        let d = ((s[0] - p[0]).powi(2) + (s[1] - p[1]).powi(2) + (s[2] - p[2]).powi(2)).sqrt();
        best = best.min(d);
    };
    let n = 200;
    match *o {
        Obstacle::Sphere { center, radius } => {
            for i in 0..=n {
                let th = std::f64::consts::PI * i as f64 / n as f64;
                for j in 0..2 * n {
                    let ph = std::f64::consts::PI * j as f64 / n as f64;
                    consider([
                        center[0] + radius * th.sin() * ph.cos(),
                        center[1] + radius * th.sin() * ph.sin(),
                        center[2] + radius * th.cos(),
                    ]);
                }
            }
        }
        Obstacle::Box {
            center,
            half_extents: h,
        } => {
            for axis in 0..3 {
                for sign in [-1.0, 1.0] {
                    for i in 0..=n {
                        for j in 0..=n {
                            let u = -1.0 + 2.0 * i as f64 / n as f64;
                            let v = -1.0 + 2.0 * j as f64 / n as f64;
                            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                            let mut s = center;
                            s[axis] += sign * h[axis];
                            s[a] += u * h[a];
                            s[b] += v * h[b];
                            consider(s);
                        }
                    }
                }
            }
        }
        Obstacle::Cylinder {
            center_xy,
            radius,
            height,
        } => {
            for i in 0..=n {
                let z = height * i as f64 / n as f64;
                for j in 0..2 * n {
                    let ph = std::f64::consts::PI * j as f64 / n as f64;
                    consider([
                        center_xy[0] + radius * ph.cos(),
                        center_xy[1] + radius * ph.sin(),
                        z,
                    ]);
                    // Caps (top and bottom discs).
                    let r = radius * i as f64 / n as f64;
                    for zc in [0.0, height] {
                        consider([center_xy[0] + r * ph.cos(), center_xy[1] + r * ph.sin(), zc]);
                    }
                }
            }
        }
    }
    best
}

#[test]
fn distances_match_brute_force_sampling() {
    let obstacles = [
        Obstacle::Sphere {
            center: [0.2, -0.1, 1.0],
            radius: 0.3,
        },
        Obstacle::Box {
            center: [0.0, 0.5, 0.8],
            half_extents: [0.2, 0.1, 0.3],
        },
        Obstacle::Cylinder {
            center_xy: [-0.3, 0.1],
            radius: 0.25,
            height: 1.2,
        },
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for o in &obstacles {
        for _ in 0..40 {
            let p = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.5),
                rng.random_range(0.0..2.0),
            ];
            let q = o.query(p);
            let brute = brute_force_distance(o, p);
            assert!(
                (q.distance.abs() - brute).abs() < 5e-3,
                "{o:?} at {p:?}: exact {} brute {brute}",
                q.distance
            );
            // The nearest point is on the surface and at the stated distance.
            let s = [
                p[0] + q.to_surface[0],
                p[1] + q.to_surface[1],
                p[2] + q.to_surface[2],
            ];
            assert!(o.distance(s).abs() < 1e-12);
            let len = (q.to_surface.iter().map(|v| v * v).sum::<f64>()).sqrt();
            assert!((len - q.distance.abs()).abs() < 1e-12);
        }
    }
}

#[test]
fn random_layouts_are_reproducible_and_solvable() {
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.start_noise.pos = 0.0;
    let sd = cfg.cost.safe_distance;
    let mut a = NavEnv::new(&cfg).unwrap();
    let mut b = NavEnv::new(&cfg).unwrap();
    let mut obs = vec![0.0; a.obs_dim()];
    let mut scratch = GridScratch::default();
    let mut kinds = [0usize; 3];
    for seed in 0..200u64 {
        a.reset(seed, &mut obs);
        b.reset(seed, &mut obs);
        assert_eq!(a.layout(), b.layout(), "seed {seed}");
        let l = a.layout();
        let n = l.obstacles().len();
        assert!((1..=6).contains(&n));
        for o in l.obstacles() {
            kinds[match o {
                Obstacle::Sphere { .. } => 0,
                Obstacle::Box { .. } => 1,
                Obstacle::Cylinder { .. } => 2,
            }] += 1;
        }
        assert!(l.clearance(l.start) >= sd, "seed {seed}: start unsafe");
        assert!(l.clearance(l.goal) >= sd, "seed {seed}: goal unsafe");
        assert!(safe_path_exists(
            l,
            &cfg.random.region,
            cfg.random.grid,
            sd,
            l.start,
            l.goal,
            &mut scratch
        ));
    }
    assert!(kinds.iter().all(|&k| k > 20), "all kinds drawn: {kinds:?}");
    // A wall across the region has no safe path.
    let wall = Obstacle::Box {
        center: [0.0, 0.0, 1.0],
        half_extents: [0.1, 5.0, 5.0],
    };
    let l = Layout::new([-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], &[wall]);
    assert!(!safe_path_exists(
        &l,
        &cfg.random.region,
        0.1,
        sd,
        l.start,
        l.goal,
        &mut scratch
    ));
}

#[test]
fn block_line_puts_obstacles_on_the_way_to_the_goal() {
    // The fraction of layouts whose straight start-goal line comes within 5 cm of an obstacle.
    let blocked_share = |p: f64| {
        let mut cfg = EnvConfig {
            scenario: Scenario::Random,
            ..EnvConfig::default()
        };
        cfg.random.block_line = p;
        let mut env = NavEnv::new(&cfg).unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        let mut blocked = 0;
        for seed in 0..200u64 {
            env.reset(seed, &mut obs);
            let l = env.layout();
            let on_line = (0..=100).any(|k| {
                let t = k as f64 / 100.0;
                let q: [f64; 3] =
                    std::array::from_fn(|i| l.start[i] + t * (l.goal[i] - l.start[i]));
                l.clearance(q) < 0.05
            });
            blocked += usize::from(on_line);
        }
        blocked as f64 / 200.0
    };
    let (off, half, on) = (blocked_share(0.0), blocked_share(0.5), blocked_share(1.0));
    println!("line within 5 cm of an obstacle: {off} (0), {half} (0.5), {on} (1)");
    assert!(off < half && half < on, "{off} {half} {on}");
    assert!(
        on > off + 0.3 && on > 0.5,
        "blocked: {off} without, {on} with block_line = 1"
    );
    // Out of range is an error naming the key.
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.random.block_line = 1.5;
    let err = NavEnv::new(&cfg).unwrap_err().to_string();
    assert!(err.contains("random.block_line"), "{err}");
}

/// Plain breadth-first search over the grid of `safe_path_exists` (the search it replaced).
fn reference_path_exists(
    layout: &Layout,
    region: &Arena,
    h: f64,
    clearance: f64,
    a: [f64; 3],
    b: [f64; 3],
) -> bool {
    let dims: Vec<usize> = (0..3)
        .map(|i| ((region.max[i] - region.min[i]) / h).floor() as usize + 1)
        .collect();
    let cell = |p: [f64; 3]| -> [usize; 3] {
        std::array::from_fn(|i| {
            let k = ((p[i] - region.min[i]) / h).round();
            (k.max(0.0) as usize).min(dims[i] - 1)
        })
    };
    let free = |c: [usize; 3]| {
        let p: [f64; 3] = std::array::from_fn(|i| region.min[i] + c[i] as f64 * h);
        layout.clearance(p) >= clearance
    };
    let (start, goal) = (cell(a), cell(b));
    if !free(start) || !free(goal) {
        return false;
    }
    let mut seen = std::collections::BTreeSet::from([start]);
    let mut queue = std::collections::VecDeque::from([start]);
    while let Some(c) = queue.pop_front() {
        if c == goal {
            return true;
        }
        for i in 0..3 {
            for up in [false, true] {
                if (!up && c[i] == 0) || (up && c[i] + 1 >= dims[i]) {
                    continue;
                }
                let mut n = c;
                n[i] = if up { c[i] + 1 } else { c[i] - 1 };
                if free(n) && seen.insert(n) {
                    queue.push_back(n);
                }
            }
        }
    }
    false
}

#[test]
fn safe_path_search_agrees_with_breadth_first_search() {
    let region = EnvConfig::default().random.region;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut scratch = GridScratch::default();
    let (mut found, mut blocked) = (0, 0);
    for case in 0..150 {
        // Dense clutter (4-6 obstacles: spheres of 0.2-0.36 m, long boxes), so that many pairs
        // have no path.
        let n = rng.random_range(4..=6);
        let mut point = || -> [f64; 3] {
            std::array::from_fn(|i| rng.random_range(region.min[i]..region.max[i]))
        };
        let obstacles: Vec<Obstacle> = (0..n)
            .map(|k| {
                let center = point();
                if k % 2 == 0 {
                    Obstacle::Sphere {
                        center,
                        radius: 0.2 + 0.4 * (k as f64 / 10.0),
                    }
                } else {
                    Obstacle::Box {
                        center,
                        half_extents: [0.6, 0.1 + 0.05 * k as f64, 1.5],
                    }
                }
            })
            .collect();
        let (a, b) = (point(), point());
        let layout = Layout::new(a, b, &obstacles);
        for (h, clearance) in [(0.1, 0.2), (0.2, 0.4)] {
            let want = reference_path_exists(&layout, &region, h, clearance, a, b);
            let got = safe_path_exists(&layout, &region, h, clearance, a, b, &mut scratch);
            assert_eq!(got, want, "case {case}, grid {h}, clearance {clearance}");
            if want {
                found += 1;
            } else {
                blocked += 1;
            }
        }
    }
    // Both answers occur often enough for the comparison to mean something.
    assert!(
        found > 30 && blocked > 30,
        "{found} with a path, {blocked} without"
    );
}

#[test]
fn vec_env_equals_single_envs_stepped_by_hand() {
    for scenario in [Scenario::Crossing, Scenario::Random] {
        let cfg = EnvConfig {
            scenario,
            ..EnvConfig::default()
        };
        let n = 3;
        let seed = 42;
        let mut venv = VecEnv::new(&cfg, n, seed).unwrap();
        venv.reset();
        let d = venv.obs_dim();
        let mut singles: Vec<NavEnv> = (0..n).map(|_| NavEnv::new(&cfg).unwrap()).collect();
        let mut seeders: Vec<ChaCha8Rng> = (0..n as u64).map(|i| stream_rng(seed, i)).collect();
        let mut obs = vec![vec![0.0f32; d]; n];
        for i in 0..n {
            singles[i].reset(seeders[i].next_u64(), &mut obs[i]);
        }
        let mut act_rng = ChaCha8Rng::seed_from_u64(5);
        let mut episodes = 0;
        for _ in 0..600 {
            let actions: Vec<f32> = (0..n * 4)
                .map(|_| act_rng.random_range(-1.0..1.0))
                .collect();
            venv.step(&actions);
            for i in 0..n {
                let info = singles[i].step(&actions[i * 4..i * 4 + 4], &mut obs[i]);
                assert_eq!(venv.infos()[i], info);
                assert_eq!(venv.rewards()[i], info.reward as f32);
                assert_eq!(venv.costs()[i], info.cost as f32);
                assert_eq!(venv.terminated()[i], info.terminated);
                assert_eq!(venv.truncated()[i], info.truncated);
                if info.terminated || info.truncated {
                    episodes += 1;
                    assert_eq!(&venv.final_observations()[i * d..(i + 1) * d], &obs[i][..]);
                    singles[i].reset(seeders[i].next_u64(), &mut obs[i]);
                }
                assert_eq!(&venv.observations()[i * d..(i + 1) * d], &obs[i][..]);
            }
        }
        assert!(episodes > 3, "{scenario:?}: {episodes} episodes");
    }
}

/// `step_many_where` steps exactly the active environments, bit for bit as `step` one by one,
/// and leaves the rows of the others untouched; 19 environments with a mask that changes
/// every step, so groups of every size from 1 to 8 occur.
#[test]
fn step_many_where_steps_only_the_active_environments() {
    let cfg = EnvConfig::default();
    let n = 19;
    let mut many: Vec<NavEnv> = (0..n).map(|_| NavEnv::new(&cfg).unwrap()).collect();
    let d = many[0].obs_dim();
    let mut obs = vec![0.0f32; n * d];
    for (i, e) in many.iter_mut().enumerate() {
        e.reset(i as u64, &mut obs[i * d..(i + 1) * d]);
    }
    let mut one = many.clone();
    let mut obs_one = obs.clone();
    let mut infos = vec![StepInfo::default(); n];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut stepped, mut skipped) = (0, 0);
    for k in 0..200 {
        let actions: Vec<f32> = (0..n * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let active: Vec<bool> = (0..n).map(|_| rng.random_bool(0.7)).collect();
        let (obs_before, infos_before) = (obs.clone(), infos.clone());
        NavEnv::step_many_where(&mut many, &actions, &mut obs, &mut infos, |i| active[i]);
        for i in 0..n {
            let row = i * d..(i + 1) * d;
            if active[i] {
                stepped += 1;
                let info = one[i].step(&actions[i * 4..i * 4 + 4], &mut obs_one[row.clone()]);
                assert_eq!(infos[i], info, "step {k} env {i}");
                assert_eq!(obs[row.clone()], obs_one[row.clone()], "step {k} env {i}");
                if info.terminated || info.truncated {
                    many[i].reset(1000 + k, &mut obs[row.clone()]);
                    one[i].reset(1000 + k, &mut obs_one[row]);
                }
            } else {
                skipped += 1;
                assert_eq!(infos[i], infos_before[i], "step {k} env {i}");
                assert_eq!(obs[row.clone()], obs_before[row], "step {k} env {i}");
            }
        }
    }
    assert!(
        stepped > 2000 && skipped > 800,
        "{stepped} stepped, {skipped} skipped"
    );
}

#[test]
fn snapshot_restore_continues_identically() {
    for (waypoint, distance) in [
        (false, RewardDistance::Straight),
        (true, RewardDistance::Straight),
        (false, RewardDistance::SafePath),
    ] {
        let mut cfg = EnvConfig {
            scenario: Scenario::Random,
            ..EnvConfig::default()
        };
        // The path fields are not in the snapshot: the restore searches them again.
        cfg.obs.waypoint = waypoint;
        cfg.reward.distance = distance;
        snapshot_restore_continues_identically_with(&cfg);
    }
    // The waypoint's route is in the snapshot.
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.obs.waypoint = true;
    cfg.obs.waypoint_hysteresis = 0.3;
    snapshot_restore_continues_identically_with(&cfg);
}

fn snapshot_restore_continues_identically_with(cfg: &EnvConfig) {
    let mut a = VecEnv::new(cfg, 2, 9).unwrap();
    a.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let act = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..8).map(|_| rng.random_range(-0.3..0.3)).collect()
    };
    for _ in 0..100 {
        a.step(&act(&mut rng));
    }
    let snap = a.snapshot();
    let json = serde_json_like(&snap);
    let mut b = VecEnv::new(cfg, 2, 1234).unwrap();
    b.reset();
    b.restore(&json).unwrap();
    assert_eq!(a.observations(), b.observations());
    for _ in 0..300 {
        let x = act(&mut rng);
        a.step(&x);
        b.step(&x);
        assert_eq!(a.observations(), b.observations());
        assert_eq!(a.infos(), b.infos());
    }
}

/// Round-trips a snapshot through JSON text (as checkpoints store it).
fn serde_json_like(s: &VecEnvSnapshot) -> VecEnvSnapshot {
    let text = serde_json::to_string(s).unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn invalid_settings_name_the_key() {
    let cfg = EnvConfig {
        ctrl_hz: 7,
        ..EnvConfig::default()
    };
    assert!(cfg
        .validate()
        .unwrap_err()
        .to_string()
        .contains("env.ctrl_hz"));
    let cfg = EnvConfig {
        physics: "bullet".into(),
        ..EnvConfig::default()
    };
    assert!(cfg
        .validate()
        .unwrap_err()
        .to_string()
        .contains("env.physics"));
    let mut cfg = EnvConfig::default();
    cfg.cost.safe_distance = f64::NAN;
    assert!(cfg
        .validate()
        .unwrap_err()
        .to_string()
        .contains("env.cost.safe_distance"));
    let mut cfg = EnvConfig::default();
    cfg.reward.w_exp = f64::INFINITY;
    assert!(cfg
        .validate()
        .unwrap_err()
        .to_string()
        .contains("reward.w_exp"));
    let mut cfg = EnvConfig::default();
    cfg.obs.waypoint_margin = -0.1;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("env.obs.waypoint_margin"), "{err}");
    let mut cfg = EnvConfig::default();
    cfg.obs.waypoint_lookahead = 0;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("env.obs.waypoint_lookahead"), "{err}");
    let mut cfg = EnvConfig::default();
    cfg.obs.waypoint_climb_factor = 0.5;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("env.obs.waypoint_climb_factor"), "{err}");
    let mut cfg = EnvConfig::default();
    cfg.obs.waypoint_hysteresis = f64::NAN;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("env.obs.waypoint_hysteresis"), "{err}");
}

/// Follows waypoints from the start: the number of hops to reach the goal (None if it does
/// not within 60), checking that every waypoint keeps the safe distance.
fn walk_waypoints(field: &waypoint::WaypointField, layout: &Layout, safe: f64) -> Option<usize> {
    let mut p = layout.start;
    for hop in 0..60 {
        let (w, _) = field.waypoint(p, 3);
        if w == layout.goal {
            return Some(hop);
        }
        let c = layout.clearance(w);
        assert!(c >= safe, "waypoint {w:?} at clearance {c}");
        p = w;
    }
    None
}

/// The path field of `layout` at `cfg`'s clearance (safe distance + waypoint margin).
fn path_field(cfg: &EnvConfig, layout: &Layout) -> waypoint::WaypointField {
    let mut field = waypoint::WaypointField::default();
    field.build(
        layout,
        &cfg.arena,
        cfg.cost.safe_distance + cfg.obs.waypoint_margin,
    );
    field
}

#[test]
fn waypoints_go_around_the_crossing_sphere_and_keep_the_safe_distance() {
    let cfg = EnvConfig::default();
    let layout = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[scenario::REPORT_SPHERE]);
    let mut field = path_field(&cfg, &layout);
    let (w, path) = field.waypoint(layout.start, 3);
    // The straight way is blocked: the path is longer than 2 m and the first waypoint leaves
    // the x axis, while still heading towards the goal.
    assert!(path > 2.05 && path < 2.8, "path {path}");
    let off_axis = (w[1] * w[1] + (w[2] - 1.0) * (w[2] - 1.0)).sqrt();
    assert!(w[0] > 0.2 && off_axis > 0.1, "waypoint {w:?}");
    let hops = walk_waypoints(
        &field,
        &layout,
        cfg.cost.safe_distance + cfg.obs.waypoint_margin,
    )
    .expect("reaches the goal");
    assert!((3..=8).contains(&hops), "{hops} hops");
    // Without obstacles the waypoint is on the straight line and the path is the distance.
    let open = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[]);
    field.build(&open, &cfg.arena, cfg.cost.safe_distance);
    let (w, path) = field.waypoint([0.0, 0.0, 1.0], 3);
    assert!(
        w[1].abs() < 1e-9 && (w[2] - 1.0).abs() < 1e-9 && w[0] > 0.5,
        "{w:?}"
    );
    assert!((path - 2.0).abs() < 1e-9, "{path}");
}

#[test]
fn waypoints_lead_to_the_goal_on_random_layouts() {
    let mut cfg = EnvConfig {
        scenario: Scenario::Random,
        ..EnvConfig::default()
    };
    cfg.obs.waypoint = true;
    let mut env = NavEnv::new(&cfg).unwrap();
    let names = obs_layout(&cfg);
    let at = names.iter().position(|n| n == "waypoint_dx").unwrap();
    assert_eq!(names[at + 3], "waypoint_path");
    assert_eq!(names.len(), env.obs_dim());
    let mut obs = vec![0.0; env.obs_dim()];
    let mut field = waypoint::WaypointField::default();
    let mut reached = 0;
    for seed in 0..60 {
        env.reset(seed, &mut obs);
        let layout = *env.layout();
        field.build(
            &layout,
            &cfg.arena,
            cfg.cost.safe_distance + cfg.obs.waypoint_margin,
        );
        // The observation holds the waypoint of the drone's position.
        let p = env.drone().pos;
        let (w, path) = field.waypoint(p, 3);
        for i in 0..3 {
            assert_eq!(obs[at + i], (w[i] - p[i]) as f32);
        }
        assert_eq!(obs[at + 3], path as f32);
        if walk_waypoints(
            &field,
            &layout,
            cfg.cost.safe_distance + cfg.obs.waypoint_margin,
        )
        .is_some()
        {
            reached += 1;
        }
    }
    // The layouts have a safe path on a 0.1 m grid; the 0.2 m grid finds nearly all of them.
    assert!(reached >= 57, "{reached} of 60 reach the goal");
}

#[test]
fn safe_path_distance_goes_around_the_crossing_sphere() {
    let cfg = EnvConfig::default();
    let layout = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[scenario::REPORT_SPHERE]);
    let mut field = path_field(&cfg, &layout);
    // Before build_reward the reward's distance is the straight one.
    assert_eq!(field.path_distance(layout.start), 2.0);
    field.build_reward();
    let at_start = field.path_distance(layout.start);
    assert!(at_start > 2.05 && at_start < 2.8, "{at_start}");
    // Near the goal it is the straight distance.
    let near = [1.95, 0.02, 1.01];
    let straight =
        |p: [f64; 3]| ((p[0] - 2.0).powi(2) + p[1].powi(2) + (p[2] - 1.0).powi(2)).sqrt();
    assert_eq!(field.path_distance(near), straight(near));
    // Without obstacles it is the straight distance everywhere, off the grid's axes and
    // diagonals too (the grid's own error against the straight line is taken out).
    let open = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[]);
    let mut open_field = waypoint::WaypointField::default();
    open_field.build(&open, &cfg.arena, cfg.cost.safe_distance);
    open_field.build_reward();
    for p in [
        [0.0, 0.1, 1.0],
        [0.0, 0.3, 1.1],
        [0.5, 0.7, 1.3],
        [1.3, -0.45, 0.62],
    ] {
        assert_eq!(open_field.path_distance(p), straight(p), "{p:?}");
    }
    // A goal as close to an obstacle as a random layout allows (safe distance + the layout
    // grid = 0.5 m, about the field's own clearance): the reward's distance is still 0 at
    // the goal and the straight distance next to it.
    let sphere = Obstacle::Sphere {
        center: [1.0, 0.0, 1.0],
        radius: 0.2,
    };
    let goal = [1.72, 0.07, 1.09];
    let tight = Layout::new([0.0, 0.5, 1.0], goal, &[sphere]);
    assert!(
        (tight.clearance(goal) - 0.528).abs() < 0.01,
        "{}",
        tight.clearance(goal)
    );
    let mut tight_field = path_field(&cfg, &tight);
    tight_field.build_reward();
    assert_eq!(tight_field.path_distance(goal), 0.0);
    let beside = [goal[0] + 0.03, goal[1] - 0.02, goal[2]];
    let d_beside = (0.03f64.powi(2) + 0.02f64.powi(2)).sqrt();
    assert!((tight_field.path_distance(beside) - d_beside).abs() < 1e-12);
    // Along the x axis through the sphere's zone the distance does not fall as the straight
    // one does: entering the zone costs more than it saves; it is continuous (at most 10 cm
    // per 1 cm step, also where the cells change).
    let mut last = field.path_distance([0.0, 0.0, 1.0]);
    let mut inside_max: f64 = 0.0;
    for k in 1..=200 {
        let p = [k as f64 * 0.01, 0.0, 1.0];
        let d = field.path_distance(p);
        assert!((d - last).abs() <= 0.1, "{p:?}: {last} -> {d}");
        if layout.clearance(p) < cfg.cost.safe_distance {
            inside_max = inside_max.max(d);
        }
        last = d;
    }
    assert!(inside_max > at_start, "{inside_max} vs {at_start}");
}

#[test]
fn safe_path_reward_is_the_straight_reward_without_obstacles_and_lower_behind_one() {
    // Same states, two reward distances: equal on an open layout, lower behind the sphere;
    // the start is off the grid's axes through the goal.
    let run = |obstacles: Vec<Obstacle>, distance: RewardDistance| -> Vec<f64> {
        let mut cfg = custom([0.0, 0.13, 1.07], [2.0, 0.0, 1.0], obstacles);
        cfg.reward.distance = distance;
        let mut env = NavEnv::new(&cfg).unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(0, &mut obs);
        (0..20)
            .map(|_| env.step(&[0.0; 4], &mut obs).reward)
            .collect()
    };
    let open_straight = run(vec![], RewardDistance::Straight);
    let open_path = run(vec![], RewardDistance::SafePath);
    assert_eq!(open_straight, open_path);
    let straight = run(vec![scenario::REPORT_SPHERE], RewardDistance::Straight);
    let path = run(vec![scenario::REPORT_SPHERE], RewardDistance::SafePath);
    assert!(
        path[0] < straight[0] - 0.01,
        "{} vs {}",
        path[0],
        straight[0]
    );
    // The written config names the option; the default leaves it out.
    let mut cfg = EnvConfig::default();
    assert!(!toml::to_string(&cfg).unwrap().contains("safe_path"));
    cfg.reward.distance = RewardDistance::SafePath;
    assert!(toml::to_string(&cfg)
        .unwrap()
        .contains("distance = \"safe_path\""));
}

#[test]
fn a_climb_factor_sends_the_path_round_an_obstacle_instead_of_over_it() {
    let cfg = EnvConfig::default();
    // A 1 m post on the straight way at 1 m: over its top (z ≥ 1.5 at the clearance of
    // 0.5 m) is about 2.24 m, round it (0.7 m to the side of its axis) about 2.44 m.
    let post = Obstacle::Cylinder {
        center_xy: [1.0, 0.0],
        radius: 0.2,
        height: 1.0,
    };
    let layout = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[post]);
    let clearance = cfg.cost.safe_distance + cfg.obs.waypoint_margin;
    // The waypoints from the start to the goal: the largest height and side offset on the way.
    let extent = |field: &waypoint::WaypointField| {
        let (mut top, mut side, mut p) = (0.0f64, 0.0f64, layout.start);
        for _ in 0..60 {
            let (w, _) = field.waypoint(p, 3);
            assert!(layout.clearance(w) >= clearance - 1e-9, "waypoint {w:?}");
            top = top.max(w[2]);
            side = side.max(w[1].abs());
            if w == layout.goal {
                return (top, side);
            }
            p = w;
        }
        panic!("no goal after 60 waypoints")
    };
    let mut field = waypoint::WaypointField::default();
    field.build(&layout, &cfg.arena, clearance);
    let (top, side) = extent(&field);
    assert!(
        top >= 1.4 && side < 0.3,
        "over the post: top {top}, side {side}"
    );
    let flat = field.waypoint(layout.start, 3);
    // Factor 1 is `build` to the bit.
    field.build_weighted(&layout, &cfg.arena, clearance, 1.0);
    assert_eq!(field.waypoint(layout.start, 3), flat);
    field.build_weighted(&layout, &cfg.arena, clearance, 2.5);
    let (top, side) = extent(&field);
    assert!(
        top < 1.3 && side >= 0.6,
        "round the post: top {top}, side {side}"
    );
    // The observed path length is in the weighted metres: round the post, at least 2.4 m.
    let (_, path) = field.waypoint(layout.start, 3);
    assert!(path > 2.4 && path < 3.0, "path {path}");
}

#[test]
fn a_hysteresis_keeps_the_waypoint_on_one_way_round_an_obstacle() {
    let cfg = EnvConfig::default();
    // The sphere on the straight way, the path kept round it sideways (climb factor 2.5):
    // the ways left and right are equally long.
    let layout = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[scenario::REPORT_SPHERE]);
    let clearance = cfg.cost.safe_distance + cfg.obs.waypoint_margin;
    let mut field = waypoint::WaypointField::default();
    field.build_weighted(&layout, &cfg.arena, clearance, 2.5);
    // A drone on the way to the sphere, swaying 0.12 m to either side: its cell changes
    // side and so does the plain waypoint.
    let sway = |t: usize| {
        [
            0.1 + 0.02 * t as f64,
            if t % 2 == 0 { 0.12 } else { -0.12 },
            1.0,
        ]
    };
    let sides = |w: [f64; 3]| w[1].signum();
    let plain: Vec<f64> = (0..10)
        .map(|t| sides(field.waypoint(sway(t), 3).0))
        .collect();
    assert!(
        plain.windows(2).filter(|s| s[0] != s[1]).count() >= 5,
        "plain waypoint sides {plain:?}"
    );
    let mut committed = u32::MAX;
    let mut kept = Vec::new();
    for t in 0..10 {
        let (w, path) = field.waypoint_sticky(sway(t), 3, 0.3, &mut committed);
        // The path length observed is the plain one.
        assert_eq!(path, field.waypoint(sway(t), 3).1);
        assert!(layout.clearance(w) >= clearance - 1e-9, "waypoint {w:?}");
        assert!(w[1].abs() > 0.1, "waypoint {w:?} beside the sphere");
        // A second call at the same place changes nothing.
        let again = committed;
        assert_eq!(field.waypoint_sticky(sway(t), 3, 0.3, &mut committed).0, w);
        assert_eq!(committed, again);
        kept.push(sides(w));
    }
    assert!(kept.iter().all(|&s| s == kept[0]), "sticky sides {kept:?}");
    // Following the sticky waypoints reaches the goal, and a drone well off the route takes
    // the shorter one: from the far side of the sphere the waypoint is on that side.
    let mut p = layout.start;
    let mut committed = u32::MAX;
    let reached = (0..60).any(|_| {
        p = field.waypoint_sticky(p, 3, 0.3, &mut committed).0;
        p == layout.goal
    });
    assert!(reached, "stuck at {p:?}");
    let mut committed = u32::MAX;
    let first = field
        .waypoint_sticky([0.5, 0.3, 1.0], 3, 0.3, &mut committed)
        .0;
    let other = field
        .waypoint_sticky([0.5, -0.6, 1.0], 3, 0.3, &mut committed)
        .0;
    assert!(
        first[1] > 0.1 && other[1] < -0.1,
        "{first:?} then {other:?}"
    );
}

#[test]
fn waypoint_escapes_to_the_path_instead_of_heading_through_the_obstacle() {
    let cfg = EnvConfig::default();
    let layout = Layout::new([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], &[scenario::REPORT_SPHERE]);
    let clearance = cfg.cost.safe_distance + 0.3;
    let mut field = waypoint::WaypointField::default();
    field.build(&layout, &cfg.arena, clearance);
    // 0.2 m from the sphere on the straight way: this cell and all its neighbours are closer
    // than the path's clearance, so without the escape field the waypoint is the goal,
    // through the sphere.
    let p = [0.6, 0.0, 1.0];
    assert!((layout.clearance(p) - 0.2).abs() < 1e-9);
    let (w, path) = field.waypoint(p, 3);
    assert_eq!(w, layout.goal);
    assert_eq!(path, 1.4);
    // Positions on the path field, before the escape search: their waypoints must not move.
    let probes: Vec<[f64; 3]> = (0..40)
        .map(|i| {
            [
                -0.4 + 0.07 * i as f64,
                0.5 - 0.025 * i as f64,
                1.0 + 0.01 * i as f64,
            ]
        })
        .collect();
    let before: Vec<_> = probes.iter().map(|&q| field.waypoint(q, 3)).collect();
    field.build_escape(false);
    let after: Vec<_> = probes.iter().map(|&q| field.waypoint(q, 3)).collect();
    for ((q, b), a) in probes.iter().zip(&before).zip(&after) {
        if layout.clearance(*q) >= clearance + 0.35 {
            assert_eq!(a, b, "a position on the path field, {q:?}");
        }
    }
    // With it: a waypoint out of the sphere's zone, not the goal, and a way round that is
    // longer than the straight 1.4 m.
    let (w, path) = field.waypoint(p, 3);
    assert_ne!(w, layout.goal);
    assert!(
        layout.clearance(w) > 0.45,
        "waypoint {w:?} at {}",
        layout.clearance(w)
    );
    assert!(path > 1.5 && path < 4.0, "path {path}");
    // Following the waypoints from there reaches the goal without coming closer to the sphere.
    let mut q = p;
    let mut hops = 0;
    while q != layout.goal {
        let (w, _) = field.waypoint(q, 3);
        assert!(layout.clearance(w) > 0.2, "waypoint {w:?}");
        q = w;
        hops += 1;
        assert!(hops < 40, "no goal after 40 hops");
    }
    // In the band where a neighbour is on the path field, "escape" starts from the
    // neighbour nearest the goal and "escape_always" takes the way out; where none is, both
    // take the way out.
    let band: Vec<[f64; 3]> = (0..400)
        .map(|i| {
            [
                0.2 + 0.04 * (i % 20) as f64,
                -0.8 + 0.08 * (i / 20) as f64,
                1.03,
            ]
        })
        .filter(|&q| (0.35..0.7).contains(&layout.clearance(q)))
        .collect();
    let near: Vec<_> = band.iter().map(|&q| field.waypoint(q, 3)).collect();
    let (w_p, path_p) = field.waypoint(p, 3);
    field.build_escape(true);
    assert_eq!(field.waypoint(p, 3), (w_p, path_p));
    let out: Vec<_> = band.iter().map(|&q| field.waypoint(q, 3)).collect();
    let moved = near.iter().zip(&out).filter(|(a, b)| a != b).count();
    assert!(
        moved > band.len() / 2,
        "{moved} of {} band positions moved",
        band.len()
    );
    for (q, (w, _)) in band.iter().zip(&out) {
        assert!(
            layout.clearance(*w) > 0.4,
            "{q:?}: waypoint {w:?} within the safe distance"
        );
    }
}
