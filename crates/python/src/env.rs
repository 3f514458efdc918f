//! `NavCore`: one navigation environment behind `cppo.CppoEnv` (python/cppo/env.py).

use crate::config::{env_config, from_toml, to_toml};
use crate::convert::{guard, overrides, to_py, value_error};
use cppo_env::{
    obs_layout, stream_rng, CrashKind, EnvConfig, EnvSnapshot, NavEnv, Obstacle, RngState,
    StepInfo, ACT_DIM,
};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Crash causes by code: 0 is no crash, `k` is `CRASH_NAMES[k]`.
pub const CRASH_NAMES: [&str; 6] = ["", "floor", "obstacle", "tilt", "out_of_arena", "too_far"];

/// The code of a crash in [`CRASH_NAMES`].
pub fn crash_code(c: Option<CrashKind>) -> u8 {
    match c {
        None => 0,
        Some(CrashKind::Floor) => 1,
        Some(CrashKind::Obstacle) => 2,
        Some(CrashKind::Tilt) => 3,
        Some(CrashKind::OutOfArena) => 4,
        Some(CrashKind::TooFar) => 5,
    }
}

/// Lower and upper bounds of every observation entry (by name, see `obs_layout`): finite
/// only where the task bounds the value (angles, flags, past actions, sizes); positions,
/// velocities and distances are unbounded (the last observation of an episode may lie
/// outside the arena).
pub fn obs_bounds(cfg: &EnvConfig) -> (Vec<f32>, Vec<f32>) {
    let pi = std::f64::consts::PI as f32;
    let half_pi = std::f64::consts::FRAC_PI_2 as f32;
    let inf = f32::INFINITY;
    obs_layout(cfg)
        .iter()
        .map(|name| match name.as_str() {
            "roll" | "yaw" => (-pi, pi),
            "pitch" => (-half_pi, half_pi),
            n if n.starts_with("act_t-") => (-1.0, 1.0),
            n if n.ends_with("_present") => (0.0, 1.0),
            n if n.ends_with("_size") => (0.0, inf),
            _ => (-inf, inf),
        })
        .unzip()
}

/// Episode totals of a finished episode: return, cost, length, goal reached, smallest
/// clearance.
pub type EpisodeTotals = (f64, f64, u32, bool, f64);

fn totals(i: &StepInfo) -> EpisodeTotals {
    (
        i.ep_return,
        i.ep_cost,
        i.ep_len,
        i.ep_goal,
        i.ep_min_clearance,
    )
}

/// A layout as plain Python data (start, goal, obstacles as dicts in the TOML form).
pub fn layout_dict<'py>(py: Python<'py>, env: &NavEnv) -> PyResult<Bound<'py, PyDict>> {
    let l = env.layout();
    let d = PyDict::new(py);
    d.set_item("start", l.start.to_vec())?;
    d.set_item("goal", l.goal.to_vec())?;
    let obstacles = l
        .obstacles()
        .iter()
        .map(|o: &Obstacle| {
            let v = toml::Value::try_from(o).map_err(|e| value_error(e.to_string()))?;
            to_py(py, &v)
        })
        .collect::<PyResult<Vec<_>>>()?;
    d.set_item("obstacles", obstacles)?;
    Ok(d)
}

/// Everything `pickle` needs to rebuild a `NavCore` exactly.
#[derive(Serialize, Deserialize)]
struct NavState {
    config_toml: String,
    snapshot: EnvSnapshot,
    seeder: RngState,
}

/// One environment; Python's `cppo.CppoEnv` wraps it. Episode seeds come from stream 0 of
/// the seed given to its `seed` method; an episode is a pure function of its episode seed.
#[pyclass(module = "cppo._core", name = "NavCore")]
#[derive(Clone)]
pub struct NavCore {
    env: NavEnv,
    seeder: ChaCha8Rng,
    obs: Vec<f32>,
}

impl NavCore {
    fn from_config(cfg: &EnvConfig) -> PyResult<Self> {
        let env = NavEnv::new(cfg).map_err(|e| value_error(e.to_string()))?;
        let obs = vec![0.0; env.obs_dim()];
        Ok(Self {
            env,
            seeder: stream_rng(0, 0),
            obs,
        })
    }

    fn obs_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.obs)
    }
}

