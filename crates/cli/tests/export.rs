//! `cppo export` end to end: the C policy compiled by the machine's `cc` with
//! `-std=c99 -Wall -Wextra -Werror -pedantic` and run on 1 000 observations of real rollouts
//! against the Rust policy; the embedded self test (and that it catches a damaged weight);
//! the JSON model file; byte-identical re-exports; bad input. The ONNX file is run by
//! onnxruntime and the Cortex-M4 build is made in `scripts/test-c.sh`.

use cppo_algo::LoadedPolicy;
use cppo_nets::ModelFile;
use ndarray::Array2;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_cppo");

/// Largest |C − Rust| over all action entries. Actions live in about [−1, 1] (they are
/// clipped there before the RPM mapping), so this is also the error relative to their range.
const TOL_ACTION_ABS: f64 = 1e-5;
/// Largest |C − Rust| / Rust over the RPMs.
const TOL_RPM_REL: f64 = 1e-6;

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
"#;

fn cppo(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("cppo runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// A tiny trained run whose policy's output layer is then scaled ×40, so that mean actions
/// are of order 1 and some saturate (a freshly initialised policy outputs ~0.01): the
/// comparison then covers the clip of the RPM mapping too. Shared by the tests.
fn checkpoint() -> &'static Path {
    static RUN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &RUN.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temporary folder");
        let cfg = dir.path().join("tiny.toml");
        std::fs::write(&cfg, TINY).unwrap();
        let run = dir.path().join("run");
        let o = cppo(&["train", "--config", s(&cfg), "--out", s(&run), "--quiet"]);
        assert!(o.status.success(), "train: {}", text(&o.stderr));
        let mut model = ModelFile::load(run.join("checkpoint.json")).unwrap();
        let last = model.policy.mean_net.layers.last_mut().unwrap();
        for row in &mut last.weight {
            for w in row.iter_mut() {
                *w = f64::from((*w * 40.0) as f32);
            }
        }
        let ckpt = dir.path().join("scaled.json");
        model.save(&ckpt).unwrap();
        (dir, ckpt)
    })
    .1
}

fn export_ok(formats: &str, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "export",
        "--checkpoint",
        s(checkpoint()),
        "--format",
        formats,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    let o = cppo(&args);
    assert!(
        o.status.success(),
        "{args:?}: {}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
}

fn compile(out: &Path, policy_c: &Path, exe: &Path) {
    let harness = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/c/check_policy.c");
    let o = Command::new("cc")
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O2",
            "-I",
            s(out),
            "-o",
            s(exe),
            s(&harness),
            s(policy_c),
        ])
        .output()
        .expect("the C compiler `cc` runs");
    assert!(
        o.status.success(),
        "cc failed:\n{}{}",
        text(&o.stdout),
        text(&o.stderr)
    );
}

/// Runs the harness; returns `key=value` pairs of its one output line.
fn run_harness(exe: &Path, vectors: &Path) -> Vec<(String, f64)> {
    let o = Command::new(exe).arg(vectors).output().unwrap();
    assert!(o.status.success(), "harness: {}", text(&o.stderr));
    let line = text(&o.stdout);
    line.split_whitespace()
        .map(|kv| {
            let (k, v) = kv.split_once('=').expect("key=value");
            (k.to_string(), v.parse::<f64>().expect("number"))
        })
        .collect()
}

fn get(kv: &[(String, f64)], key: &str) -> f64 {
    kv.iter()
        .find(|(k, _)| k == key)
        .unwrap_or_else(|| panic!("{key} missing in {kv:?}"))
        .1
}

