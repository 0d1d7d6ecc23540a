//! One robot's controller: its neighbour set, its control input u_i, the tuned scales α*_i and
//! γ*_i, and the schedule on which it broadcasts them. Plain functions on plain data: the
//! in-process loop and the agent process ([`process`]) call the same code.

pub mod process;
pub mod tank;

include!(concat!(env!("OUT_DIR"), "/build_id.rs"));

use tank::{Tank, TankParams};

use nalgebra::Vector3;
use protocol::{
    AlphaSchedule, ControlInput, Coupling, Group, Member, Mode, Scale, ScaleBroadcast, Scales,
    Scenario, Sensed,
};

/// The parameters of the control law, resolved from a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlParams {
    pub coupling: Coupling,
    pub alpha_0: f64,
    pub beta: f64,
    pub b: f64,
    pub f_c: f64,
    pub kappa_d: f64,
    pub delta: f64,
    pub alpha_min: f64,
    pub alpha_max: f64,
    pub gamma_tuning: bool,
    pub beta_d: f64,
    pub delta_v: f64,
    pub gamma_min: f64,
    pub gamma_max: f64,
    /// K̄ = round(T̄/dt).
    pub k_bar: u64,
    pub alpha_schedule: AlphaSchedule,
    pub seed: u64,
}

impl ControlParams {
    pub fn new(s: &Scenario) -> Self {
        Self {
            coupling: Coupling::new(s),
            alpha_0: s.alpha_0,
            beta: s.beta,
            b: s.b,
            f_c: s.f_c,
            kappa_d: s.kappa_d,
            delta: s.delta,
            alpha_min: s.alpha_min,
            alpha_max: s.alpha_max,
            gamma_tuning: s.gamma_tuning,
            beta_d: s.beta_d,
            delta_v: s.delta_v,
            gamma_min: s.gamma_min,
            gamma_max: s.gamma_max,
            k_bar: s.k_bar(),
            alpha_schedule: s.alpha_schedule,
            seed: s.seed,
        }
    }

    /// F^c = (f_c, 0, 0).
    pub fn f_c_vec(&self) -> Vector3<f64> {
        Vector3::new(self.f_c, 0.0, 0.0)
    }
}

/// u_i and the sums it is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// u_i = -Σ α_ij κ_ij (x_i - x_j) - Σ γ_ij β (v_i - v_j) + F^c - b v_i.
    pub u: Vector3<f64>,
    /// The coupling part, -Σ_j α_ij κ_ij (x_i - x_j).
    pub coupling: Vector3<f64>,
    /// S_i = Σ_j κ_ij (x_i - x_j), unit gain.
    pub s: Vector3<f64>,
    /// D_i = Σ_j β (v_i - v_j).
    pub d: Vector3<f64>,
    /// |N_i|.
    pub neighbours: usize,
    /// i.
    pub robot: usize,
    /// V̇_i = Σ_j κ_ij (x_i - x_j)·(v_i - v_j), the rate of change of robot i's coupling energy.
    pub vdot: f64,
}

/// The neighbours j of robot i, N_i = { j != i, j up : r_ij <= R }, with r_ij and x_i - x_j, in
/// index order. Only the robots within the group's reach of i are visited.
pub fn neighbours<'a, T: Member>(
    i: usize,
    group: Group<'a, T>,
    coupling: &'a Coupling,
) -> impl Iterator<Item = (usize, f64, Vector3<f64>)> + 'a {
    let states = group.states;
    let xi = Vector3::from(states[i].state().x);
    group.near(i).filter_map(move |j| {
        let sj = &states[j];
        if !sj.up() {
            return None;
        }
        let d = xi - Vector3::from(sj.state().x);
        let r = d.norm();
        coupling.in_range(r).then_some((j, r, d))
    })
}

