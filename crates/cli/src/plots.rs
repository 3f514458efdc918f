//! SVG figures: learning curves with interval bands, a 2×2 training panel, and flown
//! trajectories (top and side view) among the obstacles.
//!
//! Everything is drawn with plotters' SVG backend (no font libraries: text becomes SVG `<text>`
//! elements that the viewer renders). Each figure has a `*_string` variant returning the SVG and
//! a file variant that writes it atomically (temporary file in the same directory, then rename).
//!
//! Robustness: non-finite points are skipped (lines and bands are split there), empty series and
//! constant data are fine (a zero-height range is widened), so a half-broken run still plots.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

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

const FONT: &str = "sans-serif";
/// Label of the x axis of learning curves.
pub const STEPS_LABEL: &str = "environment steps";

/// One variant's learning curve: a mean line and an interval band, over environment steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Legend label (variant name).
    pub label: String,
    /// Environment steps.
    pub x: Vec<f64>,
    /// Central value at each x (mean or IQM over seeds).
    pub mean: Vec<f64>,
    /// Lower end of the band at each x (may be empty: no band).
    pub lo: Vec<f64>,
    /// Upper end of the band at each x (may be empty: no band).
    pub hi: Vec<f64>,
}

/// One panel of [`panel_svg`]: a learning-curve chart.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Panel {
    /// Panel title.
    pub title: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Curves, one per variant.
    pub series: Vec<Series>,
    /// Optional horizontal dashed reference line `(value, legend label)`, e.g. the cost limit.
    pub hline: Option<(f64, String)>,
}

/// Writes `contents` to `path` atomically (see [`crate::experiment::write_atomic`]).
pub fn write_atomic(path: &Path, contents: &str) -> Result<()> {
    crate::experiment::write_atomic(path, contents.as_bytes())
}

/// Renders an SVG of `size` pixels with `draw` into a string.
fn render_svg<F>(size: (u32, u32), draw: F) -> Result<String>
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

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e:?}")
}

