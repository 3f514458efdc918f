//! The physics steps of every mode, written once over [`Real`]: `f64` steps one drone,
//! [`crate::lanes::Lanes`] steps several independent drones together with the same arithmetic
//! in every lane.
//!
//! A kernel call runs `n` physics steps with the RPMs held (one control step, or one physics
//! step). Values that do not change within it are formed once: the rotor forces and torques,
//! the drag model's rotor-speed sum, the constants of the integrators. Each step hands R(q) on
//! as the next step's lagged rotation R(q_{n−1}) (the PYB force-direction lag), and DYN's
//! reported angular velocity is formed after the last step only (nothing reads it in
//! between). Floor contact is handled per lane, and only for lanes that can reach the floor
//! within the step (the same bound as [`floor::solve`]).

use std::sync::atomic::{AtomicBool, Ordering};

use crate::config::{FloorParams, MotorParams, Physics};
use crate::floor::{self, Body, FloorGeometry};
use crate::lanes::{k, Real, MAX_LANES};
use crate::math::{
    body_z_axis, bullet_integrate_quat, cross, dyn_integrate_quat, euler_from_quat, mat_t_vec,
    mat_vec, quat_of_matrix, reported, rotation, world_z_row, QuatStep,
};
use crate::state::DroneState;
use crate::world::{Consts, BULLET_DAMPING, BULLET_MAX_COORDINATE_VELOCITY};

/// Rotation matrix, row-major.
type Mat<R> = [[R; 3]; 3];

/// The rotor model of [`MotorParams`] for one physics step dt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MotorStep {
    /// e^(−dt/τ) (0 without lag).
    keep: f64,
    /// Largest speed change per physics step, RPM (infinity: no limit).
    max_step: f64,
}

impl MotorStep {
    /// The step of `m` for the time step `dt`; `None` if the model changes nothing.
    pub(crate) fn new(m: Option<&MotorParams>, dt: f64) -> Option<Self> {
        let m = m.filter(|m| m.is_active())?;
        Some(Self {
            keep: if m.tau > 0.0 {
                (-dt / m.tau).exp()
            } else {
                0.0
            },
            max_step: m.rate_limit * dt,
        })
    }

    /// Rotor speeds after one physics step from `w` towards the command `u`.
    #[inline(always)]
    fn advance(&self, w: [f64; 4], u: &[f64; 4]) -> [f64; 4] {
        std::array::from_fn(|i| {
            let lagged = u[i] + (w[i] - u[i]) * self.keep;
            if self.max_step.is_finite() {
                w[i] + (lagged - w[i]).clamp(-self.max_step, self.max_step)
            } else {
                lagged
            }
        })
    }
}

/// What acts on the drones besides the rotor commands: an external world-frame force at the
/// centre of mass per lane (N, held over the call; wind), and the rotor model per lane
/// (`None` where no lane has one; a lane's `None` = its commands act at once).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Extras<'a> {
    pub(crate) force: Option<&'a [[f64; 3]]>,
    pub(crate) motor: Option<&'a [Option<MotorStep>]>,
}

/// `n` physics steps of the `R::LANES` independent drones `s`, drone `l` with the airframe
/// constants `c[l]` and the rotor speeds `rpm[l]` held (or commanded, with a motor model), in
/// the kernel of `physics`; `downwash` (one lane only) is the downwash force magnitude of every
/// step; `extras` adds external forces and rotor dynamics. Sets each `contact` to the largest
/// contact count seen after any of the steps. With lanes of equal constants and no extras,
/// every lane computes exactly what one drone alone does.
#[inline]
pub(crate) fn run<R: Real>(
    c: &[&Consts],
    physics: Physics,
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState],
    rpm: &[[f64; 4]],
    n: u32,
    downwash: Option<f64>,
    extras: Extras<'_>,
) {
    assert!(s.len() == R::LANES && rpm.len() == R::LANES && R::LANES <= MAX_LANES);
    assert!(c.len() == R::LANES && extras.force.is_none_or(|f| f.len() == R::LANES));
    assert!(extras.motor.is_none_or(|m| m.len() == R::LANES));
    debug_assert!(downwash.is_none() || R::LANES == 1);
    if n == 0 {
        for d in s.iter_mut() {
            d.contact = 0;
        }
        return;
    }
    // Where the CPU has AVX2 and FMA, the kernels are compiled for them (pulp's run-time
    // dispatch, no `unsafe` here): wider registers, `mul_add` one instruction instead of a
    // call. IEEE arithmetic is the same on either path, so are the bits.
    let call = Call::<R> {
        c,
        physics,
        floor,
        geo,
        s,
        rpm,
        n,
        downwash,
        extras,
        lanes: std::marker::PhantomData,
    };
    // DYN's shorter chain measured slower compiled for AVX2 (1.61 M against 1.72-1.76 M
    // control steps/s of 16 worlds, medians of `cargo bench -p cppo-dynamics` on a 2.0 GHz
    // AMD EPYC): it keeps the baseline.
    #[cfg(target_arch = "x86_64")]
    if physics != Physics::Dyn && !PORTABLE.load(Ordering::Relaxed) {
        if let Some(simd) = pulp::x86::V3::try_new() {
            pulp::Simd::vectorize(simd, call);
            return;
        }
    }
    call.go();
}

