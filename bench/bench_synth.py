#!/usr/bin/env python3
"""Synthesis time and peak memory against gPC states, per method (issues #3, #19; BENCHMARKS.md).

Each case runs in its own subprocess (so peak RSS is the case's own) with a time limit and
OPENBLAS_NUM_THREADS set (default 1). Cases: the n_xi most uncertain Table 3 entries (by CV) at
order p, the blockwise formulation; "params" = every uncertain coefficient of the MTD (22, --params);
"airframe" = every uncertain coefficient of an airframe file (--airframe FILE, e.g.
offline_synth/data/airframes/rascal110.toml). Methods:
  riccati        dense Hamiltonian-Schur gamma-iteration (q = 1e-3 on the near-axis modes,
                 eps = 1e-2), verified by the Hamiltonian-bisection norm;
  structured     the decomposed structured route (hinf/decomposed.py, issue #19): the problem split
                 exactly into independent subproblems, each solved densely (<= 300 states) or
                 iteratively (hinf/iterative.py), verified per block by the bounded-real certificate
                 (+ Hamiltonian bisection when every block has <= 600 states);
  structured_iterative  the same with the iterative solver for every subproblem above 60 states
                 (to compare its gamma* with the dense route's where that runs);
  structured_v1  today's route before issue #19 (hinf/structured.py: one-piece quasi-Newton from
                 I (x) P_j, 5 % gamma* bracket, dense certificate), kept for same-run baselines;
  lmi            Eq. (49)-(50), cvxpy + Clarabel, on the *same regularized problem*.
Times: wall and CPU (user + sys of the case process, which on a shared machine is the fairer
figure; wall includes waiting for the CPU); the load average before and after each case. One JSON
line per case, a Markdown table at the end.

  python bench/bench_synth.py [--nxi 0 1 2 3 5 8 14] [--order 1 2 3] [--limit 600]
                              [--lmi-max 90] [--max-states 900] [--v1-max 2500] [--structured-max N]
                              [--methods riccati structured structured_iterative structured_v1 lmi]
                              [--params]
                              [--airframe FILE] [--threads 1]
  python bench/bench_synth.py --gamma-question docs/figures/synth-gamma-decomposition.png

--gamma-question: the gamma* of every distinct subproblem of the p = 2 cases of BENCHMARKS.md
(Table 3 entries by CV, the paper's three, the 22 coefficients), the subproblem that sets gamma*
and ||K|| at gamma = 1.06401 (the value the v1 route reported for 14 entries and for 22
coefficients), printed and drawn (matplotlib).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from math import comb

CASE = r"""
import json, math, resource, sys, time
t_start = time.perf_counter()
from offline_synth.airframe import load_airframe
from offline_synth.linearize import linearize, uncertain_entries
from offline_synth.report import TABLE3
from offline_synth.synth import SynthConfig, build_design, kronecker_design
from offline_synth.uncertainty import all_uncertain_params
from offline_synth.hinf import synthesize
from offline_synth.hinf.synthesize import synthesize_kronecker
from offline_synth.hinf.decomposed import synthesize_decomposed
nxi, order, method, airframe = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4] or None
af = load_airframe(airframe); lin = linearize(af)
if nxi in ("params", "airframe"):
    cfg = SynthConfig(uncertain_kind="params", params=tuple(all_uncertain_params(lin)), order=order)
else:
    nxi = int(nxi)
    ents = [e for e in sorted(uncertain_entries(lin), key=lambda e: -e.cv) if (e.row, e.col) in TABLE3]
    cfg = SynthConfig(uncertain_kind="entries" if nxi else "none",
                      entries=tuple((e.row, e.col) for e in ents[:nxi]), order=order)
t0 = time.perf_counter()
design = build_design(af, cfg, lin)
t_build = time.perf_counter() - t0
extra = {}
if method in ("structured", "structured_iterative"):
    dense_max = 300 if method == "structured" else 60
    out = synthesize_decomposed(kronecker_design(design), cfg.gamma_factor, cfg.q_reg, cfg.eps_reg,
                                problem=design.problem, dense_max=dense_max)
    r = out.result
    extra = {"sets_gamma": out.sets_gamma,
             "subproblems": [{"label": s.label, "copies": s.copies, "states": s.n_terms * s.n_block_states,
                              "method": s.method, "gamma_star": s.gamma_star, "gain_norm": s.gain_norm,
                              "steps": s.steps, "time_s": s.time_s} for s in out.subproblems]}
