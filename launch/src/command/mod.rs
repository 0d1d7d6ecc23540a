//! The command line: one module per verb, each an [`Executable`].

mod run;

pub use run::Run;

use clap::{Parser, Subcommand};

/// A verb of the command line.
pub trait Executable {
    fn execute(self) -> anyhow::Result<()>;
}

/// Decentralized, passivity-preserving interaction control for multi-robot systems.
#[derive(Debug, Parser)]
#[command(name = "launch", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario (the paper's 64-robot experiment by default) and write its results.
    Run(Run),
}

impl Executable for Command {
    fn execute(self) -> anyhow::Result<()> {
        match self {
            Command::Run(c) => c.execute(),
        }
    }
}
