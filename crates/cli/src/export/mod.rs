//! `cppo export`: a trained policy for use outside cppo — dependency-free C99 for the
//! Crazyflie's Cortex-M4 ([`c`]), an ONNX model with the normaliser inside the graph
//! ([`onnx`]), and the JSON model file of `cppo-nets` for numpy (`json`).
//!
//! Every format computes the same **mean-action map** as `cppo eval`:
//!
//! ```text
//! x_n    = clip((obs − mean) / sqrt(var + ε), −clip, clip)      (skipped if algo.norm_obs = false)
//! action = MLP(x_n)                                             (the Gaussian's mean)
//! rpm    = offset + gain · clip(action, −1, 1)                  (the task's action mapping)
//! ```
//!
//! with `offset` and `gain` given by the checkpoint's `env.action` ([`RpmMap`]): `hover_delta`
//! gives `offset = HOVER_RPM`, `gain = HOVER_RPM · env.action_scale`; `absolute` gives
//! `offset = gain = MAX_RPM / 2`.
//!
//! Files written to `--out DIR` (all computed in memory first, then written to temporary
//! files and renamed, so a failure leaves no partial file):
//!
//! | format | files |
//! | --- | --- |
//! | `c` | [`C_HEADER`], [`C_SOURCE`] |
//! | `onnx` | [`ONNX_FILE`] |
//! | `json` | [`JSON_FILE`] |
//! | `--test-vectors N` | [`TEST_VECTORS_FILE`]: N observations of mean-action rollouts with the Rust policy's actions and RPMs and the drone state they came from |
//!
//! The observations of the test vectors (and the few embedded in the C file) come from
//! deterministic mean-action episodes of the checkpoint's own task, episode seeds drawn
//! from stream [`STREAM_EXPORT_EPISODES`] of `--seed`, every [`SAMPLE_EVERY`]-th step, run
//! without the task's `[env.perturb]` perturbations (so each observation is exactly the
//! recorded drone state's).

pub mod c;
pub mod layout;
pub mod onnx;

use crate::eval_cmd::load_checkpoint;
use crate::experiment::ensure_dir;
use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::{ExperimentConfig, LoadedPolicy, TrainerState};
use cppo_dynamics::DroneParams;
use cppo_env::{stream_rng, ActionMode, NavEnv, ACT_DIM};
use cppo_nets::{Activation, ModelFile};
use ndarray::Array2;
use rand::RngCore;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// C header written by `--format c`.
pub const C_HEADER: &str = "cppo_policy.h";
/// C source written by `--format c`.
pub const C_SOURCE: &str = "cppo_policy.c";
/// ONNX model written by `--format onnx`.
pub const ONNX_FILE: &str = "cppo_policy.onnx";
/// Policy-only model file written by `--format json`.
pub const JSON_FILE: &str = "cppo_policy.json";
/// Test vectors written by `--test-vectors N`.
pub const TEST_VECTORS_FILE: &str = "test_vectors.csv";
/// Stream of `--seed` from which the rollout episode seeds are drawn (apart from training's
/// streams `0..num_envs` and evaluation's `2⁴¹`, `2⁴¹ + 1`).
pub const STREAM_EXPORT_EPISODES: u64 = (1 << 41) + 2;
/// One observation in this many steps of a rollout is kept (more episodes, less correlation).
pub const SAMPLE_EVERY: usize = 3;
/// Observations embedded in the C file for `cppo_policy_self_test()`.
pub const EMBEDDED_TESTS: usize = 8;

/// The formats, as `--format` names them.
const FORMATS: [&str; 3] = ["c", "onnx", "json"];

/// Arguments of `cppo export`, validated.
#[derive(Debug, Clone)]
pub struct ExportRequest {
    /// Checkpoint written by `cppo train`.
    pub checkpoint: PathBuf,
    /// Output formats, sorted, each once.
    pub formats: Vec<Format>,
    /// Output folder.
    pub out: PathBuf,
    /// Rollout observations for test_vectors.csv (0: none).
    pub test_vectors: usize,
    /// Seed of the rollout episodes.
    pub seed: u64,
}

