"""Tests of offline_synth.analysis: gPC analysis of the nominal filter vs Monte Carlo (Eq. (55)).

The filter is the shipped nominal gain's (SynthConfig(uncertain_kind="none"): Riccati route,
1.2 gamma*), run with the uncertain model A(7,7), A(9,7), A(11,7) on `synthetic_flight`
(60 s at 50 Hz, seeded). Expected values come from Monte Carlo of the same equation (a
separate simulation: per draw, modal or expm ZOH), from the exact ZOH (expm) and from the
central limit theorem.

Why the 5 % comparison uses uniform xi and randomized quasi-Monte Carlo (measured; details in
the module docstring of offline_synth/analysis.py and bench/bench_analysis.py):
- with Gaussian xi the metrics are tail-dominated (near-unstable draws), a 2 000-draw Monte
  Carlo has an 8-19 % standard error and the Hermite expansion converges slowly (p = 2: -25 % on
  the w_N average variance), so no 5 % statement can be made either way; the Gaussian test
  below checks what can be checked (the unstable-draw count and the standard error);
- with uniform xi of the same sigma (Legendre) both are well defined; plain Monte Carlo with
  2 000 draws still has a 4-5.5 % standard error, randomized QMC with 2 048 draws 0.3-0.5 %;
  the gPC analysis needs order 3 for 5 % (p = 2 is 7 % low).
"""

from __future__ import annotations

import numpy as np
import pytest

from offline_synth import analysis as an
from offline_synth.airframe import load_airframe
from offline_synth.errors import ConfigError
from offline_synth.hinf import synthesize
from offline_synth.linearize import linearize
from offline_synth.synth import Design, SynthConfig, build_design

RATE_HZ = 50.0
N_MC = 2048  # >= 2 000 draws (issue #3); 8 scramblings x 256 Sobol points for the QMC


@pytest.fixture(scope="module")
def setup() -> dict:
    af = load_airframe()
    lin = linearize(af)
    nominal = build_design(af, SynthConfig(uncertain_kind="none"), lin)
    K = synthesize(nominal.problem, "riccati").K
    flight = an.synthetic_flight(nominal, np.random.default_rng(0), duration_s=60.0, rate_hz=RATE_HZ)
    return {
        "K": K,
        "flight": flight,
        "uniform": build_design(af, SynthConfig(family="legendre"), lin),
        "gauss": build_design(af, SynthConfig(family="hermite"), lin),
    }


@pytest.fixture(scope="module")
def qmc_uniform(setup: dict) -> an.VarianceSeries:
    fl = setup["flight"]
    return an.monte_carlo_analysis(setup["uniform"], setup["K"], fl.u, fl.y, RATE_HZ, N_MC,
                                   np.random.default_rng(11), workers=1, sampler="sobol")  # fmt: skip


def _metrics(v: an.VarianceSeries) -> np.ndarray:
    """(3 metrics, 3 components) array of Table 4's max, RMS, average variance."""
    m = v.metrics()
    return np.array([m[k] for k in an.METRIC_NAMES])


def test_modal_simulation_matches_expm_zoh(setup: dict) -> None:
    """Source: exact ZOH by expm of the augmented matrix (discretize.zoh) simulated step by step;
    the batched modal route must give the same wind estimate to 1e-9 relative."""
    design: Design = setup["gauss"]
    fl = setup["flight"]
    Acl0, Bin, terms = an._closed_loop_blocks(design, setup["K"])
    xis = np.random.default_rng(5).standard_normal((4, 3)) * 1.5
    A = Acl0[None] + np.einsum("dk,kij->dij", xis, np.stack(terms))
    lam, V = np.linalg.eig(A)
    inputs = np.hstack([fl.u, fl.y])
    idx = list(design.aug.wind_state_indices)
    modal = an._simulate_modal(lam, V, Bin, inputs, 1.0 / RATE_HZ, idx)
    for i in range(len(xis)):
        direct = an._simulate_direct(A[i], Bin, inputs, 1.0 / RATE_HZ, idx)
        np.testing.assert_allclose(modal[:, i], direct, rtol=0, atol=1e-9 * np.abs(direct).max())


