//! The world's view frames (`--view-rate`): at most that many per wall-clock second on
//! `<run>/world/view`, and always the last. Publishing never waits for a reader.

use super::{Ctx, ProcessError, port};
use crate::LatencyHistogram;
use crate::view::ViewFrame;
use iceoryx2::prelude::*;
use protocol::ControlInput;
use protocol::shm::{self, RunId, ViewHeader, ViewPublisher, ViewService};
use std::time::{Duration, Instant};

/// The view publisher and its pace.
pub(super) struct ViewOut {
    service: ViewService,
    publisher: ViewPublisher,
    period: Duration,
    last: Option<Instant>,
    frame: ViewFrame,
}

impl ViewOut {
    /// The view's service and publisher when `rate` (frames per second) is given.
    pub(super) fn open(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
        rate: Option<f64>,
    ) -> Result<Option<Self>, ProcessError> {
        let Some(rate) = rate else {
            return Ok(None);
        };
        if !(rate.is_finite() && rate > 0.0) {
            return Err(ProcessError::Positive {
                field: "view-rate",
                value: rate,
            });
        }
        let service = shm::view_service(node, run, true)?;
        let publisher = shm::view_publisher(&service, robots)?;
        Ok(Some(Self {
            service,
            publisher,
            period: Duration::from_secs_f64(1.0 / rate),
            last: None,
            frame: ViewFrame::default(),
        }))
    }

    /// `<run>/world/view`, whose readers the world waits for at the end as for its agents.
    pub(super) fn service(&self) -> &ViewService {
        &self.service
    }

    /// Whether a frame is due now.
    fn due(&self, now: Instant) -> bool {
        self.last
            .is_none_or(|l| now.duration_since(l) >= self.period)
    }

    /// Publishes the frame of tick k when one is due.
    fn offer(
        &mut self,
        world: &crate::World,
        inputs: &[ControlInput],
        latency: &LatencyHistogram,
        flags: u32,
    ) -> Result<(), ProcessError> {
        let now = Instant::now();
        if flags == 0 && !self.due(now) {
            return Ok(());
        }
        self.last = Some(now);
        self.frame.fill(world, inputs);
        let h = &mut self.frame.header;
        h.flags = flags;
        if let Some(l) = latency.summary() {
            h.latency_p50_us = l.p50_us;
            h.latency_p99_us = l.p99_us;
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(self.frame.robots.len())
            .map_err(port("loaning a view frame"))?;
        *sample.user_header_mut() = self.frame.header;
        let robots = &self.frame.robots;
        sample
            .write_from_fn(|i| robots[i])
            .send()
            .map_err(port("sending a view frame"))?;
        Ok(())
    }
}

impl Ctx<'_> {
    /// The view frame of the current tick with the inputs it takes, when one is due.
    pub(super) fn offer_view(&mut self) -> Result<(), ProcessError> {
        match &mut self.view {
            Some(v) => v.offer(&self.world, &self.ticks.received, &self.latency, 0),
            None => Ok(()),
        }
    }

    /// The run's last view frame.
    pub(super) fn last_view(&mut self) -> Result<(), ProcessError> {
        match &mut self.view {
            Some(v) => v.offer(&self.world, &[], &self.latency, ViewHeader::DONE),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixture::TestRun;
    use super::*;

    #[test]
    fn a_view_rate_must_be_positive() {
        let run = TestRun::new("view-rate");
        let node = run.0.quiet_node("test-view", false).unwrap();
        for bad in [0.0, -1.0, f64::NAN] {
            let e = ViewOut::open(&node, &run.0, 2, Some(bad))
                .err()
                .expect("refused");
            assert!(e.to_string().contains("must be a positive number"), "{e}");
        }
        assert!(ViewOut::open(&node, &run.0, 2, None).unwrap().is_none());
    }
}
