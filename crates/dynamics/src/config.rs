//! Physics modes, simulator settings and the floor contact parameters.

use std::fmt;
use std::str::FromStr;

/// Physics mode, as gym-pybullet-drones' `Physics` enum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Physics {
    /// Explicit rigid-body model (`_dynamics`): no damping, no collisions.
    Dyn,
    /// Bullet integration of rotor forces and yaw torque (`_physics` + `stepSimulation`).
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

impl Physics {
    /// Every mode, in the order of the enum.
    pub const ALL: [Physics; 6] = [
        Physics::Dyn,
        Physics::Pyb,
        Physics::PybGnd,
        Physics::PybDrag,
        Physics::PybDw,
        Physics::PybGndDragDw,
    ];

    /// The mode's name as gym-pybullet-drones spells its enum value: `"dyn"`, `"pyb"`,
    /// `"pyb_gnd"`, `"pyb_drag"`, `"pyb_dw"`, `"pyb_gnd_drag_dw"`.
    pub fn name(self) -> &'static str {
        match self {
            Physics::Dyn => "dyn",
            Physics::Pyb => "pyb",
            Physics::PybGnd => "pyb_gnd",
            Physics::PybDrag => "pyb_drag",
            Physics::PybDw => "pyb_dw",
            Physics::PybGndDragDw => "pyb_gnd_drag_dw",
        }
    }

    /// True for the Bullet-integrated modes (everything but [`Physics::Dyn`]).
    pub fn is_pyb(self) -> bool {
        self != Physics::Dyn
    }

    /// True if the mode includes the ground-effect model.
    pub fn has_ground_effect(self) -> bool {
        matches!(self, Physics::PybGnd | Physics::PybGndDragDw)
    }

    /// True if the mode includes the rotor-drag model.
    pub fn has_drag(self) -> bool {
        matches!(self, Physics::PybDrag | Physics::PybGndDragDw)
    }

    /// True if the mode includes the downwash model.
    pub fn has_downwash(self) -> bool {
        matches!(self, Physics::PybDw | Physics::PybGndDragDw)
    }
}

impl fmt::Display for Physics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Physics {
    type Err = SimConfigError;

    /// Parses a mode name as returned by [`Physics::name`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Physics::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Physics::ALL.iter().map(|p| p.name()).collect();
                InvalidSetting::new(
                    "physics",
                    format!("{s:?}"),
                    format!("one of {}", names.join(", ")),
                )
            })
    }
}

/// An invalid setting, in the one shape every crate of the workspace reports them (the
/// simulator's here, the task's in `cppo-env`, the trainer's in `cppo-algo`): which setting,
/// the value given and what was expected. Displayed as `key: got value, expected …`, like
/// the parse errors that name a key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidSetting {
    /// The setting as a dotted path: from [`SimConfig`] here (`pyb_hz`, `floor.erp`,
    /// `motor.tau`, …; `physics` for a mode name), from the experiment file's root in the
    /// crates above (`env.action_scale`, `algo.lagrange.kp`).
    pub key: String,
    /// The value given, as text.
    pub value: String,
    /// What was expected.
    pub expected: String,
}

impl InvalidSetting {
    /// The error for `key` set to `value` where `expected` was.
    pub fn new(
        key: impl Into<String>,
        value: impl fmt::Display,
        expected: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// `Ok` if `ok` holds, else the error for `key` set to `value`.
    pub fn check(
        key: impl Into<String>,
        value: impl fmt::Display,
        ok: bool,
        expected: impl Into<String>,
    ) -> Result<(), Self> {
        if ok {
            Ok(())
        } else {
            Err(Self::new(key, value, expected))
        }
    }

    /// The same error with its key placed under the table `prefix` (`env` + `ctrl_hz` →
    /// `env.ctrl_hz`).
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = format!("{prefix}.{}", self.key);
        self
    }
}

impl fmt::Display for InvalidSetting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: got {}, expected {}",
            self.key, self.value, self.expected
        )
    }
}

impl std::error::Error for InvalidSetting {}

/// The simulator's invalid settings ([`InvalidSetting`], keys relative to [`SimConfig`]).
pub type SimConfigError = InvalidSetting;

/// Number of sides of the polygonal collision cylinder (PyBullet's URDF importer makes a 32-gon
/// prism, first vertex on +y); the floor model samples its 2 × 32 vertices.
pub const FLOOR_RIM_SEGMENTS: usize = 32;

