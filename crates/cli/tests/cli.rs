//! `cppo train` and `cppo compare` end to end (the binary), error handling of bad inputs, and a
//! seeded fuzz of the experiment and checkpoint loaders. Budgets are tiny: every run here is
//! a few hundred environment steps.

use cppo_algo::{ExperimentConfig, Trainer, Validation};
use cppo_cli::train::curve_columns;
use cppo_nets::ModelFile;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_cppo");

/// A tiny experiment: 2 epochs of 256 steps on 4 environments, small networks, no wall clock.
const TINY: &str = r#"seed = 1

[train]
epochs = 2
steps_per_epoch = 256
num_envs = 4
wall_clock = false

[algo]
minibatch_size = 64
hidden = [16, 16]

[env]
scenario = "crossing"
"#;

fn cppo(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the cppo binary runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn write(p: &Path, content: &str) {
    std::fs::write(p, content).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
}

/// A temporary folder holding `tiny.toml`.
fn tiny_dir() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temporary folder");
    let cfg = dir.path().join("tiny.toml");
    write(&cfg, TINY);
    (dir, cfg)
}

/// `cppo train --config cfg --out out --quiet extra...`, which must succeed.
fn train_ok(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--config", s(cfg), "--out", s(out), "--quiet"];
    args.extend_from_slice(extra);
    let o = cppo(&args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    o
}

/// A finished tiny run (trained once per test binary) to damage and resume.
fn shared_run() -> &'static Path {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &RUN.get_or_init(|| {
        let (dir, cfg) = tiny_dir();
        let out = dir.path().join("run");
        train_ok(&cfg, &out, &[]);
        (dir, out)
    })
    .1
}

// ---------------------------------------------------------------------------------------------
// 1. Help.

#[test]
fn every_subcommand_has_help_naming_its_flags() {
    let cases: [(&str, &[&str]); 5] = [
        (
            "simulate",
            &["--physics", "--ctrl-hz", "--replay", "--rpm", "--out"],
        ),
        (
            "train",
            &[
                "--config", "--seed", "--out", "--set", "--resume", "--quiet",
            ],
        ),
        ("compare", &["--config", "--out", "--jobs", "--quiet"]),
        ("eval", &["--checkpoint", "--episodes", "--seed", "--out"]),
        ("config", &["--print-default"]),
    ];
    for (cmd, flags) in cases {
        let o = cppo(&[cmd, "--help"]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{cmd} --help: {}",
            text(&o.stderr)
        );
        let out = text(&o.stdout);
        assert!(out.contains("Usage: cppo"), "{cmd} --help:\n{out}");
        for f in flags {
            assert!(out.contains(f), "{cmd} --help does not mention {f}:\n{out}");
        }
    }
    let o = cppo(&["--help"]);
    assert_eq!(o.status.code(), Some(0));
    for cmd in ["simulate", "train", "compare", "eval", "config"] {
        assert!(text(&o.stdout).contains(cmd), "cppo --help lacks {cmd}");
    }
    // Usage errors are clap's: exit code 2.
    assert_eq!(cppo(&["train", "--no-such-flag"]).status.code(), Some(2));
    assert_eq!(cppo(&["compare"]).status.code(), Some(2));
}

// ---------------------------------------------------------------------------------------------
// 2. A tiny run writes its folder; its config.toml reproduces it.

#[test]
fn train_writes_curve_checkpoint_config_and_summary() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    let o = train_ok(&cfg, &out, &[]);
    assert!(text(&o.stdout).contains("2 epochs"), "{}", text(&o.stdout));

    let curve = String::from_utf8(read(&out.join("curve.csv"))).expect("UTF-8 curve");
    let mut lines = curve.lines();
    let columns = curve_columns().unwrap();
    assert_eq!(lines.next(), Some(columns.join(",").as_str()));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2, "{curve}");
    for (i, r) in rows.iter().enumerate() {
        let cells: Vec<&str> = r.split(',').collect();
        assert_eq!(cells.len(), columns.len(), "row {r}");
        assert_eq!(cells[0], (i + 1).to_string());
        assert_eq!(cells[1], (256 * (i + 1)).to_string());
        // wall_clock = false: the four timing columns are zero.
        assert_eq!(&cells[2..6], &["0.0", "0.0", "0.0", "0.0"], "row {r}");
    }

    // The checkpoint loads, with the trainer at epoch 2.
    let model = ModelFile::load(out.join("checkpoint.json")).expect("checkpoint loads");
    let (state, stored) = Trainer::read_state(&model).expect("trainer state");
    assert_eq!(state.epoch, 2);
    assert_eq!(state.env_steps, 512);

    // config.toml is the resolved experiment.
    let resolved: ExperimentConfig =
        toml::from_str(&String::from_utf8(read(&out.join("config.toml"))).unwrap())
            .expect("config.toml parses");
    let expected: ExperimentConfig = toml::from_str(TINY).unwrap();
    assert_eq!(resolved, expected);
    assert_eq!(stored, expected);

    let summary: serde_json::Value =
        serde_json::from_slice(&read(&out.join("summary.json"))).expect("summary.json parses");
    assert_eq!(summary["epochs"], 2);
    assert_eq!(summary["env_steps"], 512);
    assert_eq!(summary["seed"], 1);
    assert_eq!(summary["algo"], "cppo");
    assert_eq!(summary["scenario"], "crossing");

    // Training again from the resolved config reproduces the curve byte for byte.
    let again = dir.path().join("again");
    train_ok(&out.join("config.toml"), &again, &[]);
    assert_eq!(read(&again.join("curve.csv")), read(&out.join("curve.csv")));
}

// ---------------------------------------------------------------------------------------------
// 3. Determinism.

#[test]
fn same_seed_same_bytes_other_seed_other_curve() {
    let (dir, cfg) = tiny_dir();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    train_ok(&cfg, &a, &[]);
    train_ok(&cfg, &b, &[]);
    train_ok(&cfg, &c, &["--seed", "2"]);
    assert!(
        read(&a.join("curve.csv")) == read(&b.join("curve.csv")),
        "two runs of the same seed wrote different curves"
    );
    assert!(
        read(&a.join("checkpoint.json")) == read(&b.join("checkpoint.json")),
        "two runs of the same seed wrote different checkpoints (with train.wall_clock = false)"
    );
    assert!(
        read(&a.join("curve.csv")) != read(&c.join("curve.csv")),
        "seeds 1 and 2 gave the same curve"
    );
}

