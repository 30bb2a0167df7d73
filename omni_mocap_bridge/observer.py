"""Luenberger observer of the vehicle's pose and its prediction over the loop latency (seed 000 §VI-A).

The motion capture system measures the pose at 200 Hz; a Luenberger observer
estimates position, velocity and attitude, and the off-board controllers run on
the estimate predicted forward by the closed-loop latency (39 ms) "using the
commands sent meanwhile".

Model (what the observer integrates between poses), with the last commands
the off-board controllers sent (:meth:`LuenbergerObserver.record_command`):

    p' = v,   v' = R_bw(q) f_cmd / m + g_world          (eq. 53 with the commanded body thrust)
    q' = 1/2 q (x) [0, w_cmd + b]                       (eq. 50 with the commanded body rate)

``b`` is a slowly varying body-rate offset estimated from the attitude error
(it absorbs the inner loop's lag and any rate the commands do not explain; with
no commands at all it is the rate itself).  Until the first command arrives the
translational model is a constant-velocity one.  A command recorded at ``t``
is taken to act on the vehicle from ``t + prediction_horizon_s``: the horizon
is the time from sending a command to its effect.

Correction at each pose (capture time ``t_k``, interval ``T`` since the last one),
per position axis and for the attitude (rotation-vector error in body axes)::

    r = p_meas - p            p += l1 r       v += l2 r
    d = log(q^-1 (x) q_meas)  q = q (x) exp(l1 d)   b += l2 d

with ``l1 = 1 - z^2``, ``l2 = (1 - z)^2 / T``, ``z = exp(-bandwidth T)``: the
discrete error dynamics of the sampled double integrator then have a double
pole at ``z`` (bandwidth in rad/s, critically damped), for any ``T``; a long gap
(a dropout) tends to the deadbeat correction instead of blowing up.

Timing: the filtered state lives at the capture time of the last pose
(:meth:`raw_estimate`).  :meth:`estimate` propagates it to any later time with
the recorded commands; :meth:`predict` returns it at ``t_now + prediction_horizon_s``,
the time the command computed now will act (the pose's own transport delay is
bridged by its capture time stamp, so set ``prediction_horizon_s`` to the part
of the loop latency after the controllers).  Poses that are not finite, have a
zero quaternion or are not newer than the last one are rejected and counted
(``rejected_poses``); they never touch the state.  Without poses the observer
coasts on the model; :meth:`is_stale` says when the last pose is older than
``stale_after_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from omni_model.jit import KernelLoader
from omni_model.params import ParameterError, from_mapping, spec, validate
from omni_model.state import RigidBodyState


@dataclass(frozen=True)
class ObserverParams:
    """Observer bandwidths, prediction and staleness (module docstring)."""

    position_bandwidth_rad_s: float = spec("double pole of the position/velocity error dynamics", "rad/s",
                                           0.0, 1000.0, exclusive_minimum=True, default=20.0)
    attitude_bandwidth_rad_s: float = spec("double pole of the attitude/rate-offset error dynamics", "rad/s",
                                           0.0, 1000.0, exclusive_minimum=True, default=20.0)
    prediction_horizon_s: float = spec("prediction horizon: time from sending a command to its effect (§VI-A: 39 ms)",
                                       "s", 0.0, 1.0, default=0.039)
    stale_after_s: float = spec("the estimate is stale when the last pose is older than this; at least two "
                                "periods of the 200 Hz pose stream (a shorter one is stale between two poses)",
                                "s", 0.01, 10.0, default=0.1)
    propagation_step_s: float = spec("largest step when integrating the model; at least 0.1 ms (the prediction "
                                     "takes horizon / step steps every 20 ms)", "s", 1e-4, 0.1, default=0.005)

    def __post_init__(self) -> None:
        validate(self, "observer.")


def load_observer_params(path: str | Path, node: str = "mocap_bridge") -> ObserverParams:
    """The ``observer:`` section of the node's section of a params file (``params/sim.yaml`` layout)."""
    from omni_model.params_yaml import load_document, node_section

    params = node_section(load_document(path), node, path)
    if "observer" not in params:
        raise ParameterError(f"{path}: no {node}.ros__parameters.observer section")
    return from_mapping(ObserverParams, params["observer"] or {}, f"{path}: observer: ")


# -- float quaternion helpers (w, x, y, z), Hamilton product; numpy is slower at this size
def _qmul(a: tuple, b: tuple) -> tuple:
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _qexp(x: float, y: float, z: float) -> tuple:
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * x, s * y, s * z)


