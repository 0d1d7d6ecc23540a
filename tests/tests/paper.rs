//! The paper's qualitative results and the model's invariants, on whole in-process runs.

use launch::inprocess::run_modes;
use launch::{RunSummary, Transport};
use nalgebra::Vector3;
use protocol::{Mode, Scenario};
use std::sync::OnceLock;
use world::ModeOutcome;

/// paper-64, both modes, computed once for this test binary.
fn paper() -> &'static (Vec<ModeOutcome>, RunSummary) {
    static RUN: OnceLock<(Vec<ModeOutcome>, RunSummary)> = OnceLock::new();
    RUN.get_or_init(|| {
        let s = Scenario::default();
        let outcomes = run_modes(&s, &Mode::ALL, None, 20).expect("paper-64 runs");
        let summary = RunSummary::new(s, Transport::InProcess, &outcomes);
        (outcomes, summary)
    })
}

#[test]
fn tuning_cuts_the_cost_by_two_orders_of_magnitude() {
    let (_, summary) = paper();
    let nom = &summary.modes[&Mode::Nominal].cost;
    let tun = &summary.modes[&Mode::Tunable].cost;
    assert!(
        nom.samples > 1000 && tun.samples > 1000,
        "contacts happen: {nom:?} {tun:?}"
    );
    let ratio = nom.median.unwrap() / tun.median.unwrap();
    assert!(ratio >= 100.0, "median cost nominal/tunable = {ratio}");
    assert_eq!(summary.comparison.cost_median_ratio, Some(ratio));
}

#[test]
fn barycentre_deviates_mainly_during_contact_and_little() {
    let (outcomes, summary) = paper();
    let dev = summary
        .comparison
        .barycenter_deviation
        .expect("both modes ran");
    assert!(
        dev.pct_max < 2.0,
        "deviation {} % of the distance travelled",
        dev.pct_max
    );
    assert!(dev.pct_max > 0.0, "tuning changes the motion");
    assert!(
        dev.in_contact,
        "peak at tick {} is outside any contact",
        dev.tick
    );
    let tun = outcomes.iter().find(|o| o.mode == Mode::Tunable).unwrap();
    assert!(tun.contacts[dev.tick as usize] > 0);
    assert_eq!(
        summary.modes[&Mode::Tunable].barycenter_dev_pct_max,
        Some(dev.pct_max)
    );
}

#[test]
fn robots_keep_the_safety_distance_in_both_modes() {
    let (_, summary) = paper();
    let s = &summary.scenario;
    for (mode, m) in &summary.modes {
        assert!(
            m.min_pair_distance > s.delta_s,
            "{mode}: {}",
            m.min_pair_distance
        );
        assert!(
            m.min_obstacle_distance > s.delta_s,
            "{mode}: {}",
            m.min_obstacle_distance
        );
        assert!(
            m.min_obstacle_distance < s.delta_d,
            "{mode}: the group meets the obstacle"
        );
        assert_eq!(m.ticks, 30_000);
    }
}

#[test]
fn the_ledger_balances_and_only_tuning_injects() {
    let (_, summary) = paper();
    let nom = &summary.modes[&Mode::Nominal].energy;
    let tun = &summary.modes[&Mode::Tunable].energy;
    assert_eq!(nom.injected, 0.0);
    assert!(tun.injected != 0.0);
    for e in [nom, tun] {
        let balance = e.h_final - e.h0 - e.supplied + e.dissipated - e.injected;
        assert!(balance.abs() <= e.ledger_residual_max + 1e-9, "{e:?}");
        assert!(e.ledger_residual_max < 1e-3 * e.h0, "{e:?}");
        assert!(e.dissipated > 0.0 && e.supplied > 0.0);
        assert!(e.passivity_margin_min >= 0.0);
    }
    // Every scale change is booked: tuning adds no unexplained energy.
    assert!(
        tun.ledger_residual_max <= 2.0 * nom.ledger_residual_max,
        "tunable residual {} vs nominal {}",
        tun.ledger_residual_max,
        nom.ledger_residual_max
    );
}

