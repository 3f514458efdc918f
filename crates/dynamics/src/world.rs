//! The simulator: drones, settings and the physics step of every mode.

use crate::config::{FloorParams, Physics, SimConfig, SimConfigError};
use crate::floor::{self, Body, FloorGeometry};
use crate::math::{
    body_z_axis, bullet_integrate_quat, cross, dyn_integrate_quat, euler_from_quat, mat_t_vec,
    mat_vec, quat_from_matrix, reported_quat, rotation_matrix, world_z_row,
};
use crate::params::DroneParams;
use crate::state::DroneState;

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
            run(c, physics, floor, geo, s, r, 1, d);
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
            for (s, r) in self.drones.iter_mut().zip(rpm) {
                run(c, physics, floor, geo, s, r, n, None);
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

/// `n` physics steps of one drone with the rotor speeds `rpm` held (downwash force magnitude
/// `downwash` in each), in the kernel of its mode. Sets `contact` to the largest contact count
/// seen after any of the steps.
#[inline(always)]
fn run(
    c: &Consts,
    physics: Physics,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut DroneState,
    rpm: &[f64; 4],
    n: u32,
    downwash: Option<f64>,
) {
    match physics {
        Physics::Dyn => run_dyn(c, floor, geo, s, rpm, n),
        Physics::Pyb | Physics::PybDw => {
            run_pyb::<false, false, false>(c, floor, geo, s, rpm, n, downwash)
        }
        Physics::PybGnd => run_pyb::<true, false, false>(c, floor, geo, s, rpm, n, downwash),
        Physics::PybDrag => run_pyb::<false, true, false>(c, floor, geo, s, rpm, n, downwash),
        Physics::PybGndDragDw => run_pyb::<true, true, true>(c, floor, geo, s, rpm, n, downwash),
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

/// `n` physics steps in a PYB mode: the env's force model (`_physics`, `_groundEffect`,
/// `_drag`, `_downwash`) and one `btMultiBody` step each, in Bullet's arithmetic.
///
/// `GND`, `DRAG`: the mode has ground effect, drag. `FRESH`: drag and downwash act along the
/// current orientation (`PybGndDragDw`, whose `_groundEffect` refreshes Bullet's link cache)
/// instead of the one-step-old one. Downwash is applied when `downwash` is `Some`.
///
/// Values that do not change within a control step (rotor forces, the drag speed sum) are
/// computed once, and each step hands R(q) on as the next step's lagged rotation R(q_{n−1}).
#[inline(always)]
fn run_pyb<const GND: bool, const DRAG: bool, const FRESH: bool>(
    c: &Consts,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut DroneState,
    rpm: &[f64; 4],
    n: u32,
    downwash: Option<f64>,
) {
    if n == 0 {
        s.contact = 0;
        return;
    }
    // World forces on links 0..3 (props) and 4 (centre of mass); world torque on link 4.
    let (f, t) = rotor_forces(c, rpm);
    let tz = -t[0] + t[1] - t[2] + t[3];
    // Drag uses the RPMs of the previous physics step: `last_rpm` first, then `rpm`.
    let (k_rot_first, k_rot_held) = if DRAG {
        (drag_speed_sum(&s.last_rpm), drag_speed_sum(rpm))
    } else {
        (0.0, 0.0)
    };
    // Only `PybDrag` needs all of R(q_{n−1}); the other modes only its z column.
    let full_lag = DRAG && !FRESH;
    let mut r_lag = if full_lag {
        rotation_matrix(s.prev_quat)
    } else {
        let e = body_z_axis(s.prev_quat);
        [[0.0, 0.0, e[0]], [0.0, 0.0, e[1]], [0.0, 0.0, e[2]]]
    };
    let dt = c.dt;
    let (mut pos, mut q, mut v, mut w) = (s.pos, s.quat, s.vel, s.ang_vel);
    let mut prev_q = s.prev_quat;
    let mut max_contact = 0;
    for step in 0..n {
        let r = rotation_matrix(q);
        // Link frames cached by Bullet are one step old when `_physics` applies its forces.
        let e_lag = [r_lag[0][2], r_lag[1][2], r_lag[2][2]];

        let mut link_f = [[0.0; 3]; 4];
        for i in 0..4 {
            link_f[i] = [e_lag[0] * f[i], e_lag[1] * f[i], e_lag[2] * f[i]];
        }
        let tau4 = [e_lag[0] * tz, e_lag[1] * tz, e_lag[2] * tz];
        let mut f4: Option<[f64; 3]> = None;

        if GND && ground_effect_active(q) {
            let ez = [r[0][2], r[1][2], r[2][2]];
            for i in 0..4 {
                let h = (pos[2] + quat_rotate_z(q, c.prop_pos[i])).max(c.gnd_clip);
                let a = c.prop_radius / (4.0 * h);
                let g = f[i] * c.gnd_coeff * (a * a);
                for k in 0..3 {
                    link_f[i][k] += ez[k] * g;
                }
            }
        }
        if DRAG {
            let k_rot = if step == 0 { k_rot_first } else { k_rot_held };
            let d = [
                c.drag[0] * k_rot * v[0],
                c.drag[1] * k_rot * v[1],
                c.drag[2] * k_rot * v[2],
            ];
            // The env rotates with the orientation it reads back from PyBullet.
            let base_rot = rotation_matrix(quat_from_matrix(&r));
            // np.dot(base_rot.T, d) as OpenBLAS' dgemv forms it: fused multiply-add chains.
            let br = &base_rot;
            let body = [
                br[2][0].mul_add(d[2], br[1][0].mul_add(d[1], br[0][0] * d[0])),
                br[2][1].mul_add(d[2], br[1][1].mul_add(d[1], br[0][1] * d[0])),
                br[2][2].mul_add(d[2], br[1][2].mul_add(d[1], br[0][2] * d[0])),
            ];
            let world = if FRESH {
                mat_vec(&r, body)
            } else {
                mat_vec(&r_lag, body)
            };
            f4 = Some(world);
        }
        if let Some(d) = downwash {
            let dir = if FRESH {
                [r[0][2], r[1][2], r[2][2]]
            } else {
                e_lag
            };
            let wd = [dir[0] * d, dir[1] * d, dir[2] * d];
            f4 = Some(match f4 {
                Some(a) => [a[0] + wd[0], a[1] + wd[1], a[2] + wd[2]],
                None => wd,
            });
        }

        // Articulated-body bias force of the base, base frame (btMultiBody, free base,
        // massless fixed child links): own terms, then links 4, 3, 2, 1, 0.
        let wb = mat_t_vec(&r, w);
        let vb = mat_t_vec(&r, v);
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
            let l4 = match f4 {
                Some(f) => neg_rt(&r, f),
                None => [0.0; 3],
            };
            let a4 = neg_rt(&r, tau4);
            for j in 0..3 {
                lin[j] += l4[j];
                ang[j] += a4[j];
            }
        }
        for i in (0..4).rev() {
            let li = neg_rt(&r, link_f[i]);
            let ai = cross(c.prop_pos[i], li);
            for j in 0..3 {
                lin[j] += li[j];
                ang[j] += ai[j];
            }
        }
        // Accelerations: spatial → classical (+ ω × v), base → world.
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
        let alpha = mat_vec(&r, alpha_b);
        let acc = mat_vec(&r, acc_b);
        for j in 0..3 {
            w[j] = clamp_velocity(w[j] + alpha[j] * dt);
            v[j] = clamp_velocity(v[j] + acc[j] * dt);
        }

        let loaded = match floor {
            Some(fp) => {
                let body = Body {
                    pos,
                    rot: &r,
                    inv_mass: c.inv_mass,
                    inv_inertia: c.inv_inertia_np,
                };
                let t = floor::solve(fp, geo, &body, &mut v, &mut w, dt);
                if t > 0 {
                    for j in 0..3 {
                        w[j] = clamp_velocity(w[j]);
                        v[j] = clamp_velocity(v[j]);
                    }
                }
                t
            }
            None => 0,
        };

        pos = [pos[0] + dt * v[0], pos[1] + dt * v[1], pos[2] + dt * v[2]];
        let q_new = bullet_integrate_quat(q, w, dt);
        let contact = match floor {
            Some(fp) if loaded > 0 || pos[2] < geo.reach + fp.margin => {
                floor::count(fp, geo, pos[2], world_z_row(q_new), loaded)
            }
            _ => 0,
        };
        max_contact = max_contact.max(contact);
        prev_q = q;
        q = q_new;
        if full_lag {
            r_lag = r;
        } else {
            for i in 0..3 {
                r_lag[i][2] = r[i][2];
            }
        }
    }
    s.contact = max_contact;
    s.prev_quat = prev_q;
    s.quat = q;
    s.pos = pos;
    s.vel = v;
    s.ang_vel = w;
    s.last_rpm = *rpm;
}

/// `n` physics steps in DYN: gym-pybullet-drones' `_dynamics`, in NumPy's arithmetic. Rotor
/// forces and torques are computed once; the reported angular velocity only after the last
/// step (nothing in the physics reads it).
#[inline(always)]
fn run_dyn(
    c: &Consts,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut DroneState,
    rpm: &[f64; 4],
    n: u32,
) {
    if n == 0 {
        s.contact = 0;
        return;
    }
    let (f, t) = rotor_forces(c, rpm);
    let thrust = f[0] + f[1] + f[2] + f[3];
    let tz = -t[0] + t[1] - t[2] + t[3];
    let tx = (-f[0] - f[1] + f[2] + f[3]) * c.arm_dyn;
    let ty = (-f[0] + f[1] + f[2] - f[3]) * c.arm_dyn;
    let dt = c.dt;
    let (mut pos, mut q, mut v, mut wb) = (s.pos, s.quat, s.vel, s.body_rates);
    let mut prev_q = q;
    let mut r_prev = [[0.0; 3]; 3];
    let mut max_contact = 0;
    for _ in 0..n {
        let r = rotation_matrix(q);
        let force = [
            r[0][2] * thrust,
            r[1][2] * thrust,
            r[2][2] * thrust - c.weight,
        ];
        let jw = [
            c.inertia[0] * wb[0],
            c.inertia[1] * wb[1],
            c.inertia[2] * wb[2],
        ];
        let gyro = cross(wb, jw);
        let tau = [tx - gyro[0], ty - gyro[1], tz - gyro[2]];
        v = [
            v[0] + dt * (force[0] / c.mass),
            v[1] + dt * (force[1] / c.mass),
            v[2] + dt * (force[2] / c.mass),
        ];
        let mut wb_new = [
            wb[0] + dt * (c.inv_inertia_np[0] * tau[0]),
            wb[1] + dt * (c.inv_inertia_np[1] * tau[1]),
            wb[2] + dt * (c.inv_inertia_np[2] * tau[2]),
        ];

        let loaded = match floor {
            Some(fp) => {
                let mut w = mat_vec(&r, wb_new);
                let body = Body {
                    pos,
                    rot: &r,
                    inv_mass: c.inv_mass,
                    inv_inertia: c.inv_inertia_np,
                };
                let t = floor::solve(fp, geo, &body, &mut v, &mut w, dt);
                if t > 0 {
                    wb_new = mat_t_vec(&r, w);
                }
                t
            }
            None => 0,
        };

        pos = [pos[0] + dt * v[0], pos[1] + dt * v[1], pos[2] + dt * v[2]];
        let q_new = reported_quat(dyn_integrate_quat(q, wb_new, dt));
        let contact = match floor {
            Some(fp) if loaded > 0 || pos[2] < geo.reach + fp.margin => {
                floor::count(fp, geo, pos[2], world_z_row(q_new), loaded)
            }
            _ => 0,
        };
        max_contact = max_contact.max(contact);
        r_prev = r;
        prev_q = q;
        q = q_new;
        wb = wb_new;
    }
    s.contact = max_contact;
    // The env reports R(q before the step) · ω_body.
    s.ang_vel = mat_vec(&r_prev, wb);
    s.body_rates = wb;
    s.prev_quat = prev_q;
    s.quat = q;
    s.pos = pos;
    s.vel = v;
    s.last_rpm = *rpm;
}
