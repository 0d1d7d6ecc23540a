//! Hold or take down: once a tick's inputs are in (or their deadline passed), each robot's
//! input for the tick is its own, its last one held (a late robot in real time), or none (a
//! robot down); a robot late too many ticks in a row is taken down. Then the world advances.

use super::{Ctx, ProcessError, State};
use crate::World;
use protocol::{ControlInput, ScaleBroadcast, Scales};
use std::collections::VecDeque;
use std::time::Instant;

/// Per robot, what the ticks carry over.
pub(super) struct Ticks {
    /// This tick's input from each robot, as it came.
    pub(super) slots: Vec<Option<ControlInput>>,
    /// Each robot's last input (held while it is late).
    held: Vec<Option<ControlInput>>,
    misses_in_row: Vec<u32>,
    /// Real time: the robot missed this tick's deadline.
    pub(super) late: Vec<bool>,
    /// Real time: a late robot's broadcast, applied when it arrives.
    pub(super) late_broadcast: Vec<Option<ScaleBroadcast>>,
    /// Real time: the scales in effect at the last ticks, by tick.
    history: VecDeque<(u64, Scales)>,
    /// The α relay in effect at this tick, and the one collected for the next.
    pub(super) relay: Vec<ScaleBroadcast>,
    pub(super) next_relay: Vec<ScaleBroadcast>,
    /// When this tick's snapshot went out.
    pub(super) asked: Instant,
    pub(super) received: Vec<ControlInput>,
}

impl Ticks {
    pub(super) fn new(n: usize) -> Self {
        Self {
            slots: vec![None; n],
            held: vec![None; n],
            misses_in_row: vec![0; n],
            late: vec![false; n],
            late_broadcast: vec![None; n],
            history: VecDeque::new(),
            relay: Vec::new(),
            next_relay: Vec::new(),
            asked: Instant::now(),
            received: Vec::with_capacity(n),
        }
    }

    /// Forgets what a robot that rejoins carried.
    pub(super) fn rejoin(&mut self, i: usize) {
        self.held[i] = None;
        self.misses_in_row[i] = 0;
    }
}

/// What a robot's input for tick k is, given what came.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Input {
    /// Its own, on time.
    Own(ControlInput),
    /// Late (real time): its last input, held for this tick.
    Held(ControlInput),
    /// Down, or no input ever: zero.
    None(ControlInput),
}

impl Input {
    pub(super) fn of(
        k: u64,
        i: usize,
        slot: Option<ControlInput>,
        late: bool,
        held: Option<ControlInput>,
    ) -> Self {
        let blank = ControlInput {
            tick: k,
            robot: i as u32,
            ..ControlInput::default()
        };
        match slot {
            Some(input) => Self::Own(input),
            None if late => Self::Held(ControlInput {
                tick: k,
                robot: i as u32,
                ..held.unwrap_or_default()
            }),
            None => Self::None(blank),
        }
    }

    pub(super) fn value(&self) -> ControlInput {
        match *self {
            Self::Own(c) | Self::Held(c) | Self::None(c) => c,
        }
    }
}

