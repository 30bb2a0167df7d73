"""`omni design`: rotor-configuration analysis of seed 000 §II.

    omni design inradius   --geometry <name|file> [--json]
    omni design attainable [--vehicle <file>] [--json] [--plot file.png]
    omni design optimize   --positions octahedron|cube|icosahedron|dodecahedron|two-tetrahedra
                           [--starts K | --patience K] [--hops H] [--seed S] [--output geometry.yaml] [--json]
                           [--workers N | --scheduler tcp://HOST:8786]

The mathematics lives in :mod:`omni_model.design`; this module parses
arguments and prints.  ``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from typing import Any

import numpy as np

from omni_model import default_vehicle_file, load_vehicle, params_file, resolve_geometry
from omni_model import design
from omni_model.geometry import simplified_wrench_map
from omni_model.solids import SOLIDS

from omni_bringup.cli_args import output_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="design_command", metavar="ANALYSIS", required=True)

    p = sub.add_parser("inradius", help="inradius of the simplified attainable set (eq. 5, f_max = 1, unit arms)")
    p.add_argument("--geometry", required=True, help="built-in geometry name or a geometry YAML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("attainable", help="Fig. 6 figures of a vehicle: V_conv (eq. 16) sections with drag (eq. 15)")
    p.add_argument("--vehicle", default=None, help="vehicle params file, or the name of a shipped one (default: params/vehicle.yaml)")
    p.add_argument("--samples", type=int, default=1000,
                   help="thrust directions sampled before local refinement of the worst hover direction")
    p.add_argument("--plot", type=output_file, default=None, metavar="FILE.png", help="write a Fig. 6 style plot of both sets")
    p.add_argument("--failed", action="append", default=[], metavar="N|all",
                   help="the sets with rotor N stopped (repeat for two rotors); 'all': every single and double failure")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("optimize", help="solve eq. 9 for rotor positions on a regular solid (Fig. 3)")
    p.add_argument("--positions", required=True, choices=list(SOLIDS), help="rotor position set")
    p.add_argument("--starts", type=int, default=None,
                   help="exactly K random starts (default: until --patience starts in a row bring no improvement)")
    p.add_argument("--patience", type=int, default=None,
                   help=f"stop the random starts after K in a row without improvement "
                        f"(default per set: {design.DEFAULT_PATIENCE}; at most {design.MAX_STARTS} starts)")
    p.add_argument("--hops", type=int, default=None,
                   help=f"basin hops from the best design after the starts (default per set: {design.DEFAULT_HOPS})")
    p.add_argument("--seed", type=int, default=0, help="random seed of the starts")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="solve the random starts on N local worker processes (Dask LocalCluster); the result is "
                        "the sequential run's")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="solve the random starts on an existing Dask cluster (as omni campaign)")
    p.add_argument("--output", type=output_file, default=None, metavar="FILE.yaml",
                   help="write the optimum as a geometry YAML (usable by --geometry and a vehicle's geometry:)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    handlers = {"inradius": _inradius, "attainable": _attainable, "optimize": _optimize}
    result = handlers[args.design_command](args)
    if args.json:
        print(json.dumps(result, indent=None, sort_keys=False))
    else:
        _print_text(result)
    return 0


# ---------------------------------------------------------------------------


def _rounded(array: np.ndarray, digits: int = 12) -> list:
    return np.round(np.asarray(array, dtype=float), digits).tolist()


def _inradius(args: argparse.Namespace) -> dict[str, Any]:
    geometry = resolve_geometry(args.geometry, 1.0)
    b = simplified_wrench_map(geometry)
    rank = int(np.linalg.matrix_rank(b))
    if rank < 6:
        # Eq. 5's inradius is 0 for every such design: say why instead of printing it.
        raise ValueError(f"geometry {geometry.name}: its wrench map (eq. 4) has rank {rank} < 6, so the vehicle "
                         f"cannot produce every force and torque (not fully actuated); the inradius is 0")
    normals, _ = design.zonotope_facets(b)
    count = geometry.rotor_count
    return {
        "analysis": "inradius",
        "geometry": geometry.name,
        "rotor_count": count,
        "f_max": 1.0,
        "arm_length_m": 1.0,
        "inradius": design.zonotope_inradius(b),
        "facets": 2 * _distinct_hyperplanes(normals),
        "singular_values": _rounded(design.singular_values(b)),
        "sqrt_n_over_3": math.sqrt(count / 3.0),
    }


def _distinct_hyperplanes(normals: np.ndarray) -> int:
    """Facet pairs +-u: hyperplanes spanned by more than five columns appear once."""
    if normals.size == 0:
        return 0
    pivot = np.argmax(np.abs(normals) > 1e-9, axis=1)
    signs = np.sign(normals[np.arange(normals.shape[0]), pivot])
    return int(np.unique(np.round(normals * signs[:, None], 8), axis=0).shape[0])


def _failed_sets(values: list[str], rotor_count: int) -> list[tuple[int, ...]] | None:
    """The --failed values as the rotor sets to analyse (None: no --failed); ValueError naming a bad value."""
    if not values:
        return None
    if "all" in values:
        if len(values) > 1:
            raise ValueError("--failed all takes no other --failed value")
        rotors = range(1, rotor_count + 1)
        return [(i,) for i in rotors] + list(itertools.combinations(rotors, 2))
    failed = []
    for value in values:
        try:
            rotor = int(value)
        except ValueError:
            raise ValueError(f"--failed {value!r}: a rotor number in [1, {rotor_count}] or 'all'") from None
        if not 1 <= rotor <= rotor_count:
            raise ValueError(f"--failed {rotor}: allowed range [1, {rotor_count}]")
        if rotor in failed:
            raise ValueError(f"--failed {rotor} given twice")
        failed.append(rotor)
    return [tuple(failed)]


def _failed_entry(vehicle, failed: tuple[int, ...], samples: int) -> dict[str, Any]:
    """The reduced sets of one failure (rotors ``failed`` stopped): the same figures as the nominal command."""
    b = design.reduced_wrench_map(vehicle.wrench_map, failed)
    lost = design.lost_wrench_directions(b)
    entry: dict[str, Any] = {"failed": list(failed), "rank": int(6 - lost.shape[0])}
    summary = design.attainable_summary(vehicle, samples=samples, failed=failed)
    entry.update({
        "thrust_inradius_N": summary.thrust_inradius_N,
        "torque_inradius_hover_Nm": summary.torque_inradius_hover_Nm,
        "torque_inradius_zero_thrust_Nm": summary.torque_inradius_zero_thrust_Nm,
        "worst_hover_thrust_direction": _rounded(summary.worst_hover_thrust_direction, 9),
        "hover_possible": summary.torque_inradius_hover_Nm > 0.0,
        "lost_wrench_directions": _rounded(lost, 9),
    })
    return entry


def _attainable(args: argparse.Namespace) -> dict[str, Any]:
    vehicle = load_vehicle(params_file(args.vehicle) if args.vehicle else default_vehicle_file())
    if args.samples < 10:
        raise ValueError(f"--samples = {args.samples} must be >= 10")
    failed_sets = _failed_sets(getattr(args, "failed", []), vehicle.rotor_count)
    if failed_sets is not None:
        if args.plot:
            raise ValueError("--plot draws the nominal sets; it does not combine with --failed")
        entries = [_failed_entry(vehicle, failed, args.samples) for failed in failed_sets]
        result: dict[str, Any] = {"analysis": "attainable", "vehicle": vehicle.name,
                                  "rotor_thrust_bound_N": design.convex_thrust_bound(vehicle.rotor.f_min_N,
                                                                                     vehicle.rotor.f_max_N),
                                  "hover_thrust_N": vehicle.hover_thrust_N,
                                  # Exact for V_conv of the rotors left; with a rotor failed its group has
                                  # no bias, so V_conv is an outer bound of what the f_min holes leave.
                                  "convex_set_attainable": False}
        if len(entries) == 1:
            result.update(entries[0])
        else:
            result["failures"] = entries
        return result
    summary = design.attainable_summary(vehicle, samples=args.samples)
    result = {
        "analysis": "attainable",
        "vehicle": vehicle.name,
        "thrust_inradius_N": summary.thrust_inradius_N,
        "torque_inradius_hover_Nm": summary.torque_inradius_hover_Nm,
        "torque_inradius_zero_thrust_Nm": summary.torque_inradius_zero_thrust_Nm,
        "worst_hover_thrust_direction": _rounded(summary.worst_hover_thrust_direction, 9),
        "hover_thrust_N": summary.hover_thrust_N,
        "rotor_thrust_bound_N": summary.rotor_thrust_bound_N,
        "convex_set_attainable": summary.convex_set_attainable,
        "thrust_set_vertices": int(summary.thrust_set.vertices.shape[0]),
    }
    if args.plot:
        _plot_attainable(vehicle, summary, args.plot)
        result["plot"] = str(args.plot)
    return result


def _optimize(args: argparse.Namespace) -> dict[str, Any]:
    def progress(start: int, starts: int, best: float, elapsed: float) -> None:
        print(f"omni design optimize {args.positions}: run {start}/{starts}, best r_max {best:.5f}, "
              f"{elapsed:.1f} s", file=sys.stderr, flush=True)

    client = cluster = None
    evaluate, batch = None, 1
    if args.workers is not None or args.scheduler:
        from omni_campaign.engine import connect, design_evaluator, worker_count

        client, cluster = connect(args.scheduler, args.workers)
        # Two starts per worker thread in flight: none idles while the client takes a batch's results.
        evaluate, batch = design_evaluator(client), 2 * worker_count(client)
    try:
        result = design.optimize_configuration(
            args.positions, starts=args.starts, seed=args.seed, progress=progress, hops=args.hops,
            patience=args.patience, evaluate=evaluate, batch=batch,
        )
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    if args.output:
        _write_geometry(args.output, result)
    return {
        "analysis": "optimize",
        "positions_name": result.positions_name,
        "rotor_count": int(result.positions.shape[0]),
        "r_max": result.r_max,
        "normals": _rounded(result.normals),
        "positions": _rounded(result.positions),
        "singular_values": _rounded(result.singular_values),
        "singular_value_residual": result.singular_value_residual,
        "runs": result.runs,
        "best_run": result.best_run,
        "seed": args.seed,
        "seconds": round(result.seconds, 3),
        **({"output": str(args.output)} if args.output else {}),
    }


def _write_geometry(path: str, result: design.DesignResult) -> None:
    """The optimum in the geometry YAML format of omni_model.geometry.geometry_from_yaml (unit arms)."""
    import yaml

    # Eq. 9 ignores rotor drag, so handedness is free; alternate it so that
    # drag torques of a uniform thrust pattern cancel in pairs.
    rotors = [
        {"position_m": [float(v) for v in np.round(p, 12)], "normal": [float(v) for v in np.round(n, 12)],
         "handedness": 1 if i % 2 == 0 else -1}
        for i, (p, n) in enumerate(zip(result.positions, result.normals))
    ]
    header = (f"# eq. 9 optimum for rotors on the {result.positions_name} (omni design optimize), "
              f"r_max = {result.r_max:.6f} for f_max = 1 and unit arms\n")
    with open(path, "w", encoding="utf-8") as stream:
        stream.write(header)
        yaml.safe_dump({"name": f"optimal_{result.positions_name.replace('-', '_')}", "rotors": rotors}, stream,
                       default_flow_style=None, sort_keys=False)


def _print_text(result: dict[str, Any]) -> None:
    for key, value in result.items():
        if key == "analysis":
            continue
        if isinstance(value, list) and value and isinstance(value[0], list):
            print(f"{key}:")
            for row in value:
                print("  " + "  ".join(f"{v:+.6f}" for v in row))
        elif isinstance(value, list):
            print(f"{key}: " + "  ".join(f"{v:.6f}" for v in value))
        elif isinstance(value, float):
            print(f"{key}: {value:.6g}")
        else:
            print(f"{key}: {value}")


# ---------------------------------------------------------------------------


def _faces(section: design.PolytopeInradius) -> list[np.ndarray]:
    """The polygons of a 3-D hull: coplanar triangles merged, corners ordered around the face."""
    hull = section.hull
    if hull is None:
        return []
    faces = []
    keys = np.round(hull.equations, 7)
    _, labels = np.unique(keys, axis=0, return_inverse=True)
    for label in np.unique(labels):
        corner_ids = np.unique(hull.simplices[labels.ravel() == label])
        corners = hull.points[corner_ids]
        normal = hull.equations[np.flatnonzero(labels.ravel() == label)[0], :3]
        centre = corners.mean(axis=0)
        axis_u = corners[0] - centre
        axis_u /= np.linalg.norm(axis_u)
        axis_v = np.cross(normal, axis_u)
        angles = np.arctan2((corners - centre) @ axis_v, (corners - centre) @ axis_u)
        faces.append(corners[np.argsort(angles)])
    return faces


def _plot_attainable(vehicle, summary: design.AttainableSummary, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    b = np.asarray(vehicle.wrench_map)
    torque_set = design.torque_set_at_thrust(
        b, summary.rotor_thrust_bound_N, summary.hover_thrust_N * summary.worst_hover_thrust_direction
    )
    panels = [
        (summary.thrust_set, "(a) thrust at zero torque", "N", summary.thrust_inradius_N),
        (torque_set, "(b) torque at thrust mg (worst direction)", "N m", summary.torque_inradius_hover_Nm),
    ]
    figure = plt.figure(figsize=(11, 5.2))
    for index, (section, title, unit, inradius) in enumerate(panels):
        axes = figure.add_subplot(1, 2, index + 1, projection="3d")
        faces = _faces(section)
        axes.add_collection3d(Poly3DCollection(faces, facecolor="tab:blue", edgecolor="k", alpha=0.35, linewidth=0.6))
        # The insphere, whose radius is the reported figure.
        u, v = np.mgrid[0 : 2 * np.pi : 30j, 0 : np.pi : 15j]
        axes.plot_wireframe(inradius * np.cos(u) * np.sin(v), inradius * np.sin(u) * np.sin(v),
                            inradius * np.cos(v), color="tab:red", linewidth=0.3)
        extent = np.max(np.abs(section.vertices)) * 1.05
        for setter in (axes.set_xlim, axes.set_ylim, axes.set_zlim):
            setter(-extent, extent)
        axes.set_box_aspect((1, 1, 1))
        labels = ("f_x", "f_y", "f_z") if index == 0 else ("t_x", "t_y", "t_z")
        axes.set_xlabel(f"{labels[0]} [{unit}]")
        axes.set_ylabel(f"{labels[1]} [{unit}]")
        axes.set_zlabel(f"{labels[2]} [{unit}]")
        axes.set_title(f"{title}\ninradius {inradius:.2f} {unit}")
    figure.suptitle(f"{vehicle.name}: attainable set V_conv (|f_i| <= {summary.rotor_thrust_bound_N:.2f} N, drag included)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
