//! N environments stepped in lockstep with auto-reset and batched outputs.

use crate::config::{EnvConfig, EnvConfigError};
use crate::task::{EnvSnapshot, NavEnv, StepInfo, ACT_DIM};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The exact position of a ChaCha8 stream, for checkpoints.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte key.
    pub seed: Vec<u8>,
    /// Stream number.
    pub stream: u64,
    /// Word position in the stream (as a decimal string: JSON numbers cannot hold u128).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed().to_vec(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// Rebuilds the generator, or explains why the state is damaged.
    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        let seed: [u8; 32] = self
            .seed
            .as_slice()
            .try_into()
            .map_err(|_| format!("RNG seed has {} bytes, expected 32", self.seed.len()))?;
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| format!("RNG word position {:?} is not an integer", self.word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// The generator of stream `stream` for run seed `seed`: every random source of a run is one
/// stream of the same key, so sources never overlap and thread counts cannot matter.
pub fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Checkpoint state of a [`VecEnv`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VecEnvSnapshot {
    /// Episode-seed generators, one per environment.
    pub seeders: Vec<RngState>,
    /// Environment states.
    pub envs: Vec<EnvSnapshot>,
}

/// N copies of [`NavEnv`] with batched, preallocated outputs. Environment `i` draws its episode
/// seeds from stream `i` of the run seed; a finished episode is reset at once and its last
/// observation kept in [`VecEnv::final_observations`] for bootstrapping.
#[derive(Debug, Clone)]
pub struct VecEnv {
    envs: Vec<NavEnv>,
    seeders: Vec<ChaCha8Rng>,
    obs_dim: usize,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    rewards: Vec<f32>,
    costs: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    infos: Vec<StepInfo>,
}

impl VecEnv {
    /// `num_envs` environments; call [`VecEnv::reset`] before stepping.
    pub fn new(cfg: &EnvConfig, num_envs: usize, seed: u64) -> Result<Self, EnvConfigError> {
        let env = NavEnv::new(cfg)?;
        let obs_dim = env.obs_dim();
        let n = num_envs.max(1);
        Ok(Self {
            envs: vec![env; n],
            seeders: (0..n as u64).map(|i| stream_rng(seed, i)).collect(),
            obs_dim,
            obs: vec![0.0; n * obs_dim],
            final_obs: vec![0.0; n * obs_dim],
            rewards: vec![0.0; n],
            costs: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            infos: vec![StepInfo::default(); n],
        })
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length (4).
    pub fn act_dim(&self) -> usize {
        ACT_DIM
    }

    /// The environments.
    pub fn envs(&self) -> &[NavEnv] {
        &self.envs
    }

    /// Sets the difficulty of every environment's next episodes ([`NavEnv::set_difficulty`]);
    /// episodes in progress keep theirs.
    pub fn set_difficulty(&mut self, difficulty: f64) {
        for env in &mut self.envs {
            env.set_difficulty(difficulty);
        }
    }

    /// The difficulty of the next episodes (see [`VecEnv::set_difficulty`]).
    pub fn difficulty(&self) -> f64 {
        self.envs[0].difficulty()
    }

    /// Resets every environment with a fresh episode seed.
    pub fn reset(&mut self) {
        for i in 0..self.envs.len() {
            let episode_seed = self.seeders[i].next_u64();
            let width = self.obs_dim;
            self.envs[i].reset(episode_seed, &mut self.obs[i * width..(i + 1) * width]);
        }
    }

    /// Steps every environment with its row of `actions` (N × 4); finished episodes restart.
    pub fn step(&mut self, actions: &[f32]) {
        let n = self.envs.len();
        for mut shard in self.shards(n) {
            shard.step(actions);
        }
    }

    /// The environments in runs of `envs_per_shard` (at least 1; the last run shorter), in
    /// order, each with its rows of every output: stepping every shard with its rows of the
    /// actions ([`VecEnvShard::step`]) is [`VecEnv::step`], bit for bit, whatever the split
    /// and whichever thread steps which shard (an environment's step reads and writes only its
    /// own state, rows and episode-seed stream). For callers that step the shards on threads.
    pub fn shards(&mut self, envs_per_shard: usize) -> impl Iterator<Item = VecEnvShard<'_>> {
        let k = envs_per_shard.max(1);
        let w = self.obs_dim;
        self.envs
            .chunks_mut(k)
            .zip(self.seeders.chunks_mut(k))
            .zip(self.obs.chunks_mut(k * w))
            .zip(self.final_obs.chunks_mut(k * w))
            .zip(self.rewards.chunks_mut(k))
            .zip(self.costs.chunks_mut(k))
            .zip(self.terminated.chunks_mut(k))
            .zip(self.truncated.chunks_mut(k))
            .zip(self.infos.chunks_mut(k))
            .map(
                move |(
                    (
                        ((((((envs, seeders), obs), final_obs), rewards), costs), terminated),
                        truncated,
                    ),
                    infos,
                )| {
                    VecEnvShard {
                        envs,
                        seeders,
                        width: w,
                        obs,
                        final_obs,
                        rewards,
                        costs,
                        terminated,
                        truncated,
                        infos,
                    }
                },
            )
    }

    /// Ends environment `i`'s episode now (the trainer's cut of PPO-EarlyTerminated): its
    /// current observation becomes its final one and the next episode starts with the next
    /// seed of its stream, exactly as after a termination in [`VecEnv::step`].
    pub fn end_episode(&mut self, i: usize) {
        let width = self.obs_dim;
        let row = &mut self.obs[i * width..(i + 1) * width];
        self.final_obs[i * width..(i + 1) * width].copy_from_slice(row);
        let episode_seed = self.seeders[i].next_u64();
        self.envs[i].reset(episode_seed, row);
    }

    /// Current observations (N × obs_dim); after a finished episode, the first of the next.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Last observations of episodes that ended on the last step (rows valid where
    /// terminated or truncated).
    pub fn final_observations(&self) -> &[f32] {
        &self.final_obs
    }

    /// Rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// Costs of the last step.
    pub fn costs(&self) -> &[f32] {
        &self.costs
    }

    /// Termination flags of the last step.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Truncation flags of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Step details of the last step.
    pub fn infos(&self) -> &[StepInfo] {
        &self.infos
    }

    /// Checkpoint state.
    pub fn snapshot(&self) -> VecEnvSnapshot {
        VecEnvSnapshot {
            seeders: self.seeders.iter().map(RngState::capture).collect(),
            envs: self.envs.iter().map(NavEnv::snapshot).collect(),
        }
    }

    /// Restores a [`VecEnv::snapshot`] and recomputes the observations.
    pub fn restore(&mut self, snap: &VecEnvSnapshot) -> Result<(), String> {
        if snap.envs.len() != self.envs.len() || snap.seeders.len() != self.envs.len() {
            return Err(format!(
                "snapshot holds {} environments, the configuration has {}",
                snap.envs.len(),
                self.envs.len()
            ));
        }
        let width = self.obs_dim;
        for i in 0..self.envs.len() {
            self.seeders[i] = snap.seeders[i].restore()?;
            self.envs[i].restore(&snap.envs[i])?;
            self.envs[i].write_obs(&mut self.obs[i * width..(i + 1) * width]);
        }
        Ok(())
    }
}

/// A run of consecutive environments of a [`VecEnv`] and their rows of every output (see
/// [`VecEnv::shards`]).
#[derive(Debug)]
pub struct VecEnvShard<'a> {
    envs: &'a mut [NavEnv],
    seeders: &'a mut [ChaCha8Rng],
    width: usize,
    obs: &'a mut [f32],
    final_obs: &'a mut [f32],
    rewards: &'a mut [f32],
    costs: &'a mut [f32],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    infos: &'a mut [StepInfo],
}

impl VecEnvShard<'_> {
    /// Number of environments in the shard.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// True for a shard without environments.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Steps the shard's environments with their rows of `actions` (`len()` × 4, the
    /// shard's own rows, not the whole batch's); finished episodes restart.
    pub fn step(&mut self, actions: &[f32]) {
        let width = self.width;
        // Physics of all copies batched four at a time; bit for bit the per-copy results.
        NavEnv::step_many(self.envs, actions, self.obs, self.infos);
        for i in 0..self.envs.len() {
            let info = self.infos[i];
            self.rewards[i] = info.reward as f32;
            self.costs[i] = info.cost as f32;
            self.terminated[i] = info.terminated;
            self.truncated[i] = info.truncated;
            if info.terminated || info.truncated {
                let row = &mut self.obs[i * width..(i + 1) * width];
                self.final_obs[i * width..(i + 1) * width].copy_from_slice(row);
                let episode_seed = self.seeders[i].next_u64();
                self.envs[i].reset(episode_seed, row);
            }
        }
    }
}
