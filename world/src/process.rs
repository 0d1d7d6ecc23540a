//! The world as its own process: the clock, the physics and the simulated sensors of a run whose
//! agents are separate processes. Lock-step: each tick it publishes the α relay and the snapshot,
//! notifies, sleeps in a WaitSet until every agent's input of that tick is in, and advances.

use crate::{LatencyHistogram, ModeOutcome, Recorder, World, WorldError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::waitset::WaitSetRunResult;
use protocol::shm::{
    self, AlphaHeader, IpcError, RunEntry, RunId, Services, SnapshotHeader, Uplink,
};
use protocol::{ControlInput, Mode, ScaleBroadcast, ScenarioArgs};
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
    #[arg(long, default_value_t = 30.0)]
    pub startup_timeout: f64,
    /// Fail when an agent's input for a tick has not come after this long, seconds.
    #[arg(long, default_value_t = 30.0)]
    pub tick_timeout: f64,
    /// Hold this long before tick 0 once every agent has connected, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub hold_start: f64,
    /// Wait before tick 0 until notified on `<run>/world/control` (`launch run --pause-at-start`).
    #[arg(long)]
    pub pause_at_start: bool,
    /// lockstep: as fast as the agents answer; paced: lock-step at most --rate; realtime: on the
    /// wall clock, holding late inputs.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub sync: Sync,
    /// Ticks per wall-clock second with --sync paced|realtime (default 1/dt: real speed).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Write no run.log (the CSVs and outcome.bin only): for benchmarks.
    #[arg(long)]
    pub no_run_log: bool,
    /// With --sync realtime, a robot whose input misses this many deadlines in a row is taken down.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_misses: u32,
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
    #[error("invalid --{field} {value}: must be a non-negative number")]
    Duration { field: &'static str, value: f64 },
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
    #[error("writing the outcome: {0}")]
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

/// The shortest and longest sleep of the world between looks at its inputs while many are
/// still to come; below the shortest, it waits for notifications.
const LINGER_MIN: Duration = Duration::from_micros(100);
const LINGER_MAX: Duration = Duration::from_millis(2);

/// The world's subscribers to every input group.
struct Inputs {
    subs: Vec<(
        usize,
        iceoryx2::port::subscriber::Subscriber<ipc::Service, Uplink, ()>,
    )>,
    /// The groups that notified since the last receive.
    fired: std::cell::RefCell<Vec<bool>>,
}

impl Inputs {
    fn new(services: &Services) -> Result<Self, ProcessError> {
        let subs: Vec<_> = services
            .inputs()
            .map(|(g, s)| {
                s.subscriber_builder()
                    .create()
                    .map(|sub| (g, sub))
                    .map_err(port("input subscriber"))
            })
            .collect::<Result<_, _>>()?;
        let groups = subs.len();
        Ok(Self {
            subs,
            fired: std::cell::RefCell::new(vec![false; groups]),
        })
    }

    /// Notes that group g notified.
    fn mark(&self, g: usize) {
        if let Some(f) = self.fired.borrow_mut().get_mut(g) {
            *f = true;
        }
    }

    /// Every uplink visible now in the groups that notified since the last call, or in every
    /// group when none did (a wait that timed out: notifications can be lost, iceoryx2 #925),
    /// with the group it came on. Each group's subscriber looks through all its publishers on
    /// every receive, so the groups without news are left alone.
    fn receive<'b>(
        &self,
        out: &'b mut Vec<(usize, Uplink)>,
    ) -> Result<&'b [(usize, Uplink)], ProcessError> {
        out.clear();
        let mut fired = self.fired.borrow_mut();
        let all = !fired.iter().any(|&f| f);
        for (g, sub) in &self.subs {
            if !(all || fired.get(*g).copied().unwrap_or(true)) {
                continue;
            }
            while let Some(u) = sub.receive().map_err(port("receiving input"))? {
                out.push((*g, *u.payload()));
            }
        }
        fired.iter_mut().for_each(|f| *f = false);
        Ok(out)
    }
}

/// How many nodes have a service open (at least this one).
fn nodes<P: PortFactory<Service = ipc::Service>>(service: &P) -> usize {
    let mut n = 0;
    let _ = service.nodes(|_| {
        n += 1;
        CallbackProgression::Continue
    });
    n.max(1)
}

