"""Tests of the general gPC library (paper Sections III.C–III.E, Eq. (29)–(41), Table 1).

Every expected value names its source: the paper (Table 1, Eq. (33), Eq. (54)), a closed form,
numpy's independent polynomial routines, or a brute-force tensor Gauss quadrature.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.polynomial import hermite_e, legendre
from scipy.linalg import expm

from offline_synth.errors import ConfigError
from offline_synth.gpc import (
    Basis,
    basis_mean,
    covariance,
    family,
    galerkin_system,
    graded_lex_indices,
    gram,
    hermite_triple_closed_form,
    kronecker_terms,
    legendre_triple_closed_form,
    make_basis,
    mass_matrix,
    mean,
    n_terms,
    project_constant,
    project_input,
    project_matrix,
    project_output,
    stack,
    tensor_quadrature,
    triple_product,
    unstack,
    variance,
    xi_gram,
)

# --------------------------------------------------------------------------- multi-indices

# Source: paper Table 1 ("Example of graded lexicographic ordering with n_ξ = 3"), rows j' = 0…10.
TABLE_1 = [
    (0, 0, 0),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (3, 0, 0),
]


def test_glo_order_equals_table_1() -> None:
    """Source: paper Table 1 (literal rows j' = 0…10)."""
    mi = make_basis(3, 3).multi_indices
    assert [tuple(r) for r in mi[: len(TABLE_1)].tolist()] == TABLE_1


def test_glo_row_11_follows_text_definition() -> None:
    """Source: GLO definition in Sec. III.C. Table 1 prints j'=11 as (2, 1, 1), which has total
    degree 4 and cannot sit in the |j| = 3 group; the definition gives (2, 1, 0)."""
    mi = make_basis(3, 3).multi_indices
    assert tuple(mi[11]) == (2, 1, 0)


@pytest.mark.parametrize(("n_xi", "order"), [(1, 5), (2, 4), (3, 3), (4, 3), (6, 2)])
def test_glo_is_graded_then_descending_lexicographic(n_xi: int, order: int) -> None:
    """Source: Sec. III.C — ordered by |j|, then (as in Table 1) the earlier of two equal-degree
    indices has a positive first nonzero entry of (earlier − later); every |j| ≤ p appears once."""
    mi = graded_lex_indices(n_xi, order)
    deg = mi.sum(axis=1)
    assert np.all(np.diff(deg) >= 0)
    for a, b in itertools.pairwise(mi):
        if a.sum() == b.sum():
            diff = a - b
            assert diff[np.flatnonzero(diff)[0]] > 0
    assert len({tuple(r) for r in mi.tolist()}) == mi.shape[0]
    assert mi.min() >= 0 and deg.max() == order


@pytest.mark.parametrize(("n_xi", "order"), [(n, p) for n in range(0, 9) for p in range(0, 5)])
def test_n_terms_equals_eq_33(n_xi: int, order: int) -> None:
    """Source: Eq. (33), N_p = (n_ξ + p)! / (n_ξ! p!), written out with factorials."""
    closed = math.factorial(n_xi + order) // (math.factorial(n_xi) * math.factorial(order))
    assert n_terms(n_xi, order) == closed
    assert make_basis(n_xi, order).n_terms == closed


@pytest.mark.parametrize(("n_xi", "order", "expected"), [(3, 2, 10), (14, 2, 120), (22, 2, 276)])
def test_n_terms_paper_and_target_cases(n_xi: int, order: int, expected: int) -> None:
    """Source: Eq. (33) evaluated by hand: C(5,2)=10 (paper case), C(16,2)=120, C(24,2)=276."""
    assert n_terms(n_xi, order) == expected
    assert graded_lex_indices(n_xi, order).shape == (expected, n_xi)


# --------------------------------------------------------------------------- univariate families


def test_hermite_first_five_match_paper() -> None:
    """Source: paper text after Eq. (54): He_0…He_4 = 1, ξ, ξ²−1, ξ³−3ξ, ξ⁴−6ξ²+3."""
    x = np.linspace(-3.0, 3.0, 13)
    values = family("hermite").evaluate(x, 4)
    expected = np.stack([np.ones_like(x), x, x**2 - 1, x**3 - 3 * x, x**4 - 6 * x**2 + 3], axis=-1)
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["hermite", "legendre"])
def test_univariate_values_match_numpy(name: str) -> None:
    """Source: numpy.polynomial hermeval / legval (independent coefficient-series evaluation)."""
    x = np.random.default_rng(1).uniform(-1.0, 1.0, (3, 5)) * 2.0
    values = family(name).evaluate(x, 7)
    for n in range(8):
        c = np.zeros(n + 1)
        c[n] = 1.0
        ref = hermite_e.hermeval(x, c) if name == "hermite" else legendre.legval(x, c)
        np.testing.assert_allclose(values[..., n], ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["hermite", "legendre"])
