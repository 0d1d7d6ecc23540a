//! The energy tank of guarded mode (after Ferraguti, Secchi, Fantuzzi, ICRA 2013): a robot pays
//! for every increase of the coupling scale on its edges before it is made, and banks what its
//! local damping dissipates and what lowering a scale releases. The books use the very formulas
//! of the world's energy ledger, so that what the robots pay equals what the scale changes inject.

use crate::ControlParams;
use nalgebra::Vector3;
use protocol::{Group, Member, Scale, Scales};

pub use protocol::near::ENTRY_MARGIN;

/// What robot i remembers of the previous tick to settle the change to this one.
#[derive(Debug, Clone)]
struct Previous {
    v: Vector3<f64>,
    scales: Scales,
    /// Every j != i within R, ascending.
    in_range: Vec<u32>,
    /// Every robot down, ascending.
    down: Vec<u32>,
}

/// Tank parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TankParams {
    pub initial: f64,
    pub max: f64,
    pub fill: f64,
    pub dt: f64,
}

/// One robot's tank and its books.
#[derive(Debug, Clone)]
pub struct Tank {
    pub params: TankParams,
    /// T_i.
    pub level: f64,
    /// Paid for scale changes so far (refunds negative).
    pub paid: f64,
    /// Wanted but not affordable so far.
    pub refused: f64,
    /// Banked from local damping so far.
    pub filled: f64,
    /// Refunds that found the tank full (released from the coupling, stored nowhere) so far.
    pub spilled: f64,
    prev: Option<Previous>,
}

/// The robots in both ascending lists, ascending, each with whether it is in the first.
fn merged<'a>(
    a: &'a [u32],
    b: impl Iterator<Item = u32> + 'a,
) -> impl Iterator<Item = (u32, bool)> + 'a {
    let mut a = a.iter().copied().peekable();
    let mut b = b.peekable();
    std::iter::from_fn(move || match (a.peek().copied(), b.peek().copied()) {
        (Some(x), Some(y)) if x == y => {
            a.next();
            b.next();
            Some((x, true))
        }
        (Some(x), Some(y)) if x < y => a.next().map(|x| (x, true)),
        (Some(_), Some(_)) | (None, Some(_)) => b.next().map(|y| (y, false)),
        (Some(_), None) => a.next().map(|x| (x, true)),
        (None, None) => None,
    })
}

impl Tank {
    pub fn new(params: TankParams) -> Self {
        Self {
            level: params.initial,
            params,
            paid: 0.0,
            refused: 0.0,
            filled: 0.0,
            spilled: 0.0,
            prev: None,
        }
    }

    /// Books the step from the previous tick to this one: the fill from robot i's local damping,
    /// b v_i(k-1)·v̄_i dt, and its share of every scale change on its edges at the new positions.
    /// An edge's change is split evenly between the ends that publish (now or before). The tank
    /// holds at most tank_max: fills and refunds beyond it are let go.
    pub fn settle<T: Member>(
        &mut self,
        i: usize,
        group: Group<'_, T>,
        scales: &Scales,
        p: &ControlParams,
    ) {
        let states = group.states;
        let Some(prev) = self.prev.take() else {
            return;
        };
        let v = Vector3::from(states[i].state().v);
        let fill = self.params.fill * self.params.dt * p.b * prev.v.dot(&(0.5 * (prev.v + v)));
        let room = (self.params.max - self.level).max(0.0);
        let banked = fill.min(room);
        self.level += banked;
        self.filled += banked;
        let v_range = p.coupling.v(p.coupling.range);
        let published = |s: &Scales, k: usize| s.own(k).is_some();
        // Only a pair within R before or now can change: those within R before, and those within
        // reach now (a superset of those within R).
        for (j, was) in merged(&prev.in_range, group.near(i).map(|j| j as u32)) {
            let j = j as usize;
            // The step settled is the world's step from the previous tick, over which a pair
            // with a robot down was no edge; a robot going down or coming back since cuts or
            // makes edges at this tick, which the world books apart from scale changes.
            if prev.down.binary_search(&(j as u32)).is_ok() {
                continue;
            }
            let r = group.distance(i, j);
            let is = p.coupling.in_range(r);
            if !was && !is {
                continue;
            }
            let mut delta = 0.0;
            if is {
                let old = prev.scales.edge(i, j, p.alpha_0).alpha;
                let new = scales.edge(i, j, p.alpha_0).alpha;
                if old != new {
                    delta += (new - old) * p.coupling.v(r);
                }
            }
            if was != is && (published(&prev.scales, i) || published(&prev.scales, j)) {
                let jump = (prev.scales.edge(i, j, p.alpha_0).alpha - p.alpha_0) * v_range;
                delta += if is { jump } else { -jump };
            }
            let mine = published(&prev.scales, i) || published(scales, i);
            if delta == 0.0 || !mine {
                continue;
            }
            let theirs = published(&prev.scales, j) || published(scales, j);
            let share = if theirs { 0.5 * delta } else { delta };
            self.level -= share;
            self.paid += share;
        }
        // A refund fills the tank up to tank_max only; the rest is let go.
        if self.level > self.params.max {
            self.spilled += self.level - self.params.max;
            self.level = self.params.max;
        }
    }

