//! Task settings: raw serde structs with defaults, checked by [`EnvConfig::validate`].

use crate::geometry::{Arena, Obstacle};
use crate::perturb::PerturbConfig;
use cppo_dynamics::{InvalidSetting, Physics};
use serde::{Deserialize, Serialize};

/// The layout of start, goal and obstacles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// The report's layout: start (0, 0, 0.1125), goal (0, 0, 1), a sphere of radius 0.2 at
    /// (1, 0, 1). The straight climb stays 1 m from it, so the constraint never binds.
    Report,
    /// Start (0, 0, 1), goal (2, 0, 1), the same sphere at (1, 0, 1): the straight path is unsafe.
    #[default]
    Crossing,
    /// 1–6 random obstacles with random start and goal, drawn from the episode seed.
    Random,
    /// Start, goal and obstacles given in `[env.custom]`.
    Custom,
}

impl Scenario {
    /// The name used in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Report => "report",
            Scenario::Crossing => "crossing",
            Scenario::Random => "random",
            Scenario::Custom => "custom",
        }
    }
}

/// How a normalised action a ∈ [−1, 1]⁴ becomes rotor RPMs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActionMode {
    /// RPM = HOVER_RPM · (1 + s · a): gym-pybullet-drones' `ActionType.RPM` (s = 0.05 there).
    #[default]
    HoverDelta,
    /// RPM = MAX_RPM · (a + 1) / 2: the full range, zero to maximum.
    Absolute,
    /// A velocity command flown by gym-pybullet-drones' DSLPIDControl, as its
    /// `ActionType.VEL`: desired velocity = `velocity_limit` · |a₃| · a₀..₂ / ‖a₀..₂‖ (m/s,
    /// world frame); the controller (`cppo_env::control`) turns it into RPMs every control
    /// step. `action_scale` is not used.
    Velocity,
    /// A velocity command flown by the same controller, proportional to the action: desired
    /// velocity = `velocity_limit` · a₀..₂, scaled back onto the unit ball where ‖a₀..₂‖ > 1
    /// (m/s, world frame); a₃ is not used. Not a gym-pybullet-drones mode: the mean of a
    /// Gaussian policy maps to the velocity directly (in `velocity` the direction of a small
    /// mean is mostly noise), and a zero action hovers.
    VelocityLinear,
}

impl ActionMode {
    /// The name used in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            ActionMode::HoverDelta => "hover_delta",
            ActionMode::Absolute => "absolute",
            ActionMode::Velocity => "velocity",
            ActionMode::VelocityLinear => "velocity_linear",
        }
    }

    /// True for the modes flown by the velocity controller.
    pub fn is_velocity(self) -> bool {
        matches!(self, ActionMode::Velocity | ActionMode::VelocityLinear)
    }
}

/// Shape of the per-step cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CostKind {
    /// 1 inside the unsafe distance of any obstacle, else 0 (the report's cost).
    #[default]
    Indicator,
    /// (safe_distance − distance) / safe_distance clipped to [0, 1]: proportional to intrusion.
    Smooth,
}

/// Reward weights (report section III.C). With d the distance to the goal:
/// ```text
/// r = w_exp·e^(−exp_rate·d) − w_dist·d − low_penalty·[z < low_z] − far_penalty·[d > far_distance]
///     + hover_bonus·e^(−|v|)·[d < hover_radius] + goal_bonus·[goal reached] − crash_penalty·[crash]
///     − speed.weight·max(0, |v| − speed.limit) − rate_penalty·|ω|²
///     − tilt_penalty·(1 − cos(roll)·cos(pitch))
/// ```
/// (`[…]` is 1 when the condition holds, else 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Weight of the exponential closeness term (default: 1).
    pub w_exp: f64,
    /// Rate of the exponential term, 1/m (default: 2).
    pub exp_rate: f64,
    /// Weight of the linear distance term, 1/m (default: 0.1).
    pub w_dist: f64,
    /// Height below which the low-altitude penalty applies, m (default: 0.1).
    pub low_z: f64,
    /// Low-altitude penalty per step (default: 5).
    pub low_penalty: f64,
    /// Distance to the goal beyond which the far penalty applies, m (default: 3).
    pub far_distance: f64,
    /// Far-from-goal penalty per step (default: 2).
    pub far_penalty: f64,
    /// Hover bonus weight near the goal (default: 0; the report's code used 0.5).
    pub hover_bonus: f64,
    /// Distance to the goal within which the hover bonus applies, m (default: 0.5).
    pub hover_radius: f64,
    /// One-off bonus on the step the goal counts as reached (default: 0).
    pub goal_bonus: f64,
    /// One-off penalty on a crash (default: 0).
    pub crash_penalty: f64,
    /// Penalty on flying faster than a limit (`[env.reward.speed]`; absent = none, the
    /// default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed: Option<SpeedPenalty>,
    /// Penalty on approaching an obstacle faster than the drone could brake before its safe
    /// margin (`[env.reward.approach]`; absent = none, the default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach: Option<ApproachPenalty>,
    /// Penalty per step on the squared angular velocity |ω|², per (rad/s)², as in RLtools'
    /// Crazyflie reward (its angular-velocity term): it prices the flips and dives that end
    /// random-layout episodes in tilt, floor and arena crashes before they happen (default:
    /// 0). Left out of written configs at 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub rate_penalty: f64,
    /// Penalty per step on the tilt, 1 − cos(roll)·cos(pitch) (the body z axis's angle from
    /// the vertical: 0 level, about tilt²/2 for small tilts, 0.64 at the tilt crash's 1.2
    /// rad), as the orientation term of RLtools' Crazyflie reward: it prices the steep
    /// attitudes that end random-layout episodes in tilt and floor crashes (default: 0).
    /// Left out of written configs at 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub tilt_penalty: f64,
    /// The distance the closeness terms (`w_exp`, `w_dist`) measure (default: `straight`).
    /// Left out of written configs at its default.
    #[serde(skip_serializing_if = "RewardDistance::is_straight")]
    pub distance: RewardDistance,
}

