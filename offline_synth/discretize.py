"""Exact zero-order-hold discretization of the observer at the runtime rate (issue #3 item 5).

The continuous observer (Eq. 42) driven by the real measurement y (which is deterministic, so
only the zeroth gPC coefficient of Y is nonzero) is
    X_hat_dot = (A - K C) X_hat + B u + K_0 y,   K_0 = K[:, :n_y],
and with u, y held over each period T:
    X_hat[k+1] = Phi X_hat[k] + Gamma_u u[k] + Gamma_y y[k],
    [[Phi, Gamma], [0, I]] = expm([[A_cl, [B, K_0]], [0, 0]] T).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from offline_synth.errors import ConfigError


@dataclass(frozen=True)
class DiscreteObserver:
    Phi: np.ndarray
    Gamma_u: np.ndarray
    Gamma_y: np.ndarray
    rate_hz: float
    spectral_radius: float


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of x_dot = A x + B u over dt: (Phi, Gamma)."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def discretize_observer(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, K: np.ndarray, n_y: int, rate_hz: float
) -> DiscreteObserver:
    """ZOH of the observer (A - K C, [B, K_0]) at `rate_hz`."""
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ConfigError(f"rate must be a positive number of Hz, got {rate_hz!r}")
    A_cl = A - K @ C
    Phi, Gam = zoh(A_cl, np.hstack([B, K[:, :n_y]]), 1.0 / rate_hz)
    nu = B.shape[1]
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
    return DiscreteObserver(Phi, Gam[:, :nu], Gam[:, nu:], float(rate_hz), rho)
