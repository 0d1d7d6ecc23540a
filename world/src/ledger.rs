//! The energy ledger: storage H_s, power supplied through the ports, dissipated, and injected by
//! scale changes, with the balance residual.

use crate::Edge;
use nalgebra::Vector3;
use protocol::{ControlInput, Coupling, RobotState, Scales, Scenario, Sensed, energy};
use serde::{Deserialize, Serialize};

/// The ledger's figures for summary.json.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnergySummary {
    pub h0: f64,
    pub h_final: f64,
    pub supplied: f64,
    pub dissipated: f64,
    pub injected: f64,
    pub ledger_residual_max: f64,
    /// What robots going down or coming back changed in the storage: the coupling they cut or made.
    #[serde(default)]
    pub status_change: f64,
    /// What live changes of α_0 did to the storage at the ticks they took effect (the pairs at
    /// α_0 store more or less at once): the operator's change of the system, booked apart.
    #[serde(default)]
    pub tuning: f64,
    /// Σ dt (u_i - u_i^model)·v̄_i: what inputs other than the control law's (held inputs of
    /// late agents in real time) put in; ≈ 0 in lock-step.
    #[serde(default)]
    pub input_mismatch: f64,
    /// min_k (H_s(0) + Σ T_i(0) + supplied(k)); the tanks count only in guarded mode. Almost all
    /// of H_s(0) is α_0 V(R) stored by pairs beyond R, which no port can take out: read
    /// `passivity_slack_min` to judge a run.
    pub passivity_margin_min: f64,
    /// The passivity inequality over the worst stretch of the run: min over ticks k_1 ≤ k_2 of
    /// supplied − ΔH_s − ΔΣT_i between them (robots going down or coming back, and live changes
    /// of α_0, aside). A passive run keeps it ≥ 0 up to the ledger's integration error; energy a
    /// scale change creates beyond what the group dissipates meanwhile makes it negative.
    #[serde(default)]
    pub passivity_slack_min: f64,
    /// Guarded mode's energy tanks (null in the other modes).
    #[serde(default)]
    pub tanks: Option<TankSummary>,
}

/// The robots' energy tanks over a guarded run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TankSummary {
    /// Σ T_i(0).
    pub initial: f64,
    /// Σ T_i at the last tick.
    pub final_level: f64,
    /// The lowest level of any tank at any tick.
    pub min_level: f64,
    /// Paid by the tanks for scale changes (refunds negative).
    pub paid: f64,
    /// Wanted by the robots but not affordable.
    pub refused: f64,
    /// Banked from local damping.
    pub filled: f64,
    /// Refunds that found a tank full, let go: Σ T_i(0) + filled - paid - Σ T_i.
    pub spilled: f64,
    /// Robot-ticks at which a tank limited α.
    pub limited_robot_ticks: u64,
    /// max_k |injected(k) - paid(k)|: what the scale changes injected that no tank paid.
    pub unpaid_max: f64,
    /// Times a robot left contact and brought its edges back to α_0.
    pub returns: u64,
    /// The longest of those returns: from leaving contact to publishing no scale, s.
    pub return_s_max: f64,
}

/// Running energy balance H_s(k) - H_s(0) = supplied - dissipated + injected + residual.
///
/// Powers use the step's mean velocity v̄ = (v_k + v_{k+1})/2, under which the kinetic part of
/// the balance is exact for semi-implicit Euler and the potential part errs by O(dt) over a run.
#[derive(Debug, Clone)]
pub struct Ledger {
    coupling: Coupling,
    mass: f64,
    b: f64,
    beta: f64,
    f_c: f64,
    alpha_0: f64,
    dt: f64,
    /// V(R): what every uncoupled pair stores at unit gain.
    v_range: f64,
    pairs: u64,
    h0: f64,
    h: f64,
    supplied: f64,
    dissipated: f64,
    injected: f64,
    status_change: f64,
    tuning: f64,
    input_mismatch: f64,
    residual_max: f64,
    margin_min: f64,
    /// Σ T_i(0), counted in the storage in guarded mode.
    margin_offset: f64,
    /// The largest slack so far, supplied − ΔH_s − ΔΣT_i + status_change + tuning from tick 0.
    slack_peak: f64,
    /// The least slack gained over any stretch of ticks so far (≤ 0).
    slack_min: f64,
}

