//! Faults: killed agents are detected, braked and restarted; a killed world takes its agents
//! with it; real-time deadlines are counted and held; rogue messages are refused; Ctrl-C
//! leaves a readable, incomplete result; nothing of a run stays in shared memory.
//!
//! The tests of this file kill processes on a schedule, so they run one at a time.

use protocol::shm::{RunEntry, RunId};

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
        .output()
        .unwrap();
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

/// Lock-step (paced, so that kills land mid-run): without restarts, the world finds the dead
/// agent, brakes its robot and drops its edges, and the run completes.
#[test]
fn a_killed_agent_is_found_and_its_robot_braked() {
    let _one = tests::serial();
    let (dir, id, run, child) = paced16(
        "kill-never",
        "tunable",
        &["--restart-policy", "never"],
        1500,
    );
    let killed = kill9(agent_pid(&run, 3));
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let s = tests::summary(dir.path());
    let m = &s["modes"]["tunable"];
    assert_stable(m, baseline(SIXTEEN, "tunable"));
    let down = events(m, "down", 3);
    assert_eq!(down.len(), 1, "{:#}", m["faults"]);
    assert!(down[0]["detail"].as_str().unwrap().contains("process dead"));
    let detected = down[0]["unix_ms"].as_u64().unwrap() - killed;
    println!("detected robot 3's death {detected} ms after kill -9");
    assert!(detected < 2000, "detection took {detected} ms");
    assert_eq!(events(m, "exited", 3).len(), 1);
    assert!(events(m, "restarted", 3).is_empty());
    let down_at = down[0]["tick"].as_u64().unwrap();
    assert_eq!(
        m["faults"]["down_robot_ticks"].as_u64().unwrap(),
        m["ticks"].as_u64().unwrap() - down_at
    );
    assert!(m["energy"]["status_change"].as_f64().unwrap() != 0.0);
    tests::assert_clean(&id, &["tunable"]);
}

/// Guarded mode with restarts: one agent, then two at once, are killed; each is restarted,
/// rejoins with an empty tank and is taken back by its neighbours.
#[test]
fn killed_agents_are_restarted_and_taken_back() {
    let _one = tests::serial();
    let (dir, id, run, child) = paced16("kill-restart", "guarded", &[], 1500);
    kill9(agent_pid(&run, 3));
    std::thread::sleep(Duration::from_millis(1000));
    let (a, b) = (agent_pid(&run, 7), agent_pid(&run, 11));
    kill9(a);
    kill9(b);
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let s = tests::summary(dir.path());
    let m = &s["modes"]["guarded"];
    assert_stable(m, baseline(SIXTEEN, "guarded"));
    for robot in [3, 7, 11] {
        for kind in ["exited", "restarted", "down", "up"] {
            assert_eq!(
                events(m, kind, robot).len(),
                1,
                "robot {robot} {kind}: {}",
                serde_json::to_string(&m["faults"]["events"]).unwrap()
            );
        }
        let down = events(m, "down", robot)[0]["tick"].as_u64().unwrap();
        let up = events(m, "up", robot)[0]["tick"].as_u64().unwrap();
        assert!(up > down, "robot {robot} up at {up}, down at {down}");
    }
    let tanks = &m["energy"]["tanks"];
    // A robot that dies while it publishes leaves its share of the last step's scale change
    // unreported; its tank, lost with it, held that energy.
    let lost = m["faults"]["tank_lost"].as_f64().unwrap();
    assert!(
        tanks["unpaid_max"].as_f64().unwrap() <= lost + 1e-9,
        "{tanks:#}"
    );
    tests::assert_clean(&id, &["guarded"]);
}