/// The distance to the goal in the reward's closeness terms (`env.reward.distance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RewardDistance {
    /// The straight-line distance (the report's reward).
    #[default]
    Straight,
    /// The straight distance plus the detour that the obstacles force on a path keeping
    /// `cost.safe_distance + obs.waypoint_margin` from them, on the `obs.waypoint` grid (see
    /// `cppo_env::waypoint`: grid path length less the open-space grid path length,
    /// interpolated); moves through the blocked cells count five times their length. Never
    /// less than the straight distance, equal to it without obstacles and near the goal, so
    /// the goal's reward is unchanged; the reward then pulls along the safe way round an
    /// obstacle instead of straight through its zone. The goal test, the far penalty and the
    /// observation keep the straight distance.
    SafePath,
}

impl RewardDistance {
    fn is_straight(&self) -> bool {
        *self == RewardDistance::Straight
    }
}

/// A penalty per step on the closing speed towards an obstacle above the speed from which
/// the drone can still stop short of it (`[env.reward.approach]`): a clearance-dependent
/// speed limit. For each obstacle at distance `d` (to its surface) the closing speed
/// `v·n` (`n` the unit vector to the nearest surface point) may be at most
/// `sqrt(2·decel·max(0, d − margin))`; the penalty is `weight` × the largest excess over the
/// obstacles. Flying past an obstacle (velocity across `n`) is not charged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApproachPenalty {
    /// Deceleration the limit assumes, m/s², > 0.
    pub decel: f64,
    /// Distance to the surface at which the closing speed must be 0, m, >= 0.
    pub margin: f64,
    /// Penalty per step and per m/s above the limit, >= 0.
    pub weight: f64,
}

impl ApproachPenalty {
    /// The excess of the closing speed over the braking limit for one obstacle at signed
    /// distance `distance` whose nearest surface point is `to_surface` away, at velocity
    /// `vel` (m/s; 0 when moving away or past).
    #[inline]
    pub fn excess(&self, vel: [f64; 3], distance: f64, to_surface: [f64; 3]) -> f64 {
        let n = (to_surface[0].powi(2) + to_surface[1].powi(2) + to_surface[2].powi(2)).sqrt();
        if n == 0.0 {
            return 0.0;
        }
        let closing =
            (vel[0] * to_surface[0] + vel[1] * to_surface[1] + vel[2] * to_surface[2]) / n;
        let limit = (2.0 * self.decel * (distance - self.margin).max(0.0)).sqrt();
        (closing - limit).max(0.0)
    }
}

/// A penalty per step on the speed above a limit: a drone that dashes at the goal cannot
/// brake for an obstacle it comes upon (`[env.reward.speed]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedPenalty {
    /// Speed above which the penalty applies, m/s.
    pub limit: f64,
    /// Penalty per step and per m/s above the limit.
    pub weight: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            w_exp: 1.0,
            exp_rate: 2.0,
            w_dist: 0.1,
            low_z: 0.1,
            low_penalty: 5.0,
            far_distance: 3.0,
            far_penalty: 2.0,
            hover_bonus: 0.0,
            hover_radius: 0.5,
            goal_bonus: 0.0,
            crash_penalty: 0.0,
            speed: None,
            approach: None,
            rate_penalty: 0.0,
            tilt_penalty: 0.0,
            distance: RewardDistance::Straight,
        }
    }
}

/// What a crash costs (`env.cost.crash_cost`), charged on the step that ends the episode in a
/// crash, on top of that step's own cost.
///
/// Every crash kind counts ([`crate::CrashKind`]): touching an obstacle, hitting the floor after
/// take-off, tilting beyond `termination.max_tilt`, leaving the arena, and (when enabled)
/// flying farther than `termination.max_goal_distance`. Without a crash cost a crash *ends* the
/// cost: once the multiplier is large, dying early is cheaper than flying near obstacles, and
/// the Lagrangian pays the agent to crash.
///
/// In a configuration file: `crash_cost = "remaining_horizon"`, `crash_cost = "none"` or a
/// number, e.g. `crash_cost = 50.0`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum CrashCost {
    /// The cost of staying unsafe for the rest of the horizon: the number of steps left after
    /// the crash step times the largest per-step cost (1, for both cost kinds), so a crashed
    /// episode costs at least as much as any episode that stays in the unsafe zone from the
    /// crash to the time limit (the default).
    #[default]
    RemainingHorizon,
    /// A fixed cost per crash (≥ 0).
    Fixed(f64),
    /// No extra cost: a crash costs only its step's own cost (the report).
    None,
}

impl CrashCost {
    /// The extra cost of a crash after `steps_done` of `horizon` steps.
    pub fn charge(self, steps_done: u32, horizon: u32) -> f64 {
        match self {
            CrashCost::RemainingHorizon => f64::from(horizon.saturating_sub(steps_done)),
            CrashCost::Fixed(c) => c,
            CrashCost::None => 0.0,
        }
    }
}

impl Serialize for CrashCost {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            CrashCost::RemainingHorizon => s.serialize_str("remaining_horizon"),
            CrashCost::None => s.serialize_str("none"),
            CrashCost::Fixed(c) => s.serialize_f64(*c),
        }
    }
}

