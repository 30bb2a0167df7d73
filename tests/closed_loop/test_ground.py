"""The ground plane z = 0 of the plant (omni_sim.plant): rest, land, take off; nothing falls through.

The compiled step (omni_sim._kernels) and the Python reference take the same contact, and every
scenario starts and flies above the ground, so the contact never changes a flight that does not
touch it.
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_allocator.rate import RateLoopParams
from omni_model import default_vehicle_file, load_vehicle
from omni_position_ctrl.trajectory import SCENARIOS, make_scenario
from omni_sim import _kernels
from omni_sim.plant import Plant, plant_params_for_profile
from omni_harness.runner import SimConfig, run
from oracles.plant_reference import reference_step

DT_S = 0.001                  # the plant's 1 kHz step
G_M_S2 = 9.81                 # vehicle.yaml body gravity
ROUNDING = 1e-9               # the kernel and the reference agree to rounding (tests/unit/omni_sim/test_kernels.py)

needs_numba = pytest.mark.skipif(_kernels.load() is None, reason=f"compiled kernel unavailable: {_kernels.LOADER.error}")


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(default_vehicle_file())


def hover_speeds(vehicle, factor: float = 1.0) -> np.ndarray:
    """Rotor speeds (rad/s) whose thrusts carry ``factor`` times the weight, level attitude."""
    wrench = np.array([0.0, 0.0, factor * vehicle.mass_kg * vehicle.body.gravity_m_s2, 0.0, 0.0, 0.0])
    return vehicle.thrust_to_speed(vehicle.wrench_map_pinv @ wrench)


def fly(plant: Plant, state, command, steps: int, reference: bool = False):
    """``steps`` plant steps with one command; the states after each step."""
    trace = []
    step = (lambda *args: reference_step(plant, *args)) if reference else plant.step
    for _ in range(steps):
        state = step(state, command, DT_S)
        trace.append(state)
    return trace


def test_a_vehicle_without_thrust_falls_lands_and_rests_on_the_ground(vehicle):
    plant = Plant(vehicle)
    # From 1 m with the motors off: free fall takes sqrt(2 h / g) = 0.45 s, then it rests at z = 0.
    trace = fly(plant, plant.make_state(position_m=(0.3, -0.2, 1.0), velocity_m_s=(0.5, 0.0, 0.0)),
                np.zeros(8), 2000)
    z = np.array([s.position_m[2] for s in trace])
    assert z.min() == 0.0                               # nothing below the plane, not even by rounding
    touchdown = int(np.argmax(z == 0.0))
    assert touchdown * DT_S == pytest.approx(np.sqrt(2.0 * 1.0 / G_M_S2), abs=0.01)
    rest = trace[-1]
    np.testing.assert_array_equal(rest.velocity_m_s, np.zeros(3))   # landed: no bounce, no sliding
    assert np.all(z[touchdown:] == 0.0)
    assert rest.position_m[0] == trace[touchdown].position_m[0]     # the contact sticks


def test_too_little_thrust_lands_instead_of_falling_through(vehicle):
    # The case that fell to z = -50.9 m: every rotor at a fifth of the weight's thrust.
    plant = Plant(vehicle)
    weak = hover_speeds(vehicle, 0.2)
    trace = fly(plant, plant.make_state(position_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=weak), weak, 5000)
    z = np.array([s.position_m[2] for s in trace])
    assert z.min() == 0.0 and z[-1] == 0.0
    assert trace[-1].velocity_m_s[2] == 0.0


def test_a_resting_vehicle_takes_off_when_its_thrust_exceeds_its_weight(vehicle):
    plant = Plant(vehicle)
    idle = hover_speeds(vehicle, 0.5)
    state = plant.make_state(rotor_speed_rad_s=idle)
    resting = fly(plant, state, idle, 500)[-1]
    assert resting.position_m[2] == 0.0 and np.all(resting.velocity_m_s == 0.0)
    # 10 % more thrust than the weight: 0.98 m/s^2 up once the rotors have spun up (tau_mot 32 ms).
    climb = fly(plant, resting, hover_speeds(vehicle, 1.1), 1500)
    z = np.array([s.position_m[2] for s in climb])
    assert z[-1] > 0.5 * 0.1 * G_M_S2 * 1.0**2       # at least half of a t^2/2 climb after 1.5 s
    assert np.all(np.diff(z[200:]) > 0.0)             # off the ground and rising


@needs_numba
def test_compiled_and_python_plant_take_the_same_contact(vehicle):
    plant = Plant(vehicle, plant_params_for_profile("paper"))
    rng = np.random.default_rng(4)
    fast = slow = plant.make_state(position_m=(0.0, 0.0, 0.2), rotor_speed_rad_s=hover_speeds(vehicle, 0.3))
    touched = 0
    for k in range(3000):
        # Thrust between 0.3 and 1.3 weights, changed every 50 ms: it lands, rests, hops and lands again.
        if k % 50 == 0:
            command = hover_speeds(vehicle, 0.3 + rng.random()) * (1.0 + 0.05 * rng.normal(size=8))
        fast = plant.step(fast, command, DT_S)
        slow = reference_step(plant, slow, command, DT_S)
        touched += int(slow.position_m[2] == 0.0)
        for name in ("position_m", "velocity_m_s", "quaternion", "angular_velocity_rad_s", "rotor_speed_rad_s"):
            a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(slow, name))
            assert np.max(np.abs(a - b)) <= ROUNDING * max(1.0, float(np.max(np.abs(b)))), (k, name)
        assert fast.position_m[2] >= 0.0
    assert 100 < touched < 2900      # both in contact and in flight


def test_a_flight_with_thrust_clipped_below_the_weight_ends_on_the_ground():
    # The rate loop clips the thrust norm to 2 N (weight 8.75 N): the vehicle sinks and lands, in the compiled
    # segment the runner flies as in the plant.
    result = run(SimConfig(scenario="hover", profile="paper", duration_s=3.0, max_position_error_m=5.0,
                           rate_loop_params=RateLoopParams(max_thrust_cmd_N=2.0)))
    z = result.record["p"][:, 2]
    assert z.min() == 0.0
    assert z[-1] == 0.0


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_starts_and_flies_above_the_ground(name):
    trajectory = make_scenario(name)
    start = trajectory.start_state()
    assert start.position_m[2] > 0.0
    np.testing.assert_array_equal(start.position_m, trajectory.sample(0.0).position_m)
    lowest = min(trajectory.sample(t).position_m[2] for t in np.arange(0.0, trajectory.duration_s, 0.05))
    # 0.3 m: the figure of eight's lowest point (centre 1.5 m, radius 1.2 m); the ground never acts.
    assert lowest >= 0.3 - 1e-9


def test_figure8_never_touches_the_ground_so_the_contact_changes_nothing():
    record = run(SimConfig(scenario="figure8", profile="paper", duration_s=8.0)).record
    assert record["p"][:, 2].min() > 0.25
