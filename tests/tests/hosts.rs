//! Several hosts, simulated on one machine ([`tests::sim`]): the world's host runs robots 0-1,
//! two more hosts run 2-6 and 7, each in its own network, IPC and mount namespaces, joined by
//! veth pairs. (Five robots of one input group on one host: more than a subscriber queues per
//! publisher, had the bridge one publisher for them all.) Lock-step and real time give the one-host trajectory; a cut link takes the
//! host's robots down within the link timeout, and they rejoin when it is back.
//!
//! Network namespaces need root, so the tests are ignored by `cargo test`; `.ci/run` runs them
//! with `--include-ignored` where namespaces can be made, and fails under CI=true where they
//! cannot. Run by hand, a test fails and says why where they cannot be made.

use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use tests::sim::{Sim, say};

const EIGHT: &[&str] = &["-n", "8", "--set", "obstacle_offset=16"];

/// The simulation, or None (said on stderr) where namespaces are not permitted.
fn sim(test: &str, name: &str) -> Option<Sim> {
    sim_with(test, name, &[])
}

/// As [`sim`], with extra arguments for every `launch host`.
fn sim_with(test: &str, name: &str, host_args: &[&str]) -> Option<Sim> {
    match Sim::new(name, &["2-6", "7"], Path::new(env!("CARGO_TARGET_TMPDIR"))) {
        Ok(mut s) => match s.start_hosts(host_args) {
            Ok(()) => Some(s),
            Err(e) => panic!("{e}"),
        },
        // Never a pass that did not run: a machine without namespaces fails the test.
        Err(why) => panic!("{test} cannot run here: network namespaces are not permitted ({why})"),
    }
}

/// The summary of an in-process run of the same scenario.
fn reference(args: &[&str]) -> Value {
    tests::in_process(tempfile::tempdir().unwrap().path(), args)
}

fn hash<'a>(s: &'a Value, mode: &str) -> &'a str {
    s["modes"][mode]["trajectory_hash"].as_str().unwrap()
}

#[test]
#[ignore = "needs root and network namespaces: .ci/run runs it where it can"]
fn three_hosts_give_the_one_host_trajectory_in_lock_step_and_real_time() {
    let _one = tests::serial();
    let Some(sim) = sim("three_hosts_give_the_one_host_trajectory", "same") else {
        return;
    };
    let names = sim.ns.clone();
    let lock_step = [EIGHT, &["--duration", "4", "--mode", "both"]].concat();
    let out = sim.dir.path().join("lockstep");
    let (ok, err) = sim.run(&out, &lock_step, Duration::from_secs(120));
    assert!(ok, "{err}\n{}", sim.logs());
    let s = tests::summary(&out);
    let one = reference(&lock_step);
    for mode in ["nominal", "tunable"] {
        assert_eq!(hash(&s, mode), hash(&one, mode), "{mode}");
        let m = &s["modes"][mode];
        assert!(
            m["faults"]["events"].as_array().unwrap().is_empty(),
            "{m:#}"
        );
        let by_host = &m["faults"]["input_latency_by_host"];
        assert_eq!(by_host.as_object().unwrap().len(), 3, "{by_host}");
        say(&format!(
            "lock-step, {mode}: {:.0} ticks/s, input latency p50 µs by host: {} / {} / {}",
            m["ticks_per_s"].as_f64().unwrap(),
            by_host["0"]["p50_us"],
            by_host["1"]["p50_us"],
            by_host["2"]["p50_us"]
        ));
    }
    let hosts = s["hosts"].as_array().unwrap();
    let robots: Vec<&Value> = hosts.iter().map(|h| &h["robots"]).collect();
    assert_eq!(
        serde_json::to_string(&robots).unwrap(),
        "[[0,1],[2,3,4,5,6],[7]]"
    );

    // Real time at a rate whose period exceeds this machine's stalls right now (measured
    // first, as in the faults tests): every input is in before its deadline, and the
    // trajectory is lock-step's. One of three attempts must miss nothing. A remote input
    // passes four more processes than a local one (a bridge and Zenoh's threads on each side),
    // each of which the machine can stall: twice the faults tests' margin (seen with theirs:
    // every remote robot missing the same one or two ticks, at 29-49 Hz).
    let one = reference(&[EIGHT, &["--duration", "0.5", "--mode", "tunable"]].concat());
    let mut misses = Vec::new();
    for attempt in 0..3 {
        let stall_ms = tests::worst_oversleep(Duration::from_millis(500)).as_secs_f64() * 1e3;
        let rate = (1000.0 / (4.0 * stall_ms + 10.0)).clamp(5.0, 100.0).floor();
        let rate_arg = rate.to_string();
        let real_time = [
            EIGHT,
            &[
                "--duration",
                "0.5",
                "--mode",
                "tunable",
                "--sync",
                "realtime",
                "--rate",
                &rate_arg,
            ],
        ]
        .concat();
        let out = sim.dir.path().join(format!("realtime-{attempt}"));
        let (ok, err) = sim.run(&out, &real_time, Duration::from_secs(120));
        assert!(ok, "{err}\n{}", sim.logs());
        let s = tests::summary(&out);
        let f = &s["modes"]["tunable"]["faults"];
        let by_host = &f["input_latency_by_host"];
        let p = |h: &str, q: &str| by_host[h][q].as_f64().unwrap();
        say(&format!(
            "real time at {rate} Hz (stalls up to {stall_ms:.1} ms): misses {}, input latency \
             p50 / p99 µs on the world's host {:.0} / {:.0}, on the others {:.0} / {:.0} and {:.0} / {:.0}",
            f["deadline_misses"],
            p("0", "p50_us"),
            p("0", "p99_us"),
            p("1", "p50_us"),
            p("1", "p99_us"),
            p("2", "p50_us"),
            p("2", "p99_us"),
        ));
        if f["deadline_misses"] == serde_json::json!({}) {
            assert_eq!(hash(&s, "tunable"), hash(&one, "tunable"));
            misses.clear();
            break;
        }
        misses.push(f["deadline_misses"].clone());
    }
    assert!(
        misses.is_empty(),
        "every attempt missed deadlines: {misses:?}"
    );
    drop(sim);
    let left = tests::sim::leftover_namespaces();
    assert!(names.iter().all(|n| !left.contains(n)), "{left:?}");
}

