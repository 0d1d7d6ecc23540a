//! An agent's state across ticks and how it answers the newest snapshot: the checks on what
//! the world publishes, the α relay, the neighbour lists, one step of the control law.

use super::{AgentError, port};
use crate::Agent;
use iceoryx2::prelude::*;
use protocol::shm::{self, SnapshotHeader, Uplink};
use protocol::wake::{Bell, WakeCounts};
use protocol::{Member, Mode, ScaleBroadcast, Scales};
use std::collections::BTreeMap;
use std::time::Duration;

pub(super) type Sub<P, H> = iceoryx2::port::subscriber::Subscriber<ipc::Service, P, H>;

/// This robot's neighbour list, found in the snapshot: its candidates (its Verlet list,
/// [`protocol::near::Verlet`]), kept while the world's are, and the exact list and the robots
/// down at the tick answered.
#[derive(Debug, Default)]
pub(super) struct OwnLists {
    /// The world's `lists_since` the candidates serve; None before the first snapshot.
    since: Option<u64>,
    candidates: Vec<u32>,
    list: Vec<u32>,
    down: Vec<u32>,
}

/// On ticks without broadcasts, the α relay queue is read only every this many ticks (it
/// holds 4 samples; the world publishes there only on ticks that announce broadcasts).
const RELAY_SWEEP: u64 = 64;

impl OwnLists {
    /// Robot `id`'s list and the robots down at the snapshot's tick. The candidates are found
    /// anew when the world's are: from the positions the world built its own from, the skin
    /// covers every move until it builds them again; from a later snapshot (this robot missed
    /// that one), twice the skin does.
    fn update(
        &mut self,
        h: &SnapshotHeader,
        entries: &[shm::SnapshotEntry],
        id: usize,
        reach: f64,
    ) {
        let r = |j: u32| protocol::near::distance(entries, id, j as usize);
        if self.since != Some(h.lists_since) {
            let skins = if h.tick == h.lists_since { 1.0 } else { 2.0 };
            let wide = reach + skins * protocol::near::skin(reach);
            self.candidates.clear();
            (self.candidates)
                .extend((0..entries.len() as u32).filter(|&j| j as usize != id && r(j) <= wide));
            self.since = Some(h.lists_since);
        }
        self.list.clear();
        (self.list).extend(self.candidates.iter().copied().filter(|&j| r(j) <= reach));
        self.down.clear();
        if h.down != 0 {
            self.down.extend(
                (0..entries.len() as u32)
                    .filter(|&j| entries[j as usize].status == shm::SnapshotEntry::DOWN),
            );
        }
    }
}

/// The robot's state before the tick last answered and after it, in two slots that trade
/// roles: a tick copies one into the other and steps the copy, so that no state is moved on
/// the way of a tick and the copy reuses the memory of the one it overwrites.
#[derive(Debug)]
pub(super) struct States {
    slots: [Agent; 2],
    /// The slot holding the state after the last answer.
    after: usize,
}

impl States {
    fn new(agent: Agent) -> Self {
        Self {
            slots: [agent.clone(), agent],
            after: 0,
        }
    }

    /// The state to step for a tick, which from then on is the state after the last answer:
    /// a copy of that state for a new tick, or of the state before it when the tick is redone.
    fn next(&mut self, redo: bool) -> &mut Agent {
        let from = if redo { 1 - self.after } else { self.after };
        let [a, b] = &mut self.slots;
        let (src, dst) = if from == 0 { (&*a, b) } else { (&*b, a) };
        dst.clone_from(src);
        self.after = 1 - from;
        dst
    }
}

/// One agent's state across ticks, with the ports it reads and writes.
pub(super) struct Handler<'a> {
    /// None until the first snapshot in which this robot is up: a robot that joins late (a
    /// restarted process) starts from that tick, with an empty tank.
    pub(super) states: Option<States>,
    pub(super) scenario: &'a protocol::Scenario,
    pub(super) mode: Mode,
    pub(super) id: usize,
    pub(super) robots: usize,
    pub(super) hash: u64,
    /// The tick and attempt last answered: the world may issue that tick again, to be redone
    /// from the state before it.
    pub(super) answered: Option<(u64, u32)>,
    /// This process's id, which the world names as the robot's owner.
    pub(super) pid: u32,
    /// α relays by the tick they take effect.
    pub(super) relay: BTreeMap<u64, Vec<ScaleBroadcast>>,
    /// Test-only: sleep this long before answering each tick.
    pub(super) delay: Duration,
    /// The world's snapshot publisher, once known.
    pub(super) world: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// This robot's own neighbour list and the robots down.
    pub(super) lists: OwnLists,
    pub(super) refused: std::collections::HashSet<&'static str>,
    pub(super) state: &'a Sub<[shm::SnapshotEntry], SnapshotHeader>,
    pub(super) alpha: &'a Sub<[ScaleBroadcast], shm::AlphaHeader>,
    pub(super) input: &'a iceoryx2::port::publisher::Publisher<ipc::Service, Uplink, ()>,
    pub(super) bell: &'a Bell,
    /// This process's waits for a wake-up, reported in every uplink.
    pub(super) wakeups: WakeCounts,
}

