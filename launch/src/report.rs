//! summary.json, the comparison of modes, and the printed table.

use protocol::{Mode, Scenario};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use world::{ModeOutcome, ModeSummary};

mod table;

/// How the world and the agents talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// One world process and one process per robot, over iceoryx2 shared memory.
    Iceoryx2,
    /// World and agents in one process.
    InProcess,
    /// Re-derived from a recording.
    Replay,
}

impl Transport {
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::InProcess => "in-process",
            Transport::Replay => "replay",
        }
    }
}

/// The barycentre of the tunable run against the nominal one along x.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BarycenterDeviation {
    /// max_k |100 (x̄_tun - x̄_nom)/(x̄_nom(k) - x̄_nom(0))| over ticks where the nominal group travelled >= δ_d.
    pub pct_max: f64,
    /// The tick of that maximum.
    pub tick: u64,
    /// Whether a robot of the tunable run was in contact at that tick.
    pub in_contact: bool,
}

/// 100 (x̄_tun - x̄_nom)/(x̄_nom(k) - x̄_nom(0)) along x at every tick k where the nominal group
/// has travelled at least `min_travel`.
pub fn barycenter_deviation_series(
    nominal: &[[f64; 3]],
    tunable: &[[f64; 3]],
    min_travel: f64,
) -> Vec<(u64, f64)> {
    let Some(x0) = nominal.first().map(|b| b[0]) else {
        return Vec::new();
    };
    nominal
        .iter()
        .zip(tunable)
        .enumerate()
        .filter(|(_, (n, _))| n[0] - x0 >= min_travel)
        .map(|(k, (n, t))| (k as u64, 100.0 * (t[0] - n[0]) / (n[0] - x0)))
        .collect()
}

/// The largest magnitude of [`barycenter_deviation_series`] and its tick.
pub fn barycenter_deviation(
    nominal: &[[f64; 3]],
    tunable: &[[f64; 3]],
    min_travel: f64,
) -> Option<(f64, u64)> {
    barycenter_deviation_series(nominal, tunable, min_travel)
        .into_iter()
        .map(|(k, pct)| (pct.abs(), k))
        .fold(None, |best: Option<(f64, u64)>, c| match best {
            Some(b) if b.0 >= c.0 => Some(b),
            _ => Some(c),
        })
}

/// A tank figure of a mode's summary, or "-" outside guarded mode.
fn tank(m: &ModeSummary, f: impl Fn(&world::TankSummary) -> String) -> String {
    m.energy.tanks.as_ref().map_or("-".into(), f)
}

/// Comparison of the modes of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Median cost nominal / tunable.
    pub cost_median_ratio: Option<f64>,
    pub barycenter_deviation: Option<BarycenterDeviation>,
}

/// Everything summary.json holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    pub scenario: Scenario,
    pub transport: Transport,
    pub modes: BTreeMap<Mode, ModeSummary>,
    pub comparison: Comparison,
    /// The hosts that ran the robots, when there were several (`launch run --hosts`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hosts: Option<Vec<HostSummary>>,
}

/// One host of a run over several hosts, and the robots it ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostSummary {
    pub name: String,
    pub endpoint: String,
    pub robots: Vec<usize>,
}

impl RunSummary {
    /// Reads `DIR/summary.json`.
    pub fn read(dir: &std::path::Path) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(dir.join("summary.json"))?;
        serde_json::from_str(&text).map_err(std::io::Error::other)
    }

    /// Records which host ran each robot.
    pub fn with_hosts(mut self, plan: &protocol::hosts::HostsPlan) -> Self {
        self.hosts = Some(
            (0..plan.names.len() as u32)
                .map(|h| HostSummary {
                    name: plan.names[h as usize].clone(),
                    endpoint: plan.endpoints[h as usize].clone(),
                    robots: plan.robots_of(h),
                })
                .collect(),
        );
        self
    }

    /// Summarises the outcomes; `scenario` is resolved (obstacle and spacing filled in).
    pub fn new(scenario: Scenario, transport: Transport, outcomes: &[ModeOutcome]) -> Self {
        let find = |m: Mode| outcomes.iter().find(|o| o.mode == m);
        let mut modes: BTreeMap<Mode, ModeSummary> = outcomes
            .iter()
            .map(|o| (o.mode, o.summary.clone()))
            .collect();
        let mut comparison = Comparison {
            cost_median_ratio: None,
            barycenter_deviation: None,
        };
        if let (Some(nom), Some(tun)) = (find(Mode::Nominal), find(Mode::Tunable)) {
            if let (Some(a), Some(b)) = (nom.summary.cost.median, tun.summary.cost.median) {
                comparison.cost_median_ratio = Some(a / b);
            }
            if let Some((pct, tick)) =
                barycenter_deviation(&nom.barycenter, &tun.barycenter, scenario.delta_d)
            {
                comparison.barycenter_deviation = Some(BarycenterDeviation {
                    pct_max: pct,
                    tick,
                    in_contact: tun.contacts.get(tick as usize).is_some_and(|&c| c > 0),
                });
                if let Some(m) = modes.get_mut(&Mode::Tunable) {
                    m.barycenter_dev_pct_max = Some(pct);
                }
            }
        }
        Self {
            scenario,
            transport,
            hosts: None,
            modes,
            comparison,
        }
    }

    /// The comparison table printed after a run.
    pub fn table(&self) -> String {
        let modes: Vec<(&Mode, &ModeSummary)> = self.modes.iter().collect();
        let mut out = self.heading();
        let _ = write!(out, "{:<31}", "");
        for (m, _) in &modes {
            let _ = write!(out, "{:>18}", m.as_str());
        }
        out.push('\n');
        table::write_rows(&mut out, &modes);
        incomplete(&mut out, &modes);
        if let Some(hosts) = &self.hosts {
            hosts_lines(&mut out, hosts, &modes);
        }
        for (mode, m) in &modes {
            for c in &m.tuning {
                let _ = writeln!(out, "tuned live, {mode}: {}", tuning_line(c));
            }
        }
        self.comparison_lines(&mut out);
        out
    }

    /// The run's first line: the scenario, its size and the transport.
    fn heading(&self) -> String {
        let s = &self.scenario;
        let potential = serde_json::to_value(s.potential)
            .map_or_else(|_| "?".into(), |v| v.as_str().unwrap_or("?").to_string());
        format!(
            "{}: {} robots, {} ticks ({} s at dt = {} s), {potential} potential, transport {}\n",
            s.name,
            s.robots,
            s.ticks(),
            s.duration,
            s.dt,
            self.transport.as_str()
        )
    }

    /// The cost ratio and the barycentre's deviation, where the run has them.
    fn comparison_lines(&self, out: &mut String) {
        if let Some(r) = self.comparison.cost_median_ratio {
            let _ = writeln!(out, "cost median nominal / tunable: {r:.4e}");
        }
        if let Some(d) = self.comparison.barycenter_deviation {
            let _ = writeln!(
                out,
                "barycentre deviation peaks at {:.4} % at t = {} s ({} contact)",
                d.pct_max,
                d.tick as f64 * self.scenario.dt,
                if d.in_contact {
                    "during a"
                } else {
                    "outside any"
                }
            );
        }
    }
}

