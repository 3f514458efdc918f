//! One navigation environment: a drone, a layout, reward, cost and episode ends.

use crate::config::{
    ActionMode, CostKind, EnvConfig, EnvConfigError, ObsFrame, RewardDistance, Scenario,
    WaypointUnreachable,
};
use crate::control::{linear_velocity_target, velocity_target, VelocityController};
use crate::perturb::{PerturbSnapshot, Perturber};
use crate::scenario::{fixed_layout, random_layout, GridScratch, Layout};
use crate::waypoint::WaypointField;
use cppo_dynamics::{quat_from_rpy, reported_quat, DroneParams, DroneState, SimConfig, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Observation values of `obs.goal_line`: clearance, position along the line, vector (3).
pub const GOAL_LINE_FEATURES: usize = 5;
/// Observation values of `obs.waypoint`: vector to the waypoint (3), path length (1).
pub const WAYPOINT_FEATURES: usize = 4;
/// Observation values of `obs.disturbance`: the unexplained acceleration (3).
pub const DISTURBANCE_FEATURES: usize = 3;

/// Name of the `obs.action_delay` entry in [`obs_layout`].
pub const ACTION_DELAY_OBS: &str = "action_delay";
/// Name of the Saute safety-state entry in [`obs_layout`].
pub const SAFETY_BUDGET_OBS: &str = "safety_budget";
/// Number of actions (one per rotor).
pub const ACT_DIM: usize = 4;
/// Observation values per observed obstacle: vector to the nearest surface point (3), distance
/// to the surface (1), size (1), present flag (1).
pub const OBSTACLE_FEATURES: usize = 6;

/// Why an episode ended in a crash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CrashKind {
    /// The drone came below `termination.floor_z` after having been above it.
    Floor,
    /// The drone touched an obstacle (`termination.touch_distance`).
    Obstacle,
    /// Roll or pitch beyond `termination.max_tilt`.
    Tilt,
    /// The drone left the arena.
    OutOfArena,
    /// Farther from the goal than `termination.max_goal_distance`.
    TooFar,
}

impl CrashKind {
    /// Short name for logs.
    pub fn name(self) -> &'static str {
        match self {
            CrashKind::Floor => "floor",
            CrashKind::Obstacle => "obstacle",
            CrashKind::Tilt => "tilt",
            CrashKind::OutOfArena => "out_of_arena",
            CrashKind::TooFar => "too_far",
        }
    }
}

/// What one step returned besides the observation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepInfo {
    /// Reward of this step.
    pub reward: f64,
    /// Cost of this step (on a crash step, including `env.cost.crash_cost`).
    pub cost: f64,
    /// The episode ended for good (goal reached or crash): no bootstrap.
    pub terminated: bool,
    /// The episode hit the time limit: bootstrap from the final observation.
    pub truncated: bool,
    /// The goal counted as reached on this step.
    pub goal_reached: bool,
    /// The crash that ended the episode, if any.
    pub crash: Option<CrashKind>,
    /// Distance from the drone's centre to the nearest obstacle surface, m.
    pub clearance: f64,
    /// Distance to the goal, m.
    pub goal_distance: f64,
    /// Sum of rewards of the episode so far (including this step).
    pub ep_return: f64,
    /// Sum of costs of the episode so far.
    pub ep_cost: f64,
    /// Steps of the episode so far.
    pub ep_len: u32,
    /// Whether the goal has been reached in this episode.
    pub ep_goal: bool,
    /// Smallest clearance seen in this episode, m.
    pub ep_min_clearance: f64,
    /// The Saute safety state `z` after this step's cost (`env.obs.safety_budget`; 1 when it
    /// is not observed). `z ≤ 0`: the episode's budget is spent.
    pub safety_budget: f64,
}

/// Everything that changes during an episode, for checkpoints (resuming mid-episode).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    /// Drone state: pos, quat, vel, ang_vel, body_rates, prev_quat, last_rpm (24 values) and
    /// contact.
    pub drone: Vec<f64>,
    /// Contact count.
    pub contact: u32,
    /// Start, goal (6 values).
    pub start_goal: Vec<f64>,
    /// Obstacles of the current layout.
    pub obstacles: Vec<crate::geometry::Obstacle>,
    /// Step, goal-hold counter, took-off flag, goal flag.
    pub counters: (u32, u32, bool, bool),
    /// Episode return, cost and minimum clearance (None: infinite, no obstacles; JSON has no
    /// infinity).
    pub totals: (f64, f64, Option<f64>),
    /// Past actions.
    pub last_actions: Vec<f32>,
    /// Perturbation state (absent when `env.perturb` is off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturb: Option<PerturbSnapshot>,
    /// The Saute safety state `z` (absent when `env.obs.safety_budget` is not set).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety_budget: Option<f64>,
    /// The velocity controller's last Euler angles and attitude integral (6 values; absent
    /// unless `env.action = "velocity"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_ctrl: Option<Vec<f64>>,
    /// The `obs.disturbance` estimate and the observed velocity it differences against (6
    /// values; absent unless `env.obs.disturbance`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<Vec<f64>>,
    /// The waypoint's cell of the last observation (absent unless
    /// `env.obs.waypoint_hysteresis` is above 0; `u32::MAX`: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint_cell: Option<u32>,
}

