"""Rotor faults: the spec, the plant's faults, the allocation of the remaining rotors, the reduced attainable sets.

ROS-free (tier a); the closed-loop flights with a fault are in tests/closed_loop/test_fault_flights.py.
"""

from __future__ import annotations

import argparse
import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from omni_allocator.allocation import ControlAllocator
from omni_model import design, load_vehicle, params_file
from omni_model.faults import RotorFault, parse_fault
from omni_sim.plant import Plant
from oracles.allocator_reference import ReferenceAllocator
from oracles.plant_reference import reference_step

VEHICLE = load_vehicle(params_file("vehicle.yaml"))
CF = VEHICLE.rotor.thrust_coefficient
W_LIM = VEHICLE.motor.min_closed_loop_speed_rad_s
HOVER_SPEED = math.sqrt(VEHICLE.hover_thrust_N / 8 / CF)   # rad/s, each rotor at an eighth of mg
FAULT_START_S = 0.05
DT = 0.001


# -- the spec ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, expected", [
    ("rotor:3:stop@5", RotorFault(3, "stop", 0.0, 5.0)),
    ("rotor:2:stuck=1.5@4", RotorFault(2, "stuck", 1.5, 4.0)),
    ("rotor:1:efficiency=0.6@3", RotorFault(1, "efficiency", 0.6, 3.0)),
    ("rotor:4:no-reverse@2", RotorFault(4, "no-reverse", 0.0, 2.0)),
])
def test_fault_spec_parses_each_kind_and_prints_back(text, expected):
    fault = parse_fault(text)
    assert fault == expected
    assert parse_fault(fault.spec_text()) == fault


@pytest.mark.parametrize("text, named", [
    ("rotor:3:stop", "@T"),
    ("rotor:3:stop@soon", "'soon'"),
    ("motor:3:stop@5", "rotor:N"),
    ("rotor:x:stop@5", "'x'"),
    ("rotor:0:stop@5", ">= 1"),
    ("rotor:3:explode@5", "'explode'"),
    ("rotor:2:stuck@4", "needs"),
    ("rotor:3:stop=1@5", "takes no value"),
    ("rotor:1:efficiency=1.2@3", "(0, 1)"),
    ("rotor:1:efficiency=0@3", "(0, 1)"),
    ("rotor:3:stop@-1", "[0, inf)"),
])
def test_fault_spec_refuses_bad_text_naming_the_part(text, named):
    with pytest.raises(ValueError, match=None) as error:
        parse_fault(text)
    assert named in str(error.value)


def test_plant_refuses_a_rotor_it_does_not_have():
    with pytest.raises(ValueError, match=r"\[1, 8\]"):
        Plant(VEHICLE, faults=[parse_fault("rotor:9:stop@1")])


# -- the plant --------------------------------------------------------------------------------------
def _fly(plant: Plant, steps: int, command: np.ndarray, reference: bool = False):
    state = plant.make_state(position_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=np.full(8, HOVER_SPEED))
    states = []
    step = (lambda *args: reference_step(plant, *args)) if reference else plant.step
    for _ in range(steps):
        state = step(state, command, DT)
        states.append(state)
    return states


HOVER_CMD = np.full(8, HOVER_SPEED)


@pytest.mark.parametrize("spec", ["rotor:3:stop@0.05", "rotor:2:stuck=1.5@0.05", "rotor:1:efficiency=0.6@0.05",
                                  "rotor:4:no-reverse@0.05"])
def test_plant_before_the_fault_is_bit_identical_to_a_healthy_plant(spec):
    healthy = _fly(Plant(VEHICLE), 49, HOVER_CMD)
    faulted = _fly(Plant(VEHICLE, faults=[parse_fault(spec)]), 49, HOVER_CMD)
    for a, b in zip(healthy, faulted):
        assert np.array_equal(a.rotor_speed_rad_s, b.rotor_speed_rad_s)
        assert np.array_equal(a.angular_velocity_rad_s, b.angular_velocity_rad_s)


