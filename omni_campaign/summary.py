"""A campaign's figures: quantiles, failure rate with its confidence interval, sensitivity, plots.

A sample *fails* when its flight diverged, could not be flown (``error``) or tracked worse than
``fail_rmse_position_m`` (RMSE of the position error).  The failure rate's interval is Wilson's
score interval (it stays inside [0, 1] and is honest at 0 failures, where the normal
approximation claims certainty).

Sensitivity: Spearman's rank correlation of each parameter with the position RMSE (a failed
flight ranks worst) and with failure; it sees any monotone effect, not only a linear one.  The
two parameters with the largest absolute correlation with failure (with the RMSE if nothing or
everything failed) span the failure-boundary plot, where a logistic model of failure in those
two (normalised, lightly regularised) draws the 50 % line.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

QUANTILES = (0.05, 0.5, 0.9, 0.95, 0.99)
SUMMARY_METRICS = ("rmse_position_m", "rmse_attitude_rad", "max_position_error_m", "max_attitude_error_rad",
                   "saturated_s", "rotor_reversals", "energy_J")


def wilson_interval(failures: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z)."""
    if n <= 0:
        return (0.0, 1.0)
    p = failures / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def failed_mask(columns: dict[str, np.ndarray], fail_rmse_position_m: float) -> np.ndarray:
    rmse = columns["rmse_position_m"]
    errors = np.array([bool(e) for e in columns.get("error", np.array([""] * len(rmse)))])
    return columns["diverged"].astype(bool) | errors | ~(rmse <= fail_rmse_position_m)


def _quantiles(values: np.ndarray) -> dict[str, float]:
    finite = values[np.isfinite(values)]
    if not finite.size:
        return {"count": 0}
    out = {f"p{round(q * 100):g}": float(np.quantile(finite, q)) for q in QUANTILES}
    out.update(mean=float(np.mean(finite)), max=float(np.max(finite)), count=int(finite.size))
    return out


def sensitivity(columns: dict[str, np.ndarray], parameters: tuple[str, ...], failed: np.ndarray) -> dict[str, dict]:
    """Per parameter: Spearman rho with the position RMSE (failures ranked worst) and with failure."""
    from scipy.stats import spearmanr

    score = np.where(failed, np.inf, columns["rmse_position_m"])
    out: dict[str, dict] = {}
    for name in parameters:
        x = columns[name]
        entry: dict[str, Any] = {}
        for label, y in (("rho_rmse_position", score), ("rho_failure", failed.astype(float))):
            if np.ptp(x) == 0 or np.all(y == y[0]):
                entry[label] = 0.0
            else:
                entry[label] = float(spearmanr(x, y).statistic)
        out[name] = entry
    return out


def most_influential(sens: dict[str, dict], failed: np.ndarray, count: int = 2) -> list[str]:
    by = "rho_failure" if 0 < int(failed.sum()) < failed.size else "rho_rmse_position"
    return sorted(sens, key=lambda name: -abs(sens[name][by]))[:count]


def summarize(columns: dict[str, np.ndarray], parameters: tuple[str, ...], samples: int,
              fail_rmse_position_m: float) -> dict[str, Any]:
    """The summary JSON of a campaign's rows (``columns``: name -> array, one entry per sample)."""
    n = int(len(columns["sample"]))
    failed = failed_mask(columns, fail_rmse_position_m) if n else np.zeros(0, bool)
    k = int(failed.sum())
    low, high = wilson_interval(k, n)
    summary: dict[str, Any] = {
        "samples": samples, "finished": n, "complete": n == samples,
        "duplicates": int(n - len(set(columns["sample"].tolist()))) if n else 0,
        "failure": {"definition": f"diverged, not flown, or rmse_position_m > {fail_rmse_position_m:g} m",
                    "failed": k, "diverged": int(columns["diverged"].sum()) if n else 0,
                    "rate": k / n if n else float("nan"), "wilson_95": [low, high]},
        "metrics": {m: _quantiles(np.asarray(columns[m], dtype=float)) for m in SUMMARY_METRICS if m in columns},
        "parameters": {p: {"min": float(np.min(columns[p])), "max": float(np.max(columns[p]))} for p in parameters}
        if n else {},
    }
    if n >= 3 and parameters:
        sens = sensitivity(columns, parameters, failed)
        summary["sensitivity"] = sens
        summary["most_influential"] = most_influential(sens, failed)
    return summary


def _logistic_fit(x: np.ndarray, y: np.ndarray, l2: float = 1e-2) -> np.ndarray:
    """Weights (bias, w1, w2) of P(fail) = 1 / (1 + exp(-(b + w.x))) by penalised maximum likelihood."""
    from scipy.optimize import minimize

    features = np.column_stack((np.ones(len(x)), x))

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = features @ w
        p = 1.0 / (1.0 + np.exp(-z))
        value = float(np.sum(np.logaddexp(0.0, z) - y * z) + l2 * np.dot(w[1:], w[1:]))
        grad = features.T @ (p - y) + np.concatenate(([0.0], 2 * l2 * w[1:]))
        return value, grad

    return minimize(loss, np.zeros(features.shape[1]), jac=True, method="L-BFGS-B").x


