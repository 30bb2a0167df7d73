"""``omni run <package> <executable> [--ros-args ...]``: run one node of the stack, like ``ros2 run``.

The executables are the project's console scripts (pyproject [project.scripts]), each in the
ament package named by the top-level module of its entry point -- the same mapping
tools/ament_register.py installs under ``lib/<package>/`` for ``ros2 run``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from omni_bringup.cli_args import check_ros_args


def executables() -> dict[str, dict[str, str]]:
    """package -> {executable: "module:function"} of the installed console scripts (or the graph's table)."""
    from omni_ros import topics

    table: dict[str, dict[str, str]] = {}
    try:
        from importlib.metadata import entry_points

        for ep in entry_points(group="console_scripts"):
            package = ep.value.split(".")[0].split(":")[0]
            if package.startswith("omni_") and package != "omni_bringup" or ep.name == "omni":
                table.setdefault(package, {})[ep.name] = ep.value
    except Exception:  # noqa: BLE001 -- metadata unavailable (not installed): fall back to the graph table
        pass
    for exe, target in topics.ENTRY_POINTS.items():
        table.setdefault(target.split(".")[0], {}).setdefault(exe, target)
    return table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("package", help="ament package, e.g. omni_position_ctrl")
    parser.add_argument("executable", help="executable, e.g. position_controller")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the node (--ros-args ...)")


def run(args: argparse.Namespace) -> int:
    table = executables()
    if args.package not in table:
        raise ValueError(f"unknown package {args.package!r}; valid: {', '.join(sorted(table))}")
    exes = table[args.package]
    if args.executable not in exes:
        raise ValueError(f"package {args.package} has no executable {args.executable!r}; "
                         f"valid: {', '.join(sorted(exes))}")
    check_ros_args(args.args)
    module_name, _, function = exes[args.executable].partition(":")
    module = importlib.import_module(module_name)
    sys.argv = [args.executable, *args.args]
    return int(getattr(module, function or "main")() or 0)
