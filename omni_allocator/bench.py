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

``reference_allocate`` is also what tests/unit/omni_allocator/test_allocation.py compares against.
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


def slsqp_allocate(vehicle: Vehicle, wrench_alloc: np.ndarray, rotor_thrust: np.ndarray,
                   last_sign: Sequence[float], last_reversal_s: Sequence[float], t: float,
                   tau_s: float, eps: float) -> tuple[np.ndarray, float]:
    """Eq. 71 over F_hyst solved in the N-dimensional thrust space by SLSQP, one run per sign pattern.

    Only sign patterns whose box {f_min <= s_i f_i <= f_max} meets {B f = v} are run (their bias
    intervals are non-empty); tau_hyst is shrunk per group as the allocator does.  No eq. 78.
    Returns (thrust, tau_hyst used).
    """
    from scipy.optimize import minimize

    groups = vehicle.null_space_groups
    if groups is None:
        raise ValueError("slsqp_allocate needs a vehicle whose null space has rotor groups")
    b = np.asarray(vehicle.wrench_map)
    f_min, f_max = vehicle.rotor.f_min_N, vehicle.rotor.f_max_N
    v = np.asarray(wrench_alloc, dtype=float)
    f_rot = np.asarray(rotor_thrust, dtype=float)
    base = np.linalg.pinv(b) @ v
    n = b.shape[1]
    per_group = []
    tau_used = tau_s
    for g in groups:
        # tau_hyst is shrunk per group (the groups are independent), oldest reversal first.
        idx = list(g)
        ages = sorted({t - last_reversal_s[i] for i in idx
                       if last_sign[i] != 0.0 and t - last_reversal_s[i] < tau_s}, reverse=True)
        for tau in [tau_s, *ages]:
            required = [last_sign[i] if (last_sign[i] != 0.0 and t - last_reversal_s[i] < tau) else 0.0
                        for i in idx]
            options = []
            for signs in itertools.product((-1.0, 1.0), repeat=len(idx)):
                if any(r != 0.0 and s_ != r for s_, r in zip(signs, required)):
                    continue
                lo = max((f_min if s_ > 0 else -f_max) - base[i] for s_, i in zip(signs, idx))
                hi = min((f_max if s_ > 0 else -f_min) - base[i] for s_, i in zip(signs, idx))
                if lo <= hi:
                    options.append((idx, signs))
            if options:
                tau_used = min(tau_used, tau)
                break
        else:
            raise ValueError("command not attainable")
        per_group.append(options)

    def cost(f: np.ndarray) -> float:
        return float(np.sum((1.0 - eps) * np.abs(f) ** 1.5 + eps * (f - f_rot) ** 2))

    def grad(f: np.ndarray) -> np.ndarray:
        return 1.5 * (1.0 - eps) * np.sign(f) * np.sqrt(np.abs(f)) + 2.0 * eps * (f - f_rot)

    equality = {"type": "eq", "fun": lambda f: b @ f - v, "jac": lambda f: b}
    best, best_cost = None, math.inf
    for combination in itertools.product(*per_group):
        bounds = [None] * n
        for idx, signs in combination:
            for i, s_ in zip(idx, signs):
                bounds[i] = (f_min, f_max) if s_ > 0 else (-f_max, -f_min)
        x0 = np.clip(base, [lo for lo, _ in bounds], [hi for _, hi in bounds])
        solution = minimize(cost, x0, jac=grad, method="SLSQP", bounds=bounds, constraints=[equality],
                            options={"ftol": 1e-12, "maxiter": 500})
        f = solution.x
        if np.max(np.abs(b @ f - v)) > 1e-7:
            continue
        c = cost(f)
        if c < best_cost:
            best, best_cost = f, c
    if best is None:
        raise ValueError("SLSQP found no feasible thrusts")
    return best, tau_used


# -- the benchmark -----------------------------------------------------------------
WORKLOADS = {
    "independent": "random attainable commands, previous allocation fed back, calls 1 s apart "
                   "(hysteresis expired: eq. 76-78 only)",
    "random_500hz": "random attainable commands every 2 ms, previous allocation fed back "
                    "(hysteresis locks and tau_hyst shrinking on nearly every call: the worst case)",
    "smooth_500hz": "commands interpolated between random attainable waypoints 0.25 s apart, 2 ms steps, "
                    "fed back (flight-like; occasional reversals and locks)",
}
PRIMARY_WORKLOAD = "independent"


