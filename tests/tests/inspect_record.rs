//! Inspecting a live run (topics, nodes, pause and resume) and attaching from Python: each
//! against real runs of the `launch` program.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tests::bounded::Bounded;
use tests::{floats, launch, ok};

/// A paced run that stays live for a few seconds.
fn live_run(dir: &Path, id: &str, rate: &str, extra: &[&str]) -> std::process::Child {
    Command::new(tests::bin("launch"))
        .args([
            "run", "-n", "4", "--mode", "tunable", "--sync", "paced", "--rate", rate,
        ])
        .args([
            "--duration",
            "15",
            "--set",
            "obstacle_offset=16",
            "--run-id",
            id,
            "--out",
        ])
        .arg(dir)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn topics_and_nodes_of_a_live_run_show_what_was_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("inspect");
    let run = format!("{id}-tunable");
    let child = live_run(dir.path(), &id, "400", &[]);
    tests::wait_live(&run);

    let list = ok(launch(&["topics", "list", "--run", &run]));
    assert!(
        !list.contains("world/view"),
        "an unviewed run has no view:\n{list}"
    );
    for needle in [
        format!("{run}/world/state"),
        format!("{run}/swarm/alpha"),
        format!("{run}/agent/input"),
        "swarm::Uplink".to_string(),
        "publish-subscribe".to_string(),
        "event".to_string(),
    ] {
        assert!(list.contains(&needle), "{needle} missing from:\n{list}");
    }
    // Who publishes and who subscribes, the inspector's own subscribers left out: the world
    // publishes the snapshot and the relay to the 4 agents, and takes their inputs (one group).
    let rows: Value = serde_json::from_str(&ok(launch(&[
        "topics", "list", "--run", &run, "--format", "json",
    ])))
    .unwrap();
    let ports = |service: &str, pattern: &str| {
        let row = (rows.as_array().unwrap().iter())
            .find(|r| r["service"] == format!("{run}/{service}") && r["pattern"] == pattern)
            .unwrap_or_else(|| panic!("{service} missing from {rows}"));
        (row["publishers"].as_u64(), row["subscribers"].as_u64())
    };
    assert_eq!(
        ports("world/state", "publish-subscribe"),
        (Some(1), Some(4))
    );
    assert_eq!(
        ports("swarm/alpha", "publish-subscribe"),
        (Some(1), Some(4))
    );
    assert_eq!(
        ports("agent/input", "publish-subscribe"),
        (Some(4), Some(1))
    );
    let nodes = ok(launch(&["nodes", "list", "--run", &run]));
    for n in ["world", "agent-0", "agent-3"] {
        assert!(
            nodes.lines().any(|l| l.contains(n) && l.contains("alive")),
            "{n}:\n{nodes}"
        );
    }
    let state: Value = serde_json::from_str(&ok(launch(&[
        "topics",
        "echo",
        "world/state",
        "--run",
        &run,
        "--robot",
        "2",
        "--once",
        "--format",
        "json",
    ])))
    .unwrap();
    let input: Value = serde_json::from_str(&ok(launch(&[
        "topics",
        "echo",
        &format!("{run}/agent/input"),
        "--robot",
        "1",
        "--once",
        "--format",
        "json",
    ])))
    .unwrap();
    let hz = ok(launch(&[
        "topics",
        "hz",
        "world/state",
        "--run",
        &run,
        "--duration",
        "1.5",
    ]));
    let rate: f64 = hz
        .lines()
        .filter_map(|l| l.strip_prefix("average rate: "))
        .next_back()
        .and_then(|l| l.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {hz}"));
    assert!(
        (300.0..=440.0).contains(&rate),
        "paced at 400 Hz, measured {rate}"
    );

    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Inspectors never change the result: the same trajectory as the in-process run.
    let reference = dir.path().join("reference");
    ok(launch(&[
        "run",
        "--transport",
        "in-process",
        "-n",
        "4",
        "--mode",
        "tunable",
        "--duration",
        "15",
        "--set",
        "obstacle_offset=16",
        "-q",
        "--out",
        reference.to_str().unwrap(),
    ]));
    let hash = |d: &Path| -> Value {
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap())
                .unwrap();
        s["modes"]["tunable"]["trajectory_hash"].clone()
    };
    assert_eq!(
        hash(dir.path()),
        hash(&reference),
        "an inspected run diverged"
    );
    let log = dir.path().join("tunable/run.log");
    let tick = state["header"]["tick"].as_u64().unwrap();
    let robot = &state["robots"][0];
    assert_eq!(robot["robot"], 2);
    let rec = tests::recorded_frame(&log, tick);
    assert_eq!(floats(&robot["state"]["x"]), rec.states[2].x.to_vec());
    assert_eq!(floats(&robot["state"]["v"]), rec.states[2].v.to_vec());
    let tick = input["uplink"]["input"]["tick"].as_u64().unwrap();
    assert_eq!(input["uplink"]["robot"], 1);
    let rec = tests::recorded_frame(&log, tick);
    assert_eq!(
        floats(&input["uplink"]["input"]["u"]),
        rec.inputs[1].u.to_vec()
    );
    assert_eq!(
        input["uplink"]["input"]["s_norm"].as_f64().unwrap(),
        rec.inputs[1].s_norm
    );
}

