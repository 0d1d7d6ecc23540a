//! One run's work on a host once it has started: the two relays, its agents spawned and
//! supervised, and the status reports to the world's host.

use super::*;
use crate::supervisor::{Agents, Restart, Seen};

/// The two relays of a run on this host, stopped together.
struct Relays {
    threads: Vec<JoinHandle<Result<(), BridgeError>>>,
    stop: Arc<AtomicBool>,
}

impl Relays {
    /// Starts the downlink and the uplink relays and waits until both have their ports.
    fn start(
        ctx: HostContext,
        req: &StartRequest,
        p: &Prepared,
        heard: &Arc<Mutex<Instant>>,
        done: &Arc<AtomicBool>,
    ) -> Result<Self, BridgeError> {
        let name = ctx.name;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let relay = Relay {
            session: ctx.session.clone(),
            run: p.run.clone(),
            n: p.scenario.robots,
            ready: ready_tx,
        };
        let down = {
            let (relay, heard, done, stop) =
                (relay.clone(), heard.clone(), done.clone(), stop.clone());
            let name = name.to_string();
            let near_words = req.near_words as usize;
            std::thread::spawn(move || host_down(&relay, &name, near_words, &heard, &done, &stop))
        };
        let up = {
            let stop = stop.clone();
            let (name, robots, host) = (name.to_string(), req.robots.clone(), req.host);
            std::thread::spawn(move || host_up(&relay, &name, host, &robots, &stop))
        };
        let mut relays = Self {
            threads: vec![down, up],
            stop,
        };
        for _ in 0..2 {
            if ready_rx.recv_timeout(Duration::from_secs(30)).is_err() {
                return Err(relays.stop().unwrap_or(BridgeError::Host {
                    host: name.to_string(),
                    detail: "the relays did not start".into(),
                }));
            }
        }
        Ok(relays)
    }

    /// Stops both relays; the first error either ended with.
    fn stop(&mut self) -> Option<BridgeError> {
        self.stop.store(true, Ordering::SeqCst);
        let mut first = None;
        for t in self.threads.drain(..) {
            if let Ok(Err(e)) = t.join() {
                first.get_or_insert(e);
            }
        }
        first
    }
}

/// Starts one agent of a run on this host.
fn spawn_agent(
    program: &Program,
    req: &StartRequest,
    p: &Prepared,
    log: &std::fs::File,
    robot: usize,
) -> Result<Child, BridgeError> {
    let extra = (req.agent_args.iter())
        .filter(|(r, _)| *r as usize == robot)
        .flat_map(|(_, a)| a);
    program
        .robot(&p.run, req.mode, robot, &p.scenario_file)
        .args(extra)
        .stderr(log.try_clone().map_err(|e| BridgeError::Io {
            what: "sharing agents.log".into(),
            source: e,
        })?)
        .spawn()
        .map_err(|e| BridgeError::Io {
            what: format!("starting agent {robot}"),
            source: e,
        })
}

/// The relays and the agents of a run on this host, until every agent has exited.
pub(super) fn relay_and_supervise(
    ctx: HostContext,
    req: &StartRequest,
    p: &Prepared,
    started: &mpsc::Sender<Started>,
) -> Result<(), BridgeError> {
    let HostContext {
        session,
        name,
        opts,
        pids,
        ..
    } = ctx;
    let run = &p.run;
    let heard = Arc::new(Mutex::new(Instant::now()));
    let done = Arc::new(AtomicBool::new(false));
    let mut relays = Relays::start(ctx, req, p, &heard, &done)?;
    let status_pub = session
        .declare_publisher(keys::status(name, run.as_str()))
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(zerr("declaring the status publisher"))?;
    let log = std::fs::File::create(p.dir.join("agents.log")).map_err(|e| BridgeError::Io {
        what: "creating agents.log".into(),
        source: e,
    })?;
    let program = Program::find(Role::Agent, &opts.exe);
    let spawn = |robot: usize| spawn_agent(&program, req, p, &log, robot);
    let robots: Vec<usize> = req.robots.iter().map(|&r| r as usize).collect();
    let restart = Restart {
        policy: req.restart,
        max: req.max_restarts,
    };
    let mut agents = match Agents::start(&robots, restart, &spawn) {
        Ok(a) => a,
        Err(e) => {
            let _ = relays.stop();
            return Err(e);
        }
    };
    let list = |agents: &Agents| {
        agents
            .all()
            .map(|(r, c, _)| (r as u32, c.id()))
            .collect::<Vec<_>>()
    };
    *pids.lock().unwrap_or_else(|e| e.into_inner()) = list(&agents);
    let _ = started.send(Ok((run.as_str().to_string(), list(&agents))));
    tracing::info!(run = %run, robots = ?req.robots, "agents started");

    let watch = Watch {
        done: &done,
        heard: &heard,
        publisher: &status_pub,
    };
    let reports = supervise(ctx, req, run, &mut agents, spawn, watch);
    let error = relays.stop();
    run.remove_leftovers();
    let reports = reports?;
    // The last report says the run is removed here; sent a few times, as reports may be dropped.
    let robots = agents
        .all()
        .map(|(r, c, _)| (r as u32, c.id(), false))
        .collect();
    let report = reports.status(req.host, run, robots, true);
    for _ in 0..3 {
        let _ = status_pub.put(encode(&report)).wait();
        std::thread::sleep(Duration::from_millis(20));
    }
    match error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// What supervising a run on this host watches and reports through.
#[derive(Clone, Copy)]
struct Watch<'a> {
    /// Set once the world's host says the run is over.
    done: &'a AtomicBool,
    /// When the world's host was last heard.
    heard: &'a Mutex<Instant>,
    publisher: &'a zenoh::pubsub::Publisher<'static>,
}

