"""Rotor-configuration design analysis (seed 000 §II): attainable sets and eq. 9.

Three things, all exact up to floating point:

* :func:`zonotope_inradius` -- the simplified attainable set eq. 5,
  ``V~ = {B~ f : |f_i| <= f_max}``, is a zonotope in R^6.  Each of its facets
  lies in a hyperplane spanned by five columns of ``B~`` (eq. 10, footnote 3);
  with unit normal ``u`` the facet's offset is the support value
  ``h(u) = f_max * sum_j |u . b_j|`` and the inradius is the smallest offset.
* :func:`attainable_summary` -- the sections of the convex attainable set
  ``V_conv`` (eq. 16, ``|f_i| <= f_max - 2 f_min`` with the drag map B of
  eq. 15) that Fig. 6 shows: thrusts at zero torque, torques at a fixed thrust.
  A section ``{B_free f : B_fixed f = w, |f_i| <= c}`` is the image of the
  polytope ``{f : B_fixed f = w, |f| <= c}``, whose vertices are its basic
  feasible solutions (N - 3 thrusts at +-c, three solved from the equality).
  All of them are enumerated, mapped, and ``scipy.spatial.ConvexHull`` gives
  the facets; the inradius (largest ball centred at the origin) is the smallest
  facet distance.  The worst thrust direction of the hover torque set is found
  by a multi-start search over the sphere with exact inner values.
* :func:`optimize_configuration` -- eq. 9 for rotor positions on a regular
  solid: maximise the inradius of eq. 5 over the disk normals.  Normals are
  parametrised perpendicular to the positions (one angle per rotor, §II-D:
  every optimum found has ``n_i ⊥ p_i``); the max-min is solved in epigraph
  form by SLSQP on an active set of facets with analytic facet gradients,
  from several random starts.  The singular-value equality of eq. 9
  (``B~ B~^T = (N/3) I``) is checked on the result and reported.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, QhullError

from omni_model.geometry import RotorGeometry, simplified_wrench_map
from omni_model.rotation import quat_exp, quat_to_matrix
from omni_model.solids import solid_vertices, tetrahedron

# A five-column subset whose smallest R-diagonal (QR) is below this spans less
# than a hyperplane: it defines no facet (the facet is found from other subsets).
_DEGENERATE_TOL = 1e-9


# ---------------------------------------------------------------------------
# Zonotope of eq. 5 / eq. 10
# ---------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def facet_subsets(rotor_count: int, dimension: int = 6) -> np.ndarray:
    """All (dimension-1)-subsets of the rotor indices, (C(N, 5), 5) int array (eq. 10)."""
    if rotor_count < dimension:
        raise ValueError(f"rotor_count = {rotor_count} must be at least {dimension} for a full-rank map")
    subsets = np.array(list(itertools.combinations(range(rotor_count), dimension - 1)), dtype=np.intp)
    subsets.setflags(write=False)
    return subsets


@dataclass(frozen=True)
class _FacetData:
    normals: np.ndarray  # (F, d) unit normals u_S
    offsets: np.ndarray  # (F,) sum_j |u_S . b_j|
    projections: np.ndarray  # (F, N) u_S . b_j, exactly zero on S
    q_span: np.ndarray  # (F, d, d-1) orthonormal basis of span(B_S)
    r_span: np.ndarray  # (F, d-1, d-1) with B_S = q_span r_span
    valid: np.ndarray  # (F,) bool, False for rank-deficient subsets


def _facets(b: np.ndarray, subsets: np.ndarray) -> _FacetData:
    """Facet hyperplanes of the zonotope ``b [-1, 1]^N`` spanned by each subset of columns."""
    dimension, count = b.shape
    columns = np.transpose(b[:, subsets], (1, 0, 2))  # (F, d, d-1)
    q, r = np.linalg.qr(columns, mode="complete")
    normals = q[:, :, dimension - 1]
    r_span = r[:, : dimension - 1, :]
    valid = np.min(np.abs(np.diagonal(r_span, axis1=1, axis2=2)), axis=1) > _DEGENERATE_TOL
    projections = normals @ b
    # u . b_k is zero by construction for k in S; make it exactly zero so that
    # sign() below does not pick up rounding noise.
    np.put_along_axis(projections, subsets, 0.0, axis=1)
    offsets = np.abs(projections).sum(axis=1)
    return _FacetData(normals, offsets, projections, q[:, :, : dimension - 1], r_span, valid)


def zonotope_facets(b: np.ndarray, f_max: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 10: unit facet normals A_v (one per +-pair) and offsets b_v of ``{b f : |f_i| <= f_max}``.

    Every facet comes with its mirror image (normal -u, same offset): the set
    is centrally symmetric.  Returns only the rank-5 subsets' hyperplanes.
    """
    b = np.asarray(b, dtype=float)
    if b.ndim != 2 or b.shape[0] > b.shape[1]:
        raise ValueError(f"wrench map must be d x N with N >= d, got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError("wrench map must be finite")
    data = _facets(b, facet_subsets(b.shape[1], b.shape[0]))
    return data.normals[data.valid], f_max * data.offsets[data.valid]


def zonotope_inradius(b: np.ndarray, f_max: float = 1.0) -> float:
    """Radius of the largest origin-centred ball inside ``{b f : |f_i| <= f_max}`` (eq. 9's objective)."""
    _, offsets = zonotope_facets(b, f_max)
    if offsets.size == 0 or np.linalg.matrix_rank(b) < b.shape[0]:
        return 0.0
    return float(np.min(offsets))


def simplified_inradius(geometry: RotorGeometry) -> float:
    """Inradius of eq. 5 for the geometry at unit arm length with f_max = 1 (Fig. 3's r_max)."""
    return zonotope_inradius(simplified_wrench_map(geometry.scaled(1.0)), 1.0)


def singular_values(b: np.ndarray) -> np.ndarray:
    """Singular values of a wrench map, largest first (§II-D: sqrt(N/3) for the optimal designs)."""
    return np.linalg.svd(np.asarray(b, dtype=float), compute_uv=False)


# ---------------------------------------------------------------------------
# Sections of the convex attainable set V_conv (eq. 13-16, Fig. 6)
# ---------------------------------------------------------------------------


def section_vertices(
    b: np.ndarray, fixed_rows: np.ndarray | list[int], fixed_value: np.ndarray, bound: float
) -> np.ndarray:
    """Vertices (superset) of ``{b[free] f : b[fixed] f = fixed_value, |f_i| <= bound}``.

    The constraint polytope in rotor-thrust space has its vertices at basic
    feasible solutions: with k fixed rows, N - k thrusts at +-bound and the
    remaining k solved from the equality.  All C(N, k) 2^(N-k) candidates are
    solved at once; infeasible ones are dropped.  Returns (M, d - k) points.
    """
    b = np.asarray(b, dtype=float)
    fixed_rows = np.asarray(fixed_rows, dtype=np.intp)
    free_rows = np.setdiff1d(np.arange(b.shape[0]), fixed_rows)
    fixed_value = np.asarray(fixed_value, dtype=float).reshape(-1)
    if fixed_value.shape != (fixed_rows.size,):
        raise ValueError(f"fixed_value must have {fixed_rows.size} entries, got {fixed_value.shape}")
    if not bound > 0:
        raise ValueError(f"bound = {bound} must be > 0 (f_max - 2 f_min of eq. 16)")
    count = b.shape[1]
    k = fixed_rows.size
    if math.comb(count, k) * 2 ** (count - k) > 5_000_000:
        raise ValueError(f"{count} rotors: too many basic solutions to enumerate (limit 5e6)")
    m_fixed = b[fixed_rows]
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=count - k)))  # (2^(N-k), N-k)
    points = []
    for basic in itertools.combinations(range(count), k):
        basic = list(basic)
        nonbasic = [i for i in range(count) if i not in basic]
        m_basic = m_fixed[:, basic]
        if abs(np.linalg.det(m_basic)) < 1e-12:
            continue
        thrust = np.empty((signs.shape[0], count))
        thrust[:, nonbasic] = bound * signs
        rhs = fixed_value[None, :] - thrust[:, nonbasic] @ m_fixed[:, nonbasic].T
        thrust[:, basic] = np.linalg.solve(m_basic, rhs.T).T
        feasible = np.all(np.abs(thrust[:, basic]) <= bound * (1.0 + 1e-12), axis=1)
        if np.any(feasible):
            points.append(thrust[feasible] @ b[free_rows].T)
    if not points:
        return np.empty((0, free_rows.size))
    return np.vstack(points)


