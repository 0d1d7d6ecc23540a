//! The in-process transport: the world and every agent in one process, stepped in lock-step.

use agent::{Agent, AgentStep};
use protocol::shm::SnapshotEntry;
use protocol::{ControlInput, Mode, ScaleBroadcast, Scales, Scenario};
use std::path::Path;
use world::{ModeOutcome, Recorder, World, WorldError};

/// Every agent of a mode, stepped in one process on the world's snapshot.
pub struct Crowd {
    agents: Vec<Agent>,
    entries: Vec<SnapshotEntry>,
    steps: Vec<AgentStep>,
}

impl Crowd {
    pub fn new(scenario: &Scenario, mode: Mode) -> Self {
        let n = scenario.robots;
        Self {
            agents: (0..n).map(|i| Agent::new(i, scenario, mode)).collect(),
            entries: Vec::with_capacity(n),
            steps: Vec::with_capacity(n),
        }
    }

    /// Every agent's step at the world's current tick; `previous` are the broadcasts applied at
    /// the tick before (the α relay an agent process reads).
    pub fn step(&mut self, world: &World, previous: &[ScaleBroadcast]) -> &[AgentStep] {
        let tick = world.tick();
        let scales = Scales::from_broadcasts(self.agents.len(), tick, previous);
        self.entries.clear();
        self.entries.extend(world.entries());
        let group = protocol::Group::new(&self.entries, world.near().view());
        self.steps.clear();
        for a in &mut self.agents {
            let sensed = &self.entries[a.id].sensed;
            self.steps.push(a.step(tick, group, sensed, &scales));
        }
        &self.steps
    }
}

/// The agents' control law, as the replay of a sealed recording re-derives their inputs.
pub struct ReferenceLaw;

impl world::runlog::Law for ReferenceLaw {
    fn predictor(&self, scenario: &Scenario, mode: Mode) -> Box<dyn world::runlog::Predict> {
        Box::new(Crowd::new(scenario, mode))
    }
}

impl world::runlog::Predict for Crowd {
    fn predict(
        &mut self,
        world: &World,
        previous: &[ScaleBroadcast],
        inputs: &mut Vec<ControlInput>,
        broadcasts: &mut Vec<ScaleBroadcast>,
    ) {
        let steps = self.step(world, previous);
        inputs.clear();
        inputs.extend(steps.iter().map(|s| s.input));
        broadcasts.clear();
        broadcasts.extend(steps.iter().filter_map(|s| s.broadcast));
    }
}

/// Which run.log an in-process run writes into `<out>/<mode>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunLog {
    /// Sealed, written directly: the inputs are the control law's by construction.
    Sealed,
    /// Every tick's state, inputs and broadcasts (`launch run --full-log`).
    Full,
}

/// Runs one mode of a scenario; writes `<out>/<mode>/*.csv` when `out` is given.
pub fn run_mode(
    scenario: &Scenario,
    mode: Mode,
    out: Option<&Path>,
    record_every: u64,
) -> Result<ModeOutcome, WorldError> {
    run_mode_with_progress(scenario, mode, out, record_every, RunLog::Sealed, |_| {})
}

/// [`run_mode`], calling `progress` with the tick every 100 ticks.
pub fn run_mode_with_progress(
    scenario: &Scenario,
    mode: Mode,
    out: Option<&Path>,
    record_every: u64,
    log: RunLog,
    progress: impl Fn(u64),
) -> Result<ModeOutcome, WorldError> {
    run_mode_observed(scenario, mode, out, record_every, log, |world, _| {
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
    log: RunLog,
    mut observe: impl FnMut(&World, &[AgentStep]),
) -> Result<ModeOutcome, WorldError> {
    let mut world = World::new(scenario, mode)?;
    if let Some(dir) = out {
        let mut recorder =
            Recorder::create(&dir.join(mode.as_str()), record_every, scenario, mode)?;
        if log == RunLog::Sealed {
            recorder = recorder.sealed_by_construction(crate::seal::KEY_EVERY)?;
        }
        world = world.with_recorder(recorder);
    }
    let mut crowd = Crowd::new(scenario, mode);
    let mut inputs: Vec<ControlInput> = Vec::with_capacity(scenario.robots);
    let mut broadcasts: Vec<ScaleBroadcast> = Vec::new();
    while !world.is_done() {
        let steps = crowd.step(&world, &broadcasts);
        observe(&world, steps);
        inputs.clear();
        inputs.extend(steps.iter().map(|s| s.input));
        broadcasts.clear();
        broadcasts.extend(steps.iter().filter_map(|s| s.broadcast));
        world.advance(&inputs, &broadcasts)?;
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
    run_modes_with_progress(scenario, modes, out, record_every, RunLog::Sealed, None)
}

/// [`run_modes`] with progress bars.
pub fn run_modes_with_progress(
    scenario: &Scenario,
    modes: &[Mode],
    out: Option<&Path>,
    record_every: u64,
    log: RunLog,
    progress: Option<&crate::progress::Progress>,
) -> Result<Vec<ModeOutcome>, WorldError> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = modes
            .iter()
            .map(|&m| {
                scope.spawn(move || {
                    run_mode_with_progress(scenario, m, out, record_every, log, |t| {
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
