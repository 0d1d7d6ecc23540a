//! The table `launch bench` prints: what the invocation measured on, one row per N from its
//! columns, and the real-time run.

use super::{Bench, Row, SEGMENTS, Segment};
use std::fmt::Write as _;

/// One column: its head, the width both the head and its cells are right-aligned to, and
/// what a row shows there.
struct Column {
    head: &'static str,
    width: usize,
    cell: fn(&Row) -> String,
}

/// The columns, in the table's order.
const COLUMNS: &[Column] = &[
    col("N", 6, |r| r.robots.to_string()),
    col("ticks", 7, |r| r.ticks.to_string()),
    col("ticks/s mp", 12, |r| {
        format!("{:.0}", r.ticks_per_s_multi_process)
    }),
    col("ticks/s ip", 12, |r| {
        format!("{:.0}", r.ticks_per_s_in_process)
    }),
    col("pipe floor", 10, |r| {
        format!("{:.0}", r.fanout_floor_ticks_per_s)
    }),
    col("futex floor", 11, |r| {
        format!("{:.0}", r.futex_floor_ticks_per_s)
    }),
    col("transport", 9, |r| {
        (r.transport_floor_ticks_per_s)
            .map_or_else(|| "-".into(), |t| format!("{:.0}", (t[0] + t[1]) / 2.0))
    }),
    col("drift", 7, |r| {
        (r.floors_before_after)
            .map_or_else(|| "-".into(), |f| format!("{:+.0}%", 100.0 * f.drift()))
    }),
    col("µs/tick", 10, |r| format!("{:.1}", r.us_per_tick)),
    col("µs/agent-tick", 12, |r| {
        format!("{:.2}", r.us_per_agent_tick)
    }),
    col("world cpu", 9, |r| micros(r.world_cpu_us_per_tick)),
    col("agent cpu", 9, |r| micros(r.agent_cpu_us_per_tick)),
    col("/floor", 7, |r| format!("{:.2}", r.floor_ratio)),
    col("range", 10, |r| ratio_range(&r.segments)),
    col("/transport", 10, |r| {
        (r.transport_ratio).map_or_else(|| "-".into(), |t| format!("{t:.2}"))
    }),
    col("idle", 5, |r| percent(r.cpu.map(|c| c.idle))),
    col("steal", 5, |r| percent(r.cpu.map(|c| c.steal))),
    col("start s", 9, |r| format!("{:.2}", r.startup_s)),
    col("shutdown s", 10, |r| format!("{:.2}", r.shutdown_s)),
    col("PSS/agent", 11, |r| {
        format!("{:.2} MiB", r.pss_per_agent_mib)
    }),
    col("world RSS", 10, |r| {
        format!("{:.1} MiB", r.world_peak_rss_mib)
    }),
];

/// A column of the table.
const fn col(head: &'static str, width: usize, cell: fn(&Row) -> String) -> Column {
    Column { head, width, cell }
}

/// What the columns mean, printed above them.
const LEGEND: &str = "fan-out floors: ticks/s of N idle processes woken over pipes / over one shared futex word (the run's bell), answering, no work, measured before the run, between its {SEGMENTS} segments (the run held) and after it (drift: the better floor after the run against before); /floor: the median over the segments of each one's ticks/s against the better floor on both sides of it (range: the lowest and highest); transport: ticks/s of N robot processes that only carry a tick's traffic over the run's own iceoryx2 services (receive the snapshot, send an input) and a parent that only publishes, rings and receives, no model, the mean of its measurements before and after the run; /transport: the run's ticks/s against it; idle, steal: the machine's CPU time over the segments left idle and taken by the hypervisor for other guests (/proc/stat); world cpu, agent cpu: µs of CPU per tick the world spent, and one agent (every thread's /proc/<pid>/task/<tid>/schedstat, over the segments)";