#[test]
fn a_paused_run_waits_for_resume() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("pause");
    let run = format!("{id}-tunable");
    let mut child = live_run(dir.path(), &id, "2000", &["--pause-at-start"]);
    tests::wait_live(&run);
    std::thread::sleep(Duration::from_millis(500));
    assert!(child.try_wait().unwrap().is_none());
    // Paused before tick 0: no snapshot is published until the run is resumed.
    let list = ok(launch(&[
        "topics", "list", "--run", &run, "--format", "json",
    ]));
    let rows: Value = serde_json::from_str(&list).unwrap();
    let state = rows
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["pattern"] == "publish-subscribe")
        .unwrap();
    assert_eq!(state["rate_hz"], 0.0, "{state}");
    let resumed = Instant::now();
    ok(launch(&["resume", "--run", &id]));
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // 3000 ticks at 2000 Hz after the resume.
    assert!(
        resumed.elapsed() >= Duration::from_secs_f64(1.4),
        "{:?}",
        resumed.elapsed()
    );
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["modes"]["tunable"]["ticks"], 3000);
}

/// `launch resume` fails, naming the run, when the world does not take the start: here a world
/// still holding before tick 0 (`--hold-start`).
#[test]
fn a_resume_nobody_takes_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("untaken");
    let run = format!("{id}-tunable");
    let child = live_run(dir.path(), &id, "2000", &["--hold-start", "4"]);
    tests::wait_live(&run);
    let o = launch(&["resume", "--run", &id, "--timeout", "0.5"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("run {run} did not start within 0.5 s")),
        "{err}"
    );
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn the_python_example_attaches_to_a_live_run() {
    let python = tests::clients::python("iceoryx2-0.10.0", &["iceoryx2==0.10.0"]);
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("python");
    let run = format!("{id}-tunable");
    let child = live_run(dir.path(), &id, "1000", &[]);
    tests::wait_live(&run);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/attach.py");
    let text = Command::new(&python)
        .arg(&script)
        .arg(dir.path())
        .args(["--ticks", "3"])
        .bounded_output();
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    let text = String::from_utf8_lossy(&text.stdout).into_owned();
    assert!(text.contains("robot   3 x = ("), "{text}");
    let json = Command::new(&python)
        .arg(&script)
        .arg(dir.path())
        .args(["--ticks", "1000000", "--json"])
        .bounded_output();
    assert!(
        json.status.success(),
        "{}",
        String::from_utf8_lossy(&json.stderr)
    );
    let out = String::from_utf8_lossy(&json.stdout).into_owned();
    assert!(
        out.contains("alpha: robot"),
        "no α broadcast seen:\n{}",
        &out[..out.len().min(2000)]
    );
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let snap: Value = out
        .lines()
        .find(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .expect("a snapshot");
    let rec = tests::recorded_frame(
        &dir.path().join("tunable/run.log"),
        snap["tick"].as_u64().unwrap(),
    );
    for (i, x) in snap["x"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            floats(x),
            rec.states[i].x.to_vec(),
            "robot {i} as Python saw it"
        );
    }
}

/// An inspector whose reader has left (`| head`, `| grep -q`): it stops at its next line and
/// exits 0 without a word, where it panicked on the closed pipe and exited 101.
#[test]
fn an_inspector_whose_reader_left_exits_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("readerleft");
    let run = format!("{id}-tunable");
    let child = live_run(dir.path(), &id, "400", &[]);
    tests::wait_live(&run);
    for args in [
        &["nodes", "list", "--run", &run][..],
        &["topics", "list", "--run", &run],
        &["topics", "echo", "world/state", "--run", &run],
        &["topics", "hz", "world/state", "--run", &run],
    ] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let mut c = Command::new(tests::bin("launch"));
        c.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::from(writer))
            .stderr(Stdio::piped());
        let child = c.spawn().expect("launch runs");
        let o = tests::bounded::wait_within(child, &format!("{c:?}"), tests::bounded::LIMIT);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{args:?}: {:?}: {err}", o.status);
        assert!(err.is_empty(), "{args:?}: {err}");
    }
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    tests::assert_clean(&id, &["tunable"]);
}
