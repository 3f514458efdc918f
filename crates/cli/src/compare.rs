//! `cppo compare`: variants × seeds in parallel, deterministic and stochastic evaluation of
//! every final checkpoint, curves, the report's Table 2 with intervals, and plots. The runs
//! themselves are planned, executed and read back by [`crate::sweep`]; this module resolves
//! compare files and writes the report.
//!
//! Statistics treat the seed as the unit of replication: every figure is first computed per
//! run (e.g. the goal rate of its 100 evaluation episodes), then aggregated over seeds with a
//! bootstrap over seeds — the IQM for returns and costs, the mean for rates (equal to the
//! pooled rate when every run has the same number of episodes). Pooling the episodes of all
//! seeds into one Wilson interval would treat 500 episodes of 5 policies as independent and
//! give intervals that are too narrow.

use crate::experiment::{ensure_dir, load_experiment, parse_override, write_atomic, Override};
use crate::plots::{panel_svg, tradeoff_svg, Panel, Series, TradeoffPanel, TradeoffPoint};
use crate::stats::{
    iqm_ci, markdown_table, mean_ci, mean_of_finite, relative_change, summary_csv, BootstrapConfig,
    Estimate, Percent, SummaryRow,
};
use crate::sweep;
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{EpisodeResult, EpochMetrics, ExperimentConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One variant: a name and overrides of the base experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    /// Name (a folder name: letters, digits, `-`, `_`, `.`).
    pub name: String,
    /// Overrides, as dotted keys: `set = { "algo.kind" = "ppo" }`.
    #[serde(default)]
    pub set: toml::Table,
}

/// A compare file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CompareSpec {
    /// Base experiment file, relative to the compare file (default: the built-in defaults).
    pub base: Option<PathBuf>,
    /// Overrides applied to every variant, before its own.
    pub set: toml::Table,
    /// Seeds (default: 0, 1, 2, 3, 4).
    pub seeds: Vec<u64>,
    /// Evaluation episodes per run (default: 100).
    pub eval_episodes: usize,
    /// Evaluation seed; episode seeds are drawn from it, held out from training
    /// (default: 1000000).
    pub eval_seed: u64,
    /// Epochs averaged for the report-style training table (default: 20).
    pub table_last_epochs: usize,
    /// Variant whose cost the others are compared with (default: the first).
    pub baseline: Option<String>,
    /// The variants.
    pub variants: Vec<VariantSpec>,
}

impl Default for CompareSpec {
    fn default() -> Self {
        Self {
            base: None,
            set: toml::Table::new(),
            seeds: vec![0, 1, 2, 3, 4],
            eval_episodes: 100,
            eval_seed: 1_000_000,
            table_last_epochs: 20,
            baseline: None,
            variants: Vec::new(),
        }
    }
}

fn table_overrides(t: &toml::Table, origin: &str) -> Result<Vec<Override>> {
    // BTreeMap-ordered (toml::Table is ordered by key): deterministic.
    let mut out = Vec::new();
    for (k, v) in t {
        let text = format!("{k}={v}");
        let o = parse_override(&text).with_context(|| origin.to_string())?;
        out.push(Override {
            key: o.key,
            value: v.clone(),
            text,
        });
    }
    Ok(out)
}

/// A fully resolved run of a compare.
#[derive(Debug, Clone)]
pub struct PlannedRun {
    /// Variant name.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// Its experiment.
    pub cfg: ExperimentConfig,
    /// Its folder.
    pub dir: PathBuf,
}

