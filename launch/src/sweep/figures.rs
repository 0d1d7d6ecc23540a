//! A study's figures (PNG and SVG, in the run figures' style): for each swept axis, the cost
//! ratio and the barycentre deviation per value as box plots over the other axes and seeds; a
//! heat map of their medians over seeds when two axes are swept.

use super::aggregate::{DEVIATION_MAX_PCT, RATIO_MIN, Spread, ratio_of};
use super::{Row, SweepError, SweepFile};
use crate::figures::{FigureError, SIZE, axis, draw_err, frame, mode_color, register_font, render};
use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use protocol::Mode;
use std::path::{Path, PathBuf};

type Res = Result<(), String>;

/// What a figure plots of a row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Measure {
    Ratio,
    Deviation,
}

impl Measure {
    fn of(self, r: &Row) -> Option<f64> {
        match self {
            Measure::Ratio => ratio_of(r).filter(|v| *v > 0.0),
            Measure::Deviation => r.barycenter_dev_pct_max,
        }
    }
    fn label(self) -> &'static str {
        match self {
            Measure::Ratio => "cost median ratio nominal / mode",
            Measure::Deviation => "barycentre deviation max [%]",
        }
    }
    fn stem(self) -> &'static str {
        match self {
            Measure::Ratio => "ratio",
            Measure::Deviation => "deviation",
        }
    }
    /// Where the paper's claim draws the line.
    fn claim(self) -> f64 {
        match self {
            Measure::Ratio => RATIO_MIN,
            Measure::Deviation => DEVIATION_MAX_PCT,
        }
    }
}

/// Writes every figure of the study into `dir`; returns the PNG paths.
pub fn write(f: &SweepFile, dir: &Path) -> Result<Vec<PathBuf>, SweepError> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|source| SweepError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let axes: Vec<&super::Axis> = f.study.axes.iter().filter(|a| a.field != "seed").collect();
    let modes: Vec<Mode> = f
        .study
        .modes
        .iter()
        .copied()
        .filter(|&m| m != Mode::Nominal)
        .collect();
    let draw = || -> Result<Vec<PathBuf>, FigureError> {
        let mut out = Vec::new();
        for m in [Measure::Ratio, Measure::Deviation] {
            if axes.is_empty() {
                let stem = format!("{}-over-seeds", m.stem());
                let cats = vec![("all".to_string(), None)];
                out.push(render!(dir, stem, boxes(f, m, "", &cats, &modes)));
            }
            for a in &axes {
                let stem = format!("{}-by-{}", m.stem(), a.field);
                let cats: Vec<(String, Option<(&str, &str)>)> = (a.values.iter())
                    .map(|v| (v.clone(), Some((a.field.as_str(), v.as_str()))))
                    .collect();
                out.push(render!(dir, stem, boxes(f, m, &a.field, &cats, &modes)));
            }
            if let [x, y] = axes.as_slice() {
                for &mode in &modes {
                    let stem = format!("{}-heatmap-{mode}", m.stem());
                    out.push(render!(dir, stem, heatmap(f, m, (x, y), mode)));
                }
            }
        }
        Ok(out)
    };
    draw().map_err(|e| SweepError::Figure(e.to_string()))
}

/// The rows of mode `m` whose axis `field` has `value` (every row when none).
fn rows_at<'a>(
    f: &'a SweepFile,
    mode: Mode,
    at: Option<(&'a str, &'a str)>,
) -> impl Iterator<Item = &'a Row> + 'a {
    f.rows.iter().filter(move |r| {
        r.mode == mode && at.is_none_or(|(k, v)| r.axes.iter().any(|(a, b)| a == k && b == v))
    })
}

type Category<'a> = (String, Option<(&'a str, &'a str)>);

/// What a box plot shows: one spread per category (outer) and mode (inner).
struct Boxes<'a> {
    m: Measure,
    /// The swept axis, "" for all cases together.
    axis: &'a str,
    labels: Vec<String>,
    modes: &'a [Mode],
    spreads: Vec<Vec<Option<Spread>>>,
}

