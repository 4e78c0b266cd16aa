"""The iterative Riccati solver for one large blockwise subproblem (issue #19; structured.py's
quasi-Newton, rebuilt for thousands of states).

It solves the filter Riccati equation of riccati.py (cross term removed) for a KroneckerProblem

    F(P) = A~ P + P A~' - P W P + Q~ = 0,   A~ = I (x) A~0 + sum_k M_k (x) U_k V_k',
    W = I (x) C0' R0^-1 C0 - gamma^-2 diag(w) (x) L0' L0,   Q~ = I (x) Q~0,

by P <- P + D with D the solution of the block-diagonal Newton (Lyapunov) equation, accelerated by
Anderson mixing, as structured.py does. What changed against structured.py (the "v1" route):

- the couplings: every A_k is factored U_k V_k' (rank r_k, 1 here) and all of them are applied
  together, (I (x) V') P once, sparse M_k on the small (N_p x r) slices, (I (x) U) once, in column
  chunks: O(n^2 sum r_k / n_b) memory traffic instead of one pass over P per xi_k;
- the preconditioner: the blocks are grouped by their output weight w_j (2 classes at p = 2 for
  Hermite), each class gets the closed loop Ac_c = A~0 - mean_{j in c}(P_jj) W_c, refreshed every
  few steps, and the block Lyapunov equation Ac_a D_ij + D_ij Ac_b' = R_ij is solved for all
  pairs (i in a, j in b) at once by the inverse of the Kronecker sum (Ac_a (x) I + I (x) Ac_b)
  (n_b^2 x n_b^2, real): one GEMM of 2 n_b^2 n^2 flops, no complex eigenbases;
- memory: the Anderson history holds the upper triangles only (a symmetric iterate), memory 4.

The cost of one step is then the symmetric product P W P (a rank N_p (m + n_z) syrk, about
0.8 n^3 flops for the MTD's blocks), which no block structure removes while P is dense.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from offline_synth.errors import SynthesisError
from offline_synth.hinf.problem import FloatArray
from offline_synth.hinf.structured import Anderson, Block0, KroneckerProblem

_CHUNK_BYTES = 64 * 2**20  # working set of one column chunk of the coupling products


class KronOps(Block0):
    """Blockwise application of a (regularized, scaled) KroneckerProblem's matrices."""

    def __init__(self, kp: KroneckerProblem) -> None:
        super().__init__(kp, "iterative")
        self.n = self.n_p * self.nb
        self.sqrt_w = np.sqrt(self.w)
        U_cols, V_cols, spans, mats = [], [], [], []
        start = 0
        for Mk, Ak in zip(kp.M, kp.A_terms):
            u, s, vt = np.linalg.svd(Ak)
            r = int(np.sum(s > 1e-14 * max(float(s[0]), 1e-300)))
            if r == 0 or not np.any(Mk):
                continue
            U_cols.append(u[:, :r] * s[:r])
            V_cols.append(vt[:r, :].T)
            spans.append((start, start + r))
            mats.append(sp.csr_matrix(Mk))
            start += r
        self.rank = start
        self.U = np.hstack(U_cols) if U_cols else np.zeros((self.nb, 0))
        self.Vt = np.ascontiguousarray(np.hstack(V_cols).T) if V_cols else np.zeros((0, self.nb))
        self.spans: list[tuple[int, int]] = spans
        self.mats: list[sp.csr_matrix] = mats

    def block_W(self, mu: float, weight: float) -> FloatArray:
        return self.W0 - mu * weight * self.LL0

    def apply_A(self, X: FloatArray) -> FloatArray:
        """A~ X for X (n, c): I (x) A~0 blockwise, the couplings together, in column chunks."""
        n_p, nb = self.n_p, self.nb
        c = X.shape[1]
        out = np.empty((self.n, c))
        per_col = max(1, 8 * n_p * max(self.rank, nb) * 3)
        step = max(1, min(c, _CHUNK_BYTES // per_col))
        for a in range(0, c, step):
            b = min(c, a + step)
            Xb = X[:, a:b].reshape(n_p, nb, b - a)
            ob = np.matmul(self.At0, Xb)
            if self.rank:
                Y = np.matmul(self.Vt, Xb)  # (n_p, R, cc): (I (x) V') X
                Z = np.zeros_like(Y)
                for (r0, r1), Mk in zip(self.spans, self.mats):
                    Yk = Y[:, r0:r1, :].reshape(n_p, -1)
                    Z[:, r0:r1, :] = np.asarray(Mk @ Yk).reshape(n_p, r1 - r0, b - a)
                ob += np.matmul(self.U, Z)  # (I (x) U) (M (x) I) ...
            out[:, a:b] = ob.reshape(self.n, b - a)
        return out

    def right_blockdiag(self, X: FloatArray, B: FloatArray, weights: FloatArray | None = None) -> FloatArray:
        """X (I (x) B) with per-block weights: column block j is weights[j] X_j B."""
        Xb = X.reshape(X.shape[0], self.n_p, self.nb)
        out = np.matmul(Xb, B)
        if weights is not None:
            out *= weights[None, :, None]
        return out.reshape(X.shape[0], -1)

    def residual(self, P: FloatArray, mu: float) -> tuple[FloatArray, float]:
        """F(P) and ||F|| / (2 ||A~P|| + ||PWP|| + ||Q~||) (structured.py's measure)."""
        AP = self.apply_A(P)
        T = np.empty_like(P)
        gram_upper(self.right_blockdiag(P, self.CtRih0), T, 1.0, accumulate=False)
        if mu > 0:
            gram_upper(self.right_blockdiag(P, self.L0t, self.sqrt_w), T, -mu, accumulate=True)
        mirror_lower(T)  # T = P W P
        pwp_norm = float(np.linalg.norm(T))
        T *= -1.0
        T += AP
        T += AP.T
        ap_norm = float(np.linalg.norm(AP))
        del AP
        nb = self.nb
        for j in range(self.n_p):
            T[j * nb : (j + 1) * nb, j * nb : (j + 1) * nb] += self.Qt0
        scale = 2 * ap_norm + pwp_norm + math.sqrt(self.n_p) * float(np.linalg.norm(self.Qt0))
        return T, float(np.linalg.norm(T)) / max(scale, 1e-300)

    def gain(self, P: FloatArray) -> FloatArray:
        """K = (P C' + S) R^-1 = P (I (x) C0' R0^-1) + I (x) S0 R0^-1."""
        K = self.right_blockdiag(P, self.CtRinv0)
        m = self.S0Rinv.shape[1]
        nb = self.nb
        for j in range(self.n_p):
            K[j * nb : (j + 1) * nb, j * m : (j + 1) * m] += self.S0Rinv
        return K


_TILE = 512  # rows per GEMM of the symmetric products (OpenBLAS dsyrk runs at about half GEMM speed)


def gram_upper(B: FloatArray, out: FloatArray, alpha: float, accumulate: bool) -> None:
    """The upper block triangle (row tiles, diagonal tiles full) of alpha B B' into `out`
    (added when accumulate), by GEMMs of one row tile against the rows below it: n^2 k flops."""
    n = B.shape[0]
    for i0 in range(0, n, _TILE):
        i1 = min(n, i0 + _TILE)
        blk = B[i0:i1] @ B[i0:].T
        if alpha != 1.0:
            blk *= alpha
        if accumulate:
            out[i0:i1, i0:] += blk
        else:
            out[i0:i1, i0:] = blk


def mirror_lower(X: FloatArray) -> None:
    """Fill the part below the diagonal tiles from the upper block triangle (gram_upper)."""
    n = X.shape[0]
    for i0 in range(0, n, _TILE):
        i1 = min(n, i0 + _TILE)
        X[i1:, i0:i1] = X[i0:i1, i1:].T


def class_order(w: FloatArray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """A block order that makes equal output weights (to 1e-12 relative) contiguous, and the
    classes as [start, stop) ranges of that order (stable: the first block stays first)."""
    key = np.round(np.asarray(w) / max(float(np.max(w)), 1e-300) * 1e12)
    first = {float(k): int(np.flatnonzero(key == k)[0]) for k in np.unique(key)}
    rank = np.array([first[float(k)] for k in key])
    perm = np.argsort(rank, kind="stable")
    bounds, start = [], 0
    for k in sorted(first, key=first.__getitem__):
        size = int(np.sum(key == k))
        bounds.append((start, start + size))
        start += size
    return perm, bounds


class ClassLyapunov:
    """The block Lyapunov solve with one closed loop per weight class (module docstring).

    `bounds` are the classes as contiguous block ranges [start, stop) (the caller orders the
    blocks by class, see IterativeSubSolver)."""

    def __init__(self, ops: KronOps, P: FloatArray, mu: float, bounds: Sequence[tuple[int, int]]) -> None:
        nb, n_p = ops.nb, ops.n_p
        self.nb, self.n_p = nb, n_p
        self.bounds = list(bounds)
        Pb = P.reshape(n_p, nb, n_p, nb)
        loops = []
        for j0, j1 in self.bounds:
            idx = np.arange(j0, j1)
            Pm = np.mean(Pb[idx, :, idx, :], axis=0)
            loops.append(ops.At0 - Pm @ ops.block_W(mu, float(ops.w[j0])))
        eye = np.eye(nb)
        self.inv: dict[tuple[int, int], FloatArray] = {}
        for a, Aa in enumerate(loops):
            for b, Ab in enumerate(loops):
                K = np.kron(Aa, eye) + np.kron(eye, Ab)  # row-major vec: Aa D + D Ab'
                if not np.linalg.cond(K) < 1e12:
                    raise SynthesisError("iterative Riccati: block Lyapunov equation (near) singular")
                self.inv[(a, b)] = np.ascontiguousarray(np.linalg.inv(K).T)

    def solve(self, R: FloatArray) -> FloatArray:
        """D with Ac_a D_ij + D_ij Ac_b' = R_ij for every block pair (i in a, j in b)."""
        n_p, nb = self.n_p, self.nb
        Rt = R.reshape(n_p, nb, n_p, nb).transpose(0, 2, 1, 3)  # (i, j, row, col) view
        X = np.empty((n_p, n_p, nb, nb))
        for a, (i0, i1) in enumerate(self.bounds):
            for b, (j0, j1) in enumerate(self.bounds):
                blk = Rt[i0:i1, j0:j1].reshape(-1, nb * nb)
                X[i0:i1, j0:j1] = (blk @ self.inv[(a, b)]).reshape(i1 - i0, j1 - j0, nb, nb)
        return np.ascontiguousarray(X.transpose(0, 2, 1, 3)).reshape(n_p * nb, n_p * nb)


class PackedAnderson(Anderson):
    """Anderson mixing (type II) on symmetric iterates, history stored as upper triangles.

    structured.Anderson's update (x + f - sum_i c_i (dX_i + dF_i), c = argmin ||f - dF c||) on
    the packed upper triangles: half the memory, and the inner product is that of the triangles.
    """

    def __init__(self, n: int, memory: int) -> None:
        super().__init__(memory)
        self.n = n
        self.offsets = np.concatenate([[0], np.cumsum(np.arange(n, 0, -1))]).astype(np.int64)

    def pack(self, X: FloatArray) -> FloatArray:
        out = np.empty(int(self.offsets[-1]))
        for i in range(self.n):
            out[self.offsets[i] : self.offsets[i + 1]] = X[i, i:]
        return out

    def unpack(self, v: FloatArray) -> FloatArray:
        X = np.empty((self.n, self.n))
        for i in range(self.n):
            X[i, i:] = v[self.offsets[i] : self.offsets[i + 1]]
        tile = 256
        for i0 in range(0, self.n, tile):  # lower triangle from the upper, by row tiles
            i1 = min(self.n, i0 + tile)
            X[i0:i1, :i0] = X[:i0, i0:i1].T
            d = X[i0:i1, i0:i1]
            X[i0:i1, i0:i1] = np.triu(d) + np.triu(d, 1).T
        return X

    def step(self, P: FloatArray, D: FloatArray) -> FloatArray:
        if self.m <= 0:
            return P + D
        return self.unpack(super().step(self.pack(P), self.pack(D)))


@dataclass(frozen=True)
class IterativeSolve:
    """One solve at gamma: P (or None), its relative residual, steps and why it stopped."""

    gamma: float
    converged: bool
    reason: str
    P: FloatArray | None
    residual_rel: float
    iterations: int


def solve_iterative(
    ops: KronOps,
    gamma: float,
    P_start: FloatArray,
    rel_tol: float = 1e-11,
    max_iter: int = 200,
    patience: int = 10,
    anderson: int = 4,
    refresh: int = 1,
    min_gain: float = 2.0,
) -> IterativeSolve:
    """The stabilizing-candidate P at `gamma` from P_start (module docstring).

    Converged when the relative residual <= rel_tol and P >= 0 (Cholesky of P + 1e-12 ||P|| I);
    failed when the best residual of the last `patience` steps is not min_gain times below the
    best before them (below gamma* the residual stalls and oscillates, above it falls by 2-4
    per step), on growth by 1e3 over the best, on a non-finite residual or after max_iter steps.
    """
    mu = 0.0 if math.isinf(gamma) else gamma**-2
    _perm, bounds = class_order(ops.w)
    if not np.array_equal(_perm, np.arange(ops.n_p)):
        raise SynthesisError("iterative Riccati: the blocks must be ordered by weight class (class_order)")
    P: FloatArray = np.array(P_start, dtype=np.float64)
    mixer = PackedAnderson(ops.n, anderson)
    best, res = math.inf, math.nan
    history: list[float] = []
    pre: ClassLyapunov | None = None
    for it in range(1, max_iter + 1):
        F, res = ops.residual(P, mu)
        if not math.isfinite(res):
            return IterativeSolve(gamma, False, "iteration diverged (non-finite)", None, res, it)
        if res <= rel_tol:
            P = 0.5 * (P + P.T)
            shift = 1e-12 * max(float(np.abs(P).max()), 1e-300)
            P.flat[:: ops.n + 1] += shift
            try:
                np.linalg.cholesky(P)
            except np.linalg.LinAlgError:
                return IterativeSolve(gamma, False, "P not positive semidefinite", None, res, it)
            P.flat[:: ops.n + 1] -= shift
            return IterativeSolve(gamma, True, "converged", P, res, it)
        history.append(res)
        best = min(best, res)
        if res > 1e3 * best or (
            len(history) > patience and min(history[-patience:]) * min_gain > min(history[:-patience])
        ):
            return IterativeSolve(gamma, False, "iteration stalled or diverged", None, res, it)
        if pre is None or (it - 1) % refresh == 0:
            try:
                pre = ClassLyapunov(ops, P, mu, bounds)
            except SynthesisError:
                return IterativeSolve(gamma, False, "block Lyapunov equation singular", None, res, it)
        F *= -1.0
        D = pre.solve(F)
        del F
        D += D.T
        D *= 0.5
        P = mixer.step(P, D)
    return IterativeSolve(gamma, False, f"not converged in {max_iter} steps", None, res, max_iter)


# ------------------------------------------------------------------------------------------
# the gamma search and the operating solves of one subproblem


def permuted(kp: KroneckerProblem, perm: np.ndarray) -> KroneckerProblem:
    """The same problem with its chaos blocks in the order `perm` (exact relabelling)."""
    return KroneckerProblem(
        A0=kp.A0, G0=kp.G0, C0=kp.C0, F0=kp.F0, L0=kp.L0,
        M=kp.M[:, perm][:, :, perm], A_terms=kp.A_terms, out_weights=kp.out_weights[perm],
    )  # fmt: skip


def restricted_blocks(kp: KroneckerProblem, variables: np.ndarray) -> np.ndarray:
    """The blocks reachable from block 0 through the listed variables' M_k: the phi_alpha with
    support in `variables` (Eq. (29)), sorted."""
    from scipy.sparse.csgraph import breadth_first_order

    pattern = np.zeros((kp.n_terms, kp.n_terms), dtype=bool)
    for k in variables:
        pattern |= kp.M[k] != 0.0
    graph = sp.csr_matrix(pattern | pattern.T)
    return np.sort(breadth_first_order(graph, 0, directed=False, return_predecessors=False))


def restricted(kp: KroneckerProblem, variables: np.ndarray) -> KroneckerProblem:
    """The gPC problem of the listed variables alone at the same order: the restricted_blocks
    with only their A_k (decompose.py, fact 2)."""
    reach = restricted_blocks(kp, variables)
    M = kp.M[np.asarray(variables)][:, reach][:, :, reach]
    return KroneckerProblem(
        A0=kp.A0, G0=kp.G0, C0=kp.C0, F0=kp.F0, L0=kp.L0, M=M,
        A_terms=kp.A_terms[np.asarray(variables)], out_weights=kp.out_weights[reach],
    )  # fmt: skip


def predictor_variables(kp: KroneckerProblem, ranking: Sequence[float], max_states: int) -> np.ndarray:
    """The variables of largest `ranking` (here: their own one-variable gamma*) whose joint
    gPC problem (restricted) has at most max_states states: the gamma* predictor's set."""
    order = np.argsort(-np.asarray(ranking, dtype=np.float64), kind="stable")
    chosen: list[int] = []
    for k in order:
        trial = np.array([*chosen, int(k)])
        if restricted(kp, trial).n_states > max_states:
            break
        chosen.append(int(k))
    return np.array(chosen, dtype=np.int64)


class IterativeSubSolver:
    """gamma* and the central P, K of one KroneckerProblem by the iterative solver.

    Set-up as structured.py: q on the axis modes of A0 and eps on the null directions of R0 in
    every block (structured.regularize), the balancing of A0 in every block; the blocks are
    reordered by weight class (class_order). The search for gamma* (an upper bound, within
    search_rel_tol of the smallest level that failed):

    1. a predictor: the largest of the dense gamma* (riccati.gamma_iteration, rel 1e-4) of each
       variable's own gPC problem ((p + 1) n_b states), of the problem of the strongest of them
       together (predictor_variables, <= predictor_states states) and of the decoupled gamma*
       (structured.block_gamma_star). (Rascal110, 12 coefficients at p = 2: one coefficient alone
       gives 0.5725, all 12 0.5717; ranking by ||A_k|| instead predicted 0.503.)
    2. a trial just above it (x (1 + tol/2)); if it converges, trials downward (/(1 + tol),
       the step doubling in log) until one fails, else upward (x 1.02, the step doubling in
       log) until one converges;
    3. geometric bisection until hi / lo - 1 <= search_rel_tol.

    A trial stops at relative residual trial_tol or after trial_patience steps without progress
    (then it counts as infeasible); it starts from the two nearest feasible solutions, linearly
    extrapolated in mu = gamma^-2, or from the decoupled solution I (x) P_j. `solve(gamma)` then
    goes to rel_tol from the same warm start.
    """

    method = "iterative"

    def __init__(
        self,
        kp: KroneckerProblem,
        q_reg: float,
        eps_reg: float,
        *,
        search_rel_tol: float = 5e-3,
        trial_tol: float = 1e-6,
        trial_patience: int = 6,
        predictor_states: int = 200,
        log: Callable[[str], None] | None = None,
    ) -> None:
        from offline_synth.hinf.structured import block_gamma_star, regularize, scaled

        self._log = log or (lambda _msg: None)
        reg_kp, self.regularization = regularize(kp, q_reg, eps_reg)
        self.t = np.asarray(
            sla.matrix_balance(reg_kp.A0, permute=False, separate=True)[1][0], dtype=np.float64
        )
        skp = scaled(reg_kp, self.t)
        self.perm, _ = class_order(skp.out_weights)
        self.kp = permuted(skp, self.perm)
        self.ops = KronOps(self.kp)
        self.steps = 0
        self.trials: list[tuple[float, bool, int]] = []
        self._feasible: list[tuple[float, FloatArray]] = []
        self.trial_tol, self.trial_patience = trial_tol, trial_patience
        self.g0, self.g_dec = block_gamma_star(self.kp)
        self.predictor_vars = np.zeros(0, dtype=np.int64)
        self.gamma_pred = self._predict(predictor_states)
        self.gamma_star, self.gamma_infeasible = self._search(search_rel_tol)

    # -- pieces
    def _predict(self, max_states: int) -> float:
        from offline_synth.hinf.riccati import gamma_iteration

        n_xi = self.kp.A_terms.shape[0]
        if n_xi == 0:
            return self.g_dec * (1.0 + 1e-3)
        singles = [
            gamma_iteration(restricted(self.kp, np.array([k])).to_filter_problem(), rel_tol=1e-4).gamma_opt
            for k in range(n_xi)
        ]
        self.predictor_vars = predictor_variables(self.kp, singles, max_states)
        joint = 0.0
        if self.predictor_vars.size > 1:
            sub = restricted(self.kp, self.predictor_vars)
            joint = gamma_iteration(sub.to_filter_problem(), rel_tol=1e-4).gamma_opt
        g = max(max(singles), joint, self.g_dec * (1.0 + 1e-3))
        self._log(f"predictor: one-variable gamma* up to {max(singles):.6g}; the {self.predictor_vars.size} "
                  f"strongest together {joint:.6g}")  # fmt: skip
        return g

    def _block_start(self, gamma: float) -> FloatArray | None:
        from offline_synth.hinf.riccati import solve_filter_riccati

        cache: dict[float, FloatArray] = {}
        P = np.zeros((self.ops.n, self.ops.n))
        nb = self.ops.nb
        for j, w in enumerate(self.kp.out_weights):
            key = float(w)
            if key not in cache:
                sol = solve_filter_riccati(self.kp.block_problem(key), gamma)
                if not sol.feasible or sol.P is None:
                    return None
                cache[key] = sol.P
            P[j * nb : (j + 1) * nb, j * nb : (j + 1) * nb] = cache[key]
        return P

    def _predictor_start(self, gamma: float) -> FloatArray | None:
        """I (x) P_j with the predictor problem's own dense solution on its blocks (the blocks of
        the strongest variables; 15-20 % fewer steps in the first trial than I (x) P_j alone)."""
        from offline_synth.hinf.riccati import solve_filter_riccati

        P = self._block_start(gamma)
        if P is None or self.predictor_vars.size == 0:
            return P
        reach = restricted_blocks(self.kp, self.predictor_vars)
        sol = solve_filter_riccati(restricted(self.kp, self.predictor_vars).to_filter_problem(), gamma)
        if sol.feasible and sol.P is not None:
            rows = (reach[:, None] * self.ops.nb + np.arange(self.ops.nb)[None, :]).reshape(-1)
            P[np.ix_(rows, rows)] = sol.P
        return P

    def _start(self, gamma: float) -> FloatArray | None:
        if not self._feasible:
            return self._predictor_start(gamma)
        mu = gamma**-2
        near = sorted(self._feasible, key=lambda gp: abs(gp[0] ** -2 - mu))
        if len(near) == 1:
            return near[0][1].copy()
        (ga, Pa), (gb, Pb) = near[0], near[1]
        s = (mu - ga**-2) / (gb**-2 - ga**-2)
        if not -1.0 <= s <= 1.0:  # beyond one spacing: extrapolation is no better than the nearest
            return Pa.copy()
        return (1.0 - s) * Pa + s * Pb  # linear in mu through the two nearest solutions

    def _keep(self, gamma: float, P: FloatArray) -> None:
        self._feasible.append((gamma, P))
        self._feasible.sort(key=lambda gp: gp[0])
        del self._feasible[2:]  # the two smallest feasible levels (nearest gamma*)

    def _trial(self, gamma: float) -> bool:
        P0 = self._start(gamma)
        if P0 is None:
            self.trials.append((gamma, False, 0))
            return False
        sol = solve_iterative(self.ops, gamma, P0, rel_tol=self.trial_tol, max_iter=80,
                              patience=self.trial_patience)  # fmt: skip
        self.steps += sol.iterations
        self.trials.append((gamma, sol.converged, sol.iterations))
        self._log(f"trial gamma {gamma:.6g}: {sol.reason} after {sol.iterations} steps")
        if sol.converged and sol.P is not None:
            self._keep(gamma, sol.P)
            return True
        return False

    def _search(self, tol: float) -> tuple[float, float]:
        g = self.gamma_pred * (1.0 + 0.5 * tol)
        lo, hi = 0.0, math.inf
        if self._trial(g):
            hi, f = g, 1.0 + tol
            while lo == 0.0:
                cand = hi / f
                if cand <= self.g_dec:
                    lo = self.g_dec
                    break
                if self._trial(cand):
                    hi, f = cand, f * f
                else:
                    lo = cand
        else:
            lo, f = g, 1.02
            while not math.isfinite(hi):
                cand = lo * f
                if self._trial(cand):
                    hi = cand
                else:
                    lo, f = cand, f * f
                if lo > 1e3 * self.g_dec:
                    raise SynthesisError(
                        f"iterative Riccati: no feasible gamma up to {lo:.4g} (1000 x the decoupled gamma*)"
                    )
        while hi / lo - 1.0 > tol:
            mid = math.sqrt(lo * hi)
            if self._trial(mid):
                hi = mid
            else:
                lo = mid
        return hi, lo

    def release(self) -> None:
        """Free the stored solutions (warm starts) once every level is solved."""
        self._feasible.clear()

    # -- the operating solve
    def solve(self, gamma: float, rel_tol: float = 1e-9) -> tuple[FloatArray, FloatArray, float]:
        """(K, P, relative residual) at `gamma` in the problem's own coordinates."""
        sol: IterativeSolve | None = None
        for start in (self._start(gamma), self._block_start(gamma)):
            if start is None:
                continue
            sol = solve_iterative(self.ops, gamma, start, rel_tol=rel_tol)
            self.steps += sol.iterations
            self._log(f"operating gamma {gamma:.6g}: {sol.reason} after {sol.iterations} steps")
            if sol.converged:
                break
        if sol is None or not sol.converged or sol.P is None:
            why = "no start" if sol is None else sol.reason
            raise SynthesisError(f"iterative Riccati: not solved at gamma {gamma:.6g} ({why})")
        self._keep(gamma, sol.P)
        K_s = self.ops.gain(sol.P)
        nb, m = self.ops.nb, self.ops.S0Rinv.shape[1]
        rows = (self.perm[:, None] * nb + np.arange(nb)[None, :]).reshape(-1)
        cols = (self.perm[:, None] * m + np.arange(m)[None, :]).reshape(-1)
        tt = np.tile(self.t, self.ops.n_p)
        K = np.empty_like(K_s)
        K[np.ix_(rows, cols)] = K_s
        K *= tt[:, None]
        P = np.empty_like(sol.P)
        P[np.ix_(rows, rows)] = sol.P
        P *= tt[:, None]
        P *= tt[None, :]
        return K, P, sol.residual_rel
