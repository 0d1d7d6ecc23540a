//! The passivity test bench (`pump`): the paper's Proposition 2 does not hold. A coupling scale
//! kept inside [α_m, α_M] but switched adversarially pumps energy into a passive environment
//! beyond what the group ever stored; with α fixed it does not.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use tests::bounded::Bounded;

fn run(dir: &Path, extra: &[&str]) -> Value {
    run_preset("pump", dir, extra)
}

/// `launch run --transport in-process --preset <preset> -q --out <dir> <extra>`, its summary.
fn run_preset(preset: &str, dir: &Path, extra: &[&str]) -> Value {
    let o = Command::new(tests::bin("launch"))
        .args(["run", "--transport", "in-process", "--preset", preset])
        .args(["-q", "--out"])
        .arg(dir)
        .args(extra)
        .bounded_output();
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
    // The passivity slack leaves out what no port can take: it fails with the paper's rule by
    // about what the schedule injected, and holds with α fixed up to the ledger's error.
    assert!(
        e("tunable", "passivity_slack_min") < -0.5 * e("tunable", "injected"),
        "{}",
        s["modes"]["tunable"]["energy"]
    );
    assert!(
        e("nominal", "passivity_slack_min") >= -2.0 * e("nominal", "ledger_residual_max"),
        "{}",
        s["modes"]["nominal"]["energy"]
    );
    for m in ["nominal", "tunable"] {
        // The ledger explains every joule, whatever the schedule does.
        assert!(
            e(m, "ledger_residual_max") < 0.01 * e(m, "h0").max(e(m, "injected")),
            "{m}"
        );
    }
    assert_eq!(s["scenario"]["environment"], "damper");
    assert_eq!(s["scenario"]["alpha_schedule"], "adversarial");
    // No point obstacle: its distance is infinite, null in JSON, and the report reads it back.
    assert!(s["modes"]["tunable"]["min_obstacle_distance"].is_null());
    let o = Command::new(tests::bin("launch"))
        .arg("report")
        .arg(dir.path())
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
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
fn the_pump_ledger_residual_shrinks_with_dt_in_every_mode() {
    let dir = tempfile::tempdir().unwrap();
    for mode in ["tunable", "guarded"] {
        let r = |dt: &str| {
            let d = dir.path().join(format!("{mode}-{dt}"));
            let s = run(
                &d,
                &["--mode", mode, "--dt", dt, "--set", &format!("t_bar={dt}")],
            );
            s["modes"][mode]["energy"]["ledger_residual_max"]
                .as_f64()
                .unwrap()
        };
        let ratio = r("0.002") / r("0.001");
        assert!(
            (1.6..=2.5).contains(&ratio),
            "{mode}: residual ratio {ratio}"
        );
    }
}

#[test]
fn guarded_mode_keeps_passivity_where_the_paper_rule_fails() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(dir.path(), &["--mode", "all"]);
    let e = &s["modes"]["guarded"]["energy"];
    let t = &e["tanks"];
    let f = |v: &Value| v.as_f64().unwrap();
    assert!(f(&e["passivity_margin_min"]) >= 0.0, "guarded margin {e}");
    assert!(f(&s["modes"]["tunable"]["energy"]["passivity_margin_min"]) < 0.0);
    assert!(
        f(&e["passivity_slack_min"]) >= -2.0 * f(&e["ledger_residual_max"]),
        "guarded slack {e}"
    );
    // What the scale changes injected, the tanks paid.
    assert!(f(&t["unpaid_max"]) < 1e-9, "{t}");
    assert!((f(&e["injected"]) - f(&t["paid"])).abs() < 1e-9, "{e}");
    assert!(f(&t["min_level"]) > -1e-6, "a tank ran dry: {t}");
    assert!(
        t["limited_robot_ticks"].as_u64().unwrap() > 0,
        "the tank had to limit α"
    );
    // The tanks' books balance: T(0) + filled - paid - spilled = T(end); nothing spills here.
    assert!(f(&t["spilled"]).abs() < 1e-9, "{t}");
    assert!(s["modes"]["nominal"]["energy"]["tanks"].is_null());
}

