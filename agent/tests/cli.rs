//! The `agent` program on its own: help, and bad input refused with the field and the value.
//!
//! Being an integration test of the `agent` crate, this file also makes `cargo test` build the
//! `agent` executable that the tests crate's tests run (`tests::bin`): moved there, a fresh
//! `cargo test --workspace --release` leaves it unbuilt.
//! Its checks are the tests crate's ([`tests::cli`], a dev-dependency), which bound each run.

use tests::cli::{assert_help_lists, assert_refused};

const AGENT: &str = env!("CARGO_BIN_EXE_agent");

#[test]
fn help_lists_the_run_options() {
    let opts = [
        "--run-id",
        "--robot",
        "--mode",
        "--scenario",
        "--set",
        "--world-timeout",
    ];
    assert_help_lists(AGENT, &["--help"], &opts);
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
        assert_refused(AGENT, args, &[needle]);
    }
}