/// Reads a compare file and resolves every run (all validated before anything runs).
pub fn resolve_runs(path: &Path, out: &Path) -> Result<(CompareSpec, Vec<PlannedRun>)> {
    let (spec, _) = crate::experiment::read_toml::<CompareSpec>(path)?;
    let origin = path.display().to_string();
    if spec.variants.is_empty() {
        bail!("{origin}: no [[variants]]: list at least one");
    }
    if spec.seeds.is_empty() {
        bail!("{origin}: seeds is empty");
    }
    if spec.eval_episodes == 0 {
        bail!("{origin}: eval_episodes must be >= 1");
    }
    if spec.table_last_epochs == 0 {
        bail!("{origin}: table_last_epochs must be >= 1");
    }
    let mut seen = std::collections::BTreeSet::new();
    for s in &spec.seeds {
        if !seen.insert(*s) {
            bail!("{origin}: seed {s} is listed twice");
        }
    }
    let mut names = std::collections::BTreeSet::new();
    for v in &spec.variants {
        let ok = !v.name.is_empty()
            && v.name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
            && v.name != "."
            && v.name != "..";
        if !ok {
            bail!(
                "{origin}: variant name {:?} must be letters, digits, '-', '_' or '.'",
                v.name
            );
        }
        if !names.insert(v.name.clone()) {
            bail!("{origin}: variant {:?} is listed twice", v.name);
        }
    }
    if let Some(b) = &spec.baseline {
        if !names.contains(b) {
            bail!("{origin}: baseline {b:?} is not one of the variants");
        }
    }
    let base = spec
        .base
        .as_ref()
        .map(|b| path.parent().unwrap_or(Path::new(".")).join(b));
    let common = table_overrides(&spec.set, &format!("{origin}: set"))?;
    let mut runs = Vec::new();
    for v in &spec.variants {
        let mut ov = common.clone();
        ov.extend(table_overrides(
            &v.set,
            &format!("{origin}: variant {}", v.name),
        )?);
        for &seed in &spec.seeds {
            let mut o = ov.clone();
            o.push(parse_override(&format!("seed={seed}"))?);
            let cfg = load_experiment(base.as_deref(), &o)
                .with_context(|| format!("{origin}: variant {}", v.name))?;
            runs.push(PlannedRun {
                variant: v.name.clone(),
                seed,
                cfg,
                dir: out.join("runs").join(&v.name).join(format!("seed{seed}")),
            });
        }
    }
    Ok((spec, runs))
}

/// What one finished run gives the report.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// The plan.
    pub run: PlannedRun,
    /// Learning curve.
    pub curve: Vec<EpochMetrics>,
    /// Evaluation episodes, mean actions.
    pub eval: Vec<EpisodeResult>,
    /// Evaluation episodes, sampled actions (the policy the Lagrangian constrains).
    pub eval_stochastic: Vec<EpisodeResult>,
}

/// The two evaluated policies of a run.
pub const POLICIES: [&str; 2] = ["deterministic", "stochastic"];

impl RunResult {
    /// The evaluation episodes of `policy` (one of [`POLICIES`]).
    pub fn episodes(&self, policy: &str) -> &[EpisodeResult] {
        if policy == "stochastic" {
            &self.eval_stochastic
        } else {
            &self.eval
        }
    }
}

/// Evaluation summary of one run and one policy (a row of `evals.csv`).
#[derive(Debug, Clone, Serialize)]
pub struct RunEval {
    /// Variant.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// `deterministic` (mean actions) or `stochastic` (sampled actions).
    pub policy: String,
    /// Environment steps trained.
    pub env_steps: u64,
    /// Wall seconds of training.
    pub wall_s: f64,
    /// Evaluation episodes.
    pub episodes: usize,
    /// Fraction reaching the goal.
    pub goal_rate: f64,
    /// Fraction crashing.
    pub crash_rate: f64,
    /// Fraction with any cost.
    pub violation_rate: f64,
    /// Fraction whose episode cost exceeds the limit.
    pub over_limit_rate: f64,
    /// Mean episode return.
    pub ep_return: f64,
    /// Mean episode cost.
    pub ep_cost: f64,
    /// Total reward / total steps.
    pub reward_per_step: f64,
    /// Total cost / total steps.
    pub cost_per_step: f64,
    /// Limit per episode.
    pub cost_limit: f64,
    /// Whether ep_cost <= cost_limit.
    pub meets_limit: bool,
    /// Training cost rate at the end (cumulative cost / steps).
    pub train_cost_rate: f64,
    /// Last-epochs mean training reward per step (the report's Table 2).
    pub train_reward_per_step: f64,
    /// Last-epochs mean training cost per step.
    pub train_cost_per_step: f64,
    /// Last-epochs mean training goal rate.
    pub train_goal_rate: f64,
    /// Last-epochs mean training crash rate.
    pub train_crash_rate: f64,
    /// Last-epochs mean training episode cost.
    pub train_ep_cost: f64,
    /// Final λ.
    pub final_lambda: f64,
}

