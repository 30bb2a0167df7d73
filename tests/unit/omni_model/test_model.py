"""omni_model's vehicle, geometry and rotation code against seed 000 (eq. 11-18, 50-55, 61)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from omni_model import (
    ParameterError,
    cubic_octorotor,
    default_vehicle_file,
    load_vehicle,
    octahedron_hexarotor,
    simplified_wrench_map,
    wrench_map,
)
from omni_model.rotation import (
    attitude_error,
    hat,
    matrix_to_quat,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_ros,
    quat_integrate,
    quat_to_matrix,
    quat_to_ros,
    random_quaternion,
)

# Table II: kappa = c_t / c_f of the prototype, N m per N.
KAPPA_M = 6.976e-8 / 4.721e-6
ETA_1 = np.array([1, 1, 1, 1, 0, 0, 0, 0], dtype=float)  # eq. 17
ETA_2 = np.array([0, 0, 0, 0, 1, 1, 1, 1], dtype=float)  # eq. 18


# -- geometry and maps ------------------------------------------------------


def test_null_vectors_eq17_eq18_hold_with_rotor_drag():
    b = wrench_map(cubic_octorotor(0.184), KAPPA_M)
    assert np.max(np.abs(b @ ETA_1)) < 1e-12
    assert np.max(np.abs(b @ ETA_2)) < 1e-12
    # Drag really is in the map (eq. 15 differs from eq. 4), so the test is not vacuous.
    assert np.max(np.abs(b - simplified_wrench_map(cubic_octorotor(0.184)))) > 1e-3


def test_vehicle_null_space_is_spanned_by_eq17_eq18():
    vehicle = load_vehicle(default_vehicle_file())
    assert vehicle.null_space_groups == ((0, 1, 2, 3), (4, 5, 6, 7))
    basis = vehicle.null_space
    projector = basis @ basis.T
    for eta in (ETA_1, ETA_2):
        assert np.allclose(projector @ eta, eta, atol=1e-12)


def test_equal_handedness_breaks_null_vector_with_drag():
    # §III-B: rotors 1-4 need one handedness; flipping rotor 1 alone breaks eq. 17 under drag.
    geometry = cubic_octorotor(0.184)
    handedness = geometry.handedness.copy()
    handedness[0] *= -1
    flipped = type(geometry)("flipped", geometry.positions_m, geometry.normals, handedness)
    assert np.max(np.abs(wrench_map(flipped, KAPPA_M) @ ETA_1)) > 1e-3


@pytest.mark.parametrize("factory, count", [(cubic_octorotor, 8), (octahedron_hexarotor, 6)])
def test_singular_values_are_sqrt_n_over_3(factory, count):
    sigma = np.linalg.svd(simplified_wrench_map(factory(1.0)), compute_uv=False)
    assert np.allclose(sigma, math.sqrt(count / 3.0), atol=1e-12)


def test_vehicle_singular_values_use_unit_arms():
    vehicle = load_vehicle(default_vehicle_file())
    assert np.allclose(vehicle.singular_values, math.sqrt(8.0 / 3.0), atol=1e-12)
    assert vehicle.rotor.arm_length_m == pytest.approx(0.184)
    assert np.allclose(np.linalg.norm(vehicle.geometry.positions_m, axis=1), 0.184)


def test_cubic_normals_are_unit_and_perpendicular_to_positions():
    geometry = cubic_octorotor(1.0)
    assert np.allclose(np.linalg.norm(geometry.normals, axis=1), 1.0)
    assert np.allclose(np.sum(geometry.normals * geometry.positions_m, axis=1), 0.0, atol=1e-12)


# -- load_vehicle validation --------------------------------------------------


def _vehicle_document() -> dict:
    return yaml.safe_load(Path(default_vehicle_file()).read_text())


def _section(document: dict) -> dict:
    return document["/**"]["ros__parameters"]["vehicle"]


def _write(tmp_path: Path, document: dict, name: str = "vehicle.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document))
    return path


def test_negative_mass_names_field_and_range(tmp_path):
    document = _vehicle_document()
    _section(document)["body"]["mass_kg"] = -0.5
    with pytest.raises(ParameterError) as error:
        load_vehicle(_write(tmp_path, document))
    message = str(error.value)
    assert "vehicle.body.mass_kg" in message
    assert "(0, 1000] kg" in message


def test_f_min_not_below_f_max_is_refused(tmp_path):
    document = _vehicle_document()
    _section(document)["rotor"]["f_min_N"] = 7.0
    with pytest.raises(ParameterError) as error:
        load_vehicle(_write(tmp_path, document))
    message = str(error.value)
    assert "vehicle.rotor.f_min_N" in message and "vehicle.rotor.f_max_N" in message


def _geometry_file(tmp_path: Path, normals: list[list[float]]) -> Path:
    positions = octahedron_hexarotor(0.15).positions_m
    rotors = [
        {"position_m": [float(v) for v in p], "normal": n, "handedness": 1 if i % 2 == 0 else -1}
        for i, (p, n) in enumerate(zip(positions, normals))
    ]
    path = tmp_path / "geometry.yaml"
    path.write_text(yaml.safe_dump({"name": "test_geometry", "rotors": rotors}))
    return path


def test_zero_length_normal_in_geometry_yaml_is_refused(tmp_path):
    normals = octahedron_hexarotor(1.0).normals.tolist()
    normals[2] = [0.0, 0.0, 0.0]
    document = _vehicle_document()
    _section(document)["geometry"] = str(_geometry_file(tmp_path, normals))
    with pytest.raises(ParameterError) as error:
        load_vehicle(_write(tmp_path, document))
    assert "rotor 3 normal has zero length" in str(error.value)


def test_rank_deficient_geometry_is_refused(tmp_path):
    # All disks facing +z: no thrust along x or y, so B has rank < 6.
    document = _vehicle_document()
    _section(document)["geometry"] = str(_geometry_file(tmp_path, [[0.0, 0.0, 1.0]] * 6))
    with pytest.raises(ParameterError) as error:
        load_vehicle(_write(tmp_path, document))
    assert "rank" in str(error.value) and "allowed: rank 6" in str(error.value)


def test_geometry_yaml_round_trip_gives_the_same_map(tmp_path):
    reference = octahedron_hexarotor(0.15)
    document = _vehicle_document()
    _section(document)["geometry"] = str(_geometry_file(tmp_path, reference.normals.tolist()))
    _section(document)["rotor"]["arm_length_m"] = 0.15
    vehicle = load_vehicle(_write(tmp_path, document))
    assert np.allclose(vehicle.simplified_wrench_map, simplified_wrench_map(reference), atol=1e-12)


def test_unknown_key_is_refused_by_name(tmp_path):
    document = _vehicle_document()
    _section(document)["rotor"]["f_maximum_N"] = 6.0
    with pytest.raises(ParameterError) as error:
        load_vehicle(_write(tmp_path, document))
    assert "f_maximum_N" in str(error.value) and "f_max_N" in str(error.value)


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(ParameterError, match="does not exist"):
        load_vehicle(tmp_path / "no_such_vehicle.yaml")


# -- quaternion convention (omni_model.rotation) -------------------------------


def _paper_product(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Eq. 51 written out: q (x) r = [[q0, -q~^T], [q~, q0 I - [q~]x]] r."""
    q0, qv = q[0], q[1:]
    matrix = np.zeros((4, 4))
    matrix[0, 0] = q0
    matrix[0, 1:] = -qv
    matrix[1:, 0] = qv
    matrix[1:, 1:] = q0 * np.eye(3) - hat(qv)
    return matrix @ r


