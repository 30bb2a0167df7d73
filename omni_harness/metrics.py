"""Figures of merit of a flown scenario (the JSON keys of `omni sim`).

* ``rmse_position_m`` / ``max_position_error_m``: Euclidean position error to the reference.
* ``rmse_attitude_rad`` / ``max_attitude_error_rad``: angle of the shortest rotation between
  reference and vehicle attitude (Fig. 15 reports the same two RMSE).
* ``rotor_reversals``: sign changes of the rotor speed commands (zeros carry the last sign).
* ``energy_J``: integral over time of the rotors' power.  Appendix B (eq. 93) writes
  ``P = R t_load^2 / k_e + Omega t_load`` and finds the mechanical term dominant; with
  ``t_load = c_t Omega^2`` (eq. 44) that is ``P = c_t |Omega|^3`` per rotor (eq. 94).  Where a
  plant reports motor voltage and current the runner uses ``u i`` instead.
"""

from __future__ import annotations

import math

import numpy as np


def rmse(errors: np.ndarray) -> float:
    errors = np.asarray(errors, dtype=float)
    return float(math.sqrt(np.mean(errors * errors))) if errors.size else float("nan")


def attitude_errors(q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Shortest rotation angle (rad) between rows of two (M, 4) quaternion arrays."""
    dots = np.abs(np.sum(np.asarray(q_ref) * np.asarray(q), axis=1))
    return 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))


def position_errors(p_ref: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(p_ref) - np.asarray(p), axis=1)


def count_reversals(speed_cmd: np.ndarray) -> int:
    """Sign changes per column of an (M, N) array of signed speed commands."""
    signs = np.sign(np.asarray(speed_cmd, dtype=float))
    total = 0
    for column in signs.T:
        nonzero = column[column != 0.0]
        total += int(np.count_nonzero(np.diff(nonzero)))
    return total


def reversal_events(times: np.ndarray, speed_cmd: np.ndarray) -> list[tuple[float, int]]:
    """(time, rotor index) of every sign change of the speed commands, in time order."""
    events = []
    signs = np.sign(np.asarray(speed_cmd, dtype=float))
    for rotor in range(signs.shape[1]):
        last = 0.0
        for k, s in enumerate(signs[:, rotor]):
            if s == 0.0:
                continue
            if last != 0.0 and s != last:
                events.append((float(times[k]), rotor))
            last = s
    return sorted(events)


def rotor_power_W(speed_rad_s: np.ndarray, torque_coefficient: float) -> np.ndarray:
    """Eq. 93-94 mechanical power ``c_t |Omega|^3`` summed over rotors, per row (W)."""
    w = np.abs(np.asarray(speed_rad_s, dtype=float))
    return torque_coefficient * np.sum(w * w * w, axis=-1)


def summarize(times_s: np.ndarray, p_ref: np.ndarray, p: np.ndarray, q_ref: np.ndarray, q: np.ndarray,
              speed_cmd: np.ndarray, energy_J: float, wall_s: float, sim_s: float) -> dict:
    """The metrics dictionary of a run (see the module docstring)."""
    pos = position_errors(p_ref, p)
    att = attitude_errors(q_ref, q)
    return {
        "rmse_position_m": rmse(pos),
        "rmse_attitude_rad": rmse(att),
        "max_position_error_m": float(np.max(pos)) if pos.size else float("nan"),
        "max_attitude_error_rad": float(np.max(att)) if att.size else float("nan"),
        "rotor_reversals": count_reversals(speed_cmd),
        "energy_J": float(energy_J),
        "sim_s": float(sim_s),
        "wall_s": float(wall_s),
        "realtime_factor": float(sim_s / wall_s) if wall_s > 0 else float("inf"),
    }
