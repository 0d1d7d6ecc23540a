//! The wake-up floors: two processes ping-ponging over a pipe and over an iceoryx2 event, and N
//! idle processes woken over pipes and over the run's bell; and the transport floor, N robot
//! processes carrying a tick's traffic over the run's services with no model.

use super::*;

/// The environment variable that names a peer's benchmark process.
const PARENT: &str = "SWARM_BENCH_PARENT";

/// A benchmark peer ends with the benchmark: a killed `launch bench` leaves none asleep. A
/// peer whose benchmark died before this call (its parent is another) ends here.
fn die_with_parent() {
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL);
    let started_by = std::env::var(PARENT)
        .ok()
        .and_then(|p| p.parse::<u32>().ok());
    if started_by.is_some_and(|p| p != std::os::unix::process::parent_id()) {
        std::process::exit(1);
    }
}

/// `launch bench-peer pipe`: echo every byte from stdin to stdout until EOF.
pub fn pipe_peer() -> std::io::Result<()> {
    die_with_parent();
    let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
    let mut b = [0u8; 1];
    while input.read(&mut b)? == 1 {
        output.write_all(&b)?;
        output.flush()?;
    }
    Ok(())
}

/// Calls `f` `warm` times, then `n` times on the clock; µs per timed call.
pub(super) fn per_call_us<E>(
    warm: u64,
    n: u64,
    mut f: impl FnMut() -> Result<(), E>,
) -> Result<f64, E> {
    for _ in 0..warm {
        f()?;
    }
    let t = Instant::now();
    for _ in 0..n {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() * 1e6 / n as f64)
}

