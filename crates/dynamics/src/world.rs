//! The simulator: drones, settings and the physics step of every mode.

use crate::config::{FloorParams, Physics, SimConfig, SimConfigError};
use crate::floor::{self, Body, FloorGeometry};
use crate::math::{
    body_z_axis, bullet_integrate_quat, cross, dyn_integrate_quat, euler_from_quat, mat_t_vec,
    mat_vec, quat_from_matrix, reported_quat, rotation_matrix, world_z_row,
};
use crate::params::DroneParams;
use crate::state::DroneState;

/// Drones stepped together by [`World::step_control`] (see [`run`]).
const LANES: usize = 4;

/// Bullet's default linear and angular damping of a `btMultiBody`: the float literal `0.04f`
/// widened to double, 0.03999999910593033.
pub const BULLET_DAMPING: f64 = 0.04_f32 as f64;

/// Bullet's `btMultiBody` per-component velocity limit (`maxCoordinateVelocity`), m/s and
/// rad/s.
pub const BULLET_MAX_COORDINATE_VELOCITY: f64 = 100.0;

/// Constants derived once from the parameters, with the same floating-point expressions as
/// gym-pybullet-drones (DYN) and Bullet (PYB).
#[derive(Debug, Clone, Copy)]
struct Consts {
    dt: f64,
    kf: f64,
    km: f64,
    mass: f64,
    /// 1/m (floor solver).
    inv_mass: f64,
    /// m g, the env's `GRAVITY`.
    weight: f64,
    /// z of Bullet's gravity force on the base, (−g) m.
    gravity_force_z: f64,
    inertia: [f64; 3],
    /// numpy `inv(J)` of the diagonal J: 1/J.
    inv_inertia_np: [f64; 3],
    /// Bullet's 6×6 spatial-inertia inverse of a mass-only base: cofactor formulas.
    inv_inertia_bt: [f64; 3],
    inv_mass_bt: f64,
    /// DYN moment arm L/√2.
    arm_dyn: f64,
    prop_pos: [[f64; 3]; 4],
    gnd_coeff: f64,
    prop_radius: f64,
    gnd_clip: f64,
    drag: [f64; 3],
    dw: [f64; 3],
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
    params: DroneParams,
    config: SimConfig,
    drones: Vec<DroneState>,
    /// Downwash force magnitude per drone for the current physics step (`None`: no other drone
    /// above within 10 m, so the env applies no force).
    downwash: Vec<Option<f64>>,
    /// Largest contact count per drone over the current control step.
    max_contact: Vec<u32>,
    consts: Consts,
    geometry: FloorGeometry,
}

impl World {
    /// An empty world; fails if `config` is invalid (see [`SimConfig::validate`]).
    pub fn new(params: DroneParams, config: SimConfig) -> Result<Self, SimConfigError> {
        config.validate()?;
        Ok(Self {
            consts: Consts::new(&params, &config),
            geometry: FloorGeometry::new(params.collision_radius, params.collision_height),
            params,
            config,
            drones: Vec::new(),
            downwash: Vec::new(),
            max_contact: Vec::new(),
        })
    }

    /// Adds a drone (as after a reset, see [`DroneState::new`]) and returns its index.
    pub fn add_drone(&mut self, state: DroneState) -> usize {
        self.drones.push(state);
        self.downwash.push(None);
        self.max_contact.push(0);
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
        &self.params
    }

