"""Score an estimate file against a sitl truth file (both CSV, as the tools write them).

The metric of issue #5: horizontal RMS error of the mean wind over the valid steps that are at
least `settle_s` into their valid segment (a segment = a run of consecutive valid rows), against
the commanded mean wind and against the truth's low-passed wind (the quantity the estimator's
mean-wind model tracks). Rows are matched by time: an estimate's `time_s` is seconds since the
first sample the runtime saw, the truth's `time_boot_us` is the autopilot clock, and
`first_boot_s` (the autopilot time of that first sample) links the two.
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

    def line(self) -> str:
        return (
            f"horizontal RMS error {self.hrms_vs_lowpass_mps:.3f} m/s vs the low-passed truth, "
            f"{self.hrms_vs_mean_mps:.3f} m/s vs the commanded mean "
            f"({self.scored_rows} rows >= 20 s into {self.segments} valid segments; "
            f"{self.valid_rows}/{self.rows} rows valid)"
        )


def read_estimates(path: str | Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = {k: np.array([float(r[k]) for r in rows]) for k in
           ("time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")}  # fmt: skip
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
    var = np.stack([est["var_n"], est["var_e"], est["var_d"]], axis=1)[sel]
    bias = tuple(float(x) for x in (w - lp).mean(axis=0)) if w.size else (math.nan,) * 3
    sig = tuple(float(x) for x in np.sqrt(var.mean(axis=0))) if var.size else (math.nan,) * 3
    return Score(
        rows=int(t.size), valid_rows=int(valid.sum()), scored_rows=int(sel.sum()), segments=runs,
        hrms_vs_mean_mps=hrms(truth_at("mean")), hrms_vs_lowpass_mps=hrms(lp),
        bias_vs_lowpass_ned_mps=bias, mean_sigma_ned_mps=sig,  # type: ignore[arg-type]
    )  # fmt: skip