/// See [`set_portable_kernels`].
static PORTABLE: AtomicBool = AtomicBool::new(false);

/// Runs the physics kernels compiled for the x86-64 baseline even where the CPU has AVX2 and
/// FMA (`true`), or with them where it has (`false`, the default), in every thread of the
/// process. The results are the same bit for bit (the tests check it); this exists for those
/// tests and for measuring the difference.
pub fn set_portable_kernels(portable: bool) {
    PORTABLE.store(portable, Ordering::Relaxed);
}

/// The arguments of [`run`], as one value that [`pulp`] can run with the CPU's features. (A
/// closure handed to `V3::vectorize` was measured not to be inlined into the AVX2 function:
/// its kernels stayed baseline code. Through `WithSimd` on this struct they are.)
struct Call<'a, R> {
    c: &'a [&'a Consts],
    physics: Physics,
    floor: Option<&'a FloorParams>,
    geo: &'a FloorGeometry,
    s: &'a mut [DroneState],
    rpm: &'a [[f64; 4]],
    n: u32,
    downwash: Option<f64>,
    extras: Extras<'a>,
    lanes: std::marker::PhantomData<R>,
}

impl<R: Real> Call<'_, R> {
    /// The kernel of `physics`.
    #[inline(always)]
    fn go(self) {
        let Self {
            c,
            physics,
            floor,
            geo,
            s,
            rpm,
            n,
            downwash,
            extras,
            lanes: _,
        } = self;
        let dw = downwash.map(R::splat);
        match physics {
            Physics::Dyn => run_dyn::<R>(c, floor, geo, s, rpm, n, extras),
            Physics::Pyb | Physics::PybDw => {
                run_pyb::<R, false, false, false>(c, floor, geo, s, rpm, n, dw, extras)
            }
            Physics::PybGnd => {
                run_pyb::<R, true, false, false>(c, floor, geo, s, rpm, n, dw, extras)
            }
            Physics::PybDrag => {
                run_pyb::<R, false, true, false>(c, floor, geo, s, rpm, n, dw, extras)
            }
            Physics::PybGndDragDw => {
                run_pyb::<R, true, true, true>(c, floor, geo, s, rpm, n, dw, extras)
            }
        }
    }
}

impl<R: Real> pulp::WithSimd for Call<'_, R> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        self.go();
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

/// Clamp as `btClamp(v, -100, 100)` (NaN stays NaN).
#[inline(always)]
fn clamp_velocity<R: Real>(v: [R; 3]) -> [R; 3] {
    let m = BULLET_MAX_COORDINATE_VELOCITY;
    v.map(|x| x.clamp(-m, m))
}

/// Bullet's `btVector3::safeNorm`: 0 when |v|² ≤ DBL_EPSILON.
#[inline(always)]
fn safe_norm<R: Real>(v: [R; 3]) -> R {
    let d = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    R::select(d.gt(k(f64::EPSILON)), d.sqrt(), k(0.0))
}

/// −(Rᵀ f) for a world-frame force f (a link force in the base frame, negated as Bullet's
/// articulated-body bias force).
#[inline(always)]
fn neg_rt<R: Real>(r: &Mat<R>, f: [R; 3]) -> [R; 3] {
    let b = mat_t_vec(r, f);
    [-b[0], -b[1], -b[2]]
}

/// z column of a rotation matrix.
#[inline(always)]
fn col_z<R: Real>(r: &Mat<R>) -> [R; 3] {
    [r[0][2], r[1][2], r[2][2]]
}

