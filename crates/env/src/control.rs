//! The velocity action mode's flight controller: gym-pybullet-drones' `DSLPIDControl` with
//! its Crazyflie 2.x (CF2X) gains, driven as its `ActionType.VEL` drives it (target position =
//! the current one, target yaw = the current yaw, target velocity from the action), once per
//! control step.
//!
//! Differences from the reference, on purpose: the controller's state (the attitude integral
//! and the last Euler angles of its rate estimate) is reset at every episode start, where
//! gym-pybullet-drones creates the controller once and never resets it; the target rotation is
//! used as a matrix, without the reference's round trip through Euler angles and a
//! quaternion (equal up to rounding). The controller knows only the nominal airframe (mass and
//! KF), as a real one does: with `[env.perturb.airframe]` on, the drone it flies differs. It
//! flies on the true state: `[env.perturb.obs_noise]` reaches only the policy's observation
//! (a real controller would see the estimator's noise too), and an action delay delays its
//! RPM output.

use cppo_dynamics::{euler_from_quat, rotation_matrix, DroneParams, DroneState};

/// Force gains on the velocity error, N per m/s (x, y, z): DSLPIDControl's `D_COEFF_FOR`.
/// (Its P and I terms act on the position error, which `ActionType.VEL` holds at zero.)
const D_FOR: [f64; 3] = [0.2, 0.2, 0.5];
/// Attitude gains: `P_COEFF_TOR`, `I_COEFF_TOR`, `D_COEFF_TOR` (PWM units).
const P_TOR: [f64; 3] = [70000.0, 70000.0, 60000.0];
const I_TOR: [f64; 3] = [0.0, 0.0, 500.0];
const D_TOR: [f64; 3] = [20000.0, 20000.0, 12000.0];
/// CF2X mixer: PWM of rotor i = thrust + MIXER[i] · torques.
const MIXER: [[f64; 3]; 4] = [
    [-0.5, -0.5, -1.0],
    [-0.5, 0.5, 1.0],
    [0.5, 0.5, -1.0],
    [0.5, -0.5, 1.0],
];
/// The Crazyflie firmware's PWM → RPM map and PWM range.
const PWM2RPM_SCALE: f64 = 0.2685;
const PWM2RPM_CONST: f64 = 4070.3;
const MIN_PWM: f64 = 20000.0;
const MAX_PWM: f64 = 65535.0;

/// State of the velocity controller (reset at every episode start).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityController {
    /// Euler angles at the last command, rad (the rate estimate differences them).
    pub last_rpy: [f64; 3],
    /// Integral of the rotation error (roll and pitch clipped to ±1, yaw to ±1500).
    pub integral_rpy: [f64; 3],
}

#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// The desired velocity of an action `a` ∈ [−1, 1]⁴ as `ActionType.VEL` reads it: direction
/// `a[0..3]` (normalised; zero stays zero), speed `speed_limit · |a[3]|`, m/s.
pub fn velocity_target(a: [f64; 4], speed_limit: f64) -> [f64; 3] {
    let n = norm([a[0], a[1], a[2]]);
    if n == 0.0 {
        return [0.0; 3];
    }
    let s = speed_limit * a[3].abs() / n;
    [a[0] * s, a[1] * s, a[2] * s]
}

/// The desired velocity of an action `a` ∈ [−1, 1]⁴ in `velocity_linear` mode:
/// `speed_limit · a[0..3]`, scaled back to the speed limit where ‖a[0..3]‖ > 1; `a[3]` is not
/// used, m/s.
pub fn linear_velocity_target(a: [f64; 4], speed_limit: f64) -> [f64; 3] {
    let n = norm([a[0], a[1], a[2]]);
    let s = if n > 1.0 {
        speed_limit / n
    } else {
        speed_limit
    };
    [a[0] * s, a[1] * s, a[2] * s]
}