/// Real time: a killed agent is found within the same bound, its robot held until then.
#[test]
fn real_time_finds_a_killed_agent() {
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("kill-rt");
    let run = format!("{id}-tunable");
    let short = [
        "-n",
        "16",
        "--duration",
        "20",
        "--set",
        "obstacle_offset=16",
    ];
    let child = launch(
        dir.path(),
        &id,
        &[
            &short[..],
            &["--mode", "tunable", "--sync", "realtime", "--rate", "1000"],
            &["--restart-policy", "never"],
        ]
        .concat(),
    );
    tests::wait_live(&run);
    std::thread::sleep(Duration::from_millis(1500));
    let killed = kill9(agent_pid(&run, 5));
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let m = &tests::summary(dir.path())["modes"]["tunable"];
    assert_eq!(m["complete"], true);
    assert!(m["min_pair_distance"].as_f64().unwrap() > DELTA_S);
    let down = events(m, "down", 5);
    assert_eq!(down.len(), 1, "{:#}", m["faults"]);
    let detected = down[0]["unix_ms"].as_u64().unwrap() - killed;
    println!("real time: detected robot 5's death {detected} ms after kill -9");
    assert!(detected < 2000, "detection took {detected} ms");
    let latency = &m["faults"]["input_latency"];
    assert!(latency["samples"].as_u64().unwrap() > 0, "{latency:#}");
    tests::assert_clean(&id, &["tunable"]);
}

/// Killing the world: the agents notice and exit by themselves, and launch says what failed.
#[test]
fn a_killed_world_takes_its_agents_with_it() {
    let _one = tests::serial();
    let (_dir, id, run, child) = paced16("kill-world", "tunable", &[], 1000);
    let world = tests::processes_with(&["world", &run])
        .into_iter()
        .find(|&p| {
            std::fs::read_to_string(format!("/proc/{p}/cmdline"))
                .is_ok_and(|c| c.split('\0').nth(1) == Some("world"))
        })
        .expect("the world process");
    let killed = Instant::now();
    kill9(world);
    let (status, err) = finish(child, Duration::from_secs(30));
    assert!(!status.success());
    assert!(err.contains("the world of tunable failed"), "{err}");
    assert!(
        err.contains("SIGKILL") || err.contains("signal: 9"),
        "{err}"
    );
    println!(
        "launch reported the dead world after {:?}",
        killed.elapsed()
    );
    tests::assert_clean(&id, &["tunable"]);
}

/// A deliberately slow agent misses its deadlines: its last input is held, it is taken down
/// after --max-misses in a row, restarted, and the run stays stable.
#[test]
fn deadline_misses_are_held_counted_and_survived() {
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("slow");
    let short = [
        "-n",
        "16",
        "--duration",
        "10",
        "--set",
        "obstacle_offset=16",
    ];
    let child = launch(
        dir.path(),
        &id,
        &[
            &short[..],
            &["--mode", "tunable", "--sync", "realtime", "--rate", "200"],
            &[
                "--slow-agent",
                "2:20",
                "--max-misses",
                "5",
                "--max-restarts",
                "2",
            ],
        ]
        .concat(),
    );
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let m = &tests::summary(dir.path())["modes"]["tunable"];
    assert_eq!(m["complete"], true);
    assert!(m["min_pair_distance"].as_f64().unwrap() > DELTA_S);
    let misses = &m["faults"]["deadline_misses"];
    println!(
        "deadline misses: {misses}, latency {}",
        m["faults"]["input_latency"]
    );
    assert!(misses["2"].as_u64().unwrap_or(0) >= 5, "{misses}");
    let down = events(m, "down", 2);
    assert!(!down.is_empty(), "{:#}", m["faults"]);
    assert!(
        down[0]["detail"]
            .as_str()
            .unwrap()
            .contains("deadlines missed")
    );
    assert!(events(m, "restarted", 2).len() <= 2);
    tests::assert_clean(&id, &["tunable"]);
}

