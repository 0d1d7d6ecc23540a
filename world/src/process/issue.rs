//! Issue a tick: wait until it is due (paced and real time), then publish the α relay, the
//! neighbour lists and the snapshot, and ring the run's bell once for every waiting process.

use super::{Ctx, ProcessError, State, Sync, WorldArgs, port};
use iceoryx2::service::port_factory::PortFactory as _;
use protocol::shm::{self, AlphaHeader, SnapshotHeader};
use std::time::{Duration, Instant};

/// When ticks are due: never in lock-step; tick k at k / rate seconds after tick 0 otherwise.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pacing {
    pub(super) sync: Sync,
    rate: Option<f64>,
    /// 1 / rate (zero in lock-step).
    pub(super) period: Duration,
    /// Tick 0's instant.
    pub(super) clock: Instant,
}

impl Pacing {
    pub(super) fn new(args: &WorldArgs, dt: f64) -> Result<Self, ProcessError> {
        let rate = match (args.sync, args.rate) {
            (Sync::Lockstep, _) => None,
            (_, None) => Some(1.0 / dt),
            (_, Some(r)) if r.is_finite() && r > 0.0 => Some(r),
            (_, Some(r)) => {
                return Err(ProcessError::Positive {
                    field: "rate",
                    value: r,
                });
            }
        };
        Ok(Self {
            sync: args.sync,
            rate,
            period: rate.map_or(Duration::ZERO, |r| Duration::from_secs_f64(1.0 / r)),
            clock: Instant::now(),
        })
    }

    /// Tick 0 is now.
    pub(super) fn start(&mut self) {
        self.clock = Instant::now();
    }

    /// When tick k is due, after tick 0.
    pub(super) fn due(&self, k: u64) -> Option<Duration> {
        self.rate.map(|r| Duration::from_secs_f64(k as f64 / r))
    }

    /// Real time: the instant by which an input of tick k asked at `asked` must be in: the
    /// next tick, and never sooner than one period after its snapshot (when the world itself
    /// ran late, it catches up without blaming the agents).
    pub(super) fn deadline(&self, k: u64, asked: Instant) -> Option<Instant> {
        self.due(k + 1)
            .filter(|_| self.sync == Sync::Realtime)
            .map(|d| (self.clock + d).max(asked + self.period))
    }

    /// Real time: whether tick k is issued more than a period after it was due.
    pub(super) fn overrun(&self, k: u64, now: Instant) -> bool {
        self.sync == Sync::Realtime
            && self
                .due(k)
                .is_some_and(|d| now.duration_since(self.clock) > d + self.period)
    }
}

