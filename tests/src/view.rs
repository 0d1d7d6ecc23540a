//! What the Foxglove tests share: the node clients of `tests/js`, decoded scenes, and their
//! check against a run's recording.

use crate::bounded::Bounded;
use serde_json::Value;
use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Robot positions by tick, as replay re-derives them from a run.log.
pub fn positions(log: &Path, ticks: &BTreeSet<u64>) -> Vec<(u64, Vec<[f64; 3]>)> {
    let mut out = Vec::new();
    world::runlog::replay_observed(log, &launch::inprocess::ReferenceLaw, |w, _| {
        if ticks.contains(&w.tick()) {
            out.push((w.tick(), w.states().iter().map(|s| s.x).collect()));
        }
        Ok(())
    })
    .unwrap();
    out
}

/// The tick of simulated time t at the paper's dt.
pub fn tick_of(t: f64) -> u64 {
    (t / 0.005).round() as u64
}

/// Checks every scene's robot spheres against the recording: `scenes` are (t, positions).
pub fn check_scenes(log: &Path, scenes: &[(f64, Vec<Vec<f64>>)]) {
    assert!(!scenes.is_empty(), "no scene to check");
    let ticks: BTreeSet<u64> = scenes.iter().map(|(t, _)| tick_of(*t)).collect();
    let recorded = positions(log, &ticks);
    for (t, spheres) in scenes {
        let tick = tick_of(*t);
        let (_, xs) = recorded
            .iter()
            .find(|(k, _)| *k == tick)
            .unwrap_or_else(|| panic!("tick {tick} is not in {}", log.display()));
        assert_eq!(
            spheres.len(),
            xs.len(),
            "one sphere per robot at tick {tick}"
        );
        for (i, (s, x)) in spheres.iter().zip(xs).enumerate() {
            assert_eq!(s.as_slice(), x, "robot {i} at tick {tick}");
        }
    }
}

/// A node script of tests/js on `url` with `args`: its JSON lines.
pub fn node(script: &str, url: &str, args: &[&str]) -> Vec<Value> {
    node_in(Command::new("node"), script, url, args)
}

/// [`node`], with `command` (`node`, or `ip netns exec NS node`) running the script.
pub fn node_in(mut command: Command, script: &str, url: &str, args: &[&str]) -> Vec<Value> {
    let js = crate::clients::node_packages();
    let o = command
        .arg(js.join(script))
        .arg(url)
        .args(args)
        .bounded_output();
    assert!(
        o.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// Foxglove's protocol client on `url`: `count` messages of each of `topics`, as JSON lines.
pub fn foxglove_client(url: &str, topics: &[&str], count: usize) -> Vec<Value> {
    node(
        "foxglove-client.mjs",
        url,
        &["--topics", &topics.join(","), "--count", &count.to_string()],
    )
}

/// The robots entity's sphere positions of a decoded SceneUpdate, with its time.
pub fn scene_of(message: &Value) -> (f64, Vec<Vec<f64>>) {
    let robots = message["entities"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["id"] == "robots")
        .expect("a robots entity");
    let ts = &robots["timestamp"];
    let t = ts["seconds"].as_f64().unwrap() + ts["nanos"].as_f64().unwrap() * 1e-9;
    let spheres = robots["spheres"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let p = &s["pose"]["position"];
            ["x", "y", "z"].map(|k| p[k].as_f64().unwrap()).to_vec()
        })
        .collect();
    (t, spheres)
}

/// The decoded scenes of `topic` among a client's JSON lines: (t, robot positions).
pub fn scenes(lines: &[Value], topic: &str) -> Vec<(f64, Vec<Vec<f64>>)> {
    lines
        .iter()
        .filter(|m| m["topic"] == topic)
        .map(|m| scene_of(&m["message"]))
        .collect()
}

/// `launch run ... --view 127.0.0.1:0` (under run id `id`, for a run of processes), and the
/// address it serves on.
pub fn viewed_run(out: &Path, id: Option<&str>, args: &[&str]) -> (Reaped, String) {
    let mut c = Command::new(crate::bin("launch"));
    c.args(["run", "-q", "--view", "127.0.0.1:0", "--out"])
        .arg(out)
        .args(id.map(|id| ["--run-id", id]).into_iter().flatten())
        .args(args);
    serving(c)
}

/// A process that a failing test must not leave behind: killed when dropped, unless taken.
pub struct Reaped(Option<Child>, Option<std::thread::JoinHandle<String>>);

impl Reaped {
    pub fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }

    pub fn wait_with_output(mut self) -> std::io::Result<std::process::Output> {
        self.0.take().expect("a child").wait_with_output()
    }

    /// Waits for it to end; its output, with what it wrote to standard error after the line
    /// that gave the address.
    pub fn wait_logged(mut self) -> (std::process::Output, String) {
        let o = self.0.take().expect("a child").wait_with_output().unwrap();
        let log = self.1.take().map(|h| h.join().unwrap()).unwrap_or_default();
        (o, log)
    }
}

impl Drop for Reaped {
    /// Ctrl-C first, so that `launch` stops what it started; then, after 10 s, a kill.
    fn drop(&mut self) {
        let Some(c) = &mut self.0 else {
            return;
        };
        let pid = nix::unistd::Pid::from_raw(c.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT);
        let started = Instant::now();
        while c.try_wait().ok().flatten().is_none() && started.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

/// Starts `launch` and reads the address it serves on from its standard error.
pub fn serving(mut command: Command) -> (Reaped, String) {
    // The client's packages first: the run does not wait for them.
    crate::clients::node_packages();
    let mut child = Reaped(
        Some(
            command
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        ),
        None,
    );
    let stderr = child.0.as_mut().and_then(|c| c.stderr.take());
    let mut err = BufReader::new(stderr.unwrap());
    let mut line = String::new();
    let started = Instant::now();
    let url = loop {
        line.clear();
        assert!(
            err.read_line(&mut line).unwrap() > 0,
            "launch ended before serving"
        );
        if let Some(rest) = line.split("ws://").nth(1) {
            break format!("ws://{}", rest.split_whitespace().next().unwrap());
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no view address"
        );
    };
    // Keep draining its standard error, so that it never blocks on a full pipe.
    child.1 = Some(std::thread::spawn(move || {
        let mut log = Vec::new();
        let _ = std::io::Read::read_to_end(&mut err, &mut log);
        String::from_utf8_lossy(&log).into_owned()
    }));
    (child, url)
}
