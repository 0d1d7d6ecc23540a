//! `launch export`: a run's recordings as an MCAP file for Foxglove (`mcap`) or as the run's
//! CSVs again at another resolution (`csv`). Either replays each mode's run.log through the
//! world, so every figure is the run's own.

mod csv;
mod mcap;

pub use csv::export_csv;
pub use mcap::{Counts, export_mcap};

use protocol::Mode;
use std::path::{Path, PathBuf};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    RunLog(#[from] world::runlog::RunLogError),
    #[error("writing {path}")]
    Mcap {
        path: String,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("{0}: no recording (<mode>/run.log) found")]
    NoRecording(String),
    #[error("--csv {0} is the run's own directory: its CSVs would be replaced; name another")]
    IntoTheRun(String),
}

/// The recordings of run directory `dir`, by mode.
fn recordings(dir: &Path) -> Result<Vec<(Mode, PathBuf)>, ExportError> {
    let logs: Vec<(Mode, PathBuf)> = Mode::ALL
        .into_iter()
        .map(|m| (m, dir.join(m.as_str()).join("run.log")))
        .filter(|(_, log)| log.exists())
        .collect();
    if logs.is_empty() {
        return Err(ExportError::NoRecording(dir.display().to_string()));
    }
    Ok(logs)
}
