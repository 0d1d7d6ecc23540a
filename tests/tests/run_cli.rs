//! `launch run` as a user runs it: a real process writing summary.json and the CSVs.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use tests::bounded::Bounded;

fn run(out: &Path, extra: &[&str]) -> Value {
    let status = Command::new(tests::bin("launch"))
        .args([
            "run",
            "--transport",
            "in-process",
            "-n",
            "8",
            "--duration",
            "60",
        ])
        .args(["--record-every", "50", "--out"])
        .arg(out)
        .args(extra)
        .bounded_output();
    assert!(
        status.status.success(),
        "launch failed: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    let table = String::from_utf8_lossy(&status.stdout);
    assert!(
        table.contains("cost f median") && table.contains("trajectory hash"),
        "{table}"
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn csv(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().expect("header").to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[test]
fn run_writes_the_summary_and_csvs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let summary = run(&out, &[]);

    assert_eq!(summary["transport"], "in-process");
    let sc = &summary["scenario"];
    assert_eq!(sc["robots"], 8);
    assert_eq!(sc["alpha_0"], 30.0);
    assert_eq!(
        sc["obstacle"].as_array().map(Vec::len),
        Some(3),
        "resolved obstacle position"
    );
    let ticks = 12_000u64;
    let robots = 8usize;
    for mode in ["nominal", "tunable"] {
        let m = &summary["modes"][mode];
        for key in [
            "trajectory_hash",
            "ticks",
            "min_pair_distance",
            "min_obstacle_distance",
            "contact_ticks",
            "max_simultaneous_contacts",
            "cost",
            "alpha",
            "energy",
            "barycenter_final",
            "barycenter_dev_pct_max",
            "wall_s",
            "ticks_per_s",
        ] {
            assert!(m.get(key).is_some(), "{mode}: {key} missing");
        }
        for key in ["median", "mean", "max", "samples"] {
            assert!(m["cost"].get(key).is_some(), "{mode}: cost.{key} missing");
        }
        for key in [
            "h0",
            "h_final",
            "supplied",
            "dissipated",
            "injected",
            "ledger_residual_max",
            "passivity_margin_min",
            "passivity_slack_min",
        ] {
            assert!(m["energy"][key].is_f64(), "{mode}: energy.{key} missing");
        }
        assert_eq!(m["ticks"], ticks);
        assert!(
            m["cost"]["samples"].as_u64().unwrap() > 0,
            "{mode}: the group meets the obstacle"
        );

        let d = out.join(mode);
        let (h, traj) = csv(&d.join("trajectory.csv"));
        assert_eq!(h, "tick,t,robot,x,y,z,vx,vy,vz,alpha,in_contact");
        assert_eq!(traj.len(), robots * (ticks as usize / 50 + 1));
        assert_eq!(traj[0][0], "0");
        let last: Vec<&Vec<String>> = traj.iter().filter(|r| r[0] == ticks.to_string()).collect();
        assert_eq!(last.len(), robots);
        // Floats read back to the very bits the run computed: the barycentre matches exactly.
        let mut bx = [0.0f64; 3];
        for r in &last {
            for c in 0..3 {
                bx[c] += r[3 + c].parse::<f64>().unwrap();
            }
        }
        let bary: Vec<f64> = m["barycenter_final"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for c in 0..3 {
            assert_eq!(
                bx[c] / robots as f64,
                bary[c],
                "{mode}: barycentre axis {c}"
            );
        }

        let (h, contacts) = csv(&d.join("contacts.csv"));
        assert_eq!(h, "tick,t,robot,s_norm,alpha,cost");
        assert_eq!(
            contacts.len() as u64,
            m["cost"]["samples"].as_u64().unwrap()
        );

        let (h, energy) = csv(&d.join("energy.csv"));
        assert_eq!(h, "tick,t,h_s,supplied,dissipated,injected");
        assert_eq!(energy.len(), ticks as usize / 50 + 1);
        let end = energy.last().unwrap();
        assert_eq!(end[0], ticks.to_string());
        assert_eq!(
            end[2].parse::<f64>().unwrap(),
            m["energy"]["h_final"].as_f64().unwrap()
        );
    }
    let tun = &summary["modes"]["tunable"];
    assert!(
        tun["alpha"]["max"].as_f64().unwrap() > 30.0,
        "tuning raised α somewhere"
    );
    assert!(summary["modes"]["nominal"]["barycenter_dev_pct_max"].is_null());

    // Two processes, same seed: the same trajectories, bit for bit.
    let again = run(&dir.path().join("again"), &["--mode", "tunable"]);
    assert_eq!(
        again["modes"]["tunable"]["trajectory_hash"],
        tun["trajectory_hash"]
    );
    assert!(again["modes"].get("nominal").is_none());
}

/// The command lines of a shell block, as argument lists for `launch` (`cargo run -p launch --`,
/// `target/release/launch`, and the `world` and `agent` programs, which take the arguments of
/// `launch world` and `launch agent`).
fn documented_commands(markdown: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut in_sh = false;
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            in_sh = !in_sh && line.trim_start().starts_with("```sh");
            continue;
        }
        if !in_sh {
            continue;
        }
        let line = line.split(" #").next().unwrap_or("");
        for part in line.split([';', '&']) {
            let words = shell_words(part.trim().trim_start_matches("do ").trim());
            let at = |i: usize| words.get(i).map(String::as_str);
            let args: Option<Vec<String>> = match at(0) {
                Some("launch" | "target/release/launch") => Some(words[1..].to_vec()),
                Some("target/release/world") => {
                    Some([&["world".to_string()], &words[1..]].concat())
                }
                Some("target/release/agent") => {
                    Some([&["agent".to_string()], &words[1..]].concat())
                }
                Some("cargo") if at(1) == Some("run") => {
                    Some(match words.iter().position(|w| w == "--") {
                        Some(dash) => words[dash + 1..].to_vec(),
                        None => Vec::new(),
                    })
                }
                _ => None,
            };
            out.extend(args);
        }
    }
    out
}

/// Words split as a shell would (quotes kept together, `$i` as 0).
fn shell_words(line: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut quote = None;
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, ' ') => {
                if !word.is_empty() {
                    words.push(std::mem::take(&mut word));
                }
            }
            _ => word.push(c),
        }
    }
    if !word.is_empty() {
        words.push(word);
    }
    words.iter().map(|w| w.replace("$i", "0")).collect()
}

