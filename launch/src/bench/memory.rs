//! The memory of a run's processes, sampled from /proc while it runs.

use super::*;

/// A `Key:   N kB` figure of a /proc file, bytes (0 when the process is gone).
pub(super) fn proc_kb(path: String, key: &str) -> u64 {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| {
            let kb: u64 = t
                .lines()
                .find(|l| l.starts_with(key))?
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            Some(kb * 1024)
        })
        .unwrap_or(0)
}

/// Proportional set size of a process, bytes.
pub(super) fn pss(pid: u32) -> u64 {
    proc_kb(format!("/proc/{pid}/smaps_rollup"), "Pss:")
}

/// Peak resident set of a process (VmHWM), bytes.
pub(super) fn peak_rss(pid: u32) -> u64 {
    proc_kb(format!("/proc/{pid}/status"), "VmHWM:")
}

/// What a process is to the run being measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Role {
    World,
    Agent,
    Other,
}

/// The role of process `pid` in `run`, from its command line (None when it is gone).
fn role(pid: u32, run: &str) -> Option<Role> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    Some(role_of(&raw, run))
}

/// The role of the process whose command line (NUL-separated, as /proc gives it) is `cmdline`.
fn role_of(cmdline: &[u8], run: &str) -> Role {
    let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
    let has = |s: &str| args.contains(&s.as_bytes());
    // The world runs as `launch world` or as a `world` executable.
    let world_exe = args
        .first()
        .is_some_and(|a| a.rsplit(|&b| b == b'/').next() == Some(&b"world"[..]));
    if !has(run) {
        Role::Other
    } else if has("--robot") {
        // An agent runs as `launch agent` or as the `agent` executable; both name a robot.
        Role::Agent
    } else if args.get(1) == Some(&&b"world"[..]) || world_exe {
        Role::World
    } else {
        Role::Other
    }
}

/// The pids of the world and the agents of a run, from /proc. The command line of a run's
/// process is read once (`known`): reading a thousand of them at every look would cost the run
/// measured. Other processes are looked at again (a child between its fork and its exec still
/// shows its parent's).
pub(super) fn processes(
    run: &str,
    known: &mut std::collections::HashMap<u32, Role>,
) -> (Option<u32>, Vec<u32>) {
    let mut world = None;
    let mut agents = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let r = match known.get(&pid) {
            Some(&r) => r,
            None => match role(pid, run) {
                Some(Role::Other) => Role::Other,
                Some(r) => *known.entry(pid).or_insert(r),
                None => continue,
            },
        };
        match r {
            Role::World => world = Some(pid),
            Role::Agent => agents.push(pid),
            Role::Other => {}
        }
    }
    (world, agents)
}

/// Samples the memory of a run's processes until `stop` is set; not while `resting` is (the
/// floors are measured then, and a look at /proc costs them).
pub(super) fn sample_memory(
    run: String,
    stop: &std::sync::atomic::AtomicBool,
    resting: &std::sync::atomic::AtomicBool,
) -> (f64, f64) {
    use std::collections::HashMap;
    let mut agent_peak: HashMap<u32, u64> = HashMap::new();
    let mut world_peak = 0u64;
    let mut known = HashMap::new();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if resting.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        }
        let (world, agents) = processes(&run, &mut known);
        if let Some(w) = world {
            world_peak = world_peak.max(peak_rss(w));
        }
        // Sampling every agent's smaps costs the run CPU: a sample of 32 of them.
        let step = (agents.len() / 32).max(1);
        for &a in agents.iter().step_by(step) {
            let p = pss(a);
            let e = agent_peak.entry(a).or_default();
            *e = (*e).max(p);
        }
        // Every millisecond until an agent is sampled (a short run's agents live for a few
        // tens of milliseconds; before the first agent starts, a look at the processes is
        // cheap), then every 250 ms.
        let nap = if agent_peak.values().any(|&p| p > 0) {
            250
        } else {
            1
        };
        std::thread::sleep(Duration::from_millis(nap));
    }
    let mib = |b: f64| b / (1024.0 * 1024.0);
    let mean = if agent_peak.is_empty() {
        0.0
    } else {
        agent_peak.values().sum::<u64>() as f64 / agent_peak.len() as f64
    };
    (mib(mean), mib(world_peak as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_world_and_the_agents_are_told_by_their_command_lines() {
        let role = |args: &[&str]| role_of(args.join("\0").as_bytes(), "r-tunable");
        let run = ["--run-id", "r-tunable"];
        assert_eq!(
            role(&[&["/t/release/launch", "world"], &run[..]].concat()),
            Role::World
        );
        assert_eq!(role(&[&["/t/robot/world"], &run[..]].concat()), Role::World);
        assert_eq!(role(&[&["world"], &run[..]].concat()), Role::World);
        let agent = [&["/t/robot/agent"], &run[..], &["--robot", "3"]].concat();
        assert_eq!(role(&agent), Role::Agent);
        let agent = [&["/t/release/launch", "agent"], &run[..], &["--robot", "3"]].concat();
        assert_eq!(role(&agent), Role::Agent);
        assert_eq!(
            role(&[&["/t/release/launch", "run"], &run[..]].concat()),
            Role::Other
        );
        assert_eq!(role(&[&["/t/notworld"], &run[..]].concat()), Role::Other);
        assert_eq!(role(&["/t/robot/world", "--run-id", "s"]), Role::Other);
    }
}
