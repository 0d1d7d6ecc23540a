//! [`World`], the clock: it owns the state, takes every robot's input for a tick and the
//! broadcasts made at it, and advances one step.

use super::*;

mod booking;
mod finish;
mod inputs;
mod sense;
mod tanks;

use booking::Booking;

/// The simulated world of one mode's run.
pub struct World {
    /// The run's scenario, with the live tuning in effect.
    scenario: Scenario,
    /// The hash of the scenario the run started from, which names it to its processes.
    scenario_hash: u64,
    mode: Mode,
    coupling: Coupling,
    field: ObstacleField,
    obstacle: [f64; 3],
    /// Robot 0's initial position, the anchor of a spring environment.
    anchor: [f64; 3],
    tick: u64,
    ticks: u64,
    states: Vec<RobotState>,
    sensed: Vec<Sensed>,
    scales: Scales,
    /// Who is near whom at this tick, at the controllers' reach (R + the tank's entry margin).
    near: Near,
    /// The candidates `near` is found among, rebuilt only once a robot has moved far enough.
    verlet: Verlet,
    edges: Vec<Edge>,
    ledger: Ledger,
    hasher: blake3::Hasher,
    recorder: Option<Recorder>,
    started: Instant,
    costs: Vec<f64>,
    costs_by_robot: std::collections::BTreeMap<usize, Vec<f64>>,
    contacts: Vec<u32>,
    barycenter: Vec<[f64; 3]>,
    min_pair: f64,
    min_obstacle: f64,
    alpha_range: AlphaRange,
    tanks: Option<TankSummary>,
    /// Since when each robot out of contact still publishes a scale (guarded mode).
    returning: Vec<Option<u64>>,
    /// `up[i]` is false while robot i's controller is gone.
    up: Vec<bool>,
    /// The pid of each robot's accepted agent process (0 in process).
    owner: Vec<u32>,
    faults: FaultSummary,
    /// Each robot's tank figures (level, paid, refused, filled) from its last input.
    tank_last: Vec<[f64; 4]>,
    /// Paid, refused and filled by robots before they went down.
    tank_retired: [f64; 3],
    startup_s: Option<f64>,
    /// The live changes of the tuning, in the order they took effect.
    retunes: Vec<TuningChange>,
    /// The bookkeeping of the last step, while [`World::book`] has yet to do it.
    booking: Option<Booking>,
    /// A booking that failed when something else made it (a robot's change of status), for
    /// [`World::book`] to return.
    failed: Option<WorldError>,
}

impl World {
    /// The world at tick 0 of a validated scenario.
    pub fn new(scenario: &Scenario, mode: Mode) -> Result<Self, WorldError> {
        scenario.validate()?;
        let (states, obstacle) = initial_conditions(scenario)?;
        let coupling = Coupling::new(scenario);
        let field = ObstacleField::new(scenario);
        let up = vec![true; states.len()];
        let (mut near, mut verlet) = (Near::default(), Verlet::default());
        relist(&mut near, &mut verlet, (&states, &up), coupling.range, 0);
        let (edges, min) = edges_near(&states, &near, &coupling, &up);
        let scales = Scales::none(states.len());
        let mut ledger = Ledger::new(scenario, &states, &edges, &scales);
        let tanks = (mode == Mode::Guarded).then(|| {
            let initial = scenario.tank_initial * states.len() as f64;
            ledger = ledger.clone().with_tanks(initial);
            TankSummary {
                initial,
                final_level: initial,
                min_level: scenario.tank_initial,
                paid: 0.0,
                refused: 0.0,
                filled: 0.0,
                spilled: 0.0,
                limited_robot_ticks: 0,
                unpaid_max: 0.0,
                returns: 0,
                return_s_max: 0.0,
            }
        });
        let mut w = Self {
            scenario: scenario.clone(),
            scenario_hash: scenario.hash(),
            mode,
            coupling,
            field,
            obstacle,
            anchor: states[0].x,
            tick: 0,
            ticks: scenario.ticks(),
            sensed: Vec::new(),
            states,
            scales,
            near,
            verlet,
            edges,
            ledger,
            hasher: blake3::Hasher::new(),
            recorder: None,
            started: Instant::now(),
            costs: Vec::new(),
            costs_by_robot: std::collections::BTreeMap::new(),
            contacts: Vec::with_capacity(scenario.ticks() as usize),
            barycenter: Vec::with_capacity(scenario.ticks() as usize + 1),
            min_pair: min.0,
            min_obstacle: f64::INFINITY,
            alpha_range: AlphaRange {
                min: f64::INFINITY,
                max: f64::NEG_INFINITY,
            },
            tanks,
            returning: Vec::new(),
            tank_last: vec![[scenario.tank_initial, 0.0, 0.0, 0.0]; up.len()],
            owner: vec![0; up.len()],
            up,
            faults: FaultSummary::default(),
            tank_retired: [0.0; 3],
            startup_s: None,
            retunes: Vec::new(),
            booking: None,
            failed: None,
        };
        w.returning = vec![None; w.states.len()];
        w.observe_state();
        Ok(w)
    }

