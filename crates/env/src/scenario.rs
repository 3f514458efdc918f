//! Layouts: the fixed scenarios and the random generator with its safe-path check.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::config::{EnvConfig, RandomConfig, Scenario, MAX_OBSTACLES};
use crate::geometry::{Arena, Obstacle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Start, goal and obstacles of one episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    /// Start position (before noise), m.
    pub start: [f64; 3],
    /// Goal position, m.
    pub goal: [f64; 3],
    obstacles: [Obstacle; MAX_OBSTACLES],
    num_obstacles: usize,
}

const PLACEHOLDER: Obstacle = Obstacle::Sphere {
    center: [0.0; 3],
    radius: 1.0,
};

/// The report's sphere: radius 0.2 at (1, 0, 1).
pub const REPORT_SPHERE: Obstacle = Obstacle::Sphere {
    center: [1.0, 0.0, 1.0],
    radius: 0.2,
};

impl Layout {
    /// A layout from parts; obstacles beyond [`MAX_OBSTACLES`] are ignored.
    pub fn new(start: [f64; 3], goal: [f64; 3], obstacles: &[Obstacle]) -> Self {
        let mut arr = [PLACEHOLDER; MAX_OBSTACLES];
        let n = obstacles.len().min(MAX_OBSTACLES);
        arr[..n].copy_from_slice(&obstacles[..n]);
        Self {
            start,
            goal,
            obstacles: arr,
            num_obstacles: n,
        }
    }

