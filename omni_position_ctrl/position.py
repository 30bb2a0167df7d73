"""Position control, seed 000 eq. 56-60: a PID law shaped as a second-order system plus integral.

The closed loop of eq. 57 on the position dynamics eq. 53 has the characteristic
polynomial ``s^3 + k_d s^2 + k_p s + k_i = (s^2 + 2 zeta/tau s + 1/tau^2)(s + 1/tau_i)``,
which is where the gains eq. 58-60 come from (:meth:`PositionGains.pid`, the one place).

The thrust command is returned in the BODY frame: ``f_cmd = m R(q) (...)`` with the
paper's ``R(q) = R_bw^T`` (omni_model.rotation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omni_model.integral import ClampedIntegral
from omni_model.loop_rates import OFFBOARD_PERIOD_S, check_dt
from omni_model.params import ParameterError, spec, validate
from omni_model.rotation import quat_to_matrix
from omni_model.state import Reference, RigidBodyState

# The offboard loop's period (§VI-A: position and attitude control at 50 Hz) is the floor of the
# time constants below (five periods).


@dataclass(frozen=True)
class PositionGains:
    """Position controller tuning (Table IV) and its anti-windup limit."""

    tau_pos_s: float = spec("position control time constant tau_pos (eq. 56); at least 5 periods of the "
                            "50 Hz offboard loop that runs it", "s", 5 * OFFBOARD_PERIOD_S, 100.0, default=0.325)
    tau_pos_i_s: float = spec("position control integral time constant tau_pos,i (eq. 58-60); at least 5 "
                              "periods of the 50 Hz offboard loop", "s", 5 * OFFBOARD_PERIOD_S, 1e6,
                              default=1.33)
    zeta_pos: float = spec("position control damping ratio zeta_pos (eq. 56)", "", 0.0, 10.0,
                           exclusive_minimum=True, default=1.0)
    integral_limit_m_s2: float = spec(
        "largest acceleration the integral term may contribute per axis (clamp against wind-up); 0 disables it",
        "m/s^2", 0.0, 100.0, default=2.0)

    def __post_init__(self) -> None:
        validate(self, "position_controller.")
        k_d = self.pid()[2]
        if k_d * OFFBOARD_PERIOD_S > 1.0:
            # A velocity gain above the loop's rate corrects more than the whole velocity error within one
            # 20 ms period.  Measured on figure8, profile paper: k_d 40-56 /s hold 1-2 mm, 60 /s 69 cm,
            # 67 /s 48 cm, 106 /s diverges.
            raise ParameterError(
                f"position_controller: k_pos,d = 2 zeta_pos/tau_pos_s + 1/tau_pos_i_s = {k_d:.4g} 1/s "
                f"(tau_pos_s = {self.tau_pos_s:g} s, tau_pos_i_s = {self.tau_pos_i_s:g} s, zeta_pos = "
                f"{self.zeta_pos:g}) exceeds the offboard loop's rate 1/T = {1.0 / OFFBOARD_PERIOD_S:g} 1/s "
                f"(eq. 60 sampled every {OFFBOARD_PERIOD_S * 1e3:g} ms)"
            )

    def pid(self) -> tuple[float, float, float]:
        """Eq. 58-60: (k_pos,p [1/s^2], k_pos,i [1/s^3], k_pos,d [1/s])."""
        tau, tau_i, zeta = self.tau_pos_s, self.tau_pos_i_s, self.zeta_pos
        k_p = 1.0 / tau**2 + 2.0 * zeta / (tau * tau_i)
        k_i = 1.0 / (tau**2 * tau_i)
        k_d = 2.0 * zeta / tau + 1.0 / tau_i
        return k_p, k_i, k_d


class PositionController:
    """Eq. 57 with integral anti-windup; ``update`` returns the body-frame thrust command (N)."""

    def __init__(self, gains: PositionGains | None = None, mass_kg: float = 1.0, gravity_m_s2: float = 9.81) -> None:
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ValueError(f"mass_kg = {mass_kg!r} must be > 0")
        if not (math.isfinite(gravity_m_s2) and gravity_m_s2 >= 0.0):
            raise ValueError(f"gravity_m_s2 = {gravity_m_s2!r} must be >= 0")
        self.mass_kg = float(mass_kg)
        self.gravity_m_s2 = float(gravity_m_s2)
        self._integral = ClampedIntegral(3)  # int p_err dt, m s (world frame)
        self.set_gains(gains or PositionGains())
        # Last commanded acceleration (world, m/s^2, incl. g), for observers and logs.
        self.last_acceleration_world = np.zeros(3)

    @property
    def gains(self) -> PositionGains:
        return self._gains

    def set_gains(self, gains: PositionGains) -> None:
        """Replace the gains; eq. 58-60 are evaluated here, at once."""
        self._gains = gains
        self.k_p, self.k_i, self.k_d = gains.pid()
        self._integral.set_limit(self.k_i, gains.integral_limit_m_s2)

    def reset(self) -> None:
        self._integral.reset()

    def saturation_feedback(self, saturated: bool) -> None:
        """The allocator reports whether the last command saturated: freeze the integral while it does."""
        self._integral.freeze(saturated)

    @property
    def integral(self) -> np.ndarray:
        return self._integral.value

    def update(self, state: RigidBodyState, ref: Reference, dt: float) -> np.ndarray:
        """Eq. 57: ``f_cmd = m R(q) (k_p e + k_i int e + k_d de + a_des + g)``, body frame, N."""
        dt = check_dt(dt, "PositionController.update")
        p_err = ref.position_m - state.position_m
        v_err = ref.velocity_m_s - state.velocity_m_s
        integral = self._integral.integrate(p_err, dt)  # frozen while the allocator saturates
        acc = self.k_p * p_err + self.k_i * integral + self.k_d * v_err + ref.acceleration_m_s2
        acc = acc + np.array([0.0, 0.0, self.gravity_m_s2])  # the paper's +g of eq. 57 (z up)
        self.last_acceleration_world = acc
        r_bw = quat_to_matrix(state.quaternion)
        return self.mass_kg * (r_bw.T @ acc)  # R(q) = R_bw^T: world -> body