impl<'a> Handler<'a> {
    /// Robot `id`'s handler in mode `mode`, on its ports, before the world's first snapshot;
    /// `hash` is the scenario's ([`protocol::Scenario::hash`]).
    pub(super) fn new(
        (scenario, hash): (&'a protocol::Scenario, u64),
        (mode, id): (Mode, usize),
        delay: Duration,
        ports: &'a super::Ports,
        bell: &'a Bell,
    ) -> Self {
        Handler {
            states: None,
            scenario,
            mode,
            id,
            robots: scenario.robots,
            hash,
            answered: None,
            pid: shm::own_pid(),
            relay: BTreeMap::new(),
            delay,
            world: None,
            lists: Default::default(),
            refused: Default::default(),
            state: &ports.state,
            alpha: &ports.alpha,
            input: &ports.input,
            bell,
            wakeups: WakeCounts::default(),
        }
    }

    /// Whether the world has sent a snapshot in which this robot takes part.
    pub(super) fn started(&self) -> bool {
        self.states.is_some()
    }

    /// The tick whose snapshot comes next.
    pub(super) fn expected(&self) -> u64 {
        self.answered.as_ref().map_or(0, |a| a.0 + 1)
    }

    /// Keeps every α relay that takes effect at a tick still to come (or being answered).
    fn receive_relays(&mut self) -> Result<(), AgentError> {
        while let Some(batch) = self.alpha.receive().map_err(port("receiving α relay"))? {
            let h = *batch.user_header();
            let n = self.robots as u32;
            let valid = batch.payload().iter().all(|b| {
                b.sender < n
                    && b.effective_tick == h.effective_tick
                    && b.alpha.is_finite()
                    && b.alpha > 0.0
                    && b.gamma.is_finite()
                    && b.gamma > 0.0
            }) && h.count as usize == batch.payload().len();
            if !valid {
                self.refuse("α relay with an invalid broadcast");
                continue;
            }
            if h.effective_tick + 1 >= self.expected() {
                self.relay
                    .insert(h.effective_tick, batch.payload().to_vec());
            }
        }
        Ok(())
    }

    /// Drops an invalid message from the world's services: logged once per reason.
    pub(super) fn refuse(&mut self, reason: &'static str) {
        if self.refused.insert(reason) {
            tracing::warn!(robot = self.id, reason, "message refused");
        }
    }

    /// Answers the newest snapshot visible now; Some(ticks) once the world ends the run.
    pub(super) fn handle(&mut self) -> Result<Option<u64>, AgentError> {
        // The relay is read only once a snapshot is to be answered: the world publishes a
        // tick's relay (announced by the snapshot) before the snapshot, so it is visible once
        // the snapshot is.
        let sample = match self.newest_snapshot()? {
            Newest::Sample(s) => s,
            Newest::Done(ticks) => return Ok(Some(ticks)),
            Newest::Nothing => return Ok(None),
        };
        let h: &SnapshotHeader = sample.user_header();
        let entries = sample.payload();
        let me = &entries[self.id];
        if !me.up() || me.owner != self.pid {
            if self.started() {
                return Err(AgentError::TakenDown {
                    tick: h.tick,
                    owner: me.owner,
                });
            }
            // Not taken (back) yet: a restarted process waits until the world names it.
            return Ok(None);
        }
        if let Some((t, a)) = self.answered
            && (t > h.tick || (t == h.tick && h.attempt <= a))
        {
            return Ok(None);
        }
        // Only the entries this robot reads are checked: checking all would cost every agent
        // O(N) per tick.
        let reach = protocol::near::reach(self.scenario.range);
        self.lists.update(h, entries, self.id, reach);
        let near = &self.lists.list;
        if !(entry_ok(me) && near.iter().all(|&j| entry_ok(&entries[j as usize]))) {
            self.refuse("snapshot with non-finite numbers or an unknown status");
            return Ok(None);
        }
        let scales = self.scales_at(h)?;
        let redo = self.answered.is_some_and(|(t, _)| t == h.tick);
        let (id, scenario, mode) = (self.id, self.scenario, self.mode);
        let states = self.states.get_or_insert_with(|| {
            States::new(match h.tick {
                0 => Agent::new(id, scenario, mode),
                _ => Agent::joining(id, scenario, mode),
            })
        });
        let next = states.next(redo);
        let lists = &self.lists;
        let group = protocol::Group::new(
            entries,
            protocol::NearView::one(self.id, &lists.list, &lists.down),
        );
        next.retune(&h.tuning);
        let step = next.step(h.tick, group, &me.sensed, &scales);
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mut up = Uplink::input_from(self.pid, step.input, step.broadcast, self.hash);
        up.attempt = h.attempt;
        up.wakeups = self.wakeups;
        self.input.send_copy(up).map_err(port("sending input"))?;
        self.bell.arrived(1);
        self.answered = Some((h.tick, h.attempt));
        self.relay.retain(|&t, _| t >= h.tick);
        Ok(None)
    }

    /// The newest snapshot visible now, checked as the world's (protocol version, scenario,
    /// robots, publisher). The subscriber queues one sample from each publisher, so the
    /// world's first is its newest; a sample from another publisher is refused, and the look
    /// goes on.
    fn newest_snapshot(&mut self) -> Result<Newest, AgentError> {
        while let Some(sample) = self.state.receive().map_err(port("receiving snapshot"))? {
            let h: &SnapshotHeader = sample.user_header();
            if h.protocol_version != shm::PROTOCOL_VERSION {
                return Err(AgentError::Version {
                    world: h.protocol_version,
                    ours: shm::PROTOCOL_VERSION,
                });
            }
            if h.scenario_hash != self.hash {
                return Err(AgentError::ScenarioMismatch {
                    world: h.scenario_hash,
                    ours: self.hash,
                });
            }
            if h.robots as usize != self.robots || sample.payload().len() != self.robots {
                return Err(AgentError::RobotCount {
                    world: h.robots,
                    ours: self.robots,
                });
            }
            // Only the world publishes snapshots: the first one fixes its publisher.
            let origin = sample.origin();
            if *self.world.get_or_insert(origin) != origin {
                self.refuse("snapshot from another publisher than the world");
                continue;
            }
            if h.done() {
                return Ok(Newest::Done(h.tick));
            }
            return Ok(Newest::Sample(sample));
        }
        Ok(Newest::Nothing)
    }

    /// The scales broadcast for this tick, from the α relay the snapshot announces. A tick
    /// without broadcasts reads no relay, except every RELAY_SWEEP-th, so that whatever else
    /// was published there is seen (and refused).
    fn scales_at(&mut self, h: &SnapshotHeader) -> Result<Scales, AgentError> {
        if h.broadcasts == 0 {
            if h.tick % RELAY_SWEEP == 0 {
                self.receive_relays()?;
            }
            return Ok(Scales::none(self.robots));
        }
        if !self.relay.contains_key(&h.tick) {
            // The world sends the relay before the snapshot: it is visible now.
            self.receive_relays()?;
        }
        let batch = self.relay.get(&h.tick).map_or(&[][..], Vec::as_slice);
        if batch.len() != h.broadcasts as usize {
            return Err(AgentError::MissingRelay {
                tick: h.tick,
                expected: h.broadcasts,
                got: batch.len(),
            });
        }
        Ok(Scales::from_broadcasts(self.robots, h.tick, batch))
    }
}

/// A snapshot entry this robot may read: finite numbers and a known status.
fn entry_ok(e: &shm::SnapshotEntry) -> bool {
    (e.state.x.iter())
        .chain(&e.state.v)
        .chain(&e.sensed.fe)
        .all(|c| c.is_finite())
        && e.status <= shm::SnapshotEntry::DOWN
}

/// The newest snapshot, if any.
enum Newest {
    Sample(iceoryx2::sample::Sample<ipc::Service, [shm::SnapshotEntry], SnapshotHeader>),
    Done(u64),
    Nothing,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 300 robots on a jittered lattice (the world's grid), a few down.
    fn lattice() -> Vec<shm::SnapshotEntry> {
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..300)
            .map(|k| {
                let mut e = shm::SnapshotEntry::default();
                e.state.x = [
                    (k % 10) as f64 * 4.0 + next(),
                    (k / 10 % 10) as f64 * 4.0 + next(),
                    (k / 100) as f64 * 4.0 + next(),
                ];
                if k % 37 == 5 {
                    e.status = shm::SnapshotEntry::DOWN;
                }
                e
            })
            .collect()
    }