def _commands(vehicle: Vehicle, workload: str, count: int, rng: np.random.Generator):
    """(command, t) pairs of a workload."""
    if workload == "independent":
        return [(random_attainable_wrench(vehicle, rng), float(k)) for k in range(count)]
    if workload == "random_500hz":
        return [(random_attainable_wrench(vehicle, rng), k * RATE_LOOP_DT_S) for k in range(count)]
    if workload == "smooth_500hz":
        per_segment = 125
        points = [random_attainable_wrench(vehicle, rng) for _ in range(count // per_segment + 2)]
        out = []
        for k in range(count):
            segment, step = divmod(k, per_segment)
            s = step / per_segment
            out.append(((1.0 - s) * points[segment] + s * points[segment + 1], k * RATE_LOOP_DT_S))
        return out
    raise ValueError(f"unknown workload {workload!r}; valid: {', '.join(WORKLOADS)}")


def _time_workload(vehicle: Vehicle, workload: str, count: int, capture: int, seed: int):
    rng = np.random.default_rng(seed)
    commands = _commands(vehicle, workload, count, rng)
    allocator = ControlAllocator(vehicle)
    every = max(1, count // capture) if capture else count + 1
    captured = []
    wall = np.empty(count)
    cpu = np.empty(count)
    rotor_thrust = np.zeros(vehicle.rotor_count)
    perf = time.perf_counter_ns
    thread = time.thread_time_ns
    counts = {"saturated": 0, "locked": 0, "shrunk": 0}
    tau = allocator.params.hysteresis_s
    # Warm up the interpreter's specialisations outside the timed loop.
    warm = ControlAllocator(vehicle)
    for k in range(300):
        warm.allocate(commands[k % count][0], rotor_thrust, k * RATE_LOOP_DT_S)
    for k, (command, t) in enumerate(commands):
        take = k % every == 0 and len(captured) < capture
        if take:
            sign, reversal, _ = allocator.hysteresis_arrays()
            state = (sign.tolist(), reversal.tolist(), allocator.hysteresis_scalars()[2])
        c0 = thread()
        w0 = perf()
        result = allocator.allocate(command, rotor_thrust, t)
        w1 = perf()
        c1 = thread()
        wall[k] = (w1 - w0) * 1e-3
        cpu[k] = (c1 - c0) * 1e-3
        if take:
            captured.append((command, rotor_thrust, t, state, result))
        counts["saturated"] += result.saturated
        counts["locked"] += bool(result.reversal_locked.any())
        counts["shrunk"] += result.hysteresis_s < tau
        rotor_thrust = result.rotor_thrust
    summary = {
        "description": WORKLOADS[workload],
        "count": count,
        "median_us": float(np.median(wall)),
        "p99_us": float(np.percentile(wall, 99)),
        "cpu_median_us": float(np.median(cpu)),
        "cpu_p99_us": float(np.percentile(cpu, 99)),
        "fraction_saturated": counts["saturated"] / count,
        "fraction_hysteresis_locked": counts["locked"] / count,
        "fraction_hysteresis_shrunk": counts["shrunk"] / count,
    }
    return summary, captured


def _state_allocator(vehicle: Vehicle, state, t_previous: float, **options) -> ControlAllocator:
    """A fresh allocator carrying a captured hysteresis state."""
    allocator = ControlAllocator(vehicle, **options)
    last_sign, last_rev, known = state
    sign, reversal, _ = allocator.hysteresis_arrays()
    sign[:] = last_sign
    reversal[:] = last_rev
    allocator.set_hysteresis_scalars(t_previous, max(last_rev), known)
    return allocator


def _baselines(vehicle: Vehicle, captured, slsqp_count: int):
    """Generic solvers on captured calls: times (us) and relative optimality gaps of ours."""
    eps = 0.95
    tau = 0.75
    scalar_us, slsqp_us, gaps_scalar, gaps_slsqp = [], [], [], []
    scalar_cpu_us, slsqp_cpu_us = [], []
    max_bias = 0.0

    def cost(f, f_rot):
        return float(np.sum((1 - eps) * np.abs(f) ** 1.5 + eps * (np.asarray(f) - f_rot) ** 2))

    for n, (command, f_rot, t, state, result) in enumerate(captured):
        last_sign, last_rev, known = state
        if not known:
            last_sign = [1.0 if f > 0 else (-1.0 if f < 0 else 0.0) for f in f_rot]
        wrench = command * result.scale
        c0 = time.thread_time_ns()
        w0 = time.perf_counter_ns()
        thrust, biases, _ = reference_allocate(vehicle, wrench, f_rot, last_sign, last_rev, t, tau, eps, True)
        scalar_us.append((time.perf_counter_ns() - w0) * 1e-3)
        scalar_cpu_us.append((time.thread_time_ns() - c0) * 1e-3)
        reference = cost(thrust, f_rot)
        gaps_scalar.append((cost(result.rotor_thrust, f_rot) - reference) / max(reference, 1e-12))
        max_bias = max(max_bias, float(np.max(np.abs(np.asarray(biases) - result.bias))))
        if n < slsqp_count:
            c0 = time.thread_time_ns()
            w0 = time.perf_counter_ns()
            thrust, _ = slsqp_allocate(vehicle, wrench, f_rot, last_sign, last_rev, t, tau, eps)
            slsqp_us.append((time.perf_counter_ns() - w0) * 1e-3)
            slsqp_cpu_us.append((time.thread_time_ns() - c0) * 1e-3)
            # Same problem for ours: eq. 71 with the hysteresis set, without eq. 78.
            plain = _state_allocator(vehicle, state, -math.inf, power_constraint=False)
            ours = plain.allocate(command, f_rot, t)
            reference = cost(thrust, f_rot)
            gaps_slsqp.append((cost(ours.rotor_thrust, f_rot) - reference) / max(reference, 1e-12))
    return scalar_us, slsqp_us, gaps_scalar, gaps_slsqp, max_bias, scalar_cpu_us, slsqp_cpu_us


def measure(vehicle: Vehicle, count: int = 10000, baseline_count: int = 300, slsqp_count: int = 300,
            seed: int = 0, workloads: Sequence[str] = tuple(WORKLOADS)) -> dict[str, Any]:
    """Time ``allocate`` on every workload; generic baselines on ``baseline_count`` captured calls."""
    if count < 1 or baseline_count < 0 or slsqp_count < 0:
        raise ValueError(f"count must be >= 1, baseline counts >= 0; got {count}, {baseline_count}, {slsqp_count}")
    if PRIMARY_WORKLOAD not in workloads:
        workloads = (PRIMARY_WORKLOAD, *workloads)
    summaries: dict[str, Any] = {}
    gaps_scalar: list[float] = []
    gaps_slsqp: list[float] = []
    max_bias = 0.0
    primary_scalar: list[float] = []
    primary_slsqp: list[float] = []
    for n, workload in enumerate(workloads):
        summary, captured = _time_workload(vehicle, workload, count, baseline_count, seed + n)
        scalar_us, slsqp_us, g_scalar, g_slsqp, bias, scalar_cpu, slsqp_cpu = _baselines(
            vehicle, captured, slsqp_count if workload == PRIMARY_WORKLOAD else min(slsqp_count, 20))
        summary["scalar_median_us"] = float(np.median(scalar_us)) if scalar_us else None
        summary["slsqp_median_us"] = float(np.median(slsqp_us)) if slsqp_us else None
        summary["scalar_cpu_median_us"] = float(np.median(scalar_cpu)) if scalar_cpu else None
        summary["slsqp_cpu_median_us"] = float(np.median(slsqp_cpu)) if slsqp_cpu else None
        summary["max_gap_scalar"] = float(max(g_scalar)) if g_scalar else None
        summary["max_gap_slsqp"] = float(max(g_slsqp)) if g_slsqp else None
        summaries[workload] = summary
        gaps_scalar += g_scalar
        gaps_slsqp += g_slsqp
        max_bias = max(max_bias, bias)
        if workload == PRIMARY_WORKLOAD:
            primary_scalar, primary_slsqp = scalar_us, slsqp_us
    primary = summaries[PRIMARY_WORKLOAD]
    median_us = primary["median_us"]
    baseline = float(np.median(primary_scalar)) if primary_scalar else None
    slsqp = float(np.median(primary_slsqp)) if primary_slsqp else None
    return {
        "benchmark": "allocator",
        "vehicle": vehicle.name,
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "count": count,
        "workload": PRIMARY_WORKLOAD,
        "median_us": median_us,
        "p99_us": primary["p99_us"],
        "cpu_median_us": primary["cpu_median_us"],
        "baseline": "generic solver of eq. 71 with the hysteresis set: scipy SLSQP over the N rotor thrusts "
                    "(B f = v, f_min <= s_i f_i <= f_max) for every sign pattern s whose box meets B f = v; "
                    "compared with our allocator without eq. 78 on the same calls",
        "baseline_count": len(primary_slsqp),
        "baseline_median_us": slsqp,
        "speedup": slsqp / median_us if slsqp else None,
        "baseline_cpu_median_us": primary["slsqp_cpu_median_us"],
        "cpu_speedup": (primary["slsqp_cpu_median_us"] / primary["cpu_median_us"]
                        if primary["slsqp_cpu_median_us"] else None),
        "max_gap": _max_gap(*gaps_slsqp, *gaps_scalar),
        "scalar_baseline": "the reduced problem (eq. 76 + hysteresis + eq. 78) by generic numerics: per group all "
                           "2^m sign patterns, scipy minimize_scalar(bounded) on every feasible interval",
        "scalar_baseline_count": len(primary_scalar),
        "scalar_baseline_median_us": baseline,
        "scalar_speedup": baseline / median_us if baseline else None,
        "scalar_cpu_speedup": (primary["scalar_cpu_median_us"] / primary["cpu_median_us"]
                               if primary["scalar_cpu_median_us"] else None),
        "timing_note": "median_us etc. are wall-clock (perf_counter); cpu_* are thread CPU time, which leaves "
                       "out the time the process was descheduled on a loaded machine (long baseline calls "
                       "are preempted far more often than 20 us ones)",
        "max_gap_slsqp": float(max(gaps_slsqp)) if gaps_slsqp else None,
        "max_gap_scalar": float(max(gaps_scalar)) if gaps_scalar else None,
        "gap_definition": "(J_ours - J_baseline) / J_baseline, J = eq. 71 objective; max over all compared calls",
        "max_bias_difference_N": max_bias,
        "workloads": summaries,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "cpu_count": os.cpu_count(),
        "targets": {"median_us": 20.0, "speedup": 100.0, "max_gap": 1e-6},
    }


def flip_demo(vehicle: Vehicle, rate_rad_s: float = 0.6, angle_rad: float = math.pi) -> dict[str, Any]:
    """Fig. 17 / §VI-D: rotate about body x at 0.6 rad/s for pi rad producing m g upward in world.

    Zero torque is commanded and the allocated thrusts are fed back as the current rotor thrusts
    (perfect rotors).  Returns the bias jumps (time, group, size) and the rotor reversals.
    """
    from omni_model.rotation import quat_from_axis_angle, quat_to_matrix

    allocator = ControlAllocator(vehicle)
    mg = vehicle.mass_kg * vehicle.body.gravity_m_s2
    steps = int(round(angle_rad / rate_rad_s / RATE_LOOP_DT_S))
    f_rot = np.zeros(vehicle.rotor_count)
    previous = None
    jumps, reversals = [], []
    bias_range = [math.inf, -math.inf]
    for k in range(steps + 1):
        t = k * RATE_LOOP_DT_S
        r_bw = quat_to_matrix(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), rate_rad_s * t))
        wrench = np.concatenate([r_bw.T @ np.array([0.0, 0.0, mg]), np.zeros(3)])
        result = allocator.allocate(wrench, f_rot, t)
        if previous is not None:
            for group, (old, new) in enumerate(zip(previous.bias, result.bias)):
                if abs(new - old) > vehicle.rotor.f_min_N:
                    jumps.append({"t_s": round(t, 3), "group": group + 1, "jump_N": round(float(new - old), 4)})
            for i in np.flatnonzero(np.sign(previous.rotor_thrust) != np.sign(result.rotor_thrust)):
                reversals.append({"t_s": round(t, 3), "rotor": int(i) + 1})
        if len(result.bias):
            bias_range = [min(bias_range[0], float(np.min(result.bias))), max(bias_range[1], float(np.max(result.bias)))]
        previous = result
        f_rot = result.rotor_thrust
    return {"duration_s": steps * RATE_LOOP_DT_S, "two_f_min_N": 2 * vehicle.rotor.f_min_N,
            "bias_jumps": jumps, "reversals": reversals, "bias_range_N": bias_range}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default=None, help="vehicle params file (default: params/vehicle.yaml)")
    parser.add_argument("--baseline-count", type=int, default=300,
                        help="calls per workload also solved by the generic baseline (default 300)")
    parser.add_argument("--slsqp-count", type=int, default=300,
                        help="calls of the main workload also solved by the SLSQP baseline (default 300)")
    parser.add_argument("--workload", action="append", choices=list(WORKLOADS), default=None,
                        help=f"workload(s) to time (default: all; {PRIMARY_WORKLOAD} is always run)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--flip", action="store_true",
                        help="instead: the Fig. 17 half turn about body x (bias jumps of 2 f_min, reversals)")


