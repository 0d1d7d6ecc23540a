//! Looking inside live runs from another terminal, the way `ros2 topic` does: which runs and
//! services exist, their decoded messages and their rates, and the nodes of a run. Inspectors
//! only read: they open the run's services without creating them, and use the spare slots the
//! services keep for them, so a run's result never changes with an inspector attached.

mod list;
mod tap;
pub use list::{NodeRow, ServiceRow, list_nodes, list_services};
pub use tap::{Next, Tap, text};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use protocol::Member;
use protocol::shm::{self, IpcError, RunEntry, RunId, Services};
use protocol::wake::{Bell, WakeError, Woke};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// Why an inspection failed.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error("no live run on this machine (registry {0})")]
    NoRun(String),
    #[error("no live run matches '{0}'; live runs: {1}")]
    NoMatch(String, String),
    #[error("several live runs{}: {runs}; choose one with --run ID", if pattern.is_empty() { String::new() } else { format!(" match '{pattern}'") })]
    Ambiguous { pattern: String, runs: String },
    #[error("unknown service '{0}': the services are world/state, swarm/alpha, agent/input")]
    UnknownService(String),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Wake(#[from] WakeError),
    #[error(
        "run {run} did not start within {waited:.1} s of the resume (is its world holding or stuck?)"
    )]
    NotStarted { run: String, waited: f64 },
}

fn port<E: std::error::Error + Send + Sync + 'static>(
    what: &str,
) -> impl FnOnce(E) -> InspectError + '_ {
    move |e| InspectError::Ipc(shm::port_error(what)(e))
}

/// The live run `id` names (exactly, or as a unique prefix); the only live run when absent.
pub fn select(id: Option<&str>) -> Result<RunEntry, InspectError> {
    let live = RunEntry::live();
    let names = |v: &[&RunEntry]| {
        v.iter()
            .map(|e| e.run_id.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if live.is_empty() {
        return Err(InspectError::NoRun(
            shm::registry_dir().display().to_string(),
        ));
    }
    let all: Vec<&RunEntry> = live.iter().collect();
    let matching: Vec<&RunEntry> = match id {
        Some(id) => match live.iter().find(|e| e.run_id == id) {
            Some(e) => vec![e],
            None => live.iter().filter(|e| e.run_id.starts_with(id)).collect(),
        },
        None => all.clone(),
    };
    match matching.as_slice() {
        [one] => Ok((*one).clone()),
        [] => Err(InspectError::NoMatch(
            id.unwrap_or_default().into(),
            names(&all),
        )),
        many => Err(InspectError::Ambiguous {
            pattern: id.unwrap_or_default().into(),
            runs: names(many),
        }),
    }
}

/// The live runs `id` selects: all of them when absent.
pub fn select_many(id: Option<&str>) -> Result<Vec<RunEntry>, InspectError> {
    match id {
        Some(_) => select(id).map(|e| vec![e]),
        None => {
            let live = RunEntry::live();
            if live.is_empty() {
                return Err(InspectError::NoRun(
                    shm::registry_dir().display().to_string(),
                ));
            }
            Ok(live)
        }
    }
}

/// An inspector attached to one live run.
pub struct Inspector {
    pub entry: RunEntry,
    pub run: RunId,
    pub services: Services,
    /// The run's bell: an inspector waits on its tick word, as agents do.
    pub bell: Bell,
    latest: std::cell::OnceCell<StateSubscriber>,
    pub node: Node<ipc::Service>,
}

impl Inspector {
    pub fn attach(entry: RunEntry) -> Result<Self, InspectError> {
        let run = entry.run()?;
        let node = run.node(&format!("inspector-{}", std::process::id()), false)?;
        let services = Services::open_existing(&node, &run, entry.robots)?;
        let bell = Bell::open(&run)?;
        Ok(Self {
            entry,
            run,
            services,
            bell,
            latest: std::cell::OnceCell::new(),
            node,
        })
    }
}

type StateSubscriber =
    iceoryx2::port::subscriber::Subscriber<ipc::Service, [shm::SnapshotEntry], shm::SnapshotHeader>;

impl Inspector {
    /// Sleeps until the world issues a tick after `seen`, at most `timeout`: false when a
    /// signal asked this process to stop.
    pub fn wait_tick(&self, seen: protocol::wake::Stamp, timeout: Duration) -> bool {
        let w = self.bell.wait_tick(seen, timeout);
        matches!(w, Woke::Hinted | Woke::Missed) || !shm::stop_requested(&self.node)
    }

    /// The tick of the newest snapshot, without waiting (for progress display).
    pub fn latest_tick(&self) -> Option<u64> {
        if self.latest.get().is_none() {
            let sub = self.services.state.subscriber_builder().create().ok()?;
            let _ = self.latest.set(sub);
        }
        let sub = self.latest.get()?;
        let mut tick = None;
        while let Ok(Some(s)) = sub.receive() {
            tick = Some(s.user_header().tick);
        }
        tick
    }
}

/// Which of the run's publish-subscribe services a name means (with or without the run prefix).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    State,
    Alpha,
    Input,
}

impl Topic {
    pub fn parse(name: &str) -> Result<(Option<&str>, Topic), InspectError> {
        let (run, short) = match name.rsplit_once('/') {
            Some((head, tail)) => match head.rsplit_once('/') {
                Some((run, kind)) => (Some(run), format!("{kind}/{tail}")),
                None => (None, name.to_string()),
            },
            None => (None, name.to_string()),
        };
        let topic = match short.as_str() {
            shm::STATE => Topic::State,
            shm::ALPHA => Topic::Alpha,
            shm::INPUT => Topic::Input,
            _ => return Err(InspectError::UnknownService(name.to_string())),
        };
        Ok((run, topic))
    }

    pub fn name(self) -> &'static str {
        match self {
            Topic::State => shm::STATE,
            Topic::Alpha => shm::ALPHA,
            Topic::Input => shm::INPUT,
        }
    }
}

/// Starts a world paused before tick 0: asks for the start in the run's bell (a state the
/// world reads on every nap, so it cannot be missed) and waits until the world has taken it.
/// Fails when the world has not taken it within `timeout`.
pub fn resume(entry: &RunEntry, timeout: Duration) -> Result<(), InspectError> {
    let run = entry.run()?;
    let bell = Bell::open(&run)?;
    bell.ask_start();
    if bell.wait_started(timeout) {
        Ok(())
    } else {
        Err(InspectError::NotStarted {
            run: entry.run_id.clone(),
            waited: timeout.as_secs_f64(),
        })
    }
}
