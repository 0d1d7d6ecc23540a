//! Outputs written while a run goes: trajectory, contact samples and energy CSVs, and run.log.

use crate::Ledger;
use crate::runlog::{self, RunLogWriter, SealedRunLogWriter};
use protocol::{ControlInput, Mode, RobotState, ScaleBroadcast, Scales, Scenario, Sensed};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The header of `<mode>/trajectory.csv`: a row per robot per recorded tick.
pub const TRAJECTORY_COLUMNS: &str = "tick,t,robot,x,y,z,vx,vy,vz,alpha,in_contact";
/// The header of `<mode>/contacts.csv`: a row per robot in contact per tick.
pub const CONTACTS_COLUMNS: &str = "tick,t,robot,s_norm,alpha,cost";
/// The header of `<mode>/energy.csv`: a row per recorded tick.
pub const ENERGY_COLUMNS: &str = "tick,t,h_s,supplied,dissipated,injected";

/// Writes `<dir>/trajectory.csv`, `contacts.csv`, `energy.csv` and `run.log`.
pub struct Recorder {
    every: u64,
    dir: std::path::PathBuf,
    header: runlog::Header,
    log: Option<Log>,
    trajectory: BufWriter<File>,
    contacts: BufWriter<File>,
    energy: BufWriter<File>,
}

/// The run.log a recorder writes.
enum Log {
    Full(RunLogWriter),
    /// Written by a run whose inputs are the control law's by construction (in-process).
    Sealed(SealedRunLogWriter),
}

/// The shortest decimal form that reads back to the same f64.
fn f(x: f64) -> String {
    ryu::Buffer::new().format(x).to_string()
}

impl Recorder {
    /// Creates the directory and the files with their headers; CSVs sample every `every` ticks.
    pub fn create(
        dir: &Path,
        every: u64,
        scenario: &Scenario,
        mode: Mode,
    ) -> std::io::Result<Self> {
        let mut r = Self::csv_only(dir, every, scenario, mode)?;
        r.log = Some(Log::Full(RunLogWriter::create(
            &dir.join("run.log"),
            r.header.clone(),
        )?));
        Ok(r)
    }

    /// The CSVs alone, with no run.log (a replay writing the CSVs of a recording again).
    pub fn csv_only(
        dir: &Path,
        every: u64,
        scenario: &Scenario,
        mode: Mode,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let header = header(scenario, mode)?;
        let log = None;
        let open = |name: &str, columns: &str| -> std::io::Result<BufWriter<File>> {
            let mut w = BufWriter::new(File::create(dir.join(name))?);
            writeln!(w, "{columns}")?;
            Ok(w)
        };
        Ok(Self {
            every: every.max(1),
            dir: dir.to_path_buf(),
            header,
            log,
            trajectory: open("trajectory.csv", TRAJECTORY_COLUMNS)?,
            contacts: open("contacts.csv", CONTACTS_COLUMNS)?,
            energy: open("energy.csv", ENERGY_COLUMNS)?,
        })
    }

    /// A sealed run.log, written directly: for a run whose every input and broadcast is what the
    /// agents' control law gives on the world's state (the in-process transport), so that sealing
    /// it afterwards would keep no exception.
    pub fn sealed_by_construction(mut self, key_every: u64) -> std::io::Result<Self> {
        if !matches!(self.log, Some(Log::Full(_))) {
            return Ok(self);
        }
        self.log = None;
        let path = self.dir.join("run.log");
        let w = SealedRunLogWriter::create(&path, self.header.clone(), key_every)?;
        self.log = Some(Log::Sealed(w));
        Ok(self)
    }

    /// No run.log (benchmarks: the CSVs only).
    pub fn without_run_log(mut self) -> Self {
        if let Some(log) = self.log.take() {
            drop(log);
            let _ = std::fs::remove_file(self.dir.join("run.log"));
        }
        self
    }

    /// Tick 0, every K ticks and the last tick.
    pub fn due(&self, tick: u64, last: u64) -> bool {
        tick % self.every == 0 || tick == last
    }

    pub fn trajectory(
        &mut self,
        tick: u64,
        t: f64,
        states: &[RobotState],
        sensed: &[Sensed],
        scales: &Scales,
        alpha_0: f64,
    ) -> std::io::Result<()> {
        for (i, (s, se)) in states.iter().zip(sensed).enumerate() {
            let alpha = scales.own(i).map_or(alpha_0, |s| s.alpha);
            writeln!(
                self.trajectory,
                "{tick},{},{i},{},{},{},{},{},{},{},{}",
                f(t),
                f(s.x[0]),
                f(s.x[1]),
                f(s.x[2]),
                f(s.v[0]),
                f(s.v[1]),
                f(s.v[2]),
                f(alpha),
                se.in_contact
            )?;
        }
        Ok(())
    }

    pub fn contact(
        &mut self,
        tick: u64,
        t: f64,
        robot: usize,
        s_norm: f64,
        alpha: f64,
        cost: f64,
    ) -> std::io::Result<()> {
        writeln!(
            self.contacts,
            "{tick},{},{robot},{},{},{}",
            f(t),
            f(s_norm),
            f(alpha),
            f(cost)
        )
    }

    pub fn energy(&mut self, tick: u64, t: f64, l: &Ledger) -> std::io::Result<()> {
        writeln!(
            self.energy,
            "{tick},{},{},{},{},{}",
            f(t),
            f(l.h()),
            f(l.supplied()),
            f(l.dissipated()),
            f(l.injected())
        )
    }

    /// One run.log frame: the state at `tick`, every input for it, the broadcasts made at it.
    pub fn frame(
        &mut self,
        tick: u64,
        states: &[RobotState],
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
        up: &[bool],
        hash: impl FnOnce() -> u64,
    ) -> std::io::Result<()> {
        match &mut self.log {
            Some(Log::Full(log)) => log.tick(tick, states, inputs, broadcasts, up),
            Some(Log::Sealed(log)) => log.tick(tick, hash(), states, up),
            None => Ok(()),
        }
    }

    /// The tuning in effect from `tick` on, recorded before that tick's frame.
    pub fn retuned(&mut self, tick: u64, tuning: &protocol::Tuning) -> std::io::Result<()> {
        let r = protocol::Retuned {
            tick,
            tuning: *tuning,
        };
        match &mut self.log {
            Some(Log::Full(log)) => log.retuned(&r),
            Some(Log::Sealed(log)) => log.retuned(&r),
            None => Ok(()),
        }
    }

    pub fn finish(mut self) -> std::io::Result<()> {
        match self.log {
            Some(Log::Full(log)) => log.finish()?,
            Some(Log::Sealed(log)) => log.finish()?,
            None => {}
        }
        self.trajectory.flush()?;
        self.contacts.flush()?;
        self.energy.flush()
    }
}

/// The header of a recording of `scenario`, resolved (the obstacle's position and the lattice
/// spacing filled in, as the world resolves them) so that bincode, which writes no field names,
/// reads back every field.
fn header(scenario: &Scenario, mode: Mode) -> std::io::Result<runlog::Header> {
    let mut scenario = scenario.clone();
    if scenario.obstacle.is_none() {
        let (_, obstacle) = crate::initial_conditions(&scenario).map_err(std::io::Error::other)?;
        scenario.obstacle = Some(obstacle);
    }
    scenario.spacing.get_or_insert(scenario.lattice_spacing());
    Ok(runlog::Header {
        format_version: runlog::FORMAT_VERSION,
        protocol_version: protocol::shm::PROTOCOL_VERSION,
        mode,
        scenario,
    })
}
