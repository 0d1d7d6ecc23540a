//! The energy tank of guarded mode (after Ferraguti, Secchi, Fantuzzi, ICRA 2013): a robot pays
//! for every scale change on its edges that injects energy, and banks what its local damping
//! dissipates and what lowering a scale releases. The bills are [`protocol::energy`]'s, the very
//! formulas of the world's energy ledger, so that what the robots pay equals what the scale
//! changes inject; before it publishes, a robot reserves the most its next bill can be.

use crate::ControlParams;
use nalgebra::Vector3;
use protocol::energy::{self, Own};
use protocol::{Group, Member, Scale, Scales};

pub use protocol::near::ENTRY_MARGIN;

/// What robot i remembers of the previous tick to settle the change to this one.
#[derive(Debug)]
struct Previous {
    v: Vector3<f64>,
    scales: Scales,
    /// Every j != i within R, ascending.
    in_range: Vec<u32>,
    /// Every robot down, ascending.
    down: Vec<u32>,
}

/// `clone_from` reuses the lists' memory: an agent process copies its state every tick.
impl Clone for Previous {
    fn clone(&self) -> Self {
        Self {
            v: self.v,
            scales: self.scales.clone(),
            in_range: self.in_range.clone(),
            down: self.down.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.v = source.v;
        self.scales.clone_from(&source.scales);
        self.in_range.clone_from(&source.in_range);
        self.down.clone_from(&source.down);
    }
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
#[derive(Debug)]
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
    /// Fills still to be made up before the tank banks again: a step whose local damping gave
    /// energy back (v_k·v̄ < 0) is paid from the next fills, never from the tank.
    owed: f64,
    prev: Option<Previous>,
}

/// `clone_from` reuses the memory of what the tank remembers.
impl Clone for Tank {
    fn clone(&self) -> Self {
        let mut t = Self {
            prev: None,
            ..*self
        };
        t.prev.clone_from(&self.prev);
        t
    }