impl<'a> Boxes<'a> {
    fn new(
        f: &SweepFile,
        m: Measure,
        axis: &'a str,
        cats: &[Category<'_>],
        modes: &'a [Mode],
    ) -> Self {
        let spreads = cats
            .iter()
            .map(|(_, at)| {
                modes
                    .iter()
                    .map(|&mode| Spread::of(rows_at(f, mode, *at).filter_map(|r| m.of(r))))
                    .collect()
            })
            .collect();
        let labels = cats.iter().map(|(l, _)| l.clone()).collect();
        Boxes {
            m,
            axis,
            labels,
            modes,
            spreads,
        }
    }

    /// The lowest and highest value shown, the claim's line among them.
    fn span(&self) -> (f64, f64) {
        let claim = self.m.claim();
        (self.spreads.iter().flatten().flatten())
            .fold((claim, claim), |(lo, hi), s| (lo.min(s.min), hi.max(s.max)))
    }

    /// The x range: one unit per category.
    fn xs(&self) -> std::ops::Range<f64> {
        -0.5..self.labels.len() as f64 - 0.5
    }

    /// The mesh, the claim's line, a box per category and mode, and the legend.
    fn draw<'c, DB, Y>(
        &self,
        chart: &mut ChartContext<'c, DB, Cartesian2d<RangedCoordf64, Y>>,
    ) -> Res
    where
        DB: DrawingBackend + 'c,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let m = self.m;
        let x_fmt = |x: &f64| label_at(&self.labels, *x);
        chart
            .configure_mesh()
            .x_labels(self.labels.len() + 1)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&|v: &f64| match m {
                Measure::Ratio => format!("{v:.0e}"),
                Measure::Deviation => format!("{v}"),
            })
            .x_desc(if self.axis.is_empty() {
                "all cases"
            } else {
                self.axis
            })
            .y_desc(m.label())
            .label_style(("sans-serif", 16))
            .draw()
            .map_err(draw_err)?;
        let xs = self.xs();
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(xs.start, m.claim()), (xs.end, m.claim())],
                BLACK.stroke_width(1),
            )))
            .map_err(draw_err)?
            .label(format!("claim: {}", m.claim()))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        let width = 0.7 / self.modes.len().max(1) as f64;
        let place = |ci: usize, mi: usize| ci as f64 - 0.35 + width * (mi as f64 + 0.5);
        for (mi, &mode) in self.modes.iter().enumerate() {
            let color = mode_color(mode);
            let mut shapes = Vec::new();
            for (ci, s) in self.spreads.iter().enumerate() {
                let Some(s) = s[mi] else { continue };
                shapes.extend(box_shapes(s, place(ci, mi), width * 0.4, color));
            }
            chart
                .draw_series(shapes)
                .map_err(draw_err)?
                .label(mode.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 20, y + 5)], color.filled())
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(draw_err)
    }
}

/// One box (quartiles, median, whiskers to min and max) per category and mode.
fn boxes<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    f: &SweepFile,
    m: Measure,
    axis: &str,
    cats: &[Category<'_>],
    modes: &[Mode],
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let b = Boxes::new(f, m, axis, cats, modes);
    let (lo, hi) = b.span();
    let caption = format!(
        "{} — {} by {} over seeds",
        f.base_scenario.name,
        m.label(),
        if axis.is_empty() { "mode" } else { axis }
    );
    match m {
        Measure::Ratio => {
            let ys = axis::log(m.label(), lo.max(1e-12) / 2.0, hi * 2.0)?;
            let mut chart = (frame(root, caption).build_cartesian_2d(b.xs(), ys.log_scale()))
                .map_err(draw_err)?;
            b.draw(&mut chart)
        }
        Measure::Deviation => {
            let ys = axis::linear(m.label(), 0.0, (hi * 1.1).max(1e-9))?;
            let mut chart =
                (frame(root, caption).build_cartesian_2d(b.xs(), ys)).map_err(draw_err)?;
            b.draw(&mut chart)
        }
    }
}

/// A box of half-width `half` at `x`: the quartiles filled and outlined, the median, and the
/// whiskers to the minimum and maximum.
fn box_shapes(s: Spread, x: f64, half: f64, color: RGBColor) -> [Rectangle<(f64, f64)>; 5] {
    let (l, r) = (x - half, x + half);
    [
        Rectangle::new([(l, s.q1), (r, s.q3)], color.mix(0.25).filled()),
        Rectangle::new([(l, s.q1), (r, s.q3)], color.stroke_width(2)),
        Rectangle::new([(l, s.median), (r, s.median)], color.stroke_width(3)),
        Rectangle::new([(x, s.min), (x, s.q1)], color.stroke_width(1)),
        Rectangle::new([(x, s.q3), (x, s.max)], color.stroke_width(1)),
    ]
}

