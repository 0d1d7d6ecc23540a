//! `launch bench`: ticks per second of the multi-process runtime against the in-process run and
//! the machine's wake-up floor, for several N; prints a table and writes bench.json.

use super::Executable;
use crate::bench::{self, Bench, Floor};
use crate::program::{Program, Role};
use anyhow::Context;
use protocol::{Mode, Scenario, ScenarioOptions};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, clap::Args)]
pub struct BenchCmd {
    /// Numbers of robots to run (the real-time run and --sweep take the scenario's N, as
    /// `--set robots=N` sets it).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "16,64,256,1024",
        conflicts_with = "sweep"
    )]
    pub robots: Vec<usize>,
    /// Ticks per run (paper-64 physics, dt = 5 ms), measured in four segments of a fifth each,
    /// with the fan-out floors measured between them (a quarter of these ticks, at most 500).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..), conflicts_with = "sweep")]
    pub ticks: u64,
    /// The mode every run uses.
    #[arg(long, value_enum, default_value = "tunable", conflicts_with = "sweep")]
    pub mode: Mode,
    /// Round trips of each wake-up floor measurement.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(100..), conflicts_with = "sweep")]
    pub round_trips: u64,
    /// Ticks of the real-time run (the scenario as given, `--sync realtime`); 0 for none.
    #[arg(long, default_value_t = 4000, conflicts_with = "sweep")]
    pub realtime_ticks: u64,
    /// Measure `launch sweep` instead: cases per second on one core and on every core, and the
    /// memory over a longer study (the scenario as given; default paper-64, 10 s).
    #[arg(long)]
    pub sweep: bool,
    /// With --sweep: cases of each timed study.
    #[arg(long, default_value_t = 24, value_parser = clap::value_parser!(u64).range(1..), requires = "sweep")]
    pub sweep_cases: u64,
    /// Output directory for bench.json and the runs' logs (default `runs/bench-<UTC timestamp>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The scenario: the physics of every row, and the real-time run and --sweep as given.
    #[command(flatten)]
    pub scenario: ScenarioOptions,
}

impl Executable for BenchCmd {
    fn execute(self) -> anyhow::Result<()> {
        if self.sweep {
            return self.sweep_bench();
        }
        let exe = std::env::current_exe().context("locating the launch executable")?;
        let base = self.scenario.build()?;
        for (i, &n) in self.robots.iter().enumerate() {
            if self.robots[..i].contains(&n) {
                anyhow::bail!("--robots: {n} is given twice (each N is one row, measured once)");
            }
            bench::scenario_at(&base, n, self.ticks).with_context(|| format!("--robots {n}"))?;
        }
        let out = self.out.clone().unwrap_or_else(bench::default_dir);
        let output = crate::limits::check_output(&out, 0, 0, 1)?;
        let result = self.measure(&exe, &base, &out);
        if result.is_err() {
            output.remove_if_unused();
        }
        result
    }
}

impl BenchCmd {
    /// The floors and the rows, then the real-time run; prints the table and writes
    /// bench.json into `out`.
    fn measure(&self, exe: &Path, base: &Scenario, out: &Path) -> anyhow::Result<()> {
        let max = self.robots.iter().copied().max().unwrap_or(0);
        crate::limits::Machine::read().check(max, 1)?;
        crate::multiprocess::install_signal_forwarding();
        let machine = bench::MachineInfo::read();
        eprintln!(
            "measuring the wake-up floor ({} round trips)...",
            self.round_trips
        );
        let floor = Floor {
            round_trips: self.round_trips,
            pipe_round_trip_us: bench::pipe_round_trip(exe, self.round_trips)
                .context("pipe ping-pong")?,
            iceoryx2_event_round_trip_us: bench::event_round_trip(exe, self.round_trips)
                .context("iceoryx2 event ping-pong")?,
        };
        let setup = bench::Setup {
            exe,
            base,
            mode: self.mode,
            ticks: self.ticks,
            dir: out,
        };
        let mut rows = Vec::new();
        for &n in &self.robots {
            eprintln!(
                "N = {n}: the fan-out floors, in process, then {} processes in {} segments with the floors between...",
                n + 1,
                bench::SEGMENTS
            );
            rows.push(bench::row(&setup, n).with_context(|| format!("benchmark at N = {n}"))?);
        }
        let realtime = match self.realtime_ticks {
            0 => None,
            t => {
                eprintln!("real time: N = {}, {t} ticks...", base.robots);
                Some(bench::realtime_row(&setup, t).context("the real-time run")?)
            }
        };
        let agent = Program::find(Role::Agent, setup.exe);
        let world = Program::find(Role::World, setup.exe);
        let b = Bench {
            machine,
            mode: self.mode,
            floor,
            rows,
            agent_exe: agent.exe().display().to_string(),
            agent_robot_build: agent.is_robot_build(),
            world_exe: world.exe().display().to_string(),
            world_robot_build: world.is_robot_build(),
            realtime,
        };
        print!("{}", bench::table(&b));
        let path = out.join("bench.json");
        std::fs::write(&path, serde_json::to_string_pretty(&b)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
        Ok(())
    }

    /// `--sweep`: the study benchmark; writes sweep-bench.json.
    fn sweep_bench(&self) -> anyhow::Result<()> {
        let out = self.out.clone().unwrap_or_else(bench::default_dir);
        let s = &self.scenario;
        let base = crate::sweep::Base {
            preset: s.preset.clone(),
            scenario: s.scenario.clone(),
            sets: s.sets.clone(),
            duration: Some(s.duration.unwrap_or(10.0)),
        };
        eprintln!(
            "sweep: {} cases on 1 job, on every core, then {} on every core...",
            self.sweep_cases,
            5 * self.sweep_cases
        );
        let b = bench::sweep_bench(&base, self.sweep_cases as usize, &out)?;
        print!("{}", bench::sweep_table(&b));
        let path = out.join("sweep-bench.json");
        std::fs::write(&path, serde_json::to_string_pretty(&b)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
        Ok(())
    }
}

/// What `launch bench` starts as its ping-pong peer.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchPeer {
    #[arg(value_enum)]
    pub kind: PeerKind,
    /// The namespace of the event services (event) or of the bell (futex).
    #[arg(long, default_value = "bench")]
    pub run: String,
    /// Notifications (event) or rings (futex) to answer.
    #[arg(long, default_value_t = 1000)]
    pub round_trips: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PeerKind {
    Pipe,
    Event,
    Futex,
}

impl Executable for BenchPeer {
    fn execute(self) -> anyhow::Result<()> {
        match self.kind {
            PeerKind::Pipe => Ok(bench::pipe_peer()?),
            PeerKind::Event => bench::event_peer(&self.run, self.round_trips),
            PeerKind::Futex => bench::futex_peer(&self.run, self.round_trips),
        }
    }
}
