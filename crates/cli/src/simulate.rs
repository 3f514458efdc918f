//! `cppo simulate`: fly RPM commands open-loop through the simulator and write the trajectory
//! as CSV, in the format of the gym-pybullet-drones reference files.
//!
//! Input is either a reference file (`--replay IN.csv`: row 0 gives the initial state, rows
//! 1.. the RPMs of each control step) or a start position and an RPM file (`--init x,y,z
//! --rpm RPMS.csv`, columns `rpm0..rpm3`, one row per control step, starting level and at
//! rest). The output has one row per control step, row 0 being the initial state, with the
//! columns of [`HEADER`]; floats are written in shortest round-trip form (Python `repr`
//! style), so they parse back to exactly the simulated values.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use cppo_dynamics::{DroneParams, DroneState, Physics, SimConfig, World};

/// Largest RPM accepted in an input file: 5 × the Crazyflie's largest RPM (`MAX_RPM` =
/// 21702.6). Beyond it the simulated thrust is not a drone's, and at 1e300 the state overflows.
pub const RPM_LIMIT: f64 = 5.0 * cppo_dynamics::MAX_RPM;

/// Longest line accepted in an input CSV (bytes): a real row is ~400 bytes; a device such
/// as `/dev/zero` or a binary file is refused instead of filling the memory.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// Columns of the output file (those of the reference trajectories).
pub const HEADER: &str =
    "step,t,x,y,z,qx,qy,qz,qw,roll,pitch,yaw,vx,vy,vz,wx,wy,wz,rpm0,rpm1,rpm2,rpm3,contact";

/// Where `cppo simulate` takes its commands from.
#[derive(Debug, Clone, PartialEq)]
pub enum Commands {
    /// A reference CSV: row 0 the initial state, rows 1.. the commands (`--replay`).
    Replay(PathBuf),
    /// A start position, level and at rest, and a CSV of commands (`--init`, `--rpm`).
    Rpm {
        /// Start position, m.
        init: [f64; 3],
        /// CSV of commands, columns rpm0..rpm3.
        rpm: PathBuf,
    },
}

/// Arguments of `cppo simulate`, validated.
#[derive(Debug, Clone)]
pub struct SimulateRequest {
    /// Physics mode.
    pub physics: Physics,
    /// Control rate, Hz.
    pub ctrl_hz: u32,
    /// Physics rate, Hz.
    pub physics_hz: u32,
    /// The commands.
    pub commands: Commands,
    /// Output CSV.
    pub out: PathBuf,
}

/// Runs `cppo simulate`.
pub fn run(req: &SimulateRequest) -> Result<()> {
    let (init, commands) = match &req.commands {
        Commands::Replay(path) => read_replay(path)?,
        Commands::Rpm { init, rpm } => (DroneState::at_rest(*init), read_rpm_file(rpm)?),
    };
    let config = SimConfig {
        pyb_hz: req.physics_hz,
        ctrl_hz: req.ctrl_hz,
        ..SimConfig::new(req.physics)
    };
    let mut world = World::new(DroneParams::cf2x(), config)
        .map_err(|e| anyhow!("invalid simulator settings: {e}"))?;
    world.add_drone(init);

    let mut text = String::with_capacity(400 * (commands.len() + 2));
    text.push_str(HEADER);
    text.push('\n');
    write_row(&mut text, 0, req.ctrl_hz, world.drone(0), &[0.0; 4]);
    for (k, rpm) in commands.iter().enumerate() {
        world.step_control(std::slice::from_ref(rpm));
        let s = world.drone(0);
        let finite = s
            .pos
            .iter()
            .chain(&s.vel)
            .chain(&s.ang_vel)
            .chain(&s.quat)
            .all(|v| v.is_finite());
        if !finite {
            bail!(
                "command {} (RPMs {rpm:?}): the simulated state is no longer finite; nothing was written",
                k + 1
            );
        }
        write_row(&mut text, k + 1, req.ctrl_hz, s, rpm);
    }
    crate::experiment::write_atomic(&req.out, text.as_bytes())
}

