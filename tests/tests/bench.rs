//! `launch bench` on a small N: it prints its table and writes bench.json with every field the
//! issue names. Figures, never timings: nothing here asserts a speed.

use serde_json::Value;
use std::process::Command;

#[test]
fn bench_prints_its_table_and_writes_bench_json() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(tests::bin("launch"))
        .args([
            "bench",
            "--robots",
            "4,8",
            "--ticks",
            "1000",
            "--round-trips",
            "200",
            "--realtime-ticks",
            "200",
        ])
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for needle in [
        "wake-up floor",
        "pipe",
        "iceoryx2 event",
        "ticks/s mp",
        "futex floor",
        "drift",
        "range",
        "PSS/agent",
        "real time: N = 64, 200 ticks at 200 ticks/s",
    ] {
        assert!(out.contains(needle), "{needle} missing from:\n{out}");
    }
    let b: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("bench.json")).unwrap())
            .unwrap();
    assert!(b["machine"]["cores"].as_u64().unwrap() >= 1);
    // The robots ran as the agent executable of this build (the PSS column counts them).
    assert_eq!(
        b["agent_exe"].as_str().unwrap(),
        tests::bin("agent").display().to_string(),
        "{b:#}"
    );
    for f in ["pipe_round_trip_us", "iceoryx2_event_round_trip_us"] {
        assert!(b["floor"][f].as_f64().unwrap() > 0.0, "{f}: {b:#}");
    }
    let rows = b["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, n) in rows.iter().zip([4, 8]) {
        assert_eq!(row["robots"], n);
        for f in [
            "ticks_per_s_multi_process",
            "ticks_per_s_in_process",
            "us_per_agent_tick",
            "floor_ratio",
            "fanout_floor_ticks_per_s",
            "futex_floor_ticks_per_s",
            "startup_s",
            "pss_per_agent_mib",
        ] {
            assert!(row[f].as_f64().unwrap() > 0.0, "N = {n}, {f}: {row:#}");
        }
        // The run in segments, each against the better of the floors measured on both sides
        // of it; the row's ratio is their median, its rate theirs.
        let segments = row["segments"].as_array().unwrap();
        assert!(!segments.is_empty(), "{row:#}");
        // Seen in segments (a run too short to be seen is one segment, the whole run).
        assert!(
            segments
                .iter()
                .all(|s| s["ticks"].as_u64() < row["ticks"].as_u64()),
            "{row:#}"
        );
        let mut ratios: Vec<f64> = Vec::new();
        let (mut ticks, mut seconds) = (0.0, 0.0);
        for s in segments {
            let rate = s["ticks_per_s"].as_f64().unwrap();
            let better = s["fanout_floor_ticks_per_s"]
                .as_f64()
                .unwrap()
                .max(s["futex_floor_ticks_per_s"].as_f64().unwrap());
            let ratio = s["floor_ratio"].as_f64().unwrap();
            assert!(
                rate > 0.0 && (ratio - rate / better).abs() < 1e-9,
                "{row:#}"
            );
            ratios.push(ratio);
            ticks += s["ticks"].as_f64().unwrap();
            seconds += s["ticks"].as_f64().unwrap() / rate;
        }
        ratios.sort_by(f64::total_cmp);
        let k = ratios.len();
        let median = (ratios[(k - 1) / 2] + ratios[k / 2]) / 2.0;
        assert!(
            (row["floor_ratio"].as_f64().unwrap() - median).abs() < 1e-9,
            "{row:#}"
        );
        let rate = row["ticks_per_s_multi_process"].as_f64().unwrap();
        assert!((rate - ticks / seconds).abs() < 1e-6 * rate, "{row:#}");
        // Holding the world between segments loses no wake-up.
        assert_eq!(row["found_by_timeout"], 0, "{row:#}");
        let around = &row["floors_before_after"];
        for key in ["fanout", "futex"] {
            let [before, after] = [0, 1].map(|i| around[key][i].as_f64().unwrap());
            assert!(before > 0.0 && after > 0.0, "{row:#}");
        }
    }
    let rt = &b["realtime"];
    assert_eq!(rt["robots"], 64, "{rt:#}");
    assert_eq!(rt["ticks"], 200);
    assert_eq!(rt["rate_hz"], 200.0);
    for f in ["ticks_per_s", "input_latency_p99_us", "period_us"] {
        assert!(rt[f].as_f64().unwrap() > 0.0, "{f}: {rt:#}");
    }
    for f in ["world_overruns", "deadline_misses"] {
        assert!(rt[f].as_u64().is_some(), "{f}: {rt:#}");
    }
}
