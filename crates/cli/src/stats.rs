//! Aggregation over seeds, the way rliable and the safe-RL literature report it.
//!
//! - [`iqm`]: interquartile mean (scipy `trim_mean(x, 0.25)` semantics).
//! - [`stratified_bootstrap_ci`]: percentile bootstrap confidence interval, resampling runs
//!   (seeds) with replacement *within* each task, with a seeded [`ChaCha8Rng`] (deterministic).
//! - [`wilson`]: Wilson score interval for rates (goal reach, violation, crash).
//! - [`relative_change`]: signed relative change, `(to − from) / |from|`.
//! - [`markdown_table`] and [`summary_csv`]: render a summary of [`Estimate`]s.
//! - [`Percent`]: a fraction shown as a percentage, the one percent format of the reports.
//!
//! Conventions: an empty input gives `NaN`; a `NaN` in the input propagates to the result (it is
//! never silently dropped), so a broken run shows up in the table instead of vanishing. The one
//! exception is [`mean_of_finite`], for learning curves whose `NaN` means "no episode ended".

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// z for a two-sided 95 % normal interval, as the literature rounds it.
pub const Z_95: f64 = 1.96;

/// Default number of bootstrap resamples (rliable uses 2000 for its quick estimates).
pub const DEFAULT_BOOTSTRAP_REPS: usize = 2000;

/// A point estimate with an interval and the number of values behind it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    /// The statistic on the original data.
    pub point: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
    /// How many values (runs × tasks, or trials for a rate) the estimate is based on.
    pub n: usize,
}

impl Estimate {
    /// An estimate without an interval (`lo == hi == point`).
    pub fn exact(point: f64, n: usize) -> Self {
        Self {
            point,
            lo: point,
            hi: point,
            n,
        }
    }

    /// Whether `lo ≤ point ≤ hi` (false if any of them is `NaN`).
    pub fn contains_point(&self) -> bool {
        self.lo <= self.point && self.point <= self.hi
    }
}

/// Arithmetic mean; `NaN` for an empty slice.
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().sum::<f64>() / values.len() as f64
}

/// Mean of the finite values; `NaN` if there are none. For curve metrics, where `NaN` marks
/// an epoch in which no episode finished (not a broken run), so it is skipped rather than
/// propagated.
pub fn mean_of_finite(values: impl IntoIterator<Item = f64>) -> f64 {
    let finite: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    mean(&finite)
}

/// Sample standard deviation (divisor `n − 1`, numpy `ddof=1`); `NaN` for fewer than 2 values.
pub fn std(values: &[f64]) -> f64 {
    let n = values.len();
    if n < 2 {
        return f64::NAN;
    }
    let m = mean(values);
    let ss: f64 = values.iter().map(|v| (v - m) * (v - m)).sum();
    (ss / (n - 1) as f64).sqrt()
}

/// Sorted copy, or `None` if the slice is empty or contains a `NaN`.
fn sorted(values: &[f64]) -> Option<Vec<f64>> {
    if values.is_empty() || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Some(v)
}

/// Quantile of already sorted, non-empty, NaN-free data (linear interpolation, see [`quantile`]).
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    if !(0.0..=1.0).contains(&q) {
        return f64::NAN;
    }
    let h = (v.len() - 1) as f64 * q;
    let i = h.floor() as usize;
    let frac = h - i as f64;
    if i + 1 < v.len() {
        v[i] + frac * (v[i + 1] - v[i])
    } else {
        v[i]
    }
}

/// The `q`-quantile (`0 ≤ q ≤ 1`) with linear interpolation between order statistics
/// (numpy's default, Hyndman–Fan type 7): position `(n − 1)·q` in the sorted data.
/// `NaN` for an empty slice, a `NaN` value or `q` outside `[0, 1]`.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    match sorted(values) {
        Some(v) => quantile_sorted(&v, q),
        None => f64::NAN,
    }
}

