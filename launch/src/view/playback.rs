//! `launch replay DIR --view`: a finished run served to Foxglove with its playback control (play,
//! pause, seek, speed). Each mode's recording is replayed once through the world into view
//! frames; the server then plays them on simulated time.

use super::channels::{LogTime, ModeChannels};
use super::server::{ViewError, ViewOptions};
use foxglove::websocket::{
    Capability, PlaybackCommand, PlaybackControlRequest, PlaybackState, PlaybackStatus,
    ServerListener,
};
use foxglove::{Context, WebSocketServer};
use protocol::{Mode, Scenario};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use world::view::ViewFrame;

/// Most frames kept per mode: a longer run keeps every few ticks instead.
const MAX_FRAMES: u64 = 20_000;

/// One mode of a recording, as view frames.
pub struct Track {
    pub mode: Mode,
    scenario: Scenario,
    obstacle: [f64; 3],
    frames: Vec<ViewFrame>,
}

impl Track {
    /// The frames of a recording: every `every`-th tick (more apart when it has more than
    /// `MAX_FRAMES` of them) and the last.
    pub fn load(mode: Mode, log: &Path, every: u64) -> Result<Self, world::runlog::RunLogError> {
        let mut frames = Vec::new();
        let mut setting = None;
        world::runlog::replay_observed(log, &crate::inprocess::ReferenceLaw, |w, step| {
            let every = every.max(w.ticks().div_ceil(MAX_FRAMES)).max(1);
            if w.tick() % every == 0 || w.tick() + 1 == w.ticks() {
                frames.push(ViewFrame::of(w, &step.inputs));
            }
            setting.get_or_insert_with(|| (w.scenario().clone(), w.obstacle()));
            Ok(())
        })?;
        let (scenario, obstacle) = setting.unwrap_or_default();
        Ok(Self {
            mode,
            scenario,
            obstacle,
            frames,
        })
    }

    /// The last frame at or before `ns` of simulated time.
    fn at(&self, ns: u64) -> Option<usize> {
        let k = self.frames.partition_point(|f| ns_of(f.header.t) <= ns);
        k.checked_sub(1)
    }
}

fn ns_of(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// Every recording of a run directory, loaded in parallel.
pub fn load_all(logs: &[(Mode, PathBuf)], every: u64) -> anyhow::Result<Vec<Track>> {
    std::thread::scope(|s| {
        let handles: Vec<_> = logs
            .iter()
            .map(|(m, p)| s.spawn(move || Track::load(*m, p, every)))
            .collect();
        handles
            .into_iter()
            .map(|h| Ok(h.join().expect("a replay thread panicked")?))
            .collect()
    })
}

/// Where playback stands: what the client asked, and the time it reached.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Clock {
    status: PlaybackStatus,
    speed: f32,
    now: u64,
    end: u64,
    /// A seek not yet shown.
    seeked: bool,
}

impl Clock {
    /// Applies a client's request.
    fn apply(&mut self, r: &PlaybackControlRequest) {
        if let Some(t) = r.seek_time {
            self.now = t.min(self.end);
            self.seeked = true;
        }
        if r.playback_speed.is_finite() && r.playback_speed > 0.0 {
            self.speed = r.playback_speed;
        }
        self.status = match r.playback_command {
            PlaybackCommand::Play if self.now >= self.end => PlaybackStatus::Ended,
            PlaybackCommand::Play => PlaybackStatus::Playing,
            PlaybackCommand::Pause => PlaybackStatus::Paused,
        };
    }

    /// Moves on by `wall` of wall time when playing.
    fn advance(&mut self, wall: Duration) {
        if self.status != PlaybackStatus::Playing {
            return;
        }
        let step = (wall.as_secs_f64() * f64::from(self.speed) * 1e9) as u64;
        self.now = self.now.saturating_add(step).min(self.end);
        if self.now >= self.end {
            self.status = PlaybackStatus::Ended;
        }
    }

    fn state(&self, request_id: Option<String>) -> PlaybackState {
        PlaybackState {
            status: self.status,
            current_time: self.now,
            playback_speed: self.speed,
            did_seek: self.seeked,
            request_id,
        }
    }
}

/// Takes the client's playback requests.
struct Listener(Arc<Mutex<Clock>>);

impl ServerListener for Listener {
    fn on_playback_control_request(&self, r: PlaybackControlRequest) -> Option<PlaybackState> {
        let mut c = self.0.lock().unwrap_or_else(|e| e.into_inner());
        c.apply(&r);
        Some(c.state(Some(r.request_id)))
    }
}

