//! The sealed recording a finished run keeps: per tick a hash and what the control law does not
//! explain, the full state every K ticks, in lz4-compressed blocks of K ticks.

use super::framing::{FrameWriter, config};
use super::{Header, SEALED_MAGIC, SealedFrame};
use protocol::{ControlInput, RobotState, ScaleBroadcast};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A decompressed block larger than this is taken as corruption rather than allocated.
const MAX_BLOCK: usize = 1 << 30;

/// One tick of a sealed recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct SealedTick {
    pub tick: u64,
    /// [`crate::World::running_hash`] at this tick: the trajectory up to and including its state.
    pub hash: u64,
    /// The full state, at every key tick.
    pub key: Option<Vec<RobotState>>,
    pub down: Vec<u32>,
    /// The inputs that differ from the control law's, by robot index.
    pub inputs: Vec<(u32, ControlInput)>,
    /// The broadcasts made at this tick, when they differ from the control law's.
    pub broadcasts: Option<Vec<ScaleBroadcast>>,
}

/// What sealing kept of a full recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SealStats {
    pub ticks: u64,
    /// Inputs the control law did not reproduce (faults, late inputs, restarted agents).
    pub inputs_kept: u64,
    /// Ticks whose broadcasts the control law did not reproduce.
    pub broadcasts_kept: u64,
}

/// True when two inputs are the same to the bit (so -0.0 and 0.0 differ, as they may downstream).
pub(super) fn same_input(a: &ControlInput, b: &ControlInput) -> bool {
    let floats = |c: &ControlInput| {
        [
            c.u[0], c.u[1], c.u[2], c.s_norm, c.d_norm, c.tank, c.paid, c.refused, c.filled,
        ]
        .map(f64::to_bits)
    };
    (a.tick, a.robot, a.limited) == (b.tick, b.robot, b.limited) && floats(a) == floats(b)
}

/// True when two lists of broadcasts are the same to the bit, in the same order.
pub(super) fn same_broadcasts(a: &[ScaleBroadcast], b: &[ScaleBroadcast]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            (p.effective_tick, p.sender, p.reserved) == (q.effective_tick, q.sender, q.reserved)
                && p.alpha.to_bits() == q.alpha.to_bits()
                && p.gamma.to_bits() == q.gamma.to_bits()
        })
}

pub(super) fn decode_block(bytes: &[u8]) -> Result<Vec<SealedTick>, String> {
    let size = bytes
        .get(..4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize);
    if size.is_none_or(|s| s > MAX_BLOCK) {
        return Err("implausible block size".into());
    }
    let raw = lz4_flex::decompress_size_prepended(bytes).map_err(|e| e.to_string())?;
    let (ticks, _) =
        bincode::serde::decode_from_slice(&raw, config()).map_err(|e| e.to_string())?;
    Ok(ticks)
}

/// Writes a sealed recording, one block per `key_every` ticks.
pub(super) struct SealedWriter {
    out: FrameWriter,
    key_every: u64,
    block: Vec<SealedTick>,
    raw: Vec<u8>,
}

impl SealedWriter {
    pub(super) fn create(path: &Path, header: Header, key_every: u64) -> std::io::Result<Self> {
        let mut out = FrameWriter::create(path, SEALED_MAGIC)?;
        out.frame(&SealedFrame::Header {
            header: Box::new(header),
            key_every,
        })?;
        Ok(Self {
            out,
            key_every,
            block: Vec::new(),
            raw: Vec::new(),
        })
    }

    pub(super) fn is_key(&self, tick: u64) -> bool {
        tick % self.key_every == 0
    }

    pub(super) fn tick(&mut self, t: SealedTick) -> std::io::Result<()> {
        self.block.push(t);
        if self.block.len() as u64 >= self.key_every {
            self.flush_block()?;
        }
        Ok(())
    }

    /// A live change of the tuning: the ticks before it go out first, so that a reader meets it
    /// before the block that holds its tick.
    pub(super) fn retuned(&mut self, r: &protocol::Retuned) -> std::io::Result<()> {
        self.flush_block()?;
        self.out.frame(&SealedFrame::Retuned(r.clone()))
    }

    fn flush_block(&mut self) -> std::io::Result<()> {
        if self.block.is_empty() {
            return Ok(());
        }
        self.raw.clear();
        bincode::serde::encode_into_std_write(&self.block, &mut self.raw, config())
            .map_err(std::io::Error::other)?;
        self.block.clear();
        self.out
            .frame(&SealedFrame::Block(lz4_flex::compress_prepend_size(
                &self.raw,
            )))
    }

    pub(super) fn finish(mut self) -> std::io::Result<()> {
        self.flush_block()?;
        self.out.finish()
    }
}

/// Writes a sealed recording directly, for a run whose inputs and broadcasts are the control
/// law's by construction: no tick keeps an exception.
pub struct SealedRunLogWriter {
    out: SealedWriter,
}

impl SealedRunLogWriter {
    /// `header` is the full recording's; the sealed format version replaces its own.
    pub fn create(path: &Path, header: Header, key_every: u64) -> std::io::Result<Self> {
        let header = Header {
            format_version: super::SEALED_VERSION,
            ..header
        };
        let out = SealedWriter::create(path, header, key_every.max(1))?;
        Ok(Self { out })
    }

    /// Tick `tick`: `hash` is [`crate::World::running_hash`] at it.
    pub fn tick(
        &mut self,
        tick: u64,
        hash: u64,
        states: &[RobotState],
        up: &[bool],
    ) -> std::io::Result<()> {
        let key = self.out.is_key(tick).then(|| states.to_vec());
        self.out.tick(SealedTick {
            tick,
            hash,
            key,
            down: (0..up.len() as u32).filter(|&i| !up[i as usize]).collect(),
            inputs: Vec::new(),
            broadcasts: None,
        })
    }

    /// A live change of the tuning, in effect from its tick.
    pub fn retuned(&mut self, r: &protocol::Retuned) -> std::io::Result<()> {
        self.out.retuned(r)
    }

    pub fn finish(self) -> std::io::Result<()> {
        self.out.finish()
    }
}
