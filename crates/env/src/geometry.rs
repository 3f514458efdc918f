//! Static obstacles and exact point-to-surface distances.

use serde::{Deserialize, Serialize};

/// A static obstacle. All lengths in metres, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A ball.
    Sphere {
        /// Centre (m).
        center: [f64; 3],
        /// Radius (m).
        radius: f64,
    },
    /// An axis-aligned box.
    Box {
        /// Centre (m).
        center: [f64; 3],
        /// Half of the edge lengths along x, y, z (m).
        half_extents: [f64; 3],
    },
    /// A vertical cylinder standing on the floor, from z = 0 up to `height`.
    Cylinder {
        /// Axis position (x, y) (m).
        center_xy: [f64; 2],
        /// Radius (m).
        radius: f64,
        /// Height of the top face (m).
        height: f64,
    },
}

/// The nearest point of an obstacle's surface to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceQuery {
    /// Signed distance to the surface (m): positive outside, negative inside.
    pub distance: f64,
    /// Vector from the query point to the nearest surface point (m).
    pub to_surface: [f64; 3],
}

#[inline]
fn norm3(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Nearest point of a 2-D rectangle's boundary `[lo, hi]` (per axis) to `q` and the signed
/// distance; shared by the box (3 axes) and the cylinder (radial and vertical axes).
#[inline]
fn box_query<const D: usize>(q: [f64; D], lo: [f64; D], hi: [f64; D]) -> (f64, [f64; D]) {
    let mut inside = true;
    let mut clamped = q;
    for i in 0..D {
        if q[i] < lo[i] || q[i] > hi[i] {
            inside = false;
        }
        clamped[i] = q[i].clamp(lo[i], hi[i]);
    }
    if !inside {
        let mut d2 = 0.0;
        for i in 0..D {
            d2 += (clamped[i] - q[i]) * (clamped[i] - q[i]);
        }
        return (d2.sqrt(), clamped);
    }
    // Inside: the nearest face is the one with the smallest gap.
    let mut best = f64::INFINITY;
    let mut point = q;
    for i in 0..D {
        for (face, gap) in [(lo[i], q[i] - lo[i]), (hi[i], hi[i] - q[i])] {
            if gap < best {
                best = gap;
                point = q;
                point[i] = face;
            }
        }
    }
    (-best, point)
}

impl Obstacle {
    /// Signed distance from `p` to the surface and the vector to the nearest surface point.
    #[inline]
    pub fn query(&self, p: [f64; 3]) -> SurfaceQuery {
        match *self {
            Obstacle::Sphere { center, radius } => {
                let d = [p[0] - center[0], p[1] - center[1], p[2] - center[2]];
                let n = norm3(d);
                // At the centre every direction is nearest: pick +x.
                let dir = if n > 0.0 {
                    [d[0] / n, d[1] / n, d[2] / n]
                } else {
                    [1.0, 0.0, 0.0]
                };
                let s = [
                    center[0] + radius * dir[0],
                    center[1] + radius * dir[1],
                    center[2] + radius * dir[2],
                ];
                SurfaceQuery {
                    distance: n - radius,
                    to_surface: [s[0] - p[0], s[1] - p[1], s[2] - p[2]],
                }
            }
            Obstacle::Box {
                center,
                half_extents: h,
            } => {
                let lo = [center[0] - h[0], center[1] - h[1], center[2] - h[2]];
                let hi = [center[0] + h[0], center[1] + h[1], center[2] + h[2]];
                let (distance, s) = box_query(p, lo, hi);
                SurfaceQuery {
                    distance,
                    to_surface: [s[0] - p[0], s[1] - p[1], s[2] - p[2]],
                }
            }
            Obstacle::Cylinder {
                center_xy,
                radius,
                height,
            } => {
                let dx = p[0] - center_xy[0];
                let dy = p[1] - center_xy[1];
                let r = (dx * dx + dy * dy).sqrt();
                let (ux, uy) = if r > 0.0 {
                    (dx / r, dy / r)
                } else {
                    (1.0, 0.0)
                };
                // In the (radial, z) half-plane the cylinder is the rectangle [0, R] × [0, H];
                // the axis (radial 0) is not a surface, so the radial lower bound is -R (mirror).
                let (distance, s) = box_query([r, p[2]], [-radius, 0.0], [radius, height]);
                let sr = s[0];
                let sp = [center_xy[0] + sr * ux, center_xy[1] + sr * uy, s[1]];
                SurfaceQuery {
                    distance,
                    to_surface: [sp[0] - p[0], sp[1] - p[1], sp[2] - p[2]],
                }
            }
        }
    }

    /// Signed distance from `p` to the surface (m): `self.query(p).distance`, computed
    /// without the nearest point.
    #[inline(always)]
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        match *self {
            Obstacle::Sphere { center, radius } => {
                norm3([p[0] - center[0], p[1] - center[1], p[2] - center[2]]) - radius
            }
            Obstacle::Box {
                center,
                half_extents: h,
            } => {
                let lo = [center[0] - h[0], center[1] - h[1], center[2] - h[2]];
                let hi = [center[0] + h[0], center[1] + h[1], center[2] + h[2]];
                box_query(p, lo, hi).0
            }
            Obstacle::Cylinder {
                center_xy,
                radius,
                height,
            } => {
                let dx = p[0] - center_xy[0];
                let dy = p[1] - center_xy[1];
                let r = (dx * dx + dy * dy).sqrt();
                box_query([r, p[2]], [-radius, 0.0], [radius, height]).0
            }
        }
    }

    /// The obstacle's centre (a cylinder's: half its height above its base), m.
    pub fn centre(&self) -> [f64; 3] {
        match *self {
            Obstacle::Sphere { center, .. } | Obstacle::Box { center, .. } => center,
            Obstacle::Cylinder {
                center_xy, height, ..
            } => [center_xy[0], center_xy[1], 0.5 * height],
        }
    }

    /// A size feature for observations: the radius, or the largest half extent (m).
    pub fn size(&self) -> f64 {
        match *self {
            Obstacle::Sphere { radius, .. } | Obstacle::Cylinder { radius, .. } => radius,
            Obstacle::Box { half_extents, .. } => {
                half_extents[0].max(half_extents[1]).max(half_extents[2])
            }
        }
    }

    /// Whether every number of the obstacle is finite and every size positive.
    pub fn is_valid(&self) -> bool {
        match *self {
            Obstacle::Sphere { center, radius } => {
                center.iter().all(|v| v.is_finite()) && radius.is_finite() && radius > 0.0
            }
            Obstacle::Box {
                center,
                half_extents,
            } => {
                center.iter().all(|v| v.is_finite())
                    && half_extents.iter().all(|v| v.is_finite() && *v > 0.0)
            }
            Obstacle::Cylinder {
                center_xy,
                radius,
                height,
            } => {
                center_xy.iter().all(|v| v.is_finite())
                    && radius.is_finite()
                    && radius > 0.0
                    && height.is_finite()
                    && height > 0.0
            }
        }
    }
}

/// An axis-aligned box the drone must stay inside (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Lower corner (x, y, z) (m).
    pub min: [f64; 3],
    /// Upper corner (x, y, z) (m).
    pub max: [f64; 3],
}

impl Arena {
    /// Whether `p` lies inside the arena (boundary included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}
