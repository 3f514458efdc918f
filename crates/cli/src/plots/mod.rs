//! SVG figures: learning curves with interval bands, a 2×2 training panel, and flown
//! trajectories (top and side view) among the obstacles.
//!
//! Everything is drawn with plotters' SVG backend (no font libraries: text becomes SVG `<text>`
//! elements that the viewer renders). Each figure has a `*_string` variant returning the SVG and
//! a file variant that writes it atomically (temporary file in the same directory, then rename).
//!
//! Robustness: non-finite points are skipped (lines and bands are split there), empty series and
//! constant data are fine (a zero-height range is widened), so a half-broken run still plots.
//!
//! Parts: [`curves`] (learning curves and panels), [`trajectories`] (flown paths among the
//! obstacles: layout and drawing), `geometry` (obstacle outlines and clipping, no plotting), and
//! here the pieces both figures share (palette, axis ranges, tick labels, legend placement).

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

pub mod curves;
mod geometry;
pub mod pareto;
pub mod trajectories;

pub use curves::{learning_curves_svg, learning_curves_svg_string, panel_svg, panel_svg_string};
pub use curves::{Panel, Series};
pub use pareto::{tradeoff_svg, tradeoff_svg_string, TradeoffPanel, TradeoffPoint};
pub use trajectories::{trajectories_svg, trajectories_svg_string};
pub use trajectories::{trajectory_groups_svg, trajectory_groups_svg_string, TrajGroup, TrajWorld};

/// Colours given to variants in order (matplotlib's "tab10").
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The `i`-th palette colour (cycling).
pub fn palette(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

pub(crate) const FONT: &str = "sans-serif";
/// Label of the x axis of learning curves.
pub const STEPS_LABEL: &str = "environment steps";

/// Writes `contents` to `path` atomically (see [`crate::experiment::write_atomic`]).
pub fn write_atomic(path: &Path, contents: &str) -> Result<()> {
    crate::experiment::write_atomic(path, contents.as_bytes())
}

/// Renders an SVG of `size` pixels with `draw` into a string.
pub(crate) fn render_svg<F>(size: (u32, u32), draw: F) -> Result<String>
where
    F: FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<()>,
{
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        draw(&root)?;
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

pub(crate) fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e:?}")
}

/// Range of the finite values, `None` if there are none.
pub(crate) fn finite_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Widens a zero-height range, then pads it by `pad` of its span on each side.
pub(crate) fn nice_range(range: Option<(f64, f64)>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = range.unwrap_or((0.0, 1.0));
    if hi - lo <= 1e-12 * lo.abs().max(hi.abs()).max(1e-300) {
        let d = if lo.abs() > 0.0 { 0.1 * lo.abs() } else { 1.0 };
        lo -= d;
        hi += d;
    }
    let span = hi - lo;
    (lo - pad * span, hi + pad * span)
}

/// Maximal runs of consecutive indices for which `ok(i)` holds.
pub(crate) fn runs(len: usize, ok: impl Fn(usize) -> bool) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for i in 0..len {
        match (ok(i), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(s..i);
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(s..len);
    }
    out
}

/// Tick label for environment steps: 0, 500, 20k, 1.5M.
pub(crate) fn fmt_steps(v: f64) -> String {
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    let a = v.abs();
    if a >= 1e6 {
        format!("{}M", trim(format!("{:.2}", v / 1e6)))
    } else if a >= 1e3 {
        format!("{}k", trim(format!("{:.1}", v / 1e3)))
    } else {
        trim(format!("{v:.2}"))
    }
}

