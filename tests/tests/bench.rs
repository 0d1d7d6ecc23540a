//! `launch bench` on a small N: it prints its table and writes bench.json with every field the
//! issue names. Figures, never timings: nothing here asserts a speed.

use serde_json::Value;
use std::process::Command;
use std::time::{Duration, Instant};
use tests::bounded::Bounded;

#[test]
fn bench_prints_its_table_and_writes_bench_json() {
    let dir = tempfile::tempdir().unwrap();
    let stat_before = proc_stat();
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
        .bounded_output();
    let stat_after = proc_stat();
    let children_cpu = children_cpu_s();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for needle in [
        "idle",
        "steal",
        "wake-up floor",
        "pipe",
        "iceoryx2 event",
        "ticks/s mp",
        "futex floor",
        "transport",
        "/transport",
        "drift",
        "world cpu",
        "agent cpu",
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
    // The robots and the world ran as the executables of this build (the PSS column counts
    // the robots): the `robot` profile's when it was built, else the ones beside `launch`.
    for (program, role) in [
        (tests::agent_program(), "agent"),
        (tests::world_program(), "world"),
    ] {
        assert_eq!(
            b[format!("{role}_exe")].as_str().unwrap(),
            program.exe().display().to_string(),
            "{b:#}"
        );
        assert_eq!(
            b[format!("{role}_robot_build")],
            program.is_robot_build(),
            "{b:#}"
        );
    }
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
        // The machine's CPU time over the segments: shares of it, and no more of it than the
        // kernel counted over the whole bench (read here, from /proc/stat, around it).
        let cpu = &row["cpu"];
        let (idle, steal) = (
            cpu["idle"].as_f64().unwrap(),
            cpu["steal"].as_f64().unwrap(),
        );
        assert!(
            (0.0..=1.0).contains(&idle) && (0.0..=1.0).contains(&steal),
            "{row:#}"
        );
        assert!(idle + steal <= 1.0 + 1e-12, "{row:#}");
        let ticks = cpu["clock_ticks"].as_u64().unwrap();
        let whole: Vec<u64> = (0..3).map(|i| stat_after[i] - stat_before[i]).collect();
        assert!(
            ticks > 0 && ticks <= whole.iter().sum::<u64>(),
            "{row:#} against {whole:?}"
        );
        assert!(
            idle * ticks as f64 <= whole[1] as f64 + 0.5,
            "{row:#} against {whole:?}"
        );
        // The world's and the agents' CPU over the segments: some, and no more than the
        // kernel gave every process this test started and waited for (getrusage, here).
        let world_us = row["world_cpu_us_per_tick"].as_f64().unwrap();
        let agent_us = row["agent_cpu_us_per_tick"].as_f64().unwrap();
        assert!(world_us > 0.0 && agent_us > 0.0, "{row:#}");
        let spent_s = segments
            .iter()
            .map(|s| s["ticks"].as_f64().unwrap() * (world_us + agent_us * n as f64) / 1e6)
            .sum::<f64>();
        assert!(
            spent_s <= children_cpu,
            "{spent_s} s of CPU in the segments, {children_cpu} s in all: {row:#}"
        );
        // The transport floor, before and after the run, and the run's rate against its mean.
        let transport = row["transport_floor_ticks_per_s"].as_array().unwrap();
        let t: Vec<f64> = transport.iter().map(|t| t.as_f64().unwrap()).collect();
        assert!(t.len() == 2 && t.iter().all(|&t| t > 0.0), "{row:#}");
        let against = row["transport_ratio"].as_f64().unwrap();
        assert!(
            (against - 2.0 * rate / (t[0] + t[1])).abs() < 1e-9,
            "{row:#}"
        );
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

/// The user and system CPU time of every child this process waited for, and theirs, s.
fn children_cpu_s() -> f64 {
    use nix::sys::resource::{UsageWho, getrusage};
    let u = getrusage(UsageWho::RUSAGE_CHILDREN).unwrap();
    let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 / 1e6;
    s(u.user_time()) + s(u.system_time())
}

/// The machine's CPU time since boot from /proc/stat's first line, clock ticks: [busy (user,
/// nice, system, irq, softirq), idle (idle, iowait), steal].
fn proc_stat() -> [u64; 3] {
    let stat = std::fs::read_to_string("/proc/stat").unwrap();
    let f: Vec<u64> = (stat.lines().next().unwrap().split_whitespace().skip(1))
        .map(|v| v.parse().unwrap())
        .collect();
    [f[0] + f[1] + f[2] + f[5] + f[6], f[3] + f[4], f[7]]
}

#[test]
fn a_bench_killed_while_it_holds_a_run_leaves_the_run_going_to_its_end() {
    // Between two segments the bench holds the run (SIGSTOP); killed then, its run must go on
    // (the world and the agents ask for SIGCONT when their parent dies) and end cleanly, and
    // the floors' peers must die with it.
    let dir = tempfile::tempdir().unwrap();
    let mut bench = Command::new(tests::bin("launch"))
        .args(["bench", "--robots", "8", "--ticks", "40000"])
        .args(["--round-trips", "100", "--realtime-ticks", "0"])
        .arg("--out")
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run = format!("bench8-{}-tunable", bench.id());
    // The futex floor's peers name the bench's namespace (the pipe floor's end at EOF).
    // The whole argument, followed by the next one's space: bench-futex-701 is also the start
    // of bench-futex-7015, another test's bench.
    let futex = format!("bench-futex-{} ", bench.id());
    let state = protocol::shm::pid::state;
    let until = Instant::now() + Duration::from_secs(120);
    // Killed while it measures the futex floor between two segments.
    let world = loop {
        let held = tests::world_processes(&run)
            .into_iter()
            .find(|&w| state(w) == Some('T'));
        if let Some(w) = held
            && !tests::processes_with(&["bench-peer", &futex]).is_empty()
        {
            break w;
        }
        assert!(Instant::now() < until, "the bench never held its run");
        std::thread::sleep(Duration::from_millis(2));
    };
    bench.kill().unwrap();
    bench.wait().unwrap();
    let went_on = Instant::now() + Duration::from_secs(10);
    while state(world) == Some('T') && Instant::now() < went_on {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_ne!(state(world), Some('T'), "the world was left stopped");
    // A peer forked just before the kill names the namespace only once it has exec'd, a moment
    // later, and then ends at once (its parent is gone): the peers are gone when two looks
    // half a second apart see none.
    let gone = || tests::processes_with(&["bench-peer", &futex]).is_empty();
    let peers = Instant::now() + Duration::from_secs(10);
    while !(gone() && {
        std::thread::sleep(Duration::from_millis(500));
        gone()
    }) && Instant::now() < peers
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(gone(), "the floors' peers outlived the bench");
    // Ended: gone, or a zombie of an init that does not reap (the bench was its parent).
    let runs = protocol::shm::pid::running;
    let ended = Instant::now() + Duration::from_secs(120);
    while runs(world) && Instant::now() < ended {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!runs(world), "the held run never ended");
    tests::assert_clean(&run.replace("-tunable", ""), &["tunable"]);
    // The floors' namespace, which only the bench removed.
    for ns in ["bench-futex", "bench-event"] {
        protocol::shm::RunId::new(&format!("{ns}-{}", bench.id()))
            .unwrap()
            .remove_leftovers();
    }
}

#[test]
fn bench_sweep_times_studies_of_the_scenario_as_given() {
    let dir = tempfile::tempdir().unwrap();
    let out = tests::ok(tests::launch(&[
        "bench",
        "--sweep",
        "--sweep-cases",
        "2",
        "--set",
        "robots=8",
        "--duration",
        "0.2",
        "--out",
        dir.path().to_str().unwrap(),
    ]));
    for needle in ["cases/s on 1 job", "parallel efficiency", "RSS after 5×"] {
        assert!(out.contains(needle), "{needle} missing from:\n{out}");
    }
    let b: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("sweep-bench.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        (b["cases"].as_u64(), b["longer"].as_u64()),
        (Some(2), Some(5))
    );
    let cores = b["cores"].as_f64().unwrap();
    let (one, all) = (
        b["cases_per_s_one_job"].as_f64().unwrap(),
        b["cases_per_s_all_jobs"].as_f64().unwrap(),
    );
    assert!(one > 0.0 && all > 0.0 && cores >= 1.0, "{b:#}");
    let efficiency = b["parallel_efficiency"].as_f64().unwrap();
    assert!((efficiency - all / one / cores).abs() < 1e-9, "{b:#}");
    let peak = b["peak_rss"].as_u64().unwrap();
    assert!(b["rss_after_longer"].as_u64().unwrap() <= peak, "{b:#}");
    // Each timed study is a study of its own of the scenario as given (N = 8, 0.2 s), every
    // case run in both modes, its seeds apart from the others'.
    for (study, cases) in [("one-job", 2), ("all-jobs", 2), ("longer", 10)] {
        let d = dir.path().join(study);
        let f: Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("sweep.json")).unwrap()).unwrap();
        assert_eq!(f["cases"], cases, "{study}: {f:#}");
        assert_eq!(f["base_scenario"]["robots"], 8, "{study}");
        assert_eq!(f["base_scenario"]["duration"], 0.2, "{study}");
        let rows = std::fs::read_to_string(d.join("sweep.csv")).unwrap();
        assert_eq!(rows.lines().count(), 1 + 2 * cases, "{study}:\n{rows}");
    }
}
