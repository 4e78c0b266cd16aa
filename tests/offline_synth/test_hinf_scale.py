"""gPC synthesis at scale (issue #19): the exact decomposition of the blockwise problem, the
gamma question, the decomposed structured route and its iterative solver.

The MTD's linearization at straight and level flight splits into a longitudinal set (X_N, X_D,
theta, u, w, q, the north and down wind states) and a lateral set (X_E, phi, psi, v, p, r, the
east wind state); each uncertain entry or coefficient acts on one of them, a control derivative
on neither (its dA/dtheta is 0). The blockwise gPC problem is then a direct sum of independent
filtering problems (hinf/decompose.py) and gamma* is their maximum.
"""

from __future__ import annotations

import math
from math import comb
from pathlib import Path

import numpy as np
import pytest

from offline_synth.airframe import load_airframe
from offline_synth.cli import main as synth_main
from offline_synth.discretize import discretize_observer
from offline_synth.hinf import HinfResult, gamma_iteration, solve_filter_riccati, synthesize
from offline_synth.hinf.decompose import decompose, permutation_check
from offline_synth.hinf.decomposed import synthesize_decomposed
from offline_synth.hinf.iterative import IterativeSubSolver
from offline_synth.hinf.structured import (
    KroneckerProblem,
    regularize,
    synthesize_structured,
)
from offline_synth.linearize import Linearization, linearize
from offline_synth.synth import Design, SynthConfig, build_design, discretize_by_blocks, kronecker_design

LONG = ((11, 7), (7, 7))  # q-dot and u-dot rows of u: longitudinal (1-based A entries, Table 3)
LAT = (8, 10)  # v-dot row, p column: lateral
LONG_EXTRA = (9, 7)  # w-dot row of u: longitudinal


@pytest.fixture(scope="module")
def mtd() -> tuple[object, Linearization]:
    af = load_airframe()
    return af, linearize(af)


@pytest.fixture(scope="module")
def designs(mtd: tuple[object, Linearization]) -> dict[str, Design]:
    af, lin = mtd
    cases = {
        "long2": LONG,
        "long2+lat": (*LONG, LAT),
        "long2+long": (*LONG, LONG_EXTRA),
        "long_pair": ((11, 7), LONG_EXTRA),
    }
    return {k: build_design(af, SynthConfig(entries=e, order=2), lin) for k, e in cases.items()}  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def dense(designs: dict[str, Design]) -> dict[str, HinfResult]:
    """The dense route (Hamiltonian-Schur gamma-iteration, rel 1e-4, verified norm) on each."""
    return {k: synthesize(d.problem, "riccati") for k, d in designs.items()}


def test_blockwise_problem_is_the_direct_sum_of_its_subproblems(designs: dict[str, Design]) -> None:
    """Source: decompose.py facts 1-2. With two longitudinal entries and one lateral at p = 2 the
    longitudinal set splits by the lateral variable's degree beta (C(1 + 2, 2) = 3 subproblems, of
    orders 2, 1, 0), the lateral set by the two longitudinal variables' (C(2 + 2, 2) = 6); rebuilt
    as a direct sum the subproblems give the dense problem exactly (0, not a tolerance)."""
    kp = kronecker_design(designs["long2+lat"])
    subs = decompose(kp)
    by_set: dict[int, list[int]] = {}
    for s in subs:
        by_set.setdefault(int(s.states.size), []).append(int(s.terms.size))
    assert sorted(by_set[8]) == sorted([comb(2 + q, q) for q in (2, 1, 0)])  # 6, 3, 1 terms
    assert sorted(by_set[7]) == sorted([comb(1 + 2 - b, 2 - b) for b in (0, 1, 1, 2, 2, 2)])
    assert sum(s.n_states for s in subs) == kp.n_states
    assert permutation_check(kp, subs) == 0.0


def test_lateral_entries_leave_gamma_star_unchanged_longitudinal_ones_raise_it(
    designs: dict[str, Design], dense: dict[str, HinfResult]
) -> None:
    """The gamma question (issue #19). Source: the dense route on the whole problem. Adding the
    lateral entry A(8,10) (90 -> 150 states) leaves gamma* equal within the two bisections'
    tolerance (rel 1e-4 each): the longitudinal subproblem sets it (Eq. (D1)). Adding the
    longitudinal A(9,7) instead raises it by > 20 %: the uncertainty reaches the synthesis. The
    decomposed route's gamma* (max over subproblems) equals the dense one within 2e-4."""
    g = {k: r.gamma_opt for k, r in dense.items()}
    assert abs(g["long2+lat"] / g["long2"] - 1.0) <= 2e-4
    assert g["long2+long"] > 1.2 * g["long2"]
    for key in ("long2", "long2+lat", "long2+long"):
        out = synthesize_decomposed(kronecker_design(designs[key]), problem=designs[key].problem)
        assert abs(out.result.gamma_opt / g[key] - 1.0) <= 2e-4
        assert out.sets_gamma.startswith(f"{comb(2 + 2 + (key == 'long2+long'), 2)} terms x 8 states")