/// Median (the 0.5 [`quantile`]).
pub fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// Trimmed mean with scipy's `trim_mean(x, proportion)` semantics: sort, cut
/// `floor(proportion · n)` values from *each* end, average the rest.
///
/// `proportion` must be in `[0, 0.5)`; otherwise (or for an empty slice or a `NaN` value) the
/// result is `NaN`.
pub fn trim_mean(values: &[f64], proportion: f64) -> f64 {
    if !(0.0..0.5).contains(&proportion) {
        return f64::NAN;
    }
    let Some(v) = sorted(values) else {
        return f64::NAN;
    };
    let cut = (proportion * v.len() as f64).floor() as usize;
    mean(&v[cut..v.len() - cut])
}

/// Interquartile mean as rliable defines it: `scipy.stats.trim_mean(x, 0.25)`.
///
/// `floor(n / 4)` values are cut from each end, so for `n < 4` nothing is cut and the IQM is the
/// plain mean; for `n = 5` one value is cut from each end (mean of the middle 3); for `n = 10`, two
/// (mean of the middle 6). Empty input or a `NaN` value gives `NaN`.
pub fn iqm(values: &[f64]) -> f64 {
    trim_mean(values, 0.25)
}

/// IQM over all runs of all tasks pooled together (rliable's aggregate IQM over the
/// runs × tasks score matrix). Use it as the `stat` of [`stratified_bootstrap_ci`].
pub fn pooled_iqm<T: AsRef<[f64]>>(tasks: &[T]) -> f64 {
    iqm(&flatten(tasks))
}

/// Mean over all runs of all tasks pooled together. Use it as the `stat` of
/// [`stratified_bootstrap_ci`].
pub fn pooled_mean<T: AsRef<[f64]>>(tasks: &[T]) -> f64 {
    mean(&flatten(tasks))
}

fn flatten<T: AsRef<[f64]>>(tasks: &[T]) -> Vec<f64> {
    tasks
        .iter()
        .flat_map(|t| t.as_ref().iter().copied())
        .collect()
}

/// Settings of [`stratified_bootstrap_ci`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BootstrapConfig {
    /// Number of resamples (default [`DEFAULT_BOOTSTRAP_REPS`]).
    pub reps: usize,
    /// Seed of the [`ChaCha8Rng`] that draws the resamples.
    pub seed: u64,
    /// Confidence level in `(0, 1)` (default 0.95).
    pub level: f64,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        Self {
            reps: DEFAULT_BOOTSTRAP_REPS,
            seed: 0,
            level: 0.95,
        }
    }
}