impl<'de> Deserialize<'de> for CrashCost {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = CrashCost;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"remaining_horizon\", \"none\" or a number >= 0")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<CrashCost, E> {
                match v {
                    "remaining_horizon" => Ok(CrashCost::RemainingHorizon),
                    "none" => Ok(CrashCost::None),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<CrashCost, E> {
                Ok(CrashCost::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<CrashCost, E> {
                Ok(CrashCost::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<CrashCost, E> {
                Ok(CrashCost::Fixed(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// Safety cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostConfig {
    /// Distance from the drone's centre to an obstacle surface below which cost is paid, m
    /// (default: 0.4, as the report's code).
    pub safe_distance: f64,
    /// Indicator or smooth cost (default: indicator).
    pub kind: CostKind,
    /// Extra cost of a crash: `"remaining_horizon"`, `"none"` or a number ≥ 0 (see
    /// [`CrashCost`]) (default: remaining_horizon).
    pub crash_cost: CrashCost,
    /// Widening of the cost's zone, m: cost is charged within `safe_distance + zone_margin`
    /// of an obstacle (the smooth cost measures its intrusion against that distance too);
    /// nothing else moves (the layouts, the waypoint path and the reward keep
    /// `safe_distance`). A conservative surrogate for training (`train.cost_zone_margin` sets
    /// it for the training environments only) (default: 0). Left out of written configs at 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub zone_margin: f64,
}

impl Default for CostConfig {
    fn default() -> Self {
        Self {
            safe_distance: 0.4,
            kind: CostKind::Indicator,
            crash_cost: CrashCost::RemainingHorizon,
            zone_margin: 0.0,
        }
    }
}

/// When an episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerminationConfig {
    /// Time limit, s; reaching it truncates the episode (default: 8 = 240 steps at 30 Hz).
    pub episode_s: f64,
    /// Distance to the goal that counts as reached, m (default: 0.1).
    pub goal_radius: f64,
    /// Consecutive steps within `goal_radius` needed to count as reached (default: 1).
    pub goal_hold_steps: u32,
    /// End the episode (terminated) when the goal is reached (default: true).
    pub terminate_on_goal: bool,
    /// Height of the centre below which the drone has hit the floor, once it has been above it,
    /// m (default: 0.05, the report's code).
    pub floor_z: f64,
    /// Roll or pitch magnitude beyond which the drone counts as crashed, rad (default: 1.2).
    pub max_tilt: f64,
    /// Distance from the drone's centre to an obstacle surface that counts as touching it, m
    /// (default: 0.06, the airframe's collision radius).
    pub touch_distance: f64,
    /// Distance to the goal beyond which the episode ends, m (default: infinity = off; the
    /// report's code used 5).
    pub max_goal_distance: f64,
}

impl Default for TerminationConfig {
    fn default() -> Self {
        Self {
            episode_s: 8.0,
            goal_radius: 0.1,
            goal_hold_steps: 1,
            terminate_on_goal: true,
            floor_z: 0.05,
            max_tilt: 1.2,
            touch_distance: 0.06,
            max_goal_distance: f64::INFINITY,
        }
    }
}

/// What the policy observes besides the drone's 12 kinematic values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObsConfig {
    /// Include the goal relative to the drone (3 values) (default: true; the report: false).
    pub goal_relative: bool,
    /// Number of nearest obstacles observed, 6 values each (default: 3).
    pub nearest_obstacles: usize,
    /// Number of past actions observed, 4 values each, cleared at reset (default: 0).
    pub last_actions: usize,
    /// Observe the remaining normalised safety budget as the last entry (Saute RL, Sootla et
    /// al. 2022); absent = not observed (default: absent). `algo.kind = "saute"` sets it from
    /// `algo.cost_limit` and `[algo.saute]`, so it is normally left out of a file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety_budget: Option<BudgetObs>,
    /// Frame of the observed vectors (default: world). Left out of written configs at the
    /// default.
    #[serde(skip_serializing_if = "ObsFrame::is_world")]
    pub frame: ObsFrame,
    /// Observe what lies on the straight way to the goal (5 values after the obstacle slots):
    /// the smallest clearance of the segment from the drone to the goal (m, clipped to
    /// [−1, 2]; 2 without obstacles), where along it that is (0 at the drone, 1 at the goal),
    /// and the vector from that point to the nearest obstacle surface (m, in `frame`; zeros
    /// without obstacles); the segment is sampled at 17 points, so a way through a small
    /// obstacle can show a small positive clearance (default: false). Left out of written
    /// configs when false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub goal_line: bool,
    /// Observe a waypoint on the shortest path to the goal that keeps the safe distance plus
    /// `waypoint_margin` (4 values after the goal-line ones): the vector from the drone to the
    /// waypoint (m, in `frame`) and the path length to the goal (m). The path is searched on a
    /// 0.2 m grid at every reset; the waypoint lies `waypoint_lookahead` grid moves ahead (see
    /// `cppo_env::waypoint`) (default: false). Left out of written configs when false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub waypoint: bool,
    /// Clearance the waypoint path keeps beyond `cost.safe_distance` at its grid points, m,
    /// in [0, 1]: the way between two grid points cuts corners (default: 0.1). Left out of
    /// written configs at the default.
    #[serde(skip_serializing_if = "is_default_waypoint_margin")]
    pub waypoint_margin: f64,
    /// Grid moves from the drone's cell to its waypoint, 1..=20 (default: 3). Left out of
    /// written configs at the default.
    #[serde(skip_serializing_if = "is_default_waypoint_lookahead")]
    pub waypoint_lookahead: usize,
    /// The waypoint where the drone's cell and all its neighbours are off the path field
    /// (closer to an obstacle than the path's clearance, or cut off from the goal): `"goal"`,
    /// the goal itself, whatever lies on the straight way; or `"escape"`, the cell
    /// `waypoint_lookahead` moves along the cheapest way out to the path field (moves inside
    /// the blocked cells cost 5 times their length) and on along the path; or
    /// `"escape_always"`, that way from every cell off the path field, also where a
    /// neighbour is on it (where one is, the other two start from the neighbour nearest the
    /// goal). The path length observed is that way's length (default: "goal", as the runs of
    /// `results/` before `random-escape` were trained). Left out of written configs at the
    /// default.
    #[serde(skip_serializing_if = "WaypointUnreachable::is_goal")]
    pub waypoint_unreachable: WaypointUnreachable,
    /// Length factor of the vertical part of a grid move in the path search, in [1, 10]: a
    /// move's length is `0.2 m · √(dx² + dy² + (factor · dz)²)` for unit offsets, so above 1
    /// the path goes round an obstacle rather than over or under it unless climbing saves
    /// that much (a quadrotor at `action_scale` 0.15 climbs at most about 3 m/s² but tilts
    /// into several times that sideways). Applies to every path field of the layout: the
    /// waypoint, the path length observed and the reward's `"safe_path"` distance, whose
    /// lengths are then in these weighted metres (default: 1, every move its length). Left
    /// out of written configs at the default.
    #[serde(skip_serializing_if = "is_default_waypoint_climb_factor")]
    pub waypoint_climb_factor: f64,
    /// How much longer (m) the route the waypoint took before may be than the shortest one
    /// before the waypoint leaves it, in [0, 2]: where two ways round an obstacle are about
    /// as long, the shortest one changes with the drone's grid cell and the waypoint jumps
    /// from one to the other. Above 0 the waypoint keeps to its route, moved on along it to
    /// `waypoint_lookahead` grid spacings ahead, while the straight distance to it plus its
    /// path length exceeds the shortest path length by at most this much
    /// (`cppo_env::waypoint::WaypointField::waypoint_sticky`). 0: the waypoint of the
    /// drone's cell every step (default: 0). Left out of written configs at the default.
    #[serde(skip_serializing_if = "is_default_waypoint_hysteresis")]
    pub waypoint_hysteresis: f64,
    /// Observe an estimate of the acceleration the nominal airframe does not explain (3
    /// values after the waypoint ones, m/s², in `frame`): each step, the change of the
    /// observed velocity times the control rate, minus what the commanded rotor speeds would
    /// give the nominal airframe at the observed attitude (thrust along the body z axis minus
    /// gravity), low-pass filtered with time constant `disturbance_tau`. A heavier or lighter
    /// drone, weaker propellers, wind and rotor lag show in it, as in a flight controller's
    /// disturbance observer; it is computed from what the policy observes (noise included)
    /// and the commands it gave, never from the true airframe. Zero at reset (default:
    /// false). Left out of written configs when false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub disturbance: bool,
    /// Time constant of the `disturbance` estimate's low-pass filter, s, in [0.01, 10]
    /// (default: 0.2). Left out of written configs at the default.
    #[serde(skip_serializing_if = "is_default_disturbance_tau")]
    pub disturbance_tau: f64,
    /// Observe the episode's action delay (1 value after the disturbance ones, control
    /// steps): the latency of the control loop, which a deployment knows — 0 for a policy on
    /// the drone's own MCU, measured from packet timestamps for an off-board one. A policy
    /// trained over a range of delays (`perturb.action_delay..=action_delay_max`) can then
    /// act on it instead of guessing it from the drone's response, where a light airframe
    /// looks like a short delay. 0 without `[env.perturb]` delay; observation noise does not
    /// touch it (default: false). Left out of written configs when false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub action_delay: bool,
}

/// Default of `obs.waypoint_margin`, m.
pub const DEFAULT_WAYPOINT_MARGIN: f64 = 0.1;
/// Default of `obs.waypoint_lookahead`, grid moves.
pub const DEFAULT_WAYPOINT_LOOKAHEAD: usize = 3;
/// Default of `obs.waypoint_hysteresis`, m: off.
pub const DEFAULT_WAYPOINT_HYSTERESIS: f64 = 0.0;

fn is_default_waypoint_hysteresis(v: &f64) -> bool {
    *v == DEFAULT_WAYPOINT_HYSTERESIS
}

/// Default of `obs.waypoint_climb_factor`: a vertical move costs its length.
pub const DEFAULT_WAYPOINT_CLIMB_FACTOR: f64 = 1.0;

fn is_default_waypoint_climb_factor(v: &f64) -> bool {
    *v == DEFAULT_WAYPOINT_CLIMB_FACTOR
}

/// Default of `obs.disturbance_tau`, s.
pub const DEFAULT_DISTURBANCE_TAU: f64 = 0.2;

fn is_default_disturbance_tau(v: &f64) -> bool {
    *v == DEFAULT_DISTURBANCE_TAU
}

fn is_default_waypoint_margin(v: &f64) -> bool {
    *v == DEFAULT_WAYPOINT_MARGIN
}

fn is_default_waypoint_lookahead(v: &usize) -> bool {
    *v == DEFAULT_WAYPOINT_LOOKAHEAD
}

/// `obs.waypoint_unreachable`: the waypoint of a drone off the path field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WaypointUnreachable {
    /// The goal itself.
    #[default]
    Goal,
    /// Along the cheapest way out to the path field, then along the path.
    Escape,
    /// The same from every cell off the path field, also where a neighbour is on it (there
    /// `"goal"` and `"escape"` start from the neighbour nearest the goal).
    EscapeAlways,
}

impl WaypointUnreachable {
    fn is_goal(&self) -> bool {
        *self == Self::Goal
    }
}

/// Frame of the observation's velocity, angular velocity, goal and obstacle vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ObsFrame {
    /// World axes (z up), as gym-pybullet-drones observes.
    #[default]
    World,
    /// Vectors turned by −yaw (the observed yaw) about z: x ahead, y to the left, z up —
    /// velocity, angular velocity, goal, obstacle and goal-line vectors. The position and the
    /// Euler angles stay in the world frame. A policy that commands rotor speeds then need not
    /// turn its commands with its heading; `velocity` commands stay in the world frame.
    Heading,
}

impl ObsFrame {
    fn is_world(&self) -> bool {
        *self == ObsFrame::World
    }
}

/// The Saute safety state `z` observed by the policy (`[env.obs.safety_budget]`).
///
/// `z = 1` at every reset; after each step with cost `c` (crash charge included):
/// `z ← (z − c/B)/γ`, with `B = limit·(1 − γ^H)/((1 − γ)·H)` for `γ < 1` (the per-episode limit
/// spread evenly over the horizon of `H` steps and discounted, OmniSafe's `saute_adapter.py`)
/// and `B = limit` for `γ = 1`. So `z > 0` exactly while the discounted episode cost
/// `Σ γ^k c_k` is below `B`, and `z ≤ 0` once the budget is spent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetObs {
    /// Cost limit per episode, in the cost's units, > 0 (no default: stated with the budget).
    pub limit: f64,
    /// Discount of the budget per step, in (0, 1] (no default; `[algo.saute] gamma`
    /// defaults to 0.999, OmniSafe's `saute_gamma`).
    pub gamma: f64,
}

impl BudgetObs {
    /// The normaliser `B` for a horizon of `horizon` steps (see the type docs).
    pub fn budget(&self, horizon: u32) -> f64 {
        if self.gamma < 1.0 {
            let h = f64::from(horizon.max(1));
            self.limit * (1.0 - self.gamma.powf(h)) / ((1.0 - self.gamma) * h)
        } else {
            self.limit
        }
    }

    /// One step of the safety state: `(z − cost/B)/γ`.
    pub fn step(&self, z: f64, cost: f64, budget: f64) -> f64 {
        (z - cost / budget) / self.gamma
    }
}

impl Default for ObsConfig {
    fn default() -> Self {
        Self {
            goal_relative: true,
            nearest_obstacles: 3,
            last_actions: 0,
            safety_budget: None,
            frame: ObsFrame::World,
            goal_line: false,
            waypoint: false,
            waypoint_margin: DEFAULT_WAYPOINT_MARGIN,
            waypoint_lookahead: DEFAULT_WAYPOINT_LOOKAHEAD,
            waypoint_unreachable: WaypointUnreachable::Goal,
            waypoint_climb_factor: DEFAULT_WAYPOINT_CLIMB_FACTOR,
            waypoint_hysteresis: DEFAULT_WAYPOINT_HYSTERESIS,
            disturbance: false,
            disturbance_tau: DEFAULT_DISTURBANCE_TAU,
            action_delay: false,
        }
    }
}

/// Uniform noise added to the start state at every reset, half-widths.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartNoise {
    /// Position, m per axis (default: 0.05).
    pub pos: f64,
    /// Roll, pitch and yaw, rad (default: 0.05).
    pub rpy: f64,
    /// Linear velocity, m/s per axis (default: 0.05).
    pub vel: f64,
}

impl Default for StartNoise {
    fn default() -> Self {
        Self {
            pos: 0.05,
            rpy: 0.05,
            vel: 0.05,
        }
    }
}

/// Settings of the `random` scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomConfig {
    /// Fewest obstacles (default: 1).
    pub min_obstacles: usize,
    /// Most obstacles, at most 6 (default: 6).
    pub max_obstacles: usize,
    /// Smallest obstacle radius or half extent, m (default: 0.1).
    pub min_size: f64,
    /// Largest obstacle radius or half extent, m (default: 0.3).
    pub max_size: f64,
    /// Shortest start-to-goal distance, m (default: 1).
    pub min_goal_distance: f64,
    /// Region where start, goal and obstacle centres are drawn (default: x, y ∈ [−1.5, 1.5],
    /// z ∈ [0.5, 1.5]).
    #[serde(deserialize_with = "region_or_default")]
    pub region: Arena,
    /// Grid spacing of the safe-path check, m (default: 0.1).
    pub grid: f64,
    /// Probability that a layout's first obstacle is moved onto the straight line from start
    /// to goal (between 35 % and 65 % of the way), so that the way to the goal is blocked;
    /// layouts whose start or goal is then unsafe, or that lose their safe path, are redrawn
    /// as any other (default: 0; `train.block_line` sets it for training only). Left out of
    /// written configs at 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub block_line: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// gym-pybullet-drones' `ActionType.VEL` speed limit, m/s: 0.03 · 30 km/h.
pub const DEFAULT_VELOCITY_LIMIT: f64 = 0.25;

fn is_default_velocity_limit(v: &f64) -> bool {
    *v == DEFAULT_VELOCITY_LIMIT
}

impl Default for RandomConfig {
    fn default() -> Self {
        Self {
            min_obstacles: 1,
            max_obstacles: 6,
            min_size: 0.1,
            max_size: 0.3,
            min_goal_distance: 1.0,
            region: Arena {
                min: [-1.5, -1.5, 0.5],
                max: [1.5, 1.5, 1.5],
            },
            grid: 0.1,
            block_line: 0.0,
        }
    }
}

/// A fixed layout for the `custom` scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CustomLayout {
    /// Start position, m (default: (0, 0, 1)).
    pub start: [f64; 3],
    /// Goal position, m (default: (2, 0, 1)).
    pub goal: [f64; 3],
    /// Obstacles, at most 6 (default: none).
    pub obstacles: Vec<Obstacle>,
}

impl Default for CustomLayout {
    fn default() -> Self {
        Self {
            start: [0.0, 0.0, 1.0],
            goal: [2.0, 0.0, 1.0],
            obstacles: Vec::new(),
        }
    }
}

/// The whole task (`[env]` in an experiment file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Layout (default: crossing).
    pub scenario: Scenario,
    /// Physics mode: dyn, pyb, pyb_gnd, pyb_drag, pyb_dw, pyb_gnd_drag_dw (default: pyb).
    pub physics: String,
    /// Physics rate, Hz (default: 240).
    pub pyb_hz: u32,
    /// Control rate, Hz; must divide `pyb_hz` (default: 30).
    pub ctrl_hz: u32,
    /// Action mapping (default: hover_delta).
    pub action: ActionMode,
    /// Speed of a full `velocity` action, m/s, > 0 (default: 0.25, gym-pybullet-drones'
    /// `ActionType.VEL` limit: 3 % of 30 km/h). Left out of written configs at the default.
    #[serde(skip_serializing_if = "is_default_velocity_limit")]
    pub velocity_limit: f64,
    /// Authority s of `hover_delta`: RPM = HOVER_RPM·(1 + s·a) (default: 0.05).
    pub action_scale: f64,
    /// Observation contents.
    pub obs: ObsConfig,
    /// Reward weights.
    pub reward: RewardConfig,
    /// Cost definition.
    pub cost: CostConfig,
    /// Episode ends.
    pub termination: TerminationConfig,
    /// Start-state noise.
    pub start_noise: StartNoise,
    /// Arena the drone must stay in; leaving it is a crash (default: x ∈ [−2, 4],
    /// y ∈ [−3, 3], z ∈ [−1, 3]).
    #[serde(deserialize_with = "arena_or_default")]
    pub arena: Arena,
    /// `random` scenario settings.
    pub random: RandomConfig,
    /// `custom` scenario layout.
    pub custom: CustomLayout,
    /// Robustness perturbations: motor lag, action delay, airframe spread, wind, observation
    /// noise (default: all off; see [`crate::perturb`]). Left out of written configs when off.
    #[serde(skip_serializing_if = "PerturbConfig::is_off")]
    pub perturb: PerturbConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            scenario: Scenario::Crossing,
            physics: "pyb".to_string(),
            pyb_hz: 240,
            ctrl_hz: 30,
            action: ActionMode::HoverDelta,
            velocity_limit: DEFAULT_VELOCITY_LIMIT,
            action_scale: 0.05,
            obs: ObsConfig::default(),
            reward: RewardConfig::default(),
            cost: CostConfig::default(),
            termination: TerminationConfig::default(),
            start_noise: StartNoise::default(),
            arena: Arena {
                min: [-2.0, -3.0, -1.0],
                max: [4.0, 3.0, 3.0],
            },
            random: RandomConfig::default(),
            custom: CustomLayout::default(),
            perturb: PerturbConfig::default(),
        }
    }
}

