//! Book a step: the edges at k + 1 and the barrier check, the energy ledger, the hash and the
//! measures of the new state. The next snapshot does not wait for any of it, so a process
//! books while the agents compute their inputs ([`World::advance_state`], then [`World::book`]).

use super::*;

/// What a step leaves to its booking: the values of tick k it read, and the scales it put in
/// effect at k + 1.
pub(super) struct Booking {
    /// The states at tick k.
    pub(super) before: Vec<RobotState>,
    /// What the robots sensed at tick k.
    pub(super) sensed: Vec<Sensed>,
    /// The inputs applied at tick k (a down robot's braked).
    pub(super) inputs: Vec<ControlInput>,
    /// The scales in effect from tick k + 1 on.
    pub(super) next_scales: Scales,
}

impl World {
    /// Books the last step, if it is not yet: nothing to do after [`World::advance`]. A step
    /// whose pairs crossed the coupling barrier (r ≤ δ_s), or whose energy left the range of
    /// f64, is refused here.
    pub fn book(&mut self) -> Result<(), WorldError> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let Some(b) = self.booking.take() else {
            return Ok(());
        };
        self.check_step_lengths(&b.before)?;
        let (next_edges, min) = edges_near(&self.states, &self.near, &self.coupling, &self.up);
        if min.0 <= self.scenario.delta_s {
            return Err(WorldError::BarrierCrossed {
                tick: self.tick,
                i: min.1,
                j: min.2,
                distance: min.0,
                delta_s: self.scenario.delta_s,
                dt: self.scenario.dt,
            });
        }
        self.min_pair = self.min_pair.min(min.0);
        self.ledger.step(
            &b.before,
            &self.states,
            &b.sensed,
            (&b.inputs, &self.up),
            (&self.edges, &self.scales),
            (&next_edges, &b.next_scales),
        );
        if let Some((quantity, value)) = self.ledger.not_finite() {
            return Err(WorldError::LedgerDiverged {
                tick: self.tick,
                quantity,
                value,
            });
        }
        self.edges = next_edges;
        self.scales = b.next_scales;
        self.measure_state();
        Ok(())
    }

    /// Every robot's step from `before` shorter than the barriers' width a = δ_d − δ_s: a step
    /// longer than that can pass a barrier without feeling it (tunnel through the obstacle, or
    /// land where f64 no longer resolves the formation).
    fn check_step_lengths(&self, before: &[RobotState]) -> Result<(), WorldError> {
        let p = &self.scenario;
        let width = p.a();
        let squared = |a: &RobotState, b: &RobotState| {
            (Vector3::from(b.x) - Vector3::from(a.x)).norm_squared()
        };
        let longest = (before.iter().zip(&self.states))
            .map(|(a, b)| squared(a, b))
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match longest {
            Some((robot, s)) if s >= width * width => Err(WorldError::StepTooLong {
                tick: self.tick,
                robot,
                step: s.sqrt(),
                width,
                dt: p.dt,
                f_c: p.f_c,
                k_o: p.k_o,
            }),
            _ => Ok(()),
        }
    }

    /// Books the last step before something changes what it reads (a robot's status); a
    /// failure waits for the next [`World::book`].
    pub(super) fn settle(&mut self) {
        if let Err(e) = self.book() {
            self.failed.get_or_insert(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Robot 0 held by a damper: in contact at every tick, its sensed force changing with it.
    fn world() -> World {
        let s = Scenario {
            robots: 12,
            environment: Environment::Damper,
            ..Default::default()
        };
        World::new(&s, Mode::Tunable).unwrap()
    }

    /// Inputs of the current tick that push each robot its own way, changing with the tick.
    fn inputs(w: &World) -> Vec<ControlInput> {
        let k = w.tick() as usize;
        let push = |i: usize, axis: usize| ((i * 7 + k / 10 + axis * 3) % 5) as f64 - 2.0;
        (0..w.states().len())
            .map(|i| ControlInput {
                tick: w.tick(),
                robot: i as u32,
                u: [push(i, 0), push(i, 1), push(i, 2)],
                ..ControlInput::default()
            })
            .collect()
    }

    #[test]
    fn booking_later_gives_the_run_of_booking_at_once() {
        // One world books every step at once; the other leaves each booking until a robot's
        // change of status or the next step makes it. Same hash, ledger and summary.
        let (mut now, mut later) = (world(), world());
        for tick in 0..400 {
            let u = inputs(&now);
            now.advance(&u, &[]).unwrap();
            later.advance_state(&u, &[]).unwrap();
            assert_eq!(later.tick(), now.tick());
            assert_eq!(later.states(), now.states());
            if tick == 20 {
                now.set_up(3, false, "test");
                later.set_up(3, false, "test");
            }
        }
        later.book().unwrap();
        assert_eq!(later.running_hash(), now.running_hash());
        assert_eq!(later.edges(), now.edges());
        let (a, b) = (now.finish().unwrap(), later.finish().unwrap());
        assert_eq!(a.summary.energy, b.summary.energy);
        assert!(a.summary.energy.supplied != 0.0, "the inputs did work");
        assert_eq!(a.summary.trajectory_hash, b.summary.trajectory_hash);
        assert_eq!(a.summary.min_pair_distance, b.summary.min_pair_distance);
    }

    #[test]
    fn a_booked_step_supplies_the_work_of_the_forces_sensed_before_it() {
        // Recomputed here from the states and the sensed forces around each step: the drive
        // and the environment's force of tick k (the damper holding robot 0), on the mean
        // velocity of the step, dt Σ (F^c + F^e_i(k)) · (v_i(k) + v_i(k+1)) / 2.
        let mut w = world();
        let f_c = Vector3::new(w.scenario().f_c, 0.0, 0.0);
        let dt = w.scenario().dt;
        for _ in 0..50 {
            let (states, sensed) = (w.states().to_vec(), w.sensed().to_vec());
            let supplied = w.ledger().summary().supplied;
            w.advance_state(&inputs(&w), &[]).unwrap();
            w.book().unwrap();
            let expected: f64 = (states.iter().zip(&sensed).zip(w.states()))
                .map(|((a, se), b)| {
                    let vbar = 0.5 * (Vector3::from(a.v) + Vector3::from(b.v));
                    dt * (f_c + Vector3::from(se.fe)).dot(&vbar)
                })
                .sum();
            let got = w.ledger().summary().supplied - supplied;
            assert!(
                (got - expected).abs() <= 1e-12 * (1.0 + expected.abs()),
                "tick {}: booked {got}, recomputed {expected}",
                w.tick()
            );
            assert!(sensed[0].fe != [0.0; 3] || w.tick() == 1, "robot 0 is held");
        }
    }

    #[test]
    fn a_step_across_the_barrier_is_refused_by_its_booking() {
        // Two robots driven at each other: the state moves (the snapshot shows it), and the
        // booking refuses the step, as does a booking made by a change of status.
        let s = Scenario {
            robots: 2,
            ..Default::default()
        };
        let drive = |w: &World| -> Vec<ControlInput> {
            let mut u = inputs(w);
            u[0].u = [400.0, 0.0, 0.0];
            u[1].u = [-400.0, 0.0, 0.0];
            u
        };
        let mut w = World::new(&s, Mode::Nominal).unwrap();
        let crossed = (0..50).find_map(|_| {
            w.advance_state(&drive(&w), &[]).unwrap();
            w.book().err()
        });
        assert!(
            matches!(crossed, Some(WorldError::BarrierCrossed { .. })),
            "{crossed:?}"
        );
        let mut w = World::new(&s, Mode::Nominal).unwrap();
        let crossed = (0..50).find_map(|_| {
            w.advance_state(&drive(&w), &[]).unwrap();
            w.set_up(1, false, "test");
            w.set_up(1, true, "test");
            w.book().err()
        });
        assert!(
            matches!(crossed, Some(WorldError::BarrierCrossed { .. })),
            "{crossed:?}"
        );
    }

    #[test]
    fn a_step_whose_energy_leaves_f64_is_refused_by_its_booking() {
        // The paper's group in tunable mode with α_M = 1e308, where every robot raises α to
        // α_M at once: the states stay finite, but the springs' storage Σ α V does not, and the
        // ledger would go on measuring inf and NaN.
        let s = Scenario {
            alpha_max: 1e308,
            duration: 1.0,
            ..Scenario::preset("paper-64").unwrap()
        };
        let mut w = World::new(&s, Mode::Tunable).unwrap();
        let raise: Vec<ScaleBroadcast> = (0..s.robots as u32)
            .map(|sender| ScaleBroadcast {
                effective_tick: 1,
                sender,
                reserved: 0,
                alpha: 1e308,
                gamma: 1.0,
            })
            .collect();
        let failed = (0..20).find_map(|k| {
            let broadcasts = if k == 0 { &raise[..] } else { &[] };
            if let Err(e) = w.advance_state(&inputs(&w), broadcasts) {
                return Some(e);
            }
            w.book().err()
        });
        let Some(WorldError::LedgerDiverged {
            quantity, value, ..
        }) = failed
        else {
            panic!("{failed:?}");
        };
        assert!(!value.is_finite(), "{quantity} = {value}");
        assert!(w.states().iter().all(|r| r.x.iter().all(|c| c.is_finite())));
    }

    #[test]
    fn a_robot_driven_through_a_weak_obstacle_is_named_with_the_barrier_it_crossed() {
        // k_o = 1e-30 barely pushes back: the front robot, driven at the obstacle, steps inside δ_s,
        // where the field's force is infinite, and its next state is not finite.
        let mut s = Scenario {
            robots: 2,
            k_o: 1e-30,
            ..Default::default()
        };
        let start = World::new(&s, Mode::Nominal).unwrap().states().to_vec();
        let front = usize::from(start[1].x[0] > start[0].x[0]);
        let x = start[front].x;
        s.obstacle = Some([x[0] + 20.0, x[1], x[2]]);
        let mut w = World::new(&s, Mode::Nominal).unwrap();
        let failed = (0..400).find_map(|_| {
            let mut u = inputs(&w);
            u[front].u = [400.0, 0.0, 0.0];
            u[1 - front].u = [0.0; 3];
            w.advance(&u, &[]).err()
        });
        let Some(WorldError::ObstacleCrossed {
            robot, distance, ..
        }) = failed
        else {
            panic!("{failed:?}");
        };
        assert_eq!(robot, front);
        assert!(distance <= s.delta_s, "{distance}");
        let text = failed.unwrap().to_string();
        assert!(text.contains("or k_o = 1e-30 too weak"), "{text}");
    }

    #[test]
    fn a_cost_past_f64_stops_the_run_naming_the_robot() {
        // The pump's robot 0 is held by the damper, in contact from the start; it reports a
        // coupling sum |S_0| = 1e200, finite, whose cost (κ_d Δ - α |S_0|)^2 is not.
        let s = Scenario::preset("pump").unwrap();
        let mut w = World::new(&s, Mode::Nominal).unwrap();
        let failed = (0..5).find_map(|_| {
            let mut ins = inputs(&w);
            ins[0].s_norm = 1e200;
            w.advance_state(&ins, &[]).err()
        });
        let Some(WorldError::CostDiverged {
            robot: 0, value, ..
        }) = failed
        else {
            panic!("{failed:?}");
        };
        assert!(!value.is_finite());
        let text = failed.unwrap().to_string();
        assert!(text.contains("|S_i| = 1e200 as it reported"), "{text}");
    }

    #[test]
    fn a_robot_flung_past_the_barriers_width_in_one_step_is_named() {
        // 10^7 N on robot 0 for one step of dt = 0.005 moves it u dt² / m = 250 m, far more
        // than δ_d − δ_s: no barrier could have held it. A push of 10^5 N (2.5 m) is allowed.
        let s = Scenario {
            robots: 2,
            ..Default::default()
        };
        let push = |u0: f64| {
            let mut w = World::new(&s, Mode::Nominal).unwrap();
            let mut u = inputs(&w);
            u[0].u = [u0, 0.0, 0.0];
            u[1].u = [0.0; 3];
            w.advance(&u, &[])
        };
        assert!(push(1e5).is_ok());
        let failed = push(1e7);
        let Err(WorldError::StepTooLong {
            tick,
            robot,
            step,
            width,
            ..
        }) = failed
        else {
            panic!("{failed:?}");
        };
        assert_eq!((tick, robot), (1, 0));
        assert!((step - 250.0).abs() < 1e-9, "{step}");
        assert_eq!(width, s.delta_d - s.delta_s);
    }
}
