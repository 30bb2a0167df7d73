"""Seed 003 (Lee et al.): geometric tracking control in the presence of rotor dynamics.

The rotational law runs in the onboard loop in place of eq. 68 of seed 000:

* errors on SO(3): ``e_R = 1/2 (R_d^T R - R^T R_d)^v``, ``e_w = w - R^T R_d w_d``;
* eq. 10: ``M_d = -k_R e_R - k_w e_w + w x J w - J([w]^ R^T R_d w_d - R^T R_d w_d')``;
* eq. 11: ``M_cmd = M_d + alpha dM_d/dt``, which cancels a first-order rotor lag of time
  constant ``alpha`` (the TD model, eq. 2/5).  ``rotor_compensation: off`` is ``alpha = 0``,
  seed 003's "conventional" controller.

The derivative is causal: a finite difference of successive ``M_d`` through a first-order
low-pass (omni_model.geometric_law.FilteredDerivative), as seed 003 §V does ("finite difference
approximation").  The translational law (eq. 8-9) is in omni_position_ctrl/geometric.py; both
take :class:`GeometricGains` and the compensation from omni_model.geometric_law.
"""

from __future__ import annotations

import numpy as np

from omni_model.geometric_law import GeometricGains, RotorLagCompensation
from omni_model.rotation import hat, quat_to_matrix, vee


class GeometricAttitudeController(RotorLagCompensation):
    """Seed 003 eq. 10-11 (moment law); :meth:`moment` returns ``M_cmd`` in body axes (N m)."""

    def __init__(self, inertia: np.ndarray, gains: GeometricGains | None = None) -> None:
        super().__init__(gains)
        self.inertia = np.asarray(inertia, dtype=float)
        self.e_R = np.zeros(3)
        self.e_omega = np.zeros(3)
        self.last_moment_desired = np.zeros(3)

    def moment(self, q: np.ndarray, omega: np.ndarray, q_des: np.ndarray, omega_des: np.ndarray,
               omega_dot_des: np.ndarray, dt: float) -> np.ndarray:
        """Eq. 10-11 for attitude ``q``, body rate ``omega`` and the reference (q_des, w_d, w_d')."""
        g = self._gains
        r = quat_to_matrix(q)
        r_d = quat_to_matrix(q_des)
        rt_rd = r.T @ r_d
        self.e_R = 0.5 * vee(rt_rd.T - rt_rd)  # (R_d^T R - R^T R_d)^v / 2
        omega = np.asarray(omega, dtype=float)
        w_d_body = rt_rd @ omega_des
        self.e_omega = omega - w_d_body
        j = self.inertia
        m_d = (
            -g.k_R * self.e_R
            - g.k_omega * self.e_omega
            + np.cross(omega, j @ omega)
            - j @ (hat(omega) @ w_d_body - rt_rd @ omega_dot_des)
        )
        self.last_moment_desired = m_d
        return self.compensate(m_d, dt)
