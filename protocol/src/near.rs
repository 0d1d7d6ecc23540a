//! Who is near whom at one tick: for every robot, the robots within a reach of it, in ascending
//! order (compressed sparse rows), and the robots down. A uniform grid of cell size `reach` keeps
//! the search linear in N for a group of bounded density; the lists are exactly those that
//! comparing every pair gives. The world finds them every tick among Verlet candidates
//! ([`Verlet`]), rebuilt on the grid only when a robot has moved far enough, and publishes them
//! beside the snapshot; a controller visits only the robots that can matter to it.

use crate::Member;
use nalgebra::Vector3;
use rustc_hash::FxHashMap;

mod verlet;

pub use verlet::{Verlet, skin};

/// How far beyond R a robot counts as about to enter a robot's range (the tank's entry reserve), m.
pub const ENTRY_MARGIN: f64 = 0.5;

/// Below this many robots, every pair is compared: faster than sorting them into cells.
const BRUTE_FORCE_BELOW: usize = 96;

/// The reach of the lists a controller needs: R + [`ENTRY_MARGIN`].
pub fn reach(range: f64) -> f64 {
    range + ENTRY_MARGIN
}

/// r_ij = |x_i - x_j|, as every controller and the world evaluate it.
pub fn distance<T: Member>(states: &[T], i: usize, j: usize) -> f64 {
    (Vector3::from(states[i].state().x) - Vector3::from(states[j].state().x)).norm()
}

/// For every robot i, every j != i (up or down) with r_ij <= reach, ascending; and the robots down.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Near {
    reach: f64,
    /// `offsets[i]..offsets[i + 1]` is robot i's list in `indices`.
    offsets: Vec<u32>,
    indices: Vec<u32>,
    down: Vec<u32>,
    /// Scratch, kept to reuse its memory.
    order: Vec<u32>,
    keys: Vec<[i64; 3]>,
    cells: Cells,
}

impl Near {
    /// The lists for `states` at `reach`.
    pub fn build<T: Member>(states: &[T], reach: f64) -> Self {
        let mut near = Self::default();
        near.rebuild(states, reach);
        near
    }

    /// Rebuilds the lists in place, reusing the memory of the last build.
    pub fn rebuild<T: Member>(&mut self, states: &[T], reach: f64) {
        self.fill(
            states.len(),
            |i| states[i].state().x,
            |i| states[i].up(),
            reach,
        );
    }

    /// [`Near::rebuild`] from plain states, every robot up.
    pub fn rebuild_all(&mut self, states: &[crate::RobotState], reach: f64) {
        self.fill(states.len(), |i| states[i].x, |_| true, reach);
    }

    /// [`Near::rebuild`] from plain states, with robot i down where `up[i]` is false.
    pub fn rebuild_up(&mut self, states: &[crate::RobotState], up: &[bool], reach: f64) {
        self.fill(states.len(), |i| states[i].x, |i| up[i], reach);
    }

