"""Gain tuning of the cascaded law with optuna, each trial scored over a robustness set (ROS-free core).

Search space: Table IV's time constants and damping (``tau_pos_s``, ``tau_pos_i_s``, ``zeta_pos``,
``tau_att_s``, ``tau_att_i_s``, ``tau_omega_s``) within their specs' ranges, narrowed to a factor
of about three around Table IV.  A trial whose gains break a stability condition the code knows is
pruned without a flight: the sampled position law (k_pos,d T <= 1, PositionGains), the cascade's
time-scale separation (k_att,p <= 1/tau_omega, omni_sim.gains_file.check_cascade) and every range.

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


def gains_of(values: dict[str, float]) -> dict[str, Any]:
    """SimConfig gains of a trial's values; ParameterError if they break a stability condition."""
    from omni_allocator.rate import RateGains
    from omni_attitude_ctrl.attitude import AttitudeGains
    from omni_position_ctrl.position import PositionGains
    from omni_sim.gains_file import check_cascade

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
    from omni_sim.gains_file import as_mappings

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
         progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or resume) the study in ``out_dir``; returns the summary (also the params file's header)."""
    import optuna

    from omni_model.params import ParameterError
    from omni_sim.gains_file import write_gains

    if trials < 1 or robust_samples < 1 or held_out_samples < 1:
        raise ValueError(f"--trials {trials}, --robust-samples {robust_samples}, --held-out {held_out_samples}: "
                         f"each must be >= 1")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robust = Campaign(scenario, uncertainties, robust_samples, "lhs", seed, "cascaded", profile,
                      duration_s=duration_s, abort_position_error_m=abort_position_error_m)
    held = dataclasses.replace(robust, samples=held_out_samples, seed=seed + 1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=f"tune-{robust.key}", storage=f"sqlite:///{out / 'study.db'}",
                                load_if_exists=True, direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed))
    finished = [t for t in study.trials if t.state in (optuna.trial.TrialState.COMPLETE,
                                                         optuna.trial.TrialState.PRUNED)]
    t0 = time.perf_counter()
    pruned = sum(1 for t in finished if t.state == optuna.trial.TrialState.PRUNED)
    if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        # Table IV first: the study starts from the paper's tuning and must beat it.
        from omni_allocator.rate import RateGains
        from omni_attitude_ctrl.attitude import AttitudeGains
        from omni_position_ctrl.position import PositionGains

        p, a, r = PositionGains(), AttitudeGains(), RateGains()
        study.enqueue_trial({"tau_pos_s": p.tau_pos_s, "tau_pos_i_s": p.tau_pos_i_s, "zeta_pos": p.zeta_pos,
                             "tau_att_s": a.tau_att_s, "tau_att_i_s": a.tau_att_i_s, "tau_omega_s": r.tau_omega_s},
                            skip_if_exists=True)
    for number in range(len(finished), trials):
        trial = study.ask()
        values = {name: trial.suggest_float(name, lo, hi, log=log) for name, (lo, hi, log) in SPACE.items()}
        try:
            gains = gains_of(values)
        except ParameterError as error:
            trial.set_user_attr("pruned_because", str(error))
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            pruned += 1
            continue
        score = robust_score(evaluate(client, robust, gains), abort_position_error_m)
        study.tell(trial, score)
        if progress is not None:
            progress(f"trial {number + 1}/{trials}: robust RMSE {score:.4g} m (best {study.best_value:.4g} m), "
                     f"{pruned} pruned, {time.perf_counter() - t0:.0f} s")
    best_gains = gains_of(study.best_params)
    baseline_rows = evaluate(client, held, None)
    best_rows = evaluate(client, held, best_gains)
    summary = {
        "scenario": scenario, "study": study.study_name, "trials": len(study.trials),
        "pruned": sum(1 for t in study.trials if t.state == optuna.trial.TrialState.PRUNED),
        "robust_set": {"samples": robust_samples, "seed": seed, "best_score_m": study.best_value},
        "held_out": {"samples": held_out_samples, "seed": seed + 1,
                     "table_iv_score_m": robust_score(baseline_rows, abort_position_error_m),
                     "tuned_score_m": robust_score(best_rows, abort_position_error_m),
                     "table_iv_mean_rmse_m": float(np.mean(sample_scores(baseline_rows, abort_position_error_m))),
                     "tuned_mean_rmse_m": float(np.mean(sample_scores(best_rows, abort_position_error_m))),
                     "table_iv_diverged": sum(bool(r["diverged"]) for r in baseline_rows),
                     "tuned_diverged": sum(bool(r["diverged"]) for r in best_rows)},
        "best_params": study.best_params,
        "vary": {u.name: [u.low, u.high] for u in uncertainties},
    }
    header = (f"omni campaign tune {scenario}: cascaded gains, study {study.study_name}, {len(study.trials)} trials\n"
              f"robust score (mean of the worst quarter of position RMSE, diverged = {abort_position_error_m:g} m) on "
              f"{held_out_samples} "
              f"held-out samples: Table IV {summary['held_out']['table_iv_score_m']:.4g} m, "
              f"these {summary['held_out']['tuned_score_m']:.4g} m")
    write_gains(out / "tuned.yaml", best_gains, header)
    summary["params_file"] = str(out / "tuned.yaml")
    return summary
