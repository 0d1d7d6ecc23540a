//! Guarded mode keeps its promise: no robot's tank goes below zero, the tanks pay what the scale
//! changes inject, and the passivity slack stays ≥ 0, for scenarios where α can fall below α_0
//! and scaled edges enter and leave R.

use proptest::prelude::*;
use protocol::{Mode, ScenarioBuilder};
use serde_json::Value;
use std::process::Command;
use tests::bounded::Bounded;

/// One guarded case as the `--set` assignments over the `pump` preset that reproduce it.
#[derive(Clone)]
struct Case(Vec<(&'static str, String)>);

impl Case {
    fn command(&self) -> String {
        let sets: String = self
            .0
            .iter()
            .map(|(k, v)| format!(" --set {k}={v}"))
            .collect();
        format!("launch run --transport in-process --preset pump --mode guarded{sets}")
    }

    fn scenario(&self) -> protocol::Scenario {
        self.0
            .iter()
            .try_fold(
                ScenarioBuilder::from_preset("pump").unwrap(),
                |b, (k, v)| b.set(&format!("{k}={v}")),
            )
            .and_then(ScenarioBuilder::build)
            .unwrap_or_else(|e| panic!("{}: {e}", self.command()))
    }
}

impl std::fmt::Debug for Case {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.command())
    }
}

fn case() -> impl Strategy<Value = Case> {
    let env = prop_oneof![Just("damper"), Just("spring"), Just("point"), Just("wall")];
    let schedule = prop_oneof![Just("optimal"), Just("random"), Just("adversarial")];
    (
        (2usize..=8, env, schedule, 0u64..1_000_000),
        (0.5f64..5.0, 40.0f64..100.0, 0.05f64..0.95),
        (0.0f64..3.0, 15.0f64..21.5, 0.0f64..1.0),
        (0.3f64..3.0, 0.0f64..0.6, 0.0f64..0.6, 0.2f64..5.0),
        (16.0f64..24.0, prop_oneof![Just("0.002"), Just("0.001")]),
    )
        .prop_map(
            |(
                (robots, env, schedule, seed),
                (a_min, a_max, a_0),
                (tank, spacing, jitter),
                (f_c, b, beta, c_e),
                (offset, dt),
            )| {
                let a_0 = a_min + a_0 * (a_max - a_min);
                let mut sets: Vec<(&'static str, String)> = vec![
                    ("robots", robots.to_string()),
                    ("environment", format!("\"{env}\"")),
                    ("alpha_schedule", format!("\"{schedule}\"")),
                    ("seed", seed.to_string()),
                    ("alpha_min", format!("{a_min:.4}")),
                    ("alpha_max", format!("{a_max:.4}")),
                    ("alpha_0", format!("{a_0:.4}")),
                    ("tank_initial", format!("{tank:.4}")),
                    ("spacing", format!("{spacing:.4}")),
                    ("jitter", format!("{jitter:.4}")),
                    ("f_c", format!("{f_c:.4}")),
                    ("b", format!("{b:.4}")),
                    ("beta", format!("{beta:.4}")),
                    ("c_e", format!("{c_e:.4}")),
                    ("k_e", format!("{:.4}", 0.2 * c_e)),
                    ("dt", dt.to_string()),
                    ("t_bar", "0.01".into()),
                    ("duration", "6".into()),
                ];
                if matches!(env, "point" | "wall") {
                    sets.push(("k_o", "30".into()));
                    sets.push(("obstacle_offset", format!("{offset:.4}")));
                }
                Case(sets)
            },
        )
}

/// The figures every guarded case must keep, with the tolerances they are kept to.
fn check(case: &Case) -> Result<(), TestCaseError> {
    let s = case.scenario();
    let out = match launch::inprocess::run_mode(&s, Mode::Guarded, None, 0) {
        Ok(out) => out,
        // The world refuses a step that crosses the coupling barrier: a limit of the model and
        // of dt, not of the tanks; such a case says nothing either way.
        Err(world::WorldError::BarrierCrossed { .. }) => {
            return Err(TestCaseError::reject("crossed the barrier"));
        }
        Err(e) => panic!("{}: {e}", case.command()),
    };
    let e = out.summary.energy;
    let t = e.tanks.expect("guarded mode reports its tanks");
    let cmd = case.command();
    // Integration error: the reserve bounds V over where a pair can be by the next tick, from
    // its speed now; a pair that accelerates hard can be a little beyond.
    prop_assert!(
        t.min_level >= -tank_eps(s.dt),
        "{cmd}\ntank went to {} (allowed {})",
        t.min_level,
        tank_eps(s.dt)
    );
    // Paid = injected at every tick (the last step's change is settled by no tank: the run ends).
    prop_assert!(
        t.unpaid_max <= 1e-9 * (1.0 + e.injected.abs()),
        "{cmd}\nunpaid {} (injected {})",
        t.unpaid_max,
        e.injected
    );
    // With tank_fill = 1 the tanks bank all that local damping dissipates and the slack is flat:
    // it then moves by rounding of the run's energy figures only.
    let rounding = 1e-10 * (1.0 + e.supplied.abs() + e.h_final.abs() + e.dissipated.abs());
    prop_assert!(
        e.passivity_slack_min >= -2.0 * e.ledger_residual_max - rounding,
        "{cmd}\nslack {} (ledger residual {})",
        e.passivity_slack_min,
        e.ledger_residual_max
    );
    Ok(())
}

