//! Deterministic (or stochastic) evaluation of a saved policy on held-out episode seeds.

use cppo_env::{obs_layout, stream_rng, CrashKind, EnvConfig, EnvConfigError, NavEnv, ACT_DIM};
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
    /// The policy does not fit the task: its input width differs from the observation's.
    #[error("the policy observes {policy} values but the task produces {env}")]
    Mismatch {
        /// Policy input width.
        policy: usize,
        /// Observation width of the task.
        env: usize,
    },
    /// Same width, but an observation entry means something else (the model was trained with
    /// other `env.obs` settings).
    #[error(
        "observation entry {index} is {policy:?} for the policy but {env:?} in the task \
         (trained with different env.obs settings?)"
    )]
    Layout {
        /// Index of the first differing entry.
        index: usize,
        /// The model's `obs_layout` name.
        policy: String,
        /// The task's name.
        env: String,
    },
    /// The policy's output width is not the task's action width.
    #[error("the policy outputs {policy} actions but the task takes {env}")]
    ActionWidth {
        /// Policy output width.
        policy: usize,
        /// The task's action width.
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
    /// Whether observations are normalised.
    pub norm_obs: bool,
    /// Name of each policy input, in order (the model file's `obs_layout`).
    pub obs_layout: Vec<String>,
}

impl LoadedPolicy {
    /// Reads the policy part of a model file. Whether to normalise comes from the file's
    /// `normalize_obs`; `config_norm_obs` (the run's `algo.norm_obs`) is the answer for files
    /// written before that field existed, and must agree with it otherwise.
    pub fn from_model(model: &ModelFile, config_norm_obs: bool) -> Result<Self, NetsError> {
        let norm_obs = match model.normalize_obs {
            Some(stored) if stored != config_norm_obs => {
                return Err(NetsError::Model(format!(
                    "normalize_obs = {stored} but its config says algo.norm_obs = \
                     {config_norm_obs}"
                )))
            }
            Some(stored) => stored,
            None => config_norm_obs,
        };
        Ok(Self {
            policy: model.policy()?,
            norm: model.normalizer()?,
            norm_obs,
            obs_layout: model.obs_layout.clone(),
        })
    }

    /// Checks that the policy reads this task's observation, entry by entry, and outputs its
    /// action.
    pub fn check_fits(&self, env_cfg: &EnvConfig) -> Result<(), EvalError> {
        let layout = obs_layout(env_cfg);
        if self.policy.obs_dim() != layout.len() {
            return Err(EvalError::Mismatch {
                policy: self.policy.obs_dim(),
                env: layout.len(),
            });
        }
        let differs = self
            .obs_layout
            .iter()
            .zip(&layout)
            .position(|(p, e)| p != e);
        if let Some(index) = differs {
            return Err(EvalError::Layout {
                index,
                policy: self.obs_layout[index].clone(),
                env: layout[index].clone(),
            });
        }
        if self.policy.act_dim() != ACT_DIM {
            return Err(EvalError::ActionWidth {
                policy: self.policy.act_dim(),
                env: ACT_DIM,
            });
        }
        Ok(())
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
    // A new environment is at difficulty 1: evaluation is the full task, curriculum or not.
    let mut env = NavEnv::new(env_cfg)?;
    loaded.check_fits(env_cfg)?;
    let obs_width = env.obs_dim();
    let mut seeds = stream_rng(seed, STREAM_EVAL_EPISODES);
    let mut noise_rng = stream_rng(seed, STREAM_EVAL_NOISE);
    let mut obs = Array2::<f32>::zeros((1, obs_width));
    let mut act = Array2::<f32>::zeros((1, ACT_DIM));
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
            let action = act.as_slice().expect("contiguous");
            let row = obs.as_slice_mut().expect("contiguous");
            let info = env.step(action, row);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ExperimentConfig, Trainer};
    use cppo_nets::{Activation, MlpSpec};
    use rand::SeedableRng;

    fn model(norm_obs: bool) -> (ModelFile, ExperimentConfig) {
        let mut cfg = ExperimentConfig::default();
        cfg.train.num_envs = 1;
        cfg.algo.norm_obs = norm_obs;
        let trainer = Trainer::new(cfg.clone()).unwrap();
        (trainer.to_model_file().unwrap(), cfg)
    }

    #[test]
    fn the_model_file_says_whether_to_normalise() {
        for norm_obs in [false, true] {
            let (m, _) = model(norm_obs);
            assert_eq!(m.normalize_obs, Some(norm_obs));
            let json = m.to_json().unwrap();
            assert!(
                json.contains(&format!("\"normalize_obs\": {norm_obs}")),
                "{json}"
            );
            let loaded = LoadedPolicy::from_model(&m, norm_obs).unwrap();
            assert_eq!(loaded.norm_obs, norm_obs);
            // A file that contradicts its own config is refused.
            let e = LoadedPolicy::from_model(&m, !norm_obs).unwrap_err();
            assert!(e.to_string().contains("normalize_obs"), "{e}");
        }
        // Files written before the field existed follow their config.
        let (mut m, _) = model(false);
        m.normalize_obs = None;
        let old = m.to_json().unwrap();
        assert!(!old.contains("normalize_obs"));
        let parsed = ModelFile::from_json_bytes(old.as_bytes(), std::path::Path::new("old.json"));
        assert_eq!(parsed.unwrap().normalize_obs, None);
        assert!(!LoadedPolicy::from_model(&m, false).unwrap().norm_obs);
        assert!(LoadedPolicy::from_model(&m, true).unwrap().norm_obs);
    }

    #[test]
    fn evaluation_checks_the_observation_layout_and_the_action_width() {
        let (m, cfg) = model(true);
        let fresh = || LoadedPolicy::from_model(&m, true).unwrap();
        assert!(fresh().check_fits(&cfg.env).is_ok());
        assert_eq!(
            evaluate(&mut fresh(), &cfg.env, 1, 0, false).unwrap().len(),
            1
        );

        // Another observation width.
        let mut wider = cfg.env.clone();
        wider.obs.last_actions += 1;
        assert!(matches!(
            evaluate(&mut fresh(), &wider, 1, 0, false),
            Err(EvalError::Mismatch { .. })
        ));
        // Same width, an entry that means something else.
        let mut renamed = fresh();
        renamed.obs_layout[3] = "speed".into();
        match evaluate(&mut renamed, &cfg.env, 1, 0, false) {
            Err(EvalError::Layout { index, policy, env }) => {
                assert_eq!((index, policy.as_str()), (3, "speed"));
                assert_eq!(env, obs_layout(&cfg.env)[3]);
            }
            other => panic!("expected a layout error, got {other:?}"),
        }
        // A policy with three outputs.
        let mut three = fresh();
        let obs_width = three.policy.obs_dim();
        let spec = MlpSpec::new(
            vec![obs_width, 8, 3],
            Activation::Tanh,
            Activation::Identity,
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        three.policy = GaussianPolicy::new(spec, -0.5, &mut rng).unwrap();
        assert!(matches!(
            evaluate(&mut three, &cfg.env, 1, 0, false),
            Err(EvalError::ActionWidth { policy: 3, env: 4 })
        ));
    }
}
