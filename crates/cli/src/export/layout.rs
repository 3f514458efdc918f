//! What each observation entry is (quantity, unit, frame), from the names `cppo-env` writes
//! into checkpoints ([`cppo_env::obs_layout`]), and where the groups of entries start (for
//! the flight controller's observation adapter).

/// One documented observation entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObsEntry {
    /// Index in the observation vector.
    pub index: usize,
    /// Name as stored in the checkpoint.
    pub name: String,
    /// What it is.
    pub quantity: String,
    /// Unit (`1` for dimensionless).
    pub unit: &'static str,
    /// Frame of reference.
    pub frame: &'static str,
}

const WORLD: &str = "world (z up, gravity -z)";

/// Documentation of one observation name; `None` for a name this cppo version does not know.
pub fn describe(name: &str) -> Option<(String, &'static str, &'static str)> {
    let axis = |s: &str| match s {
        "x" | "dx" => Some("x"),
        "y" | "dy" => Some("y"),
        "z" | "dz" => Some("z"),
        _ => None,
    };
    let d = match name {
        "x" | "y" | "z" => (format!("position {name}"), "m", WORLD),
        "roll" => (
            "roll, rotation about x (PyBullet getEulerFromQuaternion)".into(),
            "rad",
            "body to world",
        ),
        "pitch" => (
            "pitch, rotation about y (PyBullet getEulerFromQuaternion)".into(),
            "rad",
            "body to world",
        ),
        "yaw" => (
            "yaw, rotation about z (PyBullet getEulerFromQuaternion)".into(),
            "rad",
            "body to world",
        ),
        "vx" | "vy" | "vz" => (format!("linear velocity {}", &name[1..]), "m/s", WORLD),
        "wx" | "wy" | "wz" => (
            format!(
                "angular velocity {} (PyBullet getBaseVelocity: not body rates)",
                &name[1..]
            ),
            "rad/s",
            WORLD,
        ),
        cppo_env::SAFETY_BUDGET_OBS => (
            "Saute safety state z: 1 at the start of the flight, then after every control step \
             z <- (z - c/B)/gamma with that step's cost c; B and gamma are [env.obs.safety_budget] \
             of the checkpoint's task (cppo-env BudgetObs); z <= 0 means the budget is spent"
                .into(),
            "1",
            "-",
        ),
        "goal_dx" | "goal_dy" | "goal_dz" => {
            (format!("goal - position, {}", &name[6..]), "m", WORLD)
        }
        "disturbance_ax" | "disturbance_ay" | "disturbance_az" => (
            format!(
                "disturbance observer, {}: the velocity's change times ctrl_hz minus the nominal \
                 airframe's acceleration at the previous command (thrust along the body z axis, \
                 gravity), low-passed (cppo_history_observe); 0 after reset",
                &name[14..]
            ),
            "m/s^2",
            WORLD,
        ),
        cppo_env::ACTION_DELAY_OBS => (
            "the control loop's action delay, control steps: the latency of the deployment \
             (CPPO_ACTION_DELAY_STEPS; 0 on the drone's MCU)"
                .into(),
            "steps",
            "-",
        ),
        _ => {
            if let Some(rest) = name.strip_prefix("obst") {
                let (k, feat) = rest.split_once('_')?;
                let k: usize = k.parse().ok()?;
                let nth = format!("obstacle slot {k} ({} nearest)", ordinal(k + 1));
                match feat {
                    "dx" | "dy" | "dz" => (
                        format!(
                            "{nth}: vector to its nearest surface point, {}",
                            axis(feat)?
                        ),
                        "m",
                        WORLD,
                    ),
                    "dist" => (
                        format!("{nth}: signed distance to its surface (negative inside)"),
                        "m",
                        "-",
                    ),
                    "size" => (
                        format!("{nth}: radius, or largest half extent of a box"),
                        "m",
                        "-",
                    ),
                    "present" => (
                        format!("{nth}: 1 if the slot holds an obstacle, else 0 (and the slot is all zeros)"),
                        "1",
                        "-",
                    ),
                    _ => return None,
                }
            } else if let Some(rest) = name.strip_prefix("act_t-") {
                let (k, r) = rest.split_once('_')?;
                let k: usize = k.parse().ok()?;
                let r: usize = r.parse().ok()?;
                (
                    format!(
                        "action of rotor {r}, {k} control step{} ago, clipped to [-1, 1] (0 after reset)",
                        if k == 1 { "" } else { "s" }
                    ),
                    "1",
                    "-",
                )
            } else {
                return None;
            }
        }
    };
    Some(d)
}

fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (1, x) if x != 11 => "st",
        (2, x) if x != 12 => "nd",
        (3, x) if x != 13 => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

/// Every entry documented; names this version does not know are described as such (the
/// export still works: the network does not care, only the adapter does).
pub fn document(names: &[String]) -> Vec<ObsEntry> {
    names
        .iter()
        .enumerate()
        .map(|(index, name)| {
            let (quantity, unit, frame) = describe(name).unwrap_or_else(|| {
                (
                    "(not documented by this cppo version; see cppo-env)".into(),
                    "?",
                    "?",
                )
            });
            ObsEntry {
                index,
                name: name.clone(),
                quantity,
                unit,
                frame,
            }
        })
        .collect()
}

/// Where the groups of the observation start; `None` for a group the layout lacks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObsGroups {
    /// Index of `goal_dx`.
    pub goal: Option<usize>,
    /// Index of `obst0_dx` and the number of obstacle slots.
    pub obstacles: Option<(usize, usize)>,
    /// Index of the oldest past action and the number of past actions.
    pub last_actions: Option<(usize, usize)>,
    /// Index of `disturbance_ax`.
    pub disturbance: Option<usize>,
    /// Index of `action_delay`.
    pub action_delay: Option<usize>,
}

/// The groups of a layout, found by name.
pub fn groups(names: &[String]) -> ObsGroups {
    let find = |n: &str| names.iter().position(|s| s == n);
    let slots = names.iter().filter(|s| s.ends_with("_present")).count();
    let acts = names.iter().filter(|s| s.starts_with("act_t-")).count();
    ObsGroups {
        goal: find("goal_dx"),
        obstacles: find("obst0_dx").map(|i| (i, slots)),
        last_actions: names
            .iter()
            .position(|s| s.starts_with("act_t-"))
            .map(|i| (i, acts / cppo_env::ACT_DIM)),
        disturbance: find("disturbance_ax"),
        action_delay: find(cppo_env::ACTION_DELAY_OBS),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_the_env_writes_is_documented() {
        let mut cfg = cppo_env::EnvConfig::default();
        for (goal, slots, acts) in [(true, 3, 0), (false, 0, 0), (true, 6, 2), (false, 1, 1)] {
            cfg.obs.goal_relative = goal;
            cfg.obs.disturbance = acts == 2;
            cfg.obs.action_delay = acts == 2;
            cfg.obs.nearest_obstacles = slots;
            cfg.obs.last_actions = acts;
            cfg.obs.safety_budget = (acts == 1).then_some(cppo_env::BudgetObs {
                limit: 5.0,
                gamma: 0.999,
            });
            let names = cppo_env::obs_layout(&cfg);
            for e in document(&names) {
                assert!(describe(&e.name).is_some(), "{} is not documented", e.name);
            }
            let g = groups(&names);
            assert_eq!(g.goal.is_some(), goal);
            assert_eq!(g.obstacles.map_or(0, |o| o.1), slots);
            assert_eq!(g.last_actions.map_or(0, |o| o.1), acts);
            assert_eq!(g.disturbance.is_some(), acts == 2);
            // The delay sits between the observer and the action history.
            assert_eq!(g.action_delay, g.disturbance.map(|i| i + 3));
            if let (Some(d), Some((a, _))) = (g.action_delay, g.last_actions) {
                assert_eq!(a, d + 1);
            }
            if let Some((i, _)) = g.obstacles {
                assert_eq!(i, if goal { 15 } else { 12 });
            }
        }
        assert!(describe("bogus").is_none());
        assert_eq!(ordinal(1), "1st");
        assert_eq!(ordinal(12), "12th");
    }
}