def test_old_route_reports_one_value_for_different_gamma_stars(
    designs: dict[str, Design], dense: dict[str, HinfResult]
) -> None:
    """Why BENCHMARKS showed gamma 1.064 for 14 entries and for 22 coefficients: the one-piece
    structured route (structured_v1) brackets gamma* on the grid g_dec 1.001 x 1.3^(m/8)
    (x 1.3 steps, three geometric bisections to 5 %), g_dec = sqrt(2) gamma0* at p = 2 for every
    Hermite case. Source: the dense route -- two problems whose gamma* differ by 0.2 % (both in the
    grid cell m = 14) get the same v1 value 1.3^(14/8) g_dec 1.001 = 0.8867, 1.2 x = 1.06401."""
    a, b = designs["long_pair"], designs["long2+long"]
    assert dense["long_pair"].gamma_opt / dense["long2+long"].gamma_opt - 1.0 > 1e-3
    v1 = [synthesize_structured(kronecker_design(d))[0] for d in (a, b)]
    assert v1[0].gamma_opt == v1[1].gamma_opt
    g_dec = v1[0].diagnostics["gamma_star_decoupled"]
    assert math.isclose(v1[0].gamma_opt, g_dec * 1.001 * 1.3 ** (14 / 8), rel_tol=1e-12)
    assert math.isclose(1.2 * v1[0].gamma_opt, 1.06401, rel_tol=1e-5)
    assert math.isclose(g_dec, math.sqrt(2) * dense_nominal_gamma(a), rel_tol=2e-4)


def dense_nominal_gamma(design: Design) -> float:
    """gamma0* of one block (the nominal 15-state problem, blockwise regularization)."""
    kp, _ = regularize(kronecker_design(design), 1e-3, 1e-2)
    return gamma_iteration(kp.block_problem(1.0), rel_tol=1e-5).gamma_opt


def test_decomposed_route_gives_the_dense_route_gain(
    designs: dict[str, Design], dense: dict[str, HinfResult]
) -> None:
    """Source: the dense route (riccati.synthesize_riccati) on the whole 150-state problem: the
    decomposed route's gain is the same (rel 1e-6 of ||K||; each block is the dense route's on
    the block), gamma* within 1e-4, and the block-wise certificate gives the dense
    certificate's bound (certificate.py on the whole, certify="dense") to 1e-9."""
    d = designs["long2+lat"]
    ref = dense["long2+lat"]
    kp = kronecker_design(d)
    blocks = synthesize_decomposed(kp, problem=d.problem)
    whole = synthesize_decomposed(kp, problem=d.problem, certify="dense")
    for out in (blocks, whole):
        r = out.result
        assert abs(r.gamma_opt / ref.gamma_opt - 1.0) <= 1e-4
        assert np.max(np.abs(r.K - ref.K)) <= 1e-6 * np.linalg.norm(ref.K, 2)
        assert r.hinf_norm_verified <= r.gamma * (1 + 1e-3) and r.spectral_abscissa < 0.0
    assert blocks.result.diagnostics["block_structure_deviation"] == 0.0
    assert math.isclose(blocks.result.diagnostics["certificate_bound"],
                        whole.result.diagnostics["certificate_bound"], rel_tol=1e-9)  # fmt: skip
    assert math.isclose(blocks.result.hinf_norm_verified, ref.hinf_norm_verified, rel_tol=1e-6)


def test_discretization_by_blocks_equals_the_whole(designs: dict[str, Design]) -> None:
    """Source: discretize.discretize_observer (expm of the whole observer, Eq. 42) -- the
    structured route's per-subproblem ZOH (expm of a block-diagonal matrix is block diagonal)
    gives the same Phi, Gamma_u, Gamma_y (1e-12 absolute; |Phi| <= 1) and spectral radius."""
    d = designs["long2+lat"]
    kp = kronecker_design(d)
    r = synthesize_decomposed(kp, problem=d.problem).result
    whole = discretize_observer(d.galerkin.A, d.galerkin.B, d.galerkin.C, r.K, d.n_y, 50.0)
    blocks = discretize_by_blocks(d, kp, r, 50.0)
    for name in ("Phi", "Gamma_u", "Gamma_y"):
        np.testing.assert_allclose(getattr(blocks, name), getattr(whole, name), rtol=0, atol=1e-12)
    assert math.isclose(blocks.spectral_radius, whole.spectral_radius, rel_tol=1e-12)


