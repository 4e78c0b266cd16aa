"""A(xi), B(xi), Pi(xi): the uncertain linear model in standard random variables (Eq. 27-28).

Two ways to choose what is uncertain:
- `entries` (the paper's way, Section V.D): chosen entries of A, each an independent standard
  variable: A(xi) = A0 + sum_k s_k xi_k E_(p_k, q_k) with s_k = sigma(A_pq) of Eq. (26).
- `params` (beyond the paper): chosen coefficients theta_i of the airframe (Table 5's, or any
  other of the schema, docs/airframe-schema.md, given a sigma), theta_i = mu_i + s_i xi_i;
  A(xi) = A0 + sum_k s_k xi_k dA/dtheta_k (Eq. 24), and likewise B and Pi, so every entry a
  coefficient moves is moved together (correlated entries).
For a uniform family xi_k is uniform on [-1, 1] (variance 1/3), so s_k = sqrt(3) sigma_k.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES
from offline_synth.errors import ConfigError
from offline_synth.linearize import Linearization

PAPER_ENTRIES: tuple[tuple[int, int], ...] = ((7, 7), (9, 7), (11, 7))


@dataclass(frozen=True)
class UncertainModel:
    """Affine-in-xi model: M(xi) = M0 + sum_k xi_k M_k for M in (A, B, Pi)."""

    kind: str  # "entries" | "params" | "none"
    labels: tuple[str, ...]  # e.g. "A(7,7)" or "CZ0"
    family: str  # "hermite" | "legendre"
    scales: np.ndarray  # s_k
    A0: np.ndarray
    B0: np.ndarray
    Pi0: np.ndarray
    A_list: tuple[np.ndarray, ...]
    B_list: tuple[np.ndarray, ...]
    Pi_list: tuple[np.ndarray, ...]

    @property
    def n_xi(self) -> int:
        return len(self.labels)

    def A_at(self, xi: np.ndarray) -> np.ndarray:
        return self.A0 + sum((x * Ak for x, Ak in zip(xi, self.A_list)), np.zeros_like(self.A0))

    def B_at(self, xi: np.ndarray) -> np.ndarray:
        return self.B0 + sum((x * Bk for x, Bk in zip(xi, self.B_list)), np.zeros_like(self.B0))

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "labels": list(self.labels),
            "family": self.family,
            "scales": [float(s) for s in self.scales],
        }


def _scale(sigma: float, family: str) -> float:
    if family == "hermite":
        return sigma
    if family == "legendre":
        return math.sqrt(3.0) * sigma
    raise ConfigError(f"unknown basis family {family!r} (hermite, legendre)")


def nominal_model(lin: Linearization) -> UncertainModel:
    """No uncertainty: the nominal filter's design model, A_nom = E{A(xi)}."""
    return UncertainModel("none", (), "hermite", np.zeros(0), lin.A, lin.B, lin.Pi, (), (), ())


def entries_model(
    lin: Linearization, entries: Sequence[tuple[int, int]] = PAPER_ENTRIES, family: str = "hermite"
) -> UncertainModel:
    """The paper's way: independent uncertain entries of A (1-based row, col)."""
    std = lin.A_std
    A_list, scales, labels = [], [], []
    seen = set()
    for row, col in entries:
        if not (1 <= row <= 12 and 1 <= col <= 12):
            raise ConfigError(f"entry ({row},{col}) is outside the 12x12 A matrix")
        if (row, col) in seen:
            raise ConfigError(f"entry ({row},{col}) is listed twice")
        seen.add((row, col))
        sigma = float(std[row - 1, col - 1])
        if sigma == 0.0:
            raise ConfigError(f"entry A({row},{col}) has sigma 0: no coefficient moves it")
        s = _scale(sigma, family)
        E = np.zeros_like(lin.A)
        E[row - 1, col - 1] = s
        A_list.append(E)
        scales.append(s)
        labels.append(f"A({row},{col})")
    zB, zP = np.zeros_like(lin.B), np.zeros_like(lin.Pi)
    return UncertainModel(
        "entries", tuple(labels), family, np.array(scales), lin.A, lin.B, lin.Pi,
        tuple(A_list), tuple(zB for _ in A_list), tuple(zP for _ in A_list),
    )  # fmt: skip


def params_model(lin: Linearization, params: Sequence[str], family: str = "hermite") -> UncertainModel:
    """Beyond the paper: uncertain physical coefficients of the airframe (correlated entries).

    Any coefficient of `COEFFICIENT_NAMES` with sigma > 0 in the airframe file; each moves A, B
    and Pi by its exact sensitivity at the mean trim (Eq. 24, offline_synth.linearize).
    """
    A_list, B_list, P_list, scales, labels = [], [], [], [], []
    for name in params:
        if name not in COEFFICIENT_NAMES:
            raise ConfigError(f"unknown coefficient {name!r} (known: {', '.join(COEFFICIENT_NAMES)})")
        if name in labels:
            raise ConfigError(f"coefficient {name} is listed twice")
        i = COEFFICIENT_NAMES.index(name)
        sigma = float(lin.theta_std[i])
        if sigma == 0.0:
            raise ConfigError(f"coefficient {name} has sigma 0 in the airframe file")
        s = _scale(sigma, family)
        A_list.append(s * lin.dA[i])
        B_list.append(s * lin.dB[i])
        P_list.append(s * lin.dPi[i])
        scales.append(s)
        labels.append(name)
    return UncertainModel(
        "params", tuple(labels), family, np.array(scales), lin.A, lin.B, lin.Pi,
        tuple(A_list), tuple(B_list), tuple(P_list),
    )  # fmt: skip


def parse_entries(tokens: Sequence[str]) -> list[tuple[int, int]]:
    """'7,7 9,7 11,7' (as separate tokens) -> [(7, 7), (9, 7), (11, 7)]."""
    out = []
    for tok in tokens:
        for part in tok.split():
            try:
                r, c = part.split(",")
                out.append((int(r), int(c)))
            except ValueError:
                raise ConfigError(f"bad entry {part!r}: expected ROW,COL like 7,7") from None
    if not out:
        raise ConfigError("no uncertain entries given")
    return out


def parse_params(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise ConfigError("no uncertain coefficients given")
    return names


def all_uncertain_params(lin: Linearization) -> list[str]:
    """Every coefficient with sigma > 0 (the MTD: 22 of Table 5's 23, C_Xa has sigma 0)."""
    return [n for n, s in zip(COEFFICIENT_NAMES, lin.theta_std) if s > 0]
