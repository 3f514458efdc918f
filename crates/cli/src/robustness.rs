//! `cppo robustness`: how a trained policy degrades under perturbations.
//!
//! Evaluates one or more checkpoints (e.g. the seeds of one configuration) over a grid of
//! perturbation settings (`--sweep KEY=LO:HI:N`, repeatable; one key at a time, or their
//! Cartesian product with `--grid`; `--stress` adds the default stress set) and writes, in the
//! output folder (default `<first checkpoint's folder>/robustness`):
//!
//! - [`CSV_FILE`] (`robustness.csv`, columns [`CSV_HEADER`]): one row per point and checkpoint
//!   (`run` = its index) plus one pooled row per point (`run` = `all`, episodes of every
//!   checkpoint together): goal rate, mean episode cost, violation rate (episodes with any
//!   cost), over-limit rate and crash rate, each with a 95 % interval (Wilson for rates, a
//!   bootstrap over episodes for the mean cost);
//! - [`SVG_FILE`] (`robustness.svg`): per sweep, each metric against the perturbation (pooled
//!   line and interval band, every checkpoint as a thin line), the nominal point marked, the
//!   cost limit drawn.
//!
//! The base of every point is the checkpoint's own experiment with `env.perturb` switched off
//! (the nominal simulator), so that policies trained with and without randomisation face the
//! same conditions; `--keep-perturb` keeps the checkpoint's perturbations instead. Every point
//! runs the same held-out episode seeds (`--seed`), deterministic (mean) actions. Points run in
//! parallel (`--jobs`); each is single-threaded, so the files do not depend on the thread count.
//!
//! Sweep keys are full experiment keys (`env.perturb.airframe.mass_scale`, …) or these
//! shorthands, whose nominal values are marked in the plot:
//!
//! | key | sets | nominal |
//! | --- | --- | --- |
//! | `mass` | `env.perturb.airframe.mass_scale` (× nominal mass) | 1 |
//! | `kf` | `env.perturb.airframe.kf_scale` (× nominal KF) | 1 |
//! | `km` | `env.perturb.airframe.km_scale` | 1 |
//! | `inertia` | `env.perturb.airframe.inertia_scale` | 1 |
//! | `motor_tau` | `env.perturb.motor.tau` (s) | 0 |
//! | `delay` | `env.perturb.action_delay` (control steps, integer) | 0 |
//! | `wind` | `env.perturb.wind.speed` = v (m/s) and `gust_sigma` = v/4 | 0 |
//! | `obs_noise` | `env.perturb.obs_noise.{pos,rpy,vel,rate}` = v × [`REALISTIC_OBS_SIGMA`] | 0 |
//!
//! The default stress set ([`STRESS`]): mass 0.8–1.2×, KF 0.9–1.1×, motor lag 0–50 ms, delay
//! 0–2 steps, wind 0–2 m/s with gusts, observation noise 0–2× the realistic σ.

use crate::eval_cmd::{load_checkpoint, summarise, EvalContext};
use crate::experiment::{ensure_dir, override_config, parse_override, write_atomic, Override};
use crate::plots::{finite_range, nice_range, palette, plot_err, render_svg, FONT};
use crate::stats::{mean_ci, percent_interval, BootstrapConfig};
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{evaluate, ExperimentConfig, LoadedPolicy, TrainerState};
use cppo_env::PerturbConfig;
use cppo_nets::ModelFile;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use plotters::prelude::*;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

/// Table file name.
pub const CSV_FILE: &str = "robustness.csv";
/// Figure file name.
pub const SVG_FILE: &str = "robustness.svg";
/// Header of [`CSV_FILE`].
pub const CSV_HEADER: &str = "sweep,point,value,nominal,run,checkpoint,episodes,goal_rate,goal_rate_lo,goal_rate_hi,ep_cost,ep_cost_lo,ep_cost_hi,cost_limit,violation_rate,violation_rate_lo,violation_rate_hi,over_limit_rate,over_limit_rate_lo,over_limit_rate_hi,crash_rate,crash_rate_lo,crash_rate_hi";

