//! The JSON model file (format described in the crate documentation).

use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{
    Activation, Float, GaussianPolicy, Mlp, MlpSpec, NetsError, NormalizerRecord, RunningMeanStd,
    ValueNet,
};

/// The `format_version` this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// One dense layer in the file: `weight[i][j]` multiplies input i into output j
/// (shape `in × out`, so h = x · W + b), `bias[j]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerRecord {
    /// Rows: one per input, each with one entry per output.
    pub weight: Vec<Vec<f64>>,
    /// One entry per output.
    pub bias: Vec<f64>,
}

/// An MLP in the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpRecord {
    /// Widths from input to output.
    pub sizes: Vec<usize>,
    /// Activation of every layer but the last.
    pub hidden_activation: Activation,
    /// Activation of the last layer.
    pub output_activation: Activation,
    /// `sizes.len() − 1` layers.
    pub layers: Vec<LayerRecord>,
}

/// The policy in the file: mean network and log-std.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyRecord {
    /// The mean network μ(x).
    pub mean_net: MlpRecord,
    /// State-independent log standard deviation, one per action dimension.
    pub log_std: Vec<f64>,
}

/// A saved model: policy, optional reward and cost critics, observation normaliser, the
/// observation layout and free-form trainer state. See the crate documentation for the JSON
/// layout and how to evaluate the policy from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Name of each observation entry, in order (`obs_dim` strings).
    pub obs_layout: Vec<String>,
    /// Observation normaliser statistics.
    pub normalizer: NormalizerRecord,
    /// Whether observations go through `normalizer` before the networks (the run's
    /// `algo.norm_obs`); when false the networks take raw observations and `normalizer` is
    /// unused. `None` only in files written before this field existed (their trainer state,
    /// `extra.trainer.config.algo.norm_obs`, says).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normalize_obs: Option<bool>,
    /// The policy.
    pub policy: PolicyRecord,
    /// Reward critic, if saved.
    #[serde(default)]
    pub value: Option<MlpRecord>,
    /// Cost critic, if saved.
    #[serde(default)]
    pub cost_value: Option<MlpRecord>,
    /// Free-form trainer state (optimisers, Lagrange multiplier, RNG, config …); `null` if none.
    #[serde(default)]
    pub extra: serde_json::Value,
}

fn mlp_record<F: Float>(spec: &MlpSpec, params: &[F]) -> MlpRecord {
    let mut layers = Vec::with_capacity(spec.num_layers());
    let mut off = 0;
    for w in spec.sizes.windows(2) {
        let (din, dout) = (w[0], w[1]);
        let weight = (0..din)
            .map(|i| {
                params[off + i * dout..off + (i + 1) * dout]
                    .iter()
                    .map(|x| x.to_f64())
                    .collect()
            })
            .collect();
        off += din * dout;
        let bias = params[off..off + dout].iter().map(|x| x.to_f64()).collect();
        off += dout;
        layers.push(LayerRecord { weight, bias });
    }
    MlpRecord {
        sizes: spec.sizes.clone(),
        hidden_activation: spec.hidden_act,
        output_activation: spec.out_act,
        layers,
    }
}

/// A number the file may hold: finite and within `f32` range (the networks train in `f32`).
fn check_num(x: f64, what: impl FnOnce() -> String) -> Result<(), String> {
    if x.is_finite() && x.abs() <= f64::from(f32::MAX) {
        Ok(())
    } else {
        Err(format!(
            "{} = {x} is not a finite number within f32 range",
            what()
        ))
    }
}

impl MlpRecord {
    /// Record of an MLP.
    pub fn from_mlp<F: Float>(mlp: &Mlp<F>) -> Self {
        mlp_record(mlp.spec(), mlp.params())
    }

    /// The architecture.
    pub fn spec(&self) -> MlpSpec {
        MlpSpec::new(
            self.sizes.clone(),
            self.hidden_activation,
            self.output_activation,
        )
    }

    /// Checks shapes against `sizes` and every number; `what` names the record in messages.
    fn check(&self, what: &str) -> Result<(), String> {
        self.spec().validate().map_err(|e| format!("{what}: {e}"))?;
        if self.layers.len() + 1 != self.sizes.len() {
            return Err(format!(
                "{what}: {} layers for sizes {:?} (need {})",
                self.layers.len(),
                self.sizes,
                self.sizes.len() - 1
            ));
        }
        for (l, layer) in self.layers.iter().enumerate() {
            let (din, dout) = (self.sizes[l], self.sizes[l + 1]);
            if layer.weight.len() != din {
                return Err(format!(
                    "{what}.layers[{l}].weight has {} rows, sizes say {din}",
                    layer.weight.len()
                ));
            }
            for (i, row) in layer.weight.iter().enumerate() {
                if row.len() != dout {
                    return Err(format!(
                        "{what}.layers[{l}].weight[{i}] has {} entries, sizes say {dout}",
                        row.len()
                    ));
                }
                for (j, &x) in row.iter().enumerate() {
                    check_num(x, || format!("{what}.layers[{l}].weight[{i}][{j}]"))?;
                }
            }
            if layer.bias.len() != dout {
                return Err(format!(
                    "{what}.layers[{l}].bias has {} entries, sizes say {dout}",
                    layer.bias.len()
                ));
            }
            for (j, &x) in layer.bias.iter().enumerate() {
                check_num(x, || format!("{what}.layers[{l}].bias[{j}]"))?;
            }
        }
        Ok(())
    }