def test_orthogonality_and_norms_closed_form(name: str) -> None:
    """Source: closed forms ⟨He_n²⟩ = n!, ⟨P_n²⟩ = 1/(2n+1), Eq. (31c) orthogonality, checked
    with an independent 60-node Gauss rule built from numpy directly."""
    fam = family(name)
    if name == "hermite":
        x, w = hermite_e.hermegauss(60)
        w = w / np.sqrt(2.0 * np.pi)
        closed = np.array([math.factorial(n) for n in range(9)], dtype=float)
    else:
        x, w = legendre.leggauss(60)
        w = w / 2.0
        closed = 1.0 / (2.0 * np.arange(9) + 1.0)
    V = fam.evaluate(x, 8)
    G = (V * w[:, None]).T @ V
    np.testing.assert_allclose(G, np.diag(closed), rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(fam.norms(8), closed, rtol=1e-15)


@pytest.mark.parametrize("name", ["hermite", "legendre"])
def test_family_quadrature_is_probability_measure(name: str) -> None:
    """Source: moments of N(0,1) (E ξ² = 1, E ξ⁴ = 3) and U(−1,1) (1/3, 1/5)."""
    x, w = family(name).quadrature(6)
    m2, m4 = (1.0, 3.0) if name == "hermite" else (1.0 / 3.0, 1.0 / 5.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)
    assert w @ x**2 == pytest.approx(m2, rel=1e-12)
    assert w @ x**4 == pytest.approx(m4, rel=1e-12)


def test_unknown_family_is_config_error() -> None:
    """Source: brief — unknown names raise ConfigError with a one-line message."""
    with pytest.raises(ConfigError, match="unknown gPC family"):
        family("laguerre")
    with pytest.raises(ConfigError):
        make_basis(2, 2, ["hermite"])


# --------------------------------------------------------------------------- multivariate basis


def test_basis_evaluate_is_product_of_univariates() -> None:
    """Source: Eq. (29), φ_j(ξ) = Π_k φ_{j_k}(ξ_k), evaluated with numpy hermeval/legval."""
    basis = make_basis(3, 3, ["hermite", "legendre", "hermite"])
    xi = np.random.default_rng(2).uniform(-1, 1, (4, 2, 3))
    phi = basis.evaluate(xi)
    assert phi.shape == (4, 2, basis.n_terms)
    for j, idx in enumerate(basis.multi_indices):
        ref = np.ones(xi.shape[:-1])
        for k, (n, fam) in enumerate(zip(idx, basis.family_names)):
            c = np.zeros(n + 1)
            c[n] = 1.0
            f = hermite_e.hermeval if fam == "hermite" else legendre.legval
            ref = ref * f(xi[..., k], c)
        np.testing.assert_allclose(phi[..., j], ref, rtol=1e-12, atol=1e-12)


def test_multivariate_gram_is_diagonal_norms() -> None:
    """Source: Eq. (31) by brute-force tensor Gauss quadrature (numpy rules, 6 nodes each):
    E{φ φᵀ} = diag(⟨φ_j²⟩) with ⟨φ_j²⟩ = Π_k closed-form univariate norm."""
    basis = make_basis(3, 3, ["hermite", "legendre", "legendre"])
    nodes, w = _numpy_tensor_rule(basis.family_names, 6)
    phi = basis.evaluate(nodes)
    brute = (phi * w[:, None]).T @ phi
    closed = np.array(
        [
            math.factorial(j[0]) / (2 * j[1] + 1) / (2 * j[2] + 1)
            for j in basis.multi_indices.tolist()
        ]
    )
    np.testing.assert_allclose(basis.norms, closed, rtol=1e-14)
    np.testing.assert_allclose(brute, np.diag(closed), atol=1e-12)
    np.testing.assert_allclose(gram(basis), np.diag(closed), atol=1e-14)
    np.testing.assert_array_equal(basis_mean(basis), np.eye(basis.n_terms)[0])


def test_orthonormal_basis_has_identity_gram() -> None:
    """Source: definition — dividing each φ_n by √⟨φ_n²⟩ gives ⟨φ_j²⟩ = 1 (Sec. IV.B)."""
    raw = make_basis(2, 3, "hermite")
    ortho = make_basis(2, 3, "hermite", orthonormal=True)
    xi = np.random.default_rng(3).standard_normal((5, 2))
    np.testing.assert_allclose(ortho.evaluate(xi), raw.evaluate(xi) / np.sqrt(raw.norms))
    np.testing.assert_allclose(gram(ortho), np.eye(ortho.n_terms), atol=1e-13)


# --------------------------------------------------------------------------- expectations


def test_hermite_triple_products_closed_form() -> None:
    """Source: closed form E{He_a He_b He_c} = a!b!c!/((s−a)!(s−b)!(s−c)!), s=(a+b+c)/2."""
    basis = make_basis(2, 4, "hermite")
    T = triple_product(basis)
    mi = basis.multi_indices
    ref = np.ones_like(T)
    for i in range(basis.n_terms):
        for j in range(basis.n_terms):
            for l in range(basis.n_terms):
                ref[i, j, l] = np.prod(
                    [hermite_triple_closed_form(mi[i, k], mi[j, k], mi[l, k]) for k in range(2)]
                )
    np.testing.assert_allclose(T, ref, rtol=1e-12, atol=1e-10)
    # Spot values of the closed form itself: E{He_1 He_1 He_2} = 2, E{He_2³} = 8.
    assert hermite_triple_closed_form(1, 1, 2) == 2.0
    assert hermite_triple_closed_form(2, 2, 2) == 8.0
    assert hermite_triple_closed_form(1, 1, 1) == 0.0


def test_legendre_triple_products_independent_quadrature() -> None:
    """Source: 40-node Gauss–Legendre rule from numpy (independent of the library's rule), and the
    Adams closed form; e.g. E{P_1 P_1 P_2} = 2/15."""
    p = 5
    basis = make_basis(1, p, "legendre")
    T = triple_product(basis)
    x, w = legendre.leggauss(40)
    w = w / 2.0
    V = np.stack([legendre.legval(x, np.eye(p + 1)[n]) for n in range(p + 1)], axis=1)
    ref = np.einsum("q,qa,qb,qc->abc", w, V, V, V)
    np.testing.assert_allclose(T, ref, atol=1e-13)
    closed = np.array(
        [[[legendre_triple_closed_form(a, b, c) for c in range(p + 1)] for b in range(p + 1)]
         for a in range(p + 1)]
    )
    np.testing.assert_allclose(ref, closed, atol=1e-13)
    assert legendre_triple_closed_form(1, 1, 2) == pytest.approx(2.0 / 15.0, rel=1e-14)


def test_xi_gram_against_brute_force_and_recurrence() -> None:
    """Source: brute-force tensor quadrature (numpy rules) of ξ_k φ_i φ_j for a mixed basis, and
    the Hermite recurrence ξHe_a = He_{a+1} + a He_{a−1} ⇒ E{ξ He_a He_b} = max(a,b)! for |a−b|=1."""
    basis = make_basis(3, 3, ["hermite", "legendre", "hermite"])
    nodes, w = _numpy_tensor_rule(basis.family_names, 6)
    phi = basis.evaluate(nodes)
    brute = np.einsum("q,qk,qi,qj->kij", w, nodes, phi, phi)
    np.testing.assert_allclose(xi_gram(basis), brute, atol=1e-12)

    one_d = xi_gram(make_basis(1, 6, "hermite"))[0]
    ref = np.zeros((7, 7))
    for a in range(7):
        for b in range(7):
            if abs(a - b) == 1:
                ref[a, b] = math.factorial(max(a, b))
    np.testing.assert_allclose(one_d, ref, rtol=1e-13, atol=1e-12)


def test_library_tensor_quadrature_matches_numpy_rule() -> None:
    """Source: numpy hermegauss/leggauss tensor rule built independently in the test."""
    basis = make_basis(2, 2, ["legendre", "hermite"])
    nodes, w = tensor_quadrature(basis, 4)
    ref_nodes, ref_w = _numpy_tensor_rule(basis.family_names, 4)
    np.testing.assert_allclose(nodes, ref_nodes)
    np.testing.assert_allclose(w, ref_w)


# --------------------------------------------------------------------------- Galerkin projection


def _random_affine(rng: np.random.Generator, n: int, m: int, n_xi: int) -> tuple:
    M0 = rng.standard_normal((n, m))
    Ms = [rng.standard_normal((n, m)) for _ in range(n_xi)]
    Ms[1] = np.zeros((n, m))  # an all-zero A_k is allowed (brief)
    return M0, Ms


def test_projection_identity_against_quadrature() -> None:
    """Source: Eq. (40a)–(40d) as expectations, evaluated by brute force: block (i, j) of 𝒜 equals
    Σ_q w_q φ_i(ξ_q) φ_j(ξ_q) A(ξ_q) on a tensor Gauss rule (exact for these degrees), 1e-10."""
    rng = np.random.default_rng(4)
    n, n_u, n_y, n_xi = 4, 2, 3, 3
    basis = make_basis(n_xi, 2, ["hermite", "legendre", "hermite"])
    A0, As = _random_affine(rng, n, n, n_xi)
    B0, Bs = _random_affine(rng, n, n_u, n_xi)
    C = rng.standard_normal((n_y, n))
    G = rng.standard_normal((n, 2))
    nodes, w = _numpy_tensor_rule(basis.family_names, 5)
    phi = basis.evaluate(nodes)
    A_q = A0 + np.einsum("qk,kab->qab", nodes, np.array(As))
    B_q = B0 + np.einsum("qk,kab->qab", nodes, np.array(Bs))
    n_p = basis.n_terms

    A_gal = project_matrix(basis, A0, As).reshape(n_p, n, n_p, n)
    A_ref = np.einsum("q,qi,qj,qab->iajb", w, phi, phi, A_q)
    np.testing.assert_allclose(A_gal, A_ref, atol=1e-10)

    B_gal = project_input(basis, B0, Bs).reshape(n_p, n, n_u)
    np.testing.assert_allclose(B_gal, np.einsum("q,qi,qab->iab", w, phi, B_q), atol=1e-10)

    C_gal = project_output(basis, C).reshape(n_p, n_y, n_p, n)
    np.testing.assert_allclose(C_gal, np.einsum("q,qi,qj,ab->iajb", w, phi, phi, C), atol=1e-10)

    G_gal = project_constant(basis, G).reshape(n_p, n, 2)
    np.testing.assert_allclose(G_gal, np.einsum("q,qi,ab->iab", w, phi, G), atol=1e-10)

    M_ref = np.einsum("q,qi,qj,ab->iajb", w, phi, phi, np.eye(n)).reshape(n_p * n, n_p * n)
    np.testing.assert_allclose(mass_matrix(basis, n), M_ref, atol=1e-10)

    # Kronecker-term form sums to the same 𝒜; the zero A_1 is skipped.
    terms = kronecker_terms(basis, A0, As)
    assert len(terms) == 1 + n_xi - 1
    np.testing.assert_allclose(
        sum(np.kron(l, r) for l, r in terms), A_gal.reshape(n_p * n, n_p * n), atol=1e-12
    )


def test_galerkin_system_is_normalized_eq_41() -> None:
    """Source: Eq. (41): A = M_x⁻¹𝒜, B = M_x⁻¹ℬ, G = M_x⁻¹𝒢, C = M_y⁻¹𝒞, F = M_y⁻¹ℱ, L = M_z⁻¹ℒ,
    with the unnormalized matrices and M from Eq. (39)–(40) (solved densely here)."""
    rng = np.random.default_rng(5)
    n, n_u, n_y, n_eta, n_z, n_xi = 3, 2, 2, 2, 1, 2
    basis = make_basis(n_xi, 3, "hermite")
    A0, As = (rng.standard_normal((n, n)), [rng.standard_normal((n, n)) for _ in range(n_xi)])
    B0, Bs = (rng.standard_normal((n, n_u)), [rng.standard_normal((n, n_u)), None])
    G = rng.standard_normal((n, n_eta))
    C = rng.standard_normal((n_y, n))
    F = rng.standard_normal((n_y, n_eta))
    L = rng.standard_normal((n_z, n))
    sys_ = galerkin_system(basis, A0, As, B0, Bs, G, C, F, L)
    Mx, My, Mz = (mass_matrix(basis, k) for k in (n, n_y, n_z))
    np.testing.assert_allclose(sys_.A, np.linalg.solve(Mx, project_matrix(basis, A0, As)), atol=1e-12)
    np.testing.assert_allclose(sys_.B, np.linalg.solve(Mx, project_input(basis, B0, Bs)), atol=1e-12)
    np.testing.assert_allclose(sys_.G, np.linalg.solve(Mx, project_constant(basis, G)), atol=1e-12)
    np.testing.assert_allclose(sys_.C, np.linalg.solve(My, project_output(basis, C)), atol=1e-12)
    np.testing.assert_allclose(sys_.F, np.linalg.solve(My, project_constant(basis, F)), atol=1e-12)
    np.testing.assert_allclose(sys_.L, np.linalg.solve(Mz, project_output(basis, L)), atol=1e-12)
    np.testing.assert_array_equal(sys_.D, 0.0)
    assert (sys_.n_x, sys_.n_u, sys_.n_y, sys_.n_eta, sys_.n_z) == (n, n_u, n_y, n_eta, n_z)
    # Noise enters only coefficient block 0 (Eq. (40c), E{φ_j} = δ_j0).
    assert np.all(sys_.G[n:] == 0.0) and np.allclose(sys_.G[:n], G)


def test_galerkin_shape_errors_are_config_errors() -> None:
    """Source: brief — bad input gives a one-line ConfigError."""
    basis = make_basis(2, 1)
    with pytest.raises(ConfigError, match="n_xi=2"):
        project_matrix(basis, np.eye(2), [np.eye(2)])
    with pytest.raises(ConfigError, match="shape"):
        project_matrix(basis, np.eye(2), [np.eye(2), np.eye(3)])
    with pytest.raises(ConfigError, match="C has shape"):
        galerkin_system(basis, np.eye(2), None, np.ones((2, 1)), None, np.ones((2, 1)),
                        np.ones((1, 3)), np.ones((1, 1)), np.ones((1, 2)))


def _ode_moments(basis: Basis, mu: float, sigma: float, t: float) -> tuple[float, float]:
    """gPC mean and variance of x(t) for ẋ = (μ + σξ)x, x(0) = 1 (Eq. (41a) with n = 1)."""
    sys_ = galerkin_system(basis, [[mu]], [[[sigma]]], np.zeros((1, 1)), None,
                           np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.eye(1))
    X0 = stack(np.eye(basis.n_terms, 1))  # deterministic initial state: only coefficient 0
    X = expm(sys_.A * t) @ X0
    return float(mean(X, basis)[0]), float(variance(X, basis)[0])


@pytest.mark.parametrize("orthonormal", [False, True])
def test_scalar_ode_gaussian_converges_to_closed_form(orthonormal: bool) -> None:
    """Source: closed form for a = μ + σξ, ξ ~ N(0,1): E{e^{at}} = exp(μt + σ²t²/2),
    Var = exp(2μt + 2σ²t²) − E². The gPC error must shrink with p and be < 1e-6 at p = 10."""
    mu, sigma, t = -0.5, 0.3, 2.0
    e_ref = math.exp(mu * t + sigma**2 * t**2 / 2)
    v_ref = math.exp(2 * mu * t + 2 * sigma**2 * t**2) - e_ref**2
    errs = []
    for p in (1, 2, 4, 6, 10):
        m, v = _ode_moments(make_basis(1, p, "hermite", orthonormal=orthonormal), mu, sigma, t)
        errs.append((abs(m - e_ref) / e_ref, abs(v - v_ref) / v_ref))
    e_m, e_v = np.array(errs).T
    assert np.all(np.diff(e_m) < 0) and np.all(np.diff(e_v) < 0)
    assert e_m[-1] < 1e-6 and e_v[-1] < 1e-6


def test_scalar_ode_uniform_converges_to_closed_form() -> None:
    """Source: closed form for a = μ + σξ, ξ ~ U(−1,1): E{e^{at}} = e^{μt} sinh(σt)/(σt),
    E{e^{2at}} = e^{2μt} sinh(2σt)/(2σt); gPC (Legendre) error shrinks with p."""
    mu, sigma, t = -0.3, 0.8, 1.5
    e_ref = math.exp(mu * t) * math.sinh(sigma * t) / (sigma * t)
    v_ref = math.exp(2 * mu * t) * math.sinh(2 * sigma * t) / (2 * sigma * t) - e_ref**2
    errs = []
    for p in (1, 2, 4, 8):
        m, v = _ode_moments(make_basis(1, p, "legendre"), mu, sigma, t)
        errs.append((abs(m - e_ref) / e_ref, abs(v - v_ref) / v_ref))
    e_m, e_v = np.array(errs).T
    assert np.all(np.diff(e_m) < 0) and np.all(np.diff(e_v) < 0)
    assert e_m[-1] < 1e-8 and e_v[-1] < 1e-6


# --------------------------------------------------------------------------- statistics


def test_stack_is_vec_of_transpose() -> None:
    """Source: Eq. (36b), X = vec(x_PCᵀ) (column-stacking vec), and (φᵀ⊗I) X = x_PCᵀ φ."""
    rng = np.random.default_rng(6)
    basis = make_basis(2, 2, "legendre")
    x_pc = rng.standard_normal((basis.n_terms, 3))
    X = stack(x_pc)
    np.testing.assert_array_equal(X, x_pc.T.reshape(-1, order="F"))
    np.testing.assert_array_equal(unstack(X, basis), x_pc)
    phi = basis.evaluate(rng.uniform(-1, 1, 2))
    np.testing.assert_allclose(np.kron(phi[None, :], np.eye(3)) @ X, x_pc.T @ phi)
    batch = rng.standard_normal((5, basis.n_terms * 3))
    np.testing.assert_array_equal(stack(unstack(batch, basis.n_terms)), batch)


def test_mean_variance_covariance_against_quadrature() -> None:
    """Source: moments of z(ξ) = Zᵀφ(ξ) computed by brute-force tensor Gauss quadrature."""
    rng = np.random.default_rng(7)
    basis = make_basis(2, 3, ["hermite", "legendre"])
    Z = rng.standard_normal((basis.n_terms, 3))
    nodes, w = _numpy_tensor_rule(basis.family_names, 8)
    z_q = basis.evaluate(nodes) @ Z
    m_ref = w @ z_q
    cov_ref = (z_q - m_ref).T @ ((z_q - m_ref) * w[:, None])
    np.testing.assert_allclose(mean(Z), m_ref, atol=1e-12)
    np.testing.assert_allclose(mean(stack(Z), basis), m_ref, atol=1e-12)
    np.testing.assert_allclose(covariance(Z, basis), cov_ref, atol=1e-10)
    np.testing.assert_allclose(variance(stack(Z), basis), np.diag(cov_ref), atol=1e-10)
    # Batched (time-series) coefficients.
    Zt = np.stack([Z, 2 * Z])
    np.testing.assert_allclose(variance(Zt, basis)[1], 4 * np.diag(cov_ref), atol=1e-9)
    with pytest.raises(ConfigError):
        mean(stack(Z))


# --------------------------------------------------------------------------- helpers


def _numpy_tensor_rule(names: tuple[str, ...], n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss rule for the probability measure, built from numpy directly."""
    rules = []
    for name in names:
        if name == "hermite":
            x, w = hermite_e.hermegauss(n_nodes)
        else:
            x, w = legendre.leggauss(n_nodes)
        rules.append((x, w / w.sum()))
    grids = np.meshgrid(*[r[0] for r in rules], indexing="ij")
    wgrids = np.meshgrid(*[r[1] for r in rules], indexing="ij")
    nodes = np.stack([g.ravel() for g in grids], axis=1)
    weights = np.prod(np.stack([g.ravel() for g in wgrids], axis=1), axis=1)
    return nodes, weights
