"""Attach to a live swarm run with iceoryx2's Python bindings; print robot positions and α broadcasts.

    python attach.py RUN_DIR [--mode tunable] [--ticks 5] [--json]

RUN_DIR is a run directory of `launch run` (it holds <mode>/iceoryx2.toml, the run's iceoryx2
config). The ctypes structures below mirror the `#[repr(C)]` messages of the `protocol` crate,
with the same iceoryx2 type names, so iceoryx2 accepts them as the same types.
"""

import argparse
import ctypes
import json
import pathlib
import sys
import tomllib

import iceoryx2 as iox2


class RobotState(ctypes.Structure):
    _fields_ = [("x", ctypes.c_double * 3), ("v", ctypes.c_double * 3)]

    @staticmethod
    def type_name() -> str:
        return "swarm::RobotState"


class Sensed(ctypes.Structure):
    _fields_ = [
        ("fe", ctypes.c_double * 3),
        ("obstacle_distance", ctypes.c_double),
        ("in_contact", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::Sensed"


class SnapshotEntry(ctypes.Structure):
    _fields_ = [
        ("state", RobotState),
        ("sensed", Sensed),
        ("status", ctypes.c_uint32),
        ("owner", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::SnapshotEntry"


class Tuning(ctypes.Structure):
    _fields_ = [
        ("kappa_d", ctypes.c_double),
        ("delta", ctypes.c_double),
        ("alpha_0", ctypes.c_double),
        ("alpha_min", ctypes.c_double),
        ("alpha_max", ctypes.c_double),
        ("f_c", ctypes.c_double),
        ("tank_max", ctypes.c_double),
        ("tank_fill", ctypes.c_double),
    ]


class SnapshotHeader(ctypes.Structure):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("tick", ctypes.c_uint64),
        ("t", ctypes.c_double),
        ("scenario_hash", ctypes.c_uint64),
        ("robots", ctypes.c_uint32),
        ("broadcasts", ctypes.c_uint32),
        ("attempt", ctypes.c_uint32),
        ("down", ctypes.c_uint32),
        # The live-tunable parameters in effect at this tick.
        ("tuning", Tuning),
        # The tick whose positions the world built its candidate neighbour lists from.
        ("lists_since", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::SnapshotHeader"


class ScaleBroadcast(ctypes.Structure):
    _fields_ = [
        ("effective_tick", ctypes.c_uint64),
        ("sender", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("alpha", ctypes.c_double),
        ("gamma", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::ScaleBroadcast"


class AlphaHeader(ctypes.Structure):
    _fields_ = [
        ("effective_tick", ctypes.c_uint64),
        ("count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::AlphaHeader"


def elements(sample, kind, count):
    """The first `count` elements of a sample's slice payload, copied out as ctypes structures."""
    payload = sample.payload()
    count = min(count, payload.len() // ctypes.sizeof(kind))
    array = ctypes.cast(payload.as_ptr(), ctypes.POINTER(kind))
    return [kind.from_buffer_copy(array[i]) for i in range(count)]


def open_pubsub(node, name, payload, header):
    # An opener may ask for no more than the run's creator provided: ask for the minimum.
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(iox2.Slice[payload])
        .user_header(header)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(1)
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .open()
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=pathlib.Path)
    ap.add_argument("--mode", default="tunable")
    ap.add_argument("--ticks", type=int, default=5, help="snapshots to print")
    ap.add_argument("--json", action="store_true", help="one JSON object per snapshot")
    args = ap.parse_args()

    cfg_path = args.run_dir / args.mode / "iceoryx2.toml"
    registry = tomllib.loads((args.run_dir / args.mode / "run.toml").read_text())
    run_id = registry["run_id"]
    config = iox2.config.from_file(iox2.FilePath.new(str(cfg_path)))
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)

    state = open_pubsub(node, f"{run_id}/world/state", SnapshotEntry, SnapshotHeader)
    alpha = open_pubsub(node, f"{run_id}/swarm/alpha", ScaleBroadcast, AlphaHeader)
    event = (
        node.service_builder(iox2.ServiceName.new(f"{run_id}/world/state"))
        .event()
        .max_listeners(1)
        .max_notifiers(1)
        .max_nodes(1)
        .open()
    )
    states = state.subscriber_builder().create()
    alphas = alpha.subscriber_builder().create()
    listener = event.listener_builder().create()

    printed = 0
    while printed < args.ticks:
        listener.timed_wait(iox2.Duration.from_millis(500))
        while (b := alphas.receive()) is not None:
            h = b.user_header().contents
            for x in elements(b, ScaleBroadcast, h.count):
                print(f"alpha: robot {x.sender} alpha {x.alpha!r} gamma {x.gamma!r} from tick {h.effective_tick}")
        while (s := states.receive()) is not None:
            h = s.user_header().contents
            robots = elements(s, SnapshotEntry, h.robots)
            if args.json:
                print(json.dumps({
                    "tick": h.tick,
                    "t": h.t,
                    "x": [list(r.state.x) for r in robots],
                    "in_contact": [r.sensed.in_contact for r in robots],
                }))
            else:
                print(f"tick {h.tick} t {h.t:.3f} s")
                for i, r in enumerate(robots):
                    x = r.state.x
                    flag = "  in contact" if r.sensed.in_contact else ""
                    print(f"  robot {i:3d} x = ({x[0]:9.3f}, {x[1]:9.3f}, {x[2]:9.3f}){flag}")
            printed += 1
            if printed >= args.ticks or h.flags & 1:
                return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
