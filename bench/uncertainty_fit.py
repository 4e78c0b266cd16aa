#!/usr/bin/env python3
"""Fit the total covariance's empirical terms of a gain on training flights (issue #15, from #14).

The total covariance of a row (onboard/error_cov.py) is the error model's noise-driven part, its
transient inflated by K = diag(κ_h, κ_h, κ_v), plus the model-error floor
Σ_floor = diag(a_h² + b_h² σ_w², a_h² + b_h² σ_w², a_v² + b_v² σ_w²), plus the gPC's parametric
part. The six empirical terms were fitted on the MTD; this tool fits them for a gain on flights
of ITS aircraft, with seeds the calibration bench does not fly (the bench: --seed-base 1000;
here 900 by default, and a range reaching 1000-1099 is refused).

How. The flights are bench/calibration.py's (the same FlightSpec, winds, cache and executors:
a flight already in --out is not flown again). Each is replayed three times with the
convergence gate off and the terms set by a config file ([estimator] keys, which win over the
gain's own):

    R0: a = b = 0, κ = 0      → Σ0 = S + P             (steady noise-driven + parametric)
    R1: a = b = 0, κ = 1      → Σ1 − Σ0 = T             (the transient, track-frame blocks)
    R2: a = 0, b = 1, κ = 0   → diag(Σ2 − Σ0) = σ_w²    (the held turbulence estimate)

The wind estimate does not depend on the terms (the three replays' winds are checked equal),
so for any terms the runtime's total covariance is, exactly (error_cov.ErrorCovariance.step:
K T K scales element (i, j) by k_i k_j, and the horizontal floor is rotation-invariant):

    Σ(θ) = Σ0 + (k kᵀ) ∘ T + diag(a_h² + b_h² σ_w², ·, a_v² + b_v² σ_w²),   k = (κ_h, κ_h, κ_v)

and a row is valid when it was valid in R0 and the north-east block of Σ(θ) has its largest
eigenvalue below the gate's limit² (estimator_types.attach_uncertainty). The fit minimises,
over θ >= 0 (Nelder-Mead from the gain's current terms, then rounded to two significant
digits), the squared distance of the coverage of ±1σ and ±2σ from a calibrated Gaussian's
(0.6827, 0.9545), per turbulence level, pooled over N, E, D (weight 1) and per component
(weight 0.5), with penalties when a component's ±2σ falls below 0.89, the horizontal RMS of
the valid rows in moderate turbulence exceeds 0.45 m/s or the valid rows of a moderate
`passes` flight fall below 0.55 (the calibration bench's goals, study/calibration.py, with a
margin). The result is scored by study/calibration.py (the bench's own goals, on the training
flights) and, with --verify, checked against a fourth replay with the fitted terms.

    .venv/bin/python bench/uncertainty_fit.py --engine jsbsim --aircraft Talon \\
        --write-gain onboard/data/talon_gpc_va.npz --write-gain onboard/data/talon_gpc.npz

``--write-gain G`` stores the terms in G's metadata (``extra["uncertainty_terms"]``: the six
terms and ``source``, which the runtime reads: UncertaintyConfig.for_gain), rewriting G with a
new checksum; its arrays and the rest of its metadata stay as they were. Exit 0; 2 on bad
arguments; 3 when a flight or a replay failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import calibration as cal  # noqa: E402
import numpy as np  # noqa: E402

from onboard.error_cov import GAIN_TERMS_KEY, TERM_NAMES, UncertaintyConfig  # noqa: E402
from study.calibration import (  # noqa: E402
    TURBULENCE_LEVELS,
    RowTable,
    evaluate_goals,
    flight_sums,
    read_jsonl_rows,
    settled_mask,
    summarize_calibration,
    truth_errors,
)

PROG = "uncertainty_fit"
HELD_OUT = (1000, 1100)  # the calibration bench's seeds (its --seed-base 1000)
TARGET = (0.6827, 0.9545)  # 2Φ(k) − 1 at k = 1, 2
COMPONENT_2SIGMA_MIN = 0.89
HRMS_MODERATE_MAX_MPS = 0.45
VALID_MODERATE_PASSES_MIN = 0.55
ZERO = dict.fromkeys(TERM_NAMES, 0.0)
REPLAYS: dict[str, dict[str, float]] = {
    "r0": ZERO,
    "r1": {**ZERO, "transient_inflation_h": 1.0, "transient_inflation_v": 1.0},
    "r2": {**ZERO, "floor_h_per_turb": 1.0, "floor_v_per_turb": 1.0},
}


def config_text(terms: dict[str, float], gate: bool) -> str:
    """An onboard config file setting the six terms (and the convergence gate)."""
    lines = ["[estimator]", f"convergence_gate = {'true' if gate else 'false'}"]
    return "\n".join([*lines, *(f"{k} = {terms[k]!r}" for k in TERM_NAMES)]) + "\n"


def _replay_tlog(d: Path, jl: Path, summ: Path, gain: str, config: str) -> None:
    """`python -m onboard replay` of the flight in ``d`` (``gain``, ``config``) into ``jl``, ``summ``."""
    cmd = [cal.PY, "-m", "onboard", "replay", str(d / "flight.tlog"), "--jsonl", str(jl),
           "--summary-json", str(summ), "--gain", gain, "--config", config]  # fmt: skip
    cal._run(cmd, f"onboard replay {d.name}")


def _replay(d: Path, tag: str, shared: dict[str, Any]) -> RowTable:
    jl, summ = d / f"fit_{tag}.jsonl", d / f"fit_{tag}_summary.json"
    _replay_tlog(d, jl, summ, shared["gain"], shared["configs"][tag])
    first = float((json.loads(summ.read_text()).get("estimator") or {}).get("first_sample_boot_s") or 0.0)
    table = read_jsonl_rows(jl, first)
    jl.unlink()  # (15 MB a replay: the arrays below are what is kept)
    return table


def fit_job(spec: cal.FlightSpec, shared: dict[str, Any]) -> dict[str, Any]:
    """Fly (unless cached) and replay one flight three times (module docstring); its arrays."""
    from sitl.score import read_truth

    d = Path(shared["out"]) / "flights" / spec.name
    if not cal._cached_flight(d, spec):
        cal.fly(spec, d)
    cache = d / "fit_arrays.npz"
    key = json.dumps([shared["gain_sha"], shared["configs_text"]])
    if cache.exists():
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == key:
                return {
                    "scenario": spec.scenario,
                    "level": spec.level,
                    "name": spec.name,
                    **{k: z[k] for k in z.files if k != "key"},
                }
    t = {tag: _replay(d, tag, shared) for tag in REPLAYS}
    t0 = t["r0"]
    for tag in ("r1", "r2"):
        same = np.array_equal(t[tag].valid, t0.valid) and np.array_equal(
            t[tag].wind_ned_mps, t0.wind_ned_mps, equal_nan=True
        )
        if not same:
            raise cal.CalibrationError(
                f"{d.name}: the {tag} replay's rows differ from r0's besides the covariance"
            )
    c0 = t0.cov_total_ned_m2ps2
    w = np.diagonal(t["r2"].cov_total_ned_m2ps2 - c0, axis1=1, axis2=2).mean(axis=1)
    arrays = {
        "time_s": t0.time_s,
        "boot_s": t0.boot_s,
        "valid0": t0.valid,
        "wind": t0.wind_ned_mps,
        "var_p": t0.var_parametric_ned_m2ps2,
        "cov0": c0,
        "trans": t["r1"].cov_total_ned_m2ps2 - c0,
        "sw2": w,
        "err": truth_errors(t0, read_truth(d / "truth.csv")),
    }
    np.savez_compressed(cache, key=np.array(key), **arrays)  # type: ignore[arg-type]
    return {"scenario": spec.scenario, "level": spec.level, "name": spec.name, **arrays}


def total_cov(f: dict[str, Any], th: dict[str, float]) -> np.ndarray:
    """Σ(θ) of every row of a flight (module docstring)."""
    k = np.array([th["transient_inflation_h"]] * 2 + [th["transient_inflation_v"]])
    fh = th["floor_h_mps"] ** 2 + th["floor_h_per_turb"] ** 2 * f["sw2"]
    fv = th["floor_v_mps"] ** 2 + th["floor_v_per_turb"] ** 2 * f["sw2"]
    c = f["cov0"] + f["trans"] * np.outer(k, k)
    c[:, 0, 0] += fh
    c[:, 1, 1] += fh
    c[:, 2, 2] += fv
    return c


def gate(cov: np.ndarray, valid0: np.ndarray, limit: float | None) -> np.ndarray:
    """Valid rows under θ: valid without the gate and σ_h² (the NE block's larger eigenvalue) < limit²."""
    if limit is None:
        return valid0.copy()
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    with np.errstate(invalid="ignore"):
        sh2 = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
    return valid0 & (sh2 < limit * limit)


def table_for(f: dict[str, Any], th: dict[str, float], limit: float | None) -> RowTable:
    """The RowTable the runtime would write with terms θ (study.calibration's input)."""
    cov = total_cov(f, th)
    valid = gate(cov, f["valid0"], limit)
    cov = np.where(valid[:, None, None], cov, math.nan)
    var = np.diagonal(cov, axis1=1, axis2=2).copy()
    return RowTable(f["time_s"], f["boot_s"], valid, f["wind"], f["var_p"], cov, var)


def sums_for(f: dict[str, Any], th: dict[str, float], limit: float | None) -> dict[str, Any]:
    """study.calibration.score_flight's sums of a flight under θ (its errors already computed)."""
    t = table_for(f, th, limit)
    args = (f["err"], t.valid, t.var_total_ned_m2ps2, t.cov_total_ned_m2ps2, t.var_parametric_ned_m2ps2)
    return {"all": flight_sums(*args), "settled": flight_sums(*args, select=settled_mask(t))}


class Objective:
    """The fit's loss over θ (module docstring), on the valid rows of every flight stacked."""

    def __init__(self, flights: Sequence[dict[str, Any]], limit: float | None) -> None:
        self.limit = limit
        self.levels = [lv for lv in TURBULENCE_LEVELS if any(f["level"] == lv for f in flights)]
        self.groups = []
        for lv in self.levels:
            fl = [f for f in flights if f["level"] == lv]
            sel = [f["valid0"] & np.isfinite(f["err"]).all(axis=1) for f in fl]
            cat = {
                k: np.concatenate([f[k][s] for f, s in zip(fl, sel, strict=True)])
                for k in ("err", "cov0", "trans", "sw2")
            }
            passes = [(i, f) for i, f in enumerate(fl) if f["scenario"] == "passes"]
            owner = np.concatenate([np.full(int(s.sum()), i) for i, s in enumerate(sel)])
            self.groups.append((lv, cat, owner, [(i, float(f["valid0"].size)) for i, f in passes]))

    def stats(self, th: dict[str, float]) -> dict[str, Any]:
        out = {}
        for lv, cat, owner, passes in self.groups:
            cov = total_cov(cat, th)
            ok = gate(cov, np.ones(len(owner), dtype=bool), self.limit)
            var = np.diagonal(cov, axis1=1, axis2=2)[ok]
            z = np.abs(cat["err"][ok]) / np.sqrt(var)
            eh2 = (cat["err"][ok, :2] ** 2).sum(axis=1)
            counts = np.bincount(owner[ok], minlength=int(owner.max()) + 1 if owner.size else 1)
            vf = [counts[i] / n for i, n in passes]
            out[lv] = {
                "c1": (z <= 1).mean(axis=0),
                "c2": (z <= 2).mean(axis=0),
                "p1": float((z <= 1).mean()),
                "p2": float((z <= 2).mean()),
                "hrms": math.sqrt(float(eh2.mean())) if eh2.size else math.nan,
                "valid_passes": float(np.mean(vf)) if vf else math.nan,
            }
        return out

    def loss(self, th: dict[str, float]) -> float:
        s = self.stats(th)
        total = 0.0
        for lv, g in s.items():
            total += (g["p1"] - TARGET[0]) ** 2 + (g["p2"] - TARGET[1]) ** 2
            total += 0.5 * float(((g["c1"] - TARGET[0]) ** 2 + (g["c2"] - TARGET[1]) ** 2).sum())
            total += 10.0 * float((np.maximum(COMPONENT_2SIGMA_MIN - g["c2"], 0.0) ** 2).sum())
            if lv == "moderate":
                total += 10.0 * max(g["hrms"] - HRMS_MODERATE_MAX_MPS, 0.0) ** 2
                total += 10.0 * max(VALID_MODERATE_PASSES_MIN - g["valid_passes"], 0.0) ** 2
        return total


def round2(x: float) -> float:
    """x to two significant digits (0 stays 0)."""
    return 0.0 if x == 0 else float(f"{x:.2g}")


def fit(obj: Objective, start: dict[str, float]) -> dict[str, float]:
    """θ >= 0 minimising obj.loss (Nelder-Mead on |x| from ``start`` and from half of it), rounded."""
    from scipy.optimize import minimize

    def f(x: np.ndarray) -> float:
        return obj.loss(dict(zip(TERM_NAMES, np.abs(x).tolist(), strict=True)))

    best: Any = None
    for scale in (1.0, 0.5):
        x0 = np.array([max(start[k] * scale, 1e-3) for k in TERM_NAMES])
        r = minimize(f, x0, method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-6, "maxfev": 1500})
        if best is None or r.fun < best.fun:
            best = r
    return {k: round2(abs(float(v))) for k, v in zip(TERM_NAMES, best.x, strict=True)}


