//! The policy's advantage: reward and cost advantages combined with the multiplier λ.
//!
//! | `algo.adv_combination` | advantage fed to the clipped surrogate |
//! | --- | --- |
//! | `normalized` (OmniSafe, SafePO, safety-starter-agents; default) | `(Â_R − λ·Ā_C) / (1 + λ)` |
//! | `report` (the report's code) | `standardise(A_R − λ·A_C)` from the raw advantages |
//! | `standardized` | `(Â_R − λ·Â_C) / (1 + λ)`, both standardised |
//!
//! `Â_R` is the standardised reward advantage (when `algo.norm_adv`), `Ā_C` the centred cost
//! advantage, `Â_C` the standardised cost advantage. `standardized` makes λ a weight in units
//! of each advantage's spread: with a crash charged the rest of the horizon, the centred cost
//! advantage is tens to hundreds of times the standardised reward advantage, so under
//! `normalized` any λ above a few hundredths lets the cost alone steer the policy. PPO
//! (`algo.kind = "ppo"`, and the baselines `ppo_early_terminated`, `saute`, `cup`) uses `Â_R`
//! alone, whatever λ. With λ = 0 every CPPO
//! combination is exactly PPO's advantage (same bits), which the tests check.

use crate::gae::{centre, standardise};
use crate::hyperparams::{AdvCombination, AlgoKind};