/// `cppo train --threads N` writes the same bytes for every N: 16 environments (two rollout
/// shards of 8) and minibatches of 64 rows (two gradient chunks of 32).
#[test]
fn thread_count_changes_no_byte_of_the_outputs() {
    let (dir, cfg) = tiny_dir();
    let set = [
        "--set",
        "train.num_envs=16",
        "--set",
        "train.steps_per_epoch=512",
    ];
    let run = |threads: &str| {
        let out = dir.path().join(format!("threads-{threads}"));
        let mut extra = vec!["--threads", threads];
        extra.extend_from_slice(&set);
        train_ok(&cfg, &out, &extra);
        out
    };
    let one = run("1");
    for threads in ["2", "3"] {
        let other = run(threads);
        for file in ["curve.csv", "checkpoint.json", "summary.json"] {
            assert!(
                read(&one.join(file)) == read(&other.join(file)),
                "{file}: 1 and {threads} threads wrote different bytes"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 4. Resume.

#[test]
fn resume_equals_an_uninterrupted_run() {
    let (dir, cfg) = tiny_dir();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    train_ok(&cfg, &a, &["--set", "train.epochs=4"]);
    train_ok(&cfg, &b, &[]);
    let o = cppo(&[
        "train",
        "--resume",
        s(&b.join("checkpoint.json")),
        "--set",
        "train.epochs=4",
        "--quiet",
    ]);
    assert!(o.status.success(), "resume failed: {}", text(&o.stderr));
    let (ca, cb) = (read(&a.join("curve.csv")), read(&b.join("curve.csv")));
    assert_eq!(text(&cb).lines().count(), 5, "{}", text(&cb));
    assert!(
        ca == cb,
        "resumed curve differs from the uninterrupted one:\n{}\n---\n{}",
        text(&ca),
        text(&cb)
    );
    assert!(
        read(&a.join("checkpoint.json")) == read(&b.join("checkpoint.json")),
        "resumed checkpoint differs from the uninterrupted one"
    );
    assert_eq!(read(&a.join("config.toml")), read(&b.join("config.toml")));
    assert_eq!(read(&a.join("summary.json")), read(&b.join("summary.json")));
}

/// `train.eval_every`: the validations and the best policy, with training untouched and a
/// resumed run validating as an uninterrupted one.
#[test]
fn validation_keeps_the_best_policy_and_changes_no_training_byte() {
    let (dir, cfg) = tiny_dir();
    let (plain, valid, resumed) = (
        dir.path().join("plain"),
        dir.path().join("valid"),
        dir.path().join("resumed"),
    );
    let eval = [
        "--set",
        "train.eval_every=1",
        "--set",
        "train.eval_episodes=3",
    ];
    train_ok(&cfg, &plain, &["--set", "train.epochs=4"]);
    let mut args = vec!["--set", "train.epochs=4"];
    args.extend(eval);
    let o = train_ok(&cfg, &valid, &args);
    assert!(
        text(&o.stdout).contains("best validated policy: epoch"),
        "{}",
        text(&o.stdout)
    );
    assert!(
        !plain.join("validation.json").exists() && !plain.join("best_checkpoint.json").exists()
    );
    assert_eq!(
        read(&plain.join("curve.csv")),
        read(&valid.join("curve.csv"))
    );
    let json = |p: &Path| -> serde_json::Value { serde_json::from_slice(&read(p)).unwrap() };
    let log = json(&valid.join("validation.json"));
    let vals = log["validations"].as_array().unwrap();
    let epochs: Vec<u64> = vals.iter().map(|v| v["epoch"].as_u64().unwrap()).collect();
    assert_eq!(epochs, [1, 2, 3, 4]);
    assert!(vals.iter().all(|v| v["episodes"] == 3));
    let best = &log["best"];
    assert!(
        vals.contains(best),
        "the best is one of the validations: {log}"
    );
    // The best checkpoint holds the policy of the best epoch; the final one that of the last.
    let (best_ckpt, last) = (
        json(&valid.join("best_checkpoint.json")),
        json(&valid.join("checkpoint.json")),
    );
    let at_last = best["epoch"] == 4;
    assert_eq!(
        best_ckpt["policy"] == last["policy"],
        at_last,
        "best {best}"
    );
    let o = cppo(&[
        "eval",
        "--checkpoint",
        s(&valid.join("best_checkpoint.json")),
        "--episodes",
        "2",
        "--out",
        s(&dir.path().join("eval")),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));

    // Two epochs, then resumed to four: the same validations and the same best.
    let mut args = vec!["--set", "train.epochs=2"];
    args.extend(eval);
    train_ok(&cfg, &resumed, &args);
    let ckpt = resumed.join("checkpoint.json");
    let mut args = vec![
        "train",
        "--resume",
        s(&ckpt),
        "--set",
        "train.epochs=4",
        "--quiet",
    ];
    args.extend(eval);
    let o = cppo(&args);
    assert!(o.status.success(), "resume failed: {}", text(&o.stderr));
    assert_eq!(json(&resumed.join("validation.json")), log);
    // Other validation settings on resume do not mix with the log's: refused, nothing run.
    let o = cppo(&[
        "train",
        "--resume",
        s(&ckpt),
        "--set",
        "train.epochs=6",
        "--set",
        "train.eval_every=1",
        "--set",
        "train.eval_episodes=4",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("validation.json")
            && text(&o.stderr).contains("train.eval_episodes"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(json(&resumed.join("validation.json")), log);
    // Saute validates on its task (with the budget entry its policy observes).
    let saute = dir.path().join("saute");
    train_ok(
        &cfg,
        &saute,
        &[
            "--set",
            "algo.kind=saute",
            "--set",
            "train.eval_every=1",
            "--set",
            "train.eval_episodes=2",
        ],
    );
    assert!(saute.join("best_checkpoint.json").exists());
    // The same policy (the stored experiment says 2 epochs where the best came before the
    // resume).
    assert_eq!(
        json(&resumed.join("best_checkpoint.json"))["policy"],
        best_ckpt["policy"]
    );
}

/// A validated run `o` (in `dir`) whose summary mentions `needle` and whose training curve is
/// the one of `plain` (validation changes no number of the training).
fn trained_alike(o: &Output, needle: &str, plain: &Path, dir: &Path) {
    assert!(text(&o.stdout).contains(needle), "{}", text(&o.stdout));
    assert_eq!(read(&plain.join("curve.csv")), read(&dir.join("curve.csv")));
}

/// `train.eval_points`: each validation is the worst of the task and the points, named; with
/// the same episodes, never better than the task's own validation, equal to it when the task
/// is the worst; training unchanged; a bad point is refused before anything is written.
#[test]
fn validation_points_score_the_worst_setting() {
    let (dir, cfg) = tiny_dir();
    let (task_only, points) = (dir.path().join("task"), dir.path().join("points"));
    let base = [
        "--set",
        "train.epochs=3",
        "--set",
        "train.eval_every=1",
        "--set",
        "train.eval_episodes=3",
    ];
    train_ok(&cfg, &task_only, &base);
    let mut args = base.to_vec();
    args.extend([
        "--set",
        r#"train.eval_points=["delay=2", "mass=0.7;kf=0.9"]"#,
    ]);
    let o = train_ok(&cfg, &points, &args);
    trained_alike(&o, "worst setting", &task_only, &points);
    let json = |p: &Path| -> serde_json::Value { serde_json::from_slice(&read(p)).unwrap() };
    let (a, b) = (
        json(&task_only.join("validation.json")),
        json(&points.join("validation.json")),
    );
    assert_eq!(
        b["eval_points"],
        serde_json::json!(["delay=2", "mass=0.7;kf=0.9"])
    );
    let (a, b) = (
        a["validations"].as_array().unwrap(),
        b["validations"].as_array().unwrap(),
    );
    assert_eq!(a.len(), 3);
    assert_eq!(a.len(), b.len());
    let parse =
        |v: &serde_json::Value| -> Validation { serde_json::from_value(v.clone()).unwrap() };
    for (t, w) in a.iter().zip(b) {
        let (t, w) = (parse(t), parse(w));
        let name = w.worst.clone().expect("the worst setting is named");
        assert!(
            ["task", "delay=2", "mass=0.7;kf=0.9"].contains(&name.as_str()),
            "{name}"
        );
        assert!(!w.better_than(&t), "the worst {w:?} beats the task {t:?}");
        if name == "task" {
            assert_eq!(Validation { worst: None, ..w }, t);
        }
    }
    // Bad points are refused with the entry named, before anything is written: an unknown
    // key, no value, a point that changes what the policy observes, a fractional delay, a
    // key set twice, points without validations.
    let bad = dir.path().join("bad");
    let bad_train = |sets: &[&str], needles: &[&str]| {
        let mut args = vec!["train", "--config", s(&cfg), "--out", s(&bad), "--quiet"];
        for set in sets {
            args.extend(["--set", set]);
        }
        expect_error(&args, &bad, needles);
    };
    let bad_point = |point: &str, needles: &[&str]| {
        let set = format!("train.eval_points=[{point:?}]");
        bad_train(&["train.eval_every=1", &set], needles);
    };
    bad_train(
        &[
            "train.eval_every=1",
            r#"train.eval_points=["delay=2", "massx=0.8"]"#,
        ],
        &["train.eval_points[1]", "massx"],
    );
    bad_point("delay", &["train.eval_points[0]", "KEY=VALUE"]);
    bad_point(
        "env.obs.safety_budget.limit=1;env.obs.safety_budget.gamma=0.99",
        &["train.eval_points[0]", "observation"],
    );
    bad_point("delay=0.5", &["train.eval_points[0]", "whole number"]);
    bad_point("mass=0.8;mass=1.2", &["train.eval_points[0]", "twice"]);
    bad_train(
        &[r#"train.eval_points=["delay=2"]"#],
        &["train.eval_points", "train.eval_every = 0"],
    );
    // A bad point never costs an existing run its files (--force).
    let before = read(&task_only.join("checkpoint.json"));
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&task_only),
        "--force",
        "--quiet",
        "--set",
        "train.eval_every=1",
        "--set",
        r#"train.eval_points=["massx=0.8"]"#,
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert_eq!(read(&task_only.join("checkpoint.json")), before);
}

/// `train.eval_pass`: each validation counts the settings that pass; the best is the first of
/// the most passes, then the order of the worst setting; with a criterion nothing meets the
/// choice is the one without it; training unchanged; a resume with another criterion is
/// refused; bad values are named.
#[test]
fn validation_pass_ranks_by_the_settings_that_pass() {
    let (dir, cfg) = tiny_dir();
    let base = [
        "--set",
        "train.epochs=4",
        "--set",
        "train.eval_every=1",
        "--set",
        "train.eval_episodes=3",
        "--set",
        r#"train.eval_points=["delay=2", "mass=0.7"]"#,
    ];
    let run = |name: &str, pass: Option<&str>| {
        let out = dir.path().join(name);
        let mut args = base.to_vec();
        let set;
        if let Some(p) = pass {
            set = format!("train.eval_pass={p}");
            args.extend(["--set", &set]);
        }
        let o = train_ok(&cfg, &out, &args);
        let log: serde_json::Value =
            serde_json::from_slice(&read(&out.join("validation.json"))).expect("validation.json");
        (out, o, log)
    };
    let parse =
        |v: &serde_json::Value| -> Validation { serde_json::from_value(v.clone()).unwrap() };
    let (plain, _, plain_log) = run("plain", None);
    let (loose, o, loose_log) = run("loose", Some("{ goal_rate = 0.0, crash_rate = 1.0 }"));
    trained_alike(&o, "settings pass", &plain, &loose);
    let vals: Vec<Validation> = loose_log["validations"]
        .as_array()
        .unwrap()
        .iter()
        .map(parse)
        .collect();
    assert_eq!(vals.len(), 4);
    for v in &vals {
        // Only the cost limit can fail here: a worst setting within it means all three are.
        let passed = v.passed.expect("counted");
        if v.within_limit {
            assert_eq!(passed, 3, "{v:?}");
        } else {
            assert!(passed <= 2, "{v:?}");
        }
    }
    let best = vals
        .iter()
        .fold(None::<&Validation>, |b, v| match b {
            Some(b) if !v.better_than(b) => Some(b),
            _ => Some(v),
        })
        .unwrap();
    assert_eq!(&parse(&loose_log["best"]), best);
    // Nothing reaches every goal without a crash in 4 epochs: all count 0 passes, and the
    // choice is the plain order's.
    let (strict, _, strict_log) = run("strict", Some("{ goal_rate = 1.0, crash_rate = 0.0 }"));
    let strict_best = parse(&strict_log["best"]);
    assert_eq!(strict_best.passed, Some(0));
    assert_eq!(
        Validation {
            passed: None,
            ..strict_best
        },
        parse(&plain_log["best"])
    );
    let policy = |dir: &Path| -> serde_json::Value {
        serde_json::from_slice::<serde_json::Value>(&read(&dir.join("best_checkpoint.json")))
            .unwrap()["policy"]
            .clone()
    };
    assert!(
        policy(&strict) == policy(&plain),
        "the best policies differ"
    );
    // A resume with another criterion is refused, the log kept.
    let before = read(&loose.join("validation.json"));
    let o = cppo(&[
        "train",
        "--resume",
        s(&loose.join("checkpoint.json")),
        "--set",
        "train.epochs=5",
        "--set",
        "train.eval_pass.goal_rate=0.5",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("train.eval_pass"),
        "{}",
        text(&o.stderr)
    );
    assert_eq!(read(&loose.join("validation.json")), before);
    // Bad values, named.
    let bad = dir.path().join("bad");
    let bad_train = |sets: &[&str], needles: &[&str]| {
        let mut args = vec!["train", "--config", s(&cfg), "--out", s(&bad), "--quiet"];
        for set in sets {
            args.extend(["--set", set]);
        }
        expect_error(&args, &bad, needles);
    };
    bad_train(
        &["train.eval_every=1", "train.eval_pass.goal_rate=1.5"],
        &["train.eval_pass.goal_rate", "1.5", "[0, 1]"],
    );
    bad_train(
        &["train.eval_pass.crash_rate=0.02"],
        &["train.eval_pass", "train.eval_every = 0"],
    );
}

// ---------------------------------------------------------------------------------------------
// 5. Bad inputs.

/// Runs `cppo args...`, expects exit code 1, one `error: ` line containing every needle, and
/// nothing written into `out`.
fn expect_error(args: &[&str], out: &Path, needles: &[&str]) {
    expect_error_code(args, out, needles, 1);
}

/// [`expect_error`] with another exit code (2 for usage errors).
fn expect_error_code(args: &[&str], out: &Path, needles: &[&str], code: i32) {
    let o = cppo(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{args:?}: stderr {err:?}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: expected one line, got {err:?}");
    assert!(lines[0].starts_with("error: "), "{args:?}: {err:?}");
    for n in needles {
        assert!(lines[0].contains(n), "{args:?}: {err:?} lacks {n:?}");
    }
    assert!(
        !out.join("curve.csv").exists(),
        "{args:?} wrote {}",
        out.join("curve.csv").display()
    );
    assert!(!out.exists(), "{args:?} created {}", out.display());
}

#[test]
fn bad_experiments_fail_with_one_line_and_no_output() {
    let (dir, tiny) = tiny_dir();
    let d = dir.path();
    let out = d.join("out");
    let o = s(&out);
    let file = |name: &str, body: &str| -> PathBuf {
        let p = d.join(name);
        write(&p, body);
        p
    };

    // Unreadable --config: missing, a folder.
    let missing = d.join("missing.toml");
    expect_error(
        &["train", "--config", s(&missing), "--out", o],
        &out,
        &["missing.toml"],
    );
    let folder = d.join("a-folder.toml");
    std::fs::create_dir(&folder).unwrap();
    expect_error(
        &["train", "--config", s(&folder), "--out", o],
        &out,
        &["a-folder.toml"],
    );

    // TOML syntax error.
    let p = file("syntax.toml", "seed = 1\n[train\nepochs = 2\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &["syntax.toml", "line 2", "column"],
    );

    // Unknown keys, in the file (top level and nested) and in --set.
    let p = file("unknown.toml", "seed = 1\n[train]\nepochz = 2\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &[
            "unknown.toml",
            "epochz",
            "expected one of",
            "`epochs`",
            "`num_envs`",
        ],
    );
    let p = file("unknown_top.toml", "sed = 1\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &[
            "unknown_top.toml",
            "sed",
            "`seed`",
            "`train`",
            "`algo`",
            "`env`",
        ],
    );
    let p = file("unknown_nested.toml", "[algo.lagrange]\nkq = 1.0\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &["unknown_nested.toml", "kq", "`kp`"],
    );
    expect_error(
        &[
            "train",
            "--config",
            s(&tiny),
            "--out",
            o,
            "--set",
            "train.bogus=3",
        ],
        &out,
        &["train.bogus", "bogus", "`epochs`"],
    );

    // Wrong types.
    let p = file("type.toml", "[train]\nepochs = \"ten\"\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &["type.toml", "line 2", "\"ten\""],
    );
    expect_error(
        &[
            "train",
            "--config",
            s(&tiny),
            "--out",
            o,
            "--set",
            "train.epochs=ten",
        ],
        &out,
        &["train.epochs", "ten"],
    );

    // Out of range, by --set and in the file.
    for (set, key) in [
        ("algo.pi_lr=-1", "algo.pi_lr"),
        ("train.epochs=0", "train.epochs"),
        ("algo.cost_limit.value=0", "algo.cost_limit.value"),
        ("algo.gamma=nan", "algo.gamma"),
        ("algo.minibatch_size=512", "algo.minibatch_size"),
        ("train.eval_episodes=0", "train.eval_episodes"),
    ] {
        expect_error(
            &["train", "--config", s(&tiny), "--out", o, "--set", set],
            &out,
            &[key],
        );
    }
    let p = file("nan.toml", "[algo]\ngamma = nan\n");
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &["nan.toml", "algo.gamma"],
    );
    let p = file(
        "multiple.toml",
        "[train]\nsteps_per_epoch = 100\nnum_envs = 16\n",
    );
    expect_error(
        &["train", "--config", s(&p), "--out", o],
        &out,
        &["multiple.toml", "train.steps_per_epoch", "multiple"],
    );

    // A --set without '=' (rejected before anything is read).
    expect_error(
        &[
            "train",
            "--config",
            s(&tiny),
            "--out",
            o,
            "--set",
            "train.epochs",
        ],
        &out,
        &["train.epochs", "key.path=value"],
    );

    // No config at all: a usage error, exit 2 (issue 11, case 14).
    expect_error_code(&["train", "--out", o], &out, &["--config"], 2);

    // An --out under a regular file.
    let regular = d.join("regular");
    write(&regular, "not a folder");
    let under = regular.join("run");
    expect_error(
        &["train", "--config", s(&tiny), "--out", s(&under)],
        &under,
        &["regular"],
    );
    assert_eq!(read(&regular), b"not a folder");
}

#[test]
fn bad_checkpoints_fail_with_one_line_and_no_output() {
    let run = shared_run();
    let good = read(&run.join("checkpoint.json"));
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out");
    let o = s(&out);
    let resume = |ckpt: &Path, needles: &[&str]| {
        expect_error(
            &["train", "--resume", s(ckpt), "--out", o, "--quiet"],
            &out,
            needles,
        );
    };

    // Missing.
    let missing = d.join("nowhere").join("checkpoint.json");
    resume(&missing, &["nowhere"]);
    let o1 = cppo(&["train", "--resume", s(&missing), "--out", o]);
    let err = text(&o1.stderr);
    let first = err.find("No such file").unwrap_or(0);
    assert!(
        err[first + 1..].find("No such file").is_none(),
        "the cause is repeated: {err:?}"
    );

    // Truncated.
    let p = d.join("truncated.json");
    std::fs::write(&p, &good[..good.len() / 2]).unwrap();
    resume(&p, &["truncated.json"]);

    // Not JSON.
    let p = d.join("garbage.json");
    std::fs::write(&p, b"\x00\x01 not json").unwrap();
    resume(&p, &["garbage.json"]);

    // A policy-only model file (no trainer state).
    let mut v: serde_json::Value = serde_json::from_slice(&good).unwrap();
    v["extra"] = serde_json::json!({});
    let p = d.join("policy_only.json");
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    resume(&p, &["policy_only.json", "trainer state"]);

    // Damaged trainer state.
    let mut v: serde_json::Value = serde_json::from_slice(&good).unwrap();
    v["extra"]["trainer"]["epoch"] = serde_json::json!("two");
    let p = d.join("bad_state.json");
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    resume(&p, &["bad_state.json", "trainer state"]);

    // A network of the wrong shape.
    let mut v: serde_json::Value = serde_json::from_slice(&good).unwrap();
    v["policy"]["log_std"] = serde_json::json!([0.0]);
    let p = d.join("bad_shape.json");
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    resume(&p, &["bad_shape.json"]);

    // A good checkpoint, but resumed into a folder without its curve.
    resume(&run.join("checkpoint.json"), &["curve.csv", "epoch 2"]);

    // A good checkpoint with a changed experiment.
    expect_error(
        &[
            "train",
            "--resume",
            s(&run.join("checkpoint.json")),
            "--out",
            o,
            "--set",
            "algo.pi_lr=0.001",
        ],
        &out,
        &["checkpoint.json", "differs"],
    );
    // The shared run is untouched.
    assert_eq!(read(&run.join("checkpoint.json")), good);
}

#[test]
fn resume_rejects_overflowing_counters() {
    // A checkpoint whose counters are at their maximum must be refused with an error, not
    // panic on the first `+= 1` (debug builds) or wrap around (release builds).
    let run = shared_run();
    let good: serde_json::Value =
        serde_json::from_slice(&read(&run.join("checkpoint.json"))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (name, field) in [
        ("env_steps", &["env_steps"][..]),
        ("adam_t", &["pi_opt", "t"][..]),
        ("multiplier_updates", &["multiplier", "updates"][..]),
    ] {
        let folder = dir.path().join(name);
        std::fs::create_dir(&folder).unwrap();
        std::fs::copy(run.join("curve.csv"), folder.join("curve.csv")).unwrap();
        let mut v = good.clone();
        let mut node = &mut v["extra"]["trainer"];
        for f in field {
            node = &mut node[*f];
        }
        *node = serde_json::json!(u64::MAX);
        let ckpt = folder.join("checkpoint.json");
        std::fs::write(&ckpt, serde_json::to_vec(&v).unwrap()).unwrap();
        let o = cppo(&[
            "train",
            "--resume",
            s(&ckpt),
            "--set",
            "train.epochs=3",
            "--quiet",
        ]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name} = u64::MAX: {err}");
        assert_eq!(err.lines().count(), 1, "{name}: {err}");
        assert!(
            err.starts_with("error: ") && err.contains("checkpoint.json"),
            "{name}: {err}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// 6. Compare.

const COMPARE: &str = r#"seeds = [0, 1]
eval_episodes = 3
table_last_epochs = 2

[set]
"train.epochs" = 2
"train.steps_per_epoch" = 256
"train.num_envs" = 4
"train.wall_clock" = false
"algo.minibatch_size" = 64
"algo.hidden" = [16, 16]
"env.scenario" = "crossing"

[[variants]]
name = "ppo"
set = { "algo.kind" = "ppo" }

[[variants]]
name = "cppo"
set = { "algo.kind" = "cppo" }
"#;

#[test]
fn compare_writes_tables_and_plots_independent_of_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny-compare.toml");
    write(&cfg, COMPARE);
    let outs: Vec<PathBuf> = ["jobs1", "jobs2"]
        .iter()
        .map(|n| dir.path().join(n))
        .collect();
    for (out, jobs) in outs.iter().zip(["1", "2"]) {
        let o = cppo(&[
            "compare",
            "--config",
            s(&cfg),
            "--out",
            s(out),
            "--jobs",
            jobs,
            "--quiet",
        ]);
        assert!(
            o.status.success(),
            "compare --jobs {jobs}: {}",
            text(&o.stderr)
        );
        assert!(text(&o.stdout).contains("# Compare"), "{}", text(&o.stdout));
        for f in [
            "summary.md",
            "summary.csv",
            "curves.csv",
            "evals.csv",
            "curves.svg",
        ] {
            let p = out.join(f);
            assert!(
                p.is_file() && !read(&p).is_empty(),
                "{} missing",
                p.display()
            );
        }
        for v in ["ppo", "cppo"] {
            for seed in [0, 1] {
                let run = out.join("runs").join(v).join(format!("seed{seed}"));
                assert!(run.join("checkpoint.json").is_file(), "{}", run.display());
            }
        }
        let md = text(&read(&out.join("summary.md")));
        for row in [
            "| ppo (deterministic) |",
            "| ppo (stochastic) |",
            "| cppo (deterministic) |",
            "| cppo (stochastic) |",
        ] {
            assert!(md.contains(row), "{row} missing: {md}");
        }
        assert!(
            md.contains("over-limit rate") && md.contains("crash rate"),
            "{md}"
        );
        assert!(md.contains("| variant |"), "{md}");
        assert!(md.contains("2 variants × 2 seeds"), "{md}");
        let curves = text(&read(&out.join("curves.csv")));
        let mut header = vec!["variant".to_string(), "seed".to_string()];
        header.extend(curve_columns().unwrap());
        assert_eq!(curves.lines().next(), Some(header.join(",").as_str()));
        assert_eq!(curves.lines().count(), 1 + 2 * 2 * 2, "{curves}");
        // One row per run and policy (deterministic, stochastic).
        let evals = text(&read(&out.join("evals.csv")));
        assert_eq!(evals.lines().count(), 1 + 2 * 4, "{evals}");
        assert!(evals.lines().next().unwrap().contains("over_limit_rate"));
        assert!(text(&read(&out.join("curves.svg"))).contains("<svg"));
    }
    for f in ["summary.csv", "curves.csv", "evals.csv"] {
        assert!(
            read(&outs[0].join(f)) == read(&outs[1].join(f)),
            "{f} differs between --jobs 1 and --jobs 2"
        );
    }
    // summary.md differs only in the wall time line (it names the thread count).
    let strip = |p: &Path| -> Vec<String> {
        text(&read(&p.join("summary.md")))
            .lines()
            .filter(|l| !l.contains("Wall time"))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(strip(&outs[0]), strip(&outs[1]));
}

#[test]
fn bad_compare_files_fail_before_running() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out");
    for (name, body, needles) in [
        (
            "no_variants.toml",
            "seeds = [0]\n",
            &["no_variants.toml", "variants"][..],
        ),
        (
            "bad_key.toml",
            "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"algo.pi_lr\" = -1.0 }\n",
            &["bad_key.toml", "algo.pi_lr"][..],
        ),
        (
            "unknown.toml",
            "seedz = [0]\n",
            &["unknown.toml", "seedz", "`seeds`"][..],
        ),
        (
            "twice.toml",
            "seeds = [0]\n[[variants]]\nname = \"a\"\n[[variants]]\nname = \"a\"\n",
            &["twice.toml", "twice"][..],
        ),
    ] {
        let p = d.join(name);
        write(&p, body);
        expect_error(
            &["compare", "--config", s(&p), "--out", s(&out)],
            &out,
            needles,
        );
    }
}

// ---------------------------------------------------------------------------------------------
// 7. Fuzz: the loaders never panic.

/// `text` with the value of one random `key = value` line (or `"key": value` line) replaced
/// by a token.
fn replace_value(rng: &mut ChaCha8Rng, text: &[u8], tokens: &[&str]) -> Vec<u8> {
    let mut lines: Vec<Vec<u8>> = text.split(|&c| c == b'\n').map(<[u8]>::to_vec).collect();
    let assignments: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].windows(3).any(|w| w == b" = " || w == b"\": "))
        .collect();
    if !assignments.is_empty() {
        let i = assignments[rng.random_range(0..assignments.len())];
        let line = &lines[i];
        let at = line
            .windows(2)
            .position(|w| w == b"= " || w == b": ")
            .expect("an assignment");
        let mut l = line[..at + 2].to_vec();
        l.extend_from_slice(tokens[rng.random_range(0..tokens.len())].as_bytes());
        if line.ends_with(b",") {
            l.push(b',');
        }
        lines[i] = l;
    }
    lines.join(&b'\n')
}

/// A random mutation of `text` (bytes, lines or whole tokens).
fn mutate(rng: &mut ChaCha8Rng, text: &[u8], tokens: &[&str]) -> Vec<u8> {
    let mut b = text.to_vec();
    let rounds = rng.random_range(1..=3);
    for _ in 0..rounds {
        let len = b.len().max(1);
        match rng.random_range(0..10) {
            0 => {
                // Flip a byte.
                if !b.is_empty() {
                    let i = rng.random_range(0..b.len());
                    b[i] = rng.random();
                }
            }
            1 => {
                // Truncate.
                b.truncate(rng.random_range(0..len));
            }
            2 => {
                // Delete a range.
                let i = rng.random_range(0..len);
                let j = (i + rng.random_range(1..64)).min(b.len());
                if i < j {
                    b.drain(i..j);
                }
            }
            3 => {
                // Duplicate a range.
                let i = rng.random_range(0..len);
                let j = (i + rng.random_range(1..64)).min(b.len());
                if i < j {
                    let chunk = b[i..j].to_vec();
                    let k = rng.random_range(0..=b.len());
                    b.splice(k..k, chunk);
                }
            }
            4 | 5 => {
                // Insert a token.
                let t = tokens[rng.random_range(0..tokens.len())].as_bytes();
                let k = rng.random_range(0..=b.len());
                b.splice(k..k, t.iter().copied());
            }
            6 => {
                // Replace a number-like run with a token.
                if !b.is_empty() {
                    let i = rng.random_range(0..b.len());
                    let mut j = i;
                    while j < b.len() && (b[j].is_ascii_digit() || b"-+.eE".contains(&b[j])) {
                        j += 1;
                    }
                    let t = tokens[rng.random_range(0..tokens.len())].as_bytes();
                    b.splice(i..j.max(i + 1).min(b.len()), t.iter().copied());
                }
            }
            7 | 8 => b = replace_value(rng, &b, tokens),
            _ => {
                // Swap two lines.
                let mut lines: Vec<Vec<u8>> =
                    b.split(|&c| c == b'\n').map(<[u8]>::to_vec).collect();
                if lines.len() > 1 {
                    let i = rng.random_range(0..lines.len());
                    let j = rng.random_range(0..lines.len());
                    lines.swap(i, j);
                }
                b = lines.join(&b'\n');
            }
        }
    }
    b
}

const TOML_TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "1e999",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "99999999999999999999",
    "\"\"",
    "\"pid\"",
    "[]",
    "[0]",
    "[4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096]",
    "{}",
    "true",
    "=",
    "[",
    "]",
    "[[x]]",
    "\n[train]\n",
    "\n[algo.lagrange]\nrule = \"pid\"\n",
    "\n[env]\nscenario = \"random\"\n",
    "\nnum_envs = 0\n",
    "\nsteps_per_epoch = 0\n",
    "\"\u{feff}\"",
    "\u{0}",
    "é",
];

/// Well-formed TOML values, so that a replaced value reaches deserialisation and validation.
const TOML_VALUES: &[&str] = &[
    "0",
    "1",
    "2",
    "-1",
    "0.5",
    "0.999",
    "1.5",
    "1e-9",
    "1e308",
    "nan",
    "inf",
    "-inf",
    "3",
    "16",
    "100",
    "4096",
    "5000",
    "100000",
    "true",
    "false",
    "\"pid\"",
    "\"fixed\"",
    "\"episode\"",
    "\"step\"",
    "\"random\"",
    "\"custom\"",
    "[]",
    "[1]",
    "[64, 64]",
    "[0.0, 0.0, 1.0]",
];

/// The tiny experiment with every key written out.
fn reference_experiment() -> String {
    let cfg: ExperimentConfig = toml::from_str(TINY).unwrap();
    toml::to_string(&cfg).unwrap()
}

#[test]
fn fuzz_experiment_loader_never_panics() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0c00_f1e5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fuzz.toml");
    let base = reference_experiment();
    let keys = [
        "seed",
        "train.epochs",
        "train.num_envs",
        "train.steps_per_epoch",
        "algo.minibatch_size",
        "algo.hidden",
        "algo.gamma",
        "algo.cost_limit.value",
        "algo.cost_limit.per",
        "algo.lagrange.rule",
        "algo.lagrange.kp",
        "env.scenario",
        "env.ctrl_hz",
        "env.pyb_hz",
        "env.termination.episode_s",
        "env",
        "algo",
        "x.y.z",
    ];
    let (mut ok, mut invalid, mut err) = (0, 0, 0);
    for case in 0..400 {
        let bytes: Vec<u8> = match case % 5 {
            0 => (0..rng.random_range(0..200))
                .map(|_| rng.random())
                .collect(),
            1 | 2 => mutate(&mut rng, base.as_bytes(), TOML_TOKENS),
            _ => replace_value(&mut rng, base.as_bytes(), TOML_VALUES),
        };
        std::fs::write(&path, &bytes).unwrap();
        let mut overrides = Vec::new();
        for _ in 0..rng.random_range(0..3) / 2 {
            let k = keys[rng.random_range(0..keys.len())];
            let v = TOML_TOKENS[rng.random_range(0..TOML_TOKENS.len())];
            if v.contains('\n') {
                continue; // not something a command line passes
            }
            if let Ok(o) = cppo_cli::experiment::parse_override(&format!("{k}={v}")) {
                overrides.push(o);
            }
        }
        let r = std::panic::catch_unwind(|| {
            cppo_cli::experiment::load_experiment(Some(&path), &overrides).map(|c| c.validate())
        });
        match r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                let msg = format!("{e:#}");
                assert!(!msg.contains('\n'), "case {case}: multi-line error {msg:?}");
                if msg.contains("invalid setting") {
                    invalid += 1;
                } else {
                    err += 1;
                }
            }
            Err(_) => panic!(
                "case {case}: load_experiment panicked on {:?} with {:?}",
                String::from_utf8_lossy(&bytes),
                overrides.iter().map(|o| &o.text).collect::<Vec<_>>()
            ),
        }
    }
    // The mutations reach every outcome: loaded, rejected by validation, rejected by the parser.
    eprintln!("experiment fuzz: {ok} loaded, {invalid} invalid, {err} unreadable");
    assert!(
        ok > 10 && invalid > 10 && err > 10,
        "ok {ok}, invalid {invalid}, err {err}"
    );
}

const JSON_TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "1e999",
    "-1e999",
    "NaN",
    "null",
    "true",
    "\"\"",
    "\"x\"",
    "[]",
    "[[]]",
    "{}",
    "18446744073709551616",
    "4294967296",
    ",",
    ":",
    "\"format_version\": 2,",
    "\"trainer\": {},",
];

/// A random structural change of a JSON value: replace a node, drop a key or an element.
fn mutate_json(rng: &mut ChaCha8Rng, v: &mut serde_json::Value, depth: usize) {
    use serde_json::{json, Value};
    let replace = depth > 0 && rng.random_range(0..12) == 0;
    if let (false, Value::Number(n)) = (replace, &*v) {
        if rng.random_bool(0.7) {
            // Another number: the structure stays valid, the value may not be.
            *v = if let Some(u) = n.as_u64() {
                match rng.random_range(0..5) {
                    0 => json!(0),
                    1 => json!(u + 1),
                    2 => json!(u.saturating_mul(1000)),
                    3 => json!(u64::MAX),
                    _ => json!(-1),
                }
            } else {
                let x = n.as_f64().unwrap_or(0.0);
                match rng.random_range(0..5) {
                    0 => json!(-x),
                    1 => json!(x * 1e6),
                    2 => json!(x + 1.0),
                    3 => json!(0.0),
                    _ => json!(f64::MAX),
                }
            };
            return;
        }
    }
    if replace || !(v.is_object() || v.is_array()) {
        *v = match rng.random_range(0..10) {
            0 => json!(null),
            1 => json!(-1),
            2 => json!(0),
            3 => json!(1e300),
            4 => json!(u64::MAX),
            5 => json!("x"),
            6 => json!([]),
            7 => json!({}),
            8 => json!([1.0, 2.0]),
            _ => match v {
                Value::Number(n) => json!(n.as_f64().unwrap_or(0.0) * 2.0 + 1.0),
                Value::Bool(b) => json!(!*b),
                _ => json!(true),
            },
        };
        return;
    }
    match v {
        Value::Object(map) => {
            if map.is_empty() {
                return;
            }
            let keys: Vec<String> = map.keys().cloned().collect();
            let k = &keys[rng.random_range(0..keys.len())];
            if rng.random_range(0..8) == 0 {
                map.remove(k);
            } else if k == "config_toml" && rng.random_bool(0.5) {
                let t = map[k].as_str().unwrap_or("").to_string();
                let m = mutate(rng, t.as_bytes(), TOML_TOKENS);
                map[k] = json!(String::from_utf8_lossy(&m));
            } else {
                mutate_json(rng, map.get_mut(k).unwrap(), depth + 1);
            }
        }
        Value::Array(a) => {
            if a.is_empty() {
                return;
            }
            let i = rng.random_range(0..a.len());
            match rng.random_range(0..8) {
                0 => {
                    a.remove(i);
                }
                1 => {
                    let x = a[i].clone();
                    a.push(x);
                }
                _ => mutate_json(rng, &mut a[i], depth + 1),
            }
        }
        _ => unreachable!(),
    }
}

/// A small valid checkpoint, made in process.
fn small_checkpoint() -> (ExperimentConfig, String) {
    let mut cfg: ExperimentConfig = toml::from_str(TINY).unwrap();
    cfg.train.epochs = 1;
    cfg.train.steps_per_epoch = 32;
    cfg.train.num_envs = 2;
    cfg.algo.minibatch_size = 16;
    cfg.algo.update_epochs = 2;
    cfg.algo.hidden = vec![4];
    let mut tr = Trainer::new(cfg.clone()).expect("trainer");
    tr.run_epoch().expect("one epoch");
    let json = tr.to_model_file().unwrap().to_json().unwrap();
    (cfg, json)
}

/// `n` damaged versions of a valid checkpoint: random bytes, byte-level mutations, and
/// structural JSON mutations (replaced, removed or duplicated nodes, a mutated stored config).
fn damaged_checkpoints(good: &str, n: usize, seed: u64) -> Vec<Vec<u8>> {
    let good_value: serde_json::Value = serde_json::from_str(good).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|case| match case % 6 {
            0 => (0..rng.random_range(0..300))
                .map(|_| rng.random())
                .collect(),
            1 | 2 => mutate(&mut rng, good.as_bytes(), JSON_TOKENS),
            _ => {
                let mut v = good_value.clone();
                for _ in 0..rng.random_range(1..=2) {
                    // Half of the time inside the trainer state, which resuming restores.
                    if rng.random_bool(0.5) {
                        mutate_json(&mut rng, &mut v["extra"]["trainer"], 1);
                    } else {
                        mutate_json(&mut rng, &mut v, 0);
                    }
                }
                serde_json::to_vec_pretty(&v).unwrap()
            }
        })
        .collect()
}

