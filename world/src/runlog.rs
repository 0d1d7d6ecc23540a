//! The full-resolution recording of a run, `<mode>/run.log`, and its replay.
//!
//! Layout: the 8-byte magic `SWPRLOG3`, then frames `[u32 length][u32 crc32][bincode 2 payload]`
//! (little endian). The first frame is a [`Header`]; every further frame is one tick's
//! [`TickFrame`]: the state the agents saw, their inputs and their broadcasts.

use crate::{ModeOutcome, World, WorldError};
use protocol::{ControlInput, Mode, RobotState, ScaleBroadcast, Scenario};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

/// Bumped whenever the frame layout changes (2: protocol v2's ControlInput, tank fields; 3: the
/// robots down at each tick).
pub const FORMAT_VERSION: u32 = 3;
const MAGIC: &[u8; 8] = b"SWPRLOG3";
/// Frames larger than this are taken as corruption rather than allocated.
const MAX_FRAME: u32 = 1 << 30;

/// What a recording is of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format_version: u32,
    pub protocol_version: u32,
    pub mode: Mode,
    pub scenario: Scenario,
}

/// One tick: the state at tick k, every robot's input for k, the broadcasts made at k.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickFrame {
    pub tick: u64,
    pub states: Vec<RobotState>,
    pub inputs: Vec<ControlInput>,
    pub broadcasts: Vec<ScaleBroadcast>,
    /// The robots that are down at tick k (their inputs are the world's brake, -b v_i).
    pub down: Vec<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Frame {
    Header(Box<Header>),
    Tick(TickFrame),
}

/// Why a recording cannot be read or replayed.
#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: not a run.log recording (bad magic)")]
    Magic(String),
    #[error("{path}: frame {frame} is truncated at byte {offset}")]
    Truncated {
        path: String,
        frame: u64,
        offset: u64,
    },
    #[error("{path}: frame {frame} at byte {offset} is corrupted ({reason})")]
    Corrupted {
        path: String,
        frame: u64,
        offset: u64,
        reason: String,
    },
    #[error("{path}: recording format version {found}, this program reads {FORMAT_VERSION}")]
    Version { path: String, found: u32 },
    #[error("{path}: frame {frame} holds tick {got}, expected tick {expected}")]
    TickOrder {
        path: String,
        frame: u64,
        expected: u64,
        got: u64,
    },
    #[error(
        "{path}: frame {frame}: robot {robot}'s recorded state differs from the re-derived one"
    )]
    Diverged {
        path: String,
        frame: u64,
        robot: usize,
    },
    #[error("{path}: the recording ends after tick {last} of {ticks}")]
    Incomplete { path: String, last: u64, ticks: u64 },
    #[error("{path}: frame {frame}: {source}")]
    World {
        path: String,
        frame: u64,
        #[source]
        source: Box<WorldError>,
    },
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// Writes frames while a run goes.
pub struct RunLogWriter {
    out: BufWriter<File>,
    buf: Vec<u8>,
}

