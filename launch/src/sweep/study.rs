//! A study: the base scenario, the swept axes and the modes, from the command line or a TOML
//! study file; and its cases, the Cartesian product of the axes, each validated before any
//! runs.

use super::SweepError;
use protocol::{Mode, Scenario, ScenarioOptions};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One swept scenario field and its values, as `--set` would read each.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Axis {
    pub field: String,
    pub values: Vec<String>,
}

impl Axis {
    /// `FIELD=V1,V2,...`; a value in brackets (`obstacle=[80,0,0],[90,0,0]`) keeps its commas,
    /// and `A-B` of whole numbers is every number from A to B (`seed=1-20`).
    pub fn parse(assignment: &str) -> Result<Self, SweepError> {
        let (field, list) = assignment
            .split_once('=')
            .ok_or_else(|| SweepError::Axis(assignment.to_string()))?;
        let (field, list) = (field.trim(), list.trim());
        if field.is_empty() || list.is_empty() {
            return Err(SweepError::Axis(assignment.to_string()));
        }
        let mut values = Vec::new();
        for v in split_top_level(list) {
            let room = MAX_CASES - values.len();
            values.extend(expand_range(field, v, room)?);
        }
        Ok(Self {
            field: field.to_string(),
            values,
        })
    }

    /// This axis as `--set` arguments, one per value.
    pub fn assignments(&self) -> impl Iterator<Item = String> + '_ {
        self.values.iter().map(|v| format!("{}={v}", self.field))
    }
}

