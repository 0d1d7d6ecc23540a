//! α in effect on the robots in contact, with α_m, α_M and α_0.

use super::*;

/// α in effect on the robots in contact, with α_m, α_M and α_0 marked.
pub(super) fn alpha<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    data: &[ModeData],
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let ts = axis::linear("time", 0.0, s.duration)?;
    let taken = data.iter().flat_map(|d| d.contacts.iter().map(|c| c.2));
    let alphas = alpha_axis(s, taken)?;
    let (bottom, top) = (alphas.start, alphas.end);
    let mut chart = frame(
        root,
        title(s, "α in effect on contact robots", &modes_label(data)),
    )
    .build_cartesian_2d(ts, alphas.clone().log_scale())
    .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("coupling scale α  [−]")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    for (value, name, color) in [
        (s.alpha_min, "α_m", BLACK),
        (s.alpha_max, "α_M", BLACK),
        (s.alpha_0, "α_0", RGBColor(120, 120, 120)),
    ] {
        if !alphas.contains(&value) {
            // A bound too far from the α the run took to share an axis with it.
            let (side, at) = if value >= top {
                ("above", top / 2.0)
            } else {
                ("below", bottom * 2.0)
            };
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{name} = {value:e}, {side} the axis"),
                    (s.duration * 0.01, at),
                    ("sans-serif", 16),
                )))
                .map_err(draw_err)?;
            continue;
        }
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, value), (s.duration, value)],
                6,
                6,
                color.stroke_width(1),
            ))
            .map_err(draw_err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{name} = {value}"),
                (s.duration * 0.01, value * 1.25),
                ("sans-serif", 16),
            )))
            .map_err(draw_err)?;
    }
    for d in data {
        let color = mode_color(d.mode);
        chart
            .draw_series(
                d.contacts
                    .iter()
                    .map(|&(t, _, a, _)| Circle::new((t, a), 2, color.filled())),
            )
            .map_err(draw_err)?
            .label(d.mode.as_str())
            .legend(move |(x, y)| Circle::new((x + 12, y), 4, color.filled()));
    }
    legend(&mut chart)
}

/// The α axis: from α_m / 2 to 2 α_M, or, where that many decades cannot be drawn, from a
/// decade below the smallest α the run took to a decade above the largest (α_0 among them),
/// room for the note of a bound off the axis.
fn alpha_axis(
    s: &Scenario,
    taken: impl Iterator<Item = f64>,
) -> Result<std::ops::Range<f64>, String> {
    axis::log("α", s.alpha_min / 2.0, s.alpha_max * 2.0).or_else(|bounds| {
        let (lo, hi) = taken.fold((s.alpha_0, s.alpha_0), |(lo, hi), a| (lo.min(a), hi.max(a)));
        axis::log("α", lo / 10.0, hi * 10.0).map_err(|_| bounds)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_bounds_too_far_to_draw_leave_the_axis_to_the_alpha_taken() {
        let mut s = Scenario::default();
        assert_eq!(
            alpha_axis(&s, [3.0].into_iter()),
            Ok(s.alpha_min / 2.0..s.alpha_max * 2.0)
        );
        s.alpha_max = 1e305;
        let taken = [s.alpha_0, 7.0, 40.0];
        assert_eq!(alpha_axis(&s, taken.into_iter()), Ok(0.7..400.0));
        // An α taken past what can be drawn is still refused, naming the bounds' axis.
        let e = alpha_axis(&s, [1e308].into_iter()).unwrap_err();
        assert!(e.contains("to 2e305"), "{e}");
        // α_m = 5e-324, whose half is 0.
        s.alpha_max = 100.0;
        s.alpha_min = 5e-324;
        assert_eq!(alpha_axis(&s, taken.into_iter()), Ok(0.7..400.0));
    }
}
