//! The end of a run: the last tick recorded and the mode's summary.

use super::*;

impl World {
    /// Ends the run: records the last tick and returns the summary.
    pub fn finish(mut self) -> Result<ModeOutcome, WorldError> {
        self.book()?;
        let wall_s = self.started.elapsed().as_secs_f64();
        self.record_tick()?;
        if let Some(rec) = self.recorder.take() {
            rec.finish()?;
        }
        let ticks = self.tick;
        let contact_ticks = self.contacts.iter().filter(|&&c| c > 0).count() as u64;
        let summary = ModeSummary {
            trajectory_hash: self.hasher.finalize().to_hex().to_string(),
            ticks,
            min_pair_distance: self.min_pair,
            min_obstacle_distance: self.min_obstacle,
            contact_ticks,
            max_simultaneous_contacts: self.contacts.iter().copied().max().unwrap_or(0) as usize,
            cost: CostSummary::of(&self.costs),
            cost_by_robot: self
                .costs_by_robot
                .iter()
                .map(|(&i, c)| (i, CostSummary::of(c)))
                .collect(),
            alpha: self.alpha_range,
            energy: EnergySummary {
                tanks: self.tanks,
                ..self.ledger.summary()
            },
            barycenter_final: *self.barycenter.last().expect("tick 0 is observed"),
            barycenter_dev_pct_max: None,
            wall_s,
            ticks_per_s: ticks as f64 / wall_s.max(1e-9),
            faults: self.faults,
            startup_s: self.startup_s,
            complete: ticks >= self.ticks,
            tuning: self.retunes,
        };
        Ok(ModeOutcome {
            mode: self.mode,
            summary,
            barycenter: self.barycenter,
            contacts: self.contacts,
        })
    }
}
