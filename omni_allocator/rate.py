"""Angular velocity control, seed 000 eq. 68: feedback linearisation to a first-order response.

``t_cmd = J (omega_cmd - omega) / tau_omega + omega x (J omega + sum_i J_rot h_i Omega_i n_i)``.
The rotors' angular momentum is that of omni_model (``h_i`` the handedness, ``Omega_i`` the
signed rotor speed).  This runs in the onboard 500 Hz loop, so it is written with plain
floats: numpy's per-call overhead on 3-vectors costs more than the arithmetic.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from omni_model.params import ParameterError, spec, validate
from omni_model.vehicle import Vehicle


@dataclass(frozen=True)
class RateGains:
    """Angular velocity controller tuning (Table IV)."""

    tau_omega_s: float = spec("angular velocity control time constant tau_omega (eq. 68); no faster than the "
                              "motor speed loop it commands (Table IV tau_mot = 0.032 s; measured, hover profile "
                              "paper: 0.025 s diverges, 0.03 s holds 0.6 mm) and at least 5 periods of the loop "
                              "(rate_hz)", "s", 0.03, 10.0, default=0.044)
    rotor_momentum: bool = spec("include the rotors' angular momentum in the gyroscopic term of eq. 68", "",
                                default=True)
    def __post_init__(self) -> None:
        validate(self, "rate_loop.")

    def proportional(self) -> float:
        """1/tau_omega (1/s) of eq. 68."""
        return 1.0 / self.tau_omega_s


class AngularVelocityController:
    """Eq. 68; :meth:`torque` returns the commanded body torque (N m)."""

    def __init__(self, vehicle: Vehicle, gains: RateGains | None = None) -> None:
        self.vehicle = vehicle
        jxx, jyy, jzz = (float(v) for v in vehicle.body.inertia_diag_kg_m2)
        self._j = (jxx, jyy, jzz)
        # Columns J_rot h_i n_i: the rotors' angular momentum is this 3xN map times Omega.
        self._momentum_map = np.ascontiguousarray(
            vehicle.rotor.inertia_kg_m2 * (vehicle.geometry.normals.T * vehicle.geometry.handedness)
        )
        self._momentum_columns = [tuple(float(x) for x in col) for col in self._momentum_map.T]
        self.set_gains(gains or RateGains())
        self.reset()

    @property
    def gains(self) -> RateGains:
        return self._gains

    def set_gains(self, gains: RateGains) -> None:
        self._gains = gains
        self.k = gains.proportional()

    def reset(self) -> None:
        """Stateless; present for a uniform controller interface."""

    def rotor_momentum(self, rotor_speed) -> tuple[float, float, float]:
        """sum_i J_rot h_i Omega_i n_i (kg m^2/s, body)."""
        speeds = rotor_speed.tolist() if isinstance(rotor_speed, np.ndarray) else rotor_speed
        hx = hy = hz = 0.0
        for (mx, my, mz), w in zip(self._momentum_columns, speeds):
            hx += mx * w
            hy += my * w
            hz += mz * w
        return hx, hy, hz

    def torque(self, omega_cmd, omega, rotor_speed=None) -> np.ndarray:
        """Eq. 68 for body rates ``omega_cmd``, ``omega`` (rad/s) and signed rotor speeds (rad/s)."""
        return np.array(self.torque_tuple(omega_cmd, omega, rotor_speed))

    def torque_tuple(self, omega_cmd, omega, rotor_speed=None) -> tuple[float, float, float]:
        """:meth:`torque` as plain floats (the onboard loop's hot path)."""
        cx, cy, cz = float(omega_cmd[0]), float(omega_cmd[1]), float(omega_cmd[2])
        wx, wy, wz = float(omega[0]), float(omega[1]), float(omega[2])
        jxx, jyy, jzz = self._j
        k = self.k
        # Angular momentum of body plus rotors.
        lx, ly, lz = jxx * wx, jyy * wy, jzz * wz
        if rotor_speed is not None and self._gains.rotor_momentum:
            hx, hy, hz = self.rotor_momentum(rotor_speed)
            lx += hx
            ly += hy
            lz += hz
        tx = k * jxx * (cx - wx) + (wy * lz - wz * ly)
        ty = k * jyy * (cy - wy) + (wz * lx - wx * lz)
        tz = k * jzz * (cz - wz) + (wx * ly - wy * lx)
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            raise ValueError(f"AngularVelocityController.torque: non-finite input omega_cmd={omega_cmd}, omega={omega}")
        return tx, ty, tz


# ---------------------------------------------------------------------------------------------
# The onboard 500 Hz loop as one reusable step: the rate_loop node and omni_harness.runner both
# drive this class, so the simulation flies exactly the code the node runs.

RATE_LOOP_LAWS = ("cascaded", "geometric")
STALE_COMMAND_REASON = "no offboard command for longer than command_timeout_s"


class TickState(NamedTuple):
    """What a compiled tick (omni_allocator._tick.CompiledTick) starts from: the rate loop's own objects."""

    thrust_cmd: np.ndarray       # (3,) offboard thrust command, N, body
    omega_cmd: np.ndarray        # (3,) clipped body-rate command, rad/s
    command_time_s: float        # time of the last command, s
    safe_hold: bool              # holding safe (the Python path flies those ticks)
    primed: bool                 # a tick ran since reset (last_result is not None)
    last_thrust: np.ndarray      # (n,) thrusts the allocator last chose, N
    last_speed_cmd: np.ndarray   # (n,) their speed commands, rad/s
    last_speed: Any              # (n,) the last tick's measured speeds, rad/s (None: none yet)


@dataclass(frozen=True)
class RateLoopParams:
    """Safety limits and timing of the onboard loop."""

    rate_hz: float = spec("rate of the onboard loop (§VI-A: 500 Hz); at least twice the 50 Hz offboard rate and "
                          "no faster than the 1 kHz gyro can feed it (with margin)", "Hz", 100.0, 2000.0,
                          default=500.0)
    command_timeout_s: float = spec("offboard commands older than this put the loop into safe hold; at least "
                                    "2.5 periods of the 50 Hz offboard loop (a shorter one would hold between "
                                    "two commands on time)", "s", 0.05, 10.0, default=0.25)
    max_rate_cmd_rad_s: float = spec("commanded angular velocities are clipped to this magnitude per axis",
                                     "rad/s", 0.0, 1e3, exclusive_minimum=True, default=20.0)
    max_thrust_cmd_N: float = spec("commanded thrust vectors are clipped to this norm", "N", 0.0, 1e4,
                                   exclusive_minimum=True, default=200.0)
    reversal_redistribution: bool = spec(
        "while the ESC cannot control a rotor (braking against its command, or below the back-EMF limit "
        "min_closed_loop_speed: open-loop commutation, §III-B), give the thrust it fails to deliver and its "
        "reaction torque J_rot h_i dOmega_i/dt n_i to the controlled rotors (§VII: allocate only to "
        "controllable rotors)", "", default=True)
    uncontrolled_speed_ratio: float = spec(
        "a rotor spinning below this fraction of min_closed_loop_speed counts as uncontrolled (below 1: "
        "rotors held at f_min sit at the limit)", "", 0.0, 10.0, default=0.97)
    reaction_lead_s: float = spec(
        "rotor-momentum lead T (cascaded law): add J_rot sum_i h_i n_i (Omega_cmd,i - Omega_i) / T to the eq. 68 "
        "torque, the angular momentum the motors are about to move from the body into the rotors (the "
        "J_rot dOmega_i/dt n_i term eq. 54 keeps and eq. 68 neglects, §VII); 0 disables; otherwise above "
        "0.1 s (the lead's own spin-up feeds back: T <= 0.1 s made the loop diverge in simulation)", "s",
        0.0, 10.0, default=0.2)

    uncontrolled_tracking_weight: float = spec(
        "weight of an uncontrolled rotor's term in the allocator's short-term objective (eq. 70), taken about "
        "its measured thrust: the bias of its group keeps its command near what it produces and the group's "
        "other rotors carry the wrench (§VII); 0 disables (the allocator then tracks the last commands)", "",
        0.0, 1e4, default=20.0)
    hold_open_loop_reversals: bool = spec(
        "tell the allocator which rotors are in the open-loop band (|Omega| below uncontrolled_speed_ratio "
        "min_closed_loop_speed): it never undoes their reversal by shrinking tau_hyst and scales the torque "
        "instead (§VII; off: the paper's allocator)", "", default=True)

    hold_speed_ratio: float = spec(
        "rotors slower than this multiple of min_closed_loop_speed are held by hold_open_loop_reversals: "
        "reversing back a rotor that is in the band or has only just left it means braking and crossing "
        "the whole band again (2 min_closed_loop_speed / reversal acceleration, 0.24 s in the plant). "
        "Measured on hover-attitudes (profile paper, seed 1): 1.02 -> 21 cm, 1.5 -> 7.6 cm, 3 -> 5.3 cm, "
        "3 to 100 identical (no faster rotor is reversed back within tau_hyst)", "", 0.0, 100.0,
        default=3.0)

    reversal_drag_margin_N: float = spec(
        "the allocator's reversal drag margin (AllocatorParams.reversal_drag_margin_N, declared here only): a "
        "bias jump of eq. 78 that would drag a second rotor of the same group over a tick later is not taken "
        "(one rotor per group in the open-loop band at a time, §VII); 0 is the paper's eq. 78. Measured on "
        "hover-attitudes profile paper: worst position error seed 0 6.6 -> 4.7 cm", "N", 0.0, 10.0, default=0.15)
    no_reversal_against_held: bool = spec(
        "the allocator's no_reversal_against_held (AllocatorParams, declared here only): with hold_open_loop_reversals, "
        "a bias that reverses a rotor away from the direction a held rotor of its group is locked in is not "
        "taken when another feasible bias keeps it (two opposite locks in one group leave no bias once "
        "a_i - a_j < 2 f_min, the held lock is never released and the torque is scaled until a lock expires, "
        "§V-E/§VII); off is the paper's eq. 76-78. Measured on profile paper: hover-attitudes "
        "seed 7 diverged (113 s) -> 3.3 cm worst error, the other seeds 0-9 stay below 4 cm (+0.0-1.2 cm), "
        "figure8 rmse 4.75 -> 5.13 mm: on by default, a divergence costs more than a few mm", "",
        default=True)

    def __post_init__(self) -> None:
        validate(self, "rate_loop.")
        if 0.0 < self.reaction_lead_s <= MIN_REACTION_LEAD_S:
            raise ParameterError(
                f"rate_loop.reaction_lead_s = {self.reaction_lead_s!r} s: 0 (off) or above {MIN_REACTION_LEAD_S:g} s "
                f"(a shorter lead's own spin-up feeds back and the loop diverged in simulation)"
            )


# Shortest rotor-momentum lead that keeps the cascaded loop stable (RateLoopParams.reaction_lead_s).
MIN_REACTION_LEAD_S = 0.1
# tau_omega must span this many periods of the loop that runs eq. 68 (rate_loop_conditions).
RATE_PERIODS_PER_TAU = 5


def rate_loop_conditions(gains: "RateGains", params: RateLoopParams) -> list[str]:
    """The conditions across RateGains and RateLoopParams a change must keep ([] if none is broken)."""
    problems = []
    period = 1.0 / params.rate_hz
    if gains.tau_omega_s < RATE_PERIODS_PER_TAU * period:
        problems.append(f"tau_omega_s >= {RATE_PERIODS_PER_TAU} periods: rate_loop.tau_omega_s = "
                        f"{gains.tau_omega_s:g} s is shorter than {RATE_PERIODS_PER_TAU} periods of the loop "
                        f"(rate_hz = {params.rate_hz:g} Hz: {RATE_PERIODS_PER_TAU * period:g} s)")
    return problems


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What the geometric (seed 003) law needs onboard: the reference and the offboard attitude estimate.

    ``quaternion_est`` is the (predicted) attitude at ``time_s``; the loop propagates it, and
    ``quaternion_des``, with the gyro and ``omega_des`` until the next setpoint arrives.
    """

    time_s: float
    quaternion_des: np.ndarray
    omega_des: np.ndarray
    omega_dot_des: np.ndarray
    quaternion_est: np.ndarray


@dataclass
class RateLoopStatus:
    """Counters mirrored in omni_msgs/RateLoopStatus (the fault fields not yet: the message lacks them)."""

    ticks: int = 0
    rejected_inputs: int = 0
    safe_hold: bool = False
    reason: str = ""
    fault_rotor: int = 0            # 1-based rotor detected as failed and dropped; 0: none
    fault_kind: str = ""            # stop, stuck, no-reverse (ESC) or thrust-loss (residual)
    fault_source: str = ""          # esc or residual
    fault_detected_s: float = math.nan   # onboard time of the detection, s


class OnboardRateLoop:
    """One onboard tick: (offboard thrust + rate command, gyro, rotor speeds) -> rotor speed commands.

    ``law='cascaded'``: eq. 68 then the allocator.  ``law='geometric'``: seed 003's moment law
    (omni_allocator.geometric) from an :class:`AttitudeSetpoint` then the allocator.  Inputs
    that are not finite are rejected (the last good command is kept, ``status.rejected_inputs``
    counts them); without a fresh command for ``command_timeout_s`` the loop holds the last
    thrust and commands zero body rate (``status.safe_hold``).
    """

    def __init__(self, vehicle: Vehicle, allocator, rate_gains: RateGains | None = None, law: str = "cascaded",
                 geometric_gains=None, params: RateLoopParams | None = None, fault_params=None) -> None:
        if law not in RATE_LOOP_LAWS:
            raise ValueError(f"unknown law {law!r}; valid: {', '.join(RATE_LOOP_LAWS)}")
        self.vehicle = vehicle
        self.law = law
        self.allocator = allocator
        self.params = params or RateLoopParams()
        self.rate_controller = AngularVelocityController(vehicle, rate_gains)
        self.geometric = None
        if law == "geometric":
            from omni_allocator.geometric import GeometricAttitudeController

            self.geometric = GeometricAttitudeController(vehicle.inertia, geometric_gains)
        self.status = RateLoopStatus()
        # Rotor-fault detection and reallocation (omni_allocator.fault_detect); None: off, the paper's loop.
        self.fault_detector = None
        self.fault_message = ""          # set once a rotor is dropped (the node reports it)
        if fault_params is not None and fault_params.enabled:
            from omni_allocator.fault_detect import FaultDetector

            efficacy = getattr(getattr(allocator, "params", None), "efficacy_torque", 1.0)
            self.fault_detector = FaultDetector(vehicle, fault_params, efficacy)
        self._hover = np.array([0.0, 0.0, vehicle.hover_thrust_N])
        self._spin = vehicle.rotor.inertia_kg_m2 * (vehicle.geometry.normals.T * vehicle.geometry.handedness)
        self._spin_columns = [tuple(float(x) for x in col) for col in self._spin.T]
        self._w_lim = float(vehicle.motor.min_closed_loop_speed_rad_s)
        self._b = np.array(vehicle.wrench_map, dtype=float)
        self._cf = float(vehicle.rotor.thrust_coefficient)
        self._f_min = float(vehicle.rotor.f_min_N)
        self._f_max = float(vehicle.rotor.f_max_N)
        self._pinv_cache: dict[bytes, np.ndarray | None] = {}
        # Compiled eq. 68 + flags + lead (omni_allocator._kernels.rate_prelude) for the cascaded law; None: the
        # Python code below (numba missing, OMNI_ALLOC_NO_NUMBA=1, or another rate controller).
        from omni_allocator import _kernels

        self._prelude = None
        if law == "cascaded" and type(self.rate_controller) is AngularVelocityController:
            self._prelude = _kernels.load_rate_prelude()
        self._spin_c = np.ascontiguousarray(self._spin)
        self._prelude_key = None
        self._torque_out = np.empty(3)
        self.set_allocator_params(getattr(allocator, "params", None))
        self.tick_version = 0
        self.reset()
        # The whole common tick compiled (omni_allocator._tick.onboard_tick, the same floats as the Python
        # code below, which runs every tick it hands back): step() tries it first; omni_sim's runner runs
        # that same tick many at a time between its Python-level events.  None: Python code only.
        self._compiled_tick = None
        if self._prelude is not None:
            from omni_allocator import _tick

            if _tick.CompiledTick.usable(self):
                self._compiled_tick = _tick.CompiledTick(self)

    # -- configuration: each group is replaced on its own, the others are kept ------------------------
    def set_params(self, params: RateLoopParams) -> None:
        """Replace the loop's limits and options; the allocator keeps its own tuning (epsilon, tau_hyst)
        and takes this loop's two §VII allocator rules (reversal_drag_margin_N, no_reversal_against_held)."""
        if not isinstance(params, RateLoopParams):
            raise ValueError(f"params must be a RateLoopParams, got {type(params).__name__}")
        self.params = params
        self.set_allocator_params(getattr(self.allocator, "params", None))

    def set_allocator_params(self, params) -> None:
        """Replace the allocator's tuning (an AllocatorParams, e.g. from the allocator.* parameters) with this
        loop's two §VII rules in it: retuning epsilon must not turn them off (they are declared once, in
        RateLoopParams)."""
        if params is None:
            return   # an allocator without parameters (a test double): nothing to configure
        merged = params
        if hasattr(params, "reversal_drag_margin_N") and hasattr(params, "no_reversal_against_held"):
            merged = dataclasses.replace(params, reversal_drag_margin_N=self.params.reversal_drag_margin_N,
                                         no_reversal_against_held=self.params.no_reversal_against_held)
        if merged != getattr(self.allocator, "params", None):
            self.allocator.set_params(merged)

    def reset(self) -> None:
        self._thrust_cmd = self._hover.copy()
        self._omega_cmd = np.zeros(3)
        self._command_time = -math.inf
        self._stale_reason = STALE_COMMAND_REASON
        self._hold_reason = ""
        self._setpoint: AttitudeSetpoint | None = None
        self._q_est: np.ndarray | None = None
        self._q_des: np.ndarray | None = None
        self._last_thrust = np.zeros(self.vehicle.rotor_count)
        self._last_speed_cmd = [0.0] * self.vehicle.rotor_count
        self._last_speed_cmd_arr = np.zeros(self.vehicle.rotor_count)
        self._last_speed = None
        self.uncontrolled = [False] * self.vehicle.rotor_count
        self._open_loop = None
        self.last_result = None
        self._sent_speed_cmd = None
        self.last_wrench_cmd = np.zeros(6)
        self.status = RateLoopStatus()
        if self.fault_detector is not None:
            self.fault_detector.reset()
        self.rate_controller.reset()
        if self.geometric is not None:
            self.geometric.reset()
        if hasattr(self.allocator, "reset"):
            self.allocator.reset()

    def prime(self, rotor_thrust) -> None:
        """Start from rotors already spinning at ``rotor_thrust`` (N) (e.g. the hover allocation)."""
        self._last_thrust = rotor_thrust

    @property
    def _last_thrust(self) -> np.ndarray:
        """The thrusts the allocator last chose (N); kept as an array and as floats for the hot path."""
        return self._last_thrust_array

    @_last_thrust.setter
    def _last_thrust(self, value) -> None:
        self._last_thrust_array = np.array(value, dtype=float)
        self._last_thrust_list = self._last_thrust_array.tolist()
        self.tick_version += 1     # set by every Python tick, reset and prime: what a compiled tick watches

    # -- the state a compiled tick (omni_allocator._tick.CompiledTick) reads and writes ---------------
    def command_state(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The offboard command: (thrust N body (3,), clipped body-rate command rad/s (3,), its time s)."""
        return self._thrust_cmd, self._omega_cmd, self._command_time

    def tick_state(self) -> TickState:
        """What a compiled tick starts from.  ``tick_version`` changes whenever any of it (but the command)
        does, so a compiled tick that left it at a version knows when to read it again."""
        return TickState(self._thrust_cmd, self._omega_cmd, self._command_time, self.status.safe_hold,
                         self.last_result is not None, self._last_thrust_array, self._last_speed_cmd_arr,
                         self._last_speed)

    def take_ticks(self, ticks: int, thrust: np.ndarray, speed_cmd: np.ndarray, speeds, uncontrolled: list[bool],
                   open_loop: list[bool], wrench_cmd: np.ndarray, result) -> None:
        """Bring the loop up to date with ``ticks`` ticks a compiled tick flew, the last one's ``thrust`` and
        ``speed_cmd`` (the allocator's, taken as they are), measured ``speeds`` (rad/s), flags, wrench command
        and AllocationResult: the state its own last tick would have left."""
        self.status.ticks += ticks
        self._last_thrust_array = thrust          # the _last_thrust property's two forms
        self._last_thrust_list = thrust.tolist()
        self._last_speed_cmd = speed_cmd.tolist()
        self._last_speed_cmd_arr = speed_cmd
        self._last_speed = speeds
        self.uncontrolled = uncontrolled
        self._open_loop = open_loop
        self.last_wrench_cmd = wrench_cmd
        self.last_result = result
        self.tick_version += 1

    # -- inputs -------------------------------------------------------------
    def _reject(self, reason: str) -> bool:
        self.status.rejected_inputs += 1
        self.status.reason = reason
        return False

    def hold(self, reason: str) -> None:
        """Hold safe from the next tick on, whatever the commands, because of ``reason`` ('' releases it).

        For inputs whose loss the loop cannot see itself (a gyro that keeps dropping samples); the
        tick runs the Python path then (the compiled tick knows only the command timeout).
        """
        self._hold_reason = str(reason)

    def set_command(self, t: float, thrust_body_N, omega_cmd_rad_s=None, stale_reason: str | None = None) -> bool:
        """The offboard command (cmd/thrust + cmd/angular_velocity); False if rejected.

        ``t`` starts the staleness clock of the command: the time of its older part when the two
        parts arrive apart (a node watching each input), so either one going quiet holds safe;
        ``stale_reason`` is what the status says then (default: no command for command_timeout_s).
        """
        # Float checks on the 3-vectors (numpy's per-call overhead dominated this 50 Hz call); same values.
        thrust = np.asarray(thrust_body_N, dtype=float)
        if thrust.shape != (3,) or not all(map(math.isfinite, thrust.tolist())):
            return self._reject(f"non-finite or malformed thrust command {thrust_body_N!r}")
        if omega_cmd_rad_s is not None:
            omega = np.asarray(omega_cmd_rad_s, dtype=float)
            values = omega.tolist() if omega.shape == (3,) else None
            if values is None or not all(map(math.isfinite, values)):
                return self._reject(f"non-finite or malformed angular velocity command {omega_cmd_rad_s!r}")
            limit = self.params.max_rate_cmd_rad_s
            self._omega_cmd = np.array([min(max(w, -limit), limit) for w in values])   # np.clip's values
        limit = self.params.max_thrust_cmd_N
        fx, fy, fz = thrust.tolist()
        if fx * fx + fy * fy + fz * fz > (limit * (1.0 - 1e-9)) ** 2:
            # At or beyond the limit: numpy's norm decides and scales, as it always did.
            norm = float(np.linalg.norm(thrust))
            if norm > limit:
                thrust = thrust * (limit / norm)
        self._thrust_cmd = thrust
        self._command_time = float(t)
        self._stale_reason = STALE_COMMAND_REASON if stale_reason is None else stale_reason
        return True

    def set_attitude_setpoint(self, setpoint: AttitudeSetpoint) -> bool:
        """The geometric law's attitude reference and estimate; False if rejected."""
        values = (setpoint.quaternion_des, setpoint.omega_des, setpoint.omega_dot_des, setpoint.quaternion_est)
        if not all(np.all(np.isfinite(v)) for v in values) or not math.isfinite(setpoint.time_s):
            return self._reject("non-finite attitude setpoint")
        self._setpoint = setpoint
        self._q_est = np.asarray(setpoint.quaternion_est, dtype=float).copy()
        self._q_des = np.asarray(setpoint.quaternion_des, dtype=float).copy()
        self._setpoint_t = float(setpoint.time_s)
        self._q_est_fresh = True
        return True

    # -- the tick -----------------------------------------------------------
    def step(self, t: float, omega_meas, rotor_speed_meas, dt: float, attitude=None):
        """One tick at time ``t``; returns the allocator's result (rotor_speed are the commands).

        ``attitude``: a measured attitude for the geometric law (perfect-state runs); otherwise
        the loop's own estimate, propagated with ``omega_meas``.
        """
        if self.fault_detector is not None:
            dropped = self._detect_fault(t, omega_meas, rotor_speed_meas, dt)
            if not self.fault_detector.params.esc_detection:
                # No ESC telemetry: the loop runs on the speeds the detector models from its commands.
                rotor_speed_meas = self.fault_detector.model_speeds()
            if dropped:
                result = self._dropped_tick(t, omega_meas, rotor_speed_meas, dt, attitude)
            else:
                result = self._step(t, omega_meas, rotor_speed_meas, dt, attitude)
            self._sent_speed_cmd = np.array(result.rotor_speed, dtype=float)   # what the motors were told
            return result
        return self._step(t, omega_meas, rotor_speed_meas, dt, attitude)

    def _step(self, t: float, omega_meas, rotor_speed_meas, dt: float, attitude=None):
        """:meth:`step` without fault detection."""
        compiled = self._compiled_tick
        if compiled is not None and not self._hold_reason and type(t) is float and type(omega_meas) is np.ndarray \
                and type(rotor_speed_meas) is np.ndarray and omega_meas.dtype == np.float64 \
                and rotor_speed_meas.dtype == np.float64 and omega_meas.shape == (3,) \
                and rotor_speed_meas.shape == self._last_thrust_array.shape and omega_meas.flags.c_contiguous \
                and rotor_speed_meas.flags.c_contiguous:
            result = compiled.step(t, omega_meas, rotor_speed_meas, float(dt))
            if result is not None:
                return result
        omega_cmd = self._count_tick_and_hold(t)
        speeds = None
        if rotor_speed_meas is not None:
            speeds = rotor_speed_meas.tolist() if isinstance(rotor_speed_meas, np.ndarray) else list(rotor_speed_meas)
        prelude = self._prelude
        if prelude is not None and self.last_result is not None and self._w_lim > 0.0 \
                and type(rotor_speed_meas) is np.ndarray and rotor_speed_meas.dtype == np.float64 \
                and rotor_speed_meas.shape == self._last_thrust_array.shape == self._last_speed_cmd_arr.shape \
                and type(omega_meas) is np.ndarray and omega_meas.dtype == np.float64 and omega_meas.shape == (3,) \
                and type(omega_cmd) is np.ndarray and omega_cmd.dtype == np.float64 and omega_cmd.shape == (3,):
            tx, ty, tz, unc = self._compiled_prelude(prelude, omega_cmd, omega_meas, rotor_speed_meas, speeds)
        else:
            tx, ty, tz, unc = self._python_prelude(t, omega_cmd, omega_meas, speeds, dt, attitude)
        return self._allocate_tick(t, tx, ty, tz, unc, speeds, dt)

    def _count_tick_and_hold(self, t: float) -> np.ndarray:
        """Count the tick and update the safe hold (stale offboard commands, or a hold reason set from
        outside); the body-rate command this tick flies: the commanded one, zero while holding."""
        self.status.ticks += 1
        stale = (t - self._command_time) > self.params.command_timeout_s
        reason = self._hold_reason or (self._stale_reason if stale else "")
        stale = stale or bool(self._hold_reason)
        if stale != self.status.safe_hold or (stale and self._hold_reason and reason != self.status.reason):
            self.status.safe_hold = stale
            self.status.reason = reason
        return self._omega_cmd if not stale else np.zeros(3)

    def _detect_fault(self, t, omega_meas, rotor_speed_meas, dt) -> bool:
        """Run the fault detector on this tick's inputs; whether a rotor has been dropped."""
        detector = self.fault_detector
        torque = self.last_result.wrench[3:] if self.last_result is not None else np.zeros(3)
        meas = None
        if detector.params.esc_detection and rotor_speed_meas is not None:
            meas = np.asarray(rotor_speed_meas, dtype=float)
        was = detector.report
        sent = getattr(self, "_sent_speed_cmd", None)
        report = detector.update(float(t), float(dt), self._last_speed_cmd_arr if sent is None else sent, meas,
                                 np.asarray(omega_meas, dtype=float), torque)
        if report is not None and was is None:
            self.fault_message = (f"rotor fault: rotor {report.rotor} {report.kind} ({report.source}) at "
                                  f"t = {report.time_s:.3f} s; flying on the other rotors")
            self.status.fault_rotor = report.rotor
            self.status.fault_kind = report.kind
            self.status.fault_source = report.source
            self.status.fault_detected_s = report.time_s
        return report is not None

    def _dropped_tick(self, t, omega_meas, rotor_speed_meas, dt, attitude):
        """The tick once a rotor has been dropped: the Python path of :meth:`step` with the allocation of
        the remaining rotors (ControlAllocator ``dropped_thrust``); the dropped rotor is left out of the
        reaction lead and of the redistribution (it is counted at its measured or modelled thrust)."""
        omega_cmd = self._count_tick_and_hold(t)
        speeds = None
        if rotor_speed_meas is not None:
            speeds = np.asarray(rotor_speed_meas, dtype=float).tolist()
        detector = self.fault_detector
        k = detector.dropped
        if speeds is not None:
            self._last_speed_cmd[k] = speeds[k]     # no reaction lead for a rotor that is not driven
        tx, ty, tz, unc = self._python_prelude(t, omega_cmd, omega_meas, speeds, dt, attitude)
        unc = list(unc)
        unc[k] = False
        # Counted at its measured thrust whenever telemetry is read (whichever detector named it).
        dropped = detector.dropped_thrust(None if speeds is None or not detector.params.esc_detection
                                          else np.asarray(speeds))
        return self._allocate_tick(t, tx, ty, tz, unc, speeds, dt, dropped)

    def _compiled_prelude(self, prelude, omega_cmd, omega_meas, rotor_speed_meas, speeds):
        """:meth:`_python_prelude` for the cascaded law through the compiled kernel (same floats)."""
        p = self.params
        rc = self.rate_controller
        key = self._prelude_key
        if key is None or key[0] is not p or key[1] is not rc._gains or key[2] != rc.k:
            self._prelude_constants = self._make_prelude_constants()
        n = self.vehicle.rotor_count
        flags = np.empty(2 * n, dtype=bool)
        ok = prelude(omega_cmd, omega_meas, rotor_speed_meas, self._last_speed_cmd_arr, self._last_thrust_array,
                     self._prelude_constants, rc._momentum_map, self._spin_c, self._torque_out, flags)
        if not ok:
            # Not finite: the reference raises the same ValueError.
            return self._python_prelude(0.0, omega_cmd, omega_meas, speeds, 0.0, None)
        values = flags.tolist()
        unc = values[:n]
        self._open_loop = values[n:]
        self.uncontrolled = unc
        tx, ty, tz = self._torque_out.tolist()
        return tx, ty, tz, unc

    def _make_prelude_constants(self) -> np.ndarray:
        """The constants of the compiled prelude (omni_allocator._kernels.R_*), cached per params and gains."""
        from omni_allocator import _kernels as k

        p = self.params
        rc = self.rate_controller
        c = np.zeros(k.R_SIZE)
        c[k.R_JX], c[k.R_JY], c[k.R_JZ] = rc._j
        c[k.R_K] = rc.k
        c[k.R_MOMENTUM] = 1.0 if rc.gains.rotor_momentum else 0.0
        c[k.R_LIMIT] = p.uncontrolled_speed_ratio * self._w_lim
        c[k.R_HOLD] = p.hold_speed_ratio * self._w_lim
        c[k.R_REDISTRIBUTION] = 1.0 if p.reversal_redistribution else 0.0
        lead = p.reaction_lead_s
        c[k.R_LEAD_K] = 1.0 / lead if lead > 0.0 else 0.0
        c[k.R_LEAD] = 1.0 if lead > 0.0 else 0.0
        self._prelude_key = (p, rc._gains, rc.k)
        return c

    def _python_prelude(self, t, omega_cmd, omega_meas, speeds, dt, attitude):
        """Eq. 68 (or the geometric moment), the uncontrolled rotors and the reaction lead: (tx, ty, tz, unc)."""
        if self.law == "cascaded" or self._setpoint is None:
            tx, ty, tz = self.rate_controller.torque_tuple(omega_cmd, omega_meas, speeds)
        else:
            tx, ty, tz = self._geometric_moment(t, omega_meas, dt, attitude).tolist()
        unc = self._uncontrolled(speeds)
        lead = self.params.reaction_lead_s
        if self.law == "cascaded" and lead > 0.0 and speeds is not None and self.last_result is not None:
            # The motors drive Omega towards the last command (eq. 80); the reaction of that spin-up acts on
            # the body.  Leading the torque by the momentum still to be transferred cancels it over ~T.
            # The lead's own spin-up feeds back with a gain ~ J_rot / (2 c_f |Omega| arm T), largest for
            # rotors near f_min: T <= 0.1 s made the loop diverge in simulation, 0.2 s is the default.
            # Without it the rotor reaction torque destabilises eq. 68 at Table IV's tau_omega.
            # Uncontrolled rotors are left out: their spin-up does not follow the command.
            k = 1.0 / lead
            for (sx, sy, sz), c, w, u in zip(self._spin_columns, self._last_speed_cmd, speeds, unc):
                if not u:
                    d = (c - w) * k
                    tx += sx * d
                    ty += sy * d
                    tz += sz * d
        return tx, ty, tz, unc

    def _allocate_tick(self, t, tx, ty, tz, unc, speeds, dt, dropped=None):
        """The allocator call of the tick and what follows it (``dropped``: the allocator's dropped_thrust)."""
        extra = {} if dropped is None else {"dropped_thrust": dropped}
        f = self._thrust_cmd
        wrench = np.array((f[0], f[1], f[2], tx, ty, tz))
        self.last_wrench_cmd = wrench
        band = self._open_loop if self.params.hold_open_loop_reversals else None
        weight = self.params.uncontrolled_tracking_weight
        if True in unc and weight > 0.0:
            # Eq. 70 about what the uncontrolled rotors actually produce, with a large weight (§VII).
            f_rot = list(self._last_thrust_list)
            weights = [1.0] * len(f_rot)
            cf = self._cf
            for i, u in enumerate(unc):
                if u:
                    w = speeds[i]
                    f_rot[i] = cf * w * abs(w)
                    weights[i] = weight
            result = self.allocator.allocate(wrench, np.array(f_rot), t,
                                             open_loop=band if band is not None and True in band else None,
                                             tracking_weight=weights, **extra)
        elif band is not None and True in band:
            result = self.allocator.allocate(wrench, self._last_thrust, t, open_loop=band, **extra)
        else:
            result = self.allocator.allocate(wrench, self._last_thrust, t, **extra)
        # The short-term objective (eq. 70) is taken w.r.t. the thrusts the allocator last chose: the
        # motor loop tracks them, and this keeps the bias a smooth first-order filter.
        self._last_thrust = result.rotor_thrust
        self._last_speed_cmd = result.rotor_speed.tolist()
        self._last_speed_cmd_arr = np.asarray(result.rotor_speed, dtype=float)
        self.last_result = result
        if any(unc):
            speed = np.array(speeds)
            result = self._redistribute(result, speed, np.array(unc), dt,
                                        None if dropped is None else ~np.isnan(dropped))
            self._last_speed = speed
        else:
            self._last_speed = speeds
        return result

    def _uncontrolled(self, speeds: list[float] | None) -> list[bool]:
        """Rotors whose thrust the ESC does not control now (see ``reversal_redistribution``)."""
        n = self.vehicle.rotor_count
        self._open_loop = None
        if speeds is None or self._w_lim <= 0.0 or self.last_result is None:
            unc = [False] * n
        else:
            limit = self.params.uncontrolled_speed_ratio * self._w_lim
            # In the open-loop band (§III-B): the ESC ramps the rotor, it does not control it.
            # For the allocator's hold: the band itself (the plant ramps up to exactly W_lim) and a margin.
            hold = self.params.hold_speed_ratio * self._w_lim
            self._open_loop = [-hold < w < hold for w in speeds]
            if not self.params.reversal_redistribution:
                unc = [False] * n
            else:
                unc = [-limit < w < limit or w * c < 0.0 for w, c in zip(speeds, self._last_thrust_list)]
        self.uncontrolled = unc
        return unc

    def _redistribute(self, result, speed: np.ndarray, unc: np.ndarray, dt: float, dropped=None):
        """Move the wrench the uncontrolled rotors miss (thrust deficit, reaction torque) to the others.

        The correction is the least-norm change of the controlled rotors' thrusts that produces it
        (B_c^+ of eq. 73 for the controlled columns; a weighted least-squares fit when fewer than six
        rotors are controlled); signs stay the allocator's (no new reversal),
        magnitudes stay within [f_min, f_max].  The uncontrolled rotors keep their commands, so they
        finish their reversal.  ``dropped``: (N,) bools, failed rotors that take part neither way (the
        allocation counted their thrust already).
        """
        ctrl = ~unc if dropped is None else ~unc & ~dropped
        n_ctrl = int(ctrl.sum())
        if n_ctrl < 3:
            return result
        key = unc.tobytes() if dropped is None else unc.tobytes() + dropped.tobytes()
        pinv = self._pinv_cache.get(key)
        if pinv is None:
            b_c = self._b[:, ctrl]
            if n_ctrl >= 6 and np.linalg.matrix_rank(b_c, tol=1e-9) == 6:
                pinv = np.linalg.pinv(b_c)
            else:
                # Too few controlled rotors for the whole wrench: weighted least squares.
                # Torque rows weighted by 1/arm length: 1 N of rotor thrust ~ 1 N m / arm (§VI-B note 7).
                weights = np.array([1.0, 1.0, 1.0] + [1.0 / self.vehicle.rotor.arm_length_m] * 3)
                pinv = np.linalg.pinv(weights[:, None] * b_c) * weights[None, :]
            if len(self._pinv_cache) < 256:
                self._pinv_cache[key] = pinv
        thrust = np.array(result.rotor_thrust, dtype=float)
        actual = self._cf * speed * np.abs(speed)
        missing = self._b[:, unc] @ (thrust[unc] - actual[unc])
        if self._last_speed is not None and dt > 0.0:
            # Eq. 54: the body feels -J_rot h_i dOmega_i/dt n_i from the reversing rotors.
            previous = np.asarray(self._last_speed, dtype=float)
            missing[3:] += self._spin[:, unc] @ ((speed[unc] - previous[unc]) / dt)
        corrected = thrust[ctrl] + pinv @ missing
        sign = np.where(thrust[ctrl] >= 0.0, 1.0, -1.0)
        corrected = sign * np.clip(sign * corrected, self._f_min, self._f_max)
        thrust[ctrl] = corrected
        speed_cmd = np.array(result.rotor_speed, dtype=float)
        speed_cmd[ctrl] = np.sign(corrected) * np.sqrt(np.abs(corrected) / self._cf)
        return dataclasses.replace(result, rotor_thrust=thrust, rotor_speed=speed_cmd)

    def _geometric_moment(self, t, omega_meas, dt, attitude):
        from omni_model.rotation import quat_exp, quat_integrate, quat_multiply

        sp = self._setpoint
        omega_meas = np.asarray(omega_meas, dtype=float)
        # Reference at t, extrapolated from the setpoint with its rate and acceleration (exact for a
        # rotation about a fixed body axis, the case of every scenario): the 50 Hz hold of omega_des
        # would otherwise feed a 20 ms stale rate into e_omega.
        ahead = t - sp.time_s
        w0 = np.asarray(sp.omega_des, dtype=float)
        dw = np.asarray(sp.omega_dot_des, dtype=float)
        omega_des = w0 + dw * ahead
        self._q_des = quat_multiply(sp.quaternion_des, quat_exp(w0 * ahead + 0.5 * dw * ahead * ahead))
        if attitude is not None:
            q = np.asarray(attitude, dtype=float)
        else:
            # Onboard estimate: the offboard (predicted) attitude, propagated with the gyro.
            last = getattr(self, "_q_est_t", None)
            if last is None or last < sp.time_s - 1e-12 or self._q_est_fresh:
                self._q_est_fresh = False
                span = ahead
            else:
                span = t - last
            if span > 0.0:
                self._q_est = quat_integrate(self._q_est, omega_meas, span)
            self._q_est_t = t
            q = self._q_est
        return self.geometric.moment(q, omega_meas, self._q_des, omega_des, dw, dt)
