"""The nominal filter over xi (Eq. 55): its Monte Carlo, and its gPC analysis as a cross-check.

The statistics come from offline_synth.analysis (`monte_carlo_analysis`, `galerkin_analysis`);
here the study picks the draws (seeded by the study's seed), the executor, and a second,
higher-order gPC analysis: with Gaussian xi the metrics are tail-dominated and the Hermite
expansion converges slowly (offline_synth/analysis.py), so p = 2 alone can sit 20 % off.
`mc_trajectories` draws a few trajectories for Fig. 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from study.config import StudyConfig
from study.executors import DaskRunner
from study.segments import SegmentData
from study.timer import Timer

if TYPE_CHECKING:
    from offline_synth.analysis import VarianceSeries
    from offline_synth.synth import Design


@dataclass(frozen=True)
class CrossCheck:
    """The nominal filter on the results segment: Monte Carlo (mc), gPC analysis at the study's
    order (ga) and at p_hi (ga_hi; None when p_hi is 0), and Fig. 3's trajectories (NED)."""

    mc: VarianceSeries
    ga: VarianceSeries
    p_hi: int
    ga_hi: VarianceSeries | None
    trajectories: np.ndarray
    n_a: int  # states of the filter (one gPC coefficient block)


def high_order_for(cfg: StudyConfig, n_xi: int, n_a: int) -> int:
    """The order of the second gPC analysis: the requested one (default min(order + 2, 4)),
    lowered until its Galerkin system has <= high_order_max_states states (C(n_xi + p, p) n_a);
    0 (none) when that leaves no order above cfg.order (14 entries at p = 2: p = 3 is 10 200)."""
    p = cfg.high_order if cfg.high_order is not None else min(cfg.order + 2, 4)
    while p > cfg.order and math.comb(n_xi + p, p) * n_a > cfg.high_order_max_states:
        p -= 1
    return p if p > cfg.order or (cfg.high_order is not None and p == cfg.high_order) else 0


def cross_check(
    cfg: StudyConfig,
    design: Design,
    K_nom: np.ndarray,
    seg: SegmentData,
    rate: float,
    tm: Timer,
    runner: DaskRunner | None,
) -> CrossCheck:
    """Monte Carlo of Eq. (55) (cfg.samples draws, seed cfg.seed) and the gPC analyses of the
    nominal filter with gain K_nom on the segment's perturbations, each step timed in tm."""
    from offline_synth.analysis import galerkin_analysis, monte_carlo_analysis

    rng = np.random.default_rng(cfg.seed)
    mc = tm.run(
        "monte_carlo",
        lambda: monte_carlo_analysis(
            design, K_nom, seg.du, seg.dy, rate, cfg.samples, rng, workers=cfg.workers,
            progress=cfg.progress, executor=None if runner is None else runner.executor(),
        ),
    )  # fmt: skip
    ga = tm.run("gpc_analysis", lambda: galerkin_analysis(design, K_nom, seg.du, seg.dy, rate))
    n_a = int(design.aug.A.shape[0])
    p_hi = high_order_for(cfg, design.model.n_xi, n_a)
    ga_hi = (
        tm.run(
            f"gpc_analysis_p{p_hi}",
            lambda: galerkin_analysis(design, K_nom, seg.du, seg.dy, rate, order=p_hi),
        )
        if p_hi
        else None
    )
    traj = mc_trajectories(design, K_nom, seg, rate, cfg.n_trajectories, np.random.default_rng([cfg.seed, 3]))
    return CrossCheck(mc, ga, p_hi, ga_hi, traj, n_a)


def mc_trajectories(
    design: Design, K: np.ndarray, seg: SegmentData, rate_hz: float, n: int, rng: np.random.Generator
) -> np.ndarray:
    """A few Monte Carlo trajectories of Eq. (55) for Fig. 3 (the statistics come from
    offline_synth.analysis): (n_stable, T, 3) mean wind, NED. Unstable draws are skipped."""
    from offline_synth.discretize import zoh

    aug = design.aug
    n_a = aug.A.shape[0]
    terms = []
    for Ak in design.model.A_list:
        Tk = np.zeros((n_a, n_a))
        Tk[: Ak.shape[0], : Ak.shape[1]] = Ak
        terms.append(Tk)
    A0 = aug.A - K @ aug.C
    Bin = np.hstack([aug.B, K])
    bterms = []  # [B_k, 0]: physical coefficients move B too (Eq. 55: B_A(xi) u)
    for Bk in design.model.B_list:
        Tb = np.zeros_like(Bin)
        Tb[: Bk.shape[0], : Bk.shape[1]] = Bk
        bterms.append(Tb)
    inputs = np.hstack([seg.du, seg.dy])
    idx = list(aug.wind_state_indices)
    out = []
    for _ in range(n):
        xi = (
            rng.standard_normal(len(terms))
            if design.config.family == "hermite"
            else rng.uniform(-1, 1, len(terms))
        )
        A = A0 + sum((x * Tk for x, Tk in zip(xi, terms)), np.zeros_like(A0))
        if np.max(np.linalg.eigvals(A).real) >= 0.0:
            continue
        B = Bin + sum((x * Tb for x, Tb in zip(xi, bterms)), np.zeros_like(Bin))
        Phi, Gam = zoh(A, B, 1.0 / rate_hz)
        forcing = inputs @ Gam.T
        x = np.zeros(n_a)
        w = np.empty((inputs.shape[0], 3))
        for k in range(inputs.shape[0]):
            x = Phi @ x + forcing[k]
            w[k] = seg.R_ned_from_track @ x[idx]
        out.append(w)
    return np.stack(out) if out else np.zeros((0, inputs.shape[0], 3))