/// Realistic observation noise σ of a Crazyflie 2.x state estimate: position 0.01 m,
/// attitude 0.01 rad, velocity 0.03 m/s, body rates 0.02 rad/s (the numbers of
/// `configs/cppo-robust.toml`, whose comments give their sources).
pub const REALISTIC_OBS_SIGMA: [f64; 4] = [0.01, 0.01, 0.03, 0.02];

/// The default stress set: `(key, lo, hi, points)`.
pub const STRESS: [(&str, f64, f64, usize); 6] = [
    ("mass", 0.8, 1.2, 5),
    ("kf", 0.9, 1.1, 5),
    ("motor_tau", 0.0, 0.05, 6),
    ("delay", 0.0, 2.0, 3),
    ("wind", 0.0, 2.0, 5),
    ("obs_noise", 0.0, 2.0, 5),
];

/// One swept key.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// The key as given (shorthand or full key).
    pub key: String,
    /// The values, in order.
    pub values: Vec<f64>,
    /// The nominal value (marked in the plot), if known.
    pub nominal: Option<f64>,
    /// Integer-valued key.
    pub integer: bool,
}

/// Parses `KEY=LO:HI:N`; errors name the argument and what was expected.
pub fn parse_sweep(s: &str) -> Result<Sweep> {
    let (key, range) = s
        .split_once('=')
        .ok_or_else(|| anyhow!("--sweep {s:?}: expected KEY=LO:HI:N"))?;
    let key = key.trim();
    let parts: Vec<&str> = range.split(':').map(str::trim).collect();
    if parts.len() != 3 {
        bail!("--sweep {s:?}: expected KEY=LO:HI:N (three numbers after '=')");
    }
    let num = |t: &str, what: &str| -> Result<f64> {
        t.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| anyhow!("--sweep {s:?}: {what} {t:?} is not a finite number"))
    };
    let lo = num(parts[0], "LO")?;
    let hi = num(parts[1], "HI")?;
    let n: usize = parts[2]
        .parse()
        .ok()
        .filter(|&n| (1..=1000).contains(&n))
        .ok_or_else(|| {
            anyhow!(
                "--sweep {s:?}: N {:?} must be an integer in 1..=1000",
                parts[2]
            )
        })?;
    if lo > hi {
        bail!("--sweep {s:?}: LO {lo} is larger than HI {hi}");
    }
    if n == 1 && lo != hi {
        bail!("--sweep {s:?}: one point needs LO = HI");
    }
    let (nominal, integer) = key_kind(key).map_err(|e| anyhow!("--sweep {s:?}: {e}"))?;
    let values: Vec<f64> = (0..n)
        .map(|i| {
            if n == 1 {
                lo
            } else {
                // Rounded to 12 decimals: 0.03, not 0.030000000000000006.
                let v = lo + (hi - lo) * i as f64 / (n - 1) as f64;
                (v * 1e12).round() / 1e12
            }
        })
        .collect();
    if integer && values.iter().any(|v| v.fract() != 0.0 || *v < 0.0) {
        bail!("--sweep {s:?}: {key} takes whole numbers >= 0; choose LO, HI and N so that every point is one");
    }
    Ok(Sweep {
        key: key.to_string(),
        values,
        nominal,
        integer,
    })
}

/// `(full keys, nominal, integer)` of a shorthand.
fn shorthand(key: &str) -> Option<(&'static [&'static str], f64, bool)> {
    Some(match key {
        "mass" => (&["env.perturb.airframe.mass_scale"][..], 1.0, false),
        "kf" => (&["env.perturb.airframe.kf_scale"][..], 1.0, false),
        "km" => (&["env.perturb.airframe.km_scale"][..], 1.0, false),
        "inertia" => (&["env.perturb.airframe.inertia_scale"][..], 1.0, false),
        "motor_tau" => (&["env.perturb.motor.tau"][..], 0.0, false),
        "delay" => (&["env.perturb.action_delay"][..], 0.0, true),
        "wind" => (
            &["env.perturb.wind.speed", "env.perturb.wind.gust_sigma"][..],
            0.0,
            false,
        ),
        "obs_noise" => (
            &[
                "env.perturb.obs_noise.pos",
                "env.perturb.obs_noise.rpy",
                "env.perturb.obs_noise.vel",
                "env.perturb.obs_noise.rate",
            ][..],
            0.0,
            false,
        ),
        _ => return None,
    })
}