#[test]
fn c_policy_matches_rust_on_1000_rollout_observations() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("export");
    export_ok("c", &out, &["--test-vectors", "1000"]);
    let vectors = out.join("test_vectors.csv");

    // The test vectors hold what the Rust policy computes (checked here, independently of the
    // exporter's rollout loop), and their actions are not all tiny or all saturated.
    let csv = std::fs::read_to_string(&vectors).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let a0 = header.iter().position(|h| *h == "action_0").unwrap();
    let model = ModelFile::load(checkpoint()).unwrap();
    let mut loaded = LoadedPolicy::from_model(&model, true).unwrap();
    let d = model.obs_dim();
    assert_eq!(a0, 2 + d);
    let (mut rows, mut saturated, mut large) = (0, 0, 0);
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let mut obs = Array2::<f32>::zeros((1, d));
        for i in 0..d {
            obs[[0, i]] = v[2 + i] as f32;
        }
        loaded.norm.normalize(obs.view_mut());
        let a = loaded.policy.mean_action(obs.view());
        for j in 0..4 {
            assert_eq!(a[[0, j]], v[a0 + j] as f32, "row {rows}");
            saturated += usize::from(a[[0, j]].abs() > 1.0);
            large += usize::from(a[[0, j]].abs() > 0.1);
        }
        rows += 1;
    }
    assert_eq!(rows, 1000);
    assert!(
        saturated > 0 && saturated < 4000,
        "{saturated} saturated actions"
    );
    assert!(large > 400, "{large} actions above 0.1");

    let exe = dir.path().join("check");
    compile(&out, &out.join("cppo_policy.c"), &exe);
    let kv = run_harness(&exe, &vectors);
    assert_eq!(get(&kv, "n"), 1000.0);
    assert_eq!(get(&kv, "self_test"), 0.0, "{kv:?}");
    assert!(get(&kv, "action_max_abs") <= TOL_ACTION_ABS, "{kv:?}");
    assert!(get(&kv, "rpm_max_rel") <= TOL_RPM_REL, "{kv:?}");
    eprintln!("C vs Rust: {kv:?}");

    // The self test notices a damaged network: change the first weight of the first layer.
    let src = std::fs::read_to_string(out.join("cppo_policy.c")).unwrap();
    let at = src.find("cppo_w0[").unwrap();
    let start = at + src[at..].find("{\n").unwrap() + 2;
    let start = start + src[start..].find(|c: char| c != ' ').unwrap();
    let end = start + src[start..].find(',').unwrap();
    let w: f32 = src[start..end].trim_end_matches('f').parse().unwrap();
    let damaged = format!("{}{}f{}", &src[..start], w + 3.0, &src[end..]);
    let bad_c = dir.path().join("damaged.c");
    std::fs::write(&bad_c, damaged).unwrap();
    let bad_exe = dir.path().join("check_damaged");
    compile(&out, &bad_c, &bad_exe);
    let kv = run_harness(&bad_exe, &vectors);
    assert_ne!(get(&kv, "self_test"), 0.0, "{kv:?}");
    assert!(get(&kv, "action_max_abs") > TOL_ACTION_ABS, "{kv:?}");
}

#[test]
fn header_documents_provenance_layout_and_mapping() {
    let dir = tempfile::tempdir().unwrap();
    export_ok("c", dir.path(), &[]);
    let h = std::fs::read_to_string(dir.path().join("cppo_policy.h")).unwrap();
    let model = ModelFile::load(checkpoint()).unwrap();
    for needle in [
        "exported by cppo ",
        "config hash: fnv1a64:",
        "scaled.json (epoch 2, 512 env steps)",
        "#define CPPO_OBS_DIM 33",
        "#define CPPO_CTRL_HZ 30",
        "#define CPPO_ACTION_MODE \"hover_delta\"",
        "#define CPPO_OBS_GOAL 12",
        "#define CPPO_OBS_OBSTACLES 15",
        "#define CPPO_OBS_OBSTACLE_SLOTS 3",
        "#define CPPO_TRAINED_GOAL {2e0f, 0e0f, 1e0f}",
        "CPPO_OBSTACLE_SPHERE, {1e0f, 0e0f, 1e0f}, {2e-1f",
        "int cppo_policy_self_test(void);",
        "wx -- angular velocity x",
        "[rad/s, world",
    ] {
        assert!(h.contains(needle), "{needle:?} not in the header:\n{h}");
    }
    for (i, name) in model.obs_layout.iter().enumerate() {
        assert!(
            h.contains(&format!(" {i:2}: {name} -- ")),
            "entry {i} ({name}) undocumented"
        );
    }
    // No test vectors unless asked for.
    assert!(!dir.path().join("test_vectors.csv").exists());
}

#[test]
fn json_export_is_a_policy_only_model_file_and_exports_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    export_ok("json,onnx,c", &a, &["--test-vectors", "20"]);
    export_ok("c,json,onnx", &b, &["--test-vectors", "20"]);
    let mut names: Vec<String> = std::fs::read_dir(&a)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "cppo_policy.c",
            "cppo_policy.h",
            "cppo_policy.json",
            "cppo_policy.onnx",
            "test_vectors.csv"
        ]
    );
    for n in &names {
        let (x, y) = (
            std::fs::read(a.join(n)).unwrap(),
            std::fs::read(b.join(n)).unwrap(),
        );
        // The checkpoint path is the same, so everything is byte-identical.
        assert!(x == y, "{n} differs between two exports");
    }
    let json = ModelFile::load(a.join("cppo_policy.json")).unwrap();
    let ckpt = ModelFile::load(checkpoint()).unwrap();
    assert_eq!(json.policy, ckpt.policy);
    assert_eq!(json.normalizer, ckpt.normalizer);
    assert!(json.value.is_none() && json.cost_value.is_none());
    let ex = &json.extra["export"];
    assert_eq!(ex["action_mode"], "hover_delta");
    assert!(ex["config_hash"].as_str().unwrap().starts_with("fnv1a64:"));
    let offset = ex["rpm_offset"].as_f64().unwrap();
    assert!((offset - 14_468.429).abs() < 0.01, "{offset}");
    assert!((ex["rpm_gain"].as_f64().unwrap() - 0.05 * offset).abs() < 1e-9);
    // The ONNX file is a protobuf ModelProto: field 1 (ir_version) = 7 first.
    let onnx = std::fs::read(a.join("cppo_policy.onnx")).unwrap();
    assert_eq!(&onnx[..2], &[0x08, 0x07]);
}

