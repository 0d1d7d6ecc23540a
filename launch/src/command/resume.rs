//! `launch resume`: start a run paused before tick 0 (`launch run --pause-at-start`).

use super::Executable;
use crate::inspect;

#[derive(Debug, Clone, clap::Args)]
pub struct Resume {
    /// A live run's id or a prefix of it; every run it matches is resumed.
    #[arg(long)]
    pub run: Option<String>,
    /// Fail when the world has not taken the start after this long, seconds.
    #[arg(long, default_value_t = 10.0, value_parser = protocol::program::seconds, allow_negative_numbers = true)]
    pub timeout: f64,
}

impl Executable for Resume {
    fn execute(self) -> anyhow::Result<()> {
        let entries: Vec<_> = match &self.run {
            Some(id) => protocol::shm::RunEntry::live()
                .into_iter()
                .filter(|e| e.run_id.starts_with(id.as_str()))
                .collect(),
            None => inspect::select_many(None)?,
        };
        anyhow::ensure!(
            !entries.is_empty(),
            "no live run matches '{}'",
            self.run.clone().unwrap_or_default()
        );
        let timeout = std::time::Duration::from_secs_f64(self.timeout);
        for e in entries {
            inspect::resume(&e, timeout)?;
            println!("resumed {}", e.run_id);
        }
        Ok(())
    }
}
