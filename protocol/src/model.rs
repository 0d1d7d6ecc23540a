//! The coupling and obstacle potentials and the edge-scale rule: the model both sides must agree on.

use crate::message::{Scale, ScaleBroadcast};
use crate::scenario::{Potential, Scenario};

/// The inter-robot coupling potential V(r) with unit gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coupling {
    pub kind: Potential,
    /// δ_s.
    pub delta_s: f64,
    /// a = δ_d - δ_s.
    pub a: f64,
    /// R.
    pub range: f64,
}

impl Coupling {
    pub fn new(s: &Scenario) -> Self {
        Self {
            kind: s.potential,
            delta_s: s.delta_s,
            a: s.a(),
            range: s.range,
        }
    }

    /// b = R - δ_s, the smooth potential's zero-force offset.
    fn b(&self) -> f64 {
        self.range - self.delta_s
    }

    /// V(r) for r < R, V(R) beyond; +∞ at or inside the barrier δ_s.
    pub fn v(&self, r: f64) -> f64 {
        let u = r.min(self.range) - self.delta_s;
        if u <= 0.0 {
            return f64::INFINITY;
        }
        let a = self.a;
        match self.kind {
            // V = ln(u/a) + a/u - 1
            Potential::Leonard => (u / a).ln() + a / u - 1.0,
            // V = [-(u - a) + (a + b) ln(u/a) + ab/u - b]/(b - a)
            Potential::Smooth => {
                let b = self.b();
                (-(u - a) + (a + b) * (u / a).ln() + a * b / u - b) / (b - a)
            }
        }
    }

    /// dV/dr for r < R, 0 for r >= R; -∞ at or inside the barrier δ_s.
    pub fn dv(&self, r: f64) -> f64 {
        if r >= self.range {
            return 0.0;
        }
        let u = r - self.delta_s;
        if u <= 0.0 {
            return f64::NEG_INFINITY;
        }
        let a = self.a;
        match self.kind {
            // dV/dr = (u - a)/u^2
            Potential::Leonard => (u - a) / (u * u),
            // dV/dr = (u - a)(b - u)/((b - a) u^2)
            Potential::Smooth => {
                let b = self.b();
                (u - a) * (b - u) / ((b - a) * u * u)
            }
        }
    }

    /// κ_ij = (dV/dr)/r, so that ∇_{x_i} V_ij = κ_ij (x_i - x_j).
    pub fn kappa(&self, r: f64) -> f64 {
        self.dv(r) / r
    }

    /// Whether a pair at distance r is coupled: j ∈ N_i iff r_ij <= R.
    pub fn in_range(&self, r: f64) -> bool {
        r <= self.range
    }
}

/// The point obstacle's repulsive potential V_o(d).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleField {
    /// k_o; 0 means no obstacle.
    pub k_o: f64,
    /// δ_s.
    pub delta_s: f64,
    /// δ_d, the contact distance.
    pub delta_d: f64,
    /// a = δ_d - δ_s.
    pub a: f64,
}

impl ObstacleField {
    pub fn new(s: &Scenario) -> Self {
        Self {
            k_o: s.k_o,
            delta_s: s.delta_s,
            delta_d: s.delta_d,
            a: s.a(),
        }
    }

    /// Robot i is in contact iff d_i < δ_d (and the obstacle exists).
    pub fn in_contact(&self, d: f64) -> bool {
        self.k_o > 0.0 && d < self.delta_d
    }

    /// V_o(d) = k_o [ln((d - δ_s)/a) + a/(d - δ_s) - 1] for d < δ_d, 0 beyond.
    pub fn v(&self, d: f64) -> f64 {
        if !self.in_contact(d) {
            return 0.0;
        }
        let u = d - self.delta_s;
        if u <= 0.0 {
            return f64::INFINITY;
        }
        self.k_o * ((u / self.a).ln() + self.a / u - 1.0)
    }

