//! Verlet lists: every robot's candidates, the robots within the reach plus a skin of one
//! tick's positions, kept while no robot has moved half the skin from them. Any robot within
//! the reach at a later tick is then among the candidates (r_ij(k) ≥ r_ij(built) − skin), so
//! the exact lists are found by checking the candidates alone, and the grid is rebuilt only
//! once a robot has moved that far (14–16 times in 2,000 ticks of the bench's scenario, 145 in
//! the paper's 30,000).

use super::{Near, Within};
use crate::RobotState;

/// The skin of the candidate lists beyond the reach, as a share of the reach.
const SKIN_SHARE: f64 = 0.1;

/// A robot may move this share of half the skin before the candidates are rebuilt: the rest
/// absorbs the rounding of the distances compared against the reach and the skin.
const MOVE_SHARE: f64 = 1.0 - 1e-6;

/// How far beyond the reach the candidate lists reach, m.
pub fn skin(reach: f64) -> f64 {
    SKIN_SHARE * reach
}

/// The candidate lists, the positions they were built from and the tick of those positions.
#[derive(Debug, Clone, Default)]
pub struct Verlet {
    wide: Near,
    at: Vec<[f64; 3]>,
    reach: f64,
    since: u64,
    builds: u64,
}

impl Verlet {
    /// Keeps the candidates while every robot of `states` is within half the skin of where
    /// they were built for this reach, or builds them anew from `states`, the positions of
    /// `tick`. Whether it built them.
    pub fn refresh(&mut self, states: &[RobotState], reach: f64, tick: u64) -> bool {
        if self.hold(states, reach) {
            return false;
        }
        self.wide.rebuild_all(states, reach + skin(reach));
        self.at.clear();
        self.at.extend(states.iter().map(|s| s.x));
        self.reach = reach;
        self.since = tick;
        self.builds += 1;
        true
    }

    /// Whether the candidates hold every pair within `reach` of `states`.
    fn hold(&self, states: &[RobotState], reach: f64) -> bool {
        let moved = 0.5 * skin(reach) * MOVE_SHARE;
        self.builds > 0
            && self.reach == reach
            && reach.is_finite()
            && self.at.len() == states.len()
            && states.iter().zip(&self.at).all(|(s, a)| {
                let d2: f64 = (0..3).map(|c| (s.x[c] - a[c]) * (s.x[c] - a[c])).sum();
                d2 <= moved * moved
            })
    }

    /// The tick whose positions the candidates were built from.
    pub fn since(&self) -> u64 {
        self.since
    }

    /// How many times the candidates were built.
    pub fn builds(&self) -> u64 {
        self.builds
    }

    /// Robot i's candidates, ascending.
    pub fn of(&self, i: usize) -> &[u32] {
        self.wide.view().of(i)
    }
}

impl Near {
    /// The exact lists at `reach` (robot i down where `up[i]` is false), found among
    /// candidates that hold every pair within it: the lists [`Near::rebuild_up`] gives.
    pub fn rebuild_from(
        &mut self,
        candidates: &Verlet,
        states: &[RobotState],
        up: &[bool],
        reach: f64,
    ) {
        let within = Within::new(reach);
        self.reach = reach;
        self.offsets.clear();
        self.indices.clear();
        self.down.clear();
        self.down
            .extend((0..states.len()).filter(|&j| !up[j]).map(|j| j as u32));
        self.offsets.push(0);
        for (i, s) in states.iter().enumerate() {
            self.indices.extend(
                (candidates.of(i).iter()).filter(|&&j| within.holds(s.x, states[j as usize].x)),
            );
            self.offsets.push(self.indices.len() as u32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A jittered lattice of `n` robots, `gap` apart.
    fn lattice(n: usize, gap: f64) -> Vec<RobotState> {
        (0..n)
            .map(|k| RobotState {
                x: [
                    (k % 8) as f64 * gap + 0.1 * (k as f64).sin(),
                    (k / 8 % 8) as f64 * gap,
                    (k / 64) as f64 * gap + 0.1 * (k as f64).cos(),
                ],
                v: [0.0; 3],
            })
            .collect()
    }

    #[test]
    fn lists_from_candidates_are_the_grids_while_robots_move_and_go_down() {
        // 300 robots drifting along x and wandering apart (each its own velocity), some going
        // down: at every tick the lists from kept candidates are those built from scratch.
        let (n, reach) = (300, 6.0);
        let mut states = lattice(n, 4.0);
        let mut up = vec![true; n];
        let (mut verlet, mut near, mut grid) =
            (Verlet::default(), Near::default(), Near::default());
        let mut kept = 0;
        for tick in 0..400u64 {
            if tick % 97 == 13 {
                up[(tick as usize * 7) % n] = false;
            }
            if !verlet.refresh(&states, reach, tick) {
                kept += 1;
            }
            near.rebuild_from(&verlet, &states, &up, reach);
            grid.rebuild_up(&states, &up, reach);
            assert_eq!(near.view(), grid.view(), "tick {tick}");
            for (k, s) in states.iter_mut().enumerate() {
                s.x[0] += 0.01 + 0.002 * ((k % 5) as f64);
                s.x[1] += 0.003 * ((k * 31 % 7) as f64 - 3.0);
            }
        }
        // Most ticks kept their candidates, and some built them anew.
        assert!(
            kept > 300 && verlet.builds() > 3,
            "kept {kept}, built {}",
            verlet.builds()
        );
    }

    #[test]
    fn a_move_of_half_the_skin_rebuilds_the_candidates() {
        let reach = 6.0;
        let mut states = lattice(100, 4.0);
        let mut verlet = Verlet::default();
        assert!(
            verlet.refresh(&states, reach, 0),
            "the first refresh builds"
        );
        states[42].x[2] += 0.5 * skin(reach) * 0.99;
        assert!(
            !verlet.refresh(&states, reach, 1),
            "within half the skin: kept"
        );
        assert_eq!(verlet.since(), 0);
        states[42].x[2] += 0.5 * skin(reach) * 0.02;
        assert!(
            verlet.refresh(&states, reach, 2),
            "beyond half the skin: built"
        );
        assert_eq!(verlet.since(), 2);
        assert!(
            verlet.refresh(&states, reach + 1.0, 3),
            "another reach: built"
        );
        states[7].x[0] = f64::NAN;
        assert!(
            verlet.refresh(&states, reach + 1.0, 4),
            "a position not finite: built"
        );
    }

    #[test]
    fn a_pair_closing_in_from_beyond_the_reach_is_listed_at_the_tick_it_arrives() {
        // Two robots start just inside the candidates' reach and close in by half the skin,
        // less a little, each: the pair enters the reach without a rebuild.
        let reach = 6.0;
        let start = reach + skin(reach) * 0.999;
        let mut states = vec![
            RobotState {
                x: [0.0; 3],
                v: [0.0; 3],
            },
            RobotState {
                x: [start, 0.0, 0.0],
                v: [0.0; 3],
            },
        ];
        let (mut verlet, mut near) = (Verlet::default(), Near::default());
        verlet.refresh(&states, reach, 0);
        near.rebuild_from(&verlet, &states, &[true, true], reach);
        assert!(near.view().of(0).is_empty());
        let step = 0.5 * skin(reach) * 0.9999;
        states[0].x[0] += step;
        states[1].x[0] -= step;
        assert!(!verlet.refresh(&states, reach, 1));
        near.rebuild_from(&verlet, &states, &[true, true], reach);
        assert_eq!(near.view().of(0), &[1]);
        assert_eq!(near.view().of(1), &[0]);
    }
}
