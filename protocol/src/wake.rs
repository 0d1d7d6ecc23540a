//! The run's wake-up layer: how every process of a run waits for the next message, with no
//! wake-up that can be lost.
//!
//! A run has one bell, a page in /dev/shm (`swp_<tag>_bell`) with a few shared futex words:
//! - **tick**: the world bumps it once it has published a tick and wakes every waiter with one
//!   system call ([`Bell::ring`]); agents, bridges and inspectors wait on it ([`Bell::wait_tick`]).
//! - **arrivals**: every uplink published to the world bumps it ([`Bell::arrived`]); the one
//!   collector (the world, or a host's bridge) sleeps until the count it needs is reached
//!   ([`Bell::wait_arrivals`]), and only the arrival that reaches it makes a system call.
//! - **start**: whether a paused run was asked to start, as a state read on every nap.
//!
//! Sample arrival stays the condition: a wake-up is only a hint. Every wait is bounded, and the
//! caller looks for its data after every wait, timed out or not. A waiter reads the word
//! ([`Bell::tick`], [`Bell::arrivals`]) *before* it looks for data, and the wait returns at once
//! when the word has moved since: a message published after the look always moved the word
//! after it, so it cannot be slept through.

#[allow(unsafe_code)]
mod segment;

use crate::shm::RunId;
use iceoryx2::prelude::ZeroCopySend;
use rustix::io::Errno;
use rustix::thread::futex;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::Ordering::SeqCst;
use std::time::{Duration, Instant};

/// The first word of an opened bell file.
const MAGIC: u32 = 0x5357_4231; // "SWB1"

/// Wake-ups that leave the word as it was, after which a wait gives up (each restarts its
/// timeout, to read no clock on the way of a tick).
const SPURIOUS: usize = 4;

/// Values of the start word.
const START_ASKED: u32 = 1;
const START_TAKEN: u32 = 2;

#[derive(Debug, thiserror::Error)]
pub enum WakeError {
    #[error("opening the run's bell {path}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the run's bell {path} is not one (first word {found:#x})")]
    NotABell { path: PathBuf, found: u32 },
}

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// The word moved (or was rung): there should be news.
    Hinted,
    /// The timeout ran out.
    TimedOut,
    /// The timeout ran out although the word had already moved: a wake-up that did not come.
    Missed,
    /// A signal interrupted the wait (the caller looks whether it asks to stop).
    Interrupted,
}

/// A value of one of the bell's words, read before looking for data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp(u32);

impl Stamp {
    /// How often the word moved from `earlier` to this value (modulo 2³²).
    pub fn since(self, earlier: Stamp) -> u32 {
        self.0.wrapping_sub(earlier.0)
    }
}

/// A run's bell, mapped into this process.
#[derive(Debug)]
pub struct Bell {
    map: segment::Mapping,
    path: PathBuf,
}

impl Bell {
    /// Where the bell of `run` lives: among the run's files, so that whatever removes those
    /// (`launch clean`, the world at the end) removes it too.
    pub fn path(run: &RunId) -> PathBuf {
        PathBuf::from("/dev/shm").join(format!("{}bell", run.prefix()))
    }

    /// Opens the run's bell, creating it if this process comes first (the world, agents and
    /// bridges: whoever starts first). A new bell is all zero, which is the state of a new run.
    pub fn open_or_create(run: &RunId) -> Result<Self, WakeError> {
        Self::open_with(run, true)
    }

    /// Opens the bell of a live run; never creates one (inspectors).
    pub fn open(run: &RunId) -> Result<Self, WakeError> {
        Self::open_with(run, false)
    }

