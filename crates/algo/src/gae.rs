//! Generalised advantage estimation (GAE, Schulman et al. 2016) over a time-major rollout buffer.
//!
//! # Layout
//!
//! A rollout holds `T` steps of `N` vectorised environments, stored time-major: the flat index of
//! step `t` of environment `n` is `t * N + n`. Storage is `f32`; the recursion runs in **`f64`**
//! (one running scalar per environment) and is rounded to `f32` once per output element, so long
//! rollouts do not accumulate `f32` rounding along the chain.
//!
//! # Episode ends
//!
//! With `δ_t = r_t + γ·V_next − V(s_t)` and `A_t = δ_t + γ·λ·c_t·A_{t+1}`:
//!
//! | step `t` ended by | `V_next` | chain `c_t` |
//! | --- | --- | --- |
//! | termination (`terminated`) | 0 (no bootstrap) | 0 |
//! | time limit (`truncated`) | `bootstrap_values[t*N+n]`, the critic's value of the episode's final observation | 0 |
//! | nothing, `t < T − 1` | `V(s_{t+1}) = values[(t+1)*N+n]` | 1 |
//! | nothing, `t = T − 1` (epoch cut-off) | `last_values[n]`, the value of the current observation | 1 |
//!
//! A step flagged both terminated and truncated counts as terminated (Gymnasium convention).
//! This is what Stable-Baselines3 and OmniSafe do. CleanRL's `ppo_continuous_action.py` does
//! not: it folds `truncations` into `dones` (`np.logical_or`), so a time limit ends the chain
//! with no bootstrap, as the report's code did (`algo.bootstrap_truncation = false` here).
//! Returns (critic targets) are `A_t + V(s_t)`. The same function serves rewards and costs.
//!
//! ```
//! use cppo_algo::gae::{compute_gae, GaeInputs};
//! // One environment, two steps, the second truncated by the time limit.
//! let p = GaeInputs {
//!     n_envs: 1,
//!     rewards: &[1.0, 1.0],
//!     values: &[0.5, 0.5],
//!     terminated: &[false, false],
//!     truncated: &[false, true],
//!     bootstrap_values: &[0.0, 2.0],
//!     last_values: &[7.0], // not used: the last step ended the episode
//! };
//! let (mut adv, mut ret) = ([0.0; 2], [0.0; 2]);
//! compute_gae(&p, 0.5, 1.0, &mut adv, &mut ret);
//! // t = 1: δ = 1 + 0.5·2 − 0.5 = 1.5; t = 0: δ = 1 + 0.5·0.5 − 0.5 = 0.75, A = 0.75 + 0.5·1.5.
//! assert_eq!(adv, [1.5, 1.5]);
//! assert_eq!(ret, [2.0, 2.0]);
//! ```

/// One rollout's inputs to [`compute_gae`], all borrowed, time-major (`index = t * n_envs + n`).
#[derive(Debug, Clone, Copy)]
pub struct GaeInputs<'a> {
    /// Number of vectorised environments `N` (> 0).
    pub n_envs: usize,
    /// Reward (or cost) received after each step, `[T * N]`.
    pub rewards: &'a [f32],
    /// Critic value `V(s_t)` of the observation each step was taken from, `[T * N]`.
    pub values: &'a [f32],
    /// The step ended the episode by a true termination (no bootstrap), `[T * N]`.
    pub terminated: &'a [bool],
    /// The step ended the episode by the time limit (bootstrap from `bootstrap_values`), `[T * N]`.
    pub truncated: &'a [bool],
    /// Critic value of the final observation of an episode truncated at that step, `[T * N]`.
    /// Read only where `truncated && !terminated`; other entries may hold anything (even NaN).
    pub bootstrap_values: &'a [f32],
    /// Critic value of each environment's current observation after the last step, `[N]`
    /// (bootstrap at the epoch cut-off).
    pub last_values: &'a [f32],
}