/// On paper-64 the margin from H_s(0) (6,582 J, nearly all of it α_0 V(R) in some 2,000 pairs
/// beyond R) passes in every mode; the slack tells the modes apart: the paper's rule injects
/// more in a stretch of ticks than the group dissipates meanwhile, α fixed and guarded do not.
#[test]
fn on_the_paper_experiment_the_slack_fails_for_the_papers_rule_only() {
    let scenario = protocol::Scenario::default();
    let slack = |mode| {
        let e = launch::inprocess::run_mode(&scenario, mode, None, 0)
            .unwrap()
            .summary
            .energy;
        assert!(e.passivity_margin_min > 1000.0, "{mode}: {e:?}");
        (e.passivity_slack_min, e.ledger_residual_max)
    };
    let (tunable, _) = slack(protocol::Mode::Tunable);
    assert!(tunable < -1.0, "tunable slack {tunable}");
    for mode in [protocol::Mode::Nominal, protocol::Mode::Guarded] {
        let (s, residual) = slack(mode);
        assert!(
            s >= -2.0 * residual,
            "{mode} slack {s} (residual {residual})"
        );
    }
}

#[test]
fn guarded_mode_on_the_paper_experiment_pays_every_scale_change() {
    let scenario = protocol::Scenario::default();
    let out = launch::inprocess::run_mode(&scenario, protocol::Mode::Guarded, None, 20).unwrap();
    let e = out.summary.energy;
    let t = e.tanks.expect("guarded mode reports its tanks");
    assert!(t.unpaid_max < 1e-9, "{t:?}");
    assert!(t.min_level >= -1e-6, "{t:?}");
    assert!(e.passivity_margin_min >= 0.0);
    assert!(
        out.summary.cost.median.unwrap() < 1e-3,
        "tuning still works: {:?}",
        out.summary.cost
    );
    assert!(
        t.returns > 0 && t.return_s_max > 0.0,
        "robots leaving contact brought α back: {t:?}"
    );
}

#[test]
fn guarded_mode_never_breaks_passivity_under_random_schedules_and_environments() {
    use protocol::{AlphaSchedule, Environment, Mode, Scenario};
    for seed in 1..=24u64 {
        let u = |k: usize| agent::uniform(seed, 1000 + k, 0);
        let s = Scenario {
            seed,
            duration: 4.0,
            environment: if u(0) < 0.5 {
                Environment::Damper
            } else {
                Environment::Spring
            },
            c_e: 0.1 + 2.0 * u(1),
            k_e: 0.1 + 2.0 * u(2),
            spacing: Some(6.0 + 14.0 * u(3)),
            alpha_schedule: if u(4) < 0.5 {
                AlphaSchedule::Random
            } else {
                AlphaSchedule::Adversarial
            },
            tank_initial: 2.0 * u(5),
            ..Scenario::preset("pump").unwrap()
        };
        let what = format!(
            "seed {seed}: {:?} c_e {:.3} k_e {:.3} spacing {:.3} {:?} tank {:.3} (reproduce with these fields)",
            s.environment,
            s.c_e,
            s.k_e,
            s.spacing.unwrap(),
            s.alpha_schedule,
            s.tank_initial
        );
        let out = launch::inprocess::run_mode(&s, Mode::Guarded, None, 100).expect(&what);
        let e = out.summary.energy;
        let t = e.tanks.unwrap();
        assert!(
            e.passivity_margin_min >= -e.ledger_residual_max,
            "{what}: margin {} (residual {})",
            e.passivity_margin_min,
            e.ledger_residual_max
        );
        assert!(
            t.min_level > -1e-6,
            "{what}: a tank went to {}",
            t.min_level
        );
        assert!(t.unpaid_max < 1e-9, "{what}: unpaid {}", t.unpaid_max);
    }
}

#[test]
fn a_wall_puts_many_robots_in_contact_and_guarded_mode_still_pays_for_every_change() {
    let dir = tempfile::tempdir().unwrap();
    let s = run_preset("wall", dir.path(), &["--mode", "all", "--duration", "70"]);
    let f = |v: &Value| v.as_f64().unwrap();
    for mode in ["nominal", "tunable", "guarded"] {
        let m = &s["modes"][mode];
        assert!(
            m["max_simultaneous_contacts"].as_u64().unwrap() >= 8,
            "{mode}: {}",
            m["max_simultaneous_contacts"]
        );
        assert!(
            m["cost_by_robot"].as_object().unwrap().len() >= 8,
            "{mode}: cost per contact robot"
        );
        assert!(
            f(&m["min_pair_distance"]) > 5.0,
            "{mode}: {}",
            m["min_pair_distance"]
        );
    }
    let median = |m: &str| f(&s["modes"][m]["cost"]["median"]);
    assert!(median("nominal") / median("tunable") >= 100.0);
    // With 1 J tanks a robot lowers α only as far as its tank covers the reserve for its
    // weakened edges: closer to κ_d than nominal, far from tunable.
    assert!(median("nominal") / median("guarded") >= 2.0);
    let t = &s["modes"]["guarded"]["energy"]["tanks"];
    assert!(f(&t["unpaid_max"]) < 1e-9, "{t}");
    assert!(f(&t["min_level"]) >= 0.0, "{t}");
    assert!(f(&t["limited_robot_ticks"]) > 0.0, "{t}");
    // Lowering α from 30 to about 0.4 on some 12 edges needs about 40 J in reserve: with 20 J
    // tanks at the start the robots reach it, and the cost falls as far as tunable's.
    let rich = tempfile::tempdir().unwrap();
    let r = run_preset(
        "wall",
        rich.path(),
        &[
            "--mode",
            "guarded",
            "--duration",
            "70",
            "--set",
            "tank_initial=20",
        ],
    );
    let g = &r["modes"]["guarded"];
    assert!(
        median("nominal") / f(&g["cost"]["median"]) >= 100.0,
        "{}",
        g["cost"]
    );
    assert!(f(&g["energy"]["tanks"]["min_level"]) >= 0.0);
    assert!(f(&g["energy"]["tanks"]["unpaid_max"]) < 1e-9);
}

