//! `launch` built without the `hosts` feature (`--no-default-features`), so without the Zenoh
//! bridge: every way to ask for several hosts (`launch host`, `launch run --hosts`) gets one
//! line saying how to build it.
//! The types stand in for those of the bridge and cannot be made, so the runners compile
//! unchanged and never reach them.

use protocol::hosts::{HostEvent, HostsPlan, StartRequest};
use protocol::shm::RunId;
use protocol::{Mode, Scenario};
use std::path::Path;
use std::time::Duration;

/// How to get the bridge.
pub const NOT_BUILT: &str = "this launch was built without the `hosts` feature (Zenoh between \
    hosts): build it with its default features, `cargo build --release -p launch`";

/// Why several hosts cannot run.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("{NOT_BUILT}")]
    NotBuilt,
}

/// No value of it exists.
#[derive(Debug, Clone)]
enum Never {}

/// A run over several hosts, which this build cannot make.
#[derive(Debug, Clone)]
pub struct HostsRun {
    pub plan: HostsPlan,
    never: Never,
}

impl HostsRun {
    /// Always [`BridgeError::NotBuilt`].
    pub fn connect(
        _path: &Path,
        _robots: usize,
        _link_timeout: Duration,
    ) -> Result<Self, BridgeError> {
        Err(BridgeError::NotBuilt)
    }
}

/// The world's side of the bridge, which this build cannot make.
#[derive(Debug)]
pub struct WorldBridge(Never);

impl WorldBridge {
    pub fn start(
        hosts: &HostsRun,
        _run: &RunId,
        _scenario: &Scenario,
        _mode: Mode,
        _request: impl Fn(u32) -> StartRequest,
        _startup: Duration,
    ) -> Result<Self, BridgeError> {
        match hosts.never {}
    }

    pub fn failed(&self) -> bool {
        match self.0 {}
    }

    pub fn finish(self, _grace: Duration) -> Result<(Vec<HostEvent>, Vec<String>), BridgeError> {
        match self.0 {}
    }
}