    /// The obstacles.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles[..self.num_obstacles]
    }

    /// Smallest signed distance from `p` to any obstacle surface (infinity without obstacles).
    pub fn clearance(&self, p: [f64; 3]) -> f64 {
        self.obstacles()
            .iter()
            .map(|o| o.distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

/// The fixed layout of a non-random scenario.
pub fn fixed_layout(cfg: &EnvConfig) -> Option<Layout> {
    match cfg.scenario {
        Scenario::Report => Some(Layout::new(
            [0.0, 0.0, 0.1125],
            [0.0, 0.0, 1.0],
            &[REPORT_SPHERE],
        )),
        Scenario::Crossing => Some(Layout::new(
            [0.0, 0.0, 1.0],
            [2.0, 0.0, 1.0],
            &[REPORT_SPHERE],
        )),
        Scenario::Custom => Some(Layout::new(
            cfg.custom.start,
            cfg.custom.goal,
            &cfg.custom.obstacles,
        )),
        Scenario::Random => None,
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn point_in(rng: &mut ChaCha8Rng, a: &Arena) -> [f64; 3] {
    [
        uniform(rng, a.min[0], a.max[0]),
        uniform(rng, a.min[1], a.max[1]),
        uniform(rng, a.min[2], a.max[2]),
    ]
}

/// Reusable buffers of the safe-path check (allocated once per environment).
#[derive(Debug, Clone, Default)]
pub struct GridScratch {
    state: Vec<u8>,
    /// Open cells, nearest to the goal first: (Manhattan distance in cells, cell).
    open: BinaryHeap<Reverse<(u32, u32)>>,
}

/// Grid dimensions of `region` at spacing `h` (cells include both ends).
fn grid_dims(region: &Arena, h: f64) -> [usize; 3] {
    let mut d = [0; 3];
    for i in 0..3 {
        d[i] = ((region.max[i] - region.min[i]) / h).floor() as usize + 1;
    }
    d
}

/// Whether a path whose every grid point keeps `clearance` from all obstacles joins the grid
/// cells nearest to `a` and `b` inside `region` (6-connected grid). Best-first search towards
/// the goal cell: the answer is that of any complete search (every cell reachable from the
/// start is eventually visited unless the goal is found first), but where a path exists it
/// looks at a corridor instead of the whole reachable region.
pub fn safe_path_exists(
    layout: &Layout,
    region: &Arena,
    h: f64,
    clearance: f64,
    a: [f64; 3],
    b: [f64; 3],
    scratch: &mut GridScratch,
) -> bool {
    let [nx, ny, nz] = grid_dims(region, h);
    let total = nx * ny * nz;
    scratch.state.clear();
    scratch.state.resize(total, 0); // 0 unknown, 1 blocked, 2 visited
    let cell = |p: [f64; 3]| -> usize {
        let mut c = [0usize; 3];
        let dims = [nx, ny, nz];
        for i in 0..3 {
            let k = ((p[i] - region.min[i]) / h).round();
            c[i] = (k.max(0.0) as usize).min(dims[i] - 1);
        }
        c[0] + nx * (c[1] + ny * c[2])
    };
    let centre = |idx: usize| -> [f64; 3] {
        let ix = idx % nx;
        let iy = (idx / nx) % ny;
        let iz = idx / (nx * ny);
        [
            region.min[0] + ix as f64 * h,
            region.min[1] + iy as f64 * h,
            region.min[2] + iz as f64 * h,
        ]
    };
    let (start, goal) = (cell(a), cell(b));
    let free = |idx: usize| layout.clearance(centre(idx)) >= clearance;
    if !free(start) || !free(goal) {
        return false;
    }
    let coords = |idx: usize| [idx % nx, (idx / nx) % ny, idx / (nx * ny)];
    let g = coords(goal);
    let to_goal = |idx: usize| -> u32 {
        let c = coords(idx);
        (0..3).map(|i| c[i].abs_diff(g[i]) as u32).sum()
    };
    scratch.open.clear();
    scratch.state[start] = 2;
    scratch.open.push(Reverse((to_goal(start), start as u32)));
    while let Some(Reverse((_, idx))) = scratch.open.pop() {
        let idx = idx as usize;
        if idx == goal {
            return true;
        }
        let [ix, iy, iz] = coords(idx);
        let neighbours = [
            (ix > 0).then(|| idx - 1),
            (ix + 1 < nx).then(|| idx + 1),
            (iy > 0).then(|| idx - nx),
            (iy + 1 < ny).then(|| idx + nx),
            (iz > 0).then(|| idx - nx * ny),
            (iz + 1 < nz).then(|| idx + nx * ny),
        ];
        for n in neighbours.into_iter().flatten() {
            if scratch.state[n] == 0 {
                if free(n) {
                    scratch.state[n] = 2;
                    scratch.open.push(Reverse((to_goal(n), n as u32)));
                } else {
                    scratch.state[n] = 1;
                }
            }
        }
    }
    false
}

/// The most obstacles a layout of difficulty `difficulty` ∈ [0, 1] may have:
/// `min_obstacles + round(difficulty · (max_obstacles − min_obstacles))`, so difficulty 0
/// gives `min_obstacles` and 1 exactly `max_obstacles`.
pub fn max_obstacles_at(rc: &RandomConfig, difficulty: f64) -> usize {
    let span = rc.max_obstacles.saturating_sub(rc.min_obstacles);
    let extra = (difficulty.clamp(0.0, 1.0) * span as f64).round() as usize;
    rc.min_obstacles + extra.min(span)
}

/// Draws a random layout: obstacles of random kind, size and place; start and goal outside
/// every unsafe zone (with one grid cell of margin) and joined by a safe path. Redraws until
/// all holds; the draws depend only on `rng` and `difficulty`. The number of obstacles is
/// uniform in `min_obstacles ..=` [`max_obstacles_at`]`(rc, difficulty)`; at difficulty 1
/// (the full task) the draws are those of `min_obstacles ..= max_obstacles`.
pub fn random_layout(
    rc: &RandomConfig,
    safe_distance: f64,
    difficulty: f64,
    rng: &mut ChaCha8Rng,
    scratch: &mut GridScratch,
) -> Layout {
    let margin = safe_distance + rc.grid;
    let max_obstacles = max_obstacles_at(rc, difficulty);
    for _ in 0..10_000 {
        let n = rng.random_range(rc.min_obstacles..=max_obstacles);
        let mut obs = [PLACEHOLDER; MAX_OBSTACLES];
        for o in obs.iter_mut().take(n) {
            let c = point_in(rng, &rc.region);
            *o = match rng.random_range(0..3u32) {
                0 => Obstacle::Sphere {
                    center: c,
                    radius: uniform(rng, rc.min_size, rc.max_size),
                },
                1 => Obstacle::Box {
                    center: c,
                    half_extents: [
                        uniform(rng, rc.min_size, rc.max_size),
                        uniform(rng, rc.min_size, rc.max_size),
                        uniform(rng, rc.min_size, rc.max_size),
                    ],
                },
                _ => Obstacle::Cylinder {
                    center_xy: [c[0], c[1]],
                    radius: uniform(rng, rc.min_size, rc.max_size),
                    height: uniform(rng, rc.region.min[2], rc.region.max[2] + 0.5),
                },
            };
        }
        let start = point_in(rng, &rc.region);
        let goal = point_in(rng, &rc.region);
        // No draw unless asked for: layouts without it are those of earlier versions.
        if rc.block_line > 0.0 && n > 0 && rng.random::<f64>() < rc.block_line {
            let t = uniform(rng, 0.35, 0.65);
            let on_line: [f64; 3] = std::array::from_fn(|i| start[i] + t * (goal[i] - start[i]));
            match &mut obs[0] {
                Obstacle::Sphere { center, .. } | Obstacle::Box { center, .. } => *center = on_line,
                Obstacle::Cylinder { center_xy, .. } => *center_xy = [on_line[0], on_line[1]],
            }
        }
        let layout = Layout::new(start, goal, &obs[..n]);
        let d = (0..3)
            .map(|i| (goal[i] - start[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if d < rc.min_goal_distance
            || layout.clearance(start) < margin
            || layout.clearance(goal) < margin
        {
            continue;
        }
        if safe_path_exists(
            &layout,
            &rc.region,
            rc.grid,
            safe_distance,
            start,
            goal,
            scratch,
        ) {
            return layout;
        }
    }
    // Practically unreachable with sane settings (validate() bounds them): an empty layout is
    // always solvable.
    let start = rc.region.min;
    let goal = rc.region.max;
    Layout::new(start, goal, &[])
}