/// The overrides that set `key` to `v`.
fn overrides_for(sweep: &Sweep, v: f64) -> Result<Vec<Override>> {
    let fmt = |x: f64| {
        if sweep.integer {
            format!("{}", x as i64)
        } else {
            // A TOML float, never an integer literal (keys are f64).
            let t = format!("{x:?}");
            if t.contains('.') || t.contains('e') {
                t
            } else {
                format!("{t}.0")
            }
        }
    };
    let pairs: Vec<(String, f64)> = match (sweep.key.as_str(), shorthand(&sweep.key)) {
        ("wind", Some((keys, _, _))) => vec![(keys[0].into(), v), (keys[1].into(), v / 4.0)],
        ("obs_noise", Some((keys, _, _))) => keys
            .iter()
            .zip(REALISTIC_OBS_SIGMA)
            .map(|(k, s)| (k.to_string(), v * s))
            .collect(),
        (_, Some((keys, _, _))) => vec![(keys[0].into(), v)],
        (k, None) => vec![(k.to_string(), v)],
    };
    pairs
        .into_iter()
        .map(|(k, x)| parse_override(&format!("{k}={}", fmt(x))))
        .collect()
}

/// The nominal value (if known) of a swept key and whether it takes whole numbers; an error
/// for a key that is neither a shorthand nor a full `env.` key.
fn key_kind(key: &str) -> Result<(Option<f64>, bool)> {
    if let Some((_, nominal, integer)) = shorthand(key) {
        return Ok((Some(nominal), integer));
    }
    if !key.starts_with("env.") {
        bail!(
            "unknown key {key:?}, expected one of mass, kf, km, inertia, motor_tau, delay, wind, obs_noise or a full key such as env.perturb.wind.gust_sigma"
        );
    }
    Ok(match key {
        "env.perturb.action_delay" => (Some(0.0), true),
        _ if key.ends_with("_scale") => (Some(1.0), false),
        _ => (None, false),
    })
}

/// The configuration of one point of `train.eval_points` (`"KEY=VALUE"`, several joined by
/// `;`, keys as `--sweep`'s) for a run of `base`: the nominal task of `base` (its
/// `[env.perturb]` off) with the point's keys set, as `cppo robustness` evaluates a point.
/// Errors name `train.eval_points[index]` and the point.
pub fn eval_point_config(
    base: &ExperimentConfig,
    index: usize,
    point: &str,
) -> Result<ExperimentConfig> {
    let origin = format!("train.eval_points[{index}] = {point:?}");
    let mut overrides = Vec::new();
    let mut keys = Vec::new();
    for pair in point.split(';') {
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| anyhow!("{origin}: {pair:?} is not KEY=VALUE"))?;
        let (key, value) = (key.trim(), value.trim());
        let (nominal, integer) = key_kind(key).map_err(|e| anyhow!("{origin}: {e}"))?;
        let v = value
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                anyhow!("{origin}: the value {value:?} of {key} is not a finite number")
            })?;
        if integer && v.fract() != 0.0 {
            bail!("{origin}: {key} takes a whole number of control steps, got {value}");
        }
        if keys.contains(&key) {
            bail!("{origin}: {key} is set twice");
        }
        keys.push(key);
        let sweep = Sweep {
            key: key.to_string(),
            values: vec![v],
            nominal,
            integer,
        };
        overrides.extend(overrides_for(&sweep, v).with_context(|| origin.clone())?);
    }
    let mut nominal = base.clone();
    nominal.env.perturb = PerturbConfig::default();
    override_config(&nominal, &overrides, &origin)
}

/// The configurations of `cfg`'s `train.eval_points`, in order, each checked: its keys, its
/// values, and that it leaves the observation as the run's policy sees it (a point that
/// changed it could not be validated). Errors name the entry.
pub fn eval_point_configs(cfg: &ExperimentConfig) -> Result<Vec<ExperimentConfig>> {
    let layout = cppo_env::obs_layout(&cfg.task_env());
    cfg.train
        .eval_points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c = eval_point_config(cfg, i, p)?;
            if cppo_env::obs_layout(&c.task_env()) != layout {
                bail!(
                    "train.eval_points[{i}] = {p:?}: changes the observation the policy sees \
                     (expected keys that perturb the task, such as delay=2 or mass=0.8)"
                );
            }
            Ok(c)
        })
        .collect()
}

