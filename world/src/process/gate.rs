//! Who may speak for each robot, and where an uplink stands against the tick being collected.

use crate::World;
use protocol::shm::{self, Uplink, pid};
use std::time::Instant;

/// Where an input stands against the tick being collected.
pub(super) enum Timing {
    Current,
    /// For an earlier attempt or tick: superseded, dropped without a word.
    Earlier,
    Invalid(&'static str),
}

/// Who may speak for each robot: the process (pid) whose hello the world accepted.
pub(super) struct Gate {
    hash: u64,
    pub(super) pids: Vec<Option<u32>>,
    /// The host of each accepted process (0: the world's, where its pid can be checked).
    pub(super) hosts: Vec<u32>,
    /// The bridge of a robot's host said its process is gone.
    gone: Vec<bool>,
    /// The process of a robot taken down for lateness.
    expelled: Vec<Option<u32>>,
    /// A process announced itself for a robot after start-up (a restart).
    pub(super) joining: Vec<bool>,
    pub(super) heard: Vec<Instant>,
    warned: std::collections::HashSet<(u32, u32, &'static str)>,
}

impl Gate {
    pub(super) fn new(n: usize, hash: u64) -> Self {
        Self {
            hash,
            pids: vec![None; n],
            hosts: vec![0; n],
            gone: vec![false; n],
            expelled: vec![None; n],
            joining: vec![false; n],
            heard: vec![Instant::now(); n],
            warned: Default::default(),
        }
    }

    /// Counts and logs an invalid message, once per sender and reason in the log.
    pub(super) fn reject(&mut self, world: &mut World, u: &Uplink, reason: &'static str) {
        world.faults_mut().reject(u.robot, u.pid, reason);
        if self.warned.insert((u.robot, u.pid, reason)) {
            tracing::warn!(robot = u.robot, pid = u.pid, reason, "message refused");
        }
    }

    /// Forgets the process of a robot taken down, so that only a new hello brings it back.
    pub(super) fn expel(&mut self, robot: usize) {
        self.expelled[robot] = self.pids[robot].take();
    }

    /// Validates a message and its sender; the robot it speaks for, None when refused.
    pub(super) fn admit(&mut self, group: usize, u: &Uplink, world: &mut World) -> Option<usize> {
        let verdict = self.well_formed(group, u).and_then(|robot| match u.kind {
            Uplink::HELLO => self.hello(robot, u).map(|()| Some(robot)),
            Uplink::GONE => self.gone(robot, u).map(|()| None),
            Uplink::INPUT => self.input(robot, u),
            _ => Err("unknown message kind"),
        });
        verdict.unwrap_or_else(|reason| {
            self.reject(world, u, reason);
            None
        })
    }

    /// The message on its own: of this protocol and scenario, for a robot of `group`, its
    /// numbers finite and its scales positive. The robot it names.
    fn well_formed(&self, group: usize, u: &Uplink) -> Result<usize, &'static str> {
        if u.protocol_version != shm::PROTOCOL_VERSION {
            return Err("another protocol version");
        }
        if u.scenario_hash != self.hash {
            return Err("another scenario (hash)");
        }
        let robot = u.robot as usize;
        if robot >= self.pids.len() {
            return Err("robot id out of range");
        }
        if shm::input_group(robot) != group {
            return Err("sent on another robot group's input service");
        }
        let i = &u.input;
        let finite =
            i.u.iter()
                .chain([
                    &i.s_norm, &i.d_norm, &i.tank, &i.paid, &i.refused, &i.filled,
                ])
                .all(|x| x.is_finite());
        let b = &u.broadcast;
        let scale_ok = u.has_broadcast == 0
            || (b.alpha.is_finite() && b.alpha > 0.0 && b.gamma.is_finite() && b.gamma > 0.0);
        if !finite || !scale_ok {
            return Err("non-finite or non-positive number");
        }
        Ok(robot)
    }

    /// A hello: the process it names speaks for `robot` from now on, unless another process
    /// that still lives does.
    fn hello(&mut self, robot: usize, u: &Uplink) -> Result<(), &'static str> {
        match self.pids[robot] {
            Some(p) if p == u.pid && self.hosts[robot] == u.host => {}
            Some(_) if self.lives(robot) => return Err("robot already run by a live process"),
            _ => {
                self.pids[robot] = Some(u.pid);
                self.hosts[robot] = u.host;
                self.gone[robot] = false;
                self.joining[robot] = true;
            }
        }
        self.heard[robot] = Instant::now();
        Ok(())
    }