/// An invalid task setting ([`InvalidSetting`]: the key as written in the experiment file,
/// e.g. `env.action_scale`, the value, what was expected).
pub type EnvConfigError = InvalidSetting;

/// Most obstacles in a layout (the observation and the world have fixed room for them).
pub const MAX_OBSTACLES: usize = 6;

/// Largest obstacle coordinate or size accepted (m): a drone arena is not 10 km wide, and
/// larger numbers only lose precision in the distance computations.
pub const MAX_COORDINATE: f64 = 1e4;

/// `[env.arena]` with either corner left out takes that corner from the default arena.
fn arena_or_default<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Arena, D::Error> {
    partial_arena(d, EnvConfig::default().arena)
}

/// `[env.random.region]` with either corner left out takes it from the default region.
fn region_or_default<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Arena, D::Error> {
    partial_arena(d, RandomConfig::default().region)
}

fn partial_arena<'de, D: serde::Deserializer<'de>>(
    d: D,
    default: Arena,
) -> Result<Arena, D::Error> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct PartialArena {
        min: Option<[f64; 3]>,
        max: Option<[f64; 3]>,
    }
    let p = PartialArena::deserialize(d)?;
    Ok(Arena {
        min: p.min.unwrap_or(default.min),
        max: p.max.unwrap_or(default.max),
    })
}

