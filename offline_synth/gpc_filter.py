"""The gPC H-infinity filter problem: how noise enters the Galerkin system (issue #3 item 4).

The Galerkin projection (Eq. 40c, 40f) of a deterministic noise input gives G and F that are
nonzero only in the zeroth coefficient block: the higher-coefficient outputs Y_j (j >= 1) are
noise-free, fictitious measurements (the real y is deterministic, so Y_j = 0 is "known"). Three
formulations are offered; each changes gamma, ||K|| and the variance the filter reports:

- ``exact``: the Galerkin G, F as they are. R = F F' is singular on the higher channels; the
  Riccati route must regularize them (eps_reg), the gain on them grows without bound as the
  regularization shrinks, and the reported variance collapses to almost nothing: a number
  that says nothing about robustness.
- ``eps``: noise of weight `eps` on every higher measurement channel (extra noise inputs),
  making the problem regular; eps -> 0 recovers ``exact``, larger eps trusts the fictitious
  measurements less.
- ``blockwise``: the exogenous noise enters every coefficient block independently,
  G_b = I_Np (x) G and F_b = I_Np (x) F. This is what reproduced the paper's ~25 % variance
  reduction in an independent prototype, so it is probably what the paper did.

The H-infinity cost is E{||z_tilde||^2} (Eq. 51-52): with a non-normalized basis the outputs of
coefficient j are weighted by sqrt(<phi_j^2>), i.e. L_H = (diag(sqrt(norms)) (x) I) L.
"""

from __future__ import annotations

import numpy as np

from offline_synth.errors import ConfigError
from offline_synth.gpc import GalerkinSystem
from offline_synth.hinf import FilterProblem

FORMULATIONS = ("exact", "eps", "blockwise")


def hinf_problem(
    gs: GalerkinSystem, n_y: int, formulation: str = "blockwise", eps: float = 1e-2
) -> FilterProblem:
    """The FilterProblem (A, G, C, F, L) of Eq. (44)-(45) for the chosen noise formulation."""
    if formulation not in FORMULATIONS:
        raise ConfigError(f"unknown formulation {formulation!r} ({', '.join(FORMULATIONS)})")
    n_p = gs.basis.n_terms
    norms = np.asarray(gs.basis.norms, dtype=float)
    n_z = gs.L.shape[0] // n_p
    L_H = np.kron(np.diag(np.sqrt(norms)), np.eye(n_z)) @ gs.L  # Eq. (51)-(52)
    G: np.ndarray = gs.G
    F: np.ndarray = gs.F
    if n_p > 1 and formulation == "blockwise":
        n_x = gs.A.shape[0] // n_p
        G0 = gs.G[:n_x, :]
        F0 = gs.F[:n_y, :]
        G = np.kron(np.eye(n_p), G0)
        F = np.kron(np.eye(n_p), F0)
    elif n_p > 1 and formulation == "eps":
        if not eps > 0:
            raise ConfigError(f"eps must be > 0 for the eps formulation, got {eps!r}")
        extra = np.zeros((gs.C.shape[0], n_y * (n_p - 1)))
        extra[n_y:, :] = eps * np.eye(n_y * (n_p - 1))
        G = np.hstack([gs.G, np.zeros((gs.A.shape[0], n_y * (n_p - 1)))])
        F = np.hstack([gs.F, extra])
    return FilterProblem(A=gs.A, G=G, C=gs.C, F=F, L=L_H)
