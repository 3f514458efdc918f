//! Crazyflie 2.x simulator with the physics of gym-pybullet-drones.
//!
//! API skeleton (bodies to be filled in): see `World`, `DroneState`, `DroneParams`, `Physics`.

/// Physical parameters of one airframe (default: Crazyflie 2.x, `cf2x.urdf`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneParams {
    /// Mass in kg (default: 0.027).
    pub mass: f64,
    /// Arm length L in m, used by the DYN model as L/√2 (default: 0.0397).
    pub arm: f64,
    /// Diagonal inertia (Jxx, Jyy, Jzz) in kg m² (default: 1.4e-5, 1.4e-5, 2.17e-5).
    pub inertia: [f64; 3],
    /// Thrust coefficient in N / RPM² (default: 3.16e-10).
    pub kf: f64,
    /// Torque coefficient in N m / RPM² (default: 7.94e-12).
    pub km: f64,
    /// Thrust-to-weight ratio (default: 2.25).
    pub thrust2weight: f64,
    /// Ground-effect coefficient (default: 11.36859).
    pub gnd_eff_coeff: f64,
    /// Propeller radius in m (default: 2.31348e-2).
    pub prop_radius: f64,
    /// Drag coefficients (xy, z) in N s/m per rad/s (default: 9.1785e-7, 10.311e-7).
    pub drag_coeff: [f64; 2],
    /// Downwash coefficients (default: 2267.18, 0.16, -0.11).
    pub dw_coeff: [f64; 3],
    /// Rotor positions in the body frame used by the PYB modes, in m (default: ±0.028).
    pub prop_pos: [[f64; 3]; 4],
    /// Collision cylinder radius in m (default: 0.06).
    pub collision_radius: f64,
    /// Collision cylinder height in m (default: 0.025).
    pub collision_height: f64,
    /// Gravity in m/s² (default: 9.8, as gym-pybullet-drones).
    pub g: f64,
}

/// Physics mode, as gym-pybullet-drones' `Physics` enum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Physics {
    /// Explicit rigid-body model, no damping, no collisions.
    Dyn,
    /// Bullet integration of rotor forces and yaw torque.
    Pyb,
    /// `Pyb` plus ground effect.
    PybGnd,
    /// `Pyb` plus rotor drag.
    PybDrag,
    /// `Pyb` plus downwash.
    PybDw,
    /// `Pyb` plus ground effect, drag and downwash.
    PybGndDragDw,
}

/// State of one drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneState {
    /// Position of the centre of mass, world frame, m.
    pub pos: [f64; 3],
    /// Orientation quaternion (x, y, z, w), body to world.
    pub quat: [f64; 4],
    /// Linear velocity, world frame, m/s.
    pub vel: [f64; 3],
    /// Angular velocity as reported (world frame), rad/s.
    pub ang_vel: [f64; 3],
    /// Body rates kept by DYN, rad/s.
    pub body_rates: [f64; 3],
    /// Orientation before the last physics step (PYB force-direction lag).
    pub prev_quat: [f64; 4],
    /// RPMs applied in the last physics step (drag uses them).
    pub last_rpm: [f64; 4],
    /// Number of floor contact points after the last physics step.
    pub contact: u32,
}

/// Error in a simulator setting.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimConfigError(pub String);
