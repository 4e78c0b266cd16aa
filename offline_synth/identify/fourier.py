"""Finite Fourier transforms over a maneuver window (Morelli & Klein, *Aircraft System
Identification*, 2nd ed., ch. 7, frequency-domain equation error).

Over a window [0, T] sampled at t_i = i dt,

    X(w) = sum_i x(t_i) exp(-j w t_i) dt                          (the finite Fourier transform)

and a time derivative is transformed exactly, integrating by parts, without differentiating
noisy data:

    FT[x'](w) = j w X(w) + x(T) exp(-j w T) - x(0).

The frequencies of one window are its own Fourier bins f_k = k / T inside [f_min, f_max]: over
the window the transforms at those frequencies are (for white data) uncorrelated, which is what
the regression's error model takes (offline_synth.identify.regression).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def window_frequencies_hz(duration_s: float, f_min_hz: float, f_max_hz: float) -> NDArray[np.float64]:
    """The window's Fourier bins k / T in [f_min, f_max] (k >= 1)."""
    k = np.arange(1, int(f_max_hz * duration_s) + 1)
    f = k / duration_s
    return f[f >= f_min_hz]


class WindowTransform:
    """The finite Fourier transform of signals sampled on one window's grid."""

    def __init__(self, t_s: NDArray[np.float64], freqs_hz: NDArray[np.float64]) -> None:
        tt = t_s - t_s[0]
        self.dt = float(t_s[1] - t_s[0])
        self.w = 2 * np.pi * freqs_hz
        self._E = np.exp(-1j * np.outer(self.w, tt))  # (n_freq, n_samples)
        self._eT = self._E[:, -1]

    def of(self, x: NDArray[np.float64]) -> NDArray[np.complex128]:
        """X(w) of x (samples along axis 0; extra axes are transformed column by column)."""
        out: NDArray[np.complex128] = np.asarray(self._E @ x, dtype=complex) * self.dt
        return out

    def of_derivative(self, x: NDArray[np.float64]) -> NDArray[np.complex128]:
        """FT[x'](w) = j w X(w) + x(T) exp(-j w T) - x(0)."""
        X = self.of(x)
        jw = (1j * self.w).reshape((-1,) + (1,) * (x.ndim - 1))
        eT = self._eT.reshape((-1,) + (1,) * (x.ndim - 1))
        return jw * X + eT * x[-1] - x[0]  # type: ignore[no-any-return]
