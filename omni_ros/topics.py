"""The node graph's topics: names, message types, QoS, nominal rates and frames -- the one place.

Every node, the recorder, the launcher and the benchmark take topic names and QoS from here,
so a topic is renamed or re-typed by editing one line.  Names are *relative* (no leading
slash): a node started in namespace ``/omni`` publishes ``/omni/mocap/pose``; ``/clock`` is
the one absolute name.

QoS.  Lockstep runs must not lose a single message (the plant waits for the rate loop's
command, the rate loop for the offboard command: a dropped sample would stall the graph), so
in lockstep every topic is *reliable* and *transient local* with 1 s of history: a reader
whose endpoint matches a little after a sample was written (discovery is per endpoint pair)
still gets it.  In free-running real-time mode, high-rate sensor streams are best effort and
nothing is kept for late joiners: an old sample is worth nothing there.  Outside subscribers
(recorder, monitors) use :func:`subscriber_qos`, which is compatible with both.

This module imports rclpy only inside functions, so ``docs`` generation and the ROS-free
tools can read the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# The paper's loop rates, Hz, and their periods (used as topics.RATE_LOOP_HZ etc. by the nodes).
from omni_model.loop_rates import (CLOCK_RATE_HZ, MOCAP_RATE_HZ, OFFBOARD_PERIOD_S, OFFBOARD_RATE_HZ,  # noqa: F401
                                   PLANT_RATE_HZ, PLANT_STEP_S, RATE_LOOP_HZ, RATE_LOOP_PERIOD_S,
                                   STATUS_RATE_HZ)

# Frame ids (REP-103 ENU world, body frame B of Fig. 11 as base_link).
WORLD_FRAME = "world"
BODY_FRAME = "base_link"

# Default vehicle namespace; a second vehicle runs under /omni2.
DEFAULT_NAMESPACE = "/omni"



@dataclass(frozen=True)
class Topic:
    """One topic of the graph: relative name, ROS type, nominal rate and how it is delivered."""

    name: str
    msg_type: str  # "pkg/msg/Type"
    rate_hz: float  # nominal publication rate, Hz (0 = on change)
    kind: str  # "sensor" | "command" | "state" | "status" | "clock"
    publisher: str  # node that publishes it
    frame: str
    description: str

    @property
    def depth(self) -> int:
        # LOCKSTEP_HISTORY_S of history: in lockstep a reader (recorder, monitor) whose endpoint
        # matches late still gets the run from its first sample (transient local), and a 160 ms
        # machine stall (ros-wheels notes) never overflows it.
        return max(10, int(self.rate_hz * LOCKSTEP_HISTORY_S)) if self.rate_hz else 10


# Seconds of history a lockstep publisher keeps for readers that match late.  On a fresh
# checkout (no bytecode yet) the first graph's outside readers were seen to match about 1.2 s
# after the plant started: 1 s of history lost their first samples.
LOCKSTEP_HISTORY_S = 5.0


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("mocap/pose", "geometry_msgs/msg/PoseStamped", MOCAP_RATE_HZ, "sensor", "plant", WORLD_FRAME,
              "measured body pose in world; stamp = capture time; quaternion body->world (x, y, z, w)"),
        Topic("imu", "sensor_msgs/msg/Imu", RATE_LOOP_HZ, "sensor", "plant", BODY_FRAME,
              "gyro: angular velocity of the body, rad/s, body frame; orientation unset (covariance[0] = -1)"),
        Topic("rotor/state", "omni_msgs/msg/RotorState", RATE_LOOP_HZ, "sensor", "plant", BODY_FRAME,
              "measured signed rotor speeds rad/s, thrusts N, open-loop flags"),
        Topic("sim/ground_truth", "nav_msgs/msg/Odometry", MOCAP_RATE_HZ, "sensor", "plant", WORLD_FRAME,
              "true state: pose in world, twist.linear in world m/s, twist.angular in body rad/s"),
        Topic("state/odometry", "nav_msgs/msg/Odometry", OFFBOARD_RATE_HZ, "state", "mocap_bridge", WORLD_FRAME,
              "observer estimate predicted forward; stamp = the time predicted for; twist.linear world m/s, "
              "twist.angular body rad/s (child_frame_id base_link)"),
        Topic("reference/setpoint", "omni_msgs/msg/FullState", OFFBOARD_RATE_HZ, "state", "trajectory", WORLD_FRAME,
              "full-state reference; stamp = the time it is for (published up to lookahead_s ahead)"),
        Topic("cmd/thrust", "geometry_msgs/msg/Vector3Stamped", OFFBOARD_RATE_HZ, "command", "position_controller",
              BODY_FRAME, "thrust command eq. 57, N, body frame; stamp = the state/odometry stamp it answers"),
        Topic("cmd/angular_velocity", "geometry_msgs/msg/Vector3Stamped", OFFBOARD_RATE_HZ, "command",
              "attitude_controller", BODY_FRAME,
              "angular velocity command eq. 65, rad/s, body frame; stamp = the state/odometry stamp it answers"),
        Topic("rotor/command", "omni_msgs/msg/RotorCommand", RATE_LOOP_HZ, "command", "rate_loop", BODY_FRAME,
              "allocated rotor speeds rad/s, thrusts N, biases, reversal locks; stamp = the imu sample it answers"),
        Topic("wrench/command", "geometry_msgs/msg/WrenchStamped", RATE_LOOP_HZ, "command", "rate_loop", BODY_FRAME,
              "body wrench after saturation (what the allocated thrusts produce), N and N m"),
        Topic("rate_loop/status", "omni_msgs/msg/RateLoopStatus", STATUS_RATE_HZ, "status", "rate_loop", "",
              "ticks, missed deadlines, rejected inputs, safe hold and why, compute time, the rotor fault detected"),
        Topic("/clock", "rosgraph_msgs/msg/Clock", CLOCK_RATE_HZ, "clock", "plant", "",
              "simulation time, every 10th 1 ms plant step (plant clock_rate_hz; computations use stamps)"),
    )
}

# The topics every flight records (what `omni fly --record` and `make demo` write).
RECORDED = tuple(TOPICS)

# tf2's topics (absolute names, tf2's own QoS, not the graph's; see omni_ros.tf): the estimate
# world -> base_link (mocap_bridge), the ground truth world -> base_link_truth and the static rotor
# frames (plant).  Recorded with the flight; RViz, Foxglove and tf2 read them as they are.
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
TF_MSG_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = (TF_TOPIC, TF_STATIC_TOPIC)
TF_RATE_HZ = OFFBOARD_RATE_HZ  # each world -> body transform, Hz


def tf_qos(static: bool) -> Any:
    """/tf: reliable, transient local, depth 100 (tf2's depth; tf2 offers volatile, which every tf2
    listener still matches); /tf_static: reliable, transient local, depth 1, as tf2.

    Transient local because a reader that matches a writer late otherwise loses what came before:
    a lockstep bag's /tf started 0.83 s into the flight (the recorder met the mocap bridge's writer
    then), while the bridge's transient-local state/odometry was whole from t = 0."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1 if static else 100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ROS diagnostics (diagnostic_msgs/DiagnosticArray, the ROS convention): the rate loop's deadline
