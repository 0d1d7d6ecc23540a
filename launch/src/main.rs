use clap::Parser;
use launch::command::{Cli, Executable};
use std::process::ExitCode;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                // Zenoh warns of settings chosen on purpose (gossip off): its errors only.
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error")),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command().execute() {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of the output left (`| head`, `| grep -q`): nothing more is wanted.
        Err(e) if launch::output::reader_left(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
