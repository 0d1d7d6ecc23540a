//! `launch export DIR --mcap FILE`: the run's recordings as an MCAP file for Foxglove.

use super::Executable;
use anyhow::Context;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct Export {
    /// A run directory, holding <mode>/run.log.
    pub dir: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub mcap: PathBuf,
    /// One message per channel every K ticks (and at the last tick).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

impl Executable for Export {
    fn execute(self) -> anyhow::Result<()> {
        let counts = crate::export::export_mcap(&self.dir, &self.mcap, self.every)
            .with_context(|| format!("exporting {}", self.dir.display()))?;
        for (topic, n) in &counts {
            println!("{topic:<24} {n} messages");
        }
        println!("wrote {}", self.mcap.display());
        Ok(())
    }
}
