//! The wire layout of every message, as the protocol crate's documentation states it. Other
//! programs (the Python example, iceoryx2's tools) rely on it: a change here is a protocol change.

use protocol::shm::{
    AlphaHeader, NearHeader, SnapshotEntry, SnapshotHeader, TuneRequest, Uplink, ViewEntry,
    ViewHeader,
};
use protocol::{ControlInput, RobotState, Scale, ScaleBroadcast, Sensed, Tuning};
use std::mem::{align_of, offset_of, size_of};

/// One message as the compiler lays it out: type name, size, and each field with its offset.
type Layout = (&'static str, usize, Vec<(&'static str, usize)>);

macro_rules! layout {
    ($name:literal, $t:ty, { $($field:ident),* $(,)? }) => {{
        assert_eq!(align_of::<$t>(), 8, "alignment of {}", stringify!($t));
        let fields = vec![$((stringify!($field), offset_of!($t, $field))),*];
        ($name, size_of::<$t>(), fields)
    }};
}

/// Every message type, with every field, in declaration order.
fn compiled() -> Vec<Layout> {
    vec![
        layout!("swarm::RobotState", RobotState, { x, v }),
        layout!("swarm::Sensed", Sensed, { fe, obstacle_distance, in_contact, reserved }),
        layout!("swarm::SnapshotEntry", SnapshotEntry, { state, sensed, status, owner }),
        layout!("swarm::SnapshotHeader", SnapshotHeader, {
            protocol_version, flags, tick, t, scenario_hash, robots, broadcasts, attempt, down,
            tuning, lists_since,
        }),
        layout!("swarm::Tuning", Tuning, {
            kappa_d, delta, alpha_0, alpha_min, alpha_max, f_c, tank_max, tank_fill,
        }),
        layout!("swarm::ControlInput", ControlInput, {
            tick, robot, limited, u, s_norm, d_norm, tank, paid, refused, filled,
        }),
        layout!("swarm::Scale", Scale, { alpha, gamma }),
        layout!("swarm::ScaleBroadcast", ScaleBroadcast, { effective_tick, sender, reserved, alpha, gamma }),
        layout!("swarm::NearHeader", NearHeader, { tick, attempt, robots, entries, down, reach }),
        layout!("swarm::AlphaHeader", AlphaHeader, { effective_tick, count, reserved }),
        layout!("swarm::Uplink", Uplink, {
            kind, protocol_version, scenario_hash, robot, pid, has_broadcast, attempt, host,
            reserved, input, broadcast, wakeups,
        }),
        layout!("swarm::WakeCounts", protocol::wake::WakeCounts, { waits, hinted, found_by_timeout }),
        layout!("swarm::ViewHeader", ViewHeader, {
            tick, t, scenario_hash, robots, down, h_s, h0, supplied, dissipated, injected,
            deadline_misses, latency_p50_us, latency_p99_us, flags, reserved, tuned_at, tuning,
        }),
        layout!("swarm::ViewEntry", ViewEntry, {
            x, alpha, gamma, tank, s_norm, obstacle_distance, status, contact,
        }),
        layout!("swarm::TuneRequest", TuneRequest, { seq, tuning }),
    ]
}

/// One row of the documented table: type name, size, and each field with its offset.
type Documented = (String, usize, Vec<(String, usize)>);

/// The wire layout table of the protocol crate's documentation (`src/lib.rs`).
fn documented() -> Vec<Documented> {
    let doc = include_str!("../src/lib.rs");
    doc.lines()
        .filter_map(|l| l.strip_prefix("//! | `swarm::"))
        .map(|row| {
            let cells: Vec<&str> = row.split(" | ").collect();
            let name = format!("swarm::{}", cells[0].trim_end_matches('`'));
            let size = cells[1]
                .parse()
                .unwrap_or_else(|_| panic!("size of {name}"));
            let fields = cells[2]
                .split("), ")
                .map(|f| {
                    let (decl, off) = f.trim_end_matches(')').rsplit_once(" (").expect(f);
                    let field = decl.split_whitespace().next().expect(f).to_string();
                    (field, off.parse().unwrap_or_else(|_| panic!("{name}: {f}")))
                })
                .collect();
            (name, size, fields)
        })
        .collect()
}

#[test]
fn message_layouts_are_those_documented() {
    let doc = documented();
    let code = compiled();
    assert_eq!(
        doc.iter().map(|d| d.0.as_str()).collect::<Vec<_>>(),
        code.iter().map(|c| c.0).collect::<Vec<_>>(),
        "the documented types"
    );
    for ((name, size, fields), (_, real_size, real_fields)) in doc.iter().zip(&code) {
        assert_eq!(size, real_size, "size of {name}");
        let real: Vec<(String, usize)> = real_fields
            .iter()
            .map(|(f, o)| (f.to_string(), *o))
            .collect();
        assert_eq!(fields, &real, "fields and offsets of {name}");
    }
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
        let near = s.near().unwrap().static_config().message_type_details();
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
