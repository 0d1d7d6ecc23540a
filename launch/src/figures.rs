//! `launch report`: the paper's figures (PNG and SVG, plotters with pure-Rust text and the shipped
//! DejaVu Sans) and `report.md`, from a run directory's CSVs, outcomes and summary.

pub(crate) mod axis;
mod top_view;

use crate::report::{RunSummary, barycenter_deviation_series};
use plotters::coord::Shift;
use plotters::prelude::*;
use protocol::{Mode, Scenario};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Once;
use top_view::top_view;
use world::ModeOutcome;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
pub(crate) const SIZE: (u32, u32) = (1200, 720);

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("{path}: {reason}")]
    Input { path: String, reason: String },
    #[error("drawing {figure}: {reason}")]
    Draw { figure: String, reason: String },
}

type Res = Result<(), String>;
/// A polyline in data coordinates.
type Curve = Vec<(f64, f64)>;

pub(crate) fn draw_err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            // The font is embedded and valid; a failure would only mean text is missing.
            let _ = plotters::style::register_font("sans-serif", style, FONT);
        }
    });
}

/// One mode's data, read back from its run directory.
struct ModeData {
    mode: Mode,
    /// (t, robot, alpha, cost) of every contact sample.
    contacts: Vec<(f64, usize, f64, f64)>,
    /// (t, h_s, supplied, dissipated, injected).
    energy: Vec<[f64; 5]>,
    /// x-y path of every robot.
    paths: BTreeMap<usize, Vec<(f64, f64)>>,
    outcome: ModeOutcome,
}

/// Whether a CSV of a run may hold its header alone.
#[derive(Clone, Copy, PartialEq)]
enum Rows {
    /// Contacts: a run may have none.
    MayBeNone,
    /// Trajectory and energy: a run writes its first tick and its last.
    AtLeastOne,
}

/// The rows of a CSV the run wrote with header `columns`, each of that many numbers.
fn read_csv(path: &Path, columns: &str, rows: Rows) -> Result<Vec<Vec<f64>>, FigureError> {
    let bad = |reason: String| FigureError::Input {
        path: path.display().to_string(),
        reason,
    };
    let mut r = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let header = r.headers().map_err(|e| bad(e.to_string()))?;
    if !header.iter().eq(columns.split(',')) {
        return Err(bad(format!("its columns are not a run's ({columns})")));
    }
    // The reader refuses a row whose length is not the header's.
    let read = r
        .records()
        .map(|rec| {
            let rec = rec.map_err(|e| bad(e.to_string()))?;
            let line = rec.position().map_or(0, |p| p.line());
            (rec.iter().zip(columns.split(',')))
                .map(|(c, column)| match c.parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    Ok(v) => Err(bad(format!(
                        "line {line}, {column}: {v} is not a finite number, which no run writes"
                    ))),
                    Err(e) => Err(bad(format!("line {line}, {column}: {e}"))),
                })
                .collect::<Result<Vec<f64>, _>>()
        })
        .collect::<Result<Vec<_>, _>>()?;
    if read.is_empty() && rows == Rows::AtLeastOne {
        return Err(bad(
            "no rows below its header: a run writes its first tick and its last".into(),
        ));
    }
    Ok(read)
}

