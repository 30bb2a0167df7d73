"""The simulated vehicle: rigid body, rotors, motors with their 1 kHz controller (seed 000 §IV, §V-F).

``Plant(vehicle, params).step(state, rotor_speed_cmd, dt) -> state`` is a pure
function: it never changes its input, so a caller may keep old states (for
delays, replays or comparisons).  ``PerfectPlant`` has the same interface with
rotors that follow their commands instantly, for testing the layers above.

What is modelled
----------------
Rigid body (eq. 50-55), in the stack's convention (omni_model.rotation): world
z up, gravity (0, 0, -g), body angular velocity ``w``, q body -> world::

    m p''  = R_bw f + m g_world + f_dist,world                        (eq. 53)
    J w'   = t - sum J_rot h_i W_i' n_i - w x (J w + sum J_rot h_i W_i n_i) + t_dist   (eq. 54)
    q'     = 1/2 q (x) [0, w]                                          (eq. 50)

The rotors' angular momentum (gyroscopic term) is kept, and so is the
reaction torque of the rotors' angular acceleration ``J_rot W' n_i``, which
the paper neglects in the controller (§IV-C) because J_rot << J; the plant
keeps it (``rotor_reaction_torque``) so the controllers meet it as an
unmodelled disturbance.  ``h_i`` is the handedness (omni_model.geometry): the
rotor's spin vector is ``h_i W_i n_i``.

Rotor thrust and drag (eq. 42, 44) through the geometry: ``f_i = c_f sgn(W) W^2``
along ``n_i``, drag torque ``-kappa h_i f_i n_i``, i.e. the wrench is ``B f``
(eq. 15).  Aerodynamic efficacy loss (§VI-B) is plant truth: the thrust rows of
``B`` are scaled by ``thrust_efficacy`` and the torque rows by
``torque_efficacy`` (0.858 and 0.805 in profile ``paper``; the allocator
divides its command by the identified values).

Motors (``rotor_model: motor``, eq. 45-49): with eq. 48 eq. 47 becomes
``W' = G (u - u_bar(|W|))`` in the current commutation direction, G = k_e/(J_rot R)
= ``vehicle.motor.voltage_gain`` (times ``motor_voltage_gain_scale``, the true
motor against the identified one).  The voltage comes from the 1 kHz motor
controller (eq. 80-83, omni_sim.motor_control) with the feed-forward eq. 49,
saturated to [0, battery], and reaches the motor after the pure delay of
Fig. 10 (``vehicle.motor.delay_s``; a fractional delay is applied as the
time-weighted mix of the two controller outputs it falls between).

Reversal model (§III-B, §IV-B; parameter ``reversal_acceleration_rad_s2``):
the tachometer/back-EMF is unusable below ``vehicle.motor.min_closed_loop_speed_rad_s``
(178 rad/s).  Per rotor, with ``W_lim`` that speed:

* command of the other sign while ``|W| > W_lim``: the firmware applies 0 V, the
  rotor brakes along eq. 47 (``W' = -G u_bar(|W|)``), the integral is reset;
* ``|W| <= W_lim`` and a command (either sign; from rest too): the ESC
  commutates open loop and the speed ramps towards the commanded direction at
  the constant ``reversal_acceleration_rad_s2``, through zero if needed, until
  ``|W| >= W_lim`` in the new direction; the command's magnitude has no effect
  (no thrust control in the band);
* then closed loop resumes in the new direction with a zero integral.

So a full reversal from ``W_lim`` to ``-W_lim`` takes ``2 W_lim / a_rev``
(0.237 s at the default 1500 rad/s^2, an assumption: the paper says only that
open-loop commutation is "substantially slower"), plus the braking time from
the speed the rotor had.  A command of exactly 0 switches the motor off (0 V;
it spins down along eq. 47 and stops).  Closed-loop commands below ``W_lim`` are
raised to ``W_lim`` (the ESC's minimum); speeds are not clamped above, the
battery voltage is the limit.

Seed 003 variants (no open-loop band, rotors reverse freely; commands clamped
to +-``vehicle.rotor.speed_max_rad_s``), time constant ``rotor_time_constant_s``
(0.1 s in seed 003 §V), both integrated exactly over each step:

* ``dcmd``: first-order rotor speed, ``W' = (W_cmd - W) / alpha_m``;
* ``td``: first-order thrust (seed 003 eq. 2), ``f' = (f_cmd - f) / alpha_f``,
  ``f_cmd = c_f sgn(W_cmd) W_cmd^2``; the state carries the speed of that thrust.

Ground: the plane z = 0 of the world.  The body origin never goes below it: a substep that
ends below it puts the body on it, takes away the downward velocity (an inelastic contact) and
the horizontal one (the contact sticks; it exerts no torque: a point contact at the body origin,
so the attitude is free).  A vehicle with too little thrust lands and rests there; as soon as
its thrust exceeds its weight it takes off.  Every scenario flies above it (the lowest is the
figure of eight at 0.3 m), where the contact never acts and the flight is unchanged to the bit.

Integration: substeps of at most ``integration_step_s`` (1 ms); each substep
runs the motor controller once (so the firmware runs at the integration rate,
1 kHz by default), advances the rotors, then the rigid body by RK4 with the
wrench of the substep's mean rotor speeds and the rotor momentum's exact
change.  The quaternion is renormalised after every substep.

Speed: ``step`` runs one source, ``omni_sim._kernels.plant_step``: compiled by numba when it is
available, and otherwise -- with a one-line warning -- the same function run by the interpreter
(``OMNI_SIM_NO_NUMBA=1`` asks for that without a warning).  tests/unit/omni_sim/test_kernels.py runs it both ways
and against a frozen copy of the former pure-Python step (tests/oracles/plant_reference.py).  A
state the kernel returns keeps its fields as views of one flat buffer, so it goes back into the
next step without packing.

Rotor faults (``Plant(vehicle, params, faults)``, omni_model.faults): from its start time a rotor stops
(its motor gets 0 V), sticks at a thrust (the ESC holds the speed of that thrust), loses a fraction of
its thrust and drag (its column of eq. 15 scaled) or cannot reverse (a command of the other sign runs it
at min_closed_loop_speed in its own direction).  The state's rotor speeds are what ESC telemetry would
report: a stopped rotor spins down against its command, a damaged propeller shows nothing.

Rotor power (App. B): ``rotor_power_W`` is the mechanical power ``c_t |W|^3``,
which dominates the consumption (Fig. 18); ``PlantState.energy_J`` accumulates
it over the run.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from omni_model.faults import RotorFault
from omni_model.params import ParameterError, from_mapping, spec, validate
from omni_model.state import RigidBodyState
from omni_model.vehicle import Vehicle
from omni_sim import _kernels
from omni_sim.motor_control import MotorControlGains, MotorController

ROTOR_MODELS = ("motor", "dcmd", "td")
PROFILES = ("ideal", "paper")

# §VI-B: identified decrease in efficacy, 14.2 % thrust and 19.5 % torque.
PAPER_THRUST_EFFICACY = 0.858  # 1 - 0.142
PAPER_TORQUE_EFFICACY = 0.805  # 1 - 0.195


@dataclass(frozen=True)
class PlantParams:
    """How the simulated vehicle departs from the ideal model (see the module docstring)."""

    rotor_model: str = spec("rotor dynamics: motor (eq. 45-49 + eq. 80-83), dcmd or td (seed 003)", "",
                            default="motor")
    rotor_time_constant_s: float = spec("time constant of the dcmd / td rotor models (seed 003 alpha)", "s",
                                        0.0, 10.0, exclusive_minimum=True, default=0.1)
    thrust_efficacy: float = spec("true thrust / modelled thrust (§VI-B: 0.858)", "", 0.0, 2.0,
                                  exclusive_minimum=True, default=1.0)
    torque_efficacy: float = spec("true torque / modelled torque (§VI-B: 0.805)", "", 0.0, 2.0,
                                  exclusive_minimum=True, default=1.0)
    integration_step_s: float = spec("largest integration substep (>= 1 kHz, also the motor firmware's rate); "
                                     "at most 10 kHz: every step of the plant costs dt / substep substeps",
                                     "s", 1e-4, 0.001, default=0.001)
    tau_mot_s: float = spec("motor speed control time constant tau_mot (Table IV); at least 5 periods of the "
                            "1 kHz motor firmware that runs eq. 80-83", "s", 0.005, 10.0, default=0.032)
    tau_mot_int_s: float = spec("motor speed control integral time constant (Table IV); at least twice "
                                "tau_mot_s (eq. 82-83 divide by tau_mot,int - tau_mot: k_mot,p <= 2/tau_mot)",
                                "s", 0.01, 100.0, default=0.199)
    motor_voltage_gain_scale: float = spec("true motor gain G / identified G (Table III)", "", 0.1, 10.0,
                                           default=1.0)
    reversal_acceleration_rad_s2: float = spec(
        "open-loop commutation acceleration while |Omega| < min_closed_loop_speed (reversal model)",
        "rad/s^2", 0.0, 1e6, exclusive_minimum=True, default=1500.0)
    rotor_reaction_torque: bool = spec("keep J_rot Omega_dot n_i in eq. 54 (the controller neglects it)", "",
                                       default=True)
    disturbance_force_world_N: tuple[float, float, float] = spec(
        "constant external force, world frame", "N", -1e4, 1e4, length=3, default=(0.0, 0.0, 0.0))
    disturbance_torque_body_N_m: tuple[float, float, float] = spec(
        "constant external torque, body frame", "N m", -1e4, 1e4, length=3, default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.rotor_model not in ROTOR_MODELS:
            raise ParameterError(f"plant.rotor_model = {self.rotor_model!r}; valid: {', '.join(ROTOR_MODELS)}")
        validate(self, "plant.")
        MotorControlGains(self.tau_mot_s, self.tau_mot_int_s)  # eq. 82-83 need tau_int > tau
        if self.tau_mot_int_s < 2.0 * self.tau_mot_s:
            raise ParameterError(
                f"plant.tau_mot_int_s = {self.tau_mot_int_s:g} s must be at least twice plant.tau_mot_s = "
                f"{self.tau_mot_s:g} s (eq. 82-83: k_mot,p = tau_int / (tau (tau_int - tau)) grows without bound "
                f"as tau_int approaches tau)"
            )

    @property
    def motor_gains(self) -> MotorControlGains:
        return MotorControlGains(self.tau_mot_s, self.tau_mot_int_s)


def plant_params_for_profile(profile: str, **overrides: Any) -> PlantParams:
    """``ideal``: no efficacy loss; ``paper``: §VI-B's 14.2 % thrust and 19.5 % torque loss."""
    if profile == "ideal":
        base = PlantParams()
    elif profile == "paper":
        base = PlantParams(thrust_efficacy=PAPER_THRUST_EFFICACY, torque_efficacy=PAPER_TORQUE_EFFICACY)
    else:
        raise ParameterError(f"unknown profile {profile!r}; valid: {', '.join(PROFILES)}")
    return dataclasses.replace(base, **overrides) if overrides else base


