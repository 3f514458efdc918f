//! How a compare report is shown: `curves.csv`, `evals.csv`, `summary.csv`, `summary.md` and
//! the plots, all rendered from a [`CompareReport`] (and the runs' curves).

use super::report::{curve_bands, CompareReport, RunEval};
use super::{CompareSpec, RunResult, POLICIES};
use crate::experiment::write_atomic;
use crate::plots::{panel_svg, tradeoff_svg, Panel, TradeoffPanel, TradeoffPoint};
use crate::stats::{markdown_table, summary_csv, Percent};
use anyhow::{anyhow, Result};
use cppo_algo::EpochMetrics;
use cppo_env::CrashCost;
use std::path::Path;

/// Writes curves.csv, evals.csv, summary.csv, summary.md and the plots.
pub fn write_report(
    spec: &CompareSpec,
    results: &[RunResult],
    out: &Path,
    run_note: &str,
) -> Result<()> {
    let report = CompareReport::compute(spec, results);
    write_atomic(&out.join("curves.csv"), &curves_csv(results)?)?;
    write_atomic(&out.join("evals.csv"), &evals_csv(&report.evals)?)?;
    // Same columns; the training table's metrics are prefixed.
    let summary = summary_csv(&[("", &report.evaluation), ("train ", &report.training)]);
    write_atomic(&out.join("summary.csv"), summary.as_bytes())?;
    write_atomic(
        &out.join("summary.md"),
        summary_markdown(&report, run_note).as_bytes(),
    )?;
    write_plots(&report, results, out)
}

/// Long-format learning curves: a run's variant and seed, then its epoch's metrics.
pub fn curves_csv(results: &[RunResult]) -> Result<Vec<u8>> {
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
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

/// One row per run and policy.
pub fn evals_csv(evals: &[RunEval]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for eval in evals {
        w.serialize(eval)?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

/// What a crash is charged, as the report's first paragraph says it.
fn crash_cost_text(crash_cost: CrashCost) -> String {
    match crash_cost {
        CrashCost::RemainingHorizon => {
            "a crash is charged the steps left in the horizon".to_string()
        }
        CrashCost::Fixed(c) => format!("a crash is charged {c}"),
        CrashCost::None => "a crash costs nothing extra".to_string(),
    }
}

/// A relative change in percent, signed: `+58.1 %`.
fn change_text(x: f64) -> String {
    if x.is_finite() {
        format!("{:+}", Percent(x))
    } else {
        "n/a (baseline is 0)".into()
    }
}

/// `summary.md`: the setting, the evaluation and training tables, the cost change from the
/// baseline and every run.
pub fn summary_markdown(report: &CompareReport, run_note: &str) -> String {
    let setting = &report.setting;
    let limit_ep = setting.limit_per_episode;
    let mut md = String::new();
    md.push_str(&format!(
        "# Compare: {} variants × {} seeds\n\n",
        report.variants.len(),
        report.seeds.len()
    ));
    md.push_str(&format!(
        "Scenario `{}`, {} env steps per run, horizon {} steps ({} s), cost limit {} per episode \
         ({:.4} per step; {}). Evaluation: {} episodes per run and policy on held-out \
         episode seeds (eval seed {}), deterministic (mean action) and stochastic (sampled \
         action) policies. Intervals: 95 % bootstrap over seeds (the seed is the unit): IQM for \
         returns and costs, mean of the per-seed rates for rates. Over-limit rate: fraction of \
         episodes whose cost exceeds the limit. {}\n\n",
        setting.scenario,
        setting.env_steps,
        setting.horizon_steps,
        setting.episode_s,
        limit_ep,
        limit_ep / setting.horizon_steps as f64,
        crash_cost_text(setting.crash_cost),
        report.eval_episodes,
        report.eval_seed,
        run_note
    ));
    md.push_str("## Evaluation of the final checkpoints\n\n");
    md.push_str(&markdown_table(&report.evaluation));
    md.push_str(&format!(
        "\n## Training metrics, mean of the last {} epochs (the report's Table 2)\n\n",
        report.table_last_epochs
    ));
    md.push_str(&markdown_table(&report.training));
    let baseline = &report.baseline;
    if report.variants.len() > 1 {
        md.push_str(&format!(
            "\n## Cost change from `{baseline}` ((other − {baseline}) / {baseline}; positive = more cost)\n\n\
             | variant | evaluation cost/step (deterministic) | training cost/step (last epochs) |\n| --- | --- | --- |\n"
        ));
        for change in &report.cost_changes {
            md.push_str(&format!(
                "| {} | {} | {} |\n",
                change.variant,
                change_text(change.evaluation),
                change_text(change.training)
            ));
        }
    }
    md.push_str("\n## Per run\n\n| variant | seed | policy | goal rate | crash rate | ep cost | over-limit rate | within limit | ep return | train cost rate | final λ | env steps | wall s |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    let mut per_run: Vec<&RunEval> = report.evals.iter().collect();
    // Runs in plan order, each run's two policies together.
    per_run.sort_by_key(|e| {
        let variant = report
            .variants
            .iter()
            .position(|n| *n == e.variant)
            .unwrap_or(usize::MAX);
        let seed = report
            .seeds
            .iter()
            .position(|&s| s == e.seed)
            .unwrap_or(usize::MAX);
        (variant, seed)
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
    md
}

/// pareto.svg (the deterministic policies' trade-off), curves.svg and curves_more.svg.
fn write_plots(report: &CompareReport, results: &[RunResult], out: &Path) -> Result<()> {
    let order = &report.variants;
    // Trade-off of the deterministic policies: goal rate and return against cost, per seed.
    let limit = report.evals.first().map_or(f64::NAN, |e| e.cost_limit);
    let points = |f: fn(&RunEval) -> f64| -> Vec<TradeoffPoint> {
        report
            .evals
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
        order,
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
    let metric = |f: fn(&EpochMetrics) -> f64| curve_bands(results, order, f);
    let limit_ep = report.setting.limit_per_episode;
    let target_ep = report.setting.target_per_episode;
    let target_line = |scale: f64| target_ep.map(|t| (t * scale, "CPPO target".to_string()));
    let per_step = 1.0 / report.setting.horizon_steps as f64;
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
