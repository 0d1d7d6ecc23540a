use super::*;
use std::sync::Arc;

/// A bell of a run of its own, removed at the end.
struct TestBell {
    run: crate::shm::OwnedRun,
}

impl TestBell {
    fn new() -> Self {
        Self {
            run: crate::shm::OwnedRun::new(RunId::generate()),
        }
    }
    fn open(&self) -> Bell {
        Bell::open_or_create(&self.run).unwrap()
    }
}

const LONG: Duration = Duration::from_secs(10);

#[test]
fn a_ring_between_the_stamp_and_the_wait_is_not_slept_through() {
    let t = TestBell::new();
    let (world, agent) = (t.open(), t.open());
    let seen = agent.tick();
    world.ring();
    // The agent looked for data after `seen` and found none; the ring came before its wait.
    assert_eq!(agent.wait_tick(seen, LONG), Woke::Hinted);
    assert_ne!(agent.tick(), seen);
}

/// A word moved without its wake-up (a ring that forgot FUTEX_WAKE) is told from a plain
/// timeout: the wait says it missed a wake-up.
#[test]
fn a_move_without_a_wake_is_a_missed_wake_up() {
    let t = TestBell::new();
    let (waker, waiter) = (t.open(), t.open());
    let seen = waiter.tick();
    let h = std::thread::spawn(move || waiter.wait_tick(seen, Duration::from_millis(300)));
    std::thread::sleep(Duration::from_millis(50));
    waker.words().tick.0.fetch_add(1, SeqCst);
    assert_eq!(h.join().unwrap(), Woke::Missed);
    let collector = t.open();
    let seen = collector.arrivals();
    let h =
        std::thread::spawn(move || collector.wait_arrivals(seen, 1, Duration::from_millis(300)));
    std::thread::sleep(Duration::from_millis(50));
    waker.words().arrivals.0.fetch_add(1, SeqCst);
    assert_eq!(h.join().unwrap(), Woke::Missed);
}

#[test]
fn a_wait_with_no_ring_times_out() {
    let t = TestBell::new();
    let b = t.open();
    let seen = b.tick();
    assert_eq!(b.wait_tick(seen, Duration::from_millis(20)), Woke::TimedOut);
    let seen = b.arrivals();
    assert_eq!(
        b.wait_arrivals(seen, 1, Duration::from_millis(20)),
        Woke::TimedOut
    );
}

#[test]
fn one_ring_wakes_every_waiter() {
    let t = TestBell::new();
    let world = t.open();
    let waiters: Vec<Bell> = (0..8).map(|_| t.open()).collect();
    let stamps: Vec<Stamp> = waiters.iter().map(Bell::tick).collect();
    std::thread::scope(|s| {
        let handles: Vec<_> = waiters
            .iter()
            .zip(&stamps)
            .map(|(b, &seen)| s.spawn(move || b.wait_tick(seen, LONG)))
            .collect();
        std::thread::sleep(Duration::from_millis(50));
        world.ring();
        for h in handles {
            assert_eq!(h.join().unwrap(), Woke::Hinted);
        }
    });
}

/// The race of iceoryx2 0.10's events, against this bell: K notifiers, one collector, every
/// round's K arrivals awaited with a long timeout. A lost wake-up would end a round by the
/// timeout although all K had arrived.
#[test]
fn many_notifiers_one_collector_lose_no_round() {
    const K: usize = 8;
    const ROUNDS: u32 = 20_000;
    let t = TestBell::new();
    let collector = Arc::new(t.open());
    let notifiers: Vec<Arc<Bell>> = (0..K).map(|_| Arc::new(t.open())).collect();
    // Each notifier's first stamp is taken before the first ring.
    let stamps: Vec<Stamp> = notifiers.iter().map(|n| n.tick()).collect();
    std::thread::scope(|s| {
        for (n, &first) in notifiers.iter().zip(&stamps) {
            let n = n.clone();
            s.spawn(move || {
                let mut seen = first;
                for _ in 0..ROUNDS {
                    if n.wait_tick(seen, LONG) != Woke::Hinted {
                        return; // the collector gave up
                    }
                    seen = n.tick();
                    n.arrived(1);
                }
            });
        }
        let mut timeouts = 0;
        'rounds: for _ in 0..ROUNDS {
            let base = collector.arrivals();
            collector.ring();
            loop {
                // The stamp is read before counting what is there, as every collector does.
                let seen = collector.arrivals();
                let have = seen.since(base) as usize;
                if have >= K {
                    break;
                }
                if collector.wait_arrivals(seen, (K - have) as u32, Duration::from_secs(2))
                    == Woke::TimedOut
                {
                    timeouts += 1;
                    if timeouts > 3 {
                        break 'rounds;
                    }
                }
            }
        }
        assert_eq!(timeouts, 0, "rounds that needed the timeout");
    });
}

#[test]
fn a_nudge_wakes_the_collector_without_an_arrival() {
    let t = TestBell::new();
    let (world, resume) = (t.open(), t.open());
    std::thread::scope(|s| {
        let seen = world.arrivals();
        let world = &world;
        let w = s.spawn(move || world.wait_arrivals(seen, 1, LONG));
        std::thread::sleep(Duration::from_millis(50));
        resume.ask_start();
        assert_eq!(w.join().unwrap(), Woke::Hinted);
        assert_eq!(world.arrivals(), seen, "a nudge is not an arrival");
    });
    assert!(world.start_asked());
}

#[test]
fn a_start_is_a_state_that_the_world_takes() {
    let t = TestBell::new();
    let (world, resume) = (t.open(), t.open());
    assert!(!world.start_asked());
    assert!(!resume.wait_started(Duration::from_millis(20)));
    resume.ask_start();
    // Asked before the world looked: the world still sees it on its next look.
    assert!(world.start_asked() && !world.started());
    std::thread::scope(|s| {
        let w = s.spawn(|| resume.wait_started(LONG));
        std::thread::sleep(Duration::from_millis(20));
        world.take_start();
        assert!(w.join().unwrap());
    });
    // A later resume finds the run started and changes nothing.
    resume.ask_start();
    assert!(world.started());
}

#[test]
fn an_inspector_never_creates_a_bell_and_a_foreign_file_is_refused() {
    let t = TestBell::new();
    let e = Bell::open(&t.run).unwrap_err();
    assert!(matches!(e, WakeError::Open { .. }), "{e}");
    assert!(!Bell::path(&t.run).exists());
    std::fs::write(Bell::path(&t.run), [0xffu8; 4096]).unwrap();
    let e = Bell::open(&t.run).unwrap_err();
    assert!(
        e.to_string().contains("is not one (first word 0xffffffff)"),
        "{e}"
    );
}

#[test]
fn counts_tell_hints_from_lost_wakeups() {
    let mut c = WakeCounts::default();
    c.record(Woke::Hinted);
    c.record(Woke::TimedOut);
    c.record(Woke::Missed);
    c.record(Woke::Interrupted);
    assert_eq!(
        c,
        WakeCounts {
            waits: 4,
            hinted: 1,
            found_by_timeout: 1
        }
    );
    assert_eq!(c.plus(c).waits, 8);
}

#[test]
fn counts_wrap_around_without_losing_order() {
    assert!(reached(5, 5) && reached(6, 5) && !reached(4, 5));
    assert!(reached(2, u32::MAX - 1), "past the wrap");
    assert!(!reached(u32::MAX - 1, 2));
}