    fn clone_from(&mut self, source: &Self) {
        let Self {
            params,
            level,
            paid,
            refused,
            filled,
            spilled,
            owed,
            prev,
        } = source;
        (self.params, self.level, self.paid, self.refused) = (*params, *level, *paid, *refused);
        (self.filled, self.spilled, self.owed) = (*filled, *spilled, *owed);
        self.prev.clone_from(prev);
    }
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
            owed: 0.0,
            prev: None,
        }
    }

    /// A live change of the tank's bound and fill fraction: a level above the new bound is let
    /// go (spilled), as a refund that finds the tank full is.
    pub fn retune(&mut self, max: f64, fill: f64) {
        (self.params.max, self.params.fill) = (max, fill);
        if self.level > max {
            self.spilled += self.level - max;
            self.level = max;
        }
    }

    /// Banks a step's fill b v_k·v̄ dt (times tank_fill) up to tank_max; a negative fill banks
    /// nothing and is owed by the next ones, so that the tank banks no more than the damping took.
    fn bank(&mut self, fill: f64) {
        let due = fill - self.owed;
        if due <= 0.0 {
            self.owed = -due;
            return;
        }
        self.owed = 0.0;
        let banked = due.min((self.params.max - self.level).max(0.0));
        self.level += banked;
        self.filled += banked;
    }

    /// Books the step from the previous tick to this one: the fill from robot i's local damping,
    /// b v_i(k-1)·v̄_i dt, and robot i's bill ([`energy::bill`]) for every pair within R before
    /// or now. The tank holds at most tank_max: fills and refunds beyond it are let go.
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
        self.bank(self.params.fill * self.params.dt * p.b * prev.v.dot(&(0.5 * (prev.v + v))));
        let v_range = p.coupling.v(p.coupling.range);
        let own = |s: &Scales, k: usize| s.own(k).map(|s| s.alpha);
        let me = Own {
            before: own(&prev.scales, i),
            after: own(scales, i),
        };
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
            let them = Own {
                before: own(&prev.scales, j),
                after: own(scales, j),
            };
            let changed = me.before != me.after || them.before != them.after;
            let v = if is && changed { p.coupling.v(r) } else { 0.0 };
            let bill = energy::bill(me, them, (was, is), (v, v_range), p.alpha_0);
            if bill != 0.0 {
                self.level -= bill;
                self.paid += bill;
            }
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

    /// The scale closest to `wanted` whose bills the tank can cover, and whether it was limited.
    ///
    /// Publishing α for the next tick commits robot i to the next settlement's bill: its share of
    /// the crossings of R at the scales in effect now (`Reserve::crossing`), and at most
    /// (α − ᾱ)⁺ V for every pair within R then. A weakened edge may leave R at any later tick,
    /// and a robot within [`ENTRY_MARGIN`] beyond R may enter: the tank holds (α_0 − α)⁺ V(R) in
    /// reserve for every pair within R and (α − α_0)⁺ V(R) for every one about to enter. Where it
    /// cannot, the robot moves α toward what it can cover: toward α_0, or the scale it holds.
    pub fn afford<T: Member>(
        &mut self,
        i: usize,
        group: Group<'_, T>,
        scales: &Scales,
        wanted: Scale,
        p: &ControlParams,
    ) -> (Scale, bool) {
        let reserve = Reserve::of(i, group, scales, p, self.params.dt);
        let budget = self.level - reserve.crossing;
        let cost = |a: f64| reserve.cost(a, p.alpha_0);
        let w = wanted.alpha;
        if cost(w) <= budget {
            return (wanted, false);
        }
        // The cost is convex and piecewise linear in α with its kinks at ᾱ and α_0, and what
        // the tank covers is an interval around its least. Where the tank covers no scale (new
        // pairs within R raised the reserve), the robot pays no raise it cannot cover now and
        // takes the scale of least reserve among the rest.
        let reach = if budget <= 0.0 {
            reserve.held
        } else if reserve.raise_v > 0.0 {
            reserve.held + budget / reserve.raise_v
        } else {
            f64::INFINITY
        };
        let (lo, hi) = (p.alpha_min, p.alpha_max.min(reach.max(p.alpha_min)));
        let within = |a: f64| a.clamp(lo, hi);
        let best = [lo, hi, reserve.held, p.alpha_0, w]
            .map(within)
            .into_iter()
            .fold(within(w), |b, a| {
                let (ca, cb) = (cost(a), cost(b));
                if ca < cb || (ca == cb && (a - w).abs() < (b - w).abs()) {
                    a
                } else {
                    b
                }
            });
        let mut ok = best;
        if cost(best) <= budget {
            let mut bad = w;
            for _ in 0..60 {
                let mid = 0.5 * (ok + bad);
                if cost(mid) <= budget {
                    ok = mid;
                } else {
                    bad = mid;
                }
            }
        }
        let refused = cost(w) - cost(ok);
        if refused.is_finite() {
            self.refused += refused;
        }
        (
            Scale {
                alpha: ok,
                gamma: wanted.gamma,
            },
            true,
        )
    }
}

/// What robot i's next bill can be, from the snapshot and the scales in effect.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reserve {
    /// ᾱ: robot i's own α in effect, α_0 when it does not publish.
    held: f64,
    /// Σ of the largest V each pair that may be within R at the next tick can reach by then.
    raise_v: f64,
    /// Robot i's share of the crossings of R it may have to pay at the next settlement.
    crossing: f64,
    /// Pairs within R, times V(R): any of them may leave R at the scale published.
    leaving_v: f64,
    /// Pairs beyond R and within [`ENTRY_MARGIN`] of it, times V(R).
    entering_v: f64,
}

impl Reserve {
    fn of<T: Member>(
        i: usize,
        group: Group<'_, T>,
        scales: &Scales,
        p: &ControlParams,
        dt: f64,
    ) -> Self {
        let states = group.states;
        let (a0, c) = (p.alpha_0, &p.coupling);
        let range = c.range;
        let v_range = c.v(range);
        let mine = scales.own(i).map(|s| s.alpha);
        let (xi, vi) = (
            Vector3::from(states[i].state().x),
            Vector3::from(states[i].state().v),
        );
        let mut r = Self {
            held: mine.unwrap_or(a0),
            raise_v: 0.0,
            crossing: 0.0,
            leaving_v: 0.0,
            entering_v: 0.0,
        };
        for j in group.near(i).filter(|&j| states[j].up()) {
            let dx = xi - Vector3::from(states[j].state().x);
            let d = dx.norm();
            // A pair moves at most about |ṙ| dt in a tick: twice that bounds where it can be.
            let rdot = dx.dot(&(vi - Vector3::from(states[j].state().v))) / d;
            let h = 2.0 * dt * rdot.abs();
            let inside = c.in_range(d);
            if d - h <= range {
                // V has one minimum, at δ_d, so its largest over [d - h, d + h] is at an end.
                r.raise_v += c.v(d).max(c.v(d + h)).max(c.v(d - h));
            }
            if inside {
                r.leaving_v += v_range;
            } else {
                r.entering_v += v_range;
            }
            if inside == c.in_range(d + if inside { h } else { -h }) {
                continue;
            }
            let theirs = scales.own(j).map(|s| s.alpha);
            let share = energy::crossing_share(mine, theirs, a0);
            if share != 0.0 {
                let old = energy::edge_alpha(mine, theirs, a0);
                let bill = share * energy::crossing(old, a0, v_range, !inside);
                r.crossing += bill.max(0.0);
            }
        }
        r
    }