/// Keeps an input that made a loader panic (under Cargo's scratch folder for tests).
fn keep_failing_input(name: &str, bytes: &[u8]) -> PathBuf {
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::write(&p, bytes);
    p
}

#[test]
fn fuzz_checkpoint_loader_never_panics() {
    let (cfg, good) = small_checkpoint();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.json");
    let (mut loaded, mut read, mut resumed) = (0, 0, 0);
    for (case, bytes) in damaged_checkpoints(&good, 300, 0xc4ec_4901)
        .iter()
        .enumerate()
    {
        std::fs::write(&path, bytes).unwrap();
        let r = std::panic::catch_unwind(|| {
            let Ok(model) = ModelFile::load(&path) else {
                return (false, false, false);
            };
            let Ok((_, stored)) = Trainer::read_state(&model) else {
                return (true, false, false);
            };
            // Resume only the original, tiny experiment: a mutated one could ask for
            // arbitrarily large networks.
            if stored != cfg {
                return (true, true, false);
            }
            let ok = Trainer::from_checkpoint(&model, stored).is_ok();
            (true, true, ok)
        });
        let Ok((l, r, t)) = r else {
            let p = keep_failing_input("cppo-fuzz-checkpoint-panic.json", bytes);
            panic!(
                "case {case}: the checkpoint loaders panicked on {}",
                p.display()
            );
        };
        loaded += usize::from(l);
        read += usize::from(r);
        resumed += usize::from(t);
    }
    eprintln!("checkpoint fuzz: {loaded} loaded, {read} with a trainer state, {resumed} resumed");
    assert!(
        loaded > 30 && read > 20 && resumed > 10,
        "{loaded} {read} {resumed}"
    );
}