/// Range of the finite values, `None` if there are none.
fn finite_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Widens a zero-height range, then pads it by `pad` of its span on each side.
fn nice_range(range: Option<(f64, f64)>, pad: f64) -> (f64, f64) {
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
fn runs(len: usize, ok: impl Fn(usize) -> bool) -> Vec<std::ops::Range<usize>> {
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
fn fmt_steps(v: f64) -> String {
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
fn fmt_value(v: f64, span: f64) -> String {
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
fn legend_corner(points: &[(f64, f64)]) -> SeriesLabelPosition {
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

/// Draws one learning-curve chart into `area`.
fn draw_curves(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    hline: Option<(f64, &str)>,
    colour_of: &dyn Fn(usize, &str) -> RGBColor,
) -> Result<()> {
    let xs = series.iter().flat_map(|s| s.x.iter().copied());
    let x_range = nice_range(finite_range(xs), 0.0);
    let ys = series
        .iter()
        .flat_map(|s| s.mean.iter().chain(&s.lo).chain(&s.hi).copied())
        .chain(hline.map(|h| h.0));
    let y_range = nice_range(finite_range(ys), 0.05);
    let y_span = y_range.1 - y_range.0;

    let mut builder = ChartBuilder::on(area);
    builder
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(68);
    if !title.is_empty() {
        builder.caption(title, (FONT, 20));
    }
    let mut chart = builder
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .x_desc(STEPS_LABEL)
        .y_desc(y_label)
        .axis_desc_style((FONT, 15))
        .label_style((FONT, 13))
        .x_label_formatter(&|v| fmt_steps(*v))
        .y_label_formatter(&|v| fmt_value(*v, y_span))
        .x_labels(7)
        .y_labels(7)
        .draw()
        .map_err(plot_err)?;

    let mut normalised = Vec::new();
    let norm = |x: f64, y: f64| {
        (
            (x - x_range.0) / (x_range.1 - x_range.0),
            (y - y_range.0) / (y_range.1 - y_range.0),
        )
    };
    // Bands first, so every line is drawn on top of every band.
    for (i, s) in series.iter().enumerate() {
        let colour = colour_of(i, &s.label);
        let n = s.x.len().min(s.lo.len()).min(s.hi.len());
        let ok = |j: usize| s.x[j].is_finite() && s.lo[j].is_finite() && s.hi[j].is_finite();
        for r in runs(n, ok) {
            let mut poly: Vec<(f64, f64)> = r.clone().map(|j| (s.x[j], s.hi[j])).collect();
            poly.extend(r.clone().rev().map(|j| (s.x[j], s.lo[j])));
            for j in r {
                normalised.push(norm(s.x[j], s.hi[j]));
                normalised.push(norm(s.x[j], s.lo[j]));
            }
            chart
                .draw_series(std::iter::once(Polygon::new(
                    poly,
                    colour.mix(0.22).filled(),
                )))
                .map_err(plot_err)?;
        }
    }
    for (i, s) in series.iter().enumerate() {
        let colour = colour_of(i, &s.label);
        let n = s.x.len().min(s.mean.len());
        let pieces = runs(n, |j| s.x[j].is_finite() && s.mean[j].is_finite());
        for j in pieces.iter().flat_map(|r| r.clone()) {
            normalised.push(norm(s.x[j], s.mean[j]));
        }
        let style = colour.stroke_width(2);
        // The first (possibly empty) piece carries the legend entry.
        let mut pieces = pieces.into_iter();
        let first = pieces.next().unwrap_or(0..0);
        let anno = chart
            .draw_series(LineSeries::new(first.map(|j| (s.x[j], s.mean[j])), style))
            .map_err(plot_err)?;
        if !s.label.is_empty() {
            anno.label(s.label.clone()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + Rectangle::new([(0, -5), (22, 5)], colour.mix(0.22).filled())
                    + PathElement::new(vec![(0, 0), (22, 0)], colour.stroke_width(2))
            });
        }
        for r in pieces {
            chart
                .draw_series(LineSeries::new(r.map(|j| (s.x[j], s.mean[j])), style))
                .map_err(plot_err)?;
        }
    }
    let mut labelled = series.iter().any(|s| !s.label.is_empty());
    if let Some((value, label)) = hline.filter(|h| h.0.is_finite()) {
        let style = BLACK.mix(0.75).stroke_width(2);
        let anno = chart
            .draw_series(DashedLineSeries::new(
                vec![(x_range.0, value), (x_range.1, value)],
                9,
                6,
                style,
            ))
            .map_err(plot_err)?;
        normalised.push(norm(x_range.1, value));
        normalised.push(norm(0.5 * (x_range.0 + x_range.1), value));
        if !label.is_empty() {
            labelled = true;
            anno.label(label.to_string()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], style)
                    + PathElement::new(vec![(13, 0), (22, 0)], style)
            });
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(legend_corner(&normalised))
            .margin(10)
            .legend_area_size(28)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 14))
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Learning curves as an SVG string: one line per variant with its shaded interval band,
/// distinct colours, a legend, axis labels and an optional labelled horizontal dashed line
/// (e.g. `Some((0.05, "cost limit d = 0.05"))`).
pub fn learning_curves_svg_string(
    title: &str,
    y_label: &str,
    series: &[Series],
    hline: Option<(f64, &str)>,
) -> Result<String> {
    render_svg((900, 560), |root| {
        draw_curves(root, title, y_label, series, hline, &|i, _| palette(i))
    })
}

/// [`learning_curves_svg_string`] written to `path` (atomically).
pub fn learning_curves_svg(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[Series],
    hline: Option<(f64, &str)>,
) -> Result<()> {
    write_atomic(
        path,
        &learning_curves_svg_string(title, y_label, series, hline)?,
    )
}

/// A grid of learning-curve panels as an SVG string (two columns, as many rows as needed: four
/// panels make the report's 2×2 figure, e.g. reward per step, cost per step with the limit, goal
/// rate, λ). A variant keeps its colour across panels (colours follow the order in which labels
/// first appear). `title` (if not empty) is drawn above the grid.
pub fn panel_svg_string(title: &str, panels: &[Panel]) -> Result<String> {
    let cols = if panels.len() <= 1 { 1 } else { 2 };
    let rows = panels.len().div_ceil(cols).max(1);
    let width = 660 * cols as u32;
    let title_h = if title.is_empty() { 0 } else { 44 };
    let height = 440 * rows as u32 + title_h;

    let mut colours: HashMap<&str, RGBColor> = HashMap::new();
    for s in panels.iter().flat_map(|p| &p.series) {
        let n = colours.len();
        colours
            .entry(s.label.as_str())
            .or_insert_with(|| palette(n));
    }
    render_svg((width, height), |root| {
        let body = if title.is_empty() {
            root.clone()
        } else {
            root.titled(title, (FONT, 24)).map_err(plot_err)?
        };
        let areas = body.split_evenly((rows, cols));
        for (panel, area) in panels.iter().zip(&areas) {
            let colour_of =
                |i: usize, label: &str| colours.get(label).copied().unwrap_or(palette(i));
            draw_curves(
                area,
                &panel.title,
                &panel.y_label,
                &panel.series,
                panel.hline.as_ref().map(|(v, l)| (*v, l.as_str())),
                &colour_of,
            )?;
        }
        Ok(())
    })
}

/// [`panel_svg_string`] written to `path` (atomically).
pub fn panel_svg(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    write_atomic(path, &panel_svg_string(title, panels)?)
}

/// An obstacle as the trajectory plot draws it: the task's own [`cppo_env::Obstacle`]
/// (world frame, metres, z up, cylinders standing on the floor).
pub use cppo_env::Obstacle as ObstacleShape;

/// What the trajectory plot needs to know about a world.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajWorld {
    /// Obstacles.
    pub obstacles: Vec<ObstacleShape>,
    /// Cost zone margin: points closer than this to an obstacle's surface are unsafe (drawn as
    /// the obstacle inflated by this distance, dashed).
    pub safe_distance: f64,
    /// Start position.
    pub start: [f64; 3],
    /// Goal position.
    pub goal: [f64; 3],
    /// Radius of the goal region.
    pub goal_radius: f64,
    /// Arena bounds `(min corner, max corner)`; the views show at least this box.
    pub bounds: ([f64; 3], [f64; 3]),
}

/// A set of flown paths drawn in one colour with one legend entry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrajGroup {
    /// Legend label (e.g. `"CPPO (deterministic)"`).
    pub label: String,
    /// Paths, each a sequence of positions.
    pub paths: Vec<Vec<[f64; 3]>>,
}

