//! The world host's relays: what the world publishes goes down to every host as one ordered
//! frame per wake-up, and the hosts' uplinks come up onto the world's input services.

use super::*;

/// World's host, downstream: drains what the world publishes and sends it to every other host.
pub(super) fn world_down(
    relay: &Relay,
    names: &[String],
    remote: &[u32],
    shared: &Shared,
) -> Result<(), BridgeError> {
    let (run, n) = (&relay.run, relay.n);
    let node = run.quiet_node("bridge-down", false)?;
    let services = Services::open(&node, run, n)?;
    let state = services
        .state
        .subscriber_builder()
        .create()
        .map_err(ipc("bridge state subscriber"))?;
    let alpha = services
        .alpha
        .subscriber_builder()
        .create()
        .map_err(ipc("bridge alpha subscriber"))?;
    let bell = Bell::open_or_create(run)?;
    let senders = downlink_senders(relay, names, remote)?;
    let _ = relay.ready.send(());
    let mut done = false;
    let mut sent = Instant::now();
    let mut seen = bell.tick();
    while !done && !shared.stop.load(Ordering::SeqCst) {
        bell.wait_tick(seen, NAP);
        // Read before the look: a tick published after it moves the word again.
        seen = bell.tick();
        // Snapshots first: what the world published before a snapshot (its relay) is then
        // visible too, and goes out in the same frame. The neighbour lists stay here: agents
        // find their own in the snapshot.
        let mut frame = Downlink::default();
        while let Some(s) = state.receive().map_err(ipc("bridge receiving snapshots"))? {
            done |= s.user_header().done();
            frame.state.push((*s.user_header(), s.payload().to_vec()));
        }
        while let Some(s) = alpha.receive().map_err(ipc("bridge receiving α relays"))? {
            frame.alpha.push((*s.user_header(), s.payload().to_vec()));
        }
        let news = !frame.is_empty();
        // While the world sends nothing (before tick 0, held or paused), an empty frame now
        // and then tells the hosts that it lives.
        if !news && sent.elapsed() < KEEPALIVE {
            continue;
        }
        sent = Instant::now();
        let bytes = Arc::new(encode(&frame));
        for q in &senders {
            q.push(bytes.clone());
        }
    }
    for q in &senders {
        q.close();
    }
    shared.done.store(done, Ordering::SeqCst);
    Ok(())
}

/// One sender per host, so that a host whose link is down holds up no other: a thread that
/// puts its frames on its downlink. Its oldest frames are dropped while its queue is full (its
/// robots are declared gone meanwhile), and the newest, the run's end among them, go out once
/// the link is back.
fn downlink_senders(
    relay: &Relay,
    names: &[String],
    remote: &[u32],
) -> Result<Vec<Arc<Frames>>, BridgeError> {
    let mut senders = Vec::new();
    for &h in remote {
        let publisher = relay
            .session
            .declare_publisher(keys::down(relay.run.as_str(), &names[h as usize]))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(zerr("declaring the downlink publisher"))?;
        let queue = Arc::new(Frames::default());
        senders.push(queue.clone());
        // Not joined: a put to a host whose link is down blocks until Zenoh gives the link up.
        std::thread::spawn(move || {
            while let Some(frame) = queue.pop() {
                if let Err(e) = publisher.put(frame.as_slice()).wait() {
                    tracing::error!("sending to a host: {}", protocol::error::chain(&*e));
                    break;
                }
                tracing::debug!(bytes = frame.len(), "frame sent");
            }
        });
    }
    Ok(senders)
}

/// Frames waiting for one host's link: at most [`Frames::MAX`], the oldest dropped first.
#[derive(Default)]
pub(super) struct Frames {
    pub(super) queue: Mutex<(std::collections::VecDeque<Arc<Vec<u8>>>, bool)>,
    pub(super) ready: std::sync::Condvar,
}

impl Frames {
    const MAX: usize = 64;

    fn push(&self, frame: Arc<Vec<u8>>) {
        let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        if q.0.len() >= Self::MAX {
            q.0.pop_front();
        }
        q.0.push_back(frame);
        self.ready.notify_one();
    }