/// One output row.
fn write_row(out: &mut String, step: usize, ctrl_hz: u32, s: &DroneState, rpm: &[f64; 4]) {
    let t = step as f64 / f64::from(ctrl_hz);
    let q = s.reported_quat();
    let rpy = s.rpy();
    let _ = write!(out, "{step},{}", py_float(t));
    for v in s
        .pos
        .iter()
        .chain(&q)
        .chain(&rpy)
        .chain(&s.vel)
        .chain(&s.ang_vel)
        .chain(rpm)
    {
        let _ = write!(out, ",{}", py_float(*v));
    }
    let _ = writeln!(out, ",{}", s.contact);
}

/// Shortest round-trip decimal form of `x`, spelled as Python's `repr` (`0.0`, `-0.0`,
/// `1e-05`, `1.5e+16`, `inf`, `nan`).
pub fn py_float(x: f64) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    let s = format!("{x:?}");
    match s.split_once('e') {
        None => s,
        Some((mantissa, exp)) => {
            let (sign, digits) = match exp.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', exp),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
    }
}

/// "x,y,z" → [x, y, z].
pub fn parse_init(s: &str) -> Result<[f64; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || anyhow!("--init {s:?}: expected three finite numbers x,y,z (m)");
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut p = [0.0; 3];
    for (v, part) in p.iter_mut().zip(&parts) {
        *v = part.parse::<f64>().map_err(|_| bad())?;
        if !v.is_finite() {
            return Err(bad());
        }
    }
    Ok(p)
}

/// A reader that fails on a line longer than [`MAX_LINE_BYTES`].
struct LineLimit<R> {
    inner: R,
    line_len: usize,
    line: u64,
}

impl<R> LineLimit<R> {
    fn new(inner: R) -> Self {
        LineLimit {
            inner,
            line_len: 0,
            line: 1,
        }
    }
}

impl<R: std::io::Read> std::io::Read for LineLimit<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                self.line_len = 0;
                self.line += 1;
            } else {
                self.line_len += 1;
                if self.line_len > MAX_LINE_BYTES {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!(
                            "line {} is longer than {MAX_LINE_BYTES} bytes (not an RPM table)",
                            self.line
                        ),
                    ));
                }
            }
        }
        Ok(n)
    }
}

/// A CSV file read into memory with its column names.
struct Sheet {
    path: PathBuf,
    columns: Vec<String>,
    /// (line number in the file, cells).
    rows: Vec<(u64, csv::StringRecord)>,
}

impl Sheet {
    fn read(path: &Path) -> Result<Sheet> {
        let name = path.display();
        let file = std::fs::File::open(path).with_context(|| format!("cannot read {name}"))?;
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(LineLimit::new(std::io::BufReader::new(file)));
        let columns = reader
            .headers()
            .with_context(|| format!("cannot read the header of {name}"))?
            .iter()
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.with_context(|| format!("cannot read {name}"))?;
            let line = record.position().map_or(0, |p| p.line());
            rows.push((line, record));
        }
        Ok(Sheet {
            path: path.to_path_buf(),
            columns,
            rows,
        })
    }

    /// Indices of the named columns; an error naming the file and the first missing column.
    fn find<const N: usize>(&self, names: [&str; N]) -> Result<[usize; N]> {
        let mut out = [0; N];
        for (o, name) in out.iter_mut().zip(names) {
            *o = self
                .columns
                .iter()
                .position(|c| c == name)
                .ok_or_else(|| anyhow!("{}: missing column {name:?}", self.path.display()))?;
        }
        Ok(out)
    }

    /// Row `i`'s values in columns `idx` (named `names`), as finite numbers.
    fn numbers<const N: usize>(
        &self,
        i: usize,
        idx: [usize; N],
        names: [&str; N],
    ) -> Result<[f64; N]> {
        let (line, record) = &self.rows[i];
        let mut out = [0.0; N];
        for k in 0..N {
            let cell = record.get(idx[k]).unwrap_or("");
            let v: f64 = cell.parse().map_err(|_| {
                anyhow!(
                    "{}: line {line}, column {}: {cell:?} is not a number",
                    self.path.display(),
                    names[k]
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{}: line {line}, column {}: {cell:?} is not finite",
                    self.path.display(),
                    names[k]
                );
            }
            out[k] = v;
        }
        Ok(out)
    }

    /// RPM rows `from..`: finite, >= 0 and at most [`RPM_LIMIT`].
    fn rpms(&self, from: usize) -> Result<Vec<[f64; 4]>> {
        const NAMES: [&str; 4] = ["rpm0", "rpm1", "rpm2", "rpm3"];
        let idx = self.find(NAMES)?;
        let mut out = Vec::with_capacity(self.rows.len().saturating_sub(from));
        for i in from..self.rows.len() {
            let rpm = self.numbers(i, idx, NAMES)?;
            if let Some(k) = rpm.iter().position(|v| *v < 0.0) {
                bail!(
                    "{}: line {}, column {}: RPM {} is negative",
                    self.path.display(),
                    self.rows[i].0,
                    NAMES[k],
                    rpm[k]
                );
            }
            if let Some(k) = rpm.iter().position(|v| *v > RPM_LIMIT) {
                bail!(
                    "{}: line {}, column {}: RPM {} is beyond {RPM_LIMIT:.0} (5 × the \
                     Crazyflie's largest RPM)",
                    self.path.display(),
                    self.rows[i].0,
                    NAMES[k],
                    rpm[k]
                );
            }
            out.push(rpm);
        }
        Ok(out)
    }
}

