//! `launch export --mcap`: a run's recordings as an MCAP file for Foxglove, with Foxglove's SDK:
//! the same channels as the live view ([`crate::view`]): per mode a 3-D scene
//! (`foxglove.SceneUpdate`), its frame transform (`foxglove.FrameTransforms`) and the plots,
//! logged at simulated time. The recording is replayed through the world, so every figure is the
//! run's own.

use super::{ExportError, recordings};
use crate::view::{LogTime, ModeChannels};
use foxglove::Context;
use std::collections::BTreeMap;
use std::path::Path;
use world::view::ViewFrame;

/// Message counts per topic of an export.
pub type Counts = BTreeMap<String, u64>;

/// Writes `file` from the recordings in `dir`, one message per channel every `every` ticks and
/// at the last tick; MCAP chunks are lz4-compressed.
pub fn export_mcap(dir: &Path, file: &Path, every: u64) -> Result<Counts, ExportError> {
    let path = file.display().to_string();
    let logs = recordings(dir)?;
    let ctx = Context::new();
    let options =
        foxglove::McapWriteOptions::default().compression(Some(foxglove::McapCompression::Lz4));
    // An existing file is replaced, as before the SDK (its own constructor refuses one).
    let out = std::fs::File::create(file).map_err(|e| ExportError::Mcap {
        path: path.clone(),
        source: foxglove::FoxgloveError::from(e),
    })?;
    let mcap = ctx
        .mcap_writer_with_options(options)
        .create(std::io::BufWriter::new(out))
        .map_err(|source| ExportError::Mcap {
            path: path.clone(),
            source,
        })?;
    let mut counts = Counts::new();
    let every = every.max(1);
    for (mode, log) in logs {
        let mut channels: Option<ModeChannels> = None;
        let mut frame = ViewFrame::default();
        world::runlog::replay_observed(&log, &crate::inprocess::ReferenceLaw, |world, step| {
            let last = world.tick() + 1 == world.ticks();
            if world.tick() % every != 0 && !last {
                return Ok(());
            }
            let ch = channels.get_or_insert_with(|| {
                ModeChannels::new(&ctx, world.scenario(), mode, LogTime::Simulated)
                    .with_obstacle(world.obstacle())
            });
            frame.fill(world, &step.inputs);
            ch.log(&frame);
            Ok(())
        })?;
        if let Some(ch) = channels {
            counts.extend(ch.counts().clone());
        }
    }
    mcap.close()
        .map_err(|source| ExportError::Mcap { path, source })?;
    Ok(counts)
}
