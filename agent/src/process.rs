//! One robot as its own OS process: it reads the world's snapshot from shared memory, computes
//! its input with [`crate::Agent::step`], and publishes it with its α broadcast. It sleeps on the run's
//! bell until the world rings it, so a waiting agent uses no CPU.

use protocol::shm::{self, IpcError, RunId, Services, Uplink};
use protocol::wake::{Bell, WakeError, Woke};
use protocol::{Mode, ScenarioArgs, ScenarioError};
use std::time::{Duration, Instant};

mod floor;
mod handler;

use handler::Handler;

/// `agent`: run robot I of a run.
#[derive(Debug, Clone, clap::Args)]
pub struct AgentArgs {
    /// The run's namespace (letters, digits, '-'); the world of the run uses the same.
    #[arg(long)]
    pub run_id: String,
    /// This robot's index i, 0 <= i < N.
    #[arg(long)]
    pub robot: usize,
    /// How the coupling scale is chosen.
    #[arg(long, value_enum, default_value = "tunable")]
    pub mode: Mode,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// After this long without a word from the world, check that its process lives; exit if
    /// it does not, seconds.
    #[arg(long, default_value_t = 2.0, value_parser = protocol::program::seconds, allow_negative_numbers = true)]
    pub world_timeout: f64,
    /// Exit when no world has appeared after this long, seconds.
    #[arg(long, default_value_t = 60.0, value_parser = protocol::program::seconds, allow_negative_numbers = true)]
    pub startup_timeout: f64,
    /// Test only: sleep this long before answering each tick, ms (a deliberately slow robot).
    #[arg(long, default_value_t = 0.0, hide = true)]
    pub delay_ms: f64,
    /// `launch bench` only: carry the run's traffic and do no work (`floor`).
    #[arg(long, hide = true)]
    pub transport_floor: bool,
}

/// Why an agent stopped before the run's end.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Not `#[from]`: that would make the scenario error the source too, and `{:#}` would print it twice.
    #[error("invalid scenario: {0}")]
    Scenario(ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Wake(#[from] WakeError),
    #[error("robot {robot} does not exist in a run of {robots} robots")]
    NoSuchRobot { robot: usize, robots: usize },
    #[error("the world speaks protocol version {world}, this agent {ours}")]
    Version { world: u32, ours: u32 },
    #[error("the world runs another scenario (hash {world:016x}, this agent {ours:016x})")]
    ScenarioMismatch { world: u64, ours: u64 },
    #[error("the world's snapshot has {world} robots, this agent's scenario {ours}")]
    RobotCount { world: u32, ours: usize },
    #[error(
        "tick {tick}: the snapshot announces {expected} α broadcast(s) in effect, the relay holds {got}"
    )]
    MissingRelay {
        tick: u64,
        expected: u32,
        got: usize,
    },
    #[error("no world of run id {run} appeared within {waited:.1} s (live runs: {live})")]
    WorldSilent {
        run: String,
        waited: f64,
        live: String,
    },
    #[error(
        "the world took this robot down at tick {tick} (its inputs came too late, or process {owner} runs it now)"
    )]
    TakenDown { tick: u64, owner: u32 },
    #[error("the world's process is gone (silent for {0:.1} s)")]
    WorldDead(f64),
    #[error("invalid --world-timeout {0}: must be a positive number of seconds")]
    Timeout(f64),
}

impl From<ScenarioError> for AgentError {
    fn from(e: ScenarioError) -> Self {
        Self::Scenario(e)
    }
}

/// How an agent ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The world announced the end of the run.
    Finished { ticks: u64 },
    /// SIGINT or SIGTERM.
    Stopped,
}

fn port<E: std::error::Error + Send + Sync + 'static>(
    what: &str,
) -> impl FnOnce(E) -> AgentError + '_ {
    move |e| AgentError::Ipc(shm::port_error(what)(e))
}

/// Runs one agent until the world ends the run.
pub fn run(args: &AgentArgs) -> Result<AgentExit, AgentError> {
    shm::go_on_when_parent_dies();
    let scenario = args.scenario.build()?;
    let n = scenario.robots;
    let i = args.robot;
    if i >= n {
        return Err(AgentError::NoSuchRobot {
            robot: i,
            robots: n,
        });
    }
    if !(args.world_timeout.is_finite() && args.world_timeout > 0.0) {
        return Err(AgentError::Timeout(args.world_timeout));
    }
    let run = RunId::new(&args.run_id)?;
    let result = attach(args, &scenario, &run);
    // The world owns a run's shared memory; with no world (never came, or died) the last
    // process to leave removes it.
    if matches!(
        result,
        Err(AgentError::WorldSilent { .. } | AgentError::WorldDead(_))
    ) && run.live_nodes() == 0
    {
        run.remove_leftovers();
    }
    result
}

