//! `<run>/world/tune`: changes of the live-tunable parameters asked of a paced or real-time
//! run's world (by `launch run --view`'s Foxglove parameters). The world takes the newest request
//! when it issues a tick and announces the tuning in effect in that tick's snapshot
//! ([`SnapshotHeader::tuning`]); a lock-step world does not open the service.

use super::*;
use crate::Tuning;

/// The whole tuning a requester wants in effect; `seq` grows with each request it makes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::TuneRequest")]
pub struct TuneRequest {
    pub seq: u64,
    pub tuning: Tuning,
}

pub type TuneService = publish_subscribe::PortFactory<ipc::Service, TuneRequest, ()>;

pub type TunePublisher = iceoryx2::port::publisher::Publisher<ipc::Service, TuneRequest, ()>;

pub type TuneSubscriber = iceoryx2::port::subscriber::Subscriber<ipc::Service, TuneRequest, ()>;

/// Opens `<run>/world/tune`, creating it when `create` (the world does): a few requesters, the
/// world the one reader, the newest requests kept.
pub fn tune_service(
    node: &Node<ipc::Service>,
    run: &RunId,
    create: bool,
) -> Result<TuneService, IpcError> {
    let b = node
        .service_builder(&run.service_name(TUNE)?)
        .publish_subscribe::<TuneRequest>()
        .max_publishers(1 + SPARE_PORTS)
        .max_subscribers(1)
        .max_nodes(2 + SPARE_PORTS)
        .history_size(0)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true);
    let what = format!("service {run}/{TUNE}");
    if create {
        b.open_or_create().map_err(iox(what))
    } else {
        b.open().map_err(iox(what))
    }
}