    /// The simulator settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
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
        let (c, physics, floor, geo) = (
            &self.consts,
            self.config.physics,
            self.config.floor.as_ref(),
            &self.geometry,
        );
        for (i, (s, r)) in self.drones.iter_mut().zip(rpm).enumerate() {
            let d = if dw { self.downwash[i] } else { None };
            run::<1>(c, physics, floor, geo, std::array::from_mut(s), std::array::from_ref(r), 1, [d]);
        }
    }

    /// One control step: holds `rpm` for [`SimConfig::substeps`] physics steps (the env's
    /// `step`). Afterwards each drone's `contact` is the largest contact count seen after any
    /// of those physics steps. Panics if `rpm.len()` differs from the number of drones.
    pub fn step_control(&mut self, rpm: &[[f64; 4]]) {
        self.check_rpm_rows("step_control", rpm);
        let n = self.config.substeps();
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
            // Independent drones: all substeps of one drone at a time, its state in registers.
            let (c, physics, floor, geo) = (
                &self.consts,
                self.config.physics,
                self.config.floor.as_ref(),
                &self.geometry,
            );
            let mut drones = self.drones.chunks_exact_mut(LANES);
            let mut rows = rpm.chunks_exact(LANES);
            for (s, r) in drones.by_ref().zip(rows.by_ref()) {
                let (s, r) = (s.try_into().unwrap(), r.try_into().unwrap());
                run::<LANES>(c, physics, floor, geo, s, r, n, [None; LANES]);
            }
            for (s, r) in drones.into_remainder().iter_mut().zip(rows.remainder()) {
                run::<1>(c, physics, floor, geo, std::array::from_mut(s), std::array::from_ref(r), n, [None]);
            }
        }
    }

    /// True if the drones act on each other (downwash with more than one drone).
    #[inline]
    fn interacting(&self) -> bool {
        self.config.physics.has_downwash() && self.drones.len() > 1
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
        let [c1, c2, c3] = self.consts.dw;
        let rp = self.consts.prop_radius;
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

/// Clamp as `btClamp(v, -100, 100)` (NaN stays NaN).
#[inline(always)]
fn clamp_velocity(v: f64) -> f64 {
    v.clamp(
        -BULLET_MAX_COORDINATE_VELOCITY,
        BULLET_MAX_COORDINATE_VELOCITY,
    )
}

/// Bullet's `btVector3::safeNorm`: 0 when |v|² ≤ DBL_EPSILON.
#[inline(always)]
fn safe_norm(v: [f64; 3]) -> f64 {
    let d = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if d > f64::EPSILON {
        d.sqrt()
    } else {
        0.0
    }
}

/// −(Rᵀ f) for a world-frame force f (a link force in the base frame, negated as Bullet's
/// articulated-body bias force).
#[inline(always)]
fn neg_rt(r: &[[f64; 3]; 3], f: [f64; 3]) -> [f64; 3] {
    let b = mat_t_vec(r, f);
    [-b[0], -b[1], -b[2]]
}

/// True if the env's ground-effect condition |roll| < π/2 and |pitch| < π/2 holds for the
/// Euler angles PyBullet reports for `q`; avoids the trigonometry unless the result is close.
#[inline]
fn ground_effect_active(q: [f64; 4]) -> bool {
    let [x, y, z, w] = q;
    let sarg = -2.0 * (x * z - w * y);
    if !(sarg > -0.99999 && sarg < 0.99999) {
        // Gimbal branches report pitch = ±π/2 exactly (or NaN): condition false.
        return false;
    }
    // |pitch| = |asin(sarg)| < asin(0.99999) < π/2; roll = atan2(num, den) with
    // |roll| < π/2 ⟺ den > 0, unless the result rounds to π/2 (num/den > ~1e16).
    let num = 2.0 * (y * z + w * x);
    let den = w * w - x * x - y * y + z * z;
    if den > 0.0 && num.abs() < den * 1e15 {
        true
    } else if den > 0.0 {
        let rpy = euler_from_quat(q);
        rpy[0].abs() < std::f64::consts::FRAC_PI_2 && rpy[1].abs() < std::f64::consts::FRAC_PI_2
    } else {
        false
    }
}

/// z of Bullet's `quatRotate(q, v)` (q ⊗ v ⊗ q*), the world height offset of a link point.
#[inline(always)]
fn quat_rotate_z(q: [f64; 4], v: [f64; 3]) -> f64 {
    let [qx, qy, qz, qw] = q;
    // t = q * v (btQuaternion * btVector3)
    let tx = qw * v[0] + qy * v[2] - qz * v[1];
    let ty = qw * v[1] + qz * v[0] - qx * v[2];
    let tz = qw * v[2] + qx * v[1] - qy * v[0];
    let tw = -qx * v[0] - qy * v[1] - qz * v[2];
    // (t *= q.inverse()).z with q.inverse() = (−qx, −qy, −qz, qw)
    tw * -qz + tz * qw + tx * -qy - ty * -qx
}

/// Rotation matrix, row-major.
type Mat3 = [[f64; 3]; 3];

/// `n` physics steps of the `L` independent drones `s`, drone `l` with the rotor speeds
/// `rpm[l]` held and downwash force magnitude `downwash[l]`, in the kernel of the mode. Sets
/// each `contact` to the largest contact count seen after any of the steps.
///
/// The lanes do not interact; they are stepped together, stage by stage, so that the
/// processor overlaps their dependency chains (one drone's physics step is a long chain of
/// divisions, square roots and a sine, see the crate docs, "Performance").
#[inline]
fn run<const L: usize>(
    c: &Consts,
    physics: Physics,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState; L],
    rpm: &[[f64; 4]; L],
    n: u32,
    downwash: [Option<f64>; L],
) {
    match physics {
        Physics::Dyn => run_dyn::<L>(c, floor, geo, s, rpm, n),
        Physics::Pyb | Physics::PybDw => {
            run_pyb::<L, false, false, false>(c, floor, geo, s, rpm, n, downwash)
        }
        Physics::PybGnd => run_pyb::<L, true, false, false>(c, floor, geo, s, rpm, n, downwash),
        Physics::PybDrag => run_pyb::<L, false, true, false>(c, floor, geo, s, rpm, n, downwash),
        Physics::PybGndDragDw => {
            run_pyb::<L, true, true, true>(c, floor, geo, s, rpm, n, downwash)
        }
    }
}