fn load(dir: &Path, mode: Mode) -> Result<ModeData, FigureError> {
    let d = dir.join(mode.as_str());
    let csv = |name: &str, columns: &str, rows: Rows| read_csv(&d.join(name), columns, rows);
    let contacts = csv("contacts.csv", world::CONTACTS_COLUMNS, Rows::MayBeNone)?
        .into_iter()
        .map(|r| (r[1], r[2] as usize, r[4], r[5]))
        .collect();
    let energy = csv("energy.csv", world::ENERGY_COLUMNS, Rows::AtLeastOne)?
        .into_iter()
        .map(|r| [r[1], r[2], r[3], r[4], r[5]])
        .collect();
    let mut paths: BTreeMap<usize, Vec<(f64, f64)>> = BTreeMap::new();
    for r in csv(
        "trajectory.csv",
        world::TRAJECTORY_COLUMNS,
        Rows::AtLeastOne,
    )? {
        paths.entry(r[2] as usize).or_default().push((r[3], r[4]));
    }
    let path = d.join("outcome.bin");
    let outcome = ModeOutcome::read(&path).map_err(|e| FigureError::Input {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(ModeData {
        mode,
        contacts,
        energy,
        paths,
        outcome,
    })
}

fn title(s: &Scenario, what: &str, modes: &str) -> String {
    format!("{} — {what} — {modes}, seed {}", s.name, s.seed)
}

pub(crate) fn mode_color(m: Mode) -> RGBColor {
    match m {
        Mode::Nominal => RGBColor(200, 30, 30),
        Mode::Tunable => RGBColor(20, 150, 60),
        Mode::Guarded => RGBColor(30, 80, 200),
    }
}

/// The frame every figure shares: a titled chart with room for axis labels.
pub(crate) fn frame<'a, 'b, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    caption: String,
) -> ChartBuilder<'a, 'b, DB> {
    let mut b = ChartBuilder::on(root);
    b.caption(caption, ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(90);
    b
}

/// Splits samples of one robot into runs without gaps longer than `gap`.
fn segments(points: &[(f64, f64)], gap: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    for &p in points {
        match out.last_mut() {
            Some(seg) if seg.last().is_some_and(|q| p.0 - q.0 <= gap) => seg.push(p),
            _ => out.push(vec![p]),
        }
    }
    out
}

fn modes_label(data: &[ModeData]) -> String {
    data.iter()
        .map(|d| d.mode.as_str())
        .collect::<Vec<_>>()
        .join(" vs ")
}

/// Fig. 1a: f(α) during contact, nominal red solid, tunable green dashed, log axis.
fn cost<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, s: &Scenario, data: &[ModeData]) -> Res {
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

fn legend<'a, DB: DrawingBackend + 'a, X: Ranged, Y: Ranged>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
) -> Res {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)
}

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
fn deviation<DB: DrawingBackend>(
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

/// α in effect on the robots in contact, with α_m, α_M and α_0 marked.
fn alpha<DB: DrawingBackend>(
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

/// The energy ledger over time.
fn energy<DB: DrawingBackend>(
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

/// Renders one figure as PNG and SVG; returns the PNG path.
macro_rules! render {
    ($dir:expr, $stem:expr, $f:ident ( $($arg:expr),* )) => {{
        let png = $dir.join(format!("{}.png", $stem));
        let svg = $dir.join(format!("{}.svg", $stem));
        let fail = |reason: String| FigureError::Draw { figure: $stem.to_string(), reason };
        {
            let root = BitMapBackend::new(&png, SIZE).into_drawing_area();
            $f(&root, $($arg),*).map_err(fail)?;
            root.present().map_err(|e| fail(format!("{e:?}")))?;
        }
        {
            let root = SVGBackend::new(&svg, SIZE).into_drawing_area();
            $f(&root, $($arg),*).map_err(fail)?;
            root.present().map_err(|e| fail(format!("{e:?}")))?;
        }
        png
    }};
}
pub(crate) use render;

/// Writes every figure and `report.md` into `dir`; returns the figure paths (PNG).
pub fn write_report(dir: &Path, summary: &RunSummary) -> Result<Vec<PathBuf>, FigureError> {
    register_font();
    let s = &summary.scenario;
    if summary.modes.is_empty() {
        return Err(FigureError::Input {
            path: dir.join("summary.json").display().to_string(),
            reason: "it holds no mode's results".into(),
        });
    }
    let data: Vec<ModeData> = summary
        .modes
        .keys()
        .map(|&m| load(dir, m))
        .collect::<Result<_, _>>()?;
    let figs = dir.join("figures");
    std::fs::create_dir_all(&figs).map_err(|e| FigureError::Input {
        path: figs.display().to_string(),
        reason: e.to_string(),
    })?;
    let main = data
        .iter()
        .find(|d| d.mode == Mode::Tunable)
        .unwrap_or(&data[0]);
    let out = vec![
        render!(figs, "1-cost", cost(s, &data)),
        render!(figs, "2-barycenter-deviation", deviation(s, &data)),
        render!(figs, "3-alpha", alpha(s, &data)),
        render!(figs, "4-energy", energy(s, &data, summary)),
        render!(figs, "5-top-view", top_view(s, main)),
    ];
    let md = dir.join("report.md");
    std::fs::write(&md, report_md(summary, &out, dir)).map_err(|e| FigureError::Input {
        path: md.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(out)
}

fn report_md(summary: &RunSummary, figures: &[PathBuf], dir: &Path) -> String {
    let s = &summary.scenario;
    let mut md = format!(
        "# {}: {} robots, {} s, transport {}\n\n",
        s.name,
        s.robots,
        s.duration,
        summary.transport.as_str()
    );
    md.push_str("## Summary\n\n```\n");
    md.push_str(&summary.table());
    md.push_str("```\n\n## Figures\n\n");
    let captions = [
        "Cost f(α) during contact: nominal (red, solid) against tunable (green, dashed), log axis (the paper's Fig. 1a).",
        "Barycentre deviation along x, tunable against nominal, in percent of the distance travelled; contact periods shaded (Fig. 1b).",
        "α in effect on the robots in contact, with α_m, α_M and α_0 marked.",
        "The energy ledger: H_s, supplied, dissipated, injected and the passivity margin (nominal dashed, guarded dotted).",
        "Top view of the trajectories with the obstacle and its δ_s and δ_d circles.",
    ];
    for (fig, cap) in figures.iter().zip(captions) {
        let rel = fig.strip_prefix(dir).unwrap_or(fig);
        md.push_str(&format!("![{cap}]({})\n\n{cap}\n\n", rel.display()));
    }
    md.push_str("## Scenario\n\n| parameter | value |\n| --- | --- |\n");
    if let Ok(serde_json::Value::Object(map)) = serde_json::to_value(s) {
        for (k, v) in map {
            md.push_str(&format!("| `{k}` | {v} |\n"));
        }
    }
    md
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
