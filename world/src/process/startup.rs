//! Start-up: every agent announces itself; then the hold (`--hold-start`) or the pause
//! (`--pause-at-start`) before tick 0.

use super::{Ctx, ProcessError, State};
use protocol::wake::Woke;
use std::time::{Duration, Instant};

/// The longest nap while agents announce themselves or the run is paused: every nap ends in a
/// look, so a hello or a start is seen at the latest this late even with no wake-up.
const NAP: Duration = Duration::from_millis(100);

impl Ctx<'_> {
    /// Waits for every agent's hello. Hellos of another scenario or protocol are refused (the
    /// agent sees the same mismatch in the snapshot and exits).
    pub(super) fn start_up(&mut self) -> Result<State, ProcessError> {
        let timeout = self.limits.startup_timeout;
        let started = Instant::now();
        let mut last: Option<Woke> = None;
        loop {
            let seen = self.bell.arrivals();
            self.admit_hellos()?;
            let missing = self.gate.pids.iter().filter(|p| p.is_none()).count();
            if let Some(w) = last.take() {
                self.wakeups.record(w);
            }
            if missing == 0 {
                break;
            }
            let left = timeout.saturating_sub(started.elapsed());
            if left.is_zero() {
                return Err(ProcessError::MissingAgents {
                    waited: started.elapsed().as_secs_f64(),
                    robots: self.n,
                    missing: (0..self.n)
                        .filter(|&i| self.gate.pids[i].is_none())
                        .collect(),
                });
            }
            // A hello published before this process subscribed is lost (the agent repeats
            // it): it still moved the count, so the wait ends early and the world looks again.
            let w = self.bell.wait_arrivals(seen, missing as u32, left.min(NAP));
            if w != Woke::Hinted && self.stop_requested() {
                return Ok(State::Abort);
            }
            last = Some(w);
        }
        self.gate.joining.iter_mut().for_each(|j| *j = false);
        self.remote = self.gate.hosts.iter().any(|&h| h != 0);
        for (i, pid) in self.gate.pids.iter().enumerate() {
            self.world.set_owner(i, pid.unwrap_or(0));
        }
        tracing::info!(robots = self.n, run = %self.run, secs = started.elapsed().as_secs_f64(), "all agents connected");
        Ok(State::Hold)
    }

    /// Holds `--hold-start` seconds, then, with `--pause-at-start`, until `launch resume` asks
    /// for the start. The start is a state in the run's bell, read on every nap: a resume
    /// asked at any time, even before this process looked, is never missed.
    pub(super) fn hold(&mut self) -> Result<State, ProcessError> {
        let hold = self.limits.hold;
        let held = Instant::now();
        let mut last: Option<Woke> = None;
        loop {
            let seen = self.bell.arrivals();
            // Hellos of restarted processes are validated while holding.
            self.admit_hellos()?;
            self.gate.joining.iter_mut().for_each(|j| *j = false);
            let holding = held.elapsed() < hold;
            let paused = self.args.pause_at_start && !self.bell.start_asked();
            if let Some(w) = last.take() {
                self.wakeups.record(w);
            }
            if !holding && !paused {
                break;
            }
            if holding {
                // A deliberate sleep, not a wait for a wake-up.
                if !self.sleep(hold.saturating_sub(held.elapsed()).min(NAP)) {
                    return Ok(State::Abort);
                }
                continue;
            }
            let w = self.bell.wait_arrivals(seen, 1, NAP);
            if w != Woke::Hinted && self.stop_requested() {
                return Ok(State::Abort);
            }
            last = Some(w);
        }
        self.bell.take_start();
        self.pacing.start();
        self.world.set_startup(self.began.elapsed().as_secs_f64());
        Ok(State::Issue { attempt: 0 })
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{Agents, TestRun, args};
    use super::*;

    #[test]
    fn every_hello_admits_its_robot_and_the_start_up_ends() {
        let run = TestRun::new("startup");
        let a = args(&run.0, &[]);
        let mut ctx = Ctx::open(&a, &run.0).unwrap();
        let agents = Agents::new(&run.0, &a);
        agents.hello(1);
        agents.hello(0);
        assert_eq!(ctx.start_up().unwrap(), State::Hold);
        assert_eq!(ctx.gate.pids, [Some(std::process::id()); 2]);
        assert_eq!(ctx.wakeups.found_by_timeout, 0);
    }

    #[test]
    fn a_missing_agent_is_named_once_the_start_up_times_out() {
        let run = TestRun::new("missing");
        let a = args(&run.0, &["--startup-timeout", "0.3"]);
        let mut ctx = Ctx::open(&a, &run.0).unwrap();
        let agents = Agents::new(&run.0, &a);
        agents.hello(0);
        let e = ctx.start_up().unwrap_err();
        assert!(
            matches!(&e, ProcessError::MissingAgents { missing, .. } if missing == &[1]),
            "{e}"
        );
    }

    #[test]
    fn a_world_that_fails_alone_leaves_no_memory_behind() {
        let run = TestRun::new("alone");
        let a = args(&run.0, &["--startup-timeout", "0.2"]);
        assert!(matches!(
            super::super::run(&a),
            Err(ProcessError::MissingAgents { .. })
        ));
        assert_eq!(run.0.leftovers(), Vec::<std::path::PathBuf>::new());
    }

    #[test]
    fn a_start_asked_before_the_paused_world_looks_is_taken() {
        let run = TestRun::new("paused");
        let a = args(&run.0, &["--pause-at-start"]);
        let mut ctx = Ctx::open(&a, &run.0).unwrap();
        let agents = Agents::new(&run.0, &a);
        agents.hello(0);
        agents.hello(1);
        assert_eq!(ctx.start_up().unwrap(), State::Hold);
        // `launch resume` came first: the start is a state, not an event to be caught.
        agents.bell.ask_start();
        assert_eq!(ctx.hold().unwrap(), State::Issue { attempt: 0 });
        assert!(agents.bell.started());
    }
}
