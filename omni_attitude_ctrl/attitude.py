"""Attitude control, seed 000 eq. 61-67: quaternion P+I law with feed-forward of the reference rate.

``q_err = q_des (x)_paper q^-1`` (eq. 61) is ``q^-1 (x) q_des`` in the stack's Hamilton
convention (:func:`omni_model.rotation.attitude_error`): the rotation from the current to
the desired body frame, in body axes.  Multiplying its vector part by ``sgn(q_err,0)``
(eq. 63) picks the nearer of the two equilibria ``q_err = (+-1, 0, 0, 0)``, so the vehicle
never turns the long way round (unwinding).  ``R(q_err)^-1 omega_des`` (eq. 65) is the
reference rate expressed in the current body frame: ``quat_to_matrix(q_err) @ omega_des``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omni_model.integral import ClampedIntegral
from omni_model.loop_rates import OFFBOARD_PERIOD_S, check_dt
from omni_model.params import ParameterError, spec, validate
from omni_model.rotation import quat_to_matrix
from omni_model.state import Reference

# Table IV's tau_omega, the time constant of the angular-velocity loop (eq. 68) this law commands: the
# bound of the cascade's time-scale separation (AttitudeGains).  The rate loop runs in another process.
RATE_TIME_CONSTANT_S = 0.044


@dataclass(frozen=True)
class AttitudeGains:
    """Attitude controller tuning (Table IV) and its anti-windup limit."""

    tau_att_s: float = spec("attitude control time constant tau_att (eq. 63-64); at least 5 periods of the "
                            "50 Hz offboard loop that runs it (measured, hover-attitudes profile paper: 0.08 s "
                            "-> 14 cm, 0.07 s diverges)", "s", 5 * OFFBOARD_PERIOD_S, 100.0, default=0.39)
    tau_att_i_s: float = spec("attitude control integral time constant tau_att,i (eq. 66-67); at least 5 "
                              "periods of the 50 Hz offboard loop (1e-6 s flew a hover into 10.7 m of error)",
                              "s", 5 * OFFBOARD_PERIOD_S, 1e6, default=1.5)
    integral_limit_rad_s: float = spec(
        "largest angular velocity the integral term may contribute per axis (clamp against wind-up); 0 disables it",
        "rad/s", 0.0, 100.0, default=0.5)

    def __post_init__(self) -> None:
        validate(self, "attitude_controller.")
        k_p = self.pi()[0]
        if k_p > 1.0 / RATE_TIME_CONSTANT_S:
            # The cascade's time-scale separation: the attitude loop commands the angular-velocity loop
            # (eq. 68, first order with tau_omega) and must stay slower than it.  Measured on
            # hover-attitudes, profile paper: k_p 21-23 /s hold 6-7 mm, 26.3 /s 14 cm, 26.7 /s diverges.
            raise ParameterError(
                f"attitude_controller: k_att,p = 2/tau_att_s + 2/tau_att_i_s = {k_p:.4g} 1/s (tau_att_s = "
                f"{self.tau_att_s:g} s, tau_att_i_s = {self.tau_att_i_s:g} s) exceeds the angular-velocity loop's "
                f"bandwidth 1/tau_omega = {1.0 / RATE_TIME_CONSTANT_S:.4g} 1/s (Table IV): the cascade needs the "
                f"attitude loop slower than the loop it commands"
            )

    def pi(self) -> tuple[float, float]:
        """Eq. 66-67: (k_att,p [1/s], k_att,i [1/s^2])."""
        k_p = 2.0 / self.tau_att_s + 2.0 / self.tau_att_i_s
        k_i = 2.0 / (self.tau_att_s * self.tau_att_i_s)
        return k_p, k_i


def shortest_error_vector(q_err: np.ndarray) -> np.ndarray:
    """``sgn(q_err,0) q~_err`` of eq. 63/65 (sgn(0) := +1): points along the shorter rotation."""
    return q_err[1:] if q_err[0] >= 0.0 else -q_err[1:]


class AttitudeController:
    """Eq. 65; ``update`` returns the commanded body angular velocity (rad/s)."""

    def __init__(self, gains: AttitudeGains | None = None) -> None:
        self._integral = ClampedIntegral(3)  # int sgn(q0) q~ dt, s (body axes)
        self.set_gains(gains or AttitudeGains())
        self.last_error = np.array([1.0, 0.0, 0.0, 0.0])  # q_err of the last update (w, x, y, z)

    @property
    def gains(self) -> AttitudeGains:
        return self._gains

    def set_gains(self, gains: AttitudeGains) -> None:
        """Replace the gains; eq. 66-67 are evaluated here, at once."""
        self._gains = gains
        self.k_p, self.k_i = gains.pi()
        self._integral.set_limit(self.k_i, gains.integral_limit_rad_s)

    def reset(self) -> None:
        self._integral.reset()

    def saturation_feedback(self, saturated: bool) -> None:
        """Freeze the integral while the allocator reports saturation (anti-windup)."""
        self._integral.freeze(saturated)

    @property
    def integral(self) -> np.ndarray:
        return self._integral.value

    def update(self, q: np.ndarray, ref: Reference, dt: float) -> np.ndarray:
        """Eq. 65 for the attitude ``q`` (w, x, y, z body -> world) and the reference ``ref``."""
        dt = check_dt(dt, "AttitudeController.update")
        q = np.asarray(q, dtype=float)
        q_des = ref.quaternion
        # Eq. 61 in Hamilton form: q^-1 (x) q_des.
        w0, x0, y0, z0 = q[0], -q[1], -q[2], -q[3]
        w1, x1, y1, z1 = q_des
        q_err = np.array(
            [
                w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
                w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
                w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
            ]
        )
        self.last_error = q_err
        e = shortest_error_vector(q_err)
        integral = self._integral.integrate(e, dt)  # frozen while the allocator saturates
        feed_forward = quat_to_matrix(q_err) @ ref.angular_velocity_rad_s  # R(q_err)^-1 omega_des
        return self.k_p * e + self.k_i * integral + feed_forward