elif method == "structured_v1":
    r = synthesize_kronecker(kronecker_design(design), cfg.gamma_factor, cfg.q_reg, cfg.eps_reg,
                             problem=design.problem)
else:
    r = synthesize(design.problem, method, cfg.gamma_factor, cfg.q_reg, cfg.eps_reg,
                   lmi_regularize=True, lmi_max_states=10**6)
dt = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_SELF)
clean = lambda x: x if isinstance(x, float) and math.isfinite(x) else None
print(json.dumps({"n_xi": nxi, "order": order, "method": method,
                  "states": design.problem.n_states, "time_s": dt, "build_s": t_build,
                  "cpu_s": ru.ru_utime + ru.ru_stime, "route_s": r.solve_time_s,
                  "gamma_opt": r.gamma_opt, "gamma": r.gamma,
                  "certified": clean(r.diagnostics.get("certificate_bound", math.nan)),
                  "verified": r.hinf_norm_verified, "status": r.solver_status,
                  "residual": r.residual, "abscissa": r.spectral_abscissa,
                  "iterations": r.iterations, "gain_norm": r.gain_norm,
                  "diagnostics": {k: clean(v) for k, v in r.diagnostics.items()},
                  "peak_rss_mb": ru.ru_maxrss / 1024, **extra}))