/// paper-64 in real time at a rate this machine holds: no deadline is missed.
#[test]
fn paper_64_in_real_time_misses_no_deadline() {
    let _one = tests::serial();
    // A shared machine stalls its processes now and then (seen here: a bare 1 ms sleep
    // overslept by up to 43 ms). The rate this machine holds is one whose period exceeds the
    // stalls it shows right now, so each attempt first measures them; one of three attempts must
    // miss nothing. Every attempt's figures are printed.
    let mut misses = Vec::new();
    for attempt in 0..3 {
        let stall_ms = tests::worst_oversleep(Duration::from_millis(500)).as_secs_f64() * 1e3;
        let rate = (1000.0 / (2.0 * stall_ms + 5.0)).clamp(5.0, 100.0).floor();
        let ticks = 60.0;
        let dir = tempfile::tempdir().unwrap();
        let id = tests::run_id(&format!("rt64-{attempt}"));
        let duration = (ticks * 0.005).to_string();
        let rate_arg = rate.to_string();
        let child = launch(
            dir.path(),
            &id,
            &[
                "--duration",
                &duration,
                "--mode",
                "tunable",
                "--sync",
                "realtime",
                "--rate",
                &rate_arg,
            ],
        );
        let (status, err) = finish(child, Duration::from_secs(60));
        assert!(status.success(), "{err}");
        let m = &tests::summary(dir.path())["modes"]["tunable"];
        let f = &m["faults"];
        println!(
            "paper-64 in real time, attempt {attempt}: stalls up to {stall_ms:.1} ms, so {rate} Hz: \
             misses {}, latency {}",
            f["deadline_misses"], f["input_latency"]
        );
        assert!(f["events"].as_array().unwrap().is_empty(), "{f:#}");
        tests::assert_clean(&id, &["tunable"]);
        if f["deadline_misses"] == serde_json::json!({}) {
            return;
        }
        misses.push(f["deadline_misses"].clone());
    }
    panic!("every attempt missed deadlines: {misses:?}");
}

