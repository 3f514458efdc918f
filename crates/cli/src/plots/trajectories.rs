//! Flown trajectories among the obstacles: a top view (x–y) and a side view (x–z) side by side,
//! each with equal scale on both axes.

use std::path::Path;

use anyhow::Result;
use cppo_env::Obstacle;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::geometry::{
    circle_pts, clip_polygon, clip_ring_outline, project, rounded_rect_pts, Pt, Rect, View,
};
use super::{finite_range, fmt_value, legend_corner, palette, plot_err, render_svg, runs};
use super::{write_atomic, FONT};

/// What the trajectory plot needs to know about a world.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajWorld {
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Cost zone margin: points closer than this to an obstacle's surface are unsafe (drawn as
    /// the obstacle inflated by this distance, dashed).
    pub safe_distance: f64,
    /// Start position.
    pub start: [f64; 3],
    /// Goal position.
    pub goal: [f64; 3],
    /// Radius of the goal region.
    pub goal_radius: f64,
    /// Box drawn as a grey outline, `(min corner, max corner)`; the views show at least this
    /// box.
    pub bounds: ([f64; 3], [f64; 3]),
    /// Legend entry of the grey outline, saying what the box is (empty: no entry).
    pub bounds_label: String,
}

impl TrajWorld {
    /// The unsafe-zone margin as drawn: `safe_distance`, or 0 if it is negative or NaN.
    fn zone_margin(&self) -> f64 {
        self.safe_distance.max(0.0)
    }
}

/// A set of flown paths drawn in one colour with one legend entry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrajGroup {
    /// Legend label (e.g. `"CPPO (deterministic)"`).
    pub label: String,
    /// Paths, each a sequence of positions.
    pub paths: Vec<Vec<[f64; 3]>>,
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

impl ViewLayout {
    /// The plotted data rectangle, which shapes are clipped to.
    fn rect(&self) -> Rect {
        (
            (self.h_range.0, self.v_range.0),
            (self.h_range.1, self.v_range.1),
        )
    }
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

/// Draws one projection into `area`: frame and axes, the world (floor, bounds, unsafe zones,
/// obstacles, goal region), the paths, the start and goal markers, and (in one view) the legend.
/// The order is the painting order: later parts are drawn on top.
fn draw_view(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    lay: &ViewLayout,
    world: &TrajWorld,
    groups: &[TrajGroup],
    total_plot_h: u32,
    legend: bool,
) -> Result<()> {
    let mut chart = view_chart(area, lay, total_plot_h)?;
    draw_world(&mut chart, lay, world)?;
    draw_paths(&mut chart, lay, groups, legend)?;
    draw_markers(&mut chart, lay, world, legend)?;
    if legend {
        draw_legend(&mut chart, lay, world, groups)?;
    }
    Ok(())
}

/// The view's caption and its chart with axes and grid, placed so that both views share one
/// plot height (`total_plot_h`) and are centred in their halves.
fn view_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    lay: &ViewLayout,
    total_plot_h: u32,
) -> Result<Chart<'a, 'b>> {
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
    Ok(chart)
}

/// The world behind the paths: floor (side view), arena bounds, unsafe zones, obstacles on top
/// of them, and the goal region — each clipped to the view.
fn draw_world(chart: &mut Chart<'_, '_>, lay: &ViewLayout, world: &TrajWorld) -> Result<()> {
    let (h, v) = lay.view.axes();
    let rect = lay.rect();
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
        outline_ring(chart, rect, &ring, BLACK.mix(0.35).stroke_width(1), false)?;
    }
    // Unsafe zones, then obstacles on top.
    let zone = world.zone_margin();
    if zone > 0.0 {
        for o in &world.obstacles {
            let ring = project(o, lay.view, zone);
            fill_ring(chart, rect, &ring, UNSAFE.mix(0.08).filled())?;
            outline_ring(chart, rect, &ring, UNSAFE.mix(0.85).stroke_width(1), true)?;
        }
    }
    for o in &world.obstacles {
        let ring = project(o, lay.view, 0.0);
        fill_ring(chart, rect, &ring, OBSTACLE.mix(0.6).filled())?;
        outline_ring(chart, rect, &ring, BLACK.mix(0.8).stroke_width(1), false)?;
    }
    // Goal region.
    if world.goal_radius > 0.0 {
        let ring = circle_pts(lay.view.point(world.goal), world.goal_radius);
        fill_ring(chart, rect, &ring, GOAL.mix(0.12).filled())?;
        outline_ring(chart, rect, &ring, GOAL.mix(0.9).stroke_width(1), false)?;
    }
    Ok(())
}

