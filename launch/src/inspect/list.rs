//! `topics list` and `nodes list`: the services of a live run with their ports and rates, and
//! its nodes.

use super::*;

/// One row of `topics list`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ServiceRow {
    pub run: String,
    pub service: String,
    pub pattern: &'static str,
    pub message_type: String,
    pub publishers: usize,
    pub subscribers: usize,
    pub rate_hz: Option<f64>,
}

/// Every service of a live run, with its rate measured over `window`.
pub fn list_services(insp: &Inspector, window: Duration) -> Result<Vec<ServiceRow>, InspectError> {
    let [state, alpha, input] = rates(insp, window)?;
    let s = &insp.services;
    // (publishers, subscribers) of a publish-subscribe service, read once the taps that
    // measured the rates are gone: every port counted is the run's.
    macro_rules! ports {
        ($d:expr) => {{
            let d = $d;
            (d.number_of_publishers(), d.number_of_subscribers())
        }};
    }
    let mut rows = vec![
        insp.row(
            shm::STATE,
            STATE_TYPE,
            ports!(s.state.dynamic_config()),
            Some(state),
        ),
        insp.row(
            shm::ALPHA,
            ALPHA_TYPE,
            ports!(s.alpha.dynamic_config()),
            Some(alpha),
        ),
        insp.row(
            shm::NEAR,
            NEAR_TYPE,
            ports!(s.near()?.dynamic_config()),
            None,
        ),
    ];
    // The input groups agent/input/<g> as one row.
    let inputs = s.inputs().fold((0, 0), |(p, q), (_, g)| {
        let (gp, gq) = ports!(g.dynamic_config());
        (p + gp, q + gq)
    });
    rows.push(insp.row(shm::INPUT, "swarm::Uplink", inputs, Some(input)));
    // world/view exists only while the run is viewed (`--view`).
    if let Ok(view) = shm::view_service(&insp.node, &insp.run, false) {
        rows.push(insp.row(shm::VIEW, VIEW_TYPE, ports!(view.dynamic_config()), None));
    }
    let d = s.state_event()?.dynamic_config();
    rows.push(ServiceRow {
        pattern: "event",
        message_type: "-".into(),
        ..insp.row(
            shm::STATE,
            "",
            (d.number_of_notifiers(), d.number_of_listeners()),
            None,
        )
    });
    Ok(rows)
}

const STATE_TYPE: &str = "swarm::SnapshotHeader + [swarm::SnapshotEntry]";
const ALPHA_TYPE: &str = "swarm::AlphaHeader + [swarm::ScaleBroadcast]";
const NEAR_TYPE: &str = "swarm::NearHeader + [u32]";
const VIEW_TYPE: &str = "swarm::ViewHeader + [swarm::ViewEntry]";

/// Samples per second of the snapshot, the α relay and the inputs, counted over `window`
/// (or until the run ends) by subscribers of this inspector's that are gone once it returns.
fn rates(insp: &Inspector, window: Duration) -> Result<[f64; 3], InspectError> {
    let taps: Vec<Tap> = [Topic::State, Topic::Alpha, Topic::Input]
        .into_iter()
        .map(|t| Tap::new(insp, t, None))
        .collect::<Result<_, _>>()?;
    let mut counts = [0usize; 3];
    let started = Instant::now();
    while started.elapsed() < window {
        let seen = insp.bell.tick();
        for (c, t) in counts.iter_mut().zip(&taps) {
            *c += t.drain()?.len();
        }
        if !insp.wait_tick(seen, window.saturating_sub(started.elapsed())) {
            break;
        }
    }
    let secs = started.elapsed().as_secs_f64();
    Ok(counts.map(|n| n as f64 / secs))
}

impl Inspector {
    /// A publish-subscribe row of this run's service `svc`: (publishers, subscribers) and
    /// its rate, where measured.
    fn row(
        &self,
        svc: &str,
        ty: &str,
        (publishers, subscribers): (usize, usize),
        rate_hz: Option<f64>,
    ) -> ServiceRow {
        ServiceRow {
            run: self.entry.run_id.clone(),
            service: format!("{}/{svc}", self.entry.run_id),
            pattern: "publish-subscribe",
            message_type: ty.to_string(),
            publishers,
            subscribers,
            rate_hz,
        }
    }
}

/// One node of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeRow {
    pub run: String,
    pub name: String,
    pub pid: Option<u32>,
    pub state: &'static str,
}

/// The nodes of a run, alive or dead (inspectors excluded).
pub fn list_nodes(entry: &RunEntry) -> Result<Vec<NodeRow>, InspectError> {
    let run = entry.run()?;
    let cfg = run.config(false)?;
    let mut rows = Vec::new();
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        let (st, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) => ("inaccessible", None),
            NodeState::Undefined(_) => ("undefined", None),
        };
        let name = details
            .as_ref()
            .map_or(String::from("?"), |d| d.name().as_str().to_string());
        if !name.starts_with("inspector-") {
            rows.push(NodeRow {
                run: entry.run_id.clone(),
                name,
                pid: details.as_ref().map(|d| d.process_id().value() as u32),
                state: st,
            });
        }
        CallbackProgression::Continue
    });
    rows.sort_by_key(|r| {
        let idx = r
            .name
            .strip_prefix("agent-")
            .and_then(|i| i.parse::<usize>().ok());
        (idx.is_some(), idx, r.name.clone())
    });
    Ok(rows)
}
