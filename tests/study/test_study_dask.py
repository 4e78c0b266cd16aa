"""The study past one machine (issue #6 item 5) and with physical coefficients (item 4).

- The Monte Carlo of Eq. (55) on a Dask distributed LocalCluster (2 worker processes, loopback)
  is the same, bit for bit, as in one process and on the local process pool for the same seed:
  the draws are made up front from the one Generator, the chunks depend on the draw count only
  and the chunk sums are added in chunk order (offline_synth/analysis.py). Skipped when Dask
  distributed is not installed (the optional extra `windgpc[dask]`).
- An unreachable scheduler is a one-line error with exit status 2 (study.cli contract).
- Uncertain physical coefficients move B as well as A (Eq. 55 has B_A(xi) u): the Monte Carlo
  with those terms agrees with the gPC analysis (an independent route: the Galerkin projection
  of the same B terms, Eq. 36-41), and differs from the A-only answer by far.
"""

from __future__ import annotations

import dataclasses
import socket
from concurrent.futures import Executor, Future
from typing import Any

import numpy as np
import pytest

from offline_synth import analysis as an
from offline_synth.airframe import load_airframe
from offline_synth.hinf import synthesize
from offline_synth.linearize import linearize
from offline_synth.synth import SynthConfig, build_design
from study.cli import main as cli_main

RATE_HZ = 50.0


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    af = load_airframe()
    lin = linearize(af)
    nominal = build_design(af, SynthConfig(uncertain_kind="none"), lin)
    K = synthesize(nominal.problem, "riccati").K
    flight = an.synthetic_flight(nominal, np.random.default_rng(0), duration_s=20.0, rate_hz=RATE_HZ)
    return {"af": af, "lin": lin, "K": K, "flight": flight}


class _Counting(Executor):
    """Pass-through executor that counts what it was given (the chunks did go to the cluster)."""

    def __init__(self, inner: Executor) -> None:
        self.inner = inner
        self.submitted = 0

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future[Any]:
        self.submitted += 1
        return self.inner.submit(fn, *args, **kwargs)


def test_monte_carlo_on_a_local_dask_cluster_is_bitwise_the_local_result(setup: dict[str, Any]) -> None:
    """Source of the expected value: the same Monte Carlo (seed 7, 240 Gaussian draws of the
    paper's A(7,7), A(9,7), A(11,7)) in this process and on a 2-process pool; the Dask run must
    equal both exactly (np.array_equal, not a tolerance), variance, mean and jackknife error."""
    pytest.importorskip("distributed")
    from study.executors import connect_scheduler

    design = build_design(setup["af"], SynthConfig(), setup["lin"])
    fl = setup["flight"]

    def run(**kw: Any) -> an.VarianceSeries:
        return an.monte_carlo_analysis(design, setup["K"], fl.u, fl.y, RATE_HZ, 240,
                                       np.random.default_rng(7), **kw)  # fmt: skip

    serial = run(workers=1)
    pool = run(workers=2)
    runner = connect_scheduler("local", 2)
    try:
        assert runner.n_workers == 2
        ex = _Counting(runner.executor())
        dask = run(executor=ex)
    finally:
        runner.close()
    assert ex.submitted == an._MIN_CHUNKS  # every chunk went to the cluster
    assert serial.var_m2ps2[:, 0].max() > 1e-6  # a real variance, not an all-zero comparison
    for other in (pool, dask):
        assert np.array_equal(other.var_m2ps2, serial.var_m2ps2)
        assert np.array_equal(other.mean_mps, serial.mean_mps)
        assert other.metric_stderr is not None and serial.metric_stderr is not None
        assert np.array_equal(other.metric_stderr, serial.metric_stderr)
        assert other.n_unstable == serial.n_unstable


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Any, capsys: Any) -> None:
    """CLI contract (study.cli): a loopback port nobody listens on (bound, then closed)
    gives one line on stderr, exit status 2, and nothing written."""
    pytest.importorskip("distributed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = cli_main(["--sitl", "passes", "--scheduler", f"tcp://127.0.0.1:{port}",
                   "--out", str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("study: error: cannot reach the Dask scheduler")
    assert not (tmp_path / "o").exists()


def test_monte_carlo_with_uncertain_coefficients_moves_B_and_matches_gpc(setup: dict[str, Any]) -> None:
    """C_Xde and C_mde (Table 5) enter B far more than A. Source: the gPC analysis at p = 3
    (Legendre, uniform xi: it converges; measured 0.2 % from a 512-point randomized QMC on w_N
    and w_D) against that QMC; and the same QMC with the B terms removed, which must be far
    smaller (measured 70x: the A terms of these coefficients are tiny)."""
    cfg = SynthConfig(uncertain_kind="params", params=("CXde", "Cmde"), family="legendre", order=1)
    design = build_design(setup["af"], cfg, setup["lin"])
    assert any(np.any(B != 0) for B in design.model.B_list)
    fl = setup["flight"]

    def qmc(d: Any) -> np.ndarray:
        v = an.monte_carlo_analysis(d, setup["K"], fl.u, fl.y, RATE_HZ, 512, np.random.default_rng(7),
                                    workers=1, sampler="sobol")  # fmt: skip
        return np.array([v.metrics()[m] for m in an.METRIC_NAMES])

    mc = qmc(design)
    ga = an.galerkin_analysis(design, setup["K"], fl.u, fl.y, RATE_HZ, order=3)
    g = np.array([ga.metrics()[m] for m in an.METRIC_NAMES])
    for c in (0, 2):  # w_N, w_D (the cross-track w_E has no parametric variance here)
        np.testing.assert_allclose(g[:, c], mc[:, c], rtol=0.02)
    zero_b = dataclasses.replace(design.model, B_list=tuple(np.zeros_like(B) for B in design.model.B_list))
    a_only = qmc(dataclasses.replace(design, model=zero_b))
    assert a_only[2, 0] < 0.1 * mc[2, 0]


def test_high_order_cross_check_is_lowered_to_the_state_budget() -> None:
    """Closed form: the order-p Galerkin system of n_xi variables has C(n_xi + p, p) n_a states
    (n_a = 15); the second analysis keeps the highest order <= min(p + 2, 4) within 2 000 states,
    none when that is not above p (3 entries p = 2: p = 4, 525; 14 entries p = 1: p = 2, 1 800;
    14 entries p = 2: p = 3 is 10 200, none; 22 coefficients p = 1: p = 2 is 4 140, none)."""
    from study.config import StudyConfig
    from study.montecarlo import high_order_for

    def cfg(p: int) -> StudyConfig:
        return StudyConfig(out_dir=".", sitl="passes", order=p)

    assert high_order_for(cfg(2), 3, 15) == 4
    assert high_order_for(cfg(1), 14, 15) == 2
    assert high_order_for(cfg(2), 14, 15) == 0
    assert high_order_for(cfg(1), 22, 15) == 0


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--solver", "structured", "--formulation", "exact"], "structured needs --formulation blockwise"),
        (["--uncertain-params", "CZ0,Nope"], "unknown coefficient(s) Nope"),
    ],
)
def test_bad_study_uncertainty_options_give_one_line_and_exit_2(
    tmp_path: Any, capsys: Any, extra: list[str], needle: str
) -> None:
    """CLI contract (study.cli): one line on stderr, exit status 2, nothing written."""
    rc = cli_main(["--sitl", "passes", *extra, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("study: error:") and needle in err
    assert not (tmp_path / "o").exists()
