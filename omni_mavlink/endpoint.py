"""The flight-computer (FC) side of the MAVLink link, as a pure core (no sockets, explicit time).

:class:`FlightComputer` plays a Pixhawk-class autopilot towards the bridge: it answers DO_SET_MODE and
ARM with COMMAND_ACK (accepting or refusing, with a STATUSTEXT naming the reason), takes
SET_ATTITUDE_TARGET setpoints (both profiles of :mod:`omni_mavlink.bridge`), answers TIMESYNC, and
builds its telemetry (HEARTBEAT, ATTITUDE_QUATERNION, HIGHRES_IMU, BATTERY_STATUS, ESC_STATUS).
Its output per rate-loop tick is the command for the onboard 500 Hz loop: body thrust (N, FLU) and
body rate (rad/s, FLU) -- :meth:`FlightComputer.command`.  The caller (``fc_endpoint``) feeds that to
:class:`omni_allocator.rate.OnboardRateLoop` and the plant.

Modes (PX4 custom modes, so PX4 tools read them): MANUAL at boot (disarmed, motors off); OFFBOARD;
AUTO.LOITER (hold) and AUTO.LAND (descend) for the failsafe.  Arming is refused unless the FC is in
OFFBOARD (we have no pilot), or when ``refuse_arm_reason`` is set (a stand-in for a failed preflight
check).  OFFBOARD is refused unless setpoints have been streaming for ``offboard_min_stream_s``.

Failsafe (PX4's offboard-loss behaviour, COM_OF_LOSS_T then a hold and a land): armed in OFFBOARD and
no setpoint for ``setpoint_timeout_s`` -> AUTO.LOITER: position hold at the position and attitude of
the moment of loss, for ``hold_s``; then AUTO.LAND: descend at ``descend_speed_m_s`` keeping that
attitude until ``ground_z_m + land_height_m``, then disarm.  Each transition is reported with a
STATUSTEXT and shows in the HEARTBEAT (custom_mode, system_status CRITICAL).  The failsafe uses the
stack's own cores (PositionController eq. 57 and AttitudeController eq. 65) on the FC's state estimate;
setpoints arriving during the failsafe are ignored until OFFBOARD is requested again (as PX4 does).

A companion whose HEARTBEAT stops for ``companion_timeout_s`` is reported (STATUSTEXT); it is the
setpoint timeout that triggers the failsafe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from omni_model.params import spec, validate
from omni_model.rotation import quat_to_matrix
from omni_model.state import Reference, RigidBodyState
from omni_mavlink import frames
from omni_mavlink import protocol as P

MANUAL = "MANUAL"
OFFBOARD = "OFFBOARD"
HOLD = "AUTO.LOITER"
DESCEND = "AUTO.LAND"

_MODE_CUSTOM = {
    MANUAL: P.px4_custom_mode(P.PX4_MAIN_MANUAL),
    OFFBOARD: P.px4_custom_mode(P.PX4_MAIN_OFFBOARD),
    HOLD: P.px4_custom_mode(P.PX4_MAIN_AUTO, P.PX4_SUB_AUTO_LOITER),
    DESCEND: P.px4_custom_mode(P.PX4_MAIN_AUTO, P.PX4_SUB_AUTO_LAND),
}


@dataclass(frozen=True)
class EndpointParams:
    """Identity, timeouts, failsafe and telemetry rates of the emulated flight computer."""

    thrust_scale_N: float = spec("force that thrust_body = 1 means (the bridge's scale)", "N", 0.0, 1e5,
                                 exclusive_minimum=True, default=28.8675)
    system_id: int = spec("our system id", "", 1, 255, default=1)
    component_id: int = spec("our component id (autopilot = 1)", "", 1, 255, default=1)
    mav_type: int = spec("HEARTBEAT.type (14 octorotor, 13 hexarotor)", "", 0, 255, default=14)
    companion_system: int = spec("accept setpoints and commands from this system id only", "", 1, 255,
                                 default=1)
    heartbeat_rate_hz: float = spec("HEARTBEAT rate", "Hz", 0.1, 50.0, default=1.0)
    attitude_rate_hz: float = spec("ATTITUDE_QUATERNION rate; 0 = off", "Hz", 0.0, 500.0, default=50.0)
    imu_rate_hz: float = spec("HIGHRES_IMU rate; 0 = off", "Hz", 0.0, 500.0, default=50.0)
    battery_rate_hz: float = spec("BATTERY_STATUS rate; 0 = off", "Hz", 0.0, 50.0, default=1.0)
    esc_rate_hz: float = spec("ESC_STATUS rate; 0 = off", "Hz", 0.0, 100.0, default=10.0)
    setpoint_timeout_s: float = spec("no setpoint for this long in OFFBOARD -> failsafe hold (PX4 COM_OF_LOSS_T)",
                                     "s", 0.0, 10.0, exclusive_minimum=True, default=0.5)
    offboard_min_stream_s: float = spec("OFFBOARD needs setpoints streaming for this long", "s", 0.0, 10.0,
                                        default=0.5)
    hold_s: float = spec("failsafe hold duration before descending", "s", 0.0, 600.0, default=2.0)
    descend_speed_m_s: float = spec("failsafe descent speed", "m/s", 0.0, 5.0, exclusive_minimum=True,
                                    default=0.5)
    ground_z_m: float = spec("height of the ground (world z)", "m", -1e3, 1e3, default=0.0)
    land_height_m: float = spec("disarm when this close to the ground in AUTO.LAND", "m", 0.0, 10.0, default=0.05)
    companion_timeout_s: float = spec("report the companion lost after this long without its HEARTBEAT", "s",
                                      0.1, 60.0, default=3.0)
    refuse_arm_reason: str = spec("non-empty: refuse every arm request with this reason (preflight failure)",
                                  "", default="")

    def __post_init__(self) -> None:
        validate(self, "fc_endpoint.")


@dataclass
class FcCommand:
    """The onboard loop's input for one tick."""

    thrust_body_N: np.ndarray  # body FLU
    omega_cmd_rad_s: np.ndarray  # body FLU
    motors_on: bool
    mode: str


