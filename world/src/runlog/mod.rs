//! The recording of a run, `<mode>/run.log`, and its replay.
//!
//! A recording comes in one of two formats, both made of checksummed frames (`framing`):
//! - **full** (format 3, magic `SWPRLOG3`), written by the world while a run goes: a [`Header`],
//!   then one [`TickFrame`] per tick (the state the agents saw, their inputs, their broadcasts);
//! - **sealed** (format 4, magic `SWPRLOG4`), made from a full one when the run ends
//!   ([`seal`]): per tick the trajectory hash, the robots down, and only the inputs and broadcasts
//!   that differ from what the reference control law gives on the replayed state; every
//!   `key_every`-th tick the full state. Blocks of ticks are lz4-compressed.
//!
//! In both, a live change of the tuning is a frame of its own ([`protocol::Retuned`]) before
//! the tick it takes effect at; replay puts it in effect at that tick.
//!
//! [`replay()`] reads either: it drives the world again from the recorded inputs (a sealed
//! recording's are re-derived by the control law and corrected by its exceptions), and checks
//! every tick (a full recording's every state bit for bit; a sealed one's hash at every tick and
//! its key states bit for bit).

mod framing;
mod full;
mod replay;
mod sealed;

pub use full::RunLogWriter;
pub use replay::{Law, Predict, replay, replay_observed, replay_to_csv, seal};
pub use sealed::{SealStats, SealedRunLogWriter};

use framing::FrameReader;
use protocol::{ControlInput, Mode, RobotState, ScaleBroadcast, Scenario};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::Path;

/// The format the world writes (2: protocol v2's ControlInput, tank fields; 3: the robots down
/// at each tick).
pub const FORMAT_VERSION: u32 = 3;
/// The format a finished run keeps.
pub const SEALED_VERSION: u32 = 4;
const FULL_MAGIC: &[u8; 8] = b"SWPRLOG3";
const SEALED_MAGIC: &[u8; 8] = b"SWPRLOG4";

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
    /// The tuning that takes effect at tick k, when it changes there (a frame of its own).
    #[serde(skip)]
    pub retuned: Option<protocol::Tuning>,
}

/// Which of the two formats a recording is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Full,
    Sealed { key_every: u64 },
}