/// Lane `l` of a vector.
#[inline(always)]
fn lane<R: Real, const N: usize>(v: &[R; N], l: usize) -> [f64; N] {
    v.map(|x| x.get(l))
}

/// Sets lane `l` of a vector.
#[inline(always)]
fn set_lane<R: Real, const N: usize>(v: &mut [R; N], l: usize, x: [f64; N]) {
    for i in 0..N {
        v[i].set(l, x[i]);
    }
}

/// Gathers one vector field of the drones into lanes.
#[inline(always)]
fn gather<R: Real, const N: usize>(
    s: &[DroneState],
    f: impl Fn(&DroneState) -> [f64; N],
) -> [R; N] {
    std::array::from_fn(|i| R::from_fn(|l| f(&s[l])[i]))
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

/// [`ground_effect_active`] lane by lane: the sure case in every lane, the scalar test in
/// the others.
#[inline(always)]
fn ground_effect_mask<R: Real>(q: [R; 4]) -> R::Mask {
    let [x, y, z, w] = q;
    let sarg = k::<R>(-2.0) * (x * z - w * y);
    let num = k::<R>(2.0) * (y * z + w * x);
    let den = w * w - x * x - y * y + z * z;
    let mut m = R::mask_and(
        R::mask_and(sarg.gt(k(-0.99999)), sarg.lt(k(0.99999))),
        R::mask_and(den.gt(k(0.0)), num.abs().lt(den * k(1e15))),
    );
    if R::LANES > 1 {
        for l in 0..R::LANES {
            if !R::mask_get(m, l) && ground_effect_active(lane(&q, l)) {
                // Rare: the Euler angles decide. Rebuild the mask lane by lane.
                let mut out = R::splat(0.0);
                for j in 0..R::LANES {
                    out.set(j, f64::from(u8::from(ground_effect_active(lane(&q, j)))));
                }
                m = out.gt(k(0.5));
                break;
            }
        }
        m
    } else if R::mask_get(m, 0) {
        m
    } else {
        // One lane: decide exactly.
        k::<R>(f64::from(u8::from(ground_effect_active(lane(&q, 0))))).gt(k(0.5))
    }
}

/// z of Bullet's `quatRotate(q, v)` (q ⊗ v ⊗ q*), the world height offset of a link point.
#[inline(always)]
fn quat_rotate_z<R: Real>(q: [R; 4], v: [R; 3]) -> R {
    let [qx, qy, qz, qw] = q;
    // t = q * v (btQuaternion * btVector3)
    let tx = qw * v[0] + qy * v[2] - qz * v[1];
    let ty = qw * v[1] + qz * v[0] - qx * v[2];
    let tz = qw * v[2] + qx * v[1] - qy * v[0];
    let tw = -qx * v[0] - qy * v[1] - qz * v[2];
    // (t *= q.inverse()).z with q.inverse() = (−qx, −qy, −qz, qw)
    tw * -qz + tz * qw + tx * -qy - ty * -qx
}

/// The constants of the kernels in every lane.
#[derive(Clone, Copy)]
struct Splat<R> {
    dt: R,
    mass: R,
    weight: R,
    gravity_force_z: R,
    inertia: [R; 3],
    inv_inertia_np: [R; 3],
    inv_inertia_bt: [R; 3],
    inv_mass_bt: R,
    prop_pos: [[R; 3]; 4],
    gnd_coeff: R,
    prop_radius: R,
    gnd_clip: R,
    drag: [R; 3],
    quat: QuatStep<R>,
}

impl<R: Real> Splat<R> {
    /// Lane `l` holds the constants of `c[l]` (one time step for all).
    #[inline(always)]
    fn new(c: &[&Consts]) -> Self {
        let s = |f: fn(&Consts) -> f64| R::from_fn(|l| f(c[l]));
        let v3 = |f: fn(&Consts) -> [f64; 3]| -> [R; 3] {
            std::array::from_fn(|i| R::from_fn(|l| f(c[l])[i]))
        };
        Self {
            dt: k(c[0].dt),
            mass: s(|c| c.mass),
            weight: s(|c| c.weight),
            gravity_force_z: s(|c| c.gravity_force_z),
            inertia: v3(|c| c.inertia),
            inv_inertia_np: v3(|c| c.inv_inertia_np),
            inv_inertia_bt: v3(|c| c.inv_inertia_bt),
            inv_mass_bt: s(|c| c.inv_mass_bt),
            prop_pos: std::array::from_fn(|p| {
                std::array::from_fn(|i| R::from_fn(|l| c[l].prop_pos[p][i]))
            }),
            gnd_coeff: s(|c| c.gnd_coeff),
            prop_radius: s(|c| c.prop_radius),
            gnd_clip: s(|c| c.gnd_clip),
            drag: v3(|c| c.drag),
            quat: QuatStep::new(c[0].dt),
        }
    }
}

/// Lanes that may touch the floor in this step: the fast rejection of [`floor::solve`]
/// (`false` where the lowest vertex stays above the floor whatever the step does).
#[inline(always)]
fn floor_near<R: Real>(
    fp: &FloorParams,
    geo: &FloorGeometry,
    dt: R,
    z: R,
    vel: [R; 3],
    omega: [R; 3],
) -> R::Mask {
    let reach = k::<R>(geo.reach);
    let sweep = dt * (vel[2].abs() + reach * (omega[0].abs() + omega[1].abs() + omega[2].abs()));
    let lowest_gap = z - reach - k(fp.margin) + k(fp.rest_penetration);
    R::mask_not(lowest_gap.gt(sweep))
}

/// Contact count of lane `l` after a step that ends at height `z` with orientation `q`.
#[inline(always)]
fn lane_contact(fp: &FloorParams, geo: &FloorGeometry, z: f64, q: [f64; 4], loaded: u32) -> u32 {
    if loaded > 0 || z < geo.reach + fp.margin {
        floor::count(fp, geo, z, world_z_row(q), loaded)
    } else {
        0
    }
}

/// `n` physics steps in a PYB mode: the env's force model (`_physics`, `_groundEffect`,
/// `_drag`, `_downwash`) and one `btMultiBody` step each, in Bullet's arithmetic.
///
/// `GND`, `DRAG`: the mode has ground effect, drag. `FRESH`: drag and downwash act along the
/// current orientation (`PybGndDragDw`, whose `_groundEffect` refreshes Bullet's link cache)
/// instead of the one-step-old one. Downwash is applied when `downwash` is `Some`.
#[inline(always)]
fn run_pyb<R: Real, const GND: bool, const DRAG: bool, const FRESH: bool>(
    c: &[&Consts],
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState],
    rpm: &[[f64; 4]],
    n: u32,
    downwash: Option<R>,
    extras: Extras<'_>,
) {
    let kc = Splat::<R>::new(c);
    let dt = kc.dt;
    // Per-lane constants of the held RPMs: thrusts, yaw torque, drag speed sums (drag uses
    // the RPMs of the previous physics step: `last_rpm` first, then `rpm`).
    let mut f = [R::splat(0.0); 4];
    let mut tz = R::splat(0.0);
    let mut k_rot = R::splat(0.0);
    let mut k_held = R::splat(0.0);
    for l in 0..R::LANES {
        let (fl, tl) = rotor_forces(c[l], &rpm[l]);
        set_lane(&mut f, l, fl);
        tz.set(l, -tl[0] + tl[1] - tl[2] + tl[3]);
        if DRAG {
            k_rot.set(l, drag_speed_sum(&s[l].last_rpm));
            k_held.set(l, drag_speed_sum(&rpm[l]));
        }
    }
    // Rotor model: the actual speeds (rotor i of every lane in `speed[i]`), from those of the
    // last physics step.
    let motor = extras.motor.map(|m| LaneMotor::<R>::new(m, c));
    let mut speed: [R; 4] = gather(s, |d| d.last_rpm);
    let mut held = [R::splat(0.0); 4];
    for l in 0..R::LANES {
        set_lane(&mut held, l, rpm[l]);
    }
    let ext: Option<[R; 3]> = extras
        .force
        .map(|e| std::array::from_fn(|i| R::from_fn(|l| e[l][i])));
    let mut pos: [R; 3] = gather(s, |d| d.pos);
    let mut q: [R; 4] = gather(s, |d| d.quat);
    let mut v: [R; 3] = gather(s, |d| d.vel);
    let mut w: [R; 3] = gather(s, |d| d.ang_vel);
    let mut prev_q: [R; 4] = gather(s, |d| d.prev_quat);
    // Bullet's cached link rotation R(q_{n−1}): only `PybDrag` needs all of it, the other
    // modes only its z column (the same numbers as the column of the full matrix).
    let full_lag = DRAG && !FRESH;
    let mut r_lag: Mat<R> = if full_lag {
        rotation(prev_q)
    } else {
        [[R::splat(0.0); 3]; 3]
    };
    let mut e_lag = if full_lag {
        col_z(&r_lag)
    } else {
        body_z_axis(prev_q)
    };
    let mut contact = [0u32; MAX_LANES];
    for _ in 0..n {
        if let Some(m) = &motor {
            speed = m.advance(speed, &held);
            (f, tz) = m.forces(&speed);
        }
        let r = rotation(q);

        // World forces on links 0..3 (props) and 4 (centre of mass); world torque on link 4.
        let mut link_f = [[R::splat(0.0); 3]; 4];
        for i in 0..4 {
            link_f[i] = [e_lag[0] * f[i], e_lag[1] * f[i], e_lag[2] * f[i]];
        }
        let tau4 = [e_lag[0] * tz, e_lag[1] * tz, e_lag[2] * tz];
        let mut f4: Option<[R; 3]> = None;
        if GND {
            let on = ground_effect_mask(q);
            if R::mask_any(on) {
                let ez = col_z(&r);
                for i in 0..4 {
                    let h = (pos[2] + quat_rotate_z(q, kc.prop_pos[i])).max(kc.gnd_clip);
                    let a = kc.prop_radius / (k::<R>(4.0) * h);
                    let g = f[i] * kc.gnd_coeff * (a * a);
                    for kk in 0..3 {
                        link_f[i][kk] = R::select(on, link_f[i][kk] + ez[kk] * g, link_f[i][kk]);
                    }
                }
            }
        }
        if DRAG {
            let d = [
                kc.drag[0] * k_rot * v[0],
                kc.drag[1] * k_rot * v[1],
                kc.drag[2] * k_rot * v[2],
            ];
            // The env rotates with the orientation it reads back from PyBullet.
            let br = rotation(quat_of_matrix(&r));
            // np.dot(base_rot.T, d) as OpenBLAS' dgemv forms it: fused multiply-add chains.
            let body = [
                br[2][0].mul_add(d[2], br[1][0].mul_add(d[1], br[0][0] * d[0])),
                br[2][1].mul_add(d[2], br[1][1].mul_add(d[1], br[0][1] * d[0])),
                br[2][2].mul_add(d[2], br[1][2].mul_add(d[1], br[0][2] * d[0])),
            ];
            f4 = Some(if FRESH {
                mat_vec(&r, body)
            } else {
                mat_vec(&r_lag, body)
            });
        }
        if let Some(d) = downwash {
            let dir = if FRESH { col_z(&r) } else { e_lag };
            let wd = [dir[0] * d, dir[1] * d, dir[2] * d];
            f4 = Some(match f4 {
                Some(a) => [a[0] + wd[0], a[1] + wd[1], a[2] + wd[2]],
                None => wd,
            });
        }
        if let Some(e) = ext {
            // Wind: an external force at the centre of mass, world frame.
            f4 = Some(match f4 {
                Some(a) => [a[0] + e[0], a[1] + e[1], a[2] + e[2]],
                None => e,
            });
        }

        // Articulated-body bias force of the base, base frame (btMultiBody, free base,
        // massless fixed child links): own terms, then links 4, 3, 2, 1, 0.
        let wb = mat_t_vec(&r, w);
        let vb = mat_t_vec(&r, v);
        let damping = k::<R>(BULLET_DAMPING);
        let c_ang = damping + damping * safe_norm(wb);
        let c_lin = damping + damping * safe_norm(vb);
        let jw = [
            kc.inertia[0] * wb[0],
            kc.inertia[1] * wb[1],
            kc.inertia[2] * wb[2],
        ];
        let gyro = cross(wb, jw);
        let wxv = cross(wb, vb);
        let gz = kc.gravity_force_z;
        let mut lin = [R::splat(0.0); 3];
        let mut ang = [R::splat(0.0); 3];
        for j in 0..3 {
            lin[j] = (-(r[2][j] * gz) + (kc.mass * vb[j]) * c_lin) + kc.mass * wxv[j];
            ang[j] = jw[j] * c_ang + gyro[j];
        }
        // Link 4 (at the COM: no moment arm).
        let l4 = match f4 {
            Some(f) => neg_rt(&r, f),
            None => [R::splat(0.0); 3],
        };
        let a4 = neg_rt(&r, tau4);
        for j in 0..3 {
            lin[j] = lin[j] + l4[j];
            ang[j] = ang[j] + a4[j];
        }
        for i in (0..4).rev() {
            let li = neg_rt(&r, link_f[i]);
            let ai = cross(kc.prop_pos[i], li);
            for j in 0..3 {
                lin[j] = lin[j] + li[j];
                ang[j] = ang[j] + ai[j];
            }
        }
        // Accelerations: spatial → classical (+ ω × v), base → world.
        let alpha_b = [
            -(kc.inv_inertia_bt[0] * ang[0]),
            -(kc.inv_inertia_bt[1] * ang[1]),
            -(kc.inv_inertia_bt[2] * ang[2]),
        ];
        let acc_b = [
            -(kc.inv_mass_bt * lin[0]) + wxv[0],
            -(kc.inv_mass_bt * lin[1]) + wxv[1],
            -(kc.inv_mass_bt * lin[2]) + wxv[2],
        ];
        let alpha = mat_vec(&r, alpha_b);
        let acc = mat_vec(&r, acc_b);
        w = clamp_velocity([
            w[0] + alpha[0] * dt,
            w[1] + alpha[1] * dt,
            w[2] + alpha[2] * dt,
        ]);
        v = clamp_velocity([v[0] + acc[0] * dt, v[1] + acc[1] * dt, v[2] + acc[2] * dt]);

        // Floor: lanes that can reach it, one by one.
        let mut loaded = [0u32; MAX_LANES];
        if let Some(fp) = floor {
            let near = floor_near(fp, geo, dt, pos[2], v, w);
            if R::mask_any(near) {
                for l in 0..R::LANES {
                    if R::mask_get(near, l) {
                        let rl = r.map(|row| lane(&row, l));
                        let body = Body {
                            pos: lane(&pos, l),
                            rot: &rl,
                            inv_mass: c[l].inv_mass,
                            inv_inertia: c[l].inv_inertia_np,
                        };
                        let (mut vl, mut wl) = (lane(&v, l), lane(&w, l));
                        let t = floor::solve(fp, geo, &body, &mut vl, &mut wl, c[l].dt);
                        if t > 0 {
                            vl = clamp_velocity(vl);
                            wl = clamp_velocity(wl);
                        }
                        set_lane(&mut v, l, vl);
                        set_lane(&mut w, l, wl);
                        loaded[l] = t;
                    }
                }
            }
        }

        pos = [pos[0] + dt * v[0], pos[1] + dt * v[1], pos[2] + dt * v[2]];
        let q_new = bullet_integrate_quat(q, w, &kc.quat);
        if let Some(fp) = floor {
            let low = pos[2].lt(k(geo.reach + fp.margin));
            for l in 0..R::LANES {
                if loaded[l] > 0 || R::mask_get(low, l) {
                    let z = pos[2].get(l);
                    let t = lane_contact(fp, geo, z, lane(&q_new, l), loaded[l]);
                    contact[l] = contact[l].max(t);
                }
            }
        }
        prev_q = q;
        q = q_new;
        e_lag = col_z(&r);
        if full_lag {
            r_lag = r;
        }
        if DRAG {
            if motor.is_some() {
                for l in 0..R::LANES {
                    k_rot.set(l, drag_speed_sum(&lane(&speed, l)));
                }
            } else {
                k_rot = k_held;
            }
        }
    }
    for (l, d) in s.iter_mut().enumerate() {
        d.contact = contact[l];
        d.prev_quat = lane(&prev_q, l);
        d.quat = lane(&q, l);
        d.pos = lane(&pos, l);
        d.vel = lane(&v, l);
        d.ang_vel = lane(&w, l);
        d.last_rpm = if motor.is_some() {
            lane(&speed, l)
        } else {
            rpm[l]
        };
    }
}

