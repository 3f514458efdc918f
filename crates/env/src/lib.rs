//! The safe-navigation task for the Crazyflie 2.x: fly from a start to a goal among static
//! obstacles, with a dense reward and a safety cost.
//!
//! # The task
//! - **World**: up to six static obstacles ([`Obstacle`]: spheres, axis-aligned boxes,
//!   vertical cylinders standing on the floor) with exact signed point-to-surface distances,
//!   the floor, and an arena box that the drone must not leave.
//! - **Scenarios** ([`Scenario`]): `report` (the report's layout: the straight climb stays
//!   1 m from the sphere, the constraint never binds — a control case where λ → 0 is right),
//!   `crossing` (the straight path to the goal passes through the unsafe zone, so reward and
//!   cost conflict), `random` (1–6 random obstacles, start and goal drawn per episode seed,
//!   outside every unsafe zone, joined by a path that keeps the safe distance on a grid), and
//!   `custom`.
//! - **Action**: a ∈ [−1, 1]⁴, clipped. `hover_delta`: RPM = HOVER_RPM·(1 + s·a), s = 0.05 by
//!   default, exactly gym-pybullet-drones' `ActionType.RPM`. `absolute`: RPM = MAX_RPM·(a+1)/2.
//!   `velocity`: a velocity command (`velocity_limit`·|a₃|·a₀..₂/‖a₀..₂‖, world frame) flown by
//!   gym-pybullet-drones' DSLPIDControl ([`control`]) on the true state; `velocity_linear`:
//!   the same controller flying `velocity_limit`·a₀..₂ (scaled back onto the unit ball).
//!   The report's text says "max 2400 RPM": that cannot be right for this airframe, whose
//!   hover needs 14,468 RPM (2400 RPM gives 2.8 % of the weight), and its code did not clip at
//!   all; we keep gym-pybullet-drones' ±5 % mapping as the default, because a policy that
//!   starts at a = 0 then starts at hover.
//! - **Reward** ([`RewardConfig`]), computed after the step, d = distance to the goal:
//!   `r = e^(−2d) − 0.1·d − 5·[z < 0.1] − 2·[d > 3]` (+ optional hover bonus, goal bonus,
//!   crash penalty). With `reward.distance = "safe_path"` the d of the first two terms adds
//!   the detour a path keeping the safe distance must make ([`waypoint`]), so that the
//!   reward leads round an obstacle's unsafe zone rather than across it; `reward.rate_penalty`
//!   prices the squared angular velocity (flips and dives before they crash) and
//!   `reward.tilt_penalty` the tilt, 1 − cos(roll)·cos(pitch).
//! - **Cost** ([`CostConfig`]): 1 when the centre is closer than `safe_distance` (0.4 m) to
//!   any obstacle surface, else 0; or a smooth variant proportional to the intrusion
//!   (`cost.zone_margin` widens the zone for the cost alone, e.g. in training). A crash
//!   is a violation: the crash step also pays [`CrashCost`] (default: one per step left in
//!   the horizon, as if the drone stayed unsafe until the time limit).
//! - **Episode ends**: goal reached (within `goal_radius` for `goal_hold_steps`) or a crash
//!   (floor after take-off, touching an obstacle, tilt, leaving the arena) set `terminated`;
//!   the time limit (`episode_s` = 8 s = 240 steps at 30 Hz) sets `truncated`, on exactly the
//!   240th step. The two are kept apart so the trainer bootstraps only truncations.
//!
//! # Observation layout (f32)
//! `[x, y, z, roll, pitch, yaw, vx, vy, vz, wx, wy, wz]` (world-frame velocities, PyBullet's
//! Euler angles), then, if `obs.goal_relative`, `goal − position` (3), then for each of the
//! `obs.nearest_obstacles` nearest obstacles (nearest first): the vector from the drone to
//! the nearest surface point (3), the signed distance to the surface (1), the size (radius or
//! largest half extent) (1), and a present flag (1) — zeros for missing obstacles; then, if
//! `obs.goal_line`, the straight way to the goal (5: its smallest clearance, where along it,
//! the vector from there to the nearest surface); then, if `obs.waypoint`, a waypoint on the
//! shortest safe path to the goal (4: the vector to it, the path length; [`waypoint`]); then,
//! if `obs.disturbance`, the acceleration the nominal airframe does not explain (3, m/s²:
//! observed Δv · `ctrl_hz` minus the nominal thrust of the commanded RPMs along the observed
//! body z axis plus gravity, low-passed with `obs.disturbance_tau`; zero at reset); with
//! `obs.frame = "heading"` every vector (velocities, goal, obstacles, goal line, waypoint,
//! disturbance) is turned by −yaw about z; then, if `obs.action_delay`, the episode's action
//! delay in control steps (1, not noised); then, if
//! `obs.last_actions` = k > 0, the last k clipped actions, oldest first (cleared at reset,
//! unlike gym-pybullet-drones' buffer); then, if `obs.safety_budget` is set, the Saute safety
//! state `safety_budget` ([`BudgetObs`]). [`obs_layout`] names every entry; checkpoints store it.
//!
//! # Robustness perturbations
//! `[env.perturb]` ([`PerturbConfig`], module [`perturb`]) adds rotor lag and rate limit, an
//! action delay, a per-episode airframe spread, wind with gusts and observation noise; all
//! off by default, and then nothing changes, to the bit.
//!
//! # Difficulty (a training curriculum)
//! [`NavEnv::set_difficulty`] / [`VecEnv::set_difficulty`] set a difficulty d ∈ [0, 1]
//! (default 1, the full task) that every later episode start applies, so an episode in
//! progress keeps its draws: the `[env.perturb]` magnitudes are scaled by d (see
//! [`Perturber::reset`]) and a `random` layout has at most [`max_obstacles_at`] obstacles.
//! d = 0 is the nominal task with `min_obstacles`; d = 1 is bit-identical to an environment
//! that never heard of a difficulty. The trainer's `[train.curriculum]` sets it per epoch.
//!
//! # Determinism
//! Every random draw comes from ChaCha8 streams: environment `i` of a [`VecEnv`] draws its
//! episode seeds from stream `i` of the run seed, and an episode (layout and start noise) is a
//! pure function of its episode seed. Same seed, same actions → identical outputs.
//!
//! ```
//! use cppo_env::{EnvConfig, NavEnv};
//! let mut cfg = EnvConfig::default(); // crossing
//! cfg.start_noise.pos = 0.0;
//! cfg.start_noise.rpy = 0.0;
//! cfg.start_noise.vel = 0.0;
//! let mut env = NavEnv::new(&cfg).unwrap();
//! let mut obs = vec![0.0f32; env.obs_dim()];
//! env.reset(7, &mut obs);
//! assert_eq!(obs.len(), 12 + 3 + 3 * 6);
//! assert_eq!(&obs[12..15], &[2.0, 0.0, 0.0]); // the goal is 2 m ahead
//! let info = env.step(&[0.0; 4], &mut obs); // hover: d stays 2
//! assert!((info.reward - ((-4.0f64).exp() - 0.2)).abs() < 1e-6);
//! assert_eq!(info.cost, 0.0); // 0.8 m from the sphere's surface
//! ```