/// Rotor thrusts kf ω² and torques km ω² of one set of RPMs.
#[inline(always)]
fn rotor_forces(c: &Consts, rpm: &[f64; 4]) -> ([f64; 4], [f64; 4]) {
    let mut f = [0.0; 4];
    let mut t = [0.0; 4];
    for i in 0..4 {
        let w2 = rpm[i] * rpm[i];
        f[i] = w2 * c.kf;
        t[i] = w2 * c.km;
    }
    (f, t)
}

/// The drag model's rotor-speed sum Σ 2π ω_i / 60 (rad/s), in the env's order.
#[inline(always)]
fn drag_speed_sum(lr: &[f64; 4]) -> f64 {
    let tau = 2.0 * std::f64::consts::PI;
    tau * lr[0] / 60.0 + tau * lr[1] / 60.0 + tau * lr[2] / 60.0 + tau * lr[3] / 60.0
}

/// State of one drone carried through the physics steps of a PYB control step.
#[derive(Clone, Copy)]
struct PybLane {
    pos: [f64; 3],
    q: [f64; 4],
    v: [f64; 3],
    w: [f64; 3],
    prev_q: [f64; 4],
    /// R(prev_q), Bullet's cached link rotation: only the z column unless the mode needs all.
    r_lag: Mat3,
    /// Rotor thrusts and the yaw torque of the held RPMs.
    f: [f64; 4],
    tz: f64,
    /// Drag's rotor-speed sum for the next step, and for the held RPMs.
    k_rot: f64,
    k_held: f64,
    downwash: Option<f64>,
    contact: u32,
}

/// Forces the env applies in one PYB step (world frame): links 0..3 (props), link 4 (the
/// centre of mass; `None` if nothing is applied there) and the torque on link 4.
#[derive(Clone, Copy)]
struct Applied {
    props: [[f64; 3]; 4],
    com: Option<[f64; 3]>,
    torque: [f64; 3],
}

