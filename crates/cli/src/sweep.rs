//! `cppo sweep`: a compare split into a plan, runs that any machine can execute by index, and a
//! collect step that writes compare's report. `cppo compare` is plan + run + collect on the
//! local cores, so both give the same bytes.
//!
//! A sweep folder holds [`PLAN_FILE`] (every run: variant, seed, resolved experiment and a
//! content-addressed run id) and one folder per run, `runs/<variant>/seed<k>`, in which a run
//! writes and nothing else does:
//!
//! - [`RUN_FILE`] (`run.json`): the run id, written first. A folder whose id differs from the
//!   plan's holds another configuration's run: it is cleared and run again, never reused.
//! - `config.toml`, `curve.csv`, `checkpoint.json`, `summary.json`, as `cppo train` writes them.
//! - [`EPISODES_FILE`] (`episodes.csv`): the deterministic and stochastic evaluation (column
//!   `policy`), written last; with the
//!   matching id it marks the run as finished, so a rerun skips it.
//! - [`FAILED_FILE`] (`failed.txt`): the error of a run that failed; the next `sweep run`
//!   retries it.
//!
//! An interrupted run (killed shard, time limit) resumes from its last checkpoint; training is
//! deterministic, so the resumed run gives the same bytes as an uninterrupted one. Every file
//! is written to a temporary name and renamed, so shards on machines sharing a file system
//! never see each other's half-written files.

use crate::compare::{resolve_runs, write_report, CompareSpec, PlannedRun, RunResult, POLICIES};
use crate::eval_cmd::CRASH_KINDS;
use crate::experiment::{ensure_dir, one_line, write_atomic};
use crate::train::{
    read_curve, run_training, RunOptions, CHECKPOINT_FILE, CONFIG_FILE, CURVE_FILE, SUMMARY_FILE,
};
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{evaluate, EpisodeResult, EpochMetrics, ExperimentConfig, LoadedPolicy, Trainer};
use cppo_nets::ModelFile;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

/// The plan file in a sweep folder.
pub const PLAN_FILE: &str = "plan.json";
/// The identity file in a run folder.
pub const RUN_FILE: &str = "run.json";
/// The evaluation episodes of a finished run.
pub const EPISODES_FILE: &str = "episodes.csv";
/// The error of a failed run.
pub const FAILED_FILE: &str = "failed.txt";
/// Version of the plan format.
pub const PLAN_FORMAT: u32 = 1;

/// `plan.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepPlan {
    /// Format version ([`PLAN_FORMAT`]).
    pub format: u32,
    /// The compare file the plan was made from, as given.
    pub compare_file: String,
    /// The compare file's settings (seeds, evaluation, variants).
    pub spec: CompareSpec,
    /// Every run, in compare's order (variants in file order, then seeds).
    pub runs: Vec<PlanEntry>,
}

/// One run of a plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanEntry {
    /// Position in the plan: the `--index` (a Slurm array task id) that runs it.
    pub index: usize,
    /// Content address: hash of the resolved experiment and the evaluation settings.
    pub run_id: String,
    /// Variant.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// Run folder, relative to the sweep folder.
    pub dir: String,
    /// Environment steps it trains.
    pub env_steps: u64,
    /// The resolved experiment, as the run's `config.toml` holds it.
    pub config: String,
}

