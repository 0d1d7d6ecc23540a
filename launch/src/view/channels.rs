//! A mode's Foxglove channels, and one frame logged to all of them. The same channels feed a
//! live WebSocket server and an MCAP file: only the context's sink differs.

use super::plots::{self, AlphaPlot, BarycenterPlot, EnergyPlot, TankPlot, TimingPlot, TuningPlot};
use super::scene::{SceneState, transforms};
use foxglove::messages::{FrameTransforms, SceneUpdate};
use foxglove::{Channel, Context};
use protocol::{Mode, Scenario};
use std::collections::BTreeMap;
use std::sync::Arc;
use world::view::ViewFrame;

/// The topics of a mode, suffixes of `/<mode>/`.
pub const TOPICS: &[&str] = &[
    "scene",
    "tf",
    "alpha",
    "energy",
    "tanks",
    "timing",
    "barycenter",
    "tuning",
];

/// The topic `/<mode>/<suffix>`.
pub fn topic(mode: Mode, suffix: &str) -> String {
    format!("/{mode}/{suffix}")
}

/// Every topic the given modes advertise.
pub fn topics(modes: &[Mode]) -> Vec<String> {
    modes
        .iter()
        .flat_map(|&m| TOPICS.iter().map(move |s| topic(m, s)))
        .collect()
}

/// When a message is logged: now (live), or at the frame's simulated time (a file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogTime {
    Now,
    Simulated,
}

/// One mode's channels and what its scene remembers.
pub struct ModeChannels {
    mode: Mode,
    scenario: Scenario,
    obstacle: [f64; 3],
    state: SceneState,
    scene: Channel<SceneUpdate>,
    tf: Channel<FrameTransforms>,
    alpha: Channel<AlphaPlot>,
    energy: Channel<EnergyPlot>,
    tanks: Channel<TankPlot>,
    timing: Channel<TimingPlot>,
    barycenter: Channel<BarycenterPlot>,
    tuning: Channel<TuningPlot>,
    time: LogTime,
    counts: BTreeMap<String, u64>,
}

impl ModeChannels {
    /// The channels of `mode` on `ctx`, for a run of `scenario` (resolved: the obstacle placed).
    pub fn new(ctx: &Arc<Context>, scenario: &Scenario, mode: Mode, time: LogTime) -> Self {
        let ch = |s: &str| ctx.channel_builder(topic(mode, s));
        Self {
            mode,
            scenario: scenario.clone(),
            obstacle: scenario.obstacle.unwrap_or_default(),
            state: SceneState::default(),
            scene: ch("scene").build(),
            tf: ch("tf").build(),
            alpha: ch("alpha").build(),
            energy: ch("energy").build(),
            tanks: ch("tanks").build(),
            timing: ch("timing").build(),
            barycenter: ch("barycenter").build(),
            tuning: ch("tuning").build(),
            time,
            counts: BTreeMap::new(),
        }
    }

    /// Forgets what the scene remembers (the barycentre's path), as after a seek.
    pub fn reset(&mut self) {
        self.state = SceneState::default();
    }

    /// Messages logged so far, by topic.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Places the obstacle where the world put it.
    pub fn with_obstacle(mut self, at: [f64; 3]) -> Self {
        self.obstacle = at;
        self
    }

    /// Logs one frame to every channel.
    pub fn log(&mut self, frame: &ViewFrame) {
        let s = &self.scenario;
        let ns = (frame.header.t.max(0.0) * 1e9).round() as u64;
        macro_rules! log {
            ($ch:expr, $msg:expr) => {{
                match self.time {
                    LogTime::Now => $ch.log(&$msg),
                    LogTime::Simulated => $ch.log_with_time(&$msg, ns),
                }
                *self.counts.entry($ch.topic().to_string()).or_default() += 1;
            }};
        }
        log!(self.tf, transforms(s, self.mode, frame.header.t));
        let scene = self.state.update(frame, s, self.mode, self.obstacle);
        log!(self.scene, scene);
        log!(self.alpha, plots::alpha(frame, s));
        log!(self.energy, plots::energy(frame));
        log!(self.tanks, plots::tanks(frame));
        log!(self.timing, plots::timing(frame));
        if let Some(b) = plots::barycenter(frame) {
            log!(self.barycenter, b);
        }
        log!(self.tuning, plots::tuning(frame));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/foxglove-layout.json parses, and names only topics the view advertises.
    #[test]
    fn the_shipped_layout_names_only_topics_the_view_advertises() {
        let text = include_str!("../../../docs/foxglove-layout.json");
        let layout: serde_json::Value = serde_json::from_str(text).unwrap();
        let advertised = topics(&Mode::ALL);
        let mut named = 0;
        for panel in layout["configById"].as_object().unwrap().values() {
            let scene = panel["topics"]
                .as_object()
                .into_iter()
                .flat_map(|t| t.keys());
            let plots = panel["paths"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|p| p["value"].as_str().unwrap().split('.').next().unwrap());
            for t in scene.map(String::as_str).chain(plots) {
                assert!(advertised.iter().any(|a| a == t), "{t} is not advertised");
                named += 1;
            }
        }
        assert!(named > 10, "only {named} topics named");
    }
}
