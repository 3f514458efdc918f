//! Floor contact: inelastic, speculative, Coulomb friction, projected Gauss–Seidel over the
//! vertices of the collision prism. See the crate docs ("Floor") for the model.

use crate::config::{FloorParams, FLOOR_RIM_SEGMENTS};
use crate::math::mat_vec;

/// Number of vertices of the collision prism (two rims).
pub(crate) const NUM_VERTICES: usize = 2 * FLOOR_RIM_SEGMENTS;

/// Collision geometry precomputed from the airframe.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FloorGeometry {
    /// Prism vertices in the body frame, m: 32-gon of the collision radius, first vertex on
    /// +y, at z = ±h/2.
    pub vertices: [[f64; 3]; NUM_VERTICES],
    /// Largest vertex distance from the centre of mass, m.
    pub reach: f64,
    /// Rim radius and half height of the prism, m (for [`FloorGeometry::lowest_bound`]).
    radius: f64,
    half_height: f64,
}

impl FloorGeometry {
    pub fn new(radius: f64, height: f64) -> Self {
        let mut vertices = [[0.0; 3]; NUM_VERTICES];
        for i in 0..FLOOR_RIM_SEGMENTS {
            let a = 2.0 * std::f64::consts::PI * i as f64 / FLOOR_RIM_SEGMENTS as f64;
            let (x, y) = (-radius * a.sin(), radius * a.cos());
            vertices[i] = [x, y, -0.5 * height];
            vertices[i + FLOOR_RIM_SEGMENTS] = [x, y, 0.5 * height];
        }
        Self {
            vertices,
            reach: (radius * radius + 0.25 * height * height).sqrt(),
            // Magnitudes: the vertices are the same for a negative radius or height.
            radius: radius.abs(),
            half_height: 0.5 * height.abs(),
        }
    }

    /// A lower bound of every vertex's height offset `rz_row · vertex` for the third row
    /// `rz_row` of the rotation, minus a slack far above the rounding of either side: the rim
    /// is a polygon inscribed in the circle of the radius, whose lowest point is −radius ·
    /// |(r20, r21)|.
    #[inline(always)]
    fn lowest_bound(&self, rz_row: [f64; 3]) -> f64 {
        const SLACK: f64 = 1e-9;
        let tilt = (rz_row[0] * rz_row[0] + rz_row[1] * rz_row[1]).sqrt();
        -self.radius * tilt - self.half_height * rz_row[2].abs() - SLACK
    }
}

/// Largest number of contact points solved per step (a Bullet contact manifold holds 4).
const MANIFOLD: usize = 4;

/// Up to four candidates spanning the largest support area, as Bullet's contact manifold
/// keeps them: the deepest vertex, the one farthest from it (horizontally), the one making the
/// largest triangle with those two, and the one farthest on the other side of their line.
fn select_manifold(cand: &[([f64; 3], f64)]) -> [Option<usize>; MANIFOLD] {
    let mut out = [None; MANIFOLD];
    let mut i1 = 0;
    for (i, c) in cand.iter().enumerate() {
        if c.1 < cand[i1].1 {
            i1 = i;
        }
    }
    out[0] = Some(i1);
    let p1 = cand[i1].0;
    let d2 = |a: [f64; 3], b: [f64; 3]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let (mut i2, mut best) = (i1, 0.0);
    for (i, c) in cand.iter().enumerate() {
        let d = d2(c.0, p1);
        if d > best {
            (i2, best) = (i, d);
        }
    }
    const TINY: f64 = 1e-12;
    if best <= TINY {
        return out;
    }
    out[1] = Some(i2);
    let p2 = cand[i2].0;
    let side = |p: [f64; 3]| (p2[0] - p1[0]) * (p[1] - p1[1]) - (p2[1] - p1[1]) * (p[0] - p1[0]);
    let (mut i3, mut a3) = (i1, 0.0);
    for (i, c) in cand.iter().enumerate() {
        let a = side(c.0).abs();
        if a > a3 {
            (i3, a3) = (i, a);
        }
    }
    if a3 <= TINY {
        return out;
    }
    out[2] = Some(i3);
    let s3 = side(cand[i3].0).signum();
    let (mut i4, mut a4) = (i1, 0.0);
    for (i, c) in cand.iter().enumerate() {
        let a = -s3 * side(c.0);
        if a > a4 {
            (i4, a4) = (i, a);
        }
    }
    if a4 > TINY {
        out[3] = Some(i4);
    }
    out
}