pub mod config;
pub mod control;
pub mod geometry;
pub mod perturb;
pub mod scenario;
pub mod task;
pub mod vec_env;
pub mod waypoint;

pub use config::{
    ActionMode, ApproachPenalty, BudgetObs, CostConfig, CostKind, CrashCost, CustomLayout,
    EnvConfig, EnvConfigError, ObsConfig, ObsFrame, RandomConfig, RewardConfig, RewardDistance,
    Scenario, SpeedPenalty, StartNoise, TerminationConfig, WaypointUnreachable, MAX_OBSTACLES,
};
pub use cppo_dynamics::InvalidSetting;
pub use geometry::{Arena, Obstacle, SurfaceQuery};
pub use perturb::{
    fill_standard_normal, standard_normal, AirframeConfig, MotorConfig, ObsNoiseConfig,
    PerturbConfig, PerturbSnapshot, Perturber, SpreadKind, WindConfig, NORMAL_SAMPLER,
};
pub use scenario::{max_obstacles_at, random_layout, safe_path_exists, GridScratch, Layout};
pub use task::{
    obs_dim, obs_layout, CrashKind, EnvSnapshot, NavEnv, StepInfo, ACTION_DELAY_OBS, ACT_DIM,
    OBSTACLE_FEATURES, SAFETY_BUDGET_OBS,
};
pub use vec_env::{stream_rng, RngState, VecEnv, VecEnvShard, VecEnvSnapshot};