/// Robot i's control input at one tick, from the snapshot and the scales in effect (issue 2, u_i).
pub fn control_input<T: Member>(
    i: usize,
    group: Group<'_, T>,
    scales: &Scales,
    p: &ControlParams,
) -> ControlOutput {
    let states = group.states;
    let vi = Vector3::from(states[i].state().v);
    let mut coupling = Vector3::zeros();
    let mut damping = Vector3::zeros();
    let mut s = Vector3::zeros();
    let mut d = Vector3::zeros();
    let mut count = 0;
    let mut vdot = 0.0;
    for (j, r, dx) in neighbours(i, group, &p.coupling) {
        let kappa = p.coupling.kappa(r);
        let e = scales.edge(i, j, p.alpha_0);
        let dv = vi - Vector3::from(states[j].state().v);
        s += kappa * dx;
        coupling -= e.alpha * kappa * dx;
        d += p.beta * dv;
        damping -= e.gamma * p.beta * dv;
        vdot += kappa * dx.dot(&dv);
        count += 1;
    }
    let u = coupling + damping + p.f_c_vec() - p.b * vi;
    ControlOutput {
        u,
        coupling,
        s,
        d,
        neighbours: count,
        robot: i,
        vdot,
    }
}

/// α*_i = clip(κ_d Δ / |S_i|, α_m, α_M), α_M when |S_i| = 0: the minimiser of
/// f(α) = |κ_d (x_i - x̄) - α S_i|^2 with x_i - x̄ = Δ S_i/|S_i|.
pub fn alpha_star(s_norm: f64, p: &ControlParams) -> f64 {
    if s_norm == 0.0 {
        return p.alpha_max;
    }
    (p.kappa_d * p.delta / s_norm).clamp(p.alpha_min, p.alpha_max)
}

/// γ*_i = clip(β_d Δ_v / |D_i|, γ_m, γ_M), γ_M when |D_i| = 0.
pub fn gamma_star(d_norm: f64, p: &ControlParams) -> f64 {
    if d_norm == 0.0 {
        return p.gamma_max;
    }
    (p.beta_d * p.delta_v / d_norm).clamp(p.gamma_min, p.gamma_max)
}

/// f_i = (κ_d Δ - α |S_i|)^2, the cost of presenting scale α with coupling sum |S_i|.
pub fn cost(alpha: f64, s_norm: f64, p: &ControlParams) -> f64 {
    let e = p.kappa_d * p.delta - alpha * s_norm;
    e * e
}

/// A number uniform in [0, 1), a pure function of (seed, robot, tick).
pub fn uniform(seed: u64, robot: usize, tick: u64) -> f64 {
    let mut h = blake3::Hasher::new();
    h.update(&seed.to_le_bytes());
    h.update(&(robot as u64).to_le_bytes());
    h.update(&tick.to_le_bytes());
    let bits = u64::from_le_bytes(h.finalize().as_bytes()[..8].try_into().expect("8 bytes"));
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// When a robot in contact recomputes and what it publishes (issue 2, schedule).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScaleSchedule {
    contact_start: Option<u64>,
    current: Option<Scale>,
}

impl ScaleSchedule {
    /// What the robot publishes at tick k: recomputed when contact began at k - c·K̄, kept otherwise;
    /// nothing when not in contact (or in nominal mode).
    pub fn publish(
        &mut self,
        k: u64,
        mode: Mode,
        in_contact: bool,
        out: &ControlOutput,
        p: &ControlParams,
    ) -> Option<Scale> {
        if mode == Mode::Nominal || !in_contact {
            *self = Self::default();
            return None;
        }
        match p.alpha_schedule {
            AlphaSchedule::Adversarial => {
                let alpha = if out.vdot < 0.0 {
                    p.alpha_max
                } else {
                    p.alpha_min
                };
                self.current = Some(Scale { alpha, gamma: 1.0 });
                return self.current;
            }
            AlphaSchedule::Random => {
                let u = uniform(p.seed, out.robot, k);
                let alpha = p.alpha_min + u * (p.alpha_max - p.alpha_min);
                self.current = Some(Scale { alpha, gamma: 1.0 });
                return self.current;
            }
            AlphaSchedule::Optimal => {}
        }
        let (s_norm, d_norm) = (out.s.norm(), out.d.norm());
        let start = *self.contact_start.get_or_insert(k);
        if (k - start) % p.k_bar == 0 || self.current.is_none() {
            self.current = Some(Scale {
                alpha: alpha_star(s_norm, p),
                gamma: if p.gamma_tuning {
                    gamma_star(d_norm, p)
                } else {
                    1.0
                },
            });
        }
        self.current
    }
}

/// One robot's controller state across ticks.
#[derive(Debug)]
pub struct Agent {
    pub id: usize,
    pub mode: Mode,
    pub params: ControlParams,
    schedule: ScaleSchedule,
    tank: Tank,
}

