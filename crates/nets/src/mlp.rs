//! Dense layers and multilayer perceptrons with batched forward / backward passes.

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView1, ArrayView2, ArrayViewMut1, ArrayViewMut2};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::gemm::{Gemm, Post, Start};
use crate::{init, kernels, Float, NetsError};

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

    /// Floating-point operations of the matrix products of one row's forward pass:
    /// 2 Σ in·out (bias, activation and loss are not counted).
    pub fn forward_flop_per_row(&self) -> usize {
        self.sizes.windows(2).map(|w| 2 * w[0] * w[1]).sum()
    }

    /// Matrix-product operations of one row's forward and backward pass as training does
    /// them: the forward, the weight gradients (2 Σ in·out again) and the input gradients of
    /// every layer but the first (no gradient with respect to the observations). For
    /// 30 → 64 → 64 → 4: 12 544 + 12 544 + 8 704 = 33 792.
    pub fn train_flop_per_row(&self) -> usize {
        let input_grads: usize = self.sizes.windows(2).skip(1).map(|w| 2 * w[0] * w[1]).sum();
        2 * self.forward_flop_per_row() + input_grads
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

/// Workspace of an MLP's batched forward and backward passes: every layer's outputs of the last
/// forward (which the backward pass needs), the backward pass's deltas and scratch for the
/// narrow kernels. Each network owns one; data-parallel training gives every chunk of rows
/// its own ([`Mlp::forward_with`], [`Mlp::backward_with`]), so that chunks can run on
/// different threads against the same, shared, parameters.
#[derive(Clone, Debug, Default)]
pub struct MlpWorkspace<F: Float> {
    /// Rows the buffers can hold.
    cap: usize,
    /// Rows in the last forward pass.
    batch: usize,
    /// acts[0]: copy of the input; acts[l+1]: output (post-activation) of layer l.
    pub(crate) acts: Vec<Vec<F>>,
    /// deltas[l]: ∂L/∂z of layer l (pre-activation).
    deltas: Vec<Vec<F>>,
    /// ∂L/∂x.
    grad_in: Vec<F>,
    /// Transposed weights / weight gradients of a layer.
    scratch: Vec<F>,
}

impl<F: Float> MlpWorkspace<F> {
    /// Rows the buffers currently hold.
    pub fn capacity(&self) -> usize {
        self.cap
    }
}

/// Layout of an MLP, independent of where its parameters and workspaces live: the forward and
/// backward passes take the flat parameter (and gradient) slices and a workspace as arguments.
#[derive(Clone, Debug)]
pub(crate) struct MlpLayout {
    spec: MlpSpec,
    /// Offset of each layer's weight block in the flat parameter vector.
    w_off: Vec<usize>,
    n_params: usize,
}

impl MlpLayout {
    #[inline]
    pub(crate) fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    #[inline]
    pub(crate) fn n_params(&self) -> usize {
        self.n_params
    }

    pub(crate) fn new(spec: MlpSpec) -> Result<Self, NetsError> {
        spec.validate()?;
        let nl = spec.num_layers();
        let w_off = (0..nl).map(|l| spec.weight_offset(l)).collect();
        Ok(Self {
            n_params: spec.num_params(),
            w_off,
            spec,
        })
    }

    /// An empty workspace for this layout (grows on first use or with [`Self::reserve`]).
    pub(crate) fn workspace<F: Float>(&self) -> MlpWorkspace<F> {
        let nl = self.spec.num_layers();
        let scratch = self
            .spec
            .sizes
            .windows(2)
            .map(|w| w[0] * w[1])
            .max()
            .unwrap_or(0);
        MlpWorkspace {
            cap: 0,
            batch: 0,
            acts: vec![Vec::new(); nl + 1],
            deltas: vec![Vec::new(); nl],
            grad_in: Vec::new(),
            scratch: vec![F::ZERO; scratch],
        }
    }

    /// Sizes `ws` for `n` rows (never shrinks).
    pub(crate) fn reserve<F: Float>(&self, ws: &mut MlpWorkspace<F>, n: usize) {
        if n <= ws.cap {
            return;
        }
        let s = &self.spec.sizes;
        for (l, a) in ws.acts.iter_mut().enumerate() {
            ensure_len(a, n * s[l]);
        }
        for (l, d) in ws.deltas.iter_mut().enumerate() {
            ensure_len(d, n * s[l + 1]);
        }
        ensure_len(&mut ws.grad_in, n * s[0]);
        ws.cap = n;
    }

    /// Output of the last forward pass in `ws` (`batch × out`).
    pub(crate) fn output<'w, F: Float>(&self, ws: &'w MlpWorkspace<F>) -> ArrayView2<'w, F> {
        let nl = self.spec.num_layers();
        view2(&ws.acts[nl], ws.batch, self.spec.sizes[nl])
    }

    /// Batched forward pass; caches the activations in `ws` for [`MlpLayout::backward`].
    pub(crate) fn forward<'w, F: Float>(
        &self,
        ws: &'w mut MlpWorkspace<F>,
        params: &[F],
        x: ArrayView2<'_, F>,
    ) -> ArrayView2<'w, F> {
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
        self.reserve(ws, n);
        ws.batch = n;
        view2_mut(&mut ws.acts[0], n, sizes[0]).assign(&x);
        if n > 0 {
            for l in 0..sizes.len() - 1 {
                let (din, dout) = (sizes[l], sizes[l + 1]);
                let wo = self.w_off[l];
                let w = &params[wo..wo + din * dout];
                let b = &params[wo + din * dout..wo + din * dout + dout];
                let (lo, hi) = ws.acts.split_at_mut(l + 1);
                let input = &lo[l][..n * din];
                let out = &mut hi[0][..n * dout];
                let act = self.spec.activation(l);
                if dout <= kernels::NARROW {
                    let wt = &mut ws.scratch[..din * dout];
                    kernels::vectorized(|| {
                        kernels::transpose_into(w, din, dout, wt);
                        for row in out.chunks_exact_mut(dout) {
                            row.copy_from_slice(b);
                        }
                        kernels::narrow_forward(input, wt, out, n, din, dout);
                        act.apply(out);
                    });
                } else if !F::simd_gemm(Gemm {
                    m: n,
                    k: din,
                    n: dout,
                    a: input,
                    a_trans: false,
                    b: w,
                    c: &mut *out,
                    start: Start::Bias(b),
                    post: Post::Activate(act),
                }) {
                    for row in out.chunks_exact_mut(dout) {
                        row.copy_from_slice(b);
                    }
                    general_mat_mul(
                        F::ONE,
                        &view2(input, n, din),
                        &view2(w, din, dout),
                        F::ONE,
                        &mut view2_mut(out, n, dout),
                    );
                    kernels::vectorized(|| act.apply(out));
                }
            }
        }
        self.output(ws)
    }

    /// Batched backward pass of the last forward in `ws`: accumulates ∂L/∂θ into `grads`
    /// given `grad_out` = ∂L/∂y (`batch × out`); with `input_grad` also computes ∂L/∂x,
    /// returned.
    pub(crate) fn backward<'w, F: Float>(
        &self,
        ws: &'w mut MlpWorkspace<F>,
        params: &[F],
        grads: &mut [F],
        grad_out: ArrayView2<'_, F>,
        input_grad: bool,
    ) -> Option<ArrayView2<'w, F>> {
        let n = ws.batch;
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
            return input_grad.then(|| view2(&ws.grad_in, 0, sizes[0]));
        }
        let dout = sizes[nl];
        view2_mut(&mut ws.deltas[nl - 1], n, dout).assign(&grad_out);
        let out_act = self.spec.out_act;
        {
            let (y, d) = (&ws.acts[nl][..n * dout], &mut ws.deltas[nl - 1][..n * dout]);
            kernels::vectorized(|| out_act.backprop(y, d));
        }
        for l in (0..nl).rev() {
            let (din, dout) = (sizes[l], sizes[l + 1]);
            let wo = self.w_off[l];
            let (dlo, dhi) = ws.deltas.split_at_mut(l);
            let dz_buf = &dhi[0][..n * dout];
            let x = &ws.acts[l][..n * din];
            let (gw, gb) = grads[wo..wo + din * dout + dout].split_at_mut(din * dout);
            let w = &params[wo..wo + din * dout];
            let hidden_act = self.spec.hidden_act;
            let narrow = dout <= kernels::NARROW;
            let scratch = &mut ws.scratch;
            kernels::vectorized(|| {
                // ∂L/∂b += Σ_rows δ
                for row in dz_buf.chunks_exact(dout) {
                    for (g, &d) in gb.iter_mut().zip(row) {
                        *g += d;
                    }
                }
                if narrow {
                    // ∂L/∂W += xᵀ δ
                    kernels::narrow_weight_grad(x, dz_buf, gw, scratch, n, din, dout);
                }
            });
            if !narrow
                && !F::simd_gemm(Gemm {
                    m: din,
                    k: n,
                    n: dout,
                    a: x,
                    a_trans: true,
                    b: dz_buf,
                    c: &mut *gw,
                    start: Start::Accumulate,
                    post: Post::None,
                })
            {
                general_mat_mul(
                    F::ONE,
                    &view2(x, n, din).t(),
                    &view2(dz_buf, n, dout),
                    F::ONE,
                    &mut view2_mut(gw, din, dout),
                );
            }
            let target = if l > 0 {
                Some(&mut dlo[l - 1][..n * din])
            } else if input_grad {
                Some(&mut ws.grad_in[..n * din])
            } else {
                None
            };
            if let Some(prev) = target {
                // ∂L/∂y_{l-1} = δ Wᵀ, then (hidden layers) through layer l-1's activation.
                if narrow {
                    let wt = &mut scratch[..din * dout];
                    kernels::vectorized(|| {
                        kernels::transpose_into(w, din, dout, wt);
                        kernels::narrow_input_grad(dz_buf, wt, prev, n, din, dout);
                    });
                } else {
                    // δ Wᵀ with Wᵀ copied once (B of the kernels is row-major), the activation's
                    // derivative applied to each tile before it is stored.
                    let wt = &mut scratch[..din * dout];
                    F::transpose(w, din, dout, wt);
                    let y = &ws.acts[l][..n * din];
                    let post = if l > 0 {
                        Post::Backprop(hidden_act, y)
                    } else {
                        Post::None
                    };
                    if F::simd_gemm(Gemm {
                        m: n,
                        k: dout,
                        n: din,
                        a: dz_buf,
                        a_trans: false,
                        b: wt,
                        c: &mut *prev,
                        start: Start::Zero,
                        post,
                    }) {
                        continue;
                    }
                    general_mat_mul(
                        F::ONE,
                        &view2(dz_buf, n, dout),
                        &view2(w, din, dout).t(),
                        F::ZERO,
                        &mut view2_mut(prev, n, din),
                    );
                }
                if l > 0 {
                    let y = &ws.acts[l][..n * din];
                    kernels::vectorized(|| hidden_act.backprop(y, prev));
                }
            }
        }
        input_grad.then(|| view2(&ws.grad_in, n, sizes[0]))
    }
}

