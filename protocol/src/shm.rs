//! The shared-memory contract between the world and the agents: the protocol version, the run
//! namespace and its iceoryx2 config, the messages that only travel over shared memory, and the
//! services, sized from N on their builders so that both sides open them identically.
//!
//! Topology (connections grow linearly in N):
//! - `<run>/world/state`: the world publishes one snapshot per tick ([`SnapshotHeader`] +
//!   `[SnapshotEntry; N]`) and notifies the event service of the same name; every agent listens.
//! - `<run>/world/near`: just before each snapshot, the world publishes who is near whom at that
//!   tick ([`NearHeader`] + `[u32]`: N + 1 offsets, the neighbour lists, the robots down; see
//!   [`crate::near`]), so that each agent visits only the robots that can matter to it.
//! - `<run>/swarm/alpha`: the world relays the α broadcasts made at tick k, in effect from k+1
//!   ([`AlphaHeader`] + `[ScaleBroadcast]`), published just before the snapshot of tick k+1.
//! - `<run>/agent/input`: every agent publishes its [`Uplink`] (hello, then one input per tick,
//!   carrying its own broadcast) and notifies the event service of the same name; the world listens.

use crate::message::{ControlInput, Member, RobotState, ScaleBroadcast, Sensed};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use serde::{Deserialize, Serialize};
use std::path::{Path as FsPath, PathBuf};

/// Bumped whenever a message layout or the meaning of a field changes.
pub const PROTOCOL_VERSION: u32 = 6;

/// The largest event id of `world/state`'s event service.
pub const EVENT_ID_MAX: usize = 1;

/// Extra subscriber, publisher, listener and node slots for inspectors beyond the run's own ports.
pub const SPARE_PORTS: usize = 4;

/// Header of a state snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::SnapshotHeader")]
pub struct SnapshotHeader {
    pub protocol_version: u32,
    /// [`SnapshotHeader::DONE`] on the last snapshot, after the last tick.
    pub flags: u32,
    pub tick: u64,
    /// t = tick · dt.
    pub t: f64,
    pub scenario_hash: u64,
    pub robots: u32,
    /// How many α broadcasts are in effect at this tick (relayed on `swarm/alpha`).
    pub broadcasts: u32,
    /// 0, then 1, 2, ... when the world issues the tick again because a robot went down while
    /// it collected inputs: agents redo the tick from their state before it.
    pub attempt: u32,
    /// How many robots are down at this tick ([`SnapshotEntry::status`]).
    pub down: u32,
}

impl SnapshotHeader {
    /// The run is over; agents exit.
    pub const DONE: u32 = 1;

    pub fn done(&self) -> bool {
        self.flags & Self::DONE != 0
    }
}

/// One robot in a snapshot: its state and what the world's sensors report of it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::SnapshotEntry")]
pub struct SnapshotEntry {
    pub state: RobotState,
    pub sensed: Sensed,
    /// [`SnapshotEntry::UP`] or [`SnapshotEntry::DOWN`].
    pub status: u32,
    /// The process whose inputs the world takes for this robot (0 when none, or in process):
    /// a restarted agent waits until it is its own.
    pub owner: u32,
}

impl SnapshotEntry {
    /// The robot's controller runs; it takes part in the coupling.
    pub const UP: u32 = 0;
    /// The robot's controller is gone: the world brakes it with its local damping only, and it
    /// is no one's neighbour.
    pub const DOWN: u32 = 1;
}

impl Member for SnapshotEntry {
    fn state(&self) -> &RobotState {
        &self.state
    }
    fn up(&self) -> bool {
        self.status == Self::UP
    }
}

/// Header of an α relay: the broadcasts made at `effective_tick - 1`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::AlphaHeader")]
pub struct AlphaHeader {
    pub effective_tick: u64,
    pub count: u32,
    pub reserved: u32,
}

/// Header of the neighbour lists of one tick (and attempt): the payload is `robots + 1` offsets,
/// `entries` neighbour indices and `down` robot indices, as [`crate::Near::words`] lays them out.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::NearHeader")]
pub struct NearHeader {
    pub tick: u64,
    pub attempt: u32,
    pub robots: u32,
    pub entries: u32,
    pub down: u32,
    /// The lists hold every robot within this distance, m. Infinite, with no entries, when the
    /// lists did not fit the publisher's memory: every robot counts as near every other.
    pub reach: f64,
}