/// Serves the tracks until `stop`, paused at their start.
pub fn serve(tracks: Vec<Track>, options: ViewOptions, stop: &AtomicBool) -> Result<(), ViewError> {
    if !(options.rate.is_finite() && options.rate > 0.0) {
        return Err(ViewError::Rate(options.rate));
    }
    let end = tracks
        .iter()
        .filter_map(|t| t.frames.last())
        .map(|f| ns_of(f.header.t))
        .max()
        .unwrap_or(0);
    let clock = Arc::new(Mutex::new(Clock {
        status: PlaybackStatus::Paused,
        speed: 1.0,
        now: 0,
        end,
        seeked: true,
    }));
    let ctx = Context::new();
    let addr = options.addr;
    let server = WebSocketServer::new()
        .name("swarm-passivity replay")
        .bind(addr.ip().to_string(), addr.port())
        .capabilities([Capability::PlaybackControl, Capability::Time])
        .playback_time_range(0, end)
        .listener(Arc::new(Listener(clock.clone())))
        .context(&ctx)
        .start_blocking()
        .map_err(|source| ViewError::Serve { addr, source })?;
    eprintln!(
        "view: Foxglove WebSocket on ws://{}:{} (a recording: play, pause and seek in Foxglove)",
        addr.ip(),
        server.port()
    );
    let mut shown: Vec<(ModeChannels, &Track, Option<usize>)> = tracks
        .iter()
        .map(|t| {
            let ch = ModeChannels::new(&ctx, &t.scenario, t.mode, LogTime::Simulated)
                .with_obstacle(t.obstacle);
            (ch, t, None)
        })
        .collect();
    let period = Duration::from_secs_f64(1.0 / options.rate);
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(period);
        let (now, seeked, ended) = {
            let mut c = clock.lock().unwrap_or_else(|e| e.into_inner());
            let was = c.status;
            c.advance(period);
            let ended = was == PlaybackStatus::Playing && c.status == PlaybackStatus::Ended;
            let seeked = std::mem::take(&mut c.seeked);
            if ended {
                server.broadcast_playback_state(c.state(None));
            }
            (c.now, seeked, ended)
        };
        for (ch, track, last) in &mut shown {
            let k = track.at(now);
            if k.is_some() && (k != *last || seeked || ended) {
                if seeked {
                    ch.reset();
                }
                ch.log(&track.frames[k.unwrap_or(0)]);
                *last = k;
            }
        }
        server.broadcast_time(now);
    }
    let _ = server.stop();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(command: PlaybackCommand, speed: f32, seek: Option<u64>) -> PlaybackControlRequest {
        PlaybackControlRequest {
            playback_command: command,
            playback_speed: speed,
            seek_time: seek,
            request_id: "r".into(),
        }
    }

    #[test]
    fn the_clock_plays_pauses_seeks_and_ends() {
        let mut c = Clock {
            status: PlaybackStatus::Paused,
            speed: 1.0,
            now: 0,
            end: 10_000_000_000,
            seeked: false,
        };
        c.advance(Duration::from_secs(1));
        assert_eq!(c.now, 0, "paused");
        c.apply(&request(PlaybackCommand::Play, 2.0, None));
        c.advance(Duration::from_millis(500));
        assert_eq!(c.now, 1_000_000_000, "at twice the wall time");
        c.apply(&request(PlaybackCommand::Pause, 2.0, Some(7_000_000_000)));
        assert!(c.seeked && c.status == PlaybackStatus::Paused && c.now == 7_000_000_000);
        c.apply(&request(PlaybackCommand::Play, 1.0, None));
        c.advance(Duration::from_secs(5));
        assert_eq!((c.now, c.status), (c.end, PlaybackStatus::Ended));
        c.apply(&request(PlaybackCommand::Play, 1.0, Some(u64::MAX)));
        assert_eq!(c.now, c.end, "a seek past the end stops at the end");
    }

    #[test]
    fn a_track_shows_the_last_frame_at_or_before_the_time() {
        let frames = [0.0, 0.5, 1.0]
            .iter()
            .map(|&t| {
                let mut f = ViewFrame::default();
                f.header.t = t;
                f
            })
            .collect();
        let t = Track {
            mode: Mode::Tunable,
            scenario: Scenario::default(),
            obstacle: [0.0; 3],
            frames,
        };
        assert_eq!(t.at(0), Some(0));
        assert_eq!(t.at(499_999_999), Some(0));
        assert_eq!(t.at(500_000_000), Some(1));
        assert_eq!(t.at(u64::MAX), Some(2));
    }
}