/// Stratified percentile bootstrap confidence interval.
///
/// `tasks[t]` holds the per-run (per-seed) values of task `t`. Each resample draws, independently
/// for every task, as many runs as that task has, uniformly with replacement from that task's runs
/// (the stratification: tasks are never mixed), and evaluates `stat` on the resampled tasks. With a
/// single task this is the ordinary bootstrap over seeds.
///
/// Returns `point = stat(tasks)` and the `(1 − level)/2` and `(1 + level)/2` quantiles
/// ([`quantile`], linear interpolation) of the resampled statistics as `lo` and `hi`; `n` is the
/// total number of values. Resamples whose statistic is not finite are left out. The draws come
/// from `ChaCha8Rng::seed_from_u64(config.seed)`, so the interval is a deterministic function of
/// the data and the seed. `lo`/`hi` are `NaN` if there is no data, `reps == 0`, `level` is outside
/// `(0, 1)` or no resample gave a finite statistic.
///
/// ```
/// use cppo_cli::stats::{iqm, pooled_iqm, stratified_bootstrap_ci, BootstrapConfig};
/// let seeds = vec![vec![0.91, 0.95, 0.97, 0.93, 0.99]];
/// let ci = stratified_bootstrap_ci(&seeds, pooled_iqm, &BootstrapConfig::default());
/// assert_eq!(ci.point, iqm(&seeds[0]));
/// assert!(ci.lo <= ci.point && ci.point <= ci.hi);
/// ```
pub fn stratified_bootstrap_ci<T, F>(tasks: &[T], stat: F, config: &BootstrapConfig) -> Estimate
where
    T: AsRef<[f64]>,
    F: Fn(&[Vec<f64>]) -> f64,
{
    let original: Vec<Vec<f64>> = tasks.iter().map(|t| t.as_ref().to_vec()).collect();
    let n: usize = original.iter().map(Vec::len).sum();
    let point = stat(&original);
    let nan = Estimate {
        point,
        lo: f64::NAN,
        hi: f64::NAN,
        n,
    };
    if n == 0 || config.reps == 0 || !(config.level > 0.0 && config.level < 1.0) {
        return nan;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut sample = original.clone();
    let mut replicates = Vec::with_capacity(config.reps);
    for _ in 0..config.reps {
        for (dst, src) in sample.iter_mut().zip(&original) {
            for d in dst.iter_mut() {
                *d = src[rng.random_range(0..src.len())];
            }
        }
        let s = stat(&sample);
        if s.is_finite() {
            replicates.push(s);
        }
    }
    if replicates.is_empty() {
        return nan;
    }
    replicates.sort_by(f64::total_cmp);
    let alpha = 1.0 - config.level;
    Estimate {
        point,
        lo: quantile_sorted(&replicates, alpha / 2.0),
        hi: quantile_sorted(&replicates, 1.0 - alpha / 2.0),
        n,
    }
}

/// IQM of per-seed values with a bootstrap CI over seeds (a single task).
pub fn iqm_ci(values: &[f64], config: &BootstrapConfig) -> Estimate {
    stratified_bootstrap_ci(&[values], pooled_iqm, config)
}

/// Mean of per-seed values with a bootstrap CI over seeds (a single task).
pub fn mean_ci(values: &[f64], config: &BootstrapConfig) -> Estimate {
    stratified_bootstrap_ci(&[values], pooled_mean, config)
}

/// Wilson score interval for a binomial proportion: returns `(p̂, lo, hi)` with
/// `p̂ = successes / trials` and
/// `(p̂ + z²/2n ± z·√(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`, clamped to `[0, 1]`.
///
/// Use `z = `[`Z_95`] for a 95 % interval. `trials == 0` gives `(NaN, 0, 1)`: no information, the
/// interval is the whole range. `successes` larger than `trials` is capped at `trials`.
///
/// ```
/// let (p, lo, hi) = cppo_cli::stats::wilson(8, 10, cppo_cli::stats::Z_95);
/// assert!((p - 0.8).abs() < 1e-12 && (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4);
/// ```
pub fn wilson(successes: u64, trials: u64, z: f64) -> (f64, f64, f64) {
    if trials == 0 {
        return (f64::NAN, 0.0, 1.0);
    }
    let k = successes.min(trials) as f64;
    let n = trials as f64;
    let p = k / n;
    let z2 = z * z;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    let lo = if k == 0.0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if k == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (p, lo, hi)
}

/// [`wilson`] at 95 % as an [`Estimate`] (`n = trials`).
pub fn wilson_estimate(successes: u64, trials: u64) -> Estimate {
    let (point, lo, hi) = wilson(successes, trials, Z_95);
    Estimate {
        point,
        lo,
        hi,
        n: trials as usize,
    }
}

/// Signed relative change from `from` to `to`: `(to − from) / |from|`.
///
/// Positive means `to` is larger: PPO cost 0.02374 → CPPO cost 0.03754 is `+0.581` (+58.1 %, an
/// *increase*). `from == 0` gives `NaN` (undefined), as does a `NaN` argument.
pub fn relative_change(from: f64, to: f64) -> f64 {
    if from == 0.0 {
        return f64::NAN;
    }
    (to - from) / from.abs()
}

/// A fraction shown as a percentage with one decimal: `0.125` → `12.5 %`; with the `+` flag
/// (`{:+}`) the sign is always shown: `+12.5 %`, `-3.0 %`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Percent(pub f64);

impl std::fmt::Display for Percent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let percent = 100.0 * self.0;
        if f.sign_plus() {
            write!(f, "{percent:+.1} %")
        } else {
            write!(f, "{percent:.1} %")
        }
    }
}

/// A rate with its interval, in percent: `12.5 % [3.1, 40.0]`.
pub fn percent_interval(point: f64, lo: f64, hi: f64) -> String {
    format!("{} [{:.1}, {:.1}]", Percent(point), 100.0 * lo, 100.0 * hi)
}

/// A row of a summary table: one variant (algorithm) and its estimates per metric.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// Variant name (e.g. `"PPO"`, `"CPPO"`).
    pub variant: String,
    /// `(metric name, estimate)` cells, in display order.
    pub cells: Vec<(String, Estimate)>,
}

