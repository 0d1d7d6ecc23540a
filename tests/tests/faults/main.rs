//! Faults: killed agents are detected, braked and restarted; a killed world takes its agents
//! with it; real-time deadlines are counted and held; rogue messages are refused; Ctrl-C
//! leaves a readable, incomplete result; nothing of a run stays in shared memory.
//!
//! The tests of this file kill processes on a schedule, so they run one at a time.

mod deaths;
mod lifecycle;
mod real_time;
mod trust;

use protocol::shm::{RunEntry, RunId};
use tests::bounded::Bounded;

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// δ_s of the default scenario.
const DELTA_S: f64 = 5.0;

/// A launcher that is stopped (SIGINT, then SIGKILL) if the test fails before it ends, so that
/// a failing test never leaves a run behind.
struct Launched(Option<Child>, std::path::PathBuf);

impl Launched {
    fn id(&self) -> u32 {
        self.0.as_ref().expect("running").id()
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        let Some(mut c) = self.0.take() else {
            return;
        };
        if matches!(c.try_wait(), Ok(None)) {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGINT,
            );
            let until = Instant::now() + Duration::from_secs(10);
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
        }
        let _ = c.wait();
    }
}

fn launch(out: &Path, id: &str, args: &[&str]) -> Launched {
    Launched(Some(spawn_launch(out, id, args)), out.to_path_buf())
}

fn spawn_launch(out: &Path, id: &str, args: &[&str]) -> Child {
    Command::new(tests::bin("launch"))
        .arg("run")
        .arg("--out")
        .arg(out)
        .args(["--run-id", id, "-q"])
        .args(args)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch starts")
}

/// Waits for the launcher, stopping it after `limit`; returns its stderr (read as it comes, so
/// that a full pipe never blocks the launcher).
fn finish(mut launched: Launched, limit: Duration) -> (std::process::ExitStatus, String) {
    let mut child = launched.0.take().expect("running");
    let reader = child.stderr.take().map(|mut e| {
        std::thread::spawn(move || {
            use std::io::Read;
            let mut err = String::new();
            let _ = e.read_to_string(&mut err);
            err
        })
    });
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let err = reader
                .map(|r| r.join().unwrap_or_default())
                .unwrap_or_default();
            return (status, err);
        }
        if started.elapsed() > limit {
            launched.0 = Some(child);
            let mut logs = String::new();
            for mode in ["nominal", "tunable", "guarded"] {
                for log in ["world.log", "agents.log"] {
                    let text = std::fs::read_to_string(launched.1.join(mode).join(log))
                        .unwrap_or_default();
                    let lines: Vec<&str> = text.lines().collect();
                    let tail = lines[lines.len().saturating_sub(15)..].join("\n");
                    if !tail.is_empty() {
                        logs.push_str(&format!("--- {mode}/{log}\n{tail}\n"));
                    }
                }
            }
            panic!("launch did not finish within {limit:?}\n{logs}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `launch resume --run RUN`: starts a run paused before tick 0.
fn resume(run: &str) {
    let o = Command::new(tests::bin("launch"))
        .args(["resume", "--run", run])
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn agent_pid(run: &str, robot: usize) -> u32 {
    let needle = format!("--robot {robot} ");
    let started = Instant::now();
    loop {
        if let Some(&p) = tests::processes_with(&["agent", run, &needle]).first() {
            return p;
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no agent {robot} of {run}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills with SIGKILL; returns the Unix time of the kill, ms.
fn kill9(pid: u32) -> u64 {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill");
    world::unix_ms()
}

fn events<'a>(mode: &'a Value, kind: &str, robot: usize) -> Vec<&'a Value> {
    mode["faults"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == kind && e["robot"] == robot as u64)
        .collect()
}

/// The stable figures of a faulted run: it completes, nobody crosses δ_s, the ledger closes.
fn assert_stable(mode: &Value, baseline_residual: f64) {
    assert_eq!(mode["complete"], true);
    let min = mode["min_pair_distance"].as_f64().unwrap();
    assert!(min > DELTA_S, "min pair distance {min}");
    let e = &mode["energy"];
    let residual = e["ledger_residual_max"].as_f64().unwrap();
    assert!(
        residual <= 1.5 * baseline_residual + 1e-3,
        "ledger residual {residual} against {baseline_residual} without faults"
    );
    let mismatch = e["input_mismatch"].as_f64().unwrap();
    assert!(mismatch.abs() < 1e-6, "lock-step input mismatch {mismatch}");
}

/// One mode of a scenario run in process; its summary.json.
fn in_process(out: &Path, mode: &str, args: &[&str]) -> Value {
    tests::in_process(out, &[&["--mode", mode], args].concat())
}

/// The ledger residual of the same scenario without faults, in process.
fn baseline(args: &[&str], mode: &str) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    in_process(dir.path(), mode, args)["modes"][mode]["energy"]["ledger_residual_max"]
        .as_f64()
        .unwrap()
}

const SIXTEEN: &[&str] = &[
    "-n",
    "16",
    "--duration",
    "60",
    "--set",
    "obstacle_offset=16",
];

/// A started lock-step run of 16 robots paced at 2000 ticks/s (12,000 ticks, about 6 s), once it
/// has run for `warm` ms: its directory, run id, the mode's namespace and the launcher.
fn paced16(
    name: &str,
    mode: &str,
    extra: &[&str],
    warm: u64,
) -> (tempfile::TempDir, String, String, Launched) {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id(name);
    let run = format!("{id}-{mode}");
    let args = [
        SIXTEEN,
        &["--sync", "paced", "--rate", "2000", "--mode", mode],
        extra,
    ]
    .concat();
    let child = launch(dir.path(), &id, &args);
    tests::wait_live(&run);
    std::thread::sleep(Duration::from_millis(warm));
    (dir, id, run, child)
}
