//! The in-process transport: the world and every agent in one process, stepped in lock-step.

use agent::{Agent, AgentStep};
use protocol::shm::SnapshotEntry;
use protocol::{ControlInput, Mode, ScaleBroadcast, Scales, Scenario};
use std::path::Path;
use world::{ModeOutcome, Recorder, World, WorldError};

/// Runs one mode of a scenario; writes `<out>/<mode>/*.csv` when `out` is given.
pub fn run_mode(
    scenario: &Scenario,
    mode: Mode,
    out: Option<&Path>,
    record_every: u64,
) -> Result<ModeOutcome, WorldError> {
    run_mode_with_progress(scenario, mode, out, record_every, |_| {})
}

/// [`run_mode`], calling `progress` with the tick every 100 ticks.
pub fn run_mode_with_progress(
    scenario: &Scenario,
    mode: Mode,
    out: Option<&Path>,
    record_every: u64,
    progress: impl Fn(u64),
) -> Result<ModeOutcome, WorldError> {
    run_mode_observed(scenario, mode, out, record_every, |world, _| {
        if world.tick() % 100 == 0 {
            progress(world.tick());
        }
    })
}

/// [`run_mode`], calling `observe` with the world at tick k and every agent's step for tick k,
/// before the world advances.
pub fn run_mode_observed(
    scenario: &Scenario,
    mode: Mode,
    out: Option<&Path>,
    record_every: u64,
    mut observe: impl FnMut(&World, &[AgentStep]),
) -> Result<ModeOutcome, WorldError> {
    let mut world = World::new(scenario, mode)?;
    if let Some(dir) = out {
        world = world.with_recorder(Recorder::create(
            &dir.join(mode.as_str()),
            record_every,
            scenario,
            mode,
        )?);
    }
    let n = scenario.robots;
    let mut agents: Vec<Agent> = (0..n).map(|i| Agent::new(i, scenario, mode)).collect();
    let mut scales = Scales::none(n);
    let mut steps: Vec<AgentStep> = Vec::with_capacity(n);
    let mut inputs: Vec<ControlInput> = Vec::with_capacity(n);
    let mut broadcasts: Vec<ScaleBroadcast> = Vec::new();
    let mut entries: Vec<SnapshotEntry> = Vec::with_capacity(n);
    while !world.is_done() {
        let tick = world.tick();
        steps.clear();
        entries.clear();
        entries.extend(world.entries());
        let group = protocol::Group::new(&entries, world.near().view());
        for a in &mut agents {
            steps.push(a.step(tick, group, &entries[a.id].sensed, &scales));
        }
        observe(&world, &steps);
        inputs.clear();
        inputs.extend(steps.iter().map(|s| s.input));
        broadcasts.clear();
        broadcasts.extend(steps.iter().filter_map(|s| s.broadcast));
        world.advance(&inputs, &broadcasts)?;
        scales = Scales::from_broadcasts(n, tick + 1, &broadcasts);
    }
    let outcome = world.finish()?;
    if let Some(dir) = out {
        outcome.write(&dir.join(mode.as_str()).join("outcome.bin"))?;
    }
    Ok(outcome)
}

/// Runs several modes of one scenario, each on its own thread.
pub fn run_modes(
    scenario: &Scenario,
    modes: &[Mode],
    out: Option<&Path>,
    record_every: u64,
) -> Result<Vec<ModeOutcome>, WorldError> {
    run_modes_with_progress(scenario, modes, out, record_every, None)
}

/// [`run_modes`] with progress bars.
pub fn run_modes_with_progress(
    scenario: &Scenario,
    modes: &[Mode],
    out: Option<&Path>,
    record_every: u64,
    progress: Option<&crate::progress::Progress>,
) -> Result<Vec<ModeOutcome>, WorldError> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = modes
            .iter()
            .map(|&m| {
                scope.spawn(move || {
                    run_mode_with_progress(scenario, m, out, record_every, |t| {
                        if let Some(p) = progress {
                            p.set(m, t);
                        }
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a mode's thread panicked"))
            .collect()
    })
}
