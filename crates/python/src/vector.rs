//! `VecCore`: N environments stepped in one call, behind `cppo.CppoVectorEnv`
//! (python/cppo/vector.py), with Gymnasium 1.x's three autoreset modes.

use crate::config::{env_config, from_toml, to_toml};
use crate::convert::{guard, overrides, value_error};
use crate::env::{crash_code, obs_bounds};
use cppo_env::{stream_rng, EnvSnapshot, NavEnv, RngState, StepInfo, ACT_DIM};
use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// An array of the wrong length (a bug of this file, not of the caller's input).
fn shape_error(e: numpy::ndarray::ShapeError) -> PyErr {
    pyo3::exceptions::PyRuntimeError::new_err(format!("VecCore.step: {e}"))
}

/// When a finished sub-environment restarts (Gymnasium's `AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum Autoreset {
    /// On the step after the one that ended it; that step's action is ignored.
    NextStep,
    /// At once; the last observation goes to `final_obs`.
    SameStep,
    /// Never; the user resets with a mask.
    Disabled,
}

impl Autoreset {
    fn parse(s: &str) -> PyResult<Self> {
        match s {
            "next_step" | "NextStep" => Ok(Self::NextStep),
            "same_step" | "SameStep" => Ok(Self::SameStep),
            "disabled" | "Disabled" => Ok(Self::Disabled),
            _ => Err(value_error(format!(
                "autoreset_mode: unknown mode {s:?}, expected next_step, same_step or disabled"
            ))),
        }
    }
}

/// Observations (N × obs_dim) and episode seeds (N) of a reset.
type ResetResult<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<u64>>);

/// Everything `pickle` needs to rebuild a `VecCore` exactly.
#[derive(Serialize, Deserialize)]
struct VecState {
    config_toml: String,
    mode: Autoreset,
    seeders: Vec<RngState>,
    envs: Vec<EnvSnapshot>,
    pending: Vec<bool>,
}

/// N environments. Sub-environment `i` draws its episode seeds from its own stream (stream 0
/// of the seed given to it in `reset`), so it behaves exactly as a single `NavCore` seeded
/// alike.
#[pyclass(module = "cppo._core", name = "VecCore")]
#[derive(Clone)]
pub struct VecCore {
    envs: Vec<NavEnv>,
    seeders: Vec<ChaCha8Rng>,
    mode: Autoreset,
    obs_dim: usize,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    actions: Vec<f32>,
    infos: Vec<StepInfo>,
    /// NEXT_STEP: the episode ended on the last step, reset on this one.
    pending: Vec<bool>,
    /// Reset on this step instead of stepping (NEXT_STEP).
    autoreset: Vec<bool>,
    /// Ended on this step (terminated or truncated).
    ended: Vec<bool>,
    /// Episode seed of the episode started on this step (where one was).
    reset_seeds: Vec<u64>,
}

impl VecCore {
    fn build(cfg: &cppo_env::EnvConfig, num_envs: usize, mode: Autoreset) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(value_error("num_envs: must be at least 1"));
        }
        let env = NavEnv::new(cfg).map_err(|e| value_error(e.to_string()))?;
        let d = env.obs_dim();
        let n = num_envs;
        Ok(Self {
            envs: vec![env; n],
            seeders: (0..n as u64).map(|i| stream_rng(i, 0)).collect(),
            mode,
            obs_dim: d,
            obs: vec![0.0; n * d],
            final_obs: vec![0.0; n * d],
            actions: vec![0.0; n * ACT_DIM],
            infos: vec![StepInfo::default(); n],
            pending: vec![false; n],
            autoreset: vec![false; n],
            ended: vec![false; n],
            reset_seeds: vec![0; n],
        })
    }

    /// The batched step, without Python objects (runs with the GIL released).
    fn step_inner(&mut self) {
        let d = self.obs_dim;
        // The physics of all sub-environments in one batched call, but for those that NEXT_STEP
        // resets on this step instead (below).
        let next_step = self.mode == Autoreset::NextStep;
        let pending = &self.pending;
        NavEnv::step_many_where(
            &mut self.envs,
            &self.actions,
            &mut self.obs,
            &mut self.infos,
            |i| !(next_step && pending[i]),
        );
        for i in 0..self.envs.len() {
            let row = i * d..(i + 1) * d;
            self.autoreset[i] = false;
            if self.mode == Autoreset::NextStep && self.pending[i] {
                let s = self.seeders[i].next_u64();
                self.envs[i].reset(s, &mut self.obs[row]);
                self.reset_seeds[i] = s;
                self.infos[i] = StepInfo::default();
                self.pending[i] = false;
                self.autoreset[i] = true;
                self.ended[i] = false;
                continue;
            }
            let info = &self.infos[i];
            self.ended[i] = info.terminated || info.truncated;
            match self.mode {
                Autoreset::NextStep => self.pending[i] = self.ended[i],
                Autoreset::SameStep if self.ended[i] => {
                    self.final_obs[row.clone()].copy_from_slice(&self.obs[row.clone()]);
                    let s = self.seeders[i].next_u64();
                    self.envs[i].reset(s, &mut self.obs[row]);
                    self.reset_seeds[i] = s;
                }
                _ => {}
            }
        }
    }

    fn f64s<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&StepInfo) -> f64,
    ) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_iter(py, self.infos.iter().map(f))
    }

    fn bools<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&StepInfo) -> bool,
    ) -> Bound<'py, PyArray1<bool>> {
        PyArray1::from_iter(py, self.infos.iter().map(f))
    }

    fn rows<'py>(&self, py: Python<'py>, data: &[f32]) -> PyResult<Bound<'py, PyArray2<f32>>> {
        PyArray1::from_slice(py, data).reshape([self.envs.len(), self.obs_dim])
    }
}

