"""The paper's study (Section VI, Table 4, Figs. 3 and 5-8) on one flight, one command away.

`python -m offline_synth study (--flight LOG | --sitl SCENARIO) --out DIR` runs:
1. the nominal and gPC H-infinity syntheses (or re-derives them from given gain files);
2. onboard's own front end (onboard.estimator.Estimator: stream alignment, segments, trim
   referencing) on the flight's MAVLink records, recording every filter perturbation
   (du, dy) it feeds the filter step; the study works on the longest valid straight segment
   (the paper's "results data segment", Fig. 4), where the perturbations are in one track frame;
3. the Monte Carlo of the nominal filter over xi (Eq. 55) on a process pool with a progress bar,
   and the gPC analysis of the same filter (one Galerkin run) as a cross-check;
4. one run of each gPC filter (formulations blockwise, exact, eps: Table 4 under each) with
   onboard's filter step (onboard.filter.WindFilter), which reports its own mean and variance
   (Eq. 30-31);
5. both filters replayed over the whole flight through onboard and, where the flight is
   simulated, scored against the truth (mean-wind RMS error, sitl.score);
and writes DIR/report.md, DIR/report.json and the figures (offline_synth.figures).

What is uncertain: A entries (the paper's 7,7 9,7 11,7 by default, or any of Table 3's 14) or
physical coefficients of Table 5 (`uncertain_params`: each moves every A and B entry it enters,
correlated entries). Large designs (14 entries at p = 2: 1 800 states) need the structured
Riccati solver (`solver="structured"`, blockwise only).

Past one machine: with `scheduler` (a Dask distributed address, or "local" for a LocalCluster
on the loopback) the Monte Carlo chunks and the truth-check flights run on Dask workers. The
draws, the chunks and the order of every sum are fixed before anything is submitted, so the
result is the same bit for bit as on the local process pool or in one process.

Variances are those of the track-frame wind components (x along the segment, z down). On a
north-south segment (heading within 10 deg of 0 or 180, as in the paper and sitl's `passes`)
these are the variances of w_N, w_E, w_D up to sin^2 of the heading offset (a sign flip does not
change a variance; 10 deg mixes 3 % of one into the other), and the tables say w_N, w_E, w_D;
otherwise they say w_x, w_y, w_z.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offline_synth.errors import ConfigError, WindGpcSynthError
from onboard.gain_file import GainFile

FORMULATION_LABELS: dict[str, str] = {
    "blockwise": "the exogenous noise enters every coefficient block independently "
    "(G_b = I (x) G, F_b = I (x) F): each coefficient's measurements Y_j are as noisy as the real ones. "
    "The reading of the paper that reproduced its ~25 % in an independent prototype",
    "exact": "the Galerkin G, F as projected (Eq. 40c, 40f): noise only in the zeroth block, the "
    "higher-coefficient outputs Y_j = 0 are noise-free, fictitious measurements (R singular there; "
    "the Riccati route regularizes it with eps_reg)",
    "eps": "the Galerkin G, F plus noise of weight eps on every higher-coefficient measurement "
    "channel (regular; eps -> 0 recovers exact)",
}
ZERO_VAR_M2PS2 = 1e-12  # a component the uncertain entries do not reach (e.g. lateral): no % figure
PAPER_TABLE4 = {  # Table 4 of the paper: Max, RMS, Avg variance (m^2/s^2), % reduction
    "nominal": {"max": [0.763, 0.056, 0.006], "rms": [0.451, 0.033, 0.004], "avg": [0.374, 0.027, 0.003]},
    "gpc": {"max": [0.672, 0.049, 0.006], "rms": [0.346, 0.025, 0.003], "avg": [0.282, 0.021, 0.003]},
    "pct": {"max": [11.9, 11.9, 0.9], "rms": [23.2, 23.2, 16.4], "avg": [24.5, 24.5, 16.2]},
}
METRICS = ("max", "rms", "avg")
HIGH_ORDER_MAX_STATES = 2000  # the extra, higher-order gPC cross-check is skipped above this size
DASK_CONNECT_TIMEOUT_S = 5.0
SETTLE_S = 20.0  # rows scored for the mean-wind error: >= this far into their segment (sitl.score)


# ------------------------------------------------------------------------ onboard front end
@dataclass(frozen=True)
class SegmentData:
    """The perturbations onboard's front end fed the filter on one straight segment.

    boot_s (n,): autopilot time of each step; du (n, 4), dy (n, 9): filter inputs (track frame);
    R_ned_from_track: the segment's rotation; heading_deg its heading.
    """

    index: int
    boot_s: np.ndarray
    du: np.ndarray
    dy: np.ndarray
    R_ned_from_track: np.ndarray
    heading_deg: float

    @property
    def duration_s(self) -> float:
        return float(self.boot_s[-1] - self.boot_s[0]) if self.boot_s.size else 0.0

    def north_south(self, tol_deg: float = 10.0) -> bool:
        h = self.heading_deg % 180.0
        return min(h, 180.0 - h) <= tol_deg


@dataclass(frozen=True)
class FilterTrace:
    """Every row of one onboard replay: boot_s, valid, wind_ned_mps, var_ned_m2ps2, age_s
    (seconds into the row's valid segment, 0 where invalid) and the estimator's summary."""

    boot_s: np.ndarray
    valid: np.ndarray
    wind_ned_mps: np.ndarray
    var_ned_m2ps2: np.ndarray
    age_s: np.ndarray
    summary: dict[str, Any]


def replay(
    records: Sequence[Any], gain: GainFile, record: bool = False
) -> tuple[FilterTrace, list[SegmentData]]:
    """Run onboard's Estimator (the runtime's front end and filter step) over the records.

    With `record`, the (du, dy) of every filter step are captured (the estimator's public
    observer, onboard.estimator.FilterStepInput) and returned per segment.
    """
    from onboard.config import OnboardConfig, estimator_config
    from onboard.estimator import Estimator, FilterStepInput

    steps: list[FilterStepInput] = []
    est = Estimator(gain, estimator_config(OnboardConfig().estimator),
                    observer=steps.append if record else None)  # fmt: skip
    rows = est.feed_many(records)
    n = len(rows)
    boot = np.array([math.nan if r.time_usec is None else r.time_usec * 1e-6 for r in rows]).reshape(n)
    valid = np.array([r.valid for r in rows], dtype=bool)
    wind = np.array([r.wind_ned_mps for r in rows]).reshape(n, 3)
    var = np.array([r.var_ned_m2ps2 for r in rows]).reshape(n, 3)
    from sitl.score import segment_age

    age, _ = segment_age(boot, valid.astype(float))
    trace = FilterTrace(boot, valid, wind, var, age, est.summary())
    segs: list[SegmentData] = []
    if record:
        vboot = boot[valid]
        if len(steps) != vboot.size:  # pragma: no cover - the estimator steps once per valid row
            raise ConfigError("internal: recorded filter steps do not match the valid rows")
        ids = np.array([s.segment for s in steps])
        for sid in np.unique(ids):
            sel = np.flatnonzero(ids == sid)
            first = steps[sel[0]]
            segs.append(
                SegmentData(
                    int(sid),
                    vboot[sel],
                    np.array([steps[i].du for i in sel], dtype=float),
                    np.array([steps[i].dy for i in sel], dtype=float),
                    first.R_ned_from_track,
                    math.degrees(first.psi_s_rad) % 360.0,
                )
            )
    return trace, segs


def longest_segment(segs: Sequence[SegmentData]) -> SegmentData:
    if not segs:
        raise ConfigError("the flight has no valid straight segment to study (no valid filter step)")
    return max(segs, key=lambda s: s.boot_s.size)


def run_on_segment(gain: GainFile, seg: SegmentData) -> tuple[np.ndarray, np.ndarray]:
    """onboard's filter step from rest over one segment: (mean wind NED (n, 3), track-frame
    variance (n, 3)) as the filter reports them (Eq. 30-31)."""
    from onboard.filter import WindFilter

    f = WindFilter(gain)
    mean = np.empty((seg.boot_s.size, 3))
    var = np.empty((seg.boot_s.size, 3))
    for k in range(seg.boot_s.size):
        e = f.step(seg.du[k], seg.dy[k])
        mean[k] = seg.R_ned_from_track @ e.wind_track_mps
        var[k] = np.diag(e.cov_track_m2ps2)
    return mean, var


def mc_trajectories(
    design: Any, K: np.ndarray, seg: SegmentData, rate_hz: float, n: int, rng: np.random.Generator
) -> np.ndarray:
    """A few Monte Carlo trajectories of Eq. (55) for Fig. 3 (the statistics come from
    offline_synth.analysis): (n_stable, T, 3) mean wind, NED. Unstable draws are skipped."""
    from offline_synth.discretize import zoh

    aug = design.aug
    n_a = aug.A.shape[0]
    terms = []
    for Ak in design.model.A_list:
        Tk = np.zeros((n_a, n_a))
        Tk[: Ak.shape[0], : Ak.shape[1]] = Ak
        terms.append(Tk)
    A0 = aug.A - K @ aug.C
    Bin = np.hstack([aug.B, K])
    bterms = []  # [B_k, 0]: physical coefficients move B too (Eq. 55: B_A(xi) u)
    for Bk in design.model.B_list:
        Tb = np.zeros_like(Bin)
        Tb[: Bk.shape[0], : Bk.shape[1]] = Bk
        bterms.append(Tb)
    inputs = np.hstack([seg.du, seg.dy])
    idx = list(aug.wind_state_indices)
    out = []
    for _ in range(n):
        xi = (
            rng.standard_normal(len(terms))
            if design.config.family == "hermite"
            else rng.uniform(-1, 1, len(terms))
        )
        A = A0 + sum((x * Tk for x, Tk in zip(xi, terms)), np.zeros_like(A0))
        if np.max(np.linalg.eigvals(A).real) >= 0.0:
            continue
        B = Bin + sum((x * Tb for x, Tb in zip(xi, bterms)), np.zeros_like(Bin))
        Phi, Gam = zoh(A, B, 1.0 / rate_hz)
        forcing = inputs @ Gam.T
        x = np.zeros(n_a)
        w = np.empty((inputs.shape[0], 3))
        for k in range(inputs.shape[0]):
            x = Phi @ x + forcing[k]
            w[k] = seg.R_ned_from_track @ x[idx]
        out.append(w)
    return np.stack(out) if out else np.zeros((0, inputs.shape[0], 3))


# ------------------------------------------------------------------------ metrics
def var_metrics(v: np.ndarray) -> dict[str, list[float]]:
    """Table 4's metrics of each component: max, RMS and average variance."""
    return {
        "max": [float(x) for x in v.max(axis=0)],
        "rms": [float(x) for x in np.sqrt((v**2).mean(axis=0))],
        "avg": [float(x) for x in v.mean(axis=0)],
    }


