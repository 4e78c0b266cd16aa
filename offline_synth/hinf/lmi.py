"""The paper's LMI route, Eq. (48)-(50), with cvxpy + Clarabel.

Derivation check. With Y = X K, the (1,1) block of (49a) is
A'X + XA - YC - C'Y' = (A - KC)'X + X(A - KC) = A_e'X + X A_e, and X G - Y F = X (G - K F) =
X B_e, so (48) reads

    A_e' X + X A_e + X B_e B_e' X + gamma^-2 L'L < 0,   X > 0.

Multiplying by gamma^2 and writing P = gamma^2 X gives A_e'P + P A_e + gamma^-2 P B_e B_e' P
+ L'L < 0: the bounded real lemma for (A_e, B_e, L) with storage V(e) = e' P e. So (48)-(50)
bound exactly the error system (44)-(45) with A_e = A - K C; the form is the primal one (X acts
on the error state e itself), L'L is placed correctly and no change of coordinates is needed.
(49a) is (48) by a Schur complement on the -I block. It is linear in (X, Y, mu = gamma^-2), so
gamma* is found in one solve by maximizing mu; the code checks the returned K independently.

Strictness: "< 0" is imposed as "<= -delta I" and X >= delta I (delta = 1e-6 by default, in the
balanced coordinates). Scaling: the states are balanced (diagonal powers of 2) before solving
and the gain is mapped back, K = T K'. Known limit: when an undamped mode is not excited by G
the optimum needs X -> infinity along it, and the solver stops somewhat (~1 %) above gamma*.

Operating gain (gamma_factor > 1): a second solve at the fixed mu_op = (gamma_factor gamma*)^-2
that minimizes kappa subject to [[kappa I, Y'], [Y, X]] >= 0, i.e. K' X K <= kappa I: among the
gains certified at gamma_op, one with a small X-weighted gain, rather than the near-boundary
gain of the max-mu solve (which, like the Riccati gain at gamma*, grows without bound).

Cost: O(n^2) unknowns through X and the dense Y; measured ~n^4 growth (15 states 0.5 s,
90 states 213 s and 2.5 GB). Beyond `warn_states` a warning is issued; beyond `max_states`
SynthesisError is raised (use the Riccati route).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.hinf.problem import (
    FilterProblem,
    FloatArray,
    balancing_scaling,
    noise_regularization,
)
from offline_synth.hinf.result import RouteSolution

_ACCEPTED = ("optimal", "optimal_inaccurate")


@dataclass(frozen=True)
class LmiSolution:
    """One cvxpy/Clarabel solve of (49): X, Y and mu = gamma^-2 with the solver's evidence."""

    X: FloatArray
    Y: FloatArray
    mu: float
    status: str
    solve_time_s: float
    iterations: int
    margin: float  # -lambda_max of (49a) at (X, Y, mu), recomputed with numpy
    x_min_eig: float
    cond_X: float


def lmi_matrix(problem: FilterProblem, X: FloatArray, Y: FloatArray, mu: float) -> FloatArray:
    """The left side of Eq. (49a) evaluated numerically."""
    A, G, C, F, L = problem.A, problem.G, problem.C, problem.F, problem.L
    M = A.T @ X + X @ A - Y @ C - C.T @ Y.T + mu * (L.T @ L)
    N = X @ G - Y @ F
    blk = np.block([[M, N], [N.T, -np.eye(problem.n_noise)]])
    return np.asarray(0.5 * (blk + blk.T))


