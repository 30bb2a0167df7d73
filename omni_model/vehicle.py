"""The vehicle: physical parameters (seed 000 Tables I-III) and its rotor geometry.

``load_vehicle(path)`` reads a ``--params-file`` style YAML (``params/vehicle.yaml``)::

    /**:
      ros__parameters:
        vehicle:
          mass_kg: 0.892
          ...

and returns a validated, immutable :class:`Vehicle`.  The same keys, flattened
(``vehicle.rotor.f_max_N``), are the ROS parameters of every node that needs
the vehicle, so the file is loaded by nodes and by tools alike.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from omni_model.geometry import RotorGeometry, resolve_geometry, simplified_wrench_map, wrench_map
from omni_model.params import ParameterError, as_flat_dict, from_mapping, spec, validate

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class BodyParams:
    """Rigid body (Table I)."""

    mass_kg: float = spec("total mass m", "kg", 0.0, 1000.0, exclusive_minimum=True)
    inertia_diag_kg_m2: tuple[float, float, float] = spec(
        "principal moments of inertia (Jxx, Jyy, Jzz), rotors included", "kg m^2", 0.0, 100.0,
        exclusive_minimum=True, length=3,
    )
    gravity_m_s2: float = spec("gravitational acceleration g", "m/s^2", 0.0, 30.0, default=GRAVITY_M_S2)

    def __post_init__(self) -> None:
        validate(self, "vehicle.body.")


@dataclass(frozen=True)
class RotorParams:
    """Rotor and propeller (Tables I-II)."""

    arm_length_m: float = spec("distance ||p_i|| of each rotor from the centre of mass", "m", 0.0, 10.0,
                               exclusive_minimum=True)
    inertia_kg_m2: float = spec("rotor + motor bell moment of inertia J_rot about n_i", "kg m^2", 0.0, 1.0)
    thrust_coefficient: float = spec("c_f of eq. 42, f = c_f sgn(W) W^2", "N/(rad/s)^2", 0.0, 1.0,
                                     exclusive_minimum=True)
    torque_coefficient: float = spec("c_t of eq. 44, drag torque c_t W^2", "N m/(rad/s)^2", 0.0, 1.0)
    f_min_N: float = spec("minimum rotor thrust magnitude f_min (eq. 1)", "N", 0.0, 1000.0)
    f_max_N: float = spec("maximum rotor thrust magnitude f_max (eq. 1)", "N", 0.0, 1000.0,
                          exclusive_minimum=True)

    def __post_init__(self) -> None:
        validate(self, "vehicle.rotor.")
        if self.f_min_N >= self.f_max_N:
            raise ParameterError(
                f"vehicle.rotor.f_min_N = {self.f_min_N} must be below vehicle.rotor.f_max_N = {self.f_max_N}"
            )

    @property
    def thrust_to_drag_m(self) -> float:
        """kappa = c_t / c_f (Table II), N m per N."""
        return self.torque_coefficient / self.thrust_coefficient

    @property
    def speed_min_rad_s(self) -> float:
        """|Omega| at f_min (eq. 42)."""
        return float(np.sqrt(self.f_min_N / self.thrust_coefficient))

    @property
    def speed_max_rad_s(self) -> float:
        """|Omega| at f_max (eq. 42)."""
        return float(np.sqrt(self.f_max_N / self.thrust_coefficient))


@dataclass(frozen=True)
class MotorParams:
    """Brushless motor and ESC (Table III, Fig. 10)."""

    cu2: float = spec("feed-forward voltage coefficient c_u,2 (eq. 49)", "V/(rad/s)^2", 0.0, 1.0)
    cu1: float = spec("feed-forward voltage coefficient c_u,1 (eq. 49)", "V/(rad/s)", 0.0, 1.0)
    cu0: float = spec("feed-forward voltage coefficient c_u,0 (eq. 49)", "V", 0.0, 100.0)
    voltage_gain: float = spec("motor voltage gain k_e/(J_rot R) (eq. 47)", "(rad/s^2)/V", 0.0, 1e6,
                               exclusive_minimum=True)
    battery_voltage_V: float = spec("battery voltage, the largest applicable motor voltage", "V", 0.0, 100.0,
                                    exclusive_minimum=True)
    min_closed_loop_speed_rad_s: float = spec(
        "below this |Omega| the ESC cannot sense back-EMF and commutates open loop (§III-B)", "rad/s", 0.0, 1e4
    )
    delay_s: float = spec("pure delay of the voltage-to-speed response (Fig. 10)", "s", 0.0, 1.0, default=0.0)

    def __post_init__(self) -> None:
        validate(self, "vehicle.motor.")

    def steady_state_voltage(self, speed_rad_s: np.ndarray | float) -> np.ndarray | float:
        """Eq. 49: u_bar(|Omega|) = c_u2 W^2 + c_u1 |W| + c_u0 (reversal by commutation, not sign of u)."""
        w = np.abs(speed_rad_s)
        return self.cu2 * w * w + self.cu1 * w + self.cu0


@dataclass(frozen=True)
class Vehicle:
    """A validated vehicle: parameters, geometry and the maps derived from them."""

    name: str
    body: BodyParams
    rotor: RotorParams
    motor: MotorParams
    geometry: RotorGeometry

    def __post_init__(self) -> None:
        rank = int(np.linalg.matrix_rank(self.wrench_map, tol=1e-9))
        if rank < 6:
            raise ParameterError(
                f"vehicle {self.name}: geometry {self.geometry.name} gives a thrust/torque map of rank {rank}; "
                "allowed: rank 6 (full thrust and torque authority)"
            )

    # -- basic quantities -------------------------------------------------
    @property
    def rotor_count(self) -> int:
        return self.geometry.rotor_count

    @property
    def mass_kg(self) -> float:
        return self.body.mass_kg

    @property
    def inertia(self) -> np.ndarray:
        """J = diag(Jxx, Jyy, Jzz), kg m^2, body frame."""
        return np.diag(self.body.inertia_diag_kg_m2)

    @property
    def gravity_world(self) -> np.ndarray:
        """Gravitational acceleration acting on the vehicle, world frame (z up)."""
        return np.array([0.0, 0.0, -self.body.gravity_m_s2])

    @property
    def hover_thrust_N(self) -> float:
        return self.body.mass_kg * self.body.gravity_m_s2

    # -- maps -------------------------------------------------------------
    @functools.cached_property
    def wrench_map(self) -> np.ndarray:
        """Eq. 15: B (6 x N), wrench (f, t) in body frame per rotor thrust, drag included."""
        b = wrench_map(self.geometry, self.rotor.thrust_to_drag_m)
        b.setflags(write=False)
        return b

    @functools.cached_property
    def simplified_wrench_map(self) -> np.ndarray:
        """Eq. 4: B~ (6 x N), drag neglected."""
        b = simplified_wrench_map(self.geometry)
        b.setflags(write=False)
        return b

    @functools.cached_property
    def wrench_map_pinv(self) -> np.ndarray:
        """Eq. 73: B^+ = B^T (B B^T)^-1 (N x 6)."""
        b = self.wrench_map
        pinv = b.T @ np.linalg.inv(b @ b.T)
        pinv.setflags(write=False)
        return pinv

    @functools.cached_property
    def null_space(self) -> np.ndarray:
        """Orthonormal basis (N x (N-6)) of the null space of B."""
        _, _, vt = np.linalg.svd(self.wrench_map)
        basis = vt[6:].T.copy()
        basis.setflags(write=False)
        return basis

    @functools.cached_property
    def null_space_groups(self) -> tuple[tuple[int, ...], ...] | None:
        """Rotor groups whose indicator vectors span the null space, or None.

        For the cubic octorotor this is ((0, 1, 2, 3), (4, 5, 6, 7)): eq. 17-18.
        A rotor belongs to a group when its row of the null-space basis equals the
        group's; the structure holds when there are exactly N-6 groups, none of them
        the zero row.
        """
        basis = self.null_space
        k = basis.shape[1]
        if k == 0:
            return None
        groups: list[list[int]] = []
        representatives: list[np.ndarray] = []
        for index, row in enumerate(basis):
            if np.linalg.norm(row) < 1e-9:
                return None
            for group, rep in zip(groups, representatives):
                if np.allclose(row, rep, atol=1e-9):
                    group.append(index)
                    break
            else:
                groups.append([index])
                representatives.append(row)
        if len(groups) != k:
            return None
        indicators = np.zeros((self.rotor_count, k))
        for column, group in enumerate(groups):
            indicators[group, column] = 1.0
        if np.max(np.abs(self.wrench_map @ indicators)) > 1e-9:
            return None
        return tuple(tuple(g) for g in groups)

    @functools.cached_property
    def singular_values(self) -> np.ndarray:
        """Singular values of B~ (eq. 4) for the geometry normalised to unit arms (§II-D)."""
        unit = simplified_wrench_map(self.geometry.scaled(1.0))
        return np.linalg.svd(unit, compute_uv=False)

    # -- conversions ------------------------------------------------------
    def thrust_to_speed(self, thrust_N: np.ndarray) -> np.ndarray:
        """Eq. 79: Omega = sgn(f) sqrt(|f| / c_f)."""
        thrust_N = np.asarray(thrust_N, dtype=float)
        return np.where(thrust_N >= 0, 1.0, -1.0) * np.sqrt(np.abs(thrust_N) / self.rotor.thrust_coefficient)

    def speed_to_thrust(self, speed_rad_s: np.ndarray) -> np.ndarray:
        """Eq. 42: f = c_f sgn(Omega) Omega^2."""
        speed_rad_s = np.asarray(speed_rad_s, dtype=float)
        return self.rotor.thrust_coefficient * np.where(speed_rad_s >= 0, 1.0, -1.0) * speed_rad_s**2

    def rotor_angular_momentum(self, speed_rad_s: np.ndarray) -> np.ndarray:
        """sum_i J_rot h_i Omega_i n_i (eq. 54/68), body frame, kg m^2/s."""
        speed_rad_s = np.asarray(speed_rad_s, dtype=float)
        return self.rotor.inertia_kg_m2 * (self.geometry.normals.T @ (self.geometry.handedness * speed_rad_s))

    def to_parameters(self) -> dict[str, Any]:
        """Flat ROS parameter names -> values (``vehicle.rotor.f_max_N``...)."""
        flat: dict[str, Any] = {"vehicle.name": self.name, "vehicle.geometry": self.geometry.name}
        for section in ("body", "rotor", "motor"):
            for key, value in as_flat_dict(getattr(self, section)).items():
                flat[f"vehicle.{section}.{key}"] = value
        return flat


SECTIONS = {"body": BodyParams, "rotor": RotorParams, "motor": MotorParams}


def vehicle_from_mapping(data: Mapping[str, Any], where: str = "", base_dir: Path | None = None) -> Vehicle:
    """Build a :class:`Vehicle` from the ``vehicle:`` mapping of a params file; a relative geometry
    path is read from ``base_dir`` (the vehicle file's directory) when given."""
    if not isinstance(data, Mapping):
        raise ParameterError(f"{where}expected a 'vehicle' mapping")
    known = {"name", "geometry", *SECTIONS}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"{where}unknown key(s) vehicle.{', vehicle.'.join(unknown)}; valid: {sorted(known)}")
    for required in ("geometry", *SECTIONS):
        if required not in data:
            raise ParameterError(f"{where}missing vehicle.{required}")
    parts = {
        section: from_mapping(cls, data[section] or {}, f"{where}vehicle.{section}: ")
        for section, cls in SECTIONS.items()
    }
    geometry = resolve_geometry(str(data["geometry"]), parts["rotor"].arm_length_m, base_dir)
    return Vehicle(str(data.get("name", geometry.name)), parts["body"], parts["rotor"], parts["motor"], geometry)


