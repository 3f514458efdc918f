//! The simulator: drones, settings and the physics step of every mode.

use crate::config::{MotorParams, SimConfig, SimConfigError};
use crate::floor::FloorGeometry;
use crate::kernel::{run, Extras, MotorStep};
use crate::lanes::{Lanes, MAX_LANES};
use crate::params::DroneParams;
use crate::state::DroneState;
use std::sync::Arc;

/// Bullet's default linear and angular damping of a `btMultiBody`: the float literal `0.04f`
/// widened to double, 0.03999999910593033.
pub const BULLET_DAMPING: f64 = 0.04_f32 as f64;

/// Bullet's `btMultiBody` per-component velocity limit (`maxCoordinateVelocity`), m/s and
/// rad/s.
pub const BULLET_MAX_COORDINATE_VELOCITY: f64 = 100.0;

/// Constants derived once from the parameters, with the same floating-point expressions as
/// gym-pybullet-drones (DYN) and Bullet (PYB).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Consts {
    pub(crate) dt: f64,
    pub(crate) kf: f64,
    pub(crate) km: f64,
    pub(crate) mass: f64,
    /// 1/m (floor solver).
    pub(crate) inv_mass: f64,
    /// m g, the env's `GRAVITY`.
    pub(crate) weight: f64,
    /// z of Bullet's gravity force on the base, (−g) m.
    pub(crate) gravity_force_z: f64,
    pub(crate) inertia: [f64; 3],
    /// numpy `inv(J)` of the diagonal J: 1/J.
    pub(crate) inv_inertia_np: [f64; 3],
    /// Bullet's 6×6 spatial-inertia inverse of a mass-only base: cofactor formulas.
    pub(crate) inv_inertia_bt: [f64; 3],
    pub(crate) inv_mass_bt: f64,
    /// DYN moment arm L/√2.
    pub(crate) arm_dyn: f64,
    pub(crate) prop_pos: [[f64; 3]; 4],
    pub(crate) gnd_coeff: f64,
    pub(crate) prop_radius: f64,
    pub(crate) gnd_clip: f64,
    pub(crate) drag: [f64; 3],
    pub(crate) dw: [f64; 3],
}

impl Consts {
    fn new(p: &DroneParams, cfg: &SimConfig) -> Self {
        let [jx, jy, jz] = p.inertia;
        let s = 1.0 / (jx * (jy * jz));
        let mm = p.mass * p.mass;
        Self {
            dt: 1.0 / f64::from(cfg.pyb_hz),
            kf: p.kf,
            km: p.km,
            mass: p.mass,
            inv_mass: 1.0 / p.mass,
            weight: p.weight(),
            gravity_force_z: (-p.g) * p.mass,
            inertia: p.inertia,
            inv_inertia_np: [1.0 / jx, 1.0 / jy, 1.0 / jz],
            inv_inertia_bt: [(jy * jz) * s, (jx * jz) * s, (jx * jy) * s],
            inv_mass_bt: mm * (1.0 / (p.mass * mm)),
            arm_dyn: p.arm / 2f64.sqrt(),
            prop_pos: p.prop_pos,
            gnd_coeff: p.gnd_eff_coeff,
            prop_radius: p.prop_radius,
            gnd_clip: p.gnd_eff_h_clip(),
            drag: [-p.drag_coeff[0], -p.drag_coeff[0], -p.drag_coeff[1]],
            dw: p.dw_coeff,
        }
    }
}

/// A world of drones above an optional floor, stepped with one physics mode.
///
/// The step functions allocate nothing; [`World::add_drone`] grows the (preallocated) scratch
/// space.
#[derive(Debug, Clone)]
pub struct World {
    /// Everything fixed at creation, shared by clones (so that [`World::step_control_each`]
    /// recognises clones by a pointer comparison).
    setup: Arc<Setup>,
    drones: Vec<DroneState>,
    /// Downwash force magnitude per drone for the current physics step (`None`: no other drone
    /// above within 10 m, so the env applies no force).
    downwash: Vec<Option<f64>>,
    /// Largest contact count per drone over the current control step.
    max_contact: Vec<u32>,
    /// External force at each drone's centre of mass, world frame, N (wind); `None` = none,
    /// and the physics is exactly gym-pybullet-drones'.
    external_force: Vec<Option<[f64; 3]>>,
}