/// `clone_from` reuses the tank's memory: an agent process keeps the state from before each
/// tick, to redo the tick if the world issues it again.
impl Clone for Agent {
    fn clone(&self) -> Self {
        Self {
            tank: self.tank.clone(),
            ..*self
        }
    }

    fn clone_from(&mut self, source: &Self) {
        (self.id, self.mode, self.params) = (source.id, source.mode, source.params);
        self.schedule = source.schedule;
        self.tank.clone_from(&source.tank);
    }
}

/// What an agent sends after one tick: its input to the world, and its broadcast if it publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentStep {
    pub input: ControlInput,
    pub broadcast: Option<ScaleBroadcast>,
    pub output: ControlOutput,
}

impl Agent {
    pub fn new(id: usize, scenario: &Scenario, mode: Mode) -> Self {
        Self {
            id,
            mode,
            params: ControlParams::new(scenario),
            schedule: ScaleSchedule::default(),
            tank: Tank::new(TankParams {
                initial: scenario.tank_initial,
                max: scenario.tank_max,
                fill: scenario.tank_fill,
                dt: scenario.dt,
            }),
        }
    }

    /// A robot that joins a run after tick 0 (a restarted process). Its tank starts empty: the
    /// run's energy budget counted every tank once, at tick 0, and a restart creates no energy.
    pub fn joining(id: usize, scenario: &Scenario, mode: Mode) -> Self {
        let mut a = Self::new(id, scenario, mode);
        a.tank.level = 0.0;
        a
    }

    /// The robot's energy tank (guarded mode).
    pub fn tank(&self) -> &Tank {
        &self.tank
    }

    /// Computes u_i for tick `tick` from the snapshot and the scales in effect, and decides the broadcast.
    pub fn step<T: Member>(
        &mut self,
        tick: u64,
        group: Group<'_, T>,
        sensed: &Sensed,
        scales: &Scales,
    ) -> AgentStep {
        let out = control_input(self.id, group, scales, &self.params);
        let (s_norm, d_norm) = (out.s.norm(), out.d.norm());
        let guarded = self.mode == Mode::Guarded;
        let schedule_mode = if guarded { Mode::Tunable } else { self.mode };
        let wanted =
            self.schedule
                .publish(tick, schedule_mode, sensed.contact(), &out, &self.params);
        let mut limited = false;
        let published = if guarded {
            self.tank.settle(self.id, group, scales, &self.params);
            // Out of contact, a robot brings its edges back to α_0 and publishes until it has;
            // it goes on publishing α_0 while a robot within reach (a neighbour, or one that may
            // be by the next tick) publishes more, since letting go would raise their shared
            // edge by what only that robot's own move should pay for.
            let a0 = self.params.alpha_0;
            let holds_down = || {
                group
                    .near(self.id)
                    .filter(|&j| group.states[j].up())
                    .any(|j| scales.own(j).is_some_and(|s| s.alpha > a0))
            };
            let wanted = wanted.or_else(|| {
                scales
                    .own(self.id)
                    .filter(|s| s.alpha != a0 || holds_down())
                    .map(|_| Scale {
                        alpha: a0,
                        gamma: 1.0,
                    })
            });
            let afforded = wanted.map(|w| {
                let (s, l) = self.tank.afford(self.id, group, scales, w, &self.params);
                limited = l;
                s
            });
            self.tank.remember(self.id, group, scales, &self.params);
            afforded
        } else {
            wanted
        };
        let (tank, paid, refused, filled) = if guarded {
            (
                self.tank.level,
                self.tank.paid,
                self.tank.refused,
                self.tank.filled,
            )
        } else {
            (0.0, 0.0, 0.0, 0.0)
        };
        AgentStep {
            input: ControlInput {
                tick,
                robot: self.id as u32,
                limited: limited as u32,
                u: out.u.into(),
                s_norm,
                d_norm,
                tank,
                paid,
                refused,
                filled,
            },
            broadcast: published.map(|s| ScaleBroadcast {
                effective_tick: tick + 1,
                sender: self.id as u32,
                reserved: 0,
                alpha: s.alpha,
                gamma: s.gamma,
            }),
            output: out,
        }
    }
}

#[cfg(test)]
mod tests {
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
}