    fn fill(
        &mut self,
        n: usize,
        x: impl Fn(usize) -> [f64; 3],
        up: impl Fn(usize) -> bool,
        reach: f64,
    ) {
        let r = |i: usize, j: usize| (Vector3::from(x(i)) - Vector3::from(x(j))).norm();
        let within = Within::new(reach);
        let within = |i: usize, j: usize| within.holds(x(i), x(j));
        self.reach = reach;
        self.offsets.clear();
        self.indices.clear();
        self.down.clear();
        self.down
            .extend((0..n).filter(|&j| !up(j)).map(|j| j as u32));
        self.offsets.push(0);
        let key = |x: [f64; 3]| {
            [
                (x[0] / reach).floor() as i64,
                (x[1] / reach).floor() as i64,
                (x[2] / reach).floor() as i64,
            ]
        };
        self.keys.clear();
        self.keys.extend((0..n).map(|i| key(x(i))));
        // A few robots are compared faster than they are sorted into cells.
        let gridded = n > BRUTE_FORCE_BELOW
            && reach.is_finite()
            && reach > 0.0
            && self
                .keys
                .iter()
                .flatten()
                .all(|k| k.unsigned_abs() <= 1 << 40);
        if !gridded {
            for i in 0..n {
                self.indices.extend(
                    (0..n)
                        .filter(|&j| j != i && r(i, j) <= reach)
                        .map(|j| j as u32),
                );
                self.offsets.push(self.indices.len() as u32);
            }
            return;
        }
        let keys = &self.keys;
        self.order.clear();
        self.order.extend(0..n as u32);
        self.order.sort_unstable_by_key(|&i| (keys[i as usize], i));
        self.cells.clear(keys);
        let mut start = 0;
        for k in 1..=n {
            if k == n || keys[self.order[k] as usize] != keys[self.order[start] as usize] {
                self.cells
                    .insert(keys[self.order[start] as usize], (start as u32, k as u32));
                start = k;
            }
        }
        for (i, c) in keys.iter().enumerate() {
            let from = self.indices.len();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let Some((a, b)) = self.cells.get([c[0] + dx, c[1] + dy, c[2] + dz]) else {
                            continue;
                        };
                        for &j in &self.order[a as usize..b as usize] {
                            let j = j as usize;
                            if j != i && within(i, j) {
                                self.indices.push(j as u32);
                            }
                        }
                    }
                }
            }
            self.indices[from..].sort_unstable();
            self.offsets.push(self.indices.len() as u32);
        }
    }

    /// The reach the lists were built at.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// A borrowed view of the lists.
    pub fn view(&self) -> NearView<'_> {
        NearView {
            lists: Lists::All {
                offsets: &self.offsets,
                indices: &self.indices,
            },
            down: &self.down,
        }
    }

    /// Every pair (i < j) within reach, in (i, j) order.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.view().pairs()
    }

    /// The lists as one slice of words: offsets (N + 1), indices, then the robots down.
    pub fn words(&self) -> impl Iterator<Item = u32> + '_ {
        self.offsets
            .iter()
            .chain(&self.indices)
            .chain(&self.down)
            .copied()
    }

    /// The number of words [`Near::words`] gives.
    pub fn word_count(&self) -> usize {
        self.offsets.len() + self.indices.len() + self.down.len()
    }

    /// The number of entries in all lists (twice the number of pairs within reach).
    pub fn entries(&self) -> usize {
        self.indices.len()
    }

    /// The number of robots.
    pub fn robots(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// The number of robots down.
    pub fn down_count(&self) -> usize {
        self.down.len()
    }
}

/// r_ij <= reach, decided on the squared distance away from the boundary (no square root), and
/// as r_ij itself within a few ulps of it: the same answer as `r <= reach`.
#[derive(Debug, Clone, Copy)]
struct Within {
    reach: f64,
    inside: f64,
    outside: f64,
}

impl Within {
    fn new(reach: f64) -> Self {
        Self {
            reach,
            inside: reach * reach * (1.0 - 1e-9),
            outside: reach * reach * (1.0 + 1e-9),
        }
    }

    fn holds(&self, a: [f64; 3], b: [f64; 3]) -> bool {
        let d2 = (Vector3::from(a) - Vector3::from(b)).norm_squared();
        d2 <= self.inside || (d2 <= self.outside && d2.sqrt() <= self.reach)
    }
}

/// The grid's occupied cells by key, each a range of the cell-sorted robots: a dense box of
/// cells when the robots' cells span few (an index: the hash look-ups took about a third of a
/// rebuild of 1,024 robots), a hash map when they are spread far apart.
#[derive(Debug, Clone, Default, PartialEq)]
struct Cells {
    /// The box's lowest key and its extent per axis; empty when the map is used.
    low: [i64; 3],
    extent: [i64; 3],
    dense: Vec<(u32, u32)>,
    sparse: FxHashMap<[i64; 3], (u32, u32)>,
}

