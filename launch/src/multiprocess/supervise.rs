//! Watching a mode's processes: agents that fail during the run (restarted by the policy), a
//! world that fails, and every agent's own exit after the world's end.

use super::*;

/// Supervises a mode until its world exits: an agent that fails during the run is an event,
/// and restarted if the policy allows; the run goes on without it meanwhile.
pub(super) fn supervise(
    procs: &mut ModeProcesses,
    bridge: &mut Option<crate::hosts::WorldBridge>,
    spawn_agent: impl Fn(usize) -> Result<Child, LaunchError>,
) -> Result<(ExitStatus, Vec<FaultEvent>), LaunchError> {
    let mut events: Vec<FaultEvent> = Vec::new();
    loop {
        if bridge.as_ref().is_some_and(|b| b.failed()) {
            let error = bridge.take().map(|b| b.finish(Duration::ZERO));
            return Err(match error {
                Some(Err(e)) => e.into(),
                _ => LaunchError::Remote("the bridge to the other hosts stopped".into()),
            });
        }
        if let Some(s) = procs
            .world
            .try_wait()
            .map_err(io("waiting for the world"))?
        {
            return Ok((s, events));
        }
        procs.agents.poll(
            |_, s| s.success() || interrupted(),
            &spawn_agent,
            |seen| {
                events.push(match seen {
                    Seen::Exited { robot, pid, status } => {
                        unregister(&[pid]);
                        tracing::warn!(robot, pid, %status, "agent exited during the run");
                        launcher_event(FaultKind::Exited, robot, format!("pid {pid}: {status}"))
                    }
                    Seen::Restarted {
                        robot,
                        pid,
                        restart,
                        max,
                    } => {
                        register(pid);
                        launcher_event(
                            FaultKind::Restarted,
                            robot,
                            format!("pid {pid} (restart {restart} of at most {max})"),
                        )
                    }
                });
                Ok::<(), LaunchError>(())
            },
        )?;
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A world that failed; agents notice a dead world by themselves (after --world-timeout), and
/// the error says whether they did.
pub(super) fn world_failed(
    ctx: &ModeContext,
    procs: &mut ModeProcesses,
    local: usize,
    status: ExitStatus,
) -> LaunchError {
    let lost = Instant::now();
    let deadline = lost + Duration::from_secs(6);
    let gone = procs.agents.exited_count();
    let mut on_their_own = 0;
    for (_, a) in procs.agents.running() {
        if wait_until(a, deadline).ok().flatten().is_some() {
            on_their_own += 1;
        }
    }
    let alive = local - on_their_own - gone;
    LaunchError::WorldFailed {
        mode: ctx.mode.as_str().to_string(),
        status,
        tail: tail(&ctx.world_log),
        agents: if alive == 0 {
            format!(
                "its agents exited by themselves within {:.1} s",
                lost.elapsed().as_secs_f64()
            )
        } else {
            format!("{alive} agent(s) did not exit within 6 s and were killed")
        },
    }
}

/// After the world's end, every agent exits by itself, successfully, within a grace period.
pub(super) fn wait_for_agents(
    ctx: &ModeContext,
    procs: &mut ModeProcesses,
) -> Result<(), LaunchError> {
    let grace = Duration::from_secs(10);
    let deadline = Instant::now() + grace;
    let mode_name = ctx.mode.as_str();
    for (i, a) in procs.agents.running() {
        match wait_until(a, deadline).map_err(io(format!("waiting for agent {i}")))? {
            Some(s) if s.success() => {}
            Some(s) => {
                return Err(LaunchError::Process {
                    what: format!("agent {i} of {mode_name}"),
                    status: s,
                    tail: tail(&ctx.agents_log),
                });
            }
            None => {
                return Err(LaunchError::Hung {
                    what: format!("agent {i} of {mode_name}"),
                    secs: grace.as_secs(),
                });
            }
        }
    }
    Ok(())
}

fn launcher_event(kind: FaultKind, robot: usize, detail: String) -> FaultEvent {
    FaultEvent {
        kind,
        robot,
        tick: None,
        t: None,
        unix_ms: world::unix_ms(),
        detail,
    }
}

/// Adds what the launcher saw to the world's fault events, in time order.
pub(super) fn merge(outcome: &mut ModeOutcome, events: Vec<FaultEvent>) {
    let all = &mut outcome.summary.faults.events;
    all.extend(events);
    all.sort_by_key(|e| e.unix_ms);
}
