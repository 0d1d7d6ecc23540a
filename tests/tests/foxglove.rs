//! Foxglove, checked with clients we did not write: a live run served over the Foxglove
//! WebSocket protocol and read by Foxglove's own protocol client (`@foxglove/ws-protocol`, run
//! by node) with Foxglove's published schemas; an exported MCAP file read by the `mcap` package
//! from PyPI with Foxglove's published protobuf classes. Every robot position they show is
//! checked against run.log at the same tick, and viewing leaves the trajectory hash unchanged.

use serde_json::Value;
use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use tests::bounded::Bounded;
use tests::view::{check_scenes, foxglove_client, node, scene_of, scenes, serving, viewed_run};
use tests::{floats, launch, ok};

/// The topics of a list of channels.
fn topic_set(channels: &Value) -> BTreeSet<String> {
    let list = channels.as_array().expect("a list of channels");
    list.iter()
        .map(|c| c["topic"].as_str().unwrap().to_string())
        .collect()
}

/// Every topic of the three modes.
fn every_topic() -> BTreeSet<String> {
    launch::view::topics(&protocol::Mode::ALL)
        .into_iter()
        .collect()
}

/// Every topic docs/foxglove-layout.json names: the 3-D panel's topics and the plots' paths.
fn layout_topics() -> BTreeSet<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/foxglove-layout.json");
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut topics = BTreeSet::new();
    for (id, panel) in layout["configById"].as_object().unwrap() {
        if let Some(t) = panel["topics"].as_object() {
            topics.extend(t.keys().cloned());
        }
        for p in panel["paths"].as_array().into_iter().flatten() {
            let path = p["value"].as_str().unwrap();
            topics.insert(path.split('.').next().unwrap().to_string());
        }
        assert!(
            layout["layout"].to_string().contains(id),
            "panel {id} is not laid out"
        );
    }
    topics
}

#[test]
fn a_live_run_is_served_to_foxglove_as_its_run_log_records_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("viewed");
    let id = tests::run_id("view");
    let args = [
        "-n",
        "8",
        "--duration",
        "60",
        "--set",
        "obstacle_offset=16",
        "--sync",
        "paced",
        "--rate",
        "1000",
        "--view-rate",
        "20",
    ];
    let (child, url) = viewed_run(&out, Some(&id), &args);
    // A first viewer takes a few frames and disconnects mid-run; a second connects later. The
    // run lasts 12 s of wall time, room for both on a loaded machine.
    let first = foxglove_client(&url, &["/tunable/scene", "/guarded/energy"], 3);
    let list = ok(launch(&[
        "topics",
        "list",
        "--run",
        &format!("{id}-tunable"),
    ]));
    assert!(
        list.contains("/world/view"),
        "a viewed run lists world/view:\n{list}"
    );
    let second = foxglove_client(&url, &["/tunable/scene"], 3);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "the viewed run failed");

    let advertised = topic_set(&first[0]["advertised"]);
    assert_eq!(advertised, every_topic(), "every mode's topics");
    let missing: Vec<String> = layout_topics().difference(&advertised).cloned().collect();
    assert!(
        missing.is_empty(),
        "the layout names topics nobody advertises: {missing:?}"
    );
    for c in first[0]["advertised"].as_array().unwrap() {
        let topic = c["topic"].as_str().unwrap();
        if topic.ends_with("/scene") {
            assert_eq!(c["schemaName"], "foxglove.SceneUpdate");
        }
        if topic.ends_with("/tf") {
            assert_eq!(c["schemaName"], "foxglove.FrameTransforms");
        }
    }

    let scenes = [
        scenes(&first, "/tunable/scene"),
        scenes(&second, "/tunable/scene"),
    ]
    .concat();
    assert_eq!(scenes.len(), 6);
    assert!(
        scenes[5].0 > scenes[0].0,
        "the later viewer saw a later part of the run"
    );
    check_scenes(&out.join("tunable/run.log"), &scenes);
    let energy: Vec<&Value> = first
        .iter()
        .filter(|m| m["topic"] == "/guarded/energy")
        .collect();
    assert_eq!(energy.len(), 3);
    for e in energy {
        let m = &e["message"];
        let margin = m["h0"].as_f64().unwrap() + m["supplied"].as_f64().unwrap()
            - m["h_s"].as_f64().unwrap();
        assert_eq!(m["passivity_margin"].as_f64().unwrap(), margin);
    }

    // Viewing only reads: the same trajectories as an unviewed run of the same scenario.
    let viewed = tests::summary(&out);
    let reference = tests::in_process(&dir.path().join("reference"), &args[..6]);
    for mode in ["nominal", "tunable", "guarded"] {
        assert_eq!(
            viewed["modes"][mode]["trajectory_hash"], reference["modes"][mode]["trajectory_hash"],
            "{mode}"
        );
    }
    tests::assert_clean(&id, &["nominal", "tunable", "guarded"]);
}

