"""The outcome of an H-infinity filter synthesis, carrying its own evidence."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from offline_synth.hinf.problem import FloatArray


@dataclass(frozen=True)
class RouteSolution:
    """What a synthesis route (riccati.py, lmi.py) hands to `synthesize` before verification."""

    K: FloatArray
    gamma: float
    gamma_opt: float
    method: str
    solver_status: str
    solve_time_s: float
    residual: float
    regularization: Mapping[str, float]
    iterations: int
    diagnostics: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class HinfResult:
    """An observer gain K for Eq. (42) and the evidence that it bounds Eq. (44)-(45).

    Fields:
      K: (n, m) gain, K = X^-1 Y (Eq. (50), LMI) or K = (P C' + S) R^-1 (Riccati).
      gamma: the bound the gain was synthesized for (the operating level, gamma_factor*gamma_opt).
      gamma_opt: the smallest feasible bound found by the method (its gamma*).
      gamma_factor: gamma / gamma_opt as requested.
      method: "riccati" or "lmi".
      solver_status: "optimal" / cvxpy status / Riccati feasibility note.
      solve_time_s: wall time of the whole route [s].
      residual: Riccati: relative residual of the filter Riccati equation at gamma;
        LMI: strictness margin -lambda_max of the LMI (49a) evaluated at the returned X, Y.
      spectral_abscissa: max Re eig(A - K C) [1/s] of the unregularized problem.
      hinf_norm_verified: ||T_z~eta||_inf of the *unregularized* error system with K,
        from verify.hinf_norm (an independent computation).
      regularization: what was added to the problem, by name (q, eps, delta, ...).
      iterations: Riccati solves (gamma-iteration + operating solve) or interior-point
        iterations summed over the LMI solves.
      diagnostics: further scalars (gain norm, cond X, bracket, ...).
    """

    K: FloatArray
    gamma: float
    gamma_opt: float
    gamma_factor: float
    method: str
    solver_status: str
    solve_time_s: float
    residual: float
    spectral_abscissa: float
    hinf_norm_verified: float
    regularization: Mapping[str, float]
    iterations: int
    diagnostics: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "regularization", MappingProxyType(dict(self.regularization)))
        object.__setattr__(self, "diagnostics", MappingProxyType(dict(self.diagnostics)))

    @property
    def gain_norm(self) -> float:
        """Spectral norm of K."""
        return float(np.linalg.norm(self.K, ord=2))

    def summary(self) -> str:
        """One line a user can read."""
        reg = ", ".join(f"{k}={v:g}" for k, v in self.regularization.items())
        return (
            f"H-inf {self.method}: gamma={self.gamma:.6g} (gamma*={self.gamma_opt:.6g}, "
            f"factor {self.gamma_factor:g}), verified ||T||inf={self.hinf_norm_verified:.6g}, "
            f"max Re eig(A-KC)={self.spectral_abscissa:.4g} 1/s, ||K||={self.gain_norm:.4g}, "
            f"status {self.solver_status}, {self.iterations} it, {self.solve_time_s:.3g} s, "
            f"residual {self.residual:.3g}, regularization [{reg}]"
        )

    def to_metadata(self) -> dict[str, object]:
        """JSON-safe scalars (no arrays); non-finite floats become None."""

        def clean(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "method": self.method,
            "gamma": clean(self.gamma),
            "gamma_opt": clean(self.gamma_opt),
            "gamma_factor": clean(self.gamma_factor),
            "solver_status": self.solver_status,
            "solve_time_s": clean(self.solve_time_s),
            "residual": clean(self.residual),
            "spectral_abscissa_per_s": clean(self.spectral_abscissa),
            "hinf_norm_verified": clean(self.hinf_norm_verified),
            "gain_norm": clean(self.gain_norm),
            "iterations": int(self.iterations),
            "regularization": {k: clean(v) for k, v in self.regularization.items()},
            "diagnostics": {k: clean(v) for k, v in self.diagnostics.items()},
        }