/// The rotor models of a call's lanes ([`MotorStep`] per lane, `None`: the command acts at
/// once), applied to all lanes at a time: each lane gets exactly [`MotorStep::advance`] and
/// [`rotor_forces`] of its own model (the same operations in the same order, selected per
/// lane), without moving speeds and forces between lanes and scalars on every step.
struct LaneMotor<R: Real> {
    /// Lanes with a rotor model.
    on: R::Mask,
    /// Lanes whose model limits the rate (finite `max_step`).
    limited: R::Mask,
    /// Every lane has a model and none limits the rate.
    lag_only: bool,
    keep: R,
    max_step: R,
    kf: R,
    km: R,
}

impl<R: Real> LaneMotor<R> {
    #[inline(always)]
    fn new(m: &[Option<MotorStep>], c: &[&Consts]) -> Self {
        let mask = |f: &dyn Fn(usize) -> bool| {
            R::from_fn(|l| if f(l) { 1.0 } else { 0.0 }).gt(R::splat(0.5))
        };
        Self {
            on: mask(&|l| m[l].is_some()),
            limited: mask(&|l| m[l].is_some_and(|m| m.max_step.is_finite())),
            lag_only: m[..R::LANES]
                .iter()
                .all(|m| m.is_some_and(|m| !m.max_step.is_finite())),
            keep: R::from_fn(|l| m[l].map_or(0.0, |m| m.keep)),
            max_step: R::from_fn(|l| m[l].map_or(0.0, |m| m.max_step)),
            kf: R::from_fn(|l| c[l].kf),
            km: R::from_fn(|l| c[l].km),
        }
    }

