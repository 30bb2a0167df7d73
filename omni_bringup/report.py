"""Fig. 15-17 style report of a recorded flight (a rosbag2 bag of the node graph), no rclpy needed.

Data come from the bag only (decoded by rosbags from the schema text in the bag):

* vehicle state: ``sim/ground_truth`` (true state, 200 Hz) if recorded, else the observer's
  ``state/odometry``;
* reference: ``reference/setpoint`` (omni_msgs/FullState, stamped with the time it is for),
  interpolated to the state's stamps (positions linearly, attitudes by normalised linear
  interpolation between neighbouring 20 ms samples -- both far below the tracking error);
* ``rotor/command``: thrust commands per rotor (Fig. 16) and null-space biases phi (Fig. 17);
* ``wrench/command``: commanded body force and torque (Fig. 17).

Time axis: header stamps (simulation time), so a lockstep bag and a real-time bag read alike.
Errors follow omni_harness.metrics (the numbers `omni sim` prints): Euclidean position error and
the angle of the shortest rotation between reference and vehicle attitude; RMSE over the span
where both reference and state exist.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from omni_bringup import bag as bagmod


def _stamp(msg: Any) -> float | None:
    header = getattr(msg, "header", None)
    if header is not None:
        return header.stamp.sec + header.stamp.nanosec * 1e-9
    clock = getattr(msg, "clock", None)
    if clock is not None:
        return clock.sec + clock.nanosec * 1e-9
    return None


def _vec(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def _quat_wxyz(q: Any) -> list[float]:
    return [q.w, q.x, q.y, q.z]


def topic_suffix(topic: str, namespaced: dict[str, Any]) -> str | None:
    """The fully qualified topic of ``namespaced`` ending in ``/topic`` (namespace-agnostic)."""
    matches = [name for name in namespaced if name == topic or name.endswith("/" + topic)]
    return sorted(matches, key=len)[0] if matches else None


def load_flight(bag_path: str | Path) -> dict[str, Any]:
    """Arrays of a recorded flight: state, reference, rotor commands, wrench commands, rates."""
    decoded = bagmod.read_decoded(bag_path)
    out: dict[str, Any] = {"topics": {}}
    for name, rows in decoded.items():
        stamps = [s for s in (_stamp(m) for _, m in rows) if s is not None]
        log_s = [t * 1e-9 for t, _ in rows]
        span = (max(stamps) - min(stamps)) if len(stamps) > 1 else 0.0
        log_span = (log_s[-1] - log_s[0]) if len(log_s) > 1 else 0.0
        out["topics"][name] = {
            "type": rows[0][1].__msgtype__ if rows else "",
            "count": len(rows),
            # Rate from the stamps (sim time) and from the recorder's receive clock.
            "rate_hz": (len(stamps) - 1) / span if span > 0 else 0.0,
            "receive_rate_hz": (len(rows) - 1) / log_span if log_span > 0 else 0.0,
        }

    def rows_of(suffix: str) -> list[tuple[float, Any]]:
        name = topic_suffix(suffix, decoded)
        if name is None:
            return []
        items = [(_stamp(m), m) for _, m in decoded[name]]
        items = [(s, m) for s, m in items if s is not None]
        items.sort(key=lambda x: x[0])
        return items

    state_rows = rows_of("sim/ground_truth") or rows_of("state/odometry")
    out["state_source"] = "sim/ground_truth" if rows_of("sim/ground_truth") else "state/odometry"
    if state_rows:
        out["t"] = np.array([s for s, _ in state_rows])
        out["p"] = np.array([_vec(m.pose.pose.position) for _, m in state_rows])
        out["q"] = np.array([_quat_wxyz(m.pose.pose.orientation) for _, m in state_rows])
    ref_rows = rows_of("reference/setpoint")
    if ref_rows:
        # Later publications of the same stamp supersede earlier ones.
        by_stamp = {round(s, 6): m for s, m in ref_rows}
        stamps = sorted(by_stamp)
        out["ref_t"] = np.array(stamps)
        out["ref_p"] = np.array([_vec(by_stamp[s].position) for s in stamps])
        out["ref_q"] = np.array([_quat_wxyz(by_stamp[s].orientation) for s in stamps])
    cmd_rows = rows_of("rotor/command")
    if cmd_rows:
        out["cmd_t"] = np.array([s for s, _ in cmd_rows])
        out["thrust_cmd"] = np.array([list(m.thrust_cmd_n) for _, m in cmd_rows])
        out["speed_cmd"] = np.array([list(m.speed_cmd_rad_s) for _, m in cmd_rows])
        out["bias"] = np.array([list(m.bias_n) for _, m in cmd_rows])
        out["saturated"] = np.array([bool(m.saturated) for _, m in cmd_rows])
    wrench_rows = rows_of("wrench/command")
    if wrench_rows:
        out["wrench_t"] = np.array([s for s, _ in wrench_rows])
        out["wrench"] = np.array([_vec(m.wrench.force) + _vec(m.wrench.torque) for _, m in wrench_rows])
    rotor_state = rows_of("rotor/state")
    if rotor_state:
        out["rotor_state_t"] = np.array([t for t, _ in rotor_state])
        out["rotor_speed"] = np.array([list(m.speed_rad_s) for _, m in rotor_state])
    status = rows_of("rate_loop/status")
    if status:
        out["status_reasons"] = [(t, str(m.reason)) for t, m in status if m.reason]
        # RateLoopStatus' fault fields (bags recorded before them have the reason only)
        out["status_faults"] = [(t, int(m.fault_rotor), str(m.fault_kind), str(m.fault_source),
                                 float(m.fault_detected_s)) for t, m in status if getattr(m, "fault_rotor", 0)]
        last = status[-1][1]
        out["rate_loop"] = {
            "ticks": int(last.ticks),
            "missed_deadlines": int(last.missed_deadlines),
            "rejected_inputs": int(last.rejected_inputs),
            "compute_time_s_p50": float(np.median([m.compute_time_s for _, m in status])),
            "compute_time_s_max": float(max(m.compute_time_s for _, m in status)),
        }
    return out


# What the rate loop says on rate_loop/status when its fault detection drops a rotor (omni_allocator.rate).
FAULT_REASON = re.compile(r"rotor fault: rotor (\d+) (\S+) \((\w+)\) at t = ([-+0-9.eE]+) s")


def fault_events(data: dict[str, Any], window_s: float = 0.5) -> dict[str, Any]:
    """The rotor fault of a recorded flight, read from the graph's own topics ({} if none was detected).

    ``detected_s`` / ``rotor`` / ``kind`` / ``source``: the rate loop's detection (rate_loop/status's fault
    fields, or in a bag recorded before them its ``reason``, which carries the detection time too; the status
    itself comes at 10 Hz);
    ``dropped_from_s``: the reallocation, the first rotor/command from which the rotor's speed command stays 0
    (switched off; its thrust there is the measured one of its spin-down, which the others make up for);
    ``speed_before_rad_s`` / ``speed_after_rad_s``: what its ESC telemetry (rotor/state) showed, the
    median of the measured speed over ``window_s`` before the detection and at the end of the flight;
    ``rmse_position_before_m`` / ``_after_m``: the position error before and after the detection.
    """
    reasons = data.get("status_reasons", [])
    fields = data.get("status_faults", [])
    found = next(((t, FAULT_REASON.search(text), text) for t, text in reasons if FAULT_REASON.search(text)), None)
    if fields:
        status_s, rotor, kind, source, detected_s = fields[0]
        text = next((r for t, r in reasons if t == status_s), "") or (found[2] if found else "")
    elif found is not None:
        status_s, match, text = found
        rotor, kind, source, detected_s = int(match.group(1)), match.group(2), match.group(3), float(match.group(4))
    else:
        return {}
    out: dict[str, Any] = {"rotor": rotor, "kind": kind, "source": source, "detected_s": detected_s,
                           "reported_s": status_s, "reason": text}
    i = rotor - 1
    if "speed_cmd" in data and data["speed_cmd"].shape[1] > i:
        speed = data["speed_cmd"][:, i]
        live = np.flatnonzero(speed != 0.0)
        last_live = int(live[-1]) if live.size else -1
        if last_live + 1 < len(speed):
            out["dropped_from_s"] = float(data["cmd_t"][last_live + 1])
    if "rotor_speed" in data and data["rotor_speed"].shape[1] > i:
        t, w = data["rotor_state_t"], np.abs(data["rotor_speed"][:, i])
        before = w[(t >= detected_s - window_s) & (t < detected_s)]
        after = w[t >= t[-1] - window_s]
        out["speed_before_rad_s"] = float(np.median(before)) if before.size else None
        out["speed_after_rad_s"] = float(np.median(after)) if after.size else None
    if "t" in data and "ref_t" in data:
        from omni_harness import metrics as m

        inside, p_ref, _ = interpolate_reference(data)
        errors = m.position_errors(p_ref, data["p"][inside])
        t = data["t"][inside]
        out["rmse_position_before_m"] = m.rmse(errors[t < detected_s]) if np.any(t < detected_s) else None
        out["rmse_position_after_m"] = m.rmse(errors[t >= detected_s]) if np.any(t >= detected_s) else None
    return out


def interpolate_reference(data: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, p_ref, q_ref) at the state stamps inside the reference's time span."""
    t, rt = data["t"], data["ref_t"]
    inside = (t >= rt[0]) & (t <= rt[-1])
    ts = t[inside]
    p_ref = np.stack([np.interp(ts, rt, data["ref_p"][:, k]) for k in range(3)], axis=1)
    # nlerp between neighbouring samples, on the same hemisphere.
    idx = np.clip(np.searchsorted(rt, ts, side="right") - 1, 0, len(rt) - 2) if len(rt) > 1 else np.zeros(len(ts), int)
    if len(rt) > 1:
        q0, q1 = data["ref_q"][idx], data["ref_q"][idx + 1]
        q1 = q1 * np.where(np.sum(q0 * q1, axis=1) < 0, -1.0, 1.0)[:, None]
        a = ((ts - rt[idx]) / np.maximum(rt[idx + 1] - rt[idx], 1e-12))[:, None]
        q_ref = (1 - a) * q0 + a * q1
    else:
        q_ref = data["ref_q"][idx]
    q_ref /= np.linalg.norm(q_ref, axis=1, keepdims=True)
    return inside, p_ref, q_ref


