//! The live view's Foxglove WebSocket server, and the pace at which a run offers it frames.

use super::channels::{LogTime, ModeChannels};
use super::tuning::LiveTuning;
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use protocol::{Mode, Scenario};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use world::view::ViewFrame;

/// Why the view could not start.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("invalid --view-rate {0}: must be a positive number of frames per second")]
    Rate(f64),
    #[error("serving the Foxglove view on {addr}")]
    Serve {
        addr: SocketAddr,
        #[source]
        source: foxglove::FoxgloveError,
    },
}

/// `--view ADDR --view-rate HZ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewOptions {
    pub addr: SocketAddr,
    /// Frames per wall-clock second, at most.
    pub rate: f64,
}

/// The Foxglove WebSocket server of a live run.
pub struct ViewServer {
    ctx: Arc<Context>,
    handle: Arc<WebSocketServerHandle>,
    options: ViewOptions,
    tuning: Option<Arc<LiveTuning>>,
}

impl ViewServer {
    /// Serves on `options.addr` (port 0: any free port); with `tuning`, offers the run's
    /// tunable parameters (Foxglove's parameters capability).
    pub fn start(options: ViewOptions, tuning: Option<Arc<LiveTuning>>) -> Result<Self, ViewError> {
        if !(options.rate.is_finite() && options.rate > 0.0) {
            return Err(ViewError::Rate(options.rate));
        }
        let ctx = Context::new();
        let addr = options.addr;
        let mut server = WebSocketServer::new()
            .name("swarm-passivity")
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx);
        if let Some(t) = &tuning {
            server = server.parameter_handler(t.clone());
        }
        let handle = Arc::new(
            server
                .start_blocking()
                .map_err(|source| ViewError::Serve { addr, source })?,
        );
        if let Some(t) = &tuning {
            t.attach(handle.clone());
        }
        Ok(Self {
            ctx,
            handle,
            options,
            tuning,
        })
    }

    /// The run's live tuning, when it offers one.
    pub fn tuning(&self) -> Option<&Arc<LiveTuning>> {
        self.tuning.as_ref()
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::new(self.options.addr.ip(), self.handle.port())
    }

    /// Frames per second, at most.
    pub fn rate(&self) -> f64 {
        self.options.rate
    }

    /// The channels of one mode of a run of `scenario`, paced at the view's rate.
    pub fn mode(&self, scenario: &Scenario, mode: Mode) -> PacedView {
        PacedView {
            channels: ModeChannels::new(&self.ctx, scenario, mode, LogTime::Now),
            period: Duration::from_secs_f64(1.0 / self.options.rate),
            last: None,
        }
    }

    /// Stops serving; clients are disconnected.
    pub fn stop(self) {
        if let Some(t) = &self.tuning {
            t.detach();
        }
        if let Ok(handle) = Arc::try_unwrap(self.handle) {
            let _ = handle.stop();
        }
    }
}

/// A mode's channels, taking at most one frame per period of wall time.
pub struct PacedView {
    channels: ModeChannels,
    period: Duration,
    last: Option<Instant>,
}

impl PacedView {
    /// Places the obstacle where the world put it.
    pub fn with_obstacle(mut self, at: [f64; 3]) -> Self {
        self.channels = self.channels.with_obstacle(at);
        self
    }

    /// Whether a frame is due now.
    pub fn due(&self) -> bool {
        self.last.is_none_or(|l| l.elapsed() >= self.period)
    }

    /// Logs the frame (the caller asked [`PacedView::due`], or it is the last).
    pub fn log(&mut self, frame: &ViewFrame) {
        self.last = Some(Instant::now());
        self.channels.log(frame);
    }
}
