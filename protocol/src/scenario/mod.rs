//! Scenario parameters: the embedded presets, TOML files and `KEY=VALUE` overrides, validated.

mod builder;
mod validate;

pub use builder::{ScenarioArgs, ScenarioBuilder, ScenarioOptions};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
pub use validate::num;

/// The coupling potential shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Potential {
    /// Leonard & Fiorelli (2001) shifted to the safety distance; force jumps to zero at R.
    Leonard,
    /// Force continuous and zero at R.
    Smooth,
}

impl Potential {
    pub fn as_str(self) -> &'static str {
        match self {
            Potential::Leonard => "leonard",
            Potential::Smooth => "smooth",
        }
    }
}

impl FromStr for Potential {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "leonard" => Ok(Self::Leonard),
            "smooth" => Ok(Self::Smooth),
            other => Err(format!(
                "unknown potential '{other}' (expected leonard or smooth)"
            )),
        }
    }
}

/// What the group meets: the environment whose force is F^e.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Environment {
    /// A point obstacle with the barrier potential V_o (the paper's experiment).
    #[default]
    Point,
    /// Robot 0 is held by a passive damper, F^e_0 = -c_e v_0, and is always in contact.
    Damper,
    /// Robot 0 is held by a spring to its initial position, F^e_0 = -k_e (x_0 - x_0(0)).
    Spring,
    /// A plane through x_o normal to x across the group's path, with the barrier V_o of the
    /// distance to it: the whole front row touches at once.
    Wall,
}

/// How a robot in contact picks its coupling scale (tunable mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum AlphaSchedule {
    /// α* = clip(κ_d Δ / |S_i|, α_m, α_M), recomputed every T̄.
    #[default]
    Optimal,
    /// α_M while the robot's coupling energy decreases (V̇_i < 0), α_m otherwise, every tick:
    /// the schedule that breaks the paper's Proposition 2.
    Adversarial,
    /// α uniform in [α_m, α_M], drawn anew every tick from (seed, robot, tick).
    Random,
}

/// How the coupling scale is chosen.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// α = α_0 on every edge, always.
    Nominal,
    /// Robots in contact tune α* (and γ* when enabled) and broadcast it.
    Tunable,
    /// As tunable, but every increase of α is paid from the robot's energy tank first.
    Guarded,
}

impl Mode {
    pub const ALL: [Mode; 3] = [Mode::Nominal, Mode::Tunable, Mode::Guarded];

    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Nominal => "nominal",
            Mode::Tunable => "tunable",
            Mode::Guarded => "guarded",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nominal" => Ok(Self::Nominal),
            "tunable" => Ok(Self::Tunable),
            "guarded" => Ok(Self::Guarded),
            other => Err(format!(
                "unknown mode '{other}' (expected nominal, tunable or guarded)"
            )),
        }
    }
}

