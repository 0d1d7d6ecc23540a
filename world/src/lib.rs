//! The world: initial conditions, the obstacle's simulated sensor, the integrator step, the energy
//! ledger and the metrics. [`World`] is the clock: it owns the state, takes every robot's input for
//! a tick and the broadcasts made at it, and advances one step.

mod ledger;
pub mod process;
mod record;
pub mod runlog;

pub use ledger::{EnergySummary, Ledger, TankSummary};
pub use record::Recorder;

use nalgebra::Vector3;
use protocol::{
    ControlInput, Coupling, Environment, Mode, Near, ObstacleField, RobotState, ScaleBroadcast,
    Scales, Scenario, ScenarioError, Sensed, shm::SnapshotEntry,
};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why the world cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Not `#[from]`: that would make the scenario error the source too, and `{:#}` would print it twice.
    #[error("invalid scenario: {0}")]
    Scenario(ScenarioError),
    #[error("tick {tick}: expected {expected} control inputs, got {got}")]
    InputCount {
        tick: u64,
        expected: usize,
        got: usize,
    },
    #[error("tick {tick}: input {index} is robot {robot}'s for tick {input_tick}")]
    InputMismatch {
        tick: u64,
        index: usize,
        robot: u32,
        input_tick: u64,
    },
    #[error(
        "tick {tick}: robots {i} and {j} came within delta_s ({distance} <= {delta_s}); dt = {dt} is too large for this scenario"
    )]
    BarrierCrossed {
        tick: u64,
        i: usize,
        j: usize,
        distance: f64,
        delta_s: f64,
        dt: f64,
    },
    #[error(
        "tick {tick}: broadcast {index} names sender {sender}, but the run has {robots} robots"
    )]
    BroadcastSender {
        tick: u64,
        index: usize,
        sender: u32,
        robots: usize,
    },
    #[error("tick {tick}: robot {robot}'s state is not finite")]
    Diverged { tick: u64, robot: usize },
    #[error("the run is over: all {0} ticks are done")]
    Finished(u64),
    #[error("writing results: {0}")]
    Io(#[from] std::io::Error),
}

impl From<ScenarioError> for WorldError {
    fn from(e: ScenarioError) -> Self {
        Self::Scenario(e)
    }
}

/// The lattice dimensions for N robots: the smallest near-cubic (c, c-1, c-1), (c, c, c-1), (c, c, c).
pub fn lattice_dims(n: usize) -> [usize; 3] {
    let mut c = 1;
    while c * c * c < n {
        c += 1;
    }
    [[c, c - 1, c - 1], [c, c, c - 1], [c, c, c]]
        .into_iter()
        .find(|d| d[0] * d[1] * d[2] >= n)
        .expect("c^3 >= n")
}

/// Initial positions (jittered lattice, barycentre at the origin, zero velocity) and the obstacle x_o.
pub fn initial_conditions(s: &Scenario) -> Result<(Vec<RobotState>, [f64; 3]), ScenarioError> {
    let [nx, ny, _] = lattice_dims(s.robots);
    let spacing = s.lattice_spacing();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
    let mut jitter = || {
        if s.jitter > 0.0 {
            rng.random_range(-s.jitter..=s.jitter)
        } else {
            0.0
        }
    };
    let mut xs: Vec<Vector3<f64>> = (0..s.robots)
        .map(|i| {
            let idx = [i % nx, (i / nx) % ny, i / (nx * ny)];
            let mut x = Vector3::zeros();
            for (c, k) in idx.iter().enumerate() {
                x[c] = spacing * *k as f64 + jitter();
            }
            x
        })
        .collect();
    let bary = xs.iter().sum::<Vector3<f64>>() / s.robots as f64;
    for x in &mut xs {
        *x -= bary;
    }
    for i in 0..xs.len() {
        for j in i + 1..xs.len() {
            let r = (xs[i] - xs[j]).norm();
            if r <= s.delta_s {
                return Err(ScenarioError::TooClose {
                    i,
                    j,
                    distance: r,
                    delta_s: s.delta_s,
                });
            }
        }
    }
    let obstacle = s.obstacle.unwrap_or_else(|| {
        let front = xs.iter().map(|x| x.x).fold(f64::NEG_INFINITY, f64::max);
        [front + s.obstacle_offset, xs[0].y, xs[0].z]
    });
    check_obstacle(s, &xs, obstacle)?;
    let states = xs
        .into_iter()
        .map(|x| RobotState {
            x: x.into(),
            v: [0.0; 3],
        })
        .collect();
    Ok((states, obstacle))
}