def write_gain(path: Path, terms: dict[str, float], source: str, fitted_sha: str, fitted_name: str) -> None:
    """``terms`` and ``source`` into the gain's ``extra["uncertainty_terms"]``, the rest kept. A
    gain other than the one the flights were replayed with (``fitted_*``: e.g. its no-airspeed
    companion) gets them with that said in ``source``."""
    from onboard.gain_file import read_gain_file, write_gain_file

    g = read_gain_file(path)
    if g.meta.arrays_sha256 != fitted_sha:
        source += f"; fitted on the replays with {fitted_name}, not on this gain's own"
    extra = {**dict(g.extra), GAIN_TERMS_KEY: {**terms, "source": source}}
    write_gain_file(path, dataclasses.replace(g, extra=extra))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bench/uncertainty_fit.py",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--engine", choices=cal.ENGINES, default="windgpc", help="flight model (default windgpc: the MTD)"
    )
    p.add_argument(
        "--aircraft", default=None, metavar="NAME|DIR", help="with --engine jsbsim (default Rascal110)"
    )
    p.add_argument(
        "--turbulence-model", choices=cal.TURBULENCE_MODELS, default=None, help="with --engine jsbsim"
    )
    p.add_argument("--gain", default=None, metavar="G", help="the gain to fit (default: the shipped one)")
    p.add_argument(
        "--seeds", type=int, default=5, metavar="N", help="flights per (scenario, level) (default 5)"
    )
    p.add_argument(
        "--seed-base", type=int, default=900, metavar="B", help="sitl seeds B..B+N-1 (default 900)"
    )
    p.add_argument(
        "--duration", type=float, default=180.0, metavar="S", help="seconds per flight (default 180)"
    )
    p.add_argument(
        "--out", default=None, metavar="DIR", help="flight cache (default out/uncertainty_train[_<aircraft>])"
    )
    p.add_argument(
        "--executor", choices=("pool", "serial", "dask"), default="pool", help="as bench/calibration.py"
    )
    p.add_argument("--workers", type=int, default=None, metavar="N", help="pool processes")
    p.add_argument("--scheduler", default="local", metavar="ADDRESS", help="with --executor dask")
    p.add_argument(
        "--verify",
        action="store_true",
        help="replay every flight with the fitted terms and check the reconstruction against it",
    )
    p.add_argument(
        "--write-gain",
        action="append",
        type=Path,
        default=[],
        metavar="GAIN",
        help="store the terms in this gain's extra['uncertainty_terms'] (repeatable)",
    )
    p.add_argument(
        "--terms",
        default=None,
        metavar="A_H,B_H,A_V,B_V,K_H,K_V",
        help="no fit: score (and --verify, --write-gain) these six terms, in this order",
    )
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the fit as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    if a.seeds < 1:
        raise cal.UsageError(f"--seeds must be >= 1, got {a.seeds}")
    lo, hi = a.seed_base, a.seed_base + a.seeds
    if lo < HELD_OUT[1] and hi > HELD_OUT[0]:
        raise cal.UsageError(
            f"--seed-base {a.seed_base} with --seeds {a.seeds} flies seeds {lo}..{hi - 1}, "
            f"which the calibration bench holds out ({HELD_OUT[0]}..{HELD_OUT[1] - 1})"
        )
    if not (math.isfinite(a.duration) and 10.0 <= a.duration <= 3600.0):
        raise cal.UsageError(f"--duration must be in 10..3600 s, got {a.duration:g}")
    if a.terms is not None:
        try:
            v = [float(x) for x in a.terms.split(",")]
        except ValueError:
            v = []
        if len(v) != len(TERM_NAMES) or not all(math.isfinite(x) and x >= 0 for x in v):
            raise cal.UsageError(f"--terms: six numbers >= 0 separated by commas, got {a.terms!r}")
        a.terms = dict(zip(TERM_NAMES, v, strict=True))
    out = a.out
    cal._engine_args(a)  # (fills a.out with the calibration's default: replaced below)
    name = "" if a.engine == "windgpc" else f"_{Path(a.aircraft).name.lower()}"
    a.out = out or str(REPO / "out" / f"uncertainty_train{name}")
    if a.gain is None:
        a.gain = cal._shipped_gain(a.aircraft) if a.engine == "jsbsim" else None
    if a.gain is None:
        from onboard.cli import shipped_gain_path

        a.gain = str(shipped_gain_path())
    a.gain = str(Path(a.gain).resolve())
    a.lowpass_hz = cal._lowpass_hz(a.gain)
    return a


