"""The shared anti-windup integral of the position and attitude controllers (omni_model.integral)."""

import numpy as np

from omni_attitude_ctrl.attitude import AttitudeController, AttitudeGains
from omni_model.integral import ClampedIntegral
from omni_position_ctrl.position import PositionController, PositionGains


def test_integral_freezes_while_saturated_and_resumes():
    integral = ClampedIntegral(3)
    integral.set_limit(k_i=2.0, limit=10.0)
    integral.integrate(np.array([1.0, -1.0, 0.5]), 0.1)
    integral.freeze(True)
    integral.integrate(np.array([100.0, 100.0, 100.0]), 0.1)
    assert np.allclose(integral.value, [0.1, -0.1, 0.05])
    integral.freeze(False)
    integral.integrate(np.array([1.0, 1.0, 1.0]), 0.1)
    assert np.allclose(integral.value, [0.2, 0.0, 0.15])


def test_integral_contribution_is_bounded_by_the_limit_per_axis():
    integral = ClampedIntegral(3)
    integral.set_limit(k_i=4.0, limit=2.0)
    for _ in range(1000):
        integral.integrate(np.array([1.0, -3.0, 0.0]), 0.01)
    assert np.allclose(4.0 * integral.value, [2.0, -2.0, 0.0])
    # A tighter limit applies to what is stored at once.
    integral.set_limit(k_i=4.0, limit=1.0)
    assert np.allclose(4.0 * integral.value, [1.0, -1.0, 0.0])


def test_a_zero_limit_disables_the_term():
    integral = ClampedIntegral(2)
    integral.set_limit(k_i=1.0, limit=0.0)
    integral.integrate(np.array([5.0, 5.0]), 1.0)
    assert np.all(integral.value == 0.0)


def test_both_controllers_use_it_with_their_own_limits():
    position = PositionController(PositionGains(integral_limit_m_s2=0.3))
    attitude = AttitudeController(AttitudeGains(integral_limit_rad_s=0.2))
    assert position.integral.shape == attitude.integral.shape == (3,)
    position._integral.integrate(np.full(3, 1e3), 1.0)
    attitude._integral.integrate(np.full(3, 1e3), 1.0)
    assert np.allclose(position.k_i * position.integral, 0.3)
    assert np.allclose(attitude.k_i * attitude.integral, 0.2)
