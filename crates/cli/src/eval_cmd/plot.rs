//! The trajectory plot of `cppo eval`: the world box around a layout ([`traj_world`]) and
//! the paths drawn over it ([`write_plot`]).

use super::EvalSummary;
use crate::plots::{trajectories_svg, TrajWorld};
use anyhow::{anyhow, Context, Result};
use cppo_algo::{EpisodeResult, ExperimentConfig};
use cppo_env::scenario::fixed_layout;
use cppo_env::{EnvConfig, Layout, NavEnv, Obstacle};
use std::path::Path;

/// Axis-aligned bounding box of an obstacle, m.
fn obstacle_box(obstacle: &Obstacle) -> ([f64; 3], [f64; 3]) {
    match *obstacle {
        Obstacle::Sphere {
            center: c,
            radius: r,
        } => (
            [c[0] - r, c[1] - r, c[2] - r],
            [c[0] + r, c[1] + r, c[2] + r],
        ),
        Obstacle::Box {
            center: c,
            half_extents: h,
        } => (
            [c[0] - h[0], c[1] - h[1], c[2] - h[2]],
            [c[0] + h[0], c[1] + h[1], c[2] + h[2]],
        ),
        Obstacle::Cylinder {
            center_xy: c,
            radius: r,
            height,
        } => ([c[0] - r, c[1] - r, 0.0], [c[0] + r, c[1] + r, height]),
    }
}

/// Margin around the layout in the plot, m.
const PLOT_MARGIN: f64 = 0.3;

/// The plot's world for one layout: its obstacles, the cost zone (`env.cost.safe_distance`),
/// start, goal and goal radius (`env.termination.goal_radius`). The bounds are the box around
/// start, goal and the obstacles' unsafe zones plus 0.3 m, down to the floor (z = 0), clipped
/// to the arena (the plot widens them to show every flown point anyway).
pub fn traj_world(cfg: &EnvConfig, layout: &Layout) -> TrajWorld {
    let safe = cfg.cost.safe_distance;
    let mut lo = [0.0f64; 3];
    let mut hi = [0.0f64; 3];
    for i in 0..3 {
        lo[i] = layout.start[i].min(layout.goal[i]);
        hi[i] = layout.start[i].max(layout.goal[i]);
    }
    for obstacle in layout.obstacles() {
        let (box_lo, box_hi) = obstacle_box(obstacle);
        for i in 0..3 {
            lo[i] = lo[i].min(box_lo[i] - safe);
            hi[i] = hi[i].max(box_hi[i] + safe);
        }
    }
    lo[2] = lo[2].min(0.0);
    let arena = &cfg.arena;
    let mut clipped = false;
    for i in 0..3 {
        clipped |= lo[i] - PLOT_MARGIN < arena.min[i] || hi[i] + PLOT_MARGIN > arena.max[i];
        lo[i] = (lo[i] - PLOT_MARGIN).max(arena.min[i]);
        hi[i] = (hi[i] + PLOT_MARGIN).min(arena.max[i]);
        if lo[i].is_nan() || hi[i].is_nan() || lo[i] >= hi[i] {
            // Start or goal outside the arena: fall back to the arena itself.
            lo[i] = arena.min[i];
            hi[i] = arena.max[i];
        }
    }
    TrajWorld {
        obstacles: layout.obstacles().to_vec(),
        safe_distance: safe,
        start: layout.start,
        goal: layout.goal,
        goal_radius: cfg.termination.goal_radius,
        bounds: (lo, hi),
        // The box is the layout's extent plus a margin, not the arena (whose walls are a
        // crash), unless the arena cut it.
        bounds_label: if clipped {
            format!("layout + {PLOT_MARGIN} m, cut at the arena")
        } else {
            format!("layout + {PLOT_MARGIN} m (not the arena)")
        },
    }
}

/// Draws the paths over the layout: for fixed scenarios every path over the fixed layout, for
/// `random` the first episode's layout and path.
pub fn write_plot(
    path: &Path,
    cfg: &ExperimentConfig,
    summary: &EvalSummary,
    results: &[EpisodeResult],
) -> Result<()> {
    let mode = if summary.stochastic {
        "stochastic"
    } else {
        "deterministic"
    };
    let (layout, paths, title) = match fixed_layout(&cfg.env) {
        Some(layout) => (
            layout,
            results.iter().map(|r| r.path.clone()).collect::<Vec<_>>(),
            format!(
                "{} on {}: {} episodes, {mode}, eval seed {}",
                summary.algo, summary.scenario, summary.episodes, summary.seed
            ),
        ),
        None => {
            let first = results
                .first()
                .ok_or_else(|| anyhow!("no episode was evaluated"))?;
            // An episode's layout is a function of its seed: replay the reset to get it.
            let mut env = NavEnv::new(&cfg.task_env()).map_err(|e| anyhow!("{e}"))?;
            let mut obs = vec![0.0f32; env.obs_dim()];
            env.reset(first.episode_seed, &mut obs);
            (
                *env.layout(),
                vec![first.path.clone()],
                format!(
                    "{} on {}: first episode's layout and path only (of {}), {mode}, eval seed {}",
                    summary.algo, summary.scenario, summary.episodes, summary.seed
                ),
            )
        }
    };
    trajectories_svg(path, &title, &traj_world(&cfg.env, &layout), &paths)
        .with_context(|| format!("cannot draw {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_of_the_crossing_layout() {
        let cfg = EnvConfig::default();
        let layout = fixed_layout(&cfg).unwrap();
        let w = traj_world(&cfg, &layout);
        assert_eq!(w.obstacles.len(), 1);
        assert_eq!(w.safe_distance, cfg.cost.safe_distance);
        assert_eq!(w.goal_radius, cfg.termination.goal_radius);
        let (lo, hi) = w.bounds;
        // Start (0, 0, 1), goal (2, 0, 1), sphere r 0.2 at (1, 0, 1), zone 0.4, margin 0.3.
        assert!(
            (lo[0] + 0.3).abs() < 1e-12 && (hi[0] - 2.3).abs() < 1e-12,
            "{lo:?} {hi:?}"
        );
        assert!((lo[1] + 0.9).abs() < 1e-12 && (hi[1] - 0.9).abs() < 1e-12);
        assert!((lo[2] + 0.3).abs() < 1e-12 && (hi[2] - 1.9).abs() < 1e-12);
        for i in 0..3 {
            assert!(lo[i] >= cfg.arena.min[i] && hi[i] <= cfg.arena.max[i]);
        }
    }
}
