use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser};
use std::process::ExitCode;

/// The world of a swarm run, as its own process: integrates the physics, senses the obstacle,
/// keeps the metrics and the energy ledger, and steps its agents in lock-step over shared memory.
#[derive(Debug, Parser)]
#[command(name = "world", version, about)]
struct Cli {
    /// Print the hash of the sources this executable was built from, and exit (`launch` asks
    /// before it runs a world with this executable). Given alone: the run's arguments are not
    /// required with it.
    #[arg(long, exclusive = true)]
    build_id: bool,
    #[command(flatten)]
    args: world::process::WorldArgs,
}

fn main() -> ExitCode {
    // One parse of the command line: `--build-id` is looked at before the run's arguments are
    // taken from it, which it need not carry.
    let matches = Cli::command().get_matches();
    if matches.get_flag("build_id") {
        println!("{:016x}", world::BUILD_ID);
        return ExitCode::SUCCESS;
    }
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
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
        Cli::command().debug_assert();
    }

    #[test]
    fn build_id_is_asked_alone_and_a_world_needs_its_arguments() {
        let parse = |args: &[&str]| Cli::command().try_get_matches_from(args);
        assert!(
            parse(&["world", "--build-id"])
                .unwrap()
                .get_flag("build_id")
        );
        let both = parse(&["world", "--build-id", "--run-id", "r"]).unwrap_err();
        assert_eq!(both.kind(), clap::error::ErrorKind::ArgumentConflict);
        let m = parse(&["world", "--mode", "tunable"]).unwrap_err();
        assert_eq!(m.kind(), clap::error::ErrorKind::MissingRequiredArgument);
        assert!(m.to_string().contains("--run-id"), "{m}");
        let m = parse(&["world", "--run-id", "r"]).unwrap();
        assert!(!m.get_flag("build_id"));
        let cli = Cli::from_arg_matches(&m).unwrap();
        assert_eq!(cli.args.run_id.as_str(), "r");
    }
}
