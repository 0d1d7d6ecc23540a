//! Sealing a finished run's recordings: each `<mode>/run.log` keeps a trajectory hash per tick,
//! a full state every [`KEY_EVERY`] ticks, and only the inputs and broadcasts that the agents'
//! control law does not reproduce on the replayed state (see `world::runlog`).

use crate::inprocess::ReferenceLaw;
use protocol::Mode;
use std::path::Path;
use world::runlog::{Format, RunLogError, RunLogReader, SealStats};

/// A full state every this many ticks (5 s of the paper's run).
pub const KEY_EVERY: u64 = 1000;

/// Seals the full recording `<dir>/run.log` in place; None when there is no full recording.
pub fn seal_mode(dir: &Path) -> Result<Option<SealStats>, RunLogError> {
    let full = dir.join("run.log");
    if !full.exists() || RunLogReader::open(&full)?.format() != Format::Full {
        return Ok(None);
    }
    let sealing = dir.join("run.log.sealing");
    let stats =
        world::runlog::seal(&full, &sealing, &ReferenceLaw, KEY_EVERY).inspect_err(|_| {
            let _ = std::fs::remove_file(&sealing);
        })?;
    std::fs::rename(&sealing, &full).map_err(|source| RunLogError::Io {
        path: full.display().to_string(),
        source,
    })?;
    Ok(Some(stats))
}