fn expect_error(args: &[&str], out: &Path, needle: &str) {
    let o = cppo(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert!(o.stdout.is_empty(), "{args:?} printed {}", text(&o.stdout));
    assert_eq!(err.lines().count(), 1, "{args:?}: not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "{args:?}: {needle:?} not in {err}");
    let left: Vec<_> = std::fs::read_dir(out)
        .map(|d| d.map(|e| e.unwrap().file_name()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "{args:?} left {left:?}");
}

#[test]
fn bad_input_gives_one_line_errors_and_no_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let good = std::fs::read_to_string(checkpoint()).unwrap();
    let ck = s(checkpoint());

    let damaged = dir.path().join("damaged.json");
    std::fs::write(&damaged, &good[..good.len() / 2]).unwrap();
    expect_error(
        &[
            "export",
            "--checkpoint",
            s(&damaged),
            "--format",
            "c",
            "--out",
            s(&out),
        ],
        &out,
        "damaged.json",
    );

    let missing = dir.path().join("missing.json");
    expect_error(
        &[
            "export",
            "--checkpoint",
            s(&missing),
            "--format",
            "c",
            "--out",
            s(&out),
        ],
        &out,
        "missing.json",
    );

    // A model file without trainer state has no task: nothing to map actions with.
    let mut m = ModelFile::load(checkpoint()).unwrap();
    m.extra = serde_json::Value::Null;
    let bare = dir.path().join("bare.json");
    m.save(&bare).unwrap();
    expect_error(
        &[
            "export",
            "--checkpoint",
            s(&bare),
            "--format",
            "onnx",
            "--out",
            s(&out),
        ],
        &out,
        "no trainer state",
    );

    expect_error(
        &[
            "export",
            "--checkpoint",
            ck,
            "--format",
            "tflite",
            "--out",
            s(&out),
        ],
        &out,
        "--format \"tflite\": unknown format, expected one of c, onnx, json",
    );
    expect_error(
        &[
            "export",
            "--checkpoint",
            ck,
            "--format",
            "c,",
            "--out",
            s(&out),
        ],
        &out,
        "unknown format",
    );

    // An output folder that cannot be created: its parent is a file.
    let file = dir.path().join("a_file");
    std::fs::write(&file, "x").unwrap();
    let under_file = file.join("out");
    expect_error(
        &[
            "export",
            "--checkpoint",
            ck,
            "--format",
            "c,onnx,json",
            "--out",
            s(&under_file),
        ],
        &under_file,
        "cannot create the output folder",
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
}

#[test]
fn velocity_and_heading_policies_are_refused_with_the_reason() {
    // The exports map actions to RPMs and observe in the world frame; a velocity-command
    // policy needs the firmware's velocity controller and a heading-frame policy other
    // observations, so `cppo export` says so instead of writing a wrong mapping.
    let dir = tempfile::tempdir().unwrap();
    for (name, extra, needle) in [
        (
            "vel",
            "action = \"velocity\"\nvelocity_limit = 1.0\n",
            "env.action = \"velocity\" cannot be exported",
        ),
        (
            "vel-linear",
            "action = \"velocity_linear\"\n",
            "env.action = \"velocity_linear\" cannot be exported",
        ),
        (
            "heading",
            "[env.obs]\nframe = \"heading\"\n",
            "env.obs.frame = \"heading\" cannot be exported",
        ),
        (
            "line",
            "[env.obs]\ngoal_line = true\n",
            "env.obs.goal_line = true cannot be exported",
        ),
        (
            "waypoint",
            "[env.obs]\nwaypoint = true\n",
            "env.obs.waypoint = true cannot be exported",
        ),
    ] {
        let cfg = dir.path().join(format!("{name}.toml"));
        std::fs::write(&cfg, format!("{TINY}{extra}")).unwrap();
        let run = dir.path().join(name);
        let o = cppo(&["train", "--config", s(&cfg), "--out", s(&run), "--quiet"]);
        assert!(o.status.success(), "train: {}", text(&o.stderr));
        let out = dir.path().join("out");
        let ck = run.join("checkpoint.json");
        for format in ["c", "onnx"] {
            expect_error(
                &[
                    "export",
                    "--checkpoint",
                    s(&ck),
                    "--format",
                    format,
                    "--out",
                    s(&out),
                ],
                &out,
                needle,
            );
        }
    }
}