    /// A bridge's word that a process of its host is gone: only about a process of another
    /// host, and heeded only about the one the world accepted.
    fn gone(&mut self, robot: usize, u: &Uplink) -> Result<(), &'static str> {
        if u.host == 0 {
            return Err("gone for a process of the world's host");
        }
        if self.pids[robot] == Some(u.pid) && self.hosts[robot] == u.host {
            self.gone[robot] = true;
        }
        Ok(())
    }

    /// An input: from the robot's accepted process, consistent with the robot it names. None
    /// (without a word) from the process of a robot taken down for lateness.
    fn input(&mut self, robot: usize, u: &Uplink) -> Result<Option<usize>, &'static str> {
        match self.pids[robot] {
            None if self.expelled[robot] == Some(u.pid) => return Ok(None),
            Some(p) if p == u.pid && self.hosts[robot] == u.host => {}
            _ => return Err("not the robot's process"),
        }
        if u.input.robot != u.robot || (u.has_broadcast != 0 && u.broadcast.sender != u.robot) {
            return Err("robot id inconsistent");
        }
        self.heard[robot] = Instant::now();
        Ok(Some(robot))
    }

    /// Whether the accepted process of `robot` may still run: on the world's host, whether it
    /// exists; on another host, until its bridge says it is gone.
    pub(super) fn lives(&self, robot: usize) -> bool {
        match self.pids[robot] {
            Some(p) if self.hosts[robot] == 0 => pid::exists(p),
            Some(_) => !self.gone[robot],
            None => false,
        }
    }

    /// As [`Gate::lives`], and on the world's host not a zombie either.
    pub(super) fn runs(&self, robot: usize) -> bool {
        match self.pids[robot] {
            Some(p) if self.hosts[robot] == 0 => pid::running(p),
            _ => self.lives(robot),
        }
    }

    pub(super) fn timing(&self, u: &Uplink, k: u64, attempt: u32, realtime: bool) -> Timing {
        let t = u.input.tick;
        if t > k {
            Timing::Invalid("input for a future tick")
        } else if t == k && u.attempt == attempt {
            if u.has_broadcast != 0 && u.broadcast.effective_tick != k + 1 {
                Timing::Invalid("broadcast for another tick")
            } else {
                Timing::Current
            }
        } else if t == k && u.attempt < attempt {
            Timing::Earlier
        } else if t == k {
            Timing::Invalid("input for an attempt not issued")
        } else if realtime || t + 1 == k {
            // A late input (real time), or one of the tick just before a retry.
            Timing::Earlier
        } else {
            Timing::Invalid("stale tick")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{ControlInput, Mode, Scenario};

    const HASH: u64 = 0x5eed;

    fn world() -> World {
        let s = Scenario {
            robots: 40,
            ..Scenario::default()
        };
        World::new(&s, Mode::Tunable).unwrap()
    }

    fn hello(robot: u32, pid: u32) -> Uplink {
        Uplink {
            pid,
            ..Uplink::hello(robot, HASH)
        }
    }

    fn input(robot: u32, pid: u32, tick: u64, attempt: u32) -> Uplink {
        let c = ControlInput {
            tick,
            robot,
            ..ControlInput::default()
        };
        Uplink {
            pid,
            attempt,
            ..Uplink::input(c, None, HASH)
        }
    }

    fn reasons(w: &World) -> Vec<String> {
        w.faults()
            .rejected
            .iter()
            .map(|r| r.reason.clone())
            .collect()
    }

    #[test]
    fn a_hello_takes_a_free_robot_and_its_inputs_are_admitted() {
        let (mut g, mut w) = (Gate::new(40, HASH), world());
        assert_eq!(g.admit(0, &hello(3, 1000), &mut w), Some(3));
        assert_eq!(g.pids[3], Some(1000));
        assert!(g.joining[3]);
        assert_eq!(g.admit(0, &input(3, 1000, 0, 0), &mut w), Some(3));
        assert!(reasons(&w).is_empty());
    }

    #[test]
    fn another_process_cannot_speak_for_a_robot_whose_process_lives() {
        let (mut g, mut w) = (Gate::new(40, HASH), world());
        // This test's own pid: a process that certainly lives.
        let me = std::process::id();
        g.admit(0, &hello(3, me), &mut w);
        assert_eq!(g.admit(0, &hello(3, me + 1), &mut w), None);
        assert_eq!(g.admit(0, &input(3, me + 1, 0, 0), &mut w), None);
        assert_eq!(
            reasons(&w),
            [
                "robot already run by a live process",
                "not the robot's process"
            ]
        );
    }

    #[test]
    fn messages_of_another_scenario_group_or_protocol_are_refused() {
        let (mut g, mut w) = (Gate::new(40, HASH), world());
        let other_hash = Uplink::hello(1, HASH ^ 1);
        let other_version = Uplink {
            protocol_version: 0,
            ..hello(1, 7)
        };
        assert_eq!(g.admit(0, &other_hash, &mut w), None);
        assert_eq!(g.admit(0, &other_version, &mut w), None);
        // Robot 35 publishes on group 1, not 0.
        assert_eq!(g.admit(0, &hello(35, 7), &mut w), None);
        assert_eq!(g.admit(1, &hello(99, 7), &mut w), None);
        assert_eq!(
            reasons(&w),
            [
                "another scenario (hash)",
                "another protocol version",
                "sent on another robot group's input service",
                "robot id out of range"
            ]
        );
    }

    #[test]
    fn an_expelled_process_is_silenced_until_it_says_hello_again() {
        let (mut g, mut w) = (Gate::new(40, HASH), world());
        g.admit(0, &hello(2, 500), &mut w);
        g.expel(2);
        assert_eq!(g.admit(0, &input(2, 500, 9, 0), &mut w), None);
        assert!(
            reasons(&w).is_empty(),
            "an expelled robot's inputs are dropped quietly"
        );
        assert_eq!(g.admit(0, &hello(2, 500), &mut w), Some(2));
        assert_eq!(g.admit(0, &input(2, 500, 9, 0), &mut w), Some(2));
    }

    #[test]
    fn a_gone_counts_only_from_another_host_and_malformed_messages_are_refused() {
        let (mut g, mut w) = (Gate::new(40, HASH), world());
        let on = |host, u: Uplink| Uplink { host, ..u };
        assert_eq!(g.admit(0, &on(2, hello(4, 900)), &mut w), Some(4));
        let gone = |host, pid| Uplink {
            kind: Uplink::GONE,
            ..on(host, hello(4, pid))
        };
        // About another process of that host, or from the world's own host: robot 4 lives on.
        assert_eq!(g.admit(0, &gone(2, 901), &mut w), None);
        assert_eq!(g.admit(0, &gone(0, 900), &mut w), None);
        assert!(g.lives(4));
        assert_eq!(g.admit(0, &gone(2, 900), &mut w), None);
        assert!(!g.lives(4));
        let unknown = Uplink {
            kind: 9,
            ..hello(5, 1)
        };
        assert_eq!(g.admit(0, &unknown, &mut w), None);
        let mut nan = on(2, input(4, 900, 0, 0));
        nan.input.u[1] = f64::NAN;
        assert_eq!(g.admit(0, &nan, &mut w), None);
        let mut other = on(2, input(4, 900, 0, 0));
        other.input.robot = 5;
        assert_eq!(g.admit(0, &other, &mut w), None);
        assert_eq!(g.admit(0, &on(2, input(4, 900, 0, 0)), &mut w), Some(4));
        assert_eq!(
            reasons(&w),
            [
                "gone for a process of the world's host",
                "unknown message kind",
                "non-finite or non-positive number",
                "robot id inconsistent"
            ]
        );
    }

    #[test]
    fn timing_sorts_inputs_against_the_tick_and_attempt_collected() {
        let g = Gate::new(40, HASH);
        let t = |tick, attempt, realtime| match g.timing(
            &input(1, 5, tick, attempt),
            10,
            1,
            realtime,
        ) {
            Timing::Current => "current",
            Timing::Earlier => "earlier",
            Timing::Invalid(why) => why,
        };
        assert_eq!(t(10, 1, false), "current");
        assert_eq!(t(10, 0, false), "earlier");
        assert_eq!(t(10, 2, false), "input for an attempt not issued");
        assert_eq!(t(11, 0, false), "input for a future tick");
        assert_eq!(t(9, 0, false), "earlier", "the tick before a retry");
        assert_eq!(t(7, 0, false), "stale tick");
        assert_eq!(t(7, 0, true), "earlier", "a late input in real time");
    }
}