#[test]
fn fuzz_resumed_trainer_never_panics() {
    // A checkpoint that loads and resumes must also train (or fail with an error), as
    // `cppo train --resume` would: one epoch when the run is not done.
    let (cfg, good) = small_checkpoint();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.json");
    let mut trained = 0;
    let good_value: serde_json::Value = serde_json::from_str(&good).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x07e5_00ed);
    let cases: Vec<Vec<u8>> = (0..200)
        .map(|_| {
            let mut v = good_value.clone();
            let state = &mut v["extra"]["trainer"];
            let keys: Vec<String> = state.as_object().unwrap().keys().cloned().collect();
            let k = &keys[rng.random_range(0..keys.len())];
            if k != "config_toml" && k != "version" {
                mutate_json(&mut rng, &mut state[k.as_str()], 1);
            }
            serde_json::to_vec(&v).unwrap()
        })
        .collect();
    for (case, bytes) in cases.iter().enumerate() {
        std::fs::write(&path, bytes).unwrap();
        let r = std::panic::catch_unwind(|| {
            let Ok(model) = ModelFile::load(&path) else {
                return false;
            };
            let Ok((_, stored)) = Trainer::read_state(&model) else {
                return false;
            };
            if stored != cfg {
                return false;
            }
            let mut more = stored;
            more.train.epochs = 2;
            let Ok(mut tr) = Trainer::from_checkpoint(&model, more) else {
                return false;
            };
            if !tr.done() {
                let _ = tr.run_epoch();
            }
            true
        });
        let Ok(t) = r else {
            let p = keep_failing_input("cppo-fuzz-resume-panic.json", bytes);
            panic!("case {case}: a resumed trainer panicked on {}", p.display());
        };
        trained += usize::from(t);
    }
    eprintln!("resume fuzz: {trained} resumed and trained");
    assert!(trained > 50, "only {trained} resumed");
}