/// A rogue process on a run's input service sends NaN forces, ids out of range, inputs for a
/// robot it does not run, another scenario, a hello for a live robot and another protocol
/// version: every one is refused and counted. A fake world's snapshot, a relay with NaN and
/// neighbour lists naming robots that do not exist are refused by the agents. The trajectory is
/// the in-process one.
#[test]
fn rogue_messages_are_refused_and_counted() {
    use protocol::ControlInput;
    use protocol::shm::{Services, Uplink};
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("rogue");
    let run_name = format!("{id}-tunable");
    let scenario = ["-n", "8", "--duration", "10", "--set", "obstacle_offset=16"];
    let child = launch(
        &dir.path().join("multi"),
        &id,
        &[
            &scenario[..],
            &["--mode", "tunable", "--sync", "paced", "--rate", "1000"],
        ]
        .concat(),
    );
    tests::wait_live(&run_name);
    let entry = RunEntry::live()
        .into_iter()
        .find(|e| e.run_id == run_name)
        .unwrap();
    let run = entry.run().unwrap();
    let node = run.node("rogue", false).unwrap();
    let services = Services::open_existing(&node, &run, 8).unwrap();
    let publisher = services
        .input_of(0)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let bell = protocol::wake::Bell::open(&run).unwrap();
    let hash = entry.scenario_hash;
    // Once the run ticks: a hello for robot 2 before its agent's own would take the robot
    // (see docs/security.md).
    let watch = services.state.subscriber_builder().create().unwrap();
    let started = Instant::now();
    while watch.receive().unwrap().is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the run never ticked"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(watch);
    let input = |robot: u32, u: [f64; 3]| ControlInput {
        tick: 5,
        robot,
        u,
        ..ControlInput::default()
    };
    let rogues = [
        Uplink::input(input(0, [f64::NAN, 0.0, 0.0]), None, hash),
        Uplink::input(input(99, [1.0, 0.0, 0.0]), None, hash),
        Uplink::input(input(1, [1e6, 0.0, 0.0]), None, hash),
        Uplink::input(input(1, [1.0, 0.0, 0.0]), None, hash ^ 1),
        Uplink::hello(2, hash),
        Uplink {
            protocol_version: 99,
            ..Uplink::hello(3, hash)
        },
    ];
    for _ in 0..5 {
        for r in &rogues {
            publisher.send_copy(*r).unwrap();
            bell.arrived(1);
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    // A fake world: a well-formed snapshot from another publisher, an α relay with NaN, and
    // neighbour lists naming robots that do not exist.
    let fake = services
        .state
        .publisher_builder()
        .initial_max_slice_len(8)
        .create()
        .unwrap();
    let fake_alpha = services
        .alpha
        .publisher_builder()
        .initial_max_slice_len(8)
        .create()
        .unwrap();
    let fake_near = services
        .near
        .publisher_builder()
        .initial_max_slice_len(16)
        .create()
        .unwrap();
    for _ in 0..3 {
        // Neighbour lists naming robots that do not exist.
        let mut l = fake_near.loan_slice_uninit(16).unwrap();
        *l.user_header_mut() = protocol::shm::NearHeader {
            robots: 8,
            entries: 7,
            ..Default::default()
        };
        l.write_from_fn(|k| if k < 9 { 0 } else { 99 })
            .send()
            .unwrap();
        let mut s = fake.loan_slice_uninit(8).unwrap();
        *s.user_header_mut() = protocol::shm::SnapshotHeader {
            protocol_version: protocol::shm::PROTOCOL_VERSION,
            tick: 1_000_000,
            scenario_hash: hash,
            robots: 8,
            ..Default::default()
        };
        s.write_from_fn(|_| protocol::shm::SnapshotEntry::default())
            .send()
            .unwrap();
        let mut a = fake_alpha.loan_slice_uninit(1).unwrap();
        *a.user_header_mut() = protocol::shm::AlphaHeader {
            effective_tick: 1_000_000,
            count: 1,
            reserved: 0,
        };
        a.write_from_fn(|_| protocol::ScaleBroadcast {
            effective_tick: 1_000_000,
            sender: 0,
            reserved: 0,
            alpha: f64::NAN,
            gamma: 1.0,
        })
        .send()
        .unwrap();
        bell.ring();
        std::thread::sleep(Duration::from_millis(20));
    }
    drop((fake, fake_alpha, fake_near));
    drop((publisher, bell, services, node));
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let multi = tests::summary(&dir.path().join("multi"));
    let rejected = &multi["modes"]["tunable"]["faults"]["rejected"];
    let count = |reason: &str| -> u64 {
        rejected
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["reason"].as_str().unwrap().contains(reason))
            .map(|r| r["count"].as_u64().unwrap())
            .sum()
    };
    println!("rejected: {rejected}");
    assert_eq!(count("non-finite"), 5, "{rejected:#}");
    assert_eq!(count("out of range"), 5, "{rejected:#}");
    assert_eq!(count("not the robot's process"), 5, "{rejected:#}");
    assert_eq!(count("another scenario"), 5, "{rejected:#}");
    assert_eq!(count("already run by a live process"), 5, "{rejected:#}");
    assert_eq!(count("another protocol version"), 5, "{rejected:#}");
    assert!(
        rejected
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["pid"] == std::process::id()),
        "every reject names the rogue's pid: {rejected:#}"
    );
    let agents = std::fs::read_to_string(dir.path().join("multi/tunable/agents.log")).unwrap();
    for reason in [
        "snapshot from another publisher than the world",
        "α relay with an invalid broadcast",
        "neighbour lists from another publisher than the world",
    ] {
        assert!(
            agents.contains(reason),
            "agents did not refuse: {reason}\n{agents}"
        );
    }
    let single = in_process(&dir.path().join("single"), "tunable", &scenario);
    assert_eq!(
        multi["modes"]["tunable"]["trajectory_hash"], single["modes"]["tunable"]["trajectory_hash"],
        "the rogue changed the trajectory"
    );
    tests::assert_clean(&id, &["tunable"]);
}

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
    let mut log = world::runlog::RunLogReader::open(&dir.path().join("tunable/run.log")).unwrap();
    let mut frames = 0;
    while log.next_tick().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, ticks, "every tick up to the stop is recorded");
    tests::assert_clean(&id, &["tunable"]);
}

