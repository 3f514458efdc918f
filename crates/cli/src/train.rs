//! `cppo train`: one run, with curve, checkpoint, resolved config and summary.

use crate::experiment::{ensure_dir, load_experiment, override_config, write_atomic, Override};
use crate::outcome::{check_memory, stop_flag, FolderLock, Interrupted, UsageError};
use crate::stats::mean_of_finite;
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{EpochMetrics, EvalPass, ExperimentConfig, TrainConfig, Trainer, Validation};
use cppo_nets::ModelFile;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// File names inside a run folder.
pub const CURVE_FILE: &str = "curve.csv";
/// Checkpoint file name.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// Resolved config file name.
pub const CONFIG_FILE: &str = "config.toml";
/// Summary file name.
pub const SUMMARY_FILE: &str = "summary.json";
/// The best validated policy (`train.eval_every`), a checkpoint.
pub const BEST_CHECKPOINT_FILE: &str = "best_checkpoint.json";
/// Every validation of `train.eval_every` and the best one.
pub const VALIDATION_FILE: &str = "validation.json";
/// What makes a folder hold a run: any of these files (and `eval/`, removed by `--force`).
pub const RUN_FILES: [&str; 6] = [
    CHECKPOINT_FILE,
    CURVE_FILE,
    CONFIG_FILE,
    SUMMARY_FILE,
    BEST_CHECKPOINT_FILE,
    VALIDATION_FILE,
];

/// [`VALIDATION_FILE`]: the validations so far, in epoch order, and the best of them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationLog {
    /// `train.eval_every` of the validations (absent in logs of older versions).
    #[serde(default)]
    pub eval_every: Option<usize>,
    /// `train.eval_episodes` of the validations (absent in logs of older versions).
    #[serde(default)]
    pub eval_episodes: Option<usize>,
    /// `train.eval_points` of the validations (absent when none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub eval_points: Vec<String>,
    /// `train.eval_pass` of the validations (absent when none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_pass: Option<EvalPass>,
    /// The best validation (the policy in [`BEST_CHECKPOINT_FILE`]).
    pub best: Option<Validation>,
    /// Every validation, in epoch order.
    pub validations: Vec<Validation>,
}

impl ValidationLog {
    /// An empty log for the validations of `train` (`eval_every`, `eval_episodes`,
    /// `eval_points`, `eval_pass`).
    pub fn new(train: &TrainConfig) -> Self {
        Self {
            eval_every: Some(train.eval_every),
            eval_episodes: Some(train.eval_episodes),
            eval_points: train.eval_points.clone(),
            eval_pass: train.eval_pass,
            ..Self::default()
        }
    }

    /// The log of a resumed run: `path`'s validations up to `epoch`, the best chosen again
    /// among them; a new log without the file. A resume from a checkpoint before the last
    /// validations redoes them to the same numbers (and so writes the same best checkpoint
    /// again), which holds only with the same validation settings: a log written with
    /// others is an error (validations of other episodes do not compare).
    pub fn resume(path: &Path, epoch: usize, train: &TrainConfig) -> Result<Self> {
        let mut log = Self::new(train);
        let (eval_every, eval_episodes) = (train.eval_every, train.eval_episodes);
        let (eval_points, eval_pass) = (&train.eval_points, train.eval_pass);
        if !path.exists() {
            return Ok(log);
        }
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let old: ValidationLog = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a validation log written by cppo train (remove it to start the log anew)",
                path.display()
            )
        })?;
        let other = |stored: Option<usize>, now: usize| stored.is_some_and(|s| s != now);
        if other(old.eval_every, eval_every)
            || other(old.eval_episodes, eval_episodes)
            || old.validations.iter().any(|v| v.episodes != eval_episodes)
            || &old.eval_points != eval_points
            || old.eval_pass != eval_pass
        {
            let pass = eval_pass.map_or("none".to_string(), |p| {
                format!("goal_rate {}, crash_rate {}", p.goal_rate, p.crash_rate)
            });
            bail!(
                "{}: written with other validation settings than train.eval_every = {eval_every}, \
                 train.eval_episodes = {eval_episodes}, train.eval_points = {eval_points:?}, \
                 train.eval_pass = {pass}; \
                 resume with those of the log, or remove it and {BEST_CHECKPOINT_FILE} to \
                 validate anew",
                path.display()
            );
        }
        for v in old.validations.into_iter().filter(|v| v.epoch <= epoch) {
            log.push(v);
        }
        Ok(log)
    }

    /// Adds a validation; returns whether it is the new best.
    pub fn push(&mut self, v: Validation) -> bool {
        let better = self.best.as_ref().is_none_or(|b| v.better_than(b));
        if better {
            self.best = Some(v.clone());
        }
        self.validations.push(v);
        better
    }
}

