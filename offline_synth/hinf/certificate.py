"""A cheap independent check of an H-infinity filter bound for large n: the bounded-real lemma.

For the error system e' = A_e e + B_e eta, z~ = C_e e (Eq. (44)-(45)), with A_e stable: if a
symmetric P >= 0 satisfies the bounded-real Riccati inequality

    N(P, g) = A_e P + P A_e' + g^-2 P C_e' C_e P + B_e B_e' <= 0,                       (BRL)

then ||C_e (sI - A_e)^-1 B_e||_inf <= g. Proof (frequency domain, no P > 0 needed): with
Phi = (jw - A_e)^-1 and M = C_e Phi P C_e', multiplying (BRL) by C_e Phi on the left and its
conjugate transpose on the right gives T T^H <= M + M^H - g^-2 M M^H = g^2 I - (g I - M/g)(...)^H
<= g^2 I for T = C_e Phi B_e.

The Riccati route's P solves the *regularized* filter Riccati equation with equality at gamma,
which is (BRL) at gamma for the regularized error system; for the original B_e and
P_c = (1 + delta) P, g = (1 + delta) gamma the inequality holds with margin
-delta (g^-2 P C_e' C_e P + B_e B_e') - (regularization terms). It is checked by a Cholesky
factorization of tau I - N (tau = 1e-12 of the size of N's terms: rounding on directions where
all the terms vanish); the smallest delta of (1e-6, 1e-5, 1e-4, 1e-3) that passes is reported.

Stability of A_e is certified by Lyapunov (P > 0 and A_e P + P A_e' < 0, both by Cholesky) and
the spectral abscissa is computed densely up to `dense_eig_max` states; above that it is
estimated by Arnoldi (scipy.sparse.linalg.eigs, rightmost eigenvalues), the Lyapunov test
being the proof of stability. Cost: a few dense n x n products and Cholesky factorizations,
O(n^3) with a small constant, against O((2n)^3) per level of the Hamiltonian method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from offline_synth.errors import SynthesisError
from offline_synth.hinf.problem import FilterProblem, FloatArray, spectral_abscissa

DELTAS = (1e-6, 1e-5, 1e-4, 1e-3)
_ROUNDING = 1e-12


@dataclass(frozen=True)
class Certificate:
    """Outcome of the bounded-real check.

    certified: True when (BRL) holds at bound = gamma (1 + delta); delta: the smallest
    that passed (nan if none); stable_lyapunov: P > 0 and A_e P + P A_e' < 0 (Cholesky);
    spectral_abscissa: max Re eig(A_e) [1/s] (dense or Arnoldi, see abscissa_method);
    dc_gain: sigma_max of the error transfer at w = 0 (a lower bound of the norm).
    """

    certified: bool
    bound: float
    delta: float
    stable_lyapunov: bool
    spectral_abscissa: float
    abscissa_method: str
    dc_gain: float


class _Checked(Protocol):
    @property
    def stable_lyapunov(self) -> bool: ...
    @property
    def spectral_abscissa(self) -> float: ...
    @property
    def certified(self) -> bool: ...


def require_certified(c: _Checked, gamma: float, route: str) -> None:
    """Refuse a gain whose closed loop is not stable or whose bounded-real check fails at gamma
    (a Certificate, or the structured routes' per-block Evidence)."""
    if not (c.stable_lyapunov or c.spectral_abscissa < 0.0):
        raise SynthesisError(
            f"H-inf riccati ({route}): A - K C is not stable (max Re eig {c.spectral_abscissa:.3g} 1/s)"
        )
    if not c.certified:
        raise SynthesisError(
            f"H-inf riccati ({route}): the bounded-real certificate fails at gamma={gamma:.6g}"
        )


def _negative_semidefinite(N: FloatArray, scale: float) -> bool:
    n = N.shape[0]
    try:
        np.linalg.cholesky(_ROUNDING * scale * np.eye(n) - N)
    except np.linalg.LinAlgError:
        return False
    return True


def _positive_definite(N: FloatArray) -> bool:
    try:
        np.linalg.cholesky(N)
    except np.linalg.LinAlgError:
        return False
    return True


def _abscissa(A_e: FloatArray, dense_eig_max: int) -> tuple[float, str]:
    n = A_e.shape[0]
    if n <= dense_eig_max:
        return spectral_abscissa(A_e), "dense eigvals"
    from scipy.sparse.linalg import ArpackNoConvergence, eigs

    try:
        lam = eigs(A_e, k=6, which="LR", return_eigenvectors=False, maxiter=20 * n, tol=1e-8)
        return float(np.max(lam.real)), "Arnoldi (6 rightmost)"
    except ArpackNoConvergence:  # pragma: no cover - depends on the spectrum
        return spectral_abscissa(A_e), "dense eigvals (Arnoldi did not converge)"


def bounded_real_certificate(
    problem: FilterProblem,
    K: FloatArray,
    P: FloatArray,
    gamma: float,
    dense_eig_max: int = 2000,
) -> Certificate:
    """Check ||T_z~eta||_inf <= gamma (1 + delta) for the *unregularized* `problem` with gain K,
    using P (the Riccati solution, original coordinates) as the certificate (module docstring)."""
    err = problem.error_system(K)
    A_e, B_e, C_e = err.A_e, err.B_e, err.C_e
    P = 0.5 * (P + P.T)
    AP = A_e @ P
    lyap = AP + AP.T
    PC = P @ C_e.T
    X = PC @ PC.T
    BB = B_e @ B_e.T
    p_scale = max(float(np.abs(P).max()), 1e-300)
    stable_lyap = _positive_definite(P) and _positive_definite(-lyap)
    abscissa, how = _abscissa(A_e, dense_eig_max)
    stable = stable_lyap or abscissa < 0.0
    del p_scale
    certified, bound, delta = False, math.inf, math.nan
    if stable:
        for d in DELTAS:
            c, g = 1.0 + d, gamma * (1.0 + d)
            N = c * lyap + (c * c / (g * g)) * X + BB
            scale = c * float(np.abs(lyap).max()) + float(np.abs(X).max()) / g**2 + float(np.abs(BB).max())
            if _negative_semidefinite(N, scale):
                certified, bound, delta = True, g, d
                break
    try:
        dc = float(np.linalg.norm(C_e @ np.linalg.solve(-A_e, B_e), 2)) if stable else math.inf
    except np.linalg.LinAlgError:
        dc = math.inf
    return Certificate(certified, bound, delta, stable_lyap, abscissa, how, dc)
