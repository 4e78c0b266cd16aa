"""Tests of offline_synth.hinf: H-infinity filter synthesis (paper Section IV, Eq. (44)-(50)).

Expected values come from closed forms (derived in the docstrings), from theory (monotonicity,
the bounded real lemma) or from an independent computation (dense frequency sweep).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.hinf import (
    FilterProblem,
    HinfResult,
    hinf_norm,
    noise_regularization,
    solve_filter_riccati,
    spectral_abscissa,
    sweep_norm,
    synthesize,
)
from offline_synth.hinf.certificate import bounded_real_certificate
from offline_synth.hinf.riccati import gamma_iteration
from offline_synth.hinf.structured import (
    KroneckerProblem,
    kronecker_problem,
    regularize,
    solve_structured,
    synthesize_structured,
)
from offline_synth.hinf.synthesize import synthesize_kronecker

# ---------------------------------------------------------------------------------------------
# Problem builders (seeded)


def two_channel_problem() -> FilterProblem:
    """Two decoupled scalar channels, each x' = a x + g w, y = c x + f v, z = l x.

    Channel 1: a=-1, g=1, c=1, f=1, l=1 (stable); channel 2: a=+0.5, g=1, c=1, f=0.5, l=1.
    """
    A = np.diag([-1.0, 0.5])
    G = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    F = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.5]])
    return FilterProblem(A=A, G=G, C=np.eye(2), F=F, L=np.eye(2))


def scalar_gamma_star(a: float, g2: float, c: float, f: float, l: float) -> float:
    """gamma* of a scalar channel, from its Riccati equation 2 a p - p^2 w + g^2 = 0 with
    w = c^2/f^2 - l^2/gamma^2: the stabilizing root p = (a + sqrt(a^2 + g^2 w)) / w is real and
    >= 0 iff a^2 + g^2 w >= 0 and (a < 0 or w > 0). Hence gamma* = l / sqrt(c^2/f^2 + a^2/g^2)
    for a < 0 and gamma* = l |f| / |c| for a > 0 (reached only as K -> inf)."""
    if a < 0:
        return l / math.sqrt(c**2 / f**2 + a**2 / g2)
    return l * abs(f) / abs(c)


def integrator_problem(seed: int, n: int) -> FilterProblem:
    """Random detectable problem, 9 measurements, 3 outputs, with an integrator mode (eigenvalue
    0) that G does not excite (modal construction), two unstable modes (+0.15 1/s)."""
    rng = np.random.default_rng(seed)
    n1, m, q_w = n - 1, 9, 6
    M = rng.standard_normal((n1, n1))
    Ar = 0.5 * (M - (np.max(np.linalg.eigvals(M).real) - 0.3) * np.eye(n1))
    T = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    A_modal = np.zeros((n, n))
    A_modal[1:, 1:] = Ar
    A = T @ A_modal @ np.linalg.inv(T)
    G_modal = np.zeros((n, q_w))
    G_modal[1:, :] = rng.standard_normal((n1, q_w))
    G = np.hstack([T @ G_modal, np.zeros((n, m))])
    C = rng.standard_normal((m, n))
    F = np.hstack([np.zeros((m, q_w)), 0.1 * np.eye(m)])
    L = rng.standard_normal((3, n))
    return FilterProblem(A=A, G=G, C=C, F=F, L=L)


def gpc_like_problem(seed: int, n0: int = 5, n_terms: int = 3) -> FilterProblem:
    """Galerkin-like block system: A = I (x) A0 + J (x) A1 (J: Hermite Jacobi matrix), noise
    only in the zeroth block (G = e1 (x) G0, F = e1 (x) F0): the higher measurement channels
    are noise-free, so R = F F' is singular (the 'exact' formulation of issue 3)."""
    rng = np.random.default_rng(seed)
    m0 = 3
    M = rng.standard_normal((n0, n0))
    A0 = M - (np.max(np.linalg.eigvals(M).real) + 0.5) * np.eye(n0)
    A1 = 0.2 * rng.standard_normal((n0, n0))
    J = np.diag(np.sqrt(np.arange(1.0, n_terms)), 1)
    J = J + J.T
    e1 = np.zeros((n_terms, 1))
    e1[0] = 1.0
    G0 = np.hstack([rng.standard_normal((n0, 2)), np.zeros((n0, m0))])
    F0 = np.hstack([np.zeros((m0, 2)), 0.1 * np.eye(m0)])
    C0 = rng.standard_normal((m0, n0))
    L0 = rng.standard_normal((2, n0))
    return FilterProblem(
        A=np.kron(np.eye(n_terms), A0) + np.kron(J, A1),
        G=np.kron(e1, G0),
        C=np.kron(np.eye(n_terms), C0),
        F=np.kron(e1, F0),
        L=np.kron(np.eye(n_terms), L0),
    )


