//! The per-user registry of live runs, through which inspectors and `launch clean` find them.

use super::*;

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
        self.world_process_alive() && self.run().is_ok_and(|r| r.live_nodes() > 0)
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

    /// Whether the world process of this entry still runs on this host (a zombie does not).
    pub fn world_process_alive(&self) -> bool {
        pid::running(self.world_pid)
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