/// Tick label for a value axis whose range spans `span`.
pub(crate) fn fmt_value(v: f64, span: f64) -> String {
    let dec = if span > 0.0 && span.is_finite() {
        (1 - span.log10().floor() as i32).clamp(0, 6) as usize
    } else {
        2
    };
    let s = format!("{v:.dec$}");
    // Avoid "-0.00".
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// Picks the legend corner with the fewest data points near it (`points` in normalised [0, 1]²
/// plot coordinates, y up).
pub(crate) fn legend_corner(points: &[(f64, f64)]) -> SeriesLabelPosition {
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0, 1.0),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0),
        (SeriesLabelPosition::LowerRight, 1.0, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let mut best = (usize::MAX, SeriesLabelPosition::UpperRight);
    for (pos, cx, cy) in corners {
        let count = points
            .iter()
            .filter(|(x, y)| (x - cx).abs() < 0.45 && (y - cy).abs() < 0.4)
            .count();
        if count < best.0 {
            best = (count, pos);
        }
    }
    best.1
}

/// Test data and SVG inspection shared by the figure tests.
#[cfg(test)]
pub(crate) mod test_support {
    use super::{Series, TrajWorld};
    use cppo_env::Obstacle;

    pub(crate) fn series(label: &str, n: usize, offset: f64) -> Series {
        let x: Vec<f64> = (0..n).map(|i| i as f64 * 1000.0).collect();
        let mean: Vec<f64> = (0..n).map(|i| offset + i as f64 * 0.1).collect();
        Series {
            label: label.into(),
            lo: mean.iter().map(|m| m - 0.05).collect(),
            hi: mean.iter().map(|m| m + 0.05).collect(),
            x,
            mean,
        }
    }

    pub(crate) fn is_svg(s: &str) -> bool {
        s.starts_with("<svg") && s.trim_end().ends_with("</svg>")
    }

    /// Number of `<tag` elements whose attributes contain all of `attrs`.
    pub(crate) fn count(svg: &str, tag: &str, attrs: &[&str]) -> usize {
        svg.split('<')
            .filter(|e| e.starts_with(tag) && attrs.iter().all(|a| e.contains(a)))
            .count()
    }

    pub(crate) const BLUE_HEX: &str = "stroke=\"#1F77B4\"";
    pub(crate) const ORANGE_HEX: &str = "stroke=\"#FF7F0E\"";

    pub(crate) fn world() -> TrajWorld {
        TrajWorld {
            obstacles: vec![
                Obstacle::Sphere {
                    center: [1.0, 0.0, 1.0],
                    radius: 0.2,
                },
                Obstacle::Box {
                    center: [-0.8, 0.6, 0.5],
                    half_extents: [0.2, 0.3, 0.5],
                },
                Obstacle::Cylinder {
                    center_xy: [0.3, -1.0],
                    radius: 0.15,
                    height: 1.6,
                },
            ],
            safe_distance: 0.4,
            start: [0.0, 0.0, 0.1125],
            goal: [0.0, 0.0, 1.0],
            goal_radius: 0.1,
            bounds: ([-2.0, -2.0, 0.0], [2.0, 2.0, 2.0]),
            bounds_label: "arena".into(),
        }
    }

    pub(crate) fn climb(dx: f64) -> Vec<[f64; 3]> {
        (0..30)
            .map(|i| {
                let t = i as f64 / 29.0;
                [dx * t, 0.0, 0.1 + t]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::{climb, is_svg, series, world};
    use super::*;

    #[test]
    fn tick_labels() {
        assert_eq!(fmt_steps(1_500_000.0), "1.5M");
        assert_eq!(fmt_steps(20_000.0), "20k");
        assert_eq!(fmt_steps(0.0), "0");
        assert_eq!(fmt_value(-0.0001, 0.4), "0.00");
    }

    #[test]
    fn files_are_written_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("curves.svg");
        learning_curves_svg(&p, "t", "y", &[series("A", 3, 0.0)], None).unwrap();
        panel_svg(&dir.path().join("panel.svg"), "", &[Panel::default()]).unwrap();
        trajectories_svg(&dir.path().join("traj.svg"), "", &world(), &[climb(0.1)]).unwrap();
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 3, "{names:?}");
        for n in names {
            let s = std::fs::read_to_string(dir.path().join(&n)).unwrap();
            assert!(is_svg(&s), "{n}");
        }
        assert!(write_atomic(Path::new("/"), "x").is_err());
    }
}
