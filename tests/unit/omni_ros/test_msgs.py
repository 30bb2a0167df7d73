"""omni_msgs: every message has the documented fields and survives a CDR round trip.

The round trip goes through rclpy.serialization, i.e. through the generated C typesupport
(libomni_msgs__rosidl_typesupport_fastrtps_c and the Python extension) built by `make install`;
a broken build, a missing library on the loader path or a field of the wrong width fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from geometry_msgs.msg import Point, Quaternion, Vector3, Wrench
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from omni_msgs.msg import (
    FlightComputerStatus,
    FullState,
    RateLoopStatus,
    RotorCommand,
    RotorState,
)

MSG_DIR = Path(__file__).resolve().parents[3] / "omni_msgs" / "msg"

# The interface contract other packages code against: field name -> rosidl type.
EXPECTED_FIELDS = {
    FullState: {
        "header": "std_msgs/Header",
        "position": "geometry_msgs/Point",
        "velocity": "geometry_msgs/Vector3",
        "acceleration": "geometry_msgs/Vector3",
        "orientation": "geometry_msgs/Quaternion",
        "angular_velocity": "geometry_msgs/Vector3",
        "angular_acceleration": "geometry_msgs/Vector3",
    },
    RotorCommand: {
        "header": "std_msgs/Header",
        "speed_cmd_rad_s": "sequence<double>",
        "thrust_cmd_n": "sequence<double>",
        "bias_n": "sequence<double>",
        "reversal_locked": "sequence<boolean>",
        "hysteresis_s": "double",
        "saturated": "boolean",
        "scale": "double",
        "wrench_achieved": "geometry_msgs/Wrench",
    },
    RotorState: {
        "header": "std_msgs/Header",
        "speed_rad_s": "sequence<double>",
        "thrust_n": "sequence<double>",
        "open_loop": "sequence<boolean>",
    },
    RateLoopStatus: {
        "header": "std_msgs/Header",
        "ticks": "uint64",
        "missed_deadlines": "uint64",
        "rejected_inputs": "uint64",
        "safe_hold": "boolean",
        "reason": "string",
        "compute_time_s": "double",
        "degraded": "boolean",
        "rate_hz": "double",
        "degraded_s": "double",
        "fault_rotor": "uint8",
        "fault_kind": "string",
        "fault_source": "string",
        "fault_detected_s": "double",
    },
    FlightComputerStatus: {
        "header": "std_msgs/Header",
        "connected": "boolean",
        "armed": "boolean",
        "mode": "string",
        "battery_voltage_v": "double",
        "link_latency_s": "double",
        "frames_received": "uint64",
        "frames_bad": "uint64",
        "last_status_text": "string",
        "autopilot": "string",
        "bridge_state": "string",
        "bridge_reason": "string",
        "engaged": "boolean",
        "setpoints_sent": "uint64",
        "timesync_offset_s": "double",
        "timesync_rtt_s": "double",
        "link_capacity_bytes_per_s": "double",
        "link_planned_bytes_per_s": "double",
        "link_bytes_per_s": "double",
        "odometry_rate_hz": "double",
        "rejected_reasons": "sequence<string>",
        "rejected_counts": "sequence<uint64>",
    },
}

# Above 2**63 and not representable in a double: catches a uint64 that is narrowed anywhere.
BIG_U64 = 2**64 - 3


def _header(frame_id: str) -> Header:
    header = Header(frame_id=frame_id)
    header.stamp.sec = 1_700_000_123
    header.stamp.nanosec = 987_654_321
    return header


def _filled() -> list:
    """One message of each type with every field away from its default."""
    return [
        FullState(
            header=_header("world"),
            position=Point(x=1.5, y=-2.25, z=3.0),
            velocity=Vector3(x=0.1, y=-0.2, z=0.3),
            acceleration=Vector3(x=-9.0, y=0.5, z=1e-9),
            orientation=Quaternion(x=0.0, y=0.0, z=0.38268343236508984, w=0.9238795325112867),
            angular_velocity=Vector3(x=3.0, y=-4.0, z=5.0),
            angular_acceleration=Vector3(x=-30.0, y=40.0, z=-50.0),
        ),
        RotorCommand(
            header=_header("base_link"),
            speed_cmd_rad_s=[-1200.0, 850.5, 0.0, 1e3, -1e-3, 42.0, -42.0, 7.0],
            thrust_cmd_n=[-3.1, 2.2, 0.0, 4.5, -0.01, 1.0, -1.0, 0.5],
            bias_n=[0.25, -0.75],
            reversal_locked=[True, False, False, True, False, False, True, False],
            hysteresis_s=0.05,
            saturated=True,
            scale=0.625,
            wrench_achieved=Wrench(force=Vector3(x=1.0, y=2.0, z=3.0), torque=Vector3(x=-0.1, y=0.2, z=-0.3)),
        ),
        RotorState(
            header=_header("base_link"),
            speed_rad_s=[100.0, -200.0, 300.0],
            thrust_n=[0.1, -0.4, 0.9],
            open_loop=[False, True, False],
        ),
        RateLoopStatus(
            header=_header(""),
            ticks=BIG_U64,
            missed_deadlines=17,
            rejected_inputs=2**32 + 5,
            safe_hold=True,
            reason="angular-velocity setpoint stale for 0.12 s (limit 0.1 s)",
            compute_time_s=3.5e-4,
        ),
        FlightComputerStatus(
            header=_header(""),
            connected=True,
            armed=True,
            mode="OFFBOARD",
            battery_voltage_v=15.8,
            link_latency_s=0.012,
            frames_received=BIG_U64,
            frames_bad=3,
            last_status_text="Préflight: ok ✓",  # non-ASCII survives the string encoding
        ),
    ]


@pytest.mark.parametrize("msg_type", list(EXPECTED_FIELDS), ids=lambda t: t.__name__)
def test_fields_and_types_match_the_interface_contract(msg_type) -> None:
    assert msg_type.get_fields_and_field_types() == EXPECTED_FIELDS[msg_type]


@pytest.mark.parametrize("msg", _filled(), ids=lambda m: type(m).__name__)
def test_cdr_round_trip_preserves_every_field(msg) -> None:
    data = serialize_message(msg)
    back = deserialize_message(data, type(msg))
    assert back == msg
    # Equality must be meaningful: a default message differs from the filled one.
    assert type(msg)() != msg
    for name in EXPECTED_FIELDS[type(msg)]:
        assert getattr(back, name) == getattr(msg, name), name


def test_uint64_is_not_narrowed() -> None:
    status = deserialize_message(serialize_message(RateLoopStatus(ticks=BIG_U64)), RateLoopStatus)
    assert status.ticks == BIG_U64


def test_rotor_arrays_keep_length_and_sign() -> None:
    cmd = RotorCommand(speed_cmd_rad_s=[-5.0] * 8, reversal_locked=[True] * 8)
    back = deserialize_message(serialize_message(cmd), RotorCommand)
    assert len(back.speed_cmd_rad_s) == 8 and all(v == -5.0 for v in back.speed_cmd_rad_s)
    assert list(back.reversal_locked) == [True] * 8
    assert len(back.thrust_cmd_n) == 0


_FIELD_LINE = re.compile(r"^\s*[A-Za-z][\w/]*(\[\d*\])?\s+(?P<name>[a-z]\w*)\s*(=.*)?$")


@pytest.mark.parametrize("msg_type", list(EXPECTED_FIELDS), ids=lambda t: t.__name__)
def test_every_field_is_documented_by_a_comment_above_it(msg_type) -> None:
    """The interface documents unit and frame per field: no field line without a comment."""
    lines = (MSG_DIR / f"{msg_type.__name__}.msg").read_text().splitlines()
    seen = []
    for i, line in enumerate(lines):
        match = _FIELD_LINE.match(line)
        if match is None:
            continue
        seen.append(match["name"])
        assert i > 0 and lines[i - 1].lstrip().startswith("#"), f"{match['name']} has no comment"
    assert seen == list(EXPECTED_FIELDS[msg_type])