    fn flat<F: Float>(&self) -> Vec<F> {
        let mut p = Vec::with_capacity(self.spec().num_params());
        for layer in &self.layers {
            for row in &layer.weight {
                p.extend(row.iter().map(|&x| F::from_f64(x)));
            }
            p.extend(layer.bias.iter().map(|&x| F::from_f64(x)));
        }
        p
    }

    /// The MLP (checked first).
    pub fn to_mlp<F: Float>(&self) -> Result<Mlp<F>, NetsError> {
        self.check("mlp").map_err(NetsError::Model)?;
        Mlp::from_params(self.spec(), self.flat())
    }
}

impl PolicyRecord {
    /// Record of a policy.
    pub fn from_policy<F: Float>(p: &GaussianPolicy<F>) -> Self {
        PolicyRecord {
            mean_net: mlp_record(p.spec(), p.mean_params()),
            log_std: p.log_std().iter().map(|x| x.to_f64()).collect(),
        }
    }

    fn check(&self) -> Result<(), String> {
        self.mean_net.check("policy.mean_net")?;
        let act = self.mean_net.sizes[self.mean_net.sizes.len() - 1];
        if self.log_std.len() != act {
            return Err(format!(
                "policy.log_std has {} entries, the action width is {act}",
                self.log_std.len()
            ));
        }
        for (j, &x) in self.log_std.iter().enumerate() {
            check_num(x, || format!("policy.log_std[{j}]"))?;
        }
        Ok(())
    }

    /// The policy (checked first).
    pub fn to_policy<F: Float>(&self) -> Result<GaussianPolicy<F>, NetsError> {
        self.check().map_err(NetsError::Model)?;
        let ls: Vec<F> = self.log_std.iter().map(|&x| F::from_f64(x)).collect();
        GaussianPolicy::from_parts(self.mean_net.spec(), &self.mean_net.flat::<F>(), &ls)
    }
}

impl ModelFile {
    /// Model file holding `policy`, `normalizer` (applied: `normalize_obs = true`, see
    /// [`ModelFile::with_normalize_obs`]) and `obs_layout` (one name per observation entry), no
    /// critics, `extra = null`. Fails if the widths disagree or a number is not
    /// finite.
    pub fn new<F: Float>(
        policy: &GaussianPolicy<F>,
        normalizer: &RunningMeanStd,
        obs_layout: Vec<String>,
    ) -> Result<Self, NetsError> {
        let m = ModelFile {
            format_version: FORMAT_VERSION,
            obs_layout,
            normalizer: normalizer.record(),
            normalize_obs: Some(true),
            policy: PolicyRecord::from_policy(policy),
            value: None,
            cost_value: None,
            extra: serde_json::Value::Null,
        };
        m.validate()?;
        Ok(m)
    }

    /// Adds the reward critic (checked against the observation width).
    pub fn with_value<F: Float>(mut self, value: &ValueNet<F>) -> Result<Self, NetsError> {
        self.value = Some(MlpRecord::from_mlp(value.mlp()));
        self.validate()?;
        Ok(self)
    }

    /// Adds the cost critic (checked against the observation width).
    pub fn with_cost_value<F: Float>(mut self, value: &ValueNet<F>) -> Result<Self, NetsError> {
        self.cost_value = Some(MlpRecord::from_mlp(value.mlp()));
        self.validate()?;
        Ok(self)
    }

    /// Records whether observations are normalised (see [`ModelFile::normalize_obs`]).
    pub fn with_normalize_obs(mut self, normalize: bool) -> Self {
        self.normalize_obs = Some(normalize);
        self
    }

    /// Sets the free-form trainer state.
    pub fn with_extra(mut self, extra: serde_json::Value) -> Self {
        self.extra = extra;
        self
    }

    /// Observation width (input width of the policy).
    pub fn obs_dim(&self) -> usize {
        self.policy.mean_net.sizes.first().copied().unwrap_or(0)
    }

