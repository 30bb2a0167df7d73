"""Reversals through the ESC's open-loop band (§III-B) and allocation to controllable rotors (§VII).

The paper's allocator shrinks tau_hyst when no bias keeps every recent reversal (§V-E); the rate
loop tells it which rotors are still below min_closed_loop_speed, and those reversals are never
undone: the command's torque (then force) is scaled instead.  Checked on scripted allocations and
on the plant (omni_sim, reversal_acceleration 1500 rad/s^2), where undoing them cost 45 cm.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from omni_allocator.allocation import AllocatorParams, ControlAllocator
from omni_allocator.bench import random_attainable_wrench
from omni_allocator.rate import RateLoopParams
from omni_model import load_vehicle, params_file
from omni_harness.runner import SimConfig, run

F_MIN_N = 0.15     # Table I
F_MAX_N = 6.25     # Table I
TAU_HYST_S = 0.75  # Table IV


@pytest.fixture(scope="module")
def cube():
    return load_vehicle(params_file("vehicle.yaml"))


def _double_reversals(cube, count, seed=3):
    """Allocators whose call at t = 0 reversed a rotor, and a command at t = 0.1 s that the paper's
    allocator can only meet by reversing it back (tau_hyst shrunk): (allocator, rotor, wrench, thrust)."""
    rng = np.random.default_rng(seed)
    found = []
    while len(found) < count:
        allocator = ControlAllocator(cube)
        f_rot = rng.uniform(-4, 4, 8)
        first = allocator.allocate(random_attainable_wrench(cube, rng), f_rot, 0.0)
        flipped = np.flatnonzero(np.sign(first.rotor_thrust) != np.sign(f_rot))
        if not len(flipped):
            continue
        rotor = int(flipped[0])
        for _ in range(20):
            wrench = random_attainable_wrench(cube, rng)
            paper = copy.deepcopy(allocator).allocate(wrench, first.rotor_thrust, 0.1)
            if np.sign(paper.rotor_thrust[rotor]) != np.sign(first.rotor_thrust[rotor]):
                found.append((allocator, rotor, wrench, first.rotor_thrust))
                break
    return found


def test_an_open_loop_rotor_is_never_reversed_back(cube):
    b = np.asarray(cube.wrench_map)
    scaled = 0
    for allocator, rotor, wrench, thrust in _double_reversals(cube, 25):
        paper = copy.deepcopy(allocator).allocate(wrench, thrust, 0.1)
        # The paper's allocator reverses it again 0.1 s later, with tau_hyst shrunk to 0.1 s (§V-E).
        assert paper.hysteresis_s == pytest.approx(0.1, abs=1e-12)
        assert not paper.saturated
        open_loop = np.zeros(8, dtype=bool)
        open_loop[rotor] = True
        held = copy.deepcopy(allocator).allocate(wrench, thrust, 0.1, open_loop=open_loop)
        assert np.sign(held.rotor_thrust[rotor]) == np.sign(thrust[rotor])   # direction kept
        assert held.reversal_locked[rotor]
        magnitude = np.abs(held.rotor_thrust)
        assert np.all(magnitude >= F_MIN_N - 1e-9) and np.all(magnitude <= F_MAX_N + 1e-9)
        np.testing.assert_allclose(b @ held.rotor_thrust, held.wrench, atol=1e-9)
        if not held.saturated:
            # Releasing the locks of rotors that are not in the band was enough: the command is met.
            np.testing.assert_allclose(held.wrench, wrench, atol=1e-9)
            continue
        # Otherwise the command is reduced (and reported so).
        scaled += 1
        assert held.scale < 1.0
        # A torque scaled down along its direction (the force kept when that suffices).
        achieved = held.wrench
        if np.allclose(achieved[:3], wrench[:3], atol=1e-9):
            ratio = np.dot(achieved[3:], wrench[3:]) / np.dot(wrench[3:], wrench[3:])
            np.testing.assert_allclose(achieved[3:], ratio * wrench[3:], atol=1e-9)
            assert -1e-9 <= ratio < 1.0
    assert scaled >= 5


def test_rotors_not_in_the_band_keep_the_papers_behaviour(cube):
    # open_loop only holds recent reversals: naming rotors that did not reverse changes nothing.
    for allocator, rotor, wrench, thrust in _double_reversals(cube, 10, seed=4):
        paper = copy.deepcopy(allocator).allocate(wrench, thrust, 0.1)
        other = np.isinf(allocator.hysteresis_arrays().last_reversal_s)   # never reversed
        with_other = copy.deepcopy(allocator).allocate(wrench, thrust, 0.1, open_loop=other)
        np.testing.assert_allclose(with_other.rotor_thrust, paper.rotor_thrust, atol=1e-12)


def test_weighted_tracking_keeps_an_uncontrolled_rotor_near_its_measured_thrust(cube):
    # Eq. 70 with a large weight on rotor 0 about its measured thrust: the group's bias moves so that
    # rotor 0's command follows what it produces; the wrench is unchanged (null space, eq. 72).
    rng = np.random.default_rng(8)
    b = np.asarray(cube.wrench_map)
    closer = 0
    for _ in range(50):
        wrench = random_attainable_wrench(cube, rng)
        f_rot = ControlAllocator(cube).allocate(wrench, np.full(8, 1.0), 0.0).rotor_thrust
        measured = f_rot.copy()
        measured[0] = f_rot[0] + np.sign(f_rot[0]) * 1.0     # rotor 0 lags its command by 1 N
        plain = ControlAllocator(cube).allocate(wrench, f_rot, 0.0)
        weights = np.ones(8)
        weights[0] = 20.0
        tracked = ControlAllocator(cube).allocate(wrench, measured, 0.0, tracking_weight=weights)
        np.testing.assert_allclose(b @ tracked.rotor_thrust, wrench, atol=1e-9)
        if abs(tracked.rotor_thrust[0] - measured[0]) < abs(plain.rotor_thrust[0] - measured[0]) - 0.3:
            closer += 1
    assert closer >= 40


def _segment(seed, index, **kwargs):
    """One attitude of the seeded hover-attitudes sequence, from the previous one (profile paper), on the
    minimum-jerk angle profile at a 0.8 rad/s peak the figures below were measured on."""
    return run(SimConfig(scenario="hover-attitudes", profile="paper", seed=seed,
                         trajectory_options={"count": index + 1, "skip": index, "profile": "minimum-jerk",
                                             "peak_rate_rad_s": 0.8}, **kwargs)).metrics


def test_hover_attitude_with_reversal_bursts_stays_within_5_cm_on_the_plant():
    # Seed 1, attitude 1: a burst of reversals of opposite rotors.  The paper's allocator (open-loop
    # rotors not reported) shrinks tau_hyst and reverses rotors still in the open-loop band: 45 cm.
    paper = _segment(1, 1, rate_loop_params=RateLoopParams(hold_open_loop_reversals=False,
                                                           uncontrolled_tracking_weight=0.0,
                                                           reversal_drag_margin_N=0.0))
    held = _segment(1, 1)
    assert not paper["diverged"] and not held["diverged"]
    assert paper["max_position_error_m"] > 0.15
    assert held["max_position_error_m"] < 0.05


def _dragging_jumps(cube, count, seed=6):
    """2 ms steps from random states where the paper's allocator takes an eq. 78 jump that reverses one
    rotor and leaves another of its group within f_min of its hole: (allocator, wrench, thrust, t)."""
    rng = np.random.default_rng(seed)
    found = []
    tries = 0
    while len(found) < count and tries < 20000:
        tries += 1
        allocator = ControlAllocator(cube)
        wrench = random_attainable_wrench(cube, rng)
        thrust = allocator.allocate(wrench, rng.uniform(-1, 1, 8), 0.0).rotor_thrust
        nudged = wrench + rng.normal(0.0, 0.3, 6)
        if not allocator.is_attainable(nudged):
            continue
        result = copy.deepcopy(allocator).allocate(nudged, thrust, 1.0)
        for group in ((0, 1, 2, 3), (4, 5, 6, 7)):
            g = list(group)
            flipped = [i for i in g if np.sign(result.rotor_thrust[i]) != np.sign(thrust[i])]
            if len(flipped) != 1:
                continue
            side = np.sign(thrust[flipped[0]])
            near = [i for i in g if i not in flipped and np.sign(result.rotor_thrust[i]) == side
                    and abs(result.rotor_thrust[i]) < 2 * F_MIN_N]
            if near:
                found.append((allocator, nudged, thrust, 1.0))
                break
    return found


def test_a_jump_that_would_drag_a_second_rotor_is_not_taken(cube):
    b = np.asarray(cube.wrench_map)
    acted = 0
    for allocator, wrench, thrust, t in _dragging_jumps(cube, 30):
        paper = copy.deepcopy(allocator).allocate(wrench, thrust, t)
        guarded = copy.deepcopy(allocator)
        guarded.set_params(AllocatorParams(reversal_drag_margin_N=F_MIN_N))
        result = guarded.allocate(wrench, thrust, t)
        if np.allclose(result.rotor_thrust, paper.rotor_thrust, atol=1e-12):
            continue      # the reversal was not an optional eq. 78 jump (phi~* itself, or forced)
        acted += 1
        reversed_paper = int(np.sum(np.sign(paper.rotor_thrust) != np.sign(thrust)))
        reversed_guarded = int(np.sum(np.sign(result.rotor_thrust) != np.sign(thrust)))
        assert reversed_guarded < reversed_paper
        # Still an exact, feasible allocation of the same command (only the choice of bias differs).
        np.testing.assert_allclose(b @ result.rotor_thrust, wrench, atol=1e-9)
        magnitude = np.abs(result.rotor_thrust)
        assert np.all(magnitude >= F_MIN_N - 1e-9) and np.all(magnitude <= F_MAX_N + 1e-9)
        assert not result.saturated
    assert acted >= 5


def test_no_pair_of_a_group_crosses_the_band_together_on_the_plant():
    # Seed 0, attitude 78: eq. 78 reverses rotor 3 while rotor 0 sits within 2 f_min of it; rotor 0 is
    # dragged over 2 ms later and group 0 has two rotors in the open-loop band: 6.6 cm.  With the guard
    # (rate loop default reversal_drag_margin_N = f_min) the bias waits: 1.6 cm.
    off = _segment(0, 78, rate_loop_params=RateLoopParams(reversal_drag_margin_N=0.0))
    on = _segment(0, 78)
    assert off["max_position_error_m"] > 0.06
    assert on["max_position_error_m"] < 0.03
