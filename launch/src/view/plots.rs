//! The plottable channels of a mode, as messages whose schema the SDK derives: α and cost of
//! the robots in contact, the energy ledger, the tanks, the run's timing, and the tuning in
//! effect.

use super::scene::{barycenter_of, stamp};
use foxglove::messages::Timestamp;
use protocol::Scenario;
use protocol::shm::SnapshotEntry;
use world::view::ViewFrame;

/// One robot in contact.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct Contact {
    pub robot: u32,
    /// Its α in effect.
    pub alpha: f64,
    pub gamma: f64,
    /// f(α, s) = (κ_d Δ - α ‖s‖)², the cost α* minimises.
    pub cost: f64,
    pub s_norm: f64,
    pub obstacle_distance: f64,
}

/// `/<mode>/alpha`: the scales in effect, and every robot in contact.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct AlphaPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    /// Smallest and largest α in effect over the robots up.
    pub min: f64,
    pub max: f64,
    pub contact_robots: u32,
    /// The largest cost among the robots in contact (0 with none).
    pub cost_max: f64,
    pub contact: Vec<Contact>,
}

/// `/<mode>/energy`: the energy ledger, J.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct EnergyPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    pub h_s: f64,
    pub h0: f64,
    pub supplied: f64,
    pub dissipated: f64,
    pub injected: f64,
    /// H_s(0) + ∫ F^e·v dt - H_s(t).
    pub passivity_margin: f64,
}

/// `/<mode>/tuning`: the live-tunable parameters in effect (they change only when an operator
/// tunes a paced or real-time run).
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct TuningPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    pub tick: u64,
    pub kappa_d: f64,
    pub delta: f64,
    pub alpha_0: f64,
    pub alpha_min: f64,
    pub alpha_max: f64,
    pub f_c: f64,
    pub tank_max: f64,
    pub tank_fill: f64,
}

/// `/<mode>/tanks`: every robot's tank level (guarded mode; 0 otherwise), J.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct TankPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    pub min: f64,
    pub total: f64,
    pub levels: Vec<f64>,
}

/// `/<mode>/timing`: the run's progress and its timing so far.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct TimingPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    pub tick: u64,
    pub robots_down: u32,
    pub deadline_misses: u64,
    /// Input latency so far, µs (absent in process and before the first input).
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
}

/// `/<mode>/barycenter`: the barycentre of the robots up, m.
#[derive(Debug, Clone, PartialEq, foxglove::Encode)]
pub struct BarycenterPlot {
    pub timestamp: Timestamp,
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

pub fn alpha(frame: &ViewFrame, s: &Scenario) -> AlphaPlot {
    let mut p = agent::ControlParams::new(s);
    p.retune(&frame.header.tuning);
    let up = frame
        .robots
        .iter()
        .filter(|r| r.status == SnapshotEntry::UP);
    let (min, max) = up.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
        (lo.min(r.alpha), hi.max(r.alpha))
    });
    let contact: Vec<Contact> = frame
        .robots
        .iter()
        .enumerate()
        .filter(|(_, r)| r.contact != 0 && r.status == SnapshotEntry::UP)
        .map(|(i, r)| Contact {
            robot: i as u32,
            alpha: r.alpha,
            gamma: r.gamma,
            cost: agent::cost(r.alpha, r.s_norm, &p),
            s_norm: r.s_norm,
            obstacle_distance: r.obstacle_distance,
        })
        .collect();
    AlphaPlot {
        timestamp: stamp(frame.header.t),
        t: frame.header.t,
        min,
        max,
        contact_robots: contact.len() as u32,
        cost_max: contact.iter().map(|c| c.cost).fold(0.0, f64::max),
        contact,
    }
}

pub fn energy(frame: &ViewFrame) -> EnergyPlot {
    let h = &frame.header;
    EnergyPlot {
        timestamp: stamp(h.t),
        t: h.t,
        h_s: h.h_s,
        h0: h.h0,
        supplied: h.supplied,
        dissipated: h.dissipated,
        injected: h.injected,
        passivity_margin: h.passivity_margin(),
    }
}

pub fn tuning(frame: &ViewFrame) -> TuningPlot {
    let (h, p) = (&frame.header, &frame.header.tuning);
    TuningPlot {
        timestamp: stamp(h.t),
        t: h.t,
        tick: h.tick,
        kappa_d: p.kappa_d,
        delta: p.delta,
        alpha_0: p.alpha_0,
        alpha_min: p.alpha_min,
        alpha_max: p.alpha_max,
        f_c: p.f_c,
        tank_max: p.tank_max,
        tank_fill: p.tank_fill,
    }
}

pub fn tanks(frame: &ViewFrame) -> TankPlot {
    let levels: Vec<f64> = frame.robots.iter().map(|r| r.tank).collect();
    TankPlot {
        timestamp: stamp(frame.header.t),
        t: frame.header.t,
        min: levels.iter().copied().fold(f64::INFINITY, f64::min),
        total: levels.iter().sum(),
        levels,
    }
}

pub fn timing(frame: &ViewFrame) -> TimingPlot {
    let h = &frame.header;
    let known = |v: f64| v.is_finite().then_some(v);
    TimingPlot {
        timestamp: stamp(h.t),
        t: h.t,
        tick: h.tick,
        robots_down: h.down,
        deadline_misses: h.deadline_misses,
        latency_p50_us: known(h.latency_p50_us),
        latency_p99_us: known(h.latency_p99_us),
    }
}

pub fn barycenter(frame: &ViewFrame) -> Option<BarycenterPlot> {
    let b = barycenter_of(&frame.robots)?;
    Some(BarycenterPlot {
        timestamp: stamp(frame.header.t),
        t: frame.header.t,
        x: b[0],
        y: b[1],
        z: b[2],
    })
}
