//! Foxglove: a run's 3-D scene and plots as Foxglove's own messages, served live over the
//! Foxglove WebSocket protocol (`launch run --view`) or written to MCAP (`launch export
//! --mcap`) through the same channels, with Foxglove's SDK.

mod channels;
mod live;
mod playback;
mod plots;
mod scene;
mod server;
mod tuning;

pub use channels::{LogTime, ModeChannels, TOPICS, topic, topics};
pub use live::Followers;
pub use playback::{Track, load_all, serve};
pub use plots::{AlphaPlot, BarycenterPlot, Contact, EnergyPlot, TankPlot, TimingPlot, TuningPlot};
pub use scene::{ROOT_FRAME, SceneState, alpha_color, mode_offset, transforms};
pub use server::{PacedView, ViewError, ViewOptions, ViewServer};
pub use tuning::{LiveTuning, Wanted};
