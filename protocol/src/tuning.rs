//! Live tuning: the parameters an operator may change while a paced or real-time run goes, the
//! set of them in effect (carried by every snapshot), and one change as a run records it.

use crate::Scenario;
use crate::error::shown;
use crate::scenario::{ScenarioBuilder, ScenarioError};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The live-tunable parameters in effect at a tick (the scenario's fields of the same names).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("swarm::Tuning")]
pub struct Tuning {
    /// κ_d, the desired stiffness presented to the environment.
    pub kappa_d: f64,
    /// Δ, the displacement magnitude of the stiffness objective.
    pub delta: f64,
    /// α_0, the nominal coupling scale.
    pub alpha_0: f64,
    /// α_m, the lower bound of the coupling scale.
    pub alpha_min: f64,
    /// α_M, the upper bound of the coupling scale.
    pub alpha_max: f64,
    /// f_c, the x component of F^c.
    pub f_c: f64,
    /// Upper bound of a tank's level, J.
    pub tank_max: f64,
    /// Fraction of the local damping's dissipated power that flows into the tank.
    pub tank_fill: f64,
}

/// One live-tunable parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tunable {
    KappaD,
    Delta,
    Alpha0,
    AlphaMin,
    AlphaMax,
    FC,
    TankMax,
    TankFill,
}

impl Tunable {
    pub const ALL: [Tunable; 8] = [
        Tunable::KappaD,
        Tunable::Delta,
        Tunable::Alpha0,
        Tunable::AlphaMin,
        Tunable::AlphaMax,
        Tunable::FC,
        Tunable::TankMax,
        Tunable::TankFill,
    ];

    /// The scenario field's name.
    pub fn name(self) -> &'static str {
        match self {
            Tunable::KappaD => "kappa_d",
            Tunable::Delta => "delta",
            Tunable::Alpha0 => "alpha_0",
            Tunable::AlphaMin => "alpha_min",
            Tunable::AlphaMax => "alpha_max",
            Tunable::FC => "f_c",
            Tunable::TankMax => "tank_max",
            Tunable::TankFill => "tank_fill",
        }
    }

    pub fn get(self, t: &Tuning) -> f64 {
        match self {
            Tunable::KappaD => t.kappa_d,
            Tunable::Delta => t.delta,
            Tunable::Alpha0 => t.alpha_0,
            Tunable::AlphaMin => t.alpha_min,
            Tunable::AlphaMax => t.alpha_max,
            Tunable::FC => t.f_c,
            Tunable::TankMax => t.tank_max,
            Tunable::TankFill => t.tank_fill,
        }
    }

    pub fn set(self, t: &mut Tuning, value: f64) {
        let field = match self {
            Tunable::KappaD => &mut t.kappa_d,
            Tunable::Delta => &mut t.delta,
            Tunable::Alpha0 => &mut t.alpha_0,
            Tunable::AlphaMin => &mut t.alpha_min,
            Tunable::AlphaMax => &mut t.alpha_max,
            Tunable::FC => &mut t.f_c,
            Tunable::TankMax => &mut t.tank_max,
            Tunable::TankFill => &mut t.tank_fill,
        };
        *field = value;
    }
}

impl fmt::Display for Tunable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Tunable {
    type Err = TuningError;
    fn from_str(s: &str) -> Result<Self, TuningError> {
        Tunable::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| TuningError::NotTunable(s.to_string()))
    }
}

/// A change an operator asked for that cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuningError {
    #[error("'{}' cannot be changed while a run goes (live: {names})", shown(.0), names = names())]
    NotTunable(String),
    #[error("{name} = {value} is not a number")]
    NotANumber { name: Tunable, value: String },
    #[error(transparent)]
    Invalid(#[from] ScenarioError),
}

fn names() -> String {
    Tunable::ALL.map(Tunable::name).join(", ")
}

impl Tuning {
    /// The tunable parameters of a scenario.
    pub fn of(s: &Scenario) -> Self {
        Self {
            kappa_d: s.kappa_d,
            delta: s.delta,
            alpha_0: s.alpha_0,
            alpha_min: s.alpha_min,
            alpha_max: s.alpha_max,
            f_c: s.f_c,
            tank_max: s.tank_max,
            tank_fill: s.tank_fill,
        }
    }