/// The env's force model (`_physics`, `_groundEffect`, `_drag`, `_downwash`) for lane `ln`
/// at rotation `r` = R(q).
#[inline(always)]
fn applied_forces<const GND: bool, const DRAG: bool, const FRESH: bool>(
    c: &Consts,
    ln: &PybLane,
    r: &Mat3,
) -> Applied {
    let f = ln.f;
    let q = ln.q;
    // Link frames cached by Bullet are one step old when `_physics` applies its forces.
    let e_lag = [ln.r_lag[0][2], ln.r_lag[1][2], ln.r_lag[2][2]];
    let mut props = [[0.0; 3]; 4];
    for i in 0..4 {
        props[i] = [e_lag[0] * f[i], e_lag[1] * f[i], e_lag[2] * f[i]];
    }
    let tz = ln.tz;
    let torque = [e_lag[0] * tz, e_lag[1] * tz, e_lag[2] * tz];
    let mut com: Option<[f64; 3]> = None;

    if GND && ground_effect_active(q) {
        let ez = [r[0][2], r[1][2], r[2][2]];
        for i in 0..4 {
            let h = (ln.pos[2] + quat_rotate_z(q, c.prop_pos[i])).max(c.gnd_clip);
            let a = c.prop_radius / (4.0 * h);
            let g = f[i] * c.gnd_coeff * (a * a);
            for k in 0..3 {
                props[i][k] += ez[k] * g;
            }
        }
    }
    if DRAG {
        let k_rot = ln.k_rot;
        let v = ln.v;
        let d = [
            c.drag[0] * k_rot * v[0],
            c.drag[1] * k_rot * v[1],
            c.drag[2] * k_rot * v[2],
        ];
        // The env rotates with the orientation it reads back from PyBullet.
        let base_rot = rotation_matrix(quat_from_matrix(r));
        // np.dot(base_rot.T, d) as OpenBLAS' dgemv forms it: fused multiply-add chains.
        let br = &base_rot;
        let body = [
            br[2][0].mul_add(d[2], br[1][0].mul_add(d[1], br[0][0] * d[0])),
            br[2][1].mul_add(d[2], br[1][1].mul_add(d[1], br[0][1] * d[0])),
            br[2][2].mul_add(d[2], br[1][2].mul_add(d[1], br[0][2] * d[0])),
        ];
        com = Some(if FRESH {
            mat_vec(r, body)
        } else {
            mat_vec(&ln.r_lag, body)
        });
    }
    if let Some(d) = ln.downwash {
        let dir = if FRESH {
            [r[0][2], r[1][2], r[2][2]]
        } else {
            e_lag
        };
        let wd = [dir[0] * d, dir[1] * d, dir[2] * d];
        com = Some(match com {
            Some(a) => [a[0] + wd[0], a[1] + wd[1], a[2] + wd[2]],
            None => wd,
        });
    }
    Applied { props, com, torque }
}

