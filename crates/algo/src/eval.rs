//! Deterministic (or stochastic) evaluation of a saved policy on held-out episode seeds.

use cppo_env::{stream_rng, CrashKind, EnvConfig, EnvConfigError, NavEnv};
use cppo_nets::{GaussianPolicy, ModelFile, NetsError, RunningMeanStd};
use ndarray::Array2;
use rand::RngCore;

/// Stream of the evaluation seed from which episode seeds are drawn. Training draws episode
/// seeds from streams `0..num_envs` of the *run* seed, so evaluation episodes are held out.
pub const STREAM_EVAL_EPISODES: u64 = 1 << 41;
/// Stream of the action noise in stochastic evaluation.
pub const STREAM_EVAL_NOISE: u64 = (1 << 41) + 1;

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    /// The episode seed (layout and start noise).
    pub episode_seed: u64,
    /// Undiscounted return.
    pub ep_return: f64,
    /// Undiscounted cost.
    pub ep_cost: f64,
    /// Steps.
    pub ep_len: u32,
    /// Whether the goal was reached.
    pub goal: bool,
    /// The crash that ended it, if any.
    pub crash: Option<CrashKind>,
    /// Smallest distance to an obstacle surface, m.
    pub min_clearance: f64,
    /// Positions, from the start, m.
    pub path: Vec<[f64; 3]>,
}

/// Errors of evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The task settings are invalid.
    #[error(transparent)]
    Env(#[from] EnvConfigError),
    /// The model file is unusable.
    #[error(transparent)]
    Nets(#[from] NetsError),
    /// The policy does not fit the task.
    #[error("the policy observes {policy} values but the task produces {env}")]
    Mismatch {
        /// Policy input width.
        policy: usize,
        /// Observation width of the task.
        env: usize,
    },
}

/// A policy with its normaliser, ready to act.
#[derive(Debug, Clone)]
pub struct LoadedPolicy {
    /// The policy.
    pub policy: GaussianPolicy<f32>,
    /// The observation normaliser saved with it.
    pub norm: RunningMeanStd,
    /// Whether observations are normalised (from the stored config; default true).
    pub norm_obs: bool,
}

impl LoadedPolicy {
    /// Reads the policy part of a model file.
    pub fn from_model(model: &ModelFile, norm_obs: bool) -> Result<Self, NetsError> {
        Ok(Self {
            policy: model.policy()?,
            norm: model.normalizer()?,
            norm_obs,
        })
    }
}

/// Runs `episodes` episodes, episode seeds drawn from stream [`STREAM_EVAL_EPISODES`] of
/// `seed`; mean actions unless `stochastic`.
pub fn evaluate(
    loaded: &mut LoadedPolicy,
    env_cfg: &EnvConfig,
    episodes: usize,
    seed: u64,
    stochastic: bool,
) -> Result<Vec<EpisodeResult>, EvalError> {
    let mut env = NavEnv::new(env_cfg)?;
    let d = env.obs_dim();
    if loaded.policy.obs_dim() != d {
        return Err(EvalError::Mismatch {
            policy: loaded.policy.obs_dim(),
            env: d,
        });
    }
    let mut seeds = stream_rng(seed, STREAM_EVAL_EPISODES);
    let mut noise_rng = stream_rng(seed, STREAM_EVAL_NOISE);
    let mut obs = Array2::<f32>::zeros((1, d));
    let mut act = Array2::<f32>::zeros((1, 4));
    let mut logp = ndarray::Array1::<f32>::zeros(1);
    let mut out = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let episode_seed = seeds.next_u64();
        let row = obs.as_slice_mut().expect("contiguous");
        env.reset(episode_seed, row);
        let mut path = vec![env.drone().pos];
        loop {
            if loaded.norm_obs {
                loaded.norm.normalize(obs.view_mut());
            }
            if stochastic {
                loaded
                    .policy
                    .act_rng(obs.view(), &mut noise_rng, act.view_mut(), logp.view_mut());
            } else {
                let m = loaded.policy.mean_action(obs.view());
                act.assign(&m);
            }
            let a = act.as_slice().expect("contiguous");
            let row = obs.as_slice_mut().expect("contiguous");
            let info = env.step(a, row);
            path.push(env.drone().pos);
            if info.terminated || info.truncated {
                out.push(EpisodeResult {
                    episode_seed,
                    ep_return: info.ep_return,
                    ep_cost: info.ep_cost,
                    ep_len: info.ep_len,
                    goal: info.ep_goal,
                    crash: info.crash,
                    min_clearance: info.ep_min_clearance,
                    path,
                });
                break;
            }
        }
    }
    Ok(out)
}
