//! How a run ends and what it leaves: Ctrl-C, crashed runs and `launch clean`, limits checked
//! up front, a stopped and continued run.

use super::*;
use tests::bounded::Bounded;

/// SIGINT on `launch run`: every process stops, summary.json says incomplete, the recording
/// reads up to its last whole frame, and no shared memory remains.
#[test]
fn ctrl_c_writes_an_incomplete_summary_and_leaves_nothing() {
    let _one = tests::serial();
    let (dir, id, _run, child) = paced16("sigint", "tunable", &[], 1500);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let (status, err) = finish(child, Duration::from_secs(20));
    assert!(!status.success());
    assert!(err.contains("stopped by a signal"), "{err}");
    let m = &tests::summary(dir.path())["modes"]["tunable"];
    assert_eq!(m["complete"], false);
    let ticks = m["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 12_000, "stopped at tick {ticks}");
    let (frames, end) = tests::recorded_frames(&dir.path().join("tunable/run.log"));
    assert_eq!(
        frames.len() as u64,
        ticks,
        "every tick up to the stop is recorded"
    );
    assert!(
        matches!(end, Err(world::runlog::RunLogError::Incomplete { .. })),
        "{end:?}"
    );
    tests::assert_clean(&id, &["tunable"]);
}

/// `launch clean --dry-run` lists what a crashed run left (here: every process of it killed);
/// `launch run` removes it at start-up (as `launch clean` does), and leaves a live run alone.
/// The killed processes stay zombies all along, as under a container's init that never reaps
/// them: this test process adopts its orphaned descendants and reaps them only at the end.
#[test]
fn clean_removes_crashed_runs_only() {
    let _one = tests::serial();
    let mut adopter = Subreaper::new();
    let dir = tempfile::tempdir().unwrap();
    let crashed = tests::run_id("crashed");
    let live = tests::run_id("alive");
    let short = ["-n", "4", "--mode", "tunable", "--pause-at-start"];
    let a = launch(&dir.path().join("a"), &crashed, &short);
    // The live run waits paused for its resume all along (the resume is a state in the run's
    // bell: it cannot be missed, however busy the machine).
    let b = launch(&dir.path().join("b"), &live, &short);
    tests::wait_live(&format!("{crashed}-tunable"));
    tests::wait_live(&format!("{live}-tunable"));
    let crashed_run = RunId::new(&crashed).unwrap().child("tunable").unwrap();
    // Every process of the crashed run is up before the crash: an agent spawned after it
    // would outlive it and, finding no world, clean up what this test looks for.
    let started = Instant::now();
    while tests::processes_with(&["agent", crashed_run.as_str()]).len() < 4 {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "agents never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut pids = tests::processes_with(&[crashed_run.as_str()]);
    pids.push(a.id());
    for &p in &pids {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(p as i32),
            nix::sys::signal::Signal::SIGKILL,
        );
    }
    let orphans = pids.iter().filter(|&&p| p != a.id()).copied().collect();
    adopter.reap_later(orphans);
    let _ = finish(a, Duration::from_secs(10));
    assert!(!crashed_run.leftovers().is_empty(), "a crash leaves files");
    std::thread::sleep(Duration::from_millis(2100));
    let o = Command::new(tests::bin("launch"))
        .args(["clean", "--dry-run"])
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listed = String::from_utf8_lossy(&o.stdout);
    assert!(listed.contains(&crashed_run.tag()), "{listed}");
    assert!(
        !crashed_run.leftovers().is_empty(),
        "--dry-run removed files"
    );
    // A new run cleans crashed runs up at start-up.
    let o = Command::new(tests::bin("launch"))
        .args([
            "run",
            "-q",
            "-n",
            "2",
            "--duration",
            "0.05",
            "--mode",
            "tunable",
        ])
        .arg("--out")
        .arg(dir.path().join("c"))
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        crashed_run.leftovers().is_empty(),
        "{:?}",
        crashed_run.leftovers()
    );
    let o = Command::new(tests::bin("launch"))
        .arg("clean")
        .bounded_output();
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && said.contains("0 stale file(s) removed"),
        "{said}"
    );
    let live_run = RunId::new(&live).unwrap().child("tunable").unwrap();
    assert!(!live_run.leftovers().is_empty(), "the live run was touched");
    resume(live_run.as_str());
    let (status, err) = finish(b, Duration::from_secs(60));
    assert!(status.success(), "the live run still completes: {err}");
    tests::assert_clean(&live, &["tunable"]);
}