/// Bullet's `btMultiBody` velocity update of a free base with massless fixed child links:
/// the articulated-body bias force (own terms, then links 4, 3, 2, 1, 0), the accelerations
/// (spatial → classical, base → world) and the clamped semi-implicit Euler step of `v`, `w`.
#[inline(always)]
fn bullet_velocities(c: &Consts, r: &Mat3, a: &Applied, v: &mut [f64; 3], w: &mut [f64; 3]) {
    let wb = mat_t_vec(r, *w);
    let vb = mat_t_vec(r, *v);
    let k = BULLET_DAMPING;
    let c_ang = k + k * safe_norm(wb);
    let c_lin = k + k * safe_norm(vb);
    let jw = [
        c.inertia[0] * wb[0],
        c.inertia[1] * wb[1],
        c.inertia[2] * wb[2],
    ];
    let gyro = cross(wb, jw);
    let wxv = cross(wb, vb);
    let gz = c.gravity_force_z;
    let mut lin = [0.0; 3];
    let mut ang = [0.0; 3];
    for j in 0..3 {
        lin[j] = (-(r[2][j] * gz) + (c.mass * vb[j]) * c_lin) + c.mass * wxv[j];
        ang[j] = jw[j] * c_ang + gyro[j];
    }
    // Link 4 (at the COM: no moment arm).
    {
        let l4 = match a.com {
            Some(f) => neg_rt(r, f),
            None => [0.0; 3],
        };
        let a4 = neg_rt(r, a.torque);
        for j in 0..3 {
            lin[j] += l4[j];
            ang[j] += a4[j];
        }
    }
    for i in (0..4).rev() {
        let li = neg_rt(r, a.props[i]);
        let ai = cross(c.prop_pos[i], li);
        for j in 0..3 {
            lin[j] += li[j];
            ang[j] += ai[j];
        }
    }
    let alpha_b = [
        -(c.inv_inertia_bt[0] * ang[0]),
        -(c.inv_inertia_bt[1] * ang[1]),
        -(c.inv_inertia_bt[2] * ang[2]),
    ];
    let acc_b = [
        -(c.inv_mass_bt * lin[0]) + wxv[0],
        -(c.inv_mass_bt * lin[1]) + wxv[1],
        -(c.inv_mass_bt * lin[2]) + wxv[2],
    ];
    let alpha = mat_vec(r, alpha_b);
    let acc = mat_vec(r, acc_b);
    let dt = c.dt;
    for j in 0..3 {
        w[j] = clamp_velocity(w[j] + alpha[j] * dt);
        v[j] = clamp_velocity(v[j] + acc[j] * dt);
    }
}

/// The floor's velocity correction of one PYB step (velocities clamped again if it acted);
/// returns the number of loaded vertices.
#[inline(always)]
fn pyb_floor(
    c: &Consts,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    pos: [f64; 3],
    r: &Mat3,
    v: &mut [f64; 3],
    w: &mut [f64; 3],
) -> u32 {
    match floor {
        Some(fp) => {
            let body = Body {
                pos,
                rot: r,
                inv_mass: c.inv_mass,
                inv_inertia: c.inv_inertia_np,
            };
            let t = floor::solve(fp, geo, &body, v, w, c.dt);
            if t > 0 {
                for j in 0..3 {
                    w[j] = clamp_velocity(w[j]);
                    v[j] = clamp_velocity(v[j]);
                }
            }
            t
        }
        None => 0,
    }
}

/// Contact count after a step that ends at height `z` with orientation `q`.
#[inline(always)]
fn contact_after(
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    z: f64,
    q: [f64; 4],
    loaded: u32,
) -> u32 {
    match floor {
        Some(fp) if loaded > 0 || z < geo.reach + fp.margin => {
            floor::count(fp, geo, z, world_z_row(q), loaded)
        }
        _ => 0,
    }
}

