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
//!
//! [`summary`] computes the numbers, [`render`] the CSV and the printed lines, [`plot`] the
//! trajectory plot.

use crate::config_cmd::write_stdout;
use crate::experiment::{ensure_dir, write_atomic};
use anyhow::{anyhow, Context, Result};
use cppo_algo::{evaluate, ExperimentConfig, LoadedPolicy, Trainer, TrainerState};
use cppo_env::{CrashKind, Scenario};
use cppo_nets::ModelFile;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub mod plot;
pub mod render;
pub mod summary;

pub use plot::traj_world;
pub use render::{summary_text, trajectories_csv};
pub use summary::{summarise, EpisodeRecord, EvalContext, EvalSummary};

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

/// Which policies `cppo eval` evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policies {
    /// The deterministic (into [`EVAL_FILE`]) and the stochastic one (into
    /// [`EVAL_STOCHASTIC_FILE`]).
    Both,
    /// `--deterministic`: mean actions only.
    Deterministic,
    /// `--stochastic`: sampled actions only, into [`EVAL_FILE`].
    Stochastic,
}

impl Policies {
    /// Whether each evaluated policy samples its actions, in the order evaluated.
    pub fn stochastic(self) -> &'static [bool] {
        match self {
            Policies::Both => &[false, true],
            Policies::Deterministic => &[false],
            Policies::Stochastic => &[true],
        }
    }
}

/// Arguments of `cppo eval`, validated.
#[derive(Debug, Clone)]
pub struct EvalRequest {
    /// Checkpoint written by `cppo train` or `cppo compare`.
    pub checkpoint: PathBuf,
    /// Episodes to run (at least 1).
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// The policies to evaluate.
    pub policies: Policies,
    /// Scenario to evaluate on instead of the one trained on.
    pub scenario: Option<Scenario>,
    /// Output folder.
    pub out: PathBuf,
}

/// Runs `cppo eval`.
pub fn run(req: &EvalRequest) -> Result<()> {
    let ckpt = &req.checkpoint;
    let (model, state, mut cfg) = load_checkpoint(ckpt)?;
    let trained = cfg.env.scenario;
    let origin = match req.scenario {
        Some(scenario) => {
            cfg.env.scenario = scenario;
            format!("{} with --scenario {}", ckpt.display(), scenario.name())
        }
        None => ckpt.display().to_string(),
    };
    cfg.validate()
        .map_err(|e| anyhow!("{origin}: invalid setting: {e}"))?;
    let out = &req.out;
    let modes = req.policies.stochastic();
    // Every flown position is kept for trajectories.csv: x, y, z per step, episode and
    // evaluated policy (both unless --deterministic or --stochastic).
    let horizon = f64::from(cfg.env.horizon_steps()) + 1.0;
    crate::outcome::check_memory(
        &format!("--episodes {}", req.episodes),
        modes.len() as f64 * req.episodes as f64 * (horizon * 3.0 * 8.0 + 512.0),
    )?;
    ensure_dir(out)?;

    let mut policy = LoadedPolicy::from_model(&model, cfg.algo.norm_obs)
        .map_err(|e| anyhow!("{}: {e}", ckpt.display()))?;
    // Evaluate everything before writing anything.
    let mut evaluated = Vec::new();
    for &stochastic in modes {
        let results = evaluate(
            &mut policy,
            &cfg.task_env(),
            req.episodes,
            req.seed,
            stochastic,
        )
        .map_err(|e| anyhow!("{origin}: {e}"))?;
        let summary = summarise(
            &EvalContext {
                checkpoint: ckpt,
                cfg: &cfg,
                trained_scenario: trained,
                epoch: state.epoch,
                env_steps: state.env_steps,
                seed: req.seed,
                stochastic,
            },
            &results,
        );
        evaluated.push((results, summary));
    }
    let mut text = String::new();
    let mut files = Vec::new();
    for (index, (results, summary)) in evaluated.iter().enumerate() {
        // The first policy keeps the plain names; the second (stochastic) gets a suffix.
        let (json_name, csv_name, svg_name) = if index == 0 {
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
            .and_then(|()| plot::write_plot(&out.join(svg_name), &cfg, summary, results))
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
}