/// Parameters of the floor contact model (see the crate docs, "Floor"). The floor is the plane
/// z = 0; the drone's collision body is the 32-sided prism of [`crate::DroneParams`]'
/// `collision_radius` and `collision_height` centred at the centre of mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorParams {
    /// Coulomb friction coefficient drone/floor, dimensionless (default: 0.5, PyBullet's
    /// product of the drone's 0.5 and the plane's 1.0).
    pub friction: f64,
    /// Collision margin in m: the body touches the floor when a vertex is this high
    /// (default: 0.001, Bullet's convex-hull margin).
    pub margin: f64,
    /// Resting penetration in m: how far a vertex may sink into the margin shell without being
    /// pushed back. The body comes to rest with its lowest vertex at z = margin −
    /// rest_penetration, so a level drone rests at COM z = h/2 + margin − rest_penetration =
    /// 0.013489 m (default: 1.1e-5, which matches PyBullet's resting height).
    pub rest_penetration: f64,
    /// Fraction of any deeper penetration removed per physics step, dimensionless, in (0, 1]
    /// (default: 0.2, Bullet's default contact ERP).
    pub erp: f64,
    /// Largest number of projected Gauss–Seidel sweeps over the contact points per physics step;
    /// they stop early once a sweep changes nothing, bit for bit (default: 32).
    pub iterations: u32,
    /// Largest contact count reported in [`crate::DroneState::contact`] (default: 4, the size
    /// of a Bullet contact manifold).
    pub max_contacts: u32,
}

impl Default for FloorParams {
    fn default() -> Self {
        Self {
            friction: 0.5,
            margin: 0.001,
            rest_penetration: 1.1e-5,
            erp: 0.2,
            iterations: 32,
            max_contacts: 4,
        }
    }
}

impl FloorParams {
    /// Checks that every parameter is finite and in range.
    pub fn validate(&self) -> Result<(), SimConfigError> {
        let check = |ok: bool, key: &'static str, value: f64, expected: &str| {
            ok.then_some(())
                .ok_or_else(|| InvalidSetting::new(key, value, expected))
        };
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let finite_nonneg = "a finite number >= 0";
        check(
            nonneg(self.friction),
            "floor.friction",
            self.friction,
            finite_nonneg,
        )?;
        check(
            nonneg(self.margin),
            "floor.margin",
            self.margin,
            finite_nonneg,
        )?;
        check(
            nonneg(self.rest_penetration),
            "floor.rest_penetration",
            self.rest_penetration,
            finite_nonneg,
        )?;
        check(
            self.erp > 0.0 && self.erp <= 1.0,
            "floor.erp",
            self.erp,
            "a number in (0, 1]",
        )?;
        if self.iterations == 0 {
            return Err(InvalidSetting::new(
                "floor.iterations",
                self.iterations,
                "an integer > 0",
            ));
        }
        Ok(())
    }
}

/// Rotor dynamics: a first-order lag from the commanded to the actual rotor speed, and an
/// optional limit on how fast the speed can change (see the crate docs, "Disturbances").
///
/// Each physics step (dt = 1/`pyb_hz`), with u the commanded RPM held over the control step and
/// ω the speed of the previous physics step ([`crate::DroneState::last_rpm`]):
/// ω ← u + (ω − u)·e^(−dt/τ) (the exact zero-order-hold discretisation of τ ω̇ = u − ω, so a
/// step from 0 gives ω(k dt) = u (1 − e^(−k dt/τ)) at every sampled time), then the change is
/// clipped to ±`rate_limit`·dt. The thrust and torque of the step use the new ω.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Time constant τ of the lag in s; 0 = no lag (default: 0).
    pub tau: f64,
    /// Largest rotor acceleration in RPM/s; infinity = no limit (default: infinity).
    pub rate_limit: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        Self {
            tau: 0.0,
            rate_limit: f64::INFINITY,
        }
    }
}

impl MotorParams {
    /// Checks τ ≥ 0 finite and `rate_limit` > 0 (infinity allowed).
    pub fn validate(&self) -> Result<(), SimConfigError> {
        if !(self.tau.is_finite() && self.tau >= 0.0) {
            return Err(InvalidSetting::new(
                "motor.tau",
                self.tau,
                "a finite time constant >= 0 s",
            ));
        }
        if self.rate_limit.is_nan() || self.rate_limit <= 0.0 {
            return Err(InvalidSetting::new(
                "motor.rate_limit",
                self.rate_limit,
                "a rotor acceleration > 0 RPM/s, or infinity for no limit",
            ));
        }
        Ok(())
    }

    /// True if the model changes anything (τ > 0 or a finite rate limit).
    pub fn is_active(&self) -> bool {
        self.tau > 0.0 || self.rate_limit.is_finite()
    }
}

