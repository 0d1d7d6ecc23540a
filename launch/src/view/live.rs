//! The live view of a run whose world is a process: a thread per mode reads the world's view
//! frames (`<run>-<mode>/world/view`) and logs them to the mode's channels. Reading only: the
//! service drops what a slow reader has not taken, so the view never holds the run back. With
//! live tuning, the same thread asks the mode's world for the tuning wanted
//! (`<run>-<mode>/world/tune`) and reports when the world has put it in effect.

use super::server::{PacedView, ViewServer};
use super::tuning::LiveTuning;
use protocol::shm::{self, RunEntry, RunId, TunePublisher, TuneRequest, ViewHeader};
use protocol::{Mode, Scenario};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use world::view::ViewFrame;

/// The reader threads of a live view; stopped and joined when dropped.
pub struct Followers {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Followers {
    /// Follows every mode of run `base` (`<base>-<mode>`) until each sends its last frame.
    pub fn start(view: &ViewServer, scenario: &Scenario, base: &RunId, modes: &[Mode]) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let poll = Duration::from_secs_f64(0.5 / view.rate());
        let threads = modes
            .iter()
            .map(|&mode| {
                let follower = Follower {
                    id: format!("{base}-{mode}"),
                    mode,
                    paced: view.mode(scenario, mode),
                    tuning: view.tuning().cloned(),
                    poll,
                };
                let stop = stop.clone();
                std::thread::spawn(move || follower.follow(&stop))
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for Followers {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// One mode's reader.
struct Follower {
    id: String,
    mode: Mode,
    paced: PacedView,
    tuning: Option<Arc<LiveTuning>>,
    poll: Duration,
}

impl Follower {
    /// Waits for the world's view service, then logs the newest frame every poll (and asks
    /// for the tuning wanted when it changed) until the last frame.
    fn follow(mut self, stop: &AtomicBool) {
        let Ok(run) = RunId::new(&self.id) else {
            return;
        };
        // No node in the run's namespace before its world has registered the run: `launch
        // run` refuses a namespace that a live process already uses.
        while !RunEntry::live().iter().any(|e| e.run_id == self.id) {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            std::thread::sleep(self.poll);
        }
        let Ok(node) = run.quiet_node("viewer", false) else {
            return;
        };
        let service = loop {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            match shm::view_service(&node, &run, false) {
                Ok(s) => break s,
                Err(_) => std::thread::sleep(self.poll),
            }
        };
        let Ok(subscriber) = service.subscriber_builder().create() else {
            tracing::warn!(
                run = self.id,
                "the live view could not subscribe to world/view"
            );
            return;
        };
        let mut tuner = self.tuning.clone().map(|live| Tuner::new(live, self.mode));
        let mut frame = ViewFrame::default();
        while !stop.load(Ordering::Relaxed) {
            if let Some(t) = &mut tuner {
                t.ask(&node, &run);
            }
            let mut newest = false;
            while let Ok(Some(sample)) = subscriber.receive() {
                frame.header = *sample.user_header();
                frame.robots.clear();
                frame.robots.extend_from_slice(sample.payload());
                newest = true;
            }
            if newest {
                if let Some(t) = &mut tuner {
                    t.seen(&frame.header);
                }
                self.paced.log(&frame);
                if frame.header.flags & ViewHeader::DONE != 0 {
                    return;
                }
            }
            std::thread::sleep(self.poll);
        }
    }
}

/// A mode's side of the live tuning: what it asked its world for, and what it saw in effect.
struct Tuner {
    live: Arc<LiveTuning>,
    mode: Mode,
    publisher: Option<(shm::TuneService, TunePublisher)>,
    asked: u64,
    /// The tuning of the last frame seen.
    in_effect: Option<protocol::Tuning>,
}

impl Tuner {
    fn new(live: Arc<LiveTuning>, mode: Mode) -> Self {
        Self {
            live,
            mode,
            publisher: None,
            asked: 0,
            in_effect: None,
        }
    }

    /// Asks the world for the tuning wanted, once per change.
    fn ask(
        &mut self,
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        run: &RunId,
    ) {
        let wanted = self.live.wanted();
        if wanted.seq <= self.asked {
            return;
        }
        if self.publisher.is_none() {
            let Ok(service) = shm::tune_service(node, run, false) else {
                return;
            };
            let Ok(publisher) = service.publisher_builder().create() else {
                return;
            };
            self.publisher = Some((service, publisher));
        }
        let Some((_, publisher)) = &self.publisher else {
            return;
        };
        let request = TuneRequest {
            seq: wanted.seq,
            tuning: wanted.tuning,
        };
        match publisher.send_copy(request) {
            Ok(_) => self.asked = wanted.seq,
            Err(e) => tracing::warn!(mode = %self.mode, "asking for a live tuning: {e:?}"),
        }
    }

    /// A frame's tuning: a new one in effect is reported.
    fn seen(&mut self, h: &ViewHeader) {
        if let Some(before) = self.in_effect
            && before != h.tuning
        {
            self.live
                .in_effect(self.mode, h.tuned_at, &before, &h.tuning);
        }
        self.in_effect = Some(h.tuning);
    }
}
