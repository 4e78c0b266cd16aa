"""The truth check: does the smaller variance the gPC filter reports mean a smaller real error?

sitl `passes` flights with the true theta drawn from Table 5 (the seed draws theta, so flight i
has the same theta in every condition: a paired comparison), each replayed through onboard with
the nominal filter and the gPC filter(s); on the rows >= SETTLE_S into their segment, the error
against the truth's low-passed wind and the variances each filter reports: the parametric one
(gPC, Eq. 31; the nominal filter's from Eq. 55) and, where the runtime's rows carry it, the total
error variance (issue #14: noise-driven + parametric, the diagonal of ``cov_total_ned``).
`summarize_truth` sets both beside the actual error: its spread across flights and its RMS.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.gain_file import GainFile
from onboard.records import Received
from study.executors import DaskRunner, run_jobs
from study.metrics import SETTLE_S, total_variance, truth_at
from study.report import json_safe
from study.segments import FilterTrace, SegmentData, read_records, replay

if TYPE_CHECKING:
    from offline_synth.synth import Design

CONDITIONS = ("no gusts, no noise", "gusts+noise")  # in the order they are flown
Flight = dict[str, Any]  # one flight's result: seed, condition, draws, theta, filters

TRUTH_DESCRIPTION = (
    "{n} sitl flights per condition (`passes`, {d:g} s, {L:g} m straights; shorter than the study's "
    "flight because the machine is shared), the true θ drawn from Table 5 by each flight's seed (the "
    "same θ in both conditions), replayed through onboard with both filters. Error = estimate − the "
    "truth's low-passed wind on the rows ≥ 20 s into their segment. Spread σ: at each step, the standard "
    "deviation of the error across flights, RMS over steps. RMS error: the root mean square of the error "
    "over every scored row of every flight. Parametric σ: the square root of the mean variance the "
    "filter reports for θ (gPC: its own; nominal: the gPC analysis of Eq. (55), the study's variance "
    "for it). Total σ: the square root of the mean total error variance the runtime reports on the same "
    "rows (noise-driven + parametric, issue #14; n/a where the rows carry none), and ±2σ: the fraction "
    "of those rows, pooled over N, E, D, with |error| ≤ 2 total σ. With gusts and noise off, the spread "
    "is the parametric (θ) part alone."
)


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


def _fly_truth(
    seed: int, condition: str, tcfg: TruthCheckConfig
) -> tuple[Any, list[Received], dict[str, np.ndarray]]:
    """One sitl flight of the check: (its summary, its records, its truth)."""
    import tempfile

    from sitl.scenario import FlightConfig, fly
    from sitl.score import read_truth
    from sitl.sensors import SensorNoise

    quiet = condition != "gusts+noise"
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
        return s, read_records(f"{d}/f.tlog"), read_truth(f"{d}/f.csv")


def _nominal_variance(
    tr: FilterTrace, segs: Sequence[SegmentData], design: Design, K_nom: np.ndarray, rate: float
) -> np.ndarray:
    """The nominal filter's variance on every row: the gPC analysis of Eq. (55) per segment,
    from rest (the study's variance for it); NaN outside the segments."""
    from offline_synth.analysis import galerkin_analysis

    nom_var = np.full((tr.boot_s.size, 3), math.nan)
    row_of = {round(b * rate): i for i, b in enumerate(tr.boot_s)}
    for sg in segs:
        ga = galerkin_analysis(design, K_nom, sg.du, sg.dy, rate)
        # track -> NED: exact for N-S segments (passes); in general the diagonal is rotated
        R2 = sg.R_ned_from_track**2
        for k, b in enumerate(sg.boot_s):
            nom_var[row_of[round(b * rate)]] = R2 @ ga.var_m2ps2[k]
    return nom_var


def _scored(
    tr: FilterTrace, var: np.ndarray, truth: dict[str, np.ndarray], rate: float, decimate: int
) -> dict[str, list[Any]]:
    """Step index k, error against the low-passed truth (NED), reported parametric variance and
    the runtime's total variance (None where absent) on the rows >= SETTLE_S into their
    segment, every `decimate`-th step (the same steps in every flight)."""
    ks = np.round(tr.boot_s * rate).astype(int)
    sel = np.flatnonzero(tr.valid & (tr.age_s >= SETTLE_S) & (ks % decimate == 0))
    e = tr.wind_ned_mps[sel] - truth_at(truth, tr.boot_s[sel])
    vt = total_variance(tr)[sel]
    return {
        "k": [round(b * rate) for b in tr.boot_s[sel]],
        "err": e.round(5).tolist(),
        "var": var[sel].round(7).tolist(),
        "var_total": [[None if not math.isfinite(x) else round(x, 7) for x in r] for r in vt.tolist()],
    }


def truth_flight(
    seed: int,
    condition: str,
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains: dict[str, GainFile],
    design: Design,
    tcfg: TruthCheckConfig,
) -> Flight:
    """Fly one sitl flight, replay it through onboard with the nominal filter and each gain,
    and return, on the rows >= SETTLE_S into their segment (every `decimate`-th), the step index
    k (boot time * rate), the error against the truth's low-passed wind (NED) and the variance
    each filter reports: the gPC filters their own (onboard), the nominal filter the gPC
    analysis of Eq. (55) on each segment from rest (the study's variance for it)."""
    rate = float(nom_gain.meta.rate_hz)
    s, records, truth = _fly_truth(seed, condition, tcfg)
    out: Flight = {"seed": seed, "condition": condition, "draws": s.draws, "theta": s.theta, "filters": {}}
    tr_nom, segs = replay(records, nom_gain, record=True)
    nom_var = _nominal_variance(tr_nom, segs, design, K_nom, rate)
    out["filters"]["nominal"] = _scored(tr_nom, nom_var, truth, rate, tcfg.decimate)
    for name, g in gains.items():
        tr, _ = replay(records, g)
        out["filters"][name] = _scored(tr, tr.var_ned_m2ps2, truth, rate, tcfg.decimate)
    return out


def _truth_job(job: tuple[int, str], sh: dict[str, Any]) -> Flight:
    """One (seed, condition) flight with the shared gains and design (executors.run_jobs)."""
    s, c = job
    gains = dict(sh["gains"][c])
    if s in sh["extra_seeds"]:
        gains.update(sh["extra"].get(c, {}))
    return truth_flight(s, c, sh["nom_gain"], sh["K_nom"], gains, sh["design"], sh["tcfg"])


def truth_flights(
    seeds: Sequence[int],
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains_by_condition: dict[str, dict[str, GainFile]],
    design: Design,
    tcfg: TruthCheckConfig,
    *,
    workers: int | None = None,
    progress: bool = False,
    on_result: Callable[[Flight], None] | None = None,
    extra_gains: dict[str, dict[str, GainFile]] | None = None,
    extra_seeds: Sequence[int] = (),
    skip: frozenset[tuple[int, str]] = frozenset(),
    runner: DaskRunner | None = None,
) -> list[Flight]:
    """Every (seed, condition) flight on a process pool, or on Dask workers with `runner`, the
    conditions in turn. `on_result` sees each flight as it completes; the list returned is in
    job order (conditions, then seeds), whoever ran the flights, so every summary of it is the
    same bit for bit. `extra_gains[condition]` are also run on the flights of `extra_seeds`
    (the design sweep, on a subset)."""
    shared = dict(nom_gain=nom_gain, K_nom=K_nom, gains=gains_by_condition, design=design, tcfg=tcfg,
                  extra=extra_gains or {}, extra_seeds=set(extra_seeds))  # fmt: skip
    jobs = [(s, c) for c in tcfg.conditions for s in seeds if (s, c) not in skip]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="truth flights", unit="flight")

    def done(r: Flight) -> None:
        if on_result:
            on_result(r)
        if bar is not None:
            bar.update(1)

    try:
        return run_jobs(_truth_job, jobs, shared, workers=workers, runner=runner, on_result=done)
    finally:
        if bar is not None:
            bar.close()