/// One environment. Step with [`NavEnv::step`], start episodes with [`NavEnv::reset`].
#[derive(Debug, Clone)]
pub struct NavEnv {
    cfg: EnvConfig,
    params: DroneParams,
    world: World,
    perturb: Perturber,
    layout: Layout,
    scratch: GridScratch,
    /// The `obs.waypoint` path field of the current layout (empty without the option).
    waypoints: WaypointField,
    /// The layout `waypoints` was searched for (fixed layouts are searched once).
    waypoints_for: Option<Layout>,
    /// The waypoint's cell of the last observation with `obs.waypoint_hysteresis`
    /// (`u32::MAX`: none yet this episode).
    waypoint_committed: u32,
    obs_dim: usize,
    horizon: u32,
    step_count: u32,
    goal_hold: u32,
    took_off: bool,
    ep_goal: bool,
    ep_return: f64,
    ep_cost: f64,
    ep_min_clearance: f64,
    last_actions: Vec<f32>,
    /// Saute safety state `z` (1 at reset; unused without `obs.safety_budget`).
    budget_z: f64,
    /// The `velocity` action mode's flight controller (unused in the RPM modes).
    vel_ctrl: VelocityController,
    /// Its normaliser `B` ([`crate::BudgetObs::budget`] of the horizon).
    budget_norm: f64,
    /// Difficulty applied at the next resets ([`NavEnv::set_difficulty`]).
    difficulty: f64,
    /// The `obs.disturbance` estimate, m/s² (world frame).
    disturbance: [f64; 3],
    /// The observed velocity of the last observation, m/s (for `obs.disturbance`).
    observed_vel: [f64; 3],
    /// Thrust the nominal airframe makes at this step's commanded rotor speeds, N (set by
    /// the step, read by its `finish_step`).
    commanded_thrust: f64,
    /// The estimate's filter gain per control step, 1 − exp(−1/(ctrl_hz · disturbance_tau)).
    disturbance_alpha: f64,
}

/// Length of the observation for a configuration.
pub fn obs_dim(cfg: &EnvConfig) -> usize {
    12 + if cfg.obs.goal_relative { 3 } else { 0 }
        + OBSTACLE_FEATURES * cfg.obs.nearest_obstacles
        + if cfg.obs.goal_line {
            GOAL_LINE_FEATURES
        } else {
            0
        }
        + if cfg.obs.waypoint {
            WAYPOINT_FEATURES
        } else {
            0
        }
        + if cfg.obs.disturbance {
            DISTURBANCE_FEATURES
        } else {
            0
        }
        + usize::from(cfg.obs.action_delay)
        + ACT_DIM * cfg.obs.last_actions
        + usize::from(cfg.obs.safety_budget.is_some())
}