fn port<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> ProcessError + '_ {
    move |e| ProcessError::Ipc(shm::port_error(what)(e))
}

fn seconds(field: &'static str, value: f64) -> Result<Duration, ProcessError> {
    if value.is_finite() && value >= 0.0 {
        Ok(Duration::from_secs_f64(value))
    } else {
        Err(ProcessError::Duration { field, value })
    }
}

/// Runs the world of one run until its last tick; writes `<out>/outcome.bin` and the CSVs.
/// The world owns the run: once every agent has let go after the last tick, it removes the
/// run's shared memory.
pub fn run(args: &WorldArgs) -> Result<WorldExit, ProcessError> {
    let run = RunId::new(&args.run_id)?;
    let result = run_until_done(args, &run);
    RunEntry::unregister(run.as_str());
    let (exit, released) = result?;
    if released {
        let removed = run.remove_leftovers();
        tracing::debug!(run = %run, removed, "removed the run's shared memory");
    }
    Ok(exit)
}

/// The run; true when every agent had disconnected at the end.
fn run_until_done(args: &WorldArgs, run: &RunId) -> Result<(WorldExit, bool), ProcessError> {
    let began = Instant::now();
    let startup_timeout = seconds("startup-timeout", args.startup_timeout)?;
    let tick_timeout = seconds("tick-timeout", args.tick_timeout)?;
    let hold = seconds("hold-start", args.hold_start)?;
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
    let (state, alpha, notifier) = (&ports.state, &ports.alpha, &ports.notifier);
    let inputs = Inputs::new(&services)?;
    let mut uplinks: Vec<(usize, Uplink)> = Vec::with_capacity(n);
    let listener = services
        .input_event
        .listener_builder()
        .create()
        .map_err(port("input listener"))?;
    let control = services
        .control()?
        .listener_builder()
        .create()
        .map_err(port("control listener"))?;
    let waitset = shm::waitset()?;
    let guard = waitset
        .attach_notification(&listener)
        .map_err(port("attaching listener"))?;
    let control_guard = waitset
        .attach_notification(&control)
        .map_err(port("attaching control listener"))?;
    let resumed = std::cell::Cell::new(false);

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

    // Sleeps until an agent (or the control event) notifies or `timeout` passes; false on SIGINT/SIGTERM.
    let wait = |timeout: Duration| -> Result<bool, ProcessError> {
        let r = waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&guard) {
                        let _ = listener.try_wait(|e| inputs.mark(e.id.as_value()));
                    }
                    if id.has_event_from(&control_guard) {
                        let _ = control.try_wait(|_| {});
                        resumed.set(true);
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(port("waiting for agents"))?;
        // Other signals (a stop and continue, a debugger attaching) only cut a wait short.
        Ok(!matches!(r, WaitSetRunResult::TerminationRequest))
    };

    // Start-up: every agent announces itself. Hellos of another scenario or protocol are
    // refused (the agent sees the same mismatch in the snapshot and exits).
    let started = Instant::now();
    let mut gate = Gate::new(n, hash);
    while gate.pids.iter().any(|p| p.is_none()) {
        for &(g, u) in inputs.receive(&mut uplinks)? {
            gate.admit(g, &u, &mut world);
        }
        if gate.pids.iter().all(Option::is_some) {
            break;
        }
        let left = startup_timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(ProcessError::MissingAgents {
                waited: started.elapsed().as_secs_f64(),
                robots: n,
                missing: (0..n).filter(|&i| gate.pids[i].is_none()).collect(),
            });
        }
        // Short naps: an agent that announced itself before this listener existed notified no one.
        if !wait(left.min(Duration::from_millis(50)))? {
            return Ok((WorldExit::Stopped, false));
        }
    }
    gate.joining.iter_mut().for_each(|j| *j = false);
    for (i, pid) in gate.pids.iter().enumerate() {
        world.set_owner(i, pid.unwrap_or(0));
    }
    tracing::info!(robots = n, run = %run, secs = started.elapsed().as_secs_f64(), "all agents connected");
    let held = Instant::now();
    while held.elapsed() < hold || (args.pause_at_start && !resumed.get()) {
        let nap = match hold.saturating_sub(held.elapsed()) {
            left if !left.is_zero() => left,
            _ => Duration::from_secs(3600),
        };
        if !wait(nap)? {
            return Ok((WorldExit::Stopped, false));
        }
        for &(g, u) in inputs.receive(&mut uplinks)? {
            gate.admit(g, &u, &mut world);
        }
        gate.joining.iter_mut().for_each(|j| *j = false);
    }
    let rate = match (args.sync, args.rate) {
        (Sync::Lockstep, _) => None,
        (_, None) => Some(1.0 / scenario.dt),
        (_, Some(r)) if r.is_finite() && r > 0.0 => Some(r),
        (_, Some(r)) => {
            return Err(ProcessError::Duration {
                field: "rate",
                value: r,
            });
        }
    };
    let due = |k: u64| rate.map(|r| Duration::from_secs_f64(k as f64 / r));
    let period = rate.map_or(Duration::ZERO, |r| Duration::from_secs_f64(1.0 / r));
    let clock = Instant::now();
    world.set_startup(began.elapsed().as_secs_f64());

    let mut slots: Vec<Option<ControlInput>> = vec![None; n];
    let mut held_input: Vec<Option<ControlInput>> = vec![None; n];
    let mut misses_in_row = vec![0u32; n];
    let mut late = vec![false; n];
    let mut late_broadcast: Vec<Option<ScaleBroadcast>> = vec![None; n];
    let mut history: std::collections::VecDeque<(u64, protocol::Scales)> = Default::default();
    let mut latency = LatencyHistogram::default();
    // By host too when some robots run on other hosts (a run's hosts are fixed at start-up).
    let remote = gate.hosts.iter().any(|&h| h != 0);
    let mut by_host: std::collections::BTreeMap<u32, LatencyHistogram> = Default::default();
    let mut received: Vec<ControlInput> = Vec::with_capacity(n);
    let mut relay: Vec<ScaleBroadcast> = Vec::new();
    let mut next_relay: Vec<ScaleBroadcast> = Vec::new();
    let mut stopped = false;
    // The mean time the last ticks took per input, from the snapshot to the last input.
    let mut per_input = Duration::ZERO;
    'ticks: loop {
        let k = world.tick();
        let done = world.is_done();
        for i in 0..n {
            if std::mem::take(&mut gate.joining[i]) {
                let pid = gate.pids[i].unwrap_or(0);
                tracing::warn!(robot = i, pid, tick = k, "robot back up");
                world.set_owner(i, pid);
                world.set_up(i, true, format!("process pid {pid} rejoined"));
                held_input[i] = None;
                misses_in_row[i] = 0;
            }
        }
        if let Some(due) = due(k) {
            if args.sync == Sync::Realtime && clock.elapsed() > due + period {
                world.faults_mut().world_overruns += 1;
            }
            while clock.elapsed() < due {
                if !wait(due.saturating_sub(clock.elapsed()))? {
                    stopped = true;
                    break 'ticks;
                }
            }
        }
        let mut attempt = 0u32;
        // Issue tick k; again (attempt + 1) whenever a robot is found down while collecting,
        // so that no edge is driven from one end only.
        'issue: loop {
            if !relay.is_empty() {
                let mut batch = alpha
                    .loan_slice_uninit(relay.len())
                    .map_err(port("loaning α relay"))?;
                *batch.user_header_mut() = AlphaHeader {
                    effective_tick: k,
                    count: relay.len() as u32,
                    reserved: 0,
                };
                batch
                    .write_from_slice(&relay)
                    .send()
                    .map_err(port("sending α relay"))?;
            }
            ports
                .send_near(world.near(), k, attempt)
                .map_err(ProcessError::Ipc)?;
            let mut sample = state
                .loan_slice_uninit(n)
                .map_err(port("loaning snapshot"))?;
            *sample.user_header_mut() = SnapshotHeader {
                protocol_version: shm::PROTOCOL_VERSION,
                flags: if done { SnapshotHeader::DONE } else { 0 },
                tick: k,
                t: world.time(),
                scenario_hash: hash,
                robots: n as u32,
                broadcasts: relay.len() as u32,
                attempt,
                down: world.up().iter().filter(|&&u| !u).count() as u32,
            };
            {
                let mut entries = world.entries();
                sample
                    .write_from_fn(|_| entries.next().expect("one entry per robot"))
                    .send()
                    .map_err(port("sending snapshot"))?;
            }
            notifier.notify().map_err(port("notifying agents"))?;
            if done {
                break 'ticks;
            }

            // Collect every live agent's input for tick k.
            slots.iter_mut().for_each(|s| *s = None);
            next_relay.clear();
            let need = world.up().iter().filter(|&&u| u).count();
            let mut have = 0;
            let asked = Instant::now();
            let mut swept = asked;
            // An input is due by the next tick, and never sooner than one period after its
            // snapshot: when the world itself ran late, it catches up without blaming the agents.
            let mut deadline = due(k + 1)
                .filter(|_| args.sync == Sync::Realtime)
                .map(|d| (clock + d).max(asked + period));
            let mut stalled = false;
            loop {
                for &(g, u) in inputs.receive(&mut uplinks)? {
                    let Some(robot) = gate.admit(g, &u, &mut world) else {
                        continue;
                    };
                    if u.kind != Uplink::INPUT || !world.up()[robot] {
                        continue;
                    }
                    match gate.timing(&u, k, attempt, args.sync == Sync::Realtime) {
                        Timing::Current => {}
                        Timing::Earlier => {
                            // Real time: a late robot's broadcast is applied when it arrives.
                            if args.sync == Sync::Realtime && u.input.tick < k {
                                late_broadcast[robot] = u.broadcast();
                            }
                            continue;
                        }
                        Timing::Invalid(reason) => {
                            gate.reject(&mut world, &u, reason);
                            continue;
                        }
                    }
                    let slot = &mut slots[robot];
                    if slot.is_none() {
                        have += 1;
                        next_relay.extend(u.broadcast());
                        let us = asked.elapsed().as_secs_f64() * 1e6;
                        latency.record(us);
                        if remote {
                            by_host.entry(gate.hosts[robot]).or_default().record(us);
                        }
                    }
                    *slot = Some(u.input);
                }
                // A restarted process announced itself while its robot still counted as up: its
                // old process is gone.
                let restarted: Vec<usize> = (0..n)
                    .filter(|&i| gate.joining[i] && world.up()[i])
                    .collect();
                if !restarted.is_empty() {
                    run.sweep_nodes();
                    for &i in &restarted {
                        world.set_up(i, false, "process restarted before its death was seen");
                    }
                    attempt += 1;
                    continue 'issue;
                }
                if have == need {
                    if need > 0 {
                        let t = asked.elapsed() / need as u32;
                        per_input = (per_input * 7 + t) / 8;
                    }
                    break;
                }
                let now = Instant::now();
                if now.duration_since(swept) >= LIVENESS {
                    swept = now;
                    // One signal-0 per missing robot to its accepted process; the run's node
                    // records are read (N files) only once a process is found gone, to remove
                    // its stale ports.
                    let dead: Vec<usize> = (0..n)
                        .filter(|&i| world.up()[i] && slots[i].is_none() && !gate.runs(i))
                        .collect();
                    if !dead.is_empty() {
                        run.sweep_nodes();
                        for &i in &dead {
                            let silent = gate.heard[i].elapsed().as_secs_f64() * 1e3;
                            tracing::warn!(
                                robot = i,
                                tick = k,
                                silent_ms = silent,
                                "agent process dead: robot down"
                            );
                            let why = match gate.hosts[i] {
                                0 => format!("process dead, last heard {silent:.0} ms before"),
                                h => format!(
                                    "host {h} lost the process or went silent, last heard {silent:.0} ms before"
                                ),
                            };
                            world.set_up(i, false, why);
                        }
                        attempt += 1;
                        continue 'issue;
                    }
                }
                if let Some(deadline) = deadline
                    && now >= deadline
                {
                    // Real time: a late robot's last input is held for this tick (zero-order
                    // hold); after max_misses in a row it counts as dead.
                    for i in 0..n {
                        if world.up()[i] && slots[i].is_none() {
                            late[i] = true;
                        }
                    }
                    break;
                }
                let left = match deadline {
                    Some(d) => d.saturating_duration_since(now),
                    None => {
                        let left = tick_timeout.saturating_sub(asked.elapsed());
                        if left.is_zero() {
                            return Err(ProcessError::InputTimeout {
                                tick: k,
                                waited: asked.elapsed().as_secs_f64(),
                                missing: (0..n)
                                    .filter(|&i| world.up()[i] && slots[i].is_none())
                                    .collect(),
                            });
                        }
                        left
                    }
                };
                // While many inputs are still to come, sleep for about half the time they take
                // (as the last ticks went) instead of waking on every agent's notification: each
                // wake costs the world a context switch and a drain, on the cores the agents need.
                let linger = (per_input * (need - have) as u32 / 2)
                    .min(LINGER_MAX)
                    .min(left);
                // Not in real time, where the input latency is a measured figure.
                if deadline.is_none() && linger >= LINGER_MIN {
                    std::thread::sleep(linger);
                    if !wait(Duration::ZERO)? {
                        stopped = true;
                        break 'ticks;
                    }
                    continue;
                }
                // Notifications travel over unix datagram sockets and can be dropped when a buffer
                // is full (iceoryx2 #925): wake at least every 20 ms to look for inputs anyway.
                let nap = left.min(Duration::from_millis(20));
                let napped = Instant::now();
                if !wait(nap)? {
                    stopped = true;
                    break 'ticks;
                }
                // The world itself was not running (the machine stalled it): the agents were
                // stalled alike, so the deadline moves by what the world overslept.
                let overslept = napped.elapsed().saturating_sub(nap);
                if let Some(d) = deadline.as_mut()
                    && overslept > STALL
                {
                    *d += overslept;
                    if !std::mem::replace(&mut stalled, true) {
                        world.faults_mut().world_stalls += 1;
                    }
                }
            }
            break;
        }
        received.clear();
        if args.sync == Sync::Realtime {
            history.push_back((k, world.scales().clone()));
            while history.len() > args.max_misses as usize + 2 {
                history.pop_front();
            }
        }
        for i in 0..n {
            let input = match slots[i] {
                Some(input) => {
                    late_broadcast[i] = None;
                    misses_in_row[i] = 0;
                    held_input[i] = Some(input);
                    input
                }
                None if late[i] => {
                    *world.faults_mut().deadline_misses.entry(i).or_default() += 1;
                    misses_in_row[i] += 1;
                    let computed_at = held_input[i].map_or(k, |h| h.tick);
                    let mismatched = scale_mismatch(&world, &history, i, computed_at);
                    world.faults_mut().scale_mismatch_edge_ticks += mismatched;
                    if let Some(b) = late_broadcast[i].take() {
                        world.faults_mut().late_broadcasts += 1;
                        next_relay.push(ScaleBroadcast {
                            effective_tick: k + 1,
                            ..b
                        });
                    }
                    ControlInput {
                        tick: k,
                        robot: i as u32,
                        ..held_input[i].unwrap_or_default()
                    }
                }
                None => ControlInput {
                    tick: k,
                    robot: i as u32,
                    ..ControlInput::default()
                },
            };
            received.push(input);
        }
        next_relay.sort_by_key(|b| b.sender);
        world.advance(&received, &next_relay)?;
        std::mem::swap(&mut relay, &mut next_relay);
        for i in 0..n {
            late[i] = false;
            if misses_in_row[i] >= args.max_misses && world.up()[i] {
                tracing::warn!(
                    robot = i,
                    tick = k + 1,
                    misses = misses_in_row[i],
                    "agent too late: robot down"
                );
                world.set_up(
                    i,
                    false,
                    format!("{} deadlines missed in a row", misses_in_row[i]),
                );
                gate.expel(i);
            }
        }
    }

    world.faults_mut().input_latency = latency.summary();
    if remote {
        world.faults_mut().input_latency_by_host = by_host
            .iter()
            .filter_map(|(&h, l)| Some((h, l.summary()?)))
            .collect();
    }
    let outcome = world.finish()?;
    if let Some(dir) = &args.out {
        outcome.write(&dir.join("outcome.bin"))?;
    }
    if stopped {
        tracing::warn!(run = %run, ticks = outcome.summary.ticks, "stopped by a signal; incomplete outcome written");
        return Ok((WorldExit::Stopped, false));
    }
    tracing::info!(run = %run, ticks = outcome.summary.ticks, "run finished");
    // Agents exit on the last snapshot; the world lets go last, so that it removes the services.
    let deadline = Instant::now() + Duration::from_secs(5);
    // Nodes other than this one on the run's services.
    let others = || {
        [
            nodes(&services.state),
            nodes(&services.near),
            nodes(&services.alpha),
            nodes(&services.state_event),
            nodes(&services.input_event),
        ]
        .into_iter()
        .chain(services.inputs().map(|(_, s)| nodes(s)))
        .map(|k| k - 1)
        .sum::<usize>()
    };
    while others() > 0 && Instant::now() < deadline {
        if !wait(Duration::from_millis(10))? {
            break;
        }
        run.sweep_nodes();
    }
    Ok((WorldExit::Finished(Box::new(outcome)), others() == 0))
}