/// The dense box may hold this many cells per robot (and a few more) before the map is used.
const DENSE_CELLS_PER_ROBOT: usize = 8;

impl Cells {
    /// Empties the grid, and chooses its form for the cells of `keys`.
    fn clear(&mut self, keys: &[[i64; 3]]) {
        self.dense.clear();
        self.sparse.clear();
        self.extent = [0; 3];
        let (mut low, mut high) = ([i64::MAX; 3], [i64::MIN; 3]);
        for k in keys {
            for a in 0..3 {
                low[a] = low[a].min(k[a]);
                high[a] = high[a].max(k[a]);
            }
        }
        let limit = (DENSE_CELLS_PER_ROBOT * keys.len() + 64) as u64;
        let mut cells = 1u64;
        for a in 0..3 {
            // Keys lie within ±2^40 (checked by the caller), so a span fits in u64.
            cells = cells.saturating_mul((high[a] - low[a] + 1) as u64);
        }
        if keys.is_empty() || cells > limit {
            return;
        }
        self.low = low;
        self.extent = [0, 1, 2].map(|a| high[a] - low[a] + 1);
        self.dense.resize(cells as usize, (0, 0));
    }

    /// The slot of a key inside the dense box, if it lies there.
    fn slot(&self, k: [i64; 3]) -> Option<usize> {
        let mut at = 0i64;
        for ((&k, &low), &extent) in k.iter().zip(&self.low).zip(&self.extent) {
            let d = k - low;
            if d < 0 || d >= extent {
                return None;
            }
            at = at * extent + d;
        }
        Some(at as usize)
    }

    fn insert(&mut self, k: [i64; 3], range: (u32, u32)) {
        if self.dense.is_empty() {
            self.sparse.insert(k, range);
        } else if let Some(at) = self.slot(k) {
            self.dense[at] = range;
        }
    }

    /// The robots of cell `k` as a range of the sorted order, if any are there.
    fn get(&self, k: [i64; 3]) -> Option<(u32, u32)> {
        if self.dense.is_empty() {
            return self.sparse.get(&k).copied();
        }
        self.slot(k).map(|at| self.dense[at]).filter(|(a, b)| a < b)
    }
}

/// Why published lists cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NearError {
    #[error(
        "neighbour lists of {words} words cannot hold {robots} robots, {entries} entries and {down} robots down"
    )]
    Size {
        words: usize,
        robots: usize,
        entries: usize,
        down: usize,
    },
    #[error("neighbour list offsets are not ascending from 0 to {entries}")]
    Offsets { entries: usize },
    #[error(
        "robot {robot}'s neighbour list is not ascending, names itself or a robot beyond {robots}"
    )]
    List { robot: usize, robots: usize },
    #[error("the list of robots down is not ascending or names a robot beyond {robots}")]
    Down { robots: usize },
}

/// Lists as published (every robot's) or as one controller keeps them (its own), borrowed, with
/// the robots down.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearView<'a> {
    lists: Lists<'a>,
    down: &'a [u32],
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Lists<'a> {
    All {
        offsets: &'a [u32],
        indices: &'a [u32],
    },
    One {
        robot: usize,
        list: &'a [u32],
    },
}

