"""Design analysis (omni_model.design, `omni design`) against seed 000 §II, Fig. 3 and Fig. 6."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from omni_bringup import cli
from omni_model import ParameterError, cubic_octorotor, default_vehicle_file, load_vehicle, octahedron_hexarotor
from omni_model import design
from omni_model.geometry import resolve_geometry, simplified_wrench_map
from omni_model.solids import SOLIDS, solid_vertices

# Fig. 3 caption: r_max for f_max = 1 and unit arms.
R_MAX_OCTAHEDRON = 1.41
R_MAX_CUBE = 2.31
# Fig. 6 caption, prototype of Table I (values given to one decimal).
THRUST_INRADIUS_N = 19.4
TORQUE_INRADIUS_HOVER_NM = 1.9
TORQUE_INRADIUS_ZERO_THRUST_NM = 3.4


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(default_vehicle_file())


@pytest.fixture(scope="module")
def summary(vehicle):
    return design.attainable_summary(vehicle)


# -- eq. 5 / eq. 10 -----------------------------------------------------------


def test_cube_inradius_eq11_eq12():
    r = design.simplified_inradius(cubic_octorotor(0.184))
    assert abs(r - R_MAX_CUBE) < 0.01
    assert r == pytest.approx(4.0 / math.sqrt(3.0), abs=1e-9)  # closed form of the facet minimum


def test_octahedron_inradius():
    r = design.simplified_inradius(octahedron_hexarotor(0.15))
    assert abs(r - R_MAX_OCTAHEDRON) < 0.01
    assert r == pytest.approx(math.sqrt(2.0), abs=1e-12)  # B~ = sqrt(2) x orthogonal


def test_facet_offset_is_where_the_boundary_is():
    # Along the nearest facet's normal, the largest attainable multiple (an LP over eq. 5) is the inradius.
    b = simplified_wrench_map(cubic_octorotor(1.0))
    normals, offsets = design.zonotope_facets(b)
    u = normals[np.argmin(offsets)]
    n = b.shape[1]
    lp = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.hstack((b, -u[:, None])), b_eq=np.zeros(6),
                 bounds=[(-1, 1)] * n + [(0, None)], method="highs")
    assert -lp.fun == pytest.approx(design.zonotope_inradius(b), abs=1e-9)
    # And no direction does better than the support function allows.
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(2000, 6))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    support = np.abs(directions @ b).sum(axis=1)
    assert np.min(support) >= design.zonotope_inradius(b) - 1e-9


def test_rank_deficient_map_has_zero_inradius():
    # No torque about z at all: the set is flat in R^6 and contains no ball.
    b = simplified_wrench_map(cubic_octorotor(1.0)).copy()
    b[5, :] = 0.0
    assert design.zonotope_inradius(b) == 0.0
    with pytest.raises(ValueError, match="N >= d"):
        design.zonotope_inradius(b[:, :5])


def test_bad_geometry_name_lists_the_valid_ones():
    with pytest.raises(ParameterError) as error:
        resolve_geometry("hexacopter", 1.0)
    assert "cubic_octorotor" in str(error.value) and "octahedron_hexarotor" in str(error.value)


def test_bad_position_set_lists_the_valid_ones():
    with pytest.raises(ValueError) as error:
        solid_vertices("tetrahedron")
    for name in SOLIDS:
        assert name in str(error.value)


def test_cli_inradius_json_and_bad_name(capsys):
    assert cli.main(["design", "inradius", "--geometry", "cubic_octorotor", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["inradius"] == pytest.approx(4.0 / math.sqrt(3.0), abs=1e-9)
    assert np.allclose(result["singular_values"], math.sqrt(8.0 / 3.0))
    assert cli.main(["design", "inradius", "--geometry", "hexacopter"]) == 2
    assert "octahedron_hexarotor" in capsys.readouterr().err


# -- Fig. 6 (eq. 13-16) ---------------------------------------------------------


def test_fig6_thrust_inradius_at_zero_torque(summary):
    assert round(summary.thrust_inradius_N, 1) == THRUST_INRADIUS_N


def test_fig6_torque_inradius_while_hovering_in_the_worst_direction(summary):
    assert round(summary.torque_inradius_hover_Nm, 1) == TORQUE_INRADIUS_HOVER_NM


def test_fig6_torque_inradius_at_zero_thrust(summary):
    assert round(summary.torque_inradius_zero_thrust_Nm, 1) == TORQUE_INRADIUS_ZERO_THRUST_NM


def test_fig6a_thrust_set_is_a_rhombic_dodecahedron(summary):
    # 14 vertices and 12 distinct facet planes (Fig. 6a caption).
    section = summary.thrust_set
    assert section.vertices.shape[0] == 14
    assert np.unique(np.round(section.normals, 6), axis=0).shape[0] == 12


def test_thrust_set_support_matches_its_linear_program(vehicle, summary):
    # The polytope is exact: its support in any direction equals the LP over V_conv (eq. 16) at zero torque.
    b = np.asarray(vehicle.wrench_map)
    bound = summary.rotor_thrust_bound_N
    rng = np.random.default_rng(1)
    for _ in range(10):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        lp = linprog(-(u @ b[:3]), A_eq=b[3:], b_eq=np.zeros(3), bounds=[(-bound, bound)] * 8, method="highs")
        assert -lp.fun == pytest.approx(np.max(summary.thrust_set.vertices @ u), abs=1e-9)


def test_worst_hover_direction_is_no_better_than_any_other(vehicle, summary):
    b = np.asarray(vehicle.wrench_map)
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(60, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for d in directions:
        value = design.torque_set_at_thrust(b, summary.rotor_thrust_bound_N, summary.hover_thrust_N * d).inradius
        assert value >= summary.torque_inradius_hover_Nm - 1e-9
    worst = design.torque_set_at_thrust(
        b, summary.rotor_thrust_bound_N, summary.hover_thrust_N * summary.worst_hover_thrust_direction
    )
    assert worst.inradius == pytest.approx(summary.torque_inradius_hover_Nm, abs=1e-12)


def test_cli_attainable_plot(tmp_path, capsys):
    plot = tmp_path / "fig6.png"
    assert cli.main(["design", "attainable", "--json", "--samples", "60", "--plot", str(plot)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert round(result["thrust_inradius_N"], 1) == THRUST_INRADIUS_N
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- eq. 9 (Fig. 3) -------------------------------------------------------------


def test_facet_gradients_match_finite_differences():
    space = design.design_space("two-tetrahedra")
    rng = np.random.default_rng(7)
    x = space.random(rng)
    subsets = design.facet_subsets(8)
    _, grad = design.facet_offsets_and_gradients(space.wrench_map(x), space.jacobian(x), subsets)
    numeric = np.zeros_like(grad)
    for p in range(space.size):
        step = np.zeros(space.size)
        step[p] = 1e-6
        plus, _ = design.facet_offsets_and_gradients(space.wrench_map(x + step), space.jacobian(x), subsets)
        minus, _ = design.facet_offsets_and_gradients(space.wrench_map(x - step), space.jacobian(x), subsets)
        numeric[:, p] = (plus - minus) / 2e-6
    assert np.max(np.abs(numeric - grad)) < 1e-6


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("name, r_max", [("octahedron", R_MAX_OCTAHEDRON), ("cube", R_MAX_CUBE)])
def test_optimize_reproduces_fig3(name, r_max, seed):
    # On its defaults (the patience rule), from any seed: not one start count that happened to work.
    result = design.optimize_configuration(name, seed=seed)
    count = result.positions.shape[0]
    assert abs(result.r_max - r_max) < 0.005
    assert result.singular_value_residual < 1e-8  # eq. 9's constraint sigma_max = sigma_min
    assert np.allclose(np.linalg.norm(result.normals, axis=1), 1.0)
    assert np.allclose(np.sum(result.normals * result.positions, axis=1), 0.0, atol=1e-12)
    # The reported r_max is the facet inradius of the reported configuration.
    b = np.vstack((result.normals.T, np.cross(result.positions, result.normals).T))
    assert design.zonotope_inradius(b) == pytest.approx(result.r_max, abs=1e-12)
    assert np.allclose(np.linalg.svd(b, compute_uv=False), math.sqrt(count / 3.0), atol=1e-8)


def test_cli_optimize_json(capsys):
    assert cli.main(["design", "optimize", "--positions", "octahedron", "--starts", "2", "--json"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert abs(result["r_max"] - R_MAX_OCTAHEDRON) < 0.005
    assert len(result["normals"]) == 6 and result["seconds"] >= 0
    assert "run 2/2" in captured.err  # progress on stderr


def test_optimize_output_is_a_geometry_file_with_the_same_inradius(tmp_path, capsys):
    path = tmp_path / "cube_optimum.yaml"
    assert cli.main(["design", "optimize", "--positions", "cube", "--starts", "3", "--output", str(path), "--json"]) == 0
    optimum = json.loads(capsys.readouterr().out)["r_max"]
    assert cli.main(["design", "inradius", "--geometry", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["inradius"] == pytest.approx(optimum, abs=1e-9)


def test_convex_set_claim_holds_for_the_prototype(summary):
    # §II-E Claim: f_max = 6.25 N >= 7 f_min = 1.05 N and the null space is eq. 17-18.
    assert summary.convex_set_attainable
    assert summary.rotor_thrust_bound_N == pytest.approx(6.25 - 2 * 0.15)


@pytest.mark.parametrize("seed", [0, 1])
def test_two_tetrahedra_optimum_coincides_pairwise_with_perpendicular_disks(seed):
    # Fig. 3e: r_max 2.66, rotors pairwise on one tetrahedron, disks of a pair perpendicular,
    # inradius about 15.1 % above the cube's.  On the defaults (about a quarter of the starts reach
    # this basin; the patience rule stops short with a chance below 1e-3), from two seeds.
    result = design.optimize_configuration("two-tetrahedra", seed=seed)
    assert abs(result.r_max - 2.66) < 0.005
    assert result.r_max / (4.0 / math.sqrt(3.0)) - 1.0 == pytest.approx(0.151, abs=0.005)
    assert result.singular_value_residual < 1e-8
    distances = np.linalg.norm(result.positions[:4, None] - result.positions[None, 4:], axis=2)
    partner = np.argmin(distances, axis=1)
    assert sorted(partner) == [0, 1, 2, 3]
    assert np.max(distances[np.arange(4), partner]) < 1e-6
    dots = np.abs(np.sum(result.normals[:4] * result.normals[4:][partner], axis=1))
    assert np.max(dots) < 1e-6


def test_random_starts_stop_after_patience_starts_without_improvement():
    patience = 3
    result = design.optimize_configuration("cube", seed=2, patience=patience)
    values = np.array(result.run_values)
    gains = [k for k in range(len(values)) if values[k] > max(values[:k], default=-np.inf) + design.IMPROVEMENT]
    assert result.runs == gains[-1] + 1 + patience  # stopped exactly `patience` starts after the last gain
    assert result.r_max == values[result.best_run] >= values.max() - 1e-12  # the best run is reported
    exact = design.optimize_configuration("cube", seed=2, starts=4)
    assert exact.runs == 4 and exact.run_values == result.run_values[:4]  # an explicit count is obeyed
    with pytest.raises(ValueError, match="patience = 0 must be >= 1"):
        design.optimize_configuration("cube", patience=0)