/// The output formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Format {
    /// C99 header and source.
    C,
    /// ONNX model.
    Onnx,
    /// JSON model file.
    Json,
}

/// Parses `--format`: one or more of `c`, `onnx`, `json`, separated by commas.
pub fn parse_formats(s: &str) -> Result<Vec<Format>> {
    let mut out = Vec::new();
    for name in s.split(',') {
        let f = match name.trim() {
            "c" => Format::C,
            "onnx" => Format::Onnx,
            "json" => Format::Json,
            other => bail!(
                "--format {other:?}: unknown format, expected one of {} (or several separated by commas)",
                FORMATS.join(", ")
            ),
        };
        if !out.contains(&f) {
            out.push(f);
        }
    }
    out.sort();
    Ok(out)
}

/// Everything the exporters need, read from a checkpoint.
#[derive(Debug, Clone)]
pub struct ExportModel {
    /// The checkpoint path, as given.
    pub checkpoint: String,
    /// The model file.
    pub model: ModelFile,
    /// The trainer state (epoch, env steps).
    pub state: TrainerState,
    /// The stored experiment.
    pub cfg: ExperimentConfig,
    /// `fnv1a64:` and the FNV-1a 64 hash of the stored resolved experiment (TOML), hex.
    pub config_hash: String,
    /// Layers: weights (`in × out`, row-major: entry (i, j) at `i·out + j`), biases, sizes and
    /// activations, as `f32`.
    pub layers: Vec<DenseLayer>,
    /// Normaliser mean and 1/√(var + ε) as `f32`, and the clip; `None` if the run did not
    /// normalise observations.
    pub norm: Option<FrozenNorm>,
    /// The action → RPM map.
    pub rpm: RpmMap,
    /// Observation names.
    pub obs_layout: Vec<String>,
}

/// One dense layer of the mean network, `f32`.
#[derive(Debug, Clone)]
pub struct DenseLayer {
    /// Input width.
    pub n_in: usize,
    /// Output width.
    pub n_out: usize,
    /// `n_in × n_out`, row-major.
    pub weight: Vec<f32>,
    /// `n_out` entries.
    pub bias: Vec<f32>,
    /// Activation after the layer.
    pub activation: Activation,
}

/// The frozen observation normaliser.
///
/// The mean is split into two floats, `mean = mean_hi + mean_lo` (to about 2⁻⁴⁸ relative):
/// features that hardly vary (an obstacle's size on a fixed layout) have 1/√(var + ε) near
/// 10⁴, so one rounding of the mean to `f32` would move their normalised value by ~10⁻⁴.
/// `(x − mean_hi) − mean_lo` is exact in the first subtraction whenever x is within a factor
/// 2 of the mean (Sterbenz), which is exactly the case of those features.
#[derive(Debug, Clone)]
pub struct FrozenNorm {
    /// Mean per observation entry, rounded to `f32`.
    pub mean: Vec<f32>,
    /// What the rounding left out: `(mean − mean_hi)` rounded to `f32`.
    pub mean_lo: Vec<f32>,
    /// 1 / √(var + ε) per entry.
    pub inv_std: Vec<f32>,
    /// Clip of normalised values (symmetric).
    pub clip: f32,
}

/// rpm = offset + gain · clip(action, −1, 1); NaN actions give `offset` in the Rust env.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpmMap {
    /// The mode's name in the experiment file.
    pub mode: &'static str,
    /// RPM at action 0.
    pub offset: f64,
    /// RPM per unit action.
    pub gain: f64,
}