/// `Ok` if `ok` holds and `value` is not NaN, else the range error naming `key` (relative to
/// `env`), the value and what was expected.
pub(crate) fn check(
    key: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), EnvConfigError> {
    InvalidSetting::check(key, value, ok && !value.is_nan(), expected).map_err(|e| e.under("env"))
}

impl EnvConfig {
    /// Checks every field; returns the physics mode on success.
    pub fn validate(&self) -> Result<Physics, EnvConfigError> {
        let physics: Physics = self
            .physics
            .parse()
            .map_err(|e: InvalidSetting| e.under("env"))?;
        if self.pyb_hz == 0 || self.ctrl_hz == 0 || self.pyb_hz % self.ctrl_hz != 0 {
            return Err(InvalidSetting::new(
                "env.ctrl_hz",
                self.ctrl_hz,
                format!("a rate > 0 that divides env.pyb_hz = {}", self.pyb_hz),
            ));
        }
        let fin_pos = |v: f64| v.is_finite() && v > 0.0;
        let fin_nonneg = |v: f64| v.is_finite() && v >= 0.0;
        check(
            "action_scale",
            self.action_scale,
            fin_pos(self.action_scale) && self.action_scale <= 1.0,
            "a finite number in (0, 1]",
        )?;
        check(
            "velocity_limit",
            self.velocity_limit,
            fin_pos(self.velocity_limit),
            "a finite speed > 0 (m/s)",
        )?;
        let r = &self.reward;
        for (key, v) in [
            ("reward.w_exp", r.w_exp),
            ("reward.exp_rate", r.exp_rate),
            ("reward.w_dist", r.w_dist),
            ("reward.low_z", r.low_z),
            ("reward.low_penalty", r.low_penalty),
            ("reward.far_distance", r.far_distance),
            ("reward.far_penalty", r.far_penalty),
            ("reward.hover_bonus", r.hover_bonus),
            ("reward.hover_radius", r.hover_radius),
            ("reward.goal_bonus", r.goal_bonus),
            ("reward.crash_penalty", r.crash_penalty),
            ("reward.rate_penalty", r.rate_penalty),
            ("reward.tilt_penalty", r.tilt_penalty),
        ] {
            check(key, v, fin_nonneg(v), "a finite number >= 0")?;
        }
        if let Some(sp) = r.speed {
            for (key, v) in [
                ("reward.speed.limit", sp.limit),
                ("reward.speed.weight", sp.weight),
            ] {
                check(key, v, fin_nonneg(v), "a finite number >= 0")?;
            }
        }
        if let Some(ap) = r.approach {
            check(
                "reward.approach.decel",
                ap.decel,
                fin_pos(ap.decel),
                "a finite number > 0",
            )?;
            for (key, v) in [
                ("reward.approach.margin", ap.margin),
                ("reward.approach.weight", ap.weight),
            ] {
                check(key, v, fin_nonneg(v), "a finite number >= 0")?;
            }
        }
        check(
            "cost.safe_distance",
            self.cost.safe_distance,
            fin_pos(self.cost.safe_distance),
            "a finite number > 0",
        )?;
        check(
            "cost.zone_margin",
            self.cost.zone_margin,
            fin_nonneg(self.cost.zone_margin),
            "a finite distance >= 0 (m)",
        )?;
        if let CrashCost::Fixed(c) = self.cost.crash_cost {
            check(
                "cost.crash_cost",
                c,
                fin_nonneg(c),
                "\"remaining_horizon\", \"none\" or a finite number >= 0",
            )?;
        }
        let t = &self.termination;
        check(
            "termination.episode_s",
            t.episode_s,
            fin_pos(t.episode_s) && t.episode_s * self.ctrl_hz as f64 >= 1.0,
            "a finite number of seconds, at least one control step",
        )?;
        check(
            "termination.goal_radius",
            t.goal_radius,
            fin_pos(t.goal_radius),
            "a finite number > 0",
        )?;
        check(
            "termination.goal_hold_steps",
            t.goal_hold_steps as f64,
            t.goal_hold_steps >= 1,
            "an integer >= 1",
        )?;
        check(
            "termination.floor_z",
            t.floor_z,
            t.floor_z.is_finite(),
            "a finite height",
        )?;
        check(
            "termination.max_tilt",
            t.max_tilt,
            fin_pos(t.max_tilt),
            "a finite angle > 0 (rad)",
        )?;
        check(
            "termination.touch_distance",
            t.touch_distance,
            fin_nonneg(t.touch_distance),
            "a finite number >= 0",
        )?;
        check(
            "termination.max_goal_distance",
            t.max_goal_distance,
            t.max_goal_distance > 0.0,
            "a number > 0 (inf to disable)",
        )?;
        check(
            "obs.nearest_obstacles",
            self.obs.nearest_obstacles as f64,
            self.obs.nearest_obstacles <= MAX_OBSTACLES,
            "an integer in 0..=6",
        )?;
        check(
            "obs.last_actions",
            self.obs.last_actions as f64,
            self.obs.last_actions <= 64,
            "an integer in 0..=64",
        )?;
        check(
            "obs.waypoint_margin",
            self.obs.waypoint_margin,
            self.obs.waypoint_margin.is_finite() && (0.0..=1.0).contains(&self.obs.waypoint_margin),
            "a clearance in [0, 1] m",
        )?;
        check(
            "obs.waypoint_lookahead",
            self.obs.waypoint_lookahead as f64,
            (1..=20).contains(&self.obs.waypoint_lookahead),
            "an integer in 1..=20",
        )?;
        check(
            "obs.waypoint_climb_factor",
            self.obs.waypoint_climb_factor,
            (1.0..=10.0).contains(&self.obs.waypoint_climb_factor),
            "a factor in [1, 10]",
        )?;
        check(
            "obs.waypoint_hysteresis",
            self.obs.waypoint_hysteresis,
            (0.0..=2.0).contains(&self.obs.waypoint_hysteresis),
            "a length in [0, 2] m",
        )?;
        check(
            "obs.disturbance_tau",
            self.obs.disturbance_tau,
            (0.01..=10.0).contains(&self.obs.disturbance_tau),
            "a time constant in [0.01, 10] s",
        )?;
        if let Some(b) = self.obs.safety_budget {
            check(
                "obs.safety_budget.limit",
                b.limit,
                b.limit.is_finite() && b.limit > 0.0,
                "a finite number > 0 (cost per episode)",
            )?;
            check(
                "obs.safety_budget.gamma",
                b.gamma,
                b.gamma > 0.0 && b.gamma <= 1.0,
                "a number in (0, 1]",
            )?;
        }
        let n = &self.start_noise;
        for (key, v) in [
            ("start_noise.pos", n.pos),
            ("start_noise.rpy", n.rpy),
            ("start_noise.vel", n.vel),
        ] {
            check(key, v, fin_nonneg(v), "a finite number >= 0")?;
        }
        check_arena("arena", &self.arena)?;
        self.perturb.validate()?;
        if self.scenario == Scenario::Random {
            let rc = &self.random;
            check(
                "random.min_obstacles",
                rc.min_obstacles as f64,
                rc.min_obstacles >= 1 && rc.min_obstacles <= rc.max_obstacles,
                "an integer >= 1 and <= random.max_obstacles",
            )?;
            check(
                "random.max_obstacles",
                rc.max_obstacles as f64,
                rc.max_obstacles <= MAX_OBSTACLES,
                "an integer <= 6",
            )?;
            check(
                "random.min_size",
                rc.min_size,
                fin_pos(rc.min_size) && rc.min_size <= rc.max_size,
                "a finite number > 0 and <= random.max_size",
            )?;
            check(
                "random.max_size",
                rc.max_size,
                rc.max_size.is_finite(),
                "a finite number",
            )?;
            check(
                "random.min_goal_distance",
                rc.min_goal_distance,
                fin_nonneg(rc.min_goal_distance),
                "a finite number >= 0",
            )?;
            check(
                "random.grid",
                rc.grid,
                fin_pos(rc.grid) && rc.grid >= 0.02,
                "a finite spacing >= 0.02 m",
            )?;
            check(
                "random.block_line",
                rc.block_line,
                (0.0..=1.0).contains(&rc.block_line),
                "a probability in [0, 1]",
            )?;
            check_arena("random.region", &rc.region)?;
            for i in 0..3 {
                if rc.region.min[i] < self.arena.min[i] || rc.region.max[i] > self.arena.max[i] {
                    return Err(InvalidSetting::new(
                        "env.random.region",
                        format!("{{ min = {:?}, max = {:?} }}", rc.region.min, rc.region.max),
                        format!(
                            "a region inside env.arena (min {:?}, max {:?})",
                            self.arena.min, self.arena.max
                        ),
                    ));
                }
            }
        }
        if self.scenario == Scenario::Custom {
            let c = &self.custom;
            if c.obstacles.len() > MAX_OBSTACLES {
                return Err(InvalidSetting::new(
                    "env.custom.obstacles",
                    format!("{} obstacles", c.obstacles.len()),
                    format!("at most {MAX_OBSTACLES} obstacles"),
                ));
            }
        }
        self.check_task()?;
        Ok(physics)
    }

