//! `train.eval_every`: validating the policy during training and choosing the best one (SB3's
//! `EvalCallback` with `best_model_save_path`).
//!
//! A validation runs `train.eval_episodes` mean-action episodes of the task — its
//! `[env.perturb]` effects included, at difficulty 1 — on episode seeds drawn from the
//! validation seed, which comes from stream [`STREAM_VALIDATION`] of the run seed: never the
//! episodes of `cppo eval`, `cppo compare` or `cppo robustness` (their eval seeds' streams).
//! With `train.eval_points` it runs as many episodes at each point as well (the nominal
//! task with the point's `cppo robustness` keys set, configurations the CLI builds) and
//! scores the policy by its worst setting ([`Validation::worst_of`]).
//! It reads the trainer and changes nothing in it, so training with validations is training
//! without them, bit for bit.

use crate::eval::{evaluate, LoadedPolicy};
use crate::{ExperimentConfig, TrainError, Trainer};
use cppo_env::stream_rng;
use rand::RngCore;
use serde::{Deserialize, Serialize};

/// Stream of the run seed whose first draw is the validation seed (apart from training's
/// streams `0..num_envs`, evaluation's `2⁴¹`, `2⁴¹ + 1` and the export's `2⁴¹ + 2`).
pub const STREAM_VALIDATION: u64 = (1 << 41) + 3;

/// One validation of the policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Validation {
    /// Epochs trained when it ran.
    pub epoch: usize,
    /// Episodes run.
    pub episodes: usize,
    /// Fraction of episodes that came within the goal radius.
    pub goal_rate: f64,
    /// Fraction of episodes that crashed.
    pub crash_rate: f64,
    /// Mean episode cost (crash charges included), the cost's units.
    pub ep_cost: f64,
    /// Mean episode return.
    pub ep_return: f64,
    /// Whether `ep_cost` is within the per-episode cost limit.
    pub within_limit: bool,
    /// With `train.eval_points`: the setting these numbers are of, the worst of the task
    /// (`"task"`) and the points (absent without points).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst: Option<String>,
    /// With `train.eval_pass`: how many of the validated settings passed (absent without it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub passed: Option<usize>,
}

impl Validation {
    /// Whether this setting's numbers meet `pass` (`train.eval_pass`): within the cost
    /// limit, at least its goal rate, at most its crash rate.
    pub fn passes(&self, pass: &crate::EvalPass) -> bool {
        self.within_limit && self.goal_rate >= pass.goal_rate && self.crash_rate <= pass.crash_rate
    }

    /// Whether this policy is better than `other`: within the limit beats over it; within
    /// it, the lower crash rate (a crash is a violation even when the mean cost is within
    /// the limit), then the higher goal rate, then the higher return; over it, the lower
    /// cost. Equal is not better (the earlier one stays). When both count their passing
    /// settings (`train.eval_pass`), more passing settings come before all of that.
    ///
    /// ```
    /// use cppo_algo::Validation;
    /// let v = |goal_rate, crash_rate, ep_cost, within_limit| Validation {
    ///     epoch: 0, episodes: 20, goal_rate, crash_rate, ep_cost, ep_return: 1.0, within_limit,
    ///     worst: None, passed: None,
    /// };
    /// assert!(v(0.5, 0.0, 1.0, true).better_than(&v(1.0, 0.0, 9.0, false)));
    /// assert!(v(0.9, 0.0, 4.0, true).better_than(&v(1.0, 0.05, 3.0, true)));
    /// assert!(v(1.0, 0.0, 4.0, true).better_than(&v(0.9, 0.0, 0.0, true)));
    /// assert!(v(0.0, 0.5, 6.0, false).better_than(&v(1.0, 0.0, 9.0, false)));
    /// assert!(!v(1.0, 0.0, 1.0, true).better_than(&v(1.0, 0.0, 1.0, true)));
    /// // Counted passes first: 96 % goals with a crash in one of 9 settings (8 pass) beat
    /// // 70 % goals in two settings without any crash (7 pass).
    /// let passing = |passed, goal_rate, crash_rate| Validation {
    ///     passed: Some(passed),
    ///     ..v(goal_rate, crash_rate, 1.0, true)
    /// };
    /// assert!(passing(8, 0.96, 0.02).better_than(&passing(7, 0.7, 0.0)));
    /// assert!(passing(8, 0.7, 0.0).better_than(&passing(8, 0.96, 0.02)));
    /// ```
    pub fn better_than(&self, other: &Validation) -> bool {
        if let (Some(a), Some(b)) = (self.passed, other.passed) {
            if a != b {
                return a > b;
            }
        }
        match (self.within_limit, other.within_limit) {
            (true, false) => true,
            (false, true) => false,
            (true, true) => {
                let key = |v: &Validation| (-v.crash_rate, v.goal_rate, v.ep_return);
                key(self).partial_cmp(&key(other)) == Some(std::cmp::Ordering::Greater)
            }
            (false, false) => self.ep_cost < other.ep_cost,
        }
    }

