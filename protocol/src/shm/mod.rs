//! The shared-memory contract between the world and the agents: the protocol version, the run
//! namespace and its iceoryx2 config, the messages that only travel over shared memory, and the
//! services, sized from N on their builders so that both sides open them identically.
//!
//! Topology (connections grow linearly in N):
//! - `<run>/world/state`: the world publishes one snapshot per tick ([`SnapshotHeader`] +
//!   `[SnapshotEntry; N]`) and notifies the event service of the same name; every agent listens.
//! - `<run>/world/near`: just before each snapshot, the world publishes who is near whom at that
//!   tick ([`NearHeader`] + `[u32]`: N + 1 offsets, the neighbour lists, the robots down; see
//!   [`crate::near`]), while anything subscribes (no agent, no bridge). An agent finds its own
//!   list in the snapshot, among candidates it keeps while [`SnapshotHeader::lists_since`] does
//!   not change.
//! - `<run>/swarm/alpha`: the world relays the α broadcasts made at tick k, in effect from k+1
//!   ([`AlphaHeader`] + `[ScaleBroadcast]`), published just before the snapshot of tick k+1.
//! - `<run>/agent/input`: every agent publishes its [`Uplink`] (hello, then one input per tick,
//!   carrying its own broadcast) and notifies the event service of the same name; the world listens.
//! - `<run>/world/view`: only with the world's `--view-rate`, what a viewer sees of a tick
//!   ([`ViewHeader`] + `[ViewEntry; N]`), at most that many times per wall-clock second.
//! - `<run>/world/tune`: only in a paced or real-time run, changes of the live-tunable
//!   parameters ([`TuneRequest`]); the world applies the newest when it issues a tick, and every
//!   snapshot carries the tuning in effect ([`SnapshotHeader::tuning`]).

use crate::message::{ControlInput, Member, RobotState, ScaleBroadcast, Sensed};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use serde::{Deserialize, Serialize};
use std::path::{Path as FsPath, PathBuf};

mod messages;
pub mod pid;
mod registry;
mod run_id;
mod services;
mod tune;
mod view;

pub use messages::*;
pub use registry::*;
pub use run_id::*;
pub use services::*;
pub use tune::*;
pub use view::*;

/// Bumped whenever a message layout or the meaning of a field changes.
pub const PROTOCOL_VERSION: u32 = 8;

/// The largest event id of `world/state`'s event service.
pub const EVENT_ID_MAX: usize = 1;

/// Extra subscriber, publisher, listener and node slots for inspectors beyond the run's own ports.
pub const SPARE_PORTS: usize = 4;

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

/// Asks the kernel to continue this process (SIGCONT) when the one that started it dies: a run
/// held between a benchmark's segments (SIGSTOP) goes on, and ends, if the benchmark is killed
/// meanwhile. A process that is not stopped ignores SIGCONT.
pub fn go_on_when_parent_dies() {
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGCONT);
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
        let run =
            OwnedRun::new(RunId::new(&format!("no-such-run-{}", std::process::id())).unwrap());
        let node = run.node("probe", false).unwrap();
        let Err(e) = Services::open_existing(&node, &run, 2) else {
            panic!("a run that does not exist has services");
        };
        let source = std::error::Error::source(&e).expect("iceoryx2's error as the source");
        assert!(!e.to_string().contains(&source.to_string()), "{e}");
        assert!(e.to_string().contains(STATE), "{e}");
        drop(node);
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
        let run = OwnedRun::new(RunId::new(&format!("unit-{}", std::process::id())).unwrap());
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
    fn an_agent_opens_the_services_it_uses_and_no_others() {
        // Each service an agent opens costs its start-up; the world's lists and its event are
        // for other readers, and of the input services only its own group is its.
        let run = OwnedRun::new(RunId::new(&format!("unit-agent-{}", std::process::id())).unwrap());
        {
            let world = run.node("world", true).unwrap();
            let w = Services::open(&world, &run, 64).unwrap();
            let node = run.robot_node("agent-40").unwrap();
            let a = Services::open_for_agent(&node, &run, 64, 40).unwrap();
            assert!(a.near.is_none() && a.near().is_err());
            assert!(a.state_event.is_none());
            let groups: Vec<usize> = a.inputs().map(|(g, _)| g).collect();
            assert_eq!(groups, [input_group(40)]);
            assert_eq!(
                (
                    nodes_on(w.near().unwrap()),
                    nodes_on(&w.state),
                    nodes_on(&w.alpha)
                ),
                (1, 2, 2)
            );
        }
    }

    #[test]
    fn lists_too_long_for_the_publisher_go_out_as_everyone_near_everyone() {
        let run = OwnedRun::new(RunId::new(&format!("unit-near-{}", std::process::id())).unwrap());
        {
            let node = run.node("probe", true).unwrap();
            let s = Services::open(&node, &run, 8).unwrap();
            let ports = s.world_ports(8, 30).unwrap();
            let sub = s.near().unwrap().subscriber_builder().create().unwrap();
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
    }

    #[test]
    fn an_owned_run_leaves_nothing_when_it_is_dropped_by_a_panic() {
        let id = RunId::new(&format!("unit-owned-{}", std::process::id())).unwrap();
        let inside = id.clone();
        let panicked = std::panic::catch_unwind(move || {
            let run = OwnedRun::new(inside);
            let node = run.node("probe", true).unwrap();
            let _s = Services::open(&node, &run, 2).unwrap();
            assert!(!run.leftovers().is_empty());
            panic!("a failing test");
        });
        assert!(panicked.is_err());
        assert_eq!(id.leftovers(), Vec::<PathBuf>::new());
    }
}