    /// The most robot i can be billed at the next settlement and the one after for publishing α.
    fn cost(&self, a: f64, alpha_0: f64) -> f64 {
        let times = |x: f64, v: f64| if x > 0.0 { x * v } else { 0.0 };
        times(a - self.held, self.raise_v)
            + times(alpha_0 - a, self.leaving_v)
            + times(a - alpha_0, self.entering_v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{RobotState, ScaleBroadcast, Scenario};

    fn tank(initial: f64) -> Tank {
        Tank::new(TankParams {
            initial,
            max: 10.0,
            fill: 1.0,
            dt: 0.01,
        })
    }

    #[test]
    fn a_negative_fill_banks_nothing_and_is_made_up_by_the_next() {
        let mut t = tank(1.0);
        t.bank(-0.5);
        assert_eq!((t.level, t.filled), (1.0, 0.0));
        t.bank(0.25);
        assert_eq!((t.level, t.filled), (1.0, 0.0));
        t.bank(1.0);
        assert_eq!((t.level, t.filled), (1.75, 0.75));
        t.bank(20.0);
        assert_eq!(t.level, 10.0, "a fill stops at tank_max");
    }

    /// Two robots at rest 20 m apart (R = 22): robot 0 wants α below α_0 = 30.
    fn pair(tank_level: f64, own: Option<f64>) -> (Scale, bool) {
        let p = crate::ControlParams::new(&Scenario::default());
        let states = [
            RobotState {
                x: [0.0; 3],
                v: [0.0; 3],
            },
            RobotState {
                x: [20.0, 0.0, 0.0],
                v: [0.0; 3],
            },
        ];
        let near = protocol::Near::build(&states, protocol::near::reach(p.coupling.range));
        let broadcasts: Vec<ScaleBroadcast> = own
            .map(|alpha| ScaleBroadcast {
                effective_tick: 0,
                sender: 0,
                reserved: 0,
                alpha,
                gamma: 1.0,
            })
            .into_iter()
            .collect();
        let scales = Scales::from_broadcasts(2, 0, &broadcasts);
        let mut t = tank(tank_level);
        let wanted = Scale {
            alpha: 10.0,
            gamma: 1.0,
        };
        t.afford(0, Group::new(&states, near.view()), &scales, wanted, &p)
    }

    #[test]
    fn a_weakened_edge_needs_its_leave_in_reserve() {
        let p = crate::ControlParams::new(&Scenario::default());
        let leave = 20.0 * p.coupling.v(p.coupling.range);
        // An empty tank cannot weaken the edge at all; one holding the leave can.
        assert_eq!(
            pair(0.0, None),
            (
                Scale {
                    alpha: 30.0,
                    gamma: 1.0
                },
                true
            )
        );
        assert_eq!(
            pair(leave, None),
            (
                Scale {
                    alpha: 10.0,
                    gamma: 1.0
                },
                false
            )
        );
        // Half of it weakens the edge half way.
        let (s, limited) = pair(0.5 * leave, None);
        assert!(limited && (s.alpha - 20.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn a_robot_that_cannot_cover_its_reserve_raises_only_what_it_can_pay_now() {
        let p = crate::ControlParams::new(&Scenario::default());
        // Robot 0 holds α = 10 with nothing in its tank: raising to α_0 would cost
        // 20 V(20) it does not have, so it keeps its scale rather than overdraw.
        let (s, limited) = pair(0.0, Some(10.0));
        assert!(limited && s.alpha == 10.0, "{s:?}");
        let raise = 20.0 * p.coupling.v(20.0);
        let (s, _) = pair(0.5 * raise, Some(10.0));
        assert!((s.alpha - 20.0).abs() < 1e-6, "{s:?}");
    }
}
