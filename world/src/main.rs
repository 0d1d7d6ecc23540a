use anyhow::Context;
use clap::Parser;
use std::process::ExitCode;

/// The world of a swarm run, as its own process: integrates the physics, senses the obstacle,
/// keeps the metrics and the energy ledger, and steps its agents in lock-step over shared memory.
#[derive(Debug, Parser)]
#[command(name = "world", version, about)]
struct Cli {
    #[command(flatten)]
    args: world::process::WorldArgs,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match world::process::run(&cli.args)
        .with_context(|| format!("world of run {}", cli.args.run_id))
    {
        Ok(world::process::WorldExit::Finished(o)) => {
            println!("{}", result_line(&o.summary));
            ExitCode::SUCCESS
        }
        Ok(world::process::WorldExit::Stopped) => {
            eprintln!("world: stopped by a signal");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn result_line(s: &world::ModeSummary) -> String {
    format!(
        "ticks {} trajectory_hash {} cost median {:?} wall {:.3} s",
        s.ticks, s.trajectory_hash, s.cost.median, s.wall_s
    )
}

#[cfg(test)]
mod cli_tests {
    use super::*;

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        <Cli as clap::CommandFactory>::command().debug_assert();
    }
}