def test_gpc_analysis_matches_monte_carlo_uniform_within_5_percent(setup: dict,
                                                                   qmc_uniform: an.VarianceSeries) -> None:
    """Source: randomized quasi-Monte Carlo of Eq. (55), 2 048 draws of uniform xi (Legendre
    design, same sigma as the paper's entries). The gPC analysis at order 3 is within 5 % on
    max, RMS and average variance of w_N and w_D; the QMC's own standard error is < 1 % so the
    5 % comparison is resolved; no draw is unstable (reported fraction 0). w_E has zero
    variance in both (the uncertain entries are longitudinal, the design decoupled)."""
    fl = setup["flight"]
    mc = qmc_uniform
    assert mc.n_samples == N_MC and mc.unstable_fraction == 0.0
    gpc = an.galerkin_analysis(setup["uniform"], setup["K"], fl.u, fl.y, RATE_HZ, order=3)
    m_mc, m_g = _metrics(mc), _metrics(gpc)
    assert mc.metric_stderr is not None
    for c in (0, 2):  # w_N, w_D
        assert np.all(mc.metric_stderr[:, c] < 0.01 * m_mc[:, c])
        np.testing.assert_array_less(np.abs(m_g[:, c] / m_mc[:, c] - 1.0), 0.05)
    scale = m_mc[0, 0]
    assert m_mc[0, 1] < 1e-12 * scale and m_g[0, 1] < 1e-12 * scale
    np.testing.assert_allclose(gpc.mean_mps, mc.mean_mps, rtol=0, atol=1e-3)  # means too


def test_gpc_analysis_converges_with_order_uniform(setup: dict, qmc_uniform: an.VarianceSeries) -> None:
    """Source: spectral convergence of the Legendre expansion of a smooth function on a bounded
    domain; the reference is the QMC above. The largest relative error of the w_N, w_D metrics
    falls by more than 2x per order from p = 1 to p = 3 (measured 30 %, 7 %, 1.4 %)."""
    fl = setup["flight"]
    ref = _metrics(qmc_uniform)[:, [0, 2]]
    errs = []
    for p in (1, 2, 3):
        g = _metrics(an.galerkin_analysis(setup["uniform"], setup["K"], fl.u, fl.y, RATE_HZ, order=p))
        errs.append(float(np.abs(g[:, [0, 2]] / ref - 1.0).max()))
    assert errs[0] > 2 * errs[1] > 4 * errs[2]
    assert errs[2] < 0.05


def test_plain_monte_carlo_standard_error_is_consistent(setup: dict, qmc_uniform: an.VarianceSeries) -> None:
    """Source: central limit theorem. A plain (i.i.d.) Monte Carlo of 2 000 uniform draws
    differs from the QMC reference by less than 4 of its jackknife standard errors, and that
    standard error is several times the QMC's (the reason the 5 % test uses QMC)."""
    fl = setup["flight"]
    mc = an.monte_carlo_analysis(setup["uniform"], setup["K"], fl.u, fl.y, RATE_HZ, 2000,
                                 np.random.default_rng(12), workers=1)  # fmt: skip
    assert mc.metric_stderr is not None and qmc_uniform.metric_stderr is not None
    m, ref = _metrics(mc)[:, [0, 2]], _metrics(qmc_uniform)[:, [0, 2]]
    se = mc.metric_stderr[:, [0, 2]]
    np.testing.assert_array_less(np.abs(m - ref), 4.0 * se)
    assert np.all(se > 3.0 * qmc_uniform.metric_stderr[:, [0, 2]])


