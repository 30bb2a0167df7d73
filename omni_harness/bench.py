"""`omni bench sim`: how fast the ROS-free closed loop runs (simulated s per wall-clock s).

Flies ``figure8`` (profile ``paper`` by default: the full loop with sensors, observer and
latency) ``--count`` times and reports the best and median realtime factor, in wall-clock
and in CPU time (on the shared machine the wall-clock factor also measures the neighbours'
load), with the cost per simulated millisecond.

Before timing, a short warm-up run loads the compiled kernels (plant omni_sim._kernels, onboard
segment omni_harness._segment with the rate loop tick and allocator, observer) and fills the
Python-level caches, so no JIT or cache load is timed; the cost of that start is reported
separately: ``kernel_load_s`` (this process: numba import plus loading -- or, with a cold
cache, compiling -- the kernels) and ``cold_start_s`` (a fresh process importing the
plant and loading the kernel from the cache, what the ROS plant node pays at start).

``--breakdown`` adds the CPU time per simulated ms of each part of the loop (the compiled onboard
segment -- gyro, rate loop, allocator and plant between Python-level events, omni_harness._segment --,
the ticks it hands to the Python rate loop + allocator and plant, observer, sensors, offboard
controllers, the runner's own bookkeeping),
measured with per-call timers that add ~0.3 us per call (so the total exceeds the plain run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from omni_harness.runner import SimConfig, run as run_sim

WARM_UP_S = 0.3  # simulated seconds flown before timing


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="figure8", help="scenario to fly (default figure8)")
    parser.add_argument("--profile", default="paper", choices=("ideal", "paper"), help="sim profile (default paper)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--breakdown", action="store_true", help="also report the CPU time of each part of the loop")
    parser.add_argument("--no-cold-start", action="store_true",
                        help="skip the fresh-process start-up measurement (~1 s)")


def kernel_load_s() -> tuple[float, float, str]:
    """(wall s, CPU s to import numba and load the loop's kernels in this process, backend name).

    The kernels: the plant's, the onboard segment's (with the rate loop tick and allocator kernels it
    calls) and the observer's.  The backend names what flies: ``numba`` (plant kernel) plus
    ``+segment`` / ``+observer`` when those compiled too.
    """
    started, cpu = time.perf_counter(), time.process_time()
    from omni_mocap_bridge import observer
    from omni_sim import _kernels
    from omni_harness import _segment

    kernel = _kernels.load()
    backend = "numba" if kernel is not None else f"python ({_kernels.LOADER.error})"
    if kernel is not None:
        backend += "+segment" if _segment.load() is not None else f" (no segment: {_segment.LOADER.error})"
        backend += "+observer" if observer.load_kernels() is None else " (no compiled observer)"
    return time.perf_counter() - started, time.process_time() - cpu, backend


def cold_start_s() -> float:
    """Wall time for a fresh interpreter to import the plant and load its kernel (cache warm), minus bare start."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, (str(root), os.environ.get("PYTHONPATH")))))
    code = ("import time; t = time.perf_counter(); import omni_sim.plant, omni_sim._kernels as k; k.load(); "
            "print(time.perf_counter() - t)")   # the plant node's start (it flies no segment)
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        return float("nan")
    return float(result.stdout.split()[-1])


def measure(scenario: str = "figure8", profile: str = "paper", count: int = 1, duration_s: float | None = None,
            cold_start: bool = False) -> dict:
    """Realtime factors of ``count`` runs (after a warm-up) and the cost per simulated ms (dict of figures)."""
    load_s, load_cpu_s, backend = kernel_load_s()
    started = time.perf_counter()
    run_sim(SimConfig(scenario=scenario, profile=profile, seed=0, duration_s=WARM_UP_S))
    warm_up_s = time.perf_counter() - started
    factors, walls, cpu_factors, cpus = [], [], [], []
    metrics = {}
    for k in range(count):
        result = run_sim(SimConfig(scenario=scenario, profile=profile, seed=k, duration_s=duration_s))
        metrics = result.metrics
        factors.append(metrics["realtime_factor"])
        cpu_factors.append(metrics["realtime_factor_cpu"])
        walls.append(metrics["wall_s"])
        cpus.append(metrics["cpu_s"])
    sim_s = metrics["sim_s"]
    best_wall = min(walls)
    figures = {
        "benchmark": "sim",
        "scenario": scenario,
        "profile": profile,
        "runs": count,
        "plant_backend": backend,
        "sim_s": sim_s,
        "wall_s_best": best_wall,
        "wall_s_median": statistics.median(walls),
        "cpu_s_median": statistics.median(cpus),
        "realtime_factor": max(factors),
        "realtime_factor_median": statistics.median(factors),
        "realtime_factor_cpu": max(cpu_factors),
        "realtime_factor_cpu_median": statistics.median(cpu_factors),
        "us_per_simulated_ms": 1e3 * best_wall / sim_s if sim_s else float("nan"),
        "cpu_us_per_simulated_ms": 1e3 * min(cpus) / sim_s if sim_s else float("nan"),
        "target_realtime_factor": 50.0,
        "kernel_load_s": load_s,
        "kernel_load_cpu_s": load_cpu_s,
        "warm_up_s": warm_up_s,
        "rmse_position_m": metrics["rmse_position_m"],
        "rmse_attitude_rad": metrics["rmse_attitude_rad"],
    }
    if cold_start:
        figures["cold_start_s"] = cold_start_s()
    return figures


def breakdown(scenario: str = "figure8", profile: str = "paper", duration_s: float | None = None) -> dict:
    """CPU us per simulated ms of each part of the loop (one run, per-call thread-time timers)."""
    import collections

    from omni_allocator import rate as rate_mod
    from omni_mocap_bridge import observer as obs_mod
    from omni_sim import plant as plant_mod, sensors as sens_mod
    from omni_harness import _segment as segment_mod, runner as runner_mod

    spent: collections.Counter = collections.Counter()
    patched = []

    def wrap(owner, name: str, key: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            t0 = time.thread_time_ns()
            try:
                return original(*args, **kwargs)
            finally:
                spent[key] += time.thread_time_ns() - t0

        patched.append((owner, name, original))
        setattr(owner, name, timed)

    wrap(plant_mod.Plant, "step", "plant")
    wrap(segment_mod.OnboardSegment, "run", "onboard_segment_compiled")
    wrap(rate_mod.OnboardRateLoop, "step", "rate_loop_and_allocator")
    wrap(obs_mod.LuenbergerObserver, "update_pose", "observer_update")
    wrap(obs_mod.LuenbergerObserver, "update_poses", "observer_update")
    wrap(sens_mod.MocapSensor, "poll", "mocap")
    wrap(sens_mod.Gyro, "measure", "gyro")
    wrap(runner_mod.OffboardController, "tick", "offboard_incl_observer_predict")
    wrap(obs_mod.LuenbergerObserver, "predict", "observer_predict")
    try:
        metrics = run_sim(SimConfig(scenario=scenario, profile=profile, seed=0, duration_s=duration_s)).metrics
    finally:
        for owner, name, original in reversed(patched):
            setattr(owner, name, original)
    sim_ms = 1e3 * metrics["sim_s"]
    parts = {key: ns / 1e3 / sim_ms for key, ns in spent.items()}
    total = 1e6 * metrics["cpu_s"] / sim_ms
    # predict runs inside offboard.tick: counted once
    parts["runner_and_rest"] = total - sum(v for k, v in parts.items() if k != "observer_predict")
    return {"cpu_us_per_simulated_ms_total": total,
            "cpu_us_per_simulated_ms": dict(sorted(parts.items(), key=lambda kv: -kv[1]))}


def run(args: argparse.Namespace) -> int:
    count = args.count if getattr(args, "count", None) else 3
    started = time.perf_counter()
    figures = measure(getattr(args, "scenario", "figure8"), getattr(args, "profile", "paper"), count,
                      getattr(args, "duration", None), cold_start=not getattr(args, "no_cold_start", False))
    if getattr(args, "breakdown", False):
        figures["breakdown"] = breakdown(figures["scenario"], figures["profile"], getattr(args, "duration", None))
    figures["bench_wall_s"] = time.perf_counter() - started
    if getattr(args, "json", False):
        print(json.dumps(figures))
    else:
        print(f"sim {figures['scenario']} ({figures['profile']}, plant {figures['plant_backend']}): realtime factor "
              f"{figures['realtime_factor']:.1f} (median {figures['realtime_factor_median']:.1f}, CPU-time "
              f"{figures['realtime_factor_cpu']:.1f}, median {figures['realtime_factor_cpu_median']:.1f}, target "
              f"{figures['target_realtime_factor']:.0f}) over {count} run(s) of {figures['sim_s']:.2f} s; "
              f"{figures['cpu_us_per_simulated_ms']:.0f} us CPU per simulated ms")
        print(f"start-up: kernel load {figures['kernel_load_s']:.2f} s in this process, warm-up run "
              f"{figures['warm_up_s']:.2f} s" + (f", fresh process {figures['cold_start_s']:.2f} s"
                                                 if "cold_start_s" in figures else ""))
        if "breakdown" in figures:
            for key, value in figures["breakdown"]["cpu_us_per_simulated_ms"].items():
                print(f"  {key:32s} {value:6.1f} us/ms")
    return 0
