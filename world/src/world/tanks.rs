//! The tanks' books: what the robots' reports of their energy tanks add up to (guarded mode).

use super::*;

impl World {
    /// Books the tanks' reports of this tick (guarded mode); returns the change of their total
    /// level since the start, J.
    pub(super) fn book_tanks(&mut self, inputs: &[ControlInput]) -> f64 {
        let k = self.tick;
        let Some(t) = &mut self.tanks else {
            return 0.0;
        };
        for ((last, inp), &up) in self.tank_last.iter_mut().zip(inputs).zip(&self.up) {
            if up {
                *last = [inp.tank, inp.paid, inp.refused, inp.filled];
            }
        }
        let live = |f: usize| self.tank_last.iter().map(|l| l[f]).sum::<f64>();
        t.final_level = live(0);
        t.min_level = inputs
            .iter()
            .zip(&self.up)
            .filter(|(_, up)| **up)
            .map(|(i, _)| i.tank)
            .fold(t.min_level, f64::min);
        t.paid = self.tank_retired[0] + live(1);
        t.refused = self.tank_retired[1] + live(2);
        t.filled = self.tank_retired[2] + live(3);
        t.spilled = t.initial + t.filled - t.paid - t.final_level - self.faults.tank_lost;
        t.limited_robot_ticks += inputs.iter().filter(|i| i.limited != 0).count() as u64;
        t.unpaid_max = t.unpaid_max.max((self.ledger.injected() - t.paid).abs());
        for (i, r) in self.returning.iter_mut().enumerate() {
            let scaled = self.scales.own(i).is_some();
            match (self.sensed[i].contact(), scaled, *r) {
                (false, true, None) => *r = Some(k),
                (true, _, Some(_)) => *r = None,
                (false, false, Some(start)) => {
                    t.returns += 1;
                    t.return_s_max = t.return_s_max.max((k - start) as f64 * self.scenario.dt);
                    *r = None;
                }
                _ => {}
            }
        }
        t.final_level - t.initial
    }
}