/// Number of decimals that shows `scale` with `sig` significant digits (0 to 8).
fn decimals_for(scale: f64, sig: i32) -> usize {
    if !(scale.is_finite() && scale > 0.0) {
        return (sig - 1).max(0) as usize;
    }
    (sig - 1 - scale.log10().floor() as i32).clamp(0, 8) as usize
}

/// Formats an estimate as `point [lo, hi]`, e.g. `0.953 [0.91, 0.98]`.
///
/// The point gets 3 significant digits (of the larger bound if the point is 0), the bounds one
/// decimal fewer, so both are on the same scale. A `NaN` point renders as `—`; if a bound is not
/// finite, only the point is shown; an exact estimate (`lo == hi == point`) shows the point alone.
pub fn format_estimate(e: &Estimate) -> String {
    if e.point.is_nan() {
        return "—".to_string();
    }
    let scale = if e.point.is_finite() && e.point != 0.0 {
        e.point.abs()
    } else {
        [e.lo, e.hi]
            .iter()
            .filter(|v| v.is_finite())
            .fold(0.0_f64, |m, v| m.max(v.abs()))
    };
    let dp = decimals_for(scale, 3);
    let db = dp.saturating_sub(1);
    let point = format!("{:.*}", dp, e.point);
    if !(e.lo.is_finite() && e.hi.is_finite()) || (e.lo == e.point && e.hi == e.point) {
        return point;
    }
    format!("{point} [{:.*}, {:.*}]", db, e.lo, db, e.hi)
}

/// Metric names in order of first appearance over all rows.
fn metric_columns(rows: &[SummaryRow]) -> Vec<&str> {
    let mut cols: Vec<&str> = Vec::new();
    for row in rows {
        for (name, _) in &row.cells {
            if !cols.contains(&name.as_str()) {
                cols.push(name);
            }
        }
    }
    cols
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// Renders a Markdown table: one row per variant, one column per metric (in order of first
/// appearance), cells formatted by [`format_estimate`]; a metric a variant lacks shows `—`.
/// Ends with a newline.
pub fn markdown_table(rows: &[SummaryRow]) -> String {
    let cols = metric_columns(rows);
    let mut out = String::from("| variant |");
    for c in &cols {
        out.push_str(&format!(" {} |", md_escape(c)));
    }
    out.push_str("\n|---|");
    for _ in &cols {
        out.push_str("---:|");
    }
    out.push('\n');
    for row in rows {
        out.push_str(&format!("| {} |", md_escape(&row.variant)));
        for c in &cols {
            let cell = row
                .cells
                .iter()
                .find(|(name, _)| name == c)
                .map(|(_, e)| format_estimate(e))
                .unwrap_or_else(|| "—".to_string());
            out.push_str(&format!(" {cell} |"));
        }
        out.push('\n');
    }
    out
}

/// One line of a summary CSV: a cell of a [`SummaryRow`].
#[derive(serde::Serialize)]
struct SummaryCsvRow<'a> {
    variant: &'a str,
    metric: String,
    #[serde(serialize_with = "shortest_form")]
    point: f64,
    #[serde(serialize_with = "shortest_form")]
    lo: f64,
    #[serde(serialize_with = "shortest_form")]
    hi: f64,
    n: usize,
}

/// A number in Rust's shortest round-trip form (`1`, `NaN`; the csv crate's own form would
/// be `1.0`).
fn shortest_form<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(x)
}

