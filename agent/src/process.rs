//! One robot as its own OS process: it reads the world's snapshot from shared memory, computes
//! its input with [`Agent::step`], and publishes it with its α broadcast. It sleeps on the run's
//! bell until the world rings it, so a waiting agent uses no CPU.

use crate::Agent;
use iceoryx2::prelude::*;
use protocol::shm::{self, IpcError, RunId, Services, SnapshotHeader, Uplink};
use protocol::wake::{Bell, WakeCounts, WakeError, Woke};
use protocol::{Member, Mode, ScaleBroadcast, Scales, ScenarioArgs, ScenarioError};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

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
    #[arg(long, default_value_t = 2.0)]
    pub world_timeout: f64,
    /// Exit when no world has appeared after this long, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout: f64,
    /// Test only: sleep this long before answering each tick, ms (a deliberately slow robot).
    #[arg(long, default_value_t = 0.0, hide = true)]
    pub delay_ms: f64,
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
    #[error("the neighbour lists of the newest snapshots never arrived")]
    MissingLists,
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
    let node = run.node(&format!("agent-{i}"), false)?;
    let services = Services::open_for_agent(&node, run, n, i)?;
    let state = services
        .state
        .subscriber_builder()
        .create()
        .map_err(port("state subscriber"))?;
    let near = services
        .near
        .subscriber_builder()
        .create()
        .map_err(port("near subscriber"))?;
    let alpha = services
        .alpha
        .subscriber_builder()
        .create()
        .map_err(port("alpha subscriber"))?;
    let input = services
        .input_of(i)?
        .publisher_builder()
        .create()
        .map_err(port("input publisher"))?;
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

    let mut handle = Handler {
        agent: None,
        scenario,
        mode: args.mode,
        id: i,
        robots: n,
        hash,
        answered: None,
        spare: None,
        pid: shm::own_pid(),
        relay: BTreeMap::new(),
        delay: Duration::from_secs_f64(args.delay_ms.max(0.0) / 1e3),
        world: None,
        world_near: None,
        lists: Default::default(),
        refused: Default::default(),
        state: &state,
        near: &near,
        alpha: &alpha,
        input: &input,
        bell: &bell,
        wakeups: WakeCounts::default(),
    };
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
            handle.wakeups.record(w, news);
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
            Woke::Hinted => silent = Duration::ZERO,
            Woke::TimedOut | Woke::Interrupted => silent += nap,
        }
        last = Some(w);
        if silent > silence {
            // The world's registry entry names its pid: one system call, where listing the
            // run's nodes would read a file per agent (from every agent: N² at start-up).
            let world = shm::RunEntry::find(run.as_str()).map(|e| e.world_process_alive());
            match world {
                Some(true) => silent = Duration::ZERO,
                Some(false) => {
                    return Err(AgentError::WorldDead(silent.as_secs_f64()));
                }
                None if since_start.elapsed() < appear => silent = Duration::ZERO,
                None => {
                    let live: Vec<String> = shm::RunEntry::live()
                        .into_iter()
                        .map(|e| e.run_id)
                        .collect();
                    return Err(AgentError::WorldSilent {
                        run: run.to_string(),
                        waited: since_start.elapsed().as_secs_f64(),
                        live: if live.is_empty() {
                            "none".into()
                        } else {
                            live.join(", ")
                        },
                    });
                }
            }
        }
    }
}

type Sub<P, H> = iceoryx2::port::subscriber::Subscriber<ipc::Service, P, H>;

/// What an agent keeps of one tick's neighbour lists: its own list and the robots down.
#[derive(Debug, Default)]
struct OwnLists {
    tick: u64,
    attempt: u32,
    list: Vec<u32>,
    down: Vec<u32>,
}

/// What handling the newest snapshot came to.
enum Handled {
    /// Answered, or nothing to answer yet.
    Waiting,
    /// The world ended the run after this many ticks.
    Done(u64),
    /// The snapshot's lists were already gone: look again for a newer one.
    Overtaken,
}

/// How many ticks' lists an agent keeps: the lists of a tick arrive before its snapshot, and
/// the world may issue further ticks (or attempts) before the agent reads them.
const KEPT_LISTS: usize = 4;

/// On ticks without broadcasts, the α relay queue is read only every this many ticks (it
/// holds 4 samples; the world publishes there only on ticks that announce broadcasts).
const RELAY_SWEEP: u64 = 64;

