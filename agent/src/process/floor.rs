//! The transport floor of `launch bench`: an agent that carries a tick's traffic and does no
//! work. It wakes on the bell, receives the newest snapshot and reads its own entry, sends an
//! input on its group's service and arrives, as a robot does, with no control law, no list and
//! no checks; the bench's parent plays the world's part of the same traffic. What a robot costs
//! beyond this is the model's; what this costs beyond the futex floor is iceoryx2's.

use super::{AgentArgs, AgentError, AgentExit, Ports, port};
use protocol::shm::{self, Uplink};
use protocol::wake::{Bell, Woke};
use std::time::Duration;

/// How long a wait lasts before the parent is looked for.
const NAP: Duration = Duration::from_millis(500);

/// Answers the parent's snapshots until one says done; an error after `--world-timeout` of
/// silence once the process that started this one is gone, or after `--startup-timeout`.
pub(super) fn run(
    (run, node): (
        &shm::RunId,
        &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    ),
    ports: &Ports,
    args: &AgentArgs,
    hash: u64,
) -> Result<AgentExit, AgentError> {
    let bell = Bell::open(run)?;
    let parent = std::os::unix::process::parent_id();
    let own = protocol::ControlInput {
        robot: args.robot as u32,
        ..Default::default()
    };
    let input = Uplink::input_from(shm::own_pid(), own, None, hash);
    let (mut ticks, mut silent) = (0u64, Duration::ZERO);
    // Ready: the parent rings once every peer has arrived, after its stamp was taken.
    let mut seen = bell.tick();
    bell.arrived(1);
    loop {
        match bell.wait_tick(seen, NAP) {
            Woke::Hinted | Woke::Missed => silent = Duration::ZERO,
            Woke::TimedOut | Woke::Interrupted => {
                silent += NAP;
                if shm::stop_requested(node) {
                    return Ok(AgentExit::Stopped);
                }
                let orphan = std::os::unix::process::parent_id() != parent;
                let limit = if orphan {
                    args.world_timeout
                } else {
                    args.startup_timeout
                };
                if silent.as_secs_f64() > limit {
                    return Err(AgentError::WorldDead(silent.as_secs_f64()));
                }
                continue;
            }
        }
        seen = bell.tick();
        let Some(sample) = ports.state.receive().map_err(port("receiving snapshot"))? else {
            continue;
        };
        let h = sample.user_header();
        if h.done() {
            return Ok(AgentExit::Finished { ticks });
        }
        let mut up = input;
        up.input.tick = h.tick;
        up.input.u[0] = sample.payload()[args.robot].state.x[0];
        drop(sample);
        ports.input.send_copy(up).map_err(port("sending input"))?;
        bell.arrived(1);
        ticks += 1;
    }
}
