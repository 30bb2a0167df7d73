"""The controllers' reference between two 50 Hz setpoints (omni_model.reference_buffer.ReferenceBuffer).

The controllers want the reference at a state's stamp, 29-39 ms after an offboard tick, i.e.
between two setpoints.  It must be the scenario's own reference there (what the ROS-free runner
samples), not the earlier setpoint's acceleration held: that lagged the graph's feedforward by
10 ms on average (up to 0.056 m/s^2 on figure8, ~4 % of its RMSE).
"""

from __future__ import annotations

import numpy as np

from omni_model.reference_buffer import ReferenceBuffer
from omni_position_ctrl.trajectory import make_scenario

PERIOD_NS = 20_000_000


def _buffer(trajectory, seconds: float) -> ReferenceBuffer:
    buffer = ReferenceBuffer(keep=4096)
    for j in range(int(seconds / 0.02) + 2):
        buffer.add(j * PERIOD_NS, trajectory.sample(min(j * 0.02, trajectory.duration_s)))
    return buffer


def test_between_setpoints_the_reference_is_the_trajectory():
    trajectory = make_scenario("figure8")
    buffer = _buffer(trajectory, 12.0)
    acc, pos, vel, omega = [], [], [], []
    for t_ms in range(3, 12000, 7):  # off the 20 ms grid, every phase of it
        got = buffer.sample(t_ms * 1_000_000)
        want = trajectory.sample(t_ms * 1e-3)
        acc.append(np.linalg.norm(got.acceleration_m_s2 - want.acceleration_m_s2))
        vel.append(np.linalg.norm(got.velocity_m_s - want.velocity_m_s))
        pos.append(np.linalg.norm(got.position_m - want.position_m))
        omega.append(np.linalg.norm(got.angular_velocity_rad_s - want.angular_velocity_rad_s))
    # Held acceleration (the Taylor step): 0.011 m/s^2 RMS, 0.056 max; interpolated: 5e-4 RMS,
    # 0.012 max (where the scenario's jerk jumps, between two segments).
    assert float(np.sqrt(np.mean(np.square(acc)))) < 0.002
    assert max(acc) < 0.03
    assert max(vel) < 5e-4 and max(pos) < 1e-5 and max(omega) < 1e-4


def test_on_a_setpoint_and_past_the_newest_one():
    trajectory = make_scenario("figure8")
    buffer = _buffer(trajectory, 1.0)
    on = buffer.sample(10 * PERIOD_NS)
    np.testing.assert_allclose(on.position_m, trajectory.sample(0.2).position_m, atol=1e-12)
    # Beyond the newest setpoint (realtime, a late stream): the newest one advanced, no jump.
    newest = 51 * PERIOD_NS
    ahead = buffer.sample(newest + 5_000_000)
    ref = trajectory.sample(51 * 0.02)
    expected = ref.position_m + 0.005 * ref.velocity_m_s + 0.5 * 0.005 ** 2 * ref.acceleration_m_s2
    np.testing.assert_allclose(ahead.position_m, expected, atol=1e-12)
    # Far beyond (a gap in the stream): held, not extrapolated.
    held = buffer.sample(newest + 500_000_000)
    np.testing.assert_allclose(held.position_m, ref.position_m, atol=1e-12)


def test_offer_reference_keeps_in_order_samples_refuses_a_future_one_with_its_reason_and_a_duplicate_silently():
    from omni_model.input_guard import StampGate
    from omni_model.reference_buffer import offer_reference

    trajectory = make_scenario("hover")
    ref = trajectory.sample(0.0)
    gate, buffer = StampGate(0.05, 1.0), ReferenceBuffer()
    now = 1_000_000_000
    assert offer_reference(gate, buffer, now, ref, now) == (True, None)
    assert offer_reference(gate, buffer, now, ref, now) == (False, None)   # the trajectory's held end again
    accepted, why = offer_reference(gate, buffer, now + 200_000_000, ref, now)  # 0.2 s ahead of the clock
    assert (accepted, why) == (False, "stamp 0.2 s ahead of the clock (> 0.05 s)")
    assert buffer.covers(now) and not buffer.covers(now + 200_000_000)
    assert offer_reference(gate, buffer, now + PERIOD_NS, ref, now + PERIOD_NS) == (True, None)
    assert buffer.covers(now + PERIOD_NS)
