//! Diagonal Gaussian policy with a state-independent learnable log-std, its distribution
//! functions, and the batched PPO clipped-surrogate loss with its gradient.

use ndarray::{ArrayView1, ArrayView2, ArrayViewMut1, ArrayViewMut2};
use rand::RngCore;

use crate::init::standard_normal_pair;
use crate::mlp::{ensure_len, init_orthogonal, view2, MlpCore, MlpLayout};
use crate::MlpWorkspace;
use crate::{Float, MlpSpec, NetsError, Trainable};

/// ln(2π).
pub const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Gain of the hidden layers in [`GaussianPolicy::new`] and [`crate::ValueNet::new`]: √2.
pub const HIDDEN_GAIN: f64 = core::f64::consts::SQRT_2;
/// Gain of the policy's mean head in [`GaussianPolicy::new`]: 0.01 (near-zero initial means).
pub const POLICY_HEAD_GAIN: f64 = 0.01;
/// Gain of a value head in [`crate::ValueNet::new`]: 1.
pub const VALUE_HEAD_GAIN: f64 = 1.0;

/// Log-density of a diagonal Gaussian N(mean, diag(exp(log_std)²)) at `action`:
/// −½ Σⱼ zⱼ² − Σⱼ log_stdⱼ − (d/2) ln 2π with zⱼ = (actionⱼ − meanⱼ) / exp(log_stdⱼ).
///
/// # Panics
/// If the lengths differ.
pub fn gaussian_log_prob<F: Float>(action: &[F], mean: &[F], log_std: &[F]) -> F {
    assert!(
        action.len() == mean.len() && mean.len() == log_std.len(),
        "gaussian_log_prob: length mismatch"
    );
    let half = F::from_f64(0.5);
    let mut acc = F::from_f64(-0.5 * LN_2PI * action.len() as f64);
    for ((&a, &m), &s) in action.iter().zip(mean).zip(log_std) {
        let z = (a - m) * (-s).exp();
        acc -= half * z * z + s;
    }
    acc
}

/// Adds `scale ·` ∂ log p / ∂mean to `d_mean` and `scale ·` ∂ log p / ∂log_std to
/// `d_log_std` ([`gaussian_log_prob`]): ∂/∂meanⱼ = zⱼ / stdⱼ, ∂/∂log_stdⱼ = zⱼ² − 1.
/// Returns log p.
///
/// # Panics
/// If the lengths differ.
pub fn gaussian_log_prob_grad<F: Float>(
    action: &[F],
    mean: &[F],
    log_std: &[F],
    scale: F,
    d_mean: &mut [F],
    d_log_std: &mut [F],
) -> F {
    let d = action.len();
    assert!(
        mean.len() == d && log_std.len() == d && d_mean.len() == d && d_log_std.len() == d,
        "gaussian_log_prob_grad: length mismatch"
    );
    let half = F::from_f64(0.5);
    let mut acc = F::from_f64(-0.5 * LN_2PI * d as f64);
    for j in 0..d {
        let inv_std = (-log_std[j]).exp();
        let z = (action[j] - mean[j]) * inv_std;
        acc -= half * z * z + log_std[j];
        d_mean[j] += scale * z * inv_std;
        d_log_std[j] += scale * (z * z - F::ONE);
    }
    acc
}

/// Differential entropy of a diagonal Gaussian: Σⱼ log_stdⱼ + (d/2)(1 + ln 2π).
pub fn gaussian_entropy<F: Float>(log_std: &[F]) -> F {
    let mut h = F::from_f64(0.5 * (1.0 + LN_2PI) * log_std.len() as f64);
    for &s in log_std {
        h += s;
    }
    h
}

/// Mean over rows of the exact KL(p ‖ q) between diagonal Gaussians with per-row means
/// (`batch × d`) and shared log-stds:
/// Σⱼ [ln σ_qⱼ − ln σ_pⱼ + (σ_pⱼ² + (μ_pⱼ − μ_qⱼ)²) / (2σ_qⱼ²) − ½]. Accumulated in `f64`;
/// 0 for an empty batch.
///
/// # Panics
/// If the shapes differ.
pub fn diag_gaussian_kl<F: Float>(
    mean_p: ArrayView2<'_, F>,
    log_std_p: &[F],
    mean_q: ArrayView2<'_, F>,
    log_std_q: &[F],
) -> f64 {
    let d = log_std_p.len();
    assert!(
        mean_p.dim() == mean_q.dim() && mean_p.ncols() == d && log_std_q.len() == d,
        "diag_gaussian_kl: shape mismatch"
    );
    let n = mean_p.nrows();
    if n == 0 {
        return 0.0;
    }
    let mut total = 0.0f64;
    for j in 0..d {
        let (sp, sq) = (log_std_p[j].to_f64(), log_std_q[j].to_f64());
        let var_p = (2.0 * sp).exp();
        let inv_2var_q = 0.5 * (-2.0 * sq).exp();
        let mut sq_diff = 0.0;
        for (a, b) in mean_p.column(j).iter().zip(mean_q.column(j).iter()) {
            let dm = a.to_f64() - b.to_f64();
            sq_diff += dm * dm;
        }
        total += n as f64 * (sq - sp + var_p * inv_2var_q - 0.5) + sq_diff * inv_2var_q;
    }
    total / n as f64
}

