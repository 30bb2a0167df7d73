"""Reference trajectories (full state: p, v, a, q, omega, omega_dot, all analytic) and the scenarios.

Every attitude reference here is a rotation about a body-fixed axis ``u`` through an angle
``theta(t)`` from a start attitude ``q0``: ``q(t) = q0 (x) exp(theta(t) u)``.  Its body rate
is then ``omega = theta' u`` and ``omega_dot = theta'' u`` exactly (eq. 50), so no numerical
differentiation is needed.  Positions are analytic curves (circles, quintic Hermite splines),
optionally run through a smooth time warp ``s(t)`` so they start and end at rest:
``v = P'(s) s'``, ``a = P''(s) s'^2 + P'(s) s''``.

Scenarios (``SCENARIOS``; :func:`make_scenario`):

* ``hover``: hold a position and the identity attitude.
* ``hover-attitudes``: 100 uniformly random attitudes in turn (seedable); each is reached by
  rotating in place along the shortest path (smooth ramps to a 0.4 rad/s cruise rate; a
  minimum-jerk angle profile on request), then held.
* ``figure8``: seed 000 §VI-C.  Two circle arcs of radius 1.2 m in the world xz plane joined
  by quintic splines that match position, velocity and acceleration (so the nominal thrust
  m(a + g) is continuous), 1 m/s on the arcs, while rotating about the body axis
  (sqrt2, sqrt3, -1)/sqrt6 at 0.4 rad/s (constant rate: the nominal torque is continuous too).
  One loop takes 5 pi = 15.71 s, i.e. exactly one turn about the axis; it is entered and left
  through a smooth ramp from/to hover.
* ``flip-x``: rotation by pi about body x at 0.6 rad/s at a fixed position (Fig. 17), from t = 1 s.
* ``lee-circle``: seed 003 §V, circle of radius 1 m at 1 m height, counter-clockwise, while rotating
  about the (world = body) x axis at 1 rad/s, flown on the six-rotor vehicle of params/hexarotor_lee.yaml.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from omni_model.rotation import IDENTITY_QUAT, quat_log, quat_multiply, quat_conjugate, random_quaternion
from omni_model.state import Reference, RigidBodyState

# ---------------------------------------------------------------------------------------------
# Scalar profiles


def smoothstep5(u: float) -> tuple[float, float, float]:
    """Quintic smoothstep S(u) = 10u^3 - 15u^4 + 6u^5 and its first two derivatives (u in [0, 1])."""
    u = min(1.0, max(0.0, u))
    u2 = u * u
    return (
        u2 * u * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - 2.0 * u + u2),
        60.0 * u * (1.0 - 3.0 * u + 2.0 * u2),
    )


def _smoothstep5_integral(u: float) -> float:
    """int_0^u S(x) dx = 2.5u^4 - 3u^5 + u^6 (equals 1/2 at u = 1)."""
    u = min(1.0, max(0.0, u))
    return u**4 * (2.5 - 3.0 * u + u * u)


@dataclass(frozen=True)
class TimeWarp:
    """Path time ``s(t)``: rest for ``lead_s``, rate ramps 0 -> 1 over ``ramp_s`` (quintic), cruise
    ``cruise_s`` at rate 1, ramps 1 -> 0 over ``ramp_s``, then rest.  Returns (s, s', s'').

    The rate ``s'`` has continuous first and second derivatives, so positions and angles driven
    by ``s`` have continuous acceleration (thrust) and angular acceleration (torque).
    Total path time covered: ``ramp_s + cruise_s``.
    """

    lead_s: float
    ramp_s: float
    cruise_s: float

    @property
    def end_s(self) -> float:
        return self.lead_s + 2.0 * self.ramp_s + self.cruise_s

    @property
    def path_length_s(self) -> float:
        return self.ramp_s + self.cruise_s

    def __call__(self, t: float) -> tuple[float, float, float]:
        t1 = self.lead_s
        t2 = t1 + self.ramp_s
        t3 = t2 + self.cruise_s
        t4 = t3 + self.ramp_s
        r = self.ramp_s
        if t <= t1:
            return 0.0, 0.0, 0.0
        if t < t2:
            u = (t - t1) / r
            rate, d_rate, _ = smoothstep5(u)
            return r * _smoothstep5_integral(u), rate, d_rate / r
        if t < t3:
            return 0.5 * r + (t - t2), 1.0, 0.0
        if t < t4:
            u = (t - t3) / r
            rate, d_rate, _ = smoothstep5(u)
            return 0.5 * r + self.cruise_s + r * (u - _smoothstep5_integral(u)), 1.0 - rate, -d_rate / r
        return self.path_length_s, 0.0, 0.0


# ---------------------------------------------------------------------------------------------
# Trajectories


class Trajectory:
    """A reference trajectory: ``duration_s`` and ``sample(t) -> Reference``.

    Scenario metadata used by the runner: ``vehicle_file`` (params file name), ``default_law``,
    ``default_profile``, ``initial_state`` (the plant starts there; None = on the reference at t=0),
    ``name``.
    """

    name: str = "trajectory"
    duration_s: float = 0.0
    vehicle_file: str = "vehicle.yaml"
    default_law: str = "cascaded"
    default_profile: str = "paper"
    initial_state: RigidBodyState | None = None

    def sample(self, t: float) -> Reference:  # pragma: no cover - interface
        raise NotImplementedError

    def start_state(self) -> RigidBodyState:
        """Where the plant starts: ``initial_state`` or at rest on the reference at t = 0."""
        if self.initial_state is not None:
            return self.initial_state.copy()
        ref = self.sample(0.0)
        return RigidBodyState(ref.position_m.copy(), ref.velocity_m_s.copy(), ref.quaternion.copy(),
                              ref.angular_velocity_rad_s.copy())


class FixedAxisRotation:
    """Attitude ``q0 (x) exp(theta u)`` with body rate ``theta' u`` and acceleration ``theta'' u``."""

    def __init__(self, q0: np.ndarray, axis: np.ndarray) -> None:
        self.q0 = np.asarray(q0, dtype=float)
        axis = np.asarray(axis, dtype=float)
        norm = float(np.linalg.norm(axis))
        self.axis = axis / norm if norm > 1e-12 else np.array([1.0, 0.0, 0.0])

    def __call__(self, theta: float, rate: float, acc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        half = 0.5 * theta
        dq = np.concatenate(([math.cos(half)], math.sin(half) * self.axis))
        return quat_multiply(self.q0, dq), rate * self.axis, acc * self.axis


class Hover(Trajectory):
    name = "hover"

    def __init__(self, position_m=(0.0, 0.0, 1.0), quaternion=IDENTITY_QUAT, duration_s: float = 10.0) -> None:
        self.position = np.asarray(position_m, dtype=float)
        self.quaternion = np.asarray(quaternion, dtype=float)
        self.duration_s = float(duration_s)

    def sample(self, t: float) -> Reference:
        return Reference(float(t), self.position.copy(), np.zeros(3), np.zeros(3), self.quaternion.copy(),
                         np.zeros(3), np.zeros(3))


@dataclass
class _AttitudeSegment:
    start_s: float
    rotate_s: float
    hold_s: float
    rotation: FixedAxisRotation
    angle_rad: float
    warp: TimeWarp | None = None      # profile "cruise": theta = peak rate x warp(t)
    scale_rad_s: float = 0.0          # the cruise rate of this segment (rad/s)

    def angle_profile(self, t: float) -> tuple[float, float, float]:
        """(theta, theta', theta'') at absolute time ``t`` (held at the end after ``rotate_s``)."""
        if self.warp is not None:
            s, ds, dds = self.warp(t)
            return self.scale_rad_s * s, self.scale_rad_s * ds, self.scale_rad_s * dds
        s, ds, dds = smoothstep5((t - self.start_s) / self.rotate_s)
        return self.angle_rad * s, self.angle_rad * ds / self.rotate_s, self.angle_rad * dds / self.rotate_s**2


HOVER_ATTITUDE_PROFILES = ("cruise", "minimum-jerk")


class HoverAttitudes(Trajectory):
    """Random attitudes in turn, each reached along the shortest rotation and held (seedable).

    Angle profiles between two attitudes (``profile``):

    * ``cruise`` (default): the body rate ramps up to ``peak_rate_rad_s`` in ``ramp_s`` (quintic rate
      ramp of :class:`TimeWarp`: angular acceleration continuous, with continuous derivative), turns
      at that constant rate and ramps down again; angles below ``peak_rate_rad_s ramp_s`` use two
      ramps at a proportionally lower rate.  Rotation time ``angle / rate + ramp_s`` (>= 2 ramp_s).
    * ``minimum-jerk``: quintic smoothstep in angle over ``max(min_rotate_s, 1.875 angle / peak)``
      (the rate peaks at mid-rotation, 1.875 times its mean).

    Why a 0.4 rad/s cruise (measured, profile paper, 100 attitudes, seeds 0-9): the worst position
    error of a run is made where the body-frame weight crosses the zero-thrust planes of two
    parallel rotor pairs (cube diagonals) a fraction of a second apart: each pair reverses through
    the ESC's open-loop band (178 rad/s, ~0.24 s, §III-B/§VII) while the other pairs' thrusts,
    fixed by the force once a pair is uncontrolled, move with the body rate.  That force impulse
    grows with the rate: one such crossing (seed 1, attitude 87) made 4.8 / 3.3 / 1.8 cm at a
    0.8 / 0.6 / 0.4 rad/s minimum-jerk peak.  Too slow a turn lingers where a pair's demand sits
    near zero, and the allocator then flips those rotors at every expiry of tau_hyst (each flip a
    burst of uncontrolled thrust; runs diverged).  Worst errors of the ten seeds: minimum-jerk at
    0.8 rad/s 4.4-5.5 cm typical, 11 cm twice, 2 divergences; cruise 0.5 rad/s 2.9-3.7 cm, 18 cm
    once, 2 divergences; 0.4 rad/s 2.1-3.2 cm, 4.8 cm once, 1 divergence (seed 7); 0.3 rad/s 4
    divergences.  Seed 7's divergence was the allocator's: a second reversal in a group against a
    held rotor's lock left no bias, the torque was scaled until the lock expired, and the flips that
    followed cascaded; RateLoopParams.no_reversal_against_held (on) prevents it: with it seeds 0-9
    stay at 2.3-3.9 cm.
    0.4 rad/s is figure8's rate; a run takes ~20 % longer than with the 0.8 rad/s minimum-jerk
    peak (2.5 s/rad + 1 s per turn).
    """

    name = "hover-attitudes"

    def __init__(self, count: int = 100, seed: int = 0, position_m=(0.0, 0.0, 1.0), peak_rate_rad_s: float = 0.4,
                 min_rotate_s: float = 1.0, hold_s: float = 1.5, lead_s: float = 1.0, skip: int = 0,
                 profile: str = "cruise", ramp_s: float = 1.0) -> None:
        """``skip``: drop the first attitudes of the seeded sequence and start held at the last one
        dropped (to replay one part of a long run).  ``min_rotate_s`` applies to ``minimum-jerk``,
        ``ramp_s`` to ``cruise``."""
        if count < 1:
            raise ValueError(f"hover-attitudes: count = {count} must be >= 1")
        if not 0 <= skip < count:
            raise ValueError(f"hover-attitudes: skip = {skip} must be in [0, count)")
        if not peak_rate_rad_s > 0:
            raise ValueError(f"hover-attitudes: peak_rate_rad_s = {peak_rate_rad_s} must be > 0")
        if profile not in HOVER_ATTITUDE_PROFILES:
            raise ValueError(f"hover-attitudes: profile = {profile!r}; valid: {', '.join(HOVER_ATTITUDE_PROFILES)}")
        if not ramp_s > 0:
            raise ValueError(f"hover-attitudes: ramp_s = {ramp_s} must be > 0")
        if not min_rotate_s > 0:
            raise ValueError(f"hover-attitudes: min_rotate_s = {min_rotate_s} must be > 0")
        self.profile = profile
        self.peak_rate_rad_s = float(peak_rate_rad_s)
        self.position = np.asarray(position_m, dtype=float)
        rng = np.random.default_rng(seed)
        self.attitudes = [random_quaternion(rng) for _ in range(count)]
        self.segments: list[_AttitudeSegment] = []
        t = float(lead_s)
        q = IDENTITY_QUAT.copy() if skip == 0 else self.attitudes[skip - 1]
        self.start_attitude = q.copy()
        self.attitudes = self.attitudes[skip:]
        for target in self.attitudes:
            rotvec = quat_log(quat_multiply(quat_conjugate(q), target))  # shortest, angle <= pi, body axes
            angle = float(np.linalg.norm(rotvec))
            rotation = FixedAxisRotation(q, rotvec)
            if profile == "cruise":
                # Angle covered by the two ramps at rate r: r ramp_s (each ramp covers half).
                rate = min(float(peak_rate_rad_s), angle / ramp_s)
                cruise = angle / rate - ramp_s if rate > 0 else 0.0
                warp = TimeWarp(t, float(ramp_s), max(0.0, cruise))
                segment = _AttitudeSegment(t, warp.end_s - t, hold_s, rotation, angle, warp, rate)
            else:
                # Minimum-jerk angle profile: peak rate 1.875 angle / T.
                rotate_s = max(min_rotate_s, 1.875 * angle / peak_rate_rad_s)
                segment = _AttitudeSegment(t, rotate_s, hold_s, rotation, angle)
            self.segments.append(segment)
            t += segment.rotate_s + hold_s
            # Continue from the exact end attitude of this segment (equal to target up to sign).
            q = rotation(segment.angle_profile(t)[0], 0.0, 0.0)[0]
        self.lead_s = float(lead_s)
        self.duration_s = t
        self._starts = np.array([s.start_s for s in self.segments])

    def segment_index(self, t: float) -> int:
        """Index of the attitude segment active at ``t`` (-1 during the lead-in)."""
        return int(np.searchsorted(self._starts, t, side="right")) - 1

    def sample(self, t: float) -> Reference:
        index = self.segment_index(t)
        if index < 0:
            q, w, dw = self.start_attitude.copy(), np.zeros(3), np.zeros(3)
        else:
            seg = self.segments[index]
            q, w, dw = seg.rotation(*seg.angle_profile(t))
        return Reference(float(t), self.position.copy(), np.zeros(3), np.zeros(3), q, w, dw)


def _quintic_hermite(p0, v0, a0, p1, v1, a1, T: float) -> np.ndarray:
    """Coefficients (6 x dim, ascending powers of tau in [0, T]) matching p, v, a at both ends."""
    p0, v0, a0, p1, v1, a1 = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p1, v1, a1))
    c0, c1, c2 = p0, v0, 0.5 * a0
    m = np.array([[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]])
    rhs = np.vstack([p1 - (c0 + c1 * T + c2 * T**2), v1 - (c1 + 2 * c2 * T), a1 - 2 * c2])
    c345 = np.linalg.solve(m, rhs)
    return np.vstack([c0, c1, c2, c345])