def test_stopped_rotor_spins_down_against_its_command_and_the_others_are_untouched():
    healthy = _fly(Plant(VEHICLE), 400, HOVER_CMD)
    stopped = _fly(Plant(VEHICLE, faults=[parse_fault("rotor:3:stop@0.05")]), 400, HOVER_CMD)
    # ESC telemetry: below the back-EMF limit (eq. 47 at 0 V) while still commanded to hover speed.
    assert abs(stopped[-1].rotor_speed_rad_s[2]) < W_LIM
    # The motors are independent: every other rotor's speed is that of the healthy plant.
    others = [i for i in range(8) if i != 2]
    assert np.allclose(stopped[-1].rotor_speed_rad_s[others], healthy[-1].rotor_speed_rad_s[others], rtol=0, atol=1e-9)


def test_stuck_rotor_holds_the_speed_of_its_thrust_whatever_it_is_commanded():
    thrust_N = 1.5
    states = _fly(Plant(VEHICLE, faults=[parse_fault(f"rotor:2:stuck={thrust_N}@0.05")]), 600, HOVER_CMD)
    assert CF * states[-1].rotor_speed_rad_s[1] ** 2 == pytest.approx(thrust_N, rel=0.01)


def test_efficiency_fault_scales_its_rotors_thrust_and_drag_and_esc_sees_nothing():
    efficiency = 0.6
    plant = Plant(VEHICLE, faults=[parse_fault(f"rotor:1:efficiency={efficiency}@0.05")])
    state = _fly(plant, 100, HOVER_CMD)[-1]
    healthy_plant = Plant(VEHICLE)
    healthy = _fly(healthy_plant, 100, HOVER_CMD)[-1]
    assert np.array_equal(state.rotor_speed_rad_s, healthy.rotor_speed_rad_s)   # the speed follows
    thrust = plant.rotor_thrust(state)
    column = np.array(VEHICLE.wrench_map)[:, 0]
    lost = (1.0 - efficiency) * column * thrust[0]
    assert np.allclose(plant.wrench(state), healthy_plant.wrench(state) - lost, atol=1e-12)


def test_no_reverse_rotor_keeps_its_direction_when_commanded_the_other_way():
    command = HOVER_CMD.copy()
    command[3] = -HOVER_SPEED
    healthy = _fly(Plant(VEHICLE), 1000, command)
    stuck = _fly(Plant(VEHICLE, faults=[parse_fault("rotor:4:no-reverse@0.0")]), 1000, command)
    assert healthy[-1].rotor_speed_rad_s[3] < -W_LIM        # a healthy rotor reverses within 1 s
    assert stuck[-1].rotor_speed_rad_s[3] > 0.0              # this one keeps turning the old way
    assert stuck[-1].rotor_speed_rad_s[3] == pytest.approx(W_LIM, rel=0.05)


@pytest.mark.parametrize("spec", ["rotor:3:stop@0.05", "rotor:2:stuck=-1.5@0.05", "rotor:1:efficiency=0.6@0.05",
                                  "rotor:4:no-reverse@0.05"])
def test_compiled_plant_and_reference_fly_a_fault_alike(spec):
    plant = Plant(VEHICLE, faults=[parse_fault(spec)])
    if plant._kernel is None:
        pytest.skip("numba kernel not available")
    command = HOVER_CMD * np.array([1, 1, 1, -1, 1, 1, 1, 1])
    compiled = _fly(plant, 300, command)
    reference = _fly(plant, 300, command, reference=True)
    for a, b in zip(compiled, reference):
        assert np.allclose(a.rotor_speed_rad_s, b.rotor_speed_rad_s, rtol=1e-12, atol=1e-9)
        assert np.allclose(a.position_m, b.position_m, rtol=0, atol=1e-12)


# -- the allocation of the remaining rotors ---------------------------------------------------------
def _wrenches(count: int, seed: int = 1) -> list[np.ndarray]:
    """Hover plus moderate random forces and torques (mostly within the reduced attainable set)."""
    rng = np.random.default_rng(seed)
    hover = np.array([0.0, 0.0, VEHICLE.hover_thrust_N, 0.0, 0.0, 0.0])
    return [hover + np.concatenate((rng.normal(0.0, 1.5, 3), rng.normal(0.0, 0.05, 3))) for _ in range(count)]