/// Runs the agent on its ports until the world ends the run.
fn attach(
    args: &AgentArgs,
    scenario: &protocol::Scenario,
    run: &RunId,
) -> Result<AgentExit, AgentError> {
    let (n, i) = (scenario.robots, args.robot);
    let hash = scenario.hash();
    let node = run.robot_node(&format!("agent-{i}"))?;
    let ports = Ports::open(&node, run, n, i)?;
    if args.transport_floor {
        return floor::run((run, &node), &ports, args, hash);
    }
    let input = &ports.input;
    let bell = Bell::open_or_create(run)?;
    // The world may not be listening yet: the hello is repeated until its first snapshot comes.
    let hello = || -> Result<(), AgentError> {
        input
            .send_copy(Uplink::hello(i as u32, hash))
            .map_err(port("sending hello"))?;
        bell.arrived(1);
        Ok(())
    };
    hello()?;
    tracing::debug!(robot = i, run = %run, "agent announced");

    let delay = Duration::from_secs_f64(args.delay_ms.max(0.0) / 1e3);
    let mut handle = Handler::new((scenario, hash), (args.mode, i), delay, &ports, &bell);
    // How long the world has been silent: the naps that ended without a word, added up (no
    // clock is read on the way of a tick).
    let mut silent = Duration::ZERO;
    let silence = Duration::from_secs_f64(args.world_timeout);
    let since_start = Instant::now();
    let mut last_hello = Instant::now();
    let mut hello_every = Duration::from_millis(100);
    let appear = Duration::from_secs_f64(args.startup_timeout.max(0.0));

    let mut last: Option<Woke> = None;
    loop {
        // The tick word is read before the look, so that a tick issued after it rings anew.
        let seen = bell.tick();
        let before = handle.expected();
        let done = handle.handle()?;
        let news = done.is_some() || handle.expected() != before;
        if let Some(w) = last.take() {
            handle.wakeups.record(w);
        }
        if let Some(ticks) = done {
            return Ok(AgentExit::Finished { ticks });
        }
        if news {
            silent = Duration::ZERO;
        }
        // Until the first snapshot, repeat the hello with an exponential backoff (100 ms to 2 s):
        // a world that starts late hears it soon, and a holding world is not kept awake.
        if !handle.started() && last_hello.elapsed() >= hello_every {
            hello()?;
            last_hello = Instant::now();
            hello_every = (hello_every * 2).min(Duration::from_secs(2));
        }
        let nap = if handle.started() {
            Duration::from_millis(500)
        } else {
            hello_every.min(Duration::from_millis(500))
        };
        let w = bell.wait_tick(seen, nap);
        if w != Woke::Hinted && shm::stop_requested(&node) {
            return Ok(AgentExit::Stopped);
        }
        match w {
            Woke::Hinted | Woke::Missed => silent = Duration::ZERO,
            Woke::TimedOut | Woke::Interrupted => silent += nap,
        }
        last = Some(w);
        if silent > silence && world_alive(run, silent, since_start, appear)? {
            silent = Duration::ZERO;
        }
    }
}

/// After the world has been silent too long: Ok(true) when its process still runs (or may
/// still appear, within the start-up timeout), an error when it is dead or never came.
fn world_alive(
    run: &RunId,
    silent: Duration,
    since_start: Instant,
    appear: Duration,
) -> Result<bool, AgentError> {
    // The world's registry entry names its pid: one system call, where listing the run's
    // nodes would read a file per agent (from every agent: N² at start-up).
    match shm::RunEntry::find(run.as_str()).map(|e| e.world_process_alive()) {
        Some(true) => Ok(true),
        Some(false) => Err(AgentError::WorldDead(silent.as_secs_f64())),
        None if since_start.elapsed() < appear => Ok(true),
        None => {
            let live: Vec<String> = (shm::RunEntry::live().into_iter())
                .map(|e| e.run_id)
                .collect();
            Err(AgentError::WorldSilent {
                run: run.to_string(),
                waited: since_start.elapsed().as_secs_f64(),
                live: if live.is_empty() {
                    "none".into()
                } else {
                    live.join(", ")
                },
            })
        }
    }
}

/// An agent's ports: the world's snapshots and α relay, and its own input. The world's
/// neighbour lists are for inspectors: an agent finds its own list in the snapshot.
struct Ports {
    state: handler::Sub<[shm::SnapshotEntry], shm::SnapshotHeader>,
    alpha: handler::Sub<[protocol::ScaleBroadcast], shm::AlphaHeader>,
    input: shm::InputPublisher,
}

impl Ports {
    fn open(
        node: &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
        run: &RunId,
        n: usize,
        i: usize,
    ) -> Result<Self, AgentError> {
        let services = Services::open_for_agent(node, run, n, i)?;
        Ok(Self {
            // One sample queued from the world: the newest, which is the one an agent answers.
            state: (services.state.subscriber_builder().buffer_size(1).create())
                .map_err(port("state subscriber"))?,
            alpha: (services.alpha.subscriber_builder().create())
                .map_err(port("alpha subscriber"))?,
            input: (services.input_of(i)?.publisher_builder().create())
                .map_err(port("input publisher"))?,
        })
    }
}
