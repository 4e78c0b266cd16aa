"""The generic continuous-time H-infinity filtering problem and its error system.

Plant (paper Eq. (39) with the gPC notation dropped):

    x' = A x + B u + G eta,     y = C x + F eta,     z = L x

Luenberger filter (Eq. (42)-(43)): xh' = A xh + B u + K (y - C xh), zh = L xh.
Error e = x - xh obeys (Eq. (44)-(45))

    e' = (A - K C) e + (G - K F) eta,     z~ = L e.

B does not enter the error dynamics, so it is not part of the problem. Units are whatever the
caller's model uses (state units, 1/s for A); nothing here assumes a particular frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offline_synth.errors import ConfigError

FloatArray = NDArray[np.floating[Any]]


def _as_matrix(name: str, value: Any) -> FloatArray:
    """A read-only float64 2-D copy of `value`, or ConfigError naming the matrix."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"H-inf problem: matrix {name} is not numeric ({exc})") from None
    if arr.ndim != 2:
        raise ConfigError(f"H-inf problem: matrix {name} must be 2-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"H-inf problem: matrix {name} has non-finite entries")
    arr.setflags(write=False)
    return arr


def _check_names(kind: str, names: tuple[str, ...], size: int) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    if names and len(names) != size:
        raise ConfigError(f"H-inf problem: {len(names)} {kind} names for {size} {kind}s")
    return names


@dataclass(frozen=True)
class FilterProblem:
    """Matrices of the estimation problem (Eq. (39), (44)-(45)); shapes are checked.

    A: (n, n) state matrix [1/s]; G: (n, q) exogenous input to state rate; C: (m, n)
    measurement matrix; F: (m, q) exogenous input to measurements; L: (p, n) outputs of
    interest. Names are optional labels (empty tuple = unnamed); `meta` is free-form.
    """

    A: FloatArray
    G: FloatArray
    C: FloatArray
    F: FloatArray
    L: FloatArray
    state_names: tuple[str, ...] = ()
    measurement_names: tuple[str, ...] = ()
    noise_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("A", "G", "C", "F", "L"):
            object.__setattr__(self, name, _as_matrix(name, getattr(self, name)))
        n = self.A.shape[0]
        if n == 0 or self.A.shape != (n, n):
            raise ConfigError(f"H-inf problem: A must be square and non-empty, got {self.A.shape}")
        if self.G.shape[0] != n:
            raise ConfigError(f"H-inf problem: G has {self.G.shape[0]} rows, A has {n} states")
        if self.C.shape[1] != n:
            raise ConfigError(f"H-inf problem: C has {self.C.shape[1]} columns, A has {n} states")
        if self.L.shape[1] != n:
            raise ConfigError(f"H-inf problem: L has {self.L.shape[1]} columns, A has {n} states")
        if self.F.shape != (self.C.shape[0], self.G.shape[1]):
            raise ConfigError(
                f"H-inf problem: F must be {self.C.shape[0]}x{self.G.shape[1]} "
                f"(measurements x noise inputs), got {self.F.shape[0]}x{self.F.shape[1]}"
            )
        for label, size in (("measurement", self.C.shape[0]), ("noise", self.G.shape[1]),
                            ("output", self.L.shape[0])):
            if size == 0:
                raise ConfigError(f"H-inf problem: there must be at least one {label}")
        object.__setattr__(self, "state_names", _check_names("state", self.state_names, n))
        object.__setattr__(self, "measurement_names",
                           _check_names("measurement", self.measurement_names, self.n_meas))
        object.__setattr__(self, "noise_names",
                           _check_names("noise", self.noise_names, self.n_noise))
        object.__setattr__(self, "output_names",
                           _check_names("output", self.output_names, self.n_out))
        object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))

    @property
    def n_states(self) -> int:
        return int(self.A.shape[0])

    @property
    def n_meas(self) -> int:
        return int(self.C.shape[0])

    @property
    def n_noise(self) -> int:
        return int(self.G.shape[1])

    @property
    def n_out(self) -> int:
        return int(self.L.shape[0])

    def check_gain(self, K: Any) -> FloatArray:
        """K as an (n, m) float array, or ConfigError."""
        K_arr = _as_matrix("K", K)
        if K_arr.shape != (self.n_states, self.n_meas):
            raise ConfigError(
                f"H-inf problem: gain K must be {self.n_states}x{self.n_meas}, got {K_arr.shape}"
            )
        return K_arr

    def error_system(self, K: Any) -> ErrorSystem:
        """The error dynamics of Eq. (44)-(45) for the observer gain K."""
        K_arr = self.check_gain(K)
        return ErrorSystem(
            A_e=self.A - K_arr @ self.C, B_e=self.G - K_arr @ self.F, C_e=self.L
        )

    def with_matrices(self, **matrices: Any) -> FilterProblem:
        """A copy with some of A, G, C, F, L replaced (names kept where sizes still match)."""
        kw: dict[str, Any] = {k: getattr(self, k) for k in ("A", "G", "C", "F", "L")}
        kw.update(matrices)
        trial = FilterProblem(**kw)
        return FilterProblem(
            **kw,
            state_names=self.state_names,
            measurement_names=self.measurement_names,
            noise_names=self.noise_names if trial.n_noise == self.n_noise else (),
            output_names=self.output_names,
            meta=self.meta,
        )

    def state_transformed(self, T_diag: FloatArray) -> FilterProblem:
        """The problem in scaled states x = diag(T_diag) x' (the H-inf norm is invariant).

        A' = T^-1 A T, G' = T^-1 G, C' = C T, L' = L T; a gain K' for it maps back as K = T K'.
        """
        t = np.asarray(T_diag, dtype=np.float64)
        return self.with_matrices(
            A=(self.A * t[None, :]) / t[:, None],
            G=self.G / t[:, None],
            C=self.C * t[None, :],
            L=self.L * t[None, :],
        )


