"""Figures of the study in the manner of the paper's Figs. 3, 5, 6, 7 and 8 (matplotlib, PNG).

- fig3_mc_nominal.png: Monte Carlo trajectories of the nominal filter's wind estimates over xi
  (Eq. 55), their mean and +-2 sigma band, and the truth's wind where the flight is simulated;
- fig5_mean_wind.png: the mean wind of the nominal filter (MC) and of one run of the gPC filter;
- fig6/7/8_var_*.png: the variance of each component over time: Monte Carlo and gPC analysis
  of the nominal filter, and what the gPC filter(s) report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

_NAMES = ("N", "E", "D")


@dataclass(frozen=True)
class StudyFigureData:
    t_s: np.ndarray  # (T,) seconds into the results segment
    components: list[str]
    trajectories: np.ndarray  # (n, T, 3) MC draws of the nominal filter, NED
    mc_mean: np.ndarray  # (T, 3) NED
    mc_var: np.ndarray  # (T, 3)
    ga_mean: np.ndarray
    ga_var: np.ndarray
    gpc_mean: np.ndarray
    gpc_var: np.ndarray
    gpc_label: str = "gPC H∞"
    other_var: dict[str, np.ndarray] = field(default_factory=dict)  # other formulations' variance
    truth_lowpass: np.ndarray | None = None  # (T, 3) NED
    truth_total: np.ndarray | None = None


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_study_figures(d: StudyFigureData, out_dir: str | Path) -> list[dict[str, str]]:
    """Write the five figures; return [{file, caption}]."""
    plt = _plt()
    out = Path(out_dir)
    return [_fig3(plt, d, out), _fig5(plt, d, out), *(_fig_var(plt, d, out, i) for i in range(3))]


def _fig3(plt: ModuleType, d: StudyFigureData, out: Path) -> dict[str, str]:
    """Fig. 3: Monte Carlo trajectories of the nominal filter, mean, +-2 sigma, truth."""
    t = d.t_s
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, ax in enumerate(axes):
        for tr in d.trajectories:
            ax.plot(t, tr[:, i], color="tab:blue", lw=0.5, alpha=0.35)
        sd = np.sqrt(np.maximum(d.mc_var[:, i], 0.0))
        ax.fill_between(
            t,
            d.mc_mean[:, i] - 2 * sd,
            d.mc_mean[:, i] + 2 * sd,
            color="tab:blue",
            alpha=0.15,
            label="MC mean ± 2σ",
        )
        ax.plot(t, d.mc_mean[:, i], color="navy", lw=1.4, label="MC mean")
        if d.truth_total is not None:
            ax.plot(t, d.truth_total[:, i], color="0.55", lw=0.6, label="truth (total)")
        if d.truth_lowpass is not None:
            ax.plot(t, d.truth_lowpass[:, i], color="k", lw=1.2, ls="--", label="truth (low-passed)")
        ax.set_ylabel(f"ŵ_{_NAMES[i]} (m/s)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time into the results segment (s)")
    fig.suptitle(
        f"Fig. 3: Monte Carlo of the nominal H∞ filter over ξ ({len(d.trajectories)} of the draws shown)"
    )
    fig.tight_layout()
    fig.savefig(out / "fig3_mc_nominal.png", dpi=110)
    plt.close(fig)
    return {
        "file": "fig3_mc_nominal.png",
        "caption": "Monte Carlo trajectories of the nominal filter's "
        "wind estimates (N, E, D) over ξ, MC mean and ±2σ band, truth wind where simulated (Fig. 3).",
    }


def _fig5(plt: ModuleType, d: StudyFigureData, out: Path) -> dict[str, str]:
    """Fig. 5: the mean wind of the nominal filter (MC) and of one run of the gPC filter."""
    t = d.t_s
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, d.mc_mean[:, i], color="tab:blue", lw=1.4, label="H∞ nom: MC mean")
        ax.plot(t, d.gpc_mean[:, i], color="tab:red", lw=1.2, ls="-.", label=f"{d.gpc_label}: one run")
        if d.truth_lowpass is not None:
            ax.plot(t, d.truth_lowpass[:, i], color="k", lw=1.0, ls="--", label="truth (low-passed)")
        ax.set_ylabel(f"mean ŵ_{_NAMES[i]} (m/s)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time into the results segment (s)")
    fig.suptitle("Fig. 5: mean wind, MC of the nominal filter and one run of the gPC filter")
    fig.tight_layout()
    fig.savefig(out / "fig5_mean_wind.png", dpi=110)
    plt.close(fig)
    return {
        "file": "fig5_mean_wind.png",
        "caption": "Mean wind of the nominal filter (MC mean) and of "
        "one run of the gPC filter, with the truth's low-passed wind (Fig. 5).",
    }


def _fig_var(plt: ModuleType, d: StudyFigureData, out: Path, i: int) -> dict[str, str]:
    """Figs. 6-8: the variance of component i over time (MC, gPC analysis, what gPC reports)."""
    t = d.t_s
    num = 6 + i
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, d.mc_var[:, i], color="tab:blue", lw=1.6, label="H∞ nom: Monte Carlo")
    ax.plot(t, d.ga_var[:, i], color="tab:cyan", lw=1.0, ls="--", label="H∞ nom: gPC analysis")
    ax.plot(t, d.gpc_var[:, i], color="tab:red", lw=1.4, label=f"{d.gpc_label}: reported")
    for (name, v), c in zip(d.other_var.items(), ("tab:green", "tab:purple", "tab:orange")):
        ax.plot(t, v[:, i], color=c, lw=0.9, ls=":", label=f"gPC H∞ ({name}): reported")
    peak = max(float(np.max(v[:, i])) for v in (d.mc_var, d.ga_var, d.gpc_var, *d.other_var.values()))
    if peak < 1e-12:  # the uncertain entries do not reach this component: round-off only
        ax.set_ylim(-1e-3, 1e-2)
        ax.text(0.5, 0.5, "no parametric variance in this component (every series < 1e-12 m²/s²):\n"
                "the uncertain A entries do not reach it", transform=ax.transAxes, ha="center",
                va="center", fontsize=10)  # fmt: skip
    ax.set_ylabel(f"Var ŵ_{_NAMES[i]} (m²/s²)")
    ax.set_xlabel("time into the results segment (s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(
        f"Fig. {num}: variance of {d.components[i]}: MC of the nominal filter and one run of the gPC filter"
    )
    fig.tight_layout()
    name = f"fig{num}_var_{'ned'[i]}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return {
        "file": name,
        "caption": f"Variance of {d.components[i]} over time: Monte Carlo and gPC analysis "
        f"of the nominal filter, variance reported by the gPC filter(s) (Fig. {num}).",
    }
