"""``omni launch|fly --link mavlink``: the bridge gets ``--params`` files and ``-p mavlink_bridge.X=V`` like every node."""

import argparse
import os
import subprocess
import sys

import pytest
import yaml

from omni_bringup import mavlink_launch as launch


def _link_args(*argv: str) -> argparse.Namespace:
    from omni_bringup import cmd_launch

    parser = argparse.ArgumentParser()
    cmd_launch.add_arguments(parser)
    return parser.parse_args(list(argv))


def _files(argv: list[str]) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == "--params-file"]


def test_params_files_and_bridge_sets_reach_the_bridge_process(tmp_path):
    mine = tmp_path / "my.yaml"
    mine.write_text("mavlink_bridge:\n  ros__parameters:\n    mavlink:\n      heartbeat_rate_hz: 2.0\n")
    args = _link_args("--link", "mavlink", "--fc-url", "serial:/dev/ttyUSB0:57600", "--params", str(mine),
                      "-p", "mavlink_bridge.mavlink.odometry_rate_hz=5", "-p", "mavlink_bridge.link.lock_address=false")
    (bridge,) = launch.processes(args)
    files = _files(bridge.argv)
    assert files[0] == str(mine)  # the operator's files, in order, then the -p values last (they win)
    doc = yaml.safe_load(open(files[-1]))
    assert doc == {"/**/mavlink_bridge": {"ros__parameters": {"mavlink": {"odometry_rate_hz": 5},
                                                             "link": {"lock_address": False}}}}
    # A real flight computer: no start-up intent; the operator asks (omni fc offboard).
    assert not any("auto_offboard" in a for a in bridge.argv)
    sim = launch.processes(_link_args("--link", "mavlink"))
    assert "mavlink.auto_offboard:=true" in sim[-1].argv
    # Without --params the shipped files reach the bridge (vehicle.* for its thrust scale).
    (plain,) = launch.processes(_link_args("--link", "mavlink", "--fc-url", "udpout:127.0.0.1:14540"))
    assert any(f.endswith("vehicle.yaml") for f in _files(plain.argv))


def test_a_bridge_set_is_read_by_the_node(tmp_path):
    """The -p values arrive: a 100 Hz setpoint stream on a 5760 B/s radio is refused by the node, by number."""
    args = _link_args("--link", "mavlink", "--fc-url", "udpout:127.0.0.1:14999",
                      "-p", "mavlink_bridge.mavlink.setpoint_rate_hz=100.0",
                      "-p", "mavlink_bridge.link.bandwidth_Bps=5760.0")
    (bridge,) = launch.processes(args)
    env = dict(os.environ, ROS_DOMAIN_ID="198")
    r = subprocess.run(bridge.argv, capture_output=True, text=True, timeout=90, env=env)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "setpoints 100 Hz x 63 B" in r.stderr and "5760 B/s" in r.stderr, r.stderr


def test_a_set_for_a_node_that_is_not_in_link_mode_is_still_refused():
    args = _link_args("--link", "mavlink", "-p", "plant.dt_s=0.001")
    with pytest.raises(ValueError, match="node 'plant' does not run in link mode.*mavlink_bridge"):
        launch.run(args, duration_s=0.1, output=None)
