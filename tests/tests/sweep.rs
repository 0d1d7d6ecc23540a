//! `launch sweep`, as a user runs it: a grid of in-process cases in parallel, each row
//! reproduced by the `launch run` line it prints; an interrupted study resumed; a study split
//! into shards and merged; a bad value refused before anything runs.

use launch::sweep::{Row, SweepFile, read_csv};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use tests::bounded::Bounded;

/// A 3 × 2 grid over 2 seeds, 8 robots, 10 s, nominal and tunable: 12 cases.
const GRID: &[&str] = &[
    "--set",
    "kappa_d=0.5,1,2",
    "--set",
    "alpha_0=10,30",
    "--seeds",
    "1-2",
    "--set",
    "robots=8",
    "--set",
    "obstacle_offset=16",
    "--duration",
    "10",
    "--mode",
    "both",
    "-q",
];

fn sweep(out: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(tests::bin("launch"));
    c.arg("sweep").args(args).arg("--out").arg(out);
    c
}

fn ok(mut c: Command) -> Output {
    let o = c.bounded_output();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// sweep.csv's rows, without what differs from one run to the next (the wall time).
fn rows(dir: &Path) -> Vec<Row> {
    let f = SweepFile::read(dir).unwrap();
    let axes: Vec<String> = f.study.axes.iter().map(|a| a.field.clone()).collect();
    let mut rows = read_csv(&dir.join("sweep.csv"), &axes).unwrap();
    for r in &mut rows {
        r.wall_s = 0.0;
    }
    rows
}

#[test]
fn a_grid_gives_a_row_per_case_and_mode_and_each_row_its_run_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("grid");
    ok(sweep(&out, GRID));
    let rows = rows(&out);
    assert_eq!(rows.len(), 24, "12 cases × 2 modes");
    let f = SweepFile::read(&out).unwrap();
    assert_eq!(f.cases, 12);
    assert_eq!(f.rows.len(), 24, "sweep.json holds the rows too");
    let axes: Vec<&str> = f.study.axes.iter().map(|a| a.field.as_str()).collect();
    assert_eq!(axes, ["kappa_d", "alpha_0", "seed"], "the seed axis last");
    for (k, pair) in rows.chunks(2).enumerate() {
        assert_eq!((pair[0].case, pair[1].case), (k, k));
        assert!(pair.iter().all(|r| r.error.is_empty()), "{pair:?}");
    }
    // One row, run alone by the line it prints: the same trajectory and figures.
    let r = rows
        .iter()
        .find(|r| r.case == 7 && r.mode == protocol::Mode::Tunable)
        .unwrap();
    let line: Vec<&str> = r.command.split_whitespace().collect();
    assert_eq!(line[..4], ["launch", "run", "--transport", "in-process"]);
    let single = dir.path().join("single");
    let mut c = Command::new(tests::bin("launch"));
    c.args(&line[1..]).arg("-q").arg("--out").arg(&single);
    ok(c);
    let s = tests::summary(&single);
    let m = &s["modes"]["tunable"];
    assert_eq!(m["trajectory_hash"], r.trajectory_hash.as_str());
    assert_eq!(m["cost"]["median"].as_f64(), r.cost_median);
    assert_eq!(m["min_pair_distance"].as_f64(), r.min_pair_distance);
    assert_eq!(
        m["energy"]["passivity_slack_min"].as_f64(),
        r.passivity_slack_min
    );
    assert_eq!(
        m["barycenter_dev_pct_max"].as_f64(),
        r.barycenter_dev_pct_max
    );
    assert_eq!(
        s["comparison"]["cost_median_ratio"].as_f64(),
        r.cost_ratio_tunable
    );
    // The figures and the report.
    for fig in [
        "ratio-by-kappa_d",
        "ratio-by-alpha_0",
        "ratio-heatmap-tunable",
        "deviation-heatmap-tunable",
    ] {
        for ext in ["png", "svg"] {
            let p = out.join("figures").join(format!("{fig}.{ext}"));
            assert!(
                std::fs::metadata(&p).is_ok_and(|m| m.len() > 1000),
                "{}",
                p.display()
            );
        }
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| `kappa_d` | `alpha_0` | mode | runs |"),
        "{report}"
    );
    assert!(
        report.contains("## Where the paper's claims fail"),
        "{report}"
    );
}