def solve_lmi(
    problem: FilterProblem,
    delta: float = 1e-6,
    mu_fixed: float | None = None,
    objective: str = "max_margin",
    x_max: float | None = None,
) -> LmiSolution:
    """Maximize mu subject to (49a) <= -delta I, X >= delta I (Eq. (49)); or, with mu_fixed,
    pick a gain at that mu by `objective` (see module docstring). x_max (optional) adds
    X <= x_max I."""
    import cvxpy as cp  # not at module level: it takes seconds, and the Riccati route never needs it

    n, m, q = problem.n_states, problem.n_meas, problem.n_noise
    A, G, C, F, L = problem.A, problem.G, problem.C, problem.F, problem.L
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, m))
    mu: cp.Variable | float = cp.Variable(nonneg=True) if mu_fixed is None else mu_fixed
    M = A.T @ X + X @ A - Y @ C - C.T @ Y.T + mu * (L.T @ L)
    N = X @ G - Y @ F
    blk = cp.bmat([[M, N], [N.T, -np.eye(q)]])
    blk = 0.5 * (blk + blk.T)
    constraints = [X >> delta * np.eye(n)]
    if x_max is not None:
        constraints.append(X << x_max * np.eye(n))
    if mu_fixed is None:
        assert isinstance(mu, cp.Variable)
        constraints.append(blk << -delta * np.eye(n + q))
        obj: cp.Minimize | cp.Maximize = cp.Maximize(mu)
    elif objective == "min_gain":
        kappa = cp.Variable(nonneg=True)
        gain_blk = cp.bmat([[kappa * np.eye(m), Y.T], [Y, X]])
        constraints += [blk << -delta * np.eye(n + q), 0.5 * (gain_blk + gain_blk.T) >> 0]
        obj = cp.Minimize(kappa)
    elif objective == "max_margin":
        t = cp.Variable()
        constraints += [blk << -t * np.eye(n + q), t >= delta]
        obj = cp.Maximize(t)
    else:
        raise ConfigError(f"LMI H-inf: unknown objective {objective!r}")
    prob = cp.Problem(obj, constraints)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():  # "may be inaccurate": the status records it
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"LMI H-inf: Clarabel failed ({str(exc).splitlines()[0]})") from None
    elapsed = time.perf_counter() - t0
    status = str(prob.status)
    if status not in _ACCEPTED or X.value is None or Y.value is None:
        raise SynthesisError(f"LMI H-inf: solver status {status} (infeasible or ill-posed)")
    Xv = np.asarray(0.5 * (X.value + X.value.T), dtype=np.float64)
    Yv = np.asarray(Y.value, dtype=np.float64)
    mu_v = float(np.asarray(mu.value)) if isinstance(mu, cp.Variable) else float(mu)
    x_eig = np.linalg.eigvalsh(Xv)
    margin = -float(np.linalg.eigvalsh(lmi_matrix(problem, Xv, Yv, mu_v))[-1])
    stats = prob.solver_stats
    iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
    return LmiSolution(
        X=Xv,
        Y=Yv,
        mu=mu_v,
        status=status,
        solve_time_s=elapsed,
        iterations=iters,
        margin=margin,
        x_min_eig=float(x_eig[0]),
        cond_X=float(x_eig[-1] / x_eig[0]) if x_eig[0] > 0 else math.inf,
    )


def synthesize_lmi(
    problem: FilterProblem,
    gamma_factor: float = 1.2,
    delta: float = 1e-6,
    balance: bool = True,
    regularize: bool = False,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    warn_states: int = 60,
    max_states: int = 100,
    objective: str = "max_margin",
    x_max: float | None = None,
    q_mode: str = "axis",
) -> RouteSolution:
    """gamma* from max mu (Eq. (49)), gain K = X^-1 Y (Eq. (50)) at gamma_factor * gamma*.

    With `regularize` the same named noise regularization as the Riccati route is applied
    first (to compare the two on one problem); by default the LMI solves the problem as given.
    """
    n = problem.n_states
    if n > max_states:
        raise SynthesisError(
            f"LMI H-inf: {n} states exceeds max_states={max_states} (cost ~n^4; "
            "use method='riccati')"
        )
    if n > warn_states:
        warnings.warn(
            f"LMI H-inf with {n} states will be slow (minutes, GBs); consider method='riccati'",
            RuntimeWarning,
            stacklevel=2,
        )
    t0 = time.perf_counter()
    reg: dict[str, float] = {"delta": float(delta)}
    if x_max is not None:
        reg["x_max"] = float(x_max)
    work = problem
    if regularize:
        work, extra = noise_regularization(problem, q_reg, eps_reg, q_mode=q_mode)
        reg.update(extra)
    scale = balancing_scaling(work) if balance else np.ones(n)
    scaled = work.state_transformed(scale)
    best = solve_lmi(scaled, delta=delta, x_max=x_max)
    if best.mu <= 0.0:
        raise SynthesisError("LMI H-inf: no finite gamma (mu* = 0): (A, C) not detectable?")
    gamma_opt = 1.0 / math.sqrt(best.mu)
    sols = [best]
    if gamma_factor > 1.0:
        mu_op = (gamma_factor * gamma_opt) ** -2
        sols.append(
            solve_lmi(scaled, delta=delta, mu_fixed=mu_op, objective=objective, x_max=x_max)
        )
    op = sols[-1]
    K_scaled = np.linalg.solve(op.X, op.Y)  # Eq. (50)
    K = scale[:, None] * K_scaled
    return RouteSolution(
        K=K,
        gamma=gamma_factor * gamma_opt,
        gamma_opt=gamma_opt,
        method="lmi",
        solver_status=op.status if best.status == op.status else f"{best.status}/{op.status}",
        solve_time_s=time.perf_counter() - t0,
        residual=op.margin,
        regularization=reg,
        iterations=sum(s.iterations for s in sols),
        diagnostics={
            "cond_X": op.cond_X,
            "x_min_eig": op.x_min_eig,
            "margin_at_opt": best.margin,
            "cond_X_at_opt": best.cond_X,
            "solver_time_s": sum(s.solve_time_s for s in sols),
            "n_states": float(n),
        },
    )
