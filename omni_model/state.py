"""Plain state records shared by the cores: the vehicle state and a reference.

Frames and units: position/velocity/acceleration in the world frame (z up, m,
m/s, m/s^2); ``quaternion`` (w, x, y, z) body -> world; angular velocity and
acceleration in the body frame (rad/s, rad/s^2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from omni_model.rotation import IDENTITY_QUAT


def _vec3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class RigidBodyState:
    """Kinematic state of the vehicle (what an observer estimates)."""

    position_m: np.ndarray = field(default_factory=_vec3)
    velocity_m_s: np.ndarray = field(default_factory=_vec3)
    quaternion: np.ndarray = field(default_factory=lambda: IDENTITY_QUAT.copy())
    angular_velocity_rad_s: np.ndarray = field(default_factory=_vec3)

    def copy(self) -> "RigidBodyState":
        return RigidBodyState(
            self.position_m.copy(),
            self.velocity_m_s.copy(),
            self.quaternion.copy(),
            self.angular_velocity_rad_s.copy(),
        )

    def is_finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.position_m))
            and np.all(np.isfinite(self.velocity_m_s))
            and np.all(np.isfinite(self.quaternion))
            and np.all(np.isfinite(self.angular_velocity_rad_s))
        )


@dataclass
class Reference:
    """A full-state reference at time ``time_s`` (the omni_msgs/FullState message).

    ``angular_velocity_rad_s`` is the nominal body rate that satisfies eq. 50 for
    the reference attitude; ``angular_acceleration_rad_s2`` its derivative.
    """

    time_s: float = 0.0
    position_m: np.ndarray = field(default_factory=_vec3)
    velocity_m_s: np.ndarray = field(default_factory=_vec3)
    acceleration_m_s2: np.ndarray = field(default_factory=_vec3)
    quaternion: np.ndarray = field(default_factory=lambda: IDENTITY_QUAT.copy())
    angular_velocity_rad_s: np.ndarray = field(default_factory=_vec3)
    angular_acceleration_rad_s2: np.ndarray = field(default_factory=_vec3)

    def is_finite(self) -> bool:
        return bool(
            all(
                np.all(np.isfinite(v))
                for v in (
                    self.position_m,
                    self.velocity_m_s,
                    self.acceleration_m_s2,
                    self.quaternion,
                    self.angular_velocity_rad_s,
                    self.angular_acceleration_rad_s2,
                )
            )
            and np.isfinite(self.time_s)
        )
