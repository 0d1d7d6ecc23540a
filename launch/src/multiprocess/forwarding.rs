//! The processes a launcher started, and the SIGINT/SIGTERM it forwards to them: the first is
//! forwarded as SIGTERM, a second as SIGKILL. A process started after a signal (a mode still
//! starting its processes when it came) is sent the same at once, so that none outlives an
//! interrupted launcher.

use nix::sys::signal::Signal;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};

pub(super) struct Forwarding {
    children: Mutex<Vec<u32>>,
    /// SIGINT and SIGTERM received so far.
    received: AtomicUsize,
}

impl Forwarding {
    pub(super) const fn new() -> Self {
        Self {
            children: Mutex::new(Vec::new()),
            received: AtomicUsize::new(0),
        }
    }

    /// Whether a SIGINT or SIGTERM came.
    pub(super) fn interrupted(&self) -> bool {
        self.received.load(SeqCst) > 0
    }

    /// What the children are sent now: nothing before a signal, SIGTERM after the first,
    /// SIGKILL after a second.
    fn signal(&self) -> Option<Signal> {
        match self.received.load(SeqCst) {
            0 => None,
            1 => Some(Signal::SIGTERM),
            _ => Some(Signal::SIGKILL),
        }
    }

    /// A SIGINT or SIGTERM came: every child is sent [`Self::signal`]. It is read under the
    /// lock, as [`Self::register`] reads it, so that a child registered meanwhile is sent it
    /// by one or the other.
    pub(super) fn receive(&self) {
        self.received.fetch_add(1, SeqCst);
        if let Ok(children) = self.children.lock()
            && let Some(sig) = self.signal()
        {
            for &pid in children.iter() {
                send(pid, sig);
            }
        }
    }

    /// A process this launcher started; one started after a signal is sent it at once.
    pub(super) fn register(&self, pid: u32) {
        if let Ok(mut children) = self.children.lock() {
            children.push(pid);
            if let Some(sig) = self.signal() {
                send(pid, sig);
            }
        }
    }

    pub(super) fn unregister(&self, pids: &[u32]) {
        if let Ok(mut children) = self.children.lock() {
            children.retain(|p| !pids.contains(p));
        }
    }
}

fn send(pid: u32, sig: Signal) {
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig);
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Child, Command};
    use std::time::{Duration, Instant};

    fn sleeper() -> Child {
        Command::new("sleep").arg("30").spawn().unwrap()
    }

    /// The signal that ended the child within 5 s, if it ended.
    fn ended_by(child: &mut Child) -> Option<i32> {
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Some(s) = child.try_wait().unwrap() {
                return s.signal();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
        None
    }

    #[test]
    fn a_process_started_after_a_signal_is_sent_what_the_others_were() {
        let f = Forwarding::new();
        let mut before = sleeper();
        f.register(before.id());
        assert!(!f.interrupted());
        f.receive();
        let mut after = sleeper();
        f.register(after.id());
        assert!(f.interrupted());
        assert_eq!(ended_by(&mut before), Some(Signal::SIGTERM as i32));
        assert_eq!(ended_by(&mut after), Some(Signal::SIGTERM as i32));
        f.unregister(&[before.id(), after.id()]);
        // After a second signal, a late process is killed.
        f.receive();
        let mut late = sleeper();
        f.register(late.id());
        assert_eq!(ended_by(&mut late), Some(Signal::SIGKILL as i32));
    }
}
