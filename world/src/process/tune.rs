//! Live tuning in a paced or real-time run: the newest request on `<run>/world/tune` takes
//! effect at the next tick the world issues, which its snapshot announces to every agent.

use super::{Ctx, ProcessError, Sync, port};
use crate::WorldError;
use iceoryx2::prelude::*;
use protocol::Tuning;
use protocol::shm::{self, RunId, TuneService, TuneSubscriber};

/// The world's end of `<run>/world/tune`.
pub(super) struct TuneIn {
    _service: TuneService,
    subscriber: TuneSubscriber,
}

impl TuneIn {
    /// The service and the world's subscriber, in a paced or real-time run (a lock-step run
    /// has no operator's clock to change anything by).
    pub(super) fn open(
        node: &Node<ipc::Service>,
        run: &RunId,
        sync: Sync,
    ) -> Result<Option<Self>, ProcessError> {
        if sync == Sync::Lockstep {
            return Ok(None);
        }
        let service = shm::tune_service(node, run, true)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(port("tune subscriber"))?;
        Ok(Some(Self {
            _service: service,
            subscriber,
        }))
    }

    /// The newest tuning asked for since the last call.
    fn newest(&self) -> Result<Option<Tuning>, ProcessError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(port("receiving a tune request"))?
        {
            newest = Some(sample.payload().tuning);
        }
        Ok(newest)
    }
}

impl Ctx<'_> {
    /// Puts the newest tuning asked for in effect at the current tick; one that the scenario's
    /// checks refuse is logged and left out.
    pub(super) fn retune(&mut self) -> Result<(), ProcessError> {
        let Some(tuning) = self
            .tune
            .as_ref()
            .map(TuneIn::newest)
            .transpose()?
            .flatten()
        else {
            return Ok(());
        };
        let tick = self.world.tick();
        match self.world.retune(tuning) {
            Ok(true) => tracing::info!(run = %self.run, tick, "live tuning changed"),
            Ok(false) => {}
            Err(WorldError::Scenario(e)) => {
                tracing::warn!(run = %self.run, tick, "refused a live tuning: {e}")
            }
            Err(e) => return Err(e.into()),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{TestRun, args};
    use super::*;
    use protocol::Scenario;
    use protocol::shm::TuneRequest;

    #[test]
    fn the_newest_request_takes_effect_at_the_tick_issued_next_and_a_bad_one_is_left_out() {
        let run = TestRun::new("tune");
        let args = args(&run.0, &["--sync", "paced", "--rate", "1000"]);
        let mut ctx = Ctx::open(&args, &run.0).unwrap();
        let node = run.0.quiet_node("test-tuner", false).unwrap();
        let service = shm::tune_service(&node, &run.0, false).unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        let mut t = ctx.world.tuning();
        for (seq, kappa_d) in [(1, 1.5), (2, 2.5)] {
            t.kappa_d = kappa_d;
            publisher.send_copy(TuneRequest { seq, tuning: t }).unwrap();
        }
        ctx.retune().unwrap();
        assert_eq!(ctx.world.tuning().kappa_d, 2.5, "the newest request");
        assert_eq!(ctx.world.retunes(), 1);
        t.alpha_0 = 1e6;
        publisher
            .send_copy(TuneRequest { seq: 3, tuning: t })
            .unwrap();
        ctx.retune().unwrap();
        assert_eq!(ctx.world.tuning().alpha_0, Scenario::default().alpha_0);
        assert_eq!(ctx.world.retunes(), 1, "refused");
    }
}