/// A point obstacle must start outside the group and out of contact; a wall, out of contact.
fn check_obstacle(s: &Scenario, xs: &[Vector3<f64>], o: [f64; 3]) -> Result<(), ScenarioError> {
    if s.k_o == 0.0 || !matches!(s.environment, Environment::Point | Environment::Wall) {
        return Ok(());
    }
    let field = ObstacleField::new(s);
    let nearest = xs
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let se = match s.environment {
                Environment::Wall => sense_wall(&(*x).into(), &o, &field),
                _ => sense(&(*x).into(), &o, &field),
            };
            (i, se.obstacle_distance, se.contact())
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("at least two robots");
    let err = |reason| ScenarioError::ObstacleInside {
        obstacle: o,
        robot: nearest.0,
        distance: nearest.1,
        delta_d: s.delta_d,
        reason,
    };
    if nearest.2 {
        return Err(err("touches the group at the start"));
    }
    if s.environment == Environment::Point {
        let inside = (0..3).all(|c| {
            let lo = xs.iter().map(|x| x[c]).fold(f64::INFINITY, f64::min);
            let hi = xs.iter().map(|x| x[c]).fold(f64::NEG_INFINITY, f64::max);
            lo < o[c] && o[c] < hi
        });
        if inside {
            return Err(err("lies inside the group"));
        }
    }
    Ok(())
}

/// The obstacle sensor: F^e_i = -(dV_o/dd)(x_i - x_o)/d_i, d_i, and the contact flag.
pub fn sense(x: &[f64; 3], obstacle: &[f64; 3], field: &ObstacleField) -> Sensed {
    let dx = Vector3::from(*x) - Vector3::from(*obstacle);
    let d = dx.norm();
    let fe = if field.in_contact(d) {
        -field.dv(d) * dx / d
    } else {
        Vector3::zeros()
    };
    Sensed {
        fe: fe.into(),
        obstacle_distance: d,
        in_contact: field.in_contact(d) as u32,
        reserved: 0,
    }
}

/// The wall sensor: the plane through x_o normal to x; d_i = |x_i - x_o| along x and
/// F^e_i = -(dV_o/dd) along the normal, away from the wall.
pub fn sense_wall(x: &[f64; 3], obstacle: &[f64; 3], field: &ObstacleField) -> Sensed {
    let along = x[0] - obstacle[0];
    let d = along.abs();
    let fe = if field.in_contact(d) {
        [-field.dv(d) * along.signum(), 0.0, 0.0]
    } else {
        [0.0; 3]
    };
    Sensed {
        fe,
        obstacle_distance: d,
        in_contact: field.in_contact(d) as u32,
        reserved: 0,
    }
}

/// The sensor of robot 0 held by a damper (F^e = -c_e v) or a spring (F^e = -k_e (x - x(0))).
pub fn held(env: Environment, s: &RobotState, anchor: &[f64; 3], sc: &Scenario) -> Sensed {
    let fe = match env {
        Environment::Damper => -sc.c_e * Vector3::from(s.v),
        Environment::Spring => -sc.k_e * (Vector3::from(s.x) - Vector3::from(*anchor)),
        Environment::Point | Environment::Wall => Vector3::zeros(),
    };
    Sensed {
        fe: fe.into(),
        obstacle_distance: f64::INFINITY,
        in_contact: 1,
        reserved: 0,
    }
}

/// Semi-implicit Euler: v_i ← v_i + dt/m (u_i + F^e_i); x_i ← x_i + dt v_i (new v).
pub fn integrate(
    states: &mut [RobotState],
    inputs: &[ControlInput],
    sensed: &[Sensed],
    dt: f64,
    mass: f64,
) {
    for ((st, inp), se) in states.iter_mut().zip(inputs).zip(sensed) {
        let w = Vector3::from(inp.u) + Vector3::from(se.fe);
        let v = Vector3::from(st.v) + dt / mass * w;
        let x = Vector3::from(st.x) + dt * v;
        st.v = v.into();
        st.x = x.into();
    }
}

