//! `launch replay DIR --publish`: a recording re-published on the topics of a new run, at the
//! recorded rate, so that inspectors (`launch topics`, the Python example) work on a replay.

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use protocol::shm::{
    self, AlphaHeader, IpcError, RunEntry, RunId, Services, SnapshotHeader, Uplink,
};
use std::time::Duration;

/// Why a re-publication stopped.
#[derive(Debug, thiserror::Error)]
pub enum RepublishError {
    #[error(transparent)]
    RunLog(#[from] world::runlog::RunLogError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Wake(#[from] protocol::wake::WakeError),
    #[error(transparent)]
    World(#[from] world::WorldError),
    #[error("invalid --rate {0}: must be a positive number of ticks per second")]
    Rate(f64),
    #[error("run id {0} is in use by a live run")]
    InUse(String),
    #[error("registering the run")]
    Io(#[from] std::io::Error),
}

fn port<E: std::error::Error + Send + Sync + 'static>(
    what: &str,
) -> impl FnOnce(E) -> RepublishError + '_ {
    move |e| RepublishError::Ipc(shm::port_error(what)(e))
}

/// Re-publishes every tick of `log` as run `run`; returns the number of ticks published.
pub fn republish(
    log: &std::path::Path,
    run: &RunId,
    rate: Option<f64>,
) -> Result<u64, RepublishError> {
    let header = world::runlog::RunLogReader::open(log)?.header;
    let rate = rate.unwrap_or(1.0 / header.scenario.dt);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(RepublishError::Rate(rate));
    }
    if run.live_nodes() > 0 {
        return Err(RepublishError::InUse(run.to_string()));
    }
    run.remove_leftovers();
    let published = publish(log, run, &header, rate);
    // The ports are gone with `publish`: nothing of the run is left, published or not.
    RunEntry::unregister(run.as_str());
    run.remove_leftovers();
    published
}

/// Opens the run's services as its world would, registers the run, and sends every tick of
/// `log` at `rate` ticks per second until its end or a signal.
fn publish(
    log: &std::path::Path,
    run: &RunId,
    header: &world::runlog::Header,
    rate: f64,
) -> Result<u64, RepublishError> {
    let s = &header.scenario;
    let (n, hash) = (s.robots, s.hash());
    let node = run.node("world", true)?;
    let services = Services::open(&node, run, n)?;
    // Room for twice the first tick's neighbour lists, as the world has.
    let first = world::World::new(s, header.mode)?.near().word_count();
    let ports = services.world_ports(n, 2 * first)?;
    let input: Vec<_> = services
        .inputs()
        .map(|(_, g)| g.publisher_builder().max_loaned_samples(4).create())
        .collect::<Result<_, _>>()
        .map_err(port("input publisher"))?;
    let bell = protocol::wake::Bell::open_or_create(run)?;
    RunEntry::for_this_world(run, header.mode.as_str(), n, None, hash).register()?;
    let waitset = shm::waitset()?;
    let _timer = waitset
        .attach_interval(Duration::from_secs_f64(1.0 / rate))
        .map_err(port("timer"))?;
    let sender = Tick {
        ports: &ports,
        inputs: &input,
        bell: &bell,
        hash,
        n,
    };
    let mut count = 0u64;
    let mut relay: Vec<protocol::ScaleBroadcast> = Vec::new();
    let mut stop: Option<RepublishError> = None;
    // A signal ends the replay early: the observer says so here, and stops the reading.
    let mut signalled = false;
    let result =
        world::runlog::replay_observed(log, &crate::inprocess::ReferenceLaw, |w, frame| {
            if !next_tick(&waitset)? {
                signalled = true;
                return Err(std::io::Error::new(
                    std::io::ErrorKind::Interrupted,
                    "stopped by a signal",
                ));
            }
            if let Err(e) = sender.send(w, frame, &relay) {
                stop = Some(e);
                return Err(std::io::Error::other("publishing failed"));
            }
            relay = frame.broadcasts.clone();
            count += 1;
            Ok(())
        });
    match (stop, result) {
        (Some(e), _) => Err(e),
        (None, Ok(_)) => Ok(count),
        (None, Err(world::runlog::RunLogError::Io { .. })) if signalled => Ok(count),
        (None, Err(e)) => Err(e.into()),
    }
}

/// Waits for the rate's next tick: false when a signal asks the replay to stop.
fn next_tick(waitset: &WaitSet<ipc::Service>) -> std::io::Result<bool> {
    let r = waitset
        .wait_and_process_once(|_| CallbackProgression::Continue)
        .map_err(std::io::Error::other)?;
    Ok(!matches!(
        r,
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
    ))
}

/// What one re-published tick is sent through.
struct Tick<'a> {
    ports: &'a shm::WorldPorts,
    inputs: &'a [shm::InputPublisher],
    bell: &'a protocol::wake::Bell,
    hash: u64,
    n: usize,
}

impl Tick<'_> {
    /// Sends the relay, the neighbour lists and the snapshot of tick k as the world would, then
    /// the recorded inputs, and rings once for both.
    fn send(
        &self,
        w: &world::World,
        frame: &world::runlog::TickFrame,
        relay: &[protocol::ScaleBroadcast],
    ) -> Result<(), RepublishError> {
        let ports = self.ports;
        if !relay.is_empty() {
            let mut b = ports
                .alpha
                .loan_slice_uninit(relay.len())
                .map_err(port("loan"))?;
            *b.user_header_mut() = AlphaHeader {
                effective_tick: frame.tick,
                count: relay.len() as u32,
                reserved: 0,
            };
            b.write_from_slice(relay).send().map_err(port("send"))?;
        }
        ports.send_near(w.near(), frame.tick, 0)?;
        let mut snap = ports
            .state
            .loan_slice_uninit(self.n)
            .map_err(port("loan"))?;
        *snap.user_header_mut() = SnapshotHeader {
            protocol_version: shm::PROTOCOL_VERSION,
            flags: 0,
            tick: frame.tick,
            t: w.time(),
            scenario_hash: self.hash,
            robots: self.n as u32,
            broadcasts: relay.len() as u32,
            attempt: 0,
            down: w.up().iter().filter(|&&u| !u).count() as u32,
            tuning: w.tuning(),
            lists_since: w.lists_since(),
        };
        let mut entries = w.entries();
        snap.write_from_fn(|_| entries.next().expect("one entry per robot"))
            .send()
            .map_err(port("send"))?;
        for inp in &frame.inputs {
            let b = frame
                .broadcasts
                .iter()
                .find(|b| b.sender == inp.robot)
                .copied();
            if let Some(p) = self.inputs.get(shm::input_group(inp.robot as usize)) {
                p.send_copy(Uplink::input(*inp, b, self.hash))
                    .map_err(port("send"))?;
            }
        }
        // The tick's inputs are out with it: one ring for both.
        self.bell.ring();
        ports.notifier.notify().map_err(port("notify"))?;
        Ok(())
    }
}
