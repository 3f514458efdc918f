//! Reward–cost trade-off of a comparison: one point per seed and variant (goal rate or return
//! against the evaluated episode cost), the variant's mean over seeds as a larger marker, and
//! the cost limit as a vertical line. Points up and to the left are better; the limit splits
//! the feasible (left) from the infeasible side.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use super::{
    finite_range, fmt_value, nice_range, palette, plot_err, render_svg, write_atomic, FONT,
};

/// One evaluated run.
#[derive(Debug, Clone, PartialEq)]
pub struct TradeoffPoint {
    /// Variant (method).
    pub variant: String,
    /// Mean evaluated episode cost (x).
    pub cost: f64,
    /// Goal rate or return (y).
    pub value: f64,
}

/// One panel: its title, y-axis label and points.
#[derive(Debug, Clone, PartialEq)]
pub struct TradeoffPanel {
    /// Panel title.
    pub title: String,
    /// y-axis label.
    pub y_label: String,
    /// Points, per seed.
    pub points: Vec<TradeoffPoint>,
}

/// The figure as an SVG string: panels side by side, variants coloured in the order of
/// `variants`, the limit `limit` (cost per episode) drawn in every panel.
pub fn tradeoff_svg_string(
    title: &str,
    variants: &[String],
    limit: f64,
    panels: &[TradeoffPanel],
) -> Result<String> {
    let cols = panels.len().max(1);
    let (width, height) = (620 * cols as u32, 500);
    let colour = |v: &str| palette(variants.iter().position(|x| x == v).unwrap_or(0));
    render_svg((width, height), |root| {
        let body = root.titled(title, (FONT, 22)).map_err(plot_err)?;
        let areas = body.split_evenly((1, cols));
        for (panel, area) in panels.iter().zip(&areas) {
            let xs = panel.points.iter().map(|p| p.cost).chain([limit, 0.0]);
            let x_range = nice_range(finite_range(xs), 0.05);
            let y_range = nice_range(finite_range(panel.points.iter().map(|p| p.value)), 0.08);
            let (x_span, y_span) = (x_range.1 - x_range.0, y_range.1 - y_range.0);
            let mut chart = ChartBuilder::on(area)
                .margin(14)
                .caption(&panel.title, (FONT, 18))
                .x_label_area_size(42)
                .y_label_area_size(64)
                .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
                .map_err(plot_err)?;
            chart
                .configure_mesh()
                .light_line_style(BLACK.mix(0.04))
                .bold_line_style(BLACK.mix(0.12))
                .x_desc("evaluated cost per episode")
                .y_desc(panel.y_label.as_str())
                .axis_desc_style((FONT, 15))
                .label_style((FONT, 13))
                .x_label_formatter(&|v| fmt_value(*v, x_span))
                .y_label_formatter(&|v| fmt_value(*v, y_span))
                .draw()
                .map_err(plot_err)?;
            chart
                .draw_series(LineSeries::new(
                    [(limit, y_range.0), (limit, y_range.1)],
                    BLACK.stroke_width(2),
                ))
                .map_err(plot_err)?
                .label(format!("limit {limit}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.stroke_width(2)));
            for v in variants {
                let c = colour(v);
                let pts: Vec<(f64, f64)> = panel
                    .points
                    .iter()
                    .filter(|p| &p.variant == v && p.cost.is_finite() && p.value.is_finite())
                    .map(|p| (p.cost, p.value))
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.mix(0.55).filled())))
                    .map_err(plot_err)?
                    .label(v.as_str())
                    .legend(move |(x, y)| Circle::new((x + 9, y), 5, c.filled()));
                let n = pts.len() as f64;
                let mean = (
                    pts.iter().map(|p| p.0).sum::<f64>() / n,
                    pts.iter().map(|p| p.1).sum::<f64>() / n,
                );
                chart
                    .draw_series([
                        Cross::new(mean, 9, c.stroke_width(3)),
                        Cross::new(mean, 9, c.stroke_width(3)),
                    ])
                    .map_err(plot_err)?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .label_font((FONT, 13))
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(plot_err)?;
        }
        Ok(())
    })
}

/// [`tradeoff_svg_string`] written to `path` (atomically).
pub fn tradeoff_svg(
    path: &Path,
    title: &str,
    variants: &[String],
    limit: f64,
    panels: &[TradeoffPanel],
) -> Result<()> {
    write_atomic(path, &tradeoff_svg_string(title, variants, limit, panels)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The trimmed contents of every `<text>` element, in document order.
    fn text_elements(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|element| {
                let body = &element[element.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .collect()
    }

    #[test]
    fn tradeoff_has_a_point_per_seed_and_the_limit() {
        let p = |variant: &str, cost: f64, value: f64| TradeoffPoint {
            variant: variant.into(),
            cost,
            value,
        };
        let panel = TradeoffPanel {
            title: "goal".into(),
            y_label: "goal rate".into(),
            points: vec![
                p("ppo", 17.0, 1.0),
                p("ppo", 16.0, 0.97),
                p("cppo", 2.0, 0.9),
                p("cppo", f64::NAN, 0.5),
            ],
        };
        let variants = vec!["ppo".to_string(), "cppo".to_string()];
        let svg = tradeoff_svg_string("t", &variants, 5.0, &[panel]).unwrap();
        assert!(svg.starts_with("<svg") || svg.contains("<svg"));
        // The legend entries are whole <text> elements, in legend order (limit, then the
        // variants as given). plotters-svg writes an element's text on its own line
        // (`<text …>\nppo\n</text>`), so compare the trimmed contents, not `>ppo<`.
        let texts = text_elements(&svg);
        let at = |label: &str| texts.iter().position(|t| t == label);
        let (limit, ppo, cppo) = (at("limit 5"), at("ppo"), at("cppo"));
        assert!(
            limit.is_some() && ppo.is_some() && cppo.is_some(),
            "legend labels missing: {texts:?}"
        );
        assert!(limit < ppo && ppo < cppo, "legend order: {texts:?}");
        // 3 finite seeds + 2 legend markers.
        assert_eq!(svg.matches("<circle").count(), 5, "{svg}");
    }
}
