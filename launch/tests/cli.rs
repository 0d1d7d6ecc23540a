//! Bad input never panics: it exits non-zero with one line naming the field and the value.
//!
//! Being an integration test of the `launch` crate, this file also makes `cargo test` build the
//! `launch` executable that the tests crate's tests run (`tests::bin`): moved there, a fresh
//! `cargo test --workspace --release` leaves it unbuilt.
//! Its checks are the tests crate's ([`tests::cli`], a dev-dependency), which bound each run.

const LAUNCH: &str = env!("CARGO_BIN_EXE_launch");

/// `launch args…` is refused in one line holding each of `needles`.
fn assert_refused(args: &[&str], needles: &[&str]) {
    tests::cli::assert_refused(LAUNCH, args, needles);
}

#[test]
fn bad_scenarios_are_refused_with_the_field_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    fn run<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
        let mut a = vec!["run", "--transport", "in-process", "--out", out];
        a.extend_from_slice(extra);
        a
    }
    assert_refused(&run(out, &["--set", "bogus=1"]), &["bogus"]);
    assert_refused(
        &run(out, &["--set", "delta_d=4"]),
        &["delta_d = 4", "delta_s = 5"],
    );
    assert_refused(&run(out, &["--set", "range=10"]), &["range = 10"]);
    assert_refused(
        &run(out, &["--set", "alpha_min=200"]),
        &["alpha_max", "alpha_min = 200"],
    );
    assert_refused(&run(out, &["--dt", "-0.1"]), &["dt = -0.1"]);
    assert_refused(&run(out, &["--dt", "0"]), &["dt = 0"]);
    assert_refused(&run(out, &["-n", "1"]), &["robots = 1"]);
    assert_refused(&run(out, &["--set", "dt=fast"]), &["'dt'", "fast"]);
    assert_refused(
        &run(out, &["--set", "spacing=6", "--set", "jitter=2"]),
        &["delta_s = 5", "start"],
    );
    assert_refused(&run(out, &["--set", "noequals"]), &["KEY=VALUE"]);
    assert_refused(&run(out, &["--preset", "paper-65"]), &["paper-65"]);
    assert_refused(
        &run(out, &["--scenario", "/nonexistent.toml"]),
        &["/nonexistent.toml"],
    );
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "robots = 8\nmass = \"heavy\"\n").unwrap();
    assert_refused(
        &run(out, &["--scenario", bad.to_str().unwrap()]),
        &["'mass'", "heavy", "bad.toml"],
    );
    std::fs::write(&bad, "robots = 8\nwheels = 4\n").unwrap();
    assert_refused(
        &run(out, &["--scenario", bad.to_str().unwrap()]),
        &["'wheels'", "bad.toml"],
    );
    std::fs::write(&bad, "robots = [\n").unwrap();
    assert_refused(
        &run(out, &["--scenario", bad.to_str().unwrap()]),
        &["bad.toml", "line"],
    );
    assert!(!std::path::Path::new(out).join("summary.json").exists());
}

#[test]
fn options_a_run_would_not_use_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let out = out.to_str().unwrap();
    let in_process = |extra: &[&'static str]| {
        let mut a = vec!["run", "--transport", "in-process", "-n", "8", "--out", out];
        a.extend_from_slice(extra);
        assert_refused(&a, &[extra[0], "needs --transport iceoryx2"]);
    };
    in_process(&["--sync", "realtime"]);
    in_process(&["--sync", "lockstep"]);
    in_process(&["--rate", "50"]);
    in_process(&["--run-id", "abc"]);
    in_process(&["--hold-start", "1"]);
    in_process(&["--startup-timeout", "30"]);
    in_process(&["--pause-at-start"]);
    in_process(&["--restart-policy", "never"]);
    in_process(&["--max-restarts", "3"]);
    in_process(&["--max-misses", "2"]);
    in_process(&["--hosts", "hosts.toml"]);
    // Refused before any process starts, so no run directory is made.
    let processes = |extra: &[&str], needles: &[&str]| {
        let mut a = vec!["run", "-n", "8", "--out", out];
        a.extend_from_slice(extra);
        assert_refused(&a, needles);
    };
    processes(&["--rate", "50"], &["--rate", "lock-step"]);
    processes(&["--sync", "lockstep", "--rate", "50"], &["--rate"]);
    processes(&["--sync", "paced", "--max-misses", "2"], &["--max-misses"]);
    assert!(!std::path::Path::new(out).exists());
}

#[test]
fn a_study_that_cannot_run_is_refused_in_one_line_before_it_starts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let out = out.to_str().unwrap();
    let sweep = |extra: &[&'static str], needles: &[&str]| {
        let mut a = vec!["sweep", "--quiet", "--out", out];
        a.extend_from_slice(extra);
        assert_refused(&a, needles);
    };
    sweep(
        &["--seeds", "1-999999", "--set", "alpha_0=10,20"],
        &["more than 1000000 cases", "seed 999999", "alpha_0 2"],
    );
    sweep(&["--set", "alpha_0=10,-20"], &["alpha_0", "-20"]);
    sweep(&["--robots", "8,1"], &["robots = 1"]);
    assert!(!std::path::Path::new(out).exists());
}

#[test]
fn help_lists_the_options() {
    let opts = [
        "--transport",
        "--mode",
        "--robots",
        "--seed",
        "--duration",
        "--dt",
        "--potential",
        "--set",
        "--scenario",
        "--record-every",
        "--out",
    ];
    tests::cli::assert_help_lists(LAUNCH, &["run", "--help"], &opts);
}
