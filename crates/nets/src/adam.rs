//! Adam optimiser on flat parameter slices, gradient-norm clipping and learning-rate decay.

use serde::{Deserialize, Serialize};

use crate::{kernels, Float, NetsError, Trainable};

/// Adam (Kingma & Ba) with bias correction, exactly PyTorch's `torch.optim.Adam` update
/// (no weight decay, no AMSGrad). With gradient g at step t (starting at 1):
///
/// m ← β₁m + (1 − β₁)g, v ← β₂v + (1 − β₂)g²,
/// θ ← θ − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε).
///
/// The moments are stored in the parameters' float type `F`; the scalar factors are computed
/// in `f64`. The state (m, v, t and the hyper-parameters) round-trips exactly through
/// [`AdamState`].
#[derive(Clone, Debug)]
pub struct Adam<F: Float> {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    t: u64,
    m: Vec<F>,
    v: Vec<F>,
}

/// Serialisable state of an [`Adam`] optimiser (store it in [`crate::ModelFile::extra`] to
/// resume training exactly). Moments are `f64` (exact for `f32` moments).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// Learning rate at the time of saving.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Steps taken.
    pub t: u64,
    /// First moments.
    pub m: Vec<f64>,
    /// Second moments.
    pub v: Vec<f64>,
}

impl<F: Float> Adam<F> {
    /// Adam for `num_params` parameters with β₁ = 0.9, β₂ = 0.999 and the given learning rate
    /// and ε (PyTorch's default ε is 1e-8, SB3's PPO uses 1e-5).
    pub fn new(num_params: usize, lr: f64, eps: f64) -> Self {
        Self::with_betas(num_params, lr, 0.9, 0.999, eps)
    }

    /// Adam with explicit β₁, β₂.
    pub fn with_betas(num_params: usize, lr: f64, beta1: f64, beta2: f64, eps: f64) -> Self {
        Self {
            lr,
            beta1,
            beta2,
            eps,
            t: 0,
            m: vec![F::ZERO; num_params],
            v: vec![F::ZERO; num_params],
        }
    }

    /// Current learning rate.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// Sets the learning rate (e.g. from [`linear_decay`] each update).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Steps taken so far (t).
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// Number of parameters it was built for.
    pub fn num_params(&self) -> usize {
        self.m.len()
    }

    /// First moments.
    pub fn m(&self) -> &[F] {
        &self.m
    }

    /// Second moments.
    pub fn v(&self) -> &[F] {
        &self.v
    }

    /// Forgets the moments and the step count.
    pub fn reset(&mut self) {
        self.t = 0;
        self.m.iter_mut().for_each(|x| *x = F::ZERO);
        self.v.iter_mut().for_each(|x| *x = F::ZERO);
    }

    /// One Adam step of `params` with `grads` (flat slices of the optimiser's length).
    /// Allocates nothing.
    ///
    /// # Panics
    /// If a length differs from [`Adam::num_params`].
    pub fn step(&mut self, params: &mut [F], grads: &[F]) {
        self.step_impl(params, Grads::Plain(grads));
    }

    fn step_impl(&mut self, params: &mut [F], grads: Grads<'_, F>) {
        let glen = match &grads {
            Grads::Plain(g) => g.len(),
            Grads::Scaled(g, _) => g.len(),
        };
        assert!(
            params.len() == self.m.len() && glen == self.m.len(),
            "Adam::step: {} parameters and {} gradients for an optimiser of {}",
            params.len(),
            glen,
            self.m.len()
        );
        self.t += 1;
        let t = self.t as f64;
        let bc1 = 1.0 - self.beta1.powf(t);
        let bc2 = 1.0 - self.beta2.powf(t);
        let step_size = F::from_f64(self.lr / bc1);
        let inv_sqrt_bc2 = F::from_f64(1.0 / bc2.sqrt());
        let (b1, b2) = (F::from_f64(self.beta1), F::from_f64(self.beta2));
        let (c1, c2) = (F::from_f64(1.0 - self.beta1), F::from_f64(1.0 - self.beta2));
        let eps = F::from_f64(self.eps);
        let (ms, vs) = (&mut self.m, &mut self.v);
        let k = AdamConsts {
            b1,
            b2,
            c1,
            c2,
            eps,
            step_size,
            inv_sqrt_bc2,
        };
        kernels::vectorized(|| match grads {
            Grads::Plain(grads) => {
                for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(ms).zip(vs) {
                    k.update(p, g, m, v);
                }
            }
            // The clipping's rescaling in the same pass (the same product g·s as a separate
            // pass would store, so the same bits).
            Grads::Scaled(grads, s) => {
                for (((p, g), m), v) in params.iter_mut().zip(grads).zip(ms).zip(vs) {
                    *g *= s;
                    k.update(p, *g, m, v);
                }
            }
        });
    }

