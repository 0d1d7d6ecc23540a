//! The decentralized runtime: one world and N agent processes over iceoryx2, bit-identical to
//! the in-process run, isolated per run, idle when waiting, and leaving no shared memory behind.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tests::bounded::Bounded;

/// A short scenario in which the group meets the obstacle within a few seconds.
const SHORT: &[&str] = &["--duration", "10", "--set", "obstacle_offset=16"];

fn launch(out: &Path, run_id: Option<&str>, args: &[&str]) -> Command {
    let mut c = Command::new(tests::bin("launch"));
    c.arg("run").arg("--out").arg(out).args(args);
    if let Some(id) = run_id {
        c.args(["--run-id", id]);
    }
    c.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn run_ok(out: &Path, run_id: Option<&str>, args: &[&str]) -> Value {
    let o = launch(out, run_id, args).bounded_output();
    assert!(
        o.status.success(),
        "launch {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    tests::summary(out)
}

/// Multi-process and in-process give the same figures, bit for bit, in both modes.
fn same_as_in_process(robots: usize) {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id(&format!("same{robots}"));
    let n = robots.to_string();
    let mut args = vec!["-n", n.as_str()];
    args.extend_from_slice(SHORT);
    let multi = run_ok(
        &dir.path().join("multi"),
        Some(&id),
        &[&args[..], &["--transport", "iceoryx2"]].concat(),
    );
    let single = run_ok(
        &dir.path().join("single"),
        None,
        &[&args[..], &["--transport", "in-process"]].concat(),
    );
    assert_eq!(multi["transport"], "iceoryx2");
    assert_eq!(single["transport"], "in-process");
    for mode in ["nominal", "tunable", "guarded"] {
        assert!(
            multi["modes"].get(mode).is_some(),
            "the default run has {mode}"
        );
        assert_eq!(
            tests::physics(&multi["modes"][mode]),
            tests::physics(&single["modes"][mode]),
            "N = {robots}, {mode}"
        );
        // No wait ran out its timeout with its data already there: no lost wake-up.
        let w = &multi["modes"][mode]["faults"]["wakeups"];
        assert_eq!(w["found_by_timeout"], 0, "N = {robots}, {mode}: {w}");
        assert!(
            w["hinted"].as_u64().unwrap() > 0,
            "N = {robots}, {mode}: {w}"
        );
    }
    assert!(
        multi["modes"]["tunable"]["cost"]["samples"]
            .as_u64()
            .unwrap()
            > 0,
        "N = {robots}: no contact"
    );
    assert!(
        multi["modes"]["tunable"]["energy"]["injected"]
            .as_f64()
            .unwrap()
            != 0.0,
        "N = {robots}: no tuning"
    );
    assert_eq!(multi["comparison"], single["comparison"]);
    for f in ["trajectory.csv", "contacts.csv", "energy.csv"] {
        let a = std::fs::read(dir.path().join("multi/tunable").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("single/tunable").join(f)).unwrap();
        assert!(a == b, "{f} differs between transports");
    }
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}

#[test]
fn two_robots_match_the_in_process_run() {
    same_as_in_process(2);
}

#[test]
fn eight_robots_match_the_in_process_run() {
    same_as_in_process(8);
}

#[test]
fn sixty_four_robots_match_the_in_process_run() {
    same_as_in_process(64);
}

#[test]
fn agents_are_separate_processes_and_a_waiting_run_is_idle() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("idle");
    let robots = 8;
    let mut child = launch(
        dir.path(),
        Some(&id),
        &[
            "-n",
            "8",
            "--mode",
            "tunable",
            "--hold-start",
            "4",
            "--duration",
            "5",
        ],
    )
    .spawn()
    .unwrap();
    let tag = format!("{id}-tunable");
    // The robots run the workspace's `agent` executable (of this build: the `robot` profile's
    // when it was built, else the one beside `launch`), not `launch agent`.
    let program = tests::agent_program();
    let agent_exe = format!("{} ", program.exe().display());
    let started = Instant::now();
    let mut agents = Vec::new();
    while agents.len() < robots && started.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
        agents = tests::processes_with(&[&agent_exe, &tag]);
    }
    assert_eq!(agents.len(), robots, "agent processes alive for {tag}");
    // The world likewise runs as the workspace's `world` executable of this build.
    let world = tests::world_processes(&tag);
    assert_eq!(world.len(), 1, "one world process");
    // Let start-up finish (every agent's input port is up), then measure one second of the hold.
    let run_name = tag.clone();
    loop {
        let ready = protocol::shm::RunEntry::live()
            .into_iter()
            .find(|e| e.run_id == run_name)
            .and_then(|e| launch::inspect::Inspector::attach(e).ok())
            .is_some_and(|i| {
                use iceoryx2::service::port_factory::PortFactory;
                i.services
                    .inputs()
                    .map(|(_, g)| g.dynamic_config().number_of_publishers())
                    .sum::<usize>()
                    == robots
            });
        if ready {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "agents never connected"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let pids: Vec<u32> = agents.iter().chain(&world).copied().collect();
    let cpu = |pids: &[u32]| pids.iter().map(|&p| tests::cpu_seconds(p)).sum::<f64>();
    let (c0, t0) = (cpu(&pids), Instant::now());
    std::thread::sleep(Duration::from_millis(1000));
    let (c1, t1) = (cpu(&pids), t0.elapsed().as_secs_f64());
    assert!(
        tests::processes_with(&[&agent_exe, &tag]).len() == robots,
        "the run was still holding while measured"
    );
    let share = (c1 - c0) / t1;
    eprintln!(
        "idle: {} processes used {:.2} % of a core while holding",
        pids.len(),
        100.0 * share
    );
    assert!(
        share < 0.05,
        "{} waiting processes used {:.1} % of a core",
        pids.len(),
        100.0 * share
    );
    let status = child.wait().unwrap();
    assert!(status.success());
    assert_eq!(
        tests::summary(dir.path())["modes"]["tunable"]["ticks"],
        1000
    );
    assert!(
        tests::processes_with(&[&tag]).is_empty(),
        "processes of {tag} outlived the run"
    );
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let dir = tempfile::tempdir().unwrap();
    let args = [&["-n", "8"][..], SHORT].concat();
    let reference = run_ok(
        &dir.path().join("ref"),
        None,
        &[&args[..], &["--transport", "in-process"]].concat(),
    );
    let ids = [tests::run_id("twin-a"), tests::run_id("twin-b")];
    let children: Vec<_> = ids
        .iter()
        .map(|id| {
            launch(&dir.path().join(id), Some(id), &args)
                .spawn()
                .unwrap()
        })
        .collect();
    for (id, c) in ids.iter().zip(children) {
        let o = c.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "{id}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let s = tests::summary(&dir.path().join(id));
        for mode in ["nominal", "tunable"] {
            assert_eq!(
                s["modes"][mode]["trajectory_hash"], reference["modes"][mode]["trajectory_hash"],
                "{id} {mode}"
            );
        }
        tests::assert_clean(id, &["nominal", "tunable", "guarded"]);
    }
}

#[test]
fn interrupting_launch_stops_every_process_and_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("sigint");
    let mut child = launch(dir.path(), Some(&id), &["-n", "8", "--duration", "5000"])
        .spawn()
        .unwrap();
    let started = Instant::now();
    while tests::processes_with(&["--robot ", &id]).len() < 16
        && started.elapsed() < Duration::from_secs(20)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "launch did not stop after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success(), "an interrupted run reports failure");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(
        err.contains("stopped by a signal") || err.contains("interrupted"),
        "{err}"
    );
    assert!(
        tests::processes_with(&[&id]).is_empty(),
        "processes of {id} outlived launch"
    );
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}