def _total_sigma(E: np.ndarray, VT: np.ndarray) -> dict[str, Any]:
    """Total σ per component (sqrt of the mean total variance over the rows that have one) and
    the pooled ±2σ coverage of those rows; NaN (n/a) when no row has a total variance."""
    ok = np.isfinite(VT) & (VT > 0)
    n = ok.sum(axis=0)
    mean_v = np.where(n > 0, np.where(ok, VT, 0.0).sum(axis=0) / np.maximum(n, 1), math.nan)
    hits = (np.abs(E) <= 2.0 * np.sqrt(np.where(ok, VT, 0.0))) & ok
    return {
        "total_sigma_mps": [float(x) for x in np.sqrt(mean_v)],
        "total_coverage_2sigma": float(hits.sum() / n.sum()) if n.sum() else math.nan,
        "total_rows": int(n.max(initial=0)),
    }


def _filter_summary(have: Sequence[Flight], name: str, min_fraction: float) -> dict[str, Any]:
    """summarize_truth for one filter over the flights `have` that ran it."""
    by_k: dict[int, list[tuple[list[float], list[float], list[float | None]]]] = {}
    for r in have:
        f = r["filters"][name]
        vts = f.get("var_total") or [[None] * 3] * len(f["k"])  # a flight scored before issue #14
        for k, e, v, vt in zip(f["k"], f["err"], f["var"], vts):
            by_k.setdefault(k, []).append((e, v, vt))
    need = max(2, math.ceil(min_fraction * len(have)))
    ks = [k for k, v in by_k.items() if len(v) >= need]
    if not ks:
        return {
            "flights": len(have),
            "steps": 0,
            "reported_sigma_mps": [math.nan] * 3,
            "spread_sigma_mps": [math.nan] * 3,
            "bias_mps": [math.nan] * 3,
            "hrms_mps": math.nan,
            "rms_error_mps": [math.nan] * 3,
            "total_sigma_mps": [math.nan] * 3,
            "total_coverage_2sigma": math.nan,
            "total_rows": 0,
        }
    spread = np.mean([np.var(np.array([x[0] for x in by_k[k]]), axis=0, ddof=1) for k in ks], axis=0)
    E = np.array([x[0] for k in ks for x in by_k[k]], dtype=float)
    V = np.array([x[1] for k in ks for x in by_k[k]], dtype=float)
    VT = np.array([[math.nan if c is None else c for c in x[2]] for k in ks for x in by_k[k]], dtype=float)
    return {
        "flights": len(have),
        "steps": len(ks),
        "reported_sigma_mps": [float(x) for x in np.sqrt(np.nanmean(V, axis=0))],
        "spread_sigma_mps": [float(x) for x in np.sqrt(spread)],
        "bias_mps": [float(x) for x in E.mean(axis=0)],
        "hrms_mps": float(np.sqrt(np.mean(np.sum(E[:, :2] ** 2, axis=1)))),
        "rms_error_mps": [float(x) for x in np.sqrt(np.mean(E**2, axis=0))],
        **_total_sigma(E, VT),
    }


