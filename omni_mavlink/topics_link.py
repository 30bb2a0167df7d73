"""Topics of the MAVLink bridge (telemetry out, commands in).

The graph's one topic table is omni_bringup/topics.py; these entries are kept here, in the same
:class:`omni_bringup.topics.Topic` form, until they are merged into it -- :func:`topic` prefers the
graph's table, so after the merge this file changes nothing.
"""

from __future__ import annotations

from omni_bringup import topics as graph_topics
from omni_bringup.topics import BODY_FRAME, WORLD_FRAME, Topic

LINK_TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("fc/status", "omni_msgs/msg/FlightComputerStatus", graph_topics.STATUS_RATE_HZ, "status",
              "mavlink_bridge", "", "link and flight-computer state: connected, armed, mode, battery, latency, "
                                    "frame counters, last STATUSTEXT"),
        Topic("fc/imu", "sensor_msgs/msg/Imu", 50.0, "sensor", "mavlink_bridge", BODY_FRAME,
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


def topic(name: str) -> Topic:
    if name in graph_topics.TOPICS:
        return graph_topics.TOPICS[name]
    try:
        return LINK_TOPICS[name]
    except KeyError:
        raise ValueError(f"unknown topic {name!r}; valid: {', '.join(list(graph_topics.TOPICS) + list(LINK_TOPICS))}") \
            from None


def qos(name: str, lockstep: bool = False):
    """QoS as omni_bringup.topics.qos, for the link topics too (the bridge runs in realtime)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if name in graph_topics.TOPICS:
        return graph_topics.qos(name, lockstep)
    spec = topic(name)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT if spec.kind == "sensor" else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
