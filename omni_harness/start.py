"""The start of every harness flight: the vehicle in the trajectory's start state, its rotors at the
allocation of the wrench that holds it there.

One place for what the ROS-free runner, the MAVLink link flight and the fc_endpoint's simulated
vehicle each did by hand: the body force ``f0 = m R(q)^T (a_ref + g)`` (eq. 53 solved for the
thrust, no torque), allocated once (eq. 72-79) and the allocator's hysteresis forgotten again;
the rate loop starts from those rotor thrusts (``prime``), so its first tick does not see the
rotors spin up from rest.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from omni_model.rotation import quat_to_matrix
from omni_model.state import RigidBodyState


def hover_start(vehicle: Any, plant: Any, allocator: Any, onboard: Any, start: RigidBodyState,
                acceleration_m_s2: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[Any, np.ndarray, Any]:
    """(the plant state, the body force f0 in N, the allocation) of a flight starting in ``start``.

    ``acceleration_m_s2``: the reference's acceleration at the start (world frame), which f0 then
    also provides.  ``onboard`` (an OnboardRateLoop) is reset and primed with the allocated thrusts.
    """
    gravity = np.array([0.0, 0.0, vehicle.body.gravity_m_s2])
    f0 = vehicle.body.mass_kg * (quat_to_matrix(start.quaternion).T @ (np.asarray(acceleration_m_s2, dtype=float)
                                                                       + gravity))
    init = allocator.allocate(np.concatenate((f0, np.zeros(3))), np.zeros(vehicle.rotor_count), 0.0)
    allocator.reset()
    state = plant.make_state(start.position_m, start.quaternion, start.velocity_m_s, start.angular_velocity_rad_s,
                             init.rotor_speed)
    onboard.reset()
    onboard.prime(init.rotor_thrust)
    return state, f0, init