"""


def run_case(nxi: int | str, order: int, method: str, limit: float, threads: int, airframe: str) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    t0 = time.perf_counter()
    base = {"n_xi": nxi, "order": order, "method": method, "load_before": os.getloadavg()[0]}
    try:
        p = subprocess.run(
            [sys.executable, "-c", CASE, str(nxi), str(order), method, airframe],
            capture_output=True,
            text=True,
            timeout=limit,
            env=env,
        )
    except subprocess.TimeoutExpired:
        return {**base, "status": f"timeout {limit:.0f} s", "time_s": limit}
    if p.returncode != 0:
        err = (p.stderr.strip().splitlines() or ["?"])[-1]
        return {**base, "status": f"failed: {err}", "time_s": time.perf_counter() - t0}
    out = dict(json.loads(p.stdout.strip().splitlines()[-1]))
    return {**base, **out, "load_after": os.getloadavg()[0]}


def _fmt(r: dict, key: str, spec: str) -> str:
    v = r.get(key)
    return format(v, spec) if isinstance(v, int | float) else "-"


def _states(nxi: int | str, order: int, airframe: str) -> int:
    if nxi == "airframe":
        from offline_synth.airframe import load_airframe
        from offline_synth.linearize import linearize
        from offline_synth.uncertainty import all_uncertain_params

        n = len(all_uncertain_params(linearize(load_airframe(airframe))))
        return 15 * comb(n + order, order)
    return 15 * comb((22 if nxi == "params" else int(nxi)) + order, order)


def benchmark(args: argparse.Namespace) -> int:
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.machine()} {os.cpu_count()} cpus "
        f"python {platform.python_version()} threads {args.threads} load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    cases: list[tuple[int | str, int]] = []
    for nxi in args.nxi:
        for order in args.order if nxi else [0]:
            cases.append((nxi, order))
    if args.params:
        cases.extend(("params", order) for order in args.order)
    if args.airframe:
        cases.extend(("airframe", order) for order in args.order)
    limits = {"lmi": args.lmi_max, "riccati": args.max_states, "structured_v1": args.v1_max,
              "structured": args.structured_max, "structured_iterative": args.structured_max}  # fmt: skip
    rows = []
    for nxi, order in cases:
        states = _states(nxi, order, args.airframe or "")
        for method in args.methods:
            if states > limits[method] or (method.startswith("structured") and nxi == 0):
                skipped = {"n_xi": nxi, "order": order, "method": method, "states": states,
                           "status": "not run (size limit)"}  # fmt: skip
                print(json.dumps(skipped), flush=True)
                rows.append(skipped)
                continue
            r = run_case(nxi, order, method, args.limit, args.threads, args.airframe or "")
            r.setdefault("states", states)
            print(json.dumps(r), flush=True)
            rows.append(r)
    print("\n| method | n_xi | p | states | wall (s) | CPU (s) | peak RSS (MB) | gamma* | gamma | certified "
          "| verified | load | status |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        load = f"{r['load_before']:.1f}-{r.get('load_after', math.nan):.1f}" if "load_before" in r else "-"
        print(
            f"| {r['method']} | {r['n_xi']} | {r['order']} | {r['states']} | {_fmt(r, 'time_s', '.1f')} | "
            f"{_fmt(r, 'cpu_s', '.1f')} | {_fmt(r, 'peak_rss_mb', '.0f')} | {_fmt(r, 'gamma_opt', '.6g')} | "
            f"{_fmt(r, 'gamma', '.6g')} | {_fmt(r, 'certified', '.6g')} | {_fmt(r, 'verified', '.6g')} | "
            f"{load} | {r['status']} |"
        )
    return 0


# ------------------------------------------------------------------------------------------
# the gamma question (issue #19 item 2)

V1_GAMMA_OP = 1.06401  # the operating gamma the v1 route reported for 14 entries and 22 coefficients


def gamma_question(path: str) -> int:
    from offline_synth.airframe import load_airframe
    from offline_synth.hinf.decomposed import synthesize_decomposed
    from offline_synth.linearize import linearize, uncertain_entries
    from offline_synth.report import TABLE3
    from offline_synth.synth import SynthConfig, build_design, kronecker_design
    from offline_synth.uncertainty import PAPER_ENTRIES, all_uncertain_params

    af = load_airframe()
    lin = linearize(af)
    ents = [e for e in sorted(uncertain_entries(lin), key=lambda e: -e.cv) if (e.row, e.col) in TABLE3]
    cases: list[tuple[str, SynthConfig]] = []
    for n in (1, 2, 3, 5, 8, 14):
        cases.append((f"{n} entries", SynthConfig(entries=tuple((e.row, e.col) for e in ents[:n]), order=2)))
    cases.append(("paper's 3", SynthConfig(entries=PAPER_ENTRIES, order=2)))
    cases.append(("22 coeff.", SynthConfig(uncertain_kind="params", params=tuple(all_uncertain_params(lin)),
                                           order=2)))  # fmt: skip
    rows = []
    print("| case | states | longitudinal xi | lateral xi | gamma* (max) | set by | long. p=2 | lat. p=2 "
          f"| ||K|| at gamma {V1_GAMMA_OP} | time (s) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, cfg in cases:
        d = build_design(af, cfg, lin)
        kp = kronecker_design(d)
        t0 = time.perf_counter()
        out = synthesize_decomposed(kp, problem=d.problem)
        dt = time.perf_counter() - t0
        at_v1 = synthesize_decomposed(kp, V1_GAMMA_OP / out.result.gamma_opt, problem=d.problem)
        subs = [(s.n_block_states, s.n_terms, s.n_variables, s.gamma_star) for s in out.subproblems]
        long_x = max((s[2] for s in subs if s[0] == 8), default=0)
        lat_x = max((s[2] for s in subs if s[0] == 7), default=0)
        top_long = max((s[3] for s in subs if s[0] == 8 and s[1] == comb(long_x + 2, 2)), default=math.nan)
        top_lat = max((s[3] for s in subs if s[0] == 7 and s[1] == comb(lat_x + 2, 2)), default=math.nan)
        rows.append((name, subs, out.result.gamma_opt, at_v1.result.gain_norm))
        print(f"| {name} | {d.problem.n_states} | {long_x} | {lat_x} | {out.result.gamma_opt:.6f} | "
              f"{out.sets_gamma} | {top_long:.6f} | {top_lat:.6f} | {at_v1.result.gain_norm:.2f} | "
              f"{dt:.1f} |", flush=True)  # fmt: skip
    from offline_synth.hinf.structured import block_gamma_star, regularize

    first = kronecker_design(build_design(af, cases[0][1], lin))
    g_dec = block_gamma_star(regularize(first, 1e-3, 1e-2)[0])[1]
    _gamma_figure(path, rows, g_dec * 1.001)
    print(f"figure: {path}")
    return 0


def _gamma_figure(path: str, rows: list, grid0: float) -> None:
    """Panel a: gamma* of every distinct subproblem per case, the max, the v1 route's bracket grid
    grid0 x 1.3^(m/8) (grid0 = 1.001 x the decoupled gamma*); panel b: ||K|| at V1_GAMMA_OP."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [3, 1.3]})
    g_dec = grid0
    for m in range(0, 20):
        level = g_dec * 1.3 ** (m / 8)
        ax.axhline(level, color="0.85", lw=0.6, zorder=0)
    ax.axhline(V1_GAMMA_OP / 1.2, color="0.5", lw=1.0, ls="--", zorder=0,
               label="v1 route's reported gamma* for 5, 8, 14 entries and 22 coeff. (0.8867)")  # fmt: skip
    for i, (_name, subs, g_star, _k) in enumerate(rows):
        for nb, n_terms, _nx, g in subs:
            colour = "tab:blue" if nb == 8 else "tab:orange"
            ax.scatter(i + (-0.12 if nb == 8 else 0.12), g, s=12 + 8 * math.log2(n_terms * nb), color=colour,
                       alpha=0.75, edgecolor="k", lw=0.3, zorder=3)  # fmt: skip
        ax.plot([i - 0.3, i + 0.3], [g_star, g_star], color="k", lw=2, zorder=4)
    ax.scatter([], [], color="tab:blue", label="longitudinal subproblems (X_N X_D theta u w q, wind N D)")
    ax.scatter([], [], color="tab:orange", label="lateral subproblems (X_E phi psi v p r, wind E)")
    ax.plot([], [], color="k", lw=2, label="gamma* of the whole = max (Eq. D1)")
    ax.set_xticks(range(len(rows)), [r[0] for r in rows], rotation=20)
    ax.set_ylabel("gamma* (blockwise, p = 2, Hermite)")
    ax.set_title("gamma* of every distinct subproblem (marker size ~ log states); grey: the v1 bracket grid")
    ax.legend(fontsize=7, loc="upper left")
    bx.bar(range(len(rows)), [r[3] for r in rows], color="0.6")
    bx.set_xticks(range(len(rows)), [r[0] for r in rows], rotation=60, fontsize=7)
    bx.set_ylim(40, 65)
    bx.set_title(f"||K|| at gamma = {V1_GAMMA_OP}", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=130)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nxi", type=int, nargs="*", default=[0, 1, 2, 3, 5, 8, 14])
    ap.add_argument("--order", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--limit", type=float, default=600.0, help="seconds per case")
    ap.add_argument("--lmi-max", type=int, default=90, help="largest state count for the LMI")
    ap.add_argument("--max-states", type=int, default=900, help="skip dense Riccati cases above this")
    ap.add_argument("--v1-max", type=int, default=2500, help="skip structured_v1 cases above this")
    ap.add_argument("--structured-max", type=int, default=10**6, help="skip structured cases above this")
    ap.add_argument("--threads", type=int, default=1, help="OPENBLAS_NUM_THREADS per case")
    methods = ["riccati", "structured", "structured_iterative", "structured_v1", "lmi"]
    ap.add_argument("--methods", nargs="+", default=["riccati", "structured", "structured_v1", "lmi"],
                    choices=methods)  # fmt: skip
    ap.add_argument("--params", action="store_true", help="also every uncertain coefficient of the MTD (22)")
    ap.add_argument("--airframe", metavar="FILE", help="also every uncertain coefficient of this airframe")
    ap.add_argument("--gamma-question", metavar="FIG", help="the gamma analysis (see above), figure to FIG")
    args = ap.parse_args()
    if args.gamma_question:
        return gamma_question(args.gamma_question)
    return benchmark(args)


if __name__ == "__main__":
    sys.exit(main())