impl RpmMap {
    /// The mapping of a task's `env.action` and `env.action_scale` on the CF2.x airframe;
    /// `None` for the `velocity` modes, whose RPMs come from a flight controller.
    pub fn of(cfg: &cppo_env::EnvConfig) -> Option<Self> {
        let p = DroneParams::cf2x();
        match cfg.action {
            ActionMode::HoverDelta => Some(RpmMap {
                mode: "hover_delta",
                offset: p.hover_rpm(),
                gain: p.hover_rpm() * cfg.action_scale,
            }),
            ActionMode::Absolute => Some(RpmMap {
                mode: "absolute",
                offset: p.max_rpm() / 2.0,
                gain: p.max_rpm() / 2.0,
            }),
            ActionMode::Velocity | ActionMode::VelocityLinear => None,
        }
    }
}

/// FNV-1a, 64 bits: a small, fixed, dependency-free hash for naming configurations.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl ExportModel {
    /// Reads and checks a checkpoint of `cppo train`. Errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        let (model, state, cfg) = load_checkpoint(path)?;
        cfg.validate()
            .map_err(|e| anyhow!("{}: invalid stored setting: {e}", path.display()))?;
        let policy = model
            .policy::<f32>()
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let env_dim = cppo_env::obs_dim(&cfg.task_env());
        if policy.obs_dim() != env_dim || policy.act_dim() != ACT_DIM {
            bail!(
                "{}: the policy maps {} observations to {} actions, its task has {env_dim} and {ACT_DIM}",
                path.display(),
                policy.obs_dim(),
                policy.act_dim()
            );
        }
        let spec = policy.spec().clone();
        let layers = (0..spec.num_layers())
            .map(|l| {
                let w = policy.weight(l);
                DenseLayer {
                    n_in: w.nrows(),
                    n_out: w.ncols(),
                    weight: w.iter().copied().collect(),
                    bias: policy.bias(l).to_vec(),
                    activation: spec.activation(l),
                }
            })
            .collect();
        let norm = if cfg.algo.norm_obs {
            let n = model
                .normalizer()
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            Some(FrozenNorm {
                mean: n.mean().iter().map(|&m| m as f32).collect(),
                mean_lo: n
                    .mean()
                    .iter()
                    .map(|&m| (m - f64::from(m as f32)) as f32)
                    .collect(),
                inv_std: n
                    .var()
                    .iter()
                    .map(|&v| (1.0 / (v + n.epsilon()).sqrt()) as f32)
                    .collect(),
                // An infinite clip (no clipping) stays infinite; C and ONNX get f32::MAX.
                clip: (n.clip().min(f64::from(f32::MAX))) as f32,
            })
        } else {
            None
        };
        // The exported code maps actions to RPMs itself; a velocity command needs the
        // firmware's own velocity controller instead, which the export does not target yet.
        let rpm = RpmMap::of(&cfg.env).ok_or_else(|| {
            anyhow!(
                "{}: env.action = \"{}\" cannot be exported: the C and ONNX exports map \
                 actions to rotor RPMs (\"hover_delta\" or \"absolute\"); feed this policy's \
                 velocity commands to the flight controller's velocity setpoint instead",
                path.display(),
                cfg.env.action.name()
            )
        })?;
        if cfg.env.obs.frame != cppo_env::ObsFrame::World {
            bail!(
                "{}: env.obs.frame = \"heading\" cannot be exported: the flight controller's \
                 observation adapter writes world-frame vectors",
                path.display()
            );
        }
        if cfg.env.obs.goal_line {
            bail!(
                "{}: env.obs.goal_line = true cannot be exported: the flight controller's \
                 observation adapter does not compute the goal-line entries",
                path.display()
            );
        }
        if cfg.env.obs.waypoint {
            bail!(
                "{}: env.obs.waypoint = true cannot be exported: the flight controller's \
                 observation adapter does not search the waypoint path",
                path.display()
            );
        }
        let config_toml = state.config_toml.clone();
        Ok(Self {
            checkpoint: path.display().to_string(),
            rpm,
            obs_layout: model.obs_layout.clone(),
            config_hash: format!("fnv1a64:{:016x}", fnv1a64(config_toml.as_bytes())),
            model,
            state,
            cfg,
            layers,
            norm,
        })
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.layers[0].n_in
    }

    /// Widest layer output (the C forward pass's buffer size).
    pub fn max_width(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.n_out.max(l.n_in))
            .max()
            .unwrap_or(0)
    }

    /// Multiply-accumulates per inference (the dense layers).
    pub fn macs(&self) -> usize {
        self.layers.iter().map(|l| l.n_in * l.n_out).sum()
    }

    /// Lines describing the source of the export (for file headers).
    pub fn provenance(&self) -> Vec<String> {
        let sizes: Vec<String> = std::iter::once(self.obs_dim())
            .chain(self.layers.iter().map(|l| l.n_out))
            .map(|n| n.to_string())
            .collect();
        vec![
            format!("exported by cppo {}", env!("CARGO_PKG_VERSION")),
            format!(
                "checkpoint: {} (epoch {}, {} env steps)",
                self.checkpoint, self.state.epoch, self.state.env_steps
            ),
            format!(
                "config hash: {} (FNV-1a 64 of the resolved experiment stored in the checkpoint)",
                self.config_hash
            ),
            format!(
                "algorithm {}, scenario {}, physics {}, control {} Hz",
                format!("{:?}", self.cfg.algo.kind).to_lowercase(),
                self.cfg.env.scenario.name(),
                self.cfg.env.physics,
                self.cfg.env.ctrl_hz
            ),
            format!(
                "network {}, hidden {}, output {}; observation normaliser {}",
                sizes.join(" -> "),
                self.layers[0].activation.name(),
                self.layers[self.layers.len() - 1].activation.name(),
                match &self.norm {
                    Some(n) => format!("frozen, clip {}", n.clip),
                    None => "off".into(),
                }
            ),
            format!(
                "action -> rpm: {} (rpm = {} + {} * clip(action, -1, 1))",
                self.rpm.mode, self.rpm.offset, self.rpm.gain
            ),
        ]
    }
}

