"""Shared by the mocap_bridge node tests: run the node with a source, collect its state/odometry.

The node runs as its own process (``python -m omni_mocap_bridge.node``) in a ROS domain reserved
for this test process (omni_bringup.graph.free_domain_id: other engineers' graphs run on this
machine too); a probe node in this process subscribes to ``/omni/state/odometry``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path


def odometry_from_mocap_node(parameters: list[str], count: int = 100, timeout_s: float = 20.0):
    """``count`` Odometry messages from mocap_bridge run with ``-p`` ``parameters`` (fewer on timeout).

    Returns (messages, the node's output).  The node is stopped with SIGTERM before returning;
    its exit status is checked here (0 or -15), its output named if it died early.
    """
    import rclpy
    from nav_msgs.msg import Odometry

    from omni_bringup.graph import free_domain_id

    domain = str(free_domain_id())
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), ROS_DOMAIN_ID=domain,
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    args = [sys.executable, "-m", "omni_mocap_bridge.node", "--ros-args", "-r", "__ns:=/omni"]
    for parameter in parameters:
        args += ["-p", parameter]
    node_proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    old = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = domain
    rclpy.init()
    probe = rclpy.create_node("probe", namespace="/omni")
    got = []
    probe.create_subscription(Odometry, "state/odometry", got.append, 10)
    out = ""
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and len(got) < count and node_proc.poll() is None:
            rclpy.spin_once(probe, timeout_sec=0.05)
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        if old is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = old
        if node_proc.poll() is None:
            node_proc.terminate()
        try:
            out, _ = node_proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            node_proc.kill()
            out, _ = node_proc.communicate()
    assert len(got) >= count, f"{len(got)} of {count} odometry messages; node output: {out[-2000:]}"
    assert node_proc.returncode in (0, -15), out[-2000:]
    return got, out
