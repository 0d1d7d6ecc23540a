//! Real time: deadline misses are held, counted, survived and replayed; paper-64 misses none at a rate
//! the machine holds.

use super::*;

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
    // The sealed recording keeps the held and braked inputs the control law does not give, and
    // replays to the same trajectory.
    let log = dir.path().join("tunable/run.log");
    let (frames, replayed) = tests::recorded_frames(&log);
    let replayed = replayed.expect("the recording replays");
    assert_eq!(frames.len() as u64, m["ticks"].as_u64().unwrap());
    assert_eq!(
        replayed.summary.trajectory_hash,
        m["trajectory_hash"].as_str().unwrap()
    );
    let reader = world::runlog::RunLogReader::open(&log).unwrap();
    assert!(matches!(
        reader.format(),
        world::runlog::Format::Sealed { .. }
    ));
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
