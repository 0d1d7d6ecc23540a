//! The agents of one run on this machine: started, watched, and started again by the restart
//! policy. A local run and a host of a run over several hosts share it; each says which exits
//! belong to the run's end and what it reports of the others.

use protocol::hosts::RestartPolicy;
use std::process::{Child, ExitStatus};

/// How a failed agent is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Restart {
    pub policy: RestartPolicy,
    /// At most this many restarts per robot.
    pub max: u32,
}

/// What [`Agents::poll`] saw of one agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// The agent's process failed during the run.
    Exited {
        robot: usize,
        pid: u32,
        status: ExitStatus,
    },
    /// It was started again, as process `pid`, the `restart`-th time of at most `max`.
    Restarted {
        robot: usize,
        pid: u32,
        restart: u32,
        max: u32,
    },
}

/// One robot's agent process.
#[derive(Debug)]
struct Agent {
    robot: usize,
    child: Child,
    exited: Option<ExitStatus>,
    restarts: u32,
}

/// The agent processes of one run on this machine.
#[derive(Debug)]
pub struct Agents {
    agents: Vec<Agent>,
    restart: Restart,
}

impl Agents {
    /// No agents yet.
    pub fn empty(restart: Restart) -> Self {
        Self {
            agents: Vec::new(),
            restart,
        }
    }

    /// Starts an agent for each robot; if one cannot start, stops those that did.
    pub fn start<E>(
        robots: &[usize],
        restart: Restart,
        mut spawn: impl FnMut(usize) -> Result<Child, E>,
    ) -> Result<Self, E> {
        let mut agents = Self {
            agents: Vec::with_capacity(robots.len()),
            restart,
        };
        for &robot in robots {
            match spawn(robot) {
                Ok(child) => agents.agents.push(Agent {
                    robot,
                    child,
                    exited: None,
                    restarts: 0,
                }),
                Err(e) => {
                    agents.kill();
                    return Err(e);
                }
            }
        }
        Ok(agents)
    }

    /// Looks at every agent once. An exit that `ends` counts as part of the run's end is only
    /// recorded. Any other is [`Seen::Exited`], told to `seen` before the agent starts again
    /// (when the policy allows; then [`Seen::Restarted`]). Whether any agent started again.
    pub fn poll<E>(
        &mut self,
        mut ends: impl FnMut(usize, &ExitStatus) -> bool,
        mut spawn: impl FnMut(usize) -> Result<Child, E>,
        mut seen: impl FnMut(Seen) -> Result<(), E>,
    ) -> Result<bool, E> {
        let mut restarted = false;
        if !a_child_has_exited() {
            return Ok(false);
        }
        for a in &mut self.agents {
            if a.exited.is_some() {
                continue;
            }
            let Ok(Some(status)) = a.child.try_wait() else {
                continue;
            };
            if ends(a.robot, &status) {
                a.exited = Some(status);
                continue;
            }
            let (robot, pid) = (a.robot, a.child.id());
            seen(Seen::Exited { robot, pid, status })?;
            let allowed =
                self.restart.policy == RestartPolicy::OnFailure && a.restarts < self.restart.max;
            if !allowed {
                a.exited = Some(status);
                continue;
            }
            a.restarts += 1;
            a.child = spawn(robot)?;
            restarted = true;
            seen(Seen::Restarted {
                robot,
                pid: a.child.id(),
                restart: a.restarts,
                max: self.restart.max,
            })?;
        }
        Ok(restarted)
    }

    /// Whether every agent has exited for good.
    pub fn all_exited(&self) -> bool {
        self.agents.iter().all(|a| a.exited.is_some())
    }

    /// How many agents have exited for good.
    pub fn exited_count(&self) -> usize {
        self.agents.iter().filter(|a| a.exited.is_some()).count()
    }

    /// Every agent: its robot, its current process, and whether it still runs.
    pub fn all(&self) -> impl Iterator<Item = (usize, &Child, bool)> {
        self.agents
            .iter()
            .map(|a| (a.robot, &a.child, a.exited.is_none()))
    }

    /// The agents that have not exited for good: their robot and process.
    pub fn running(&mut self) -> impl Iterator<Item = (usize, &mut Child)> {
        self.agents
            .iter_mut()
            .filter(|a| a.exited.is_none())
            .map(|a| (a.robot, &mut a.child))
    }

