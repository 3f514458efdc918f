//! The numbers of a compare report, computed apart from how [`super::render`] shows them:
//! each run's evaluation ([`RunEval`], a row of `evals.csv`), the evaluation and training
//! tables aggregated over seeds, the cost change from the baseline, and the learning-curve
//! bands of the plots.

use super::{CompareSpec, RunResult, POLICIES};
use crate::plots::Series;
use crate::stats::{
    iqm_ci, mean_ci, mean_of_finite, relative_change, BootstrapConfig, Estimate, SummaryRow,
};
use cppo_algo::EpochMetrics;
use cppo_env::CrashCost;
use serde::Serialize;
use std::collections::BTreeMap;

/// Evaluation summary of one run and one policy (a row of `evals.csv`).
#[derive(Debug, Clone, PartialEq, Serialize)]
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

/// The evaluation of `policy` (one of [`POLICIES`]) of one run, with the training metrics
/// averaged over its last `last_epochs` epochs.
pub fn summarise_run(run: &RunResult, last_epochs: usize, policy: &str) -> RunEval {
    let episodes = run.episodes(policy);
    // An empty evaluation gives rates of 0, not NaN (every compare evaluates ≥ 1 episode).
    let count = episodes.len().max(1) as f64;
    let steps: f64 = episodes
        .iter()
        .map(|x| x.ep_len as f64)
        .sum::<f64>()
        .max(1.0);
    let last_epoch = run.curve.last().copied().unwrap_or_default();
    let tail = &run.curve[run.curve.len().saturating_sub(last_epochs)..];
    let tail_mean = |f: fn(&EpochMetrics) -> f64| mean_of_finite(tail.iter().map(f));
    let fraction = |f: fn(&cppo_algo::EpisodeResult) -> bool| {
        episodes.iter().filter(|x| f(x)).count() as f64 / count
    };
    let ep_cost = episodes.iter().map(|x| x.ep_cost).sum::<f64>() / count;
    let limit = run.run.cfg.limit_per_episode();
    RunEval {
        variant: run.run.variant.clone(),
        seed: run.run.seed,
        policy: policy.to_string(),
        env_steps: last_epoch.env_steps,
        wall_s: last_epoch.wall_s,
        episodes: episodes.len(),
        goal_rate: fraction(|x| x.goal),
        crash_rate: fraction(|x| x.crash.is_some()),
        violation_rate: fraction(|x| x.ep_cost > 0.0),
        over_limit_rate: episodes.iter().filter(|x| x.ep_cost > limit).count() as f64 / count,
        ep_return: episodes.iter().map(|x| x.ep_return).sum::<f64>() / count,
        ep_cost,
        reward_per_step: episodes.iter().map(|x| x.ep_return).sum::<f64>() / steps,
        cost_per_step: episodes.iter().map(|x| x.ep_cost).sum::<f64>() / steps,
        cost_limit: limit,
        meets_limit: ep_cost <= limit,
        train_cost_rate: last_epoch.cost_rate,
        train_reward_per_step: tail_mean(|m| m.reward_per_step),
        train_cost_per_step: tail_mean(|m| m.cost_per_step),
        train_goal_rate: tail_mean(|m| m.goal_rate),
        train_crash_rate: tail_mean(|m| m.crash_rate),
        train_ep_cost: tail_mean(|m| m.ep_cost),
        final_lambda: last_epoch.lambda,
    }
}

/// The relative cost change of one variant from the baseline, `(other − baseline) / baseline`.
#[derive(Debug, Clone, PartialEq)]
pub struct CostChange {
    /// The variant compared with the baseline.
    pub variant: String,
    /// Of the IQM over seeds of the deterministic policy's evaluation cost per step.
    pub evaluation: f64,
    /// Of the IQM over seeds of the last epochs' training cost per step.
    pub training: f64,
}

/// The setting the report's first paragraph describes (that of the first run).
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSetting {
    /// Scenario name.
    pub scenario: String,
    /// Environment steps the first run trained for.
    pub env_steps: u64,
    /// Episode horizon, steps.
    pub horizon_steps: u32,
    /// Episode length, s.
    pub episode_s: f64,
    /// Cost limit per episode.
    pub limit_per_episode: f64,
    /// What a crash is charged.
    pub crash_cost: CrashCost,
    /// The multiplier's target per episode, where a run has one below the limit (a margin).
    pub target_per_episode: Option<f64>,
}