/// Limits are checked before anything starts, and each names the limit.
#[test]
fn machine_limits_and_a_bad_output_directory_are_reported_up_front() {
    let _one = tests::serial();
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -n 150 && exec '{}' run -q -n 64 --out {}",
            tests::bin("launch").display(),
            tempfile::tempdir().unwrap().path().display()
        ))
        .bounded_output();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("open files") && err.contains("ulimit -n"),
        "{err}"
    );
    assert!(tests::processes_with(&["--robot 63 "]).is_empty());
    let o = Command::new(tests::bin("launch"))
        .args(["run", "-q", "-n", "4", "--out", "/proc/version/out"])
        .bounded_output();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("output directory /proc/version/out"), "{err}");
}

/// A stop and continue (Ctrl-Z then fg) and a tracer seizing and leaving the world and an agent
/// do not disturb the run: it completes with the trajectory of an undisturbed run. (`strace -c
/// -p <world>` used to end a run, "stopped by a signal", through an EINTR that this sequence of
/// ptrace calls does not reproduce; an interrupted wait is a `Woke::Interrupted` that looks
/// again, `protocol::wake`.)
#[test]
fn a_stopped_and_continued_run_completes_undisturbed() {
    let (dir, _id, run, child) =
        paced16("stopcont", "tunable", &["--restart-policy", "never"], 300);
    let world = *tests::world_processes(&run).first().expect("world");
    let agent = agent_pid(&run, 5);
    let signal = |pid: u32, s: nix::sys::signal::Signal| {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), s).expect("signal")
    };
    for pid in [world, agent] {
        signal(pid, nix::sys::signal::Signal::SIGSTOP);
        std::thread::sleep(Duration::from_millis(200));
        signal(pid, nix::sys::signal::Signal::SIGCONT);
        std::thread::sleep(Duration::from_millis(200));
        let p = nix::unistd::Pid::from_raw(pid as i32);
        // As strace does: seize, interrupt, wait for the stop, let go.
        match nix::sys::ptrace::seize(p, nix::sys::ptrace::Options::empty()) {
            Ok(()) => {
                nix::sys::ptrace::interrupt(p).expect("interrupt");
                nix::sys::wait::waitpid(p, None).expect("traced process stops");
                // Then to its next system-call stop, as a tracer of system calls goes.
                nix::sys::ptrace::syscall(p, None).expect("resume to a system call");
                nix::sys::wait::waitpid(p, None).expect("system-call stop");
                nix::sys::ptrace::detach(p, None).expect("detach");
            }
            Err(e) => eprintln!("ptrace not permitted here ({e}); stop and continue only"),
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let (status, err) = finish(child, Duration::from_secs(90));
    assert!(status.success(), "{err}");
    let multi = tests::summary(dir.path());
    let mode = &multi["modes"]["tunable"];
    assert_eq!(mode["complete"], true);
    assert!(
        mode["faults"]["events"].as_array().unwrap().is_empty(),
        "{mode:#}"
    );
    let single = in_process(&dir.path().join("single"), "tunable", SIXTEEN);
    assert_eq!(
        mode["trajectory_hash"],
        single["modes"]["tunable"]["trajectory_hash"]
    );
}

/// While it lives, this process is the child subreaper of its descendants: a killed process
/// whose parent is gone too becomes its zombie, not init's. It reaps the processes it was told
/// of when dropped, and stops adopting.
struct Subreaper(Vec<u32>);

impl Subreaper {
    fn new() -> Self {
        nix::sys::prctl::set_child_subreaper(true).expect("PR_SET_CHILD_SUBREAPER");
        Self(Vec::new())
    }

    fn reap_later(&mut self, pids: Vec<u32>) {
        self.0.extend(pids);
    }
}

impl Drop for Subreaper {
    fn drop(&mut self) {
        use nix::sys::wait::{WaitPidFlag, waitpid};
        for &p in &self.0 {
            let pid = nix::unistd::Pid::from_raw(p as i32);
            // Each was killed; one that is not this process's child (its parent still waits
            // for it) returns ECHILD at once.
            let _ = waitpid(pid, Some(WaitPidFlag::__WALL));
        }
        let _ = nix::sys::prctl::set_child_subreaper(false);
    }
}