/// What this host reports of a run's agents.
#[derive(Debug, Clone, Default)]
struct Reports {
    events: Vec<HostEvent>,
    /// (robot, pid) of the processes gone.
    ended: Vec<(u32, u32)>,
    /// Agents that failed after the world's end.
    failed: Vec<String>,
}

impl Reports {
    fn status(
        &self,
        host: u32,
        run: &RunId,
        robots: Vec<(u32, u32, bool)>,
        finished: bool,
    ) -> HostStatus {
        HostStatus {
            host,
            run_id: run.as_str().to_string(),
            robots,
            events: self.events.clone(),
            ended: self.ended.clone(),
            finished,
            failed: self.failed.clone(),
        }
    }
}

/// Supervises the run's agents here until every one has exited: an agent that fails during the
/// run is an event, and restarted if the policy allows; agents are stopped when the world's
/// host goes silent, when this host is told to stop, or when they outlive the run's end.
fn supervise(
    ctx: HostContext,
    req: &StartRequest,
    run: &RunId,
    agents: &mut Agents,
    spawn: impl Fn(usize) -> Result<Child, BridgeError>,
    watch: Watch,
) -> Result<Reports, BridgeError> {
    let tell = Tell {
        name: ctx.name,
        host: req.host,
        run,
        publisher: watch.publisher,
    };
    let list = |agents: &Agents| {
        agents
            .all()
            .map(|(r, c, _)| (r as u32, c.id()))
            .collect::<Vec<_>>()
    };
    let mut r = Reports::default();
    let mut last_status = Instant::now() - STATUS_EVERY;
    let mut killed = false;
    let mut ended_at: Option<Instant> = None;
    loop {
        let over = watch.done.load(Ordering::SeqCst);
        // An exit is the run's end once the world is done or the agents were stopped here; a
        // failure after the world's end is reported as such.
        let ends = |robot: usize, s: &std::process::ExitStatus| {
            if !s.success() && over && !killed {
                r.failed.push(format!("agent {robot} ({s})"));
            }
            s.success() || over || killed
        };
        let restarted = agents.poll(ends, &spawn, |seen| {
            tell.seen(seen, &mut r.events, &mut r.ended);
            Ok::<(), BridgeError>(())
        })?;
        if restarted {
            *ctx.pids.lock().unwrap_or_else(|e| e.into_inner()) = list(agents);
            last_status = Instant::now() - STATUS_EVERY;
        }
        let all_exited = agents.all_exited();
        if watch.done.load(Ordering::SeqCst) {
            ended_at.get_or_insert_with(Instant::now);
        }
        if !killed && stop_now(&ctx, &watch, ended_at, run) {
            killed = true;
            agents.terminate();
        }
        if last_status.elapsed() >= STATUS_EVERY || all_exited {
            last_status = Instant::now();
            let robots = agents
                .all()
                .map(|(r, c, running)| (r as u32, c.id(), running))
                .collect();
            tell.put(&r.status(req.host, run, robots, all_exited));
        }
        if all_exited {
            return Ok(r);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether this host's agents are to be stopped now: this host was told to stop, the world's
/// host went silent, or the agents outlived the run's end.
fn stop_now(ctx: &HostContext, watch: &Watch, ended_at: Option<Instant>, run: &RunId) -> bool {
    let silent = watch
        .heard
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .elapsed();
    let lingering = ended_at.is_some_and(|t| t.elapsed() > AFTER_END);
    if lingering {
        tracing::warn!(run = %run, "agents still running after the run's end: stopping them");
    }
    if silent > ctx.opts.world_timeout {
        tracing::warn!(run = %run, silent_s = silent.as_secs_f64(), "the world's host went silent: stopping the agents");
    }
    ctx.stop.load(Ordering::SeqCst) || silent > ctx.opts.world_timeout || lingering
}

/// What this host tells the world's host of its agents.
struct Tell<'a> {
    name: &'a str,
    host: u32,
    run: &'a RunId,
    publisher: &'a zenoh::pubsub::Publisher<'static>,
}

impl Tell<'_> {
    fn put(&self, status: &HostStatus) {
        let _ = self.publisher.put(encode(status)).wait();
    }

    /// An agent that exited during the run, or was started again: an event. An exit is
    /// reported at once, before a new process starts, so that the world knows the old one
    /// gone by the time the new one says hello.
    fn seen(&self, seen: Seen, events: &mut Vec<HostEvent>, ended: &mut Vec<(u32, u32)>) {
        let name = self.name;
        match seen {
            Seen::Exited {
                robot,
                pid,
                status: s,
            } => {
                tracing::warn!(robot, pid, %s, "agent exited during the run");
                events.push(HostEvent {
                    robot: robot as u32,
                    kind: HostEventKind::Exited,
                    detail: format!("host {name}, pid {pid}: {s}"),
                    unix_ms: world::unix_ms(),
                });
                ended.push((robot as u32, pid));
                self.put(&HostStatus {
                    host: self.host,
                    run_id: self.run.as_str().to_string(),
                    robots: Vec::new(),
                    events: events.clone(),
                    ended: ended.clone(),
                    finished: false,
                    failed: Vec::new(),
                });
            }
            Seen::Restarted {
                robot,
                pid,
                restart,
                max,
            } => events.push(HostEvent {
                robot: robot as u32,
                kind: HostEventKind::Restarted,
                detail: format!("host {name}, pid {pid} (restart {restart} of at most {max})"),
                unix_ms: world::unix_ms(),
            }),
        }
    }
}
