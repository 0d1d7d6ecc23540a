//! Helpers for the integration tests: the workspace's binaries, and in-process runs shared by tests.

use agent::{Agent, AgentStep};
use protocol::{Mode, Scales, Scenario};
use std::path::PathBuf;
use world::World;

/// Path of a workspace binary built beside the test executable (`cargo test --workspace` builds them).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>/deps");
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} is not built: run the tests with `cargo test --workspace --release`",
        path.display()
    );
    path
}

/// Runs one mode in process, calling `observe` with the world (at tick k) and every agent's step for tick k.
pub fn run_observed(
    scenario: &Scenario,
    mode: Mode,
    mut observe: impl FnMut(&World, &[AgentStep]),
) -> world::ModeOutcome {
    let n = scenario.robots;
    let mut world = World::new(scenario, mode).expect("valid scenario");
    let mut agents: Vec<Agent> = (0..n).map(|i| Agent::new(i, scenario, mode)).collect();
    let mut scales = Scales::none(n);
    while !world.is_done() {
        let tick = world.tick();
        let steps: Vec<AgentStep> = agents
            .iter_mut()
            .map(|a| a.step(tick, world.states(), &world.sensed()[a.id], &scales))
            .collect();
        observe(&world, &steps);
        let inputs: Vec<_> = steps.iter().map(|s| s.input).collect();
        let broadcasts: Vec<_> = steps.iter().filter_map(|s| s.broadcast).collect();
        world.advance(&inputs, &broadcasts).expect("tick advances");
        scales = Scales::from_broadcasts(n, tick + 1, &broadcasts);
    }
    world.finish().expect("run finishes")
}