/// The run id: the first 16 hex digits of SHA-256 over the resolved experiment (which holds
/// the seed) and the evaluation settings, so a changed setting never reuses an old run.
pub fn run_id(config_toml: &str, eval_episodes: usize, eval_seed: u64) -> String {
    let mut h = Sha256::new();
    h.update(b"cppo sweep run v1\n");
    h.update(config_toml.as_bytes());
    h.update(
        format!("\n# evaluation\nepisodes = {eval_episodes}\nseed = {eval_seed}\n").as_bytes(),
    );
    h.finalize()[..8]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn run_dir_name(variant: &str, seed: u64) -> String {
    format!("runs/{variant}/seed{seed}")
}

/// A plan read back and checked, with each run's experiment parsed.
#[derive(Debug, Clone)]
pub struct LoadedPlan {
    /// The sweep folder.
    pub dir: PathBuf,
    /// The plan.
    pub plan: SweepPlan,
    /// The runs, resolved (folders inside `dir`).
    pub runs: Vec<PlannedRun>,
}

/// Resolves a compare file into a plan whose run folders lie in `dir` (nothing is written).
pub fn make_plan(compare_file: &Path, dir: &Path) -> Result<LoadedPlan> {
    let (spec, runs) = resolve_runs(compare_file, dir)?;
    let mut entries = Vec::with_capacity(runs.len());
    for (index, r) in runs.iter().enumerate() {
        let config = toml::to_string(&r.cfg).context("serialising a resolved experiment")?;
        entries.push(PlanEntry {
            index,
            run_id: run_id(&config, spec.eval_episodes, spec.eval_seed),
            variant: r.variant.clone(),
            seed: r.seed,
            dir: run_dir_name(&r.variant, r.seed),
            env_steps: env_steps(&r.cfg),
            config,
        });
    }
    Ok(LoadedPlan {
        dir: dir.to_path_buf(),
        plan: SweepPlan {
            format: PLAN_FORMAT,
            compare_file: compare_file.display().to_string(),
            spec,
            runs: entries,
        },
        runs,
    })
}

fn env_steps(cfg: &ExperimentConfig) -> u64 {
    cfg.train.epochs as u64 * cfg.train.steps_per_epoch as u64
}

impl LoadedPlan {
    /// Writes `plan.json` into the sweep folder.
    pub fn write(&self) -> Result<()> {
        ensure_dir(&self.dir)?;
        let mut text = serde_json::to_string_pretty(&self.plan)?;
        text.push('\n');
        write_atomic(&self.dir.join(PLAN_FILE), text.as_bytes())
    }

    /// Reads and checks `DIR/plan.json`: every run id must match its experiment.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(PLAN_FILE);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (make it with `cppo sweep plan COMPARE_FILE --out {}`)",
                path.display(),
                dir.display()
            )
        })?;
        let origin = path.display().to_string();
        let plan: SweepPlan = serde_json::from_str(&text).map_err(|e| anyhow!("{origin}: {e}"))?;
        if plan.format != PLAN_FORMAT {
            bail!(
                "{origin}: format {} is not {PLAN_FORMAT}, the one this cppo reads; plan again",
                plan.format
            );
        }
        if plan.runs.is_empty() {
            bail!("{origin}: the plan has no runs");
        }
        let mut runs = Vec::with_capacity(plan.runs.len());
        for (i, e) in plan.runs.iter().enumerate() {
            let what = format!("{origin}: run {i} ({} seed {})", e.variant, e.seed);
            if e.index != i {
                bail!("{what}: index is {}, expected {i}", e.index);
            }
            if !plan.spec.variants.iter().any(|v| v.name == e.variant) {
                bail!("{what}: variant {:?} is not in the plan's spec", e.variant);
            }
            if e.dir != run_dir_name(&e.variant, e.seed) {
                bail!(
                    "{what}: dir {:?} is not {:?}",
                    e.dir,
                    run_dir_name(&e.variant, e.seed)
                );
            }
            let id = run_id(&e.config, plan.spec.eval_episodes, plan.spec.eval_seed);
            if id != e.run_id {
                bail!(
                    "{what}: run id {} does not match its config and evaluation settings ({id}); \
                     the plan was edited: plan again",
                    e.run_id
                );
            }
            let cfg: ExperimentConfig = toml::from_str(&e.config)
                .map_err(|err| anyhow!("{what}: config: {}", one_line(&err, &e.config)))?;
            cfg.validate()
                .map_err(|err| anyhow!("{what}: invalid setting: {err}"))?;
            crate::robustness::eval_point_configs(&cfg).with_context(|| what.clone())?;
            if toml::to_string(&cfg)? != e.config {
                bail!(
                    "{what}: this cppo reads the config differently from the one that wrote \
                     the plan (a setting was added or renamed); plan again"
                );
            }
            if cfg.seed != e.seed {
                bail!("{what}: the config's seed is {}", cfg.seed);
            }
            runs.push(PlannedRun {
                variant: e.variant.clone(),
                seed: e.seed,
                cfg,
                dir: dir.join(&e.dir),
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            plan,
            runs,
        })
    }

    /// Total environment steps.
    pub fn total_env_steps(&self) -> u64 {
        self.plan.runs.iter().map(|e| e.env_steps).sum()
    }
}

/// Files of compare's report in a sweep folder (written by `collect`).
pub const REPORT_FILES: [&str; 6] = [
    "curves.csv",
    "evals.csv",
    "summary.csv",
    "summary.md",
    "curves.svg",
    "curves_more.svg",
];

/// What [`LoadedPlan::claim_folder`] does with a folder holding another plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OtherPlan {
    /// `cppo compare`: refused unless `--force` (a compare never silently replaces another).
    Refuse,
    /// `cppo sweep plan`: re-planning is how a sweep is changed; runs whose id is unchanged are
    /// kept, the others are cleared when they run, and the older report is removed at once.
    Replan,
}

impl LoadedPlan {
    /// Checks that the sweep folder is this plan's or free before anything is written: a
    /// folder holding the same plan continues (finished runs are skipped, interrupted ones
    /// resumed); one holding another plan is handled as `other` says; one holding a
    /// `cppo train` run, a report without a plan or an unreadable `plan.json` is refused.
    /// `force` removes whatever plan, runs and report the folder holds first. A report of
    /// an older plan never survives beside a new plan.
    pub fn claim_folder(&self, force: bool, other: OtherPlan) -> Result<()> {
        let dir = &self.dir;
        let plan_path = dir.join(PLAN_FILE);
        let held = match std::fs::read_to_string(&plan_path) {
            Ok(text) => Some(serde_json::from_str::<SweepPlan>(&text).ok()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read {}", plan_path.display()))
            }
        };
        let what = match &held {
            Some(Some(old)) if same_plan(old, &self.plan) => return Ok(()),
            Some(Some(_)) if other == OtherPlan::Replan && !force => {
                for f in REPORT_FILES {
                    remove_path(&dir.join(f))?;
                }
                return Ok(());
            }
            Some(Some(_)) => "a different compare (its plan.json lists other runs)".to_string(),
            Some(None) => format!("an unreadable {PLAN_FILE}"),
            None => {
                let mut found: Vec<&str> = crate::train::run_files_in(dir);
                found.extend(REPORT_FILES.iter().filter(|f| dir.join(f).exists()));
                if dir.join("runs").exists() {
                    found.push("runs/");
                }
                if found.is_empty() {
                    return Ok(());
                }
                format!("other results ({})", found.join(", "))
            }
        };
        if !force {
            bail!(
                "{} already holds {what}: pass --force to replace it, or choose another --out",
                dir.display()
            );
        }
        remove_path(&plan_path)?;
        remove_path(&dir.join("runs"))?;
        for f in REPORT_FILES.iter().chain(&crate::train::RUN_FILES) {
            remove_path(&dir.join(f))?;
        }
        Ok(())
    }
}