/// One evaluated setting.
#[derive(Debug, Clone)]
struct Point {
    /// Sweep name (keys joined by `×` in a grid).
    sweep: String,
    /// `key=value` pairs.
    label: String,
    /// Value of the (first) swept key.
    value: f64,
    /// Nominal value of that key.
    nominal: Option<f64>,
    overrides: Vec<Override>,
    /// Index of the sweep (panel) and of the series within it (grid: other keys' values).
    panel: usize,
    series: String,
}

fn points(sweeps: &[Sweep], grid: bool) -> Result<Vec<Point>> {
    let mut out = Vec::new();
    if grid && sweeps.len() > 1 {
        let name: Vec<&str> = sweeps.iter().map(|s| s.key.as_str()).collect();
        let name = name.join("×");
        let total: usize = sweeps.iter().map(|s| s.values.len()).product();
        for mut idx in 0..total {
            let mut vals = Vec::with_capacity(sweeps.len());
            for s in sweeps.iter().rev() {
                vals.push(s.values[idx % s.values.len()]);
                idx /= s.values.len();
            }
            vals.reverse();
            let mut overrides = Vec::new();
            let mut labels = Vec::new();
            for (s, v) in sweeps.iter().zip(&vals) {
                overrides.extend(overrides_for(s, *v)?);
                labels.push(format!("{}={v}", s.key));
            }
            out.push(Point {
                sweep: name.clone(),
                label: labels.join(";"),
                value: vals[0],
                nominal: sweeps[0].nominal,
                overrides,
                panel: 0,
                series: labels[1..].join(";"),
            });
        }
    } else {
        for (i, s) in sweeps.iter().enumerate() {
            for &v in &s.values {
                out.push(Point {
                    sweep: s.key.clone(),
                    label: format!("{}={v}", s.key),
                    value: v,
                    nominal: s.nominal,
                    overrides: overrides_for(s, v)?,
                    panel: i,
                    series: String::new(),
                });
            }
        }
    }
    Ok(out)
}

/// Statistics of one (point, checkpoint or pooled) cell.
#[derive(Debug, Clone)]
struct Cell {
    episodes: usize,
    goal: (f64, f64, f64),
    cost: (f64, f64, f64),
    violation: (f64, f64, f64),
    over_limit: (f64, f64, f64),
    crash: (f64, f64, f64),
}

struct Loaded {
    path: PathBuf,
    model: ModelFile,
    state: TrainerState,
    cfg: ExperimentConfig,
}

fn cell(
    ckpt: &Loaded,
    cfg: &ExperimentConfig,
    results: &[cppo_algo::EpisodeResult],
    seed: u64,
) -> Cell {
    let s = summarise(
        &EvalContext {
            checkpoint: &ckpt.path,
            cfg,
            trained_scenario: ckpt.cfg.env.scenario,
            epoch: ckpt.state.epoch,
            env_steps: ckpt.state.env_steps,
            seed,
            stochastic: false,
        },
        results,
    );
    let costs: Vec<f64> = results.iter().map(|r| r.ep_cost).collect();
    let ci = mean_ci(
        &costs,
        &BootstrapConfig {
            reps: 1000,
            seed: 0,
            level: 0.95,
        },
    );
    Cell {
        episodes: results.len(),
        goal: (s.goal_rate, s.goal_rate_lo, s.goal_rate_hi),
        cost: (ci.point, ci.lo, ci.hi),
        violation: (s.violation_rate, s.violation_rate_lo, s.violation_rate_hi),
        over_limit: (
            s.over_limit_rate,
            s.over_limit_rate_lo,
            s.over_limit_rate_hi,
        ),
        crash: (s.crash_rate, s.crash_rate_lo, s.crash_rate_hi),
    }
}

/// Results of one point: one cell per checkpoint, then the pooled cell.
struct PointResult {
    cells: Vec<Cell>,
    pooled: Cell,
    cost_limit: f64,
}

