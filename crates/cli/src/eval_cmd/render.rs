//! How `cppo eval` shows an evaluation: every flown position as CSV ([`trajectories_csv`])
//! and the lines it prints ([`summary_text`]).

use super::{EvalSummary, TRAJ_CSV_HEADER};
use crate::stats::percent_interval;
use cppo_algo::EpisodeResult;
use std::fmt::Write as _;

/// Every flown position as CSV ([`TRAJ_CSV_HEADER`]), numbers in shortest round-trip form.
pub fn trajectories_csv(results: &[EpisodeResult]) -> String {
    let mut out = String::with_capacity(64 * results.iter().map(|r| r.path.len()).sum::<usize>());
    out.push_str(TRAJ_CSV_HEADER);
    out.push('\n');
    for (episode, r) in results.iter().enumerate() {
        for (step, p) in r.path.iter().enumerate() {
            // Writing to a String cannot fail.
            let _ = writeln!(
                out,
                "{episode},{},{step},{},{},{}",
                r.episode_seed, p[0], p[1], p[2]
            );
        }
    }
    out
}

/// The lines `cppo eval` prints for one policy.
pub fn summary_text(s: &EvalSummary) -> String {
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
    let mut text = String::new();
    let _ = writeln!(
        text,
        "{} after {} env steps on {scenario}: {} episodes, {mode} actions, eval seed {}",
        s.algo, s.env_steps, s.episodes, s.seed
    );
    let _ = writeln!(
        text,
        "  goal {}, crash {}{causes}",
        percent_interval(s.goal_rate, s.goal_rate_lo, s.goal_rate_hi),
        percent_interval(s.crash_rate, s.crash_rate_lo, s.crash_rate_hi)
    );
    let _ = writeln!(
        text,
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
        text,
        "  return {:.2} ({:.4}/step)",
        s.ep_return, s.reward_per_step
    );
    let _ = writeln!(
        text,
        "  mean length {:.1} steps, min clearance {:.3} m (mean {:.3} m)",
        s.mean_ep_len, s.min_clearance, s.mean_min_clearance
    );
    text
}

#[cfg(test)]
mod tests {
    use super::*;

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