impl GaeInputs<'_> {
    /// Number of time steps `T` (`rewards.len() / n_envs`).
    ///
    /// # Panics
    /// If `n_envs` is 0.
    pub fn steps(&self) -> usize {
        assert!(self.n_envs > 0, "GaeInputs::n_envs must be > 0");
        self.rewards.len() / self.n_envs
    }

    /// Panics with a message naming the first buffer whose length is wrong.
    fn check(&self, gamma: f32, lam: f32, adv_len: usize, ret_len: usize) {
        let t = self.steps();
        let len = t * self.n_envs;
        assert_eq!(
            self.rewards.len(),
            len,
            "GAE: rewards length {} is not a multiple of n_envs {}",
            self.rewards.len(),
            self.n_envs
        );
        for (name, l) in [
            ("values", self.values.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("bootstrap_values", self.bootstrap_values.len()),
            ("advantage output", adv_len),
            ("return output", ret_len),
        ] {
            assert_eq!(l, len, "GAE: {name} length {l}, expected T*N = {len}");
        }
        assert_eq!(
            self.last_values.len(),
            self.n_envs,
            "GAE: last_values length {}, expected N = {}",
            self.last_values.len(),
            self.n_envs
        );
        assert!(
            (0.0..=1.0).contains(&gamma),
            "GAE: gamma must be in [0, 1], got {gamma}"
        );
        assert!(
            (0.0..=1.0).contains(&lam),
            "GAE: lambda must be in [0, 1], got {lam}"
        );
    }
}

/// Computes GAE advantages and returns (`advantage + V(s_t)`) into caller-provided buffers of
/// length `T * N`, without allocating. See the [module docs](self) for the episode-end rules.
/// Arithmetic is in `f64`.
///
/// # Panics
/// If a buffer length disagrees with `T * N` (or `N` for `last_values`), `n_envs` is 0, or
/// `gamma` / `lam` lie outside `[0, 1]`.
pub fn compute_gae(
    p: &GaeInputs<'_>,
    gamma: f32,
    lam: f32,
    adv_out: &mut [f32],
    ret_out: &mut [f32],
) {
    p.check(gamma, lam, adv_out.len(), ret_out.len());
    let n_envs = p.n_envs;
    let steps = p.steps();
    let gamma = f64::from(gamma);
    let gl = gamma * f64::from(lam);
    for n in 0..n_envs {
        let mut running = 0.0_f64;
        for t in (0..steps).rev() {
            let i = t * n_envs + n;
            let (next_value, chain) = if p.terminated[i] {
                (0.0, 0.0)
            } else if p.truncated[i] {
                (f64::from(p.bootstrap_values[i]), 0.0)
            } else if t + 1 == steps {
                (f64::from(p.last_values[n]), 1.0)
            } else {
                (f64::from(p.values[i + n_envs]), 1.0)
            };
            let v = f64::from(p.values[i]);
            let delta = f64::from(p.rewards[i]) + gamma * next_value - v;
            running = if chain == 0.0 {
                delta
            } else {
                delta + gl * running
            };
            adv_out[i] = running as f32;
            ret_out[i] = (running + v) as f32;
        }
    }
}

/// Mean and unbiased standard deviation (divisor `n − 1`, as `torch.std`) of `x`, in `f64`.
/// Returns `(0, 0)` for an empty slice and a standard deviation of 0 for one element.
pub fn mean_std(x: &[f32]) -> (f64, f64) {
    if x.is_empty() {
        return (0.0, 0.0);
    }
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    if x.len() < 2 {
        return (mean, 0.0);
    }
    let ss = x
        .iter()
        .map(|&v| {
            let d = f64::from(v) - mean;
            d * d
        })
        .sum::<f64>();
    (mean, (ss / (n - 1.0)).sqrt())
}

/// Standardises `x` in place: `x ← (x − mean) / (std + 1e-8)` with the unbiased standard
/// deviation (SB3 / CleanRL / OmniSafe convention). Returns the `(mean, std)` used.
/// An empty slice is left alone; a constant slice becomes all zeros.
pub fn standardise(x: &mut [f32]) -> (f64, f64) {
    let (mean, std) = mean_std(x);
    let denom = std + 1e-8;
    for v in x.iter_mut() {
        *v = ((f64::from(*v) - mean) / denom) as f32;
    }
    (mean, std)
}

/// Centres `x` in place (`x ← x − mean`, OmniSafe's treatment of cost advantages) and returns the
/// mean removed.
pub fn centre(x: &mut [f32]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let mean = x.iter().map(|&v| f64::from(v)).sum::<f64>() / x.len() as f64;
    for v in x.iter_mut() {
        *v = (f64::from(*v) - mean) as f32;
    }
    mean
}