#[test]
#[ignore = "needs root and network namespaces: .ci/run runs it where it can"]
fn a_cut_link_takes_the_hosts_robots_down_and_they_rejoin() {
    let _one = tests::serial();
    let Some(sim) = sim("a_cut_link_takes_the_hosts_robots_down", "cut") else {
        return;
    };
    // 4,000 ticks paced at 400 per second: 10 s, with the cut from 3 s to 6 s.
    let args = [
        EIGHT,
        &[
            "--duration",
            "20",
            "--mode",
            "tunable",
            "--sync",
            "paced",
            "--rate",
            "400",
            "--link-timeout",
            "1",
        ],
    ]
    .concat();
    let out = sim.dir.path().join("out");
    let (cut_at, back_at) = std::thread::scope(|scope| {
        let cutter = scope.spawn(|| {
            std::thread::sleep(Duration::from_secs(3));
            let cut = world::unix_ms();
            sim.cut(1, true);
            std::thread::sleep(Duration::from_secs(3));
            sim.cut(1, false);
            (cut, world::unix_ms())
        });
        let started = Instant::now();
        let (ok, err) = sim.run(&out, &args, Duration::from_secs(90));
        assert!(ok, "{err}\n{}", sim.logs());
        assert!(
            started.elapsed() > Duration::from_secs(6),
            "the run ended before the link came back"
        );
        cutter.join().unwrap()
    });
    let s = tests::summary(&out);
    let m = &s["modes"]["tunable"];
    assert_eq!(m["complete"], Value::Bool(true));
    let events = m["faults"]["events"].as_array().unwrap();
    let of = |kind: &str, robot: u64| -> Vec<&Value> {
        events
            .iter()
            .filter(|e| e["kind"] == kind && e["robot"].as_u64() == Some(robot))
            .collect()
    };
    for robot in 2..=6 {
        let down = of("down", robot);
        assert_eq!(down.len(), 1, "robot {robot}: {events:#?}");
        assert!(
            down[0]["detail"].as_str().unwrap().contains("host 1"),
            "{:#}",
            down[0]
        );
        let detected = down[0]["unix_ms"].as_u64().unwrap().saturating_sub(cut_at);
        say(&format!(
            "robot {robot} down {detected} ms after its host's link was cut (link timeout 1000 ms)"
        ));
        assert!(detected < 2000, "detection took {detected} ms");
        let up = of("up", robot);
        assert_eq!(up.len(), 1, "robot {robot} did not rejoin: {events:#?}");
        assert!(up[0]["unix_ms"].as_u64().unwrap() >= back_at);
        assert_eq!(of("restarted", robot).len(), 1, "{events:#?}");
    }
    for robot in [0, 1, 7] {
        assert!(of("down", robot).is_empty(), "robot {robot}: {events:#?}");
    }
    assert!(m["faults"]["down_robot_ticks"].as_u64().unwrap() > 0);
}

/// A world's host that the hosts' file does not name is not listened to: its start request
/// goes unanswered (Zenoh's access control admits the named hosts' ids only), and no agent
/// starts.
#[test]
#[ignore = "needs root and network namespaces: .ci/run runs it where it can"]
fn a_world_host_not_named_in_the_file_is_refused() {
    let _one = tests::serial();
    let Some(sim) = sim("a_world_host_not_named_in_the_file_is_refused", "stranger") else {
        return;
    };
    let text = std::fs::read_to_string(&sim.hosts_file).unwrap();
    let stranger = sim.dir.path().join("stranger.toml");
    std::fs::write(
        &stranger,
        text.replacen("name = \"h0\"", "name = \"intruder\"", 1),
    )
    .unwrap();
    let out = sim.dir.path().join("out");
    let stranger_arg = stranger.display().to_string();
    let args = [
        EIGHT,
        &[
            "--duration",
            "1",
            "--mode",
            "tunable",
            "--startup-timeout",
            "3",
        ],
        &["--hosts", &stranger_arg],
    ]
    .concat();
    let (ok, err) = sim.run_on(&out, &args, Duration::from_secs(60));
    assert!(!ok, "a stranger's run went ahead");
    assert!(err.contains("did not answer the start request"), "{err}");
    for k in [1, 2] {
        let log = std::fs::read_to_string(sim.log(&format!("host-{k}"))).unwrap_or_default();
        assert!(
            !log.contains("agents started"),
            "host {k} started agents:\n{log}"
        );
    }
}

