//! Replaying a recording of either format, and sealing a full one.

use super::sealed::{SealedTick, SealedWriter, same_broadcasts, same_input};
use super::{
    Format, Header, RunLogError, RunLogReader, SEALED_VERSION, SealStats, TickFrame, bits_equal,
};
use crate::{ModeOutcome, World};
use protocol::{ControlInput, Mode, ScaleBroadcast, Scenario};
use std::path::Path;

/// What the agents would send at the world's current tick, as the control law gives it.
pub trait Predict {
    /// Fills `inputs` (one per robot, in robot order) and `broadcasts` for the world's current
    /// tick; `previous` are the broadcasts applied at the tick before.
    fn predict(
        &mut self,
        world: &World,
        previous: &[ScaleBroadcast],
        inputs: &mut Vec<ControlInput>,
        broadcasts: &mut Vec<ScaleBroadcast>,
    );
}

/// The control law the agents run: a fresh predictor per recording.
pub trait Law {
    fn predictor(&self, scenario: &Scenario, mode: Mode) -> Box<dyn Predict>;
}

type Observe<'a> = dyn FnMut(&World, &TickFrame) -> std::io::Result<()> + 'a;

/// Re-derives a mode's outcome from its recording alone: the recorded scenario and inputs (a
/// sealed recording's from `law`, corrected by its exceptions) drive the world again, and every
/// tick is checked against the recording.
pub fn replay(path: &Path, law: &dyn Law) -> Result<ModeOutcome, RunLogError> {
    replay_observed(path, law, |_, _| Ok(()))
}

/// [`replay`], calling `observe` with the world at tick k and frame k before each step.
pub fn replay_observed(
    path: &Path,
    law: &dyn Law,
    observe: impl FnMut(&World, &TickFrame) -> std::io::Result<()>,
) -> Result<ModeOutcome, RunLogError> {
    replay_into(path, law, None, observe)
}

/// [`replay`], writing the run's CSVs again into `dir` (trajectory and energy every `every`
/// ticks and at the last, every contact sample), as the run wrote them with
/// `--record-every` = `every`.
pub fn replay_to_csv(
    path: &Path,
    law: &dyn Law,
    dir: &Path,
    every: u64,
) -> Result<ModeOutcome, RunLogError> {
    replay_into(path, law, Some((dir, every)), |_, _| Ok(()))
}

fn replay_into(
    path: &Path,
    law: &dyn Law,
    csv: Option<(&Path, u64)>,
    mut observe: impl FnMut(&World, &TickFrame) -> std::io::Result<()>,
) -> Result<ModeOutcome, RunLogError> {
    let mut log = RunLogReader::open(path)?;
    let mut world = new_world(&log)?;
    if let Some((dir, every)) = csv {
        let h = &log.header;
        let recorder =
            crate::Recorder::csv_only(dir, every, &h.scenario, h.mode).map_err(|source| {
                RunLogError::Io {
                    path: dir.display().to_string(),
                    source,
                }
            })?;
        world = world.with_recorder(recorder);
    }
    match log.format() {
        Format::Full => drive_full(&mut log, &mut world, &mut observe)?,
        Format::Sealed { .. } => {
            let mut predictor = law.predictor(&log.header.scenario, log.header.mode);
            drive_sealed(&mut log, &mut world, predictor.as_mut(), &mut observe)?;
        }
    }
    let name = log.path().to_string();
    if !world.is_done() {
        return Err(RunLogError::Incomplete {
            path: name,
            last: world.tick().saturating_sub(1),
            ticks: world.ticks(),
        });
    }
    let tick = world.tick();
    world.finish().map_err(world_err(&name, tick))
}

/// Writes the sealed form of the full recording `full` to `sealed`, a full state every
/// `key_every` ticks; the full recording is checked as [`replay`] checks it, complete or not.
pub fn seal(
    full: &Path,
    sealed: &Path,
    law: &dyn Law,
    key_every: u64,
) -> Result<SealStats, RunLogError> {
    let mut log = RunLogReader::open(full)?;
    let mut world = new_world(&log)?;
    let header = Header {
        format_version: SEALED_VERSION,
        ..log.header.clone()
    };
    let name = sealed.display().to_string();
    let io = |source| RunLogError::Io {
        path: name.clone(),
        source,
    };
    let mut out = SealedWriter::create(sealed, header, key_every.max(1)).map_err(io)?;
    let mut predictor = law.predictor(&log.header.scenario, log.header.mode);
    let mut stats = SealStats::default();
    let (mut inputs, mut broadcasts, mut previous) = (Vec::new(), Vec::new(), Vec::new());
    drive_full(&mut log, &mut world, &mut |world, f| {
        if let Some(tuning) = f.retuned {
            out.retuned(&protocol::Retuned {
                tick: f.tick,
                tuning,
            })?;
        }
        predictor.predict(world, &previous, &mut inputs, &mut broadcasts);
        let kept: Vec<(u32, ControlInput)> = (f.inputs.iter().enumerate())
            .filter(|&(i, r)| inputs.get(i).is_none_or(|p| !same_input(p, r)))
            .map(|(i, r)| (i as u32, *r))
            .collect();
        let own = (!same_broadcasts(&broadcasts, &f.broadcasts)).then(|| f.broadcasts.clone());
        stats.ticks += 1;
        stats.inputs_kept += kept.len() as u64;
        stats.broadcasts_kept += own.is_some() as u64;
        previous.clone_from(&f.broadcasts);
        out.tick(SealedTick {
            tick: f.tick,
            hash: world.running_hash(),
            key: out.is_key(f.tick).then(|| f.states.clone()),
            down: f.down.clone(),
            inputs: kept,
            broadcasts: own,
        })
    })?;
    out.finish().map_err(io)?;
    Ok(stats)
}