    #[test]
    fn the_lists_found_in_snapshots_are_the_worlds_as_the_group_moves() {
        // The world's candidates are rebuilt as the group spreads; each robot finds its list
        // in every snapshot (robot 3 only from tick 5 on, as a robot that joins late), and it
        // is the world's, bit for bit.
        let mut entries = lattice();
        let down = entries.iter().filter(|e| e.status != 0).count() as u32;
        let states = |e: &[shm::SnapshotEntry]| -> Vec<protocol::RobotState> {
            e.iter().map(|e| e.state).collect()
        };
        let up: Vec<bool> = entries.iter().map(|e| e.status == 0).collect();
        let reach = protocol::near::reach(5.0);
        let (mut verlet, mut world) = (protocol::Verlet::default(), protocol::Near::default());
        let mut kept: Vec<OwnLists> = (0..entries.len()).map(|_| OwnLists::default()).collect();
        let mut listed = 0;
        for tick in 0..60u64 {
            let s = states(&entries);
            verlet.refresh(&s, reach, tick);
            world.rebuild_from(&verlet, &s, &up, reach);
            let h = SnapshotHeader {
                tick,
                lists_since: verlet.since(),
                down,
                ..Default::default()
            };
            for (id, own) in kept.iter_mut().enumerate() {
                if id == 3 && tick < 5 {
                    continue;
                }
                own.update(&h, &entries, id, reach);
                assert_eq!(own.list, world.view().of(id), "tick {tick}, robot {id}");
                assert_eq!(own.down, world.view().down());
                listed += own.list.len();
            }
            for (k, e) in entries.iter_mut().enumerate() {
                e.state.x[0] += 0.02 * (k % 3) as f64;
                e.state.x[2] -= 0.015 * (k % 4) as f64;
            }
        }
        assert!(
            verlet.builds() > 3,
            "the world rebuilt: {}",
            verlet.builds()
        );
        assert!(listed > 60_000, "the lattice has neighbours: {listed}");
    }

