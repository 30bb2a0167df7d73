"""The compiled onboard segment (omni_harness._segment) flies exactly what the Python loop flies.

Each case runs the ROS-free loop twice, once with the compiled segment and once with it
disabled (every tick through OnboardRateLoop.step and Plant.step, the code the rate_loop node
runs), and compares every recorded signal bit for bit, and the metrics.  The cases include
rotor reversals (ticks the segment hands back to the Python path) and the open-loop hold.
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_allocator import _tick, rate as rate_mod
from omni_harness import _segment
from omni_harness.runner import SimConfig, run

pytestmark = pytest.mark.skipif(_segment.load() is None, reason=f"segment not compiled: {_segment.LOADER.error}")

TIMING = ("wall_s", "realtime_factor", "cpu_s", "realtime_factor_cpu")


def _fly(config: SimConfig, compiled, monkeypatch) -> tuple[dict, dict, int]:
    """compiled: True (segment), "step" (no segment; OnboardRateLoop.step with its compiled tick), False
    (the Python rate loop around the prelude and allocator kernels, the reference)."""
    python_ticks = [0]
    step = rate_mod.OnboardRateLoop.step

    def counted(self, *args, **kwargs):
        python_ticks[0] += 1
        return step(self, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(rate_mod.OnboardRateLoop, "step", counted)
        if compiled is not True:
            m.setattr(_segment.OnboardSegment, "usable", staticmethod(lambda plant, onboard: False))
        if compiled is False:
            m.setattr(_tick.CompiledTick, "usable", staticmethod(lambda onboard: False))
        result = run(config)
    metrics = {k: v for k, v in result.metrics.items() if k not in TIMING}
    return result.record, metrics, python_ticks[0]


@pytest.mark.parametrize("config", [
    SimConfig(scenario="figure8", profile="paper", duration_s=4.0),
    SimConfig(scenario="figure8", profile="ideal", duration_s=2.0),
    SimConfig(scenario="flip-x", duration_s=4.0),
    SimConfig(scenario="hover-attitudes", profile="paper", seed=1, duration_s=4.0),
    SimConfig(scenario="figure8", profile="paper", duration_s=1.0013),     # the last tick is no rate tick
    SimConfig(scenario="hover", duration_s=0.4017, rate_loop_hz=250, plant_rate_hz=2000),
], ids=["figure8-paper", "figure8-ideal", "flip-x", "hover-attitudes", "odd-duration", "other-rates"])
def test_segment_equals_python_loop(config, monkeypatch):
    record_p, metrics_p, python_ticks_p = _fly(config, False, monkeypatch)
    assert python_ticks_p == len(record_p["rate_t"])          # the reference flew every tick in Python
    for variant in (True, "step"):
        record_c, metrics_c, python_ticks_c = _fly(config, variant, monkeypatch)
        if variant is True:
            assert python_ticks_c < python_ticks_p / 10       # the segment flew nearly all of them
        assert record_c.keys() == record_p.keys()
        for key in record_p:
            assert record_c[key].dtype == record_p[key].dtype, key
            assert record_c[key].shape == record_p[key].shape, key
            assert np.array_equal(record_c[key], record_p[key]), f"{variant}: {key} differs"
        assert metrics_c == metrics_p


@pytest.mark.parametrize("config", [
    SimConfig(scenario="hover", duration_s=1.0, plant_overrides={"disturbance_force_world_N": (300.0, 0.0, 0.0)}),
    # 6 N m: it tumbles (100 rad/s at 0.38 s) before it reaches the ground (with 3 N m it now lands there)
    SimConfig(scenario="figure8", profile="paper", duration_s=2.0,
              plant_overrides={"disturbance_torque_body_N_m": (6.0, 0.0, 0.0)}),
], ids=["hover-pushed-away", "figure8-torqued"])
def test_segment_diverges_where_the_python_loop_does(config, monkeypatch):
    """A run that diverges stops at the same record tick, with the same records, energy and reason."""
    record_p, metrics_p, _ = _fly(config, False, monkeypatch)
    record_c, metrics_c, _ = _fly(config, True, monkeypatch)
    assert metrics_p["diverged"] and metrics_p["diverged_at_s"] < config.duration_s
    assert metrics_c == metrics_p
    for key in record_p:
        assert np.array_equal(record_c[key], record_p[key]), key


def test_rejected_commands_count_alike_up_to_a_divergence(monkeypatch):
    """Every third offboard command from 0.4 s is not finite (the rate loop rejects it on arrival); the run
    diverges at a record tick between two offboard steps (1.47 s) just as such a command arrives: it is not
    counted (the Python loop stops before applying it), the earlier ones are."""
    from omni_harness import runner

    tick = runner.OffboardController.tick

    def bad_tick(self, t, *args, **kwargs):
        command = tick(self, t, *args, **kwargs)
        if command is not None and t >= 0.4 and int(round(t / 0.02)) % 3 == 0:
            command.thrust_body_N = np.array([np.nan, 0.0, 0.0])
        return command

    monkeypatch.setattr(runner.OffboardController, "tick", bad_tick)
    config = SimConfig(scenario="figure8", profile="paper", duration_s=1.5,
                       plant_overrides={"disturbance_torque_body_N_m": (3.0, 0.0, 0.0)})
    record_p, metrics_p, _ = _fly(config, False, monkeypatch)
    record_c, metrics_c, _ = _fly(config, True, monkeypatch)
    assert metrics_p["diverged"] and metrics_p["rate_loop_rejected_inputs"] > 10
    assert metrics_c == metrics_p
    for key in record_p:
        assert np.array_equal(record_c[key], record_p[key]), key


def test_segment_with_undelayed_mocap_equals_python_loop(monkeypatch):
    """A zero mocap delay: the pose captured at an offboard tick reaches that tick's observer update."""
    import dataclasses

    from omni_harness import runner

    profile = dataclasses.replace(runner.PROFILES["paper"], name="paper-no-mocap-delay", mocap_delay_s=0.0)
    monkeypatch.setitem(runner.PROFILES, profile.name, profile)
    config = SimConfig(scenario="figure8", profile=profile.name, duration_s=2.0)
    record_p, metrics_p, _ = _fly(config, False, monkeypatch)
    record_c, metrics_c, _ = _fly(config, True, monkeypatch)
    for key in record_p:
        assert np.array_equal(record_c[key], record_p[key]), key
    assert metrics_c == metrics_p