/// Why a recording cannot be read or replayed.
#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    #[error("{path}")]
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
    #[error(
        "{path}: recording format version {found}, this program reads {FORMAT_VERSION} (full) and {SEALED_VERSION} (sealed)"
    )]
    Version { path: String, found: u32 },
    #[error("{path}: frame {frame} holds tick {got}, expected tick {expected}")]
    TickOrder {
        path: String,
        frame: u64,
        expected: u64,
        got: u64,
    },
    #[error("{path}: tick {tick}: robot {robot}'s recorded state differs from the re-derived one")]
    Diverged {
        path: String,
        tick: u64,
        robot: usize,
    },
    #[error(
        "{path}: tick {tick}: the re-derived trajectory's hash differs from the recorded one (a sealed recording replays with the control law of the build that made it)"
    )]
    HashDiffers { path: String, tick: u64 },
    #[error("{path}: the recording ends after tick {last} of {ticks}")]
    Incomplete { path: String, last: u64, ticks: u64 },
    #[error("{path}: is sealed; its ticks are read by replaying it")]
    Sealed { path: String },
    /// The world refused the recording's tick `tick`; the source names the tick too.
    #[error("{path}")]
    World {
        path: String,
        tick: u64,
        #[source]
        source: Box<crate::WorldError>,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum FullFrame {
    Header(Box<Header>),
    Tick(TickFrame),
    /// Appended: recordings without live changes read as before.
    Retuned(protocol::Retuned),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum SealedFrame {
    Header {
        header: Box<Header>,
        key_every: u64,
    },
    /// lz4 (size prepended) of the bincode of a `Vec<sealed::SealedTick>`.
    Block(Vec<u8>),
    /// Before the block that holds its tick.
    Retuned(protocol::Retuned),
}

/// Reads a recording frame by frame.
pub struct RunLogReader {
    frames: FrameReader,
    format: Format,
    pending: VecDeque<sealed::SealedTick>,
    /// Live changes of the tuning read ahead of their ticks.
    retuned: VecDeque<protocol::Retuned>,
    pub header: Header,
}

impl RunLogReader {
    pub fn open(path: &Path) -> Result<Self, RunLogError> {
        let (mut frames, magic) = FrameReader::open(path)?;
        let name = frames.path.clone();
        let version = |found| RunLogError::Version { path: name, found };
        let (header, format) = match &magic {
            FULL_MAGIC => match frames.next::<FullFrame>()? {
                Some(FullFrame::Header(h)) => (*h, Format::Full),
                _ => return Err(frames.corrupted(8, "the first frame is not a header".into())),
            },
            SEALED_MAGIC => match frames.next::<SealedFrame>()? {
                Some(SealedFrame::Header { header, key_every }) if key_every > 0 => {
                    (*header, Format::Sealed { key_every })
                }
                _ => return Err(frames.corrupted(8, "the first frame is not a header".into())),
            },
            _ => return Err(version((magic[7] as char).to_digit(10).unwrap_or(0))),
        };
        let expected = match format {
            Format::Full => FORMAT_VERSION,
            Format::Sealed { .. } => SEALED_VERSION,
        };
        if header.format_version != expected {
            return Err(version(header.format_version));
        }
        Ok(Self {
            frames,
            format,
            pending: VecDeque::new(),
            retuned: VecDeque::new(),
            header,
        })
    }

    pub fn path(&self) -> &str {
        &self.frames.path
    }

    pub fn format(&self) -> Format {
        self.format
    }

    /// The next tick frame of a full recording, or None at its end.
    pub fn next_tick(&mut self) -> Result<Option<TickFrame>, RunLogError> {
        if self.format != Format::Full {
            return Err(RunLogError::Sealed {
                path: self.frames.path.clone(),
            });
        }
        loop {
            match self.frames.next::<FullFrame>()? {
                None => return Ok(None),
                Some(FullFrame::Tick(mut t)) => {
                    t.retuned = self.retuned_at(t.tick);
                    return Ok(Some(t));
                }
                Some(FullFrame::Retuned(r)) => self.retuned.push_back(r),
                Some(FullFrame::Header(_)) => return Err(self.second_header()),
            }
        }
    }

    /// The tuning that takes effect at `tick`, if the recording changes it there.
    fn retuned_at(&mut self, tick: u64) -> Option<protocol::Tuning> {
        let mut at = None;
        while self.retuned.front().is_some_and(|r| r.tick <= tick) {
            at = self.retuned.pop_front().map(|r| r.tuning);
        }
        at
    }

    /// The next tick of a sealed recording, or None at its end.
    fn next_sealed(&mut self) -> Result<Option<sealed::SealedTick>, RunLogError> {
        while self.pending.is_empty() {
            let start = self.frames.offset();
            match self.frames.next::<SealedFrame>()? {
                None => return Ok(None),
                Some(SealedFrame::Block(bytes)) => {
                    let ticks = sealed::decode_block(&bytes)
                        .map_err(|reason| self.frames.corrupted(start, reason))?;
                    self.pending.extend(ticks);
                }
                Some(SealedFrame::Retuned(r)) => self.retuned.push_back(r),
                Some(SealedFrame::Header { .. }) => return Err(self.second_header()),
            }
        }
        Ok(self.pending.pop_front())
    }

    fn second_header(&self) -> RunLogError {
        RunLogError::Corrupted {
            path: self.frames.path.clone(),
            frame: self.frame_index(),
            offset: self.frames.offset(),
            reason: "a second header".into(),
        }
    }

    /// Index of the frame read last (the header is frame 0).
    pub fn frame_index(&self) -> u64 {
        self.frames.frame.saturating_sub(1)
    }
}

/// True when two states are the same to the bit.
fn bits_equal(a: &RobotState, b: &RobotState) -> bool {
    a.x.iter()
        .chain(&a.v)
        .zip(b.x.iter().chain(&b.v))
        .all(|(p, q)| p.to_bits() == q.to_bits())
}
