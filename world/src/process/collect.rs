//! Collect: every live agent's input of the tick just issued. The world sleeps on the run's
//! bell until the last of them is in (one wake-up per tick); it looks at its inputs after every
//! wait, and every wait is bounded, so that a dead agent, a deadline or a timeout is noticed.

use super::gate::Timing;
use super::{Ctx, ProcessError, State, Sync};
use protocol::shm::Uplink;
use protocol::wake::Woke;
use std::time::{Duration, Instant};

/// How often the world looks for dead agents while an input is missing.
const LIVENESS: Duration = Duration::from_millis(50);

/// Oversleeping a wait by more than this means the machine stalled the world (real time).
const STALL: Duration = Duration::from_millis(2);

/// How collecting a tick ended.
enum Collected {
    /// Every live agent's input is in, or the deadline passed (real time).
    Complete,
    /// A robot was found down (or restarted): the tick is issued again.
    Reissue,
    /// SIGINT or SIGTERM.
    Stopped,
}

impl Ctx<'_> {
    pub(super) fn collect(&mut self, attempt: u32) -> Result<State, ProcessError> {
        Ok(match self.collect_inputs(attempt)? {
            Collected::Complete => State::Advance,
            Collected::Reissue => State::Issue {
                attempt: attempt + 1,
            },
            Collected::Stopped => State::Finish { stopped: true },
        })
    }

    fn collect_inputs(&mut self, attempt: u32) -> Result<Collected, ProcessError> {
        let tick_timeout = self.limits.tick_timeout;
        let k = self.world.tick();
        let realtime = self.pacing.sync == Sync::Realtime;
        self.ticks.slots.iter_mut().for_each(|s| *s = None);
        self.ticks.next_relay.clear();
        let need = self.world.up().iter().filter(|&&u| u).count();
        let mut have = 0;
        let asked = self.ticks.asked;
        let mut swept = asked;
        let mut deadline = self.pacing.deadline(k, asked);
        let mut stalled = false;
        let mut last: Option<Woke> = None;
        loop {
            // The count is read before the look, so that what the look missed moves it.
            let seen = self.bell.arrivals();
            have += self.take_inputs(k, attempt, realtime)?;
            if let Some(w) = last.take() {
                self.wakeups.record(w);
            }
            // A restarted process announced itself while its robot still counted as up: its
            // old process is gone.
            let restarted: Vec<usize> = (0..self.n)
                .filter(|&i| self.gate.joining[i] && self.world.up()[i])
                .collect();
            if !restarted.is_empty() {
                self.run.sweep_nodes();
                for &i in &restarted {
                    self.world
                        .set_up(i, false, "process restarted before its death was seen");
                }
                return Ok(Collected::Reissue);
            }
            if have == need {
                return Ok(Collected::Complete);
            }
            let now = Instant::now();
            if now.duration_since(swept) >= LIVENESS {
                swept = now;
                if self.take_down_dead(k) {
                    return Ok(Collected::Reissue);
                }
            }
            if let Some(d) = deadline
                && now >= d
            {
                // Real time: a late robot's last input is held for this tick (zero-order hold).
                for i in 0..self.n {
                    if self.world.up()[i] && self.ticks.slots[i].is_none() {
                        self.ticks.late[i] = true;
                    }
                }
                return Ok(Collected::Complete);
            }
            let left = match deadline {
                Some(d) => d.saturating_duration_since(now),
                None => {
                    let left = tick_timeout.saturating_sub(asked.elapsed());
                    if left.is_zero() {
                        return Err(ProcessError::InputTimeout {
                            tick: k,
                            waited: asked.elapsed().as_secs_f64(),
                            missing: (0..self.n)
                                .filter(|&i| self.world.up()[i] && self.ticks.slots[i].is_none())
                                .collect(),
                        });
                    }
                    left
                }
            };
            let nap = left.min(
                LIVENESS
                    .saturating_sub(now.duration_since(swept))
                    .max(LIVENESS / 10),
            );
            let napped = Instant::now();
            let w = self.bell.wait_arrivals(seen, (need - have) as u32, nap);
            if w != Woke::Hinted && self.stop_requested() {
                return Ok(Collected::Stopped);
            }
            // The world itself was not running (the machine stalled it): the agents were
            // stalled alike, so the deadline moves by what the world overslept.
            let overslept = napped.elapsed().saturating_sub(nap);
            if let Some(d) = deadline.as_mut()
                && overslept > STALL
            {
                *d += overslept;
                if !std::mem::replace(&mut stalled, true) {
                    self.world.faults_mut().world_stalls += 1;
                }
            }
            last = Some(w);
        }
    }

    /// Takes every uplink visible now: the inputs of tick k (attempt `attempt`) it counts, late
    /// broadcasts it keeps (real time), hellos and refusals it hands to the gate. How many new
    /// inputs of this tick it took.
    fn take_inputs(&mut self, k: u64, attempt: u32, realtime: bool) -> Result<usize, ProcessError> {
        self.inputs.receive(&mut self.uplinks)?;
        let mut took = 0;
        for idx in 0..self.uplinks.len() {
            let (g, u) = self.uplinks[idx];
            let Some(robot) = self.gate.admit(g, &u, &mut self.world) else {
                continue;
            };
            if u.kind != Uplink::INPUT || !self.world.up()[robot] {
                continue;
            }
            self.agent_wakeups[robot] = u.wakeups;
            match self.gate.timing(&u, k, attempt, realtime) {
                Timing::Current => {}
                Timing::Earlier => {
                    // Real time: a late robot's broadcast is applied when it arrives.
                    if realtime && u.input.tick < k {
                        self.ticks.late_broadcast[robot] = u.broadcast();
                    }
                    continue;
                }
                Timing::Invalid(reason) => {
                    self.gate.reject(&mut self.world, &u, reason);
                    continue;
                }
            }
            let slot = &mut self.ticks.slots[robot];
            if slot.is_none() {
                took += 1;
                self.ticks.next_relay.extend(u.broadcast());
                let us = self.ticks.asked.elapsed().as_secs_f64() * 1e6;
                self.latency.record(us);
                if self.remote {
                    self.by_host
                        .entry(self.gate.hosts[robot])
                        .or_default()
                        .record(us);
                }
            }
            *slot = Some(u.input);
        }
        Ok(took)
    }

    /// One signal-0 per missing robot to its accepted process; the run's node records are read
    /// (N files) only once a process is found gone, to remove its stale ports. Whether any
    /// robot was taken down.
    fn take_down_dead(&mut self, k: u64) -> bool {
        let dead: Vec<usize> = (0..self.n)
            .filter(|&i| self.world.up()[i] && self.ticks.slots[i].is_none() && !self.gate.runs(i))
            .collect();
        if dead.is_empty() {
            return false;
        }
        self.run.sweep_nodes();
        for &i in &dead {
            let silent = self.gate.heard[i].elapsed().as_secs_f64() * 1e3;
            tracing::warn!(
                robot = i,
                tick = k,
                silent_ms = silent,
                "agent process dead: robot down"
            );
            let why = match self.gate.hosts[i] {
                0 => format!("process dead, last heard {silent:.0} ms before"),
                h => format!(
                    "host {h} lost the process or went silent, last heard {silent:.0} ms before"
                ),
            };
            self.world.set_up(i, false, why);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{Agents, TestRun, args};
    use super::*;

    /// A world past start-up, with tick 0 issued.
    fn issued<'a>(run: &'a TestRun, a: &'a super::super::WorldArgs) -> (Ctx<'a>, Agents) {
        let mut ctx = Ctx::open(a, &run.0).unwrap();
        let agents = Agents::new(&run.0, a);
        agents.hello(0);
        agents.hello(1);
        assert_eq!(ctx.start_up().unwrap(), State::Hold);
        assert_eq!(ctx.hold().unwrap(), State::Issue { attempt: 0 });
        assert_eq!(ctx.issue(0).unwrap(), State::Collect { attempt: 0 });
        (ctx, agents)
    }

    #[test]
    fn a_tick_is_complete_once_every_input_is_in() {
        let run = TestRun::new("collect");
        let a = args(&run.0, &[]);
        let (mut ctx, _agents) = issued(&run, &a);
        let (done, collected) = std::sync::mpsc::channel::<()>();
        std::thread::scope(|s| {
            // Ports stay in the thread that made them: the late inputs come from ports of
            // their own (the same process, so the same pid the gate took), which live until
            // the world has them (a publisher's samples go with it).
            let (run, a) = (&run, &a);
            s.spawn(move || {
                let late = Agents::new(&run.0, a);
                std::thread::sleep(Duration::from_millis(30));
                late.input(1, 0, 0);
                late.input(0, 0, 0);
                let _ = collected.recv();
            });
            let state = ctx.collect(0);
            let _ = done.send(());
            assert_eq!(state.unwrap(), State::Advance);
        });
        assert!(ctx.ticks.slots.iter().all(Option::is_some));
        // The world slept until the inputs woke it, and no wait ran out with them there.
        assert!(ctx.wakeups.hinted >= 1, "{:?}", ctx.wakeups);
        assert_eq!(ctx.wakeups.found_by_timeout, 0);
        assert_eq!(ctx.advance().unwrap(), State::Issue { attempt: 0 });
        assert_eq!(ctx.world.tick(), 1);
    }

    #[test]
    fn inputs_for_an_attempt_not_issued_are_refused_and_the_timeout_names_who_is_missing() {
        let run = TestRun::new("timeout");
        let a = args(&run.0, &["--tick-timeout", "0.3"]);
        let (mut ctx, agents) = issued(&run, &a);
        agents.input(0, 0, 5);
        let e = ctx.collect(0).unwrap_err();
        assert!(
            matches!(&e, ProcessError::InputTimeout { tick: 0, missing, .. } if missing == &[0, 1]),
            "{e}"
        );
        let refused: Vec<_> = ctx
            .world
            .faults()
            .rejected
            .iter()
            .map(|r| r.reason.as_str())
            .collect();
        assert_eq!(refused, ["input for an attempt not issued"]);
    }
}
