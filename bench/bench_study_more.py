"""The study with more uncertainty (issue #6 item 4), as a bench: markdown on stdout.

Cases (the same sitl `passes` flight, seed and Monte Carlo draws for each; `run_study`):
- `paper3`: the paper's 3 entries A(7,7), A(9,7), A(11,7) at p = 2 (the baseline of this run);
- `table3`: all 14 uncertain entries of Table 3 (lateral included) at p = 2 with the structured
  Riccati solver (1 800 states; the dense route does not reach), and `table3_p1` at p = 1;
- `params`: every uncertain Table 5 coefficient (22: correlated A and B entries) at p = 1
  (345 states; p = 2 would be 4 140 states: see the note printed with the table).
Reported per case (blockwise formulation, the paper's metric): Table 4's average variance of
w_N, w_E, w_D for the nominal filter (Monte Carlo over xi, Eq. 55) and the gPC filter (its own,
Eq. 31) with the % reduction; the cross-check gPC analysis vs Monte Carlo on the same averages
(with the MC standard error); gamma; the state count; timings (wall clock, shared machine).

    OPENBLAS_NUM_THREADS=1 python bench/bench_study_more.py --duration 60 --samples 300
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from offline_synth.report import TABLE3
from study.config import StudyConfig
from study.run import run_study

CASES: dict[str, dict[str, Any]] = {
    "paper3": {"label": "paper's 3 entries (7,7 9,7 11,7)", "order": 2, "solver": "dense"},
    "table3": {"label": "Table 3's 14 entries", "order": 2, "solver": "structured",
               "uncertain": tuple(sorted(TABLE3))},
    "table3_p1": {"label": "Table 3's 14 entries", "order": 1, "solver": "dense",
                  "uncertain": tuple(sorted(TABLE3))},
    "params": {"label": "all Table 5 coefficients (correlated)", "order": 1, "solver": "dense",
               "uncertain_params": ("all",)},
}  # fmt: skip


def f(x: float | None, nd: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    if abs(x) < 1e-12:  # a component the uncertain entries do not reach (round-off)
        return "0"
    return f"{x:.{nd}g}"


def row(name: str, case: dict[str, Any], r: dict[str, Any]) -> str:
    t = r["table4"]["blockwise"]
    cc = r["crosscheck"]
    tm = r["timing_s"]
    nom, gpc, pct = t["nominal"]["avg"], t["gpc"]["avg"], t["pct_reduction"]["avg"]
    se = (cc.get("monte_carlo_stderr") or {}).get("avg", [None] * 3)
    rel = cc["rel_diff_pct"]["avg"]
    hi = cc.get("high_order")
    rel_hi = (cc.get("rel_diff_high_order_pct") or {}).get("avg")
    cells = [
        f"`{name}`: {case['label']}",
        str(len(r["uncertain"])),
        str(case["order"]),
        case["solver"],
        str(r["synthesis"]["blockwise"]["states"]),
        f"{r['synthesis']['nominal']['gamma']:.4g} / {t['gamma']:.4g}",
        " / ".join(f"{f(a)} → {f(b)} ({f(p, 3)} %)" for a, b, p in zip(nom, gpc, pct)),
        " / ".join(f"{f(x, 2)}" for x in rel),
        f"p = {hi} ({cc['high_order_states']} states): " + " / ".join(f"{f(x, 2)}" for x in rel_hi)
        if hi and rel_hi
        else "— (> 2 000 states)",
        " / ".join(f"{100 * s / a:.1f}" if s is not None and a > 1e-12 else "—" for s, a in zip(se, nom)),
        f"{cc['samples']} ({cc['unstable']})",
        f"{tm.get('synthesis_gpc', math.nan):.1f}",
        f"{tm.get('monte_carlo', math.nan):.1f}",
        f"{tm.get('gpc_analysis', math.nan):.1f}"
        + (f" (p = {hi}: {tm[f'gpc_analysis_p{hi}']:.1f})" if hi else ""),
        f"{tm['total']:.0f}",
    ]
    return "| " + " | ".join(cells) + " |"


def gain_row(case_dir: Path, gain_path: str) -> str:
    """A given gPC gain file (e.g. `synth --uncertain-params all --order 2 --solver structured`,
    whose synthesis alone is longer than a bench run) on a finished case's flight: onboard's
    filter step over the same results segment, against that case's Monte Carlo of the nominal
    filter (the same draws: the Monte Carlo depends on the uncertain set and the seed, not on p)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.synth import synthesize_gain
    from onboard.gain_file import read_gain_file
    from study.config import synth_config
    from study.metrics import pct_reduction, var_metrics
    from study.segments import longest_segment, read_records, replay, run_on_segment

    r = json.loads((case_dir / "report.json").read_text())
    c = r["config"]
    scfg = StudyConfig(out_dir=str(case_dir), sitl="passes")
    nom = synthesize_gain(load_airframe(None), synth_config(scfg, "blockwise", nominal=True))
    _, segs = replay(read_records(str(case_dir / "flight.tlog")), nom.gain, record=True)
    seg = longest_segment(segs)
    if seg.boot_s.size != r["segment"]["steps"]:  # pragma: no cover - another flight
        raise SystemExit(f"{case_dir}: the replayed segment is not the case's")
    g = read_gain_file(gain_path)
    if list(g.meta.uncertain_set) != list(r["uncertain"]):
        raise SystemExit(f"{gain_path}: uncertain set differs from case {case_dir.name}'s")
    t0 = time.perf_counter()
    _, var = run_on_segment(g, seg)
    t_run = time.perf_counter() - t0
    nomm = r["table4"]["blockwise"]["nominal"]
    m = var_metrics(var)
    pct = pct_reduction(nomm, m)
    cells = [
        f"`{case_dir.name}` with `{Path(gain_path).name}`",
        str(len(r["uncertain"])),
        str(g.meta.order),
        str(g.extra.get("synth_config", {}).get("solver", "?")),
        str(g.n_states),
        f"{r['synthesis']['nominal']['gamma']:.4g} / {g.meta.gamma:.4g}",
        " / ".join(f"{f(a)} → {f(b)} ({f(p, 3)} %)" for a, b, p in zip(nomm["avg"], m["avg"], pct["avg"])),
        "(the case's)",
        "—",
        "(the case's)",
        f"{c['samples']} ({r['crosscheck']['unstable']})",
        f"{g.extra.get('hinf', {}).get('solve_time_s', math.nan):.0f} (H∞ solve, from the file)",
        "—",
        "—",
        f"gPC run {t_run:.0f}",
    ]
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="sitl flight seconds (default 60)")
    ap.add_argument("--samples", type=int, default=300, help="Monte Carlo draws (default 300)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", default="paper3,table3,params", help=f"comma list of {', '.join(CASES)}")
    ap.add_argument("--out-root", default="bench/out/study_more", help="study output directories")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None, help="Dask address or 'local' (default: process pool)")
    ap.add_argument("--gain-on", action="append", default=[], metavar="CASE=FILE",
                    help="also: this gPC gain file on a finished case's flight")  # fmt: skip
    ap.add_argument("--render-only", action="store_true",
                    help="do not run: the table from the report.json files under --out-root")  # fmt: skip
    a = ap.parse_args(argv)
    names = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [n for n in names if n not in CASES]
    if bad:
        print(f"bench_study_more: unknown case(s) {', '.join(bad)} ({', '.join(CASES)})", file=sys.stderr)
        return 2
    print("# The study with more uncertainty (issue #6 item 4)\n")
    when = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    where = f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, python {platform.python_version()}"
    if a.render_only:  # the settings of the runs rendered, from their own reports
        r0 = json.loads((Path(a.out_root) / names[0] / "report.json").read_text())
        when, where, c0 = r0["created_utc"], r0["machine"], r0["config"]
        a.seed, a.duration, a.samples = c0["seed"], c0["duration_s"], c0["samples"]
    print(
        f"{when} (first case), {where} (shared with other work: wall-clock times are noisy). "
        f"sitl `passes`, seed {a.seed}, {a.duration:g} s flight; "
        f"{a.samples} Monte Carlo draws (Gaussian ξ, unstable draws left out); blockwise formulation.\n"
    )
    print(
        "| Case | n ξ | p | solver | states | γ nominal / gPC | Avg variance w_N / w_E / w_D (m²/s²): "
        "nominal (MC) → gPC (reduction) | gPC analysis vs MC, Δ % (N / E / D) | same, higher order | "
        "MC std. error % | "
        "draws (unstable) | synth gPC s | MC s | gPC analysis s | total s |"
    )
    print("|" + "---|" * 15, flush=True)
    for name in names:
        case = CASES[name]
        cfg = StudyConfig(
            out_dir=str(Path(a.out_root) / name),
            sitl="passes",
            seed=a.seed,
            duration_s=a.duration,
            samples=a.samples,
            uncertain=case.get("uncertain"),
            uncertain_params=case.get("uncertain_params"),
            order=case["order"],
            solver=case["solver"],
            formulation="blockwise",
            formulations=("blockwise",),
            workers=a.workers,
            scheduler=a.scheduler,
            progress=False,
        )
        if a.render_only:
            r = json.loads((Path(cfg.out_dir) / "report.json").read_text())
        else:
            r = run_study(cfg)
        print(row(name, case, r), flush=True)
    for spec in a.gain_on:
        name, _, path = spec.partition("=")
        print(gain_row(Path(a.out_root) / name, path), flush=True)
    print(
        "\nAvg variance: Table 4's average over the results segment of the track-frame variance (w_N, "
        "w_E, w_D on the north-south segment). The nominal row is the Monte Carlo of the nominal filter "
        "over ξ; the gPC row is what the gPC filter reports for itself (Eq. 31). 'gPC analysis vs MC' is "
        "the cross-check of the nominal filter's variance at the case's order p (100 (gPC − MC) / MC); "
        "the MC standard error is the jackknife's, in % of the MC value. Timings in seconds; 'total' is "
        "the whole study (flight, both syntheses, replays, MC, gPC analyses, figures)."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
