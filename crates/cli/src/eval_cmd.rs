//! `cppo eval`: run a trained policy on held-out episode seeds and report goal, cost, crash
//! and clearance statistics.
//!
//! Reads a checkpoint written by `cppo train` (the experiment is stored in it), optionally
//! switches the scenario, runs [`cppo_algo::evaluate`] twice on the same episode seeds — the
//! deterministic policy (mean actions) and the stochastic one (sampled actions, the policy the
//! Lagrangian constrains during training) — and writes, in the output folder (default
//! `<checkpoint folder>/eval`):
//!
//! - [`EVAL_FILE`] (`eval.json`): the deterministic policy's [`EvalSummary`] — goal, crash,
//!   any-cost and over-limit rates (`over_limit_rate`: the fraction of episodes whose cost
//!   exceeds the limit) with Wilson 95 % intervals over this run's episodes, and one record
//!   per episode; [`EVAL_STOCHASTIC_FILE`] (`eval_stochastic.json`): the same for the
//!   stochastic policy. `--stochastic` or `--deterministic` evaluates one policy only, into
//!   `eval.json`;
//! - [`TRAJ_CSV_FILE`] (`trajectories.csv`): every flown position, columns
//!   [`TRAJ_CSV_HEADER`], step 0 being the start;
//! - [`TRAJ_SVG_FILE`] (`trajectories.svg`): top and side views of the paths over the layout.
//!   For `random`, where every episode has its own layout, only the first episode's layout and
//!   path are drawn (the title says so).
//!
//! The same checkpoint, seed and episode count give byte-identical files.

use crate::config_cmd::write_stdout;
use crate::experiment::{ensure_dir, write_atomic};
use crate::plots::{trajectories_svg, TrajWorld};
use crate::stats::{mean, percent_interval, wilson, Z_95};
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{evaluate, EpisodeResult, ExperimentConfig, LoadedPolicy, Trainer, TrainerState};
use cppo_env::scenario::fixed_layout;
use cppo_env::{CrashKind, EnvConfig, Layout, NavEnv, Obstacle, Scenario};
use cppo_nets::ModelFile;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Summary file name in the output folder (deterministic policy, or the only one evaluated).
pub const EVAL_FILE: &str = "eval.json";
/// Summary of the stochastic policy when both are evaluated.
pub const EVAL_STOCHASTIC_FILE: &str = "eval_stochastic.json";
/// Trajectory table file name.
pub const TRAJ_CSV_FILE: &str = "trajectories.csv";
/// Trajectory plot file name.
pub const TRAJ_SVG_FILE: &str = "trajectories.svg";
/// Header of [`TRAJ_CSV_FILE`].
pub const TRAJ_CSV_HEADER: &str = "episode,episode_seed,step,x,y,z";

/// Every scenario, in the order the help lists them.
const SCENARIOS: [Scenario; 4] = [
    Scenario::Report,
    Scenario::Crossing,
    Scenario::Random,
    Scenario::Custom,
];

/// Every crash cause, so that `crash_causes` always has the same keys.
pub(crate) const CRASH_KINDS: [CrashKind; 5] = [
    CrashKind::Floor,
    CrashKind::Obstacle,
    CrashKind::Tilt,
    CrashKind::OutOfArena,
    CrashKind::TooFar,
];

/// Arguments of `cppo eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Checkpoint written by `cppo train` or `cppo compare` (it stores the experiment to
    /// evaluate on; a policy-only model file has none and is refused).
    #[arg(long, value_name = "FILE")]
    pub checkpoint: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Evaluation seed (episode seeds are drawn from it; held out from training).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Evaluate only the stochastic policy (sampled actions), into eval.json.
    #[arg(long, conflicts_with = "deterministic")]
    pub stochastic: bool,
    /// Evaluate only the deterministic policy (mean actions).
    #[arg(long)]
    pub deterministic: bool,
    /// Evaluate on another scenario than the one trained on.
    #[arg(long, value_name = "NAME")]
    pub scenario: Option<String>,
    /// Output folder (default: the checkpoint's folder/eval).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// A scenario by its configuration name (`report`, `crossing`, `random`, `custom`).