def summarize_truth(results: Sequence[Flight], min_fraction: float = 0.8) -> dict[str, Any]:
    """Reported sigma vs the actual spread of the error across flights, per condition and filter.

    spread: at each step k scored in >= min_fraction of the flights, the variance across flights
    of the error; averaged over those steps (sigma = its square root). reported: the mean, over
    the same flights and steps, of the (parametric) variance the filter reports. total: the same
    of the runtime's total error variance (issue #14; NaN, n/a, where the rows carry none), and
    the fraction of those rows, pooled over N, E, D, with |error| <= 2 total sigma. bias: the
    mean error; rms_error: the RMS error per component; hrms: the horizontal RMS error over all.
    """
    out: dict[str, Any] = {}
    for cond in dict.fromkeys(r["condition"] for r in results):
        rs = [r for r in results if r["condition"] == cond]
        per = {
            name: _filter_summary([r for r in rs if name in r["filters"]], name, min_fraction)
            for name in dict.fromkeys(n for r in rs for n in r["filters"])
        }
        out[cond] = {"flights": len(rs), "filters": per}
    return out


def _paired_filter(pairs: Sequence[tuple[Flight, Flight]], name: str) -> dict[str, Any] | None:
    """summarize_paired for one filter; None when no step is shared by enough pairs."""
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
        return None
    spread = np.mean([np.var(np.array([d for d, _ in by_k[k]]), axis=0, ddof=1) for k in ks], axis=0)
    D = np.array([d for k in ks for d, _ in by_k[k]])
    V = np.array([v for k in ks for _, v in by_k[k]], dtype=float)
    return {
        "steps": len(ks),
        "reported_sigma_mps": [float(x) for x in np.sqrt(np.nanmean(V, axis=0))],
        "theta_spread_sigma_mps": [float(x) for x in np.sqrt(spread)],
        "theta_mean_shift_mps": [float(x) for x in D.mean(axis=0)],
        "theta_rms_shift_mps": [float(x) for x in np.sqrt((D**2).mean(axis=0))],
    }