@pytest.mark.parametrize("rotor", range(8))
def test_dropped_rotor_allocation_produces_the_command_with_the_rotors_left(rotor):
    allocator = ControlAllocator(VEHICLE)
    b = np.array(VEHICLE.wrench_map)
    delivered = 0
    thrust = np.zeros(8)
    for k, wrench in enumerate(_wrenches(60)):
        dropped = np.full(8, np.nan)
        dropped[rotor] = 0.3 * math.sin(k)   # a rotor still spinning down, counted at its measured thrust
        result = allocator.allocate(wrench, thrust, 0.002 * k, dropped_thrust=dropped)
        thrust = result.rotor_thrust
        assert result.rotor_speed[rotor] == 0.0                # switched off
        assert result.rotor_thrust[rotor] == dropped[rotor]    # counted at what it gives
        others = np.delete(np.arange(8), rotor)
        assert np.all(np.abs(result.rotor_thrust[others]) <= VEHICLE.rotor.f_max_N + 1e-12)
        if not result.saturated:
            delivered += 1
            assert np.allclose(b @ result.rotor_thrust, wrench, atol=1e-9)
            assert np.all(np.abs(result.rotor_thrust[others]) >= VEHICLE.rotor.f_min_N - 1e-12)
        else:
            assert np.allclose(result.wrench, b @ result.rotor_thrust, atol=1e-12)   # says what it gives
    assert delivered >= 30


def test_free_group_bias_is_the_power_optimal_feasible_one():
    eps = 0.95
    allocator = ControlAllocator(VEHICLE, epsilon=eps, hysteresis_s=0.0)
    groups = VEHICLE.null_space_groups
    f_min, f_max = VEHICLE.rotor.f_min_N, VEHICLE.rotor.f_max_N
    thrust = np.zeros(8)
    for k, wrench in enumerate(_wrenches(20, seed=3)):
        dropped = np.full(8, np.nan)
        dropped[2] = 0.0
        f_rot = thrust.copy()
        result = allocator.allocate(wrench, f_rot, 0.002 * k, dropped_thrust=dropped)
        thrust = result.rotor_thrust
        if result.saturated:
            continue
        free = list(groups[1])
        base = result.rotor_thrust[free] - result.bias[1]
        grid = np.linspace(-2 * f_max, 2 * f_max, 40001)
        y = base[None, :] + grid[:, None]
        feasible = np.all((np.abs(y) >= f_min) & (np.abs(y) <= f_max), axis=1)
        cost = np.sum((1 - eps) * np.abs(y) ** 1.5 + eps * (y - f_rot[free]) ** 2, axis=1)
        best = float(np.min(cost[feasible]))
        chosen = float(np.sum((1 - eps) * np.abs(result.rotor_thrust[free]) ** 1.5
                              + eps * (result.rotor_thrust[free] - f_rot[free]) ** 2))
        # eq. 78 may prefer a bias of less power over the cheapest one; it is never worse in power
        assert chosen <= best + 1e-6 or _power(result.rotor_thrust[free]) <= _power(y[feasible][np.argmin(cost[feasible])]) + 1e-9


