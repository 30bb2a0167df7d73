"""The loop rates of the experimental setup (seed 000 §VI-A) and the controllers' time-step check.

One place for these numbers: the ROS topics (omni_ros.topics), the offboard controllers' gain floors
(five offboard periods, omni_position_ctrl.position / omni_attitude_ctrl.attitude) and the
closed-loop harness all take them from here.
"""

from __future__ import annotations

import math

# Hz: motor control 1 kHz (the plant's integration step), the onboard rate loop and allocation
# 500 Hz, position and attitude control offboard 50 Hz, motion capture 200 Hz; the node graph's
# own status and /clock rates.
PLANT_RATE_HZ = 1000.0
RATE_LOOP_HZ = 500.0
OFFBOARD_RATE_HZ = 50.0
MOCAP_RATE_HZ = 200.0
STATUS_RATE_HZ = 10.0
CLOCK_RATE_HZ = 100.0

PLANT_STEP_S = 1.0 / PLANT_RATE_HZ
RATE_LOOP_PERIOD_S = 1.0 / RATE_LOOP_HZ
OFFBOARD_PERIOD_S = 1.0 / OFFBOARD_RATE_HZ


def check_dt(dt: float, where: str) -> float:
    """A controller time step must be finite and in (0, 1] s."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.0 < dt <= 1.0):
        raise ValueError(f"{where}: dt = {dt!r} s is outside the allowed range (0, 1] s")
    return float(dt)
