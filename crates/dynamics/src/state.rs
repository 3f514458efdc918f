//! Per-drone state.

use crate::math::{euler_from_quat, mat_t_vec, reported_quat, rotation_matrix};

/// State of one drone: what gym-pybullet-drones keeps in PyBullet and in the env, plus the two
/// pieces of history its physics depends on (`prev_quat`, `last_rpm`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneState {
    /// Position of the centre of mass, world frame, m.
    pub pos: [f64; 3],
    /// Orientation quaternion (x, y, z, w), body to world, unit length: the integrated state
    /// (in the PYB modes Bullet's stored orientation, continuous in sign; in DYN the value the
    /// env reads back from PyBullet). [`DroneState::reported_quat`] gives what the env reports.
    pub quat: [f64; 4],
    /// Linear velocity, world frame, m/s.
    pub vel: [f64; 3],
    /// Angular velocity as reported by the env (PyBullet's `getBaseVelocity`), world frame,
    /// rad/s. In DYN it is R(q before the step) · ω_body (a quirk of the env).
    pub ang_vel: [f64; 3],
    /// Body rates p, q, r in rad/s, the state DYN integrates (the env's `rpy_rates`). The PYB
    /// modes integrate the world angular velocity instead and do not update this field; use
    /// [`DroneState::body_ang_vel`] there.
    pub body_rates: [f64; 3],
    /// Orientation before the last physics step (the PYB force-direction lag: forces applied in
    /// the link frame are rotated to the world with this orientation). Equal to `quat` right
    /// after a reset.
    pub prev_quat: [f64; 4],
    /// RPMs applied in the last physics step (the drag model uses them); zeros after a reset.
    pub last_rpm: [f64; 4],
    /// Number of floor contact points: after [`crate::World::step_physics`], after that step;
    /// after [`crate::World::step_control`], the largest count seen over its physics steps.
    /// 0 = airborne.
    pub contact: u32,
}

impl DroneState {
    /// State right after a reset at the given pose and velocities (world frame): `prev_quat =
    /// quat`, `last_rpm = 0`, `contact = 0`, `body_rates = R(quat)ᵀ ang_vel`. The quaternion
    /// is used as given (pass a unit quaternion, e.g. from [`crate::quat_from_rpy`]).
    pub fn new(pos: [f64; 3], quat: [f64; 4], vel: [f64; 3], ang_vel: [f64; 3]) -> Self {
        let body_rates = mat_t_vec(&rotation_matrix(quat), ang_vel);
        Self {
            pos,
            quat,
            vel,
            ang_vel,
            body_rates,
            prev_quat: quat,
            last_rpm: [0.0; 4],
            contact: 0,
        }
    }

    /// Level and at rest at `pos`.
    pub fn at_rest(pos: [f64; 3]) -> Self {
        Self::new(pos, [0.0, 0.0, 0.0, 1.0], [0.0; 3], [0.0; 3])
    }

    /// The orientation as gym-pybullet-drones sees it (PyBullet's
    /// `getBasePositionAndOrientation`, see [`crate::reported_quat`]): sign-canonical, so it
    /// can differ from `quat` by the sign, and in the last bit.
    pub fn reported_quat(&self) -> [f64; 4] {
        reported_quat(self.quat)
    }

    /// Roll, pitch, yaw in rad, as the env computes them (`getEulerFromQuaternion` of the
    /// reported quaternion).
    pub fn rpy(&self) -> [f64; 3] {
        euler_from_quat(self.reported_quat())
    }

    /// Rotation matrix body → world of the current orientation.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        rotation_matrix(self.quat)
    }

    /// The reported (world) angular velocity expressed in the current body frame, rad/s.
    pub fn body_ang_vel(&self) -> [f64; 3] {
        mat_t_vec(&self.rotation(), self.ang_vel)
    }
}
