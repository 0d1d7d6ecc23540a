//! The world as its own process: the clock, the physics and the simulated sensors of a run whose
//! agents are separate processes. Lock-step: each tick it publishes the α relay and the snapshot,
//! notifies, sleeps in a WaitSet until every agent's input of that tick is in, and advances.

use crate::{ModeOutcome, Recorder, World, WorldError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::waitset::WaitSetRunResult;
use protocol::shm::{
    self, AlphaHeader, IpcError, RunEntry, RunId, Services, SnapshotEntry, SnapshotHeader, Uplink,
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
    /// lockstep: as fast as the agents answer; realtime: also pace ticks on the wall clock.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub sync: Sync,
    /// Ticks per wall-clock second with --sync realtime (default 1/dt: simulated time runs at real speed).
    #[arg(long)]
    pub rate: Option<f64>,
}

/// How ticks are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sync {
    /// Each tick as soon as every agent's input for the previous one is in.
    Lockstep,
    /// Lock-step, and tick k no earlier than k / rate seconds after tick 0.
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
    #[error("agent {robot} (pid {pid}) speaks protocol version {theirs}, this world {ours}")]
    Version {
        robot: u32,
        pid: u32,
        theirs: u32,
        ours: u32,
    },
    #[error(
        "agent {robot} (pid {pid}) runs another scenario (hash {theirs:016x}, this world {ours:016x})"
    )]
    ScenarioMismatch {
        robot: u32,
        pid: u32,
        theirs: u64,
        ours: u64,
    },
    #[error("an agent claims robot {robot}, but the run has {robots} robots")]
    NoSuchRobot { robot: u32, robots: usize },
    #[error("tick {tick}: robot {robot} sent an input for tick {got}")]
    WrongTick { tick: u64, robot: u32, got: u64 },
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
    let startup_timeout = seconds("startup-timeout", args.startup_timeout)?;
    let tick_timeout = seconds("tick-timeout", args.tick_timeout)?;
    let hold = seconds("hold-start", args.hold_start)?;
    let scenario = args.scenario.build().map_err(WorldError::from)?;
    let n = scenario.robots;
    let hash = scenario.hash();
    let mut world = World::new(&scenario, args.mode)?;
    if let Some(dir) = &args.out {
        world = world.with_recorder(Recorder::create(
            dir,
            args.record_every,
            &scenario,
            args.mode,
        )?);
    }

    let node = run.node("world", true)?;
    let services = Services::open(&node, run, n)?;
    let shm::WorldPorts {
        state,
        alpha,
        notifier,
    } = services.world_ports(n)?;
    let inputs = services
        .input
        .subscriber_builder()
        .create()
        .map_err(port("input subscriber"))?;
    let listener = services
        .input_event
        .listener_builder()
        .create()
        .map_err(port("input listener"))?;
    let control = services
        .control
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
                        let _ = listener.try_wait(|_| {});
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
        Ok(!matches!(
            r,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ))
    };
    let check = |u: &Uplink| -> Result<(), ProcessError> {
        if u.protocol_version != shm::PROTOCOL_VERSION {
            return Err(ProcessError::Version {
                robot: u.robot,
                pid: u.pid,
                theirs: u.protocol_version,
                ours: shm::PROTOCOL_VERSION,
            });
        }
        if u.scenario_hash != hash {
            return Err(ProcessError::ScenarioMismatch {
                robot: u.robot,
                pid: u.pid,
                theirs: u.scenario_hash,
                ours: hash,
            });
        }
        if u.robot as usize >= n {
            return Err(ProcessError::NoSuchRobot {
                robot: u.robot,
                robots: n,
            });
        }
        Ok(())
    };

    // Start-up: every agent announces itself.
    let started = Instant::now();
    let mut connected = vec![false; n];
    let mut count = 0;
    while count < n {
        while let Some(u) = inputs.receive().map_err(port("receiving hello"))? {
            check(&u)?;
            if u.kind == Uplink::HELLO && !connected[u.robot as usize] {
                connected[u.robot as usize] = true;
                count += 1;
            }
        }
        if count == n {
            break;
        }
        let left = startup_timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(ProcessError::MissingAgents {
                waited: started.elapsed().as_secs_f64(),
                robots: n,
                missing: (0..n).filter(|&i| !connected[i]).collect(),
            });
        }
        // Short naps: an agent that announced itself before this listener existed notified no one.
        if !wait(left.min(Duration::from_millis(50)))? {
            return Ok((WorldExit::Stopped, false));
        }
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
        while inputs.receive().map_err(port("draining"))?.is_some() {}
    }
    let rate = match (args.sync, args.rate) {
        (Sync::Lockstep, _) => None,
        (Sync::Realtime, None) => Some(1.0 / scenario.dt),
        (Sync::Realtime, Some(r)) if r.is_finite() && r > 0.0 => Some(r),
        (Sync::Realtime, Some(r)) => {
            return Err(ProcessError::Duration {
                field: "rate",
                value: r,
            });
        }
    };
    let clock = Instant::now();

    let mut slots: Vec<Option<ControlInput>> = vec![None; n];
    let mut received: Vec<ControlInput> = Vec::with_capacity(n);
    let mut relay: Vec<ScaleBroadcast> = Vec::new();
    let mut next_relay: Vec<ScaleBroadcast> = Vec::new();
    loop {
        let k = world.tick();
        let done = world.is_done();
        if let Some(rate) = rate {
            let due = Duration::from_secs_f64(k as f64 / rate);
            while clock.elapsed() < due {
                if !wait(due.saturating_sub(clock.elapsed()))? {
                    return Ok((WorldExit::Stopped, false));
                }
            }
        }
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
        };
        let (states, sensed) = (world.states(), world.sensed());
        sample
            .write_from_fn(|j| SnapshotEntry {
                state: states[j],
                sensed: sensed[j],
            })
            .send()
            .map_err(port("sending snapshot"))?;
        notifier.notify().map_err(port("notifying agents"))?;
        if done {
            break;
        }

        // Collect every agent's input for tick k.
        slots.iter_mut().for_each(|s| *s = None);
        next_relay.clear();
        let mut have = 0;
        let asked = Instant::now();
        loop {
            while let Some(u) = inputs.receive().map_err(port("receiving input"))? {
                check(&u)?;
                if u.kind != Uplink::INPUT {
                    continue;
                }
                if u.input.tick != k {
                    return Err(ProcessError::WrongTick {
                        tick: k,
                        robot: u.robot,
                        got: u.input.tick,
                    });
                }
                let slot = &mut slots[u.robot as usize];
                if slot.is_none() {
                    have += 1;
                    next_relay.extend(u.broadcast());
                }
                *slot = Some(u.input);
            }
            if have == n {
                break;
            }
            let left = tick_timeout.saturating_sub(asked.elapsed());
            if left.is_zero() {
                return Err(ProcessError::InputTimeout {
                    tick: k,
                    waited: asked.elapsed().as_secs_f64(),
                    missing: (0..n).filter(|&i| slots[i].is_none()).collect(),
                });
            }
            // Notifications travel over unix datagram sockets and can be dropped when a buffer
            // is full (iceoryx2 #925): wake at least every 20 ms to look for inputs anyway.
            if !wait(left.min(Duration::from_millis(20)))? {
                return Ok((WorldExit::Stopped, false));
            }
        }
        received.clear();
        received.extend(slots.iter().map(|s| s.expect("every slot is filled")));
        next_relay.sort_by_key(|b| b.sender);
        world.advance(&received, &next_relay)?;
        std::mem::swap(&mut relay, &mut next_relay);
    }

    let outcome = world.finish()?;
    if let Some(dir) = &args.out {
        outcome.write(&dir.join("outcome.bin"))?;
    }
    tracing::info!(run = %run, ticks = outcome.summary.ticks, "run finished");
    // Agents exit on the last snapshot; the world lets go last, so that it removes the services.
    let deadline = Instant::now() + Duration::from_secs(5);
    let others = || {
        nodes(&services.state)
            + nodes(&services.alpha)
            + nodes(&services.input)
            + nodes(&services.state_event)
            + nodes(&services.input_event)
            - 5
    };
    while others() > 0 && Instant::now() < deadline {
        if !wait(Duration::from_millis(10))? {
            break;
        }
    }
    Ok((WorldExit::Finished(Box::new(outcome)), others() == 0))
}
