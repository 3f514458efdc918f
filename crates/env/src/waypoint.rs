//! The `obs.waypoint` guide: a point a short way ahead on the shortest path to the goal that
//! keeps the safe distance from every obstacle, found on a grid once per layout.
//!
//! At each reset a Dijkstra search from the goal over a grid of spacing [`WAYPOINT_GRID`]
//! (26-connected, each move costing its length, its vertical part weighted by
//! `obs.waypoint_climb_factor`: [`WaypointField::build_weighted`]) gives every free cell
//! (clearance ≥ the safe distance at its centre) its path length to the goal and the
//! neighbour that continues the path. The goal's own cell counts as free (the goal keeps
//! the safe distance, its cell's centre may be a grid step closer to an obstacle). The grid
//! covers the box of start, goal and obstacle centres widened by [`WAYPOINT_MARGIN`] on
//! every side and cut to the arena. The waypoint of a position is the cell `lookahead`
//! moves along that path from the position's cell (the goal itself once the path reaches
//! the goal's cell); a position in a blocked cell starts from its best free neighbour;
//! where no neighbour has a path, the waypoint is the goal, or (with
//! [`WaypointField::build_escape`], `obs.waypoint_unreachable = "escape"`) lies along the
//! cheapest way out to the cells that have one (`"escape_always"`: from every cell without
//! a path). With `obs.waypoint_hysteresis` the waypoint keeps to the route it took
//! ([`WaypointField::waypoint_sticky`]) instead of swapping between two ways round an
//! obstacle of about the same length as the drone's cell changes.

use crate::geometry::Arena;
use crate::scenario::Layout;

/// Grid spacing of the waypoint search, m.
pub const WAYPOINT_GRID: f64 = 0.2;
/// Widening of the searched box around start, goal and obstacle centres, m.
pub const WAYPOINT_MARGIN: f64 = 0.8;

/// Length factor of a move into a blocked cell (clearance at its centre below the field's,
/// `cost.safe_distance + obs.waypoint_margin`) for the reward's path distance
/// (`reward.distance = "safe_path"`): such cells get a finite distance (the reward is
/// defined everywhere) that grows five times as fast as in free space, so that the reward
/// pulls out of the zone rather than through it. (The search runs from the goal, so the
/// factor is paid on the moves that, seen from the drone, leave a blocked cell.)
pub const UNSAFE_PATH_FACTOR: f64 = 5.0;

const NO_CELL: u32 = u32::MAX;

/// The path field of one layout, with its buffers (allocated once, reused by every reset).
#[derive(Debug, Clone, Default)]
pub struct WaypointField {
    lo: [f64; 3],
    dims: [usize; 3],
    goal: [f64; 3],
    goal_cell: usize,
    /// Path length to the goal per cell, m (infinity: blocked or cut off).
    dist: Vec<f64>,
    /// The next cell on the path (`NO_CELL` where there is none; the goal cell points to
    /// itself).
    next: Vec<u32>,
    free: Vec<bool>,
    /// Per cell, the reward's detour: the path length to the goal with moves into unsafe
    /// cells costing [`UNSAFE_PATH_FACTOR`] times their length, less the open-space path
    /// length on the same grid, m (empty unless [`Self::build_reward`] ran for this layout).
    detour: Vec<f64>,
    /// The open-space path lengths of [`Self::build_reward`] (a reused buffer).
    open_dist: Vec<f64>,
    /// Per cell without a path ([`Self::dist`] infinite), the next cell on the cheapest way
    /// out to the cells with one, moves costing [`UNSAFE_PATH_FACTOR`] times their length
    /// (`NO_CELL` elsewhere; empty unless [`Self::build_escape`] ran for this layout).
    escape_next: Vec<u32>,
    /// Per cell without a path, the length of that way plus the path from where it ends, m.
    escape_len: Vec<f64>,
    /// The search's cost per cell (a reused buffer).
    escape_cost: Vec<f64>,
    /// Every cell without a path takes its way out, not only those without a neighbour on
    /// the path (`obs.waypoint_unreachable = "escape_always"`).
    escape_always: bool,
    queue: BucketQueue,
    /// The 26 moves of this grid in the search's fixed order (z, then y, then x offset, each
    /// −1, 0, 1): index offset, length (m) and coordinate offset.
    moves: Vec<Move>,
}