// `World::step_group` splits groups for kernels of 4, 2 and 1 lanes.
const _: () = assert!(MAX_LANES == 4);

/// The settings part of a [`World`], shared by its clones until one changes it (copy on write).
#[derive(Debug, Clone)]
struct Setup {
    params: DroneParams,
    config: SimConfig,
    consts: Consts,
    geometry: FloorGeometry,
    motor: Option<MotorStep>,
}

impl Setup {
    fn new(params: DroneParams, config: SimConfig) -> Self {
        Self {
            consts: Consts::new(&params, &config),
            geometry: FloorGeometry::new(params.collision_radius, params.collision_height),
            motor: MotorStep::new(config.motor.as_ref(), config.dt()),
            params,
            config,
        }
    }

    /// The rotor model as the kernels take it for one lane (`None`: no model).
    fn motor_lane(&self) -> Option<&[Option<MotorStep>]> {
        self.motor
            .is_some()
            .then_some(std::slice::from_ref(&self.motor))
    }

    /// True if drones of `self` and `other` can share a kernel call: the same settings and
    /// collision body (the airframe constants and the rotor model may differ lane by lane).
    fn same_kernel(&self, other: &Setup) -> bool {
        let without_motor = |c: &SimConfig| SimConfig { motor: None, ..*c };
        without_motor(&self.config) == without_motor(&other.config)
            && self.params.collision_radius == other.params.collision_radius
            && self.params.collision_height == other.params.collision_height
    }
}

impl World {
    /// An empty world; fails if `config` is invalid (see [`SimConfig::validate`]).
    pub fn new(params: DroneParams, config: SimConfig) -> Result<Self, SimConfigError> {
        config.validate()?;
        Ok(Self {
            setup: Arc::new(Setup::new(params, config)),
            drones: Vec::new(),
            downwash: Vec::new(),
            max_contact: Vec::new(),
            external_force: Vec::new(),
        })
    }

    /// Replaces the airframe parameters (e.g. a randomised airframe per episode), keeping the
    /// drones and settings. Allocates only while the setup is shared with clones.
    pub fn set_params(&mut self, params: DroneParams) {
        if self.setup.params == params {
            return;
        }
        let su = Arc::make_mut(&mut self.setup);
        // The floor's collision mesh (a sine and cosine per rim vertex: most of the cost of a
        // new setup) depends only on the collision body, which the airframe spread keeps.
        if params.collision_radius != su.params.collision_radius
            || params.collision_height != su.params.collision_height
        {
            su.geometry = FloorGeometry::new(params.collision_radius, params.collision_height);
        }
        su.consts = Consts::new(&params, &su.config);
        su.params = params;
    }

    /// Replaces the rotor dynamics (e.g. a motor lag scaled per episode), keeping the drones,
    /// the airframe and the other settings; an inactive model ([`MotorParams::is_active`]) is
    /// stored as `None`, so the physics is then exactly that of a world built without one.
    /// Allocates only while the setup is shared with clones.
    pub fn set_motor(&mut self, motor: Option<MotorParams>) -> Result<(), SimConfigError> {
        let motor = motor.filter(MotorParams::is_active);
        if let Some(m) = &motor {
            m.validate()?;
        }
        if self.setup.config.motor == motor {
            return Ok(());
        }
        // Only the rotor model changes: the airframe constants and the floor's mesh stay.
        let su = Arc::make_mut(&mut self.setup);
        su.config.motor = motor;
        su.motor = MotorStep::new(motor.as_ref(), su.config.dt());
        Ok(())
    }