/// The number a table cell opens with ("−2.9e−4 (passive, …)", "1.1294 + tanks 2.0", "0"), and
/// half a unit of its last written digit: what it may differ by from the value it rounds.
fn shown(cell: &str) -> Option<(f64, f64)> {
    let cell = cell.trim().replace('−', "-");
    let end = cell
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit()
                || c == '.'
                || c == 'e'
                || (c == '-' && (i == 0 || cell[..i].ends_with('e'))))
        })
        .map_or(cell.len(), |(i, _)| i);
    let text = &cell[..end];
    let value: f64 = text.parse().ok()?;
    let (mantissa, exponent) = text.split_once('e').unwrap_or((text, "0"));
    let decimals = mantissa.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
    Some((
        value,
        0.5 * 10f64.powi(exponent.parse::<i32>().ok()? - decimals),
    ))
}

/// Each row of `page`'s table of the pump runs against `s`, the summary of those runs: every
/// cell the figure of `columns` (in the table's order after the mode) to the digits it shows.
fn check_pump_table(page: &str, columns: &[&str], s: &Value) {
    let text = std::fs::read_to_string(format!("{}/../{page}", env!("CARGO_MANIFEST_DIR")))
        .expect("the page");
    let mut rows = 0;
    let is_row = |l: &&str| {
        ["| nominal", "| tunable", "| guarded"]
            .iter()
            .any(|m| l.starts_with(m))
    };
    for line in text.lines().filter(is_row) {
        let cells: Vec<&str> = line.trim_matches('|').split('|').collect();
        let mode = cells[0]
            .split_whitespace()
            .next()
            .unwrap()
            .trim_end_matches(',');
        let e = &s["modes"][mode]["energy"];
        assert_eq!(cells.len(), 1 + columns.len(), "{page}: {line}");
        for (cell, &what) in cells[1..].iter().zip(columns) {
            let value = match what {
                "paid by tanks" => e["tanks"]["paid"].as_f64(),
                "H_s(0)" => e["h0"].as_f64(),
                "injected" => e["injected"].as_f64(),
                "supplied" => e["supplied"].as_f64(),
                "passivity slack" => e["passivity_slack_min"].as_f64(),
                "margin from H_s(0)" => e["passivity_margin_min"].as_f64(),
                _ => panic!("no figure is named {what}"),
            };
            match (shown(cell), value) {
                (Some((v, tolerance)), Some(value)) => assert!(
                    (v - value).abs() <= tolerance * (1.0 + 1e-9),
                    "{page}, {mode} {what}: the page shows {cell}, the run gives {value}"
                ),
                (None, None) => assert_eq!(cell.trim(), "—", "{page}, {mode} {what}"),
                (shown, value) => {
                    panic!(
                        "{page}, {mode} {what}: the page shows {cell} ({shown:?}), the run {value:?}"
                    )
                }
            }
        }
        rows += 1;
    }
    assert_eq!(rows, 3, "{page}'s table of the pump runs");
}

/// The tables of the pump runs that the README and docs/passivity.md show are what `launch run
/// --preset pump --mode all` gives today, to the digits they show.
#[test]
fn the_pages_tables_of_the_pump_are_what_the_pump_gives() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(dir.path(), &["--mode", "all"]);
    check_pump_table(
        "docs/passivity.md",
        &[
            "H_s(0)",
            "injected",
            "paid by tanks",
            "supplied",
            "passivity slack",
            "margin from H_s(0)",
        ],
        &s,
    );
    check_pump_table(
        "README.md",
        &["injected", "paid by tanks", "passivity slack"],
        &s,
    );
}
