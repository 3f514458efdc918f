//! The KL early stop of the PPO update: when to stop taking policy steps in an epoch.
//!
//! The approximate KL is the "k3" estimate `mean((r − 1) − ln r)` of KL(π_old ‖ π) on the
//! rollout's own actions ([`cppo_nets::approx_kl`]). Three places to check it
//! (`algo.kl_check`, threshold `algo.target_kl`, 0 = off):
//!
//! | `kl_check` | checked | on | stops when | the offending step |
//! | --- | --- | --- | --- | --- |
//! | `after_pass` (OmniSafe) | after each pass over the data | the whole batch | KL > target | the pass is kept |
//! | `before_step` (Stable-Baselines3; default) | before each minibatch step | that minibatch | KL > 1.5 × target | not applied |
//! | `minibatch` (cppo ≤ 0.1) | after each minibatch step | that minibatch, measured before the step | KL > target | applied |
//!
//! `minibatch` checks a noisy 64-sample estimate against the target itself, so a single
//! unlucky minibatch ends the update: on the flagship it stopped after a median of 24–29 of the
//! 640 planned steps. Whole-batch checks (`after_pass`) see the real drift of the policy.

use crate::hyperparams::KlCheck;

/// SB3's tolerance: `before_step` stops at `1.5 × target_kl`.
pub const SB3_KL_TOLERANCE: f64 = 1.5;

/// The stop rule of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KlStop {
    /// Where the KL is checked.
    pub check: KlCheck,
    /// Threshold, 0 = never stop.
    pub target_kl: f64,
}

impl KlStop {
    fn on(&self) -> bool {
        self.target_kl > 0.0
    }

    /// Given the minibatch KL measured (by the loss evaluation) before its step: whether to
    /// stop *without* applying that step.
    pub fn skip_step(&self, minibatch_kl: f64) -> bool {
        self.on()
            && self.check == KlCheck::BeforeStep
            && minibatch_kl > SB3_KL_TOLERANCE * self.target_kl
    }

    /// After the step of a minibatch whose KL (measured before the step) was `minibatch_kl`:
    /// whether to stop now (the step stays applied).
    pub fn stop_after_step(&self, minibatch_kl: f64) -> bool {
        self.on() && self.check == KlCheck::Minibatch && minibatch_kl > self.target_kl
    }

    /// Whether the whole-batch KL must be measured after each pass.
    pub fn checks_passes(&self) -> bool {
        self.on() && self.check == KlCheck::AfterPass
    }

    /// After a pass, with the whole batch's KL: whether to stop (the pass stays applied).
    pub fn stop_after_pass(&self, batch_kl: f64) -> bool {
        self.checks_passes() && batch_kl > self.target_kl
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rule_fires_only_where_it_checks() {
        let t = 0.02;
        let before = KlStop {
            check: KlCheck::BeforeStep,
            target_kl: t,
        };
        assert!(!before.skip_step(0.029) && before.skip_step(0.031));
        assert!(!before.stop_after_step(1.0) && !before.stop_after_pass(1.0));
        assert!(!before.checks_passes());

        let mb = KlStop {
            check: KlCheck::Minibatch,
            target_kl: t,
        };
        assert!(!mb.stop_after_step(0.02) && mb.stop_after_step(0.0201));
        assert!(!mb.skip_step(1.0) && !mb.stop_after_pass(1.0));

        let pass = KlStop {
            check: KlCheck::AfterPass,
            target_kl: t,
        };
        assert!(pass.checks_passes());
        assert!(!pass.stop_after_pass(0.02) && pass.stop_after_pass(0.021));
        assert!(!pass.skip_step(1.0) && !pass.stop_after_step(1.0));
    }

    #[test]
    fn zero_target_never_stops() {
        for check in [KlCheck::BeforeStep, KlCheck::Minibatch, KlCheck::AfterPass] {
            let s = KlStop {
                check,
                target_kl: 0.0,
            };
            assert!(!s.skip_step(1e9) && !s.stop_after_step(1e9) && !s.stop_after_pass(1e9));
            assert!(!s.checks_passes());
        }
    }
}