    /// Sets the external force on drone `i`'s centre of mass, world frame, in N, applied in
    /// every physics step until changed (wind); `None` removes it. Panics if there is no such
    /// drone.
    pub fn set_external_force(&mut self, i: usize, force: Option<[f64; 3]>) {
        self.external_force[i] = force;
    }

    /// The external force on drone `i` (see [`World::set_external_force`]).
    pub fn external_force(&self, i: usize) -> Option<[f64; 3]> {
        self.external_force[i]
    }

    /// Adds a drone (as after a reset, see [`DroneState::new`]) and returns its index.
    pub fn add_drone(&mut self, state: DroneState) -> usize {
        self.drones.push(state);
        self.downwash.push(None);
        self.max_contact.push(0);
        self.external_force.push(None);
        self.drones.len() - 1
    }

    /// All drones, in the order they were added.
    pub fn drones(&self) -> &[DroneState] {
        &self.drones
    }

    /// Drone `i`. Panics if there is no such drone.
    pub fn drone(&self, i: usize) -> &DroneState {
        &self.drones[i]
    }

    /// Replaces the state of drone `i` (a reset of that drone). Panics if there is no such
    /// drone.
    pub fn set_drone(&mut self, i: usize, state: DroneState) {
        self.drones[i] = state;
    }

    /// The airframe parameters.
    pub fn params(&self) -> &DroneParams {
        &self.setup.params
    }

    /// The simulator settings.
    pub fn config(&self) -> &SimConfig {
        &self.setup.config
    }

    /// One physics step (dt = 1/pyb_hz) of every drone, drone `i` with rotor speeds `rpm[i]`
    /// (RPM, used as given: no clipping). Sets each drone's `contact` to its contact count
    /// after this step. Panics if `rpm.len()` differs from the number of drones.
    pub fn step_physics(&mut self, rpm: &[[f64; 4]]) {
        self.check_rpm_rows("step_physics", rpm);
        let dw = self.interacting();
        if dw {
            self.compute_downwash();
        }
        let su = &*self.setup;
        let (c, physics, floor, geo) = (
            &su.consts,
            su.config.physics,
            su.config.floor.as_ref(),
            &su.geometry,
        );
        for (i, (s, r)) in self.drones.iter_mut().zip(rpm).enumerate() {
            let d = if dw { self.downwash[i] } else { None };
            let ext = self.external_force[i].as_ref();
            let extras = Extras {
                force: ext.map(std::slice::from_ref),
                motor: su.motor_lane(),
            };
            run::<f64>(
                &[c],
                physics,
                floor,
                geo,
                std::slice::from_mut(s),
                std::slice::from_ref(r),
                1,
                d,
                extras,
            );
        }
    }

