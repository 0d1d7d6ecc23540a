//! The control law's unit tests.

use super::*;
use protocol::RobotState;

fn params() -> ControlParams {
    ControlParams::new(&Scenario::default())
}

#[test]
fn alpha_star_is_the_brute_force_minimiser() {
    let p = params();
    for s_norm in [1e-7, 1e-3, 0.004, 0.02, 0.1, 0.5, 3.0, 50.0, 1e4, 1e6] {
        let a = alpha_star(s_norm, &p);
        // Brute force over a log grid of [α_m, α_M], refined around the best point.
        let (lo, hi) = (p.alpha_min.ln(), p.alpha_max.ln());
        let grid = |lo: f64, hi: f64| {
            (0..=20_000)
                .map(move |k| (lo + (hi - lo) * k as f64 / 20_000.0).exp())
                .map(|a| (cost(a, s_norm, &p), a))
                .fold((f64::INFINITY, 0.0), |m, c| if c.0 < m.0 { c } else { m })
        };
        let (best_f, best_a) = grid(lo, hi);
        assert!(cost(a, s_norm, &p) <= best_f + 1e-12, "s={s_norm}");
        assert!(
            (a - best_a).abs() <= 1e-3 * best_a,
            "s={s_norm}: {a} vs {best_a}"
        );
    }
}

#[test]
fn alpha_star_clips_at_both_ends() {
    let p = params();
    assert_eq!(alpha_star(0.0, &p), p.alpha_max);
    assert_eq!(alpha_star(1e-9, &p), p.alpha_max);
    assert_eq!(alpha_star(1e9, &p), p.alpha_min);
    assert_eq!(alpha_star(0.5, &p), 2.0);
    assert_eq!(gamma_star(0.0, &p), p.gamma_max);
    let p_floor = ControlParams {
        gamma_min: 0.1,
        ..p
    };
    assert_eq!(gamma_star(1e9, &p_floor), 0.1);
    assert_eq!(gamma_star(0.25, &p), 2.0);
}

fn out(s_norm: f64) -> ControlOutput {
    ControlOutput {
        u: Vector3::zeros(),
        coupling: Vector3::zeros(),
        s: Vector3::new(s_norm, 0.0, 0.0),
        d: Vector3::zeros(),
        neighbours: 1,
        robot: 0,
        vdot: 0.0,
    }
}

#[test]
fn adversarial_schedule_raises_alpha_while_the_springs_relax() {
    let mut p = params();
    p.alpha_schedule = AlphaSchedule::Adversarial;
    let mut s = ScaleSchedule::default();
    let relaxing = ControlOutput {
        vdot: -0.1,
        ..out(0.5)
    };
    let loading = ControlOutput {
        vdot: 0.1,
        ..out(0.5)
    };
    assert_eq!(
        s.publish(0, Mode::Tunable, true, &relaxing, &p)
            .unwrap()
            .alpha,
        p.alpha_max
    );
    assert_eq!(
        s.publish(1, Mode::Tunable, true, &loading, &p)
            .unwrap()
            .alpha,
        p.alpha_min
    );
    assert_eq!(s.publish(2, Mode::Nominal, true, &relaxing, &p), None);
}

#[test]
fn schedule_recomputes_every_k_bar_while_in_contact() {
    let p = params();
    let mut s = ScaleSchedule::default();
    assert_eq!(s.publish(0, Mode::Tunable, false, &out(0.5), &p), None);
    assert_eq!(
        s.publish(5, Mode::Tunable, true, &out(0.5), &p)
            .unwrap()
            .alpha,
        2.0
    );
    // Kept between recomputations, recomputed at start + K̄.
    assert_eq!(
        s.publish(6, Mode::Tunable, true, &out(0.25), &p)
            .unwrap()
            .alpha,
        2.0
    );
    assert_eq!(
        s.publish(24, Mode::Tunable, true, &out(0.25), &p)
            .unwrap()
            .alpha,
        2.0
    );
    assert_eq!(
        s.publish(25, Mode::Tunable, true, &out(0.25), &p)
            .unwrap()
            .alpha,
        4.0
    );
    assert_eq!(s.publish(26, Mode::Tunable, false, &out(0.25), &p), None);
    // A new contact starts a new schedule.
    assert_eq!(
        s.publish(30, Mode::Tunable, true, &out(0.5), &p)
            .unwrap()
            .alpha,
        2.0
    );
    assert_eq!(s.publish(31, Mode::Nominal, true, &out(0.5), &p), None);
}

