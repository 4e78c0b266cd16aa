"""Complex least squares with a covariance corrected for coloured residuals.

The equation y = X theta + v holds bin by bin (offline_synth.identify.equations); the estimate
is ordinary least squares on the stacked real and imaginary parts (Morelli & Klein ch. 7):

    theta = (Re(X^H X))^-1 Re(X^H y).

Its covariance as equation-error software usually prints it, s^2 (Re X^H X)^-1 with s^2 the
residual variance, assumes white residuals; real residuals are coloured (turbulence the
equations do not hold exactly, unmodelled dynamics, sensor filtering) and the printed standard
errors are then too small. SIDPAC corrects this with the residual autocorrelation R_vv
(Morelli, "Practical aspects of the equation-error method", 1999):

    Cov = (X^T X)^-1 [sum_ij x_i R_vv(i - j) x_j^T] (X^T X)^-1.

The frequency-domain form of the same sandwich: distinct Fourier bins of a window are (nearly)
uncorrelated, each with the variance of the residual's spectrum S_vv at its frequency, so with
A the stacked real and imaginary rows and a_k their rows of bin k,

    Cov = (A^T A)^-1 [sum_k S_vv(f_k) / 2 (a_k,re a_k,re^T + a_k,im a_k,im^T)] (A^T A)^-1

with S_vv(f) estimated from the residuals themselves, pooled over all windows within
``band_hz`` of f (a smoothed residual periodogram). White residuals give back s^2 (A^T A)^-1.
``colour_factor`` = corrected / white standard error, per parameter.

Noisy regressors (errors in variables). Measured regressors X = X0 + dX bias least squares
towards zero: E[A^T A] = A0^T A0 + N with N = E[dA^T dA], so theta is shrunk by (A0^T A0 + N)^-1
A0^T A0, and the near-collinear rate and surface columns of a closed-loop flight amplify that
(on the sitl campaign: the pitot's and the gyros' noise left Cm* 1 % small). Given N
(equations.PreparedEquation.data: from the sensors' noise spectra), the bias-compensated
estimate (Soderstrom, "Errors-in-variables methods in system identification", Automatica
43, 2007, Sec. 5; Morelli & Klein ch. 5.2.4) is

    theta = (A^T A - N)^-1 A^T b,

the minimizer of |b - A theta|^2 - theta^T N theta, the noise-free residual's unbiased
estimate (``Fit.noise_ssr`` = theta^T N theta). The correction is capped so that it removes at
most half of A^T A along any direction (a noise estimate near the signal's own size is not
trusted); the sandwich above then uses (A^T A - N)^-1 in place of (A^T A)^-1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Fit:
    """Estimate, its corrected and its white-residual covariance, and the fit's evidence."""

    theta: NDArray[np.float64]
    cov: NDArray[np.float64]
    cov_white: NDArray[np.float64]
    residual: NDArray[np.complex128]
    r_squared: float
    dof: int
    spectrum_ratio: float  # max / min of the smoothed residual spectrum (1 for white residuals)
    noise_ssr: float = 0.0  # theta^T N theta: the regressors' noise share of sum |residual|^2

    @property
    def sigma(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.cov))

    @property
    def colour_factor(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.cov) / np.diag(self.cov_white))


def smoothed_spectrum(
    freqs: NDArray[np.float64], power: NDArray[np.float64], band_hz: float
) -> NDArray[np.float64]:
    """``power`` at each of ``freqs`` averaged over the bins within ``band_hz`` of it (the
    smoothed periodogram of the module docstring; also the side-force fit's weights)."""
    order = np.argsort(freqs)
    f, p = freqs[order], power[order]
    c = np.concatenate([[0.0], np.cumsum(p)])
    lo = np.searchsorted(f, f - band_hz, side="left")
    hi = np.searchsorted(f, f + band_hz, side="right")
    s = (c[hi] - c[lo]) / (hi - lo)
    out = np.empty_like(s)
    out[order] = s
    return out


MAX_NOISE_SHARE = 0.5  # the regressor-noise correction removes at most this share of A^T A


def fit_complex(
    y: NDArray[np.complex128],
    X: NDArray[np.complex128],
    freqs_hz: NDArray[np.float64],
    band_hz: float = 0.15,
    noise: NDArray[np.float64] | None = None,
) -> Fit:
    """OLS of y on X (complex, bin by bin) with the coloured-residual covariance; with ``noise``
    (N = E[dA^T dA] of the stacked real rows, (p, p)) bias-compensated for noisy regressors."""
    A = np.concatenate([X.real, X.imag])
    b = np.concatenate([y.real, y.imag])
    n, p = A.shape
    AtA = A.T @ A
    if noise is not None and np.any(noise):
        # the largest share of A^T A the correction removes along a direction: max eig (A^T A)^-1 N
        share = float(np.max(np.abs(np.linalg.eigvals(np.linalg.pinv(AtA) @ noise))))
        noise = noise * min(1.0, MAX_NOISE_SHARE / share)
        AtA = AtA - noise
    inv = np.linalg.pinv(AtA)
    theta = inv @ (A.T @ b)
    e = y - X @ theta
    dof = max(n - p, 1)
    s2 = float(np.sum(np.abs(e) ** 2)) / dof  # variance per real row: |e|^2 holds two
    cov_white = s2 * inv
    # S_vv(f_k): the mean of |e|^2 / 2 per real part near f_k, scaled for the fitted dof
    S = smoothed_spectrum(freqs_hz, np.abs(e) ** 2 / 2.0, band_hz) * n / dof
    meat = (A[: len(y)].T * S) @ A[: len(y)] + (A[len(y) :].T * S) @ A[len(y) :]
    cov = inv @ meat @ inv
    ss = float(np.sum(np.abs(y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(np.abs(e) ** 2)) / ss if ss > 0 else float("nan")
    ratio = float(S.max() / S.min()) if S.min() > 0 else float("inf")
    noise_ssr = float(theta @ noise @ theta) if noise is not None else 0.0
    return Fit(theta, cov, cov_white, e, r2, dof, ratio, noise_ssr)