/// A world held before tick 0 sends no snapshot; its host's empty frames keep the other hosts
/// from taking it for gone (their agents would be stopped after `--world-timeout`).
#[test]
#[ignore = "needs root and network namespaces: .ci/run runs it where it can"]
fn a_world_held_before_tick_0_keeps_the_remote_agents() {
    let _one = tests::serial();
    let Some(sim) = sim_with(
        "a_world_held_before_tick_0_keeps_the_remote_agents",
        "held",
        &["--world-timeout", "1"],
    ) else {
        return;
    };
    let args = [
        EIGHT,
        &[
            "--duration",
            "0.5",
            "--mode",
            "tunable",
            "--hold-start",
            "3",
        ],
    ]
    .concat();
    let out = sim.dir.path().join("out");
    let (ok, err) = sim.run(&out, &args, Duration::from_secs(60));
    assert!(ok, "{err}\n{}", sim.logs());
    let s = tests::summary(&out);
    let m = &s["modes"]["tunable"];
    assert!(
        m["faults"]["events"].as_array().unwrap().is_empty(),
        "{:#}",
        m["faults"]
    );
    let one = reference(&[EIGHT, &["--duration", "0.5", "--mode", "tunable"]].concat());
    assert_eq!(hash(&s, "tunable"), hash(&one, "tunable"));
}

#[test]
#[ignore = "needs root and network namespaces: .ci/run runs it where it can"]
fn a_run_over_hosts_is_viewed_and_tuned_from_the_worlds_host() {
    let _one = tests::serial();
    let Some(sim) = sim("a_run_over_hosts_is_viewed_and_tuned", "view") else {
        return;
    };
    let args = [
        EIGHT,
        &[
            "--duration",
            "10",
            "--mode",
            "tunable",
            "--sync",
            "paced",
            "--rate",
            "500",
            "--view",
            "127.0.0.1:8765",
            "--view-rate",
            "20",
            "--full-log",
        ],
    ]
    .concat();
    let out = sim.dir.path().join("viewed");
    let ns = sim.ns[0].clone();
    let (run, seen) = std::thread::scope(|s| {
        let run = s.spawn(|| sim.run(&out, &args, Duration::from_secs(120)));
        // The client runs in the world host's network, where the view listens.
        let wait = std::process::Command::new("ip")
            .args(["netns", "exec", &ns, "bash", "-c"])
            .arg("for i in $(seq 300); do (exec 3<>/dev/tcp/127.0.0.1/8765) 2>/dev/null && exit 0; sleep 0.1; done; exit 1")
            .status()
            .unwrap();
        assert!(wait.success(), "the view never listened\n{}", sim.logs());
        let mut node = std::process::Command::new("ip");
        node.args(["netns", "exec", &ns, "node"]);
        let seen = tests::view::node_in(
            node,
            "foxglove-client.mjs",
            "ws://127.0.0.1:8765",
            &["--topics", "/tunable/scene", "--count", "3"],
        );
        // Then tuned from the same host: the agents on the other hosts get the change too.
        let mut node = std::process::Command::new("ip");
        node.args(["netns", "exec", &ns, "node"]);
        tests::view::node_in(
            node,
            "tune-client.mjs",
            "ws://127.0.0.1:8765",
            &["--mode", "tunable", "--set", "kappa_d=2,f_c=0.7"],
        );
        (run.join().unwrap(), seen)
    });
    let (ok, err) = run;
    assert!(ok, "{err}\n{}", sim.logs());
    let scenes = tests::view::scenes(&seen, "/tunable/scene");
    assert_eq!(scenes.len(), 3);
    tests::view::check_scenes(&out.join("tunable/run.log"), &scenes);
    // The change is listed, and the run over hosts is the one-host run of its recording: the
    // control law in process, tuned at the recorded tick, gives every agent's input on every
    // host, and the same trajectory.
    let s = tests::summary(&out);
    let tuning = s["modes"]["tunable"]["tuning"].as_array().unwrap();
    assert_eq!(tuning.len(), 1, "{tuning:?}");
    let sealed = sim.dir.path().join("sealed.log");
    let law = launch::inprocess::ReferenceLaw;
    let stats = world::runlog::seal(&out.join("tunable/run.log"), &sealed, &law, 100).unwrap();
    assert_eq!((stats.inputs_kept, stats.broadcasts_kept), (0, 0));
    let one = world::runlog::replay(&sealed, &law).unwrap();
    assert_eq!(hash(&s, "tunable"), one.summary.trajectory_hash);
}
