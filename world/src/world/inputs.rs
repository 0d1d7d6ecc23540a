//! The inputs of a tick: checked against the run, and those that take effect.

use super::*;
use std::borrow::Cow;

impl World {
    /// The run is not over, and there is one input per robot for this tick, in robot order, and
    /// every broadcast's sender is a robot of the run.
    pub(super) fn check(
        &self,
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
    ) -> Result<(), WorldError> {
        let k = self.tick;
        if self.is_done() {
            return Err(WorldError::Finished(self.ticks));
        }
        let n = self.states.len();
        if inputs.len() != n {
            return Err(WorldError::InputCount {
                tick: k,
                expected: n,
                got: inputs.len(),
            });
        }
        if let Some((index, inp)) = inputs
            .iter()
            .enumerate()
            .find(|(i, inp)| inp.robot as usize != *i || inp.tick != k)
        {
            return Err(WorldError::InputMismatch {
                tick: k,
                index,
                robot: inp.robot,
                input_tick: inp.tick,
            });
        }
        if let Some((index, b)) = broadcasts
            .iter()
            .enumerate()
            .find(|(_, b)| b.sender as usize >= n)
        {
            return Err(WorldError::BroadcastSender {
                tick: k,
                index,
                sender: b.sender,
                robots: n,
            });
        }
        Ok(())
    }

    /// The inputs and broadcasts that take effect: a robot that is down brakes with its local
    /// damping only (u_i = -b v_i), and its broadcasts are dropped.
    pub(super) fn applied<'a>(
        &self,
        inputs: &'a [ControlInput],
        broadcasts: &'a [ScaleBroadcast],
    ) -> (Cow<'a, [ControlInput]>, Cow<'a, [ScaleBroadcast]>) {
        if self.up.iter().all(|&u| u) {
            return (Cow::Borrowed(inputs), Cow::Borrowed(broadcasts));
        }
        let braked = inputs
            .iter()
            .zip(&self.states)
            .zip(&self.up)
            .map(|((inp, s), &up)| {
                if up {
                    *inp
                } else {
                    ControlInput {
                        tick: self.tick,
                        robot: inp.robot,
                        u: (-self.scenario.b * Vector3::from(s.v)).into(),
                        ..ControlInput::default()
                    }
                }
            })
            .collect();
        let kept = broadcasts
            .iter()
            .filter(|b| self.up[b.sender as usize])
            .copied()
            .collect();
        (Cow::Owned(braked), Cow::Owned(kept))
    }
}
