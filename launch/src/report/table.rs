//! The comparison table that `launch run` prints and report.md holds: a row per figure, a
//! column per mode.

use super::tank;
use protocol::Mode;
use std::fmt::Write as _;
use world::{FaultKind, FaultSummary, ModeSummary};

/// One mode's cell of a row.
type Cell = Box<dyn Fn(&ModeSummary) -> String>;

/// When a row is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shown {
    Always,
    /// When a mode has tanks (guarded).
    WithTanks,
    /// When a mode has a fault to report.
    WithFaults,
}

/// One row of the table.
struct Row {
    name: &'static str,
    shown: Shown,
    cell: Cell,
}

fn row(name: &'static str, shown: Shown, cell: Cell) -> Row {
    Row { name, shown, cell }
}

/// A number with four decimals, in scientific notation beyond a billion (a diverging run's
/// energies would otherwise print hundreds of digits and break the columns).
fn fixed(x: f64) -> String {
    if x.abs() < 1e9 {
        format!("{x:.4}")
    } else {
        format!("{x:.4e}")
    }
}

/// A number in scientific notation, or "-".
fn opt(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.4e}"))
}

/// Every row, in the table's order.
fn rows() -> Vec<Row> {
    let mut rows = outcome_rows();
    rows.extend(energy_rows());
    rows.extend(tanks_rows());
    rows.extend(faults_rows());
    rows.extend(run_rows());
    rows
}

/// The rows of `modes`: one line per row shown, a cell per mode.
pub(super) fn write_rows(out: &mut String, modes: &[(&Mode, &ModeSummary)]) {
    let tanks = modes.iter().any(|(_, m)| m.energy.tanks.is_some());
    // A healthy run waits and has latencies: only a wait that ran out with its data there
    // counts as a fault among them.
    let faults = modes.iter().any(|(_, m)| {
        let f = FaultSummary {
            input_latency: None,
            input_latency_by_host: Default::default(),
            wakeups: protocol::wake::WakeCounts {
                found_by_timeout: m.faults.wakeups.found_by_timeout,
                ..Default::default()
            },
            ..m.faults.clone()
        };
        f != FaultSummary::default()
    });
    for r in rows() {
        let shown = match r.shown {
            Shown::Always => true,
            Shown::WithTanks => tanks,
            Shown::WithFaults => faults,
        };
        if !shown {
            continue;
        }
        let _ = write!(out, "{:<31}", r.name);
        for (_, m) in modes {
            let _ = write!(out, "{:>18}", (r.cell)(m));
        }
        out.push('\n');
    }
}

/// What the robots did: costs, contacts, scales, distances, the barycentre.
fn outcome_rows() -> Vec<Row> {
    vec![
        row(
            "cost f median",
            Shown::Always,
            Box::new(move |m| opt(m.cost.median)),
        ),
        row(
            "cost f mean",
            Shown::Always,
            Box::new(move |m| opt(m.cost.mean)),
        ),
        row(
            "cost f max",
            Shown::Always,
            Box::new(move |m| opt(m.cost.max)),
        ),
        row(
            "contact samples",
            Shown::Always,
            Box::new(|m| m.cost.samples.to_string()),
        ),
        row(
            "ticks with a contact",
            Shown::Always,
            Box::new(|m| m.contact_ticks.to_string()),
        ),
        row(
            "max robots in contact",
            Shown::Always,
            Box::new(|m| m.max_simultaneous_contacts.to_string()),
        ),
        row(
            "alpha min",
            Shown::Always,
            Box::new(|m| format!("{:.4e}", m.alpha.min)),
        ),
        row(
            "alpha max",
            Shown::Always,
            Box::new(|m| format!("{:.4e}", m.alpha.max)),
        ),
        row(
            "min pair distance",
            Shown::Always,
            Box::new(|m| fixed(m.min_pair_distance)),
        ),
        row(
            "min obstacle distance",
            Shown::Always,
            Box::new(|m| fixed(m.min_obstacle_distance)),
        ),
        row(
            "barycentre dev max %",
            Shown::Always,
            Box::new(|m| m.barycenter_dev_pct_max.map_or("-".into(), fixed)),
        ),
    ]
}

/// The energy ledger and the passivity figures.
fn energy_rows() -> Vec<Row> {
    vec![
        row("H_s(0)", Shown::Always, Box::new(|m| fixed(m.energy.h0))),
        row(
            "H_s(end)",
            Shown::Always,
            Box::new(|m| fixed(m.energy.h_final)),
        ),
        row(
            "supplied",
            Shown::Always,
            Box::new(|m| fixed(m.energy.supplied)),
        ),
        row(
            "dissipated",
            Shown::Always,
            Box::new(|m| fixed(m.energy.dissipated)),
        ),
        row(
            "injected",
            Shown::Always,
            Box::new(|m| fixed(m.energy.injected)),
        ),
        row(
            "ledger residual max",
            Shown::Always,
            Box::new(|m| format!("{:.3e}", m.energy.ledger_residual_max)),
        ),
        row(
            "passivity slack min (worst stretch)",
            Shown::Always,
            Box::new(|m| format!("{:.4e}", m.energy.passivity_slack_min)),
        ),
        row(
            "passivity margin min (from H_s(0))",
            Shown::Always,
            Box::new(|m| fixed(m.energy.passivity_margin_min)),
        ),
    ]
}

