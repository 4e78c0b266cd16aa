#!/usr/bin/env python3
"""Synthesis time and peak memory against gPC states, per method (issue #3, BENCHMARKS.md).

Each case runs in its own subprocess (so peak RSS is the case's own) with a time limit and
OPENBLAS_NUM_THREADS set (default 1: on this shared 2-core machine one thread was 4x faster
than two at 675 states). Cases: the n_xi most uncertain Table 3 entries (by CV) at order p, the
blockwise formulation, Riccati always (q = 1e-3 on the near-axis modes, eps = 1e-2), the LMI
where n <= --lmi-max, solved on the *same regularized problem* (lmi_regularize=True) so that
the two gamma* are comparable (like with like). One JSON line per case, a Markdown table at
the end.

  python bench/bench_synth.py [--nxi 0 1 2 3 5 8 14] [--order 1 2 3] [--limit 600]
                              [--lmi-max 60] [--max-states 900] [--threads 1]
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
import json, resource, sys, time
t_start = time.perf_counter()
from offline_synth.airframe import load_airframe
from offline_synth.linearize import linearize, uncertain_entries
from offline_synth.report import TABLE3
from offline_synth.synth import SynthConfig, build_design
from offline_synth.hinf import synthesize
nxi, order, method = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
af = load_airframe(); lin = linearize(af)
ents = [e for e in sorted(uncertain_entries(lin), key=lambda e: -e.cv) if (e.row, e.col) in TABLE3]
cfg = SynthConfig(uncertain_kind="entries" if nxi else "none",
                  entries=tuple((e.row, e.col) for e in ents[:nxi]), order=order, method=method)
t0 = time.perf_counter()
design = build_design(af, cfg, lin)
t_build = time.perf_counter() - t0
r = synthesize(design.problem, method, cfg.gamma_factor, cfg.q_reg, cfg.eps_reg,
               lmi_regularize=True, lmi_max_states=10**6)
dt = time.perf_counter() - t0
print(json.dumps({"n_xi": nxi, "order": order, "method": method,
                  "states": design.problem.n_states, "time_s": dt, "build_s": t_build,
                  "route_s": r.solve_time_s, "gamma_opt": r.gamma_opt, "gamma": r.gamma,
                  "verified": r.hinf_norm_verified, "status": r.solver_status,
                  "iterations": r.iterations, "gain_norm": r.gain_norm,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_case(nxi: int, order: int, method: str, limit: float, threads: int) -> dict:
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
    ap.add_argument("--nxi", type=int, nargs="+", default=[0, 1, 2, 3, 5, 8, 14])
    ap.add_argument("--order", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--limit", type=float, default=600.0, help="seconds per case")
    ap.add_argument("--lmi-max", type=int, default=60, help="largest state count for the LMI")
    ap.add_argument("--max-states", type=int, default=900, help="skip Riccati cases above this")
    ap.add_argument("--threads", type=int, default=1, help="OPENBLAS_NUM_THREADS per case")
    ap.add_argument("--methods", nargs="+", default=["riccati", "lmi"])
    args = ap.parse_args()
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.machine()} {os.cpu_count()} cpus "
        f"python {platform.python_version()} threads {args.threads}",
        flush=True,
    )
    rows = []
    for nxi in args.nxi:
        for order in args.order if nxi else [0]:
            states = 15 * comb(nxi + order, order)
            for method in args.methods:
                if method == "lmi" and states > args.lmi_max:
                    continue
                if method == "riccati" and states > args.max_states:
                    continue
                r = run_case(nxi, order, method, args.limit, args.threads)
                r.setdefault("states", states)
                print(json.dumps(r), flush=True)
                rows.append(r)
    print("\n| n_xi | p | states | method | time (s) | peak RSS (MB) | gamma* | verified | status |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['n_xi']} | {r['order']} | {r['states']} | {r['method']} | {_fmt(r, 'time_s', '.2f')} | "
            f"{_fmt(r, 'peak_rss_mb', '.0f')} | {_fmt(r, 'gamma_opt', '.5g')} | "
            f"{_fmt(r, 'verified', '.5g')} | {r['status']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
