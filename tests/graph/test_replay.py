"""omni replay: republishing keeps every message byte for byte; --rerun reproduces a lockstep flight exactly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omni_bringup import bag

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable


def test_compare_reports_field_differences():
    from geometry_msgs.msg import Vector3Stamped

    from omni_bringup.cmd_replay import compare

    def msg(t, x):
        m = Vector3Stamped()
        m.header.stamp.sec, m.header.stamp.nanosec = t, 0
        m.vector.x = x
        return m

    same = compare([msg(1, 0.5), msg(2, 1.0)], [msg(1, 0.5), msg(2, 1.0)])
    assert same["messages_differing"] == 0 and same["max_abs_diff"] == 0.0 and same["stamps_compared"] == 2
    diff = compare([msg(1, 0.5), msg(2, 1.0), msg(3, 0.0)], [msg(1, 0.5), msg(2, 1.25)])
    assert diff["messages_differing"] == 1 and diff["max_abs_diff"] == 0.25
    assert diff["worst_field"] == "vector.x" and diff["only_recorded"] == 1
    # A re-run that goes on after the recording stopped is not a difference.
    longer = compare([msg(1, 0.5), msg(2, 1.0)], [msg(1, 0.5), msg(2, 1.0), msg(3, 2.0)])
    assert longer["only_rerun"] == 0 and longer["rerun_after_recording_end"] == 1
    early = compare([msg(2, 1.0), msg(3, 2.0)], [msg(1, 0.5), msg(2, 1.0), msg(3, 2.0)])
    assert early["only_rerun"] == 1


def _env():
    from omni_bringup.graph import free_domain_id

    # A domain reserved machine-wide (before: 100 + pid % 20, which another engineer's run of this
    # test, or a graph's random draw, could share): a stranger's /replay_test/pose in the bag fails it.
    return dict(os.environ, PYTHONPATH=str(REPO), ROS_DOMAIN_ID=str(free_domain_id()),
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


@pytest.mark.graph
def test_replay_then_record_gives_the_same_messages(tmp_path):
    """Record what `omni replay --rate 2` publishes: same bytes, same order, half the time span."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message

    src = tmp_path / "src"
    payloads = []
    with bag.BagWriter(src) as w:
        w.add_topic("/replay_test/pose", "geometry_msgs/msg/PoseStamped")
        for i in range(200):
            m = PoseStamped()
            m.pose.position.x = float(i)
            payloads.append(serialize_message(m))
            w.write("/replay_test/pose", payloads[-1], 1_000_000_000 + i * 10_000_000)  # 100 Hz, 1.99 s
    env = _env()
    out = tmp_path / "again"
    rec = subprocess.Popen([PY, "-m", "omni_bringup.cli", "record", str(out), "/replay_test/pose"], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(3.0)  # recorder up (interpreter start, discovery)
        play = subprocess.run([PY, "-m", "omni_bringup.cli", "replay", str(src), "--rate", "2", "--wait", "30"],
                              env=env, capture_output=True, text=True, timeout=60)
        assert play.returncode == 0, play.stderr
        assert "republished 200 messages" in play.stdout
        time.sleep(1.0)
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=20)
    got = list(bag.iter_raw(out))
    assert [m.data for m in got] == payloads
    span_s = (got[-1].log_time_ns - got[0].log_time_ns) * 1e-9
    assert 0.9 < span_s < 1.8, span_s  # 1.99 s of bag time at rate 2 (plus the machine's stalls)