def flight_metrics(data: dict[str, Any]) -> dict[str, Any]:
    """RMSE and maxima of position/attitude error (omni_harness.metrics definitions), reversals, rates."""
    from omni_harness import metrics as m

    result: dict[str, Any] = {"state_source": data.get("state_source")}
    if "t" in data and "ref_t" in data:
        inside, p_ref, q_ref = interpolate_reference(data)
        p, q = data["p"][inside], data["q"][inside]
        pos = m.position_errors(p_ref, p)
        att = m.attitude_errors(q_ref, q)
        result.update(
            rmse_position_m=m.rmse(pos),
            rmse_attitude_rad=m.rmse(att),
            max_position_error_m=float(pos.max()) if pos.size else math.nan,
            max_attitude_error_rad=float(att.max()) if att.size else math.nan,
            evaluated_span_s=float(data["t"][inside][-1] - data["t"][inside][0]) if pos.size > 1 else 0.0,
        )
    if "speed_cmd" in data and data["speed_cmd"].size:
        result["rotor_reversals"] = m.count_reversals(data["speed_cmd"])
        result["saturated_fraction"] = float(np.mean(data["saturated"]))
    if "rate_loop" in data:
        result["rate_loop"] = data["rate_loop"]
    fault = fault_events(data)
    if fault:
        result["fault"] = fault
    result["topics"] = data["topics"]
    return result


