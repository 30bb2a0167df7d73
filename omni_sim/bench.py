"""`omni bench sim`: how fast the ROS-free closed loop runs (simulated s per wall-clock s).

Flies ``figure8`` (profile ``paper`` by default: the full loop with sensors, observer and
latency) ``--count`` times and reports the best and median realtime factor together with the
per-loop cost, so a regression shows where it came from.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from omni_sim.runner import SimConfig, run as run_sim


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="figure8", help="scenario to fly (default figure8)")
    parser.add_argument("--profile", default="paper", choices=("ideal", "paper"), help="sim profile (default paper)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")


def measure(scenario: str = "figure8", profile: str = "paper", count: int = 1, duration_s: float | None = None) -> dict:
    """Realtime factors of ``count`` runs and the cost per plant/rate-loop tick (dict of figures)."""
    factors, walls, cpu_factors = [], [], []
    metrics = {}
    for k in range(count):
        result = run_sim(SimConfig(scenario=scenario, profile=profile, seed=k, duration_s=duration_s))
        metrics = result.metrics
        factors.append(metrics["realtime_factor"])
        cpu_factors.append(metrics["realtime_factor_cpu"])
        walls.append(metrics["wall_s"])
    sim_s = metrics["sim_s"]
    best_wall = min(walls)
    return {
        "benchmark": "sim",
        "scenario": scenario,
        "profile": profile,
        "runs": count,
        "sim_s": sim_s,
        "wall_s_best": best_wall,
        "wall_s_median": statistics.median(walls),
        "realtime_factor": max(factors),
        "realtime_factor_median": statistics.median(factors),
        "realtime_factor_cpu": max(cpu_factors),
        "us_per_simulated_ms": 1e3 * best_wall / sim_s if sim_s else float("nan"),
        "target_realtime_factor": 50.0,
        "rmse_position_m": metrics["rmse_position_m"],
        "rmse_attitude_rad": metrics["rmse_attitude_rad"],
    }


def run(args: argparse.Namespace) -> int:
    count = args.count if getattr(args, "count", None) else 3
    started = time.perf_counter()
    figures = measure(getattr(args, "scenario", "figure8"), getattr(args, "profile", "paper"), count,
                      getattr(args, "duration", None))
    figures["bench_wall_s"] = time.perf_counter() - started
    if getattr(args, "json", False):
        print(json.dumps(figures))
    else:
        print(f"sim {figures['scenario']} ({figures['profile']}): realtime factor {figures['realtime_factor']:.1f} "
              f"(median {figures['realtime_factor_median']:.1f}, CPU-time {figures['realtime_factor_cpu']:.1f}, "
              f"target {figures['target_realtime_factor']:.0f}) "
              f"over {count} run(s) of {figures['sim_s']:.2f} s; {figures['us_per_simulated_ms']:.0f} us per simulated ms")
    return 0
