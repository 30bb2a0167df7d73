"""Rotations: the one place where the stack's quaternion convention is fixed.

Convention used by every core:

* A quaternion is a numpy array ``(w, x, y, z)``, scalar first, unit norm,
  multiplied with the Hamilton product, describing the attitude
  **body -> world**: ``v_world = R_bw @ v_body`` with ``R_bw = quat_to_matrix(q)``.
* The paper (seed 000) writes the same quaternion as ``q = (q0, q~)`` but its
  product (eq. 51) is the reversed (Shuster) product, ``q (x)_paper r =
  r (x)_hamilton q``, and its ``R(q)`` (eq. 55) maps world vectors into the body
  frame: ``R(q) = R_bw.T``.  Hence eq. 50 ``q' = 1/2 [0, w] (x)_paper q`` is the
  familiar ``q' = 1/2 q (x) [0, w]`` with ``w`` in the body frame, and the
  attitude error eq. 61 ``q_err = q_des (x)_paper q^-1`` is
  ``q^-1 (x) q_des``: the rotation from the current to the desired body frame,
  expressed in the body frame.
* ROS messages carry ``(x, y, z, w)``; convert with :func:`quat_to_ros` and
  :func:`quat_from_ros` at node boundaries only.
"""

from __future__ import annotations

import numpy as np

IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric cross-product matrix ``[v]x`` (eq. 52, Lee's wedge)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` for a skew-symmetric matrix."""
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def quat_multiply(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product ``q (x) r`` of (w, x, y, z) quaternions."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = r
    return np.array(
        [
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
            w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion, ``q^-1 = (q0, -q~)``."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion along ``q``; raises ValueError for a zero or non-finite input."""
    q = np.asarray(q, dtype=float)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"quaternion {q!r} cannot be normalised (norm {norm})")
    return q / norm


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix body -> world of a unit quaternion (equals eq. 55's R(q) transposed)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix body -> world (Shepperd's method)."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = quat_normalize(q)
    return q if q[0] >= 0 else -q


def quat_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Quaternion of a rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        return IDENTITY_QUAT.copy()
    half = 0.5 * angle_rad
    return np.concatenate(([np.cos(half)], np.sin(half) * axis / norm))


def quat_exp(rotation_vector: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``theta * axis`` (exponential map)."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-12:
        return quat_normalize(np.concatenate(([1.0], 0.5 * np.asarray(rotation_vector, dtype=float))))
    return quat_from_axis_angle(rotation_vector, angle)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector of the shortest rotation represented by ``q`` (angle <= pi)."""
    q = q if q[0] >= 0 else -q
    vector_norm = float(np.linalg.norm(q[1:]))
    if vector_norm < 1e-12:
        return 2.0 * q[1:]
    angle = 2.0 * np.arctan2(vector_norm, q[0])
    return angle * q[1:] / vector_norm


def quat_integrate(q: np.ndarray, omega_body: np.ndarray, dt: float) -> np.ndarray:
    """Advance eq. 50 by ``dt`` with constant body rate (exact exponential step), kept unit."""
    return quat_normalize(quat_multiply(q, quat_exp(np.asarray(omega_body) * dt)))


def quat_rotate(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """Rotate a body-frame vector into the world frame."""
    return quat_to_matrix(q) @ v_body


def attitude_error(q_des: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Eq. 61: ``q_err = q_des (x)_paper q^-1``, i.e. Hamilton ``q^-1 (x) q_des``.

    The rotation taking the current body frame to the desired one, in body axes.
    """
    return quat_multiply(quat_conjugate(q), q_des)


def rotation_angle(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle in [0, pi] of the shortest rotation between two attitudes.

    ``2 atan2(|vec(q_a^-1 (x) q_b)|, |scalar|)``: accurate to rounding at every angle.  The
    textbook ``2 arccos(|q_a . q_b|)`` cannot resolve angles below about 4e-8 rad (arccos
    of 1 - eps), so two attitudes one ulp apart would read as 4e-8 rad apart.
    """
    q_err = quat_multiply(quat_conjugate(q_a), q_b)
    return 2.0 * float(np.arctan2(np.linalg.norm(q_err[1:]), abs(q_err[0])))


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed random attitude (Shoemake's method)."""
    u1, u2, u3 = rng.random(3)
    q = np.array(
        [
            np.sqrt(u1) * np.cos(2 * np.pi * u3),
            np.sqrt(1 - u1) * np.sin(2 * np.pi * u2),
            np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
            np.sqrt(u1) * np.sin(2 * np.pi * u3),
        ]
    )
    return q if q[0] >= 0 else -q


def quat_to_ros(q: np.ndarray) -> tuple[float, float, float, float]:
    """Core (w, x, y, z) -> ROS (x, y, z, w)."""
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])


def quat_from_ros(x: float, y: float, z: float, w: float) -> np.ndarray:
    """ROS (x, y, z, w) -> core (w, x, y, z), normalised."""
    return quat_normalize(np.array([w, x, y, z], dtype=float))