def _fmt(s: dict[str, Any]) -> str:
    return "; ".join(
        f"{lv} ±1σ {g['p1']:.3f} ±2σ {g['p2']:.3f} (N/E/D ±2σ {'/'.join(f'{v:.2f}' for v in g['c2'])}, "
        f"±1σ {'/'.join(f'{v:.2f}' for v in g['c1'])})"
        for lv, g in s.items()
    )


def run(a: argparse.Namespace) -> int:
    from onboard.gain_file import read_gain_file

    out = Path(a.out)
    (out / "flights").mkdir(parents=True, exist_ok=True)
    gain = read_gain_file(a.gain)
    base = UncertaintyConfig().for_gain(gain)  # the gain's current terms (or the MTD's)
    configs, texts = {}, {}
    for tag, th in REPLAYS.items():
        texts[tag] = config_text(th, gate=False)
        configs[tag] = str((out / f"fit_{tag}.toml").resolve())
        Path(configs[tag]).write_text(texts[tag])
    specs = cal.flight_specs(
        cal.SCENARIOS,
        TURBULENCE_LEVELS,
        a.seeds,
        a.seed_base,
        a.duration,
        a.lowpass_hz,
        a.engine,
        a.aircraft,
        a.turbulence_model,
    )
    shared = {
        "out": str(out.resolve()),
        "gain": a.gain,
        "configs": configs,
        "configs_text": texts,
        "gain_sha": gain.meta.arrays_sha256,
    }
    print(
        f"{PROG}: {len(specs)} training flights (seeds {a.seed_base}..{a.seed_base + a.seeds - 1}), "
        f"gain {a.gain} (terms now: {base.terms_source}), out {out}",
        flush=True,
    )
    t0 = time.perf_counter()
    flights = cal.run_flights(fit_job, specs, shared, a, cal._runner(a), PROG)
    if flights is None:
        return 3
    limit = UncertaintyConfig().converged_sigma_h_mps
    obj = Objective(flights, limit)
    start = base.terms()
    before = obj.stats(start)
    terms = fit(obj, start) if a.terms is None else a.terms
    after = obj.stats(terms)
    print(f"{PROG}: before ({base.terms_source}) {start}\n  {_fmt(before)}")
    print(f"{PROG}: {'fitted' if a.terms is None else 'given'} {terms}\n  {_fmt(after)}")
    results = [
        {"scenario": f["scenario"], "level": f["level"], "sums": sums_for(f, terms, limit)} for f in flights
    ]
    goals = evaluate_goals(summarize_calibration(results, np.random.default_rng(0), 1000))
    verdicts = [g["verdict"] for gs in goals.values() for g in gs]
    for lv, gs in goals.items():
        for g in gs:
            print(f"  training {lv}: {g['goal']}: {g['value']} {g['verdict']}")
    print(
        f"{PROG}: on the training flights {verdicts.count('pass')} of {len(verdicts)} goals pass "
        f"(wall {time.perf_counter() - t0:.0f} s)"
    )
    what = "JSBSim " + Path(a.aircraft).name if a.engine == "jsbsim" else "the MTD in sitl (θ from Table 5)"
    source = (
        f"bench/uncertainty_fit.py {time.strftime('%Y-%m-%d', time.gmtime())}: {len(flights)} training "
        f"flights of {what} (passes, box × none..severe × seeds {a.seed_base}-{a.seed_base + a.seeds - 1}, "
        f"{a.duration:g} s)"
    )
    git = cal._git()
    source += "" if git == "unknown" else f", git {git}"
    check = None
    if a.verify:
        check = verify(flights, terms, limit, out, a)
        if check is None:
            return 3
    if a.json:
        a.json.write_text(
            json.dumps(
                cal._json_ready(
                    {
                        "terms": terms,
                        "start": start,
                        "source": source,
                        "before": before,
                        "after": after,
                        "goals": goals,
                        "verify": check,
                    }
                ),
                indent=1,
            )
            + "\n"
        )
    for g in a.write_gain:
        try:
            write_gain(g, terms, source, gain.meta.arrays_sha256, Path(a.gain).name)
        except Exception as exc:
            print(f"{PROG}: {g}: {exc}", file=sys.stderr)
            return 2
        print(f"{PROG}: wrote the terms into {g} (extra['{GAIN_TERMS_KEY}'])")
    return 0


