//! One N of the benchmark: the fan-out floors and the transport floor before, the in-process
//! run, the lock-step multi-process run watched in segments (the floors measured between them,
//! the world held), then the floors again; the row is made of what they measured.

use super::{
    FloorsBeforeAfter, Row, SEGMENTS, Segment, Setup, fanout_transport, median_ratio, options,
    sample_memory, scenario_at,
};
use crate::multiprocess;
use crate::program::{Program, Role};
use protocol::shm::RunId;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::Instant;
use world::ModeOutcome;

use super::segments::{Watch, Watched};

/// The row of `robots` robots. This machine's speed drifts within a minute: the floors are
/// measured before the run, between its segments (the world held) and after it, and each
/// segment meets the floors on both sides of it.
pub fn row(setup: &Setup, robots: usize) -> anyhow::Result<Row> {
    let floor_ticks = (setup.ticks / SEGMENTS).clamp(1, 500);
    let floors_before = FloorsBeforeAfter::measure(setup.exe, robots, floor_ticks)?;
    let s = scenario_at(setup.base, robots, setup.ticks)?;
    let inproc = crate::inprocess::run_mode(&s, setup.mode, None, 1)?;
    let out = setup.dir.join(format!("n{robots}"));
    std::fs::create_dir_all(&out)?;
    let file = out.join("scenario.toml");
    std::fs::write(&file, toml::to_string(&s)?)?;
    let agent = Program::find(Role::Agent, setup.exe);
    let transport = || -> anyhow::Result<f64> {
        let us = fanout_transport(&agent, (&file, &s), floor_ticks);
        Ok(1e6 / us.map_err(|e| e.context("the transport floor"))?)
    };
    let transport_before = transport()?;
    let run = watched_run(setup, robots, floor_ticks, (&file, &out))?;
    anyhow::ensure!(
        run.outcome.summary.trajectory_hash == inproc.summary.trajectory_hash,
        "N = {robots}: the multi-process trajectory differs from the in-process one"
    );
    let floors_after = FloorsBeforeAfter::measure(setup.exe, robots, floor_ticks)?;
    Ok(Measured {
        robots,
        ticks: setup.ticks,
        ticks_per_s_in_process: inproc.summary.ticks_per_s,
        floors: [floors_before, floors_after],
        transport_floor: [transport_before, transport()?],
        run,
    }
    .row())
}

/// The lock-step multi-process run, watched in segments, and the memory it used.
struct WatchedRun {
    outcome: ModeOutcome,
    watched: Watched,
    pss_per_agent_mib: f64,
    world_peak_rss_mib: f64,
    /// From starting it to its last process gone, s.
    total_s: f64,
}

/// Runs `file` (the scenario, written in the row's directory `out`) over processes, watched
/// by the segments' watch, the memory sampled beside it.
fn watched_run(
    setup: &Setup,
    robots: usize,
    floor_ticks: u64,
    (file, out): (&Path, &PathBuf),
) -> anyhow::Result<WatchedRun> {
    let run_id = RunId::new(&format!("bench{robots}-{}", std::process::id()))?;
    let opts = options(
        setup.exe,
        run_id.clone(),
        setup.ticks.max(1),
        vec!["--no-run-log".into()],
    );
    let (stop, resting) = (AtomicBool::new(false), AtomicBool::new(false));
    let world_run = run_id.child(setup.mode.as_str())?;
    let run_name = world_run.to_string();
    let watch = Watch {
        exe: setup.exe,
        robots,
        floor_ticks,
        run: &world_run,
        // A tail after the last segment: the segments end before the run does.
        ticks: (setup.ticks / (SEGMENTS + 1)).max(1),
        done: &stop,
        resting: &resting,
    };
    let began = Instant::now();
    let (outcome, watched, (pss_per_agent_mib, world_peak_rss_mib)) = std::thread::scope(|scope| {
        let sampler = scope.spawn(|| sample_memory(run_name, &stop, &resting));
        let run = scope.spawn(|| {
            let o = multiprocess::run_mode(file, robots, setup.mode, out, &opts);
            stop.store(true, Relaxed);
            o
        });
        let watched = watch.run();
        let o = run.join().expect("run");
        (o, watched, sampler.join().expect("sampler"))
    });
    Ok(WatchedRun {
        outcome: outcome?,
        watched: watched?,
        pss_per_agent_mib,
        world_peak_rss_mib,
        total_s: began.elapsed().as_secs_f64(),
    })
}

/// What a row measured, before it is a row.
struct Measured {
    robots: usize,
    ticks: u64,
    ticks_per_s_in_process: f64,
    /// The fan-out floors before the run and after it.
    floors: [[f64; 2]; 2],
    /// The transport floor before the run and after it.
    transport_floor: [f64; 2],
    run: WatchedRun,
}

impl Measured {
    fn row(self) -> Row {
        let Self {
            robots,
            ticks,
            ticks_per_s_in_process,
            floors: [floors_before, floors_after],
            transport_floor,
            run,
        } = self;
        let (m, watched) = (&run.outcome.summary, &run.watched);
        let floors: Vec<[f64; 2]> = std::iter::once(floors_before)
            .chain(watched.floors_between.iter().copied())
            .chain(std::iter::once(floors_after))
            .collect();
        let mut segments: Vec<Segment> = (watched.segments.iter().enumerate())
            .map(|(k, &(t, secs))| Segment::new(t, secs, floors[k], floors[k + 1]))
            .collect();
        if segments.is_empty() {
            // A run too short to be seen in segments: the whole of it, between the floors
            // measured before and after it.
            let seconds = m.ticks as f64 / m.ticks_per_s;
            segments.push(Segment::new(m.ticks, seconds, floors_before, floors_after));
        }
        let ticks_per_s = segments.iter().map(|s| s.ticks).sum::<u64>() as f64
            / (segments.iter().map(|s| s.ticks as f64 / s.ticks_per_s)).sum::<f64>();
        let mean = |i: usize| floors.iter().map(|f| f[i]).sum::<f64>() / floors.len() as f64;
        let startup_s = m.startup_s.unwrap_or(0.0);
        let us_per_tick = 1e6 / ticks_per_s;
        Row {
            robots,
            ticks,
            ticks_per_s_multi_process: ticks_per_s,
            ticks_per_s_in_process,
            us_per_tick,
            us_per_agent_tick: us_per_tick / robots as f64,
            floor_ratio: median_ratio(&segments),
            fanout_floor_ticks_per_s: mean(0),
            futex_floor_ticks_per_s: mean(1),
            transport_floor_ticks_per_s: Some(transport_floor),
            transport_ratio: Some(2.0 * ticks_per_s / (transport_floor[0] + transport_floor[1])),
            floors_before_after: Some(FloorsBeforeAfter::new(floors_before, floors_after)),
            segments,
            found_by_timeout: m.faults.wakeups.found_by_timeout,
            cpu: watched.cpu.and_then(|c| c.share()),
            world_cpu_us_per_tick: watched.run_cpu.world_us_per_tick(),
            agent_cpu_us_per_tick: watched.run_cpu.agent_us_per_tick(robots),
            startup_s,
            shutdown_s: (run.total_s - startup_s - m.wall_s).max(0.0),
            pss_per_agent_mib: run.pss_per_agent_mib,
            world_peak_rss_mib: run.world_peak_rss_mib,
        }
    }
}
