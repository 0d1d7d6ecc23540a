//! The side of a host that runs some of a run's robots (`launch host`): it waits for the
//! world's host, starts and supervises its agents, and reports them.

use super::*;

mod run;
use run::relay_and_supervise;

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