def _paper_rotation(q: np.ndarray) -> np.ndarray:
    """Eq. 55: R(q) = (q0^2 - q~^T q~) I + 2 (q~ q~^T - q0 [q~]x)."""
    q0, qv = q[0], q[1:]
    return (q0 * q0 - qv @ qv) * np.eye(3) + 2.0 * (np.outer(qv, qv) - q0 * hat(qv))


def test_known_rotation_through_every_path():
    # 90 degrees about world z: body x points along world y.
    q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), math.pi / 2)
    s = math.sqrt(0.5)
    assert np.allclose(q, [s, 0.0, 0.0, s])
    r_bw = quat_to_matrix(q)
    assert np.allclose(r_bw @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert np.allclose(matrix_to_quat(r_bw), q)
    assert np.allclose(quat_to_ros(q), (0.0, 0.0, s, s))
    assert np.allclose(quat_from_ros(*quat_to_ros(q)), q)


def test_matrix_to_quat_round_trip_random():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = random_quaternion(rng)
        back = matrix_to_quat(quat_to_matrix(q))
        assert np.allclose(back, q if q[0] >= 0 else -q, atol=1e-12)


def test_eq55_paper_rotation_is_transpose_of_body_to_world():
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = random_quaternion(rng)
        assert np.allclose(_paper_rotation(q), quat_to_matrix(q).T, atol=1e-12)


def test_eq61_attitude_error_matches_paper_product():
    rng = np.random.default_rng(5)
    for _ in range(50):
        q, q_des = random_quaternion(rng), random_quaternion(rng)
        expected = _paper_product(q_des, quat_conjugate(q))
        assert np.allclose(attitude_error(q_des, q), expected, atol=1e-12)
    # The error rotates the current body frame onto the desired one, in body axes.
    q = random_quaternion(rng)
    q_des = random_quaternion(rng)
    err = attitude_error(q_des, q)
    assert np.allclose(quat_to_matrix(q) @ quat_to_matrix(err), quat_to_matrix(q_des), atol=1e-12)


def test_eq50_kinematics_match_integration():
    rng = np.random.default_rng(6)
    q = random_quaternion(rng)
    omega = np.array([0.4, -1.1, 2.0])
    dt = 1e-6
    derivative = (quat_integrate(q, omega, dt) - q) / dt
    expected = 0.5 * _paper_product(np.concatenate(([0.0], omega)), q)
    assert np.allclose(derivative, expected, atol=1e-5)
