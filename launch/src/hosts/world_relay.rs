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
    let (session, run, n) = (&relay.session, &relay.run, relay.n);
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
    // One sender per host, so that a host whose link is down holds up no other; its oldest
    // frames are dropped while its queue is full (its robots are declared gone meanwhile), and
    // the newest, the run's end among them, go out once the link is back.
    let mut senders = Vec::new();
    for &h in remote {
        let publisher = session
            .declare_publisher(keys::down(run.as_str(), &names[h as usize]))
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

/// World's host, upstream: publishes the other hosts' uplinks for the world, and declares the
/// processes of a silent host, or those its host reports gone, gone.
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
    let publishers = remote_publishers(&services, plan, n)?;
    let bell = Bell::open_or_create(run)?;
    let (tx, rx) = mpsc::channel::<FromHost>();
    let remote = plan.remote_hosts();
    let subscribers = subscribe_hosts(session, run, plan, &remote, &tx)?;
    drop(tx);
    let _ = relay.ready.send(());
    let robots_of: BTreeMap<u32, Vec<usize>> =
        remote.iter().map(|&h| (h, plan.robots_of(h))).collect();
    let mut last_seen: BTreeMap<u32, Instant> = BTreeMap::new();
    let mut pid_of: Vec<Option<u32>> = vec![None; n];
    let mut gone_sent: HashSet<(usize, u32)> = HashSet::new();
    // Uplinks published since the world's bell was last told.
    let mut fired = 0u32;
    let mut last_check = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(FromHost::Up(h, bytes)) => {
                let Some(batch) = decode::<UplinkBatch>(&bytes) else {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                };
                last_seen.insert(h, Instant::now());
                for mut u in batch.uplinks {
                    let robot = u.robot as usize;
                    if robot >= n || plan.host_of[robot] != h || u.kind == Uplink::GONE {
                        shared.dropped.fetch_add(1, Ordering::SeqCst);
                        continue;
                    }
                    u.host = h;
                    pid_of[robot] = Some(u.pid);
                    publishers[&robot]
                        .send_copy(u)
                        .map_err(ipc("bridge publishing an uplink"))?;
                    fired += 1;
                }
            }
            Ok(FromHost::Status(h, bytes)) => {
                let Some(status) = decode::<HostStatus>(&bytes) else {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                };
                if status.host != h || status.run_id != run.as_str() {
                    shared.dropped.fetch_add(1, Ordering::SeqCst);
                    continue;
                }
                last_seen.insert(h, Instant::now());
                // The processes its host reports gone (during the run: after it, all are).
                let over = shared.done.load(Ordering::SeqCst);
                let ended = status.robots.iter().filter(|r| !r.2).map(|r| (r.0, r.1));
                for (robot, pid) in status.ended.iter().copied().chain(ended) {
                    let robot = robot as usize;
                    if !over && robot < n && plan.host_of[robot] == h {
                        gone(robot, pid, h, hash, &publishers, &mut gone_sent, &mut fired)?;
                    }
                }
                shared
                    .statuses
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(h, (Instant::now(), status));
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_check.elapsed() >= Duration::from_millis(20) && !shared.done.load(Ordering::SeqCst)
        {
            last_check = Instant::now();
            // A host silent for longer than the link timeout: its robots' processes are gone
            // for the world (they may rejoin as new processes once it is back).
            for (&h, robots) in &robots_of {
                if last_seen
                    .get(&h)
                    .is_some_and(|t| t.elapsed() > link_timeout)
                {
                    for &robot in robots {
                        if let Some(pid) = pid_of[robot] {
                            gone(robot, pid, h, hash, &publishers, &mut gone_sent, &mut fired)?;
                        }
                    }
                }
            }
        }
        if fired > 0 {
            bell.arrived(std::mem::take(&mut fired));
        }
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        // After the last snapshot: once every host has removed its run, this side lets go.
        if shared.done.load(Ordering::SeqCst) {
            let statuses = shared.statuses.lock().unwrap_or_else(|e| e.into_inner());
            if remote
                .iter()
                .all(|h| statuses.get(h).is_none_or(|s| s.1.finished))
            {
                break;
            }
        }
    }
    drop(subscribers);
    Ok(())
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
