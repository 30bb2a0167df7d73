"""The ``mavlink_bridge`` node: offboard commands to a flight computer over MAVLink 2, telemetry back.

A thin wrapper of :class:`omni_mavlink.bridge.OffboardBridge` driven over a
:class:`omni_mavlink.link.Link` (:class:`omni_mavlink.bridge_io.BridgeIO`):

* in: ``cmd/thrust`` + ``cmd/angular_velocity`` (paired by stamp; a pair is streamed at once as
  SET_ATTITUDE_TARGET with ``thrust_body``), ``mocap/pose`` or ``state/odometry`` (forwarded as ODOMETRY,
  decimated to ``mavlink.odometry_rate_hz``), ``reference/setpoint`` (attitude, px4 profile only);
* out: ``fc/status`` (omni_msgs/FlightComputerStatus, 10 Hz), ``fc/imu``, ``fc/battery``, ``fc/esc``,
  ``fc/status_text`` (omni_ros.topics.LINK_TOPICS);
* services (std_srvs/Trigger): ``~/offboard``, ``~/arm``, ``~/disarm``, ``~/land`` -- the operator's
  requests (``omni fc ACTION``), answered with the flight computer's COMMAND_ACK or why it was not sent.

Parameters: ``mavlink.*`` (BridgeParams; ``thrust_scale_N`` defaults to the vehicle's
frames.default_thrust_scale), ``link.*`` (url, signing key file, pose source, connect timeout, UDP
radio bandwidth, address lock, ODOMETRY time).  A stream plan that cannot fit the link stops the node
at start naming the numbers (omni_mavlink.budget).  A bad
URL, port or key file stops the node at start with one line naming it (exit 2); a flight computer
that does not answer is reported every ``link.connect_timeout_s`` (the node keeps trying, it never
takes the graph down).  Wall time: the link is real time whatever the graph's clock; with
``mavlink.setpoint_time: stamp`` each setpoint carries its command's stamp (sim time) in time_boot_ms
and every command pair is sent (what a lockstep ``fc_endpoint`` needs, docs/mavlink.md).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from typing import Any
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from omni_ros import convert, topics
from omni_ros.node_main import run_node
from omni_ros.ros_params import NodeParameters

from std_srvs.srv import Trigger

from omni_mavlink import budget
from omni_mavlink import protocol as P
from omni_mavlink.bridge import ACTIONS, BridgeParams
from omni_mavlink.bridge_io import BridgeIO
from omni_mavlink.frames import default_thrust_scale
from omni_mavlink.link import load_signing_key
from omni_model.params import ParameterError, spec, validate

POSE_SOURCES = ("mocap/pose", "state/odometry", "none")
ODOMETRY_TIMES = ("timesync", "stamp")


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
    bandwidth_Bps: float = spec("capacity of a UDP radio per direction (a serial link's is its baud / 10); 0 = not "
                                "limited", "B/s", 0.0, 1e9, default=0.0)
    lock_address: bool = spec("udpin: once the FC's HEARTBEAT is taken, drop frames from any other address", "",
                              default=True)
    odometry_time: str = spec("ODOMETRY.time_usec: timesync (the capture on the bridge's clock, which its TIMESYNC "
                              "answers carry: the FC can align it) | stamp (the pose's stamp, e.g. sim time)", "",
                              default="timesync")

    def __post_init__(self) -> None:
        if self.pose_source not in POSE_SOURCES:
            raise ParameterError(f"link.pose_source = {self.pose_source!r}; valid: {', '.join(POSE_SOURCES)}")
        if self.odometry_time not in ODOMETRY_TIMES:
            raise ParameterError(f"link.odometry_time = {self.odometry_time!r}; valid: {', '.join(ODOMETRY_TIMES)}")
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
        self.io = BridgeIO(lp.url, bridge_params, signing_key=key, bandwidth_Bps=lp.bandwidth_Bps,
                           lock_address=lp.lock_address)
        self.bridge = self.io.bridge
        self._rate_window: deque = deque()  # (t, bytes_sent) over the last second
        self._operator = _OperatorServices(self.get_namespace(), self.get_name())
        self._thrusts: dict[float, np.ndarray] = {}  # stamp -> command, until its pair arrives
        self._omegas: dict[float, np.ndarray] = {}
        self._last_paired = -math.inf
        self._started = time.monotonic()
        self._last_silence_report = self._started
        self._imu_seen = None
        self._references: deque = deque(maxlen=64)
        self.rejected = 0

        vec = topics.topic("cmd/thrust")
        cls = _msg(vec.msg_type)
        self.create_subscription(cls, "cmd/thrust", lambda m: self._on_cmd(m, "thrust"),
                                 topics.qos("cmd/thrust", lockstep=False))
        self.create_subscription(cls, "cmd/angular_velocity", lambda m: self._on_cmd(m, "omega"),
                                 topics.qos("cmd/angular_velocity", lockstep=False))
        if lp.pose_source == "mocap/pose":
            self.create_subscription(_msg(topics.topic("mocap/pose").msg_type), "mocap/pose", self._on_pose,
                                     _sensor_qos())
        elif lp.pose_source == "state/odometry":
            self.create_subscription(_msg(topics.topic("state/odometry").msg_type), "state/odometry", self._on_odom,
                                     topics.qos("state/odometry", lockstep=False))
        if bridge_params.profile == "px4_attitude_thrust_body":
            self.create_subscription(_msg(topics.topic("reference/setpoint").msg_type), "reference/setpoint",
                                     self._on_reference, topics.qos("reference/setpoint", lockstep=False))
        self.pub_status = self._pub("fc/status")
        self.pub_imu = self._pub("fc/imu")
        self.pub_battery = self._pub("fc/battery")
        self.pub_text = self._pub("fc/status_text")
        self.pub_esc = self._pub("fc/esc")
        self.create_timer(0.005, self._on_timer)
        self.create_timer(0.1, self._on_status_timer)
        target = (f"{bridge_params.target_system or 'first autopilot'}/{bridge_params.target_component or 'any'}")
        self.get_logger().info(f"mavlink bridge up: {self.io.link.url} ({bridge_params.profile}"
                               f"{', signed' if key else ''}), thrust scale {bridge_params.thrust_scale_N:.2f} N, "
                               f"target {target}, auto_offboard {bridge_params.auto_offboard}")
        self.get_logger().info(budget.describe(self.bridge.plan))
        for note in self.bridge.plan.notes:
            self.get_logger().warning(note)


    def _pub(self, name: str):
        return self.create_publisher(_msg(topics.topic(name).msg_type), name, topics.qos(name, lockstep=False))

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

    def _capture_time(self, now: float, stamp: float) -> float:
        """ODOMETRY.time_usec source: the capture on the bridge's clock (its TIMESYNC clock), or the stamp.

        On the bridge's clock the capture is ``now - age``, the age read on the node's own clock; an age
        outside [0, 1] s (a stamp on another clock: sim time with a wall-clock node) counts as 0.
        """
        if self.link_params.odometry_time == "stamp":
            return stamp
        age = self.get_clock().now().nanoseconds * 1e-9 - stamp
        return now - (age if 0.0 <= age <= 1.0 else 0.0)

    def _on_pose(self, msg) -> None:
        decoded = convert.pose_from_msg(msg)
        if decoded is not None:
            stamp, p, q = decoded
            now = time.monotonic()
            self.bridge.set_pose(now, self._capture_time(now, stamp), p, q)

    def _on_odom(self, msg) -> None:
        decoded = convert.state_from_odometry(msg)
        if decoded is not None:
            stamp, state = decoded
            now = time.monotonic()
            self.bridge.set_pose(now, self._capture_time(now, stamp), state.position_m, state.quaternion,
                                 state.velocity_m_s, state.angular_velocity_rad_s)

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
            out = _msg(topics.topic("fc/status_text").msg_type)()
            out.data = text
            self.pub_text.publish(out)
        self._operator.serve(self.bridge)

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
            self.get_logger().error(f"no HEARTBEAT from flight computer {p.target_system or '?'}/"
                                    f"{p.target_component or '?'} at "
                                    f"{link.url} for {now - max(self._started, fc.last_heartbeat_s):.0f} s ({cause})")

    def _on_status_timer(self) -> None:
        fc = self.bridge.fc
        link = self.io.link
        t_ros = self.get_clock().now().nanoseconds * 1e-9
        status = _msg(topics.topic("fc/status").msg_type)()
        status.header.stamp = convert.to_time(t_ros)
        status.connected = bool(fc.connected)
        status.armed = bool(fc.armed)
        status.mode = fc.mode if fc.connected else f"{fc.mode or '-'} ({self.bridge.state})"
        status.battery_voltage_v = float(fc.battery_voltage_v) if math.isfinite(fc.battery_voltage_v) else 0.0
        status.link_latency_s = float(fc.link_latency_s) if math.isfinite(fc.link_latency_s) else 0.0
        status.frames_received = int(link.frames_received)
        status.frames_bad = int(link.frames_bad + link.frames_rejected_signature)
        status.last_status_text = fc.last_status_text
        status.autopilot = P.autopilot_name(fc.autopilot) if fc.autopilot >= 0 else ""
        status.bridge_state = self.bridge.state
        status.bridge_reason = self.bridge.reason
        status.engaged = bool(self.bridge.engaged)
        status.setpoints_sent = int(self.bridge.counters["setpoints_sent"])
        status.timesync_offset_s = float(fc.timesync_offset_s) if math.isfinite(fc.timesync_offset_s) else 0.0
        status.timesync_rtt_s = float(fc.timesync_rtt_s) if math.isfinite(fc.timesync_rtt_s) else 0.0
        plan = self.bridge.plan
        status.link_capacity_bytes_per_s = float(plan.capacity_Bps)
        status.link_planned_bytes_per_s = float(plan.uplink_Bps)
        now = time.monotonic()
        self._rate_window.append((now, link.bytes_sent))
        while len(self._rate_window) > 2 and now - self._rate_window[0][0] > 1.0:
            self._rate_window.popleft()
        t_old, b_old = self._rate_window[0]
        status.link_bytes_per_s = float((link.bytes_sent - b_old) / (now - t_old)) if now > t_old else 0.0
        status.odometry_rate_hz = float(plan.odometry_rate_hz)
        rejected = self.io.rejected()
        status.rejected_reasons = list(rejected)
        status.rejected_counts = [int(n) for n in rejected.values()]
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
            bat = _msg(topics.topic("fc/battery").msg_type)()
            bat.header.stamp = convert.to_time(t_ros)
            bat.voltage = float(fc.battery_voltage_v)
            bat.present = True
            self.pub_battery.publish(bat)
        if fc.esc_rpm:
            n = max(fc.esc_rpm) + 1
            esc = _msg(topics.topic("fc/esc").msg_type)()
            esc.header.stamp = convert.to_time(t_ros)
            esc.speed_rad_s = [fc.esc_rpm.get(i, 0) * 2.0 * math.pi / 60.0 for i in range(n)]
            self.pub_esc.publish(esc)

    def close(self) -> None:
        self._operator.close()
        self.io.close()


class _OperatorServices:
    """``<node>/offboard|arm|disarm|land`` (std_srvs/Trigger) on a node and executor of their own, in a thread.

    A call blocks until the flight computer answered (or the request failed), seconds; served in the
    bridge node's own single-threaded executor it would stop the command subscriptions meanwhile (and
    with them the setpoint stream).  The bridge core is touched only by the node's thread: a call puts
    its action in a queue, :meth:`serve` (the node's timer) hands it to the bridge and signals the call
    when its answer is in.
    """

    def __init__(self, namespace: str, bridge_name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._open: list[tuple[Any, threading.Event, dict]] = []
        self.node = rclpy.create_node(f"{bridge_name}_operator", namespace=namespace)
        prefix = f"{namespace.rstrip('/')}/{bridge_name}"
        for action in ACTIONS:
            self.node.create_service(Trigger, f"{prefix}/{action}", self._handler(action))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        # Started from the bridge's first timer tick (its own executor is spinning by then), not while
        # the bridge node is still being built.
        self._thread = threading.Thread(target=self._spin, name="operator-services", daemon=True)

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 -- context shut down under us: stop serving
                return

    def _handler(self, action: str):
        def serve(_request, response):
            done, answer = threading.Event(), {}
            self._queue.put((action, done, answer))
            # The bridge answers within request_timeout_s + the ACK retries; never hang a caller forever.
            if not done.wait(120.0):
                response.success, response.message = False, "the bridge did not answer within 120 s"
            else:
                response.success, response.message = answer["ok"], answer["message"]
            return response

        return serve

    def serve(self, bridge) -> None:
        """Node thread: new calls become bridge requests; finished ones are answered."""
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()
        while True:
            try:
                action, done, answer = self._queue.get_nowait()
            except queue.Empty:
                break
            self._open.append((bridge.request(time.monotonic(), action), done, answer))
        still = []
        for req, done, answer in self._open:
            if req.done:
                answer.update(ok=bool(req.ok), message=req.message)
                done.set()
            else:
                still.append((req, done, answer))
        self._open = still

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        try:
            self.node.destroy_node()
        except Exception:  # noqa: BLE001
            pass


def _msg(type_name: str):
    from omni_ros.topics import msg_class

    return msg_class(type_name)


def _sensor_qos():
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


def main(args: list[str] | None = None) -> int:
    return run_node(MavlinkBridgeNode, "mavlink_bridge", args)


if __name__ == "__main__":
    raise SystemExit(main())