def test_monte_carlo_gaussian_reports_unstable_draws(setup: dict) -> None:
    """Source: an independent stability check (numpy eigvals) of the same seeded draws. The
    Gaussian Monte Carlo counts the draws whose A(xi) - K C is unstable (about 1e-4 of them for
    this gain; the chunk test below has one for sure) and reports the fraction. Its jackknife
    standard error on the w_N metrics is above 5 %: with Gaussian xi a 2 000-draw comparison
    at 5 % cannot be resolved (tail-dominated metrics)."""
    design: Design = setup["gauss"]
    fl = setup["flight"]
    n = 2000
    mc = an.monte_carlo_analysis(design, setup["K"], fl.u, fl.y, RATE_HZ, n, np.random.default_rng(3),
                                 workers=1)  # fmt: skip
    xis = np.random.default_rng(3).standard_normal((n, 3))  # the same draws (`_draws`, "random")
    Acl0, _, terms = an._closed_loop_blocks(design, setup["K"])
    A = Acl0[None] + np.einsum("dk,kij->dij", xis, np.stack(terms))
    n_unstable = int(np.sum(np.linalg.eigvals(A).real.max(axis=1) >= 0.0))
    assert mc.n_samples == n and mc.n_unstable == n_unstable
    assert mc.unstable_fraction == n_unstable / n
    assert n_unstable < 0.01 * n  # measured: 41 of 400 000 Gaussian draws (1.0e-4)
    assert mc.metric_stderr is not None
    rel_se = mc.metric_stderr[:, 0] / _metrics(mc)[:, 0]
    assert np.all(rel_se > 0.05)


@pytest.mark.parametrize("include_unstable", [False, True])
def test_chunk_statistics_with_and_without_unstable_draws(setup: dict, include_unstable: bool) -> None:
    """Source: the plain sample sums of the same draws simulated one by one (expm ZOH). A chunk
    with one draw past the stability boundary (xi = (0, 3, -3.5): max Re eig +0.06 1/s) counts
    it as unstable and leaves it out, or keeps it with include_unstable (10 s: finite)."""
    design: Design = setup["gauss"]
    fl = setup["flight"]
    Acl0, Bin, terms = an._closed_loop_blocks(design, setup["K"])
    xis = np.vstack([[0.0, 3.0, -3.5], np.random.default_rng(4).standard_normal((5, 3))])
    stable = np.array([np.linalg.eigvals(Acl0 + sum(x * T for x, T in zip(xi, terms))).real.max() < 0
                       for xi in xis])  # fmt: skip
    assert not stable[0] and stable[1:].all()
    T = 500
    inputs = np.hstack([fl.u[:T], fl.y[:T]])
    idx = list(design.aug.wind_state_indices)
    dt = 1.0 / RATE_HZ
    w_ref = an._simulate_direct(Acl0, Bin, inputs, dt, idx)
    groups = np.array([0, 1, 0, 1, 0, 1])
    job = an._McJob(Acl0, Bin, terms, xis, groups, 2, inputs, dt, idx, w_ref, include_unstable)
    res = an._mc_chunk(job)
    used = np.ones(len(xis), dtype=bool) if include_unstable else stable
    dev = np.array([an._simulate_direct(Acl0 + sum(x * Tk for x, Tk in zip(xi, terms)), Bin, inputs,
                                        dt, idx) for xi in xis]) - w_ref  # fmt: skip
    assert res.n_unstable == 1
    for g in (0, 1):
        sel = used & (groups == g)
        assert res.n_used[g] == sel.sum()
        scale = np.abs(dev[sel]).max()
        np.testing.assert_allclose(res.s1[g], dev[sel].sum(axis=0), rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(res.s2[g], (dev[sel] ** 2).sum(axis=0), rtol=0, atol=1e-9 * scale**2)


def test_monte_carlo_bad_input_is_config_error(setup: dict) -> None:
    fl = setup["flight"]
    with pytest.raises(ConfigError, match="at least 2 draws"):
        an.monte_carlo_analysis(setup["gauss"], setup["K"], fl.u, fl.y, RATE_HZ, 1, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="unknown sampler"):
        an.monte_carlo_analysis(setup["gauss"], setup["K"], fl.u[:10], fl.y[:10], RATE_HZ, 4,
                                np.random.default_rng(0), workers=1, sampler="latin")  # fmt: skip