type Pt = (f64, f64);
type Rect = (Pt, Pt);

fn circle_pts(c: Pt, r: f64) -> Vec<Pt> {
    const N: usize = 96;
    (0..N)
        .map(|k| {
            let t = k as f64 / N as f64 * std::f64::consts::TAU;
            (c.0 + r * t.cos(), c.1 + r * t.sin())
        })
        .collect()
}

/// Rectangle `[lo, hi]` inflated by `r` (rounded corners), as a closed ring (last ≠ first).
fn rounded_rect_pts(lo: Pt, hi: Pt, r: f64) -> Vec<Pt> {
    if r <= 0.0 {
        return vec![lo, (hi.0, lo.1), hi, (lo.0, hi.1)];
    }
    const K: usize = 16;
    let corners = [
        ((hi.0, lo.1), -std::f64::consts::FRAC_PI_2),
        (hi, 0.0),
        ((lo.0, hi.1), std::f64::consts::FRAC_PI_2),
        (lo, std::f64::consts::PI),
    ];
    let mut out = Vec::with_capacity(4 * (K + 1));
    for (c, a0) in corners {
        for k in 0..=K {
            let t = a0 + k as f64 / K as f64 * std::f64::consts::FRAC_PI_2;
            out.push((c.0 + r * t.cos(), c.1 + r * t.sin()));
        }
    }
    out
}

