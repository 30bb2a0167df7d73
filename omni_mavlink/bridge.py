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
thrust is normalised by ``thrust_scale_N`` (both ends must agree; see frames.default_thrust_scale).
The scalar ``thrust`` field carries the upward collective share (-thrust_body_z) for receivers that
only read it.

Sequence (PX4 offboard rules): wait for the FC HEARTBEAT; stream setpoints for ``pre_stream_s``;
MAV_CMD_DO_SET_MODE(1, 6 = OFFBOARD); then MAV_CMD_COMPONENT_ARM_DISARM(1); each command waits
``ack_timeout_s`` for its COMMAND_ACK and is retransmitted (confirmation + 1) up to
``command_retries`` times.  A refusal (DENIED, FAILED, ...) or a missing ACK is reported with the
command, the result and the FC's last STATUSTEXT, and retried only after ``refusal_retry_s``.

Supervision: no FC HEARTBEAT for ``heartbeat_timeout_s`` -> link lost: reported, setpoint and odometry
streaming stop (our heartbeat continues, so the link can come back); the next FC HEARTBEAT restores
the link and the sequence resumes from wherever the FC is.  Commands older than ``input_timeout_s``
are not streamed: the FC's own setpoint timeout then puts it into its safe state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omni_model.params import ParameterError, spec, validate
from omni_mavlink import frames
from omni_mavlink import protocol as P

PROFILES = ("rates_thrust_body", "px4_attitude_thrust_body")
SETPOINT_TIMES = ("wall", "stamp")

# Sequence states, in order.
WAITING = "waiting_heartbeat"
STREAMING = "streaming"
SET_MODE = "set_mode"
ARMING = "arming"
ACTIVE = "active"
REFUSED = "refused"
LINK_LOST = "link_lost"


@dataclass(frozen=True)
class BridgeParams:
    """Identity, rates, timeouts and profile of the offboard MAVLink bridge."""

    thrust_scale_N: float = spec("force that maps to thrust_body = 1 (both ends must agree)", "N", 0.0, 1e5,
                                 exclusive_minimum=True, default=28.8675)
    profile: str = spec("rates_thrust_body | px4_attitude_thrust_body (module docstring)", "",
                        default="rates_thrust_body")
    system_id: int = spec("our system id (a companion shares the vehicle's)", "", 1, 255, default=1)
    component_id: int = spec("our component id (MAV_COMP_ID_ONBOARD_COMPUTER = 191)", "", 1, 255, default=191)
    target_system: int = spec("flight computer system id", "", 1, 255, default=1)
    target_component: int = spec("flight computer component id", "", 1, 255, default=1)
    heartbeat_rate_hz: float = spec("our HEARTBEAT rate", "Hz", 0.1, 50.0, default=1.0)
    setpoint_rate_hz: float = spec("SET_ATTITUDE_TARGET rate (PX4 needs > 2 Hz)", "Hz", 2.5, 500.0, default=50.0)
    odometry_rate_hz: float = spec("ODOMETRY (mocap) forwarding rate; 0 = off; fit the radio", "Hz", 0.0, 500.0,
                                   default=30.0)
    timesync_rate_hz: float = spec("TIMESYNC request rate (latency estimate); 0 = off", "Hz", 0.0, 50.0,
                                   default=1.0)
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
    refusal_retry_s: float = spec("after a refusal, ask again after this long", "s", 0.1, 3600.0, default=5.0)
    auto_offboard: bool = spec("request OFFBOARD and arm once setpoints stream", "", default=True)
    auto_arm: bool = spec("arm after OFFBOARD is accepted", "", default=True)
    setpoint_time: str = spec("time_boot_ms of SET_ATTITUDE_TARGET: wall (ms since the bridge started) | stamp (the "
                              "command's stamp in ms, sim time; every command is sent at once, so a lockstep "
                              "fc_endpoint can place each on the offboard tick it answers)", "", default="wall")

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ParameterError(f"mavlink.profile = {self.profile!r}; valid: {', '.join(PROFILES)}")
        if self.setpoint_time not in SETPOINT_TIMES:
            raise ParameterError(f"mavlink.setpoint_time = {self.setpoint_time!r}; valid: {', '.join(SETPOINT_TIMES)}")
        validate(self, "mavlink.")


