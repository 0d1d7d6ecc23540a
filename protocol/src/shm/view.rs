//! `<run>/world/view`: what a viewer sees of a tick, published by a world started with
//! `--view-rate` at most that many times per wall-clock second. No process of the run reads it;
//! the viewer (`launch run --view`) and inspectors do. A subscriber that is slow loses the older
//! frames (safe overflow): viewing never holds the world back.

use super::*;

/// Header of a view frame: the tick, the energy ledger, and the world's timing so far.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::ViewHeader")]
pub struct ViewHeader {
    pub tick: u64,
    /// t = tick · dt.
    pub t: f64,
    pub scenario_hash: u64,
    pub robots: u32,
    /// How many robots are down.
    pub down: u32,
    /// H_s, the storage of the coupling and the kinetic energy, J.
    pub h_s: f64,
    /// H_s(0), J.
    pub h0: f64,
    /// ∫ F^e · v dt, J.
    pub supplied: f64,
    /// Energy dissipated by the damping, J.
    pub dissipated: f64,
    /// Energy injected by changes of the coupling scales, J.
    pub injected: f64,
    /// Inputs that missed their deadline so far (`--sync realtime`).
    pub deadline_misses: u64,
    /// Input latency so far, µs (NaN before the first input, and in process).
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    /// [`ViewHeader::DONE`] on the run's last frame.
    pub flags: u32,
    pub reserved: u32,
    /// The tick from which `tuning` is in effect (0: the scenario's own, from the start).
    pub tuned_at: u64,
    /// The live-tunable parameters in effect at this tick.
    pub tuning: crate::Tuning,
}

impl ViewHeader {
    /// The last frame of the run.
    pub const DONE: u32 = 1;

    /// H_s(0) + ∫ F^e · v dt - H_s(t): what passivity keeps non-negative, J.
    pub fn passivity_margin(&self) -> f64 {
        self.h0 + self.supplied - self.h_s
    }
}

/// One robot in a view frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::ViewEntry")]
pub struct ViewEntry {
    /// Position, m.
    pub x: [f64; 3],
    /// The robot's own coupling scale α in effect (α_0 while it has none of its own).
    pub alpha: f64,
    /// Its γ in effect.
    pub gamma: f64,
    /// Its tank level after this tick's input, J (0 outside guarded mode).
    pub tank: f64,
    /// ‖s_i‖ of this tick's input, from which the cost f(α, s) follows.
    pub s_norm: f64,
    /// Distance to the obstacle's surface, m.
    pub obstacle_distance: f64,
    /// [`SnapshotEntry::UP`] or [`SnapshotEntry::DOWN`].
    pub status: u32,
    /// 1 while the robot is in contact with the environment.
    pub contact: u32,
}

pub type ViewService = publish_subscribe::PortFactory<ipc::Service, [ViewEntry], ViewHeader>;

pub type ViewPublisher =
    iceoryx2::port::publisher::Publisher<ipc::Service, [ViewEntry], ViewHeader>;

pub type ViewSubscriber =
    iceoryx2::port::subscriber::Subscriber<ipc::Service, [ViewEntry], ViewHeader>;

/// Opens `<run>/world/view`, creating it when `create` (the world does).
pub fn view_service(
    node: &Node<ipc::Service>,
    run: &RunId,
    create: bool,
) -> Result<ViewService, IpcError> {
    // One publisher and a few readers (sized as for 0 robots): the agents never open it.
    world_slices::<ViewEntry, ViewHeader>(node, run, VIEW, 0, 2, 2, create)
}

/// The world's view publisher, sized for N robots.
pub fn view_publisher(service: &ViewService, robots: usize) -> Result<ViewPublisher, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(robots)
        .create()
        .map_err(iox("view publisher"))
}