/// The run files present in `dir`, in [`RUN_FILES`] order.
pub fn run_files_in(dir: &Path) -> Vec<&'static str> {
    RUN_FILES
        .into_iter()
        .filter(|f| dir.join(f).exists())
        .collect()
}

/// Removes a run's files (and its `eval/` folder) from `dir`, for `--force`.
pub fn remove_run_files(dir: &Path) -> Result<()> {
    for f in RUN_FILES {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    let eval = dir.join("eval");
    if eval.is_dir() {
        std::fs::remove_dir_all(&eval)
            .with_context(|| format!("cannot remove {}", eval.display()))?;
    }
    Ok(())
}

/// Refuses to start when the rollout buffers of `cfg` would not fit in memory.
pub fn check_run_memory(cfg: &ExperimentConfig) -> Result<()> {
    // Per stored step: observation (twice: rollout and minibatch copies), action, log-prob,
    // two values, two returns, two advantages and the permutation, in 4- and 8-byte numbers.
    let obs = 64.0_f64;
    let per_step = 4.0 * (2.0 * obs + 4.0 + 8.0) + 8.0 * 4.0;
    let steps = cfg.train.steps_per_epoch as f64;
    let envs = cfg.train.num_envs as f64;
    check_memory(
        &format!(
            "train.steps_per_epoch = {} on train.num_envs = {}",
            cfg.train.steps_per_epoch, cfg.train.num_envs
        ),
        steps * per_step + envs * 64.0 * 1024.0,
    )
}

/// Column names of `curve.csv`, in order: the fields of [`EpochMetrics`], as csv's serde
/// support writes them (so the header cannot drift from the struct).
pub fn curve_columns() -> Result<Vec<String>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.serialize(EpochMetrics::default())?;
    let text = w.into_inner().map_err(|e| anyhow!("{e}"))?;
    let mut r = csv::Reader::from_reader(text.as_slice());
    Ok(r.headers()?.iter().map(str::to_string).collect())
}

/// The curve as CSV text (header [`curve_columns`]).
pub fn curve_csv(rows: &[EpochMetrics]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    if rows.is_empty() {
        w.write_record(curve_columns()?)?;
    }
    for r in rows {
        w.serialize(r)?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

/// Reads a curve written by [`curve_csv`].
pub fn read_curve(path: &Path) -> Result<Vec<EpochMetrics>> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for (i, row) in r.deserialize().enumerate() {
        out.push(row.with_context(|| format!("{}: row {}", path.display(), i + 2))?);
    }
    Ok(out)
}

/// What `summary.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Algorithm (`ppo` or `cppo`).
    pub algo: String,
    /// Scenario.
    pub scenario: String,
    /// Run seed.
    pub seed: u64,
    /// Epochs completed.
    pub epochs: usize,
    /// Environment steps.
    pub env_steps: u64,
    /// Wall-clock seconds (0 without `train.wall_clock`).
    pub wall_s: f64,
    /// Environment steps per second, end to end (0 without wall clock).
    pub steps_per_s: f64,
    /// Share of the time in rollouts (0 without wall clock).
    pub rollout_share: f64,
    /// Cost limit per episode.
    pub cost_limit_per_episode: f64,
    /// Epochs averaged in the `last_*` fields.
    pub last_epochs: usize,
    /// Mean reward per step over the last epochs (the report's Table 2).
    pub last_reward_per_step: f64,
    /// Mean cost per step over the last epochs.
    pub last_cost_per_step: f64,
    /// Mean goal rate over the last epochs.
    pub last_goal_rate: f64,
    /// Mean episode cost over the last epochs.
    pub last_ep_cost: f64,
    /// Cost rate over the whole run.
    pub cost_rate: f64,
    /// Final metrics row.
    pub final_epoch: EpochMetrics,
}

