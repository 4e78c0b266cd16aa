"""The numbers the study reports: Table 4's variance metrics, the paper's "% Delta from nom",
and the mean-wind error of a replay against a simulated flight's truth."""

from __future__ import annotations

import math

import numpy as np

from study.segments import FilterTrace

ZERO_VAR_M2PS2 = 1e-12  # a component the uncertain entries do not reach (e.g. lateral): no % figure
PAPER_TABLE4 = {  # Table 4 of the paper: Max, RMS, Avg variance (m^2/s^2), % reduction
    "nominal": {"max": [0.763, 0.056, 0.006], "rms": [0.451, 0.033, 0.004], "avg": [0.374, 0.027, 0.003]},
    "gpc": {"max": [0.672, 0.049, 0.006], "rms": [0.346, 0.025, 0.003], "avg": [0.282, 0.021, 0.003]},
    "pct": {"max": [11.9, 11.9, 0.9], "rms": [23.2, 23.2, 16.4], "avg": [24.5, 24.5, 16.2]},
}
METRICS = ("max", "rms", "avg")
SETTLE_S = 20.0  # rows scored for the mean-wind error: >= this far into their segment (sitl.score)

Metrics = dict[str, list[float]]  # metric name (METRICS) -> one value per wind component


def var_metrics(v: np.ndarray) -> Metrics:
    """Table 4's metrics of each component: max, RMS and average variance."""
    return {
        "max": [float(x) for x in v.max(axis=0)],
        "rms": [float(x) for x in np.sqrt((v**2).mean(axis=0))],
        "avg": [float(x) for x in v.mean(axis=0)],
    }


def pct_reduction(nom: Metrics, other: Metrics) -> Metrics:
    """The paper's "% Delta from nom": 100 (nom - gPC) / nom (positive = a reduction)."""
    return {
        m: [100.0 * (a - b) / a if a > ZERO_VAR_M2PS2 else math.nan for a, b in zip(nom[m], other[m])]
        for m in METRICS
    }


def rel_diff_pct(ref: Metrics, other: Metrics) -> Metrics:
    """100 (other - ref) / ref per metric and component (NaN where ref has no variance)."""
    return {
        m: [100.0 * (b - a) / a if a > ZERO_VAR_M2PS2 else math.nan for a, b in zip(ref[m], other[m])]
        for m in METRICS
    }


def truth_at(truth: dict[str, np.ndarray], boot_s: np.ndarray, kind: str = "lowpass") -> np.ndarray:
    """The truth's wind (kind "lowpass" or "total", NED, (n, 3)) at the given boot times."""
    tt = truth["time_boot_us"] * 1e-6
    return np.stack([np.interp(boot_s, tt, truth[f"wind_{kind}_{c}_mps"]) for c in "ned"], axis=1)


def trace_error(
    trace: FilterTrace, truth: dict[str, np.ndarray], settle_s: float = SETTLE_S
) -> dict[str, int | float | list[float]]:
    """Mean-wind error of a whole-flight replay against the truth's low-passed wind, on the
    rows >= settle_s into their valid segment (sitl.score's rows)."""
    sel = trace.valid & (trace.age_s >= settle_s)
    if not sel.any():
        return {
            "rows": 0,
            "rms_ned_mps": [math.nan] * 3,
            "bias_ned_mps": [math.nan] * 3,
            "hrms_mps": math.nan,
        }
    e = trace.wind_ned_mps[sel] - truth_at(truth, trace.boot_s[sel])
    return {
        "rows": int(sel.sum()),
        "rms_ned_mps": [float(x) for x in np.sqrt((e**2).mean(axis=0))],
        "bias_ned_mps": [float(x) for x in e.mean(axis=0)],
        "hrms_mps": float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
    }
