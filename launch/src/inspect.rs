//! Looking inside live runs from another terminal, the way `ros2 topic` does: which runs and
//! services exist, their decoded messages and their rates, and the nodes of a run. Inspectors
//! only read: they open the run's services without creating them, and use the spare slots the
//! services keep for them, so a run's result never changes with an inspector attached.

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

/// Subscribes to one topic and wakes on the run's tick; yields decoded messages as JSON.
pub struct Tap<'a> {
    topic: Topic,
    robot: Option<usize>,
    insp: &'a Inspector,
    state: Option<
        iceoryx2::port::subscriber::Subscriber<
            ipc::Service,
            [shm::SnapshotEntry],
            shm::SnapshotHeader,
        >,
    >,
    alpha: Option<
        iceoryx2::port::subscriber::Subscriber<
            ipc::Service,
            [protocol::ScaleBroadcast],
            shm::AlphaHeader,
        >,
    >,
    /// One subscriber per input group.
    input: Vec<iceoryx2::port::subscriber::Subscriber<ipc::Service, shm::Uplink, ()>>,
}

/// What waiting on a tap gave.
pub enum Next {
    Messages(Vec<Value>),
    /// Nothing within the timeout; the run may have ended.
    Idle,
    /// SIGINT or SIGTERM.
    Stopped,
}

impl<'a> Tap<'a> {
    pub fn new(
        insp: &'a Inspector,
        topic: Topic,
        robot: Option<usize>,
    ) -> Result<Self, InspectError> {
        let s = &insp.services;
        let (mut state, mut alpha, mut input) = (None, None, Vec::new());
        match topic {
            Topic::State => {
                state = Some(
                    s.state
                        .subscriber_builder()
                        .create()
                        .map_err(port("state subscriber"))?,
                );
            }
            Topic::Alpha => {
                alpha = Some(
                    s.alpha
                        .subscriber_builder()
                        .create()
                        .map_err(port("alpha subscriber"))?,
                );
            }
            Topic::Input => {
                input = s
                    .inputs()
                    .map(|(_, g)| g.subscriber_builder().create())
                    .collect::<Result<_, _>>()
                    .map_err(port("input subscriber"))?;
            }
        }
        Ok(Self {
            topic,
            robot,
            insp,
            state,
            alpha,
            input,
        })
    }

    fn base(&self) -> serde_json::Map<String, Value> {
        let mut m = serde_json::Map::new();
        m.insert("run".into(), json!(self.insp.entry.run_id));
        m.insert("service".into(), json!(self.topic.name()));
        m
    }

    /// Every message visible now, decoded.
    pub fn drain(&self) -> Result<Vec<Value>, InspectError> {
        let mut out = Vec::new();
        if let Some(sub) = &self.state {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let robots: Vec<Value> = s
                    .payload()
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| self.robot.is_none_or(|r| r == *i))
                    .map(|(i, e)| {
                        json!({
                            "robot": i,
                            "state": e.state,
                            "sensed": e.sensed,
                            "status": if e.up() { "up" } else { "down" },
                            "owner": e.owner,
                        })
                    })
                    .collect();
                let mut m = self.base();
                m.insert("header".into(), json!(*s.user_header()));
                m.insert("robots".into(), json!(robots));
                out.push(Value::Object(m));
            }
        }
        if let Some(sub) = &self.alpha {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let b: Vec<&protocol::ScaleBroadcast> = s
                    .payload()
                    .iter()
                    .filter(|b| self.robot.is_none_or(|r| r == b.sender as usize))
                    .collect();
                if b.is_empty() {
                    continue;
                }
                let mut m = self.base();
                m.insert("header".into(), json!(*s.user_header()));
                m.insert("broadcasts".into(), json!(b));
                out.push(Value::Object(m));
            }
        }
        for sub in &self.input {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let u = *s.payload();
                if self.robot.is_some_and(|r| r != u.robot as usize) {
                    continue;
                }
                let mut m = self.base();
                m.insert("uplink".into(), json!(u));
                out.push(Value::Object(m));
            }
        }
        Ok(out)
    }

    /// Waits up to `timeout` for messages. The inputs of a tick are in once the next tick is
    /// issued, so every topic wakes on the run's tick.
    pub fn next(&self, timeout: Duration) -> Result<Next, InspectError> {
        let seen = self.insp.bell.tick();
        let now = self.drain()?;
        if !now.is_empty() {
            return Ok(Next::Messages(now));
        }
        if !self.insp.wait_tick(seen, timeout) {
            return Ok(Next::Stopped);
        }
        let msgs = self.drain()?;
        Ok(if msgs.is_empty() {
            Next::Idle
        } else {
            Next::Messages(msgs)
        })
    }
}

/// A message as `key: value` lines.
pub fn text(v: &Value) -> String {
    fn walk(prefix: &str, v: &Value, out: &mut String) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x, out);
                }
            }
            Value::Array(a) if a.iter().all(|x| !x.is_object() && !x.is_array()) => {
                let items: Vec<String> = a.iter().map(Value::to_string).collect();
                out.push_str(&format!("{prefix}: [{}]\n", items.join(", ")));
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(&format!("{prefix}[{i}]"), x, out);
                }
            }
            other => out.push_str(&format!("{prefix}: {other}\n")),
        }
    }
    let mut out = String::new();
    walk("", v, &mut out);
    out
}

