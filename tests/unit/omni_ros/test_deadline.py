"""The deadline monitor (omni_ros.deadline): DEGRADED below a fraction of the rate over a window."""

from __future__ import annotations

import os

import pytest

from omni_ros.deadline import DeadlineMonitor, DeadlineParams, RealtimeParams, apply_realtime, parse_cpus
from omni_model.params import ParameterError


def _run(monitor: DeadlineMonitor, start: float, stop: float, rate_hz: float) -> float:
    t = start
    while t < stop - 1e-12:
        monitor.tick(t)
        t += 1.0 / rate_hz
    return t


def test_a_loop_at_its_rate_is_never_degraded_and_reports_that_rate():
    m = DeadlineMonitor(500.0, DeadlineParams(min_rate_fraction=0.9, window_s=0.2))
    _run(m, 0.0, 5.0, 500.0)
    assert not m.degraded and m.transitions == 0
    assert m.rate_hz == pytest.approx(500.0, abs=1.0 / 0.2)  # one tick of the window's quantisation


def test_a_loop_below_the_fraction_is_degraded_within_one_window():
    m = DeadlineMonitor(500.0, DeadlineParams(min_rate_fraction=0.9, window_s=0.2, recover_s=1.0))
    t = _run(m, 0.0, 1.0, 500.0)
    assert not m.degraded
    # 400 Hz is 0.8 of nominal: below 0.9.  Within one window of the slow-down it must say so.
    _run(m, t, t + 0.2 + 0.005, 400.0)
    assert m.degraded
    assert m.first_degraded_at - t <= 0.2 + 0.005
    assert m.rate_hz < 0.9 * 500.0


def test_just_above_the_fraction_is_not_degraded():
    m = DeadlineMonitor(500.0, DeadlineParams(min_rate_fraction=0.9, window_s=0.2))
    _run(m, 0.0, 3.0, 470.0)  # 0.94 of nominal
    assert not m.degraded


def test_a_stall_counts_as_an_empty_window_and_check_sees_it_without_a_tick():
    m = DeadlineMonitor(500.0, DeadlineParams(window_s=0.2))
    t = _run(m, 0.0, 1.0, 500.0)
    assert not m.check(t + 0.01)  # 5 of 100 ticks late: 475 Hz, above 0.9 x 500
    assert m.check(t + 0.25)      # a whole window without a tick
    assert m.rate_hz == 0.0


def test_degraded_clears_only_after_recover_s_at_rate_and_accumulates_degraded_time():
    m = DeadlineMonitor(500.0, DeadlineParams(window_s=0.2, recover_s=1.0, min_rate_fraction=0.9))
    t = _run(m, 0.0, 1.0, 500.0)
    t = _run(m, t, t + 0.5, 200.0)
    assert m.degraded
    went_bad = m.first_degraded_at
    t_back = t
    good_at = cleared_at = None
    while cleared_at is None and t < t_back + 3.0:
        m.tick(t)
        if good_at is None and m.rate_hz >= 0.9 * 500.0:
            good_at = t
        if not m.degraded:
            cleared_at = t
        t += 1.0 / 500.0
    # The window is good again once under 1/6 of it holds 200 Hz ticks (0.2 s x 5/6 after the change);
    # DEGRADED clears recover_s later, not before.
    assert good_at == pytest.approx(t_back + 0.2 * 5 / 6, abs=0.005)
    assert cleared_at == pytest.approx(good_at + 1.0, abs=0.003)
    assert m.degraded_s(t) == pytest.approx(cleared_at - went_bad, abs=1e-9)


def test_bad_parameters_are_refused_with_name_and_range():
    with pytest.raises(ParameterError, match="min_rate_fraction"):
        DeadlineParams(min_rate_fraction=1.5)
    with pytest.raises(ParameterError, match="window_s"):
        DeadlineParams(window_s=0.0)
    with pytest.raises(ParameterError, match="priority"):
        RealtimeParams(priority=120)
    with pytest.raises(ValueError, match="realtime.cpus"):
        RealtimeParams(cpus="0,x")
    with pytest.raises(ValueError, match="nominal_rate_hz"):
        DeadlineMonitor(float("nan"))
    assert parse_cpus(" 0, 1 ") == (0, 1)


def test_apply_realtime_says_what_it_did_or_why_not():
    assert apply_realtime(RealtimeParams(), "x") == ""
    cpus = sorted(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0)
    try:
        note = apply_realtime(RealtimeParams(cpus=str(cpus[0])), "x")
        assert note.startswith("x: ")
        assert ("pinned to CPU" in note and os.sched_getaffinity(0) == {cpus[0]}) or "refused" in note
    finally:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setaffinity(int(tid), before)
