//! Hand-written multilayer perceptrons on ndarray for PPO / Constrained PPO: dense layers with
//! batched forward and backward passes, a diagonal Gaussian policy, value heads, Adam, a
//! running observation normaliser and a documented JSON model file. Pure Rust, no autograd.
//!
//! # Conventions
//!
//! * **Float type.** Everything numerical is generic over [`Float`] (implemented for `f32`
//!   and `f64`, on top of ndarray's `LinalgScalar`). Training and inference use `f32`; the
//!   finite-difference gradient checks run the *same code* in `f64`. The only behavioural
//!   difference is `tanh`: `f32` uses the fast rational approximation [`tanh_f32`]
//!   (relative error < 1e-6, ~10× faster than the library function, which otherwise costs more
//!   than the matrix products at these sizes); `f64` uses the library `tanh`.
//! * **Layout.** Batches are `batch rows × features` (`ArrayView2`, any strides accepted).
//!   A dense layer computes `y = act(x · W + b)` with `W` of shape `in × out`.
//! * **Parameters** of a network are one flat contiguous vector (`params()`), layer by layer:
//!   `W` row-major (entry (i, j) at offset `i·out + j`) then `b`. The policy appends its
//!   log-std. Gradient buffers (`grads()`) have the same layout. [`Adam`] and
//!   [`clip_grad_norm`] work on these flat slices (see [`Trainable`]).
//! * **Gradients accumulate**: backward passes and the loss methods *add* into the gradient
//!   buffer; call `zero_grad()` before each minibatch.
//! * **No allocation in steady state.** Forward/backward/loss methods write into workspaces
//!   sized for the largest batch seen (call `reserve(max_batch)` up front to avoid even the
//!   first growth) or into caller-provided buffers, and use
//!   `ndarray::linalg::general_mat_mul` into preallocated views. (matrixmultiply, underneath,
//!   takes its small packing buffer from the allocator on each product; nothing else does.)
//! * **Errors**: files and saved states never cause panics, they give a [`NetsError`] naming
//!   the file. Shape mismatches between the arguments of batched methods are programming
//!   errors and panic with a message (see each method's "Panics").
//!
//! # Training step (what the trainer calls)
//!
//! ```text
//! normalizer.update(obs_batch); normalizer.normalize(obs_batch.view_mut());
//! policy.act_rng(obs, &mut rng, actions.view_mut(), logp.view_mut());   // rollout
//! value.forward(obs)                                                    // → values
//! // update, per minibatch:
//! policy.zero_grad();
//! let stats = policy.ppo_loss_and_grad(obs, act, old_logp, adv, clip_eps, ent_coef);
//! let pre_clip_norm = pi_adam.step_model_clipped(&mut policy, Some(max_grad_norm));
//! value.zero_grad();
//! let mse = value.value_loss_and_grad(obs, returns, vf_coef);
//! vf_adam.step_model_clipped(&mut value, Some(max_grad_norm));
//! // (or clip_grad_norm / clip_grad_norm_joint on grads_mut(), then adam.step_model)
//! ```
//!
//! Losses: the policy minimises `−mean(min(r·A, clip(r, 1−ε, 1+ε)·A)) − ent_coef·H` with
//! `r = exp(logp − old_logp)`; the critics minimise `coef · mean((V − target)²)` (plain mean
//! squared error, **no ½**). See [`GaussianPolicy::ppo_loss_and_grad`] and
//! [`ValueNet::value_loss_and_grad`].
//!
//! # Example
//!
//! ```
//! use cppo_nets::{Activation, GaussianPolicy, MlpSpec, LN_2PI};
//! use ndarray::{array, Array1, Array2};
//! use rand::SeedableRng;
//! use rand_chacha::ChaCha8Rng;
//!
//! let mut rng = ChaCha8Rng::seed_from_u64(42);
//! let spec = MlpSpec::new(vec![3, 8, 2], Activation::Tanh, Activation::Identity);
//! let mut policy = GaussianPolicy::<f32>::new(spec, -0.5, &mut rng).unwrap();
//! assert_eq!(policy.num_params(), 3 * 8 + 8 + 8 * 2 + 2 + 2);
//!
//! let obs = array![[0.1f32, -0.2, 0.3]];
//! let mean = policy.mean_action(obs.view()).to_owned();
//! assert!((mean[[0, 0]] - -0.002_110_743).abs() < 1e-7, "{mean:?}");
//! assert!((mean[[0, 1]] - -0.000_796_400).abs() < 1e-7, "{mean:?}");
//!
//! // Zero noise gives the mean action with log-prob −Σ log σ − (d/2) ln 2π = 1 − ln 2π.
//! let (mut act, mut logp) = (Array2::<f32>::zeros((1, 2)), Array1::<f32>::zeros(1));
//! policy.act(obs.view(), Array2::zeros((1, 2)).view(), act.view_mut(), logp.view_mut());
//! assert_eq!(act, mean);
//! assert!((f64::from(logp[0]) - (1.0 - LN_2PI)).abs() < 1e-6);
//! assert!((f64::from(policy.entropy()) - (-1.0 + (1.0 + LN_2PI))).abs() < 1e-6);
//!
//! // Seeded sampling is reproducible.
//! policy.act_rng(obs.view(), &mut ChaCha8Rng::seed_from_u64(7), act.view_mut(), logp.view_mut());
//! assert!((act[[0, 0]] - 0.173_056).abs() < 1e-5 && (act[[0, 1]] - 0.308_510).abs() < 1e-5, "{act:?}");
//! assert!((logp[0] - -1.009_610).abs() < 1e-5, "{logp:?}");
//! ```
//!
//! # Model file format (`format_version` 1)
//!
//! A UTF-8 JSON object, written by [`ModelFile::save`] (atomically: temporary file in the
//! same directory, then rename) and read by [`ModelFile::load`]. Floats are written in
//! shortest round-trip form and parsed exactly (serde_json `float_roundtrip`), so weights
//! load back bit-identical; `f32` weights are stored as the exactly equal `f64`.
//!
//! ```text
//! {
//!   "format_version": 1,
//!   "obs_layout": ["pos_x", "pos_y", ...],          // obs_dim names, in input order
//!   "normalizer": {
//!     "mean": [...], "var": [...],                   // obs_dim each; var is the population variance
//!     "count": 40960.0001, "clip": 5.0, "epsilon": 1e-8
//!   },
//!   "normalize_obs": true,                           // false: the networks take raw x and
//!                                                    // "normalizer" is unused (absent in
//!                                                    // older files: see extra.trainer.config)
//!   "policy": {
//!     "mean_net": {
//!       "sizes": [30, 64, 64, 4],                    // input, hidden..., output widths
//!       "hidden_activation": "tanh",                 // "tanh" | "relu" | "identity"
//!       "output_activation": "identity",
//!       "layers": [                                  // sizes.len() - 1 layers
//!         { "weight": [[...], ...],                  // in rows × out columns: weight[i][j]
//!           "bias": [...] },                         // out entries
//!         ...
//!       ]
//!     },
//!     "log_std": [...]                               // act_dim entries
//!   },
//!   "value": { "sizes": [30, 64, 64, 1], ... } | null,      // reward critic, same layout
//!   "cost_value": { ... } | null,                           // cost critic
//!   "extra": ...                                            // free-form trainer state or null
//! }
//! ```
//!
//! Evaluation: with observation `x` (a row vector of `obs_dim` entries, in `obs_layout`
//! order),
//!
//! ```text
//! x_n = clip((x − mean) / sqrt(var + epsilon), −clip, clip)     (x_n = x if normalize_obs is false)
//! h_0 = x_n
//! h_l = act_l(h_{l−1} · W_l + b_l)      l = 1..L, act_l = hidden_activation for l < L,
//!                                       output_activation for l = L
//! action = h_L                          (deterministic action = mean of the Gaussian)
//! ```
//!
//! and a stochastic action is `h_L + exp(log_std) ⊙ ε` with ε standard normal, log-prob
//! `−½|ε|² − Σ log_std − (act_dim/2)·ln 2π`. Critics evaluate the same way on `x_n` and give
//! one number. In numpy:
//!
//! ```text
//! import json, numpy as np
//! m = json.load(open("model.json"))
//! nz = m["normalizer"]
//! ACT = {"tanh": np.tanh, "relu": lambda z: np.maximum(z, 0.0), "identity": lambda z: z}
//!
//! def mlp(net, x):
//!     L = len(net["layers"])
//!     for l, layer in enumerate(net["layers"]):
//!         x = x @ np.array(layer["weight"]) + np.array(layer["bias"])
//!         x = ACT[net["hidden_activation"] if l < L - 1 else net["output_activation"]](x)
//!     return x
//!
//! def policy(obs):                      # obs: (batch, obs_dim) or (obs_dim,)
//!     x = obs
//!     if m.get("normalize_obs", True):
//!         x = (x - np.array(nz["mean"])) / np.sqrt(np.array(nz["var"]) + nz["epsilon"])
//!         x = np.clip(x, -nz["clip"], nz["clip"])
//!     return mlp(m["policy"]["mean_net"], x)
//! ```
//!
//! Loading checks everything and reports the first problem with the file name: I/O errors,
//! invalid or truncated JSON (with line and column), a missing or different
//! `format_version`, layer counts or row lengths that disagree with `sizes`, mismatched
//! widths between policy, critics, normaliser and `obs_layout`, non-finite numbers or numbers
//! outside `f32` range, negative variances, a non-positive clip.