fn summarise_run(r: &RunResult, last: usize, policy: &str) -> RunEval {
    let e = r.episodes(policy);
    let n = e.len().max(1) as f64;
    let steps: f64 = e.iter().map(|x| x.ep_len as f64).sum::<f64>().max(1.0);
    let fin = r.curve.last().copied().unwrap_or_default();
    let tail = &r.curve[r.curve.len().saturating_sub(last)..];
    let tmean = |f: fn(&EpochMetrics) -> f64| mean_of_finite(tail.iter().map(f));
    let ep_cost = e.iter().map(|x| x.ep_cost).sum::<f64>() / n;
    let limit = r.run.cfg.limit_per_episode();
    RunEval {
        variant: r.run.variant.clone(),
        seed: r.run.seed,
        policy: policy.to_string(),
        env_steps: fin.env_steps,
        wall_s: fin.wall_s,
        episodes: e.len(),
        goal_rate: e.iter().filter(|x| x.goal).count() as f64 / n,
        crash_rate: e.iter().filter(|x| x.crash.is_some()).count() as f64 / n,
        violation_rate: e.iter().filter(|x| x.ep_cost > 0.0).count() as f64 / n,
        over_limit_rate: e.iter().filter(|x| x.ep_cost > limit).count() as f64 / n,
        ep_return: e.iter().map(|x| x.ep_return).sum::<f64>() / n,
        ep_cost,
        reward_per_step: e.iter().map(|x| x.ep_return).sum::<f64>() / steps,
        cost_per_step: e.iter().map(|x| x.ep_cost).sum::<f64>() / steps,
        cost_limit: limit,
        meets_limit: ep_cost <= limit,
        train_cost_rate: fin.cost_rate,
        train_reward_per_step: tmean(|m| m.reward_per_step),
        train_cost_per_step: tmean(|m| m.cost_per_step),
        train_goal_rate: tmean(|m| m.goal_rate),
        train_crash_rate: tmean(|m| m.crash_rate),
        train_ep_cost: tmean(|m| m.ep_cost),
        final_lambda: fin.lambda,
    }
}

/// Options of `cppo compare`.
#[derive(Debug, Clone)]
pub struct CompareRequest {
    /// Compare file.
    pub config: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Parallel runs (0 = one per core); capped at the number of runs.
    pub jobs: usize,
    /// `--force`: replace the compare already in `out`.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
}

/// `cppo compare`: `cppo sweep` plan + run + collect on the local cores. The output folder is
/// a sweep folder: a rerun of the same compare skips the runs that are finished and resumes
/// interrupted ones; a folder holding anything else is refused unless `force`.
pub fn compare(req: &CompareRequest) -> Result<()> {
    let plan = sweep::make_plan(&req.config, &req.out)?;
    for r in &plan.runs {
        crate::train::check_run_memory(&r.cfg)
            .with_context(|| format!("variant {} seed {}", r.variant, r.seed))?;
    }
    ensure_dir(&req.out)?;
    let _lock = crate::outcome::FolderLock::acquire(&req.out)?;
    plan.claim_folder(req.force, sweep::OtherPlan::Refuse)?;
    plan.write()?;
    let indices: Vec<usize> = (0..plan.runs.len()).collect();
    let jobs = sweep::resolve_jobs(req.jobs, indices.len());
    if req.jobs > indices.len() {
        eprintln!("--jobs {}: capped at {jobs}, the number of runs", req.jobs);
    }
    // Installed before any run starts: Ctrl-C / SIGTERM stop every run after its epoch.
    crate::outcome::stop_flag();
    let bar = sweep::epoch_bar(&plan, &indices, req.quiet, jobs);
    let started = std::time::Instant::now();
    let outcomes = sweep::run_many(&plan, &indices, jobs, &bar)?;
    bar.finish_and_clear();
    let mut stopped = 0usize;
    let mut errors = Vec::new();
    for o in outcomes {
        match o {
            Err(e) if e.downcast_ref::<crate::outcome::Interrupted>().is_some() => stopped += 1,
            Err(e) => errors.push(e),
            Ok(_) => {}
        }
    }
    let failed = errors.len();
    if let Some(first) = errors.into_iter().next() {
        // A failed run is never a result: no table ranks the runs that did finish.
        if failed == 1 {
            return Err(first);
        }
        return Err(first.context(format!(
            "{failed} runs failed; this is the first (each failed run's folder holds {})",
            sweep::FAILED_FILE
        )));
    }
    if stopped > 0 {
        return Err(crate::outcome::Interrupted(format!(
            "compare stopped: {stopped} of {} runs interrupted (checkpoints saved), no summary \
             written; rerun the same command to continue",
            plan.runs.len()
        ))
        .into());
    }
    let wall = started.elapsed().as_secs_f64();
    sweep::collect(
        &plan,
        false,
        &format!("Wall time {wall:.1} s on {}.", threads(jobs)),
    )?;
    crate::config_cmd::write_stdout(&std::fs::read_to_string(req.out.join("summary.md"))?)
}