/// PPO's sample estimate of KL(old ‖ new) from log-probabilities of the same actions:
/// mean((r − 1) − ln r) with ln r = new − old (non-negative, low variance; Schulman's "k3").
/// Accumulated in `f64`; 0 for an empty batch.
///
/// # Panics
/// If the lengths differ.
pub fn approx_kl<F: Float>(old_logp: ArrayView1<'_, F>, new_logp: ArrayView1<'_, F>) -> f64 {
    assert_eq!(old_logp.len(), new_logp.len(), "approx_kl: length mismatch");
    if old_logp.is_empty() {
        return 0.0;
    }
    let s: f64 = old_logp
        .iter()
        .zip(new_logp.iter())
        .map(|(&o, &n)| {
            let lr = n.to_f64() - o.to_f64();
            lr.exp_m1() - lr
        })
        .sum();
    s / old_logp.len() as f64
}

/// Statistics of one [`GaussianPolicy::ppo_loss_and_grad`] call (means over the minibatch,
/// computed in `f64`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoStats {
    /// The differentiated objective: `policy_loss − ent_coef · entropy`.
    pub loss: f64,
    /// Clipped surrogate loss −mean(min(r A, clip(r, 1 − ε, 1 + ε) A)).
    pub policy_loss: f64,
    /// Policy entropy per sample (state-independent: [`gaussian_entropy`] of the log-std).
    pub entropy: f64,
    /// mean((r − 1) − ln r), as in [`approx_kl`].
    pub approx_kl: f64,
    /// Fraction of samples with |r − 1| > ε.
    pub clip_frac: f64,
    /// Mean probability ratio r.
    pub ratio_mean: f64,
}

/// Diagonal Gaussian policy π(a | x) = N(μ(x), diag(σ²)): an MLP for the mean μ(x) and a
/// state-independent learnable log-std log σ (one per action dimension).
///
/// Parameters form one flat vector ([`GaussianPolicy::params`]): the mean network's parameters
/// (layout of [`crate::Mlp::params`]) followed by the `act_dim` log-std entries; the gradient
/// buffer has the same layout, so one [`crate::Adam`] covers the whole policy. Gradients are
/// *accumulated*; call [`GaussianPolicy::zero_grad`] before each minibatch.
///
/// Batched methods take observations as `batch × obs_dim` (already normalised by the caller)
/// and allocate nothing once the workspaces hold the largest batch ([`GaussianPolicy::reserve`]).
#[derive(Clone, Debug)]
pub struct GaussianPolicy<F: Float> {
    core: MlpCore<F>,
    /// Mean-network parameters, then log-std.
    params: Vec<F>,
    grads: Vec<F>,
    /// ∂L/∂μ workspace (cap × act_dim).
    dmean: Vec<F>,
    /// exp(−log_std) of the current call.
    inv_std: Vec<F>,
}

impl<F: Float> GaussianPolicy<F> {
    /// Orthogonally initialised policy (gains √2 hidden, 0.01 mean head, biases 0, drawn from
    /// `rng`) with every log-std entry `log_std_init` (e.g. 0.0 for σ = 1).
    pub fn new<R: RngCore + ?Sized>(
        spec: MlpSpec,
        log_std_init: f64,
        rng: &mut R,
    ) -> Result<Self, NetsError> {
        Self::with_gains(spec, log_std_init, HIDDEN_GAIN, POLICY_HEAD_GAIN, rng)
    }

    /// Like [`GaussianPolicy::new`] with explicit orthogonal gains.
    pub fn with_gains<R: RngCore + ?Sized>(
        spec: MlpSpec,
        log_std_init: f64,
        hidden_gain: f64,
        out_gain: f64,
        rng: &mut R,
    ) -> Result<Self, NetsError> {
        let mut p = Self::zeros(spec)?;
        let nm = p.core.n_params();
        init_orthogonal(
            p.core.spec(),
            &mut p.params[..nm],
            hidden_gain,
            out_gain,
            rng,
        );
        p.params[nm..]
            .iter_mut()
            .for_each(|s| *s = F::from_f64(log_std_init));
        Ok(p)
    }

