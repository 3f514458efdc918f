//! `cppo eval` on a tiny trained run, and `cppo config`'s reference experiment.

use cppo_algo::ExperimentConfig;
use cppo_cli::config_cmd::REFERENCE;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_cppo");

fn cppo(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the cppo binary runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A folder under Cargo's scratch directory for integration tests, emptied.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("eval_config")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Trains one tiny run (once per test binary) and returns its folder.
fn trained_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = scratch("run");
        let cfg = dir.join("tiny.toml");
        std::fs::write(
            &cfg,
            "seed = 3\n[train]\nwall_clock = false\n[algo]\nhidden = [16, 16]\n\
             [env]\nscenario = \"crossing\"\n",
        )
        .expect("write config");
        let out = dir.join("run");
        let o = cppo(&[
            "train",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--set",
            "train.epochs=2",
            "--set",
            "train.steps_per_epoch=256",
            "--set",
            "train.num_envs=4",
            "--set",
            "algo.minibatch_size=64",
        ]);
        assert!(
            o.status.success(),
            "train failed: {}{}",
            text(&o.stdout),
            text(&o.stderr)
        );
        assert!(out.join("checkpoint.json").is_file());
        out
    })
}

fn checkpoint() -> String {
    trained_run()
        .join("checkpoint.json")
        .to_str()
        .unwrap()
        .to_string()
}

fn read_json(path: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number: {v}"))
}