/// Removes a file or a folder tree; a missing one is fine.
fn remove_path(p: &Path) -> Result<()> {
    let r = if p.is_dir() {
        std::fs::remove_dir_all(p)
    } else {
        std::fs::remove_file(p)
    };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("cannot remove {}", p.display()))
        }
        _ => Ok(()),
    }
}

/// Whether two plans hold the same runs (ids and folders) and settings; the compare file's
/// path as typed does not matter.
fn same_plan(a: &SweepPlan, b: &SweepPlan) -> bool {
    let runs = |p: &SweepPlan| -> Vec<(String, String)> {
        p.runs
            .iter()
            .map(|e| (e.run_id.clone(), e.dir.clone()))
            .collect()
    };
    a.format == b.format && a.spec == b.spec && runs(a) == runs(b)
}

/// `run.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunIdentity {
    run_id: String,
    variant: String,
    seed: u64,
}

/// Where a run stands, read from its folder.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No folder, or an empty one.
    NotStarted,
    /// Started, no checkpoint yet.
    Started,
    /// Interrupted: a checkpoint after `epochs_done` epochs (of the curve).
    Interrupted {
        /// Epochs in the curve.
        epochs_done: usize,
    },
    /// Trained and evaluated.
    Finished,
    /// Failed with this error.
    Failed(String),
    /// The folder holds another configuration's run (its id, or why it is not a sweep run).
    Stale(String),
}

/// Reads the state of a run's folder.
pub fn run_state(entry: &PlanEntry, folder: &Path) -> RunState {
    // A failure record names its run on its first line: it holds even when the failure came
    // before `run.json` was written (clearing a stale folder, say).
    if let Ok(msg) = std::fs::read_to_string(folder.join(FAILED_FILE)) {
        let mut lines = msg.lines();
        if lines.next() == Some(entry.run_id.as_str()) {
            return RunState::Failed(lines.collect::<Vec<_>>().join(" "));
        }
    }
    let id_path = folder.join(RUN_FILE);
    let identity = match std::fs::read_to_string(&id_path) {
        Ok(text) => match serde_json::from_str::<RunIdentity>(&text) {
            Ok(id) => id,
            Err(_) => return RunState::Stale(format!("a damaged {RUN_FILE}")),
        },
        Err(_) => {
            let any = [CHECKPOINT_FILE, CURVE_FILE, SUMMARY_FILE, EPISODES_FILE]
                .iter()
                .any(|f| folder.join(f).exists());
            return if any {
                RunState::Stale(format!("a run without {RUN_FILE}"))
            } else {
                RunState::NotStarted
            };
        }
    };
    if identity.run_id != entry.run_id {
        return RunState::Stale(format!("run {}", identity.run_id));
    }
    if folder.join(FAILED_FILE).exists() {
        return RunState::Stale(format!("a {FAILED_FILE} of another run"));
    }
    if folder.join(EPISODES_FILE).is_file() && folder.join(SUMMARY_FILE).is_file() {
        return RunState::Finished;
    }
    if folder.join(CHECKPOINT_FILE).is_file() {
        let epochs_done = std::fs::read_to_string(folder.join(CURVE_FILE))
            .map_or(0, |t| t.lines().count().saturating_sub(1));
        return RunState::Interrupted { epochs_done };
    }
    RunState::Started
}

fn holds_identity(folder: &Path, run_id: &str) -> bool {
    std::fs::read_to_string(folder.join(RUN_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<RunIdentity>(&t).ok())
        .is_some_and(|id| id.run_id == run_id)
}

/// Files a run writes; removed before a stale folder is reused.
const RUN_FILES: [&str; 9] = [
    EPISODES_FILE,
    FAILED_FILE,
    SUMMARY_FILE,
    CHECKPOINT_FILE,
    CURVE_FILE,
    CONFIG_FILE,
    RUN_FILE,
    crate::train::BEST_CHECKPOINT_FILE,
    crate::train::VALIDATION_FILE,
];

fn clear_run_files(folder: &Path) -> Result<()> {
    for f in RUN_FILES {
        let p = folder.join(f);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("cannot remove {}", p.display())),
        }
    }
    Ok(())
}

/// One evaluated episode as `episodes.csv` stores it (the flown path is not kept).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EpisodeRow {
    /// `deterministic` (mean actions) or `stochastic` (sampled actions).
    policy: String,
    episode_seed: u64,
    ep_return: f64,
    ep_cost: f64,
    ep_len: u32,
    goal: bool,
    /// Crash cause name, empty for none.
    crash: String,
    min_clearance: f64,
}