/// Every `launch` command line the README and docs/ show is one the command line accepts.
#[test]
fn every_documented_command_parses() {
    use clap::Parser;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut pages = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    pages.extend(
        std::fs::read_dir(root.join("docs"))
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "md")),
    );
    let mut checked = 0;
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        for args in documented_commands(&text) {
            let line = format!("launch {}", args.join(" "));
            if let Err(e) = launch::command::Cli::try_parse_from(
                std::iter::once("launch".to_string()).chain(args),
            ) && e.kind() != clap::error::ErrorKind::DisplayHelp
            {
                panic!("{}: `{line}` does not parse:\n{e}", page.display());
            }
            checked += 1;
        }
    }
    assert!(checked >= 20, "only {checked} documented commands found");
    println!("{checked} documented commands parse");
}

/// A command refused before it writes anything leaves no directory behind: `run` whose hosts
/// file is missing, and `bench` with an N no scenario allows (refused before any floor is
/// measured).
#[test]
fn a_refused_command_leaves_no_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("runs/r");
    let o = tests::launch(&[
        "run",
        "--hosts",
        "/nonexistent/hosts.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("/nonexistent/hosts.toml"),
        "{err}"
    );
    assert!(
        !dir.path().join("runs").exists(),
        "run left {}",
        out.display()
    );

    let out = dir.path().join("bench");
    let o = tests::launch(&["bench", "--robots", "16,0", "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert_eq!(
        err.trim(),
        "error: --robots 0: robots = 0 must be at least 2"
    );
    let o = tests::launch(&[
        "bench",
        "--robots",
        "16,64,16",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        String::from_utf8_lossy(&o.stderr).trim(),
        "error: --robots: 16 is given twice (each N is one row, measured once)"
    );
    assert!(!out.exists(), "bench left {}", out.display());
}

/// A hosts file that cannot be used is named once in the error, whatever is wrong with it
/// and whichever verb reads it.
#[test]
fn a_bad_hosts_file_is_named_once() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let world = "[world]\nname = \"w\"\nendpoint = \"tcp/127.0.0.1:7447\"\n";
    let syntax = write("syntax.toml", &format!("{world}[[host]]\nname = = 1\n"));
    let twice = write(
        "twice.toml",
        &format!("{world}[[host]]\nname = \"w\"\nendpoint = \"tcp/127.0.0.1:7448\"\n"),
    );
    let missing = dir.path().join("missing.toml").display().to_string();
    let out = dir.path().join("out").display().to_string();
    // The verb, its arguments after the file, the file, and what the error says.
    let (run, host) = (["--out", out.as_str()], ["--name", "x"]);
    let cases = [
        ("run", run, &syntax, "line 5"),
        ("run", run, &twice, "named twice"),
        ("run", run, &missing, "reading"),
        ("host", host, &syntax, "line 5"),
        ("host", host, &twice, "no host named 'x'"),
    ];
    for (verb, rest, file, says) in cases {
        let args = [[verb, "--hosts", file].as_slice(), &rest].concat();
        let o = tests::launch(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} went ahead");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert_eq!(err.matches(file).count(), 1, "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