/// Rigid-body data the solver needs.
pub(crate) struct Body<'a> {
    pub pos: [f64; 3],
    /// Rotation body → world at the start of the step.
    pub rot: &'a [[f64; 3]; 3],
    pub inv_mass: f64,
    /// 1 / (Jxx, Jyy, Jzz).
    pub inv_inertia: [f64; 3],
}

#[derive(Clone, Copy)]
struct Point {
    /// Vertex offset from the COM, world frame.
    r: [f64; 3],
    /// Required normal velocity of the vertex after the solve, m/s.
    target: f64,
    /// Angular velocity change per unit impulse along world z, x, y.
    wn: [f64; 3],
    wx: [f64; 3],
    wy: [f64; 3],
    /// Inverse effective masses along z, x, y.
    kn: f64,
    kx: f64,
    ky: f64,
    /// Accumulated impulses (normal, tangential x, y), N s.
    ln: f64,
    lx: f64,
    ly: f64,
}

const ZERO: Point = Point {
    r: [0.0; 3],
    target: 0.0,
    wn: [0.0; 3],
    wx: [0.0; 3],
    wy: [0.0; 3],
    kn: 0.0,
    kx: 0.0,
    ky: 0.0,
    ln: 0.0,
    lx: 0.0,
    ly: 0.0,
};

/// Corrects the post-force velocities `vel`, `omega` (world frame) so that no vertex of the
/// collision prism ends the step (after `pos += dt vel` and the orientation update) deeper
/// than `rest_penetration` inside the margin shell of the floor, with Coulomb friction.
/// Returns the number of vertices that carried a normal impulse (0 if none was close).
#[inline]
pub(crate) fn solve(
    fp: &FloorParams,
    geo: &FloorGeometry,
    body: &Body<'_>,
    vel: &mut [f64; 3],
    omega: &mut [f64; 3],
    dt: f64,
) -> u32 {
    // Fast rejection: no vertex can reach the floor during this step.
    let sweep =
        dt * (vel[2].abs() + geo.reach * (omega[0].abs() + omega[1].abs() + omega[2].abs()));
    let lowest_gap = body.pos[2] - geo.reach - fp.margin + fp.rest_penetration;
    if lowest_gap > sweep {
        return 0;
    }
    solve_near::<true>(fp, geo, body, vel, omega, dt, sweep).0
}

