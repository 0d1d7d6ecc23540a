use anyhow::Context;
use protocol::program::{self, Asked};
use std::process::ExitCode;

/// The first line of `agent --help`.
const ABOUT: &str = "One robot of a swarm run, as its own process: reads the world's snapshots \
from shared memory, computes its control input and α*, and publishes them";

fn main() -> ExitCode {
    let args = match program::parse::<agent::process::AgentArgs>("agent", ABOUT) {
        Asked::BuildId => {
            println!("{:016x}", agent::BUILD_ID);
            return ExitCode::SUCCESS;
        }
        Asked::Run(args) => args,
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match agent::process::run(&args).with_context(|| format!("agent {}", args.robot)) {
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
    use agent::process::AgentArgs;

    fn parse(args: &[&str]) -> Result<Asked<AgentArgs>, clap::Error> {
        program::try_parse_from("agent", ABOUT, args)
    }

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        program::command::<AgentArgs>("agent", ABOUT).debug_assert();
    }

    #[test]
    fn build_id_is_asked_alone_and_a_robot_needs_its_arguments() {
        assert!(matches!(
            parse(&["agent", "--build-id"]),
            Ok(Asked::BuildId)
        ));
        let m = parse(&["agent", "--robot", "3"]).unwrap_err();
        assert_eq!(m.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        assert!(m.to_string().contains("--run-id"), "{m}");
        match parse(&["agent", "--run-id", "r", "--robot", "3"]) {
            Ok(Asked::Run(a)) => assert_eq!((a.run_id.as_str(), a.robot), ("r", 3)),
            other => panic!("{other:?}"),
        }
    }
}
