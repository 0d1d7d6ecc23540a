//! Where a scenario comes from: a preset, then TOML files, then `KEY=VALUE` overrides, then
//! the dedicated command-line options, each later source winning.

use super::*;

pub(super) fn preset_table(name: &str) -> Result<toml::Table, ScenarioError> {
    let (_, text) = PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .ok_or_else(|| ScenarioError::UnknownPreset(name.to_string()))?;
    text.parse::<toml::Table>()
        .map_err(|e| ScenarioError::Syntax {
            origin: format!("preset {name}"),
            reason: e.message().to_string(),
        })
}

/// Builds a scenario from a preset, an optional TOML file text and `KEY=VALUE` overrides, in that order.
#[derive(Debug, Clone)]
pub struct ScenarioBuilder {
    table: toml::Table,
}

/// The scenario options every program takes: preset, then file, then `--set`, then the dedicated options.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioArgs {
    #[command(flatten)]
    pub options: ScenarioOptions,
    /// Number of robots N.
    #[arg(short = 'n', long)]
    pub robots: Option<usize>,
}

/// The scenario options but N, for a program that takes its numbers of robots otherwise.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioOptions {
    /// Embedded preset the scenario starts from.
    #[arg(long, default_value = DEFAULT_PRESET)]
    pub preset: String,
    /// TOML file with scenario fields, merged over the preset.
    #[arg(long)]
    pub scenario: Option<std::path::PathBuf>,
    /// Override one scenario field (repeatable), e.g. --set k_o=50; docs/model.md lists the fields.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Seed of the initial-position jitter.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Simulated time, seconds.
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Integration step, seconds.
    #[arg(long, allow_negative_numbers = true)]
    pub dt: Option<f64>,
    /// Coupling potential.
    #[arg(long, value_enum)]
    pub potential: Option<Potential>,
}

impl ScenarioOptions {
    /// The validated scenario these options describe, N as they give it.
    pub fn build(&self) -> Result<Scenario, ScenarioError> {
        ScenarioArgs {
            options: self.clone(),
            robots: None,
        }
        .build()
    }
}

impl ScenarioArgs {
    /// The scenario of a TOML file alone, over the default preset (as a run's scenario.toml).
    pub fn file(path: &std::path::Path) -> Self {
        Self {
            options: ScenarioOptions {
                preset: String::new(),
                scenario: Some(path.to_path_buf()),
                ..ScenarioOptions::default()
            },
            robots: None,
        }
    }

    /// The validated scenario these options describe.
    pub fn build(&self) -> Result<Scenario, ScenarioError> {
        let o = &self.options;
        let preset = if o.preset.is_empty() {
            DEFAULT_PRESET
        } else {
            &o.preset
        };
        let mut b = ScenarioBuilder::from_preset(preset)?;
        if let Some(path) = &o.scenario {
            let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::File {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?;
            b = b.merge_toml(&text, &path.display().to_string())?;
        }
        for s in &o.sets {
            b = b.set(s)?;
        }
        let int = |v: u64| toml::Value::Integer(v.min(i64::MAX as u64) as i64);
        if let Some(n) = self.robots {
            b = b.set_value("robots", int(n as u64), " (in --robots)")?;
        }
        if let Some(seed) = o.seed {
            b = b.set_value("seed", int(seed), " (in --seed)")?;
        }
        if let Some(d) = o.duration {
            b = b.set_value("duration", toml::Value::Float(d), " (in --duration)")?;
        }
        if let Some(dt) = o.dt {
            b = b.set_value("dt", toml::Value::Float(dt), " (in --dt)")?;
        }
        if let Some(p) = o.potential {
            b = b.set_value(
                "potential",
                toml::Value::String(p.as_str().into()),
                " (in --potential)",
            )?;
        }
        b.build()
    }
}

impl ScenarioBuilder {
    pub fn from_preset(name: &str) -> Result<Self, ScenarioError> {
        Ok(Self {
            table: preset_table(name)?,
        })
    }

    /// Starts from a resolved scenario (its fields as a TOML table).
    pub fn from_scenario(s: &Scenario) -> Result<Self, ScenarioError> {
        let syntax = |reason: String| ScenarioError::Syntax {
            origin: format!("scenario {}", s.name),
            reason,
        };
        let value = toml::Value::try_from(s).map_err(|e| syntax(e.to_string()))?;
        let table = value
            .try_into::<toml::Table>()
            .map_err(|e| syntax(e.to_string()))?;
        Ok(Self { table })
    }

    /// Merges a TOML document (`origin` names it in errors, e.g. the file path).
    pub fn merge_toml(mut self, text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let (origin, reason) = crate::toml_error::one_line(origin, text, &e);
            ScenarioError::Syntax { origin, reason }
        })?;
        // All fields at once, checked by one deserialization; only a document with an unknown
        // field or a bad value is applied field by field, to name the first that is wrong.
        if doc.keys().all(|k| Scenario::is_field(k)) {
            let mut table = self.table.clone();
            table.extend(doc.clone());
            if Scenario::deserialize(toml::Value::Table(table.clone())).is_ok() {
                return Ok(Self { table });
            }
        }
        for (key, value) in doc {
            self = self.set_value(&key, value, &format!(" (in {origin})"))?;
        }
        Ok(self)
    }

    /// Applies one `KEY=VALUE` override; VALUE is read as a TOML value, or as a string when it is not one.
    pub fn set(self, assignment: &str) -> Result<Self, ScenarioError> {
        let origin = format!(" (in --set {assignment})");
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| ScenarioError::Syntax {
                origin: format!("--set {assignment}"),
                reason: "expected KEY=VALUE".to_string(),
            })?;
        let (key, raw) = (key.trim(), raw.trim());
        let value = format!("v = {raw}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        self.set_value(key, value, &origin)
    }

    /// Sets one field to a typed value (used by dedicated command-line options).
    pub fn set_value(
        mut self,
        key: &str,
        value: toml::Value,
        origin: &str,
    ) -> Result<Self, ScenarioError> {
        if !Scenario::is_field(key) {
            return Err(ScenarioError::UnknownField {
                field: key.to_string(),
                origin: origin.to_string(),
                nearest: Scenario::nearest_field(key),
            });
        }
        let shown = value.to_string();
        self.table.insert(key.to_string(), value);
        // Deserialize now, so that a type error names this field and value.
        Scenario::deserialize(toml::Value::Table(self.table.clone())).map_err(|e| {
            ScenarioError::BadValue {
                field: key.to_string(),
                value: shown,
                origin: origin.to_string(),
                reason: e.message().trim().to_string(),
            }
        })?;
        Ok(self)
    }

    /// The validated scenario.
    pub fn build(self) -> Result<Scenario, ScenarioError> {
        let scenario = Scenario::deserialize(toml::Value::Table(self.table)).map_err(|e| {
            ScenarioError::Syntax {
                origin: "scenario".to_string(),
                reason: e.message().trim().to_string(),
            }
        })?;
        scenario.validate()?;
        Ok(scenario)
    }
}
