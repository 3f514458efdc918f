//! `cppo robustness` end to end: tables, plots, determinism across thread counts, resume with
//! perturbations, and one-line errors for bad sweeps. Budgets are tiny.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_cppo");

/// A tiny robust experiment: every perturbation on.
const TINY: &str = r#"seed = 3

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

[env.perturb]
action_delay = 1

[env.perturb.motor]
tau = 0.03

[env.perturb.airframe]
mass_spread = 0.1
kf_spread = 0.05

[env.perturb.wind]
speed = 1.0
speed_spread = 0.5
gust_sigma = 0.3

[env.perturb.obs_noise]
pos = 0.01
rate = 0.02
"#;

fn cppo(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("the cppo binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn trained(dir: &Path) -> PathBuf {
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let out = dir.join("run");
    let o = cppo(&["train", "--config", s(&cfg), "--out", s(&out), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    out.join("checkpoint.json")
}

#[test]
fn sweeps_write_rows_and_a_figure_independent_of_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = trained(dir.path());
    let config = std::fs::read_to_string(dir.path().join("run/config.toml")).unwrap();
    assert!(config.contains("[env.perturb.wind]"), "{config}");
    let mut outs = Vec::new();
    for jobs in ["1", "2"] {
        let out = dir.path().join(format!("rob{jobs}"));
        let o = cppo(&[
            "robustness",
            "--checkpoint",
            s(&ckpt),
            "--checkpoint",
            s(&ckpt),
            "--sweep",
            "mass=0.8:1.2:3",
            "--sweep",
            "delay=0:2:3",
            "--sweep",
            "env.perturb.wind.gust_sigma=0:0.5:2",
            "--episodes",
            "3",
            "--jobs",
            jobs,
            "--out",
            s(&out),
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        assert!(
            text(&o.stdout).contains("| mass=0.8 |"),
            "{}",
            text(&o.stdout)
        );
        let csv = std::fs::read_to_string(out.join("robustness.csv")).unwrap();
        let svg = std::fs::read_to_string(out.join("robustness.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("goal rate vs mass"));
        outs.push((csv, svg));
    }
    assert_eq!(outs[0], outs[1]);
    let csv = &outs[0].0;
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], cppo_cli::robustness::CSV_HEADER);
    // 8 points × (2 checkpoints + pooled).
    assert_eq!(lines.len(), 1 + 8 * 3);
    let cols = lines[0].split(',').count();
    for l in &lines[1..] {
        assert_eq!(l.split(',').count(), cols, "{l}");
    }
    // The same checkpoint twice: identical rows, and the pooled row has twice the episodes.
    let row = |i: usize| lines[i].split(',').collect::<Vec<_>>();
    assert_eq!(row(1)[7..], row(2)[7..]);
    assert_eq!(row(1)[4], "0");
    assert_eq!(row(3)[4], "all");
    assert_eq!(row(3)[6], "6");
    for l in &lines[1..] {
        let c: Vec<f64> = l
            .split(',')
            .skip(7)
            .filter_map(|x| x.parse().ok())
            .collect();
        // Every rate lies in its interval, inside [0, 1].
        for (p, lo, hi) in [(0, 1, 2), (7, 8, 9), (10, 11, 12), (13, 14, 15)] {
            assert!(
                c[lo] <= c[p] && c[p] <= c[hi] && c[lo] >= 0.0 && c[hi] <= 1.0,
                "{l}"
            );
        }
    }
}

#[test]
fn grid_and_stress_cover_their_points() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = trained(dir.path());
    let out = dir.path().join("grid");
    let o = cppo(&[
        "robustness",
        "--checkpoint",
        s(&ckpt),
        "--sweep",
        "mass=0.9:1.1:2",
        "--sweep",
        "motor_tau=0:0.04:3",
        "--grid",
        "--episodes",
        "2",
        "--out",
        s(&out),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let csv = std::fs::read_to_string(out.join("robustness.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 6 * 2);
    assert!(csv.contains("mass=0.9;motor_tau=0.02"), "{csv}");
    let out = dir.path().join("stress");
    let o = cppo(&[
        "robustness",
        "--checkpoint",
        s(&ckpt),
        "--stress",
        "--episodes",
        "1",
        "--out",
        s(&out),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let csv = std::fs::read_to_string(out.join("robustness.csv")).unwrap();
    let points: usize = cppo_cli::robustness::STRESS.iter().map(|s| s.3).sum();
    assert_eq!(csv.lines().count(), 1 + 2 * points);
    for key in ["mass", "kf", "motor_tau", "delay", "wind", "obs_noise"] {
        assert!(
            csv.lines().any(|l| l.starts_with(&format!("{key},"))),
            "{key}"
        );
    }
}

#[test]
fn resume_with_perturbations_equals_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("epochs = 2", "epochs = 4")).unwrap();
    let full = dir.path().join("full");
    let o = cppo(&["train", "--config", s(&cfg), "--out", s(&full), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let half = dir.path().join("half");
    let o = cppo(&[
        "train",
        "--config",
        s(&cfg),
        "--out",
        s(&half),
        "--set",
        "train.epochs=2",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let ck = std::fs::read_to_string(half.join("checkpoint.json")).unwrap();
    assert!(
        ck.contains("\"perturb\""),
        "the snapshot holds the perturbation state"
    );
    let o = cppo(&[
        "train",
        "--resume",
        s(&half.join("checkpoint.json")),
        "--set",
        "train.epochs=4",
        "--out",
        s(&half),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let a = std::fs::read(full.join("checkpoint.json")).unwrap();
    let b = std::fs::read(half.join("checkpoint.json")).unwrap();
    assert!(a == b, "resumed checkpoint differs");
}

#[test]
fn bad_sweeps_fail_with_one_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = trained(dir.path());
    let out = dir.path().join("bad");
    for (sweep, needle) in [
        ("mass", "expected KEY=LO:HI:N"),
        ("mass=1:2", "three numbers"),
        ("mass=a:2:3", "LO \"a\""),
        ("mass=1.2:0.8:3", "larger than HI"),
        ("mass=0.8:1.2:0", "N \"0\""),
        ("mass=0.8:1.2:1", "LO = HI"),
        ("masss=0.8:1.2:3", "unknown key \"masss\""),
        ("delay=0:1:3", "whole numbers"),
        ("mass=0:1:2", "env.perturb.airframe.mass_scale"),
        ("env.perturb.wind.sped=0:1:2", "sped"),
    ] {
        let o = cppo(&[
            "robustness",
            "--checkpoint",
            s(&ckpt),
            "--sweep",
            sweep,
            "--episodes",
            "1",
            "--out",
            s(&out),
        ]);
        let err = text(&o.stderr);
        assert!(!o.status.success(), "{sweep}");
        assert!(
            err.starts_with("error: ") && err.contains(needle),
            "{sweep}: {err}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{sweep}: {err}");
        assert!(!out.exists(), "{sweep}: output written");
    }
    let o = cppo(&["robustness", "--checkpoint", s(&ckpt), "--out", s(&out)]);
    assert!(text(&o.stderr).contains("--stress"));
    assert!(!out.exists());
}
