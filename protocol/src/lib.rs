//! The contract shared by the world and the agents: scenario and parameters, the fixed-size
//! messages they exchange, and the potentials both sides evaluate.

pub mod message;
pub mod model;
pub mod scenario;
pub mod shm;

pub use message::{ControlInput, RobotState, Scale, ScaleBroadcast, Sensed};
pub use model::{Coupling, ObstacleField, Scales, edge_scale};
pub use scenario::{
    DEFAULT_PRESET, Mode, PRESETS, Potential, Scenario, ScenarioArgs, ScenarioBuilder,
    ScenarioError,
};
