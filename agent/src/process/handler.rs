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

/// What an agent keeps of one tick's neighbour lists: its own list and the robots down.
#[derive(Debug, Default)]
pub(super) struct OwnLists {
    tick: u64,
    attempt: u32,
    list: Vec<u32>,
    down: Vec<u32>,
}

/// What handling the newest snapshot came to.
enum Handled {
    /// Answered, or nothing to answer yet.
    Waiting,
    /// The world ended the run after this many ticks.
    Done(u64),
    /// The snapshot's lists were already gone: look again for a newer one.
    Overtaken,
}

/// How many ticks' lists an agent keeps: the lists of a tick arrive before its snapshot, and
/// the world may issue further ticks (or attempts) before the agent reads them.
const KEPT_LISTS: usize = 4;

/// On ticks without broadcasts, the α relay queue is read only every this many ticks (it
/// holds 4 samples; the world publishes there only on ticks that announce broadcasts).
const RELAY_SWEEP: u64 = 64;

/// One agent's state across ticks, with the ports it reads and writes.
pub(super) struct Handler<'a> {
    /// None until the first snapshot in which this robot is up: a robot that joins late (a
    /// restarted process) starts from that tick, with an empty tank.
    pub(super) agent: Option<Agent>,
    pub(super) scenario: &'a protocol::Scenario,
    pub(super) mode: Mode,
    pub(super) id: usize,
    pub(super) robots: usize,
    pub(super) hash: u64,
    /// The tick and attempt last answered, and the agent as it was before that tick, to redo
    /// it when the world issues the tick again.
    pub(super) answered: Option<(u64, u32, Agent)>,
    /// A state no longer needed, kept for its memory.
    pub(super) spare: Option<Agent>,
    /// This process's id, which the world names as the robot's owner.
    pub(super) pid: u32,
    /// α relays by the tick they take effect.
    pub(super) relay: BTreeMap<u64, Vec<ScaleBroadcast>>,
    /// Test-only: sleep this long before answering each tick.
    pub(super) delay: Duration,
    /// The world's snapshot publisher, once known.
    pub(super) world: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// The world's neighbour-list publisher, once known.
    pub(super) world_near: Option<iceoryx2::identifiers::UniquePublisherId>,
    /// This robot's own neighbour list and the robots down, for the last few (tick, attempt).
    pub(super) lists: std::collections::VecDeque<OwnLists>,
    pub(super) refused: std::collections::HashSet<&'static str>,
    pub(super) state: &'a Sub<[shm::SnapshotEntry], SnapshotHeader>,
    /// The world's neighbour lists; None in a group small enough that the agent finds its own
    /// list in the snapshot ([`reads_lists`]).
    pub(super) near: Option<&'a Sub<[u32], shm::NearHeader>>,
    pub(super) alpha: &'a Sub<[ScaleBroadcast], shm::AlphaHeader>,
    pub(super) input: &'a iceoryx2::port::publisher::Publisher<ipc::Service, Uplink, ()>,
    pub(super) bell: &'a Bell,
    /// This process's waits for a wake-up, reported in every uplink.
    pub(super) wakeups: WakeCounts,
}