    /// One control step: holds `rpm` for [`SimConfig::substeps`] physics steps (the env's
    /// `step`). Afterwards each drone's `contact` is the largest contact count seen after any
    /// of those physics steps. Panics if `rpm.len()` differs from the number of drones.
    pub fn step_control(&mut self, rpm: &[[f64; 4]]) {
        self.check_rpm_rows("step_control", rpm);
        let n = self.setup.config.substeps();
        if self.interacting() {
            // Downwash couples the drones: every physics step needs all positions at its
            // start, so step them in lockstep.
            for m in self.max_contact.iter_mut() {
                *m = 0;
            }
            for _ in 0..n {
                self.step_physics(rpm);
                for (m, s) in self.max_contact.iter_mut().zip(&self.drones) {
                    *m = (*m).max(s.contact);
                }
            }
            for (s, m) in self.drones.iter_mut().zip(&self.max_contact) {
                s.contact = *m;
            }
        } else {
            // Independent drones: all substeps at once, four (then two, then one) drones in
            // the lanes of one kernel call.
            let su = &*self.setup;
            let (c, physics, floor, geo) = (
                &su.consts,
                su.config.physics,
                su.config.floor.as_ref(),
                &su.geometry,
            );
            let cs = [c; MAX_LANES];
            if self.external_force.iter().any(Option::is_some) {
                // Wind on some drones: one by one, each with its own force (or none).
                for ((s, r), e) in self.drones.iter_mut().zip(rpm).zip(&self.external_force) {
                    let extras = Extras {
                        force: e.as_ref().map(std::slice::from_ref),
                        motor: su.motor_lane(),
                    };
                    let (s, r) = (std::slice::from_mut(s), std::slice::from_ref(r));
                    run::<f64>(&cs[..1], physics, floor, geo, s, r, n, None, extras);
                }
                return;
            }
            let motors = [su.motor; MAX_LANES];
            let motor = |lanes: usize| su.motor.is_some().then_some(&motors[..lanes]);
            let extras = |lanes: usize| Extras {
                force: None,
                motor: motor(lanes),
            };
            let mut drones = self.drones.chunks_exact_mut(MAX_LANES);
            let mut rows = rpm.chunks_exact(MAX_LANES);
            for (s, r) in drones.by_ref().zip(rows.by_ref()) {
                let e = extras(MAX_LANES);
                run::<Lanes<MAX_LANES>>(&cs, physics, floor, geo, s, r, n, None, e);
            }
            let (s, r) = (drones.into_remainder(), rows.remainder());
            for (s, r) in s.chunks_exact_mut(2).zip(r.chunks_exact(2)) {
                run::<Lanes<2>>(&cs[..2], physics, floor, geo, s, r, n, None, extras(2));
            }
            if s.len() % 2 == 1 {
                let l = s.len() - 1;
                let (s, r) = (&mut s[l..], &r[l..]);
                run::<f64>(&cs[..1], physics, floor, geo, s, r, n, None, extras(1));
            }
        }
    }

