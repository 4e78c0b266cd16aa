#!/usr/bin/env python3
"""Truth check and design sweep of the gPC H-infinity filter (issue #6 items 2 and 3).

Flies sitl `passes` N times per condition (gusts + noise on; gusts and noise off) with the true
coefficients drawn from Table 5 by each flight's seed, replays every flight through onboard's
front end and filter step with the nominal filter, the gPC filter and (on the gusts-off flights)
every gain of the design sweep, and reports, per filter: the variance it reports, the actual
spread of its wind error across flights, its mean error and its horizontal RMS error, with
gamma and ||K||. One JSON line per flight in OUT/flights.jsonl (a rerun resumes: flights
already there are skipped); the tables go to OUT/truth.md and OUT/truth.json.

  python bench/bench_study_truth.py [--flights 50] [--duration 45] [--workers 2] [--sweep-flights 20]
                                    [--sweep default|none] [--out bench/out/study_truth]

The machine this was written on is shared (2 cores, several jobs):
flights are 45 s on one 80 s northbound straight (the whole flight is one segment, 25 s of it
scored after the 20 s settle) so that N >= 50 per condition fits; the design sweep runs on the
first --sweep-flights gusts-off flights only. Gusts-off flights are flown first.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from study.report import truth_check_markdown
from study.truth import (
    CONDITIONS,
    TRUTH_DESCRIPTION,
    TruthCheckConfig,
    summarize_paired,
    summarize_truth,
    truth_flights,
    truth_verdict,
)

MAIN = "gpc blockwise g1.2 p2"
# name -> SynthConfig overrides (the design choices of issue #6 item 2)
SWEEP: dict[str, dict[str, Any]] = {
    "gpc blockwise g2 p2": {"gamma_factor": 2.0},
    "gpc blockwise g1.2 p1": {"order": 1},
    "gpc eps0.1 g1.2 p2": {"formulation": "eps", "eps": 0.1},
    "gpc exact g1.2 p2": {"formulation": "exact"},
    "gpc blockwise cutoff0.02": {"augment": {"lowpass_cutoff_hz": 0.02}},
    "gpc blockwise windweight3": {"augment": {"wind_output_weight": 3.0}},
}


def synth(overrides: dict[str, Any], nominal: bool = False) -> Any:
    from offline_synth.airframe import load_airframe
    from offline_synth.augment import AugmentConfig
    from offline_synth.linearize import linearize
    from offline_synth.synth import SynthConfig, synthesize_gain

    af = load_airframe(None)
    o = dict(overrides)
    aug = dataclasses.replace(AugmentConfig(), **o.pop("augment", {}))
    cfg = SynthConfig(uncertain_kind="none" if nominal else "entries", augment=aug, **o)
    return synthesize_gain(af, cfg, linearize(af))


def _ratio_pct(sig: float, sig_nom: float) -> float:
    return float("nan") if sig_nom < 1e-9 else 100 * (1 - (sig / sig_nom) ** 2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=50)
    ap.add_argument("--duration", type=float, default=45.0)
    ap.add_argument("--pass-length", type=float, default=1600.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--sweep", choices=("default", "none"), default="default")
    ap.add_argument("--sweep-flights", type=int, default=20, help="gusts-off flights the sweep gains run on")
    ap.add_argument("--out", default="bench/out/study_truth")
    ap.add_argument(
        "--paired",
        type=int,
        default=0,
        metavar="N",
        help="also fly the first N seeds under gusts+noise with the nominal theta (paired.jsonl): "
        "the parametric part of the error under gusts",
    )
    ap.add_argument("--gusts-first", action="store_true", help="fly the gusts+noise flights first")
    ap.add_argument("--paired-only", action="store_true", help="fly only the paired flights")
    ap.add_argument(
        "--summarize-only", action="store_true", help="only rebuild the tables from flights.jsonl"
    )
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sweep = SWEEP if a.sweep == "default" else {}
    outcomes = {"nominal": synth({}, nominal=True), MAIN: synth({})}
    for name, o in sweep.items():
        outcomes[name] = synth(o)
    t_synth = time.perf_counter() - t0
    design = outcomes[MAIN].design
    gains_all = {k: v.gain for k, v in outcomes.items() if k != "nominal"}
    by_cond = {c: {MAIN: outcomes[MAIN].gain} for c in CONDITIONS}
    extra = {"no gusts, no noise": {k: g for k, g in gains_all.items() if k != MAIN}}
    order = tuple(CONDITIONS[::-1] if a.gusts_first else CONDITIONS)
    tcfg = TruthCheckConfig(
        duration_s=a.duration, pass_length_m=a.pass_length, seed0=a.seed0, conditions=order
    )
    jl = out / "flights.jsonl"
    done: list[dict[str, Any]] = []
    if jl.exists():
        done = [json.loads(line) for line in jl.read_text().splitlines() if line.strip()]
    have = {(r["seed"], r["condition"]) for r in done}
    seeds = list(range(a.seed0, a.seed0 + a.flights))
    sweep_seeds = seeds[: a.sweep_flights]
    todo = {c: [s for s in seeds if (s, c) not in have] for c in CONDITIONS}
    todo_seeds = sorted(set(todo[CONDITIONS[0]]) | set(todo[CONDITIONS[1]]))
    t1 = time.perf_counter()
    if todo_seeds and not (a.summarize_only or a.paired_only):
        with jl.open("a") as f:

            def write(r: dict[str, Any]) -> None:
                if (r["seed"], r["condition"]) not in have:
                    f.write(json.dumps(r) + "\n")
                    f.flush()
                    done.append(r)

            truth_flights(
                todo_seeds,
                outcomes["nominal"].gain,
                outcomes["nominal"].result.K,
                by_cond,
                design,
                tcfg,
                workers=a.workers,
                progress=True,
                on_result=write,
                extra_gains=extra,
                extra_seeds=sweep_seeds,
                skip=frozenset(have),
            )
    pj = out / "paired.jsonl"
    paired: list[dict[str, Any]] = []
    if pj.exists():
        paired = [json.loads(line) for line in pj.read_text().splitlines() if line.strip()]
    p_have = {r["seed"] for r in paired}
    p_todo = [s for s in seeds[: a.paired] if s not in p_have]
    if p_todo and not a.summarize_only:
        ptcfg = dataclasses.replace(tcfg, params="nominal", conditions=("gusts+noise",))
        with pj.open("a") as f:

            def write_p(r: dict[str, Any]) -> None:
                f.write(json.dumps(r) + "\n")
                f.flush()
                paired.append(r)

            truth_flights(
                p_todo,
                outcomes["nominal"].gain,
                outcomes["nominal"].result.K,
                {"gusts+noise": {MAIN: outcomes[MAIN].gain}},
                design,
                ptcfg,
                workers=a.workers,
                progress=True,
                on_result=write_p,
            )
    t_fly = time.perf_counter() - t1
    res = [r for r in done if r["seed"] in set(seeds)]
    summary = summarize_truth(res)
    norms = {k: float(np.linalg.norm(v.result.K, 2)) for k, v in outcomes.items()}
    gammas = {k: float(v.result.gamma) for k, v in outcomes.items()}
    # the sweep table (gusts-off flights: the parametric part alone)
    rows = []
    sweep_res = [r for r in res if r["seed"] in set(sweep_seeds)]
    quiet = summarize_truth(sweep_res).get("no gusts, no noise", {"filters": {}})["filters"]
    if "nominal" in quiet:
        n = quiet["nominal"]
        for name, r in quiet.items():
            if not r["steps"]:
                continue
            rows.append(
                {
                    "filter": name,
                    "flights": r["flights"],
                    "gamma": gammas[name],
                    "gain_norm": norms[name],
                    "reported_var_reduction_N_pct": 100
                    * (1 - (r["reported_sigma_mps"][0] / n["reported_sigma_mps"][0]) ** 2),
                    # a spread at round-off (< 1e-9 m/s: every flight gives the same error) has no ratio
                    "actual_spread_var_reduction_N_pct": _ratio_pct(
                        r["spread_sigma_mps"][0], n["spread_sigma_mps"][0]
                    ),
                    "actual_spread_var_reduction_E_pct": _ratio_pct(
                        r["spread_sigma_mps"][1], n["spread_sigma_mps"][1]
                    ),
                    "bias_N_mps": r["bias_mps"][0],
                    "bias_E_mps": r["bias_mps"][1],
                    "hrms_mps": r["hrms_mps"],
                }
            )
    verdict = truth_verdict(summary, MAIN)
    psum = summarize_paired(res, paired)
    n_fl = {c: summary.get(c, {}).get("flights", 0) for c in CONDITIONS}
    report = {
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, "
        f"python {platform.python_version()}",
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "flights_per_condition": n_fl,
        "config": dataclasses.asdict(tcfg),
        "gamma": gammas,
        "gain_norm": norms,
        "truth_check": summary,
        "sweep": rows,
        "paired": psum,
        "verdict": verdict,
        "timing_s": {
            "synthesis": t_synth,
            "flights": t_fly,
            "flights_run": sum(len(v) for v in todo.values()),
        },
    }
    (out / "truth.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    md = [
        "# Truth check: reported variance vs actual error spread (issue #6)",
        "",
        f"{report['date_utc']} UTC, {report['machine']}. Flights per condition: {n_fl}.",
        "",
        TRUTH_DESCRIPTION.format(n=a.flights, d=a.duration, L=a.pass_length),
        "",
        truth_check_markdown({"conditions": summary}),
        "",
        verdict,
        "",
        f"## Design sweep (gusts and noise off: the parametric part; the first {a.sweep_flights} seeds)",
        "",
        "Variance reduction = 1 − σ²(filter)/σ²(nominal) for w_N (reported: the filter's own variance "
        "vs the gPC-analysis variance of the nominal filter; actual: the spread of the error "
        "across flights; nan where the spread is at round-off, < 1e-9 m/s, i.e. every flight gives the same "
        "error: with gusts and noise off the trim-referenced front end makes the estimate independent of θ).",
        "",
        "| Filter | flights | γ | ‖K‖ | reported var. reduction w_N % "
        "| actual spread reduction w_N % | w_E % "
        "| bias N, E m/s | horizontal RMS error m/s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['filter']} | {r['flights']} | {r['gamma']:.3g} | {r['gain_norm']:.3g} "
            f"| {r['reported_var_reduction_N_pct']:.1f} "
            f"| {r['actual_spread_var_reduction_N_pct']:.1f} | {r['actual_spread_var_reduction_E_pct']:.1f} "
            f"| {r['bias_N_mps']:.3f}, {r['bias_E_mps']:.3f} | {r['hrms_mps']:.3f} |"
        )
    if psum["filters"]:
        md += [
            "",
            f"## The parametric part under gusts ({psum['pairs']} paired flights)",
            "",
            "Flight s with θ drawn from Table 5 and flight s with the nominal θ share the gusts and the "
            "noise; d = estimate(θ_s) − estimate(θ_nominal) is what θ alone does to the estimate.",
            "",
            "| Filter | reported σ (N, E, D) m/s | σ of d across flights (N, E, D) m/s "
            "| mean d (N, E, D) m/s | RMS d (N, E, D) m/s |",
            "|---|---|---|---|---|",
        ]
        for name, x in psum["filters"].items():
            md.append(
                f"| {name} | "
                + " | ".join(
                    ", ".join(f"{v:.4f}" for v in x[k])
                    for k in (
                        "reported_sigma_mps",
                        "theta_spread_sigma_mps",
                        "theta_mean_shift_mps",
                        "theta_rms_shift_mps",
                    )
                )
                + " |"
            )
    md += [
        "",
        f"Timing: synthesis {t_synth:.0f} s, {report['timing_s']['flights_run']} flights in {t_fly:.0f} s "
        f"({a.workers} workers, shared machine).",
        "",
    ]
    (out / "truth.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
