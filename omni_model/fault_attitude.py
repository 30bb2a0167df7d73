"""The attitude to fly at with one rotor failed: the one whose reduced attainable set holds the hover force
with the largest torque margin (ROS-free).

With rotor k of the cube failed, its group (eq. 17-18) has no bias left: the thrusts of the remaining rotors
are ``f = a + phi eta_free`` with ``a = B^+ v`` (eq. 73) and the failed group's rotors pinned at
``f_i = a_i - a_k + p_k`` (omni_allocator.allocation ``_allocate_dropped``).  The pinned rotors are thus a
linear function of the wrench v = (force, torque), and so of the attitude at which a given world force is
made.  The attainable wrenches without a reversal of a pinned rotor (the reversal is uncontrolled for about
0.36 s, §III-B) are the polytope

* pinned rotor i, of the sign s_i it has:  f_min <= s_i (a_i - a_k) <= f_max          (no hole, no f_max),
* free group, a bias phi with |a_j + phi| <= f_max - 2 f_min for all j (V_conv, eq. 16 and the Claim
  of §II-E, which holds for the group that keeps its bias):  a_j - a_l <= 2 (f_max - 2 f_min) for all j, l,

each row linear in v: ``c . v <= d``.  At a fixed body force F the torques attainable form the section
``{t : c_t . t <= d - c_F . F}``, and the largest ball about t = 0 inside it has the radius

    margin(F) = min over rows (d - c_F . F) / |c_t|                                   (the torque margin)

(negative when t = 0 itself is outside: the hover wrench needs a pinned rotor in its f_min hole or beyond
f_max).  This is the exact inradius of the section, the quantity seed 000 Fig. 6b plots for V_conv, here
for the reduced, sign-fixed set.  The figure of eight is a position task and the cube is fully actuated,
so after a detection the attitude reference can be turned to a body thrust direction d of large
``margin(m g d)`` (:func:`fault_attitude_plan`, searched once per failed rotor over the sphere, for each
sign pattern of the pinned rotors) and the figure flown at that attitude: the pinned rotors then neither
reverse nor reach f_max, where the figure's own rotation (one turn about a body axis per loop) takes them
through both.  The best margin at hover is 0.64 N m for every rotor of the cube (0.56 N m held over
m g +-25 %), against the 0.17 N m V_conv guarantees over all attitudes and below 0 at the upright cube.

:class:`FaultAttitudeReference` is the offboard side of this: a trajectory whose attitude, from the time a
fault is reported, turns smoothly to the planned attitude of the pattern the force demands then (no pinned
rotor reverses on the way) and holds it; the position reference is the trajectory's own.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from omni_model.rotation import quat_conjugate, quat_exp, quat_log, quat_multiply, quat_to_matrix
from omni_model.state import Reference
from omni_model.vehicle import Vehicle

_UP = np.array([0.0, 0.0, 1.0])
# What the offboard side does after a rotor is reported failed (omni sim --fault-attitude, the trajectory
# node's fault_attitude): turn to the attitude of most torque margin (FaultAttitudeReference), or keep the
# scenario's attitude.
FAULT_ATTITUDE = ("margin", "keep")


def fault_reference(base, vehicle: Vehicle, mode: str):
    """What the offboard side samples so that it turns after a reported fault: ``base`` wrapped in
    :class:`FaultHoverAttitudes` (a scenario of attitudes) or :class:`FaultAttitudeReference`; None when it keeps
    the scenario's attitude (``mode`` keep, or a vehicle without the cube's two rotor groups, which the plan
    needs).  The one choice of omni sim, the trajectory node and what omni fly measures against."""
    if mode not in FAULT_ATTITUDE:
        raise ValueError(f"fault_attitude = {mode!r}; allowed: {', '.join(FAULT_ATTITUDE)}")
    groups = vehicle.null_space_groups
    if mode != "margin" or groups is None or len(groups) != 2:
        return None
    return (FaultHoverAttitudes if hasattr(base, "attitudes") else FaultAttitudeReference)(base, vehicle)


def fault_turn_index(detected_s: float, lookahead_s: float, period_ns: int) -> int:
    """The index k of the first setpoint (stamp k * period) a stream published ``lookahead_s`` ahead of the
    clock turns at after a rotor fault detected at ``detected_s``: at least ``lookahead_s`` + two periods
    later, a stamp the stream has not reached when the detection's status arrives within two periods, and
    a function of the detection alone (the trajectory node, and what ``omni fly`` measures against)."""
    turn_ns = int(round((detected_s + lookahead_s) * 1e9)) + 2 * period_ns
    return -(-turn_ns // period_ns)
# The thrust band the plan's margin holds over, a fraction of m g either side: the position loop asks for
# more or less than m g while it corrects an error (figure8 after a fault: up to about 20 %).
DEFAULT_THRUST_SPAN = 0.25


# -- the torque margin of the reduced set --------------------------------------------------------------------
@dataclass(frozen=True)
class ReducedSetRows:
    """The rows ``c . v <= d`` of the reduced, sign-fixed attainable set (module docstring) for one failed
    rotor; the pinned rows depend on the signs, given per direction by :meth:`margin`.

    pinned: (3, 6) rows a_i - a_k = pinned[i] . v of the failed group's remaining rotors (eq. 73).
    pinned_rotors: their 0-based indices.
    free: (P, 6) rows a_j - a_l (every ordered pair of the free group), bound ``free_bound`` N.
    """

    failed: int
    pinned: np.ndarray
    pinned_rotors: tuple[int, ...]
    free: np.ndarray
    free_bound_N: float
    f_min_N: float
    f_max_N: float

    def pinned_thrust(self, force_body_N: np.ndarray) -> np.ndarray:
        """(M, 3) thrusts N of the pinned rotors at zero torque and the (M, 3) body forces ``force_body_N``
        (the failed rotor at rest)."""
        return np.atleast_2d(force_body_N) @ self.pinned[:, :3].T

    def margin(self, force_body_N: np.ndarray, signs: np.ndarray | None = None) -> np.ndarray:
        """(M,) torque margin N m (module docstring) at the (M, 3) body forces; the pinned rotors keep
        ``signs`` ((3,) or (M, 3), +-1), by default the sign each has at zero torque there."""
        force = np.atleast_2d(np.asarray(force_body_N, dtype=float))
        x = self.pinned_thrust(force)                                   # (M, 3)
        s = np.where(x >= 0.0, 1.0, -1.0) if signs is None else np.broadcast_to(signs, x.shape)
        sx = s * x
        norm_pinned = np.linalg.norm(self.pinned[:, 3:], axis=1)        # the same row for both sides
        pinned = np.minimum(self.f_max_N - sx, sx - self.f_min_N) / norm_pinned
        free = (2.0 * self.free_bound_N - force @ self.free[:, :3].T) / np.linalg.norm(self.free[:, 3:], axis=1)
        return np.minimum(pinned.min(axis=1), free.min(axis=1))


def reduced_set_rows(vehicle: Vehicle, failed_rotor: int) -> ReducedSetRows:
    """The rows of the reduced attainable set with ``failed_rotor`` (1-based) at rest (module docstring).

    Needs the cube's block null space (eq. 17-18): with another geometry no group is pinned.  The map is the
    vehicle's nominal B (eq. 15); an identified efficacy (§VI-B: the allocator divides the force rows by
    0.858 on profile paper) raises the thrusts a force needs and is not modelled here."""
    n = vehicle.rotor_count
    if not (isinstance(failed_rotor, (int, np.integer)) and not isinstance(failed_rotor, bool)
            and 1 <= failed_rotor <= n):
        raise ValueError(f"failed rotor = {failed_rotor!r}; allowed range [1, {n}]")
    groups = vehicle.null_space_groups
    if groups is None or len(groups) != 2:
        raise ValueError(f"vehicle {vehicle.name!r}: the fault attitude needs two rotor groups spanning the "
                         f"null space (eq. 17-18), got {groups!r}")
    k = failed_rotor - 1
    pinv = np.array(vehicle.wrench_map_pinv, dtype=float)
    own = next(g for g in groups if k in g)
    other = next(g for g in groups if k not in g)
    pinned_rotors = tuple(i for i in own if i != k)
    pinned = np.array([pinv[i] - pinv[k] for i in pinned_rotors])
    free = np.array([pinv[j] - pinv[l] for j in other for l in other if j != l])
    f_min, f_max = float(vehicle.rotor.f_min_N), float(vehicle.rotor.f_max_N)
    return ReducedSetRows(failed_rotor, pinned, pinned_rotors, free, f_max - 2.0 * f_min, f_min, f_max)


def sphere_directions(count: int) -> np.ndarray:
    """``count`` nearly uniform unit vectors (omni_model.design's golden-angle spiral), checked."""
    if not (isinstance(count, (int, np.integer)) and count >= 4):
        raise ValueError(f"direction samples = {count!r}; allowed: an integer >= 4")
    # Imported here: omni_model.design brings scipy.optimize (0.35 s), which the trajectory node does not need
    # until a fault.  With it at the top, the composed offboard process came up that much later and a
    # monitor of `omni fly` then never matched its writers (3 of 3 flights; the cause is not understood).
    from omni_model.design import fibonacci_sphere

    return fibonacci_sphere(int(count))


# -- the plan: the best body thrust direction for each sign pattern of the pinned rotors --------------------
@dataclass(frozen=True)
class FaultAttitudePlan:
    """For one failed rotor and each sign pattern of its group's three pinned rotors: the body thrust
    direction d (unit) at whose attitude (d pointing up) hover keeps the largest torque margin with the
    pinned rotors of those signs, and that margin N m (the least over ``thrusts_N``); rows best first.

    The pinned thrusts are linear in d (``a_i - a_k`` of the force), so each sign pattern holds on a convex
    spherical polygon (the intersection of three hemispheres) and the great-circle arc from any direction
    of the polygon to its best one stays inside it: turning there reverses no pinned rotor."""

    failed: int
    thrust_N: float
    thrusts_N: tuple[float, float]
    signs: np.ndarray
    directions: np.ndarray
    margins_N_m: np.ndarray
    rows: ReducedSetRows

    @property
    def best_margin_N_m(self) -> float:
        return float(self.margins_N_m[0])

    def margin(self, force_body_N: np.ndarray) -> float:
        """The least torque margin N m over the plan's thrusts along the body force ``force_body_N``, the
        pinned rotors of its own signs."""
        f = np.asarray(force_body_N, dtype=float)
        return float(span_margin(self.rows, self.thrusts_N, f / np.linalg.norm(f))[0])

    def signs_at(self, force_body_N: np.ndarray) -> np.ndarray:
        """(3,) the signs of the pinned rotors' thrusts at zero torque and the body force ``force_body_N``."""
        return np.where(self.rows.pinned_thrust(np.asarray(force_body_N, dtype=float))[0] >= 0.0, 1.0, -1.0)

    def target(self, force_body_N: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """(direction, margin, signs): the planned direction of the sign pattern the force ``force_body_N``
        demands now (no pinned rotor reverses on the way there); the best overall if that pattern has no
        positive margin."""
        signs = self.signs_at(force_body_N)
        for s, d, m in zip(self.signs, self.directions, self.margins_N_m):
            if np.array_equal(s, signs) and m > 0.0:
                return d.copy(), float(m), s.copy()
        return self.directions[0].copy(), float(self.margins_N_m[0]), self.signs[0].copy()


def span_margin(rows: ReducedSetRows, thrusts: tuple[float, float], directions: np.ndarray,
                signs: np.ndarray | None = None) -> np.ndarray:
    """(M,) the least torque margin N m over the body forces ``T d`` for T in the interval ``thrusts``
    (N) and the (M, 3) unit ``directions`` d.  With the signs fixed the margin is a minimum of affine
    functions of the force, concave along the segment, so its least value is at one of the two ends (the
    pinned rotors' signs do not change along the ray)."""
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    if signs is None:
        signs = np.where(rows.pinned_thrust(d) >= 0.0, 1.0, -1.0)
    return np.minimum(rows.margin(thrusts[0] * d, signs), rows.margin(thrusts[1] * d, signs))


def _refine(rows: ReducedSetRows, thrusts: tuple[float, float], d: np.ndarray, signs: np.ndarray, step: float,
            iterations: int = 400) -> tuple[np.ndarray, float]:
    """Compass search on the sphere about ``d`` with the pinned rotors held to ``signs``: the margin is
    then a minimum of affine functions of the force (concave), and a shrinking ring of 16 trial
    directions climbs it; stops when the ring is below 1e-7 rad."""
    best = float(span_margin(rows, thrusts, d, signs)[0])
    angles = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    for _ in range(iterations):
        u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(d, u)
        trial = d[None, :] + step * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w)
        trial /= np.linalg.norm(trial, axis=1)[:, None]
        values = span_margin(rows, thrusts, trial, signs)
        i = int(np.argmax(values))
        if values[i] > best:
            best, d = float(values[i]), trial[i]
        else:
            step *= 0.5
            if step < 1e-7:
                break
    return d, best


def fault_attitude_plan(vehicle: Vehicle, failed_rotor: int, thrust_N: float | None = None,
                        thrust_span: float = DEFAULT_THRUST_SPAN, samples: int = 4000,
                        starts: int = 3) -> FaultAttitudePlan:
    """The :class:`FaultAttitudePlan` of ``failed_rotor`` (1-based) about ``thrust_N`` (default m g): the
    least margin (module docstring) over the thrusts ``thrust_N (1 -+ thrust_span)`` (:func:`span_margin`:
    the position loop asks for more or less than m g while it corrects an error) on ``samples`` directions
    of the sphere; per sign pattern of the pinned rotors its ``starts`` best samples polished by
    :func:`_refine` with the signs held."""
    thrust = float(vehicle.hover_thrust_N if thrust_N is None else thrust_N)
    if not (math.isfinite(thrust) and thrust > 0.0):
        raise ValueError(f"thrust = {thrust_N!r} N; allowed range (0, inf) N")
    if not (isinstance(thrust_span, (int, float)) and 0.0 <= thrust_span < 1.0):
        raise ValueError(f"thrust span = {thrust_span!r}; allowed range [0, 1)")
    thrusts = (thrust * (1.0 - thrust_span), thrust * (1.0 + thrust_span))
    if not (isinstance(starts, int) and starts >= 1):
        raise ValueError(f"starts = {starts!r}; allowed: an integer >= 1")
    rows = reduced_set_rows(vehicle, failed_rotor)
    dirs = sphere_directions(samples)
    natural = np.where(rows.pinned_thrust(dirs) >= 0.0, 1.0, -1.0)
    step = math.sqrt(4.0 * math.pi / samples)   # about the grid spacing, rad
    found: list[tuple[np.ndarray, np.ndarray, float]] = []
    for pattern in itertools.product((1.0, -1.0), repeat=len(rows.pinned_rotors)):
        signs = np.array(pattern)
        inside = np.flatnonzero(np.all(natural == signs, axis=1))
        if inside.size == 0:
            continue
        values = span_margin(rows, thrusts, dirs[inside], signs)
        polished = [_refine(rows, thrusts, dirs[inside[i]], signs, step) for i in np.argsort(-values)[:starts]]
        d, m = max(polished, key=lambda x: x[1])
        found.append((signs, d, m))
    found.sort(key=lambda x: -x[2])
    if not found or found[0][2] <= 0.0:
        raise ValueError(f"failed rotor {failed_rotor}: no attitude holds {thrust:g} N with the rotors left "
                         f"without a reversal or f_max")
    return FaultAttitudePlan(failed_rotor, thrust, thrusts, np.array([x[0] for x in found]),
                             np.array([x[1] for x in found]), np.array([x[2] for x in found]), rows)


# -- the attitude reference of the offboard side ---------------------------------------------------------
def attitude_with_direction_up(q_now: np.ndarray, direction_body: np.ndarray) -> np.ndarray:
    """The attitude (w, x, y, z, body -> world) closest to ``q_now`` at which the body vector
    ``direction_body`` points up (world +z): ``q_now`` turned by the shortest rotation taking
    ``R(q_now) d`` to +z."""
    d = np.asarray(direction_body, dtype=float)
    d = d / np.linalg.norm(d)
    world = quat_to_matrix(q_now) @ d
    axis = np.cross(world, _UP)
    s, c = float(np.linalg.norm(axis)), float(world @ _UP)
    if s < 1e-12:
        if c > 0.0:
            return np.asarray(q_now, dtype=float).copy()
        axis, s = np.array([1.0, 0.0, 0.0]), 0.0   # upside down: any horizontal axis
    angle = math.atan2(s, c)
    turn = quat_exp(axis / (np.linalg.norm(axis)) * angle)
    q = quat_multiply(turn, np.asarray(q_now, dtype=float))
    return q / np.linalg.norm(q)


@dataclass(frozen=True)
class FaultAttitudeParams:
    """How the offboard side turns to the planned attitude after a fault is reported."""

    # Measured, figure8 profile paper, a stop at 5 s, RMSE after it (nominal 5.7 mm): 0.5 rad/s keeps
    # rotors 1-3 and 6-8 within 2.6-9.5 mm, 1 rad/s within 3.0-7.3 mm, 2 rad/s 3.2-21.7 mm; rotor 5
    # 17.9-22.2 mm and rotor 4 (two pinned reversals at the detection) 77 mm at 1 rad/s, lost at 0.5 and 2
    # (before the dropped allocation kept the torque of an unattainable command: rotor 4 is 48 mm at 1 rad/s now).
    slew_rate_rad_s: float = 1.0        # peak body rate of the slew's minimum-jerk part, rad/s
    min_slew_s: float = 0.5             # shortest slew, s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.slew_rate_rad_s) and 0.05 <= self.slew_rate_rad_s <= 10.0):
            raise ValueError(f"slew_rate_rad_s = {self.slew_rate_rad_s!r} rad/s; allowed range [0.05, 10] rad/s")
        if not (math.isfinite(self.min_slew_s) and 0.0 < self.min_slew_s <= 30.0):
            raise ValueError(f"min_slew_s = {self.min_slew_s!r} s; allowed range (0, 30] s")


class FaultAttitudeReference:
    """A trajectory (``sample(t) -> Reference``) that is ``base`` until :meth:`engage`, then has its
    attitude turned to the planned one for the failed rotor and held there (position, velocity and
    acceleration stay the base's: the figure is a position task).

    The turn is a quintic Hermite curve in the rotation vector r of ``q_start^-1 q``: it leaves the base's
    attitude with the base's body rate (the figure rotates at 0.4 rad/s; a reference stopping at once would
    ask for torque just when the pinned rotors have least) and reaches R = log(q_start^-1 q_target) at
    rest in T = max(min_slew_s, 1.875 |R| / slew_rate_rad_s) (1.875 |R| / T: the peak rate of the
    minimum-jerk part).  The body rate is J_r(r) r' (the right Jacobian of SO(3): eq. 50 for q_start exp(r)),
    its derivative by a central difference.  Starting at rest the body's up direction moves along the great
    circle to d, inside the sign pattern's region; the base's rate bends that path a little."""

    def __init__(self, base, vehicle: Vehicle, params: FaultAttitudeParams | None = None,
                 plans: dict[int, FaultAttitudePlan] | None = None) -> None:
        self.base = base
        self.vehicle = vehicle
        self.params = params or FaultAttitudeParams()
        self._plans = dict(plans or {})
        self.duration_s = base.duration_s
        self.engaged: dict | None = None

    def plan(self, failed_rotor: int) -> FaultAttitudePlan:
        """The plan for ``failed_rotor`` (1-based), computed once."""
        if failed_rotor not in self._plans:
            self._plans[failed_rotor] = fault_attitude_plan(self.vehicle, failed_rotor)
        return self._plans[failed_rotor]

    def engage(self, t: float, failed_rotor: int) -> dict:
        """From ``t`` s turn to the planned attitude for ``failed_rotor`` (1-based) of the sign pattern the
        base reference's force demands at t (``m (a + g)`` at its attitude), the least rotation that
        points the planned direction up.  Once only: a second call returns the first engagement."""
        if self.engaged is not None:
            return self.engaged
        plan = self.plan(int(failed_rotor))
        ref = self.base.sample(t)
        q0 = np.asarray(ref.quaternion, dtype=float)
        body = self.vehicle.body
        force = body.mass_kg * quat_to_matrix(q0).T @ (ref.acceleration_m_s2 + body.gravity_m_s2 * _UP)
        force = force * (plan.thrust_N / np.linalg.norm(force))   # the margin of the plan's thrust
        direction, margin, _ = plan.target(force)
        target = attitude_with_direction_up(q0, direction)
        rotation = quat_log(quat_multiply(quat_conjugate(q0), target))   # body frame of q0
        angle = float(np.linalg.norm(rotation))
        p = self.params
        self.engaged = {"time_s": float(t), "rotor": int(failed_rotor), "direction_body": direction,
                        "margin_N_m": margin, "margin_at_start_N_m": plan.margin(force), "q_start": q0,
                        "q_target": target, "rotation": rotation, "angle_rad": angle,
                        "omega_start": np.asarray(ref.angular_velocity_rad_s, dtype=float),
                        "slew_s": max(p.min_slew_s, 1.875 * angle / p.slew_rate_rad_s)}
        return self.engaged

    def _rotation(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, body rate) of the slew at ``t`` (:meth:`sample`)."""
        e = self.engaged
        big_t = e["slew_s"]
        s = min(1.0, max(0.0, (t - e["time_s"]) / big_t))
        # Quintic Hermite in the rotation vector r of q_start^-1 q: r(0) = 0 with the base's body rate
        # (r' = w0 T), r(1) = R at rest, no acceleration at either end.
        h1 = s - 6.0 * s ** 3 + 8.0 * s ** 4 - 3.0 * s ** 5
        h5 = s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        d1 = 1.0 - 18.0 * s * s + 32.0 * s ** 3 - 15.0 * s ** 4
        d5 = 30.0 * s * s * (1.0 - s) ** 2
        v0 = e["omega_start"] * big_t
        r = h1 * v0 + h5 * e["rotation"]
        r_dot = (d1 * v0 + d5 * e["rotation"]) / big_t if s < 1.0 else np.zeros(3)
        q = quat_multiply(e["q_start"], quat_exp(r))
        return q / np.linalg.norm(q), _right_jacobian(r) @ r_dot

    def sample(self, t: float) -> Reference:
        ref = self.base.sample(t)
        e = self.engaged
        if e is None or t < e["time_s"]:
            return ref
        q, omega = self._rotation(t)
        # The body acceleration by a central difference of the body rate (one-sided at the start).
        before = max(e["time_s"], t - 1e-4)
        acc = (self._rotation(t + 1e-4)[1] - self._rotation(before)[1]) / (t + 1e-4 - before)
        return replace(ref, quaternion=q, angular_velocity_rad_s=omega, angular_acceleration_rad_s2=acc)


def _right_jacobian(r: np.ndarray) -> np.ndarray:
    """The right Jacobian of SO(3) at the rotation vector r: the body rate of exp(r(t)) is J_r(r) r'."""
    theta = float(np.linalg.norm(r))
    k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if theta < 1e-6:
        return np.eye(3) - 0.5 * k
    return (np.eye(3) - (1.0 - math.cos(theta)) / theta ** 2 * k
            + (theta - math.sin(theta)) / theta ** 3 * (k @ k))


# -- hover-attitudes with a rotor failed: attitudes outside the reduced set are declined ------------------
@dataclass(frozen=True)
class HoverAttitudeVerdict:
    """Whether a commanded hover attitude is flown with ``failed`` rotor out, and why not."""

    index: int                 # the attitude's index in the scenario
    accepted: bool
    reason: str                # "" when accepted
    margin_N_m: float          # the least torque margin on the way, N m (pinned rotors of the signs they have)
    due_s: float = math.nan    # when the scenario turns to it, s


def hover_attitude_verdict(plan: FaultAttitudePlan, q_from: np.ndarray, q_to: np.ndarray, mass_kg: float,
                           gravity_m_s2: float, min_margin_N_m: float, index: int = 0,
                           samples: int = 24) -> HoverAttitudeVerdict:
    """Whether hover can turn from ``q_from`` to ``q_to`` (shortest rotation, as the scenario turns) and hold
    there with the rotors left: at every attitude of the way the pinned rotors keep the signs they have at
    ``q_from`` (a reversal of one is uncontrolled and its group has no bias to cover it), stay out of
    their f_min hole and below f_max, and the torque margin (module docstring) stays at least
    ``min_margin_N_m``.  The reason names the first attitude of the way that fails and what fails there."""
    rows = plan.rows
    weight = mass_kg * gravity_m_s2
    rotation = quat_log(quat_multiply(quat_conjugate(q_from), q_to))
    signs = np.where(rows.pinned_thrust(weight * quat_to_matrix(q_from).T @ _UP)[0] >= 0.0, 1.0, -1.0)
    least = math.inf
    for s in np.linspace(0.0, 1.0, samples + 1)[1:]:
        q = quat_multiply(q_from, quat_exp(s * rotation))
        force = weight * quat_to_matrix(q).T @ _UP
        x = rows.pinned_thrust(force)[0]
        where = "there" if s == 1.0 else f"{100 * s:.0f} % of the way"
        for rotor, value, sign in zip(rows.pinned_rotors, x, signs):
            if value * sign < 0.0:
                return HoverAttitudeVerdict(index, False, f"rotor {rotor + 1} would reverse ({value:+.2f} N {where}): "
                                            f"failed rotor {plan.failed}'s group has no bias to cover it", least)
            if abs(value) < rows.f_min_N:
                return HoverAttitudeVerdict(index, False, f"rotor {rotor + 1} in its f_min hole ({value:+.2f} N "
                                            f"{where}, f_min {rows.f_min_N:g} N)", least)
            if abs(value) > rows.f_max_N:
                return HoverAttitudeVerdict(index, False, f"rotor {rotor + 1} beyond f_max ({value:+.2f} N "
                                            f"{where}, f_max {rows.f_max_N:g} N)", least)
        margin = float(rows.margin(force, signs)[0])
        least = min(least, margin)
        if margin < min_margin_N_m:
            return HoverAttitudeVerdict(index, False, f"torque margin {margin:.3f} N m {where}, below "
                                        f"{min_margin_N_m:g} N m", least)
    return HoverAttitudeVerdict(index, True, "", least)


class FaultHoverAttitudes(FaultAttitudeReference):
    """hover-attitudes with a rotor failed: from :meth:`engage` the vehicle first turns to the planned
    attitude (:class:`FaultAttitudeReference`), then at each of the scenario's later attitudes turns there
    (minimum-jerk, the scenario's peak rate) only if :func:`hover_attitude_verdict` accepts the way from the
    attitude it holds; a declined attitude is not flown into, the vehicle holds where it is, and
    ``verdicts`` says why."""

    def __init__(self, base, vehicle: Vehicle, params: FaultAttitudeParams | None = None,
                 min_margin_N_m: float = 0.1) -> None:
        super().__init__(base, vehicle, params)
        if not (math.isfinite(min_margin_N_m) and 0.0 <= min_margin_N_m <= 10.0):
            raise ValueError(f"min_margin_N_m = {min_margin_N_m!r} N m; allowed range [0, 10] N m")
        self.min_margin_N_m = float(min_margin_N_m)
        self.verdicts: list[HoverAttitudeVerdict] = []
        self._turns: list[tuple[float, float, np.ndarray, np.ndarray]] = []   # (start, duration, q0, rotvec)

    def engage(self, t: float, failed_rotor: int) -> dict:
        if self.engaged is not None:
            return self.engaged
        engaged = super().engage(t, failed_rotor)
        plan = self.plan(int(failed_rotor))
        body = self.vehicle.body
        held = engaged["q_target"]
        free_at = t + engaged["slew_s"]
        peak = float(getattr(self.base, "peak_rate_rad_s", self.params.slew_rate_rad_s))
        for index, segment in enumerate(getattr(self.base, "segments", ())):
            if segment.start_s < t:
                continue
            target = self.base.attitudes[index]
            if segment.start_s < free_at:
                self.verdicts.append(HoverAttitudeVerdict(index, False, "still turning to the last attitude",
                                                          math.nan, segment.start_s))
                continue
            verdict = replace(hover_attitude_verdict(plan, held, target, body.mass_kg, body.gravity_m_s2,
                                                     self.min_margin_N_m, index), due_s=segment.start_s)
            self.verdicts.append(verdict)
            if verdict.accepted:
                rotation = quat_log(quat_multiply(quat_conjugate(held), target))
                duration = max(1.0, 1.875 * float(np.linalg.norm(rotation)) / peak)
                self._turns.append((segment.start_s, duration, held, rotation))
                held = quat_multiply(held, quat_exp(rotation))
                free_at = segment.start_s + duration
        return engaged

    def sample(self, t: float) -> Reference:
        turn = None
        for entry in self._turns:
            if entry[0] <= t:
                turn = entry
        if turn is None:
            return super().sample(t)
        start, duration, q0, rotation = turn
        s = min(1.0, (t - start) / duration)
        # Minimum-jerk angle (the scenario's own profile): theta = |R| (10 s^3 - 15 s^4 + 6 s^5).
        angle = float(np.linalg.norm(rotation))
        axis = rotation / angle if angle > 1e-12 else np.zeros(3)
        theta = angle * s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        rate = angle * 30.0 * s * s * (1.0 - s) ** 2 / duration
        acc = angle * 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / duration ** 2
        q = quat_multiply(q0, quat_exp(axis * theta))
        ref = self.base.sample(t)
        return replace(ref, quaternion=q / np.linalg.norm(q), angular_velocity_rad_s=rate * axis,
                       angular_acceleration_rad_s2=acc * axis)
