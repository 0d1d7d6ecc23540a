//! The iceoryx2 transport: one `world` process and N `agent` processes per mode, over shared memory.
//! `launch` runs itself as those processes (`launch world`, `launch agent`), so what it spawns is
//! always the build that runs.

use crate::program::{Program, Role};
use crate::supervisor::{Agents, Restart, Seen};
use protocol::hosts::HostEventKind;
use protocol::shm::{IpcError, RunEntry, RunId};
use protocol::{Mode, Scenario};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use world::{FaultEvent, FaultKind, ModeOutcome};

/// Why a multi-process run failed.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{what}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{what} failed ({status}){}", tail.as_ref().map(|t| format!(": {t}")).unwrap_or_default())]
    Process {
        what: String,
        status: ExitStatus,
        tail: Option<String>,
    },
    #[error("the world of {mode} failed ({status}); {agents}{}", tail.as_ref().map(|t| format!(": {t}")).unwrap_or_default())]
    WorldFailed {
        mode: String,
        status: ExitStatus,
        tail: Option<String>,
        agents: String,
    },
    #[error("{what} did not exit within {secs} s after the run ended")]
    Hung { what: String, secs: u64 },
    #[error("run id {run} is in use by {live} live process(es); choose another --run-id")]
    RunIdInUse { run: String, live: usize },
    #[error("interrupted")]
    Interrupted,
    #[error(transparent)]
    Bridge(#[from] crate::hosts::BridgeError),
    #[error("on other hosts: {0}")]
    Remote(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LaunchError {
    move |source| LaunchError::Io {
        what: what.into(),
        source,
    }
}

/// How the processes of a run are started.
#[derive(Debug, Clone)]
pub struct ProcessOptions {
    /// The program that acts as world and agent (`<exe> world`, `<exe> agent`).
    pub exe: PathBuf,
    /// The run's namespace; each mode runs under `<run-id>-<mode>`.
    pub run_id: RunId,
    pub record_every: u64,
    /// Seconds the world holds before tick 0 once every agent has connected.
    pub hold_start: f64,
    /// Seconds the world waits for every agent to connect.
    pub startup_timeout: f64,
    /// Extra arguments for the world (pacing, pause).
    pub world_args: Vec<String>,
    /// The worlds wait before tick 0 until resumed (Enter here, or `launch resume`).
    pub pause_at_start: bool,
    /// What to do when an agent's process fails during a run.
    pub restart: RestartPolicy,
    /// At most this many restarts per robot and mode.
    pub max_restarts: u32,
    /// Extra arguments for one robot's agent (test-only delays).
    pub agent_args: Vec<(usize, Vec<String>)>,
    /// Some robots run on other hosts (`launch run --hosts`).
    pub hosts: Option<crate::hosts::HostsRun>,
}

pub use protocol::hosts::RestartPolicy;

mod bridge;
mod forwarding;
mod supervise;
use bridge::{finish_bridge, start_bridge};
use supervise::{merge, supervise, wait_for_agents, world_failed};

static FORWARDING: forwarding::Forwarding = forwarding::Forwarding::new();

/// Forwards SIGINT/SIGTERM to every process this launcher started, and to any it starts after
/// (a second signal kills them).
pub fn install_signal_forwarding() {
    let _ = ctrlc::set_handler(|| FORWARDING.receive());
}

fn interrupted() -> bool {
    FORWARDING.interrupted()
}

fn register(pid: u32) {
    FORWARDING.register(pid);
}

fn unregister(pids: &[u32]) {
    FORWARDING.unregister(pids);
}

/// The processes of one mode; dropping it kills what still runs and removes the run's shared
/// memory and its registry entry.
struct ModeProcesses {
    run: RunId,
    world: Child,
    agents: Agents,
}

impl ModeProcesses {
    fn pids(&self) -> Vec<u32> {
        std::iter::once(self.world.id())
            .chain(self.agents.all().map(|(_, c, _)| c.id()))
            .collect()
    }
}

impl Drop for ModeProcesses {
    fn drop(&mut self) {
        if matches!(self.world.try_wait(), Ok(None)) {
            let _ = self.world.kill();
        }
        let _ = self.world.wait();
        self.agents.kill();
        unregister(&self.pids());
        RunEntry::unregister(self.run.as_str());
        let removed = self.run.remove_leftovers();
        tracing::debug!(run = %self.run, removed, "removed the run's shared memory");
    }
}

fn tail(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let last = lines
        .iter()
        .rev()
        .find(|l| l.contains("error") || l.contains("panicked"))?;
    Some(format!("{last} (see {})", path.display()))
}

/// Waits for a child until `deadline`, sleeping between checks.
fn wait_until(child: &mut Child, deadline: Instant) -> std::io::Result<Option<ExitStatus>> {
    let mut nap = Duration::from_millis(1);
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(Some(s));
        }
        if Instant::now() >= deadline {
            return Ok(None);
        }
        std::thread::sleep(nap);
        nap = (nap * 2).min(Duration::from_millis(50));
    }
}