#[test]
fn a_real_time_run_is_viewed_with_its_timing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("viewed");
    let id = tests::run_id("view-rt");
    let args = [
        "-n",
        "8",
        "--duration",
        "10",
        "--set",
        "obstacle_offset=16",
        "--mode",
        "tunable",
        "--sync",
        "realtime",
        "--rate",
        "400",
        "--view-rate",
        "20",
    ];
    let (child, url) = viewed_run(&out, Some(&id), &args);
    let got = foxglove_client(&url, &["/tunable/scene", "/tunable/timing"], 3);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "the viewed run failed");
    check_scenes(
        &out.join("tunable/run.log"),
        &scenes(&got, "/tunable/scene"),
    );
    let timing: Vec<&Value> = got
        .iter()
        .filter(|m| m["topic"] == "/tunable/timing")
        .map(|m| &m["message"])
        .collect();
    assert_eq!(timing.len(), 3);
    for w in timing.windows(2) {
        assert!(w[1]["tick"].as_u64() > w[0]["tick"].as_u64(), "{w:?}");
    }
    let p99 = timing[2]["latency_p99_us"]
        .as_f64()
        .expect("a latency once inputs came");
    assert!(p99 > 0.0 && p99 < 1e6, "input latency p99 {p99} µs");
    tests::assert_clean(&id, &["tunable"]);
}

#[test]
fn an_in_process_run_is_served_to_foxglove_too() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("viewed");
    let (child, url) = viewed_run(
        &out,
        None,
        &[
            "--transport",
            "in-process",
            "--mode",
            "nominal",
            "-n",
            "125",
        ],
    );
    let got = foxglove_client(&url, &["/nominal/scene"], 2);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "the viewed run failed");
    let scenes = scenes(&got, "/nominal/scene");
    assert_eq!(scenes.len(), 2);
    check_scenes(&out.join("nominal/run.log"), &scenes);
}

#[test]
fn an_exported_mcap_reads_back_with_foxglove_published_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tests::short_run(&run, &[]);
    let file = dir.path().join("run.mcap");
    // Twice: an existing file is replaced.
    for _ in 0..2 {
        ok(launch(&[
            "export",
            run.to_str().unwrap(),
            "--mcap",
            file.to_str().unwrap(),
            "--every",
            "50",
        ]));
    }
    let python = tests::clients::python(
        "foxglove-mcap",
        &["mcap==1.6.0", "foxglove-schemas-protobuf==0.4.0"],
    );
    let reader = Path::new(env!("CARGO_MANIFEST_DIR")).join("py/read_mcap.py");
    let o = Command::new(python)
        .arg(reader)
        .arg(&file)
        .arg("/guarded/scene")
        .bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(topic_set(&read["channels"]), every_topic());
    for c in read["channels"].as_array().unwrap() {
        assert_eq!(c["message_encoding"], "protobuf");
        assert_eq!(c["schema_encoding"], "protobuf");
        let topic = c["topic"].as_str().unwrap();
        if topic.ends_with("/scene") {
            assert_eq!(c["schema"], "foxglove.SceneUpdate");
        }
    }
    // 2,000 ticks, one message every 50 and at the last tick: 41 per channel.
    for (topic, n) in read["counts"].as_object().unwrap() {
        assert_eq!(n.as_u64(), Some(41), "{topic}");
    }
    let scenes: Vec<(f64, Vec<Vec<f64>>)> = read["scenes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let robots = s["entities"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == "robots")
                .unwrap();
            assert_eq!(robots["frame_id"], "guarded");
            let t = robots["t"].as_f64().unwrap();
            assert_eq!(s["log_time"].as_u64().unwrap(), (t * 1e9).round() as u64);
            let spheres = robots["spheres"]
                .as_array()
                .unwrap()
                .iter()
                .map(floats)
                .collect();
            (t, spheres)
        })
        .collect();
    assert_eq!(scenes.len(), 41);
    check_scenes(&run.join("guarded/run.log"), &scenes);
}