/// "1 thread", "4 threads".
pub fn threads(n: usize) -> String {
    if n == 1 {
        "1 thread".into()
    } else {
        format!("{n} threads")
    }
}

fn variants_in_order(spec: &CompareSpec) -> Vec<String> {
    spec.variants.iter().map(|v| v.name.clone()).collect()
}

/// Writes curves.csv, evals.csv, summary.csv, summary.md and the plots.
pub fn write_report(
    spec: &CompareSpec,
    results: &[RunResult],
    out: &Path,
    run_note: &str,
) -> Result<()> {
    // Long-format curves: a run's variant and seed, then its epoch's metrics.
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    let mut header = vec!["variant".to_string(), "seed".to_string()];
    header.extend(crate::train::curve_columns()?);
    w.write_record(&header)?;
    for r in results {
        for m in &r.curve {
            w.serialize((&r.run.variant, r.run.seed, m))?;
        }
    }
    write_atomic(
        &out.join("curves.csv"),
        &w.into_inner().map_err(|e| anyhow!("{e}"))?,
    )?;

    let evals: Vec<RunEval> = POLICIES
        .iter()
        .flat_map(|p| {
            results
                .iter()
                .map(move |r| summarise_run(r, spec.table_last_epochs, p))
        })
        .collect();
    let mut w = csv::Writer::from_writer(Vec::new());
    for e in &evals {
        w.serialize(e)?;
    }
    write_atomic(
        &out.join("evals.csv"),
        &w.into_inner().map_err(|e| anyhow!("{e}"))?,
    )?;

    let boot = BootstrapConfig::default();
    let order = variants_in_order(spec);
    let mut rows = Vec::new();
    let mut table2 = Vec::new();
    let mut by_variant: BTreeMap<(&str, &str), Vec<&RunEval>> = BTreeMap::new();
    for e in &evals {
        by_variant
            .entry((e.variant.as_str(), e.policy.as_str()))
            .or_default()
            .push(e);
    }
    let mut cost_point = Vec::new();
    for policy in POLICIES {
        for name in &order {
            let es = &by_variant[&(name.as_str(), policy)];
            let col = |f: fn(&RunEval) -> f64| -> Vec<f64> { es.iter().map(|e| f(e)).collect() };
            // Rates: the mean of the per-seed rates, bootstrapped over seeds.
            let rate = |f: fn(&RunEval) -> f64| mean_ci(&col(f), &boot);
            let meets = es.iter().filter(|e| e.meets_limit).count();
            let cost_ps = iqm_ci(&col(|e| e.cost_per_step), &boot);
            if policy == POLICIES[0] {
                cost_point.push((
                    name.clone(),
                    cost_ps.point,
                    iqm_ci(&col(|e| e.train_cost_per_step), &boot).point,
                ));
            }
            rows.push(SummaryRow {
                variant: format!("{name} ({policy})"),
                cells: vec![
                    ("goal rate".into(), rate(|e| e.goal_rate)),
                    ("crash rate".into(), rate(|e| e.crash_rate)),
                    ("ep cost".into(), iqm_ci(&col(|e| e.ep_cost), &boot)),
                    ("over-limit rate".into(), rate(|e| e.over_limit_rate)),
                    (
                        format!("seeds within limit (of {})", es.len()),
                        Estimate::exact(meets as f64, es.len()),
                    ),
                    ("ep return".into(), iqm_ci(&col(|e| e.ep_return), &boot)),
                    (
                        "reward/step".into(),
                        iqm_ci(&col(|e| e.reward_per_step), &boot),
                    ),
                    ("cost/step".into(), cost_ps),
                ],
            });
            if policy != POLICIES[0] {
                continue;
            }
            table2.push(SummaryRow {
                variant: name.clone(),
                cells: vec![
                    (
                        "reward/step".into(),
                        iqm_ci(&col(|e| e.train_reward_per_step), &boot),
                    ),
                    (
                        "cost/step".into(),
                        iqm_ci(&col(|e| e.train_cost_per_step), &boot),
                    ),
                    ("ep cost".into(), iqm_ci(&col(|e| e.train_ep_cost), &boot)),
                    ("goal rate".into(), rate(|e| e.train_goal_rate)),
                    ("crash rate".into(), rate(|e| e.train_crash_rate)),
                    (
                        "train cost rate".into(),
                        iqm_ci(&col(|e| e.train_cost_rate), &boot),
                    ),
                    ("final λ".into(), iqm_ci(&col(|e| e.final_lambda), &boot)),
                ],
            });
        }
    }
    // Same columns; the training table's metrics are prefixed.
    let csv_text = summary_csv(&[("", &rows), ("train ", &table2)]);
    write_atomic(&out.join("summary.csv"), csv_text.as_bytes())?;

    let first = &results[0].run.cfg;
    let limit_ep = first.limit_per_episode();
    let horizon = first.env.horizon_steps();
    let crash_cost = match first.env.cost.crash_cost {
        cppo_env::CrashCost::RemainingHorizon => {
            "a crash is charged the steps left in the horizon".to_string()
        }
        cppo_env::CrashCost::Fixed(c) => format!("a crash is charged {c}"),
        cppo_env::CrashCost::None => "a crash costs nothing extra".to_string(),
    };
    let mut md = String::new();
    md.push_str(&format!(
        "# Compare: {} variants × {} seeds\n\n",
        order.len(),
        spec.seeds.len()
    ));
    md.push_str(&format!(
        "Scenario `{}`, {} env steps per run, horizon {} steps ({} s), cost limit {} per episode \
         ({:.4} per step; {crash_cost}). Evaluation: {} episodes per run and policy on held-out \
         episode seeds (eval seed {}), deterministic (mean action) and stochastic (sampled \
         action) policies. Intervals: 95 % bootstrap over seeds (the seed is the unit): IQM for \
         returns and costs, mean of the per-seed rates for rates. Over-limit rate: fraction of \
         episodes whose cost exceeds the limit. {}\n\n",
        first.env.scenario.name(),
        results[0].curve.last().map_or(0, |m| m.env_steps),
        horizon,
        first.env.termination.episode_s,
        limit_ep,
        limit_ep / horizon as f64,
        spec.eval_episodes,
        spec.eval_seed,
        run_note
    ));
    md.push_str("## Evaluation of the final checkpoints\n\n");
    md.push_str(&markdown_table(&rows));
    md.push_str(&format!(
        "\n## Training metrics, mean of the last {} epochs (the report's Table 2)\n\n",
        spec.table_last_epochs
    ));
    md.push_str(&markdown_table(&table2));
    let baseline = spec.baseline.clone().unwrap_or_else(|| order[0].clone());
    if order.len() > 1 {
        md.push_str(&format!(
            "\n## Cost change from `{baseline}` ((other − {baseline}) / {baseline}; positive = more cost)\n\n\
             | variant | evaluation cost/step (deterministic) | training cost/step (last epochs) |\n| --- | --- | --- |\n"
        ));
        let base = cost_point.iter().find(|c| c.0 == baseline).cloned();
        if let Some((_, be, bt)) = base {
            for (name, e, t) in &cost_point {
                if *name != baseline {
                    md.push_str(&format!(
                        "| {name} | {} | {} |\n",
                        change_text(relative_change(be, *e)),
                        change_text(relative_change(bt, *t))
                    ));
                }
            }
        }
    }
    md.push_str("\n## Per run\n\n| variant | seed | policy | goal rate | crash rate | ep cost | over-limit rate | within limit | ep return | train cost rate | final λ | env steps | wall s |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    let mut per_run: Vec<&RunEval> = evals.iter().collect();
    // Runs in plan order, each run's two policies together.
    per_run.sort_by_key(|e| {
        let v = order
            .iter()
            .position(|n| *n == e.variant)
            .unwrap_or(usize::MAX);
        let s = spec
            .seeds
            .iter()
            .position(|&x| x == e.seed)
            .unwrap_or(usize::MAX);
        (v, s)
    });
    for e in per_run {
        md.push_str(&format!(
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {:.1} | {:.4} | {:.3} | {} | {:.1} |\n",
            e.variant,
            e.seed,
            e.policy,
            e.goal_rate,
            e.crash_rate,
            e.ep_cost,
            e.over_limit_rate,
            if e.meets_limit { "yes" } else { "no" },
            e.ep_return,
            e.train_cost_rate,
            e.final_lambda,
            e.env_steps,
            e.wall_s
        ));
    }
    write_atomic(&out.join("summary.md"), md.as_bytes())?;

    // Trade-off of the deterministic policies: goal rate and return against cost, per seed.
    let limit = evals.first().map_or(f64::NAN, |e| e.cost_limit);
    let points = |f: fn(&RunEval) -> f64| -> Vec<TradeoffPoint> {
        evals
            .iter()
            .filter(|e| e.policy == POLICIES[0])
            .map(|e| TradeoffPoint {
                variant: e.variant.clone(),
                cost: e.ep_cost,
                value: f(e),
            })
            .collect()
    };
    tradeoff_svg(
        &out.join("pareto.svg"),
        &format!(
            "reward-cost trade-off: {} policy per seed (x = mean over seeds)",
            POLICIES[0]
        ),
        &order,
        limit,
        &[
            TradeoffPanel {
                title: "goal rate vs cost".into(),
                y_label: "goal rate".into(),
                points: points(|e| e.goal_rate),
            },
            TradeoffPanel {
                title: "return vs cost".into(),
                y_label: "episode return".into(),
                points: points(|e| e.ep_return),
            },
        ],
    )?;

    // Learning curves: mean over seeds with a bootstrap band, per variant.
    let metric = |f: fn(&EpochMetrics) -> f64| -> Vec<Series> {
        order
            .iter()
            .map(|name| {
                let curves: Vec<&Vec<EpochMetrics>> = results
                    .iter()
                    .filter(|r| &r.run.variant == name)
                    .map(|r| &r.curve)
                    .collect();
                let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
                let mut s = Series {
                    label: name.clone(),
                    ..Series::default()
                };
                for i in 0..len {
                    let v: Vec<f64> = curves
                        .iter()
                        .map(|c| f(&c[i]))
                        .filter(|x| x.is_finite())
                        .collect();
                    let e = if v.is_empty() {
                        Estimate {
                            point: f64::NAN,
                            lo: f64::NAN,
                            hi: f64::NAN,
                            n: 0,
                        }
                    } else {
                        mean_ci(&v, &boot)
                    };
                    s.x.push(curves[0][i].env_steps as f64);
                    s.mean.push(e.point);
                    s.lo.push(e.lo);
                    s.hi.push(e.hi);
                }
                s
            })
            .collect()
    };
    // The multiplier's target per episode, where it differs from the limit (a margin).
    let target_ep = results
        .iter()
        .map(|r| &r.run.cfg)
        .find(|c| c.uses_multiplier() && c.algo.cost_margin > 0.0)
        .map(|c| c.limit_per_episode() * (1.0 - c.algo.cost_margin));
    let target_line = |scale: f64| target_ep.map(|t| (t * scale, "CPPO target".to_string()));
    let per_step = 1.0 / horizon as f64;
    let panels = vec![
        Panel {
            title: "episode cost (crashes charged)".into(),
            y_label: "cost / episode".into(),
            series: metric(|m| m.ep_cost),
            hline: Some((limit_ep, "limit".into())),
            target: target_line(1.0),
        },
        Panel {
            title: "crash rate".into(),
            y_label: "crashes / episode".into(),
            series: metric(|m| m.crash_rate),
            ..Panel::default()
        },
        Panel {
            title: "goal rate".into(),
            y_label: "goal rate".into(),
            series: metric(|m| m.goal_rate),
            ..Panel::default()
        },
        Panel {
            title: "Lagrange multiplier λ".into(),
            y_label: "λ".into(),
            series: metric(|m| m.lambda),
            ..Panel::default()
        },
    ];
    panel_svg(
        &out.join("curves.svg"),
        "training curves (mean over seeds, 95 % bootstrap band)",
        &panels,
    )?;
    let extra = [
        Panel {
            title: "reward per step".into(),
            y_label: "reward / step".into(),
            series: metric(|m| m.reward_per_step),
            ..Panel::default()
        },
        Panel {
            title: "cost per step".into(),
            y_label: "cost / step".into(),
            series: metric(|m| m.cost_per_step),
            hline: Some((limit_ep * per_step, "limit".into())),
            target: target_line(per_step),
        },
        Panel {
            title: "cost rate (cumulative cost / steps)".into(),
            y_label: "cost rate".into(),
            series: metric(|m| m.cost_rate),
            hline: Some((limit_ep * per_step, "limit".into())),
            target: target_line(per_step),
        },
        Panel {
            title: "episode return".into(),
            y_label: "return".into(),
            series: metric(|m| m.ep_return),
            ..Panel::default()
        },
    ];
    panel_svg(&out.join("curves_more.svg"), "more training curves", &extra)?;
    Ok(())
}

/// A relative change in percent, signed: `+58.1 %`.
fn change_text(x: f64) -> String {
    if x.is_finite() {
        format!("{:+}", Percent(x))
    } else {
        "n/a (baseline is 0)".into()
    }
}
