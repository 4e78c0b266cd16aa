"""Exact expectations of products of gPC basis functions (Eq. (31), (39)–(40)).

All multivariate expectations factor over the independent ξ_k, because φ_j is a product of
univariate polynomials (Eq. (29)) and φ(ξ) = Π_k φ_k(ξ_k) is the joint density (Sec. III.C).
So the tensor-product Gauss quadrature is applied one dimension at a time: each univariate
table comes from a Gauss rule exact to the degree of its integrand (≤ 3p), and the
multivariate table is the product of univariate entries picked by the multi-indices. This is
the full tensor-product rule, evaluated in O(n_ξ N_p²) (pairs) or O(n_ξ N_p³) (triples)
instead of (p+1)^n_ξ nodes, so it also works for n_ξ = 22.

Entries that vanish by theory are set to exact zeros (no quadrature round-off):
E{φ_a φ_b} = 0 for a ≠ b (orthogonality, Eq. (31c)); E{ξ φ_a φ_b} = 0 unless |a − b| = 1
(three-term recurrence); E{φ_a φ_b φ_c} = 0 unless each degree ≤ the sum of the other two,
and, for a symmetric law, unless a + b + c is even.
"""

from __future__ import annotations

import math

import numpy as np

from offline_synth.errors import ConfigError
from offline_synth.gpc.basis import FloatArray
from offline_synth.gpc.multiindex import Basis


def quadrature_nodes_needed(order: int) -> int:
    """Gauss nodes per dimension exact for degree 3p (triple products): 2n − 1 ≥ 3p."""
    return (3 * int(order) + 1) // 2 + 1