    fn open_with(run: &RunId, create: bool) -> Result<Self, WakeError> {
        use std::os::unix::fs::OpenOptionsExt;
        let path = Self::path(run);
        let err = |source| WakeError::Open {
            path: path.clone(),
            source,
        };
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(create)
            .truncate(false)
            .mode(0o600)
            .open(&path)
            .map_err(err)?;
        // Every opener sets the same length: growing a new file is idempotent, and no one
        // ever shrinks it.
        if file.metadata().map_err(err)?.len() < segment::SIZE as u64 {
            file.set_len(segment::SIZE as u64).map_err(err)?;
        }
        let map = segment::Mapping::new(file).map_err(err)?;
        let magic = &map.words().magic.0;
        match magic.compare_exchange(0, MAGIC, SeqCst, SeqCst) {
            Ok(_) => {}
            Err(MAGIC) => {}
            Err(found) => return Err(WakeError::NotABell { path, found }),
        }
        Ok(Self { map, path })
    }

    /// The file this bell lives in.
    pub fn file(&self) -> &std::path::Path {
        &self.path
    }

    fn words(&self) -> &segment::Words {
        self.map.words()
    }

    /// The tick word now: read it before looking for a snapshot.
    pub fn tick(&self) -> Stamp {
        Stamp(self.words().tick.0.load(SeqCst))
    }

    /// After publishing a tick: moves the tick word and wakes every process waiting on it, with
    /// one system call whatever their number.
    pub fn ring(&self) {
        let w = &self.words().tick.0;
        w.fetch_add(1, SeqCst);
        let _ = futex::wake(w, futex::Flags::empty(), i32::MAX as u32);
    }

    /// Sleeps until the tick word differs from `seen`, at most `timeout` (a little more after
    /// a spurious wake-up, which FUTEX_WAIT may return: the word decides, not the return).
    pub fn wait_tick(&self, seen: Stamp, timeout: Duration) -> Woke {
        let w = &self.words().tick.0;
        for _ in 0..SPURIOUS {
            if w.load(SeqCst) != seen.0 {
                return Woke::Hinted;
            }
            match sleep_on(w, seen.0, timeout) {
                Woke::Hinted => continue,
                Woke::TimedOut if w.load(SeqCst) != seen.0 => return Woke::Missed,
                other => return other,
            }
        }
        if w.load(SeqCst) != seen.0 {
            Woke::Hinted
        } else {
            Woke::TimedOut
        }
    }

    /// The arrival count now: read it before looking for uplinks, and count from what that
    /// look found: a stamp read after the look would make the collector wait for one arrival
    /// too many.
    pub fn arrivals(&self) -> Stamp {
        Stamp(self.words().arrivals.0.load(SeqCst))
    }

    /// After publishing `count` uplinks to the world: moves the arrival count and, when it
    /// reaches what the sleeping collector waits for, wakes it.
    pub fn arrived(&self, count: u32) {
        let w = self.words();
        let now = w.arrivals.0.fetch_add(count, SeqCst).wrapping_add(count);
        if w.collecting.0.load(SeqCst) != 0
            && reached(now, w.wake_at.0.load(SeqCst))
            && w.collecting.0.swap(0, SeqCst) != 0
        {
            let _ = futex::wake(&w.arrivals.0, futex::Flags::empty(), i32::MAX as u32);
        }
    }

    /// Wakes the collector without an uplink: something other than an input needs its look
    /// (a start asked for).
    pub fn nudge(&self) {
        let w = self.words();
        if w.collecting.0.swap(0, SeqCst) != 0 {
            let _ = futex::wake(&w.arrivals.0, futex::Flags::empty(), i32::MAX as u32);
        }
    }

    /// The collector (one per bell): sleeps until `more` arrivals after `seen` have been
    /// counted (at least one), at most `timeout`. Only the arrival that completes the count
    /// wakes it, or a nudge; it may also return Hinted a little early (the count moved just as
    /// it went to sleep), and the caller looks either way.
    pub fn wait_arrivals(&self, seen: Stamp, more: u32, timeout: Duration) -> Woke {
        let w = self.words();
        let target = seen.0.wrapping_add(more.max(1));
        w.wake_at.0.store(target, SeqCst);
        w.collecting.0.store(1, SeqCst);
        // Arrivals counted before `collecting` was set may have seen it clear: look.
        let now = w.arrivals.0.load(SeqCst);
        let r = if reached(now, target) {
            Woke::Hinted
        } else {
            match sleep_on(&w.arrivals.0, now, timeout) {
                Woke::TimedOut if reached(w.arrivals.0.load(SeqCst), target) => Woke::Missed,
                other => other,
            }
        };
        w.collecting.0.store(0, SeqCst);
        r
    }

