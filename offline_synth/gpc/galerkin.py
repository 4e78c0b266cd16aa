"""Galerkin projection of an uncertain linear system affine in ξ (paper Eq. (36)–(41)).

Ordering (Eq. (36b)): the gPC state is X = vec(x_PCᵀ), coefficient-major — first all n
states of coefficient 0, then coefficient 1, … — and Φ_x(ξ) = φ(ξ) ⊗ I_n. With
A(ξ) = A_0 + Σ_k ξ_k A_k this gives, by Kronecker structure,

    𝒜 = E{φφᵀ} ⊗ A_0 + Σ_k E{ξ_k φφᵀ} ⊗ A_k                    (40a)
    ℬ = E{φ} ⊗ B_0 + Σ_k E{ξ_k φ} ⊗ B_k                         (40b)
    𝒢 = E{φ} ⊗ G = e_0 ⊗ G      (likewise 𝒟, ℱ)                 (40c, e, f)
    𝒞 = E{φφᵀ} ⊗ C              (likewise ℒ)                    (40d, g)
    M = E{φφᵀ} ⊗ I_n                                           (39)

and the normalized system of Eq. (41) multiplies each by M⁻¹ (M is diagonal).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from offline_synth.errors import ConfigError
from offline_synth.gpc.basis import FloatArray
from offline_synth.gpc.expectations import basis_mean, gram, xi_gram
from offline_synth.gpc.multiindex import Basis

KronTerm = tuple[FloatArray, FloatArray]

# ----------------------------------------------------------------------------- validation


def _matrix(name: str, a: ArrayLike) -> FloatArray:
    m = np.asarray(a, dtype=np.float64)
    if m.ndim != 2:
        raise ConfigError(f"{name} must be a 2-D matrix, got shape {m.shape}")
    return m


def _affine_terms(
    name: str, basis: Basis, m0: ArrayLike, m_list: Sequence[ArrayLike | None] | None
) -> tuple[FloatArray, list[FloatArray | None]]:
    """M_0 and the list of M_k (None where M_k is absent or all zero), checked for shape."""
    base = _matrix(f"{name}0", m0)
    items = [] if m_list is None else list(m_list)
    if m_list is not None and len(items) != basis.n_xi:
        raise ConfigError(
            f"{name}_list has {len(items)} matrices but the basis has n_xi={basis.n_xi}"
        )
    out: list[FloatArray | None] = []
    for k, item in enumerate(items):
        if item is None:
            out.append(None)
            continue
        mk = _matrix(f"{name}_{k}", item)
        if mk.shape != base.shape:
            raise ConfigError(f"{name}_{k} has shape {mk.shape}, expected {base.shape}")
        out.append(mk if np.any(mk) else None)
    out.extend([None] * (basis.n_xi - len(out)))
    return base, out


# ----------------------------------------------------------------------------- projections


def _kron(left: FloatArray, right: FloatArray) -> FloatArray:
    """left ⊗ right as float64."""
    return np.asarray(np.kron(left, right), dtype=np.float64)


def kronecker_terms(
    basis: Basis, A0: ArrayLike, A_list: Sequence[ArrayLike | None] | None
) -> tuple[KronTerm, ...]:
    """The (left, right) factors with 𝒜 = Σ left ⊗ right (Eq. (40a)), zero A_k skipped.

    The first term is (E{φφᵀ}, A_0), then (E{ξ_k φφᵀ}, A_k) for every nonzero A_k.
    For solvers that exploit the Kronecker-sum structure instead of the dense 𝒜.
    """
    base, terms = _affine_terms("A", basis, A0, A_list)
    if base.shape[0] != base.shape[1]:
        raise ConfigError(f"A0 must be square, got shape {base.shape}")
    return _kron_terms(gram(basis), xi_gram(basis), base, terms)


def _kron_terms(
    e_pair: FloatArray, e_xi: FloatArray, base: FloatArray, terms: list[FloatArray | None]
) -> tuple[KronTerm, ...]:
    out: list[KronTerm] = [(e_pair, base)]
    out.extend((e_xi[k], mk) for k, mk in enumerate(terms) if mk is not None)
    return tuple(out)


def _kron_sum(terms: Sequence[KronTerm], row_scale: FloatArray | None = None) -> FloatArray:
    """Σ (diag(row_scale) left) ⊗ right, accumulated block-wise in place.

    The left factors (E{φφᵀ}, E{ξ_k φφᵀ}, E{φ}) are sparse, so only their nonzero blocks are
    written: out[i-block, j-block] += left[i, j] · right, vectorized over the nonzeros. The
    result equals Σ np.kron(left, right) without a dense temporary per term.
    """
    (l0, r0) = terms[0]
    n_i, n_j, n_a, n_b = l0.shape[0], l0.shape[1], r0.shape[0], r0.shape[1]
    out = np.zeros((n_i, n_a, n_j, n_b), dtype=np.float64)
    for left, right in terms:
        lhs = left if row_scale is None else left * row_scale[:, None]
        ii, jj = np.nonzero(lhs)
        out[ii, :, jj, :] += lhs[ii, jj][:, None, None] * right[None, :, :]
    return out.reshape(n_i * n_a, n_j * n_b)


def project_matrix(
    basis: Basis, A0: ArrayLike, A_list: Sequence[ArrayLike | None] | None
) -> FloatArray:
    """𝒜 = E{Φ_x A(ξ) Φ_xᵀ} = E{φφᵀ}⊗A_0 + Σ_k E{ξ_k φφᵀ}⊗A_k (Eq. (40a)), unnormalized."""
    return _kron_sum(kronecker_terms(basis, A0, A_list))


def project_input(
    basis: Basis, B0: ArrayLike, B_list: Sequence[ArrayLike | None] | None
) -> FloatArray:
    """ℬ = E{Φ_x B(ξ)} = E{φ}⊗B_0 + Σ_k E{ξ_k φ}⊗B_k (Eq. (40b)), unnormalized."""
    base, terms = _affine_terms("B", basis, B0, B_list)
    e_xi = xi_gram(basis)
    pairs = [(basis_mean(basis)[:, None], base)]
    # E{ξ_k φ_j} = E{ξ_k φ_j φ_0} because φ_0 = 1.
    pairs.extend((e_xi[k][:, :1], mk) for k, mk in enumerate(terms) if mk is not None)
    return _kron_sum(pairs)


def project_constant(basis: Basis, G: ArrayLike) -> FloatArray:
    """𝒢 = E{Φ_x G} = E{φ}⊗G = e_0⊗G (Eq. (40c); also 𝒟, ℱ of (40e, f))."""
    return _kron(basis_mean(basis)[:, None], _matrix("G", G))


def project_output(basis: Basis, C: ArrayLike) -> FloatArray:
    """𝒞 = E{Φ_y C Φ_xᵀ} = E{φφᵀ}⊗C (Eq. (40d); also ℒ of (40g)), unnormalized."""
    return _kron(gram(basis), _matrix("C", C))


def mass_matrix(basis: Basis, n: int) -> FloatArray:
    """M = E{Φ Φᵀ} = E{φφᵀ}⊗I_n, diagonal with the norms (Eq. (39))."""
    if int(n) != n or n < 0:
        raise ConfigError(f"mass matrix size must be a non-negative integer, got {n!r}")
    return _kron(np.diag(basis.norms), np.eye(int(n)))


# ----------------------------------------------------------------------------- system


@dataclass(frozen=True, eq=False)
class GalerkinSystem:
    """The normalized deterministic gPC system of Eq. (41).

        Ẋ = A X + B u + G η,   Y = C X + D u + F η,   Z = L X

    with A = M_x⁻¹𝒜, B = M_x⁻¹ℬ, G = M_x⁻¹𝒢, C = M_y⁻¹𝒞, D = M_y⁻¹𝒟, F = M_y⁻¹ℱ,
    L = M_z⁻¹ℒ. All vectors are coefficient-major (X = vec(x_PCᵀ), Eq. (36b)); the noise
    η and the input u are deterministic and not expanded.
    """

    basis: Basis
    A: FloatArray = field(repr=False)
    B: FloatArray = field(repr=False)
    G: FloatArray = field(repr=False)
    C: FloatArray = field(repr=False)
    D: FloatArray = field(repr=False)
    F: FloatArray = field(repr=False)
    L: FloatArray = field(repr=False)

    @property
    def n_x(self) -> int:
        """States of the original (unexpanded) system."""
        return self.A.shape[0] // self.basis.n_terms

    @property
    def n_y(self) -> int:
        """Measurements of the original system."""
        return self.C.shape[0] // self.basis.n_terms

    @property
    def n_z(self) -> int:
        """Outputs of interest of the original system."""
        return self.L.shape[0] // self.basis.n_terms

    @property
    def n_u(self) -> int:
        """Deterministic inputs."""
        return self.B.shape[1]

    @property
    def n_eta(self) -> int:
        """Exogenous (noise) inputs."""
        return self.G.shape[1]


def galerkin_system(
    basis: Basis,
    A0: ArrayLike,
    A_list: Sequence[ArrayLike | None] | None,
    B0: ArrayLike,
    B_list: Sequence[ArrayLike | None] | None,
    G: ArrayLike,
    C: ArrayLike,
    F: ArrayLike,
    L: ArrayLike,
    *,
    D: ArrayLike | None = None,
) -> GalerkinSystem:
    """Project ẋ = A(ξ)x + B(ξ)u + Gη, y = Cx + Du + Fη, z = Lx (Eq. (28)) to Eq. (41).

    A(ξ) = A0 + Σ_k ξ_k A_list[k], B(ξ) likewise (None entries or a None list: no ξ_k term);
    G, C, D, F, L are deterministic. D defaults to zero.
    """
    a0, a_terms = _affine_terms("A", basis, A0, A_list)
    b0, b_terms = _affine_terms("B", basis, B0, B_list)
    g, c, f, l_mat = (_matrix(n, m) for n, m in (("G", G), ("C", C), ("F", F), ("L", L)))
    d = np.zeros((c.shape[0], b0.shape[1])) if D is None else _matrix("D", D)
    _check_shapes(a0, b0, g, c, d, f, l_mat)

    e_pair, e_xi, e_mean = gram(basis), xi_gram(basis), basis_mean(basis)
    inv_norms = 1.0 / basis.norms  # M⁻¹ is diag(1/⟨φ_j²⟩) ⊗ I (Eq. (39), (41))
    A = _kron_sum(_kron_terms(e_pair, e_xi, a0, a_terms), inv_norms)
    b_pairs = [(e_mean[:, None], b0)]
    b_pairs.extend((e_xi[k][:, :1], mk) for k, mk in enumerate(b_terms) if mk is not None)
    B = _kron_sum(b_pairs, inv_norms)
    noise_col = (e_mean * inv_norms)[:, None]
    eye_np = e_pair * inv_norms[:, None]
    return GalerkinSystem(
        basis=basis,
        A=A,
        B=B,
        G=_kron(noise_col, g),
        C=_kron(eye_np, c),
        D=_kron(noise_col, d),
        F=_kron(noise_col, f),
        L=_kron(eye_np, l_mat),
    )


def _check_shapes(
    a0: FloatArray,
    b0: FloatArray,
    g: FloatArray,
    c: FloatArray,
    d: FloatArray,
    f: FloatArray,
    l_mat: FloatArray,
) -> None:
    n_x = a0.shape[0]
    checks = [
        ("A0", a0.shape, (n_x, n_x)),
        ("B0", b0.shape, (n_x, b0.shape[1])),
        ("G", g.shape, (n_x, g.shape[1])),
        ("C", c.shape, (c.shape[0], n_x)),
        ("D", d.shape, (c.shape[0], b0.shape[1])),
        ("F", f.shape, (c.shape[0], g.shape[1])),
        ("L", l_mat.shape, (l_mat.shape[0], n_x)),
    ]
    for name, got, want in checks:
        if got != want:
            raise ConfigError(f"{name} has shape {got}, expected {want}")


# ----------------------------------------------------------------------------- statistics


def _n_terms_of(basis: Basis | int) -> int:
    n_p = basis.n_terms if isinstance(basis, Basis) else int(basis)
    if n_p < 1:
        raise ConfigError(f"number of gPC terms must be positive, got {n_p}")
    return n_p


def stack(Z: ArrayLike) -> FloatArray:
    """(..., N_p, n) coefficient array → (..., N_p·n) coefficient-major vector (Eq. (36b))."""
    z = np.asarray(Z, dtype=np.float64)
    if z.ndim < 2:
        raise ConfigError(f"stack needs a (..., N_p, n) coefficient array, got shape {z.shape}")
    return z.reshape(*z.shape[:-2], z.shape[-2] * z.shape[-1])


def unstack(X: ArrayLike, basis: Basis | int) -> FloatArray:
    """(..., N_p·n) coefficient-major vector → (..., N_p, n) coefficient array (Eq. (36b))."""
    x = np.asarray(X, dtype=np.float64)
    n_p = _n_terms_of(basis)
    if x.ndim < 1 or x.shape[-1] % n_p:
        raise ConfigError(f"a stacked gPC vector needs a multiple of N_p={n_p} entries, got {x.shape}")
    return x.reshape(*x.shape[:-1], n_p, x.shape[-1] // n_p)


def _coefficients(Z: ArrayLike, basis: Basis | None) -> FloatArray:
    z = np.asarray(Z, dtype=np.float64)
    if z.ndim == 1:
        if basis is None:
            raise ConfigError("a stacked gPC vector needs its basis to be split into coefficients")
        return unstack(z, basis)
    if basis is not None and z.shape[-2] != basis.n_terms:
        raise ConfigError(
            f"coefficient array has {z.shape[-2]} terms on axis -2, basis has {basis.n_terms}"
        )
    return z


def mean(Z: ArrayLike, basis: Basis | None = None) -> FloatArray:
    """E{z̃} = Z_0 (Eq. (36a) with E{φ_j} = δ_j0).

    Z is (..., N_p, n) coefficients, or a 1-D stacked vector (then ``basis`` is required).
    """
    return _coefficients(Z, basis)[..., 0, :]


def variance(Z: ArrayLike, basis: Basis) -> FloatArray:
    """Var{z̃_i} = Σ_{j≥1} Z_{j,i}² ⟨φ_j²⟩ (Eq. (31), (36a)); shape (..., n)."""
    z = _coefficients(Z, basis)
    return np.einsum("j,...ji->...i", basis.norms[1:], z[..., 1:, :] ** 2)


def covariance(Z: ArrayLike, basis: Basis) -> FloatArray:
    """Cov{z̃} = Σ_{j≥1} ⟨φ_j²⟩ Z_j Z_jᵀ (Eq. (31), (36a)); shape (..., n, n)."""
    z = _coefficients(Z, basis)
    zj = z[..., 1:, :]
    return np.einsum("j,...ja,...jb->...ab", basis.norms[1:], zj, zj)
