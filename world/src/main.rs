use anyhow::Context;
use protocol::program::{self, Asked};
use std::process::ExitCode;

/// The first line of `world --help`.
const ABOUT: &str = "The world of a swarm run, as its own process: integrates the physics, \
senses the obstacle, keeps the metrics and the energy ledger, and steps its agents in lock-step \
over shared memory";

fn main() -> ExitCode {
    let args = match program::parse::<world::process::WorldArgs>("world", ABOUT) {
        Asked::BuildId => {
            println!("{:016x}", world::BUILD_ID);
            return ExitCode::SUCCESS;
        }
        Asked::Run(args) => args,
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match world::process::run(&args).with_context(|| format!("world of run {}", args.run_id)) {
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
    use world::process::WorldArgs;

    fn parse(args: &[&str]) -> Result<Asked<WorldArgs>, clap::Error> {
        program::try_parse_from("world", ABOUT, args)
    }

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        program::command::<WorldArgs>("world", ABOUT).debug_assert();
    }

    #[test]
    fn build_id_is_asked_alone_and_a_world_needs_its_arguments() {
        assert!(matches!(
            parse(&["world", "--build-id"]),
            Ok(Asked::BuildId)
        ));
        let m = parse(&["world", "--mode", "tunable"]).unwrap_err();
        assert_eq!(m.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        assert!(m.to_string().contains("--run-id"), "{m}");
        match parse(&["world", "--run-id", "r"]) {
            Ok(Asked::Run(a)) => assert_eq!(a.run_id.as_str(), "r"),
            other => panic!("{other:?}"),
        }
    }
}