    /// dV_o/dd = k_o (u - a)/u^2 with u = d - δ_s, for d < δ_d; 0 beyond.
    pub fn dv(&self, d: f64) -> f64 {
        if !self.in_contact(d) {
            return 0.0;
        }
        let u = d - self.delta_s;
        if u <= 0.0 {
            return f64::NEG_INFINITY;
        }
        self.k_o * (u - self.a) / (u * u)
    }
}

/// The scales every robot has in effect at one tick: `None` where it publishes none. Only the
/// few robots that publish are stored, by robot, so that a tick costs nothing per robot.
#[derive(Debug, PartialEq, Default)]
pub struct Scales {
    robots: usize,
    own: Vec<(u32, Scale)>,
}

/// `clone_from` reuses the memory of the published scales.
impl Clone for Scales {
    fn clone(&self) -> Self {
        Self {
            robots: self.robots,
            own: self.own.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.robots = source.robots;
        self.own.clone_from(&source.own);
    }
}

impl Scales {
    /// No robot has a published scale in effect.
    pub fn none(robots: usize) -> Self {
        Self {
            robots,
            own: Vec::new(),
        }
    }

    /// The scales in effect at `tick`: exactly the broadcasts that take effect then (the last
    /// one of a robot that sent several).
    pub fn from_broadcasts(robots: usize, tick: u64, broadcasts: &[ScaleBroadcast]) -> Self {
        let mut s = Self::none(robots);
        for b in broadcasts
            .iter()
            .filter(|b| b.effective_tick == tick && (b.sender as usize) < robots)
        {
            let scale = Scale {
                alpha: b.alpha,
                gamma: b.gamma,
            };
            match s.own.binary_search_by_key(&b.sender, |e| e.0) {
                Ok(at) => s.own[at].1 = scale,
                Err(at) => s.own.insert(at, (b.sender, scale)),
            }
        }
        s
    }

    /// Robot i's own published scale in effect, if any.
    pub fn own(&self, i: usize) -> Option<Scale> {
        let i = u32::try_from(i).ok()?;
        self.own
            .binary_search_by_key(&i, |e| e.0)
            .ok()
            .map(|at| self.own[at].1)
    }

    /// Whether any robot has a published scale in effect.
    pub fn any(&self) -> bool {
        !self.own.is_empty()
    }

    /// Robots with a published scale in effect, ascending.
    pub fn published(&self) -> impl Iterator<Item = usize> + '_ {
        self.own.iter().map(|e| e.0 as usize)
    }

    /// The number of robots.
    pub fn robots(&self) -> usize {
        self.robots
    }

    /// α_ij, γ_ij: the nominal (α_0, 1) unless i or j publishes; then that scale, the minimum of two.
    pub fn edge(&self, i: usize, j: usize, alpha_0: f64) -> Scale {
        if self.own.is_empty() {
            return edge_scale(None, None, alpha_0);
        }
        edge_scale(self.own(i), self.own(j), alpha_0)
    }
}

/// The edge-scale rule: the minimum of the published scales of both ends, nominal if neither publishes.
pub fn edge_scale(si: Option<Scale>, sj: Option<Scale>, alpha_0: f64) -> Scale {
    match (si, sj) {
        (None, None) => Scale {
            alpha: alpha_0,
            gamma: 1.0,
        },
        (Some(s), None) | (None, Some(s)) => s,
        (Some(a), Some(b)) => Scale {
            alpha: a.alpha.min(b.alpha),
            gamma: a.gamma.min(b.gamma),
        },
    }
}

/// f_i = (κ_d Δ - α |S_i|)², the cost of a robot in contact presenting scale α with coupling
/// sum |S_i| (the agent minimises it, the world measures it).
pub fn contact_cost(kappa_d: f64, delta: f64, alpha: f64, s_norm: f64) -> f64 {
    let e = kappa_d * delta - alpha * s_norm;
    e * e
}

#[cfg(test)]
mod tests {
    use super::*;

    fn couplings() -> [Coupling; 2] {
        let mut s = Scenario::default();
        let l = Coupling::new(&s);
        s.potential = Potential::Smooth;
        [l, Coupling::new(&s)]
    }

