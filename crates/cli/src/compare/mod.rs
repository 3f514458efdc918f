//! `cppo compare`: variants × seeds in parallel, deterministic and stochastic evaluation of
//! every final checkpoint, curves, the report's Table 2 with intervals, and plots. The runs
//! themselves are planned, executed and read back by [`crate::sweep`]; this module resolves
//! compare files; [`report`] computes the report's numbers and [`render`] writes them.
//!
//! Statistics treat the seed as the unit of replication: every figure is first computed per
//! run (e.g. the goal rate of its 100 evaluation episodes), then aggregated over seeds with a
//! bootstrap over seeds — the IQM for returns and costs, the mean for rates (equal to the
//! pooled rate when every run has the same number of episodes). Pooling the episodes of all
//! seeds into one Wilson interval would treat 500 episodes of 5 policies as independent and
//! give intervals that are too narrow.

use crate::experiment::{ensure_dir, load_experiment, parse_override, Override};
use crate::sweep;
use anyhow::{bail, Context, Result};
use cppo_algo::{EpisodeResult, EpochMetrics, ExperimentConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod render;
pub mod report;

pub use render::write_report;
pub use report::{CompareReport, RunEval};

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

/// The overrides of a `set = { … }` table, each keeping its TOML value as it is.
fn table_overrides(table: &toml::Table, origin: &str) -> Result<Vec<Override>> {
    // BTreeMap-ordered (toml::Table is ordered by key): deterministic.
    let mut out = Vec::new();
    for (key, value) in table {
        let text = format!("{key}={value}");
        let parsed = parse_override(&text).with_context(|| origin.to_string())?;
        out.push(Override {
            key: parsed.key,
            value: value.clone(),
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
    for seed in &spec.seeds {
        if !seen.insert(*seed) {
            bail!("{origin}: seed {seed} is listed twice");
        }
    }
    let mut names = std::collections::BTreeSet::new();
    for variant in &spec.variants {
        let name = &variant.name;
        let ok = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
            && name != "."
            && name != "..";
        if !ok {
            bail!("{origin}: variant name {name:?} must be letters, digits, '-', '_' or '.'");
        }
        if !names.insert(name.clone()) {
            bail!("{origin}: variant {name:?} is listed twice");
        }
    }
    if let Some(baseline) = &spec.baseline {
        if !names.contains(baseline) {
            bail!("{origin}: baseline {baseline:?} is not one of the variants");
        }
    }
    let base = spec
        .base
        .as_ref()
        .map(|base| path.parent().unwrap_or(Path::new(".")).join(base));
    let common = table_overrides(&spec.set, &format!("{origin}: set"))?;
    let mut runs = Vec::new();
    for variant in &spec.variants {
        let mut variant_overrides = common.clone();
        variant_overrides.extend(table_overrides(
            &variant.set,
            &format!("{origin}: variant {}", variant.name),
        )?);
        for &seed in &spec.seeds {
            let mut overrides = variant_overrides.clone();
            overrides.push(parse_override(&format!("seed={seed}"))?);
            let cfg = load_experiment(base.as_deref(), &overrides)
                .with_context(|| format!("{origin}: variant {}", variant.name))?;
            runs.push(PlannedRun {
                variant: variant.name.clone(),
                seed,
                cfg,
                dir: out
                    .join("runs")
                    .join(&variant.name)
                    .join(format!("seed{seed}")),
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
    for outcome in outcomes {
        match outcome {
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
