//! The side of a host that runs some of a run's robots (`launch host`): it waits for the
//! world's host, starts and supervises its agents, and reports them.

use super::*;
use crate::supervisor::{Agents, Restart, Seen};

/// `launch host`: what a host that runs agents for the world's host does.
#[derive(Debug, Clone)]
pub struct HostOptions {
    /// The program that acts as agent (`<exe> agent`).
    pub exe: PathBuf,
    /// Where the host keeps each run's scenario and agents.log.
    pub dir: PathBuf,
    /// Agents of a run whose world's host has been silent this long are stopped.
    pub world_timeout: Duration,
}

/// Serves start requests until `stop` is set; each run goes on in its own threads.
pub fn serve(
    file: &HostsFile,
    me: u32,
    opts: &HostOptions,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let name = file.names()[me as usize].clone();
    let session = session(file, me)?;
    let queryable = session
        .declare_queryable(keys::start(&name))
        .wait()
        .map_err(zerr("declaring the start queryable"))?;
    tracing::info!(host = %name, endpoint = %file.endpoints()[me as usize], "host ready");
    let runs: Mutex<BTreeMap<String, HostRun>> = Default::default();
    let serving = Serving {
        file,
        me,
        session: &session,
        opts,
        runs: &runs,
    };
    while !stop.load(Ordering::SeqCst) {
        let query = match queryable.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(q)) => q,
            Ok(None) => {
                reap(&runs);
                continue;
            }
            Err(_) => break,
        };
        let reply = match query
            .payload()
            .and_then(|p| decode::<StartRequest>(&p.to_bytes()))
        {
            Some(req) => serving.start_run(req),
            None => StartReply::Refused("the request does not decode".into()),
        };
        if let StartReply::Refused(why) = &reply {
            tracing::warn!(host = %name, why, "start request refused");
        }
        let _ = query.reply(query.key_expr().clone(), encode(&reply)).wait();
    }
    let all: Vec<HostRun> = std::mem::take(&mut *runs.lock().unwrap_or_else(|e| e.into_inner()))
        .into_values()
        .collect();
    for r in &all {
        r.stop.store(true, Ordering::SeqCst);
    }
    for r in all {
        let _ = r.thread.join();
    }
    Ok(())
}

/// One run on a host.
pub(super) struct HostRun {
    pub(super) stop: Arc<AtomicBool>,
    pub(super) pids: Arc<Mutex<Vec<(u32, u32)>>>,
    pub(super) thread: JoinHandle<()>,
}

pub(super) fn reap(runs: &Mutex<BTreeMap<String, HostRun>>) {
    let mut runs = runs.lock().unwrap_or_else(|e| e.into_inner());
    let ended: Vec<String> = runs
        .iter()
        .filter(|(_, r)| r.thread.is_finished())
        .map(|(k, _)| k.clone())
        .collect();
    for k in ended {
        if let Some(r) = runs.remove(&k) {
            let _ = r.thread.join();
        }
    }
}

/// What a host answers start requests with.
struct Serving<'a> {
    file: &'a HostsFile,
    me: u32,
    session: &'a zenoh::Session,
    opts: &'a HostOptions,
    runs: &'a Mutex<BTreeMap<String, HostRun>>,
}

impl Serving<'_> {
    /// Answers a start request: the run's agents started (or already running), or why not.
    fn start_run(&self, req: StartRequest) -> StartReply {
        reap(self.runs);
        if let Some(reply) = answered(self.runs, self.me, &req) {
            return reply;
        }
        let prepared = match prepare(self.file, self.me, self.opts, &req) {
            Ok(p) => p,
            Err(e) => return StartReply::Refused(e),
        };
        let req_id = req.run_id.clone();
        let (run, started) = self.spawn(req, prepared);
        self.await_start(&req_id, run, &started)
    }

    /// The run's own thread ([`host_run`]), and where it says whether its agents started.
    fn spawn(&self, req: StartRequest, prepared: Prepared) -> (HostRun, mpsc::Receiver<Started>) {
        let stop = Arc::new(AtomicBool::new(false));
        let pids = Arc::new(Mutex::new(Vec::new()));
        let (started_tx, started_rx) = mpsc::channel();
        let (session, opts) = (self.session.clone(), self.opts.clone());
        let (stop_, pids_) = (stop.clone(), pids.clone());
        let name = self.file.names()[self.me as usize].clone();
        let thread = std::thread::spawn(move || {
            let run_id = req.run_id.clone();
            let ctx = HostContext {
                session: &session,
                name: &name,
                opts: &opts,
                stop: &stop_,
                pids: &pids_,
            };
            if let Err(e) = host_run(ctx, req, prepared, started_tx) {
                tracing::error!(run = %run_id, "{}", protocol::error::chain(&e));
            }
        });
        (HostRun { stop, pids, thread }, started_rx)
    }

    /// Waits up to 30 s for the run's agents to start: the run kept, or why it did not start.
    fn await_start(
        &self,
        req_id: &str,
        run: HostRun,
        started: &mpsc::Receiver<Started>,
    ) -> StartReply {
        let runs = || self.runs.lock().unwrap_or_else(|e| e.into_inner());
        match started.recv_timeout(Duration::from_secs(30)) {
            Ok(Ok((run_id, started))) => {
                runs().insert(run_id, run);
                StartReply::Started(started)
            }
            Ok(Err(e)) => {
                let _ = run.thread.join();
                StartReply::Refused(e)
            }
            Err(_) => {
                // Stopped, and joined by the next reap.
                run.stop.store(true, Ordering::SeqCst);
                runs().insert(format!("{req_id}-late"), run);
                StartReply::Refused("the run did not start within 30 s".into())
            }
        }
    }
}

