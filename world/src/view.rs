//! What a viewer sees of one tick ([`ViewFrame`]): every robot's position, status, contact, scale
//! in effect, tank and ‖s‖, and the energy ledger. A plain function of the world at tick k and
//! the inputs it takes for tick k, the same whoever runs the world (its process, the in-process
//! transport, a replay).

use crate::World;
use protocol::shm::{SnapshotEntry, ViewEntry, ViewHeader};
use protocol::{ControlInput, edge_scale};

/// One tick as a viewer sees it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewFrame {
    pub header: ViewHeader,
    pub robots: Vec<ViewEntry>,
}

impl ViewFrame {
    /// The frame of the world at tick k, with the inputs of tick k (none before the first).
    pub fn of(world: &World, inputs: &[ControlInput]) -> Self {
        let mut frame = Self::default();
        frame.fill(world, inputs);
        frame
    }

    /// [`ViewFrame::of`] into this frame's memory.
    pub fn fill(&mut self, world: &World, inputs: &[ControlInput]) {
        self.header = header(world);
        self.robots.clear();
        self.robots
            .extend((0..world.states().len()).map(|i| entry(world, inputs, i)));
    }

    /// Marks the run's last frame.
    pub fn last(mut self) -> Self {
        self.header.flags |= ViewHeader::DONE;
        self
    }
}

/// The header of the world at its tick: the ledger, the robots down and the deadline misses.
pub fn header(world: &World) -> ViewHeader {
    let l = world.ledger();
    ViewHeader {
        tick: world.tick(),
        t: world.time(),
        scenario_hash: world.scenario_hash(),
        robots: world.states().len() as u32,
        down: world.up().iter().filter(|u| !**u).count() as u32,
        h_s: l.h(),
        h0: l.h0(),
        supplied: l.supplied(),
        dissipated: l.dissipated(),
        injected: l.injected(),
        deadline_misses: world.faults().deadline_misses.values().sum(),
        latency_p50_us: f64::NAN,
        latency_p99_us: f64::NAN,
        flags: 0,
        reserved: 0,
        tuned_at: world.tuned_at(),
        tuning: world.tuning(),
    }
}

/// Robot i of the world at its tick, with its input for that tick if there is one.
pub fn entry(world: &World, inputs: &[ControlInput], i: usize) -> ViewEntry {
    let scale = edge_scale(world.scales().own(i), None, world.scenario().alpha_0);
    let input = inputs.get(i);
    ViewEntry {
        x: world.states()[i].x,
        alpha: scale.alpha,
        gamma: scale.gamma,
        tank: input.map_or(0.0, |c| c.tank),
        s_norm: input.map_or(0.0, |c| c.s_norm),
        obstacle_distance: world.sensed()[i].obstacle_distance,
        status: if world.up()[i] {
            SnapshotEntry::UP
        } else {
            SnapshotEntry::DOWN
        },
        contact: world.sensed()[i].contact() as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Mode, Scenario};

    #[test]
    fn a_frame_is_the_worlds_state_and_ledger_at_its_tick() {
        let s = Scenario {
            robots: 8,
            ..Scenario::default()
        };
        let mut world = World::new(&s, Mode::Tunable).unwrap();
        let inputs: Vec<ControlInput> = (0..8)
            .map(|i| ControlInput {
                robot: i,
                tank: f64::from(i),
                ..ControlInput::default()
            })
            .collect();
        world.advance(&inputs, &[]).unwrap();
        let frame = ViewFrame::of(&world, &inputs);
        assert_eq!(frame.header.tick, 1);
        assert_eq!(frame.header.robots, 8);
        assert_eq!(frame.header.h_s, world.ledger().h());
        assert_eq!(
            frame.header.passivity_margin(),
            world.ledger().h0() + world.ledger().supplied() - world.ledger().h()
        );
        for (e, st) in frame.robots.iter().zip(world.states()) {
            assert_eq!(e.x, st.x);
            assert_eq!(e.alpha, s.alpha_0, "no robot has published a scale");
            assert_eq!(e.status, SnapshotEntry::UP);
        }
        assert_eq!(frame.robots[5].tank, 5.0);
        assert_eq!(
            ViewFrame::of(&world, &[]).last().header.flags,
            ViewHeader::DONE
        );
    }
}
