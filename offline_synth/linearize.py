"""Linearization at trim (Eq. 16) and the map from uncertain coefficients to A, B, Pi (Eq. 22-26).

Jacobians by complex step, exact to round-off: df/dx_j = Im f(x + i h e_j) / h with h = 1e-30.
Because the aerodynamic model is linear in theta (Eq. 22), f = f_bar + sum_i g_i theta_i and
dA/dtheta_i = dg_i/dx (Eq. 24) is computed exactly as the complex-step Jacobian of
f(x; e_i) - f(x; 0). All partials are taken at ONE trim, the mean-parameter trim (as Table 3).

Every coefficient of the airframe schema has its sensitivity (dA has one slice per
`COEFFICIENT_NAMES` entry). C_m_alpha_dot multiplies alpha_dot, which the other coefficients
move, so f is affine in each theta_i with the others fixed but not linear in theta
(offline_synth.dynamics): for C_m_alpha_dot's own slice, and for every slice when its mean is
nonzero, g_i = f(x; mu + e_i) - f(x; mu) is the exact partial df/dtheta_i at the mean and
dA/dtheta_i its Jacobian; A_at(theta) is then first order in theta - mu.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe
from offline_synth.dynamics import (
    IDX,
    N_INPUTS,
    N_STATES,
    N_WIND,
    ModelConstants,
    derivatives,
    uses_alpha_dot,
)
from offline_synth.trim import TrimResult, trim

_H = 1e-30


def complex_step_jacobian(fun: Callable[[np.ndarray], np.ndarray], z0: np.ndarray) -> np.ndarray:
    """d fun / d z at z0 by complex step (fun must be complex-analytic in z)."""
    z0 = np.asarray(z0, dtype=float)
    cols = []
    for j in range(z0.size):
        z = z0.astype(complex)
        z[j] += 1j * _H
        cols.append(np.imag(fun(z)) / _H)
    return np.stack(cols, axis=1)


@dataclass(frozen=True)
class Linearization:
    """A, B, Pi at the mean-parameter trim, and their exact sensitivities to each theta_i.

    dA[i] = dA/dtheta_i (Eq. 24), shape (m, 12, 12) with m = len(COEFFICIENT_NAMES); likewise
    dB (m, 12, 4), dPi (m, 12, 3).
    """

    trim: TrimResult
    A: np.ndarray
    B: np.ndarray
    Pi: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dPi: np.ndarray
    theta_mean: np.ndarray
    theta_std: np.ndarray
    coefficient_names: tuple[str, ...] = COEFFICIENT_NAMES

    @staticmethod
    def _std(d: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        # Eq. (26): sigma^2(A_pq) = sum_i (dA_pq/dtheta_i sigma_i)^2
        return np.sqrt(np.einsum("i,ipq->pq", sigma**2, d**2))

    @property
    def A_std(self) -> np.ndarray:
        return self._std(self.dA, self.theta_std)

    @property
    def B_std(self) -> np.ndarray:
        return self._std(self.dB, self.theta_std)

    @property
    def Pi_std(self) -> np.ndarray:
        return self._std(self.dPi, self.theta_std)

    def A_at(self, theta: np.ndarray) -> np.ndarray:
        """A for another coefficient vector, at the same (mean) trim: exact, A is affine in theta."""
        return self.A + np.einsum("i,ipq->pq", np.asarray(theta) - self.theta_mean, self.dA)

    def B_at(self, theta: np.ndarray) -> np.ndarray:
        return self.B + np.einsum("i,ipq->pq", np.asarray(theta) - self.theta_mean, self.dB)


def _jacobians(
    x0: np.ndarray, u0: np.ndarray, theta: np.ndarray, rho: float, mc: ModelConstants
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w0 = np.zeros(N_WIND)
    A = complex_step_jacobian(lambda x: derivatives(x, u0, w0, theta, rho, mc), x0)
    B = complex_step_jacobian(lambda u: derivatives(x0, u, w0, theta, rho, mc), u0)
    Pi = complex_step_jacobian(lambda w: derivatives(x0, u0, w, theta, rho, mc), w0)
    return A, B, Pi


def linearize(af: Airframe, trim_result: TrimResult | None = None) -> Linearization:
    """Eq. (16) at the mean-parameter trim, plus Eq. (24) sensitivities for every coefficient."""
    tr = trim(af) if trim_result is None else trim_result
    mc = ModelConstants.from_airframe(af)
    theta_mean = af.theta_mean
    rho = tr.rho_kg_m3
    A, B, Pi = _jacobians(tr.x, tr.u, tr.theta, rho, mc)
    m = len(COEFFICIENT_NAMES)
    dA = np.empty((m, N_STATES, N_STATES))
    dB = np.empty((m, N_STATES, N_INPUTS))
    dPi = np.empty((m, N_STATES, N_WIND))
    # f(x; theta) - f(x; 0) with theta = e_i is exactly g_i(x) (Eq. 22); its Jacobian is Eq. (24).
    # C_m_alpha_dot's own term, and every term when its mean is nonzero: f(x; mu + e_i) -
    # f(x; mu), the exact partial at the mean (docstring: alpha_dot depends on theta).
    bilinear = uses_alpha_dot(theta_mean)
    w0 = np.zeros(N_WIND)
    for i in range(m):
        zero = theta_mean if bilinear or i == IDX["Cmad"] else np.zeros(m)
        e_i = zero.copy()
        e_i[i] += 1.0

        def g_x(x: np.ndarray, e: np.ndarray = e_i, z: np.ndarray = zero) -> np.ndarray:
            return derivatives(x, tr.u, w0, e, rho, mc) - derivatives(x, tr.u, w0, z, rho, mc)

        def g_u(u: np.ndarray, e: np.ndarray = e_i, z: np.ndarray = zero) -> np.ndarray:
            return derivatives(tr.x, u, w0, e, rho, mc) - derivatives(tr.x, u, w0, z, rho, mc)

        def g_w(w: np.ndarray, e: np.ndarray = e_i, z: np.ndarray = zero) -> np.ndarray:
            return derivatives(tr.x, tr.u, w, e, rho, mc) - derivatives(tr.x, tr.u, w, z, rho, mc)

        dA[i] = complex_step_jacobian(g_x, tr.x)
        dB[i] = complex_step_jacobian(g_u, tr.u)
        dPi[i] = complex_step_jacobian(g_w, w0)
    return Linearization(
        trim=tr,
        A=A,
        B=B,
        Pi=Pi,
        dA=dA,
        dB=dB,
        dPi=dPi,
        theta_mean=theta_mean,
        theta_std=af.theta_std,
    )


@dataclass(frozen=True)
class UncertainEntry:
    """One entry of A with its mean, sigma and CV (Eq. 25-26); row/col are 1-based (Table 3)."""

    row: int
    col: int
    mean: float
    std: float

    @property
    def cv(self) -> float:
        return self.std / abs(self.mean) if self.mean != 0 else float("inf")


def uncertain_entries(lin: Linearization, rel_tol: float = 1e-12) -> list[UncertainEntry]:
    """Every A entry with sigma > 0 (relative to the largest sigma, to drop round-off)."""
    std = lin.A_std
    cutoff = rel_tol * float(np.max(std))
    out = []
    for p in range(N_STATES):
        for q in range(N_STATES):
            if std[p, q] > cutoff:
                out.append(UncertainEntry(p + 1, q + 1, float(lin.A[p, q]), float(std[p, q])))
    return out
