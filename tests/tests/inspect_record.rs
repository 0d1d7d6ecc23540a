//! Inspecting a live run, recording and replaying it, exporting it for Foxglove, its figures, and
//! attaching from Python: each against real runs of the `launch` program.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn launch(args: &[&str]) -> Output {
    Command::new(tests::bin("launch"))
        .args(args)
        .output()
        .expect("launch runs")
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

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

/// `launch replay DIR` fails, without a panic, with a message holding every needle.
fn replay_fails_naming(dir: &Path, needles: &[&str]) {
    let o = launch(&["replay", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "'{n}' missing from: {err}");
    }
}

fn short_run(dir: &Path) -> Value {
    ok(launch(&[
        "run",
        "--transport",
        "in-process",
        "-n",
        "8",
        "--duration",
        "10",
        "--set",
        "obstacle_offset=16",
        "--out",
        dir.to_str().unwrap(),
    ]));
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn replay_reproduces_the_summary_and_bad_recordings_name_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let original = short_run(&run);
    let out = ok(launch(&["replay", run.to_str().unwrap()]));
    assert!(out.contains("trajectory hash"));
    let replayed: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("replay/summary.json")).unwrap())
            .unwrap();
    assert_eq!(replayed["transport"], "replay");
    for mode in ["nominal", "tunable"] {
        assert_eq!(
            tests::physics(&replayed["modes"][mode]),
            tests::physics(&original["modes"][mode]),
            "{mode}"
        );
    }
    assert_eq!(replayed["comparison"], original["comparison"]);

    let log = run.join("tunable/run.log");
    let bytes = std::fs::read(&log).unwrap();
    let broken = dir.path().join("broken");
    std::fs::create_dir_all(broken.join("tunable")).unwrap();
    let target = broken.join("tunable/run.log");
    let check = |needles: &[&str]| replay_fails_naming(&broken, needles);
    std::fs::write(&target, &bytes[..bytes.len() / 2]).unwrap();
    check(&["truncated", "frame"]);
    let mut flipped = bytes.clone();
    let at = bytes.len() / 3;
    flipped[at] ^= 0x5a;
    std::fs::write(&target, &flipped).unwrap();
    check(&["corrupted", "frame"]);
    std::fs::write(&target, b"not a recording").unwrap();
    check(&["not a run.log"]);
    let mut older = bytes.clone();
    older[7] = b'1';
    std::fs::write(&target, &older).unwrap();
    check(&["format version 1", "reads 3"]);

    // A well-formed full recording whose broadcast names a robot the run does not have.
    let header = world::runlog::RunLogReader::open(&log).unwrap().header;
    assert!(matches!(
        world::runlog::RunLogReader::open(&log).unwrap().format(),
        world::runlog::Format::Sealed { .. }
    ));
    let full = world::runlog::Header {
        format_version: world::runlog::FORMAT_VERSION,
        ..header.clone()
    };
    let mut writer = world::runlog::RunLogWriter::create(&target, full).unwrap();
    for mut f in tests::recorded_frames(&log).0 {
        if f.tick == 3 {
            f.broadcasts.push(protocol::ScaleBroadcast {
                effective_tick: 4,
                sender: 99,
                reserved: 0,
                alpha: 1.0,
                gamma: 1.0,
            });
        }
        let up: Vec<bool> = (0..f.states.len() as u32)
            .map(|i| !f.down.contains(&i))
            .collect();
        writer
            .tick(f.tick, &f.states, &f.inputs, &f.broadcasts, &up)
            .unwrap();
    }
    writer.finish().unwrap();
    check(&["tick 3", "sender 99", "8 robots"]);

    let o = launch(&[
        "export",
        broken.to_str().unwrap(),
        "--mcap",
        dir.path().join("broken.mcap").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("tick 3") && err.contains("sender 99"), "{err}");
}

/// A sealed recording names the first tick whose hash, or whose key state, is not the
/// trajectory the replay re-derives.
#[test]
fn a_sealed_recording_names_the_tick_it_stops_matching() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    short_run(&run);
    let log = run.join("tunable/run.log");
    let header = world::runlog::RunLogReader::open(&log).unwrap().header;
    let broken = dir.path().join("broken");
    std::fs::create_dir_all(broken.join("tunable")).unwrap();
    let target = broken.join("tunable/run.log");
    let check = |needles: &[&str]| replay_fails_naming(&broken, needles);

    let frames = tests::recorded_frames(&log).0;
    let hashes: Vec<u64> = {
        let mut h = Vec::new();
        let law = launch::inprocess::ReferenceLaw;
        world::runlog::replay_observed(&log, &law, |w, _| {
            h.push(w.running_hash());
            Ok(())
        })
        .unwrap();
        h
    };
    let sealed = |hash_at: u64, state_at: u64| {
        let mut w =
            world::runlog::SealedRunLogWriter::create(&target, header.clone(), 1000).unwrap();
        for (f, &h) in frames.iter().zip(&hashes) {
            let mut states = f.states.clone();
            if f.tick == state_at {
                states[2].x[0] += 1e-9;
            }
            let up = vec![true; states.len()];
            let hash = if f.tick == hash_at { h ^ 1 } else { h };
            w.tick(f.tick, hash, &states, &up).unwrap();
        }
        w.finish().unwrap();
    };
    sealed(u64::MAX, u64::MAX);
    ok(launch(&["replay", broken.to_str().unwrap()]));
    sealed(700, u64::MAX);
    check(&["tick 700", "hash differs"]);
    sealed(u64::MAX, 1000);
    check(&["tick 1000", "robot 2's recorded state differs"]);
}

