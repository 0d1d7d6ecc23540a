//! `launch sweep`: a parameter study of in-process runs on every core, from axes on the command
//! line or a study file; `launch sweep merge DIR...` joins the shards of one study.

use super::Executable;
use super::run::{ModeChoice, modes_of};
use crate::sweep::{self, Axis, Base, Shard, Study, StudyFile};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Sweep {
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    #[command(flatten)]
    pub study: StudyArgs,
}

#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Join the shards of one study (`--shard K/N` runs) into one sweep.csv, figures and report.
    Merge(Merge),
}

#[derive(Debug, Args)]
pub struct Merge {
    /// The shards' directories.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where the merged study goes.
    #[arg(long)]
    pub out: PathBuf,
}

/// A study: its axes (each a list of values; the cases are their Cartesian product), its base.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// A study file (TOML: preset, scenario, duration, modes, set, `[axes]`); options add to it.
    #[arg(long, value_name = "FILE")]
    pub study: Option<PathBuf>,
    /// Embedded preset every case starts from (default paper-64).
    #[arg(long)]
    pub preset: Option<String>,
    /// TOML file with scenario fields, merged over the preset.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// A field and its values, FIELD=V1,V2,... (repeatable; A-B is a range of whole numbers); a
    /// field with one value is the same in every case.
    #[arg(long = "set", value_name = "FIELD=V1,V2,...")]
    pub sets: Vec<String>,
    /// The numbers of robots to sweep, e.g. 27,64,125.
    #[arg(long, value_name = "N1,N2,...")]
    pub robots: Option<String>,
    /// The seeds to sweep, e.g. 1-20.
    #[arg(long, value_name = "LIST")]
    pub seeds: Option<String>,
    /// The modes every case runs (default all: nominal, tunable and guarded).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub mode: Vec<ModeChoice>,
    /// Simulated time of every case, seconds.
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Cases run at once (default: the number of cores).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: Option<u64>,
    /// Run every N-th case from the K-th (1-based), as one array job of a batch system.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// The study's directory (default `runs/sweep-<preset>-<the study's hash>`): run again, it
    /// runs only the cases not yet done.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

impl StudyArgs {
    /// The study these options (and the study file) describe.
    fn study(&self) -> anyhow::Result<Study> {
        let file = match &self.study {
            Some(p) => Some(StudyFile::read(p)?),
            None => None,
        };
        let mut axes = match &file {
            Some(f) => f.axes()?,
            None => Vec::new(),
        };
        let mut fixed = file.as_ref().map_or_else(Vec::new, |f| f.set.clone());
        let mut add = |assignment: String| -> anyhow::Result<()> {
            let axis = Axis::parse(&assignment)?;
            axes.retain(|a| a.field != axis.field);
            fixed.retain(|s| {
                s.split_once('=')
                    .is_none_or(|(f, _)| f.trim() != axis.field)
            });
            if axis.values.len() == 1 {
                fixed.push(assignment);
            } else {
                axes.push(axis);
            }
            Ok(())
        };
        for s in &self.sets {
            add(s.clone())?;
        }
        if let Some(n) = &self.robots {
            add(format!("robots={n}"))?;
        }
        if let Some(s) = &self.seeds {
            add(format!("seed={s}"))?;
        }
        let modes = if self.mode.is_empty() {
            file.as_ref()
                .and_then(|f| f.modes.clone())
                .unwrap_or_else(|| protocol::Mode::ALL.to_vec())
        } else {
            modes_of(&self.mode)
        };
        let file_ref = file.as_ref();
        Ok(Study {
            base: Base {
                preset: (self.preset.clone())
                    .or_else(|| file_ref.and_then(|f| f.preset.clone()))
                    .unwrap_or_else(|| protocol::DEFAULT_PRESET.to_string()),
                scenario: self
                    .scenario
                    .clone()
                    .or_else(|| file_ref.and_then(|f| f.scenario.clone())),
                sets: fixed,
                duration: self.duration.or_else(|| file_ref.and_then(|f| f.duration)),
            },
            axes: sweep::seed_last(axes),
            modes,
        })
    }

    fn out_dir(&self, study: &Study) -> anyhow::Result<PathBuf> {
        if let Some(o) = &self.out {
            return Ok(o.clone());
        }
        let text = serde_json::to_vec(study).context("describing the study")?;
        let hash = blake3::hash(&text).to_hex();
        let mut name = format!("sweep-{}-{}", study.base.preset, &hash[..8]);
        if let Some(s) = self.shard {
            name.push_str(&format!("-shard-{}-of-{}", s.k, s.n));
        }
        Ok(PathBuf::from("runs").join(name))
    }
}

/// Set by the first Ctrl-C: no further case starts; a second one ends the process at once.
static STOP: AtomicBool = AtomicBool::new(false);
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

impl Executable for Sweep {
    fn execute(self) -> anyhow::Result<()> {
        if let Some(SweepCommand::Merge(m)) = self.command {
            let written = sweep::merge(&m.dirs, &m.out)?;
            for p in written {
                println!("wrote {}", p.display());
            }
            return Ok(());
        }
        let a = self.study;
        let study = a.study()?;
        let dir = a.out_dir(&study)?;
        let jobs = a.jobs.map_or_else(
            || std::thread::available_parallelism().map_or(1, usize::from),
            |j| j as usize,
        );
        let _ = ctrlc::set_handler(|| {
            if SIGNALS.fetch_add(1, Ordering::SeqCst) > 0 {
                std::process::exit(130);
            }
            STOP.store(true, Ordering::SeqCst);
            eprintln!("sweep: stopping after the cases under way (Ctrl-C again to stop now)");
        });
        let opts = sweep::RunOptions {
            jobs,
            shard: a.shard,
            quiet: a.quiet,
            stop: &STOP,
        };
        let checked = sweep::check(&study)?;
        eprintln!(
            "sweep: {} cases on {} axes, modes {}, {} jobs, into {}",
            checked.cases(),
            study.axes.len(),
            study
                .modes
                .iter()
                .map(|m| m.as_str())
                .collect::<Vec<_>>()
                .join(","),
            jobs,
            dir.display()
        );
        let o = sweep::run(checked, &dir, opts)?;
        println!(
            "{} cases{}: {} done before, {} run now in {:.1} s ({:.2} cases/s)",
            o.cases,
            a.shard
                .map_or(String::new(), |s| format!(" in shard {}/{}", s.k, s.n)),
            o.done_before,
            o.run_now,
            o.wall_s,
            o.run_now as f64 / o.wall_s.max(1e-9)
        );
        for p in &o.written {
            println!("wrote {}", p.display());
        }
        if o.left > 0 {
            anyhow::bail!(
                "interrupted with {} of {} cases left; run the same command again to run them",
                o.left,
                o.cases
            );
        }
        if let Some(s) = a.shard {
            println!(
                "shard {}/{} done; join the shards with `launch sweep merge DIR... --out DIR`",
                s.k, s.n
            );
        }
        Ok(())
    }
}