/// Runs `cppo eval` and expects exit code 1, one `error:` line containing `needle`, and no
/// eval.json in `out`.
fn expect_failure(args: &[&str], out: &Path, needle: &str) {
    let o = cppo(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: stderr {err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: expected one line, got {err:?}");
    assert!(lines[0].starts_with("error: "), "{err}");
    assert!(
        lines[0].contains(needle),
        "{args:?}: {err:?} lacks {needle:?}"
    );
    assert!(!out.join("eval.json").exists(), "{args:?} wrote eval.json");
}

#[test]
fn eval_writes_summary_trajectories_and_plot() {
    let out = scratch("eval_ok");
    let o = cppo(&[
        "eval",
        "--checkpoint",
        &checkpoint(),
        "--episodes",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("3 episodes") && stdout.contains("goal"),
        "{stdout}"
    );

    let v = read_json(&out.join("eval.json"));
    for key in [
        "scenario",
        "episodes",
        "seed",
        "stochastic",
        "goal_rate",
        "goal_rate_lo",
        "goal_rate_hi",
        "ep_return",
        "reward_per_step",
        "ep_cost",
        "cost_per_step",
        "cost_limit_per_episode",
        "violation_rate",
        "violation_rate_lo",
        "violation_rate_hi",
        "crash_rate",
        "crash_rate_lo",
        "crash_rate_hi",
        "crash_causes",
        "mean_ep_len",
        "min_clearance",
        "mean_min_clearance",
        "checkpoint",
        "env_steps",
    ] {
        assert!(v.get(key).is_some(), "eval.json lacks {key}: {v}");
    }
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["scenario"], "crossing");
    assert_eq!(v["stochastic"], false);
    assert_eq!(v["seed"], 1_000_000);
    assert_eq!(v["env_steps"], 512);
    assert_eq!(v["checkpoint"], checkpoint());
    for rate in ["goal_rate", "violation_rate", "crash_rate"] {
        let (p, lo, hi) = (
            num(&v, rate),
            num(&v, &format!("{rate}_lo")),
            num(&v, &format!("{rate}_hi")),
        );
        assert!((0.0..=1.0).contains(&p), "{rate} {p}");
        assert!(
            lo <= p && p <= hi && lo >= 0.0 && hi <= 1.0,
            "{rate} {lo} {p} {hi}"
        );
        // Three episodes: the rate is a multiple of 1/3.
        assert!(((p * 3.0).round() - p * 3.0).abs() < 1e-9, "{rate} {p}");
    }
    // Default limit: 10 per episode.
    assert_eq!(num(&v, "cost_limit_per_episode"), 10.0);
    let len = num(&v, "mean_ep_len");
    assert!((1.0..=240.0).contains(&len), "{len}");
    assert!(num(&v, "ep_cost") >= 0.0 && num(&v, "cost_per_step") >= 0.0);
    assert!(num(&v, "min_clearance") <= num(&v, "mean_min_clearance") + 1e-12);
    let causes = v["crash_causes"].as_object().unwrap();
    let crashes: u64 = causes.values().map(|c| c.as_u64().unwrap()).sum();
    assert!((crashes as f64 - 3.0 * num(&v, "crash_rate")).abs() < 1e-9);
    assert!(causes.contains_key("obstacle") && causes.contains_key("floor"));
    let eps = v["per_episode"].as_array().unwrap();
    assert_eq!(eps.len(), 3);
    let steps: u64 = eps.iter().map(|e| e["ep_len"].as_u64().unwrap()).sum();
    assert!((steps as f64 / 3.0 - len).abs() < 1e-9);

    let csv = std::fs::read_to_string(out.join("trajectories.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("episode,episode_seed,step,x,y,z"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // One row per position: ep_len steps plus the start, per episode.
    assert_eq!(rows.len() as u64, steps + 3);
    assert!(rows.iter().all(|r| r.len() == 6));
    assert_eq!(rows[0][0], "0");
    assert_eq!(rows[0][2], "0");
    assert_eq!(rows.last().unwrap()[0], "2");
    assert_eq!(rows[0][1], eps[0]["episode_seed"].to_string());

    let svg = std::fs::read_to_string(out.join("trajectories.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
}

#[test]
fn eval_is_deterministic() {
    let a = scratch("eval_det_a");
    let b = scratch("eval_det_b");
    for out in [&a, &b] {
        let o = cppo(&[
            "eval",
            "--checkpoint",
            &checkpoint(),
            "--episodes",
            "3",
            "--seed",
            "77",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
    }
    for f in ["eval.json", "trajectories.csv", "trajectories.svg"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
}

#[test]
fn eval_on_random_plots_the_first_episode() {
    let out = scratch("eval_random");
    let o = cppo(&[
        "eval",
        "--checkpoint",
        &checkpoint(),
        "--episodes",
        "2",
        "--stochastic",
        "--scenario",
        "random",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v = read_json(&out.join("eval.json"));
    assert_eq!(v["scenario"], "random");
    assert_eq!(v["trained_scenario"], "crossing");
    assert_eq!(v["stochastic"], true);
    let svg = std::fs::read_to_string(out.join("trajectories.svg")).unwrap();
    assert!(
        svg.contains("first episode"),
        "the title should say what is drawn"
    );
}

#[test]
fn eval_errors_are_one_line_and_write_nothing() {
    let dir = scratch("eval_errors");
    let out = dir.join("out");
    let out_s = out.to_str().unwrap().to_string();
    let ck = checkpoint();

    let missing = dir.join("missing.json");
    expect_failure(
        &[
            "eval",
            "--checkpoint",
            missing.to_str().unwrap(),
            "--out",
            &out_s,
        ],
        &out,
        "missing.json",
    );

    let full = std::fs::read(&ck).unwrap();
    let damaged = dir.join("damaged.json");
    std::fs::write(&damaged, &full[..full.len() / 2]).unwrap();
    expect_failure(
        &[
            "eval",
            "--checkpoint",
            damaged.to_str().unwrap(),
            "--out",
            &out_s,
        ],
        &out,
        "damaged.json",
    );

    // A model file without trainer state.
    let mut v: serde_json::Value = serde_json::from_slice(&full).unwrap();
    v["extra"] = serde_json::json!({});
    let policy_only = dir.join("policy_only.json");
    std::fs::write(&policy_only, serde_json::to_vec(&v).unwrap()).unwrap();
    expect_failure(
        &[
            "eval",
            "--checkpoint",
            policy_only.to_str().unwrap(),
            "--out",
            &out_s,
        ],
        &out,
        "no trainer state",
    );

    expect_failure(
        &[
            "eval",
            "--checkpoint",
            &ck,
            "--episodes",
            "0",
            "--out",
            &out_s,
        ],
        &out,
        "--episodes",
    );
    expect_failure(
        &[
            "eval",
            "--checkpoint",
            &ck,
            "--scenario",
            "nonsense",
            "--out",
            &out_s,
        ],
        &out,
        "nonsense",
    );

    // An output folder that cannot be created (below a regular file).
    let file = dir.join("a_file");
    std::fs::write(&file, b"x").unwrap();
    let bad_out = file.join("eval");
    expect_failure(
        &[
            "eval",
            "--checkpoint",
            &ck,
            "--episodes",
            "1",
            "--out",
            bad_out.to_str().unwrap(),
        ],
        &bad_out,
        "a_file",
    );
}

/// Dotted paths of every key in a table, recursively.
fn key_paths(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        if let toml::Value::Table(sub) = v {
            key_paths(sub, &path, out);
        }
        out.push(path);
    }
}

#[test]
fn reference_config_is_the_default() {
    let cfg: ExperimentConfig = toml::from_str(REFERENCE).expect("configs/reference.toml parses");
    assert_eq!(cfg, ExperimentConfig::default());
    assert!(cfg.env.termination.max_goal_distance.is_infinite());
    cfg.validate().expect("the default experiment is valid");
}

#[test]
fn reference_config_names_every_key() {
    let reference: toml::Table = toml::from_str(REFERENCE).unwrap();
    let default = toml::Table::try_from(ExperimentConfig::default()).unwrap();
    let mut want = Vec::new();
    key_paths(&default, "", &mut want);
    let mut have = Vec::new();
    key_paths(&reference, "", &mut have);
    let missing: Vec<&String> = want.iter().filter(|k| !have.contains(k)).collect();
    assert!(missing.is_empty(), "undocumented keys: {missing:?}");
    // The baselines' sections, the curriculum and the blocked-line layouts are written only
    // when they differ from their defaults (so that older configs and run ids stay as they
    // were); the reference documents them anyway.
    let only_when_set = [
        "algo.cup",
        "algo.early_terminated",
        "algo.saute",
        "train.curriculum",
        "train.eval_every",
        "train.eval_episodes",
        "train.eval_points",
        "train.eval_pass",
        "train.block_line",
        "env.random.block_line",
        "env.velocity_limit",
        "env.obs.frame",
        "env.obs.goal_line",
        "env.obs.waypoint",
        "env.obs.waypoint_margin",
        "env.obs.waypoint_lookahead",
        "env.obs.waypoint_unreachable",
        "env.obs.waypoint_climb_factor",
        "env.obs.waypoint_hysteresis",
        "env.obs.disturbance",
        "env.obs.disturbance_tau",
        "env.obs.action_delay",
        "env.reward.approach",
        "env.reward.distance",
        "env.reward.rate_penalty",
        "env.reward.tilt_penalty",
        "env.cost.zone_margin",
        "train.cost_zone_margin",
    ];
    let extra: Vec<&String> = have
        .iter()
        .filter(|k| !want.contains(k))
        .filter(|k| {
            !only_when_set
                .iter()
                .any(|s| k.as_str() == *s || k.starts_with(&format!("{s}.")))
        })
        .collect();
    assert!(
        extra.is_empty(),
        "keys the default does not have: {extra:?}"
    );
    // Unset options appear commented out.
    for key in ["lambda_max", "lr"] {
        assert!(
            REFERENCE
                .lines()
                .any(|l| l.starts_with(&format!("# {key} = "))),
            "algo.lagrange.{key} is not shown"
        );
    }
}

#[test]
fn reference_config_comments_every_key() {
    let lines: Vec<&str> = REFERENCE.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        assert!(
            i > 0 && lines[i - 1].trim_start().starts_with('#'),
            "line {}: {l:?} has no comment above it",
            i + 1
        );
    }
}

#[test]
fn config_prints_the_reference() {
    let o = cppo(&["config", "--print-default"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(text(&o.stdout), REFERENCE);
    let o = cppo(&["config"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("--print-default"));
}