/// One agent's state across ticks, with the ports it reads and writes.
struct Handler<'a> {
    /// None until the first snapshot in which this robot is up: a robot that joins late (a
    /// restarted process) starts from that tick, with an empty tank.
    agent: Option<Agent>,
    scenario: &'a protocol::Scenario,
    mode: Mode,
    id: usize,
    robots: usize,
    hash: u64,
    /// The tick and attempt last answered, and the agent as it was before that tick, to redo
    /// it when the world issues the tick again.
    answered: Option<(u64, u32, Agent)>,
    /// A state no longer needed, kept for its memory.
    spare: Option<Agent>,
    /// This process's id, which the world names as the robot's owner.
    pid: u32,
    /// α relays by the tick they take effect.
    relay: BTreeMap<u64, Vec<ScaleBroadcast>>,
    /// Test-only: sleep this long before answering each tick.
    delay: Duration,
    /// The world's snapshot publisher, once known.
    world: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// The world's neighbour-list publisher, once known.
    world_near: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// This robot's own neighbour list and the robots down, for the last few (tick, attempt).
    lists: std::collections::VecDeque<OwnLists>,
    refused: std::collections::HashSet<&'static str>,
    state: &'a Sub<[shm::SnapshotEntry], SnapshotHeader>,
    near: &'a Sub<[u32], shm::NearHeader>,
    alpha: &'a Sub<[ScaleBroadcast], shm::AlphaHeader>,
    input: &'a iceoryx2::port::publisher::Publisher<ipc::Service, Uplink, ()>,
    bell: &'a Bell,
    /// This process's waits for a wake-up, reported in every uplink.
    wakeups: WakeCounts,
}