/// One row of `topics list`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ServiceRow {
    pub run: String,
    pub service: String,
    pub pattern: &'static str,
    pub message_type: String,
    pub publishers: usize,
    pub subscribers: usize,
    pub rate_hz: Option<f64>,
}

/// Every service of a live run, with its rate measured over `window`.
pub fn list_services(insp: &Inspector, window: Duration) -> Result<Vec<ServiceRow>, InspectError> {
    let [state, alpha, input] = rates(insp, window)?;
    let s = &insp.services;
    // (publishers, subscribers) of a publish-subscribe service, read once the taps that
    // measured the rates are gone: every port counted is the run's.
    macro_rules! ports {
        ($d:expr) => {{
            let d = $d;
            (d.number_of_publishers(), d.number_of_subscribers())
        }};
    }
    let mut rows = vec![
        insp.row(
            shm::STATE,
            STATE_TYPE,
            ports!(s.state.dynamic_config()),
            Some(state),
        ),
        insp.row(
            shm::ALPHA,
            ALPHA_TYPE,
            ports!(s.alpha.dynamic_config()),
            Some(alpha),
        ),
        insp.row(
            shm::NEAR,
            NEAR_TYPE,
            ports!(s.near()?.dynamic_config()),
            None,
        ),
    ];
    // The input groups agent/input/<g> as one row.
    let inputs = s.inputs().fold((0, 0), |(p, q), (_, g)| {
        let (gp, gq) = ports!(g.dynamic_config());
        (p + gp, q + gq)
    });
    rows.push(insp.row(shm::INPUT, "swarm::Uplink", inputs, Some(input)));
    // world/view exists only while the run is viewed (`--view`).
    if let Ok(view) = shm::view_service(&insp.node, &insp.run, false) {
        rows.push(insp.row(shm::VIEW, VIEW_TYPE, ports!(view.dynamic_config()), None));
    }
    let d = s.state_event()?.dynamic_config();
    rows.push(ServiceRow {
        pattern: "event",
        message_type: "-".into(),
        ..insp.row(
            shm::STATE,
            "",
            (d.number_of_notifiers(), d.number_of_listeners()),
            None,
        )
    });
    Ok(rows)
}

const STATE_TYPE: &str = "swarm::SnapshotHeader + [swarm::SnapshotEntry]";
const ALPHA_TYPE: &str = "swarm::AlphaHeader + [swarm::ScaleBroadcast]";
const NEAR_TYPE: &str = "swarm::NearHeader + [u32]";
const VIEW_TYPE: &str = "swarm::ViewHeader + [swarm::ViewEntry]";

/// Samples per second of the snapshot, the α relay and the inputs, counted over `window`
/// (or until the run ends) by subscribers of this inspector's that are gone once it returns.
fn rates(insp: &Inspector, window: Duration) -> Result<[f64; 3], InspectError> {
    let taps: Vec<Tap> = [Topic::State, Topic::Alpha, Topic::Input]
        .into_iter()
        .map(|t| Tap::new(insp, t, None))
        .collect::<Result<_, _>>()?;
    let mut counts = [0usize; 3];
    let started = Instant::now();
    while started.elapsed() < window {
        let seen = insp.bell.tick();
        for (c, t) in counts.iter_mut().zip(&taps) {
            *c += t.drain()?.len();
        }
        if !insp.wait_tick(seen, window.saturating_sub(started.elapsed())) {
            break;
        }
    }
    let secs = started.elapsed().as_secs_f64();
    Ok(counts.map(|n| n as f64 / secs))
}

impl Inspector {
    /// A publish-subscribe row of this run's service `svc`: (publishers, subscribers) and
    /// its rate, where measured.
    fn row(
        &self,
        svc: &str,
        ty: &str,
        (publishers, subscribers): (usize, usize),
        rate_hz: Option<f64>,
    ) -> ServiceRow {
        ServiceRow {
            run: self.entry.run_id.clone(),
            service: format!("{}/{svc}", self.entry.run_id),
            pattern: "publish-subscribe",
            message_type: ty.to_string(),
            publishers,
            subscribers,
            rate_hz,
        }
    }
}

/// One node of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeRow {
    pub run: String,
    pub name: String,
    pub pid: Option<u32>,
    pub state: &'static str,
}

/// The nodes of a run, alive or dead (inspectors excluded).
pub fn list_nodes(entry: &RunEntry) -> Result<Vec<NodeRow>, InspectError> {
    let run = entry.run()?;
    let cfg = run.config(false)?;
    let mut rows = Vec::new();
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        let (st, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) => ("inaccessible", None),
            NodeState::Undefined(_) => ("undefined", None),
        };
        let name = details
            .as_ref()
            .map_or(String::from("?"), |d| d.name().as_str().to_string());
        if !name.starts_with("inspector-") {
            rows.push(NodeRow {
                run: entry.run_id.clone(),
                name,
                pid: details.as_ref().map(|d| d.process_id().value() as u32),
                state: st,
            });
        }
        CallbackProgression::Continue
    });
    rows.sort_by_key(|r| {
        let idx = r
            .name
            .strip_prefix("agent-")
            .and_then(|i| i.parse::<usize>().ok());
        (idx.is_some(), idx, r.name.clone())
    });
    Ok(rows)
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
