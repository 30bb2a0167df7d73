"""The controllers' reference between two 50 Hz setpoints, sampled at any stamp.

ROS-free: the offboard controller nodes (omni_ros.offboard_node) and the rate loop's geometric
law (omni_allocator.node) keep the ``reference/setpoint`` stream here and sample it at the stamp
a state is predicted for.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from omni_model.rotation import quat_integrate
from omni_model.state import Reference

# Beyond this a setpoint is not extrapolated (the stream has a gap; hold it instead).
MAX_EXTRAPOLATION_S = 0.1


class ReferenceBuffer:
    """The last setpoints by stamp; ``sample(t)`` takes the newest one not after ``t``, advanced to ``t``
    along the segment to the next one."""

    def __init__(self, keep: int = 64) -> None:
        self._items: deque[tuple[int, Reference]] = deque(maxlen=keep)

    def add(self, stamp_ns: int, ref: Reference) -> None:
        if self._items and stamp_ns <= self._items[-1][0]:
            return  # duplicate or out of order (a republished step)
        self._items.append((stamp_ns, ref))

    def discard_after(self, stamp_ns: int) -> int:
        """Drop the setpoints stamped at or after ``stamp_ns`` (an outlier the stream went back from)."""
        dropped = 0
        while self._items and self._items[-1][0] >= stamp_ns:
            self._items.pop()
            dropped += 1
        return dropped

    def covers(self, stamp_ns: int) -> bool:
        return bool(self._items) and self._items[-1][0] >= stamp_ns

    def __len__(self) -> int:
        return len(self._items)

    def sample(self, t_ns: int) -> Reference | None:
        """The reference at ``t_ns``: between two setpoints, the constant-jerk segment through both.

        Setpoints come every 20 ms and a state's stamp lies 29-39 ms ahead of a tick, so the
        reference is nearly always wanted between two of them.  Holding the earlier one's
        acceleration (a second-order Taylor step) lags the feedforward by up to 20 ms (10 ms on
        average) against the trajectory itself, which is what the ROS-free runner flies; the
        acceleration interpolated linearly to the next setpoint (jerk = da / T) removes that lag.
        Past the newest setpoint (realtime, the stream late) the Taylor step is kept.
        """
        if not self._items:
            return None
        chosen = self._items[0]
        after = None
        for item in self._items:
            if item[0] <= t_ns:
                chosen = item
            else:
                after = item
                break
        stamp, ref = chosen
        dt = (t_ns - stamp) * 1e-9
        if dt <= 0.0 or dt > MAX_EXTRAPOLATION_S:
            return ref
        jerk = np.zeros(3)
        angular_jerk = np.zeros(3)
        if after is not None:
            span = (after[0] - stamp) * 1e-9
            if 0.0 < span <= MAX_EXTRAPOLATION_S:
                jerk = (after[1].acceleration_m_s2 - ref.acceleration_m_s2) / span
                angular_jerk = (after[1].angular_acceleration_rad_s2 - ref.angular_acceleration_rad_s2) / span
        # Mean angular velocity over [0, dt] of the segment (exact for a fixed rotation axis).
        w_mean = (ref.angular_velocity_rad_s + 0.5 * dt * ref.angular_acceleration_rad_s2
                  + dt * dt / 6.0 * angular_jerk)
        return Reference(
            time_s=t_ns * 1e-9,
            position_m=(ref.position_m + dt * ref.velocity_m_s + 0.5 * dt * dt * ref.acceleration_m_s2
                        + dt ** 3 / 6.0 * jerk),
            velocity_m_s=ref.velocity_m_s + dt * ref.acceleration_m_s2 + 0.5 * dt * dt * jerk,
            acceleration_m_s2=ref.acceleration_m_s2 + dt * jerk,
            quaternion=quat_integrate(ref.quaternion, w_mean, dt),
            angular_velocity_rad_s=(ref.angular_velocity_rad_s + dt * ref.angular_acceleration_rad_s2
                                    + 0.5 * dt * dt * angular_jerk),
            angular_acceleration_rad_s2=ref.angular_acceleration_rad_s2 + dt * angular_jerk,
        )


def offer_reference(gate: Any, buffer: ReferenceBuffer, stamp_ns: int, ref: Reference,
                    now_ns: int) -> tuple[bool, str | None]:
    """One ``reference/setpoint`` sample through its stamp gate (omni_model.input_guard.StampGate) into
    ``buffer``: (accepted, the reason to report if refused).  A duplicate stamp is refused without one
    (the trajectory republishes a held end); on a resync what the buffer kept past the run is dropped."""
    accepted = gate.offer(stamp_ns, ref, now_ns)
    if not accepted:
        return False, None if gate.last_reason == "duplicate stamp" else gate.last_reason
    if gate.resynced:
        buffer.discard_after(accepted[0][0])
    for stamp, item in accepted:
        buffer.add(stamp, item)
    return True, None
