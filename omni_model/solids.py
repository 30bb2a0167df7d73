"""Vertices of the regular solids on the unit sphere (seed 000 §II-C, Fig. 2).

Rotors on the vertices of a regular solid (or of several with a common centre)
give a rotationally invariant moment of inertia; §II-C restricts the rotor
positions of eq. 9 to such sets with at least six vertices.  Every function
returns an (N, 3) array of unit vectors; the orientation of a solid is
irrelevant to eq. 9 (its objective and constraints are rotation invariant).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from omni_model.rotation import quat_to_matrix

GOLDEN_RATIO = (1.0 + np.sqrt(5.0)) / 2.0


def _unit(rows: np.ndarray) -> np.ndarray:
    rows = np.asarray(rows, dtype=float)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def _cyclic(triples: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """Every triple with its two cyclic permutations (x, y, z) -> (y, z, x) -> (z, x, y)."""
    out = []
    for x, y, z in triples:
        out.extend([(x, y, z), (y, z, x), (z, x, y)])
    return out


def tetrahedron() -> np.ndarray:
    """4 vertices: alternate corners of the cube (+-1, +-1, +-1) with an even number of minus signs."""
    return _unit([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])


def octahedron() -> np.ndarray:
    """6 vertices +-e_x, +-e_y, +-e_z (Fig. 3a)."""
    ex, ey, ez = np.eye(3)
    return np.array([ex, -ex, ey, -ey, ez, -ez])


def cube() -> np.ndarray:
    """8 vertices in the order of eq. 11 (columns of P)."""
    return _unit([[x, y, z] for z in (1, -1) for y in (1, -1) for x in (1, -1)])


def icosahedron() -> np.ndarray:
    """12 vertices: cyclic permutations of (0, +-1, +-phi)."""
    phi = GOLDEN_RATIO
    base = [(0.0, s1 * 1.0, s2 * phi) for s1 in (1, -1) for s2 in (1, -1)]
    return _unit(_cyclic(base))


def dodecahedron() -> np.ndarray:
    """20 vertices: the cube (+-1, +-1, +-1) and cyclic permutations of (0, +-1/phi, +-phi)."""
    phi = GOLDEN_RATIO
    cube_corners = [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)]
    base = [(0.0, s1 / phi, s2 * phi) for s1 in (1, -1) for s2 in (1, -1)]
    return _unit(cube_corners + _cyclic(base))


def two_tetrahedra(quaternion: np.ndarray | None = None) -> np.ndarray:
    """8 vertices: the tetrahedron and a copy rotated by ``quaternion`` (w, x, y, z) about the common centre.

    With the identity the two coincide (Fig. 3e); the rotation that maps the
    tetrahedron onto its complement gives the cube.
    """
    base = tetrahedron()
    rotation = np.eye(3) if quaternion is None else quat_to_matrix(np.asarray(quaternion, dtype=float))
    return np.vstack((base, base @ rotation.T))


# Name -> vertex function, for `omni design optimize --positions`.
SOLIDS: dict[str, Callable[[], np.ndarray]] = {
    "octahedron": octahedron,
    "cube": cube,
    "icosahedron": icosahedron,
    "dodecahedron": dodecahedron,
    "two-tetrahedra": two_tetrahedra,
}


def solid_vertices(name: str) -> np.ndarray:
    """Vertices of a solid by name; raises ValueError listing the valid names."""
    try:
        return SOLIDS[name]()
    except KeyError:
        raise ValueError(f"unknown rotor position set {name!r}; valid: {', '.join(SOLIDS)}") from None