# monitor reports OK / ERROR (DEGRADED) here at 1 Hz and at once on a change.  Absolute name.
DIAGNOSTICS_TOPIC = "/diagnostics"

# The plant's one service (omni_msgs/srv/InjectFault), private to the node (/omni/plant/inject_fault):
# add a rotor fault to the running simulation or clear them; it sets the plant's ``faults`` parameter,
# so `ros2 param get` stays true.
INJECT_FAULT_SERVICE = "inject_fault"

# Link mode (``omni launch --link mavlink``): what the ``mavlink_bridge`` node publishes from the
# flight computer's telemetry.  Kept apart from :data:`TOPICS` (the simulated graph, whose every
# topic a flight records and checks at its nominal rate) but in this one table: :func:`topic`,
# :func:`qos` and docs/topics.md cover both.  The bridge always runs free (realtime QoS).
LINK_TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("fc/status", "omni_msgs/msg/FlightComputerStatus", STATUS_RATE_HZ, "status", "mavlink_bridge", "",
              "link and flight-computer state: connected, armed, mode, battery, latency, frame counters, "
              "last STATUSTEXT"),
        Topic("fc/imu", "sensor_msgs/msg/Imu", OFFBOARD_RATE_HZ, "sensor", "mavlink_bridge", BODY_FRAME,
              "flight computer attitude (ATTITUDE_QUATERNION) and IMU (HIGHRES_IMU), converted to world ENU / "
              "body FLU; stamp = receive time"),
        Topic("fc/battery", "sensor_msgs/msg/BatteryState", 1.0, "status", "mavlink_bridge", "",
              "BATTERY_STATUS: voltage V"),
        Topic("fc/status_text", "std_msgs/msg/String", 0.0, "status", "mavlink_bridge", "",
              "each STATUSTEXT of the flight computer, and the bridge's own reports (refusals, link loss)"),
        Topic("fc/esc", "omni_msgs/msg/RotorState", 10.0, "sensor", "mavlink_bridge", BODY_FRAME,
              "ESC_STATUS: rotor speeds rad/s (signed, from rpm); thrust_n empty"),
    )
}

# Every topic name of both modes (graph + link): what :func:`topic` knows.
ALL_TOPICS: dict[str, Topic] = {**TOPICS, **LINK_TOPICS}

# Node name -> (ament package, executable).  The console scripts of pyproject [project.scripts].
NODES: dict[str, tuple[str, str]] = {
    "plant": ("omni_sim", "plant"),
    "mocap_bridge": ("omni_mocap_bridge", "mocap_bridge"),
    "trajectory": ("omni_position_ctrl", "trajectory"),
    "position_controller": ("omni_position_ctrl", "position_controller"),
    "attitude_controller": ("omni_attitude_ctrl", "attitude_controller"),
    "rate_loop": ("omni_allocator", "rate_loop"),
}

