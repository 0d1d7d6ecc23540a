//! Whom a run trusts: rogue messages are refused and counted, and a run's files are its user's
//! alone.

use super::*;
use tests::bounded::Bounded;

/// A rogue process on a run's input service sends NaN forces, ids out of range, inputs for a
/// robot it does not run, another scenario, a hello for a live robot and another protocol
/// version: every one is refused and counted. A fake world's snapshot and a relay with NaN are
/// refused by the agents. The trajectory is the in-process one.
#[test]
fn rogue_messages_are_refused_and_counted() {
    use protocol::shm::Services;
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("rogue");
    let run_name = format!("{id}-tunable");
    let robots = ROBOTS.to_string();
    let scenario = [
        "-n",
        &robots,
        "--duration",
        "10",
        "--set",
        "obstacle_offset=16",
    ];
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
    let services = Services::open_existing(&node, &run, ROBOTS).unwrap();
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
    send_rogue_uplinks(&publisher, &bell, hash);
    play_a_fake_world(&services, &bell, hash);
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
    // A log written to a file has no terminal's colour codes.
    assert!(!agents.contains('\u{1b}'), "{agents}");
    for reason in [
        "snapshot from another publisher than the world",
        "α relay with an invalid broadcast",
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

/// The rogue run's robots.
const ROBOTS: usize = 8;

/// Five rounds of uplinks no agent of the run sends: NaN forces, ids out of range, inputs for a
/// robot the sender does not run, another scenario, a hello for a live robot, another protocol.
fn send_rogue_uplinks(
    publisher: &protocol::shm::InputPublisher,
    bell: &protocol::wake::Bell,
    hash: u64,
) {
    use protocol::ControlInput;
    use protocol::shm::Uplink;
    let input = |robot: u32, u: [f64; 3]| ControlInput {
        tick: 5,
        robot,
        u,
        ..ControlInput::default()
    };
    let rogues = [
        Uplink::input(input(0, [f64::NAN, 0.0, 0.0]), None, hash),
        Uplink::input(input(ROBOTS as u32 + 91, [1.0, 0.0, 0.0]), None, hash),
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
}

/// A fake world: a well-formed snapshot from another publisher and an α relay with NaN, every
/// 20 ms for 1 s. An agent reads the α relay only on ticks with broadcasts and every 64th tick,
/// and a new publisher's samples sent before a subscriber's next look may not reach it (three
/// rounds in 60 ms were missed by all 130 agents of an earlier version of this test once in
/// CI): the fake world goes on for many such looks.
fn play_a_fake_world(services: &protocol::shm::Services, bell: &protocol::wake::Bell, hash: u64) {
    let fake = services
        .state
        .publisher_builder()
        .initial_max_slice_len(ROBOTS)
        .create()
        .unwrap();
    let fake_alpha = services
        .alpha
        .publisher_builder()
        .initial_max_slice_len(8)
        .create()
        .unwrap();
    for _ in 0..50 {
        let mut s = fake.loan_slice_uninit(ROBOTS).unwrap();
        *s.user_header_mut() = protocol::shm::SnapshotHeader {
            protocol_version: protocol::shm::PROTOCOL_VERSION,
            tick: 1_000_000,
            scenario_hash: hash,
            robots: ROBOTS as u32,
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
    // A file listed may be gone when it is looked at (once in CI: which one was not found
    // out; the run's processes create and remove files as they come up): it shows nothing.
    let file_mode = |p: &Path| {
        std::fs::metadata(p)
            .ok()
            .filter(|m| m.is_file())
            .map(|m| m.permissions().mode() & 0o777)
    };
    let files = ns.leftovers();
    assert!(files.len() > 4, "{files:?}");
    for f in files.iter().chain(&walk(&ns.root())) {
        if let Some(m) = file_mode(f) {
            assert_eq!(m & 0o077, 0, "{} is {m:o}", f.display());
        }
    }
    assert_eq!(mode(&ns.root()), 0o700);
    assert_eq!(mode(&protocol::shm::base_dir()), 0o700);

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
    assert!(!log.contains('\u{1b}'), "{log}");
    assert!(
        log.lines()
            .any(|l| l.contains("message refused") && l.contains("another scenario")),
        "{log}"
    );

    let lost = Command::new(tests::bin("launch"))
        .args(["agent", "--run-id", "nobody-runs-this", "--mode", "tunable"])
        .args(["--robot", "0", "-n", "4", "--startup-timeout", "0.5"])
        .bounded_output();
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
