//! Fixed-size `#[repr(C)]` messages: what the world senses, what agents send, what they broadcast.
//! Each is `ZeroCopySend` with an explicit type name, so that other programs can attach by layout.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Position x_i and velocity v_i of one robot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::RobotState")]
pub struct RobotState {
    pub x: [f64; 3],
    pub v: [f64; 3],
}

/// A robot as a controller sees it: its state, and whether it takes part in the coupling.
pub trait Member {
    fn state(&self) -> &RobotState;
    /// False for a robot the world has marked down: it is no one's neighbour.
    fn up(&self) -> bool {
        true
    }
}

impl Member for RobotState {
    fn state(&self) -> &RobotState {
        self
    }
}

/// What the world's simulated sensors report of one robot at one tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::Sensed")]
pub struct Sensed {
    /// F^e_i, the environment (obstacle) force.
    pub fe: [f64; 3],
    /// d_i = |x_i - x_o|.
    pub obstacle_distance: f64,
    /// 1 iff d_i < δ_d.
    pub in_contact: u32,
    pub reserved: u32,
}

impl Sensed {
    pub fn contact(&self) -> bool {
        self.in_contact != 0
    }
}

/// Robot i's control input u_i for one tick, with the quantities the world measures it by.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::ControlInput")]
pub struct ControlInput {
    pub tick: u64,
    pub robot: u32,
    /// 1 when the robot's tank limited the α it wanted at this tick (guarded mode).
    pub limited: u32,
    /// u_i.
    pub u: [f64; 3],
    /// |S_i|, S_i = Σ_j κ_ij (x_i - x_j).
    pub s_norm: f64,
    /// |D_i|, D_i = Σ_j β (v_i - v_j).
    pub d_norm: f64,
    /// T_i, the robot's energy-tank level at this tick (guarded mode; 0 otherwise), J.
    pub tank: f64,
    /// Energy the robot's tank has paid for scale changes so far (refunds count negative), J.
    pub paid: f64,
    /// Energy of scale increases the robot wanted but its tank could not pay, so far, J.
    pub refused: f64,
    /// Energy its local damping has put into its tank so far, J.
    pub filled: f64,
}

/// A coupling scale (α for the spring, γ for the damping).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::Scale")]
pub struct Scale {
    pub alpha: f64,
    pub gamma: f64,
}

/// Robot `sender` publishes its scale, in effect on all its edges from `effective_tick`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::ScaleBroadcast")]
pub struct ScaleBroadcast {
    pub effective_tick: u64,
    pub sender: u32,
    pub reserved: u32,
    pub alpha: f64,
    pub gamma: f64,
}

impl ScaleBroadcast {
    pub fn scale(&self) -> Scale {
        Scale {
            alpha: self.alpha,
            gamma: self.gamma,
        }
    }
}
