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
  every optimum found has ``n_i ⊥ p_i``).  Then B~ B~^T is affine in
  (cos 2 theta_i, sin 2 theta_i) and eq. 9's singular-value equality
  ``B~ B~^T = (N/3) I`` is a fixed set of 10 equations, kept exactly by a
  Gauss-Newton restoration.  The max-min is solved by sequential linear
  programming (trust region, HiGHS) on an active set of facets with
  analytic facet gradients, from several random starts.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import linprog, minimize
from scipy.spatial import ConvexHull, QhullError

from omni_model.geometry import RotorGeometry, simplified_wrench_map
from omni_model.rotation import quat_exp, quat_to_matrix
from omni_model.solids import solid_vertices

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


class SectionVertices:
    """Vertices of sections ``{b[free] f : b[fixed] f = w, |f_i| <= bound}`` for any w (eq. 16 sections).

    The constraint polytope in rotor-thrust space has its vertices at basic
    feasible solutions: with k fixed rows, N - k thrusts at +-bound and the
    remaining k solved from the equality.  For every choice of basic rotors and
    signs the solution is affine in w, so all C(N, k) 2^(N-k) candidates are
    precomputed once; :meth:`points` evaluates them for a w and keeps the
    feasible ones (a superset of the section's vertices).
    """

    def __init__(self, b: np.ndarray, fixed_rows: np.ndarray | list[int], bound: float) -> None:
        b = np.asarray(b, dtype=float)
        fixed_rows = np.asarray(fixed_rows, dtype=np.intp)
        if not bound > 0:
            raise ValueError(f"bound = {bound} must be > 0 (f_max - 2 f_min of eq. 16)")
        count, k = b.shape[1], fixed_rows.size
        if math.comb(count, k) * 2 ** (count - k) > 2_000_000:
            raise ValueError(f"{count} rotors: too many basic solutions to enumerate (limit 2e6)")
        self.bound = float(bound)
        self.k = k
        free_rows = np.setdiff1d(np.arange(b.shape[0]), fixed_rows)
        m_fixed, m_free = b[fixed_rows], b[free_rows]
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=count - k)))
        basic_const, basic_lin, point_const, point_lin = [], [], [], []
        for basic in itertools.combinations(range(count), k):
            basic = list(basic)
            nonbasic = [i for i in range(count) if i not in basic]
            m_basic = m_fixed[:, basic]
            if abs(np.linalg.det(m_basic)) < 1e-12:
                continue
            inverse = np.linalg.inv(m_basic)
            f_nonbasic = bound * signs  # (S, N-k)
            # f_basic = inverse (w - m_fixed[:, nonbasic] f_nonbasic): affine in w.
            const = -(f_nonbasic @ m_fixed[:, nonbasic].T) @ inverse.T  # (S, k)
            basic_const.append(const)
            basic_lin.append(np.broadcast_to(inverse, (signs.shape[0], k, k)))
            # free-row image: m_free[:, nonbasic] f_nb + m_free[:, basic] f_basic
            point_const.append(f_nonbasic @ m_free[:, nonbasic].T + const @ m_free[:, basic].T)
            point_lin.append(np.broadcast_to(m_free[:, basic] @ inverse, (signs.shape[0], free_rows.size, k)))
        self.basic_const = np.vstack(basic_const)
        self.basic_lin = np.concatenate(basic_lin)
        self.point_const = np.vstack(point_const)
        self.point_lin = np.concatenate(point_lin)

    def points(self, w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float).reshape(-1)
        if w.shape != (self.k,):
            raise ValueError(f"fixed value must have {self.k} entries, got {w.shape}")
        basic = self.basic_const + self.basic_lin @ w
        feasible = np.all(np.abs(basic) <= self.bound * (1.0 + 1e-12), axis=1)
        return self.point_const[feasible] + self.point_lin[feasible] @ w


