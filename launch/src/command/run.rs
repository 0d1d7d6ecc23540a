//! `launch run`: resolve a scenario, run its modes, write summary.json and CSVs, print a table.

use super::Executable;
use crate::inprocess;
use crate::multiprocess::{self, ProcessOptions, RestartPolicy};
use crate::report::{RunSummary, Transport};
use anyhow::Context;
use clap::{Args, ValueEnum};
use protocol::shm::RunId;
use protocol::{Mode, Scenario, ScenarioArgs};
use std::path::{Path, PathBuf};

/// Which modes to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModeChoice {
    Nominal,
    Tunable,
    Guarded,
    /// nominal and tunable: the paper's comparison.
    Both,
    /// nominal, tunable and guarded.
    All,
}

/// The modes a list of choices names, in the order nominal, tunable, guarded.
pub fn modes_of(choices: &[ModeChoice]) -> Vec<Mode> {
    let named: Vec<Mode> = choices.iter().flat_map(|c| c.modes()).collect();
    Mode::ALL
        .into_iter()
        .filter(|m| named.contains(m))
        .collect()
}

impl ModeChoice {
    pub fn modes(self) -> Vec<Mode> {
        match self {
            ModeChoice::Nominal => vec![Mode::Nominal],
            ModeChoice::Tunable => vec![Mode::Tunable],
            ModeChoice::Guarded => vec![Mode::Guarded],
            ModeChoice::Both => vec![Mode::Nominal, Mode::Tunable],
            ModeChoice::All => Mode::ALL.to_vec(),
        }
    }
}

/// The transports `launch run` can run on (a recording is re-run by `launch replay`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RunTransport {
    /// One world process and one process per robot, over iceoryx2 shared memory.
    Iceoryx2,
    /// World and agents in one process.
    InProcess,
}

