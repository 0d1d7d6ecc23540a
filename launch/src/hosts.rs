//! Several hosts over Zenoh. Inside a host, a run's processes talk over shared memory as ever;
//! between hosts, one bridge per side relays exactly the run's services:
//! - the world's host relays what the world publishes (α relays, neighbour lists, snapshots) to
//!   every other host as one ordered frame, and publishes their agents' uplinks on its input
//!   services with the host's index stamped on them;
//! - each other host (`launch host`) starts its agents when the world's host asks, publishes the
//!   frames on its own shared memory and notifies, relays its agents' uplinks, and reports its
//!   agents' liveness several times a second.
//!
//! A host whose reports stop for longer than the link timeout, or that reports an agent gone,
//! has its robots' processes declared gone to the world ([`Uplink::GONE`]), which takes them
//! down as it does dead local agents.

use crate::agent_program::AgentProgram;
use protocol::hosts::{
    Downlink, HostEvent, HostEventKind, HostStatus, HostsFile, HostsPlan, StartReply, StartRequest,
    UplinkBatch, keys,
};
use protocol::shm::{self, IpcError, RunEntry, RunId, Services, Uplink};
use protocol::wake::{Bell, WakeError};
use protocol::{Mode, Scenario};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// Why a bridge or a host agent failed.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The source is Zenoh's own error, printed after `what` in an error chain.
    #[error("zenoh: {what}")]
    Zenoh {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Wake(#[from] WakeError),
    #[error(transparent)]
    Hosts(#[from] protocol::hosts::HostsError),
    #[error("host '{host}': {detail}")]
    Host { host: String, detail: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
}

fn zerr<E: Into<zenoh::Error>>(what: &str) -> impl FnOnce(E) -> BridgeError + '_ {
    move |e| BridgeError::Zenoh {
        what: what.to_string(),
        source: e.into(),
    }
}

fn ipc<E: std::error::Error + Send + Sync + 'static>(
    what: &str,
) -> impl FnOnce(E) -> BridgeError + '_ {
    move |e| BridgeError::Ipc(shm::port_error(what)(e))
}

/// The frames' encoding: bincode, at most 64 MiB decoded from a peer.
fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ 64 << 20 }>()
}

fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(v, config()).expect("a frame encodes")
}

fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Option<T> {
    bincode::serde::decode_from_slice(bytes, config())
        .ok()
        .map(|(v, _)| v)
}

/// How often the world's host sends an empty frame while the world sends nothing.
const KEEPALIVE: Duration = Duration::from_millis(250);

/// How long a host lets its agents run after the run's end before it stops them.
const AFTER_END: Duration = Duration::from_secs(10);

/// How often a host reports its agents.
pub const STATUS_EVERY: Duration = Duration::from_millis(100);

/// The Zenoh id of host `name`: fixed by its name, so that a run's peers are known in advance.
pub fn zenoh_id(name: &str) -> String {
    blake3::hash(format!("swp-host:{name}").as_bytes()).to_hex()[..32].to_string()
}