def vehicle_from_parameters(flat: Mapping[str, Any]) -> Vehicle:
    """Inverse of :meth:`Vehicle.to_parameters`: build from flat ROS parameter names."""
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        if not key.startswith("vehicle."):
            continue
        parts = key.split(".")[1:]
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return vehicle_from_mapping(nested)


def load_vehicle(path: str | Path) -> Vehicle:
    """Load and validate a vehicle params file (``params/vehicle.yaml`` layout)."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"vehicle file {path} does not exist") from None
    except yaml.YAMLError as error:
        raise ParameterError(f"vehicle file {path} is not valid YAML: {error}") from None
    if not isinstance(document, dict):
        raise ParameterError(f"vehicle file {path}: expected a mapping")
    section = document
    if "vehicle" not in document:
        # A params file: the vehicle is in the ros__parameters of one section (``/**`` in the shipped
        # files); other sections carry the vehicle's defaults for single nodes (``/**/plant``).
        for node_section in document.values():
            params = node_section.get("ros__parameters") if isinstance(node_section, dict) else None
            if isinstance(params, dict) and "vehicle" in params:
                section = params
                break
    if "vehicle" not in section:
        raise ParameterError(f"vehicle file {path}: no 'vehicle' section")
    return vehicle_from_mapping(section["vehicle"], f"{path}: ", base_dir=path.parent)


def replace_section(vehicle: Vehicle, section: str, **changes: Any) -> Vehicle:
    """A copy of ``vehicle`` with fields of one section changed (validated again)."""
    new_part = dataclasses.replace(getattr(vehicle, section), **changes)
    geometry = vehicle.geometry
    if section == "rotor" and "arm_length_m" in changes:
        geometry = geometry.scaled(new_part.arm_length_m)
    return dataclasses.replace(vehicle, **{section: new_part, "geometry": geometry})