/// One coupled pair (i < j) at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    pub i: u32,
    pub j: u32,
    pub r: f64,
    /// V(r_ij), unit gain.
    pub v: f64,
}

/// Every pair within R of two robots that are up, in (i, j) order, and the minimum distance
/// over all pairs. The pairs come from neighbour lists built on a uniform grid, which keeps the
/// search linear in N for a group of bounded density; the result is the same, bit for bit, as
/// comparing every pair.
pub fn edges(
    states: &[RobotState],
    coupling: &Coupling,
    up: &[bool],
) -> (Vec<Edge>, (f64, usize, usize)) {
    let mut near = Near::default();
    near.rebuild_up(states, up, coupling.range);
    edges_near(states, &near, coupling, up)
}

/// [`edges`] from neighbour lists of `states` at a reach of at least R.
pub fn edges_near(
    states: &[RobotState],
    near: &Near,
    coupling: &Coupling,
    up: &[bool],
) -> (Vec<Edge>, (f64, usize, usize)) {
    debug_assert!(near.reach() >= coupling.range);
    let mut out = Vec::new();
    let mut min = (f64::INFINITY, 0, 0);
    for (i, j) in near.pairs() {
        let r = protocol::near::distance(states, i, j);
        visit_pair((i, j, r), coupling, up, &mut out, &mut min);
    }
    // Pairs not listed are farther than the reach: when none is within it, the closest pair
    // may be one of them.
    if min.0 > near.reach() {
        min = edges_all_pairs(states, coupling, up).1;
    }
    (out, min)
}

/// Books pair (i < j) at distance r: an edge when both are up and within R, and the closest
/// pair so far (ties go to the smaller (i, j), so that any visiting order gives the same).
fn visit_pair(
    (i, j, r): (usize, usize, f64),
    coupling: &Coupling,
    up: &[bool],
    out: &mut Vec<Edge>,
    min: &mut (f64, usize, usize),
) {
    if r < min.0 || (r == min.0 && (i, j) < (min.1, min.2)) {
        *min = (r, i, j);
    }
    if up[i] && up[j] && coupling.in_range(r) {
        out.push(Edge {
            i: i as u32,
            j: j as u32,
            r,
            v: coupling.v(r),
        });
    }
}

/// [`edges`] by comparing every pair, O(N²).
pub fn edges_all_pairs(
    states: &[RobotState],
    coupling: &Coupling,
    up: &[bool],
) -> (Vec<Edge>, (f64, usize, usize)) {
    let mut out = Vec::new();
    let mut min = (f64::INFINITY, 0, 0);
    for i in 0..states.len() {
        let xi = Vector3::from(states[i].x);
        for (j, sj) in states.iter().enumerate().skip(i + 1) {
            let r = (xi - Vector3::from(sj.x)).norm();
            visit_pair((i, j, r), coupling, up, &mut out, &mut min);
        }
    }
    (out, min)
}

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

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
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
}

fn yes() -> bool {
    true
}

/// JSON has no infinity: serde_json writes it as null, read back here as +∞.
fn null_is_infinite<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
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
const OUTCOME_MAGIC: &[u8; 8] = b"SWPOUT03";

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

/// The simulated world of one mode's run.
pub struct World {
    scenario: Scenario,
    mode: Mode,
    coupling: Coupling,
    field: ObstacleField,
    obstacle: [f64; 3],
    /// Robot 0's initial position, the anchor of a spring environment.
    anchor: [f64; 3],
    tick: u64,
    ticks: u64,
    states: Vec<RobotState>,
    sensed: Vec<Sensed>,
    scales: Scales,
    /// Who is near whom at this tick, at the controllers' reach (R + the tank's entry margin).
    near: Near,
    edges: Vec<Edge>,
    ledger: Ledger,
    hasher: blake3::Hasher,
    recorder: Option<Recorder>,
    started: Instant,
    costs: Vec<f64>,
    costs_by_robot: std::collections::BTreeMap<usize, Vec<f64>>,
    contacts: Vec<u32>,
    barycenter: Vec<[f64; 3]>,
    min_pair: f64,
    min_obstacle: f64,
    alpha_range: AlphaRange,
    tanks: Option<TankSummary>,
    /// Since when each robot out of contact still publishes a scale (guarded mode).
    returning: Vec<Option<u64>>,
    /// up[i] is false while robot i's controller is gone.
    up: Vec<bool>,
    /// The pid of each robot's accepted agent process (0 in process).
    owner: Vec<u32>,
    faults: FaultSummary,
    /// Each robot's tank figures (level, paid, refused, filled) from its last input.
    tank_last: Vec<[f64; 4]>,
    /// Paid, refused and filled by robots before they went down.
    tank_retired: [f64; 3],
    startup_s: Option<f64>,
}

