//! Running mean / variance observation normaliser (SB3's `RunningMeanStd` + `VecNormalize`).

use ndarray::{ArrayView2, ArrayViewMut2};
use serde::{Deserialize, Serialize};

use crate::{Float, NetsError};

/// Default clip of normalised observations (SB3's `clip_obs`).
pub const DEFAULT_CLIP: f64 = 5.0;
/// Default ε added to the variance before the square root (SB3's `VecNormalize` epsilon).
pub const DEFAULT_EPSILON: f64 = 1e-8;
/// Initial pseudo-count of a fresh normaliser (SB3's `RunningMeanStd(epsilon=1e-4)`), which
/// makes the first batch dominate the initial mean 0 / variance 1.
pub const INITIAL_COUNT: f64 = 1e-4;

/// Per-feature running mean and (population) variance of observations, merged batch by batch
/// with the parallel-variance formula (Chan et al.), and the normalisation
///
/// x_n = clip((x − mean) / √(var + ε), −clip, clip), ε = 1e-8, clip = 5 by default.
///
/// Statistics are kept in `f64` whatever the observation type. A fresh normaliser has
/// mean 0, var 1, count 1e-4 ([`INITIAL_COUNT`]), exactly like SB3. Serialises (via
/// [`RunningMeanStd::record`]) into the model file.
#[derive(Clone, Debug)]
pub struct RunningMeanStd {
    mean: Vec<f64>,
    var: Vec<f64>,
    count: f64,
    clip: f64,
    epsilon: f64,
    /// 1 / √(var + ε), kept in sync with `var`.
    inv_std: Vec<f64>,
    /// Batch-moment scratch (no allocation in `update`).
    scratch_mean: Vec<f64>,
    scratch_m2: Vec<f64>,
}

/// Plain serialisable form of a [`RunningMeanStd`] (the `normalizer` object of the model file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormalizerRecord {
    /// Per-feature mean.
    pub mean: Vec<f64>,
    /// Per-feature population variance.
    pub var: Vec<f64>,
    /// Number of samples merged (plus the initial 1e-4).
    pub count: f64,
    /// Clip of normalised values.
    pub clip: f64,
    /// ε added to the variance, 1e-8.
    pub epsilon: f64,
}

/// Equal statistics (mean, var, count, clip, ε); workspaces are ignored.
impl PartialEq for RunningMeanStd {
    fn eq(&self, other: &Self) -> bool {
        self.mean == other.mean
            && self.var == other.var
            && self.count == other.count
            && self.clip == other.clip
            && self.epsilon == other.epsilon
    }
}