/// Round trips over a pipe to a child process echoing each byte; µs per round trip.
pub fn pipe_round_trip(exe: &Path, n: u64) -> anyhow::Result<f64> {
    let mut child = peer(exe)
        .args(["bench-peer", "pipe"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()?;
    let (mut to, mut from) = (
        child.stdin.take().expect("piped"),
        child.stdout.take().expect("piped"),
    );
    let mut b = [7u8; 1];
    let once = || -> std::io::Result<()> {
        to.write_all(&b)?;
        to.flush()?;
        from.read_exact(&mut b)
    };
    let us = per_call_us(n / 10, n, once)?;
    drop(to);
    child.wait()?;
    Ok(us)
}

pub(super) fn events(run: &RunId) -> anyhow::Result<(Node<ipc::Service>, [EventService; 2])> {
    let node = run.node(&format!("bench-{}", std::process::id()), true)?;
    let open = |name: &str| -> anyhow::Result<EventService> {
        node.service_builder(&run.service_name(name)?)
            .event()
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("event service {name}: {e:?}"))
    };
    let ping = open("ping")?;
    let pong = open("pong")?;
    Ok((node, [ping, pong]))
}

/// `launch bench-peer event RUN`: answer every notification on `ping` with one on `pong`.
pub fn event_peer(run: &str, n: u64) -> anyhow::Result<()> {
    die_with_parent();
    let run = RunId::new(run)?;
    let (_node, [ping, pong]) = events(&run)?;
    let listener = ping
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let notifier = pong
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut answered = 0;
    while answered < n {
        match listener.timed_wait(|_| {}, Duration::from_secs(10)) {
            Ok(0) => anyhow::bail!("no ping for 10 s"),
            Ok(_) => {
                notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                answered += 1;
            }
            Err(e) => anyhow::bail!("{e:?}"),
        }
    }
    Ok(())
}

/// Round trips over two iceoryx2 events to a child process; µs per round trip.
pub fn event_round_trip(exe: &Path, n: u64) -> anyhow::Result<f64> {
    let run = RunId::new(&format!("bench-event-{}", std::process::id()))?;
    let warm = n / 10;
    let result = (|| -> anyhow::Result<f64> {
        let (_node, [ping, pong]) = events(&run)?;
        let listener = pong
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let notifier = ping
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let mut child = peer(exe)
            .args(["bench-peer", "event", "--run", run.as_str()])
            .args(["--round-trips", &(n + warm).to_string()])
            .spawn()?;
        // The peer's listener exists once a notification reaches it; until then, ping again.
        let started = Instant::now();
        loop {
            notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            if listener
                .timed_wait(|_| {}, Duration::from_millis(20))
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
                > 0
            {
                break;
            }
            anyhow::ensure!(started.elapsed() < Duration::from_secs(10), "no pong");
        }
        let once = || -> anyhow::Result<()> {
            notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let got = listener
                .timed_wait(|_| {}, Duration::from_secs(10))
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            anyhow::ensure!(got > 0, "no pong for 10 s");
            Ok(())
        };
        // The handshake above was the first warm-up call.
        let us = per_call_us(warm.saturating_sub(1), n, once)?;
        child.wait()?;
        Ok(us)
    })();
    run.remove_leftovers();
    result
}

/// The fan-out floor: N child processes, each blocked on its own pipe, woken once per tick by
/// a byte from this process and answering with a byte on one shared pipe, which this process
/// reads until all N have answered. The least a process per robot costs per tick on this
/// machine, with no work done and the cheapest kernel wake-up; µs per tick.
pub fn fanout(exe: &Path, children: usize, ticks: u64) -> anyhow::Result<f64> {
    let (answers, answer_end) = nix::unistd::pipe()?;
    let mut answers = std::fs::File::from(answers);
    let mut kids = Vec::with_capacity(children);
    let mut wakes = Vec::with_capacity(children);
    for _ in 0..children {
        let mut child = peer(exe)
            .args(["bench-peer", "pipe"])
            .stdin(Stdio::piped())
            .stdout(Stdio::from(answer_end.try_clone()?))
            .spawn()?;
        wakes.push(child.stdin.take().expect("piped"));
        kids.push(child);
    }
    drop(answer_end);
    let mut buf = vec![0u8; children];
    let tick = || -> std::io::Result<()> {
        for w in &mut wakes {
            w.write_all(&[1])?;
        }
        let mut got = 0;
        while got < children {
            match answers.read(&mut buf[..children - got])? {
                0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
                k => got += k,
            }
        }
        Ok(())
    };
    let us = per_call_us(ticks / 10, ticks, tick)?;
    drop(wakes);
    for mut k in kids {
        k.wait()?;
    }
    Ok(us)
}

/// How long the futex floor's peers may take to start, all of them (the first waits that long
/// for its first ring): a thousand processes starting on a slow hour of a 2-core VM take
/// seconds (10 s was once too few, at N = 1,024 beside a held run's processes).
const PEERS_START: Duration = Duration::from_secs(120);

/// `launch bench-peer futex --run RUN --round-trips T`: answer T rings of the run's bell, each
/// by one arrival, doing nothing else.
pub fn futex_peer(run: &str, ticks: u64) -> anyhow::Result<()> {
    use protocol::wake::{Bell, Woke};
    die_with_parent();
    let bell = Bell::open(&RunId::new(run)?)?;
    // The parent rings only once every child has said it is ready: an arrival before the first
    // ring, after taking the stamp.
    let mut seen = bell.tick();
    bell.arrived(1);
    for _ in 0..ticks {
        if bell.wait_tick(seen, PEERS_START) == Woke::TimedOut {
            anyhow::bail!("no ring for {} s", PEERS_START.as_secs());
        }
        seen = bell.tick();
        bell.arrived(1);
    }
    Ok(())
}

/// Waits until `peers` arrivals have come on the bell since `base`; an error after
/// [`PEERS_START`].
fn all_arrived(
    bell: &protocol::wake::Bell,
    base: protocol::wake::Stamp,
    peers: usize,
) -> anyhow::Result<()> {
    let until = Instant::now() + PEERS_START;
    let all = peers as u32;
    loop {
        let seen = bell.arrivals();
        let have = seen.since(base);
        if have >= all {
            return Ok(());
        }
        anyhow::ensure!(Instant::now() < until, "{have} of {all} peers answered");
        bell.wait_arrivals(seen, all - have, Duration::from_millis(100));
    }
}

/// The fan-out floor over the runtime's own wake-up layer: N child processes asleep on the
/// tick word of one bell, all woken by one ring; each answers with an arrival, and the last
/// arrival wakes this process. µs per tick.
pub fn fanout_futex(exe: &Path, children: usize, ticks: u64) -> anyhow::Result<f64> {
    use protocol::wake::Bell;
    let run = RunId::new(&format!("bench-futex-{}", std::process::id()))?;
    let result = (|| -> anyhow::Result<f64> {
        let bell = Bell::open_or_create(&run)?;
        // Before any child can say it is ready.
        let start = bell.arrivals();
        let warm = ticks / 10;
        let mut kids = Vec::with_capacity(children);
        for _ in 0..children {
            kids.push(
                peer(exe)
                    .args(["bench-peer", "futex", "--run", run.as_str()])
                    .args(["--round-trips", &(ticks + warm).to_string()])
                    .spawn()?,
            );
        }
        let wait_all = |base| all_arrived(&bell, base, children);
        wait_all(start)?;
        let tick = || -> anyhow::Result<()> {
            let base = bell.arrivals();
            bell.ring();
            wait_all(base)
        };
        let us = per_call_us(warm, ticks, tick)?;
        for mut k in kids {
            k.wait()?;
        }
        Ok(us)
    })();
    run.remove_leftovers();
    result
}

/// A benchmark peer (`exe bench-peer ...`), started as the runtime starts robots
/// ([`crate::program::lean`]), so that the floors and the runs pay the same per process.
fn peer(exe: &Path) -> Command {
    let mut c = Command::new(exe);
    crate::program::lean(&mut c);
    c.env(PARENT, std::process::id().to_string());
    c
}

/// The transport floor: N robot processes of the runs' own program (`--transport-floor`) that
/// each receive the snapshot and send an input over the run's own services every tick, woken by
/// the bell as the robots are, with no model on either side; this process publishes a snapshot
/// of N entries, rings, waits for the N arrivals and receives the N inputs. µs per tick.
pub fn fanout_transport(
    agent: &crate::program::Program,
    (file, scenario): (&Path, &Scenario),
    ticks: u64,
) -> anyhow::Result<f64> {
    use protocol::shm::{self, Services, SnapshotHeader};
    use protocol::wake::Bell;
    let run = RunId::new(&format!("bench-transport-{}", std::process::id()))?;
    let (robots, hash) = (scenario.robots, scenario.hash());
    let result = (|| -> anyhow::Result<f64> {
        let node = run.quiet_node("world", true)?;
        let services = Services::open(&node, &run, robots)?;
        let ports = services.world_ports(robots, 0)?;
        let inputs: Vec<_> = (services.inputs())
            .map(|(_, s)| s.subscriber_builder().create())
            .collect::<Result<_, _>>()?;
        let bell = Bell::open_or_create(&run)?;
        let start = bell.arrivals();
        let warm = ticks / 10;
        let mut kids = Vec::with_capacity(robots);
        for i in 0..robots {
            let mut c = agent.robot(&run, Mode::Tunable, i, file);
            c.arg("--transport-floor")
                .env(PARENT, std::process::id().to_string());
            kids.push(c.spawn()?);
        }
        let wait_all = |base| all_arrived(&bell, base, robots);
        let publish = |tick: u64, flags: u32| -> anyhow::Result<()> {
            let mut sample = ports.state.loan_slice_uninit(robots)?;
            *sample.user_header_mut() = SnapshotHeader {
                protocol_version: shm::PROTOCOL_VERSION,
                flags,
                tick,
                scenario_hash: hash,
                robots: robots as u32,
                ..Default::default()
            };
            sample.write_from_fn(|_| Default::default()).send()?;
            bell.ring();
            Ok(())
        };
        wait_all(start)?;
        let mut tick = 0u64;
        let mut round = || -> anyhow::Result<()> {
            let base = bell.arrivals();
            publish(tick, 0)?;
            wait_all(base)?;
            let mut got = 0;
            for sub in &inputs {
                while let Some(u) = sub.receive()? {
                    got += usize::from(u.payload().input.tick == tick);
                }
            }
            anyhow::ensure!(got == robots, "tick {tick}: {got} of {robots} inputs");
            tick += 1;
            Ok(())
        };
        let us = per_call_us(warm, ticks, &mut round)?;
        publish(tick, SnapshotHeader::DONE)?;
        for mut k in kids {
            k.wait()?;
        }
        Ok(us)
    })();
    run.remove_leftovers();
    result
}