impl Ctx<'_> {
    /// Publishes the current tick; the first attempt waits until it is due.
    pub(super) fn issue(&mut self, attempt: u32) -> Result<State, ProcessError> {
        let k = self.world.tick();
        if attempt == 0 {
            self.rejoin(k);
            if self.pacing.overrun(k, Instant::now()) {
                self.world.faults_mut().world_overruns += 1;
            }
            if let Some(due) = self.pacing.due(k) {
                let left = due.saturating_sub(self.pacing.clock.elapsed());
                if !left.is_zero() && !self.sleep(left) {
                    return Ok(State::Finish { stopped: true });
                }
            }
            self.retune()?;
        }
        let done = self.world.is_done();
        self.publish(k, attempt, done)?;
        // The last step's figures, while the agents compute this tick's inputs.
        self.world.book()?;
        Ok(if done {
            State::Finish { stopped: false }
        } else {
            State::Collect { attempt }
        })
    }

    fn publish(&mut self, k: u64, attempt: u32, done: bool) -> Result<(), ProcessError> {
        let relay = &self.ticks.relay;
        if !relay.is_empty() {
            let mut batch = self
                .ports
                .alpha
                .loan_slice_uninit(relay.len())
                .map_err(port("loaning α relay"))?;
            *batch.user_header_mut() = AlphaHeader {
                effective_tick: k,
                count: relay.len() as u32,
                reserved: 0,
            };
            batch
                .write_from_slice(relay)
                .send()
                .map_err(port("sending α relay"))?;
        }
        // The lists are for other readers (agents find their own in the snapshot, and the
        // hosts' bridges do not send them): published while one subscribes.
        if (self.services.near()?)
            .dynamic_config()
            .number_of_subscribers()
            > 0
        {
            self.ports
                .send_near(self.world.near(), k, attempt)
                .map_err(ProcessError::Ipc)?;
        }
        let mut sample = self
            .ports
            .state
            .loan_slice_uninit(self.n)
            .map_err(port("loaning snapshot"))?;
        *sample.user_header_mut() = SnapshotHeader {
            protocol_version: shm::PROTOCOL_VERSION,
            flags: if done { SnapshotHeader::DONE } else { 0 },
            tick: k,
            t: self.world.time(),
            scenario_hash: self.hash,
            robots: self.n as u32,
            broadcasts: relay.len() as u32,
            attempt,
            down: self.world.up().iter().filter(|&&u| !u).count() as u32,
            tuning: self.world.tuning(),
            lists_since: self.world.lists_since(),
        };
        {
            let mut entries = self.world.entries();
            sample
                .write_from_fn(|_| entries.next().expect("one entry per robot"))
                .send()
                .map_err(port("sending snapshot"))?;
        }
        self.ticks.asked = Instant::now();
        self.bell.ring();
        // For iceoryx2's own tools and bindings (the Python example): an event per tick.
        self.ports
            .notifier
            .notify()
            .map_err(port("notifying listeners"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pacing(sync: Sync, rate: Option<f64>) -> Pacing {
        let args = <WorldArgs as clap::FromArgMatches>::from_arg_matches(
            &<WorldArgs as clap::Args>::augment_args(clap::Command::new("world"))
                .try_get_matches_from(["world", "--run-id", "x"])
                .unwrap(),
        )
        .unwrap();
        let args = WorldArgs { sync, rate, ..args };
        Pacing::new(&args, 0.005).unwrap()
    }

    #[test]
    fn lock_step_has_no_due_times_or_deadlines() {
        let p = pacing(Sync::Lockstep, Some(100.0));
        assert_eq!(p.due(10), None);
        assert_eq!(p.deadline(10, Instant::now()), None);
        assert!(!p.overrun(10, Instant::now() + Duration::from_secs(60)));
    }

    #[test]
    fn real_time_runs_at_1_over_dt_by_default() {
        let p = pacing(Sync::Realtime, None);
        assert_eq!(p.due(200), Some(Duration::from_secs(1)));
        assert_eq!(p.period, Duration::from_millis(5));
    }

    #[test]
    fn a_deadline_is_the_next_tick_but_never_less_than_a_period_after_the_snapshot() {
        let p = pacing(Sync::Realtime, Some(100.0));
        assert_eq!(
            p.deadline(0, p.clock),
            Some(p.clock + Duration::from_millis(10))
        );
        // Asked 1 ms late: a full period from the snapshot.
        let a_little_late = p.clock + Duration::from_millis(1);
        assert_eq!(
            p.deadline(0, a_little_late),
            Some(p.clock + Duration::from_millis(11))
        );
        // The world itself issued tick 5 late (at 58 ms instead of 50): the agents still get
        // a full period.
        let late = p.clock + Duration::from_millis(58);
        assert_eq!(p.deadline(5, late), Some(late + Duration::from_millis(10)));
        // Paced runs wait for every input: no deadline.
        assert_eq!(pacing(Sync::Paced, Some(100.0)).deadline(5, late), None);
    }

    #[test]
    fn an_overrun_is_a_tick_issued_more_than_a_period_late() {
        let p = pacing(Sync::Realtime, Some(100.0));
        assert!(!p.overrun(5, p.clock + Duration::from_millis(59)));
        assert!(p.overrun(5, p.clock + Duration::from_millis(61)));
    }

    #[test]
    fn a_rate_that_is_not_a_positive_number_is_refused() {
        let parse = |rate: &str| {
            <WorldArgs as clap::Args>::augment_args(clap::Command::new("world"))
                .try_get_matches_from(["world", "--run-id", "x", "--sync", "paced", rate])
        };
        for bad in [
            "--rate=-1",
            "--rate=0",
            "--rate=inf",
            "--rate=NaN",
            "--rate=fast",
            "--rate=1e-300",
        ] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(e.contains("a rate must be a finite number"), "{bad}: {e}");
        }
        let m = parse("--rate=250").unwrap();
        let mut args = <WorldArgs as clap::FromArgMatches>::from_arg_matches(&m).unwrap();
        assert_eq!(Pacing::new(&args, 0.005).unwrap().rate, Some(250.0));
        args.rate = Some(0.0);
        let e = Pacing::new(&args, 0.005).unwrap_err();
        assert_eq!(e.to_string(), "invalid --rate 0: must be a positive number");
    }
}