/// What an agent sends to the world.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::Uplink")]
pub struct Uplink {
    /// [`Uplink::HELLO`] or [`Uplink::INPUT`].
    pub kind: u32,
    pub protocol_version: u32,
    pub scenario_hash: u64,
    pub robot: u32,
    pub pid: u32,
    /// 1 when `broadcast` holds the robot's publication for this tick.
    pub has_broadcast: u32,
    /// The [`SnapshotHeader::attempt`] this input answers.
    pub attempt: u32,
    /// The host that runs the sender, by its index in the run's hosts file: 0 on the world's
    /// host (where `pid` is a process of the world's machine); set by the bridge that relays it.
    pub host: u32,
    pub reserved: u32,
    pub input: ControlInput,
    pub broadcast: ScaleBroadcast,
    /// The sender's waits for a wake-up so far (see [`crate::wake::WakeCounts`]).
    pub wakeups: crate::wake::WakeCounts,
}

impl Uplink {
    /// An agent announces itself.
    pub const HELLO: u32 = 1;
    /// An agent's input for one tick.
    pub const INPUT: u32 = 2;
    /// The process `pid` of host `host` no longer runs the robot: its host says it is gone, or
    /// the host itself went silent (sent by the world host's bridge, never by an agent).
    pub const GONE: u32 = 3;

    fn base(kind: u32, robot: u32, scenario_hash: u64) -> Self {
        Self {
            kind,
            protocol_version: PROTOCOL_VERSION,
            scenario_hash,
            robot,
            pid: own_pid(),
            has_broadcast: 0,
            attempt: 0,
            host: 0,
            reserved: 0,
            input: ControlInput::default(),
            broadcast: ScaleBroadcast {
                effective_tick: 0,
                sender: robot,
                reserved: 0,
                alpha: 0.0,
                gamma: 0.0,
            },
            wakeups: Default::default(),
        }
    }

    pub fn hello(robot: u32, scenario_hash: u64) -> Self {
        Self::base(Self::HELLO, robot, scenario_hash)
    }

    pub fn input(
        input: ControlInput,
        broadcast: Option<ScaleBroadcast>,
        scenario_hash: u64,
    ) -> Self {
        let mut u = Self::base(Self::INPUT, input.robot, scenario_hash);
        u.input = input;
        if let Some(b) = broadcast {
            u.has_broadcast = 1;
            u.broadcast = b;
        }
        u
    }

    pub fn broadcast(&self) -> Option<ScaleBroadcast> {
        (self.has_broadcast != 0).then_some(self.broadcast)
    }
}

/// Sleeps `d` on `node` (zero: only looks): false when SIGINT or SIGTERM asked this process to
/// stop (a node of [`RunId::node`] takes those over).
pub fn sleep_unless_stopped(node: &Node<ipc::Service>, d: std::time::Duration) -> bool {
    !matches!(
        node.wait(d),
        Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
    )
}

/// Whether SIGINT or SIGTERM asked this process to stop.
pub fn stop_requested(node: &Node<ipc::Service>) -> bool {
    !sleep_unless_stopped(node, std::time::Duration::ZERO)
}

/// This process's id, read once: `getpid` is a system call, and an agent names itself in
/// every uplink.
pub fn own_pid() -> u32 {
    static PID: std::sync::OnceLock<u32> = std::sync::OnceLock::new();
    *PID.get_or_init(std::process::id)
}

/// Why a shared-memory resource could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("run id '{0}' is invalid: use 1 to 48 letters, digits or '-'")]
    RunId(String),
    /// The source is iceoryx2's own error, printed after `what` in an error chain.
    #[error("{what}")]
    Iceoryx {
        what: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{what}: not opened")]
    NotOpened { what: String },
}

fn iox<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Iceoryx {
        what: what.into(),
        source: Box::new(e),
    }
}

/// This user's directory of run records, `/tmp/swp-<uid>`: one per user, so that users never
/// share (or block) each other's directories.
pub fn base_dir() -> PathBuf {
    PathBuf::from(format!("/tmp/swp-{}", nix::unistd::getuid()))
}

/// Where the iceoryx2 roots of this user's runs go: `/dev/shm` (or [`base_dir`] where there is
/// no /dev/shm), and the name each root starts with there. A run creates several files per
/// process in its root (node records, service configs, event sockets); in memory that costs no
/// file-system journal work, which on a disk was most of the CPU of starting 256 agents.
fn roots() -> &'static (PathBuf, String) {
    static ROOTS: std::sync::OnceLock<(PathBuf, String)> = std::sync::OnceLock::new();
    ROOTS.get_or_init(|| {
        if FsPath::new("/dev/shm").is_dir() {
            (
                PathBuf::from("/dev/shm"),
                format!("swp-{}-", nix::unistd::getuid()),
            )
        } else {
            (base_dir(), String::new())
        }
    })
}

/// Creates [`base_dir`] and `dir` readable by this user only (mode 0700).
fn private_dir(dir: &FsPath) -> std::io::Result<()> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    for d in [base_dir().as_path(), dir] {
        match std::fs::DirBuilder::new().mode(0o700).create(d) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(e),
        }
        let meta = std::fs::metadata(d)?;
        if meta.permissions().mode() & 0o077 != 0 {
            std::fs::set_permissions(d, std::fs::Permissions::from_mode(0o700))?;
        }
    }
    Ok(())
}