/// Each group's paths in its palette colour, split where a point is not finite; with `legend`,
/// one legend entry per labelled group.
fn draw_paths(
    chart: &mut Chart<'_, '_>,
    lay: &ViewLayout,
    groups: &[TrajGroup],
    legend: bool,
) -> Result<()> {
    let (h, v) = lay.view.axes();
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
    Ok(())
}

/// Start (triangle) and goal (cross) markers, drawn last so paths do not hide them; with
/// `legend`, their legend entries and those of the obstacles and unsafe zones.
fn draw_markers<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    lay: &ViewLayout,
    world: &TrajWorld,
    legend: bool,
) -> Result<()> {
    let anno = chart
        .draw_series(std::iter::once(TriangleMarker::new(
            lay.view.point(world.start),
            7,
            BLACK.filled(),
        )))
        .map_err(plot_err)?;
    if legend {
        anno.label("start")
            .legend(|(x, y)| TriangleMarker::new((x + 11, y), 6, BLACK.filled()));
    }
    let goal = lay.view.point(world.goal);
    let anno = chart
        .draw_series(std::iter::once(Cross::new(goal, 6, GOAL.stroke_width(3))))
        .map_err(plot_err)?;
    if !legend {
        return Ok(());
    }
    let r = world.goal_radius;
    anno.label(format!("goal (radius {r} m)")).legend(|(x, y)| {
        EmptyElement::at((x + 11, y))
            + Circle::new((0, 0), 7, GOAL.mix(0.9).stroke_width(1))
            + Cross::new((0, 0), 4, GOAL.stroke_width(2))
    });
    if !world.bounds_label.is_empty() {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(plot_err)?
            .label(world.bounds_label.clone())
            .legend(|(x, y)| {
                Rectangle::new(
                    [(x + 4, y - 6), (x + 18, y + 6)],
                    BLACK.mix(0.35).stroke_width(1),
                )
            });
    }
    if world.obstacles.is_empty() {
        return Ok(());
    }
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
    let zone = world.zone_margin();
    if zone > 0.0 {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(plot_err)?
            .label(format!("unsafe zone (+{zone} m)"))
            .legend(|(x, y)| {
                EmptyElement::at((x, y))
                    + Rectangle::new([(1, -7), (21, 7)], UNSAFE.mix(0.08).filled())
                    + PathElement::new(vec![(1, -7), (7, -7)], UNSAFE.stroke_width(1))
                    + PathElement::new(vec![(11, -7), (17, -7)], UNSAFE.stroke_width(1))
                    + PathElement::new(vec![(1, 7), (7, 7)], UNSAFE.stroke_width(1))
                    + PathElement::new(vec![(11, 7), (17, 7)], UNSAFE.stroke_width(1))
            });
    }
    Ok(())
}

/// The legend box, in the corner with the fewest path points, zone outlines and markers (the
/// start and goal weigh as 50 points each so the box never hides them).
fn draw_legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    lay: &ViewLayout,
    world: &TrajWorld,
    groups: &[TrajGroup],
) -> Result<()> {
    let (h, v) = lay.view.axes();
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
        pts.extend(
            project(o, lay.view, world.zone_margin())
                .into_iter()
                .map(norm),
        );
    }
    let markers = [world.start, world.goal].map(|p| norm(lay.view.point(p)));
    pts.extend(markers.iter().flat_map(|p| std::iter::repeat_n(*p, 50)));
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
    use super::super::test_support::{climb, count, is_svg, world, BLUE_HEX, ORANGE_HEX};
    use super::*;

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
            bounds_label: String::new(),
        };
        assert!(is_svg(&trajectories_svg_string("", &empty, &[]).unwrap()));
        let broken = TrajWorld {
            obstacles: vec![Obstacle::Sphere {
                center: [f64::NAN; 3],
                radius: f64::NAN,
            }],
            safe_distance: f64::NAN,
            start: [f64::NAN; 3],
            goal: [f64::INFINITY; 3],
            goal_radius: f64::NAN,
            bounds: ([f64::NAN; 3], [f64::NAN; 3]),
            bounds_label: String::new(),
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
}
