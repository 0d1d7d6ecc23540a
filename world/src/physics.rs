//! The edges within R and the integrator step (semi-implicit Euler).

use super::*;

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
pub(crate) fn visit_pair(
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