/// `n` physics steps in a PYB mode for `L` independent drones: the env's force model and one
/// `btMultiBody` step each, in Bullet's arithmetic.
///
/// `GND`, `DRAG`: the mode has ground effect, drag. `FRESH`: drag and downwash act along the
/// current orientation (`PybGndDragDw`, whose `_groundEffect` refreshes Bullet's link cache)
/// instead of the one-step-old one. Downwash is applied where `downwash` is `Some`.
///
/// Values that do not change within a control step (rotor forces, the drag speed sum) are
/// computed once, and each step hands R(q) on as the next step's lagged rotation R(q_{n−1}).
#[inline(never)]
fn run_pyb<const L: usize, const GND: bool, const DRAG: bool, const FRESH: bool>(
    c: &Consts,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState; L],
    rpm: &[[f64; 4]; L],
    n: u32,
    downwash: [Option<f64>; L],
) {
    if n == 0 {
        for d in s.iter_mut() {
            d.contact = 0;
        }
        return;
    }
    // Only `PybDrag` needs all of R(q_{n−1}); the other modes only its z column.
    let full_lag = DRAG && !FRESH;
    let mut lanes: [PybLane; L] = std::array::from_fn(|l| {
        let d = &s[l];
        let (f, t) = rotor_forces(c, &rpm[l]);
        // Drag uses the RPMs of the previous physics step: `last_rpm` first, then `rpm`.
        let (k_rot, k_held) = if DRAG {
            (drag_speed_sum(&d.last_rpm), drag_speed_sum(&rpm[l]))
        } else {
            (0.0, 0.0)
        };
        let r_lag = if full_lag {
            rotation_matrix(d.prev_quat)
        } else {
            let e = body_z_axis(d.prev_quat);
            [[0.0, 0.0, e[0]], [0.0, 0.0, e[1]], [0.0, 0.0, e[2]]]
        };
        PybLane {
            pos: d.pos,
            q: d.quat,
            v: d.vel,
            w: d.ang_vel,
            prev_q: d.prev_quat,
            r_lag,
            f,
            tz: -t[0] + t[1] - t[2] + t[3],
            k_rot,
            k_held,
            downwash: downwash[l],
            contact: 0,
        }
    });
    let dt = c.dt;
    for _ in 0..n {
        let r: [Mat3; L] = std::array::from_fn(|l| rotation_matrix(lanes[l].q));
        let applied: [Applied; L] =
            std::array::from_fn(|l| applied_forces::<GND, DRAG, FRESH>(c, &lanes[l], &r[l]));
        for l in 0..L {
            let ln = &mut lanes[l];
            bullet_velocities(c, &r[l], &applied[l], &mut ln.v, &mut ln.w);
        }
        let mut loaded = [0u32; L];
        for l in 0..L {
            let ln = &mut lanes[l];
            loaded[l] = pyb_floor(c, floor, geo, ln.pos, &r[l], &mut ln.v, &mut ln.w);
            let (p, v) = (ln.pos, ln.v);
            ln.pos = [p[0] + dt * v[0], p[1] + dt * v[1], p[2] + dt * v[2]];
        }
        let q_new: [[f64; 4]; L] =
            std::array::from_fn(|l| bullet_integrate_quat(lanes[l].q, lanes[l].w, dt));
        for l in 0..L {
            let ln = &mut lanes[l];
            let contact = contact_after(floor, geo, ln.pos[2], q_new[l], loaded[l]);
            ln.contact = ln.contact.max(contact);
            ln.prev_q = ln.q;
            ln.q = q_new[l];
            if full_lag {
                ln.r_lag = r[l];
            } else {
                for i in 0..3 {
                    ln.r_lag[i][2] = r[l][i][2];
                }
            }
            ln.k_rot = ln.k_held;
        }
    }
    for l in 0..L {
        let (d, ln) = (&mut s[l], &lanes[l]);
        d.contact = ln.contact;
        d.prev_quat = ln.prev_q;
        d.quat = ln.q;
        d.pos = ln.pos;
        d.vel = ln.v;
        d.ang_vel = ln.w;
        d.last_rpm = rpm[l];
    }
}

/// State of one drone carried through the physics steps of a DYN control step.
#[derive(Clone, Copy)]
struct DynLane {
    pos: [f64; 3],
    q: [f64; 4],
    v: [f64; 3],
    wb: [f64; 3],
    prev_q: [f64; 4],
    /// R(prev_q), for the reported angular velocity.
    r_prev: Mat3,
    /// Total thrust and body torques of the held RPMs.
    thrust: f64,
    torque: [f64; 3],
    contact: u32,
}

