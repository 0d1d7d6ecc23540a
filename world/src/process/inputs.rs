//! The world's subscribers to every input group.

use super::{ProcessError, port};
use iceoryx2::prelude::*;
use protocol::shm::{Services, Uplink};

/// One subscriber per input group: a subscriber looks through all its publishers on every
/// receive, so groups keep a look O(N · INPUT_GROUP) rather than O(N²).
pub(super) struct Inputs {
    subs: Vec<(
        usize,
        iceoryx2::port::subscriber::Subscriber<ipc::Service, Uplink, ()>,
    )>,
}

impl Inputs {
    pub(super) fn new(services: &Services) -> Result<Self, ProcessError> {
        let subs = services
            .inputs()
            .map(|(g, s)| {
                s.subscriber_builder()
                    .create()
                    .map(|sub| (g, sub))
                    .map_err(port("input subscriber"))
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { subs })
    }

    /// Every uplink visible now, with the group it came on, into `out` (cleared first).
    pub(super) fn receive(&self, out: &mut Vec<(usize, Uplink)>) -> Result<(), ProcessError> {
        out.clear();
        for (g, sub) in &self.subs {
            while let Some(u) = sub.receive().map_err(port("receiving input"))? {
                out.push((*g, *u.payload()));
            }
        }
        Ok(())
    }
}
