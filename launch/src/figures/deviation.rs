//! The tunable group's barycentre deviation from the nominal one along x, contact periods shaded (Fig. 1b).

use super::*;

/// Contact intervals [t_start, t_end] from the per-tick contact counts.
fn contact_intervals(contacts: &[u32], dt: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, &c) in contacts.iter().enumerate() {
        match (c > 0, start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                out.push((s as f64 * dt, k as f64 * dt));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s as f64 * dt, contacts.len() as f64 * dt));
    }
    out
}

/// Fig. 1b: barycentre deviation along x in percent, tunable against nominal.
pub(super) fn deviation<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    data: &[ModeData],
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let find = |m: Mode| data.iter().find(|d| d.mode == m);
    let (Some(nom), Some(tun)) = (find(Mode::Nominal), find(Mode::Tunable)) else {
        return root
            .draw(&Text::new("needs both modes", (50, 50), ("sans-serif", 24)))
            .map_err(draw_err);
    };
    let series: Vec<(f64, f64)> =
        barycenter_deviation_series(&nom.outcome.barycenter, &tun.outcome.barycenter, s.delta_d)
            .into_iter()
            .map(|(k, pct)| (k as f64 * s.dt, pct))
            .collect();
    let peak = series.iter().map(|p| p.1.abs()).fold(1e-9, f64::max);
    let ts = axis::linear("time", 0.0, s.duration)?;
    let deviations = axis::linear("deviation", -1.1 * peak, 1.1 * peak)?;
    let mut chart = frame(
        root,
        title(s, "barycentre deviation along x", "tunable vs nominal"),
    )
    .build_cartesian_2d(ts, deviations)
    .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("100 (x̄_tun − x̄_nom) / (x̄_nom(t) − x̄_nom(0))  [%]")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(
            contact_intervals(&tun.outcome.contacts, s.dt)
                .into_iter()
                .map(|(a, b)| {
                    Rectangle::new(
                        [(a, -1.1 * peak), (b, 1.1 * peak)],
                        RGBColor(250, 200, 200).filled(),
                    )
                }),
        )
        .map_err(draw_err)?
        .label("a robot in contact (tunable)")
        .legend(|(x, y)| {
            Rectangle::new(
                [(x, y - 6), (x + 24, y + 6)],
                RGBColor(250, 200, 200).filled(),
            )
        });
    let step = (series.len() / 4000).max(1);
    chart
        .draw_series(LineSeries::new(
            series.into_iter().step_by(step),
            BLUE.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label("deviation")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLUE.stroke_width(3)));
    legend(&mut chart)
}
