"""The ``mavlink_bridge`` node: offboard commands to a flight computer over MAVLink 2, telemetry back.

A thin wrapper of :class:`omni_mavlink.bridge.OffboardBridge` driven over a
:class:`omni_mavlink.link.Link` (:class:`omni_mavlink.bridge_io.BridgeIO`):

* in: ``cmd/thrust`` + ``cmd/angular_velocity`` (paired by stamp; a pair is streamed at once as
  SET_ATTITUDE_TARGET with ``thrust_body``), ``mocap/pose`` or ``state/odometry`` (forwarded as ODOMETRY,
  decimated to ``mavlink.odometry_rate_hz``), ``reference/setpoint`` (attitude, px4 profile only);
* out: ``fc/status`` (omni_msgs/FlightComputerStatus, 10 Hz), ``fc/imu``, ``fc/battery``, ``fc/esc``,
  ``fc/status_text`` (omni_mavlink.topics_link).

Parameters: ``mavlink.*`` (BridgeParams; ``thrust_scale_N`` defaults to the vehicle's
frames.default_thrust_scale), ``link.*`` (url, signing key file, pose source, connect timeout).  A bad
URL, port or key file stops the node at start with one line naming it (exit 2); a flight computer
that does not answer is reported every ``link.connect_timeout_s`` (the node keeps trying, it never
takes the graph down).  Wall time: the link is real time whatever the graph's clock; with
``mavlink.setpoint_time: stamp`` each setpoint carries its command's stamp (sim time) in time_boot_ms
and every command pair is sent (what a lockstep ``fc_endpoint`` needs, docs/mavlink.md).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from omni_bringup import convert
from omni_bringup.node_main import run_node
from omni_bringup.ros_params import NodeParameters
from omni_mavlink import topics_link as T
from omni_mavlink.bridge import PROFILES, BridgeParams
from omni_mavlink.bridge_io import BridgeIO
from omni_mavlink.frames import default_thrust_scale
from omni_mavlink.link import load_signing_key
from omni_model.params import ParameterError, spec, validate

POSE_SOURCES = ("mocap/pose", "state/odometry", "none")


@dataclass(frozen=True)
class LinkNodeParams:
    url: str = spec("flight computer link URL (udpout:HOST:PORT, udpin:HOST:PORT, serial:DEVICE[:BAUD])", "",
                    default="udpout:127.0.0.1:14540")
    signing_key_file: str = spec("MAVLink 2 signing key file; empty = unsigned", "", default="")
    pose_source: str = spec("forward this as ODOMETRY: mocap/pose | state/odometry | none", "", default="mocap/pose")
    connect_timeout_s: float = spec("report a silent flight computer after this long (and again each period)", "s",
                                    0.1, 600.0, default=5.0)
    pair_window_s: float = spec("cmd/thrust and cmd/angular_velocity stamps closer than this form one command",
                                "s", 0.0, 1.0, default=0.005)

    def __post_init__(self) -> None:
        if self.pose_source not in POSE_SOURCES:
            raise ParameterError(f"link.pose_source = {self.pose_source!r}; valid: {', '.join(POSE_SOURCES)}")
        validate(self, "link.")


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    return [("mavlink.", BridgeParams), ("link.", LinkNodeParams)], []


class MavlinkBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("mavlink_bridge")
        self.parameters = NodeParameters(self)
        vehicle = self.parameters.declare_vehicle()
        bridge_params = self.parameters.declare("mavlink", BridgeParams, "mavlink.",
                                                defaults={"thrust_scale_N": default_thrust_scale(vehicle)},
                                                read_only=True)
        self.link_params = self.parameters.declare("link", LinkNodeParams, "link.", read_only=True)
        lp = self.link_params
        key = load_signing_key(lp.signing_key_file) if lp.signing_key_file else None
        self.io = BridgeIO(lp.url, bridge_params, signing_key=key)
        self.bridge = self.io.bridge
        self._thrusts: dict[float, np.ndarray] = {}  # stamp -> command, until its pair arrives
        self._omegas: dict[float, np.ndarray] = {}
        self._last_paired = -math.inf
        self._started = time.monotonic()
        self._last_silence_report = self._started
        self._imu_seen = None
        self._references: deque = deque(maxlen=64)
        self.rejected = 0

        vec = T.topic("cmd/thrust")
        cls = _msg(vec.msg_type)
        self.create_subscription(cls, "cmd/thrust", lambda m: self._on_cmd(m, "thrust"), T.qos("cmd/thrust"))
        self.create_subscription(cls, "cmd/angular_velocity", lambda m: self._on_cmd(m, "omega"),
                                 T.qos("cmd/angular_velocity"))
        if lp.pose_source == "mocap/pose":
            self.create_subscription(_msg(T.topic("mocap/pose").msg_type), "mocap/pose", self._on_pose,
                                     _sensor_qos())
        elif lp.pose_source == "state/odometry":
            self.create_subscription(_msg(T.topic("state/odometry").msg_type), "state/odometry", self._on_odom,
                                     T.qos("state/odometry"))
        if bridge_params.profile == "px4_attitude_thrust_body":
            self.create_subscription(_msg(T.topic("reference/setpoint").msg_type), "reference/setpoint",
                                     self._on_reference, T.qos("reference/setpoint"))
        self.pub_status = self._pub("fc/status")
        self.pub_imu = self._pub("fc/imu")
        self.pub_battery = self._pub("fc/battery")
        self.pub_text = self._pub("fc/status_text")
        self.pub_esc = self._pub("fc/esc")
        self.create_timer(0.005, self._on_timer)
        self.create_timer(0.1, self._on_status_timer)
        self.get_logger().info(f"mavlink bridge up: {self.io.link.url} ({bridge_params.profile}"
                               f"{', signed' if key else ''}), thrust scale {bridge_params.thrust_scale_N:.2f} N, "
                               f"target {bridge_params.target_system}/{bridge_params.target_component}")

    def _pub(self, name: str):
        return self.create_publisher(_msg(T.topic(name).msg_type), name, T.qos(name))

    # -- inputs ---------------------------------------------------------------------------------
    def _on_cmd(self, msg, which: str) -> None:
        decoded = convert.vector3_from_msg(msg)
        if decoded is None:
            self.rejected += 1
            self.get_logger().warning(f"non-finite {which} command dropped", throttle_duration_sec=1.0)
            return
        stamp, v = decoded
        # Pair by stamp, not by arrival: DDS delivers the two topics independently, so under load a
        # thrust of the next tick can arrive before this tick's angular velocity.
        mine, other = (self._thrusts, self._omegas) if which == "thrust" else (self._omegas, self._thrusts)
        mine[stamp] = v
        match = next((s for s in other if abs(s - stamp) <= self.link_params.pair_window_s), None)
        for d in (self._thrusts, self._omegas):
            while len(d) > 16:
                d.pop(next(iter(d)))
        if match is None:
            return
        t_stamp = stamp if which == "thrust" else match
        thrust = mine.pop(stamp) if which == "thrust" else other.pop(match)
        omega = other.pop(match) if which == "thrust" else mine.pop(stamp)
        if t_stamp == self._last_paired:
            return
        if t_stamp < self._last_paired and self.bridge.params.setpoint_time != "stamp":
            return  # on wall time an older pair would replace the newer command
        self._last_paired = max(self._last_paired, t_stamp)
        now = time.monotonic()
        if self._references:
            q = self._reference_for(t_stamp)
            if q is not None:
                self.bridge.set_attitude_setpoint(q)
        self.bridge.set_rates_thrust(now, thrust, omega, stamp_s=t_stamp)
        self._poll(now)  # send at once: no sampling delay added to the loop's latency

    def _on_pose(self, msg) -> None:
        decoded = convert.pose_from_msg(msg)
        if decoded is not None:
            stamp, p, q = decoded
            self.bridge.set_pose(time.monotonic(), stamp, p, q)

    def _on_odom(self, msg) -> None:
        decoded = convert.state_from_odometry(msg)
        if decoded is not None:
            stamp, state = decoded
            self.bridge.set_pose(time.monotonic(), stamp, state.position_m, state.quaternion, state.velocity_m_s,
                                 state.angular_velocity_rad_s)

    def _on_reference(self, msg) -> None:
        # References arrive up to lookahead_s ahead of the clock: keep them by stamp and use the one
        # for the time the command acts (the command's stamp), not the newest.
        ref = convert.reference_from_msg(msg)
        if ref is not None:
            self._references.append((ref.time_s, ref.quaternion))

    def _reference_for(self, stamp: float):
        best = None
        for t, q in self._references:
            if t <= stamp + 1e-6:
                best = q
            else:
                break
        if best is None and self._references:
            best = self._references[0][1]
        while len(self._references) > 2 and self._references[1][0] <= stamp:
            self._references.popleft()
        return best

    # -- link -------------------------------------------------------------------------------------
    def _poll(self, now: float | None = None) -> None:
        try:
            self.io.poll(now)
        except Exception as error:  # noqa: BLE001 -- a callback never raises; report and go on
            self.get_logger().error(f"link poll failed: {type(error).__name__}: {error}", throttle_duration_sec=1.0)
        for _t, level, text in self.bridge.drain_events():
            # One call site per severity: rclpy refuses a call site whose severity changes.
            if level == "error":
                self.get_logger().error(text)
            elif level == "warn":
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
            out = _msg(T.topic("fc/status_text").msg_type)()
            out.data = text
            self.pub_text.publish(out)

    def _on_timer(self) -> None:
        now = time.monotonic()
        self._poll(now)
        fc = self.bridge.fc
        if not fc.connected and now - self._last_silence_report > self.link_params.connect_timeout_s:
            self._last_silence_report = now
            link = self.io.link
            cause = link.last_error or "no reply: wrong port or host, host unreachable, signing key mismatch, " \
                                       "or a different flight computer system id"
            if link.frames_rejected_signature:
                cause = f"{link.frames_rejected_signature} frames rejected for their signature"
            p = self.bridge.params
            self.get_logger().error(f"no HEARTBEAT from flight computer {p.target_system}/{p.target_component} at "
                                    f"{link.url} for {now - max(self._started, fc.last_heartbeat_s):.0f} s ({cause})")

    def _on_status_timer(self) -> None:
        fc = self.bridge.fc
        link = self.io.link
        t_ros = self.get_clock().now().nanoseconds * 1e-9
        status = _msg(T.topic("fc/status").msg_type)()
        status.header.stamp = convert.to_time(t_ros)
        status.connected = bool(fc.connected)
        status.armed = bool(fc.armed)
        status.mode = fc.mode if fc.connected else f"{fc.mode or '-'} ({self.bridge.state})"
        status.battery_voltage_v = float(fc.battery_voltage_v) if math.isfinite(fc.battery_voltage_v) else 0.0
        status.link_latency_s = float(fc.link_latency_s) if math.isfinite(fc.link_latency_s) else 0.0
        status.frames_received = int(link.frames_received)
        status.frames_bad = int(link.frames_bad + link.frames_rejected_signature)
        status.last_status_text = fc.last_status_text
        self.pub_status.publish(status)
        if fc.attitude is not None and fc.imu_gyro_rad_s is not None:
            key = (fc.imu_time_s, tuple(fc.attitude))
            if key != self._imu_seen:
                self._imu_seen = key
                imu = convert.imu_msg(t_ros, fc.imu_gyro_rad_s, fc.imu_accel_m_s2)
                x, y, z, w = (float(fc.attitude[1]), float(fc.attitude[2]), float(fc.attitude[3]),
                              float(fc.attitude[0]))
                imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = x, y, z, w
                imu.orientation_covariance[0] = 0.0
                self.pub_imu.publish(imu)
        if math.isfinite(fc.battery_voltage_v):
            bat = _msg(T.topic("fc/battery").msg_type)()
            bat.header.stamp = convert.to_time(t_ros)
            bat.voltage = float(fc.battery_voltage_v)
            bat.present = True
            self.pub_battery.publish(bat)
        if fc.esc_rpm:
            n = max(fc.esc_rpm) + 1
            esc = _msg(T.topic("fc/esc").msg_type)()
            esc.header.stamp = convert.to_time(t_ros)
            esc.speed_rad_s = [fc.esc_rpm.get(i, 0) * 2.0 * math.pi / 60.0 for i in range(n)]
            self.pub_esc.publish(esc)

    def close(self) -> None:
        self.io.close()


def _msg(type_name: str):
    from omni_bringup.topics import msg_class

    return msg_class(type_name)


def _sensor_qos():
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


def main(args: list[str] | None = None) -> int:
    return run_node(MavlinkBridgeNode, "mavlink_bridge", args)


if __name__ == "__main__":
    raise SystemExit(main())