impl World {
    /// The world at tick 0 of a validated scenario.
    pub fn new(scenario: &Scenario, mode: Mode) -> Result<Self, WorldError> {
        scenario.validate()?;
        let (states, obstacle) = initial_conditions(scenario)?;
        let coupling = Coupling::new(scenario);
        let field = ObstacleField::new(scenario);
        let up = vec![true; states.len()];
        let mut near = Near::default();
        near.rebuild_up(&states, &up, protocol::near::reach(coupling.range));
        let (edges, min) = edges_near(&states, &near, &coupling, &up);
        let scales = Scales::none(states.len());
        let mut ledger = Ledger::new(scenario, &states, &edges, &scales);
        let tanks = (mode == Mode::Guarded).then(|| {
            let initial = scenario.tank_initial * states.len() as f64;
            ledger = ledger.clone().with_tanks(initial);
            TankSummary {
                initial,
                final_level: initial,
                min_level: scenario.tank_initial,
                paid: 0.0,
                refused: 0.0,
                filled: 0.0,
                spilled: 0.0,
                limited_robot_ticks: 0,
                unpaid_max: 0.0,
                returns: 0,
                return_s_max: 0.0,
            }
        });
        let mut w = Self {
            scenario: scenario.clone(),
            mode,
            coupling,
            field,
            obstacle,
            anchor: states[0].x,
            tick: 0,
            ticks: scenario.ticks(),
            sensed: Vec::new(),
            states,
            scales,
            near,
            edges,
            ledger,
            hasher: blake3::Hasher::new(),
            recorder: None,
            started: Instant::now(),
            costs: Vec::new(),
            costs_by_robot: std::collections::BTreeMap::new(),
            contacts: Vec::with_capacity(scenario.ticks() as usize),
            barycenter: Vec::with_capacity(scenario.ticks() as usize + 1),
            min_pair: min.0,
            min_obstacle: f64::INFINITY,
            alpha_range: AlphaRange {
                min: f64::INFINITY,
                max: f64::NEG_INFINITY,
            },
            tanks,
            returning: Vec::new(),
            tank_last: vec![[scenario.tank_initial, 0.0, 0.0, 0.0]; up.len()],
            owner: vec![0; up.len()],
            up,
            faults: FaultSummary::default(),
            tank_retired: [0.0; 3],
            startup_s: None,
        };
        w.returning = vec![None; w.states.len()];
        w.observe_state();
        Ok(w)
    }

