"""AllocatorParams.no_reversal_against_held: no rotor reverses away from the locked direction of a held
(open-loop) rotor of its group.

The case it was made for: hover-attitudes, profile paper, seed 7 diverged at 113 s.  In attitude 13
(replayed alone: t = 8.4-9.3 s of the replay) rotor 5 reverses - -> + (group 4-7), and while it is still in
the open-loop band (84 rad/s) the bias reverses rotor 7 + -> -: two opposite locks, a_5 + phi >= f_min
and a_7 + phi <= -f_min, which leave no bias once a_5 - a_7 < 2 f_min (16 ms later).  The held lock is
never released, so the torque is scaled to ~10 % for 0.55 s; at the expiry of rotor 5's lock the bias
jumps, reverses rotor 5 to -800 rad/s and rotor 6 spinning at 1000 rad/s, and the run cascades.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omni_allocator import _kernels
from omni_allocator.allocation import AllocatorParams, ControlAllocator
from omni_allocator.rate import RateLoopParams
from omni_model import load_vehicle, params_file
from omni_harness.runner import SimConfig, run

F_MIN_N = 0.15        # vehicle.yaml rotor f_min (the 178 rad/s ESC limit, §III-B)


def _spare_held(a, last, held_sign, phi, phi_t, lo, hi, f_min, f_rot, eps):
    """The allocator's rule (omni_allocator._kernels._spare_held, compiled if numba loads) on plain lists,
    eq. 70 unweighted."""
    _kernels.load()
    return _kernels._spare_held(np.array(a), np.array(last), np.array(held_sign), phi, phi_t, lo, hi, f_min,
                                np.array(f_rot), eps, False, np.ones(len(a)))


def _replay(seed, options, on):
    return run(SimConfig(scenario="hover-attitudes", profile="paper", seed=seed, trajectory_options=options,
                         rate_loop_params=RateLoopParams(no_reversal_against_held=on))).metrics


def test_seed_7_critical_stretch_stays_within_5_cm_with_the_rule():
    # Attitude 13 of seed 7 (10.5 s simulated): 1.0 m error without the rule (the divergence of the whole
    # run starts here), 2.1 cm with it.
    off = _replay(7, {"count": 14, "skip": 13}, False)
    on = _replay(7, {"count": 14, "skip": 13}, True)
    assert off["max_position_error_m"] > 0.5
    assert not on["diverged"]
    assert on["max_position_error_m"] < 0.05


def test_seed_3_stretch_at_half_a_radian_per_second():
    # The replay of seed 3's stretch: 11.9 cm without the rule, 1.4 cm with it.
    options = {"count": 48, "skip": 45, "peak_rate_rad_s": 0.5}
    off = _replay(3, options, False)
    on = _replay(3, options, True)
    assert off["max_position_error_m"] > 0.10
    assert not on["diverged"]
    assert on["max_position_error_m"] < 0.03


def test_a_reversal_against_a_held_lock_is_replaced_by_the_nearest_bias_that_keeps_the_rotor():
    # Group of 4: rotor 1 held positive (locked), rotor 3 at +0.2 N would go to -0.25 N with phi = -0.45.
    a = [1.0, 0.3, -0.9, 0.2]
    last = [1.0, 1.0, -1.0, 1.0]
    held = [0.0, 1.0, 0.0, 0.0]
    lo, hi = F_MIN_N - a[1], 10.0 - max(a)          # the held lock's bound, f_max
    phi = -0.45 + 0.0
    kept = _spare_held(a, last, held, phi, -0.45, lo, hi, F_MIN_N, [0.0] * 4, 0.95)
    assert kept >= F_MIN_N - a[3] - 1e-12           # rotor 3 keeps its direction
    assert all(abs(x + kept) >= F_MIN_N - 1e-12 for x in a)
    assert kept == pytest.approx(F_MIN_N - a[3])     # the nearest such bias
    # A reversal towards the held direction (rotor 2: - -> +) is left alone, and so is any without a hold.
    assert _spare_held(a, last, held, 1.2, 1.2, lo, hi, F_MIN_N, [0.0] * 4, 0.95) == 1.2
    assert _spare_held(a, last, [0.0] * 4, phi, -0.45, lo, hi, F_MIN_N, [0.0] * 4, 0.95) == phi


def test_paper_allocator_is_the_core_default_and_the_rate_loop_turns_the_rule_on():
    cube = load_vehicle(params_file("vehicle.yaml"))
    assert ControlAllocator(cube).params.no_reversal_against_held is False
    assert AllocatorParams().no_reversal_against_held is False
    # The rate loop turns it on (like its other §VII measures); the allocator core alone is the paper's.
    assert RateLoopParams().no_reversal_against_held is True
    assert np.isclose(cube.rotor.f_min_N, F_MIN_N, rtol=0.05)


def test_compiled_segment_flies_the_rule_like_the_python_loop(monkeypatch):
    # The compiled tick passes the directions of rotation to the allocator kernel when the rule is on (not
    # only with the drag margin): the segment and the Python rate loop agree bit for bit on the seed-7 stretch.
    from omni_allocator import _tick
    from omni_allocator import rate as rate_mod
    from omni_harness import _segment

    if _segment.load() is None:
        pytest.skip(f"segment not compiled: {_segment.LOADER.error}")
    config = SimConfig(scenario="hover-attitudes", profile="paper", seed=7, duration_s=7.0,
                       trajectory_options={"count": 14, "skip": 13},
                       rate_loop_params=RateLoopParams(no_reversal_against_held=True))
    compiled = run(config).record
    python_ticks = [0]
    step = rate_mod.OnboardRateLoop.step

    def counted(self, *args, **kwargs):
        python_ticks[0] += 1
        return step(self, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(rate_mod.OnboardRateLoop, "step", counted)
        m.setattr(_segment.OnboardSegment, "usable", staticmethod(lambda plant, onboard: False))
        m.setattr(_tick.CompiledTick, "usable", staticmethod(lambda onboard: False))
        python = run(config).record
    assert python_ticks[0] > 1000
    off = run(dataclasses.replace(config, rate_loop_params=RateLoopParams(no_reversal_against_held=False))).record
    assert not np.array_equal(off["rate_rotor_thrust_cmd"], compiled["rate_rotor_thrust_cmd"])   # it acted
    for key in ("rate_rotor_thrust_cmd", "rate_bias", "rate_reversal_locked", "p", "q"):
        assert np.array_equal(compiled[key], python[key]), key