/// The Zenoh session of host `me` of a hosts file: it listens on its own endpoint only, the
/// world's host connects to every other host's, nothing is discovered (no scouting, no
/// gossip), and Zenoh's access control admits messages from the file's hosts only (by their
/// Zenoh ids, [`zenoh_id`]), so that a run only talks to the hosts its file names.
pub fn session(file: &HostsFile, me: u32) -> Result<zenoh::Session, BridgeError> {
    let endpoints = file.endpoints();
    let names = file.names();
    let me = me as usize;
    let connect: Vec<&String> = if me == 0 {
        endpoints[1..].iter().collect()
    } else {
        Vec::new()
    };
    let json = |v: &[&String]| serde_json::to_string(v).expect("strings encode");
    let peers: Vec<String> = names
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != me)
        .map(|(_, n)| zenoh_id(n))
        .collect();
    let acl = serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [{
            "id": "run",
            "messages": [
                "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
            ],
            "flows": ["egress", "ingress"],
            "permission": "allow",
            "key_exprs": ["swp/**"],
        }],
        "subjects": [{ "id": "hosts", "zids": peers }],
        "policies": [{ "rules": ["run"], "subjects": ["hosts"] }],
    });
    let mut c = zenoh::Config::default();
    let settings = [
        ("mode", "\"peer\"".to_string()),
        ("id", format!("\"{}\"", zenoh_id(&names[me]))),
        ("listen/endpoints", json(&[&endpoints[me]])),
        ("connect/endpoints", json(&connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("access_control", acl.to_string()),
        (
            "connect/retry",
            "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }".into(),
        ),
    ];
    for (key, value) in settings {
        c.insert_json5(key, &value)
            .map_err(|e| BridgeError::Zenoh {
                what: format!("config {key} = {value}"),
                source: e,
            })?;
    }
    zenoh::open(c).wait().map_err(|e| BridgeError::Host {
        host: names[me].clone(),
        detail: format!("opening a Zenoh session on {}: {e}", endpoints[me]),
    })
}

/// What the world's host knows of the other hosts of one run.
#[derive(Debug, Default)]
struct Shared {
    /// Set by the launcher: stop relaying.
    stop: AtomicBool,
    /// The last snapshot (the run's end) went out.
    done: AtomicBool,
    /// The newest report of each host, and when it came.
    statuses: Mutex<BTreeMap<u32, (Instant, HostStatus)>>,
    /// Messages dropped: from a host for a robot it does not run, or undecodable.
    dropped: std::sync::atomic::AtomicU64,
}

/// The world host's side of one run's bridges: two threads, and one sender per other host.
pub struct WorldBridge {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<Result<(), BridgeError>>>,
    names: Vec<String>,
    link_timeout: Duration,
    /// Hosts found out of reach at the run's end.
    unreachable: BTreeSet<u32>,
}

/// Options of a run over several hosts.
#[derive(Debug, Clone)]
pub struct HostsRun {
    pub plan: HostsPlan,
    pub session: zenoh::Session,
    /// A host silent this long has its robots declared gone.
    pub link_timeout: Duration,
}

impl WorldBridge {
    /// Starts relaying run `run` between the world's shared memory and the other hosts, and asks
    /// each host to start its agents.
    pub fn start(
        hosts: &HostsRun,
        run: &RunId,
        scenario: &Scenario,
        mode: Mode,
        start: impl Fn(u32) -> StartRequest,
        startup_timeout: Duration,
    ) -> Result<Self, BridgeError> {
        let shared = Arc::new(Shared::default());
        let remote = hosts.plan.remote_hosts();
        let names = hosts.plan.names.clone();
        let n = scenario.robots;
        let hash = scenario.hash();
        let (ready_tx, ready_rx) = mpsc::channel();
        let down = {
            let (session, run, shared, names, remote) = (
                hosts.session.clone(),
                run.clone(),
                shared.clone(),
                names.clone(),
                remote.clone(),
            );
            let ready = ready_tx.clone();
            std::thread::Builder::new()
                .name(format!("bridge-down-{}", mode.as_str()))
                .spawn(move || world_down(&session, &run, n, &names, &remote, &shared, ready))
                .map_err(|e| BridgeError::Io {
                    what: "starting the bridge".into(),
                    source: e,
                })?
        };
        let up = {
            let (session, run, shared, plan) = (
                hosts.session.clone(),
                run.clone(),
                shared.clone(),
                hosts.plan.clone(),
            );
            let timeout = hosts.link_timeout;
            std::thread::Builder::new()
                .name(format!("bridge-up-{}", mode.as_str()))
                .spawn(move || world_up(&session, &run, n, hash, &plan, timeout, &shared, ready_tx))
                .map_err(|e| BridgeError::Io {
                    what: "starting the bridge".into(),
                    source: e,
                })?
        };
        let mut bridge = Self {
            shared,
            threads: vec![down, up],
            names: names.clone(),
            link_timeout: hosts.link_timeout,
            unreachable: BTreeSet::new(),
        };
        // Both sides listen before any host starts its agents.
        for _ in 0..2 {
            match ready_rx.recv_timeout(Duration::from_secs(30)) {
                Ok(()) => {}
                Err(_) => {
                    bridge.shared.stop.store(true, Ordering::SeqCst);
                    return Err(bridge.join_error().unwrap_or(BridgeError::Host {
                        host: names[0].clone(),
                        detail: "the bridge did not start".into(),
                    }));
                }
            }
        }
        let deadline = Instant::now() + startup_timeout;
        for &h in &remote {
            match request_start(&hosts.session, &names[h as usize], &start(h), deadline) {
                Ok(agents) => {
                    tracing::info!(host = %names[h as usize], ?agents, "host started its agents (robot, pid)");
                }
                Err(e) => {
                    bridge.shared.stop.store(true, Ordering::SeqCst);
                    let _ = bridge.join_error();
                    return Err(e);
                }
            }
        }
        Ok(bridge)
    }

    /// Stops the threads and returns the first error one of them ended with.
    fn join_error(&mut self) -> Option<BridgeError> {
        let mut first = None;
        for t in self.threads.drain(..) {
            if let Ok(Err(e)) = t.join() {
                first.get_or_insert(e);
            }
        }
        first
    }

    /// Whether a thread of the bridge ended with an error (it stops relaying).
    pub fn failed(&self) -> bool {
        self.threads.iter().any(|t| t.is_finished()) && !self.shared.done.load(Ordering::SeqCst)
    }

    /// After the world's end: waits until every reachable host's agents have exited (at most
    /// `grace`), stops the bridge and returns what the hosts reported of their agents (exits and
    /// restarts) and the agents that failed, by host. A host out of reach is only reported: its
    /// agents stop on their own (`launch host --world-timeout`).
    pub fn finish(mut self, grace: Duration) -> Result<(Vec<HostEvent>, Vec<String>), BridgeError> {
        let deadline = Instant::now() + grace;
        let unfinished: Vec<String> = loop {
            let unfinished: Vec<String> = {
                let statuses = self
                    .shared
                    .statuses
                    .lock()
                    .unwrap_or_else(|e| e.into_inner());
                let mut waiting = Vec::new();
                for (&h, (heard, s)) in statuses.iter() {
                    if s.finished {
                        continue;
                    }
                    let name = &self.names[h as usize];
                    if heard.elapsed() > self.link_timeout {
                        if self.unreachable.insert(h) {
                            tracing::warn!(
                                host = %name,
                                silent_s = heard.elapsed().as_secs_f64(),
                                "host out of reach at the run's end: its agents stop on their own"
                            );
                        }
                    } else {
                        waiting.push(name.clone());
                    }
                }
                waiting
            };
            if unfinished.is_empty() || Instant::now() >= deadline {
                break unfinished;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(e) = self.join_error() {
            return Err(e);
        }
        let statuses = self
            .shared
            .statuses
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let mut failed: Vec<String> = statuses
            .iter()
            .flat_map(|(&h, (_, s))| {
                let name = self.names[h as usize].clone();
                s.failed.iter().map(move |f| format!("host {name}: {f}"))
            })
            .collect();
        let dropped = self.shared.dropped.load(Ordering::SeqCst);
        if dropped > 0 {
            tracing::warn!(
                dropped,
                "messages from other hosts dropped: undecodable, or for robots the host does not run"
            );
        }
        failed.extend(unfinished.into_iter().map(|h| {
            format!(
                "host {h}: agents still running {} s after the run",
                grace.as_secs()
            )
        }));
        let events = statuses
            .values()
            .flat_map(|(_, s)| s.events.iter().cloned())
            .collect();
        Ok((events, failed))
    }
}

impl Drop for WorldBridge {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        let _ = self.join_error();
    }
}

/// Asks host `name` to start its agents, until it answers or `deadline` passes.
fn request_start(
    session: &zenoh::Session,
    name: &str,
    request: &StartRequest,
    deadline: Instant,
) -> Result<Vec<(u32, u32)>, BridgeError> {
    let payload = encode(request);
    let mut last = String::from("no answer");
    while Instant::now() < deadline {
        let replies = session
            .get(keys::start(name))
            .payload(payload.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr("asking a host to start"))?;
        while let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => match decode::<StartReply>(&sample.payload().to_bytes()) {
                    Some(StartReply::Started(pids)) => return Ok(pids),
                    Some(StartReply::Refused(why)) => {
                        return Err(BridgeError::Host {
                            host: name.to_string(),
                            detail: format!("refused to start run {}: {why}", request.run_id),
                        });
                    }
                    None => last = "an answer that does not decode".into(),
                },
                Err(e) => last = format!("{e:?}"),
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(BridgeError::Host {
        host: name.to_string(),
        detail: format!(
            "did not answer the start request of run {} ({last}); is `launch host --name {name}` running there, with a hosts file that names this host?",
            request.run_id
        ),
    })
}

/// World's host, downstream: drains what the world publishes and sends it to every other host.
fn world_down(
    session: &zenoh::Session,
    run: &RunId,
    n: usize,
    names: &[String],
    remote: &[u32],
    shared: &Shared,
    ready: mpsc::Sender<()>,
) -> Result<(), BridgeError> {
    let node = run.quiet_node("bridge-down", false)?;
    let services = Services::open(&node, run, n)?;
    let state = services
        .state
        .subscriber_builder()
        .create()
        .map_err(ipc("bridge state subscriber"))?;
    let near = services
        .near
        .subscriber_builder()
        .create()
        .map_err(ipc("bridge near subscriber"))?;
    let alpha = services
        .alpha
        .subscriber_builder()
        .create()
        .map_err(ipc("bridge alpha subscriber"))?;
    let bell = Bell::open_or_create(run)?;
    // One sender per host, so that a host whose link is down holds up no other; its oldest
    // frames are dropped while its queue is full (its robots are declared gone meanwhile), and
    // the newest, the run's end among them, go out once the link is back.
    let mut senders = Vec::new();
    for &h in remote {
        let publisher = session
            .declare_publisher(keys::down(run.as_str(), &names[h as usize]))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(zerr("declaring the downlink publisher"))?;
        let queue = Arc::new(Frames::default());
        senders.push(queue.clone());
        // Not joined: a put to a host whose link is down blocks until Zenoh gives the link up.
        std::thread::spawn(move || {
            while let Some(frame) = queue.pop() {
                if let Err(e) = publisher.put(frame.as_slice()).wait() {
                    tracing::error!("sending to a host: {e}");
                    break;
                }
                tracing::debug!(bytes = frame.len(), "frame sent");
            }
        });
    }
    let _ = ready.send(());
    let mut done = false;
    let mut sent = Instant::now();
    let mut seen = bell.tick();
    while !done && !shared.stop.load(Ordering::SeqCst) {
        bell.wait_tick(seen, NAP);
        // Read before the look: a tick published after it moves the word again.
        seen = bell.tick();
        // Snapshots first: what the world published before a snapshot (its lists, its relay)
        // is then visible too, and goes out in the same frame.
        let mut frame = Downlink::default();
        while let Some(s) = state.receive().map_err(ipc("bridge receiving snapshots"))? {
            done |= s.user_header().done();
            frame.state.push((*s.user_header(), s.payload().to_vec()));
        }
        while let Some(s) = alpha.receive().map_err(ipc("bridge receiving α relays"))? {
            frame.alpha.push((*s.user_header(), s.payload().to_vec()));
        }
        while let Some(s) = near.receive().map_err(ipc("bridge receiving lists"))? {
            frame.near.push((*s.user_header(), s.payload().to_vec()));
        }
        let news = !frame.is_empty();
        // While the world sends nothing (before tick 0, held or paused), an empty frame now
        // and then tells the hosts that it lives.
        if !news && sent.elapsed() < KEEPALIVE {
            continue;
        }
        sent = Instant::now();
        let bytes = Arc::new(encode(&frame));
        for q in &senders {
            q.push(bytes.clone());
        }
    }
    for q in &senders {
        q.close();
    }
    shared.done.store(done, Ordering::SeqCst);
    Ok(())
}

/// Frames waiting for one host's link: at most [`Frames::MAX`], the oldest dropped first.
#[derive(Default)]
struct Frames {
    queue: Mutex<(std::collections::VecDeque<Arc<Vec<u8>>>, bool)>,
    ready: std::sync::Condvar,
}

impl Frames {
    const MAX: usize = 64;

    fn push(&self, frame: Arc<Vec<u8>>) {
        let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        if q.0.len() >= Self::MAX {
            q.0.pop_front();
        }
        q.0.push_back(frame);
        self.ready.notify_one();
    }

    /// The next frame; None once closed and empty.
    fn pop(&self) -> Option<Arc<Vec<u8>>> {
        let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(f) = q.0.pop_front() {
                return Some(f);
            }
            if q.1 {
                return None;
            }
            q = self.ready.wait(q).unwrap_or_else(|e| e.into_inner());
        }
    }

    fn close(&self) {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).1 = true;
        self.ready.notify_one();
    }
}

/// The longest a bridge sleeps between looks at its shared memory: every wait is bounded, and
/// the run's bell wakes it as soon as there is news.
const NAP: Duration = Duration::from_millis(100);

enum FromHost {
    Up(u32, Vec<u8>),
    Status(u32, Vec<u8>),
}

/// World's host, upstream: publishes the other hosts' uplinks for the world, and declares the
/// processes of a silent host, or those its host reports gone, gone.
#[allow(clippy::too_many_arguments)]
fn world_up(
    session: &zenoh::Session,
    run: &RunId,
    n: usize,
    hash: u64,
    plan: &HostsPlan,
    link_timeout: Duration,
    shared: &Shared,
    ready: mpsc::Sender<()>,
) -> Result<(), BridgeError> {
    let node = run.quiet_node("bridge-up", false)?;
    let services = Services::open(&node, run, n)?;
    // One publisher per remote robot, as its agent would have on this host: a subscriber
    // queues a few samples per publisher, and a host's burst of a whole group's inputs through
    // one publisher would overflow it.
    let mut publishers = BTreeMap::new();
    for robot in (0..n).filter(|&i| plan.host_of[i] != 0) {
        let service = services.input[shm::input_group(robot)]
            .as_ref()
            .expect("open() opens every group");
        let p = service
            .publisher_builder()
            .create()
            .map_err(ipc("bridge input publisher"))?;
        publishers.insert(robot, p);
    }
    let bell = Bell::open_or_create(run)?;
    let (tx, rx) = mpsc::channel::<FromHost>();
    let remote = plan.remote_hosts();
    let mut subscribers = Vec::new();
    for &h in &remote {
        let name = &plan.names[h as usize];
        let t = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::up(run.as_str(), name))
                .callback(move |s| {
                    let _ = t.send(FromHost::Up(h, s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr("declaring the uplink subscriber"))?,
        );
        let t = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::status(name, run.as_str()))
                .callback(move |s| {
                    let _ = t.send(FromHost::Status(h, s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr("declaring the status subscriber"))?,
        );
    }
    drop(tx);
    let _ = ready.send(());
    let robots_of: BTreeMap<u32, Vec<usize>> =
        remote.iter().map(|&h| (h, plan.robots_of(h))).collect();
    let mut last_seen: BTreeMap<u32, Instant> = BTreeMap::new();
    let mut pid_of: Vec<Option<u32>> = vec![None; n];
    let mut gone_sent: HashSet<(usize, u32)> = HashSet::new();
    // Uplinks published since the world's bell was last told.
    let mut fired = 0u32;
    let mut last_check = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(FromHost::Up(h, bytes)) => {
                let Some(batch) = decode::<UplinkBatch>(&bytes) else {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                };
                last_seen.insert(h, Instant::now());
                for mut u in batch.uplinks {
                    let robot = u.robot as usize;
                    if robot >= n || plan.host_of[robot] != h || u.kind == Uplink::GONE {
                        shared.dropped.fetch_add(1, Ordering::SeqCst);
                        continue;
                    }
                    u.host = h;
                    pid_of[robot] = Some(u.pid);
                    publishers[&robot]
                        .send_copy(u)
                        .map_err(ipc("bridge publishing an uplink"))?;
                    fired += 1;
                }
            }
            Ok(FromHost::Status(h, bytes)) => {
                let Some(status) = decode::<HostStatus>(&bytes) else {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                };
                if status.host != h || status.run_id != run.as_str() {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                }
                last_seen.insert(h, Instant::now());
                // The processes its host reports gone (during the run: after it, all are).
                let over = shared.done.load(Ordering::SeqCst);
                let ended = status.robots.iter().filter(|r| !r.2).map(|r| (r.0, r.1));
                for (robot, pid) in status.ended.iter().copied().chain(ended) {
                    let robot = robot as usize;
                    if !over && robot < n && plan.host_of[robot] == h {
                        gone(robot, pid, h, hash, &publishers, &mut gone_sent, &mut fired)?;
                    }
                }
                shared
                    .statuses
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(h, (Instant::now(), status));
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_check.elapsed() >= Duration::from_millis(20) && !shared.done.load(Ordering::SeqCst)
        {
            last_check = Instant::now();
            // A host silent for longer than the link timeout: its robots' processes are gone
            // for the world (they may rejoin as new processes once it is back).
            for (&h, robots) in &robots_of {
                if last_seen
                    .get(&h)
                    .is_some_and(|t| t.elapsed() > link_timeout)
                {
                    for &robot in robots {
                        if let Some(pid) = pid_of[robot] {
                            gone(robot, pid, h, hash, &publishers, &mut gone_sent, &mut fired)?;
                        }
                    }
                }
            }
        }
        if fired > 0 {
            bell.arrived(std::mem::take(&mut fired));
        }
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        // After the last snapshot: once every host has removed its run, this side lets go.
        if shared.done.load(Ordering::SeqCst) {
            let statuses = shared.statuses.lock().unwrap_or_else(|e| e.into_inner());
            if remote
                .iter()
                .all(|h| statuses.get(h).is_none_or(|s| s.1.finished))
            {
                break;
            }
        }
    }
    drop(subscribers);
    Ok(())
}

/// Declares process `pid` of robot `robot` (on host `host`) gone, once.
fn gone(
    robot: usize,
    pid: u32,
    host: u32,
    hash: u64,
    publishers: &BTreeMap<usize, shm::InputPublisher>,
    sent: &mut HashSet<(usize, u32)>,
    fired: &mut u32,
) -> Result<(), BridgeError> {
    if !sent.insert((robot, pid)) {
        return Ok(());
    }
    tracing::warn!(
        robot,
        pid,
        host,
        "robot's process gone on its host (or the host went silent)"
    );
    let mut u = Uplink::hello(robot as u32, hash);
    u.kind = Uplink::GONE;
    u.pid = pid;
    u.host = host;
    publishers[&robot]
        .send_copy(u)
        .map_err(ipc("bridge publishing a gone"))?;
    *fired += 1;
    Ok(())
}

/// `launch host`: what a host that runs agents for the world's host does.
#[derive(Debug, Clone)]
pub struct HostOptions {
    /// The program that acts as agent (`<exe> agent`).
    pub exe: PathBuf,
    /// Where the host keeps each run's scenario and agents.log.
    pub dir: PathBuf,
    /// Agents of a run whose world's host has been silent this long are stopped.
    pub world_timeout: Duration,
}

/// Serves start requests until `stop` is set; each run goes on in its own threads.
pub fn serve(
    file: &HostsFile,
    me: u32,
    opts: &HostOptions,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let name = file.names()[me as usize].clone();
    let session = session(file, me)?;
    let queryable = session
        .declare_queryable(keys::start(&name))
        .wait()
        .map_err(zerr("declaring the start queryable"))?;
    tracing::info!(host = %name, endpoint = %file.endpoints()[me as usize], "host ready");
    let runs: Arc<Mutex<BTreeMap<String, HostRun>>> = Default::default();
    while !stop.load(Ordering::SeqCst) {
        let query = match queryable.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(q)) => q,
            Ok(None) => {
                reap(&runs);
                continue;
            }
            Err(_) => break,
        };
        let reply = match query
            .payload()
            .and_then(|p| decode::<StartRequest>(&p.to_bytes()))
        {
            Some(req) => start_run(file, me, &session, opts, &runs, req),
            None => StartReply::Refused("the request does not decode".into()),
        };
        if let StartReply::Refused(why) = &reply {
            tracing::warn!(host = %name, why, "start request refused");
        }
        let _ = query.reply(query.key_expr().clone(), encode(&reply)).wait();
    }
    let all: Vec<HostRun> = std::mem::take(&mut *runs.lock().unwrap_or_else(|e| e.into_inner()))
        .into_values()
        .collect();
    for r in &all {
        r.stop.store(true, Ordering::SeqCst);
    }
    for r in all {
        let _ = r.thread.join();
    }
    Ok(())
}

/// One run on a host.
struct HostRun {
    stop: Arc<AtomicBool>,
    pids: Arc<Mutex<Vec<(u32, u32)>>>,
    thread: JoinHandle<()>,
}

fn reap(runs: &Mutex<BTreeMap<String, HostRun>>) {
    let mut runs = runs.lock().unwrap_or_else(|e| e.into_inner());
    let ended: Vec<String> = runs
        .iter()
        .filter(|(_, r)| r.thread.is_finished())
        .map(|(k, _)| k.clone())
        .collect();
    for k in ended {
        if let Some(r) = runs.remove(&k) {
            let _ = r.thread.join();
        }
    }
}

fn start_run(
    file: &HostsFile,
    me: u32,
    session: &zenoh::Session,
    opts: &HostOptions,
    runs: &Arc<Mutex<BTreeMap<String, HostRun>>>,
    req: StartRequest,
) -> StartReply {
    reap(runs);
    if let Some(r) = runs
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(&req.run_id)
    {
        // A repeated request (its answer was lost): the run goes on.
        return StartReply::Started(r.pids.lock().unwrap_or_else(|e| e.into_inner()).clone());
    }
    if req.protocol_version != shm::PROTOCOL_VERSION {
        return StartReply::Refused(format!(
            "the world's host speaks protocol version {}, this host {}",
            req.protocol_version,
            shm::PROTOCOL_VERSION
        ));
    }
    if req.host != me {
        return StartReply::Refused(format!(
            "the request is for host index {}, this is host {me} of its hosts file",
            req.host
        ));
    }
    let req_id = req.run_id.clone();
    let prepared = match prepare(file, me, opts, &req) {
        Ok(p) => p,
        Err(e) => return StartReply::Refused(e),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let pids = Arc::new(Mutex::new(Vec::new()));
    let (started_tx, started_rx) = mpsc::channel();
    let thread = {
        let (session, stop, pids, opts) =
            (session.clone(), stop.clone(), pids.clone(), opts.clone());
        let name = file.names()[me as usize].clone();
        std::thread::spawn(move || {
            let run_id = req.run_id.clone();
            if let Err(e) = host_run(
                &session, &name, &opts, req, prepared, &stop, &pids, started_tx,
            ) {
                tracing::error!(run = %run_id, "{e}");
            }
        })
    };
    match started_rx.recv_timeout(Duration::from_secs(30)) {
        Ok(Ok((run_id, started))) => {
            runs.lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(run_id, HostRun { stop, pids, thread });
            StartReply::Started(started)
        }
        Ok(Err(e)) => {
            let _ = thread.join();
            StartReply::Refused(e)
        }
        Err(_) => {
            // Stopped, and joined by the next reap.
            stop.store(true, Ordering::SeqCst);
            runs.lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(format!("{}-late", req_id), HostRun { stop, pids, thread });
            StartReply::Refused("the run did not start within 30 s".into())
        }
    }
}

/// A run's id and its agents (robot, pid), once started; why not otherwise.
type Started = Result<(String, Vec<(u32, u32)>), String>;

/// What a host checked and wrote before starting a run's agents.
struct Prepared {
    run: RunId,
    scenario: Scenario,
    scenario_file: PathBuf,
    dir: PathBuf,
}

fn prepare(
    file: &HostsFile,
    me: u32,
    opts: &HostOptions,
    req: &StartRequest,
) -> Result<Prepared, String> {
    let run = RunId::new(&req.run_id).map_err(|e| e.to_string())?;
    let dir = opts.dir.join(run.as_str());
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let scenario_file = dir.join("scenario.toml");
    std::fs::write(&scenario_file, &req.scenario)
        .map_err(|e| format!("writing {}: {e}", scenario_file.display()))?;
    let scenario = protocol::ScenarioArgs::file(&scenario_file)
        .build()
        .map_err(|e| format!("the scenario: {e}"))?;
    let plan = file.plan(scenario.robots).map_err(|e| e.to_string())?;
    let mine: Vec<u32> = plan.robots_of(me).iter().map(|&r| r as u32).collect();
    if mine != req.robots {
        return Err(format!(
            "the world's host asks for robots {:?}, this host's hosts file gives it {mine:?}: the files differ",
            req.robots
        ));
    }
    if run.live_nodes() > 0 {
        return Err(format!("run id {} is in use on this host", run.as_str()));
    }
    run.remove_leftovers();
    Ok(Prepared {
        run,
        scenario,
        scenario_file,
        dir,
    })
}

/// One run on a host: its agents, the two relays, and the reports.
#[allow(clippy::too_many_arguments)]
fn host_run(
    session: &zenoh::Session,
    name: &str,
    opts: &HostOptions,
    req: StartRequest,
    p: Prepared,
    stop: &AtomicBool,
    pids: &Mutex<Vec<(u32, u32)>>,
    started: mpsc::Sender<Started>,
) -> Result<(), BridgeError> {
    let n = p.scenario.robots;
    let run = &p.run;
    // The agents look for their world's registry entry when it is silent: here, this host's
    // bridge stands for the world.
    let entry = RunEntry::for_this_world(run, req.mode.as_str(), n, None, p.scenario.hash());
    entry.register().map_err(|e| BridgeError::Io {
        what: "registering the run".into(),
        source: e,
    })?;
    let result = relay_and_supervise(session, name, opts, &req, &p, stop, pids, &started);
    if let Err(e) = &result {
        let _ = started.send(Err(e.to_string()));
    }
    RunEntry::unregister(run.as_str());
    run.remove_leftovers();
    result
}

#[allow(clippy::too_many_arguments)]
fn relay_and_supervise(
    session: &zenoh::Session,
    name: &str,
    opts: &HostOptions,
    req: &StartRequest,
    p: &Prepared,
    stop: &AtomicBool,
    pids: &Mutex<Vec<(u32, u32)>>,
    started: &mpsc::Sender<Started>,
) -> Result<(), BridgeError> {
    let n = p.scenario.robots;
    let run = &p.run;
    let heard = Arc::new(Mutex::new(Instant::now()));
    let done = Arc::new(AtomicBool::new(false));
    let relays_stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let down = {
        let (session, run, heard, done, stop, ready) = (
            session.clone(),
            run.clone(),
            heard.clone(),
            done.clone(),
            relays_stop.clone(),
            ready_tx.clone(),
        );
        let name = name.to_string();
        let near_words = req.near_words as usize;
        std::thread::spawn(move || {
            host_down(
                &session, &run, &name, n, near_words, &heard, &done, &stop, ready,
            )
        })
    };
    let up = {
        let (session, run, stop, ready) =
            (session.clone(), run.clone(), relays_stop.clone(), ready_tx);
        let (name, robots, host) = (name.to_string(), req.robots.clone(), req.host);
        std::thread::spawn(move || host_up(&session, &run, &name, n, host, &robots, &stop, ready))
    };
    let mut relays = vec![down, up];
    let stop_relays = |relays: &mut Vec<JoinHandle<Result<(), BridgeError>>>| {
        relays_stop.store(true, Ordering::SeqCst);
        let mut first = None;
        for t in relays.drain(..) {
            if let Ok(Err(e)) = t.join() {
                first.get_or_insert(e);
            }
        }
        first
    };
    for _ in 0..2 {
        if ready_rx.recv_timeout(Duration::from_secs(30)).is_err() {
            return Err(stop_relays(&mut relays).unwrap_or(BridgeError::Host {
                host: name.to_string(),
                detail: "the relays did not start".into(),
            }));
        }
    }
    let status_pub = session
        .declare_publisher(keys::status(name, run.as_str()))
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(zerr("declaring the status publisher"))?;
    let log = std::fs::File::create(p.dir.join("agents.log")).map_err(|e| BridgeError::Io {
        what: "creating agents.log".into(),
        source: e,
    })?;
    let program = AgentProgram::find(&opts.exe);
    let spawn = |robot: u32| -> Result<Child, BridgeError> {
        let extra = req
            .agent_args
            .iter()
            .filter(|(r, _)| *r == robot)
            .flat_map(|(_, a)| a);
        program
            .command()
            .args(["--run-id", run.as_str(), "--mode", req.mode.as_str()])
            .args(["--robot", &robot.to_string()])
            .arg("--scenario")
            .arg(&p.scenario_file)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log.try_clone().map_err(|e| BridgeError::Io {
                what: "sharing agents.log".into(),
                source: e,
            })?)
            .spawn()
            .map_err(|e| BridgeError::Io {
                what: format!("starting agent {robot}"),
                source: e,
            })
    };
    let mut agents: Vec<(u32, Child)> = Vec::new();
    for &r in &req.robots {
        match spawn(r) {
            Ok(c) => agents.push((r, c)),
            Err(e) => {
                for (_, c) in &mut agents {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                let _ = stop_relays(&mut relays);
                return Err(e);
            }
        }
    }
    let list = |agents: &[(u32, Child)]| agents.iter().map(|(r, c)| (*r, c.id())).collect();
    *pids.lock().unwrap_or_else(|e| e.into_inner()) = list(&agents);
    let _ = started.send(Ok((run.as_str().to_string(), list(&agents))));
    tracing::info!(run = %run, robots = ?req.robots, "agents started");

    let mut exited: Vec<Option<std::process::ExitStatus>> = vec![None; agents.len()];
    let mut restarts = vec![0u32; agents.len()];
    let mut events: Vec<HostEvent> = Vec::new();
    let mut ended: Vec<(u32, u32)> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let mut last_status = Instant::now() - STATUS_EVERY;
    let mut killed = false;
    let mut ended_at: Option<Instant> = None;
    let status = |robots: Vec<(u32, u32, bool)>,
                  events: &[HostEvent],
                  ended: &[(u32, u32)],
                  finished: bool,
                  failed: &[String]| HostStatus {
        host: req.host,
        run_id: run.as_str().to_string(),
        robots,
        events: events.to_vec(),
        ended: ended.to_vec(),
        finished,
        failed: failed.to_vec(),
    };
    loop {
        let mut restarted = false;
        for (k, (robot, child)) in agents.iter_mut().enumerate() {
            if exited[k].is_some() {
                continue;
            }
            let Ok(Some(s)) = child.try_wait() else {
                continue;
            };
            let over = done.load(Ordering::SeqCst);
            if s.success() || over || killed {
                exited[k] = Some(s);
                if !s.success() && over && !killed {
                    failed.push(format!("agent {robot} ({s})"));
                }
                continue;
            }
            let pid = child.id();
            tracing::warn!(robot = *robot, pid, %s, "agent exited during the run");
            events.push(HostEvent {
                robot: *robot,
                kind: HostEventKind::Exited,
                detail: format!("host {name}, pid {pid}: {s}"),
                unix_ms: world::unix_ms(),
            });
            ended.push((*robot, pid));
            // Reported before a new process starts, so that the world knows the old one gone
            // by the time the new one says hello.
            let report = status(Vec::new(), &events, &ended, false, &failed);
            let _ = status_pub.put(encode(&report)).wait();
            if req.restart && restarts[k] < req.max_restarts {
                restarts[k] += 1;
                let c = spawn(*robot)?;
                events.push(HostEvent {
                    robot: *robot,
                    kind: HostEventKind::Restarted,
                    detail: format!(
                        "host {name}, pid {} (restart {} of at most {})",
                        c.id(),
                        restarts[k],
                        req.max_restarts
                    ),
                    unix_ms: world::unix_ms(),
                });
                *child = c;
                restarted = true;
                last_status = Instant::now() - STATUS_EVERY;
            } else {
                exited[k] = Some(s);
            }
        }
        if restarted {
            *pids.lock().unwrap_or_else(|e| e.into_inner()) = list(&agents);
        }
        let all_exited = exited.iter().all(Option::is_some);
        let silent = heard.lock().unwrap_or_else(|e| e.into_inner()).elapsed();
        if done.load(Ordering::SeqCst) {
            ended_at.get_or_insert_with(Instant::now);
        }
        let lingering = ended_at.is_some_and(|t| t.elapsed() > AFTER_END);
        if !killed && (stop.load(Ordering::SeqCst) || silent > opts.world_timeout || lingering) {
            if lingering {
                tracing::warn!(run = %run, "agents still running after the run's end: stopping them");
            }
            if silent > opts.world_timeout {
                tracing::warn!(run = %run, silent_s = silent.as_secs_f64(), "the world's host went silent: stopping the agents");
            }
            killed = true;
            for (k, (_, c)) in agents.iter().enumerate() {
                if exited[k].is_none() {
                    let _ = nix::sys::signal::kill(
                        nix::unistd::Pid::from_raw(c.id() as i32),
                        nix::sys::signal::Signal::SIGTERM,
                    );
                }
            }
        }
        if last_status.elapsed() >= STATUS_EVERY || all_exited {
            last_status = Instant::now();
            let robots = agents
                .iter()
                .enumerate()
                .map(|(k, (r, c))| (*r, c.id(), exited[k].is_none()))
                .collect();
            let report = status(robots, &events, &ended, all_exited, &failed);
            let _ = status_pub.put(encode(&report)).wait();
        }
        if all_exited {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let error = stop_relays(&mut relays);
    run.remove_leftovers();
    // The last report says the run is removed here; sent a few times, as reports may be dropped.
    let robots = agents.iter().map(|(r, c)| (*r, c.id(), false)).collect();
    let report = status(robots, &events, &ended, true, &failed);
    for _ in 0..3 {
        let _ = status_pub.put(encode(&report)).wait();
        std::thread::sleep(Duration::from_millis(20));
    }
    match error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// A host, downstream: publishes the world's frames on this host's shared memory and rings its bell.
#[allow(clippy::too_many_arguments)]
fn host_down(
    session: &zenoh::Session,
    run: &RunId,
    name: &str,
    n: usize,
    near_words: usize,
    heard: &Mutex<Instant>,
    done: &AtomicBool,
    stop: &AtomicBool,
    ready: mpsc::Sender<()>,
) -> Result<(), BridgeError> {
    let node = run.quiet_node("bridge-down", true)?;
    let services = Services::open(&node, run, n)?;
    let subscriber = session
        .declare_subscriber(keys::down(run.as_str(), name))
        .wait()
        .map_err(zerr("declaring the downlink subscriber"))?;
    // Sized as the world sizes its own, and made before any agent starts, as on its host.
    let ports = services.world_ports(n, 2 * near_words)?;
    let bell = Bell::open_or_create(run)?;
    let _ = ready.send(());
    while !stop.load(Ordering::SeqCst) {
        let sample = match subscriber.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        *heard.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
        tracing::debug!(bytes = sample.payload().len(), "frame received");
        let Some(frame) = decode::<Downlink>(&sample.payload().to_bytes()) else {
            tracing::warn!(run = %run, "a frame from the world's host does not decode");
            continue;
        };
        if frame.is_empty() {
            continue;
        }
        for (h, batch) in &frame.alpha {
            let mut s = ports
                .alpha
                .loan_slice_uninit(batch.len())
                .map_err(ipc("loaning α relay"))?;
            *s.user_header_mut() = *h;
            s.write_from_slice(batch)
                .send()
                .map_err(ipc("sending α relay"))?;
        }
        for (h, words) in &frame.near {
            if words.len() > ports.near_capacity {
                tracing::warn!(run = %run, words = words.len(), "neighbour lists larger than the world's");
                continue;
            }
            let mut s = ports
                .near
                .loan_slice_uninit(words.len())
                .map_err(ipc("loaning neighbour lists"))?;
            *s.user_header_mut() = *h;
            s.write_from_slice(words)
                .send()
                .map_err(ipc("sending neighbour lists"))?;
        }
        let mut last = false;
        for (h, entries) in &frame.state {
            let mut s = ports
                .state
                .loan_slice_uninit(entries.len())
                .map_err(ipc("loaning snapshot"))?;
            *s.user_header_mut() = *h;
            s.write_from_slice(entries)
                .send()
                .map_err(ipc("sending snapshot"))?;
            last |= h.done();
        }
        bell.ring();
        ports
            .notifier
            .notify()
            .map_err(ipc("notifying listeners"))?;
        if last {
            done.store(true, Ordering::SeqCst);
        }
    }
    Ok(())
}

/// A host, upstream: relays its agents' uplinks to the world's host.
#[allow(clippy::too_many_arguments)]
fn host_up(
    session: &zenoh::Session,
    run: &RunId,
    name: &str,
    n: usize,
    host: u32,
    robots: &[u32],
    stop: &AtomicBool,
    ready: mpsc::Sender<()>,
) -> Result<(), BridgeError> {
    let node = run.quiet_node("bridge-up", false)?;
    let services = Services::open(&node, run, n)?;
    let groups: BTreeSet<usize> = robots
        .iter()
        .map(|&r| shm::input_group(r as usize))
        .collect();
    let mut subs = Vec::new();
    for &g in &groups {
        let service = services.input[g]
            .as_ref()
            .expect("open() opens every group");
        subs.push(
            service
                .subscriber_builder()
                .create()
                .map_err(ipc("bridge input subscriber"))?,
        );
    }
    let bell = Bell::open_or_create(run)?;
    let publisher = session
        .declare_publisher(keys::up(run.as_str(), name))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr("declaring the uplink publisher"))?;
    let _ = ready.send(());
    let mine: HashSet<u32> = robots.iter().copied().collect();
    let mut batch = UplinkBatch::default();
    // This bridge is its host's collector: it sleeps until an agent's uplink is in.
    let mut seen = bell.arrivals();
    while !stop.load(Ordering::SeqCst) {
        bell.wait_arrivals(seen, 1, NAP);
        seen = bell.arrivals();
        batch.uplinks.clear();
        for s in &subs {
            while let Some(u) = s.receive().map_err(ipc("bridge receiving inputs"))? {
                let mut u = *u.payload();
                // Only this host's robots, and never a "gone": that is the world host's word.
                if mine.contains(&u.robot) && u.kind != Uplink::GONE {
                    u.host = host;
                    batch.uplinks.push(u);
                }
            }
        }
        if !batch.uplinks.is_empty() {
            publisher
                .put(encode(&batch))
                .wait()
                .map_err(zerr("sending uplinks"))?;
        }
    }
    Ok(())
}

/// The default directory a host keeps its runs' scenarios and logs in.
pub fn host_dir() -> PathBuf {
    shm::base_dir().join("hosts")
}

/// Reads and checks a hosts file for a run of N robots.
impl HostsRun {
    /// Reads the hosts file at `path`, plans which host runs which of `robots`, and opens the
    /// world's host's Zenoh session.
    pub fn connect(
        path: &Path,
        robots: usize,
        link_timeout: Duration,
    ) -> Result<Self, BridgeError> {
        let (file, plan) = plan(path, robots)?;
        let session = session(&file, 0)?;
        Ok(Self {
            plan,
            session,
            link_timeout,
        })
    }
}

pub fn plan(path: &Path, robots: usize) -> Result<(HostsFile, HostsPlan), BridgeError> {
    let file = HostsFile::read(path)?;
    let plan = file.plan(robots)?;
    Ok((file, plan))
}