fn episodes_csv(deterministic: &[EpisodeResult], stochastic: &[EpisodeResult]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let rows = POLICIES
        .iter()
        .zip([deterministic, stochastic])
        .flat_map(|(p, eval)| eval.iter().map(move |e| (p, e)));
    for (policy, e) in rows {
        w.serialize(EpisodeRow {
            policy: policy.to_string(),
            episode_seed: e.episode_seed,
            ep_return: e.ep_return,
            ep_cost: e.ep_cost,
            ep_len: e.ep_len,
            goal: e.goal,
            crash: e.crash.map_or(String::new(), |c| c.name().to_string()),
            min_clearance: e.min_clearance,
        })?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

/// The deterministic and the stochastic episodes of an `episodes.csv`.
fn read_episodes(path: &Path) -> Result<[Vec<EpisodeResult>; 2]> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = [Vec::new(), Vec::new()];
    for (i, row) in r.deserialize::<EpisodeRow>().enumerate() {
        let row = row.with_context(|| format!("{}: row {}", path.display(), i + 2))?;
        let crash = if row.crash.is_empty() {
            None
        } else {
            Some(
                CRASH_KINDS
                    .iter()
                    .copied()
                    .find(|k| k.name() == row.crash)
                    .ok_or_else(|| {
                        anyhow!(
                            "{}: row {}: unknown crash cause {:?}",
                            path.display(),
                            i + 2,
                            row.crash
                        )
                    })?,
            )
        };
        let which = POLICIES
            .iter()
            .position(|p| *p == row.policy)
            .ok_or_else(|| {
                anyhow!(
                    "{}: row {}: unknown policy {:?}, expected one of {:?}",
                    path.display(),
                    i + 2,
                    row.policy,
                    POLICIES
                )
            })?;
        out[which].push(EpisodeResult {
            episode_seed: row.episode_seed,
            ep_return: row.ep_return,
            ep_cost: row.ep_cost,
            ep_len: row.ep_len,
            goal: row.goal,
            crash,
            min_clearance: row.min_clearance,
            path: Vec::new(),
        });
    }
    Ok(out)
}

/// What [`execute`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Already finished: skipped.
    Skipped,
    /// Trained (from the start or from its checkpoint) and evaluated.
    Ran,
}

/// A trainer that continues the run in `folder` from its checkpoint, if it holds a usable
/// one of this very experiment.
fn resume_point(folder: &Path, cfg: &ExperimentConfig) -> Option<(Trainer, Vec<EpochMetrics>)> {
    let model = ModelFile::load(folder.join(CHECKPOINT_FILE)).ok()?;
    let (_, stored) = Trainer::read_state(&model).ok()?;
    if &stored != cfg {
        return None;
    }
    let trainer = Trainer::from_checkpoint(&model, cfg.clone()).ok()?;
    let mut rows = read_curve(&folder.join(CURVE_FILE)).ok()?;
    // The curve is written every epoch, the checkpoint every few: drop the epochs after it.
    rows.retain(|r| r.epoch <= trainer.epoch());
    (rows.len() == trainer.epoch()).then_some((trainer, rows))
}

/// Runs one run of a plan into its folder: skips it when finished, resumes it when
/// interrupted, starts it over when its folder holds another configuration's run. A failure
/// is recorded in the folder's `failed.txt` and returned.
/// `threads` is the run's thread count unless its experiment sets `train.threads`.
pub fn execute(
    plan: &LoadedPlan,
    index: usize,
    threads: usize,
    bar: &ProgressBar,
) -> Result<Outcome> {
    let entry = &plan.plan.runs[index];
    let run = &plan.runs[index];
    let folder = &run.dir;
    let what = format!("{} seed {}", run.variant, run.seed);
    let state = run_state(entry, folder);
    if state == RunState::Finished {
        bar.inc(run.cfg.train.epochs as u64);
        return Ok(Outcome::Skipped);
    }
    if crate::outcome::stop_flag().load(std::sync::atomic::Ordering::SeqCst) {
        // Ctrl-C / SIGTERM arrived: runs not yet started stay untouched for the rerun.
        return Err(crate::outcome::Interrupted(format!("{what}: not started")).into());
    }
    let result = (|| -> Result<()> {
        match &state {
            RunState::Stale(held) => {
                eprintln!(
                    "{}: holds {held}, not run {} of the plan: starting it over",
                    folder.display(),
                    entry.run_id
                );
                clear_run_files(folder)?;
            }
            RunState::Failed(_) => {
                std::fs::remove_file(folder.join(FAILED_FILE)).with_context(|| {
                    format!("cannot remove {}", folder.join(FAILED_FILE).display())
                })?;
                if !holds_identity(folder, &entry.run_id) {
                    clear_run_files(folder)?;
                }
            }
            _ => {}
        }
        ensure_dir(folder)?;
        let identity = RunIdentity {
            run_id: entry.run_id.clone(),
            variant: entry.variant.clone(),
            seed: entry.seed,
        };
        if !holds_identity(folder, &entry.run_id) {
            write_atomic(
                &folder.join(RUN_FILE),
                serde_json::to_string_pretty(&identity)?.as_bytes(),
            )?;
        }
        let (mut trainer, rows) = match resume_point(folder, &run.cfg) {
            Some((t, rows)) => {
                bar.inc(t.epoch() as u64);
                (t, rows)
            }
            None => (Trainer::new(run.cfg.clone())?, Vec::new()),
        };
        if run.cfg.train.threads == 0 {
            trainer.set_threads(threads)?;
        }
        run_training(
            trainer,
            rows,
            &RunOptions {
                out: folder.clone(),
                progress: false,
                print_summary: false,
                stop: Some(crate::outcome::stop_flag()),
                shared_bar: Some(bar.clone()),
            },
        )?;
        let model = ModelFile::load(folder.join(CHECKPOINT_FILE))?;
        let mut policy = LoadedPolicy::from_model(&model, run.cfg.algo.norm_obs)?;
        let spec = &plan.plan.spec;
        let eval = evaluate(
            &mut policy,
            &run.cfg.task_env(),
            spec.eval_episodes,
            spec.eval_seed,
            false,
        )?;
        // Same episode seeds; the action noise has its own stream of the evaluation seed.
        let eval_stochastic = evaluate(
            &mut policy,
            &run.cfg.task_env(),
            spec.eval_episodes,
            spec.eval_seed,
            true,
        )?;
        write_atomic(
            &folder.join(EPISODES_FILE),
            &episodes_csv(&eval, &eval_stochastic)?,
        )
    })();
    match result {
        Ok(()) => Ok(Outcome::Ran),
        // An interrupted run is not a failure: its checkpoint resumes it on the rerun.
        Err(e) if e.downcast_ref::<crate::outcome::Interrupted>().is_some() => Err(e),
        Err(e) => {
            let e = e.context(what);
            // Best effort: the error is returned whether or not the record can be written.
            if folder.is_dir() {
                let _ = write_atomic(
                    &folder.join(FAILED_FILE),
                    format!("{}\n{e:#}\n", entry.run_id).as_bytes(),
                );
            }
            Err(e)
        }
    }
}