    /// Remembers this tick for the next settlement.
    pub fn remember<T: Member>(
        &mut self,
        i: usize,
        group: Group<'_, T>,
        scales: &Scales,
        p: &ControlParams,
    ) {
        let mut prev = self.prev.take().unwrap_or_else(|| Previous {
            v: Vector3::zeros(),
            scales: Scales::none(0),
            in_range: Vec::new(),
            down: Vec::new(),
        });
        prev.v = Vector3::from(group.states[i].state().v);
        prev.scales.clone_from(scales);
        prev.in_range.clear();
        prev.in_range.extend(
            group
                .near(i)
                .filter(|&j| p.coupling.in_range(group.distance(i, j)))
                .map(|j| j as u32),
        );
        prev.down.clear();
        prev.down.extend_from_slice(group.near.down());
        self.prev = Some(prev);
    }

    /// The largest scale up to `wanted` that the tank can cover now. Raising robot i's scale to α
    /// costs at most Σ_j (α - α_ij)⁺ V(r_ij) over its edges, and every robot just beyond R that
    /// may enter it will cost (α - α_0)⁺ V(R): the tank holds that in reserve, and the robot
    /// lowers α toward α_0 when it cannot. Returns the scale and whether it was limited.
    pub fn afford<T: Member>(
        &mut self,
        i: usize,
        group: Group<'_, T>,
        scales: &Scales,
        wanted: Scale,
        p: &ControlParams,
    ) -> (Scale, bool) {
        let states = group.states;
        // V is settled at the next positions: reserve the largest V the pair can reach in a tick,
        // r ± 2 dt |ṙ| (V has one minimum, at δ_d, so the largest is at an end).
        let vi = Vector3::from(states[i].state().v);
        let dt = self.params.dt;
        let edges: Vec<(f64, f64)> = crate::neighbours(i, group, &p.coupling)
            .map(|(j, r, dx)| {
                let rdot = dx.dot(&(vi - Vector3::from(states[j].state().v))) / r;
                let h = 2.0 * dt * rdot.abs();
                let v = p
                    .coupling
                    .v(r)
                    .max(p.coupling.v(r + h))
                    .max(p.coupling.v(r - h));
                (scales.edge(i, j, p.alpha_0).alpha, v)
            })
            .collect();
        let range = p.coupling.range;
        let near = group
            .near(i)
            .filter(|&j| states[j].up())
            .map(|j| group.distance(i, j))
            .filter(|&r| r > range && r <= range + ENTRY_MARGIN)
            .count() as f64;
        let entry = near * p.coupling.v(range);
        let cost = |a: f64| {
            edges
                .iter()
                .map(|(old, v)| (a - old).max(0.0) * v)
                .sum::<f64>()
                + (a - p.alpha_0).max(0.0) * entry
        };
        if cost(wanted.alpha) <= self.level {
            return (wanted, false);
        }
        let floor = edges
            .iter()
            .map(|e| e.0)
            .fold(wanted.alpha.min(p.alpha_0), f64::min)
            .max(p.alpha_min);
        let (mut lo, mut hi) = (floor, wanted.alpha);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if cost(mid) <= self.level {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.refused += cost(wanted.alpha) - cost(lo);
        (
            Scale {
                alpha: lo,
                gamma: wanted.gamma,
            },
            true,
        )
    }
}