    /// [`Adam::step`] on a model's own parameters and gradients.
    pub fn step_model<M: Trainable<F> + ?Sized>(&mut self, model: &mut M) {
        let (p, g) = model.params_and_grads_mut();
        self.step(p, g);
    }

    /// Optional global gradient-norm clipping followed by a step: with `Some(max_norm)` the
    /// model's gradients are rescaled by [`clip_grad_norm`] first. Returns the pre-clip
    /// gradient norm (computed in either case). If that norm is not finite the step is
    /// skipped (parameters, moments and t unchanged), so one bad minibatch cannot poison
    /// the weights; check the returned value.
    pub fn step_model_clipped<M: Trainable<F> + ?Sized>(
        &mut self,
        model: &mut M,
        max_norm: Option<f64>,
    ) -> f64 {
        let (p, g) = model.params_and_grads_mut();
        let norm = grad_norm(g);
        if norm.is_finite() {
            match max_norm {
                Some(max) if norm > max => {
                    self.step_impl(p, Grads::Scaled(g, clip_factor(max, norm)));
                }
                _ => self.step_impl(p, Grads::Plain(g)),
            }
        }
        norm
    }

    /// Snapshot of the state (allocates; for saving).
    pub fn state(&self) -> AdamState {
        AdamState {
            lr: self.lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            t: self.t,
            m: self.m.iter().map(|x| x.to_f64()).collect(),
            v: self.v.iter().map(|x| x.to_f64()).collect(),
        }
    }

    /// Optimiser restored from a snapshot. Fails (never panics) if m and v differ in length,
    /// a value is non-finite (or overflows `F`), v is negative, or the hyper-parameters are
    /// out of range (β ∉ [0, 1), ε ≤ 0).
    pub fn from_state(state: &AdamState) -> Result<Self, NetsError> {
        let bad = |msg: String| Err(NetsError::State(format!("Adam: {msg}")));
        if state.m.len() != state.v.len() {
            return bad(format!(
                "m has {} entries, v has {}",
                state.m.len(),
                state.v.len()
            ));
        }
        if !(state.lr.is_finite() && state.eps.is_finite() && state.eps > 0.0) {
            return bad(format!("lr {} / eps {} not usable", state.lr, state.eps));
        }
        // 2^53 steps is far beyond any run; larger counts can only come from a damaged file
        // (and would overflow the step counter).
        if state.t > (1u64 << 53) {
            return bad(format!("step count {} is not plausible", state.t));
        }
        if !((0.0..1.0).contains(&state.beta1) && (0.0..1.0).contains(&state.beta2)) {
            return bad(format!(
                "betas ({}, {}) outside [0, 1)",
                state.beta1, state.beta2
            ));
        }
        let conv = |xs: &[f64], name: &str| -> Result<Vec<F>, NetsError> {
            xs.iter()
                .enumerate()
                .map(|(i, &x)| {
                    let y = F::from_f64(x);
                    if y.is_finite() && !(name == "v" && x < 0.0) {
                        Ok(y)
                    } else {
                        Err(NetsError::State(format!(
                            "Adam: {name}[{i}] = {x} is not a valid {} moment",
                            F::NAME
                        )))
                    }
                })
                .collect()
        };
        Ok(Self {
            lr: state.lr,
            beta1: state.beta1,
            beta2: state.beta2,
            eps: state.eps,
            t: state.t,
            m: conv(&state.m, "m")?,
            v: conv(&state.v, "v")?,
        })
    }
}

/// The factors of one Adam step.
struct AdamConsts<F> {
    b1: F,
    b2: F,
    c1: F,
    c2: F,
    eps: F,
    step_size: F,
    inv_sqrt_bc2: F,
}

