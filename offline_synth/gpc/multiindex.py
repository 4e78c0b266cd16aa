"""Total-degree multi-indices in graded lexicographic order and the multivariate basis.

Paper Section III.C: φ_j(ξ) = φ_{j_1}(ξ_1) ⋯ φ_{j_nξ}(ξ_nξ) (Eq. (29)), truncated to |j| ≤ p
(Eq. (32)), N_p = (n_ξ + p)! / (n_ξ! p!) terms (Eq. (33)), ordered as in Table 1: by total
degree, and within a degree lexicographically *descending* ((1,0,0) before (0,1,0)).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from offline_synth.errors import ConfigError
from offline_synth.gpc.basis import Family, FloatArray
from offline_synth.gpc.basis import family as family_by_name

IntArray = NDArray[np.int64]


def n_terms(n_xi: int, order: int) -> int:
    """N_p = (n_ξ + p)! / (n_ξ! p!), Eq. (33)."""
    n_xi, order = _check_sizes(n_xi, order)
    return math.comb(n_xi + order, order)


def _compositions(total: int, parts: int) -> Iterator[tuple[int, ...]]:
    """All tuples of ``parts`` non-negative ints summing to ``total``, lexicographically descending."""
    if parts == 0:
        if total == 0:
            yield ()
        return
    if parts == 1:
        yield (total,)
        return
    for first in range(total, -1, -1):
        for rest in _compositions(total - first, parts - 1):
            yield (first, *rest)


def graded_lex_indices(n_xi: int, order: int) -> IntArray:
    """Multi-indices with |j| ≤ p in graded lexicographic order (Table 1), shape (N_p, n_ξ)."""
    n_xi, order = _check_sizes(n_xi, order)
    rows = [c for d in range(order + 1) for c in _compositions(d, n_xi)]
    out = np.array(rows, dtype=np.int64).reshape(len(rows), n_xi)
    out.setflags(write=False)
    return out


def _check_sizes(n_xi: int, order: int) -> tuple[int, int]:
    if int(n_xi) != n_xi or n_xi < 0:
        raise ConfigError(f"number of uncertain variables must be a non-negative integer, got {n_xi!r}")
    if int(order) != order or order < 0:
        raise ConfigError(f"gPC order must be a non-negative integer, got {order!r}")
    return int(n_xi), int(order)


def _readonly(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Basis:
    """A truncated multivariate gPC basis {φ_j : |j| ≤ p} (Eq. (29), (32)).

    ``families[k]`` is the univariate family of ξ_k; ``multi_indices`` is (N_p, n_ξ) in the
    order of Table 1; ``norms[j]`` = ⟨φ_j²⟩ = Π_k ⟨φ_{j_k}²⟩ (Eq. (31c)), all 1 when
    ``orthonormal`` (each univariate φ_n divided by √⟨φ_n²⟩).
    """

    families: tuple[Family, ...]
    order: int
    orthonormal: bool
    multi_indices: IntArray = field(repr=False)
    norms: FloatArray = field(repr=False)

    @property
    def n_xi(self) -> int:
        """Number of uncertain variables ξ_k."""
        return len(self.families)

    @property
    def n_terms(self) -> int:
        """N_p, the number of basis functions (Eq. (33))."""
        return int(self.multi_indices.shape[0])

    def univariate_scale(self, k: int) -> FloatArray:
        """Factor applied to the raw univariate φ_n of ξ_k, n = 0 … p (1 or 1/√⟨φ_n²⟩)."""
        raw = self.families[k].norms(self.order)
        return 1.0 / np.sqrt(raw) if self.orthonormal else np.ones_like(raw)

    def univariate_values(self, k: int, xi_k: ArrayLike) -> FloatArray:
        """Scaled univariate φ_0 … φ_p of ξ_k, shape ``xi_k.shape + (p + 1,)``."""
        return self.families[k].evaluate(xi_k, self.order) * self.univariate_scale(k)

    def evaluate(self, xi: ArrayLike) -> FloatArray:
        """φ(ξ) of Eq. (35c) for ξ of shape (..., n_ξ); returns (..., N_p)."""
        x = np.asarray(xi, dtype=np.float64)
        if x.ndim == 0 or x.shape[-1] != self.n_xi:
            raise ConfigError(f"xi must have last axis of length n_xi={self.n_xi}, got shape {x.shape}")
        out = np.ones((*x.shape[:-1], self.n_terms), dtype=np.float64)
        for k in range(self.n_xi):
            values = self.univariate_values(k, x[..., k])  # (..., p + 1)
            out *= values[..., self.multi_indices[:, k]]
        return out

    def index_of(self, multi_index: Sequence[int]) -> int:
        """The single index j' of Table 1 for a multi-index j."""
        target = np.asarray(multi_index, dtype=np.int64)
        if target.shape != (self.n_xi,):
            raise ConfigError(f"multi-index must have {self.n_xi} entries, got {tuple(multi_index)}")
        hits = np.flatnonzero(np.all(self.multi_indices == target, axis=1))
        if hits.size == 0:
            raise ConfigError(f"multi-index {tuple(multi_index)} is not in the order-{self.order} basis")
        return int(hits[0])

    @property
    def family_names(self) -> tuple[str, ...]:
        """Canonical family name of each ξ_k."""
        return tuple(f.name for f in self.families)


def make_basis(
    n_xi: int,
    order: int,
    family: str | Family | Sequence[str | Family] = "hermite",
    *,
    orthonormal: bool = False,
) -> Basis:
    """Total-degree-``order`` basis in ``n_xi`` variables (Eq. (29), (32), (33), Table 1).

    ``family`` is one family for all ξ_k or a sequence with one per ξ_k.
    """
    n_xi, order = _check_sizes(n_xi, order)
    fams = _resolve_families(family, n_xi)
    mi = graded_lex_indices(n_xi, order)
    norms = np.ones(mi.shape[0], dtype=np.float64)
    if not orthonormal:
        for k, fam in enumerate(fams):
            norms *= fam.norms(order)[mi[:, k]]
    return Basis(fams, order, bool(orthonormal), mi, _readonly(norms))


def _resolve_families(
    family: str | Family | Sequence[str | Family], n_xi: int
) -> tuple[Family, ...]:
    if isinstance(family, (str, Family)):
        one = family if isinstance(family, Family) else family_by_name(family)
        return (one,) * n_xi
    fams = tuple(f if isinstance(f, Family) else family_by_name(f) for f in family)
    if len(fams) != n_xi:
        raise ConfigError(f"got {len(fams)} gPC families for {n_xi} uncertain variables")
    return fams
