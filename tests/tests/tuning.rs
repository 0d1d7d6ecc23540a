//! Live tuning through Foxglove's parameters, driven by Foxglove's own protocol client
//! (`@foxglove/ws-protocol`, run by node): a paced run of processes refuses a change its
//! scenario checks refuse, makes a valid one at a tick its world chooses, announces it to every
//! agent and records it; the summary lists it, `launch replay` reproduces the tuned trajectory,
//! and the control law run in process from the recording re-derives every agent's input. A
//! view served with `--view-read-only` offers no parameters and refuses a change.

use serde_json::Value;
use tests::ok;
use tests::view::{node, viewed_run};

/// The runs' scenario: 8 robots meeting the obstacle soon, in tunable mode.
const SCENE: [&str; 6] = [
    "-n",
    "8",
    "--set",
    "obstacle_offset=16",
    "--mode",
    "tunable",
];
/// A paced run of processes, which offers its parameters to a view.
const PACED: [&str; 4] = ["--sync", "paced", "--rate", "500"];

/// The client's lines that have `key`.
fn lines<'a>(got: &'a [Value], key: &str) -> Vec<&'a Value> {
    got.iter().filter(|l| l.get(key).is_some()).collect()
}

#[test]
fn a_change_from_foxglove_takes_effect_at_a_tick_the_world_announces_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tuned");
    let id = tests::run_id("tune");
    let run = [&SCENE[..], &PACED, &["--duration", "20", "--full-log"]].concat();
    let (child, url) = viewed_run(&out, Some(&id), &run);
    let got = node(
        "tune-client.mjs",
        &url,
        &[
            "--mode",
            "tunable",
            "--after-tick",
            "500",
            "--set",
            "kappa_d=2,f_c=0.7",
            "--refused",
            "alpha_0=1000000",
        ],
    );
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "the tuned run failed");

    // The refused change: an error status naming the field, and the value left as it was.
    let status = lines(&got, "status");
    assert!(
        status.iter().any(|s| s["status"]["message"]
            == "tuning refused: alpha_0 = 1000000 must lie in [alpha_min, alpha_max] = [0.0001, 100]"),
        "{status:?}"
    );
    assert_eq!(
        lines(&got, "refusedResponse")[0]["refusedResponse"][0]["value"],
        30.0
    );
    let initial = &lines(&got, "initial")[0]["initial"];
    let names: Vec<&str> = (initial.as_array().unwrap().iter())
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "kappa_d",
            "delta",
            "alpha_0",
            "alpha_min",
            "alpha_max",
            "f_c",
            "tank_max",
            "tank_fill"
        ]
    );

    // The change, at the tick the summary names: the tuning channel shows the old values
    // before it and the new ones from it on.
    let asked = lines(&got, "asked")[0]["asked"]["tick"].as_u64().unwrap();
    let s = tests::summary(&out);
    let tunable = &s["modes"]["tunable"];
    let changes = tunable["tuning"]
        .as_array()
        .expect("the summary lists the change");
    assert_eq!(changes.len(), 1, "{changes:?}");
    let tick = changes[0]["tick"].as_u64().unwrap();
    assert!(tick >= asked, "in effect at {tick}, asked at {asked}");
    let params: Vec<(&str, f64, f64)> = (changes[0]["changes"].as_array().unwrap().iter())
        .map(|c| {
            let (from, to) = (c["from"].as_f64().unwrap(), c["to"].as_f64().unwrap());
            (c["parameter"].as_str().unwrap(), from, to)
        })
        .collect();
    assert_eq!(params, [("kappa_d", 1.0, 2.0), ("f_c", 0.5, 0.7)]);
    for m in lines(&got, "tuning") {
        let m = &m["tuning"];
        let (at, kappa_d) = (m["tick"].as_u64().unwrap(), m["kappa_d"].as_f64().unwrap());
        assert_eq!(kappa_d, if at >= tick { 2.0 } else { 1.0 }, "tick {at}");
    }
    // Every client was told the values in effect (the client waits for this update).
    let told = lines(&got, "update");
    let value = |name: &str| {
        (told.last().expect("the clients were told")["update"]
            .as_array()
            .unwrap()
            .iter())
        .find(|p| p["name"] == name)
        .map(|p| p["value"].as_f64().unwrap())
    };
    assert_eq!(
        (value("kappa_d"), value("f_c")),
        (Some(2.0), Some(0.7)),
        "{told:?}"
    );

    // The recording has it: replay gives the tuned trajectory, and the control law in process
    // re-derives every agent process's input after the change (sealing keeps none of them).
    let full = out.join("tunable/run.log");
    let sealed = dir.path().join("sealed.log");
    let stats = world::runlog::seal(&full, &sealed, &launch::inprocess::ReferenceLaw, 100)
        .expect("the recording seals");
    assert_eq!((stats.inputs_kept, stats.broadcasts_kept), (0, 0));
    let hash = tunable["trajectory_hash"].as_str().unwrap();
    let replayed = world::runlog::replay(&sealed, &launch::inprocess::ReferenceLaw).unwrap();
    assert_eq!(replayed.summary.trajectory_hash, hash);
    assert_eq!(replayed.summary.tuning.len(), 1);
    ok(tests::launch(&["replay", out.to_str().unwrap()]));
    let again = tests::summary(&out.join("replay"));
    assert_eq!(again["modes"]["tunable"]["trajectory_hash"], hash);

    // And the change made a difference: the same run untuned ends elsewhere (in process, where
    // a run has no pacing to set).
    let untuned = tests::in_process(&dir.path().join("untuned"), &SCENE);
    assert_ne!(untuned["modes"]["tunable"]["trajectory_hash"], hash);
    tests::assert_clean(&id, &["tunable"]);
}

#[test]
fn a_read_only_view_offers_no_parameters_and_refuses_a_change() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("watched");
    let id = tests::run_id("readonly");
    let scene = [&SCENE[..], &["--duration", "4"]].concat();
    let run = [&scene[..], &PACED, &["--view-read-only"]].concat();
    let (child, url) = viewed_run(&out, Some(&id), &run);
    // Foxglove's client asks for a change although the server offers no parameters.
    let got = node("read-only-client.mjs", &url, &["--set", "kappa_d=2"]);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "the watched run failed");

    let capabilities = &lines(&got, "capabilities")[0]["capabilities"];
    assert!(
        !(capabilities.as_array().unwrap()).contains(&"parameters".into()),
        "{capabilities}"
    );
    let status = &lines(&got, "status")[0]["status"];
    assert_eq!(
        status["message"],
        "Server does not support parameters capability"
    );
    // The run went as the same run untuned in process goes.
    let tunable = &tests::summary(&out)["modes"]["tunable"];
    assert_eq!(tunable["tuning"].as_array().map(Vec::len), Some(0));
    let untuned = tests::in_process(&dir.path().join("untuned"), &scene);
    assert_eq!(
        untuned["modes"]["tunable"]["trajectory_hash"],
        tunable["trajectory_hash"]
    );
    tests::assert_clean(&id, &["tunable"]);
}