    /// [`MotorStep::advance`] per lane; lanes without a model take the command `u`.
    #[inline(always)]
    fn advance(&self, w: [R; 4], u: &[R; 4]) -> [R; 4] {
        // A plain loop: `array::from_fn` here was left as a call per rotor.
        let mut out = w;
        if self.lag_only {
            // Every lane lags without a rate limit (the common case): no selects.
            for i in 0..4 {
                out[i] = u[i] + (w[i] - u[i]) * self.keep;
            }
            return out;
        }
        let lo = -self.max_step;
        for i in 0..4 {
            let lagged = u[i] + (w[i] - u[i]) * self.keep;
            // `f64::clamp(x, -m, m)`: below first, then above; NaN stays NaN.
            let x = lagged - w[i];
            let x = R::select(x.lt(lo), lo, x);
            let x = R::select(x.gt(self.max_step), self.max_step, x);
            let next = R::select(self.limited, w[i] + x, lagged);
            out[i] = R::select(self.on, next, u[i]);
        }
        out
    }

    /// [`rotor_forces`] of every lane and its yaw torque −t₀ + t₁ − t₂ + t₃.
    #[inline(always)]
    fn forces(&self, w: &[R; 4]) -> ([R; 4], R) {
        let mut f = [R::splat(0.0); 4];
        let mut t = [R::splat(0.0); 4];
        for i in 0..4 {
            let w2 = w[i] * w[i];
            f[i] = w2 * self.kf;
            t[i] = w2 * self.km;
        }
        (f, -t[0] + t[1] - t[2] + t[3])
    }
}

