//! `cppo simulate` end to end: runs the binary.

use std::path::{Path, PathBuf};
use std::process::Command;

fn cppo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cppo"))
        .args(args)
        .output()
        .expect("run cppo")
}

fn reference_dir() -> PathBuf {
    // Shipped with the repository; missing data fails the test instead of skipping it.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dynamics/tests/data/gpd");
    assert!(
        dir.is_dir(),
        "reference folder {} is missing",
        dir.display()
    );
    dir
}

#[test]
fn replay_reproduces_the_reference_file_while_airborne() {
    let dir = reference_dir();
    let tmp = tempfile::tempdir().unwrap();
    let input = dir.join("h_random_small_seed3_pyb_gnd_ctrl30.csv");
    let out = tmp.path().join("out.csv");
    let o = cppo(&[
        "simulate",
        "--physics",
        "pyb_gnd",
        "--replay",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // This case never touches the floor: the whole file is reproduced byte for byte.
    assert_eq!(
        std::fs::read_to_string(&out).unwrap(),
        std::fs::read_to_string(&input).unwrap()
    );
}

#[test]
fn init_and_rpm_file() {
    let tmp = tempfile::tempdir().unwrap();
    let rpm = tmp.path().join("rpm.csv");
    std::fs::write(&rpm, "rpm0,rpm1,rpm2,rpm3\n0,0,0,0\n0,0,0,0\n").unwrap();
    let out = tmp.path().join("drop.csv");
    let o = cppo(&[
        "simulate",
        "--physics",
        "dyn",
        "--ctrl-hz",
        "240",
        "--init",
        "0,0,0.5",
        "--rpm",
        rpm.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[0].starts_with("step,t,x,y,z,"));
    let z: f64 = lines[2].split(',').nth(4).unwrap().parse().unwrap();
    assert_eq!(z, 0.5 - 9.8 / 240.0 / 240.0);
}

fn expect_failure(args: &[&str], needles: &[&str]) {
    let o = cppo(args);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.starts_with("error: "), "{err}");
    for n in needles {
        assert!(err.contains(n), "{err:?} lacks {n:?}");
    }
}

#[test]
fn bad_input_fails_with_one_clear_error_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out.csv");
    let rpm = tmp.path().join("bad.csv");
    std::fs::write(&rpm, "rpm0,rpm1,rpm2,rpm3\n1,2,3,4\n1,2,oops,4\n").unwrap();
    let (rpm, out_s) = (rpm.to_str().unwrap(), out.to_str().unwrap());
    expect_failure(
        &["simulate", "--init", "0,0,1", "--rpm", rpm, "--out", out_s],
        &["bad.csv", "line 3", "rpm2", "not a number"],
    );
    expect_failure(
        &["simulate", "--init", "0,0,1", "--out", out_s],
        &["--replay", "--rpm"],
    );
    expect_failure(
        &[
            "simulate",
            "--replay",
            "/nonexistent/in.csv",
            "--out",
            out_s,
        ],
        &["/nonexistent/in.csv"],
    );
    assert!(!out.exists());
    assert_eq!(
        tmp.path().read_dir().unwrap().count(),
        1,
        "only the input file"
    );
}
