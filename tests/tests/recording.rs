//! Recording and replaying a run, re-publishing a replay, exporting it for Foxglove, and its
//! figures: each against real runs of the `launch` program.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use tests::{floats, launch, ok};

/// `launch replay` of `dir` fails in one line that names its tunable recording once and says
/// each of `needles`.
fn replay_fails_naming(dir: &Path, needles: &[&str]) {
    let o = launch(&["replay", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    let log = dir.join("tunable/run.log").display().to_string();
    assert_eq!(err.matches(&log).count(), 1, "{err}");
    let parts: Vec<&str> = err.trim().split(": ").collect();
    assert!(
        parts.windows(2).all(|w| w[0] != w[1]),
        "a cause twice: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "'{n}' missing from: {err}");
    }
}

#[test]
fn replay_reproduces_the_summary_and_bad_recordings_name_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let original = tests::short_run(&run, &[]);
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
    std::fs::remove_file(&target).unwrap();
    std::fs::create_dir(&target).unwrap();
    check(&["Is a directory"]);
    std::fs::remove_dir(&target).unwrap();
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
    assert_eq!(err.matches("broken").count(), 1, "{err}");
}

/// A sealed recording names the first tick whose hash, or whose key state, is not the
/// trajectory the replay re-derives.
#[test]
fn a_sealed_recording_names_the_tick_it_stops_matching() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tests::short_run(&run, &[]);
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
fn report_writes_all_five_figures() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tests::short_run(&run, &[]);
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

    // Files the run did not write are refused in one line naming the file, never a panic.
    let refused = |file: &str, needle: &str| {
        let o = launch(&["report", run.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.lines().count() == 1, "{err}");
        assert!(err.contains(file) && err.contains(needle), "{err}");
    };
    let trajectory = run.join("tunable/trajectory.csv");
    let columns = "tick,t,robot,x,y,z,vx,vy,vz,alpha,in_contact";
    let kept = std::fs::read(&trajectory).unwrap();
    std::fs::write(&trajectory, "tick,t\n1,2\n").unwrap();
    refused("trajectory.csv", "not a run's");
    std::fs::write(&trajectory, format!("{columns}\n1,2\n")).unwrap();
    refused("trajectory.csv", "2 fields");
    std::fs::write(&trajectory, format!("{columns}\n1,2,3,4,5,6,7,8,9,x,1\n")).unwrap();
    refused("trajectory.csv", "line 2");
    std::fs::write(&trajectory, format!("{columns}\n")).unwrap();
    refused("trajectory.csv", "no rows");
    std::fs::write(&trajectory, format!("{columns}\n0,0,0,inf,0,0,0,0,0,1,0\n")).unwrap();
    refused("trajectory.csv", "line 2, x: inf is not a finite number");
    std::fs::write(&trajectory, kept).unwrap();
    // Energies a figure's axis cannot span (plotters would look for its key points for ever).
    let energy = run.join("tunable/energy.csv");
    let kept = std::fs::read(&energy).unwrap();
    let columns = "tick,t,h_s,supplied,dissipated,injected";
    std::fs::write(
        &energy,
        format!("{columns}\n0,0,-1e308,0,0,0\n1,1,1e308,0,0,0\n"),
    )
    .unwrap();
    refused("4-energy", "its energy axis would run from -1e308 to 1e308");
    std::fs::write(&energy, kept).unwrap();
    let summary = run.join("summary.json");
    let mut s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    s["modes"] = serde_json::json!({});
    std::fs::write(&summary, s.to_string()).unwrap();
    refused("summary.json", "no mode's results");
}

#[test]
fn a_replay_can_be_republished_and_echoed() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    tests::short_run(&run_dir, &[]);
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

/// `--full-log` keeps every tick in run.log, in process too, and that recording replays.
#[test]
fn a_full_log_is_kept_in_full_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(launch(&[
        "run",
        "--transport",
        "in-process",
        "-n",
        "8",
        "--duration",
        "2",
        "--mode",
        "tunable",
        "--full-log",
        "--out",
        run.to_str().unwrap(),
    ]));
    let log = run.join("tunable/run.log");
    let reader = world::runlog::RunLogReader::open(&log).unwrap();
    assert_eq!(reader.format(), world::runlog::Format::Full);
    ok(launch(&["replay", run.to_str().unwrap()]));
}

/// `launch export --csv` writes a multi-process run's CSVs again from its sealed recordings:
/// at the run's own `--record-every`, byte for byte the files the run wrote; at every tick, a
/// row per robot and tick. The run's own directory is refused as the target.
#[test]
fn export_csv_rewrites_the_runs_own_csvs_from_its_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let id = tests::run_id("export-csv");
    let args = [
        &["run", "-q"][..],
        &tests::SHORT,
        &["--mode", "tunable,guarded", "--record-every", "7"],
        &["--run-id", &id, "--out", run.to_str().unwrap()],
    ]
    .concat();
    ok(launch(&args));
    tests::assert_clean(&id, &["tunable", "guarded"]);

    let csv = dir.path().join("csv");
    let every = |k: &str, out: &Path| {
        ok(launch(&[
            "export",
            run.to_str().unwrap(),
            "--csv",
            out.to_str().unwrap(),
            "--every",
            k,
        ]))
    };
    let printed = every("7", &csv);
    assert!(
        printed.contains("guarded/{trajectory,contacts,energy}.csv"),
        "{printed}"
    );
    for mode in ["tunable", "guarded"] {
        for file in ["trajectory.csv", "contacts.csv", "energy.csv"] {
            let theirs = std::fs::read(run.join(mode).join(file)).unwrap();
            let ours = std::fs::read(csv.join(mode).join(file)).unwrap();
            assert!(theirs.len() > 100, "{mode}/{file} is all but empty");
            assert!(theirs == ours, "{mode}/{file} differs from the run's");
        }
    }

    let fine = dir.path().join("fine");
    every("1", &fine);
    let rows = std::fs::read_to_string(fine.join("tunable/trajectory.csv"))
        .unwrap()
        .lines()
        .count();
    // A header, and 8 robots at each of the 2,001 ticks 0..=2,000.
    assert_eq!(rows, 1 + 8 * 2001);

    let o = launch(&[
        "export",
        run.to_str().unwrap(),
        "--csv",
        run.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("the run's own directory"),
        "{err}"
    );
}