#[test]
fn same_seed_same_trajectory_other_seed_other_trajectory() {
    let (_, summary) = paper();
    let again = run_modes(&Scenario::default(), &[Mode::Tunable], None, 20).unwrap();
    assert_eq!(
        again[0].summary.trajectory_hash,
        summary.modes[&Mode::Tunable].trajectory_hash
    );
    let other = Scenario {
        seed: 7,
        duration: 1.0,
        ..Default::default()
    };
    let same = Scenario {
        duration: 1.0,
        ..Default::default()
    };
    let a = run_modes(&other, &[Mode::Nominal], None, 20).unwrap();
    let b = run_modes(&same, &[Mode::Nominal], None, 20).unwrap();
    assert_ne!(a[0].summary.trajectory_hash, b[0].summary.trajectory_hash);
}

#[test]
fn coupling_forces_cancel_at_every_tick_with_tuning() {
    let s = Scenario::default();
    let mut ticks_scaled = 0;
    let mut worst: f64 = 0.0;
    tests::run_observed(&s, Mode::Tunable, |world, steps| {
        let net: Vector3<f64> = steps.iter().map(|st| st.output.coupling).sum();
        let scale: f64 = steps.iter().map(|st| st.output.coupling.norm()).sum();
        worst = worst.max(net.norm() / scale.max(1e-300));
        assert!(
            net.norm() <= 1e-12 * scale.max(1.0),
            "tick {}: net coupling force {net:?}",
            world.tick()
        );
        if world.scales().any() {
            ticks_scaled += 1;
        }
    });
    assert!(
        ticks_scaled > 1000,
        "tuned scales were in effect on {ticks_scaled} ticks"
    );
}

#[test]
fn without_damping_drive_or_obstacle_energy_stays_bounded() {
    let s = Scenario {
        b: 0.0,
        beta: 0.0,
        f_c: 0.0,
        k_o: 0.0,
        duration: 300.0,
        ..Default::default()
    };
    let mut h = Vec::new();
    let out = tests::run_observed(&s, Mode::Nominal, |world, _| h.push(world.ledger().h()));
    let h0 = out.summary.energy.h0;
    let (first, second) = h.split_at(h.len() / 2);
    let dev = |part: &[f64]| part.iter().map(|x| (x - h0).abs()).fold(0.0, f64::max);
    let kinetic_scale = 0.5 * s.robots as f64; // a unit speed for every robot
    assert!(
        dev(&h) < 0.1 * kinetic_scale,
        "energy drifted by {}",
        dev(&h)
    );
    assert!(
        dev(second) <= 2.0 * dev(first) + 1e-9,
        "energy error grows: {} then {}",
        dev(first),
        dev(second)
    );
    assert_eq!(out.summary.energy.supplied, 0.0);
    assert_eq!(out.summary.energy.dissipated, 0.0);
}

#[test]
fn halving_dt_roughly_halves_the_ledger_residual() {
    let coarse = Scenario {
        dt: 0.01,
        duration: 75.0,
        ..Default::default()
    };
    let mut fine = coarse.clone();
    fine.dt = 0.005;
    let r = |s: &Scenario| {
        run_modes(s, &[Mode::Tunable], None, 20).unwrap()[0]
            .summary
            .energy
            .ledger_residual_max
    };
    let (rc, rf) = (r(&coarse), r(&fine));
    let ratio = rc / rf;
    assert!(
        (1.6..=2.5).contains(&ratio),
        "residual {rc} at dt 0.01, {rf} at dt 0.005"
    );
}

/// The README shows what `cargo run --release -p launch` prints. The same run in one process
/// prints every figure of the model again, to the digit: only the rows of the transport itself
/// (its wake-ups, latencies and speed) and the header's transport may differ.
#[test]
fn the_readme_shows_the_table_the_paper_run_prints() {
    let (_, summary) = paper();
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md"))
        .expect("README.md");
    let transport_rows = [
        "wake-ups: waits, hinted",
        "wake-ups: found by timeout",
        "input latency p50 / p99 µs",
        "wall s",
        "ticks per s",
    ];
    let model_lines = |text: &str| -> Vec<String> {
        text.lines()
            .skip_while(|l| !l.starts_with("paper-64: 64 robots"))
            .take_while(|l| !l.starts_with("figure"))
            .filter(|l| !transport_rows.iter().any(|r| l.starts_with(r)))
            .map(|l| l.replace("transport in-process", "transport iceoryx2"))
            .collect()
    };
    let shown = model_lines(&readme);
    let printed = model_lines(&summary.table());
    assert!(shown.len() > 30, "the README's table: {shown:#?}");
    assert_eq!(shown, printed);
}