/// Runs the given runs of a plan, `jobs` at a time (runs are independent and thread counts
/// change no number, so results do not depend on `jobs`). A run whose experiment leaves
/// `train.threads` at 0 gets cores / `jobs` threads (at least 1), so that fewer runs than
/// cores still use every core. Returns the outcome of each, in order.
pub fn run_many(
    plan: &LoadedPlan,
    indices: &[usize],
    jobs: usize,
    bar: &ProgressBar,
) -> Result<Vec<Result<Outcome>>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .context("starting the worker threads")?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs.max(1)).max(1);
    Ok(pool.install(|| {
        indices
            .par_iter()
            .map(|&i| execute(plan, i, threads, bar))
            .collect()
    }))
}

/// Threads for `--jobs N` (0 = one per core), never more than the runs.
pub fn resolve_jobs(jobs: usize, runs: usize) -> usize {
    let n = if jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        jobs
    };
    n.min(runs.max(1))
}

/// A progress bar over the epochs of these runs (hidden unless stderr is a terminal).
pub fn epoch_bar(plan: &LoadedPlan, indices: &[usize], quiet: bool, jobs: usize) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let total: u64 = indices
        .iter()
        .map(|&i| plan.runs[i].cfg.train.epochs as u64)
        .sum();
    let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    b.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} epochs ({elapsed}) {msg}")
            .expect("static template"),
    );
    b.set_message(format!("{} runs on {jobs} threads", indices.len()));
    b
}

/// Reads the finished runs of a plan; returns them with the list of runs that are not
/// finished, as `(entry, state)`.
#[allow(clippy::type_complexity)]
pub fn read_results(plan: &LoadedPlan) -> Result<(Vec<RunResult>, Vec<(&PlanEntry, RunState)>)> {
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for (entry, run) in plan.plan.runs.iter().zip(&plan.runs) {
        match run_state(entry, &run.dir) {
            RunState::Finished => {
                let curve = read_curve(&run.dir.join(CURVE_FILE))?;
                if curve.len() != run.cfg.train.epochs {
                    bail!(
                        "{}: holds {} epochs, the plan {}",
                        run.dir.join(CURVE_FILE).display(),
                        curve.len(),
                        run.cfg.train.epochs
                    );
                }
                let [eval, eval_stochastic] = read_episodes(&run.dir.join(EPISODES_FILE))?;
                for (policy, e) in POLICIES.iter().zip([&eval, &eval_stochastic]) {
                    if e.len() != plan.plan.spec.eval_episodes {
                        bail!(
                            "{}: holds {} {policy} episodes, the plan {}",
                            run.dir.join(EPISODES_FILE).display(),
                            e.len(),
                            plan.plan.spec.eval_episodes
                        );
                    }
                }
                results.push(RunResult {
                    run: run.clone(),
                    curve,
                    eval,
                    eval_stochastic,
                });
            }
            other => missing.push((entry, other)),
        }
    }
    Ok((results, missing))
}

fn describe(state: &RunState, epochs: usize) -> String {
    match state {
        RunState::NotStarted => "not started".into(),
        RunState::Started => "started, no checkpoint yet".into(),
        RunState::Interrupted { epochs_done } => {
            format!(
                "interrupted after epoch {epochs_done} of {epochs} (resumes from its checkpoint)"
            )
        }
        RunState::Finished => "finished".into(),
        RunState::Failed(msg) => format!("failed: {msg}"),
        RunState::Stale(held) => format!("holds {held} of another configuration"),
    }
}

