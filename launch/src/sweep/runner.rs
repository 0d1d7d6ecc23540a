//! Running a study's cases in parallel, on every core: each case's modes in process, one after
//! the other on one job's thread, its rows appended to sweep.csv as soon as it is done, so that
//! an interrupted study keeps every finished case and a second run of the same command runs
//! only the cases not yet done.

use super::row::{Row, rows_of};
use super::study::{Case, Study};
use super::{Shard, SweepError};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use protocol::Mode;
use std::collections::BTreeSet;
use std::fs::OpenOptions;
use std::io::IsTerminal;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

/// How a study runs.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions<'a> {
    pub jobs: usize,
    pub shard: Option<Shard>,
    pub quiet: bool,
    /// Set (by Ctrl-C) to take no further case.
    pub stop: &'a AtomicBool,
}

/// The cases of `cases` that this shard runs and that `rows` do not hold in full yet.
pub fn to_do<'a>(
    study: &Study,
    cases: &'a [Case],
    rows: &[Row],
    shard: Option<Shard>,
) -> (Vec<&'a Case>, usize) {
    let done: BTreeSet<(u64, Mode)> = rows.iter().map(|r| (r.scenario_hash, r.mode)).collect();
    let mine: Vec<&Case> = cases
        .iter()
        .filter(|c| shard.is_none_or(|s| s.takes(c.index)))
        .collect();
    let total = mine.len();
    let todo = mine
        .into_iter()
        .filter(|c| !study.modes.iter().all(|&m| done.contains(&(c.key(), m))))
        .collect::<Vec<_>>();
    (todo, total)
}

/// Runs `todo` on `opts.jobs` threads, appending each case's rows to `csv` (created with its
/// header if new); returns the new rows.
pub fn run_cases(
    study: &Study,
    todo: &[&Case],
    csv: &Path,
    axes: &[String],
    opts: RunOptions<'_>,
) -> Result<Vec<Row>, SweepError> {
    let sink = Mutex::new(Appender::open(csv, axes)?);
    let bar = bar(todo.len(), opts.quiet);
    let next = AtomicUsize::new(0);
    let failed: Mutex<Option<SweepError>> = Mutex::new(None);
    let jobs = opts.jobs.clamp(1, todo.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    if opts.stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let Some(case) = todo.get(next.fetch_add(1, Ordering::Relaxed)) else {
                        return;
                    };
                    let rows = run_case(study, case);
                    let mut sink = sink.lock().unwrap_or_else(PoisonError::into_inner);
                    if let Err(e) = sink.append(&rows) {
                        *failed.lock().unwrap_or_else(PoisonError::into_inner) = Some(e);
                        opts.stop.store(true, Ordering::Relaxed);
                        return;
                    }
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = failed.into_inner().unwrap_or_else(PoisonError::into_inner) {
        return Err(e);
    }
    Ok(sink
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner)
        .rows)
}

/// One case: every mode of the study in process, one after the other.
fn run_case(study: &Study, case: &Case) -> Vec<Row> {
    let outcomes = study
        .modes
        .iter()
        .map(|&m| {
            let started = Instant::now();
            crate::inprocess::run_mode(&case.scenario, m, None, 20)
                .map(|o| (o, started.elapsed().as_secs_f64()))
                .map_err(|e| format!("{m}: {e}"))
        })
        .collect::<Result<Vec<_>, String>>();
    rows_of(study, case, outcomes)
}

/// A bar over cases, with their rate and the time left; hidden off a terminal.
fn bar(cases: usize, quiet: bool) -> ProgressBar {
    let target = if !quiet && std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let b = ProgressBar::with_draw_target(Some(cases as u64), target);
    if let Ok(style) = ProgressStyle::with_template(
        "sweep [{bar:40.cyan/blue}] {pos}/{len} cases ({per_sec}, eta {eta})",
    ) {
        b.set_style(style.progress_chars("=> "));
    }
    b
}

/// sweep.csv, appended to case by case.
struct Appender {
    out: csv::Writer<std::fs::File>,
    path: String,
    rows: Vec<Row>,
}

impl Appender {
    fn open(path: &Path, axes: &[String]) -> Result<Self, SweepError> {
        let name = path.display().to_string();
        let bad = |reason: String| SweepError::Csv {
            path: name.clone(),
            reason,
        };
        let fresh = !path.exists();
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| bad(e.to_string()))?;
        let mut out = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file);
        if fresh {
            out.write_record(Row::header(axes))
                .and_then(|()| out.flush().map_err(csv::Error::from))
                .map_err(|e| bad(e.to_string()))?;
        }
        Ok(Self {
            out,
            path: name,
            rows: Vec::new(),
        })
    }

    fn append(&mut self, rows: &[Row]) -> Result<(), SweepError> {
        let bad = |reason: String| SweepError::Csv {
            path: self.path.clone(),
            reason,
        };
        for r in rows {
            self.out
                .write_record(r.record())
                .map_err(|e| bad(e.to_string()))?;
        }
        self.out.flush().map_err(|e| bad(e.to_string()))?;
        self.rows.extend_from_slice(rows);
        Ok(())
    }
}