/// One of the 26 moves between neighbouring cells.
#[derive(Debug, Clone, Copy)]
struct Move {
    index: isize,
    len: f64,
    offset: [i64; 3],
}

/// A queue entry ordered by path length, then cell index (the order the search settles
/// cells in, which decides between equally short paths): the length's bits (non-negative
/// floats order as their bits do) above the index.
fn key(d: f64, idx: usize) -> u128 {
    (u128::from(d.to_bits()) << 32) | idx as u128
}

fn unkey(k: u128) -> (f64, usize) {
    (
        f64::from_bits((k >> 32) as u64),
        (k & u128::from(u32::MAX)) as usize,
    )
}

/// Width of a [`BucketQueue`] bucket, m: half the shortest move, so that a move from any
/// entry of a bucket lands in a later bucket, rounding included.
const BUCKET_WIDTH: f64 = WAYPOINT_GRID / 2.0;

/// Dial's bucket queue for the searches: entries binned by length. Every move is at least
/// [`WAYPOINT_GRID`] long, twice a bucket, so no entry joins a bucket while it is settled,
/// and settling each bucket's entries in key order ([`key`]) settles the cells in exactly
/// the order of a binary heap over the same keys (same paths and ties, bit for bit), at a
/// sort of a few dozen entries per bucket instead of a heap operation per entry.
#[derive(Debug, Clone, Default)]
struct BucketQueue {
    buckets: Vec<Vec<u128>>,
    /// The first bucket an entry may join: the one after the bucket being settled.
    open_from: usize,
}

impl BucketQueue {
    fn clear(&mut self) {
        for b in &mut self.buckets {
            b.clear();
        }
        self.open_from = 0;
    }

    fn push(&mut self, d: f64, idx: usize) {
        // A product instead of a division: any index monotone in d will do.
        let b = (d * (1.0 / BUCKET_WIDTH)) as usize;
        debug_assert!(
            b >= self.open_from,
            "entry of length {d} into bucket {b}, before bucket {}",
            self.open_from
        );
        if b >= self.buckets.len() {
            self.buckets.resize_with(b + 1, Vec::new);
        }
        self.buckets[b].push(key(d, idx));
    }

    /// Settles the entries in order: `settle(queue, length, cell)` for each, which may push
    /// entries into later buckets.
    fn run(&mut self, mut settle: impl FnMut(&mut Self, f64, usize)) {
        let mut current = 0;
        while current < self.buckets.len() {
            self.open_from = current + 1;
            let mut bucket = std::mem::take(&mut self.buckets[current]);
            bucket.sort_unstable();
            for &k in &bucket {
                let (d, idx) = unkey(k);
                settle(self, d, idx);
            }
            bucket.clear();
            // Keep the bucket's allocation for the next search.
            self.buckets[current] = bucket;
            current += 1;
        }
    }
}

impl WaypointField {
    /// Searches the paths of `layout` (free cells keep `clearance` from every obstacle),
    /// every move costing its length.
    pub fn build(&mut self, layout: &Layout, arena: &Arena, clearance: f64) {
        self.build_weighted(layout, arena, clearance, 1.0);
    }

