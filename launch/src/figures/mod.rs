//! `launch report`: the paper's figures (PNG and SVG, plotters with pure-Rust text and the shipped
//! DejaVu Sans) and `report.md`, from a run directory's CSVs, outcomes and summary.

mod alpha;
pub(crate) mod axis;
mod cost;
mod deviation;
mod energy;
mod top_view;
use alpha::alpha;
use cost::cost;
use deviation::deviation;
use energy::energy;

use crate::report::{RunSummary, barycenter_deviation_series};
use plotters::coord::Shift;
use plotters::prelude::*;
use protocol::{Mode, Scenario};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Once;
use top_view::top_view;
use world::ModeOutcome;

const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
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