/// The table `launch bench` prints.
pub fn table(b: &Bench) -> String {
    let mut out = String::new();
    let m = &b.machine;
    let _ = writeln!(
        out,
        "machine: {} ({} cores, {:.0} GiB, Linux {}), {}",
        m.cpu, m.cores, m.memory_gib, m.kernel, m.date_utc
    );
    let _ = writeln!(
        out,
        "wake-up floor ({} round trips): pipe {:.1} µs, iceoryx2 event {:.1} µs per round trip",
        b.floor.round_trips, b.floor.pipe_round_trip_us, b.floor.iceoryx2_event_round_trip_us
    );
    let _ = writeln!(
        out,
        "mode {}, lock-step, paper-64 physics; robots run as {}{}; the world as {}{}",
        b.mode.as_str(),
        b.agent_exe,
        built(b.agent_robot_build),
        b.world_exe,
        built(b.world_robot_build),
    );
    let _ = writeln!(
        out,
        "{}",
        LEGEND.replace("{SEGMENTS}", &SEGMENTS.to_string())
    );
    let _ = writeln!(out, "{}", line(|c| c.head.to_string()));
    for r in &b.rows {
        let _ = writeln!(out, "{}", line(|c| (c.cell)(r)));
    }
    if let Some(r) = &b.realtime {
        let _ = writeln!(
            out,
            "real time: N = {}, {} ticks at {:.0} ticks/s asked: {:.1} ticks/s, {} world overruns, {} deadline misses, input latency p50 {:.0} µs, p99 {:.0} µs ({:.2} of the {:.0} µs period)",
            r.robots,
            r.ticks,
            r.rate_hz,
            r.ticks_per_s,
            r.world_overruns,
            r.deadline_misses,
            r.input_latency_p50_us,
            r.input_latency_p99_us,
            r.input_latency_p99_us / r.period_us,
            r.period_us
        );
    }
    out
}

/// One line of the table: each column's text, right-aligned to its width, one space apart.
fn line(text: impl Fn(&Column) -> String) -> String {
    let cells: Vec<String> = COLUMNS
        .iter()
        .map(|c| format!("{:>width$}", text(c), width = c.width))
        .collect();
    cells.join(" ")
}

/// What the header says of a program that runs in the bench, by whether it is the `robot`
/// profile's build.
fn built(robot_build: bool) -> &'static str {
    if robot_build {
        " (the robot build)"
    } else {
        " (not the robot build, whose ticks cost less: `cargo build --profile robot -p agent -p world`)"
    }
}

/// The lowest and highest of the segments' floor ratios, as "0.41-0.55" ("-" with none).
fn ratio_range(segments: &[Segment]) -> String {
    let r = segments.iter().map(|s| s.floor_ratio);
    match (r.clone().reduce(f64::min), r.reduce(f64::max)) {
        (Some(lo), Some(hi)) => format!("{lo:.2}-{hi:.2}"),
        _ => "-".into(),
    }
}

/// A time in µs as "3012.4" ("-" with none).
fn micros(us: Option<f64>) -> String {
    us.map_or_else(|| "-".into(), |us| format!("{us:.1}"))
}

/// A share as "13%" ("-" with none).
fn percent(share: Option<f64>) -> String {
    share.map_or_else(|| "-".into(), |s| format!("{:.0}%", 100.0 * s))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/performance.md shows the table of one invocation (its bench.json beside it): the
    /// table made again from that file is the one the page shows, line for line.
    #[test]
    fn the_table_of_a_bench_json_is_the_one_the_docs_show() {
        let docs = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs");
        let page = std::fs::read_to_string(format!("{docs}/performance.md")).unwrap();
        let json = std::fs::read_to_string(format!("{docs}/bench-2026-12-23T2326Z.json")).unwrap();
        let bench: Bench = serde_json::from_str(&json).unwrap();
        let printed = table(&bench);
        let shown: Vec<&str> = page
            .lines()
            .skip_while(|l| !l.trim_start().starts_with("N   ticks"))
            .take(1 + bench.rows.len() + 1)
            .collect();
        let made: Vec<&str> = printed
            .lines()
            .skip_while(|l| !l.trim_start().starts_with("N   ticks"))
            .collect();
        assert_eq!(shown.len(), 6, "{page}");
        assert_eq!(shown, made);
    }
}