def pct_reduction(nom: dict[str, list[float]], other: dict[str, list[float]]) -> dict[str, list[float]]:
    """The paper's "% Delta from nom": 100 (nom - gPC) / nom (positive = a reduction)."""
    return {
        m: [100.0 * (a - b) / a if a > ZERO_VAR_M2PS2 else math.nan for a, b in zip(nom[m], other[m])]
        for m in METRICS
    }


def rel_diff_pct(ref: dict[str, list[float]], other: dict[str, list[float]]) -> dict[str, list[float]]:
    return {
        m: [100.0 * (b - a) / a if a > ZERO_VAR_M2PS2 else math.nan for a, b in zip(ref[m], other[m])]
        for m in METRICS
    }


def truth_at(truth: dict[str, np.ndarray], boot_s: np.ndarray, kind: str = "lowpass") -> np.ndarray:
    tt = truth["time_boot_us"] * 1e-6
    return np.stack([np.interp(boot_s, tt, truth[f"wind_{kind}_{c}_mps"]) for c in "ned"], axis=1)


def trace_error(
    trace: FilterTrace, truth: dict[str, np.ndarray], settle_s: float = SETTLE_S
) -> dict[str, Any]:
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


# ------------------------------------------------------------------------ the truth check
CONDITIONS = ("no gusts, no noise", "gusts+noise")  # in the order they are flown


@dataclass(frozen=True)
class TruthCheckConfig:
    """The flights of the truth check: sitl `passes` with theta drawn from Table 5 (the seed
    draws theta, so flight i has the same theta in both conditions: a paired comparison)."""

    duration_s: float = 45.0
    pass_length_m: float = 1600.0  # one 80 s northbound straight: the whole flight is one segment
    seed0: int = 1000
    wind_ned_mps: tuple[float, float, float] = (3.0, -2.0, 0.0)
    turbulence: str = "moderate"
    decimate: int = 5  # keep every 5th scored row (10 Hz) of each flight
    conditions: tuple[str, ...] = CONDITIONS
    params: str = "sampled"  # "nominal": the paired flights (same seed: same gusts and noise, nominal theta)