/// Summary of a finished curve.
pub fn summarise(cfg: &ExperimentConfig, rows: &[EpochMetrics], last: usize) -> Option<RunSummary> {
    let fin = *rows.last()?;
    let tail = &rows[rows.len().saturating_sub(last)..];
    let wall: f64 = rows.iter().map(|r| r.wall_s).fold(0.0, f64::max);
    let rollout: f64 = rows.iter().map(|r| r.rollout_s).sum();
    let update: f64 = rows.iter().map(|r| r.update_s).sum();
    Some(RunSummary {
        algo: format!("{:?}", cfg.algo.kind).to_lowercase(),
        scenario: cfg.env.scenario.name().to_string(),
        seed: cfg.seed,
        epochs: fin.epoch,
        env_steps: fin.env_steps,
        wall_s: wall,
        steps_per_s: if wall > 0.0 {
            fin.env_steps as f64 / wall
        } else {
            0.0
        },
        rollout_share: if rollout + update > 0.0 {
            rollout / (rollout + update)
        } else {
            0.0
        },
        cost_limit_per_episode: cfg.limit_per_episode(),
        last_epochs: tail.len(),
        last_reward_per_step: mean_of_finite(tail.iter().map(|r| r.reward_per_step)),
        last_cost_per_step: mean_of_finite(tail.iter().map(|r| r.cost_per_step)),
        last_goal_rate: mean_of_finite(tail.iter().map(|r| r.goal_rate)),
        last_ep_cost: mean_of_finite(tail.iter().map(|r| r.ep_cost)),
        cost_rate: fin.cost_rate,
        final_epoch: fin,
    })
}

/// Options of one training run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Show a progress bar (when stderr is a terminal).
    pub progress: bool,
    /// Print the end summary on stdout.
    pub print_summary: bool,
    /// Set to stop after the current epoch.
    pub stop: Option<Arc<AtomicBool>>,
    /// A shared bar advanced by one per epoch (compare), instead of the run's own.
    pub shared_bar: Option<ProgressBar>,
}