/// `launch clean --dry-run` lists what a crashed run left (here: every process of it killed);
/// `launch run` removes it at start-up (as `launch clean` does), and leaves a live run alone.
#[test]
fn clean_removes_crashed_runs_only() {
    let _one = tests::serial();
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
    for p in pids {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(p as i32),
            nix::sys::signal::Signal::SIGKILL,
        );
    }
    let _ = finish(a, Duration::from_secs(10));
    assert!(!crashed_run.leftovers().is_empty(), "a crash leaves files");
    std::thread::sleep(Duration::from_millis(2100));
    let o = Command::new(tests::bin("launch"))
        .args(["clean", "--dry-run"])
        .output()
        .unwrap();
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
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        crashed_run.leftovers().is_empty(),
        "{:?}",
        crashed_run.leftovers()
    );
    let o = Command::new(tests::bin("launch"))
        .arg("clean")
        .output()
        .unwrap();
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

/// A run's shared memory is its user's only: files 0600 or 0400, its root directory 0700. An
/// agent of another scenario is refused (it says why, and the world names it); an agent of a
/// run id nobody runs gives up with a message naming the run id.
#[test]
fn runs_are_private_and_strangers_are_refused() {
    use std::os::unix::fs::PermissionsExt;
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("private");
    let run = format!("{id}-tunable");
    let child = launch(
        dir.path(),
        &id,
        &[
            "-n",
            "4",
            "--mode",
            "tunable",
            "--pause-at-start",
            "--duration",
            "2",
        ],
    );
    tests::wait_live(&run);
    let ns = RunId::new(&run).unwrap();
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    let files = ns.leftovers();
    assert!(files.len() > 4, "{files:?}");
    for f in files.iter().filter(|f| f.is_file()) {
        assert_eq!(mode(f) & 0o077, 0, "{} is {:o}", f.display(), mode(f));
    }
    assert_eq!(mode(&ns.root()), 0o700);
    assert_eq!(mode(&protocol::shm::base_dir()), 0o700);
    for entry in walk(&ns.root()) {
        if !entry.is_dir() {
            assert_eq!(
                mode(&entry) & 0o077,
                0,
                "{} is {:o}",
                entry.display(),
                mode(&entry)
            );
        }
    }

    let stranger = Command::new(tests::bin("launch"))
        .args([
            "agent", "--run-id", &run, "--mode", "tunable", "--robot", "1",
        ])
        .args(["-n", "4", "--duration", "2", "--set", "seed=2"])
        .args(["--startup-timeout", "20"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    resume(&run);
    let (status, err) = finish(
        Launched(Some(stranger), dir.path().to_path_buf()),
        Duration::from_secs(30),
    );
    assert!(!status.success());
    assert!(err.contains("another scenario"), "{err}");
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let log = std::fs::read_to_string(dir.path().join("tunable/world.log")).unwrap();
    assert!(
        log.lines()
            .any(|l| l.contains("message refused") && l.contains("another scenario")),
        "{log}"
    );

    let lost = Command::new(tests::bin("launch"))
        .args(["agent", "--run-id", "nobody-runs-this", "--mode", "tunable"])
        .args(["--robot", "0", "-n", "4", "--startup-timeout", "0.5"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&lost.stderr);
    assert!(!lost.status.success());
    assert!(err.contains("nobody-runs-this"), "{err}");
    assert!(err.contains("no world"), "{err}");
    tests::assert_clean(&id, &["tunable"]);
    assert!(
        RunId::new("nobody-runs-this")
            .unwrap()
            .leftovers()
            .is_empty()
    );
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        }
        out.push(p);
    }
    out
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
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("open files") && err.contains("ulimit -n"),
        "{err}"
    );
    assert!(tests::processes_with(&["--robot 63 "]).is_empty());
    let o = Command::new(tests::bin("launch"))
        .args(["run", "-q", "-n", "4", "--out", "/proc/version/out"])
        .output()
        .unwrap();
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
    let world = *tests::processes_with(&["world", &run])
        .first()
        .expect("world");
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