/// The median over seeds of mode `mode`'s rows at each pair of values of two axes (outer: x).
fn medians(
    f: &SweepFile,
    m: Measure,
    (x, y): (&super::Axis, &super::Axis),
    mode: Mode,
) -> Vec<Vec<Option<f64>>> {
    let at =
        |r: &Row, field: &str, value: &str| r.axes.iter().any(|(a, b)| a == field && b == value);
    let cell = |xv: &str, yv: &str| {
        Spread::of(
            (f.rows.iter())
                .filter(|r| r.mode == mode && at(r, &x.field, xv) && at(r, &y.field, yv))
                .filter_map(|r| m.of(r)),
        )
        .map(|s| s.median)
    };
    (x.values.iter())
        .map(|xv| y.values.iter().map(|yv| cell(xv, yv)).collect())
        .collect()
}

/// A heat map's colour scale: the ratio's in decades, the deviation's linear.
struct Shades {
    m: Measure,
    lo: f64,
    hi: f64,
}

impl Shades {
    fn over(m: Measure, grid: &[Vec<Option<f64>>]) -> Self {
        let mut s = Shades {
            m,
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        };
        for v in grid.iter().flatten().flatten() {
            let v = s.scale(*v);
            (s.lo, s.hi) = (s.lo.min(v), s.hi.max(v));
        }
        s
    }

    fn scale(&self, v: f64) -> f64 {
        match self.m {
            Measure::Ratio => v.max(1e-12).log10(),
            Measure::Deviation => v,
        }
    }

    /// A cell's fill, its text and the text's colour (grey and "-" for a cell with no case).
    fn cell(&self, v: Option<f64>) -> (RGBColor, String, RGBColor) {
        let Some(v) = v else {
            return (RGBColor(220, 220, 220), "-".into(), BLACK);
        };
        let t = if self.hi > self.lo {
            (self.scale(v) - self.lo) / (self.hi - self.lo)
        } else {
            0.5
        };
        let shown = match self.m {
            Measure::Ratio => format!("{v:.1e}"),
            Measure::Deviation => format!("{v:.2} %"),
        };
        (ramp(t), shown, if t < 0.5 { WHITE } else { BLACK })
    }
}

/// The median over seeds of each pair of values of two axes, as coloured cells with the value.
fn heatmap<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    f: &SweepFile,
    m: Measure,
    (x, y): (&super::Axis, &super::Axis),
    mode: Mode,
) -> Res {
    root.fill(&WHITE).map_err(draw_err)?;
    let grid = medians(f, m, (x, y), mode);
    let shades = Shades::over(m, &grid);
    let caption = format!(
        "{} — {} ({mode}), median over seeds",
        f.base_scenario.name,
        m.label().replace(" / mode", &format!(" / {mode}"))
    );
    let (nx, ny) = (x.values.len() as f64, y.values.len() as f64);
    let xl = |v: &f64| label_at(&x.values, *v);
    let yl = |v: &f64| label_at(&y.values, *v);
    let mut chart = frame(root, caption)
        .build_cartesian_2d(-0.5..nx - 0.5, -0.5..ny - 0.5)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(x.values.len() + 1)
        .y_labels(y.values.len() + 1)
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .x_desc(x.field.as_str())
        .y_desc(y.field.as_str())
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(draw_err)?;
    for (i, col) in grid.iter().enumerate() {
        for (j, v) in col.iter().enumerate() {
            let (cx, cy) = (i as f64, j as f64);
            let (fill, text, ink) = shades.cell(*v);
            chart
                .draw_series([Rectangle::new(
                    [(cx - 0.5, cy - 0.5), (cx + 0.5, cy + 0.5)],
                    fill.filled(),
                )])
                .map_err(draw_err)?;
            chart
                .draw_series([Text::new(
                    text,
                    (cx - 0.2, cy),
                    ("sans-serif", 18).into_font().color(&ink),
                )])
                .map_err(draw_err)?;
        }
    }
    Ok(())
}

fn label_at(values: &[String], v: f64) -> String {
    let i = v.round();
    if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < values.len() {
        values[i as usize].clone()
    } else {
        String::new()
    }
}

/// A colour from dark violet (0) through teal to yellow (1), viridis' three anchors.
fn ramp(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 3] = [
        (68.0, 1.0, 84.0),
        (33.0, 145.0, 140.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * 2.0;
    let i = (t.floor() as usize).min(1);
    let (a, b, u) = (STOPS[i], STOPS[i + 1], t - i as f64);
    let mix = |p: f64, q: f64| (p + (q - p) * u).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}
