//! `launch nodes list`: the world and the agents of each live run, alive or dead.

use super::Executable;
use crate::inspect;
use clap::Subcommand;
use std::io::Write as _;

#[derive(Debug, Clone, clap::Args)]
pub struct Nodes {
    #[command(subcommand)]
    pub verb: NodesVerb,
}

#[derive(Debug, Clone, Subcommand)]
pub enum NodesVerb {
    /// The nodes of every live run (or of --run).
    List {
        #[arg(long)]
        run: Option<String>,
    },
}

impl Executable for Nodes {
    fn execute(self) -> anyhow::Result<()> {
        let NodesVerb::List { run } = self.verb;
        let runs = inspect::select_many(run.as_deref())?;
        let mut out = crate::output::stdout();
        writeln!(out, "{:<40} {:<14} {:>8}  STATE", "RUN", "NODE", "PID")?;
        for e in runs {
            for n in inspect::list_nodes(&e)? {
                let pid = n.pid.map_or("-".into(), |p| p.to_string());
                writeln!(out, "{:<40} {:<14} {:>8}  {}", n.run, n.name, pid, n.state)?;
            }
        }
        Ok(())
    }
}