/// Edges of robot i whose scale at tick `then` (when its held input was computed) differs from
/// the scale in effect now: on these, the two ends act on different scales this tick.
fn scale_mismatch(
    world: &World,
    history: &std::collections::VecDeque<(u64, protocol::Scales)>,
    i: usize,
    then: u64,
) -> u64 {
    let a0 = world.scenario().alpha_0;
    let old = history.iter().find(|(t, _)| *t == then).map(|(_, s)| s);
    world
        .edges()
        .iter()
        .filter(|e| e.i as usize == i || e.j as usize == i)
        .filter(|e| {
            let (a, b) = (e.i as usize, e.j as usize);
            let now = world.scales().edge(a, b, a0);
            old.is_none_or(|o| o.edge(a, b, a0) != now)
        })
        .count() as u64
}

/// Oversleeping a wait by more than this means the machine stalled the world (real time).
const STALL: Duration = Duration::from_millis(2);

/// How often the world looks for dead agents while an input is missing.
const LIVENESS: Duration = Duration::from_millis(50);

/// Where an input stands against the tick being collected.
enum Timing {
    Current,
    /// For an earlier attempt or tick: superseded, dropped without a word.
    Earlier,
    Invalid(&'static str),
}

/// Who may speak for each robot: the process (pid) whose hello the world accepted.
struct Gate {
    hash: u64,
    pids: Vec<Option<u32>>,
    /// The host of each accepted process (0: the world's, where its pid can be checked).
    hosts: Vec<u32>,
    /// The bridge of a robot's host said its process is gone.
    gone: Vec<bool>,
    /// The process of a robot taken down for lateness.
    expelled: Vec<Option<u32>>,
    /// A process announced itself for a robot after start-up (a restart).
    joining: Vec<bool>,
    heard: Vec<Instant>,
    warned: std::collections::HashSet<(u32, u32, &'static str)>,
}

impl Gate {
    fn new(n: usize, hash: u64) -> Self {
        Self {
            hash,
            pids: vec![None; n],
            hosts: vec![0; n],
            gone: vec![false; n],
            expelled: vec![None; n],
            joining: vec![false; n],
            heard: vec![Instant::now(); n],
            warned: Default::default(),
        }
    }

