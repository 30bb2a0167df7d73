"""Rotor geometries and the thrust/torque map (seed 000 §II).

A geometry is a plain record per rotor: position (m, body frame), unit disk
normal and handedness.  Handedness ``h_i = +1`` means a rotor producing
positive thrust spins right-handed about its normal ``n_i``; the rotor's
angular velocity vector is then ``h_i * Omega_i * n_i`` for the signed speed
``Omega_i`` of eq. 42, and its drag torque on the body (eq. 44) is
``-kappa * h_i * f_i * n_i``, i.e. eq. 3's ``kappa_i = -kappa * h_i``.

Built-in geometries:

* ``cubic_octorotor``: eq. 11-12, rotors on the vertices of a cube.  §III-B:
  rotors 1-4 share one handedness and 5-8 the other (opposite rotors,
  ``p_i = -p_j``, differ), which keeps the null vectors eq. 17-18 with drag.
* ``octahedron_hexarotor``: Fig. 3a, rotors on the vertices of an octahedron,
  each normal perpendicular to its position; ``B~`` is ``sqrt(2)`` times an
  orthogonal matrix (all singular values ``sqrt(N/3)``, inradius ``sqrt(2)``).
  It is the six-rotor vehicle of seed 003's simulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from omni_model.params import ParameterError


@dataclass(frozen=True)
class RotorGeometry:
    """Rotor positions, disk normals and handedness of an N-rotor vehicle.

    ``positions_m``: (N, 3) body frame, m.  ``normals``: (N, 3) unit vectors,
    body frame.  ``handedness``: (N,) of +1 / -1 (see module docstring).
    """

    name: str
    positions_m: np.ndarray
    normals: np.ndarray
    handedness: np.ndarray

    def __post_init__(self) -> None:
        positions = np.asarray(self.positions_m, dtype=float)
        normals = np.asarray(self.normals, dtype=float)
        handedness = np.asarray(self.handedness, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ParameterError(f"geometry {self.name}: positions_m must be (N, 3), got {positions.shape}")
        if normals.shape != positions.shape:
            raise ParameterError(f"geometry {self.name}: normals must be {positions.shape}, got {normals.shape}")
        if handedness.shape != (positions.shape[0],):
            raise ParameterError(
                f"geometry {self.name}: handedness must have {positions.shape[0]} entries, got {handedness.shape}"
            )
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(normals))):
            raise ParameterError(f"geometry {self.name}: positions and normals must be finite")
        lengths = np.linalg.norm(normals, axis=1)
        for index, length in enumerate(lengths):
            if length < 1e-9:
                raise ParameterError(
                    f"geometry {self.name}: rotor {index + 1} normal has zero length; allowed: any non-zero vector"
                )
        if not np.all(np.isin(handedness, (-1.0, 1.0))):
            raise ParameterError(f"geometry {self.name}: handedness entries must be +1 or -1, got {handedness}")
        object.__setattr__(self, "positions_m", positions)
        object.__setattr__(self, "normals", normals / lengths[:, None])
        object.__setattr__(self, "handedness", handedness)
        for array in (self.positions_m, self.normals, self.handedness):
            array.setflags(write=False)

    @property
    def rotor_count(self) -> int:
        return int(self.positions_m.shape[0])

    def scaled(self, arm_length_m: float) -> "RotorGeometry":
        """The same geometry with every rotor at ``arm_length_m`` from the centre."""
        radii = np.linalg.norm(self.positions_m, axis=1)
        if np.any(radii < 1e-12):
            raise ParameterError(f"geometry {self.name}: a rotor at the centre cannot be scaled")
        return RotorGeometry(
            self.name, self.positions_m / radii[:, None] * arm_length_m, self.normals, self.handedness
        )


def simplified_wrench_map(geometry: RotorGeometry) -> np.ndarray:
    """Eq. 4: ``B~ = [N; P x N]`` (6 x N), drag neglected."""
    normals = geometry.normals
    moments = np.cross(geometry.positions_m, normals)
    return np.vstack((normals.T, moments.T))


def wrench_map(geometry: RotorGeometry, thrust_to_drag_m: float) -> np.ndarray:
    """Eq. 15: ``B = [N; P x N + N K]`` with ``kappa_i = -kappa * h_i`` (6 x N).

    ``thrust_to_drag_m`` is Table II's ``kappa = c_t / c_f`` (N m per N).
    """
    b = simplified_wrench_map(geometry)
    kappa_i = -thrust_to_drag_m * geometry.handedness
    b[3:, :] += geometry.normals.T * kappa_i
    return b


def cubic_octorotor(arm_length_m: float = 1.0) -> RotorGeometry:
    """Eq. 11-12: the cubic octorotor, positions scaled to ``arm_length_m``."""
    a = 0.5 + 1.0 / np.sqrt(12.0)
    b = 0.5 - 1.0 / np.sqrt(12.0)
    c = 1.0 / np.sqrt(3.0)
    positions = (
        np.array(
            [
                [1, -1, 1, -1, 1, -1, 1, -1],
                [1, 1, -1, -1, 1, 1, -1, -1],
                [1, 1, 1, 1, -1, -1, -1, -1],
            ],
            dtype=float,
        )
        / np.sqrt(3.0)
    )
    normals = np.array(
        [
            [-a, b, -b, a, a, -b, b, -a],
            [b, a, -a, -b, -b, -a, a, b],
            [c, -c, -c, c, c, -c, -c, c],
        ]
    )
    # §III-B: motors 1-4 turn clockwise and 5-8 counter-clockwise for positive
    # thrust.  Clockwise (seen looking along -n onto the disk) is left-handed about n.
    handedness = np.array([-1, -1, -1, -1, 1, 1, 1, 1], dtype=float)
    return RotorGeometry("cubic_octorotor", positions.T * arm_length_m, normals.T, handedness)


def octahedron_hexarotor(arm_length_m: float = 1.0) -> RotorGeometry:
    """Fig. 3a: six rotors on the octahedron's vertices, normals tangential.

    Opposite rotors share a normal and have opposite handedness, like the cube's.
    """
    ex, ey, ez = np.eye(3)
    positions = np.array([ex, -ex, ey, -ey, ez, -ez])
    normals = np.array([ey, ey, ez, ez, ex, ex])
    handedness = np.array([1, -1, 1, -1, 1, -1], dtype=float)
    return RotorGeometry("octahedron_hexarotor", positions * arm_length_m, normals, handedness)


BUILTIN_GEOMETRIES: dict[str, Callable[[float], RotorGeometry]] = {
    "cubic_octorotor": cubic_octorotor,
    "octahedron_hexarotor": octahedron_hexarotor,
}


def geometry_from_yaml(path: str | Path, arm_length_m: float | None = None) -> RotorGeometry:
    """Read a geometry file.

    Format (positions in m, body frame; normals need not be unit length)::

        name: my_hexarotor
        rotors:
          - {position_m: [0.15, 0.0, 0.0], normal: [0, 1, 0], handedness: 1}
          - ...

    If ``arm_length_m`` is given, positions are rescaled to that distance.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"geometry file {path} does not exist") from None
    except yaml.YAMLError as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ParameterError(f"geometry file {path} is not valid YAML: {first}") from None
    if not isinstance(data, dict) or "rotors" not in data:
        raise ParameterError(f"geometry file {path}: expected a mapping with a 'rotors' list")
    rotors = data["rotors"]
    try:
        positions = np.array([r["position_m"] for r in rotors], dtype=float)
        normals = np.array([r["normal"] for r in rotors], dtype=float)
        handedness = np.array([r["handedness"] for r in rotors], dtype=float)
    except (KeyError, TypeError, ValueError) as error:
        raise ParameterError(
            f"geometry file {path}: each rotor needs position_m [x, y, z], normal [x, y, z] and handedness +1/-1 ({error})"
        ) from None
    geometry = RotorGeometry(str(data.get("name", path.stem)), positions, normals, handedness)
    if arm_length_m is None:
        return geometry
    radii = np.linalg.norm(geometry.positions_m, axis=1)
    if np.max(radii) - np.min(radii) > 1e-3 * np.max(radii):  # 0.2 mm on a 0.2 m arm
        # The vehicle model has one arm length (Table II); scaling would move rotors silently.
        raise ParameterError(
            f"geometry file {path}: rotor arms differ ({np.min(radii):.6g} to {np.max(radii):.6g} m from the "
            f"centre); the model scales every arm to one length (rotor.arm_length_m), so give positions at "
            f"one distance from the centre")
    return geometry.scaled(arm_length_m)


def resolve_geometry(name_or_path: str, arm_length_m: float, base_dir: Path | None = None) -> RotorGeometry:
    """A built-in geometry by name, or a geometry YAML file by path, at ``arm_length_m``.

    A relative path is read from ``base_dir`` when given (the vehicle file's directory: a vehicle
    file and its geometry travel together), else from the working directory.
    """
    if name_or_path in BUILTIN_GEOMETRIES:
        return BUILTIN_GEOMETRIES[name_or_path](arm_length_m)
    path = Path(name_or_path).expanduser()
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    if path.suffix in (".yaml", ".yml") or path.exists():
        return geometry_from_yaml(path, arm_length_m)
    raise ParameterError(
        f"unknown geometry {name_or_path!r}; valid: {', '.join(BUILTIN_GEOMETRIES)} or a path to a geometry YAML file"
    )
