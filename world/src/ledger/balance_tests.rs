//! One booked step against the integrator and the agents' control law, term by term: the
//! kinetic energy the states gain is what the booked terms and the springs' work say, to
//! rounding; what the balance leaves is the potential's error, of order dt² per step; a scaled
//! pair crossing R is booked at the storage it leaves or takes.

use super::*;
use crate::physics::integrate;
use protocol::{Group, Near, ScaleBroadcast};

/// The paper's parameters at time step `dt`, on `robots` robots.
fn scenario(robots: usize, dt: f64) -> Scenario {
    Scenario {
        robots,
        dt,
        ..Scenario::preset("paper-64").unwrap()
    }
}

/// Three robots within R of each other (R = 22, δ_s = 5), each moving its own way, two of
/// them pushed by the environment.
fn triangle() -> (Vec<RobotState>, Vec<Sensed>) {
    let at = |x: [f64; 3], v: [f64; 3]| RobotState { x, v };
    let states = vec![
        at([0.0, 0.0, 0.0], [1.0, -0.5, 0.3]),
        at([12.0, 3.0, 1.0], [-0.7, 0.2, 0.9]),
        at([4.0, 14.0, -2.0], [0.4, 1.1, -0.6]),
    ];
    let push = |fe: [f64; 3]| Sensed {
        fe,
        ..Sensed::default()
    };
    let sensed = vec![
        push([0.8, -0.3, 0.2]),
        Sensed::default(),
        push([0.0, 0.0, 0.5]),
    ];
    (states, sensed)
}

/// Robot 0's published scale (α, γ) in effect at tick 1.
pub(super) fn robot_0_at(robots: usize, alpha: f64, gamma: f64) -> Scales {
    let b = ScaleBroadcast {
        effective_tick: 1,
        sender: 0,
        reserved: 0,
        alpha,
        gamma,
    };
    Scales::from_broadcasts(robots, 1, &[b])
}

/// Every robot's input from the agents' own control law at these states and scales.
fn control_law(s: &Scenario, states: &[RobotState], scales: &Scales) -> Vec<ControlInput> {
    let p = agent::ControlParams::new(s);
    let near = Near::build(states, protocol::near::reach(s.range));
    (0..states.len())
        .map(|i| ControlInput {
            robot: i as u32,
            u: agent::control_input(i, Group::new(states, near.view()), scales, &p)
                .u
                .into(),
            ..ControlInput::default()
        })
        .collect()
}

/// One step from `states`: the ledger before and after it, the states after, the edges before.
struct Booked {
    before: EnergySummary,
    after: EnergySummary,
    next: Vec<RobotState>,
    edges_k: Vec<Edge>,
}

/// The world's integrator steps `states` under `inputs` and the sensed forces; a ledger
/// opened at `states` books the step.
fn book(
    s: &Scenario,
    (states, sensed): (&[RobotState], &[Sensed]),
    inputs: &[ControlInput],
    (scales_k, scales_next): (&Scales, &Scales),
) -> Booked {
    let coupling = Coupling::new(s);
    let up = vec![true; states.len()];
    let (edges_k, _) = crate::edges(states, &coupling, &up);
    let mut ledger = Ledger::new(s, states, &edges_k, scales_k);
    let before = ledger.summary();
    let mut next = states.to_vec();
    integrate(&mut next, inputs, sensed, s.dt, s.mass);
    let (edges_next, _) = crate::edges(&next, &coupling, &up);
    ledger.step(
        states,
        &next,
        sensed,
        (inputs, &up),
        (&edges_k, scales_k),
        (&edges_next, scales_next),
    );
    Booked {
        before,
        after: ledger.summary(),
        next,
        edges_k,
    }
}

fn kinetic(s: &Scenario, states: &[RobotState]) -> f64 {
    (states.iter())
        .map(|st| 0.5 * s.mass * Vector3::from(st.v).norm_squared())
        .sum()
}

fn mean_velocity(a: &RobotState, b: &RobotState) -> Vector3<f64> {
    0.5 * (Vector3::from(a.v) + Vector3::from(b.v))
}

/// The springs' work over the step at the forces of tick k, -dt Σ_edges α κ(r)(x_i - x_j)·(v̄_i - v̄_j).
fn spring_work(s: &Scenario, states: &[RobotState], b: &Booked, scales: &Scales) -> f64 {
    let coupling = Coupling::new(s);
    (b.edges_k.iter())
        .map(|e| {
            let (i, j) = (e.i as usize, e.j as usize);
            let alpha = scales.edge(i, j, s.alpha_0).alpha;
            let dx = Vector3::from(states[i].x) - Vector3::from(states[j].x);
            let dvbar =
                mean_velocity(&states[i], &b.next[i]) - mean_velocity(&states[j], &b.next[j]);
            -s.dt * alpha * coupling.kappa(e.r) * dx.dot(&dvbar)
        })
        .sum()
}

