//! What the programs' own command-line tests (`agent`, `world` and `launch`, each in its
//! crate's `tests/cli.rs`) check alike: help that lists the options, and a refusal that is one
//! line naming what it refuses.

use crate::bounded::Bounded;
use std::process::{Command, Output};

/// `exe args…` run to its end within [`crate::bounded::LIMIT`].
pub fn run(exe: &str, args: &[&str]) -> Output {
    Command::new(exe).args(args).bounded_output()
}

/// `exe args…` succeeds and its standard output (its help) names every one of `opts`.
pub fn assert_help_lists(exe: &str, args: &[&str], opts: &[&str]) {
    let o = run(exe, args);
    assert!(o.status.success(), "{args:?}: {o:?}");
    let help = String::from_utf8_lossy(&o.stdout);
    for opt in opts {
        assert!(help.contains(opt), "{opt} missing from {args:?}");
    }
}

/// `exe args…` is refused: it exits non-zero without a panic, and its standard error is one
/// line holding each of `needles`.
pub fn assert_refused(exe: &str, args: &[&str], needles: &[&str]) {
    let o = run(exe, args);
    assert!(!o.status.success(), "{args:?} was accepted");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    let line = err.trim();
    assert_eq!(line.lines().count(), 1, "{args:?}: not one line: {err}");
    for n in needles {
        assert!(line.contains(n), "{args:?}: '{n}' missing from: {line}");
    }
}
