//! Value heads (MLP → 1) for the reward and cost critics.

use ndarray::{ArrayView1, ArrayView2, ArrayViewMut1, Axis};
use rand::RngCore;

use crate::mlp::{ensure_len, view2};
use crate::policy::{HIDDEN_GAIN, VALUE_HEAD_GAIN};
use crate::{Activation, Float, Mlp, MlpSpec, MlpWorkspace, NetsError, Trainable};

/// A state-value network V(x): an [`Mlp`] with one output (identity head), used for both the
/// reward critic and the cost critic.
///
/// Parameters and gradients are the wrapped MLP's flat vectors; gradients are accumulated.
#[derive(Clone, Debug)]
pub struct ValueNet<F: Float> {
    mlp: Mlp<F>,
    /// ∂L/∂v workspace.
    dv: Vec<F>,
}

impl<F: Float> ValueNet<F> {
    /// Orthogonally initialised value network `obs_dim → hidden… → 1` (gains √2 hidden, 1 head,
    /// biases 0), `hidden_act` on the hidden layers, identity output.
    pub fn new<R: RngCore + ?Sized>(
        obs_dim: usize,
        hidden: &[usize],
        hidden_act: Activation,
        rng: &mut R,
    ) -> Result<Self, NetsError> {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(obs_dim);
        sizes.extend_from_slice(hidden);
        sizes.push(1);
        let spec = MlpSpec::new(sizes, hidden_act, Activation::Identity);
        Self::from_mlp(Mlp::orthogonal(spec, HIDDEN_GAIN, VALUE_HEAD_GAIN, rng)?)
    }

    /// Wraps an existing MLP, which must have one output.
    pub fn from_mlp(mlp: Mlp<F>) -> Result<Self, NetsError> {
        if mlp.out_dim() != 1 {
            return Err(NetsError::Spec(format!(
                "a value network has one output, sizes {:?} end in {}",
                mlp.spec().sizes,
                mlp.out_dim()
            )));
        }
        Ok(Self {
            mlp,
            dv: Vec::new(),
        })
    }

    /// The same network in another float type (gradients zero).
    pub fn cast<G: Float>(&self) -> ValueNet<G> {
        ValueNet::from_mlp(self.mlp.cast()).expect("one output")
    }

    /// The wrapped MLP.
    pub fn mlp(&self) -> &Mlp<F> {
        &self.mlp
    }

    /// The wrapped MLP, mutable.
    pub fn mlp_mut(&mut self) -> &mut Mlp<F> {
        &mut self.mlp
    }

    /// Architecture.
    pub fn spec(&self) -> &MlpSpec {
        self.mlp.spec()
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.mlp.in_dim()
    }

    /// Parameter count.
    pub fn num_params(&self) -> usize {
        self.mlp.num_params()
    }

    /// Flat parameters ([`Mlp::params`] layout).
    pub fn params(&self) -> &[F] {
        self.mlp.params()
    }

    /// Flat parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [F] {
        self.mlp.params_mut()
    }

    /// Accumulated gradients.
    pub fn grads(&self) -> &[F] {
        self.mlp.grads()
    }

    /// Accumulated gradients, mutable.
    pub fn grads_mut(&mut self) -> &mut [F] {
        self.mlp.grads_mut()
    }

    /// Sets all gradients to zero.
    pub fn zero_grad(&mut self) {
        self.mlp.zero_grad();
    }

    /// Sizes the workspaces for batches of up to `max_batch` rows.
    pub fn reserve(&mut self, max_batch: usize) {
        self.mlp.reserve(max_batch);
        ensure_len(&mut self.dv, max_batch);
    }

    /// Rows the workspaces currently hold.
    pub fn capacity(&self) -> usize {
        self.mlp.capacity()
    }

    /// Values V(xᵢ) of a batch (`batch × obs_dim`), a workspace view of length `batch`.
    ///
    /// # Panics
    /// If `obs` does not have `obs_dim` columns.
    pub fn forward(&mut self, obs: ArrayView2<'_, F>) -> ArrayView1<'_, F> {
        self.mlp.forward(obs).index_axis_move(Axis(1), 0)
    }

    /// Writes V(xᵢ) into `out` (length `batch`).
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn predict_into(&mut self, obs: ArrayView2<'_, F>, mut out: ArrayViewMut1<'_, F>) {
        assert_eq!(
            out.len(),
            obs.nrows(),
            "ValueNet::predict_into: out must have batch entries"
        );
        out.assign(&self.forward(obs));
    }

    /// Value loss on a minibatch and its gradient, *added* to the gradient buffer:
    /// L = `coef` · mean((V(xᵢ) − targetᵢ)²) — plain MSE, no ½ (like SB3's `F.mse_loss`; pass
    /// e.g. `coef = vf_coef`), so ∂L/∂Vᵢ = 2 · `coef` · (Vᵢ − targetᵢ) / N. Returns the
    /// unscaled MSE (in `f64`). Allocates nothing after [`ValueNet::reserve`].
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn value_loss_and_grad(
        &mut self,
        obs: ArrayView2<'_, F>,
        targets: ArrayView1<'_, F>,
        coef: F,
    ) -> f64 {
        let n = obs.nrows();
        assert_eq!(
            targets.len(),
            n,
            "ValueNet::value_loss_and_grad: targets must have batch entries"
        );
        self.reserve(n);
        if n == 0 {
            return 0.0;
        }
        let scale = F::from_f64(2.0 / n as f64) * coef;
        let mut sse = 0.0f64;
        let v = self.mlp.forward(obs);
        for ((dv, &vi), &t) in self.dv[..n].iter_mut().zip(v.iter()).zip(targets.iter()) {
            let e = vi - t;
            sse += e.to_f64() * e.to_f64();
            *dv = scale * e;
        }
        self.mlp.backward(view2(&self.dv, n, 1));
        sse / n as f64
    }
}

