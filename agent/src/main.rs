use anyhow::Context;
use clap::Parser;
use std::process::ExitCode;

/// One robot of a swarm run, as its own process: reads the world's snapshots from shared memory,
/// computes its control input and α*, and publishes them.
#[derive(Debug, Parser)]
#[command(name = "agent", version, about)]
struct Cli {
    /// Print the hash of the sources this executable was built from, and exit (`launch` asks
    /// before it runs robots with this executable).
    #[arg(long)]
    build_id: bool,
    #[command(flatten)]
    args: agent::process::AgentArgs,
}

/// `--build-id` alone, before the robot's arguments are required.
#[derive(Debug, Parser)]
#[command(
    ignore_errors = true,
    disable_help_flag = true,
    disable_version_flag = true
)]
struct Query {
    #[arg(long)]
    build_id: bool,
}

fn main() -> ExitCode {
    if Query::parse().build_id {
        println!("{:016x}", agent::BUILD_ID);
        return ExitCode::SUCCESS;
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match agent::process::run(&cli.args).with_context(|| format!("agent {}", cli.args.robot)) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod cli_tests {
    use super::*;

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        <Cli as clap::CommandFactory>::command().debug_assert();
        <Query as clap::CommandFactory>::command().debug_assert();
    }
}
