//! A mode's bridge to the other hosts of a hosts file: started with every host's start
//! request, and finished with their reports.

use super::*;

/// The other hosts' reports of the mode, once their agents are done.
pub(super) fn finish_bridge(
    bridge: crate::hosts::WorldBridge,
    mode: Mode,
) -> Result<Vec<FaultEvent>, LaunchError> {
    let (reported, failed) = bridge.finish(Duration::from_secs(10))?;
    if !failed.is_empty() {
        return Err(LaunchError::Remote(format!(
            "{mode}: {}",
            failed.join("; ")
        )));
    }
    Ok(reported
        .into_iter()
        .map(|e| FaultEvent {
            kind: match e.kind {
                HostEventKind::Exited => FaultKind::Exited,
                HostEventKind::Restarted => FaultKind::Restarted,
            },
            robot: e.robot as usize,
            tick: None,
            t: None,
            unix_ms: e.unix_ms,
            detail: e.detail,
        })
        .collect())
}

/// Starts the bridge of one mode and asks every other host to start its agents.
pub(super) fn start_bridge(
    hosts: &crate::hosts::HostsRun,
    run: &RunId,
    scenario_file: &Path,
    mode: Mode,
    opts: &ProcessOptions,
) -> Result<crate::hosts::WorldBridge, LaunchError> {
    let text = std::fs::read_to_string(scenario_file)
        .map_err(io(format!("reading {}", scenario_file.display())))?;
    let scenario = protocol::ScenarioArgs::file(scenario_file)
        .build()
        .map_err(|e| LaunchError::Remote(format!("the scenario: {e}")))?;
    let near_words = world::World::new(&scenario, mode)
        .map_err(|e| LaunchError::Remote(format!("the scenario: {e}")))?
        .near()
        .word_count() as u32;
    let request = |host: u32| protocol::hosts::StartRequest {
        near_words,
        protocol_version: protocol::shm::PROTOCOL_VERSION,
        run_id: run.as_str().to_string(),
        mode,
        scenario: text.clone(),
        host,
        robots: hosts
            .plan
            .robots_of(host)
            .into_iter()
            .map(|r| r as u32)
            .collect(),
        restart: opts.restart,
        max_restarts: opts.max_restarts,
        agent_args: opts
            .agent_args
            .iter()
            .filter(|(r, _)| hosts.plan.host_of.get(*r) == Some(&host))
            .map(|(r, a)| (*r as u32, a.clone()))
            .collect(),
    };
    let startup = Duration::from_secs_f64(opts.startup_timeout.max(1.0));
    Ok(crate::hosts::WorldBridge::start(
        hosts, run, &scenario, mode, request, startup,
    )?)
}
