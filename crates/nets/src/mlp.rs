//! Dense layers and multilayer perceptrons with batched forward / backward passes.

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView1, ArrayView2, ArrayViewMut1, ArrayViewMut2};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::{init, Float, NetsError};

/// Element-wise activation of a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// y = z (output heads). JSON name `"identity"`.
    Identity,
    /// y = tanh z ([`Float::tanh`]: the fast approximation in `f32`). JSON name `"tanh"`.
    Tanh,
    /// y = max(z, 0). JSON name `"relu"`.
    Relu,
}

impl Activation {
    /// Applies the activation in place.
    #[inline]
    pub fn apply<F: Float>(self, z: &mut [F]) {
        match self {
            Activation::Identity => {}
            Activation::Tanh => z.iter_mut().for_each(|v| *v = v.tanh()),
            Activation::Relu => z.iter_mut().for_each(|v| *v = v.max(F::ZERO)),
        }
    }

    /// Multiplies `grad` (∂L/∂y) in place by the derivative dy/dz, expressed through the
    /// layer's *outputs* `y`: 1 (identity), 1 − y² (tanh), 1 if y > 0 else 0 (relu, so 0 at the kink).
    ///
    /// # Panics
    /// If the lengths differ.
    #[inline]
    pub fn backprop<F: Float>(self, y: &[F], grad: &mut [F]) {
        assert_eq!(y.len(), grad.len(), "Activation::backprop: length mismatch");
        match self {
            Activation::Identity => {}
            Activation::Tanh => grad
                .iter_mut()
                .zip(y)
                .for_each(|(g, &y)| *g *= F::ONE - y * y),
            Activation::Relu => grad.iter_mut().zip(y).for_each(|(g, &y)| {
                if y <= F::ZERO {
                    *g = F::ZERO
                }
            }),
        }
    }

    /// The JSON / display name: `"identity"`, `"tanh"` or `"relu"`.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Identity => "identity",
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }
}

/// Architecture of an [`Mlp`]: layer widths from input to output, the activation of every
/// hidden layer and that of the output layer.
///
/// `sizes = [30, 64, 64, 4]` is three dense layers 30→64→64→4; layers 0 and 1 use
/// `hidden_act`, the last uses `out_act`. A single dense layer is `sizes = [in, out]` (it uses
/// `out_act` only).
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MlpSpec {
    /// Widths: input, hidden…, output. At least two entries, all positive.
    pub sizes: Vec<usize>,
    /// Activation after every layer but the last.
    pub hidden_act: Activation,
    /// Activation after the last layer (usually [`Activation::Identity`]).
    pub out_act: Activation,
}

impl MlpSpec {
    /// Shorthand constructor.
    pub fn new(sizes: Vec<usize>, hidden_act: Activation, out_act: Activation) -> Self {
        Self {
            sizes,
            hidden_act,
            out_act,
        }
    }

    /// Checks that there are at least two sizes, all positive, and that the parameter count
    /// fits in memory addressing.
    pub fn validate(&self) -> Result<(), NetsError> {
        if self.sizes.len() < 2 {
            return Err(NetsError::Spec(format!(
                "sizes {:?}: need at least an input and an output width",
                self.sizes
            )));
        }
        if let Some(i) = self.sizes.iter().position(|&s| s == 0) {
            return Err(NetsError::Spec(format!(
                "sizes {:?}: width {i} is zero",
                self.sizes
            )));
        }
        let mut total: usize = 0;
        for w in self.sizes.windows(2) {
            let layer = w[0]
                .checked_mul(w[1])
                .and_then(|p| p.checked_add(w[1]))
                .and_then(|p| total.checked_add(p));
            match layer {
                Some(t) if t <= isize::MAX as usize / 16 => total = t,
                _ => {
                    return Err(NetsError::Spec(format!(
                        "sizes {:?}: too many parameters",
                        self.sizes
                    )))
                }
            }
        }
        Ok(())
    }

    /// Number of dense layers, `sizes.len() − 1`.
    pub fn num_layers(&self) -> usize {
        self.sizes.len().saturating_sub(1)
    }