// ---------------------------------------------------------------------------------------------
// 8. Issue 11: nothing lost, nothing mixed, nothing silently wrong. One test per case; the
//    device-file cases use a FIFO and symlinks made here, never a system device.

/// A small RPM file: hover-ish commands for two control steps.
fn rpm_file(dir: &Path) -> PathBuf {
    let p = dir.join("rpm.csv");
    write(
        &p,
        "rpm0,rpm1,rpm2,rpm3\n14468,14468,14468,14468\n14468,14468,14468,14468\n",
    );
    p
}

fn mkfifo(p: &Path) {
    let st = Command::new("mkfifo").arg(p).status().expect("mkfifo runs");
    assert!(st.success(), "mkfifo {}", p.display());
}

fn is_fifo(p: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(p).is_ok_and(|m| m.file_type().is_fifo())
}

/// Case 1: `--out` naming a FIFO streams into it; a symlink is followed and stays a link.
#[test]
fn case01_out_writes_through_a_fifo_and_follows_a_symlink() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rpm = rpm_file(d);
    let fifo = d.join("pipe");
    mkfifo(&fifo);
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    let o = cppo(&[
        "simulate",
        "--init",
        "0,0,1",
        "--rpm",
        s(&rpm),
        "--out",
        s(&fifo),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let streamed = reader.join().unwrap();
    assert!(streamed.starts_with("step,t,x,y,z"), "{streamed:?}");
    assert_eq!(streamed.lines().count(), 4);
    assert!(is_fifo(&fifo), "the FIFO was replaced");
    assert_eq!(
        std::fs::read_dir(d).unwrap().count(),
        2,
        "debris beside the FIFO"
    );

    let target = d.join("target.csv");
    write(&target, "old");
    let link = d.join("link.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let o = cppo(&[
        "simulate",
        "--init",
        "0,0,1",
        "--rpm",
        s(&rpm),
        "--out",
        s(&link),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(String::from_utf8(read(&target))
        .unwrap()
        .starts_with("step,"));

    // A dangling link and a folder are refused, never replaced.
    let dangling = d.join("dangling.csv");
    std::os::unix::fs::symlink(d.join("missing.csv"), &dangling).unwrap();
    let o = cppo(&[
        "simulate",
        "--init",
        "0,0,1",
        "--rpm",
        s(&rpm),
        "--out",
        s(&dangling),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("refusing to replace"),
        "{}",
        text(&o.stderr)
    );
    assert!(std::fs::symlink_metadata(&dangling)
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(!d.join("missing.csv").exists());
    let o = cppo(&[
        "simulate",
        "--init",
        "0,0,1",
        "--rpm",
        s(&rpm),
        "--out",
        s(d),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o.stderr).contains("folder"), "{}", text(&o.stderr));
}

/// Case 2: an existing run is refused without --force, --force replaces it (and its eval/),
/// a held lock names its PID, and a refused run leaves the old config.toml alone.
#[test]
fn case02_an_existing_run_folder_is_refused_locked_and_replaced_only_with_force() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    train_ok(&cfg, &out, &[]);
    let config_before = read(&out.join("config.toml"));
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--seed",
        "7",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("already holds a run") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(read(&out.join("config.toml")), config_before);

    // A live holder of the lock: this test process.
    let lock = out.join(".cppo.lock");
    write(&lock, &format!("{}\n", std::process::id()));
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--force",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains(&format!("PID {}", std::process::id())),
        "{err}"
    );
    std::fs::remove_file(&lock).unwrap();

    std::fs::create_dir_all(out.join("eval")).unwrap();
    write(&out.join("eval/eval.json"), "{}");
    train_ok(&cfg, &out, &["--force", "--seed", "7"]);
    assert!(
        !out.join("eval").exists(),
        "the stale eval/ survived --force"
    );
    assert!(text(&read(&out.join("config.toml"))).contains("seed = 7"));
    assert!(!lock.exists(), "the lock outlived the run");

    // A compare folder: the same compare continues (nothing to redo), another one is
    // refused, and --force replaces it without letting a stale run survive.
    let cmp = dir.path().join("cmp.toml");
    write(&cmp, &COMPARE.replace("seeds = [0, 1]", "seeds = [0]"));
    let cout = dir.path().join("cmp");
    let args = ["compare", "--config", s(&cmp), "--out", s(&cout), "--quiet"];
    assert!(cppo(&args).status.success());
    // The report without its wall time (the one line that may differ).
    let report = || {
        let md = text(&read(&cout.join("summary.md")));
        md.split(". ")
            .filter(|l| !l.starts_with("Wall time"))
            .collect::<Vec<_>>()
            .join(". ")
    };
    let summary = report();
    let o = cppo(&args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(report(), summary);
    write(&cmp, &COMPARE.replace("seeds = [0, 1]", "seeds = [1]"));
    let o = cppo(&args);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("already holds a different compare")
            && text(&o.stderr).contains("--force"),
        "{}",
        text(&o.stderr)
    );
    assert!(
        cout.join("runs/ppo/seed0").exists(),
        "a refused compare touched the old runs"
    );
    let stale = cout.join("runs/old-variant/seed9");
    std::fs::create_dir_all(&stale).unwrap();
    let mut forced = args.to_vec();
    forced.push("--force");
    let o = cppo(&forced);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!stale.exists(), "a stale run of an older compare survived");
    assert!(
        !cout.join("runs/ppo/seed0").exists(),
        "the older compare's run survived"
    );
    assert!(cout.join("runs/ppo/seed1/episodes.csv").exists());
    // A train run is not a compare folder.
    let o = cppo(&["compare", "--config", s(&cmp), "--out", s(&out), "--quiet"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("already holds other results"),
        "{}",
        text(&o.stderr)
    );
}

/// Case 3: temporary files of dead writers are cleaned, a failed fresh run leaves nothing,
/// and a full device is reported with the OS error.
#[test]
fn case03_no_debris_after_kills_or_failures() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    train_ok(&cfg, &out, &[]);
    // What a kill -9 between create and rename leaves (PID above Linux's largest).
    let debris = [
        out.join(".checkpoint.json.tmp-4294967295-0"),
        out.join(".curve.csv.tmp-4294967295-3"),
        out.join(".config.toml.tmp4294967295"),
    ];
    for p in &debris {
        write(p, "half");
    }
    let ckpt = out.join("checkpoint.json");
    let o = cppo(&[
        "train",
        "--resume",
        s(&ckpt),
        "--set",
        "train.epochs=3",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    for p in &debris {
        assert!(!p.exists(), "{} survived", p.display());
    }

    // A fresh run that fails before its first checkpoint leaves no folder behind.
    let failed = dir.path().join("failed");
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&failed),
        "--quiet",
        "--set",
        "algo.pi_lr=1e30",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        !failed.exists(),
        "a failed run left {:?}",
        std::fs::read_dir(&failed).map(|d| d.count())
    );

    // The OS error is named as such.
    let o = Command::new(BIN)
        .args(["config", "--print-default"])
        .stdout(
            std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap(),
        )
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("No space left on device"),
        "{}",
        text(&o.stderr)
    );
}

