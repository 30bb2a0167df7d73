"""`omni launch|fly --link {topics,mavlink} [--fc-url URL]`: argument checks, how link-mode values reach
the nodes (the Graph's per-node params file, loaded last), and the trajectory node's wall-time start
(``start_mode node_start``, used with an external flight computer where there is no /clock).

No flight here (fast); the flights through the link are in test_mavlink_graph.py.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pytest
import yaml

from omni_bringup import cli
from omni_ros import topics
from omni_bringup.graph import Graph, free_domain_id
from omni_bringup import mavlink_launch as launch


def _omni(capsys, *argv: str) -> tuple[int, str]:
    code = cli.main(list(argv))
    return code, capsys.readouterr().err


def test_unknown_link_is_refused_naming_it_and_the_valid_ones(capsys):
    code, err = _omni(capsys, "launch", "--link", "radio")
    assert code == 2 and "'radio'" in err and "topics, mavlink" in err, err


@pytest.mark.parametrize("url, says", [
    ("tcp:127.0.0.1:5760", "unknown scheme; expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE[:BAUD]"),
    ("udpout:127.0.0.1:http", "port 'http' is not an integer"),
    ("serial:/dev/ttyUSB0:fast", "baud rate 'fast' is not an integer"),
])
def test_bad_flight_computer_url_is_refused_before_anything_starts(capsys, url, says):
    t0 = time.monotonic()
    code, err = _omni(capsys, "launch", "--link", "mavlink", "--fc-url", url)
    assert code == 2 and url in err and says in err, err
    assert time.monotonic() - t0 < 5.0  # refused up front, no process started


def test_fc_url_without_link_mavlink_and_a_node_not_in_link_mode_are_refused(capsys):
    code, err = _omni(capsys, "launch", "--fc-url", "udpout:127.0.0.1:14540")
    assert code == 2 and "--link mavlink" in err, err
    code, err = _omni(capsys, "launch", "--link", "mavlink", "--fc-url", "udpout:127.0.0.1:14540",
                      "-p", "rate_loop.tau_omega_s=0.05")
    assert code == 2 and "'rate_loop'" in err and "mocap_bridge" in err, err
    code, err = _omni(capsys, "fly", "hover", "--link", "mavlink", "--rate-factor", "2")
    assert code == 2 and "--rate-factor 2" in err, err


def _link_args(*argv: str) -> argparse.Namespace:
    from omni_bringup import cmd_launch

    parser = argparse.ArgumentParser()
    cmd_launch.add_arguments(parser)
    return parser.parse_args(list(argv))


def _node_file(graph: Graph, node: str) -> dict:
    """What the node loads last (the Graph's per-node overrides file), as a flat {name: value}."""
    argv = graph.processes[node].argv
    doc = yaml.safe_load(Path(argv[len(argv) - 1]).read_text())
    assert list(doc) == [f"/**/{node}"]
    return doc[f"/**/{node}"]["ros__parameters"]


def _graph(args: argparse.Namespace) -> Graph:
    opts = launch.graph_options(args)
    return Graph(namespace=args.namespace, scenario=args.scenario, profile="paper", output=None,
                 domain_id=free_domain_id(), **opts)


def test_link_mode_values_reach_the_nodes_through_the_file_loaded_last():
    """A bare -p loses to /**/node sections of control.yaml in rcl; the per-node file wins (loaded last)."""
    args = _link_args("--link", "mavlink", "--scenario", "figure8", "--start-delay", "6")
    g = _graph(args)
    assert sorted(g.processes) == sorted(launch.OFFBOARD_NODES)  # plant and rate_loop live in fc_endpoint
    for node in launch.OFFBOARD_NODES:
        argv = g.processes[node].argv
        files = [argv[i + 1] for i, a in enumerate(argv) if a == "--params-file"]
        assert Path(files[-1]).parent != Path(files[0]).parent  # the overrides file comes after the shipped ones
        assert "-p" not in argv
        values = _node_file(g, node)
        # In sim lockstep by default: fc_endpoint's /clock paces the nodes, which wait for their inputs.
        assert values["time_mode"] == "lockstep" and values["use_sim_time"] is True
    wall = _graph(_link_args("--link", "mavlink", "--scenario", "figure8", "--wall-clock"))
    assert all(_node_file(wall, n)["time_mode"] == "realtime" for n in launch.OFFBOARD_NODES)
    traj = _node_file(g, "trajectory")
    assert traj["scenario"] == "figure8" and traj["start_time_s"] == 6.0 and "start_mode" not in traj
    # Pose capture to command on board = the paper's 39 ms: 10 ms mocap + 29 ms link; the observer
    # predicts over the link part.
    assert _node_file(g, "mocap_bridge")["observer.prediction_horizon_s"] == pytest.approx(0.029)
    # On wall time over a 57600 baud radio a setpoint also spends its airtime on the link (51 bytes at
    # 5760 B/s): the observer predicts over that too; in lockstep the FC applies it 29 ms after its tick.
    radio = ("--link", "mavlink", "--scenario", "figure8", "--link-baud", "57600")
    airtime = launch.setpoint_airtime_s(_link_args(*radio))
    assert 0.007 < airtime < 0.011
    assert _node_file(_graph(_link_args(*radio, "--wall-clock")), "mocap_bridge")[
        "observer.prediction_horizon_s"] == pytest.approx(0.029 + airtime)
    assert _node_file(_graph(_link_args(*radio)), "mocap_bridge")["observer.prediction_horizon_s"] == pytest.approx(
        0.029)


def test_lockstep_link_processes_carry_the_latency_in_sim_time_not_in_the_emulator():
    args = _link_args("--link", "mavlink", "--scenario", "figure8", "--link-loss", "0.01")
    assert launch.lockstep(args) and launch.start_delay(args) == 3.0
    fc, emu, bridge = launch.processes(args)
    i = fc.argv.index("--command-delay")
    assert "--lockstep" in fc.argv and float(fc.argv[i + 1]) == pytest.approx(0.029)  # 39 ms - 10 ms mocap
    assert fc.argv[fc.argv.index("--wait-for-nodes") + 1] == launch.MONITOR_NODE
    assert float(emu.argv[emu.argv.index("--latency") + 1]) == 0.0  # applied by the FC in sim time
    assert float(emu.argv[emu.argv.index("--loss") + 1]) == 0.01
    assert "mavlink.setpoint_time:=stamp" in bridge.argv
    wall = _link_args("--link", "mavlink", "--wall-clock")
    fc, emu, bridge = launch.processes(wall)
    assert "--lockstep" not in fc.argv and float(emu.argv[emu.argv.index("--latency") + 1]) == pytest.approx(0.029)
    assert not any("setpoint_time" in a for a in bridge.argv) and launch.start_delay(wall) == 8.0
    assert not launch.lockstep(_link_args("--link", "mavlink", "--rate-factor", "0.5"))


def test_lockstep_is_refused_with_a_real_flight_computer_or_a_rate_factor(capsys):
    code, err = _omni(capsys, "launch", "--link", "mavlink", "--lockstep", "--fc-url", "udpout:127.0.0.1:14540")
    assert code == 2 and "--lockstep" in err and "wall time" in err, err
    code, err = _omni(capsys, "fly", "hover", "--link", "mavlink", "--lockstep", "--rate-factor", "0.5")
    assert code == 2 and "--rate-factor 0.5" in err, err


def test_with_an_external_flight_computer_the_graph_runs_on_wall_time_and_starts_at_node_start():
    args = _link_args("--link", "mavlink", "--fc-url", "udpout:127.0.0.1:14580", "--scenario", "hover",
                      "--start-delay", "3")
    g = _graph(args)
    for node in launch.OFFBOARD_NODES:
        assert _node_file(g, node)["use_sim_time"] is False
    traj = _node_file(g, "trajectory")
    assert traj["start_mode"] == "node_start" and traj["start_time_s"] == 3.0
    procs = launch.processes(args)
    assert [p.name for p in procs] == ["mavlink_bridge"]
    assert "link.url:=udpout:127.0.0.1:14580" in procs[0].argv


def test_link_topics_are_in_the_one_table_and_in_docs():
    assert set(topics.LINK_TOPICS) == {"fc/status", "fc/imu", "fc/battery", "fc/status_text", "fc/esc"}
    assert topics.topic("fc/status").msg_type == "omni_msgs/msg/FlightComputerStatus"
    assert not set(topics.LINK_TOPICS) & set(topics.RECORDED)  # a topics flight does not expect them
    with pytest.raises(ValueError, match="fc/esc"):
        topics.topic("fc/nope")
    doc = (Path(__file__).resolve().parents[2] / "docs" / "topics.md").read_text()
    for row in topics.markdown_table().splitlines():
        assert row in doc, f"docs/topics.md is stale: {row[:60]}"


# -- trajectory node: wall-time start ------------------------------------------------------------
def _trajectory_node(*params: str):
    import rclpy

    from omni_position_ctrl.trajectory_node import TrajectoryNode

    args = ["test", "--ros-args", "-p", "use_sim_time:=false", "-p", "time_mode:=realtime"]
    for p in params:
        args += ["-p", p]
    rclpy.init(args=args, domain_id=free_domain_id())
    return TrajectoryNode()


def test_trajectory_starts_at_node_start_on_wall_time():
    import rclpy

    import numpy as np

    from omni_ros import convert
    from omni_position_ctrl.trajectory import make_scenario

    node = _trajectory_node("scenario:=figure8", "start_mode:=node_start", "start_time_s:=0.3")
    got = []
    try:
        sub = rclpy.create_node("listener")
        sub.create_subscription(topics.msg_class(topics.topic("reference/setpoint").msg_type),
                                "reference/setpoint", got.append, topics.qos("reference/setpoint", False))
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        executor.add_node(sub)
        t_wall = time.time()
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        origin = node._origin_s
        assert origin is not None and abs(origin - t_wall) < 1.0, (origin, t_wall)  # epoch s: wall time
        trajectory = make_scenario("figure8")
        stamps = [convert.time_s(m.header.stamp) for m in got]
        assert len(got) >= 50 and min(stamps) > 1e9  # 50 Hz on the wall clock
        assert np.all(np.diff(stamps) > 0.019)
        for m, stamp in zip(got, stamps):
            t = min(max(stamp - origin - 0.3, 0.0), trajectory.duration_s)
            expected = trajectory.sample(t).position_m
            actual = np.array([m.position.x, m.position.y, m.position.z])
            # 1 um: float epoch stamps carry ~0.2 us, at most 0.5 m/s along the figure.
            assert np.allclose(actual, expected, atol=1e-6), (stamp - origin, actual, expected)
        assert max(stamps) - origin > 2.0  # well into the figure (it leaves its start after ~1.2 s)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_trajectory_start_time_accepts_epoch_seconds():
    import rclpy

    start = time.time() + 5.0
    node = _trajectory_node("scenario:=hover", f"start_time_s:={start!r}")
    try:
        assert node.settings.start_time_s == pytest.approx(start)
        assert node.start_mode == "clock"
        d = node.describe_parameter("start_time_s")
        assert d.floating_point_range[0].to_value >= 4e9
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