    /// Input width `sizes[0]`.
    pub fn in_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width, the last size.
    pub fn out_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Activation of layer `l` (hidden or output).
    pub fn activation(&self, l: usize) -> Activation {
        if l + 1 == self.num_layers() {
            self.out_act
        } else {
            self.hidden_act
        }
    }

    /// Total number of parameters Σ (in·out + out).
    pub fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Offset in the flat parameter vector of layer `l`'s weight matrix (its bias follows
    /// at `weight_offset(l) + in·out`).
    pub fn weight_offset(&self, l: usize) -> usize {
        self.sizes
            .windows(2)
            .take(l)
            .map(|w| w[0] * w[1] + w[1])
            .sum()
    }
}

/// Views `buf[..n·w]` as an `n × w` row-major matrix.
#[inline]
pub(crate) fn view2<F>(buf: &[F], n: usize, w: usize) -> ArrayView2<'_, F> {
    ArrayView2::from_shape((n, w), &buf[..n * w]).expect("buffer holds n·w elements")
}

/// Mutable `n × w` row-major view of `buf[..n·w]`.
#[inline]
pub(crate) fn view2_mut<F>(buf: &mut [F], n: usize, w: usize) -> ArrayViewMut2<'_, F> {
    ArrayViewMut2::from_shape((n, w), &mut buf[..n * w]).expect("buffer holds n·w elements")
}

/// Grows `v` to at least `len` elements (zero-filled); no-op if already long enough.
#[inline]
pub(crate) fn ensure_len<F: Float>(v: &mut Vec<F>, len: usize) {
    if v.len() < len {
        v.resize(len, F::ZERO);
    }
}

/// Layout and workspaces of an MLP, independent of where its parameters live: the forward and
/// backward passes take the flat parameter (and gradient) slices as arguments. [`Mlp`] and the
/// policy (whose flat vector also holds the log-std) wrap it.
#[derive(Clone, Debug)]
pub(crate) struct MlpCore<F: Float> {
    spec: MlpSpec,
    /// Offset of each layer's weight block in the flat parameter vector.
    w_off: Vec<usize>,
    n_params: usize,
    /// Rows the workspaces can hold.
    cap: usize,
    /// Rows in the last forward pass.
    batch: usize,
    /// acts[0]: copy of the input; acts[l+1]: output (post-activation) of layer l.
    acts: Vec<Vec<F>>,
    /// deltas[l]: ∂L/∂z of layer l (pre-activation).
    deltas: Vec<Vec<F>>,
    /// ∂L/∂x.
    grad_in: Vec<F>,
}

impl<F: Float> MlpCore<F> {
    pub(crate) fn new(spec: MlpSpec) -> Result<Self, NetsError> {
        spec.validate()?;
        let nl = spec.num_layers();
        let w_off = (0..nl).map(|l| spec.weight_offset(l)).collect();
        Ok(Self {
            n_params: spec.num_params(),
            w_off,
            cap: 0,
            batch: 0,
            acts: vec![Vec::new(); nl + 1],
            deltas: vec![Vec::new(); nl],
            grad_in: Vec::new(),
            spec,
        })
    }

    #[inline]
    pub(crate) fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    #[inline]
    pub(crate) fn n_params(&self) -> usize {
        self.n_params
    }

    #[inline]
    pub(crate) fn capacity(&self) -> usize {
        self.cap
    }

    #[inline]
    pub(crate) fn batch(&self) -> usize {
        self.batch
    }

    /// Sizes the workspaces for `n` rows (never shrinks).
    pub(crate) fn reserve(&mut self, n: usize) {
        if n <= self.cap {
            return;
        }
        let s = &self.spec.sizes;
        for (l, a) in self.acts.iter_mut().enumerate() {
            ensure_len(a, n * s[l]);
        }
        for (l, d) in self.deltas.iter_mut().enumerate() {
            ensure_len(d, n * s[l + 1]);
        }
        ensure_len(&mut self.grad_in, n * s[0]);
        self.cap = n;
    }