/// Runs (or continues) a training run to the end, writing its folder. Returns the curve.
pub fn run_training(
    mut trainer: Trainer,
    mut rows: Vec<EpochMetrics>,
    opts: &RunOptions,
) -> Result<Vec<EpochMetrics>> {
    let cfg = trainer.config().clone();
    // Every validation point's configuration is checked before anything is written.
    let point_configs = crate::robustness::eval_point_configs(&cfg)?;
    ensure_dir(&opts.out)?;
    let config_text = toml::to_string(&cfg).context("serialising the resolved config")?;
    write_atomic(&opts.out.join(CONFIG_FILE), config_text.as_bytes())?;
    let ckpt = opts.out.join(CHECKPOINT_FILE);
    let bar = if opts.progress && std::io::stderr().is_terminal() {
        let b = ProgressBar::with_draw_target(
            Some(cfg.train.epochs as u64),
            ProgressDrawTarget::stderr(),
        );
        b.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} epochs {msg}")
                .expect("static template"),
        );
        b.set_position(trainer.epoch() as u64);
        b
    } else {
        ProgressBar::hidden()
    };
    let every = cfg.train.checkpoint_every;
    let mut saved = ckpt.exists().then(|| trainer.epoch());
    let validation_path = opts.out.join(VALIDATION_FILE);
    let eval_every = cfg.train.eval_every;
    let mut validations = if eval_every > 0 {
        ValidationLog::resume(&validation_path, trainer.epoch(), &cfg.train)?
    } else {
        ValidationLog::default()
    };

    let kept = |saved: Option<usize>| match saved {
        Some(epoch) => format!(
            "the last good checkpoint (epoch {epoch}) is kept: {}",
            ckpt.display()
        ),
        None => "no checkpoint had been written yet".to_string(),
    };
    while !trainer.done() {
        let m = match trainer.run_epoch() {
            Ok(m) => m,
            Err(e) => {
                bar.abandon();
                bail!("{e}; {}", kept(saved));
            }
        };
        rows.push(m);
        write_atomic(&opts.out.join(CURVE_FILE), &curve_csv(&rows)?)?;
        // On the multiples of eval_every only (as SB3's EvalCallback), so that a run extended
        // later validates as one trained straight to its end.
        if eval_every > 0 && m.epoch % eval_every == 0 {
            // The best checkpoint first: a log never names a best that was not written.
            let v = match validate(&trainer, &cfg.train, &point_configs) {
                Ok(v) => v,
                Err(e) => {
                    bar.abandon();
                    bail!("{e}; {}", kept(saved));
                }
            };
            if validations.push(v) {
                trainer.save_checkpoint(&opts.out.join(BEST_CHECKPOINT_FILE))?;
            }
            write_atomic(
                &validation_path,
                serde_json::to_string_pretty(&validations)?.as_bytes(),
            )?;
        }
        let stop = opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
        if trainer.done() || stop || (every > 0 && m.epoch % every == 0) {
            trainer.save_checkpoint(&ckpt)?;
            saved = Some(m.epoch);
        }
        bar.set_position(m.epoch as u64);
        if let Some(b) = &opts.shared_bar {
            b.inc(1);
        }
        bar.set_message(format!(
            "{:.0} steps/s  return {:.2}  cost {:.2}  λ {:.3}  goal {:.0}%",
            m.steps_per_s,
            m.ep_return,
            m.ep_cost,
            m.lambda,
            100.0 * m.goal_rate
        ));
        if stop && !trainer.done() {
            bar.abandon();
            return Err(Interrupted(format!(
                "stopped after epoch {} (checkpoint saved: resume with --resume {})",
                m.epoch,
                ckpt.display()
            ))
            .into());
        }
    }
    bar.finish_and_clear();
    let summary = summarise(&cfg, &rows, 20).ok_or_else(|| anyhow!("no epoch ran"))?;
    write_atomic(
        &opts.out.join(SUMMARY_FILE),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    if opts.print_summary {
        print_summary(&summary, &opts.out)?;
        if let Some(b) = &validations.best {
            println!(
                "  best validated policy: epoch {}, goal {:.1} %, crash {:.1} %, ep cost {:.2}{} ({} episodes{}{}): {}",
                b.epoch,
                100.0 * b.goal_rate,
                100.0 * b.crash_rate,
                b.ep_cost,
                if b.within_limit { "" } else { " (over the limit)" },
                b.episodes,
                b.worst
                    .as_ref()
                    .map(|w| format!(", worst setting {w}"))
                    .unwrap_or_default(),
                b.passed
                    .map(|n| format!(
                        ", {n} of {} settings pass",
                        1 + cfg.train.eval_points.len()
                    ))
                    .unwrap_or_default(),
                opts.out.join(BEST_CHECKPOINT_FILE).display()
            );
        }
    }
    Ok(rows)
}

/// One validation: the task's alone, or with `train.eval_points` the worst of the task and the
/// points (`configs`, one per point); with `train.eval_pass`, how many settings passed.
fn validate(
    trainer: &Trainer,
    train: &TrainConfig,
    configs: &[ExperimentConfig],
) -> std::result::Result<Validation, cppo_algo::TrainError> {
    let points = &train.eval_points;
    let mut settings = vec![("task", trainer.config())];
    settings.extend(points.iter().map(String::as_str).zip(configs));
    let mut vals = trainer.validate_settings(&settings)?;
    let passed = train
        .eval_pass
        .map(|p| vals.iter().filter(|v| v.passes(&p)).count());
    let mut v = if points.is_empty() {
        vals.remove(0)
    } else {
        let named = settings.iter().map(|(n, _)| n.to_string()).zip(vals);
        Validation::worst_of(named.collect()).expect("the task's validation")
    };
    v.passed = passed;
    Ok(v)
}