/// A layout with its own workspace: what [`Mlp`] and the policy (whose flat vector also holds
/// the log-std) wrap.
#[derive(Clone, Debug)]
pub(crate) struct MlpCore<F: Float> {
    pub(crate) layout: MlpLayout,
    pub(crate) ws: MlpWorkspace<F>,
}

impl<F: Float> MlpCore<F> {
    pub(crate) fn new(spec: MlpSpec) -> Result<Self, NetsError> {
        let layout = MlpLayout::new(spec)?;
        Ok(Self {
            ws: layout.workspace(),
            layout,
        })
    }

    #[inline]
    pub(crate) fn spec(&self) -> &MlpSpec {
        &self.layout.spec
    }

    #[inline]
    pub(crate) fn n_params(&self) -> usize {
        self.layout.n_params
    }

    #[inline]
    pub(crate) fn capacity(&self) -> usize {
        self.ws.cap
    }

    #[inline]
    pub(crate) fn batch(&self) -> usize {
        self.ws.batch
    }

    /// Sizes the workspaces for `n` rows (never shrinks).
    pub(crate) fn reserve(&mut self, n: usize) {
        self.layout.reserve(&mut self.ws, n);
    }

    pub(crate) fn weight<'a>(&self, params: &'a [F], l: usize) -> ArrayView2<'a, F> {
        let (din, dout) = (self.spec().sizes[l], self.spec().sizes[l + 1]);
        view2(&params[self.layout.w_off[l]..], din, dout)
    }

    pub(crate) fn bias<'a>(&self, params: &'a [F], l: usize) -> ArrayView1<'a, F> {
        let (din, dout) = (self.spec().sizes[l], self.spec().sizes[l + 1]);
        let b = self.layout.w_off[l] + din * dout;
        ArrayView1::from(&params[b..b + dout])
    }

    /// Output of the last forward pass (`batch × out`).
    pub(crate) fn output(&self) -> ArrayView2<'_, F> {
        self.layout.output(&self.ws)
    }

    /// Batched forward pass into the own workspace.
    pub(crate) fn forward(&mut self, params: &[F], x: ArrayView2<'_, F>) -> ArrayView2<'_, F> {
        self.layout.forward(&mut self.ws, params, x)
    }

    /// Batched backward pass of the last [`MlpCore::forward`].
    pub(crate) fn backward(
        &mut self,
        params: &[F],
        grads: &mut [F],
        grad_out: ArrayView2<'_, F>,
        input_grad: bool,
    ) -> Option<ArrayView2<'_, F>> {
        self.layout
            .backward(&mut self.ws, params, grads, grad_out, input_grad)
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
        init_orthogonal(mlp.core.spec(), &mut mlp.params, hidden_gain, out_gain, rng);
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

    /// A fresh workspace for [`Mlp::forward_with`] / [`Mlp::backward_with`].
    pub fn workspace(&self) -> MlpWorkspace<F> {
        self.core.layout.workspace()
    }

    /// Sizes `ws` for batches of up to `max_batch` rows.
    pub fn reserve_workspace(&self, ws: &mut MlpWorkspace<F>, max_batch: usize) {
        self.core.layout.reserve(ws, max_batch);
    }

    /// [`Mlp::forward`] with the activations cached in `ws` instead of the network's own
    /// workspace: the parameters are only read, so several workspaces (chunks of a batch) can
    /// run on different threads at once. Same numbers as [`Mlp::forward`], row for row.
    ///
    /// # Panics
    /// If `x` does not have `in_dim` columns.
    pub fn forward_with<'w>(
        &self,
        ws: &'w mut MlpWorkspace<F>,
        x: ArrayView2<'_, F>,
    ) -> ArrayView2<'w, F> {
        self.core.layout.forward(ws, &self.params, x)
    }

    /// Backward pass of the last [`Mlp::forward_with`] on `ws`: *adds* ∂L/∂θ to `grads` (a
    /// buffer of [`Mlp::num_params`] entries, e.g. one per chunk of rows).
    ///
    /// # Panics
    /// If `grad_out` does not have the shape of the last output or `grads` is too short.
    pub fn backward_with(
        &self,
        ws: &mut MlpWorkspace<F>,
        grads: &mut [F],
        grad_out: ArrayView2<'_, F>,
    ) {
        self.core
            .layout
            .backward(ws, &self.params, grads, grad_out, false);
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
        assert_eq!(s.train_flop_per_row(), 33_792);
        let critic = MlpSpec::new(vec![30, 64, 64, 1], Activation::Tanh, Activation::Identity);
        assert_eq!(critic.train_flop_per_row(), 32_640);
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
        let ptr = mlp.core.ws.acts[1].as_ptr();
        for n in [16, 3, 0, 9] {
            let x = Array2::<f32>::ones((n, 4));
            mlp.forward(x.view());
            mlp.backward(Array2::<f32>::ones((n, 2)).view());
        }
        assert_eq!(mlp.capacity(), 16);
        assert_eq!(ptr, mlp.core.ws.acts[1].as_ptr());
    }
}
