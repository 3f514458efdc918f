//! Plane geometry of the trajectory figure: obstacle outlines in a view and clipping to the
//! plot rectangle. No plotting here.
//!
//! Hand-written clipping is deliberate: plotters clamps out-of-range points onto the plot edge
//! instead of clipping shapes (plotters issues #429 and #622), which distorts obstacles that
//! leave the view.

use cppo_env::Obstacle;

/// A point in a view's plane (horizontal, vertical), metres.
pub(super) type Pt = (f64, f64);
/// An axis-aligned rectangle `(min corner, max corner)`.
pub(super) type Rect = (Pt, Pt);

pub(super) fn circle_pts(c: Pt, r: f64) -> Vec<Pt> {
    const N: usize = 96;
    (0..N)
        .map(|k| {
            let t = k as f64 / N as f64 * std::f64::consts::TAU;
            (c.0 + r * t.cos(), c.1 + r * t.sin())
        })
        .collect()
}

/// Rectangle `[lo, hi]` inflated by `r` (rounded corners), as a closed ring (last ≠ first).
pub(super) fn rounded_rect_pts(lo: Pt, hi: Pt, r: f64) -> Vec<Pt> {
    if r <= 0.0 {
        return vec![lo, (hi.0, lo.1), hi, (lo.0, hi.1)];
    }
    const K: usize = 16;
    let corners = [
        ((hi.0, lo.1), -std::f64::consts::FRAC_PI_2),
        (hi, 0.0),
        ((lo.0, hi.1), std::f64::consts::FRAC_PI_2),
        (lo, std::f64::consts::PI),
    ];
    let mut out = Vec::with_capacity(4 * (K + 1));
    for (c, a0) in corners {
        for k in 0..=K {
            let t = a0 + k as f64 / K as f64 * std::f64::consts::FRAC_PI_2;
            out.push((c.0 + r * t.cos(), c.1 + r * t.sin()));
        }
    }
    out
}

/// Sutherland–Hodgman clip of a polygon ring to an axis-aligned rectangle.
pub(super) fn clip_polygon(ring: &[Pt], rect: Rect) -> Vec<Pt> {
    let ((x0, y0), (x1, y1)) = rect;
    let mut poly = ring.to_vec();
    // Each edge: inside test and intersection with the boundary line.
    for edge in 0..4 {
        if poly.is_empty() {
            break;
        }
        let inside = |p: Pt| match edge {
            0 => p.0 >= x0,
            1 => p.0 <= x1,
            2 => p.1 >= y0,
            _ => p.1 <= y1,
        };
        let cut = |a: Pt, b: Pt| -> Pt {
            let t = match edge {
                0 => (x0 - a.0) / (b.0 - a.0),
                1 => (x1 - a.0) / (b.0 - a.0),
                2 => (y0 - a.1) / (b.1 - a.1),
                _ => (y1 - a.1) / (b.1 - a.1),
            };
            (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
        };
        let input = std::mem::take(&mut poly);
        for i in 0..input.len() {
            let cur = input[i];
            let prev = input[(i + input.len() - 1) % input.len()];
            match (inside(prev), inside(cur)) {
                (true, true) => poly.push(cur),
                (true, false) => poly.push(cut(prev, cur)),
                (false, true) => {
                    poly.push(cut(prev, cur));
                    poly.push(cur);
                }
                (false, false) => {}
            }
        }
    }
    poly
}

/// Liang–Barsky clip of a segment; `None` if it misses the rectangle.
pub(super) fn clip_segment(a: Pt, b: Pt, rect: Rect) -> Option<(Pt, Pt)> {
    let ((x0, y0), (x1, y1)) = rect;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// Clips a closed ring's outline to the rectangle: the visible pieces as polylines.
pub(super) fn clip_ring_outline(ring: &[Pt], rect: Rect) -> Vec<Vec<Pt>> {
    let mut pieces: Vec<Vec<Pt>> = Vec::new();
    let mut current: Vec<Pt> = Vec::new();
    for i in 0..ring.len() {
        let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
        match clip_segment(a, b, rect) {
            Some((p, q)) => {
                if current.last() != Some(&p) {
                    if current.len() > 1 {
                        pieces.push(std::mem::take(&mut current));
                    }
                    current.clear();
                    current.push(p);
                }
                current.push(q);
            }
            None => {
                if current.len() > 1 {
                    pieces.push(std::mem::take(&mut current));
                }
                current.clear();
            }
        }
    }
    if current.len() > 1 {
        pieces.push(current);
    }
    // Join the last piece to the first if the ring closes through the start point.
    if pieces.len() > 1 && pieces[pieces.len() - 1].last() == pieces[0].first() {
        let last = pieces.pop().unwrap_or_default();
        let first = std::mem::take(&mut pieces[0]);
        pieces[0] = last.into_iter().chain(first.into_iter().skip(1)).collect();
    }
    pieces
}

/// One of the two projections.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum View {
    /// x–y, seen from above.
    Top,
    /// x–z, seen from the side (−y).
    Side,
}

impl View {
    pub(super) fn axes(self) -> (usize, usize) {
        match self {
            View::Top => (0, 1),
            View::Side => (0, 2),
        }
    }

    /// A world point `p` in this view's plane.
    pub(super) fn point(self, p: [f64; 3]) -> Pt {
        let (h, v) = self.axes();
        (p[h], p[v])
    }
}

/// The obstacle's projection into `view` inflated by `margin` (0: the obstacle itself).
pub(super) fn project(shape: &Obstacle, view: View, margin: f64) -> Vec<Pt> {
    let (h, v) = view.axes();
    match *shape {
        Obstacle::Sphere { center, radius } => circle_pts((center[h], center[v]), radius + margin),
        Obstacle::Box {
            center,
            half_extents: e,
        } => rounded_rect_pts(
            (center[h] - e[h].abs(), center[v] - e[v].abs()),
            (center[h] + e[h].abs(), center[v] + e[v].abs()),
            margin,
        ),
        Obstacle::Cylinder {
            center_xy,
            radius,
            height,
        } => match view {
            View::Top => circle_pts((center_xy[0], center_xy[1]), radius + margin),
            View::Side => rounded_rect_pts(
                (center_xy[0] - radius, 0.0),
                (center_xy[0] + radius, height),
                margin,
            ),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_geometry() {
        let rect = ((0.0, 0.0), (1.0, 1.0));
        // A square overlapping the right edge is cut to the inside part.
        let poly = clip_polygon(&[(0.5, 0.2), (1.5, 0.2), (1.5, 0.8), (0.5, 0.8)], rect);
        assert!(poly.iter().all(|p| p.0 <= 1.0 + 1e-12));
        assert_eq!(poly.len(), 4);
        assert!(clip_polygon(&[(2.0, 2.0), (3.0, 2.0), (3.0, 3.0)], rect).is_empty());
        assert_eq!(
            clip_segment((-1.0, 0.5), (2.0, 0.5), rect),
            Some(((0.0, 0.5), (1.0, 0.5)))
        );
        assert_eq!(clip_segment((-1.0, 2.0), (2.0, 2.0), rect), None);
        // A circle fully inside stays one closed outline piece.
        let ring = circle_pts((0.5, 0.5), 0.2);
        let pieces = clip_ring_outline(&ring, rect);
        assert_eq!(pieces.len(), 1);
        assert_eq!(pieces[0].len(), ring.len() + 1);
        // A circle across a corner gives one piece.
        let pieces = clip_ring_outline(&circle_pts((1.0, 1.0), 0.3), rect);
        assert_eq!(pieces.len(), 1);
    }
}
