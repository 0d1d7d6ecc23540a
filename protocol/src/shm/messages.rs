//! The messages of the shared-memory services: the snapshot, the α relay and neighbour-list
//! headers, and each robot's uplink (their layout is the table in the crate's documentation).

use super::*;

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
    /// The live-tunable parameters in effect at this tick: the scenario's until a change.
    pub tuning: crate::Tuning,
    /// The tick whose positions the world built its candidate lists from
    /// ([`crate::near::Verlet`]): until it changes, no robot is more than half the skin from
    /// where it was then, so a controller keeps its own candidates.
    pub lists_since: u64,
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

    fn base(kind: u32, robot: u32, scenario_hash: u64, pid: u32) -> Self {
        Self {
            kind,
            protocol_version: PROTOCOL_VERSION,
            scenario_hash,
            robot,
            pid,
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
        Self::base(Self::HELLO, robot, scenario_hash, own_pid())
    }

    pub fn input(
        input: ControlInput,
        broadcast: Option<ScaleBroadcast>,
        scenario_hash: u64,
    ) -> Self {
        Self::input_from(own_pid(), input, broadcast, scenario_hash)
    }

    /// [`Uplink::input`] from process `pid`, which an agent keeps at hand: reading it from a
    /// static on every tick costs a page walk of a page touched once per tick.
    pub fn input_from(
        pid: u32,
        input: ControlInput,
        broadcast: Option<ScaleBroadcast>,
        scenario_hash: u64,
    ) -> Self {
        let mut u = Self::base(Self::INPUT, input.robot, scenario_hash, pid);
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
