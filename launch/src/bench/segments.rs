//! A row's lock-step run measured in segments, with both fan-out floors measured between two
//! segments while the run is held (SIGSTOP: the world, then its agents once they have answered
//! the tick in flight), so that each segment's rate meets floors measured just before and just
//! after it. This machine's speed moves within a minute; a ratio against floors measured only
//! before and after the whole run compares figures of different minutes.

use super::cpu::{CpuTimes, RunCpu};
use super::*;
use anyhow::Context as _;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use protocol::shm;
use protocol::wake::{Bell, Stamp};
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};

/// Segments of a row's run.
pub const SEGMENTS: u64 = 4;

/// How often the run's tick word is looked at during a segment (a sleep, not a spin).
const LOOK: Duration = Duration::from_millis(1);

/// How long the arrival count must stand still, the world held, before the floors are measured.
const SETTLED: Duration = Duration::from_millis(20);

/// One segment of a row's run, against the floors measured on both sides of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub ticks: u64,
    pub ticks_per_s: f64,
    /// The pipe fan-out floor, the mean of the measurements on both sides, ticks/s.
    pub fanout_floor_ticks_per_s: f64,
    /// The futex fan-out floor, the mean of the measurements on both sides, ticks/s.
    pub futex_floor_ticks_per_s: f64,
    /// `ticks_per_s` over the better of the two floors.
    pub floor_ratio: f64,
}

impl Segment {
    /// A segment of `ticks` in `seconds`, between floor measurements `before` and `after`
    /// (each [pipe, futex], ticks/s).
    pub fn new(ticks: u64, seconds: f64, before: [f64; 2], after: [f64; 2]) -> Self {
        let ticks_per_s = ticks as f64 / seconds;
        let fanout = (before[0] + after[0]) / 2.0;
        let futex = (before[1] + after[1]) / 2.0;
        Self {
            ticks,
            ticks_per_s,
            fanout_floor_ticks_per_s: fanout,
            futex_floor_ticks_per_s: futex,
            floor_ratio: ticks_per_s / fanout.max(futex),
        }
    }
}

/// The median of the segments' floor ratios (the mean of the middle two of an even count).
pub fn median_ratio(segments: &[Segment]) -> f64 {
    let mut r: Vec<f64> = segments.iter().map(|s| s.floor_ratio).collect();
    r.sort_by(f64::total_cmp);
    match r.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => r[n / 2],
        n => (r[n / 2 - 1] + r[n / 2]) / 2.0,
    }
}

/// What watching a run measured: each segment's ticks and seconds, and the floors measured
/// between two segments.
#[derive(Debug, Default)]
pub(super) struct Watched {
    pub segments: Vec<(u64, f64)>,
    pub floors_between: Vec<[f64; 2]>,
    /// The machine's CPU time over the segments (None where `/proc/stat` is not read).
    pub cpu: Option<CpuTimes>,
    /// The run's world and agents' CPU time over the segments.
    pub run_cpu: RunCpu,
}

/// What a watcher needs: the run, and how to measure the floors.
pub(super) struct Watch<'a> {
    pub exe: &'a Path,
    pub robots: usize,
    pub floor_ticks: u64,
    /// The run id of the mode's world (its registry entry and bell).
    pub run: &'a RunId,
    /// Ticks per segment.
    pub ticks: u64,
    /// Set once the run has ended, well or not.
    pub done: &'a AtomicBool,
    /// Set while the floors are measured (the memory sampler rests).
    pub resting: &'a AtomicBool,
}

/// A held run: the world stopped, then its agents once they have answered the tick in flight
/// (an agent naps on the bell and would wake every 500 ms, costing the floors); continued when
/// dropped, on an error too, so that a run is never left stopped.
struct Held<'a> {
    world: Pid,
    agents: Vec<Pid>,
    bell: &'a Bell,
    /// The tick word while held.
    tick: Stamp,
}

impl<'a> Held<'a> {
    fn new(watch: &Watch, world: Pid, bell: &'a Bell) -> anyhow::Result<Self> {
        kill(world, Signal::SIGSTOP).context("holding the world (SIGSTOP)")?;
        settle(bell);
        let (_, agents) = processes(&watch.run.to_string(), &mut Default::default());
        let agents = (agents.into_iter().map(|a| Pid::from_raw(a as i32)))
            // An agent gone meanwhile is the run's to notice.
            .filter(|&a| kill(a, Signal::SIGSTOP).is_ok())
            .collect();
        Ok(Self {
            world,
            agents,
            bell,
            tick: bell.tick(),
        })
    }
}

impl Drop for Held<'_> {
    fn drop(&mut self) {
        // The agents go on once the world has rung the next tick (it holds every input of the
        // last): an agent's nap that ran out while it was stopped then finds the word moved
        // before it sleeps again, where a ring coming just after its timeout would count as a
        // wake-up missed (`found_by_timeout`).
        let _ = kill(self.world, Signal::SIGCONT);
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until && self.bell.tick() == self.tick {
            std::thread::sleep(LOOK);
        }
        for &a in &self.agents {
            let _ = kill(a, Signal::SIGCONT);
        }
    }
}