#[pymethods]
impl VecCore {
    /// `num_envs` environments from `[env]` keys; `autoreset_mode` is `next_step`,
    /// `same_step` or `disabled`.
    #[new]
    #[pyo3(signature = (num_envs, autoreset_mode="next_step", **kwargs))]
    fn new(
        num_envs: usize,
        autoreset_mode: &str,
        kwargs: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        guard(|| {
            let mode = Autoreset::parse(autoreset_mode)?;
            let cfg = env_config(&overrides(kwargs)?).map_err(value_error)?;
            Self::build(&cfg, num_envs, mode)
        })
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Observation length.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The resolved task as TOML text.
    fn config_toml(&self) -> String {
        to_toml(self.envs[0].config())
    }

    /// (low, high) bounds of one observation.
    fn obs_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        let (lo, hi) = obs_bounds(self.envs[0].config());
        (PyArray1::from_vec(py, lo), PyArray1::from_vec(py, hi))
    }

    /// Resets the environments where `mask` holds (all without a mask). `seeds[i]`, where
    /// given, first restarts environment i's episode-seed stream at stream 0 of that seed.
    /// Returns all observations (N × obs_dim) and every environment's current episode seed
    /// source draw (0 where not reset).
    #[pyo3(signature = (seeds=None, mask=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Option<Vec<Option<u64>>>,
        mask: Option<Vec<bool>>,
    ) -> PyResult<ResetResult<'py>> {
        guard(|| {
            let n = self.envs.len();
            for (what, len) in [
                ("seeds", seeds.as_ref().map(Vec::len)),
                ("reset_mask", mask.as_ref().map(Vec::len)),
            ] {
                if let Some(len) = len.filter(|&l| l != n) {
                    return Err(value_error(format!(
                        "{what} has {len} entries, expected {n}"
                    )));
                }
            }
            let d = self.obs_dim;
            let mut episode_seeds = vec![0u64; n];
            for i in 0..n {
                if !mask.as_ref().is_none_or(|m| m[i]) {
                    continue;
                }
                if let Some(s) = seeds.as_ref().and_then(|s| s[i]) {
                    self.seeders[i] = stream_rng(s, 0);
                }
                let s = self.seeders[i].next_u64();
                self.envs[i].reset(s, &mut self.obs[i * d..(i + 1) * d]);
                self.pending[i] = false;
                episode_seeds[i] = s;
            }
            Ok((
                self.rows(py, &self.obs)?,
                PyArray1::from_vec(py, episode_seeds),
            ))
        })
    }

    /// One step of every environment with its row of `actions` (N × 4 float32). Returns
    /// (obs (N × obs_dim), values (4 × N float64: reward, cost, clearance, goal distance),
    /// flags (7 × N bool: terminated, truncated, goal reached, autoreset, ended, valid,
    /// reported end), crash codes (N intp) or None where nobody crashed, whether any reported
    /// end is set, (final_obs or None, episode totals or None, episode seeds or None)).
    /// `valid` marks the environments whose step info this step reports (not those reset on
    /// it: NEXT_STEP's autoreset, SAME_STEP's ended ones, whose info is the final one);
    /// `reported end` = ended and valid. final_obs (SAME_STEP) and the totals (return, cost,
    /// length, goal, min clearance arrays, rows valid where the episode ended) are only built
    /// on a step where some episode ended, the episode seeds (valid where an episode started)
    /// on a step where some environment was reset. Few arrays, each built once: the Python
    /// side takes rows of them as views.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        guard(|| {
            let n = self.envs.len();
            if actions.shape() != [n, ACT_DIM] {
                return Err(value_error(format!(
                    "actions have shape {:?}, expected ({n}, {ACT_DIM})",
                    actions.shape()
                )));
            }
            // as_slice() also accepts Fortran order: copy element-wise unless C-contiguous.
            match actions.as_slice() {
                Ok(s) if actions.is_c_contiguous() => self.actions.copy_from_slice(s),
                _ => {
                    for (dst, src) in self.actions.iter_mut().zip(actions.as_array().iter()) {
                        *dst = *src;
                    }
                }
            }
            py.detach(|| {
                guard(|| {
                    self.step_inner();
                    Ok(())
                })
            })?;
            let any_ended = self.ended.iter().any(|&e| e);
            let final_obs = (any_ended && self.mode == Autoreset::SameStep)
                .then(|| self.rows(py, &self.final_obs))
                .transpose()?;
            let any_reset = match self.mode {
                Autoreset::NextStep => self.autoreset.iter().any(|&a| a),
                Autoreset::SameStep => any_ended,
                Autoreset::Disabled => false,
            };
            let reset_seeds = any_reset.then(|| PyArray1::from_slice(py, &self.reset_seeds));
            let totals = any_ended.then(|| {
                (
                    self.f64s(py, |i| i.ep_return),
                    self.f64s(py, |i| i.ep_cost),
                    PyArray1::from_iter(py, self.infos.iter().map(|i| i.ep_len)),
                    self.bools(py, |i| i.ep_goal),
                    self.f64s(py, |i| i.ep_min_clearance),
                )
            });
            let mut values = Vec::with_capacity(4 * n);
            for f in [
                |i: &StepInfo| i.reward,
                |i: &StepInfo| i.cost,
                |i: &StepInfo| i.clearance,
                |i: &StepInfo| i.goal_distance,
            ] {
                values.extend(self.infos.iter().map(f));
            }
            let mut flags = Vec::with_capacity(7 * n);
            flags.extend(self.infos.iter().map(|i| i.terminated));
            flags.extend(self.infos.iter().map(|i| i.truncated));
            flags.extend(self.infos.iter().map(|i| i.goal_reached));
            flags.extend_from_slice(&self.autoreset);
            flags.extend_from_slice(&self.ended);
            // The rows of this step's info: all, unless some were reset on it.
            flags.extend((0..n).map(|i| match self.mode {
                Autoreset::SameStep => !self.ended[i],
                Autoreset::NextStep => !self.autoreset[i],
                Autoreset::Disabled => true,
            }));
            // Episodes that ended on this step and whose info this step reports.
            let valid_row = 5 * n;
            for i in 0..n {
                flags.push(self.ended[i] && flags[valid_row + i]);
            }
            let any_reported_end = flags[6 * n..].iter().any(|&e| e);
            let crashed = self.infos.iter().any(|i| i.crash.is_some());
            // Codes as intp: numpy indexes with them without a cast.
            let crash = crashed.then(|| {
                PyArray1::from_iter(py, self.infos.iter().map(|i| crash_code(i.crash) as isize))
            });
            let values = Array2::from_shape_vec((4, n), values).map_err(shape_error)?;
            let flags = Array2::from_shape_vec((7, n), flags).map_err(shape_error)?;
            (
                self.rows(py, &self.obs)?,
                PyArray2::from_owned_array(py, values),
                PyArray2::from_owned_array(py, flags),
                crash,
                any_reported_end,
                (final_obs, totals, reset_seeds),
            )
                .into_pyobject(py)
        })
    }

    /// Steps `steps` times, cycling through the action batches of `actions` (K × N × 4 as
    /// K·N rows of 4), entirely in Rust: the benchmark's baseline for the per-call Python
    /// overhead.
    fn _step_repeat(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        steps: usize,
    ) -> PyResult<()> {
        guard(|| {
            let n = self.envs.len();
            let block: Vec<f32> = actions.as_array().iter().copied().collect();
            if block.is_empty() || block.len() % (n * ACT_DIM) != 0 {
                return Err(value_error("actions must hold whole batches of N × 4"));
            }
            let k = block.len() / (n * ACT_DIM);
            py.detach(|| {
                guard(|| {
                    for t in 0..steps {
                        let b = &block[(t % k) * n * ACT_DIM..(t % k + 1) * n * ACT_DIM];
                        self.actions.copy_from_slice(b);
                        self.step_inner();
                    }
                    Ok(())
                })
            })
        })
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    /// Pickle support: configuration, mode, every episode state and seed stream position.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let me = slf.borrow();
        let state = VecState {
            config_toml: to_toml(me.envs[0].config()),
            mode: me.mode,
            seeders: me.seeders.iter().map(RngState::capture).collect(),
            envs: me.envs.iter().map(NavEnv::snapshot).collect(),
            pending: me.pending.clone(),
        };
        let bytes = serde_json::to_vec(&state).map_err(|e| value_error(e.to_string()))?;
        let ctor = slf.get_type().getattr("_from_state")?;
        Ok((ctor, (PyBytes::new(slf.py(), &bytes),)))
    }

    /// Rebuilds a pickled `VecCore`.
    #[staticmethod]
    fn _from_state(state: &[u8]) -> PyResult<Self> {
        guard(|| {
            let st: VecState = serde_json::from_slice(state)
                .map_err(|e| value_error(format!("damaged VecCore state: {e}")))?;
            let cfg = from_toml(&st.config_toml).map_err(value_error)?;
            let n = st.envs.len();
            if st.seeders.len() != n || st.pending.len() != n {
                return Err(value_error("damaged VecCore state: lengths differ"));
            }
            let mut me = Self::build(&cfg, n, st.mode)?;
            let d = me.obs_dim;
            for i in 0..n {
                me.envs[i].restore(&st.envs[i]).map_err(value_error)?;
                me.envs[i].write_obs(&mut me.obs[i * d..(i + 1) * d]);
                me.seeders[i] = st.seeders[i].restore().map_err(value_error)?;
            }
            me.pending = st.pending;
            Ok(me)
        })
    }
}
