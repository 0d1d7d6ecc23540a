//! What the machine's CPUs did while a row's segments ran, from the kernel's totals
//! (`/proc/stat`): the share left idle, and the share the hypervisor took for other guests
//! (steal). A ratio that falls while steal rises was measured on a machine that was not all ours.
//! And what the run's own processes spent (every thread's `/proc/<pid>/task/<tid>/schedstat`):
//! the world per tick, an agent per agent-tick.

use serde::{Deserialize, Serialize};

/// The kernel's CPU time since boot, all CPUs, in clock ticks (USER_HZ).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CpuTimes {
    /// user, nice, system, irq, softirq.
    pub busy: u64,
    /// idle, iowait.
    pub idle: u64,
    pub steal: u64,
}

/// Shares of the CPU time of an interval, each in [0, 1], summing to 1 with the busy share.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CpuShare {
    pub idle: f64,
    pub steal: f64,
    /// The interval's CPU time, clock ticks (USER_HZ, 100 per second per CPU): the shares'
    /// resolution is one tick of these.
    pub clock_ticks: u64,
}

impl CpuTimes {
    /// The totals now; None where `/proc/stat` cannot be read or parsed.
    pub fn read() -> Option<Self> {
        Self::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// The totals in the text of `/proc/stat`: its first line, `cpu  user nice system idle
    /// iowait irq softirq steal ...` (guest time is already counted in user).
    pub fn parse(stat: &str) -> Option<Self> {
        let mut fields = stat.lines().next()?.split_whitespace();
        if fields.next()? != "cpu" {
            return None;
        }
        let v: Vec<u64> = fields
            .take(8)
            .map(|f| f.parse().ok())
            .collect::<Option<_>>()?;
        let [user, nice, system, idle, iowait, irq, softirq, steal] = v[..] else {
            return None;
        };
        Some(Self {
            busy: user + nice + system + irq + softirq,
            idle: idle + iowait,
            steal,
        })
    }

    /// The time from `earlier` to `self`.
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            busy: self.busy.saturating_sub(earlier.busy),
            idle: self.idle.saturating_sub(earlier.idle),
            steal: self.steal.saturating_sub(earlier.steal),
        }
    }

    /// Two intervals together.
    pub fn plus(&self, other: &Self) -> Self {
        Self {
            busy: self.busy + other.busy,
            idle: self.idle + other.idle,
            steal: self.steal + other.steal,
        }
    }

    /// This interval's shares; None for an interval shorter than one clock tick.
    pub fn share(&self) -> Option<CpuShare> {
        let total = self.busy + self.idle + self.steal;
        (total > 0).then(|| CpuShare {
            idle: self.idle as f64 / total as f64,
            steal: self.steal as f64 / total as f64,
            clock_ticks: total,
        })
    }
}

/// The CPU time process `pid` has run so far, ns, all its threads: the first field of each
/// `/proc/<pid>/task/<tid>/schedstat` (the scheduler's own clock, not rounded to clock ticks);
/// None once it is gone.
pub fn process_ns(pid: u32) -> Option<u64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut ns = 0;
    for task in tasks.flatten() {
        // A thread that ended meanwhile ran for the process no longer.
        if let Ok(text) = std::fs::read_to_string(task.path().join("schedstat")) {
            ns += parse_schedstat(&text)?;
        }
    }
    Some(ns)
}

/// The run time in the text of a `/proc/<pid>/schedstat`: `run_ns wait_ns timeslices`.
fn parse_schedstat(text: &str) -> Option<u64> {
    text.split_whitespace().next()?.parse().ok()
}

/// The CPU time a run's world and agents spent over some of its ticks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunCpu {
    pub world_ns: u64,
    pub agents_ns: u64,
    pub ticks: u64,
}

impl RunCpu {
    /// The world's and the agents' CPU time so far (an agent gone counts nothing), at tick
    /// `tick`.
    pub fn read(world: u32, agents: &[u32], tick: u64) -> Self {
        Self {
            world_ns: process_ns(world).unwrap_or(0),
            agents_ns: agents.iter().filter_map(|&a| process_ns(a)).sum(),
            ticks: tick,
        }
    }

