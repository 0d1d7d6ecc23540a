//! `launch run`: resolve a scenario, run its modes, write summary.json and CSVs, print a table.

use super::Executable;
use crate::inprocess;
use crate::report::{RunSummary, Transport};
use anyhow::Context;
use clap::{Args, ValueEnum};
use protocol::{Mode, Potential, Scenario, ScenarioBuilder};
use std::path::PathBuf;

/// Which modes to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModeChoice {
    Nominal,
    Tunable,
    Both,
}

impl ModeChoice {
    pub fn modes(self) -> Vec<Mode> {
        match self {
            ModeChoice::Nominal => vec![Mode::Nominal],
            ModeChoice::Tunable => vec![Mode::Tunable],
            ModeChoice::Both => Mode::ALL.to_vec(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PotentialChoice {
    Leonard,
    Smooth,
}

#[derive(Debug, Clone, Args)]
pub struct Run {
    /// How the world and the agents talk.
    #[arg(long, value_enum, default_value = "in-process")]
    pub transport: Transport,
    /// Which modes to run.
    #[arg(long, value_enum, default_value = "both")]
    pub mode: ModeChoice,
    /// Embedded preset the scenario starts from.
    #[arg(long, default_value = protocol::DEFAULT_PRESET)]
    pub preset: String,
    /// TOML file with scenario fields, merged over the preset.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Override one scenario field (repeatable), e.g. --set k_o=50.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Number of robots N.
    #[arg(short = 'n', long)]
    pub robots: Option<usize>,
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
    pub potential: Option<PotentialChoice>,
    /// Write trajectory and energy rows every K ticks.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: u64,
    /// Output directory (default runs/<preset>-<UTC timestamp>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl Run {
    /// The scenario these options describe: preset, then file, then --set, then dedicated options.
    pub fn scenario(&self) -> anyhow::Result<Scenario> {
        let mut b = ScenarioBuilder::from_preset(&self.preset)?;
        if let Some(path) = &self.scenario {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading scenario file {}", path.display()))?;
            b = b.merge_toml(&text, &path.display().to_string())?;
        }
        for s in &self.sets {
            b = b.set(s)?;
        }
        let int = |v: u64| toml::Value::Integer(v as i64);
        if let Some(n) = self.robots {
            b = b.set_value("robots", int(n as u64), " (in --robots)")?;
        }
        if let Some(seed) = self.seed {
            b = b.set_value("seed", int(seed), " (in --seed)")?;
        }
        if let Some(d) = self.duration {
            b = b.set_value("duration", toml::Value::Float(d), " (in --duration)")?;
        }
        if let Some(dt) = self.dt {
            b = b.set_value("dt", toml::Value::Float(dt), " (in --dt)")?;
        }
        if let Some(p) = self.potential {
            let p = match p {
                PotentialChoice::Leonard => Potential::Leonard,
                PotentialChoice::Smooth => Potential::Smooth,
            };
            let name = serde_json::to_value(p)?
                .as_str()
                .unwrap_or_default()
                .to_string();
            b = b.set_value("potential", toml::Value::String(name), " (in --potential)")?;
        }
        let mut s = b.build()?;
        let (_, obstacle) = world::initial_conditions(&s)?;
        s.obstacle = Some(obstacle);
        s.spacing = Some(s.lattice_spacing());
        Ok(s)
    }

    fn out_dir(&self, s: &Scenario) -> anyhow::Result<PathBuf> {
        if let Some(o) = &self.out {
            return Ok(o.clone());
        }
        let stamp = time::OffsetDateTime::now_utc()
            .format(time::macros::format_description!(
                "[year][month][day]T[hour][minute][second]Z"
            ))
            .context("formatting the current time")?;
        let base = PathBuf::from("runs").join(format!("{}-{stamp}", s.name));
        let mut dir = base.clone();
        let mut k = 1;
        while dir.exists() {
            k += 1;
            dir = PathBuf::from(format!("{}-{k}", base.display()));
        }
        Ok(dir)
    }
}

impl Executable for Run {
    fn execute(self) -> anyhow::Result<()> {
        let scenario = self.scenario()?;
        let out = self.out_dir(&scenario)?;
        std::fs::create_dir_all(&out)
            .with_context(|| format!("creating output directory {}", out.display()))?;
        let modes = self.mode.modes();
        tracing::info!(
            robots = scenario.robots,
            ticks = scenario.ticks(),
            modes = ?modes,
            out = %out.display(),
            "running {}",
            scenario.name
        );
        let outcomes = match self.transport {
            Transport::InProcess => {
                inprocess::run_modes(&scenario, &modes, Some(&out), self.record_every)?
            }
        };
        let summary = RunSummary::new(scenario, self.transport, &outcomes);
        let path = out.join("summary.json");
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(&path, json + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        print!("{}", summary.table());
        println!("results in {}", out.display());
        Ok(())
    }
}