def truth_flight(
    seed: int,
    condition: str,
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains: dict[str, GainFile],
    design: Any,
    tcfg: TruthCheckConfig,
) -> dict[str, Any]:
    """Fly one sitl flight, replay it through onboard with the nominal filter and each gain,
    and return, on the rows >= SETTLE_S into their segment (every `decimate`-th), the step index
    k (boot time * rate), the error against the truth's low-passed wind (NED) and the variance
    each filter reports: the gPC filters their own (onboard), the nominal filter the gPC
    analysis of Eq. (55) on each segment from rest (the study's variance for it)."""
    import tempfile

    from offline_synth.analysis import galerkin_analysis
    from sitl.scenario import FlightConfig, fly
    from sitl.score import read_truth
    from sitl.sensors import SensorNoise

    quiet = condition != "gusts+noise"
    rate = float(nom_gain.meta.rate_hz)
    with tempfile.TemporaryDirectory(prefix="windgpc-truth-") as d:
        fc = FlightConfig(
            scenario="passes",
            seed=seed,
            duration_s=tcfg.duration_s,
            pass_length_m=tcfg.pass_length_m,
            params=tcfg.params,
            turbulence="none" if quiet else tcfg.turbulence,
            wind_ned_mps=tcfg.wind_ned_mps,
            sensor_noise=SensorNoise.zero() if quiet else SensorNoise(),
            tlog_path=f"{d}/f.tlog",
            truth_path=f"{d}/f.csv",
        )
        s = fly(fc)
        records = _read_records(f"{d}/f.tlog")
        truth = read_truth(f"{d}/f.csv")
    out: dict[str, Any] = {
        "seed": seed,
        "condition": condition,
        "draws": s.draws,
        "theta": s.theta,
        "filters": {},
    }
    tr_nom, segs = replay(records, nom_gain, record=True)
    # the nominal filter's variance: gPC analysis per segment, from rest (Eq. 55)
    nom_var = np.full((tr_nom.boot_s.size, 3), math.nan)
    row_of = {round(b * rate): i for i, b in enumerate(tr_nom.boot_s)}
    for sg in segs:
        ga = galerkin_analysis(design, K_nom, sg.du, sg.dy, rate)
        # track -> NED: exact for N-S segments (passes); in general the diagonal is rotated
        R2 = sg.R_ned_from_track**2
        for k, b in enumerate(sg.boot_s):
            nom_var[row_of[round(b * rate)]] = R2 @ ga.var_m2ps2[k]

    def pack(tr: FilterTrace, var: np.ndarray) -> dict[str, Any]:
        ks = np.round(tr.boot_s * rate).astype(int)  # the same steps in every flight
        sel = np.flatnonzero(tr.valid & (tr.age_s >= SETTLE_S) & (ks % tcfg.decimate == 0))
        e = tr.wind_ned_mps[sel] - truth_at(truth, tr.boot_s[sel])
        return {
            "k": [round(b * rate) for b in tr.boot_s[sel]],
            "err": e.round(5).tolist(),
            "var": var[sel].round(7).tolist(),
        }

    out["filters"]["nominal"] = pack(tr_nom, nom_var)
    for name, g in gains.items():
        tr, _ = replay(records, g)
        out["filters"][name] = pack(tr, tr.var_ned_m2ps2)
    return out


_SHARED: dict[str, Any] = {}  # gains and design for forked workers (GainFile does not pickle)


def _truth_job(args: tuple[int, str], shared: dict[str, Any] | None = None) -> dict[str, Any]:
    """One (seed, condition) flight; `shared` is the payload of a Dask task (else _SHARED)."""
    s, c = args
    sh = _SHARED if shared is None else shared
    gains = dict(sh["gains"][c])
    if s in sh["extra_seeds"]:
        gains.update(sh["extra"].get(c, {}))
    return truth_flight(s, c, sh["nom_gain"], sh["K_nom"], gains, sh["design"], sh["tcfg"])


def truth_flights(
    seeds: Sequence[int],
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains_by_condition: dict[str, dict[str, GainFile]],
    design: Any,
    tcfg: TruthCheckConfig,
    *,
    workers: int | None = None,
    progress: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    extra_gains: dict[str, dict[str, GainFile]] | None = None,
    extra_seeds: Sequence[int] = (),
    skip: frozenset[tuple[int, str]] = frozenset(),
    runner: DaskRunner | None = None,
) -> list[dict[str, Any]]:
    """Every (seed, condition) flight on a process pool, or on Dask workers with `runner`, the
    conditions in turn. `on_result` sees each flight as it completes; the list returned is in
    job order (conditions, then seeds), whoever ran the flights, so every summary of it is the
    same bit for bit. `extra_gains[condition]` are also run on the flights of `extra_seeds`
    (the design sweep, on a subset)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    payload = dict(
        nom_gain=nom_gain,
        K_nom=K_nom,
        gains=gains_by_condition,
        design=design,
        tcfg=tcfg,
        extra=extra_gains or {},
        extra_seeds=set(extra_seeds),
    )
    _SHARED.update(payload)
    jobs = [(s, c) for c in tcfg.conditions for s in seeds if (s, c) not in skip]
    order = {j: i for i, j in enumerate(jobs)}
    workers = workers or min(os.cpu_count() or 1, 8)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="truth flights", unit="flight")
    results: list[dict[str, Any]] = []
    try:
        if runner is not None:  # the gains and the design go to every worker once
            shared = runner.share(payload)
            ex = runner.executor()
            for fut in as_completed([ex.submit(_truth_job, j, shared) for j in jobs]):
                results.append(fut.result())
                if on_result:
                    on_result(results[-1])
                if bar is not None:
                    bar.update(1)
        elif workers <= 1:
            for j in jobs:
                results.append(_truth_job(j))
                if on_result:
                    on_result(results[-1])
                if bar is not None:
                    bar.update(1)
        else:
            ctx = multiprocessing.get_context("fork")  # workers inherit _SHARED
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                for fut in as_completed([pool.submit(_truth_job, j) for j in jobs]):
                    results.append(fut.result())
                    if on_result:
                        on_result(results[-1])
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    results.sort(key=lambda r: order[(r["seed"], r["condition"])])
    return results


def summarize_truth(results: Sequence[dict[str, Any]], min_fraction: float = 0.8) -> dict[str, Any]:
    """Reported sigma vs the actual spread of the error across flights, per condition and filter.

    spread: at each step k scored in >= min_fraction of the flights, the variance across flights
    of the error; averaged over those steps (sigma = its square root). reported: the mean, over
    the same flights and steps, of the variance the filter reports. bias: the mean error;
    hrms: the horizontal RMS error over all of them.
    """
    out: dict[str, Any] = {}
    for cond in dict.fromkeys(r["condition"] for r in results):
        rs = [r for r in results if r["condition"] == cond]
        per: dict[str, Any] = {}
        for name in dict.fromkeys(n for r in rs for n in r["filters"]):
            by_k: dict[int, list[tuple[list[float], list[float]]]] = {}
            have = [r for r in rs if name in r["filters"]]
            for r in have:
                f = r["filters"][name]
                for k, e, v in zip(f["k"], f["err"], f["var"]):
                    by_k.setdefault(k, []).append((e, v))
            need = max(2, math.ceil(min_fraction * len(have)))
            ks = [k for k, v in by_k.items() if len(v) >= need]
            if not ks:
                per[name] = {
                    "flights": len(have),
                    "steps": 0,
                    "reported_sigma_mps": [math.nan] * 3,
                    "spread_sigma_mps": [math.nan] * 3,
                    "bias_mps": [math.nan] * 3,
                    "hrms_mps": math.nan,
                }
                continue
            spread = np.mean([np.var(np.array([e for e, _ in by_k[k]]), axis=0, ddof=1) for k in ks], axis=0)
            E = np.array([e for k in ks for e, _ in by_k[k]])
            V = np.array([v for k in ks for _, v in by_k[k]], dtype=float)
            per[name] = {
                "flights": len(have),
                "steps": len(ks),
                "reported_sigma_mps": [float(x) for x in np.sqrt(np.nanmean(V, axis=0))],
                "spread_sigma_mps": [float(x) for x in np.sqrt(spread)],
                "bias_mps": [float(x) for x in E.mean(axis=0)],
                "hrms_mps": float(np.sqrt(np.mean(np.sum(E[:, :2] ** 2, axis=1)))),
            }
        out[cond] = {"flights": len(rs), "filters": per}
    return out


def summarize_paired(
    sampled: Sequence[dict[str, Any]], nominal: Sequence[dict[str, Any]], condition: str = "gusts+noise"
) -> dict[str, Any]:
    """The parametric part of the error under gusts: flight s with theta drawn and flight s with
    the nominal theta see the same gusts and noise (sitl spawns separate generators for theta,
    wind and sensors from the seed), so d = est(theta_s) - est(theta_nominal) is what theta alone
    does to the estimate. Per filter: sigma of d across flights at each step (RMS over steps; the
    quantity the reported variance claims to describe), the reported sigma on the same rows."""
    nom = {r["seed"]: r for r in nominal if r["condition"] == condition}
    pairs = [(r, nom[r["seed"]]) for r in sampled if r["condition"] == condition and r["seed"] in nom]
    out: dict[str, Any] = {"pairs": len(pairs), "filters": {}}
    if len(pairs) < 2:
        return out
    for name in pairs[0][1]["filters"]:
        by_k: dict[int, list[tuple[np.ndarray, list[float]]]] = {}
        for rs, rn in pairs:
            if name not in rs["filters"]:
                continue
            fs, fn = rs["filters"][name], rn["filters"][name]
            en = dict(zip(fn["k"], fn["err"]))
            for k, e, v in zip(fs["k"], fs["err"], fs["var"]):
                if k in en:
                    by_k.setdefault(k, []).append((np.subtract(e, en[k]), v))
        need = max(2, math.ceil(0.8 * len(pairs)))
        ks = [k for k, v in by_k.items() if len(v) >= need]
        if not ks:
            continue
        spread = np.mean([np.var(np.array([d for d, _ in by_k[k]]), axis=0, ddof=1) for k in ks], axis=0)
        D = np.array([d for k in ks for d, _ in by_k[k]])
        V = np.array([v for k in ks for _, v in by_k[k]], dtype=float)
        out["filters"][name] = {
            "steps": len(ks),
            "reported_sigma_mps": [float(x) for x in np.sqrt(np.nanmean(V, axis=0))],
            "theta_spread_sigma_mps": [float(x) for x in np.sqrt(spread)],
            "theta_mean_shift_mps": [float(x) for x in D.mean(axis=0)],
            "theta_rms_shift_mps": [float(x) for x in np.sqrt((D**2).mean(axis=0))],
        }
    return out


def truth_verdict(summary: dict[str, Any], gpc_name: str) -> str:
    """Plain words: does the gPC filter's smaller reported variance mean a smaller real spread?"""
    lines = []
    for cond, per in summary.items():
        n, g = per["filters"].get("nominal"), per["filters"].get(gpc_name)
        if not n or not g or not n["steps"] or not g["steps"]:
            continue
        rep = 100 * (1 - (g["reported_sigma_mps"][0] / n["reported_sigma_mps"][0]) ** 2)
        if n["spread_sigma_mps"][0] < 1e-9:  # every flight gives the same error
            lines.append(
                f"{cond} ({per['flights']} flights): the gPC filter reports {rep:.1f} % less w_N variance "
                f"than the study assigns the nominal filter, but the actual error is the same in every "
                f"flight for both filters (spread {n['spread_sigma_mps'][0]:.1e} and "
                f"{g['spread_sigma_mps'][0]:.1e} m/s, round-off): θ does not move the estimate at all."
            )
            continue
        act = 100 * (1 - (g["spread_sigma_mps"][0] / n["spread_sigma_mps"][0]) ** 2)
        acte = 100 * (1 - (g["spread_sigma_mps"][1] / n["spread_sigma_mps"][1]) ** 2)
        dh = g["hrms_mps"] - n["hrms_mps"]
        lines.append(
            f"{cond} ({per['flights']} flights): the gPC filter reports {rep:.1f} % less w_N variance than "
            f"the study assigns the nominal filter; the actual spread of the w_N error across flights is "
            f"{act:.1f} % {'smaller' if act > 0 else 'larger'} (w_E: {acte:.1f} %), and its horizontal "
            f"RMS error is {abs(dh):.3f} m/s {'higher' if dh > 0 else 'lower'} "
            f"({g['hrms_mps']:.3f} vs {n['hrms_mps']:.3f})."
        )
    return " ".join(lines)