/// Every parameter of a run. Field names follow the paper's symbols.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Preset or scenario name, used for the output directory.
    pub name: String,
    /// N, the number of robots.
    pub robots: usize,
    /// δ_s, the safety distance (barrier of the coupling and obstacle potentials).
    pub delta_s: f64,
    /// δ_d, the desired inter-robot distance (minimum of the coupling potential).
    pub delta_d: f64,
    /// R, the interaction range: no coupling beyond it.
    pub range: f64,
    /// Shape of the coupling potential.
    pub potential: Potential,
    /// α_0, the nominal coupling scale.
    pub alpha_0: f64,
    /// κ_d, the desired stiffness presented to the environment.
    pub kappa_d: f64,
    /// Δ, the displacement magnitude in x_i - x̄ = Δ S_i/|S_i|.
    pub delta: f64,
    /// α_m, the lower bound of the coupling scale.
    pub alpha_min: f64,
    /// α_M, the upper bound of the coupling scale.
    pub alpha_max: f64,
    /// m_i, the mass of every robot.
    pub mass: f64,
    /// b, the local damping coefficient.
    pub b: f64,
    /// β, the inter-robot damping coefficient.
    pub beta: f64,
    /// f_c, the x component of the control input F^c = (f_c, 0, 0).
    pub f_c: f64,
    /// k_o, the obstacle potential gain; 0 removes the obstacle (no force, no contact).
    pub k_o: f64,
    /// T̄, the period of α* recomputation and broadcast while in contact, seconds.
    pub t_bar: f64,
    /// Integration step, seconds.
    pub dt: f64,
    /// Simulated time, seconds.
    pub duration: f64,
    /// Whether robots in contact also tune the damping scale γ*.
    pub gamma_tuning: bool,
    /// β_d, the desired damping presented to the environment.
    pub beta_d: f64,
    /// Δ_v, the velocity magnitude in the damping objective.
    pub delta_v: f64,
    /// γ_m, the lower bound of the damping scale.
    pub gamma_min: f64,
    /// γ_M, the upper bound of the damping scale.
    pub gamma_max: f64,
    /// Seed of the initial-position jitter.
    pub seed: u64,
    /// Half-width of the uniform jitter of each initial coordinate.
    pub jitter: f64,
    /// Lattice spacing of the initial positions; δ_d when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<f64>,
    /// Obstacle distance ahead (along x) of the foremost robot, when `obstacle` is absent.
    pub obstacle_offset: f64,
    /// Obstacle position x_o; (max_i x_i + obstacle_offset, y_0, z_0) when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<[f64; 3]>,
    /// The environment whose force is F^e.
    #[serde(default)]
    pub environment: Environment,
    /// c_e, the damper coefficient of `environment = "damper"`.
    #[serde(default = "default_c_e")]
    pub c_e: f64,
    /// k_e, the spring constant of `environment = "spring"`.
    #[serde(default = "default_k_e")]
    pub k_e: f64,
    /// How a robot in contact picks α in tunable mode.
    #[serde(default)]
    pub alpha_schedule: AlphaSchedule,
    /// T_i(0), every robot's initial energy-tank level (guarded mode), J.
    #[serde(default = "default_tank_initial")]
    pub tank_initial: f64,
    /// Upper bound of a tank's level, J.
    #[serde(default = "default_tank_max")]
    pub tank_max: f64,
    /// Fraction of the power a robot's local damping dissipates that flows into its tank.
    #[serde(default = "default_tank_fill")]
    pub tank_fill: f64,
}

fn default_tank_initial() -> f64 {
    1.0
}

fn default_tank_max() -> f64 {
    100.0
}

fn default_tank_fill() -> f64 {
    1.0
}

fn default_c_e() -> f64 {
    0.5
}

fn default_k_e() -> f64 {
    1.0
}

/// A scenario that cannot be run, with the field and value at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("unknown preset '{0}' (available: {list})", list = PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", "))]
    UnknownPreset(String),
    #[error("unknown scenario field '{field}'{origin}{}", nearest.map(|n| format!("; did you mean {n}?")).unwrap_or_default())]
    UnknownField {
        field: String,
        origin: String,
        /// The field whose name is nearest, when one is near enough to be a slip.
        nearest: Option<&'static str>,
    },
    #[error("invalid value for '{field}' = {value}{origin}: {reason}")]
    BadValue {
        field: String,
        value: String,
        origin: String,
        reason: String,
    },
    #[error("reading scenario file {path}: {reason}")]
    File { path: String, reason: String },
    #[error("{origin}: {reason}")]
    Syntax { origin: String, reason: String },
    #[error("{field} = {value} {reason}")]
    OutOfRange {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error(
        "robots {i} and {j} start {distance} apart, inside the safety distance delta_s = {delta_s} (reduce jitter or increase spacing)"
    )]
    TooClose {
        i: usize,
        j: usize,
        distance: f64,
        delta_s: f64,
    },
    #[error(
        "obstacle = {obstacle:?} {reason}: robot {robot} starts {distance} from it (contact begins at delta_d = {delta_d}; move the obstacle or raise obstacle_offset)"
    )]
    ObstacleInside {
        obstacle: [f64; 3],
        robot: usize,
        distance: f64,
        delta_d: f64,
        reason: &'static str,
    },
}