/// Observations from mean-action rollouts with the Rust policy's outputs.
#[derive(Debug, Clone, Default)]
pub struct Rollouts {
    /// Observation width.
    pub obs_dim: usize,
    /// `n × obs_dim` raw observations (before normalisation).
    pub obs: Vec<f32>,
    /// `n × 4` mean actions of the Rust policy (`f32`, unclipped).
    pub actions: Vec<f32>,
    /// `n × 4` RPMs of the Rust environment's action mapping.
    pub rpm: Vec<f64>,
    /// Per sample: episode index, step in the episode.
    pub index: Vec<(usize, u32)>,
    /// Per sample: position (3, m), reported quaternion x, y, z, w (4), world velocity (3,
    /// m/s), body rates (3, rad/s), goal (3, m): what a flight controller's state estimate and
    /// gyro give.
    pub state: Vec<[f64; 16]>,
    /// Per sample, with `env.obs.disturbance` only: the observer's state before the step that
    /// produced the observation — the estimate (3, m/s²), the velocity it differences against
    /// (3, m/s), the nominal thrust of the previous action (1, N; 0 at an episode's first
    /// step, where there is no previous one).
    pub observer: Vec<[f64; 7]>,
}

impl Rollouts {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }
}

/// Runs mean-action episodes of the checkpoint's task and keeps every [`SAMPLE_EVERY`]-th
/// step's observation until `n` are collected.
pub fn collect_rollouts(m: &ExportModel, n: usize, seed: u64) -> Result<Rollouts> {
    let mut loaded = LoadedPolicy::from_model(&m.model, m.cfg.algo.norm_obs)
        .map_err(|e| anyhow!("{}: {e}", m.checkpoint))?;
    // Without `[env.perturb]` (nominal airframe, no lag, no noise): the recorded drone state is
    // then exactly what produced each observation, which the flight adapter's test relies on.
    let env_cfg = cppo_env::EnvConfig {
        perturb: cppo_env::PerturbConfig::default(),
        ..m.cfg.task_env()
    };
    let mut env = NavEnv::new(&env_cfg).map_err(|e| anyhow!("{}: {e}", m.checkpoint))?;
    let d = env.obs_dim();
    let mut seeds = stream_rng(seed, STREAM_EXPORT_EPISODES);
    let mut raw = vec![0.0f32; d];
    let mut x = Array2::<f32>::zeros((1, d));
    let mut out = Rollouts {
        obs_dim: d,
        ..Rollouts::default()
    };
    let mut episode = 0usize;
    while out.len() < n {
        env.reset(seeds.next_u64(), &mut raw);
        let mut step = 0u32;
        // The observer's state before the step that produced `raw` (none before the first).
        let mut observer_before = [0.0f64; 7];
        loop {
            x.as_slice_mut().expect("contiguous").copy_from_slice(&raw);
            if loaded.norm_obs {
                loaded.norm.normalize(x.view_mut());
            }
            let a: Vec<f32> = loaded
                .policy
                .mean_action(x.view())
                .iter()
                .copied()
                .collect();
            if step as usize % SAMPLE_EVERY == 0 && out.len() < n {
                if m.cfg.env.obs.disturbance {
                    out.observer.push(observer_before);
                }
                let st = *env.drone();
                let q = st.reported_quat();
                let w = st.body_ang_vel();
                let g = env.layout().goal;
                out.obs.extend_from_slice(&raw);
                out.actions.extend_from_slice(&a);
                out.rpm.extend_from_slice(&env.action_to_rpm(&a));
                out.index.push((episode, step));
                out.state.push([
                    st.pos[0], st.pos[1], st.pos[2], q[0], q[1], q[2], q[3], st.vel[0], st.vel[1],
                    st.vel[2], w[0], w[1], w[2], g[0], g[1], g[2],
                ]);
            }
            if m.cfg.env.obs.disturbance {
                let (d, v) = env.disturbance_observer().unwrap_or_default();
                let rpm = env.action_to_rpm(&a);
                let thrust = DroneParams::cf2x().kf * rpm.iter().map(|w| w * w).sum::<f64>();
                observer_before = [d[0], d[1], d[2], v[0], v[1], v[2], thrust];
            }
            let info = env.step(&a, &mut raw);
            step += 1;
            if info.terminated || info.truncated {
                break;
            }
        }
        episode += 1;
    }
    Ok(out)
}