/// Combines the reward advantages `adv_r` and cost advantages `adv_c` (same length) into
/// `out`, as the table in the [module docs](self) says. `adv_r` and `adv_c` are standardised
/// or centred in place where the combination asks for it.
///
/// # Panics
/// If the lengths differ.
pub fn combine_advantages(
    kind: AlgoKind,
    combination: AdvCombination,
    lambda: f64,
    norm_adv: bool,
    adv_r: &mut [f32],
    adv_c: &mut [f32],
    out: &mut [f32],
) {
    assert!(
        adv_r.len() == out.len() && adv_c.len() == out.len(),
        "combine_advantages: lengths differ"
    );
    match (kind, combination) {
        // PPO and the baselines built on it: the reward advantage alone (CUP handles the cost
        // in its projection step, see crate::baselines).
        (AlgoKind::Ppo | AlgoKind::PpoEarlyTerminated | AlgoKind::Saute | AlgoKind::Cup, _) => {
            out.copy_from_slice(adv_r);
            if norm_adv {
                standardise(out);
            }
        }
        (AlgoKind::Cppo, comb @ (AdvCombination::Normalized | AdvCombination::Standardized)) => {
            if norm_adv {
                standardise(adv_r);
            }
            if comb == AdvCombination::Standardized {
                standardise(adv_c);
            } else {
                centre(adv_c);
            }
            let l = lambda as f32;
            for ((o, &r), &c) in out.iter_mut().zip(adv_r.iter()).zip(adv_c.iter()) {
                *o = (r - l * c) / (1.0 + l);
            }
        }
        (AlgoKind::Cppo, AdvCombination::StandardizedDifference) => {
            let l = lambda as f32;
            for ((o, &r), &c) in out.iter_mut().zip(adv_r.iter()).zip(adv_c.iter()) {
                *o = r - l * c;
            }
            if norm_adv {
                standardise(out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(kind: AlgoKind, comb: AdvCombination, lambda: f64, norm: bool) -> Vec<f32> {
        let mut r = vec![1.0, 3.0, -2.0, 6.0];
        let mut c = vec![0.0, 4.0, 0.0, 8.0];
        let mut out = vec![0.0; 4];
        combine_advantages(kind, comb, lambda, norm, &mut r, &mut c, &mut out);
        out
    }

    fn standardised(x: &[f64]) -> Vec<f64> {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        // Unbiased (n − 1), as torch.std.
        let sd = (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt();
        x.iter().map(|v| (v - m) / (sd + 1e-8)).collect()
    }

    fn close(a: &[f32], b: &[f64]) {
        for (x, y) in a.iter().zip(b) {
            assert!((f64::from(*x) - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn ppo_ignores_lambda_and_cost() {
        let want = standardised(&[1.0, 3.0, -2.0, 6.0]);
        for comb in [
            AdvCombination::Normalized,
            AdvCombination::StandardizedDifference,
            AdvCombination::Standardized,
        ] {
            close(&run(AlgoKind::Ppo, comb, 5.0, true), &want);
        }
        assert_eq!(
            run(AlgoKind::Ppo, AdvCombination::Normalized, 5.0, false),
            [1.0, 3.0, -2.0, 6.0]
        );
    }

    #[test]
    fn zero_lambda_is_ppo_bit_for_bit() {
        for comb in [
            AdvCombination::Normalized,
            AdvCombination::StandardizedDifference,
            AdvCombination::Standardized,
        ] {
            for norm in [true, false] {
                assert_eq!(
                    run(AlgoKind::Cppo, comb, 0.0, norm),
                    run(AlgoKind::Ppo, comb, 0.0, norm),
                    "{comb:?} norm {norm}"
                );
            }
        }
    }

    #[test]
    fn normalized_combination_by_hand() {
        // Â_R standardised, Ā_C = c − mean(c) = c − 3 = [−3, 1, −3, 5], λ = 1.
        let r = standardised(&[1.0, 3.0, -2.0, 6.0]);
        let c = [-3.0, 1.0, -3.0, 5.0];
        let want: Vec<f64> = r.iter().zip(c).map(|(r, c)| (r - c) / 2.0).collect();
        close(
            &run(AlgoKind::Cppo, AdvCombination::Normalized, 1.0, true),
            &want,
        );
        // Without norm_adv the reward advantage is used raw, the cost still centred.
        let raw = [1.0, 3.0, -2.0, 6.0];
        let want: Vec<f64> = raw
            .iter()
            .zip(c)
            .map(|(r, c)| (r - 2.0 * c) / 3.0)
            .collect();
        close(
            &run(AlgoKind::Cppo, AdvCombination::Normalized, 2.0, false),
            &want,
        );
    }

    #[test]
    fn standardized_combination_by_hand() {
        // Both standardised; λ = 3: (Â_R − 3·Â_C) / 4. Scaling the costs by 100 (a crash
        // charge in place of an indicator) changes nothing.
        let r = standardised(&[1.0, 3.0, -2.0, 6.0]);
        let c = standardised(&[0.0, 4.0, 0.0, 8.0]);
        let want: Vec<f64> = r.iter().zip(&c).map(|(r, c)| (r - 3.0 * c) / 4.0).collect();
        close(
            &run(AlgoKind::Cppo, AdvCombination::Standardized, 3.0, true),
            &want,
        );
        let mut r = vec![1.0, 3.0, -2.0, 6.0];
        let mut c = vec![0.0, 400.0, 0.0, 800.0];
        let mut out = vec![0.0; 4];
        combine_advantages(
            AlgoKind::Cppo,
            AdvCombination::Standardized,
            3.0,
            true,
            &mut r,
            &mut c,
            &mut out,
        );
        close(&out, &want);
    }

    #[test]
    fn report_combination_by_hand() {
        // Raw A_R − λ·A_C with λ = 0.5, then standardised.
        let raw: Vec<f64> = [1.0, 3.0, -2.0, 6.0]
            .iter()
            .zip([0.0, 4.0, 0.0, 8.0])
            .map(|(r, c)| r - 0.5 * c)
            .collect();
        close(
            &run(
                AlgoKind::Cppo,
                AdvCombination::StandardizedDifference,
                0.5,
                true,
            ),
            &standardised(&raw),
        );
        close(
            &run(
                AlgoKind::Cppo,
                AdvCombination::StandardizedDifference,
                0.5,
                false,
            ),
            &raw,
        );
    }

    #[test]
    fn large_lambda_follows_the_cost() {
        // λ → ∞: the normalised combination tends to −Ā_C.
        let out = run(AlgoKind::Cppo, AdvCombination::Normalized, 1e6, true);
        close(&out, &[3.0, -1.0, 3.0, -5.0]);
    }
}
