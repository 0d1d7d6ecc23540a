//! The live view of a run whose world is a process: a thread per mode reads the world's view
//! frames (`<run>-<mode>/world/view`) and logs them to the mode's channels. Reading only: the
//! service drops what a slow reader has not taken, so the view never holds the run back.

use super::server::{PacedView, ViewServer};
use protocol::shm::{self, RunEntry, RunId, ViewHeader};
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
                let paced = view.mode(scenario, mode);
                let id = format!("{base}-{mode}");
                let stop = stop.clone();
                std::thread::spawn(move || follow(&id, paced, &stop, poll))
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

/// One mode: waits for the world's view service, then logs the newest frame every poll.
fn follow(id: &str, mut paced: PacedView, stop: &AtomicBool, poll: Duration) {
    let Ok(run) = RunId::new(id) else {
        return;
    };
    // No node in the run's namespace before its world has registered the run: `launch run`
    // refuses a namespace that a live process already uses.
    while !RunEntry::live().iter().any(|e| e.run_id == id) {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep(poll);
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
            Err(_) => std::thread::sleep(poll),
        }
    };
    let Ok(subscriber) = service.subscriber_builder().create() else {
        tracing::warn!(run = id, "the live view could not subscribe to world/view");
        return;
    };
    let mut frame = ViewFrame::default();
    while !stop.load(Ordering::Relaxed) {
        let mut newest = false;
        while let Ok(Some(sample)) = subscriber.receive() {
            frame.header = *sample.user_header();
            frame.robots.clear();
            frame.robots.extend_from_slice(sample.payload());
            newest = true;
        }
        if newest {
            paced.log(&frame);
            if frame.header.flags & ViewHeader::DONE != 0 {
                return;
            }
        }
        std::thread::sleep(poll);
    }
}