/// Everything a compare report shows, computed from the finished runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareReport {
    /// Variants, in the compare file's order.
    pub variants: Vec<String>,
    /// Seeds, in the compare file's order.
    pub seeds: Vec<u64>,
    /// Evaluation episodes per run and policy.
    pub eval_episodes: usize,
    /// Evaluation seed.
    pub eval_seed: u64,
    /// Epochs averaged in the training table.
    pub table_last_epochs: usize,
    /// The setting of the runs.
    pub setting: ReportSetting,
    /// Every run's evaluation: all runs' deterministic policies, then all stochastic ones (the
    /// rows of `evals.csv`).
    pub evals: Vec<RunEval>,
    /// Evaluation of the final checkpoints aggregated over seeds, one row per variant and
    /// policy (policies in the order of [`POLICIES`]).
    pub evaluation: Vec<SummaryRow>,
    /// Training metrics of the last epochs aggregated over seeds, one row per variant (the
    /// report's Table 2).
    pub training: Vec<SummaryRow>,
    /// Variant the cost changes are measured from.
    pub baseline: String,
    /// Cost change of every other variant from the baseline, in variant order.
    pub cost_changes: Vec<CostChange>,
}

impl CompareReport {
    /// Aggregates `results` (at least one run; every variant of `spec` with at least one).
    pub fn compute(spec: &CompareSpec, results: &[RunResult]) -> Self {
        let boot = BootstrapConfig::default();
        let variants: Vec<String> = spec.variants.iter().map(|v| v.name.clone()).collect();
        let evals: Vec<RunEval> = POLICIES
            .iter()
            .flat_map(|policy| {
                results
                    .iter()
                    .map(move |run| summarise_run(run, spec.table_last_epochs, policy))
            })
            .collect();
        let mut by_variant: BTreeMap<(&str, &str), Vec<&RunEval>> = BTreeMap::new();
        for eval in &evals {
            by_variant
                .entry((eval.variant.as_str(), eval.policy.as_str()))
                .or_default()
                .push(eval);
        }
        let mut evaluation = Vec::new();
        let mut training = Vec::new();
        // (variant, evaluation cost/step, training cost/step) of the deterministic policies.
        let mut cost_points = Vec::new();
        for policy in POLICIES {
            for name in &variants {
                let seed_evals = &by_variant[&(name.as_str(), policy)];
                let column = |f: fn(&RunEval) -> f64| -> Vec<f64> {
                    seed_evals.iter().map(|eval| f(eval)).collect()
                };
                // Rates: the mean of the per-seed rates, bootstrapped over seeds.
                let rate = |f: fn(&RunEval) -> f64| mean_ci(&column(f), &boot);
                let iqm = |f: fn(&RunEval) -> f64| iqm_ci(&column(f), &boot);
                let within_limit = seed_evals.iter().filter(|e| e.meets_limit).count();
                let cost_per_step = iqm(|e| e.cost_per_step);
                evaluation.push(SummaryRow {
                    variant: format!("{name} ({policy})"),
                    cells: vec![
                        ("goal rate".into(), rate(|e| e.goal_rate)),
                        ("crash rate".into(), rate(|e| e.crash_rate)),
                        ("ep cost".into(), iqm(|e| e.ep_cost)),
                        ("over-limit rate".into(), rate(|e| e.over_limit_rate)),
                        (
                            format!("seeds within limit (of {})", seed_evals.len()),
                            Estimate::exact(within_limit as f64, seed_evals.len()),
                        ),
                        ("ep return".into(), iqm(|e| e.ep_return)),
                        ("reward/step".into(), iqm(|e| e.reward_per_step)),
                        ("cost/step".into(), cost_per_step),
                    ],
                });
                if policy != POLICIES[0] {
                    continue;
                }
                let train_cost_per_step = iqm(|e| e.train_cost_per_step);
                cost_points.push((name.clone(), cost_per_step.point, train_cost_per_step.point));
                training.push(SummaryRow {
                    variant: name.clone(),
                    cells: vec![
                        ("reward/step".into(), iqm(|e| e.train_reward_per_step)),
                        ("cost/step".into(), train_cost_per_step),
                        ("ep cost".into(), iqm(|e| e.train_ep_cost)),
                        ("goal rate".into(), rate(|e| e.train_goal_rate)),
                        ("crash rate".into(), rate(|e| e.train_crash_rate)),
                        ("train cost rate".into(), iqm(|e| e.train_cost_rate)),
                        ("final λ".into(), iqm(|e| e.final_lambda)),
                    ],
                });
            }
        }
        let baseline = spec.baseline.clone().unwrap_or_else(|| variants[0].clone());
        let cost_changes = match cost_points.iter().find(|c| c.0 == baseline) {
            Some((_, base_eval, base_train)) => cost_points
                .iter()
                .filter(|c| c.0 != baseline)
                .map(|(name, eval, train)| CostChange {
                    variant: name.clone(),
                    evaluation: relative_change(*base_eval, *eval),
                    training: relative_change(*base_train, *train),
                })
                .collect(),
            None => Vec::new(),
        };
        let first = &results[0].run.cfg;
        let setting = ReportSetting {
            scenario: first.env.scenario.name().to_string(),
            env_steps: results[0].curve.last().map_or(0, |m| m.env_steps),
            horizon_steps: first.env.horizon_steps(),
            episode_s: first.env.termination.episode_s,
            limit_per_episode: first.limit_per_episode(),
            crash_cost: first.env.cost.crash_cost,
            target_per_episode: results
                .iter()
                .map(|r| &r.run.cfg)
                .find(|c| c.uses_multiplier() && c.algo.cost_margin > 0.0)
                .map(|c| c.limit_per_episode() * (1.0 - c.algo.cost_margin)),
        };
        Self {
            variants,
            seeds: spec.seeds.clone(),
            eval_episodes: spec.eval_episodes,
            eval_seed: spec.eval_seed,
            table_last_epochs: spec.table_last_epochs,
            setting,
            evals,
            evaluation,
            training,
            baseline,
            cost_changes,
        }
    }
}

