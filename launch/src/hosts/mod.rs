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

use crate::program::{Program, Role};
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
use std::process::Child;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

mod host_relay;
mod host_side;
mod session;
mod world_relay;
mod world_side;

use host_relay::*;
pub use host_side::{HostOptions, serve};
pub use session::{session, zenoh_id};
use world_relay::*;
pub use world_side::WorldBridge;
use world_side::*;

/// What every relay thread of a run works with.
#[derive(Clone)]
pub(super) struct Relay {
    pub session: zenoh::Session,
    pub run: RunId,
    /// The run's robots.
    pub n: usize,
    /// Told once the relay's ports exist.
    pub ready: mpsc::Sender<()>,
}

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
    /// A hosts file that cannot serve this run: its path, and why as the source.
    #[error("{path}")]
    Plan {
        path: String,
        #[source]
        source: protocol::hosts::HostsError,
    },
    #[error("host '{host}': {detail}")]
    Host { host: String, detail: String },
    #[error("{what}")]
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

/// Options of a run over several hosts.
#[derive(Debug, Clone)]
pub struct HostsRun {
    pub plan: HostsPlan,
    pub session: zenoh::Session,
    /// A host silent this long has its robots declared gone.
    pub link_timeout: Duration,
}

/// The default directory a host keeps its runs' scenarios and logs in.
pub fn host_dir() -> PathBuf {
    shm::base_dir().join("hosts")
}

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

/// Reads and checks a hosts file for a run of N robots.
pub fn plan(path: &Path, robots: usize) -> Result<(HostsFile, HostsPlan), BridgeError> {
    let file = HostsFile::read(path)?;
    let plan = file.plan(robots).map_err(|source| BridgeError::Plan {
        path: path.display().to_string(),
        source,
    })?;
    Ok((file, plan))
}
