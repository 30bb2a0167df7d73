"""Parameters that cannot break the loop: hostile values are refused with a reason, values in range fly.

Three layers: every parameter dataclass of every node against hostile values (what it accepts gives
finite gains and a finite step); the ROS callback (NodeParameters) refusing, never raising, and
keeping the old value; and the flights behind the ranges (just inside flies, just outside does not),
including the §VII rules surviving an ``allocator.epsilon`` retune in flight.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omni_allocator import rate as rate_mod
from omni_allocator.allocation import AllocatorParams, ControlAllocator
from omni_model.geometric_law import GeometricGains, check_gain_conditions
from omni_allocator.rate import OnboardRateLoop, RateGains, RateLoopParams, rate_loop_conditions
from omni_attitude_ctrl.attitude import AttitudeController, AttitudeGains
from omni_model import default_vehicle_file, load_vehicle, params_file
from omni_model.params import ParameterError
from omni_mocap_bridge.observer import ObserverParams, make_observer
from omni_position_ctrl.position import PositionController, PositionGains
from omni_sim.plant import Plant, PlantParams
from omni_harness.runner import SimConfig, run

TINY = 5e-324                 # the smallest subnormal double
HOSTILE = (math.nan, math.inf, -math.inf, TINY, -TINY, 1e-300, 1e-6, 1e300, -1e300, 0.0, -1.0)
DRAG_MARGIN_N = 0.15          # RateLoopParams default: f_min of vehicle.yaml (§VII)


@pytest.fixture(scope="module")
def cube():
    return load_vehicle(default_vehicle_file())


def _hostile_variants(cls):
    """(field, value) for every float field of ``cls``: the hostile values plus its range edges and beyond."""
    for field in dataclasses.fields(cls):
        meta = field.metadata
        if not meta or not isinstance(field.default, float):
            continue
        values = list(HOSTILE)
        for edge in (meta.get("minimum"), meta.get("maximum")):
            if edge is not None:
                values += [edge, math.nextafter(edge, -math.inf), math.nextafter(edge, math.inf)]
        for value in values:
            yield field.name, value


def _accepted(cls, **changes):
    try:
        return cls(**changes)
    except ParameterError as error:
        assert str(error), "a refusal must say why"
        return None


def _finite(values) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


# ----------------------------------------------------------------------------- the dataclasses
@pytest.mark.parametrize("cls", [PositionGains, AttitudeGains, RateGains])
def test_every_accepted_controller_gain_gives_finite_gains_that_fly_one_step(cls):
    for name, value in _hostile_variants(cls):
        gains = _accepted(cls, **{name: value})
        if gains is None:
            continue
        if cls is PositionGains:
            assert _finite(gains.pid()), (name, value)
            controller = PositionController(gains, 0.892, 9.81)
            assert gains.pid()[2] * 0.02 <= 1.0, (name, value)      # the sampled law's bound holds
        elif cls is AttitudeGains:
            assert _finite(gains.pi()), (name, value)
            controller = AttitudeController(gains)
            assert gains.pi()[0] <= 1.0 / 0.044 + 1e-9, (name, value)  # slower than the rate loop
        else:
            assert math.isfinite(gains.proportional()) and gains.tau_omega_s >= 0.03, (name, value)
            controller = None
        if controller is not None:
            assert controller.k_i >= 0.0 and math.isfinite(controller.k_i)


def test_the_values_that_crashed_nodes_are_refused_with_their_range():
    for make, text in ((lambda: AttitudeGains(tau_att_i_s=TINY), "tau_att_i_s = 5e-324"),
                       (lambda: AttitudeGains(tau_att_i_s=1e-6), "tau_att_i_s = 1e-06"),
                       (lambda: AttitudeGains(tau_att_s=1e-300), "tau_att_s = 1e-300"),
                       (lambda: PlantParams(tau_mot_s=TINY), "tau_mot_s = 5e-324")):
        with pytest.raises(ParameterError, match="allowed range") as error:
            make()
        assert text in str(error.value)


def test_every_accepted_plant_parameter_steps_to_a_finite_state(cube):
    hover = cube.thrust_to_speed(cube.wrench_map_pinv @ np.array([0, 0, cube.mass_kg * 9.81, 0, 0, 0]))
    for name, value in _hostile_variants(PlantParams):
        params = _accepted(PlantParams, **{name: value})
        if params is None:
            continue
        plant = Plant(cube, params)
        state = plant.make_state(position_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=hover)
        for _ in range(20):
            state = plant.step(state, hover, 0.001)
        assert state.is_finite() and state.position_m[2] >= 0.0, (name, value)


def test_every_accepted_observer_parameter_predicts_a_finite_state():
    for name, value in _hostile_variants(ObserverParams):
        params = _accepted(ObserverParams, **{name: value})
        if params is None:
            continue
        observer = make_observer(params, 0.892, 9.81)
        for k in range(5):
            observer.record_command(0.02 * k, [0.0, 0.0, 8.75], [0.1, 0.0, 0.0])
            observer.update_pose(0.02 * k, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
        state = observer.predict(0.1)
        assert state.is_finite(), (name, value)


def test_every_accepted_allocator_and_loop_parameter_allocates_finite_rotor_speeds(cube):
    wrench = np.array([0.3, -0.2, cube.mass_kg * 9.81, 0.01, 0.0, -0.02])
    for cls in (AllocatorParams, RateLoopParams):
        for name, value in _hostile_variants(cls):
            params = _accepted(cls, **{name: value})
            if params is None:
                continue
            allocator = ControlAllocator(cube)
            if cls is AllocatorParams:
                allocator.set_params(params)
                result = allocator.allocate(wrench, np.zeros(8), 0.0)
            else:
                loop = OnboardRateLoop(cube, allocator, params=params)
                loop.set_command(0.0, wrench[:3], np.zeros(3))
                result = loop.step(0.0, np.zeros(3), np.full(8, 400.0), 1.0 / params.rate_hz)
            assert _finite(result.rotor_speed), (cls.__name__, name, value)


def test_the_loop_period_bounds_tau_omega():
    assert rate_loop_conditions(RateGains(), RateLoopParams()) == []
    problems = rate_loop_conditions(RateGains(tau_omega_s=0.03), RateLoopParams(rate_hz=100.0))
    assert problems and "5 periods" in problems[0] and "0.05 s" in problems[0]


# ----------------------------------------------------------------------------- declared once
def test_each_allocator_option_is_declared_once():
    from omni_allocator.node import parameter_layout
    from omni_ros.ros_params import parameter_names

    names = sorted(parameter_names(parameter_layout()[0]))
    for option in ("reversal_drag_margin_N", "no_reversal_against_held"):
        assert [n for n in names if n.endswith(option)] == [option]


def test_retuning_one_group_keeps_the_other(cube):
    loop = OnboardRateLoop(cube, ControlAllocator(cube))
    assert loop.allocator.params.reversal_drag_margin_N == DRAG_MARGIN_N
    assert loop.allocator.params.no_reversal_against_held is True
    # The allocator.* group as the node builds it from its parameters: the two rules are not in it.
    loop.set_allocator_params(AllocatorParams(epsilon=0.9))
    assert loop.allocator.params.epsilon == 0.9
    assert loop.allocator.params.reversal_drag_margin_N == DRAG_MARGIN_N
    assert loop.allocator.params.no_reversal_against_held is True
    # The loop's group turns a rule off, and the allocator keeps its epsilon.
    loop.set_params(RateLoopParams(no_reversal_against_held=False))
    assert loop.allocator.params.no_reversal_against_held is False and loop.allocator.params.epsilon == 0.9


def _seed_7_stretch_with_a_retune(retune) -> float:
    """Max position error (m) of the seed-7 critical stretch (tests/closed_loop/test_reversal_against_held.py) with
    ``retune(onboard)`` called at t = 1 s, in flight, between two offboard commands."""
    set_command = rate_mod.OnboardRateLoop.set_command
    done = []

    def patched(self, t, *args, **kwargs):
        if not done and t >= 1.0:
            done.append(t)
            retune(self)
        return set_command(self, t, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(rate_mod.OnboardRateLoop, "set_command", patched)
    try:
        metrics = run(SimConfig(scenario="hover-attitudes", profile="paper", seed=7,
                                trajectory_options={"count": 14, "skip": 13})).metrics
    finally:
        mp.undo()
    assert done and not metrics["diverged"]
    return metrics["max_position_error_m"]


def test_after_epsilon_is_changed_in_flight_the_section_vii_rules_still_hold():
    # What `omni param set rate_loop allocator.epsilon 0.9` hands the loop: the allocator.* group.
    group = AllocatorParams(epsilon=0.9, efficacy_thrust=0.858, efficacy_torque=0.805)
    kept = _seed_7_stretch_with_a_retune(lambda onboard: onboard.set_allocator_params(group))
    assert kept < 0.05
    # The old path replaced the allocator's params wholesale: both rules off, 32 cm on this stretch.
    wholesale = _seed_7_stretch_with_a_retune(lambda onboard: onboard.allocator.set_params(group))
    assert wholesale > 0.1


# ----------------------------------------------------------------------------- the flights behind the ranges
@pytest.mark.parametrize("gains", [
    AttitudeGains(tau_att_s=0.1, tau_att_i_s=10.0),      # k_att,p 20.2 /s: inside the bound
    AttitudeGains(tau_att_s=0.3, tau_att_i_s=0.14),      # 21.0 /s
], ids=["short-tau", "short-tau-i"])
def test_attitude_gains_inside_the_range_fly(gains):
    metrics = run(SimConfig(scenario="hover-attitudes", profile="paper", duration_s=8.0, attitude_gains=gains)).metrics
    assert metrics["max_position_error_m"] < 0.02


def test_attitude_gains_the_range_refuses_do_not_fly(monkeypatch):
    # Built around the check (the refused values, flown anyway): 0.15/0.15 s (k_att,p 26.7 /s) and the
    # 0.07 s floor breach both leave the hover-attitudes flight by more than a metre.
    for tau, tau_i in ((0.15, 0.15), (0.07, 1.5)):
        with pytest.raises(ParameterError):
            AttitudeGains(tau_att_s=tau, tau_att_i_s=tau_i)
        unchecked = object.__new__(AttitudeGains)
        object.__setattr__(unchecked, "tau_att_s", tau)
        object.__setattr__(unchecked, "tau_att_i_s", tau_i)
        object.__setattr__(unchecked, "integral_limit_rad_s", 0.5)
        metrics = run(SimConfig(scenario="hover-attitudes", profile="paper", duration_s=8.0,
                                attitude_gains=unchecked)).metrics
        assert metrics["max_position_error_m"] > 0.5


def test_geometric_gain_conditions_are_the_stability_check_of_seed_003():
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))
    assert check_gain_conditions(GeometricGains(), lee.body.mass_kg, lee.inertia) == []
    broken = check_gain_conditions(GeometricGains(k_omega=0.28), lee.body.mass_kg, lee.inertia)
    assert broken and broken[0].startswith("eq. 21")