/// Sutherland–Hodgman clip of a polygon ring to an axis-aligned rectangle.
fn clip_polygon(ring: &[Pt], rect: Rect) -> Vec<Pt> {
    let ((x0, y0), (x1, y1)) = rect;
    let mut poly = ring.to_vec();
    // Each edge: inside test and intersection with the boundary line.
    for edge in 0..4 {
        if poly.is_empty() {
            break;
        }
        let inside = |p: Pt| match edge {
            0 => p.0 >= x0,
            1 => p.0 <= x1,
            2 => p.1 >= y0,
            _ => p.1 <= y1,
        };
        let cut = |a: Pt, b: Pt| -> Pt {
            let t = match edge {
                0 => (x0 - a.0) / (b.0 - a.0),
                1 => (x1 - a.0) / (b.0 - a.0),
                2 => (y0 - a.1) / (b.1 - a.1),
                _ => (y1 - a.1) / (b.1 - a.1),
            };
            (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
        };
        let input = std::mem::take(&mut poly);
        for i in 0..input.len() {
            let cur = input[i];
            let prev = input[(i + input.len() - 1) % input.len()];
            match (inside(prev), inside(cur)) {
                (true, true) => poly.push(cur),
                (true, false) => poly.push(cut(prev, cur)),
                (false, true) => {
                    poly.push(cut(prev, cur));
                    poly.push(cur);
                }
                (false, false) => {}
            }
        }
    }
    poly
}

/// Liang–Barsky clip of a segment; `None` if it misses the rectangle.
fn clip_segment(a: Pt, b: Pt, rect: Rect) -> Option<(Pt, Pt)> {
    let ((x0, y0), (x1, y1)) = rect;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// Clips a closed ring's outline to the rectangle: the visible pieces as polylines.
fn clip_ring_outline(ring: &[Pt], rect: Rect) -> Vec<Vec<Pt>> {
    let mut pieces: Vec<Vec<Pt>> = Vec::new();
    let mut current: Vec<Pt> = Vec::new();
    for i in 0..ring.len() {
        let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
        match clip_segment(a, b, rect) {
            Some((p, q)) => {
                if current.last() != Some(&p) {
                    if current.len() > 1 {
                        pieces.push(std::mem::take(&mut current));
                    }
                    current.clear();
                    current.push(p);
                }
                current.push(q);
            }
            None => {
                if current.len() > 1 {
                    pieces.push(std::mem::take(&mut current));
                }
                current.clear();
            }
        }
    }
    if current.len() > 1 {
        pieces.push(current);
    }
    // Join the last piece to the first if the ring closes through the start point.
    if pieces.len() > 1 && pieces[pieces.len() - 1].last() == pieces[0].first() {
        let last = pieces.pop().unwrap_or_default();
        let first = std::mem::take(&mut pieces[0]);
        pieces[0] = last.into_iter().chain(first.into_iter().skip(1)).collect();
    }
    pieces
}

/// One of the two projections.
#[derive(Clone, Copy, PartialEq)]
enum View {
    /// x–y, seen from above.
    Top,
    /// x–z, seen from the side (−y).
    Side,
}

impl View {
    fn axes(self) -> (usize, usize) {
        match self {
            View::Top => (0, 1),
            View::Side => (0, 2),
        }
    }
}

/// The obstacle's projection into `view` inflated by `margin` (0: the obstacle itself).
fn project(shape: &ObstacleShape, view: View, margin: f64) -> Vec<Pt> {
    let (h, v) = view.axes();
    match *shape {
        ObstacleShape::Sphere { center, radius } => {
            circle_pts((center[h], center[v]), radius + margin)
        }
        ObstacleShape::Box {
            center,
            half_extents: e,
        } => rounded_rect_pts(
            (center[h] - e[h].abs(), center[v] - e[v].abs()),
            (center[h] + e[h].abs(), center[v] + e[v].abs()),
            margin,
        ),
        ObstacleShape::Cylinder {
            center_xy,
            radius,
            height,
        } => match view {
            View::Top => circle_pts((center_xy[0], center_xy[1]), radius + margin),
            View::Side => rounded_rect_pts(
                (center_xy[0] - radius, 0.0),
                (center_xy[0] + radius, height),
                margin,
            ),
        },
    }
}

const UNSAFE: RGBColor = RGBColor(214, 39, 40);
const OBSTACLE: RGBColor = RGBColor(85, 85, 85);
const GOAL: RGBColor = RGBColor(30, 140, 30);
const FLOOR: RGBColor = RGBColor(140, 100, 60);

/// Pixel layout of one view: the data range and the plot-area size (equal scale on both axes).
struct ViewLayout {
    view: View,
    h_range: (f64, f64),
    v_range: (f64, f64),
    plot_w: u32,
    plot_h: u32,
}

const HALF_W: u32 = 620;
const MARGIN: u32 = 14;
const Y_LAB: u32 = 58;
const X_LAB: u32 = 44;
const CAPTION_H: u32 = 30;
const MAX_PLOT_H: u32 = 680;
const MIN_PLOT_H: u32 = 170;
const MIN_PLOT_W: u32 = 240;

fn layout(view: View, world: &TrajWorld, groups: &[TrajGroup]) -> ViewLayout {
    let (h, v) = view.axes();
    let axis_range = |k: usize| {
        let (lo, hi) = (world.bounds.0[k], world.bounds.1[k]);
        let gr = world.goal_radius.abs();
        let mut vals = vec![
            lo,
            hi,
            world.start[k],
            world.goal[k] - gr,
            world.goal[k] + gr,
        ];
        if k == 2 {
            vals.push(0.0); // the floor
        }
        vals.extend(
            groups
                .iter()
                .flat_map(|g| &g.paths)
                .flat_map(|p| p.iter().map(|q| q[k])),
        );
        let (a, b) = finite_range(vals).unwrap_or((0.0, 1.0));
        let (a, b) = if b - a < 1e-9 {
            (a - 0.5, b + 0.5)
        } else {
            (a, b)
        };
        let pad = (0.04 * (b - a)).max(0.05);
        (a - pad, b + pad)
    };
    let mut h_range = axis_range(h);
    let mut v_range = axis_range(v);
    let dh = h_range.1 - h_range.0;
    let dv = v_range.1 - v_range.0;
    let mut plot_w = (HALF_W - Y_LAB - 2 * MARGIN) as f64;
    let mut plot_h = plot_w * dv / dh;
    if !plot_h.is_finite() {
        plot_h = MIN_PLOT_H as f64;
    } else if plot_h > MAX_PLOT_H as f64 {
        plot_h = MAX_PLOT_H as f64;
        plot_w = plot_h * dh / dv;
        if plot_w < MIN_PLOT_W as f64 {
            // Keep the scale equal by showing more of the horizontal axis.
            let extra = (MIN_PLOT_W as f64 * dv / plot_h - dh) / 2.0;
            h_range = (h_range.0 - extra, h_range.1 + extra);
            plot_w = MIN_PLOT_W as f64;
        }
    } else if plot_h < MIN_PLOT_H as f64 {
        // Keep the scale equal by showing more of the vertical axis (above the floor in the
        // side view, on both sides in the top view).
        let extra = MIN_PLOT_H as f64 * dh / plot_w - dv;
        v_range = match view {
            View::Top => (v_range.0 - extra / 2.0, v_range.1 + extra / 2.0),
            View::Side => (v_range.0, v_range.1 + extra),
        };
        plot_h = MIN_PLOT_H as f64;
    }
    ViewLayout {
        view,
        h_range,
        v_range,
        plot_w: plot_w.round() as u32,
        plot_h: plot_h.round() as u32,
    }
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Fills the part of `ring` inside `rect`.
fn fill_ring(chart: &mut Chart<'_, '_>, rect: Rect, ring: &[Pt], style: ShapeStyle) -> Result<()> {
    let poly = clip_polygon(ring, rect);
    if poly.len() >= 3 {
        chart
            .draw_series(std::iter::once(Polygon::new(poly, style)))
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Draws the part of `ring`'s outline inside `rect`, solid or dashed.
fn outline_ring(
    chart: &mut Chart<'_, '_>,
    rect: Rect,
    ring: &[Pt],
    style: ShapeStyle,
    dashed: bool,
) -> Result<()> {
    for piece in clip_ring_outline(ring, rect) {
        if dashed {
            chart
                .draw_series(DashedLineSeries::new(piece, 6, 4, style))
                .map_err(plot_err)?;
        } else {
            chart
                .draw_series(std::iter::once(PathElement::new(piece, style)))
                .map_err(plot_err)?;
        }
    }
    Ok(())
}

/// Draws one projection with its obstacles, zones, markers and paths into `area`.
fn draw_view(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    lay: &ViewLayout,
    world: &TrajWorld,
    groups: &[TrajGroup],
    total_plot_h: u32,
    legend: bool,
) -> Result<()> {
    let (h, v) = lay.view.axes();
    let (area_w, area_h) = area.dim_in_pixel();
    let extra_w = area_w.saturating_sub(Y_LAB + 2 * MARGIN + lay.plot_w);
    let extra_h = total_plot_h.saturating_sub(lay.plot_h);
    let top = MARGIN + CAPTION_H + extra_h / 2;
    let bottom = area_h.saturating_sub(top + lay.plot_h + X_LAB);
    let left = MARGIN + extra_w / 2;
    let right = extra_w - extra_w / 2 + MARGIN;

    let (caption, h_name, v_name) = match lay.view {
        View::Top => ("top view (x–y)", "x [m]", "y [m]"),
        View::Side => ("side view (x–z)", "x [m]", "z [m]"),
    };
    area.draw(&Text::new(
        caption,
        ((left + Y_LAB + lay.plot_w / 2) as i32, (top - 8) as i32),
        (FONT, 18)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Bottom)),
    ))
    .map_err(plot_err)?;

    let mut chart = ChartBuilder::on(area)
        .margin_top(top)
        .margin_bottom(bottom)
        .margin_left(left)
        .margin_right(right)
        .x_label_area_size(X_LAB)
        .y_label_area_size(Y_LAB)
        .build_cartesian_2d(lay.h_range.0..lay.h_range.1, lay.v_range.0..lay.v_range.1)
        .map_err(plot_err)?;
    let h_span = lay.h_range.1 - lay.h_range.0;
    let v_span = lay.v_range.1 - lay.v_range.0;
    chart
        .configure_mesh()
        .light_line_style(BLACK.mix(0.03))
        .bold_line_style(BLACK.mix(0.1))
        .x_desc(h_name)
        .y_desc(v_name)
        .axis_desc_style((FONT, 15))
        .label_style((FONT, 13))
        .x_label_formatter(&|x| fmt_value(*x, h_span))
        .y_label_formatter(&|y| fmt_value(*y, v_span))
        .draw()
        .map_err(plot_err)?;

    let rect: Rect = (
        (lay.h_range.0, lay.v_range.0),
        (lay.h_range.1, lay.v_range.1),
    );
    // Floor (side view): shade below z = 0 and draw the floor line.
    if lay.view == View::Side && lay.v_range.0 < 0.0 && lay.v_range.1 > 0.0 {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(lay.h_range.0, lay.v_range.0), (lay.h_range.1, 0.0)],
                FLOOR.mix(0.15).filled(),
            )))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(lay.h_range.0, 0.0), (lay.h_range.1, 0.0)],
                FLOOR.stroke_width(2),
            )))
            .map_err(plot_err)?;
    }
    // Arena bounds.
    let (b0, b1) = world.bounds;
    if [b0[h], b0[v], b1[h], b1[v]].iter().all(|x| x.is_finite()) {
        let ring = rounded_rect_pts((b0[h], b0[v]), (b1[h], b1[v]), 0.0);
        outline_ring(
            &mut chart,
            rect,
            &ring,
            BLACK.mix(0.35).stroke_width(1),
            false,
        )?;
    }
    // Unsafe zones, then obstacles on top.
    let d = world.safe_distance.max(0.0);
    if d > 0.0 {
        for o in &world.obstacles {
            let ring = project(o, lay.view, d);
            fill_ring(&mut chart, rect, &ring, UNSAFE.mix(0.08).filled())?;
            outline_ring(
                &mut chart,
                rect,
                &ring,
                UNSAFE.mix(0.85).stroke_width(1),
                true,
            )?;
        }
    }
    for o in &world.obstacles {
        let ring = project(o, lay.view, 0.0);
        fill_ring(&mut chart, rect, &ring, OBSTACLE.mix(0.6).filled())?;
        outline_ring(
            &mut chart,
            rect,
            &ring,
            BLACK.mix(0.8).stroke_width(1),
            false,
        )?;
    }
    // Goal region.
    let goal = (world.goal[h], world.goal[v]);
    if world.goal_radius > 0.0 {
        let ring = circle_pts(goal, world.goal_radius);
        fill_ring(&mut chart, rect, &ring, GOAL.mix(0.12).filled())?;
        outline_ring(
            &mut chart,
            rect,
            &ring,
            GOAL.mix(0.9).stroke_width(1),
            false,
        )?;
    }

    // Paths.
    for (gi, g) in groups.iter().enumerate() {
        let colour = palette(gi);
        let style = colour.mix(0.55).stroke_width(2);
        for p in &g.paths {
            let ok = |j: usize| p[j][h].is_finite() && p[j][v].is_finite();
            for r in runs(p.len(), ok) {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        r.map(|j| (p[j][h], p[j][v])).collect::<Vec<_>>(),
                        style,
                    )))
                    .map_err(plot_err)?;
            }
        }
        if legend && !g.label.is_empty() {
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                .map_err(plot_err)?
                .label(g.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2))
                });
        }
    }
    // Markers last so paths do not hide them.
    let start = (world.start[h], world.start[v]);
    let anno = chart
        .draw_series(std::iter::once(TriangleMarker::new(
            start,
            7,
            BLACK.filled(),
        )))
        .map_err(plot_err)?;
    if legend {
        anno.label("start")
            .legend(|(x, y)| TriangleMarker::new((x + 11, y), 6, BLACK.filled()));
    }
    let anno = chart
        .draw_series(std::iter::once(Cross::new(goal, 6, GOAL.stroke_width(3))))
        .map_err(plot_err)?;
    if legend {
        let r = world.goal_radius;
        anno.label(format!("goal (radius {r} m)")).legend(|(x, y)| {
            EmptyElement::at((x + 11, y))
                + Circle::new((0, 0), 7, GOAL.mix(0.9).stroke_width(1))
                + Cross::new((0, 0), 4, GOAL.stroke_width(2))
        });
    }
    if legend && !world.obstacles.is_empty() {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(plot_err)?
            .label("obstacle")
            .legend(|(x, y)| {
                Rectangle::new(
                    [(x + 4, y - 6), (x + 18, y + 6)],
                    OBSTACLE.mix(0.6).filled(),
                )
            });
        if d > 0.0 {
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                .map_err(plot_err)?
                .label(format!("unsafe zone (+{d} m)"))
                .legend(|(x, y)| {
                    EmptyElement::at((x, y))
                        + Rectangle::new([(1, -7), (21, 7)], UNSAFE.mix(0.08).filled())
                        + PathElement::new(vec![(1, -7), (7, -7)], UNSAFE.stroke_width(1))
                        + PathElement::new(vec![(11, -7), (17, -7)], UNSAFE.stroke_width(1))
                        + PathElement::new(vec![(1, 7), (7, 7)], UNSAFE.stroke_width(1))
                        + PathElement::new(vec![(11, 7), (17, 7)], UNSAFE.stroke_width(1))
                });
        }
    }
    if legend {
        let norm = |p: Pt| {
            (
                (p.0 - lay.h_range.0) / (lay.h_range.1 - lay.h_range.0),
                (p.1 - lay.v_range.0) / (lay.v_range.1 - lay.v_range.0),
            )
        };
        let mut pts: Vec<Pt> = groups
            .iter()
            .flat_map(|g| &g.paths)
            .flat_map(|p| p.iter().map(|q| norm((q[h], q[v]))))
            .collect();
        for o in &world.obstacles {
            pts.extend(project(o, lay.view, d).into_iter().map(norm));
        }
        pts.extend(
            [norm(start), norm(goal)]
                .iter()
                .flat_map(|p| std::iter::repeat_n(*p, 50)),
        );
        chart
            .configure_series_labels()
            .position(legend_corner(&pts))
            .margin(8)
            .legend_area_size(26)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 13))
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Flown trajectories as an SVG string: top view (x–y) and side view (x–z) side by side, each
/// with equal scale on both axes. Obstacles are filled shapes (sphere: circle in both views;
/// box: rectangle; vertical cylinder: circle from above, rectangle from the floor to its height
/// from the side); the unsafe zone (points within `safe_distance` of an obstacle's surface: the
/// obstacle inflated by it, with rounded corners for boxes and cylinders' side view) is a light
/// fill with a dashed outline; the start is a triangle, the goal a cross with its radius circle;
/// each group's paths are semi-transparent polylines in the group's colour; the side view shows
/// the floor (z = 0). The views cover the arena bounds, start, goal and all finite path points;
/// obstacles are clipped to them.
pub fn trajectory_groups_svg_string(
    title: &str,
    world: &TrajWorld,
    groups: &[TrajGroup],
) -> Result<String> {
    let top = layout(View::Top, world, groups);
    let side = layout(View::Side, world, groups);
    let plot_h = top.plot_h.max(side.plot_h);
    let title_h = if title.is_empty() { 0 } else { 40 };
    let height = title_h + MARGIN + CAPTION_H + plot_h + X_LAB + MARGIN;
    render_svg((2 * HALF_W, height), |root| {
        let body = if title.is_empty() {
            root.clone()
        } else {
            root.titled(title, (FONT, 22)).map_err(plot_err)?
        };
        let (left, right) = body.split_horizontally(HALF_W);
        draw_view(&left, &top, world, groups, plot_h, true)?;
        draw_view(&right, &side, world, groups, plot_h, false)?;
        Ok(())
    })
}

