"""A structured Riccati route for the blockwise gPC filter problem (issue #3, scaling targets).

Since issue #19 this one-piece route is "structured_v1" (synth --solver structured_v1, kept for
same-run baselines); --solver structured first splits the problem exactly into independent
subproblems (decompose.py, decomposed.py) and solves the large ones with iterative.py, which
reuses KroneckerProblem, regularize, scaled and block_gamma_star from here.

The blockwise Galerkin problem (gpc_filter.hinf_problem, formulation "blockwise") has Kronecker
structure (Eq. (40a), (41), (51)-(52)), with N_p coefficient blocks of n_b states each:

    A = I (x) A0 + sum_k M_k (x) A_k,     M_k = diag(<phi^2>)^-1 E{xi_k phi phi'}   (40a, 41)
    G = I (x) G0,  F = I (x) F0,  C = I (x) C0,  L = diag(sqrt <phi_j^2>) (x) L0    (51)-(52)

and the A_k are sparse and of rank one here (one entry of A, or one coefficient's column of
dA/dtheta). A dense Hamiltonian-Schur solve costs O((2n)^3) with a poor constant, and a
gamma-iteration needs 12-20 of them. This route instead:

1. solves the N_p *decoupled* block problems (M_k = 0): block j is the nominal problem with
   output weight sqrt(<phi_j^2>), so its gamma* is sqrt(<phi_j^2>) gamma0*, and the decoupled
   gamma* is sqrt(max_j <phi_j^2>) gamma0* -- the exact answer when the xi-coupling vanishes;
2. solves the coupled filter Riccati equation (riccati.py's equation, cross term removed)

       F(P) = A~ P + P A~' - P W P + Q~ = 0,   W = C' R^-1 C - gamma^-2 L' L

   at an operating gamma by a quasi-Newton iteration started from the block-diagonal solution
   I (x) P_j: each step solves the Newton (Lyapunov) equation with the closed loop replaced by its
   block diagonal, Ac_jj Delta_ij + Delta_ij Ac_ii' ... (N_p^2 Sylvester equations of size n_b,
   solved together in the eigenbases of the n_b x n_b diagonal blocks), so one step costs the
   residual F(P): the Kronecker products are applied blockwise (O(n^2 n_b)) and P W P as two
   symmetric rank-(N_p m) products (O(n^2 N_p (m + n_z))), no dense n^3 factorization. The
   iteration is accelerated by Anderson mixing (type II, small memory);
3. brackets the coupled gamma* from above with warm-started trial solves: upward from the
   decoupled gamma* by a factor 1.3 until a trial converges, then geometric bisection to a
   coarse tolerance (5 % by default). A gamma counts as feasible only when the iteration
   converges to a P >= 0 (Cholesky test); a failed iteration counts as infeasible, so the
   reported gamma* is an upper bound of the true one (convergence slows within ~0.5 % of it).
   Failed trials are the expensive part (6 steps without progress before giving up).

The residual is the evidence of the solve; the bound itself is checked afterwards on the
*unregularized* dense error system by certificate.bounded_real_certificate (the bounded-real
inequality with this P, O(n^3) products and Cholesky factorizations) and, where affordable, by
the Hamiltonian-bisection norm (verify.hinf_norm); synthesize.synthesize_kronecker does both.

Measured (MTD, Table 3 entries, p = 1..3, up to 840 states against the dense route): gamma*
within the 5 % bracket above the dense gamma-iteration's; 53-95 quasi-Newton steps per synthesis
in total (6-7 solves); one step costs about 1.5 s CPU at 1 800 states (one thread; 74 steps,
117 s CPU for the 14-entry p = 2 case) and about 21 s CPU at 4 140 (two threads), dominated by
the two symmetric products of P W P and the block congruences.
Limitation: the block-diagonal approximation of the Newton operator needs
the xi-coupling to be moderate against the closed-loop damping; on random problems with
coupling 0.3 x randn against a 0.4 1/s margin the iteration stalls (SynthesisError; the dense
solver is then the route).

Regularizations, the same two as riccati.py but applied per block: q on the near-axis modes of
A0 (I (x) V0, equal to riccati.py's q_mode "axis" when V0' A_k = 0 for every k, which
`regularize` reports) and eps on the null directions of R0 = F0 F0'. Scaling: the balancing
of A0, repeated in every block (the Kronecker structure is kept).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.hinf.problem import FilterProblem, FloatArray, axis_mode_basis
from offline_synth.hinf.result import RouteSolution
from offline_synth.hinf.riccati import gamma_iteration, solve_filter_riccati

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class KroneckerProblem:
    """The blockwise gPC filter problem in Kronecker form (module docstring, Eq. (40a)-(52)).

    A0 (n_b, n_b), G0 (n_b, q), C0 (m, n_b), F0 (m, q), L0 (n_z, n_b) are one block's matrices;
    M (n_xi, N_p, N_p) the normalized couplings, A_terms (n_xi, n_b, n_b) the A_k;
    out_weights (N_p,) the output weights <phi_j^2> (L' L = diag(out_weights) (x) L0' L0).
    """

    A0: FloatArray
    G0: FloatArray
    C0: FloatArray
    F0: FloatArray
    L0: FloatArray
    M: FloatArray
    A_terms: FloatArray
    out_weights: FloatArray
    meta: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        nb = self.A0.shape[0]
        n_p = self.out_weights.shape[0]
        if self.A0.shape != (nb, nb) or self.G0.shape[0] != nb or self.C0.shape[1] != nb:
            raise ConfigError("Kronecker problem: inconsistent block shapes")
        if self.F0.shape != (self.C0.shape[0], self.G0.shape[1]) or self.L0.shape[1] != nb:
            raise ConfigError("Kronecker problem: inconsistent block shapes (F0, L0)")
        if self.M.shape[1:] != (n_p, n_p) or self.A_terms.shape[1:] != (nb, nb):
            raise ConfigError("Kronecker problem: couplings must be (n_xi, N_p, N_p), (n_xi, n_b, n_b)")
        if self.M.shape[0] != self.A_terms.shape[0]:
            raise ConfigError("Kronecker problem: as many M_k as A_k are needed")

    @property
    def n_terms(self) -> int:
        return int(self.out_weights.shape[0])

    @property
    def block_size(self) -> int:
        return int(self.A0.shape[0])

    @property
    def n_states(self) -> int:
        return self.n_terms * self.block_size

    def dense_A(self) -> FloatArray:
        """I (x) A0 + sum_k M_k (x) A_k (Eq. (40a)/(41)), dense."""
        out = np.kron(np.eye(self.n_terms), self.A0)
        for Mk, Ak in zip(self.M, self.A_terms):
            out += np.kron(Mk, Ak)
        return out

    def to_filter_problem(self) -> FilterProblem:
        """The same problem as a dense FilterProblem (equal to gpc_filter.hinf_problem blockwise)."""
        eye = np.eye(self.n_terms)
        return FilterProblem(
            A=self.dense_A(),
            G=np.kron(eye, self.G0),
            C=np.kron(eye, self.C0),
            F=np.kron(eye, self.F0),
            L=np.kron(np.diag(np.sqrt(self.out_weights)), self.L0),
        )

    def block_problem(self, weight: float = 1.0) -> FilterProblem:
        """One decoupled block: (A0, G0, C0, F0, sqrt(weight) L0)."""
        return FilterProblem(A=self.A0, G=self.G0, C=self.C0, F=self.F0, L=math.sqrt(weight) * self.L0)


def kronecker_problem(
    basis_norms: FloatArray,
    xi_gram: FloatArray,
    A0: FloatArray,
    A_list: Sequence[FloatArray],
    G0: FloatArray,
    C0: FloatArray,
    F0: FloatArray,
    L0: FloatArray,
) -> KroneckerProblem:
    """The blockwise problem from a basis' norms <phi_j^2>, its E{xi_k phi phi'} and the blocks.

    M_k = diag(norms)^-1 E{xi_k phi phi'} (Eq. (41)); zero A_k are dropped.
    """
    norms = np.asarray(basis_norms, dtype=np.float64)
    keep = [k for k, Ak in enumerate(A_list) if np.any(Ak)]
    M = np.array([xi_gram[k] / norms[:, None] for k in keep]).reshape(len(keep), norms.size, norms.size)
    At = np.array([np.asarray(A_list[k], dtype=np.float64) for k in keep]).reshape(
        len(keep), A0.shape[0], A0.shape[0]
    )
    return KroneckerProblem(
        A0=np.asarray(A0, dtype=np.float64),
        G0=np.asarray(G0, dtype=np.float64),
        C0=np.asarray(C0, dtype=np.float64),
        F0=np.asarray(F0, dtype=np.float64),
        L0=np.asarray(L0, dtype=np.float64),
        M=M,
        A_terms=At,
        out_weights=norms,
    )


def regularize(
    kp: KroneckerProblem, q_reg: float, eps_reg: float
) -> tuple[KroneckerProblem, dict[str, float]]:
    """q on the near-axis modes of A0 and eps on the null directions of R0, in every block.

    The additions are extra independent noise inputs (as problem.noise_regularization), so a
    bound for the regularized problem holds for the original one. reg["axis_leak"] is
    max_k ||V0' A_k||: 0 means the directions equal riccati.py's q_mode "axis" on the dense A.
    """
    nb, m = kp.block_size, kp.C0.shape[0]
    V0 = axis_mode_basis(kp.A0)
    R0 = kp.F0 @ kp.F0.T
    lam, U = np.linalg.eigh(R0)
    null = lam <= 1e-9 * float(lam.max()) if lam.max() > 0 else np.ones(m, dtype=bool)
    G_cols, F_cols = [kp.G0], [kp.F0]
    if q_reg > 0 and V0.shape[1] > 0:
        G_cols.append(math.sqrt(q_reg) * V0)
        F_cols.append(np.zeros((m, V0.shape[1])))
    if eps_reg > 0 and null.any():
        G_cols.append(np.zeros((nb, int(null.sum()))))
        F_cols.append(math.sqrt(eps_reg) * U[:, null])
    leak = max((float(np.linalg.norm(V0.T @ Ak)) for Ak in kp.A_terms), default=0.0)
    reg = {
        "q": float(q_reg) if V0.shape[1] else 0.0,
        "q_directions": float(V0.shape[1] * kp.n_terms if q_reg > 0 else 0),
        "eps": float(eps_reg) if null.any() else 0.0,
        "eps_channels": float(int(null.sum()) * kp.n_terms if eps_reg > 0 else 0),
        "rank_deficient_channels": float(int(null.sum()) * kp.n_terms),
        "axis_leak": leak,
    }
    out = KroneckerProblem(kp.A0, np.hstack(G_cols), kp.C0, np.hstack(F_cols), kp.L0, kp.M,
                           kp.A_terms, kp.out_weights)
    return out, reg


def scaled(kp: KroneckerProblem, t: FloatArray) -> KroneckerProblem:
    """States x = (I (x) diag(t)) x' in every block (the H-inf norm is invariant)."""
    return KroneckerProblem(
        A0=kp.A0 * t[None, :] / t[:, None],
        G0=kp.G0 / t[:, None],
        C0=kp.C0 * t[None, :],
        F0=kp.F0,
        L0=kp.L0 * t[None, :],
        M=kp.M,
        A_terms=kp.A_terms * t[None, None, :] / t[None, :, None],
        out_weights=kp.out_weights,
    )


class Block0:
    """The nominal block's matrices of the Riccati residual, the cross term removed (riccati.py):
    with R0 = F0 F0', S0 = G0 F0', At0 = A0 - S0 R0^-1 C0, Qt0 = G0 G0' - S0 R0^-1 S0',
    W0 = C0' R0^-1 C0 (= CtRih0 CtRih0', CtRih0 = C0' R0^-1/2), LL0 = L0' L0. Shared by this
    route's _Operators and hinf/iterative.KronOps."""

    def __init__(self, kp: KroneckerProblem, route: str) -> None:
        self.n_p, self.nb = kp.n_terms, kp.block_size
        R0 = kp.F0 @ kp.F0.T
        try:
            c = sla.cho_factor(R0)
        except np.linalg.LinAlgError:
            raise SynthesisError(f"{route} Riccati: R0 = F0 F0' is singular; use eps_reg > 0") from None
        R0inv = sla.cho_solve(c, np.eye(R0.shape[0]))
        R0inv = 0.5 * (R0inv + R0inv.T)
        S0 = kp.G0 @ kp.F0.T
        self.At0 = kp.A0 - S0 @ R0inv @ kp.C0
        Qt0 = kp.G0 @ kp.G0.T - S0 @ R0inv @ S0.T
        self.Qt0 = 0.5 * (Qt0 + Qt0.T)
        self.S0Rinv = S0 @ R0inv
        self.CtRinv0 = kp.C0.T @ R0inv
        self.CtRih0 = kp.C0.T @ np.linalg.cholesky(R0inv)  # C0' R0^-1/2 (any square root)
        self.W0 = self.CtRih0 @ self.CtRih0.T
        self.LL0 = kp.L0.T @ kp.L0
        self.L0t = np.ascontiguousarray(kp.L0.T)
        self.w = np.asarray(kp.out_weights, dtype=np.float64)


class _Operators(Block0):
    """Blockwise application of the Kronecker-structured matrices to dense n x n iterates."""

    def __init__(self, kp: KroneckerProblem) -> None:
        super().__init__(kp, "structured")
        # rank-revealing factors A_k = U_k V_k' and sparse M_k
        self.terms: list[tuple[sp.csr_matrix, FloatArray, FloatArray]] = []
        for Mk, Ak in zip(kp.M, kp.A_terms):
            u, s, vt = np.linalg.svd(Ak)
            r = int(np.sum(s > 1e-14 * max(s[0], 1e-300)))
            if r == 0:
                continue
            self.terms.append((sp.csr_matrix(Mk), u[:, :r] * s[:r], vt[:r, :].T))

    def apply_A(self, X: FloatArray) -> FloatArray:
        """A~ X with A~ = I (x) At0 + sum_k M_k (x) A_k, X (n, c)."""
        n_p, nb = self.n_p, self.nb
        c = X.shape[1]
        Xb = X.reshape(n_p, nb, c)
        out = np.matmul(self.At0, Xb)
        for Mk, U, V in self.terms:
            Y = np.einsum("br,jbc->jrc", V, Xb).reshape(n_p, -1)  # (I (x) V_k') X
            Z = np.asarray(Mk @ Y).reshape(n_p, V.shape[1], c)  # (M_k (x) I) ...
            out += np.einsum("ar,jrc->jac", U, Z)
        return out.reshape(n_p * nb, c)

    def right_blockdiag(self, X: FloatArray, B: FloatArray, weights: FloatArray | None = None) -> FloatArray:
        """X (I (x) B) with per-block weights: columns block j times weights[j] * B."""
        n_p, nb = self.n_p, self.nb
        Xb = X.reshape(X.shape[0], n_p, nb)
        out = np.matmul(Xb, B)
        if weights is not None:
            out *= weights[None, :, None]
        return out.reshape(X.shape[0], -1)

    def pwp(self, P: FloatArray, mu: float) -> FloatArray:
        """P W P = (P C' R^-1/2)(...)' - mu (P L')(P L')' as symmetric products."""
        B1 = self.right_blockdiag(P, self.CtRih0)
        out = B1 @ B1.T
        if mu > 0:
            B2 = self.right_blockdiag(P, self.L0t, np.sqrt(self.w))
            out -= mu * (B2 @ B2.T)
        return out

    def residual(self, P: FloatArray, mu: float) -> tuple[FloatArray, float]:
        """F(P) and its size relative to the terms (riccati.py's residual measure)."""
        AP = self.apply_A(P)
        PWP = self.pwp(P, mu)
        F = AP + AP.T - PWP
        n_p, nb = self.n_p, self.nb
        Fb = F.reshape(n_p, nb, n_p, nb)
        for j in range(n_p):
            Fb[j, :, j, :] += self.Qt0
        scale = 2 * np.linalg.norm(AP) + np.linalg.norm(PWP) + math.sqrt(n_p) * np.linalg.norm(self.Qt0)
        return F, float(np.linalg.norm(F) / max(float(scale), 1e-300))

    def block_W(self, mu: float, weight: float) -> FloatArray:
        return self.W0 - mu * weight * self.LL0


class _BlockLyapunov:
    """Delta with Ac_jj Delta_ji + Delta_ji Ac_ii' = R_ji for the block-diagonal closed loop."""

    def __init__(self, blocks: list[FloatArray]) -> None:
        lams, Vs, Vinvs = [], [], []
        worst = 1.0
        for Ac in blocks:
            lam, V = np.linalg.eig(Ac)
            worst = max(worst, float(np.linalg.cond(V)))
            lams.append(lam)
            Vs.append(V)
            Vinvs.append(np.linalg.inv(V))
        self.lam = np.array(lams)  # (N_p, nb)
        self.V = np.array(Vs)
        self.Vinv = np.array(Vinvs)
        self.cond_V = worst
        self.denom = self.lam[:, :, None, None] + self.lam[None, None, :, :]  # (j,a,i,b)
        # the Sylvester equations are solvable iff no lam_a + lam_b vanishes (stability of the
        # blocks is not needed; a poor approximation shows as a diverging iteration)
        size = max(1.0, float(np.max(np.abs(self.lam))))
        if float(np.min(np.abs(self.denom))) <= 1e-10 * size:
            raise SynthesisError("structured Riccati: block Sylvester equations singular")

    def solve(self, R: FloatArray) -> FloatArray:
        n_p, nb = self.lam.shape
        # Y = blkdiag(Vinv) R blkdiag(Vinv)^T / (lam_a + lam_b), X = blkdiag(V) Y blkdiag(V)^T
        Y = _congruence(self.Vinv, R.astype(np.complex128).reshape(n_p, nb, n_p, nb))
        Y /= self.denom
        X = _congruence(self.V, Y)
        return np.ascontiguousarray(X.real).reshape(n_p * nb, n_p * nb)


def _congruence(T: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """blkdiag(T_j) R blkdiag(T_i)^T for R as (N_p, nb, N_p, nb), by batched matmuls."""
    n_p, nb = T.shape[0], T.shape[1]
    left = np.matmul(T, Rb.reshape(n_p, nb, n_p * nb)).reshape(n_p, nb, n_p, nb)
    # right factor: out[j, a, i, :] = left[j, a, i, :] @ T_i^T
    out = np.matmul(left.transpose(2, 0, 1, 3).reshape(n_p, n_p * nb, nb), T.transpose(0, 2, 1))
    return out.reshape(n_p, n_p, nb, nb).transpose(1, 2, 0, 3)


class Anderson:
    """Anderson mixing (type II, memory m) for the fixed-point map g(P) = P + D(P).

    With f_i = D_i, differences dF_i = f_{i+1} - f_i, dX_i = x_{i+1} - x_i, the update is
    x + f - sum_i c_i (dX_i + dF_i) with c = argmin ||f - dF c|| (normal equations, m x m,
    updated one row per step).
    """

    def __init__(self, memory: int) -> None:
        self.m = memory
        self.prev_x: FloatArray | None = None
        self.prev_f: FloatArray | None = None
        self.dF: list[FloatArray] = []
        self.dXF: list[FloatArray] = []
        self.gram = np.zeros((0, 0))

    def step(self, x: FloatArray, f: FloatArray) -> FloatArray:
        if self.m <= 0:
            return x + f
        if self.prev_x is not None and self.prev_f is not None:
            df = f - self.prev_f
            dxf = x - self.prev_x
            dxf += df
            if len(self.dF) == self.m:
                self.dF.pop(0)
                self.dXF.pop(0)
                self.gram = self.gram[1:, 1:]
            row = np.array([float(np.vdot(d, df)) for d in self.dF] + [float(np.vdot(df, df))])
            k = row.size
            g = np.empty((k, k))
            g[: k - 1, : k - 1] = self.gram
            g[k - 1, :] = row
            g[:, k - 1] = row
            self.gram = g
            self.dF.append(df)
            self.dXF.append(dxf)
        self.prev_x, self.prev_f = x, f
        out = x + f
        if not self.dF:
            return out
        rhs = np.array([float(np.vdot(d, f)) for d in self.dF])
        coef = np.linalg.lstsq(self.gram, rhs, rcond=1e-12)[0]
        for c, dxf_k in zip(coef, self.dXF):
            out -= c * dxf_k
        return out


@dataclass(frozen=True)
class StructuredSolve:
    """One structured solve at gamma: P (or None), its residual, iterations and why it stopped."""

    gamma: float
    converged: bool
    reason: str
    P: FloatArray | None
    residual_rel: float
    iterations: int
    cond_V: float


def _block_solution(kp: KroneckerProblem, gamma: float) -> tuple[FloatArray, list[FloatArray]] | None:
    """I (x) P_j: the decoupled blocks' stabilizing solutions (None if some block infeasible)."""
    cache: dict[float, FloatArray] = {}
    blocks: list[FloatArray] = []
    for w in kp.out_weights:
        key = float(w)
        if key not in cache:
            sol = solve_filter_riccati(kp.block_problem(key), gamma)
            if not sol.feasible or sol.P is None:
                return None
            cache[key] = sol.P
        blocks.append(cache[key])
    return sla.block_diag(*blocks), blocks


def solve_structured(
    kp: KroneckerProblem,
    gamma: float,
    P_start: FloatArray | None = None,
    rel_tol: float = 1e-11,
    max_iter: int = 200,
    anderson: int = 5,
    patience: int = 20,
) -> StructuredSolve:
    """The stabilizing-candidate P of the coupled filter Riccati equation at `gamma` (see module).

    Quasi-Newton with the block-diagonal closed loop (refreshed every step) plus Anderson mixing;
    started from I (x) P_j (or P_start). Converged when the relative residual <= rel_tol and
    P >= 0 (Cholesky of P + 1e-12 ||P|| I); failed after `patience` steps without a 0.1 %
    improvement of the best residual, on growth by 1e3, or after max_iter steps.
    """
    ops = _Operators(kp)
    mu = 0.0 if math.isinf(gamma) else gamma**-2
    n_p, nb = kp.n_terms, kp.block_size
    if P_start is None:
        bd = _block_solution(kp, gamma)
        if bd is None:
            return StructuredSolve(
                gamma, False, "a decoupled block is infeasible", None, math.nan, 0, math.nan
            )
        P = bd[0]
    else:
        P = P_start.copy()
    mixer = Anderson(anderson)
    best = math.inf
    cond_v = math.nan
    grow = 0
    res = math.nan
    for it in range(1, max_iter + 1):
        F, res = ops.residual(P, mu)
        if not math.isfinite(res):
            return StructuredSolve(gamma, False, "iteration diverged (non-finite)", None, res, it, cond_v)
        if res <= rel_tol:
            P = 0.5 * (P + P.T)
            pn = max(float(np.abs(P).max()), 1e-300)
            P_shift = P + 1e-12 * pn * np.eye(P.shape[0])
            try:
                np.linalg.cholesky(P_shift)
            except np.linalg.LinAlgError:
                return StructuredSolve(gamma, False, "P not positive semidefinite", None, res, it, cond_v)
            return StructuredSolve(gamma, True, "converged", P, res, it, cond_v)
        if res < best * 0.999:
            best, grow = res, 0
        else:
            grow += 1
            if grow >= patience or res > 1e3 * best:
                return StructuredSolve(gamma, False, "iteration stalled or diverged", None, res, it, cond_v)
        Pb = P.reshape(n_p, nb, n_p, nb)
        blocks = [ops.At0 - Pb[j, :, j, :] @ ops.block_W(mu, float(kp.out_weights[j])) for j in range(n_p)]
        try:
            lyap = _BlockLyapunov(blocks)
        except SynthesisError:
            return StructuredSolve(gamma, False, "block Sylvester equations singular", None, res, it, cond_v)
        cond_v = lyap.cond_V
        F *= -1.0
        D = lyap.solve(F)
        del F
        D += D.T
        D *= 0.5
        P = mixer.step(P, D)
    return StructuredSolve(gamma, False, f"not converged in {max_iter} steps", None, res, max_iter, cond_v)


def block_gamma_star(kp: KroneckerProblem, rel_tol: float = 1e-4) -> tuple[float, float]:
    """(gamma0*, decoupled gamma*): the nominal block's gamma* and sqrt(max <phi^2>) gamma0*."""
    g0 = gamma_iteration(kp.block_problem(1.0), rel_tol=rel_tol).gamma_opt
    return g0, math.sqrt(float(np.max(kp.out_weights))) * g0


def synthesize_structured(
    kp: KroneckerProblem,
    gamma_factor: float = 1.2,
    q_reg: float = 1e-3,
    eps_reg: float = 1e-2,
    search_rel_tol: float = 5e-2,
    step: float = 1.3,
    trial_tol: float = 1e-6,
    trial_patience: int = 6,
    rel_tol: float = 1e-11,
    balance: bool = True,
) -> tuple[RouteSolution, FloatArray]:
    """Gain at gamma_factor * gamma*, gamma* bracketed with few structured solves.

    Search: from the decoupled gamma* (block_gamma_star) upward by `step` until a trial solve
    converges (trials stop at relative residual `trial_tol`, warm-started from the nearest
    feasible P; a trial fails after `trial_patience` steps without progress), then geometric
    bisection until hi / lo - 1 <= search_rel_tol (inf: no bisection, gamma* := the first
    feasible level). A failed trial counts as infeasible, so gamma_opt is an upper bound of the
    regularized problem's gamma* (within search_rel_tol of the smallest level that failed;
    convergence slows within ~0.5 % of gamma*). The operating solve goes to `rel_tol`. Returns
    the route
    solution and P (original coordinates) for the bounded-real certificate.
    """
    if not step > 1.0:
        raise ConfigError(f"structured Riccati: step must be > 1, got {step}")
    t0 = time.perf_counter()
    reg_kp, reg = regularize(kp, q_reg, eps_reg)
    t = np.ones(kp.block_size)
    if balance:
        t = np.asarray(sla.matrix_balance(reg_kp.A0, permute=False, separate=True)[1][0], dtype=np.float64)
    skp = scaled(reg_kp, t)
    g0, g_dec = block_gamma_star(skp)
    solves, iters = 0, 0
    gamma = g_dec * (1.0 + 1e-3)
    good: StructuredSolve | None = None
    lo = 0.0
    for _ in range(40):
        sol = solve_structured(skp, gamma, rel_tol=trial_tol, max_iter=60, patience=trial_patience)
        solves += 1
        iters += sol.iterations
        _LOG.info("trial gamma %.6g: %s after %d steps", gamma, sol.reason, sol.iterations)
        if sol.converged:
            good = sol
            break
        lo = gamma
        gamma *= step
    if good is None or good.P is None:
        raise SynthesisError(
            f"structured Riccati: no feasible gamma found up to {gamma / g_dec:.3g} x the decoupled gamma*"
        )
    hi = good.gamma
    while lo > 0.0 and hi / lo - 1.0 > search_rel_tol:
        mid = math.sqrt(lo * hi)
        sol = solve_structured(skp, mid, good.P, rel_tol=trial_tol, max_iter=60, patience=trial_patience)
        solves += 1
        iters += sol.iterations
        _LOG.info("bisection gamma %.6g: %s after %d steps", mid, sol.reason, sol.iterations)
        if sol.converged and sol.P is not None:
            hi, good = mid, sol
        else:
            lo = mid
    g_opt = hi
    gamma_op = gamma_factor * g_opt
    assert good.P is not None
    op = solve_structured(skp, gamma_op, good.P, rel_tol=rel_tol)
    solves += 1
    iters += op.iterations
    _LOG.info("operating gamma %.6g: %s after %d steps", gamma_op, op.reason, op.iterations)
    if not op.converged:  # the warm start (P near gamma*, large) can be a poor start: I (x) P_j
        op = solve_structured(skp, gamma_op, None, rel_tol=rel_tol)
        solves += 1
        iters += op.iterations
    if not op.converged or op.P is None:
        raise SynthesisError(
            f"structured Riccati: not solved at the operating gamma {gamma_op:.6g} ({op.reason})"
        )
    ops = _Operators(skp)
    K_s = ops.right_blockdiag(op.P, ops.CtRinv0) + np.kron(np.eye(kp.n_terms), ops.S0Rinv)
    tt = np.tile(t, kp.n_terms)
    K = tt[:, None] * K_s
    P = tt[:, None] * op.P * tt[None, :]
    route = RouteSolution(
        K=K,
        gamma=gamma_op,
        gamma_opt=g_opt,
        method="riccati",
        solver_status="converged (structured)",
        solve_time_s=time.perf_counter() - t0,
        residual=op.residual_rel,
        regularization=reg,
        iterations=solves,
        diagnostics={
            "gamma0_star_block": g0,
            "gamma_star_decoupled": g_dec,
            "gamma_infeasible": lo if lo > 0 else math.nan,
            "search_rel_tol": search_rel_tol,
            "quasi_newton_steps": float(iters),
            "operating_steps": float(op.iterations),
            "block_eigvec_cond_max": op.cond_V,
            "P_norm": float(np.linalg.norm(P, 2)) if kp.n_states <= 1000 else float(np.linalg.norm(P)),
            "n_states": float(kp.n_states),
        },
    )
    return route, P
