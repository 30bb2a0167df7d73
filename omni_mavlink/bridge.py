"""The offboard side of the MAVLink link, as a pure core (no sockets, no ROS, explicit time).

:class:`OffboardBridge` turns the stack's offboard commands into MAVLink 2 messages and the flight
computer's (FC's) messages into a status record.  The caller (the ``mavlink_bridge`` node, tests)
owns the transport (:class:`omni_mavlink.link.Link`): it feeds every received message to
:meth:`OffboardBridge.handle` and sends whatever :meth:`OffboardBridge.tick` returns.

Offboard command profiles (SET_ATTITUDE_TARGET, id 82, always with ``thrust_body``):

* ``rates_thrust_body`` -- the seed's split: body rates (eq. 65 output) + the 3-D thrust (eq. 57),
  type_mask = THRUST_BODY_SET | ATTITUDE_IGNORE.  What an FC running the paper's onboard loop needs
  (our ``fc_endpoint``).  Stock PX4 ignores thrust_body in its body-rate branch.
* ``px4_attitude_thrust_body`` -- attitude quaternion (the reference attitude) + thrust_body,
  type_mask = THRUST_BODY_SET | BODY_RATES_IGNORE.  What stock PX4's mavlink_receiver accepts today.

Frames: commands arrive in body FLU / world ENU and leave as FRD / NED (:mod:`omni_mavlink.frames`);
thrust is normalised by ``thrust_scale_N`` (both ends must agree; see frames.default_thrust_scale) and
clipped to ``max_thrust_body``; body rates are clipped to ``max_body_rate_rad_s``.  The scalar
``thrust`` field carries the upward collective share (-thrust_body_z) for receivers that only read it.

Operator intent.  OFFBOARD, ARM, DISARM and LAND are sent only when asked (:meth:`request`: the
node's services, ``omni fc ...``); each waits ``ack_timeout_s`` for its COMMAND_ACK and is
retransmitted (confirmation + 1) up to ``command_retries`` times; a refusal or a missing ACK is the
request's answer (command, MAV_RESULT, the FC's last STATUSTEXT).  Once the FC has been seen in the
offboard mode (armed), a heartbeat showing another mode (the pilot's switch, RC, a failsafe) or
disarmed releases the bridge: it reports the change, cancels its own outstanding requests and sends
no mode or arming command until the operator asks again.  Setpoints keep streaming (the FC ignores
them outside its offboard mode; they let an operator's ``offboard`` be accepted at once).
``auto_offboard`` (simulation only) asks OFFBOARD (+ ARM with ``auto_arm``) once at start, as an
operator would, retrying refusals every ``refusal_retry_s`` until the first success; never after a
release.

Autopilots (HEARTBEAT.autopilot, or ``autopilot`` forced): PX4 -- custom main mode 6 OFFBOARD,
AUTO.LAND; ArduCopter (MAV_AUTOPILOT_ARDUPILOTMEGA with a multicopter type) -- mode 4 GUIDED, 9 LAND,
ODOMETRY in MAV_FRAME_LOCAL_FRD (what ArduPilot takes); any other autopilot or ArduPilot vehicle type:
mode requests are refused naming the autopilot (never a mode number that means something else).

Peer: the FC is the system/component of the first autopilot HEARTBEAT (``target_system`` /
``target_component`` 0) or the configured pair; every frame from anyone else, an ACK addressed to
another system, an ESC index outside ``esc_count``, a TIMESYNC reply to no request of ours is dropped
and counted by reason (:attr:`OffboardBridge.rejected`).

Link budget (:mod:`omni_mavlink.budget`): with a known capacity the setpoint stream must fit (else
ParameterError naming the numbers), ODOMETRY is decimated into what is left, low-priority frames
(ODOMETRY, TIMESYNC requests, keep-alive repeats) go only while a byte bucket refilled at the budget
has room, and the FC is asked (MAV_CMD_SET_MESSAGE_INTERVAL) for the telemetry the bridge reads at
rates that fit the downlink.

TIMESYNC: the FC's requests are answered (tc1 = our clock, the one ODOMETRY's ``time_usec`` uses, so
the FC can align it); our own requests give the FC-minus-bridge clock offset (the sample of least
round trip among the last ``_TS_WINDOW``) and the round trip.

Supervision: no FC HEARTBEAT for ``heartbeat_timeout_s`` -> link lost: reported, setpoint and odometry
streaming stop (our heartbeat continues, so the link can come back); the next FC HEARTBEAT restores
the link.  Commands older than ``input_timeout_s`` are not streamed: the FC's own setpoint timeout then
puts it into its safe state.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omni_model.params import ParameterError, spec, validate
from omni_mavlink import budget, frames
from omni_mavlink import protocol as P

PROFILES = ("rates_thrust_body", "px4_attitude_thrust_body")
SETPOINT_TIMES = ("wall", "stamp")
AUTOPILOTS = ("auto", "px4", "ardupilot")
ACTIONS = ("offboard", "arm", "disarm", "land")

# Bridge states (fc/status bridge_state).
WAITING = "waiting_heartbeat"
STREAMING = "streaming"
SET_MODE = "set_mode"
ARMING = "arming"
ACTIVE = "active"
REFUSED = "refused"
RELEASED = "released"
LINK_LOST = "link_lost"

_TS_WINDOW = 32  # TIMESYNC samples kept for the least-round-trip offset (a loaded host delays most)
_TIMESYNC_REPLY_MAX_HZ = 10.0  # answers to the FC's TIMESYNC requests, at most (a flood costs the uplink)


@dataclass(frozen=True)
class BridgeParams:
    """Identity, rates, limits, timeouts and profile of the offboard MAVLink bridge."""

    thrust_scale_N: float = spec("force that maps to thrust_body = 1 (both ends must agree)", "N", 0.0, 1e5,
                                 exclusive_minimum=True, default=28.8675)
    profile: str = spec("rates_thrust_body | px4_attitude_thrust_body (module docstring)", "",
                        default="rates_thrust_body")
    system_id: int = spec("our system id (a companion shares the vehicle's)", "", 1, 255, default=1)
    component_id: int = spec("our component id (MAV_COMP_ID_ONBOARD_COMPUTER = 191)", "", 1, 255, default=191)
    target_system: int = spec("flight computer system id; 0 = the first autopilot HEARTBEAT's", "", 0, 255,
                              default=0)
    target_component: int = spec("flight computer component id; 0 = the first autopilot HEARTBEAT's", "", 0, 255,
                                 default=0)
    autopilot: str = spec("auto (from HEARTBEAT.autopilot) | px4 | ardupilot", "", default="auto")
    heartbeat_rate_hz: float = spec("our HEARTBEAT rate", "Hz", 0.1, 50.0, default=1.0)
    setpoint_rate_hz: float = spec("SET_ATTITUDE_TARGET rate (PX4 needs > 2 Hz)", "Hz", 2.5, 500.0, default=50.0)
    odometry_rate_hz: float = spec("ODOMETRY (mocap) forwarding rate asked for; decimated to fit the link; 0 = off",
                                   "Hz", 0.0, 500.0, default=30.0)
    timesync_rate_hz: float = spec("TIMESYNC request rate (offset and round trip); 0 = off", "Hz", 0.0, 50.0,
                                   default=1.0)
    attitude_telemetry_hz: float = spec("ATTITUDE_QUATERNION rate asked of the FC (fc/imu); scaled to fit", "Hz",
                                        0.0, 500.0, default=50.0)
    imu_telemetry_hz: float = spec("HIGHRES_IMU rate asked of the FC (fc/imu); scaled to fit", "Hz", 0.0, 500.0,
                                   default=50.0)
    battery_telemetry_hz: float = spec("BATTERY_STATUS rate asked of the FC (fc/battery)", "Hz", 0.0, 50.0,
                                       default=1.0)
    esc_telemetry_hz: float = spec("ESC_STATUS rate asked of the FC (fc/esc); scaled to fit", "Hz", 0.0, 100.0,
                                   default=10.0)
    request_telemetry: bool = spec("ask the FC for these rates with MAV_CMD_SET_MESSAGE_INTERVAL", "", default=True)
    max_utilisation: float = spec("share of the link capacity the bridge's streams may plan for (0.65: 30 % spare "
                                  "measured over any 2 s, with room for bursts and the FC's STATUSTEXT)", "",
                                  0.05, 1.0, default=0.65)
    max_body_rate_rad_s: float = spec("body rates sent are clipped to +- this", "rad/s", 0.0, 100.0,
                                      exclusive_minimum=True, default=10.0)
    max_thrust_body: float = spec("|thrust_body| components sent are clipped to this (1 = thrust_scale_N)", "",
                                  0.0, 1.0, exclusive_minimum=True, default=1.0)
    esc_count: int = spec("ESC_STATUS entries with index >= this are rejected", "", 1, 64, default=8)
    heartbeat_timeout_s: float = spec("no FC HEARTBEAT for this long -> link lost", "s", 0.1, 60.0, default=2.5)
    input_timeout_s: float = spec("offboard commands older than this are not streamed", "s", 0.0, 10.0,
                                  exclusive_minimum=True, default=0.2)
    pose_timeout_s: float = spec("poses older than this are not forwarded", "s", 0.0, 10.0,
                                 exclusive_minimum=True, default=0.1)
    pre_stream_s: float = spec("stream setpoints this long before requesting OFFBOARD (PX4: > 1 s)", "s",
                               0.0, 60.0, default=1.0)
    ack_timeout_s: float = spec("wait this long for a COMMAND_ACK before retransmitting", "s", 0.01, 10.0,
                                default=0.5)
    command_retries: int = spec("retransmissions of an unacknowledged command", "", 0, 20, default=3)
    refusal_retry_s: float = spec("auto_offboard: ask again this long after a refusal", "s", 0.1, 3600.0,
                                  default=5.0)
    request_timeout_s: float = spec("an operator request not sendable within this long (no fresh commands, no FC) "
                                    "fails", "s", 0.1, 600.0, default=10.0)
    auto_offboard: bool = spec("simulation only: request OFFBOARD (and ARM with auto_arm) once at start without "
                               "an operator", "", default=False)
    auto_arm: bool = spec("with auto_offboard: arm after OFFBOARD is accepted", "", default=True)
    setpoint_time: str = spec("time_boot_ms of SET_ATTITUDE_TARGET: wall (ms since the bridge started) | stamp (the "
                              "command's stamp in ms, sim time; every command is sent at once, so a lockstep "
                              "fc_endpoint can place each on the offboard tick it answers)", "", default="wall")

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ParameterError(f"mavlink.profile = {self.profile!r}; valid: {', '.join(PROFILES)}")
        if self.setpoint_time not in SETPOINT_TIMES:
            raise ParameterError(f"mavlink.setpoint_time = {self.setpoint_time!r}; valid: {', '.join(SETPOINT_TIMES)}")
        if self.autopilot not in AUTOPILOTS:
            raise ParameterError(f"mavlink.autopilot = {self.autopilot!r}; valid: {', '.join(AUTOPILOTS)}")
        validate(self, "mavlink.")


@dataclass
class FcStatus:
    """What the bridge knows about the flight computer (omni_msgs/FlightComputerStatus and telemetry)."""

    connected: bool = False
    armed: bool = False
    mode: str = ""
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    autopilot: int = -1
    mav_type: int = -1
    system_id: int = 0
    component_id: int = 0
    last_heartbeat_s: float = -math.inf
    battery_voltage_v: float = math.nan
    link_latency_s: float = math.nan
    timesync_offset_s: float = math.nan  # FC clock minus bridge clock
    timesync_rtt_s: float = math.nan
    timesync_replies: int = 0  # answers to the FC's requests
    last_status_text: str = ""
    last_status_severity: int = 7
    # Telemetry in the stack's frames (world ENU, body FLU); None until received.
    attitude: np.ndarray | None = None  # (w, x, y, z) body->world
    angular_velocity_rad_s: np.ndarray | None = None
    imu_accel_m_s2: np.ndarray | None = None
    imu_gyro_rad_s: np.ndarray | None = None
    imu_time_s: float = math.nan
    esc_rpm: dict[int, int] = field(default_factory=dict)
    esc_voltage_v: dict[int, float] = field(default_factory=dict)
    esc_current_a: dict[int, float] = field(default_factory=dict)


@dataclass
class _Pending:
    command: int
    params: tuple
    sent_s: float
    attempts: int
    action: str  # operator action, "auto:<action>", or "telemetry"
    request_id: int = 0
    retries: int = 3


@dataclass
class Request:
    """An operator's request and, once ``done``, its answer."""

    id: int
    action: str
    t: float
    auto: bool = False
    done: bool = False
    ok: bool = False
    message: str = ""


