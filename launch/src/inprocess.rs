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
        let tuning = world.tuning();
        for a in &mut self.agents {
            a.retune(&tuning);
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

/// The live view of one in-process mode: a frame when one is due, and the last.
struct InProcessView {
    paced: crate::view::PacedView,
    frame: world::view::ViewFrame,
    inputs: Vec<ControlInput>,
}

impl InProcessView {
    fn new(server: &crate::view::ViewServer, scenario: &Scenario, mode: Mode) -> Self {
        Self {
            paced: server.mode(scenario, mode),
            frame: Default::default(),
            inputs: Vec::new(),
        }
    }

    /// Called with the world at tick k and the steps of tick k; none after the last tick.
    fn offer(&mut self, world: &World, steps: &[AgentStep]) {
        let last = world.is_done();
        if !last && !self.paced.due() {
            return;
        }
        self.inputs.clear();
        self.inputs.extend(steps.iter().map(|s| s.input));
        self.frame.fill(world, &self.inputs);
        if last {
            self.frame.header.flags |= protocol::shm::ViewHeader::DONE;
        }
        self.paced.log(&self.frame);
    }
}

/// [`run_mode`], calling `observe` with the world at tick k and every agent's step for tick k,
/// before the world advances, and once more with the world after its last tick and no steps.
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
    observe(&world, &[]);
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
    run_modes_with_progress(
        scenario,
        modes,
        out,
        record_every,
        RunLog::Sealed,
        Watchers::default(),
    )
}

/// Who watches an in-process run while it goes: progress bars, the live view.
#[derive(Clone, Copy, Default)]
pub struct Watchers<'a> {
    pub progress: Option<&'a crate::progress::Progress>,
    pub view: Option<&'a crate::view::ViewServer>,
}

/// [`run_modes`] with progress bars and a live view.
pub fn run_modes_with_progress(
    scenario: &Scenario,
    modes: &[Mode],
    out: Option<&Path>,
    record_every: u64,
    log: RunLog,
    watchers: Watchers<'_>,
) -> Result<Vec<ModeOutcome>, WorldError> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = modes
            .iter()
            .map(|&m| {
                scope.spawn(move || {
                    let mut view = watchers.view.map(|v| InProcessView::new(v, scenario, m));
                    run_mode_observed(scenario, m, out, record_every, log, |world, steps| {
                        if let Some(p) = watchers.progress
                            && world.tick() % 100 == 0
                        {
                            p.set(m, world.tick());
                        }
                        if let Some(v) = &mut view {
                            v.offer(world, steps);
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