    /// [`Self::build`] with the vertical part of each move weighted by `climb_factor`
    /// (`obs.waypoint_climb_factor`): a move of unit offsets `(dx, dy, dz)` costs
    /// `WAYPOINT_GRID · √(dx² + dy² + (climb_factor · dz)²)`, for this search and the later
    /// [`Self::build_reward`] and [`Self::build_escape`] ones.
    pub fn build_weighted(
        &mut self,
        layout: &Layout,
        arena: &Arena,
        clearance: f64,
        climb_factor: f64,
    ) {
        let h = WAYPOINT_GRID;
        let mut lo = layout.start;
        let mut hi = layout.start;
        let centres = layout.obstacles().iter().map(|o| o.centre());
        for p in std::iter::once(layout.goal).chain(centres) {
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        for i in 0..3 {
            lo[i] = (lo[i] - WAYPOINT_MARGIN).max(arena.min[i]);
            hi[i] = (hi[i] + WAYPOINT_MARGIN).min(arena.max[i]);
            self.dims[i] = (((hi[i] - lo[i]) / h).ceil().max(0.0) as usize) + 1;
        }
        self.lo = lo;
        self.goal = layout.goal;
        self.moves.clear();
        let [nx, ny, _] = self.dims;
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let offset = [dx, dy, dz];
                    if offset == [0, 0, 0] {
                        continue;
                    }
                    // Offsets are 0 or ±1, so at factor 1 the sum is 1, 2 or 3 exactly and the
                    // lengths are the correctly rounded 0.2 · {1, √2, √3}.
                    let horizontal = (dx * dx + dy * dy) as f64;
                    let vertical = climb_factor * dz as f64;
                    self.moves.push(Move {
                        index: (dx + nx as i64 * (dy + ny as i64 * dz)) as isize,
                        len: WAYPOINT_GRID * (horizontal + vertical * vertical).sqrt(),
                        offset,
                    });
                }
            }
        }
        let total = self.dims.iter().product();
        self.dist.clear();
        self.dist.resize(total, f64::INFINITY);
        self.next.clear();
        self.next.resize(total, NO_CELL);
        self.free.clear();
        self.free.resize(total, false);
        for idx in 0..total {
            self.free[idx] = layout.clearance(self.centre(idx)) >= clearance;
        }
        self.goal_cell = self.cell(layout.goal);
        self.free[self.goal_cell] = true;
        // A new layout: the reward's field and the ways out, if asked for, are searched again.
        self.detour.clear();
        self.escape_next.clear();
        self.dist[self.goal_cell] = 0.0;
        self.next[self.goal_cell] = self.goal_cell as u32;
        let mut queue = std::mem::take(&mut self.queue);
        queue.clear();
        queue.push(0.0, self.goal_cell);
        let mut dist = std::mem::take(&mut self.dist);
        let mut next = std::mem::take(&mut self.next);
        queue.run(|queue, d, idx| {
            if d > dist[idx] {
                return;
            }
            self.for_neighbours(idx, |n, len| {
                let nd = d + len;
                if self.free[n] && nd < dist[n] {
                    dist[n] = nd;
                    // Towards the goal from n is back to idx.
                    next[n] = idx as u32;
                    queue.push(nd, n);
                }
            });
        });
        (self.queue, self.dist, self.next) = (queue, dist, next);
    }

    /// Searches, for every cell of the layout last [`Self::build_weighted`] that has no
    /// path, the cheapest way out to a cell with one: a search seeded with every cell that has a path
    /// (at its path length), moving only through cells without one at
    /// [`UNSAFE_PATH_FACTOR`] times the move's length. The cells with a path keep it. With
    /// `always`, a position in any cell without a path follows its way out; otherwise only
    /// where no neighbour of its cell has a path (elsewhere it starts from the neighbour
    /// nearest the goal, as without the search).
    pub fn build_escape(&mut self, always: bool) {
        self.escape_always = always;
        let total = self.dist.len();
        let mut cost = std::mem::take(&mut self.escape_cost);
        let mut next = std::mem::take(&mut self.escape_next);
        let mut len = std::mem::take(&mut self.escape_len);
        for v in [&mut cost, &mut len] {
            v.clear();
            v.resize(total, f64::INFINITY);
        }
        next.clear();
        next.resize(total, NO_CELL);
        let mut queue = std::mem::take(&mut self.queue);
        queue.clear();
        for idx in 0..total {
            if self.dist[idx].is_finite() {
                cost[idx] = self.dist[idx];
                len[idx] = self.dist[idx];
                // Only cells beside one without a path can start a way out.
                let mut borders = false;
                self.for_neighbours(idx, |n, _| borders |= !self.dist[n].is_finite());
                if borders {
                    queue.push(cost[idx], idx);
                }
            }
        }
        queue.run(|queue, d, idx| {
            if d > cost[idx] {
                return;
            }
            self.for_neighbours(idx, |n, step| {
                let nd = d + UNSAFE_PATH_FACTOR * step;
                if !self.dist[n].is_finite() && nd < cost[n] {
                    cost[n] = nd;
                    // Out from n is back to idx.
                    next[n] = idx as u32;
                    len[n] = len[idx] + step;
                    queue.push(nd, n);
                }
            });
        });
        (
            self.queue,
            self.escape_cost,
            self.escape_next,
            self.escape_len,
        ) = (queue, cost, next, len);
    }

    /// Searches the reward's detours of the layout last [`Self::build`]: two searches from
    /// the goal over every cell, seeded alike (the goal's cell and all its 26 neighbours at
    /// their straight distance to the goal, free or not) — one with moves into unsafe cells
    /// costing [`UNSAFE_PATH_FACTOR`] times their length, one in open space. A cell's detour
    /// is the first's path length less the second's (≥ 0), so it measures what the obstacles
    /// add, not the grid's own error against the straight line (0 without obstacles, and 0
    /// in the goal's neighbourhood).
    pub fn build_reward(&mut self) {
        let mut detour = std::mem::take(&mut self.detour);
        let mut open = std::mem::take(&mut self.open_dist);
        self.search_reward(&mut detour, UNSAFE_PATH_FACTOR);
        self.search_reward(&mut open, 1.0);
        for (d, o) in detour.iter_mut().zip(&open) {
            // Every cell joins the goal's (moves between any two cells exist); the weights
            // are never below the open ones, so the difference is ≥ 0 up to rounding.
            *d = (*d - o).max(0.0);
        }
        self.detour = detour;
        self.open_dist = open;
    }

    /// One seeded search of [`Self::build_reward`] into `out`: moves into unsafe cells cost
    /// `unsafe_factor` times their length.
    fn search_reward(&mut self, out: &mut Vec<f64>, unsafe_factor: f64) {
        let total = self.dist.len();
        out.clear();
        out.resize(total, f64::INFINITY);
        let mut queue = std::mem::take(&mut self.queue);
        queue.clear();
        if total == 0 {
            self.queue = queue;
            return;
        }
        let goal = self.goal;
        let mut seed = |n: usize| {
            let d = dist(self.centre(n), goal);
            out[n] = d;
            queue.push(d, n);
        };
        seed(self.goal_cell);
        self.for_neighbours(self.goal_cell, |n, _| seed(n));
        queue.run(|queue, d, idx| {
            if d > out[idx] {
                return;
            }
            self.for_neighbours(idx, |n, len| {
                let factor = if self.free[n] { 1.0 } else { unsafe_factor };
                let nd = d + factor * len;
                if nd < out[n] {
                    out[n] = nd;
                    queue.push(nd, n);
                }
            });
        });
        self.queue = queue;
    }

    /// The reward's distance from `p` to the goal, m: the straight distance plus the detour
    /// ([`Self::build_reward`]) interpolated trilinearly between the 8 cell centres around
    /// `p` (clamped to the grid). Continuous in `p`, never less than the straight distance;
    /// equal to it everywhere without obstacles and wherever the 8 cells are the goal's cell
    /// or its neighbours (the goal among them), so the reward's optimum stays at the goal.
    /// Falls back to the straight distance where no field was built.
    pub fn path_distance(&self, p: [f64; 3]) -> f64 {
        let straight = dist(p, self.goal);
        if self.detour.is_empty() {
            return straight;
        }
        let mut base = [0usize; 3];
        let mut frac = [0.0f64; 3];
        for i in 0..3 {
            let top = self.dims[i] - 1;
            let u = ((p[i] - self.lo[i]) / WAYPOINT_GRID).clamp(0.0, top as f64);
            let k = (u.floor() as usize).min(top.saturating_sub(1));
            base[i] = k;
            frac[i] = if top == 0 { 0.0 } else { u - k as f64 };
        }
        let mut detour = 0.0;
        for corner in 0..8usize {
            let mut idx = 0;
            let mut weight = 1.0;
            let mut stride = 1;
            for i in 0..3 {
                let up = (corner >> i) & 1 == 1;
                let k = (base[i] + usize::from(up)).min(self.dims[i] - 1);
                weight *= if up { frac[i] } else { 1.0 - frac[i] };
                idx += k * stride;
                stride *= self.dims[i];
            }
            if weight > 0.0 {
                detour += weight * self.detour[idx];
            }
        }
        straight + detour
    }

    /// The waypoint of position `p` and the path length from it to the goal, m: the distance
    /// from `p` to the centre of its (free) cell plus that cell's grid path length to the
    /// goal's cell (so within the goal's cell, the distance to that cell's centre, up to
    /// 0.17 m at the goal itself); the straight distance where no path is known.
    pub fn waypoint(&self, p: [f64; 3], lookahead: usize) -> ([f64; 3], f64) {
        let (w, remaining, _) = self.waypoint_cell(p, lookahead);
        (w, remaining)
    }

    /// [`Self::waypoint`] that keeps to the route it chose before (`obs.waypoint_hysteresis`):
    /// where two ways round an obstacle are about as long, the drone's cell changes which of
    /// them is the shortest from one step to the next and the plain waypoint jumps between
    /// them (by 1.6-1.9 m in most obstacle crashes of the tuning runs). `committed` is the
    /// waypoint cell of the previous call (`u32::MAX`: none, as after a reset). That cell is
    /// moved on along its path until it lies at least `lookahead` grid spacings from `p` (or
    /// is the goal's cell); it stays the waypoint while the straight distance to it plus its
    /// path length exceeds the path length of the plain waypoint by at most `hysteresis` (m),
    /// otherwise the plain waypoint's cell, moved on the same way, takes over. Where the
    /// plain waypoint comes from the way out of the unsafe zone or is the goal without a
    /// path, it is returned as it is and nothing is committed. A second call at the same `p`
    /// changes nothing (a restored snapshot observes what it saw). Returns the waypoint and
    /// the plain waypoint's path length, as [`Self::waypoint`] does.
    pub fn waypoint_sticky(
        &self,
        p: [f64; 3],
        lookahead: usize,
        hysteresis: f64,
        committed: &mut u32,
    ) -> ([f64; 3], f64) {
        let (fresh, remaining, on_path) = self.waypoint_cell(p, lookahead);
        let Some(fresh_cell) = on_path else {
            *committed = NO_CELL;
            return (fresh, remaining);
        };
        let reach = lookahead as f64 * WAYPOINT_GRID;
        let before = *committed as usize;
        let kept = (before < self.dist.len() && self.dist[before].is_finite())
            .then(|| self.move_on(before, p, reach))
            .filter(|&c| dist(p, self.centre(c)) + self.dist[c] <= remaining + hysteresis);
        let c = kept.unwrap_or_else(|| self.move_on(fresh_cell, p, reach));
        *committed = c as u32;
        let w = if c == self.goal_cell {
            self.goal
        } else {
            self.centre(c)
        };
        (w, remaining)
    }

    /// Cell `c` (with a path) moved on along its path until it lies at least `reach` from
    /// `p` or is the goal's cell (each move shortens the path, so this ends).
    fn move_on(&self, mut c: usize, p: [f64; 3], reach: f64) -> usize {
        while c != self.goal_cell && dist(p, self.centre(c)) < reach {
            c = self.next[c] as usize;
        }
        c
    }

    /// [`Self::waypoint`] and the waypoint's cell where it lies on the path field (not on a
    /// way out, not the goal for want of a path).
    fn waypoint_cell(&self, p: [f64; 3], lookahead: usize) -> ([f64; 3], f64, Option<usize>) {
        let straight = dist(p, self.goal);
        if self.dist.is_empty() {
            return (self.goal, straight, None);
        }
        let mut c = self.cell(p);
        let escape = !self.escape_next.is_empty() && self.escape_next[c] != NO_CELL;
        let takes_way_out = escape && self.escape_always;
        if !self.dist[c].is_finite() && !takes_way_out {
            // Inside the unsafe zone (or cut off): the free neighbour nearest the goal.
            let mut best = (f64::INFINITY, NO_CELL as usize);
            self.for_neighbours(c, |n, len| {
                let d = self.dist[n] + len;
                if d < best.0 {
                    best = (d, n);
                }
            });
            if best.1 != NO_CELL as usize {
                c = best.1;
            } else if !escape {
                return (self.goal, straight, None);
            }
        }
        // A cell with a path, or one with a way out to the path (`build_escape`).
        let to_goal = if self.dist[c].is_finite() {
            self.dist[c]
        } else {
            self.escape_len[c]
        };
        let remaining = to_goal + dist(p, self.centre(c));
        let from_path = self.dist[c].is_finite();
        for _ in 0..lookahead {
            if c == self.goal_cell {
                break;
            }
            c = if self.dist[c].is_finite() {
                self.next[c]
            } else {
                self.escape_next[c]
            } as usize;
        }
        let w = if c == self.goal_cell {
            self.goal
        } else {
            self.centre(c)
        };
        (w, remaining, from_path.then_some(c))
    }

    fn cell(&self, p: [f64; 3]) -> usize {
        let mut c = [0usize; 3];
        for i in 0..3 {
            let k = ((p[i] - self.lo[i]) / WAYPOINT_GRID).round();
            c[i] = (k.max(0.0) as usize).min(self.dims[i] - 1);
        }
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    fn coords(&self, idx: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [idx % nx, (idx / nx) % ny, idx / (nx * ny)]
    }

    fn centre(&self, idx: usize) -> [f64; 3] {
        let c = self.coords(idx);
        std::array::from_fn(|i| self.lo[i] + c[i] as f64 * WAYPOINT_GRID)
    }

    /// Calls `f(neighbour, move length)` for the 26 neighbours of `idx` in the grid, in the
    /// fixed order of [`Self::moves`]; the bounds are checked only for cells on the grid's
    /// faces.
    fn for_neighbours(&self, idx: usize, mut f: impl FnMut(usize, f64)) {
        let c = self.coords(idx);
        let inside = (0..3).all(|i| c[i] >= 1 && c[i] + 1 < self.dims[i]);
        if inside {
            for m in &self.moves {
                f(idx.wrapping_add_signed(m.index), m.len);
            }
            return;
        }
        for m in &self.moves {
            let within = (0..3).all(|i| {
                let k = c[i] as i64 + m.offset[i];
                k >= 0 && k < self.dims[i] as i64
            });
            if within {
                f(idx.wrapping_add_signed(m.index), m.len);
            }
        }
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    //! The searches against a plain reference (the first implementation: bounds checked on
    //! every move, the heap keyed by a tuple): the fields must agree bit for bit, since the
    //! reward and the waypoint of every random-layout result depend on them.

    use std::cmp::Reverse;
    use std::collections::BinaryHeap;

    use super::*;
    use crate::config::EnvConfig;
    use crate::scenario::{random_layout, GridScratch};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn reference_step(c: [usize; 3], dims: [usize; 3], d: [i64; 3]) -> Option<(usize, f64)> {
        if d == [0, 0, 0] {
            return None;
        }
        let mut n = [0usize; 3];
        for i in 0..3 {
            let k = c[i] as i64 + d[i];
            if k < 0 || k >= dims[i] as i64 {
                return None;
            }
            n[i] = k as usize;
        }
        let moves = d.iter().filter(|&&x| x != 0).count();
        let len = WAYPOINT_GRID * [0.0, 1.0, std::f64::consts::SQRT_2, 3f64.sqrt()][moves];
        Some((n[0] + dims[0] * (n[1] + dims[1] * n[2]), len))
    }

    fn reference_neighbours(f: &WaypointField, idx: usize) -> Vec<(usize, f64)> {
        let c = f.coords(idx);
        let mut out = Vec::new();
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    out.extend(reference_step(c, f.dims, [dx, dy, dz]));
                }
            }
        }
        out
    }

    /// The reference search over `field`'s grid and free cells: (lengths, next cells) with
    /// `factor = None` (free cells only, from the goal's cell), or the reward's seeded search
    /// with that factor on moves into unsafe cells.
    fn reference_search(field: &WaypointField, factor: Option<f64>) -> (Vec<f64>, Vec<u32>) {
        let total = field.dist.len();
        let mut out = vec![f64::INFINITY; total];
        let mut next = vec![NO_CELL; total];
        let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
        let push = |out: &mut Vec<f64>, n: usize, d: f64, heap: &mut BinaryHeap<_>| {
            out[n] = d;
            heap.push(Reverse((d.to_bits(), n as u32)));
        };
        if factor.is_none() {
            push(&mut out, field.goal_cell, 0.0, &mut heap);
            next[field.goal_cell] = field.goal_cell as u32;
        } else {
            let g = field.goal_cell;
            push(&mut out, g, dist(field.centre(g), field.goal), &mut heap);
            for (n, _) in reference_neighbours(field, g) {
                push(&mut out, n, dist(field.centre(n), field.goal), &mut heap);
            }
        }
        while let Some(Reverse((bits, idx))) = heap.pop() {
            let idx = idx as usize;
            let d = f64::from_bits(bits);
            if d > out[idx] {
                continue;
            }
            for (n, len) in reference_neighbours(field, idx) {
                let nd = match factor {
                    None if !field.free[n] => continue,
                    None => d + len,
                    Some(k) => d + if field.free[n] { 1.0 } else { k } * len,
                };
                if nd < out[n] {
                    out[n] = nd;
                    next[n] = idx as u32;
                    heap.push(Reverse((nd.to_bits(), n as u32)));
                }
            }
        }
        (out, next)
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn searches_agree_bit_for_bit_with_the_reference() {
        let cfg = EnvConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut scratch = GridScratch::default();
        let mut field = WaypointField::default();
        let mut detoured = 0;
        for round in 0..150 {
            let layout = random_layout(&cfg.random, 0.4, 1.0, &mut rng, &mut scratch);
            // Clearances with and without the path margins the results use.
            let clearance = [0.4, 0.6, 0.7][round % 3];
            field.build(&layout, &cfg.arena, clearance);
            field.build_reward();
            let (dist, next) = reference_search(&field, None);
            assert_eq!(
                bits(&field.dist),
                bits(&dist),
                "layout {round}: path lengths"
            );
            assert_eq!(field.next, next, "layout {round}: next cells");
            let (detour, _) = reference_search(&field, Some(UNSAFE_PATH_FACTOR));
            let (open, _) = reference_search(&field, Some(1.0));
            let want: Vec<f64> = detour
                .iter()
                .zip(&open)
                .map(|(d, o)| (d - o).max(0.0))
                .collect();
            assert_eq!(bits(&field.detour), bits(&want), "layout {round}: detours");
            detoured += usize::from(want.iter().any(|&d| d > 0.1));
        }
        // The comparison is not of empty fields: most layouts force detours somewhere.
        assert!(detoured > 100, "{detoured} of 150 layouts with a detour");
    }
}