    /// Counts and logs an invalid message, once per sender and reason in the log.
    fn reject(&mut self, world: &mut World, u: &Uplink, reason: &'static str) {
        world.faults_mut().reject(u.robot, u.pid, reason);
        if self.warned.insert((u.robot, u.pid, reason)) {
            tracing::warn!(robot = u.robot, pid = u.pid, reason, "message refused");
        }
    }

    /// Forgets the process of a robot taken down, so that only a new hello brings it back.
    fn expel(&mut self, robot: usize) {
        self.expelled[robot] = self.pids[robot].take();
    }

    /// Validates a message and its sender; the robot it speaks for, None when refused.
    fn admit(&mut self, group: usize, u: &Uplink, world: &mut World) -> Option<usize> {
        let n = self.pids.len();
        if u.protocol_version != shm::PROTOCOL_VERSION {
            self.reject(world, u, "another protocol version");
            return None;
        }
        if u.scenario_hash != self.hash {
            self.reject(world, u, "another scenario (hash)");
            return None;
        }
        let robot = u.robot as usize;
        if robot >= n {
            self.reject(world, u, "robot id out of range");
            return None;
        }
        if shm::input_group(robot) != group {
            self.reject(world, u, "sent on another robot group's input service");
            return None;
        }
        let i = &u.input;
        let finite =
            i.u.iter()
                .chain([
                    &i.s_norm, &i.d_norm, &i.tank, &i.paid, &i.refused, &i.filled,
                ])
                .all(|x| x.is_finite());
        let b = &u.broadcast;
        let scale_ok = u.has_broadcast == 0
            || (b.alpha.is_finite() && b.alpha > 0.0 && b.gamma.is_finite() && b.gamma > 0.0);
        if !finite || !scale_ok {
            self.reject(world, u, "non-finite or non-positive number");
            return None;
        }
        if u.kind == Uplink::HELLO {
            match self.pids[robot] {
                Some(p) if p == u.pid && self.hosts[robot] == u.host => {}
                // Another process claims a robot whose process still lives: refused.
                Some(_) if self.lives(robot) => {
                    self.reject(world, u, "robot already run by a live process");
                    return None;
                }
                _ => {
                    self.pids[robot] = Some(u.pid);
                    self.hosts[robot] = u.host;
                    self.gone[robot] = false;
                    self.joining[robot] = true;
                }
            }
            self.heard[robot] = Instant::now();
            return Some(robot);
        }
        if u.kind == Uplink::GONE {
            // Only about a process of another host, and only about the one the world accepted.
            if u.host != 0 && self.pids[robot] == Some(u.pid) && self.hosts[robot] == u.host {
                self.gone[robot] = true;
            } else if u.host == 0 {
                self.reject(world, u, "gone for a process of the world's host");
            }
            return None;
        }
        if u.kind != Uplink::INPUT {
            self.reject(world, u, "unknown message kind");
            return None;
        }
        match self.pids[robot] {
            // A robot taken down for lateness: its process's inputs no longer count.
            None if self.expelled[robot] == Some(u.pid) => return None,
            None => {
                self.reject(world, u, "not the robot's process");
                return None;
            }
            Some(p) if p != u.pid || self.hosts[robot] != u.host => {
                self.reject(world, u, "not the robot's process");
                return None;
            }
            Some(_) => {}
        }
        if u.input.robot != u.robot || (u.has_broadcast != 0 && u.broadcast.sender != u.robot) {
            self.reject(world, u, "robot id inconsistent");
            return None;
        }
        self.heard[robot] = Instant::now();
        Some(robot)
    }

