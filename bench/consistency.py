#!/usr/bin/env python3
"""The model-consistency monitor against matched and mismatched flights (issue #18, Acceptance).

Matched: the MTD in sitl, θ drawn from Table 5 (`python -m sitl fly --params sampled`), `passes`
and `box` × turbulence none / light / moderate / severe × --seeds, a mean wind drawn per flight
(bench/calibration.py's flight specs and fly(); seed base 1000: held out, the bounds are fitted
on seeds 900-902), replayed with onboard/data/mtd_gpc_va.npz. Mismatched: (a) JSBSim's Rascal110
(`--engine jsbsim --aircraft Rascal110`, the same scenarios and levels × --jsbsim-seeds) replayed
with the MTD gain; (b) the matched tlogs replayed with a wrong actuator map (WRONG_KINDS: a sign
negated, two inputs' outputs swapped), gains written to <out>/gains/mtd_wrong_<kind>_va.npz with
their no-airspeed companion mtd_wrong_<kind>.npz (the runtime finds it by name). A wrong trim is
not a mismatch (the runtime references the actuators to their running mean): not among them.
Extra, not a goal: the Rascal110 and Talon flights replayed with their own gains (the shipped
ones, or those of --own-gains DIR: e.g. copies with refitted consistency bounds).

Scoring (JSON lines v4 or v5 of `python -m onboard replay TLOG --jsonl F --summary-json S`): a row with
a filter step carries `checked_s` (filter-step time since the start), `nis_ratio` (max over groups
of windowed NIS / bound; null while the window is short) and `consistency`; its filter-step time
is Δchecked_s from the previous such row. Per flight:
- flagged time: the filter-step time of the rows whose verdict is "mismatch" (at a bound scale s
  of the ROC: whose nis_ratio > s); the false-alarm fraction Σ flagged / Σ filter-step time over
  flights, its CI a percentile bootstrap over flights;
- time to flag: the checked_s of the first flagged row (∞: none); detected when <= 30 s;
- the group: the head of the first mismatch reason "model mismatch: <group>, NIS x against ...";
- the horizontal RMS error of the rows that stayed valid against the truth low-passed at the
  gain's cutoff (study/calibration.py's alignment), pooled;
- σ_w = the mean of sqrt(turb_var_vert) over the filter-step rows, of the same tlog replayed with
  the right gain and the kind's (the turbulence estimate must not rise to hide a mismatch).
Goals: false mismatch on < 2 % of matched filter-step time; >= 95 % of mismatched flights
flagged within 30 s of checked time.

Flights are cached in <out>/flights (bench/calibration.py's cache key); one cached with the same
key by another bench (--flights-from) is hard-linked in, never written there. Replays go to
<out>/replays/<kind>/ and run each time unless --reuse-replays. Outputs: consistency.md,
consistency.json, roc.png. Exit status: 0 every goal met; 1 a goal failed or is n/a (e.g. a
runtime without the monitor); 2 bad arguments; 3 a flight or a replay failed.

    .venv/bin/python bench/consistency.py                 # 24 matched + 24 Rascal110, 5 wrong maps
    .venv/bin/python bench/consistency.py --quick         # 1 seed, 60 s flights (a smoke run)
    .venv/bin/python bench/consistency.py --reuse-replays # re-score the cached replays
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import re
import shutil
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from bench import calibration as cal  # noqa: E402
from study.calibration import TURBULENCE_LEVELS, resample_weights  # noqa: E402

Array = NDArray[np.float64]
FlightSpec = cal.FlightSpec
UsageError, CalibrationError = cal.UsageError, cal.CalibrationError
DATA = REPO / "onboard" / "data"
MTD_GAIN, MTD_FALLBACK = DATA / "mtd_gpc_va.npz", DATA / "mtd_gpc.npz"
OWN_GAIN_FILES = {"Rascal110": "rascal110_gpc_va.npz", "Talon": "talon_gpc_va.npz"}
OWN_GAINS = {name: DATA / f for name, f in OWN_GAIN_FILES.items()}  # the shipped ones (--own-gains)
WRONG_KINDS = ("aileron_sign", "elevator_sign", "rudder_sign", "swap_aileron_rudder", "swap_aileron_elevator")
MATCHED = "mtd"  # the matched kind: the MTD (θ ~ Table 5) with the MTD gain
DETECT_WITHIN_S = 30.0  # goal: flagged within 30 s of checked time
GOAL_FALSE_ALARM = 0.02  # goal: false mismatch on < 2 % of matched filter-step time
GOAL_DETECTED = 0.95  # goal: >= 95 % of mismatched flights flagged within 30 s
SCALES = np.unique(np.append(np.logspace(-1.0, 2.0, 61), 1.0))  # the ROC's bound scales s
MISMATCH_REASON = re.compile(r"model mismatch: ([^,]+),")
DEFAULT_FLIGHTS_FROM = ("calibration", "calibration_jsbsim_rascal110", "calibration_jsbsim_talon")
FLIGHT_FILES = ("truth.json", "truth.csv", "fly.json", "flight.tlog")  # the tlog last: the cache key


# ---------------------------------------------------------------------------- wrong gains


def wrong_mapping(mapping: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """The MTD's v2-form actuator map made wrong: `<input>_sign` negated, or `swap_<a>_<b>`: the
    output lists of inputs a and b exchanged (each surface then reads the other's servo)."""
    m = dict(mapping)
    if "surfaces" in m or any(k not in m for k in ("aileron", "elevator", "rudder")):
        raise UsageError("wrong_mapping: needs the v2 form of actuator_mapping (aileron, elevator, rudder)")
    if kind.endswith("_sign") and kind in m:
        m[kind] = -float(m[kind])
    elif kind.startswith("swap_") and len(parts := kind[5:].split("_")) == 2 and all(p in m for p in parts):
        a, b = parts
        m[a], m[b] = list(m[b]), list(m[a])
    else:
        raise UsageError(f"wrong_mapping: unknown kind {kind!r} (of {', '.join(WRONG_KINDS)})")
    return m


def make_wrong_gains(gains_dir: Path) -> dict[str, str]:
    """Write <gains_dir>/mtd_wrong_<kind>_va.npz and mtd_wrong_<kind>.npz (the shipped MTD gains,
    their actuator_mapping replaced); returns {kind name: path of the airspeed gain}."""
    from onboard.gain_file import read_gain_file, write_gain_file

    gains_dir.mkdir(parents=True, exist_ok=True)
    va, fb = read_gain_file(MTD_GAIN), read_gain_file(MTD_FALLBACK)
    out = {}
    for kind in WRONG_KINDS:
        for g, suffix in ((va, "_va"), (fb, "")):
            meta = dataclasses.replace(g.meta, actuator_mapping=wrong_mapping(g.meta.actuator_mapping, kind))
            write_gain_file(gains_dir / f"mtd_wrong_{kind}{suffix}.npz", dataclasses.replace(g, meta=meta))
        out[f"mtd+wrong_{kind}"] = str(gains_dir / f"mtd_wrong_{kind}_va.npz")
    return out


Plan = list[tuple[str, str, str, str | None]]


def replay_plan(spec: FlightSpec, wrong: Mapping[str, str], own_gains: Mapping[str, str] | None = None
                ) -> Plan:  # fmt: skip
    """The replays of one flight: (kind, role, gain, the kind of the same tlog's right gain);
    own_gains: the JSBSim aircraft's own gains by name (default OWN_GAINS)."""
    if spec.engine == "windgpc":
        return [(MATCHED, "matched", str(MTD_GAIN), None),
                *((k, "mismatched", g, MATCHED) for k, g in wrong.items())]  # fmt: skip
    name = Path(str(spec.aircraft)).name
    own = (f"{name.lower()}+own_gain", "extra", str((own_gains or OWN_GAINS)[name]), None)
    if name == "Rascal110":
        return [("rascal110+mtd_gain", "mismatched", str(MTD_GAIN), own[0]), own]
    return [own]


# ---------------------------------------------------------------------------- scoring


@dataclass(frozen=True)
class ConsistencyTable:
    """One replay's consistency columns. step: the row had a filter step (it carries checked_s);
    checked_s (s, NaN without a step); weight_s: the row's filter-step time, Δchecked_s (0
    without a step); nis_ratio (NaN: null or absent); mismatch: consistency == "mismatch";
    sigma_w_mps: sqrt(turb_var_vert) (NaN: none); group: each mismatch row's group (else None)."""

    time_s: Array
    valid: NDArray[np.bool_]
    step: NDArray[np.bool_]
    checked_s: Array
    weight_s: Array
    nis_ratio: Array
    mismatch: NDArray[np.bool_]
    sigma_w_mps: Array
    group: tuple[str | None, ...]


def _f(x: Any) -> float:
    return math.nan if x is None else float(x)


def table_from_rows(rows: Sequence[Mapping[str, Any]]) -> ConsistencyTable:
    """The columns of JSON-lines row objects (v4; older rows: no filter step is known)."""
    n = len(rows)
    step = np.array([r.get("checked_s") is not None for r in rows], dtype=bool).reshape(n)
    chk = np.array([_f(r.get("checked_s")) for r in rows], dtype=np.float64).reshape(n)
    w = np.zeros(n)
    c = chk[step]
    if c.size:  # Δchecked_s; a restart of the count (it went back) weighs its own value
        d = np.diff(c, prepend=0.0)
        w[step] = np.where(d >= 0, d, c)
    groups = []
    for r in rows:
        m = MISMATCH_REASON.match(str(r.get("reason") or "")) if r.get("consistency") == "mismatch" else None
        groups.append(m.group(1).strip() if m else None)
    tv = np.array([_f(r.get("turb_var_vert")) for r in rows], dtype=np.float64).reshape(n)
    return ConsistencyTable(
        time_s=np.array([_f(r["time_s"]) for r in rows], dtype=np.float64).reshape(n),
        valid=np.array([bool(r["valid"]) for r in rows], dtype=bool).reshape(n),
        step=step, checked_s=chk, weight_s=w,
        nis_ratio=np.array([_f(r.get("nis_ratio")) for r in rows], dtype=np.float64).reshape(n),
        mismatch=step & np.array([r.get("consistency") == "mismatch" for r in rows], dtype=bool).reshape(n),
        sigma_w_mps=np.sqrt(np.where(tv >= 0, tv, math.nan)), group=tuple(groups),
    )  # fmt: skip


def flagged(t: ConsistencyTable, scale: float | None = None) -> NDArray[np.bool_]:
    """Rows flagged: the runtime's verdict (scale None), or nis_ratio > scale (null never)."""
    if scale is None:
        return t.mismatch
    return t.step & (np.nan_to_num(t.nis_ratio, nan=-math.inf) > scale)


def step_time_s(t: ConsistencyTable) -> float:
    """The replay's filter-step time (s): Σ weight_s (the last checked_s when it only grows)."""
    return float(t.weight_s.sum())


def flagged_time_s(t: ConsistencyTable, scale: float | None = None) -> float:
    """Filter-step time of the flagged rows (s)."""
    return float(t.weight_s[flagged(t, scale)].sum())


def first_flag_s(t: ConsistencyTable, scale: float | None = None) -> float:
    """checked_s of the first flagged row; ∞ when no row is flagged."""
    i = np.flatnonzero(flagged(t, scale))
    return float(t.checked_s[i[0]]) if i.size else math.inf


def first_group(t: ConsistencyTable) -> str | None:
    """The group of the first mismatch row (None: no mismatch)."""
    return next((g for g in t.group if g is not None), None)


def roc_flight(t: ConsistencyTable, scales: Array) -> tuple[Array, Array]:
    """For every scale s: the flagged time (Σ weight of rows with nis_ratio > s) and the time to
    flag (checked_s of the first row whose running max of nis_ratio exceeds s; ∞: never)."""
    r = np.where(t.step, np.nan_to_num(t.nis_ratio, nan=-math.inf), -math.inf)
    flagged_s = (r[None, :] > scales[:, None]).astype(float) @ t.weight_s
    first = np.full(scales.size, math.inf)
    if r.size:
        cm = np.maximum.accumulate(r)
        i = np.searchsorted(cm, scales, side="right")  # the first index with cm > s
        ok = i < r.size
        first[ok] = t.checked_s[i[ok]]
    return flagged_s, first


def mean_sigma_w(t: ConsistencyTable) -> float:
    """Mean σ_w = sqrt(turb_var_vert) over the filter-step rows that have one (NaN: none)."""
    s = t.sigma_w_mps[t.step & np.isfinite(t.sigma_w_mps)]
    return float(s.mean()) if s.size else math.nan


def score_replay(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any],
                 truth: Mapping[str, Array] | None, scales: Array) -> dict[str, Any]:  # fmt: skip
    """One replay's numbers (JSON-ready but for ∞: time to flag never)."""
    t = table_from_rows(rows)
    fs, ff = roc_flight(t, scales)
    out: dict[str, Any] = {
        "rows": len(rows), "valid_rows": int(t.valid.sum()), "step_s": step_time_s(t),
        "flagged_s": flagged_time_s(t), "first_flag_s": first_flag_s(t), "group": first_group(t),
        "ratio_first_flag_s": first_flag_s(t, 1.0), "ratio_flagged_s": flagged_time_s(t, 1.0),
        "sigma_w_mps": mean_sigma_w(t), "roc_flagged_s": fs, "roc_first_flag_s": ff,
        "summary_consistency": (summary.get("estimator") or {}).get("consistency"), "n_h": 0, "sh2": 0.0,
    }  # fmt: skip
    if truth is not None and t.valid.any():
        from study.calibration import table_from_dicts, truth_errors

        first = float((summary.get("estimator") or {}).get("first_sample_boot_s") or 0.0)
        e = truth_errors(table_from_dicts(rows, first), truth)
        eh = e[:, 0] ** 2 + e[:, 1] ** 2
        out["n_h"], out["sh2"] = int(np.isfinite(eh).sum()), float(np.nansum(eh))
    return out