/// How far below zero a tank may dip by integration error, J: 100 J/s² · dt². The reserve
/// bounds V where a pair can be one tick on from its radial speed now, and misses by the tick's
/// change of that speed, O(dt²) per step. Over 120,000 random cases the worst dip was 42 dt².
fn tank_eps(dt: f64) -> f64 {
    100.0 * dt * dt
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(200),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn no_tank_runs_dry_and_every_change_is_paid(case in case()) {
        check(&case)?;
    }
}

fn run(extra: &[&str]) -> Value {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(tests::bin("launch"))
        .args(["run", "--transport", "in-process", "-q", "--out"])
        .arg(dir.path())
        .args(extra)
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
        .unwrap()
}

/// α_0 strictly inside [α_m, α_M] with empty tanks and no local damping to fill them: α* falls
/// below α_0 and the stretched pair leaves R. The tanks cannot pay for that leave, so α stays.
#[test]
fn a_weakened_edge_leaving_r_is_reserved_for_at_dt_1_and_0_5_ms() {
    for dt in ["0.001", "0.0005"] {
        let s = run(&[
            "--preset",
            "pump",
            "--mode",
            "guarded",
            "--dt",
            dt,
            "--set",
            &format!("t_bar={dt}"),
            "--set",
            "alpha_0=50",
            "--set",
            "f_c=2",
            "--set",
            "c_e=10",
            "--set",
            "spacing=16",
            "--set",
            "tank_initial=0",
            "--set",
            "alpha_schedule=optimal",
        ]);
        let m = &s["modes"]["guarded"];
        let f = |v: &Value| v.as_f64().unwrap();
        let t = &m["energy"]["tanks"];
        assert!(f(&t["min_level"]) >= 0.0, "dt {dt}: {t}");
        assert!(
            f(&t["limited_robot_ticks"]) > 0.0,
            "dt {dt}: robot 0 wanted α* < α_0 and was held: {t}"
        );
        assert!(
            f(&m["energy"]["passivity_slack_min"]) >= -2.0 * f(&m["energy"]["ledger_residual_max"])
        );
    }
}

/// Cases the property test found dipping below zero at dt = 2 ms or 1 ms (by at most 2e-5 J):
/// at a quarter of the step none dips, and every dip is within [`tank_eps`].
#[test]
fn tank_dips_are_integration_error_and_shrink_with_dt() {
    let cases = [
        "robots=2 environment=\"wall\" alpha_schedule=\"random\" seed=631981 alpha_min=1.4623 alpha_max=91.7651 alpha_0=72.0888 tank_initial=0.4626 spacing=19.3970 jitter=0.4329 f_c=2.1822 b=0.3034 beta=0.5572 c_e=1.7863 k_e=0.3573 k_o=30 obstacle_offset=16.1273",
        "robots=2 environment=\"wall\" alpha_schedule=\"random\" seed=214370 alpha_min=2.0802 alpha_max=51.7599 alpha_0=17.3657 tank_initial=0.1566 spacing=18.9664 jitter=0.3297 f_c=1.6202 b=0.1224 beta=0.3857 c_e=0.7645 k_e=0.1529 k_o=30 obstacle_offset=20.9844",
        "robots=2 environment=\"spring\" alpha_schedule=\"random\" seed=200411 alpha_min=2.1636 alpha_max=72.6184 alpha_0=18.1589 tank_initial=1.8362 spacing=21.0429 jitter=0.5046 f_c=0.6352 b=0.3851 beta=0.1172 c_e=4.8571 k_e=0.9714",
    ];
    let worst = |dt: f64| {
        cases
            .iter()
            .map(|c| {
                let mut sets: Vec<(&'static str, String)> = c
                    .split(' ')
                    .map(|a| {
                        let (k, v) = a.split_once('=').unwrap();
                        let k: &'static str = Box::leak(k.to_string().into_boxed_str());
                        (k, v.to_string())
                    })
                    .collect();
                sets.extend([
                    ("dt", dt.to_string()),
                    ("t_bar", "0.01".into()),
                    ("duration", "6".into()),
                ]);
                let case = Case(sets);
                let out =
                    launch::inprocess::run_mode(&case.scenario(), Mode::Guarded, None, 0).unwrap();
                let min = out.summary.energy.tanks.unwrap().min_level;
                assert!(min >= -tank_eps(dt), "{}: {min}", case.command());
                min.min(0.0)
            })
            .fold(0.0, f64::min)
    };
    let (coarse, fine) = (worst(0.002).min(worst(0.001)), worst(0.0005));
    assert!(
        coarse < 0.0,
        "none of the cases dips at 1-2 ms any more ({coarse}): if the reserve's prediction got \
         better, take new cases from the property test's dips to show the trend"
    );
    assert!(
        fine > 0.25 * coarse,
        "dip {fine} at 0.5 ms against {coarse} at 1-2 ms"
    );
}
