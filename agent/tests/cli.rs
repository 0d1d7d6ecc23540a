//! The `agent` program on its own: help, and bad input refused with the field and the value.
//!
//! Being an integration test of the `agent` crate, this file also makes `cargo test` build the
//! `agent` executable that the tests crate's tests run (`tests::bin`): moved there, a fresh
//! `cargo test --workspace --release` leaves it unbuilt.
//! Its runs are bounded as the tests crate's are ([`tests::bounded`], a dev-dependency).

use std::process::Command;
use tests::bounded::Bounded;

fn agent(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(args)
        .bounded_output()
}

#[test]
fn help_lists_the_run_options() {
    let o = agent(&["--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for opt in [
        "--run-id",
        "--robot",
        "--mode",
        "--scenario",
        "--set",
        "--world-timeout",
    ] {
        assert!(help.contains(opt), "{opt} missing from agent --help");
    }
}

#[test]
fn bad_input_is_refused_in_one_line() {
    for (args, needle) in [
        (
            &["--run-id", "ok", "--robot", "8", "-n", "8"][..],
            "robot 8 does not exist in a run of 8 robots",
        ),
        (&["--run-id", "a/b", "--robot", "0"][..], "a/b"),
        (
            &["--run-id", "ok", "--robot", "0", "--set", "mass=0"][..],
            "mass = 0",
        ),
        (
            &["--run-id", "ok", "--robot", "0", "--world-timeout", "0"][..],
            "--world-timeout 0",
        ),
    ] {
        let o = agent(args);
        assert!(!o.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(needle) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
}
