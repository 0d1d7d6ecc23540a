//! `launch replay DIR`: re-derive summary.json from the run's recordings alone.

use super::Executable;
use crate::report::{RunSummary, Transport};
use anyhow::Context;
use protocol::Mode;
use std::path::{Path, PathBuf};
use world::ModeOutcome;

#[derive(Debug, Clone, clap::Args)]
pub struct Replay {
    /// A run directory, holding `<mode>/run.log`.
    pub dir: PathBuf,
    /// Where to write the re-derived summary.json (default DIR/replay).
    #[arg(long, conflicts_with_all = ["publish", "view"])]
    pub out: Option<PathBuf>,
    /// Instead: re-publish the recording on the topics of a new run, for `launch topics`.
    #[arg(long, conflicts_with = "view")]
    pub publish: bool,
    /// With --publish: ticks per second (default 1/dt, the recorded rate).
    #[arg(long, requires = "publish", value_parser = world::process::positive_rate)]
    pub rate: Option<f64>,
    /// With --publish: the mode to re-publish.
    #[arg(long, requires = "publish", value_enum, default_value = "tunable")]
    pub mode: Mode,
    /// With --publish: the run id to publish under (default `replay-<generated>`).
    #[arg(long, requires = "publish")]
    pub run_id: Option<String>,
    /// Instead: serve the recording to Foxglove on ADDR, with its playback control (play,
    /// pause, seek, speed), until Ctrl-C; see docs/foxglove.md.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub view: Option<std::net::SocketAddr>,
    /// With --view: frames sent per second of wall time, at most.
    #[arg(long, requires = "view", default_value_t = 30.0, value_parser = world::process::positive_rate)]
    pub view_rate: f64,
    /// With --view: one frame every K ticks of the recording.
    #[arg(long, requires = "view", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

/// The recordings of a run directory, by mode.
pub fn recordings(dir: &Path) -> anyhow::Result<Vec<(Mode, PathBuf)>> {
    let found: Vec<(Mode, PathBuf)> = Mode::ALL
        .iter()
        .map(|&m| (m, dir.join(m.as_str()).join("run.log")))
        .filter(|(_, p)| p.exists())
        .collect();
    if found.is_empty() {
        anyhow::bail!("{}: no recording (<mode>/run.log) found", dir.display());
    }
    Ok(found)
}

/// Replays every recording of a run directory.
pub fn replay_dir(dir: &Path) -> anyhow::Result<RunSummary> {
    let mut outcomes: Vec<ModeOutcome> = Vec::new();
    let mut scenario = None;
    for (mode, path) in recordings(dir)? {
        let header = world::runlog::RunLogReader::open(&path)?.header;
        tracing::info!(%mode, path = %path.display(), "replaying");
        outcomes.push(world::runlog::replay(
            &path,
            &crate::inprocess::ReferenceLaw,
        )?);
        if scenario.get_or_insert(header.scenario.clone()) != &header.scenario {
            anyhow::bail!(
                "{}: the modes' recordings are of different scenarios",
                dir.display()
            );
        }
    }
    let scenario = scenario.context("no recording")?;
    Ok(RunSummary::new(scenario, Transport::Replay, &outcomes))
}

impl Executable for Replay {
    fn execute(self) -> anyhow::Result<()> {
        if let Some(addr) = self.view {
            let tracks = crate::view::load_all(&recordings(&self.dir)?, self.every)
                .with_context(|| format!("replaying {}", self.dir.display()))?;
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let flag = stop.clone();
            ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst))
                .context("installing the Ctrl-C handler")?;
            let options = crate::view::ViewOptions {
                addr,
                rate: self.view_rate,
            };
            crate::view::serve(tracks, options, &stop)?;
            return Ok(());
        }
        if self.publish {
            let log = self.dir.join(self.mode.as_str()).join("run.log");
            let base = match &self.run_id {
                Some(id) => protocol::shm::RunId::new(id)?,
                None => protocol::shm::RunId::new(&format!(
                    "replay-{}",
                    protocol::shm::RunId::generate()
                ))?,
            };
            let run = base.child(self.mode.as_str())?;
            let ticks = crate::republish::republish(&log, &run, self.rate)?;
            println!("re-published {ticks} ticks of {} as {run}", log.display());
            return Ok(());
        }
        let summary = replay_dir(&self.dir)?;
        let out = self.out.unwrap_or_else(|| self.dir.join("replay"));
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        let path = out.join("summary.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        print!("{}", summary.table());
        println!("replayed summary in {}", path.display());
        Ok(())
    }
}
