#!/usr/bin/env python3
"""gPC analysis vs Monte Carlo of the nominal filter (Eq. (55)): accuracy and speed (issue #3).

The filter is the shipped nominal gain's (Riccati route, 1.2 gamma*), run with the uncertain
entries A(7,7), A(9,7), A(11,7) on offline_synth.analysis.synthetic_flight (60 s, 50 Hz,
seed 0). Accuracy of a variance estimate = the largest relative error over Table 4's metrics
(max, RMS, average of the variance over time) of the along-track and vertical wind (the
cross-track wind has zero variance here). Times are CPU seconds of this process (one thread,
workers=1), less disturbed by other load than wall time; wall time is printed too.

Uniform xi (Legendre; same sigma) -- where both methods converge:
- reference: the gPC analysis at --ref-order (default 5), checked against a randomized QMC of
  --n-ref draws (its standard error printed);
- gPC at each order p: its time and error vs the reference;
- plain Monte Carlo: N0 = --n-mc i.i.d. draws, jackknife standard error se0 (1 sigma); the
  draws needed for a standard error equal to the gPC error, N = N0 (se0 / err_p)^2, and their
  time N / N0 * t0 -> the speed ratio "at equal accuracy";
- randomized QMC (8 scrambled Sobol replicates): the same with its replicate standard error,
  extrapolated with the convergence rate fitted between --n-qmc / 4 and --n-qmc draws.
Gaussian xi (Hermite, --hermite): gPC at each order vs a stable-draw QMC of --n-ref draws,
with the standard errors and unstable-draw counts (tail-dominated; no equal-accuracy ratio).

  python bench/bench_analysis.py [--orders 1 2 3 4] [--ref-order 5] [--n-mc 2000]
                                 [--n-qmc 2048] [--n-ref 16384] [--hermite]
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import platform
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from offline_synth import analysis as an
from offline_synth.airframe import load_airframe
from offline_synth.gpc import galerkin_system, make_basis
from offline_synth.hinf import synthesize
from offline_synth.linearize import linearize
from offline_synth.synth import SynthConfig, build_design

RATE_HZ = 50.0
COMPONENTS = (0, 2)  # along-track (N) and vertical (D) wind


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def metrics(v: an.VarianceSeries) -> np.ndarray:
    m = v.metrics()
    return np.array([m[k] for k in an.METRIC_NAMES])[:, COMPONENTS]


def rel_err(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(a / ref - 1.0).max())


def rel_se(v: an.VarianceSeries) -> float:
    assert v.metric_stderr is not None
    return float((v.metric_stderr[:, COMPONENTS] / metrics(v)).max())


def galerkin_abscissa(design: Any, K: np.ndarray, order: int) -> float:
    """max Re eig of the Galerkin system of Eq. (55) (the gPC analysis is a stable simulation
    only if this is negative)."""
    Acl0, Bin, terms = an._closed_loop_blocks(design, K)
    n = Acl0.shape[0]
    b = make_basis(design.model.n_xi, order, design.config.family)
    gs = galerkin_system(b, Acl0, terms, Bin, None, np.zeros((n, 1)), np.zeros((1, n)),
                         np.zeros((1, 1)), np.zeros((1, n)))  # fmt: skip
    return float(np.max(np.linalg.eigvals(gs.A).real))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--ref-order", type=int, default=5)
    ap.add_argument("--n-mc", type=int, default=2000)
    ap.add_argument("--n-qmc", type=int, default=2048)
    ap.add_argument("--n-ref", type=int, default=16384)
    ap.add_argument("--hermite", action="store_true", help="also the Gaussian (Hermite) table")
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()

    af = load_airframe()
    lin = linearize(af)
    nominal = build_design(af, SynthConfig(uncertain_kind="none"), lin)
    K = synthesize(nominal.problem, "riccati").K
    fl = an.synthetic_flight(nominal, np.random.default_rng(0), duration_s=args.duration, rate_hz=RATE_HZ)
    u, y = fl.u, fl.y
    print(f"# gPC analysis vs Monte Carlo ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"{platform.machine()}, {os.cpu_count()} CPU, load {os.getloadavg()[0]:.1f}, "
          f"{args.duration:g} s at {RATE_HZ:g} Hz, one thread)\n")  # fmt: skip

    design = build_design(af, SynthConfig(family="legendre"), lin)

    def gpc(p: int) -> an.VarianceSeries:
        return an.galerkin_analysis(design, K, u, y, RATE_HZ, order=p)

    def mc(n: int, sampler: str, seed: int) -> an.VarianceSeries:
        return an.monte_carlo_analysis(design, K, u, y, RATE_HZ, n, np.random.default_rng(seed),
                                       workers=1, sampler=sampler)  # fmt: skip

    ref_v, ref_cpu, _ = timed(lambda: gpc(args.ref_order))
    ref = metrics(ref_v)
    chk, chk_cpu, _ = timed(lambda: mc(args.n_ref, "sobol", 101))
    print(f"Uniform xi. Reference: gPC p = {args.ref_order} ({ref_cpu:.2f} s CPU); a randomized QMC "
          f"of {args.n_ref} draws ({chk_cpu:.1f} s CPU) differs from it by "
          f"{100 * rel_err(metrics(chk), ref):.3f} % (its standard error {100 * rel_se(chk):.3f} %).\n")

    m0, t0, w0 = timed(lambda: mc(args.n_mc, "random", 102))
    se0 = rel_se(m0)
    q_small, _, _ = timed(lambda: mc(args.n_qmc // 4, "sobol", 103))
    q1, tq1, wq1 = timed(lambda: mc(args.n_qmc, "sobol", 104))
    se_q_small, se_q1 = rel_se(q_small), rel_se(q1)
    alpha = math.log(se_q_small / se_q1) / math.log(4.0)  # se ~ N^-alpha
    print(f"Plain Monte Carlo, {args.n_mc} draws: {t0:.2f} s CPU ({w0:.2f} s wall), standard error "
          f"{100 * se0:.2f} %, error vs reference {100 * rel_err(metrics(m0), ref):.2f} %.")
    print(f"Randomized QMC, {args.n_qmc} draws: {tq1:.2f} s CPU ({wq1:.2f} s wall), standard error "
          f"{100 * se_q1:.3f} %, error vs reference {100 * rel_err(metrics(q1), ref):.3f} %; "
          f"{args.n_qmc // 4} draws: {100 * se_q_small:.3f} % -> rate N^-{alpha:.2f}.\n")  # fmt: skip

    print("| p | gPC states | gPC CPU s | gPC wall s | gPC error % | MC draws (same se) | MC CPU s | "
          "MC / gPC | QMC draws (same se) | QMC CPU s | QMC / gPC |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for p in args.orders:
        g, tg, wg = timed(functools.partial(gpc, p))
        e = rel_err(metrics(g), ref)
        n_mc = args.n_mc * (se0 / e) ** 2
        t_mc = t0 * n_mc / args.n_mc
        n_q = args.n_qmc * (se_q1 / e) ** (1.0 / alpha)
        t_q = tq1 * n_q / args.n_qmc
        states = make_basis(3, p, "legendre").n_terms * design.block_size
        print(f"| {p} | {states} | {tg:.3f} | {wg:.3f} | {100 * e:.3f} | {n_mc:,.0f} | {t_mc:,.1f} | "
              f"{t_mc / tg:,.0f}x | {n_q:,.0f} | {t_q:,.2f} | {t_q / tg:,.1f}x |")  # fmt: skip
    print("\nMC draws: N0 (se0 / error)^2; QMC draws: extrapolated with the fitted rate (a draw count "
          "below the measured ones is an extrapolation).")

    if not args.hermite:
        return
    gauss = build_design(af, SynthConfig(family="hermite"), lin)
    href, th, _ = timed(lambda: an.monte_carlo_analysis(gauss, K, u, y, RATE_HZ, args.n_ref,
                                                        np.random.default_rng(201), workers=1,
                                                        sampler="sobol"))  # fmt: skip
    hmc = an.monte_carlo_analysis(gauss, K, u, y, RATE_HZ, args.n_mc, np.random.default_rng(202), workers=1)
    r = metrics(href)
    print(f"\nGaussian xi. Stable-draw randomized QMC, {args.n_ref} draws ({th:.1f} s CPU): standard "
          f"error {100 * rel_se(href):.1f} %, {href.n_unstable} unstable draws left out. Plain MC, "
          f"{args.n_mc} draws: standard error {100 * rel_se(hmc):.1f} %, {hmc.n_unstable} unstable, "
          f"error vs the QMC {100 * rel_err(metrics(hmc), r):.1f} %.\n")  # fmt: skip
    print("| p | Galerkin max Re eig 1/s | w_N max % | w_N RMS % | w_N avg % | w_D avg % |")
    print("|---|---|---|---|---|---|")
    for p in [*args.orders, args.ref_order]:
        g = metrics(an.galerkin_analysis(gauss, K, u, y, RATE_HZ, order=p))
        d = 100 * (g / r - 1.0)
        print(f"| {p} | {galerkin_abscissa(gauss, K, p):.4f} | {d[0, 0]:+.1f} | {d[1, 0]:+.1f} | "
              f"{d[2, 0]:+.1f} | {d[2, 1]:+.1f} |")


if __name__ == "__main__":
    main()