/// The namespace of one run: its services, its shared-memory prefix and its root directory.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId {
    id: String,
    tag: String,
}

impl RunId {
    pub fn new(id: &str) -> Result<Self, IpcError> {
        let ok = !id.is_empty()
            && id.len() <= 48
            && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-');
        if ok {
            Ok(Self {
                id: id.to_string(),
                tag: blake3::hash(id.as_bytes()).to_hex()[..10].to_string(),
            })
        } else {
            Err(IpcError::RunId(id.to_string()))
        }
    }

    /// A fresh id from the clock and the process id.
    pub fn generate() -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let id = format!("r{:x}-{:x}", nanos & 0xffff_ffff_ffff, std::process::id());
        Self::new(&id).expect("a generated id is valid")
    }

    /// This id with a suffix, e.g. one run id per mode.
    pub fn child(&self, suffix: &str) -> Result<Self, IpcError> {
        Self::new(&format!("{}-{suffix}", self.id))
    }

    pub fn as_str(&self) -> &str {
        &self.id
    }

    /// A short fixed-length tag of the id: iceoryx2 puts sockets at `<root>/<prefix><id>.event`,
    /// which must fit the 108 bytes of a unix socket path.
    pub fn tag(&self) -> String {
        self.tag.clone()
    }

    /// Every namespace with files on this machine (in /dev/shm or under [`base_dir`]), known by its
    /// tag only: enough to look for live nodes and to remove what is left.
    pub fn on_disk() -> Vec<RunId> {
        // Roots: `<tag>` under base_dir (as older versions kept them, and where there is no
        // /dev/shm), or `swp-<uid>-<tag>` in /dev/shm.
        let (dir, start) = roots();
        let mut tags: Vec<String> = [base_dir(), dir.clone()]
            .iter()
            .flat_map(|d| std::fs::read_dir(d).into_iter().flatten().flatten())
            .filter_map(|e| {
                let name = e.file_name().to_str()?.to_string();
                Some(
                    name.strip_prefix(start.as_str())
                        .unwrap_or(&name)
                        .to_string(),
                )
            })
            .collect();
        tags.extend(
            std::fs::read_dir("/dev/shm")
                .into_iter()
                .flatten()
                .flatten()
                .filter_map(|e| {
                    let name = e.file_name().to_str()?.to_string();
                    let rest = name.strip_prefix("swp_")?;
                    Some(rest.get(..10)?.to_string())
                }),
        );
        tags.sort();
        tags.dedup();
        tags.into_iter()
            .filter(|t| t.len() == 10 && t.chars().all(|c| c.is_ascii_hexdigit()))
            .map(|tag| RunId {
                id: format!("tag-{tag}"),
                tag,
            })
            .collect()
    }

    /// Prefix of every file of this run in /dev/shm. Tags have a fixed length, so no prefix is
    /// a prefix of another run's.
    pub fn prefix(&self) -> String {
        format!("swp_{}_", self.tag())
    }

    /// iceoryx2's root directory for this run.
    pub fn root(&self) -> PathBuf {
        let (dir, start) = roots();
        dir.join(format!("{start}{}", self.tag()))
    }

    /// `<run>/<suffix>`.
    pub fn service_name(&self, suffix: &str) -> Result<ServiceName, IpcError> {
        let name = format!("{}/{suffix}", self.id);
        ServiceName::new(&name).map_err(iox(format!("service name {name}")))
    }

    /// The iceoryx2 config of this run. Only the world removes dead nodes: with N agents
    /// scanning each other at creation, start-up would grow as N^2.
    pub fn config(&self, cleanup_dead_nodes: bool) -> Result<Config, IpcError> {
        let mut cfg = Config::default();
        cfg.global.prefix =
            FileName::new(self.prefix().as_bytes()).map_err(iox("iceoryx2 prefix"))?;
        let root = format!("{}/", self.root().display());
        cfg.global
            .set_root_path(&Path::new(root.as_bytes()).map_err(iox("iceoryx2 root path"))?);
        cfg.global.node.cleanup_dead_nodes_on_creation = cleanup_dead_nodes;
        cfg.global.node.cleanup_dead_nodes_on_destruction = cleanup_dead_nodes;
        cfg.global.service.cleanup_dead_nodes_on_open = cleanup_dead_nodes;
        Ok(cfg)
    }

    /// Creates a node of this run; it takes over SIGINT and SIGTERM (see [`waitset`]).
    pub fn node(
        &self,
        name: &str,
        cleanup_dead_nodes: bool,
    ) -> Result<Node<ipc::Service>, IpcError> {
        self.node_with(
            name,
            cleanup_dead_nodes,
            SignalHandlingMode::HandleTerminationRequests,
        )
    }

    /// Creates a node of this run in a process that handles its signals itself (a launcher,
    /// a bridge thread): iceoryx2 installs no signal handler.
    pub fn quiet_node(
        &self,
        name: &str,
        cleanup_dead_nodes: bool,
    ) -> Result<Node<ipc::Service>, IpcError> {
        self.node_with(name, cleanup_dead_nodes, SignalHandlingMode::Disabled)
    }

    fn node_with(
        &self,
        name: &str,
        cleanup_dead_nodes: bool,
        signals: SignalHandlingMode,
    ) -> Result<Node<ipc::Service>, IpcError> {
        let cfg = self.config(cleanup_dead_nodes)?;
        private_dir(&self.root()).map_err(iox(format!("creating {}", self.root().display())))?;
        let node_name = NodeName::new(name).map_err(iox(format!("node name {name}")))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(signals)
            .create::<ipc::Service>()
            .map_err(iox(format!("creating node {name}")))
            // Only the run's owners (the world, a host's bridge: the nodes that clean up dead
            // ones) look for the segment: it takes a scan of /dev/shm, which from every agent
            // would make start-up O(N²) in directory entries.
            .inspect(|_| {
                if cleanup_dead_nodes {
                    self.restrict_global_segment()
                }
            })
    }

    /// iceoryx2 creates its node counter (`<prefix>node.<version>.global_mgmt`) readable and
    /// writable by everyone; a run's processes are all this user's, so it is made 0600.
    fn restrict_global_segment(&self) {
        use std::os::unix::fs::PermissionsExt;
        let prefix = self.prefix();
        for e in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with(&prefix) && name.ends_with(".global_mgmt") {
                let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
            }
        }
    }

    /// How many processes of this run are alive (nodes whose process still runs).
    pub fn live_nodes(&self) -> usize {
        if !self.root().exists() {
            return 0;
        }
        let Ok(cfg) = self.config(false) else {
            return 0;
        };
        let mut alive = 0;
        let _ = Node::<ipc::Service>::list(&cfg, |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// Whether the node named `name` is alive: None when no such node is registered.
    pub fn node_alive(&self, name: &str) -> Option<bool> {
        let cfg = self.config(false).ok()?;
        let mut found = None;
        let _ = Node::<ipc::Service>::list(&cfg, |state| {
            let (alive, details) = match &state {
                NodeState::Alive(v) => (true, v.details().clone()),
                NodeState::Dead(v) => (false, v.details().clone()),
                _ => return CallbackProgression::Continue,
            };
            if details.is_some_and(|d| d.name().as_str() == name) {
                found = Some(found.unwrap_or(false) || alive);
            }
            CallbackProgression::Continue
        });
        found
    }

    /// The names of this run's live nodes, and of its dead ones, whose stale resources (ports
    /// of a process that was killed) it removes so that a restarted process finds room.
    pub fn sweep_nodes(&self) -> NodeSweep {
        let mut sweep = NodeSweep::default();
        let Ok(cfg) = self.config(false) else {
            return sweep;
        };
        let _ = Node::<ipc::Service>::list(&cfg, |state| {
            let name = |d: &Option<iceoryx2::node::NodeDetails>| {
                d.as_ref().map(|d| d.name().as_str().to_string())
            };
            match state {
                NodeState::Alive(v) => sweep.alive.extend(name(v.details())),
                NodeState::Dead(v) => {
                    sweep.dead.extend(name(v.details()));
                    let _ = v.try_remove_stale_resources();
                }
                _ => {}
            }
            CallbackProgression::Continue
        });
        sweep
    }

    /// Files of this run still in /dev/shm, and the root directory if it exists.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let mut out: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| e.path())
            .collect();
        if self.root().exists() {
            out.push(self.root());
        }
        out
    }

    /// Removes everything this run left in /dev/shm and its root directory; returns how many.
    /// Call it only when no process of the run is alive.
    pub fn remove_leftovers(&self) -> usize {
        let mut n = 0;
        for p in self.leftovers() {
            let removed = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            n += removed.is_ok() as usize;
        }
        n
    }
}