/// Simulator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Physics mode (default: see [`SimConfig::new`]).
    pub physics: Physics,
    /// Physics rate in Hz; dt = 1/pyb_hz (default: 240).
    pub pyb_hz: u32,
    /// Control rate in Hz; must divide `pyb_hz` (default: 30).
    pub ctrl_hz: u32,
    /// Floor contact model; `None` = no floor (default: `Some(FloorParams::default())` for the
    /// PYB modes, `None` for DYN, which has no collisions in gym-pybullet-drones).
    pub floor: Option<FloorParams>,
    /// Rotor dynamics; `None` = the commanded RPMs act at once, as in gym-pybullet-drones
    /// (default: `None`).
    pub motor: Option<MotorParams>,
}

impl SimConfig {
    /// Defaults for `physics`: 240 Hz physics, 30 Hz control, floor on for the PYB modes and off
    /// for DYN.
    pub fn new(physics: Physics) -> Self {
        Self {
            physics,
            pyb_hz: 240,
            ctrl_hz: 30,
            floor: physics.is_pyb().then(FloorParams::default),
            motor: None,
        }
    }

    /// Physics steps per control step, pyb_hz / ctrl_hz (8 by default).
    pub fn substeps(&self) -> u32 {
        self.pyb_hz.checked_div(self.ctrl_hz).unwrap_or(0)
    }

    /// Physics time step 1/pyb_hz in s.
    pub fn dt(&self) -> f64 {
        1.0 / f64::from(self.pyb_hz)
    }

    /// Checks pyb_hz > 0, ctrl_hz > 0, pyb_hz a multiple of ctrl_hz (as gym-pybullet-drones),
    /// the floor parameters and the motor model.
    pub fn validate(&self) -> Result<(), SimConfigError> {
        if self.pyb_hz == 0 {
            return Err(InvalidSetting::new("pyb_hz", 0, "a physics rate > 0 Hz"));
        }
        if self.ctrl_hz == 0 {
            return Err(InvalidSetting::new("ctrl_hz", 0, "a control rate > 0 Hz"));
        }
        if self.pyb_hz % self.ctrl_hz != 0 {
            return Err(InvalidSetting::new(
                "pyb_hz",
                self.pyb_hz,
                format!("a multiple of control rate ctrl_hz = {} Hz", self.ctrl_hz),
            ));
        }
        if let Some(floor) = &self.floor {
            floor.validate()?;
        }
        if let Some(motor) = &self.motor {
            motor.validate()?;
        }
        Ok(())
    }
}

impl Default for SimConfig {
    /// `SimConfig::new(Physics::Pyb)`.
    fn default() -> Self {
        Self::new(Physics::Pyb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_setting_its_value_and_what_was_expected() {
        let key_of = |c: SimConfig| c.validate().unwrap_err().key;
        let base = SimConfig::new(Physics::Pyb);
        assert!(base.validate().is_ok());
        assert_eq!(key_of(SimConfig { pyb_hz: 0, ..base }), "pyb_hz");
        assert_eq!(key_of(SimConfig { ctrl_hz: 0, ..base }), "ctrl_hz");
        let e = SimConfig { ctrl_hz: 7, ..base }.validate().unwrap_err();
        assert_eq!((e.key.as_str(), e.value.as_str()), ("pyb_hz", "240"));
        assert_eq!(
            e.to_string(),
            "pyb_hz: got 240, expected a multiple of control rate ctrl_hz = 7 Hz"
        );
        let floor = FloorParams::default();
        for (f, key) in [
            (
                FloorParams {
                    friction: -1.0,
                    ..floor
                },
                "floor.friction",
            ),
            (
                FloorParams {
                    margin: f64::NAN,
                    ..floor
                },
                "floor.margin",
            ),
            (
                FloorParams {
                    rest_penetration: f64::INFINITY,
                    ..floor
                },
                "floor.rest_penetration",
            ),
            (FloorParams { erp: 1.5, ..floor }, "floor.erp"),
            (
                FloorParams {
                    iterations: 0,
                    ..floor
                },
                "floor.iterations",
            ),
        ] {
            assert_eq!(
                key_of(SimConfig {
                    floor: Some(f),
                    ..base
                }),
                key
            );
        }
        let motor = MotorParams::default();
        for (m, key, value) in [
            (MotorParams { tau: -0.1, ..motor }, "motor.tau", "-0.1"),
            (
                MotorParams {
                    rate_limit: 0.0,
                    ..motor
                },
                "motor.rate_limit",
                "0",
            ),
        ] {
            let e = SimConfig {
                motor: Some(m),
                ..base
            }
            .validate()
            .unwrap_err();
            assert_eq!((e.key.as_str(), e.value.as_str()), (key, value));
        }
        let e = "pyb_fast".parse::<Physics>().unwrap_err();
        assert_eq!(
            (e.key.as_str(), e.value.as_str()),
            ("physics", "\"pyb_fast\"")
        );
        assert!(e.expected.contains("pyb_gnd_drag_dw"), "{e}");
    }
}