def _verify_job(name: str, shared: dict[str, Any]) -> dict[str, float]:
    from study.calibration import read_jsonl_rows as read

    d = Path(shared["out"]) / "flights" / name
    jl, summ = d / "fit_check.jsonl", d / "fit_check_summary.json"
    _replay_tlog(d, jl, summ, shared["gain"], shared["config"])
    t = read(jl, 0.0)
    jl.unlink()
    with np.load(d / "fit_arrays.npz", allow_pickle=False) as z:
        want = table_for({k: z[k] for k in z.files}, shared["terms"], shared["limit"])
    both = want.valid & t.valid
    dv = np.abs(t.var_total_ned_m2ps2[both] - want.var_total_ned_m2ps2[both])
    return {
        "valid_mismatch": float(np.count_nonzero(want.valid != t.valid)),
        "max_var_diff": float(dv.max()) if dv.size else 0.0,
    }


def verify(
    flights: Sequence[dict[str, Any]],
    terms: dict[str, float],
    limit: float | None,
    out: Path,
    a: argparse.Namespace,
) -> dict[str, float] | None:
    """A fourth replay of every flight with the fitted terms (gate on): the reconstruction's
    validity and total variances against the runtime's."""
    cfg = out / "fit_check.toml"
    cfg.write_text(config_text(terms, gate=True))
    shared = {
        "out": str(out.resolve()),
        "gain": a.gain,
        "config": str(cfg.resolve()),
        "terms": terms,
        "limit": limit,
    }
    specs = [str(f["name"]) for f in flights]
    res = cal.run_flights(_verify_job, specs, shared, a, cal._runner(a), PROG)
    if res is None:
        return None
    check = {
        "valid_mismatch": sum(r["valid_mismatch"] for r in res),
        "max_var_diff": max(r["max_var_diff"] for r in res),
    }
    print(
        f"{PROG}: verify: replays with the fitted terms against the reconstruction: "
        f"{check['valid_mismatch']:.0f} rows differ in validity, largest total-variance difference "
        f"{check['max_var_diff']:.2e} m²/s²"
    )
    return check


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run(parse_args(argv))
    except cal.UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