    /// `launch resume`: asks a paused run to start.
    pub fn ask_start(&self) {
        let _ = self
            .words()
            .start
            .0
            .compare_exchange(0, START_ASKED, SeqCst, SeqCst);
        self.nudge();
    }

    /// Whether a start has been asked for (or taken).
    pub fn start_asked(&self) -> bool {
        self.words().start.0.load(SeqCst) != 0
    }

    /// The world: the run has started (a start asked for is taken, and later ones see it).
    pub fn take_start(&self) {
        let w = &self.words().start.0;
        w.store(START_TAKEN, SeqCst);
        let _ = futex::wake(w, futex::Flags::empty(), i32::MAX as u32);
    }

    /// Whether the world has started the run.
    pub fn started(&self) -> bool {
        self.words().start.0.load(SeqCst) == START_TAKEN
    }

    /// Sleeps until the world has started the run, at most `timeout`: whether it has.
    pub fn wait_started(&self, timeout: Duration) -> bool {
        let w = &self.words().start.0;
        let until = Instant::now() + timeout;
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            let now = w.load(SeqCst);
            if now == START_TAKEN {
                return true;
            }
            sleep_on(w, now, left);
        }
        self.started()
    }
}

/// Whether count `now` has reached `target` (modulo 2³²: a run bumps the count for days).
fn reached(now: u32, target: u32) -> bool {
    (now.wrapping_sub(target) as i32) >= 0
}

/// One futex wait on `word` while it holds `value`, at most `timeout` (no clock is read: a
/// waiter woken on a cold core pays for every page it touches).
fn sleep_on(word: &std::sync::atomic::AtomicU32, value: u32, timeout: Duration) -> Woke {
    if timeout.is_zero() {
        return Woke::TimedOut;
    }
    let timeout = futex::Timespec {
        tv_sec: timeout.as_secs() as i64,
        tv_nsec: timeout.subsec_nanos() as i64,
    };
    match futex::wait(word, futex::Flags::empty(), value, Some(&timeout)) {
        Ok(()) | Err(Errno::AGAIN) => Woke::Hinted,
        Err(Errno::TIMEDOUT) => Woke::TimedOut,
        Err(Errno::INTR) => Woke::Interrupted,
        // Not expected from FUTEX_WAIT on a mapped word; treated as a wake so that the caller
        // looks, and the bound on the wait still holds.
        Err(_) => Woke::Hinted,
    }
}

/// What one process's waits for a wake-up came to: the summary's `faults.wakeups`, and what
/// each agent reports in its uplinks (cumulative).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend)]
#[type_name("swarm::WakeCounts")]
pub struct WakeCounts {
    /// Waits for a wake-up (not deliberate sleeps).
    pub waits: u64,
    /// Waits that ended by a wake-up.
    pub hinted: u64,
    /// Waits that ran out their timeout although the word they waited on had already moved
    /// ([`Woke::Missed`]): a lost wake-up. 0 in a healthy run.
    pub found_by_timeout: u64,
}

impl WakeCounts {
    /// Counts a wait, by how it ended. Only the word decides: data that a look finds after a
    /// timeout may have come after it (published, its ring not yet made), which is no lost
    /// wake-up.
    pub fn record(&mut self, woke: Woke) {
        self.waits += 1;
        match woke {
            Woke::Hinted => self.hinted += 1,
            Woke::Missed => self.found_by_timeout += 1,
            Woke::TimedOut | Woke::Interrupted => {}
        }
    }

    /// The counts of two sets of waits together.
    pub fn plus(self, other: Self) -> Self {
        Self {
            waits: self.waits + other.waits,
            hinted: self.hinted + other.hinted,
            found_by_timeout: self.found_by_timeout + other.found_by_timeout,
        }
    }
}

#[cfg(test)]
mod tests;
