"""The integral term of the offboard controllers, with the anti-windup both of them use.

Position control (seed 000 eq. 57-60) and attitude control (eq. 65-67) each integrate an
error; two measures keep that integral from winding up while the vehicle cannot follow:

* it is frozen while the allocator reports saturation (the command was scaled, §V-G), and
* it is clamped per axis so that its contribution ``k_i * integral`` stays within a limit
  (a bounded authority: a long disturbance cannot store an unbounded correction).
"""

from __future__ import annotations

import numpy as np


class ClampedIntegral:
    """``integral += error * dt`` per axis, frozen while saturated, ``|k_i * integral| <= limit``."""

    def __init__(self, size: int = 3) -> None:
        self._value = np.zeros(size)
        self._bound = np.inf
        self._frozen = False

    @property
    def value(self) -> np.ndarray:
        """A copy of the integral (error unit times s)."""
        return self._value.copy()

    def set_limit(self, k_i: float, limit: float) -> None:
        """Bound the integral to ``limit / k_i`` per axis; a limit or gain <= 0 disables the term (zero)."""
        self._bound = limit / k_i if k_i > 0.0 and limit > 0.0 else 0.0
        self._clamp()

    def freeze(self, saturated: bool) -> None:
        """The allocator's saturation report of the last command: integrate only while it is False."""
        self._frozen = bool(saturated)

    def reset(self) -> None:
        self._value[:] = 0.0
        self._frozen = False

    def integrate(self, error: np.ndarray, dt: float) -> np.ndarray:
        """Add ``error * dt`` unless frozen, clamp, and return the integral (not a copy: read only)."""
        if not self._frozen:
            self._value += error * dt
            self._clamp()
        return self._value

    def _clamp(self) -> None:
        if self._bound == 0.0:
            self._value[:] = 0.0
        else:
            np.clip(self._value, -self._bound, self._bound, out=self._value)
