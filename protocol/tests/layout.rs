//! The wire layout of every message, as documented in the protocol crate and the README. Other
//! programs (the Python example, iceoryx2's tools) rely on it: a change here is a protocol change.

use protocol::shm::{AlphaHeader, NearHeader, SnapshotEntry, SnapshotHeader, Uplink};
use protocol::{ControlInput, RobotState, Scale, ScaleBroadcast, Sensed};
use std::mem::{align_of, offset_of, size_of};

macro_rules! layout {
    ($t:ty, size $size:expr, align $align:expr, { $($field:ident @ $off:expr),* $(,)? }) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), $align, "alignment of {}", stringify!($t));
        $(assert_eq!(offset_of!($t, $field), $off, "offset of {}::{}", stringify!($t), stringify!($field));)*
    }};
}

#[test]
fn message_layouts_are_fixed() {
    layout!(RobotState, size 48, align 8, { x @ 0, v @ 24 });
    layout!(Sensed, size 40, align 8, { fe @ 0, obstacle_distance @ 24, in_contact @ 32, reserved @ 36 });
    layout!(ControlInput, size 88, align 8, {
        tick @ 0, robot @ 8, limited @ 12, u @ 16, s_norm @ 40, d_norm @ 48, tank @ 56, paid @ 64,
        refused @ 72, filled @ 80,
    });
    layout!(Scale, size 16, align 8, { alpha @ 0, gamma @ 8 });
    layout!(ScaleBroadcast, size 32, align 8, { effective_tick @ 0, sender @ 8, reserved @ 12, alpha @ 16, gamma @ 24 });
    layout!(SnapshotHeader, size 48, align 8, {
        protocol_version @ 0, flags @ 4, tick @ 8, t @ 16, scenario_hash @ 24, robots @ 32, broadcasts @ 36,
        attempt @ 40, down @ 44,
    });
    layout!(SnapshotEntry, size 96, align 8, { state @ 0, sensed @ 48, status @ 88, owner @ 92 });
    layout!(NearHeader, size 32, align 8, { tick @ 0, attempt @ 8, robots @ 12, entries @ 16, down @ 20, reach @ 24 });
    layout!(AlphaHeader, size 16, align 8, { effective_tick @ 0, count @ 8, reserved @ 12 });
    layout!(Uplink, size 184, align 8, {
        kind @ 0, protocol_version @ 4, scenario_hash @ 8, robot @ 16, pid @ 20, has_broadcast @ 24,
        attempt @ 28, host @ 32, reserved @ 36, input @ 40, broadcast @ 128, wakeups @ 160,
    });
    layout!(protocol::wake::WakeCounts, size 24, align 8, { waits @ 0, hinted @ 8, found_by_timeout @ 16 });
}

#[test]
fn services_advertise_the_documented_type_names() {
    use iceoryx2::service::port_factory::PortFactory;
    let run = protocol::shm::RunId::new(&format!("layout-{}", std::process::id())).unwrap();
    {
        let node = run.node("layout", true).unwrap();
        let s = protocol::shm::Services::open(&node, &run, 2).unwrap();
        let name =
            |d: &iceoryx2::service::static_config::message_type_details::MessageTypeDetails| {
                (
                    d.payload.type_name().to_string(),
                    d.user_header.type_name().to_string(),
                )
            };
        let st = s.state.static_config().message_type_details();
        assert_eq!(
            name(st),
            (
                "swarm::SnapshotEntry".into(),
                "swarm::SnapshotHeader".into()
            )
        );
        let al = s.alpha.static_config().message_type_details();
        assert_eq!(
            name(al),
            ("swarm::ScaleBroadcast".into(), "swarm::AlphaHeader".into())
        );
        let near = s.near.static_config().message_type_details();
        assert_eq!(name(near), ("u32".into(), "swarm::NearHeader".into()));
        let inp = s
            .input_of(0)
            .unwrap()
            .static_config()
            .message_type_details();
        assert_eq!(name(inp).0, "swarm::Uplink");
    }
    run.remove_leftovers();
}