# Executable -> "module:function" (what the console scripts point at; `omni run` uses it too).
ENTRY_POINTS: dict[str, str] = {
    "plant": "omni_sim.node:main",
    "mocap_bridge": "omni_mocap_bridge.node:main",
    "trajectory": "omni_position_ctrl.trajectory_node:main",
    "position_controller": "omni_position_ctrl.node:main",
    "attitude_controller": "omni_attitude_ctrl.node:main",
    "rate_loop": "omni_allocator.node:main",
}

TIME_MODES = ("lockstep", "realtime")

# Who must be subscribed where before a lockstep run starts (the plant checks it): the chain
# plant -> mocap_bridge -> controllers -> rate_loop -> plant, and the trajectory feeding it.
LOCKSTEP_SUBSCRIBERS: dict[str, tuple[str, ...]] = {
    "mocap/pose": ("mocap_bridge",),
    "imu": ("rate_loop",),
    "rotor/state": ("rate_loop",),
    "state/odometry": ("position_controller", "attitude_controller"),
    "reference/setpoint": ("position_controller", "attitude_controller"),
    "cmd/thrust": ("rate_loop", "mocap_bridge"),
    "cmd/angular_velocity": ("rate_loop", "mocap_bridge"),
    "rotor/command": ("plant",),
}


# ... and who must be publishing: a trajectory node that comes up after the first step would
# start its reference late, and the flight would depend on start-up order.
LOCKSTEP_PUBLISHERS: dict[str, tuple[str, ...]] = {
    "reference/setpoint": ("trajectory",),
}


def missing_subscribers(node, namespace: str) -> list[str]:
    """Links of :data:`LOCKSTEP_SUBSCRIBERS` (``topic <- node``) and :data:`LOCKSTEP_PUBLISHERS`
    (``node -> topic``) that ``node``'s graph view lacks."""
    missing = []
    ns = namespace.rstrip("/")
    for name, subscribers in LOCKSTEP_SUBSCRIBERS.items():
        fqn = name if name.startswith("/") else f"{ns}/{name}"
        present = {info.node_name for info in node.get_subscriptions_info_by_topic(fqn)
                   if info.node_namespace.rstrip("/") == ns}
        missing.extend(f"{name} <- {sub}" for sub in subscribers if sub not in present)
    for name, publishers in LOCKSTEP_PUBLISHERS.items():
        fqn = name if name.startswith("/") else f"{ns}/{name}"
        present = {info.node_name for info in node.get_publishers_info_by_topic(fqn)
                   if info.node_namespace.rstrip("/") == ns}
        missing.extend(f"{pub} -> {name}" for pub in publishers if pub not in present)
    return missing


def topic(name: str) -> Topic:
    """The spec of a topic; an unknown name lists the valid ones."""
    try:
        return ALL_TOPICS[name]
    except KeyError:
        raise ValueError(f"unknown topic {name!r}; valid: {', '.join(ALL_TOPICS)}") from None


def msg_class(type_name: str) -> Any:
    """The Python message class of ``pkg/msg/Type``."""
    import importlib

    package, _, name = type_name.split("/")
    module = importlib.import_module(f"{package}.msg")
    return getattr(module, name)


def qos(name: str, lockstep: bool = True) -> Any:
    """QoS profile the publisher and the graph's own subscribers of ``name`` use."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = topic(name)
    if name in LINK_TOPICS:
        lockstep = False  # the bridge runs free: a link topic never takes part in a lockstep step
    reliability = ReliabilityPolicy.RELIABLE
    if spec.kind == "sensor" and not lockstep:
        reliability = ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth if lockstep else min(spec.depth, 10),
        reliability=reliability,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if lockstep else DurabilityPolicy.VOLATILE,
    )


def subscriber_qos(name: str, lockstep: bool = True) -> Any:
    """QoS for an outside subscriber (recorder, monitor).

    Lockstep: the publishers' profile (reliable, transient local), so a recorder whose endpoint
    matches a moment after the first samples still gets them.  Realtime: best effort and
    volatile, which matches any publisher (a reliable or transient-local reader would not match
    a best-effort or volatile writer).
    """
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    profile = qos(name, lockstep=True)
    if not lockstep:
        profile.durability = DurabilityPolicy.VOLATILE
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    return profile


def markdown_table() -> str:
    """The topic table of docs/topics.md: the graph's topics, then the link-mode ones."""
    lines = [
        "| topic | type | rate (Hz) | publisher | frame | QoS (lockstep / realtime) | content |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in ALL_TOPICS.values():
        realtime = "best effort" if t.kind == "sensor" else "reliable"
        if t.name in LINK_TOPICS:
            delivery = f"link mode only: {realtime}, volatile, depth {min(t.depth, 10)}"
        else:
            delivery = f"reliable, transient local, depth {t.depth} / {realtime}"
        lines.append(
            f"| `{t.name}` | `{t.msg_type}` | {t.rate_hz:g} | {t.publisher} | {t.frame or '-'} | "
            f"{delivery} | {t.description} |"
        )
    return "\n".join(lines)