/// Arguments of `cppo robustness`, validated.
#[derive(Debug, Clone)]
pub struct RobustnessRequest {
    /// Checkpoints to evaluate (at least one).
    pub checkpoints: Vec<PathBuf>,
    /// The sweeps (at least one), `--stress`'s set included.
    pub sweeps: Vec<Sweep>,
    /// Every combination of the sweeps instead of one sweep at a time.
    pub grid: bool,
    /// Episodes per point and checkpoint (at least 1).
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Keep the checkpoint's own `env.perturb` as the base.
    pub keep_perturb: bool,
    /// Points evaluated in parallel (0: one per core).
    pub jobs: usize,
    /// Output folder.
    pub out: PathBuf,
    /// No progress bar.
    pub quiet: bool,
}

/// Runs `cppo robustness`.
pub fn run(req: &RobustnessRequest) -> Result<()> {
    let sweeps = &req.sweeps;
    let pts = points(sweeps, req.grid)?;
    let loaded = req
        .checkpoints
        .iter()
        .map(|path| {
            let (model, state, cfg) = load_checkpoint(path)?;
            Ok(Loaded {
                path: path.clone(),
                model,
                state,
                cfg,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    // Every point's configuration is checked before anything runs or is written.
    let mut configs = Vec::with_capacity(pts.len() * loaded.len());
    for point in &pts {
        for ckpt in &loaded {
            let mut base = ckpt.cfg.clone();
            if !req.keep_perturb {
                base.env.perturb = PerturbConfig::default();
            }
            let origin = format!("{} with --sweep {}", ckpt.path.display(), point.label);
            configs.push(override_config(&base, &point.overrides, &origin)?);
        }
    }
    let out = &req.out;
    ensure_dir(out)?;

    let jobs = if req.jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        req.jobs
    };
    let tasks = configs.len() as u64;
    let bar = if !req.quiet && std::io::stderr().is_terminal() {
        let bar = ProgressBar::with_draw_target(Some(tasks), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} evaluations ({elapsed}) {msg}")
                .expect("static template"),
        );
        bar.set_message(format!(
            "{} points × {} checkpoints × {} episodes",
            pts.len(),
            loaded.len(),
            req.episodes
        ));
        bar
    } else {
        ProgressBar::hidden()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("starting the worker threads")?;
    // configs is point-major: config i is point i / n_ckpts, checkpoint i % n_ckpts.
    let n_ckpts = loaded.len();
    let evals: Vec<Result<Vec<cppo_algo::EpisodeResult>>> = pool.install(|| {
        configs
            .par_iter()
            .enumerate()
            .map(|(i, cfg)| {
                let ckpt = &loaded[i % n_ckpts];
                let mut policy = LoadedPolicy::from_model(&ckpt.model, cfg.algo.norm_obs)
                    .map_err(|e| anyhow!("{}: {e}", ckpt.path.display()))?;
                let episodes =
                    evaluate(&mut policy, &cfg.task_env(), req.episodes, req.seed, false)
                        .map_err(|e| anyhow!("{}: {e}", ckpt.path.display()));
                bar.inc(1);
                episodes
            })
            .collect()
    });
    bar.finish_and_clear();
    let evals: Vec<Vec<cppo_algo::EpisodeResult>> = evals.into_iter().collect::<Result<_>>()?;

    let mut results = Vec::with_capacity(pts.len());
    for point in 0..pts.len() {
        let mut cells = Vec::with_capacity(n_ckpts);
        let mut all = Vec::new();
        for (ckpt_index, ckpt) in loaded.iter().enumerate() {
            let k = point * n_ckpts + ckpt_index;
            cells.push(cell(ckpt, &configs[k], &evals[k], req.seed));
            all.extend(evals[k].iter().cloned());
        }
        let first = point * n_ckpts;
        let pooled = cell(&loaded[0], &configs[first], &all, req.seed);
        results.push(PointResult {
            cells,
            pooled,
            cost_limit: configs[first].limit_per_episode(),
        });
    }

    let csv = table(&pts, &loaded, &results)?;
    write_atomic(&out.join(CSV_FILE), &csv)?;
    let svg = figure(sweeps, &pts, &results, req.grid)?;
    write_atomic(&out.join(SVG_FILE), svg.as_bytes())?;
    print!("{}", markdown(&pts, &results));
    eprintln!(
        "wrote {} and {}",
        out.join(CSV_FILE).display(),
        out.join(SVG_FILE).display()
    );
    Ok(())
}

/// The rows of [`CSV_FILE`]: per point, one per checkpoint and the pooled one. Numbers in
/// Rust's shortest round-trip form; fields quoted where CSV needs it.
fn table(pts: &[Point], loaded: &[Loaded], results: &[PointResult]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(CSV_HEADER.split(','))?;
    let mut row = |p: &Point, run: &str, ckpt: &str, c: &Cell, limit: f64| {
        let mut fields = vec![
            p.sweep.clone(),
            p.label.clone(),
            p.value.to_string(),
            p.nominal.map_or(String::new(), |v| v.to_string()),
            run.to_string(),
            ckpt.to_string(),
            c.episodes.to_string(),
        ];
        let interval = |x: (f64, f64, f64)| [x.0.to_string(), x.1.to_string(), x.2.to_string()];
        fields.extend(interval(c.goal));
        fields.extend(interval(c.cost));
        fields.push(limit.to_string());
        for x in [c.violation, c.over_limit, c.crash] {
            fields.extend(interval(x));
        }
        w.write_record(&fields)
    };
    for (p, r) in pts.iter().zip(results) {
        for (i, (c, l)) in r.cells.iter().zip(loaded).enumerate() {
            row(
                p,
                &i.to_string(),
                &l.path.display().to_string(),
                c,
                r.cost_limit,
            )?;
        }
        row(p, "all", "", &r.pooled, r.cost_limit)?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

/// The pooled numbers as a Markdown table (stdout).
fn markdown(pts: &[Point], results: &[PointResult]) -> String {
    let mut out = String::from(
        "| point | goal rate | mean ep cost (limit) | violation rate | crash rate | seeds with goal ≥ 95 %, cost ≤ limit, crash ≤ 1 % |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for (p, r) in pts.iter().zip(results) {
        let pc = |x: (f64, f64, f64)| percent_interval(x.0, x.1, x.2);
        let ok = r
            .cells
            .iter()
            .filter(|c| c.goal.0 >= 0.95 && c.cost.0 <= r.cost_limit && c.crash.0 <= 0.01)
            .count();
        let _ = writeln!(
            out,
            "| {} | {} | {:.2} [{:.2}, {:.2}] ({}) | {} | {} | {ok}/{} |",
            p.label,
            pc(r.pooled.goal),
            r.pooled.cost.0,
            r.pooled.cost.1,
            r.pooled.cost.2,
            r.cost_limit,
            pc(r.pooled.violation),
            pc(r.pooled.crash),
            r.cells.len()
        );
    }
    out
}

/// Metric accessors of the figure's columns: (title, value, is a rate).
type Metric = (&'static str, fn(&Cell) -> (f64, f64, f64), bool);
const METRICS: [Metric; 4] = [
    ("goal rate", |c| c.goal, true),
    ("mean episode cost", |c| c.cost, false),
    ("violation rate", |c| c.violation, true),
    ("crash rate", |c| c.crash, true),
];

fn figure(sweeps: &[Sweep], pts: &[Point], results: &[PointResult], grid: bool) -> Result<String> {
    let panels = if grid && sweeps.len() > 1 {
        1
    } else {
        sweeps.len()
    };
    let (w, h) = (330u32, 260u32);
    let title_h = 40;
    render_svg((w * 4, h * panels as u32 + title_h), |root| {
        let body = root
            .titled(
                "robustness: pooled over checkpoints (thick, 95 % band) and per checkpoint (thin)",
                (FONT, 18),
            )
            .map_err(plot_err)?;
        let areas = body.split_evenly((panels, 4));
        for panel in 0..panels {
            let idx: Vec<usize> = (0..pts.len()).filter(|&i| pts[i].panel == panel).collect();
            let Some(&first) = idx.first() else { continue };
            let key = if grid && sweeps.len() > 1 {
                sweeps[0].key.clone()
            } else {
                sweeps[panel].key.clone()
            };
            let mut series: Vec<String> = Vec::new();
            for &i in &idx {
                if !series.contains(&pts[i].series) {
                    series.push(pts[i].series.clone());
                }
            }
            for (m, (name, get, rate)) in METRICS.iter().enumerate() {
                let area = &areas[panel * 4 + m];
                let xs = idx.iter().map(|&i| pts[i].value);
                let xr = nice_range(finite_range(xs), 0.04);
                let limit = results[first].cost_limit;
                let yr = if *rate {
                    (-0.02, 1.02)
                } else {
                    let ys = idx.iter().flat_map(|&i| {
                        let r = &results[i];
                        let p = get(&r.pooled);
                        std::iter::once(p.2)
                            .chain(std::iter::once(limit))
                            .chain(r.cells.iter().map(|c| get(c).0))
                    });
                    let (lo, hi) = nice_range(finite_range(ys.chain([0.0])), 0.05);
                    (lo.min(0.0), hi)
                };
                let mut chart = ChartBuilder::on(area)
                    .margin(8)
                    .caption(format!("{name} vs {key}"), (FONT, 14))
                    .x_label_area_size(30)
                    .y_label_area_size(44)
                    .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                    .map_err(plot_err)?;
                chart
                    .configure_mesh()
                    .light_line_style(BLACK.mix(0.04))
                    .bold_line_style(BLACK.mix(0.12))
                    .label_style((FONT, 11))
                    .x_labels(6)
                    .y_labels(6)
                    .draw()
                    .map_err(plot_err)?;
                if let Some(nom) = pts[first].nominal.filter(|v| *v >= xr.0 && *v <= xr.1) {
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(nom, yr.0), (nom, yr.1)],
                            4,
                            3,
                            BLACK.mix(0.5).stroke_width(1),
                        ))
                        .map_err(plot_err)?;
                }
                if !rate {
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(xr.0, limit), (xr.1, limit)],
                            6,
                            4,
                            RED.stroke_width(1),
                        ))
                        .map_err(plot_err)?;
                }
                for (si, s) in series.iter().enumerate() {
                    let colour = palette(si);
                    let sel: Vec<usize> = idx
                        .iter()
                        .copied()
                        .filter(|&i| &pts[i].series == s)
                        .collect();
                    let ncells = results[sel[0]].cells.len();
                    if ncells > 1 {
                        for c in 0..ncells {
                            let line: Vec<(f64, f64)> = sel
                                .iter()
                                .map(|&i| (pts[i].value, get(&results[i].cells[c]).0))
                                .filter(|p| p.1.is_finite())
                                .collect();
                            chart
                                .draw_series(LineSeries::new(
                                    line,
                                    colour.mix(0.35).stroke_width(1),
                                ))
                                .map_err(plot_err)?;
                        }
                    }
                    let band: Vec<(f64, f64)> = sel
                        .iter()
                        .map(|&i| (pts[i].value, get(&results[i].pooled).2))
                        .chain(
                            sel.iter()
                                .rev()
                                .map(|&i| (pts[i].value, get(&results[i].pooled).1)),
                        )
                        .filter(|p| p.1.is_finite())
                        .collect();
                    chart
                        .draw_series(std::iter::once(Polygon::new(
                            band,
                            colour.mix(0.15).filled(),
                        )))
                        .map_err(plot_err)?;
                    let line: Vec<(f64, f64)> = sel
                        .iter()
                        .map(|&i| (pts[i].value, get(&results[i].pooled).0))
                        .filter(|p| p.1.is_finite())
                        .collect();
                    chart
                        .draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
                        .map_err(plot_err)?;
                    let drawn = chart
                        .draw_series(line.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                        .map_err(plot_err)?;
                    if !s.is_empty() && m == 0 {
                        drawn.label(s.clone()).legend(move |(x, y)| {
                            PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2))
                        });
                    }
                }
                if m == 0 && series.len() > 1 {
                    chart
                        .configure_series_labels()
                        .label_font((FONT, 10))
                        .background_style(WHITE.mix(0.8))
                        .draw()
                        .map_err(plot_err)?;
                }
            }
        }
        Ok(())
    })
}

/// The output folder's files, for tests.
pub fn outputs(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join(CSV_FILE), dir.join(SVG_FILE))
}
