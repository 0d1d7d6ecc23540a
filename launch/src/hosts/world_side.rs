//! The world host's side of a run over several hosts: it asks the hosts to start their agents,
//! watches their reports, and declares gone the robots of a host that falls silent.

use super::*;

/// What the world's host knows of the other hosts of one run.
#[derive(Debug, Default)]
pub(super) struct Shared {
    /// Set by the launcher: stop relaying.
    pub(super) stop: AtomicBool,
    /// The last snapshot (the run's end) went out.
    pub(super) done: AtomicBool,
    /// The newest report of each host, and when it came.
    pub(super) statuses: Mutex<BTreeMap<u32, (Instant, HostStatus)>>,
    /// Messages dropped: from a host for a robot it does not run, or undecodable.
    pub(super) dropped: std::sync::atomic::AtomicU64,
}

/// The world host's side of one run's bridges: two threads, and one sender per other host.
pub struct WorldBridge {
    pub(super) shared: Arc<Shared>,
    pub(super) threads: Vec<JoinHandle<Result<(), BridgeError>>>,
    pub(super) names: Vec<String>,
    pub(super) link_timeout: Duration,
    /// Hosts found out of reach at the run's end.
    pub(super) unreachable: BTreeSet<u32>,
}

impl WorldBridge {
    /// Starts relaying run `run` between the world's shared memory and the other hosts, and asks
    /// each host to start its agents.
    pub fn start(
        hosts: &HostsRun,
        run: &RunId,
        scenario: &Scenario,
        mode: Mode,
        start: impl Fn(u32) -> StartRequest,
        startup_timeout: Duration,
    ) -> Result<Self, BridgeError> {
        let (mut bridge, ready) = Self::spawn_relays(hosts, run, scenario, mode)?;
        // Both sides listen before any host starts its agents.
        for _ in 0..2 {
            if ready.recv_timeout(Duration::from_secs(30)).is_err() {
                bridge.shared.stop.store(true, Ordering::SeqCst);
                return Err(bridge.join_error().unwrap_or(BridgeError::Host {
                    host: bridge.names[0].clone(),
                    detail: "the bridge did not start".into(),
                }));
            }
        }
        let deadline = Instant::now() + startup_timeout;
        for h in hosts.plan.remote_hosts() {
            let name = &bridge.names[h as usize];
            match request_start(&hosts.session, name, &start(h), deadline) {
                Ok(agents) => {
                    tracing::info!(host = %name, ?agents, "host started its agents (robot, pid)");
                }
                Err(e) => {
                    bridge.shared.stop.store(true, Ordering::SeqCst);
                    let _ = bridge.join_error();
                    return Err(e);
                }
            }
        }
        Ok(bridge)
    }

    /// The relays' two threads, downstream ([`world_down`]) and upstream ([`world_up`]), and
    /// where each says that it listens.
    fn spawn_relays(
        hosts: &HostsRun,
        run: &RunId,
        scenario: &Scenario,
        mode: Mode,
    ) -> Result<(Self, mpsc::Receiver<()>), BridgeError> {
        let shared = Arc::new(Shared::default());
        let remote = hosts.plan.remote_hosts();
        let names = hosts.plan.names.clone();
        let hash = scenario.hash();
        let (ready_tx, ready_rx) = mpsc::channel();
        let relay = Relay {
            session: hosts.session.clone(),
            run: run.clone(),
            n: scenario.robots,
            ready: ready_tx,
        };
        let thread = |side: &str, f: Box<dyn FnOnce() -> Result<(), BridgeError> + Send>| {
            std::thread::Builder::new()
                .name(format!("bridge-{side}-{}", mode.as_str()))
                .spawn(f)
                .map_err(|e| BridgeError::Io {
                    what: "starting the bridge".into(),
                    source: e,
                })
        };
        let down = {
            let (relay, shared, names) = (relay.clone(), shared.clone(), names.clone());
            thread(
                "down",
                Box::new(move || world_down(&relay, &names, &remote, &shared)),
            )?
        };
        let up = {
            let (shared, plan, timeout) = (shared.clone(), hosts.plan.clone(), hosts.link_timeout);
            thread(
                "up",
                Box::new(move || world_up(&relay, hash, &plan, timeout, &shared)),
            )?
        };
        let bridge = Self {
            shared,
            threads: vec![down, up],
            names,
            link_timeout: hosts.link_timeout,
            unreachable: BTreeSet::new(),
        };
        Ok((bridge, ready_rx))
    }