def _max_gap(*gaps: float | None) -> float | None:
    values = [float(g) for g in gaps if g is not None]
    return max(values) if values else None


def _fmt(value: float | None, pattern: str) -> str:
    return "-" if value is None else format(value, pattern)


def run(args: argparse.Namespace) -> int:
    vehicle = load_vehicle(getattr(args, "vehicle", None) or default_vehicle_file())
    if getattr(args, "flip", False):
        demo = flip_demo(vehicle)
        if getattr(args, "json", False):
            print(json.dumps(demo))
            return 0
        print(f"Fig. 17 half turn about body x at 0.6 rad/s ({demo['duration_s']:.2f} s), m g up, zero torque:")
        for jump in demo["bias_jumps"]:
            print(f"  t = {jump['t_s']:5.3f} s  bias phi_{jump['group']} jumps by {jump['jump_N']:+.3f} N "
                  f"(2 f_min = {demo['two_f_min_N']:.2f} N)")
        print("  reversals: " + ", ".join(f"rotor {r['rotor']} at {r['t_s']:.3f} s" for r in demo["reversals"]))
        return 0
    count = getattr(args, "count", None) or 10000
    report = measure(vehicle, count=count, baseline_count=getattr(args, "baseline_count", 300),
                     slsqp_count=getattr(args, "slsqp_count", 300), seed=getattr(args, "seed", 0),
                     workloads=tuple(getattr(args, "workload", None) or WORKLOADS))
    if getattr(args, "json", False):
        print(json.dumps(report))
        return 0
    print(f"allocator benchmark: {report['vehicle']}, {report['count']} commands per workload, "
          f"Python {report['python']} ({report['implementation']}), load {report['load_average_1min']:.2f} "
          f"on {report['cpu_count']} CPUs")
    print("  per workload: allocate() wall-clock median / p99 and CPU-time median; generic baselines' medians on "
          "captured calls; locked/shrunk: share of calls with a hysteresis lock / a shrunk tau_hyst")
    header = f"  {'workload':<14} {'median':>8} {'p99':>8} {'cpu med':>8} {'scalar':>9} {'slsqp':>9} " \
             f"{'max gap':>9} {'locked':>7} {'shrunk':>7}"
    print(header)
    for name, w in report["workloads"].items():
        print(f"  {name:<14} {w['median_us']:>6.1f}us {w['p99_us']:>6.1f}us {w['cpu_median_us']:>6.1f}us "
              f"{_fmt(w['scalar_median_us'], '>7.0f')}us {_fmt(w['slsqp_median_us'], '>7.0f')}us "
              f"{_fmt(_max_gap(w['max_gap_scalar'], w['max_gap_slsqp']), '>9.1e')} "
              f"{w['fraction_hysteresis_locked']:>7.1%} "
              f"{w['fraction_hysteresis_shrunk']:>7.1%}")
    print(f"  CPU-time speedups: {_fmt(report['cpu_speedup'], '.0f')}x vs SLSQP, "
          f"{_fmt(report['scalar_cpu_speedup'], '.0f')}x vs the scalar baseline")
    print(f"  {report['workload']}: median {report['median_us']:.1f} us (target <= 20); "
          f"speedup {_fmt(report['speedup'], '.0f')}x vs SLSQP on eq. 71 ({report['baseline_count']} calls), "
          f"{_fmt(report['scalar_speedup'], '.0f')}x vs the scalar baseline ({report['scalar_baseline_count']} calls) "
          f"(target >= 100); max gap {_fmt(report['max_gap'], '.1e')} (target <= 1e-6)")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--count", type=int, default=10000)
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