/// What one mode's processes are started from, and where they write.
struct ModeContext<'a> {
    run: RunId,
    mode: Mode,
    dir: PathBuf,
    world_log: PathBuf,
    agents_log: PathBuf,
    scenario_file: &'a Path,
    opts: &'a ProcessOptions,
}

impl ModeContext<'_> {
    fn spawn_world(&self, program: &Program) -> Result<Child, LaunchError> {
        let log = File::create(&self.world_log)
            .map_err(io(format!("creating {}", self.world_log.display())))?;
        let opts = self.opts;
        program
            .command()
            .args(["--run-id", self.run.as_str(), "--mode", self.mode.as_str()])
            .arg("--scenario")
            .arg(self.scenario_file)
            .arg("--out")
            .arg(&self.dir)
            .args(["--record-every", &opts.record_every.to_string()])
            .args(["--hold-start", &opts.hold_start.to_string()])
            .args(["--startup-timeout", &opts.startup_timeout.to_string()])
            .args(&opts.world_args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .map_err(io(format!("starting {}", program.exe().display())))
    }

    fn spawn_agent(&self, program: &Program, log: &File, i: usize) -> Result<Child, LaunchError> {
        let extra = (self.opts.agent_args.iter())
            .filter(|(r, _)| *r == i)
            .flat_map(|(_, a)| a);
        program
            .robot(&self.run, self.mode, i, self.scenario_file)
            .args(extra)
            .stderr(log.try_clone().map_err(io("sharing agents.log"))?)
            .spawn()
            .map_err(io(format!("starting agent {i}")))
    }
}

/// Runs one mode as 1 + N processes; returns the world's outcome.
pub fn run_mode(
    scenario_file: &Path,
    robots: usize,
    mode: Mode,
    out: &Path,
    opts: &ProcessOptions,
) -> Result<ModeOutcome, LaunchError> {
    let ctx = ModeContext::prepare(scenario_file, mode, out, opts)?;
    let run = ctx.run.clone();
    let agents_file = File::create(&ctx.agents_log)
        .map_err(io(format!("creating {}", ctx.agents_log.display())))?;
    let world = ctx.spawn_world(&Program::find(Role::World, &opts.exe))?;
    register(world.id());
    let restart = Restart {
        policy: opts.restart,
        max: opts.max_restarts,
    };
    let mut procs = ModeProcesses {
        run: run.clone(),
        world,
        agents: Agents::empty(restart),
    };
    let program = Program::find(Role::Agent, &opts.exe);
    let spawn_agent = |i: usize| ctx.spawn_agent(&program, &agents_file, i);
    // The robots of this host; the others run on the hosts of the hosts file.
    let local: Vec<usize> = match &opts.hosts {
        Some(h) => h.plan.robots_of(0),
        None => (0..robots).collect(),
    };
    procs.agents = Agents::start(&local, restart, spawn_agent)?;
    for (_, c, _) in procs.agents.all() {
        register(c.id());
    }
    let mut bridge = match &opts.hosts {
        Some(h) => Some(start_bridge(h, &run, scenario_file, mode, opts)?),
        None => None,
    };
    tracing::info!(run = %run, robots, local = local.len(), "started world and agents");
    let (status, events) = supervise(&mut procs, &mut bridge, spawn_agent)?;
    let ended = Ended {
        status,
        events,
        bridge,
        local: local.len(),
    };
    ctx.outcome(procs, ended)
}

