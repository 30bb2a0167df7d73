"""OnboardRateLoop.step through its compiled tick (omni_allocator._tick) equals its Python code, tick by tick.

Two loops get the same inputs -- commands, a stale stretch (safe hold), rotors in the open-loop band
(uncontrolled: tracking weights and redistribution), a non-finite gyro sample, prime() and reset() --
one with the compiled tick, one with the Python code only; every result and the state the Python
code reads afterwards must be equal bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_allocator import _tick
from omni_allocator.allocation import ControlAllocator
from omni_allocator.rate import OnboardRateLoop
from omni_model import load_vehicle, params_file

pytestmark = pytest.mark.skipif(_tick.load() is None, reason=f"no compiled tick: {_tick.LOADER.error}")


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(params_file("vehicle.yaml"))


def _loops(vehicle):
    fast = OnboardRateLoop(vehicle, ControlAllocator(vehicle, efficacy_thrust=0.858, efficacy_torque=0.805))
    ref = OnboardRateLoop(vehicle, ControlAllocator(vehicle, efficacy_thrust=0.858, efficacy_torque=0.805))
    ref._compiled_tick = None
    assert fast._compiled_tick is not None
    return fast, ref


def _same(a, b) -> None:
    for field in ("rotor_thrust", "rotor_speed", "wrench", "bias", "reversal_locked"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert (a.saturated, a.scale, a.hysteresis_s) == (b.saturated, b.scale, b.hysteresis_s)


def _same_state(fast, ref) -> None:
    assert np.array_equal(fast._last_thrust_array, ref._last_thrust_array)
    assert fast._last_thrust_list == ref._last_thrust_list
    assert fast._last_speed_cmd == ref._last_speed_cmd
    assert fast.uncontrolled == ref.uncontrolled
    assert np.array_equal(fast.last_wrench_cmd, ref.last_wrench_cmd)
    assert (fast.status.ticks, fast.status.safe_hold, fast.status.rejected_inputs) == \
        (ref.status.ticks, ref.status.safe_hold, ref.status.rejected_inputs)
    fa, ra = fast.allocator, ref.allocator
    for mine, theirs in zip(fa.hysteresis_arrays(), ra.hysteresis_arrays()):
        assert mine.tobytes() == theirs.tobytes()
    assert fa.hysteresis_scalars() == ra.hysteresis_scalars()


def test_compiled_step_equals_the_python_step(vehicle, monkeypatch):
    compiled = {"ok": 0, "handed_back": 0}
    step = _tick.CompiledTick.step

    def counted(self, *args):
        result = step(self, *args)
        compiled["ok" if result is not None else "handed_back"] += 1
        return result

    monkeypatch.setattr(_tick.CompiledTick, "step", counted)
    fast, ref = _loops(vehicle)
    n = vehicle.rotor_count
    init = ControlAllocator(vehicle).allocate(np.array([0.0, 0.0, vehicle.hover_thrust_N, 0, 0, 0]), np.zeros(n), 0.0)
    for loop in (fast, ref):
        loop.prime(init.rotor_thrust)
        loop.set_command(0.0, np.array([0.0, 0.0, vehicle.hover_thrust_N]), np.zeros(3))
    speeds = init.rotor_speed.copy()
    w_lim = vehicle.motor.min_closed_loop_speed_rad_s
    rng = np.random.default_rng(5)
    uncontrolled_ticks = 0
    for k in range(1500):
        t = 0.002 * k
        if k % 10 == 0 and not 300 <= k < 500:                         # 20 ms commands, stale from 0.6 s to 1 s
            thrust = np.array([3.0 * math.sin(t), 2.0 * math.cos(0.7 * t), vehicle.hover_thrust_N + math.sin(2 * t)])
            rate = np.array([1.5 * math.sin(1.3 * t), 0.8 * math.cos(t), 0.3])
            assert fast.set_command(t, thrust, rate) == ref.set_command(t, thrust, rate)
        if k == 1100:
            for loop in (fast, ref):
                loop.reset()
                loop.prime(init.rotor_thrust)
        omega = 0.2 * rng.standard_normal(3)
        # The rotors follow the commands with a lag; some pass through the open-loop band.
        target = fast.last_result.rotor_speed if fast.last_result is not None else init.rotor_speed
        speeds = speeds + 0.2 * (target - speeds)
        if 700 <= k < 760 or 900 <= k < 930:
            speeds[2] = 0.5 * w_lim * math.cos(0.1 * k)                  # uncontrolled rotor 2 (and 5 later)
            if k >= 900:
                speeds[5] = -0.3 * w_lim
        if k == 1300:
            omega = np.array([np.nan, 0.0, 0.0])
            with pytest.raises(ValueError):
                ref.step(t, omega, speeds.copy(), 0.002)
            with pytest.raises(ValueError):
                fast.step(t, omega, speeds.copy(), 0.002)
            continue
        a = fast.step(t, omega, speeds.copy(), 0.002)
        b = ref.step(t, omega, speeds.copy(), 0.002)
        _same(a, b)
        _same_state(fast, ref)
        uncontrolled_ticks += any(ref.uncontrolled)
    assert uncontrolled_ticks > 50
    assert fast.status.ticks == ref.status.ticks == 1500 - 1100          # since the reset (the NaN tick counts)
    # the compiled tick flew most ticks, uncontrolled ones included; stale ones and new patterns went back
    assert compiled["ok"] > 1000 and 100 < compiled["handed_back"] < 400


def test_set_command_float_checks_give_numpys_values(vehicle):
    """set_command's float fast path: the same acceptance, clipping (signed zeros too) and scaling as numpy."""
    loop = OnboardRateLoop(vehicle, ControlAllocator(vehicle))
    p = loop.params

    def reference(thrust, omega):
        thrust = np.asarray(thrust, dtype=float)
        if thrust.shape != (3,) or not np.all(np.isfinite(thrust)):
            return None
        clipped = None
        if omega is not None:
            omega = np.asarray(omega, dtype=float)
            if omega.shape != (3,) or not np.all(np.isfinite(omega)):
                return None
            clipped = np.clip(omega, -p.max_rate_cmd_rad_s, p.max_rate_cmd_rad_s)
        norm = float(np.linalg.norm(thrust))
        return (thrust * (p.max_thrust_cmd_N / norm) if norm > p.max_thrust_cmd_N else thrust), clipped

    rng = np.random.default_rng(2)
    edge = p.max_thrust_cmd_N / math.sqrt(3.0)
    cases = [(rng.standard_normal(3) * s, rng.standard_normal(3) * w) for s in (1.0, 115.0, 200.0, 400.0)
             for w in (0.1, 30.0) for _ in range(200)]
    cases += [(np.array([p.max_thrust_cmd_N, 0.0, 0.0]), np.array([-0.0, 20.0, -25.0])), (np.full(3, edge), None),
              ([1, 2, 3], [0, 0, 0]), (np.array([np.nan, 0.0, 0.0]), None), (np.zeros(3), [np.inf, 0.0, 0.0]),
              (np.zeros(4), None), (np.zeros(3), np.zeros(2))]
    rejected = 0
    for thrust, omega in cases:
        expected = reference(thrust, omega)
        accepted = loop.set_command(1.0, thrust, omega)
        assert accepted == (expected is not None)
        if expected is None:
            rejected += 1
            continue
        assert np.array_equal(loop._thrust_cmd, expected[0])
        if omega is not None:
            assert np.array_equal(loop._omega_cmd, expected[1])
            assert np.array_equal(np.signbit(loop._omega_cmd), np.signbit(expected[1]))
    assert rejected == 4 and loop.status.rejected_inputs == 4