impl<F: Float> ValueNet<F> {
    /// A fresh workspace for [`ValueNet::value_loss_and_grad_with`] and
    /// [`ValueNet::predict_with`].
    pub fn workspace(&self) -> ValueWorkspace<F> {
        ValueWorkspace {
            mlp: self.mlp.workspace(),
            dv: Vec::new(),
        }
    }

    /// [`ValueNet::predict_into`] with the caller's workspace (parameters only read, so
    /// chunks of a batch can run on different threads); row for row the same numbers.
    ///
    /// # Panics
    /// If the shapes do not agree.
    pub fn predict_with(
        &self,
        ws: &mut ValueWorkspace<F>,
        obs: ArrayView2<'_, F>,
        mut out: ArrayViewMut1<'_, F>,
    ) {
        assert_eq!(
            out.len(),
            obs.nrows(),
            "ValueNet::predict_with: out must have batch entries"
        );
        out.assign(
            &self
                .mlp
                .forward_with(&mut ws.mlp, obs)
                .index_axis(Axis(1), 0),
        );
    }

    /// [`ValueNet::value_loss_and_grad`] on a chunk of a minibatch of `n_total` rows, with the
    /// caller's workspace and gradient buffer (length [`ValueNet::num_params`]): adds the
    /// gradient of `coef` · Σ_chunk (V(xᵢ) − targetᵢ)² / `n_total` to `grads` and returns the
    /// chunk's sum of squared errors (in `f64`). Summing the chunks' gradients in a fixed
    /// order gives the minibatch gradient.
    ///
    /// # Panics
    /// If the shapes do not agree or `grads` has the wrong length.
    pub fn value_loss_and_grad_with(
        &self,
        ws: &mut ValueWorkspace<F>,
        grads: &mut [F],
        obs: ArrayView2<'_, F>,
        targets: ArrayView1<'_, F>,
        coef: F,
        n_total: usize,
    ) -> f64 {
        let n = obs.nrows();
        assert_eq!(
            targets.len(),
            n,
            "ValueNet::value_loss_and_grad_with: targets must have batch entries"
        );
        assert_eq!(
            grads.len(),
            self.num_params(),
            "ValueNet::value_loss_and_grad_with: gradient buffer has the wrong length"
        );
        if n == 0 {
            return 0.0;
        }
        ensure_len(&mut ws.dv, n);
        let scale = F::from_f64(2.0 / n_total.max(1) as f64) * coef;
        let mut sse = 0.0f64;
        let v = self.mlp.forward_with(&mut ws.mlp, obs);
        for ((dv, &vi), &t) in ws.dv[..n].iter_mut().zip(v.iter()).zip(targets.iter()) {
            let e = vi - t;
            sse += e.to_f64() * e.to_f64();
            *dv = scale * e;
        }
        self.mlp
            .backward_with(&mut ws.mlp, grads, view2(&ws.dv, n, 1));
        sse
    }
}

/// Workspace of a critic's passes over a chunk of rows (see
/// [`ValueNet::value_loss_and_grad_with`]).
#[derive(Clone, Debug, Default)]
pub struct ValueWorkspace<F: Float> {
    mlp: MlpWorkspace<F>,
    dv: Vec<F>,
}

impl<F: Float> Trainable<F> for ValueNet<F> {
    fn params_and_grads_mut(&mut self) -> (&mut [F], &mut [F]) {
        self.mlp.params_and_grads_mut()
    }
}