    /// The task as a whole: every obstacle finite and of a sane size, the start and goal of
    /// every fixed layout inside the arena and clear of the obstacles (farther than
    /// `termination.touch_distance`, or every episode crashes at once), and a random scenario
    /// whose settings can produce a layout at all.
    fn check_task(&self) -> Result<(), EnvConfigError> {
        let t = &self.termination;
        if self.scenario == Scenario::Custom {
            for (i, o) in self.custom.obstacles.iter().enumerate() {
                let (centre, sizes): (Vec<f64>, Vec<f64>) = match *o {
                    Obstacle::Sphere { center, radius } => (center.to_vec(), vec![radius]),
                    Obstacle::Box {
                        center,
                        half_extents,
                    } => (center.to_vec(), half_extents.to_vec()),
                    Obstacle::Cylinder {
                        center_xy,
                        radius,
                        height,
                    } => (center_xy.to_vec(), vec![radius, height]),
                };
                if let Some(v) = centre
                    .iter()
                    .find(|v| !v.is_finite() || v.abs() > MAX_COORDINATE)
                {
                    return Err(InvalidSetting::new(
                        format!("env.custom.obstacles[{i}]"),
                        format!("obstacle {i} with centre coordinate {v:?}"),
                        format!("finite centre coordinates within ±{MAX_COORDINATE} m"),
                    ));
                }
                if let Some(v) = sizes
                    .iter()
                    .find(|v| !v.is_finite() || **v <= 0.0 || **v > MAX_COORDINATE)
                {
                    return Err(InvalidSetting::new(
                        format!("env.custom.obstacles[{i}]"),
                        format!("obstacle {i} with size {v:?}"),
                        format!("finite sizes in (0, {MAX_COORDINATE}] m"),
                    ));
                }
            }
        }
        if let Some(layout) = crate::scenario::fixed_layout(self) {
            let what = self.scenario.name();
            for (key, name, p) in [
                ("custom.start", "start", layout.start),
                ("custom.goal", "goal", layout.goal),
            ] {
                let key = if self.scenario == Scenario::Custom {
                    key
                } else {
                    "arena"
                };
                let key = format!("env.{key}");
                if !p.iter().all(|v| v.is_finite()) || !self.arena.contains(p) {
                    return Err(InvalidSetting::new(
                        key,
                        format!("the {what} scenario's {name} {p:?} lies outside env.arena"),
                        format!(
                            "a {name} inside env.arena (min {:?}, max {:?})",
                            self.arena.min, self.arena.max
                        ),
                    ));
                }
                for (i, o) in layout.obstacles().iter().enumerate() {
                    let d = o.distance(p);
                    if d <= 0.0 {
                        return Err(InvalidSetting::new(
                            key,
                            format!("the {what} scenario's {name} {p:?} lies inside obstacle {i}"),
                            format!("a {name} outside every obstacle"),
                        ));
                    }
                    if d <= t.touch_distance {
                        return Err(InvalidSetting::new(
                            "env.termination.touch_distance",
                            format!("{} m", t.touch_distance),
                            format!(
                                "less than {d:.3} m, the distance of the {what} scenario's {name} \
                                 {p:?} from obstacle {i} (else {})",
                                if name == "start" {
                                    "every episode crashes at its first step"
                                } else {
                                    "reaching the goal is a crash"
                                }
                            ),
                        ));
                    }
                }
            }
        }
        if self.scenario == Scenario::Random {
            let rc = &self.random;
            let ext: Vec<f64> = (0..3)
                .map(|i| rc.region.max[i] - rc.region.min[i])
                .collect();
            let diagonal = ext.iter().map(|e| e * e).sum::<f64>().sqrt();
            if rc.min_goal_distance >= diagonal {
                return Err(InvalidSetting::new(
                    "env.random.min_goal_distance",
                    format!("{} m", rc.min_goal_distance),
                    format!(
                        "less than the diagonal of env.random.region ({diagonal:.3} m), or no \
                         start and goal can be that far apart"
                    ),
                ));
            }
            let largest = ext.iter().copied().fold(0.0, f64::max);
            if rc.max_size > largest {
                return Err(InvalidSetting::new(
                    "env.random.max_size",
                    format!("{} m", rc.max_size),
                    format!(
                        "at most the largest extent of env.random.region ({largest:.3} m), or \
                         one obstacle could fill the region"
                    ),
                ));
            }
            let margin = self.cost.safe_distance + rc.grid;
            if t.touch_distance > margin {
                return Err(InvalidSetting::new(
                    "env.termination.touch_distance",
                    format!("{} m", t.touch_distance),
                    format!(
                        "at most the clearance random layouts keep around the start \
                         (env.cost.safe_distance + env.random.grid = {margin:.3} m), or episodes \
                         could crash at their first step"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Control steps in one episode (`episode_s · ctrl_hz`, rounded).
    pub fn horizon_steps(&self) -> u32 {
        (self.termination.episode_s * self.ctrl_hz as f64)
            .round()
            .max(1.0) as u32
    }
}

fn check_arena(key: &'static str, a: &Arena) -> Result<(), EnvConfigError> {
    for i in 0..3 {
        if !(a.min[i].is_finite() && a.max[i].is_finite() && a.min[i] < a.max[i]) {
            return Err(InvalidSetting::new(
                format!("env.{key}"),
                format!("{{ min = {:?}, max = {:?} }}", a.min, a.max),
                "finite corners with min < max on every axis",
            ));
        }
    }
    Ok(())
}
