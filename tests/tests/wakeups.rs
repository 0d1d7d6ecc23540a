//! Wake-ups that cannot be lost: the run's bell against real processes.
//!
//! - Many notifier processes and one collector for 100,000 rounds, while inspectors map the
//!   bell, wait on it and let go: no round needs its timeout (iceoryx2 0.10's events lost a
//!   wake-up for good within a few thousand rounds of this pattern,
//!   `../shared/research/iceoryx2-lost-wakeup/`).
//! - A lock-step run of 32 robots for 20,000 ticks while `topics hz` and `topics echo` attach
//!   and detach every second: the in-process trajectory, no wake-up found by a timeout, and a
//!   speed close to the same run without inspectors.

use protocol::shm::RunId;
use protocol::wake::{Bell, Woke};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tests::bounded::Bounded;

/// Removes the bell's files whatever happens to the test.
struct Cleanup(RunId);

impl Drop for Cleanup {
    fn drop(&mut self) {
        self.0.remove_leftovers();
    }
}

#[test]
fn many_notifier_processes_and_one_collector_lose_no_round() {
    const NOTIFIERS: u32 = 8;
    const ROUNDS: u64 = 100_000;
    let run = RunId::new(&tests::run_id("stress")).unwrap();
    let _cleanup = Cleanup(run.clone());
    let bell = Bell::open_or_create(&run).unwrap();
    let start = bell.arrivals();
    // `launch bench-peer futex`: wait for a ring, answer by one arrival, ROUNDS times.
    let mut kids: Vec<_> = (0..NOTIFIERS)
        .map(|_| {
            Command::new(tests::bin("launch"))
                .args(["bench-peer", "futex", "--run", run.as_str()])
                .args(["--round-trips", &ROUNDS.to_string()])
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let stop = AtomicBool::new(false);
    let attached = AtomicU64::new(0);
    let timeouts = std::thread::scope(|s| {
        // Inspectors: map the bell, wait on its tick word a few times, let go; again.
        for _ in 0..2 {
            s.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    let b = Bell::open(&run).unwrap();
                    for _ in 0..20 {
                        let seen = b.tick();
                        b.wait_tick(seen, Duration::from_millis(50));
                    }
                    attached.fetch_add(1, Ordering::Relaxed);
                    drop(b);
                }
            });
        }
        // Every round waits for all arrivals with a bound of 2 s; a round that needs the
        // bound is a lost wake-up.
        let began = Instant::now();
        let mut timeouts = 0u64;
        let mut base = start;
        // The children's first arrival says they are ready.
        'rounds: for round in 0..=ROUNDS {
            if round > 0 {
                base = bell.arrivals();
                bell.ring();
            }
            loop {
                let seen = bell.arrivals();
                let have = seen.since(base);
                if have >= NOTIFIERS {
                    break;
                }
                if bell.wait_arrivals(seen, NOTIFIERS - have, Duration::from_secs(2))
                    == Woke::TimedOut
                {
                    timeouts += 1;
                    if timeouts > 5 || began.elapsed() > Duration::from_secs(600) {
                        break 'rounds;
                    }
                }
            }
        }
        let secs = began.elapsed().as_secs_f64();
        stop.store(true, Ordering::Relaxed);
        eprintln!(
            "{ROUNDS} rounds of {NOTIFIERS} notifier processes in {secs:.1} s ({:.0} rounds/s), {} inspector attachments, {timeouts} rounds that needed the timeout",
            ROUNDS as f64 / secs,
            attached.load(Ordering::Relaxed)
        );
        timeouts
    });
    for k in &mut kids {
        let _ = k.kill();
        let _ = k.wait();
    }
    assert_eq!(timeouts, 0, "rounds that needed the timeout");
    assert!(
        attached.load(Ordering::Relaxed) > 0,
        "no inspector attached while the rounds ran"
    );
}

/// `launch run` of 32 robots for 20,000 lock-step ticks, with extra arguments.
fn run32(dir: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(tests::bin("launch"))
        .args([
            "run",
            "-q",
            "-n",
            "32",
            "--mode",
            "tunable",
            "--duration",
            "100",
        ])
        .args(["--set", "obstacle_offset=16", "--out"])
        .arg(dir)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finished(child: std::process::Child) {
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn inspectors_attaching_every_second_neither_change_nor_stall_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let (quiet, watched, inproc) = (
        dir.path().join("quiet"),
        dir.path().join("watched"),
        dir.path().join("inproc"),
    );
    finished(run32(&inproc, &["--transport", "in-process"]));
    finished(run32(&quiet, &[]));
    let id = tests::run_id("watched");
    let run = format!("{id}-tunable");
    let child = run32(&watched, &["--run-id", &id]);
    let stop = AtomicBool::new(false);
    let attached = AtomicU64::new(0);
    std::thread::scope(|s| {
        s.spawn(|| {
            while !protocol::shm::RunEntry::live()
                .iter()
                .any(|e| e.run_id == run)
            {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            while !stop.load(Ordering::Relaxed) {
                let hz = Command::new(tests::bin("launch"))
                    .args(["topics", "hz", "world/state", "--run", &run])
                    .args(["--duration", "0.5"])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .spawn()
                    .unwrap();
                let echo = Command::new(tests::bin("launch"))
                    .args(["topics", "echo", "agent/input", "--run", &run, "--once"])
                    .output_within(Duration::from_secs(60));
                let _ = hz.wait_with_output();
                if echo.status.success() {
                    attached.fetch_add(1, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        finished(child);
        stop.store(true, Ordering::Relaxed);
    });
    let (q, w, ip) = (
        tests::summary(&quiet),
        tests::summary(&watched),
        tests::summary(&inproc),
    );
    let mode = |v: &Value| v["modes"]["tunable"].clone();
    let (q, w, ip) = (mode(&q), mode(&w), mode(&ip));
    assert_eq!(w["ticks"], 20_000);
    assert_eq!(
        w["trajectory_hash"], ip["trajectory_hash"],
        "inspected run diverged"
    );
    assert_eq!(q["trajectory_hash"], ip["trajectory_hash"]);
    for m in [&q, &w] {
        assert_eq!(
            m["faults"]["wakeups"]["found_by_timeout"], 0,
            "{}",
            m["faults"]["wakeups"]
        );
        assert!(m["faults"]["wakeups"]["hinted"].as_u64().unwrap() > 20_000);
    }
    let ratio = w["ticks_per_s"].as_f64().unwrap() / q["ticks_per_s"].as_f64().unwrap();
    let n = attached.load(Ordering::Relaxed);
    eprintln!(
        "ticks/s with inspectors attaching every second / without: {:.0} / {:.0} = {ratio:.2} ({n} echo attachments)",
        w["ticks_per_s"].as_f64().unwrap(),
        q["ticks_per_s"].as_f64().unwrap()
    );
    assert!(n >= 2, "the inspectors attached {n} times");
    assert!(
        ratio >= 0.7,
        "with inspectors at {ratio:.2} of the speed without"
    );
}