def section_vertices(
    b: np.ndarray, fixed_rows: np.ndarray | list[int], fixed_value: np.ndarray, bound: float
) -> np.ndarray:
    """Vertices (superset) of ``{b[free] f : b[fixed] f = fixed_value, |f_i| <= bound}``; see :class:`SectionVertices`."""
    return SectionVertices(b, fixed_rows, bound).points(fixed_value)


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
    b: np.ndarray, bound: float, thrust_N: float, samples: int = 1000, refine: int = 16
) -> tuple[float, np.ndarray]:
    """Min over unit d of the torque inradius at thrust ``thrust_N * d`` (Fig. 6b), and that d.

    Each inner value is exact (:func:`torque_set_at_thrust`); the outer
    minimum over the sphere is taken on a Fibonacci grid of ``samples``
    directions, then the best ``refine`` grid points are polished by
    Nelder-Mead in spherical coordinates.
    """
    if thrust_N < 0:
        raise ValueError(f"thrust_N = {thrust_N} must be >= 0")
    sections = SectionVertices(b, [0, 1, 2], bound)

    def value(direction: np.ndarray) -> float:
        direction = direction / np.linalg.norm(direction)
        return polytope_inradius(sections.points(thrust_N * direction)).inradius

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
    # True when V_conv is known to be attainable: f_min = 0 (V_conv = V), or
    # the Claim of §II-E (block null space eq. 17-18 and f_max >= 7 f_min).
    convex_set_attainable: bool
    thrust_set: PolytopeInradius = field(repr=False, compare=False)


def reduced_wrench_map(b: np.ndarray, failed: Sequence[int] = ()) -> np.ndarray:
    """Eq. 15 without the columns of the ``failed`` rotors (1-based): the map of the rotors left, a failed
    rotor producing nothing (stopped)."""
    b = np.asarray(b, dtype=float)
    count = b.shape[1]
    for rotor in failed:
        if not (isinstance(rotor, (int, np.integer)) and 1 <= rotor <= count):
            raise ValueError(f"failed rotor = {rotor!r}; allowed range [1, {count}]")
    if len(set(failed)) != len(failed):
        raise ValueError(f"failed rotors {list(failed)} name a rotor twice")
    keep = [i for i in range(count) if i + 1 not in set(failed)]
    return b[:, keep]


