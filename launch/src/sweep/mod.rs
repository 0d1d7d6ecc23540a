//! Parameter studies (`launch sweep`): the paper's result across seeds, sizes and gains. A
//! study's cases run in process, in parallel; its rows go to sweep.csv and sweep.json, and its
//! figures and report.md aggregate them over seeds and name where the paper's claims fail.

mod aggregate;
mod figures;
mod report;
mod row;
mod runner;
mod study;

pub use aggregate::{Claims, Group, groups};
pub use row::{COLUMNS, Row, read_csv, write_csv};
pub use runner::RunOptions;
pub use study::{Axis, Base, Case, Study, StudyFile, seed_last};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a study cannot run, or its files cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("'{0}': an axis is FIELD=V1,V2,... (a range of whole numbers as A-B)")]
    Axis(String),
    #[error("{field} = {from}-{to}: the range goes backwards (write {to}-{from})")]
    Backwards { field: String, from: u64, to: u64 },
    #[error(
        "{field} = {values}: an axis has at most {max} values, as a study has at most {max} cases (split it into several studies)",
        max = study::MAX_CASES
    )]
    TooManyValues { field: String, values: String },
    #[error(
        "the study has more than {max} cases (values per axis: {axes}); split it into several studies",
        max = study::MAX_CASES
    )]
    TooManyCases { axes: String },
    /// The scenario's error is the source, printed after this (`{:#}`); it names the
    /// assignment itself unless it is a check of the whole scenario.
    #[error("axis {axis}{}", if source.names_its_origin() { String::new() } else { format!(": --set {set}") })]
    Value {
        axis: String,
        set: String,
        source: Box<protocol::ScenarioError>,
    },
    #[error("case {case}: {reason}")]
    Case { case: String, reason: String },
    #[error("the base scenario: {0}")]
    Base(String),
    #[error("a study runs at least one mode")]
    NoModes,
    #[error("invalid --shard {0}: expected K/N with 1 <= K <= N")]
    Shard(String),
    #[error("{path}: {reason}")]
    StudyFile { path: String, reason: String },
    #[error("{path}: {reason}")]
    Csv { path: String, reason: String },
    #[error("{path}: {reason}")]
    Json { path: String, reason: String },
    #[error("{dir} holds another study than this one (its sweep.json differs); use another --out")]
    OtherStudy { dir: String },
    #[error("merging {dir}: {reason}")]
    Merge { dir: String, reason: String },
    #[error("writing {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("drawing the study's figures: {0}")]
    Figure(String),
}

/// `--shard K/N`: every N-th case, from the K-th (1-based), as array jobs of a batch system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl Shard {
    pub fn takes(self, case: usize) -> bool {
        case % self.n == self.k - 1
    }
}

impl std::str::FromStr for Shard {
    type Err = SweepError;
    fn from_str(s: &str) -> Result<Self, SweepError> {
        let bad = || SweepError::Shard(s.to_string());
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if k == 0 || k > n {
            return Err(bad());
        }
        Ok(Self { k, n })
    }
}

/// sweep.json: the study, its resolved base scenario, and every row so far.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepFile {
    pub study: Study,
    pub base_scenario: protocol::Scenario,
    /// Cases of the whole study (all shards).
    pub cases: usize,
    pub shard: Option<Shard>,
    pub rows: Vec<Row>,
}

impl SweepFile {
    pub fn read(dir: &Path) -> Result<Self, SweepError> {
        let path = dir.join("sweep.json");
        let bad = |reason: String| SweepError::Json {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| bad(e.to_string()))
    }

    pub fn write(&self, dir: &Path) -> Result<(), SweepError> {
        let path = dir.join("sweep.json");
        let text = serde_json::to_string_pretty(self).map_err(|e| SweepError::Json {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        std::fs::write(&path, text + "\n").map_err(|source| SweepError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}

/// The axes' field names, sweep.csv's first columns.
pub fn axis_names(study: &Study) -> Vec<String> {
    study.axes.iter().map(|a| a.field.clone()).collect()
}

/// Rows in sweep.csv's order, one per (case, mode): the last of any repeated.
pub fn ordered(rows: Vec<Row>) -> Vec<Row> {
    let mut by: std::collections::BTreeMap<(usize, protocol::Mode), Row> = Default::default();
    for r in rows {
        by.insert(r.order(), r);
    }
    by.into_values().collect()
}

/// What a study run did.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub dir: PathBuf,
    pub cases: usize,
    pub done_before: usize,
    pub run_now: usize,
    /// Cases this shard still lacks (interrupted).
    pub left: usize,
    /// Running the cases, s (writing the figures and the report aside).
    pub wall_s: f64,
    pub written: Vec<PathBuf>,
}

/// A study whose every value was checked, with its cases made.
pub struct Checked<'a> {
    study: &'a Study,
    cases: Vec<Case>,
    base_scenario: protocol::Scenario,
}

impl Checked<'_> {
    /// How many cases the study has (each run in every mode).
    pub fn cases(&self) -> usize {
        self.cases.len()
    }
}

/// Checks each of the study's values and makes its cases, before anything is written.
pub fn check(study: &Study) -> Result<Checked<'_>, SweepError> {
    study.check_values()?;
    Ok(Checked {
        study,
        cases: study.cases()?,
        base_scenario: study.base.scenario()?,
    })
}