@dataclass(frozen=True)
class ErrorSystem:
    """e' = A_e e + B_e eta, z~ = C_e e (Eq. (44)-(45)), with A_e = A - K C, B_e = G - K F."""

    A_e: FloatArray
    B_e: FloatArray
    C_e: FloatArray

    @property
    def spectral_abscissa(self) -> float:
        return spectral_abscissa(self.A_e)


def spectral_abscissa(A: FloatArray) -> float:
    """max Re eig(A) [1/s]; negative means asymptotically stable."""
    return float(np.max(np.linalg.eigvals(A).real))


def axis_mode_basis(A: FloatArray, axis_tol: float = 1e-6) -> FloatArray:
    """Orthonormal basis V (n, k) of the left invariant subspace of A for the eigenvalues with
    |Re lambda| <= axis_tol * max(1, ||A||_1) (integrators, undamped oscillators).

    From an ordered real Schur form of A': A' V = V T11, so V' A = T11' V'.
    """
    import scipy.linalg as sla

    thr = axis_tol * max(1.0, float(np.linalg.norm(A, 1)))
    _, Z, k = sla.schur(A.T, output="real", sort=lambda re, im: abs(re) <= thr)
    return np.asarray(Z[:, :k], dtype=np.float64)


def noise_regularization(
    problem: FilterProblem,
    q_reg: float,
    eps_reg: float,
    rank_tol: float = 1e-9,
    q_mode: str = "all",
) -> tuple[FilterProblem, dict[str, float]]:
    """The problem with two named regularizations added as *extra independent noise inputs*.

    - q: process noise that removes uncontrollable-from-G modes on the imaginary axis (e.g. an
      integrator not excited by G), which otherwise put Hamiltonian eigenvalues on the
      imaginary axis at every gamma. q_mode "all": sqrt(q) I on every state, Q = G G' + q I > 0
      (the prototype's choice; its cost in gamma is unit-dependent and can be large);
      q_mode "axis": sqrt(q) V with V an orthonormal basis of the left invariant subspace of the
      near-axis modes only (axis_mode_basis), Q = G G' + q V V' -- the smallest change that
      removes the obstruction, and much cheaper in gamma.
    - eps: sensor noise sqrt(eps) on the rank-deficient directions of R0 = F F' (eigenvalues
      <= rank_tol * max(eig R0), or all if F = 0), so R = F F' + eps * Pi_null > 0. Needed when
      some channels are noise-free (e.g. the higher gPC coefficients of the exact Galerkin system).

    Because the additions are new columns of G and F, the cross term S = G F' is unchanged, and
    every gain that bounds the regularized error system by gamma also bounds the original one
    (the original transfer is a column block of the regularized one).
    """
    if not (math.isfinite(q_reg) and q_reg >= 0.0):
        raise ConfigError(f"H-inf regularization: q_reg must be finite and >= 0, got {q_reg}")
    if not (math.isfinite(eps_reg) and eps_reg >= 0.0):
        raise ConfigError(f"H-inf regularization: eps_reg must be finite and >= 0, got {eps_reg}")
    n, m = problem.n_states, problem.n_meas
    R0 = problem.F @ problem.F.T
    lam, V = np.linalg.eigh(R0)
    lam_max = float(lam.max()) if lam.size else 0.0
    null_mask = lam <= rank_tol * lam_max if lam_max > 0.0 else np.ones(m, dtype=bool)
    n_null = int(null_mask.sum())
    G_cols = [problem.G]
    F_cols = [problem.F]
    if q_mode not in ("all", "axis"):
        raise ConfigError(f"H-inf regularization: q_mode must be 'all' or 'axis', not {q_mode!r}")
    q_dirs = np.eye(n) if q_mode == "all" else axis_mode_basis(problem.A)
    if q_reg > 0.0 and q_dirs.shape[1] > 0:
        G_cols.append(math.sqrt(q_reg) * q_dirs)
        F_cols.append(np.zeros((m, q_dirs.shape[1])))
    if eps_reg > 0.0 and n_null > 0:
        G_cols.append(np.zeros((n, n_null)))
        F_cols.append(math.sqrt(eps_reg) * V[:, null_mask])
    reg = {
        "q": float(q_reg) if q_dirs.shape[1] > 0 else 0.0,
        "q_directions": float(q_dirs.shape[1] if q_reg > 0.0 else 0),
        "eps": float(eps_reg) if n_null > 0 else 0.0,
        "eps_channels": float(n_null if eps_reg > 0.0 else 0),
        "rank_deficient_channels": float(n_null),
    }
    return problem.with_matrices(G=np.hstack(G_cols), F=np.hstack(F_cols)), reg


def balancing_scaling(problem: FilterProblem) -> FloatArray:
    """Diagonal state scaling (powers of 2, so exact) that balances A, for `state_transformed`.

    Uses LAPACK gebal through scipy.linalg.matrix_balance without permutation.
    """
    from scipy.linalg import matrix_balance

    _, (scale, _perm) = matrix_balance(problem.A, permute=False, separate=True)
    return np.asarray(scale, dtype=np.float64)