    /// Policy with all parameters (and log-std) zero.
    pub fn zeros(spec: MlpSpec) -> Result<Self, NetsError> {
        let core = MlpCore::new(spec)?;
        let n = core.n_params() + core.spec().out_dim();
        let act = core.spec().out_dim();
        Ok(Self {
            core,
            params: vec![F::ZERO; n],
            grads: vec![F::ZERO; n],
            dmean: Vec::new(),
            inv_std: vec![F::ONE; act],
        })
    }

    /// Policy from the mean network's flat parameters and the log-std.
    pub fn from_parts(spec: MlpSpec, mean_params: &[F], log_std: &[F]) -> Result<Self, NetsError> {
        let mut p = Self::zeros(spec)?;
        let nm = p.core.n_params();
        if mean_params.len() != nm || log_std.len() != p.act_dim() {
            return Err(NetsError::Model(format!(
                "policy with sizes {:?} needs {nm} mean-network parameters and {} log-std entries, got {} and {}",
                p.spec().sizes,
                p.act_dim(),
                mean_params.len(),
                log_std.len()
            )));
        }
        p.params[..nm].copy_from_slice(mean_params);
        p.params[nm..].copy_from_slice(log_std);
        Ok(p)
    }

    /// The same policy in another float type (gradients zero).
    pub fn cast<G: Float>(&self) -> GaussianPolicy<G> {
        let conv = |v: &[F]| {
            v.iter()
                .map(|p| G::from_f64(p.to_f64()))
                .collect::<Vec<G>>()
        };
        GaussianPolicy::from_parts(
            self.spec().clone(),
            &conv(self.mean_params()),
            &conv(self.log_std()),
        )
        .expect("same spec")
    }

    /// Architecture of the mean network.
    pub fn spec(&self) -> &MlpSpec {
        self.core.spec()
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.spec().in_dim()
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.spec().out_dim()
    }

    /// Total parameter count (mean network + log-std).
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// All parameters: mean network, then log-std.
    pub fn params(&self) -> &[F] {
        &self.params
    }

