//! `launch export --csv`: the CSVs a run writes (`<mode>/trajectory.csv`, `contacts.csv`,
//! `energy.csv`), written again from its recordings every K ticks, as the run would have
//! written them with `--record-every K`.

use super::{ExportError, recordings};
use std::path::{Path, PathBuf};

/// Writes `out/<mode>/{trajectory,contacts,energy}.csv` from the recordings in `dir`, the
/// trajectory and the energy every `every` ticks and at the last tick; returns the directories
/// written, by mode.
pub fn export_csv(dir: &Path, out: &Path, every: u64) -> Result<Vec<PathBuf>, ExportError> {
    let logs = recordings(dir)?;
    if same_directory(dir, out) {
        return Err(ExportError::IntoTheRun(out.display().to_string()));
    }
    let mut written = Vec::new();
    for (mode, log) in logs {
        let into = out.join(mode.as_str());
        world::runlog::replay_to_csv(&log, &crate::inprocess::ReferenceLaw, &into, every)?;
        written.push(into);
    }
    Ok(written)
}

/// Whether `a` and `b` name one directory (`b` need not exist yet).
fn same_directory(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}
