"""Independent checks of an achieved H-infinity bound (Eq. (47)) for a stable LTI system.

`hinf_norm` is the Hamiltonian level-set method of Boyd & Balakrishnan (1990) as refined by
Bruinsma & Steinbuch (1990): gamma exceeds ||C (sI - A)^-1 B||_inf iff

    H(gamma) = [[A, B B' / gamma^2], [-C' C, -A']]

has no eigenvalue on the imaginary axis; the imaginary eigenvalues j*w at a level gamma below
the norm bracket the frequency intervals where sigma_max > gamma, and evaluating sigma_max at
their midpoints raises the lower bound (quadratic convergence). `sweep_norm` is a dense
logarithmic frequency sweep with local refinement, used as a cross-check. Both evaluate the
frequency response through a complex Schur form, O(n^2) per frequency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from offline_synth.hinf.problem import FloatArray, spectral_abscissa

ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class NormResult:
    """An H-infinity norm with its evidence.

    norm: the value (inf for an unstable system); peak_rad_s: a frequency where it is reached;
    upper_bound: a level certified above the norm (no imaginary-axis Hamiltonian eigenvalue),
    nan for the sweep; iterations: level-set iterations or sweep points.
    """

    norm: float
    peak_rad_s: float
    upper_bound: float
    iterations: int


class FrequencyResponse:
    """sigma_max(C (j w I - A)^-1 B) by a complex Schur form of A, computed once."""

    def __init__(self, A: FloatArray, B: FloatArray, C: FloatArray) -> None:
        T, Z = sla.schur(np.asarray(A, dtype=np.complex128), output="complex")
        self._T: ComplexArray = T
        self._ZhB: ComplexArray = Z.conj().T @ B
        self._CZ: ComplexArray = C @ Z
        self._eye = np.eye(A.shape[0], dtype=np.complex128)

    def sigma_max(self, omega_rad_s: float) -> float:
        X = sla.solve_triangular(1j * omega_rad_s * self._eye - self._T, self._ZhB)
        return float(np.linalg.norm(self._CZ @ X, ord=2))


def _imag_axis_frequencies(
    A: FloatArray, BBt: FloatArray, CtC: FloatArray, gamma: float, tol: float
) -> FloatArray:
    """Nonnegative w with j*w (numerically) an eigenvalue of H(gamma), sorted."""
    H = np.block([[A, BBt / gamma**2], [-CtC, -A.T]])
    lam = np.linalg.eigvals(H)
    scale = max(1.0, float(np.linalg.norm(H, 1)))
    on_axis = np.abs(lam.real) <= tol * np.maximum(scale, np.abs(lam))
    w = np.abs(lam[on_axis].imag)
    return np.sort(np.unique(np.round(w, 14)))


def _start_frequencies(A: FloatArray) -> FloatArray:
    """0 and the pole frequencies |lambda| of the least damped poles (initial lower bound)."""
    lam = np.linalg.eigvals(A)
    mags = np.abs(lam)
    damping = np.where(mags > 0, np.abs(lam.real) / np.where(mags > 0, mags, 1.0), 1.0)
    order = np.argsort(damping)[:10]
    return np.concatenate([[0.0], mags[order], np.abs(lam.imag[order])])


def hinf_norm(
    A: FloatArray, B: FloatArray, C: FloatArray, rel_tol: float = 1e-6, max_iter: int = 50
) -> NormResult:
    """||C (sI - A)^-1 B||_inf (D = 0) by the Boyd-Balakrishnan / Bruinsma-Steinbuch method.

    Returns norm = inf when A is not asymptotically stable. Accuracy: the result is a lower
    bound reached at `peak_rad_s`, and (1 + 2 rel_tol) * norm is certified above the norm.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64)
    if spectral_abscissa(A) >= 0.0:
        return NormResult(math.inf, math.nan, math.inf, 0)
    fr = FrequencyResponse(A, B, C)
    BBt, CtC = B @ B.T, C.T @ C
    peak_w = 0.0
    lower = 0.0
    for w in _start_frequencies(A):
        s = fr.sigma_max(float(w))
        if s > lower:
            lower, peak_w = s, float(w)
    if lower == 0.0:
        return NormResult(0.0, 0.0, 0.0, 0)
    for it in range(1, max_iter + 1):
        level = (1.0 + 2.0 * rel_tol) * lower
        w_axis = _imag_axis_frequencies(A, BBt, CtC, level, tol=1e-8)
        if w_axis.size == 0:
            return NormResult(lower, peak_w, level, it)
        candidates = np.concatenate([w_axis, 0.5 * (w_axis[:-1] + w_axis[1:])])
        best, best_w = lower, peak_w
        for w in candidates:
            s = fr.sigma_max(float(w))
            if s > best:
                best, best_w = s, float(w)
        if best <= level:
            # spurious near-axis eigenvalues, or already within tolerance of the peak
            return NormResult(lower, peak_w, level, it)
        lower, peak_w = best, best_w
    return NormResult(lower, peak_w, math.nan, max_iter)


def sweep_norm(
    A: FloatArray,
    B: FloatArray,
    C: FloatArray,
    n_points: int = 2000,
    omega_range_rad_s: tuple[float, float] | None = None,
) -> NormResult:
    """max sigma_max over a dense log-spaced frequency grid (plus w = 0), refined locally.

    The grid spans three decades beyond the smallest and largest pole magnitudes unless a range
    is given. The best grid point is refined by golden-section search on log w between its
    neighbours. Returns inf when A is not asymptotically stable.
    """
    A = np.asarray(A, dtype=np.float64)
    if spectral_abscissa(A) >= 0.0:
        return NormResult(math.inf, math.nan, math.nan, 0)
    fr = FrequencyResponse(A, np.asarray(B, dtype=np.float64), np.asarray(C, dtype=np.float64))
    if omega_range_rad_s is None:
        mags = np.abs(np.linalg.eigvals(A))
        mags = mags[mags > 0]
        lo, hi = (1e-3 * mags.min(), 1e3 * mags.max()) if mags.size else (1e-3, 1e3)
    else:
        lo, hi = omega_range_rad_s
    grid = np.concatenate([[0.0], np.logspace(math.log10(lo), math.log10(hi), n_points)])
    values = np.array([fr.sigma_max(float(w)) for w in grid])
    k = int(np.argmax(values))
    best, best_w = float(values[k]), float(grid[k])
    if 0 < k < grid.size - 1 and grid[k - 1] > 0:
        a, b = math.log(grid[k - 1]), math.log(grid[k + 1])
        g = (math.sqrt(5.0) - 1.0) / 2.0
        for _ in range(60):
            x1, x2 = b - g * (b - a), a + g * (b - a)
            if fr.sigma_max(math.exp(x1)) >= fr.sigma_max(math.exp(x2)):
                b = x2
            else:
                a = x1
        w = math.exp(0.5 * (a + b))
        s = fr.sigma_max(w)
        if s > best:
            best, best_w = s, w
    return NormResult(best, best_w, math.nan, int(grid.size))