def load_plant_params(path: str | Path, node: str = "plant") -> PlantParams:
    """PlantParams from the ``plant:`` section of a params file (``params/sim.yaml`` layout)."""
    section = _ros_parameters(path, node).get("plant")
    if not isinstance(section, dict):
        raise ParameterError(f"{path}: no {node}.ros__parameters.plant section")
    return from_mapping(PlantParams, section, f"{path}: plant: ")


def _ros_parameters(path: str | Path, node: str) -> dict:
    from omni_model.params_yaml import load_document, node_section

    return node_section(load_document(path), node, path)


def _empty() -> np.ndarray:
    return np.zeros(0)


@dataclass
class PlantState(RigidBodyState):
    """Full plant state: the rigid body (inherited fields) plus rotors and motor firmware.

    ``rotor_speed_rad_s`` (N,) signed speeds of eq. 42; ``motor_integral_rad``
    (N,) eq. 81 integrals; ``rotor_direction`` (N,) commutation direction +-1;
    ``rotor_open_loop`` (N,) bool, in the open-loop band; ``motor_voltage_history_V``
    the last L controller outputs, oldest first, an (L, N) array of volts
    (for the Fig. 10 delay; a tuple of L tuples is accepted too);
    ``time_s``; ``energy_J`` rotor mechanical energy so far (App. B).  Empty
    rotor arrays mean "all zero, steady state" and are filled by the plant.
    """

    rotor_speed_rad_s: np.ndarray = field(default_factory=_empty)
    motor_integral_rad: np.ndarray = field(default_factory=_empty)
    rotor_direction: np.ndarray = field(default_factory=_empty)
    rotor_open_loop: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    motor_voltage_history_V: np.ndarray | tuple = ()
    time_s: float = 0.0
    energy_J: float = 0.0

    def copy(self) -> "PlantState":
        return PlantState(
            self.position_m.copy(), self.velocity_m_s.copy(), self.quaternion.copy(),
            self.angular_velocity_rad_s.copy(), self.rotor_speed_rad_s.copy(), self.motor_integral_rad.copy(),
            self.rotor_direction.copy(), self.rotor_open_loop.copy(),
            np.array(self.motor_voltage_history_V, dtype=float), self.time_s, self.energy_J,
        )

    def rigid_body(self) -> RigidBodyState:
        """The kinematic part only (what the observer estimates)."""
        return RigidBodyState(self.position_m.copy(), self.velocity_m_s.copy(), self.quaternion.copy(),
                              self.angular_velocity_rad_s.copy())

    def is_finite(self) -> bool:
        return bool(super().is_finite() and np.all(np.isfinite(self.rotor_speed_rad_s))
                    and math.isfinite(self.time_s))