    /// Whether the accepted process of `robot` may still run: on the world's host, whether it
    /// exists; on another host, until its bridge says it is gone.
    fn lives(&self, robot: usize) -> bool {
        match self.pids[robot] {
            Some(p) if self.hosts[robot] == 0 => process_alive(p),
            Some(_) => !self.gone[robot],
            None => false,
        }
    }

    /// As [`Gate::lives`], and on the world's host not a zombie either.
    fn runs(&self, robot: usize) -> bool {
        match self.pids[robot] {
            Some(p) if self.hosts[robot] == 0 => process_running(p),
            _ => self.lives(robot),
        }
    }

    fn timing(&self, u: &Uplink, k: u64, attempt: u32, realtime: bool) -> Timing {
        let t = u.input.tick;
        if t > k {
            Timing::Invalid("input for a future tick")
        } else if t == k && u.attempt == attempt {
            if u.has_broadcast != 0 && u.broadcast.effective_tick != k + 1 {
                Timing::Invalid("broadcast for another tick")
            } else {
                Timing::Current
            }
        } else if t == k && u.attempt < attempt {
            Timing::Earlier
        } else if t == k {
            Timing::Invalid("input for an attempt not issued")
        } else if realtime || t + 1 == k {
            // A late input (real time), or one of the tick just before a retry.
            Timing::Earlier
        } else {
            Timing::Invalid("stale tick")
        }
    }
}

/// Whether a process with this pid exists on this host.
/// Whether process `pid` runs: it exists and is not a zombie waiting to be reaped.
fn process_running(pid: u32) -> bool {
    if !process_alive(pid) {
        return false;
    }
    // /proc/<pid>/stat: "pid (comm) S ...", the state after the last ')'.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|t| {
            let state = t.rsplit_once(')')?.1.trim_start().chars().next()?;
            Some(!matches!(state, 'Z' | 'X'))
        })
        .unwrap_or(true)
}

fn process_alive(pid: u32) -> bool {
    match nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), None) {
        Ok(()) => true,
        Err(e) => e == nix::errno::Errno::EPERM,
    }
}