impl Ledger {
    pub fn new(s: &Scenario, states: &[RobotState], edges: &[Edge], scales: &Scales) -> Self {
        let coupling = Coupling::new(s);
        let n = states.len() as u64;
        let mut l = Self {
            coupling,
            mass: s.mass,
            b: s.b,
            beta: s.beta,
            f_c: s.f_c,
            alpha_0: s.alpha_0,
            dt: s.dt,
            v_range: coupling.v(s.range),
            pairs: n * (n - 1) / 2,
            h0: 0.0,
            h: 0.0,
            supplied: 0.0,
            dissipated: 0.0,
            injected: 0.0,
            status_change: 0.0,
            tuning: 0.0,
            input_mismatch: 0.0,
            residual_max: 0.0,
            margin_min: 0.0,
            margin_offset: 0.0,
            slack_peak: 0.0,
            slack_min: 0.0,
        };
        l.h0 = l.storage(states, edges, scales);
        l.h = l.h0;
        l.margin_min = l.h0;
        l
    }

    /// H_s = Σ ½ m |v_i|^2 + Σ_{pairs k} α_k V(r_k); pairs beyond R store α_0 V(R).
    pub fn storage(&self, states: &[RobotState], edges: &[Edge], scales: &Scales) -> f64 {
        let kinetic: f64 = states
            .iter()
            .map(|s| 0.5 * self.mass * Vector3::from(s.v).norm_squared())
            .sum();
        let coupled: f64 = edges
            .iter()
            .map(|e| scales.edge(e.i as usize, e.j as usize, self.alpha_0).alpha * e.v)
            .sum();
        let uncoupled = (self.pairs - edges.len() as u64) as f64 * self.alpha_0 * self.v_range;
        kinetic + coupled + uncoupled
    }

    /// Books robots going down or coming back at the current positions: the storage of the
    /// edges they cut or made, kept apart from the scale changes.
    pub fn rebook(
        &mut self,
        states: &[RobotState],
        (old, new): (&[Edge], &[Edge]),
        scales: &Scales,
    ) {
        let change = self.storage(states, new, scales) - self.storage(states, old, scales);
        self.status_change += change;
        self.h += change;
    }

    /// Puts a live change of α_0 and f_c in effect at the current state: what α_0's change does
    /// to the storage is booked apart, as [`EnergySummary::tuning`].
    pub fn retune(
        &mut self,
        (alpha_0, f_c): (f64, f64),
        states: &[RobotState],
        edges: &[Edge],
        scales: &Scales,
    ) -> f64 {
        let before = self.storage(states, edges, scales);
        (self.alpha_0, self.f_c) = (alpha_0, f_c);
        let change = self.storage(states, edges, scales) - before;
        self.tuning += change;
        self.h += change;
        change
    }