#[test]
fn the_kinetic_energy_a_step_gains_is_the_booked_work_and_the_springs() {
    // Semi-implicit Euler makes ½m|v|² gain exactly dt Σ (u_i + F^e_i)·v̄_i. With u_i the
    // control law's, that is supplied − dissipated + the springs' work; with an input off the
    // law by δ, the booked input mismatch is dt δ·v̄. Robot 0 publishes (α, γ) = (12, 0.4),
    // so the inter-robot damping of its edges runs at γβ.
    let s = scenario(3, 0.005);
    let (states, sensed) = triangle();
    let scales = robot_0_at(3, 12.0, 0.4);
    let law = control_law(&s, &states, &scales);
    let delta = Vector3::new(0.3, -0.2, 0.1);
    let mut off = law.clone();
    off[1].u = (Vector3::from(off[1].u) + delta).into();
    for (inputs, mismatch_of) in [(&law, 0.0), (&off, 1.0)] {
        let b = book(&s, (&states, &sensed), inputs, (&scales, &scales));
        let gained = kinetic(&s, &b.next) - kinetic(&s, &states);
        let (e0, e1) = (&b.before, &b.after);
        let mismatch = e1.input_mismatch - e0.input_mismatch;
        let expected_mismatch =
            mismatch_of * s.dt * delta.dot(&mean_velocity(&states[1], &b.next[1]));
        assert!(
            (mismatch - expected_mismatch).abs() <= 1e-15,
            "mismatch booked {mismatch}, recomputed {expected_mismatch}"
        );
        let booked = (e1.supplied - e0.supplied) - (e1.dissipated - e0.dissipated) + mismatch;
        let springs = spring_work(&s, &states, &b, &scales);
        assert!(
            (gained - booked - springs).abs() <= 1e-13,
            "kinetic energy gained {gained}, booked work {booked} + springs {springs}"
        );
        assert!(e1.dissipated > e0.dissipated && springs.abs() > 1e-4);
    }
}

#[test]
fn what_a_step_leaves_of_the_balance_is_of_order_dt_squared() {
    // The kinetic part closes exactly (above); the potential part books the springs at the
    // forces of tick k, an error of order dt² per step. Halving dt quarters it, with or
    // without a change of scale in the step (robot 0 publishing α = 12 from k + 1 on), which
    // the ledger books at the positions of k + 1.
    let (states, sensed) = triangle();
    let none = Scales::none(3);
    let raised = robot_0_at(3, 12.0, 1.0);
    for (scales_k, scales_next) in [(&none, &none), (&none, &raised)] {
        let left = |dt: f64| {
            let s = scenario(3, dt);
            let inputs = control_law(&s, &states, scales_k);
            let b = book(&s, (&states, &sensed), &inputs, (scales_k, scales_next));
            b.after.ledger_residual_max
        };
        let (coarse, fine) = (left(0.01), left(0.005));
        let ratio = coarse / fine;
        assert!(
            (3.5..=4.5).contains(&ratio),
            "residual {coarse} at dt 0.01, {fine} at dt 0.005: ratio {ratio}"
        );
        assert!(
            coarse > 1e-9,
            "the step leaves an error to measure: {coarse}"
        );
    }
}

#[test]
fn a_scaled_pair_crossing_the_range_is_booked_at_the_storage_it_leaves_or_takes() {
    // Robot 0 publishes α = 12 throughout. Leaving R, the pair's storage goes from α V(r) to
    // the α_0 V(R) every uncoupled pair stores: the ledger books (α_0 − α) V(R) as injected;
    // entering, its opposite. What the balance leaves is the step's small part inside or
    // outside R, far below the jump.
    let s = scenario(2, 0.005);
    let coupling = Coupling::new(&s);
    let scales = robot_0_at(2, 12.0, 1.0);
    let jump = (s.alpha_0 - 12.0) * coupling.v(s.range);
    for (from, speed, entering) in [(s.range - 1e-4, 1.0, false), (s.range + 1e-4, -1.0, true)] {
        let states = vec![
            RobotState {
                x: [0.0; 3],
                v: [-speed, 0.0, 0.0],
            },
            RobotState {
                x: [from, 0.0, 0.0],
                v: [speed, 0.0, 0.0],
            },
        ];
        let sensed = vec![Sensed::default(); 2];
        let inputs = control_law(&s, &states, &scales);
        let b = book(&s, (&states, &sensed), &inputs, (&scales, &scales));
        let r_next = b.next[1].x[0] - b.next[0].x[0];
        assert_eq!(coupling.in_range(r_next), entering, "r {from} → {r_next}");
        let injected = b.after.injected - b.before.injected;
        let expected = if entering { -jump } else { jump };
        assert!(
            (injected - expected).abs() <= 1e-12 * jump.abs(),
            "entering {entering}: injected {injected}, the storage's jump {expected}"
        );
        let left = b.after.ledger_residual_max;
        assert!(
            left <= 1e-2 * jump.abs(),
            "entering {entering}: residual {left}, jump {jump}"
        );
    }
}