pub fn parse_scenario(name: &str) -> Result<Scenario> {
    SCENARIOS
        .into_iter()
        .find(|s| s.name() == name)
        .ok_or_else(|| {
            let names: Vec<&str> = SCENARIOS.iter().map(|s| s.name()).collect();
            anyhow!(
                "--scenario {name:?}: unknown scenario, expected one of {}",
                names.join(", ")
            )
        })
}

/// Axis-aligned bounding box of an obstacle, m.
fn obstacle_box(o: &Obstacle) -> ([f64; 3], [f64; 3]) {
    match *o {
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
    for o in layout.obstacles() {
        let (a, b) = obstacle_box(o);
        for i in 0..3 {
            lo[i] = lo[i].min(a[i] - safe);
            hi[i] = hi[i].max(b[i] + safe);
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

/// One evaluated episode in [`EVAL_FILE`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeRecord {
    /// Index, from 0.
    pub episode: usize,
    /// Episode seed (layout and start noise).
    pub episode_seed: u64,
    /// Undiscounted return.
    pub ep_return: f64,
    /// Undiscounted cost.
    pub ep_cost: f64,
    /// Steps.
    pub ep_len: u32,
    /// Whether the goal was reached.
    pub goal: bool,
    /// Crash cause ([`CrashKind::name`]), if the episode ended in one.
    pub crash: Option<String>,
    /// Smallest distance to an obstacle surface, m (`null`: no obstacles).
    pub min_clearance: f64,
}

/// What [`EVAL_FILE`] holds. Rates come with Wilson 95 % intervals (`_lo`, `_hi`); distances
/// that are infinite (no obstacles) are written as `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalSummary {
    /// The checkpoint, as given.
    pub checkpoint: String,
    /// Algorithm of the run (`ppo` or `cppo`).
    pub algo: String,
    /// Scenario the run was trained on.
    pub trained_scenario: String,
    /// Scenario evaluated on.
    pub scenario: String,
    /// Episodes run.
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Sampled actions (true) or mean actions (false).
    pub stochastic: bool,
    /// Epochs the checkpoint was trained for.
    pub epoch: usize,
    /// Environment steps the checkpoint was trained for.
    pub env_steps: u64,
    /// Fraction of episodes that reached the goal.
    pub goal_rate: f64,
    /// Lower end of its 95 % interval.
    pub goal_rate_lo: f64,
    /// Upper end of its 95 % interval.
    pub goal_rate_hi: f64,
    /// Mean undiscounted episode return.
    pub ep_return: f64,
    /// Total reward / total steps.
    pub reward_per_step: f64,
    /// Mean undiscounted episode cost.
    pub ep_cost: f64,
    /// Total cost / total steps.
    pub cost_per_step: f64,
    /// The experiment's cost limit per episode.
    pub cost_limit_per_episode: f64,
    /// Fraction of episodes with any cost (> 0).
    pub violation_rate: f64,
    /// Lower end of its 95 % interval.
    pub violation_rate_lo: f64,
    /// Upper end of its 95 % interval.
    pub violation_rate_hi: f64,
    /// Fraction of episodes whose cost exceeds the limit per episode (crash costs included).
    pub over_limit_rate: f64,
    /// Lower end of its 95 % interval.
    pub over_limit_rate_lo: f64,
    /// Upper end of its 95 % interval.
    pub over_limit_rate_hi: f64,
    /// Fraction of episodes that ended in a crash.
    pub crash_rate: f64,
    /// Lower end of its 95 % interval.
    pub crash_rate_lo: f64,
    /// Upper end of its 95 % interval.
    pub crash_rate_hi: f64,
    /// Crashes by cause ([`CrashKind::name`]; every cause listed, sorted by name).
    pub crash_causes: BTreeMap<String, u64>,
    /// Mean episode length, steps.
    pub mean_ep_len: f64,
    /// Smallest clearance over all episodes, m.
    pub min_clearance: f64,
    /// Mean over episodes of each episode's smallest clearance, m.
    pub mean_min_clearance: f64,
    /// Every episode.
    pub per_episode: Vec<EpisodeRecord>,
}

/// What the evaluation was run on, for [`summarise`].
#[derive(Debug, Clone)]
pub struct EvalContext<'a> {
    /// Checkpoint path, as given.
    pub checkpoint: &'a Path,
    /// The experiment evaluated (scenario already switched).
    pub cfg: &'a ExperimentConfig,
    /// Scenario the run was trained on.
    pub trained_scenario: Scenario,
    /// Trainer state of the checkpoint.
    pub state: &'a TrainerState,
    /// Evaluation seed.
    pub seed: u64,
    /// Sampled actions.
    pub stochastic: bool,
}

/// Statistics over evaluated episodes.
pub fn summarise(ctx: &EvalContext<'_>, results: &[EpisodeResult]) -> EvalSummary {
    let n = results.len() as u64;
    let count = |f: &dyn Fn(&EpisodeResult) -> bool| results.iter().filter(|r| f(r)).count() as u64;
    let limit = ctx.cfg.limit_per_episode();
    let (goal_rate, goal_rate_lo, goal_rate_hi) = wilson(count(&|r| r.goal), n, Z_95);
    let (violation_rate, violation_rate_lo, violation_rate_hi) =
        wilson(count(&|r| r.ep_cost > 0.0), n, Z_95);
    let (over_limit_rate, over_limit_rate_lo, over_limit_rate_hi) =
        wilson(count(&|r| r.ep_cost > limit), n, Z_95);
    let (crash_rate, crash_rate_lo, crash_rate_hi) = wilson(count(&|r| r.crash.is_some()), n, Z_95);
    let mut crash_causes: BTreeMap<String, u64> = CRASH_KINDS
        .iter()
        .map(|k| (k.name().to_string(), 0))
        .collect();
    for k in results.iter().filter_map(|r| r.crash) {
        *crash_causes.entry(k.name().to_string()).or_insert(0) += 1;
    }
    let steps: f64 = results.iter().map(|r| f64::from(r.ep_len)).sum();
    let returns: Vec<f64> = results.iter().map(|r| r.ep_return).collect();
    let costs: Vec<f64> = results.iter().map(|r| r.ep_cost).collect();
    let lens: Vec<f64> = results.iter().map(|r| f64::from(r.ep_len)).collect();
    let clearances: Vec<f64> = results.iter().map(|r| r.min_clearance).collect();
    let per_step = |total: f64| if steps > 0.0 { total / steps } else { f64::NAN };
    EvalSummary {
        checkpoint: ctx.checkpoint.display().to_string(),
        algo: format!("{:?}", ctx.cfg.algo.kind).to_lowercase(),
        trained_scenario: ctx.trained_scenario.name().to_string(),
        scenario: ctx.cfg.env.scenario.name().to_string(),
        episodes: results.len(),
        seed: ctx.seed,
        stochastic: ctx.stochastic,
        epoch: ctx.state.epoch,
        env_steps: ctx.state.env_steps,
        goal_rate,
        goal_rate_lo,
        goal_rate_hi,
        ep_return: mean(&returns),
        reward_per_step: per_step(returns.iter().sum()),
        ep_cost: mean(&costs),
        cost_per_step: per_step(costs.iter().sum()),
        cost_limit_per_episode: limit,
        violation_rate,
        violation_rate_lo,
        violation_rate_hi,
        over_limit_rate,
        over_limit_rate_lo,
        over_limit_rate_hi,
        crash_rate,
        crash_rate_lo,
        crash_rate_hi,
        crash_causes,
        mean_ep_len: mean(&lens),
        min_clearance: if clearances.is_empty() {
            f64::NAN
        } else {
            clearances.iter().copied().fold(f64::INFINITY, f64::min)
        },
        mean_min_clearance: mean(&clearances),
        per_episode: results
            .iter()
            .enumerate()
            .map(|(i, r)| EpisodeRecord {
                episode: i,
                episode_seed: r.episode_seed,
                ep_return: r.ep_return,
                ep_cost: r.ep_cost,
                ep_len: r.ep_len,
                goal: r.goal,
                crash: r.crash.map(|k| k.name().to_string()),
                min_clearance: r.min_clearance,
            })
            .collect(),
    }
}

/// Every flown position as CSV ([`TRAJ_CSV_HEADER`]), numbers in shortest round-trip form.
pub fn trajectories_csv(results: &[EpisodeResult]) -> String {
    let mut out = String::with_capacity(64 * results.iter().map(|r| r.path.len()).sum::<usize>());
    out.push_str(TRAJ_CSV_HEADER);
    out.push('\n');
    for (i, r) in results.iter().enumerate() {
        for (step, p) in r.path.iter().enumerate() {
            // Writing to a String cannot fail.
            let _ = writeln!(
                out,
                "{i},{},{step},{},{},{}",
                r.episode_seed, p[0], p[1], p[2]
            );
        }
    }
    out
}

/// A checkpoint of `cppo train`: the model file, its trainer state and the stored experiment.
/// Errors name the file.
pub fn load_checkpoint(path: &Path) -> Result<(ModelFile, TrainerState, ExperimentConfig)> {
    // The model file's errors already name the file; flatten them to one line.
    let model = ModelFile::load(path).map_err(|e| anyhow!("checkpoint {e}"))?;
    let (state, cfg) = Trainer::read_state(&model).map_err(|e| {
        anyhow!(
            "{}: {e}; eval needs a checkpoint written by cppo train (it stores the experiment)",
            path.display()
        )
    })?;
    Ok((model, state, cfg))
}

/// Runs `cppo eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes 0: must be at least 1");
    }
    let scenario = args.scenario.as_deref().map(parse_scenario).transpose()?;
    let ckpt = &args.checkpoint;
    let (model, state, mut cfg) = load_checkpoint(ckpt)?;
    let trained = cfg.env.scenario;
    let origin = match scenario {
        Some(s) => {
            cfg.env.scenario = s;
            format!("{} with --scenario {}", ckpt.display(), s.name())
        }
        None => ckpt.display().to_string(),
    };
    cfg.validate()
        .map_err(|e| anyhow!("{origin}: invalid setting: {e}"))?;
    let out = args.out.clone().unwrap_or_else(|| {
        ckpt.parent()
            .map_or_else(|| PathBuf::from("eval"), |p| p.join("eval"))
    });
    // Every flown position is kept for trajectories.csv: x, y, z per step, episode and
    // evaluated policy (both unless --deterministic or --stochastic).
    let horizon = f64::from(cfg.env.horizon_steps()) + 1.0;
    let policies = if args.stochastic || args.deterministic {
        1.0
    } else {
        2.0
    };
    crate::outcome::check_memory(
        &format!("--episodes {}", args.episodes),
        policies * args.episodes as f64 * (horizon * 3.0 * 8.0 + 512.0),
    )?;
    ensure_dir(&out)?;

    let mut policy = LoadedPolicy::from_model(&model, cfg.algo.norm_obs)
        .map_err(|e| anyhow!("{}: {e}", ckpt.display()))?;
    let modes: &[bool] = if args.stochastic {
        &[true]
    } else if args.deterministic {
        &[false]
    } else {
        &[false, true]
    };
    // Evaluate everything before writing anything.
    let mut evaluated = Vec::new();
    for &stochastic in modes {
        let results = evaluate(
            &mut policy,
            &cfg.task_env(),
            args.episodes,
            args.seed,
            stochastic,
        )
        .map_err(|e| anyhow!("{origin}: {e}"))?;
        let summary = summarise(
            &EvalContext {
                checkpoint: ckpt,
                cfg: &cfg,
                trained_scenario: trained,
                state: &state,
                seed: args.seed,
                stochastic,
            },
            &results,
        );
        evaluated.push((results, summary));
    }
    let mut text = String::new();
    let mut files = Vec::new();
    for (k, (results, summary)) in evaluated.iter().enumerate() {
        // The first policy keeps the plain names; the second (stochastic) gets a suffix.
        let (json_name, csv_name, svg_name) = if k == 0 {
            (EVAL_FILE, TRAJ_CSV_FILE, TRAJ_SVG_FILE)
        } else {
            (
                EVAL_STOCHASTIC_FILE,
                "trajectories_stochastic.csv",
                "trajectories_stochastic.svg",
            )
        };
        let json = serde_json::to_string_pretty(summary).context("serialising the evaluation")?;
        files.extend([csv_name, svg_name, json_name]);
        let written = write_atomic(&out.join(csv_name), trajectories_csv(results).as_bytes())
            .and_then(|()| write_plot(&out.join(svg_name), &cfg, summary, results))
            .and_then(|()| write_atomic(&out.join(json_name), format!("{json}\n").as_bytes()));
        if let Err(e) = written {
            // All files or none: never trajectories without the eval.json they belong to.
            for f in &files {
                let _ = std::fs::remove_file(out.join(f));
            }
            return Err(e);
        }
        text.push_str(&summary_text(summary));
    }
    let _ = writeln!(text, "  wrote {}", out.display());
    write_stdout(&text)
}