@dataclass(frozen=True)
class PolytopeInradius:
    """A 3-D polytope from its vertices: facets ``normals . x <= offsets`` and inradius about the origin."""

    inradius: float
    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    hull: ConvexHull | None = field(repr=False, compare=False)


def polytope_inradius(points: np.ndarray) -> PolytopeInradius:
    """Convex hull of ``points`` and the radius of the largest origin-centred ball inside (0 if none)."""
    points = np.asarray(points, dtype=float)
    empty = PolytopeInradius(0.0, points, np.empty((0, points.shape[1])), np.empty(0), None)
    if points.shape[0] <= points.shape[1]:
        return empty
    try:
        hull = ConvexHull(points)
    except QhullError:
        return empty  # flat section: no ball fits
    normals = hull.equations[:, :-1]
    offsets = -hull.equations[:, -1]
    return PolytopeInradius(max(0.0, float(np.min(offsets))), points[hull.vertices], normals, offsets, hull)


def convex_thrust_bound(f_min_N: float, f_max_N: float) -> float:
    """Eq. 16: the symmetric bound f_max - 2 f_min of V_conv."""
    bound = f_max_N - 2.0 * f_min_N
    if bound <= 0:
        raise ValueError(f"f_max - 2 f_min = {bound} N must be > 0 for V_conv (eq. 16)")
    return bound