impl<'a> NearView<'a> {
    /// Splits published words (as [`Near::words`] lays them out) and checks the parts a reader
    /// of robot `robot`'s list needs: its offsets, its list and the robots down. Other robots'
    /// lists are not checked (that would cost O(N) for every list read), and [`NearView::of`]
    /// never reads out of bounds.
    pub fn from_words(
        words: &'a [u32],
        robots: usize,
        entries: usize,
        down: usize,
        robot: usize,
    ) -> Result<Self, NearError> {
        if robots.checked_add(1 + entries + down) != Some(words.len()) {
            return Err(NearError::Size {
                words: words.len(),
                robots,
                entries,
                down,
            });
        }
        let (offsets, rest) = words.split_at(robots + 1);
        let (indices, down) = rest.split_at(entries);
        // Only the offsets this robot reads are checked: checking all would cost every agent
        // O(N) per tick.
        let (a, b) = (
            offsets.get(robot).copied().unwrap_or(0),
            offsets.get(robot + 1).copied().unwrap_or(0),
        );
        if offsets[0] != 0 || offsets[robots] as usize != entries || a > b || b as usize > entries {
            return Err(NearError::Offsets { entries });
        }
        let view = Self {
            lists: Lists::All { offsets, indices },
            down,
        };
        let own = view.of(robot);
        if robot >= robots
            || own.windows(2).any(|w| w[0] >= w[1])
            || own
                .iter()
                .any(|&j| j as usize >= robots || j as usize == robot)
        {
            return Err(NearError::List { robot, robots });
        }
        if down.windows(2).any(|w| w[0] >= w[1]) || down.iter().any(|&j| j as usize >= robots) {
            return Err(NearError::Down { robots });
        }
        Ok(view)
    }

    /// Only robot `robot`'s list, as its controller keeps it (every other robot's list reads
    /// empty), and the robots down.
    pub fn one(robot: usize, list: &'a [u32], down: &'a [u32]) -> Self {
        Self {
            lists: Lists::One { robot, list },
            down,
        }
    }

    /// Robot i's list: every j != i within reach, ascending.
    pub fn of(&self, i: usize) -> &'a [u32] {
        match self.lists {
            Lists::All { offsets, indices } => {
                let (Some(&a), Some(&b)) = (offsets.get(i), offsets.get(i + 1)) else {
                    return &[];
                };
                indices.get(a as usize..b as usize).unwrap_or(&[])
            }
            Lists::One { robot, list } if robot == i => list,
            Lists::One { .. } => &[],
        }
    }

    /// The robots down, ascending.
    pub fn down(&self) -> &'a [u32] {
        self.down
    }

    /// Every pair (i < j) within reach whose lists this view holds, in (i, j) order.
    pub fn pairs(self) -> impl Iterator<Item = (usize, usize)> + 'a {
        let robots = match self.lists {
            Lists::All { offsets, .. } => 0..offsets.len().saturating_sub(1),
            Lists::One { robot, .. } => robot..robot + 1,
        };
        robots.flat_map(move |i| {
            self.of(i)
                .iter()
                .map(|&j| j as usize)
                .filter(move |&j| j > i)
                .map(move |j| (i, j))
        })
    }
}

/// The group at one tick as a controller reads it: every robot's snapshot entry, and who is
/// near whom.
#[derive(Debug)]
pub struct Group<'a, T> {
    pub states: &'a [T],
    pub near: NearView<'a>,
}

impl<T> Clone for Group<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Group<'_, T> {}

impl<'a, T: Member> Group<'a, T> {
    pub fn new(states: &'a [T], near: NearView<'a>) -> Self {
        Self { states, near }
    }

