"""`omni bench allocator`: speed and optimality of the control allocation against a generic solver.

The workload is the 500 Hz rate loop's: a stream of random attainable wrench
commands (``B f`` for random feasible rotor thrusts f, eq. 13-14), each
allocated at t = k * 2 ms with the previous allocation fed back as the current
rotor thrusts, so the hysteresis state (and its tau_hyst shrinking) is
exercised as in flight, harder than in flight since consecutive commands are
unrelated.

The baseline solves the same problem (eq. 71 with the hysteresis set, and
eq. 78) with generic numerics: for every null-space group it enumerates all
2^m sign patterns, intersects each pattern's bias interval with the hysteresis
and power constraints, and minimises the cost on every non-empty interval with
``scipy.optimize.minimize_scalar`` (bounded); the unconstrained optimum and
the eq. 78 level set come from ``minimize_scalar`` / ``brentq``.  It runs on a
subset of the commands, in the same process, with the allocator's state
captured just before each call.

``reference_allocate`` is also what tests/test_allocation.py compares against.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import sys
import time
from typing import Any, Sequence

import numpy as np

from omni_allocator.allocation import ControlAllocator
from omni_model import default_vehicle_file, load_vehicle
from omni_model.vehicle import Vehicle

RATE_LOOP_DT_S = 0.002  # 500 Hz (§VI-A)


# -- generic reference solver ----------------------------------------------------
def _group_cost(a: np.ndarray, f_rot: np.ndarray, phi: float, eps: float) -> float:
    y = a + phi
    return float(np.sum((1.0 - eps) * np.abs(y) ** 1.5 + eps * (y - f_rot) ** 2))


def _group_power(a: np.ndarray, phi: float) -> float:
    return float(np.sum(np.abs(a + phi) ** 1.5))


def _pattern_intervals(a: np.ndarray, f_min: float, f_max: float,
                       required: Sequence[float]) -> list[tuple[float, float]]:
    """Bias intervals of every sign pattern (2^m) compatible with the required signs (0 = free)."""
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(a)):
        if any(r != 0.0 and s != r for s, r in zip(signs, required)):
            continue
        lo, hi = -math.inf, math.inf
        for s, ai in zip(signs, a):
            if s > 0:
                lo, hi = max(lo, f_min - ai), min(hi, f_max - ai)
            else:
                lo, hi = max(lo, -f_max - ai), min(hi, -f_min - ai)
        if lo <= hi:
            out.append((lo, hi))
    return out


def reference_group(a: np.ndarray, f_rot: np.ndarray, locks: Sequence[tuple[float, float] | None],
                    tau_s: float, eps: float, f_min: float, f_max: float,
                    power_constraint: bool = True) -> tuple[float | None, float]:
    """Eq. 76 (+ hysteresis, + eq. 78) for one group by enumeration and scipy: (phi*, tau_hyst used)."""
    from scipy.optimize import brentq, minimize_scalar

    a = np.asarray(a, dtype=float)
    f_rot = np.asarray(f_rot, dtype=float)
    span = 4.0 * f_max + float(np.max(np.abs(a))) + float(np.max(np.abs(f_rot)))

    def cost(p: float) -> float:
        return _group_cost(a, f_rot, p, eps)

    phi_t = minimize_scalar(cost, bracket=(-span, span), method="brent", tol=1e-13).x
    # tau_hyst candidates: the configured one, then the age of every lock, oldest first.
    ages = sorted({lock[1] for lock in locks if lock is not None}, reverse=True)
    intervals: list[tuple[float, float]] = []
    tau_used = tau_s
    for tau in [tau_s, *ages]:
        required = [lock[0] if (lock is not None and lock[1] < tau) else 0.0 for lock in locks]
        intervals = _pattern_intervals(a, f_min, f_max, required)
        tau_used = tau
        if intervals:
            break
    if not intervals:
        return None, tau_used
    if any(lo <= phi_t <= hi for lo, hi in intervals):
        return float(phi_t), tau_used
    if power_constraint:
        limit = _group_power(a, phi_t)
        phi_p = minimize_scalar(lambda p: _group_power(a, p), bracket=(-span, span), method="brent", tol=1e-13).x
        level = lambda p: _group_power(a, p) - limit  # noqa: E731

        p_lo = brentq(level, -span - 10.0, phi_p, xtol=1e-14) if level(phi_p) < 0 else phi_p
        p_hi = brentq(level, phi_p, span + 10.0, xtol=1e-14) if level(phi_p) < 0 else phi_p
        p_lo, p_hi = min(p_lo, phi_t), max(p_hi, phi_t)
        thrifty = [(max(lo, p_lo), min(hi, p_hi)) for lo, hi in intervals if max(lo, p_lo) <= min(hi, p_hi)]
        if thrifty:
            intervals = thrifty
    best_phi, best_cost = None, math.inf
    for lo, hi in intervals:
        trials = [lo, hi]
        if hi > lo:
            trials.append(minimize_scalar(cost, bounds=(lo, hi), method="bounded",
                                          options={"xatol": 1e-12}).x)
        for p in trials:
            c = cost(p)
            if c < best_cost:
                best_phi, best_cost = float(p), c
    return best_phi, tau_used


def reference_allocate(vehicle: Vehicle, wrench_alloc: np.ndarray, rotor_thrust: np.ndarray,
                       last_sign: Sequence[float], last_reversal_s: Sequence[float], t: float,
                       tau_s: float, eps: float, power_constraint: bool = True):
    """Generic solution of eq. 71 for a block-structured vehicle: (thrust (N,), biases, tau_hyst used).

    ``wrench_alloc`` is the wrench to allocate (already divided by the efficacy, already scaled).
    A rotor is locked to ``last_sign`` when it reversed less than ``tau_s`` before ``t``.
    """
    groups = vehicle.null_space_groups
    if groups is None:
        raise ValueError("reference_allocate needs a vehicle whose null space has rotor groups")
    b = np.asarray(vehicle.wrench_map)
    base = np.linalg.pinv(b) @ np.asarray(wrench_alloc, dtype=float)
    f_rot = np.asarray(rotor_thrust, dtype=float)
    thrust = base.copy()
    biases = []
    tau_used = tau_s
    for g in groups:
        idx = list(g)
        locks = []
        for i in idx:
            age = t - last_reversal_s[i]
            locks.append((last_sign[i], age) if (last_sign[i] != 0.0 and age < tau_s) else None)
        phi, used = reference_group(base[idx], f_rot[idx], locks, tau_s, eps, vehicle.rotor.f_min_N,
                                    vehicle.rotor.f_max_N, power_constraint)
        if phi is None:
            raise ValueError("command not attainable")
        thrust[idx] += phi
        biases.append(phi)
        tau_used = min(tau_used, used)
    return thrust, biases, tau_used


def random_attainable_wrench(vehicle: Vehicle, rng: np.random.Generator,
                             efficacy: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """diag(e) B f for random feasible thrusts f (random signs, |f_i| uniform in [f_min, f_max])."""
    n = vehicle.rotor_count
    magnitude = rng.uniform(vehicle.rotor.f_min_N, vehicle.rotor.f_max_N, n)
    signs = rng.choice((-1.0, 1.0), n)
    wrench = np.asarray(vehicle.wrench_map) @ (signs * magnitude)
    wrench[:3] *= efficacy[0]
    wrench[3:] *= efficacy[1]
    return wrench


# -- the benchmark -----------------------------------------------------------------
def measure(vehicle: Vehicle, count: int = 10000, baseline_count: int = 300, seed: int = 0) -> dict[str, Any]:
    """Time ``allocate`` on ``count`` commands and the generic solver on ``baseline_count`` of them."""
    if count < 1 or baseline_count < 0:
        raise ValueError(f"count must be >= 1 and baseline_count >= 0, got {count}, {baseline_count}")
    rng = np.random.default_rng(seed)
    allocator = ControlAllocator(vehicle)
    commands = [random_attainable_wrench(vehicle, rng) for _ in range(count)]
    baseline_every = max(1, count // baseline_count) if baseline_count else count + 1
    captured = []
    wall = np.empty(count)
    cpu = np.empty(count)
    rotor_thrust = np.zeros(vehicle.rotor_count)
    perf = time.perf_counter_ns
    thread = time.thread_time_ns
    saturated = 0
    shrunk = 0
    locked = 0
    # Warm up caches and the interpreter's specialisations outside the timed loop.
    warm = ControlAllocator(vehicle)
    for k in range(200):
        warm.allocate(commands[k % count], rotor_thrust, k * RATE_LOOP_DT_S)
    for k, command in enumerate(commands):
        t = k * RATE_LOOP_DT_S
        if k % baseline_every == 0 and len(captured) < baseline_count:
            state = (list(allocator._last_sign), list(allocator._last_reversal), allocator._signs_known)
        else:
            state = None
        c0 = thread()
        w0 = perf()
        result = allocator.allocate(command, rotor_thrust, t)
        w1 = perf()
        c1 = thread()
        wall[k] = (w1 - w0) * 1e-3
        cpu[k] = (c1 - c0) * 1e-3
        if state is not None:
            captured.append((command, rotor_thrust, t, state, result))
        saturated += result.saturated
        shrunk += result.hysteresis_s < allocator.params.hysteresis_s
        locked += bool(result.reversal_locked.any())
        rotor_thrust = result.rotor_thrust
    base_wall = []
    gaps = []
    max_phi_diff = 0.0
    eps = allocator.params.epsilon
    tau = allocator.params.hysteresis_s
    for command, f_rot, t, (last_sign, last_rev, known), result in captured:
        if not known:
            last_sign = [1.0 if f > 0 else (-1.0 if f < 0 else 0.0) for f in f_rot]
        alloc_wrench = command * result.scale
        w0 = time.perf_counter_ns()
        thrust, biases, _ = reference_allocate(vehicle, alloc_wrench, f_rot, last_sign, last_rev, t, tau, eps,
                                               allocator.params.power_constraint)
        base_wall.append((time.perf_counter_ns() - w0) * 1e-3)
        ours = allocator.cost(result.rotor_thrust, f_rot)
        reference = allocator.cost(thrust, f_rot)
        gaps.append((ours - reference) / max(abs(reference), 1e-12))
        max_phi_diff = max(max_phi_diff, float(np.max(np.abs(np.asarray(biases) - result.bias))))
    median_us = float(np.median(wall))
    report: dict[str, Any] = {
        "benchmark": "allocator",
        "vehicle": vehicle.name,
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "count": count,
        "median_us": median_us,
        "p99_us": float(np.percentile(wall, 99)),
        "cpu_median_us": float(np.median(cpu)),
        "cpu_p99_us": float(np.percentile(cpu, 99)),
        "baseline": "per group: all 2^m sign patterns x scipy minimize_scalar(bounded) per feasible interval",
        "baseline_count": len(base_wall),
        "baseline_median_us": float(np.median(base_wall)) if base_wall else None,
        "speedup": float(np.median(base_wall)) / median_us if base_wall else None,
        "max_gap": float(max(gaps)) if gaps else None,
        "max_bias_difference_N": max_phi_diff if gaps else None,
        "workload": "random attainable commands at 500 Hz, allocated thrust fed back as rotor_thrust",
        "fraction_saturated": saturated / count,
        "fraction_hysteresis_locked": locked / count,
        "fraction_hysteresis_shrunk": shrunk / count,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "cpu_count": os.cpu_count(),
        "targets": {"median_us": 20.0, "speedup": 100.0, "max_gap": 1e-6},
    }
    return report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default=None, help="vehicle params file (default: params/vehicle.yaml)")
    parser.add_argument("--baseline-count", type=int, default=300,
                        help="commands also solved by the generic baseline (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    vehicle = load_vehicle(args.vehicle or default_vehicle_file())
    count = args.count if getattr(args, "count", None) else 10000
    report = measure(vehicle, count=count, baseline_count=getattr(args, "baseline_count", 300),
                     seed=getattr(args, "seed", 0))
    if getattr(args, "json", False):
        print(json.dumps(report))
        return 0
    rows = [
        ("allocate() median", f"{report['median_us']:.1f} us", "<= 20 us"),
        ("allocate() p99", f"{report['p99_us']:.1f} us", ""),
        ("allocate() CPU-time median", f"{report['cpu_median_us']:.1f} us", ""),
        (f"generic baseline median ({report['baseline_count']} cmds)",
         f"{report['baseline_median_us']:.0f} us" if report["baseline_median_us"] else "-", ""),
        ("speedup", f"{report['speedup']:.0f}x" if report["speedup"] else "-", ">= 100x"),
        ("max relative optimality gap", f"{report['max_gap']:.2e}" if report["max_gap"] is not None else "-",
         "<= 1e-6"),
        ("saturated / locked / tau shrunk",
         f"{report['fraction_saturated']:.1%} / {report['fraction_hysteresis_locked']:.1%} / "
         f"{report['fraction_hysteresis_shrunk']:.1%}", ""),
    ]
    print(f"allocator benchmark: {report['vehicle']}, {report['count']} commands, "
          f"Python {report['python']} ({report['implementation']}), load {report['load_average_1min']:.2f} "
          f"on {report['cpu_count']} CPUs")
    width = max(len(r[0]) for r in rows)
    for name, value, target in rows:
        print(f"  {name:<{width}}  {value:>14}  {target}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--count", type=int, default=10000)
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