def thrust_set_at_torque(b: np.ndarray, bound: float, torque: np.ndarray | None = None) -> PolytopeInradius:
    """Attainable thrusts of V_conv at a fixed torque (zero by default): Fig. 6a."""
    torque = np.zeros(3) if torque is None else np.asarray(torque, dtype=float)
    return polytope_inradius(section_vertices(b, [3, 4, 5], torque, bound))


def torque_set_at_thrust(b: np.ndarray, bound: float, thrust: np.ndarray) -> PolytopeInradius:
    """Attainable torques of V_conv at a fixed thrust vector (body frame): Fig. 6b."""
    return polytope_inradius(section_vertices(b, [0, 1, 2], np.asarray(thrust, dtype=float), bound))


def _sphere(angles: np.ndarray) -> np.ndarray:
    theta, phi = angles
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` nearly uniform unit vectors (golden-angle spiral)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    radius = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack((radius * np.cos(phi), radius * np.sin(phi), z))


def worst_thrust_direction(
    b: np.ndarray, bound: float, thrust_N: float, samples: int = 400, refine: int = 12
) -> tuple[float, np.ndarray]:
    """Min over unit d of the torque inradius at thrust ``thrust_N * d`` (Fig. 6b), and that d.

    Each inner value is exact (:func:`torque_set_at_thrust`); the outer
    minimum over the sphere is taken on a Fibonacci grid of ``samples``
    directions, then the best ``refine`` grid points are polished by
    Nelder-Mead in spherical coordinates.
    """
    if thrust_N < 0:
        raise ValueError(f"thrust_N = {thrust_N} must be >= 0")

    def value(direction: np.ndarray) -> float:
        direction = direction / np.linalg.norm(direction)
        return torque_set_at_thrust(b, bound, thrust_N * direction).inradius

    directions = fibonacci_sphere(samples)
    values = np.array([value(d) for d in directions])
    best_value, best_direction = float(np.min(values)), directions[int(np.argmin(values))]
    for index in np.argsort(values)[:refine]:
        d = directions[index]
        start = np.array([np.arccos(np.clip(d[2], -1.0, 1.0)), np.arctan2(d[1], d[0])])
        result = minimize(
            lambda a: value(_sphere(a)), start, method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-10, "initial_simplex": start + 0.05 * np.array([[0, 0], [1, 0], [0, 1]])},
        )
        if result.fun < best_value:
            best_value, best_direction = float(result.fun), _sphere(result.x)
    return best_value, best_direction


@dataclass(frozen=True)
class AttainableSummary:
    """Fig. 6 figures of a vehicle (V_conv, eq. 16, with drag, eq. 15)."""

    thrust_inradius_N: float
    torque_inradius_hover_Nm: float
    torque_inradius_zero_thrust_Nm: float
    worst_hover_thrust_direction: np.ndarray
    hover_thrust_N: float
    rotor_thrust_bound_N: float
    thrust_set: PolytopeInradius = field(repr=False, compare=False)


def attainable_summary(vehicle, samples: int = 400) -> AttainableSummary:
    """Thrust inradius at zero torque, torque inradius at hover thrust (worst direction) and at zero thrust."""
    b = np.asarray(vehicle.wrench_map)
    bound = convex_thrust_bound(vehicle.rotor.f_min_N, vehicle.rotor.f_max_N)
    thrust_set = thrust_set_at_torque(b, bound)
    hover = vehicle.hover_thrust_N
    hover_value, hover_direction = worst_thrust_direction(b, bound, hover, samples=samples)
    zero = torque_set_at_thrust(b, bound, np.zeros(3)).inradius
    return AttainableSummary(thrust_set.inradius, hover_value, zero, hover_direction, hover, bound, thrust_set)
