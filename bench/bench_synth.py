#!/usr/bin/env python3
"""Synthesis time and peak memory against gPC states, per method (issue #3, BENCHMARKS.md).

Each case runs in its own subprocess (so peak RSS is the case's own) with a time limit and
OPENBLAS_NUM_THREADS set (default 1). Cases: the n_xi most uncertain Table 3 entries (by CV) at
order p, the blockwise formulation; "params" = all 22 uncertain coefficients of Table 5
(--params, the moonshot). Methods:
  riccati     dense Hamiltonian-Schur gamma-iteration (q = 1e-3 on the near-axis modes,
              eps = 1e-2), verified by the Hamiltonian-bisection norm;
  structured  the structured Riccati route (hinf/structured.py: decoupled-block bracket,
              quasi-Newton from I (x) P_j, 5 % gamma* bracket), verified by the bounded-real
              certificate (+ Hamiltonian bisection up to 600 states);
  lmi         Eq. (49)-(50), cvxpy + Clarabel, on the *same regularized problem*
              (lmi_regularize=True) so that its gamma* compares with the Riccati one.
Times: wall and CPU (user + sys of the case process, which on a shared machine is the fairer
figure; wall includes waiting for the CPU). One JSON line per case, a Markdown table at the end.

  python bench/bench_synth.py [--nxi 0 1 2 3 5 8 14] [--order 1 2 3] [--limit 600]
                              [--lmi-max 90] [--max-states 900] [--structured-max 2500]
                              [--methods riccati structured lmi] [--params] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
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
nxi, order, method = sys.argv[1], int(sys.argv[2]), sys.argv[3]
af = load_airframe(); lin = linearize(af)
if nxi == "params":
    cfg = SynthConfig(uncertain_kind="params", params=tuple(all_uncertain_params(lin)), order=order)
else:
    nxi = int(nxi)
    ents = [e for e in sorted(uncertain_entries(lin), key=lambda e: -e.cv) if (e.row, e.col) in TABLE3]
    cfg = SynthConfig(uncertain_kind="entries" if nxi else "none",
                      entries=tuple((e.row, e.col) for e in ents[:nxi]), order=order)
t0 = time.perf_counter()
design = build_design(af, cfg, lin)
t_build = time.perf_counter() - t0
if method == "structured":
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
                  "verified": r.hinf_norm_verified, "status": r.solver_status,
                  "residual": r.residual, "abscissa": r.spectral_abscissa,
                  "iterations": r.iterations, "gain_norm": r.gain_norm,
                  "diagnostics": {k: clean(v) for k, v in r.diagnostics.items()},
                  "peak_rss_mb": ru.ru_maxrss / 1024}))
"""


def run_case(nxi: int | str, order: int, method: str, limit: float, threads: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    t0 = time.perf_counter()
    base = {"n_xi": nxi, "order": order, "method": method}
    try:
        p = subprocess.run(
            [sys.executable, "-c", CASE, str(nxi), str(order), method],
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
    return dict(json.loads(p.stdout.strip().splitlines()[-1]))


def _fmt(r: dict, key: str, spec: str) -> str:
    v = r.get(key)
    return format(v, spec) if isinstance(v, int | float) else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nxi", type=int, nargs="*", default=[0, 1, 2, 3, 5, 8, 14])
    ap.add_argument("--order", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--limit", type=float, default=600.0, help="seconds per case")
    ap.add_argument("--lmi-max", type=int, default=90, help="largest state count for the LMI")
    ap.add_argument("--max-states", type=int, default=900, help="skip dense Riccati cases above this")
    ap.add_argument("--structured-max", type=int, default=2500, help="skip structured cases above this")
    ap.add_argument("--threads", type=int, default=1, help="OPENBLAS_NUM_THREADS per case")
    ap.add_argument("--methods", nargs="+", default=["riccati", "structured", "lmi"])
    ap.add_argument("--params", action="store_true", help="also the 22 uncertain coefficients (moonshot)")
    args = ap.parse_args()
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.machine()} {os.cpu_count()} cpus "
        f"python {platform.python_version()} threads {args.threads}",
        flush=True,
    )
    cases: list[tuple[int | str, int, int]] = []
    for nxi in args.nxi:
        for order in args.order if nxi else [0]:
            cases.append((nxi, order, 15 * comb(nxi + order, order)))
    if args.params:
        cases.extend(("params", order, 15 * comb(22 + order, order)) for order in args.order)
    limits = {"lmi": args.lmi_max, "riccati": args.max_states, "structured": args.structured_max}
    rows = []
    for nxi, order, states in cases:
        for method in args.methods:
            if states > limits[method] or (method == "structured" and nxi == 0):
                skipped = {"n_xi": nxi, "order": order, "method": method, "states": states,
                           "status": "not run (size limit)"}
                print(json.dumps(skipped), flush=True)
                rows.append(skipped)
                continue
            r = run_case(nxi, order, method, args.limit, args.threads)
            r.setdefault("states", states)
            print(json.dumps(r), flush=True)
            rows.append(r)
    print("\n| method | n_xi | p | states | wall (s) | CPU (s) | peak RSS (MB) | gamma* | gamma | verified "
          "| status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['method']} | {r['n_xi']} | {r['order']} | {r['states']} | {_fmt(r, 'time_s', '.1f')} | "
            f"{_fmt(r, 'cpu_s', '.1f')} | {_fmt(r, 'peak_rss_mb', '.0f')} | {_fmt(r, 'gamma_opt', '.5g')} | "
            f"{_fmt(r, 'gamma', '.5g')} | {_fmt(r, 'verified', '.5g')} | {r['status']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