#[test]
fn export_writes_an_mcap_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    short_run(&run);
    let file = dir.path().join("run.mcap");
    ok(launch(&[
        "export",
        run.to_str().unwrap(),
        "--mcap",
        file.to_str().unwrap(),
        "--every",
        "50",
    ]));
    let bytes = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let mut topics: Vec<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    topics.sort();
    let expected: Vec<String> = ["alpha", "barycenter", "cost", "energy", "scene"]
        .iter()
        .flat_map(|t| ["nominal", "tunable", "guarded"].map(|m| format!("/{m}/{t}")))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert_eq!(topics, expected);
    let schemas: std::collections::BTreeSet<String> =
        summary.schemas.values().map(|s| s.name.clone()).collect();
    assert!(schemas.contains("foxglove.SceneUpdate"), "{schemas:?}");
    for c in summary.channels.values() {
        assert_eq!(c.message_encoding, "json");
        let s = c.schema.as_ref().unwrap();
        assert_eq!(s.encoding, "jsonschema");
    }
    // 2000 ticks, one message every 50 and at the last tick: 41 per channel, 5 channels a mode.
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 41 * 15);
    for n in stats.channel_message_counts.values() {
        assert_eq!(*n, 41);
    }
    let scene = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .find(|m| m.channel.topic == "/tunable/scene")
        .unwrap();
    let v: Value = serde_json::from_slice(&scene.data).unwrap();
    assert_eq!(
        v["entities"][0]["spheres"].as_array().unwrap().len(),
        8,
        "one sphere per robot"
    );
}

#[test]
fn report_writes_all_five_figures() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    short_run(&run);
    let figures = run.join("figures");
    for stem in [
        "1-cost",
        "2-barycenter-deviation",
        "3-alpha",
        "4-energy",
        "5-top-view",
    ] {
        for ext in ["png", "svg"] {
            let f = figures.join(format!("{stem}.{ext}"));
            let len = std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
            assert!(len > 10_000, "{} has {len} bytes", f.display());
        }
    }
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(
        md.contains("figures/1-cost.png") && md.contains("| `alpha_0` | 30.0 |"),
        "{md}"
    );
    std::fs::remove_dir_all(&figures).unwrap();
    let out = ok(launch(&["report", run.to_str().unwrap()]));
    assert_eq!(out.lines().filter(|l| l.starts_with("figure")).count(), 5);
    assert!(figures.join("5-top-view.png").exists());
}

#[test]
fn the_python_example_attaches_to_a_live_run() {
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("pyvenv-iceoryx2-0.10.0");
    let python = venv.join("bin/python");
    if !python.exists() {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status();
        // Never a pass that did not run: without Python the test fails and says why.
        assert!(
            made.is_ok_and(|s| s.success()),
            "cannot run here: python3 -m venv is not available"
        );
    }
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "iceoryx2==0.10.0",
        ])
        .output()
        .unwrap();
    assert!(
        pip.status.success(),
        "cannot run here: PyPI could not be reached to install iceoryx2==0.10.0: {}",
        String::from_utf8_lossy(&pip.stderr)
            .lines()
            .last()
            .unwrap_or_default()
    );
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
        .output()
        .unwrap();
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
        .output()
        .unwrap();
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

#[test]
fn a_replay_can_be_republished_and_echoed() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    short_run(&run_dir);
    let id = tests::run_id("republish");
    let mut child = Command::new(tests::bin("launch"))
        .args([
            "replay",
            run_dir.to_str().unwrap(),
            "--publish",
            "--rate",
            "500",
            "--run-id",
            &id,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = format!("{id}-tunable");
    tests::wait_live(&run);
    let msg: Value = serde_json::from_str(&ok(launch(&[
        "topics",
        "echo",
        "world/state",
        "--run",
        &run,
        "--robot",
        "5",
        "--once",
        "--format",
        "json",
    ])))
    .unwrap();
    let rec = tests::recorded_frame(
        &run_dir.join("tunable/run.log"),
        msg["header"]["tick"].as_u64().unwrap(),
    );
    assert_eq!(
        floats(&msg["robots"][0]["state"]["x"]),
        rec.states[5].x.to_vec()
    );
    let status = child.wait().unwrap();
    assert!(status.success());
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut out).unwrap();
    assert!(out.contains("re-published 2000 ticks"), "{out}");
    let r = protocol::shm::RunId::new(&run).unwrap();
    assert!(r.leftovers().is_empty(), "{:?}", r.leftovers());
}