/// "INCOMPLETE: …" when a mode stopped before its last tick, naming where.
fn incomplete(out: &mut String, modes: &[(&Mode, &ModeSummary)]) {
    let stopped: Vec<String> = (modes.iter())
        .filter(|(_, m)| !m.complete)
        .map(|(mode, m)| format!("{} at tick {}", mode.as_str(), m.ticks))
        .collect();
    if !stopped.is_empty() {
        let _ = writeln!(
            out,
            "INCOMPLETE: stopped before the last tick ({})",
            stopped.join(", ")
        );
    }
}

/// The hosts and their robots, and each mode's input latency by host.
fn hosts_lines(out: &mut String, hosts: &[HostSummary], modes: &[(&Mode, &ModeSummary)]) {
    let robots = |h: &HostSummary| ranges(&h.robots);
    let _ = writeln!(
        out,
        "hosts: {}",
        hosts
            .iter()
            .map(|h| format!("{} ({}) robots {}", h.name, h.endpoint, robots(h)))
            .collect::<Vec<_>>()
            .join("; ")
    );
    for (mode, m) in modes {
        let by_host = &m.faults.input_latency_by_host;
        if by_host.is_empty() {
            continue;
        }
        let latency = |(&h, l): (&u32, &world::LatencySummary)| {
            let name = hosts.get(h as usize).map_or("?", |h| h.name.as_str());
            format!("{name} {:.0} / {:.0}", l.p50_us, l.p99_us)
        };
        let _ = writeln!(
            out,
            "input latency p50 / p99 µs by host, {}: {}",
            mode.as_str(),
            by_host.iter().map(latency).collect::<Vec<_>>().join(", ")
        );
    }
}

fn tuning_line(c: &world::TuningChange) -> String {
    let changes: Vec<String> = c
        .changes
        .iter()
        .map(|p| {
            let num = protocol::scenario::num;
            format!("{} {} -> {}", p.parameter, num(p.from), num(p.to))
        })
        .collect();
    format!(
        "from tick {} (t = {} s): {}",
        c.tick,
        c.t,
        changes.join(", ")
    )
}

/// "0-3,7" for [0, 1, 2, 3, 7].
fn ranges(robots: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut k = 0;
    while k < robots.len() {
        let start = robots[k];
        while k + 1 < robots.len() && robots[k + 1] == robots[k] + 1 {
            k += 1;
        }
        parts.push(if robots[k] == start {
            start.to_string()
        } else {
            format!("{start}-{}", robots[k])
        });
        k += 1;
    }
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(",")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deviation_ignores_the_start_and_finds_the_peak() {
        let nom: Vec<[f64; 3]> = (0..100).map(|k| [k as f64, 0.0, 0.0]).collect();
        let mut tun = nom.clone();
        tun[5][0] += 100.0; // before the group travelled δ_d: ignored
        tun[50][0] -= 1.0; // 1/50 = 2 %
        tun[80][0] += 0.8; // 1 %
        let (pct, tick) = barycenter_deviation(&nom, &tun, 15.0).unwrap();
        assert_eq!(tick, 50);
        assert!((pct - 2.0).abs() < 1e-12);
        assert_eq!(barycenter_deviation(&nom[..10], &tun[..10], 15.0), None);
    }
}