/// What [`RunId::sweep_nodes`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeSweep {
    pub alive: Vec<String>,
    pub dead: Vec<String>,
}

impl NodeSweep {
    pub fn is_alive(&self, name: &str) -> bool {
        self.alive.iter().any(|n| n == name)
    }
}

/// A live run as recorded in the per-user registry, so that inspectors and other programs
/// (iceoryx2's own tools and bindings among them) can find and attach to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEntry {
    pub run_id: String,
    pub mode: String,
    pub robots: usize,
    pub world_pid: u32,
    /// The run directory the world writes to, if any.
    pub out: Option<PathBuf>,
    /// iceoryx2 `global.prefix`.
    pub prefix: String,
    /// iceoryx2 `global.root-path`.
    pub root_path: PathBuf,
    pub protocol_version: u32,
    pub scenario_hash: u64,
    pub started_unix_s: u64,
}

impl RunEntry {
    /// The entry of a run whose world is this process.
    pub fn for_this_world(
        run: &RunId,
        mode: &str,
        robots: usize,
        out: Option<PathBuf>,
        scenario_hash: u64,
    ) -> Self {
        Self {
            run_id: run.as_str().to_string(),
            mode: mode.to_string(),
            robots,
            world_pid: std::process::id(),
            out,
            prefix: run.prefix(),
            root_path: run.root(),
            protocol_version: PROTOCOL_VERSION,
            scenario_hash,
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
        }
    }

