//! Quaternion and rotation helpers with PyBullet's exact formulas.
//!
//! Quaternions are `[x, y, z, w]` (scalar last, PyBullet order) and rotate body vectors into the
//! world frame.
//!
//! The helpers the physics kernels use are generic over [`Real`] (one drone or several lanes,
//! with identical arithmetic); the public functions are their `f64` instances.

use crate::lanes::{k, Real};

/// Quaternion `[x, y, z, w]` from roll, pitch, yaw in rad, as PyBullet's
/// `getQuaternionFromEuler` (R = Rz(yaw) · Ry(pitch) · Rx(roll), then normalised).
///
/// ```
/// use cppo_dynamics::quat_from_rpy;
/// assert_eq!(quat_from_rpy([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0, 1.0]);
/// ```
pub fn quat_from_rpy(rpy: [f64; 3]) -> [f64; 4] {
    let (phi, the, psi) = (rpy[0] / 2.0, rpy[1] / 2.0, rpy[2] / 2.0);
    let (sp, cp) = (phi.sin(), phi.cos());
    let (st, ct) = (the.sin(), the.cos());
    let (ss, cs) = (psi.sin(), psi.cos());
    let q = [
        sp * ct * cs - cp * st * ss,
        cp * st * cs + sp * ct * ss,
        cp * ct * ss - sp * st * cs,
        cp * ct * cs + sp * st * ss,
    ];
    let len = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / len, q[1] / len, q[2] / len, q[3] / len]
}

/// Roll, pitch, yaw in rad from a quaternion `[x, y, z, w]`, exactly PyBullet's
/// `getEulerFromQuaternion` (pybullet 3.2.7), including its gimbal-lock branches at
/// |2(wy − xz)| ≥ 0.99999.
///
/// ```
/// use cppo_dynamics::{euler_from_quat, quat_from_rpy};
/// let rpy = euler_from_quat(quat_from_rpy([0.1, -0.2, 0.3]));
/// assert!((rpy[0] - 0.1).abs() < 1e-15 && (rpy[1] + 0.2).abs() < 1e-15);
/// // As PyBullet: the identity reports pitch = -0.0.
/// assert!(euler_from_quat([0.0, 0.0, 0.0, 1.0])[1].is_sign_negative());
/// ```
pub fn euler_from_quat(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let sqx = x * x;
    let sqy = y * y;
    let sqz = z * z;
    let squ = w * w;
    let sarg = -2.0 * (x * z - w * y);
    if sarg <= -0.99999 {
        [0.0, -0.5 * std::f64::consts::PI, 2.0 * x.atan2(-y)]
    } else if sarg >= 0.99999 {
        [0.0, 0.5 * std::f64::consts::PI, 2.0 * (-x).atan2(y)]
    } else {
        [
            (2.0 * (y * z + w * x)).atan2(squ - sqx - sqy + sqz),
            sarg.asin(),
            (2.0 * (x * y + w * z)).atan2(squ + sqx - sqy - sqz),
        ]
    }
}

/// Rotation matrix (row-major, body to world) of a quaternion `[x, y, z, w]`, with Bullet's
/// `btMatrix3x3::setRotation` formula (as PyBullet's `getMatrixFromQuaternion`; the quaternion
/// need not be unit: it is scaled by 2/|q|²).
#[inline]
pub fn rotation_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    rotation(q)
}

/// [`rotation_matrix`] lane by lane.
#[inline(always)]
pub(crate) fn rotation<R: Real>(q: [R; 4]) -> [[R; 3]; 3] {
    let [x, y, z, w] = q;
    let d = x * x + y * y + z * z + w * w;
    let s = k::<R>(2.0) / d;
    let (xs, ys, zs) = (x * s, y * s, z * s);
    let (wx, wy, wz) = (w * xs, w * ys, w * zs);
    let (xx, xy, xz) = (x * xs, x * ys, x * zs);
    let (yy, yz, zz) = (y * ys, y * zs, z * zs);
    let one = k::<R>(1.0);
    [
        [one - (yy + zz), xy - wz, xz + wy],
        [xy + wz, one - (xx + zz), yz - wx],
        [xz - wy, yz + wx, one - (xx + yy)],
    ]
}