/// The solve of [`solve`] for a body near the floor: (contact count, sweeps run).
/// `FIXED_POINT_EXIT`: stop the sweeps at an exact fixed point (always, outside the test that
/// checks that this changes nothing).
#[inline(never)]
fn solve_near<const FIXED_POINT_EXIT: bool>(
    fp: &FloorParams,
    geo: &FloorGeometry,
    body: &Body<'_>,
    vel: &mut [f64; 3],
    omega: &mut [f64; 3],
    dt: f64,
    sweep: f64,
) -> (u32, u32) {
    let r = body.rot;
    // The sphere of `reach` came close; the prism at this attitude may not (no candidate).
    if body.pos[2] + geo.lowest_bound(r[2]) - fp.margin + fp.rest_penetration >= sweep {
        return (0, 0);
    }
    // World inverse inertia R J⁻¹ Rᵀ.
    let mut iw = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            iw[i][j] = r[i][0] * body.inv_inertia[0] * r[j][0]
                + r[i][1] * body.inv_inertia[1] * r[j][1]
                + r[i][2] * body.inv_inertia[2] * r[j][2];
        }
    }
    let response = |c: [f64; 3]| -> ([f64; 3], f64) {
        let w = mat_vec(&iw, c);
        (
            w,
            1.0 / (body.inv_mass + c[0] * w[0] + c[1] * w[1] + c[2] * w[2]),
        )
    };

    // Candidate vertices: those that could reach the floor during this step.
    let mut cand = [([0.0; 3], 0.0); NUM_VERTICES];
    let mut nc = 0;
    for v in &geo.vertices {
        let rz = r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2];
        // Gap of the margin-expanded vertex above the allowed resting depth.
        let gap = body.pos[2] + rz - fp.margin + fp.rest_penetration;
        if gap < sweep {
            let rw = [
                r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
                r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
                rz,
            ];
            cand[nc] = (rw, gap);
            nc += 1;
        }
    }
    if nc == 0 {
        return (0, 0);
    }
    let chosen = select_manifold(&cand[..nc]);

    let mut pts = [ZERO; MANIFOLD];
    let mut n = 0;
    for &i in chosen.iter().flatten() {
        let (rw, gap) = cand[i];
        let p = &mut pts[n];
        p.r = rw;
        // Speculative: may close the gap but not cross it; if already too deep, push out by
        // the fraction erp of the excess per step.
        p.target = if gap >= 0.0 {
            -gap / dt
        } else {
            -fp.erp * gap / dt
        };
        // r × e_z, r × e_x, r × e_y.
        (p.wn, p.kn) = response([rw[1], -rw[0], 0.0]);
        (p.wx, p.kx) = response([0.0, rw[2], -rw[1]]);
        (p.wy, p.ky) = response([-rw[2], 0.0, rw[0]]);
        n += 1;
    }
    let pts = &mut pts[..n];
    let (mut v, mut w) = (*vel, *omega);
    // A sweep is a function of (v, w, the accumulated impulses) only: once one leaves them
    // bit for bit unchanged, every later sweep would too, so the rest are skipped.
    let mut before = sweep_bits(v, w, pts);
    let mut sweeps = 0;
    for _ in 0..fp.iterations {
        sweeps += 1;
        for p in pts.iter_mut() {
            let r = p.r;
            // Normal: vertex velocity along z must reach `target`; impulse only pushes.
            let vn = v[2] + (w[0] * r[1] - w[1] * r[0]);
            let ln = (p.ln + (p.target - vn) * p.kn).max(0.0);
            let d = ln - p.ln;
            p.ln = ln;
            v[2] += d * body.inv_mass;
            for k in 0..3 {
                w[k] += p.wn[k] * d;
            }
            // Friction: drive the tangential vertex velocity to zero inside the cone.
            let vx = v[0] + (w[1] * r[2] - w[2] * r[1]);
            let vy = v[1] + (w[2] * r[0] - w[0] * r[2]);
            let mut lx = p.lx - vx * p.kx;
            let mut ly = p.ly - vy * p.ky;
            let limit = fp.friction * p.ln;
            let mag2 = lx * lx + ly * ly;
            if mag2 > limit * limit {
                let s = if mag2 > 0.0 { limit / mag2.sqrt() } else { 0.0 };
                lx *= s;
                ly *= s;
            }
            let (dx, dy) = (lx - p.lx, ly - p.ly);
            p.lx = lx;
            p.ly = ly;
            v[0] += dx * body.inv_mass;
            v[1] += dy * body.inv_mass;
            for k in 0..3 {
                w[k] += p.wx[k] * dx + p.wy[k] * dy;
            }
        }
        let after = sweep_bits(v, w, pts);
        if FIXED_POINT_EXIT && after == before {
            break;
        }
        before = after;
    }
    *vel = v;
    *omega = w;
    (pts.iter().filter(|p| p.ln > 0.0).count() as u32, sweeps)
}

/// The bits of everything a sweep of [`solve_near`] reads and writes: the velocities and
/// the accumulated impulses (bits, so that a fixed point is exact, signed zeros included).
#[inline(always)]
fn sweep_bits(v: [f64; 3], w: [f64; 3], pts: &[Point]) -> [u64; 6 + 3 * MANIFOLD] {
    let mut b = [0u64; 6 + 3 * MANIFOLD];
    for k in 0..3 {
        b[k] = v[k].to_bits();
        b[3 + k] = w[k].to_bits();
    }
    for (i, p) in pts.iter().enumerate() {
        b[6 + 3 * i] = p.ln.to_bits();
        b[7 + 3 * i] = p.lx.to_bits();
        b[8 + 3 * i] = p.ly.to_bits();
    }
    b
}

