//! Live tuning from Foxglove (`launch run --view` in `--sync paced|realtime`): the run's
//! tunable parameters through the parameters capability. A change is checked as a `--set` of
//! the same fields would be, then asked of every mode's world (`<run>-<mode>/world/tune`),
//! which puts it in effect at a tick of its choosing and announces it in its snapshots; the
//! clients see the values once a world reports them in effect.

use foxglove::WebSocketServerHandle;
use foxglove::websocket::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder, Status,
};
use protocol::tuning::{self, Tunable, Tuning, TuningError};
use protocol::{Mode, Scenario};
use std::sync::{Arc, Mutex, PoisonError};

/// The tuning an operator wants, numbered: 0 is the scenario's own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wanted {
    pub seq: u64,
    pub tuning: Tuning,
}

/// The run's live tuning, shared by the server's parameter handler and the follower threads.
pub struct LiveTuning {
    base: Scenario,
    wanted: Mutex<Wanted>,
    /// The server, to tell every client of a change once it is in effect.
    server: Mutex<Option<Arc<WebSocketServerHandle>>>,
}

impl LiveTuning {
    /// The live tuning of a run of `base` (resolved), starting from its own values.
    pub fn new(base: &Scenario) -> Arc<Self> {
        Arc::new(Self {
            base: base.clone(),
            wanted: Mutex::new(Wanted {
                seq: 0,
                tuning: Tuning::of(base),
            }),
            server: Mutex::new(None),
        })
    }

    pub(super) fn attach(&self, server: Arc<WebSocketServerHandle>) {
        *self.server.lock().unwrap_or_else(PoisonError::into_inner) = Some(server);
    }

    pub(super) fn detach(&self) {
        self.server
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
    }

    /// The tuning wanted now.
    pub fn wanted(&self) -> Wanted {
        *self.wanted.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Checks `parameters` over the tuning wanted so far and makes the result the one wanted.
    pub fn set(&self, parameters: &[Parameter]) -> Result<Wanted, TuningError> {
        let changes = parameters
            .iter()
            .map(change)
            .collect::<Result<Vec<_>, _>>()?;
        let mut wanted = self.wanted.lock().unwrap_or_else(PoisonError::into_inner);
        let mut base = self.base.clone();
        wanted.tuning.apply_to(&mut base);
        let next = tuning::retune(&base, &changes)?;
        if next != wanted.tuning {
            *wanted = Wanted {
                seq: wanted.seq + 1,
                tuning: next,
            };
        }
        Ok(*wanted)
    }

    /// Mode `mode`'s world put `now` in effect at `tick`, in place of `before`: says so, and
    /// shows every client the values.
    pub fn in_effect(&self, mode: Mode, tick: u64, before: &Tuning, now: &Tuning) {
        let changes: Vec<String> = now
            .changes_from(before)
            .iter()
            .map(|c| format!("{} {} -> {}", c.parameter, c.from, c.to))
            .collect();
        eprintln!("tuning: {mode} from tick {tick}: {}", changes.join(", "));
        if let Some(server) = &*self.server.lock().unwrap_or_else(PoisonError::into_inner) {
            server.publish_parameter_values(parameters(now, &[]));
        }
    }
}

/// One requested parameter as a change of the tuning.
fn change(p: &Parameter) -> Result<(Tunable, f64), TuningError> {
    let name: Tunable = p.name.parse()?;
    match &p.value {
        Some(ParameterValue::Float64(v)) => Ok((name, *v)),
        Some(ParameterValue::Integer(v)) => Ok((name, *v as f64)),
        Some(ParameterValue::String(v)) => Err(not_a_number(
            name,
            format!("'{}'", protocol::error::shown(v)),
        )),
        Some(ParameterValue::Bool(v)) => Err(not_a_number(name, v.to_string())),
        Some(other) => Err(not_a_number(
            name,
            protocol::error::shown(&format!("{other:?}")),
        )),
        None => Err(not_a_number(name, "nothing".into())),
    }
}

fn not_a_number(name: Tunable, value: String) -> TuningError {
    TuningError::NotANumber { name, value }
}

/// The named parameters of `t` (all of them when `names` is empty); unknown names are left out.
fn parameters(t: &Tuning, names: &[String]) -> Vec<Parameter> {
    Tunable::ALL
        .into_iter()
        .filter(|p| names.is_empty() || names.iter().any(|n| n == p.name()))
        .map(|p| Parameter::float64(p.name(), p.get(t)))
        .collect()
}

impl ParameterHandler for LiveTuning {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        responder.respond(parameters(&self.wanted().tuning, &names));
    }

    fn set(
        &self,
        _client: AnyClient,
        requested: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let names: Vec<String> = requested.iter().map(|p| p.name.clone()).collect();
        let wanted = match self.set(&requested) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("tuning: refused: {e}");
                if let Some(server) = &*self.server.lock().unwrap_or_else(PoisonError::into_inner) {
                    server.publish_status(Status::error(format!("tuning refused: {e}")));
                }
                self.wanted()
            }
        };
        responder.respond(parameters(&wanted.tuning, &names));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_is_checked_over_the_changes_before_it() {
        let live = LiveTuning::new(&Scenario::default());
        assert_eq!(live.wanted().seq, 0);
        let w = live.set(&[Parameter::float64("alpha_max", 200.0)]).unwrap();
        assert_eq!((w.seq, w.tuning.alpha_max), (1, 200.0));
        // alpha_0 = 150 is within the bounds changed before.
        let w = live.set(&[Parameter::integer("alpha_0", 150)]).unwrap();
        assert_eq!((w.seq, w.tuning.alpha_0), (2, 150.0));
        // The same values again are no new request.
        assert_eq!(
            live.set(&[Parameter::integer("alpha_0", 150)]).unwrap().seq,
            2
        );
        let e = live
            .set(&[Parameter::float64("alpha_0", 500.0)])
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "alpha_0 = 500 must lie in [alpha_min, alpha_max] = [0.0001, 200]"
        );
        let e = live.set(&[Parameter::float64("robots", 3.0)]).unwrap_err();
        assert!(
            e.to_string().starts_with("'robots' cannot be changed"),
            "{e}"
        );
        let e = live
            .set(&[Parameter::string("kappa_d", "stiff")])
            .unwrap_err();
        assert_eq!(e.to_string(), "kappa_d = 'stiff' is not a number");
        assert_eq!(
            live.wanted().seq,
            2,
            "a refused change leaves the wanted tuning"
        );
    }

    #[test]
    fn parameters_are_named_as_the_scenario_fields() {
        let t = Tuning::of(&Scenario::default());
        let all = parameters(&t, &[]);
        assert_eq!(all.len(), Tunable::ALL.len());
        let some = parameters(&t, &["kappa_d".into(), "nope".into()]);
        assert_eq!(some, vec![Parameter::float64("kappa_d", t.kappa_d)]);
    }
}