#[test]
fn a_recording_is_served_with_playback_control() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tests::short_run(&run, &["--mode", "tunable"]);
    let mut c = Command::new(tests::bin("launch"));
    c.arg("replay")
        .arg(&run)
        .args(["--view", "127.0.0.1:0", "--view-rate", "50", "--every", "5"]);
    let (child, url) = serving(c);
    let got = node(
        "playback-client.mjs",
        &url,
        &[
            "--topic",
            "/tunable/scene",
            "--seek",
            "5",
            "--speed",
            "4",
            "--count",
            "3",
        ],
    );
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "the replay's server did not stop cleanly on Ctrl-C"
    );

    let info = &got[0]["serverInfo"];
    assert!(
        info["capabilities"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c == "playbackControl"),
        "{info}"
    );
    let seek = got
        .iter()
        .find(|m| m["playbackState"]["requestId"] == "seek")
        .expect("the server answered the seek");
    let state = &seek["playbackState"];
    assert_eq!(state["status"], 1, "paused");
    assert_eq!(state["didSeek"], true);
    assert_eq!(state["currentTime"].as_u64(), Some(5_000_000_000));
    let scenes: Vec<(f64, Vec<Vec<f64>>, &str)> = got
        .iter()
        .filter(|m| m["topic"] == "/tunable/scene")
        .map(|m| {
            let (t, s) = scene_of(&m["message"]);
            (t, s, m["after"].as_str().unwrap())
        })
        .collect();
    assert_eq!(scenes.len(), 4);
    let (t_seek, _, after) = &scenes[0];
    assert_eq!(*after, "seek");
    assert!(
        *t_seek <= 5.0 && *t_seek > 5.0 - 5.0 * 0.005 - 1e-9,
        "the frame shown at 5 s is of t = {t_seek}"
    );
    for w in scenes.windows(2) {
        assert!(
            w[1].0 > w[0].0,
            "played forward: {} then {}",
            w[0].0,
            w[1].0
        );
    }
    let checked: Vec<(f64, Vec<Vec<f64>>)> = scenes.into_iter().map(|(t, s, _)| (t, s)).collect();
    check_scenes(&run.join("tunable/run.log"), &checked);
}

#[test]
fn a_client_sending_what_the_server_cannot_read_gets_a_few_lines_of_the_log_and_a_count() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("flooded");
    let run = [
        "--mode",
        "nominal",
        "-n",
        "4",
        "--sync",
        "paced",
        "--duration",
        "3",
    ];
    let (child, url) = viewed_run(&out, None, &run);
    let sent = 2000;
    let got = node("flood-client.mjs", &url, &["--count", &sent.to_string()]);
    assert_eq!(got, [serde_json::json!({ "sent": sent })]);
    let (o, log) = child.wait_logged();
    assert!(o.status.success(), "the flooded run failed: {log}");

    // Foxglove's server logs an error for each message; the log shows a burst of them and
    // counts the rest.
    let shown = log
        .lines()
        .filter(|l| l.contains("Invalid message"))
        .count();
    assert_eq!(shown, launch::log_bound::BURST as usize, "{log}");
    let held: u64 = (log.lines())
        .filter(|l| l.contains("messages of foxglove::websocket::connected_client"))
        .map(|l| {
            let words = l.split("launch::log_bound: ").nth(1).unwrap();
            words.split(' ').next().unwrap().parse::<u64>().unwrap()
        })
        .sum();
    assert_eq!(shown as u64 + held, sent as u64, "{log}");
    assert!(log.lines().count() < 20, "{log}");
}