/// Contact count after a step: the larger of `loaded` (vertices that carried a normal impulse
/// during the step) and the number of vertices inside the margin shell (z < margin) at the
/// new pose (`pos_z`, third row `rz_row` of the new rotation), capped at `fp.max_contacts`.
#[inline]
pub(crate) fn count(
    fp: &FloorParams,
    geo: &FloorGeometry,
    pos_z: f64,
    rz_row: [f64; 3],
    loaded: u32,
) -> u32 {
    if loaded == 0 && pos_z + geo.lowest_bound(rz_row) - fp.margin >= 0.0 {
        return 0;
    }
    let mut n = 0u32;
    for v in &geo.vertices {
        let z = pos_z + (rz_row[0] * v[0] + rz_row[1] * v[1] + rz_row[2] * v[2]);
        if z - fp.margin < 0.0 {
            n += 1;
        }
    }
    n.max(loaded).min(fp.max_contacts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation;

    /// Deterministic pseudo-random numbers in [-1, 1) (no RNG crate in this crate).
    fn uniform(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    fn random_quat(state: &mut u64) -> [f64; 4] {
        let q: [f64; 4] = std::array::from_fn(|_| uniform(state));
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        q.map(|x| x / n)
    }

    #[test]
    fn lowest_bound_is_below_every_vertex_and_close_to_the_lowest() {
        let geo = FloorGeometry::new(0.06, 0.025);
        let mut state = 3;
        for _ in 0..2000 {
            let r = rotation(random_quat(&mut state));
            let lowest = geo
                .vertices
                .iter()
                .map(|v| r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2])
                .fold(f64::INFINITY, f64::min);
            let bound = geo.lowest_bound(r[2]);
            // Below every vertex; above the lowest by at most the 32-gon's sag (r (1 − cos
            // π/32) ≈ 0.3 mm) and the slack: a bound that prunes.
            assert!(bound <= lowest, "{bound} > {lowest}");
            assert!(lowest - bound < 3e-4, "{bound} far below {lowest}");
        }
    }

    #[test]
    fn stopping_at_the_fixed_point_changes_no_bit() {
        let fp = FloorParams::default();
        let geo = FloorGeometry::new(0.06, 0.025);
        let mut state = 11;
        let (mut stopped_early, mut in_contact) = (0, 0);
        for case in 0..3000 {
            let q = if case % 3 == 0 {
                [0.0, 0.0, 0.0, 1.0]
            } else {
                random_quat(&mut state)
            };
            let rot = rotation(q);
            let body = Body {
                pos: [0.0, 0.0, 0.0125 + 0.03 * uniform(&mut state).abs()],
                rot: &rot,
                inv_mass: 1.0 / 0.027,
                inv_inertia: [1.0 / 1.4e-5, 1.0 / 1.4e-5, 1.0 / 2.17e-5],
            };
            let vel: [f64; 3] = std::array::from_fn(|_| 0.5 * uniform(&mut state));
            let omega: [f64; 3] = std::array::from_fn(|_| 3.0 * uniform(&mut state));
            let dt = 1.0 / 240.0;
            let sweep = 1.0;
            let (mut v1, mut w1, mut v2, mut w2) = (vel, omega, vel, omega);
            let (a, sweeps) = solve_near::<true>(&fp, &geo, &body, &mut v1, &mut w1, dt, sweep);
            let (b, all) = solve_near::<false>(&fp, &geo, &body, &mut v2, &mut w2, dt, sweep);
            let bits = |x: [f64; 3]| x.map(f64::to_bits);
            assert_eq!(
                (a, bits(v1), bits(w1)),
                (b, bits(v2), bits(w2)),
                "case {case}"
            );
            if a > 0 {
                in_contact += 1;
                if sweeps < all {
                    stopped_early += 1;
                }
            }
        }
        // The comparison covers contacts solved to the end and contacts stopped early.
        assert!(
            in_contact > 500 && stopped_early > 100 && stopped_early < in_contact,
            "{in_contact} in contact, {stopped_early} of them stopped early"
        );
    }
}