def test_free_group_keeps_every_rotors_direction_when_a_bias_does_and_takes_the_cheapest_such_bias():
    # After a loss a reversal in the free group leaves two groups short of a controlled rotor; the allocator
    # takes the bias that keeps every direction whenever one is feasible (eq. 74-75, all signs locked).
    eps = 0.95
    allocator = ControlAllocator(VEHICLE, epsilon=eps)
    free = list(VEHICLE.null_space_groups[1])
    f_min, f_max = VEHICLE.rotor.f_min_N, VEHICLE.rotor.f_max_N
    thrust = allocator.allocate(_wrenches(1, seed=11)[0], np.zeros(8), 0.0).rotor_thrust
    kept = 0
    rng = np.random.default_rng(11)
    for k in range(1, 200):
        # a slowly turning hover force: the shares a_i of the free group drift through zero
        angle = 0.02 * k
        force = VEHICLE.hover_thrust_N * np.array([math.sin(angle), 0.3 * math.sin(0.7 * angle), math.cos(angle)])
        wrench = np.concatenate((force, rng.normal(0.0, 0.03, 3)))
        dropped = np.where(np.arange(8) == 2, 0.0, np.nan)
        result = allocator.allocate(wrench, thrust, 0.002 * k, dropped_thrust=dropped)
        before = np.sign(thrust[free])
        base = result.rotor_thrust[free] - result.bias[1]
        grid = np.linspace(-2 * f_max, 2 * f_max, 80001)
        y = base[None, :] + grid[:, None]
        keeps = np.all((before * y >= f_min - 1e-12) & (np.abs(y) <= f_max + 1e-12), axis=1)
        if keeps.any() and not result.saturated:
            kept += 1
            assert np.array_equal(np.sign(result.rotor_thrust[free]), before), k
            cost = np.sum((1 - eps) * np.abs(y) ** 1.5 + eps * (y - thrust[free]) ** 2, axis=1)
            chosen = float(np.sum((1 - eps) * np.abs(result.rotor_thrust[free]) ** 1.5
                                  + eps * (result.rotor_thrust[free] - thrust[free]) ** 2))
            assert chosen <= float(np.min(cost[keeps])) + 1e-6, k
        thrust = result.rotor_thrust
    assert kept >= 150


def test_a_force_the_pinned_rotors_cannot_hold_is_scaled_with_its_torque_not_stripped_of_it():
    # Rotor 4 out: rotor 1 is pinned at a_1 - a_4 (eq. 73); along this force it needs 1.3 f_max at zero torque,
    # so no torque scaling makes the command attainable.  The command is scaled along its direction (§V-G):
    # the torque that would turn the vehicle back to where the force fits is kept in proportion.
    pinv = np.array(VEHICLE.wrench_map_pinv)
    row = pinv[0, :3] - pinv[3, :3]
    force = 1.3 * VEHICLE.rotor.f_max_N * row / (row @ row)
    wrench = np.concatenate((force, [0.05, -0.03, 0.02]))
    allocator = ControlAllocator(VEHICLE)
    thrust = allocator.allocate(np.concatenate((0.5 * force, np.zeros(3))), np.zeros(8), 0.0).rotor_thrust
    dropped = np.where(np.arange(8) == 3, 0.0, np.nan)
    result = allocator.allocate(wrench, thrust, 0.002, dropped_thrust=dropped)
    assert result.saturated and 0.5 < result.scale < 1.0
    assert np.allclose(result.wrench, result.scale * wrench, atol=1e-9)
    assert abs(result.rotor_thrust[0]) <= VEHICLE.rotor.f_max_N + 1e-12


def _power(f: np.ndarray) -> float:
    return float(np.sum(np.abs(f) ** 1.5))


def test_dropped_allocation_is_the_same_as_the_reference():
    results = []
    for allocator in (ControlAllocator(VEHICLE), ReferenceAllocator(VEHICLE)):
        thrust = np.zeros(8)
        out = []
        for k, wrench in enumerate(_wrenches(80, seed=5)):
            dropped = None if k < 20 else np.where(np.arange(8) == 5, 0.0, np.nan)
            result = allocator.allocate(wrench, thrust, 0.002 * k, dropped_thrust=dropped)
            thrust = result.rotor_thrust
            out.append(result)
        results.append(out)
    for a, b in zip(*results):
        # the one source and the frozen former Python path agree bit for bit, before and after the failure
        assert a.rotor_thrust.tobytes() == b.rotor_thrust.tobytes()
        assert a.rotor_speed.tobytes() == b.rotor_speed.tobytes() and a.bias.tobytes() == b.bias.tobytes()
        assert a.saturated == b.saturated and a.scale == b.scale and a.hysteresis_s == b.hysteresis_s


def test_all_nan_dropped_thrust_is_the_nominal_allocation_bit_for_bit():
    nominal, with_none = ControlAllocator(VEHICLE), ControlAllocator(VEHICLE)
    thrust_a = thrust_b = np.zeros(8)
    healthy = np.full(8, np.nan)
    for k, wrench in enumerate(_wrenches(50, seed=7)):
        a = nominal.allocate(wrench, thrust_a, 0.002 * k)
        b = with_none.allocate(wrench, thrust_b, 0.002 * k, dropped_thrust=healthy)
        thrust_a, thrust_b = a.rotor_thrust, b.rotor_thrust
        assert np.array_equal(a.rotor_thrust, b.rotor_thrust) and np.array_equal(a.rotor_speed, b.rotor_speed)


