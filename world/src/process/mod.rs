//! The world as its own process: the clock, the physics and the simulated sensors of a run whose
//! agents are separate processes. Lock-step: each tick it publishes the α relay and the snapshot,
//! rings the run's bell, sleeps until every agent's input of that tick is in, and advances.
//!
//! The tick loop is a small state machine; each phase lives in its own file:
//! `startup` (every agent's hello, then the hold or the pause), `issue` (pace and publish a
//! tick), `collect` (every live agent's input of it), `hold` (hold a late robot's input or
//! take it down, then advance), `shutdown` (the outcome, and the run's shared memory once
//! every agent has let go).

mod collect;
mod gate;
mod hold;
mod inputs;
mod issue;
mod shutdown;
mod startup;
mod tune;
mod view;

use crate::{LatencyHistogram, ModeOutcome, Recorder, World, WorldError};
use gate::Gate;
use iceoryx2::prelude::*;
use inputs::Inputs;
use protocol::shm::{self, IpcError, RunEntry, RunId, Services, Uplink, WorldPorts};
use protocol::wake::{Bell, WakeCounts, WakeError};
use protocol::{Mode, ScenarioArgs};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `world`: run the world of a run.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// The run's namespace (letters, digits, '-'); its agents use the same.
    #[arg(long)]
    pub run_id: String,
    /// How the coupling scale is chosen.
    #[arg(long, value_enum, default_value = "tunable")]
    pub mode: Mode,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Directory for the CSVs and outcome.bin (nothing is written without it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write trajectory and energy rows every K ticks.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// Fail when not every agent has connected after this long, seconds.
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true)]
    pub startup_timeout: f64,
    /// Fail when an agent's input for a tick has not come after this long, seconds.
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true)]
    pub tick_timeout: f64,
    /// Hold this long before tick 0 once every agent has connected, seconds.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub hold_start: f64,
    /// Wait before tick 0 until notified on `<run>/world/control` (`launch run --pause-at-start`).
    #[arg(long)]
    pub pause_at_start: bool,
    /// lockstep: as fast as the agents answer; paced: lock-step at most --rate; realtime: on the
    /// wall clock, holding late inputs.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub sync: Sync,
    /// Ticks per wall-clock second with --sync paced|realtime (default 1/dt: real speed).
    #[arg(long, value_parser = positive_rate)]
    pub rate: Option<f64>,
    /// Write no run.log (the CSVs and outcome.bin only): for benchmarks.
    #[arg(long)]
    pub no_run_log: bool,
    /// With --sync realtime, a robot whose input misses this many deadlines in a row is taken down.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_misses: u32,
    /// Publish what a viewer sees on `<run>/world/view`, at most this many frames per
    /// wall-clock second (`launch run --view`).
    #[arg(long, value_parser = positive_rate)]
    pub view_rate: Option<f64>,
}

/// How ticks are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sync {
    /// Each tick as soon as every agent's input for the previous one is in.
    Lockstep,
    /// Lock-step, and tick k no earlier than k / rate seconds after tick 0: deterministic,
    /// at most real speed (for watching a run).
    Paced,
    /// Tick k at k / rate seconds on the wall clock, whoever is late: an input that misses its
    /// tick's deadline (the next tick) is a deadline miss, and the robot's last input is held.
    Realtime,
}

/// Why the world process stopped before the run's end.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    World(#[from] WorldError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Wake(#[from] WakeError),
    #[error(
        "invalid --{field} {}: must be a number of seconds, 0 or more and below 2^64",
        protocol::scenario::num(*.value)
    )]
    Duration { field: &'static str, value: f64 },
    #[error("invalid --{field} {}: must be a positive number", protocol::scenario::num(*.value))]
    Positive { field: &'static str, value: f64 },
    #[error("after {waited:.1} s, {} of {robots} agents have not connected: robots {}", missing.len(), list(missing))]
    MissingAgents {
        waited: f64,
        robots: usize,
        missing: Vec<usize>,
    },
    #[error(
        "tick {tick}: no input after {waited:.1} s from robots {}",
        list(missing)
    )]
    InputTimeout {
        tick: u64,
        waited: f64,
        missing: Vec<usize>,
    },
    #[error("writing the outcome")]
    Io(#[from] std::io::Error),
}

fn list(robots: &[usize]) -> String {
    const SHOWN: usize = 16;
    let mut s: Vec<String> = robots.iter().take(SHOWN).map(usize::to_string).collect();
    if robots.len() > SHOWN {
        s.push(format!("and {} more", robots.len() - SHOWN));
    }
    s.join(", ")
}

/// How the world process ended.
#[derive(Debug)]
pub enum WorldExit {
    Finished(Box<ModeOutcome>),
    /// SIGINT or SIGTERM.
    Stopped,
}

