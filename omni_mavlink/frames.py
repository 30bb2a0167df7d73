"""Frame conversions between the stack (ROS: world ENU z-up, body FLU) and MAVLink/PX4 (NED, FRD).

The stack's world frame is z-up; its x/y axes are taken as East/North (ENU, REP 103) for the
conversion.  Body frames: FLU (x forward, y left, z up) in the stack, FRD in MAVLink.

* world vectors:  p_ned = (y, x, -z)      (T_NE, a rotation by pi about (1, 1, 0)/sqrt 2; T_NE = T_NE^-1)
* body vectors:   v_frd = (x, -y, -z)     (T_FB, a rotation by pi about x; T_FB = T_FB^-1)
* attitudes:      R_ned_frd = T_NE R_enu_flu T_FB, i.e. q_ned_frd = q_NE (x) q_enu_flu (x) q_FB

All functions are pure and work both ways (each map is its own inverse).

Thrust normalisation (SET_ATTITUDE_TARGET.thrust_body is "normalised to -1..1"): both ends divide /
multiply by one documented scale ``thrust_scale_N``; by default the largest force the vehicle can
produce along a single body axis with every rotor at its thrust limit, ``sum_i f_max |n_i . e|``
maximised over the body axes e (:func:`default_thrust_scale`).  A command beyond the scale saturates
at +-1 per component and is counted by the caller.
"""

from __future__ import annotations

import math

import numpy as np

from omni_model.rotation import quat_multiply, quat_normalize

_S = 1.0 / math.sqrt(2.0)
Q_NE = np.array([0.0, _S, _S, 0.0])  # ENU <-> NED world frame change, as a quaternion
Q_FB = np.array([0.0, 1.0, 0.0, 0.0])  # FLU <-> FRD body frame change


def enu_to_ned(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


ned_to_enu = enu_to_ned


def flu_to_frd(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


frd_to_flu = flu_to_frd


def quat_enu_flu_to_ned_frd(q) -> np.ndarray:
    """Attitude body FLU -> world ENU to body FRD -> world NED, (w, x, y, z), w >= 0."""
    out = quat_normalize(quat_multiply(quat_multiply(Q_NE, np.asarray(q, dtype=float)), Q_FB))
    return out if out[0] >= 0.0 else -out


quat_ned_frd_to_enu_flu = quat_enu_flu_to_ned_frd


def default_thrust_scale(vehicle) -> float:
    """Largest force along one body axis with all rotors at +-f_max: sum_i f_max |n_i . e|, max over e."""
    normals = np.asarray(vehicle.geometry.normals, dtype=float)
    f_max = float(vehicle.rotor.f_max_N)
    return float(max(f_max * np.abs(normals[:, k]).sum() for k in range(3)))


def normalise_thrust(thrust_frd_N, scale_N: float) -> tuple[np.ndarray, bool]:
    """thrust (N, FRD) -> thrust_body in -1..1 and whether any component saturated."""
    if not (math.isfinite(scale_N) and scale_N > 0.0):
        raise ValueError(f"thrust_scale_N = {scale_N!r} must be finite and > 0")
    raw = np.asarray(thrust_frd_N, dtype=float) / scale_N
    clipped = np.clip(raw, -1.0, 1.0)
    return clipped, bool(np.any(np.abs(raw) > 1.0))


def denormalise_thrust(thrust_body, scale_N: float) -> np.ndarray:
    """thrust_body in -1..1 (FRD) -> thrust in N (FRD); values beyond +-1 are clipped (a bad peer)."""
    return np.clip(np.asarray(thrust_body, dtype=float), -1.0, 1.0) * scale_N