#[test]
fn an_interrupted_study_resumes_to_the_same_rows() {
    let dir = tempfile::tempdir().unwrap();
    // 64 robots: a case lasts long enough (about 0.7 s) for Ctrl-C to land mid-study.
    let grid: Vec<&str> = (GRID.iter())
        .map(|&a| if a == "robots=8" { "robots=64" } else { a })
        .collect();
    let whole = dir.path().join("whole");
    ok(sweep(&whole, &grid));
    let resumed = dir.path().join("resumed");
    let slow = [&grid[..], &["--jobs", "1"]].concat();
    let child = sweep(&resumed, &slow)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Ctrl-C once a few cases are in.
    let started = Instant::now();
    let lines =
        || std::fs::read_to_string(resumed.join("sweep.csv")).map_or(0, |t| t.lines().count());
    while lines() < 1 + 3 * 2 {
        assert!(started.elapsed() < Duration::from_secs(60), "no case done");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT).unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "an interrupted study reports it: {err}"
    );
    assert!(err.contains("run the same command again"), "{err}");
    let kept = rows(&resumed).len();
    assert!((6..24).contains(&kept), "{kept} rows kept");
    let again = ok(sweep(&resumed, &slow));
    let said = String::from_utf8_lossy(&again.stdout);
    assert!(
        said.contains(&format!("{} done before", kept / 2)),
        "{said}"
    );
    assert_eq!(rows(&resumed), rows(&whole));
}

#[test]
fn two_shards_of_a_study_file_merge_into_the_unsharded_study() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("study.toml");
    std::fs::write(
        &file,
        "duration = 10\nmodes = [\"nominal\", \"tunable\"]\nset = [\"robots=8\", \"obstacle_offset=16\"]\n\n[axes]\nkappa_d = [0.5, 1, 2]\nalpha_0 = [10, 30]\nseed = \"1-2\"\n",
    )
    .unwrap();
    let study = ["--study", file.to_str().unwrap(), "-q"];
    let whole = dir.path().join("whole");
    ok(sweep(&whole, &study));
    let cli = dir.path().join("cli");
    ok(sweep(&cli, GRID));
    assert_eq!(
        rows(&whole),
        rows(&cli),
        "the file and the command line are one study"
    );
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    ok(sweep(&a, &[&study[..], &["--shard", "1/2"]].concat()));
    ok(sweep(&b, &[&study[..], &["--shard", "2/2"]].concat()));
    assert_eq!(rows(&a).len() + rows(&b).len(), 24);
    let merged = dir.path().join("merged");
    let mut c = Command::new(tests::bin("launch"));
    c.args(["sweep", "merge"])
        .arg(&a)
        .arg(&b)
        .arg("--out")
        .arg(&merged);
    ok(c);
    assert_eq!(rows(&merged), rows(&whole));
    assert!(merged.join("report.md").exists());
    // A shard alone is not the study.
    let mut c = Command::new(tests::bin("launch"));
    c.args(["sweep", "merge"])
        .arg(&a)
        .arg("--out")
        .arg(dir.path().join("half"));
    let o = c.bounded_output();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("6 of 12 cases are in no shard"));
}

#[test]
fn a_bad_value_anywhere_is_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    for (bad, says) in [
        (
            "alpha_0=10,abc",
            "axis alpha_0: invalid value for 'alpha_0' = \"abc\" (in --set alpha_0=abc):",
        ),
        (
            "alpha_0=10,1000",
            "axis alpha_0: --set alpha_0=1000: alpha_0 = 1000 must lie in",
        ),
        (
            "kappa=1,2",
            "axis kappa: unknown scenario field 'kappa' (in --set kappa=1); did you mean kappa_d?",
        ),
    ] {
        let out = dir.path().join("bad");
        let o = sweep(&out, &["--set", "kappa_d=1,2", "--set", bad, "-q"]).bounded_output();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bad} was taken");
        let last = err.lines().last().unwrap_or("");
        assert!(last.contains(says), "{bad}: {err}");
        assert!(!out.join("sweep.csv").exists(), "{bad}: something ran");
    }
    let o = sweep(&dir.path().join("s"), &["--shard", "3/2"]).bounded_output();
    assert!(String::from_utf8_lossy(&o.stderr).contains("invalid --shard 3/2"));
}