    pub(crate) fn weight<'a>(&self, params: &'a [F], l: usize) -> ArrayView2<'a, F> {
        let (din, dout) = (self.spec.sizes[l], self.spec.sizes[l + 1]);
        view2(&params[self.w_off[l]..], din, dout)
    }

    pub(crate) fn bias<'a>(&self, params: &'a [F], l: usize) -> ArrayView1<'a, F> {
        let (din, dout) = (self.spec.sizes[l], self.spec.sizes[l + 1]);
        let b = self.w_off[l] + din * dout;
        ArrayView1::from(&params[b..b + dout])
    }

    /// Output of the last forward pass (`batch × out`).
    pub(crate) fn output(&self) -> ArrayView2<'_, F> {
        let nl = self.spec.num_layers();
        view2(&self.acts[nl], self.batch, self.spec.sizes[nl])
    }

    /// Batched forward pass; caches the activations for [`MlpCore::backward`].
    pub(crate) fn forward(&mut self, params: &[F], x: ArrayView2<'_, F>) -> ArrayView2<'_, F> {
        let n = x.nrows();
        let sizes = &self.spec.sizes;
        assert_eq!(
            x.ncols(),
            sizes[0],
            "Mlp::forward: input has {} columns, the network takes {}",
            x.ncols(),
            sizes[0]
        );
        assert!(
            params.len() >= self.n_params,
            "Mlp::forward: parameter slice too short"
        );
        self.reserve(n);
        self.batch = n;
        let sizes = &self.spec.sizes;
        view2_mut(&mut self.acts[0], n, sizes[0]).assign(&x);
        if n > 0 {
            for l in 0..sizes.len() - 1 {
                let (din, dout) = (sizes[l], sizes[l + 1]);
                let wo = self.w_off[l];
                let w = view2(&params[wo..], din, dout);
                let b = &params[wo + din * dout..wo + din * dout + dout];
                let (lo, hi) = self.acts.split_at_mut(l + 1);
                let out = &mut hi[0][..n * dout];
                for row in out.chunks_exact_mut(dout) {
                    row.copy_from_slice(b);
                }
                general_mat_mul(
                    F::ONE,
                    &view2(&lo[l], n, din),
                    &w,
                    F::ONE,
                    &mut view2_mut(out, n, dout),
                );
                let act = if l + 2 == sizes.len() {
                    self.spec.out_act
                } else {
                    self.spec.hidden_act
                };
                act.apply(out);
            }
        }
        self.output()
    }

    /// Batched backward pass of the last forward: accumulates ∂L/∂θ into `grads` given
    /// `grad_out` = ∂L/∂y (`batch × out`); with `input_grad` also computes ∂L/∂x, returned.
    pub(crate) fn backward(
        &mut self,
        params: &[F],
        grads: &mut [F],
        grad_out: ArrayView2<'_, F>,
        input_grad: bool,
    ) -> Option<ArrayView2<'_, F>> {
        let n = self.batch;
        let nl = self.spec.num_layers();
        let sizes = &self.spec.sizes;
        assert_eq!(
            grad_out.dim(),
            (n, sizes[nl]),
            "Mlp::backward: output gradient shape differs from the last forward's output"
        );
        assert!(
            params.len() >= self.n_params && grads.len() >= self.n_params,
            "Mlp::backward: parameter or gradient slice too short"
        );
        if n == 0 {
            return input_grad.then(|| view2(&self.grad_in, 0, sizes[0]));
        }
        let dout = sizes[nl];
        view2_mut(&mut self.deltas[nl - 1], n, dout).assign(&grad_out);
        self.spec.out_act.backprop(
            &self.acts[nl][..n * dout],
            &mut self.deltas[nl - 1][..n * dout],
        );
        for l in (0..nl).rev() {
            let (din, dout) = (sizes[l], sizes[l + 1]);
            let wo = self.w_off[l];
            let (dlo, dhi) = self.deltas.split_at_mut(l);
            let dz_buf = &dhi[0][..n * dout];
            let dz = view2(dz_buf, n, dout);
            let (gw, gb) = grads[wo..wo + din * dout + dout].split_at_mut(din * dout);
            // ∂L/∂W += xᵀ δ
            general_mat_mul(
                F::ONE,
                &view2(&self.acts[l], n, din).t(),
                &dz,
                F::ONE,
                &mut view2_mut(gw, din, dout),
            );
            // ∂L/∂b += Σ_rows δ
            for row in dz_buf.chunks_exact(dout) {
                for (g, &d) in gb.iter_mut().zip(row) {
                    *g += d;
                }
            }
            let w = view2(&params[wo..], din, dout);
            if l > 0 {
                // ∂L/∂y_{l-1} = δ Wᵀ, then through layer l-1's activation.
                let prev = &mut dlo[l - 1][..n * din];
                general_mat_mul(F::ONE, &dz, &w.t(), F::ZERO, &mut view2_mut(prev, n, din));
                self.spec
                    .hidden_act
                    .backprop(&self.acts[l][..n * din], prev);
            } else if input_grad {
                general_mat_mul(
                    F::ONE,
                    &dz,
                    &w.t(),
                    F::ZERO,
                    &mut view2_mut(&mut self.grad_in, n, din),
                );
            }
        }
        input_grad.then(|| view2(&self.grad_in, n, sizes[0]))
    }
}