impl Handler<'_> {
    /// Whether the world has sent a snapshot in which this robot takes part.
    fn started(&self) -> bool {
        self.agent.is_some()
    }

    /// The tick whose snapshot comes next.
    fn expected(&self) -> u64 {
        self.answered.as_ref().map_or(0, |a| a.0 + 1)
    }

    /// Keeps every α relay that takes effect at a tick still to come (or being answered).
    fn receive_relays(&mut self) -> Result<(), AgentError> {
        while let Some(batch) = self.alpha.receive().map_err(port("receiving α relay"))? {
            let h = *batch.user_header();
            let n = self.robots as u32;
            let valid = batch.payload().iter().all(|b| {
                b.sender < n
                    && b.effective_tick == h.effective_tick
                    && b.alpha.is_finite()
                    && b.alpha > 0.0
                    && b.gamma.is_finite()
                    && b.gamma > 0.0
            }) && h.count as usize == batch.payload().len();
            if !valid {
                self.refuse("α relay with an invalid broadcast");
                continue;
            }
            if h.effective_tick + 1 >= self.expected() {
                self.relay
                    .insert(h.effective_tick, batch.payload().to_vec());
            }
        }
        Ok(())
    }

    /// Keeps this robot's part of the neighbour lists visible now, up to those of `upto`
    /// (tick, attempt): a tick's lists come before its snapshot, so once they are in, the
    /// receive that would find the queue empty is saved.
    fn receive_lists(&mut self, upto: (u64, u32)) -> Result<(), AgentError> {
        while let Some(sample) = self
            .near
            .receive()
            .map_err(port("receiving neighbour lists"))?
        {
            let origin = sample.origin();
            if *self.world_near.get_or_insert(origin) != origin {
                self.refuse("neighbour lists from another publisher than the world");
                continue;
            }
            let h = *sample.user_header();
            if h.robots as usize != self.robots {
                self.refuse("neighbour lists for another number of robots");
                continue;
            }
            let view = match protocol::NearView::from_words(
                sample.payload(),
                self.robots,
                h.entries as usize,
                h.down as usize,
                self.id,
            ) {
                Ok(v) => v,
                Err(_) => {
                    self.refuse("malformed neighbour lists");
                    continue;
                }
            };
            let mut kept = if self.lists.len() >= KEPT_LISTS {
                self.lists.pop_front().unwrap_or_default()
            } else {
                OwnLists::default()
            };
            kept.tick = h.tick;
            kept.attempt = h.attempt;
            kept.list.clear();
            if h.reach.is_infinite() {
                // The lists did not fit: every other robot may be near.
                kept.list
                    .extend((0..self.robots as u32).filter(|&j| j as usize != self.id));
            } else {
                kept.list.extend_from_slice(view.of(self.id));
            }
            kept.down.clear();
            kept.down.extend_from_slice(view.down());
            self.lists.push_back(kept);
            if (h.tick, h.attempt) == upto {
                break;
            }
        }
        Ok(())
    }

    /// Drops an invalid message from the world's services: logged once per reason.
    fn refuse(&mut self, reason: &'static str) {
        if self.refused.insert(reason) {
            tracing::warn!(robot = self.id, reason, "message refused");
        }
    }

    /// Answers the newest snapshot visible now; Some(ticks) once the world ends the run.
    fn handle(&mut self) -> Result<Option<u64>, AgentError> {
        // A tick's lists come before its snapshot. They are missing only when the world has
        // published more than the subscriber holds since: then a newer snapshot is waiting.
        for _ in 0..KEPT_LISTS {
            match self.handle_newest()? {
                Handled::Overtaken => continue,
                Handled::Done(ticks) => return Ok(Some(ticks)),
                Handled::Waiting => return Ok(None),
            }
        }
        Err(AgentError::MissingLists)
    }

    fn handle_newest(&mut self) -> Result<Handled, AgentError> {
        // The relay and the lists are read only once a snapshot is to be answered: the world
        // publishes a tick's relay (announced by the snapshot) and lists before the snapshot, so
        // they are visible once it is. A tick without broadcasts reads no relay, except every
        // RELAY_SWEEP-th, so that whatever else was published there is seen (and refused).
        let mut newest = None;
        while let Some(sample) = self.state.receive().map_err(port("receiving snapshot"))? {
            let h: SnapshotHeader = *sample.user_header();
            if h.protocol_version != shm::PROTOCOL_VERSION {
                return Err(AgentError::Version {
                    world: h.protocol_version,
                    ours: shm::PROTOCOL_VERSION,
                });
            }
            if h.scenario_hash != self.hash {
                return Err(AgentError::ScenarioMismatch {
                    world: h.scenario_hash,
                    ours: self.hash,
                });
            }
            if h.robots as usize != self.robots || sample.payload().len() != self.robots {
                return Err(AgentError::RobotCount {
                    world: h.robots,
                    ours: self.robots,
                });
            }
            // Only the world publishes snapshots: the first one fixes its publisher.
            let origin = sample.origin();
            if *self.world.get_or_insert(origin) != origin {
                self.refuse("snapshot from another publisher than the world");
                continue;
            }
            if h.done() {
                return Ok(Handled::Done(h.tick));
            }
            newest = Some(sample);
        }
        let Some(sample) = newest else {
            return Ok(Handled::Waiting);
        };
        let h: SnapshotHeader = *sample.user_header();
        let entries = sample.payload();
        let me = &entries[self.id];
        if !me.up() || me.owner != self.pid {
            if self.started() {
                return Err(AgentError::TakenDown {
                    tick: h.tick,
                    owner: me.owner,
                });
            }
            // Not taken (back) yet: a restarted process waits until the world names it.
            return Ok(Handled::Waiting);
        }
        if let Some((t, a, _)) = &self.answered
            && (*t > h.tick || (*t == h.tick && h.attempt <= *a))
        {
            return Ok(Handled::Waiting);
        }
        self.receive_lists((h.tick, h.attempt))?;
        let Some(at) = self
            .lists
            .iter()
            .rposition(|l| l.tick == h.tick && l.attempt == h.attempt)
        else {
            return Ok(Handled::Overtaken);
        };
        // Only the entries this robot reads are checked: checking all would cost every agent
        // O(N) per tick.
        let entry_ok = |e: &shm::SnapshotEntry| {
            e.state
                .x
                .iter()
                .chain(&e.state.v)
                .chain(&e.sensed.fe)
                .all(|c| c.is_finite())
                && e.status <= shm::SnapshotEntry::DOWN
        };
        if !(entry_ok(me)
            && self.lists[at]
                .list
                .iter()
                .all(|&j| entry_ok(&entries[j as usize])))
        {
            self.refuse("snapshot with non-finite numbers or an unknown status");
            return Ok(Handled::Waiting);
        }
        let agent = match self.answered.take() {
            Some((t, _, before)) if t == h.tick => {
                // Redo the tick from the state before it; the attempt's result is spare.
                self.spare = self.agent.take();
                before
            }
            answered => {
                self.spare = answered.map(|(_, _, before)| before);
                match self.agent.take() {
                    Some(agent) => agent,
                    None if h.tick == 0 => Agent::new(self.id, self.scenario, self.mode),
                    None => Agent::joining(self.id, self.scenario, self.mode),
                }
            }
        };
        let scales = if h.broadcasts == 0 {
            if h.tick % RELAY_SWEEP == 0 {
                self.receive_relays()?;
            }
            Scales::none(self.robots)
        } else {
            if !self.relay.contains_key(&h.tick) {
                // The world sends the relay before the snapshot: it is visible now.
                self.receive_relays()?;
            }
            let batch = self.relay.get(&h.tick).map_or(&[][..], Vec::as_slice);
            if batch.len() != h.broadcasts as usize {
                return Err(AgentError::MissingRelay {
                    tick: h.tick,
                    expected: h.broadcasts,
                    got: batch.len(),
                });
            }
            Scales::from_broadcasts(self.robots, h.tick, batch)
        };
        let lists = &self.lists[at];
        let group = protocol::Group::new(
            entries,
            protocol::NearView::one(self.id, &lists.list, &lists.down),
        );
        // A copy into the spare state reuses its memory: no allocation on the way of a tick.
        let mut next = match self.spare.take() {
            Some(mut spare) => {
                spare.clone_from(&agent);
                spare
            }
            None => agent.clone(),
        };
        let step = next.step(h.tick, group, &me.sensed, &scales);
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mut up = Uplink::input(step.input, step.broadcast, self.hash);
        up.attempt = h.attempt;
        up.wakeups = self.wakeups;
        self.input.send_copy(up).map_err(port("sending input"))?;
        self.bell.arrived(1);
        self.agent = Some(next);
        self.answered = Some((h.tick, h.attempt, agent));
        self.relay.retain(|&t, _| t >= h.tick);
        Ok(Handled::Waiting)
    }
}
