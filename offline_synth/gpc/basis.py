"""Univariate Wiener–Askey polynomial families for gPC (paper Section III.C, Eq. (29)–(31), (54)).

Two families are provided, each orthogonal with respect to a *probability* measure:

* ``hermite``: probabilists' Hermite polynomials He_n (Eq. (54)), ξ ~ N(0, 1) on (-∞, ∞),
  ⟨He_n²⟩ = n!.
* ``legendre``: Legendre polynomials P_n, ξ ~ U(-1, 1) (density 1/2 on [-1, 1]),
  ⟨P_n²⟩ = 1/(2n + 1).

Both are evaluated by their three-term recurrences, so any array shape is accepted.
Gauss quadrature weights are normalized to sum to 1 (an expectation, not an integral).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import hermite_e, legendre
from numpy.typing import ArrayLike, NDArray

from offline_synth.errors import ConfigError

FloatArray = NDArray[np.float64]

_ALIASES = {
    "hermite": "hermite",
    "hermite_e": "hermite",
    "gaussian": "hermite",
    "normal": "hermite",
    "legendre": "legendre",
    "uniform": "legendre",
}


@dataclass(frozen=True)
class Family:
    """One univariate gPC family of the Wiener–Askey scheme.

    ``name`` is the canonical family name, ``distribution`` the law of ξ it is orthogonal
    for, ``support_lo``/``support_hi`` the support Ω_k of that law (Eq. (31a)), and
    ``symmetric`` whether that law is symmetric about 0 (then φ_n has the parity of n).
    """

    name: str
    distribution: str
    support_lo: float
    support_hi: float
    symmetric: bool

    def evaluate(self, xi: ArrayLike, max_degree: int) -> FloatArray:
        """φ_0(ξ) … φ_P(ξ) for every element of ``xi``: shape ``xi.shape + (P + 1,)``."""
        x = np.asarray(xi, dtype=np.float64)
        P = _check_degree(max_degree)
        out = np.empty((*x.shape, P + 1), dtype=np.float64)
        out[..., 0] = 1.0
        if P >= 1:
            out[..., 1] = x
        for n in range(1, P):
            if self.name == "hermite":
                # He_{n+1} = ξ He_n − n He_{n−1}
                out[..., n + 1] = x * out[..., n] - n * out[..., n - 1]
            else:
                # (n+1) P_{n+1} = (2n+1) ξ P_n − n P_{n−1}
                out[..., n + 1] = ((2 * n + 1) * x * out[..., n] - n * out[..., n - 1]) / (n + 1)
        return out

    def norm(self, n: int) -> float:
        """⟨φ_n²⟩ = E{φ_n(ξ)²} (Eq. (31c)): n! for Hermite, 1/(2n+1) for Legendre."""
        n = _check_degree(n)
        if self.name == "hermite":
            return float(math.factorial(n))
        return 1.0 / (2 * n + 1)

    def norms(self, max_degree: int) -> FloatArray:
        """⟨φ_n²⟩ for n = 0 … max_degree."""
        P = _check_degree(max_degree)
        return np.array([self.norm(n) for n in range(P + 1)], dtype=np.float64)

    def quadrature(self, n_nodes: int) -> tuple[FloatArray, FloatArray]:
        """Gauss nodes and weights for this family's probability measure (weights sum to 1).

        Exact for polynomials of degree ≤ 2·n_nodes − 1.
        """
        if int(n_nodes) != n_nodes or n_nodes < 1:
            raise ConfigError(f"quadrature needs a positive integer node count, got {n_nodes!r}")
        if self.name == "hermite":
            x, w = hermite_e.hermegauss(int(n_nodes))
        else:
            x, w = legendre.leggauss(int(n_nodes))
        return np.asarray(x, dtype=np.float64), np.asarray(w / w.sum(), dtype=np.float64)

    def sample(self, rng: np.random.Generator, shape: int | tuple[int, ...]) -> FloatArray:
        """Draws of ξ from this family's distribution."""
        if self.name == "hermite":
            return rng.standard_normal(shape)
        return rng.uniform(-1.0, 1.0, shape)


_FAMILIES = {
    "hermite": Family("hermite", "normal(0, 1)", -math.inf, math.inf, symmetric=True),
    "legendre": Family("legendre", "uniform(-1, 1)", -1.0, 1.0, symmetric=True),
}


def family(name: str) -> Family:
    """The family called ``name`` ("hermite"/"gaussian"/"normal" or "legendre"/"uniform")."""
    if not isinstance(name, str):
        raise ConfigError(f"gPC family must be a name, got {name!r}")
    key = _ALIASES.get(name.strip().lower())
    if key is None:
        known = ", ".join(sorted(_FAMILIES))
        raise ConfigError(f"unknown gPC family {name!r} (known: {known})")
    return _FAMILIES[key]


def _check_degree(n: int) -> int:
    if int(n) != n or n < 0:
        raise ConfigError(f"polynomial degree must be a non-negative integer, got {n!r}")
    return int(n)
