//! Lane-wise arithmetic for the physics kernels.
//!
//! The kernels and the rotation helpers are written once over [`Real`]: `f64` for one drone,
//! or [`Lanes`] for several independent drones at once. A [`Lanes`] operation applies the
//! scalar operation to every lane, so each lane computes exactly what the `f64` code computes,
//! bit for bit (IEEE arithmetic is the same in SIMD registers); the gain is that the compiler
//! packs the lanes into SIMD instructions, and that the independent dependency chains of the
//! drones overlap in the processor.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Largest lane count of a kernel (sizes the per-lane integer scratch arrays).
pub(crate) const MAX_LANES: usize = 4;

/// A number or a fixed group of numbers, operated on lane by lane with `f64` semantics.
pub(crate) trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// Per-lane booleans.
    type Mask: Copy;
    /// Number of lanes.
    const LANES: usize;
    /// Every lane `x`.
    fn splat(x: f64) -> Self;
    /// Lane `i` is `f(i)`.
    fn from_fn(f: impl FnMut(usize) -> f64) -> Self;
    /// Lane `i`.
    fn get(self, i: usize) -> f64;
    /// Sets lane `i`.
    fn set(&mut self, i: usize, x: f64);
    /// `f64::sqrt` per lane.
    fn sqrt(self) -> Self;
    /// `f64::abs` per lane.
    fn abs(self) -> Self;
    /// `f64::max` per lane.
    fn max(self, o: Self) -> Self;
    /// `f64::clamp` per lane.
    fn clamp(self, lo: f64, hi: f64) -> Self;
    /// `f64::mul_add` per lane.
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// `(f64::sin, f64::cos)` per lane.
    fn sin_cos(self) -> (Self, Self);
    /// `self > o` per lane.
    fn gt(self, o: Self) -> Self::Mask;
    /// `self < o` per lane.
    fn lt(self, o: Self) -> Self::Mask;
    /// `self <= o` per lane.
    fn le(self, o: Self) -> Self::Mask;
    /// `if m { a } else { b }` per lane.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Mask lane `i`.
    fn mask_get(m: Self::Mask, i: usize) -> bool;
    /// True if any lane of the mask is set.
    fn mask_any(m: Self::Mask) -> bool;
    /// Lane-wise `a && b`.
    fn mask_and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// Lane-wise `!a`.
    fn mask_not(a: Self::Mask) -> Self::Mask;
}

impl Real for f64 {
    type Mask = bool;
    const LANES: usize = 1;
    #[inline(always)]
    fn splat(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn from_fn(mut f: impl FnMut(usize) -> f64) -> Self {
        f(0)
    }
    #[inline(always)]
    fn get(self, _: usize) -> f64 {
        self
    }
    #[inline(always)]
    fn set(&mut self, _: usize, x: f64) {
        *self = x;
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        f64::clamp(self, lo, hi)
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        (self.sin(), self.cos())
    }
    #[inline(always)]
    fn gt(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn lt(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn le(self, o: Self) -> bool {
        self <= o
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    fn mask_get(m: bool, _: usize) -> bool {
        m
    }
    #[inline(always)]
    fn mask_any(m: bool) -> bool {
        m
    }
    #[inline(always)]
    fn mask_and(a: bool, b: bool) -> bool {
        a & b
    }
    #[inline(always)]
    fn mask_not(a: bool) -> bool {
        !a
    }
}

/// `L` numbers operated on lane by lane (aligned so that SIMD loads need no fix-up).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(32))]
pub(crate) struct Lanes<const L: usize>(pub [f64; L]);

macro_rules! lanewise_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<const L: usize> $tr for Lanes<L> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                Lanes(std::array::from_fn(|i| self.0[i] $op o.0[i]))
            }
        }
    };
}
lanewise_op!(Add, add, +);
lanewise_op!(Sub, sub, -);
lanewise_op!(Mul, mul, *);
lanewise_op!(Div, div, /);

impl<const L: usize> Neg for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Lanes(self.0.map(|x| -x))
    }
}

impl<const L: usize> Real for Lanes<L> {
    type Mask = [bool; L];
    const LANES: usize = L;
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Lanes([x; L])
    }
    #[inline(always)]
    fn from_fn(f: impl FnMut(usize) -> f64) -> Self {
        Lanes(std::array::from_fn(f))
    }
    #[inline(always)]
    fn get(self, i: usize) -> f64 {
        self.0[i]
    }
    #[inline(always)]
    fn set(&mut self, i: usize, x: f64) {
        self.0[i] = x;
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Lanes(self.0.map(f64::abs))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Lanes(std::array::from_fn(|i| self.0[i].max(o.0[i])))
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        Lanes(self.0.map(|x| x.clamp(lo, hi)))
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        Lanes(std::array::from_fn(|i| self.0[i].mul_add(a.0[i], b.0[i])))
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let mut s = [0.0; L];
        let mut c = [0.0; L];
        for i in 0..L {
            let x = self.0[i];
            s[i] = x.sin();
            c[i] = x.cos();
        }
        (Lanes(s), Lanes(c))
    }
    #[inline(always)]
    fn gt(self, o: Self) -> [bool; L] {
        std::array::from_fn(|i| self.0[i] > o.0[i])
    }
    #[inline(always)]
    fn lt(self, o: Self) -> [bool; L] {
        std::array::from_fn(|i| self.0[i] < o.0[i])
    }
    #[inline(always)]
    fn le(self, o: Self) -> [bool; L] {
        std::array::from_fn(|i| self.0[i] <= o.0[i])
    }
    #[inline(always)]
    fn select(m: [bool; L], a: Self, b: Self) -> Self {
        Lanes(std::array::from_fn(|i| if m[i] { a.0[i] } else { b.0[i] }))
    }
    #[inline(always)]
    fn mask_get(m: [bool; L], i: usize) -> bool {
        m[i]
    }
    #[inline(always)]
    fn mask_any(m: [bool; L]) -> bool {
        m.iter().any(|&b| b)
    }
    #[inline(always)]
    fn mask_and(a: [bool; L], b: [bool; L]) -> [bool; L] {
        std::array::from_fn(|i| a[i] & b[i])
    }
    #[inline(always)]
    fn mask_not(a: [bool; L]) -> [bool; L] {
        a.map(|b| !b)
    }
}

/// `R::splat(x)` for literals.
#[inline(always)]
pub(crate) fn k<R: Real>(x: f64) -> R {
    R::splat(x)
}