/// The embedded presets: (name, TOML text).
pub const PRESETS: &[(&str, &str)] = &[
    ("paper-64", include_str!("../paper-64.toml")),
    ("pump", include_str!("../pump.toml")),
    ("wall", include_str!("../wall.toml")),
];

/// The name of the preset a run with no arguments uses.
pub const DEFAULT_PRESET: &str = "paper-64";

impl Default for Scenario {
    fn default() -> Self {
        Scenario::preset(DEFAULT_PRESET).expect("the embedded default preset is valid")
    }
}

impl ScenarioError {
    /// Whether the message already says where the value came from (`(in --set KEY=VALUE)`, a
    /// file's name).
    pub fn names_its_origin(&self) -> bool {
        matches!(
            self,
            Self::UnknownField { .. }
                | Self::BadValue { .. }
                | Self::Syntax { .. }
                | Self::File { .. }
        )
    }
}

impl Scenario {
    /// An embedded preset, validated.
    pub fn preset(name: &str) -> Result<Self, ScenarioError> {
        ScenarioBuilder::from_preset(name)?.build()
    }

    /// The names of every scenario field.
    pub fn field_names() -> &'static [String] {
        static NAMES: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
        NAMES.get_or_init(|| {
            let base: toml::Table = toml::from_str(PRESETS[0].1).expect("embedded preset parses");
            let mut names: Vec<String> = base.keys().cloned().collect();
            for optional in [
                "spacing",
                "obstacle",
                "environment",
                "c_e",
                "k_e",
                "alpha_schedule",
                "tank_initial",
                "tank_max",
                "tank_fill",
            ] {
                names.push(optional.to_string());
            }
            names
        })
    }

    /// The field `key` most likely misspells: the nearest by edit distance, at most two edits
    /// and fewer than half the key's length away.
    pub fn nearest_field(key: &str) -> Option<&'static str> {
        let (distance, nearest) = (Self::field_names().iter())
            .map(|f| (strsim::damerau_levenshtein(key, f), f.as_str()))
            .min_by_key(|&(d, _)| d)?;
        (distance <= 2 && 2 * distance < key.chars().count()).then_some(nearest)
    }

    /// Whether `key` names a scenario field.
    pub fn is_field(key: &str) -> bool {
        Self::field_names().iter().any(|f| f == key)
    }

    /// A hash of every resolved parameter: processes of one run must agree on it.
    pub fn hash(&self) -> u64 {
        let bytes = serde_json::to_vec(self).expect("a scenario serializes");
        let h = blake3::hash(&bytes);
        u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
    }

    /// Number of integration steps, round(duration / dt).
    pub fn ticks(&self) -> u64 {
        (self.duration / self.dt).round() as u64
    }

    /// K̄ = round(T̄ / dt), the broadcast period in ticks.
    pub fn k_bar(&self) -> u64 {
        ((self.t_bar / self.dt).round() as u64).max(1)
    }

    /// a = δ_d - δ_s.
    pub fn a(&self) -> f64 {
        self.delta_d - self.delta_s
    }

    /// The lattice spacing in effect.
    pub fn lattice_spacing(&self) -> f64 {
        self.spacing.unwrap_or(self.delta_d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_preset_is_the_paper() {
        let s = Scenario::default();
        assert_eq!(s.robots, 64);
        assert_eq!((s.delta_s, s.delta_d, s.range), (5.0, 15.0, 22.0));
        assert_eq!(s.ticks(), 30_000);
        assert_eq!(s.k_bar(), 20);
    }

    #[test]
    fn set_overrides_and_names_bad_fields() {
        let s = ScenarioBuilder::from_preset("paper-64")
            .unwrap()
            .set("robots=8")
            .unwrap()
            .set("potential=smooth")
            .unwrap()
            .set("obstacle=[1, 2, 3]")
            .unwrap()
            .build()
            .unwrap();
        assert_eq!(s.robots, 8);
        assert_eq!(s.potential, Potential::Smooth);
        assert_eq!(s.obstacle, Some([1.0, 2.0, 3.0]));

        let b = ScenarioBuilder::from_preset("paper-64").unwrap();
        let e = b.clone().set("nope=1").unwrap_err().to_string();
        assert!(e.contains("'nope'"), "{e}");
        let e = b.clone().set("dt=abc").unwrap_err().to_string();
        assert!(e.contains("'dt'") && e.contains("abc"), "{e}");
        let e = b.clone().set("potential=cubic").unwrap_err().to_string();
        assert!(e.contains("'potential'") && e.contains("cubic"), "{e}");
        let e = b.clone().set("delta_d=3").unwrap().build().unwrap_err();
        assert!(e.to_string().contains("delta_d = 3"), "{e}");
        let e = b.clone().set("robots=1").unwrap().build().unwrap_err();
        assert!(e.to_string().contains("robots = 1"), "{e}");
        let e = b.clone().set("dt=-1").unwrap().build().unwrap_err();
        assert!(e.to_string().contains("dt = -1"), "{e}");
        let e = b
            .clone()
            .set("alpha_max=1e-5")
            .unwrap()
            .build()
            .unwrap_err();
        assert!(e.to_string().contains("alpha_max"), "{e}");
        let e = b.clone().set("dt=nan").unwrap().build().unwrap_err();
        assert!(e.to_string().contains("dt = NaN"), "{e}");
    }

    /// The paper's bounds: α_m > 0, α_0 ∈ [α_m, α_M], and γ_m > 0 when γ is tuned.
    #[test]
    fn scale_bounds_are_the_papers() {
        let b = ScenarioBuilder::from_preset("paper-64").unwrap();
        let refuse = |set: &[&str]| {
            set.iter()
                .try_fold(b.clone(), |b, a| b.set(a))
                .unwrap()
                .build()
                .unwrap_err()
                .to_string()
        };
        assert_eq!(refuse(&["alpha_min=0"]), "alpha_min = 0 must be positive");
        assert_eq!(
            refuse(&["alpha_0=101"]),
            "alpha_0 = 101 must lie in [alpha_min, alpha_max] = [0.0001, 100]"
        );
        assert_eq!(
            refuse(&["alpha_min=31"]),
            "alpha_0 = 30 must lie in [alpha_min, alpha_max] = [31, 100]"
        );
        assert_eq!(
            refuse(&["gamma_tuning=true"]),
            "gamma_min = 0 must be positive when gamma_tuning is on"
        );
        let ok = ["gamma_tuning=true", "gamma_min=0.1", "alpha_0=100"]
            .iter()
            .try_fold(b.clone(), |b, a| b.set(a))
            .unwrap()
            .build();
        assert!(ok.is_ok(), "{ok:?}");
    }

    #[test]
    fn toml_file_merges_over_preset() {
        let b = ScenarioBuilder::from_preset("paper-64").unwrap();
        let s = b
            .clone()
            .merge_toml("robots = 27\nduration = 10", "x.toml")
            .unwrap()
            .build()
            .unwrap();
        assert_eq!((s.robots, s.duration), (27, 10.0));
        let e = b.clone().merge_toml("robot = 3", "x.toml").unwrap_err();
        assert!(e.to_string().contains("'robot'") && e.to_string().contains("x.toml"));
        let e = b.merge_toml("robots = \n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("x.toml line 1"), "{e}");
    }

    #[test]
    fn a_file_merged_at_once_is_the_file_applied_field_by_field() {
        let b = ScenarioBuilder::from_preset("paper-64").unwrap();
        let text = "robots = 27\nduration = 10\npotential = \"smooth\"\nseed = 4";
        let at_once = b.clone().merge_toml(text, "x.toml").unwrap().build();
        let doc: toml::Table = text.parse().unwrap();
        let by_field = (doc.into_iter())
            .try_fold(b.clone(), |b, (k, v)| b.set_value(&k, v, ""))
            .unwrap()
            .build();
        assert_eq!(at_once.unwrap(), by_field.unwrap());
        // A bad value among good ones is still named, with its file.
        let e = (b.merge_toml("robots = 27\nduration = \"long\"\nseed = 4", "x.toml")).unwrap_err();
        assert!(
            matches!(&e, ScenarioError::BadValue { field, .. } if field == "duration"),
            "{e}"
        );
        assert!(e.to_string().contains("x.toml"), "{e}");
    }
}
