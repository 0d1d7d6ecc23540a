//! A run's namespace: its id, its iceoryx2 config (prefix and root in /dev/shm), and what it
//! leaves behind.

use super::*;

/// This user's directory of run records, `/tmp/swp-<uid>`: one per user, so that users never
/// share (or block) each other's directories.
pub fn base_dir() -> PathBuf {
    PathBuf::from(format!("/tmp/swp-{}", nix::unistd::getuid()))
}

/// Where the iceoryx2 roots of this user's runs go: `/dev/shm` (or [`base_dir`] where there is
/// no /dev/shm), and the name each root starts with there. A run creates several files per
/// process in its root (node records, service configs, event sockets); in memory that costs no
/// file-system journal work, which on a disk was most of the CPU of starting 256 agents.
pub(crate) fn roots() -> &'static (PathBuf, String) {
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
pub(crate) fn private_dir(dir: &FsPath) -> std::io::Result<()> {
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

    /// Creates a robot's node (`agent`), which subscribes only to the world's services. Each
    /// of its subscribers keeps room for as many expired connections as those services have
    /// publishers (the world and [`super::SPARE_PORTS`] others): iceoryx2's default room, for
    /// 128, was laid out (and its pages faulted in) by each subscriber at every agent's start.
    pub fn robot_node(&self, name: &str) -> Result<Node<ipc::Service>, IpcError> {
        let mut cfg = self.config(false)?;
        cfg.defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = 1 + super::SPARE_PORTS;
        self.node_from(name, &cfg, SignalHandlingMode::HandleTerminationRequests)
    }

    fn node_with(
        &self,
        name: &str,
        cleanup_dead_nodes: bool,
        signals: SignalHandlingMode,
    ) -> Result<Node<ipc::Service>, IpcError> {
        let cfg = self.config(cleanup_dead_nodes)?;
        self.node_from(name, &cfg, signals)
    }

    fn node_from(
        &self,
        name: &str,
        cfg: &Config,
        signals: SignalHandlingMode,
    ) -> Result<Node<ipc::Service>, IpcError> {
        let cleanup_dead_nodes = cfg.global.node.cleanup_dead_nodes_on_creation;
        private_dir(&self.root()).map_err(iox(format!("creating {}", self.root().display())))?;
        let node_name = NodeName::new(name).map_err(iox(format!("node name {name}")))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(cfg)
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

/// A run's namespace that is this program's own (a test's, say): what the run left in /dev/shm
/// and its root are removed when this is dropped, a panic's unwinding included. Drop it only
/// once every process of the run is gone.
#[derive(Debug)]
pub struct OwnedRun(RunId);

impl OwnedRun {
    pub fn new(run: RunId) -> Self {
        Self(run)
    }
}

impl std::ops::Deref for OwnedRun {
    type Target = RunId;

    fn deref(&self) -> &RunId {
        &self.0
    }
}

impl Drop for OwnedRun {
    fn drop(&mut self) {
        self.0.remove_leftovers();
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

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.id)
    }
}