/// `n` physics steps in DYN for `L` independent drones: gym-pybullet-drones' `_dynamics`, in
/// NumPy's arithmetic. Rotor forces and torques are computed once; the reported angular
/// velocity only after the last step (nothing in the physics reads it).
#[inline(never)]
fn run_dyn<const L: usize>(
    c: &Consts,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState; L],
    rpm: &[[f64; 4]; L],
    n: u32,
) {
    if n == 0 {
        for d in s.iter_mut() {
            d.contact = 0;
        }
        return;
    }
    let mut lanes: [DynLane; L] = std::array::from_fn(|l| {
        let d = &s[l];
        let (f, t) = rotor_forces(c, &rpm[l]);
        DynLane {
            pos: d.pos,
            q: d.quat,
            v: d.vel,
            wb: d.body_rates,
            prev_q: d.quat,
            r_prev: [[0.0; 3]; 3],
            thrust: f[0] + f[1] + f[2] + f[3],
            torque: [
                (-f[0] - f[1] + f[2] + f[3]) * c.arm_dyn,
                (-f[0] + f[1] + f[2] - f[3]) * c.arm_dyn,
                -t[0] + t[1] - t[2] + t[3],
            ],
            contact: 0,
        }
    });
    let dt = c.dt;
    for _ in 0..n {
        let r: [Mat3; L] = std::array::from_fn(|l| rotation_matrix(lanes[l].q));
        let mut loaded = [0u32; L];
        for l in 0..L {
            let ln = &mut lanes[l];
            let r = &r[l];
            let thrust = ln.thrust;
            let force = [
                r[0][2] * thrust,
                r[1][2] * thrust,
                r[2][2] * thrust - c.weight,
            ];
            let wb = ln.wb;
            let jw = [
                c.inertia[0] * wb[0],
                c.inertia[1] * wb[1],
                c.inertia[2] * wb[2],
            ];
            let gyro = cross(wb, jw);
            let [tx, ty, tz] = ln.torque;
            let tau = [tx - gyro[0], ty - gyro[1], tz - gyro[2]];
            let v = ln.v;
            ln.v = [
                v[0] + dt * (force[0] / c.mass),
                v[1] + dt * (force[1] / c.mass),
                v[2] + dt * (force[2] / c.mass),
            ];
            ln.wb = [
                wb[0] + dt * (c.inv_inertia_np[0] * tau[0]),
                wb[1] + dt * (c.inv_inertia_np[1] * tau[1]),
                wb[2] + dt * (c.inv_inertia_np[2] * tau[2]),
            ];
            loaded[l] = match floor {
                Some(fp) => {
                    let mut w = mat_vec(r, ln.wb);
                    let body = Body {
                        pos: ln.pos,
                        rot: r,
                        inv_mass: c.inv_mass,
                        inv_inertia: c.inv_inertia_np,
                    };
                    let t = floor::solve(fp, geo, &body, &mut ln.v, &mut w, dt);
                    if t > 0 {
                        ln.wb = mat_t_vec(r, w);
                    }
                    t
                }
                None => 0,
            };
            let (p, v) = (ln.pos, ln.v);
            ln.pos = [p[0] + dt * v[0], p[1] + dt * v[1], p[2] + dt * v[2]];
        }
        let q_new: [[f64; 4]; L] = std::array::from_fn(|l| {
            reported_quat(dyn_integrate_quat(lanes[l].q, lanes[l].wb, dt))
        });
        for l in 0..L {
            let ln = &mut lanes[l];
            let contact = contact_after(floor, geo, ln.pos[2], q_new[l], loaded[l]);
            ln.contact = ln.contact.max(contact);
            ln.r_prev = r[l];
            ln.prev_q = ln.q;
            ln.q = q_new[l];
        }
    }
    for l in 0..L {
        let (d, ln) = (&mut s[l], &lanes[l]);
        d.contact = ln.contact;
        // The env reports R(q before the step) · ω_body.
        d.ang_vel = mat_vec(&ln.r_prev, ln.wb);
        d.body_rates = ln.wb;
        d.prev_quat = ln.prev_q;
        d.quat = ln.q;
        d.pos = ln.pos;
        d.vel = ln.v;
        d.last_rpm = rpm[l];
    }
}
