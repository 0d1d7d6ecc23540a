//! The contract shared by the world and the agents: scenario and parameters, the fixed-size
//! messages they exchange, and the potentials both sides evaluate.
//!
//! # Wire layout
//! Every message is `#[repr(C)]`, 8-byte aligned, little endian, with an explicit iceoryx2 type
//! name. This table is the layout's only statement: `tests/layout.rs` reads it and checks every
//! size and offset against the types. A change is a protocol change ([`shm::PROTOCOL_VERSION`]).
//! Offsets in bytes:
//!
//! | type name | size | fields (offset) | notes |
//! | --- | --- | --- | --- |
//! | `swarm::RobotState` | 48 | x [f64; 3] (0), v [f64; 3] (24) | |
//! | `swarm::Sensed` | 40 | fe [f64; 3] (0), obstacle_distance f64 (24), in_contact u32 (32), reserved u32 (36) | |
//! | `swarm::SnapshotEntry` | 96 | state RobotState (0), sensed Sensed (48), status u32 (88), owner u32 (92) | status 0 up, 1 down; owner: the pid of the robot's accepted process |
//! | `swarm::SnapshotHeader` | 120 | protocol_version u32 (0), flags u32 (4), tick u64 (8), t f64 (16), scenario_hash u64 (24), robots u32 (32), broadcasts u32 (36), attempt u32 (40), down u32 (44), tuning Tuning (48), lists_since u64 (112) | flags 1: the last snapshot; attempt > 0: the tick issued again; tuning: the parameters in effect; lists_since: the tick the candidate lists were built at |
//! | `swarm::Tuning` | 64 | kappa_d f64 (0), delta f64 (8), alpha_0 f64 (16), alpha_min f64 (24), alpha_max f64 (32), f_c f64 (40), tank_max f64 (48), tank_fill f64 (56) | the live-tunable parameters |
//! | `swarm::ControlInput` | 88 | tick u64 (0), robot u32 (8), limited u32 (12), u [f64; 3] (16), s_norm f64 (40), d_norm f64 (48), tank f64 (56), paid f64 (64), refused f64 (72), filled f64 (80) | |
//! | `swarm::Scale` | 16 | alpha f64 (0), gamma f64 (8) | |
//! | `swarm::ScaleBroadcast` | 32 | effective_tick u64 (0), sender u32 (8), reserved u32 (12), alpha f64 (16), gamma f64 (24) | |
//! | `swarm::NearHeader` | 32 | tick u64 (0), attempt u32 (8), robots u32 (12), entries u32 (16), down u32 (20), reach f64 (24) | |
//! | `swarm::AlphaHeader` | 16 | effective_tick u64 (0), count u32 (8), reserved u32 (12) | |
//! | `swarm::Uplink` | 184 | kind u32 (0), protocol_version u32 (4), scenario_hash u64 (8), robot u32 (16), pid u32 (20), has_broadcast u32 (24), attempt u32 (28), host u32 (32), reserved u32 (36), input ControlInput (40), broadcast ScaleBroadcast (128), wakeups WakeCounts (160) | kind 1 hello, 2 input, 3 gone; host: index in the hosts file, 0 = the world's |
//! | `swarm::WakeCounts` | 24 | waits u64 (0), hinted u64 (8), found_by_timeout u64 (16) | the sender's waits so far |
//! | `swarm::ViewHeader` | 176 | tick u64 (0), t f64 (8), scenario_hash u64 (16), robots u32 (24), down u32 (28), h_s f64 (32), h0 f64 (40), supplied f64 (48), dissipated f64 (56), injected f64 (64), deadline_misses u64 (72), latency_p50_us f64 (80), latency_p99_us f64 (88), flags u32 (96), reserved u32 (100), tuned_at u64 (104), tuning Tuning (112) | flags 1: the run's last frame; tuning in effect since tick tuned_at |
//! | `swarm::ViewEntry` | 72 | x [f64; 3] (0), alpha f64 (24), gamma f64 (32), tank f64 (40), s_norm f64 (48), obstacle_distance f64 (56), status u32 (64), contact u32 (68) | status as in SnapshotEntry |
//! | `swarm::TuneRequest` | 72 | seq u64 (0), tuning Tuning (8) | the whole tuning wanted; seq grows per requester |
//!
//! `world/state` carries a `SnapshotHeader` and a slice of `SnapshotEntry`, `swarm/alpha` an
//! `AlphaHeader` and a slice of `ScaleBroadcast`, `world/near` a `NearHeader` and a slice of
//! `u32`; each `agent/input/<g>` carries one `Uplink` per message; `world/view` (only while
//! viewed) a `ViewHeader` and a slice of `ViewEntry`; `world/tune` (paced and real-time runs)
//! one `TuneRequest` per message.

pub mod energy;
pub mod error;
pub mod hosts;
pub mod message;
pub mod model;
pub mod near;
pub mod program;
pub mod scenario;
pub mod shm;
pub mod toml_error;
pub mod tuning;
pub mod wake;

pub use message::{ControlInput, Member, RobotState, Scale, ScaleBroadcast, Sensed};
pub use model::{Coupling, ObstacleField, Scales, contact_cost, edge_scale};
pub use near::{Group, Near, NearView, Verlet};
pub use scenario::{
    AlphaSchedule, DEFAULT_PRESET, Environment, Mode, PRESETS, Potential, Scenario, ScenarioArgs,
    ScenarioBuilder, ScenarioError, ScenarioOptions,
};
pub use tuning::{Retuned, Tunable, Tuning, TuningError};