    /// Books one step from tick k (`before`, edges and scales at k) to k+1 (`after`, edges and
    /// scales at k+1). `up[i]` is false for a robot that is down over the step: no F^c, no edges.
    pub fn step(
        &mut self,
        before: &[RobotState],
        after: &[RobotState],
        sensed: &[Sensed],
        (inputs, up): (&[ControlInput], &[bool]),
        (edges_k, scales_k): (&[Edge], &Scales),
        (edges_next, scales_next): (&[Edge], &Scales),
    ) {
        let dt = self.dt;
        let f_c = Vector3::new(self.f_c, 0.0, 0.0);
        let vbar: Vec<Vector3<f64>> = before
            .iter()
            .zip(after)
            .map(|(a, b)| 0.5 * (Vector3::from(a.v) + Vector3::from(b.v)))
            .collect();
        // u_i^model = F^c - b v_i - Σ_j (α_ij κ_ij (x_i - x_j) + γ_ij β (v_i - v_j)), F^c only when up.
        let mut model: Vec<Vector3<f64>> = Vec::with_capacity(before.len());
        for (((s, vb), se), &up) in before.iter().zip(&vbar).zip(sensed).zip(up) {
            let fc = if up { f_c } else { Vector3::zeros() };
            self.supplied += dt * (fc + Vector3::from(se.fe)).dot(vb);
            self.dissipated += dt * self.b * Vector3::from(s.v).dot(vb);
            model.push(fc - self.b * Vector3::from(s.v));
        }
        for e in edges_k {
            let (i, j) = (e.i as usize, e.j as usize);
            let sc = scales_k.edge(i, j, self.alpha_0);
            let dv = Vector3::from(before[i].v) - Vector3::from(before[j].v);
            self.dissipated += dt * sc.gamma * self.beta * dv.dot(&(vbar[i] - vbar[j]));
            let dx = Vector3::from(before[i].x) - Vector3::from(before[j].x);
            let f = sc.alpha * self.coupling.kappa(e.r) * dx + sc.gamma * self.beta * dv;
            model[i] -= f;
            model[j] += f;
        }
        for ((inp, m), vb) in inputs.iter().zip(&model).zip(&vbar) {
            self.input_mismatch += dt * (Vector3::from(inp.u) - m).dot(vb);
        }
        // Scale changes at the new positions: Σ (α_new - α_old) V_k.
        for e in edges_next {
            let (i, j) = (e.i as usize, e.j as usize);
            let old = scales_k.edge(i, j, self.alpha_0).alpha;
            let new = scales_next.edge(i, j, self.alpha_0).alpha;
            self.injected += energy::change(old, new, e.v);
        }
        // A scaled pair crossing R switches between its edge scale and α_0 at V(R).
        if scales_k.any() {
            for i in scales_k.published() {
                for j in 0..before.len() {
                    if j == i || (j < i && scales_k.own(j).is_some()) || !up[i] || !up[j] {
                        continue;
                    }
                    let was = self.coupling.in_range(distance(&before[i], &before[j]));
                    let is = self.coupling.in_range(distance(&after[i], &after[j]));
                    if was != is {
                        let a = scales_k.edge(i, j, self.alpha_0).alpha;
                        self.injected += energy::crossing(a, self.alpha_0, self.v_range, is);
                    }
                }
            }
        }
        self.h = self.storage(after, edges_next, scales_next);
        let residual = self.h - self.h0 - self.supplied + self.dissipated
            - self.injected
            - self.status_change
            - self.tuning
            - self.input_mismatch;
        self.residual_max = self.residual_max.max(residual.abs());
        self.margin_min = self
            .margin_min
            .min(self.h0 + self.margin_offset + self.supplied);
    }

    /// Books the passivity slack at the current tick, with the tanks' change since tick 0
    /// (ΣT_i(k) − ΣT_i(0); 0 outside guarded mode).
    pub fn observe_slack(&mut self, tanks_change: f64) {
        let slack =
            self.supplied + self.status_change + self.tuning - (self.h - self.h0) - tanks_change;
        self.slack_peak = self.slack_peak.max(slack);
        self.slack_min = self.slack_min.min(slack - self.slack_peak);
    }

    /// Counts the tanks' initial energy in the storage of the passivity margin.
    pub fn with_tanks(mut self, initial_total: f64) -> Self {
        self.margin_offset = initial_total;
        self.margin_min = self.h0 + initial_total;
        self
    }

    pub fn h0(&self) -> f64 {
        self.h0
    }
    pub fn h(&self) -> f64 {
        self.h
    }
    pub fn supplied(&self) -> f64 {
        self.supplied
    }
    pub fn dissipated(&self) -> f64 {
        self.dissipated
    }
    pub fn injected(&self) -> f64 {
        self.injected
    }

    /// The first of H_s, supplied, dissipated and injected that is not a finite number, with
    /// its value: a ledger past the range of f64 measures nothing.
    pub fn not_finite(&self) -> Option<(&'static str, f64)> {
        [
            ("H_s", self.h),
            ("supplied", self.supplied),
            ("dissipated", self.dissipated),
            ("injected", self.injected),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
    }

    pub fn summary(&self) -> EnergySummary {
        EnergySummary {
            h0: self.h0,
            h_final: self.h,
            supplied: self.supplied,
            dissipated: self.dissipated,
            injected: self.injected,
            ledger_residual_max: self.residual_max,
            status_change: self.status_change,
            tuning: self.tuning,
            input_mismatch: self.input_mismatch,
            passivity_margin_min: self.margin_min,
            passivity_slack_min: self.slack_min,
            tanks: None,
        }
    }
}

fn distance(a: &RobotState, b: &RobotState) -> f64 {
    (Vector3::from(a.x) - Vector3::from(b.x)).norm()
}

#[cfg(test)]
mod balance_tests;

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::energy::Own;