    pub fn run(&self) -> Result<RunId, IpcError> {
        RunId::new(&self.run_id)
    }

    /// Whether the run's world process is still alive.
    pub fn is_alive(&self) -> bool {
        PathBuf::from(format!("/proc/{}", self.world_pid)).exists()
            && self.run().is_ok_and(|r| r.live_nodes() > 0)
    }
}

/// The per-user directory of live runs: `$XDG_RUNTIME_DIR/swarm-passivity/runs`, else
/// `~/.local/state/swarm-passivity/runs`, else `<base_dir>/runs`.
pub fn registry_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        return PathBuf::from(d).join("swarm-passivity/runs");
    }
    if let Some(h) = std::env::var_os("HOME").filter(|h| !h.is_empty()) {
        return PathBuf::from(h).join(".local/state/swarm-passivity/runs");
    }
    base_dir().join("runs")
}

impl RunEntry {
    fn path(run_id: &str) -> PathBuf {
        registry_dir().join(format!("{run_id}.toml"))
    }

    /// Adds this run to the registry.
    pub fn register(&self) -> std::io::Result<PathBuf> {
        let path = Self::path(&self.run_id);
        std::fs::create_dir_all(registry_dir())?;
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(&path, text)?;
        Ok(path)
    }

    /// Removes a run from the registry.
    pub fn unregister(run_id: &str) {
        let _ = std::fs::remove_file(Self::path(run_id));
    }

    /// The registry entry of one run id, if its world registered it.
    pub fn find(run_id: &str) -> Option<RunEntry> {
        toml::from_str(&std::fs::read_to_string(Self::path(run_id)).ok()?).ok()
    }

    /// Whether the world process of this entry still exists (one system call; on this host).
    pub fn world_process_alive(&self) -> bool {
        match nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.world_pid as i32), None) {
            Ok(()) => true,
            Err(e) => e == nix::errno::Errno::EPERM,
        }
    }

    /// Every registered run (alive or not), oldest first.
    pub fn all() -> Vec<RunEntry> {
        let mut out: Vec<RunEntry> = std::fs::read_dir(registry_dir())
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| toml::from_str(&std::fs::read_to_string(e.path()).ok()?).ok())
            .collect();
        out.sort_by(|a, b| (a.started_unix_s, &a.run_id).cmp(&(b.started_unix_s, &b.run_id)));
        out
    }

    /// The registered runs that are alive.
    pub fn live() -> Vec<RunEntry> {
        Self::all().into_iter().filter(RunEntry::is_alive).collect()
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.id)
    }
}

pub type StateService =
    publish_subscribe::PortFactory<ipc::Service, [SnapshotEntry], SnapshotHeader>;
pub type AlphaService = publish_subscribe::PortFactory<ipc::Service, [ScaleBroadcast], AlphaHeader>;
pub type NearService = publish_subscribe::PortFactory<ipc::Service, [u32], NearHeader>;
pub type InputService = publish_subscribe::PortFactory<ipc::Service, Uplink, ()>;
pub type EventService = event::PortFactory<ipc::Service>;

/// The services of one run, opened or created with capacities derived from N.
pub struct Services {
    pub state: StateService,
    /// `<run>/world/state` as an event, notified once per tick for iceoryx2's own tools and
    /// bindings (the Python example); the run's processes wait on the run's bell instead
    /// ([`crate::wake::Bell`]). None for an agent, which never opens it.
    pub state_event: Option<EventService>,
    pub near: NearService,
    pub alpha: AlphaService,
    /// `<run>/agent/input/<g>`, by group g ([`input_group`]); None for groups not opened.
    pub input: Vec<Option<InputService>>,
}

/// Robots per input service. A subscriber looks through its publishers' queues from the first
/// on every receive, so that one service for all N agents would cost the world O(N²) per tick
/// to collect N inputs; groups keep that O(N · INPUT_GROUP).
pub const INPUT_GROUP: usize = 32;

