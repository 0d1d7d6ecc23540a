//! One row of a study: a case's mode, with the figures the paper's claims are judged by, and
//! its text form in sweep.csv.

use super::SweepError;
use super::study::{Case, Study};
use crate::report::barycenter_deviation;
use protocol::Mode;
use serde::{Deserialize, Serialize};
use world::ModeOutcome;

/// A case's mode, as sweep.csv and sweep.json hold it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The case's place in the study.
    pub case: usize,
    /// (field, value) of every swept axis.
    pub axes: Vec<(String, String)>,
    pub mode: Mode,
    /// The case's scenario hash (with the mode, the key a resumed study skips).
    pub scenario_hash: u64,
    pub seed: u64,
    pub cost_median: Option<f64>,
    pub cost_mean: Option<f64>,
    pub cost_max: Option<f64>,
    /// Median cost nominal / tunable, of the case (on every row of it).
    pub cost_ratio_tunable: Option<f64>,
    /// Median cost nominal / guarded, of the case.
    pub cost_ratio_guarded: Option<f64>,
    /// max |barycentre deviation| from the nominal run, % of the distance travelled (not for
    /// nominal rows).
    pub barycenter_dev_pct_max: Option<f64>,
    pub min_pair_distance: Option<f64>,
    pub min_obstacle_distance: Option<f64>,
    /// δ_s of the case, for the distance claims.
    pub delta_s: f64,
    pub passivity_slack_min: Option<f64>,
    pub passivity_margin_min: Option<f64>,
    /// The lowest tank level of the run (guarded rows).
    pub tank_min_level: Option<f64>,
    pub ledger_residual_max: Option<f64>,
    pub trajectory_hash: String,
    pub wall_s: f64,
    /// Why the case's run failed, if it did (its figures are then empty).
    pub error: String,
    /// The `launch run` line that reproduces this row.
    pub command: String,
}

/// The fixed columns of sweep.csv, after one column per axis (a swept seed is its axis's).
pub const COLUMNS: &[&str] = &[
    "case",
    "mode",
    "scenario_hash",
    "seed",
    "cost_median",
    "cost_mean",
    "cost_max",
    "cost_ratio_tunable",
    "cost_ratio_guarded",
    "barycenter_dev_pct_max",
    "min_pair_distance",
    "min_obstacle_distance",
    "delta_s",
    "passivity_slack_min",
    "passivity_margin_min",
    "tank_min_level",
    "ledger_residual_max",
    "trajectory_hash",
    "wall_s",
    "error",
    "command",
];

/// The rows of one case: its modes' outcomes (in the study's mode order), or the error that
/// stopped it.
pub fn rows_of(
    study: &Study,
    case: &Case,
    outcomes: Result<Vec<(ModeOutcome, f64)>, String>,
) -> Vec<Row> {
    let s = &case.scenario;
    let base = |mode: Mode| Row {
        case: case.index,
        axes: case.values.clone(),
        mode,
        scenario_hash: case.key(),
        seed: s.seed,
        cost_median: None,
        cost_mean: None,
        cost_max: None,
        cost_ratio_tunable: None,
        cost_ratio_guarded: None,
        barycenter_dev_pct_max: None,
        min_pair_distance: None,
        min_obstacle_distance: None,
        delta_s: s.delta_s,
        passivity_slack_min: None,
        passivity_margin_min: None,
        tank_min_level: None,
        ledger_residual_max: None,
        trajectory_hash: String::new(),
        wall_s: 0.0,
        error: String::new(),
        command: study.command(case),
    };
    let outcomes = match outcomes {
        Ok(o) => o,
        Err(e) => {
            return study
                .modes
                .iter()
                .map(|&m| Row {
                    error: e.clone(),
                    ..base(m)
                })
                .collect();
        }
    };
    let find = |m: Mode| outcomes.iter().find(|(o, _)| o.mode == m).map(|(o, _)| o);
    let median = |m: Mode| find(m).and_then(|o| o.summary.cost.median);
    let ratio = |m: Mode| Some(median(Mode::Nominal)? / median(m)?);
    let (ratio_tunable, ratio_guarded) = (ratio(Mode::Tunable), ratio(Mode::Guarded));
    outcomes
        .iter()
        .map(|(o, wall_s)| {
            let m = &o.summary;
            let deviation = match (o.mode, find(Mode::Nominal)) {
                (Mode::Nominal, _) | (_, None) => None,
                (_, Some(nom)) => barycenter_deviation(&nom.barycenter, &o.barycenter, s.delta_d)
                    .map(|(pct, _)| pct),
            };
            Row {
                cost_median: m.cost.median,
                cost_mean: m.cost.mean,
                cost_max: m.cost.max,
                cost_ratio_tunable: ratio_tunable,
                cost_ratio_guarded: ratio_guarded,
                barycenter_dev_pct_max: deviation,
                min_pair_distance: Some(m.min_pair_distance),
                min_obstacle_distance: m
                    .min_obstacle_distance
                    .is_finite()
                    .then_some(m.min_obstacle_distance),
                passivity_slack_min: Some(m.energy.passivity_slack_min),
                passivity_margin_min: Some(m.energy.passivity_margin_min),
                tank_min_level: m.energy.tanks.map(|t| t.min_level),
                ledger_residual_max: Some(m.energy.ledger_residual_max),
                trajectory_hash: m.trajectory_hash.clone(),
                wall_s: *wall_s,
                ..base(o.mode)
            }
        })
        .collect()
}

fn num(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:?}"))
}