def attitude_error_rotation_vectors(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, body axes) of q^-1 (x) q_ref per row: the rotation from the flown to
    the reference attitude (eq. 61's q_err as an angle times an axis, shortest way round)."""
    from omni_model.rotation import quat_conjugate, quat_log, quat_multiply

    if not len(q):
        return np.zeros((0, 3))
    return np.array([quat_log(quat_multiply(quat_conjugate(b), a)) for a, b in zip(q_ref, q)])


def plot_report(data: dict[str, Any], metrics: dict[str, Any], out: str | Path, title: str = "") -> Path:
    """Panels: position error, attitude error (rad), rotor thrusts 1-4 and 5-8 with the reversals
    marked, force and torque commands, and one panel per null-space bias phi_k."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_harness.metrics import reversal_events

    groups = data["bias"].shape[1] if "bias" in data and data["bias"].size else 1
    panels = 6 + groups
    fig, axes = plt.subplots(panels, 1, figsize=(10, 2.1 * panels + 1), sharex=True)
    head = title or "recorded flight"
    if "rmse_position_m" in metrics:
        head += (f": RMSE {metrics['rmse_position_m']:.4f} m, {metrics['rmse_attitude_rad']:.4f} rad"
                 f" ({metrics['state_source']} vs reference/setpoint)")
    fig.suptitle(head, fontsize=10)

    if "t" in data and "ref_t" in data:
        inside, p_ref, q_ref = interpolate_reference(data)
        t = data["t"][inside]
        err = p_ref - data["p"][inside]
        for k, name in enumerate("xyz"):
            axes[0].plot(t, err[:, k], label=f"e_{name}")
        rotation = attitude_error_rotation_vectors(q_ref, data["q"][inside])
        for k, name in enumerate("xyz"):
            axes[1].plot(t, rotation[:, k], label=f"about body {name}")
    axes[0].set_ylabel("position error (m)")
    axes[1].set_ylabel("attitude error (rad)")

    if "thrust_cmd" in data:
        ct, thrust = data["cmd_t"], data["thrust_cmd"]
        n = thrust.shape[1]
        events = reversal_events(ct, data["speed_cmd"])
        halves = ((0, min(4, n)), (min(4, n), n))
        for ax, (lo, hi) in zip(axes[2:4], halves):
            lines = [ax.plot(ct, thrust[:, i], lw=0.8, label=f"rotor {i + 1}")[0] for i in range(lo, hi)]
            marked = False
            for time_s, rotor in events:
                if lo <= rotor < hi:
                    colour = lines[rotor - lo].get_color()
                    ax.axvline(time_s, color=colour, ls=":", lw=0.9,
                               label=None if marked else "reversal (dotted, rotor's colour)")
                    ax.annotate(f"{rotor + 1}", (time_s, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                                color=colour, ha="center", va="bottom", annotation_clip=False)
                    marked = True
            ax.set_ylabel(f"thrust cmd {lo + 1}-{hi} (N)")
    if "wrench" in data:
        wt, w = data["wrench_t"], data["wrench"]
        for k, name in enumerate("xyz"):
            axes[4].plot(wt, w[:, k], label=f"f_{name}")
            axes[5].plot(wt, w[:, 3 + k], label=f"tau_{name}")
    axes[4].set_ylabel("force cmd (N)")
    axes[5].set_ylabel("torque cmd (N m)")
    for k in range(groups):
        ax = axes[6 + k]
        if "bias" in data and data["bias"].size:
            ax.plot(data["cmd_t"], data["bias"][:, k], color=f"C{k}", label=f"phi_{k + 1}")
        ax.set_ylabel(f"bias phi_{k + 1} (N)")
    fault = metrics.get("fault")
    if fault:
        for ax in axes[:4]:
            ax.axvline(fault["detected_s"], color="k", ls="--", lw=1.0,
                       label=f"rotor {fault['rotor']} {fault['kind']} detected ({fault['source']})")
    axes[-1].set_xlabel("time (s, header stamps)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", ncol=5, fontsize=7)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def report(bag_path: str | Path, out: str | Path | None = None, title: str = "") -> dict[str, Any]:
    """Load a bag, compute the metrics and (if ``out``) write the figure; returns the metrics."""
    data = load_flight(bag_path)
    if not any(key in data for key in ("t", "ref_t", "cmd_t", "wrench_t")):
        # Nothing the report draws: refuse rather than write an empty figure.
        raise ValueError(f"bag {bag_path} holds no flight: the report needs sim/ground_truth or state/odometry, "
                         f"reference/setpoint, rotor/command or wrench/command; it has "
                         f"{', '.join(sorted(data['topics'])) or 'no messages'}")
    metrics = flight_metrics(data)
    if out is not None:
        plot_report(data, metrics, out, title=title or Path(bag_path).name)
        metrics["figure"] = str(out)
    return metrics