impl<F: Float> AdamConsts<F> {
    /// One parameter's update (inlined into the vectorised loops of [`Adam::step`]).
    #[inline(always)]
    fn update(&self, p: &mut F, g: F, m: &mut F, v: &mut F) {
        *m = self.b1 * *m + self.c1 * g;
        *v = self.b2 * *v + self.c2 * g * g;
        let denom = v.sqrt() * self.inv_sqrt_bc2 + self.eps;
        *p -= self.step_size * *m / denom;
    }
}

/// The gradients of one step, possibly with the clipping factor still to apply.
enum Grads<'a, F> {
    Plain(&'a [F]),
    /// Multiplied by the factor (in place) as the step reads them.
    Scaled(&'a mut [F], F),
}

/// PyTorch's clipping factor `max_norm / (norm + 1e-6)`.
fn clip_factor<F: Float>(max_norm: f64, norm: f64) -> F {
    F::from_f64(max_norm / (norm + 1e-6))
}

/// Global L2 norm of the gradients (squares accumulated in `f64`, eight lanes in a fixed order).
pub fn grad_norm<F: Float>(grads: &[F]) -> f64 {
    kernels::vectorized(|| kernels::sum_sq_f64(grads)).sqrt()
}

/// Rescales `grads` so that their global L2 norm is at most `max_norm` (PyTorch's
/// `clip_grad_norm_`: factor `max_norm / (norm + 1e-6)` when `norm > max_norm`) and returns
/// the pre-clip norm. A non-finite norm leaves the gradients untouched (check the return
/// value to skip such an update).
pub fn clip_grad_norm<F: Float>(grads: &mut [F], max_norm: f64) -> f64 {
    clip_grad_norm_joint(&mut [grads], max_norm)
}

/// [`clip_grad_norm`] over several gradient buffers together (one global norm, e.g. policy
/// and critic sharing a `max_grad_norm`). Returns the pre-clip norm.
pub fn clip_grad_norm_joint<F: Float>(parts: &mut [&mut [F]], max_norm: f64) -> f64 {
    let norm = parts
        .iter()
        .map(|p| grad_norm(p).powi(2))
        .sum::<f64>()
        .sqrt();
    if norm.is_finite() && norm > max_norm {
        let s = clip_factor(max_norm, norm);
        for p in parts.iter_mut() {
            p.iter_mut().for_each(|g| *g *= s);
        }
    }
    norm
}

/// Linear schedule from `initial` (at `progress = 0`) to `final_value` (at `progress = 1`);
/// `progress` (fraction of training done, e.g. `update / n_updates`) is clamped to [0, 1].
///
/// ```
/// assert_eq!(cppo_nets::linear_decay(3e-4, 0.0, 0.5), 1.5e-4);
/// ```
pub fn linear_decay(initial: f64, final_value: f64, progress: f64) -> f64 {
    let p = if progress.is_nan() {
        0.0
    } else {
        progress.clamp(0.0, 1.0)
    };
    initial * (1.0 - p) + final_value * p
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Flat(Vec<f32>, Vec<f32>);

    impl Trainable<f32> for Flat {
        fn params_and_grads_mut(&mut self) -> (&mut [f32], &mut [f32]) {
            (&mut self.0, &mut self.1)
        }
    }

    /// The fused clip-and-step gives the bits of clipping first and stepping after.
    #[test]
    fn clipped_step_is_clip_then_step() {
        let params: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
        for scale in [0.01f32, 3.0] {
            let grads: Vec<f32> = (0..37).map(|i| scale * (i as f32 * 1.3).cos()).collect();
            let mut fused = Flat(params.clone(), grads.clone());
            let mut apart = Flat(params.clone(), grads.clone());
            let (mut a, mut b) = (Adam::new(37, 1e-3, 1e-5), Adam::new(37, 1e-3, 1e-5));
            for _ in 0..3 {
                fused.1.copy_from_slice(&grads);
                apart.1.copy_from_slice(&grads);
                let n1 = a.step_model_clipped(&mut fused, Some(0.5));
                let n2 = clip_grad_norm(&mut apart.1, 0.5);
                b.step(&mut apart.0, &apart.1);
                assert_eq!(n1.to_bits(), n2.to_bits());
                assert_eq!(fused.1, apart.1, "gradients as left by the step");
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fused.0), bits(&apart.0), "scale {scale}");
            }
        }
    }
}