/// Case 4: a diverging run stops with an error naming the epoch; compare marks it failed.
#[test]
fn case04_divergence_stops_the_run_and_fails_the_compare() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--set",
        "algo.pi_lr=1e30",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.starts_with("error: training diverged in epoch 1:"),
        "{err}"
    );
    assert!(
        err.contains("not finite") && err.contains("no checkpoint"),
        "{err}"
    );

    let cmp = dir.path().join("cmp.toml");
    write(
        &cmp,
        &COMPARE.replace("seeds = [0, 1]", "seeds = [0]").replace(
            "set = { \"algo.kind\" = \"cppo\" }",
            "set = { \"algo.kind\" = \"cppo\", \"algo.pi_lr\" = 1e30 }",
        ),
    );
    let cout = dir.path().join("cmp");
    let o = cppo(&["compare", "--config", s(&cmp), "--out", s(&cout), "--quiet"]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("cppo seed 0") && err.contains("diverged"),
        "{err}"
    );
    assert!(!cout.join("summary.md").exists(), "a failed run was ranked");
}

/// Spawns `cppo args`, waits until `ready()` holds, sends `signal`, and returns the output.
fn signal_when(args: &[&str], ready: impl Fn() -> bool, signal: &str) -> Output {
    let mut child = Command::new(BIN)
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Polling for progress, not timing: the deadline only guards against a hang.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while !ready() {
        if child.try_wait().unwrap().is_some() {
            let o = child.wait_with_output().unwrap();
            panic!(
                "cppo ended before it was signalled: {:?} {}",
                o.status,
                text(&o.stderr)
            );
        }
        assert!(std::time::Instant::now() < deadline, "never ready");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let st = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    child.wait_with_output().unwrap()
}

/// Whether any run folder of the compare in `out` has a curve (a run is under way).
fn any_curve(out: &Path) -> bool {
    let Ok(variants) = std::fs::read_dir(out.join("runs")) else {
        return false;
    };
    variants.flatten().any(|v| {
        std::fs::read_dir(v.path())
            .into_iter()
            .flatten()
            .flatten()
            .any(|seed| seed.path().join("curve.csv").exists())
    })
}

/// Case 5: Ctrl-C and SIGTERM stop gracefully with exit 130 and a checkpoint; compare too.
#[test]
fn case05_interrupts_exit_130_after_saving() {
    let (dir, cfg) = tiny_dir();
    for signal in ["-INT", "-TERM"] {
        let out = dir.path().join(format!("run{signal}"));
        let o = signal_when(
            &[
                "train",
                "--config",
                s(&cfg),
                "--out",
                s(&out),
                "--quiet",
                "--set",
                "train.epochs=100000",
            ],
            || out.join("curve.csv").exists(),
            signal,
        );
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(130), "{signal}: {err}");
        assert!(err.contains("stopped after epoch"), "{err}");
        assert!(out.join("checkpoint.json").is_file());
        assert!(!out.join("summary.json").exists());
    }
    let cmp = dir.path().join("cmp.toml");
    write(
        &cmp,
        &COMPARE.replace("\"train.epochs\" = 2", "\"train.epochs\" = 100000"),
    );
    let cout = dir.path().join("cmp");
    let o = signal_when(
        &[
            "compare",
            "--config",
            s(&cmp),
            "--out",
            s(&cout),
            "--quiet",
            "--jobs",
            "1",
        ],
        || any_curve(&cout),
        "-TERM",
    );
    assert_eq!(o.status.code(), Some(130), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("compare stopped"),
        "{}",
        text(&o.stderr)
    );
    assert!(!cout.join("summary.md").exists());
}