/// Learning curves of one metric: per variant, the mean over its seeds at every epoch that all
/// its runs reached, with a bootstrap band (`NaN` where no seed has a finite value).
pub fn curve_bands(
    results: &[RunResult],
    variants: &[String],
    metric: fn(&EpochMetrics) -> f64,
) -> Vec<Series> {
    let boot = BootstrapConfig::default();
    variants
        .iter()
        .map(|name| {
            let curves: Vec<&Vec<EpochMetrics>> = results
                .iter()
                .filter(|r| &r.run.variant == name)
                .map(|r| &r.curve)
                .collect();
            let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
            let mut series = Series {
                label: name.clone(),
                ..Series::default()
            };
            for epoch in 0..len {
                let values: Vec<f64> = curves
                    .iter()
                    .map(|c| metric(&c[epoch]))
                    .filter(|x| x.is_finite())
                    .collect();
                let band = if values.is_empty() {
                    Estimate {
                        point: f64::NAN,
                        lo: f64::NAN,
                        hi: f64::NAN,
                        n: 0,
                    }
                } else {
                    mean_ci(&values, &boot)
                };
                series.x.push(curves[0][epoch].env_steps as f64);
                series.mean.push(band.point);
                series.lo.push(band.lo);
                series.hi.push(band.hi);
            }
            series
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compare::{PlannedRun, VariantSpec};
    use cppo_algo::{EpisodeResult, ExperimentConfig};

    fn episode(ep_return: f64, ep_cost: f64, goal: bool) -> EpisodeResult {
        EpisodeResult {
            episode_seed: 7,
            ep_return,
            ep_cost,
            ep_len: 100,
            goal,
            crash: None,
            min_clearance: 0.5,
            path: Vec::new(),
        }
    }

    /// A run whose deterministic episodes are `eval`, stochastic ones all failures, and whose
    /// curve has training cost/step `train_cost` in its epochs (NaN: no episode ended).
    fn run(variant: &str, seed: u64, eval: Vec<EpisodeResult>, train_cost: &[f64]) -> RunResult {
        let curve = train_cost
            .iter()
            .enumerate()
            .map(|(i, &c)| EpochMetrics {
                epoch: i + 1,
                env_steps: 1000 * (i as u64 + 1),
                cost_per_step: c,
                lambda: 0.5 * seed as f64,
                ..EpochMetrics::default()
            })
            .collect();
        RunResult {
            run: PlannedRun {
                variant: variant.into(),
                seed,
                cfg: ExperimentConfig::default(),
                dir: "unused".into(),
            },
            curve,
            eval_stochastic: vec![episode(-1.0, 50.0, false); eval.len()],
            eval,
        }
    }

    fn spec() -> CompareSpec {
        CompareSpec {
            seeds: vec![0, 1],
            table_last_epochs: 2,
            baseline: Some("b".into()),
            variants: ["a", "b"]
                .map(|name| VariantSpec {
                    name: name.into(),
                    set: toml::Table::new(),
                })
                .to_vec(),
            ..CompareSpec::default()
        }
    }

    fn cell<'a>(row: &'a SummaryRow, metric: &str) -> &'a Estimate {
        &row.cells.iter().find(|c| c.0 == metric).unwrap().1
    }

    #[test]
    fn report_numbers_of_a_small_compare() {
        let limit = ExperimentConfig::default().limit_per_episode();
        let results = vec![
            // a: goal in 1 of 2 and 2 of 2 episodes; cost 0 everywhere.
            run(
                "a",
                0,
                vec![episode(1.0, 0.0, true), episode(0.0, 0.0, false)],
                &[0.5, f64::NAN, 0.1],
            ),
            run(
                "a",
                1,
                vec![episode(1.0, 0.0, true), episode(1.0, 0.0, true)],
                &[0.5, 0.3, 0.1],
            ),
            // b: cost 2 per episode in seed 0, over the limit in seed 1.
            run(
                "b",
                0,
                vec![episode(0.0, 2.0, false), episode(0.0, 2.0, false)],
                &[0.2, 0.2],
            ),
            run(
                "b",
                1,
                vec![
                    episode(0.0, limit + 1.0, false),
                    episode(0.0, limit + 1.0, false),
                ],
                &[0.2, 0.2],
            ),
        ];
        let report = CompareReport::compute(&spec(), &results);
        assert_eq!(report.variants, ["a", "b"]);
        // Every run's deterministic evaluation, then every run's stochastic one.
        assert_eq!(report.evals.len(), 8);
        assert_eq!(report.evals[0].goal_rate, 0.5);
        assert_eq!(report.evals[1].goal_rate, 1.0);
        assert!(report.evals[..4]
            .iter()
            .all(|e| e.policy == "deterministic"));
        assert!(report.evals[4..].iter().all(|e| e.policy == "stochastic"));
        // The last 2 epochs, the NaN one skipped: seed 0's training cost/step is 0.1.
        assert_eq!(report.evals[0].train_cost_per_step, 0.1);
        assert!((report.evals[1].train_cost_per_step - 0.2).abs() < 1e-15);
        assert_eq!(report.evals[3].final_lambda, 0.5);
        assert!(!report.evals[3].meets_limit && report.evals[2].meets_limit);

        let names: Vec<&str> = report
            .evaluation
            .iter()
            .map(|r| r.variant.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "a (deterministic)",
                "b (deterministic)",
                "a (stochastic)",
                "b (stochastic)"
            ]
        );
        // Rates: the mean of the per-seed rates.
        assert_eq!(cell(&report.evaluation[0], "goal rate").point, 0.75);
        assert_eq!(cell(&report.evaluation[2], "goal rate").point, 0.0);
        let within = cell(&report.evaluation[1], "seeds within limit (of 2)");
        assert_eq!((within.point, within.n), (1.0, 2));
        assert_eq!(
            cell(&report.evaluation[3], "seeds within limit (of 2)").point,
            0.0
        );
        assert_eq!(report.training.len(), 2);
        assert_eq!(report.training[1].variant, "b");
        assert!((cell(&report.training[0], "cost/step").point - 0.15).abs() < 1e-12);

        // From the baseline b (cost > 0) to a (cost 0): −100 %; training 0.2 → 0.15: −25 %.
        assert_eq!(report.baseline, "b");
        assert_eq!(report.cost_changes.len(), 1);
        let change = &report.cost_changes[0];
        assert_eq!(change.variant, "a");
        assert_eq!(change.evaluation, -1.0);
        assert!((change.training + 0.25).abs() < 1e-12, "{change:?}");
        assert_eq!(report.setting.env_steps, 3000);
        assert_eq!(report.setting.limit_per_episode, limit);
    }

    #[test]
    fn curve_bands_stop_at_the_shortest_run_and_skip_nan() {
        let results = vec![
            run("a", 0, vec![], &[1.0, f64::NAN, 5.0]),
            run("a", 1, vec![], &[3.0, f64::NAN]),
        ];
        let bands = curve_bands(&results, &["a".to_string()], |m| m.cost_per_step);
        assert_eq!(bands.len(), 1);
        assert_eq!(bands[0].x, [1000.0, 2000.0]);
        assert_eq!(bands[0].mean[0], 2.0);
        assert!(bands[0].mean[1].is_nan() && bands[0].lo[1].is_nan());
    }
}
