"""Seed 003 (Lee et al.): what the geometric force law (eq. 8-9, offboard) and moment law (eq. 10-11,
onboard) share: the gains with the stability conditions of eq. 12 and 21, and the rotor-lag
compensation ``x + alpha dx/dt`` through a causal filtered derivative (seed 003 §V: "finite
difference approximation").

The laws themselves are in omni_position_ctrl/geometric.py (force) and omni_allocator/geometric.py
(moment); both take these from here, so neither controller package imports the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omni_model.params import spec, validate


@dataclass(frozen=True)
class GeometricGains:
    """Seed 003 §V gains; ``c1``/``c2`` are the design constants of the stability proof (eq. 12, 21)."""

    k_p: float = spec("position gain k_p (eq. 8)", "N/m", 0.0, 1e4, exclusive_minimum=True, default=3.0)
    k_v: float = spec("velocity gain k_v (eq. 8)", "N s/m", 0.0, 1e4, exclusive_minimum=True, default=1.0)
    k_R: float = spec("attitude gain k_R (eq. 10)", "N m", 0.0, 1e4, exclusive_minimum=True, default=1.0)
    k_omega: float = spec("angular velocity gain k_omega (eq. 10)", "N m s", 0.0, 1e4,
                          exclusive_minimum=True, default=1.0)
    alpha_s: float = spec("rotor (thrust) time constant alpha compensated by eq. 9/11", "s", 0.0, 10.0,
                          default=0.1)
    rotor_compensation: bool = spec("add alpha dF_d/dt and alpha dM_d/dt (eq. 9, 11); off = seed 003's "
                                    "conventional controller (alpha = 0)", "", default=True)
    derivative_filter_s: float = spec("time constant of the low-pass on the finite-difference derivatives", "s",
                                      0.0, 1.0, default=0.01)
    c1: float = spec("design constant c_1 of eq. 12-13", "", 0.0, 1e4, exclusive_minimum=True, default=0.1)
    c2: float = spec("design constant c_2 of eq. 21-22", "", 0.0, 1e4, exclusive_minimum=True, default=0.05)

    def __post_init__(self) -> None:
        validate(self, "geometric.")

    @property
    def effective_alpha_s(self) -> float:
        """alpha actually applied: 0 when rotor compensation is off."""
        return self.alpha_s if self.rotor_compensation else 0.0


def check_gain_conditions(gains: GeometricGains, mass_kg: float, inertia: np.ndarray) -> list[str]:
    """The inequalities of eq. 12 and eq. 21 that the gains violate, as readable strings ([] if none)."""
    problems: list[str] = []
    k_p, k_v, k_r, k_w, c1, c2 = gains.k_p, gains.k_v, gains.k_R, gains.k_omega, gains.c1, gains.c2
    if not k_v > c1 + 0.25:
        problems.append(f"eq. 12: k_v > c1 + 1/4 violated (k_v = {k_v:g}, c1 + 1/4 = {c1 + 0.25:g})")
    else:
        bound = (c1 * k_v**2 + 2.0 * c1 * k_v - c1**2) / (mass_kg * (4.0 * (k_v - c1) - 1.0))
        if not k_p > bound:
            problems.append(
                f"eq. 12: k_p > (c1 k_v^2 + 2 c1 k_v - c1^2) / (m (4 (k_v - c1) - 1)) violated "
                f"(k_p = {k_p:g}, bound = {bound:g}, m = {mass_kg:g} kg, c1 = {c1:g})"
            )
    lambda_min = float(np.min(np.linalg.eigvalsh(np.asarray(inertia, dtype=float))))
    if not k_w > c2 + 0.25:
        problems.append(f"eq. 21: k_omega > c2 + 1/4 violated (k_omega = {k_w:g}, c2 + 1/4 = {c2 + 0.25:g})")
    else:
        bound = c2 * k_w**2 / (lambda_min * (4.0 * (k_w - c2) - 1.0))
        if not k_r > bound:
            problems.append(
                f"eq. 21: k_R > c2 k_omega^2 / (lambda_min(J) (4 (k_omega - c2) - 1)) violated "
                f"(k_R = {k_r:g}, bound = {bound:g}, lambda_min(J) = {lambda_min:g} kg m^2, c2 = {c2:g})"
            )
    return problems


class FilteredDerivative:
    """Causal derivative: finite difference through a first-order low-pass of time constant ``tau_s``.

    The first call returns zero (no history); ``tau_s = 0`` is the raw finite difference.
    """

    def __init__(self, size: int, tau_s: float) -> None:
        if not (math.isfinite(tau_s) and tau_s >= 0.0):
            raise ValueError(f"FilteredDerivative: tau_s = {tau_s!r} s is outside the allowed range [0, inf) s")
        self.tau_s = float(tau_s)
        self._previous: np.ndarray | None = None
        self._value = np.zeros(size)

    def reset(self) -> None:
        self._previous = None
        self._value[:] = 0.0

    @property
    def value(self) -> np.ndarray:
        return self._value

    def update(self, x: np.ndarray, dt: float) -> np.ndarray:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"FilteredDerivative: dt = {dt!r} s is outside the allowed range (0, inf) s")
        x = np.asarray(x, dtype=float)
        if self._previous is not None:
            raw = (x - self._previous) / dt
            # Exact discretisation of the first-order low-pass for a held input.
            blend = 1.0 - math.exp(-dt / self.tau_s) if self.tau_s > 0.0 else 1.0
            self._value = self._value + blend * (raw - self._value)
        self._previous = x.copy()
        return self._value


class RotorLagCompensation:
    """What the force law (eq. 9) and the moment law (eq. 11) share: their gains and ``x + alpha dx/dt``.

    Both add ``alpha`` times the causal derivative of their desired value to cancel a
    first-order rotor lag of time constant ``alpha``; both are PD laws without an integral.
    """

    def __init__(self, gains: GeometricGains | None = None) -> None:
        self._gains = gains or GeometricGains()
        self._derivative = FilteredDerivative(3, self._gains.derivative_filter_s)

    @property
    def gains(self) -> GeometricGains:
        return self._gains

    def set_gains(self, gains: GeometricGains) -> None:
        self._gains = gains
        self._derivative.tau_s = gains.derivative_filter_s

    def reset(self) -> None:
        self._derivative.reset()

    def saturation_feedback(self, saturated: bool) -> None:
        """No integral term in seed 003's PD laws: nothing to freeze."""

    def compensate(self, desired: np.ndarray, dt: float) -> np.ndarray:
        """Eq. 9 / 11: ``desired + alpha d(desired)/dt`` (alpha = 0 with rotor compensation off)."""
        rate = self._derivative.update(desired, dt)
        return desired + self._gains.effective_alpha_s * rate
