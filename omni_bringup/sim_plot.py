"""Fig. 15-17 style plots of a `omni sim` run (omni_harness.runner.SimResult).

One figure, five panels sharing the time axis:

1. position error per world axis (Fig. 15 top), m;
2. attitude error q_err vector components (Fig. 15 bottom; eq. 61, sign chosen by q_err,0);
3. rotor thrust commands of rotors 1-4 and 5-8 (Fig. 16), N, with dotted verticals at reversals;
4. commanded thrust and torque (Fig. 17 top), N and N m;
5. null-space biases phi (Fig. 17 bottom), N.

matplotlib is used with the non-interactive Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path

from omni_bringup.report import attitude_error_rotation_vectors


def plot_run(result, path: str | Path) -> Path:
    """Write the plots of ``result`` (a SimResult) to ``path`` (PNG, PDF or SVG by suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_harness.metrics import reversal_events

    r = result.record
    m = result.metrics
    t = r["t"]
    rt = r["rate_t"]
    fig, axes = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    title = (f"{m['scenario']} - law {m['law']}, profile {m['profile']}: RMSE {m['rmse_position_m']:.4f} m, "
             f"{m['rmse_attitude_rad']:.4f} rad; {m['rotor_reversals']} reversals")
    fig.suptitle(title)

    err = r["p_ref"] - r["p"]
    for k, name in enumerate("xyz"):
        axes[0].plot(t, err[:, k], label=f"e_{name}")
    axes[0].set_ylabel("position error (m)")
    axes[0].legend(loc="upper right", ncol=3)

    rotation = attitude_error_rotation_vectors(r["q_ref"], r["q"])
    for k, name in enumerate("xyz"):
        axes[1].plot(t, rotation[:, k], label=f"about body {name}")
    axes[1].set_ylabel("attitude error (rad)")
    axes[1].legend(loc="upper right", ncol=3)

    thrust = r["rate_rotor_thrust_cmd"]
    n = thrust.shape[1]
    for i in range(n):
        axes[2].plot(rt, thrust[:, i], lw=0.8, label=f"{i + 1}", ls="-" if i < n / 2 else "--")
    for time_s, _rotor in reversal_events(rt, r["rate_rotor_speed_cmd"]):
        axes[2].axvline(time_s, color="0.6", ls=":", lw=0.8)
    axes[2].set_ylabel("rotor thrust cmd (N)")
    axes[2].legend(loc="upper right", ncol=min(n, 8), fontsize=7)

    wrench = r["rate_wrench_cmd"]
    ax4 = axes[3]
    for k, name in enumerate("xyz"):
        ax4.plot(rt, wrench[:, k], label=f"f_{name} (N)")
    ax4b = ax4.twinx()
    for k, name in enumerate("xyz"):
        ax4b.plot(rt, wrench[:, 3 + k], ls="--", label=f"t_{name} (N m)")
    ax4.set_ylabel("thrust cmd (N)")
    ax4b.set_ylabel("torque cmd (N m)")
    ax4.legend(loc="upper left", ncol=3, fontsize=7)
    ax4b.legend(loc="upper right", ncol=3, fontsize=7)

    bias = r["rate_bias"]
    for k in range(bias.shape[1]):
        axes[4].plot(rt, bias[:, k], label=f"phi_{k + 1}")
    axes[4].set_ylabel("bias (N)")
    axes[4].set_xlabel("time (s)")
    axes[4].legend(loc="upper right")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