impl Handler<'_> {
    /// Whether the world has sent a snapshot in which this robot takes part.
    pub(super) fn started(&self) -> bool {
        self.agent.is_some()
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

    /// Keeps this robot's part of the neighbour lists visible now, up to those of `upto`
    /// (tick, attempt): a tick's lists come before its snapshot, so once they are in, the
    /// receive that would find the queue empty is saved.
    fn receive_lists(&mut self, upto: (u64, u32)) -> Result<(), AgentError> {
        let Some(near) = self.near else {
            return Ok(());
        };
        while let Some(sample) = near.receive().map_err(port("receiving neighbour lists"))? {
            let origin = sample.origin();
            if *self.world_near.get_or_insert(origin) != origin {
                self.refuse("neighbour lists from another publisher than the world");
                continue;
            }
            let h = *sample.user_header();
            if h.robots as usize != self.robots {
                self.refuse("neighbour lists for another number of robots");
                continue;
            }
            let view = match protocol::NearView::from_words(
                sample.payload(),
                self.robots,
                h.entries as usize,
                h.down as usize,
                self.id,
            ) {
                Ok(v) => v,
                Err(_) => {
                    self.refuse("malformed neighbour lists");
                    continue;
                }
            };
            let mut kept = self.recycled_lists(h.tick, h.attempt);
            kept.list.clear();
            if h.reach.is_infinite() {
                // The lists did not fit: every other robot may be near.
                kept.list
                    .extend((0..self.robots as u32).filter(|&j| j as usize != self.id));
            } else {
                kept.list.extend_from_slice(view.of(self.id));
            }
            kept.down.clear();
            kept.down.extend_from_slice(view.down());
            self.lists.push_back(kept);
            if (h.tick, h.attempt) == upto {
                break;
            }
        }
        Ok(())
    }

    /// Room for the lists of (tick, attempt): the oldest kept, once KEPT_LISTS are, for its
    /// memory.
    fn recycled_lists(&mut self, tick: u64, attempt: u32) -> OwnLists {
        let mut kept = if self.lists.len() >= KEPT_LISTS {
            self.lists.pop_front().unwrap_or_default()
        } else {
            OwnLists::default()
        };
        kept.tick = tick;
        kept.attempt = attempt;
        kept
    }

    /// This robot's list and the robots down, found in the snapshot itself: every j != i
    /// within the lists' reach (as the world's lists hold them, ascending), and every robot
    /// down.
    fn own_lists(&mut self, h: &SnapshotHeader, entries: &[shm::SnapshotEntry]) {
        let mut kept = self.recycled_lists(h.tick, h.attempt);
        let reach = protocol::near::reach(self.scenario.range);
        lists_in_snapshot(entries, self.id, reach, &mut kept);
        self.lists.push_back(kept);
    }

    /// Drops an invalid message from the world's services: logged once per reason.
    pub(super) fn refuse(&mut self, reason: &'static str) {
        if self.refused.insert(reason) {
            tracing::warn!(robot = self.id, reason, "message refused");
        }
    }

    /// Answers the newest snapshot visible now; Some(ticks) once the world ends the run.
    pub(super) fn handle(&mut self) -> Result<Option<u64>, AgentError> {
        // A tick's lists come before its snapshot. They are missing only when the world has
        // published more than the subscriber holds since: then a newer snapshot is waiting.
        for _ in 0..KEPT_LISTS {
            match self.handle_newest()? {
                Handled::Overtaken => continue,
                Handled::Done(ticks) => return Ok(Some(ticks)),
                Handled::Waiting => return Ok(None),
            }
        }
        Err(AgentError::MissingLists)
    }

    fn handle_newest(&mut self) -> Result<Handled, AgentError> {
        // The relay and the lists are read only once a snapshot is to be answered: the world
        // publishes a tick's relay (announced by the snapshot) and lists before the snapshot, so
        // they are visible once it is.
        let sample = match self.newest_snapshot()? {
            Newest::Sample(s) => s,
            Newest::Done(ticks) => return Ok(Handled::Done(ticks)),
            Newest::Nothing => return Ok(Handled::Waiting),
        };
        let h: SnapshotHeader = *sample.user_header();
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
            return Ok(Handled::Waiting);
        }
        if let Some((t, a, _)) = &self.answered
            && (*t > h.tick || (*t == h.tick && h.attempt <= *a))
        {
            return Ok(Handled::Waiting);
        }
        if self.near.is_none() {
            self.own_lists(&h, entries);
        }
        self.receive_lists((h.tick, h.attempt))?;
        let Some(at) = self
            .lists
            .iter()
            .rposition(|l| l.tick == h.tick && l.attempt == h.attempt)
        else {
            return Ok(Handled::Overtaken);
        };
        // Only the entries this robot reads are checked: checking all would cost every agent
        // O(N) per tick.
        let near = &self.lists[at].list;
        if !(entry_ok(me) && near.iter().all(|&j| entry_ok(&entries[j as usize]))) {
            self.refuse("snapshot with non-finite numbers or an unknown status");
            return Ok(Handled::Waiting);
        }
        let agent = self.agent_before(h.tick);
        let scales = self.scales_at(&h)?;
        let lists = &self.lists[at];
        let group = protocol::Group::new(
            entries,
            protocol::NearView::one(self.id, &lists.list, &lists.down),
        );
        // A copy into the spare state reuses its memory: no allocation on the way of a tick.
        let mut next = match self.spare.take() {
            Some(mut spare) => {
                spare.clone_from(&agent);
                spare
            }
            None => agent.clone(),
        };
        next.retune(&h.tuning);
        let step = next.step(h.tick, group, &me.sensed, &scales);
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mut up = Uplink::input(step.input, step.broadcast, self.hash);
        up.attempt = h.attempt;
        up.wakeups = self.wakeups;
        self.input.send_copy(up).map_err(port("sending input"))?;
        self.bell.arrived(1);
        self.agent = Some(next);
        self.answered = Some((h.tick, h.attempt, agent));
        self.relay.retain(|&t, _| t >= h.tick);
        Ok(Handled::Waiting)
    }

    /// The newest snapshot visible now, each one checked as the world's (protocol version,
    /// scenario, robots, publisher).
    fn newest_snapshot(&mut self) -> Result<Newest, AgentError> {
        let mut newest = None;
        while let Some(sample) = self.state.receive().map_err(port("receiving snapshot"))? {
            let h: SnapshotHeader = *sample.user_header();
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
            newest = Some(sample);
        }
        Ok(newest.map_or(Newest::Nothing, Newest::Sample))
    }

    /// The agent as it was before `tick`: the state before an attempt being redone, or the
    /// last answer's result (a new one for a robot that starts or joins here).
    fn agent_before(&mut self, tick: u64) -> Agent {
        match self.answered.take() {
            Some((t, _, before)) if t == tick => {
                // Redo the tick from the state before it; the attempt's result is spare.
                self.spare = self.agent.take();
                before
            }
            answered => {
                self.spare = answered.map(|(_, _, before)| before);
                match self.agent.take() {
                    Some(agent) => agent,
                    None if tick == 0 => Agent::new(self.id, self.scenario, self.mode),
                    None => Agent::joining(self.id, self.scenario, self.mode),
                }
            }
        }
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

/// Robot `id`'s list (every j != id with r_ij <= reach, ascending, as [`protocol::Near`] holds
/// it) and the robots down, from the snapshot's entries.
fn lists_in_snapshot(entries: &[shm::SnapshotEntry], id: usize, reach: f64, kept: &mut OwnLists) {
    kept.list.clear();
    kept.down.clear();
    for (j, e) in entries.iter().enumerate() {
        if j != id && protocol::near::distance(entries, id, j) <= reach {
            kept.list.push(j as u32);
        }
        if e.status == shm::SnapshotEntry::DOWN {
            kept.down.push(j as u32);
        }
    }
}

/// Up to this many robots, an agent finds its own neighbour list in the snapshot (N distance
/// checks on entries it has in hand) rather than reading the world's lists: one subscription
/// fewer to look at on every tick, and one delivery fewer per agent for the world.
const OWN_LISTS_UP_TO: usize = 128;

/// Whether an agent of a run of `robots` reads the world's neighbour lists.
pub(super) fn reads_lists(robots: usize) -> bool {
    robots > OWN_LISTS_UP_TO
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_list_found_in_a_snapshot_is_the_worlds() {
        // 300 robots on a jittered lattice (the world's grid), a few down.
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let entries: Vec<shm::SnapshotEntry> = (0..300)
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
            .collect();
        let up: Vec<bool> = entries
            .iter()
            .map(|e| e.status == shm::SnapshotEntry::UP)
            .collect();
        let states: Vec<protocol::RobotState> = entries.iter().map(|e| e.state).collect();
        let reach = protocol::near::reach(5.0);
        let mut world = protocol::Near::default();
        world.rebuild_up(&states, &up, reach);
        let mut kept = OwnLists::default();
        let mut listed = 0;
        for id in 0..entries.len() {
            lists_in_snapshot(&entries, id, reach, &mut kept);
            assert_eq!(kept.list, world.view().of(id), "robot {id}");
            assert_eq!(kept.down, world.view().down());
            listed += kept.list.len();
        }
        assert!(listed > 1000, "the lattice has neighbours: {listed}");
    }
}