/// The number of input services for N robots.
pub fn input_groups(robots: usize) -> usize {
    robots.div_ceil(INPUT_GROUP).max(1)
}

/// The input service robot i publishes on.
pub fn input_group(robot: usize) -> usize {
    robot / INPUT_GROUP
}

/// The name of input service g under the run namespace.
pub fn input_name(group: usize) -> String {
    format!("{INPUT}/{group}")
}

/// Service names under the run namespace.
pub const STATE: &str = "world/state";
pub const NEAR: &str = "world/near";
pub const ALPHA: &str = "swarm/alpha";
/// The prefix of the input services, `agent/input/<g>`.
pub const INPUT: &str = "agent/input";

/// The run's publish-subscribe services: name, iceoryx2 type name of the payload and header.
pub const PUBSUB: &[(&str, &str, &str)] = &[
    (STATE, "[swarm::SnapshotEntry]", "swarm::SnapshotHeader"),
    (NEAR, "[u32]", "swarm::NearHeader"),
    (ALPHA, "[swarm::ScaleBroadcast]", "swarm::AlphaHeader"),
    (INPUT, "swarm::Uplink", "()"), // one service per group: agent/input/<g>
];
/// The run's event services.
pub const EVENTS: &[&str] = &[STATE];

impl Services {
    /// Opens the run's services, creating them if this process comes first. Both sides pass
    /// the same N, so the capacities agree whoever creates them.
    pub fn open(node: &Node<ipc::Service>, run: &RunId, robots: usize) -> Result<Self, IpcError> {
        Self::build(node, run, robots, true, None)
    }

    /// What agent `robot` opens: its own input group, and no control service.
    pub fn open_for_agent(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
        robot: usize,
    ) -> Result<Self, IpcError> {
        Self::build(node, run, robots, true, Some(robot))
    }

    /// The input service robot i publishes on.
    pub fn input_of(&self, robot: usize) -> Result<&InputService, IpcError> {
        self.input
            .get(input_group(robot))
            .and_then(Option::as_ref)
            .ok_or_else(|| IpcError::NotOpened {
                what: format!("input service of robot {robot}"),
            })
    }

    /// Every input service opened, with its group.
    pub fn inputs(&self) -> impl Iterator<Item = (usize, &InputService)> {
        self.input
            .iter()
            .enumerate()
            .filter_map(|(g, s)| s.as_ref().map(|s| (g, s)))
    }

    /// The event service of `world/state` (not opened by agents).
    pub fn state_event(&self) -> Result<&EventService, IpcError> {
        self.state_event
            .as_ref()
            .ok_or_else(|| IpcError::NotOpened {
                what: format!("event service {STATE}"),
            })
    }

    /// Opens the services of a live run without ever creating them (for inspectors).
    pub fn open_existing(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
    ) -> Result<Self, IpcError> {
        Self::build(node, run, robots, false, None)
    }

    fn build(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
        create: bool,
        agent: Option<usize>,
    ) -> Result<Self, IpcError> {
        let nodes = robots + 1 + SPARE_PORTS;
        let state =
            world_slices::<SnapshotEntry, SnapshotHeader>(node, run, STATE, robots, 2, 2, create)?;
        let near = world_slices::<u32, NearHeader>(node, run, NEAR, robots, 2, 2, create)?;
        let alpha =
            world_slices::<ScaleBroadcast, AlphaHeader>(node, run, ALPHA, robots, 4, 2, create)?;
        let group = |g: usize| -> Result<InputService, IpcError> {
            let name = input_name(g);
            let members = (robots - (g * INPUT_GROUP).min(robots)).min(INPUT_GROUP);
            let b = node
                .service_builder(&run.service_name(&name)?)
                .publish_subscribe::<Uplink>()
                .max_publishers(members + SPARE_PORTS)
                .max_subscribers(1 + SPARE_PORTS)
                .max_nodes(nodes)
                .history_size(0)
                .subscriber_max_buffer_size(4);
            let what = format!("service {run}/{name}");
            if create {
                b.open_or_create().map_err(iox(what))
            } else {
                b.open().map_err(iox(what))
            }
        };
        let input = (0..input_groups(robots))
            .map(|g| match agent {
                Some(i) if input_group(i) != g => Ok(None),
                _ => group(g).map(Some),
            })
            .collect::<Result<Vec<_>, _>>()?;
        // A notifier visits every listener slot of its service on every notification: the
        // event has room for a few outside listeners only.
        let state_event = if agent.is_some() {
            None
        } else {
            let b = node
                .service_builder(&run.service_name(STATE)?)
                .event()
                .event_id_max_value(EVENT_ID_MAX)
                .max_listeners(SPARE_PORTS)
                .max_notifiers(1 + SPARE_PORTS)
                .max_nodes(nodes);
            let what = format!("event service {run}/{STATE}");
            Some(if create {
                b.open_or_create().map_err(iox(what))?
            } else {
                b.open().map_err(iox(what))?
            })
        };
        Ok(Self {
            state,
            state_event,
            near,
            alpha,
            input,
        })
    }
}