    /// Asks every agent that has not exited for good to stop (SIGTERM).
    pub fn terminate(&mut self) {
        for (_, c) in self.running() {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
    }

    /// Every process that may still run: killed, and waited for.
    pub fn kill(&mut self) {
        for a in &mut self.agents {
            if matches!(a.child.try_wait(), Ok(None)) {
                let _ = a.child.kill();
            }
            let _ = a.child.wait();
        }
    }
}

/// Whether some child of this process has exited and not been waited for yet (left waitable):
/// one system call, where asking each of 1,024 agents every 20 ms took 2 % of the machine.
/// On any doubt (an error), yes.
fn a_child_has_exited() -> bool {
    use nix::sys::wait::{Id, WaitPidFlag, WaitStatus, waitid};
    let flags = WaitPidFlag::WEXITED | WaitPidFlag::WNOHANG | WaitPidFlag::WNOWAIT;
    !matches!(waitid(Id::All, flags), Ok(WaitStatus::StillAlive))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    /// A process that exits at once with `code`.
    fn exits(code: i32) -> std::io::Result<Child> {
        Command::new("sh")
            .args(["-c", &format!("exit {code}")])
            .spawn()
    }

    /// Time for the processes started to exit.
    fn settle() {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }

    #[test]
    fn an_exited_child_is_seen_and_left_to_be_waited_for() {
        let mut child = exits(3).unwrap();
        settle();
        assert!(a_child_has_exited());
        // The look did not reap it: its status is still there for its own wait.
        let status = child.try_wait().unwrap().expect("exited");
        assert_eq!(status.code(), Some(3));
    }

    #[test]
    fn a_failed_agent_is_seen_then_restarted_up_to_the_limit() {
        let restart = Restart {
            policy: RestartPolicy::OnFailure,
            max: 2,
        };
        let mut agents = Agents::start(&[3], restart, |_| exits(1)).unwrap();
        let mut log = Vec::new();
        for _ in 0..5 {
            settle();
            agents
                .poll(
                    |_, s| s.success(),
                    |_| exits(1),
                    |s| {
                        log.push(s);
                        Ok::<(), std::io::Error>(())
                    },
                )
                .unwrap();
        }
        let kinds: Vec<&str> = log
            .iter()
            .map(|s| match s {
                Seen::Exited { robot: 3, .. } => "exited",
                Seen::Restarted { robot: 3, .. } => "restarted",
                _ => "other robot",
            })
            .collect();
        assert_eq!(
            kinds,
            ["exited", "restarted", "exited", "restarted", "exited"]
        );
        assert!(matches!(
            log[3],
            Seen::Restarted {
                restart: 2,
                max: 2,
                ..
            }
        ));
        assert!(agents.all_exited());
    }

    #[test]
    fn an_exit_that_ends_the_run_is_not_a_fault_and_never_is_restarted() {
        let never = Restart {
            policy: RestartPolicy::Never,
            max: 3,
        };
        let mut agents = Agents::start(&[0, 1], never, |r| exits(r as i32)).unwrap();
        settle();
        let mut log = Vec::new();
        let restarted = agents
            .poll(
                |_, s| s.success(),
                |_| exits(0),
                |s| {
                    log.push(s);
                    Ok::<(), std::io::Error>(())
                },
            )
            .unwrap();
        assert!(!restarted);
        assert!(
            matches!(log[..], [Seen::Exited { robot: 1, .. }]),
            "{log:?}"
        );
        assert_eq!(agents.exited_count(), 2);
    }

    #[test]
    fn a_robot_that_cannot_start_stops_those_that_did() {
        let restart = Restart {
            policy: RestartPolicy::Never,
            max: 0,
        };
        let mut pids = Vec::new();
        let r = Agents::start(&[0, 1, 2], restart, |r| {
            if r == 2 {
                return Err(std::io::Error::other("no"));
            }
            let c = Command::new("sleep").arg("30").spawn()?;
            pids.push(c.id());
            Ok(c)
        });
        assert!(r.is_err());
        assert_eq!(pids.len(), 2);
        for pid in pids {
            assert!(
                !std::path::Path::new(&format!("/proc/{pid}")).exists(),
                "agent process {pid} still there"
            );
        }
    }
}
