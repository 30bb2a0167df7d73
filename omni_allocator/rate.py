"""Angular velocity control, seed 000 eq. 68: feedback linearisation to a first-order response.

``t_cmd = J (omega_cmd - omega) / tau_omega + omega x (J omega + sum_i J_rot h_i Omega_i n_i)``.
The rotors' angular momentum is that of omni_model (``h_i`` the handedness, ``Omega_i`` the
signed rotor speed).  This runs in the onboard 500 Hz loop, so it is written with plain
floats: numpy's per-call overhead on 3-vectors costs more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omni_model.params import spec, validate
from omni_model.vehicle import Vehicle


@dataclass(frozen=True)
class RateGains:
    """Angular velocity controller tuning (Table IV)."""

    tau_omega_s: float = spec("angular velocity control time constant tau_omega (eq. 68)", "s", 0.0, 10.0,
                              exclusive_minimum=True, default=0.044)
    rotor_momentum: bool = spec("include the rotors' angular momentum in the gyroscopic term of eq. 68", "",
                                default=True)

    def __post_init__(self) -> None:
        validate(self, "rate_loop.")

    def proportional(self) -> float:
        """1/tau_omega (1/s) of eq. 68."""
        return 1.0 / self.tau_omega_s


class AngularVelocityController:
    """Eq. 68; :meth:`torque` returns the commanded body torque (N m)."""

    def __init__(self, vehicle: Vehicle, gains: RateGains | None = None) -> None:
        self.vehicle = vehicle
        jxx, jyy, jzz = (float(v) for v in vehicle.body.inertia_diag_kg_m2)
        self._j = (jxx, jyy, jzz)
        # Columns J_rot h_i n_i: the rotors' angular momentum is this 3xN map times Omega.
        self._momentum_map = np.ascontiguousarray(
            vehicle.rotor.inertia_kg_m2 * (vehicle.geometry.normals.T * vehicle.geometry.handedness)
        )
        self.set_gains(gains or RateGains())

    @property
    def gains(self) -> RateGains:
        return self._gains

    def set_gains(self, gains: RateGains) -> None:
        self._gains = gains
        self.k = gains.proportional()

    def reset(self) -> None:
        """Stateless; present for a uniform controller interface."""

    def rotor_momentum(self, rotor_speed: np.ndarray) -> tuple[float, float, float]:
        """sum_i J_rot h_i Omega_i n_i (kg m^2/s, body)."""
        h = self._momentum_map @ rotor_speed
        return float(h[0]), float(h[1]), float(h[2])

    def torque(self, omega_cmd, omega, rotor_speed=None) -> np.ndarray:
        """Eq. 68 for body rates ``omega_cmd``, ``omega`` (rad/s) and signed rotor speeds (rad/s)."""
        cx, cy, cz = float(omega_cmd[0]), float(omega_cmd[1]), float(omega_cmd[2])
        wx, wy, wz = float(omega[0]), float(omega[1]), float(omega[2])
        jxx, jyy, jzz = self._j
        k = self.k
        # Angular momentum of body plus rotors.
        lx, ly, lz = jxx * wx, jyy * wy, jzz * wz
        if rotor_speed is not None and self._gains.rotor_momentum:
            hx, hy, hz = self.rotor_momentum(rotor_speed)
            lx += hx
            ly += hy
            lz += hz
        tx = k * jxx * (cx - wx) + (wy * lz - wz * ly)
        ty = k * jyy * (cy - wy) + (wz * lx - wx * lz)
        tz = k * jzz * (cz - wz) + (wx * ly - wy * lx)
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            raise ValueError(f"AngularVelocityController.torque: non-finite input omega_cmd={omega_cmd}, omega={omega}")
        return np.array([tx, ty, tz])