/// Seals the recordings of every mode of a run directory, one thread per mode. A recording
/// that cannot be sealed stays full, with a warning: its replay will say the same.
pub fn seal_run(out: &Path, modes: &[Mode]) {
    std::thread::scope(|scope| {
        for &mode in modes {
            let dir = out.join(mode.as_str());
            scope.spawn(move || match seal_mode(&dir) {
                Ok(Some(s)) => tracing::info!(
                    %mode,
                    ticks = s.ticks,
                    inputs_kept = s.inputs_kept,
                    broadcasts_kept = s.broadcasts_kept,
                    "sealed run.log"
                ),
                Ok(None) => {}
                Err(e) => {
                    eprintln!(
                        "warning: {mode}: run.log kept in full, it cannot be sealed: {}",
                        protocol::error::chain(&e)
                    )
                }
            });
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inprocess::Crowd;
    use protocol::{ControlInput, ScaleBroadcast, Scenario, ScenarioBuilder};
    use world::{ModeOutcome, Recorder, World};

    fn scenario() -> Scenario {
        ScenarioBuilder::from_preset(protocol::DEFAULT_PRESET)
            .and_then(|b| b.set("robots=8"))
            .and_then(|b| b.set("duration=6"))
            .and_then(|b| b.set("obstacle_offset=16"))
            .and_then(|b| b.build())
            .unwrap()
    }

    /// A guarded run in which robot 1's input is not the control law's at three ticks and one
    /// tick's broadcasts are dropped, as a late agent's or a faulty one's would be; the world
    /// writes the full recording.
    fn faulty_run(dir: &Path) -> ModeOutcome {
        let s = scenario();
        let mode = Mode::Guarded;
        let recorder = Recorder::create(&dir.join(mode.as_str()), 20, &s, mode).unwrap();
        let mut world = World::new(&s, mode).unwrap().with_recorder(recorder);
        let mut crowd = Crowd::new(&s, mode);
        let (mut inputs, mut broadcasts) =
            (Vec::<ControlInput>::new(), Vec::<ScaleBroadcast>::new());
        let mut dropped = false;
        while !world.is_done() {
            let steps = crowd.step(&world, &broadcasts);
            inputs.clear();
            inputs.extend(steps.iter().map(|s| s.input));
            broadcasts.clear();
            broadcasts.extend(steps.iter().filter_map(|s| s.broadcast));
            if [10, 11, 300].contains(&world.tick()) {
                inputs[1].u[0] += 0.5;
            }
            if !dropped && !broadcasts.is_empty() {
                broadcasts.clear();
                dropped = true;
            }
            world.advance(&inputs, &broadcasts).unwrap();
        }
        assert!(dropped, "the scenario makes broadcasts");
        world.finish().unwrap()
    }

    #[test]
    fn sealing_keeps_exactly_what_the_law_does_not_reproduce() {
        let dir = tempfile::tempdir().unwrap();
        let run = faulty_run(dir.path());
        let mode_dir = dir.path().join("guarded");
        let log = mode_dir.join("run.log");
        let full_size = std::fs::metadata(&log).unwrap().len();
        let from_full = world::runlog::replay(&log, &ReferenceLaw).unwrap();
        let stats = seal_mode(&mode_dir).unwrap().expect("a full recording");
        assert_eq!(stats.ticks, scenario().ticks());
        assert_eq!(stats.inputs_kept, 3);
        assert_eq!(stats.broadcasts_kept, 1);
        let reader = RunLogReader::open(&log).unwrap();
        assert_eq!(
            reader.format(),
            Format::Sealed {
                key_every: KEY_EVERY
            }
        );
        let sealed_size = std::fs::metadata(&log).unwrap().len();
        assert!(
            sealed_size * 20 < full_size,
            "{sealed_size} of {full_size} bytes"
        );
        let from_sealed = world::runlog::replay(&log, &ReferenceLaw).unwrap();
        let hash = |o: &ModeOutcome| o.summary.trajectory_hash.clone();
        assert_eq!(hash(&from_full), hash(&run));
        assert_eq!(hash(&from_sealed), hash(&run));
        assert_eq!(from_sealed.summary.energy, run.summary.energy);
        assert!(seal_mode(&mode_dir).unwrap().is_none(), "sealed once");
    }

    /// A law that is not the agents' cannot replay a sealed recording: the first tick where it
    /// differs is named.
    #[test]
    fn another_law_is_caught_at_the_first_tick_it_differs() {
        struct Lazy(Crowd);
        impl world::runlog::Predict for Lazy {
            fn predict(
                &mut self,
                world: &World,
                previous: &[ScaleBroadcast],
                inputs: &mut Vec<ControlInput>,
                broadcasts: &mut Vec<ScaleBroadcast>,
            ) {
                self.0.predict(world, previous, inputs, broadcasts);
                if world.tick() >= 42 {
                    inputs[0].u[1] *= 0.5;
                }
            }
        }
        struct LazyLaw;
        impl world::runlog::Law for LazyLaw {
            fn predictor(&self, s: &Scenario, mode: Mode) -> Box<dyn world::runlog::Predict> {
                Box::new(Lazy(Crowd::new(s, mode)))
            }
        }
        let dir = tempfile::tempdir().unwrap();
        faulty_run(dir.path());
        let mode_dir = dir.path().join("guarded");
        seal_mode(&mode_dir).unwrap();
        let err = world::runlog::replay(&mode_dir.join("run.log"), &LazyLaw).unwrap_err();
        assert!(
            matches!(err, RunLogError::HashDiffers { tick: 43, .. }),
            "{err}"
        );
    }

    /// A guarded run tuned twice while it goes: the recording keeps both changes, sealing keeps
    /// no input (the law applies them as the agents did), and either form replays the run, its
    /// energy books (α_0's change booked apart) and its list of changes.
    #[test]
    fn a_run_tuned_while_it_goes_seals_and_replays_with_its_changes() {
        let dir = tempfile::tempdir().unwrap();
        let s = scenario();
        let mode = Mode::Guarded;
        let recorder = Recorder::create(&dir.path().join(mode.as_str()), 20, &s, mode).unwrap();
        let mut world = World::new(&s, mode).unwrap().with_recorder(recorder);
        let mut crowd = Crowd::new(&s, mode);
        let (mut inputs, mut broadcasts) =
            (Vec::<ControlInput>::new(), Vec::<ScaleBroadcast>::new());
        while !world.is_done() {
            let mut t = world.tuning();
            match world.tick() {
                200 => (t.kappa_d, t.alpha_0, t.tank_max) = (2.0, 40.0, 1.0),
                600 => t.f_c = 0.8,
                _ => {}
            }
            world.retune(t).unwrap();
            let steps = crowd.step(&world, &broadcasts);
            inputs.clear();
            inputs.extend(steps.iter().map(|s| s.input));
            broadcasts.clear();
            broadcasts.extend(steps.iter().filter_map(|s| s.broadcast));
            world.advance(&inputs, &broadcasts).unwrap();
        }
        let run = world.finish().unwrap();
        let changes: Vec<(u64, usize)> = (run.summary.tuning.iter())
            .map(|c| (c.tick, c.changes.len()))
            .collect();
        assert_eq!(changes, [(200, 3), (600, 1)]);
        let e = &run.summary.energy;
        let booked = run.summary.tuning[0].storage_change;
        assert!(booked > 0.0 && e.tuning == booked, "{e:?}");
        assert!(e.ledger_residual_max < 1.0, "{e:?}");
        let mode_dir = dir.path().join("guarded");
        let log = mode_dir.join("run.log");
        let from_full = world::runlog::replay(&log, &ReferenceLaw).unwrap();
        let stats = seal_mode(&mode_dir).unwrap().expect("a full recording");
        assert_eq!((stats.inputs_kept, stats.broadcasts_kept), (0, 0));
        let from_sealed = world::runlog::replay(&log, &ReferenceLaw).unwrap();
        for replayed in [&from_full, &from_sealed] {
            assert_eq!(
                replayed.summary.trajectory_hash,
                run.summary.trajectory_hash
            );
            assert_eq!(replayed.summary.tuning, run.summary.tuning);
            assert_eq!(replayed.summary.energy, run.summary.energy);
        }
        let untuned = crate::inprocess::run_mode(&s, mode, None, 20).unwrap();
        assert_ne!(untuned.summary.trajectory_hash, run.summary.trajectory_hash);
    }

    /// What the world refuses of a change: the scenario's own checks, with the field named.
    #[test]
    fn a_change_the_scenario_refuses_is_not_made() {
        let mut world = World::new(&scenario(), Mode::Tunable).unwrap();
        let mut t = world.tuning();
        t.alpha_min = 50.0;
        let e = world.retune(t).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid scenario: alpha_0 = 30 must lie in [alpha_min, alpha_max] = [50, 100]"
        );
        assert_eq!(world.tuning(), protocol::Tuning::of(&scenario()));
        assert_eq!(world.retunes(), 0);
    }
}