/// The list's items at bracket depth 0, trimmed.
fn split_top_level(list: &str) -> Vec<&str> {
    let (mut out, mut depth, mut start) = (Vec::new(), 0i32, 0);
    for (i, c) in list.char_indices() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth == 0 => {
                out.push(list[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(list[start..].trim());
    out
}

/// The most cases a study may have: each takes about 2.3 kB before any runs.
pub const MAX_CASES: usize = 1_000_000;

/// "3-6" is 3, 4, 5, 6; anything else is itself. A range of whole numbers that goes
/// backwards ("6-3") is refused, with its ends, and so is one of more than `room` values.
fn expand_range(field: &str, v: &str, room: usize) -> Result<Vec<String>, SweepError> {
    let too_many = || SweepError::TooManyValues {
        field: field.to_string(),
        values: v.to_string(),
    };
    if let Some((a, b)) = v.split_once('-')
        && let (Ok(a), Ok(b)) = (a.parse::<u64>(), b.parse::<u64>())
    {
        if a > b {
            return Err(SweepError::Backwards {
                field: field.to_string(),
                from: a,
                to: b,
            });
        }
        if b - a >= room as u64 {
            return Err(too_many());
        }
        return Ok((a..=b).map(|k| k.to_string()).collect());
    }
    if room == 0 {
        return Err(too_many());
    }
    Ok(vec![v.to_string()])
}

/// What every case starts from: a preset, a scenario file, fixed overrides and the duration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Base {
    pub preset: String,
    pub scenario: Option<PathBuf>,
    pub sets: Vec<String>,
    pub duration: Option<f64>,
}

impl Base {
    fn args(&self, extra: &[String]) -> ScenarioOptions {
        ScenarioOptions {
            preset: self.preset.clone(),
            scenario: self.scenario.clone(),
            sets: self.sets.iter().chain(extra).cloned().collect(),
            duration: self.duration,
            ..ScenarioOptions::default()
        }
    }

    /// The base scenario, resolved, with no axis applied.
    pub fn scenario(&self) -> Result<Scenario, SweepError> {
        self.args(&[])
            .build()
            .map_err(|e| SweepError::Base(e.to_string()))
    }
}

/// A study: its base, its axes (in order; the seed axis last when it is one), its modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Study {
    pub base: Base,
    pub axes: Vec<Axis>,
    pub modes: Vec<Mode>,
}

/// One case of a study: a value of every axis, and the scenario they make.
#[derive(Debug, Clone)]
pub struct Case {
    /// Its place in the study's order.
    pub index: usize,
    /// (field, value) for every axis.
    pub values: Vec<(String, String)>,
    pub scenario: Scenario,
}

impl Case {
    /// The scenario's hash: with the mode, what names a row done (to resume).
    pub fn key(&self) -> u64 {
        self.scenario.hash()
    }
}

impl Study {
    /// Every case, in order (the last axis varying fastest), each scenario built and checked
    /// as `launch run` checks it: the first that fails names its axis and value.
    pub fn cases(&self) -> Result<Vec<Case>, SweepError> {
        if self.modes.is_empty() {
            return Err(SweepError::NoModes);
        }
        self.base.scenario()?;
        for a in &self.axes {
            if a.values.is_empty() {
                return Err(SweepError::Axis(a.field.clone()));
            }
        }
        let total = self.size()?;
        let mut cases = Vec::with_capacity(total);
        for index in 0..total {
            let mut rest = index;
            let mut values = vec![(String::new(), String::new()); self.axes.len()];
            for (k, a) in self.axes.iter().enumerate().rev() {
                values[k] = (a.field.clone(), a.values[rest % a.values.len()].clone());
                rest /= a.values.len();
            }
            let sets: Vec<String> = values.iter().map(|(f, v)| format!("{f}={v}")).collect();
            let scenario = self
                .base
                .args(&sets)
                .build()
                .map_err(|e| SweepError::Case {
                    case: sets.join(" "),
                    reason: e.to_string(),
                })?;
            cases.push(Case {
                index,
                values,
                scenario,
            });
        }
        Ok(cases)
    }

    /// The number of cases, the product of the axes' lengths, if it is at most `MAX_CASES`.
    pub fn size(&self) -> Result<usize, SweepError> {
        let total = self.axes.iter().try_fold(1usize, |n, a| {
            n.checked_mul(a.values.len()).filter(|&n| n <= MAX_CASES)
        });
        total.ok_or_else(|| SweepError::TooManyCases {
            axes: (self.axes.iter())
                .map(|a| format!("{} {}", a.field, a.values.len()))
                .collect::<Vec<_>>()
                .join(" × "),
        })
    }

    /// Checks each axis value alone over the base first, so that a bad value is named even
    /// where another axis would fail the same case. A study of too many cases is refused first.
    pub fn check_values(&self) -> Result<(), SweepError> {
        self.size()?;
        for a in &self.axes {
            for set in a.assignments() {
                self.base
                    .args(std::slice::from_ref(&set))
                    .build()
                    .map_err(|source| SweepError::Value {
                        axis: a.field.clone(),
                        set: set.clone(),
                        source: Box::new(source),
                    })?;
            }
        }
        Ok(())
    }

    /// The `launch run` line that runs case `c` alone, every mode of the study.
    pub fn command(&self, c: &Case) -> String {
        let mut line = vec!["launch run --transport in-process".to_string()];
        if self.base.preset != protocol::DEFAULT_PRESET {
            line.push(format!("--preset {}", self.base.preset));
        }
        if let Some(f) = &self.base.scenario {
            line.push(format!("--scenario {}", f.display()));
        }
        for s in &self.base.sets {
            line.push(format!("--set {s}"));
        }
        for (f, v) in &c.values {
            line.push(format!("--set {f}={v}"));
        }
        if let Some(d) = self.base.duration {
            line.push(format!("--duration {d}"));
        }
        let modes: Vec<&str> = self.modes.iter().map(|m| m.as_str()).collect();
        line.push(format!("--mode {}", modes.join(",")));
        line.join(" ")
    }
}

/// A study file: the same axes as the command line's, so that a study is a file in a repo.
///
/// ```toml
/// preset = "paper-64"        # or scenario = "my.toml"
/// duration = 30
/// modes = ["nominal", "tunable", "guarded"]
/// set = ["obstacle_offset=16"]
/// [axes]
/// kappa_d = [0.5, 1, 2]
/// robots = [27, 64, 125]
/// seed = "1-20"
/// ```
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    #[serde(default)]
    pub preset: Option<String>,
    #[serde(default)]
    pub scenario: Option<PathBuf>,
    #[serde(default)]
    pub duration: Option<f64>,
    #[serde(default)]
    pub modes: Option<Vec<Mode>>,
    #[serde(default)]
    pub set: Vec<String>,
    /// Field = list of values (or a string such as "1-20").
    #[serde(default)]
    pub axes: toml::Table,
}