    /// All parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [F] {
        &mut self.params
    }

    /// Accumulated gradients (layout of [`GaussianPolicy::params`]).
    pub fn grads(&self) -> &[F] {
        &self.grads
    }

    /// Accumulated gradients, mutable.
    pub fn grads_mut(&mut self) -> &mut [F] {
        &mut self.grads
    }

    /// Sets all gradients to zero.
    pub fn zero_grad(&mut self) {
        self.grads.iter_mut().for_each(|g| *g = F::ZERO);
    }

    /// The mean network's flat parameters.
    pub fn mean_params(&self) -> &[F] {
        &self.params[..self.core.n_params()]
    }

    /// The log-std (length `act_dim`).
    pub fn log_std(&self) -> &[F] {
        &self.params[self.core.n_params()..]
    }

    /// The log-std, mutable.
    pub fn log_std_mut(&mut self) -> &mut [F] {
        let nm = self.core.n_params();
        &mut self.params[nm..]
    }

    /// Weight of mean-network layer `l` (`in × out`).
    pub fn weight(&self, l: usize) -> ArrayView2<'_, F> {
        self.core.weight(&self.params, l)
    }

    /// Bias of mean-network layer `l`.
    pub fn bias(&self, l: usize) -> ArrayView1<'_, F> {
        self.core.bias(&self.params, l)
    }

    /// Sizes the workspaces for batches of up to `max_batch` rows.
    pub fn reserve(&mut self, max_batch: usize) {
        self.core.reserve(max_batch);
        ensure_len(&mut self.dmean, max_batch * self.core.spec().out_dim());
    }

    /// Rows the workspaces currently hold.
    pub fn capacity(&self) -> usize {
        self.core.capacity()
    }

    /// Per-sample entropy (state-independent), [`gaussian_entropy`] of the log-std.
    pub fn entropy(&self) -> F {
        gaussian_entropy(self.log_std())
    }

    fn update_inv_std(&mut self) {
        let nm = self.core.n_params();
        for (i, &s) in self.inv_std.iter_mut().zip(&self.params[nm..]) {
            *i = (-s).exp();
        }
    }

    fn check_obs(&self, obs: &ArrayView2<'_, F>, what: &str) {
        assert_eq!(
            obs.ncols(),
            self.obs_dim(),
            "GaussianPolicy::{what}: observations have {} columns, the policy takes {}",
            obs.ncols(),
            self.obs_dim()
        );
    }

    /// Deterministic action: the mean μ(x) (`batch × act_dim`, a workspace view).
    ///
    /// # Panics
    /// If `obs` does not have `obs_dim` columns.
    pub fn mean_action(&mut self, obs: ArrayView2<'_, F>) -> ArrayView2<'_, F> {
        self.check_obs(&obs, "mean_action");
        let nm = self.core.n_params();
        self.core.forward(&self.params[..nm], obs)
    }

    /// Samples actions a = μ(x) + σ ⊙ ε for the given standard-normal `noise` ε
    /// (`batch × act_dim`) into `actions`, and their log-probabilities into `logp`
    /// (exactly −½|ε|² − Σ log σ − (d/2) ln 2π). Allocates nothing after [`Self::reserve`].
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn act(
        &mut self,
        obs: ArrayView2<'_, F>,
        noise: ArrayView2<'_, F>,
        mut actions: ArrayViewMut2<'_, F>,
        logp: ArrayViewMut1<'_, F>,
    ) {
        assert_eq!(
            noise.dim(),
            actions.dim(),
            "GaussianPolicy::act: noise and actions shapes differ"
        );
        actions.assign(&noise);
        self.act_from_noise_in_place(obs, actions, logp);
    }

    /// Like [`GaussianPolicy::act`] with the noise drawn from `rng` (hand-written Box–Muller,
    /// [`crate::fill_standard_normal`] order: row-major pairs).
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn act_rng<R: RngCore + ?Sized>(
        &mut self,
        obs: ArrayView2<'_, F>,
        rng: &mut R,
        mut actions: ArrayViewMut2<'_, F>,
        logp: ArrayViewMut1<'_, F>,
    ) {
        let mut spare: Option<f64> = None;
        for v in actions.iter_mut() {
            let z = match spare.take() {
                Some(z) => z,
                None => {
                    let (a, b) = standard_normal_pair(rng);
                    spare = Some(b);
                    a
                }
            };
            *v = F::from_f64(z);
        }
        self.act_from_noise_in_place(obs, actions, logp);
    }

    fn act_from_noise_in_place(
        &mut self,
        obs: ArrayView2<'_, F>,
        actions: ArrayViewMut2<'_, F>,
        logp: ArrayViewMut1<'_, F>,
    ) {
        self.check_obs(&obs, "act");
        act_rows(
            &self.core.layout,
            &self.params,
            &mut self.core.ws,
            obs,
            actions,
            logp,
        );
    }

    /// Log-probabilities of `actions` (`batch × act_dim`) under π(· | obs) into `logp`.
    /// Leaves the forward pass cached for [`GaussianPolicy::log_prob_backward`].
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn log_prob(
        &mut self,
        obs: ArrayView2<'_, F>,
        actions: ArrayView2<'_, F>,
        mut logp: ArrayViewMut1<'_, F>,
    ) {
        self.check_obs(&obs, "log_prob");
        let (n, d) = (obs.nrows(), self.act_dim());
        assert_eq!(
            actions.dim(),
            (n, d),
            "GaussianPolicy::log_prob: actions must be batch × act_dim"
        );
        assert_eq!(
            logp.len(),
            n,
            "GaussianPolicy::log_prob: logp must have batch entries"
        );
        self.update_inv_std();
        let nm = self.core.n_params();
        let log_std = &self.params[nm..];
        let half = F::from_f64(0.5);
        let mut base = F::from_f64(-0.5 * LN_2PI * d as f64);
        for &s in log_std {
            base -= s;
        }
        let mean = self.core.forward(&self.params[..nm], obs);
        for ((a, m), lp) in actions
            .rows()
            .into_iter()
            .zip(mean.rows())
            .zip(logp.iter_mut())
        {
            let mut acc = base;
            for j in 0..d {
                let z = (a[j] - m[j]) * self.inv_std[j];
                acc -= half * z * z;
            }
            *lp = acc;
        }
    }

    /// Backward pass of the last [`GaussianPolicy::log_prob`] (same `actions`): adds the
    /// gradient of Σᵢ `dlogp`ᵢ · log π(aᵢ | xᵢ) w.r.t. all parameters (mean network and
    /// log-std) to the gradient buffer. Building block for custom objectives.
    ///
    /// # Panics
    /// If the shapes do not match the last forward pass.
    pub fn log_prob_backward(&mut self, actions: ArrayView2<'_, F>, dlogp: ArrayView1<'_, F>) {
        let (n, d) = (self.core.batch(), self.act_dim());
        assert_eq!(
            actions.dim(),
            (n, d),
            "GaussianPolicy::log_prob_backward: actions shape differs from the last forward"
        );
        assert_eq!(
            dlogp.len(),
            n,
            "GaussianPolicy::log_prob_backward: dlogp must have batch entries"
        );
        self.update_inv_std();
        ensure_len(&mut self.dmean, n * d);
        let nm = self.core.n_params();
        let (gm, gls) = self.grads.split_at_mut(nm);
        {
            let mean = self.core.output();
            let dmean = &mut self.dmean[..n * d];
            for (i, (a, m)) in actions.rows().into_iter().zip(mean.rows()).enumerate() {
                let g = dlogp[i];
                for j in 0..d {
                    let z = (a[j] - m[j]) * self.inv_std[j];
                    dmean[i * d + j] = g * z * self.inv_std[j];
                    gls[j] += g * (z * z - F::ONE);
                }
            }
        }
        self.core
            .backward(&self.params[..nm], gm, view2(&self.dmean, n, d), false);
    }

    /// CUP's projection loss (Yang et al., NeurIPS 2022; OmniSafe `cup.py` `_loss_pi_cost`)
    /// on a minibatch and its gradient, *added* to the gradient buffer (call
    /// [`GaussianPolicy::zero_grad`] first). With ℓᵢ = log π(aᵢ | xᵢ) under the current
    /// parameters, rᵢ = exp(ℓᵢ − `old_logp`ᵢ) (the ratio to the rollout policy) and q the
    /// reference distribution (mean `ref_mean`ᵢ, log-std `ref_log_std`: the policy after the
    /// PPO step), the differentiated objective is
    ///
    /// L = (1/N) Σᵢ [ `cost_coef` · rᵢ · `adv_c`ᵢ + KL(π(· | xᵢ) ‖ qᵢ) ]
    ///
    /// where `cost_coef` = λ·(1 − γλ_GAE)/(1 − γ). Gradient, per row (σ the current std):
    /// ∂L/∂μᵢ = [wᵢ (aᵢ − μᵢ)/σ² + (μᵢ − μ_qᵢ)/σ_q²]/N with wᵢ = `cost_coef`·rᵢ·`adv_c`ᵢ,
    /// ∂L/∂log σ = Σᵢ [wᵢ ((aᵢ − μᵢ)²/σ² − 1) + σ²/σ_q² − 1]/N, back-propagated through the
    /// mean network. Returns the loss and the mean exact KL(π ‖ q) of the batch.
    ///
    /// # Panics
    /// If the shapes do not agree.
    #[allow(clippy::too_many_arguments)]
    pub fn cup_projection_loss_and_grad(
        &mut self,
        obs: ArrayView2<'_, F>,
        actions: ArrayView2<'_, F>,
        old_logp: ArrayView1<'_, F>,
        adv_c: ArrayView1<'_, F>,
        cost_coef: F,
        ref_mean: ArrayView2<'_, F>,
        ref_log_std: &[F],
    ) -> (f64, f64) {
        self.check_obs(&obs, "cup_projection_loss_and_grad");
        let (n, d) = (obs.nrows(), self.act_dim());
        assert!(
            actions.dim() == (n, d)
                && ref_mean.dim() == (n, d)
                && old_logp.len() == n
                && adv_c.len() == n
                && ref_log_std.len() == d,
            "cup_projection_loss_and_grad: shapes do not agree"
        );
        if n == 0 {
            return (0.0, 0.0);
        }
        self.reserve(n);
        self.update_inv_std();
        ensure_len(&mut self.dmean, n * d);
        let nm = self.core.n_params();
        let inv_n = F::from_f64(1.0 / n as f64);
        let half = F::from_f64(0.5);
        let mut base = F::from_f64(-0.5 * LN_2PI * d as f64);
        for &s in &self.params[nm..] {
            base -= s;
        }
        let (mut loss, mut kl) = (0.0f64, 0.0f64);
        {
            let (gm_ls, params) = (&mut self.grads, &self.params);
            let log_std = &params[nm..];
            let gls = &mut gm_ls[nm..];
            let mean = self.core.forward(&params[..nm], obs);
            let dmean = &mut self.dmean[..n * d];
            for (i, (a, m)) in actions.rows().into_iter().zip(mean.rows()).enumerate() {
                let mut lp = base;
                for j in 0..d {
                    let z = (a[j] - m[j]) * self.inv_std[j];
                    lp -= half * z * z;
                }
                let w = cost_coef * (lp - old_logp[i]).exp() * adv_c[i];
                let mut kl_i = 0.0f64;
                for j in 0..d {
                    let z = (a[j] - m[j]) * self.inv_std[j];
                    let inv_var_q = (F::from_f64(-2.0) * ref_log_std[j]).exp();
                    let var = (F::from_f64(2.0) * log_std[j]).exp();
                    let dm = m[j] - ref_mean[[i, j]];
                    kl_i += (ref_log_std[j] - log_std[j]).to_f64()
                        + ((var + dm * dm) * inv_var_q).to_f64() * 0.5
                        - 0.5;
                    dmean[i * d + j] = (w * z * self.inv_std[j] + dm * inv_var_q) * inv_n;
                    gls[j] += (w * (z * z - F::ONE) + var * inv_var_q - F::ONE) * inv_n;
                }
                loss += w.to_f64() + kl_i;
                kl += kl_i;
            }
        }
        let gm = &mut self.grads[..nm];
        self.core
            .backward(&self.params[..nm], gm, view2(&self.dmean, n, d), false);
        (loss / n as f64, kl / n as f64)
    }

    /// Mean over the batch of the exact KL(self ‖ other) between the two policies' action
    /// distributions at `obs` ([`diag_gaussian_kl`]).
    ///
    /// # Panics
    /// If the policies' shapes differ or `obs` has the wrong width.
    pub fn kl_divergence(&mut self, other: &mut GaussianPolicy<F>, obs: ArrayView2<'_, F>) -> f64 {
        assert_eq!(
            self.spec().sizes,
            other.spec().sizes,
            "GaussianPolicy::kl_divergence: architectures differ"
        );
        self.check_obs(&obs, "kl_divergence");
        let nm = self.core.n_params();
        let mp = self.core.forward(&self.params[..nm], obs);
        let mq = other.core.forward(&other.params[..nm], obs);
        diag_gaussian_kl(mp, &self.params[nm..], mq, &other.params[nm..])
    }

    /// PPO clipped-surrogate loss on a minibatch and its gradient, *added* to the gradient
    /// buffer (call [`GaussianPolicy::zero_grad`] first).
    ///
    /// With log-probabilities ℓᵢ = log π(aᵢ | xᵢ) under the current parameters,
    /// rᵢ = exp(ℓᵢ − `old_logp`ᵢ) and H the entropy, the differentiated objective is
    ///
    /// L = −(1/N) Σᵢ min(rᵢ Aᵢ, clip(rᵢ, 1 − ε, 1 + ε) Aᵢ) − `ent_coef` · H
    ///
    /// (advantages `adv` are used as given: normalise them beforehand if wanted; for
    /// PPO-Lagrangian pass the combined advantage). The gradient of the min is rᵢAᵢ·∇ℓᵢ/N
    /// except where the clipped branch is strictly active (Aᵢ > 0, rᵢ > 1 + ε or Aᵢ < 0,
    /// rᵢ < 1 − ε), where it is 0, as autograd gives. Returns the loss and statistics.
    /// Allocates nothing after [`GaussianPolicy::reserve`].
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn ppo_loss_and_grad(
        &mut self,
        obs: ArrayView2<'_, F>,
        actions: ArrayView2<'_, F>,
        old_logp: ArrayView1<'_, F>,
        adv: ArrayView1<'_, F>,
        clip_eps: F,
        ent_coef: F,
    ) -> PpoStats {
        self.check_obs(&obs, "ppo_loss_and_grad");
        let (n, d) = (obs.nrows(), self.act_dim());
        assert_eq!(
            actions.dim(),
            (n, d),
            "ppo_loss_and_grad: actions must be batch × act_dim"
        );
        assert_eq!(
            old_logp.len(),
            n,
            "ppo_loss_and_grad: old_logp must have batch entries"
        );
        assert_eq!(
            adv.len(),
            n,
            "ppo_loss_and_grad: adv must have batch entries"
        );
        self.reserve(n);
        let entropy = self.entropy().to_f64();
        let nm = self.core.n_params();
        for g in self.grads[nm..].iter_mut() {
            *g -= ent_coef; // ∂(−c·H)/∂log_stdⱼ
        }
        let inv_n = F::from_f64(1.0 / n.max(1) as f64);
        let sums = ppo_rows(
            &self.core.layout,
            &self.params,
            &mut self.core.ws,
            &mut self.dmean,
            &mut self.inv_std,
            &mut self.grads,
            PpoBatch {
                obs: obs.view(),
                actions: actions.view(),
                old_logp: old_logp.view(),
                adv: adv.view(),
            },
            clip_eps,
            inv_n,
        );
        sums.stats(entropy, ent_coef.to_f64())
    }

    /// A fresh workspace for [`GaussianPolicy::ppo_loss_and_grad_with`] and
    /// [`GaussianPolicy::act_with`].
    pub fn workspace(&self) -> PolicyWorkspace<F> {
        PolicyWorkspace {
            mlp: self.core.layout.workspace(),
            dmean: Vec::new(),
            inv_std: vec![F::ONE; self.act_dim()],
        }
    }

    /// The data term of [`GaussianPolicy::ppo_loss_and_grad`] on a chunk of a minibatch,
    /// with the workspace `ws` and the gradient buffer `grads` (length
    /// [`GaussianPolicy::num_params`]) given by the caller: adds the gradient of
    /// −`inv_n` Σ_chunk min(rᵢAᵢ, clip(rᵢ)Aᵢ) to `grads` and returns the chunk's sums. The
    /// parameters are only read, so chunks can run on different threads; with `inv_n` = 1/N
    /// of the whole minibatch, summing the chunks' gradients and [`PpoSums`] (in a fixed order)
    /// and adding [`GaussianPolicy::add_entropy_grad`] gives the minibatch's loss and gradient.
    /// Allocates nothing once `ws` has held a chunk this large.
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn ppo_loss_and_grad_with(
        &self,
        ws: &mut PolicyWorkspace<F>,
        grads: &mut [F],
        batch: PpoBatch<'_, F>,
        clip_eps: F,
        inv_n: F,
    ) -> PpoSums {
        self.check_obs(&batch.obs, "ppo_loss_and_grad_with");
        assert_eq!(
            grads.len(),
            self.num_params(),
            "ppo_loss_and_grad_with: gradient buffer has the wrong length"
        );
        ppo_rows(
            &self.core.layout,
            &self.params,
            &mut ws.mlp,
            &mut ws.dmean,
            &mut ws.inv_std,
            grads,
            batch,
            clip_eps,
            inv_n,
        )
    }

    /// Adds the gradient of −`ent_coef` · H (the entropy bonus) to `grads`.
    pub fn add_entropy_grad(&self, grads: &mut [F], ent_coef: F) {
        let nm = self.core.n_params();
        for g in grads[nm..].iter_mut() {
            *g -= ent_coef;
        }
    }

    /// [`GaussianPolicy::act`] with the caller's workspace (parameters only read, so chunks of
    /// environments can be served by different threads): `actions` holds the standard-normal
    /// noise on entry and the actions on return. Row for row the numbers of
    /// [`GaussianPolicy::act`].
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn act_with(
        &self,
        ws: &mut PolicyWorkspace<F>,
        obs: ArrayView2<'_, F>,
        actions: ArrayViewMut2<'_, F>,
        logp: ArrayViewMut1<'_, F>,
    ) {
        self.check_obs(&obs, "act_with");
        act_rows(
            &self.core.layout,
            &self.params,
            &mut ws.mlp,
            obs,
            actions,
            logp,
        );
    }
}

