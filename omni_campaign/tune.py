"""Gain tuning of the cascaded law with optuna, each trial scored over a robustness set (ROS-free core).

Search space: Table IV's time constants and damping (``tau_pos_s``, ``tau_pos_i_s``, ``zeta_pos``,
``tau_att_s``, ``tau_att_i_s``, ``tau_omega_s``) within their specs' ranges, narrowed to a factor
of about three around Table IV.  A trial whose gains break a stability condition the code knows is
pruned without a flight: the sampled position law (k_pos,d T <= 1, PositionGains), the cascade's
time-scale separation (k_att,p <= 1/tau_omega, omni_harness.gains_file.check_cascade) and every range.

Score of a trial: over a fixed robustness set (``robust_samples`` draws of the declared
uncertainties, Latin hypercube, seed ``seed``), the mean of the worst quarter of the samples'
position RMSE, a diverged or unflown sample counting as ``abort_position_error_m`` (see
:func:`robust_score`).  The study (TPE sampler, seeded) lives in an optuna
SQLite storage, so a killed tuning resumes where it stopped.  The result is compared with Table
IV on a held-out set (other draws: seed ``seed + 1``) and written as a params file.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from omni_campaign.space import Campaign, Uncertainty

# name -> (low, high, log scale); all within the specs of PositionGains / AttitudeGains / RateGains.
SPACE: dict[str, tuple[float, float, bool]] = {
    "tau_pos_s": (0.1, 1.0, True),
    "tau_pos_i_s": (0.4, 5.0, True),
    "zeta_pos": (0.5, 3.0, False),
    "tau_att_s": (0.1, 1.2, True),
    "tau_att_i_s": (0.4, 5.0, True),
    "tau_omega_s": (0.03, 0.09, True),
}


# Seed 003's law: k_p, k_v, k_R, k_omega (eq. 8, 10) around the vehicle file's gains (alpha, c1, c2 kept).
GEOMETRIC_SPACE: dict[str, tuple[float, float, bool]] = {
    "k_p": (1.0, 30.0, True),
    "k_v": (0.5, 15.0, True),
    "k_R": (0.05, 5.0, True),
    "k_omega": (0.02, 1.0, True),
}
SPACES = {"cascaded": SPACE, "geometric": GEOMETRIC_SPACE}

# What a trial is scored by: its robust RMSE (first, always) and, for a Pareto front, a second cost.
OBJECTIVES = ("rmse", "rmse+energy", "rmse+saturation")
SECOND_COST = {"rmse+energy": "energy_J", "rmse+saturation": "saturated_s"}


def geometric_base(scenario: str, profile: str | None):
    """The geometric gains the scenario flies by default (its vehicle file's, else seed 003 §V), with
    the vehicle's mass and inertia for eq. 12 / 21."""
    from omni_harness.runner import SimConfig, geometric_gains_for, resolve, with_node_parameters

    config = SimConfig(scenario=scenario, law="geometric", profile=profile)
    trajectory, _law, _profile, vehicle = resolve(config)
    return geometric_gains_for(with_node_parameters(config, trajectory)), vehicle


def geometric_gains_of(values: dict[str, float], base: Any, vehicle: Any) -> dict[str, Any]:
    """SimConfig gains of a geometric trial; ParameterError naming the violated inequality when the
    gains break seed 003's eq. 12 or eq. 21 for this vehicle (what the nodes refuse in flight)."""
    from omni_model.geometric_law import check_gain_conditions
    from omni_model.params import ParameterError

    gains = dataclasses.replace(base, **values)
    problems = check_gain_conditions(gains, vehicle.body.mass_kg, vehicle.inertia)
    if problems:
        raise ParameterError("; ".join(problems))
    return {"geometric_gains": gains}


def second_cost(rows: list[dict[str, Any]], objective: str) -> float:
    """Mean of the second objective's metric over the flown samples (diverged ones count their value
    up to the abort: the RMSE objective already ranks them last)."""
    key = SECOND_COST[objective]
    values = [float(r[key]) for r in rows if not r["error"] and math.isfinite(float(r.get(key, math.nan)))]
    return float(np.mean(values)) if values else math.inf


def gains_of(values: dict[str, float]) -> dict[str, Any]:
    """SimConfig gains of a trial's values; ParameterError if they break a stability condition."""
    from omni_allocator.rate import RateGains
    from omni_attitude_ctrl.attitude import AttitudeGains
    from omni_position_ctrl.position import PositionGains
    from omni_harness.gains_file import check_cascade

    position = PositionGains(tau_pos_s=values["tau_pos_s"], tau_pos_i_s=values["tau_pos_i_s"],
                             zeta_pos=values["zeta_pos"])
    attitude = AttitudeGains(tau_att_s=values["tau_att_s"], tau_att_i_s=values["tau_att_i_s"])
    rate = RateGains(tau_omega_s=values["tau_omega_s"])
    check_cascade(attitude, rate)
    return {"position_gains": position, "attitude_gains": attitude, "rate_gains": rate}


TAIL_FRACTION = 0.25


def sample_scores(rows: list[dict[str, Any]], penalty_m: float) -> np.ndarray:
    """Position RMSE per sample, a diverged or unflown sample counting ``penalty_m``."""
    return np.array([penalty_m if (r["diverged"] or r["error"] or not math.isfinite(r["rmse_position_m"]))
                     else min(r["rmse_position_m"], penalty_m) for r in rows])


def robust_score(rows: list[dict[str, Any]], penalty_m: float, tail: float = TAIL_FRACTION) -> float:
    """Mean of the worst ``tail`` of the samples' scores (conditional value at risk, at least one
    sample): a mean over a small set rewards gains that fly most samples well and lose the rest, which
    then diverge on other draws (measured: 8 samples, mean score, 6 of 32 held-out flights diverged)."""
    scores = np.sort(sample_scores(rows, penalty_m))[::-1]
    return float(np.mean(scores[:max(1, math.ceil(tail * len(scores)))]))


def evaluate(client, campaign: Campaign, gains: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The rows of every sample of ``campaign`` flown with ``gains`` (None: Table IV), on the cluster."""
    from omni_campaign.flight import fly_batch
    from omni_harness.gains_file import as_mappings

    if gains is not None:
        campaign = dataclasses.replace(campaign, extra={**campaign.extra, "gains": as_mappings(gains)})
    design = campaign.design()
    data = campaign.to_dict()
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    size = max(1, math.ceil(campaign.samples / (2 * workers)))
    futures = [client.submit(fly_batch, data, list(range(s, min(s + size, campaign.samples))),
                             design[s:s + size], pure=False) for s in range(0, campaign.samples, size)]
    rows = [row for batch in client.gather(futures) for row in batch]
    if rows and all(r["error"] for r in rows):
        # Not a bad trial: nothing can fly (a broken install, workers on other code); scoring on would
        # rank every trial equal and write the sampler's last guess as the result.
        raise RuntimeError(f"no flight of {campaign.scenario} could be flown: {rows[0]['error']}")
    return rows


def tune(scenario: str, uncertainties: tuple[Uncertainty, ...], out_dir: str | Path, client, *, trials: int = 40,
         robust_samples: int = 16, held_out_samples: int = 32, seed: int = 0, profile: str | None = None,
         duration_s: float | None = None, abort_position_error_m: float = 1.0,
         progress: Callable[[str], None] | None = None, law: str = "cascaded",
         objective: str = "rmse") -> dict[str, Any]:
    """Run (or resume) the study in ``out_dir``; returns the summary (also the params file's header).

    ``law``: the gains searched (cascaded: Table IV's; geometric: seed 003's k_p, k_v, k_R, k_omega).
    ``objective``: ``rmse`` (one score) or ``rmse+energy`` / ``rmse+saturation`` (a Pareto front of
    robust RMSE against the mean energy or time saturated; the params file takes the front's trial
    of least robust RMSE, ``pareto`` in the summary lists the front).
    """
    import optuna

    from omni_model.params import ParameterError
    from omni_harness.gains_file import write_gains

    if trials < 1 or robust_samples < 1 or held_out_samples < 1:
        raise ValueError(f"--trials {trials}, --robust-samples {robust_samples}, --held-out {held_out_samples}: "
                         f"each must be >= 1")
    if law not in SPACES:
        raise ValueError(f"law {law!r}; valid: {', '.join(SPACES)}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robust = Campaign(scenario, uncertainties, robust_samples, "lhs", seed, law, profile,
                      duration_s=duration_s, abort_position_error_m=abort_position_error_m)
    held = dataclasses.replace(robust, samples=held_out_samples, seed=seed + 1)
    space = SPACES[law]
    if law == "geometric":
        base, vehicle = geometric_base(scenario, profile)

        def trial_gains(values: dict[str, float]) -> dict[str, Any]:
            return geometric_gains_of(values, base, vehicle)
    else:
        trial_gains = gains_of
    multi = objective != "rmse"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = f"tune-{robust.key}" + (f"-{objective}" if multi else "")
    study = optuna.create_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}",
                                load_if_exists=True, directions=["minimize", "minimize"] if multi else ["minimize"],
                                sampler=optuna.samplers.TPESampler(seed=seed))
    finished = [t for t in study.trials if t.state in (optuna.trial.TrialState.COMPLETE,
                                                         optuna.trial.TrialState.PRUNED)]
    t0 = time.perf_counter()
    pruned = sum(1 for t in finished if t.state == optuna.trial.TrialState.PRUNED)
    if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        # The defaults first: the study starts from the paper's tuning (Table IV; for the geometric law
        # the vehicle file's gains, pruned if they break eq. 12/21) and must beat it.
        if law == "geometric":
            study.enqueue_trial({k: getattr(base, k) for k in space}, skip_if_exists=True)
        else:
            from omni_allocator.rate import RateGains
            from omni_attitude_ctrl.attitude import AttitudeGains
            from omni_position_ctrl.position import PositionGains

            p, a, r = PositionGains(), AttitudeGains(), RateGains()
            study.enqueue_trial({"tau_pos_s": p.tau_pos_s, "tau_pos_i_s": p.tau_pos_i_s, "zeta_pos": p.zeta_pos,
                                 "tau_att_s": a.tau_att_s, "tau_att_i_s": a.tau_att_i_s,
                                 "tau_omega_s": r.tau_omega_s}, skip_if_exists=True)
    for number in range(len(finished), trials):
        trial = study.ask()
        values = {name: trial.suggest_float(name, lo, hi, log=log) for name, (lo, hi, log) in space.items()}
        try:
            gains = trial_gains(values)
        except ParameterError as error:
            trial.set_user_attr("pruned_because", str(error))
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            pruned += 1
            continue
        rows = evaluate(client, robust, gains)
        score = robust_score(rows, abort_position_error_m)
        study.tell(trial, [score, second_cost(rows, objective)] if multi else score)
        if progress is not None:
            best = min(t.values[0] for t in study.best_trials)
            progress(f"trial {number + 1}/{trials}: robust RMSE {score:.4g} m (best {best:.4g} m), "
                     f"{pruned} pruned, {time.perf_counter() - t0:.0f} s")
    completed = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not completed:
        raise RuntimeError(f"every one of the {len(study.trials)} trials was pruned (a stability condition, "
                           f"first: {study.trials[0].user_attrs.get('pruned_because', '?')}); widen the search")
    front = study.best_trials  # one trial for one objective; the Pareto front for two
    chosen = min(front, key=lambda t: (t.values[0], t.number))
    best_gains = trial_gains(chosen.params)
    baseline_rows = evaluate(client, held, None)
    best_rows = evaluate(client, held, best_gains)
    summary = {
        "scenario": scenario, "study": study.study_name, "trials": len(study.trials),
        "pruned": sum(1 for t in study.trials if t.state == optuna.trial.TrialState.PRUNED),
        "law": law, "objective": objective,
        "robust_set": {"samples": robust_samples, "seed": seed, "best_score_m": chosen.values[0]},
        "held_out": {"samples": held_out_samples, "seed": seed + 1,
                     "table_iv_score_m": robust_score(baseline_rows, abort_position_error_m),
                     "tuned_score_m": robust_score(best_rows, abort_position_error_m),
                     "table_iv_mean_rmse_m": float(np.mean(sample_scores(baseline_rows, abort_position_error_m))),
                     "tuned_mean_rmse_m": float(np.mean(sample_scores(best_rows, abort_position_error_m))),
                     "table_iv_diverged": sum(bool(r["diverged"]) for r in baseline_rows),
                     "tuned_diverged": sum(bool(r["diverged"]) for r in best_rows)},
        "best_params": chosen.params,
        "vary": {u.name: [u.low, u.high] for u in uncertainties},
    }
    if multi:
        summary["pareto"] = [{"trial": t.number, "robust_rmse_m": t.values[0], SECOND_COST[objective]: t.values[1],
                              "params": t.params} for t in sorted(front, key=lambda t: t.values[0])]
    if law == "geometric":
        summary["gain_conditions"] = "eq. 12 and eq. 21 of seed 003 hold for every flown trial (others pruned)"
    header = (f"omni campaign tune {scenario}: {law} gains, {objective}, study {study.study_name}, "
              f"{len(study.trials)} trials\n"
              f"robust score (mean of the worst quarter of position RMSE, diverged = {abort_position_error_m:g} m) on "
              f"{held_out_samples} "
              f"held-out samples: Table IV {summary['held_out']['table_iv_score_m']:.4g} m, "
              f"these {summary['held_out']['tuned_score_m']:.4g} m")
    write_gains(out / "tuned.yaml", best_gains, header)
    summary["params_file"] = str(out / "tuned.yaml")
    return summary