/// Guarded mode's tanks.
fn tanks_rows() -> Vec<Row> {
    vec![
        row(
            "tanks: final / initial",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| format!("{:.3}/{:.3}", t.final_level, t.initial))),
        ),
        row(
            "tanks: min level",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| format!("{:.4e}", t.min_level))),
        ),
        row(
            "tanks: paid",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| fixed(t.paid))),
        ),
        row(
            "tanks: refused",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| fixed(t.refused))),
        ),
        row(
            "tanks: α limited (robot-ticks)",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| t.limited_robot_ticks.to_string())),
        ),
        row(
            "tanks: unpaid max",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| format!("{:.3e}", t.unpaid_max))),
        ),
        row(
            "tanks: returns to α_0, max s",
            Shown::WithTanks,
            Box::new(|m| tank(m, |t| format!("{} / {:.3}", t.returns, t.return_s_max))),
        ),
    ]
}

/// Faults, the wake-ups, and the messages refused.
fn faults_rows() -> Vec<Row> {
    vec![
        row(
            "faults: down / up / restarts",
            Shown::WithFaults,
            Box::new(|m| {
                let count = |k: FaultKind| m.faults.events.iter().filter(|e| e.kind == k).count();
                format!(
                    "{} / {} / {}",
                    count(FaultKind::Down),
                    count(FaultKind::Up),
                    count(FaultKind::Restarted)
                )
            }),
        ),
        row(
            "faults: robot-ticks down",
            Shown::WithFaults,
            Box::new(|m| m.faults.down_robot_ticks.to_string()),
        ),
        row(
            "faults: status change, mismatch",
            Shown::WithFaults,
            Box::new(|m| {
                format!(
                    "{:.2e}, {:.1e}",
                    m.energy.status_change, m.energy.input_mismatch
                )
            }),
        ),
        row(
            "faults: misses, overruns, stalls",
            Shown::WithFaults,
            Box::new(|m| {
                format!(
                    "{}, {}, {}",
                    m.faults.deadline_misses.values().sum::<u64>(),
                    m.faults.world_overruns,
                    m.faults.world_stalls
                )
            }),
        ),
        row(
            "faults: stale-scale edge-ticks, late α",
            Shown::WithFaults,
            Box::new(|m| {
                format!(
                    "{}, {}",
                    m.faults.scale_mismatch_edge_ticks, m.faults.late_broadcasts
                )
            }),
        ),
        row(
            "wake-ups: waits, hinted",
            Shown::Always,
            Box::new(|m| {
                let w = &m.faults.wakeups;
                format!("{}, {}", w.waits, w.hinted)
            }),
        ),
        row(
            "wake-ups: found by timeout",
            Shown::Always,
            Box::new(|m| m.faults.wakeups.found_by_timeout.to_string()),
        ),
        row(
            "faults: rejected messages",
            Shown::WithFaults,
            Box::new(|m| m.faults.rejected_total().to_string()),
        ),
    ]
}

/// Timing and the trajectory hash.
fn run_rows() -> Vec<Row> {
    vec![
        row(
            "input latency p50 / p99 µs",
            Shown::Always,
            Box::new(|m| {
                m.faults
                    .input_latency
                    .map_or("-".into(), |l| format!("{:.0} / {:.0}", l.p50_us, l.p99_us))
            }),
        ),
        row(
            "wall s",
            Shown::Always,
            Box::new(|m| format!("{:.3}", m.wall_s)),
        ),
        row(
            "ticks per s",
            Shown::Always,
            Box::new(|m| format!("{:.0}", m.ticks_per_s)),
        ),
        row(
            "trajectory hash",
            Shown::Always,
            Box::new(|m| m.trajectory_hash[..16].to_string()),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table of one in-process tunable run of two robots, its summary changed by `f`.
    fn table_of(f: impl Fn(&mut ModeSummary)) -> String {
        let s = protocol::Scenario {
            robots: 2,
            duration: 0.05,
            ..Default::default()
        };
        let outcome = crate::inprocess::run_mode(&s, Mode::Tunable, None, 1).unwrap();
        let mut summary = outcome.summary;
        f(&mut summary);
        let mut out = String::new();
        write_rows(&mut out, &[(&Mode::Tunable, &summary)]);
        out
    }

    /// The same, with its faults changed by `f`.
    fn table_with(f: impl Fn(&mut FaultSummary)) -> String {
        table_of(|m| f(&mut m.faults))
    }

    #[test]
    fn energies_past_a_billion_keep_to_their_column() {
        let t = table_of(|m| {
            m.energy.supplied = -9.661e80;
            m.energy.h_final = 3.9164e128;
            m.energy.dissipated = 5046.29094;
        });
        let line = |name: &str| t.lines().find(|l| l.starts_with(name)).unwrap().to_string();
        assert!(line("supplied").ends_with(" -9.6610e80"), "{t}");
        assert!(line("H_s(end)").ends_with(" 3.9164e128"), "{t}");
        assert!(line("dissipated").ends_with(" 5046.2909"), "{t}");
        assert!(t.lines().all(|l| l.chars().count() < 80), "{t}");
    }

    #[test]
    fn fault_rows_show_only_when_a_fault_happened() {
        let healthy = table_with(|f| {
            f.wakeups.waits = 1000;
            f.wakeups.hinted = 1000;
        });
        assert!(!healthy.contains("faults:"), "{healthy}");
        assert!(healthy.contains("wake-ups: waits, hinted"), "{healthy}");
        let late = table_with(|f| f.wakeups.found_by_timeout = 1);
        assert!(late.contains("faults: rejected messages"), "{late}");
        let overrun = table_with(|f| f.world_overruns = 1);
        assert!(
            overrun.contains("faults: misses, overruns, stalls"),
            "{overrun}"
        );
    }
}
