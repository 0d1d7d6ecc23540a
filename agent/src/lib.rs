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
    Scenario, Sensed, Tuning,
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

    /// The live-tunable parameters among these.
    pub fn retune(&mut self, t: &Tuning) {
        self.kappa_d = t.kappa_d;
        self.delta = t.delta;
        self.alpha_0 = t.alpha_0;
        self.alpha_min = t.alpha_min;
        self.alpha_max = t.alpha_max;
        self.f_c = t.f_c;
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

/// Robot i's control input at one tick, from the snapshot and the scales in effect:
/// u_i = −Σ α_ij κ_ij (x_i − x_j) − Σ γ_ij β (v_i − v_j) + F^c − b v_i.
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
    protocol::contact_cost(p.kappa_d, p.delta, alpha, s_norm)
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

/// When a robot in contact recomputes α* and what it publishes: every T̄ from the start of its
/// contact, in effect from the next tick.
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

    /// The parameters the world announces in effect from this tick on (live tuning); nothing
    /// changes when they are those in effect.
    pub fn retune(&mut self, t: &Tuning) {
        self.params.retune(t);
        self.tank.retune(t.tank_max, t.tank_fill);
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
mod tests;