def test_segment_hands_reversal_ticks_to_python(monkeypatch):
    """flip-x reverses rotors: the first tick of each new uncontrolled-rotor pattern runs OnboardRateLoop.step
    (it computes the pattern's pseudo-inverse), the later ones the compiled tick."""
    record, metrics, python_ticks = _fly(SimConfig(scenario="flip-x", duration_s=4.0), True, monkeypatch)
    assert metrics["rotor_reversals"] > 0
    assert 0 < python_ticks < 50


def test_segment_cache_stamp_covers_the_kernels_it_calls():
    """An edit of the plant or allocator kernel must invalidate the cached segment (numba stamps one file)."""
    from omni_allocator import _kernels as ak
    from omni_sim import _kernels as pk

    impl = getattr(_segment.run_segment, "_cache", None)
    locator = getattr(getattr(impl, "_impl", None), "locator", None)
    if locator is None:
        pytest.skip("segment compiled without an on-disk cache")
    stamp = locator.get_source_stamp()
    assert isinstance(stamp, tuple) and len(stamp) == 4    # own file + plant, tick and allocator kernels
    from omni_model import jit

    assert set(jit._DEPENDS[__import__("os").path.abspath(_segment.__file__)]) >= {
        __import__("os").path.abspath(pk.__file__), __import__("os").path.abspath(ak.__file__)}