def lost_wrench_directions(b: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Unit wrench directions (rows, body [f; t]) no thrusts of ``b`` produce: its left null space (empty when
    the map has rank 6)."""
    u, sigma, _ = np.linalg.svd(np.asarray(b, dtype=float), full_matrices=True)
    rank = int(np.sum(sigma > tolerance * max(1.0, float(sigma[0]) if sigma.size else 1.0)))
    return u[:, rank:].T


def attainable_summary(vehicle, samples: int = 1000, failed: Sequence[int] = ()) -> AttainableSummary:
    """Thrust inradius at zero torque, torque inradius at hover thrust (worst direction) and at zero thrust;
    with ``failed`` rotors (1-based) those of the rotors left (:func:`reduced_wrench_map`)."""
    b = reduced_wrench_map(vehicle.wrench_map, tuple(failed))
    bound = convex_thrust_bound(vehicle.rotor.f_min_N, vehicle.rotor.f_max_N)
    thrust_set = thrust_set_at_torque(b, bound)
    hover = vehicle.hover_thrust_N
    hover_value, hover_direction = worst_thrust_direction(b, bound, hover, samples=samples)
    zero = torque_set_at_thrust(b, bound, np.zeros(3)).inradius
    f_min, f_max = vehicle.rotor.f_min_N, vehicle.rotor.f_max_N
    # With a failed rotor its group has no bias left (eq. 17-18), so the Claim of §II-E no longer applies.
    claim = f_min == 0.0 or (not failed and vehicle.null_space_groups is not None and f_max >= 7.0 * f_min)
    return AttainableSummary(thrust_set.inradius, hover_value, zero, hover_direction, hover, bound, claim, thrust_set)


# ---------------------------------------------------------------------------
# Eq. 9: rotor-configuration optimisation
# ---------------------------------------------------------------------------


def tangent_bases(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 (each (N, 3)) spanning the plane perpendicular to each position."""
    p = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    helper = np.where(np.abs(p[:, [0]]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(p, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(p, e1)
    return e1, e2


def _cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, N) columns a_i x b_i of (N, 3) rows: the moment arms of eq. 4, written out because
    np.cross's axis handling dominated the optimiser's time (it builds B~ thousands of times)."""
    ax, ay, az = a.T
    bx, by, bz = b.T
    return np.array((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx))


class TangentNormals:
    """Design variables of eq. 9 with ``n_i ⊥ p_i``: one angle theta_i per rotor.

    ``n_i = cos(theta_i) e1_i + sin(theta_i) e2_i`` with (e1_i, e2_i) a basis of
    the plane perpendicular to ``p_i``; then ``p_i x n_i`` is a unit vector too
    and every column of B~ has norm sqrt(2), so trace(B~ B~^T) = 2N and equal
    singular values means sqrt(N/3).  With ``rotate_group`` the positions of
    those rotors are additionally rotated by a rotation vector (3 more
    variables): the free relative orientation of two tetrahedra (Fig. 3e).
    """

    def __init__(self, positions: np.ndarray, rotate_group: np.ndarray | None = None) -> None:
        self.base_positions = np.asarray(positions, dtype=float)
        self.rotor_count = self.base_positions.shape[0]
        self.e1, self.e2 = tangent_bases(self.base_positions)
        self.rotate_group = None if rotate_group is None else np.asarray(rotate_group, dtype=np.intp)
        self.size = self.rotor_count + (0 if self.rotate_group is None else 3)

    def _rotations(self, x: np.ndarray) -> np.ndarray:
        """(N, 3, 3) rotation applied to each rotor's base position and tangent basis."""
        rotations = np.repeat(np.eye(3)[None], self.rotor_count, axis=0)
        if self.rotate_group is not None:
            rotations[self.rotate_group] = quat_to_matrix(quat_exp(x[self.rotor_count:]))
        return rotations

    def positions_normals(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta = x[: self.rotor_count]
        rotations = self._rotations(x)
        normals = np.cos(theta)[:, None] * self.e1 + np.sin(theta)[:, None] * self.e2
        positions = np.einsum("nij,nj->ni", rotations, self.base_positions)
        return positions, np.einsum("nij,nj->ni", rotations, normals)

    def wrench_map(self, x: np.ndarray) -> np.ndarray:
        """B~ (eq. 4) of the design x, unit arms."""
        positions, normals = self.positions_normals(x)
        return np.vstack((normals.T, _cross_columns(positions, normals)))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """d B~ / d x_p as (size, 6, N); angles exactly, the rotation vector by central differences."""
        jac = np.zeros((self.size, 6, self.rotor_count))
        theta = x[: self.rotor_count]
        positions = np.einsum("nij,nj->ni", self._rotations(x), self.base_positions)
        rotations = self._rotations(x)
        d_normals = -np.sin(theta)[:, None] * self.e1 + np.cos(theta)[:, None] * self.e2
        d_normals = np.einsum("nij,nj->ni", rotations, d_normals)
        columns = np.vstack((d_normals.T, _cross_columns(positions, d_normals)))
        index = np.arange(self.rotor_count)
        jac[index, :, index] = columns.T
        for k in range(self.rotor_count, self.size):
            step = np.zeros(self.size)
            step[k] = 1e-6
            jac[k] = (self.wrench_map(x + step) - self.wrench_map(x - step)) / 2e-6
        return jac

    def random(self, rng: np.random.Generator) -> np.ndarray:
        x = rng.uniform(-np.pi, np.pi, self.size)
        if self.rotate_group is not None:
            axis = rng.normal(size=3)
            x[self.rotor_count:] = axis / np.linalg.norm(axis) * rng.uniform(0.0, np.pi)
        return x


def facet_offsets_and_gradients(
    b: np.ndarray, jac: np.ndarray, subsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Facet offsets h_S = sum_j |u_S . b_j| of eq. 10 for the given subsets, and dh_S/dx (F, size).

    With unit normal u_S ⊥ b_k (k in S): for j not in S, dh/db_j = sgn(u.b_j) u;
    u moves with the spanning columns, du = B_S a with G_S a = -(u . db_k)_k
    (G_S = B_S^T B_S), so the k in S terms are -y_k u . db_k with
    y = G_S^-1 B_S^T w, w = sum_{j not in S} sgn(u.b_j) b_j.  Invalid
    (rank-deficient) subsets get offset +inf.
    """
    data = _facets(b, subsets)
    signs = np.sign(data.projections)
    w = signs @ b.T  # (F, 6)
    # G_S^-1 B_S^T w = R^-1 Q^T w with B_S = Q R.
    qtw = np.einsum("fij,fi->fj", data.q_span, w)
    safe_r = np.where(data.valid[:, None, None], data.r_span, np.eye(b.shape[0] - 1))
    y = np.linalg.solve(safe_r, qtw[:, :, None])[:, :, 0]
    weights = signs.copy()
    np.put_along_axis(weights, subsets, -y, axis=1)
    # dh/dx_p = sum_j weights_j u . dB_p[:, j]
    grad = np.einsum("fk,pkj,fj->fp", data.normals, jac, weights, optimize=True)
    offsets = np.where(data.valid, data.offsets, np.inf)
    return offsets, grad


def _gram_residual(design: TangentNormals, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9's singular-value equality as B~ B~^T - (N/3) I = 0: upper triangle (21,) and its Jacobian (21, size)."""
    b = design.wrench_map(x)
    jac = design.jacobian(x)
    rows, cols = np.triu_indices(6)
    gram = b @ b.T - (design.rotor_count / 3.0) * np.eye(6)
    d_gram = np.einsum("pij,kj->pik", jac, b)
    d_gram = d_gram + np.transpose(d_gram, (0, 2, 1))
    return gram[rows, cols], d_gram[:, rows, cols].T


def _min_offset(design: TangentNormals, x: np.ndarray, subsets: np.ndarray) -> tuple[float, np.ndarray]:
    data = _facets(design.wrench_map(x), subsets)
    offsets = np.where(data.valid, data.offsets, np.inf)
    return float(np.min(offsets)), offsets


def _equality_basis(design: TangentNormals, rng: np.random.Generator) -> np.ndarray:
    """Orthonormal (21, r) basis of the span of the Gram residual's Jacobian rows.

    With n_i ⊥ p_i the Gram matrix B~ B~^T is affine in (cos 2 theta_i,
    sin 2 theta_i) and equals (N/3) I at z = 0 for a regular solid, so the
    residual always lies in a fixed subspace (r = 10 for every solid: the
    trace and the off-diagonal blocks' antisymmetric part are constant) and
    the equality is the r equations U^T c = 0.  With a rotating group (two
    tetrahedra) the span is simply larger; the caller checks the full c.
    """
    stacked = np.vstack([_gram_residual(design, design.random(rng))[1].T for _ in range(4)])
    _, sv, vt = np.linalg.svd(stacked)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    return vt[:rank].T


def _restore(design: TangentNormals, basis: np.ndarray, x: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, bool]:
    """Gauss-Newton (minimum-norm steps) onto U^T c(x) = 0: eq. 9's singular-value equality."""
    for _ in range(iterations):
        c, jac = _gram_residual(design, x)
        e = basis.T @ c
        if np.max(np.abs(e)) < 1e-13:
            return x, True
        x = x - np.linalg.lstsq(basis.T @ jac, e, rcond=None)[0]
    c, _ = _gram_residual(design, x)
    return x, bool(np.max(np.abs(c)) < 1e-10)


def _slp_maximin(
    design: TangentNormals,
    basis: np.ndarray,
    x: np.ndarray,
    subsets: np.ndarray,
    active_size: int = 150,
    guard_size: int = 2500,
    radius: float = 0.2,
    max_iterations: int = 400,
) -> tuple[np.ndarray, float]:
    """Maximise min_S h_S(x) on {U^T c(x) = 0} by sequential linear programming with a trust region.

    Each step solves the LP ``max t : h_S + g_S dx >= t (S active), J dx = 0,
    |dx|_inf <= radius`` (HiGHS), returns to the constraint manifold with
    :func:`_restore` and is accepted when the minimum improves by at least a
    tenth of the LP's promise.  Max-min optima are typically vertices of the
    linearisation, where this converges fast.  Trial points are judged on a
    guard set (the ``guard_size`` smallest facets at the last full
    evaluation); all C(N, 5) facets are evaluated again every few steps and
    before returning, so the value returned is the exact minimum.
    """
    x, _ = _restore(design, basis, x)
    full = subsets.shape[0] <= guard_size

    def evaluate_all(point: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        value, offsets = _min_offset(design, point, subsets)
        guard = np.argsort(offsets)[:guard_size]
        return value, offsets, guard

    value, offsets, guard = evaluate_all(x)
    guard_offsets = offsets[guard]
    extra = np.empty(0, dtype=np.intp)
    since_full = 0
    for _ in range(max_iterations):
        order = guard[np.argsort(guard_offsets)[:active_size]]
        chosen = np.union1d(order, extra)
        h, g = facet_offsets_and_gradients(design.wrench_map(x), design.jacobian(x), subsets[chosen])
        keep = np.isfinite(h)
        h, g = h[keep], g[keep]
        _, jac_c = _gram_residual(design, x)
        a_eq = np.hstack((basis.T @ jac_c, np.zeros((basis.shape[1], 1))))
        n = x.size
        result = linprog(
            np.append(np.zeros(n), -1.0),
            A_ub=np.hstack((-g, np.ones((g.shape[0], 1)))), b_ub=h,
            A_eq=a_eq, b_eq=np.zeros(a_eq.shape[0]),
            bounds=[(-radius, radius)] * n + [(None, None)], method="highs",
        )
        converged = False
        if result.status != 0:
            radius *= 0.25
            converged = radius < 1e-8
        else:
            predicted = -result.fun - value
            converged = predicted < 1e-11
            if not converged:
                trial, ok = _restore(design, basis, x + result.x[:n])
                if full:
                    trial_value, trial_all, trial_guard = evaluate_all(trial)
                    trial_offsets = trial_all[trial_guard]
                else:
                    trial_guard = guard
                    _, trial_offsets = _min_offset(design, trial, subsets[guard])
                    trial_value = float(np.min(trial_offsets))
                # Facets that fell below the LP's promise join the active set.
                extra = np.union1d(extra, trial_guard[np.argsort(trial_offsets)[:10]])
                actual = trial_value - value
                if ok and actual > 0.1 * predicted:
                    x, value, guard, guard_offsets = trial, trial_value, trial_guard, trial_offsets
                    since_full += 1
                    if actual > 0.75 * predicted and np.max(np.abs(result.x[:n])) > 0.99 * radius:
                        radius = min(2.0 * radius, 1.0)
                else:
                    radius *= 0.25
                    converged = radius < 1e-8
        if not full and (converged or since_full >= 8):
            since_full = 0
            true_value, offsets, guard = evaluate_all(x)
            guard_offsets = offsets[guard]
            if true_value < value - 1e-12:
                # A facet outside the guard set was the minimum: keep going.
                value = true_value
                extra = np.union1d(extra, guard[:10])
                radius = max(radius, 1e-3)
                converged = False
            value = true_value
        if converged:
            break
    final_value, _ = _min_offset(design, x, subsets)
    return x, final_value


@dataclass(frozen=True)
class DesignResult:
    """An eq. 9 solution: unit-arm positions and normals, r_max (f_max = 1), singular values."""

    positions_name: str
    r_max: float
    positions: np.ndarray
    normals: np.ndarray
    singular_values: np.ndarray
    seconds: float
    runs: int  # random starts + basin hops
    best_run: int  # index of the run that gave r_max
    run_values: tuple[float, ...]  # each run's local optimum (-inf if infeasible)

    @property
    def singular_value_residual(self) -> float:
        """max |sigma_i - sqrt(N/3)|: distance from eq. 9's equality constraint."""
        return float(np.max(np.abs(self.singular_values - np.sqrt(self.positions.shape[0] / 3.0))))


# Stopping rule of the random starts.  Eq. 9 has many local optima and which start lands in the
# best basin depends on the last bits of the arithmetic, so a start count tuned until one CPU
# reached Fig. 3 is luck on another.  Instead the starts go on until PATIENCE consecutive starts
# have not improved the best value by more than IMPROVEMENT: with a chance p per start of
# reaching the best basin, the chance of stopping short of it is at most (1 - p)^patience.
# Measured hit rates (share of starts reaching the best value, seeds 0-6): octahedron and cube
# ~0.9, two tetrahedra ~0.25, icosahedron ~0.09; the patience below keeps that chance < 1e-3
# (two tetrahedra 0.75^30 = 2e-4, icosahedron 0.91^100 = 8e-5).
DEFAULT_PATIENCE = {"octahedron": 4, "cube": 6, "two-tetrahedra": 30, "icosahedron": 100, "dodecahedron": 15}
IMPROVEMENT = 1e-6  # r_max units (f_max = 1); Fig. 3 gives three decimals
MAX_STARTS = 2000  # cap of the patience rule, so that a run always ends
# Basin hops after the random starts (see optimize_configuration).
DEFAULT_HOPS = {"dodecahedron": 20}


def design_space(positions_name: str) -> TangentNormals:
    """The eq. 9 design variables for a rotor position set of :mod:`omni_model.solids`."""
    positions = solid_vertices(positions_name)
    if positions_name == "two-tetrahedra":
        return TangentNormals(positions, rotate_group=np.arange(4, 8))
    return TangentNormals(positions)


def local_solution(design: TangentNormals, basis: Any, x0: np.ndarray, subsets: Any) -> tuple[np.ndarray, float]:
    """One local solution of eq. 9 from ``x0`` and its value (-inf off eq. 9's feasible set).

    What a campaign worker runs for ``optimize_configuration(evaluate=...)``: a function of its
    arguments only, so any process can run it.
    """
    x, value = _slp_maximin(design, basis, x0, subsets)
    if np.max(np.abs(_gram_residual(design, x)[0])) > 1e-9:
        value = -np.inf  # the run did not reach eq. 9's feasible set
    return x, float(value)


# evaluate(design, basis, subsets, starts) -> [(x, value)] of local_solution for each start, in order.
Evaluator = Callable[[Any, Any, Any, list], list]


def optimize_configuration(
    positions_name: str,
    starts: int | None = None,
    seed: int = 0,
    progress: Callable[[int, int, float, float], None] | None = None,
    hops: int | None = None,
    patience: int | None = None,
    evaluate: Evaluator | None = None,
    batch: int = 1,
) -> DesignResult:
    """Eq. 9 for rotors on a regular solid (or two tetrahedra): the best of many local solutions.

    Local solutions from random designs -- exactly ``starts`` of them if given, otherwise until
    ``patience`` starts in a row bring no improvement (default per set: DEFAULT_PATIENCE, at most
    MAX_STARTS) -- then ``hops`` basin hops: a few angles of the best design so far are drawn
    afresh and the local solution from there replaces the best one if it is better.
    ``progress(run, runs, best_so_far, elapsed_s)`` is called after every run; ``runs`` is the
    number of runs if nothing improves any more.

    ``evaluate`` (e.g. omni_campaign.engine's, on Dask workers) solves the random starts
    ``batch`` at a time elsewhere.  The starts are drawn from the same generator in the same
    order and their results taken in that order; where the stopping rule ends the starts inside a
    batch, the rest of the batch is dropped and the generator put back to where the sequential
    run would be, so the hops, the result and every reported value are the sequential run's.
    """
    started = time.perf_counter()
    design = design_space(positions_name)
    patience = DEFAULT_PATIENCE.get(positions_name, 20) if patience is None else int(patience)
    hops = DEFAULT_HOPS.get(positions_name, 0) if hops is None else int(hops)
    if starts is not None and int(starts) < 1:
        raise ValueError(f"starts = {starts} must be >= 1")
    if patience < 1:
        raise ValueError(f"patience = {patience} must be >= 1")
    if hops < 0:
        raise ValueError(f"hops = {hops} must be >= 0")
    rng = np.random.default_rng(seed)
    subsets = facet_subsets(design.rotor_count)
    basis = _equality_basis(design, rng)
    best_x, best_value, best_start = None, -np.inf, 0
    values: list[float] = []
    last_gain = -1  # the last start that improved the best value by more than IMPROVEMENT

    def starts_done(count: int) -> bool:
        if starts is not None:
            return count >= int(starts)
        return count >= MAX_STARTS or count - 1 - last_gain >= patience

    def start_budget(count: int) -> int:
        """Random starts made if nothing improves from here on."""
        if starts is not None:
            return int(starts)
        return max(count, min(MAX_STARTS, last_gain + 1 + patience))

    start_count = 0

    def take(run: int, x: np.ndarray, value: float, random_start: bool) -> None:
        nonlocal best_x, best_value, best_start, last_gain, start_count
        values.append(float(value))
        if random_start:
            if value > best_value + IMPROVEMENT:
                last_gain = run
            start_count = run + 1
        if value > best_value + 1e-12:
            best_x, best_value, best_start = x, value, run
        if progress is not None:
            progress(run + 1, start_budget(start_count) + hops, best_value, time.perf_counter() - started)

    if evaluate is not None:
        if batch < 1:
            raise ValueError(f"batch = {batch} must be >= 1")
        while not starts_done(start_count):
            size = batch if starts is None else min(batch, int(starts) - start_count)
            states, x0s = [], []
            for _ in range(size):
                states.append(rng.bit_generator.state)
                x0s.append(design.random(rng))
            for k, (x, value) in enumerate(evaluate(design, basis, subsets, x0s)):
                take(len(values), x, value, True)
                if starts_done(start_count):
                    if k + 1 < size:
                        rng.bit_generator.state = states[k + 1]  # as if the starts after k were never drawn
                    break
    while not starts_done(start_count) or len(values) < start_count + hops:
        random_start = not starts_done(start_count)
        if random_start or best_x is None:
            x0 = design.random(rng)
        else:
            x0 = best_x.copy()
            count = int(rng.integers(2, max(3, design.rotor_count // 4) + 1))
            chosen = rng.choice(design.rotor_count, size=count, replace=False)
            x0[chosen] = rng.uniform(-np.pi, np.pi, count)
        x, value = local_solution(design, basis, x0, subsets)
        take(len(values), x, value, random_start)
    runs = len(values)
    if best_x is None:
        raise ValueError(f"{positions_name}: none of the {runs} runs reached eq. 9's feasible set "
                         f"(sigma_max = sigma_min); give more --starts or another --seed")
    positions, normals = design.positions_normals(best_x)
    b = design.wrench_map(best_x)
    return DesignResult(
        positions_name, float(best_value), positions, normals, singular_values(b),
        time.perf_counter() - started, runs, best_start, tuple(values),
    )