    /// Two robots of the default scenario at rest, `r` apart along x; the scenario, their
    /// states and their edges.
    fn pair(r: f64) -> (Scenario, Vec<RobotState>, Vec<Edge>) {
        let s = Scenario {
            robots: 2,
            ..Default::default()
        };
        let states = vec![
            RobotState {
                x: [0.0; 3],
                v: [0.0; 3],
            },
            RobotState {
                x: [r, 0.0, 0.0],
                v: [0.0; 3],
            },
        ];
        let (edges, _) = crate::edges(&states, &Coupling::new(&s), &[true, true]);
        (s, states, edges)
    }

    /// Robot 0 publishing `alpha` from tick 1.
    fn robot_0_publishes(alpha: f64) -> Scales {
        super::balance_tests::robot_0_at(2, alpha, 1.0)
    }

    fn at_rest(robot: u32) -> ControlInput {
        ControlInput {
            tick: 0,
            robot,
            ..ControlInput::default()
        }
    }

    #[test]
    fn a_coupled_pair_stores_its_scaled_potential() {
        let (s, states, edges) = pair(loaded_spring());
        assert_eq!(edges.len(), 1);
        let l = Ledger::new(&s, &states, &edges, &Scales::none(2));
        let v = Coupling::new(&s).v(edges[0].r);
        assert_eq!(l.h0(), s.alpha_0 * v);
    }

    /// Halfway between δ_d and R of the default scenario: a loaded spring within R.
    fn loaded_spring() -> f64 {
        let s = Scenario::default();
        0.5 * (s.delta_d + s.range)
    }

    #[test]
    fn a_raise_on_a_loaded_spring_is_booked_as_injected_and_as_the_two_ends_bills() {
        let (s, states, edges) = pair(loaded_spring());
        let before = Scales::none(2);
        let after = robot_0_publishes(2.0 * s.alpha_0);
        let mut l = Ledger::new(&s, &states, &edges, &before);
        let sensed = vec![Sensed::default(); 2];
        l.step(
            &states,
            &states,
            &sensed,
            (&[at_rest(0), at_rest(1)], &[true, true]),
            (&edges, &before),
            (&edges, &after),
        );
        let v = edges[0].v;
        assert!(v > 0.0, "a loaded spring: V = {v}");
        assert_eq!(l.injected(), s.alpha_0 * v);
        // What the two tanks would pay for the step: robot 0 alone moved, so it pays it all.
        let own0 = Own {
            before: None,
            after: Some(2.0 * s.alpha_0),
        };
        let own1 = Own::default();
        let v_range = Coupling::new(&s).v(s.range);
        let bills = energy::bill(own0, own1, (true, true), (v, v_range), s.alpha_0)
            + energy::bill(own1, own0, (true, true), (v, v_range), s.alpha_0);
        assert!(
            (bills - l.injected()).abs() <= 1e-12 * l.injected(),
            "{bills}"
        );
        // The storage rose by exactly what was injected, and the balance closes.
        assert!((l.h() - l.h0() - l.injected()).abs() < 1e-9);
        assert!(l.summary().ledger_residual_max < 1e-9);
        // Nothing crossed a port: the passivity slack is negative by what was injected.
        l.observe_slack(0.0);
        assert!((l.summary().passivity_slack_min + l.injected()).abs() < 1e-9);
    }

    #[test]
    fn a_pair_at_rest_with_fixed_scales_books_nothing() {
        let (s, states, edges) = pair(loaded_spring());
        let scales = Scales::none(2);
        let mut l = Ledger::new(&s, &states, &edges, &scales);
        l.step(
            &states,
            &states,
            &[Sensed::default(); 2],
            (&[at_rest(0), at_rest(1)], &[true, true]),
            (&edges, &scales),
            (&edges, &scales),
        );
        let e = l.summary();
        assert_eq!((e.supplied, e.dissipated, e.injected), (0.0, 0.0, 0.0));
        assert_eq!(e.h_final, e.h0);
    }
}