    /// The next frame; None once closed and empty.
    fn pop(&self) -> Option<Arc<Vec<u8>>> {
        let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(f) = q.0.pop_front() {
                return Some(f);
            }
            if q.1 {
                return None;
            }
            q = self.ready.wait(q).unwrap_or_else(|e| e.into_inner());
        }
    }

    fn close(&self) {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).1 = true;
        self.ready.notify_one();
    }
}

/// The longest a bridge sleeps between looks at its shared memory: every wait is bounded, and
/// the run's bell wakes it as soon as there is news.
pub(super) const NAP: Duration = Duration::from_millis(100);

pub(super) enum FromHost {
    Up(u32, Vec<u8>),
    Status(u32, Vec<u8>),
}

/// World's host, upstream: the remote hosts' uplinks go onto the world's input services, and
/// the robots whose process their host reports gone (or whose host went silent) are told gone.
pub(super) fn world_up(
    relay: &Relay,
    hash: u64,
    plan: &HostsPlan,
    link_timeout: Duration,
    shared: &Shared,
) -> Result<(), BridgeError> {
    let (session, run, n) = (&relay.session, &relay.run, relay.n);
    let node = run.quiet_node("bridge-up", false)?;
    let services = Services::open(&node, run, n)?;
    let bell = Bell::open_or_create(run)?;
    let (tx, rx) = mpsc::channel::<FromHost>();
    let remote = plan.remote_hosts();
    let subscribers = subscribe_hosts(session, run, plan, &remote, &tx)?;
    drop(tx);
    let mut up = Upstream {
        publishers: remote_publishers(&services, plan, n)?,
        plan,
        run,
        hash,
        shared,
        last_seen: BTreeMap::new(),
        pid_of: vec![None; n],
        gone_sent: HashSet::new(),
        fired: 0,
    };
    let _ = relay.ready.send(());
    let mut last_check = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(FromHost::Up(h, bytes)) => up.uplinks(h, &bytes)?,
            Ok(FromHost::Status(h, bytes)) => up.status(h, &bytes)?,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_check.elapsed() >= Duration::from_millis(20) && !shared.done.load(Ordering::SeqCst)
        {
            last_check = Instant::now();
            up.silent_hosts(&remote, link_timeout)?;
        }
        if up.fired > 0 {
            bell.arrived(std::mem::take(&mut up.fired));
        }
        if shared.stop.load(Ordering::SeqCst) || up.every_host_finished(&remote) {
            break;
        }
    }
    drop(subscribers);
    Ok(())
}

/// What the upstream relay keeps between messages.
struct Upstream<'a> {
    /// One input publisher per remote robot.
    publishers: BTreeMap<usize, shm::InputPublisher>,
    plan: &'a HostsPlan,
    run: &'a RunId,
    hash: u64,
    shared: &'a Shared,
    /// When each host was last heard from.
    last_seen: BTreeMap<u32, Instant>,
    /// The process each robot's uplinks came from last.
    pid_of: Vec<Option<u32>>,
    /// The (robot, process) pairs already told gone.
    gone_sent: HashSet<(usize, u32)>,
    /// Uplinks published since the world's bell was last told.
    fired: u32,
}

