//! `launch host`: the host agent of a machine that runs some of a run's robots. It waits for the
//! world's host to ask, starts its agents, bridges their services over Zenoh, and reports them.

use super::Executable;
#[cfg(feature = "hosts")]
use anyhow::Context;
use std::path::PathBuf;
#[cfg(feature = "hosts")]
use std::sync::{
    Arc,
    atomic::{AtomicBool, Ordering},
};

#[derive(Debug, Clone, clap::Args)]
pub struct Host {
    /// The run's hosts file (the same as the world's host's).
    #[arg(long, value_name = "FILE")]
    pub hosts: PathBuf,
    /// Which host of the file this machine is.
    #[arg(long)]
    pub name: String,
    /// Where the host keeps each run's scenario and agents.log (default `/tmp/swp-<uid>/hosts`).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Stop a run's agents when the world's host has been silent this long, seconds (it sends
    /// at least every 0.25 s while it lives).
    #[arg(long, default_value_t = 30.0, value_parser = protocol::program::positive_seconds, allow_negative_numbers = true)]
    pub world_timeout: f64,
}

#[cfg(not(feature = "hosts"))]
impl Executable for Host {
    fn execute(self) -> anyhow::Result<()> {
        Err(crate::hosts::BridgeError::NotBuilt.into())
    }
}

#[cfg(feature = "hosts")]
impl Executable for Host {
    fn execute(self) -> anyhow::Result<()> {
        let file = protocol::hosts::HostsFile::read(&self.hosts)?;
        let me = (file.index_of(&self.name)).with_context(|| self.hosts.display().to_string())?;
        anyhow::ensure!(
            me != 0,
            "'{}' is the world's host of {}: run `launch run --hosts {}` there instead",
            self.name,
            self.hosts.display(),
            self.hosts.display()
        );
        let stop = Arc::new(AtomicBool::new(false));
        {
            let stop = stop.clone();
            ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
                .context("installing the signal handler")?;
        }
        let opts = launch_host_options(&self)?;
        crate::hosts::serve(&file, me, &opts, &stop)
            .with_context(|| format!("host {}", self.name))?;
        Ok(())
    }
}

#[cfg(feature = "hosts")]
fn launch_host_options(h: &Host) -> anyhow::Result<crate::hosts::HostOptions> {
    Ok(crate::hosts::HostOptions {
        exe: std::env::current_exe().context("locating the launch executable")?,
        dir: h.dir.clone().unwrap_or_else(crate::hosts::host_dir),
        world_timeout: std::time::Duration::from_secs_f64(h.world_timeout),
    })
}
