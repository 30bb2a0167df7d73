"""A frozen copy of the observer's former pure-Python class, the oracle its one source is checked against.

omni_mocap_bridge.observer.LuenbergerObserver runs one source, the kernels of that module (compiled,
or run by the interpreter).  Until property tests cover the same ground, the tests compare it with
this independent formulation of the same observer (tuples and per-command lists instead of flat
arrays).  Not part of the installed project.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from omni_mocap_bridge.observer import ObserverParams, _floats, _gains, _qexp, _qlog, _qmul, _qnorm
from omni_model.state import RigidBodyState


def _rotate(q: tuple, v: tuple) -> tuple:
    """R_bw(q) v for a unit quaternion."""
    q0, q1, q2, q3 = q
    x, y, z = v
    cx = 2.0 * (q2 * z - q3 * y)
    cy = 2.0 * (q3 * x - q1 * z)
    cz = 2.0 * (q1 * y - q2 * x)
    return (x + q0 * cx + q2 * cz - q3 * cy, y + q0 * cy + q3 * cx - q1 * cz, z + q0 * cz + q1 * cy - q2 * cx)


@dataclass
class _Filter:
    t: float
    p: tuple
    v: tuple
    q: tuple
    b: tuple


class ReferenceLuenbergerObserver:
    """Pose observer with latency prediction (module docstring)."""

    def __init__(self, params: ObserverParams | None = None, mass_kg: float = 1.0,
                 gravity: float | Sequence[float] = 9.81) -> None:
        self.params = params if params is not None else ObserverParams()
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ValueError(f"mass_kg = {mass_kg!r}; allowed range (0, inf) kg")
        g = np.atleast_1d(np.asarray(gravity, dtype=float))
        if g.size == 1:
            g = np.array([0.0, 0.0, -abs(float(g[0]))])
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"gravity = {gravity!r}; allowed: g in m/s^2 or a finite world vector (3,)")
        self.mass_kg = float(mass_kg)
        self._g = tuple(float(x) for x in g)
        self.rejected_poses = 0
        self.rejected_commands = 0
        self._gain_cache: dict[tuple[float, float], tuple[float, float]] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every pose and command."""
        self._filter: _Filter | None = None
        self._last_pose_time: float | None = None
        self._cmd_times: list[float] = []  # acting times, sorted
        self._cmds: list[tuple[tuple, tuple]] = []  # (thrust body N, rate body rad/s)

    @property
    def initialized(self) -> bool:
        return self._filter is not None

    @property
    def estimate_time_s(self) -> float | None:
        """Capture time of the last pose the filtered state is based on."""
        return None if self._filter is None else self._filter.t

    def is_stale(self, t_now: float) -> bool:
        """True if no pose was captured within ``stale_after_s`` before ``t_now`` (or none ever)."""
        return self._last_pose_time is None or t_now - self._last_pose_time > self.params.stale_after_s

    # ------------------------------------------------------------------ inputs
    def record_command(self, t: float, thrust_body_N: Sequence[float], omega_cmd_body: Sequence[float]) -> bool:
        """A thrust (body, N) and rate (body, rad/s) command sent at ``t``; acts from ``t + horizon``.

        Non-finite or out-of-order commands are rejected (counted in
        ``rejected_commands``); returns whether it was accepted.
        """
        try:
            f = tuple(_floats(thrust_body_N))
            w = tuple(_floats(omega_cmd_body))
            t = float(t)
            ok = len(f) == 3 and len(w) == 3 and all(map(math.isfinite, (*f, *w, t)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            self.rejected_commands += 1
            return False
        acting = t + self.params.prediction_horizon_s
        if self._cmd_times and acting < self._cmd_times[-1]:
            self.rejected_commands += 1
            return False
        self._cmd_times.append(acting)
        self._cmds.append((f, w))
        return True

    def update_pose(self, t_capture: float, position: Sequence[float], quaternion: Sequence[float]) -> bool:
        """Correct the estimate with a pose captured at ``t_capture``; returns whether it was used."""
        try:
            t = float(t_capture)
            p = _floats(position)
            q = _floats(quaternion)
            ok = len(p) == 3 and len(q) == 4 and all(map(math.isfinite, (t, *p, *q)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            self.rejected_poses += 1
            return False
        q0, q1, q2, q3 = q
        norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        if norm < 1e-9:
            self.rejected_poses += 1
            return False
        q = (q0 / norm, q1 / norm, q2 / norm, q3 / norm)
        if self._filter is None:
            self._filter = _Filter(t, tuple(p), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))
            self._last_pose_time = t
            self._prune()
            return True
        if t <= self._filter.t:
            self.rejected_poses += 1
            return False
        prior = self._propagate(self._filter, t)
        interval = t - (self._last_pose_time if self._last_pose_time is not None else prior.t)
        l1p, l2p = self._gains(self.params.position_bandwidth_rad_s, interval)
        l1q, l2q = self._gains(self.params.attitude_bandwidth_rad_s, interval)
        r = (p[0] - prior.p[0], p[1] - prior.p[1], p[2] - prior.p[2])
        new_p = (prior.p[0] + l1p * r[0], prior.p[1] + l1p * r[1], prior.p[2] + l1p * r[2])
        new_v = (prior.v[0] + l2p * r[0], prior.v[1] + l2p * r[1], prior.v[2] + l2p * r[2])
        conj = (prior.q[0], -prior.q[1], -prior.q[2], -prior.q[3])
        d = _qlog(_qmul(conj, q))
        new_q = _qnorm(_qmul(prior.q, _qexp(l1q * d[0], l1q * d[1], l1q * d[2])))
        new_b = (prior.b[0] + l2q * d[0], prior.b[1] + l2q * d[1], prior.b[2] + l2q * d[2])
        self._filter = _Filter(t, new_p, new_v, new_q, new_b)
        self._last_pose_time = t
        self._prune()
        return True

    # ------------------------------------------------------------------ outputs
    def raw_estimate(self) -> RigidBodyState:
        """The filtered state at the last pose's capture time (no propagation)."""
        return self._to_state(self._require(), self._require().t)

    def estimate(self, t: float) -> RigidBodyState:
        """The filtered state propagated with the recorded commands to ``t`` (not before the last pose)."""
        f = self._require()
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s; allowed: finite")
        state = self._propagate(f, t) if t > f.t else f
        return self._to_state(state, max(t, f.t))

    def predict(self, t_now: float) -> RigidBodyState:
        """The state at ``t_now + prediction_horizon_s`` (when a command computed now acts)."""
        return self.estimate(t_now + self.params.prediction_horizon_s)

    # ------------------------------------------------------------------ internals
    def _gains(self, bandwidth_rad_s: float, interval_s: float) -> tuple[float, float]:
        """:func:`_gains`, memoised: poses arrive at a fixed rate, so a handful of intervals recur."""
        key = (bandwidth_rad_s, interval_s)
        cache = self._gain_cache
        gains = cache.get(key)
        if gains is None:
            gains = _gains(bandwidth_rad_s, interval_s)
            if len(cache) > 256:
                cache.clear()
            cache[key] = gains
        return gains

    def _require(self) -> _Filter:
        if self._filter is None:
            raise RuntimeError("observer has no pose yet; check .initialized first")
        return self._filter

    def _command_at(self, t: float) -> tuple[tuple, tuple] | None:
        index = bisect.bisect_right(self._cmd_times, t + 1e-12) - 1
        return self._cmds[index] if index >= 0 else None

    def _prune(self) -> None:
        """Drop commands that stopped acting before the filter time (keep the one acting then)."""
        if self._filter is None or len(self._cmd_times) < 2:
            return
        index = bisect.bisect_right(self._cmd_times, self._filter.t + 1e-12) - 1
        if index > 0:
            del self._cmd_times[:index]
            del self._cmds[:index]

    def _propagate(self, f: _Filter, t_end: float) -> _Filter:
        """Integrate the model from f.t to t_end with piecewise-constant commands."""
        t = f.t
        px, py, pz = f.p
        vx, vy, vz = f.v
        q = f.q
        bx, by, bz = f.b
        gx, gy, gz = self._g
        inv_m = 1.0 / self.mass_kg
        h_max = self.params.propagation_step_s
        times = self._cmd_times
        index = bisect.bisect_right(times, t + 1e-12) - 1
        while t < t_end - 1e-12:
            segment_end = t_end
            if index + 1 < len(times) and times[index + 1] < segment_end:
                segment_end = max(times[index + 1], t)
            if index >= 0:
                thrust, rate = self._cmds[index]
                has_thrust = True
            else:
                thrust, rate = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
                has_thrust = False
            wx, wy, wz = rate[0] + bx, rate[1] + by, rate[2] + bz
            span = segment_end - t
            n = max(1, int(math.ceil(span / h_max - 1e-9)))
            h = span / n
            s0, s1, s2, s3 = _qexp(wx * h, wy * h, wz * h)
            r0, r1, r2, r3 = _qexp(0.5 * wx * h, 0.5 * wy * h, 0.5 * wz * h)
            fx, fy, fz = thrust
            q0, q1, q2, q3 = q
            for _ in range(n):
                if has_thrust:
                    # thrust direction at the substep's midpoint attitude (second order):
                    # _rotate(_qmul(q, half_rot), thrust), inlined (this loop is the observer's cost)
                    m0 = q0 * r0 - q1 * r1 - q2 * r2 - q3 * r3
                    m1 = q0 * r1 + q1 * r0 + q2 * r3 - q3 * r2
                    m2 = q0 * r2 - q1 * r3 + q2 * r0 + q3 * r1
                    m3 = q0 * r3 + q1 * r2 - q2 * r1 + q3 * r0
                    cx = 2.0 * (m2 * fz - m3 * fy)
                    cy = 2.0 * (m3 * fx - m1 * fz)
                    cz = 2.0 * (m1 * fy - m2 * fx)
                    ax = (fx + m0 * cx + m2 * cz - m3 * cy) * inv_m + gx
                    ay = (fy + m0 * cy + m3 * cx - m1 * cz) * inv_m + gy
                    az = (fz + m0 * cz + m1 * cy - m2 * cx) * inv_m + gz
                else:
                    ax = ay = az = 0.0
                px += h * (vx + 0.5 * h * ax)
                py += h * (vy + 0.5 * h * ay)
                pz += h * (vz + 0.5 * h * az)
                vx += h * ax
                vy += h * ay
                vz += h * az
                q0, q1, q2, q3 = (q0 * s0 - q1 * s1 - q2 * s2 - q3 * s3,
                                  q0 * s1 + q1 * s0 + q2 * s3 - q3 * s2,
                                  q0 * s2 - q1 * s3 + q2 * s0 + q3 * s1,
                                  q0 * s3 + q1 * s2 - q2 * s1 + q3 * s0)
            q = _qnorm((q0, q1, q2, q3))
            t = segment_end
            if index + 1 < len(times) and times[index + 1] <= t + 1e-12:
                index += 1
                while index + 1 < len(times) and times[index + 1] <= t + 1e-12:
                    index += 1
        return _Filter(t_end, (px, py, pz), (vx, vy, vz), q, (bx, by, bz))

    def _to_state(self, f: _Filter, t: float) -> RigidBodyState:
        command = self._command_at(t)
        rate = command[1] if command is not None else (0.0, 0.0, 0.0)
        return RigidBodyState(np.array(f.p), np.array(f.v), np.array(f.q),
                              np.array((rate[0] + f.b[0], rate[1] + f.b[1], rate[2] + f.b[2])))