/// How a mode's world ended, and what was seen while it ran.
struct Ended {
    status: ExitStatus,
    events: Vec<FaultEvent>,
    bridge: Option<crate::hosts::WorldBridge>,
    /// The number of robots run on this host.
    local: usize,
}

impl<'a> ModeContext<'a> {
    /// A mode's run id, checked free and cleared of what a crashed run left, and its
    /// directory made.
    fn prepare(
        scenario_file: &'a Path,
        mode: Mode,
        out: &Path,
        opts: &'a ProcessOptions,
    ) -> Result<Self, LaunchError> {
        let run = opts.run_id.child(mode.as_str())?;
        let live = run.live_nodes();
        if live > 0 {
            return Err(LaunchError::RunIdInUse {
                run: run.to_string(),
                live,
            });
        }
        run.remove_leftovers();
        let dir = out.join(mode.as_str());
        std::fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
        Ok(Self {
            run,
            mode,
            world_log: dir.join("world.log"),
            agents_log: dir.join("agents.log"),
            dir,
            scenario_file,
            opts,
        })
    }

    /// The outcome the world wrote, with what the launcher saw merged in: the incomplete
    /// outcome of a run stopped by a signal; an error naming the cause of a failed one.
    fn outcome(&self, mut procs: ModeProcesses, ended: Ended) -> Result<ModeOutcome, LaunchError> {
        let Ended {
            status,
            mut events,
            bridge,
            local,
        } = ended;
        if interrupted() {
            // The world wrote what it had, marked incomplete, when it was stopped in a tick.
            drop(procs);
            return match ModeOutcome::read(&self.dir.join("outcome.bin")) {
                Ok(mut o) if !o.summary.complete => {
                    merge(&mut o, events);
                    Ok(o)
                }
                _ => Err(LaunchError::Interrupted),
            };
        }
        if !status.success() {
            return Err(world_failed(self, &mut procs, local, status));
        }
        wait_for_agents(self, &mut procs)?;
        if let Some(b) = bridge {
            events.extend(finish_bridge(b, self.mode)?);
        }
        drop(procs);
        let path = self.dir.join("outcome.bin");
        let mut outcome =
            ModeOutcome::read(&path).map_err(io(format!("reading {}", path.display())))?;
        merge(&mut outcome, events);
        Ok(outcome)
    }
}

/// Runs several modes, each as its own set of processes, at the same time.
pub fn run_modes(
    scenario: &Scenario,
    modes: &[Mode],
    out: &Path,
    opts: &ProcessOptions,
) -> Result<Vec<ModeOutcome>, LaunchError> {
    let file = out.join("scenario.toml");
    let text = toml::to_string(scenario).map_err(|e| LaunchError::Io {
        what: "writing scenario.toml".into(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&file, text).map_err(io(format!("writing {}", file.display())))?;
    if opts.pause_at_start {
        let base = opts.run_id.to_string();
        eprintln!(
            "paused before tick 0: attach now (e.g. `launch topics list`), then press Enter here \
             or run `launch resume --run {base}`"
        );
        std::thread::spawn(move || {
            let mut line = String::new();
            if std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                resume_when_ready(&base);
            }
        });
    }
    std::thread::scope(|scope| {
        let handles: Vec<_> = modes
            .iter()
            .map(|&m| {
                let file = &file;
                scope.spawn(move || run_mode(file, scenario.robots, m, out, opts))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a mode's thread panicked"))
            .collect()
    })
}

/// Resumes every run of `base` once its world is registered.
fn resume_when_ready(base: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let live: Vec<_> = protocol::shm::RunEntry::live()
            .into_iter()
            .filter(|e| e.run_id.starts_with(base))
            .collect();
        if !live.is_empty() {
            for e in live {
                if let Err(err) = crate::inspect::resume(&e, Duration::from_secs(60)) {
                    eprintln!("resuming {}: {}", e.run_id, protocol::error::chain(&err));
                }
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