    /// Control steps of several one-drone worlds: the same as `world.step_control(&[rpm])`
    /// for each `(world, rpm)` in turn, bit for bit, but faster: consecutive worlds with the
    /// same settings and collision body (as the environments of a vectorised env, even with
    /// randomised airframes and rotor models) and with or without external forces alike are
    /// stepped together, four at a time, so that the processor overlaps their physics (one
    /// drone alone leaves most of it idle, see the crate docs, "Performance"); other worlds
    /// are stepped one by one. Panics if a world does not hold exactly one drone.
    pub fn step_control_each<'a>(items: impl IntoIterator<Item = (&'a mut World, [f64; 4])>) {
        let mut group: [Option<&'a mut World>; MAX_LANES] = std::array::from_fn(|_| None);
        let mut rpm = [[0.0; 4]; MAX_LANES];
        let mut len = 0;
        for (w, r) in items {
            if w.drones.len() != 1 {
                Self::step_group(&mut group[..len], &rpm[..len]);
                len = 0;
                w.step_control(&[r]);
                continue;
            }
            if len > 0
                && !group[0].as_ref().is_some_and(|g| {
                    (Arc::ptr_eq(&g.setup, &w.setup) || g.setup.same_kernel(&w.setup))
                        && g.external_force[0].is_some() == w.external_force[0].is_some()
                })
            {
                Self::step_group(&mut group[..len], &rpm[..len]);
                len = 0;
            }
            group[len] = Some(w);
            rpm[len] = r;
            len += 1;
            if len == MAX_LANES {
                Self::step_group(&mut group, &rpm);
                len = 0;
            }
        }
        Self::step_group(&mut group[..len], &rpm[..len]);
    }

    /// One control step of one-drone worlds of one setup, in the lanes of the kernels; empties
    /// `group`.
    fn step_group(group: &mut [Option<&mut World>], rpm: &[[f64; 4]]) {
        let len = group.len();
        let mut states = [DroneState::at_rest([0.0; 3]); MAX_LANES];
        {
            let Some(first) = group.first().and_then(|w| w.as_deref()) else {
                return;
            };
            let su = &*first.setup;
            let (physics, floor, geo) = (su.config.physics, su.config.floor.as_ref(), &su.geometry);
            let n = su.config.substeps();
            let mut cs = [&su.consts; MAX_LANES];
            let mut forces = [[0.0; 3]; MAX_LANES];
            let mut motors = [None; MAX_LANES];
            let with_force = first.external_force[0].is_some();
            for (l, w) in group.iter().enumerate() {
                let w = w.as_deref().expect("grouped world");
                states[l] = w.drones[0];
                cs[l] = &w.setup.consts;
                forces[l] = w.external_force[0].unwrap_or([0.0; 3]);
                motors[l] = w.setup.motor;
            }
            let extras = |a: usize, b: usize| Extras {
                force: with_force.then_some(&forces[a..b]),
                // Each lane its own rotor model (drawn per episode); none at all: the
                // kernel's loop without one.
                motor: motors[a..b]
                    .iter()
                    .any(Option::is_some)
                    .then_some(&motors[a..b]),
            };
            let s = &mut states[..len];
            match len {
                4 => run::<Lanes<4>>(&cs, physics, floor, geo, s, rpm, n, None, extras(0, 4)),
                2 => run::<Lanes<2>>(&cs[..2], physics, floor, geo, s, rpm, n, None, extras(0, 2)),
                1 => run::<f64>(&cs[..1], physics, floor, geo, s, rpm, n, None, extras(0, 1)),
                _ => {
                    let (a, b) = s.split_at_mut(2);
                    let (ra, rb) = (&rpm[..2], &rpm[2..]);
                    run::<Lanes<2>>(&cs[..2], physics, floor, geo, a, ra, n, None, extras(0, 2));
                    run::<f64>(&cs[2..3], physics, floor, geo, b, rb, n, None, extras(2, 3));
                }
            }
        }
        for (st, w) in states.iter().zip(group.iter_mut()) {
            w.take().expect("grouped world").drones[0] = *st;
        }
    }

    /// True if the drones act on each other (downwash with more than one drone).
    #[inline]
    fn interacting(&self) -> bool {
        self.setup.config.physics.has_downwash() && self.drones.len() > 1
    }

    #[inline]
    fn check_rpm_rows(&self, what: &str, rpm: &[[f64; 4]]) {
        assert_eq!(
            rpm.len(),
            self.drones.len(),
            "{what}: {} RPM rows for {} drones",
            rpm.len(),
            self.drones.len()
        );
    }

    /// Downwash on every drone from every drone above it (the env's `_downwash`), from the
    /// positions at the start of the physics step.
    fn compute_downwash(&mut self) {
        let [c1, c2, c3] = self.setup.consts.dw;
        let rp = self.setup.consts.prop_radius;
        for (i, out) in self.downwash.iter_mut().enumerate() {
            let pi = self.drones[i].pos;
            let mut total: Option<f64> = None;
            for s in &self.drones {
                let pj = s.pos;
                let dz = pj[2] - pi[2];
                let (dx, dy) = (pj[0] - pi[0], pj[1] - pi[1]);
                let dxy = (dx * dx + dy * dy).sqrt();
                if dz > 0.0 && dxy < 10.0 {
                    let a = rp / (4.0 * dz);
                    let alpha = c1 * (a * a);
                    let beta = c2 * dz + c3;
                    let ratio = dxy / beta;
                    // 0/0 (directly above at Δz where β = 0): the limit exp(0) = 1, where
                    // NumPy would produce NaN.
                    let e = if ratio.is_nan() {
                        1.0
                    } else {
                        (-0.5 * (ratio * ratio)).exp()
                    };
                    let f = -alpha * e;
                    total = Some(total.map_or(f, |t| t + f));
                }
            }
            *out = total;
        }
    }
}