def _qlog(q: tuple) -> tuple:
    """Rotation vector of the shortest rotation q represents."""
    q0, q1, q2, q3 = q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
    n = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3)
    if n < 1e-12:
        return (2.0 * q1, 2.0 * q2, 2.0 * q3)
    k = 2.0 * math.atan2(n, q0) / n
    return (k * q1, k * q2, k * q3)


def _qnorm(q: tuple) -> tuple:
    k = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] * k, q[1] * k, q[2] * k, q[3] * k)


def _floats(values) -> list:
    """A flat sequence as Python floats (ndarray.tolist is the cheap path; nested input fails later)."""
    if type(values) is np.ndarray:
        return values.astype(float, copy=False).tolist() if values.dtype != np.float64 else values.tolist()
    return [float(x) for x in values]


def _gains(bandwidth_rad_s: float, interval_s: float) -> tuple[float, float]:
    """Discrete Luenberger gains (l1, l2) placing a double pole at exp(-bandwidth T)."""
    interval_s = max(interval_s, 1e-6)
    z = math.exp(-bandwidth_rad_s * interval_s)
    return 1.0 - z * z, (1.0 - z) ** 2 / interval_s


# ---------------------------------------------------------------------------------------------
# The observer's kernels (numba; a pose update in the interpreter cost ~13 us at 200 Hz): the
# filtered state is a float64 vector (t, p, v, q, b: 14) and the commands two arrays (acting
# times; thrust and rate), so one call does a whole update or estimate.  The quaternion helpers
# are the very functions above, compiled; the discrete gains come from the memoised _gains in
# Python.  tests/unit/omni_mocap_bridge/test_observer_kernel.py runs them compiled and by the interpreter, and against
# the former tuple-based class (tests/oracles/observer_reference.py), bit for bit.

_k_qmul = _qmul
_k_qexp = _qexp
_k_qlog = _qlog
_k_qnorm = _qnorm

# update status
_K_OK, _K_BAD_INPUT, _K_ZERO_QUATERNION, _K_NOT_NEWER = 0, 1, 2, 3