impl Upstream<'_> {
    fn dropped(&self) {
        self.shared.dropped.fetch_add(1, Ordering::SeqCst);
    }

    /// A host's batch of uplinks, each published as its agent would have on this host; an
    /// uplink for a robot the host does not run, or a gone, is dropped.
    fn uplinks(&mut self, h: u32, bytes: &[u8]) -> Result<(), BridgeError> {
        let Some(batch) = decode::<UplinkBatch>(bytes) else {
            self.dropped();
            return Ok(());
        };
        self.last_seen.insert(h, Instant::now());
        let n = self.pid_of.len();
        for mut u in batch.uplinks {
            let robot = u.robot as usize;
            if robot >= n || self.plan.host_of[robot] != h || u.kind == Uplink::GONE {
                self.dropped();
                continue;
            }
            u.host = h;
            self.pid_of[robot] = Some(u.pid);
            self.publishers[&robot]
                .send_copy(u)
                .map_err(ipc("bridge publishing an uplink"))?;
            self.fired += 1;
        }
        Ok(())
    }

    /// A host's status report, kept for the launcher; during the run, the processes it reports
    /// gone are told gone to the world (after the run, all are).
    fn status(&mut self, h: u32, bytes: &[u8]) -> Result<(), BridgeError> {
        let Some(status) = decode::<HostStatus>(bytes) else {
            self.dropped();
            return Ok(());
        };
        if status.host != h || status.run_id != self.run.as_str() {
            self.dropped();
            return Ok(());
        }
        self.last_seen.insert(h, Instant::now());
        let over = self.shared.done.load(Ordering::SeqCst);
        let ended = status.robots.iter().filter(|r| !r.2).map(|r| (r.0, r.1));
        for (robot, pid) in status.ended.iter().copied().chain(ended) {
            let robot = robot as usize;
            if !over && robot < self.pid_of.len() && self.plan.host_of[robot] == h {
                self.gone(robot, pid, h)?;
            }
        }
        (self.shared.statuses.lock())
            .unwrap_or_else(|e| e.into_inner())
            .insert(h, (Instant::now(), status));
        Ok(())
    }

    /// The robots of a host silent for longer than the link timeout are gone for the world
    /// (they may rejoin as new processes once it is back).
    fn silent_hosts(&mut self, remote: &[u32], link_timeout: Duration) -> Result<(), BridgeError> {
        for &h in remote {
            let silent = (self.last_seen.get(&h)).is_some_and(|t| t.elapsed() > link_timeout);
            if !silent {
                continue;
            }
            for robot in self.plan.robots_of(h) {
                if let Some(pid) = self.pid_of[robot] {
                    self.gone(robot, pid, h)?;
                }
            }
        }
        Ok(())
    }

    /// Once the last snapshot went out: whether every host has removed its run.
    fn every_host_finished(&self, remote: &[u32]) -> bool {
        if !self.shared.done.load(Ordering::SeqCst) {
            return false;
        }
        let statuses = self
            .shared
            .statuses
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        (remote.iter()).all(|h| statuses.get(h).is_none_or(|s| s.1.finished))
    }

    /// Tells the world, once per process, that robot's process `pid` is gone.
    fn gone(&mut self, robot: usize, pid: u32, host: u32) -> Result<(), BridgeError> {
        if !self.gone_sent.insert((robot, pid)) {
            return Ok(());
        }
        tracing::warn!(
            robot,
            pid,
            host,
            "robot's process gone on its host (or the host went silent)"
        );
        let mut u = Uplink::hello(robot as u32, self.hash);
        u.kind = Uplink::GONE;
        u.pid = pid;
        u.host = host;
        self.publishers[&robot]
            .send_copy(u)
            .map_err(ipc("bridge publishing a gone"))?;
        self.fired += 1;
        Ok(())
    }
}

/// One input publisher per remote robot, as its agent would have on this host: a subscriber
/// queues a few samples per publisher, and a host's burst of a whole group's inputs through one
/// publisher would overflow it.
fn remote_publishers(
    services: &Services,
    plan: &HostsPlan,
    n: usize,
) -> Result<BTreeMap<usize, shm::InputPublisher>, BridgeError> {
    let mut publishers = BTreeMap::new();
    for robot in (0..n).filter(|&i| plan.host_of[i] != 0) {
        let service = services.input[shm::input_group(robot)]
            .as_ref()
            .expect("open() opens every group");
        let p = service
            .publisher_builder()
            .create()
            .map_err(ipc("bridge input publisher"))?;
        publishers.insert(robot, p);
    }
    Ok(publishers)
}