def run_truth_check(
    n_flights: int,
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains: dict[str, GainFile],
    design: Any,
    tcfg: TruthCheckConfig,
    *,
    workers: int | None = None,
    progress: bool = False,
    runner: DaskRunner | None = None,
) -> dict[str, Any]:
    """The truth check with the given gPC gain(s) (the study's --truth-flights N)."""
    res = truth_flights(
        range(tcfg.seed0, tcfg.seed0 + n_flights),
        nom_gain,
        K_nom,
        dict.fromkeys(tcfg.conditions, gains),
        design,
        tcfg,
        workers=workers,
        progress=progress,
        runner=runner,
    )
    summary = summarize_truth(res)
    return {
        "description": TRUTH_DESCRIPTION.format(n=n_flights, d=tcfg.duration_s, L=tcfg.pass_length_m),
        "config": _clean(dataclasses.asdict(tcfg)),
        "conditions": summary,
        "verdict": truth_verdict(summary, next(iter(gains))),
    }


TRUTH_DESCRIPTION = (
    "{n} sitl flights per condition (`passes`, {d:g} s, {L:g} m straights; shorter than the study's "
    "flight because the machine is shared), the true θ drawn from Table 5 by each flight's seed (the "
    "same θ in both conditions), replayed through onboard with both filters. Error = estimate − the "
    "truth's low-passed wind on the rows ≥ 20 s into their segment. Spread σ: at each step, the standard "
    "deviation of the error across flights, RMS over steps. Reported σ: the square root of the mean "
    "variance the filter reports (gPC: its own; nominal: the gPC analysis of Eq. (55), the study's "
    "variance for it). With gusts and noise off, the spread is the parametric (θ) part alone."
)