/// Until the agents of the tick in flight have answered: the arrival count has stood still
/// for `SETTLED` (at most 2 s).
fn settle(bell: &Bell) {
    let until = Instant::now() + Duration::from_secs(2);
    let mut last = bell.arrivals();
    let mut still = Instant::now();
    while Instant::now() < until && still.elapsed() < SETTLED {
        std::thread::sleep(LOOK * 5);
        let now = bell.arrivals();
        if now != last {
            (last, still) = (now, Instant::now());
        }
    }
}

impl Watch<'_> {
    /// Watches the run until it ends: `SEGMENTS` segments of `ticks` ticks, the floors measured
    /// after every segment but the last (the caller measures them after the run).
    pub fn run(&self) -> anyhow::Result<Watched> {
        let mut watched = Watched::default();
        let Some((world, bell)) = self.find() else {
            return Ok(watched);
        };
        // From tick 0's ring on: start-up is not a segment's.
        let first = bell.tick();
        if !self.until(|| bell.tick().since(first) >= 1) {
            return Ok(watched);
        }
        // Every agent is connected by tick 0: the processes whose CPU the segments count.
        let (_, agents) = processes(&self.run.to_string(), &mut Default::default());
        let world_pid = world.as_raw() as u32;
        let run_cpu = || RunCpu::read(world_pid, &agents, u64::from(bell.tick().since(first)));
        for k in 0..SEGMENTS {
            let spent_before = run_cpu();
            let (from, began, cpu) = (bell.tick(), Instant::now(), CpuTimes::read());
            let complete = self.until(|| u64::from(bell.tick().since(from)) >= self.ticks);
            let (ticks, seconds) = (bell.tick().since(from), began.elapsed().as_secs_f64());
            if !complete {
                break;
            }
            watched.run_cpu = watched.run_cpu.plus(&run_cpu().since(&spent_before));
            watched.segments.push((u64::from(ticks), seconds));
            let spent = CpuTimes::read()
                .zip(cpu)
                .map(|(now, then)| now.since(&then));
            watched.cpu = match k {
                0 => spent,
                _ => watched.cpu.zip(spent).map(|(sum, d)| sum.plus(&d)),
            };
            if k + 1 < SEGMENTS {
                let held = Held::new(self, world, &bell)?;
                self.resting.store(true, Relaxed);
                let floors = FloorsBeforeAfter::measure(self.exe, self.robots, self.floor_ticks);
                self.resting.store(false, Relaxed);
                drop(held);
                watched.floors_between.push(floors?);
            }
        }
        Ok(watched)
    }

    /// The world's pid and the run's bell, once both exist; None if the run ended first.
    fn find(&self) -> Option<(Pid, Bell)> {
        let mut found = None;
        self.until(|| {
            let entry = shm::RunEntry::find(self.run.as_str());
            found = entry.zip(Bell::open(self.run).ok());
            found.is_some()
        });
        found.map(|(e, bell)| (Pid::from_raw(e.world_pid as i32), bell))
    }

    /// Looks every `LOOK` until `cond` holds (true) or the run ends (false).
    fn until(&self, mut cond: impl FnMut() -> bool) -> bool {
        loop {
            if cond() {
                return true;
            }
            if self.done.load(Relaxed) {
                return false;
            }
            std::thread::sleep(LOOK);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_segments_ratio_is_against_the_better_floor_on_both_sides() {
        // 100 ticks in 0.5 s: 200 ticks/s; the pipe floor 300 and 500 (mean 400), the futex
        // floor 600 and 200 (mean 400): against 400.
        let s = Segment::new(100, 0.5, [300.0, 600.0], [500.0, 200.0]);
        assert_eq!(s.ticks_per_s, 200.0);
        assert_eq!(
            (s.fanout_floor_ticks_per_s, s.futex_floor_ticks_per_s),
            (400.0, 400.0)
        );
        assert_eq!(s.floor_ratio, 0.5);
        let t = Segment::new(100, 0.5, [100.0, 1000.0], [100.0, 600.0]);
        assert_eq!(t.floor_ratio, 0.25, "the futex floor, 800, is the better");
    }

    #[test]
    fn the_rows_ratio_is_the_median_of_its_segments() {
        let at = |r: f64| Segment::new(10, 1.0, [10.0 / r; 2], [10.0 / r; 2]);
        let ratios = |v: &[f64]| median_ratio(&v.iter().map(|&r| at(r)).collect::<Vec<_>>());
        assert!((ratios(&[0.9, 0.1, 0.5]) - 0.5).abs() < 1e-12);
        assert!((ratios(&[0.8, 0.2, 0.4, 0.6]) - 0.5).abs() < 1e-12);
        assert!(ratios(&[]).is_nan());
    }
}