def plot(columns: dict[str, np.ndarray], parameters: tuple[str, ...], summary: dict[str, Any],
         fail_rmse_position_m: float, out_dir: Path, dpi: int = 110) -> list[str]:
    """cdf.png, sensitivity.png and failure_boundary.png in ``out_dir``; their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[str] = []
    n = len(columns["sample"])
    if not n:
        return written
    failed = failed_mask(columns, fail_rmse_position_m)

    # CDF of the two RMSE: what fraction of the uncertain vehicles tracks within a given error.
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, name, unit in ((axes[0], "rmse_position_m", "m"), (axes[1], "rmse_attitude_rad", "rad")):
        values = np.sort(np.asarray(columns[name], dtype=float)[~columns["diverged"].astype(bool)])
        values = values[np.isfinite(values)]
        if values.size:
            ax.step(values, np.arange(1, values.size + 1) / n, where="post")
            ax.set_xscale("log")
        if name == "rmse_position_m":
            ax.axvline(fail_rmse_position_m, color="r", ls="--", label=f"failure > {fail_rmse_position_m:g} m")
            ax.legend(loc="lower right")
        ax.set_xlabel(f"{name} [{unit}]")
        ax.set_ylabel("fraction of samples")
        ax.set_ylim(0, 1.02)
        ax.grid(True, which="both", alpha=0.3)
    rate = summary["failure"]
    fig.suptitle(f"{n} samples; failure rate {rate['rate']:.3f} (95 % CI {rate['wilson_95'][0]:.3f}-"
                 f"{rate['wilson_95'][1]:.3f}); diverged flights excluded from the curves")
    fig.tight_layout()
    path = out_dir / "cdf.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    written.append(str(path))

    if not parameters:
        return written
    # Sensitivity: RMSE against each parameter, failures marked, Spearman rho in the titles.
    cols = min(4, len(parameters))
    rows = math.ceil(len(parameters) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
    sens = summary.get("sensitivity", {})
    rmse = np.asarray(columns["rmse_position_m"], dtype=float)
    for ax, name in zip(axes.ravel(), parameters):
        x = np.asarray(columns[name], dtype=float)
        ax.scatter(x[~failed], rmse[~failed], s=6, alpha=0.6, label="pass")
        if failed.any():
            shown = np.where(np.isfinite(rmse[failed]), rmse[failed], np.nanmax(rmse[np.isfinite(rmse)]) if
                             np.isfinite(rmse).any() else 1.0)
            ax.scatter(x[failed], shown, s=8, color="r", marker="x", label="fail")
        ax.set_yscale("log")
        rho = sens.get(name, {})
        ax.set_title(f"{name}\nrho rmse {rho.get('rho_rmse_position', 0):+.2f}, fail {rho.get('rho_failure', 0):+.2f}",
                     fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(parameters):]:
        ax.set_visible(False)
    axes[0, 0].set_ylabel("rmse_position_m")
    fig.tight_layout()
    path = out_dir / "sensitivity.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    written.append(str(path))

    # Failure boundary in the two most influential parameters.
    pair = summary.get("most_influential", [])[:2]
    if len(pair) == 2:
        xa, xb = (np.asarray(columns[p], dtype=float) for p in pair)
        fig, ax = plt.subplots(figsize=(6, 5))
        if 0 < failed.sum() < n:
            ax.scatter(xa[~failed], xb[~failed], s=8, label="pass")
            ax.scatter(xa[failed], xb[failed], s=12, color="r", marker="x", label="fail")
            mean = np.array([xa.mean(), xb.mean()])
            scale = np.array([xa.std() or 1.0, xb.std() or 1.0])
            w = _logistic_fit((np.column_stack((xa, xb)) - mean) / scale, failed.astype(float))
            ga, gb = np.meshgrid(np.linspace(xa.min(), xa.max(), 120), np.linspace(xb.min(), xb.max(), 120))
            z = w[0] + w[1] * (ga - mean[0]) / scale[0] + w[2] * (gb - mean[1]) / scale[1]
            ax.contour(ga, gb, 1.0 / (1.0 + np.exp(-z)), levels=[0.5], colors="k", linestyles="--")
            ax.plot([], [], "k--", label="P(fail) = 0.5 (logistic fit)")
            ax.legend(loc="best", fontsize=8)
            ax.set_title("failure boundary")
        else:
            sc = ax.scatter(xa, xb, c=np.log10(np.maximum(rmse, 1e-9)), s=10, cmap="viridis")
            fig.colorbar(sc, label="log10 rmse_position_m")
            ax.set_title("no boundary: " + ("every sample failed" if failed.all() else "no sample failed"))
        ax.set_xlabel(pair[0])
        ax.set_ylabel(pair[1])
        fig.tight_layout()
        path = out_dir / "failure_boundary.png"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        written.append(str(path))
    return written


def columns_of(table) -> dict[str, np.ndarray]:
    """A pyarrow table's columns as numpy arrays."""
    return {name: np.asarray(table.column(name).to_pylist()) for name in table.column_names}
