use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser};
use std::process::ExitCode;

/// One robot of a swarm run, as its own process: reads the world's snapshots from shared memory,
/// computes its control input and α*, and publishes them.
#[derive(Debug, Parser)]
#[command(name = "agent", version, about)]
struct Cli {
    /// Print the hash of the sources this executable was built from, and exit (`launch` asks
    /// before it runs robots with this executable). Given alone: the robot's arguments are not
    /// required with it.
    #[arg(long, exclusive = true)]
    build_id: bool,
    #[command(flatten)]
    args: agent::process::AgentArgs,
}

fn main() -> ExitCode {
    // One parse of the command line: `--build-id` is looked at before the robot's arguments
    // are taken from it, which it need not carry.
    let matches = Cli::command().get_matches();
    if matches.get_flag("build_id") {
        println!("{:016x}", agent::BUILD_ID);
        return ExitCode::SUCCESS;
    }
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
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
        Cli::command().debug_assert();
    }

    #[test]
    fn build_id_is_asked_alone_and_a_robot_needs_its_arguments() {
        let parse = |args: &[&str]| Cli::command().try_get_matches_from(args);
        assert!(
            parse(&["agent", "--build-id"])
                .unwrap()
                .get_flag("build_id")
        );
        let both = parse(&["agent", "--build-id", "--robot", "3"]).unwrap_err();
        assert_eq!(both.kind(), clap::error::ErrorKind::ArgumentConflict);
        let m = parse(&["agent", "--robot", "3"]).unwrap_err();
        assert_eq!(m.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        assert!(m.to_string().contains("--run-id"), "{m}");
        let m = parse(&["agent", "--run-id", "r", "--robot", "3"]).unwrap();
        assert!(!m.get_flag("build_id"));
        let cli = Cli::from_arg_matches(&m).unwrap();
        assert_eq!((cli.args.run_id.as_str(), cli.args.robot), ("r", 3));
    }
}