    /// Writes trajectory, contacts and energy CSVs while the run goes.
    pub fn with_recorder(mut self, recorder: Recorder) -> Self {
        self.recorder = Some(recorder);
        self
    }

    /// The scenario, with the live tuning in effect.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The hash of the scenario the run started from.
    pub fn scenario_hash(&self) -> u64 {
        self.scenario_hash
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn tick(&self) -> u64 {
        self.tick
    }
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    pub fn is_done(&self) -> bool {
        self.tick >= self.ticks
    }
    pub fn states(&self) -> &[RobotState] {
        &self.states
    }
    pub fn sensed(&self) -> &[Sensed] {
        &self.sensed
    }
    /// The scales in effect at the last booked tick ([`World::book`]).
    pub fn scales(&self) -> &Scales {
        &self.scales
    }
    pub fn obstacle(&self) -> [f64; 3] {
        self.obstacle
    }
    /// The energy booked up to the last booked tick ([`World::book`]).
    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }
    /// t = k dt.
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.scenario.dt
    }
    /// The coupled pairs at the last booked tick ([`World::book`]).
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }
    /// Who is near whom at this tick, as the controllers read it.
    pub fn near(&self) -> &Near {
        &self.near
    }
    /// The tick whose positions the candidate lists were built from: until it changes, every
    /// robot is within half the skin of where it was then ([`protocol::near::Verlet`]).
    pub fn lists_since(&self) -> u64 {
        self.verlet.since()
    }
    /// The first 8 bytes of the trajectory hash over the states of ticks 0 to the last booked
    /// one ([`World::book`]).
    pub fn running_hash(&self) -> u64 {
        running_hash(&self.hasher)
    }

    /// Whether robot i's controller takes part (false while it is down).
    pub fn up(&self) -> &[bool] {
        &self.up
    }
    pub fn faults(&self) -> &FaultSummary {
        &self.faults
    }
    pub fn faults_mut(&mut self) -> &mut FaultSummary {
        &mut self.faults
    }

    /// The snapshot of the current tick as the agents read it.
    pub fn entries(&self) -> impl Iterator<Item = SnapshotEntry> + '_ {
        self.states
            .iter()
            .zip(&self.sensed)
            .zip(&self.up)
            .zip(&self.owner)
            .map(|(((&state, &sensed), &up), &owner)| SnapshotEntry {
                state,
                sensed,
                status: if up {
                    SnapshotEntry::UP
                } else {
                    SnapshotEntry::DOWN
                },
                owner,
            })
    }

    /// The live-tunable parameters in effect.
    pub fn tuning(&self) -> Tuning {
        Tuning::of(&self.scenario)
    }

    /// The tick from which the tuning in effect holds (0 before any live change).
    pub fn tuned_at(&self) -> u64 {
        self.retunes.last().map_or(0, |r| r.tick)
    }

    /// How many live changes of the tuning have taken effect.
    pub fn retunes(&self) -> usize {
        self.retunes.len()
    }

    /// Puts `tuning` in effect from the current tick on, after checking it as the scenario's
    /// own values are checked: false when it is the tuning in effect already. The run.log
    /// records it before this tick's frame, and the summary lists it.
    pub fn retune(&mut self, tuning: Tuning) -> Result<bool, WorldError> {
        self.book()?;
        let before = self.tuning();
        if tuning == before {
            return Ok(false);
        }
        let mut next = self.scenario.clone();
        tuning.apply_to(&mut next);
        next.validate()?;
        self.scenario = next;
        let storage_change = self.ledger.retune(
            (tuning.alpha_0, tuning.f_c),
            &self.states,
            &self.edges,
            &self.scales,
        );
        if let Some(rec) = &mut self.recorder {
            rec.retuned(self.tick, &tuning)?;
        }
        self.resense();
        self.retunes.push(TuningChange {
            tick: self.tick,
            t: self.time(),
            changes: tuning.changes_from(&before),
            storage_change,
        });
        Ok(true)
    }

    /// Records how long the processes took to reach tick 0; the timing clock restarts here.
    pub fn set_startup(&mut self, secs: f64) {
        self.startup_s = Some(secs);
        self.started = Instant::now();
    }

    /// Names the process whose inputs the world takes for robot i (agents read it in the snapshot).
    pub fn set_owner(&mut self, robot: usize, pid: u32) {
        self.owner[robot] = pid;
    }

    /// Marks robot i down (its controller is gone) or up again from the current tick on. The
    /// edges it loses or regains change the stored energy; the ledger books that apart.
    pub fn set_up(&mut self, robot: usize, up: bool, detail: impl Into<String>) {
        if self.up[robot] == up {
            return;
        }
        self.settle();
        self.up[robot] = up;
        if !up {
            let [level, paid, refused, filled] = self.tank_last[robot];
            if self.tanks.is_some() {
                self.faults.tank_lost += level;
            }
            self.tank_retired[0] += paid;
            self.tank_retired[1] += refused;
            self.tank_retired[2] += filled;
            self.tank_last[robot] = [0.0; 4];
        }
        self.relist(self.tick);
        let (new, _) = edges_near(&self.states, &self.near, &self.coupling, &self.up);
        self.ledger
            .rebook(&self.states, (&self.edges, &new), &self.scales);
        self.edges = new;
        self.resense();
        self.faults.events.push(FaultEvent {
            kind: if up { FaultKind::Up } else { FaultKind::Down },
            robot,
            tick: Some(self.tick),
            t: Some(self.time()),
            unix_ms: unix_ms(),
            detail: detail.into(),
        });
    }

    /// The lists of the current states, of tick `tick` ([`relist`]).
    fn relist(&mut self, tick: u64) {
        let at = (&self.states[..], &self.up[..]);
        relist(
            &mut self.near,
            &mut self.verlet,
            at,
            self.coupling.range,
            tick,
        );
    }

    fn record_tick(&mut self) -> Result<(), WorldError> {
        if let Some(rec) = &mut self.recorder
            && rec.due(self.tick, self.ticks)
        {
            let t = self.tick as f64 * self.scenario.dt;
            rec.trajectory(
                self.tick,
                t,
                &self.states,
                &self.sensed,
                &self.scales,
                self.scenario.alpha_0,
            )?;
            rec.energy(self.tick, t, &self.ledger)?;
        }
        Ok(())
    }

    /// Advances one tick with every robot's input for the current tick (in robot order) and the
    /// broadcasts made at it: [`World::advance_state`], then [`World::book`].
    pub fn advance(
        &mut self,
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
    ) -> Result<(), WorldError> {
        self.advance_state(inputs, broadcasts)?;
        self.book()
    }

    /// Moves the state one tick and senses it (what the next snapshot shows), and leaves to
    /// [`World::book`] what only the run's figures need: the edges at k + 1 and the barrier
    /// check, the energy ledger, the hash. A process publishes between the two, so that the
    /// agents work while the world books.
    pub fn advance_state(
        &mut self,
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
    ) -> Result<(), WorldError> {
        self.book()?;
        self.check(inputs, broadcasts)?;
        let (inputs, broadcasts) = self.applied(inputs, broadcasts);
        let (inputs, broadcasts) = (&inputs[..], &broadcasts[..]);
        self.faults.down_robot_ticks += self.up.iter().filter(|&&u| !u).count() as u64;
        self.record_tick()?;
        if let Some(rec) = &mut self.recorder {
            let hash = || running_hash(&self.hasher);
            rec.frame(self.tick, &self.states, inputs, broadcasts, &self.up, hash)?;
        }
        self.measure_contacts(inputs)?;
        let tanks_change = self.book_tanks(inputs);
        self.ledger.observe_slack(tanks_change);
        for e in &self.edges {
            let a = self
                .scales
                .edge(e.i as usize, e.j as usize, self.scenario.alpha_0)
                .alpha;
            self.alpha_range.min = self.alpha_range.min.min(a);
            self.alpha_range.max = self.alpha_range.max.max(a);
        }
        self.step(inputs, broadcasts)
    }

    /// Integrates one step, finds the lists at tick k + 1 and senses the new state; the step's
    /// booking waits.
    fn step(
        &mut self,
        inputs: &[ControlInput],
        broadcasts: &[ScaleBroadcast],
    ) -> Result<(), WorldError> {
        let k = self.tick;
        let before = self.states.clone();
        integrate(
            &mut self.states,
            inputs,
            &self.sensed,
            self.scenario.dt,
            self.scenario.mass,
        );
        if let Some(robot) = self
            .states
            .iter()
            .position(|s| s.x.iter().chain(&s.v).any(|c| !c.is_finite()))
        {
            return Err(self.diverged(k, robot));
        }
        self.relist(k + 1);
        self.tick += 1;
        let sensed = std::mem::take(&mut self.sensed);
        self.resense();
        self.booking = Some(Booking {
            before,
            sensed,
            inputs: inputs.to_vec(),
            next_scales: Scales::from_broadcasts(self.states.len(), k + 1, broadcasts),
        });
        Ok(())
    }

    /// Why robot `robot`'s state left f64 in the step from tick k: the obstacle's barrier
    /// crossed at tick k (an infinite force), or else the step itself.
    fn diverged(&self, k: u64, robot: usize) -> WorldError {
        let p = &self.scenario;
        let d = self.sensed[robot].obstacle_distance;
        if p.k_o > 0.0 && d <= p.delta_s {
            return WorldError::ObstacleCrossed {
                tick: k,
                robot,
                distance: d,
                delta_s: p.delta_s,
                dt: p.dt,
                k_o: p.k_o,
            };
        }
        WorldError::Diverged { tick: k + 1, robot }
    }

    /// f_i(k) for every robot in contact, from its reported |S_i| and its own scale in effect.
    fn measure_contacts(&mut self, inputs: &[ControlInput]) -> Result<(), WorldError> {
        let p = &self.scenario;
        let t = self.tick as f64 * p.dt;
        let mut in_contact = 0;
        for (i, (se, inp)) in self.sensed.iter().zip(inputs).enumerate() {
            if !se.contact() {
                continue;
            }
            in_contact += 1;
            if !self.up[i] {
                continue;
            }
            let alpha = self.scales.own(i).map_or(p.alpha_0, |s| s.alpha);
            let f = protocol::contact_cost(p.kappa_d, p.delta, alpha, inp.s_norm);
            if !f.is_finite() {
                return Err(WorldError::CostDiverged {
                    tick: self.tick,
                    robot: i,
                    value: f,
                    alpha,
                    s_norm: inp.s_norm,
                });
            }
            self.costs.push(f);
            self.costs_by_robot.entry(i).or_default().push(f);
            if let Some(rec) = &mut self.recorder {
                rec.contact(self.tick, t, i, inp.s_norm, alpha, f)?;
            }
        }
        self.contacts.push(in_contact);
        Ok(())
    }
}

fn running_hash(hasher: &blake3::Hasher) -> u64 {
    let h = hasher.finalize();
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// The lists at the controllers' reach for `states` (of tick `tick`), found among the
/// candidates, which are rebuilt first if a robot has moved too far from them.
fn relist(
    near: &mut Near,
    verlet: &mut Verlet,
    (states, up): (&[RobotState], &[bool]),
    range: f64,
    tick: u64,
) {
    let reach = protocol::near::reach(range);
    verlet.refresh(states, reach, tick);
    near.rebuild_from(verlet, states, up, reach);
}
