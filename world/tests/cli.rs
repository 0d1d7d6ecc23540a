//! The `world` program on its own: help, and bad input refused with the field and the value.
//!
//! Being an integration test of the `world` crate, this file also makes `cargo test` build the
//! `world` executable that the tests crate's tests run (`tests::bin`): moved there, a fresh
//! `cargo test --workspace --release` leaves it unbuilt.
//! Its checks are the tests crate's ([`tests::cli`], a dev-dependency), which bound each run.

use tests::cli::{assert_help_lists, assert_refused, run};

const WORLD: &str = env!("CARGO_BIN_EXE_world");

#[test]
fn help_lists_the_run_options() {
    let opts = [
        "--run-id",
        "--mode",
        "--scenario",
        "--set",
        "--out",
        "--startup-timeout",
        "--hold-start",
    ];
    assert_help_lists(WORLD, &["--help"], &opts);
}

#[test]
fn bad_input_is_refused_in_one_line() {
    for (args, needle) in [
        (&["--run-id", "bad_id"][..], "bad_id"),
        (&["--run-id", "ok", "--set", "delta_d=1"][..], "delta_d = 1"),
        (
            &["--run-id", "ok", "--hold-start", "nan"][..],
            "--hold-start NaN",
        ),
        (
            &["--run-id", "ok", "--tick-timeout", "1e300"][..],
            "--tick-timeout 1e300",
        ),
        (
            &["--run-id", "ok", "--startup-timeout", "-1"][..],
            "--startup-timeout -1",
        ),
    ] {
        assert_refused(WORLD, args, &[needle]);
    }
}

#[test]
fn names_the_agents_that_never_came() {
    let id = format!("wcli{}", std::process::id());
    let o = run(
        WORLD,
        &["--run-id", &id, "-n", "3", "--startup-timeout", "0.3"],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("3 of 3 agents have not connected: robots 0, 1, 2"),
        "{err}"
    );
    let run = protocol::shm::RunId::new(&id).unwrap();
    run.remove_leftovers();
}
