"""Exact decomposition of the blockwise gPC filter problem into independent subproblems (issue #19).

The blockwise problem of structured.py (Eq. (40a), (41), (51)-(52)) is

    A = I (x) A0 + sum_k M_k (x) A_k,   G = I (x) G0,   C = I (x) C0,   F = I (x) F0,
    L = diag(sqrt w) (x) L0,            w_j = <phi_j^2>.

Two exact facts split it into independent H-inf filtering problems:

1. Block level. Join a state, measurement, noise input or output of one block to another when a
   matrix couples them (A0, every A_k, G0, C0, F0, L0). Each connected set S (with its
   measurements, noises and outputs) is closed: no matrix leads out of it. For an airframe in
   straight and level flight S is the longitudinal set (X_N, X_D, theta, u, w, q and the north
   and down wind states) or the lateral one (X_E, phi, psi, v, p, r, the east wind state), because
   A0 is block diagonal in them and every aerodynamic coefficient's dA/dtheta falls in one of the
   two (MTD: CX*, CZ*, Cm* longitudinal; CY*, Cl*, Cn* lateral). A coefficient with dA/dtheta = 0
   (an MTD control derivative moves only B, which the error system does not contain, problem.py)
   acts on no set.
2. Chaos level. Only the M_k of the variables that act on S (K_S) couple the blocks of S. With
   the product basis phi_(alpha,beta) = phi_alpha(xi_K) phi_beta(xi_rest) (Eq. (29)),
   E{xi_k phi_(alpha,beta) phi_(alpha',beta')} = E{xi_k phi_alpha phi_alpha'} <phi_beta^2> d_beta,beta'
   for k in K_S, so the blocks split by beta: for each beta with |beta| <= p a gPC problem of the
   variables K_S at order p - |beta| whose output weights are <phi_beta^2> times its own.
   The connected components J of the graph of {M_k : k in K_S} find these sets without the basis.

Every (J, S) is an independent filtering problem; the whole problem is their direct sum after a
permutation of states, measurements, noises and outputs. Hence (block-diagonal Hamiltonian,
block-diagonal error system):

    gamma*(whole) = max over (J, S) of gamma*(J, S),                                    (D1)
    P(gamma) = blkdiag P_(J,S)(gamma),   K(gamma) = blkdiag K_(J,S)(gamma),              (D2)

and a subproblem whose output weights are c times another's (same matrices otherwise) has
gamma* scaled by sqrt(c) and P_c(gamma) = P(gamma / sqrt(c)) (W = C'R^-1C - gamma^-2 c L'L).
`decompose` returns the subproblems grouped by their matrices (`Subproblem.key`), so each
distinct problem is solved once; `assemble` puts the block solutions back in the whole system's
coordinates.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from offline_synth.hinf.problem import FloatArray
from offline_synth.hinf.structured import KroneckerProblem

IntArray = NDArray[np.int64]
_ZERO_REL = 0.0  # entries are structural zeros: exactly 0 where a matrix does not couple


@dataclass(frozen=True, eq=False)
class Subproblem:
    """One independent filtering problem (J, S) of the blockwise problem (module docstring).

    terms J (chaos indices), states S (block states), meas/noise/outs: the block measurements,
    noise inputs and outputs of S; kp the subproblem in Kronecker form (its output weights
    w_J); key identifies the matrices with w_J / w_J[0] (equal keys: the same problem up to
    the weight scale `scale` = w_J[0]); variables: the xi_k acting on S (indices into kp's A_k).
    """

    terms: IntArray
    states: IntArray
    meas: IntArray
    noise: IntArray
    outs: IntArray
    variables: IntArray
    kp: KroneckerProblem
    key: str
    scale: float

    @property
    def n_states(self) -> int:
        return int(self.terms.size * self.states.size)

    def global_rows(self, nb: int) -> IntArray:
        """Indices of the subproblem's states in the whole system (coefficient-major, J-major)."""
        return (self.terms[:, None] * nb + self.states[None, :]).reshape(-1)

    def global_meas(self, m: int) -> IntArray:
        return (self.terms[:, None] * m + self.meas[None, :]).reshape(-1)

    def label(self) -> str:
        return f"{self.terms.size} terms x {self.states.size} states ({self.variables.size} xi)"


@dataclass(frozen=True)
class BlockSet:
    """A closed set S of one block: its states, measurements, noise inputs and outputs."""

    states: IntArray
    meas: IntArray
    noise: IntArray
    outs: IntArray


def block_sets(kp: KroneckerProblem) -> list[BlockSet]:
    """The connected sets S of one block (module docstring, fact 1), each with >= 1 state."""
    nb, m, q, nz = kp.block_size, kp.C0.shape[0], kp.G0.shape[1], kp.L0.shape[0]
    s0, m0, q0, z0 = 0, nb, nb + m, nb + m + q
    size = z0 + nz
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []

    def link(mat: FloatArray, r_off: int, c_off: int) -> None:
        r, c = np.nonzero(np.abs(mat) > _ZERO_REL)
        rows.append(r + r_off)
        cols.append(c + c_off)

    link(kp.A0, s0, s0)
    for Ak in kp.A_terms:
        link(Ak, s0, s0)
    link(kp.G0, s0, q0)
    link(kp.C0, m0, s0)
    link(kp.F0, m0, q0)
    link(kp.L0, z0, s0)
    r_all = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    c_all = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    graph = sp.coo_matrix((np.ones(r_all.size), (r_all, c_all)), shape=(size, size)).tocsr()
    n_comp, label = connected_components(graph, directed=False)
    out = []
    for c in range(n_comp):
        idx = np.flatnonzero(label == c)
        states = idx[idx < m0]
        if states.size == 0:
            continue  # measurements or noises that meet no state: K is 0 there
        out.append(
            BlockSet(
                states=states.astype(np.int64),
                meas=(idx[(idx >= m0) & (idx < q0)] - m0).astype(np.int64),
                noise=(idx[(idx >= q0) & (idx < z0)] - q0).astype(np.int64),
                outs=(idx[idx >= z0] - z0).astype(np.int64),
            )
        )
    return out


def _key(bs: BlockSet, variables: IntArray, M: FloatArray, weights: FloatArray) -> str:
    """Hash of what defines a subproblem up to its weight scale (rounded to 1e-12 relative)."""
    h = hashlib.sha256()
    for arr in (bs.states, bs.meas, bs.noise, bs.outs, variables):
        h.update(np.asarray(arr, dtype=np.int64).tobytes())
        h.update(b"|")
    h.update(np.round(M * 1e12).astype(np.int64).tobytes())
    h.update(b"|")
    h.update(np.round(weights / weights[0] * 1e12).astype(np.int64).tobytes())
    return h.hexdigest()[:16]


def decompose(kp: KroneckerProblem) -> list[Subproblem]:
    """The independent subproblems (J, S) of `kp` (module docstring), in block-set order and
    then by first chaos index. Their states partition the whole system's states that meet a
    measurement, noise or output."""
    out: list[Subproblem] = []
    n_p = kp.n_terms
    for bs in block_sets(kp):
        S = bs.states
        variables = np.array(
            [k for k, Ak in enumerate(kp.A_terms) if np.any(Ak[np.ix_(S, S)] != 0.0)], dtype=np.int64
        )
        if variables.size:
            pattern = np.zeros((n_p, n_p), dtype=bool)
            for k in variables:
                pattern |= kp.M[k] != 0.0
            n_comp, label = connected_components(sp.csr_matrix(pattern | pattern.T), directed=False)
        else:
            n_comp, label = n_p, np.arange(n_p)
        groups = [np.flatnonzero(label == c).astype(np.int64) for c in range(n_comp)]
        groups.sort(key=lambda g: int(g[0]))
        A0 = kp.A0[np.ix_(S, S)]
        G0 = kp.G0[np.ix_(S, bs.noise)]
        C0 = kp.C0[np.ix_(bs.meas, S)]
        F0 = kp.F0[np.ix_(bs.meas, bs.noise)]
        L0 = kp.L0[np.ix_(bs.outs, S)]
        A_terms = np.array([kp.A_terms[k][np.ix_(S, S)] for k in variables]).reshape(
            variables.size, S.size, S.size
        )
        for J in groups:
            M = np.array([kp.M[k][np.ix_(J, J)] for k in variables]).reshape(variables.size, J.size, J.size)
            w = np.asarray(kp.out_weights[J], dtype=np.float64)
            sub = KroneckerProblem(A0=A0, G0=G0, C0=C0, F0=F0, L0=L0, M=M, A_terms=A_terms, out_weights=w)
            out.append(
                Subproblem(
                    terms=J, states=S, meas=bs.meas, noise=bs.noise, outs=bs.outs, variables=variables,
                    kp=sub, key=_key(bs, variables, M, w), scale=float(w[0]),
                )
            )  # fmt: skip
    return out


def permutation_check(kp: KroneckerProblem, subs: list[Subproblem]) -> float:
    """max |whole - direct sum of the subproblems| over A, G, C, F, L (dense; for tests).

    0 means the decomposition is exact: the whole problem restricted to each subproblem's rows
    and columns is that subproblem, and nothing couples two subproblems."""
    whole = kp.to_filter_problem()
    nb, m, q, nz = kp.block_size, kp.C0.shape[0], kp.G0.shape[1], kp.L0.shape[0]
    err = 0.0
    rebuilt = {k: np.zeros_like(getattr(whole, k)) for k in ("A", "G", "C", "F", "L")}
    for s in subs:
        d = s.kp.to_filter_problem()
        r = s.global_rows(nb)
        mm = s.global_meas(m)
        nn = (s.terms[:, None] * q + s.noise[None, :]).reshape(-1)
        zz = (s.terms[:, None] * nz + s.outs[None, :]).reshape(-1)
        rebuilt["A"][np.ix_(r, r)] = d.A
        rebuilt["G"][np.ix_(r, nn)] = d.G
        rebuilt["C"][np.ix_(mm, r)] = d.C
        rebuilt["F"][np.ix_(mm, nn)] = d.F
        rebuilt["L"][np.ix_(zz, r)] = d.L
    for k, mat in rebuilt.items():
        err = max(err, float(np.max(np.abs(getattr(whole, k) - mat))))
    return err


def assemble(
    kp: KroneckerProblem,
    subs: list[Subproblem],
    blocks: list[tuple[FloatArray, FloatArray]],
    with_P: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """(K, P) of the whole system from each subproblem's (K_s, P_s) (Eq. (D2)); zero elsewhere.
    With with_P False, P is returned as a 0 x 0 array (and the P_s are not read)."""
    nb, m = kp.block_size, kp.C0.shape[0]
    n = kp.n_states
    K = np.zeros((n, m * kp.n_terms))
    P = np.zeros((n, n)) if with_P else np.zeros((0, 0))
    for s, (Ks, Ps) in zip(subs, blocks):
        r = s.global_rows(nb)
        K[np.ix_(r, s.global_meas(m))] = Ks
        if with_P:
            P[np.ix_(r, r)] = Ps
    return K, P