impl RunLogWriter {
    pub fn create(path: &Path, header: Header) -> std::io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 20, File::create(path)?);
        out.write_all(MAGIC)?;
        let mut w = Self {
            out,
            buf: Vec::new(),
        };
        w.frame(&Frame::Header(Box::new(header)))?;
        Ok(w)
    }

    fn frame(&mut self, f: &Frame) -> std::io::Result<()> {
        self.buf.clear();
        bincode::serde::encode_into_std_write(f, &mut self.buf, config())
            .map_err(std::io::Error::other)?;
        self.out.write_all(&(self.buf.len() as u32).to_le_bytes())?;
        self.out
            .write_all(&crc32fast::hash(&self.buf).to_le_bytes())?;
        self.out.write_all(&self.buf)
    }

    pub fn tick(
        &mut self,
        tick: u64,
        states: &[RobotState],
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
        up: &[bool],
    ) -> std::io::Result<()> {
        self.frame(&Frame::Tick(TickFrame {
            tick,
            states: states.to_vec(),
            inputs: inputs.to_vec(),
            broadcasts: broadcasts.to_vec(),
            down: (0..up.len() as u32).filter(|&i| !up[i as usize]).collect(),
        }))
    }

    pub fn finish(mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Reads a recording frame by frame.
pub struct RunLogReader {
    path: String,
    input: BufReader<File>,
    frame: u64,
    offset: u64,
    pub header: Header,
}

impl RunLogReader {
    pub fn open(path: &Path) -> Result<Self, RunLogError> {
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| RunLogError::Io {
            path: name.clone(),
            source,
        })?;
        let mut input = BufReader::with_capacity(1 << 20, file);
        let mut magic = [0u8; 8];
        if input.read_exact(&mut magic).is_err() || !magic.starts_with(b"SWPRLOG") {
            return Err(RunLogError::Magic(name));
        }
        if &magic != MAGIC {
            let found = (magic[7] as char).to_digit(10).unwrap_or(0);
            return Err(RunLogError::Version { path: name, found });
        }
        let mut r = Self {
            path: name,
            input,
            frame: 0,
            offset: 8,
            header: Header {
                format_version: 0,
                protocol_version: 0,
                mode: Mode::Nominal,
                scenario: Scenario::default(),
            },
        };
        match r.next_frame()? {
            Some(Frame::Header(h)) => {
                if h.format_version != FORMAT_VERSION {
                    return Err(RunLogError::Version {
                        path: r.path,
                        found: h.format_version,
                    });
                }
                r.header = *h;
                Ok(r)
            }
            _ => Err(RunLogError::Corrupted {
                path: r.path,
                frame: 0,
                offset: 8,
                reason: "the first frame is not a header".into(),
            }),
        }
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// Reads exactly `buf.len()` bytes; Ok(false) at a clean end of file before the first byte.
    fn read_exact_or_end(&mut self, buf: &mut [u8], at_start: bool) -> Result<bool, RunLogError> {
        let mut got = 0;
        while got < buf.len() {
            match self.input.read(&mut buf[got..]) {
                Ok(0) if got == 0 && at_start => return Ok(false),
                Ok(0) => {
                    return Err(RunLogError::Truncated {
                        path: self.path.clone(),
                        frame: self.frame,
                        offset: self.offset + got as u64,
                    });
                }
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(RunLogError::Io {
                        path: self.path.clone(),
                        source,
                    });
                }
            }
        }
        Ok(true)
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, RunLogError> {
        let start = self.offset;
        let mut head = [0u8; 8];
        if !self.read_exact_or_end(&mut head, true)? {
            return Ok(None);
        }
        let len = u32::from_le_bytes(head[..4].try_into().expect("4 bytes"));
        let crc = u32::from_le_bytes(head[4..].try_into().expect("4 bytes"));
        let (path, frame) = (self.path.clone(), self.frame);
        let corrupted = move |reason: String| RunLogError::Corrupted {
            path,
            frame,
            offset: start,
            reason,
        };
        if len > MAX_FRAME {
            return Err(corrupted(format!("length {len} is implausible")));
        }
        self.offset += 8;
        let mut payload = vec![0u8; len as usize];
        self.read_exact_or_end(&mut payload, false)?;
        if crc32fast::hash(&payload) != crc {
            return Err(corrupted("checksum mismatch".into()));
        }
        let decoded = bincode::serde::decode_from_slice::<Frame, _>(&payload, config());
        let (frame, _) = decoded.map_err(|e| corrupted(e.to_string()))?;
        self.offset += len as u64;
        self.frame += 1;
        Ok(Some(frame))
    }

    /// The next tick frame, or None at the end of the recording.
    pub fn next_tick(&mut self) -> Result<Option<TickFrame>, RunLogError> {
        match self.next_frame()? {
            None => Ok(None),
            Some(Frame::Tick(t)) => Ok(Some(t)),
            Some(Frame::Header(_)) => Err(RunLogError::Corrupted {
                path: self.path.clone(),
                frame: self.frame - 1,
                offset: self.offset,
                reason: "a second header".into(),
            }),
        }
    }

    /// Index of the frame read last (the header is frame 0).
    pub fn frame_index(&self) -> u64 {
        self.frame.saturating_sub(1)
    }
}

/// Re-derives a mode's outcome from its recording alone: the recorded scenario, inputs and
/// broadcasts drive the world again, and every recorded state must match bit for bit.
pub fn replay(path: &Path) -> Result<ModeOutcome, RunLogError> {
    replay_observed(path, |_, _| Ok(()))
}

/// [`replay`], calling `observe` with the world at tick k and frame k before each step.
pub fn replay_observed(
    path: &Path,
    mut observe: impl FnMut(&World, &TickFrame) -> std::io::Result<()>,
) -> Result<ModeOutcome, RunLogError> {
    let mut log = RunLogReader::open(path)?;
    let h = log.header.clone();
    let name = log.path().to_string();
    let world_err = |frame: u64| {
        let name = name.clone();
        move |source| RunLogError::World {
            path: name,
            frame,
            source: Box::new(source),
        }
    };
    let mut world = World::new(&h.scenario, h.mode).map_err(world_err(0))?;
    while let Some(f) = log.next_tick()? {
        let frame = log.frame_index();
        if f.tick != world.tick() {
            return Err(RunLogError::TickOrder {
                path: name,
                frame,
                expected: world.tick(),
                got: f.tick,
            });
        }
        if let Some(robot) = (0..world.states().len()).find(|&i| {
            f.states
                .get(i)
                .is_none_or(|s| !bits_equal(s, &world.states()[i]))
        }) {
            return Err(RunLogError::Diverged {
                path: name,
                frame,
                robot,
            });
        }
        for i in 0..world.up().len() {
            let up = !f.down.contains(&(i as u32));
            if world.up()[i] != up {
                world.set_up(i, up, "as recorded");
            }
        }
        observe(&world, &f).map_err(|source| RunLogError::Io {
            path: name.clone(),
            source,
        })?;
        world
            .advance(&f.inputs, &f.broadcasts)
            .map_err(world_err(frame))?;
    }
    if !world.is_done() {
        return Err(RunLogError::Incomplete {
            path: name,
            last: world.tick().saturating_sub(1),
            ticks: world.ticks(),
        });
    }
    world.finish().map_err(world_err(log.frame_index()))
}

fn bits_equal(a: &RobotState, b: &RobotState) -> bool {
    a.x.iter()
        .chain(&a.v)
        .zip(b.x.iter().chain(&b.v))
        .all(|(p, q)| p.to_bits() == q.to_bits())
}
