//! What a mode's run comes to: summary.json's figures and the outcome `launch` reads back.

use super::*;

/// Cost statistics over every contact sample f_i(k).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CostSummary {
    pub median: Option<f64>,
    pub mean: Option<f64>,
    pub max: Option<f64>,
    pub samples: usize,
}

impl CostSummary {
    pub fn of(samples: &[f64]) -> Self {
        let mut v = samples.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = (n > 0).then(|| {
            if n % 2 == 1 {
                v[n / 2]
            } else {
                0.5 * (v[n / 2 - 1] + v[n / 2])
            }
        });
        Self {
            median,
            mean: (n > 0).then(|| v.iter().sum::<f64>() / n as f64),
            max: v.last().copied(),
            samples: n,
        }
    }
}

/// Range of the edge scales α_ij in effect over the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlphaRange {
    pub min: f64,
    pub max: f64,
}

/// What happened to a robot's controller during a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// The world marked the robot down: it brakes with its local damping only, and it is no
    /// one's neighbour.
    Down,
    /// The robot's controller came back (a restarted process) and the world took it back.
    Up,
    /// The launcher saw the robot's process exit during the run.
    Exited,
    /// The launcher started the robot's process again.
    Restarted,
}

/// One fault event, with the tick it took effect at and the wall clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultEvent {
    pub kind: FaultKind,
    pub robot: usize,
    /// The tick it took effect at (None for what the launcher saw: it keeps no clock).
    pub tick: Option<u64>,
    /// t = tick · dt.
    pub t: Option<f64>,
    /// Unix time, ms.
    pub unix_ms: u64,
    /// Why, in words (e.g. "process dead, no input for 83 ms").
    pub detail: String,
}

/// Percentiles of a latency distribution, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// A latency histogram in constant memory: 1 µs bins up to 10 ms, 1 ms bins up to 10 s.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    fine: Vec<u64>,
    coarse: Vec<u64>,
    count: u64,
    max_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            fine: vec![0; 10_000],
            coarse: vec![0; 10_000],
            count: 0,
            max_us: 0.0,
        }
    }
}

impl LatencyHistogram {
    pub fn record(&mut self, us: f64) {
        let us = us.max(0.0);
        if us < 10_000.0 {
            self.fine[us as usize] += 1;
        } else {
            self.coarse[((us / 1000.0) as usize).min(9_999)] += 1;
        }
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// The upper edge of the bin holding the nearest-rank q-quantile.
    fn quantile(&self, q: f64) -> f64 {
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (b, &c) in self.fine.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return ((b + 1) as f64).min(self.max_us);
            }
        }
        for (b, &c) in self.coarse.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return (((b + 1) * 1000) as f64).min(self.max_us);
            }
        }
        self.max_us
    }

    /// p50, p99 and max; None before any sample.
    pub fn summary(&self) -> Option<LatencySummary> {
        (self.count > 0).then(|| LatencySummary {
            samples: self.count,
            p50_us: self.quantile(0.5),
            p99_us: self.quantile(0.99),
            max_us: self.max_us,
        })
    }
}

/// Messages the world dropped as invalid, by sender and reason.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reject {
    /// The robot id the message claimed.
    pub robot: u32,
    pub pid: u32,
    pub reason: String,
    pub count: u64,
}

/// Faults, deadlines and rejected messages over one mode's run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultSummary {
    pub events: Vec<FaultEvent>,
    /// Robot-ticks at which a robot was down.
    pub down_robot_ticks: u64,
    /// Real-time mode: ticks whose input came too late, by robot (their last input was held).
    pub deadline_misses: std::collections::BTreeMap<usize, u64>,
    /// Real-time mode: edge-ticks on which a held input acted on another scale than its
    /// neighbour (the energy this injects is part of `energy.input_mismatch`).
    #[serde(default)]
    pub scale_mismatch_edge_ticks: u64,
    /// Real-time mode: broadcasts that came late, relayed when they arrived.
    #[serde(default)]
    pub late_broadcasts: u64,
    /// Real-time mode: ticks the world itself issued more than a period after they were due.
    #[serde(default)]
    pub world_overruns: u64,
    /// Real-time mode: ticks on which the machine stalled the world itself (it overslept a
    /// wait by more than 2 ms); their deadline moved by the stall, since the agents shared it.
    #[serde(default)]
    pub world_stalls: u64,
    /// From sending a snapshot to receiving each input, µs.
    pub input_latency: Option<LatencySummary>,
    /// The same by host index (0: the world's), when some robots run on other hosts.
    #[serde(default)]
    pub input_latency_by_host: std::collections::BTreeMap<u32, LatencySummary>,
    pub rejected: Vec<Reject>,
    /// The guarded tanks of robots that went down, lost with them, J.
    pub tank_lost: f64,
    /// The waits for a wake-up of the world and the agents (each agent's as its last uplink
    /// reported them); `found_by_timeout` is 0 in a healthy run. All 0 in process.
    #[serde(default)]
    pub wakeups: protocol::wake::WakeCounts,
}