    /// The time and ticks from `earlier` to `self`.
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            world_ns: self.world_ns.saturating_sub(earlier.world_ns),
            agents_ns: self.agents_ns.saturating_sub(earlier.agents_ns),
            ticks: self.ticks.saturating_sub(earlier.ticks),
        }
    }

    /// Two intervals together.
    pub fn plus(&self, other: &Self) -> Self {
        Self {
            world_ns: self.world_ns + other.world_ns,
            agents_ns: self.agents_ns + other.agents_ns,
            ticks: self.ticks + other.ticks,
        }
    }

    /// The world's CPU per tick, µs; None over no tick.
    pub fn world_us_per_tick(&self) -> Option<f64> {
        (self.ticks > 0).then(|| self.world_ns as f64 / 1e3 / self.ticks as f64)
    }

    /// An agent's CPU per tick, µs, of `robots` agents; None over no tick.
    pub fn agent_us_per_tick(&self, robots: usize) -> Option<f64> {
        (self.ticks > 0 && robots > 0)
            .then(|| self.agents_ns as f64 / 1e3 / (self.ticks as f64 * robots as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first lines of a real `/proc/stat` (this VM, 2026-12-22), and one a few seconds on.
    const BEFORE: &str = "cpu  102659 0 30856 106355 452 0 80 203 0 0\n\
                          cpu0 51206 0 15511 53108 230 0 41 101 0 0\n";
    const AFTER: &str = "cpu  102859 5 30956 106455 462 0 85 243 0 0\n";

    #[test]
    fn the_totals_are_the_first_lines_fields() {
        let t = CpuTimes::parse(BEFORE).unwrap();
        assert_eq!(
            t,
            CpuTimes {
                busy: 102659 + 30856 + 80,
                idle: 106355 + 452,
                steal: 203
            }
        );
    }

    #[test]
    fn an_intervals_shares_are_of_its_own_time() {
        let d = CpuTimes::parse(AFTER)
            .unwrap()
            .since(&CpuTimes::parse(BEFORE).unwrap());
        // busy 200 + 5 + 100 + 5 = 310, idle 100 + 10 = 110, steal 40: 460 in all.
        assert_eq!(
            d,
            CpuTimes {
                busy: 310,
                idle: 110,
                steal: 40
            }
        );
        let s = d.share().unwrap();
        assert_eq!(s.clock_ticks, 460);
        assert!((s.idle - 110.0 / 460.0).abs() < 1e-12);
        assert!((s.steal - 40.0 / 460.0).abs() < 1e-12);
        assert_eq!(d.plus(&d).share().unwrap().idle, s.idle);
        assert_eq!(CpuTimes::default().share(), None);
    }

    #[test]
    fn a_text_that_is_not_proc_stat_gives_nothing() {
        for bad in ["", "intr 1 2 3\n", "cpu 1 2 3\n", "cpu a b c d e f g h\n"] {
            assert_eq!(CpuTimes::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn this_machine_reports_its_totals() {
        let a = CpuTimes::read().expect("/proc/stat");
        std::thread::sleep(std::time::Duration::from_millis(50));
        let b = CpuTimes::read().unwrap();
        let d = b.since(&a);
        assert!(b.busy >= a.busy && b.idle >= a.idle && b.steal >= a.steal);
        assert!(d.busy + d.idle + d.steal > 0, "50 ms on every CPU: {d:?}");
    }

    #[test]
    fn a_process_run_time_is_schedstats_first_field() {
        assert_eq!(parse_schedstat("7306381 120454 52\n"), Some(7306381));
        assert_eq!(parse_schedstat(""), None);
        assert_eq!(parse_schedstat("x 1 2"), None);
        let me = process_ns(std::process::id()).expect("this process's schedstat");
        let spin = std::time::Instant::now();
        while spin.elapsed() < std::time::Duration::from_millis(20) {
            std::hint::black_box(spin.elapsed());
        }
        let later = process_ns(std::process::id()).unwrap();
        assert!(later >= me + 10_000_000, "20 ms of CPU: {me} -> {later}");
        assert_eq!(process_ns(u32::MAX), None);
    }

    #[test]
    fn a_runs_cpu_is_per_tick_and_per_agent_tick() {
        let a = RunCpu {
            world_ns: 1_000_000,
            agents_ns: 8_000_000,
            ticks: 10,
        };
        let b = RunCpu {
            world_ns: 4_000_000,
            agents_ns: 48_000_000,
            ticks: 20,
        };
        let d = b.since(&a);
        // 3 ms of the world over 10 ticks; 40 ms of 4 agents over 10 ticks.
        assert_eq!(d.world_us_per_tick(), Some(300.0));
        assert_eq!(d.agent_us_per_tick(4), Some(1000.0));
        assert_eq!(d.plus(&d).world_us_per_tick(), Some(300.0));
        assert_eq!(RunCpu::default().world_us_per_tick(), None);
        assert_eq!(d.agent_us_per_tick(0), None);
    }
}