mod adam;
pub mod atomic;
mod error;
mod float;
pub mod gemm;
mod init;
mod kernels;
mod mlp;
mod model_file;
mod normalizer;
pub mod parallel;
mod policy;
mod value;

pub use adam::{clip_grad_norm, clip_grad_norm_joint, grad_norm, linear_decay, Adam, AdamState};
pub use error::NetsError;
pub use float::{tanh_f32, Float};
pub use init::{fill_standard_normal, orthogonal, standard_normal_pair, uniform01};
pub use mlp::{Activation, Mlp, MlpSpec, MlpWorkspace, Trainable};
pub use model_file::{LayerRecord, MlpRecord, ModelFile, PolicyRecord, FORMAT_VERSION};
pub use normalizer::{
    NormalizerRecord, RunningMeanStd, DEFAULT_CLIP, DEFAULT_EPSILON, INITIAL_COUNT,
};
pub use policy::{
    approx_kl, diag_gaussian_kl, gaussian_entropy, gaussian_log_prob, gaussian_log_prob_grad,
    GaussianPolicy, PolicyWorkspace, PpoBatch, PpoStats, PpoSums, HIDDEN_GAIN, LN_2PI,
    POLICY_HEAD_GAIN, VALUE_HEAD_GAIN,
};
pub use value::{ValueNet, ValueWorkspace};