impl FaultSummary {
    /// Counts one rejected message.
    pub fn reject(&mut self, robot: u32, pid: u32, reason: &str) {
        match self
            .rejected
            .iter_mut()
            .find(|r| r.robot == robot && r.pid == pid && r.reason == reason)
        {
            Some(r) => r.count += 1,
            None => self.rejected.push(Reject {
                robot,
                pid,
                reason: reason.to_string(),
                count: 1,
            }),
        }
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().map(|r| r.count).sum()
    }
}

/// One mode's results, as written to summary.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeSummary {
    pub trajectory_hash: String,
    pub ticks: u64,
    pub min_pair_distance: f64,
    /// Infinite (null in JSON) when the environment is no point obstacle.
    #[serde(deserialize_with = "null_is_infinite")]
    pub min_obstacle_distance: f64,
    pub contact_ticks: u64,
    pub max_simultaneous_contacts: usize,
    pub cost: CostSummary,
    /// f_i(k) of every robot that was in contact, by robot: several robots touch at once.
    #[serde(default)]
    pub cost_by_robot: std::collections::BTreeMap<usize, CostSummary>,
    pub alpha: AlphaRange,
    pub energy: EnergySummary,
    pub barycenter_final: [f64; 3],
    /// Filled in by the launcher when the nominal run of the same scenario is known.
    pub barycenter_dev_pct_max: Option<f64>,
    pub wall_s: f64,
    pub ticks_per_s: f64,
    /// Robot deaths, restarts, deadline misses and rejected messages.
    #[serde(default)]
    pub faults: FaultSummary,
    /// From the world process's start to tick 0, with every agent connected, s (None in process).
    #[serde(default)]
    pub startup_s: Option<f64>,
    /// False when the run was stopped before its last tick (SIGINT/SIGTERM).
    #[serde(default = "yes")]
    pub complete: bool,
    /// The live changes of the tuning (paced and real-time runs viewed in Foxglove), in order.
    #[serde(default)]
    pub tuning: Vec<TuningChange>,
}

/// A live change of the tunable parameters, in effect from `tick` on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuningChange {
    pub tick: u64,
    /// t = tick · dt.
    pub t: f64,
    /// Every parameter that changed, with its values before and after.
    pub changes: Vec<protocol::tuning::ParameterChange>,
    /// What the change did to the storage H_s at once (α_0's pairs), J.
    pub storage_change: f64,
}

pub(crate) fn yes() -> bool {
    true
}

/// JSON has no infinity: serde_json writes it as null, read back here as +∞.
pub(crate) fn null_is_infinite<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    if d.is_human_readable() {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    } else {
        f64::deserialize(d)
    }
}

/// A finished run of one mode: its summary and the per-tick series comparisons need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeOutcome {
    pub mode: Mode,
    pub summary: ModeSummary,
    /// x̄(k) for k = 0..=ticks.
    pub barycenter: Vec<[f64; 3]>,
    /// Robots in contact at tick k, for k = 0..ticks.
    pub contacts: Vec<u32>,
}

/// Magic and format version at the start of outcome.bin; bumped whenever [`ModeOutcome`] changes.
pub(crate) const OUTCOME_MAGIC: &[u8; 8] = b"SWPOUT03";

impl ModeOutcome {
    /// Writes the outcome with the exact bits of every figure (bincode behind a versioned magic).
    pub fn write(&self, path: &std::path::Path) -> std::io::Result<()> {
        let mut bytes = OUTCOME_MAGIC.to_vec();
        bincode::serde::encode_into_std_write(self, &mut bytes, bincode::config::standard())
            .map_err(std::io::Error::other)?;
        std::fs::write(path, bytes)
    }

    /// Reads an outcome written by [`ModeOutcome::write`] of this version.
    pub fn read(path: &std::path::Path) -> std::io::Result<Self> {
        let bytes = std::fs::read(path)?;
        let body = bytes
            .strip_prefix(OUTCOME_MAGIC.as_slice())
            .ok_or_else(|| {
                std::io::Error::other(
                    "written by another version of this program (or not an outcome); \
                 rerun the scenario, or `launch replay` its run.log",
                )
            })?;
        bincode::serde::decode_from_slice(body, bincode::config::standard())
            .map(|(o, _)| o)
            .map_err(std::io::Error::other)
    }
}
