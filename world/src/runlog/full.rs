//! The full recording the world writes while a run goes: every tick's state, inputs and
//! broadcasts.

use super::framing::FrameWriter;
use super::{FULL_MAGIC, FullFrame, Header, TickFrame};
use protocol::{ControlInput, RobotState, ScaleBroadcast};
use std::path::Path;

/// Writes frames while a run goes.
pub struct RunLogWriter {
    out: FrameWriter,
}

impl RunLogWriter {
    pub fn create(path: &Path, header: Header) -> std::io::Result<Self> {
        let mut out = FrameWriter::create(path, FULL_MAGIC)?;
        out.frame(&FullFrame::Header(Box::new(header)))?;
        Ok(Self { out })
    }

    pub fn tick(
        &mut self,
        tick: u64,
        states: &[RobotState],
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
        up: &[bool],
    ) -> std::io::Result<()> {
        self.out.frame(&FullFrame::Tick(TickFrame {
            tick,
            states: states.to_vec(),
            inputs: inputs.to_vec(),
            broadcasts: broadcasts.to_vec(),
            down: (0..up.len() as u32).filter(|&i| !up[i as usize]).collect(),
            retuned: None,
        }))
    }

    /// A live change of the tuning, in effect from its tick (written before that tick's frame).
    pub fn retuned(&mut self, r: &protocol::Retuned) -> std::io::Result<()> {
        self.out.frame(&FullFrame::Retuned(r.clone()))
    }

    pub fn finish(self) -> std::io::Result<()> {
        self.out.finish()
    }
}