class Plant:
    """The simulated vehicle (module docstring); ``step`` is pure."""

    def __init__(self, vehicle: Vehicle, params: PlantParams | None = None,
                 faults: Sequence[RotorFault] = ()) -> None:
        self.vehicle = vehicle
        self.params = params if params is not None else PlantParams()
        p = self.params
        n = vehicle.rotor_count
        self.rotor_count = n
        for fault in faults:
            if not isinstance(fault, RotorFault):
                raise ValueError(f"faults must be RotorFault records, got {fault!r}")
            fault.check_rotor_count(n)
        self.faults: tuple[RotorFault, ...] = tuple(faults)
        self._model = p.rotor_model
        self._h_max = p.integration_step_s
        self._mass = vehicle.body.mass_kg
        self._inv_mass = 1.0 / vehicle.body.mass_kg
        self._j = tuple(float(x) for x in vehicle.body.inertia_diag_kg_m2)
        self._inv_j = tuple(1.0 / x for x in self._j)
        self._gz = -vehicle.body.gravity_m_s2
        self._cf = vehicle.rotor.thrust_coefficient
        self._ct = vehicle.rotor.torque_coefficient
        self._speed_max = vehicle.rotor.speed_max_rad_s
        # Wrench map eq. 15 with the efficacy loss as truth: per rotor column (fx..tz) per N of thrust.
        b = np.array(vehicle.wrench_map, dtype=float)
        b[:3] *= p.thrust_efficacy
        b[3:] *= p.torque_efficacy
        self._b_eff = b
        self._columns = [tuple(float(x) for x in b[:, i]) for i in range(n)]
        # Spin axis per rotor scaled by J_rot h_i: rotor momentum = sum W_i * this (eq. 54).
        spin = vehicle.rotor.inertia_kg_m2 * vehicle.geometry.normals * vehicle.geometry.handedness[:, None]
        self._spin = [tuple(float(x) for x in spin[i]) for i in range(n)]
        self._f_dist = tuple(float(x) for x in p.disturbance_force_world_N)
        self._t_dist = tuple(float(x) for x in p.disturbance_torque_body_N_m)
        motor = vehicle.motor
        self._controller = MotorController(motor, p.motor_gains)
        self._kp = p.motor_gains.k_p  # eq. 82
        self._ki = p.motor_gains.k_i  # eq. 83
        self._gain_true = motor.voltage_gain * p.motor_voltage_gain_scale
        self._cu = (motor.cu2, motor.cu1, motor.cu0)
        self._w_lim = motor.min_closed_loop_speed_rad_s
        self._a_rev = p.reversal_acceleration_rad_s2
        self._delay = motor.delay_s
        # History rows needed for the delay at the nominal substep (plus the current output).
        self._history_rows = int(math.floor(self._delay / self._h_max + 1e-9)) + 2
        self._setup_kernel()

    # ------------------------------------------------------------------ compiled kernel
    def _setup_kernel(self) -> None:
        """Constants and buffers of the compiled step (omni_sim._kernels); None: the reference runs."""
        k = _kernels
        n = self.rotor_count
        c = np.zeros(k.C_SIZE)
        c[k.C_H_MAX] = self._h_max
        c[k.C_INV_M] = self._inv_mass
        c[k.C_JX:k.C_JZ + 1] = self._j
        c[k.C_IJX:k.C_IJZ + 1] = self._inv_j
        c[k.C_GZ] = self._gz
        c[k.C_CF] = self._cf
        c[k.C_CT] = self._ct
        c[k.C_SPEED_MAX] = self._speed_max
        c[k.C_GAIN] = self._gain_true
        c[k.C_CU2], c[k.C_CU1], c[k.C_CU0] = self._cu
        c[k.C_W_LIM] = self._w_lim
        c[k.C_A_REV] = self._a_rev
        c[k.C_DELAY] = self._delay
        c[k.C_INV_G] = self._controller.inverse_gain
        c[k.C_KP] = self._kp
        c[k.C_KI] = self._ki
        c[k.C_U_MAX] = self._controller.max_voltage_V
        c[k.C_REACTION] = 1.0 if self.params.rotor_reaction_torque else 0.0
        c[k.C_TAU_ROTOR] = self.params.rotor_time_constant_s
        c[k.C_FDX:k.C_FDZ + 1] = self._f_dist
        c[k.C_TDX:k.C_TDZ + 1] = self._t_dist
        self._kc = c
        self._kcols = np.ascontiguousarray(np.array(self._columns, dtype=float).reshape(n, 6))
        self._kspin = np.ascontiguousarray(np.array(self._spin, dtype=float).reshape(n, 3))
        self._kmodel = {"motor": k.MODEL_MOTOR, "dcmd": k.MODEL_DCMD, "td": k.MODEL_TD}[self._model]
        offsets = k.layout(n, self._history_rows)
        self._ko = offsets
        self._ksize = offsets["size"]
        # One source: the compiled plant_step when numba loads, else the same function run by the interpreter.
        if k.load() is None and not _kernels_disabled():
            _warn_once(f"omni_sim.plant: {k.LOADER.error}; the plant step runs uncompiled (about 15x slower)")
        self._kernel = k.plant_step

    def _own_buffers(self, state) -> tuple[np.ndarray, np.ndarray] | None:
        """The (y, open_loop) buffers of a state the kernel produced, if its fields are still views of them."""
        d = getattr(state, "__dict__", None)
        y = d.get("_y") if d is not None else None
        if y is not None and y.size == self._ksize:
            ol = d["_ol"]
            if (state.position_m.base is y and state.velocity_m_s.base is y and state.quaternion.base is y
                    and state.angular_velocity_rad_s.base is y and state.rotor_speed_rad_s.base is y
                    and state.motor_integral_rad.base is y and state.rotor_direction.base is y
                    and getattr(state.motor_voltage_history_V, "base", None) is y and state.rotor_open_loop is ol):
                return y, ol
        return None

    def _pack(self, state: PlantState) -> tuple[np.ndarray, np.ndarray]:
        """(y, open_loop) buffers of a complete state for the kernel (its own if it came from one)."""
        own = self._own_buffers(state)
        if own is not None:
            return own
        n = self.rotor_count
        y = np.concatenate((
            np.asarray(state.position_m, float).reshape(3), np.asarray(state.velocity_m_s, float).reshape(3),
            np.asarray(state.quaternion, float).reshape(4), np.asarray(state.angular_velocity_rad_s, float).reshape(3),
            np.asarray(state.rotor_speed_rad_s, float).reshape(n), np.asarray(state.motor_integral_rad, float).reshape(n),
            np.asarray(state.rotor_direction, float).reshape(n),
            np.asarray(state.motor_voltage_history_V, float).reshape(self._history_rows * n), (0.0,)))
        ol = np.ascontiguousarray(state.rotor_open_loop, dtype=np.bool_).reshape(n)
        return y, ol

    def _unpack(self, y: np.ndarray, ol: np.ndarray, time_s: float) -> PlantState:
        o = self._ko
        n = self.rotor_count
        a, b, c, e = o["speed"], o["integral"], o["direction"], o["history"]
        out = PlantState(y[0:3], y[3:6], y[6:10], y[10:13], y[a:b], y[b:c], y[c:e], ol,
                         y[e:o["energy"]].reshape(self._history_rows, n), time_s, float(y[o["energy"]]))
        d = out.__dict__
        d["_y"] = y
        d["_ol"] = ol
        return out

    # ------------------------------------------------------------------ states
    def make_state(self, position_m: Sequence[float] = (0.0, 0.0, 0.0),
                   quaternion: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
                   velocity_m_s: Sequence[float] = (0.0, 0.0, 0.0),
                   angular_velocity_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
                   rotor_speed_rad_s: Sequence[float] | None = None, time_s: float = 0.0) -> PlantState:
        """A plant state with rotors in steady state at ``rotor_speed_rad_s`` (zero if None)."""
        speeds = np.zeros(self.rotor_count) if rotor_speed_rad_s is None else np.array(rotor_speed_rad_s, float)
        if speeds.shape != (self.rotor_count,):
            raise ValueError(f"rotor_speed_rad_s has shape {speeds.shape}; allowed: ({self.rotor_count},)")
        q = np.array(quaternion, dtype=float)
        q = q / np.linalg.norm(q)
        return self._complete(PlantState(np.array(position_m, float), np.array(velocity_m_s, float), q,
                                         np.array(angular_velocity_rad_s, float), speeds, time_s=time_s))

    def _complete(self, state: RigidBodyState) -> PlantState:
        """Fill missing rotor/firmware fields assuming steady state at the given speeds."""
        n = self.rotor_count
        if not isinstance(state, PlantState):
            state = PlantState(state.position_m, state.velocity_m_s, state.quaternion, state.angular_velocity_rad_s)
        speeds = state.rotor_speed_rad_s if state.rotor_speed_rad_s.size else np.zeros(n)
        if speeds.shape != (n,):
            raise ValueError(f"rotor_speed_rad_s has shape {speeds.shape}; allowed: ({n},)")
        integral = state.motor_integral_rad if state.motor_integral_rad.size else np.zeros(n)
        direction = state.rotor_direction if state.rotor_direction.size else np.where(speeds < 0, -1.0, 1.0)
        open_loop = (state.rotor_open_loop if state.rotor_open_loop.size
                     else np.abs(speeds) < self._w_lim if self._model == "motor" else np.zeros(n, bool))
        history = state.motor_voltage_history_V
        if len(history) != self._history_rows or any(len(row) != n for row in history):
            steady = np.array([self._controller.steady_state_voltage(w) if w != 0.0 else 0.0 for w in speeds])
            history = np.tile(steady, (self._history_rows, 1))
        return PlantState(state.position_m, state.velocity_m_s, state.quaternion, state.angular_velocity_rad_s,
                          speeds, integral, direction, open_loop, history, state.time_s, state.energy_J)

    # ------------------------------------------------------------------ outputs
    def rotor_thrust(self, state: PlantState) -> np.ndarray:
        """Eq. 42 (load-cell coefficients, before efficacy): f_i = c_f sgn(W) W^2, N."""
        w = np.asarray(state.rotor_speed_rad_s, dtype=float)
        return self._cf * w * np.abs(w)

    def wrench(self, state: PlantState) -> np.ndarray:
        """(6,) body wrench (f; t) the rotors actually produce: efficacy-scaled B f (eq. 15), no disturbance;
        a propeller efficiency fault active at ``state.time_s`` scales its rotor's column."""
        b = self._b_eff
        damaged = [f for f in self.active_faults(float(getattr(state, "time_s", 0.0))) if f.kind == "efficiency"]
        if damaged:
            b = b.copy()
            for fault in damaged:
                b[:, fault.index] *= fault.value
        return b @ self.rotor_thrust(state)

    def rotor_power_W(self, state: PlantState) -> np.ndarray:
        """App. B, eq. 94: mechanical rotor power c_t |W|^3 per rotor, W."""
        w = np.abs(np.asarray(state.rotor_speed_rad_s, dtype=float))
        return self._ct * w**3

    def motor_speed_derivative(self, speed_rad_s: float, voltage_V: float) -> float:
        """Eq. 47 with eq. 48-49: dW/dt = G (u - u_bar(|W|)) for |W| in the commutation direction, rad/s^2.

        The same expression the motor model integrates; for open-loop studies (Fig. 10).
        """
        w = abs(speed_rad_s)
        cu2, cu1, cu0 = self._cu
        return self._gain_true * (voltage_V - ((cu2 * w + cu1) * w + cu0))

    # ------------------------------------------------------------------ dynamics
    def step(self, state: RigidBodyState, rotor_speed_cmd: Sequence[float], dt: float,
             disturbance: Sequence[float] | None = None) -> PlantState:
        """Advance by ``dt`` s with constant signed rotor speed commands (N,) rad/s.

        ``disturbance``: optional (6,) extra (force world N; torque body N m) for
        this step, added to the constant ones of the params.  Returns a new state.
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"dt = {dt!r} s; allowed range (0, 1] s")
        kernel = self._kernel
        cmd = rotor_speed_cmd
        kcols = self._kcols
        if self.faults:
            cmd, columns = self._apply_faults(state, rotor_speed_cmd)
            if columns is not self._columns:
                kcols = np.ascontiguousarray(np.array(columns, dtype=float).reshape(self.rotor_count, 6))
        if type(cmd) is not np.ndarray or cmd.dtype != np.float64 or not cmd.flags.c_contiguous:
            cmd = np.ascontiguousarray(cmd, dtype=np.float64)
        n = self.rotor_count
        if cmd.shape != (n,):
            raise ValueError(f"rotor_speed_cmd has {cmd.size} entries; allowed: {n}")
        constants = self._kc
        if disturbance is not None:
            d = np.asarray(disturbance, dtype=float).ravel()
            if d.size != 6 or not np.all(np.isfinite(d)):
                raise ValueError(f"disturbance = {disturbance!r}; allowed: 6 finite values (N, N m)")
            constants = constants.copy()
            constants[_kernels.C_FDX:_kernels.C_TDZ + 1] += d
        buffers = self._own_buffers(state)
        if buffers is None:
            if not isinstance(state, PlantState) or state.rotor_speed_rad_s.size != n \
                    or len(state.motor_voltage_history_V) != self._history_rows:
                state = self._complete(state)
            buffers = self._pack(state)
        y, open_loop = buffers
        y_out = np.empty(self._ksize)
        open_out = np.empty(n, dtype=np.bool_)
        status = kernel(y, open_loop, cmd, constants, kcols, self._kspin, self._kmodel,
                        self._history_rows, float(dt), float(state.energy_J), y_out, open_out)
        if status != _kernels.OK:
            raise ValueError(f"rotor_speed_cmd = {cmd.tolist()!r} is not finite; allowed range (-inf, inf) rad/s")
        return self._unpack(y_out, open_out, state.time_s + dt)

    # ------------------------------------------------------------------ faults
    def active_faults(self, time_s: float) -> list[RotorFault]:
        """The faults that have started at ``time_s`` (a step that starts at or after start_s has it)."""
        return [f for f in self.faults if time_s >= f.start_s - 1e-9]

    def _apply_faults(self, state: RigidBodyState, rotor_speed_cmd: Sequence[float]):
        """(the speed commands the motors see, the wrench columns) for the faults active over this step.

        The faults act where the hardware fails (omni_model.faults): stop and stuck replace the command the
        motor controller receives (0: motor off; the speed of the stuck thrust), no-reverse replaces a command
        of the other sign by the minimum closed-loop speed in the rotor's direction, efficiency scales the
        rotor's column of the wrench map eq. 15 (thrust and drag torque of a damaged propeller).
        """
        time_s = float(getattr(state, "time_s", 0.0))
        active = self.active_faults(time_s)
        cmd = np.array(rotor_speed_cmd, dtype=np.float64)
        columns = self._columns
        if not active or cmd.shape != (self.rotor_count,) or not np.all(np.isfinite(cmd)):
            return cmd, columns   # a malformed command is refused by the step, not repaired by a fault
        speeds = getattr(state, "rotor_speed_rad_s", None)
        for fault in active:
            i = fault.index
            if fault.kind == "stop":
                cmd[i] = 0.0
            elif fault.kind == "stuck":
                cmd[i] = math.copysign(math.sqrt(abs(fault.value) / self._cf), fault.value)
            elif fault.kind == "no-reverse":
                w = float(speeds[i]) if speeds is not None and len(speeds) == self.rotor_count else 0.0
                if w == 0.0 and getattr(state, "rotor_direction", np.zeros(0)).size == self.rotor_count:
                    w = float(state.rotor_direction[i])
                direction = 1.0 if w >= 0.0 else -1.0
                if cmd[i] * direction < 0.0:
                    cmd[i] = direction * max(self._w_lim, 1.0)
            else:   # efficiency
                if columns is self._columns:
                    columns = list(columns)
                columns[i] = tuple(fault.value * x for x in columns[i])
        return cmd, columns

class PerfectPlant(Plant):
    """Same interface; the rotor speeds equal their commands at once (no motor, no reversal band).

    Efficacy loss and disturbances of the params still apply.
    """

    def __init__(self, vehicle: Vehicle, params: PlantParams | None = None) -> None:
        super().__init__(vehicle, params)
        self._model = "perfect"
        self._w_lim = 0.0
        self._kmodel = _kernels.MODEL_PERFECT


_WARNED: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        print(message, file=sys.stderr)


def _kernels_disabled() -> bool:
    import os

    return os.environ.get("OMNI_SIM_NO_NUMBA", "") not in ("", "0")
