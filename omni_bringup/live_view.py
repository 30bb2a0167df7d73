"""``omni view``: the running graph, live in Foxglove, over the Foxglove WebSocket protocol (foxglove-sdk).

One process beside the graph (like ``foxglove_bridge``): it subscribes to the graph's topics and

* forwards each message as it came (CDR bytes, schema = the ``ros2msg`` text rosbag2 stores), so
  Foxglove decodes and plots every field: errors, thrust commands, biases, rate-loop health;
* forwards ``/tf`` and ``/tf_static`` (world -> base_link, the ground truth, the rotor frames);
* draws a 3-D scene on ``viz/scene`` (``foxglove.SceneUpdate``, JSON): the body, one arrow per
  rotor along its disk normal, length proportional to the commanded thrust and coloured by its
  sign (blue: along the normal, red: reversed), the reference path and the flown path.

Subscriptions are best effort and volatile: they match the graph's publishers in every time mode
and never make a lockstep publisher wait for this viewer.  Pure helpers (arrow geometry, path
buffer) are testable without ROS or a server.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from typing import Any, Iterable

import numpy as np

from omni_ros import topics

LIVE_TOPICS = ("state/odometry", "sim/ground_truth", "reference/setpoint", "cmd/thrust", "cmd/angular_velocity",
               "rotor/command", "wrench/command", "rate_loop/status")
SCENE_CHANNEL = "viz/scene"
SCENE_RATE_HZ = 20.0  # the scene is redrawn at most this often (the viewer, not the loop, sets it)
ARROW_LENGTH_AT_F_MAX_M = 0.25  # a rotor at f_max draws an arrow this long
PATH_POINTS = 2000  # points kept per path (at 50 Hz: 40 s)
FORWARD_COLOUR = {"r": 0.15, "g": 0.45, "b": 0.95, "a": 1.0}
REVERSED_COLOUR = {"r": 0.9, "g": 0.2, "b": 0.15, "a": 1.0}


def quat_x_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the shortest rotation taking +x onto the unit vector ``direction``."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    cos = float(d[0])
    if cos < -1.0 + 1e-12:
        return (0.0, 0.0, 1.0, 0.0)  # half a turn about z
    axis = np.cross([1.0, 0.0, 0.0], d)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + cos])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def thrust_arrows(positions_m: np.ndarray, normals: np.ndarray, thrust_N: Iterable[float], f_max_N: float) -> list[dict]:
    """One SceneUpdate arrow per rotor (body frame): tail at the rotor, along +-n_i, length ~ |f_i|."""
    arrows = []
    for p, n, f in zip(np.asarray(positions_m, dtype=float), np.asarray(normals, dtype=float), thrust_N):
        f = float(f)
        direction = n if f >= 0.0 else -n
        length = ARROW_LENGTH_AT_F_MAX_M * min(abs(f) / f_max_N, 2.0)
        x, y, z, w = quat_x_to(direction)
        arrows.append({
            "pose": {"position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                     "orientation": {"x": x, "y": y, "z": z, "w": w}},
            "shaft_length": 0.8 * length, "shaft_diameter": 0.012,
            "head_length": 0.2 * length, "head_diameter": 0.03,
            "color": FORWARD_COLOUR if f >= 0.0 else REVERSED_COLOUR,
        })
    return arrows


class PathBuffer:
    """The last PATH_POINTS positions of a path, one point per ``min_spacing_m`` at most."""

    def __init__(self, min_spacing_m: float = 0.002) -> None:
        self._points: deque[tuple[float, float, float]] = deque(maxlen=PATH_POINTS)
        self._spacing = float(min_spacing_m)

    def add(self, p: Iterable[float]) -> None:
        point = tuple(float(v) for v in p)
        if not all(np.isfinite(point)):
            return
        if self._points and np.linalg.norm(np.subtract(point, self._points[-1])) < self._spacing:
            return
        self._points.append(point)

    def points(self) -> list[dict]:
        return [{"x": x, "y": y, "z": z} for x, y, z in self._points]


def scene_update(stamp_ns: int, arrows: list[dict], reference: list[dict], flown: list[dict],
                 body_frame: str, world_frame: str, arm_m: float) -> dict:
    """A foxglove.SceneUpdate (JSON form) of the vehicle body, its rotor arrows and both paths."""
    stamp = {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}
    identity = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    side = 0.6 * arm_m
    return {"deletions": [], "entities": [
        {"timestamp": stamp, "frame_id": body_frame, "id": "vehicle", "frame_locked": True,
         "cubes": [{"pose": identity, "size": {"x": side, "y": side, "z": side},
                    "color": {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.6}}],
         "arrows": arrows},
        {"timestamp": stamp, "frame_id": world_frame, "id": "reference_path",
         "lines": [{"type": 0, "pose": identity, "thickness": 2.0, "scale_invariant": True, "points": reference,
                    "color": {"r": 0.2, "g": 0.8, "b": 0.2, "a": 1.0}}]},
        {"timestamp": stamp, "frame_id": world_frame, "id": "flown_path",
         "lines": [{"type": 0, "pose": identity, "thickness": 2.0, "scale_invariant": True, "points": flown,
                    "color": {"r": 1.0, "g": 0.6, "b": 0.0, "a": 1.0}}]},
    ]}


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class LiveView:
    """The viewer: an rclpy node forwarding to a foxglove-sdk WebSocket server."""

    def __init__(self, node: Any, namespace: str, vehicle: Any, host: str, port: int) -> None:
        import foxglove
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message

        from omni_bringup import bag
        from omni_ros import tf

        self._deserialize = deserialize_message
        self.vehicle = vehicle
        self.body_frame = tf.frame(topics.BODY_FRAME, namespace)
        self.world_frame = topics.WORLD_FRAME
        self.reference = PathBuffer()
        self.flown = PathBuffer()
        self._thrust = np.zeros(vehicle.rotor_count)
        self._last_scene = 0.0
        self._lock = threading.Lock()
        viewer_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE)
        self.forwarded: dict[str, int] = {}
        names = [(f"{namespace.rstrip('/')}/{name}", topics.topic(name).msg_type) for name in LIVE_TOPICS]
        names += [(tf.TF_TOPIC, "tf2_msgs/msg/TFMessage")]
        self._subscriptions = []
        for full, type_name in names:
            channel = foxglove.Channel(full, message_encoding="cdr", schema=foxglove.Schema(
                name=type_name, encoding="ros2msg", data=bag.message_definition(type_name).encode()))
            self.forwarded[full] = 0
            self._subscriptions.append(node.create_subscription(
                topics.msg_class(type_name), full, self._forwarder(full, type_name, channel), viewer_qos, raw=True))
        static_qos = tf.tf_qos(static=True)  # /tf_static is latched: read it as tf2 does
        static_channel = foxglove.Channel(tf.TF_STATIC_TOPIC, message_encoding="cdr", schema=foxglove.Schema(
            name="tf2_msgs/msg/TFMessage", encoding="ros2msg",
            data=bag.message_definition("tf2_msgs/msg/TFMessage").encode()))
        self.forwarded[tf.TF_STATIC_TOPIC] = 0
        self._subscriptions.append(node.create_subscription(
            topics.msg_class("tf2_msgs/msg/TFMessage"), tf.TF_STATIC_TOPIC,
            self._forwarder(tf.TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", static_channel), static_qos, raw=True))
        self.scene = foxglove.Channel(SCENE_CHANNEL, message_encoding="json", schema=foxglove.Schema(
            name="foxglove.SceneUpdate", encoding="jsonschema",
            data=json.dumps({"type": "object", "title": "foxglove.SceneUpdate"}).encode()))
        self.scenes = 0
        # The server last, once every channel exists: a channel added while a client connects is
        # advertised to it but may be missing from that client's session ("Unknown channel ID" on
        # its subscribe, seen for viz/scene under load) -- then it never gets a scene.
        self.server = foxglove.start_server(name="omni", host=host, port=port)
        self.port = self.server.port

    def _forwarder(self, topic: str, type_name: str, channel: Any):
        suffix = topic.rsplit("/", 2)
        kind = "/".join(suffix[-2:])
        msg_type = topics.msg_class(type_name)

        def forward(data: bytes) -> None:
            now = time.time_ns()
            channel.log(bytes(data), log_time=now)
            self.forwarded[topic] += 1
            if kind in ("rotor/command", "reference/setpoint", "state/odometry"):
                self._scene_input(kind, self._deserialize(bytes(data), msg_type), now)

        return forward

    def _scene_input(self, kind: str, msg: Any, now_ns: int) -> None:
        with self._lock:
            if kind == "rotor/command":
                thrust = np.asarray(msg.thrust_cmd_n, dtype=float)
                if thrust.shape == self._thrust.shape and np.all(np.isfinite(thrust)):
                    self._thrust = thrust
            elif kind == "reference/setpoint":
                p = msg.position
                self.reference.add((p.x, p.y, p.z))
            else:
                p = msg.pose.pose.position
                self.flown.add((p.x, p.y, p.z))
            if time.monotonic() - self._last_scene < 1.0 / SCENE_RATE_HZ:
                return
            self._last_scene = time.monotonic()
            g = self.vehicle.geometry
            arrows = thrust_arrows(g.positions_m, g.normals, self._thrust, self.vehicle.rotor.f_max_N)
            update = scene_update(now_ns, arrows, self.reference.points(), self.flown.points(),
                                  self.body_frame, self.world_frame, self.vehicle.rotor.arm_length_m)
        self.scene.log(update, log_time=now_ns)
        self.scenes += 1

    def stop(self) -> None:
        self.server.stop()
