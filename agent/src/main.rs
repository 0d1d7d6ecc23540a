use anyhow::Context;
use clap::Parser;
use std::process::ExitCode;

/// One robot of a swarm run, as its own process: reads the world's snapshots from shared memory,
/// computes its control input and α*, and publishes them.
#[derive(Debug, Parser)]
#[command(name = "agent", version, about)]
struct Cli {
    #[command(flatten)]
    args: agent::process::AgentArgs,
}

fn main() -> ExitCode {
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