/// Case 6: impossible tasks are refused, naming what is impossible.
#[test]
fn case06_impossible_tasks_are_refused() {
    let (dir, tiny) = tiny_dir();
    let d = dir.path();
    let out = d.join("out");
    let o = s(&out);
    let custom = |obstacle: &str| {
        format!(
            "{TINY}\n[env.custom]\nstart = [0.0, 0.0, 1.0]\ngoal = [2.0, 0.0, 1.0]\nobstacles = [{obstacle}]\n"
        )
        .replace("scenario = \"crossing\"", "scenario = \"custom\"")
    };
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "start-inside.toml",
            custom("{ kind = \"sphere\", center = [0.0, 0.0, 1.0], radius = 0.3 }"),
            vec!["custom.start", "inside obstacle 0"],
        ),
        (
            "huge.toml",
            custom("{ kind = \"sphere\", center = [1.0, 0.0, 1.0], radius = 1e300 }"),
            vec!["obstacle 0", "size 1e300"],
        ),
        (
            "inf-centre.toml",
            custom("{ kind = \"sphere\", center = [inf, 0.0, 1.0], radius = 0.2 }"),
            vec!["obstacle 0", "centre coordinate inf"],
        ),
    ];
    for (name, body, needles) in &cases {
        let p = d.join(name);
        write(&p, body);
        expect_error(&["train", "--config", s(&p), "--out", o], &out, needles);
    }
    for (set, needles) in [
        (
            "env.arena.max=[1.5, 3.0, 3.0]",
            vec!["goal", "outside env.arena"],
        ),
        (
            "env.termination.touch_distance=5",
            vec!["touch_distance", "first step"],
        ),
    ] {
        expect_error(
            &["train", "--config", s(&tiny), "--out", o, "--set", set],
            &out,
            &needles,
        );
    }
    expect_error(
        &[
            "train",
            "--config",
            s(&tiny),
            "--out",
            o,
            "--set",
            "env.scenario=random",
            "--set",
            "env.random.min_goal_distance=100",
        ],
        &out,
        &["min_goal_distance", "diagonal"],
    );
}

/// Case 7: absurd RPMs are refused with their line.
#[test]
fn case07_simulate_refuses_rpms_beyond_the_physical_bound() {
    let dir = tempfile::tempdir().unwrap();
    let rpm = dir.path().join("rpm.csv");
    write(&rpm, "rpm0,rpm1,rpm2,rpm3\n1e300,0,0,0\n");
    let out = dir.path().join("out.csv");
    expect_error(
        &[
            "simulate",
            "--init",
            "0,0,1",
            "--rpm",
            s(&rpm),
            "--out",
            s(&out),
        ],
        &out,
        &["line 2", "rpm0", "beyond"],
    );
}

/// Case 8: memory needs beyond the machine are refused with the figure; an endless input
/// (a FIFO fed zeros, like /dev/zero) is refused instead of read whole.
#[test]
fn case08_huge_budgets_and_endless_inputs_are_errors_not_aborts() {
    let (dir, tiny) = tiny_dir();
    let out = dir.path().join("out");
    for sets in [
        vec!["train.steps_per_epoch=1000000000000"],
        vec!["train.num_envs=4096", "train.steps_per_epoch=409600000000"],
    ] {
        let mut args = vec!["train", "--config", s(&tiny), "--out", s(&out)];
        for v in &sets {
            args.extend(["--set", v]);
        }
        expect_error(&args, &out, &["needs about", "this machine has"]);
    }
    let ckpt = shared_run().join("checkpoint.json");
    let eout = dir.path().join("eval");
    expect_error(
        &[
            "eval",
            "--checkpoint",
            s(&ckpt),
            "--episodes",
            "1000000000000",
            "--out",
            s(&eout),
        ],
        &eout,
        &["--episodes 1000000000000", "needs about"],
    );
    let fifo = dir.path().join("zeros");
    mkfifo(&fifo);
    let feeder = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new().write(true).open(fifo).unwrap();
            let zeros = vec![0u8; 1 << 16];
            // Ends when the reader closes the pipe.
            while f.write_all(&zeros).is_ok() {}
        })
    };
    let sim_out = dir.path().join("sim.csv");
    expect_error(
        &[
            "simulate",
            "--init",
            "0,0,1",
            "--rpm",
            s(&fifo),
            "--out",
            s(&sim_out),
        ],
        &sim_out,
        &["longer than"],
    );
    feeder.join().unwrap();
}

/// Case 9: --jobs is capped at the number of runs, and says so.
#[test]
fn case09_jobs_are_capped_at_the_number_of_runs() {
    let dir = tempfile::tempdir().unwrap();
    let cmp = dir.path().join("cmp.toml");
    write(&cmp, &COMPARE.replace("seeds = [0, 1]", "seeds = [0]"));
    let out = dir.path().join("cmp");
    let o = cppo(&[
        "compare",
        "--config",
        s(&cmp),
        "--out",
        s(&out),
        "--quiet",
        "--jobs",
        "30000",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("--jobs 30000: capped at 2"),
        "{}",
        text(&o.stderr)
    );
    assert!(text(&read(&out.join("summary.md"))).contains("on 2 threads"));
    // The singular, as `--jobs 1` reports it.
    assert_eq!(cppo_cli::compare::threads(1), "1 thread");
    assert_eq!(cppo_cli::compare::threads(3), "3 threads");
    let help = text(&cppo(&["compare", "--help"]).stdout);
    assert!(help.contains("one per core"), "{help}");
}

/// Case 10: a closed stdout ends quietly; a full one is an error line.
#[test]
fn case10_closed_stdout_is_quiet_and_a_full_one_is_an_error() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    let script = format!(
        "'{BIN}' train --config '{}' --out '{}' --quiet | true; echo \"status=${{PIPESTATUS[0]}}\"",
        s(&cfg),
        s(&out)
    );
    let o = Command::new("bash").args(["-c", &script]).output().unwrap();
    let err = text(&o.stderr);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
    assert!(
        text(&o.stdout).contains("status=0"),
        "{}{err}",
        text(&o.stdout)
    );
    assert!(out.join("summary.json").is_file());

    let out2 = dir.path().join("run2");
    let o = Command::new(BIN)
        .args(["train", "--config", s(&cfg), "--out", s(&out2), "--quiet"])
        .stdout(
            std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap(),
        )
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.starts_with("error: ") && err.contains("No space left on device"),
        "{err}"
    );
}

/// Case 11: seeds are u64 everywhere, 2^64 − 1 included, and a resume reads them back.
#[test]
fn case11_seeds_above_2_pow_63_work() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("run");
    train_ok(&cfg, &out, &["--seed", "18446744073709551615"]);
    let config = text(&read(&out.join("config.toml")));
    assert!(
        config.contains("seed = \"18446744073709551615\""),
        "{config}"
    );
    let o = cppo(&[
        "train",
        "--resume",
        s(&out.join("checkpoint.json")),
        "--set",
        "train.epochs=3",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let loaded =
        cppo_cli::experiment::load_experiment(Some(&out.join("config.toml")), &[]).unwrap();
    assert_eq!(loaded.seed, u64::MAX);
}

/// Case 12: [env.arena] and [env.random.region] may give one corner.
#[test]
fn case12_partial_arena_tables_take_the_other_corner_from_the_default() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("partial.toml");
    write(
        &p,
        &format!("{TINY}\n[env.arena]\nmin = [-2.5, -3.0, -1.0]\n\n[env.random.region]\nmax = [1.0, 1.0, 1.5]\n"),
    );
    let cfg = cppo_cli::experiment::load_experiment(Some(&p), &[]).unwrap();
    let default = ExperimentConfig::default();
    assert_eq!(cfg.env.arena.min, [-2.5, -3.0, -1.0]);
    assert_eq!(cfg.env.arena.max, default.env.arena.max);
    assert_eq!(cfg.env.random.region.min, default.env.random.region.min);
    assert_eq!(cfg.env.random.region.max, [1.0, 1.0, 1.5]);
}

