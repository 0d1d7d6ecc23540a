//! The world: initial conditions, the obstacle's simulated sensor, the integrator step, the energy
//! ledger and the metrics. [`World`] is the clock: it owns the state, takes every robot's input for
//! a tick and the broadcasts made at it, and advances one step.

mod initial;
mod ledger;
mod physics;
pub mod process;
mod record;
pub mod runlog;
mod sensing;
mod summary;
pub mod view;
mod world;

include!(concat!(env!("OUT_DIR"), "/build_id.rs"));

pub use initial::*;
pub use physics::*;
pub use sensing::*;
pub use summary::*;
pub use world::*;

pub use ledger::{EnergySummary, Ledger, TankSummary};
pub use record::{CONTACTS_COLUMNS, ENERGY_COLUMNS, Recorder, TRAJECTORY_COLUMNS};

use nalgebra::Vector3;
use protocol::{
    ControlInput, Coupling, Environment, Mode, Near, ObstacleField, RobotState, ScaleBroadcast,
    Scales, Scenario, ScenarioError, Sensed, Tuning, Verlet, shm::SnapshotEntry,
};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why the world cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Not `#[from]`: that would make the scenario error the source too, and `{:#}` would print it twice.
    #[error("invalid scenario: {0}")]
    Scenario(ScenarioError),
    #[error("tick {tick}: expected {expected} control inputs, got {got}")]
    InputCount {
        tick: u64,
        expected: usize,
        got: usize,
    },
    #[error("tick {tick}: input {index} is robot {robot}'s for tick {input_tick}")]
    InputMismatch {
        tick: u64,
        index: usize,
        robot: u32,
        input_tick: u64,
    },
    #[error(
        "tick {tick}: robots {i} and {j} came within delta_s ({distance} <= {delta_s}); dt = {dt} is too large for this scenario"
    )]
    BarrierCrossed {
        tick: u64,
        i: usize,
        j: usize,
        distance: f64,
        delta_s: f64,
        dt: f64,
    },
    #[error(
        "tick {tick}: broadcast {index} names sender {sender}, but the run has {robots} robots"
    )]
    BroadcastSender {
        tick: u64,
        index: usize,
        sender: u32,
        robots: usize,
    },
    #[error("tick {tick}: robot {robot}'s state is not finite")]
    Diverged { tick: u64, robot: usize },
    #[error(
        "tick {tick}: robot {robot} came within delta_s of the obstacle ({} <= {}), where its field's force is infinite; dt = {} is too large for this scenario, or k_o = {} too weak to hold the robot off",
        protocol::scenario::num(*distance),
        protocol::scenario::num(*delta_s),
        protocol::scenario::num(*dt),
        protocol::scenario::num(*k_o)
    )]
    ObstacleCrossed {
        tick: u64,
        robot: usize,
        distance: f64,
        delta_s: f64,
        dt: f64,
        k_o: f64,
    },
    #[error(
        "tick {tick}: robot {robot} moved {} m in the step of dt = {} to this tick, more than delta_d - delta_s = {}, the width of the barriers it must feel: dt is too large for the forces of this scenario (f_c = {}, k_o = {})",
        protocol::scenario::num(*step),
        protocol::scenario::num(*dt),
        protocol::scenario::num(*width),
        protocol::scenario::num(*f_c),
        protocol::scenario::num(*k_o)
    )]
    StepTooLong {
        tick: u64,
        robot: usize,
        step: f64,
        width: f64,
        dt: f64,
        f_c: f64,
        k_o: f64,
    },
    #[error(
        "tick {tick}: the energy ledger's {quantity} is {value}, past the range of f64 numbers: the run has diverged and can no longer be measured"
    )]
    LedgerDiverged {
        tick: u64,
        quantity: &'static str,
        value: f64,
    },
    #[error(
        "tick {tick}: robot {robot}'s cost f_i = (κ_d Δ - α |S_i|)^2 is {value}, with α = {} and |S_i| = {} as it reported, past the range of f64 numbers: the run has diverged and can no longer be measured",
        protocol::scenario::num(*alpha),
        protocol::scenario::num(*s_norm)
    )]
    CostDiverged {
        tick: u64,
        robot: usize,
        value: f64,
        alpha: f64,
        s_norm: f64,
    },
    #[error("the run is over: all {0} ticks are done")]
    Finished(u64),
    #[error("writing results")]
    Io(#[from] std::io::Error),
}

impl From<ScenarioError> for WorldError {
    fn from(e: ScenarioError) -> Self {
        Self::Scenario(e)
    }
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_is_near_cubic() {
        assert_eq!(lattice_dims(64), [4, 4, 4]);
        assert_eq!(lattice_dims(2), [2, 1, 1]);
        assert_eq!(lattice_dims(8), [2, 2, 2]);
        assert_eq!(lattice_dims(12), [3, 2, 2]);
        assert_eq!(lattice_dims(16), [3, 3, 2]);
        assert_eq!(lattice_dims(1000), [10, 10, 10]);
    }

    #[test]
    fn initial_conditions_are_centred_and_seeded() {
        let s = Scenario::default();
        let (a, o) = initial_conditions(&s).unwrap();
        let (b, _) = initial_conditions(&s).unwrap();
        assert_eq!(a, b);
        let bary: Vector3<f64> = a.iter().map(|s| Vector3::from(s.x)).sum::<Vector3<f64>>() / 64.0;
        assert!(bary.norm() < 1e-12);
        let front = a.iter().map(|s| s.x[0]).fold(f64::MIN, f64::max);
        assert_eq!(o, [front + 40.0, a[0].x[1], a[0].x[2]]);
        assert!(a.iter().all(|s| s.v == [0.0; 3]));
        let mut other = s.clone();
        other.seed = 2;
        assert_ne!(initial_conditions(&other).unwrap().0, a);
    }

    #[test]
    fn too_close_start_is_refused() {
        let s = Scenario {
            spacing: Some(6.0),
            jitter: 2.0,
            ..Default::default()
        };
        let e = initial_conditions(&s).unwrap_err();
        assert!(matches!(e, ScenarioError::TooClose { .. }), "{e}");
    }

    #[test]
    fn the_grid_finds_exactly_the_pairs_of_the_all_pairs_search() {
        for (robots, jitter, seed) in [(64, 0.0, 1), (125, 3.0, 2), (512, 4.0, 3), (1000, 2.0, 4)] {
            let s = Scenario {
                robots,
                jitter,
                seed,
                ..Default::default()
            };
            let (mut states, _) = initial_conditions(&s).unwrap();
            // Spread some robots out, so that cells are uneven and some are empty.
            for (k, st) in states.iter_mut().enumerate().step_by(7) {
                st.x[0] += 37.0 * (k % 5) as f64;
            }
            let c = Coupling::new(&s);
            let mut up = vec![true; robots];
            up[3] = false;
            let (grid, gmin) = edges(&states, &c, &up);
            let (all, amin) = edges_all_pairs(&states, &c, &up);
            assert_eq!(grid, all, "N = {robots}");
            assert_eq!(gmin.0.to_bits(), amin.0.to_bits(), "N = {robots}");
        }
    }

    #[test]
    fn obstacle_repels_only_in_contact() {
        let s = Scenario::default();
        let f = ObstacleField::new(&s);
        let o = [0.0, 0.0, 0.0];
        let far = sense(&[20.0, 0.0, 0.0], &o, &f);
        assert!(!far.contact() && far.fe == [0.0; 3]);
        let near = sense(&[-10.0, 0.0, 0.0], &o, &f);
        assert!(near.contact() && near.fe[0] < 0.0 && near.fe[1] == 0.0);
    }
}
