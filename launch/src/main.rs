use clap::Parser;
use launch::command::{Cli, Executable};
use std::io::IsTerminal;
use std::process::ExitCode;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

fn main() -> ExitCode {
    let bound = launch::log_bound::LogBound::new(std::io::stderr);
    let held = bound.held();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // Zenoh warns of settings chosen on purpose (gossip off): its errors only.
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error"));
    tracing_subscriber::registry()
        .with(filter)
        .with(bound)
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(std::io::stderr().is_terminal()),
        )
        .init();
    let result = Cli::parse().command().execute();
    held.report();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of the output left (`| head`, `| grep -q`): nothing more is wanted.
        Err(e) if launch::output::reader_left(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