/// Quaternion `[x, y, z, w]` of a rotation matrix, with Bullet's `btMatrix3x3::getRotation`
/// (w > 0 when the trace is positive, else the component of the largest diagonal entry is
/// positive).
#[inline]
pub fn quat_from_matrix(m: &[[f64; 3]; 3]) -> [f64; 4] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let mut t = [0.0; 4];
    if trace > 0.0 {
        let s = (trace + 1.0).sqrt();
        t[3] = s * 0.5;
        let s = 0.5 / s;
        t[0] = (m[2][1] - m[1][2]) * s;
        t[1] = (m[0][2] - m[2][0]) * s;
        t[2] = (m[1][0] - m[0][1]) * s;
    } else {
        let i = if m[0][0] < m[1][1] {
            if m[1][1] < m[2][2] {
                2
            } else {
                1
            }
        } else if m[0][0] < m[2][2] {
            2
        } else {
            0
        };
        let j = (i + 1) % 3;
        let k = (i + 2) % 3;
        let s = (m[i][i] - m[j][j] - m[k][k] + 1.0).sqrt();
        t[i] = s * 0.5;
        let s = 0.5 / s;
        t[3] = (m[k][j] - m[j][k]) * s;
        t[j] = (m[j][i] + m[i][j]) * s;
        t[k] = (m[k][i] + m[i][k]) * s;
    }
    t
}

/// The quaternion as PyBullet reports it (`getBasePositionAndOrientation`): Bullet converts
/// the stored orientation to a rotation matrix and back ([`rotation_matrix`], then
/// [`quat_from_matrix`]), which fixes the sign (so reported quaternions can jump between q and
/// −q) and can change the last bit.
#[inline]
pub fn reported_quat(q: [f64; 4]) -> [f64; 4] {
    quat_from_matrix(&rotation_matrix(q))
}

/// [`quat_from_matrix`] lane by lane: the positive-trace branch for every lane, the scalar
/// function for the lanes where the trace is not positive.
#[inline(always)]
pub(crate) fn quat_of_matrix<R: Real>(m: &[[R; 3]; 3]) -> [R; 4] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let s = (trace + k(1.0)).sqrt();
    let w = s * k(0.5);
    let s = k::<R>(0.5) / s;
    let mut t = [
        (m[2][1] - m[1][2]) * s,
        (m[0][2] - m[2][0]) * s,
        (m[1][0] - m[0][1]) * s,
        w,
    ];
    let fast = trace.gt(k(0.0));
    for l in 0..R::LANES {
        if !R::mask_get(fast, l) {
            let q = quat_from_matrix(&m.map(|row| row.map(|v| v.get(l))));
            for i in 0..4 {
                t[i].set(l, q[i]);
            }
        }
    }
    t
}

/// [`reported_quat`] lane by lane.
#[inline(always)]
pub(crate) fn reported<R: Real>(q: [R; 4]) -> [R; 4] {
    quat_of_matrix(&rotation(q))
}

/// Third column of [`rotation_matrix`] (the body z axis in the world frame).
#[inline(always)]
pub(crate) fn body_z_axis<R: Real>(q: [R; 4]) -> [R; 3] {
    let [x, y, z, w] = q;
    let d = x * x + y * y + z * z + w * w;
    let s = k::<R>(2.0) / d;
    let (xs, ys) = (x * s, y * s);
    [
        x * (z * s) + w * ys,
        y * (z * s) - w * xs,
        k::<R>(1.0) - (x * xs + y * ys),
    ]
}

/// Third row of [`rotation_matrix`] (world z of the body axes).
#[inline]
pub(crate) fn world_z_row(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let d = x * x + y * y + z * z + w * w;
    let s = 2.0 / d;
    let (xs, ys, zs) = (x * s, y * s, z * s);
    [x * zs - w * ys, y * zs + w * xs, 1.0 - (x * xs + y * ys)]
}

/// Normalise as `btQuaternion::normalize` (multiply by 1/|q|).
#[inline(always)]
pub(crate) fn normalize<R: Real>(q: [R; 4]) -> [R; 4] {
    let inv = k::<R>(1.0) / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv]
}

