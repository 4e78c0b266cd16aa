"""Calibration of the runtime's error bars against sitl truth (issue #14, Acceptance): the scoring.

`bench/calibration.py` flies the sitl flights, replays each through the runtime and hands every
flight's rows and truth to this module; the functions here are pure numpy, so that the tests
can check them on synthetic rows whose coverage is known in closed form
(tests/study/test_calibration_scoring.py).

Definitions (per turbulence level, component c in N, E, D; "pooled" sums over the three):

- rows: EVERY valid row, from the first one (no settling cut); the "settled" subset is the rows
  >= SETTLE_S (20 s) into their run of valid rows (sitl.score.segment_age, the README's subset).
- error e = estimate − the truth's wind low-passed at the gain's cutoff (study.metrics.truth_at),
  at the row's autopilot time: ``time_usec`` when the row has it, else ``time_s`` + the replay
  summary's ``first_sample_boot_s`` (the alignment of sitl.score and bench/e2e_accuracy.py).
- σ_c = sqrt(var_total_c) (the diagonal of ``cov_total``); the parametric σ (var_n, var_e, var_d)
  is scored the same way, for contrast. Rows without a positive finite σ are left out of that
  σ's statistics (and counted): with today's runtime cov_total is absent and every
  total-σ figure is n/a.
- coverage at ±kσ: the fraction of rows with |e_c| <= k σ_c. For a calibrated Gaussian error
  it is 2Φ(k) − 1 (0.6827 at k = 1, 0.9545 at k = 2).
- NEES per component: mean of e_c²/σ_c² (1 when calibrated: E[z²] = 1); 3-D: mean of
  eᵀΣ⁻¹e / 3 with the full cov_total (1 when calibrated: eᵀΣ⁻¹e ~ χ²₃, mean 3).
- reliability curve: the expected coverage p of the central interval ±Φ⁻¹((1+p)/2) σ against
  the observed one, at RELIABILITY_LEVELS, pooled over components.
- every figure is a ratio of per-flight sums, Σ_f a_f / Σ_f b_f (rows pooled over the flights);
  its standard error is a bootstrap over FLIGHTS (rows within a flight are correlated): the
  flights resampled with replacement (multinomial counts W, B × F), the ratio recomputed
  (W a) / (W b) per resample, SE = its standard deviation (Efron & Tibshirani, An Introduction
  to the Bootstrap, 1993, ch. 6). For a mean of one number per flight the ideal bootstrap's
  SE is sqrt(Σ (x_f − x̄)²) / F (ibid., eq. 6.4 with the plug-in variance).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import NDArray

from study.metrics import SETTLE_S, truth_at

COMPONENTS = ("N", "E", "D")
RELIABILITY_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)  # expected central coverage
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")
SUBSETS = ("all", "settled")  # every valid row; the rows >= SETTLE_S into their valid run
# Goals of issue #14 (Acceptance)
GOAL_POOLED_2SIGMA = (0.90, 0.98)
GOAL_POOLED_1SIGMA = (0.60, 0.76)
GOAL_COMPONENT_2SIGMA_MIN = 0.85
GOAL_HRMS_MODERATE_MPS = 0.5
GOAL_VALID_FRACTION_MODERATE_PASSES = 0.5

Array = NDArray[np.float64]
Sums = dict[str, Array]  # one flight's sufficient statistics (see flight_sums)
Estimate = dict[str, float]  # {"est": value, "se": bootstrap standard error}


@dataclass(frozen=True)
class RowTable:
    """One replay's rows as columns. boot_s: autopilot time (s); valid: bool (n,);
    wind_ned_mps (n, 3); var_parametric_ned_m2ps2 (n, 3): var_n, var_e, var_d;
    cov_total_ned_m2ps2 (n, 3, 3): NaN where a row has none (today's runtime, invalid rows);
    var_total_ned_m2ps2 (n, 3): its diagonal (or the var_total_* fields of a row that has no
    cov_total)."""

    time_s: Array
    boot_s: Array
    valid: NDArray[np.bool_]
    wind_ned_mps: Array
    var_parametric_ned_m2ps2: Array
    cov_total_ned_m2ps2: Array
    var_total_ned_m2ps2: Array

    @property
    def has_total(self) -> bool:
        """Some valid row carries a finite total variance."""
        return bool(np.isfinite(self.var_total_ned_m2ps2[self.valid]).any())


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def _cov(x: Any) -> Array:
    """A 3×3 covariance from a JSON value (list of lists, nulls as NaN); all NaN when absent."""
    if x is None:
        return np.full((3, 3), math.nan)
    a = np.array([[_num(c) for c in r] for r in x], dtype=np.float64)
    if a.shape != (3, 3):
        raise ValueError(f"cov_total must be 3×3, got shape {a.shape}")
    return a


def table_from_dicts(rows: Sequence[Mapping[str, Any]], first_sample_boot_s: float) -> RowTable:
    """A RowTable of JSON-lines row objects (onboard.sinks.jsonl_sink: version 1 and 2, and 3
    with ``cov_total``). The autopilot time is ``time_usec``·1e-6 where a row has it, else
    ``time_s`` + first_sample_boot_s (the runtime's time origin, from its summary)."""
    n = len(rows)
    t = np.array([_num(r["time_s"]) for r in rows], dtype=np.float64).reshape(n)
    boot = np.array([r["time_usec"] * 1e-6 if r.get("time_usec") is not None else _num(r["time_s"])
                     + first_sample_boot_s for r in rows], dtype=np.float64).reshape(n)  # fmt: skip
    valid = np.array([bool(r["valid"]) for r in rows], dtype=bool).reshape(n)
    wind = np.array([[_num(r[f"wind_{c}"]) for c in "ned"] for r in rows], dtype=np.float64).reshape(n, 3)
    var_p = np.array([[_num(r[f"var_{c}"]) for c in "ned"] for r in rows], dtype=np.float64).reshape(n, 3)
    cov = np.array([_cov(r.get("cov_total")) for r in rows], dtype=np.float64).reshape(n, 3, 3)
    var_t = np.diagonal(cov, axis1=1, axis2=2).copy()
    for i, r in enumerate(rows):  # a writer with only the diagonal (the CSV's columns)
        if r.get("cov_total") is None and r.get("var_total_n") is not None:
            var_t[i] = [_num(r.get(f"var_total_{c}")) for c in "ned"]
    return RowTable(t, boot, valid, wind, var_p, cov, var_t)


def read_jsonl_rows(path: str | Path, first_sample_boot_s: float) -> RowTable:
    """The rows of a JSON-lines file written by ``python -m onboard replay --jsonl``."""
    with open(path, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return table_from_dicts(rows, first_sample_boot_s)


def truth_errors(table: RowTable, truth: Mapping[str, Array]) -> Array:
    """(n, 3) estimate − the truth's low-passed wind at each row's autopilot time (NED, m/s);
    NaN on invalid rows and on rows outside the truth's time span (no extrapolation)."""
    tt = np.asarray(truth["time_boot_us"], dtype=np.float64) * 1e-6
    e = table.wind_ned_mps - truth_at(dict(truth), table.boot_s)
    inside = table.valid & (table.boot_s >= tt[0]) & (table.boot_s <= tt[-1])
    e[~inside] = math.nan
    return e


def normal_k(p: float) -> float:
    """Half-width, in σ, of the central interval of a Gaussian holding probability p:
    Φ⁻¹((1 + p) / 2) (1 for p = 0.6827, 1.96 for p = 0.95)."""
    return NormalDist().inv_cdf((1.0 + p) / 2.0)


def expected_coverage(k: float, sigma_ratio: float = 1.0) -> float:
    """Coverage of ±k·σ_reported when σ_reported = sigma_ratio·σ_true: 2Φ(k·sigma_ratio) − 1."""
    return 2.0 * NormalDist().cdf(k * sigma_ratio) - 1.0


_K_REL = np.array([normal_k(p) for p in RELIABILITY_LEVELS])


def _sigma_sums(e: Array, var: Array, tag: str) -> Sums:
    """Coverage, σ and NEES sums of the rows with a finite error and a positive finite variance."""
    ok = np.isfinite(e) & np.isfinite(var) & (var > 0)
    sig = np.sqrt(np.where(ok, var, 1.0))
    z = np.where(ok, np.abs(e) / sig, math.inf)
    return {
        f"n_{tag}": ok.sum(axis=0).astype(float),
        f"sig_{tag}": np.where(ok, sig, 0.0).sum(axis=0),
        f"hit1_{tag}": (z <= 1.0).sum(axis=0).astype(float),
        f"hit2_{tag}": (z <= 2.0).sum(axis=0).astype(float),
        f"nees_{tag}": np.where(ok, z * z, 0.0).sum(axis=0),
        f"rel_{tag}": (z[None, :, :] <= _K_REL[:, None, None]).sum(axis=1).astype(float),  # (L, 3)
    }


def nees_3d(e: Array, cov: Array) -> Array:
    """eᵀΣ⁻¹e per row ((n,) from e (n, 3), Σ (n, 3, 3)); NaN where e or Σ is not finite or Σ is
    not positive definite (smallest eigenvalue <= 1e-12 of the largest)."""
    out = np.full(e.shape[0], math.nan)
    ok = np.isfinite(e).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    if ok.any():
        lam, vec = np.linalg.eigh(0.5 * (cov[ok] + np.swapaxes(cov[ok], 1, 2)))
        pd = lam[:, 0] > 1e-12 * np.maximum(lam[:, -1], 0.0)
        proj = np.einsum("nji,nj->ni", vec, e[ok])  # Vᵀ e
        q = np.sum(proj**2 / np.where(lam > 0, lam, 1.0), axis=1)
        out[np.flatnonzero(ok)] = np.where(pd & (lam[:, -1] > 0), q, math.nan)
    return out


def flight_sums(
    err: Array, valid: NDArray[np.bool_], var_total: Array, cov_total: Array, var_param: Array,
    select: NDArray[np.bool_] | None = None,
) -> Sums:  # fmt: skip
    """The sufficient statistics of one flight (every figure of the report is a ratio of their
    sums over flights): err (n, 3) m/s (NaN where not scored), valid (n,), var_total (n, 3),
    cov_total (n, 3, 3), var_param (n, 3) m²/s². `select` (n,) restricts the rows scored (the
    settled subset); rows and valid rows are counted over the whole flight."""
    n = err.shape[0]
    sel = np.ones(n, dtype=bool) if select is None else np.asarray(select, dtype=bool)
    e = np.where((valid & sel)[:, None], err, math.nan)
    fin = np.isfinite(e)
    eh = e[:, 0] ** 2 + e[:, 1] ** 2
    q = nees_3d(e, cov_total)
    rows, nvalid = float(n), float(np.count_nonzero(valid))
    return {
        "flights": np.array(1.0),
        "rows": np.array(rows),
        "valid": np.array(nvalid),
        "valid_fraction": np.array(nvalid / rows if rows else math.nan),
        "n_e": fin.sum(axis=0).astype(float),
        "se2": np.where(fin, e * e, 0.0).sum(axis=0),
        "n_h": np.array(float(np.isfinite(eh).sum())),
        "sh2": np.array(float(np.nansum(eh))),
        "n3": np.array(float(np.isfinite(q).sum())),
        "nees3": np.array(float(np.nansum(q) / 3.0)),
        **_sigma_sums(e, var_total, "t"),
        **_sigma_sums(e, var_param, "p"),
    }


def settled_mask(table: RowTable, settle_s: float = SETTLE_S) -> NDArray[np.bool_]:
    """Rows >= settle_s into their run of consecutive valid rows (sitl.score.segment_age)."""
    from sitl.score import segment_age

    age, _ = segment_age(table.time_s, table.valid.astype(float))
    return table.valid & (age >= settle_s)


def score_flight(table: RowTable, truth: Mapping[str, Array]) -> dict[str, Sums]:
    """Both subsets' sums of one replay against its truth: {"all": ..., "settled": ...}."""
    e = truth_errors(table, truth)
    args = (e, table.valid, table.var_total_ned_m2ps2, table.cov_total_ned_m2ps2,
            table.var_parametric_ned_m2ps2)  # fmt: skip
    return {"all": flight_sums(*args), "settled": flight_sums(*args, select=settled_mask(table))}


def resample_weights(n_flights: int, n_resamples: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """(B, F) bootstrap counts: each row a resample of the F flights with replacement."""
    if n_flights < 1:
        raise ValueError("the bootstrap needs at least one flight")
    return rng.multinomial(n_flights, np.full(n_flights, 1.0 / n_flights), size=n_resamples).astype(float)


def ratio_estimate(num: Array, den: Array, W: Array, sqrt: bool = False) -> Estimate:
    """Σ_f num_f / Σ_f den_f over the flights (num, den (F,)), and its bootstrap SE over the
    resamples W (B, F); `sqrt`: of the square root (an RMS). NaN estimate when Σ den = 0; the
    SE over the resamples whose Σ den > 0."""
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    tot = den.sum()
    est = num.sum() / tot if tot > 0 else math.nan
    bd = W @ den
    with np.errstate(invalid="ignore", divide="ignore"):
        boot = np.where(bd > 0, (W @ num) / np.where(bd > 0, bd, 1.0), math.nan)
    if sqrt:
        est, boot = math.sqrt(est) if math.isfinite(est) else math.nan, np.sqrt(boot)
    good = boot[np.isfinite(boot)]
    se = float(np.std(good, ddof=1)) if good.size > 1 and math.isfinite(est) else math.nan
    return {"est": float(est), "se": se}


def _stack(flights: Sequence[Sums], key: str) -> Array:
    return np.stack([np.asarray(f[key], dtype=float) for f in flights])  # (F, ...)


def _per_component(flights: Sequence[Sums], num: str, den: str, W: Array, *, pooled: bool = True,
                   sqrt: bool = False) -> dict[str, Estimate]:  # fmt: skip
    a, b = _stack(flights, num), _stack(flights, den)
    out = {c: ratio_estimate(a[:, i], b[:, i], W, sqrt) for i, c in enumerate(COMPONENTS)}
    if pooled:
        out["pooled"] = ratio_estimate(a.sum(axis=1), b.sum(axis=1), W, sqrt)
    return out


def _sigma_summary(flights: Sequence[Sums], tag: str, W: Array) -> dict[str, Any]:
    n = f"n_{tag}"
    rel_num, den = _stack(flights, f"rel_{tag}"), _stack(flights, n).sum(axis=1)
    return {
        "rows_scored": int(_stack(flights, n).sum()),
        "mean_sigma_mps": _per_component(flights, f"sig_{tag}", n, W, pooled=False),
        "coverage_1sigma": _per_component(flights, f"hit1_{tag}", n, W),
        "coverage_2sigma": _per_component(flights, f"hit2_{tag}", n, W),
        "nees": _per_component(flights, f"nees_{tag}", n, W),
        "reliability": {
            "expected": list(RELIABILITY_LEVELS),
            "observed": [ratio_estimate(rel_num[:, i].sum(axis=1), den, W)
                         for i in range(len(RELIABILITY_LEVELS))],
        },
    }  # fmt: skip


def summarize_subset(flights: Sequence[Sums], W: Array) -> dict[str, Any]:
    """Every figure of one subset of rows over a group of flights, with bootstrap SEs (W)."""
    rms = _per_component(flights, "se2", "n_e", W, pooled=False, sqrt=True)
    rms["H"] = ratio_estimate(_stack(flights, "sh2"), _stack(flights, "n_h"), W, sqrt=True)
    total = _sigma_summary(flights, "t", W)
    total["nees_3d"] = ratio_estimate(_stack(flights, "nees3"), _stack(flights, "n3"), W)
    total["rows_3d"] = int(_stack(flights, "n3").sum())
    return {
        "rows_scored": int(_stack(flights, "n_e").max(axis=-1).sum()),
        "rms_error_mps": rms,
        "total": total,
        "parametric": _sigma_summary(flights, "p", W),
    }


def summarize_group(flights: Sequence[Mapping[str, Sums]], rng: np.random.Generator,
                    n_resamples: int) -> dict[str, Any]:  # fmt: skip
    """A group of flights (one level, or one scenario at one level): each item is
    score_flight's {"all": Sums, "settled": Sums}. The same resamples serve every figure."""
    W = resample_weights(len(flights), n_resamples, rng)
    alls = [f["all"] for f in flights]
    return {
        "flights": len(flights),
        "rows": int(_stack(alls, "rows").sum()),
        "valid_rows": int(_stack(alls, "valid").sum()),
        "valid_fraction": ratio_estimate(_stack(alls, "valid_fraction"), _stack(alls, "flights"), W),
        **{s: summarize_subset([f[s] for f in flights], W) for s in SUBSETS},
    }


def summarize_calibration(
    results: Sequence[Mapping[str, Any]], rng: np.random.Generator, n_resamples: int
) -> dict[str, Any]:
    """Per turbulence level (both scenarios pooled) and per scenario and level. Each result has
    "scenario", "level" and "sums" (score_flight's). Groups in TURBULENCE_LEVELS order, then
    any other level in the order first seen; the rng is consumed in that order."""
    levels = [lv for lv in TURBULENCE_LEVELS if any(r["level"] == lv for r in results)]
    levels += [lv for lv in dict.fromkeys(r["level"] for r in results) if lv not in levels]
    scenarios = list(dict.fromkeys(r["scenario"] for r in results))
    out: dict[str, Any] = {"levels": {}, "by_scenario": {s: {} for s in scenarios}}
    for lv in levels:
        out["levels"][lv] = summarize_group(
            [r["sums"] for r in results if r["level"] == lv], rng, n_resamples
        )
        for s in scenarios:
            grp = [r["sums"] for r in results if r["level"] == lv and r["scenario"] == s]
            if grp:
                out["by_scenario"][s][lv] = summarize_group(grp, rng, n_resamples)
    return out


# ---------------------------------------------------------------------------- goals


def overlaps(e: Estimate, lo: float, hi: float) -> bool | None:
    """Whether [lo, hi] and est ± 2 SE overlap (None when the estimate is NaN: n/a). A NaN SE
    (one flight and no spread) counts as 0."""
    if not math.isfinite(e["est"]):
        return None
    se = e["se"] if math.isfinite(e["se"]) else 0.0
    return e["est"] - 2 * se <= hi and e["est"] + 2 * se >= lo


def at_least(e: Estimate, lo: float) -> bool | None:
    """Whether the estimate itself is >= lo (None when it is NaN: n/a)."""
    return None if not math.isfinite(e["est"]) else e["est"] >= lo


def fmt_est(e: Estimate, nd: int = 3) -> str:
    """'0.912 ± 0.014' (the SE), 'n/a' when the estimate is NaN (or None: read back from JSON)."""
    est, se = (math.nan if e[k] is None else e[k] for k in ("est", "se"))
    if not math.isfinite(est):
        return "n/a"
    return f"{est:.{nd}f}" + (f" ± {se:.{nd}f}" if math.isfinite(se) else "")


def _goal(text: str, value: str, ok: bool | None) -> dict[str, str]:
    return {"goal": text, "value": value, "verdict": "n/a" if ok is None else ("pass" if ok else "FAIL")}


def _all_of(oks: Iterable[bool | None]) -> bool | None:
    v = list(oks)
    return None if any(o is None for o in v) else all(v)


def evaluate_goals(summary: Mapping[str, Any]) -> dict[str, list[dict[str, str]]]:
    """issue #14's goals, per level, on every valid row (subset "all") of the total σ:
    pooled ±2σ coverage in [0.90, 0.98] and ±1σ in [0.60, 0.76] (a level passes when the window
    and the estimate ± 2 SE overlap); each component's ±2σ >= 0.85 (the estimate itself: "none
    may be below 0.85"); in moderate turbulence the horizontal RMS error <= 0.5 m/s and the valid rows
    >= 50 % of a `passes` flight (mean over those flights; point estimates). Verdicts: "pass",
    "FAIL", "n/a" (no total σ in the rows, or no such flights)."""
    out: dict[str, list[dict[str, str]]] = {}
    for lv, g in summary["levels"].items():
        t = g["all"]["total"]
        c2, c1 = t["coverage_2sigma"], t["coverage_1sigma"]
        lo2, hi2 = GOAL_POOLED_2SIGMA
        lo1, hi1 = GOAL_POOLED_1SIGMA
        goals = [
            _goal(f"pooled ±2σ coverage in [{lo2:.2f}, {hi2:.2f}]", fmt_est(c2["pooled"]),
                  overlaps(c2["pooled"], lo2, hi2)),
            _goal(f"pooled ±1σ coverage in [{lo1:.2f}, {hi1:.2f}]", fmt_est(c1["pooled"]),
                  overlaps(c1["pooled"], lo1, hi1)),
            _goal(f"each component ±2σ coverage >= {GOAL_COMPONENT_2SIGMA_MIN:.2f}",
                  ", ".join(f"{c} {fmt_est(c2[c])}" for c in COMPONENTS),
                  _all_of(at_least(c2[c], GOAL_COMPONENT_2SIGMA_MIN) for c in COMPONENTS)),
        ]  # fmt: skip
        if lv == "moderate":
            h = g["all"]["rms_error_mps"]["H"]
            goals.append(
                _goal(
                    f"horizontal RMS error of all valid rows <= {GOAL_HRMS_MODERATE_MPS} m/s",
                    fmt_est(h) + " m/s",
                    None if not math.isfinite(h["est"]) else h["est"] <= GOAL_HRMS_MODERATE_MPS,
                )
            )
            vp = summary["by_scenario"].get("passes", {}).get(lv)
            vf = vp["valid_fraction"] if vp else {"est": math.nan, "se": math.nan}
            goals.append(_goal(f"valid rows >= {GOAL_VALID_FRACTION_MODERATE_PASSES:.0%} of a passes flight "
                               "(mean)", fmt_est(vf),
                               None if not math.isfinite(vf["est"])
                               else vf["est"] >= GOAL_VALID_FRACTION_MODERATE_PASSES))  # fmt: skip
        out[lv] = goals
    return out