/// The minibatch rows of a PPO loss: observations, actions, their log-probabilities when
/// collected, advantages.
#[derive(Clone, Copy, Debug)]
pub struct PpoBatch<'a, F> {
    /// `rows × obs_dim`.
    pub obs: ArrayView2<'a, F>,
    /// `rows × act_dim`.
    pub actions: ArrayView2<'a, F>,
    /// `rows`.
    pub old_logp: ArrayView1<'a, F>,
    /// `rows`.
    pub adv: ArrayView1<'a, F>,
}

/// Workspace of the policy's passes over a chunk of rows (see
/// [`GaussianPolicy::ppo_loss_and_grad_with`]).
#[derive(Clone, Debug, Default)]
pub struct PolicyWorkspace<F: Float> {
    mlp: MlpWorkspace<F>,
    dmean: Vec<F>,
    inv_std: Vec<F>,
}

/// Sums over rows of the PPO statistics of [`GaussianPolicy::ppo_loss_and_grad_with`]:
/// combine chunks with [`PpoSums::add`] (in a fixed order), then [`PpoSums::stats`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoSums {
    /// Rows.
    pub rows: usize,
    /// Σ min(rᵢAᵢ, clip(rᵢ)Aᵢ).
    pub surrogate: f64,
    /// Σ (rᵢ − 1) − ln rᵢ.
    pub approx_kl: f64,
    /// Rows with |rᵢ − 1| > ε.
    pub clipped: usize,
    /// Σ rᵢ.
    pub ratio: f64,
}