fn new_world(log: &RunLogReader) -> Result<World, RunLogError> {
    World::new(&log.header.scenario, log.header.mode).map_err(world_err(log.path(), 0))
}

fn world_err(path: &str, tick: u64) -> impl FnOnce(crate::WorldError) -> RunLogError + '_ {
    move |source| RunLogError::World {
        path: path.to_string(),
        tick,
        source: Box::new(source),
    }
}

fn tick_order(log: &RunLogReader, world: &World, got: u64) -> Result<(), RunLogError> {
    if got == world.tick() {
        return Ok(());
    }
    Err(RunLogError::TickOrder {
        path: log.path().to_string(),
        frame: log.frame_index(),
        expected: world.tick(),
        got,
    })
}

/// Marks the robots up or down as the recording says they were at this tick.
fn set_down(world: &mut World, down: &[u32]) {
    for i in 0..world.up().len() {
        let up = !down.contains(&(i as u32));
        if world.up()[i] != up {
            world.set_up(i, up, "as recorded");
        }
    }
}

/// Puts the frame's change of the tuning in effect, if any.
fn retune(log: &RunLogReader, world: &mut World, f: &TickFrame) -> Result<(), RunLogError> {
    if let Some(t) = f.retuned {
        world.retune(t).map_err(world_err(log.path(), f.tick))?;
    }
    Ok(())
}

/// Calls `observe`, then advances the world by the frame's inputs and broadcasts.
fn step(
    log: &RunLogReader,
    world: &mut World,
    f: &TickFrame,
    observe: &mut Observe<'_>,
) -> Result<(), RunLogError> {
    observe(world, f).map_err(|source| RunLogError::Io {
        path: log.path().to_string(),
        source,
    })?;
    world
        .advance(&f.inputs, &f.broadcasts)
        .map_err(world_err(log.path(), f.tick))
}

/// Replays a full recording's ticks, each recorded state checked bit for bit.
fn drive_full(
    log: &mut RunLogReader,
    world: &mut World,
    observe: &mut Observe<'_>,
) -> Result<(), RunLogError> {
    while let Some(f) = log.next_tick()? {
        tick_order(log, world, f.tick)?;
        let n = world.states().len();
        if let Some(robot) = (0..n).find(|&i| {
            f.states
                .get(i)
                .is_none_or(|s| !bits_equal(s, &world.states()[i]))
        }) {
            return Err(RunLogError::Diverged {
                path: log.path().to_string(),
                tick: f.tick,
                robot,
            });
        }
        retune(log, world, &f)?;
        set_down(world, &f.down);
        step(log, world, &f, observe)?;
    }
    Ok(())
}

/// Replays a sealed recording's ticks: the hash checked at every tick, the key states bit for
/// bit, the inputs and broadcasts the law's where the recording keeps none of its own.
fn drive_sealed(
    log: &mut RunLogReader,
    world: &mut World,
    predictor: &mut dyn Predict,
    observe: &mut Observe<'_>,
) -> Result<(), RunLogError> {
    let mut f = TickFrame {
        tick: 0,
        states: Vec::new(),
        inputs: Vec::new(),
        broadcasts: Vec::new(),
        down: Vec::new(),
        retuned: None,
    };
    let (mut predicted, mut previous) = (Vec::new(), Vec::new());
    while let Some(t) = log.next_sealed()? {
        tick_order(log, world, t.tick)?;
        f.tick = t.tick;
        f.retuned = log.retuned_at(t.tick);
        let n = world.states().len();
        let diverged = |robot| RunLogError::Diverged {
            path: log.path().to_string(),
            tick: t.tick,
            robot,
        };
        if let Some(key) = &t.key {
            let at = (0..n).find(|&i| {
                key.get(i)
                    .is_none_or(|s| !bits_equal(s, &world.states()[i]))
            });
            if let Some(robot) = at {
                return Err(diverged(robot));
            }
        }
        if world.running_hash() != t.hash {
            return Err(RunLogError::HashDiffers {
                path: log.path().to_string(),
                tick: t.tick,
            });
        }
        retune(log, world, &f)?;
        set_down(world, &t.down);
        predictor.predict(world, &previous, &mut f.inputs, &mut predicted);
        for &(i, input) in &t.inputs {
            match f.inputs.get_mut(i as usize) {
                Some(slot) => *slot = input,
                None => return Err(diverged(i as usize)),
            }
        }
        match t.broadcasts {
            Some(own) => f.broadcasts = own,
            None => f.broadcasts.clone_from(&predicted),
        }
        f.states.clear();
        f.states.extend_from_slice(world.states());
        f.down = t.down;
        step(log, world, &f, observe)?;
        previous.clone_from(&f.broadcasts);
    }
    Ok(())
}