impl RunningMeanStd {
    /// Fresh normaliser for `dim` features (mean 0, var 1, count 1e-4, clip 5, ε 1e-8).
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: INITIAL_COUNT,
            clip: DEFAULT_CLIP,
            epsilon: DEFAULT_EPSILON,
            inv_std: vec![1.0 / (1.0 + DEFAULT_EPSILON).sqrt(); dim],
            scratch_mean: vec![0.0; dim],
            scratch_m2: vec![0.0; dim],
        }
    }

    /// Same with another clip (must be positive; use `f64::INFINITY` for none).
    ///
    /// # Panics
    /// If `clip` is not positive.
    pub fn with_clip(mut self, clip: f64) -> Self {
        assert!(
            clip > 0.0,
            "RunningMeanStd: clip must be positive, got {clip}"
        );
        self.clip = clip;
        self
    }

    /// Normaliser from stored statistics; fails if lengths differ or a value is out of range
    /// (non-finite mean/var, negative var, negative or non-finite count, clip ≤ 0 or NaN,
    /// ε < 0 or non-finite).
    pub fn from_record(r: &NormalizerRecord) -> Result<Self, NetsError> {
        let bad = |m: String| Err(NetsError::State(format!("normalizer: {m}")));
        if r.mean.len() != r.var.len() {
            return bad(format!(
                "mean has {} entries, var has {}",
                r.mean.len(),
                r.var.len()
            ));
        }
        if let Some(i) = r.mean.iter().position(|m| !m.is_finite()) {
            return bad(format!("mean[{i}] = {} is not finite", r.mean[i]));
        }
        if let Some(i) = r.var.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return bad(format!(
                "var[{i}] = {} is not a finite non-negative number",
                r.var[i]
            ));
        }
        if !(r.count.is_finite() && r.count >= 0.0) {
            return bad(format!(
                "count {} is not a finite non-negative number",
                r.count
            ));
        }
        if r.clip.is_nan() || r.clip <= 0.0 {
            return bad(format!("clip {} is not positive", r.clip));
        }
        if !(r.epsilon.is_finite() && r.epsilon >= 0.0) {
            return bad(format!(
                "epsilon {} is not a finite non-negative number",
                r.epsilon
            ));
        }
        let dim = r.mean.len();
        let mut s = Self {
            mean: r.mean.clone(),
            var: r.var.clone(),
            count: r.count,
            clip: r.clip,
            epsilon: r.epsilon,
            inv_std: vec![0.0; dim],
            scratch_mean: vec![0.0; dim],
            scratch_m2: vec![0.0; dim],
        };
        s.refresh();
        if let Some(i) = s.inv_std.iter().position(|x| !x.is_finite()) {
            return bad(format!("var[{i}] + epsilon is zero"));
        }
        Ok(s)
    }

    /// The serialisable statistics.
    pub fn record(&self) -> NormalizerRecord {
        NormalizerRecord {
            mean: self.mean.clone(),
            var: self.var.clone(),
            count: self.count,
            clip: self.clip,
            epsilon: self.epsilon,
        }
    }

    fn refresh(&mut self) {
        for (s, &v) in self.inv_std.iter_mut().zip(&self.var) {
            *s = 1.0 / (v + self.epsilon).sqrt();
        }
    }

    /// Number of features.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Running mean.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Running population variance.
    pub fn var(&self) -> &[f64] {
        &self.var
    }

    /// Samples merged so far (starting from 1e-4).
    pub fn count(&self) -> f64 {
        self.count
    }

    /// Clip of normalised values.
    pub fn clip(&self) -> f64 {
        self.clip
    }

    /// ε added to the variance.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// Merges a batch (`rows × dim`) into the statistics: its mean and population variance
    /// (two passes, `f64`) combined with [`RunningMeanStd::update_from_moments`].
    /// Allocates nothing; an empty batch changes nothing.
    ///
    /// # Panics
    /// If the batch does not have `dim` columns.
    pub fn update<F: Float>(&mut self, batch: ArrayView2<'_, F>) {
        assert_eq!(
            batch.ncols(),
            self.dim(),
            "RunningMeanStd::update: batch has the wrong width"
        );
        let n = batch.nrows();
        if n == 0 {
            return;
        }
        let mut bm = core::mem::take(&mut self.scratch_mean);
        let mut bv = core::mem::take(&mut self.scratch_m2);
        bm.iter_mut().for_each(|x| *x = 0.0);
        bv.iter_mut().for_each(|x| *x = 0.0);
        for row in batch.rows() {
            for (m, &x) in bm.iter_mut().zip(row.iter()) {
                *m += x.to_f64();
            }
        }
        bm.iter_mut().for_each(|m| *m /= n as f64);
        for row in batch.rows() {
            for ((v, &x), &m) in bv.iter_mut().zip(row.iter()).zip(&bm) {
                let d = x.to_f64() - m;
                *v += d * d;
            }
        }
        bv.iter_mut().for_each(|v| *v /= n as f64);
        self.update_from_moments(&bm, &bv, n as f64);
        self.scratch_mean = bm;
        self.scratch_m2 = bv;
    }

    /// Merges a batch given by its moments (mean, population variance, count) — SB3's
    /// `update_from_moments`: with δ = batch_mean − mean and n = count + batch_count,
    /// mean += δ·batch_count/n, var = (var·count + batch_var·batch_count + δ²·count·batch_count/n)/n.
    ///
    /// # Panics
    /// If the lengths differ from `dim`.
    pub fn update_from_moments(&mut self, batch_mean: &[f64], batch_var: &[f64], batch_count: f64) {
        assert!(
            batch_mean.len() == self.dim() && batch_var.len() == self.dim(),
            "RunningMeanStd::update_from_moments: wrong length"
        );
        if batch_count <= 0.0 {
            return;
        }
        let tot = self.count + batch_count;
        for j in 0..self.dim() {
            let delta = batch_mean[j] - self.mean[j];
            let m2 = self.var[j] * self.count
                + batch_var[j] * batch_count
                + delta * delta * self.count * batch_count / tot;
            self.mean[j] += delta * batch_count / tot;
            self.var[j] = m2 / tot;
        }
        self.count = tot;
        self.refresh();
    }

    /// Merges another normaliser's statistics (e.g. from another worker) into this one.
    ///
    /// # Panics
    /// If the dimensions differ.
    pub fn merge(&mut self, other: &RunningMeanStd) {
        self.update_from_moments(&other.mean, &other.var, other.count);
    }

    /// Normalises a batch (`rows × dim`) in place: x ← clip((x − mean)/√(var + ε), ±clip).
    /// Allocates nothing.
    ///
    /// # Panics
    /// If the batch does not have `dim` columns.
    pub fn normalize<F: Float>(&self, mut batch: ArrayViewMut2<'_, F>) {
        assert_eq!(
            batch.ncols(),
            self.dim(),
            "RunningMeanStd::normalize: batch has the wrong width"
        );
        for mut row in batch.rows_mut() {
            for ((x, &m), &s) in row.iter_mut().zip(&self.mean).zip(&self.inv_std) {
                *x = F::from_f64(((x.to_f64() - m) * s).clamp(-self.clip, self.clip));
            }
        }
    }

    /// [`RunningMeanStd::normalize`] of one observation.
    ///
    /// # Panics
    /// If `obs.len() != dim`.
    pub fn normalize_row<F: Float>(&self, obs: &mut [F]) {
        assert_eq!(
            obs.len(),
            self.dim(),
            "RunningMeanStd::normalize_row: wrong length"
        );
        for ((x, &m), &s) in obs.iter_mut().zip(&self.mean).zip(&self.inv_std) {
            *x = F::from_f64(((x.to_f64() - m) * s).clamp(-self.clip, self.clip));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, Axis, Slice};

    #[test]
    fn batches_merge_like_one_big_batch() {
        let data = Array2::from_shape_fn((50, 3), |(i, j)| {
            ((i * 7 + j * 3) % 11) as f64 * (j as f64 + 0.5) - 2.0
        });
        let mut a = RunningMeanStd::new(3);
        a.update(data.slice_axis(Axis(0), Slice::from(..17)));
        a.update(data.slice_axis(Axis(0), Slice::from(17..40)));
        let mut b = RunningMeanStd::new(3);
        b.update(data.slice_axis(Axis(0), Slice::from(40..)));
        a.merge(&b);
        let n = 50.0;
        for j in 0..3 {
            let col = data.column(j);
            let mean = col.sum() / n;
            let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
            // The two 1e-4 pseudo-counts perturb the moments by ~1e-5 relative.
            assert!((a.mean()[j] - mean).abs() < 1e-4 * (1.0 + mean.abs()));
            assert!((a.var()[j] - var).abs() < 1e-4 * (1.0 + var));
        }
        assert!((a.count() - (50.0 + 2e-4)).abs() < 1e-12);
    }

    #[test]
    fn normalize_clips() {
        let mut r = RunningMeanStd::new(2);
        r.update_from_moments(&[1.0, -2.0], &[4.0, 0.25], 1e9);
        let mut x = Array2::from_shape_vec((2, 2), vec![3.0f32, -2.0, 100.0, -100.0]).unwrap();
        r.normalize(x.view_mut());
        assert!((x[[0, 0]] - 1.0).abs() < 1e-6);
        assert!(x[[0, 1]].abs() < 1e-6);
        assert_eq!(x[[1, 0]], 5.0);
        assert_eq!(x[[1, 1]], -5.0);
        let rec = r.record();
        assert_eq!(RunningMeanStd::from_record(&rec).unwrap(), r);
    }
}
