//! A study's rows aggregated over seeds (median and interquartile range), and the paper's
//! qualitative claims checked row by row.

use super::Row;
use protocol::Mode;
use std::collections::BTreeMap;

/// The cost ratio nominal / tuned below which the claim "tuning lowers the cost by orders of
/// magnitude" fails.
pub const RATIO_MIN: f64 = 100.0;
/// The barycentre deviation, % of the distance travelled, from which the claim "the group's
/// motion is hardly disturbed" fails.
pub const DEVIATION_MAX_PCT: f64 = 2.0;

/// A claim of the paper that a row can fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Claims {
    /// Cost ratio nominal / this mode < 100.
    CostRatio,
    /// Barycentre deviation ≥ 2 %.
    Deviation,
    /// Two robots, or a robot and the obstacle, closer than δ_s.
    SafetyDistance,
    /// The passivity slack below 0 beyond the ledger's integration error.
    Passivity,
    /// The case's run failed.
    RunFailed,
}

impl Claims {
    pub fn describe(self) -> &'static str {
        match self {
            Claims::CostRatio => "cost ratio nominal / tuned < 100",
            Claims::Deviation => "barycentre deviation ≥ 2 %",
            Claims::SafetyDistance => "a distance below δ_s",
            Claims::Passivity => "passivity slack < 0",
            Claims::RunFailed => "the run failed",
        }
    }

    /// The claims row `r` fails, with the figure that fails each.
    pub fn failed(r: &Row) -> Vec<(Claims, String)> {
        let mut out = Vec::new();
        if !r.error.is_empty() {
            out.push((Claims::RunFailed, r.error.clone()));
            return out;
        }
        if let Some(ratio) = ratio_of(r)
            && ratio < RATIO_MIN
        {
            out.push((Claims::CostRatio, format!("{ratio:.3e}")));
        }
        if let Some(d) = r.barycenter_dev_pct_max
            && d >= DEVIATION_MAX_PCT
        {
            out.push((Claims::Deviation, format!("{d:.2} %")));
        }
        let closest = [r.min_pair_distance, r.min_obstacle_distance]
            .into_iter()
            .flatten()
            .fold(f64::INFINITY, f64::min);
        if closest < r.delta_s {
            out.push((Claims::SafetyDistance, format!("{closest:.3} m")));
        }
        if let Some(slack) = r.passivity_slack_min {
            let tolerance = r.ledger_residual_max.unwrap_or(0.0).max(1e-9);
            if slack < -tolerance {
                out.push((Claims::Passivity, format!("{slack:.3e} J")));
            }
        }
        out
    }
}

/// The cost ratio nominal / this row's mode (none for nominal rows).
pub fn ratio_of(r: &Row) -> Option<f64> {
    match r.mode {
        Mode::Nominal => None,
        Mode::Tunable => r.cost_ratio_tunable,
        Mode::Guarded => r.cost_ratio_guarded,
    }
}

/// Median and interquartile range of a sample (linear interpolation between order statistics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Self> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let at = p * (v.len() - 1) as f64;
            let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (at - lo as f64)
        };
        Some(Self {
            q1: q(0.25),
            median: q(0.5),
            q3: q(0.75),
            min: v[0],
            max: v[v.len() - 1],
            n: v.len(),
        })
    }
}

/// The rows of one value of every axis but the seed, and one mode.
#[derive(Debug, Clone)]
pub struct Group<'a> {
    /// (field, value) of the axes other than the seed.
    pub values: Vec<(String, String)>,
    pub mode: Mode,
    pub rows: Vec<&'a Row>,
}

impl Group<'_> {
    pub fn ratio(&self) -> Option<Spread> {
        Spread::of(self.rows.iter().filter_map(|r| ratio_of(r)))
    }
    pub fn deviation(&self) -> Option<Spread> {
        Spread::of(self.rows.iter().filter_map(|r| r.barycenter_dev_pct_max))
    }
    pub fn min_distance(&self) -> Option<f64> {
        (self.rows.iter())
            .flat_map(|r| [r.min_pair_distance, r.min_obstacle_distance])
            .flatten()
            .reduce(f64::min)
    }
    pub fn slack_min(&self) -> Option<f64> {
        self.rows
            .iter()
            .filter_map(|r| r.passivity_slack_min)
            .reduce(f64::min)
    }
    pub fn failures(&self) -> usize {
        self.rows
            .iter()
            .filter(|r| !Claims::failed(r).is_empty())
            .count()
    }
}

/// The rows grouped by the values of every axis but `seed`, and by mode, in study order.
pub fn groups(rows: &[Row]) -> Vec<Group<'_>> {
    let mut by: BTreeMap<(usize, Mode), Group<'_>> = BTreeMap::new();
    let mut first: BTreeMap<Vec<(String, String)>, usize> = BTreeMap::new();
    for r in rows {
        let values: Vec<(String, String)> = r
            .axes
            .iter()
            .filter(|(f, _)| f != "seed")
            .cloned()
            .collect();
        let order = *first.entry(values.clone()).or_insert(r.case);
        by.entry((order, r.mode))
            .or_insert_with(|| Group {
                values,
                mode: r.mode,
                rows: Vec::new(),
            })
            .rows
            .push(r);
    }
    by.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_interpolate_between_order_statistics() {
        let s = Spread::of([4.0, 1.0, 3.0, 2.0, f64::NAN]).unwrap();
        assert_eq!(
            (s.min, s.q1, s.median, s.q3, s.max),
            (1.0, 1.75, 2.5, 3.25, 4.0)
        );
        assert_eq!(s.n, 4);
        assert!(Spread::of([]).is_none());
    }
}