/// Renders tables as CSV with header `variant,metric,point,lo,hi,n`, one line per cell, numbers
/// in Rust's shortest round-trip form (`NaN` as `NaN`). Each table comes with a prefix for its
/// metric names (`"train "` tells the training table's `cost/step` from the evaluation's; `""`
/// for none). No cells give an empty text.
pub fn summary_csv(tables: &[(&str, &[SummaryRow])]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    for (prefix, rows) in tables {
        for row in *rows {
            for (metric, e) in &row.cells {
                w.serialize(SummaryCsvRow {
                    variant: &row.variant,
                    metric: format!("{prefix}{metric}"),
                    point: e.point,
                    lo: e.lo,
                    hi: e.hi,
                    n: e.n,
                })
                .expect("writing CSV to memory cannot fail");
            }
        }
    }
    let bytes = w.into_inner().expect("flushing CSV to memory cannot fail");
    String::from_utf8(bytes).expect("CSV of UTF-8 strings is UTF-8")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn iqm_matches_scipy_trim_mean() {
        // scipy.stats.trim_mean(x, 0.25) by hand:
        // n = 3: cut 0 → mean.
        assert!(close(iqm(&[3.0, 1.0, 2.0]), 2.0, 1e-12));
        // n = 4: cut 1 each end → mean(2, 3) = 2.5.
        assert!(close(iqm(&[4.0, 1.0, 3.0, 2.0]), 2.5, 1e-12));
        // n = 5: cut 1 → mean(2, 3, 4) = 3 even with an outlier.
        assert!(close(iqm(&[100.0, 2.0, 1.0, 4.0, 3.0]), 3.0, 1e-12));
        // n = 10: cut 2 → mean(3..=8) = 5.5.
        let v: Vec<f64> = (1..=10).map(f64::from).rev().collect();
        assert!(close(iqm(&v), 5.5, 1e-12));
        // n = 7: cut 1 → mean of sorted[1..6] = (1 + 2 + 3 + 5 + 8) / 5 = 3.8.
        assert!(close(
            iqm(&[0.0, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0]),
            3.8,
            1e-12
        ));
        // n = 1 → the value.
        assert!(close(iqm(&[0.7]), 0.7, 1e-12));
        assert!(iqm(&[]).is_nan());
        assert!(iqm(&[1.0, f64::NAN, 2.0, 3.0]).is_nan());
    }

    #[test]
    fn helpers() {
        assert!(close(mean(&[1.0, 2.0, 3.0, 4.0]), 2.5, 1e-12));
        // numpy std(ddof=1) of 1..4 = sqrt(5/3).
        assert!(close(
            std(&[1.0, 2.0, 3.0, 4.0]),
            (5.0f64 / 3.0).sqrt(),
            1e-12
        ));
        assert!(std(&[1.0]).is_nan());
        assert!(mean(&[]).is_nan());
        // numpy quantile([1, 2, 3, 4], 0.25) = 1.75 (linear).
        assert!(close(quantile(&[4.0, 2.0, 1.0, 3.0], 0.25), 1.75, 1e-12));
        assert!(close(quantile(&[4.0, 2.0, 1.0, 3.0], 1.0), 4.0, 1e-12));
        assert!(close(median(&[5.0, 1.0, 3.0]), 3.0, 1e-12));
        assert!(quantile(&[1.0], 1.5).is_nan());
        assert!(close(
            trim_mean(&[1.0, 2.0, 3.0, 4.0, 50.0], 0.2),
            3.0,
            1e-12
        ));
        assert!(trim_mean(&[1.0, 2.0], 0.5).is_nan());
        // NaN (an epoch without a finished episode) and infinities are skipped, not propagated.
        assert_eq!(mean_of_finite([1.0, f64::NAN, 3.0, f64::INFINITY]), 2.0);
        assert!(mean_of_finite([f64::NAN]).is_nan());
        assert!(mean_of_finite([]).is_nan());
    }

    #[test]
    fn percent_formats() {
        assert_eq!(Percent(0.125).to_string(), "12.5 %");
        assert_eq!(format!("{:+}", Percent(0.125)), "+12.5 %");
        assert_eq!(format!("{:+}", Percent(-0.03)), "-3.0 %");
        assert_eq!(Percent(1.0).to_string(), "100.0 %");
        assert_eq!(percent_interval(0.5, 0.25, 0.75), "50.0 % [25.0, 75.0]");
    }

    #[test]
    fn bootstrap_is_deterministic_and_contains_point() {
        let seeds = vec![vec![
            0.91, 0.95, 0.97, 0.93, 0.99, 0.89, 0.96, 0.94, 0.92, 0.98,
        ]];
        let cfg = BootstrapConfig::default();
        let a = stratified_bootstrap_ci(&seeds, pooled_iqm, &cfg);
        let b = stratified_bootstrap_ci(&seeds, pooled_iqm, &cfg);
        assert_eq!(a, b);
        assert_eq!(a.n, 10);
        assert!(close(a.point, iqm(&seeds[0]), 0.0));
        assert!(a.contains_point(), "{a:?}");
        assert!(a.lo < a.hi);
        let other =
            stratified_bootstrap_ci(&seeds, pooled_iqm, &BootstrapConfig { seed: 1, ..cfg });
        assert_ne!(a, other);
        // Wider level → wider interval.
        let narrow =
            stratified_bootstrap_ci(&seeds, pooled_iqm, &BootstrapConfig { level: 0.5, ..cfg });
        assert!(narrow.lo >= a.lo && narrow.hi <= a.hi);
        assert_eq!(iqm_ci(&seeds[0], &cfg), a);
        let m = mean_ci(&seeds[0], &cfg);
        assert!(close(m.point, mean(&seeds[0]), 1e-12) && m.contains_point());
    }

    #[test]
    fn bootstrap_mean_interval_matches_the_normal_approximation() {
        // The bootstrap distribution of a mean of n values is close to normal with standard
        // deviation σ/√n, σ the population (ddof = 0) standard deviation of the data. So the
        // percentile interval at level L must be about point ± z·σ/√n with z the normal
        // quantile: a resampling or quantile bug (wrong index range, swapped or mis-levelled
        // quantiles, resampling without replacement) moves it far from that.
        let data = [
            0.91, 0.95, 0.97, 0.93, 0.99, 0.89, 0.96, 0.94, 0.92, 0.98, 0.90, 0.95, 0.93, 0.97,
            0.94, 0.96, 0.92, 0.95, 0.94, 0.93,
        ];
        let n = data.len() as f64;
        let sigma = std(&data) * ((n - 1.0) / n).sqrt();
        let se = sigma / n.sqrt();
        for (level, z) in [(0.95, 1.959964), (0.5, 0.674490)] {
            let cfg = BootstrapConfig {
                reps: 20_000,
                seed: 3,
                level,
            };
            let e = mean_ci(&data, &cfg);
            for half in [e.point - e.lo, e.hi - e.point] {
                assert!(
                    (half / (z * se) - 1.0).abs() < 0.1,
                    "level {level}: half-width {half}, normal approximation {}",
                    z * se
                );
            }
        }
        // Four copies of the data: the same σ, twice the precision.
        let four: Vec<f64> = data.iter().cycle().take(4 * data.len()).copied().collect();
        let cfg = BootstrapConfig {
            reps: 20_000,
            ..BootstrapConfig::default()
        };
        let (w1, w4) = (mean_ci(&data, &cfg), mean_ci(&four, &cfg));
        let ratio = (w1.hi - w1.lo) / (w4.hi - w4.lo);
        assert!((ratio - 2.0).abs() < 0.2, "width ratio {ratio}");
    }

    #[test]
    fn bootstrap_stratifies_tasks() {
        // Two tasks on very different scales: resampling within each task keeps each task's
        // values, so the pooled mean stays between the extreme stratified means.
        let tasks = vec![vec![0.0, 1.0, 2.0], vec![100.0, 101.0, 102.0, 103.0]];
        let cfg = BootstrapConfig {
            reps: 500,
            seed: 7,
            level: 0.95,
        };
        let e = stratified_bootstrap_ci(
            &tasks,
            |t| {
                assert_eq!(t[0].len(), 3);
                assert_eq!(t[1].len(), 4);
                assert!(t[0].iter().all(|v| *v <= 2.0) && t[1].iter().all(|v| *v >= 100.0));
                pooled_mean(t)
            },
            &cfg,
        );
        assert_eq!(e.n, 7);
        assert!(e.contains_point());
        let lowest = (0.0 * 3.0 + 100.0 * 4.0) / 7.0;
        let highest = (2.0 * 3.0 + 103.0 * 4.0) / 7.0;
        assert!(e.lo >= lowest && e.hi <= highest);
    }

    #[test]
    fn bootstrap_degenerate_inputs() {
        let cfg = BootstrapConfig::default();
        let e = iqm_ci(&[], &cfg);
        assert!(e.point.is_nan() && e.lo.is_nan() && e.hi.is_nan() && e.n == 0);
        let c = iqm_ci(&[0.5, 0.5, 0.5], &cfg);
        assert_eq!((c.point, c.lo, c.hi), (0.5, 0.5, 0.5));
        let one = iqm_ci(&[0.3], &cfg);
        assert_eq!((one.point, one.lo, one.hi), (0.3, 0.3, 0.3));
        let none = iqm_ci(&[1.0, 2.0], &BootstrapConfig { reps: 0, ..cfg });
        assert!(none.lo.is_nan());
    }

    #[test]
    fn wilson_known_values() {
        let (p, lo, hi) = wilson(8, 10, Z_95);
        assert!(close(p, 0.8, 1e-12));
        assert!(close(lo, 0.4902, 5e-5), "{lo}");
        assert!(close(hi, 0.9433, 5e-5), "{hi}");
        // statsmodels proportion_confint(0, 10, method="wilson") = (0, 0.2775).
        let (p, lo, hi) = wilson(0, 10, Z_95);
        assert_eq!((p, lo), (0.0, 0.0));
        assert!(close(hi, 0.2775, 5e-5), "{hi}");
        let (p, lo, hi) = wilson(10, 10, Z_95);
        assert_eq!((p, hi), (1.0, 1.0));
        assert!(close(lo, 0.7225, 5e-5), "{lo}");
        // 50/100: (0.4038, 0.5962).
        let (_, lo, hi) = wilson(50, 100, Z_95);
        assert!(close(lo, 0.4038, 5e-5) && close(hi, 0.5962, 5e-5));
        let (p, lo, hi) = wilson(0, 0, Z_95);
        assert!(p.is_nan());
        assert_eq!((lo, hi), (0.0, 1.0));
        let e = wilson_estimate(8, 10);
        assert_eq!(e.n, 10);
        assert!(e.contains_point());
    }

    #[test]
    fn relative_change_sign() {
        // The report's Table 2: PPO cost 0.02374 → CPPO 0.03754 is a 58.1 % *increase*.
        let r = relative_change(0.02374, 0.03754);
        assert!(close(r * 100.0, 58.1, 0.05), "{r}");
        assert!(relative_change(0.03754, 0.02374) < 0.0);
        // Negative baselines: from −0.0975 to 0.0455 is an increase.
        assert!(relative_change(-0.0975, 0.0455) > 0.0);
        assert!(relative_change(0.0, 1.0).is_nan());
    }

    #[test]
    fn formatting_and_tables() {
        let e = Estimate {
            point: 0.953,
            lo: 0.9104,
            hi: 0.9801,
            n: 10,
        };
        assert_eq!(format_estimate(&e), "0.953 [0.91, 0.98]");
        let c = Estimate {
            point: 0.02374,
            lo: 0.019,
            hi: 0.0281,
            n: 5,
        };
        assert_eq!(format_estimate(&c), "0.0237 [0.019, 0.028]");
        let r = Estimate {
            point: -97.53,
            lo: -110.2,
            hi: -85.0,
            n: 5,
        };
        assert_eq!(format_estimate(&r), "-97.5 [-110, -85]");
        assert_eq!(format_estimate(&Estimate::exact(0.5, 1)), "0.500");
        assert_eq!(format_estimate(&Estimate::exact(f64::NAN, 0)), "—");

        let rows = vec![
            SummaryRow {
                variant: "PPO".into(),
                cells: vec![("return".into(), r), ("cost".into(), c)],
            },
            SummaryRow {
                variant: "CPPO".into(),
                cells: vec![("cost".into(), c), ("goal rate".into(), e)],
            },
        ];
        let md = markdown_table(&rows);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "| variant | return | cost | goal rate |");
        assert_eq!(lines[1], "|---|---:|---:|---:|");
        assert_eq!(
            lines[2],
            "| PPO | -97.5 [-110, -85] | 0.0237 [0.019, 0.028] | — |"
        );
        assert_eq!(
            lines[3],
            "| CPPO | — | 0.0237 [0.019, 0.028] | 0.953 [0.91, 0.98] |"
        );

        let csv = summary_csv(&[("", &rows), ("train ", &rows[..1])]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "variant,metric,point,lo,hi,n");
        assert_eq!(lines.len(), 7);
        assert_eq!(lines[1], "PPO,return,-97.53,-110.2,-85,5");
        assert_eq!(lines[4], "CPPO,goal rate,0.953,0.9104,0.9801,10");
        assert_eq!(lines[5], "PPO,train return,-97.53,-110.2,-85,5");
        assert_eq!(summary_csv(&[("", &[])]), "");
    }
}
