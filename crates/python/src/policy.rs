//! `Policy`: a checkpoint's deterministic policy (normaliser + mean action), evaluated by the
//! same Rust code as `cppo eval`, so its actions are bit-identical.

use crate::config::to_toml;
use crate::convert::{guard, value_error};
use cppo_algo::{LoadedPolicy, Trainer};
use cppo_nets::{ModelFile, NetsError};
use ndarray::Array2;
use numpy::{PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError};
use pyo3::prelude::*;

/// A model file's policy; `cppo.load_policy` wraps it.
#[pyclass(module = "cppo._core", name = "Policy")]
pub struct Policy {
    loaded: LoadedPolicy,
    obs_layout: Vec<String>,
    env_toml: Option<String>,
    batch: Array2<f32>,
}

fn load_error(e: NetsError) -> PyErr {
    match e {
        NetsError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        NetsError::Io { .. } => PyOSError::new_err(e.to_string()),
        e => value_error(e.to_string()),
    }
}

#[pymethods]
impl Policy {
    /// Loads a checkpoint of `cppo train` (or a bare model file: then its `normalize_obs`
    /// decides, normalising if absent, and no task is known).
    #[staticmethod]
    fn load(path: std::path::PathBuf) -> PyResult<Self> {
        guard(|| {
            let model = ModelFile::load(&path).map_err(load_error)?;
            // The trainer state stores the experiment: whether observations were normalised
            // and the task the policy was trained on.
            let (norm_obs, env_toml) = match Trainer::read_state(&model) {
                // The task as the policy saw it (Saute: with its budget observation).
                Ok((_, cfg)) => (cfg.algo.norm_obs, Some(to_toml(&cfg.task_env()))),
                // A bare model file says itself whether to normalise (older ones: yes).
                Err(_) if model.extra.get("trainer").is_none() => {
                    (model.normalize_obs.unwrap_or(true), None)
                }
                Err(e) => return Err(value_error(format!("{}: {e}", path.display()))),
            };
            let loaded = LoadedPolicy::from_model(&model, norm_obs)
                .map_err(|e| value_error(format!("{}: {e}", path.display())))?;
            Ok(Self {
                batch: Array2::zeros((0, loaded.policy.obs_dim())),
                loaded,
                obs_layout: model.obs_layout.clone(),
                env_toml,
            })
        })
    }

    /// Observation width.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.loaded.policy.obs_dim()
    }

    /// Action width.
    #[getter]
    fn act_dim(&self) -> usize {
        self.loaded.policy.act_dim()
    }

    /// Names of the observation entries the policy expects.
    #[getter]
    fn obs_layout(&self) -> Vec<String> {
        self.obs_layout.clone()
    }

    /// Whether observations are normalised before the network.
    #[getter]
    fn normalizes(&self) -> bool {
        self.loaded.norm_obs
    }

    /// The `[env]` table the policy was trained on, as TOML text (None for a bare model).
    #[getter]
    fn env_toml(&self) -> Option<String> {
        self.env_toml.clone()
    }

    /// Mean actions (B × act_dim) for observations (B × obs_dim, float32).
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        guard(|| {
            let d = self.loaded.policy.obs_dim();
            let [b, w] = [obs.shape()[0], obs.shape()[1]];
            if w != d {
                return Err(value_error(format!(
                    "observations have {w} entries, the policy expects {d}"
                )));
            }
            if self.batch.nrows() != b {
                self.batch = Array2::zeros((b, d));
            }
            self.batch.assign(&obs.as_array());
            if self.loaded.norm_obs {
                self.loaded.norm.normalize(self.batch.view_mut());
            }
            let mean = self.loaded.policy.mean_action(self.batch.view());
            Ok(PyArray2::from_owned_array(py, mean.to_owned()))
        })
    }
}