/// Writes compare's report (`curves.csv`, `evals.csv`, `summary.csv`, `summary.md`, plots)
/// from the finished runs of a plan. With runs missing it lists them on stderr and fails,
/// unless `partial`, which reports the finished runs (variants without any are left out).
pub fn collect(plan: &LoadedPlan, partial: bool, run_note: &str) -> Result<()> {
    let (results, missing) = read_results(plan)?;
    if !missing.is_empty() {
        eprintln!(
            "{} of {} runs are not finished:",
            missing.len(),
            plan.plan.runs.len()
        );
        for (e, state) in &missing {
            let epochs = plan.runs[e.index].cfg.train.epochs;
            eprintln!(
                "  index {:>4}  {}  run {}: {}",
                e.index,
                e.dir,
                e.run_id,
                describe(state, epochs)
            );
        }
        let indices: Vec<String> = missing.iter().map(|(e, _)| e.index.to_string()).collect();
        eprintln!(
            "run them with `cppo sweep run {} --index I`, or resubmit the Slurm array with \
             `--array={}`",
            plan.dir.display(),
            indices.join(",")
        );
        if !partial {
            bail!(
                "{}: {} of {} runs are missing or failed (listed above); pass --partial to \
                 report the finished ones",
                plan.dir.display(),
                missing.len(),
                plan.plan.runs.len()
            );
        }
        if results.is_empty() {
            bail!("{}: no run is finished", plan.dir.display());
        }
    }
    let mut spec = plan.plan.spec.clone();
    spec.variants
        .retain(|v| results.iter().any(|r| r.run.variant == v.name));
    if spec
        .baseline
        .as_ref()
        .is_some_and(|b| !spec.variants.iter().any(|v| &v.name == b))
    {
        spec.baseline = None;
    }
    write_report(&spec, &results, &plan.dir, run_note)
}

/// `cppo sweep plan`, validated.
#[derive(Debug, Clone)]
pub struct PlanRequest {
    /// Compare file.
    pub config: PathBuf,
    /// Sweep folder.
    pub out: PathBuf,
    /// Env steps per second of one run on one core (positive), or None to measure it.
    pub throughput: Option<f64>,
    /// Replace the sweep already in `out`.
    pub force: bool,
}

/// `cppo sweep run`, validated against its plan.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// The plan.
    pub plan: LoadedPlan,
    /// Indices of the runs to run (each below the plan's number of runs).
    pub indices: Vec<usize>,
    /// Runs in parallel (0: one per core).
    pub jobs: usize,
    /// No progress bar.
    pub quiet: bool,
}

/// `cppo sweep collect`.
#[derive(Debug, Clone)]
pub struct CollectRequest {
    /// Sweep folder.
    pub dir: PathBuf,
    /// Report the finished runs even if some are missing or failed.
    pub partial: bool,
}

/// `cppo sweep emit slurm`, validated: the folder and binary paths are ones a script can
/// carry, every value is one Slurm can take.
#[derive(Debug, Clone)]
pub struct SlurmRequest {
    /// The plan.
    pub plan: LoadedPlan,
    /// The sweep folder, absolute.
    pub dir: String,
    /// The cppo binary the nodes run, absolute.
    pub cppo: String,
    /// Time limit of each array task.
    pub time: Option<String>,
    /// CPUs per array task (at least 1).
    pub cpus_per_task: usize,
    /// Partition.
    pub partition: Option<String>,
    /// Memory per task.
    pub mem: Option<String>,
    /// At most this many array tasks at once (at least 1).
    pub max_parallel: Option<usize>,
}

/// `cppo sweep emit parallel`, validated.
#[derive(Debug, Clone)]
pub struct ParallelRequest {
    /// The plan.
    pub plan: LoadedPlan,
    /// The sweep folder, absolute.
    pub dir: String,
    /// The cppo binary the hosts run, absolute.
    pub cppo: String,
    /// ssh hosts, comma-separated.
    pub hosts: String,
    /// Runs at once per host (0: one per core of the host).
    pub jobs_per_host: usize,
}

/// A subcommand of `cppo sweep`, validated.
#[derive(Debug, Clone)]
pub enum SweepRequest {
    /// `cppo sweep plan`.
    Plan(PlanRequest),
    /// `cppo sweep run`.
    Run(RunRequest),
    /// `cppo sweep collect`.
    Collect(CollectRequest),
    /// `cppo sweep emit slurm`.
    Slurm(SlurmRequest),
    /// `cppo sweep emit parallel`.
    Parallel(ParallelRequest),
}

/// `cppo sweep`.
pub fn run(req: &SweepRequest) -> Result<()> {
    match req {
        SweepRequest::Plan(plan) => plan_cmd(plan),
        SweepRequest::Run(runs) => run_cmd(runs),
        SweepRequest::Collect(collect_req) => {
            let plan = LoadedPlan::load(&collect_req.dir)?;
            collect(
                &plan,
                collect_req.partial,
                "Collected from the run folders by `cppo sweep collect`.",
            )?;
            println!(
                "wrote the report of {} into {}",
                plan.plan.compare_file,
                collect_req.dir.display()
            );
            Ok(())
        }
        SweepRequest::Slurm(slurm) => emit_slurm(slurm),
        SweepRequest::Parallel(parallel) => emit_parallel(parallel),
    }
}