def _k_count_le(times, count, x):  # pragma: no cover (compiled)
    """bisect.bisect_right(times[:count], x) for sorted times."""
    lo = 0
    hi = count
    while lo < hi:
        mid = (lo + hi) // 2
        if x < times[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


def _k_propagate(f, t_end, times, cmds, count, g, inv_m, h_max, out):  # pragma: no cover (compiled)
    """LuenbergerObserver._propagate: ``f`` (t, p, v, q, b) to ``t_end`` into ``out``."""
    t = f[0]
    px = f[1]
    py = f[2]
    pz = f[3]
    vx = f[4]
    vy = f[5]
    vz = f[6]
    q = (f[7], f[8], f[9], f[10])
    bx = f[11]
    by = f[12]
    bz = f[13]
    gx = g[0]
    gy = g[1]
    gz = g[2]
    index = _k_count_le(times, count, t + 1e-12) - 1
    while t < t_end - 1e-12:
        segment_end = t_end
        if index + 1 < count and times[index + 1] < segment_end:
            segment_end = max(times[index + 1], t)
        if index >= 0:
            fx = cmds[index, 0]
            fy = cmds[index, 1]
            fz = cmds[index, 2]
            wx = cmds[index, 3] + bx
            wy = cmds[index, 4] + by
            wz = cmds[index, 5] + bz
            has_thrust = True
        else:
            fx = 0.0
            fy = 0.0
            fz = 0.0
            wx = 0.0 + bx
            wy = 0.0 + by
            wz = 0.0 + bz
            has_thrust = False
        span = segment_end - t
        n = max(1, int(math.ceil(span / h_max - 1e-9)))
        h = span / n
        s0, s1, s2, s3 = _k_qexp(wx * h, wy * h, wz * h)
        r0, r1, r2, r3 = _k_qexp(0.5 * wx * h, 0.5 * wy * h, 0.5 * wz * h)
        q0, q1, q2, q3 = q
        for _ in range(n):
            if has_thrust:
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
                ax = 0.0
                ay = 0.0
                az = 0.0
            px += h * (vx + 0.5 * h * ax)
            py += h * (vy + 0.5 * h * ay)
            pz += h * (vz + 0.5 * h * az)
            vx += h * ax
            vy += h * ay
            vz += h * az
            a0 = q0 * s0 - q1 * s1 - q2 * s2 - q3 * s3
            a1 = q0 * s1 + q1 * s0 + q2 * s3 - q3 * s2
            a2 = q0 * s2 - q1 * s3 + q2 * s0 + q3 * s1
            a3 = q0 * s3 + q1 * s2 - q2 * s1 + q3 * s0
            q0 = a0
            q1 = a1
            q2 = a2
            q3 = a3
        q = _k_qnorm((q0, q1, q2, q3))
        t = segment_end
        if index + 1 < count and times[index + 1] <= t + 1e-12:
            index += 1
            while index + 1 < count and times[index + 1] <= t + 1e-12:
                index += 1
    out[0] = t_end
    out[1] = px
    out[2] = py
    out[3] = pz
    out[4] = vx
    out[5] = vy
    out[6] = vz
    out[7] = q[0]
    out[8] = q[1]
    out[9] = q[2]
    out[10] = q[3]
    out[11] = bx
    out[12] = by
    out[13] = bz


def _k_prune(f, times, cmds, counts):  # pragma: no cover (compiled)
    """LuenbergerObserver._prune on the arrays (``counts[0]`` commands)."""
    count = counts[0]
    if count < 2:
        return
    index = _k_count_le(times, count, f[0] + 1e-12) - 1
    if index > 0:
        for i in range(index, count):
            times[i - index] = times[i]
            for j in range(6):
                cmds[i - index, j] = cmds[i, j]
        counts[0] = count - index


def _k_update(f, initialized, times, cmds, counts, t, p, qm, l1p, l2p, l1q, l2q, g, inv_m,
              h_max):  # pragma: no cover (compiled)
    """LuenbergerObserver.update_pose after the Python checks of type and length: a status _K_*."""
    if not math.isfinite(t):
        return _K_BAD_INPUT
    for j in range(3):
        if not math.isfinite(p[j]):
            return _K_BAD_INPUT
    for j in range(4):
        if not math.isfinite(qm[j]):
            return _K_BAD_INPUT
    q0 = qm[0]
    q1 = qm[1]
    q2 = qm[2]
    q3 = qm[3]
    norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if norm < 1e-9:
        return _K_ZERO_QUATERNION
    q = (q0 / norm, q1 / norm, q2 / norm, q3 / norm)
    if not initialized:
        f[0] = t
        f[1] = p[0]
        f[2] = p[1]
        f[3] = p[2]
        for j in range(3):
            f[4 + j] = 0.0
            f[11 + j] = 0.0
        f[7] = q[0]
        f[8] = q[1]
        f[9] = q[2]
        f[10] = q[3]
        _k_prune(f, times, cmds, counts)
        return _K_OK
    if t <= f[0]:
        return _K_NOT_NEWER
    prior = np.empty(14)
    _k_propagate(f, t, times, cmds, counts[0], g, inv_m, h_max, prior)
    r0 = p[0] - prior[1]
    r1 = p[1] - prior[2]
    r2 = p[2] - prior[3]
    pq = (prior[7], prior[8], prior[9], prior[10])
    conj = (pq[0], -pq[1], -pq[2], -pq[3])
    d = _k_qlog(_k_qmul(conj, q))
    new_q = _k_qnorm(_k_qmul(pq, _k_qexp(l1q * d[0], l1q * d[1], l1q * d[2])))
    f[0] = t
    f[1] = prior[1] + l1p * r0
    f[2] = prior[2] + l1p * r1
    f[3] = prior[3] + l1p * r2
    f[4] = prior[4] + l2p * r0
    f[5] = prior[5] + l2p * r1
    f[6] = prior[6] + l2p * r2
    f[7] = new_q[0]
    f[8] = new_q[1]
    f[9] = new_q[2]
    f[10] = new_q[3]
    f[11] = prior[11] + l2q * d[0]
    f[12] = prior[12] + l2q * d[1]
    f[13] = prior[13] + l2q * d[2]
    _k_prune(f, times, cmds, counts)
    return _K_OK


def _k_update_rows(f, initialized, times, cmds, counts, rows, start, gains, g, inv_m,
                   h_max):  # pragma: no cover (compiled)
    """_k_update for rows[start:] (t, p, q) with their gains (l1p, l2p, l1q, l2q) in order, up to the first
    row it rejects: returns that row's index (rows.shape[0] when none was)."""
    for j in range(start, rows.shape[0]):
        status = _k_update(f, initialized, times, cmds, counts, rows[j, 0], rows[j, 1:4], rows[j, 4:8], gains[j, 0],
                           gains[j, 1], gains[j, 2], gains[j, 3], g, inv_m, h_max)
        if status != _K_OK:
            return j
        initialized = True
    return rows.shape[0]


def _k_estimate(f, t, times, cmds, count, g, inv_m, h_max, out):  # pragma: no cover (compiled)
    """LuenbergerObserver.estimate (t finite): (p, v, q, rate) at max(t, f.t) into ``out`` (13)."""
    state = np.empty(14)
    if t > f[0]:
        _k_propagate(f, t, times, cmds, count, g, inv_m, h_max, state)
    else:
        for j in range(14):
            state[j] = f[j]
    at = t if t > f[0] else f[0]    # max(t, f.t)
    index = _k_count_le(times, count, at + 1e-12) - 1
    for j in range(10):
        out[j] = state[1 + j]
    for j in range(3):
        rate = cmds[index, 3 + j] if index >= 0 else 0.0
        out[10 + j] = rate + state[11 + j]


_K_NAMES = ("_k_qmul", "_k_qexp", "_k_qlog", "_k_qnorm", "_k_count_le", "_k_propagate", "_k_prune", "_k_update",
            "_k_update_rows", "_k_estimate")


def _k_warm_up() -> None:
    f = np.zeros(14)
    f[7] = 1.0
    times = np.zeros(4)
    cmds = np.zeros((4, 6))
    counts = np.zeros(1, dtype=np.int64)
    g = np.array([0.0, 0.0, -9.81])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    p = np.zeros(3)
    globals()["_k_update"](f, False, times, cmds, counts, 0.0, p, q, 0.5, 0.5, 0.5, 0.5, g, 1.0, 0.005)
    globals()["_k_update"](f, True, times, cmds, counts, 0.005, p, q, 0.5, 0.5, 0.5, 0.5, g, 1.0, 0.005)
    globals()["_k_estimate"](f, 0.01, times, cmds, 0, g, 1.0, 0.005, np.empty(13))
    rows = np.zeros((2, 8))
    rows[:, 0] = (0.01, 0.015)
    rows[:, 4] = 1.0
    globals()["_k_update_rows"](f, True, times, cmds, counts, rows, 0, np.full((2, 4), 0.5), g, 1.0, 0.005)


LOADER = KernelLoader(globals(), _K_NAMES, "_k_update", "OMNI_SIM_NO_NUMBA", "observer", _k_warm_up)


def load_kernels() -> str | None:
    """Compile the observer kernels (once); None on success, else why they run uncompiled."""
    LOADER.load()
    return LOADER.error


class LuenbergerObserver:
    """Pose observer with latency prediction (module docstring).

    One source: the state lives in arrays (t, p, v, q, b: 14 floats; the commands' acting times and
    values) and each update or estimate is one call of the kernels above -- compiled when numba
    loads, else the same functions run by the interpreter.
    """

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
        LOADER.load()   # compiled kernels, or the same functions run by the interpreter
        self.reset()

    def reset(self) -> None:
        self._f = np.zeros(14)
        self._initialized = False
        self._last_pose_time = None
        self._times = np.zeros(16)
        self._cmd_values = np.zeros((16, 6))
        self._counts = np.zeros(1, dtype=np.int64)
        self._gvec = np.array(self._g)
        self._inv_m = 1.0 / self.mass_kg

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def estimate_time_s(self) -> float | None:
        return float(self._f[0]) if self._initialized else None

    def is_stale(self, t_now: float) -> bool:
        """True if no pose was captured within ``stale_after_s`` before ``t_now`` (or none ever)."""
        return self._last_pose_time is None or t_now - self._last_pose_time > self.params.stale_after_s

    def record_command(self, t: float, thrust_body_N: Sequence[float], omega_cmd_body: Sequence[float]) -> bool:
        try:
            f = _floats(thrust_body_N)
            w = _floats(omega_cmd_body)
            t = float(t)
            ok = len(f) == 3 and len(w) == 3 and all(map(math.isfinite, (*f, *w, t)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            self.rejected_commands += 1
            return False
        acting = t + self.params.prediction_horizon_s
        count = int(self._counts[0])
        if count and acting < self._times[count - 1]:
            self.rejected_commands += 1
            return False
        if count == self._times.size:
            self._times = np.concatenate((self._times, np.zeros(count)))
            self._cmd_values = np.concatenate((self._cmd_values, np.zeros((count, 6))))
        self._times[count] = acting
        self._cmd_values[count] = (*f, *w)
        self._counts[0] = count + 1
        return True

    def update_pose(self, t_capture: float, position: Sequence[float], quaternion: Sequence[float]) -> bool:
        p, q = position, quaternion
        if not (type(t_capture) is float and type(p) is np.ndarray and p.dtype == np.float64 and p.shape == (3,)
                and type(q) is np.ndarray and q.dtype == np.float64 and q.shape == (4,)):
            try:
                t_capture = float(t_capture)
                p = np.array(_floats(position), dtype=float)
                q = np.array(_floats(quaternion), dtype=float)
                ok = p.shape == (3,) and q.shape == (4,)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                self.rejected_poses += 1
                return False
        t = t_capture
        l1p = l2p = l1q = l2q = 0.0
        if self._initialized and t > self._f[0] and math.isfinite(t):
            interval = t - self._last_pose_time
            l1p, l2p = self._gains(self.params.position_bandwidth_rad_s, interval)
            l1q, l2q = self._gains(self.params.attitude_bandwidth_rad_s, interval)
        status = _k_update(self._f, self._initialized, self._times, self._cmd_values, self._counts, t, p, q, l1p, l2p,
                           l1q, l2q, self._gvec, self._inv_m, self.params.propagation_step_s)
        if status != _K_OK:
            self.rejected_poses += 1
            return False
        self._initialized = True
        self._last_pose_time = t
        return True

    def update_poses(self, rows: np.ndarray) -> int:
        """:meth:`update_pose` for each row (t, p (3), q (4)) of a float64 (k, 8) array, in order, in one
        kernel call (the gains of each row from the memoised :meth:`_gains`); returns how many were used."""
        rows = np.ascontiguousarray(rows, dtype=float)
        count = rows.shape[0]
        if rows.ndim != 2 or rows.shape[1] != 8:
            raise ValueError(f"rows of shape {rows.shape}; allowed: (k, 8) = (t, p, q) per pose")
        times = rows[:, 0].tolist()
        bw_p = self.params.position_bandwidth_rad_s
        bw_q = self.params.attitude_bandwidth_rad_s
        accepted = 0
        start = 0
        while start < count:
            # Gains for every row from ``start`` as if each were used (a rejected one restarts the rest).
            gains = np.zeros((count, 4))
            last = self._last_pose_time
            f_t = float(self._f[0]) if self._initialized else None
            for j in range(start, count):
                t = times[j]
                if f_t is not None and t > f_t and math.isfinite(t):
                    interval = t - last
                    gains[j, 0], gains[j, 1] = self._gains(bw_p, interval)
                    gains[j, 2], gains[j, 3] = self._gains(bw_q, interval)
                last = f_t = t
            stop = _k_update_rows(self._f, self._initialized, self._times, self._cmd_values, self._counts, rows,
                                  start, gains, self._gvec, self._inv_m, self.params.propagation_step_s)
            if stop > start:
                self._initialized = True
                self._last_pose_time = times[stop - 1]
                accepted += stop - start
            if stop < count:
                self.rejected_poses += 1
            start = stop + 1
        return accepted

    def raw_estimate(self) -> RigidBodyState:
        self._require()
        return self._state_at(float(self._f[0]))

    def estimate(self, t: float) -> RigidBodyState:
        self._require()
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s; allowed: finite")
        return self._state_at(float(t))

    def predict(self, t_now: float) -> RigidBodyState:
        """The state at ``t_now + prediction_horizon_s`` (when a command computed now acts)."""
        return self.estimate(t_now + self.params.prediction_horizon_s)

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

    def _require(self):
        if not self._initialized:
            raise RuntimeError("observer has no pose yet; check .initialized first")
        return self._f

    def _state_at(self, t: float) -> RigidBodyState:
        out = np.empty(13)
        _k_estimate(self._f, t, self._times, self._cmd_values, int(self._counts[0]), self._gvec, self._inv_m,
                    self.params.propagation_step_s, out)
        return RigidBodyState(out[0:3], out[3:6], out[6:10], out[10:13])


def make_observer(params: ObserverParams | None = None, mass_kg: float = 1.0,
                  gravity: float | Sequence[float] = 9.81) -> LuenbergerObserver:
    """The observer (its kernels compiled when numba loads and OMNI_SIM_NO_NUMBA is unset)."""
    return LuenbergerObserver(params, mass_kg, gravity)