/// Writes an orthogonal initialisation into the flat parameter slice of `spec`: each weight
/// block from [`init::orthogonal`] (layers in order, `hidden_gain` for all but the last layer,
/// `out_gain` for the last), biases zero.
pub(crate) fn init_orthogonal<F: Float, R: RngCore + ?Sized>(
    spec: &MlpSpec,
    params: &mut [F],
    hidden_gain: f64,
    out_gain: f64,
    rng: &mut R,
) {
    let nl = spec.num_layers();
    let mut off = 0;
    for l in 0..nl {
        let (din, dout) = (spec.sizes[l], spec.sizes[l + 1]);
        let gain = if l + 1 == nl { out_gain } else { hidden_gain };
        let w = init::orthogonal(din, dout, gain, rng);
        for (p, &v) in params[off..off + din * dout].iter_mut().zip(w.iter()) {
            *p = F::from_f64(v);
        }
        off += din * dout;
        params[off..off + dout]
            .iter_mut()
            .for_each(|b| *b = F::ZERO);
        off += dout;
    }
}

/// Something with a flat parameter vector and a gradient buffer of the same length, which
/// [`crate::Adam`] and [`crate::clip_grad_norm`] operate on.
pub trait Trainable<F: Float> {
    /// The flat parameters and the accumulated gradients (same length, same layout).
    fn params_and_grads_mut(&mut self) -> (&mut [F], &mut [F]);
}

/// A multilayer perceptron: dense layers y = act(x W + b) applied to a batch (rows × features).
///
/// All parameters live in one contiguous vector ([`Mlp::params`]), layer after layer, each layer
/// its weight W (`in × out`, row-major: entry (i, j) at `i·out + j`) followed by its bias
/// (`out`). The gradient buffer ([`Mlp::grads`]) has the same layout; [`Mlp::backward`]
/// *accumulates* into it, [`Mlp::zero_grad`] clears it.
///
/// The forward pass caches every layer's output in workspaces sized for the largest batch seen
/// (or [`Mlp::reserve`]d); afterwards forward and backward passes allocate nothing in this
/// crate (matrix products use `ndarray::linalg::general_mat_mul` into preallocated views;
/// matrixmultiply takes a small packing buffer from the allocator per product).
#[derive(Clone, Debug)]
pub struct Mlp<F: Float> {
    core: MlpCore<F>,
    params: Vec<F>,
    grads: Vec<F>,
}

impl<F: Float> Mlp<F> {
    /// All parameters zero.
    pub fn zeros(spec: MlpSpec) -> Result<Self, NetsError> {
        let core = MlpCore::new(spec)?;
        let n = core.n_params();
        Ok(Self {
            core,
            params: vec![F::ZERO; n],
            grads: vec![F::ZERO; n],
        })
    }