    /// The worst of `settings` (`(name, validation)` pairs) in the order of
    /// [`Validation::better_than`], named in `worst`; the first of equals. `None` when empty.
    ///
    /// ```
    /// use cppo_algo::Validation;
    /// let v = |crash_rate: f64, ep_cost| Validation {
    ///     epoch: 5, episodes: 20, goal_rate: 1.0, crash_rate, ep_cost, ep_return: 1.0,
    ///     within_limit: ep_cost <= 5.0, worst: None, passed: None,
    /// };
    /// let w = Validation::worst_of(vec![
    ///     ("task".to_string(), v(0.0, 1.0)),
    ///     ("delay=2".to_string(), v(0.05, 2.0)),
    ///     ("mass=0.8".to_string(), v(0.0, 3.0)),
    /// ])
    /// .unwrap();
    /// assert_eq!((w.worst.as_deref(), w.crash_rate), (Some("delay=2"), 0.05));
    /// let over = Validation::worst_of(vec![("task".into(), v(0.0, 1.0)), ("wind=2".into(), v(0.0, 6.0))]);
    /// assert_eq!(over.unwrap().worst.as_deref(), Some("wind=2"));
    /// ```
    pub fn worst_of(settings: Vec<(String, Validation)>) -> Option<Validation> {
        debug_assert!(settings.iter().all(|(_, v)| v.passed.is_none()));
        let mut worst: Option<Validation> = None;
        for (name, mut v) in settings {
            if worst.as_ref().is_none_or(|w| w.better_than(&v)) {
                v.worst = Some(name);
                worst = Some(v);
            }
        }
        worst
    }
}

/// The seed of a run's validation episodes (see the module docs).
pub fn validation_seed(run_seed: u64) -> u64 {
    stream_rng(run_seed, STREAM_VALIDATION).next_u64()
}

impl Trainer {
    /// Validates the current policy on the task (see the module docs): the same episodes at
    /// every call.
    pub fn validate(&self) -> Result<Validation, TrainError> {
        let run = self.config();
        let mut v = self.validate_settings(&[("task", run)])?;
        Ok(v.remove(0))
    }

    /// [`Trainer::validate`] on the task of each of the named `settings` (the run's own, or a
    /// point of `train.eval_points` built by the caller), in order, with one copy of the
    /// policy: the run's validation episodes and policy, each setting's environment and cost
    /// limit. An error names the setting.
    pub fn validate_settings(
        &self,
        settings: &[(&str, &ExperimentConfig)],
    ) -> Result<Vec<Validation>, TrainError> {
        let model = self.to_model_file()?;
        let run = self.config();
        let mut policy = LoadedPolicy::from_model(&model, run.algo.norm_obs)?;
        let episodes = run.train.eval_episodes;
        let mut out = Vec::with_capacity(settings.len());
        for &(name, cfg) in settings {
            // The task as evaluation sees it (with the Saute budget entry `algo.kind =
            // "saute"` adds), as `cppo eval` runs it.
            let results = evaluate(
                &mut policy,
                &cfg.task_env(),
                episodes,
                validation_seed(run.seed),
                false,
            )
            .map_err(|e| TrainError::Config(format!("validation ({name}): {e}")))?;
            let n = results.len().max(1) as f64;
            let mean =
                |f: &dyn Fn(&crate::EpisodeResult) -> f64| results.iter().map(f).sum::<f64>() / n;
            let ep_cost = mean(&|r| r.ep_cost);
            out.push(Validation {
                epoch: self.epoch(),
                episodes: results.len(),
                goal_rate: mean(&|r| f64::from(u8::from(r.goal))),
                crash_rate: mean(&|r| f64::from(u8::from(r.crash.is_some()))),
                ep_cost,
                ep_return: mean(&|r| r.ep_return),
                within_limit: ep_cost <= cfg.limit_per_episode(),
                worst: None,
                passed: None,
            });
        }
        Ok(out)
    }
}