#[pymethods]
impl NavCore {
    /// A new environment from `[env]` keys (nested dicts or dotted keys); `ValueError`
    /// naming the key on a bad one.
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        guard(|| {
            let cfg = env_config(&overrides(kwargs)?).map_err(value_error)?;
            Self::from_config(&cfg)
        })
    }

    /// A new environment from the TOML text of an `[env]` table.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        guard(|| Self::from_config(&from_toml(text).map_err(value_error)?))
    }

    /// Observation length.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// Episode length limit, control steps.
    #[getter]
    fn horizon(&self) -> u32 {
        self.env.horizon()
    }

    /// The resolved task as TOML text.
    fn config_toml(&self) -> String {
        to_toml(self.env.config())
    }

    /// The resolved task as a dict (the `[env]` keys).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        guard(|| {
            let v =
                toml::Value::try_from(self.env.config()).map_err(|e| value_error(e.to_string()))?;
            to_py(py, &v)
        })
    }

    /// Names of the observation entries.
    fn obs_layout(&self) -> Vec<String> {
        obs_layout(self.env.config())
    }

    /// (low, high) bounds of the observation entries.
    fn obs_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (lo, hi) = obs_bounds(self.env.config());
        (PyArray1::from_vec(py, lo), PyArray1::from_vec(py, hi))
    }

    /// Restarts the episode-seed stream: stream 0 of `seed`.
    fn seed(&mut self, seed: u64) {
        self.seeder = stream_rng(seed, 0);
    }

    /// Starts an episode (with `episode_seed`, or the next one of the stream); returns the
    /// first observation and the episode seed.
    #[pyo3(signature = (episode_seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        episode_seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, u64)> {
        guard(|| {
            let s = episode_seed.unwrap_or_else(|| self.seeder.next_u64());
            self.env.reset(s, &mut self.obs);
            Ok((self.obs_array(py), s))
        })
    }

    /// One step with a float32 action of 4 entries (clipped to [-1, 1]). Returns (obs,
    /// reward, terminated, truncated, cost, goal_reached, crash code, clearance,
    /// goal_distance, episode totals or None).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        guard(|| {
            let a = action.as_array();
            if a.len() != ACT_DIM {
                return Err(value_error(format!(
                    "action has {} entries, expected {ACT_DIM}",
                    a.len()
                )));
            }
            let act = [a[0], a[1], a[2], a[3]];
            let i = self.env.step(&act, &mut self.obs);
            let ended = (i.terminated || i.truncated).then(|| totals(&i));
            (
                self.obs_array(py),
                i.reward,
                i.terminated,
                i.truncated,
                i.cost,
                i.goal_reached,
                crash_code(i.crash),
                i.clearance,
                i.goal_distance,
                ended,
            )
                .into_pyobject(py)
        })
    }

    /// The drone's full state in float64: position, quaternion (x, y, z, w), Euler angles,
    /// velocity, angular velocity (world frame) and the last rotor RPMs.
    fn drone_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.env.drone();
        let d = PyDict::new(py);
        d.set_item("position", s.pos.to_vec())?;
        d.set_item("quaternion", s.quat.to_vec())?;
        d.set_item("rpy", s.rpy().to_vec())?;
        d.set_item("velocity", s.vel.to_vec())?;
        d.set_item("angular_velocity", s.ang_vel.to_vec())?;
        d.set_item("rpm", s.last_rpm.to_vec())?;
        Ok(d)
    }

    /// Start, goal and obstacles of the current episode.
    fn layout<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        layout_dict(py, &self.env)
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    /// Pickle support: the configuration, the episode state and the seed stream position.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let me = slf.borrow();
        let state = NavState {
            config_toml: to_toml(me.env.config()),
            snapshot: me.env.snapshot(),
            seeder: RngState::capture(&me.seeder),
        };
        let bytes = serde_json::to_vec(&state).map_err(|e| value_error(e.to_string()))?;
        let ctor = slf.get_type().getattr("_from_state")?;
        Ok((ctor, (PyBytes::new(slf.py(), &bytes),)))
    }

    /// Rebuilds a pickled `NavCore`.
    #[staticmethod]
    fn _from_state(state: &[u8]) -> PyResult<Self> {
        guard(|| {
            let st: NavState = serde_json::from_slice(state)
                .map_err(|e| value_error(format!("damaged NavCore state: {e}")))?;
            let mut me = Self::from_config(&from_toml(&st.config_toml).map_err(value_error)?)?;
            me.env.restore(&st.snapshot).map_err(value_error)?;
            me.env.write_obs(&mut me.obs);
            me.seeder = st.seeder.restore().map_err(value_error)?;
            Ok(me)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_follow_the_layout() {
        let mut cfg = EnvConfig::default();
        cfg.obs.last_actions = 2;
        let (lo, hi) = obs_bounds(&cfg);
        let names = obs_layout(&cfg);
        assert_eq!(lo.len(), names.len());
        let at = |n: &str| names.iter().position(|x| x == n).unwrap();
        assert_eq!(hi[at("pitch")], std::f32::consts::FRAC_PI_2);
        assert_eq!(
            (lo[at("obst0_present")], hi[at("obst0_present")]),
            (0.0, 1.0)
        );
        assert_eq!((lo[at("act_t-1_3")], hi[at("act_t-1_3")]), (-1.0, 1.0));
        assert_eq!(lo[at("x")], f32::NEG_INFINITY);
    }

    #[test]
    fn crash_codes_name_the_crash() {
        for k in [
            CrashKind::Floor,
            CrashKind::Obstacle,
            CrashKind::Tilt,
            CrashKind::OutOfArena,
            CrashKind::TooFar,
        ] {
            assert_eq!(CRASH_NAMES[crash_code(Some(k)) as usize], k.name());
        }
        assert_eq!(CRASH_NAMES[crash_code(None) as usize], "");
    }
}
