//! Shut down: the outcome, written even when a signal stopped the run; then, once every agent
//! has let go of the run's services, the run's shared memory is the world's to remove.

use super::{Ctx, ProcessError, WorldExit};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use protocol::shm::{self, Services};
use std::time::{Duration, Instant};

/// How long the world waits for its agents to let go after the last tick.
const LET_GO: Duration = Duration::from_secs(5);

/// How many nodes have a service open (at least this one).
fn nodes<P: PortFactory<Service = ipc::Service>>(service: &P) -> usize {
    shm::nodes_on(service).max(1)
}

impl Ctx<'_> {
    /// Writes the outcome; true in the result when every agent had let go at the end.
    pub(super) fn shut_down(mut self, stopped: bool) -> Result<(WorldExit, bool), ProcessError> {
        self.last_view()?;
        let f = self.world.faults_mut();
        f.input_latency = self.latency.summary();
        if self.remote {
            f.input_latency_by_host = self
                .by_host
                .iter()
                .filter_map(|(&h, l)| Some((h, l.summary()?)))
                .collect();
        }
        f.wakeups = self
            .agent_wakeups
            .iter()
            .fold(self.wakeups, |sum, &a| sum.plus(a));
        let outcome = self.world.finish()?;
        if let Some(dir) = &self.args.out {
            outcome.write(&dir.join("outcome.bin"))?;
        }
        if stopped {
            tracing::warn!(run = %self.run, ticks = outcome.summary.ticks, "stopped by a signal; incomplete outcome written");
            return Ok((WorldExit::Stopped, false));
        }
        tracing::info!(run = %self.run, ticks = outcome.summary.ticks, "run finished");
        // Agents exit on the last snapshot; the world lets go last, so that it removes the services.
        let deadline = Instant::now() + LET_GO;
        let view = self.view.as_ref().map(|v| v.service());
        while others(&self.services, view) > 0 && Instant::now() < deadline {
            if self.node.wait(Duration::from_millis(10)).is_err() {
                break;
            }
            self.run.sweep_nodes();
        }
        let released = others(&self.services, view) == 0;
        Ok((WorldExit::Finished(Box::new(outcome)), released))
    }
}

/// Nodes other than this one on the run's services (and on its view, a viewer's).
fn others(s: &Services, view: Option<&shm::ViewService>) -> usize {
    [nodes(&s.state), nodes(&s.alpha)]
        .into_iter()
        .chain(s.near.iter().map(nodes))
        .chain(s.state_event.iter().map(nodes))
        .chain(view.map(nodes))
        .chain(s.inputs().map(|(_, g)| nodes(g)))
        .map(|k| k - 1)
        .sum::<usize>()
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{TestRun, args};
    use super::*;

    #[test]
    fn a_stopped_run_writes_its_incomplete_outcome_and_keeps_its_memory() {
        let run = TestRun::new("shutdown");
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().to_str().unwrap().to_string();
        let a = args(&run.0, &["--out", &out]);
        let ctx = Ctx::open(&a, &run.0).unwrap();
        let (exit, released) = ctx.shut_down(true).unwrap();
        assert!(matches!(exit, WorldExit::Stopped));
        assert!(
            !released,
            "a stopped world leaves the memory to `launch clean`"
        );
        assert!(dir.path().join("outcome.bin").exists());
    }
}