def _univariate_values_at_nodes(basis: Basis, k: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nodes x_q, weights w_q (sum 1) and scaled φ_n(x_q), shape (Q, p + 1), for ξ_k."""
    x, w = basis.families[k].quadrature(quadrature_nodes_needed(basis.order))
    return x, w, basis.univariate_values(k, x)


def univariate_pair_table(basis: Basis, k: int) -> FloatArray:
    """E{φ_a(ξ_k) φ_b(ξ_k)}, a, b = 0 … p: diag of the closed-form norms (Eq. (31c)).

    (The closed form is checked against quadrature in the tests.)
    """
    scale = basis.univariate_scale(k)
    return np.diag(basis.families[k].norms(basis.order) * scale**2)


def univariate_xi_table(basis: Basis, k: int) -> FloatArray:
    """E{ξ_k φ_a(ξ_k) φ_b(ξ_k)}, a, b = 0 … p (nonzero only for |a − b| = 1)."""
    x, w, V = _univariate_values_at_nodes(basis, k)
    table = (V * (w * x)[:, None]).T @ V
    n = np.arange(basis.order + 1)
    return np.where(np.abs(n[:, None] - n[None, :]) == 1, table, 0.0)


def univariate_triple_table(basis: Basis, k: int) -> FloatArray:
    """E{φ_a(ξ_k) φ_b(ξ_k) φ_c(ξ_k)}, a, b, c = 0 … p."""
    _, w, V = _univariate_values_at_nodes(basis, k)
    table = np.einsum("q,qa,qb,qc->abc", w, V, V, V)
    n = np.arange(basis.order + 1)
    a, b, c = n[:, None, None], n[None, :, None], n[None, None, :]
    keep = (a <= b + c) & (b <= a + c) & (c <= a + b)
    if basis.families[k].symmetric:
        keep &= (a + b + c) % 2 == 0
    return np.where(keep, table, 0.0)


def basis_mean(basis: Basis) -> FloatArray:
    """E{φ_j(ξ)}, shape (N_p,): δ_j0 since φ_0 = 1 and φ_j ⟂ φ_0 (Eq. (31))."""
    out = np.ones(basis.n_terms, dtype=np.float64)
    for k in range(basis.n_xi):
        univariate_mean = np.zeros(basis.order + 1)
        univariate_mean[0] = basis.univariate_values(k, 0.0)[0]  # φ_0 is a constant
        out *= univariate_mean[basis.multi_indices[:, k]]
    return out


def gram(basis: Basis) -> FloatArray:
    """E{φ φᵀ} (N_p, N_p), Eq. (31): diagonal with the norms ⟨φ_j²⟩."""
    out = np.ones((basis.n_terms, basis.n_terms), dtype=np.float64)
    for k in range(basis.n_xi):
        idx = basis.multi_indices[:, k]
        out *= univariate_pair_table(basis, k)[idx[:, None], idx[None, :]]
    return out


def xi_gram(basis: Basis) -> FloatArray:
    """E{ξ_k φ φᵀ} for every k, shape (n_ξ, N_p, N_p) (used in Eq. (40a), (40b)).

    E{ξ_k φ_i φ_j} = E{ξ_k φ_{i_k} φ_{j_k}} · Π_{d≠k} E{φ_{i_d} φ_{j_d}}; by orthogonality the
    product is nonzero only where i and j agree off dimension k, and then equals
    ⟨φ_i²⟩ / ⟨φ_{i_k}²⟩.
    """
    mi = basis.multi_indices
    n_p = basis.n_terms
    out = np.zeros((basis.n_xi, n_p, n_p), dtype=np.float64)
    if basis.n_xi == 0:
        return out
    differs = mi[:, None, :] != mi[None, :, :]  # (N_p, N_p, n_ξ) booleans
    n_diff = differs.sum(axis=2)
    for k in range(basis.n_xi):
        idx = mi[:, k]
        same_elsewhere = (n_diff - differs[:, :, k]) == 0
        univariate_norms = np.diag(univariate_pair_table(basis, k))
        rest = basis.norms / univariate_norms[idx]  # Π_{d≠k} ⟨φ_{i_d}²⟩
        xi_k = univariate_xi_table(basis, k)[idx[:, None], idx[None, :]]
        out[k] = np.where(same_elsewhere, xi_k * rest[:, None], 0.0)
    return out


def triple_product(basis: Basis) -> FloatArray:
    """E{φ_i φ_j φ_l}, shape (N_p, N_p, N_p) — O(N_p³) memory, use only where needed."""
    n_p = basis.n_terms
    out = np.ones((n_p, n_p, n_p), dtype=np.float64)
    for k in range(basis.n_xi):
        idx = basis.multi_indices[:, k]
        out *= univariate_triple_table(basis, k)[
            idx[:, None, None], idx[None, :, None], idx[None, None, :]
        ]
    return out


def tensor_quadrature(basis: Basis, n_nodes: int | None = None) -> tuple[FloatArray, FloatArray]:
    """Full tensor-product Gauss rule: nodes (Q, n_ξ) and weights (Q,) summing to 1.

    Q = n_nodes^n_ξ, so only for small n_ξ (checks, non-affine projections).
    Default n_nodes is exact for products of three basis functions.
    """
    n = quadrature_nodes_needed(basis.order) if n_nodes is None else int(n_nodes)
    if basis.n_xi == 0:
        return np.zeros((1, 0)), np.ones(1)
    if n ** basis.n_xi > 5_000_000:
        raise ConfigError(
            f"tensor quadrature with {n}^{basis.n_xi} nodes is too large; use the factored tables"
        )
    rules = [fam.quadrature(n) for fam in basis.families]
    grids = np.meshgrid(*[r[0] for r in rules], indexing="ij")
    wgrids = np.meshgrid(*[r[1] for r in rules], indexing="ij")
    nodes = np.stack([g.ravel() for g in grids], axis=1)
    weights = np.prod(np.stack([g.ravel() for g in wgrids], axis=1), axis=1)
    return nodes, weights


def hermite_triple_closed_form(a: int, b: int, c: int) -> float:
    """E{He_a He_b He_c} for ξ ~ N(0,1): a!b!c!/((s−a)!(s−b)!(s−c)!), s = (a+b+c)/2.

    Zero unless a + b + c is even and (a, b, c) satisfy the triangle inequality.
    """
    total = a + b + c
    if total % 2 or a > b + c or b > a + c or c > a + b:
        return 0.0
    s = total // 2
    num = math.factorial(a) * math.factorial(b) * math.factorial(c)
    den = math.factorial(s - a) * math.factorial(s - b) * math.factorial(s - c)
    return float(num // den)


def legendre_triple_closed_form(a: int, b: int, c: int) -> float:
    """E{P_a P_b P_c} for ξ ~ U(−1,1) (Adams/Neumann formula).

    With s = (a+b+c)/2 and α(n) = C(2n, n)/4ⁿ:  α(s−a) α(s−b) α(s−c) / ((2s + 1) α(s)),
    zero unless a + b + c is even and the triangle inequality holds.
    """
    total = a + b + c
    if total % 2 or a > b + c or b > a + c or c > a + b:
        return 0.0
    s = total // 2

    def alpha(n: int) -> float:
        return math.comb(2 * n, n) / 4.0**n

    return alpha(s - a) * alpha(s - b) * alpha(s - c) / ((2 * s + 1) * alpha(s))