/// Reference file → (initial state, commands).
fn read_replay(path: &Path) -> Result<(DroneState, Vec<[f64; 4]>)> {
    const STATE: [&str; 13] = [
        "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz",
    ];
    let sheet = Sheet::read(path)?;
    let idx = sheet.find(STATE)?;
    if sheet.rows.is_empty() {
        bail!(
            "{}: no data rows (row 0 must hold the initial state)",
            path.display()
        );
    }
    let v = sheet.numbers(0, idx, STATE)?;
    let quat = [v[3], v[4], v[5], v[6]];
    let norm = quat.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-6 {
        bail!(
            "{}: line {}: quaternion (qx, qy, qz, qw) has length {norm}, expected 1",
            path.display(),
            sheet.rows[0].0
        );
    }
    let state = DroneState::new(
        [v[0], v[1], v[2]],
        quat,
        [v[7], v[8], v[9]],
        [v[10], v[11], v[12]],
    );
    Ok((state, sheet.rpms(1)?))
}

/// RPM file → commands.
fn read_rpm_file(path: &Path) -> Result<Vec<[f64; 4]>> {
    Sheet::read(path)?.rpms(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::SimulateArgs;

    #[test]
    fn floats_are_written_like_python_repr() {
        let cases = [
            (0.0, "0.0"),
            (-0.0, "-0.0"),
            (1.0, "1.0"),
            (1e-5, "1e-05"),
            (0.0001, "0.0001"),
            (7.8756597560045e-07, "7.8756597560045e-07"),
            (0.03333333333333333, "0.03333333333333333"),
            (1e16, "1e+16"),
            (1.5e300, "1.5e+300"),
            (1234567890123456.0, "1234567890123456.0"),
            (-2.2303359500645825e-05, "-2.2303359500645825e-05"),
            (f64::INFINITY, "inf"),
        ];
        for (x, s) in cases {
            assert_eq!(py_float(x), s);
            if x.is_finite() {
                assert_eq!(s.parse::<f64>().unwrap().to_bits(), x.to_bits());
            }
        }
    }

    #[test]
    fn init_parses_three_numbers() {
        assert_eq!(parse_init("0, -1.5,2").unwrap(), [0.0, -1.5, 2.0]);
        assert!(parse_init("1,2").is_err());
        assert!(parse_init("1,2,x").is_err());
        assert!(parse_init("1,2,inf").is_err());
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

    /// Runs `cppo simulate` with these arguments, the way the binary does.
    fn run_args(a: &SimulateArgs) -> Result<()> {
        run(&a.request()?)
    }

    fn args(out: &Path) -> SimulateArgs {
        SimulateArgs {
            physics: Physics::Pyb,
            ctrl_hz: 30,
            physics_hz: 240,
            replay: None,
            init: None,
            rpm: None,
            out: out.to_path_buf(),
        }
    }

    /// The PYB modes reproduce the reference bit for bit while airborne, so the text of every
    /// row before the first contact must be identical.
    #[test]
    fn replay_writes_the_reference_rows_verbatim() {
        let dir = reference_dir();
        let tmp = tempfile::tempdir().unwrap();
        for (name, physics, hz) in [
            ("c_roll_pyb_ctrl30.csv", Physics::Pyb, 30),
            (
                "e_random_seed1_pyb_gnd_drag_dw_ctrl30.csv",
                Physics::PybGndDragDw,
                30,
            ),
            ("e_random_seed1_pyb_drag_ctrl240.csv", Physics::PybDrag, 240),
        ] {
            let out = tmp.path().join(name);
            let mut a = args(&out);
            a.physics = physics;
            a.ctrl_hz = hz;
            a.replay = Some(dir.join(name));
            run_args(&a).unwrap();
            let ours = std::fs::read_to_string(&out).unwrap();
            let reference = std::fs::read_to_string(dir.join(name)).unwrap();
            let (ours, reference): (Vec<&str>, Vec<&str>) =
                (ours.lines().collect(), reference.lines().collect());
            assert_eq!(ours.len(), reference.len());
            assert_eq!(ours[0], HEADER);
            let mut compared = 0;
            for (o, r) in ours.iter().zip(&reference).skip(1) {
                if !r.ends_with(",0") || !o.ends_with(",0") {
                    break;
                }
                assert_eq!(o, r, "{name}");
                compared += 1;
            }
            assert!(compared > 30, "{name}: {compared} rows");
            assert!(!tmp.path().read_dir().unwrap().any(|e| e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".tmp-")));
        }
    }

    #[test]
    fn init_and_rpm_file_fly_the_commands() {
        let tmp = tempfile::tempdir().unwrap();
        let rpm = tmp.path().join("rpm.csv");
        let hover = cppo_dynamics::HOVER_RPM;
        std::fs::write(&rpm, format!("rpm0,rpm1,rpm2,rpm3\n{hover},{hover},{hover},{hover}\n{hover},{hover},{hover},{hover}\n")).unwrap();
        let out = tmp.path().join("out.csv");
        let mut a = args(&out);
        a.init = Some("0,0,1".into());
        a.rpm = Some(rpm);
        run_args(&a).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(
            lines[1].starts_with("0,0.0,0.0,0.0,1.0,0.0,0.0,0.0,1.0,0.0,-0.0,0.0,"),
            "{}",
            lines[1]
        );
        assert!(
            lines[3].starts_with("2,0.06666666666666667,0.0,0.0,1.0,"),
            "{}",
            lines[3]
        );
    }

    fn expect_error(a: &SimulateArgs, needles: &[&str]) {
        let err = format!("{:#}", run_args(a).unwrap_err());
        for n in needles {
            assert!(err.contains(n), "{err:?} lacks {n:?}");
        }
        assert!(!a.out.exists(), "output written despite the error");
    }

    #[test]
    fn bad_inputs_give_one_clear_error_and_no_output() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out.csv");
        let file = |name: &str, text: &str| {
            let p = tmp.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let with_rpm = |p: PathBuf| {
            let mut a = args(&out);
            a.init = Some("0,0,1".into());
            a.rpm = Some(p);
            a
        };
        expect_error(
            &with_rpm(file("a.csv", "rpm0,rpm1,rpm3\n1,2,3\n")),
            &["a.csv", "missing column", "rpm2"],
        );
        expect_error(
            &with_rpm(file("b.csv", "rpm0,rpm1,rpm2,rpm3\n1,2,3,4\n1,x,3,4\n")),
            &["b.csv", "line 3", "rpm1", "not a number"],
        );
        expect_error(
            &with_rpm(file("c.csv", "rpm0,rpm1,rpm2,rpm3\n1,2,-3,4\n")),
            &["c.csv", "line 2", "rpm2", "negative"],
        );
        expect_error(
            &with_rpm(file("d.csv", "rpm0,rpm1,rpm2,rpm3\n1,2,3,inf\n")),
            &["d.csv", "line 2", "rpm3", "finite"],
        );
        expect_error(
            &with_rpm(tmp.path().join("missing.csv")),
            &["missing.csv", "cannot read"],
        );
        let mut a = with_rpm(file("e.csv", "rpm0,rpm1,rpm2,rpm3\n1,2,3,4\n"));
        a.ctrl_hz = 7;
        expect_error(&a, &["multiple of control rate"]);
        let mut a = args(&out);
        a.init = Some("0,0,1".into());
        expect_error(&a, &["--replay", "--init", "--rpm"]);
        let mut a = args(&out);
        a.replay = Some(file("f.csv", "x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy\n"));
        expect_error(&a, &["f.csv", "missing column", "wz"]);
    }
}
