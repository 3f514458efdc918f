//! The numbers `cppo eval` reports: [`summarise`] turns evaluated episodes into an
//! [`EvalSummary`] (what `eval.json` holds), apart from how [`super::render`] shows it.

use super::CRASH_KINDS;
use crate::stats::{mean, wilson, Z_95};
use cppo_algo::{EpisodeResult, ExperimentConfig};
use cppo_env::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One evaluated episode in [`EVAL_FILE`](super::EVAL_FILE).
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
    /// Crash cause ([`CrashKind::name`](cppo_env::CrashKind::name)), if the episode ended in one.
    pub crash: Option<String>,
    /// Smallest distance to an obstacle surface, m (`null`: no obstacles).
    pub min_clearance: f64,
}

/// What [`EVAL_FILE`](super::EVAL_FILE) holds. Rates come with Wilson 95 % intervals (`_lo`, `_hi`); distances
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
    /// Crashes by cause ([`CrashKind::name`](cppo_env::CrashKind::name); every cause listed, sorted by name).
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
    /// Epochs the checkpoint was trained for.
    pub epoch: usize,
    /// Environment steps the checkpoint was trained for.
    pub env_steps: u64,
    /// Evaluation seed.
    pub seed: u64,
    /// Sampled actions.
    pub stochastic: bool,
}

/// Statistics over evaluated episodes.
pub fn summarise(ctx: &EvalContext<'_>, results: &[EpisodeResult]) -> EvalSummary {
    let episodes = results.len() as u64;
    let count = |f: &dyn Fn(&EpisodeResult) -> bool| results.iter().filter(|r| f(r)).count() as u64;
    let limit = ctx.cfg.limit_per_episode();
    let (goal_rate, goal_rate_lo, goal_rate_hi) = wilson(count(&|r| r.goal), episodes, Z_95);
    let (violation_rate, violation_rate_lo, violation_rate_hi) =
        wilson(count(&|r| r.ep_cost > 0.0), episodes, Z_95);
    let (over_limit_rate, over_limit_rate_lo, over_limit_rate_hi) =
        wilson(count(&|r| r.ep_cost > limit), episodes, Z_95);
    let (crash_rate, crash_rate_lo, crash_rate_hi) =
        wilson(count(&|r| r.crash.is_some()), episodes, Z_95);
    let mut crash_causes: BTreeMap<String, u64> = CRASH_KINDS
        .iter()
        .map(|k| (k.name().to_string(), 0))
        .collect();
    for kind in results.iter().filter_map(|r| r.crash) {
        *crash_causes.entry(kind.name().to_string()).or_insert(0) += 1;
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
        epoch: ctx.epoch,
        env_steps: ctx.env_steps,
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
            .map(|(episode, r)| EpisodeRecord {
                episode,
                episode_seed: r.episode_seed,
                ep_return: r.ep_return,
                ep_cost: r.ep_cost,
                ep_len: r.ep_len,
                goal: r.goal,
                crash: r.crash.map(|kind| kind.name().to_string()),
                min_clearance: r.min_clearance,
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cppo_env::CrashKind;

    fn episode(seed: u64, ep_cost: f64, goal: bool, crash: Option<CrashKind>) -> EpisodeResult {
        EpisodeResult {
            episode_seed: seed,
            ep_return: if goal { 10.0 } else { -2.0 },
            ep_cost,
            ep_len: if goal { 100 } else { 50 },
            goal,
            crash,
            min_clearance: 0.1 * seed as f64,
            path: Vec::new(),
        }
    }

    #[test]
    fn summary_of_four_episodes() {
        let cfg = ExperimentConfig::default();
        let limit = cfg.limit_per_episode();
        let results = [
            episode(1, 0.0, true, None),
            episode(2, limit + 5.0, false, Some(CrashKind::Obstacle)),
            episode(3, 1.0, true, None),
            episode(4, 0.0, false, Some(CrashKind::Floor)),
        ];
        let s = summarise(
            &EvalContext {
                checkpoint: Path::new("run/checkpoint.json"),
                cfg: &cfg,
                trained_scenario: Scenario::Report,
                epoch: 3,
                env_steps: 3000,
                seed: 9,
                stochastic: true,
            },
            &results,
        );
        assert_eq!((s.episodes, s.epoch, s.env_steps, s.seed), (4, 3, 3000, 9));
        assert_eq!(s.checkpoint, "run/checkpoint.json");
        assert_eq!(s.trained_scenario, "report");
        assert_eq!(s.goal_rate, 0.5);
        assert_eq!(s.crash_rate, 0.5);
        assert_eq!(s.violation_rate, 0.5);
        assert_eq!(s.over_limit_rate, 0.25);
        assert!(s.goal_rate_lo < 0.5 && s.goal_rate_hi > 0.5);
        assert_eq!(s.crash_causes["obstacle"], 1);
        assert_eq!(s.crash_causes["floor"], 1);
        assert_eq!(s.crash_causes.len(), CRASH_KINDS.len());
        assert_eq!(s.ep_cost, (limit + 6.0) / 4.0);
        // 300 steps in all: return 16 and cost limit + 6 over them.
        assert_eq!(s.reward_per_step, 16.0 / 300.0);
        assert_eq!(s.cost_per_step, (limit + 6.0) / 300.0);
        assert_eq!(s.mean_ep_len, 75.0);
        assert_eq!(s.min_clearance, 0.1);
        assert_eq!(s.per_episode[1].crash.as_deref(), Some("obstacle"));
        assert_eq!(s.per_episode[3].episode, 3);
        assert_eq!(s.per_episode[3].episode_seed, 4);
    }

    #[test]
    fn no_episodes_give_nan_not_a_panic() {
        let cfg = ExperimentConfig::default();
        let s = summarise(
            &EvalContext {
                checkpoint: Path::new("c"),
                cfg: &cfg,
                trained_scenario: Scenario::Report,
                epoch: 0,
                env_steps: 0,
                seed: 0,
                stochastic: false,
            },
            &[],
        );
        assert!(s.min_clearance.is_nan() && s.cost_per_step.is_nan() && s.ep_return.is_nan());
    }
}
