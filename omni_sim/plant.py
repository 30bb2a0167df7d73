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

Speed: ``step`` runs a compiled kernel (omni_sim._kernels, numba) of exactly this model when
numba is available, and otherwise -- with a one-line warning -- the pure-Python reference
``Plant._step_reference`` (plain float arithmetic, numpy's per-call overhead dominating for
3-vectors); ``OMNI_SIM_NO_NUMBA=1`` forces the reference.  The two agree to rounding
(tests/test_kernels.py).  A state the kernel returns keeps its fields as views of one flat
buffer, so it goes back into the next step without packing.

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
import yaml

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
        self._exp_cache: dict[float, float] = {}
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
        self._kernel = k.load()
        if self._kernel is None and not _kernels_disabled():
            _warn_once(f"omni_sim.plant: {k.LOADER.error}; using the pure-Python plant (about 10x slower)")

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
        if kernel is None:
            return self._step_reference(state, rotor_speed_cmd, dt, disturbance)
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

    def _step_reference(self, state: RigidBodyState, rotor_speed_cmd: Sequence[float], dt: float,
                        disturbance: Sequence[float] | None = None) -> PlantState:
        """The pure-Python step: the reference the compiled kernel is tested against, and its fallback."""
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.0 < dt <= 1.0):
            raise ValueError(f"dt = {dt!r} s; allowed range (0, 1] s")
        cmd = [float(c) for c in rotor_speed_cmd]
        if len(cmd) != self.rotor_count:
            raise ValueError(f"rotor_speed_cmd has {len(cmd)} entries; allowed: {self.rotor_count}")
        if not all(math.isfinite(c) for c in cmd):
            raise ValueError(f"rotor_speed_cmd = {cmd!r} is not finite; allowed range (-inf, inf) rad/s")
        columns = self._columns
        if self.faults:
            faulted, columns = self._apply_faults(state, cmd)
            cmd = [float(c) for c in faulted]
        if not isinstance(state, PlantState) or state.rotor_speed_rad_s.size != self.rotor_count \
                or len(state.motor_voltage_history_V) != self._history_rows:
            state = self._complete(state)
        fdx, fdy, fdz = self._f_dist
        tdx, tdy, tdz = self._t_dist
        if disturbance is not None:
            d = [float(x) for x in disturbance]
            if len(d) != 6 or not all(math.isfinite(x) for x in d):
                raise ValueError(f"disturbance = {disturbance!r}; allowed: 6 finite values (N, N m)")
            fdx += d[0]; fdy += d[1]; fdz += d[2]
            tdx += d[3]; tdy += d[4]; tdz += d[5]
        substeps = max(1, int(math.ceil(dt / self._h_max - 1e-9)))
        h = dt / substeps

        px, py, pz = state.position_m.tolist()
        vx, vy, vz = state.velocity_m_s.tolist()
        q0, q1, q2, q3 = state.quaternion.tolist()
        wx, wy, wz = state.angular_velocity_rad_s.tolist()
        speeds = state.rotor_speed_rad_s.tolist()
        integral = state.motor_integral_rad.tolist()
        direction = state.rotor_direction.tolist()
        open_loop = state.rotor_open_loop.tolist()
        history = state.motor_voltage_history_V
        if isinstance(history, np.ndarray):
            history = tuple(tuple(row) for row in history.tolist())
        energy = state.energy_J
        ct = self._ct
        cf = self._cf
        spin = self._spin
        inv_m = self._inv_mass
        jx, jy, jz = self._j
        ijx, ijy, ijz = self._inv_j
        gz = self._gz
        reaction = self.params.rotor_reaction_torque
        n = self.rotor_count

        for _ in range(substeps):
            old = speeds
            if self._model == "motor":
                speeds, integral, direction, open_loop, history = self._motor_substep(
                    cmd, speeds, integral, direction, open_loop, history, h)
            elif self._model == "perfect":
                speeds = cmd
            else:
                speeds = self._first_order_substep(cmd, speeds, h)
            # Wrench of the substep's mean speeds, rotor momentum and its change (eq. 54).
            fx = fy = fz = tx = ty = tz = 0.0
            hx = hy = hz = 0.0
            dhx = dhy = dhz = 0.0
            power = 0.0
            for w0, w1, (c0, c1, c2, c3, c4, c5), (s0, s1, s2) in zip(old, speeds, columns, spin):
                wm = 0.5 * (w0 + w1)
                a = wm if wm >= 0.0 else -wm
                f = cf * wm * a
                fx += f * c0; fy += f * c1; fz += f * c2
                tx += f * c3; ty += f * c4; tz += f * c5
                hx += wm * s0; hy += wm * s1; hz += wm * s2
                dw = w1 - w0
                dhx += dw * s0; dhy += dw * s1; dhz += dw * s2
                power += a * a * a
            energy += ct * power * h
            tx += tdx; ty += tdy; tz += tdz
            if reaction:
                inv_h = 1.0 / h
                tx -= dhx * inv_h; ty -= dhy * inv_h; tz -= dhz * inv_h
            fx *= inv_m; fy *= inv_m; fz *= inv_m
            ax_d = fdx * inv_m; ay_d = fdy * inv_m; az_d = fdz * inv_m + gz

            # RK4 on (p, v, q, w) with constant body force/torque and rotor momentum.
            def deriv(q0, q1, q2, q3, wx, wy, wz):
                # acceleration: R_bw(q) f/m + g (rotation of a vector by a quaternion, q may drift from unit)
                cx = 2.0 * (q2 * fz - q3 * fy)
                cy = 2.0 * (q3 * fx - q1 * fz)
                cz = 2.0 * (q1 * fy - q2 * fx)
                ax = fx + q0 * cx + (q2 * cz - q3 * cy) + ax_d
                ay = fy + q0 * cy + (q3 * cx - q1 * cz) + ay_d
                az = fz + q0 * cz + (q1 * cy - q2 * cx) + az_d
                # eq. 50: q' = 1/2 q (x) [0, w]
                dq0 = -0.5 * (q1 * wx + q2 * wy + q3 * wz)
                dq1 = 0.5 * (q0 * wx + q2 * wz - q3 * wy)
                dq2 = 0.5 * (q0 * wy + q3 * wx - q1 * wz)
                dq3 = 0.5 * (q0 * wz + q1 * wy - q2 * wx)
                # eq. 54 with diagonal J
                lx = jx * wx + hx
                ly = jy * wy + hy
                lz = jz * wz + hz
                dwx = (tx - (wy * lz - wz * ly)) * ijx
                dwy = (ty - (wz * lx - wx * lz)) * ijy
                dwz = (tz - (wx * ly - wy * lx)) * ijz
                return ax, ay, az, dq0, dq1, dq2, dq3, dwx, dwy, dwz

            hh = 0.5 * h
            a1x, a1y, a1z, d10, d11, d12, d13, e1x, e1y, e1z = deriv(q0, q1, q2, q3, wx, wy, wz)
            a2x, a2y, a2z, d20, d21, d22, d23, e2x, e2y, e2z = deriv(
                q0 + hh * d10, q1 + hh * d11, q2 + hh * d12, q3 + hh * d13, wx + hh * e1x, wy + hh * e1y, wz + hh * e1z)
            a3x, a3y, a3z, d30, d31, d32, d33, e3x, e3y, e3z = deriv(
                q0 + hh * d20, q1 + hh * d21, q2 + hh * d22, q3 + hh * d23, wx + hh * e2x, wy + hh * e2y, wz + hh * e2z)
            a4x, a4y, a4z, d40, d41, d42, d43, e4x, e4y, e4z = deriv(
                q0 + h * d30, q1 + h * d31, q2 + h * d32, q3 + h * d33, wx + h * e3x, wy + h * e3y, wz + h * e3z)
            h6 = h / 6.0
            # position: p' = v with v from the stages, exactly p += h v0 + h^2/6 (a1 + a2 + a3)
            hh6 = h * h6
            px += h * vx + hh6 * (a1x + a2x + a3x)
            py += h * vy + hh6 * (a1y + a2y + a3y)
            pz += h * vz + hh6 * (a1z + a2z + a3z)
            vx += h6 * (a1x + 2.0 * (a2x + a3x) + a4x)
            vy += h6 * (a1y + 2.0 * (a2y + a3y) + a4y)
            vz += h6 * (a1z + 2.0 * (a2z + a3z) + a4z)
            q0 += h6 * (d10 + 2.0 * (d20 + d30) + d40)
            q1 += h6 * (d11 + 2.0 * (d21 + d31) + d41)
            q2 += h6 * (d12 + 2.0 * (d22 + d32) + d42)
            q3 += h6 * (d13 + 2.0 * (d23 + d33) + d43)
            wx += h6 * (e1x + 2.0 * (e2x + e3x) + e4x)
            wy += h6 * (e1y + 2.0 * (e2y + e3y) + e4y)
            wz += h6 * (e1z + 2.0 * (e2z + e3z) + e4z)
            norm = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            q0 *= norm; q1 *= norm; q2 *= norm; q3 *= norm
            if pz < 0.0:
                # The ground plane z = 0 (module docstring): an inelastic point contact at the body origin
                # that sticks (no sliding); above the ground this branch never runs.
                pz = 0.0
                if vz < 0.0:
                    vz = 0.0
                vx = 0.0; vy = 0.0

        return PlantState(
            np.array((px, py, pz)), np.array((vx, vy, vz)), np.array((q0, q1, q2, q3)), np.array((wx, wy, wz)),
            np.array(speeds), np.array(integral), np.array(direction), np.array(open_loop, dtype=bool),
            np.array(history, dtype=float), state.time_s + dt, energy,
        )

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

    # ------------------------------------------------------------------ rotors
    def _first_order_substep(self, cmd: list[float], speeds: list[float], h: float) -> list[float]:
        """Seed 003 dcmd (speed) / td (thrust, eq. 2) first-order models, exact over h."""
        decay = self._exp_cache.get(h)
        if decay is None:
            decay = math.exp(-h / self.params.rotor_time_constant_s)
            if len(self._exp_cache) < 64:
                self._exp_cache[h] = decay
        w_max = self._speed_max
        cf = self._cf
        out = []
        for c, w in zip(cmd, speeds):
            c = max(-w_max, min(w_max, c))
            if self._model == "dcmd":
                out.append(c + (w - c) * decay)
            else:
                f_cmd = cf * c * abs(c)
                f = f_cmd + (cf * w * abs(w) - f_cmd) * decay
                out.append(math.copysign(math.sqrt(abs(f) / cf), f))
        return out

    def _motor_substep(self, cmd: list[float], speeds: list[float], integral: list[float], direction: list[float],
                       open_loop: list[bool], history: tuple, h: float):
        """One firmware tick and motor integration for every rotor (eq. 47-49, 80-83, reversal model)."""
        cu2, cu1, cu0 = self._cu
        gain = self._gain_true
        w_lim = self._w_lim
        a_rev = self._a_rev
        inv_g = self._controller.inverse_gain
        kp = self._kp
        ki = self._ki
        u_max = self._controller.max_voltage_V
        # Fig. 10 delay: applied voltage = mix of the outputs `lag` and `lag + 1` ticks ago.
        delay_ticks = self._delay / h
        lag = int(math.floor(delay_ticks + 1e-9))
        frac = delay_ticks - lag
        if lag + 1 > len(history):  # a substep far below the nominal one: clamp to the longest delay kept
            lag, frac = len(history) - 1, 1.0
        new_speeds: list[float] = []
        new_integral: list[float] = []
        new_direction: list[float] = []
        new_open: list[bool] = []
        outputs: list[float] = []
        for i in range(len(cmd)):
            c = cmd[i]
            d = direction[i]
            ol = open_loop[i]
            z = integral[i]
            s = d * speeds[i]  # speed in the commutation direction
            if s < 0.0 and not ol:
                d = -d
                s = -s
            c_dir = 1.0 if c > 0.0 else (-1.0 if c < 0.0 else 0.0)
            ramp = False
            u = 0.0
            if c_dir == 0.0:
                ol = False  # motor off: 0 V, spins down along eq. 47
                z = 0.0
                if s < 0.0:  # switched off while passing zero in the open-loop band
                    d = -d
                    s = -s
            elif ol or s < w_lim or (c_dir != d and s <= w_lim):
                # Open-loop band (or in it already): ramp towards the commanded direction.
                if c_dir != d:
                    d = c_dir
                    s = -s
                ramp = True
            elif c_dir != d:
                z = 0.0  # reversal requested above the band: brake with 0 V
            else:
                # eq. 81 inline (MotorController.voltage, the same law; a call per rotor costs too much here)
                target = -c if c < 0.0 else c
                if target < w_lim:
                    target = w_lim
                e = target - s
                z_new = z + e * h
                u = inv_g * (kp * e + ki * z_new) + ((cu2 * s + cu1) * s + cu0)
                if u > u_max:
                    u = u_max
                    if e <= 0.0:
                        z = z_new
                elif u < 0.0:
                    u = 0.0
                    if e >= 0.0:
                        z = z_new
                else:
                    z = z_new
            if ramp:
                # Open-loop commutation: constant acceleration towards the commanded direction.
                ol = True
                z = 0.0
                s += a_rev * h
                if s >= w_lim:  # the ramp ends at the threshold, closed loop from the next tick
                    s = w_lim
                    ol = False
                a = abs(s)
                u = (cu2 * a + cu1) * a + cu0  # the equivalent voltage, for the delay line on re-entry
                outputs.append(u)
            else:
                outputs.append(u)
                # Output u_{k-lag} = history[-lag] holds (1 - frac) of the substep, u_{k-lag-1} the rest.
                if lag:
                    u_applied = (1.0 - frac) * history[-lag][i] + frac * history[-lag - 1][i]
                else:
                    u_applied = (1.0 - frac) * u + frac * history[-1][i]
                # Heun on W' = G (u - u_bar(W)), stops at zero (0 V cannot reverse the motor).
                f0 = gain * (u_applied - ((cu2 * s + cu1) * s + cu0))
                s1 = s + h * f0
                if s1 < 0.0:
                    s1 = 0.0
                f1 = gain * (u_applied - ((cu2 * s1 + cu1) * s1 + cu0))
                s = s + 0.5 * h * (f0 + f1)
                if s < 0.0:
                    s = 0.0
            new_speeds.append(d * s)
            new_integral.append(z)
            new_direction.append(d)
            new_open.append(ol)
        # The current outputs join the delay line; with lag >= 1 they act from a later tick on.
        history = history[1:] + (tuple(outputs),)
        return new_speeds, new_integral, new_direction, new_open, history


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
