//! Property tests of the scenario parser and validator: no input makes them panic, and every
//! refusal is one line that names the field (or the place in the file) it refuses.

use proptest::prelude::*;
use protocol::{Scenario, ScenarioBuilder, ScenarioError};

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("1e308".to_string()),
        Just("true".to_string()),
        Just("\"leonard\"".to_string()),
        Just("[1.0, 2.0, 3.0]".to_string()),
        Just("[nan, 0, 0]".to_string()),
        Just("{ a = 1 }".to_string()),
        "[a-z0-9.=\\[\\]\" -]{0,12}",
    ]
}

fn key() -> impl Strategy<Value = String> {
    let names = Scenario::field_names();
    prop_oneof![
        4 => proptest::sample::select(names),
        1 => "[a-z_]{1,10}",
    ]
}

/// Builds and, when valid and small, lays out the initial conditions (the geometry checks).
fn check(built: Result<Scenario, ScenarioError>) {
    match built {
        Ok(s) => {
            if s.robots <= 300 {
                let _ = world::initial_conditions(&s);
            }
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.is_empty() && !msg.contains('\n'), "{msg:?}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(2000), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn set_assignments_never_panic(assignments in proptest::collection::vec((key(), value()), 1..6)) {
        let mut b = ScenarioBuilder::from_preset("paper-64").unwrap();
        let mut refused = None;
        for (k, v) in &assignments {
            match b.clone().set(&format!("{k}={v}")) {
                Ok(next) => b = next,
                Err(e) => {
                    let msg = e.to_string();
                    prop_assert!(msg.contains(k.as_str()), "{msg} does not name {k}");
                    refused = Some(e);
                    break;
                }
            }
        }
        if refused.is_none() {
            check(b.build());
        }
    }

    #[test]
    fn scenario_files_never_panic(lines in proptest::collection::vec((key(), value()), 0..8), junk in "\\PC{0,40}") {
        let mut text: String = lines.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
        text.push_str(&junk);
        match ScenarioBuilder::from_preset("paper-64").unwrap().merge_toml(&text, "file.toml") {
            Ok(b) => check(b.build()),
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.contains('\n') && msg.contains("file.toml"), "{msg:?}");
            }
        }
    }
}

#[test]
fn named_refusals() {
    let refused = |set: &str| {
        ScenarioBuilder::from_preset("paper-64")
            .unwrap()
            .set(set)
            .and_then(|b| b.build())
            .and_then(|s| world::initial_conditions(&s).map(|_| s))
            .unwrap_err()
            .to_string()
    };
    for (set, needles) in [
        ("dt=nan", &["dt", "NaN", "finite"][..]),
        ("dt=0", &["dt", "0", "positive"]),
        ("dt=-0.01", &["dt", "-0.01", "positive"]),
        ("mass=inf", &["mass", "inf", "finite"]),
        ("mass=0", &["mass", "positive"]),
        ("b=-1", &["b", "-1", "negative"]),
        ("robots=1", &["robots", "1", "at least 2"]),
        ("robots=\"many\"", &["robots", "many"]),
        ("delta_d=4", &["delta_d", "4", "delta_s"]),
        ("spacing=4", &["robots", "delta_s"]),
        ("obstacle_offset=-30", &["obstacle", "robot", "delta_d"]),
        ("colour=3", &["colour"]),
    ] {
        let msg = refused(set);
        assert!(!msg.contains('\n'), "{msg}");
        for n in needles {
            assert!(msg.contains(n), "--set {set}: '{n}' missing from: {msg}");
        }
    }
}