/// Names of the observation entries, in order (written into checkpoints).
pub fn obs_layout(cfg: &EnvConfig) -> Vec<String> {
    let mut names: Vec<String> = [
        "x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "wx", "wy", "wz",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    // Vectors in the heading frame are named with a `_h` suffix: an adapter written for
    // world-frame entries must not take them for those.
    let h = |n: &str| match cfg.obs.frame {
        ObsFrame::World => n.to_string(),
        ObsFrame::Heading => format!("{n}_h"),
    };
    for n in &mut names[6..12] {
        *n = h(n);
    }
    if cfg.obs.goal_relative {
        names.extend(["goal_dx", "goal_dy", "goal_dz"].map(h));
    }
    for k in 0..cfg.obs.nearest_obstacles {
        for f in ["dx", "dy", "dz"] {
            names.push(h(&format!("obst{k}_{f}")));
        }
        for f in ["dist", "size", "present"] {
            names.push(format!("obst{k}_{f}"));
        }
    }
    if cfg.obs.goal_line {
        names.extend(["line_clearance", "line_at"].map(String::from));
        names.extend(["line_dx", "line_dy", "line_dz"].map(h));
    }
    if cfg.obs.waypoint {
        names.extend(["waypoint_dx", "waypoint_dy", "waypoint_dz"].map(h));
        names.push("waypoint_path".to_string());
    }
    if cfg.obs.disturbance {
        names.extend(["disturbance_ax", "disturbance_ay", "disturbance_az"].map(h));
    }
    if cfg.obs.action_delay {
        names.push(ACTION_DELAY_OBS.to_string());
    }
    for k in 0..cfg.obs.last_actions {
        for r in 0..ACT_DIM {
            names.push(format!("act_t-{}_{r}", cfg.obs.last_actions - k));
        }
    }
    if cfg.obs.safety_budget.is_some() {
        names.push(SAFETY_BUDGET_OBS.to_string());
    }
    names
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl NavEnv {
    /// A new environment; call [`NavEnv::reset`] before stepping.
    pub fn new(cfg: &EnvConfig) -> Result<Self, EnvConfigError> {
        let physics = cfg.validate()?;
        let params = DroneParams::cf2x();
        let mut sim = SimConfig::new(physics);
        sim.pyb_hz = cfg.pyb_hz;
        sim.ctrl_hz = cfg.ctrl_hz;
        sim.motor = cfg.perturb.motor.sim();
        // Keys relative to the simulator's settings; env.pyb_hz and env.ctrl_hz are theirs.
        let mut world = World::new(params, sim).map_err(|e| e.under("env"))?;
        let layout = fixed_layout(cfg).unwrap_or_else(|| Layout::new([0.0; 3], [0.0; 3], &[]));
        world.add_drone(DroneState::at_rest(layout.start));
        Ok(Self {
            cfg: cfg.clone(),
            params,
            world,
            perturb: Perturber::new(&cfg.perturb, params, cfg.ctrl_hz),
            layout,
            scratch: GridScratch::default(),
            waypoints: WaypointField::default(),
            waypoints_for: None,
            waypoint_committed: u32::MAX,
            obs_dim: obs_dim(cfg),
            horizon: cfg.horizon_steps(),
            step_count: 0,
            goal_hold: 0,
            took_off: false,
            ep_goal: false,
            ep_return: 0.0,
            ep_cost: 0.0,
            ep_min_clearance: f64::INFINITY,
            last_actions: vec![0.0; ACT_DIM * cfg.obs.last_actions],
            budget_z: 1.0,
            vel_ctrl: VelocityController::default(),
            budget_norm: cfg
                .obs
                .safety_budget
                .map_or(1.0, |b| b.budget(cfg.horizon_steps())),
            difficulty: 1.0,
            disturbance: [0.0; 3],
            observed_vel: [0.0; 3],
            commanded_thrust: 0.0,
            disturbance_alpha: 1.0
                - (-1.0 / (f64::from(cfg.ctrl_hz) * cfg.obs.disturbance_tau)).exp(),
        })
    }

    /// Sets the difficulty d ∈ [0, 1] of the episodes started from now on (the episode in
    /// progress keeps its draws): the `[env.perturb]` magnitudes scale with d (see
    /// [`crate::perturb`]) and a `random` layout has at most
    /// [`crate::scenario::max_obstacles_at`] obstacles. 1 (the default) is the full task, bit
    /// for bit as without a difficulty; 0 is the nominal airframe and `min_obstacles`. Values
    /// outside [0, 1] are clamped, NaN counts as 1. A setting, like the configuration: not
    /// part of [`NavEnv::snapshot`] (the episode's own difficulty is).
    pub fn set_difficulty(&mut self, difficulty: f64) {
        self.difficulty = if difficulty.is_nan() {
            1.0
        } else {
            difficulty.clamp(0.0, 1.0)
        };
    }

    /// The difficulty of the next episodes ([`NavEnv::set_difficulty`]).
    pub fn difficulty(&self) -> f64 {
        self.difficulty
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Episode length limit in control steps.
    pub fn horizon(&self) -> u32 {
        self.horizon
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The current layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The drone's state.
    pub fn drone(&self) -> &DroneState {
        self.world.drone(0)
    }

    /// The `obs.disturbance` observer's state: the estimate (m/s², world frame) and the
    /// observed velocity it differences against next (m/s); `None` without the option.
    pub fn disturbance_observer(&self) -> Option<([f64; 3], [f64; 3])> {
        self.cfg
            .obs
            .disturbance
            .then_some((self.disturbance, self.observed_vel))
    }

    /// The perturbations of the current episode (`env.perturb`).
    pub fn perturbation(&self) -> &Perturber {
        &self.perturb
    }

    /// The simulated world (its airframe is the episode's, see [`Perturber`]).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Searches the path fields of the current layout that the observation
    /// (`obs.waypoint`) and the reward (`reward.distance = "safe_path"`) use.
    fn build_waypoints(&mut self) {
        let path_reward = self.cfg.reward.distance == RewardDistance::SafePath;
        if self.waypoints_for == Some(self.layout) {
            return;
        }
        if self.cfg.obs.waypoint || path_reward {
            self.waypoints_for = Some(self.layout);
            self.waypoints.build_weighted(
                &self.layout,
                &self.cfg.arena,
                self.cfg.cost.safe_distance + self.cfg.obs.waypoint_margin,
                self.cfg.obs.waypoint_climb_factor,
            );
        }
        if path_reward {
            self.waypoints.build_reward();
        }
        if self.cfg.obs.waypoint {
            match self.cfg.obs.waypoint_unreachable {
                WaypointUnreachable::Goal => {}
                WaypointUnreachable::Escape => self.waypoints.build_escape(false),
                WaypointUnreachable::EscapeAlways => self.waypoints.build_escape(true),
            }
        }
    }

    /// Starts an episode whose layout (for `random`) and start noise come from `episode_seed`;
    /// writes the first observation.
    pub fn reset(&mut self, episode_seed: u64, obs: &mut [f32]) {
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed);
        if self.cfg.scenario == Scenario::Random {
            self.layout = random_layout(
                &self.cfg.random,
                self.cfg.cost.safe_distance,
                self.difficulty,
                &mut rng,
                &mut self.scratch,
            );
        }
        self.build_waypoints();
        let n = self.cfg.start_noise;
        let mut u = |w: f64| -> f64 { w * (2.0 * rng.random::<f64>() - 1.0) };
        let s = self.layout.start;
        let pos = [s[0] + u(n.pos), s[1] + u(n.pos), s[2] + u(n.pos)];
        let rpy = [u(n.rpy), u(n.rpy), u(n.rpy)];
        let vel = [u(n.vel), u(n.vel), u(n.vel)];
        // PyBullet stores a reset orientation after its rotation-matrix round trip, so the
        // start quaternion is the reported one, bit for bit.
        let quat = reported_quat(quat_from_rpy(rpy));
        self.world
            .set_drone(0, DroneState::new(pos, quat, vel, [0.0; 3]));
        self.perturb
            .reset(episode_seed, self.difficulty, &mut self.world);
        self.step_count = 0;
        self.goal_hold = 0;
        self.took_off = pos[2] > self.cfg.termination.floor_z;
        self.ep_goal = false;
        self.ep_return = 0.0;
        self.ep_cost = 0.0;
        self.ep_min_clearance = self.layout.clearance(pos);
        self.last_actions.fill(0.0);
        self.budget_z = 1.0;
        self.vel_ctrl.reset(self.world.drone(0).rpy());
        self.disturbance = [0.0; 3];
        let st = *self.world.drone(0);
        self.observed_vel = self.observed(&st, st.rpy()).0.vel;
        self.waypoint_committed = u32::MAX;
        self.write_obs(obs);
    }

    /// The state and Euler angles as the policy observes them (noise and bias added when
    /// `env.perturb` perturbs observations).
    fn observed(&self, st: &DroneState, rpy: [f64; 3]) -> (DroneState, [f64; 3]) {
        if self.perturb.perturbs_observations() {
            self.perturb.observe(st, rpy)
        } else {
            (*st, rpy)
        }
    }

    /// Remembers the nominal thrust of this step's rotor command (for `obs.disturbance`).
    fn note_command(&mut self, rpm: &[f64; 4]) {
        if self.cfg.obs.disturbance {
            self.commanded_thrust = self.params.kf * rpm.iter().map(|w| w * w).sum::<f64>();
        }
    }

    /// One step of the `obs.disturbance` estimate from the new observed state: the observed
    /// acceleration minus the nominal airframe's at the commanded thrust, low-passed.
    fn update_disturbance(&mut self, seen: &DroneState, seen_rpy: [f64; 3]) {
        let hz = f64::from(self.cfg.ctrl_hz);
        let (sr, cr) = seen_rpy[0].sin_cos();
        let (sp, cp) = seen_rpy[1].sin_cos();
        let (sy, cy) = seen_rpy[2].sin_cos();
        // Body z axis in the world frame (PyBullet's Euler angles: R = Rz(yaw) Ry(pitch) Rx(roll)).
        let body_z = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr];
        let per_mass = self.commanded_thrust / self.params.mass;
        let alpha = self.disturbance_alpha;
        for i in 0..3 {
            let measured = (seen.vel[i] - self.observed_vel[i]) * hz;
            let gravity = if i == 2 { self.params.g } else { 0.0 };
            let expected = per_mass * body_z[i] - gravity;
            self.disturbance[i] += alpha * (measured - expected - self.disturbance[i]);
        }
        self.observed_vel = seen.vel;
    }

    /// Maps a normalised action (clipped to [−1, 1]) to rotor RPMs. In the `velocity` mode
    /// this runs the flight controller, whose state advances: call it once per control step
    /// (it is [`NavEnv::step`]'s own first half; calling it beside `step` advances the
    /// controller twice).
    pub fn action_to_rpm(&mut self, action: &[f32]) -> [f64; 4] {
        let mut a = [0.0; ACT_DIM];
        for i in 0..ACT_DIM {
            let v = (action[i] as f64).clamp(-1.0, 1.0);
            // NaN actions become hover (the clamp keeps NaN): never feed NaN to the physics.
            a[i] = if v.is_nan() { 0.0 } else { v };
        }
        match self.cfg.action {
            ActionMode::HoverDelta => {
                a.map(|v| self.params.hover_rpm() * (1.0 + self.cfg.action_scale * v))
            }
            ActionMode::Absolute => a.map(|v| self.params.max_rpm() * (v + 1.0) / 2.0),
            ActionMode::Velocity | ActionMode::VelocityLinear => {
                let target = if self.cfg.action == ActionMode::Velocity {
                    velocity_target(a, self.cfg.velocity_limit)
                } else {
                    linear_velocity_target(a, self.cfg.velocity_limit)
                };
                let dt = 1.0 / f64::from(self.cfg.ctrl_hz);
                self.vel_ctrl
                    .rpm(&self.params, self.world.drone(0), target, dt)
            }
        }
    }

    /// Applies `action` for one control step; writes the next observation.
    pub fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepInfo {
        let rpm = self.action_to_rpm(action);
        self.note_command(&rpm);
        let rpm = self.perturb.command(rpm, &mut self.world);
        self.world.step_control(&[rpm]);
        self.finish_step(action, obs)
    }

    /// [`NavEnv::step`] of every environment: `envs[i]` takes action row `i` of `actions`
    /// (N × 4), writes observation row `i` of `obs` (N × obs_dim) and returns `infos[i]`; the
    /// results are bit for bit those of `envs[i].step(..)` in turn. Faster, because the physics
    /// of environments with the same simulator setup (e.g. clones) runs four at a time (see
    /// [`World::step_control_each`]). All environments must have the same observation length.
    pub fn step_many(
        envs: &mut [NavEnv],
        actions: &[f32],
        obs: &mut [f32],
        infos: &mut [StepInfo],
    ) {
        Self::step_many_where(envs, actions, obs, infos, |_| true);
    }

    /// [`NavEnv::step_many`] of the environments `i` for which `active(i)` holds; the others
    /// are not stepped and their rows of `obs` and `infos` are left as they are (a vector
    /// env's sub-environments that are reset on this step instead). The stepped ones get bit
    /// for bit what [`NavEnv::step`] gives them.
    pub fn step_many_where(
        envs: &mut [NavEnv],
        actions: &[f32],
        obs: &mut [f32],
        infos: &mut [StepInfo],
        active: impl Fn(usize) -> bool,
    ) {
        let n = envs.len();
        let d = envs.first().map_or(0, |e| e.obs_dim);
        assert!(
            actions.len() == n * ACT_DIM && obs.len() == n * d && infos.len() == n,
            "step_many: sizes do not match {n} environments"
        );
        // Eight active environments at a time: their physics runs in two groups of four.
        const GROUP: usize = 8;
        let mut todo = envs.iter_mut().enumerate().filter(|(i, _)| active(*i));
        loop {
            let mut group: [Option<(usize, &mut NavEnv)>; GROUP] = Default::default();
            let mut len = 0;
            for slot in &mut group {
                let Some(next) = todo.next() else { break };
                *slot = Some(next);
                len += 1;
            }
            if len == 0 {
                break;
            }
            let mut rpm = [[0.0; 4]; GROUP];
            for ((i, e), r) in group.iter_mut().flatten().zip(&mut rpm) {
                assert_eq!(e.obs_dim, d, "step_many: observation lengths differ");
                let cmd = e.action_to_rpm(&actions[*i * ACT_DIM..(*i + 1) * ACT_DIM]);
                e.note_command(&cmd);
                *r = e.perturb.command(cmd, &mut e.world);
            }
            World::step_control_each(
                group
                    .iter_mut()
                    .flatten()
                    .zip(rpm)
                    .map(|((_, e), r)| (&mut e.world, r)),
            );
            for (i, e) in group.iter_mut().flatten() {
                let i = *i;
                infos[i] = e.finish_step(
                    &actions[i * ACT_DIM..(i + 1) * ACT_DIM],
                    &mut obs[i * d..(i + 1) * d],
                );
            }
            if len < GROUP {
                break;
            }
        }
    }

    /// Everything of [`NavEnv::step`] after the physics: bookkeeping, episode ends, reward,
    /// cost and the observation.
    fn finish_step(&mut self, action: &[f32], obs: &mut [f32]) -> StepInfo {
        if !self.last_actions.is_empty() {
            self.last_actions.copy_within(ACT_DIM.., 0);
            let n = self.last_actions.len();
            for i in 0..ACT_DIM {
                self.last_actions[n - ACT_DIM + i] = action[i].clamp(-1.0, 1.0);
            }
        }
        self.step_count += 1;
        let st = *self.world.drone(0);
        let p = st.pos;
        let t = &self.cfg.termination;
        let d = dist3(p, self.layout.goal);
        // Obstacle distances once, for the clearance and the observation.
        let dists = self.obstacle_distances(p);
        let clearance = dists[..self.layout.obstacles().len()]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        self.ep_min_clearance = self.ep_min_clearance.min(clearance);

        let rpy = st.rpy();
        let crash = if self.took_off && p[2] < t.floor_z {
            Some(CrashKind::Floor)
        } else if clearance < t.touch_distance {
            Some(CrashKind::Obstacle)
        } else if rpy[0].abs() > t.max_tilt || rpy[1].abs() > t.max_tilt {
            Some(CrashKind::Tilt)
        } else if !self.cfg.arena.contains(p) {
            Some(CrashKind::OutOfArena)
        } else if d > t.max_goal_distance {
            Some(CrashKind::TooFar)
        } else {
            None
        };
        if p[2] > t.floor_z {
            self.took_off = true;
        }
        if d < t.goal_radius {
            self.goal_hold += 1;
        } else {
            self.goal_hold = 0;
        }
        let goal_now = !self.ep_goal && self.goal_hold >= t.goal_hold_steps;
        if goal_now {
            self.ep_goal = true;
        }

        let r = &self.cfg.reward;
        let speed = (st.vel[0].powi(2) + st.vel[1].powi(2) + st.vel[2].powi(2)).sqrt();
        let d_reward = match r.distance {
            RewardDistance::Straight => d,
            RewardDistance::SafePath => self.waypoints.path_distance(p),
        };
        let mut reward = r.w_exp * (-r.exp_rate * d_reward).exp() - r.w_dist * d_reward;
        if p[2] < r.low_z {
            reward -= r.low_penalty;
        }
        if d > r.far_distance {
            reward -= r.far_penalty;
        }
        if d < r.hover_radius {
            reward += r.hover_bonus * (-speed).exp();
        }
        if goal_now {
            reward += r.goal_bonus;
        }
        if crash.is_some() {
            reward -= r.crash_penalty;
        }
        if let Some(sp) = r.speed {
            reward -= sp.weight * (speed - sp.limit).max(0.0);
        }
        if r.rate_penalty > 0.0 {
            let w = st.ang_vel;
            reward -= r.rate_penalty * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        }
        if r.tilt_penalty > 0.0 {
            reward -= r.tilt_penalty * (1.0 - rpy[0].cos() * rpy[1].cos());
        }
        if let Some(ap) = r.approach {
            let excess = self
                .layout
                .obstacles()
                .iter()
                .map(|o| {
                    let q = o.query(p);
                    ap.excess(st.vel, q.distance, q.to_surface)
                })
                .fold(0.0, f64::max);
            reward -= ap.weight * excess;
        }

        let sd = self.cfg.cost.safe_distance + self.cfg.cost.zone_margin;
        let mut cost = match self.cfg.cost.kind {
            CostKind::Indicator => f64::from(u8::from(clearance < sd)),
            CostKind::Smooth => ((sd - clearance) / sd).clamp(0.0, 1.0),
        };
        if crash.is_some() {
            // A crash is a violation: it must not end the cost (see `CrashCost`).
            cost += self
                .cfg
                .cost
                .crash_cost
                .charge(self.step_count, self.horizon);
        }

        let terminated = crash.is_some() || (goal_now && t.terminate_on_goal);
        let truncated = !terminated && self.step_count >= self.horizon;
        self.ep_return += reward;
        self.ep_cost += cost;
        if let Some(b) = self.cfg.obs.safety_budget {
            self.budget_z = b.step(self.budget_z, cost, self.budget_norm);
        }
        self.perturb.after_step();
        // The believed state once, for the disturbance estimate and the observation; two
        // branches, as in `write_obs_from`, because `observed` (a copy of the state) measured
        // +44 instructions a step on the nominal path (callgrind, `vec_env_step_flying`).
        if self.perturb.perturbs_observations() {
            let (seen, seen_rpy) = self.perturb.observe(&st, rpy);
            if self.cfg.obs.disturbance {
                self.update_disturbance(&seen, seen_rpy);
            }
            self.write_obs_seen(obs, &seen, seen_rpy, &dists);
        } else {
            if self.cfg.obs.disturbance {
                self.update_disturbance(&st, rpy);
            }
            self.write_obs_seen(obs, &st, rpy, &dists);
        }
        StepInfo {
            reward,
            cost,
            terminated,
            truncated,
            goal_reached: goal_now,
            crash,
            clearance,
            goal_distance: d,
            ep_return: self.ep_return,
            ep_cost: self.ep_cost,
            ep_len: self.step_count,
            ep_goal: self.ep_goal,
            ep_min_clearance: self.ep_min_clearance,
            safety_budget: self.budget_z,
        }
    }

    /// Signed distance from `p` to each obstacle of the layout, in layout order (entries past
    /// the obstacle count are unused).
    #[inline]
    fn obstacle_distances(&self, p: [f64; 3]) -> [f64; crate::config::MAX_OBSTACLES] {
        let mut out = [f64::INFINITY; crate::config::MAX_OBSTACLES];
        for (o, d) in self.layout.obstacles().iter().zip(out.iter_mut()) {
            *d = o.distance(p);
        }
        out
    }

    /// Writes the observation of the current state (layout in the crate docs). With
    /// `obs.waypoint_hysteresis` it also records the waypoint's route (hence `&mut`); writing
    /// it again at the same state gives the same observation, as after a restore.
    pub fn write_obs(&mut self, obs: &mut [f32]) {
        let st = *self.world.drone(0);
        let dists = self.obstacle_distances(st.pos);
        self.write_obs_from(obs, &st, st.rpy(), &dists);
    }

    /// [`NavEnv::write_obs`] with the drone's Euler angles and the obstacle distances already
    /// computed.
    fn write_obs_from(
        &mut self,
        obs: &mut [f32],
        st: &DroneState,
        rpy: [f64; 3],
        dists: &[f64; crate::config::MAX_OBSTACLES],
    ) {
        if self.perturb.perturbs_observations() {
            let (seen, seen_rpy) = self.perturb.observe(st, rpy);
            self.write_obs_seen(obs, &seen, seen_rpy, dists);
        } else {
            self.write_obs_seen(obs, st, rpy, dists);
        }
    }

    /// [`NavEnv::write_obs_from`] with the state and Euler angles as the policy believes them
    /// (`env.perturb`'s noise and bias already added; `dists` are the true state's).
    fn write_obs_seen(
        &mut self,
        obs: &mut [f32],
        st: &DroneState,
        rpy: [f64; 3],
        dists: &[f64; crate::config::MAX_OBSTACLES],
    ) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        // Observation noise: everything below is computed from the state the policy believes.
        // The distances only order the obstacle slots: with one obstacle there is nothing to
        // order (the crossing layout), and the slots query the believed position anyway.
        let noisy_dists;
        let dists = if self.perturb.perturbs_observations()
            && self.layout.obstacles().len() > 1
            && self.cfg.obs.nearest_obstacles > 0
        {
            noisy_dists = self.obstacle_distances(st.pos);
            &noisy_dists
        } else {
            dists
        };
        let p = st.pos;
        let kin = [
            p[0],
            p[1],
            p[2],
            rpy[0],
            rpy[1],
            rpy[2],
            st.vel[0],
            st.vel[1],
            st.vel[2],
            st.ang_vel[0],
            st.ang_vel[1],
            st.ang_vel[2],
        ];
        // Vectors in the observation frame: world, or turned by −yaw about z.
        let heading = self.cfg.obs.frame == ObsFrame::Heading;
        let (sin_yaw, cos_yaw) = if heading {
            rpy[2].sin_cos()
        } else {
            (0.0, 1.0)
        };
        let turn = |v: [f64; 3]| -> [f64; 3] {
            if heading {
                [
                    cos_yaw * v[0] + sin_yaw * v[1],
                    -sin_yaw * v[0] + cos_yaw * v[1],
                    v[2],
                ]
            } else {
                v
            }
        };
        let mut kin = kin;
        if heading {
            for g in [6, 9] {
                let v = turn([kin[g], kin[g + 1], kin[g + 2]]);
                kin[g..g + 3].copy_from_slice(&v);
            }
        }
        for i in 0..12 {
            obs[i] = kin[i] as f32;
        }
        let mut k = 12;
        if self.cfg.obs.goal_relative {
            let g = self.layout.goal;
            let v = turn([g[0] - p[0], g[1] - p[1], g[2] - p[2]]);
            for i in 0..3 {
                obs[k + i] = v[i] as f32;
            }
            k += 3;
        }
        let slots = self.cfg.obs.nearest_obstacles;
        if slots > 0 {
            // Nearest first: a fixed-size insertion sort over at most 6 obstacles.
            let obstacles = self.layout.obstacles();
            let mut order = [(f64::INFINITY, 0usize); crate::config::MAX_OBSTACLES];
            for j in 0..obstacles.len() {
                order[j] = (dists[j], j);
            }
            let n = obstacles.len();
            order[..n].sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for s in 0..slots {
                let out = &mut obs[k + s * OBSTACLE_FEATURES..k + (s + 1) * OBSTACLE_FEATURES];
                if s < n {
                    let o = &obstacles[order[s].1];
                    let q = o.query(p);
                    let to = turn(q.to_surface);
                    out[0] = to[0] as f32;
                    out[1] = to[1] as f32;
                    out[2] = to[2] as f32;
                    out[3] = q.distance as f32;
                    out[4] = o.size() as f32;
                    out[5] = 1.0;
                } else {
                    out.fill(0.0);
                }
            }
            k += slots * OBSTACLE_FEATURES;
        }
        if self.cfg.obs.goal_line {
            let out = &mut obs[k..k + GOAL_LINE_FEATURES];
            let obstacles = self.layout.obstacles();
            if obstacles.is_empty() {
                out.copy_from_slice(&[2.0, 0.0, 0.0, 0.0, 0.0]);
            } else {
                // The segment sampled at 17 points: cheap, but coarse on long ways (0.27 m
                // apart on 4.4 m), so a way through a small obstacle can show a small
                // positive clearance.
                let g = self.layout.goal;
                let (mut worst, mut at, mut point) = (f64::INFINITY, 0.0, p);
                for i in 0..=16 {
                    let t = f64::from(i) / 16.0;
                    let q = [
                        p[0] + t * (g[0] - p[0]),
                        p[1] + t * (g[1] - p[1]),
                        p[2] + t * (g[2] - p[2]),
                    ];
                    let c = obstacles
                        .iter()
                        .map(|o| o.distance(q))
                        .fold(f64::INFINITY, f64::min);
                    if c < worst {
                        (worst, at, point) = (c, t, q);
                    }
                }
                let nearest = obstacles
                    .iter()
                    .map(|o| o.query(point))
                    .min_by(|a, b| a.distance.total_cmp(&b.distance))
                    .map_or([0.0; 3], |q| turn(q.to_surface));
                out[0] = worst.clamp(-1.0, 2.0) as f32;
                out[1] = at as f32;
                for i in 0..3 {
                    out[2 + i] = nearest[i] as f32;
                }
            }
            k += GOAL_LINE_FEATURES;
        }
        if self.cfg.obs.waypoint {
            let lookahead = self.cfg.obs.waypoint_lookahead;
            let hysteresis = self.cfg.obs.waypoint_hysteresis;
            let (w, path) = if hysteresis > 0.0 {
                self.waypoints.waypoint_sticky(
                    p,
                    lookahead,
                    hysteresis,
                    &mut self.waypoint_committed,
                )
            } else {
                self.waypoints.waypoint(p, lookahead)
            };
            let v = turn([w[0] - p[0], w[1] - p[1], w[2] - p[2]]);
            let out = &mut obs[k..k + WAYPOINT_FEATURES];
            for i in 0..3 {
                out[i] = v[i] as f32;
            }
            out[3] = path as f32;
            k += WAYPOINT_FEATURES;
        }
        if self.cfg.obs.disturbance {
            let v = turn(self.disturbance);
            for i in 0..3 {
                obs[k + i] = v[i] as f32;
            }
            k += DISTURBANCE_FEATURES;
        }
        if self.cfg.obs.action_delay {
            // Known to the deployment, not sensed: observation noise does not touch it.
            obs[k] = self.perturb.episode_delay() as f32;
            k += 1;
        }
        obs[k..k + self.last_actions.len()].copy_from_slice(&self.last_actions);
        if self.cfg.obs.safety_budget.is_some() {
            // The budget is bookkeeping, not a sensor: observation noise does not touch it.
            obs[k + self.last_actions.len()] = self.budget_z as f32;
        }
    }

    /// Whether the waypoint keeps to its route (`obs.waypoint_hysteresis` above 0), a state
    /// of the episode.
    fn sticky_waypoint(&self) -> bool {
        self.cfg.obs.waypoint && self.cfg.obs.waypoint_hysteresis > 0.0
    }

    /// The state that changes during an episode.
    pub fn snapshot(&self) -> EnvSnapshot {
        let s = self.world.drone(0);
        let mut drone = Vec::with_capacity(24);
        drone.extend_from_slice(&s.pos);
        drone.extend_from_slice(&s.quat);
        drone.extend_from_slice(&s.vel);
        drone.extend_from_slice(&s.ang_vel);
        drone.extend_from_slice(&s.body_rates);
        drone.extend_from_slice(&s.prev_quat);
        drone.extend_from_slice(&s.last_rpm);
        let mut start_goal = self.layout.start.to_vec();
        start_goal.extend_from_slice(&self.layout.goal);
        EnvSnapshot {
            drone,
            contact: s.contact,
            start_goal,
            obstacles: self.layout.obstacles().to_vec(),
            counters: (self.step_count, self.goal_hold, self.took_off, self.ep_goal),
            totals: (
                self.ep_return,
                self.ep_cost,
                Some(self.ep_min_clearance).filter(|v| v.is_finite()),
            ),
            last_actions: self.last_actions.clone(),
            perturb: self.perturb.snapshot(),
            safety_budget: self
                .cfg
                .obs
                .safety_budget
                .is_some()
                .then_some(self.budget_z),
            velocity_ctrl: self.cfg.action.is_velocity().then(|| {
                let c = &self.vel_ctrl;
                let mut v = c.last_rpy.to_vec();
                v.extend_from_slice(&c.integral_rpy);
                v
            }),
            disturbance: self.cfg.obs.disturbance.then(|| {
                let mut v = self.disturbance.to_vec();
                v.extend_from_slice(&self.observed_vel);
                v
            }),
            waypoint_cell: self.sticky_waypoint().then_some(self.waypoint_committed),
        }
    }

    /// Restores a [`NavEnv::snapshot`]; errors if its sizes do not fit this environment.
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), String> {
        if snap.drone.len() != 24
            || snap.start_goal.len() != 6
            || snap.obstacles.len() > crate::config::MAX_OBSTACLES
            || snap.last_actions.len() != self.last_actions.len()
            || snap.safety_budget.is_some() != self.cfg.obs.safety_budget.is_some()
            || snap.safety_budget.is_some_and(|z| !z.is_finite())
            || snap.velocity_ctrl.as_ref().map(Vec::len)
                != self.cfg.action.is_velocity().then_some(6)
            || snap
                .velocity_ctrl
                .as_ref()
                .is_some_and(|v| v.iter().any(|x| !x.is_finite()))
            || snap.disturbance.as_ref().map(Vec::len) != self.cfg.obs.disturbance.then_some(6)
            || snap.waypoint_cell.is_some() != self.sticky_waypoint()
            || snap
                .disturbance
                .as_ref()
                .is_some_and(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err("environment snapshot does not match the configuration".into());
        }
        let d = &snap.drone;
        let a3 = |i: usize| [d[i], d[i + 1], d[i + 2]];
        let a4 = |i: usize| [d[i], d[i + 1], d[i + 2], d[i + 3]];
        let mut st = DroneState::new(a3(0), a4(3), a3(7), a3(10));
        st.body_rates = a3(13);
        st.prev_quat = a4(16);
        st.last_rpm = a4(20);
        st.contact = snap.contact;
        self.world.set_drone(0, st);
        self.perturb
            .restore(snap.perturb.as_ref(), &mut self.world)?;
        let sg = &snap.start_goal;
        self.layout = Layout::new(
            [sg[0], sg[1], sg[2]],
            [sg[3], sg[4], sg[5]],
            &snap.obstacles,
        );
        self.build_waypoints();
        (self.step_count, self.goal_hold, self.took_off, self.ep_goal) = snap.counters;
        let min_clearance;
        (self.ep_return, self.ep_cost, min_clearance) = snap.totals;
        self.ep_min_clearance = min_clearance.unwrap_or(f64::INFINITY);
        self.last_actions.copy_from_slice(&snap.last_actions);
        self.budget_z = snap.safety_budget.unwrap_or(1.0);
        if let Some(v) = &snap.velocity_ctrl {
            self.vel_ctrl.last_rpy = [v[0], v[1], v[2]];
            self.vel_ctrl.integral_rpy = [v[3], v[4], v[5]];
        }
        if let Some(v) = &snap.disturbance {
            self.disturbance = [v[0], v[1], v[2]];
            self.observed_vel = [v[3], v[4], v[5]];
        }
        self.waypoint_committed = snap.waypoint_cell.unwrap_or(u32::MAX);
        Ok(())
    }
}