    /// Stops the threads and returns the first error one of them ended with.
    fn join_error(&mut self) -> Option<BridgeError> {
        let mut first = None;
        for t in self.threads.drain(..) {
            if let Ok(Err(e)) = t.join() {
                first.get_or_insert(e);
            }
        }
        first
    }

    /// Whether a thread of the bridge ended with an error (it stops relaying).
    pub fn failed(&self) -> bool {
        self.threads.iter().any(|t| t.is_finished()) && !self.shared.done.load(Ordering::SeqCst)
    }

    /// After the world's end: waits until every reachable host's agents have exited (at most
    /// `grace`), stops the bridge and returns what the hosts reported of their agents (exits and
    /// restarts) and the agents that failed, by host. A host out of reach is only reported: its
    /// agents stop on their own (`launch host --world-timeout`).
    pub fn finish(mut self, grace: Duration) -> Result<(Vec<HostEvent>, Vec<String>), BridgeError> {
        let deadline = Instant::now() + grace;
        let unfinished: Vec<String> = loop {
            let unfinished: Vec<String> = {
                let statuses = self
                    .shared
                    .statuses
                    .lock()
                    .unwrap_or_else(|e| e.into_inner());
                let mut waiting = Vec::new();
                for (&h, (heard, s)) in statuses.iter() {
                    if s.finished {
                        continue;
                    }
                    let name = &self.names[h as usize];
                    if heard.elapsed() > self.link_timeout {
                        if self.unreachable.insert(h) {
                            tracing::warn!(
                                host = %name,
                                silent_s = heard.elapsed().as_secs_f64(),
                                "host out of reach at the run's end: its agents stop on their own"
                            );
                        }
                    } else {
                        waiting.push(name.clone());
                    }
                }
                waiting
            };
            if unfinished.is_empty() || Instant::now() >= deadline {
                break unfinished;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(e) = self.join_error() {
            return Err(e);
        }
        let statuses = self
            .shared
            .statuses
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let mut failed: Vec<String> = statuses
            .iter()
            .flat_map(|(&h, (_, s))| {
                let name = self.names[h as usize].clone();
                s.failed.iter().map(move |f| format!("host {name}: {f}"))
            })
            .collect();
        let dropped = self.shared.dropped.load(Ordering::SeqCst);
        if dropped > 0 {
            tracing::warn!(
                dropped,
                "messages from other hosts dropped: undecodable, or for robots the host does not run"
            );
        }
        failed.extend(unfinished.into_iter().map(|h| {
            format!(
                "host {h}: agents still running {} s after the run",
                grace.as_secs()
            )
        }));
        let events = statuses
            .values()
            .flat_map(|(_, s)| s.events.iter().cloned())
            .collect();
        Ok((events, failed))
    }
}

impl Drop for WorldBridge {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        let _ = self.join_error();
    }
}

/// Asks host `name` to start its agents, until it answers or `deadline` passes.
pub(super) fn request_start(
    session: &zenoh::Session,
    name: &str,
    request: &StartRequest,
    deadline: Instant,
) -> Result<Vec<(u32, u32)>, BridgeError> {
    let payload = encode(request);
    let mut last = String::from("no answer");
    while Instant::now() < deadline {
        let replies = session
            .get(keys::start(name))
            .payload(payload.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr("asking a host to start"))?;
        while let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => match decode::<StartReply>(&sample.payload().to_bytes()) {
                    Some(StartReply::Started(pids)) => return Ok(pids),
                    Some(StartReply::Refused(why)) => {
                        return Err(BridgeError::Host {
                            host: name.to_string(),
                            detail: format!("refused to start run {}: {why}", request.run_id),
                        });
                    }
                    None => last = "an answer that does not decode".into(),
                },
                Err(e) => last = format!("{e:?}"),
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(BridgeError::Host {
        host: name.to_string(),
        detail: format!(
            "did not answer the start request of run {} ({last}); is `launch host --name {name}` running there, with a hosts file that names this host?",
            request.run_id
        ),
    })
}