impl VelocityController {
    /// Clears the integral and sets the rate estimate's last angles to the drone's `rpy`, so
    /// that an episode does not start with a rate kick.
    pub fn reset(&mut self, rpy: [f64; 3]) {
        self.last_rpy = rpy;
        self.integral_rpy = [0.0; 3];
    }

    /// Rotor RPMs that fly `st` towards `target_vel` (m/s, world frame) over one control step
    /// of `dt` seconds, for a controller that believes the airframe is `nominal`.
    pub fn rpm(
        &mut self,
        nominal: &DroneParams,
        st: &DroneState,
        target_vel: [f64; 3],
        dt: f64,
    ) -> [f64; 4] {
        let quat = st.reported_quat();
        let r = rotation_matrix(quat);
        let rpy = euler_from_quat(quat);
        // Position control with the position error at zero: a force from the velocity error
        // plus the weight.
        let weight = nominal.g * nominal.mass;
        let mut target_thrust = [0.0; 3];
        for i in 0..3 {
            target_thrust[i] = D_FOR[i] * (target_vel[i] - st.vel[i]);
        }
        target_thrust[2] += weight;
        let body_z = [r[0][2], r[1][2], r[2][2]];
        let scalar_thrust = (target_thrust[0] * body_z[0]
            + target_thrust[1] * body_z[1]
            + target_thrust[2] * body_z[2])
            .max(0.0);
        let thrust = ((scalar_thrust / (4.0 * nominal.kf)).sqrt() - PWM2RPM_CONST) / PWM2RPM_SCALE;
        // Target attitude: body z along the force, body x towards the current yaw.
        let tn = norm(target_thrust);
        let z_ax = if tn > 0.0 {
            target_thrust.map(|v| v / tn)
        } else {
            [0.0, 0.0, 1.0]
        };
        let x_c = [rpy[2].cos(), rpy[2].sin(), 0.0];
        let y_raw = cross(z_ax, x_c);
        let yn = norm(y_raw);
        // z along the commanded heading x_c (a horizontal force, not reachable with the
        // clips above) leaves y undefined: take the horizontal normal of x_c.
        let y_ax = if yn > 0.0 {
            y_raw.map(|v| v / yn)
        } else {
            [-x_c[1], x_c[0], 0.0]
        };
        let x_ax = cross(y_ax, z_ax);
        // Columns x_ax, y_ax, z_ax.
        let t = [
            [x_ax[0], y_ax[0], z_ax[0]],
            [x_ax[1], y_ax[1], z_ax[1]],
            [x_ax[2], y_ax[2], z_ax[2]],
        ];
        // rot_matrix_e = Tᵀ R − Rᵀ T; rot_e = its (2,1), (0,2), (1,0) entries.
        let e = |i: usize, j: usize| {
            let mut v = 0.0;
            for k in 0..3 {
                v += t[k][i] * r[k][j] - r[k][i] * t[k][j];
            }
            v
        };
        let rot_e = [e(2, 1), e(0, 2), e(1, 0)];
        let mut torques = [0.0; 3];
        for i in 0..3 {
            let rate_e = -(rpy[i] - self.last_rpy[i]) / dt;
            self.integral_rpy[i] = (self.integral_rpy[i] - rot_e[i] * dt).clamp(-1500.0, 1500.0);
            if i < 2 {
                self.integral_rpy[i] = self.integral_rpy[i].clamp(-1.0, 1.0);
            }
            torques[i] =
                (-P_TOR[i] * rot_e[i] + D_TOR[i] * rate_e + I_TOR[i] * self.integral_rpy[i])
                    .clamp(-3200.0, 3200.0);
        }
        self.last_rpy = rpy;
        let mut rpm = [0.0; 4];
        for (out, row) in rpm.iter_mut().zip(MIXER) {
            let pwm = (thrust + row[0] * torques[0] + row[1] * torques[1] + row[2] * torques[2])
                .clamp(MIN_PWM, MAX_PWM);
            *out = PWM2RPM_SCALE * pwm + PWM2RPM_CONST;
        }
        rpm
    }
}