@dataclass
class FcStatus:
    """What the bridge knows about the flight computer (omni_msgs/FlightComputerStatus and telemetry)."""

    connected: bool = False
    armed: bool = False
    mode: str = ""
    custom_mode: int = 0
    system_status: int = 0
    autopilot: int = -1
    last_heartbeat_s: float = -math.inf
    battery_voltage_v: float = math.nan
    link_latency_s: float = math.nan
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


class OffboardBridge:
    """Pure bridge core; ``module`` is the generated dialect (omni_mavlink.dialect.load())."""

    def __init__(self, params: BridgeParams, module: Any, start_time_s: float = 0.0) -> None:
        self.params = params
        self.mod = module
        self.t0 = float(start_time_s)
        self.fc = FcStatus()
        self.state = WAITING
        self.reason = "waiting for the flight computer's HEARTBEAT"
        self.events: list[tuple[float, str, str]] = []  # (t, level, text), drained by the caller
        self.counters = {"setpoints_sent": 0, "odometry_sent": 0, "thrust_saturated": 0,
                         "commands_refused": 0, "commands_timed_out": 0, "link_losses": 0}
        self._thrust_flu: np.ndarray | None = None
        self._omega_flu = np.zeros(3)
        self._q_sp: np.ndarray | None = None
        self._cmd_t = -math.inf
        self._fresh_since = math.inf
        self._pose: tuple | None = None  # (t_received, t_capture, p, q, v_world | None, omega | None)
        self._pose_sent_t = -math.inf
        self._last_pose_key = None
        self._next_hb = self.t0
        self._next_sp = self.t0
        self._next_odom = self.t0
        self._next_ts = self.t0
        self._pending: _Pending | None = None
        self._refused_at = -math.inf
        self._timesync_sent: dict[int, float] = {}
        self._outbox_list: list[Any] = []
        self._last_streaming = False
        self._new_command = False
        self._last_sp_t = -math.inf
        self._cmd_stamp_s: float | None = None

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
        """A mocap pose (or observer estimate): world ENU, (w, x, y, z) body FLU -> world."""
        p = np.asarray(position_m, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return False
        v = None if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)
        w = None if angular_velocity_rad_s is None else np.asarray(angular_velocity_rad_s, dtype=float)
        self._pose = (float(t), float(t_capture), p.copy(), q / np.linalg.norm(q), v, w)
        return True

    def request_offboard(self, t: float) -> None:
        """Ask again after a refusal (e.g. an operator's retry)."""
        if self.state == REFUSED:
            self._set_state(t, STREAMING, "retry requested")
        self._refused_at = -math.inf

    # -- messages from the FC ---------------------------------------------------------------------
    def handle(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        from_fc = src_sys == self.params.target_system and src_comp == self.params.target_component
        if kind == "HEARTBEAT":
            if from_fc and msg.autopilot != P.MAV_AUTOPILOT_INVALID:
                self._on_heartbeat(msg, t)
            return
        if not from_fc:
            return
        if kind == "COMMAND_ACK":
            self._on_ack(msg, t)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self.fc.last_status_text = text.rstrip("\x00")
            self.fc.last_status_severity = int(msg.severity)
            level = "error" if msg.severity <= P.MAV_SEVERITY_ERROR else (
                "warn" if msg.severity <= P.MAV_SEVERITY_WARNING else "info")
            self._event(t, level, f"flight computer: {self.fc.last_status_text}")
        elif kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6:
                self.fc.attitude = frames.quat_ned_frd_to_enu_flu(q)
                self.fc.angular_velocity_rad_s = frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        elif kind == "HIGHRES_IMU":
            self.fc.imu_accel_m_s2 = frames.frd_to_flu([msg.xacc, msg.yacc, msg.zacc])
            self.fc.imu_gyro_rad_s = frames.frd_to_flu([msg.xgyro, msg.ygyro, msg.zgyro])
            self.fc.imu_time_s = msg.time_usec * 1e-6
        elif kind == "BATTERY_STATUS":
            cells = [c for c in msg.voltages if c != 0xFFFF]
            if cells:
                self.fc.battery_voltage_v = sum(cells) / 1000.0
        elif kind == "ESC_STATUS":
            for k in range(4):
                self.fc.esc_rpm[msg.index + k] = int(msg.rpm[k])
                self.fc.esc_voltage_v[msg.index + k] = float(msg.voltage[k])
                self.fc.esc_current_a[msg.index + k] = float(msg.current[k])
        elif kind == "TIMESYNC":
            if msg.tc1 != 0 and msg.ts1 in self._timesync_sent:
                rtt = t - self._timesync_sent.pop(msg.ts1)
                if rtt >= 0.0:
                    one_way = 0.5 * rtt
                    old = self.fc.link_latency_s
                    self.fc.link_latency_s = one_way if not math.isfinite(old) else 0.7 * old + 0.3 * one_way

    def _on_heartbeat(self, msg: Any, t: float) -> None:
        fc = self.fc
        was_connected = fc.connected
        fc.last_heartbeat_s = float(t)
        fc.connected = True
        fc.autopilot = int(msg.autopilot)
        fc.armed = bool(msg.base_mode & P.MAV_MODE_FLAG_SAFETY_ARMED)
        fc.custom_mode = int(msg.custom_mode)
        fc.system_status = int(msg.system_status)
        fc.mode = P.px4_mode_name(msg.custom_mode) if msg.base_mode & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else ""
        if not was_connected:
            self._event(t, "info", f"flight computer {self.params.target_system}/{self.params.target_component} "
                                   f"connected: mode {fc.mode or '?'}, {'armed' if fc.armed else 'disarmed'}")
            self._set_state(t, STREAMING, "flight computer heartbeat received")
            self._pending = None
            # Setpoints (re)start flowing now: the pre-stream period counts from here.
            self._fresh_since = float(t)
        if self.state == ACTIVE and not self._fc_offboard_armed():
            self._set_state(t, STREAMING, f"flight computer left offboard: mode {fc.mode}, "
                                          f"{'armed' if fc.armed else 'disarmed'}")

    def _fc_offboard_armed(self) -> bool:
        return P.px4_main_mode(self.fc.custom_mode) == P.PX4_MAIN_OFFBOARD and self.fc.armed

    def _on_ack(self, msg: Any, t: float) -> None:
        pending = self._pending
        if pending is None or msg.command != pending.command:
            return
        name = P.COMMAND_NAMES.get(pending.command, str(pending.command))
        if msg.result == P.MAV_RESULT_IN_PROGRESS:
            pending.sent_s = float(t)  # still working: keep waiting
            return
        self._pending = None
        if msg.result == P.MAV_RESULT_ACCEPTED:
            if pending.command == P.MAV_CMD_DO_SET_MODE:
                self.fc.custom_mode = P.px4_custom_mode(P.PX4_MAIN_OFFBOARD)
                self.fc.mode = "OFFBOARD"
                if self.params.auto_arm and not self.fc.armed:
                    self._send_command(t, P.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
                    self._set_state(t, ARMING, "OFFBOARD accepted; arming")
                else:
                    self._set_state(t, ACTIVE if self.fc.armed else STREAMING, "OFFBOARD accepted")
            elif pending.command == P.MAV_CMD_COMPONENT_ARM_DISARM:
                self.fc.armed = True
                self._set_state(t, ACTIVE, "armed in OFFBOARD")
            return
        result = P.MAV_RESULT_NAMES.get(int(msg.result), str(msg.result))
        detail = f"; flight computer says: {self.fc.last_status_text}" if self.fc.last_status_text else ""
        self.counters["commands_refused"] += 1
        self._refused_at = float(t)
        self._set_state(t, REFUSED, f"flight computer refused {name}: MAV_RESULT_{result}{detail}", level="error")

    # -- periodic output --------------------------------------------------------------------------
    def tick(self, t: float) -> list[Any]:
        """Everything due at time ``t``: heartbeat, setpoints, odometry, timesync, command (re)sends."""
        out: list[Any] = []
        p = self.params
        if t >= self._next_hb:
            out.append(self.mod.MAVLink_heartbeat_message(
                P.MAV_TYPE_ONBOARD_CONTROLLER, P.MAV_AUTOPILOT_INVALID, 0, 0, P.MAV_STATE_ACTIVE, 3))
            self._next_hb = _advance(self._next_hb, t, 1.0 / p.heartbeat_rate_hz)
        self._supervise(t)
        if self.fc.connected:
            if p.timesync_rate_hz > 0 and t >= self._next_ts:
                ts1 = int(t * 1e9)
                self._timesync_sent = {k: v for k, v in self._timesync_sent.items() if t - v < 5.0}
                self._timesync_sent[ts1] = float(t)
                out.append(self.mod.MAVLink_timesync_message(0, ts1, p.target_system, p.target_component))
                self._next_ts = _advance(self._next_ts, t, 1.0 / p.timesync_rate_hz)
            # A new command goes out at once (no added sampling delay), the grid keeps the stream alive
            # at setpoint_rate_hz; never faster than twice that rate (radio budget).
            period = 1.0 / p.setpoint_rate_hz
            # With setpoint_time stamp every command goes out (a lockstep FC waits for each one).
            burst_ok = p.setpoint_time == "stamp" or t - self._last_sp_t >= 0.5 * period
            if t >= self._next_sp or (self._new_command and burst_ok):
                self._next_sp = t + period if self._new_command else _advance(self._next_sp, t, period)
                self._new_command = False
                sp = self._setpoint_message(t)
                if sp is not None:
                    out.append(sp)
                    self._last_sp_t = float(t)
            if p.odometry_rate_hz > 0 and t >= self._next_odom:
                self._next_odom = _advance(self._next_odom, t, 1.0 / p.odometry_rate_hz)
                odom = self._odometry_message(t)
                if odom is not None:
                    out.append(odom)
            out.extend(self._sequence(t))
        return out

    def _supervise(self, t: float) -> None:
        fc = self.fc
        if fc.connected and t - fc.last_heartbeat_s > self.params.heartbeat_timeout_s:
            fc.connected = False
            self._pending = None
            self.counters["link_losses"] += 1
            self._set_state(t, LINK_LOST,
                            f"link lost: no HEARTBEAT from flight computer {self.params.target_system}/"
                            f"{self.params.target_component} for {t - fc.last_heartbeat_s:.1f} s "
                            f"(timeout {self.params.heartbeat_timeout_s:g} s); setpoint streaming stopped",
                            level="error")

    def _commands_fresh(self, t: float) -> bool:
        return self._thrust_flu is not None and (t - self._cmd_t) <= self.params.input_timeout_s

    @property
    def streaming(self) -> bool:
        """True while setpoints go out (connected, fresh commands)."""
        return self.fc.connected and self._last_streaming

    def _setpoint_message(self, t: float) -> Any | None:
        if not self._commands_fresh(t):
            if self._last_streaming:
                self._event(t, "warn", f"offboard commands stale (> {self.params.input_timeout_s:g} s): "
                                       "setpoint streaming paused")
            self._last_streaming = False
            return None
        if self.params.profile == "px4_attitude_thrust_body" and self._q_sp is None:
            return None
        self._last_streaming = True
        thrust_frd = frames.flu_to_frd(self._thrust_flu)
        thrust_body, saturated = frames.normalise_thrust(thrust_frd, self.params.thrust_scale_N)
        if saturated:
            self.counters["thrust_saturated"] += 1
        collective = float(np.clip(-thrust_body[2], -1.0, 1.0))
        if self.params.profile == "rates_thrust_body":
            mask = P.TYPEMASK_THRUST_BODY_SET | P.TYPEMASK_ATTITUDE_IGNORE
            q = [1.0, 0.0, 0.0, 0.0]
            rates = frames.flu_to_frd(self._omega_flu)
        else:
            mask = P.TYPEMASK_THRUST_BODY_SET | P.TYPEMASK_BODY_RATES_IGNORE
            q = [float(x) for x in frames.quat_enu_flu_to_ned_frd(self._q_sp)]
            rates = np.zeros(3)
        self.counters["setpoints_sent"] += 1
        if self.params.setpoint_time == "stamp" and self._cmd_stamp_s is not None:
            boot_ms = int(round(max(0.0, self._cmd_stamp_s) * 1000.0)) & 0xFFFFFFFF
        else:
            boot_ms = self._boot_ms(t)
        return self.mod.MAVLink_set_attitude_target_message(
            boot_ms, self.params.target_system, self.params.target_component, mask, q,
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
        return self.mod.MAVLink_odometry_message(
            int(max(t_cap, 0.0) * 1e6), P.MAV_FRAME_LOCAL_NED, P.MAV_FRAME_BODY_FRD,
            float(p_ned[0]), float(p_ned[1]), float(p_ned[2]), [float(x) for x in q_ned],
            float(v_body[0]), float(v_body[1]), float(v_body[2]),
            float(w_frd[0]), float(w_frd[1]), float(w_frd[2]), cov_unknown, cov_unknown,
            0, P.MAV_ESTIMATOR_TYPE_VISION, 0)

    def _sequence(self, t: float) -> list[Any]:
        p = self.params
        out: list[Any] = []
        pending = self._pending
        if pending is not None:
            if t - pending.sent_s >= p.ack_timeout_s:
                name = P.COMMAND_NAMES.get(pending.command, str(pending.command))
                if pending.attempts <= p.command_retries:
                    pending.attempts += 1
                    pending.sent_s = float(t)
                    out.append(self._command_message(pending.command, pending.params, pending.attempts - 1))
                    self._event(t, "warn", f"no COMMAND_ACK for {name}; retransmission {pending.attempts - 1}")
                else:
                    self._pending = None
                    self.counters["commands_timed_out"] += 1
                    self._refused_at = float(t)
                    self._set_state(t, REFUSED, f"no COMMAND_ACK for {name} after {pending.attempts} attempts "
                                                f"({p.ack_timeout_s:g} s each)", level="error")
            out.extend(self._drain_outbox())
            return out
        if not p.auto_offboard or not self._commands_fresh(t):
            return self._drain_outbox()
        if self.state == REFUSED:
            if t - self._refused_at < p.refusal_retry_s:
                return self._drain_outbox()
            self._set_state(t, STREAMING, "retrying after refusal")
        if self._fc_offboard_armed():
            if self.state != ACTIVE:
                self._set_state(t, ACTIVE, "flight computer is armed in OFFBOARD")
            return self._drain_outbox()
        if t - self._fresh_since < p.pre_stream_s:
            return self._drain_outbox()
        if P.px4_main_mode(self.fc.custom_mode) != P.PX4_MAIN_OFFBOARD:
            self._send_command(t, P.MAV_CMD_DO_SET_MODE, (float(P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                                          float(P.PX4_MAIN_OFFBOARD)))
            self._set_state(t, SET_MODE, "requesting OFFBOARD")
        elif p.auto_arm and not self.fc.armed:
            self._send_command(t, P.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            self._set_state(t, ARMING, "arming")
        out.extend(self._drain_outbox())
        return out

    # -- helpers ----------------------------------------------------------------------------------
    def _send_command(self, t: float, command: int, params: tuple) -> None:
        self._pending = _Pending(command, params, float(t), 1)
        self._outbox_list.append(self._command_message(command, params, 0))

    def _drain_outbox(self) -> list[Any]:
        box, self._outbox_list = self._outbox_list, []
        return box

    def _command_message(self, command: int, params: tuple, confirmation: int) -> Any:
        values = list(params) + [0.0] * (7 - len(params))
        return self.mod.MAVLink_command_long_message(self.params.target_system, self.params.target_component,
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
