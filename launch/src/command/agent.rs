//! `launch agent`: one robot's agent process, from the `agent` library.

use super::Executable;
use agent::process::{AgentArgs, AgentExit};
use anyhow::Context;

#[derive(Debug, Clone, clap::Args)]
pub struct Agent {
    #[command(flatten)]
    pub args: AgentArgs,
}

impl Executable for Agent {
    fn execute(self) -> anyhow::Result<()> {
        let robot = self.args.robot;
        match agent::process::run(&self.args).with_context(|| format!("agent {robot}"))? {
            AgentExit::Finished { .. } => Ok(()),
            AgentExit::Stopped => anyhow::bail!("agent {robot}: stopped by a signal"),
        }
    }
}