    fn check(&self) -> Result<(), String> {
        if self.format_version != FORMAT_VERSION {
            return Err(format!(
                "format_version {} (expected {FORMAT_VERSION})",
                self.format_version
            ));
        }
        self.policy.check()?;
        let obs_dim = self.obs_dim();
        for (name, v) in [("value", &self.value), ("cost_value", &self.cost_value)] {
            if let Some(v) = v {
                v.check(name)?;
                if v.sizes[0] != obs_dim {
                    return Err(format!(
                        "{name} takes {} inputs, the policy {obs_dim}",
                        v.sizes[0]
                    ));
                }
                if v.sizes[v.sizes.len() - 1] != 1 {
                    return Err(format!(
                        "{name} has {} outputs, a critic has 1",
                        v.sizes[v.sizes.len() - 1]
                    ));
                }
            }
        }
        RunningMeanStd::from_record(&self.normalizer).map_err(|e| e.to_string())?;
        if self.normalizer.mean.len() != obs_dim {
            return Err(format!(
                "normalizer has {} entries, the policy takes {obs_dim} inputs",
                self.normalizer.mean.len()
            ));
        }
        if self.obs_layout.len() != obs_dim {
            return Err(format!(
                "obs_layout names {} entries, the policy takes {obs_dim} inputs",
                self.obs_layout.len()
            ));
        }
        Ok(())
    }

    /// Checks every shape, dimension and number (what [`ModelFile::load`] checks after parsing).
    pub fn validate(&self) -> Result<(), NetsError> {
        self.check().map_err(NetsError::Model)
    }

    /// The policy, in float type `F`.
    pub fn policy<F: Float>(&self) -> Result<GaussianPolicy<F>, NetsError> {
        self.policy.to_policy()
    }

    /// The reward critic, if present.
    pub fn value<F: Float>(&self) -> Result<Option<ValueNet<F>>, NetsError> {
        self.value
            .as_ref()
            .map(|r| ValueNet::from_mlp(r.to_mlp()?))
            .transpose()
    }

    /// The cost critic, if present.
    pub fn cost_value<F: Float>(&self) -> Result<Option<ValueNet<F>>, NetsError> {
        self.cost_value
            .as_ref()
            .map(|r| ValueNet::from_mlp(r.to_mlp()?))
            .transpose()
    }

    /// The observation normaliser.
    pub fn normalizer(&self) -> Result<RunningMeanStd, NetsError> {
        RunningMeanStd::from_record(&self.normalizer)
    }

    /// Pretty-printed JSON (floats in shortest round-trip form).
    pub fn to_json(&self) -> Result<String, NetsError> {
        self.validate()?;
        serde_json::to_string_pretty(self)
            .map_err(|e| NetsError::Model(format!("serialisation failed: {e}")))
    }

    /// Saves atomically with [`crate::atomic::write_atomic_with`]: validates, writes a
    /// temporary file in the same directory, `fsync`s it, renames it over `path` and `fsync`s
    /// the folder (readers see the old or the new file, never a partial one). Refuses (without
    /// touching `path`) a model that does not validate. A full disk is
    /// [`NetsError::Write`] naming the OS error.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetsError> {
        let path = path.as_ref();
        self.check().map_err(|reason| NetsError::Invalid {
            path: path.to_path_buf(),
            reason: format!("refusing to save: {reason}"),
        })?;
        crate::atomic::write_atomic_with(path, |w| {
            serde_json::to_writer_pretty(&mut *w, self)?;
            w.write_all(b"\n")
        })?;
        Ok(())
    }

    /// Loads and fully validates a model file. Every failure is an error naming the file:
    /// unreadable ([`NetsError::Io`]), not JSON / truncated / wrong structure
    /// ([`NetsError::Parse`]), wrong or missing `format_version` ([`NetsError::Version`]),
    /// inconsistent shapes or bad numbers ([`NetsError::Invalid`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NetsError> {
        let path = path.as_ref();
        let bytes = fs::read(path).map_err(|source| NetsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_bytes(&bytes, path)
    }

    /// [`ModelFile::load`] from bytes already read; `path` is only used in error messages.
    pub fn from_json_bytes(bytes: &[u8], path: &Path) -> Result<Self, NetsError> {
        #[derive(Deserialize)]
        struct Probe {
            format_version: Option<serde_json::Value>,
        }
        let parse_err = |source| NetsError::Parse {
            path: path.to_path_buf(),
            source,
        };
        let probe: Probe = serde_json::from_slice(bytes).map_err(parse_err)?;
        match probe.format_version {
            Some(v) if v.as_u64() == Some(u64::from(FORMAT_VERSION)) => {}
            v => {
                return Err(NetsError::Version {
                    path: path.to_path_buf(),
                    found: v.map_or_else(|| "missing".to_string(), |v| v.to_string()),
                    expected: FORMAT_VERSION,
                })
            }
        }
        let model: ModelFile = serde_json::from_slice(bytes).map_err(parse_err)?;
        model.check().map_err(|reason| NetsError::Invalid {
            path: path.to_path_buf(),
            reason,
        })?;
        Ok(model)
    }
}