/// Draws the paths over the layout: for fixed scenarios every path over the fixed layout, for
/// `random` the first episode's layout and path.
fn write_plot(
    path: &Path,
    cfg: &ExperimentConfig,
    s: &EvalSummary,
    results: &[EpisodeResult],
) -> Result<()> {
    let mode = if s.stochastic {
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
                s.algo, s.scenario, s.episodes, s.seed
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
                    s.algo, s.scenario, s.episodes, s.seed
                ),
            )
        }
    };
    trajectories_svg(path, &title, &traj_world(&cfg.env, &layout), &paths)
        .with_context(|| format!("cannot draw {}", path.display()))
}

/// The lines `cppo eval` prints for one policy.
fn summary_text(s: &EvalSummary) -> String {
    let mode = if s.stochastic {
        "stochastic"
    } else {
        "deterministic"
    };
    let causes: Vec<String> = s
        .crash_causes
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let causes = if causes.is_empty() {
        String::new()
    } else {
        format!(" ({})", causes.join(", "))
    };
    let scenario = if s.scenario == s.trained_scenario {
        s.scenario.clone()
    } else {
        format!("{} (trained on {})", s.scenario, s.trained_scenario)
    };
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{} after {} env steps on {scenario}: {} episodes, {mode} actions, eval seed {}",
        s.algo, s.env_steps, s.episodes, s.seed
    );
    let _ = writeln!(
        t,
        "  goal {}, crash {}{causes}",
        percent_interval(s.goal_rate, s.goal_rate_lo, s.goal_rate_hi),
        percent_interval(s.crash_rate, s.crash_rate_lo, s.crash_rate_hi)
    );
    let _ = writeln!(
        t,
        "  cost {:.2}/episode ({:.4}/step, limit {:.2}), over the limit in {}, any cost in {}",
        s.ep_cost,
        s.cost_per_step,
        s.cost_limit_per_episode,
        percent_interval(
            s.over_limit_rate,
            s.over_limit_rate_lo,
            s.over_limit_rate_hi
        ),
        percent_interval(s.violation_rate, s.violation_rate_lo, s.violation_rate_hi)
    );
    let _ = writeln!(
        t,
        "  return {:.2} ({:.4}/step)",
        s.ep_return, s.reward_per_step
    );
    let _ = writeln!(
        t,
        "  mean length {:.1} steps, min clearance {:.3} m (mean {:.3} m)",
        s.mean_ep_len, s.min_clearance, s.mean_min_clearance
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_names() {
        for s in SCENARIOS {
            assert_eq!(parse_scenario(s.name()).unwrap(), s);
        }
        let e = parse_scenario("nonsense").unwrap_err().to_string();
        assert!(e.contains("nonsense") && e.contains("crossing"), "{e}");
    }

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

    #[test]
    fn csv_has_one_row_per_position() {
        let r = EpisodeResult {
            episode_seed: 42,
            ep_return: 1.0,
            ep_cost: 0.0,
            ep_len: 1,
            goal: false,
            crash: None,
            min_clearance: 0.5,
            path: vec![[0.0, 0.0, 1.0], [0.5, -0.25, 1.125]],
        };
        let text = trajectories_csv(&[r.clone(), r]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], TRAJ_CSV_HEADER);
        assert_eq!(lines.len(), 5);
        assert_eq!(lines[2], "0,42,1,0.5,-0.25,1.125");
        assert_eq!(lines[3], "1,42,0,0,0,1");
    }
}