/// Runs what the study still lacks in `dir` (all of it on a fresh directory), then writes
/// sweep.csv and sweep.json, and, when the whole study is done, its figures and report.md.
pub fn run(checked: Checked<'_>, dir: &Path, opts: RunOptions<'_>) -> Result<Outcome, SweepError> {
    let Checked {
        study,
        cases,
        base_scenario,
    } = checked;
    std::fs::create_dir_all(dir).map_err(|source| SweepError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let axes = axis_names(study);
    let csv = dir.join("sweep.csv");
    let mut rows = Vec::new();
    if dir.join("sweep.json").exists() {
        let before = SweepFile::read(dir)?;
        if before.study != *study || before.shard != opts.shard {
            return Err(SweepError::OtherStudy {
                dir: dir.display().to_string(),
            });
        }
    }
    if csv.exists() {
        rows = read_csv(&csv, &axes)?;
    }
    let file = |rows: Vec<Row>| SweepFile {
        study: study.clone(),
        base_scenario: base_scenario.clone(),
        cases: cases.len(),
        shard: opts.shard,
        rows,
    };
    file(Vec::new()).write(dir)?;
    let (todo, total) = runner::to_do(study, &cases, &rows, opts.shard);
    let started = std::time::Instant::now();
    let new = runner::run_cases(study, &todo, &csv, &axes, opts)?;
    let wall_s = started.elapsed().as_secs_f64();
    let run_now = new.len() / study.modes.len().max(1);
    rows.extend(new);
    let rows = ordered(rows);
    write_csv(&csv, &axes, &rows)?;
    let (still, _) = runner::to_do(study, &cases, &rows, opts.shard);
    let f = file(rows);
    f.write(dir)?;
    let mut written = vec![csv, dir.join("sweep.json")];
    if still.is_empty() && opts.shard.is_none() {
        written.extend(finish(&f, dir)?);
    }
    Ok(Outcome {
        dir: dir.to_path_buf(),
        cases: total,
        done_before: total - todo.len(),
        run_now,
        left: still.len(),
        wall_s,
        written,
    })
}

/// The figures and report.md of a finished study.
fn finish(f: &SweepFile, dir: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let mut out = figures::write(f, &dir.join("figures"))?;
    out.push(report::write(f, dir)?);
    Ok(out)
}

/// Joins the shards in `dirs` into `out`: the same sweep.csv, sweep.json, figures and report
/// as one unsharded run of the study.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let mut files = Vec::new();
    for d in dirs {
        files.push((d, SweepFile::read(d)?));
    }
    let Some((_, first)) = files.first() else {
        return Err(SweepError::Merge {
            dir: out.display().to_string(),
            reason: "no shard directory given".into(),
        });
    };
    let (study, base, cases) = (
        first.study.clone(),
        first.base_scenario.clone(),
        first.cases,
    );
    let axes = axis_names(&study);
    let mut rows = Vec::new();
    for (d, f) in &files {
        if f.study != study {
            return Err(SweepError::Merge {
                dir: d.display().to_string(),
                reason: "its study differs from the first shard's".into(),
            });
        }
        rows.extend(read_csv(&d.join("sweep.csv"), &axes)?);
    }
    let rows = ordered(rows);
    let all = study.cases()?;
    let (missing, _) = runner::to_do(&study, &all, &rows, None);
    if let Some(c) = missing.first() {
        return Err(SweepError::Merge {
            dir: out.display().to_string(),
            reason: format!(
                "{} of {cases} cases are in no shard (the first: case {})",
                missing.len(),
                c.index
            ),
        });
    }
    std::fs::create_dir_all(out).map_err(|source| SweepError::Io {
        path: out.display().to_string(),
        source,
    })?;
    write_csv(&out.join("sweep.csv"), &axes, &rows)?;
    let f = SweepFile {
        study,
        base_scenario: base,
        cases,
        shard: None,
        rows,
    };
    f.write(out)?;
    let mut written = vec![out.join("sweep.csv"), out.join("sweep.json")];
    written.extend(finish(&f, out)?);
    Ok(written)
}