/// Case 13: a huge value gives a short error line.
#[test]
fn case13_error_lines_cut_long_values() {
    let (dir, _) = tiny_dir();
    let p = dir.path().join("long.toml");
    let long = "x".repeat(5_000_000);
    write(
        &p,
        &TINY.replace("scenario = \"crossing\"", &format!("scenario = \"{long}\"")),
    );
    let out = dir.path().join("out");
    let o = cppo(&["train", "--config", s(&p), "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(err.len() < 1200, "an error line of {} bytes", err.len());
    assert!(err.contains("bytes in all"), "{err}");
    let set = format!("algo.kind={}", "y".repeat(100_000));
    let o = cppo(&["train", "--config", s(&p), "--out", s(&out), "--set", &set]);
    assert!(text(&o.stderr).len() < 1200);
}

/// Case 14: usage errors exit 2, the resume mismatch names the keys, help and docs say what
/// is true, runs/ is ignored by git.
#[test]
fn case14_messages_and_docs() {
    let (dir, cfg) = tiny_dir();
    let out = dir.path().join("out");
    expect_error_code(&["train", "--quiet"], &out, &["--config"], 2);
    let o = cppo(&[
        "train",
        "--resume",
        s(&shared_run().join("checkpoint.json")),
        "--out",
        s(&out),
        "--set",
        "algo.gamma=0.5",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("algo.gamma (checkpoint 0.99, now 0.5)"),
        "{err}"
    );
    let _ = cfg;

    let eval_help = text(&cppo(&["eval", "--help"]).stdout);
    assert!(
        eval_help.contains("policy-only model file has none"),
        "{eval_help}"
    );
    let compare_help = text(&cppo(&["compare", "--help"]).stdout);
    assert!(!compare_help.contains("[default: 0]"), "{compare_help}");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let reference = std::fs::read_to_string(root.join("configs/compare-reference.toml")).unwrap();
    for key in [
        "base",
        "set",
        "seeds",
        "eval_episodes",
        "eval_seed",
        "table_last_epochs",
        "baseline",
        "[[variants]]",
        "name",
    ] {
        assert!(
            reference.contains(key),
            "compare-reference.toml does not document {key}"
        );
    }
    let (spec, runs) =
        cppo_cli::compare::resolve_runs(&root.join("configs/compare-reference.toml"), &out)
            .unwrap();
    assert_eq!(runs.len(), spec.variants.len() * spec.seeds.len());
    let ignore = std::fs::read_to_string(root.join(".gitignore")).unwrap();
    assert!(ignore.lines().any(|l| l == "/runs/"), "{ignore}");
}

/// Case 1 for `cppo export` (its own all-or-nothing writer): a FIFO among the targets is
/// refused before anything is written and stays a FIFO; a symlink is followed.
#[test]
fn case01_export_never_replaces_a_non_regular_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("export");
    std::fs::create_dir_all(&out).unwrap();
    let fifo = out.join("cppo_policy.json");
    mkfifo(&fifo);
    let ckpt = shared_run().join("checkpoint.json");
    let args = [
        "export",
        "--checkpoint",
        s(&ckpt),
        "--format",
        "json",
        "--out",
        s(&out),
    ];
    let o = cppo(&args);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("refusing to replace"),
        "{}",
        text(&o.stderr)
    );
    assert!(is_fifo(&fifo), "the FIFO was replaced");
    std::fs::remove_file(&fifo).unwrap();
    let target = dir.path().join("elsewhere.json");
    write(&target, "old");
    std::os::unix::fs::symlink(&target, &fifo).unwrap();
    let o = cppo(&args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(text(&read(&target)).contains("\"policy\""));
}

/// Case 14: the grey outline of trajectories.svg has a legend entry saying what it is.
#[test]
fn case14_trajectory_plot_labels_its_grey_outline() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let ckpt = shared_run().join("checkpoint.json");
    let o = cppo(&[
        "eval",
        "--checkpoint",
        s(&ckpt),
        "--episodes",
        "1",
        "--deterministic",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let svg = text(&read(&out.join("trajectories.svg")));
    assert!(svg.contains("layout + 0.3 m"), "the outline is unlabelled");
}

/// The seeds of the compare-file corpus: the issue's cases and edge values.
const COMPARE_CORPUS: &[&str] = &[
    "seeds = [18446744073709551615]\n[[variants]]\nname = \"a\"\n",
    "seeds = [-1]\n[[variants]]\nname = \"a\"\n",
    "seeds = []\n[[variants]]\nname = \"a\"\n",
    "seeds = [0, 0]\n[[variants]]\nname = \"a\"\n",
    "seeds = [0]\n",
    "seeds = [0]\n[[variants]]\nname = \"../up\"\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\n[[variants]]\nname = \"a\"\n",
    "seeds = [0]\nbaseline = \"nope\"\n[[variants]]\nname = \"a\"\n",
    "seeds = [0]\nbase = \"missing.toml\"\n[[variants]]\nname = \"a\"\n",
    "seeds = [0]\neval_episodes = 0\n[[variants]]\nname = \"a\"\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"algo.pi_lr\" = 1e30 }\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"train.steps_per_epoch\" = 1000000000000 }\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"env.termination.touch_distance\" = 5 }\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"env.custom.obstacles\" = [] , \"env.scenario\" = \"custom\" }\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"env.random.min_goal_distance\" = 100, \"env.scenario\" = \"random\" }\n",
    "seeds = [0]\n[[variants]]\nname = \"a\"\nset = { \"x.y\" = 1 }\n",
    "seeds = [0]\nunknown = 1\n[[variants]]\nname = \"a\"\n",
];

#[test]
fn fuzz_compare_file_never_panics() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xc0_3a2e);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fuzz-compare.toml");
    let out = dir.path().join("out");
    let long_name = format!(
        "seeds = [0]\n[[variants]]\nname = \"{}\"\n",
        "v".repeat(100_000)
    );
    let mut corpus: Vec<String> = COMPARE_CORPUS.iter().map(|c| c.to_string()).collect();
    corpus.push(long_name);
    corpus.push(COMPARE.to_string());
    let (mut ok, mut err) = (0, 0);
    for case in 0..300 {
        let bytes: Vec<u8> = if case < corpus.len() {
            corpus[case].clone().into_bytes()
        } else {
            let seed = &corpus[rng.random_range(0..corpus.len())];
            match case % 3 {
                0 => mutate(&mut rng, seed.as_bytes(), TOML_TOKENS),
                1 => replace_value(&mut rng, COMPARE.as_bytes(), TOML_VALUES),
                _ => mutate(&mut rng, COMPARE.as_bytes(), TOML_TOKENS),
            }
        };
        std::fs::write(&path, &bytes).unwrap();
        let r = std::panic::catch_unwind(|| {
            cppo_cli::compare::resolve_runs(&path, &out).and_then(|(_, runs)| {
                for r in &runs {
                    cppo_cli::train::check_run_memory(&r.cfg)?;
                }
                Ok(runs.len())
            })
        });
        match r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                let msg = cppo_cli::outcome::shorten_message(&format!("{e:#}"));
                assert!(!msg.contains('\n'), "case {case}: multi-line error {msg:?}");
                assert!(
                    msg.len() < 2000,
                    "case {case}: {} bytes of error",
                    msg.len()
                );
                err += 1;
            }
            Err(_) => panic!(
                "case {case}: resolve_runs panicked on {:?}",
                String::from_utf8_lossy(&bytes)
            ),
        }
    }
    eprintln!("compare fuzz: {ok} resolved, {err} refused");
    assert!(ok > 10 && err > 10, "ok {ok}, err {err}");
}

#[test]
fn fuzz_replay_csv_never_panics() {
    use cppo_cli::args::SimulateArgs;
    use cppo_cli::simulate::run;
    let mut rng = ChaCha8Rng::seed_from_u64(0x4e_91a7);
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.csv");
    let out = dir.path().join("out.csv");
    let reference = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../dynamics/tests/data/gpd/a_hover_pyb_ctrl30.csv"),
    )
    .unwrap();
    // The header, the initial state and a few commands.
    let base: String = reference
        .lines()
        .take(6)
        .map(|l| format!("{l}\n"))
        .collect();
    let header = base.lines().next().unwrap().to_string();
    let row = base.lines().nth(1).unwrap().to_string();
    let with_rpm = |v: &str| {
        let cols: Vec<&str> = header.split(',').collect();
        let cells: Vec<String> = row
            .split(',')
            .zip(&cols)
            .map(|(c, name)| {
                if name.starts_with("rpm") {
                    v.to_string()
                } else {
                    c.to_string()
                }
            })
            .collect();
        format!("{header}\n{row}\n{}\n", cells.join(","))
    };
    let mut corpus: Vec<String> = vec![
        base.clone(),
        with_rpm("1e300"),
        with_rpm("NaN"),
        with_rpm("-1"),
        with_rpm("inf"),
        format!("{header}\n"),
        String::new(),
        "x,y,z\n1,2,3\n".to_string(),
        format!("{header}\n{}\n", "0".repeat(70_000)),
    ];
    corpus.push(base.replacen(",", ",,", 3));
    let (mut ok, mut err) = (0, 0);
    for case in 0..200 {
        let bytes: Vec<u8> = if case < corpus.len() {
            corpus[case].clone().into_bytes()
        } else {
            let tokens: &[&str] = &[",", "\n", "1e300", "NaN", "-0", "\"", "0.0", "", "1e-320"];
            let pick = rng.random_range(0..corpus.len());
            mutate(&mut rng, corpus[pick].as_bytes(), tokens)
        };
        std::fs::write(&input, &bytes).unwrap();
        let args = SimulateArgs {
            physics: cppo_dynamics::Physics::Pyb,
            ctrl_hz: 30,
            physics_hz: 240,
            replay: Some(input.clone()),
            init: None,
            rpm: None,
            out: out.clone(),
        };
        match std::panic::catch_unwind(|| args.request().and_then(|req| run(&req))) {
            Ok(Ok(())) => {
                let written = std::fs::read_to_string(&out).unwrap();
                assert!(
                    !written.contains("NaN") && !written.contains("inf"),
                    "case {case}: non-finite state written"
                );
                ok += 1;
            }
            Ok(Err(e)) => {
                let msg = cppo_cli::outcome::shorten_message(&format!("{e:#}"));
                assert!(!msg.contains('\n'), "case {case}: multi-line error {msg:?}");
                assert!(
                    msg.len() < 2000,
                    "case {case}: {} bytes of error",
                    msg.len()
                );
                err += 1;
            }
            Err(_) => panic!(
                "case {case}: simulate panicked on {:?}",
                String::from_utf8_lossy(&bytes)
            ),
        }
    }
    // Nothing but the input and (for accepted cases) the output: no temporary debris.
    assert!(std::fs::read_dir(dir.path()).unwrap().count() <= 2);
    eprintln!("replay fuzz: {ok} replayed, {err} refused");
    // The unmutated file replays; most mutations break it.
    assert!(ok >= 1 && err > 20, "ok {ok}, err {err}");
}