    /// Writes trajectory, contacts and energy CSVs while the run goes.
    pub fn with_recorder(mut self, recorder: Recorder) -> Self {
        self.recorder = Some(recorder);
        self
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn tick(&self) -> u64 {
        self.tick
    }
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    pub fn is_done(&self) -> bool {
        self.tick >= self.ticks
    }
    pub fn states(&self) -> &[RobotState] {
        &self.states
    }
    pub fn sensed(&self) -> &[Sensed] {
        &self.sensed
    }
    pub fn scales(&self) -> &Scales {
        &self.scales
    }
    pub fn obstacle(&self) -> [f64; 3] {
        self.obstacle
    }
    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }
    /// t = k dt.
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.scenario.dt
    }
    /// The coupled pairs at the current tick.
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }
    /// Who is near whom at this tick, as the controllers read it.
    pub fn near(&self) -> &Near {
        &self.near
    }
    /// Whether robot i's controller takes part (false while it is down).
    pub fn up(&self) -> &[bool] {
        &self.up
    }
    pub fn faults(&self) -> &FaultSummary {
        &self.faults
    }
    pub fn faults_mut(&mut self) -> &mut FaultSummary {
        &mut self.faults
    }

    /// The snapshot of the current tick as the agents read it.
    pub fn entries(&self) -> impl Iterator<Item = SnapshotEntry> + '_ {
        self.states
            .iter()
            .zip(&self.sensed)
            .zip(&self.up)
            .zip(&self.owner)
            .map(|(((&state, &sensed), &up), &owner)| SnapshotEntry {
                state,
                sensed,
                status: if up {
                    SnapshotEntry::UP
                } else {
                    SnapshotEntry::DOWN
                },
                owner,
            })
    }

    /// Records how long the processes took to reach tick 0; the timing clock restarts here.
    pub fn set_startup(&mut self, secs: f64) {
        self.startup_s = Some(secs);
        self.started = Instant::now();
    }

    /// Names the process whose inputs the world takes for robot i (agents read it in the snapshot).
    pub fn set_owner(&mut self, robot: usize, pid: u32) {
        self.owner[robot] = pid;
    }

    /// Marks robot i down (its controller is gone) or up again from the current tick on. The
    /// edges it loses or regains change the stored energy; the ledger books that apart.
    pub fn set_up(&mut self, robot: usize, up: bool, detail: impl Into<String>) {
        if self.up[robot] == up {
            return;
        }
        self.up[robot] = up;
        if !up {
            let [level, paid, refused, filled] = self.tank_last[robot];
            if self.tanks.is_some() {
                self.faults.tank_lost += level;
            }
            self.tank_retired[0] += paid;
            self.tank_retired[1] += refused;
            self.tank_retired[2] += filled;
            self.tank_last[robot] = [0.0; 4];
        }
        self.near.rebuild_up(
            &self.states,
            &self.up,
            protocol::near::reach(self.coupling.range),
        );
        let (new, _) = edges_near(&self.states, &self.near, &self.coupling, &self.up);
        self.ledger
            .rebook(&self.states, (&self.edges, &new), &self.scales);
        self.edges = new;
        self.resense();
        self.faults.events.push(FaultEvent {
            kind: if up { FaultKind::Up } else { FaultKind::Down },
            robot,
            tick: Some(self.tick),
            t: Some(self.time()),
            unix_ms: unix_ms(),
            detail: detail.into(),
        });
    }

    /// Senses, hashes and measures the current state (tick `self.tick`).
    fn observe_state(&mut self) {
        self.resense();
        for s in &self.states {
            for c in s.x.iter().chain(&s.v) {
                self.hasher.update(&c.to_bits().to_le_bytes());
            }
        }
        let n = self.states.len() as f64;
        let mut bary = Vector3::zeros();
        for s in &self.states {
            bary += Vector3::from(s.x);
        }
        self.barycenter.push((bary / n).into());
        for s in &self.sensed {
            self.min_obstacle = self.min_obstacle.min(s.obstacle_distance);
        }
    }

    /// The simulated sensors at the current state: the environment, and robots that are down.
    fn resense(&mut self) {
        self.sensed = match self.scenario.environment {
            Environment::Point => self
                .states
                .iter()
                .map(|s| sense(&s.x, &self.obstacle, &self.field))
                .collect(),
            Environment::Wall => self
                .states
                .iter()
                .map(|s| sense_wall(&s.x, &self.obstacle, &self.field))
                .collect(),
            env => {
                let mut sensed = vec![
                    Sensed {
                        fe: [0.0; 3],
                        obstacle_distance: f64::INFINITY,
                        in_contact: 0,
                        reserved: 0,
                    };
                    self.states.len()
                ];
                sensed[0] = held(env, &self.states[0], &self.anchor, &self.scenario);
                sensed
            }
        };
        self.sense_down();
    }

    /// A robot that is down is part of the environment: within δ_d, it and any other robot
    /// push each other apart with the barrier of the coupling at α_0, -α_0 κ(r) (x_j - x_i),
    /// sensed as F^e at both, so that no one runs into a robot whose controller is gone.
    fn sense_down(&mut self) {
        if self.up.iter().all(|&u| u) {
            return;
        }
        let a0 = self.scenario.alpha_0;
        let delta_d = self.scenario.delta_d;
        for i in (0..self.states.len()).filter(|&i| !self.up[i]) {
            let xi = Vector3::from(self.states[i].x);
            for j in 0..self.states.len() {
                if j == i || (!self.up[j] && j < i) {
                    continue;
                }
                let d = Vector3::from(self.states[j].x) - xi;
                let r = d.norm();
                if r >= delta_d {
                    continue;
                }
                let f = -a0 * self.coupling.kappa(r) * d;
                let fj = Vector3::from(self.sensed[j].fe) + f;
                let fi = Vector3::from(self.sensed[i].fe) - f;
                self.sensed[j].fe = fj.into();
                self.sensed[i].fe = fi.into();
            }
        }
    }

    fn record_tick(&mut self) -> Result<(), WorldError> {
        if let Some(rec) = &mut self.recorder
            && rec.due(self.tick, self.ticks)
        {
            let t = self.tick as f64 * self.scenario.dt;
            rec.trajectory(
                self.tick,
                t,
                &self.states,
                &self.sensed,
                &self.scales,
                self.scenario.alpha_0,
            )?;
            rec.energy(self.tick, t, &self.ledger)?;
        }
        Ok(())
    }

    /// Advances one tick with every robot's input for the current tick (in robot order) and the
    /// broadcasts made at it.
    pub fn advance(
        &mut self,
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
    ) -> Result<(), WorldError> {
        let k = self.tick;
        if self.is_done() {
            return Err(WorldError::Finished(self.ticks));
        }
        let n = self.states.len();
        if inputs.len() != n {
            return Err(WorldError::InputCount {
                tick: k,
                expected: n,
                got: inputs.len(),
            });
        }
        if let Some((index, inp)) = inputs
            .iter()
            .enumerate()
            .find(|(i, inp)| inp.robot as usize != *i || inp.tick != k)
        {
            return Err(WorldError::InputMismatch {
                tick: k,
                index,
                robot: inp.robot,
                input_tick: inp.tick,
            });
        }
        if let Some((index, b)) = broadcasts
            .iter()
            .enumerate()
            .find(|(_, b)| b.sender as usize >= n)
        {
            return Err(WorldError::BroadcastSender {
                tick: k,
                index,
                sender: b.sender,
                robots: n,
            });
        }
        // A robot that is down brakes with its local damping only: u_i = -b v_i.
        let braked: Vec<ControlInput>;
        let inputs = if self.up.iter().all(|&u| u) {
            inputs
        } else {
            braked = inputs
                .iter()
                .zip(&self.states)
                .zip(&self.up)
                .map(|((inp, s), &up)| {
                    if up {
                        *inp
                    } else {
                        ControlInput {
                            tick: k,
                            robot: inp.robot,
                            u: (-self.scenario.b * Vector3::from(s.v)).into(),
                            ..ControlInput::default()
                        }
                    }
                })
                .collect();
            &braked
        };
        let kept: Vec<ScaleBroadcast>;
        let broadcasts = if broadcasts.iter().all(|b| self.up[b.sender as usize]) {
            broadcasts
        } else {
            kept = broadcasts
                .iter()
                .filter(|b| self.up[b.sender as usize])
                .copied()
                .collect();
            &kept
        };
        self.faults.down_robot_ticks += self.up.iter().filter(|&&u| !u).count() as u64;
        self.record_tick()?;
        if let Some(rec) = &mut self.recorder {
            rec.frame(k, &self.states, inputs, broadcasts, &self.up)?;
        }
        self.measure_contacts(inputs)?;
        let mut tanks_change = 0.0;
        if let Some(t) = &mut self.tanks {
            for ((last, inp), &up) in self.tank_last.iter_mut().zip(inputs).zip(&self.up) {
                if up {
                    *last = [inp.tank, inp.paid, inp.refused, inp.filled];
                }
            }
            let live = |f: usize| self.tank_last.iter().map(|l| l[f]).sum::<f64>();
            t.final_level = live(0);
            t.min_level = inputs
                .iter()
                .zip(&self.up)
                .filter(|(_, up)| **up)
                .map(|(i, _)| i.tank)
                .fold(t.min_level, f64::min);
            t.paid = self.tank_retired[0] + live(1);
            t.refused = self.tank_retired[1] + live(2);
            t.filled = self.tank_retired[2] + live(3);
            t.spilled = t.initial + t.filled - t.paid - t.final_level - self.faults.tank_lost;
            t.limited_robot_ticks += inputs.iter().filter(|i| i.limited != 0).count() as u64;
            t.unpaid_max = t.unpaid_max.max((self.ledger.injected() - t.paid).abs());
            tanks_change = t.final_level - t.initial;
            for (i, r) in self.returning.iter_mut().enumerate() {
                let scaled = self.scales.own(i).is_some();
                match (self.sensed[i].contact(), scaled, *r) {
                    (false, true, None) => *r = Some(k),
                    (true, _, Some(_)) => *r = None,
                    (false, false, Some(start)) => {
                        t.returns += 1;
                        t.return_s_max = t.return_s_max.max((k - start) as f64 * self.scenario.dt);
                        *r = None;
                    }
                    _ => {}
                }
            }
        }
        self.ledger.observe_slack(tanks_change);
        for e in &self.edges {
            let a = self
                .scales
                .edge(e.i as usize, e.j as usize, self.scenario.alpha_0)
                .alpha;
            self.alpha_range.min = self.alpha_range.min.min(a);
            self.alpha_range.max = self.alpha_range.max.max(a);
        }

        let before = self.states.clone();
        integrate(
            &mut self.states,
            inputs,
            &self.sensed,
            self.scenario.dt,
            self.scenario.mass,
        );
        if let Some(robot) = self
            .states
            .iter()
            .position(|s| s.x.iter().chain(&s.v).any(|c| !c.is_finite()))
        {
            return Err(WorldError::Diverged { tick: k + 1, robot });
        }
        let next_scales = Scales::from_broadcasts(n, k + 1, broadcasts);
        self.near.rebuild_up(
            &self.states,
            &self.up,
            protocol::near::reach(self.coupling.range),
        );
        let (next_edges, min) = edges_near(&self.states, &self.near, &self.coupling, &self.up);
        if min.0 <= self.scenario.delta_s {
            return Err(WorldError::BarrierCrossed {
                tick: k + 1,
                i: min.1,
                j: min.2,
                distance: min.0,
                delta_s: self.scenario.delta_s,
                dt: self.scenario.dt,
            });
        }
        self.min_pair = self.min_pair.min(min.0);
        self.ledger.step(
            &before,
            &self.states,
            &self.sensed,
            (inputs, &self.up),
            (&self.edges, &self.scales),
            (&next_edges, &next_scales),
        );
        self.edges = next_edges;
        self.scales = next_scales;
        self.tick += 1;
        self.observe_state();
        Ok(())
    }

    /// f_i(k) for every robot in contact, from its reported |S_i| and its own scale in effect.
    fn measure_contacts(&mut self, inputs: &[ControlInput]) -> Result<(), WorldError> {
        let p = &self.scenario;
        let t = self.tick as f64 * p.dt;
        let mut in_contact = 0;
        for (i, (se, inp)) in self.sensed.iter().zip(inputs).enumerate() {
            if !se.contact() {
                continue;
            }
            in_contact += 1;
            if !self.up[i] {
                continue;
            }
            let alpha = self.scales.own(i).map_or(p.alpha_0, |s| s.alpha);
            let e = p.kappa_d * p.delta - alpha * inp.s_norm;
            let f = e * e;
            self.costs.push(f);
            self.costs_by_robot.entry(i).or_default().push(f);
            if let Some(rec) = &mut self.recorder {
                rec.contact(self.tick, t, i, inp.s_norm, alpha, f)?;
            }
        }
        self.contacts.push(in_contact);
        Ok(())
    }

    /// Ends the run: records the last tick and returns the summary.
    pub fn finish(mut self) -> Result<ModeOutcome, WorldError> {
        let wall_s = self.started.elapsed().as_secs_f64();
        self.record_tick()?;
        if let Some(rec) = self.recorder.take() {
            rec.finish()?;
        }
        let ticks = self.tick;
        let contact_ticks = self.contacts.iter().filter(|&&c| c > 0).count() as u64;
        let summary = ModeSummary {
            trajectory_hash: self.hasher.finalize().to_hex().to_string(),
            ticks,
            min_pair_distance: self.min_pair,
            min_obstacle_distance: self.min_obstacle,
            contact_ticks,
            max_simultaneous_contacts: self.contacts.iter().copied().max().unwrap_or(0) as usize,
            cost: CostSummary::of(&self.costs),
            cost_by_robot: self
                .costs_by_robot
                .iter()
                .map(|(&i, c)| (i, CostSummary::of(c)))
                .collect(),
            alpha: self.alpha_range,
            energy: EnergySummary {
                tanks: self.tanks,
                ..self.ledger.summary()
            },
            barycenter_final: *self.barycenter.last().expect("tick 0 is observed"),
            barycenter_dev_pct_max: None,
            wall_s,
            ticks_per_s: ticks as f64 / wall_s.max(1e-9),
            faults: self.faults,
            startup_s: self.startup_s,
            complete: ticks >= self.ticks,
        };
        Ok(ModeOutcome {
            mode: self.mode,
            summary,
            barycenter: self.barycenter,
            contacts: self.contacts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_is_near_cubic() {
        assert_eq!(lattice_dims(64), [4, 4, 4]);
        assert_eq!(lattice_dims(2), [2, 1, 1]);
        assert_eq!(lattice_dims(8), [2, 2, 2]);
        assert_eq!(lattice_dims(12), [3, 2, 2]);
        assert_eq!(lattice_dims(16), [3, 3, 2]);
        assert_eq!(lattice_dims(1000), [10, 10, 10]);
    }

    #[test]
    fn initial_conditions_are_centred_and_seeded() {
        let s = Scenario::default();
        let (a, o) = initial_conditions(&s).unwrap();
        let (b, _) = initial_conditions(&s).unwrap();
        assert_eq!(a, b);
        let bary: Vector3<f64> = a.iter().map(|s| Vector3::from(s.x)).sum::<Vector3<f64>>() / 64.0;
        assert!(bary.norm() < 1e-12);
        let front = a.iter().map(|s| s.x[0]).fold(f64::MIN, f64::max);
        assert_eq!(o, [front + 40.0, a[0].x[1], a[0].x[2]]);
        assert!(a.iter().all(|s| s.v == [0.0; 3]));
        let mut other = s.clone();
        other.seed = 2;
        assert_ne!(initial_conditions(&other).unwrap().0, a);
    }

    #[test]
    fn too_close_start_is_refused() {
        let s = Scenario {
            spacing: Some(6.0),
            jitter: 2.0,
            ..Default::default()
        };
        let e = initial_conditions(&s).unwrap_err();
        assert!(matches!(e, ScenarioError::TooClose { .. }), "{e}");
    }

    #[test]
    fn the_grid_finds_exactly_the_pairs_of_the_all_pairs_search() {
        for (robots, jitter, seed) in [(64, 0.0, 1), (125, 3.0, 2), (512, 4.0, 3), (1000, 2.0, 4)] {
            let s = Scenario {
                robots,
                jitter,
                seed,
                ..Default::default()
            };
            let (mut states, _) = initial_conditions(&s).unwrap();
            // Spread some robots out, so that cells are uneven and some are empty.
            for (k, st) in states.iter_mut().enumerate().step_by(7) {
                st.x[0] += 37.0 * (k % 5) as f64;
            }
            let c = Coupling::new(&s);
            let mut up = vec![true; robots];
            up[3] = false;
            let (grid, gmin) = edges(&states, &c, &up);
            let (all, amin) = edges_all_pairs(&states, &c, &up);
            assert_eq!(grid, all, "N = {robots}");
            assert_eq!(gmin.0.to_bits(), amin.0.to_bits(), "N = {robots}");
        }
    }

    #[test]
    fn obstacle_repels_only_in_contact() {
        let s = Scenario::default();
        let f = ObstacleField::new(&s);
        let o = [0.0, 0.0, 0.0];
        let far = sense(&[20.0, 0.0, 0.0], &o, &f);
        assert!(!far.contact() && far.fe == [0.0; 3]);
        let near = sense(&[-10.0, 0.0, 0.0], &o, &f);
        assert!(near.contact() && near.fe[0] < 0.0 && near.fe[1] == 0.0);
    }
}
