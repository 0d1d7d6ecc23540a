//! `launch report DIR`: the figures (PNG and SVG) and report.md of a run directory.

use super::Executable;
use crate::report::RunSummary;
use anyhow::Context;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct Report {
    /// A run directory, holding summary.json and `<mode>/` outputs.
    pub dir: PathBuf,
}

impl Executable for Report {
    fn execute(self) -> anyhow::Result<()> {
        let summary = RunSummary::read(&self.dir)
            .with_context(|| format!("reading {}/summary.json", self.dir.display()))?;
        let figures = crate::figures::write_report(&self.dir, &summary)?;
        for f in &figures {
            println!("figure  {}", f.display());
        }
        println!("report  {}", self.dir.join("report.md").display());
        Ok(())
    }
}