#[test]
fn control_input_is_the_pinned_law() {
    let p = params();
    let states = [
        RobotState {
            x: [0.0, 0.0, 0.0],
            v: [1.0, 0.0, 0.0],
        },
        RobotState {
            x: [10.0, 0.0, 0.0],
            v: [0.0, 0.0, 0.0],
        },
        RobotState {
            x: [30.0, 0.0, 0.0],
            v: [0.0, 0.0, 0.0],
        },
    ];
    let scales = Scales::none(3);
    let near = protocol::Near::build(&states, protocol::near::reach(p.coupling.range));
    let out = control_input(0, Group::new(&states, near.view()), &scales, &p);
    assert_eq!(out.neighbours, 1, "robot 2 is beyond R");
    // r = 10, u = 5, a = 10: dV/dr = (5 - 10)/25 = -0.2, κ = -0.02.
    let kappa = -0.02;
    let expect_x = -30.0 * kappa * -10.0 - 0.5 * 1.0 + 0.5 - 0.5 * 1.0;
    assert!(
        (out.u.x - expect_x).abs() < 1e-12,
        "{} vs {expect_x}",
        out.u.x
    );
    assert!((out.s.x - kappa * -10.0).abs() < 1e-15);
}

/// Two ticks of robot 5 in guarded mode (its tank settles the first in the second), with
/// lists at the controllers' reach, its own list only, and every robot listed.
#[test]
fn a_controller_reading_only_its_list_steps_as_one_reading_every_robot() {
    let s = Scenario::default();
    let p = params();
    let at = |k: f64| -> Vec<RobotState> {
        (0..40)
            .map(|j| {
                let j = j as f64;
                RobotState {
                    x: [
                        (j % 4.0) * 9.0 + k,
                        ((j / 4.0).floor() % 5.0) * 9.5,
                        (j / 20.0).floor() * 10.0 + 0.3 * k * (j % 3.0),
                    ],
                    v: [0.1 * (j % 5.0), -0.05 * k, 0.02 * j],
                }
            })
            .collect()
    };
    let scales = Scales::from_broadcasts(
        40,
        1,
        &[ScaleBroadcast {
            effective_tick: 1,
            sender: 6,
            reserved: 0,
            alpha: 45.0,
            gamma: 1.5,
        }],
    );
    let reach = protocol::near::reach(p.coupling.range);
    #[derive(Clone, Copy)]
    enum Lists {
        AtReach,
        Own,
        Every,
    }
    let run = |lists: Lists| {
        let mut a = Agent::new(5, &s, Mode::Guarded);
        [0.0, 0.4]
            .iter()
            .enumerate()
            .map(|(k, &dx)| {
                let states = at(dx);
                let near = protocol::Near::build(&states, reach);
                let every = protocol::Near::build(&states, f64::INFINITY);
                let view = match lists {
                    Lists::AtReach => near.view(),
                    Lists::Own => protocol::NearView::one(5, near.view().of(5), &[]),
                    Lists::Every => every.view(),
                };
                a.step(
                    k as u64,
                    Group::new(&states, view),
                    &Sensed::default(),
                    &scales,
                )
            })
            .collect::<Vec<_>>()
    };
    let at_reach = run(Lists::AtReach);
    let own = run(Lists::Own);
    let every = run(Lists::Every);
    assert!(at_reach[0].output.neighbours > 2);
    assert_eq!(at_reach, own);
    assert_eq!(at_reach, every);
}
