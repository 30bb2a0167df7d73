"""Every executor and process layout offered flies the same lockstep data; --rerun stays exact composed.

The reference is the default graph (rclpy's EventsExecutor, one process per node).  The
SingleThreadedExecutor (OMNI_EXECUTOR=single) and the composed layout (``--compose
onboard,offboard``: plant + rate_loop in one process, the four offboard nodes in another, each
on one executor) must publish, stamp for stamp, the same values on every graph topic: lockstep
makes every computation depend on message stamps only, never on which process or executor
delivered a message first.  Compared by value (CDR padding bytes are not initialised).
"""

from __future__ import annotations

import time

import pytest

from omni_bringup import bag
from omni_ros import convert, topics
from omni_bringup.cmd_fly import fly

pytestmark = pytest.mark.graph

FIGURE8_S = 2.4  # the start of figure8: at rest, then the ramp into the first loop
COMPOSED = ("onboard", "offboard")


def _values(msg):
    if hasattr(msg, "get_fields_and_field_types"):
        return tuple(_values(getattr(msg, f)) for f in msg.get_fields_and_field_types())
    if hasattr(msg, "tolist"):
        return tuple(msg.tolist())
    if isinstance(msg, (list, tuple)):
        return tuple(_values(x) for x in msg)
    return msg


def _by_stamp(messages, name):
    out = {}
    for m in messages.get(name, []):
        stamp = convert.time_ns(m.clock if name == "/clock" else m.header.stamp)
        out.setdefault(stamp, _values(m))
    return out


@pytest.fixture(scope="module")
def reference():
    s = fly("figure8", duration_s=FIGURE8_S, keep=topics.RECORDED, timeout_s=200)
    assert s["executor"] == "events" and s["compose"] == []
    return s


@pytest.mark.parametrize("executor,compose", [("single", ()), ("events", COMPOSED), ("single", COMPOSED)],
                         ids=["single-separate", "events-composed", "single-composed"])
def test_every_executor_and_layout_publishes_the_reference_data(reference, executor, compose):
    s = fly("figure8", duration_s=FIGURE8_S, keep=topics.RECORDED, timeout_s=200, executor=executor,
            compose=compose)
    assert s["node_exits"] is None, s["node_exits"]
    assert s["executor"] == executor and s["compose"] == list(compose)
    end_ns = int((FIGURE8_S - 0.05) * 1e9)
    for name in topics.RECORDED:
        ra, rb = _by_stamp(reference["_messages"], name), _by_stamp(s["_messages"], name)
        common = [t for t in ra if t in rb and t <= end_ns]
        expected = topics.topic(name).rate_hz * (FIGURE8_S - 0.05)
        assert len(common) >= 0.95 * expected, (name, len(common), expected, len(ra), len(rb), sorted(ra)[:2], sorted(rb)[:2])
        if name == "rate_loop/status":  # compute_time_s is wall-clock time: not part of the comparison
            continue
        differing = [t * 1e-9 for t in common if ra[t] != rb[t]]
        assert not differing, f"{name}: {len(differing)} of {len(common)} differ, first at {differing[0]:.3f} s"


def test_rerun_reproduces_a_composed_lockstep_flight_exactly(tmp_path):
    from omni_bringup.cmd_demo import graph_flight
    from omni_bringup.cmd_replay import rerun_node

    def record(out):
        return graph_flight(out, "hover-attitudes", "paper", timeout_s=200.0, duration_s=2.0, quiet=True,
                            compose="onboard,offboard")

    facts = record(tmp_path)
    missing = [t for t in ("/omni/cmd/thrust", "/omni/cmd/angular_velocity", "/omni/imu", "/omni/rotor/command")
               if t not in bag.bag_summary(tmp_path / "bag")]
    if missing:
        # Now and then the recorder never discovers the offboard process's writers (seen twice in ~10 suite
        # runs; the flight itself is whole): that is a recording fault, not what this test is about, so
        # it says so and records once more -- a second incomplete bag fails below.
        print(f"recorder missed {missing}; recording again")
        tmp_path = tmp_path / "again"
        tmp_path.mkdir()
        facts = record(tmp_path)
    assert facts["recorder_exit"] == 0
    assert facts["processes"] == {"onboard": ["plant", "rate_loop"],
                                  "offboard": ["mocap_bridge", "trajectory", "position_controller",
                                               "attitude_controller"]}
    assert bag.bag_summary(tmp_path / "bag")["/omni/rotor/command"]["count"] >= 900
    # The lockstep bag starts on the day it was recorded, not on 1 January 1970: its log time is
    # simulation time plus the offset its metadata names.
    import yaml

    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    offset_ns = int(info["custom_data"]["sim_time_log_offset_ns"])
    assert abs(offset_ns * 1e-9 - time.time()) < 600 and offset_ns % 1_000_000_000 == 0
    assert info["starting_time"]["nanoseconds_since_epoch"] >= offset_ns
    clocks = [(m.log_time_ns, m.data) for m in bag.iter_raw_publish_order(tmp_path / "bag", ["/clock"])]
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    last_log, last_data = clocks[-1]
    clock = deserialize_message(last_data, Clock).clock
    # Logged on the recorder's sim clock when it arrived: within a few clock periods of its own value
    # (the recorder's time source may take the same /clock message after or before the recording).
    assert -50_000_000 <= (last_log - offset_ns) - (clock.sec * 1_000_000_000 + clock.nanosec) < 200_000_000
    for node in ("plant", "rate_loop", "position_controller"):
        result = rerun_node(tmp_path / "bag", node, None, None, [])
        for topic, c in result["outputs"].items():
            assert c["stamps_compared"] > 0, (node, topic, c)
            assert c["messages_differing"] == 0 and c["max_abs_diff"] == 0.0, (node, topic, c)
        assert result["identical"], result