impl Ctx<'_> {
    /// Robots whose process announced itself again after start-up are back up.
    pub(super) fn rejoin(&mut self, k: u64) {
        for i in 0..self.n {
            if std::mem::take(&mut self.gate.joining[i]) {
                let pid = self.gate.pids[i].unwrap_or(0);
                tracing::warn!(robot = i, pid, tick = k, "robot back up");
                self.world.set_owner(i, pid);
                self.world
                    .set_up(i, true, format!("process pid {pid} rejoined"));
                self.ticks.rejoin(i);
            }
        }
    }

    /// Every robot's input of this tick, held or none where it is missing; the world advances
    /// by one tick and robots late too often are taken down.
    pub(super) fn advance(&mut self) -> Result<State, ProcessError> {
        let k = self.world.tick();
        let realtime = self.pacing.sync == super::Sync::Realtime;
        let t = &mut self.ticks;
        t.received.clear();
        if realtime {
            t.history.push_back((k, self.world.scales().clone()));
            while t.history.len() > self.args.max_misses as usize + 2 {
                t.history.pop_front();
            }
        }
        for i in 0..self.n {
            let input = Input::of(k, i, t.slots[i], t.late[i], t.held[i]);
            match input {
                Input::Own(c) => {
                    t.late_broadcast[i] = None;
                    t.misses_in_row[i] = 0;
                    t.held[i] = Some(c);
                }
                Input::Held(_) => {
                    let faults = self.world.faults_mut();
                    *faults.deadline_misses.entry(i).or_default() += 1;
                    t.misses_in_row[i] += 1;
                    let computed_at = t.held[i].map_or(k, |h| h.tick);
                    let mismatched = scale_mismatch(&self.world, &t.history, i, computed_at);
                    let faults = self.world.faults_mut();
                    faults.scale_mismatch_edge_ticks += mismatched;
                    if let Some(b) = t.late_broadcast[i].take() {
                        faults.late_broadcasts += 1;
                        t.next_relay.push(ScaleBroadcast {
                            effective_tick: k + 1,
                            ..b
                        });
                    }
                }
                Input::None(_) => {}
            }
            t.received.push(input.value());
        }
        t.next_relay.sort_by_key(|b| b.sender);
        self.offer_view()?;
        let t = &mut self.ticks;
        // Booked once the next tick is issued ([`World::book`]), while the agents work.
        self.world.advance_state(&t.received, &t.next_relay)?;
        std::mem::swap(&mut t.relay, &mut t.next_relay);
        for i in 0..self.n {
            t.late[i] = false;
            if t.misses_in_row[i] >= self.args.max_misses && self.world.up()[i] {
                tracing::warn!(
                    robot = i,
                    tick = k + 1,
                    misses = t.misses_in_row[i],
                    "agent too late: robot down"
                );
                self.world.set_up(
                    i,
                    false,
                    format!("{} deadlines missed in a row", t.misses_in_row[i]),
                );
                self.gate.expel(i);
            }
        }
        Ok(State::Issue { attempt: 0 })
    }
}

/// Edges of robot i whose scale at tick `then` (when its held input was computed) differs from
/// the scale in effect now: on these, the two ends act on different scales this tick.
fn scale_mismatch(world: &World, history: &VecDeque<(u64, Scales)>, i: usize, then: u64) -> u64 {
    let a0 = world.scenario().alpha_0;
    let old = history.iter().find(|(t, _)| *t == then).map(|(_, s)| s);
    world
        .edges()
        .iter()
        .filter(|e| e.i as usize == i || e.j as usize == i)
        .filter(|e| {
            let (a, b) = (e.i as usize, e.j as usize);
            let now = world.scales().edge(a, b, a0);
            old.is_none_or(|o| o.edge(a, b, a0) != now)
        })
        .count() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(tick: u64, robot: u32, u: f64) -> ControlInput {
        ControlInput {
            tick,
            robot,
            u: [u, 0.0, 0.0],
            ..ControlInput::default()
        }
    }

    #[test]
    fn an_input_that_came_is_the_robots_own() {
        let c = input(7, 2, 1.5);
        assert_eq!(Input::of(7, 2, Some(c), false, None), Input::Own(c));
    }

    #[test]
    fn a_late_robots_last_input_is_held_for_this_tick() {
        let last = input(5, 2, 1.5);
        let got = Input::of(7, 2, None, true, Some(last));
        assert_eq!(
            got,
            Input::Held(input(7, 2, 1.5)),
            "held, stamped with this tick"
        );
    }

    #[test]
    fn a_robot_with_no_input_and_not_late_gets_none() {
        assert_eq!(
            Input::of(7, 3, None, false, Some(input(6, 3, 2.0))).value(),
            input(7, 3, 0.0)
        );
        // Late with nothing to hold (late at its first tick): zero input too.
        assert_eq!(Input::of(7, 3, None, true, None).value(), input(7, 3, 0.0));
    }

    #[test]
    fn scale_mismatch_counts_the_edges_whose_scale_changed_since_the_held_input() {
        let s = protocol::Scenario {
            robots: 8,
            ..protocol::Scenario::default()
        };
        let world = World::new(&s, protocol::Mode::Tunable).unwrap();
        let mut history = VecDeque::new();
        history.push_back((0, world.scales().clone()));
        // Nothing changed since tick 0.
        assert_eq!(scale_mismatch(&world, &history, 0, 0), 0);
        // A tick not in the history: every edge of the robot counts.
        let edges = world
            .edges()
            .iter()
            .filter(|e| e.i == 0 || e.j == 0)
            .count() as u64;
        assert_eq!(scale_mismatch(&world, &history, 0, 99), edges);
    }
}