    /// The robots j within reach of robot i (up or down), ascending.
    pub fn near(self, i: usize) -> impl Iterator<Item = usize> + 'a {
        self.near.of(i).iter().map(|&j| j as usize)
    }

    /// r_ij.
    pub fn distance(&self, i: usize, j: usize) -> f64 {
        distance(self.states, i, j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotState;

    fn scatter(n: usize, side: f64, seed: u64) -> Vec<RobotState> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| RobotState {
                x: [side * next() - 3.0, side * next(), side * (next() - 0.5)],
                v: [0.0; 3],
            })
            .collect()
    }

    fn brute(states: &[RobotState], reach: f64) -> Vec<Vec<u32>> {
        (0..states.len())
            .map(|i| {
                (0..states.len())
                    .filter(|&j| j != i && distance(states, i, j) <= reach)
                    .map(|j| j as u32)
                    .collect()
            })
            .collect()
    }

    #[test]
    fn grid_lists_equal_every_pair_compared() {
        for (n, side, reach) in [
            (1, 5.0, 2.0),
            (100, 30.0, 7.5),
            (500, 80.0, 10.5),
            (300, 4.0, 0.3),
        ] {
            let states = scatter(n, side, n as u64);
            let near = Near::build(&states, reach);
            let expect = brute(&states, reach);
            for (i, e) in expect.iter().enumerate() {
                assert_eq!(near.view().of(i), &e[..], "n {n} robot {i}");
            }
            assert!(near.view().pairs().all(|(i, j)| i < j));
            assert_eq!(near.pairs().count() * 2, near.entries());
        }
    }

    #[test]
    fn clusters_far_apart_use_the_map_of_cells_and_give_the_same_lists() {
        // Two groups 10 km apart: their box of cells is far larger than the robots, so the cells
        // go into the hash map; one group alone fits the dense box.
        let mut states = scatter(300, 40.0, 11);
        for s in &mut states[150..] {
            s.x[0] += 1e4;
        }
        for (states, dense) in [(&states[..], false), (&states[..150], true)] {
            let near = Near::build(states, 6.0);
            assert_eq!(near.cells.dense.is_empty(), !dense);
            let expect = brute(states, 6.0);
            for (i, e) in expect.iter().enumerate() {
                assert_eq!(near.view().of(i), &e[..], "robot {i}");
            }
        }
    }

    #[test]
    fn a_pair_at_the_reach_to_the_ulp_is_decided_as_its_distance_is() {
        // 100 robots (gridded), pairs spread around r = reach by a few ulps and by 1e-9 relative.
        let reach = 5.5f64;
        let mut states = scatter(100, 400.0, 5);
        let offsets = [
            reach,
            reach.next_up(),
            reach.next_down(),
            reach.next_up().next_up(),
            reach * (1.0 + 1e-9),
            reach * (1.0 - 1e-9),
            reach * (1.0 + 3e-9),
            (reach * reach / 2.0).sqrt(),
        ];
        for (k, d) in offsets.iter().enumerate() {
            // x = 0 keeps every difference exact; the pairs lie 20 m apart along y.
            let base = [0.0, 1000.0 + 20.0 * k as f64, -3.5];
            states[2 * k].x = base;
            states[2 * k + 1].x = if k == 7 {
                [base[0] + d, base[1], base[2] + d]
            } else {
                [base[0] + d, base[1], base[2]]
            };
        }
        let near = Near::build(&states, reach);
        let expect = brute(&states, reach);
        for (i, e) in expect.iter().enumerate() {
            assert_eq!(near.view().of(i), &e[..], "robot {i}");
        }
    }

    #[test]
    fn far_flung_positions_fall_back_to_every_pair() {
        let mut states = scatter(20, 10.0, 3);
        states[4].x = [1e300, 0.0, 0.0];
        states[5].x = [1e300, 1.0, 0.0];
        let near = Near::build(&states, 5.0);
        assert_eq!(
            (0..20)
                .map(|i| near.view().of(i).to_vec())
                .collect::<Vec<_>>(),
            brute(&states, 5.0)
        );
    }

    #[test]
    fn published_words_are_checked() {
        let states = scatter(50, 20.0, 9);
        let near = Near::build(&states, 6.0);
        let words: Vec<u32> = near.words().collect();
        let (n, e) = (50, near.entries());
        let view = NearView::from_words(&words, n, e, 0, 7).unwrap();
        assert_eq!(view, near.view());
        assert!(matches!(
            NearView::from_words(&words[1..], n, e, 0, 7),
            Err(NearError::Size { .. })
        ));
        let mut bad = words.clone();
        bad[8] = u32::MAX;
        assert!(NearView::from_words(&bad, n, e, 0, 7).is_err());
        let mut bad = words.clone();
        let at = near.offsets[7] as usize + n + 1;
        if near.view().of(7).len() > 1 {
            bad.swap(at, at + 1);
            assert!(matches!(
                NearView::from_words(&bad, n, e, 0, 7),
                Err(NearError::List { robot: 7, .. })
            ));
        }
        assert!(NearView::from_words(&words, n, e, 0, 50).is_err());
    }
}
