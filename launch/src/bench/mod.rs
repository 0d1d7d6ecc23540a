//! `launch bench`: the runtime against the compute floor (the in-process run) and the wake-up
//! floors (two processes ping-ponging over a pipe and over an iceoryx2 event; N idle processes
//! woken over pipes and over the run's bell), and the transport floor (the run's traffic with
//! no model), measured in the same invocation on the same machine; and one real-time run at
//! the paper's own rate.

use crate::multiprocess::{self, ProcessOptions, RestartPolicy};
use iceoryx2::prelude::*;
use protocol::shm::RunId;
use protocol::{Mode, Scenario};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod cpu;
mod floors;
mod memory;
mod row;
mod segments;
mod sweep;
mod table;

pub use cpu::CpuShare;
pub use floors::*;
use memory::*;
pub use row::row;
pub use segments::{SEGMENTS, Segment, median_ratio};
pub use sweep::{SweepBench, sweep_bench, sweep_table};
pub use table::table;

/// What the figures were measured on.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MachineInfo {
    pub cpu: String,
    pub cores: usize,
    pub kernel: String,
    pub memory_gib: f64,
    pub date_utc: String,
}

impl MachineInfo {
    pub fn read() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split(':').nth(1))
            .map_or_else(|| "unknown".into(), |s| s.trim().to_string());
        let memory_gib = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|m| {
                let kb: f64 = m
                    .lines()
                    .find(|l| l.starts_with("MemTotal:"))?
                    .split_whitespace()
                    .nth(1)?
                    .parse()
                    .ok()?;
                Some(kb / (1024.0 * 1024.0))
            })
            .unwrap_or(0.0);
        let date_utc = time::OffsetDateTime::now_utc()
            .format(time::macros::format_description!(
                "[year]-[month]-[day] [hour]:[minute]Z"
            ))
            .unwrap_or_default();
        Self {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            kernel: std::fs::read_to_string("/proc/sys/kernel/osrelease")
                .map_or_else(|_| "unknown".into(), |s| s.trim().to_string()),
            memory_gib,
            date_utc,
        }
    }
}

/// The cost of waking another process, measured here.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Floor {
    pub round_trips: u64,
    /// One round trip between two processes over a pipe, µs (two wake-ups).
    pub pipe_round_trip_us: f64,
    /// One round trip over two iceoryx2 events, µs (two wake-ups).
    pub iceoryx2_event_round_trip_us: f64,
}

/// One N of the benchmark.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    pub robots: usize,
    pub ticks: u64,
    /// The multi-process run's ticks/s over its segments (the world's own summary counts the
    /// time it was held too).
    pub ticks_per_s_multi_process: f64,
    pub ticks_per_s_in_process: f64,
    pub us_per_tick: f64,
    pub us_per_agent_tick: f64,
    /// The median over the segments of their ticks/s over the better of the two fan-out
    /// floors measured on both sides of each.
    pub floor_ratio: f64,
    /// Ticks per second of the fan-out floor over pipes at this N ([`fanout`]): the mean of
    /// its measurements (before, between the segments, after).
    pub fanout_floor_ticks_per_s: f64,
    /// Ticks per second of the fan-out floor over the run's bell at this N ([`fanout_futex`]):
    /// the mean of its measurements.
    #[serde(default)]
    pub futex_floor_ticks_per_s: f64,
    /// Ticks per second of the transport floor at this N ([`fanout_transport`]: the robots'
    /// program carrying a tick's traffic over the run's services, no model), measured just
    /// before and just after the run.
    #[serde(default)]
    pub transport_floor_ticks_per_s: Option<[f64; 2]>,
    /// The run's ticks/s over the mean of the two transport floors: the share of the
    /// transport's own rate that the model leaves.
    #[serde(default)]
    pub transport_ratio: Option<f64>,
    /// The two floors measured just before and just after the run, ticks/s: how far the
    /// machine's speed moved while the row was measured.
    #[serde(default)]
    pub floors_before_after: Option<FloorsBeforeAfter>,
    /// The run in segments, each against the floors measured on both sides of it.
    #[serde(default)]
    pub segments: Vec<Segment>,
    /// The run's waits whose timeout ran out although their word had moved (the summary's
    /// `faults.wakeups.found_by_timeout`): 0, holding the world between segments included.
    #[serde(default)]
    pub found_by_timeout: u64,
    /// The machine's CPU time over the segments: the share idle, and the share the hypervisor
    /// took for other guests (steal).
    #[serde(default)]
    pub cpu: Option<CpuShare>,
    /// The world's CPU time per tick over the segments, µs (every thread's schedstat).
    #[serde(default)]
    pub world_cpu_us_per_tick: Option<f64>,
    /// An agent's CPU time per tick over the segments, µs: all agents' over ticks × N.
    #[serde(default)]
    pub agent_cpu_us_per_tick: Option<f64>,
    /// From spawning the world to tick 0 with every agent connected, s.
    pub startup_s: f64,
    /// From the last tick to every process gone, s.
    pub shutdown_s: f64,
    /// Proportional set size per agent process, MiB (mean over agents, at its peak sample).
    pub pss_per_agent_mib: f64,
    /// Peak resident set of the world process, MiB.
    pub world_peak_rss_mib: f64,
}

/// A row's fan-out floors, measured before and after its multi-process run, ticks/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FloorsBeforeAfter {
    pub fanout: [f64; 2],
    pub futex: [f64; 2],
}