/// Subscribes to every remote host's uplinks and status reports, each forwarded to `tx`.
fn subscribe_hosts(
    session: &zenoh::Session,
    run: &RunId,
    plan: &HostsPlan,
    remote: &[u32],
    tx: &mpsc::Sender<FromHost>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, BridgeError> {
    let mut subscribers = Vec::new();
    for &h in remote {
        let name = &plan.names[h as usize];
        let t = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::up(run.as_str(), name))
                .callback(move |s| {
                    let _ = t.send(FromHost::Up(h, s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr("declaring the uplink subscriber"))?,
        );
        let t = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::status(name, run.as_str()))
                .callback(move |s| {
                    let _ = t.send(FromHost::Status(h, s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr("declaring the status subscriber"))?,
        );
    }
    Ok(subscribers)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HASH: u64 = 7;

    /// Robots 0–3 on the world's host (0), 4–5 on host 1, 6–7 on host 2.
    fn plan() -> HostsPlan {
        HostsPlan {
            names: vec!["base".into(), "left".into(), "right".into()],
            endpoints: vec![String::new(); 3],
            host_of: vec![0, 0, 0, 0, 1, 1, 2, 2],
        }
    }

    fn uplink(robot: u32, pid: u32, kind: u32) -> Uplink {
        Uplink {
            pid,
            kind,
            ..Uplink::hello(robot, HASH)
        }
    }

    fn status(host: u32, run: &RunId, ended: Vec<(u32, u32)>) -> Vec<u8> {
        encode(&HostStatus {
            host,
            run_id: run.as_str().to_string(),
            robots: Vec::new(),
            events: Vec::new(),
            ended,
            finished: false,
            failed: Vec::new(),
        })
    }

    #[test]
    fn a_host_speaks_only_for_its_own_robots_and_each_process_goes_once() {
        let run = shm::OwnedRun::new(
            RunId::new(&format!("unit-upstream-{}", std::process::id())).unwrap(),
        );
        {
            let node = run.node("probe", true).unwrap();
            let services = Services::open(&node, &run, 8).unwrap();
            let group = services.input[0].as_ref().unwrap();
            let world = group.subscriber_builder().create().unwrap();
            let received = || {
                let mut got = Vec::new();
                while let Some(s) = world.receive().unwrap() {
                    got.push((s.robot, s.host, s.pid, s.kind));
                }
                got
            };
            let (plan, shared) = (plan(), Shared::default());
            let dropped = || shared.dropped.load(Ordering::SeqCst);
            let mut up = Upstream {
                publishers: remote_publishers(&services, &plan, 8).unwrap(),
                plan: &plan,
                run: &run,
                hash: HASH,
                shared: &shared,
                last_seen: BTreeMap::new(),
                pid_of: vec![None; 8],
                gone_sent: HashSet::new(),
                fired: 0,
            };
            let input = Uplink::INPUT;
            // Host 1 runs robot 4; robot 6 is host 2's, 9 is no robot, and a gone is the
            // world's host's own word, never a host's.
            let batch = UplinkBatch {
                uplinks: vec![
                    uplink(4, 40, input),
                    uplink(6, 60, input),
                    uplink(9, 90, input),
                    uplink(5, 50, Uplink::GONE),
                ],
            };
            up.uplinks(1, &encode(&batch)).unwrap();
            assert_eq!(received(), vec![(4, 1, 40, input)]);
            assert_eq!((dropped(), up.fired), (3, 1));
            up.uplinks(1, b"not a batch").unwrap();
            assert_eq!(dropped(), 4);

            // Host 1 reports robot 4's process ended (twice) and robot 6's, which is not its
            // own: one gone, for robot 4, once.
            let report = status(1, &run, vec![(4, 40), (6, 60)]);
            up.status(1, &report).unwrap();
            up.status(1, &report).unwrap();
            assert_eq!(received(), vec![(4, 1, 40, Uplink::GONE)]);
            assert_eq!(up.fired, 2);
            // A report that names another host, or another run, is dropped.
            up.status(1, &status(2, &run, vec![(4, 41)])).unwrap();
            let other = RunId::new("unit-upstream-other").unwrap();
            up.status(1, &status(1, &other, vec![(4, 42)])).unwrap();
            assert_eq!((dropped(), received()), (6, vec![]));
            assert!(shared.statuses.lock().unwrap().contains_key(&1));

            // Host 1 silent past the link timeout: its robots with a known process go (robot 4's
            // process already went); host 2 was never heard, so nothing of it is judged.
            up.uplinks(
                1,
                &encode(&UplinkBatch {
                    uplinks: vec![uplink(5, 51, input)],
                }),
            )
            .unwrap();
            received();
            up.silent_hosts(&plan.remote_hosts(), Duration::ZERO)
                .unwrap();
            assert_eq!(received(), vec![(5, 1, 51, Uplink::GONE)]);
        }
    }
}