# ---------------------------------------------------------------------------- flights and replays


def link_cached(spec: FlightSpec, d: Path, sources: Sequence[Path]) -> bool:
    """Hard-link (or copy) a flight cached under another bench's flights directory into d, when
    one matches spec's cache key there; the source is only read."""
    for src in (s / spec.name for s in sources):
        if src.resolve() == d.resolve() or not cal._cached_flight(src, spec):
            continue
        d.mkdir(parents=True, exist_ok=True)
        for f in FLIGHT_FILES:
            if (src / f).exists():
                (d / f).unlink(missing_ok=True)
                try:
                    os.link(src / f, d / f)
                except OSError:
                    shutil.copy2(src / f, d / f)
        return cal._cached_flight(d, spec)
    return False


def replay(tlog: Path, d: Path, gain: str, extra: Sequence[str], reuse: bool) -> float | None:
    """Replay tlog with gain into d/replay.jsonl and d/replay_summary.json (kept with `reuse` when
    made with the same arguments); the wall time (s), None when reused."""
    args = ["--gain", gain, *extra]
    jl, summ, args_file = d / "replay.jsonl", d / "replay_summary.json", d / "replay_args.json"
    if reuse and jl.exists() and summ.exists() and args_file.exists():
        with contextlib.suppress(OSError, ValueError):
            if json.loads(args_file.read_text()) == args:
                return None
    d.mkdir(parents=True, exist_ok=True)
    args_file.unlink(missing_ok=True)
    t0 = time.perf_counter()
    cal._run([cal.PY, "-m", "onboard", "replay", str(tlog), "--jsonl", str(jl), "--summary-json", str(summ),
              *args], f"onboard replay {d.parent.name}/{d.name}")  # fmt: skip
    args_file.write_text(json.dumps(args) + "\n")
    return time.perf_counter() - t0