class FlightComputer:
    """Pure FC core; ``module`` is the generated dialect.

    ``position_controller`` / ``attitude_controller``: the failsafe's hold law, objects with
    ``update(state, ref, dt) -> thrust_body_N`` / ``update(quaternion, ref, dt) -> omega_cmd`` and
    ``reset()`` (the stack's PositionController and AttitudeController:
    omni_harness.vehicle_side.flight_computer builds them), so this core imports no controller.
    """

    def __init__(self, params: EndpointParams, module: Any, position_controller: Any, attitude_controller: Any,
                 start_time_s: float = 0.0) -> None:
        self.params = params
        self.mod = module
        self.t0 = float(start_time_s)
        self.mode = MANUAL
        self.armed = False
        self.reason = "booted"
        self._position_ctrl = position_controller
        self._attitude_ctrl = attitude_controller
        self._sp_thrust_frd = np.zeros(3)
        self._sp_rates_frd = np.zeros(3)
        self._sp_q_ned: np.ndarray | None = None
        self._sp_profile = "rates_thrust_body"
        self._sp_t = -math.inf
        self._stream_since = math.inf
        self._failsafe_t = math.inf
        self._failsafe_ref: Reference | None = None
        self._descend_t = 0.0
        self._companion_hb_t = -math.inf
        self._companion_lost_reported = True
        self._last_cmd_t: float | None = None
        self._outbox: list[Any] = []
        self._next = {"hb": self.t0, "att": self.t0, "imu": self.t0, "bat": self.t0, "esc": self.t0}
        self._rates: dict[str, float] = {}  # set by MAV_CMD_SET_MESSAGE_INTERVAL over the parameters' rates
        self.counters = {"setpoints": 0, "setpoints_ignored": 0, "commands": 0, "commands_refused": 0,
                         "failsafes": 0}
        self.events: list[tuple[float, str]] = []

    # -- link input -------------------------------------------------------------------------------
    def handle(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        p = self.params
        if msg.get_srcSystem() != p.companion_system:
            return
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != p.component_id:
                self._companion_hb_t = float(t)
                if self._companion_lost_reported:
                    self._companion_lost_reported = False
                    self._status(t, P.MAV_SEVERITY_INFO, "companion heartbeat received")
        elif kind == "SET_ATTITUDE_TARGET":
            if msg.target_system not in (0, p.system_id) or msg.target_component not in (0, p.component_id):
                return
            self._on_setpoint(msg, t)
        elif kind == "COMMAND_LONG":
            if msg.target_system not in (0, p.system_id) or msg.target_component not in (0, p.component_id):
                return
            self._on_command(msg, t)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self._outbox.append(self.mod.MAVLink_timesync_message(
                    int(t * 1e9) or 1, msg.ts1, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_setpoint(self, msg: Any, t: float) -> None:
        mask = int(msg.type_mask)
        thrust_body = np.asarray(msg.thrust_body, dtype=float)
        if not (mask & P.TYPEMASK_THRUST_BODY_SET) or not np.all(np.isfinite(thrust_body)):
            self.counters["setpoints_ignored"] += 1
            return
        if mask & P.TYPEMASK_ATTITUDE_IGNORE:
            rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float)
            if (mask & P.TYPEMASK_BODY_RATES_IGNORE) or not np.all(np.isfinite(rates)):
                self.counters["setpoints_ignored"] += 1
                return
            self._sp_profile = "rates_thrust_body"
            self._sp_rates_frd = rates
        else:
            q = np.asarray(msg.q, dtype=float)
            if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-3:
                self.counters["setpoints_ignored"] += 1
                return
            self._sp_profile = "px4_attitude_thrust_body"
            self._sp_q_ned = q / np.linalg.norm(q)
        if t - self._sp_t > self.params.setpoint_timeout_s:
            self._stream_since = float(t)
        self._sp_thrust_frd = frames.denormalise_thrust(thrust_body, self.params.thrust_scale_N)
        self._sp_t = float(t)
        self.counters["setpoints"] += 1

    def _on_command(self, msg: Any, t: float) -> None:
        self.counters["commands"] += 1
        cmd = int(msg.command)
        if cmd == P.MAV_CMD_DO_SET_MODE:
            result, text = self._set_mode_request(msg, t)
        elif cmd == P.MAV_CMD_COMPONENT_ARM_DISARM:
            result, text = self._arm_request(msg, t)
        elif cmd == P.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, text = self._interval_request(msg)
        else:
            result, text = P.MAV_RESULT_UNSUPPORTED, ""
        if result != P.MAV_RESULT_ACCEPTED:
            self.counters["commands_refused"] += 1
        if text:
            severity = P.MAV_SEVERITY_INFO if result == P.MAV_RESULT_ACCEPTED else P.MAV_SEVERITY_WARNING
            self._status(t, severity, text)
        self._outbox.append(self.mod.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _setpoints_streaming(self, t: float) -> bool:
        return (t - self._sp_t) <= self.params.setpoint_timeout_s and \
            (t - self._stream_since) >= self.params.offboard_min_stream_s

    def _set_mode_request(self, msg: Any, t: float) -> tuple[int, str]:
        main = int(round(msg.param2))
        if not (int(msg.param1) & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return P.MAV_RESULT_UNSUPPORTED, "mode change refused: only custom modes are supported"
        if main == P.PX4_MAIN_OFFBOARD:
            if not self._setpoints_streaming(t):
                return P.MAV_RESULT_DENIED, "OFFBOARD refused: no setpoint stream"
            self._enter(t, OFFBOARD, "OFFBOARD requested")
            return P.MAV_RESULT_ACCEPTED, "mode OFFBOARD"
        if main == P.PX4_MAIN_MANUAL and not self.armed:
            self._enter(t, MANUAL, "MANUAL requested")
            return P.MAV_RESULT_ACCEPTED, "mode MANUAL"
        if main == P.PX4_MAIN_AUTO and int(round(msg.param3)) == P.PX4_SUB_AUTO_LAND and self.armed:
            self._start_failsafe(t, None, DESCEND, "AUTO.LAND requested")
            return P.MAV_RESULT_ACCEPTED, "mode AUTO.LAND"
        return P.MAV_RESULT_DENIED, f"mode {P.px4_mode_name(P.px4_custom_mode(main, int(msg.param3)))} refused"

    def _interval_request(self, msg: Any) -> tuple[int, str]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval us (-1 stop, 0 default)."""
        key = _INTERVAL_KEYS.get(int(round(msg.param1)))
        interval = float(msg.param2)
        if key is None or not math.isfinite(interval):
            return P.MAV_RESULT_UNSUPPORTED, ""
        if interval < 0:
            self._rates[key] = 0.0
        elif interval == 0:
            self._rates.pop(key, None)
        else:
            self._rates[key] = 1e6 / interval
        return P.MAV_RESULT_ACCEPTED, ""

    def _rate(self, key: str, default_hz: float) -> float:
        return self._rates.get(key, default_hz)

    def _arm_request(self, msg: Any, t: float) -> tuple[int, str]:
        if msg.param1 >= 0.5:
            if self.params.refuse_arm_reason:
                return P.MAV_RESULT_DENIED, f"arming refused: {self.params.refuse_arm_reason}"
            if self.mode != OFFBOARD:
                return P.MAV_RESULT_DENIED, f"arming refused: mode {self.mode}, OFFBOARD required"
            if not self._setpoints_streaming(t):
                return P.MAV_RESULT_DENIED, "arming refused: no setpoint stream"
            self.armed = True
            self._last_cmd_t = None
            self._position_ctrl.reset()
            self._attitude_ctrl.reset()
            return P.MAV_RESULT_ACCEPTED, "armed"
        self.armed = False
        self._enter(t, MANUAL, "disarm requested")
        return P.MAV_RESULT_ACCEPTED, "disarmed"

    # -- the onboard command ---------------------------------------------------------------------
    def command(self, t: float, state: RigidBodyState) -> FcCommand:
        """The rate loop's input at ``t`` given the FC's state estimate (world ENU, body FLU)."""
        p = self.params
        dt = 0.002 if self._last_cmd_t is None else min(max(t - self._last_cmd_t, 1e-4), 0.1)
        self._last_cmd_t = float(t)
        if self._companion_hb_t > -math.inf and not self._companion_lost_reported and \
                t - self._companion_hb_t > p.companion_timeout_s:
            self._companion_lost_reported = True
            self._status(t, P.MAV_SEVERITY_WARNING, f"companion heartbeat lost ({p.companion_timeout_s:g} s)")
        if not self.armed:
            return FcCommand(np.zeros(3), np.zeros(3), False, self.mode)
        if self.mode == OFFBOARD:
            if t - self._sp_t > p.setpoint_timeout_s:
                self._start_failsafe(t, state, HOLD, f"no setpoint > {p.setpoint_timeout_s:g} s")
            else:
                return self._offboard_command(state, dt)
        if self.mode == HOLD and t - self._failsafe_t >= p.hold_s:
            self._enter(t, DESCEND, f"failsafe: hold {p.hold_s:g} s over, descending")
            self._status(t, P.MAV_SEVERITY_CRITICAL, "failsafe: descending")
        ref = self._failsafe_reference(t, state)
        if self.mode == DESCEND and state.position_m[2] <= p.ground_z_m + p.land_height_m:
            self.armed = False
            self._enter(t, MANUAL, "landed")
            self._status(t, P.MAV_SEVERITY_CRITICAL, "failsafe: landed, disarmed")
            return FcCommand(np.zeros(3), np.zeros(3), False, self.mode)
        thrust = self._position_ctrl.update(state, ref, dt)
        omega = self._attitude_ctrl.update(state.quaternion, ref, dt)
        return FcCommand(thrust, omega, True, self.mode)

    def _offboard_command(self, state: RigidBodyState, dt: float) -> FcCommand:
        thrust = frames.frd_to_flu(self._sp_thrust_frd)
        if self._sp_profile == "rates_thrust_body":
            omega = frames.frd_to_flu(self._sp_rates_frd)
        else:
            # Attitude profile: the FC closes the attitude loop itself (eq. 65 onboard).
            ref = Reference(quaternion=frames.quat_ned_frd_to_enu_flu(self._sp_q_ned))
            omega = self._attitude_ctrl.update(state.quaternion, ref, dt)
        return FcCommand(thrust, omega, True, self.mode)

    def _start_failsafe(self, t: float, state: RigidBodyState | None, mode: str, why: str) -> None:
        self.counters["failsafes"] += 1
        self._failsafe_t = float(t)
        if state is not None:
            self._failsafe_ref = Reference(time_s=t, position_m=np.array(state.position_m, dtype=float),
                                           quaternion=np.array(state.quaternion, dtype=float))
        self._position_ctrl.reset()
        self._attitude_ctrl.reset()
        self._enter(t, mode, f"failsafe: {why}")
        self._status(t, P.MAV_SEVERITY_CRITICAL, f"failsafe: {why}, {'hold' if mode == HOLD else 'descend'}")

    def _failsafe_reference(self, t: float, state: RigidBodyState) -> Reference:
        if self._failsafe_ref is None:
            self._failsafe_ref = Reference(time_s=t, position_m=np.array(state.position_m, dtype=float),
                                           quaternion=np.array(state.quaternion, dtype=float))
        ref = self._failsafe_ref
        if self.mode == DESCEND:
            v = self.params.descend_speed_m_s
            # Reference descends at v from where the vehicle was; never ahead of the vehicle by more than 0.5 m.
            z = max(ref.position_m[2] - v * (t - self._descend_t), state.position_m[2] - 0.5)
            return Reference(time_s=t, position_m=np.array([ref.position_m[0], ref.position_m[1], z]),
                             velocity_m_s=np.array([0.0, 0.0, -v]), quaternion=ref.quaternion)
        return Reference(time_s=t, position_m=ref.position_m.copy(), quaternion=ref.quaternion)

    def _enter(self, t: float, mode: str, reason: str) -> None:
        if mode == DESCEND and self.mode != DESCEND:
            self._descend_t = float(t)
            if self._failsafe_ref is None:
                self._failsafe_t = float(t)
        if mode in (OFFBOARD, MANUAL):
            self._failsafe_ref = None
        self.mode = mode
        self.reason = reason
        self.events.append((float(t), f"{mode}: {reason}"))

    def _status(self, t: float, severity: int, text: str) -> None:
        self.events.append((float(t), text))
        self._outbox.append(self.mod.MAVLink_statustext_message(severity, text[:50].encode("utf-8"), 0, 0))

    # -- telemetry ----------------------------------------------------------------------------------
    def heartbeat(self) -> Any:
        base = P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (P.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = P.MAV_STATE_CRITICAL if self.mode in (HOLD, DESCEND) else (
            P.MAV_STATE_ACTIVE if self.armed else P.MAV_STATE_STANDBY)
        return self.mod.MAVLink_heartbeat_message(self.params.mav_type, P.MAV_AUTOPILOT_PX4, base,
                                                  _MODE_CUSTOM[self.mode], status, 3)

    def outgoing(self, t: float, state: RigidBodyState | None = None, accel_body_m_s2=None, gyro_body_rad_s=None,
                 battery_voltage_V: float = math.nan, rotor_speed_rad_s=None) -> list[Any]:
        """Replies (ACK, TIMESYNC, STATUSTEXT) plus the telemetry due at ``t``."""
        out, self._outbox = self._outbox, []
        p = self.params
        due = self._due
        boot_ms = int(max(0.0, t - self.t0) * 1000.0) & 0xFFFFFFFF
        if due("hb", t, p.heartbeat_rate_hz):
            out.append(self.heartbeat())
        if state is not None and due("att", t, self._rate("att", p.attitude_rate_hz)):
            q = frames.quat_enu_flu_to_ned_frd(state.quaternion)
            w = frames.flu_to_frd(state.angular_velocity_rad_s)
            out.append(self.mod.MAVLink_attitude_quaternion_message(
                boot_ms, *[float(x) for x in q], *[float(x) for x in w], [0.0, 0.0, 0.0, 0.0]))
        if accel_body_m_s2 is not None and due("imu", t, self._rate("imu", p.imu_rate_hz)):
            a = frames.flu_to_frd(accel_body_m_s2)
            g = frames.flu_to_frd(gyro_body_rad_s if gyro_body_rad_s is not None else np.zeros(3))
            out.append(self.mod.MAVLink_highres_imu_message(
                int(max(0.0, t - self.t0) * 1e6), *[float(x) for x in a], *[float(x) for x in g],
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0b111111 | (1 << 12), 0))
        if math.isfinite(battery_voltage_V) and due("bat", t, self._rate("bat", p.battery_rate_hz)):
            mv = int(min(max(battery_voltage_V * 1000.0, 0), 65534))
            out.append(self.mod.MAVLink_battery_status_message(
                0, 0, 0, 32767, [mv] + [0xFFFF] * 9, -1, -1, -1, -1, 0, 0, [0, 0, 0, 0], 0, 0))
        if rotor_speed_rad_s is not None and due("esc", t, self._rate("esc", p.esc_rate_hz)):
            rpm = [int(round(w * 60.0 / (2.0 * math.pi))) for w in rotor_speed_rad_s]
            us = int(max(0.0, t - self.t0) * 1e6)
            for start in range(0, len(rpm), 4):
                block = (rpm[start:start + 4] + [0, 0, 0, 0])[:4]
                volts = [battery_voltage_V if math.isfinite(battery_voltage_V) else 0.0] * 4
                out.append(self.mod.MAVLink_esc_status_message(start, us, block, volts, [0.0] * 4))
        return out

    def _due(self, key: str, t: float, rate_hz: float) -> bool:
        if rate_hz <= 0 or t < self._next[key]:
            return False
        nxt = self._next[key] + 1.0 / rate_hz
        self._next[key] = nxt if nxt > t else t + 1.0 / rate_hz
        return True


# MAV_CMD_SET_MESSAGE_INTERVAL message ids -> telemetry stream.
_INTERVAL_KEYS = {P.MSG_ID_ATTITUDE_QUATERNION: "att", P.MSG_ID_HIGHRES_IMU: "imu", P.MSG_ID_BATTERY_STATUS: "bat",
                  P.MSG_ID_ESC_STATUS: "esc"}


def specific_force_body(state_prev: RigidBodyState | None, state: RigidBodyState, dt: float,
                        gravity_m_s2: float) -> np.ndarray:
    """What an accelerometer reads (body FLU): R^T (a - g_world), a by finite difference."""
    if state_prev is None or dt <= 0.0:
        a = np.zeros(3)
    else:
        a = (np.asarray(state.velocity_m_s) - np.asarray(state_prev.velocity_m_s)) / dt
    return quat_to_matrix(state.quaternion).T @ (a + np.array([0.0, 0.0, gravity_m_s2]))
