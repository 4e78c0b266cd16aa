"""The numbers the study reports: Table 4's variance metrics, the paper's "% Delta from nom",
and the mean-wind error of a replay against a simulated flight's truth, beside the error bars
its rows carry (parametric and, issue #14, total σ)."""

from __future__ import annotations

import math
from typing import Any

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


def total_variance(tr: FilterTrace) -> np.ndarray:
    """The runtime's total error variance on every row of a trace, (n, 3) m²/s² NED: the
    diagonal of each row's ``cov_total_ned`` (issue #14), NaN where a row has none. A trace
    without the field (study.segments before it carries it) is all NaN: reported as n/a."""
    v = getattr(tr, "var_total_ned_m2ps2", None)
    if v is None:
        return np.full((tr.boot_s.size, 3), math.nan)
    return np.asarray(v, dtype=float).reshape(tr.boot_s.size, 3)


def _error_figures(e: np.ndarray) -> dict[str, int | float | list[float]]:
    if not e.size:
        return {
            "rows": 0,
            "rms_ned_mps": [math.nan] * 3,
            "bias_ned_mps": [math.nan] * 3,
            "hrms_mps": math.nan,
        }
    return {
        "rows": int(e.shape[0]),
        "rms_ned_mps": [float(x) for x in np.sqrt((e**2).mean(axis=0))],
        "bias_ned_mps": [float(x) for x in e.mean(axis=0)],
        "hrms_mps": float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
    }


def trace_error(
    trace: FilterTrace, truth: dict[str, np.ndarray], settle_s: float = SETTLE_S
) -> dict[str, Any]:
    """Mean-wind error of a whole-flight replay against the truth's low-passed wind on EVERY
    valid row (issue #14: what a user of the output gets; the runtime gates unconverged rows),
    beside the error bars the rows carry on the same rows: the parametric σ (sqrt of the mean
    var_ned; None when the filter computes none, all zero) and the total σ (sqrt of the mean
    total variance; NaN, n/a, when the rows carry none) with the fraction of row components
    within ±2 total σ; and, under "settled", the rows >= settle_s into their valid segment
    (sitl.score's rows, the figure before issue #14)."""
    valid = trace.valid
    e = trace.wind_ned_mps[valid] - truth_at(truth, trace.boot_s[valid])
    var, vt = trace.var_ned_m2ps2[valid], total_variance(trace)[valid]
    ok = np.isfinite(vt) & (vt > 0)
    n = ok.sum(axis=0)
    tot = np.where(n > 0, np.where(ok, vt, 0.0).sum(axis=0) / np.maximum(n, 1), math.nan)
    hits = ok & (np.abs(e) <= 2.0 * np.sqrt(np.where(ok, vt, 0.0)))
    par = np.sqrt(var.mean(axis=0)) if var.size and np.any(var > 0) else None
    sel = (trace.age_s >= settle_s)[valid]
    return {
        **_error_figures(e),
        "parametric_sigma_mps": None if par is None else [float(x) for x in par],
        "total_sigma_mps": [float(x) for x in np.sqrt(tot)],
        "total_coverage_2sigma": float(hits.sum() / n.sum()) if n.sum() else math.nan,
        "settled": _error_figures(e[sel]),
    }