/// `n` physics steps in DYN: gym-pybullet-drones' `_dynamics`, in NumPy's arithmetic.
#[inline(never)] // DYN keeps the baseline kernel (see `run`): not copied into the AVX2 one.
fn run_dyn<R: Real>(
    c: &[&Consts],
    floor: Option<&FloorParams>,
    geo: &FloorGeometry,
    s: &mut [DroneState],
    rpm: &[[f64; 4]],
    n: u32,
    extras: Extras<'_>,
) {
    let kc = Splat::<R>::new(c);
    let dt = kc.dt;
    // Total thrust and body torques of the held RPMs.
    let mut thrust = R::splat(0.0);
    let mut torque = [R::splat(0.0); 3];
    let set_rotors = |thrust: &mut R, torque: &mut [R; 3], l: usize, rpm: &[f64; 4]| {
        let (f, t) = rotor_forces(c[l], rpm);
        thrust.set(l, f[0] + f[1] + f[2] + f[3]);
        set_lane(
            torque,
            l,
            [
                (-f[0] - f[1] + f[2] + f[3]) * c[l].arm_dyn,
                (-f[0] + f[1] + f[2] - f[3]) * c[l].arm_dyn,
                -t[0] + t[1] - t[2] + t[3],
            ],
        );
    };
    for l in 0..R::LANES {
        set_rotors(&mut thrust, &mut torque, l, &rpm[l]);
    }
    let motor = extras.motor;
    let mut speed = [[0.0; 4]; MAX_LANES];
    for l in 0..R::LANES {
        speed[l] = s[l].last_rpm;
    }
    let ext: Option<[R; 3]> = extras
        .force
        .map(|e| std::array::from_fn(|i| R::from_fn(|l| e[l][i])));
    let mut pos: [R; 3] = gather(s, |d| d.pos);
    let mut q: [R; 4] = gather(s, |d| d.quat);
    let mut v: [R; 3] = gather(s, |d| d.vel);
    let mut wb: [R; 3] = gather(s, |d| d.body_rates);
    let mut prev_q = q;
    let mut r_prev = [[R::splat(0.0); 3]; 3];
    let mut contact = [0u32; MAX_LANES];
    for _ in 0..n {
        if let Some(motors) = motor {
            for l in 0..R::LANES {
                let Some(m) = motors[l] else {
                    speed[l] = rpm[l];
                    continue;
                };
                speed[l] = m.advance(speed[l], &rpm[l]);
                set_rotors(&mut thrust, &mut torque, l, &speed[l]);
            }
        }
        let r = rotation(q);
        let mut force = [
            r[0][2] * thrust,
            r[1][2] * thrust,
            r[2][2] * thrust - kc.weight,
        ];
        if let Some(e) = ext {
            // Wind: an external force at the centre of mass, world frame.
            force = [force[0] + e[0], force[1] + e[1], force[2] + e[2]];
        }
        let jw = [
            kc.inertia[0] * wb[0],
            kc.inertia[1] * wb[1],
            kc.inertia[2] * wb[2],
        ];
        let gyro = cross(wb, jw);
        let tau = [
            torque[0] - gyro[0],
            torque[1] - gyro[1],
            torque[2] - gyro[2],
        ];
        v = [
            v[0] + dt * (force[0] / kc.mass),
            v[1] + dt * (force[1] / kc.mass),
            v[2] + dt * (force[2] / kc.mass),
        ];
        let mut wb_new = [
            wb[0] + dt * (kc.inv_inertia_np[0] * tau[0]),
            wb[1] + dt * (kc.inv_inertia_np[1] * tau[1]),
            wb[2] + dt * (kc.inv_inertia_np[2] * tau[2]),
        ];

        let mut loaded = [0u32; MAX_LANES];
        if let Some(fp) = floor {
            // The contact solver works with the world angular velocity.
            let w = mat_vec(&r, wb_new);
            let near = floor_near(fp, geo, dt, pos[2], v, w);
            for l in 0..R::LANES {
                if R::mask_get(near, l) {
                    let rl = r.map(|row| lane(&row, l));
                    let body = Body {
                        pos: lane(&pos, l),
                        rot: &rl,
                        inv_mass: c[l].inv_mass,
                        inv_inertia: c[l].inv_inertia_np,
                    };
                    let (mut vl, mut wl) = (lane(&v, l), lane(&w, l));
                    let t = floor::solve(fp, geo, &body, &mut vl, &mut wl, c[l].dt);
                    set_lane(&mut v, l, vl);
                    if t > 0 {
                        set_lane(&mut wb_new, l, mat_t_vec(&rl, wl));
                    }
                    loaded[l] = t;
                }
            }
        }

        pos = [pos[0] + dt * v[0], pos[1] + dt * v[1], pos[2] + dt * v[2]];
        let q_new = reported(dyn_integrate_quat(q, wb_new, dt));
        if let Some(fp) = floor {
            let low = pos[2].lt(k(geo.reach + fp.margin));
            for l in 0..R::LANES {
                if loaded[l] > 0 || R::mask_get(low, l) {
                    let z = pos[2].get(l);
                    let t = lane_contact(fp, geo, z, lane(&q_new, l), loaded[l]);
                    contact[l] = contact[l].max(t);
                }
            }
        }
        r_prev = r;
        prev_q = q;
        q = q_new;
        wb = wb_new;
    }
    // The env reports R(q before the step) · ω_body.
    let ang_vel = mat_vec(&r_prev, wb);
    for (l, d) in s.iter_mut().enumerate() {
        d.contact = contact[l];
        d.ang_vel = lane(&ang_vel, l);
        d.body_rates = lane(&wb, l);
        d.prev_quat = lane(&prev_q, l);
        d.quat = lane(&q, l);
        d.pos = lane(&pos, l);
        d.vel = lane(&v, l);
        d.last_rpm = if motor.is_some() { speed[l] } else { rpm[l] };
    }
}
