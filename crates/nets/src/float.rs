//! The scalar trait the networks are generic over, and the fast `f32` tanh.

use core::fmt::{Debug, Display};
use core::ops::{AddAssign, DivAssign, MulAssign, Neg, SubAssign};

use ndarray::LinalgScalar;

/// Floating-point scalar the networks are generic over: implemented for `f32` (training and
/// inference) and `f64` (finite-difference gradient checks).
///
/// Besides ndarray's [`LinalgScalar`] (which routes `general_mat_mul` to matrixmultiply's
/// `sgemm` / `dgemm`) it provides the few elementary functions the layers need. The one
/// difference between the two implementations is [`Float::tanh`]: `f32` uses the fast rational
/// approximation [`tanh_f32`], `f64` the accurate library `tanh`, so gradient checks in `f64`
/// see the exact derivative `1 − tanh²`.
pub trait Float:
    LinalgScalar
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + PartialOrd
    + Default
    + Debug
    + Display
    + Send
    + Sync
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// `"f32"` or `"f64"`, for messages.
    const NAME: &'static str;
    /// Conversion from `f64` (rounding to nearest for `f32`; overflows to ±∞).
    fn from_f64(x: f64) -> Self;
    /// Exact widening (or identity) conversion to `f64`.
    fn to_f64(self) -> f64;
    /// Hyperbolic tangent used by [`crate::Activation::Tanh`]: fast approximation for `f32`
    /// (relative error < 1e-6), library function for `f64`.
    fn tanh(self) -> Self;
    /// e^x.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// `true` unless NaN or ±∞.
    fn is_finite(self) -> bool;
    /// Larger of the two (NaN-ignoring like `f32::max`).
    fn max(self, other: Self) -> Self;
    /// Smaller of the two (NaN-ignoring like `f32::min`).
    fn min(self, other: Self) -> Self;
    /// Runs a layer's matrix product with the SIMD kernels of [`crate::gemm`] if there are
    /// some for this type and CPU (`f32` with AVX2 + FMA); `false` (nothing written) if not,
    /// and the caller uses `matrixmultiply`.
    #[inline]
    fn simd_gemm(g: crate::gemm::Gemm<'_, Self>) -> bool {
        let _ = g;
        false
    }
    /// `wt` (`n × k`) = transpose of `w` (`k × n`, row-major); [`crate::gemm::transpose`]
    /// for `f32`.
    #[inline]
    fn transpose(w: &[Self], k: usize, n: usize, wt: &mut [Self]) {
        crate::kernels::transpose_into(w, k, n, wt);
    }
}

impl Float for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const NAME: &'static str = "f32";
    #[inline]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline]
    fn tanh(self) -> Self {
        tanh_f32(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f32::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f32::ln(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[inline]
    fn max(self, other: Self) -> Self {
        f32::max(self, other)
    }
    #[inline]
    fn min(self, other: Self) -> Self {
        f32::min(self, other)
    }
    #[inline]
    fn simd_gemm(g: crate::gemm::Gemm<'_, Self>) -> bool {
        crate::gemm::sgemm(g)
    }
    #[inline]
    fn transpose(w: &[Self], k: usize, n: usize, wt: &mut [Self]) {
        crate::gemm::transpose(w, k, n, wt);
    }
}

impl Float for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const NAME: &'static str = "f64";
    #[inline]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
    #[inline]
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
}

/// Fast `f32` hyperbolic tangent: maximum relative error about 4e-7 over all of `f32`
/// (library `tanhf`: ~2e-7), roughly 10× faster than `f32::tanh` and branch-free, so loops
/// over activation buffers vectorise.
///
/// Odd rational minimax approximation p(x)/q(x) of degrees 13/6 (the coefficients of Eigen's
/// `generic_fast_tanh_float`), evaluated after clamping |x| to 7.905311 (beyond which
/// tanh(x) rounds to ±(1 − 2.7e-7) or ±1 in `f32`); for |x| < 4e-4 it returns x itself
/// (tanh x = x(1 − x²/3 + …) is then x to `f32` precision), which also keeps subnormal inputs
/// exact. NaN propagates.
///
/// ```
/// let y = cppo_nets::tanh_f32(0.5);
/// assert!((y - 0.5f32.tanh()).abs() <= 1e-6 * 0.5f32.tanh());
/// ```
#[inline]
pub fn tanh_f32(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_5e-4;
    const A5: f32 = 1.485_722_35e-5;
    const A7: f32 = 5.122_297_3e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_4e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_7e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let c = x.clamp(-CLAMP, CLAMP);
    let x2 = c * c;
    let p = c * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    let r = p / q;
    if x.abs() < 4e-4 {
        x
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_f32_edge_values() {
        assert_eq!(tanh_f32(0.0), 0.0);
        assert!(tanh_f32(-0.0).is_sign_negative());
        assert!((tanh_f32(100.0) - 1.0).abs() < 1e-6);
        assert!((tanh_f32(-100.0) + 1.0).abs() < 1e-6);
        assert!((tanh_f32(f32::INFINITY) - 1.0).abs() < 1e-6);
        assert!(tanh_f32(f32::NAN).is_nan());
        assert_eq!(tanh_f32(1e-30), 1e-30);
        assert!(tanh_f32(9.0) <= 1.0);
    }
}
