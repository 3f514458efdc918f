//! `cppo sweep` end to end (the binary): plan determinism and content addressing, sharded runs
//! collected into the very bytes of `cppo compare`, idempotent reruns, resume after a killed
//! shard, the missing-run report, and the emitted Slurm and GNU parallel scripts (run here
//! with bash, and with a stand-in `sbatch`). Budgets are tiny: a run is 512 env steps.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_cppo");

/// 2 variants × 2 seeds, 2 epochs of 256 steps each, 3 evaluation episodes.
const SWEEP: &str = r#"seeds = [0, 1]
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

/// The report files that must not depend on how the runs were executed.
const REPORT: [&str; 5] = [
    "summary.csv",
    "evals.csv",
    "curves.csv",
    "curves.svg",
    "curves_more.svg",
];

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

fn ok(args: &[&str]) -> Output {
    let o = cppo(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
    o
}

/// Runs `args`, which must fail with exit 1 and an `error:` line holding every needle.
fn fails(args: &[&str], needles: &[&str]) -> String {
    let o = cppo(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("{args:?}: no error line in {err}"));
    for n in needles {
        assert!(line.contains(n), "{args:?}: {line:?} lacks {n:?}");
    }
    err
}

/// A temporary folder holding the sweep file `sweep.toml` (with `extra` appended to `[set]`).
fn sweep_dir(extra: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temporary folder");
    let cfg = dir.path().join("sweep.toml");
    write(
        &cfg,
        &SWEEP.replace(
            "\"env.scenario\" = \"crossing\"\n",
            &format!("\"env.scenario\" = \"crossing\"\n{extra}"),
        ),
    );
    (dir, cfg)
}

fn plan(cfg: &Path, out: &Path) -> serde_json::Value {
    ok(&[
        "sweep",
        "plan",
        s(cfg),
        "--out",
        s(out),
        "--throughput",
        "10000",
    ]);
    serde_json::from_slice(&read(&out.join("plan.json"))).expect("plan.json is JSON")
}

fn run_ids(plan: &serde_json::Value) -> Vec<String> {
    plan["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["run_id"].as_str().expect("run_id").to_string())
        .collect()
}

fn compare(cfg: &Path, out: &Path) {
    ok(&[
        "compare",
        "--config",
        s(cfg),
        "--out",
        s(out),
        "--jobs",
        "2",
        "--quiet",
    ]);
}

fn assert_same_report(a: &Path, b: &Path) {
    for f in REPORT {
        assert!(
            read(&a.join(f)) == read(&b.join(f)),
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

#[test]
fn plan_is_deterministic_and_content_addressed() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    let o = ok(&["sweep", "plan", s(&cfg), "--out", s(&d.join("a"))]);
    let line = text(&o.stdout);
    assert!(
        line.contains("4 runs (2 variants × 2 seeds), 2048 env steps in total")
            && line.contains("measured throughput")
            && line.contains("core-hours"),
        "{line}"
    );
    plan(&cfg, &d.join("b"));
    assert!(
        read(&d.join("a/plan.json")) == read(&d.join("b/plan.json")),
        "two plans of one file differ"
    );
    let p: serde_json::Value = serde_json::from_slice(&read(&d.join("a/plan.json"))).unwrap();
    let runs = p["runs"].as_array().unwrap();
    let order: Vec<(String, u64)> = runs
        .iter()
        .map(|r| {
            (
                r["variant"].as_str().unwrap().to_string(),
                r["seed"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        order,
        [("ppo", 0), ("ppo", 1), ("cppo", 0), ("cppo", 1)]
            .map(|(v, k)| (v.to_string(), k))
            .to_vec()
    );
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(r["index"].as_u64(), Some(i as u64));
        let config = r["config"].as_str().unwrap();
        assert_eq!(
            r["run_id"].as_str().unwrap(),
            cppo_cli::sweep::run_id(config, 3, 1_000_000),
            "the id is the hash of the config and evaluation settings"
        );
        assert!(
            config.contains(&format!("seed = {}", r["seed"])),
            "{config}"
        );
    }
    let ids = run_ids(&p);
    let mut unique = ids.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 4, "{ids:?}");

    // One variant's setting changed: only its runs get new ids.
    write(
        &cfg,
        &read_string(&cfg).replace(
            "set = { \"algo.kind\" = \"cppo\" }",
            "set = { \"algo.kind\" = \"cppo\", \"algo.pi_lr\" = 1e-3 }",
        ),
    );
    let changed = run_ids(&plan(&cfg, &d.join("c")));
    assert_eq!(changed[..2], ids[..2]);
    assert!(changed[2] != ids[2] && changed[3] != ids[3]);
    // The evaluation settings are part of the address too.
    write(
        &cfg,
        &read_string(&cfg).replace("eval_episodes = 3", "eval_episodes = 4"),
    );
    let eval_changed = run_ids(&plan(&cfg, &d.join("d")));
    for (a, b) in eval_changed.iter().zip(&changed) {
        assert_ne!(a, b);
    }
}

fn read_string(p: &Path) -> String {
    text(&read(p))
}

#[test]
fn shards_collect_to_the_bytes_of_compare_and_reruns_skip() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    compare(&cfg, &d.join("compare"));
    let sw = d.join("sweep");
    plan(&cfg, &sw);
    // Two shards, as two machines would run them.
    let a = ok(&["sweep", "run", s(&sw), "--shard", "0/2", "--quiet"]);
    let b = ok(&["sweep", "run", s(&sw), "--shard", "1/2", "--quiet"]);
    assert_eq!(
        text(&a.stdout),
        "run 0 (runs/ppo/seed0): done\nrun 2 (runs/cppo/seed0): done\n"
    );
    assert_eq!(
        text(&b.stdout),
        "run 1 (runs/ppo/seed1): done\nrun 3 (runs/cppo/seed1): done\n"
    );
    ok(&["sweep", "collect", s(&sw)]);
    assert_same_report(&d.join("compare"), &sw);
    // summary.md differs only in how the runs were executed.
    let strip = |p: &Path| -> Vec<String> {
        read_string(&p.join("summary.md"))
            .lines()
            .map(|l| l.split(" Wall time").next().unwrap_or(l).to_string())
            .map(|l| l.split(" Collected from").next().unwrap_or(&l).to_string())
            .collect()
    };
    assert_eq!(strip(&d.join("compare")), strip(&sw));
    // Every run folder: identity, curve, checkpoint, evaluation, under the sweep's own ids.
    let ids = run_ids(&serde_json::from_slice(&read(&sw.join("plan.json"))).unwrap());
    for (i, (v, k)) in [("ppo", 0), ("ppo", 1), ("cppo", 0), ("cppo", 1)]
        .iter()
        .enumerate()
    {
        let run = sw.join("runs").join(v).join(format!("seed{k}"));
        let id: serde_json::Value = serde_json::from_slice(&read(&run.join("run.json"))).unwrap();
        assert_eq!(id["run_id"].as_str(), Some(ids[i].as_str()));
        let episodes = read_string(&run.join("episodes.csv"));
        // Three episodes for each of the deterministic and the stochastic policy.
        assert_eq!(episodes.lines().count(), 1 + 2 * 3, "{episodes}");
        assert!(episodes.starts_with("policy,episode_seed,ep_return,ep_cost,ep_len,goal,crash,"));
        assert_eq!(episodes.matches("\nstochastic,").count(), 3, "{episodes}");
    }

    // Rerunning everything is a no-op: every run is skipped, no file is rewritten.
    let snapshot = |p: &Path| -> Vec<(PathBuf, Vec<u8>, std::time::SystemTime)> {
        let mut out = Vec::new();
        for v in ["ppo", "cppo"] {
            for k in [0, 1] {
                let run = p.join("runs").join(v).join(format!("seed{k}"));
                for f in [
                    "checkpoint.json",
                    "curve.csv",
                    "episodes.csv",
                    "summary.json",
                ] {
                    let f = run.join(f);
                    let t = std::fs::metadata(&f).unwrap().modified().unwrap();
                    out.push((f.clone(), read(&f), t));
                }
            }
        }
        out
    };
    let before = snapshot(&sw);
    let again = ok(&["sweep", "run", s(&sw), "--shard", "0/1", "--quiet"]);
    assert_eq!(
        text(&again.stdout)
            .matches("finished before, skipped")
            .count(),
        4,
        "{}",
        text(&again.stdout)
    );
    assert!(before == snapshot(&sw), "a rerun rewrote a finished run");
    // compare into its own folder again reuses its runs too, and writes the same report.
    let cmp_before = snapshot(&d.join("compare"));
    compare(&cfg, &d.join("compare"));
    assert!(cmp_before == snapshot(&d.join("compare")));
    assert_same_report(&d.join("compare"), &sw);
}

#[test]
fn a_changed_config_never_reuses_an_old_run() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    let sw = d.join("sweep");
    plan(&cfg, &sw);
    ok(&["sweep", "run", s(&sw), "--shard", "0/1", "--quiet"]);
    // Change the cppo variant and plan into the same folder: its runs are redone, ppo's kept.
    write(
        &cfg,
        &read_string(&cfg).replace(
            "set = { \"algo.kind\" = \"cppo\" }",
            "set = { \"algo.kind\" = \"cppo\", \"algo.pi_lr\" = 1e-3 }",
        ),
    );
    plan(&cfg, &sw);
    let o = ok(&["sweep", "run", s(&sw), "--shard", "0/1", "--quiet"]);
    let out = text(&o.stdout);
    assert!(
        out.contains("run 0 (runs/ppo/seed0): finished before, skipped")
            && out.contains("run 1 (runs/ppo/seed1): finished before, skipped")
            && out.contains("run 2 (runs/cppo/seed0): done")
            && out.contains("run 3 (runs/cppo/seed1): done"),
        "{out}"
    );
    assert!(
        text(&o.stderr).contains("not run") && text(&o.stderr).contains("starting it over"),
        "{}",
        text(&o.stderr)
    );
    ok(&["sweep", "collect", s(&sw)]);
    compare(&cfg, &d.join("fresh"));
    assert_same_report(&d.join("fresh"), &sw);
}

#[test]
fn a_killed_shard_resumes_to_the_same_bytes() {
    // Long enough (many epochs, a checkpoint after each) to be killed mid-run.
    let mut epochs = 150;
    for attempt in 0..4 {
        let (dir, cfg) = sweep_dir("\"train.checkpoint_every\" = 1\n");
        let d = dir.path();
        let body = read_string(&cfg)
            .replace(
                "\"train.epochs\" = 2",
                &format!("\"train.epochs\" = {epochs}"),
            )
            .replace("seeds = [0, 1]", "seeds = [0]");
        write(&cfg, &body);
        let sw = d.join("sweep");
        plan(&cfg, &sw);
        let run = sw.join("runs/ppo/seed0");
        let mut child = Command::new(BIN)
            .args(["sweep", "run", s(&sw), "--index", "0", "--quiet"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("the cppo binary starts");
        // Kill it (SIGKILL: no chance to clean up) as soon as the first checkpoint exists.
        while !run.join("checkpoint.json").exists() {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        child.kill().ok();
        child.wait().unwrap();
        if run.join("episodes.csv").exists() {
            // It finished before it could be killed: try a longer run.
            epochs *= 4;
            assert!(attempt < 3, "the run always finished before the kill");
            continue;
        }
        let c = fails(
            &["sweep", "collect", s(&sw)],
            &["2 of 2 runs are missing or failed"],
        );
        assert!(
            c.contains("runs/ppo/seed0") && c.contains(&format!("of {epochs}")),
            "{c}"
        );
        ok(&["sweep", "run", s(&sw), "--index", "0", "--quiet"]);
        ok(&["sweep", "run", s(&sw), "--index", "1", "--quiet"]);
        ok(&["sweep", "collect", s(&sw)]);
        compare(&cfg, &d.join("uninterrupted"));
        assert_same_report(&d.join("uninterrupted"), &sw);
        assert!(
            read(&run.join("checkpoint.json"))
                == read(&d.join("uninterrupted/runs/ppo/seed0/checkpoint.json")),
            "the resumed run's final checkpoint differs"
        );
        return;
    }
}

#[test]
fn collect_lists_missing_failed_and_stale_runs() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    let sw = d.join("sweep");
    let p = plan(&cfg, &sw);
    ok(&["sweep", "run", s(&sw), "--index", "0", "--quiet"]);
    // Run 1 fails: its curve cannot be written (a folder stands where the file goes).
    std::fs::create_dir_all(sw.join("runs/ppo/seed1/curve.csv/blocker")).unwrap();
    let f = fails(
        &["sweep", "run", s(&sw), "--index", "1", "--quiet"],
        &["1 of 1 runs failed"],
    );
    assert!(f.contains("curve.csv"), "{f}");
    // Run 2's folder holds another configuration's run.
    std::fs::create_dir_all(sw.join("runs/cppo/seed0")).unwrap();
    write(
        &sw.join("runs/cppo/seed0/run.json"),
        r#"{"run_id": "0123456789abcdef", "variant": "cppo", "seed": 0}"#,
    );
    let err = fails(
        &["sweep", "collect", s(&sw)],
        &["3 of 4 runs are missing or failed", "--partial"],
    );
    let ids = run_ids(&p);
    for needle in [
        format!("index    1  runs/ppo/seed1  run {}: failed:", ids[1]),
        "curve.csv".to_string(),
        format!(
            "index    2  runs/cppo/seed0  run {}: holds run 0123456789abcdef",
            ids[2]
        ),
        format!("index    3  runs/cppo/seed1  run {}: not started", ids[3]),
        "--array=1,2,3".to_string(),
    ] {
        assert!(err.contains(&needle), "{needle:?} not in {err}");
    }
    assert!(!err.contains("index    0"), "{err}");
    for f in REPORT {
        assert!(
            !sw.join(f).exists(),
            "{f} written although runs are missing"
        );
    }
    // --partial reports the finished run (only ppo has one) and still lists the others.
    let o = ok(&["sweep", "collect", s(&sw), "--partial"]);
    assert!(text(&o.stderr).contains("3 of 4 runs are not finished"));
    let evals = read_string(&sw.join("evals.csv"));
    // One row per policy (deterministic, stochastic) of the one finished run.
    assert_eq!(evals.lines().count(), 3, "{evals}");
    assert!(
        evals
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("ppo,0,deterministic,"),
        "{evals}"
    );
    assert!(
        evals
            .lines()
            .nth(2)
            .unwrap()
            .starts_with("ppo,0,stochastic,"),
        "{evals}"
    );
    let md = read_string(&sw.join("summary.md"));
    assert!(md.contains("| ppo |") && !md.contains("| cppo |"), "{md}");
}

#[test]
fn bad_sweep_input_fails_with_one_line() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    let sw = d.join("sweep");
    fails(
        &["sweep", "run", s(&sw), "--index", "0"],
        &["plan.json", "cppo sweep plan"],
    );
    plan(&cfg, &sw);
    fails(
        &["sweep", "run", s(&sw), "--index", "4"],
        &["--index 4", "4 runs (0 to 3)"],
    );
    for bad in ["2/2", "1", "a/3", "0/0"] {
        fails(
            &["sweep", "run", s(&sw), "--shard", bad],
            &[&format!("--shard {bad:?}"), "i/N"],
        );
    }
    assert_eq!(
        cppo(&["sweep", "run", s(&sw)]).status.code(),
        Some(2),
        "--index or --shard is required"
    );
    fails(
        &[
            "sweep",
            "plan",
            s(&cfg),
            "--out",
            s(&sw),
            "--throughput",
            "0",
        ],
        &["--throughput 0"],
    );
    // An edited plan: its config no longer matches its run id.
    let text_plan = read_string(&sw.join("plan.json"));
    let edited = text_plan.replacen("steps_per_epoch = 256", "steps_per_epoch = 512", 1);
    assert_ne!(edited, text_plan);
    write(&sw.join("plan.json"), &edited);
    fails(
        &["sweep", "run", s(&sw), "--index", "0"],
        &[
            "plan.json",
            "run 0 (ppo seed 0)",
            "does not match",
            "plan again",
        ],
    );
    assert!(!sw.join("runs").exists(), "a run started from a bad plan");
    write(&sw.join("plan.json"), "{");
    fails(&["sweep", "collect", s(&sw)], &["plan.json"]);
    // Emitted scripts cannot carry paths with spaces.
    let spaced = d.join("with space");
    plan(&cfg, &spaced);
    fails(
        &["sweep", "emit", "slurm", s(&spaced)],
        &["with space", "' '"],
    );
    fails(
        &["sweep", "emit", "parallel", s(&spaced), "--hosts", "a;b"],
        &["with space"],
    );
}

#[test]
fn emitted_slurm_scripts_parse_and_run_the_sweep() {
    let (dir, cfg) = sweep_dir("");
    let d = dir.path();
    compare(&cfg, &d.join("compare"));
    let sw = d.join("sweep");
    plan(&cfg, &sw);
    let o = ok(&[
        "sweep",
        "emit",
        "slurm",
        s(&sw),
        "--time",
        "00:10:00",
        "--partition",
        "debug",
        "--mem",
        "1G",
        "--max-parallel",
        "2",
        "--cppo",
        BIN,
    ]);
    assert!(text(&o.stdout).contains("submit.sh"), "{}", text(&o.stdout));
    let slurm = sw.join("slurm");
    assert!(
        slurm.join("logs").is_dir(),
        "Slurm does not create log folders"
    );
    let array = read_string(&slurm.join("array.sbatch"));
    let directives: Vec<&str> = array
        .lines()
        .filter_map(|l| l.strip_prefix("#SBATCH "))
        .collect();
    let abs = std::path::absolute(&sw).unwrap();
    let abs = s(&abs);
    for want in [
        "--array=0-3%2".to_string(),
        "--cpus-per-task=1".to_string(),
        "--time=00:10:00".to_string(),
        "--partition=debug".to_string(),
        "--mem=1G".to_string(),
        format!("--output={abs}/slurm/logs/run-%a.out"),
    ] {
        assert!(
            directives.contains(&want.as_str()),
            "{want} not in {directives:?}"
        );
    }
    // Directives must come before the first command, or sbatch ignores them.
    let first_cmd = array
        .lines()
        .position(|l| !l.starts_with('#'))
        .expect("a command");
    assert!(array
        .lines()
        .skip(first_cmd)
        .all(|l| !l.starts_with("#SBATCH")));
    assert!(
        array.contains(&format!(
            "{BIN} sweep run {abs} --index \"$SLURM_ARRAY_TASK_ID\""
        )),
        "{array}"
    );
    let collect = read_string(&slurm.join("collect.sbatch"));
    assert!(
        collect.contains(&format!("{BIN} sweep collect {abs}")),
        "{collect}"
    );
    for f in ["array.sbatch", "collect.sbatch", "submit.sh"] {
        let st = Command::new("bash")
            .arg("-n")
            .arg(slurm.join(f))
            .status()
            .unwrap();
        assert!(st.success(), "{f} is not valid bash");
    }
    // The array script run as Slurm would run it, one task per index, then collect.
    for i in 0..4 {
        let st = Command::new("bash")
            .arg(slurm.join("array.sbatch"))
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .status()
            .unwrap();
        assert!(st.success(), "array task {i}");
    }
    let st = Command::new("bash")
        .arg(slurm.join("collect.sbatch"))
        .status()
        .unwrap();
    assert!(st.success());
    assert_same_report(&d.join("compare"), &sw);

    // submit.sh against a stand-in sbatch that records its arguments.
    let fake = d.join("bin");
    std::fs::create_dir_all(&fake).unwrap();
    let log = d.join("sbatch.log");
    write(
        &fake.join("sbatch"),
        &format!(
            "#!/bin/sh\necho \"$@\" >> {}\nn=$(wc -l < {0})\necho \"$((41 + n));cluster\"\n",
            log.display()
        ),
    );
    Command::new("chmod")
        .arg("+x")
        .arg(fake.join("sbatch"))
        .status()
        .unwrap();
    let out = Command::new("bash")
        .arg(slurm.join("submit.sh"))
        .arg("--array=1,3")
        .env(
            "PATH",
            format!("{}:{}", fake.display(), std::env::var("PATH").unwrap()),
        )
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        read_string(&log),
        format!(
            "--parsable --array=1,3 {abs}/slurm/array.sbatch\n\
             --parsable --dependency=afterany:42 {abs}/slurm/collect.sbatch\n"
        )
    );
    assert!(text(&out.stdout).contains("array job 42 (4 tasks), collect job 43"));
}

#[test]
fn emitted_parallel_line_names_every_run() {
    let (dir, cfg) = sweep_dir("");
    let sw = dir.path().join("sweep");
    plan(&cfg, &sw);
    let o = ok(&[
        "sweep",
        "emit",
        "parallel",
        s(&sw),
        "--hosts",
        "alice@node1,node2",
        "--jobs-per-host",
        "2",
        "--cppo",
        BIN,
    ]);
    let line = text(&o.stdout);
    let line = line.trim_end();
    assert_eq!(line.lines().count(), 1, "{line}");
    let abs = std::path::absolute(&sw).unwrap();
    let abs = s(&abs);
    assert_eq!(
        line,
        format!(
            "parallel --jobs 2 --sshlogin alice@node1,node2 --joblog {abs}/parallel.joblog \
             --resume-failed {BIN} sweep run {abs} --index {{}} --jobs 1 --quiet ::: $(seq 0 3) \
             && {BIN} sweep collect {abs}"
        )
    );
    let st = Command::new("bash")
        .args(["-n", "-c", line])
        .status()
        .unwrap();
    assert!(st.success(), "not valid shell: {line}");
}
