"""The ``omni`` command: one entry point, one module per subcommand.

Each subcommand lives in ``omni_bringup/cmd_<name>.py`` and provides
``add_arguments(parser)`` and ``run(args) -> int``.  Modules are imported only
when their subcommand runs, so ``omni design`` never loads rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help).  The only list of subcommands.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "design": ("omni_bringup.cmd_design", "rotor-configuration analysis: inradius, attainable sets, eq. 9 optimisation"),
    "sim": ("omni_bringup.cmd_sim", "fly a scenario in the ROS-free cores (fast, deterministic)"),
    "bench": ("omni_bringup.cmd_bench", "benchmarks that print figures (allocator, sim, graph)"),
    "launch": ("omni_bringup.cmd_launch", "start the node graph as separate processes"),
    "run": ("omni_bringup.cmd_run", "run one node of the stack (like `ros2 run`)"),
    "fly": ("omni_bringup.cmd_fly", "launch the graph, fly a scenario, record, stop, summarise"),
    "record": ("omni_bringup.cmd_record", "record topics into a rosbag2-compatible MCAP bag"),
    "replay": ("omni_bringup.cmd_replay", "republish a bag, or re-run one node against it"),
    "plot": ("omni_bringup.cmd_plot", "write a Fig. 15-17 style report of a bag"),
    "param": ("omni_bringup.cmd_param", "list/get/set/dump parameters of a running node"),
    "fault": ("omni_bringup.cmd_fault", "inject a rotor fault into the running plant (stop, stuck, efficiency, no-reverse)"),
    "view": ("omni_bringup.cmd_view", "serve the running graph to Foxglove, live (3-D scene, plots, TF)"),
    "fc": ("omni_bringup.cmd_fc", "ask the flight computer for offboard|arm|disarm|land (through mavlink_bridge)"),
    "demo": ("omni_bringup.cmd_demo", "the `make demo` flight: figure8 through the full graph, bag and report"),
    "fuzz": ("omni_bringup.cmd_fuzz", "attack the live graph: hostile parameters, inputs, process faults"),
    "campaign": ("omni_bringup.cmd_campaign", "Monte-Carlo robustness campaigns on Dask (local cluster or tcp://scheduler)"),
}


def build_parser() -> argparse.ArgumentParser:
    from omni_bringup.cli_args import OneLineParser

    parser = OneLineParser(prog="omni", description="Control stack for omnidirectional multirotors.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        subparser = sub.add_parser(name, help=help_text, description=help_text)
        subparser.set_defaults(_module=module_name)
        if name in _requested_commands():
            module = importlib.import_module(module_name)
            module.add_arguments(subparser)
    return parser


def _requested_commands() -> set[str]:
    # Only the subcommand being run is imported (its arguments are needed to parse).
    return {arg for arg in sys.argv[1:2] if arg in SUBCOMMANDS}


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:])
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `omni ... | head`: the reader left; not an error of ours.
        sys.stderr.close()
        return 0
    except ValueError as error:
        # Cores raise ValueError with the bad value and its allowed range: show it plainly.
        print(f"omni {args.command}: error: {_one_line(error)}", file=sys.stderr)
        return 2
    except OSError as error:
        # A file the user named that cannot be read or written: its name and the system's reason.
        where = f": {error.filename}" if error.filename else ""
        print(f"omni {args.command}: error: {error.strerror or error}{where}", file=sys.stderr)
        return 2


def _one_line(error: Exception) -> str:
    text = " ".join(line.strip() for line in str(error).splitlines() if line.strip())
    return text or type(error).__name__


if __name__ == "__main__":
    sys.exit(main())