/// Where the tick loop stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Waiting for every agent's hello.
    StartUp,
    /// Every agent is in: holding (`--hold-start`) or paused (`--pause-at-start`) before tick 0.
    Hold,
    /// Publishing the current tick (again, as `attempt`, when a robot was found down).
    Issue { attempt: u32 },
    /// Waiting for every live agent's input of the current tick.
    Collect { attempt: u32 },
    /// Every input is in (or held): advance the world by one tick.
    Advance,
    /// The last tick is issued, or a signal stopped the run: write the outcome.
    Finish { stopped: bool },
    /// A signal before tick 0: nothing to write.
    Abort,
}

/// The durations of the world's arguments, checked before anything starts.
#[derive(Debug, Clone, Copy)]
struct Limits {
    startup_timeout: Duration,
    tick_timeout: Duration,
    hold: Duration,
}

impl Limits {
    fn new(args: &WorldArgs) -> Result<Self, ProcessError> {
        Ok(Self {
            startup_timeout: seconds("startup-timeout", args.startup_timeout)?,
            tick_timeout: seconds("tick-timeout", args.tick_timeout)?,
            hold: seconds("hold-start", args.hold_start)?,
        })
    }
}

/// Everything the phases of the tick loop share.
struct Ctx<'a> {
    args: &'a WorldArgs,
    run: &'a RunId,
    node: Node<ipc::Service>,
    services: Services,
    ports: WorldPorts,
    inputs: Inputs,
    bell: Bell,
    world: World,
    gate: Gate,
    n: usize,
    hash: u64,
    began: Instant,
    uplinks: Vec<(usize, Uplink)>,
    limits: Limits,
    pacing: issue::Pacing,
    ticks: hold::Ticks,
    latency: LatencyHistogram,
    /// Some robots run on other hosts (a run's hosts are fixed at start-up).
    remote: bool,
    /// Input latency by host too, when remote.
    by_host: std::collections::BTreeMap<u32, LatencyHistogram>,
    /// The world's own waits for a wake-up.
    wakeups: WakeCounts,
    /// Each robot's waits, as its last accepted uplink reported them.
    agent_wakeups: Vec<WakeCounts>,
    /// The view frames, with `--view-rate`.
    view: Option<view::ViewOut>,
    /// Live tuning requests, in a paced or real-time run.
    tune: Option<tune::TuneIn>,
}

/// Runs the world of one run until its last tick; writes `<out>/outcome.bin` and the CSVs.
/// The world owns the run: once every agent has let go after the last tick, it removes the
/// run's shared memory; so it does after a failure that no process of the run outlives.
pub fn run(args: &WorldArgs) -> Result<WorldExit, ProcessError> {
    protocol::shm::go_on_when_parent_dies();
    let run = RunId::new(&args.run_id)?;
    let result = run_until_done(args, &run);
    RunEntry::unregister(run.as_str());
    let (exit, released) = match result {
        Ok(done) => done,
        Err(e) => {
            if run.live_nodes() == 0 {
                run.remove_leftovers();
            }
            return Err(e);
        }
    };
    if released {
        let removed = run.remove_leftovers();
        tracing::debug!(run = %run, removed, "removed the run's shared memory");
    }
    Ok(exit)
}

/// The run; true when every agent had disconnected at the end.
fn run_until_done(args: &WorldArgs, run: &RunId) -> Result<(WorldExit, bool), ProcessError> {
    let mut ctx = Ctx::open(args, run)?;
    let mut state = State::StartUp;
    loop {
        state = match state {
            State::StartUp => ctx.start_up()?,
            State::Hold => ctx.hold()?,
            State::Issue { attempt } => ctx.issue(attempt)?,
            State::Collect { attempt } => ctx.collect(attempt)?,
            State::Advance => ctx.advance()?,
            State::Finish { stopped } => return ctx.shut_down(stopped),
            State::Abort => return Ok((WorldExit::Stopped, false)),
        };
    }
}

impl<'a> Ctx<'a> {
    /// Builds the world, opens the run's services and bell, and registers the run.
    fn open(args: &'a WorldArgs, run: &'a RunId) -> Result<Self, ProcessError> {
        let began = Instant::now();
        let limits = Limits::new(args)?;
        let scenario = args.scenario.build().map_err(WorldError::from)?;
        let n = scenario.robots;
        let hash = scenario.hash();
        let mut world = World::new(&scenario, args.mode)?;
        if let Some(dir) = &args.out {
            let recorder = Recorder::create(dir, args.record_every, &scenario, args.mode)?;
            world = world.with_recorder(if args.no_run_log {
                recorder.without_run_log()
            } else {
                recorder
            });
        }
        let node = run.node("world", true)?;
        let services = Services::open(&node, run, n)?;
        let ports = services.world_ports(n, 2 * world.near().word_count())?;
        let inputs = Inputs::new(&services)?;
        let bell = Bell::open_or_create(run)?;
        let pacing = issue::Pacing::new(args, scenario.dt)?;
        let view = view::ViewOut::open(&node, run, n, args.view_rate)?;
        let tune = tune::TuneIn::open(&node, run, args.sync)?;
        let registry = RunEntry::for_this_world(run, args.mode.as_str(), n, args.out.clone(), hash);
        registry.register()?;
        if let Some(dir) = &args.out {
            let cfg = run.config(false)?;
            let text = toml::to_string(&cfg).map_err(std::io::Error::other)?;
            std::fs::write(dir.join("iceoryx2.toml"), text)?;
            std::fs::write(
                dir.join("run.toml"),
                toml::to_string(&registry).map_err(std::io::Error::other)?,
            )?;
        }
        Ok(Self {
            args,
            run,
            node,
            services,
            ports,
            inputs,
            bell,
            world,
            gate: Gate::new(n, hash),
            n,
            hash,
            began,
            uplinks: Vec::with_capacity(n),
            limits,
            pacing,
            ticks: hold::Ticks::new(n),
            latency: LatencyHistogram::default(),
            remote: false,
            by_host: Default::default(),
            wakeups: WakeCounts::default(),
            agent_wakeups: vec![WakeCounts::default(); n],
            view,
            tune,
        })
    }