def assert_bound_holds(problem: FilterProblem, result: HinfResult) -> None:
    """The unregularized error system (Eq. (44)-(45)) is stable and bounded by gamma; checked
    by the dense sweep, independently of the Hamiltonian check synthesize() already ran."""
    err = problem.error_system(result.K)
    assert spectral_abscissa(err.A_e) < 0.0
    swept = sweep_norm(err.A_e, err.B_e, err.C_e).norm
    assert swept <= result.gamma * (1.0 + 1e-3)
    assert result.hinf_norm_verified == pytest.approx(swept, rel=1e-3)


# ---------------------------------------------------------------------------------------------
# (3) the independent norm check against closed forms and a dense sweep


@pytest.mark.parametrize("a", [0.1, 1.0, 25.0])
def test_hinf_norm_first_order_closed_form(a: float) -> None:
    """||1/(s+a)||_inf = 1/a (peak at w = 0)."""
    res = hinf_norm(np.array([[-a]]), np.array([[1.0]]), np.array([[1.0]]))
    assert res.norm == pytest.approx(1.0 / a, rel=1e-6)


@pytest.mark.parametrize("zeta", [0.05, 0.2, 0.5])
def test_hinf_norm_resonance_closed_form(zeta: float) -> None:
    """w_n^2 / (s^2 + 2 zeta w_n s + w_n^2): peak 1/(2 zeta sqrt(1 - zeta^2)) at
    w_n sqrt(1 - 2 zeta^2) (zeta < 1/sqrt 2)."""
    wn = 3.0
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    B = np.array([[0.0], [wn**2]])
    C = np.array([[1.0, 0.0]])
    res = hinf_norm(A, B, C)
    assert res.norm == pytest.approx(1.0 / (2 * zeta * math.sqrt(1 - zeta**2)), rel=1e-6)
    assert res.peak_rad_s == pytest.approx(wn * math.sqrt(1 - 2 * zeta**2), rel=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_hinf_norm_matches_dense_sweep(seed: int) -> None:
    """Hamiltonian level-set norm == dense frequency sweep (1e-3 rel) on random stable MIMO."""
    rng = np.random.default_rng(seed)
    n = 12
    M = rng.standard_normal((n, n))
    A = M - (np.max(np.linalg.eigvals(M).real) + 0.05 + 0.2 * seed) * np.eye(n)
    B, C = rng.standard_normal((n, 3)), rng.standard_normal((2, n))
    ham = hinf_norm(A, B, C)
    swept = sweep_norm(A, B, C, n_points=3000)
    assert ham.norm == pytest.approx(swept.norm, rel=1e-3)
    assert swept.norm <= ham.upper_bound * (1 + 1e-9)


def test_hinf_norm_unstable_is_inf() -> None:
    """An unstable system has no finite H-inf norm (as a stable operator)."""
    assert math.isinf(hinf_norm(np.array([[0.1]]), np.eye(1), np.eye(1)).norm)


# ---------------------------------------------------------------------------------------------
# (1) gamma* of the two routes, and against closed form


def test_two_channel_gamma_star_closed_form_both_methods() -> None:
    """gamma* = max over channels of the scalar closed form (channels are independent, so any
    coupling gain only injects the other channel's noise): max(1/sqrt 2, 0.5) = 0.70711.
    No near-axis mode, so the default 'axis' q adds nothing; with q_mode='all' the closed form
    has g^2 -> g^2 + q. The LMI solves the problem as given (regularization: delta only)."""
    prob = two_channel_problem()
    exact = max(scalar_gamma_star(-1, 1, 1, 1, 1), scalar_gamma_star(0.5, 1, 1, 0.5, 1))
    ric = synthesize(prob, "riccati")
    assert ric.regularization["q_directions"] == 0
    assert ric.gamma_opt == pytest.approx(exact, rel=2e-4)
    q = 1e-3
    ric_all = synthesize(prob, "riccati", q_reg=q, q_mode="all")
    exact_q = max(scalar_gamma_star(-1, 1 + q, 1, 1, 1), 0.5)
    assert ric_all.gamma_opt == pytest.approx(exact_q, rel=2e-4)
    lmi = synthesize(prob, "lmi", gamma_factor=1.0)
    assert lmi.gamma_opt == pytest.approx(exact, rel=1e-4)
    assert abs(ric.gamma_opt - lmi.gamma_opt) <= 0.02 * lmi.gamma_opt
    for res in (ric, ric_all, lmi):
        assert_bound_holds(prob, res)


@pytest.mark.parametrize("n", [10, 20])
def test_riccati_and_lmi_gamma_star_agree_on_integrator_problem(n: int) -> None:
    """Within 2 %. What separates them: q (process noise on the integrator mode, Riccati only:
    raises its gamma*) and delta / X -> infinity along that mode (LMI: stops above the true
    gamma*). q = 1e-5 on the axis mode keeps the Riccati within 2 %; the default 1e-3 does not
    on this problem (measured ~7 % at n = 10), and q I on all states costs far more."""
    prob = integrator_problem(seed=n, n=n)
    ric = synthesize(prob, "riccati", q_reg=1e-5)
    lmi = synthesize(prob, "lmi", gamma_factor=1.0)
    assert ric.regularization["q_directions"] == 1  # the integrator
    assert abs(ric.gamma_opt - lmi.gamma_opt) <= 0.02 * lmi.gamma_opt
    # adding noise can only raise gamma*: q = 1e-3 >= q = 1e-5, and 'all' >= 'axis'
    ric_big = synthesize(prob, "riccati", q_reg=1e-3)
    ric_all = synthesize(prob, "riccati", q_reg=1e-3, q_mode="all")
    assert ric_big.gamma_opt >= ric.gamma_opt * (1 - 2e-4)
    assert ric_all.gamma_opt >= ric_big.gamma_opt * (1 - 2e-4)


def test_integrator_needs_q_regularization() -> None:
    """With q = 0 the undamped, unexcited integrator keeps Hamiltonian eigenvalues on the axis at
    every gamma (no stabilizing Riccati solution): SynthesisError naming q_reg."""
    with pytest.raises(SynthesisError, match="q_reg"):
        synthesize(integrator_problem(seed=10, n=10), "riccati", q_reg=0.0)


# ---------------------------------------------------------------------------------------------
# (2) the achieved bound on the unregularized error system, both methods


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_operating_gain_bounds_unregularized_error_system(method: str) -> None:
    """Default operating point 1.2 gamma*: A - K C stable and ||T||inf <= gamma (1 + 1e-3)."""
    prob = integrator_problem(seed=10, n=10)
    res = synthesize(prob, method)  # type: ignore[arg-type]
    assert res.gamma == pytest.approx(1.2 * res.gamma_opt)
    assert_bound_holds(prob, res)
    assert res.hinf_norm_verified <= res.gamma * (1 + 1e-3)
    json.dumps(res.to_metadata())  # JSON-safe
    assert res.method in res.summary()


def test_riccati_solution_is_a_solution() -> None:
    """At the operating gamma the Riccati residual is at round-off level and P >= 0."""
    prob = integrator_problem(seed=20, n=20)
    reg, _ = noise_regularization(prob, 1e-3, 1e-2, q_mode="axis")
    res = synthesize(prob, "riccati")
    sol = solve_filter_riccati(reg, res.gamma)
    assert sol.feasible and sol.P is not None
    assert sol.residual_rel < 1e-10
    assert np.linalg.eigvalsh(sol.P)[0] >= -1e-9 * np.linalg.norm(sol.P, 2)
    assert res.iterations <= 25  # bisection to 1e-4 from the Kalman bound


def test_gpc_like_singular_r_needs_eps() -> None:
    """Noise-free higher channels: R singular -> Riccati needs eps (SynthesisError without it).
    With eps = 1e-2, the LMI on the same regularized problem agrees with the Riccati gamma*; the
    exact (unregularized) LMI drives gamma* towards 0 with an unbounded gain (issue 3's trap)."""
    prob = gpc_like_problem(seed=1)
    with pytest.raises(SynthesisError, match="eps_reg"):
        synthesize(prob, "riccati", eps_reg=0.0)
    ric = synthesize(prob, "riccati", eps_reg=1e-2)
    assert ric.regularization["eps_channels"] == 6
    assert_bound_holds(prob, ric)
    lmi = synthesize(prob, "lmi", gamma_factor=1.0, eps_reg=1e-2, lmi_regularize=True)
    assert abs(ric.gamma_opt - lmi.gamma_opt) <= 0.02 * lmi.gamma_opt
    exact = synthesize(prob, "lmi", gamma_factor=1.0)
    assert exact.gamma_opt < 0.2 * ric.gamma_opt
    assert exact.gain_norm > 100 * ric.gain_norm


# ---------------------------------------------------------------------------------------------
# (4) bad input


def test_config_errors_on_bad_shapes() -> None:
    good = two_channel_problem()
    with pytest.raises(ConfigError, match="F must be"):
        FilterProblem(A=good.A, G=good.G, C=good.C, F=np.zeros((2, 3)), L=good.L)
    with pytest.raises(ConfigError, match="square"):
        FilterProblem(A=np.zeros((2, 3)), G=good.G, C=good.C, F=good.F, L=good.L)
    with pytest.raises(ConfigError, match="non-finite"):
        FilterProblem(A=good.A * np.nan, G=good.G, C=good.C, F=good.F, L=good.L)
    with pytest.raises(ConfigError, match="L has"):
        FilterProblem(A=good.A, G=good.G, C=good.C, F=good.F, L=np.eye(3))
    with pytest.raises(ConfigError, match="gamma_factor"):
        synthesize(good, gamma_factor=0.5)
    with pytest.raises(ConfigError, match="unknown method"):
        synthesize(good, method="magic")  # type: ignore[arg-type]


@pytest.mark.parametrize("method", ["riccati", "lmi"])
def test_undetectable_problem_is_a_synthesis_error(method: str) -> None:
    """An unstable mode that C does not see cannot be stabilized by any K."""
    A = np.diag([0.5, -1.0])
    G = np.array([[1.0, 0.0], [1.0, 0.0]])
    C = np.array([[0.0, 1.0]])
    F = np.array([[0.0, 0.1]])
    prob = FilterProblem(A=A, G=G, C=C, F=F, L=np.eye(2))
    with pytest.raises(SynthesisError) as info:
        synthesize(prob, method)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


def test_lmi_state_guard() -> None:
    prob = integrator_problem(seed=3, n=12)
    with pytest.raises(SynthesisError, match="max_states"):
        synthesize(prob, "lmi", lmi_max_states=10)


# ---------------------------------------------------------------------------------------------
# the structured Riccati route for the blockwise gPC problem (hinf/structured.py) and the
# bounded-real certificate (hinf/certificate.py)


def random_kronecker_problem(seed: int, n_xi: int = 2, order: int = 2) -> KroneckerProblem:
    """Blockwise gPC-like problem: a stable random A0 (n_b = 5), rank-one A_k (one entry each,
    as the paper's uncertain entries), the Hermite basis' M_k and norms (gpc library).

    The coupling (0.1 randn per entry against a stability margin of 0.4 1/s) is moderate, like
    the MTD's; at 0.3 the block-diagonal quasi-Newton of structured.py stalls on some seeds
    (a stated limitation: the dense solver is then the route)."""
    from offline_synth.gpc import make_basis, xi_gram

    rng = np.random.default_rng(seed)
    nb, m, q_w = 5, 3, 2
    M = rng.standard_normal((nb, nb))
    A0 = M - (np.max(np.linalg.eigvals(M).real) + 0.4) * np.eye(nb)
    A_list = []
    for _ in range(n_xi):
        Ak = np.zeros((nb, nb))
        Ak[rng.integers(nb), rng.integers(nb)] = 0.1 * rng.standard_normal()
        A_list.append(Ak)
    G0 = np.hstack([rng.standard_normal((nb, q_w)), np.zeros((nb, m))])
    F0 = np.hstack([np.zeros((m, q_w)), 0.2 * np.eye(m)])
    basis = make_basis(n_xi, order, "hermite")
    return kronecker_problem(
        basis.norms, xi_gram(basis), A0, A_list, G0, rng.standard_normal((m, nb)), F0,
        rng.standard_normal((2, nb)),
    )  # fmt: skip


def test_kronecker_problem_is_the_blockwise_galerkin_problem() -> None:
    """Source: Eq. (40a), (41), (51)-(52) -- the Kronecker form rebuilt densely must equal the
    Galerkin projection + blockwise formulation of gpc_filter (paper case, 3 entries, p = 2)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.synth import SynthConfig, build_design, kronecker_design

    design = build_design(load_airframe(), SynthConfig())
    dense = kronecker_design(design).to_filter_problem()
    for name in ("A", "G", "C", "F", "L"):
        np.testing.assert_allclose(getattr(dense, name), getattr(design.problem, name), rtol=0, atol=1e-13)


@pytest.mark.parametrize("seed", [0, 1])
def test_structured_riccati_matches_dense_hamiltonian_solution(seed: int) -> None:
    """Source: riccati.solve_filter_riccati (ordered Hamiltonian Schur) on the dense problem;
    the structured quasi-Newton solution at the same gamma must agree to 1e-8 (relative)."""
    kp = random_kronecker_problem(seed)
    dense = kp.to_filter_problem()
    g_star = gamma_iteration(dense, rel_tol=1e-5).gamma_opt
    gamma = 1.3 * g_star
    ref = solve_filter_riccati(dense, gamma)
    assert ref.feasible and ref.P is not None
    sol = solve_structured(kp, gamma)
    assert sol.converged and sol.P is not None
    assert np.max(np.abs(sol.P - ref.P)) <= 1e-8 * np.max(np.abs(ref.P))


def test_structured_gamma_star_agrees_with_dense_gamma_iteration() -> None:
    """Source: riccati.gamma_iteration (dense bisection, rel 1e-5) on the *same* regularized
    problem (structured.regularize, q = 1e-3 on the axis modes of A0 in every block). The
    structured search counts a trial that does not converge as infeasible, so its gamma_opt is an
    upper bound: it must lie within 1 % above the dense gamma* (search_rel_tol 1e-3; the slack
    is the slow convergence within ~0.5 % of gamma*), never below it by more than the dense
    tolerance."""
    kp = random_kronecker_problem(3, n_xi=3, order=2)
    reg_kp, _ = regularize(kp, 1e-3, 1e-2)
    dense_star = gamma_iteration(reg_kp.to_filter_problem(), rel_tol=1e-5).gamma_opt
    route, _P = synthesize_structured(kp, search_rel_tol=1e-3)
    assert dense_star * (1 - 1e-4) <= route.gamma_opt <= dense_star * 1.01


def test_synthesize_kronecker_bound_checked_three_ways() -> None:
    """Source: Eq. (44)-(47) -- the achieved norm of the unregularized error system from the dense
    sweep (verify.sweep_norm) must be <= gamma (1 + 1e-3), match the Hamiltonian bisection the
    route reports, and be below the bounded-real certificate's bound (certificate.py)."""
    kp = random_kronecker_problem(4)
    result = synthesize_kronecker(kp, search_rel_tol=1e-2)
    dense = kp.to_filter_problem()
    assert_bound_holds(dense, result)
    assert result.diagnostics["certificate_bound"] <= result.gamma * (1 + 1e-3)
    assert result.hinf_norm_verified <= result.diagnostics["certificate_bound"]
    assert result.diagnostics["norm_lower_bound_dc"] <= result.hinf_norm_verified * (1 + 1e-9)


def test_bounded_real_certificate_cannot_certify_below_the_norm() -> None:
    """Source: the bounded-real lemma (certificate.py docstring) -- (BRL) at a level g implies
    ||T||_inf <= g, so with the same P it must fail at 0.95 x the true norm (dense sweep) and
    pass at the synthesis gamma."""
    kp = random_kronecker_problem(5)
    route, P = synthesize_structured(kp, search_rel_tol=1e-2)
    dense = kp.to_filter_problem()
    err = dense.error_system(route.K)
    norm = sweep_norm(err.A_e, err.B_e, err.C_e).norm
    assert bounded_real_certificate(dense, route.K, P, route.gamma).certified
    assert not bounded_real_certificate(dense, route.K, P, 0.95 * norm).certified


def test_synth_structured_solver_on_the_paper_case() -> None:
    """Source: the dense route on the same design (riccati.synthesize_riccati, gamma* to 1e-3):
    the structured solver's gamma* (5 % bracket, an upper bound) lies in [1 - 1e-3,
    1.05 (1 + 1e-3)] times it, and its gain's bound is verified (Hamiltonian bisection, n = 150 <= 600)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.synth import SynthConfig, build_design, synthesize_gain

    af = load_airframe()
    cfg = SynthConfig(solver="structured")
    out = synthesize_gain(af, cfg)
    dense = synthesize(build_design(af, cfg).problem, "riccati", rel_tol=1e-3)
    assert dense.gamma_opt * (1 - 1e-3) <= out.result.gamma_opt <= dense.gamma_opt * 1.05 * (1 + 1e-3)
    assert out.result.hinf_norm_verified <= out.result.gamma * (1 + 1e-3)
    assert out.result.spectral_abscissa < 0.0
    with pytest.raises(ConfigError):
        SynthConfig(solver="structured", method="lmi").validate()