def summarize_paired(
    sampled: Sequence[Flight], nominal: Sequence[Flight], condition: str = "gusts+noise"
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
        per = _paired_filter(pairs, name)
        if per is not None:
            out["filters"][name] = per
    return out


def _pct_less(a: float, b: float) -> float:
    """100 (1 − (a/b)²): how much less variance a σ of a means than one of b; NaN if b is 0."""
    return 100 * (1 - (a / b) ** 2) if b > 0 else math.nan


def _total_words(g: dict[str, Any]) -> str:
    """The gPC filter's total σ beside its actual error (issue #14 item 5), or '' when n/a."""
    ts, cov = g.get("total_sigma_mps"), g.get("total_coverage_2sigma")
    if not ts or ts[0] is None or not math.isfinite(ts[0]) or cov is None or not math.isfinite(cov):
        return ""
    rms = g.get("rms_error_mps") or [math.nan] * 3
    return (f" The gPC rows' total σ (noise-driven + parametric) is {ts[0]:.3f}, {ts[1]:.3f}, "
            f"{ts[2]:.3f} m/s (N, E, D) against an RMS error of {rms[0]:.3f}, {rms[1]:.3f}, "
            f"{rms[2]:.3f} m/s; "
            f"{100 * cov:.1f} % of their components lie within ±2 total σ.")  # fmt: skip


def truth_verdict(summary: dict[str, Any], gpc_name: str) -> str:
    """Plain words: does the gPC filter's smaller reported variance mean a smaller real spread?
    And (issue #14 item 5) how its total σ compares with its actual error."""
    lines = []
    for cond, per in summary.items():
        n, g = per["filters"].get("nominal"), per["filters"].get(gpc_name)
        if not n or not g or not n["steps"] or not g["steps"]:
            continue
        rep = _pct_less(g["reported_sigma_mps"][0], n["reported_sigma_mps"][0])
        rep_text = (f"reports {rep:.1f} % less w_N variance than" if math.isfinite(rep) else
                    "reports a w_N parametric variance of "
                    f"{g['reported_sigma_mps'][0] ** 2:.1e} m²/s², the study assigning 0 to")  # fmt: skip
        if n["spread_sigma_mps"][0] < 1e-9:  # every flight gives the same error
            lines.append(
                f"{cond} ({per['flights']} flights): the gPC filter {rep_text} "
                f"the nominal filter, but the actual error is the same in every "
                f"flight for both filters (spread {n['spread_sigma_mps'][0]:.1e} and "
                f"{g['spread_sigma_mps'][0]:.1e} m/s, round-off): θ does not move the estimate at all."
                + _total_words(g)
            )
            continue
        act = _pct_less(g["spread_sigma_mps"][0], n["spread_sigma_mps"][0])
        acte = _pct_less(g["spread_sigma_mps"][1], n["spread_sigma_mps"][1])
        dh = g["hrms_mps"] - n["hrms_mps"]
        lines.append(
            f"{cond} ({per['flights']} flights): the gPC filter {rep_text} "
            f"the nominal filter; the actual spread of the w_N error across flights is "
            f"{act:.1f} % {'smaller' if act > 0 else 'larger'} (w_E: {acte:.1f} %), and its horizontal "
            f"RMS error is {abs(dh):.3f} m/s {'higher' if dh > 0 else 'lower'} "
            f"({g['hrms_mps']:.3f} vs {n['hrms_mps']:.3f})." + _total_words(g)
        )
    return " ".join(lines)


def run_truth_check(
    n_flights: int,
    nom_gain: GainFile,
    K_nom: np.ndarray,
    gains: dict[str, GainFile],
    design: Design,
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
        "config": json_safe(dataclasses.asdict(tcfg)),
        "conditions": summary,
        "verdict": truth_verdict(summary, next(iter(gains))),
    }