impl FloorsBeforeAfter {
    /// Both floors now, ticks/s (`ticks` fan-outs each).
    fn measure(exe: &Path, robots: usize, ticks: u64) -> anyhow::Result<[f64; 2]> {
        Ok([
            1e6 / fanout(exe, robots, ticks)?,
            1e6 / fanout_futex(exe, robots, ticks)?,
        ])
    }

    fn new(before: [f64; 2], after: [f64; 2]) -> Self {
        Self {
            fanout: [before[0], after[0]],
            futex: [before[1], after[1]],
        }
    }

    /// The better floor after the run against before it, less 1 (+0.1: 10 % faster after).
    pub fn drift(&self) -> f64 {
        let better = |i: usize| self.fanout[i].max(self.futex[i]);
        better(1) / better(0) - 1.0
    }
}

/// The whole benchmark, as written to bench.json.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Bench {
    pub machine: MachineInfo,
    pub mode: Mode,
    pub floor: Floor,
    pub rows: Vec<Row>,
    /// The program the robots ran as (the `agent` executable of this build, or `launch`).
    #[serde(default)]
    pub agent_exe: String,
    /// Whether that program is the `robot` profile's build of the agent (fat LTO).
    #[serde(default)]
    pub agent_robot_build: bool,
    /// The program the world ran as (the `world` executable of this build, or `launch`).
    #[serde(default)]
    pub world_exe: String,
    /// Whether that program is the `robot` profile's build of the world.
    #[serde(default)]
    pub world_robot_build: bool,
    /// The real-time run, when asked for.
    #[serde(default)]
    pub realtime: Option<RealtimeRow>,
}

/// One real-time run: the world issues tick k at k·dt on the wall clock, whoever is late.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RealtimeRow {
    pub robots: usize,
    pub ticks: u64,
    /// Ticks per wall-clock second asked for (1 / dt).
    pub rate_hz: f64,
    pub ticks_per_s: f64,
    /// Ticks the world issued more than a period after they were due.
    pub world_overruns: u64,
    /// Inputs that missed their tick's deadline (held).
    pub deadline_misses: u64,
    /// From a snapshot to each input, µs.
    pub input_latency_p50_us: f64,
    pub input_latency_p99_us: f64,
    pub period_us: f64,
}

type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// What every run of one benchmark shares.
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    /// The launch executable (the world, the agents and the peers).
    pub exe: &'a Path,
    pub base: &'a Scenario,
    pub mode: Mode,
    /// Ticks per lock-step run.
    pub ticks: u64,
    pub dir: &'a Path,
}

/// The options of a benchmark's multi-process run of run id `run_id`.
fn options(
    exe: &Path,
    run_id: RunId,
    record_every: u64,
    world_args: Vec<String>,
) -> ProcessOptions {
    ProcessOptions {
        exe: exe.to_path_buf(),
        run_id,
        record_every,
        hold_start: 0.0,
        startup_timeout: 600.0,
        world_args,
        pause_at_start: false,
        restart: RestartPolicy::Never,
        max_restarts: 0,
        hosts: None,
        agent_args: Vec::new(),
    }
}

/// The base scenario (the paper's, by default) with `--sync realtime` for `ticks` ticks: the
/// world issues tick k at k·dt whoever is late.
pub fn realtime_row(setup: &Setup, ticks: u64) -> anyhow::Result<RealtimeRow> {
    let mut s = setup.base.clone();
    s.duration = ticks as f64 * s.dt;
    s.validate()?;
    let out = setup.dir.join("realtime");
    std::fs::create_dir_all(&out)?;
    let file = out.join("scenario.toml");
    std::fs::write(&file, toml::to_string(&s)?)?;
    let run_id = RunId::new(&format!("bench-rt-{}", std::process::id()))?;
    let world_args = ["--no-run-log", "--sync", "realtime"]
        .map(String::from)
        .to_vec();
    let opts = options(setup.exe, run_id, ticks.max(1), world_args);
    let outcome = multiprocess::run_mode(&file, s.robots, setup.mode, &out, &opts)?;
    let m = &outcome.summary;
    let latency = m.faults.input_latency;
    Ok(RealtimeRow {
        robots: s.robots,
        ticks: m.ticks,
        rate_hz: 1.0 / s.dt,
        ticks_per_s: m.ticks_per_s,
        world_overruns: m.faults.world_overruns,
        deadline_misses: m.faults.deadline_misses.values().sum(),
        input_latency_p50_us: latency.map_or(0.0, |l| l.p50_us),
        input_latency_p99_us: latency.map_or(0.0, |l| l.p99_us),
        period_us: s.dt * 1e6,
    })
}

/// One N: the in-process floor, then the multi-process run with memory sampling.
/// The scenario of the row at N = `robots`: `base` with N robots for `ticks` ticks, its
/// lattice and obstacle placed for N.
pub fn scenario_at(
    base: &Scenario,
    robots: usize,
    ticks: u64,
) -> Result<Scenario, protocol::scenario::ScenarioError> {
    let mut s = base.clone();
    s.robots = robots;
    s.duration = ticks as f64 * s.dt;
    s.spacing = None;
    s.obstacle = None;
    s.validate()?;
    Ok(s)
}

/// Where `launch bench` writes by default: `runs/bench-<UTC timestamp>`.
pub fn default_dir() -> PathBuf {
    let stamp = time::OffsetDateTime::now_utc()
        .format(time::macros::format_description!(
            "[year][month][day]T[hour][minute][second]Z"
        ))
        .unwrap_or_default();
    PathBuf::from("runs").join(format!("bench-{stamp}"))
}
