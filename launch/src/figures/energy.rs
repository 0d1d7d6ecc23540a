//! The energy ledger of each mode: storage, supplied, dissipated and injected.

use super::*;

/// The energy ledger over time.
pub(super) fn energy<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    data: &[ModeData],
    summary: &RunSummary,
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let names = [
        "H_s",
        "supplied",
        "dissipated",
        "injected",
        "passivity margin (storage(0) + supplied)",
    ];
    let colors = [
        BLUE,
        RGBColor(230, 120, 0),
        RGBColor(120, 0, 160),
        RGBColor(200, 30, 30),
        BLACK,
    ];
    let curves = |d: &ModeData| -> Vec<Curve> {
        // The margin's storage counts the tanks in guarded mode: H_s(0) + Σ T_i(0).
        let h0 = summary.modes.get(&d.mode).map_or(0.0, |m| {
            m.energy.h0 + m.energy.tanks.map_or(0.0, |t| t.initial)
        });
        (0..5)
            .map(|q| {
                d.energy
                    .iter()
                    .map(|r| (r[0], if q == 4 { h0 + r[2] } else { r[q + 1] }))
                    .collect()
            })
            .collect()
    };
    let all: Vec<(Mode, Vec<Curve>)> = data.iter().map(|d| (d.mode, curves(d))).collect();
    let (lo, hi) = all
        .iter()
        .flat_map(|(_, c)| c.iter().flatten())
        .fold((0.0f64, 1.0f64), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let (lo, hi) = axis::padded(lo, hi, 0.05);
    let ts = axis::linear("time", 0.0, s.duration)?;
    let energies = axis::linear("energy", lo, hi)?;
    let mut chart = frame(root, title(s, "energy ledger", &modes_label(data)))
        .build_cartesian_2d(ts, energies)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("energy [J]")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    for (mode, curves) in all {
        for (q, pts) in curves.into_iter().enumerate() {
            let style = colors[q].stroke_width(2);
            let label = format!("{} ({mode})", names[q]);
            let anno = match mode {
                Mode::Nominal => chart.draw_series(DashedLineSeries::new(pts, 8, 5, style)),
                Mode::Guarded => chart.draw_series(DashedLineSeries::new(pts, 2, 4, style)),
                Mode::Tunable => chart.draw_series(LineSeries::new(pts, style)),
            }
            .map_err(draw_err)?;
            anno.label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::MiddleRight)
        .draw()
        .map_err(draw_err)
}