class OffboardBridge:
    """Pure bridge core; ``module`` is the generated dialect (omni_mavlink.dialect.load()).

    ``capacity_Bps``: what the link carries per direction (0 = unlimited); ``signed``: frames carry
    the 13-byte signature.  Raises ParameterError when the streams cannot fit (omni_mavlink.budget).
    """

    def __init__(self, params: BridgeParams, module: Any, start_time_s: float = 0.0, capacity_Bps: float = 0.0,
                 signed: bool = False) -> None:
        self.params = params
        self.mod = module
        self.t0 = float(start_time_s)
        self.plan = budget.plan(params, module, capacity_Bps, signed, params.esc_count, params.max_utilisation)
        self._size = {k: budget.frame_bytes(module, c, signed) for k, c in (
            ("sp", "MAVLink_set_attitude_target_message"), ("odom", "MAVLink_odometry_message"),
            ("ts", "MAVLink_timesync_message"))}
        self.fc = FcStatus()
        self.state = WAITING
        self.reason = "waiting for the flight computer's HEARTBEAT"
        self.events: list[tuple[float, str, str]] = []  # (t, level, text), drained by the caller
        self.counters = {"setpoints_sent": 0, "odometry_sent": 0, "thrust_saturated": 0, "rates_clamped": 0,
                         "commands_sent": 0, "commands_refused": 0, "commands_timed_out": 0, "link_losses": 0,
                         "releases": 0, "bytes_planned": 0, "low_priority_deferred": 0}
        self.rejected: dict[str, int] = {}  # reason -> frames dropped by the bridge (the link counts its own)
        self._thrust_flu: np.ndarray | None = None
        self._omega_flu = np.zeros(3)
        self._q_sp: np.ndarray | None = None
        self._cmd_t = -math.inf
        self._fresh_since = math.inf
        self._pose: tuple | None = None  # (t_received, t_capture, p, q, v_world | None, omega | None)
        self._last_pose_key = None
        self._next_hb = self.t0
        self._next_sp = self.t0
        self._next_odom = self.t0
        self._next_ts = self.t0
        self._pending: _Pending | None = None
        self._requests: deque[Request] = deque()
        self._results: dict[int, Request] = {}
        self._next_request_id = 1
        self._telemetry_queue: list[tuple[int, float]] = []
        self._auto_active = bool(params.auto_offboard)
        self._auto_retry_at = -math.inf
        self._engaged = False  # an OFFBOARD of ours was accepted and not left since
        self._seen_offboard = False
        self._seen_armed = False
        self._expect_leave = False  # the operator asked for LAND / DISARM
        self._timesync_sent: dict[int, float] = {}
        self._ts_samples: deque[tuple[float, float]] = deque(maxlen=_TS_WINDOW)  # (rtt, offset)
        self._last_ts_reply = -math.inf
        self._outbox_list: list[Any] = []
        self._last_streaming = False
        self._new_command = False
        self._last_sp_t = -math.inf
        self._cmd_stamp_s: float | None = None
        # Low-priority frames may use what the plan gives the whole uplink, never more on average.
        self._bucket_rate = self.plan.uplink_Bps if self.plan.capacity_Bps > 0 else 0.0
        self._bucket = self._bucket_rate * 0.25
        self._bucket_t = self.t0

    # -- inputs from the stack ------------------------------------------------------------------
    def set_rates_thrust(self, t: float, thrust_body_N, omega_cmd_rad_s=None, stamp_s: float | None = None) -> bool:
        """cmd/thrust (body FLU, N) and cmd/angular_velocity (body FLU, rad/s); False if not finite.

        ``stamp_s``: the commands' stamp (sim time), sent as time_boot_ms with ``setpoint_time: stamp``.
        """
        thrust = np.asarray(thrust_body_N, dtype=float)
        if thrust.shape != (3,) or not np.all(np.isfinite(thrust)):
            return False
        if omega_cmd_rad_s is not None:
            omega = np.asarray(omega_cmd_rad_s, dtype=float)
            if omega.shape != (3,) or not np.all(np.isfinite(omega)):
                return False
            self._omega_flu = omega.copy()
        if not self._commands_fresh(t):
            self._fresh_since = float(t)
        self._thrust_flu = thrust.copy()
        self._cmd_t = float(t)
        self._cmd_stamp_s = None if stamp_s is None else float(stamp_s)
        self._new_command = True
        return True

    def set_angular_velocity(self, t: float, omega_cmd_rad_s) -> bool:
        omega = np.asarray(omega_cmd_rad_s, dtype=float)
        if omega.shape != (3,) or not np.all(np.isfinite(omega)):
            return False
        self._omega_flu = omega.copy()
        return True

    def set_attitude_setpoint(self, q_enu_flu) -> bool:
        """Reference attitude (w, x, y, z body->world) for the px4_attitude_thrust_body profile."""
        q = np.asarray(q_enu_flu, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
            return False
        self._q_sp = q / np.linalg.norm(q)
        return True

    def set_pose(self, t: float, t_capture: float, position_m, quaternion, velocity_m_s=None,
                 angular_velocity_rad_s=None) -> bool:
        """A mocap pose (or observer estimate): world ENU, (w, x, y, z) body FLU -> world.

        ``t_capture`` goes out as ODOMETRY.time_usec: give it on the bridge's clock (the one its
        TIMESYNC answers carry) for an FC that aligns it, or as the pose's stamp.
        """
        p = np.asarray(position_m, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return False
        v = None if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)
        w = None if angular_velocity_rad_s is None else np.asarray(angular_velocity_rad_s, dtype=float)
        self._pose = (float(t), float(t_capture), p.copy(), q / np.linalg.norm(q), v, w)
        return True

    # -- operator requests ------------------------------------------------------------------------
    def request(self, t: float, action: str) -> Request:
        """Queue an operator request (offboard | arm | disarm | land); its answer comes in ``result``."""
        if action not in ACTIONS:
            raise ValueError(f"unknown request {action!r}; valid: {', '.join(ACTIONS)}")
        return self._enqueue(t, action, auto=False)

    def request_offboard(self, t: float) -> Request:
        return self.request(t, "offboard")

    def result(self, request_id: int) -> Request | None:
        return self._results.get(request_id)

    def _enqueue(self, t: float, action: str, auto: bool) -> Request:
        req = Request(self._next_request_id, action, float(t), auto=auto)
        self._next_request_id += 1
        self._results[req.id] = req
        while len(self._results) > 64:
            self._results.pop(next(iter(self._results)))
        if action in ("disarm", "land"):
            # The operator takes the vehicle down: nothing queued before it may still go out.
            self._cancel_requests(t, f"superseded by the operator's {action}")
            self._auto_active = False
        self._requests.append(req)
        return req

    def _finish(self, t: float, req: Request, ok: bool, message: str, level: str | None = None) -> None:
        req.done, req.ok, req.message = True, bool(ok), message
        if req.auto and not ok:
            self._auto_retry_at = float(t) + self.params.refusal_retry_s
        self._event(t, level or ("info" if ok else "error"),
                    f"{'auto ' if req.auto else ''}{req.action}: {'done' if ok else 'failed'}: {message}")

    def _cancel_requests(self, t: float, why: str) -> None:
        while self._requests:
            self._finish(t, self._requests.popleft(), False, why, level="warn")
        pending = self._pending
        if pending is not None and pending.action != "telemetry":
            self._pending = None
            req = self._results.get(pending.request_id)
            if req is not None and not req.done:
                self._finish(t, req, False, why, level="warn")

    # -- messages from the FC ---------------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _is_fc(self, sys_id: int, comp_id: int) -> bool:
        return self.fc.system_id != 0 and sys_id == self.fc.system_id and comp_id == self.fc.component_id

    def handle(self, msg: Any, t: float) -> bool:
        """One decoded message; False when it was dropped (counted in ``rejected`` by reason)."""
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "HEARTBEAT" and not self._is_fc(src_sys, src_comp) and self._may_lock(msg, src_sys, src_comp):
            self.fc.system_id, self.fc.component_id = src_sys, src_comp
            self._event(t, "info", f"flight computer is system {src_sys} component {src_comp} "
                                   f"({P.autopilot_name(msg.autopilot)}, MAV_TYPE {msg.type})")
        if not self._is_fc(src_sys, src_comp):
            # Before the FC's first HEARTBEAT nobody is known to be it: its early telemetry waits too.
            self._reject("not_from_flight_computer" if self.fc.system_id else "before_flight_computer_heartbeat")
            return False
        if kind == "HEARTBEAT":
            if msg.autopilot == P.MAV_AUTOPILOT_INVALID:
                self._reject("not_from_flight_computer")
                return False
            self._on_heartbeat(msg, t)
        elif kind == "COMMAND_ACK":
            target_sys = int(getattr(msg, "target_system", 0) or 0)
            target_comp = int(getattr(msg, "target_component", 0) or 0)
            # 0 = not filled in (a MAVLink 1 era FC): taken as ours, as the MAVLink C library does.
            if target_sys not in (0, self.params.system_id) or target_comp not in (0, self.params.component_id):
                self._reject("ack_for_another_system")
                return False
            return self._on_ack(msg, t)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self.fc.last_status_text = text.rstrip("\x00")
            self.fc.last_status_severity = int(msg.severity)
            level = "error" if msg.severity <= P.MAV_SEVERITY_ERROR else (
                "warn" if msg.severity <= P.MAV_SEVERITY_WARNING else "info")
            self._event(t, level, f"flight computer: {self.fc.last_status_text}")
        elif kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            w = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
            if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6 and np.all(np.isfinite(w))):
                self._reject("non_finite_telemetry")
                return False
            self.fc.attitude = frames.quat_ned_frd_to_enu_flu(q / np.linalg.norm(q))
            self.fc.angular_velocity_rad_s = frames.frd_to_flu(w)
        elif kind == "HIGHRES_IMU":
            acc = np.array([msg.xacc, msg.yacc, msg.zacc], dtype=float)
            gyro = np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=float)
            if not (np.all(np.isfinite(acc)) and np.all(np.isfinite(gyro))):
                self._reject("non_finite_telemetry")
                return False
            self.fc.imu_accel_m_s2 = frames.frd_to_flu(acc)
            self.fc.imu_gyro_rad_s = frames.frd_to_flu(gyro)
            self.fc.imu_time_s = msg.time_usec * 1e-6
        elif kind == "BATTERY_STATUS":
            cells = [c for c in msg.voltages if c != 0xFFFF]
            if cells:
                self.fc.battery_voltage_v = sum(cells) / 1000.0
        elif kind == "ESC_STATUS":
            index = int(msg.index)
            if index >= self.params.esc_count:
                self._reject("esc_index_out_of_range")
                return False
            for k in range(min(4, self.params.esc_count - index)):
                self.fc.esc_rpm[index + k] = int(msg.rpm[k])
                self.fc.esc_voltage_v[index + k] = float(msg.voltage[k])
                self.fc.esc_current_a[index + k] = float(msg.current[k])
        elif kind == "TIMESYNC":
            return self._on_timesync(msg, t)
        return True

    def _may_lock(self, msg: Any, src_sys: int, src_comp: int) -> bool:
        """The FC is the configured system/component, else the first autopilot's HEARTBEAT (kept)."""
        p = self.params
        if msg.autopilot == P.MAV_AUTOPILOT_INVALID or msg.type in (P.MAV_TYPE_GCS, P.MAV_TYPE_ONBOARD_CONTROLLER):
            return False
        if p.target_system and src_sys != p.target_system:
            return False
        if p.target_component and src_comp != p.target_component:
            return False
        return self.fc.system_id == 0

    def _on_timesync(self, msg: Any, t: float) -> bool:
        if msg.tc1 == 0:
            # The FC asks: answer with our clock (the one ODOMETRY.time_usec uses) and its ts1 echoed.
            if t - self._last_ts_reply < 1.0 / _TIMESYNC_REPLY_MAX_HZ:
                self._reject("timesync_request_rate_limited")
                return False
            self._last_ts_reply = float(t)
            self.fc.timesync_replies += 1
            self._outbox_list.append(self.mod.MAVLink_timesync_message(
                self._clock_ns(t), int(msg.ts1), msg.get_srcSystem(), msg.get_srcComponent()))
            return True
        sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is None:
            self._reject("timesync_reply_unknown")
            return False
        rtt = t - sent
        if rtt < 0.0:
            self._reject("timesync_reply_unknown")
            return False
        # The FC read its clock (tc1) about half way through the round trip (symmetric link).
        offset = msg.tc1 * 1e-9 - 0.5 * (sent + t)
        self._ts_samples.append((rtt, offset))
        best = min(self._ts_samples)
        self.fc.timesync_rtt_s = best[0]
        self.fc.timesync_offset_s = best[1]
        one_way = 0.5 * rtt
        old = self.fc.link_latency_s
        self.fc.link_latency_s = one_way if not math.isfinite(old) else 0.7 * old + 0.3 * one_way
        return True

    @staticmethod
    def _clock_ns(t: float) -> int:
        return max(1, int(round(t * 1e9)))

    # -- autopilot -----------------------------------------------------------------------------------
    def autopilot_kind(self) -> str:
        """px4 | ardupilot (ArduCopter) | unsupported: from ``autopilot`` or the FC's HEARTBEAT."""
        forced = self.params.autopilot
        if forced == "px4":
            return "px4"
        if forced == "ardupilot":
            return "ardupilot"
        if self.fc.autopilot == P.MAV_AUTOPILOT_PX4:
            return "px4"
        if self.fc.autopilot == P.MAV_AUTOPILOT_ARDUPILOTMEGA and self.fc.mav_type in P.ARDUCOPTER_TYPES:
            return "ardupilot"
        return "unsupported"

    def _unsupported_reason(self) -> str:
        fc = self.fc
        if fc.autopilot == P.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return (f"flight computer runs ArduPilot on MAV_TYPE {fc.mav_type}, not a multicopter (ArduCopter): the "
                    "bridge knows no offboard mode for it; set mavlink.autopilot to override")
        return (f"flight computer autopilot {P.autopilot_name(fc.autopilot)}: the bridge knows offboard modes only "
                "for PX4 (OFFBOARD = custom main mode 6) and ArduCopter (GUIDED = 4); set mavlink.autopilot "
                "to px4 or ardupilot to override")

    def _mode_name(self) -> str:
        fc = self.fc
        if not fc.base_mode & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ""
        kind = self.autopilot_kind()
        if kind == "ardupilot":
            return P.arducopter_mode_name(fc.custom_mode)
        if kind == "px4":
            return P.px4_mode_name(fc.custom_mode)
        return f"custom mode {fc.custom_mode}"

    def _in_offboard_mode(self) -> bool:
        kind = self.autopilot_kind()
        if not self.fc.base_mode & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return False
        if kind == "px4":
            return P.px4_main_mode(self.fc.custom_mode) == P.PX4_MAIN_OFFBOARD
        if kind == "ardupilot":
            return int(self.fc.custom_mode) == P.ARDUCOPTER_GUIDED
        return False

    def _mode_command(self, which: str) -> tuple:
        """DO_SET_MODE parameters for offboard or land on this autopilot."""
        flag = float(P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.autopilot_kind() == "ardupilot":
            return (flag, float(P.ARDUCOPTER_GUIDED if which == "offboard" else P.ARDUCOPTER_LAND))
        if which == "offboard":
            return (flag, float(P.PX4_MAIN_OFFBOARD))
        return (flag, float(P.PX4_MAIN_AUTO), float(P.PX4_SUB_AUTO_LAND))

    def _offboard_name(self) -> str:
        return "GUIDED" if self.autopilot_kind() == "ardupilot" else "OFFBOARD"

    def _on_heartbeat(self, msg: Any, t: float) -> None:
        fc = self.fc
        was_connected = fc.connected
        old_mode, old_armed = fc.mode, fc.armed
        fc.last_heartbeat_s = float(t)
        fc.connected = True
        fc.autopilot = int(msg.autopilot)
        fc.mav_type = int(msg.type)
        fc.base_mode = int(msg.base_mode)
        fc.armed = bool(msg.base_mode & P.MAV_MODE_FLAG_SAFETY_ARMED)
        fc.custom_mode = int(msg.custom_mode)
        fc.system_status = int(msg.system_status)
        fc.mode = self._mode_name()
        if not was_connected:
            self._event(t, "info", f"flight computer {fc.system_id}/{fc.component_id} connected "
                                   f"({P.autopilot_name(fc.autopilot)}): mode {fc.mode or '?'}, "
                                   f"{'armed' if fc.armed else 'disarmed'}")
            if self.autopilot_kind() == "unsupported":
                self._event(t, "error", self._unsupported_reason() + "; setpoints stream, no mode is requested")
            self._pending = None
            # Setpoints (re)start flowing now: the pre-stream period counts from here.
            self._fresh_since = float(t)
            self._queue_telemetry_requests()
            if self.state in (WAITING, LINK_LOST):
                self._set_state(t, STREAMING, "flight computer heartbeat received")
        elif fc.mode != old_mode or fc.armed != old_armed:
            self._event(t, "info", f"flight computer now {fc.mode or '?'}, {'armed' if fc.armed else 'disarmed'}")
        in_offboard = self._in_offboard_mode()
        if self._engaged:
            self._seen_offboard |= in_offboard
            self._seen_armed |= fc.armed
            left = self._seen_offboard and not in_offboard
            disarmed = self._seen_armed and not fc.armed
            if left or disarmed:
                self._release(t, left, disarmed)
        if in_offboard and fc.armed and self._engaged and self._pending is None:
            self._set_state(t, ACTIVE, f"flight computer is armed in {self._offboard_name()}")
        elif self.state == ACTIVE and not (in_offboard and fc.armed):
            self._set_state(t, STREAMING, f"flight computer {fc.mode or '?'}, {'armed' if fc.armed else 'disarmed'}")

    def _release(self, t: float, left_mode: bool, disarmed: bool) -> None:
        """The FC left our offboard mode or disarmed: stop commanding, wait for the operator."""
        fc = self.fc
        self._engaged = False
        self._seen_offboard = self._seen_armed = False
        self._auto_active = False
        what = " and ".join(x for x in (f"left {self._offboard_name()} (now {fc.mode or '?'})" if left_mode else "",
                                        "disarmed" if disarmed else "") if x)
        if self._expect_leave:
            self._expect_leave = False
            self._set_state(t, STREAMING, f"flight computer {what}, as the operator asked")
            return
        self.counters["releases"] += 1
        self._cancel_requests(t, f"flight computer {what}")
        self._set_state(t, RELEASED, f"flight computer {what} (pilot, RC or failsafe): the bridge sends no mode or "
                                     "arming command until the operator asks (omni fc offboard)", level="warn")

    def _on_ack(self, msg: Any, t: float) -> bool:
        pending = self._pending
        if pending is None or msg.command != pending.command:
            self._reject("ack_unexpected")
            return False
        name = P.COMMAND_NAMES.get(pending.command, str(pending.command))
        if msg.result == P.MAV_RESULT_IN_PROGRESS:
            pending.sent_s = float(t)  # still working: keep waiting
            return True
        self._pending = None
        req = self._results.get(pending.request_id)
        if pending.action == "telemetry":
            if msg.result != P.MAV_RESULT_ACCEPTED:
                result = P.MAV_RESULT_NAMES.get(int(msg.result), str(msg.result))
                self._event(t, "info", f"flight computer did not take {name}({int(pending.params[0])}): "
                                       f"MAV_RESULT_{result}; it streams at its own rate")
            return True
        action = pending.action.removeprefix("auto:")
        if msg.result == P.MAV_RESULT_ACCEPTED:
            if action == "offboard":
                self._engaged = True
                self._seen_offboard = self._seen_armed = False
                self._expect_leave = False
                self._set_state(t, ACTIVE if self.fc.armed else STREAMING,
                                f"{self._offboard_name()} accepted")
                if req is not None and req.auto and self.params.auto_arm and not self.fc.armed:
                    self._requests.appendleft(Request(self._next_request_id, "arm", t, auto=True))
                    self._results[self._next_request_id] = self._requests[0]
                    self._next_request_id += 1
            elif action == "arm":
                self._set_state(t, ACTIVE if self._engaged else STREAMING, "armed")
            elif action in ("disarm", "land"):
                self._set_state(t, STREAMING, f"{action} accepted")
            if req is not None:
                self._finish(t, req, True, f"{name} accepted")
            if req is not None and req.auto and (action == "arm" or not self.params.auto_arm):
                self._auto_active = False  # the start-up intent is carried out: never again
            return True
        result = P.MAV_RESULT_NAMES.get(int(msg.result), str(msg.result))
        detail = f"; flight computer says: {self.fc.last_status_text}" if self.fc.last_status_text else ""
        self.counters["commands_refused"] += 1
        text = f"flight computer refused {name}: MAV_RESULT_{result}{detail}"
        if action in ("disarm", "land"):
            self._expect_leave = False
        self._auto_retry_at = float(t) + self.params.refusal_retry_s
        self._set_state(t, REFUSED, text, level="error")
        if req is not None:
            self._finish(t, req, False, text)
        return True

    # -- periodic output --------------------------------------------------------------------------
    def _spend(self, n_bytes: int) -> None:
        self._bucket -= n_bytes
        self.counters["bytes_planned"] += n_bytes

    def _room(self, n_bytes: int) -> bool:
        """Low-priority frames go only while the budget's byte bucket has room (no budget: always)."""
        if self._bucket_rate <= 0.0:
            return True
        if self._bucket >= n_bytes:
            return True
        self.counters["low_priority_deferred"] += 1
        return False

    def tick(self, t: float) -> list[Any]:
        """Everything due at time ``t``: heartbeat, setpoints, odometry, timesync, command (re)sends."""
        out: list[Any] = []
        p = self.params
        if self._bucket_rate > 0.0:
            self._bucket = min(self._bucket + (t - self._bucket_t) * self._bucket_rate, 0.25 * self._bucket_rate)
        self._bucket_t = float(t)
        if t >= self._next_hb:
            out.append(self.mod.MAVLink_heartbeat_message(
                P.MAV_TYPE_ONBOARD_CONTROLLER, P.MAV_AUTOPILOT_INVALID, 0, 0, P.MAV_STATE_ACTIVE, 3))
            self._next_hb = _advance(self._next_hb, t, 1.0 / p.heartbeat_rate_hz)
        self._supervise(t)
        if self.fc.connected:
            # Priority 1: setpoints.  A new command goes out at once (no added sampling delay); the grid
            # repeats the latest one at setpoint_rate_hz while no new one comes (a keep-alive, low
            # priority on a budgeted link); never faster than twice that rate on wall time.
            period = 1.0 / p.setpoint_rate_hz
            burst_ok = p.setpoint_time == "stamp" or t - self._last_sp_t >= 0.5 * period
            fresh = self._new_command and burst_ok
            if fresh or (t >= self._next_sp and (self._new_command or self._room(self._size["sp"]))):
                self._next_sp = t + period if self._new_command else _advance(self._next_sp, t, period)
                self._new_command = False
                sp = self._setpoint_message(t)
                if sp is not None:
                    out.append(sp)
                    self._spend(self._size["sp"])
                    self._last_sp_t = float(t)
            # Priority 2: commands and answers (ACK waits, TIMESYNC replies).
            out.extend(self._sequence(t))
            # Priority 3: ODOMETRY decimated to the plan, TIMESYNC requests.
            rate = self.plan.odometry_rate_hz
            if rate > 0 and t >= self._next_odom and self._room(self._size["odom"]):
                self._next_odom = _advance(self._next_odom, t, 1.0 / rate)
                odom = self._odometry_message(t)
                if odom is not None:
                    out.append(odom)
                    self._spend(self._size["odom"])
            if p.timesync_rate_hz > 0 and t >= self._next_ts and self._room(self._size["ts"]):
                ts1 = self._clock_ns(t)
                self._timesync_sent = {k: v for k, v in self._timesync_sent.items() if t - v < 5.0}
                self._timesync_sent[ts1] = float(t)
                out.append(self.mod.MAVLink_timesync_message(0, ts1, self.fc.system_id, self.fc.component_id))
                self._spend(self._size["ts"])
                self._next_ts = _advance(self._next_ts, t, 1.0 / p.timesync_rate_hz)
        else:
            out.extend(self._drain_outbox())
        return out

    def _supervise(self, t: float) -> None:
        fc = self.fc
        if fc.connected and t - fc.last_heartbeat_s > self.params.heartbeat_timeout_s:
            fc.connected = False
            if self._pending is not None and self._pending.action != "telemetry":
                req = self._results.get(self._pending.request_id)
                if req is not None and not req.done:
                    self._finish(t, req, False, "link lost before the flight computer answered")
            self._pending = None
            self.counters["link_losses"] += 1
            self._set_state(t, LINK_LOST,
                            f"link lost: no HEARTBEAT from flight computer {fc.system_id}/"
                            f"{fc.component_id} for {t - fc.last_heartbeat_s:.1f} s "
                            f"(timeout {self.params.heartbeat_timeout_s:g} s); setpoint streaming stopped",
                            level="error")

    def _commands_fresh(self, t: float) -> bool:
        return self._thrust_flu is not None and (t - self._cmd_t) <= self.params.input_timeout_s

    @property
    def streaming(self) -> bool:
        """True while setpoints go out (connected, fresh commands)."""
        return self.fc.connected and self._last_streaming

    @property
    def engaged(self) -> bool:
        """An OFFBOARD (GUIDED) of ours was accepted and the FC has not left it since."""
        return self._engaged

    def _setpoint_message(self, t: float) -> Any | None:
        if not self._commands_fresh(t):
            if self._last_streaming:
                self._event(t, "warn", f"offboard commands stale (> {self.params.input_timeout_s:g} s): "
                                       "setpoint streaming paused")
            self._last_streaming = False
            return None
        if self.params.profile == "px4_attitude_thrust_body" and self._q_sp is None:
            return None
        p = self.params
        self._last_streaming = True
        thrust_frd = frames.flu_to_frd(self._thrust_flu)
        thrust_body, saturated = frames.normalise_thrust(thrust_frd, p.thrust_scale_N)
        if np.any(np.abs(thrust_body) > p.max_thrust_body):
            thrust_body = np.clip(thrust_body, -p.max_thrust_body, p.max_thrust_body)
            saturated = True
        if saturated:
            self.counters["thrust_saturated"] += 1
        collective = float(np.clip(-thrust_body[2], -1.0, 1.0))
        if p.profile == "rates_thrust_body":
            mask = P.TYPEMASK_THRUST_BODY_SET | P.TYPEMASK_ATTITUDE_IGNORE
            q = [1.0, 0.0, 0.0, 0.0]
            rates = frames.flu_to_frd(self._omega_flu)
            if np.any(np.abs(rates) > p.max_body_rate_rad_s):
                rates = np.clip(rates, -p.max_body_rate_rad_s, p.max_body_rate_rad_s)
                self.counters["rates_clamped"] += 1
        else:
            mask = P.TYPEMASK_THRUST_BODY_SET | P.TYPEMASK_BODY_RATES_IGNORE
            q = [float(x) for x in frames.quat_enu_flu_to_ned_frd(self._q_sp)]
            rates = np.zeros(3)
        self.counters["setpoints_sent"] += 1
        if p.setpoint_time == "stamp" and self._cmd_stamp_s is not None:
            boot_ms = int(round(max(0.0, self._cmd_stamp_s) * 1000.0)) & 0xFFFFFFFF
        else:
            boot_ms = self._boot_ms(t)
        return self.mod.MAVLink_set_attitude_target_message(
            boot_ms, self.fc.system_id, self.fc.component_id, mask, q,
            float(rates[0]), float(rates[1]), float(rates[2]), collective, [float(x) for x in thrust_body])

    def _odometry_message(self, t: float) -> Any | None:
        if self._pose is None:
            return None
        t_rx, t_cap, p, q, v, w = self._pose
        if t - t_rx > self.params.pose_timeout_s or self._last_pose_key == (t_rx, t_cap):
            return None
        self._last_pose_key = (t_rx, t_cap)
        p_ned = frames.enu_to_ned(p)
        q_ned = frames.quat_enu_flu_to_ned_frd(q)
        nan = float("nan")
        if v is not None:
            # child_frame_id BODY_FRD: the twist is expressed in the body frame.
            from omni_model.rotation import quat_to_matrix

            v_body = frames.flu_to_frd(quat_to_matrix(q).T @ v)
        else:
            v_body = np.array([nan, nan, nan])
        w_frd = frames.flu_to_frd(w) if w is not None else np.array([nan, nan, nan])
        cov_unknown = [nan] + [0.0] * 20
        self.counters["odometry_sent"] += 1
        # ArduPilot takes external odometry only in LOCAL_FRD (a z-down local frame; ours is north-east-
        # down, which is one); PX4 takes LOCAL_NED with estimator VISION.
        frame = P.MAV_FRAME_LOCAL_FRD if self.autopilot_kind() == "ardupilot" else P.MAV_FRAME_LOCAL_NED
        return self.mod.MAVLink_odometry_message(
            int(max(t_cap, 0.0) * 1e6), frame, P.MAV_FRAME_BODY_FRD,
            float(p_ned[0]), float(p_ned[1]), float(p_ned[2]), [float(x) for x in q_ned],
            float(v_body[0]), float(v_body[1]), float(v_body[2]),
            float(w_frd[0]), float(w_frd[1]), float(w_frd[2]), cov_unknown, cov_unknown,
            0, P.MAV_ESTIMATOR_TYPE_VISION, 0)

    def _queue_telemetry_requests(self) -> None:
        if not self.params.request_telemetry:
            return
        self._telemetry_queue = [(mid, rate) for mid, rate in sorted(self.plan.telemetry_rates_hz.items())]

    def _sequence(self, t: float) -> list[Any]:
        p = self.params
        pending = self._pending
        if pending is not None:
            if t - pending.sent_s < p.ack_timeout_s:
                return self._drain_outbox()
            name = P.COMMAND_NAMES.get(pending.command, str(pending.command))
            if pending.attempts <= pending.retries:
                pending.attempts += 1
                pending.sent_s = float(t)
                self._outbox_list.append(self._command_message(pending.command, pending.params, pending.attempts - 1))
                self.counters["commands_sent"] += 1
                if pending.action != "telemetry":
                    self._event(t, "warn", f"no COMMAND_ACK for {name}; retransmission {pending.attempts - 1}")
                return self._drain_outbox()
            self._pending = None
            if pending.action == "telemetry":
                self._event(t, "info", f"no COMMAND_ACK for {name}({int(pending.params[0])}); the flight computer "
                                       "streams at its own rate")
                return self._drain_outbox()
            self.counters["commands_timed_out"] += 1
            self._auto_retry_at = float(t) + p.refusal_retry_s
            text = f"no COMMAND_ACK for {name} after {pending.attempts} attempts ({p.ack_timeout_s:g} s each)"
            self._set_state(t, REFUSED, text, level="error")
            req = self._results.get(pending.request_id)
            if req is not None and not req.done:
                self._finish(t, req, False, text)
            return self._drain_outbox()
        if self._auto_active and not self._requests and t >= self._auto_retry_at and self.fc.connected and \
                self._commands_fresh(t) and t - self._fresh_since >= p.pre_stream_s:
            # The start-up intent (simulation): OFFBOARD, then ARM; a refusal is asked again later.
            if not self._in_offboard_mode():
                self._enqueue(t, "offboard", auto=True)
            elif p.auto_arm and not self.fc.armed:
                self._engaged = True
                self._enqueue(t, "arm", auto=True)
            else:
                self._engaged = True
                self._auto_active = False
        if self._requests:
            self._start_request(t, self._requests[0])
        elif self._telemetry_queue:
            mid, rate = self._telemetry_queue.pop(0)
            interval_us = -1.0 if rate <= 0 else 1e6 / rate  # -1 = stop streaming it
            self._send_command(t, P.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), interval_us), "telemetry", 0, 1)
        return self._drain_outbox()

    def _start_request(self, t: float, req: Request) -> None:
        """Send the request at the head of the queue, wait for its preconditions, or fail it."""
        p = self.params
        fc = self.fc
        if t - req.t > p.request_timeout_s:
            self._requests.popleft()
            why = "flight computer not connected" if not fc.connected else (
                "no fresh offboard commands (cmd/thrust + cmd/angular_velocity within "
                f"{p.input_timeout_s:g} s) to stream for {p.pre_stream_s:g} s first")
            self._finish(t, req, False, f"not sent within {p.request_timeout_s:g} s: {why}")
            return
        if not fc.connected:
            return
        if self.autopilot_kind() == "unsupported":
            self._requests.popleft()
            if req.auto:
                self._auto_active = False  # asking again cannot help
            self._finish(t, req, False, self._unsupported_reason())
            return
        action = req.action
        tag = ("auto:" if req.auto else "") + action
        if action == "offboard":
            if self._in_offboard_mode():
                self._requests.popleft()
                self._engaged = True
                self._finish(t, req, True, f"already in {self._offboard_name()}")
                return
            if not self._commands_fresh(t) or t - self._fresh_since < p.pre_stream_s:
                return  # the FC wants setpoints streaming first (PX4: > 1 s); wait, up to request_timeout_s
            self._requests.popleft()
            self._send_command(t, P.MAV_CMD_DO_SET_MODE, self._mode_command("offboard"), tag, req.id)
            self._set_state(t, SET_MODE, f"requesting {self._offboard_name()}")
        elif action == "arm":
            self._requests.popleft()
            if fc.armed:
                self._finish(t, req, True, "already armed")
                return
            self._send_command(t, P.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), tag, req.id)
            self._set_state(t, ARMING, "arming")
        elif action == "disarm":
            self._requests.popleft()
            self._expect_leave = True
            self._send_command(t, P.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), tag, req.id)
            self._set_state(t, ARMING, "disarming")
        elif action == "land":
            self._requests.popleft()
            self._expect_leave = True
            self._send_command(t, P.MAV_CMD_DO_SET_MODE, self._mode_command("land"), tag, req.id)
            self._set_state(t, SET_MODE, "requesting LAND")

    # -- helpers ----------------------------------------------------------------------------------
    def _send_command(self, t: float, command: int, params: tuple, action: str, request_id: int = 0,
                      retries: int | None = None) -> None:
        retries = self.params.command_retries if retries is None else retries
        self._pending = _Pending(command, params, float(t), 1, action, request_id, retries)
        self._outbox_list.append(self._command_message(command, params, 0))
        self.counters["commands_sent"] += 1

    def _drain_outbox(self) -> list[Any]:
        box, self._outbox_list = self._outbox_list, []
        return box

    def _command_message(self, command: int, params: tuple, confirmation: int) -> Any:
        values = list(params) + [0.0] * (7 - len(params))
        return self.mod.MAVLink_command_long_message(self.fc.system_id, self.fc.component_id,
                                                     command, min(confirmation, 255), *values)

    def _boot_ms(self, t: float) -> int:
        return int(max(0.0, t - self.t0) * 1000.0) & 0xFFFFFFFF

    def _set_state(self, t: float, state: str, reason: str, level: str = "info") -> None:
        if state != self.state or reason != self.reason:
            self.state = state
            self.reason = reason
            self._event(t, level, f"[{state}] {reason}")

    def _event(self, t: float, level: str, text: str) -> None:
        self.events.append((float(t), level, text))
        if len(self.events) > 200:
            del self.events[:-200]

    def drain_events(self) -> list[tuple[float, str, str]]:
        events, self.events = self.events, []
        return events


def _advance(next_t: float, t: float, period: float) -> float:
    """Next deadline on a fixed grid; after a stall, restart from now instead of bursting."""
    next_t += period
    return next_t if next_t > t else t + period