/// R v.
#[inline(always)]
pub(crate) fn mat_vec<R: Real>(r: &[[R; 3]; 3], v: [R; 3]) -> [R; 3] {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// Rᵀ v.
#[inline(always)]
pub(crate) fn mat_t_vec<R: Real>(r: &[[R; 3]; 3], v: [R; 3]) -> [R; 3] {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

/// a × b.
#[inline(always)]
pub(crate) fn cross<R: Real>(a: [R; 3], b: [R; 3]) -> [R; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// |v|.
#[inline(always)]
pub(crate) fn norm<R: Real>(v: [R; 3]) -> R {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Constants of [`bullet_integrate_quat`] for one time step dt, formed as Bullet forms them.
#[derive(Clone, Copy)]
pub(crate) struct QuatStep<R> {
    dt: R,
    /// 0.5 · (π/2) / dt: the capped |ω|, and the half angle it gives, cap · dt · 0.5.
    cap: R,
    cap_half_angle: R,
    /// 0.5 dt and dt³ · 0.020833333333: the Taylor form of the axis factor.
    half_dt: R,
    taylor: R,
}

impl<R: Real> QuatStep<R> {
    #[inline(always)]
    pub(crate) fn new(dt: f64) -> Self {
        let cap = 0.5 * std::f64::consts::FRAC_PI_2 / dt;
        Self {
            dt: k(dt),
            cap: k(cap),
            cap_half_angle: k(cap * dt * 0.5),
            half_dt: k(0.5 * dt),
            taylor: k((dt * dt * dt) * 0.020833333333),
        }
    }
}

/// Bullet's exponential-map orientation update of a free base (`btMultiBody::
/// stepPositionsMultiDof`): q ← normalise(δq ⊗ q) with δq = (ω̂ sin(|ω| dt/2), cos(|ω| dt/2)),
/// ω in the world frame; Taylor form of the axis factor below |ω| = 0.001 and the π/4 cap on
/// |ω| dt. The arithmetic follows Bullet's order (Bullet stores the conjugate quaternion; the
/// sign flips are exact). Both forms of the axis factor are computed and one is selected per
/// lane.
#[inline(always)]
pub(crate) fn bullet_integrate_quat<R: Real>(q: [R; 4], omega: [R; 3], c: &QuatStep<R>) -> [R; 4] {
    const ANGULAR_MOTION_THRESHOLD: f64 = 0.5 * std::f64::consts::FRAC_PI_2;
    let angle = norm(omega);
    let angle_dt = angle * c.dt;
    let capped = angle_dt.gt(k(ANGULAR_MOTION_THRESHOLD));
    let angle = R::select(capped, c.cap, angle);
    // Bullet writes the half angle as 0.5 * angle * dt (sine) and angle * dt * 0.5 (cosine):
    // the same number, as halving is exact (the sine is used only for angle >= 0.001, where
    // angle * dt > 2e-13 is far from subnormal; the cosine of a tiny argument is 1 either
    // way), so one argument serves both and the pair compiles to one `sincos` call. Uncapped,
    // angle * dt is the product just compared (one multiplication less on the dependency
    // chain); capped, the half angle is a constant.
    let half_angle = R::select(capped, c.cap_half_angle, angle_dt * k(0.5));
    let (sin, c_half) = half_angle.sin_cos();
    let taylor = c.half_dt - c.taylor * angle * angle;
    let f = R::select(angle.lt(k(0.001)), taylor, sin / angle);
    let (ax, ay, az) = (omega[0] * f, omega[1] * f, omega[2] * f);
    let c = c_half;
    let [x, y, z, w] = q;
    normalize([
        w * ax + x * c - y * az + z * ay,
        w * ay + y * c - z * ax + x * az,
        w * az + z * c - x * ay + y * ax,
        w * c - x * ax - y * ay - z * az,
    ])
}

/// gym-pybullet-drones' `_integrateQ` (DYN): q ← [cos θ I + (2/|ω|) sin θ · ½Ω(ω)] q with
/// θ = |ω| dt / 2, ω the body rates (right multiplication q ⊗ (ω, 0)); q unchanged when
/// `np.isclose(|ω|, 0)` (|ω| ≤ 1e-8). Not normalised here.
#[inline(always)]
pub(crate) fn dyn_integrate_quat<R: Real>(q: [R; 4], omega: [R; 3], dt: R) -> [R; 4] {
    let n = norm(omega);
    let still = n.le(k(1e-8));
    if R::LANES == 1 && R::mask_get(still, 0) {
        // One drone: a (predicted) branch, which keeps the test off the dependency chain.
        return q;
    }
    let [p, qq, r] = omega;
    let theta = n * dt / k(2.0);
    let (sin, c) = theta.sin_cos();
    let kk = k::<R>(2.0) / n * sin;
    let half = k::<R>(0.5);
    let (hp, hq, hr) = (kk * (half * p), kk * (half * qq), kk * (half * r));
    let [x, y, z, w] = q;
    let out = [
        c * x + hr * y - hq * z + hp * w,
        -hr * x + c * y + hp * z + hq * w,
        hq * x - hp * y + c * z + hr * w,
        -hp * x - hq * y - hr * z + c * w,
    ];
    std::array::from_fn(|i| R::select(still, q[i], out[i]))
}
