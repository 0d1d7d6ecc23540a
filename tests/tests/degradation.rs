//! Safe degradation as plain functions, without processes: a robot marked down is braked by its
//! local damping only and is no one's neighbour; the ledger stays closed through its failure
//! and its return.

use agent::Agent;
use protocol::shm::SnapshotEntry;
use protocol::{ControlInput, Mode, ScaleBroadcast, Scales, Scenario};
use world::{FaultKind, World};

/// Runs paper-64 in process; robot `down` goes down at tick `at` and comes back at `back`.
fn run(mode: Mode, fault: Option<(usize, u64, u64)>) -> world::ModeOutcome {
    let s = Scenario::default();
    let n = s.robots;
    let mut world = World::new(&s, mode).unwrap();
    let mut agents: Vec<Agent> = (0..n).map(|i| Agent::new(i, &s, mode)).collect();
    let mut scales = Scales::none(n);
    let mut entries: Vec<SnapshotEntry> = Vec::new();
    let mut inputs: Vec<ControlInput> = Vec::new();
    let mut broadcasts: Vec<ScaleBroadcast> = Vec::new();
    while !world.is_done() {
        let k = world.tick();
        if let Some((r, at, back)) = fault {
            if k == at {
                world.set_up(r, false, "test: down");
            }
            if k == back {
                agents[r] = Agent::joining(r, &s, mode);
                world.set_up(r, true, "test: back");
            }
        }
        entries.clear();
        entries.extend(world.entries());
        inputs.clear();
        broadcasts.clear();
        for a in &mut agents {
            if !world.up()[a.id] {
                inputs.push(ControlInput {
                    tick: k,
                    robot: a.id as u32,
                    ..ControlInput::default()
                });
                continue;
            }
            let group = protocol::Group::new(&entries, world.near().view());
            let step = a.step(k, group, &entries[a.id].sensed, &scales);
            inputs.push(step.input);
            broadcasts.extend(step.broadcast);
        }
        world.advance(&inputs, &broadcasts).unwrap();
        scales = Scales::from_broadcasts(n, k + 1, &broadcasts);
    }
    world.finish().unwrap()
}

#[test]
fn a_robot_down_in_contact_is_braked_dropped_and_taken_back() {
    let s = Scenario::default();
    assert!(s.robots > 3);
    for mode in [Mode::Tunable, Mode::Guarded] {
        let clean = run(mode, None).summary;
        // Robot 3 is in contact from tick 6743 to 11972 (paper-64, tunable): it goes down in
        // the middle of its contact, and comes back after the group has passed.
        let (r, at, back) = (3, 8_000, 14_000);
        let s = run(mode, Some((r, at, back))).summary;
        assert_eq!(s.ticks, clean.ticks, "{mode:?}");
        assert!(
            s.min_pair_distance > 5.0,
            "{mode:?}: {}",
            s.min_pair_distance
        );
        let e = &s.energy;
        assert!(
            e.ledger_residual_max <= 1.5 * clean.energy.ledger_residual_max + 1e-3,
            "{mode:?}: residual {} against {}",
            e.ledger_residual_max,
            clean.energy.ledger_residual_max
        );
        assert!(
            e.input_mismatch.abs() < 1e-9,
            "{mode:?}: {}",
            e.input_mismatch
        );
        assert!(e.status_change != 0.0);
        assert_eq!(s.faults.down_robot_ticks, back - at);
        let kinds: Vec<(FaultKind, Option<u64>)> =
            s.faults.events.iter().map(|e| (e.kind, e.tick)).collect();
        assert_eq!(
            kinds,
            [(FaultKind::Down, Some(at)), (FaultKind::Up, Some(back))]
        );
        assert_ne!(s.trajectory_hash, clean.trajectory_hash);
        // A robot that goes down while it publishes never settles its share of the last
        // step's scale change; its tank (lost with it) held that energy.
        if let Some(t) = &e.tanks {
            assert!(
                t.unpaid_max <= s.faults.tank_lost + 1e-9,
                "{mode:?}: unpaid {} beyond the lost tank {}",
                t.unpaid_max,
                s.faults.tank_lost
            );
        }
    }
}

#[test]
fn a_robot_that_is_down_is_no_neighbour() {
    let s = Scenario::default();
    let mut world = World::new(&s, Mode::Tunable).unwrap();
    let p = agent::ControlParams::new(&s);
    let entries: Vec<SnapshotEntry> = world.entries().collect();
    let group = protocol::Group::new(&entries, world.near().view());
    let before: Vec<usize> = agent::neighbours(0, group, &p.coupling)
        .map(|(j, _, _)| j)
        .collect();
    assert!(!before.is_empty());
    world.set_up(before[0], false, "test");
    let entries: Vec<SnapshotEntry> = world.entries().collect();
    let group = protocol::Group::new(&entries, world.near().view());
    let after: Vec<usize> = agent::neighbours(0, group, &p.coupling)
        .map(|(j, _, _)| j)
        .collect();
    assert_eq!(after, before[1..]);
    assert!(
        world
            .edges()
            .iter()
            .all(|e| e.i as usize != before[0] && e.j as usize != before[0])
    );
}