#[test]
fn a_run_id_in_use_is_refused_without_touching_the_live_run() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("busy");
    let args = [
        "-n",
        "4",
        "--mode",
        "tunable",
        "--hold-start",
        "2",
        "--duration",
        "5",
    ];
    let first = launch(&dir.path().join("first"), Some(&id), &args)
        .spawn()
        .unwrap();
    let started = Instant::now();
    while tests::processes_with(&["--robot ", &id]).len() < 4
        && started.elapsed() < Duration::from_secs(20)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let second = launch(&dir.path().join("second"), Some(&id), &args).bounded_output();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("is in use by") && err.contains(&id), "{err}");
    let first = first.wait_with_output().unwrap();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert_eq!(
        tests::summary(&dir.path().join("first"))["modes"]["tunable"]["ticks"],
        1000
    );
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}

/// A reader of the world's neighbour lists (agents find their own in the snapshot; the world
/// publishes the lists while anyone subscribes) gets them for the ticks it reads, and each
/// robot's list is every other robot within the reach, compared pair by pair on the snapshot
/// of the same tick.
#[test]
fn a_reader_of_the_worlds_lists_gets_exact_lists() {
    use protocol::shm::{RunEntry, Services};
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("lists");
    let robots = 16;
    let child = launch(
        dir.path(),
        Some(&id),
        &[
            &[
                "-n", "16", "--mode", "tunable", "--sync", "paced", "--rate", "500",
            ][..],
            SHORT,
        ]
        .concat(),
    )
    .spawn()
    .unwrap();
    let run_name = format!("{id}-tunable");
    tests::wait_live(&run_name);
    let entry = (RunEntry::live().into_iter())
        .find(|e| e.run_id == run_name)
        .unwrap();
    let run = entry.run().unwrap();
    let node = run.node("lists-reader", false).unwrap();
    let services = Services::open_existing(&node, &run, robots).unwrap();
    let near = services
        .near()
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let state = services.state.subscriber_builder().create().unwrap();
    let reach = protocol::near::reach(22.0);
    let mut lists = std::collections::BTreeMap::new();
    let (mut checked, mut pairs) = (0, 0);
    let began = Instant::now();
    while checked < 50 {
        assert!(
            began.elapsed() < Duration::from_secs(30),
            "lists of {checked} ticks in 30 s"
        );
        while let Some(s) = near.receive().unwrap() {
            lists.insert(
                s.user_header().tick,
                (*s.user_header(), s.payload().to_vec()),
            );
        }
        while let Some(s) = state.receive().unwrap() {
            let tick = s.user_header().tick;
            let Some((h, words)) = lists.get(&tick) else {
                continue;
            };
            let entries = s.payload();
            for i in 0..robots {
                let (total, down) = (h.entries as usize, h.down as usize);
                let view = protocol::NearView::from_words(words, robots, total, down, i).unwrap();
                let every: Vec<u32> = (0..robots)
                    .filter(|&j| j != i && protocol::near::distance(entries, i, j) <= reach)
                    .map(|j| j as u32)
                    .collect();
                assert_eq!(view.of(i), &every[..], "tick {tick}, robot {i}");
                pairs += every.len();
            }
            checked += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    drop((near, state, services, node));
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(pairs > 50 * robots, "the group has neighbours: {pairs}");
    tests::assert_clean(&id, &["tunable"]);
}

/// An `agent` and a `world` executable of another build beside `launch` (one of them rebuilt
/// alone): the robots run as `launch agent` and the world as `launch world`, the run is as
/// ever, and the user is told once of each, not per mode.
#[test]
fn executables_of_another_build_are_named_and_not_run() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    std::fs::copy(tests::bin("launch"), bin.join("launch")).unwrap();
    for role in ["agent", "world"] {
        let stale = bin.join(role);
        std::fs::write(&stale, "#!/bin/sh\necho 0123456789abcdef\n").unwrap();
        std::fs::set_permissions(&stale, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let id = tests::run_id("otherbuild");
    let out = dir.path().join("run");
    let o = Command::new(bin.join("launch"))
        .args(["run", "-n", "2", "--duration", "0.05", "--run-id", &id])
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .bounded_output();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    for role in ["agent", "world"] {
        let told = format!("the {role} executable is of another build");
        assert_eq!(err.matches(&told).count(), 1, "{err}");
    }
    let s = tests::summary(&out);
    for mode in ["nominal", "tunable", "guarded"] {
        assert_eq!(s["modes"][mode]["complete"], true, "{mode}: {s:#}");
    }
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}