def _eval_poly(coeffs: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    powers = np.array([1.0, tau, tau**2, tau**3, tau**4, tau**5])
    d1 = np.array([0.0, 1.0, 2 * tau, 3 * tau**2, 4 * tau**3, 5 * tau**4])
    d2 = np.array([0.0, 0.0, 2.0, 6 * tau, 12 * tau**2, 20 * tau**3])
    return powers @ coeffs, d1 @ coeffs, d2 @ coeffs


class FigureEight(Trajectory):
    """Seed 000 §VI-C figure of eight in the world xz plane with a simultaneous body-axis rotation.

    Geometry (xz plane, centred on ``centre_m``): right circle centred at +d, traversed
    clockwise from angle pi - gamma to -(pi - gamma); left circle at -d, counter-clockwise from
    gamma to 2 pi - gamma.  The two arcs (270 deg each for gamma = pi/4) take 2 x 1.5 pi R / v;
    the two crossing splines share the rest of the 5 pi s loop.  ``d`` is chosen
    so the splines' mean speed equals the arc speed.  By symmetry every crossing passes the centre.
    """

    name = "figure8"
    AXIS = np.array([math.sqrt(2.0), math.sqrt(3.0), -1.0]) / math.sqrt(6.0)

    def __init__(self, radius_m: float = 1.2, speed_m_s: float = 1.0, rate_rad_s: float = 0.4,
                 loop_s: float = 5.0 * math.pi, centre_m=(0.0, 0.0, 1.5), lead_s: float = 1.0,
                 ramp_s: float = 2.0, tail_s: float = 1.5, gamma_rad: float = math.pi / 4) -> None:
        self.radius = float(radius_m)
        self.speed = float(speed_m_s)
        self.rate = float(rate_rad_s)
        self.centre = np.asarray(centre_m, dtype=float)
        r, v, gamma = self.radius, self.speed, float(gamma_rad)
        arc_angle = 2.0 * math.pi - 2.0 * gamma
        arc_s = arc_angle * r / v
        connector_s = 0.5 * (loop_s - 2.0 * arc_s)
        if connector_s <= 0:
            raise ValueError(f"figure8: loop_s = {loop_s} s is too short for two arcs of {arc_s:.3f} s")
        half_chord = 0.5 * v * connector_s
        if half_chord <= r * math.sin(gamma):
            raise ValueError("figure8: splines too short for the arcs' geometry")
        self.d = r * math.cos(gamma) + math.sqrt(half_chord**2 - (r * math.sin(gamma)) ** 2)
        self.gamma, self.arc_s, self.connector_s, self.loop_s = gamma, arc_s, connector_s, float(loop_s)
        # 2-D (x, z) states at the arc ends.
        self._right = (np.array([self.d, 0.0]), -1.0)  # centre, direction (-1 = clockwise)
        self._left = (np.array([-self.d, 0.0]), 1.0)
        exit_right = self._arc_state(self._right, -(math.pi - gamma))
        entry_left = self._arc_state(self._left, gamma)
        exit_left = self._arc_state(self._left, 2.0 * math.pi - gamma)
        entry_right = self._arc_state(self._right, math.pi - gamma)
        self._cross_rl = _quintic_hermite(*exit_right, *entry_left, connector_s)
        self._cross_lr = _quintic_hermite(*exit_left, *entry_right, connector_s)
        # The loop starts at the centre, halfway along the left-to-right crossing (Fig. 14: it
        # then moves to the right).  Segment boundaries in loop time:
        half = 0.5 * connector_s
        self._bounds = (half, half + arc_s, half + arc_s + connector_s, half + 2 * arc_s + connector_s, loop_s)
        self.warp = TimeWarp(float(lead_s), float(ramp_s), float(loop_s) - float(ramp_s))
        self.tail_s = float(tail_s)
        self.duration_s = self.warp.end_s + self.tail_s
        self.attitude = FixedAxisRotation(IDENTITY_QUAT, self.AXIS)

    def _arc_state(self, circle, angle: float):
        centre, direction = circle
        r, v = self.radius, self.speed
        c, s = math.cos(angle), math.sin(angle)
        rate = direction * v / r
        p = centre + r * np.array([c, s])
        vel = r * rate * np.array([-s, c])
        acc = -r * rate * rate * np.array([c, s])
        return p, vel, acc

    def path(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, dP/ds, d2P/ds2 (2-D, x and z) at loop time ``s`` in [0, loop_s] (wraps)."""
        s = s % self.loop_s if s != self.loop_s else self.loop_s
        b0, b1, b2, b3, _ = self._bounds
        half = 0.5 * self.connector_s
        if s < b0:
            return _eval_poly(self._cross_lr, half + s)
        if s < b1:
            angle = (math.pi - self.gamma) - (s - b0) * self.speed / self.radius
            return self._arc_state(self._right, angle)
        if s < b2:
            return _eval_poly(self._cross_rl, s - b1)
        if s < b3:
            angle = self.gamma + (s - b2) * self.speed / self.radius
            return self._arc_state(self._left, angle)
        return _eval_poly(self._cross_lr, s - b3)

    def sample(self, t: float) -> Reference:
        s, ds, dds = self.warp(t)
        p2, dp2, ddp2 = self.path(s)
        v2 = dp2 * ds
        a2 = ddp2 * ds * ds + dp2 * dds
        p = self.centre + np.array([p2[0], 0.0, p2[1]])
        q, w, dw = self.attitude(self.rate * s, self.rate * ds, self.rate * dds)
        return Reference(float(t), p, np.array([v2[0], 0.0, v2[1]]), np.array([a2[0], 0.0, a2[1]]), q, w, dw)


class FlipX(Trajectory):
    """Fig. 17: rotate by pi about body x at 0.6 rad/s at a fixed position, starting at t = 1 s."""

    name = "flip-x"

    def __init__(self, angle_rad: float = math.pi, rate_rad_s: float = 0.6, start_s: float = 1.0,
                 ramp_s: float = 0.5, hold_s: float = 2.0, position_m=(0.0, 0.0, 1.0)) -> None:
        self.position = np.asarray(position_m, dtype=float)
        self.rate = float(rate_rad_s)
        self.warp = TimeWarp(float(start_s), float(ramp_s), float(angle_rad) / self.rate - float(ramp_s))
        if self.warp.cruise_s < 0:
            raise ValueError(f"flip-x: ramp_s = {ramp_s} s is too long for {angle_rad} rad at {rate_rad_s} rad/s")
        self.rotation = FixedAxisRotation(IDENTITY_QUAT, np.array([1.0, 0.0, 0.0]))
        self.duration_s = self.warp.end_s + float(hold_s)

    def sample(self, t: float) -> Reference:
        s, ds, dds = self.warp(t)
        q, w, dw = self.rotation(self.rate * s, self.rate * ds, self.rate * dds)
        return Reference(float(t), self.position.copy(), np.zeros(3), np.zeros(3), q, w, dw)


class LeeCircle(Trajectory):
    """Seed 003 §V: circle (radius 1 m, height 1 m, counter-clockwise) while rotating about x at 1 rad/s.

    Flown on params/hexarotor_lee.yaml with seed 003's geometric law.  By default the vehicle
    starts hovering on the reference and circle and spin are entered through the smooth ramp
    of :class:`TimeWarp` (``ramp_s``), so what is measured is tracking under rotor dynamics;
    ``abrupt=True`` is seed 003's literal set-up instead: the vehicle at rest at p = 0, R = I
    and the reference moving at full rate from t = 0 (a 1.4 m initial error dominates then).
    """

    name = "lee-circle"
    vehicle_file = "hexarotor_lee.yaml"
    default_law = "geometric"
    default_profile = "ideal"

    def __init__(self, radius_m: float = 1.0, height_m: float = 1.0, circle_rate_rad_s: float = 1.0,
                 spin_rate_rad_s: float = 1.0, duration_s: float = 20.0, abrupt: bool = False,
                 lead_s: float = 1.0, ramp_s: float = 2.0) -> None:
        self.radius = float(radius_m)
        self.height = float(height_m)
        self.circle_rate = float(circle_rate_rad_s)
        self.spin_rate = float(spin_rate_rad_s)
        self.duration_s = float(duration_s)
        self.rotation = FixedAxisRotation(IDENTITY_QUAT, np.array([1.0, 0.0, 0.0]))
        if abrupt:
            self.warp = None
            self.initial_state = RigidBodyState()
        else:
            # Ramp up, cruise, and ramp down again so the run ends in hover at duration_s.
            cruise = self.duration_s - float(lead_s) - 2.0 * float(ramp_s) - 1.0
            if cruise <= 0:
                raise ValueError(f"lee-circle: duration_s = {duration_s} s is too short for the ramps")
            self.warp = TimeWarp(float(lead_s), float(ramp_s), cruise)

    def sample(self, t: float) -> Reference:
        s, ds, dds = (t, 1.0, 0.0) if self.warp is None else self.warp(t)
        r, w = self.radius, self.circle_rate
        c, sn = math.cos(w * s), math.sin(w * s)
        p = np.array([r * c, r * sn, self.height])
        dp = np.array([-r * w * sn, r * w * c, 0.0])
        ddp = np.array([-r * w * w * c, -r * w * w * sn, 0.0])
        v = dp * ds
        a = ddp * ds * ds + dp * dds
        q, om, dom = self.rotation(self.spin_rate * s, self.spin_rate * ds, self.spin_rate * dds)
        return Reference(float(t), p, v, a, q, om, dom)


# ---------------------------------------------------------------------------------------------
# Registry


def _hover(seed: int | None = None, **options) -> Trajectory:
    return Hover(**options)


def _hover_attitudes(seed: int | None = None, **options) -> Trajectory:
    return HoverAttitudes(seed=0 if seed is None else int(seed), **options)


def _figure8(seed: int | None = None, **options) -> Trajectory:
    return FigureEight(**options)


def _flip_x(seed: int | None = None, **options) -> Trajectory:
    return FlipX(**options)


def _lee_circle(seed: int | None = None, **options) -> Trajectory:
    return LeeCircle(**options)


SCENARIOS: dict[str, Callable[..., Trajectory]] = {
    "hover": _hover,
    "hover-attitudes": _hover_attitudes,
    "figure8": _figure8,
    "flip-x": _flip_x,
    "lee-circle": _lee_circle,
}


def make_scenario(name: str, seed: int | None = None, **options) -> Trajectory:
    """The trajectory of a named scenario; ValueError listing the valid names if unknown."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}") from None
    try:
        return factory(seed=seed, **options)
    except TypeError as error:
        raise ValueError(f"scenario {name}: bad option ({error})") from None