impl PpoSums {
    /// Adds another chunk's sums.
    pub fn add(&mut self, o: &PpoSums) {
        self.rows += o.rows;
        self.surrogate += o.surrogate;
        self.approx_kl += o.approx_kl;
        self.clipped += o.clipped;
        self.ratio += o.ratio;
    }

    /// The means of [`PpoStats`] (entropy and its coefficient from the caller; all zero but
    /// the entropy term for no rows).
    pub fn stats(&self, entropy: f64, ent_coef: f64) -> PpoStats {
        if self.rows == 0 {
            return PpoStats {
                loss: -ent_coef * entropy,
                entropy,
                ..PpoStats::default()
            };
        }
        let nf = self.rows as f64;
        let policy_loss = -self.surrogate / nf;
        PpoStats {
            loss: policy_loss - ent_coef * entropy,
            policy_loss,
            entropy,
            approx_kl: self.approx_kl / nf,
            clip_frac: self.clipped as f64 / nf,
            ratio_mean: self.ratio / nf,
        }
    }
}

/// Mean-network forward of `obs` and the actions / log-probs from the noise in `actions`.
fn act_rows<F: Float>(
    layout: &MlpLayout,
    params: &[F],
    ws: &mut MlpWorkspace<F>,
    obs: ArrayView2<'_, F>,
    mut actions: ArrayViewMut2<'_, F>,
    mut logp: ArrayViewMut1<'_, F>,
) {
    let (n, d) = (obs.nrows(), layout.spec().out_dim());
    assert_eq!(
        actions.dim(),
        (n, d),
        "GaussianPolicy::act: actions must be batch × act_dim"
    );
    assert_eq!(
        logp.len(),
        n,
        "GaussianPolicy::act: logp must have batch entries"
    );
    let nm = layout.n_params();
    let log_std = &params[nm..];
    let half = F::from_f64(0.5);
    let mut base = F::from_f64(-0.5 * LN_2PI * d as f64);
    for &s in log_std {
        base -= s;
    }
    let mean = layout.forward(ws, &params[..nm], obs);
    for ((mut a, m), lp) in actions
        .rows_mut()
        .into_iter()
        .zip(mean.rows())
        .zip(logp.iter_mut())
    {
        let mut acc = base;
        for j in 0..d {
            let z = a[j];
            acc -= half * z * z;
            a[j] = m[j] + log_std[j].exp() * z;
        }
        *lp = acc;
    }
}

