//! Helpers for the integration tests: the workspace's binaries, and in-process runs shared by tests.

pub mod bounded;
pub mod cli;
pub mod clients;
pub mod sim;
pub mod view;

use crate::bounded::Bounded;
use agent::AgentStep;
use protocol::{Mode, Scenario};
use std::path::PathBuf;
use world::World;

/// Path of a workspace binary built beside the test executable (`cargo test --workspace` builds them).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>/deps");
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} is not built: run the tests with `cargo test --workspace --release`",
        path.display()
    );
    path
}

/// The program `launch` runs robots as, which must be an `agent` executable of this build (the
/// `robot` profile's when it was built, else the one beside `launch`), never `launch agent`.
pub fn agent_program() -> launch::program::Program {
    program(launch::program::Role::Agent)
}

/// The program `launch` runs the world as, which must be a `world` executable of this build
/// (the `robot` profile's when it was built, else the one beside `launch`), never `launch world`.
pub fn world_program() -> launch::program::Program {
    program(launch::program::Role::World)
}

fn program(role: launch::program::Role) -> launch::program::Program {
    let program = launch::program::Program::find(role, &bin("launch"));
    assert_ne!(
        program.exe(),
        bin("launch"),
        "a {} of this build",
        role.name()
    );
    program
}

/// Runs one mode in process, calling `observe` with the world (at tick k) and every agent's step for tick k.
pub fn run_observed(
    scenario: &Scenario,
    mode: Mode,
    observe: impl FnMut(&World, &[AgentStep]),
) -> world::ModeOutcome {
    launch::inprocess::run_mode_observed(
        scenario,
        mode,
        None,
        20,
        launch::inprocess::RunLog::Sealed,
        observe,
    )
    .expect("run finishes")
}

/// A run id unique to this test process and name.
pub fn run_id(name: &str) -> String {
    format!("t{}-{name}", std::process::id())
}

/// The pids of the world processes of run `run` (a mode's run id), started as
/// [`world_program`].
pub fn world_processes(run: &str) -> Vec<u32> {
    let exe = format!("{} ", world_program().exe().display());
    processes_with(&[&exe, run])
}

/// Processes whose command line contains every one of `needles`, with their pids.
pub fn processes_with(needles: &[&str]) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|raw| {
                let cmd = String::from_utf8_lossy(&raw).replace('\0', " ");
                needles.iter().all(|n| cmd.contains(n))
            })
        })
        .collect()
}

/// User + system CPU time of a process so far, seconds (0 once it is gone).
pub fn cpu_seconds(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    let hz = nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
        .ok()
        .flatten()
        .unwrap_or(100) as f64;
    ticks / hz
}

/// The figures of a mode's summary that must not depend on the transport (all but timings:
/// wall time, ticks per second, start-up, input latency, the processes' wake-ups).
pub fn physics(mode: &serde_json::Value) -> serde_json::Value {
    let mut m = mode.clone();
    if let Some(o) = m.as_object_mut() {
        o.remove("wall_s");
        o.remove("ticks_per_s");
        o.remove("startup_s");
        if let Some(f) = o.get_mut("faults").and_then(|f| f.as_object_mut()) {
            f.remove("input_latency");
            f.remove("input_latency_by_host");
            f.remove("wakeups");
        }
    }
    m
}

/// The longest a 1 ms sleep overslept over `probe`: how long this machine stalls a process.
pub fn worst_oversleep(probe: std::time::Duration) -> std::time::Duration {
    let started = std::time::Instant::now();
    let mut worst = std::time::Duration::ZERO;
    while started.elapsed() < probe {
        let t = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(1));
        worst = worst.max(
            t.elapsed()
                .saturating_sub(std::time::Duration::from_millis(1)),
        );
    }
    worst
}

/// `DIR/summary.json`, parsed.
pub fn summary(dir: &std::path::Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// One test at a time within a test binary, for the tests that time or count what the machine
/// does: the guard holds the others back until it is dropped.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Waits until run `run` is in the registry of live runs; fails after 30 s.
pub fn wait_live(run: &str) {
    let started = std::time::Instant::now();
    while !protocol::shm::RunEntry::live()
        .iter()
        .any(|e| e.run_id == run)
    {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(30),
            "{run} never went live"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// No file, no process and no registry entry of the given modes of run id `id` remain (they
/// get 5 s to go).
pub fn assert_clean(id: &str, modes: &[&str]) {
    for m in modes {
        let run = protocol::shm::RunId::new(id).unwrap().child(m).unwrap();
        let started = std::time::Instant::now();
        while !run.leftovers().is_empty() && started.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        assert!(
            run.leftovers().is_empty(),
            "{run} left {:?}",
            run.leftovers()
        );
        assert!(
            processes_with(&[run.as_str()]).is_empty(),
            "processes of {run} remain"
        );
        assert!(
            protocol::shm::RunEntry::find(run.as_str()).is_none(),
            "{run} is still in the registry of runs"
        );
    }
}

/// The short scenario's arguments: 8 robots, 2,000 ticks, an early contact.
pub const SHORT: [&str; 6] = ["-n", "8", "--duration", "10", "--set", "obstacle_offset=16"];

/// A short run ([`SHORT`]) in process into `dir`, with `extra` arguments: its summary.
pub fn short_run(dir: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    let args = [&SHORT[..], extra].concat();
    in_process(dir, &args)
}

/// `launch run --transport in-process -q --out OUT ARGS...`, which must succeed; its summary.
pub fn in_process(out: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let o = std::process::Command::new(bin("launch"))
        .args(["run", "--transport", "in-process", "-q", "--out"])
        .arg(out)
        .args(args)
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    summary(out)
}

/// Every tick of a recording (full or sealed) as replay re-derives it, in order; the replay's
/// own outcome, or why it stopped (an incomplete recording stops after its last tick).
pub fn recorded_frames(
    log: &std::path::Path,
) -> (
    Vec<world::runlog::TickFrame>,
    Result<world::ModeOutcome, world::runlog::RunLogError>,
) {
    let mut frames = Vec::new();
    let law = launch::inprocess::ReferenceLaw;
    let result = world::runlog::replay_observed(log, &law, |_, f| {
        frames.push(f.clone());
        Ok(())
    });
    (frames, result)
}

/// The recorded frame of `tick`.
pub fn recorded_frame(log: &std::path::Path, tick: u64) -> world::runlog::TickFrame {
    let (frames, _) = recorded_frames(log);
    frames
        .into_iter()
        .find(|f| f.tick == tick)
        .unwrap_or_else(|| panic!("tick {tick} is not in {}", log.display()))
}

/// Runs `launch` with `args` to its end.
pub fn launch(args: &[&str]) -> std::process::Output {
    std::process::Command::new(bin("launch"))
        .args(args)
        .bounded_output()
}

/// The standard output of a run that succeeded (else a failure showing its standard error).
pub fn ok(o: std::process::Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A JSON array of numbers.
pub fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}
