"""The ROS-free closed loop at the paper's rates (seed 000 §VI-A), used by `omni sim`.

Loops and rates (one simulated millisecond is the base tick):

* plant with its 1 kHz motor controller (omni_sim.plant) -- integration substeps of 1 ms;
* onboard, 500 Hz: gyro, then :class:`omni_allocator.rate.OnboardRateLoop` (eq. 68 or seed 003's
  moment law, then the allocator eq. 69-79) -- the class the rate_loop node runs;
* mocap, 200 Hz: pose with noise, delivered after ``mocap_delay_s``;
* offboard, 50 Hz: :class:`OffboardController` (observer + position + attitude control), the
  commands reaching the vehicle ``latency_s - mocap_delay_s`` later, so the loop sees
  ``latency_s`` (39 ms) from pose capture to command on board; the observer predicts its
  estimate forward by that latency (§VI-A).

Profiles (:data:`PROFILES`): ``ideal`` -- no noise, no latency, no efficacy loss, the
controllers see the true state; ``paper`` -- mocap and gyro noise, 39 ms latency and the
§VI-B efficacy loss in the plant, compensated in the allocator with the identified values.

A run stops early, with ``diverged`` set and the time and reason reported, when the state is
not finite or leaves the bounds of :class:`SimConfig`.

Speed: Python runs only the ticks with Python-level work (offboard 50 Hz, record 100 Hz, a
command reaching the vehicle); between them :mod:`omni_harness._segment` flies the onboard side in
one compiled call -- gyro, mocap capture, the rate loop's compiled tick
(:class:`omni_allocator._tick.CompiledTick`, the one ``OnboardRateLoop.step`` runs too),
plant, record row -- and hands any tick that tick does not cover back to
``OnboardRateLoop.step``.  Without numba (or with the segment not applicable: geometric law,
other plants) the same loop runs every tick in Python; both give the same floats
(tests/closed_loop/test_segment.py).  The observer is the compiled variant of the reference
(``omni_mocap_bridge.observer.make_observer``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omni_allocator.allocation import ControlAllocator
from omni_model.fault_attitude import FAULT_ATTITUDE, fault_reference
from omni_allocator.fault_detect import FaultDetectorParams
from omni_model.geometric_law import GeometricGains, check_gain_conditions
from omni_allocator.rate import AttitudeSetpoint, OnboardRateLoop, RateGains, RateLoopParams
from omni_attitude_ctrl.attitude import AttitudeController, AttitudeGains
from omni_model import load_vehicle, params_file
from omni_model.faults import parse_fault
from omni_model.params import spec, validate
from omni_model.state import Reference, RigidBodyState
from omni_model.vehicle import Vehicle
from omni_position_ctrl.geometric import GeometricPositionController
from omni_position_ctrl.position import PositionController, PositionGains
from omni_position_ctrl.trajectory import Trajectory, make_scenario
from omni_harness import _segment, metrics as metrics_mod, node_params
from omni_harness.start import hover_start
from omni_sim.plant import PAPER_THRUST_EFFICACY, PAPER_TORQUE_EFFICACY, Plant, PlantParams
from omni_sim.sensors import BufferedNormals

LAWS = ("cascaded", "geometric")
FAULT_DETECTION = ("off", "esc", "residual")
MAX_RECORD_BYTES = 4 * 2**30  # memory a run may take for its records (rate ticks, metric samples)


@dataclass(frozen=True)
class SimProfile:
    """Sensing, latency and efficacy of a run."""

    name: str
    perfect_state: bool
    latency_s: float = spec("pose capture to command on board (§VI-A: 39 ms)", "s", 0.0, 1.0, default=0.0)
    mocap_delay_s: float = spec("pose capture to pose at the observer (part of latency_s)", "s", 0.0, 1.0,
                                default=0.0)
    mocap_position_noise_m: float = spec("mocap position noise (std dev per axis)", "m", 0.0, 1.0, default=0.0)
    mocap_attitude_noise_rad: float = spec("mocap attitude noise (std dev per axis)", "rad", 0.0, 1.0,
                                           default=0.0)
    gyro_noise_rad_s: float = spec("gyro noise (std dev per axis, per sample)", "rad/s", 0.0, 10.0, default=0.0)
    gyro_resolution_rad_s: float = spec("gyro quantisation step (0: none; MPU-9250 §III-C: 1.06e-3, as "
                                        "params/sim.yaml gives the plant node)", "rad/s", 0.0, 1.0, default=0.0)
    thrust_efficacy: float = spec("plant thrust efficacy and the allocator's identified value (§VI-B)", "",
                                  0.0, 2.0, exclusive_minimum=True, default=1.0)
    torque_efficacy: float = spec("plant torque efficacy and the allocator's identified value (§VI-B)", "",
                                  0.0, 2.0, exclusive_minimum=True, default=1.0)

    def __post_init__(self) -> None:
        validate(self, f"profile {self.name}: ")
        if self.mocap_delay_s > self.latency_s:
            raise ValueError(f"profile {self.name}: mocap_delay_s = {self.mocap_delay_s} s exceeds "
                             f"latency_s = {self.latency_s} s")


PROFILES: dict[str, SimProfile] = {
    "ideal": SimProfile("ideal", perfect_state=True),
    "paper": SimProfile(
        "paper", perfect_state=False, latency_s=0.039, mocap_delay_s=0.010,
        mocap_position_noise_m=3e-4, mocap_attitude_noise_rad=2e-3, gyro_noise_rad_s=5e-3,
        gyro_resolution_rad_s=1.06e-3,
        thrust_efficacy=PAPER_THRUST_EFFICACY, torque_efficacy=PAPER_TORQUE_EFFICACY,
    ),
}


@dataclass(frozen=True)
class VehicleTruth:
    """How the flown vehicle departs from the one the controllers, observer and allocator assume.

    The plant flies ``mass_scale`` times the mass, ``inertia_scale`` times each principal moment and
    its centre of mass ``com_offset_m`` from the body origin (the rotor positions relative to the
    centre of mass shift by ``-com_offset_m``, so the thrusts make a torque the model does not
    expect; the pose the mocap reports stays that of the centre of mass).  Commands reach the
    vehicle ``latency_error_s`` later than the latency the observer predicts by.
    """

    mass_scale: float = spec("true mass / modelled mass", "", 0.0, 10.0, exclusive_minimum=True, default=1.0)
    inertia_scale: float = spec("true / modelled principal moments of inertia", "", 0.0, 10.0,
                                exclusive_minimum=True, default=1.0)
    com_offset_m: tuple[float, float, float] = spec("centre of mass from the body origin, body frame", "m",
                                                    -1.0, 1.0, length=3, default=(0.0, 0.0, 0.0))
    latency_error_s: float = spec("true latency minus the profile's (which the observer predicts by)", "s",
                                  -1.0, 1.0, default=0.0)

    def __post_init__(self) -> None:
        validate(self, "truth.")

    @property
    def is_nominal(self) -> bool:
        return self == VehicleTruth()

    def apply(self, vehicle: Vehicle) -> Vehicle:
        """The vehicle the plant flies: ``vehicle`` with this mass, inertia and centre of mass."""
        if self.mass_scale == 1.0 and self.inertia_scale == 1.0 and not any(self.com_offset_m):
            return vehicle
        from omni_model.geometry import RotorGeometry

        body = dataclasses.replace(vehicle.body, mass_kg=vehicle.body.mass_kg * self.mass_scale,
                                   inertia_diag_kg_m2=tuple(j * self.inertia_scale
                                                            for j in vehicle.body.inertia_diag_kg_m2))
        g = vehicle.geometry
        geometry = RotorGeometry(g.name, g.positions_m - np.asarray(self.com_offset_m), g.normals, g.handedness)
        return dataclasses.replace(vehicle, body=body, geometry=geometry)


@dataclass(frozen=True)
class SimConfig:
    """One run: scenario, law, profile, rates and divergence bounds."""

    scenario: str = "hover"
    law: str | None = None                # None: the scenario's default (cascaded for the octorotor)
    rotor_compensation: bool = True       # seed 003's alpha term (geometric law only)
    profile: str | None = None            # None: the scenario's default
    seed: int = 0
    duration_s: float | None = None       # None: the trajectory's duration
    trajectory_options: dict = field(default_factory=dict)
    plant_rate_hz: int = 1000
    rate_loop_hz: int = 500
    mocap_hz: int = 200
    offboard_hz: int = 50
    record_hz: int = 100                  # reference/error sampling for the metrics
    max_position_error_m: float = 10.0    # divergence bounds
    max_attitude_rate_rad_s: float = 100.0
    vehicle_file: str | None = None       # None: the scenario's vehicle
    position_gains: PositionGains = field(default_factory=PositionGains)
    attitude_gains: AttitudeGains = field(default_factory=AttitudeGains)
    rate_gains: RateGains = field(default_factory=RateGains)
    rate_loop_params: RateLoopParams = field(default_factory=RateLoopParams)
    geometric_gains: GeometricGains | None = None  # None: seed 003 §V defaults with rotor_compensation
    allocator_epsilon: float = 0.95
    allocator_hysteresis_s: float = 0.75
    allocator_power_constraint: bool = True   # eq. 78
    plant_overrides: dict = field(default_factory=dict)
    # {node: {flat ROS parameter name: value}} from params files and -p (omni sim --params/-p),
    # mapped onto the fields above by omni_harness.node_params; they win over the fields.
    node_parameters: dict = field(default_factory=dict)
    faults: tuple = ()                    # RotorFault records or their spec strings (omni_model.faults)
    fault_detection: str = "off"          # off, esc (ESC telemetry and residual), residual (residual only)
    fault_attitude: str = "margin"        # FAULT_ATTITUDE (omni_model.fault_attitude)
    profile_overrides: dict = field(default_factory=dict)   # SimProfile fields (noise, latency) replaced
    vehicle_overrides: dict = field(default_factory=dict)   # {"rotor.f_max_N": 6.0}: the vehicle, both sides
    truth: VehicleTruth = field(default_factory=VehicleTruth)


@dataclass
class OffboardCommand:
    """What the offboard side sends: cmd/thrust, cmd/angular_velocity (and the geometric setpoint)."""

    time_s: float                      # when it was computed
    thrust_body_N: np.ndarray
    omega_cmd_rad_s: np.ndarray
    attitude_setpoint: AttitudeSetpoint | None = None


class OffboardController:
    """The 50 Hz offboard step: state estimate -> reference -> thrust and angular velocity commands.

    ``observer``: a LuenbergerObserver (omni_mocap_bridge.observer) or None for perfect state.
    With an observer the controllers act on the state predicted ``latency_s`` ahead, and the
    reference is taken at that same time (the time the command takes effect on board).
    """

    def __init__(self, vehicle: Vehicle, law: str = "cascaded", position_gains: PositionGains | None = None,
                 attitude_gains: AttitudeGains | None = None, geometric_gains: GeometricGains | None = None,
                 observer=None, command_delay_s: float = 0.0) -> None:
        if law not in LAWS:
            raise ValueError(f"unknown law {law!r}; valid: {', '.join(LAWS)}")
        self.law = law
        self.vehicle = vehicle
        self.observer = observer
        self.command_delay_s = float(command_delay_s)
        mass, g = vehicle.body.mass_kg, vehicle.body.gravity_m_s2
        if law == "cascaded":
            self.position = PositionController(position_gains, mass, g)
        else:
            self.position = GeometricPositionController(geometric_gains, mass, g)
        self.attitude = AttitudeController(attitude_gains)
        self._last_t: float | None = None

    def saturation_feedback(self, saturated: bool) -> None:
        self.position.saturation_feedback(saturated)
        self.attitude.saturation_feedback(saturated)

    def on_pose(self, capture_time_s: float, position_m: np.ndarray, quaternion: np.ndarray) -> None:
        if self.observer is not None:
            self.observer.update_pose(capture_time_s, position_m, quaternion)

    def on_poses(self, rows: np.ndarray) -> None:
        """:meth:`on_pose` for each row (t, p, q) of a (k, 8) array, in order (one call if the observer batches)."""
        if self.observer is None or not len(rows):
            return
        batch = getattr(self.observer, "update_poses", None)
        if batch is not None:
            batch(rows)
            return
        for row in rows:
            self.observer.update_pose(float(row[0]), row[1:4], row[4:8])

    def estimate(self, t: float, true_state: RigidBodyState | None = None) -> tuple[RigidBodyState, float]:
        """(state the controllers act on, the time it is for)."""
        if self.observer is None:
            if true_state is None:
                raise ValueError("OffboardController without an observer needs the true state")
            return true_state, t + self.command_delay_s
        return self.observer.predict(t), t + self.command_delay_s

    def tick(self, t: float, trajectory: Trajectory, true_state: RigidBodyState | None = None,
             dt: float | None = None) -> OffboardCommand | None:
        """The commands computed at ``t``; None while the observer has no pose yet."""
        if self.observer is not None and not self.observer.initialized:
            return None
        if dt is None:
            dt = 0.02 if self._last_t is None else max(1e-6, t - self._last_t)
        self._last_t = t
        state, t_for = self.estimate(t, true_state)
        ref = trajectory.sample(min(t_for, trajectory.duration_s))
        thrust = self.position.update(state, ref, dt)
        setpoint = None
        if self.law == "cascaded":
            omega = self.attitude.update(state.quaternion, ref, dt)
        else:
            omega = np.asarray(ref.angular_velocity_rad_s, dtype=float).copy()
            setpoint = AttitudeSetpoint(t_for, ref.quaternion, ref.angular_velocity_rad_s,
                                        ref.angular_acceleration_rad_s2, state.quaternion.copy())
        if self.observer is not None:
            self.observer.record_command(t, thrust, omega)  # sent now, acts at t_for
        return OffboardCommand(t, thrust, omega, setpoint)


@dataclass
class SimResult:
    metrics: dict
    record: dict[str, np.ndarray]
    config: SimConfig
    warnings: list[str]


class Divergence(Exception):
    def __init__(self, time_s: float, reason: str) -> None:
        super().__init__(f"diverged at t = {time_s:.3f} s: {reason}")
        self.time_s = time_s
        self.reason = reason


def resolve(config: SimConfig) -> tuple[Trajectory, str, SimProfile, Vehicle]:
    trajectory = make_scenario(config.scenario, seed=config.seed, **config.trajectory_options)
    law = config.law or trajectory.default_law
    if law not in LAWS:
        raise ValueError(f"unknown law {law!r}; valid: {', '.join(LAWS)}")
    profile_name = config.profile or trajectory.default_profile
    if profile_name not in PROFILES:
        raise ValueError(f"unknown profile {profile_name!r}; valid: {', '.join(PROFILES)}")
    vehicle = load_vehicle(params_file(config.vehicle_file or trajectory.vehicle_file))
    profile = PROFILES[profile_name]
    if config.profile_overrides:
        profile = dataclasses.replace(profile, **config.profile_overrides)
    if config.vehicle_overrides:
        from omni_model.vehicle import SECTIONS, replace_section

        for key, value in config.vehicle_overrides.items():
            section, _, name = key.partition(".")
            if section not in SECTIONS or not name:
                raise ValueError(f"vehicle override {key!r}: expected SECTION.FIELD with SECTION one of "
                                 f"{', '.join(SECTIONS)}")
            vehicle = replace_section(vehicle, section, **{name: value})
    return trajectory, law, profile, vehicle


def geometric_gains_for(config: SimConfig) -> GeometricGains:
    """The run's seed 003 gains: the config's (with the vehicle file's defaults, see
    :func:`with_node_parameters`), else seed 003 §V."""
    gains = config.geometric_gains if config.geometric_gains is not None else GeometricGains()
    return dataclasses.replace(gains, rotor_compensation=bool(config.rotor_compensation))


def plant_params_for(profile: SimProfile, overrides: dict) -> PlantParams:
    base: dict[str, Any] = {"thrust_efficacy": profile.thrust_efficacy, "torque_efficacy": profile.torque_efficacy}
    base.update(overrides)
    return PlantParams(**base)


def with_node_parameters(config: SimConfig, trajectory: Trajectory) -> SimConfig:
    """``config`` with the vehicle file's node sections under it and ``config.node_parameters`` over
    it (omni_harness.node_params): the same params files fly the graph and this runner."""
    vehicle_path = params_file(config.vehicle_file or trajectory.vehicle_file)
    defaults = node_params.runner_values(node_params.vehicle_defaults(vehicle_path), False,
                                         f"vehicle file {vehicle_path}:")
    config = node_params.with_values(config, defaults, as_defaults=True)
    if config.node_parameters:
        given = node_params.runner_values(config.node_parameters, False, "node parameters:")
        config = node_params.with_values(config, given, as_defaults=False)
    return config


def _make_sensors(profile: SimProfile, rng: np.random.Generator, config: SimConfig):
    """Mocap sensor and gyro of omni_sim.sensors for the noisy profile."""
    from omni_sim import sensors

    rng = sensors.BufferedNormals(rng)  # the same noise, drawn in blocks (only the sensors use rng)
    mocap = sensors.MocapSensor(rate_hz=config.mocap_hz, position_noise_m=profile.mocap_position_noise_m,
                                attitude_noise_rad=profile.mocap_attitude_noise_rad,
                                delay_s=profile.mocap_delay_s, rng=rng)
    gyro = sensors.Gyro(rate_hz=config.rate_loop_hz, noise_rad_s=profile.gyro_noise_rad_s, rng=rng,
                        resolution_rad_s=profile.gyro_resolution_rad_s)
    return mocap, gyro


def _make_observer(profile: SimProfile, vehicle: Vehicle):
    from omni_mocap_bridge import observer as obs

    # The observer bridges the pose's own delay with its capture stamp; its horizon is the rest of
    # the latency, from sending a command to its effect on board.
    params = obs.ObserverParams(prediction_horizon_s=profile.latency_s - profile.mocap_delay_s)
    return obs.make_observer(params, vehicle.body.mass_kg, vehicle.body.gravity_m_s2)


def run(config: SimConfig) -> SimResult:
    """Fly ``config.scenario`` and return metrics and the recorded signals."""
    trajectory, law, profile, vehicle = resolve(config)
    config = with_node_parameters(config, trajectory)
    warnings: list[str] = []
    geometric_gains = geometric_gains_for(config)
    if law == "geometric":
        for problem in check_gain_conditions(geometric_gains, vehicle.body.mass_kg, vehicle.inertia):
            warnings.append(f"gain condition not met: {problem}")
    rng = np.random.default_rng(config.seed)

    base_hz = config.plant_rate_hz
    for name, hz in (("rate_loop_hz", config.rate_loop_hz), ("mocap_hz", config.mocap_hz),
                     ("offboard_hz", config.offboard_hz), ("record_hz", config.record_hz)):
        if hz <= 0 or base_hz % hz:
            raise ValueError(f"{name} = {hz} must divide plant_rate_hz = {base_hz}")
    base_dt = 1.0 / base_hz
    div_rate = base_hz // config.rate_loop_hz
    div_mocap = base_hz // config.mocap_hz
    div_off = base_hz // config.offboard_hz
    div_rec = base_hz // config.record_hz
    rate_dt = div_rate * base_dt

    faults = tuple(parse_fault(f) if isinstance(f, str) else f for f in config.faults)
    if config.fault_detection not in FAULT_DETECTION:
        raise ValueError(f"fault_detection = {config.fault_detection!r}; allowed: {', '.join(FAULT_DETECTION)}")
    if config.fault_attitude not in FAULT_ATTITUDE:
        raise ValueError(f"fault_attitude = {config.fault_attitude!r}; allowed: {', '.join(FAULT_ATTITUDE)}")
    fault_params = None
    if config.fault_detection != "off":
        fault_params = FaultDetectorParams(enabled=True, esc_detection=config.fault_detection == "esc")
    plant = Plant(config.truth.apply(vehicle), plant_params_for(profile, config.plant_overrides), faults)
    allocator = ControlAllocator(vehicle, config.allocator_epsilon, config.allocator_hysteresis_s,
                                 profile.thrust_efficacy, profile.torque_efficacy,
                                 power_constraint=config.allocator_power_constraint)
    onboard = OnboardRateLoop(vehicle, allocator, config.rate_gains, law, geometric_gains,
                              dataclasses.replace(config.rate_loop_params, rate_hz=float(config.rate_loop_hz)),
                              fault_params)
    if profile.perfect_state:
        mocap = gyro = observer = None
        command_delay = 0.0
    else:
        mocap, gyro = _make_sensors(profile, rng, config)
        observer = _make_observer(profile, vehicle)
        command_delay = profile.latency_s - profile.mocap_delay_s + config.truth.latency_error_s
        if command_delay < 0.0:
            raise ValueError(f"truth.latency_error_s = {config.truth.latency_error_s:g} s: the true latency "
                             f"must be at least the mocap delay, {profile.mocap_delay_s:g} s; allowed: >= "
                             f"{profile.mocap_delay_s - profile.latency_s:g} s")
    if profile.perfect_state and config.truth.latency_error_s:
        raise ValueError(f"truth.latency_error_s = {config.truth.latency_error_s:g} s: profile "
                         f"{profile.name} has no latency; allowed: 0")
    offboard = OffboardController(vehicle, law, config.position_gains, config.attitude_gains, geometric_gains,
                                  observer, command_delay)
    # The reference the offboard side flies: the trajectory's, its attitude turned once a rotor is reported
    # failed (omni_model.fault_attitude); the trajectory itself while none is.
    reference = trajectory
    if onboard.fault_detector is not None:
        reference = fault_reference(trajectory, vehicle, config.fault_attitude) or trajectory

    # Initial state: rotors at the allocation of the nominal wrench there (hover in place).
    state, f0, init = hover_start(vehicle, plant, allocator, onboard, trajectory.start_state(),
                                  trajectory.sample(0.0).acceleration_m_s2)
    onboard.set_command(0.0, f0, np.zeros(3))
    rotor_cmd = init.rotor_speed.copy()

    duration = float(config.duration_s if config.duration_s is not None else trajectory.duration_s)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration {duration} s: must be a finite number of seconds > 0")
    n_ticks = int(round(duration * base_hz))
    n_rate = n_ticks // div_rate + 1
    n_rec = n_ticks // div_rec + 1
    n = vehicle.rotor_count
    n_groups = len(init.bias)
    rate_cols = _segment.record_layout(n, n_groups)
    # The run keeps its records in memory (every rate tick, the metric samples): refuse a run whose
    # records would not fit before allocating them, naming the numbers.
    record_bytes = 8 * (n_rate * rate_cols["width"][0] + n_rec * 24)
    if record_bytes > MAX_RECORD_BYTES:
        longest_s = duration * MAX_RECORD_BYTES / record_bytes
        raise ValueError(f"duration {duration:g} s needs {record_bytes / 2**30:.1f} GiB of records; at most "
                         f"{MAX_RECORD_BYTES / 2**30:.0f} GiB, i.e. about {longest_s:.0f} s of flight")
    rec = {"t": np.zeros(n_rec), "p": np.zeros((n_rec, 3)), "q": np.zeros((n_rec, 4)), "p_ref": np.zeros((n_rec, 3)),
           "q_ref": np.zeros((n_rec, 4)), "omega": np.zeros((n_rec, 3)), "q_err": np.zeros((n_rec, 4))}
    i_rate = i_rec = 0
    pending: deque[tuple[float, OffboardCommand]] = deque()
    saturated_since_offboard = False
    diverged: Divergence | None = None
    # Ticks from each tick to the next event, periodic with the least common multiple of the periods.
    periods = (div_rate, div_mocap if mocap is not None else div_rate, div_off, div_rec)
    cycle = math.lcm(*periods)
    next_event = [_ticks_to_next_event(k, periods) for k in range(cycle)]
    # The onboard side between the ticks with Python-level work: compiled (omni_harness._segment) when it covers
    # this loop, else the Python loop below -- the same ticks, the same code for every tick the segment hands
    # back.  The segment also takes the mocap captures (the runner delivers them to the observer before its
    # offboard step, which is the only reader), so Python-level ticks are offboard and record ticks (and a
    # command reaching the vehicle); without it mocap ticks are too.
    normals = gyro.rng if gyro is not None else (mocap.rng if mocap is not None else None)
    segment = None
    # Faults and their detection run in the Python loop (the segment flies the nominal vehicle only).
    if not faults and onboard.fault_detector is None and _segment.OnboardSegment.usable(plant, onboard) \
            and (normals is None or isinstance(normals, BufferedNormals)) \
            and (mocap is None or (not mocap.dropouts and mocap.rng is normals)):
        segment = _segment.OnboardSegment(plant, onboard, gyro, normals, state, rotor_cmd, n_rate, div_rate,
                                          next_event, base_dt, n_ticks, mocap, div_mocap)
        state = segment.state       # views of the segment's buffer: current whenever Python looks
        rec_rate = segment.rec
        python_periods: tuple[int, ...] = (div_off, div_rec)
    else:
        rec_rate = np.zeros((n_rate, rate_cols["width"][0]))
        python_periods = tuple(sorted({div_off, div_rec} | ({div_mocap} if mocap is not None else set())))
    python_cycle = math.lcm(*python_periods)
    next_python = [min(p - k % p for p in python_periods) for k in range(python_cycle)]
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    tick = 0
    rate_done = False  # the rate tick at `tick` was flown by the Python path (the segment handed it back)
    try:
        while tick <= n_ticks:
            t = tick * base_dt
            if not rate_done:
                # -- sensors and offboard (the order within a tick: measure, then act) --
                if mocap is not None and segment is not None:
                    # Captures every 5 ms (between Python-level ticks the segment takes them); each is
                    # delivered mocap_delay_s later, at the first mocap tick from then, as the sensor does --
                    # to the observer in one batch before the offboard step, its only reader.
                    if tick % div_mocap == 0 and segment.captures_at_events:
                        segment.capture(t)
                    if tick % div_off == 0:
                        offboard.on_poses(segment.deliver_rows((tick - tick % div_mocap) * base_dt))
                elif tick % div_mocap == 0 and mocap is not None:
                    # Captures every 5 ms; the sensor releases each one mocap_delay_s later.
                    for s in mocap.poll(t, state.position_m, state.quaternion):
                        offboard.on_pose(s.capture_time_s, s.position_m, s.quaternion)
                if tick % div_off == 0:
                    if segment is not None:
                        saturated_since_offboard |= segment.take_saturated()
                    offboard.saturation_feedback(saturated_since_offboard)
                    saturated_since_offboard = False
                    truth = None if not profile.perfect_state else (state if segment is None else state.copy())
                    if reference is not trajectory and onboard.status.fault_rotor and reference.engaged is None:
                        reference.engage(t, onboard.status.fault_rotor)   # rate_loop/status names the rotor
                    cmd = offboard.tick(t, reference, truth, div_off * base_dt)
                    if cmd is not None:
                        pending.append((t + command_delay, cmd))
                if tick % div_rec == 0:
                    ref = reference.sample(min(t, trajectory.duration_s))
                    _check(state, ref, t, config)
                    rec["t"][i_rec] = t
                    rec["p"][i_rec] = state.position_m
                    rec["q"][i_rec] = state.quaternion
                    rec["p_ref"][i_rec] = ref.position_m
                    rec["q_ref"][i_rec] = ref.quaternion
                    rec["omega"][i_rec] = state.angular_velocity_rad_s
                    i_rec += 1
                if tick % div_rate == 0:
                    while pending and pending[0][0] <= t + 1e-9:
                        _, cmd = pending.popleft()
                        onboard.set_command(t, cmd.thrust_body_N, cmd.omega_cmd_rad_s)
                        if cmd.attitude_setpoint is not None:
                            onboard.set_attitude_setpoint(cmd.attitude_setpoint)
                        if segment is not None:
                            segment.load_command()
            end = tick + next_python[tick % python_cycle]
            if pending:
                end = _pending_tick(tick, end, pending[0][0], div_rate, base_dt)
            if segment is not None:
                # -- onboard 500 Hz and plant, compiled, up to the next Python-level tick --
                tick, status = segment.run(tick, end, rate_done)
                rate_done = False
                if status == _segment.BAIL:
                    # A tick the compiled tick does not cover: OnboardRateLoop.step flies it.
                    t = tick * base_dt
                    segment.store()
                    attitude = state.quaternion.copy() if profile.perfect_state else None
                    result = onboard.step(t, segment.gyro_reading(), state.rotor_speed_rad_s.copy(), rate_dt,
                                          attitude)
                    segment.cmd[:] = result.rotor_speed
                    saturated_since_offboard |= bool(result.saturated)
                    i_rate = segment.next_row()
                    _segment.write_record_row(rec_rate, rate_cols, i_rate, t, result, onboard.last_wrench_cmd,
                                              state.rotor_speed_rad_s)
                    segment.load()
                    rate_done = True
                elif status == _segment.PLANT_BAD:
                    plant.step(segment.final_state(t), segment.cmd, base_dt)   # raises the plant's error
                    raise RuntimeError("the compiled plant refused a command the plant accepts")
                elif status == _segment.DONE:
                    break
                continue
            # -- onboard 500 Hz and plant, Python, up to the next Python-level tick --
            while True:
                if tick % div_rate == 0 and not rate_done:
                    t = tick * base_dt
                    omega_meas = (state.angular_velocity_rad_s if gyro is None
                                  else gyro.measure(state.angular_velocity_rad_s))
                    attitude = state.quaternion if profile.perfect_state else None
                    result = onboard.step(t, omega_meas, state.rotor_speed_rad_s, rate_dt, attitude)
                    rotor_cmd = result.rotor_speed
                    saturated_since_offboard |= bool(result.saturated)
                    _segment.write_record_row(rec_rate, rate_cols, i_rate, t, result, onboard.last_wrench_cmd,
                                              state.rotor_speed_rad_s)
                    i_rate += 1
                rate_done = False
                if tick == n_ticks:
                    break
                step_ticks = next_event[tick % cycle]
                state = plant.step(state, rotor_cmd, step_ticks * base_dt)
                tick += step_ticks
                if tick >= end or tick > n_ticks:
                    break   # the next Python-level tick, or past the run's last tick (no rate tick there)
            if tick == n_ticks and not tick >= end:
                break   # the last tick flown
    except Divergence as error:
        diverged = error
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    if segment is not None:
        segment.store()
        i_rate = segment.rows()
        state = segment.final_state(tick * base_dt)

    record = {k: v[:i_rec] for k, v in rec.items()}
    for name, (a, b) in rate_cols.items():
        if name == "width":
            continue
        column = rec_rate[:i_rate, a] if b == a + 1 and name in ("t", "saturated", "hysteresis_s") \
            else rec_rate[:i_rate, a:b]
        if name in ("saturated", "reversal_locked"):
            column = column != 0.0
        record["rate_" + name] = np.ascontiguousarray(column)
    sim_s = record["t"][-1] if i_rec else 0.0
    m = metrics_mod.summarize(record["t"], record["p_ref"], record["p"], record["q_ref"], record["q"],
                              record["rate_rotor_speed_cmd"], state.energy_J, wall, sim_s)
    # Time the allocator could not deliver the command (§V-G saturation), summed over rate ticks.
    m["saturated_s"] = float(np.count_nonzero(record["rate_saturated"]) * rate_dt)
    # CPU time too: on a shared machine the wall-clock factor measures the neighbours' load as well.
    m["cpu_s"] = cpu
    m["realtime_factor_cpu"] = sim_s / cpu if cpu > 0 else float("inf")
    m.update({"scenario": config.scenario, "law": law, "profile": profile.name, "vehicle": vehicle.name,
              "rotor_compensation": bool(config.rotor_compensation) if law == "geometric" else None,
              "seed": config.seed, "diverged": diverged is not None,
              "rate_loop_rejected_inputs": onboard.status.rejected_inputs})
    if faults or onboard.fault_detector is not None:
        m.update(_fault_metrics(faults, onboard, record))
        engaged = getattr(reference, "engaged", None)
        m["fault_attitude"] = None if engaged is None else {
            "time_s": engaged["time_s"], "slew_rad": engaged["angle_rad"], "slew_s": engaged["slew_s"],
            "torque_margin_N_m": engaged["margin_N_m"], "torque_margin_before_N_m": engaged["margin_at_start_N_m"]}
        verdicts = getattr(reference, "verdicts", None)
        if engaged is not None and verdicts is not None:
            passed = [v for v in verdicts if v.due_s <= sim_s]
            m["fault_attitudes_flown"] = sum(v.accepted for v in passed)
            m["fault_attitudes_declined"] = [{"attitude": v.index, "reason": v.reason} for v in passed
                                             if not v.accepted]
    if diverged is not None:
        m["diverged_at_s"] = diverged.time_s
        m["divergence_reason"] = diverged.reason
    if hasattr(trajectory, "attitudes"):
        m["attitudes"] = int(sum(1 for s in trajectory.segments if s.start_s <= sim_s))
    if warnings:
        m["warnings"] = warnings
    return SimResult(m, record, config, warnings)


# ---------------------------------------------------------------------------------------------
# helpers


def _fault_metrics(faults, onboard: OnboardRateLoop, record: dict) -> dict:
    """The faults flown, what the rate loop detected and when, and the position RMSE before and after."""
    status = onboard.status
    out: dict[str, Any] = {"faults": [f.spec_text() for f in faults],
                           "fault_detected_rotor": status.fault_rotor or None,
                           "fault_detected_kind": status.fault_kind or None,
                           "fault_detected_source": status.fault_source or None}
    detector = onboard.fault_detector
    if detector is not None:
        # Before any detection: how close the healthy flight came to each threshold.
        out["fault_max_speed_error_rad_s"] = detector.max_speed_error_rad_s
        out["fault_max_speed_deficit_rad"] = detector.max_speed_deficit_rad
        out["fault_max_residual_N_m"] = detector.max_residual_N_m
        out["fault_max_loss_evidence_N_s"] = detector.max_loss_evidence_N_s
    start = min((f.start_s for f in faults), default=None)
    detected = status.fault_detected_s
    out["fault_detected_s"] = (detected - start) if start is not None and math.isfinite(detected) else None
    if start is not None:
        t = record["t"]
        err = np.linalg.norm(record["p"] - record["p_ref"], axis=1)
        before, after = err[t < start], err[t >= start]
        out["rmse_position_before_fault_m"] = float(np.sqrt(np.mean(before ** 2))) if before.size else None
        out["rmse_position_after_fault_m"] = float(np.sqrt(np.mean(after ** 2))) if after.size else None
        out["max_position_error_after_fault_m"] = float(after.max()) if after.size else None
    return out


def _ticks_to_next_event(tick: int, periods: tuple[int, ...]) -> int:
    return min(p - tick % p for p in periods)


def _pending_tick(tick: int, end: int, arrival: float, div_rate: int, base_dt: float) -> int:
    """``end``, or the first rate tick after ``tick`` before it at which a command sent to arrive at ``arrival``
    reaches the vehicle (the loop's test, ``arrival <= t + 1e-9``)."""
    k = (tick // div_rate + 1) * div_rate
    while k < end and not arrival <= k * base_dt + 1e-9:
        k += div_rate
    return min(end, k)


def _check(state, ref: Reference, t: float, config: SimConfig) -> None:
    # float arithmetic on the 3-vectors: this runs at record_hz and numpy's call overhead dominated it
    p = state.position_m.tolist()
    w = state.angular_velocity_rad_s.tolist()
    values = p + w + state.velocity_m_s.tolist() + state.quaternion.tolist()
    speeds = getattr(state, "rotor_speed_rad_s", None)
    if speeds is not None:
        values += speeds.tolist()
    if not (all(map(math.isfinite, values)) and math.isfinite(getattr(state, "time_s", 0.0))):
        raise Divergence(t, "state not finite")
    r = ref.position_m
    r = r.tolist() if isinstance(r, np.ndarray) else [float(x) for x in r]
    err = math.sqrt((p[0] - r[0]) ** 2 + (p[1] - r[1]) ** 2 + (p[2] - r[2]) ** 2)
    if err > config.max_position_error_m:
        raise Divergence(t, f"position error {err:.2f} m exceeds {config.max_position_error_m} m")
    rate = max(abs(w[0]), abs(w[1]), abs(w[2]))
    if rate > config.max_attitude_rate_rad_s:
        raise Divergence(t, f"angular velocity {rate:.1f} rad/s exceeds {config.max_attitude_rate_rad_s} rad/s")


def run_scenario(scenario: str, **kwargs) -> SimResult:
    """Convenience: ``run(SimConfig(scenario=..., **kwargs))``."""
    return run(SimConfig(scenario=scenario, **kwargs))
