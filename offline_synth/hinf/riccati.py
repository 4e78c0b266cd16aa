"""The Riccati route: gamma-iteration on the H-infinity filter Riccati equation.

For the problem of problem.py with Q = G G', R = F F' > 0 and cross term S = G F', a filter
with ||T_z~eta||_inf < gamma and A - K C stable exists iff (Nagpal & Khargonekar 1991; the
filtering half of Doyle-Glover-Khargonekar-Francis 1989) the Riccati equation

    A~ P + P A~' - P (C' R^-1 C - gamma^-2 L' L) P + Q~ = 0,
    A~ = A - S R^-1 C,   Q~ = Q - S R^-1 S'            (cross term removed)

has a stabilizing solution P = P' >= 0 (A~ - P (C' R^-1 C - gamma^-2 L'L) stable). The central
gain is K = (P C' + S) R^-1, and gamma = inf gives the Kalman (H2) filter. It is the Riccati
counterpart of the ARI (48): X = gamma^-2 P^-1 satisfies (48) with "=" in place of "<".

The indefinite quadratic term rules out scipy.linalg.solve_continuous_are, so P is taken from
the stable invariant subspace [U1; U2] of the Hamiltonian

    H = [[A~', -(C' R^-1 C - gamma^-2 L'L)], [-Q~, -A~]],    P = U2 U1^-1,

by an ordered real Schur form. gamma is feasible iff H has no imaginary-axis eigenvalue, U1 is
invertible and P >= 0 is finite. Feasibility is monotone in gamma, so gamma* is found by
bisection between 0 and the achieved norm of the Kalman filter (an upper bound).

Two regularizations (problem.noise_regularization) are usually needed: q (process noise; an
integrator mode not excited by G otherwise puts eigenvalues of H on the axis for every gamma)
and eps (sensor noise on noise-free channels; R must be invertible). Both enter as extra
independent noise inputs, so the bound proved for the regularized problem holds for the original
one. q is applied by default only along the near-axis modes (q_mode="axis"): q I on all states
(q_mode="all", the prototype's choice) raised gamma* by 10-90 % on seeded 10-30-state test
problems at q = 1e-3, the targeted form by 1-7 %, and 0.1-0.7 % at q = 1e-5. The default
operating level is 1.2 gamma*: as gamma -> gamma* the solution P, hence K, grows without bound
(entries ~1e7 in the prototype), which is not a usable filter; 20 % above the optimum the gain
is moderate while the bound is still close to the best.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from offline_synth.errors import SynthesisError
from offline_synth.hinf.problem import (
    FilterProblem,
    FloatArray,
    axis_mode_basis,
    balancing_scaling,
    noise_regularization,
)
from offline_synth.hinf.result import RouteSolution
from offline_synth.hinf.verify import hinf_norm

_IMAG_AXIS_TOL = 1e-10  # |Re lambda(H)| / max(1, ||H||_1) below this counts as on the axis
_U1_COND_MAX = 1e13  # cond(U1) above this: P unbounded (gamma at or below gamma*)


@dataclass(frozen=True)
class RiccatiSolution:
    """One solve of the filter Riccati equation at a level gamma (inf = Kalman)."""

    gamma: float
    feasible: bool
    reason: str
    P: FloatArray | None
    K: FloatArray | None
    residual_rel: float
    axis_gap: float  # min |Re eig H| / max(1, ||H||_1)


@dataclass(frozen=True)
class GammaIteration:
    """The bisection outcome: gamma_opt feasible, gamma_infeasible (< gamma_opt) not."""

    gamma_opt: float
    gamma_infeasible: float
    gamma_kalman: float
    solves: int


def _quasi_triangular_eigvals(T: FloatArray) -> np.ndarray:
    """Eigenvalues of a real quasi-upper-triangular (Schur) matrix from its diagonal blocks."""
    n = T.shape[0]
    out = np.empty(n, dtype=np.complex128)
    i = 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            out[i : i + 2] = np.linalg.eigvals(T[i : i + 2, i : i + 2])
            i += 2
        else:
            out[i] = T[i, i]
            i += 1
    return out


def _r_inverse(problem: FilterProblem) -> FloatArray:
    R = problem.F @ problem.F.T
    try:
        c = sla.cho_factor(R)
    except np.linalg.LinAlgError:
        raise SynthesisError(
            "Riccati H-inf: R = F F' is singular (noise-free measurement channels); "
            "use eps_reg > 0"
        ) from None
    Rinv = sla.cho_solve(c, np.eye(R.shape[0]))
    return np.asarray(0.5 * (Rinv + Rinv.T))


def _infeasible(gamma: float, reason: str, gap: float = math.nan) -> RiccatiSolution:
    return RiccatiSolution(gamma, False, reason, None, None, math.nan, gap)


def solve_filter_riccati(problem: FilterProblem, gamma: float) -> RiccatiSolution:
    """Stabilizing P >= 0 of the H-inf filter Riccati equation at `gamma`, or why not.

    gamma = inf solves the Kalman filter Riccati equation. Raises SynthesisError when R = F F'
    is singular (independent of gamma).
    """
    n = problem.n_states
    Rinv = _r_inverse(problem)
    S = problem.G @ problem.F.T
    SRinv = S @ Rinv
    At = problem.A - SRinv @ problem.C
    Qt = problem.G @ problem.G.T - SRinv @ S.T
    Qt = 0.5 * (Qt + Qt.T)
    mu = 0.0 if math.isinf(gamma) else gamma**-2
    W = problem.C.T @ Rinv @ problem.C - mu * (problem.L.T @ problem.L)
    W = 0.5 * (W + W.T)
    H = np.block([[At.T, -W], [-Qt, -At]])
    try:
        T, Z, sdim = sla.schur(H, output="real", sort="lhp")
    except (np.linalg.LinAlgError, ValueError):  # LAPACK's reordering fails when eigenvalues sit on the axis
        return _infeasible(gamma, "Hamiltonian Schur reordering failed (eigenvalues near the axis)")
    lam = _quasi_triangular_eigvals(T)
    gap = float(np.min(np.abs(lam.real))) / max(1.0, float(np.linalg.norm(H, 1)))
    if gap <= _IMAG_AXIS_TOL or sdim != n:
        return _infeasible(gamma, "Hamiltonian has eigenvalues on the imaginary axis", gap)
    U1, U2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(U1) > _U1_COND_MAX:
        return _infeasible(gamma, "U1 singular: P unbounded", gap)
    P = np.linalg.solve(U1.T, U2.T).T
    if not np.all(np.isfinite(P)):
        return _infeasible(gamma, "P not finite", gap)
    p_norm = max(1.0, float(np.linalg.norm(P, 2)))
    if float(np.linalg.norm(P - P.T, 1)) > 1e-6 * p_norm * n:
        return _infeasible(gamma, "P not symmetric", gap)
    P = 0.5 * (P + P.T)
    if float(np.linalg.eigvalsh(P)[0]) < -1e-9 * p_norm:
        return _infeasible(gamma, "P not positive semidefinite", gap)
    K = (P @ problem.C.T + S) @ Rinv
    ric = At @ P + P @ At.T - P @ W @ P + Qt
    scale = 2 * np.linalg.norm(At @ P) + np.linalg.norm(P @ W @ P) + np.linalg.norm(Qt)
    residual = float(np.linalg.norm(ric) / max(float(scale), 1e-300))
    return RiccatiSolution(gamma, True, "feasible", P, K, residual, gap)


def gamma_iteration(
    problem: FilterProblem, rel_tol: float = 1e-4, max_solves: int = 80
) -> GammaIteration:
    """gamma* by bisection: upper end from the Kalman filter's achieved norm, lower end 0.

    Halving while the lower end is 0, geometric bisection afterwards; stops when
    (hi - lo) <= rel_tol * hi. Typically 12-20 solves for rel_tol = 1e-4.
    """
    kalman = solve_filter_riccati(problem, math.inf)
    solves = 1
    if not kalman.feasible or kalman.K is None:
        raise SynthesisError(
            f"Riccati H-inf: the Kalman filter Riccati equation has no stabilizing solution "
            f"({kalman.reason}): (A, C) not detectable, or a mode on the imaginary axis is not "
            f"excited by the noise (use q_reg > 0)"
        )
    err = problem.error_system(kalman.K)
    gamma_k = hinf_norm(err.A_e, err.B_e, err.C_e).norm
    if not math.isfinite(gamma_k):
        raise SynthesisError("Riccati H-inf: the Kalman gain does not stabilize A - K C")
    hi = gamma_k * (1.0 + 1e-3)
    while not solve_filter_riccati(problem, hi).feasible:
        solves += 1
        hi *= 2.0
        if hi > 1e6 * gamma_k:
            raise SynthesisError(
                "Riccati H-inf: no feasible gamma found above the Kalman filter's norm "
                f"{gamma_k:.4g} (numerically ill-posed problem; try larger q_reg/eps_reg)"
            )
    solves += 1
    lo = 0.0
    while hi - lo > rel_tol * hi and solves < max_solves:
        mid = 0.5 * hi if lo == 0.0 else math.sqrt(lo * hi)
        solves += 1
        if solve_filter_riccati(problem, mid).feasible:
            hi = mid
        else:
            lo = mid
    return GammaIteration(gamma_opt=hi, gamma_infeasible=lo, gamma_kalman=gamma_k, solves=solves)


def _check_axis_modes_excited(problem: FilterProblem) -> None:
    """SynthesisError if a near-imaginary-axis mode of A is not excited by G (PBH test on the
    left invariant subspace): no stabilizing Riccati solution exists at any gamma then."""
    V = axis_mode_basis(problem.A)
    if V.shape[1] == 0:
        return
    s_min = float(np.linalg.svd(V.T @ problem.G, compute_uv=False)[-1]) if V.shape[1] <= \
        problem.n_noise else 0.0
    if s_min <= 1e-8 * max(1.0, float(np.linalg.norm(problem.G, 2))):
        raise SynthesisError(
            f"Riccati H-inf: {V.shape[1]} mode(s) on the imaginary axis (integrators) are not "
            "excited by the noise G; use q_reg > 0"
        )


def synthesize_riccati(
    problem: FilterProblem,
    gamma_factor: float = 1.2,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    rel_tol: float = 1e-4,
    balance: bool = True,
    q_mode: str = "axis",
) -> RouteSolution:
    """gamma-iteration on the regularized problem, then the central gain at gamma_factor*gamma*.

    The bound holds for the regularized problem and therefore for the original one.
    """
    t0 = time.perf_counter()
    reg_problem, reg = noise_regularization(problem, q_reg, eps_reg, q_mode=q_mode)
    if reg["rank_deficient_channels"] > 0 and eps_reg == 0.0:
        raise SynthesisError(
            f"Riccati H-inf: R = F F' is singular on {int(reg['rank_deficient_channels'])} "
            "channel(s) (noise-free measurements); use eps_reg > 0"
        )
    _check_axis_modes_excited(reg_problem)
    scale = balancing_scaling(reg_problem) if balance else np.ones(problem.n_states)
    scaled = reg_problem.state_transformed(scale)
    it = gamma_iteration(scaled, rel_tol=rel_tol)
    gamma = gamma_factor * it.gamma_opt
    op = solve_filter_riccati(scaled, gamma)
    if not op.feasible or op.K is None or op.P is None:
        raise SynthesisError(
            f"Riccati H-inf: infeasible at the operating gamma {gamma:.6g} ({op.reason})"
        )
    K = scale[:, None] * op.K
    P = scale[:, None] * op.P * scale[None, :]
    return RouteSolution(
        K=K,
        gamma=gamma,
        gamma_opt=it.gamma_opt,
        method="riccati",
        solver_status="feasible",
        solve_time_s=time.perf_counter() - t0,
        residual=op.residual_rel,
        regularization=reg,
        iterations=it.solves + 1,
        diagnostics={
            "gamma_infeasible": it.gamma_infeasible,
            "gamma_kalman": it.gamma_kalman,
            "rel_tol": rel_tol,
            "hamiltonian_axis_gap": op.axis_gap,
            "P_norm": float(np.linalg.norm(P, 2)),
            "n_states": float(problem.n_states),
        },
    )