def flight_job(spec: FlightSpec, shared: dict[str, Any]) -> list[dict[str, Any]]:
    """Fly (unless cached here or elsewhere), replay with every gain of its plan, score."""
    from sitl.score import read_truth

    out = Path(shared["out"])
    d = out / "flights" / spec.name
    cached = cal._cached_flight(d, spec) or link_cached(spec, d, [Path(p) for p in shared["flights_from"]])
    fly_s = None if cached else cal.fly(spec, d)
    try:
        truth = read_truth(d / "truth.csv")
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"cannot read {d / 'truth.csv'}: {exc}") from None
    results = []
    for kind, role, gain, right in replay_plan(spec, shared["wrong_gains"], shared["own_gains"]):
        rd = out / "replays" / kind / spec.name
        wall = replay(d / "flight.tlog", rd, gain, shared["replay_args"], shared["reuse_replays"])
        try:
            summary = json.loads((rd / "replay_summary.json").read_text())
            with open(rd / "replay.jsonl", encoding="utf-8") as f:
                rows = [json.loads(line) for line in f if line.strip()]
            sc = score_replay(rows, summary, truth, np.asarray(shared["scales"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CalibrationError(f"cannot score {rd}: {type(exc).__name__}: {exc}") from None
        results.append({"kind": kind, "role": role, "gain": gain, "right_kind": right, "flight": spec.name,
                        "scenario": spec.scenario, "level": spec.level, "sitl_seed": spec.sitl_seed,
                        "engine": spec.engine, "aircraft": spec.aircraft, "flown": not cached,
                        "fly_wall_s": fly_s, "replay_wall_s": wall, **sc})  # fmt: skip
    return results


# ---------------------------------------------------------------------------- summary


def bootstrap_ratio(num: Array, den: Array, W: Array) -> dict[str, float]:
    """Σ num / Σ den over flights and its 95 % percentile-bootstrap interval over the resamples
    W (B, F) (Efron & Tibshirani 1993, ch. 13); NaN when Σ den = 0."""
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    est = float(num.sum() / den.sum()) if den.sum() > 0 else math.nan
    bd = W @ den
    boot = (W @ num)[bd > 0] / bd[bd > 0]
    lo, hi = (float(x) for x in np.percentile(boot, (2.5, 97.5))) if boot.size else (math.nan, math.nan)
    return {"est": est, "lo": lo, "hi": hi}


def _fraction_group(rs: Sequence[Mapping[str, Any]], rng: np.random.Generator, n_boot: int) -> dict[str, Any]:
    W = resample_weights(len(rs), n_boot, rng)
    step = np.array([r["step_s"] for r in rs], dtype=float)
    return {"flights": len(rs), "step_s": float(step.sum()),
            "flagged_s": float(sum(r["flagged_s"] for r in rs)),
            "false_alarm": bootstrap_ratio(np.array([r["flagged_s"] for r in rs]), step, W),
            "flights_flagged": sum(r["first_flag_s"] < math.inf for r in rs)}  # fmt: skip


def _kind_row(kind: str, rs: Sequence[Mapping[str, Any]],
              by_key: Mapping[tuple[str, str], Any]) -> dict[str, Any]:  # fmt: skip
    times = np.array([r["first_flag_s"] for r in rs], dtype=float)
    hit = times[np.isfinite(times)]
    step = sum(r["step_s"] for r in rs)
    n_h = sum(r["n_h"] for r in rs)
    pairs = [(by_key[(r["right_kind"], r["flight"])]["sigma_w_mps"], r["sigma_w_mps"]) for r in rs
             if r["right_kind"] and (r["right_kind"], r["flight"]) in by_key]  # fmt: skip
    right, wrong = (np.array([p[i] for p in pairs], dtype=float) for i in (0, 1))
    ok = np.isfinite(right) & np.isfinite(wrong) & (right > 0)
    return {
        "kind": kind, "role": rs[0]["role"], "flights": len(rs),
        "detected": int((times <= DETECT_WITHIN_S).sum()), "flagged": int(hit.size),
        "median_first_flag_s": float(np.median(hit)) if hit.size else math.nan,
        "max_first_flag_s": float(hit.max()) if hit.size else math.nan,
        "groups": dict(Counter(r["group"] for r in rs if r["group"]).most_common()),
        "flagged_fraction_of_time": sum(r["flagged_s"] for r in rs) / step if step > 0 else math.nan,
        "valid_fraction": sum(r["valid_rows"] for r in rs) / max(1, sum(r["rows"] for r in rs)),
        "hrms_valid_mps": math.sqrt(sum(r["sh2"] for r in rs) / n_h) if n_h else math.nan,
        "sigma_w_right_mps": float(right[ok].mean()) if ok.any() else math.nan,
        "sigma_w_wrong_mps": float(wrong[ok].mean()) if ok.any() else math.nan,
        "sigma_w_ratio_mean": float((wrong[ok] / right[ok]).mean()) if ok.any() else math.nan,
        "sigma_w_ratio_max": float((wrong[ok] / right[ok]).max()) if ok.any() else math.nan,
        "sigma_w_pairs": int(ok.sum()),
    }  # fmt: skip


def summarize(results: Sequence[Mapping[str, Any]], rng: np.random.Generator, n_boot: int,
              scales: Array) -> dict[str, Any]:  # fmt: skip
    """Per level (matched), per kind, the ROC and the goals. The rng is consumed per level in
    TURBULENCE_LEVELS order, then once for all matched flights."""
    matched = [r for r in results if r["role"] == "matched"]
    mism = [r for r in results if r["role"] == "mismatched"]
    levels = {lv: _fraction_group([r for r in matched if r["level"] == lv], rng, n_boot)
              for lv in TURBULENCE_LEVELS if any(r["level"] == lv for r in matched)}  # fmt: skip
    overall = _fraction_group(matched, rng, n_boot) if matched else None
    by_key = {(r["kind"], r["flight"]): r for r in results}
    kinds = {k: _kind_row(k, [r for r in results if r["kind"] == k], by_key)
             for k in dict.fromkeys(r["kind"] for r in results)}  # fmt: skip
    step = sum(r["step_s"] for r in matched)
    x = np.sum([r["roc_flagged_s"] for r in matched], axis=0) / step if step > 0 else scales * math.nan
    first = np.array([r["roc_first_flag_s"] for r in mism], dtype=float).reshape(len(mism), scales.size)
    y = (first <= DETECT_WITHIN_S).mean(axis=0) if mism else np.full(scales.size, np.nan)
    y_kind = {k: (np.array([r["roc_first_flag_s"] for r in mism if r["kind"] == k]) <= DETECT_WITHIN_S)
              .mean(axis=0) for k in dict.fromkeys(r["kind"] for r in mism)}  # fmt: skip
    fa = overall["false_alarm"]["est"] if overall else math.nan
    det = sum(r["first_flag_s"] <= DETECT_WITHIN_S for r in mism)
    det_frac = det / len(mism) if mism else math.nan
    agree = sum(r["first_flag_s"] == r["ratio_first_flag_s"] for r in results)
    summ = [(r["first_flag_s"], r["summary_consistency"].get("first_mismatch_checked_s")) for r in results
            if isinstance(r["summary_consistency"], dict)]  # fmt: skip
    summ_agree = sum(math.isclose(a, math.inf if b is None else b, abs_tol=1e-6) for a, b in summ)
    goals = [
        {"goal": f"false mismatch on < {GOAL_FALSE_ALARM:.0%} of matched filter-step time",
         "value": _pct(fa) + (f" (95 % CI {_pct(overall['false_alarm']['lo'])}–"
                              f"{_pct(overall['false_alarm']['hi'])}, {len(matched)} flights)"
                              if overall else ""),
         "verdict": _verdict(None if not math.isfinite(fa) else fa < GOAL_FALSE_ALARM)},
        {"goal": f"mismatch flagged within {DETECT_WITHIN_S:g} s of checked time on >= {GOAL_DETECTED:.0%} "
                 "of mismatched flights", "value": f"{det} of {len(mism)} ({_pct(det_frac)})",
         "verdict": _verdict(None if not (mism and step > 0) else det_frac >= GOAL_DETECTED)},
    ]  # fmt: skip
    return {"levels": levels, "matched": overall, "kinds": kinds, "goals": goals,
            "roc": {"scales": scales, "false_alarm": x, "detected": y, "detected_by_kind": y_kind},
            "verdict_equals_ratio_gt_1": {"replays": len(results), "same_first_flag": int(agree)},
            "summary_first_mismatch": {"replays": len(summ), "same_first_flag": int(summ_agree)}}  # fmt: skip


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("pass" if ok else "FAIL")


def _pct(x: float | None, nd: int = 2) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.{nd}f} %"


def _num(x: float | None, nd: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


# ---------------------------------------------------------------------------- report


def report_markdown(rep: Mapping[str, Any]) -> str:
    """consistency.md from consistency.json's dict."""
    m, s = rep["meta"], rep["summary"]
    extra = "".join(f" {x}" for x in m["replay_args"])
    out = [
        "# Model-consistency monitor: false alarms and detection (issue #18)", "",
        f"Created {m['created_utc']} on {m['machine']}, git {m['git']}. Matched: {m['matched_flights']} MTD "
        f"sitl flights (θ drawn from Table 5; {', '.join(m['scenarios'])} × {', '.join(m['levels'])} × "
        f"{m['seeds']} seed(s), sitl seeds from {m['seed_base']}, {m['duration_s']:g} s, mean wind 2-8 m/s "
        "from a random direction) replayed with onboard/data/mtd_gpc_va.npz. Mismatched: JSBSim Rascal110 "
        f"flights ({m['jsbsim_seeds']} seed(s) per scenario and level) replayed with the MTD gain, and the "
        f"matched tlogs replayed with a wrong actuator map ({', '.join(WRONG_KINDS)}). Replays: `python -m "
        f"onboard replay TLOG --jsonl F --summary-json S --gain G{extra}`. This run: {m['flown']} flights "
        f"flown, {m['replayed']} replays, wall {m['wall_s']:.0f} s.", "",
        "Filter-step time: Δ`checked_s` of the rows with a filter step (turns and stale streams have none). "
        "False-alarm fraction: the filter-step time of the matched rows marked `mismatch` over all matched "
        "filter-step time (pooled over flights; 95 % CI: percentile bootstrap over flights, "
        f"{m['bootstrap']} resamples). Time to flag: `checked_s` of the first `mismatch` row. Horizontal "
        "RMS: the rows that stayed valid, against the truth low-passed at the gain's cutoff. σ_w: the mean "
        "of sqrt(`turb_var_vert`) over the filter-step rows, of the same tlog replayed with the right gain "
        "and with the kind's gain.", "",
        "## Goals", "", "| Goal | Value | Verdict |", "|---|---|---|",
        *[f"| {g['goal']} | {g['value']} | {g['verdict']} |" for g in s["goals"]], "",
        "## Matched flights per turbulence level", "",
        "| Level | Flights | Filter-step time s | Flagged s | False-alarm fraction (95 % CI) "
        "| Flights with a flag |",
        "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for lv, g in {**s["levels"], **({"all": s["matched"]} if s["matched"] else {})}.items():
        fa = g["false_alarm"]
        out.append(f"| {lv} | {g['flights']} | {g['step_s']:.0f} | {g['flagged_s']:.1f} | {_pct(fa['est'])} "
                   f"({_pct(fa['lo'])}–{_pct(fa['hi'])}) | {g['flights_flagged']} |")  # fmt: skip
    out += ["", "## Per kind", "",
            f"| Kind | Role | Flights | Flagged ≤ {DETECT_WITHIN_S:g} s | Flagged at all "
            "| Median / max time to flag s | Group that flagged | Flagged time | Valid rows "
            "| Horizontal RMS m/s (valid rows) | σ_w m/s right → this gain (mean, max ratio) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for k in s["kinds"].values():
        grp = ", ".join(f"{g} ×{n}" for g, n in k["groups"].items()) or "-"
        sw = (f"{_num(k['sigma_w_right_mps'], 3)} → {_num(k['sigma_w_wrong_mps'], 3)} "
              f"(×{_num(k['sigma_w_ratio_mean'], 2)}, max ×{_num(k['sigma_w_ratio_max'], 2)})"
              if k["sigma_w_pairs"] else "-")  # fmt: skip
        out.append(f"| {k['kind']} | {k['role']} | {k['flights']} | {k['detected']} | {k['flagged']} "
                   f"| {_num(k['median_first_flag_s'])} / {_num(k['max_first_flag_s'])} | {grp} "
                   f"| {_pct(k['flagged_fraction_of_time'])} | {_pct(k['valid_fraction'], 1)} "
                   f"| {_num(k['hrms_valid_mps'], 2)} | {sw} |")  # fmt: skip
    v = s["verdict_equals_ratio_gt_1"]
    u = s["summary_first_mismatch"]
    out += ["", "The verdict's first `mismatch` row is the first row with `nis_ratio` > 1 in "
            f"{v['same_first_flag']} of {v['replays']} replays; the replay summary's "
            f"`first_mismatch_checked_s` is the rows' first `mismatch` in {u['same_first_flag']} of "
            f"{u['replays']}.", "", "![ROC](roc.png)", "", "`roc.png`: the bound scaled by s (a row flagged "
            "when `nis_ratio` > s), s from 0.1 to 100 log-spaced; x: the false-alarm fraction of matched "
            f"filter-step time, y: the fraction of mismatched flights flagged within {DETECT_WITHIN_S:g} s; "
            "the dot is s = 1 (the default bounds).", ""]  # fmt: skip
    return "\n".join(out)


def roc_png(summary: Mapping[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roc = summary["roc"]
    sc = np.asarray(roc["scales"], dtype=float)
    x = np.asarray(roc["false_alarm"], dtype=float)
    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=120)
    for k, yk in roc["detected_by_kind"].items():
        ax.plot(x, np.asarray(yk, dtype=float), lw=0.8, alpha=0.6, label=k)
    y = np.asarray(roc["detected"], dtype=float)
    ax.plot(x, y, "k-", lw=2, label="all mismatched")
    i1 = int(np.argmin(np.abs(np.log(sc))))
    ax.plot(x[i1], y[i1], "o", ms=9, color="tab:red", label="s = 1 (default bounds)")
    for s in (0.3, 3.0, 10.0, 30.0):
        j = int(np.argmin(np.abs(np.log(sc / s))))
        ax.annotate(f"s={s:g}", (x[j], y[j]), textcoords="offset points", xytext=(5, -10), fontsize=7)
    ax.axvline(GOAL_FALSE_ALARM, color="0.5", ls=":", lw=1)
    ax.axhline(GOAL_DETECTED, color="0.5", ls=":", lw=1)
    ax.set_xscale("symlog", linthresh=1e-4, linscale=0.5)  # a zero false-alarm fraction stays on the plot
    ax.set(xlim=(0.0, 1.0), ylim=(-0.02, 1.02), xlabel="false-alarm fraction of matched filter-step time "
           "(log above 1e-4, linear below)",
           ylabel=f"mismatched flights flagged within {DETECT_WITHIN_S:g} s",
           title="Consistency monitor: bound scale s from 0.1 to 100")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:
        self.exit(2, f"consistency: error: {message} (see --help)\n")


_OPTIONS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("--seeds", dict(type=int, default=None, metavar="N",
                     help="matched MTD flights per (scenario, level) (default 3; --quick: 1)")),
    ("--jsbsim-seeds", dict(type=int, default=None, metavar="N", help="Rascal110 and Talon flights per "
                            "(scenario, level) (default 3; --quick: 1; 0: none)")),
    ("--duration", dict(type=float, default=None, metavar="S",
                        help="simulated seconds per flight (default 180; --quick: 60)")),
    ("--scenarios", dict(default=",".join(cal.SCENARIOS), help="comma separated, of passes, box")),
    ("--levels", dict(default=",".join(TURBULENCE_LEVELS),
                      help="turbulence levels, comma separated, of none, light, moderate, severe")),
    ("--seed-base", dict(type=int, default=1000, metavar="B", help="sitl seed of flight i is B + i "
                         "(default 1000: held out; the bounds are fitted on 900-902)")),
    ("--out", dict(default=str(REPO / "out" / "consistency"), metavar="DIR",
                   help="output directory, flight and replay cache (default out/consistency)")),
    ("--flights-from", dict(action="append", default=None, metavar="DIR",
                            help="another flights cache to hard-link matching flights from (repeatable; "
                            f"default out/{{{','.join(DEFAULT_FLIGHTS_FROM)}}}/flights; 'none': fly "
                            "everything)")),
    ("--executor", dict(choices=("pool", "serial", "dask"), default="pool",
                        help="where the flights run (study/executors.py): a forked pool (default), this "
                        "process, Dask")),
    ("--workers", dict(type=int, default=2, metavar="N", help="pool processes or Dask workers (default 2)")),
    ("--scheduler", dict(default="local", metavar="ADDRESS",
                         help="with --executor dask: tcp://HOST:8786 or 'local' (default)")),
    ("--replay-args", dict(default="", metavar="ARGS",
                           help="extra `python -m onboard replay` arguments, one shell-quoted string (write "
                           "it with '=': --replay-args=\"--config c.toml\"); not --gain, --jsonl or "
                           "--summary-json (the bench's own)")),
    ("--own-gains", dict(default=str(DATA), metavar="DIR",
                         help="where the Rascal110 and Talon gains of the extra rows are (their "
                         f"{', '.join(OWN_GAIN_FILES.values())} and no-airspeed companions; default "
                         "onboard/data)")),
    ("--reuse-replays", dict(action="store_true", help="keep the cached replays made with the same "
                             "arguments (default: re-run every replay)")),
    ("--bootstrap", dict(type=int, default=2000, metavar="B",
                         help="bootstrap resamples over flights (>= 1000, default 2000)")),
    ("--bootstrap-seed", dict(type=int, default=0, metavar="S", help="the bootstrap Generator's seed")),
    ("--quick", dict(action="store_true", help="a smoke run: 1 seed, 60 s flights (explicit --seeds / "
                     "--jsbsim-seeds / --duration win)")),
    ("--no-progress", dict(action="store_true", help="no progress bar")),
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    doc = __doc__ or ""
    p = _Parser(prog="bench/consistency.py", description=doc.split("\n\n")[0],
                epilog="\n\n".join(doc.split("\n\n")[1:]),
                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    for flag, kw in _OPTIONS:
        p.add_argument(flag, **kw)
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    a.argv = None if argv is None else list(argv)
    a.seeds = a.seeds if a.seeds is not None else (1 if a.quick else 3)
    a.jsbsim_seeds = a.jsbsim_seeds if a.jsbsim_seeds is not None else (1 if a.quick else 3)
    a.duration = a.duration if a.duration is not None else (60.0 if a.quick else 180.0)
    if a.seeds < 1 or a.jsbsim_seeds < 0:
        raise UsageError(f"--seeds must be >= 1 and --jsbsim-seeds >= 0, got {a.seeds} and {a.jsbsim_seeds}")
    if not (math.isfinite(a.duration) and 10.0 <= a.duration <= 3600.0):
        raise UsageError(f"--duration must be in 10..3600 s, got {a.duration:g}")
    if a.bootstrap < 1000:
        raise UsageError(f"--bootstrap must be >= 1000, got {a.bootstrap}")
    if a.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {a.workers}")
    a.scenarios = cal._choices(a.scenarios, cal.SCENARIOS, "scenarios")
    a.levels = cal._choices(a.levels, TURBULENCE_LEVELS, "levels")
    a.replay_extra, gain = cal._check_replay_args(a.replay_args)
    if gain is not None:
        raise UsageError("--replay-args may not set --gain (the bench replays each flight with its gains)")
    ff = a.flights_from or [str(REPO / "out" / n / "flights") for n in DEFAULT_FLIGHTS_FROM]
    a.flights_from = [] if ff == ["none"] else [str(Path(x).resolve()) for x in ff if x != "none"]
    a.lowpass_hz = cal._lowpass_hz(str(MTD_GAIN))
    own_dir = Path(a.own_gains)
    a.own_gain_paths = {name: str(own_dir / f) for name, f in OWN_GAIN_FILES.items()}
    for name, g in a.own_gain_paths.items():
        if a.jsbsim_seeds and not Path(g).is_file():
            raise UsageError(f"--own-gains {own_dir}: no {Path(g).name} there")
        if a.jsbsim_seeds and cal._lowpass_hz(str(g)) != a.lowpass_hz:
            raise UsageError(f"{g}: its low-pass cutoff differs from the MTD gain's ({a.lowpass_hz:g} Hz); "
                             f"the {name} truth would not be what both gains track")  # fmt: skip
    return a


def run(a: argparse.Namespace) -> int:
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        wrong = make_wrong_gains(out / "gains")
    except OSError as exc:
        raise UsageError(f"cannot write to --out {out}: {exc.strerror or exc}") from None
    common = (a.scenarios, a.levels)
    specs = cal.flight_specs(*common, a.seeds, a.seed_base, a.duration, a.lowpass_hz)
    if a.jsbsim_seeds:
        for ac in OWN_GAINS:
            specs += cal.flight_specs(*common, a.jsbsim_seeds, a.seed_base, a.duration, a.lowpass_hz,
                                  "jsbsim", ac, "jsbsim")  # fmt: skip
    runner = cal._runner(a)
    n_rep = sum(len(replay_plan(s, wrong, a.own_gain_paths)) for s in specs)
    print(f"consistency: {len(specs)} flights of {a.duration:g} s, {n_rep} replays, executor {a.executor}, "
          f"out {out}", flush=True)  # fmt: skip
    shared = {"out": str(out.resolve()), "replay_args": tuple(a.replay_extra),
              "reuse_replays": a.reuse_replays, "wrong_gains": wrong, "flights_from": a.flights_from,
              "scales": SCALES.tolist(), "own_gains": a.own_gain_paths}  # fmt: skip
    t0 = time.perf_counter()
    per_flight = cal.run_flights(flight_job, specs, shared, a, runner, "consistency")
    if per_flight is None:
        return 3
    wall = time.perf_counter() - t0
    results = [r for rs in per_flight for r in rs]
    summary = summarize(results, np.random.default_rng(a.bootstrap_seed), a.bootstrap, SCALES)
    flown = {r["flight"] for r in results if r["flown"]}
    replayed = [r for r in results if r["replay_wall_s"] is not None]
    meta = {
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": cal._machine(),
        "git": cal._git(),
        "command": " ".join(["bench/consistency.py", *(sys.argv[1:] if a.argv is None else a.argv)]),
        "matched_flights": sum(r["role"] == "matched" for r in results),
        "mismatched_flights": sum(r["role"] == "mismatched" for r in results),
        "scenarios": a.scenarios, "levels": a.levels, "seeds": a.seeds, "jsbsim_seeds": a.jsbsim_seeds,
        "seed_base": a.seed_base, "duration_s": a.duration, "lowpass_hz": a.lowpass_hz,
        "replay_args": a.replay_extra, "own_gains": a.own_gain_paths, "bootstrap": a.bootstrap,
        "bootstrap_seed": a.bootstrap_seed,
        "wall_s": wall, "flown": len(flown), "replayed": len(replayed),
        "mean_replay_wall_s": float(np.mean([r["replay_wall_s"] for r in replayed])) if replayed else None,
        "rows_with_checked_s": any(r["step_s"] > 0 for r in results),
    }  # fmt: skip
    rep = cal._json_ready({"format": "windgpc-consistency/1", "meta": meta, "summary": summary,
                       "replays": results})  # fmt: skip
    (out / "consistency.json").write_text(json.dumps(rep, indent=1, allow_nan=False) + "\n")
    md = report_markdown(rep)
    (out / "consistency.md").write_text(md)
    roc_png(rep["summary"], out / "roc.png")
    print(md.split("## Goals", 1)[1].split("![ROC]")[0].strip())
    if not meta["rows_with_checked_s"]:
        print("consistency: no row carries checked_s: a runtime without the consistency monitor "
              "(JSON lines < v4)")  # fmt: skip
    verdicts = [g["verdict"] for g in summary["goals"]]
    print(f"consistency: {verdicts.count('pass')} goals pass, {verdicts.count('FAIL')} fail, "
          f"{verdicts.count('n/a')} n/a; {len(flown)} flown, {len(replayed)} replayed, wall {wall:.0f} s; "
          f"{out}/consistency.md, consistency.json, roc.png")  # fmt: skip
    return 0 if all(v == "pass" for v in verdicts) else 1


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run(parse_args(argv))
    except UsageError as exc:
        print(f"consistency: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("consistency: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
