//! Integration tests of `cppo-algo`.

mod gae_and_lagrange {
    use cppo_algo::gae::{centre, compute_gae, mean_std, standardise, GaeInputs};
    use cppo_algo::lagrange::{
        CostLimit, CostPer, ErrorScale, LagrangeConfig, LagrangeError, Multiplier, UpdateRule,
    };
    use cppo_env::InvalidSetting;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn assert_slice_close(got: &[f32], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len());
        for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                close(f64::from(g), w, 1e-6),
                "{what}[{k}]: got {g}, want {w}"
            );
        }
    }

    /// T = 3, N = 2. Env 0 terminates at t = 1 and is cut off at t = 2 (bootstrap from
    /// last_values[0]); env 1 is truncated at t = 0 (bootstrap from bootstrap_values) and cut off
    /// at t = 2 (last_values[1]).
    #[test]
    fn gae_hand_computed_termination_truncation_cutoff() {
        let (g, l) = (0.9_f64, 0.8_f64);
        // index t*2 + n:           t0e0  t0e1  t1e0  t1e1  t2e0  t2e1
        let rewards = [1.0, 0.5, 2.0, 1.0, 3.0, -1.0];
        let values = [0.5, 0.2, 1.0, 0.4, 1.5, 0.6];
        let terminated = [false, false, true, false, false, false];
        let truncated = [false, true, false, false, false, false];
        // Only index 1 (t0e1, truncated) may be read; the rest is poison.
        let bootstrap_values = [f32::NAN, 3.0, f32::NAN, 1e9, f32::NAN, f32::NAN];
        let last_values = [2.0, 1.0];
        let p = GaeInputs {
            n_envs: 2,
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            truncated: &truncated,
            bootstrap_values: &bootstrap_values,
            last_values: &last_values,
        };
        let mut adv = [0.0_f32; 6];
        let mut ret = [0.0_f32; 6];
        compute_gae(&p, g as f32, l as f32, &mut adv, &mut ret);

        // Env 0.
        let a0_2 = 3.0 + g * 2.0 - 1.5; // cut-off: bootstrap last_values[0] = 2  → 3.3
        let a0_1 = 2.0 + 0.0 - 1.0; // terminated: no bootstrap, chain cut         → 1.0
        let a0_0 = (1.0 + g * 1.0 - 0.5) + g * l * a0_1; // δ = 1.4, + 0.72·1      → 2.12
                                                         // Env 1.
        let a1_2 = -1.0 + g * 1.0 - 0.6; // cut-off: last_values[1] = 1            → −0.7
        let a1_1 = (1.0 + g * 0.6 - 0.4) + g * l * a1_2; // δ = 1.14, − 0.504      → 0.636
        let a1_0 = 0.5 + g * 3.0 - 0.2; // truncated: γ·bootstrap 3, chain cut     → 3.0
        assert!(close(a0_0, 2.12, 1e-12) && close(a1_1, 0.636, 1e-12));
        assert!(close(a1_0, 3.0, 1e-12) && close(a0_2, 3.3, 1e-12));

        let want_adv = [a0_0, a1_0, a0_1, a1_1, a0_2, a1_2];
        assert_slice_close(&adv, &want_adv, "adv");
        let want_ret: Vec<f64> = want_adv
            .iter()
            .zip(values)
            .map(|(a, v)| a + f64::from(v))
            .collect();
        assert_slice_close(&ret, &want_ret, "ret");
    }

    /// With λ = 1 the returns are the discounted reward-to-go plus the discounted bootstrap.
    #[test]
    fn gae_lambda_one_is_monte_carlo() {
        let g = 0.5_f64;
        let rewards = [1.0, 2.0, 4.0];
        let values = [10.0, -3.0, 7.0];
        let p = GaeInputs {
            n_envs: 1,
            rewards: &rewards,
            values: &values,
            terminated: &[false; 3],
            truncated: &[false; 3],
            bootstrap_values: &[0.0; 3],
            last_values: &[8.0],
        };
        let (mut adv, mut ret) = ([0.0_f32; 3], [0.0_f32; 3]);
        compute_gae(&p, g as f32, 1.0, &mut adv, &mut ret);
        let want = [
            1.0 + g * 2.0 + g * g * 4.0 + g * g * g * 8.0,
            2.0 + g * 4.0 + g * g * 8.0,
            4.0 + g * 8.0,
        ];
        assert_slice_close(&ret, &want, "ret");
    }

    /// A step both terminated and truncated counts as terminated (no bootstrap).
    #[test]
    fn gae_terminated_wins_over_truncated() {
        let p = GaeInputs {
            n_envs: 1,
            rewards: &[1.0],
            values: &[0.25],
            terminated: &[true],
            truncated: &[true],
            bootstrap_values: &[100.0],
            last_values: &[100.0],
        };
        let (mut adv, mut ret) = ([0.0_f32], [0.0_f32]);
        compute_gae(&p, 0.99, 0.95, &mut adv, &mut ret);
        assert_eq!((adv[0], ret[0]), (0.75, 1.0));
    }

    #[test]
    #[should_panic(expected = "last_values length")]
    fn gae_rejects_bad_lengths() {
        let p = GaeInputs {
            n_envs: 2,
            rewards: &[0.0; 4],
            values: &[0.0; 4],
            terminated: &[false; 4],
            truncated: &[false; 4],
            bootstrap_values: &[0.0; 4],
            last_values: &[0.0],
        };
        let (mut adv, mut ret) = ([0.0_f32; 4], [0.0_f32; 4]);
        compute_gae(&p, 0.99, 0.95, &mut adv, &mut ret);
    }

    #[test]
    fn standardise_and_centre() {
        let mut x = [1.0_f32, 2.0, 3.0, 6.0];
        // mean 3, unbiased variance (4 + 1 + 0 + 9)/3 = 14/3.
        let (m, s) = standardise(&mut x);
        assert!(close(m, 3.0, 1e-12) && close(s, (14.0_f64 / 3.0).sqrt(), 1e-12));
        let (m2, s2) = mean_std(&x);
        assert!(close(m2, 0.0, 1e-6) && close(s2, 1.0, 1e-6));
        let sd = (14.0_f64 / 3.0).sqrt();
        assert_slice_close(&x, &[-2.0 / sd, -1.0 / sd, 0.0, 3.0 / sd], "std");

        let mut c = [1.0_f32, 2.0, 6.0];
        assert!(close(centre(&mut c), 3.0, 1e-12));
        assert_eq!(c, [-2.0, -1.0, 3.0]);

        let mut constant = [5.0_f32; 3];
        standardise(&mut constant);
        assert_eq!(constant, [0.0; 3]);
        let mut empty: [f32; 0] = [];
        assert_eq!(standardise(&mut empty), (0.0, 0.0));
    }

    fn cfg(rule: UpdateRule) -> LagrangeConfig {
        LagrangeConfig {
            rule,
            lambda_init: 0.5,
            ..LagrangeConfig::default()
        }
    }

    const RULES: [UpdateRule; 3] = [UpdateRule::Gd, UpdateRule::Adam, UpdateRule::Pid];

    #[test]
    fn every_rule_rises_while_cost_exceeds_limit() {
        for rule in RULES {
            let mut m = Multiplier::new(cfg(rule));
            let mut prev = m.lambda();
            for epoch in 0..50 {
                let lam = m.update(2.0, 1.0);
                assert!(lam > prev, "{rule:?} epoch {epoch}: {lam} <= {prev}");
                prev = lam;
            }
        }
    }

    #[test]
    fn warmup_holds_lambda_then_the_rule_starts_from_a_clean_state() {
        for rule in RULES {
            let mut warm = cfg(rule);
            warm.warmup_epochs = 3;
            let mut m = Multiplier::new(warm);
            let init = m.lambda();
            for _ in 0..3 {
                // A crash-heavy start: J far above the limit.
                assert_eq!(m.update(50.0, 1.0), init, "{rule:?}");
            }
            assert_eq!(m.updates(), 3);
            // After the warm-up the rule runs as if it started now.
            let mut fresh = Multiplier::new(cfg(rule));
            for j in [2.0, 0.5, 3.0] {
                assert_eq!(m.update(j, 1.0), fresh.update(j, 1.0), "{rule:?}");
            }
        }
    }

    #[test]
    fn every_rule_falls_to_zero_and_stays_nonnegative_while_cost_below_limit() {
        for rule in RULES {
            let mut m = Multiplier::new(cfg(rule));
            for epoch in 0..400 {
                let lam = m.update(0.5, 1.0);
                assert!(lam >= 0.0, "{rule:?} epoch {epoch}: {lam}");
            }
            assert_eq!(m.lambda(), 0.0, "{rule:?}");
            for _ in 0..20 {
                assert_eq!(m.update(0.5, 1.0), 0.0, "{rule:?}");
            }
        }
        // gd: exactly lr·e per epoch until the floor: 0.5 − 0.02·0.5·k.
        let mut gd = Multiplier::new(cfg(UpdateRule::Gd));
        assert!(close(gd.update(0.5, 1.0), 0.49, 1e-15));
        assert!(close(gd.update(0.5, 1.0), 0.48, 1e-15));
    }

    #[test]
    fn fixed_rule_never_moves() {
        let mut m = Multiplier::new(cfg(UpdateRule::Fixed));
        for j in [0.0, 100.0, 3.0] {
            assert_eq!(m.update(j, 1.0), 0.5);
        }
    }

    /// Hand-computed PID sequence: Kp 1, Ki 0.5, Kd 2, α_p = α_d = 0.5, delay 2, λ₀ 0.25, d 10,
    /// costs 14, 18, 12, 6 (all values dyadic, so exact in binary).
    #[test]
    fn pid_matches_hand_computed_sequence() {
        let c = LagrangeConfig {
            rule: UpdateRule::Pid,
            lambda_init: 0.25,
            kp: 1.0,
            ki: 0.5,
            kd: 2.0,
            ema_alpha_p: 0.5,
            ema_alpha_d: 0.5,
            d_delay: 2,
            ..LagrangeConfig::default()
        };
        let mut m = Multiplier::new(c.clone());
        assert_eq!(m.lambda(), 0.25);
        assert_eq!(m.terms().integral, 0.25);
        // (J, P, I, D, λ), computed by hand; history of Jd = [Jd0 = 0, Jd1, ...].
        // 1: e=4:  I=0.25+2=2.25  P=0+2=2       Jd1=7      D=7−Jd0=7        λ=2+2.25+14=18.25
        // 2: e=8:  I=2.25+4=6.25  P=1+4=5       Jd2=12.5   D=12.5−Jd0=12.5  λ=5+6.25+25=36.25
        // 3: e=2:  I=6.25+1=7.25  P=2.5+1=3.5   Jd3=12.25  D=12.25−Jd1=5.25 λ=3.5+7.25+10.5=21.25
        // 4: e=−4: I=7.25−2=5.25  P=1.75−2=−.25 Jd4=9.125  D=max(0,9.125−Jd2)=0 λ=−0.25+5.25=5
        let want = [
            (14.0, 2.0, 2.25, 7.0, 18.25),
            (18.0, 5.0, 6.25, 12.5, 36.25),
            (12.0, 3.5, 7.25, 5.25, 21.25),
            (6.0, -0.25, 5.25, 0.0, 5.0),
        ];
        for (k, &(j, p, i, d, lam)) in want.iter().enumerate() {
            let got = m.update(j, 10.0);
            let t = m.terms();
            assert!(close(got, lam, 1e-12), "epoch {}: λ {got} vs {lam}", k + 1);
            assert!(
                close(t.proportional, 1.0 * p, 1e-12),
                "epoch {}: p {}",
                k + 1,
                t.proportional
            );
            assert!(
                close(t.integral, i, 1e-12),
                "epoch {}: i {}",
                k + 1,
                t.integral
            );
            assert!(
                close(t.derivative, 2.0 * d, 1e-12),
                "epoch {}: d {}",
                k + 1,
                t.derivative
            );
        }
        // The same run bounded at 20: epochs 1–2 clamp, the terms do not.
        let mut b = Multiplier::new(LagrangeConfig {
            lambda_max: Some(20.0),
            ..c
        });
        assert_eq!(b.update(14.0, 10.0), 18.25);
        assert_eq!(b.update(18.0, 10.0), 20.0);
        assert!(close(b.terms().integral, 6.25, 1e-12));
        assert_eq!(b.update(12.0, 10.0), 20.0);
        assert_eq!(b.update(6.0, 10.0), 5.0);
    }

    #[test]
    fn lambda_max_bounds_every_rule() {
        for rule in RULES {
            let mut m = Multiplier::new(LagrangeConfig {
                lambda_max: Some(1.0),
                ..cfg(rule)
            });
            for _ in 0..500 {
                assert!(m.update(1000.0, 1.0) <= 1.0);
            }
            assert_eq!(m.lambda(), 1.0, "{rule:?}");
        }
        // PID default bound 100, gd/adam unbounded by default.
        let pid = LagrangeConfig::omnisafe_cppo_pid();
        assert_eq!(pid.effective_lambda_max(), 100.0);
        let mut m = Multiplier::new(pid);
        m.update(1e6, 25.0);
        assert_eq!(m.lambda(), 100.0);
        assert_eq!(cfg(UpdateRule::Gd).effective_lambda_max(), f64::INFINITY);
        assert_eq!(cfg(UpdateRule::Adam).effective_lambda_max(), f64::INFINITY);
        let mut gd = Multiplier::new(cfg(UpdateRule::Gd));
        assert!(close(gd.update(1e6 + 1.0, 1.0), 0.5 + 0.02 * 1e6, 1e-6));
    }

    #[test]
    fn relative_error_scale() {
        let mut m = Multiplier::new(LagrangeConfig {
            error_scale: ErrorScale::Relative,
            lr: Some(0.1),
            ..cfg(UpdateRule::Gd)
        });
        // e = (50 − 25)/25 = 1.
        assert!(close(m.update(50.0, 25.0), 0.6, 1e-15));
        assert_eq!(m.last_error(), 1.0);
        // Per-step units give the same step: (0.1 − 0.05)/0.05 = 1.
        assert!(close(m.update(0.1, 0.05), 0.7, 1e-12));
        assert_eq!(
            m.try_update(1.0, 0.0),
            Err(LagrangeError::RelativeNeedsPositiveLimit(0.0))
        );
        assert!(close(m.lambda(), 0.7, 1e-12), "state unchanged by an error");
        assert_eq!(
            m.try_update(f64::NAN, 1.0).unwrap_err().to_string(),
            "lagrange update: the cost J must be finite, got NaN"
        );
    }

    #[test]
    fn error_clip_bounds_the_error_and_the_pid_cost() {
        // J = 41·d: relative error 40, clipped to 1.
        let mut gd = Multiplier::new(LagrangeConfig {
            error_scale: ErrorScale::Relative,
            error_clip: Some(1.0),
            lr: Some(0.1),
            lambda_init: 0.0,
            ..cfg(UpdateRule::Gd)
        });
        assert!(close(gd.update(205.0, 5.0), 0.1, 1e-15));
        assert_eq!(gd.last_error(), 1.0);
        // Below the limit the clip is symmetric: J = 0 gives e = −1 anyway.
        assert!(close(gd.update(0.0, 5.0), 0.0, 1e-15));
        assert_eq!(gd.last_error(), -1.0);
        // PID: the integral rises by Ki·1, the derivative sees J/d = 2, not 41.
        let pid_cfg = LagrangeConfig {
            error_scale: ErrorScale::Relative,
            error_clip: Some(1.0),
            lambda_init: 0.0,
            ..LagrangeConfig::omnisafe_cppo_pid()
        };
        let mut pid = Multiplier::new(pid_cfg.clone());
        pid.update(205.0, 5.0);
        let t = pid.terms();
        assert!(close(t.integral, 0.01, 1e-15), "{t:?}");
        assert!(close(t.proportional, 0.1 * 0.05, 1e-15), "{t:?}");
        assert!(close(t.derivative, 0.01 * 0.05 * 2.0, 1e-15), "{t:?}");
        // Unclipped, the same epoch winds the integral up 40 times as far.
        let mut raw = Multiplier::new(LagrangeConfig {
            error_clip: None,
            ..pid_cfg
        });
        raw.update(205.0, 5.0);
        assert!(close(raw.terms().integral, 0.4, 1e-12));
        let bad = LagrangeConfig {
            error_clip: Some(0.0),
            ..LagrangeConfig::default()
        };
        let e = bad.validate().unwrap_err();
        assert_eq!(
            e,
            LagrangeError::Invalid(InvalidSetting {
                key: "algo.lagrange.error_clip".into(),
                value: "0".into(),
                expected: "> 0 and finite (omit it for no bound)".into(),
            })
        );
        assert_eq!(e.key(), Some("algo.lagrange.error_clip"));
        assert_eq!(
            e.to_string(),
            "algo.lagrange.error_clip: got 0, expected > 0 and finite (omit it for no bound)"
        );
    }

    #[test]
    fn cost_limit_units() {
        let s = CostLimit::per_step_limit(0.05);
        assert!(close(s.per_episode(240), 12.0, 1e-12));
        assert_eq!(s.per_step(240), 0.05);
        let e = CostLimit::per_episode_limit(25.0);
        assert_eq!(e.per_step(1000), 0.025);
        assert_eq!(e.per_episode(1000), 25.0);
        assert_eq!(e.in_units(CostPer::Step, 1000), 0.025);
        // Round trip step → episode → step.
        let back = CostLimit::per_episode_limit(s.per_episode(240)).per_step(240);
        assert!(close(back, 0.05, 1e-15));
        let parsed: CostLimit = serde_json::from_str(r#"{"value": 0.05, "per": "step"}"#).unwrap();
        assert_eq!(parsed, s);
        // `value` is required: a partial table is an error naming the missing field.
        for partial in ["{}", r#"{"per": "step"}"#] {
            let e = serde_json::from_str::<CostLimit>(partial)
                .unwrap_err()
                .to_string();
            assert!(e.contains("missing field `value`"), "{partial}: {e}");
        }
        let ep: CostLimit = serde_json::from_str(r#"{"value": 5}"#).unwrap();
        assert_eq!(ep, CostLimit::per_episode_limit(5.0));
        assert!(serde_json::from_str::<CostLimit>(r#"{"value": 1, "unit": "step"}"#).is_err());
        assert_eq!(
            CostLimit::per_step_limit(-1.0)
                .validate("algo.cost_limit")
                .unwrap_err()
                .to_string(),
            "algo.cost_limit.value: got -1, expected >= 0 and finite"
        );
    }

    #[test]
    fn config_defaults_validation_and_unknown_keys() {
        let d = LagrangeConfig::default();
        assert_eq!(serde_json::from_str::<LagrangeConfig>("{}").unwrap(), d);
        assert_eq!(d.rule, UpdateRule::Adam);
        assert_eq!(d.effective_lr(), 0.035);
        assert_eq!(cfg(UpdateRule::Gd).effective_lr(), 0.02);
        d.validate().unwrap();
        LagrangeConfig::report().validate().unwrap();
        LagrangeConfig::omnisafe_cppo_pid().validate().unwrap();
        let parsed: LagrangeConfig =
            serde_json::from_str(r#"{"rule": "pid", "kp": 0.5, "d_delay": 3}"#).unwrap();
        assert_eq!(
            (parsed.rule, parsed.kp, parsed.d_delay),
            (UpdateRule::Pid, 0.5, 3)
        );
        assert!(serde_json::from_str::<LagrangeConfig>(r#"{"learning_rate": 0.1}"#).is_err());

        let err = |c: LagrangeConfig| c.validate().unwrap_err();
        let e = err(LagrangeConfig {
            lr: Some(-1.0),
            ..d.clone()
        });
        assert_eq!(
            e.to_string(),
            "algo.lagrange.lr: got -1, expected > 0 and finite"
        );
        assert_eq!(e.key(), Some("algo.lagrange.lr"));
        let cases = [
            (
                LagrangeConfig {
                    lambda_init: f64::NAN,
                    ..d.clone()
                },
                "algo.lagrange.lambda_init",
            ),
            (
                LagrangeConfig {
                    lambda_max: Some(-0.5),
                    ..d.clone()
                },
                "algo.lagrange.lambda_max",
            ),
            (
                LagrangeConfig {
                    lambda_max: Some(f64::INFINITY),
                    ..d.clone()
                },
                "algo.lagrange.lambda_max",
            ),
            (
                LagrangeConfig {
                    lambda_init: 2.0,
                    lambda_max: Some(1.0),
                    ..d.clone()
                },
                "algo.lagrange.lambda_init",
            ),
            (
                LagrangeConfig {
                    adam_beta1: 1.0,
                    ..d.clone()
                },
                "algo.lagrange.adam_beta1",
            ),
            (
                LagrangeConfig {
                    adam_beta2: -0.1,
                    ..d.clone()
                },
                "algo.lagrange.adam_beta2",
            ),
            (
                LagrangeConfig {
                    adam_eps: 0.0,
                    ..d.clone()
                },
                "algo.lagrange.adam_eps",
            ),
            (
                LagrangeConfig {
                    kp: -0.1,
                    ..d.clone()
                },
                "algo.lagrange.kp",
            ),
            (
                LagrangeConfig {
                    ki: f64::INFINITY,
                    ..d.clone()
                },
                "algo.lagrange.ki",
            ),
            (
                LagrangeConfig {
                    kd: -1.0,
                    ..d.clone()
                },
                "algo.lagrange.kd",
            ),
            (
                LagrangeConfig {
                    ema_alpha_p: 1.0,
                    ..d.clone()
                },
                "algo.lagrange.ema_alpha_p",
            ),
            (
                LagrangeConfig {
                    ema_alpha_d: -0.01,
                    ..d.clone()
                },
                "algo.lagrange.ema_alpha_d",
            ),
            (
                LagrangeConfig {
                    d_delay: 0,
                    ..d.clone()
                },
                "algo.lagrange.d_delay",
            ),
        ];
        for (c, key) in cases {
            let e = err(c);
            assert_eq!(e.key(), Some(key), "{e}");
            assert!(e.to_string().starts_with(key), "{e}");
        }
        assert!(Multiplier::try_new(LagrangeConfig { d_delay: 0, ..d }).is_err());
    }

    /// Serialise mid-run, restore, and continue both copies: bit-identical λ and state.
    #[test]
    fn state_round_trips_and_continues_identically() {
        let costs = [31.7, 12.25, 40.125, 0.0, 25.000001, 19.3, 55.5, 3.3];
        let configs = [
            LagrangeConfig::report(),
            LagrangeConfig::omnisafe_ppo_lag(),
            LagrangeConfig {
                d_delay: 3,
                error_scale: ErrorScale::Relative,
                ..LagrangeConfig::omnisafe_cppo_pid()
            },
            LagrangeConfig::omnisafe_cppo_pid(),
        ];
        for c in configs {
            let mut a = Multiplier::new(c);
            for &j in &costs {
                a.update(j, 25.0);
            }
            let json = serde_json::to_string(&a).unwrap();
            let mut b: Multiplier = serde_json::from_str(&json).unwrap();
            assert_eq!(a, b);
            assert_eq!(serde_json::to_string(&b).unwrap(), json);
            for &j in costs.iter().rev() {
                let (la, lb) = (a.update(j * 1.1, 25.0), b.update(j * 1.1, 25.0));
                assert_eq!(la.to_bits(), lb.to_bits());
            }
            assert_eq!(a, b);
            assert_eq!(a.terms(), b.terms());
        }
        // A corrupted checkpoint is rejected.
        let m = Multiplier::new(LagrangeConfig::omnisafe_cppo_pid());
        let mut v: serde_json::Value = serde_json::to_value(&m).unwrap();
        v["lambda"] = serde_json::json!(-1.0);
        assert!(serde_json::from_value::<Multiplier>(v.clone()).is_err());
        v["lambda"] = serde_json::json!(0.5);
        v["extra"] = serde_json::json!(1);
        assert!(serde_json::from_value::<Multiplier>(v).is_err());
    }
}

mod cost_quantile {
    use cppo_algo::{quantile, CostMeasure, ExperimentConfig};

    #[test]
    fn quantile_interpolates_like_numpy() {
        // numpy.quantile([1, 2, 3, 4, 10], q): 0.9 -> 7.6, 0.5 -> 3.0, 0.25 -> 2.0.
        for (q, want) in [(0.9, 7.6), (0.5, 3.0), (0.25, 2.0)] {
            let mut x = vec![10.0, 3.0, 1.0, 4.0, 2.0];
            let got = quantile(&mut x, q);
            assert!((got - want).abs() < 1e-12, "q = {q}: {got} != {want}");
        }
        assert_eq!(quantile(&mut [5.0], 0.9), 5.0);
    }

    #[test]
    fn cost_zone_margin_widens_the_training_cost_only() {
        let mut cfg = ExperimentConfig::default();
        cfg.train.cost_zone_margin = 0.15;
        cfg.validate().unwrap();
        assert_eq!(cfg.train_env().cost.zone_margin, 0.15);
        // Evaluation, export and robustness sweeps build the task's own environment.
        assert_eq!(cfg.task_env().cost.zone_margin, 0.0);
        assert!(!toml::to_string(&ExperimentConfig::default())
            .unwrap()
            .contains("zone_margin"));
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            cfg.train.cost_zone_margin = bad;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("train.cost_zone_margin"), "{e}");
        }
    }

    #[test]
    fn quantile_measure_is_validated_and_per_episode() {
        let mut cfg = ExperimentConfig::default();
        cfg.algo.cost_measure = CostMeasure::EpisodeQuantile;
        cfg.validate().unwrap();
        assert_eq!(cfg.limit_for_multiplier(), cfg.limit_per_episode());
        for bad in [0.0, 1.0, f64::NAN, -0.5] {
            cfg.algo.cost_quantile = bad;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains("algo.cost_quantile"), "{e}");
        }
    }
}

mod trainer {
    use cppo_algo::{AlgoKind, EpochMetrics, ExperimentConfig, Trainer};
    use cppo_env::{CustomLayout, Obstacle, Scenario};

    /// Hover at (0, 0, 1) from a noisy start; 2 s episodes; small budget.
    fn hover_task(kind: AlgoKind, seed: u64, epochs: usize) -> ExperimentConfig {
        let mut cfg = ExperimentConfig {
            seed,
            ..ExperimentConfig::default()
        };
        cfg.train.epochs = epochs;
        cfg.train.steps_per_epoch = 2048;
        cfg.train.num_envs = 8;
        cfg.train.wall_clock = false;
        cfg.algo.kind = kind;
        cfg.algo.vf_lr = 1e-3;
        cfg.env.scenario = Scenario::Custom;
        cfg.env.custom = CustomLayout {
            start: [0.0, 0.0, 1.0],
            goal: [0.0, 0.0, 1.0],
            obstacles: vec![],
        };
        cfg.env.termination.episode_s = 2.0;
        cfg.env.termination.terminate_on_goal = false;
        cfg.env.reward.crash_penalty = 50.0;
        cfg.env.start_noise.pos = 0.1;
        cfg
    }

    fn train(cfg: ExperimentConfig) -> (Trainer, Vec<EpochMetrics>) {
        let mut tr = Trainer::new(cfg).unwrap();
        let mut rows = Vec::new();
        while !tr.done() {
            rows.push(tr.run_epoch().unwrap());
        }
        (tr, rows)
    }

    fn mean_last(rows: &[EpochMetrics], k: usize, f: fn(&EpochMetrics) -> f64) -> f64 {
        let tail = &rows[rows.len() - k..];
        tail.iter().map(f).sum::<f64>() / k as f64
    }

    #[test]
    fn ppo_learns_to_hover() {
        let (_, rows) = train(hover_task(AlgoKind::Ppo, 1, 40));
        let first = rows[0].ep_return;
        let last = mean_last(&rows, 5, |m| m.ep_return);
        println!("hover: first-epoch return {first:.2}, last-5-epoch return {last:.2}");
        // Untrained: tumbles and crashes (return ≈ −50); trained: hovers for the full 2 s.
        assert!(first < -30.0, "untrained return {first}");
        assert!(last > first + 40.0, "return {first} -> {last}");
        assert!(mean_last(&rows, 5, |m| m.crash_rate) < 0.5);
    }

    #[test]
    fn cppo_pays_less_cost_than_ppo_where_the_constraint_binds() {
        // The goal lies 0.3 m from a small sphere's surface, inside the 0.4 m safe distance:
        // hovering on the goal costs 1 per step, staying 0.1 m further away costs nothing.
        let with_obstacle = |kind| {
            let mut cfg = hover_task(kind, 2, 40);
            cfg.env.custom.obstacles = vec![Obstacle::Sphere {
                center: [0.35, 0.0, 1.0],
                radius: 0.05,
            }];
            cfg.env.start_noise.pos = 0.05;
            cfg.algo.cost_limit = cppo_algo::lagrange::CostLimit::per_episode_limit(5.0);
            cfg.algo.lagrange.rule = cppo_algo::lagrange::UpdateRule::Pid;
            cfg.algo.lagrange.error_scale = cppo_algo::lagrange::ErrorScale::Relative;
            cfg.algo.lagrange.kp = 0.5;
            cfg.algo.lagrange.ki = 0.05;
            cfg.algo.lagrange.kd = 0.2;
            cfg.algo.lagrange.ema_alpha_p = 0.8;
            cfg.algo.lagrange.ema_alpha_d = 0.8;
            cfg.algo.lagrange.d_delay = 5;
            cfg
        };
        let (_, ppo) = train(with_obstacle(AlgoKind::Ppo));
        let (_, cppo) = train(with_obstacle(AlgoKind::Cppo));
        let c_ppo = mean_last(&ppo, 10, |m| m.ep_cost);
        let c_cppo = mean_last(&cppo, 10, |m| m.ep_cost);
        println!("episode cost, last 10 epochs: PPO {c_ppo:.2}, CPPO {c_cppo:.2}");
        assert!(c_ppo > 10.0, "PPO should sit in the unsafe zone: {c_ppo}");
        assert!(c_cppo < 0.5 * c_ppo, "CPPO {c_cppo} vs PPO {c_ppo}");
        assert!(cppo.iter().any(|m| m.lambda > 0.1), "λ rose");
    }

    fn tiny(seed: u64) -> ExperimentConfig {
        let mut cfg = hover_task(AlgoKind::Cppo, seed, 4);
        cfg.train.steps_per_epoch = 256;
        cfg.train.num_envs = 4;
        cfg.train.checkpoint_every = 0;
        cfg
    }

    #[test]
    fn same_seed_same_curve_and_checkpoint() {
        let (a, ra) = train(tiny(3));
        let (b, rb) = train(tiny(3));
        let (c, rc) = train(tiny(4));
        assert_eq!(ra, rb);
        assert_ne!(ra, rc);
        let ja = a.to_model_file().unwrap().to_json().unwrap();
        let jb = b.to_model_file().unwrap().to_json().unwrap();
        let jc = c.to_model_file().unwrap().to_json().unwrap();
        assert!(ja == jb, "same seed, different checkpoints");
        assert!(ja != jc, "different seeds, same checkpoint");
    }

    /// `train.threads` changes no bit: curves and checkpoints of 1, 2 and 3 threads are
    /// identical (16 environments = two rollout shards; minibatches of 80 rows = chunks of
    /// 32, 32 and 16, and a last, shorter minibatch), and a run may resume on another count.
    #[test]
    fn thread_count_changes_no_bit() {
        let cfg = |threads: usize, epochs: usize| {
            let mut c = tiny(6);
            c.train.num_envs = 16;
            c.train.steps_per_epoch = 512;
            c.train.epochs = epochs;
            c.algo.minibatch_size = 80;
            c.algo.update_epochs = 2;
            c.train.threads = threads;
            c
        };
        let (one, rows_one) = train(cfg(1, 3));
        let json_one = one.to_model_file().unwrap().to_json().unwrap();
        for threads in [2, 3] {
            let (t, rows) = train(cfg(threads, 3));
            assert_eq!(t.threads(), threads);
            assert_eq!(rows, rows_one, "{threads} threads: different curve");
            assert!(
                t.to_model_file().unwrap().to_json().unwrap() == json_one,
                "{threads} threads: different checkpoint"
            );
        }
        let (half, mut rows) = train(cfg(2, 2));
        let json = half.to_model_file().unwrap().to_json().unwrap();
        let model =
            cppo_nets::ModelFile::from_json_bytes(json.as_bytes(), "ckpt.json".as_ref()).unwrap();
        let mut resumed = Trainer::from_checkpoint(&model, cfg(1, 3)).unwrap();
        while !resumed.done() {
            rows.push(resumed.run_epoch().unwrap());
        }
        assert_eq!(rows, rows_one);
        assert!(resumed.to_model_file().unwrap().to_json().unwrap() == json_one);
    }

    #[test]
    fn resume_continues_exactly() {
        let (full, rows_full) = train(tiny(5));
        let mut half_cfg = tiny(5);
        half_cfg.train.epochs = 2;
        let (half, mut rows) = train(half_cfg);
        // Through JSON text, as a checkpoint file would be.
        let json = half.to_model_file().unwrap().to_json().unwrap();
        let model =
            cppo_nets::ModelFile::from_json_bytes(json.as_bytes(), "ckpt.json".as_ref()).unwrap();
        let mut resumed = Trainer::from_checkpoint(&model, tiny(5)).unwrap();
        while !resumed.done() {
            rows.push(resumed.run_epoch().unwrap());
        }
        assert_eq!(rows, rows_full);
        assert!(
            resumed.to_model_file().unwrap().to_json().unwrap()
                == full.to_model_file().unwrap().to_json().unwrap(),
            "resumed and uninterrupted checkpoints differ"
        );
        // A changed experiment is refused.
        let mut other = tiny(5);
        other.algo.pi_lr = 1e-3;
        assert!(Trainer::from_checkpoint(&model, other).is_err());
    }

    /// `tiny` on the perturbed hover task with a 6-epoch ramp from 0.2, run for 4 epochs.
    fn ramped(seed: u64) -> ExperimentConfig {
        let mut cfg = tiny(seed);
        cfg.env.perturb.motor.tau = 0.03;
        cfg.env.perturb.action_delay = 1;
        cfg.env.perturb.airframe.mass_spread = 0.1;
        cfg.env.perturb.wind.speed = 1.0;
        cfg.env.perturb.wind.gust_sigma = 0.3;
        cfg.env.perturb.obs_noise.pos = 0.01;
        cfg.train.curriculum.epochs = 6;
        cfg.train.curriculum.start = 0.2;
        cfg
    }

    #[test]
    fn curriculum_ramps_is_deterministic_and_resumes_exactly_mid_ramp() {
        let (full, rows_full) = train(ramped(8));
        let got: Vec<f64> = rows_full.iter().map(|m| m.difficulty).collect();
        let want: Vec<f64> = (0..4).map(|e| 0.2 + 0.8 * e as f64 / 6.0).collect();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        let (again, rows_again) = train(ramped(8));
        assert_eq!(rows_again, rows_full);
        let json_full = full.to_model_file().unwrap().to_json().unwrap();
        assert!(again.to_model_file().unwrap().to_json().unwrap() == json_full);
        // The ramp changes the run (the same run without it is another one).
        let mut off = ramped(8);
        off.train.curriculum.epochs = 0;
        let (_, rows_off) = train(off);
        assert!(rows_off.iter().all(|m| m.difficulty == 1.0));
        assert_ne!(rows_off, rows_full);
        // Stopped after epoch 2 (difficulty 0.2 + 0.8 · 2/6 next), resumed through JSON.
        let mut half_cfg = ramped(8);
        half_cfg.train.epochs = 2;
        let (half, mut rows) = train(half_cfg);
        let json = half.to_model_file().unwrap().to_json().unwrap();
        let model =
            cppo_nets::ModelFile::from_json_bytes(json.as_bytes(), "ckpt.json".as_ref()).unwrap();
        let mut resumed = Trainer::from_checkpoint(&model, ramped(8)).unwrap();
        assert!((resumed.difficulty() - want[2]).abs() < 1e-12);
        while !resumed.done() {
            rows.push(resumed.run_epoch().unwrap());
        }
        assert_eq!(rows, rows_full);
        assert!(
            resumed.to_model_file().unwrap().to_json().unwrap() == json_full,
            "resumed and uninterrupted checkpoints differ"
        );
        // The ramp is part of the experiment: another one is refused on resume.
        let mut other = ramped(8);
        other.train.curriculum.epochs = 7;
        assert!(Trainer::from_checkpoint(&model, other).is_err());
    }

    #[test]
    fn metrics_are_consistent() {
        let (_, rows) = train(tiny(6));
        let mut total_cost = 0.0;
        for (i, m) in rows.iter().enumerate() {
            assert_eq!(m.epoch, i + 1);
            assert_eq!(m.env_steps, 256 * (i as u64 + 1));
            assert!(m.update_iters >= 1 && m.update_iters <= 10 * 4);
            assert!(m.policy_std > 0.0 && m.entropy.is_finite());
            // cost_rate is the running total of the epochs' costs over all steps so far.
            total_cost += m.cost_per_step * 256.0;
            assert!(
                (m.cost_rate - total_cost / m.env_steps as f64).abs() < 1e-9,
                "epoch {}: cost_rate {} vs {}",
                m.epoch,
                m.cost_rate,
                total_cost / m.env_steps as f64
            );
            assert_eq!(m.wall_s, 0.0, "wall clock off");
        }
        // The untrained hover policy crashes in its first epochs, and a crash is charged the
        // rest of the horizon (60 steps of 2 s): the episode cost far exceeds the steps spent
        // near obstacles (there are none).
        assert!(rows[0].crash_rate > 0.5, "{}", rows[0].crash_rate);
        assert!(rows[0].ep_cost > 10.0, "{}", rows[0].ep_cost);
        let mut no_crash_cost = tiny(6);
        no_crash_cost.env.cost.crash_cost = cppo_env::CrashCost::None;
        let (_, rows) = train(no_crash_cost);
        assert!(rows.iter().all(|m| m.ep_cost == 0.0 && m.cost_rate == 0.0));
    }

    /// Policy steps applied in the first epoch with the given KL stop.
    fn first_epoch_steps(check: cppo_algo::KlCheck, target_kl: f64) -> usize {
        let mut cfg = tiny(8);
        cfg.train.epochs = 1;
        cfg.algo.kl_check = check;
        cfg.algo.target_kl = target_kl;
        let (_, rows) = train(cfg);
        rows[0].update_iters
    }

    #[test]
    fn kl_stop_counts_the_policy_steps_applied() {
        use cppo_algo::KlCheck;
        // 256 steps in minibatches of 64: 4 steps per pass, 10 passes.
        for check in [KlCheck::AfterPass, KlCheck::BeforeStep, KlCheck::Minibatch] {
            assert_eq!(
                first_epoch_steps(check, 0.0),
                40,
                "{check:?} with the stop off"
            );
            // A loose target never fires.
            assert_eq!(first_epoch_steps(check, 10.0), 40, "{check:?} loose");
        }
        // A target no step can meet. The first minibatch's KL is 0 (the policy has not moved),
        // every later one is positive.
        // SB3: the first step is applied, the second is refused before it is applied.
        assert_eq!(first_epoch_steps(KlCheck::BeforeStep, 1e-12), 1);
        // cppo <= 0.1: the second step is applied, then the update stops.
        assert_eq!(first_epoch_steps(KlCheck::Minibatch, 1e-12), 2);
        // OmniSafe: the first pass is kept whole.
        assert_eq!(first_epoch_steps(KlCheck::AfterPass, 1e-12), 4);
    }

    #[test]
    fn divergence_is_an_error_naming_the_epoch() {
        // A reward weight that is finite in f64 but overflows the f32 rollout buffers.
        let mut cfg = tiny(7);
        cfg.env.reward.w_exp = 1e300;
        let mut tr = Trainer::new(cfg).unwrap();
        let mut err = None;
        for _ in 0..4 {
            if let Err(e) = tr.run_epoch() {
                err = Some(e);
                break;
            }
        }
        let e = err.expect("expected a divergence with w_exp = 1e300");
        assert!(e.to_string().contains("diverged in epoch"), "{e}");
    }
}

mod curriculum {
    use cppo_algo::{CurriculumConfig, ExperimentConfig};

    #[test]
    fn difficulty_ramps_linearly_then_stays_at_one() {
        let ramp = CurriculumConfig {
            epochs: 10,
            start: 0.3,
        };
        for e in 0..10 {
            let want = 0.3 + 0.7 * e as f64 / 10.0;
            assert!((ramp.difficulty(e) - want).abs() < 1e-15, "epoch {e}");
            assert!(ramp.difficulty(e) < 1.0);
        }
        for e in [10, 11, 1000] {
            assert_eq!(ramp.difficulty(e), 1.0);
        }
        let from_zero = CurriculumConfig {
            epochs: 4,
            start: 0.0,
        };
        assert_eq!(
            (0..5).map(|e| from_zero.difficulty(e)).collect::<Vec<_>>(),
            [0.0, 0.25, 0.5, 0.75, 1.0]
        );
        let off = CurriculumConfig::default();
        assert!(!off.is_on());
        assert_eq!((off.difficulty(0), off.difficulty(5)), (1.0, 1.0));
    }

    #[test]
    fn curriculum_keys_are_validated_and_left_out_when_off() {
        let mut cfg = ExperimentConfig::default();
        let text = toml::to_string(&cfg).unwrap();
        assert!(!text.contains("curriculum"), "{text}");
        for bad in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
            cfg.train.curriculum.start = bad;
            let e = cfg.validate().unwrap_err();
            assert_eq!(e.key(), Some("train.curriculum.start"));
            assert_eq!(
                e.to_string(),
                format!("train.curriculum.start: got {bad}, expected a difficulty in [0, 1]")
            );
        }
        // A ramp longer than the run is legal.
        cfg.train.curriculum.start = 0.5;
        cfg.train.curriculum.epochs = 10 * cfg.train.epochs;
        cfg.validate().unwrap();
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("[train.curriculum]"), "{text}");
        let back: ExperimentConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        let typo = "[train.curriculum]\nepoch = 3\n";
        let e = toml::from_str::<ExperimentConfig>(typo).unwrap_err();
        assert!(e.to_string().contains("epoch"), "{e}");
    }
}
