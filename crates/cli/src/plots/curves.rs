//! Learning curves: one line per variant with its interval band, and grids of such panels.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{
    finite_range, fmt_steps, fmt_value, legend_corner, nice_range, palette, plot_err, render_svg,
    runs, write_atomic, FONT, STEPS_LABEL,
};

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
    /// Optional second reference line, drawn with shorter dashes, e.g. the multiplier's target
    /// below the limit.
    pub target: Option<(f64, String)>,
}

/// Draws one learning-curve chart into `area`.
fn draw_curves(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: [Option<(f64, &str)>; 2],
    colour_of: &dyn Fn(usize, &str) -> RGBColor,
) -> Result<()> {
    let xs = series.iter().flat_map(|s| s.x.iter().copied());
    let x_range = nice_range(finite_range(xs), 0.0);
    let ys = series
        .iter()
        .flat_map(|s| s.mean.iter().chain(&s.lo).chain(&s.hi).copied())
        .chain(hlines.iter().flatten().map(|h| h.0));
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
    // The first line (e.g. the limit) long-dashed, the second (e.g. the target) short-dashed.
    for (k, (value, label)) in hlines
        .into_iter()
        .enumerate()
        .filter_map(|(k, h)| h.filter(|h| h.0.is_finite()).map(|h| (k, h)))
    {
        let style = BLACK.mix(if k == 0 { 0.75 } else { 0.5 }).stroke_width(2);
        let (dash, gap) = if k == 0 { (9, 6) } else { (3, 4) };
        let anno = chart
            .draw_series(DashedLineSeries::new(
                vec![(x_range.0, value), (x_range.1, value)],
                dash,
                gap,
                style,
            ))
            .map_err(plot_err)?;
        normalised.push(norm(x_range.1, value));
        normalised.push(norm(0.5 * (x_range.0 + x_range.1), value));
        if !label.is_empty() {
            labelled = true;
            anno.label(label.to_string()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (dash, 0)], style)
                    + PathElement::new(vec![(dash + 4, 0), (2 * dash + 4, 0)], style)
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
        draw_curves(root, title, y_label, series, [hline, None], &|i, _| {
            palette(i)
        })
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
                [&panel.hline, &panel.target].map(|h| h.as_ref().map(|(v, l)| (*v, l.as_str()))),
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

#[cfg(test)]
mod tests {
    use super::super::test_support::{count, is_svg, series, BLUE_HEX, ORANGE_HEX};
    use super::*;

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
            target: None,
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
}