    /// Whether SIGINT or SIGTERM asked this process to stop.
    fn stop_requested(&self) -> bool {
        shm::stop_requested(&self.node)
    }

    /// A deliberate sleep (pacing, the hold, waiting for agents to let go): false when a
    /// signal asked to stop.
    fn sleep(&self, d: Duration) -> bool {
        shm::sleep_unless_stopped(&self.node, d)
    }

    /// Every uplink visible now, admitted or refused by the gate: the robots that said hello.
    fn admit_hellos(&mut self) -> Result<(), ProcessError> {
        self.inputs.receive(&mut self.uplinks)?;
        for &(g, u) in &self.uplinks {
            self.gate.admit(g, &u, &mut self.world);
        }
        Ok(())
    }
}

fn port<E: std::error::Error + Send + std::marker::Sync + 'static>(
    what: &str,
) -> impl FnOnce(E) -> ProcessError + '_ {
    move |e| ProcessError::Ipc(shm::port_error(what)(e))
}

/// A command-line rate (ticks or frames per wall-clock second): finite, and at least one per
/// 1,000 s, so that the time of any tick of a run is a `Duration`.
pub fn positive_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(r) if r.is_finite() && r >= 1e-3 => Ok(r),
        _ => Err("a rate must be a finite number per second, at least 0.001".to_string()),
    }
}

fn seconds(field: &'static str, value: f64) -> Result<Duration, ProcessError> {
    Duration::try_from_secs_f64(value).map_err(|_| ProcessError::Duration { field, value })
}

/// What the phases' tests share: a world's context on a run of its own, and agents played by
/// the test through the run's real services.
#[cfg(test)]
mod fixture {
    use super::*;
    use clap::{Args, FromArgMatches};
    use protocol::ControlInput;
    use protocol::shm::InputPublisher;

    /// `world --run-id <run> -n 2 --duration 0.05 <extra>`, parsed as the world parses it.
    pub(super) fn args(run: &RunId, extra: &[&str]) -> WorldArgs {
        let cmd = WorldArgs::augment_args(clap::Command::new("world"));
        let base = [
            "world",
            "--run-id",
            run.as_str(),
            "-n",
            "2",
            "--duration",
            "0.05",
        ];
        let m = cmd.try_get_matches_from(base.iter().chain(extra)).unwrap();
        WorldArgs::from_arg_matches(&m).unwrap()
    }

    /// The run's id, unregistered and its files removed when dropped.
    pub(super) struct TestRun(pub(super) protocol::shm::OwnedRun);

    impl TestRun {
        pub(super) fn new(name: &str) -> Self {
            let id = RunId::new(&format!("unit-{name}-{}", std::process::id())).unwrap();
            Self(protocol::shm::OwnedRun::new(id))
        }
    }

    impl Drop for TestRun {
        fn drop(&mut self) {
            RunEntry::unregister(self.0.as_str());
        }
    }

    /// Two robots' agents, as the test plays them.
    pub(super) struct Agents {
        _node: Node<ipc::Service>,
        publishers: Vec<InputPublisher>,
        pub(super) bell: Bell,
        hash: u64,
    }

    impl Agents {
        pub(super) fn new(run: &RunId, args: &WorldArgs) -> Self {
            let s = args.scenario.build().unwrap();
            let node = run.quiet_node("test-agents", false).unwrap();
            let services = Services::open(&node, run, s.robots).unwrap();
            let publishers = (0..s.robots)
                .map(|i| {
                    services
                        .input_of(i)
                        .unwrap()
                        .publisher_builder()
                        .create()
                        .unwrap()
                })
                .collect();
            Self {
                _node: node,
                publishers,
                bell: Bell::open_or_create(run).unwrap(),
                hash: s.hash(),
            }
        }

        pub(super) fn send(&self, u: Uplink) {
            self.publishers[u.robot as usize].send_copy(u).unwrap();
            self.bell.arrived(1);
        }

        pub(super) fn hello(&self, robot: u32) {
            self.send(Uplink::hello(robot, self.hash));
        }

        pub(super) fn input(&self, robot: u32, tick: u64, attempt: u32) {
            let c = ControlInput {
                tick,
                robot,
                ..ControlInput::default()
            };
            self.send(Uplink {
                attempt,
                ..Uplink::input(c, None, self.hash)
            });
        }
    }
}