# -- the reduced attainable sets ----------------------------------------------------------------------
def _lp_support(b: np.ndarray, bound: float, direction: np.ndarray, free_rows, fixed_rows, fixed_value) -> float:
    """max d . (b[free] f) s.t. b[fixed] f = fixed_value, |f_i| <= bound: the support function, by linprog."""
    c = -(direction @ b[free_rows])
    res = linprog(c, A_eq=b[fixed_rows], b_eq=fixed_value, bounds=[(-bound, bound)] * b.shape[1], method="highs")
    assert res.status == 0, res.message
    return -res.fun


@pytest.mark.parametrize("failed", [(3,), (3, 5), (1, 2)])
def test_reduced_inradii_agree_with_an_independent_lp(failed):
    b = design.reduced_wrench_map(VEHICLE.wrench_map, failed)
    bound = design.convex_thrust_bound(VEHICLE.rotor.f_min_N, VEHICLE.rotor.f_max_N)
    summary = design.attainable_summary(VEHICLE, samples=100, failed=failed)
    rng = np.random.default_rng(0)
    for value, free, fixed, at in (
            (summary.thrust_inradius_N, [0, 1, 2], [3, 4, 5], np.zeros(3)),
            (summary.torque_inradius_zero_thrust_Nm, [3, 4, 5], [0, 1, 2], np.zeros(3)),
            (summary.torque_inradius_hover_Nm, [3, 4, 5], [0, 1, 2],
             VEHICLE.hover_thrust_N * summary.worst_hover_thrust_direction)):
        directions = rng.normal(size=(200, 3))
        directions /= np.linalg.norm(directions, axis=1)[:, None]
        support = [_lp_support(b, bound, d, free, fixed, at) for d in directions]
        if value <= 1e-9:
            # No ball fits: the section is flat, across the wrench direction the map lost (rank 5), so it
            # reaches no further than the origin along that direction or its opposite.
            lost = design.lost_wrench_directions(b)
            assert lost.shape[0] == 1
            normal = lost[0][free] / np.linalg.norm(lost[0][free])
            assert min(_lp_support(b, bound, normal, free, fixed, at),
                       _lp_support(b, bound, -normal, free, fixed, at)) <= 1e-7
            continue
        # The largest ball about the origin inside the section: no direction reaches less far.
        assert min(support) >= value - 1e-7
        # ... and some direction reaches exactly that far (the nearest facet's normal).
        section = design.polytope_inradius(design.section_vertices(b, fixed, at, bound))
        nearest = section.normals[np.argmin(section.offsets)]
        assert _lp_support(b, bound, nearest, free, fixed, at) == pytest.approx(value, abs=1e-7)
    if failed == (1, 2):
        assert design.lost_wrench_directions(b).shape[0] == 1   # rotors 1 and 2 share a group: rank 5


def test_failed_all_lists_every_single_and_double_failure():
    from omni_bringup import cmd_design

    args = argparse.Namespace(design_command="attainable", vehicle=None, samples=20, plot=None, failed=["all"],
                              json=True)
    result = cmd_design._attainable(args)
    failures = result["failures"]
    assert [tuple(e["failed"]) for e in failures] == \
        [(i,) for i in range(1, 9)] + list(itertools.combinations(range(1, 9), 2))
    nominal = design.attainable_summary(VEHICLE, samples=20)
    groups = [set(g) for g in VEHICLE.null_space_groups]
    for entry in failures:
        assert 0.0 <= entry["thrust_inradius_N"] <= nominal.thrust_inradius_N + 1e-9   # never larger
        same_group = len(entry["failed"]) == 2 and any({r - 1 for r in entry["failed"]} <= g for g in groups)
        assert entry["rank"] == (5 if same_group else 6)
    with pytest.raises(ValueError, match=r"\[1, 8\]"):
        cmd_design._attainable(argparse.Namespace(**{**vars(args), "failed": ["9"]}))
