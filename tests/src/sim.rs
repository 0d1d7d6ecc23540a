//! Simulated hosts on one machine: each in its own network, IPC and mount namespaces (its own
//! /dev/shm and run records under `/tmp/swp-<uid>`), host k joined to the world's host 0 by a veth pair on 10.77.k.0/24. What
//! a [`Sim`] creates, it removes when dropped. Needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN).

use crate::bounded::Bounded;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Writes past the test harness's output capture, so that a skipped test is never silent.
pub fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// How long one `ip` command may take (each takes milliseconds).
const IP_LIMIT: Duration = Duration::from_secs(60);

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .try_output_within(IP_LIMIT)
        .map_err(|e| format!("running ip: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// Hosts 0 (the world's) to H, their namespaces, hosts file and host agents.
pub struct Sim {
    pub ns: Vec<String>,
    pub dir: tempfile::TempDir,
    pub hosts_file: PathBuf,
    daemons: Vec<Child>,
}

/// The endpoint of host k (0: the world's).
pub fn endpoint(k: usize) -> String {
    if k == 0 {
        "tcp/10.77.1.1:7447".into()
    } else {
        format!("tcp/10.77.{k}.2:7447")
    }
}

impl Sim {
    /// The world's host and one host per entry of `robots` (the robots it runs, "4-5"), with
    /// their files under `base` (not under `/tmp/swp-<uid>`: each host mounts its own). Err with
    /// the reason when namespaces cannot be made here.
    pub fn new(name: &str, robots: &[&str], base: &Path) -> Result<Self, String> {
        let dir = tempfile::tempdir_in(base).map_err(|e| format!("temp dir: {e}"))?;
        let tag = format!("swp{}{name}", std::process::id() % 100_000);
        let mut sim = Sim {
            ns: Vec::new(),
            hosts_file: dir.path().join("hosts.toml"),
            dir,
            daemons: Vec::new(),
        };
        for k in 0..=robots.len() {
            let ns = format!("{tag}-{k}");
            ip(&["netns", "add", &ns])?;
            sim.ns.push(ns.clone());
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        let w = sim.ns[0].clone();
        for k in 1..=robots.len() {
            let h = sim.ns[k].clone();
            let dev = format!("h{k}");
            ip(&[
                "link", "add", &dev, "netns", &w, "type", "veth", "peer", "name", "eth0", "netns",
                &h,
            ])?;
            ip(&[
                "-n",
                &w,
                "addr",
                "add",
                &format!("10.77.{k}.1/24"),
                "dev",
                &dev,
            ])?;
            ip(&[
                "-n",
                &h,
                "addr",
                "add",
                &format!("10.77.{k}.2/24"),
                "dev",
                "eth0",
            ])?;
            ip(&["-n", &w, "link", "set", &dev, "up"])?;
            ip(&["-n", &h, "link", "set", "eth0", "up"])?;
        }
        let mut text = format!("[world]\nname = \"h0\"\nendpoint = \"{}\"\n", endpoint(0));
        for (k, r) in robots.iter().enumerate() {
            text.push_str(&format!(
                "\n[[host]]\nname = \"h{}\"\nendpoint = \"{}\"\nrobots = \"{r}\"\n",
                k + 1,
                endpoint(k + 1)
            ));
        }
        std::fs::write(&sim.hosts_file, text).map_err(|e| format!("hosts file: {e}"))?;
        Ok(sim)
    }

    /// `launch ARGS` in host k's namespaces, with a private /dev/shm and `/tmp/swp-<uid>`.
    pub fn launch(&self, k: usize, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns[k]])
            .args(["unshare", "--ipc", "--mount", "--propagation", "private"])
            .args([
                "sh",
                "-c",
                // /dev/shm and this user's run records (`/tmp/swp-<uid>`) are the host's own; the
                // rest of /tmp stays shared, where a checkout (and the binary) may live.
                "d=/tmp/swp-$(id -u) && mkdir -p $d && mount -t tmpfs tmpfs /dev/shm \
                 && mount -t tmpfs -o mode=0700 tmpfs $d && exec \"$@\"",
                "sh",
            ])
            .arg(crate::bin("launch"))
            .args(args)
            .stdin(Stdio::null());
        c
    }

    /// Starts `launch host ... EXTRA` on hosts 1..; its log is `<dir>/host-<k>.log`.
    pub fn start_hosts(&mut self, extra: &[&str]) -> Result<(), String> {
        for k in 1..self.ns.len() {
            let log = std::fs::File::create(self.log(&format!("host-{k}")))
                .map_err(|e| format!("host log: {e}"))?;
            let child = self
                .launch(
                    k,
                    &[
                        "host",
                        "--hosts",
                        &self.hosts_file.display().to_string(),
                        "--name",
                        &format!("h{k}"),
                    ]
                    .iter()
                    .chain(extra)
                    .copied()
                    .collect::<Vec<_>>(),
                )
                .env("RUST_LOG", "info,zenoh=warn")
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .map_err(|e| format!("starting host {k}: {e}"))?;
            self.daemons.push(child);
        }
        Ok(())
    }

    pub fn log(&self, name: &str) -> PathBuf {
        self.dir.path().join(format!("{name}.log"))
    }

    /// Takes host k's link down (true) or up again (false).
    pub fn cut(&self, k: usize, down: bool) {
        let state = if down { "down" } else { "up" };
        ip(&["-n", &self.ns[k], "link", "set", "eth0", state]).expect("link state changes");
    }

    /// `launch run --hosts ...` on the world's host, until it ends (at most `limit`): its exit
    /// status and stderr.
    pub fn run(&self, out: &Path, args: &[&str], limit: Duration) -> (bool, String) {
        let hosts = self.hosts_file.display().to_string();
        self.run_on(out, &[&["--hosts", &hosts], args].concat(), limit)
    }

    /// `launch run ...` on the world's host alone (every robot there), as [`Sim::run`].
    pub fn run_on(&self, out: &Path, args: &[&str], limit: Duration) -> (bool, String) {
        let out_s = out.display().to_string();
        let mut all = vec!["run", "--out", &out_s, "-q"];
        all.extend_from_slice(args);
        let err_path = self.log("run");
        let err = std::fs::File::create(&err_path).expect("run log");
        let mut child = self
            .launch(0, &all)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("launch run starts");
        let started = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().expect("waiting for launch") {
                break Some(s);
            }
            if started.elapsed() > limit {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let text = std::fs::read_to_string(&err_path).unwrap_or_default();
        match status {
            Some(s) => (s.success(), text),
            None => (false, format!("did not finish within {limit:?}\n{text}")),
        }
    }

    /// The end of every log of this simulation, for a failing assertion.
    pub fn logs(&self) -> String {
        let mut s = String::new();
        for e in std::fs::read_dir(self.dir.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "log") {
                let text = std::fs::read_to_string(&p).unwrap_or_default();
                let lines: Vec<&str> = text.lines().collect();
                s.push_str(&format!(
                    "--- {}\n{}\n",
                    p.display(),
                    lines[lines.len().saturating_sub(20)..].join("\n")
                ));
            }
        }
        s
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        for d in &mut self.daemons {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(d.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
        let until = Instant::now() + Duration::from_secs(5);
        for d in &mut self.daemons {
            while matches!(d.try_wait(), Ok(None)) && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = d.kill();
            let _ = d.wait();
        }
        for ns in &self.ns {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// The namespaces of this process's simulations still on the machine.
pub fn leftover_namespaces() -> Vec<String> {
    let prefix = format!("swp{}", std::process::id() % 100_000);
    let out = Command::new("ip")
        .args(["netns", "list"])
        .try_output_within(IP_LIMIT)
        .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
        .unwrap_or_default();
    out.lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| n.starts_with(&prefix))
        .map(str::to_string)
        .collect()
}