impl From<RunTransport> for Transport {
    fn from(t: RunTransport) -> Self {
        match t {
            RunTransport::Iceoryx2 => Transport::Iceoryx2,
            RunTransport::InProcess => Transport::InProcess,
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct Run {
    /// How the world and the agents talk.
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: RunTransport,
    /// Which modes to run: a list such as nominal,guarded; both = nominal,tunable; all = the three.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "all")]
    pub mode: Vec<ModeChoice>,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Write trajectory and energy rows every K ticks.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// Keep run.log in full (every tick's state, inputs and broadcasts) rather than sealed (a
    /// hash per tick, a state every 1,000 ticks, what the control law does not reproduce).
    #[arg(long)]
    pub full_log: bool,
    /// Output directory (default `runs/<preset>-<UTC timestamp>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Namespace of the run's shared memory (iceoryx2); generated when absent.
    #[arg(long)]
    pub run_id: Option<String>,
    /// iceoryx2: seconds the world holds before tick 0 once every agent has connected (default 0).
    #[arg(long, value_parser = protocol::program::seconds, allow_negative_numbers = true)]
    pub hold_start: Option<f64>,
    /// iceoryx2: seconds the world waits for every agent to connect (default 30).
    #[arg(long, value_parser = protocol::program::seconds, allow_negative_numbers = true)]
    pub startup_timeout: Option<f64>,
    /// iceoryx2: wait before tick 0 until resumed (Enter, or `launch resume`), to attach inspectors.
    #[arg(long)]
    pub pause_at_start: bool,
    /// iceoryx2: lockstep (as fast as possible; the default), paced (lock-step, at most --rate)
    /// or realtime (on the wall clock: late inputs are deadline misses, and held).
    #[arg(long, value_enum)]
    pub sync: Option<world::process::Sync>,
    /// iceoryx2: ticks per wall-clock second with --sync paced|realtime (default 1/dt).
    #[arg(long, value_parser = world::process::positive_rate)]
    pub rate: Option<f64>,
    /// iceoryx2: what to do when an agent's process fails during a run (default on-failure).
    #[arg(long, value_enum)]
    pub restart_policy: Option<RestartPolicy>,
    /// iceoryx2: at most this many restarts per robot and mode (default 3).
    #[arg(long)]
    pub max_restarts: Option<u32>,
    /// iceoryx2 with --sync realtime: take a robot down after this many deadline misses in a row
    /// (default 10).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_misses: Option<u32>,
    /// iceoryx2: run some robots on other hosts, as this hosts file says (each other host runs
    /// `launch host --hosts FILE --name NAME`); see docs/hosts.md.
    #[arg(long, value_name = "FILE")]
    pub hosts: Option<PathBuf>,
    /// With --hosts: a host silent this long has its robots taken down, seconds.
    #[arg(long, requires = "hosts", default_value_t = 2.0, value_parser = protocol::program::positive_seconds, allow_negative_numbers = true)]
    pub link_timeout: f64,
    /// Test only: ROBOT:MS makes that robot's agent sleep MS ms before answering each tick.
    #[arg(long, hide = true, value_parser = parse_slow_agent)]
    pub slow_agent: Vec<(usize, f64)>,
    /// Serve the run live to Foxglove (WebSocket protocol) on ADDR while it runs; see
    /// docs/foxglove.md. Viewing only reads: the trajectory is the same.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub view: Option<std::net::SocketAddr>,
    /// With --view: at most this many frames per wall-clock second.
    #[arg(long, requires = "view", default_value_t = 30.0, value_parser = world::process::positive_rate)]
    pub view_rate: f64,
    /// With --view: offer no parameters, so that a client can watch the run but not tune it.
    /// The view has no authentication: in a paced or real-time run, any client that can
    /// connect to ADDR can otherwise tune it.
    #[arg(long, requires = "view")]
    pub view_read_only: bool,
    /// No progress bars.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

fn parse_slow_agent(s: &str) -> Result<(usize, f64), String> {
    let (r, ms) = s
        .split_once(':')
        .ok_or_else(|| format!("'{s}': expected ROBOT:MS"))?;
    let robot = r
        .parse()
        .map_err(|_| format!("'{r}': the robot must be an index"))?;
    let ms: f64 = ms
        .parse()
        .map_err(|_| format!("'{ms}': the delay must be a number of ms"))?;
    if std::time::Duration::try_from_secs_f64(ms / 1e3).is_err() {
        return Err(format!(
            "'{ms}': the delay must be a number of ms, 0 or more, that a Duration holds"
        ));
    }
    Ok((robot, ms))
}

impl Run {
    /// The resolved scenario: obstacle position and lattice spacing filled in.
    pub fn resolved_scenario(&self) -> anyhow::Result<Scenario> {
        let mut s = self.scenario.build()?;
        let (_, obstacle) = world::initial_conditions(&s)?;
        s.obstacle = Some(obstacle);
        s.spacing = Some(s.lattice_spacing());
        Ok(s)
    }

    fn out_dir(&self, s: &Scenario) -> anyhow::Result<PathBuf> {
        if let Some(o) = &self.out {
            return Ok(o.clone());
        }
        let stamp = time::OffsetDateTime::now_utc()
            .format(time::macros::format_description!(
                "[year][month][day]T[hour][minute][second]Z"
            ))
            .context("formatting the current time")?;
        let base = PathBuf::from("runs").join(format!("{}-{stamp}", s.name));
        let mut dir = base.clone();
        let mut k = 1;
        while dir.exists() {
            k += 1;
            dir = PathBuf::from(format!("{}-{k}", base.display()));
        }
        Ok(dir)
    }
}

impl Executable for Run {
    fn execute(self) -> anyhow::Result<()> {
        self.check_options()?;
        let scenario = self.resolved_scenario()?;
        let run_id = match &self.run_id {
            Some(id) => RunId::new(id)?,
            None => RunId::generate(),
        };
        let out = self.out_dir(&scenario)?;
        let modes = modes_of(&self.mode);
        let output =
            crate::limits::check_output(&out, scenario.robots, scenario.ticks(), modes.len())?;
        let result = self.run_into(scenario, run_id, &out, &modes);
        if result.is_err() {
            output.remove_if_unused();
        }
        result
    }
}

/// What each way of running the modes is given.
struct Running<'a> {
    scenario: &'a Scenario,
    modes: &'a [Mode],
    out: &'a Path,
    progress: &'a crate::progress::Progress,
    view: Option<&'a crate::view::ViewServer>,
}

impl Run {
    /// Runs the modes into `out`, then writes the summary, the report and the figures.
    fn run_into(
        &self,
        scenario: Scenario,
        run_id: RunId,
        out: &Path,
        modes: &[Mode],
    ) -> anyhow::Result<()> {
        if self.transport == RunTransport::Iceoryx2 {
            crate::limits::Machine::read().check(scenario.robots, modes.len())?;
        }
        tracing::info!(
            robots = scenario.robots,
            ticks = scenario.ticks(),
            modes = ?modes,
            out = %out.display(),
            "running {}",
            scenario.name
        );
        let hosts = self.connect_hosts(scenario.robots)?;
        let plan = hosts.as_ref().map(|h| h.plan.clone());
        let view = self.start_view(&scenario)?;
        let progress = crate::progress::Progress::new(&scenario, modes, self.quiet);
        let running = Running {
            scenario: &scenario,
            modes,
            out,
            progress: &progress,
            view: view.as_ref(),
        };
        let outcomes = match self.transport {
            RunTransport::InProcess => self.in_process(running)?,
            RunTransport::Iceoryx2 => self.over_processes(running, run_id, hosts)?,
        };
        progress.finish();
        if let Some(v) = view {
            v.stop();
        }
        if !self.full_log {
            crate::seal::seal_run(out, modes);
        }
        let mut summary = RunSummary::new(scenario, self.transport.into(), &outcomes);
        if let Some(plan) = &plan {
            summary = summary.with_hosts(plan);
        }
        self.write_results(&summary, &outcomes, out)
    }

    /// Every mode in this process, a thread each.
    fn in_process(&self, r: Running<'_>) -> anyhow::Result<Vec<world::ModeOutcome>> {
        let log = if self.full_log {
            inprocess::RunLog::Full
        } else {
            inprocess::RunLog::Sealed
        };
        Ok(inprocess::run_modes_with_progress(
            r.scenario,
            r.modes,
            Some(r.out),
            self.record_every,
            log,
            inprocess::Watchers {
                progress: Some(r.progress),
                view: r.view,
            },
        )?)
    }

    /// Every mode as a world process and one agent process per robot (on the hosts, if any),
    /// followed by the progress bars and the view.
    fn over_processes(
        &self,
        r: Running<'_>,
        run_id: RunId,
        hosts: Option<crate::hosts::HostsRun>,
    ) -> anyhow::Result<Vec<world::ModeOutcome>> {
        multiprocess::install_signal_forwarding();
        for (run, files) in super::stale() {
            tracing::info!(namespace = %run.tag(), files = files.len(), "removing the shared memory of a crashed run");
            run.remove_leftovers();
        }
        let opts = self.process_options(run_id, hosts)?;
        let follower = r.progress.follow(opts.run_id.to_string());
        let viewers =
            (r.view).map(|v| crate::view::Followers::start(v, r.scenario, &opts.run_id, r.modes));
        let result = multiprocess::run_modes(r.scenario, r.modes, r.out, &opts);
        drop(viewers);
        r.progress.finish();
        if let Some(f) = follower {
            let _ = f.join();
        }
        Ok(result?)
    }

    /// summary.json, the table, then (for a run that went to its end) the figures and the
    /// report.
    fn write_results(
        &self,
        summary: &RunSummary,
        outcomes: &[world::ModeOutcome],
        out: &Path,
    ) -> anyhow::Result<()> {
        let path = out.join("summary.json");
        let json = serde_json::to_string_pretty(summary)?;
        std::fs::write(&path, json + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        print!("{}", summary.table());
        let stopped: Vec<&str> = outcomes
            .iter()
            .filter(|o| !o.summary.complete)
            .map(|o| o.mode.as_str())
            .collect();
        if !stopped.is_empty() {
            anyhow::bail!(
                "stopped by a signal: {} incomplete; what was run is in {} (summary.json marks it \"complete\": false)",
                stopped.join(", "),
                path.display()
            );
        }
        let figures = crate::figures::write_report(out, summary)?;
        for f in &figures {
            println!("figure  {}", f.display());
        }
        println!("report  {}", out.join("report.md").display());
        println!("results in {}", out.display());
        Ok(())
    }
}

impl Run {
    /// How the world keeps time: `--sync`, lock-step when not given.
    fn sync(&self) -> world::process::Sync {
        self.sync.unwrap_or(world::process::Sync::Lockstep)
    }

    /// An option given that this run would not use is refused, with what it belongs to.
    fn check_options(&self) -> anyhow::Result<()> {
        use world::process::Sync;
        if self.transport == RunTransport::InProcess {
            let processes_only = [
                ("--sync", self.sync.is_some()),
                ("--rate", self.rate.is_some()),
                ("--run-id", self.run_id.is_some()),
                ("--hold-start", self.hold_start.is_some()),
                ("--startup-timeout", self.startup_timeout.is_some()),
                ("--pause-at-start", self.pause_at_start),
                ("--restart-policy", self.restart_policy.is_some()),
                ("--max-restarts", self.max_restarts.is_some()),
                ("--max-misses", self.max_misses.is_some()),
                ("--hosts", self.hosts.is_some()),
            ];
            if let Some((name, _)) = processes_only.iter().find(|(_, given)| *given) {
                anyhow::bail!(
                    "{name} sets how the processes of a run behave: it needs --transport iceoryx2 (in process, a run is lock-step, as fast as it can)"
                );
            }
        }
        anyhow::ensure!(
            self.rate.is_none() || self.sync() != Sync::Lockstep,
            "--rate paces --sync paced or realtime: a lock-step run goes as fast as it can"
        );
        anyhow::ensure!(
            self.max_misses.is_none() || self.sync() == Sync::Realtime,
            "--max-misses counts the deadline misses of --sync realtime: no other run has deadlines"
        );
        Ok(())
    }

    /// With --view: the Foxglove server, listening; in a paced or real-time run of processes,
    /// unless --view-read-only, it offers the live-tunable parameters of `scenario`.
    fn start_view(&self, scenario: &Scenario) -> anyhow::Result<Option<crate::view::ViewServer>> {
        let Some(addr) = self.view else {
            return Ok(None);
        };
        let tunable = self.transport == RunTransport::Iceoryx2
            && self.sync() != world::process::Sync::Lockstep
            && !self.view_read_only;
        let tuning = tunable.then(|| crate::view::LiveTuning::new(scenario));
        let options = crate::view::ViewOptions {
            addr,
            rate: self.view_rate,
        };
        let server = crate::view::ViewServer::start(options, tuning)?;
        eprintln!(
            "view: Foxglove WebSocket on ws://{} (open it in Foxglove: Open connection; layout docs/foxglove-layout.json){}",
            server.addr(),
            if tunable {
                "; tune kappa_d, delta, alpha_0, alpha_min, alpha_max, f_c, tank_max, tank_fill in its Parameters panel (so can any client that connects; --view-read-only offers none)"
            } else {
                ""
            }
        );
        if !addr.ip().is_loopback() {
            eprintln!(
                "view: {} is not a loopback address: any machine that reaches this one may connect, with no authentication",
                addr.ip()
            );
        }
        Ok(Some(server))
    }

    /// With --hosts: the other hosts of the hosts file, connected.
    fn connect_hosts(&self, robots: usize) -> anyhow::Result<Option<crate::hosts::HostsRun>> {
        Ok(match &self.hosts {
            Some(path) => {
                let link_timeout = std::time::Duration::from_secs_f64(self.link_timeout);
                // The file's own errors name it; Zenoh's name the endpoint.
                Some(crate::hosts::HostsRun::connect(path, robots, link_timeout)?)
            }
            None => None,
        })
    }

    /// How the iceoryx2 transport starts the world and the agents of this run.
    fn process_options(
        &self,
        run_id: RunId,
        hosts: Option<crate::hosts::HostsRun>,
    ) -> anyhow::Result<ProcessOptions> {
        Ok(ProcessOptions {
            exe: std::env::current_exe().context("locating the launch executable")?,
            run_id,
            record_every: self.record_every,
            hold_start: self.hold_start.unwrap_or(0.0),
            startup_timeout: self.startup_timeout.unwrap_or(30.0),
            world_args: {
                let mut a = Vec::new();
                let sync = match self.sync() {
                    world::process::Sync::Lockstep => "lockstep",
                    world::process::Sync::Paced => "paced",
                    world::process::Sync::Realtime => "realtime",
                };
                a.extend(["--sync".to_string(), sync.to_string()]);
                if let Some(r) = self.rate {
                    a.extend(["--rate".to_string(), r.to_string()]);
                }
                if self.pause_at_start {
                    a.push("--pause-at-start".to_string());
                }
                if let Some(m) = self.max_misses {
                    a.extend(["--max-misses".to_string(), m.to_string()]);
                }
                if self.view.is_some() {
                    a.extend(["--view-rate".to_string(), self.view_rate.to_string()]);
                }
                a
            },
            pause_at_start: self.pause_at_start,
            restart: self.restart_policy.unwrap_or(RestartPolicy::OnFailure),
            max_restarts: self.max_restarts.unwrap_or(3),
            agent_args: self
                .slow_agent
                .iter()
                .map(|&(r, ms)| (r, vec!["--delay-ms".to_string(), ms.to_string()]))
                .collect(),
            hosts,
        })
    }
}
