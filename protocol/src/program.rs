//! The command line the run's own programs (`world`, `agent`) share: `--build-id`, which
//! `launch` asks of an executable before it runs the world or robots with it, given alone.

use clap::{ArgMatches, Args, Command, CommandFactory, FromArgMatches, Parser};

/// A program's command line: `--build-id` alone, or the program's own arguments.
#[derive(Debug, Parser)]
#[command(version)]
struct ProgramCli<A: Args> {
    /// Print the hash of the sources this executable was built from, and exit (`launch` asks
    /// before it runs this executable). Given alone: the other arguments are not required with
    /// it.
    #[arg(long, exclusive = true)]
    build_id: bool,
    #[command(flatten)]
    args: A,
}

/// What a program's command line asks for.
#[derive(Debug, PartialEq)]
pub enum Asked<A> {
    /// `--build-id`: print the build id and exit.
    BuildId,
    /// A run with these arguments.
    Run(A),
}

/// A number of seconds, 0 or more, that a `Duration` holds: a command-line value parser.
pub fn seconds(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|&v| std::time::Duration::try_from_secs_f64(v).is_ok())
        .ok_or_else(|| "expected a number of seconds, 0 or more and below 2^64".to_string())
}

/// As [`seconds`], but more than 0: a command-line value parser.
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    seconds(s)
        .ok()
        .filter(|&v| v > 0.0)
        .ok_or_else(|| "expected a positive number of seconds, below 2^64".to_string())
}

/// The command line of program `name` with arguments `A`; `about` is the first line of its
/// `--help`.
pub fn command<A: Args>(name: &'static str, about: &'static str) -> Command {
    ProgramCli::<A>::command()
        .name(name)
        .bin_name(name)
        .about(about)
        .long_about(None)
}

/// What `matches` of [`command`] ask. One parse of the command line: `--build-id` is looked
/// at before the program's arguments are taken from it, which it need not carry.
pub fn asked<A: Args>(matches: &ArgMatches) -> Result<Asked<A>, clap::Error> {
    if matches.get_flag("build_id") {
        return Ok(Asked::BuildId);
    }
    Ok(Asked::Run(ProgramCli::<A>::from_arg_matches(matches)?.args))
}

/// Parses `args` (the program's name first) as program `name`.
pub fn try_parse_from<A: Args>(
    name: &'static str,
    about: &'static str,
    args: &[&str],
) -> Result<Asked<A>, clap::Error> {
    asked(&command::<A>(name, about).try_get_matches_from(args)?)
}

/// Parses this process's command line as program `name`; on bad input, clap's message and
/// exit status.
pub fn parse<A: Args>(name: &'static str, about: &'static str) -> Asked<A> {
    let matches = command::<A>(name, about).get_matches();
    asked(&matches).unwrap_or_else(|e| e.exit())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::error::ErrorKind;

    #[derive(Debug, PartialEq, Args)]
    struct Robot {
        #[arg(long)]
        run_id: String,
        #[arg(long)]
        robot: usize,
    }

    fn parse_from(args: &[&str]) -> Result<Asked<Robot>, clap::Error> {
        try_parse_from("robot", "A robot.", args)
    }

    /// clap's own check of the definition: names, conflicts, defaults, value parsers.
    #[test]
    fn the_command_line_is_well_formed() {
        command::<Robot>("robot", "A robot.").debug_assert();
    }

    #[test]
    fn build_id_is_asked_alone_and_a_run_needs_its_arguments() {
        assert_eq!(
            parse_from(&["robot", "--build-id"]).unwrap(),
            Asked::BuildId
        );
        let both = parse_from(&["robot", "--build-id", "--robot", "3"]).unwrap_err();
        assert_eq!(both.kind(), ErrorKind::ArgumentConflict);
        let missing = parse_from(&["robot", "--robot", "3"]).unwrap_err();
        assert_eq!(missing.kind(), ErrorKind::MissingRequiredArgument);
        assert!(missing.to_string().contains("--run-id"), "{missing}");
        let run = parse_from(&["robot", "--run-id", "r", "--robot", "3"]).unwrap();
        let robot = Robot {
            run_id: "r".into(),
            robot: 3,
        };
        assert_eq!(run, Asked::Run(robot));
    }

    #[test]
    fn help_names_the_program_and_its_flag() {
        let help = command::<Robot>("robot", "A robot.")
            .render_help()
            .to_string();
        assert!(help.starts_with("A robot."), "{help}");
        assert!(help.contains("Usage: robot"), "{help}");
        assert!(help.contains("--build-id"), "{help}");
    }
}