fn print_summary(s: &RunSummary, out: &Path) -> Result<()> {
    use std::fmt::Write as _;
    let mut t = String::new();
    let f = &s.final_epoch;
    let _ = writeln!(
        t,
        "{} on {} (seed {}): {} epochs, {} env steps",
        s.algo, s.scenario, s.seed, s.epochs, s.env_steps
    );
    if s.wall_s > 0.0 {
        let _ = writeln!(
            t,
            "  wall {:.1} s, {:.0} env steps/s ({:.0} % rollout, {:.0} % update)",
            s.wall_s,
            s.steps_per_s,
            100.0 * s.rollout_share,
            100.0 * (1.0 - s.rollout_share)
        );
    }
    let _ = writeln!(
        t,
        "  final epoch: return {:.2}, ep cost {:.2} (limit {:.2}), goal {:.1} %, crash {:.1} %, λ {:.4}",
        f.ep_return,
        f.ep_cost,
        s.cost_limit_per_episode,
        100.0 * f.goal_rate,
        100.0 * f.crash_rate,
        f.lambda
    );
    let _ = writeln!(
        t,
        "  last {} epochs: reward/step {:.4}, cost/step {:.4}, goal {:.1} %; cost rate {:.4}",
        s.last_epochs,
        s.last_reward_per_step,
        s.last_cost_per_step,
        100.0 * s.last_goal_rate,
        s.cost_rate
    );
    let _ = writeln!(t, "  wrote {}", out.display());
    crate::config_cmd::write_stdout(&t)
}

/// Arguments of `cppo train`, validated.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    /// Experiment file (None with `--resume`: the checkpoint's).
    pub config: Option<PathBuf>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--out`.
    pub out: Option<PathBuf>,
    /// `--set` overrides.
    pub overrides: Vec<Override>,
    /// `--resume`.
    pub resume: Option<PathBuf>,
    /// `--force`: replace the run already in `out`.
    pub force: bool,
    /// `--quiet`.
    pub quiet: bool,
}

/// The dotted keys whose values differ between two experiments (`a` the checkpoint's),
/// with both values, for the resume mismatch message.
pub fn differing_keys(a: &ExperimentConfig, b: &ExperimentConfig) -> Vec<String> {
    fn flat(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flat(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let table = |c: &ExperimentConfig| {
        let mut m = std::collections::BTreeMap::new();
        if let Ok(t) = toml::Table::try_from(c) {
            flat("", &toml::Value::Table(t), &mut m);
        }
        m
    };
    let (ta, tb) = (table(a), table(b));
    let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| ta.get(*k) != tb.get(*k))
        .map(|k| {
            let show =
                |v: Option<&String>| v.map_or("(unset)".to_string(), |s| crate::outcome::cut(s));
            format!(
                "{k} (checkpoint {}, now {})",
                show(ta.get(k)),
                show(tb.get(k))
            )
        })
        .collect()
}

/// `cppo train`.
pub fn train(req: &TrainRequest) -> Result<()> {
    let overrides = req.overrides.clone();
    let stop = stop_flag();
    let (trainer, rows, out, fresh) = match &req.resume {
        Some(ckpt) => {
            // The message already holds its cause: flatten it (`{:#}` would repeat it).
            let model = ModelFile::load(ckpt).map_err(|e| anyhow!("{e}"))?;
            let (_, stored) =
                Trainer::read_state(&model).map_err(|e| anyhow!("{}: {e}", ckpt.display()))?;
            let mut cfg = match &req.config {
                Some(p) => load_experiment(Some(p), &overrides)?,
                None => override_config(&stored, &overrides, &ckpt.display().to_string())?,
            };
            if let Some(seed) = req.seed {
                cfg.seed = seed;
            }
            let same = cppo_algo::checkpoint::with_resumable_keys(&stored, &cfg);
            let diff = differing_keys(&same, &cfg);
            if !diff.is_empty() {
                bail!(
                    "{}: the experiment differs from the checkpoint's in {}; only {} may change \
                     on resume (train.epochs not with algo.lr_decay)",
                    ckpt.display(),
                    diff.join(", "),
                    cppo_algo::checkpoint::RESUMABLE_KEYS.join(", ")
                );
            }
            check_run_memory(&cfg)?;
            crate::robustness::eval_point_configs(&cfg)?;
            let trainer = Trainer::from_checkpoint(&model, cfg)
                .map_err(|e| anyhow!("{}: {e}", ckpt.display()))?;
            let out = req
                .out
                .clone()
                .or_else(|| ckpt.parent().map(Path::to_path_buf))
                .unwrap_or_else(|| PathBuf::from("."));
            let curve_path = out.join(CURVE_FILE);
            let mut rows = if curve_path.exists() {
                read_curve(&curve_path)?
            } else {
                Vec::new()
            };
            rows.retain(|r| r.epoch <= trainer.epoch());
            if rows.len() != trainer.epoch() {
                bail!(
                    "{}: holds {} epochs but the checkpoint is at epoch {}; resume into the run's own folder",
                    curve_path.display(),
                    rows.len(),
                    trainer.epoch()
                );
            }
            (trainer, rows, out, false)
        }
        None => {
            let path = req.config.as_deref().ok_or_else(|| {
                UsageError("train needs --config FILE (or --resume CHECKPOINT)".into())
            })?;
            let mut cfg = load_experiment(Some(path), &overrides)?;
            if let Some(seed) = req.seed {
                cfg.seed = seed;
            }
            check_run_memory(&cfg)?;
            let out = req.out.clone().unwrap_or_else(|| default_out(&cfg));
            let present = run_files_in(&out);
            if !present.is_empty() && !req.force {
                bail!(
                    "{} already holds a run ({}): pass --force to replace it, or --resume {} to \
                     continue it",
                    out.display(),
                    present.join(", "),
                    out.join(CHECKPOINT_FILE).display()
                );
            }
            (Trainer::new(cfg)?, Vec::new(), out, true)
        }
    };
    let created = !out.exists();
    ensure_dir(&out)?;
    let lock = FolderLock::acquire(&out)?;
    if fresh && req.force {
        remove_run_files(&out)?;
    }
    let result = run_training(
        trainer,
        rows,
        &RunOptions {
            out: out.clone(),
            progress: !req.quiet,
            print_summary: true,
            stop: Some(stop),
            shared_bar: None,
        },
    );
    if let Err(e) = &result {
        // A fresh run that failed before its first checkpoint leaves nothing behind.
        let interrupted = e.downcast_ref::<Interrupted>().is_some();
        if fresh && !interrupted && !out.join(CHECKPOINT_FILE).exists() {
            for f in RUN_FILES {
                let _ = std::fs::remove_file(out.join(f));
            }
            drop(lock);
            if created {
                let _ = std::fs::remove_dir(&out);
            }
        }
    }
    result.map(|_| ())
}