def _check_tf_in_the_bag(path):
    """/tf holds the estimate (world -> base_link, equal to state/odometry) and the ground truth as a frame
    of its own, each at 50 Hz; /tf_static the eight rotor frames."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from tf2_msgs.msg import TFMessage

    def stamp(s):
        return s.sec * 1_000_000_000 + s.nanosec

    frames: dict[str, dict[int, object]] = {}
    for m in bag.iter_raw(path, ["/tf"]):
        for t in deserialize_message(m.data, TFMessage).transforms:
            assert t.header.frame_id == "world"
            frames.setdefault(t.child_frame_id, {})[stamp(t.header.stamp)] = t.transform
    assert set(frames) == {"base_link", "base_link_truth"}
    assert all(len(v) >= 0.8 * 50 * 2.0 for v in frames.values()), {k: len(v) for k, v in frames.items()}
    odometry = {stamp(o.header.stamp): o.pose.pose for o in
                (deserialize_message(m.data, Odometry) for m in bag.iter_raw(path, ["/omni/state/odometry"]))}
    matched = [s for s in frames["base_link"] if s in odometry]
    assert len(matched) >= 0.9 * len(frames["base_link"])
    for s in matched:
        t, p = frames["base_link"][s], odometry[s]
        assert (t.translation.x, t.translation.y, t.translation.z) == (p.position.x, p.position.y, p.position.z)
        assert (t.rotation.w, t.rotation.x) == (p.orientation.w, p.orientation.x)
    static = [deserialize_message(m.data, TFMessage) for m in bag.iter_raw(path, ["/tf_static"])]
    assert static and sorted(t.child_frame_id for t in static[-1].transforms) == sorted(f"rotor_{i}" for i in range(1, 9))


@pytest.mark.graph
def test_rerun_reproduces_lockstep_outputs_exactly(tmp_path):
    """Fly 2 s of hover-attitudes in lockstep, then re-run every node of the graph on the bag: zero difference."""
    from omni_bringup.cmd_demo import graph_flight
    from omni_bringup.cmd_replay import rerun_node

    facts = graph_flight(tmp_path, "hover-attitudes", "paper", timeout_s=150.0, duration_s=2.0, quiet=True)
    assert facts["recorder_exit"] == 0
    summary = bag.bag_summary(tmp_path / "bag")
    assert summary["/omni/rotor/command"]["count"] >= 900
    _check_tf_in_the_bag(tmp_path / "bag")
    # omni plot on the same bag: the RMSE from the recorded reference stream agrees with the one
    # from the scenario's exact reference (cmd_fly.flight_metrics), and the figure is written.
    from rclpy.serialization import deserialize_message
    from nav_msgs.msg import Odometry

    from omni_bringup.cmd_fly import flight_metrics
    from omni_bringup.report import report

    metrics = report(tmp_path / "bag", tmp_path / "report.png")
    truth = [deserialize_message(m.data, Odometry) for m in bag.iter_raw(tmp_path / "bag", ["/omni/sim/ground_truth"])]
    exact = flight_metrics(truth, "hover-attitudes")
    assert (tmp_path / "report.png").stat().st_size > 20_000
    assert 0 < metrics["rmse_position_m"] < 0.05 and 0 < metrics["rmse_attitude_rad"] < 0.1
    assert abs(metrics["rmse_position_m"] - exact["rmse_position_m"]) <= 0.1 * exact["rmse_position_m"] + 1e-4
    assert abs(metrics["rmse_attitude_rad"] - exact["rmse_attitude_rad"]) <= 0.1 * exact["rmse_attitude_rad"] + 1e-4
    for node in ("plant", "trajectory", "mocap_bridge", "position_controller", "attitude_controller", "rate_loop"):
        result = rerun_node(tmp_path / "bag", node, None, None, [])
        for topic, c in result["outputs"].items():
            assert c["stamps_compared"] > 0, (node, topic, c)
            assert c["messages_differing"] == 0 and c["max_abs_diff"] == 0.0, (node, topic, c)
            assert c["only_recorded"] == 0 and c["only_rerun"] == 0, (node, topic, c)
        assert result["identical"], result
        assert result["input_gaps"] == {}, (node, result["input_gaps"])   # a lockstep bag lacks no input


def test_input_gaps_name_the_stamps_a_bag_lacks_at_each_topics_nominal_rate():
    """What a rerun reports when the recording lacks a message: a 50 Hz command with its 40 ms stamp
    missing, against a 500 Hz imu at its rate; a topic the graph does not know is not judged."""
    from omni_bringup.cmd_replay import input_gaps

    ms = 1_000_000
    gaps = input_gaps({"/omni/cmd/thrust": [0, 20 * ms, 60 * ms, 80 * ms], "/omni/imu": [0, 2 * ms, 4 * ms],
                       "/omni/other": [0, 900 * ms]}, "/omni")
    assert list(gaps) == ["/omni/cmd/thrust"] and gaps["/omni/cmd/thrust"] == [[pytest.approx(0.02), pytest.approx(0.06)]]