/// [`trajectory_groups_svg_string`] written to `path` (atomically).
pub fn trajectory_groups_svg(
    path: &Path,
    title: &str,
    world: &TrajWorld,
    groups: &[TrajGroup],
) -> Result<()> {
    write_atomic(path, &trajectory_groups_svg_string(title, world, groups)?)
}

/// [`trajectory_groups_svg_string`] with one group of paths labelled "flown paths (N)".
pub fn trajectories_svg_string(
    title: &str,
    world: &TrajWorld,
    trajs: &[Vec<[f64; 3]>],
) -> Result<String> {
    let group = TrajGroup {
        label: format!("flown paths ({})", trajs.len()),
        paths: trajs.to_vec(),
    };
    trajectory_groups_svg_string(title, world, std::slice::from_ref(&group))
}

/// [`trajectories_svg_string`] written to `path` (atomically).
pub fn trajectories_svg(
    path: &Path,
    title: &str,
    world: &TrajWorld,
    trajs: &[Vec<[f64; 3]>],
) -> Result<()> {
    write_atomic(path, &trajectories_svg_string(title, world, trajs)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(label: &str, n: usize, offset: f64) -> Series {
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

    fn is_svg(s: &str) -> bool {
        s.starts_with("<svg") && s.trim_end().ends_with("</svg>")
    }

    /// Number of `<tag` elements whose attributes contain all of `attrs`.
    fn count(svg: &str, tag: &str, attrs: &[&str]) -> usize {
        svg.split('<')
            .filter(|e| e.starts_with(tag) && attrs.iter().all(|a| e.contains(a)))
            .count()
    }

    const BLUE_HEX: &str = "stroke=\"#1F77B4\"";
    const ORANGE_HEX: &str = "stroke=\"#FF7F0E\"";

    #[test]
    fn learning_curves_have_lines_bands_legend_and_limit() {
        let s = [series("PPO", 20, 0.0), series("CPPO", 20, 0.5)];
        let svg =
            learning_curves_svg_string("Cost", "cost / step", &s, Some((0.3, "limit d = 0.3")))
                .unwrap();
        assert!(is_svg(&svg));
        for label in [
            "PPO",
            "CPPO",
            "limit d = 0.3",
            "Cost",
            "cost / step",
            STEPS_LABEL,
        ] {
            assert!(svg.contains(label), "{label} missing");
        }
        // One line + one legend symbol per variant.
        assert_eq!(count(&svg, "polyline", &[BLUE_HEX]), 2);
        assert_eq!(count(&svg, "polyline", &[ORANGE_HEX]), 2);
        // One band each.
        assert_eq!(count(&svg, "polygon", &["fill=\"#1F77B4\""]), 1);
        assert_eq!(count(&svg, "polygon", &["fill=\"#FF7F0E\""]), 1);
    }

    #[test]
    fn learning_curves_split_at_nan_and_survive_degenerate_data() {
        let mut a = series("A", 10, 0.0);
        a.mean[4] = f64::NAN;
        a.lo[7] = f64::INFINITY;
        let svg = learning_curves_svg_string("t", "y", &[a], None).unwrap();
        assert!(is_svg(&svg));
        assert_eq!(count(&svg, "polyline", &[BLUE_HEX]), 2 + 1); // 2 pieces + legend
        assert_eq!(count(&svg, "polygon", &["fill=\"#1F77B4\""]), 2);

        let constant = Series {
            label: "const".into(),
            x: vec![0.0, 1.0, 2.0],
            mean: vec![0.0; 3],
            lo: vec![0.0; 3],
            hi: vec![0.0; 3],
        };
        let all_nan = Series {
            label: "nan".into(),
            x: vec![f64::NAN; 3],
            mean: vec![f64::NAN; 3],
            lo: vec![],
            hi: vec![],
        };
        let single = Series {
            label: "one".into(),
            x: vec![5.0],
            mean: vec![2.0],
            lo: vec![1.0, 3.0],
            hi: vec![],
        };
        for s in [
            vec![],
            vec![Series::default()],
            vec![constant, all_nan, single],
        ] {
            let svg = learning_curves_svg_string("", "", &s, Some((f64::NAN, "x"))).unwrap();
            assert!(is_svg(&svg));
        }
    }

    #[test]
    fn panel_keeps_colours_per_variant() {
        let p = |title: &str, s: Vec<Series>, hline| Panel {
            title: title.into(),
            y_label: "y".into(),
            series: s,
            hline,
        };
        let panels = vec![
            p(
                "reward",
                vec![series("PPO", 5, 0.0), series("CPPO", 5, 1.0)],
                None,
            ),
            p(
                "cost",
                vec![series("PPO", 5, 0.0), series("CPPO", 5, 1.0)],
                Some((0.2, "limit".to_string())),
            ),
            p(
                "goal",
                vec![series("PPO", 5, 0.0), series("CPPO", 5, 1.0)],
                None,
            ),
            p("lambda", vec![series("CPPO", 5, 0.0)], None),
        ];
        let svg = panel_svg_string("PPO vs CPPO", &panels).unwrap();
        assert!(is_svg(&svg));
        for t in ["reward", "cost", "goal", "lambda", "limit", "PPO vs CPPO"] {
            assert!(svg.contains(t));
        }
        assert_eq!(count(&svg, "polyline", &[BLUE_HEX]), 6);
        assert_eq!(count(&svg, "polyline", &[ORANGE_HEX]), 8);
        assert!(is_svg(&panel_svg_string("", &[]).unwrap()));
    }

    fn world() -> TrajWorld {
        TrajWorld {
            obstacles: vec![
                ObstacleShape::Sphere {
                    center: [1.0, 0.0, 1.0],
                    radius: 0.2,
                },
                ObstacleShape::Box {
                    center: [-0.8, 0.6, 0.5],
                    half_extents: [0.2, 0.3, 0.5],
                },
                ObstacleShape::Cylinder {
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
        }
    }

    fn climb(dx: f64) -> Vec<[f64; 3]> {
        (0..30)
            .map(|i| {
                let t = i as f64 / 29.0;
                [dx * t, 0.0, 0.1 + t]
            })
            .collect()
    }

    #[test]
    fn trajectories_draw_every_path_in_both_views() {
        let mut trajs = vec![climb(0.3), climb(-0.3), climb(0.0)];
        trajs[2][10] = [f64::NAN; 3]; // splits into two pieces
        let svg = trajectories_svg_string("eval", &world(), &trajs).unwrap();
        assert!(is_svg(&svg));
        for t in [
            "top view",
            "side view",
            "flown paths (3)",
            "start",
            "goal",
            "obstacle",
            "unsafe zone",
        ] {
            assert!(svg.contains(t), "{t} missing");
        }
        let paths = count(&svg, "polyline", &[BLUE_HEX, "opacity=\"0.55\""]);
        assert_eq!(paths, 2 * 4);
        // Obstacles: filled in both views.
        assert_eq!(count(&svg, "polygon", &["fill=\"#555555\""]), 6);
    }

    #[test]
    fn trajectory_groups_and_degenerate_worlds() {
        let groups = vec![
            TrajGroup {
                label: "PPO".into(),
                paths: vec![climb(0.5)],
            },
            TrajGroup {
                label: "CPPO".into(),
                paths: vec![climb(-0.5), climb(-0.2)],
            },
        ];
        let svg = trajectory_groups_svg_string("", &world(), &groups).unwrap();
        assert!(svg.contains(">\nPPO") || svg.contains("PPO"));
        assert_eq!(
            count(&svg, "polyline", &[ORANGE_HEX, "opacity=\"0.55\""]),
            4
        );

        let empty = TrajWorld {
            obstacles: vec![],
            safe_distance: 0.0,
            start: [0.0; 3],
            goal: [0.0; 3],
            goal_radius: 0.0,
            bounds: ([0.0; 3], [0.0; 3]),
        };
        assert!(is_svg(&trajectories_svg_string("", &empty, &[]).unwrap()));
        let broken = TrajWorld {
            obstacles: vec![ObstacleShape::Sphere {
                center: [f64::NAN; 3],
                radius: f64::NAN,
            }],
            safe_distance: f64::NAN,
            start: [f64::NAN; 3],
            goal: [f64::INFINITY; 3],
            goal_radius: f64::NAN,
            bounds: ([f64::NAN; 3], [f64::NAN; 3]),
        };
        let trajs = vec![vec![], vec![[f64::NAN; 3]], vec![[1e3, -1e3, 5.0]]];
        assert!(is_svg(
            &trajectories_svg_string("", &broken, &trajs).unwrap()
        ));
        // A flat, wide world and a tall, narrow one keep equal scales without panicking.
        let mut flat = world();
        flat.bounds = ([-20.0, -1.0, 0.0], [20.0, 1.0, 0.5]);
        assert!(is_svg(
            &trajectories_svg_string("", &flat, &[climb(3.0)]).unwrap()
        ));
        let mut tall = world();
        tall.bounds = ([-0.5, -0.5, 0.0], [0.5, 0.5, 30.0]);
        assert!(is_svg(
            &trajectories_svg_string("", &tall, &[climb(0.1)]).unwrap()
        ));
    }

    #[test]
    fn clipping_geometry() {
        let rect = ((0.0, 0.0), (1.0, 1.0));
        // A square overlapping the right edge is cut to the inside part.
        let poly = clip_polygon(&[(0.5, 0.2), (1.5, 0.2), (1.5, 0.8), (0.5, 0.8)], rect);
        assert!(poly.iter().all(|p| p.0 <= 1.0 + 1e-12));
        assert_eq!(poly.len(), 4);
        assert!(clip_polygon(&[(2.0, 2.0), (3.0, 2.0), (3.0, 3.0)], rect).is_empty());
        assert_eq!(
            clip_segment((-1.0, 0.5), (2.0, 0.5), rect),
            Some(((0.0, 0.5), (1.0, 0.5)))
        );
        assert_eq!(clip_segment((-1.0, 2.0), (2.0, 2.0), rect), None);
        // A circle fully inside stays one closed outline piece.
        let ring = circle_pts((0.5, 0.5), 0.2);
        let pieces = clip_ring_outline(&ring, rect);
        assert_eq!(pieces.len(), 1);
        assert_eq!(pieces[0].len(), ring.len() + 1);
        // A circle across a corner gives one piece.
        let pieces = clip_ring_outline(&circle_pts((1.0, 1.0), 0.3), rect);
        assert_eq!(pieces.len(), 1);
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
