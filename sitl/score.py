"""Score an estimate file against a sitl truth file (both CSV, as the tools write them).

The metric of issue #14: the horizontal RMS error of the mean wind over every valid row, from
the first one, against the truth's low-passed wind (the quantity the estimator's mean-wind
model tracks), and how often the truth lies within ±2σ of the row's total error covariance
(CSV version 2; n/a for a version-1 file). Beside it, issue #5's subset: the valid steps at
least `settle_s` into their valid segment (a segment = a run of consecutive valid rows),
against the commanded mean wind and the low-passed wind. Rows are matched by time: an
estimate's `time_s` is seconds since the first sample the runtime saw, the truth's
`time_boot_us` is the autopilot clock, and `first_boot_s` (the autopilot time of that first
sample) links the two.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Score:
    rows: int
    valid_rows: int
    scored_rows: int
    segments: int
    hrms_vs_mean_mps: float
    hrms_vs_lowpass_mps: float
    bias_vs_lowpass_ned_mps: tuple[float, float, float]
    mean_sigma_ned_mps: tuple[float, float, float]
    # every valid row (issue #14): horizontal RMS vs the low-passed truth, ±2σ (total) coverage
    hrms_all_vs_lowpass_mps: float = math.nan
    coverage2_all_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    mean_total_sigma_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    def line(self) -> str:
        cov = self.coverage2_all_ned
        c = ("n/a (no total covariance in the file)" if math.isnan(cov[0]) else
             f"N {cov[0]:.2f}, E {cov[1]:.2f}, D {cov[2]:.2f}")  # fmt: skip
        return (
            f"horizontal RMS error of all {self.valid_rows} valid rows "
            f"{self.hrms_all_vs_lowpass_mps:.3f} m/s vs the low-passed truth "
            f"({self.valid_rows}/{self.rows} rows valid), truth within ±2σ: {c}; "
            f"the {self.scored_rows} rows >= 20 s into {self.segments} valid segments: "
            f"{self.hrms_vs_lowpass_mps:.3f} m/s vs the low-passed truth, "
            f"{self.hrms_vs_mean_mps:.3f} m/s vs the commanded mean"
        )


def read_estimates(path: str | Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = {k: np.array([float(r[k]) for r in rows]) for k in
           ("time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")}  # fmt: skip
    for k in ("var_total_n", "var_total_e", "var_total_d"):  # CSV version 2 (NaN for version 1)
        out[k] = np.array([float(r.get(k) or "nan") for r in rows])
    return out


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name]) for name in data.dtype.names or ()}


def segment_age(time_s: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, int]:
    """Seconds since the start of each row's run of valid rows (0 where invalid), and runs."""
    age = np.zeros_like(time_s)
    start = math.nan
    runs = 0
    for i in range(time_s.size):
        if valid[i]:
            if math.isnan(start):
                start = time_s[i]
                runs += 1
            age[i] = time_s[i] - start
        else:
            start = math.nan
    return age, runs


def score(
    est: dict[str, np.ndarray], truth: dict[str, np.ndarray], first_boot_s: float, settle_s: float = 20.0
) -> Score:
    """`first_boot_s`: autopilot time of the runtime's first sample (estimate time 0)."""
    t = est["time_s"] + first_boot_s
    valid = est["valid"] > 0.5
    age, runs = segment_age(est["time_s"], valid)
    sel = valid & (age >= settle_s)
    tt = truth["time_boot_us"] * 1e-6
    w = np.stack([est["wind_n"], est["wind_e"], est["wind_d"]], axis=1)[sel]

    def truth_at(kind: str) -> np.ndarray:
        return np.stack([np.interp(t[sel], tt, truth[f"wind_{kind}_{c}_mps"]) for c in "ned"], 1)

    def hrms(ref: np.ndarray) -> float:
        d = w[:, :2] - ref[:, :2]
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if d.size else math.nan

    lp = truth_at("lowpass")
    # every valid row, from the first one
    w_all = np.stack([est["wind_n"], est["wind_e"], est["wind_d"]], axis=1)[valid]
    lp_all = np.stack([np.interp(t[valid], tt, truth[f"wind_lowpass_{c}_mps"]) for c in "ned"], 1)
    e_all = w_all - lp_all
    hrms_all = float(np.sqrt(np.mean(np.sum(e_all[:, :2] ** 2, axis=1)))) if e_all.size else math.nan
    vt = np.stack([est.get(f"var_total_{c}", np.full(t.size, math.nan)) for c in "ned"], axis=1)[valid]
    if e_all.size and np.all(np.isfinite(vt)):
        s_all = np.sqrt(vt)
        cov2 = tuple(float(x) for x in (np.abs(e_all) <= 2.0 * s_all).mean(axis=0))
        sig_t = tuple(float(x) for x in s_all.mean(axis=0))
    else:
        cov2 = sig_t = (math.nan,) * 3
    var = np.stack([est["var_n"], est["var_e"], est["var_d"]], axis=1)[sel]
    bias = tuple(float(x) for x in (w - lp).mean(axis=0)) if w.size else (math.nan,) * 3
    sig = tuple(float(x) for x in np.sqrt(var.mean(axis=0))) if var.size else (math.nan,) * 3
    return Score(
        rows=int(t.size), valid_rows=int(valid.sum()), scored_rows=int(sel.sum()), segments=runs,
        hrms_vs_mean_mps=hrms(truth_at("mean")), hrms_vs_lowpass_mps=hrms(lp),
        bias_vs_lowpass_ned_mps=bias, mean_sigma_ned_mps=sig,  # type: ignore[arg-type]
        hrms_all_vs_lowpass_mps=hrms_all, coverage2_all_ned=cov2,  # type: ignore[arg-type]
        mean_total_sigma_ned_mps=sig_t,  # type: ignore[arg-type]
    )  # fmt: skip