    /// Writes these values into a scenario's fields.
    pub fn apply_to(&self, s: &mut Scenario) {
        s.kappa_d = self.kappa_d;
        s.delta = self.delta;
        s.alpha_0 = self.alpha_0;
        s.alpha_min = self.alpha_min;
        s.alpha_max = self.alpha_max;
        s.f_c = self.f_c;
        s.tank_max = self.tank_max;
        s.tank_fill = self.tank_fill;
    }

    /// The parameters that differ from `before`, with their old and new values.
    pub fn changes_from(&self, before: &Tuning) -> Vec<ParameterChange> {
        Tunable::ALL
            .into_iter()
            .filter(|p| p.get(self).to_bits() != p.get(before).to_bits())
            .map(|p| ParameterChange {
                parameter: p,
                from: p.get(before),
                to: p.get(self),
            })
            .collect()
    }
}

/// The tuning of `base` with `changes` applied, validated as `--set` overrides of the same
/// fields would be on a scenario whose other fields are `base`'s.
pub fn retune(base: &Scenario, changes: &[(Tunable, f64)]) -> Result<Tuning, TuningError> {
    let mut builder = ScenarioBuilder::from_scenario(base)?;
    for &(p, value) in changes {
        builder = builder.set_value(p.name(), toml::Value::Float(value), " (live change)")?;
    }
    Ok(Tuning::of(&builder.build()?))
}

/// One parameter's change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParameterChange {
    pub parameter: Tunable,
    pub from: f64,
    pub to: f64,
}

/// A change of the tuning as a run applied it: from `tick` on, `tuning` is in effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Retuned {
    pub tick: u64,
    pub tuning: Tuning,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tunable_is_a_scenario_field_read_and_written_by_name() {
        let s = Scenario::default();
        let mut t = Tuning::of(&s);
        for (k, p) in Tunable::ALL.into_iter().enumerate() {
            assert!(Scenario::is_field(p.name()), "{p}");
            assert_eq!(p.name().parse::<Tunable>().unwrap(), p);
            p.set(&mut t, 100.0 + k as f64);
            assert_eq!(p.get(&t), 100.0 + k as f64);
        }
        let mut s2 = s.clone();
        t.apply_to(&mut s2);
        assert_eq!(Tuning::of(&s2), t);
        assert_eq!(t.changes_from(&Tuning::of(&s)).len(), 8);
    }

    #[test]
    fn a_change_is_validated_as_a_set_would_be() {
        let s = Scenario::default();
        let t = retune(&s, &[(Tunable::KappaD, 2.5)]).unwrap();
        assert_eq!(t.kappa_d, 2.5);
        let changes = t.changes_from(&Tuning::of(&s));
        assert_eq!(changes.len(), 1);
        assert_eq!((changes[0].from, changes[0].to), (s.kappa_d, 2.5));
        let e = retune(&s, &[(Tunable::Alpha0, 101.0)]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "alpha_0 = 101 must lie in [alpha_min, alpha_max] = [0.0001, 100]"
        );
        // Both bounds at once are checked together, as several --set are.
        let t = retune(&s, &[(Tunable::AlphaMax, 200.0), (Tunable::Alpha0, 150.0)]).unwrap();
        assert_eq!((t.alpha_0, t.alpha_max), (150.0, 200.0));
        let e = "\u{1b}[2J".parse::<Tunable>().unwrap_err().to_string();
        assert!(e.starts_with("'\\u{1b}[2J' cannot be changed"), "{e}");
        let e = "a"
            .repeat(100_000)
            .parse::<Tunable>()
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("'{}… (100000 characters)' cannot", "a".repeat(40))),
            "{e}"
        );
        let e = "robots".parse::<Tunable>().unwrap_err().to_string();
        assert!(
            e.starts_with("'robots' cannot be changed while a run goes (live: kappa_d"),
            "{e}"
        );
    }
}