/// A service on which the world publishes slices to every agent (and inspectors): at most
/// `buffer` samples queued per subscriber, `borrowed` held at once.
fn world_slices<T, H>(
    node: &Node<ipc::Service>,
    run: &RunId,
    name: &str,
    robots: usize,
    buffer: usize,
    borrowed: usize,
    create: bool,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [T], H>, IpcError>
where
    T: std::fmt::Debug + IceoryxSend + ZeroCopySend,
    H: std::fmt::Debug + ZeroCopySend,
{
    let b = node
        .service_builder(&run.service_name(name)?)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .max_publishers(1 + SPARE_PORTS)
        .max_subscribers(robots + 1 + SPARE_PORTS)
        .max_nodes(robots + 1 + SPARE_PORTS)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(borrowed);
    let what = format!("service {run}/{name}");
    if create {
        b.open_or_create().map_err(iox(what))
    } else {
        b.open().map_err(iox(what))
    }
}

/// A WaitSet that returns on SIGINT/SIGTERM, so that a waiting process can clean up (the
/// replay's pacing timer; the run's processes wait on [`crate::wake::Bell`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(iox("creating a waitset"))
}

pub type StatePublisher =
    iceoryx2::port::publisher::Publisher<ipc::Service, [SnapshotEntry], SnapshotHeader>;
pub type NearPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, [u32], NearHeader>;
pub type InputPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, Uplink, ()>;
pub type AlphaPublisher =
    iceoryx2::port::publisher::Publisher<ipc::Service, [ScaleBroadcast], AlphaHeader>;

/// Words of neighbour lists the near publisher holds: twice the first tick's, and at least what
/// the "everyone" form needs.
fn near_capacity(robots: usize, near_words: usize) -> usize {
    near_words.max(2 * robots + 1)
}