    /// Orthogonal initialisation ([`crate::orthogonal`]) with `hidden_gain` for the hidden
    /// layers and `out_gain` for the last, biases zero, drawn from `rng` layer by layer.
    pub fn orthogonal<R: RngCore + ?Sized>(
        spec: MlpSpec,
        hidden_gain: f64,
        out_gain: f64,
        rng: &mut R,
    ) -> Result<Self, NetsError> {
        let mut mlp = Self::zeros(spec)?;
        init_orthogonal(&mlp.core.spec, &mut mlp.params, hidden_gain, out_gain, rng);
        Ok(mlp)
    }

    /// Network with the given flat parameters (layout of [`Mlp::params`]).
    pub fn from_params(spec: MlpSpec, params: Vec<F>) -> Result<Self, NetsError> {
        let mut mlp = Self::zeros(spec)?;
        if params.len() != mlp.params.len() {
            return Err(NetsError::Model(format!(
                "{} parameters given, sizes {:?} need {}",
                params.len(),
                mlp.spec().sizes,
                mlp.params.len()
            )));
        }
        mlp.params = params;
        Ok(mlp)
    }

    /// The same network in another float type (parameters converted, gradients zero).
    pub fn cast<G: Float>(&self) -> Mlp<G> {
        let params = self
            .params
            .iter()
            .map(|p| G::from_f64(p.to_f64()))
            .collect();
        Mlp::from_params(self.spec().clone(), params).expect("same spec")
    }

    /// The architecture.
    pub fn spec(&self) -> &MlpSpec {
        self.core.spec()
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.spec().in_dim()
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.spec().out_dim()
    }

    /// Number of parameters (length of [`Mlp::params`]).
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Flat parameters (layout in the type docs).
    pub fn params(&self) -> &[F] {
        &self.params
    }

    /// Flat parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [F] {
        &mut self.params
    }

    /// Accumulated gradients (same layout as the parameters).
    pub fn grads(&self) -> &[F] {
        &self.grads
    }

    /// Accumulated gradients, mutable (e.g. for clipping).
    pub fn grads_mut(&mut self) -> &mut [F] {
        &mut self.grads
    }

    /// Sets all gradients to zero.
    pub fn zero_grad(&mut self) {
        self.grads.iter_mut().for_each(|g| *g = F::ZERO);
    }

    /// Weight matrix of layer `l` (`in × out`).
    pub fn weight(&self, l: usize) -> ArrayView2<'_, F> {
        self.core.weight(&self.params, l)
    }

    /// Bias of layer `l` (`out`).
    pub fn bias(&self, l: usize) -> ArrayView1<'_, F> {
        self.core.bias(&self.params, l)
    }

    /// Weight matrix of layer `l`, mutable.
    pub fn weight_mut(&mut self, l: usize) -> ArrayViewMut2<'_, F> {
        let (din, dout) = (self.spec().sizes[l], self.spec().sizes[l + 1]);
        let o = self.spec().weight_offset(l);
        view2_mut(&mut self.params[o..], din, dout)
    }

    /// Bias of layer `l`, mutable.
    pub fn bias_mut(&mut self, l: usize) -> ArrayViewMut1<'_, F> {
        let (din, dout) = (self.spec().sizes[l], self.spec().sizes[l + 1]);
        let o = self.spec().weight_offset(l) + din * dout;
        ArrayViewMut1::from(&mut self.params[o..o + dout])
    }

    /// Sizes the workspaces for batches of up to `max_batch` rows, so that no later pass
    /// allocates. (Without it the first pass at each new largest batch size allocates.)
    pub fn reserve(&mut self, max_batch: usize) {
        self.core.reserve(max_batch);
    }

    /// Rows the workspaces currently hold.
    pub fn capacity(&self) -> usize {
        self.core.capacity()
    }

    /// Batched forward pass of `x` (`batch × in`); returns the outputs (`batch × out`), a view
    /// into the workspace valid until the next pass. Caches activations for
    /// [`Mlp::backward`].
    ///
    /// # Panics
    /// If `x` does not have `in_dim` columns.
    pub fn forward(&mut self, x: ArrayView2<'_, F>) -> ArrayView2<'_, F> {
        self.core.forward(&self.params, x)
    }

    /// Outputs of the last forward pass.
    pub fn output(&self) -> ArrayView2<'_, F> {
        self.core.output()
    }

    /// Backward pass of the last forward: given ∂L/∂y (`batch × out`) *adds* ∂L/∂θ to the
    /// gradient buffer.
    ///
    /// # Panics
    /// If `grad_out` does not have the shape of the last output.
    pub fn backward(&mut self, grad_out: ArrayView2<'_, F>) {
        self.core
            .backward(&self.params, &mut self.grads, grad_out, false);
    }

    /// Like [`Mlp::backward`], and also returns ∂L/∂x (`batch × in`, a workspace view).
    ///
    /// # Panics
    /// If `grad_out` does not have the shape of the last output.
    pub fn backward_input(&mut self, grad_out: ArrayView2<'_, F>) -> ArrayView2<'_, F> {
        self.core
            .backward(&self.params, &mut self.grads, grad_out, true)
            .expect("input gradient requested")
    }
}