    #[test]
    fn a_new_tick_steps_the_state_after_the_last_and_a_redo_the_state_before_it() {
        // The tank level marks each state: what a tick's step leaves is what the next copy
        // starts from, and a redo (any number of them) starts from the state before the tick.
        let s = protocol::Scenario::default();
        let mut states = States::new(Agent::new(0, &s, Mode::Tunable));
        let level = |a: &Agent| a.tank.level;
        let start = level(&states.slots[0]);
        let step = |states: &mut States, redo: bool, to: f64| -> f64 {
            let next = states.next(redo);
            let from = level(next);
            next.tank.level = to;
            from
        };
        assert_eq!(step(&mut states, false, 1.0), start, "tick 0");
        assert_eq!(
            step(&mut states, false, 2.0),
            1.0,
            "tick 1, from tick 0's result"
        );
        assert_eq!(step(&mut states, true, 3.0), 1.0, "tick 1 redone");
        assert_eq!(step(&mut states, true, 4.0), 1.0, "tick 1 redone again");
        assert_eq!(
            step(&mut states, false, 5.0),
            4.0,
            "tick 2, from the last attempt"
        );
        assert_eq!(level(&states.slots[states.after]), 5.0);
    }

    #[test]
    fn a_robot_that_missed_the_worlds_rebuild_still_finds_every_neighbour() {
        // At tick 0 (the world's candidates), robot 1 is just within the reach plus the skin of
        // robot 0; at tick 1 both move half the skin (less a little) apart, and robot 0's
        // agent, starting then, builds its candidates; at tick 2 both are back past where they
        // started, within the reach. The world kept its candidates throughout.
        let reach = protocol::near::reach(5.0);
        let skin = protocol::near::skin(reach);
        let move_by = 0.4999 * skin;
        let at = |a: f64, b: f64| -> Vec<shm::SnapshotEntry> {
            [a, b]
                .map(|x| {
                    let mut e = shm::SnapshotEntry::default();
                    e.state.x = [x, 0.0, 0.0];
                    e
                })
                .to_vec()
        };
        let start = reach + 0.999 * skin;
        let ticks = [
            at(0.0, start),
            at(-move_by, start + move_by),
            at(move_by, start - move_by),
        ];
        let mut verlet = protocol::Verlet::default();
        let mut own = OwnLists::default();
        for (tick, entries) in ticks.iter().enumerate() {
            let states: Vec<protocol::RobotState> = entries.iter().map(|e| e.state).collect();
            verlet.refresh(&states, reach, tick as u64);
            assert_eq!(verlet.since(), 0, "the world keeps its candidates");
            if tick == 0 {
                continue;
            }
            let h = SnapshotHeader {
                tick: tick as u64,
                lists_since: verlet.since(),
                ..Default::default()
            };
            own.update(&h, entries, 0, reach);
        }
        assert_eq!(own.list, [1], "robot 1 is within the reach at tick 2");
    }
}
