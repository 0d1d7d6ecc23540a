//! Figure 5: the formation seen from above, with the obstacle's shells and the barycentre's path.

use super::*;
use plotters::coord::types::RangedCoordf64;
use std::ops::Range;

fn circle(c: [f64; 3], r: f64) -> Vec<(f64, f64)> {
    (0..=96)
        .map(|k| {
            let a = k as f64 / 96.0 * std::f64::consts::TAU;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

/// Top view (x-y) of the trajectories, with the obstacle and its δ_s and δ_d circles.
pub(super) fn top_view<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    d: &ModeData,
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let o = s.obstacle.unwrap_or([0.0; 3]);
    let (x, y) = extent(s, d, o);
    let mut chart = frame(root, title(s, "trajectories, top view", d.mode.as_str()))
        .y_label_area_size(70)
        .build_cartesian_2d(
            axis::linear("x", x.start, x.end)?,
            axis::linear("y", y.start, y.end)?,
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    paths(&mut chart, d)?;
    obstacle(&mut chart, s, o)?;
    legend(&mut chart)
}

/// The x and y ranges that hold every path and the obstacle's contact circle, at equal scales.
fn extent(s: &Scenario, d: &ModeData, o: [f64; 3]) -> (Range<f64>, Range<f64>) {
    let pts = d.paths.values().flatten().copied().chain([(o[0], o[1])]);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let pad = s.delta_d + 5.0;
    (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let plot_aspect = (SIZE.0 as f64 - 140.0) / (SIZE.1 as f64 - 120.0);
    let (w, h) = (x1 - x0, y1 - y0);
    if w / h < plot_aspect {
        let extra = h * plot_aspect - w;
        (x0, x1) = (x0 - extra / 2.0, x1 + extra / 2.0);
    } else {
        let extra = w / plot_aspect - h;
        (y0, y1) = (y0 - extra / 2.0, y1 + extra / 2.0);
    }
    (x0..x1, y0..y1)
}

type TopChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Every robot's path, one legend entry for all.
fn paths<DB: DrawingBackend>(chart: &mut TopChart<'_, DB>, d: &ModeData) -> Res {
    let path_color = RGBColor(60, 90, 180);
    let mut first = true;
    for p in d.paths.values() {
        let anno = chart
            .draw_series(LineSeries::new(
                p.iter().copied(),
                path_color.mix(0.5).stroke_width(1),
            ))
            .map_err(draw_err)?;
        if first {
            anno.label("robot paths").legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], path_color.stroke_width(2))
            });
            first = false;
        }
    }
    Ok(())
}

/// The obstacle at `o`, its barrier δ_s and its contact distance δ_d.
fn obstacle<DB: DrawingBackend>(chart: &mut TopChart<'_, DB>, s: &Scenario, o: [f64; 3]) -> Res {
    chart
        .draw_series(LineSeries::new(circle(o, s.delta_s), RED.stroke_width(2)))
        .map_err(draw_err)?
        .label(format!("δ_s = {} around the obstacle", s.delta_s))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], RED.stroke_width(2)));
    let orange = RGBColor(240, 150, 0);
    chart
        .draw_series(DashedLineSeries::new(
            circle(o, s.delta_d),
            8,
            5,
            orange.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label(format!("δ_d = {} (contact)", s.delta_d))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], orange.stroke_width(2)));
    chart
        .draw_series(std::iter::once(Cross::new(
            (o[0], o[1]),
            8,
            BLACK.stroke_width(3),
        )))
        .map_err(draw_err)?
        .label("obstacle")
        .legend(|(x, y)| Cross::new((x + 12, y), 6, BLACK.stroke_width(2)));
    Ok(())
}
