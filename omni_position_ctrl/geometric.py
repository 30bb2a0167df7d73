"""Seed 003 (Lee et al.) translational law, eq. 8-9, with the interface of PositionController.

``F_d = R^T (-k_p e_p - k_v e_v + m g z_I + m v_d')`` (eq. 8, body frame, ``e_p = p - p_d``)
and ``F_cmd = F_d + alpha dF_d/dt`` (eq. 9) with a causal, filtered finite-difference
derivative.  With ``rotor_compensation`` off, ``alpha = 0`` (seed 003's conventional law).
"""

from __future__ import annotations

import math

import numpy as np

from omni_model.geometric_law import GeometricGains, RotorLagCompensation
from omni_model.loop_rates import check_dt
from omni_model.rotation import quat_to_matrix
from omni_model.state import Reference, RigidBodyState


class GeometricPositionController(RotorLagCompensation):
    """Eq. 8-9; ``update`` returns the body-frame force command (N)."""

    def __init__(self, gains: GeometricGains | None = None, mass_kg: float = 1.0, gravity_m_s2: float = 9.81) -> None:
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ValueError(f"mass_kg = {mass_kg!r} must be > 0")
        super().__init__(gains)
        self.mass_kg = float(mass_kg)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.last_force_desired = np.zeros(3)
        self.last_acceleration_world = np.zeros(3)

    def update(self, state: RigidBodyState, ref: Reference, dt: float) -> np.ndarray:
        dt = check_dt(dt, "GeometricPositionController.update")
        g = self._gains
        e_p = state.position_m - ref.position_m
        e_v = state.velocity_m_s - ref.velocity_m_s
        m = self.mass_kg
        force_world = -g.k_p * e_p - g.k_v * e_v + m * ref.acceleration_m_s2
        force_world = force_world + np.array([0.0, 0.0, m * self.gravity_m_s2])
        self.last_acceleration_world = force_world / m
        f_d = quat_to_matrix(state.quaternion).T @ force_world
        self.last_force_desired = f_d
        return self.compensate(f_d, dt)
