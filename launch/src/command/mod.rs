//! The command line: one module per verb, each an [`Executable`].

mod agent;
mod bench;
mod clean;
mod export;
mod host;
mod nodes;
mod replay;
mod report;
mod resume;
mod run;
mod sweep;
mod topics;
mod world;

pub use agent::Agent;
pub use bench::{BenchCmd, BenchPeer};
pub use clean::{Clean, stale};
pub use export::Export;
pub use host::Host;
pub use nodes::Nodes;
pub use replay::Replay;
pub use report::Report;
pub use resume::Resume;
pub use run::Run;
pub use sweep::Sweep;
pub use topics::Topics;
pub use world::World;

use clap::{Parser, Subcommand};

/// A verb of the command line.
pub trait Executable {
    fn execute(self) -> anyhow::Result<()>;
}

/// Decentralized, passivity-preserving interaction control for multi-robot systems.
#[derive(Debug, Parser)]
#[command(name = "launch", version, about)]
pub struct Cli {
    /// What to do; `run` with its defaults (the paper's experiment) when absent.
    #[command(subcommand)]
    pub command: Option<Command>,
}

impl Cli {
    /// The verb to execute.
    pub fn command(self) -> Command {
        self.command.unwrap_or_else(|| {
            Command::Run(
                <Run as clap::FromArgMatches>::from_arg_matches(
                    &<Run as clap::Args>::augment_args(clap::Command::new("run"))
                        .get_matches_from(["run"]),
                )
                .expect("run's defaults parse"),
            )
        })
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario (the paper's 64-robot experiment by default) and write its results.
    Run(Run),
    /// Inspect the services of live runs: list, echo, hz.
    Topics(Topics),
    /// List the nodes (world, agents) of live runs.
    Nodes(Nodes),
    /// Start a run paused before tick 0.
    Resume(Resume),
    /// Measure ticks per second against the in-process run and the wake-up floor, for several N.
    Bench(BenchCmd),
    /// The ping-pong peer of `launch bench` (internal).
    #[command(hide = true)]
    BenchPeer(BenchPeer),
    /// Remove the shared memory of crashed runs (runs with no live process); live runs are left alone.
    Clean(Clean),
    /// Write the figures and report.md of a run directory.
    Report(Report),
    /// Export a run's recordings: an MCAP file for Foxglove, or the run's CSVs at another resolution.
    Export(Export),
    /// Re-derive a run's summary from its recordings (`<mode>/run.log`) alone.
    Replay(Replay),
    /// Run a parameter study (axes of values, seeds, sizes) in process on every core.
    Sweep(Sweep),
    /// Run the agents a world's host asks for: this machine is one host of a hosts file.
    Host(Host),
    /// Act as the world process of a run (what `launch run` starts; also by hand).
    World(World),
    /// Act as one robot's agent process of a run (what `launch run` starts; also by hand).
    Agent(Agent),
}

impl Executable for Command {
    fn execute(self) -> anyhow::Result<()> {
        match self {
            Command::Run(c) => c.execute(),
            Command::Replay(c) => c.execute(),
            Command::Sweep(c) => c.execute(),
            Command::Export(c) => c.execute(),
            Command::Report(c) => c.execute(),
            Command::Topics(c) => c.execute(),
            Command::Nodes(c) => c.execute(),
            Command::Resume(c) => c.execute(),
            Command::Clean(c) => c.execute(),
            Command::Bench(c) => c.execute(),
            Command::BenchPeer(c) => c.execute(),
            Command::Host(c) => c.execute(),
            Command::World(c) => c.execute(),
            Command::Agent(c) => c.execute(),
        }
    }
}

#[cfg(test)]
mod cli_tests {
    use super::*;
    use clap::{Parser, error::ErrorKind};

    /// How clap takes `launch <verb...> <args...>`: Ok, or the kind of its error.
    fn parse_after(verb: &[&str], args: &[&str]) -> Result<(), ErrorKind> {
        let argv = ["launch"].iter().chain(verb).chain(args);
        Cli::try_parse_from(argv).map(|_| ()).map_err(|e| e.kind())
    }

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        <Cli as clap::CommandFactory>::command().debug_assert();
    }

    /// run's options of --hosts and of --view need them.
    #[test]
    fn run_takes_the_options_of_hosts_and_view_with_them() {
        let parse = |args: &[&str]| parse_after(&["run"], args);
        let missing = Err(ErrorKind::MissingRequiredArgument);
        assert_eq!(parse(&["--link-timeout", "1"]), missing);
        assert_eq!(parse(&["--view-rate", "5"]), missing);
        assert_eq!(parse(&["--hosts", "h.toml", "--link-timeout", "1"]), Ok(()));
        assert_eq!(parse(&["--view", "--view-rate", "5"]), Ok(()));
    }

    /// bench's options of the runtime's rows are not --sweep's, and --sweep-cases is only its.
    #[test]
    fn bench_takes_the_options_of_what_it_measures() {
        let parse = |args: &[&str]| parse_after(&["bench"], args);
        let conflict = Err(ErrorKind::ArgumentConflict);
        for rows_only in [
            ["--robots", "16"],
            ["--ticks", "100"],
            ["--mode", "nominal"],
            ["--round-trips", "200"],
            ["--realtime-ticks", "0"],
        ] {
            assert_eq!(parse(&[&rows_only[..], &["--sweep"]].concat()), conflict);
            assert_eq!(parse(&rows_only), Ok(()), "{rows_only:?}");
        }
        let missing = Err(ErrorKind::MissingRequiredArgument);
        assert_eq!(parse(&["--sweep-cases", "8"]), missing);
        assert_eq!(parse(&["--sweep", "--sweep-cases", "8"]), Ok(()));
    }

    /// topics' numbers are refused by clap where they are none the command can use.
    #[test]
    fn topics_refuse_numbers_they_cannot_use() {
        let parse = |args: &[&str]| parse_after(&["topics"], args);
        let invalid = Err(ErrorKind::ValueValidation);
        for w in ["-1", "0", "nan", "inf", "1e300"] {
            assert_eq!(parse(&["list", "--window", w]), invalid, "--window {w}");
            let hz = ["hz", "world/state", "--duration", w];
            assert_eq!(parse(&hz), invalid, "--duration {w}");
        }
        assert_eq!(parse(&["list", "--window", "0.2"]), Ok(()));
        assert_eq!(parse(&["hz", "world/state", "--window", "0"]), invalid);
        assert_eq!(parse(&["echo", "world/state", "--count", "0"]), invalid);
        let both = ["echo", "world/state", "--once", "--count", "3"];
        assert_eq!(parse(&both), Err(ErrorKind::ArgumentConflict));
    }

    /// Seconds and rates that no `Duration` holds are refused when parsed, not where a
    /// conversion would panic.
    #[test]
    fn durations_and_rates_are_refused_beyond_what_a_duration_holds() {
        let parse = |args: &[&str]| parse_after(&[], args);
        let invalid = Err(ErrorKind::ValueValidation);
        for big in ["1e300", "-1", "nan"] {
            for args in [
                &["run", "--hold-start", big][..],
                &["run", "--startup-timeout", big],
                &["run", "--hosts", "h.toml", "--link-timeout", big],
                &["resume", "--timeout", big],
                &[
                    "host",
                    "--hosts",
                    "h.toml",
                    "--name",
                    "a",
                    "--world-timeout",
                    big,
                ],
                &[
                    "agent",
                    "--run-id",
                    "x",
                    "--robot",
                    "0",
                    "--world-timeout",
                    big,
                ],
            ] {
                assert_eq!(parse(args), invalid, "{args:?}");
            }
        }
        for slow in ["1e-300", "0", "inf"] {
            assert_eq!(parse(&["run", "--view", "--view-rate", slow]), invalid);
            assert_eq!(parse(&["run", "--sync", "paced", "--rate", slow]), invalid);
        }
        assert_eq!(parse(&["run", "--hold-start", "0"]), Ok(()));
        // A host's silence is timed by a positive number of seconds.
        assert_eq!(
            parse(&["run", "--hosts", "h", "--link-timeout", "0"]),
            invalid
        );
        let host = [
            "host",
            "--hosts",
            "h",
            "--name",
            "a",
            "--world-timeout",
            "0",
        ];
        assert_eq!(parse(&host), invalid);
        assert_eq!(
            parse(&["run", "--sync", "paced", "--rate", "0.001"]),
            Ok(())
        );
    }

    /// An option of one of replay's ways is refused without that way, and two ways together.
    #[test]
    fn replay_takes_the_options_of_the_way_it_runs() {
        let parse = |args: &[&str]| parse_after(&["replay", "runs/x"], args);
        for ok in [
            &[][..],
            &["--out", "o"],
            &[
                "--publish",
                "--rate",
                "5",
                "--mode",
                "nominal",
                "--run-id",
                "r",
            ],
            &["--view", "--view-rate", "10", "--every", "2"],
        ] {
            assert_eq!(parse(ok), Ok(()), "{ok:?}");
        }
        let missing = Err(ErrorKind::MissingRequiredArgument);
        for alone in [["--rate", "5"], ["--mode", "nominal"], ["--run-id", "r"]] {
            assert_eq!(parse(&alone), missing, "{alone:?}");
        }
        for alone in [["--view-rate", "10"], ["--every", "2"]] {
            assert_eq!(parse(&alone), missing, "{alone:?}");
        }
        let conflict = Err(ErrorKind::ArgumentConflict);
        assert_eq!(parse(&["--publish", "--view"]), conflict);
        assert_eq!(parse(&["--out", "o", "--publish"]), conflict);
        assert_eq!(parse(&["--out", "o", "--view"]), conflict);
    }
}
