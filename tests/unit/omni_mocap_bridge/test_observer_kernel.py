"""The observer's one source (LuenbergerObserver over its kernels) gives the floats of the frozen former
tuple-based class (tests/oracles/observer_reference.py), compiled and run by the interpreter.

Both get the same stream -- 200 Hz noisy delayed poses of a rotating, accelerating body, 50 Hz
commands, predictions, and bad inputs (non-finite, zero quaternion, out of order, lists, wrong
lengths) -- and every output and counter must be equal bit for bit; then a closed-loop run of the
simulator with either class must record the same signals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from child_process import printed_floats
from omni_mocap_bridge import observer as obs
from oracles.observer_reference import ReferenceLuenbergerObserver

pytestmark = pytest.mark.skipif(obs.load_kernels() is not None, reason=f"no numba: {obs.load_kernels()}")


def _pair(**kwargs):
    params = obs.ObserverParams(**kwargs)
    return ReferenceLuenbergerObserver(params, 4.04, 9.81), obs.LuenbergerObserver(params, 4.04, 9.81)


def _same_state(a, b) -> None:
    for field in ("position_m", "velocity_m_s", "quaternion", "angular_velocity_rad_s"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape and np.array_equal(x, y), field


def test_compiled_observer_matches_the_reference_on_a_pose_and_command_stream():
    ref, fast = _pair(prediction_horizon_s=0.029)
    rng = np.random.default_rng(3)
    assert not fast.initialized and fast.estimate_time_s is None and fast.is_stale(0.0)
    with pytest.raises(RuntimeError):
        fast.predict(0.0)
    for k in range(600):
        t = 0.005 * k
        angle = 0.7 * math.sin(0.9 * t)
        q = np.array([math.cos(0.5 * angle), math.sin(0.5 * angle) * 0.6, 0.0, math.sin(0.5 * angle) * 0.8])
        q *= 1.0 if k % 37 else -1.0                                     # the sign of a pose is arbitrary
        p = np.array([math.sin(t), 0.3 * t * t, 1.0 + 0.1 * math.cos(2 * t)]) + 3e-4 * rng.standard_normal(3)
        pose = (t, p, q)
        if k % 53 == 7:
            pose = (t, np.array([np.nan, 0.0, 0.0]), q)                   # non-finite: rejected
        elif k % 61 == 11:
            pose = (t, p, np.zeros(4))                                    # zero quaternion: rejected
        elif k % 67 == 13:
            pose = (t - 0.5, p, q)                                        # older than the last: rejected
        elif k % 71 == 17:
            pose = (t, p.tolist(), tuple(q.tolist()))                     # lists: converted
        elif k % 73 == 19:
            pose = (t, p[:2], q)                                          # wrong length: rejected
        assert ref.update_pose(*pose) == fast.update_pose(*pose), k
        if k % 4 == 0:
            thrust = np.array([0.5 * math.sin(t), 0.2, 39.6 + math.cos(3 * t)])
            rate = np.array([0.1 * math.cos(t), -0.2 * math.sin(2 * t), 0.05])
            command = (t, thrust, rate) if k % 97 else (t, [float("inf"), 0.0, 0.0], rate)
            assert ref.record_command(*command) == fast.record_command(*command), k
            if ref.initialized:
                _same_state(ref.predict(t), fast.predict(t))
                _same_state(ref.raw_estimate(), fast.raw_estimate())
                _same_state(ref.estimate(t - 0.003), fast.estimate(t - 0.003))
        assert ref.initialized == fast.initialized
        assert ref.estimate_time_s == fast.estimate_time_s
        assert ref.is_stale(t + 0.05) == fast.is_stale(t + 0.05)
    assert (ref.rejected_poses, ref.rejected_commands) == (fast.rejected_poses, fast.rejected_commands)
    assert ref.rejected_poses >= 30 and ref.rejected_commands >= 1
    # an out-of-order command is rejected by both
    assert ref.record_command(0.0, [0, 0, 1], [0, 0, 0]) == fast.record_command(0.0, [0, 0, 1], [0, 0, 0]) is False
    ref.reset()
    fast.reset()
    assert not fast.initialized and fast.estimate_time_s is None


def test_simulator_records_the_same_with_either_observer(monkeypatch):
    from omni_harness import runner

    config = runner.SimConfig(scenario="figure8", profile="paper", duration_s=2.0)
    fast = runner.run(config).record
    monkeypatch.setattr(obs, "make_observer", lambda params, m, g: ReferenceLuenbergerObserver(params, m, g))
    ref = runner.run(config).record
    for key in ref:
        assert np.array_equal(ref[key], fast[key]), key


def test_batched_pose_updates_equal_one_by_one_updates():
    """update_poses (the runner's batch per offboard step) = update_pose row by row, rejections included."""
    _, one = _pair(prediction_horizon_s=0.029)
    _, batch = _pair(prediction_horizon_s=0.029)
    rng = np.random.default_rng(9)
    for obs_ in (one, batch):
        obs_.record_command(0.0, [0.0, 0.0, 39.6], [0.1, 0.0, 0.0])
    t = 0.0
    for block in range(60):
        rows = []
        for _ in range(int(rng.integers(0, 6))):
            t += 0.005
            q = rng.standard_normal(4)
            q /= np.linalg.norm(q)
            rows.append([t, *(0.01 * rng.standard_normal(3)), *q])
        if block % 7 == 3 and rows:
            rows[0][1] = np.nan                      # rejected: not finite
        if block % 11 == 5 and len(rows) > 1:
            rows[1][4:8] = [0.0, 0.0, 0.0, 0.0]     # rejected: zero quaternion
        if block % 13 == 6 and len(rows) > 2:
            rows[2][0] = rows[0][0] - 0.001          # rejected: older than the last
        rows = np.array(rows, dtype=float).reshape(-1, 8)
        used = sum(one.update_pose(float(r[0]), r[1:4].copy(), r[4:8].copy()) for r in rows)
        assert batch.update_poses(rows) == used
        assert one.rejected_poses == batch.rejected_poses
        assert one.initialized == batch.initialized
        if one.initialized:
            _same_state(one.predict(t), batch.predict(t))
        for obs_ in (one, batch):
            obs_.record_command(t, [0.1 * block, 0.0, 39.6], [0.0, 0.05, 0.0])
    assert one.rejected_poses >= 10


STREAM_SCRIPT = (
    "import math, numpy as np\n"
    "from omni_mocap_bridge import observer as obs\n"
    "o = obs.LuenbergerObserver(obs.ObserverParams(prediction_horizon_s=0.029), 4.04, 9.81)\n"
    "out = []\n"
    "for k in range(200):\n"
    "    t = 0.005 * k\n"
    "    a = 0.7 * math.sin(0.9 * t)\n"
    "    o.update_pose(t, np.array([0.3 * t, math.sin(t), 1.0 + 0.1 * t * t]),\n"
    "                  np.array([math.cos(a / 2), 0.0, math.sin(a / 2), 0.0]))\n"
    "    if k % 4 == 0:\n"
    "        o.record_command(t, [0.1, -0.2, 39.6 + k * 0.01], [0.2, 0.1, -0.3])\n"
    "        s = o.predict(t)\n"
    "        out += s.position_m.tolist() + s.quaternion.tolist() + s.angular_velocity_rad_s.tolist()\n"
    "print(type(obs._k_update).__name__)\n"
    "print(repr(out))\n"
)


def _stream(env_extra: dict) -> tuple[str, list[float]]:
    kind, values, _ = printed_floats(STREAM_SCRIPT, env_extra, timeout_s=120.0)
    return kind, values


def test_one_source_uncompiled_equals_compiled_bit_for_bit():
    compiled_kind, compiled = _stream({})
    python_kind, python = _stream({"OMNI_SIM_NO_NUMBA": "1"})
    assert compiled_kind == "CPUDispatcher" and python_kind == "function"
    assert len(python) == 50 * 10 and python == compiled