fn plan_cmd(req: &PlanRequest) -> Result<()> {
    let out = &req.out;
    let plan = make_plan(&req.config, out)?;
    // Measure before writing anything: a run that cannot start fails the plan.
    let rates = match req.throughput {
        Some(steps_per_s) => vec![steps_per_s; plan.plan.spec.variants.len()],
        None => measure_throughput(&plan)?,
    };
    plan.claim_folder(req.force, OtherPlan::Replan)?;
    plan.write()?;
    let core_s: f64 = plan
        .plan
        .runs
        .iter()
        .map(|entry| {
            let variant = plan
                .plan
                .spec
                .variants
                .iter()
                .position(|v| v.name == entry.variant)
                .expect("planned variant");
            entry.env_steps as f64 / rates[variant]
        })
        .sum();
    let slowest = rates.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{} runs ({} variants × {} seeds), {} env steps in total; at {} ({} env steps/s per \
         core, slowest variant) about {:.3} core-hours of training ({:.1} core-seconds); wrote {}",
        plan.plan.runs.len(),
        plan.plan.spec.variants.len(),
        plan.plan.spec.seeds.len(),
        plan.total_env_steps(),
        if req.throughput.is_some() {
            "the given throughput"
        } else {
            "the measured throughput"
        },
        slowest.round(),
        core_s / 3600.0,
        core_s,
        out.join(PLAN_FILE).display()
    );
    Ok(())
}

/// Env steps per second of each variant: one epoch of its first run, on one thread.
fn measure_throughput(plan: &LoadedPlan) -> Result<Vec<f64>> {
    let mut rates = Vec::new();
    for v in &plan.plan.spec.variants {
        let run = plan
            .runs
            .iter()
            .find(|r| r.variant == v.name)
            .expect("every variant has runs");
        let mut trainer = Trainer::new(run.cfg.clone())
            .with_context(|| format!("{} seed {}", run.variant, run.seed))?;
        let started = std::time::Instant::now();
        trainer
            .run_epoch()
            .with_context(|| format!("measuring {} seed {}", run.variant, run.seed))?;
        let seconds = started.elapsed().as_secs_f64().max(1e-9);
        rates.push(run.cfg.train.steps_per_epoch as f64 / seconds);
    }
    Ok(rates)
}

/// Parses `i/N`.
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow!("--shard {s:?}: expected i/N with 0 <= i < N, e.g. 0/4");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

fn run_cmd(req: &RunRequest) -> Result<()> {
    let (plan, indices) = (&req.plan, &req.indices);
    let jobs = resolve_jobs(req.jobs, indices.len());
    let bar = epoch_bar(plan, indices, req.quiet, jobs);
    let outcomes = run_many(plan, indices, jobs, &bar)?;
    bar.finish_and_clear();
    let mut failed = Vec::new();
    for (&i, outcome) in indices.iter().zip(&outcomes) {
        let entry = &plan.plan.runs[i];
        match outcome {
            Ok(Outcome::Skipped) => {
                println!("run {i} ({}): finished before, skipped", entry.dir)
            }
            Ok(Outcome::Ran) => println!("run {i} ({}): done", entry.dir),
            Err(err) => {
                eprintln!("run {i} ({}): failed: {err:#}", entry.dir);
                failed.push(i);
            }
        }
    }
    if !failed.is_empty() {
        bail!(
            "{} of {} runs failed (their folders hold {FAILED_FILE}); rerun to retry them",
            failed.len(),
            indices.len()
        );
    }
    Ok(())
}

/// A path for a generated script: absolute, and free of characters the script could not
/// carry (Slurm's `#SBATCH` lines cannot quote, `%` is its file-name pattern character).
pub fn script_path(p: &Path, what: &str) -> Result<String> {
    let abs = std::path::absolute(p)
        .with_context(|| format!("{what} {}: cannot make it absolute", p.display()))?;
    let s = abs
        .to_str()
        .ok_or_else(|| anyhow!("{what} {}: not UTF-8", abs.display()))?
        .to_string();
    if let Some(c) = s
        .chars()
        .find(|c| c.is_whitespace() || c.is_control() || "%'\"\\$`".contains(*c))
    {
        bail!(
            "{what} {s:?}: holds {c:?}, which the emitted scripts cannot carry; use a path \
             without spaces, quotes, '%', '$' or '\\'"
        );
    }
    Ok(s)
}

/// The cppo binary for a script: `given`, or this one.
pub fn cppo_binary(given: &Option<PathBuf>) -> Result<String> {
    match given {
        Some(p) => script_path(p, "--cppo"),
        None => {
            let exe = std::env::current_exe().context("cannot find the cppo binary's path")?;
            script_path(&exe, "the cppo binary")
        }
    }
}

/// Checks a value for an `#SBATCH` line (which cannot quote).
pub fn check_slurm_value(flag: &str, v: &str) -> Result<()> {
    if v.is_empty()
        || !v
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_:.,+".contains(c))
    {
        bail!("{flag} {v:?}: expected a Slurm value (letters, digits, '-', '_', ':', '.', ',')");
    }
    Ok(())
}

/// The three files of `emit slurm`: the array script, the collect script, the submit script.
pub struct SlurmScripts {
    /// `array.sbatch`.
    pub array: String,
    /// `collect.sbatch`.
    pub collect: String,
    /// `submit.sh`.
    pub submit: String,
}

