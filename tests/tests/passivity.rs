//! The passivity test bench (`pump`): the paper's Proposition 2 does not hold. A coupling scale
//! kept inside [α_m, α_M] but switched adversarially pumps energy into a passive environment
//! beyond what the group ever stored; with α fixed it does not.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn run(dir: &Path, extra: &[&str]) -> Value {
    let o = Command::new(tests::bin("launch"))
        .args([
            "run",
            "--transport",
            "in-process",
            "--preset",
            "pump",
            "-q",
            "--out",
        ])
        .arg(dir)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn the_adversarial_schedule_breaks_passivity_and_a_fixed_alpha_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(dir.path(), &["--mode", "both"]);
    let e = |m: &str, k: &str| s["modes"][m]["energy"][k].as_f64().unwrap();
    // The damper takes more than the pair ever stored: ∫ F^e·v dt >= -H_s(0) fails.
    assert!(
        e("tunable", "passivity_margin_min") < -10.0 * e("tunable", "h0"),
        "{}",
        s["modes"]["tunable"]["energy"]
    );
    assert!(e("tunable", "supplied") < -e("tunable", "h0"));
    assert!(
        e("tunable", "injected") > 50.0,
        "the schedule injects energy no port supplied"
    );
    assert!(
        e("nominal", "passivity_margin_min") >= 0.0,
        "{}",
        s["modes"]["nominal"]["energy"]
    );
    assert_eq!(e("nominal", "injected"), 0.0);
    for m in ["nominal", "tunable"] {
        // The ledger explains every joule, whatever the schedule does.
        assert!(
            e(m, "ledger_residual_max") < 0.01 * e(m, "h0").max(e(m, "injected")),
            "{m}"
        );
    }
    assert_eq!(s["scenario"]["environment"], "damper");
    assert_eq!(s["scenario"]["alpha_schedule"], "adversarial");
}

#[test]
fn a_spring_environment_is_passive_with_a_fixed_alpha() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(
        dir.path(),
        &["--mode", "nominal", "--set", "environment=spring"],
    );
    let m = &s["modes"]["nominal"]["energy"];
    assert!(m["passivity_margin_min"].as_f64().unwrap() >= 0.0, "{m}");
}

#[test]
fn the_pump_ledger_residual_shrinks_with_dt() {
    let dir = tempfile::tempdir().unwrap();
    let r = |dt: &str| {
        let s = run(
            &dir.path().join(dt),
            &[
                "--mode",
                "tunable",
                "--dt",
                dt,
                "--set",
                &format!("t_bar={dt}"),
            ],
        );
        s["modes"]["tunable"]["energy"]["ledger_residual_max"]
            .as_f64()
            .unwrap()
    };
    let ratio = r("0.002") / r("0.001");
    assert!((1.6..=2.5).contains(&ratio), "residual ratio {ratio}");
}
