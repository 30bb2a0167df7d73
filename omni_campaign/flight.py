"""One campaign sample flown in the ROS-free closed loop (what a worker runs; no ROS, no Dask).

:func:`fly_batch` is the task a worker executes: a few sample indices with their drawn values,
flown one after another through ``omni_harness.runner.run``; it returns one row per sample (the
parameters, then the run's metrics).  A flight that raises is a row with ``error`` set and
counted as failed, never a lost sample.
"""

from __future__ import annotations

import functools
import os
import socket
import time
from typing import Any

import numpy as np

from omni_campaign.space import Campaign, Nominal

# The metric columns of a row, from the runner's metrics (omni_harness.metrics, omni_harness.runner).
METRICS = ("rmse_position_m", "rmse_attitude_rad", "max_position_error_m", "max_attitude_error_rad",
           "saturated_s", "rotor_reversals", "energy_J", "sim_s", "cpu_s")


def base_config(campaign: Campaign):
    """The campaign's flight before its drawn values: scenario, law, profile, vehicle, and the gains of
    ``extra["gains"]`` (SimConfig field -> mapping, omni_harness.gains_file) if it has any."""
    from omni_harness.gains_file import from_mappings
    from omni_harness.runner import SimConfig

    extra = dict(campaign.extra)
    gains = from_mappings(extra.pop("gains", {}))
    return SimConfig(scenario=campaign.scenario, law=campaign.law, profile=campaign.profile,
                     vehicle_file=campaign.vehicle_file, duration_s=campaign.duration_s,
                     max_position_error_m=campaign.abort_position_error_m, **gains, **extra)


@functools.lru_cache(maxsize=16)
def nominal_of(scenario: str, law: str | None = None, profile: str | None = None,
               vehicle_file: str | None = None) -> Nominal:
    """The nominal values of the knobs for a scenario, as the runner resolves it."""
    from omni_sim.plant import PlantParams
    from omni_harness.runner import SimConfig, plant_params_for, resolve, with_node_parameters

    config = SimConfig(scenario=scenario, law=law, profile=profile, vehicle_file=vehicle_file)
    trajectory, _, prof, vehicle = resolve(config)
    # The plant as the runner builds it: the profile's efficacies under the vehicle file's plant section.
    plant: PlantParams = plant_params_for(prof, with_node_parameters(config, trajectory).plant_overrides)
    return Nominal(mass_kg=vehicle.body.mass_kg, f_min_N=vehicle.rotor.f_min_N, f_max_N=vehicle.rotor.f_max_N,
                   thrust_efficacy=plant.thrust_efficacy, torque_efficacy=plant.torque_efficacy,
                   latency_s=prof.latency_s, mocap_delay_s=prof.mocap_delay_s,
                   mocap_noise_m=prof.mocap_position_noise_m, gyro_noise_rad_s=prof.gyro_noise_rad_s,
                   tau_mot_s=plant.tau_mot_s, tau_mot_int_s=plant.tau_mot_int_s, perfect_state=prof.perfect_state)


def sample_config(campaign: Campaign, index: int, values: dict[str, float], nominal: Nominal):
    """The SimConfig of sample ``index`` whose true parameters are ``values`` (column -> value)."""
    import dataclasses

    from omni_harness.runner import VehicleTruth

    base = base_config(campaign)
    truth: dict[str, Any] = {}
    plant = dict(base.plant_overrides)
    profile = dict(base.profile_overrides)
    vehicle = dict(base.vehicle_overrides)
    com = [0.0, 0.0, 0.0]
    for column, value in values.items():
        value = float(value)
        if column == "mass_kg":
            truth["mass_scale"] = value / nominal.mass_kg
        elif column == "inertia":
            truth["inertia_scale"] = value
        elif column.startswith("com_") and column.endswith("_m"):
            com["xyz".index(column[4])] = value
        elif column == "efficacy_thrust":
            plant["thrust_efficacy"] = value
        elif column == "efficacy_torque":
            plant["torque_efficacy"] = value
        elif column == "latency_s":
            truth["latency_error_s"] = value - nominal.latency_s
        elif column == "mocap_noise_m":
            profile["mocap_position_noise_m"] = value
        elif column == "gyro_noise_rad_s":
            profile["gyro_noise_rad_s"] = value
        elif column == "tau_mot_s":
            plant["tau_mot_s"] = value
        elif column == "f_max_N":
            vehicle["rotor.f_max_N"] = value
        elif column == "wind_N":
            plant["disturbance_force_world_N"] = (value, 0.0, 0.0)
        else:
            raise ValueError(f"sample {index}: unknown parameter column {column!r}")
    if any(com):
        truth["com_offset_m"] = tuple(com)
    return dataclasses.replace(base, seed=campaign.flight_seed(index), truth=VehicleTruth(**truth),
                               plant_overrides=plant, profile_overrides=profile, vehicle_overrides=vehicle)


def fly_sample(campaign: Campaign, index: int, values: dict[str, float], nominal: Nominal) -> dict[str, Any]:
    """One row: sample index, its parameters, the run's metrics, ``diverged`` and ``error``."""
    from omni_harness.runner import run

    row: dict[str, Any] = {"sample": int(index), "campaign": campaign.key}
    row.update({k: float(v) for k, v in values.items()})
    wall0 = time.perf_counter()
    try:
        metrics = run(sample_config(campaign, index, values, nominal)).metrics
        error = ""
    except Exception as exc:   # a flight that cannot be flown is a failed sample, not a lost one
        metrics, error = {}, f"{type(exc).__name__}: {exc}"
    for key in METRICS:
        row[key] = float(metrics.get(key, float("nan")))
    row["rotor_reversals"] = int(metrics.get("rotor_reversals", -1))   # -1: not flown (an int column)
    row["diverged"] = bool(metrics.get("diverged", True))
    row["diverged_at_s"] = float(metrics.get("diverged_at_s", float("nan")))
    row["error"] = error
    row["flight_wall_s"] = time.perf_counter() - wall0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def fly_batch(campaign_data: dict[str, Any], indices: list[int], values: np.ndarray) -> list[dict[str, Any]]:
    """The worker task: the rows of ``indices`` (``values``: one row of drawn values per index)."""
    campaign = Campaign.from_dict(campaign_data)
    nominal = nominal_of(campaign.scenario, campaign.law, campaign.profile, campaign.vehicle_file)
    columns = campaign.columns
    return [fly_sample(campaign, i, dict(zip(columns, np.asarray(v, dtype=float))), nominal)
            for i, v in zip(indices, values)]


def warm_up() -> str:
    """Import the cores and fly a 0.1 s hover, so the compiled kernels are loaded before timing starts."""
    from omni_harness.runner import SimConfig, run

    run(SimConfig(scenario="hover", duration_s=0.1))
    return f"{socket.gethostname()}:{os.getpid()}"
