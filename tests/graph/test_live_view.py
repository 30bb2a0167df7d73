"""``omni view`` seen by a Foxglove WebSocket client written here from the protocol.

The client is not the server's code: it offers the protocol's subprotocols (``foxglove.sdk.v1``, the
name foxglove-sdk 0.30 speaks, and the older ``foxglove.websocket.v1``), reads the JSON
``serverInfo`` and ``advertise`` operations, subscribes, and decodes the binary ``message data``
frames (opcode 1, uint32 subscription id, uint64 log time, payload) itself -- the CDR payloads with
rclpy, the scene as JSON -- and checks them against what a publisher in this test sent.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from child_process import interrupt_and_wait

from omni_bringup import live_view

REPO = Path(__file__).resolve().parents[2]
OMNI = REPO / ".venv" / "bin" / "omni"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA_OPCODE = 0x01


def test_arrows_follow_the_normal_scaled_by_thrust_and_coloured_by_sign():
    positions = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    arrows = live_view.thrust_arrows(positions, normals, [3.0, -1.5], f_max_N=6.0)
    for arrow, n, f in zip(arrows, normals, (3.0, -1.5)):
        q = arrow["pose"]["orientation"]
        # +x rotated by q: the arrow's direction
        x, y, z, w = q["x"], q["y"], q["z"], q["w"]
        direction = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
        assert np.allclose(direction, np.sign(f) * n, atol=1e-9)
        total = arrow["shaft_length"] + arrow["head_length"]
        assert total == pytest.approx(live_view.ARROW_LENGTH_AT_F_MAX_M * abs(f) / 6.0)
    assert arrows[0]["color"] == live_view.FORWARD_COLOUR and arrows[1]["color"] == live_view.REVERSED_COLOUR


async def _client(port: int, wanted: list[str], count: int, timeout_s: float) -> tuple[dict, dict[str, list]]:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict] = {}
        received: dict[str, list] = {topic: [] for topic in wanted}
        by_subscription: dict[int, str] = {}
        info = {}
        deadline = time.monotonic() + timeout_s
        subscribed = False
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                continue
            except websockets.exceptions.ConnectionClosed:
                break  # the server stopped (its flight ended): what came is what is checked
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    info = op
                elif op["op"] == "advertise":
                    for channel in op["channels"]:
                        channels[channel["topic"]] = channel
                if not subscribed and all(t in channels for t in wanted):
                    subs = [{"id": k + 1, "channelId": channels[t]["id"]} for k, t in enumerate(wanted)]
                    by_subscription = {s["id"]: t for s, t in zip(subs, wanted)}
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    subscribed = True
            elif frame and frame[0] == MESSAGE_DATA_OPCODE:
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                received[by_subscription[subscription]].append((log_time, frame[13:]))
                if all(len(v) >= count for v in received.values()):
                    break
        return {"info": info, "channels": channels}, received


@pytest.mark.graph
def test_a_protocol_client_receives_decodes_and_checks_the_live_graph():
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    from omni_ros import topics
    from omni_bringup.graph import free_domain_id
    from omni_msgs.msg import RotorCommand

    domain = free_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    server = subprocess.Popen([str(OMNI), "view", "--port", "0", "--duration", "60"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("live_view_test_publisher", namespace="/omni", context=context)
    stop = threading.Event()
    thrust = np.array([2.0, -1.0, 2.0, -1.0, 2.0, -1.0, 2.0, -1.0])
    try:
        line = server.stdout.readline()
        assert "ws://" in line, line + server.stderr.read() if server.poll() is not None else line
        port = int(line.split("ws://")[1].split()[0].rsplit(":", 1)[1])
        odom_pub = node.create_publisher(Odometry, "state/odometry", topics.qos("state/odometry", lockstep=False))
        cmd_pub = node.create_publisher(RotorCommand, "rotor/command", topics.qos("rotor/command", lockstep=False))

        def publish() -> None:
            k = 0
            while not stop.is_set():
                odom = Odometry()
                odom.header.stamp.sec, odom.header.frame_id = k, "world"
                odom.pose.pose.position.x, odom.pose.pose.position.z = 0.01 * k, 1.0
                odom.pose.pose.orientation.w = 1.0
                odom_pub.publish(odom)
                cmd = RotorCommand()
                cmd.header.stamp.sec = k
                cmd.thrust_cmd_n = thrust.tolist()
                cmd.speed_cmd_rad_s = (np.sign(thrust) * 500.0).tolist()
                cmd_pub.publish(cmd)
                k += 1
                time.sleep(0.02)

        publisher = threading.Thread(target=publish, daemon=True)
        publisher.start()
        wanted = ["/omni/state/odometry", live_view.SCENE_CHANNEL]
        meta, received = asyncio.run(_client(port, wanted, count=5, timeout_s=40.0))
    finally:
        stop.set()
        interrupt_and_wait(server)
        node.destroy_node()
        rclpy.shutdown(context=context)
    odometry = meta["channels"]["/omni/state/odometry"]
    assert odometry["encoding"] == "cdr" and odometry["schemaName"] == "nav_msgs/msg/Odometry"
    assert odometry["schemaEncoding"] == "ros2msg" and "geometry_msgs/PoseWithCovariance" in odometry["schema"]
    assert {"/tf", "/tf_static", "/omni/rotor/command", "/omni/reference/setpoint"} <= set(meta["channels"])
    decoded = [deserialize_message(payload, Odometry) for _, payload in received["/omni/state/odometry"]]
    assert len(decoded) >= 5
    for msg in decoded:
        assert msg.pose.pose.position.x == pytest.approx(0.01 * msg.header.stamp.sec)
        assert msg.pose.pose.position.z == 1.0
    scene = meta["channels"][live_view.SCENE_CHANNEL]
    assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "json"
    update = json.loads(received[live_view.SCENE_CHANNEL][-1][1])
    vehicle = next(e for e in update["entities"] if e["id"] == "vehicle")
    assert vehicle["frame_id"] == "base_link" and len(vehicle["arrows"]) == 8
    lengths = [a["shaft_length"] + a["head_length"] for a in vehicle["arrows"]]
    assert lengths[0] == pytest.approx(2 * lengths[1])  # |2 N| vs |-1 N|
    assert [a["color"]["b"] > a["color"]["r"] for a in vehicle["arrows"]] == [f > 0 for f in thrust]
    flown = next(e for e in update["entities"] if e["id"] == "flown_path")["lines"][0]["points"]
    assert len(flown) >= 2 and all(p["z"] == 1.0 for p in flown)


def test_the_shipped_layout_reads_topics_and_fields_the_graph_publishes():
    """Every message path of docs/foxglove_layout.json names a topic of the graph (or the live scene) and a
    field its type has, so the layout opens a bag of `omni fly` (and `omni demo`) as well as the live view."""
    import re

    from omni_ros import topics

    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in layout["configById"].values() if "topicPath" in c]
    scene_topics = [t for c in layout["configById"].values() for t in c.get("topics", {})]
    assert set(scene_topics) <= {live_view.SCENE_CHANNEL, "/tf", "/tf_static"}
    assert len(paths) > 10
    for path in paths:
        topic, _, fields = path.partition(".")
        name = topic.removeprefix(topics.DEFAULT_NAMESPACE + "/")
        assert name in topics.TOPICS, path
        msg = topics.msg_class(topics.topic(name).msg_type)()
        for part in filter(None, fields.split(".")):
            attr, index = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", part).groups()
            msg = getattr(msg, attr)  # AttributeError: the type has no such field
            if index is not None:
                msg = 0.0  # an array element: the field exists (its length is the vehicle's)


@pytest.mark.graph
def test_omni_fly_foxglove_serves_the_flight_and_stops_with_it():
    """``omni fly hover --foxglove PORT``: a protocol client gets the flight's own odometry and scene
    while it flies, and the server process ends with the flight."""
    import socket

    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    with socket.socket() as probe:  # a port free now (the view binds it a moment later)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # 20 s simulated (several seconds of wall time at the lockstep's pace): the client connects and
    # collects while it flies.
    fly = subprocess.Popen([str(OMNI), "fly", "hover", "--duration", "20", "--json", "--foxglove", str(port)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wanted = ["/omni/state/odometry", live_view.SCENE_CHANNEL]
        meta, received = asyncio.run(_retrying_client(port, wanted, count=5, timeout_s=90.0))
        out, err = fly.communicate(timeout=300)
    finally:
        if fly.poll() is None:
            interrupt_and_wait(fly)
    assert fly.returncode == 0, err[-2000:]
    summary = json.loads(out)
    assert summary["foxglove_exit"] == 0 and summary["flight_ok"]
    states = [deserialize_message(payload, Odometry) for _, payload in received["/omni/state/odometry"]]
    assert len(states) >= 5 and all(abs(s.pose.pose.position.z - 1.0) < 0.1 for s in states)  # hover at 1 m
    assert len(received[live_view.SCENE_CHANNEL]) >= 5
    assert {"/tf", "/omni/rotor/command"} <= set(meta["channels"])


async def _retrying_client(port: int, wanted: list[str], count: int, timeout_s: float):
    """``_client`` once the server listens (it starts with the graph)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await _client(port, wanted, count, max(1.0, deadline - time.monotonic()))
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