impl<F: Float> Trainable<F> for Mlp<F> {
    fn params_and_grads_mut(&mut self) -> (&mut [F], &mut [F]) {
        (&mut self.params, &mut self.grads)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    #[test]
    fn spec_validation() {
        assert!(
            MlpSpec::new(vec![3], Activation::Tanh, Activation::Identity)
                .validate()
                .is_err()
        );
        assert!(
            MlpSpec::new(vec![3, 0, 2], Activation::Tanh, Activation::Identity)
                .validate()
                .is_err()
        );
        assert!(
            MlpSpec::new(vec![usize::MAX, 2], Activation::Tanh, Activation::Identity)
                .validate()
                .is_err()
        );
        let s = MlpSpec::new(vec![30, 64, 64, 4], Activation::Tanh, Activation::Identity);
        s.validate().unwrap();
        assert_eq!(s.num_params(), 30 * 64 + 64 + 64 * 64 + 64 + 64 * 4 + 4);
        assert_eq!(s.weight_offset(1), 30 * 64 + 64);
    }

    #[test]
    fn forward_matches_naive_loops() {
        let spec = MlpSpec::new(vec![3, 5, 2], Activation::Relu, Activation::Tanh);
        let params: Vec<f64> = (0..spec.num_params())
            .map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.1)
            .collect();
        let mut mlp = Mlp::from_params(spec, params).unwrap();
        let x = Array2::from_shape_fn((4, 3), |(i, j)| (i as f64) - 0.7 * j as f64);
        let y = mlp.forward(x.view()).to_owned();
        for r in 0..4 {
            let h: Vec<f64> = (0..5)
                .map(|j| {
                    (mlp.bias(0)[j]
                        + (0..3)
                            .map(|i| x[[r, i]] * mlp.weight(0)[[i, j]])
                            .sum::<f64>())
                    .max(0.0)
                })
                .collect();
            for k in 0..2 {
                let z = mlp.bias(1)[k] + (0..5).map(|j| h[j] * mlp.weight(1)[[j, k]]).sum::<f64>();
                assert!((y[[r, k]] - z.tanh()).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn workspaces_do_not_grow_after_reserve() {
        let spec = MlpSpec::new(vec![4, 8, 2], Activation::Tanh, Activation::Identity);
        let mut mlp = Mlp::<f32>::zeros(spec).unwrap();
        mlp.reserve(16);
        let ptr = mlp.core.acts[1].as_ptr();
        for n in [16, 3, 0, 9] {
            let x = Array2::<f32>::ones((n, 4));
            mlp.forward(x.view());
            mlp.backward(Array2::<f32>::ones((n, 2)).view());
        }
        assert_eq!(mlp.capacity(), 16);
        assert_eq!(ptr, mlp.core.acts[1].as_ptr());
    }
}