    #[test]
    fn gradient_matches_finite_difference() {
        for c in couplings() {
            let mut r = 5.3;
            while r < 21.9 {
                let h = 1e-6;
                let fd = (c.v(r + h) - c.v(r - h)) / (2.0 * h);
                let dv = c.dv(r);
                assert!(
                    (fd - dv).abs() <= 1e-6 * (1.0 + dv.abs()),
                    "{:?} r={r}: {fd} vs {dv}",
                    c.kind
                );
                r += 0.05;
            }
        }
        let o = ObstacleField::new(&Scenario::default());
        let mut d = 5.3;
        while d < 14.99 {
            let h = 1e-6;
            let fd = (o.v(d + h) - o.v(d - h)) / (2.0 * h);
            assert!(
                (fd - o.dv(d)).abs() <= 1e-5 * (1.0 + fd.abs()),
                "obstacle d={d}"
            );
            d += 0.05;
        }
    }

    #[test]
    fn minimum_zero_at_delta_d_and_barrier_at_delta_s() {
        for c in couplings() {
            assert_eq!(c.v(15.0), 0.0);
            assert_eq!(c.dv(15.0), 0.0);
            assert!(c.v(14.0) > 0.0 && c.v(16.0) > 0.0);
            assert!(c.v(5.0 + 1e-9) > 15.0);
            assert!(c.v(5.0 + 1e-12) > c.v(5.0 + 1e-9));
            assert_eq!(c.v(5.0), f64::INFINITY);
        }
        let o = ObstacleField::new(&Scenario::default());
        assert_eq!(o.v(15.0), 0.0);
        assert!(o.v(5.0 + 1e-9) > 30.0 * 15.0);
        assert!(o.dv(10.0) < 0.0, "the obstacle repels");
    }

    #[test]
    fn no_force_beyond_range_and_smooth_is_continuous() {
        let [l, s] = couplings();
        for c in [l, s] {
            assert_eq!(c.dv(22.0), 0.0);
            assert_eq!(c.dv(40.0), 0.0);
            assert_eq!(c.v(40.0), c.v(22.0));
            assert!((c.v(22.0 - 1e-9) - c.v(22.0)).abs() < 1e-9);
        }
        assert!(l.dv(22.0 - 1e-9) > 0.02, "leonard's force jumps at R");
        assert!(
            s.dv(22.0 - 1e-9).abs() < 1e-9,
            "smooth's force is continuous at R"
        );
    }

    #[test]
    fn edge_scale_is_the_minimum_of_both_ends() {
        let (sa, sb) = (
            Scale {
                alpha: 2.0,
                gamma: 0.5,
            },
            Scale {
                alpha: 1.0,
                gamma: 3.0,
            },
        );
        let (a, b) = (Some(sa), Some(sb));
        assert_eq!(
            edge_scale(None, None, 30.0),
            Scale {
                alpha: 30.0,
                gamma: 1.0
            }
        );
        assert_eq!(edge_scale(a, None, 30.0), sa);
        assert_eq!(edge_scale(None, b, 30.0), sb);
        assert_eq!(
            edge_scale(a, b, 30.0),
            Scale {
                alpha: 1.0,
                gamma: 0.5
            }
        );
        assert_eq!(edge_scale(a, b, 30.0), edge_scale(b, a, 30.0));
    }

    #[test]
    fn the_contact_cost_vanishes_where_the_scale_presents_the_desired_stiffness() {
        // κ_d Δ = 6: α |S_i| = 6 costs nothing; no coupling, or twice the stiffness wanted
        // (α |S_i| = 12), costs 6² = 36.
        assert_eq!(contact_cost(2.0, 3.0, 1.5, 4.0), 0.0);
        assert_eq!(contact_cost(2.0, 3.0, 0.0, 4.0), 36.0);
        assert_eq!(contact_cost(2.0, 3.0, 3.0, 4.0), 36.0);
    }
}