impl StudyFile {
    /// Reads a study file; a scenario path in it is relative to the file.
    pub fn read(path: &std::path::Path) -> Result<Self, SweepError> {
        let file = |reason: String| SweepError::StudyFile {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
        let mut study: StudyFile =
            toml::from_str(&text).map_err(|e| file(e.message().trim().to_string()))?;
        if let (Some(s), Some(dir)) = (&study.scenario, path.parent()) {
            study.scenario = Some(dir.join(s));
        }
        Ok(study)
    }

    /// The file's axes, in the file's order (seed last).
    pub fn axes(&self) -> Result<Vec<Axis>, SweepError> {
        let mut axes: Vec<Axis> = Vec::new();
        for (field, v) in &self.axes {
            let list = match v {
                toml::Value::Array(items) => {
                    items.iter().map(toml_text).collect::<Vec<_>>().join(",")
                }
                other => toml_text(other),
            };
            axes.push(Axis::parse(&format!("{field}={list}"))?);
        }
        Ok(seed_last(axes))
    }
}

/// A TOML value as `--set` would be given it.
fn toml_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The axes with the seed's (if any) moved last: figures and the report aggregate over it.
pub fn seed_last(mut axes: Vec<Axis>) -> Vec<Axis> {
    if let Some(i) = axes.iter().position(|a| a.field == "seed") {
        let seed = axes.remove(i);
        axes.push(seed);
    }
    axes
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study(axes: &[&str]) -> Study {
        Study {
            base: Base {
                preset: protocol::DEFAULT_PRESET.into(),
                scenario: None,
                sets: vec!["robots=8".into()],
                duration: Some(1.0),
            },
            axes: seed_last(axes.iter().map(|a| Axis::parse(a).unwrap()).collect()),
            modes: vec![Mode::Nominal, Mode::Tunable],
        }
    }

    #[test]
    fn lists_ranges_and_brackets_make_the_values() {
        assert_eq!(
            Axis::parse("kappa_d=0.5, 1,2").unwrap().values,
            ["0.5", "1", "2"]
        );
        assert_eq!(
            Axis::parse("seed=1-3,7").unwrap().values,
            ["1", "2", "3", "7"]
        );
        assert_eq!(
            Axis::parse("obstacle=[80,0,0],[90, 0, 0]").unwrap().values,
            ["[80,0,0]", "[90, 0, 0]"]
        );
        assert_eq!(Axis::parse("f_c=-0.5").unwrap().values, ["-0.5"]);
        assert!(Axis::parse("kappa_d").is_err());
        let backwards = Axis::parse("seed=1,5-2").unwrap_err();
        assert_eq!(
            backwards.to_string(),
            "seed = 5-2: the range goes backwards (write 2-5)"
        );
    }

    #[test]
    fn a_study_of_more_than_max_cases_is_refused_before_its_values_are_made() {
        assert_eq!(
            Axis::parse("seed=1-999999,5").unwrap().values.len(),
            MAX_CASES
        );
        let refused = |a: &str| {
            let e = Axis::parse(a).map(|a| a.values.len()).unwrap_err();
            e.to_string()
        };
        let e = refused("seed=1-999999,5,6");
        assert!(
            e.starts_with("seed = 6: an axis has at most 1000000 values"),
            "{e}"
        );
        let e = refused("seed=0-18446744073709551615");
        assert!(e.starts_with("seed = 0-18446744073709551615: "), "{e}");
        let s = study(&["seed=1-1001", "kappa_d=1-1000"]);
        let e = "the study has more than 1000000 cases (values per axis: kappa_d 1000 × seed 1001); split it into several studies";
        assert_eq!(s.check_values().unwrap_err().to_string(), e);
        assert_eq!(s.cases().map(|c| c.len()).unwrap_err().to_string(), e);
        assert_eq!(
            study(&["seed=1-1000", "kappa_d=1-1000"]).size().unwrap(),
            MAX_CASES
        );
    }

    #[test]
    fn cases_are_the_product_with_the_last_axis_fastest_and_seeds_last() {
        let s = study(&["seed=1-2", "kappa_d=0.5,1,2", "alpha_0=10,30"]);
        let cases = s.cases().unwrap();
        assert_eq!(cases.len(), 12);
        let v = |c: &Case| {
            c.values
                .iter()
                .map(|(f, v)| format!("{f}={v}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        assert_eq!(v(&cases[0]), "kappa_d=0.5 alpha_0=10 seed=1");
        assert_eq!(v(&cases[1]), "kappa_d=0.5 alpha_0=10 seed=2");
        assert_eq!(v(&cases[11]), "kappa_d=2 alpha_0=30 seed=2");
        assert_eq!(cases[11].scenario.alpha_0, 30.0);
        let keys: std::collections::BTreeSet<u64> = cases.iter().map(Case::key).collect();
        assert_eq!(keys.len(), 12, "every case its own scenario");
        assert_eq!(
            s.command(&cases[3]),
            "launch run --transport in-process --set robots=8 --set kappa_d=0.5 --set alpha_0=30 --set seed=2 --duration 1 --mode nominal,tunable"
        );
    }

    #[test]
    fn a_bad_value_anywhere_is_named_with_its_axis() {
        // As the user sees it: the error and its source.
        let shown = |s: Study| format!("{:#}", anyhow::Error::from(s.check_values().unwrap_err()));
        let e = shown(study(&["kappa_d=0.5,1", "alpha_0=10,abc"]));
        assert!(
            e.starts_with(
                "axis alpha_0: invalid value for 'alpha_0' = \"abc\" (in --set alpha_0=abc):"
            ),
            "{e}"
        );
        let e = shown(study(&["alpha_0=10,1000"]));
        assert!(
            e.starts_with("axis alpha_0: --set alpha_0=1000: alpha_0 = 1000 must lie in"),
            "{e}"
        );
        let e = shown(study(&["nope=1,2"]));
        assert!(e.contains("unknown scenario field 'nope'"), "{e}");
    }
}
