"""`omni bench <name>`: benchmarks that print figures.

Each benchmark lives in the module that owns what it measures and provides
``run(args) -> int`` and, optionally, ``add_arguments(parser)`` for options of
its own.  Every benchmark gets ``--json`` (print one JSON object) and
``--count N``.  A benchmark's module is imported only when it runs, so a
missing one (not written yet) only fails when asked for, with a clear message.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, function, one-line help).  The only list of benchmarks.
BENCHMARKS: dict[str, tuple[str, str, str]] = {
    "allocator": ("omni_allocator.bench", "run",
                  "control allocation: us per allocate() vs a generic solver of eq. 71, optimality gap"),
    "graph": ("omni_bringup.bench_graph", "run", "ROS node graph: rates, latencies and deadline misses"),
    "sim": ("omni_harness.bench", "run", "ROS-free closed loop: simulated seconds per wall-clock second"),
    "campaign": ("omni_campaign.bench", "run",
                 "campaign throughput on 1 and 2 local Dask workers, and its overhead against a bare loop"),
}


def _load(name: str):
    module_name, _, _ = BENCHMARKS[name]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name and module_name.startswith(error.name):
            return None
        raise


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK")
    requested = _requested_benchmark()
    for name, (_, _, help_text) in BENCHMARKS.items():
        bench = sub.add_parser(name, help=help_text, description=help_text)
        bench.add_argument("--json", action="store_true", help="print one JSON object")
        bench.add_argument("--count", type=int, default=None, help="number of samples (benchmark default if omitted)")
        if name == requested:
            module = _load(name)
            if module is not None and hasattr(module, "add_arguments"):
                module.add_arguments(bench)


def _requested_benchmark() -> str | None:
    # argv is `omni bench <name> ...`: only the requested benchmark's module is imported to parse.
    args = sys.argv[1:]
    if len(args) >= 2 and args[0] == "bench" and args[1] in BENCHMARKS:
        return args[1]
    return None


def run(args: argparse.Namespace) -> int:
    name = getattr(args, "benchmark", None)
    if not name:
        print("omni bench: choose a benchmark: " + ", ".join(BENCHMARKS), file=sys.stderr)
        return 2
    if args.count is not None and args.count < 1:
        raise ValueError(f"--count = {args.count}; allowed: an integer >= 1")
    module_name, function_name, _ = BENCHMARKS[name]
    module = _load(name)
    if module is None or not hasattr(module, function_name):
        print(f"omni bench: benchmark {name!r} is not available yet ({module_name}.{function_name} does not exist)",
              file=sys.stderr)
        return 2
    return int(getattr(module, function_name)(args) or 0)