def test_control_derivative_does_not_reach_the_error_system(mtd: tuple[object, Linearization]) -> None:
    """Source: Eq. (44)-(45) -- B is not in the error system, and a control derivative (CYda:
    aileron side force) moves only B (linearize: dA/dtheta = 0 at the trim). Adding it adds
    subproblems that are lower-order copies of the others (beta over its degree), and changes
    neither gamma* nor the gain of the subproblems both designs have."""
    af, lin = mtd
    one = build_design(af, SynthConfig(uncertain_kind="params", params=("CZa",), order=2), lin)  # type: ignore[arg-type]
    two = build_design(af, SynthConfig(uncertain_kind="params", params=("CZa", "CYda"), order=2), lin)  # type: ignore[arg-type]
    assert not np.any(two.model.A_list[1]) and np.any(two.model.B_list[1])
    r1 = synthesize_decomposed(kronecker_design(one), problem=one.problem)
    r2 = synthesize_decomposed(kronecker_design(two), problem=two.problem)
    assert r2.result.gamma_opt == r1.result.gamma_opt
    first = {s.label: s for s in r1.subproblems}
    for sub in r2.subproblems:
        if sub.label in first:  # the same problems at the same gamma: the same gain
            assert sub.gain_norm == first[sub.label].gain_norm
        else:  # a copy at a lower order, weighted by CYda's basis norm
            assert sub.n_terms < max(s.n_terms for s in r1.subproblems)
            assert sub.gamma_star < r2.result.gamma_opt


def random_coupled_problem(seed: int, n_xi: int = 3, order: int = 2) -> KroneckerProblem:
    """A blockwise problem that does not decompose: test_hinf.random_kronecker_problem's (dense
    random A0, n_b = 5, margin 0.4 1/s; rank-one A_k of size 0.1; Hermite M_k and norms)."""
    from tests.offline_synth.test_hinf import random_kronecker_problem

    return random_kronecker_problem(seed, n_xi, order)


@pytest.mark.parametrize("seed, slack", [(1, 0.01), (4, 0.01), (3, 0.02)])
def test_iterative_solver_against_the_dense_riccati_equation(seed: int, slack: float) -> None:
    """Source: riccati.gamma_iteration (rel 1e-6) and solve_filter_riccati on the same regularized
    problem (structured.regularize). The iterative search's gamma* is an upper bound: within 1 %
    (its bracket is 0.5 %; seeds 0-7 but 3 end 0.30-0.35 % above), 2 % on seed 3, where the
    coupling is strong enough that a trial 1.2 % above gamma* plateaus for 7 steps and is counted
    infeasible. Its P at 1.3 gamma* (solved to a residual of 1e-11) is the dense stabilizing solution
    to 1e-8 (relative)."""
    kp = random_coupled_problem(seed)
    assert len(decompose(kp)) == 1
    reg_dense = regularize(kp, 1e-3, 1e-2)[0].to_filter_problem()
    ref_star = gamma_iteration(reg_dense, rel_tol=1e-6).gamma_opt
    solver = IterativeSubSolver(kp, 1e-3, 1e-2, predictor_states=10)
    assert ref_star * (1 - 1e-5) <= solver.gamma_star <= (1 + slack) * ref_star
    K, P, _res = solver.solve(1.3 * solver.gamma_star, rel_tol=1e-11)  # the route uses 1e-9
    ref = solve_filter_riccati(reg_dense, 1.3 * solver.gamma_star)
    assert ref.feasible and ref.P is not None and ref.K is not None
    assert np.max(np.abs(P - ref.P)) <= 1e-8 * np.max(np.abs(ref.P))
    assert np.max(np.abs(K - ref.K)) <= 1e-8 * np.max(np.abs(ref.K))


def test_synth_cli_structured_prints_subproblems_and_memory(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """Source: issue #19 item 3 -- `synth --uncertain-params all` (here at p = 1, 345 states) with
    the structured solver names the subproblem that sets gamma* and reports its peak memory; the
    progress lines go to stderr."""
    out = tmp_path / "all.npz"
    argv = ["synth", "--uncertain-params", "all", "--order", "1", "--solver", "structured",
            "--progress", "lines", "--out", str(out)]  # fmt: skip
    assert synth_main(argv) == 0
    cap = capsys.readouterr()
    assert "345 states" in cap.out and "peak memory" in cap.out
    assert "gamma* is set by: 11 terms x 8 states (10 xi)" in cap.out
    assert "[X_N X_D theta u_r w_r q zeta_N zeta_D]" in cap.out
    assert "certificate" in cap.err and out.exists()