/// The PPO data term on `batch` (see [`GaussianPolicy::ppo_loss_and_grad_with`]).
fn ppo_rows<F: Float>(
    layout: &MlpLayout,
    params: &[F],
    ws: &mut MlpWorkspace<F>,
    dmean: &mut Vec<F>,
    inv_std: &mut [F],
    grads: &mut [F],
    batch: PpoBatch<'_, F>,
    clip_eps: F,
    inv_n: F,
) -> PpoSums {
    let PpoBatch {
        obs,
        actions,
        old_logp,
        adv,
    } = batch;
    let (n, d) = (obs.nrows(), layout.spec().out_dim());
    assert_eq!(
        actions.dim(),
        (n, d),
        "ppo_loss_and_grad: actions must be batch × act_dim"
    );
    assert_eq!(
        old_logp.len(),
        n,
        "ppo_loss_and_grad: old_logp must have batch entries"
    );
    assert_eq!(
        adv.len(),
        n,
        "ppo_loss_and_grad: adv must have batch entries"
    );
    if n == 0 {
        return PpoSums::default();
    }
    ensure_len(dmean, n * d);
    let nm = layout.n_params();
    let log_std = &params[nm..];
    for (i, &s) in inv_std.iter_mut().zip(log_std) {
        *i = (-s).exp();
    }
    let (gm, gls) = grads.split_at_mut(nm);
    let half = F::from_f64(0.5);
    let mut base = F::from_f64(-0.5 * LN_2PI * d as f64);
    for &s in log_std {
        base -= s;
    }
    let (lo, hi) = (F::ONE - clip_eps, F::ONE + clip_eps);
    let mut sums = PpoSums {
        rows: n,
        ..PpoSums::default()
    };
    let mean = layout.forward(ws, &params[..nm], obs);
    let dm = &mut dmean[..n * d];
    for (i, (a, m)) in actions.rows().into_iter().zip(mean.rows()).enumerate() {
        let mut lp = base;
        for j in 0..d {
            let z = (a[j] - m[j]) * inv_std[j];
            lp -= half * z * z;
        }
        let log_ratio = lp - old_logp[i];
        let r = log_ratio.exp();
        let a_i = adv[i];
        let r_clip = r.max(lo).min(hi);
        let (s1, s2) = (r * a_i, r_clip * a_i);
        sums.surrogate += s1.min(s2).to_f64();
        let lr64 = log_ratio.to_f64();
        sums.approx_kl += lr64.exp_m1() - lr64;
        sums.ratio += r.to_f64();
        if (r - F::ONE).abs() > clip_eps {
            sums.clipped += 1;
        }
        let clipped_active = (a_i > F::ZERO && r > hi) || (a_i < F::ZERO && r < lo);
        // ∂L/∂ℓᵢ
        let g = if clipped_active {
            F::ZERO
        } else {
            -(s1 * inv_n)
        };
        for j in 0..d {
            let z = (a[j] - m[j]) * inv_std[j];
            dm[i * d + j] = g * z * inv_std[j];
            gls[j] += g * (z * z - F::ONE);
        }
    }
    layout.backward(ws, &params[..nm], gm, view2(dmean, n, d), false);
    sums
}

impl<F: Float> Trainable<F> for GaussianPolicy<F> {
    fn params_and_grads_mut(&mut self) -> (&mut [F], &mut [F]) {
        (&mut self.params, &mut self.grads)
    }
}
