#!/usr/bin/env python3
"""Synthesis time and peak memory against gPC states, per method (issue #3, BENCHMARKS.md).

Each case runs in its own subprocess (so peak RSS is the case's own) with a time limit.
Cases: the n_xi most uncertain Table 3 entries (by CV) at order p, Riccati always, the LMI where
n <= --lmi-max. Prints one JSON line per case and a Markdown table at the end.

  python bench/bench_synth.py [--nxi 1 2 3 5 8 14] [--order 1 2 3] [--limit 600] [--lmi-max 60]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time

CASE = r"""
import json, resource, sys, time
from offline_synth.airframe import load_airframe
from offline_synth.linearize import linearize, uncertain_entries
from offline_synth.synth import SynthConfig, synthesize_gain
nxi, order, method = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
af = load_airframe(); lin = linearize(af)
ents = sorted(uncertain_entries(lin), key=lambda e: -e.cv)
from offline_synth.report import TABLE3
ents = [e for e in ents if (e.row, e.col) in TABLE3][:nxi]
cfg = SynthConfig(uncertain_kind="entries" if nxi else "none",
                  entries=tuple((e.row, e.col) for e in ents), order=order, method=method)
t0 = time.perf_counter()
out = synthesize_gain(af, cfg, lin)
dt = time.perf_counter() - t0
r = out.result
print(json.dumps({"n_xi": nxi, "order": order, "method": method,
                  "states": out.design.problem.n_states, "time_s": dt,
                  "solve_time_s": r.solve_time_s, "gamma_opt": r.gamma_opt, "gamma": r.gamma,
                  "verified": r.hinf_norm_verified, "status": r.solver_status,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def run_case(nxi: int, order: int, method: str, limit: float) -> dict:
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            [sys.executable, "-c", CASE, str(nxi), str(order), method],
            capture_output=True,
            text=True,
            timeout=limit,
        )
    except subprocess.TimeoutExpired:
        return {"n_xi": nxi, "order": order, "method": method, "status": f"timeout {limit:.0f} s"}
    if p.returncode != 0:
        err = (p.stderr.strip().splitlines() or ["?"])[-1]
        return {
            "n_xi": nxi,
            "order": order,
            "method": method,
            "status": f"failed: {err}",
            "time_s": time.perf_counter() - t0,
        }
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nxi", type=int, nargs="+", default=[0, 1, 2, 3, 5, 8, 14])
    ap.add_argument("--order", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--limit", type=float, default=600.0, help="seconds per case")
    ap.add_argument("--lmi-max", type=int, default=60, help="largest state count for the LMI")
    args = ap.parse_args()
    from math import comb

    rows = []
    print(
        f"# {time.strftime('%Y-%m-%d')} {platform.machine()} {platform.processor() or ''} "
        f"python {platform.python_version()}",
        flush=True,
    )
    for nxi in args.nxi:
        for order in args.order if nxi else [0]:
            states = 15 * comb(nxi + order, order)
            for method in ("riccati", "lmi"):
                if method == "lmi" and states > args.lmi_max:
                    continue
                r = run_case(nxi, order, method, args.limit)
                r.setdefault("states", states)
                print(json.dumps(r), flush=True)
                rows.append(r)
    print("\n| n_xi | p | states | method | time (s) | peak RSS (MB) | gamma* | status |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['n_xi']} | {r['order']} | {r['states']} | {r['method']} | "
            f"{r.get('time_s', float('nan')):.2f} | {r.get('peak_rss_mb', float('nan')):.0f} | "
            f"{r.get('gamma_opt', float('nan')):.5g} | {r['status']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