/// The ports a world publishes with: snapshots, the α relay, and the notifier that wakes agents.
pub struct WorldPorts {
    pub state: StatePublisher,
    pub near: NearPublisher,
    /// Words the near publisher holds.
    pub near_capacity: usize,
    pub alpha: AlphaPublisher,
    pub notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl Services {
    /// A world's publishing ports, sized for N robots and, at first, `near_words` words of
    /// neighbour lists.
    pub fn world_ports(&self, robots: usize, near_words: usize) -> Result<WorldPorts, IpcError> {
        Ok(WorldPorts {
            state: self
                .state
                .publisher_builder()
                .initial_max_slice_len(robots)
                .create()
                .map_err(iox("state publisher"))?,
            // Fixed memory: a publisher that may grow its memory gives every subscriber's
            // connection room for all its possible segments (measured: 274 kB instead of 7 kB
            // per agent at N = 256, most of the start-up time at N = 1024, in zeroed pages).
            near: self
                .near
                .publisher_builder()
                .initial_max_slice_len(near_capacity(robots, near_words))
                .create()
                .map_err(iox("near publisher"))?,
            near_capacity: near_capacity(robots, near_words),
            alpha: self
                .alpha
                .publisher_builder()
                .initial_max_slice_len(robots)
                .create()
                .map_err(iox("alpha publisher"))?,
            notifier: self
                .state_event()?
                .notifier_builder()
                .create()
                .map_err(iox("state notifier"))?,
        })
    }
}

impl WorldPorts {
    /// Publishes the neighbour lists of tick `tick` (attempt `attempt`).
    /// Lists longer than the publisher's memory go out as "everyone is near everyone" (see
    /// [`NearHeader::reach`]).
    pub fn send_near(&self, near: &crate::Near, tick: u64, attempt: u32) -> Result<(), IpcError> {
        let fits = near.word_count() <= self.near_capacity;
        let n = near.robots();
        let (entries, reach, len) = if fits {
            (near.entries(), near.reach(), near.word_count())
        } else {
            (0, f64::INFINITY, n + 1 + near.down_count())
        };
        let mut batch = self
            .near
            .loan_slice_uninit(len)
            .map_err(iox("loaning neighbour lists"))?;
        *batch.user_header_mut() = NearHeader {
            tick,
            attempt,
            robots: n as u32,
            entries: entries as u32,
            down: near.down_count() as u32,
            reach,
        };
        let mut words: Box<dyn Iterator<Item = u32>> = if fits {
            Box::new(near.words())
        } else {
            Box::new(std::iter::repeat_n(0, n + 1).chain(near.view().down().iter().copied()))
        };
        batch
            .write_from_fn(|_| words.next().unwrap_or(0))
            .send()
            .map_err(iox("sending neighbour lists"))?;
        Ok(())
    }
}

/// Converts an iceoryx2 port or call error into an [`IpcError`].
pub fn port_error<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> IpcError {
    iox(what)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iceoryx2_errors_are_kept_as_the_source() {
        let run = RunId::new(&format!("no-such-run-{}", std::process::id())).unwrap();
        let node = run.node("probe", false).unwrap();
        let Err(e) = Services::open_existing(&node, &run, 2) else {
            panic!("a run that does not exist has services");
        };
        let source = std::error::Error::source(&e).expect("iceoryx2's error as the source");
        assert!(!e.to_string().contains(&source.to_string()), "{e}");
        assert!(e.to_string().contains(STATE), "{e}");
        drop(node);
        run.remove_leftovers();
    }

    #[test]
    fn run_ids_are_checked_and_prefixes_never_nest() {
        assert!(RunId::new("abc-1").is_ok());
        assert!(RunId::new("").is_err());
        assert!(RunId::new("a_b").is_err());
        assert!(RunId::new("a/b").is_err());
        let a = RunId::new("a").unwrap();
        let ab = RunId::new("a-b").unwrap();
        assert!(!ab.prefix().starts_with(&a.prefix()));
        assert_eq!(a.prefix().len(), ab.prefix().len());
        let long = RunId::new(&"x".repeat(48)).unwrap();
        // <root>/<prefix><30-digit id>.event fits a unix socket path.
        assert!(long.root().to_string_lossy().len() + 1 + long.prefix().len() + 30 + 6 < 108);
        assert_ne!(RunId::generate(), RunId::new("x").unwrap());
        assert_eq!(a.child("nominal").unwrap().as_str(), "a-nominal");
    }

    #[test]
    fn services_open_and_clean_up() {
        let run = RunId::new(&format!("unit-{}", std::process::id())).unwrap();
        {
            let node = run.node("probe", true).unwrap();
            let s = Services::open(&node, &run, 3).unwrap();
            let publisher = s
                .state
                .publisher_builder()
                .initial_max_slice_len(3)
                .create()
                .unwrap();
            let sub = s.state.subscriber_builder().create().unwrap();
            let mut sample = publisher.loan_slice_uninit(3).unwrap();
            sample.user_header_mut().tick = 9;
            let sample = sample.write_from_fn(|_| SnapshotEntry::default());
            sample.send().unwrap();
            let got = sub.receive().unwrap().unwrap();
            assert_eq!(got.user_header().tick, 9);
            assert_eq!(got.payload().len(), 3);
            assert!(!run.leftovers().is_empty());
            assert_eq!(run.live_nodes(), 1);
        }
        assert_eq!(run.live_nodes(), 0);
        run.remove_leftovers();
        assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
    }

    #[test]
    fn lists_too_long_for_the_publisher_go_out_as_everyone_near_everyone() {
        let run = RunId::new(&format!("unit-near-{}", std::process::id())).unwrap();
        {
            let node = run.node("probe", true).unwrap();
            let s = Services::open(&node, &run, 8).unwrap();
            let ports = s.world_ports(8, 30).unwrap();
            let sub = s.near.subscriber_builder().create().unwrap();
            let at = |spacing: f64| -> Vec<RobotState> {
                (0..8)
                    .map(|i| RobotState {
                        x: [spacing * i as f64, 0.0, 0.0],
                        v: [0.0; 3],
                    })
                    .collect()
            };
            // Spread out: each robot has at most two neighbours within reach; the lists fit.
            let spread = crate::Near::build(&at(10.0), 15.0);
            assert!(spread.word_count() <= ports.near_capacity);
            ports.send_near(&spread, 1, 0).unwrap();
            let got = sub.receive().unwrap().unwrap();
            let h = *got.user_header();
            assert_eq!(
                (h.tick, h.reach, h.entries as usize),
                (1, 15.0, spread.entries())
            );
            let view =
                crate::NearView::from_words(got.payload(), 8, spread.entries(), 0, 3).unwrap();
            assert_eq!(view.of(3), spread.view().of(3));
            drop(got);
            // Bunched up: everyone is near everyone, more than the publisher holds.
            let bunched = crate::Near::build(&at(1.0), 15.0);
            assert!(bunched.word_count() > ports.near_capacity);
            ports.send_near(&bunched, 2, 0).unwrap();
            let got = sub.receive().unwrap().unwrap();
            let h = *got.user_header();
            assert!(h.reach.is_infinite());
            assert_eq!(h.entries, 0);
            assert!(crate::NearView::from_words(got.payload(), 8, 0, 0, 3).is_ok());
        }
        run.remove_leftovers();
    }
}