# ------------------------------------------------------------------------ Dask distributed
@dataclass
class DaskRunner:
    """A Dask distributed client, and the LocalCluster it started (address "local")."""

    client: Any
    cluster: Any = None

    def executor(self) -> Executor:
        """A `concurrent.futures.Executor` on the cluster (what the Monte Carlo is given)."""
        return self.client.get_executor()  # type: ignore[no-any-return]

    def share(self, obj: Any) -> Any:
        """Send obj to every worker once; the returned future stands for it in task arguments."""
        return self.client.scatter([obj], broadcast=True, hash=False)[0]

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def connect_scheduler(
    address: str, workers: int | None = None, timeout_s: float = DASK_CONNECT_TIMEOUT_S
) -> DaskRunner:
    """Connect to a Dask scheduler at `address` ("tcp://host:8786"), or with "local" start a
    LocalCluster: `workers` processes (default 2), one thread each, no dashboard, bound to
    127.0.0.1. Dask is imported here only. An unreachable address is a ConfigError within
    about timeout_s."""
    try:
        from dask.distributed import Client, LocalCluster
        from distributed.comm import resolve_address
    except ImportError:
        raise ConfigError(
            "--scheduler needs Dask distributed (pip install 'windgpc[dask]')"
        ) from None
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # the connection retries log warnings; the error is one line
    try:
        if address == "local":
            cluster = LocalCluster(
                n_workers=workers or 2,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            return DaskRunner(Client(cluster, set_as_default=False), cluster)
        try:
            resolve_address(address)  # a malformed or unknown address fails here, before any Client
            client = Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as exc:  # ValueError (bad address), OSError (no such host, timeout), ...
            why = " ".join(str(exc).split()) or type(exc).__name__
            raise ConfigError(f"cannot reach the Dask scheduler at {address!r}: {why}") from None
        return DaskRunner(client)
    finally:
        quiet.setLevel(level)


# ------------------------------------------------------------------------ the study
@dataclass(frozen=True)
class StudyConfig:
    out_dir: str
    flight: str | None = None  # a .tlog / .ulg
    truth: str | None = None  # truth CSV of that flight (sitl), optional
    sitl: str | None = None  # a sitl scenario to fly instead
    seed: int = 1
    duration_s: float = 300.0
    pass_length_m: float = 1600.0  # sitl passes: 80 s straights (a long results segment)
    params: str = "sampled"  # sitl: the truth's theta (Table 5 draw) or nominal
    turbulence: str = "moderate"
    wind_ned_mps: tuple[float, float, float] = (3.0, -2.0, 0.0)
    samples: int = 1000
    uncertain: tuple[tuple[int, int], ...] | None = None  # None: the paper's 7,7 9,7 11,7
    uncertain_params: tuple[str, ...] | None = None  # Table 5 coefficients instead; ("all",): every one
    solver: str = "dense"  # the gPC synthesis' Riccati solver: dense | structured (blockwise only)
    order: int = 2
    formulation: str = "blockwise"  # the gPC filter of Figs. 5-8 and the truth check
    formulations: tuple[str, ...] = ("blockwise", "exact", "eps")  # Table 4 under each
    gain_nominal: str | None = None
    gain_gpc: str | None = None
    workers: int | None = None
    progress: bool = True
    truth_flights: int = 0
    truth_duration_s: float = 45.0
    n_trajectories: int = 40
    high_order: int | None = None  # the second gPC analysis' order (default min(order + 2, 4); 0: none)
    high_order_max_states: int = HIGH_ORDER_MAX_STATES  # ... lowered (or skipped) to stay within this
    scheduler: str | None = None  # Dask distributed address, or "local" (a LocalCluster); None: processes

    def validate(self) -> None:
        if (self.flight is None) == (self.sitl is None):
            raise ConfigError("give exactly one of --flight LOG or --sitl SCENARIO")
        if self.samples < 2:
            raise ConfigError(f"--samples must be >= 2, got {self.samples}")
        if self.formulation not in FORMULATION_LABELS:
            raise ConfigError(f"unknown formulation {self.formulation!r} ({', '.join(FORMULATION_LABELS)})")
        if not (isinstance(self.order, int) and 1 <= self.order <= 6):
            raise ConfigError(f"--order must be an integer 1..6, got {self.order!r}")
        if self.uncertain is not None and self.uncertain_params is not None:
            raise ConfigError("give at most one of --uncertain and --uncertain-params")
        if self.uncertain_params is not None and not self.uncertain_params:
            raise ConfigError("no uncertain coefficients given")
        if self.uncertain_params is not None and self.uncertain_params != ("all",):
            from offline_synth.airframe import COEFFICIENT_NAMES

            bad = [n for n in self.uncertain_params if n not in COEFFICIENT_NAMES]
            if bad:
                raise ConfigError(
                    f"unknown coefficient(s) {', '.join(bad)} (known: {', '.join(COEFFICIENT_NAMES)})"
                )
        from offline_synth.synth import SOLVERS

        if self.solver not in SOLVERS:
            raise ConfigError(f"unknown solver {self.solver!r} ({', '.join(SOLVERS)})")
        if self.solver == "structured" and self.formulation != "blockwise":
            raise ConfigError("--solver structured needs --formulation blockwise")
        if self.scheduler is not None and not self.scheduler.strip():
            raise ConfigError("--scheduler needs an address (tcp://HOST:PORT) or 'local'")
        if self.sitl is not None:
            from sitl.scenario import SCENARIOS

            if self.sitl not in SCENARIOS:
                raise ConfigError(f"unknown sitl scenario {self.sitl!r} ({', '.join(SCENARIOS)})")
            if not self.duration_s > 0:
                raise ConfigError(f"--duration must be > 0 s, got {self.duration_s:g}")
        if self.flight is not None and not os.path.isfile(self.flight):
            raise ConfigError(f"{self.flight}: no such flight log")
        if self.truth is not None and not os.path.isfile(self.truth):
            raise ConfigError(f"{self.truth}: no such truth file")
        for g in (self.gain_nominal, self.gain_gpc):
            if g is not None and not os.path.isfile(g):
                raise ConfigError(f"{g}: no such gain file")
        if self.truth_flights < 0:
            raise ConfigError(f"--truth-flights must be >= 0, got {self.truth_flights}")


@dataclass
class _Timer:
    t: dict[str, float] = field(default_factory=dict)

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        out = fn()
        self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0
        return out


def synth_config(cfg: StudyConfig, formulation: str, nominal: bool = False) -> Any:
    from offline_synth.synth import SynthConfig
    from offline_synth.uncertainty import PAPER_ENTRIES

    entries = cfg.uncertain if cfg.uncertain is not None else PAPER_ENTRIES
    if nominal:
        kind = "none"
    else:
        kind = "params" if cfg.uncertain_params is not None else "entries"
    return SynthConfig(
        uncertain_kind=kind,
        entries=tuple(entries),
        params=tuple(cfg.uncertain_params or ()) if kind == "params" else (),
        order=cfg.order,
        formulation=formulation,
        solver="dense" if nominal else cfg.solver,
    )


def high_order_for(cfg: StudyConfig, n_xi: int, n_a: int) -> int:
    """The order of the second gPC analysis: the requested one (default min(order + 2, 4)),
    lowered until its Galerkin system has <= high_order_max_states states (C(n_xi + p, p) n_a);
    0 (none) when that leaves no order above cfg.order (14 entries at p = 2: p = 3 is 10 200)."""
    p = cfg.high_order if cfg.high_order is not None else min(cfg.order + 2, 4)
    while p > cfg.order and math.comb(n_xi + p, p) * n_a > cfg.high_order_max_states:
        p -= 1
    return p if p > cfg.order or (cfg.high_order is not None and p == cfg.high_order) else 0


def _from_gain_file(af: Any, lin: Any, path: str) -> Any:
    """Re-derive a gain file's synthesis from its embedded configuration (the file holds only
    the discrete observer; the analysis needs the continuous K) and check it is the same gain."""
    from offline_synth.augment import AugmentConfig
    from offline_synth.synth import SynthConfig, synthesize_gain
    from onboard.errors import OnboardError
    from onboard.gain_file import read_gain_file

    try:
        g = read_gain_file(path)
    except OnboardError as exc:
        raise ConfigError(str(exc)) from None
    d = dict(g.extra.get("synth_config") or {})
    if not d:
        raise ConfigError(f"{path}: gain file has no synth_config (not made by offline_synth synth)")
    aug = d.pop("augment", {})
    d["entries"] = tuple(tuple(e) for e in d.get("entries", ()))
    d["params"] = tuple(d.get("params", ()))
    aug_kw: dict[str, Any] = dict(aug)
    aug_kw["state_output_weights"] = {
        int(k): float(v) for k, v in aug.get("state_output_weights", {}).items()
    }
    try:
        cfg = SynthConfig(**d, augment=AugmentConfig(**aug_kw))
    except TypeError as exc:
        raise ConfigError(f"{path}: unreadable synth_config ({exc})") from None
    out = synthesize_gain(af, cfg, lin)
    if out.gain.Phi.shape != g.Phi.shape or not np.allclose(out.gain.Phi, g.Phi, rtol=1e-6, atol=1e-9):
        raise ConfigError(
            f"{path}: re-synthesis from its synth_config gives a different gain (made by another version?)"
        )
    return out


def _fly(cfg: StudyConfig, out: Path) -> tuple[str, str, dict[str, Any]]:
    from sitl.scenario import FlightConfig, fly

    tlog, truth = out / "flight.tlog", out / "flight_truth.csv"
    s = fly(
        FlightConfig(
            scenario=cfg.sitl or "passes",
            seed=cfg.seed,
            duration_s=cfg.duration_s,
            pass_length_m=cfg.pass_length_m,
            params=cfg.params,
            turbulence=cfg.turbulence,
            wind_ned_mps=cfg.wind_ned_mps,
            tlog_path=str(tlog),
            truth_path=str(truth),
        )
    )
    return (
        str(tlog),
        str(truth),
        {
            "scenario": s.scenario,
            "seed": s.seed,
            "duration_s": s.duration_s,
            "params": cfg.params,
            "draws": s.draws,
            "turbulence": cfg.turbulence,
            "wind_ned_mps": list(cfg.wind_ned_mps),
            "wall_s": s.wall_s,
        },
    )


def _read_records(path: str) -> list[Any]:
    from onboard.errors import OnboardError
    from onboard.sources.tlog import read_tlog

    try:
        if path.lower().endswith(".ulg"):
            from onboard.sources.ulog import read_ulog

            return list(read_ulog(path))
        return list(read_tlog(path))
    except OnboardError as exc:
        raise ConfigError(str(exc)) from None


def run_study(cfg: StudyConfig) -> dict[str, Any]:
    """Run the whole study and write DIR/report.md, DIR/report.json and the figures."""
    cfg.validate()
    runner = connect_scheduler(cfg.scheduler, cfg.workers) if cfg.scheduler is not None else None
    try:
        return _run_study(cfg, runner)
    finally:
        if runner is not None:
            runner.close()


def _run_study(cfg: StudyConfig, runner: DaskRunner | None) -> dict[str, Any]:
    out = Path(cfg.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create {out}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK):
        raise ConfigError(f"{out} is not writable")
    from offline_synth.airframe import load_airframe
    from offline_synth.analysis import galerkin_analysis, monte_carlo_analysis
    from offline_synth.linearize import linearize
    from offline_synth.synth import synthesize_gain

    tm = _Timer()
    t_all = time.perf_counter()
    af = load_airframe(None)
    lin = linearize(af)
    if cfg.uncertain_params is not None:
        from offline_synth.uncertainty import all_uncertain_params

        if cfg.uncertain_params == ("all",):
            cfg = dataclasses.replace(cfg, uncertain_params=tuple(all_uncertain_params(lin)))
    # 1. syntheses
    if cfg.gain_nominal:
        nom = tm.run("synthesis_nominal", lambda: _from_gain_file(af, lin, cfg.gain_nominal or ""))
    else:
        nom = tm.run(
            "synthesis_nominal", lambda: synthesize_gain(af, synth_config(cfg, "blockwise", True), lin)
        )
    gpcs: dict[str, Any] = {}
    # the structured solver is blockwise only: Table 4 under exact / eps needs the dense route
    forms = (cfg.formulation,) if cfg.solver == "structured" else (cfg.formulation, *cfg.formulations)
    for form in dict.fromkeys(forms):
        if cfg.gain_gpc and form == cfg.formulation:
            gpcs[form] = tm.run("synthesis_gpc", lambda: _from_gain_file(af, lin, cfg.gain_gpc or ""))
        else:
            sc = synth_config(cfg, form)
            gpcs[form] = tm.run("synthesis_gpc", functools.partial(synthesize_gain, af, sc, lin))
    main = gpcs[cfg.formulation]
    design = main.design  # the uncertain model the nominal filter is analysed on
    rate = float(nom.gain.meta.rate_hz)
    # 2. the flight, through onboard's front end
    flight_meta: dict[str, Any] = {}
    truth_path = cfg.truth
    if cfg.sitl is not None:
        log, truth_path, flight_meta = tm.run("sitl_flight", lambda: _fly(cfg, out))
    else:
        log = cfg.flight or ""
        flight_meta = {"log": log}
    records = tm.run("decode", lambda: _read_records(log))
    truth = None
    if truth_path:
        from sitl.score import read_truth

        truth = read_truth(truth_path)
    tr_nom, segs = tm.run("replay_nominal", lambda: replay(records, nom.gain, record=True))
    tr_gpc, _ = tm.run("replay_gpc", lambda: replay(records, main.gain))
    seg = longest_segment(segs)
    ns = seg.north_south()
    comp = ["w_N", "w_E", "w_D"] if ns else ["w_x (along track)", "w_y (cross track)", "w_z (down)"]
    t_rel = seg.boot_s - seg.boot_s[0]
    # 3. Monte Carlo of the nominal filter (Eq. 55) and its gPC analysis
    K_nom = nom.result.K
    rng = np.random.default_rng(cfg.seed)
    mc = tm.run(
        "monte_carlo",
        lambda: monte_carlo_analysis(
            design, K_nom, seg.du, seg.dy, rate, cfg.samples, rng, workers=cfg.workers,
            progress=cfg.progress, executor=None if runner is None else runner.executor(),
        ),
    )  # fmt: skip
    ga = tm.run("gpc_analysis", lambda: galerkin_analysis(design, K_nom, seg.du, seg.dy, rate))
    # a higher order as well: with Gaussian xi the metrics are tail-dominated and the Hermite
    # expansion converges slowly (offline_synth.analysis), so p = 2 alone can sit 20 % off
    n_a = int(design.aug.A.shape[0])
    p_hi = high_order_for(cfg, design.model.n_xi, n_a)
    ga_hi = (
        tm.run(
            f"gpc_analysis_p{p_hi}",
            lambda: galerkin_analysis(design, K_nom, seg.du, seg.dy, rate, order=p_hi),
        )
        if p_hi
        else None
    )
    traj = mc_trajectories(design, K_nom, seg, rate, cfg.n_trajectories, np.random.default_rng([cfg.seed, 3]))
    mc_mean_ned = mc.mean_mps @ seg.R_ned_from_track.T
    ga_mean_ned = ga.mean_mps @ seg.R_ned_from_track.T
    nom_run_mean, _ = run_on_segment(nom.gain, seg)
    # 4. one run of each gPC filter
    runs = {
        f: tm.run(f"gpc_run_{f}", functools.partial(run_on_segment, o.gain, seg)) for f, o in gpcs.items()
    }
    m_mc, m_ga = var_metrics(mc.var_m2ps2), var_metrics(ga.var_m2ps2)
    m_hi = var_metrics(ga_hi.var_m2ps2) if ga_hi is not None else None
    stderr_fn = getattr(mc, "metrics_stderr", None)
    mc_stderr = stderr_fn() if callable(stderr_fn) else None
    table4: dict[str, Any] = {}
    for f, (_, var_f) in runs.items():
        m_f = var_metrics(var_f)
        table4[f] = {
            "label": FORMULATION_LABELS[f],
            "gamma": float(gpcs[f].result.gamma),
            "gain_norm": float(np.linalg.norm(gpcs[f].result.K, 2)),
            "nominal": m_mc,
            "gpc": m_f,
            "pct_reduction": pct_reduction(m_mc, m_f),
        }
    # 5. mean-wind error against the truth
    errors: dict[str, Any] = {}
    seg_truth = None
    if truth is not None:
        seg_truth = {"lowpass": truth_at(truth, seg.boot_s), "total": truth_at(truth, seg.boot_s, "total")}
        sel = t_rel >= SETTLE_S
        ref = seg_truth["lowpass"][sel]

        def seg_rms(m: np.ndarray) -> list[float]:
            return (
                [float(x) for x in np.sqrt(((m[sel] - ref) ** 2).mean(axis=0))]
                if sel.any()
                else [math.nan] * 3
            )

        errors = {
            "whole_flight": {
                "nominal": trace_error(tr_nom, truth),
                cfg.formulation: trace_error(tr_gpc, truth),
            },
            "segment": {
                "nominal_run": seg_rms(nom_run_mean),
                "nominal_mc_mean": seg_rms(mc_mean_ned),
                **{f: seg_rms(r[0]) for f, r in runs.items()},
            },
        }
    report: dict[str, Any] = {
        "format": "windgpc-study/1",
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, "
        f"python {platform.python_version()}",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "flight": flight_meta,
        "uncertain": list(design.model.labels),
        "uncertain_kind": design.model.kind,
        "executor": (
            "serial" if runner is None and cfg.workers == 1 else
            "process pool" if runner is None else
            f"dask {cfg.scheduler} ({runner.n_workers} workers)"
        ),
        "segment": {
            "index": seg.index,
            "start_boot_s": float(seg.boot_s[0]),
            "duration_s": seg.duration_s,
            "steps": int(seg.boot_s.size),
            "heading_deg": seg.heading_deg,
            "north_south": ns,
            "segments_in_flight": len(segs),
        },
        "components": comp,
        "synthesis": {
            "nominal": {
                "gamma": float(nom.result.gamma),
                "gain_norm": float(np.linalg.norm(nom.result.K, 2)),
            },
            **{
                f: {
                    "gamma": float(o.result.gamma),
                    "gain_norm": float(np.linalg.norm(o.result.K, 2)),
                    "states": int(o.design.problem.n_states),
                }
                for f, o in gpcs.items()
            },
        },
        "crosscheck": {
            "monte_carlo": m_mc,
            "gpc_analysis": m_ga,
            "rel_diff_pct": rel_diff_pct(m_mc, m_ga),
            "monte_carlo_stderr": mc_stderr,
            "order": cfg.order,
            "gpc_analysis_states": math.comb(design.model.n_xi + cfg.order, cfg.order) * n_a,
            "high_order": p_hi or None,
            "high_order_states": math.comb(design.model.n_xi + p_hi, p_hi) * n_a if p_hi else None,
            "gpc_analysis_high_order": m_hi,
            "rel_diff_high_order_pct": rel_diff_pct(m_mc, m_hi) if m_hi is not None else None,
            "samples": mc.n_samples,
            "unstable": mc.n_unstable,
            "unstable_fraction": mc.unstable_fraction,
            "mean_max_abs_diff_mps": float(np.max(np.abs(mc.mean_mps - ga.mean_mps))),
        },
        "table4": table4,
        "paper_table4": PAPER_TABLE4,
        "mean_wind_error": errors,
        "timing_s": {},
        "figures": [],
        "truth_check": None,
    }
    # figures
    from offline_synth import figures

    fig_data = figures.StudyFigureData(
        t_s=t_rel,
        components=comp,
        trajectories=traj,
        mc_mean=mc_mean_ned,
        mc_var=mc.var_m2ps2,
        ga_mean=ga_mean_ned,
        ga_var=ga.var_m2ps2,
        gpc_mean=runs[cfg.formulation][0],
        gpc_var=runs[cfg.formulation][1],
        gpc_label=f"gPC H∞ ({cfg.formulation})",
        other_var={f: r[1] for f, r in runs.items() if f != cfg.formulation},
        truth_lowpass=None if seg_truth is None else seg_truth["lowpass"],
        truth_total=None if seg_truth is None else seg_truth["total"],
    )
    report["figures"] = tm.run("figures", lambda: figures.write_study_figures(fig_data, out))
    if cfg.truth_flights:
        tc = tm.run(
            "truth_check",
            lambda: run_truth_check(
                cfg.truth_flights,
                nom.gain,
                K_nom,
                {cfg.formulation: main.gain},
                design,
                TruthCheckConfig(duration_s=cfg.truth_duration_s, seed0=1000 + cfg.seed),
                workers=cfg.workers,
                progress=cfg.progress,
                runner=runner,
            ),
        )
        report["truth_check"] = tc
    report["timing_s"] = {
        **{k: round(v, 3) for k, v in tm.t.items()},
        "total": round(time.perf_counter() - t_all, 3),
    }
    (out / "report.json").write_text(json.dumps(_clean(report), indent=2, allow_nan=False) + "\n")
    (out / "report.md").write_text(report_markdown(report))
    return report


def _clean(x: Any) -> Any:
    """JSON-safe: non-finite floats become None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# ------------------------------------------------------------------------ report.md
def _f(x: float | None, nd: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    if abs(x) < ZERO_VAR_M2PS2:
        return "0"
    return f"{x:.{nd}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{nd}f}"


def table4_markdown(t: dict[str, Any], comp: Sequence[str]) -> str:
    lines = [
        "| Filter | Component | Max | % Δ | RMS | % Δ | Avg | % Δ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for who, name in (("nominal", "H∞ nom (MC)"), ("gpc", "H∞ gPC (reported)")):
        for i, c in enumerate(comp):
            cells = []
            for m in METRICS:
                cells.append(_f(t[who][m][i]))
                p = t["pct_reduction"][m][i]
                cells.append(
                    "—" if who == "nominal" else ("n/a" if p is None or not math.isfinite(p) else f"{p:.1f}")
                )
            lines.append(f"| {name if i == 0 else ''} | {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def truth_check_markdown(tc: dict[str, Any]) -> str:
    lines = [
        "| Condition | Filter | Flights | Reported σ (N, E, D) m/s | Actual error spread σ (N, E, D) m/s "
        "| Mean error (bias) (N, E, D) m/s | Horizontal RMS error m/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for cond, per in tc["conditions"].items():
        for name, r in per["filters"].items():

            def trio(v: Sequence[float | None]) -> str:
                return ", ".join(_f(x, 3) for x in v)

            lines.append(
                f"| {cond} | {name} | {per['flights']} | {trio(r['reported_sigma_mps'])} | "
                f"{trio(r['spread_sigma_mps'])} | {trio(r['bias_mps'])} | {_f(r['hrms_mps'], 3)} |"
            )
    return "\n".join(lines)


def report_markdown(r: dict[str, Any]) -> str:
    comp = r["components"]
    cc = r["crosscheck"]
    s = r["segment"]
    out = [
        "# Wind-estimate variance study: nominal vs gPC H∞ (paper Table 4, Figs. 3, 5-8)",
        "",
        f"Created {r['created_utc']} on {r['machine']}.",
        f"Flight: {json.dumps(r['flight'])}. "
        + (
            "Uncertain Table 5 coefficients (correlated A and B entries)"
            if r.get("uncertain_kind") == "params"
            else "Uncertain A entries"
        )
        + f" ({len(r['uncertain'])}): {', '.join(r['uncertain'])}; "
        f"order p = {r['config']['order']}; gPC synthesis solver `{r['config'].get('solver', 'dense')}`; "
        f"gPC filter of the figures: `{r['config']['formulation']}`; "
        f"Monte Carlo on: {r.get('executor', '?')}.",
        f"Results segment (the longest valid straight, as the paper's Fig. 4 segment): #{s['index']} of "
        f"{s['segments_in_flight']}, {s['duration_s']:.1f} s ({s['steps']} steps), heading "
        f"{s['heading_deg']:.1f}°"
        + (
            " (north-south: track-frame variances are those of w_N, w_E, w_D)."
            if s["north_south"]
            else " (not north-south: track-frame components)."
        ),
        "Inputs: the perturbations (Δu, Δy) onboard's front end (onboard.estimator) fed its filter step on "
        "that segment; every filter below starts from rest at the segment start.",
        "",
        "## gPC analysis vs Monte Carlo of the nominal filter (cross-check)",
        "",
        f"Monte Carlo: {cc['samples']} draws of ξ, {cc['unstable']} unstable (A(ξ) − K C not Hurwitz, "
        f"{100 * cc['unstable_fraction']:.2f} %) left out of the statistics; gPC analysis: one run of the "
        f"order-{r['config']['order']} Galerkin system. Largest difference of the means: "
        f"{_f(cc['mean_max_abs_diff_mps'])} m/s.",
        "",
        f"| Component | Metric | Monte Carlo | MC std. error | gPC analysis p = {r['config']['order']} | Δ % "
        f"| gPC analysis p = {cc['high_order'] or '— (too large)'} | Δ % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    se = cc.get("monte_carlo_stderr") or {}
    for i, c in enumerate(comp):
        for m in METRICS:
            out.append(
                f"| {c} | {m} | {_f(cc['monte_carlo'][m][i])} | {_f(se[m][i]) if se else '—'} "
                f"| {_f(cc['gpc_analysis'][m][i])} | {_f(cc['rel_diff_pct'][m][i], 2)} "
                f"| {_f(cc['gpc_analysis_high_order'][m][i]) if cc['gpc_analysis_high_order'] else '—'} "
                f"| {_f(cc['rel_diff_high_order_pct'][m][i], 2) if cc['rel_diff_high_order_pct'] else '—'} |"
            )
    worst = max(
        (abs(x) for m in METRICS for x in cc["rel_diff_pct"][m] if x is not None and math.isfinite(x)),
        default=math.nan,
    )
    worst_hi = max(
        (
            abs(x)
            for m in METRICS
            for x in (cc["rel_diff_high_order_pct"] or {}).get(m, [])
            if x is not None and math.isfinite(x)
        ),
        default=math.nan,
    )
    verdict = "within" if worst <= 5 else "NOT within"
    out += [
        "",
        f"Worst disagreement at p = {r['config']['order']}: {worst:.2f} % ({verdict} the 5 % target), at "
        + (f"p = {cc['high_order']}: {worst_hi:.2f} %" if cc["high_order"] else
         f"no higher order (its Galerkin system would exceed {r['config']['high_order_max_states']} states)")
        + " (components with no parametric variance, shown 0, "
        "excluded). With Gaussian ξ the metrics are dominated by draws near the stability boundary of "
        "A(ξ) − K C: the Monte Carlo's own standard error is several % and the Hermite expansion "
        "converges slowly (see offline_synth/analysis.py).",
        "",
    ]
    out += [
        "## Table 4: variance of the wind estimates (m²/s²), % reduction from the nominal filter",
        "",
        "The nominal row is the Monte Carlo variance of the nominal filter over ξ (Eq. 55); the gPC row is "
        "the variance the gPC filter reports for itself in one run (Eq. 31). Paper (its flight): w_N avg "
        "0.374 → 0.282, −24.5 %; max −11.9 %, RMS −23.2 %. A component shown 0 with % Δ n/a has no "
        "parametric variance at all: the uncertain entries do not reach it (the longitudinal entries "
        "7,7 9,7 11,7 do not move the cross-track wind of a linear model whose lateral and longitudinal "
        "parts decouple; the paper's w_E variance is the along-track one seen through a heading off "
        "north).",
        "",
    ]
    if r["config"].get("solver") == "structured":
        out += [
            "Only `blockwise` here: the structured Riccati solver (the route that reaches thousands of "
            "states) is blockwise only; `exact` and `eps` need the dense route.",
            "",
        ]
    for f, t in r["table4"].items():
        out += [
            f"### `{f}`: {t['label']}",
            "",
            f"γ = {t['gamma']:.4g}, ‖K‖ = {t['gain_norm']:.4g} (nominal: γ = "
            f"{r['synthesis']['nominal']['gamma']:.4g}, ‖K‖ = {r['synthesis']['nominal']['gain_norm']:.4g}).",
            "",
            table4_markdown(t, comp),
            "",
        ]
    e = r["mean_wind_error"]
    if e:
        out += [
            "## Mean-wind RMS error against the truth (low-passed wind, rows ≥ 20 s into their segment)",
            "",
            "| Where | Filter | RMS error N, E, D (m/s) | Horizontal RMS (m/s) | Bias N, E, D (m/s) |",
            "|---|---|---|---|---|",
        ]
        for name, x in e["whole_flight"].items():
            out.append(
                f"| whole flight (onboard replay) | {name} | {', '.join(_f(v, 3) for v in x['rms_ned_mps'])} "
                f"| {_f(x['hrms_mps'], 3)} | {', '.join(_f(v, 3) for v in x['bias_ned_mps'])} |"
            )
        for name, v in e["segment"].items():
            out.append(f"| results segment (from rest) | {name} | {', '.join(_f(a, 3) for a in v)} | — | — |")
        out.append("")
    else:
        out += [
            "## Mean-wind error",
            "",
            "No truth for this flight (give --truth FILE with a sitl truth CSV).",
            "",
        ]
    if r.get("truth_check"):
        tc = r["truth_check"]
        out += [
            "## Truth check: reported variance vs the actual spread of the error across θ draws",
            "",
            tc.get("description", ""),
            "",
            truth_check_markdown(tc),
            "",
            tc.get("verdict", ""),
            "",
        ]
    out += ["## Figures", ""]
    for fig in r["figures"]:
        out.append(f"- `{fig['file']}`: {fig['caption']}")
    out += ["", "## Timing (s, wall clock on a shared machine)", "", "| Step | s |", "|---|---|"] + [
        f"| {k} | {v:.2f} |" for k, v in r["timing_s"].items()
    ]
    ratio = r["timing_s"].get("monte_carlo", math.nan) / max(
        r["timing_s"].get("gpc_analysis", math.nan), 1e-9
    )
    out += ["", f"Monte Carlo / gPC analysis time: {ratio:.1f}x.", ""]
    return "\n".join(out)


__all__ = [
    "FORMULATION_LABELS",
    "FilterTrace",
    "SegmentData",
    "StudyConfig",
    "WindGpcSynthError",
    "longest_segment",
    "replay",
    "run_on_segment",
    "run_study",
    "trace_error",
    "truth_at",
    "var_metrics",
]