/// `runs/<algo>-<scenario>-seed<k>`.
pub fn default_out(cfg: &ExperimentConfig) -> PathBuf {
    PathBuf::from("runs").join(format!(
        "{}-{}-seed{}",
        format!("{:?}", cfg.algo.kind).to_lowercase(),
        cfg.env.scenario.name(),
        cfg.seed
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_header_is_the_metrics_fields_and_rows_round_trip() {
        let columns = curve_columns().unwrap();
        assert_eq!(&columns[..3], ["epoch", "env_steps", "wall_s"]);
        assert_eq!(columns.last().map(String::as_str), Some("difficulty"));
        let mut unique = columns.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), columns.len(), "{columns:?}");

        let empty = String::from_utf8(curve_csv(&[]).unwrap()).unwrap();
        assert_eq!(empty.trim_end(), columns.join(","));
        let rows = [
            EpochMetrics {
                epoch: 1,
                env_steps: 256,
                lambda: 0.5,
                ..Default::default()
            },
            EpochMetrics {
                epoch: 2,
                env_steps: 512,
                ep_return: -3.25,
                ..Default::default()
            },
        ];
        let text = String::from_utf8(curve_csv(&rows).unwrap()).unwrap();
        assert_eq!(text.lines().next(), Some(columns.join(",").as_str()));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CURVE_FILE);
        std::fs::write(&path, &text).unwrap();
        assert_eq!(read_curve(&path).unwrap(), rows);
    }
}