/// Builds the Slurm scripts for a sweep folder.
pub fn slurm_scripts(req: &SlurmRequest) -> SlurmScripts {
    let (plan, dir, cppo) = (&req.plan, &req.dir, &req.cppo);
    let n = plan.runs.len();
    let mut array_spec = format!("0-{}", n - 1);
    if let Some(k) = req.max_parallel {
        array_spec.push_str(&format!("%{k}"));
    }
    let mut common = format!("#SBATCH --cpus-per-task={}\n", req.cpus_per_task);
    if let Some(t) = &req.time {
        common.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(p) = &req.partition {
        common.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(m) = &req.mem {
        common.push_str(&format!("#SBATCH --mem={m}\n"));
    }
    let name = plan
        .dir
        .file_name()
        .map_or("sweep".into(), |s| s.to_string_lossy().into_owned())
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect::<String>();
    let array = format!(
        "#!/bin/bash\n\
         # {n} runs of {dir}/plan.json, one per array task (written by `cppo sweep emit slurm`).\n\
         # A finished run is skipped and an interrupted one resumes, so resubmitting is safe:\n\
         # sbatch --array=1,3 {dir}/slurm/array.sbatch reruns runs 1 and 3 only.\n\
         #SBATCH --job-name=cppo-{name}\n\
         #SBATCH --array={array_spec}\n\
         {common}\
         #SBATCH --output={dir}/slurm/logs/run-%a.out\n\
         set -euo pipefail\n\
         exec {cppo} sweep run {dir} --index \"$SLURM_ARRAY_TASK_ID\" --jobs 1 --quiet\n"
    );
    let collect = format!(
        "#!/bin/bash\n\
         # Collects {dir} once the array has ended (written by `cppo sweep emit slurm`);\n\
         # fails, naming them, if runs are missing.\n\
         #SBATCH --job-name=cppo-{name}-collect\n\
         #SBATCH --cpus-per-task=1\n\
         {time}{partition}\
         #SBATCH --output={dir}/slurm/logs/collect.out\n\
         set -euo pipefail\n\
         exec {cppo} sweep collect {dir}\n",
        time = req
            .time
            .as_ref()
            .map_or(String::new(), |t| format!("#SBATCH --time={t}\n")),
        partition = req
            .partition
            .as_ref()
            .map_or(String::new(), |p| format!("#SBATCH --partition={p}\n")),
    );
    let submit = format!(
        "#!/usr/bin/env bash\n\
         # Submits the array, then the collect job to run after every task has ended (afterany:\n\
         # collect itself reports missing runs). Extra arguments go to the array's sbatch.\n\
         set -euo pipefail\n\
         array=$(sbatch --parsable \"$@\" {dir}/slurm/array.sbatch)\n\
         array=${{array%%;*}}\n\
         collect=$(sbatch --parsable --dependency=afterany:\"$array\" {dir}/slurm/collect.sbatch)\n\
         collect=${{collect%%;*}}\n\
         echo \"array job $array ({n} tasks), collect job $collect\"\n"
    );
    SlurmScripts {
        array,
        collect,
        submit,
    }
}

fn emit_slurm(req: &SlurmRequest) -> Result<()> {
    let plan = &req.plan;
    let scripts = slurm_scripts(req);
    let slurm = plan.dir.join("slurm");
    ensure_dir(&slurm.join("logs"))?;
    write_atomic(&slurm.join("array.sbatch"), scripts.array.as_bytes())?;
    write_atomic(&slurm.join("collect.sbatch"), scripts.collect.as_bytes())?;
    write_atomic(&slurm.join("submit.sh"), scripts.submit.as_bytes())?;
    println!(
        "wrote {0}/array.sbatch ({1} tasks), {0}/collect.sbatch and {0}/submit.sh; submit with:\n\
         bash {0}/submit.sh",
        script_path(&slurm, "the sweep folder")?,
        plan.runs.len()
    );
    Ok(())
}

/// Checks `--hosts`: comma-separated ssh hosts, nothing a shell would interpret.
pub fn check_hosts(hosts: &str) -> Result<()> {
    if hosts.is_empty()
        || !hosts
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.,:@/".contains(c))
    {
        bail!(
            "--hosts {hosts:?}: expected comma-separated ssh hosts (user@host, or ':' for this machine)"
        );
    }
    Ok(())
}

/// The GNU parallel command line for a sweep folder.
pub fn parallel_line(req: &ParallelRequest) -> String {
    let (dir, cppo) = (&req.dir, &req.cppo);
    let jobs = if req.jobs_per_host == 0 {
        "100%".to_string()
    } else {
        req.jobs_per_host.to_string()
    };
    format!(
        "parallel --jobs {jobs} --sshlogin {hosts} --joblog {dir}/parallel.joblog --resume-failed \
         {cppo} sweep run {dir} --index {{}} --jobs 1 --quiet ::: $(seq 0 {last}) \
         && {cppo} sweep collect {dir}",
        hosts = req.hosts,
        last = req.plan.runs.len() - 1
    )
}

fn emit_parallel(req: &ParallelRequest) -> Result<()> {
    println!("{}", parallel_line(req));
    Ok(())
}