impl Row {
    /// The row as sweep.csv's fields: one per axis, then [`COLUMNS`] (but `seed` when the
    /// seed is an axis).
    pub fn record(&self) -> Vec<String> {
        let mut r: Vec<String> = self.axes.iter().map(|(_, v)| v.clone()).collect();
        let seed_swept = self.axes.iter().any(|(f, _)| f == "seed");
        r.extend([
            self.case.to_string(),
            self.mode.as_str().to_string(),
            format!("{:016x}", self.scenario_hash),
        ]);
        if !seed_swept {
            r.push(self.seed.to_string());
        }
        r.extend([
            num(self.cost_median),
            num(self.cost_mean),
            num(self.cost_max),
            num(self.cost_ratio_tunable),
            num(self.cost_ratio_guarded),
            num(self.barycenter_dev_pct_max),
            num(self.min_pair_distance),
            num(self.min_obstacle_distance),
            num(Some(self.delta_s)),
            num(self.passivity_slack_min),
            num(self.passivity_margin_min),
            num(self.tank_min_level),
            num(self.ledger_residual_max),
            self.trajectory_hash.clone(),
            format!("{:.3}", self.wall_s),
            self.error.clone(),
            self.command.clone(),
        ]);
        r
    }

    /// sweep.csv's header for a study with these axes.
    pub fn header(axes: &[String]) -> Vec<String> {
        let seed_swept = axes.iter().any(|a| a == "seed");
        axes.iter()
            .cloned()
            .chain(
                (COLUMNS.iter())
                    .filter(|c| !(seed_swept && **c == "seed"))
                    .map(|c| c.to_string()),
            )
            .collect()
    }

    /// A row read back from sweep.csv, whose header is `header` (axes first).
    pub fn parse(header: &[String], axes: &[String], fields: &[String]) -> Result<Self, String> {
        if header.len() != fields.len() {
            return Err(format!(
                "{} fields, the header has {}",
                fields.len(),
                header.len()
            ));
        }
        let get = |name: &str| -> Result<&str, String> {
            header
                .iter()
                .position(|h| h == name)
                .map(|i| fields[i].as_str())
                .ok_or_else(|| format!("no column {name}"))
        };
        let opt = |name: &str| -> Result<Option<f64>, String> {
            let v = get(name)?;
            if v.is_empty() {
                return Ok(None);
            }
            v.parse().map(Some).map_err(|_| format!("{name} = {v}"))
        };
        let parse = |name: &str| -> Result<u64, String> {
            get(name)?
                .parse()
                .map_err(|_| format!("{name} = {}", get(name).unwrap_or("")))
        };
        let mode: Mode = get("mode")?.parse()?;
        let hash = get("scenario_hash")?;
        Ok(Self {
            case: parse("case")? as usize,
            axes: axes
                .iter()
                .map(|a| Ok((a.clone(), get(a)?.to_string())))
                .collect::<Result<_, String>>()?,
            mode,
            scenario_hash: u64::from_str_radix(hash, 16)
                .map_err(|_| format!("scenario_hash = {hash}"))?,
            seed: parse("seed")?,
            cost_median: opt("cost_median")?,
            cost_mean: opt("cost_mean")?,
            cost_max: opt("cost_max")?,
            cost_ratio_tunable: opt("cost_ratio_tunable")?,
            cost_ratio_guarded: opt("cost_ratio_guarded")?,
            barycenter_dev_pct_max: opt("barycenter_dev_pct_max")?,
            min_pair_distance: opt("min_pair_distance")?,
            min_obstacle_distance: opt("min_obstacle_distance")?,
            delta_s: opt("delta_s")?.unwrap_or(f64::NAN),
            passivity_slack_min: opt("passivity_slack_min")?,
            passivity_margin_min: opt("passivity_margin_min")?,
            tank_min_level: opt("tank_min_level")?,
            ledger_residual_max: opt("ledger_residual_max")?,
            trajectory_hash: get("trajectory_hash")?.to_string(),
            wall_s: opt("wall_s")?.unwrap_or(0.0),
            error: get("error")?.to_string(),
            command: get("command")?.to_string(),
        })
    }

    /// Where the row sorts in sweep.csv: by case, then mode.
    pub fn order(&self) -> (usize, Mode) {
        (self.case, self.mode)
    }
}

/// Reads sweep.csv of a study with these axes.
pub fn read_csv(path: &std::path::Path, axes: &[String]) -> Result<Vec<Row>, SweepError> {
    let bad = |reason: String| SweepError::Csv {
        path: path.display().to_string(),
        reason,
    };
    let mut r = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let header: Vec<String> = r
        .headers()
        .map_err(|e| bad(e.to_string()))?
        .iter()
        .map(String::from)
        .collect();
    if header != Row::header(axes) {
        return Err(bad(format!(
            "its columns are not this study's (axes {})",
            axes.join(", ")
        )));
    }
    let mut rows = Vec::new();
    for (i, rec) in r.records().enumerate() {
        let rec = rec.map_err(|e| bad(e.to_string()))?;
        let fields: Vec<String> = rec.iter().map(String::from).collect();
        rows.push(
            Row::parse(&header, axes, &fields).map_err(|e| bad(format!("row {}: {e}", i + 2)))?,
        );
    }
    Ok(rows)
}

/// Writes sweep.csv: the header, then the rows in order.
pub fn write_csv(path: &std::path::Path, axes: &[String], rows: &[Row]) -> Result<(), SweepError> {
    let bad = |reason: String| SweepError::Csv {
        path: path.display().to_string(),
        reason,
    };
    let mut w = csv::Writer::from_path(path).map_err(|e| bad(e.to_string()))?;
    w.write_record(Row::header(axes))
        .map_err(|e| bad(e.to_string()))?;
    for r in rows {
        w.write_record(r.record()).map_err(|e| bad(e.to_string()))?;
    }
    w.flush().map_err(|e| bad(e.to_string()))
}
