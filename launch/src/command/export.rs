//! `launch export DIR --mcap FILE | --csv OUT`: the run's recordings as an MCAP file for
//! Foxglove, or as the run's CSVs again at another resolution.

use super::Executable;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("into").required(true).multiple(true).args(["mcap", "csv"])))]
pub struct Export {
    /// A run directory, holding `<mode>/run.log`.
    pub dir: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// A directory to write `<mode>/trajectory.csv`, contacts.csv and energy.csv into, as the run
    /// writes them with `--record-every` = `--every` (not the run's own directory).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// One MCAP message per channel, or one trajectory and energy row, every K ticks (and at the
    /// last tick).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

impl Executable for Export {
    fn execute(self) -> anyhow::Result<()> {
        // Every error names the file or directory it is about.
        if let Some(file) = &self.mcap {
            let counts = crate::export::export_mcap(&self.dir, file, self.every)?;
            for (topic, n) in &counts {
                println!("{topic:<24} {n} messages");
            }
            println!("wrote {}", file.display());
        }
        if let Some(out) = &self.csv {
            let written = crate::export::export_csv(&self.dir, out, self.every)?;
            for dir in written {
                println!("wrote {}/{{trajectory,contacts,energy}}.csv", dir.display());
            }
        }
        Ok(())
    }
}