/// Column names of [`TEST_VECTORS_FILE`] after `episode,step` and the observation names.
pub const TEST_VECTOR_STATE_COLUMNS: [&str; 16] = [
    "pos_x", "pos_y", "pos_z", "quat_x", "quat_y", "quat_z", "quat_w", "vel_x", "vel_y", "vel_z",
    "gyro_x", "gyro_y", "gyro_z", "goal_x", "goal_y", "goal_z",
];

/// Column names of [`TEST_VECTORS_FILE`] after the state ones, with `env.obs.disturbance`
/// only: the observer's state before the step (see [`Rollouts::observer`]).
pub const TEST_VECTOR_OBSERVER_COLUMNS: [&str; 7] = [
    "prev_disturbance_ax",
    "prev_disturbance_ay",
    "prev_disturbance_az",
    "prev_vel_x",
    "prev_vel_y",
    "prev_vel_z",
    "prev_thrust",
];

/// [`TEST_VECTORS_FILE`]: `episode,step`, the observation (`obs_layout` names), `action_0..3`
/// (Rust mean action), `rpm_0..3` (Rust action mapping), then [`TEST_VECTOR_STATE_COLUMNS`]
/// (gyro = body rates in rad/s) and, with `env.obs.disturbance`,
/// [`TEST_VECTOR_OBSERVER_COLUMNS`]. Shortest round-trip numbers.
pub fn test_vectors_csv(m: &ExportModel, r: &Rollouts) -> String {
    let d = r.obs_dim;
    let mut s = String::with_capacity(r.len() * (d + 26) * 12);
    s.push_str("episode,step");
    for name in &m.obs_layout {
        s.push(',');
        s.push_str(name);
    }
    for j in 0..ACT_DIM {
        let _ = write!(s, ",action_{j}");
    }
    for j in 0..ACT_DIM {
        let _ = write!(s, ",rpm_{j}");
    }
    for c in TEST_VECTOR_STATE_COLUMNS {
        s.push(',');
        s.push_str(c);
    }
    if !r.observer.is_empty() {
        for c in TEST_VECTOR_OBSERVER_COLUMNS {
            s.push(',');
            s.push_str(c);
        }
    }
    s.push('\n');
    for k in 0..r.len() {
        let (e, t) = r.index[k];
        let _ = write!(s, "{e},{t}");
        for v in &r.obs[k * d..(k + 1) * d] {
            let _ = write!(s, ",{v}");
        }
        for v in &r.actions[k * ACT_DIM..(k + 1) * ACT_DIM] {
            let _ = write!(s, ",{v}");
        }
        for v in &r.rpm[k * ACT_DIM..(k + 1) * ACT_DIM] {
            let _ = write!(s, ",{v}");
        }
        for v in &r.state[k] {
            let _ = write!(s, ",{v}");
        }
        for v in r.observer.get(k).into_iter().flatten() {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// The policy-only model file for numpy: no critics, no trainer state; `extra.export` holds
/// the provenance and the action mapping. Without observation normalisation the normaliser
/// is the identity (mean 0, var 1, ε 0, clip `f32::MAX`), so the documented formula holds.
pub fn json_model(m: &ExportModel) -> Result<String> {
    let mut file = m.model.clone();
    file.value = None;
    file.cost_value = None;
    if m.norm.is_none() {
        let d = m.obs_dim();
        file.normalizer.mean = vec![0.0; d];
        file.normalizer.var = vec![1.0; d];
        file.normalizer.epsilon = 0.0;
        file.normalizer.clip = f64::from(f32::MAX);
    }
    file.extra = serde_json::json!({
        "export": {
            "cppo_version": env!("CARGO_PKG_VERSION"),
            "checkpoint": m.checkpoint,
            "epoch": m.state.epoch,
            "env_steps": m.state.env_steps,
            "config_hash": m.config_hash,
            "scenario": m.cfg.env.scenario.name(),
            "ctrl_hz": m.cfg.env.ctrl_hz,
            "action_mode": m.rpm.mode,
            "rpm_offset": m.rpm.offset,
            "rpm_gain": m.rpm.gain,
            "rpm_formula": "rpm = rpm_offset + rpm_gain * clip(action, -1, 1)",
        }
    });
    let mut text = file
        .to_json()
        .map_err(|e| anyhow!("{}: {e}", m.checkpoint))?;
    text.push('\n');
    Ok(text)
}

/// Writes `files` (name, bytes) into `dir` all-or-nothing: every file goes to a temporary
/// name first; only when all are written are they renamed into place. On failure the
/// temporary files are removed. A symlink is followed (the link stays); a target that is not
/// a regular file (a folder, FIFO, device) is refused before anything is written.
pub fn write_all_atomic(dir: &Path, files: &[(String, Vec<u8>)]) -> Result<()> {
    ensure_dir(dir)?;
    let mut targets = Vec::with_capacity(files.len());
    for (name, _) in files {
        let path = dir.join(name);
        let target = match std::fs::symlink_metadata(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => path,
            Err(e) => return Err(e).with_context(|| format!("cannot inspect {}", path.display())),
            Ok(m) if m.file_type().is_file() => path,
            Ok(m) if m.file_type().is_symlink() => {
                let t = std::fs::canonicalize(&path).with_context(|| {
                    format!(
                        "cannot write {}: a symlink to a missing file",
                        path.display()
                    )
                })?;
                if !t.is_file() {
                    bail!("cannot write {}: it links to something that is not a regular file; refusing to replace it", path.display());
                }
                t
            }
            Ok(_) => bail!(
                "cannot write {}: it is not a regular file; refusing to replace it",
                path.display()
            ),
        };
        targets.push(target);
    }
    let tmp_of = |target: &Path| {
        let name = target
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        target.with_file_name(format!(".{name}.tmp-{}-0", std::process::id()))
    };
    let cleanup = |upto: usize| {
        for t in &targets[..upto] {
            let _ = std::fs::remove_file(tmp_of(t));
        }
    };
    for (k, ((_, bytes), target)) in files.iter().zip(&targets).enumerate() {
        let tmp = tmp_of(target);
        let written = std::fs::File::create(&tmp).and_then(|mut f| {
            std::io::Write::write_all(&mut f, bytes)?;
            f.sync_all()
        });
        if let Err(e) = written {
            cleanup(k + 1);
            return Err(e).with_context(|| format!("cannot write {}", target.display()));
        }
    }
    for target in &targets {
        if let Err(e) = std::fs::rename(tmp_of(target), target) {
            cleanup(files.len());
            return Err(e).with_context(|| format!("cannot write {}", target.display()));
        }
    }
    for target in &targets {
        if let Some(d) = target.parent() {
            cppo_nets::atomic::sync_folder(d)
                .with_context(|| format!("cannot flush the folder of {}", target.display()))?;
        }
    }
    Ok(())
}

/// Runs `cppo export`.
pub fn run(req: &ExportRequest) -> Result<()> {
    let m = ExportModel::load(&req.checkpoint)?;
    let rollouts = collect_rollouts(&m, req.test_vectors.max(EMBEDDED_TESTS), req.seed)?;
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    for format in &req.formats {
        match format {
            Format::C => {
                let (h, src) = c::generate(&m, &rollouts)?;
                files.push((C_HEADER.into(), h.into_bytes()));
                files.push((C_SOURCE.into(), src.into_bytes()));
            }
            Format::Onnx => files.push((ONNX_FILE.into(), onnx::model_bytes(&m))),
            Format::Json => files.push((JSON_FILE.into(), json_model(&m)?.into_bytes())),
        }
    }
    if req.test_vectors > 0 {
        files.push((
            TEST_VECTORS_FILE.into(),
            test_vectors_csv(&m, &rollouts).into_bytes(),
        ));
    }
    write_all_atomic(&req.out, &files)?;
    for (name, bytes) in &files {
        println!("{} ({} bytes)", req.out.join(name).display(), bytes.len());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpm_map_is_the_environments_action_mapping() {
        for (mode, scale) in [
            (ActionMode::HoverDelta, 0.05),
            (ActionMode::HoverDelta, 0.3),
            (ActionMode::Absolute, 0.05),
        ] {
            let cfg = cppo_env::EnvConfig {
                action: mode,
                action_scale: scale,
                ..Default::default()
            };
            let mut env = NavEnv::new(&cfg).unwrap();
            let map = RpmMap::of(&cfg).unwrap();
            for a in [-3.0f32, -1.0, -0.25, 0.0, 0.7, 1.0, 2.0] {
                let rpm = env.action_to_rpm(&[a; 4]);
                let mine = map.offset + map.gain * f64::from(a).clamp(-1.0, 1.0);
                assert!(
                    (rpm[0] - mine).abs() <= 1e-9 * rpm[0].abs().max(1.0),
                    "{mode:?} {a}: {} vs {mine}",
                    rpm[0]
                );
            }
        }
    }

    #[test]
    fn formats_parse_and_unknown_ones_are_named() {
        assert_eq!(
            parse_formats("json,c,onnx,c").unwrap(),
            vec![Format::C, Format::Onnx, Format::Json]
        );
        let e = parse_formats("c,xml").unwrap_err().to_string();
        assert!(e.contains("\"xml\"") && e.contains("c, onnx, json"), "{e}");
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
