//! The cost f(α) of every robot in contact, mode against mode (the paper's Fig. 1a).

use super::*;

/// Fig. 1a: f(α) during contact, nominal red solid, tunable green dashed, log axis.
pub(super) fn cost<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    data: &[ModeData],
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let samples = data.iter().flat_map(|d| d.contacts.iter());
    let (mut t0, mut t1, mut lo, mut hi) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, 0.0f64);
    for &(t, _, _, c) in samples {
        t0 = t0.min(t);
        t1 = t1.max(t);
        hi = hi.max(c);
        if c > 0.0 {
            lo = lo.min(c);
        }
    }
    if !t0.is_finite() {
        (t0, t1, lo, hi) = (0.0, s.duration, 1e-6, 1.0);
    }
    let floor = lo.max(1e-12) / 2.0;
    let ts = axis::linear("time", t0, t1.max(t0 + s.dt))?;
    let costs = axis::log("cost", floor, hi.max(floor * 10.0) * 2.0)?;
    let mut chart = frame(
        root,
        title(s, "cost f(α) during contact", &modes_label(data)),
    )
    .build_cartesian_2d(ts, costs.log_scale())
    .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("cost f = (κ_d Δ − α|S_i|)²  [N²]")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    for d in data {
        let color = mode_color(d.mode);
        let mut by_robot: BTreeMap<usize, Vec<(f64, f64)>> = BTreeMap::new();
        for &(t, r, _, c) in &d.contacts {
            by_robot.entry(r).or_default().push((t, c.max(floor)));
        }
        let mut labelled = false;
        for pts in by_robot.values() {
            for seg in segments(pts, 1.5 * s.dt) {
                let style = color.stroke_width(2);
                let anno = match d.mode {
                    Mode::Tunable => chart.draw_series(DashedLineSeries::new(seg, 8, 5, style)),
                    Mode::Guarded => chart.draw_series(DashedLineSeries::new(seg, 2, 4, style)),
                    Mode::Nominal => chart.draw_series(LineSeries::new(seg, style)),
                }
                .map_err(draw_err)?;
                if !labelled {
                    anno.label(d.mode.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                    });
                    labelled = true;
                }
            }
        }
    }
    legend(&mut chart)
}
