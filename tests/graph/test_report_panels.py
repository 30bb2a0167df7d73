"""The report's attitude panel is a rotation in rad, per body axis (not a quaternion's vector part)."""

from __future__ import annotations

import numpy as np
import pytest

from omni_bringup.report import attitude_error_rotation_vectors
from omni_model.rotation import quat_from_axis_angle, quat_multiply, random_quaternion


@pytest.mark.parametrize("angle", [1e-3, 0.3, 2.5, np.pi - 1e-6])
def test_attitude_error_is_the_rotation_vector_from_flown_to_reference_in_body_axes(angle):
    rng = np.random.default_rng(4)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    flown = np.array([random_quaternion(rng) for _ in range(5)])
    reference = np.array([quat_multiply(q, quat_from_axis_angle(axis, angle)) for q in flown])  # body-axis turn
    vectors = attitude_error_rotation_vectors(reference, flown)
    assert np.allclose(vectors, angle * axis, atol=1e-9)  # rad; the vector part would read sin(angle/2)
