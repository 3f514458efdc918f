//! Airframe parameters (Crazyflie 2.x from `cf2x.urdf`) and the constants derived from them.

/// Physical parameters of one airframe (default: Crazyflie 2.x, `cf2x.urdf`).
///
/// The derived quantities ([`hover_rpm`](Self::hover_rpm), [`max_rpm`](Self::max_rpm), …) are
/// computed with the same floating-point expressions as gym-pybullet-drones' `BaseAviary`, so
/// for the defaults they equal the env's values bit for bit ([`HOVER_RPM`], [`MAX_RPM`], …).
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
    /// Ground-effect coefficient, dimensionless (default: 11.36859).
    pub gnd_eff_coeff: f64,
    /// Propeller radius in m (default: 2.31348e-2).
    pub prop_radius: f64,
    /// Drag coefficients (xy, z) in N s/m per rad/s (default: 9.1785e-7, 10.311e-7).
    pub drag_coeff: [f64; 2],
    /// Downwash coefficients C_dw1, C_dw2 (1/m), C_dw3 (m) (default: 2267.18, 0.16, -0.11).
    pub dw_coeff: [f64; 3],
    /// Rotor positions in the body frame used by the PYB modes, in m (default: (+0.028, −0.028,
    /// 0), (−0.028, −0.028, 0), (−0.028, +0.028, 0), (+0.028, +0.028, 0)).
    pub prop_pos: [[f64; 3]; 4],
    /// Collision cylinder radius in m (default: 0.06).
    pub collision_radius: f64,
    /// Collision cylinder height (length along body z) in m (default: 0.025).
    pub collision_height: f64,
    /// Gravity in m/s² (default: 9.8, as gym-pybullet-drones).
    pub g: f64,
}

/// Hover RPM of the Crazyflie 2.x: √(m g / (4 kf)) = 14468.429183500699 (gym-pybullet-drones'
/// `HOVER_RPM`).
pub const HOVER_RPM: f64 = 14468.429183500699;
/// Largest RPM of the Crazyflie 2.x: √(t2w m g / (4 kf)) = 21702.64377525105 (`MAX_RPM`).
pub const MAX_RPM: f64 = 21702.64377525105;
/// Largest total thrust of the Crazyflie 2.x in N: 4 kf MAX_RPM² = 0.5953500000000002
/// (`MAX_THRUST`, as the env computes it).
pub const MAX_THRUST: f64 = 0.5953500000000002;
/// Ground-effect height clip of the Crazyflie 2.x in m (`GND_EFF_H_CLIP`).
pub const GND_EFF_H_CLIP: f64 = 0.03776371349209501;

impl Default for DroneParams {
    fn default() -> Self {
        Self::cf2x()
    }
}

impl DroneParams {
    /// The Crazyflie 2.x in X configuration, as in gym-pybullet-drones' `cf2x.urdf`.
    pub fn cf2x() -> Self {
        let a = 0.028;
        Self {
            mass: 0.027,
            arm: 0.0397,
            inertia: [1.4e-5, 1.4e-5, 2.17e-5],
            kf: 3.16e-10,
            km: 7.94e-12,
            thrust2weight: 2.25,
            gnd_eff_coeff: 11.36859,
            prop_radius: 2.31348e-2,
            drag_coeff: [9.1785e-7, 10.311e-7],
            dw_coeff: [2267.18, 0.16, -0.11],
            prop_pos: [[a, -a, 0.0], [-a, -a, 0.0], [-a, a, 0.0], [a, a, 0.0]],
            collision_radius: 0.06,
            collision_height: 0.025,
            g: 9.8,
        }
    }

    /// Weight m g in N (the env's `GRAVITY`; 0.2646 for the cf2x).
    pub fn weight(&self) -> f64 {
        self.g * self.mass
    }

    /// RPM at which the four rotors together lift the weight: √(W / (4 kf)).
    pub fn hover_rpm(&self) -> f64 {
        (self.weight() / (4.0 * self.kf)).sqrt()
    }

    /// Largest RPM: √(t2w W / (4 kf)).
    pub fn max_rpm(&self) -> f64 {
        (self.thrust2weight * self.weight() / (4.0 * self.kf)).sqrt()
    }

    /// Largest total thrust in N: 4 kf MAX_RPM².
    pub fn max_thrust(&self) -> f64 {
        let max_rpm = self.max_rpm();
        4.0 * self.kf * (max_rpm * max_rpm)
    }

    /// Height in m below which the ground-effect model stops growing:
    /// ¼ r_prop √(15 MAX_RPM² kf C_gnd / MAX_THRUST).
    pub fn gnd_eff_h_clip(&self) -> f64 {
        let max_rpm = self.max_rpm();
        0.25 * self.prop_radius
            * (15.0 * (max_rpm * max_rpm) * self.kf * self.gnd_eff_coeff / self.max_thrust()).sqrt()
    }
}
