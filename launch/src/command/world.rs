//! `launch world`: the world process of a run, from the `world` library.

use super::Executable;
use anyhow::Context;
use world::process::{WorldArgs, WorldExit};

#[derive(Debug, Clone, clap::Args)]
pub struct World {
    #[command(flatten)]
    pub args: WorldArgs,
}

impl Executable for World {
    fn execute(self) -> anyhow::Result<()> {
        match world::process::run(&self.args)
            .with_context(|| format!("world of run {}", self.args.run_id))?
        {
            WorldExit::Finished(_) => Ok(()),
            WorldExit::Stopped => {
                anyhow::bail!("world of run {}: stopped by a signal", self.args.run_id)
            }
        }
    }
}
