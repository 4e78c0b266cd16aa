"""One entry point: synthesize an H-infinity filter gain and verify it independently."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import numpy as np

from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.hinf.certificate import bounded_real_certificate, require_certified
from offline_synth.hinf.lmi import synthesize_lmi
from offline_synth.hinf.problem import FilterProblem
from offline_synth.hinf.result import HinfResult, RouteSolution
from offline_synth.hinf.riccati import synthesize_riccati
from offline_synth.hinf.structured import KroneckerProblem, synthesize_structured
from offline_synth.hinf.verify import hinf_norm

VERIFY_REL_TOL = 1e-3  # achieved norm may exceed gamma by this much (solver tolerances)

Method = Literal["riccati", "lmi"]


def synthesize(
    problem: FilterProblem,
    method: Method = "riccati",
    gamma_factor: float = 1.2,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    *,
    q_mode: str = "axis",
    rel_tol: float = 1e-4,
    lmi_delta: float = 1e-6,
    lmi_regularize: bool = False,
    lmi_max_states: int = 100,
    lmi_objective: str = "max_margin",
    balance: bool = True,
) -> HinfResult:
    """An observer gain K with A - K C stable and ||T_z~eta||_inf <= gamma (Eq. (44)-(47)).

    method "riccati": gamma-iteration (riccati.py) on the problem regularized by q_reg (process
    noise; q_mode "axis" = only on the near-imaginary-axis modes, the default because its cost
    in gamma is far smaller; "all" = q I on every state, the prototype's choice) and eps_reg
    (sensor noise on noise-free channels), to rel_tol on gamma*.
    method "lmi": Eq. (49)-(50) with cvxpy + Clarabel (lmi.py), strictness margin lmi_delta;
    q_reg/eps_reg are applied only with lmi_regularize=True; lmi_objective picks the gain at the
    operating gamma ("max_margin" default, or "min_gain").
    The gain is returned at gamma = gamma_factor * gamma* (default 1.2; at gamma* the gains
    grow without bound). Then the achieved norm of the *unregularized* error system is computed
    by verify.hinf_norm; SynthesisError if A - K C is unstable or the norm exceeds
    gamma (1 + 1e-3).
    """
    if not (math.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise ConfigError(f"H-inf: gamma_factor must be >= 1, got {gamma_factor}")
    route: RouteSolution
    if method == "riccati":
        route = synthesize_riccati(
            problem,
            gamma_factor,
            q_reg=q_reg,
            eps_reg=eps_reg,
            rel_tol=rel_tol,
            balance=balance,
            q_mode=q_mode,
        )
    elif method == "lmi":
        route = synthesize_lmi(
            problem,
            gamma_factor,
            delta=lmi_delta,
            balance=balance,
            regularize=lmi_regularize,
            q_reg=q_reg,
            eps_reg=eps_reg,
            max_states=lmi_max_states,
            objective=lmi_objective,
            q_mode=q_mode,
        )
    else:
        raise ConfigError(f"H-inf: unknown method {method!r} (use 'riccati' or 'lmi')")
    return verified_result(problem, route, gamma_factor)


def verified_result(
    problem: FilterProblem, route: RouteSolution, gamma_factor: float
) -> HinfResult:
    """HinfResult from a route's output after the independent check of its bound."""
    if not np.all(np.isfinite(route.K)):
        raise SynthesisError(f"H-inf {route.method}: gain has non-finite entries")
    hint = "; the gain at gamma* is ill-conditioned, use gamma_factor > 1" if gamma_factor == 1.0 \
        else ""
    err = problem.error_system(route.K)
    abscissa = err.spectral_abscissa
    if abscissa >= 0.0:
        raise SynthesisError(
            f"H-inf {route.method}: A - K C is not stable (max Re eig {abscissa:.3g} 1/s){hint}"
        )
    achieved = hinf_norm(err.A_e, err.B_e, err.C_e).norm
    if not achieved <= route.gamma * (1.0 + VERIFY_REL_TOL):
        raise SynthesisError(
            f"H-inf {route.method}: verified norm {achieved:.6g} exceeds the bound "
            f"gamma={route.gamma:.6g}{hint}"
        )
    return _result(route, gamma_factor, route.solver_status, abscissa, achieved, route.diagnostics)


def _result(route: RouteSolution, gamma_factor: float, status: str, abscissa: float, achieved: float,
            diagnostics: Mapping[str, float]) -> HinfResult:
    """The evidence-carrying result of a route (its K and gamma) once it has been verified."""
    return HinfResult(
        K=route.K, gamma=route.gamma, gamma_opt=route.gamma_opt, gamma_factor=gamma_factor,
        method=route.method, solver_status=status, solve_time_s=route.solve_time_s,
        residual=route.residual, spectral_abscissa=abscissa, hinf_norm_verified=achieved,
        regularization=route.regularization, iterations=route.iterations, diagnostics=diagnostics,
    )  # fmt: skip


def synthesize_kronecker(
    kp: KroneckerProblem,
    gamma_factor: float = 1.2,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    *,
    search_rel_tol: float = 5e-2,
    hamiltonian_verify_max: int = 600,
    problem: FilterProblem | None = None,
) -> HinfResult:
    """The Riccati route for a blockwise gPC problem with the structured solver (structured.py).

    gamma* is bracketed to search_rel_tol (an upper bound: see synthesize_structured), the gain
    is taken at gamma_factor * gamma*. Verification on the unregularized dense error system:
    always the bounded-real certificate (certificate.py: (BRL) with the solution P, Lyapunov
    stability, spectral abscissa); for n <= hamiltonian_verify_max also the Hamiltonian
    bisection norm (verify.hinf_norm), which is then the reported verified norm; above, the
    reported verified norm is the certified bound gamma (1 + delta). SynthesisError if A - K C
    is not stable or the bound is not certified.
    """
    if not (math.isfinite(gamma_factor) and gamma_factor >= 1.0):
        raise ConfigError(f"H-inf: gamma_factor must be >= 1, got {gamma_factor}")
    dense = kp.to_filter_problem() if problem is None else problem
    route, P = synthesize_structured(kp, gamma_factor, q_reg, eps_reg, search_rel_tol=search_rel_tol)
    if not np.all(np.isfinite(route.K)):
        raise SynthesisError("H-inf riccati (structured): gain has non-finite entries")
    cert = bounded_real_certificate(dense, route.K, P, route.gamma)
    require_certified(cert, route.gamma, "structured")
    achieved = cert.bound
    ham = math.nan
    if dense.n_states <= hamiltonian_verify_max:
        err = dense.error_system(route.K)
        ham = hinf_norm(err.A_e, err.B_e, err.C_e).norm
        if not ham <= route.gamma * (1.0 + VERIFY_REL_TOL):
            raise SynthesisError(
                f"H-inf riccati (structured): verified norm {ham:.6g} exceeds the bound "
                f"gamma={route.gamma:.6g}"
            )
        achieved = ham
    diagnostics = dict(route.diagnostics)
    diagnostics.update(
        {
            "certificate_bound": cert.bound,
            "certificate_delta": cert.delta,
            "lyapunov_stable": 1.0 if cert.stable_lyapunov else 0.0,
            "abscissa_dense": 1.0 if cert.abscissa_method == "dense eigvals" else 0.0,
            "hinf_norm_hamiltonian": ham,
            "norm_lower_bound_dc": cert.dc_gain,
        }
    )
    how = "Hamiltonian bisection + bounded-real certificate" if math.isfinite(ham) else \
        "bounded-real certificate"
    return _result(route, gamma_factor, f"{route.solver_status}; verified by {how}",
                   cert.spectral_abscissa, achieved, diagnostics)  # fmt: skip