/// The answer to a request that needs no new run: a repeated one (its answer was lost;
/// the run goes on), or one of another protocol or for another host.
fn answered(
    runs: &Mutex<BTreeMap<String, HostRun>>,
    me: u32,
    req: &StartRequest,
) -> Option<StartReply> {
    let runs = runs.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(r) = runs.get(&req.run_id) {
        let pids = r.pids.lock().unwrap_or_else(|e| e.into_inner()).clone();
        return Some(StartReply::Started(pids));
    }
    if req.protocol_version != shm::PROTOCOL_VERSION {
        return Some(StartReply::Refused(format!(
            "the world's host speaks protocol version {}, this host {}",
            req.protocol_version,
            shm::PROTOCOL_VERSION
        )));
    }
    if req.host != me {
        return Some(StartReply::Refused(format!(
            "the request is for host index {}, this is host {} of its hosts file",
            req.host, me
        )));
    }
    None
}

/// A run's id and its agents (robot, pid), once started; why not otherwise.
pub(super) type Started = Result<(String, Vec<(u32, u32)>), String>;

/// What a host checked and wrote before starting a run's agents.
pub(super) struct Prepared {
    pub(super) run: RunId,
    pub(super) scenario: Scenario,
    pub(super) scenario_file: PathBuf,
    pub(super) dir: PathBuf,
}

pub(super) fn prepare(
    file: &HostsFile,
    me: u32,
    opts: &HostOptions,
    req: &StartRequest,
) -> Result<Prepared, String> {
    let run = RunId::new(&req.run_id).map_err(|e| e.to_string())?;
    let dir = opts.dir.join(run.as_str());
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let scenario_file = dir.join("scenario.toml");
    std::fs::write(&scenario_file, &req.scenario)
        .map_err(|e| format!("writing {}: {e}", scenario_file.display()))?;
    let scenario = protocol::ScenarioArgs::file(&scenario_file)
        .build()
        .map_err(|e| format!("the scenario: {e}"))?;
    let plan = file.plan(scenario.robots).map_err(|e| e.to_string())?;
    let mine: Vec<u32> = plan.robots_of(me).iter().map(|&r| r as u32).collect();
    if mine != req.robots {
        return Err(format!(
            "the world's host asks for robots {:?}, this host's hosts file gives it {mine:?}: the files differ",
            req.robots
        ));
    }
    if run.live_nodes() > 0 {
        return Err(format!("run id {} is in use on this host", run.as_str()));
    }
    run.remove_leftovers();
    Ok(Prepared {
        run,
        scenario,
        scenario_file,
        dir,
    })
}

/// What a host's run works with, besides its request.
#[derive(Clone, Copy)]
pub(super) struct HostContext<'a> {
    pub session: &'a zenoh::Session,
    /// This host's name in the hosts file.
    pub name: &'a str,
    pub opts: &'a HostOptions,
    /// Set to stop the run's agents here.
    pub stop: &'a AtomicBool,
    /// (robot, pid) of the agents running here.
    pub pids: &'a Mutex<Vec<(u32, u32)>>,
}

/// One run on a host: its agents, the two relays, and the reports.
pub(super) fn host_run(
    ctx: HostContext,
    req: StartRequest,
    p: Prepared,
    started: mpsc::Sender<Started>,
) -> Result<(), BridgeError> {
    let n = p.scenario.robots;
    let run = &p.run;
    // The agents look for their world's registry entry when it is silent: here, this host's
    // bridge stands for the world.
    let entry = RunEntry::for_this_world(run, req.mode.as_str(), n, None, p.scenario.hash());
    entry.register().map_err(|e| BridgeError::Io {
        what: "registering the run".into(),
        source: e,
    })?;
    let result = relay_and_supervise(ctx, &req, &p, &started);
    if let Err(e) = &result {
        let _ = started.send(Err(protocol::error::chain(e)));
    }
    RunEntry::unregister(run.as_str());
    run.remove_leftovers();
    result
}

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

#[cfg(test)]
mod tests {
    use super::*;

    fn request(host: u32) -> StartRequest {
        StartRequest {
            protocol_version: shm::PROTOCOL_VERSION,
            run_id: "r-tunable".into(),
            mode: Mode::Tunable,
            scenario: String::new(),
            host,
            robots: vec![1],
            near_words: 0,
            restart: protocol::hosts::RestartPolicy::Never,
            max_restarts: 0,
            agent_args: vec![],
        }
    }

    #[test]
    fn a_repeated_request_gets_the_running_agents_and_a_foreign_one_is_refused() {
        let runs: Mutex<BTreeMap<String, HostRun>> = Default::default();
        assert_eq!(
            answered(&runs, 1, &request(1)),
            None,
            "a new run for host 1"
        );
        let refused = |reply| match reply {
            Some(StartReply::Refused(why)) => why,
            other => panic!("{other:?}"),
        };
        let why = refused(answered(&runs, 2, &request(1)));
        assert!(why.contains("for host index 1, this is host 2"), "{why}");
        let old = StartRequest {
            protocol_version: 0,
            ..request(1)
        };
        let why = refused(answered(&runs, 1, &old));
        assert!(why.contains("speaks protocol version 0"), "{why}");
        let run = HostRun {
            stop: Default::default(),
            pids: Arc::new(Mutex::new(vec![(1, 4242)])),
            thread: std::thread::spawn(|| {}),
        };
        runs.lock().unwrap().insert("r-tunable".into(), run);
        assert_eq!(
            answered(&runs, 1, &request(1)),
            Some(StartReply::Started(vec![(1, 4242)])),
            "the answer that was lost, again"
        );
    }
}
