"""A reduced-order filter: balanced truncation of a synthesized gPC filter (issue #19 item 4).

The gain's filter (Eq. (42), discretized) is the LTI system from [Δu; Δy] to the outputs the
runtime needs::

    x⁺ = Φ x + G [Δu; Δy],   G = [Γ_u Γ_y]
    o  = W x,   W = [Z_0; √⟨φ_1²⟩ Z_1; …; √⟨φ_{N_p−1}²⟩ Z_{N_p−1}; w_c C]

with Z_j the wind rows of coefficient j (Eq. (41c)) and C the measured states the innovations
predict (onboard.filter; weight ``innovation_weight``, SI units of each measurement). The
weights √⟨φ_j²⟩ make the wind part of o the vector whose norms are the runtime's outputs: the
mean is o_0:3 and σ_k = ‖(√⟨φ_j²⟩ Z_{j,k})_{j≥1}‖ (Eq. (31c)), so by the triangle inequality
|σ_k − σ_{r,k}| ≤ ‖o − o_r‖ and |mean_k − mean_{r,k}| ≤ ‖o − o_r‖ at every step.

Discrete-time balanced truncation, square-root method (Laub, Heath, Paige & Ward, IEEE TAC 32
(1987); the discrete bound of Al-Saggaf & Franklin, IEEE TAC 32 (1987) and Hinrichsen &
Pritchard, Syst. Control Lett. 7 (1986))::

    P = Φ P Φᵀ + G Gᵀ,   Q = Φᵀ Q Φ + Wᵀ W                (Gramians, discrete Lyapunov)
    P = L_c L_cᵀ,  Q = L_o L_oᵀ,   L_oᵀ L_c = U Σ Vᵀ       (σ_i: the Hankel singular values)
    T = L_c V_r Σ_r^{-1/2},   S = Σ_r^{-1/2} U_rᵀ L_oᵀ,   S T = I_r
    Φ_r = S Φ T,  G_r = S G,  W_r = W T;    ‖G − G_r‖∞ ≤ 2 Σ_{i>r} σ_i     (σ_r > σ_{r+1})

Φ of a structured-route gain is block diagonal in the subproblems of hinf/decompose.py (and
synth.discretize_by_blocks keeps it so): G = Σ_c G_c over the connected components c of Φ's
sparsity pattern, each balanced on its own (dense Lyapunov solves of at most a few hundred
states for the 22-coefficient MTD), and the r largest of all the components' Hankel singular
values are kept. The bound holds by the triangle inequality, ‖G − G_r‖∞ ≤ Σ_c ‖G_c − G_c,r‖∞
≤ 2 Σ (the dropped σ of every component). (The whole system's Gramians are not block diagonal:
the components share inputs and outputs; its own Hankel singular values, which a global
balancing would use, can be smaller. A dense gain is one component: then they are the same.)
A component with G or W zero has no Hankel singular value above zero and drops out exactly.

The runtime also moves the full state itself (onboard.estimator at a segment start: every
block's ζ rotated into the new track frame, the rigid-body states zeroed, block 0's measured
states and ζ seeded from a sample; onboard.filter applies each as x_r ← S op(T x_r)). Those
put the state where the inputs alone do not: a rotation turns block j's reachable ζ_N, ζ_D
(longitudinal subproblem) partly into its ζ_E (lateral, a subproblem no input reaches), which
the variance sees. So the controllability Gramian is that of [G, w_r V], with virtual impulse
inputs V (``reset_weight`` w_r, reset_directions): the images under the runtime's operations of
the states the inputs reach (a factor of the Gramian's ζ rows, P_ζζ: the ζ of different blocks
move together, so V has the rank of what the inputs reach, not one column per block), and
block 0's seeded states' unit vectors (a seed is a measurement, of the inputs' size). The bound
then also covers the free response after such resets. The default w_r = 0.03 ≈ 1/√1000: a
reset once per segment (20 s, 1 000 steps at 50 Hz) of the state's own size has the energy of
1/1 000 of the inputs' over that segment (on the 22-coefficient MTD gain at 150 states: w_r =
0.02 kept the mean within 3.5e-4 m/s and σ within 0.008 m/s of the full filter on a 300 s
flight, w_r = 0 within 2.5e-4 and 0.045 (the rotations' σ), w_r = 0.1 within 0.002 and 0.008).

The reduced gain (onboard.gain_file schema 4) stores Φ_r, Γ_u,r, Γ_y,r, Z_map T and the lift T
and projection S, which onboard.filter uses for the runtime's operations on the full state.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
from numpy.typing import NDArray

from offline_synth.errors import ConfigError
from onboard.gain_file import N_WIND, GainFile, measured_state_indices

Array = NDArray[np.float64]

#: Gramian eigenvalues below this fraction of the largest are taken as zero (rank of the factor)
_RANK_RTOL = 1e-14
#: Hankel singular values within this relative distance at the cut are one (the bound needs a gap)
_TIE_RTOL = 1e-9


@dataclass(frozen=True)
class Reduction:
    """A reduced gain and the reduction's evidence."""

    gain: GainFile
    hsv: Array  # the components' n Hankel singular values, descending (zeros: the parts that drop out)
    order: int
    bound: float  # 2 Σ_{i>r} σ_i: the a-priori H∞ bound on o − o_r per unit [Δu; Δy]
    n_components: int
    largest_component: int
    innovation_weight: float
    reset_weight: float
    elapsed_s: float


def output_rows(gain: GainFile, innovation_weight: float) -> Array:
    """W of the module docstring: [Z_0; √⟨φ_j²⟩ Z_j (j ≥ 1); w_c C] (C when the measurements
    are states, onboard.gain_file.measured_state_indices)."""
    scale = np.repeat(np.concatenate([[1.0], np.sqrt(gain.norms[1:])]), N_WIND)
    rows = [gain.Z_map * scale[:, None]]
    sel = measured_state_indices(gain)
    if sel is not None and innovation_weight > 0:
        rows.append(innovation_weight * np.eye(gain.n_states)[sel])
    return np.vstack(rows)


def _zeta_gramian(gain: GainFile, phi: Array, g: Array, comps: list[NDArray[np.intp]]) -> Array:
    """P_ζζ = Σ_k E_ζ Φ^k G Gᵀ Φ^kᵀ E_ζᵀ, the controllability Gramian's rows and columns of every
    block's ζ states, across the components (they share G: P is not block diagonal), summed
    over k until ‖Φ^k G‖ is below 1e-8 of ‖G‖ (at most 20 000 steps)."""
    bs, wi = gain.meta.block_size, list(gain.meta.wind_state_indices)
    zeta = np.array([j * bs + i for j in range(gain.n_p) for i in wi])
    driven = [idx for idx in comps if np.any(g[idx])]
    x = [g[idx] for idx in driven]
    rows = [np.flatnonzero(np.isin(zeta, idx)) for idx in driven]  # ζ rows of each component
    local = [np.flatnonzero(np.isin(idx, zeta)) for idx in driven]
    pz = np.zeros((zeta.size, zeta.size))
    top = max(float(np.abs(g).max()), 1e-300)
    for _ in range(20_000):
        y = np.zeros((zeta.size, g.shape[1]))
        for xc, rc, lc in zip(x, rows, local, strict=True):
            y[rc] = xc[lc]
        pz += y @ y.T
        x = [phi[np.ix_(idx, idx)] @ xc for idx, xc in zip(driven, x, strict=True)]
        if max(float(np.abs(xc).max()) for xc in x) < 1e-8 * top:
            break
    return pz


def reset_directions(gain: GainFile, phi: Array, g: Array, comps: list[NDArray[np.intp]]) -> Array:
    """V of the module docstring (n × k). With L a factor of P_ζζ (_zeta_gramian; L Lᵀ = P_ζζ,
    its numerical rank): the ζ part of the reachable states E_ζ L (what reset_rigid_body keeps),
    and the two parts of a rotation about z of every block's ζ, R_ψ − I = (cos ψ − 1) I_h +
    sin ψ J (I_h: N, E rows; J: (N, E) → (−E, N)), 2 E_ζ I_h L and E_ζ J L; then the unit vectors
    of block 0's measured states (the seeds: onboard.estimator, a measurement's size)."""
    n, bs = gain.n_states, gain.meta.block_size
    wi = list(gain.meta.wind_state_indices)
    zeta = np.array([j * bs + i for j in range(gain.n_p) for i in wi])
    lz = _factor(_zeta_gramian(gain, phi, g, comps))
    k = lz.shape[1]
    lh, lj = np.zeros_like(lz), np.zeros_like(lz)
    lh[0::3], lh[1::3] = 2.0 * lz[0::3], 2.0 * lz[1::3]  # ζ_N, ζ_E rows (wind_state_indices N, E, D)
    lj[0::3], lj[1::3] = -lz[1::3], lz[0::3]
    v = np.zeros((n, 3 * k))
    v[zeta] = np.hstack([lz, lh, lj])
    sel = measured_state_indices(gain)
    seeds = np.eye(n)[:, [] if sel is None else sel.tolist()]
    return np.hstack([v, seeds])


def components(phi: Array) -> list[NDArray[np.intp]]:
    """The index sets of the connected components of Φ's sparsity pattern (Φ is block
    diagonal in them after a permutation), largest first."""
    pattern = scipy.sparse.csr_matrix(phi != 0.0)
    count, labels = scipy.sparse.csgraph.connected_components(pattern, directed=True, connection="weak")
    out = [np.flatnonzero(labels == k) for k in range(count)]
    return sorted(out, key=lambda idx: -idx.size)


def _factor(p: Array) -> Array:
    """L with L Lᵀ = P (P symmetric positive semidefinite), of P's numerical rank."""
    lam, u = np.linalg.eigh(0.5 * (p + p.T))
    top = float(lam[-1]) if lam.size else 0.0
    keep = lam > _RANK_RTOL * top if top > 0 else np.zeros(lam.shape, dtype=bool)
    return np.asarray(u[:, keep] * np.sqrt(lam[keep]))


def balance(phi: Array, g: Array, w: Array) -> tuple[Array, Array, Array]:
    """The square-root balancing of one stable (Φ, G, W) (module docstring): the Hankel singular
    values σ (descending, the nonzero ones) and T (n × k), S (k × n) of all k of them."""
    n = phi.shape[0]
    if not (np.any(g) and np.any(w)):
        return np.zeros(0), np.zeros((n, 0)), np.zeros((0, n))
    p = scipy.linalg.solve_discrete_lyapunov(phi, g @ g.T)
    q = scipy.linalg.solve_discrete_lyapunov(phi.T, w.T @ w)
    lc, lo = _factor(p), _factor(q)
    if lc.shape[1] == 0 or lo.shape[1] == 0:
        return np.zeros(0), np.zeros((n, 0)), np.zeros((0, n))
    u, s, vt = np.linalg.svd(lo.T @ lc, full_matrices=False)
    k = int(np.sum(s > _RANK_RTOL * s[0])) if s.size and s[0] > 0 else 0
    u, s, vt = u[:, :k], s[:k], vt[:k]
    isq = 1.0 / np.sqrt(s)
    return s, lc @ vt.T * isq, (u * isq).T @ lo.T


def choose_order(hsv: Array, order: int | None, tolerance: float | None) -> int:
    """r from ``order`` or the smallest with 2 Σ_{i>r} σ_i ≤ ``tolerance``; raised past equal
    values at the cut (the bound needs σ_r > σ_{r+1})."""
    positive = int(np.sum(hsv > 0))
    if positive == 0:
        raise ConfigError("the filter has no state both driven and seen (all Hankel singular values 0)")
    if order is not None:
        if not 1 <= order <= positive:
            raise ConfigError(f"--order must be 1..{positive} (the Hankel singular values > 0), got {order}")
        r = order
    else:
        assert tolerance is not None
        if not (math.isfinite(tolerance) and tolerance >= 0):
            raise ConfigError(f"--tolerance must be a number >= 0, got {tolerance!r}")
        tails = 2.0 * np.concatenate([np.cumsum(hsv[::-1])[::-1], [0.0]])  # tails[r] = 2 Σ_{i≥r}
        r = max(1, int(np.argmax(tails <= tolerance)))
        r = min(r, positive)
    while r < positive and hsv[r] >= hsv[r - 1] * (1.0 - _TIE_RTOL):
        r += 1
    return r


def reduce_gain(
    gain: GainFile,
    order: int | None = None,
    tolerance: float | None = None,
    innovation_weight: float = 1.0,
    reset_weight: float = 0.03,
) -> Reduction:
    """Balanced truncation of ``gain`` (module docstring) to ``order`` states, or to the fewest
    whose bound is ≤ ``tolerance`` (exactly one of them)."""
    t0 = time.perf_counter()
    if (order is None) == (tolerance is None):
        raise ConfigError("give exactly one of --order and --tolerance")
    if gain.is_reduced:
        raise ConfigError("the gain is already reduced (reduce the full gain it came from)")
    for name, v in (("innovation", innovation_weight), ("reset", reset_weight)):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"--{name}-weight must be a number >= 0, got {v!r}")
    _check_wind_map(gain)
    phi = np.asarray(gain.Phi)
    g = np.hstack([gain.Gamma_u, gain.Gamma_y])
    w = output_rows(gain, innovation_weight)
    comps = components(phi)
    if reset_weight > 0:
        g = np.hstack([g, reset_weight * reset_directions(gain, phi, g, comps)])
    parts = []  # (σ, T_c, S_c, idx) of each component
    for idx in comps:
        s, t_c, s_c = balance(phi[np.ix_(idx, idx)], g[idx], w[:, idx])
        parts.append((s, t_c, s_c, idx))
    n = gain.n_states
    sig = np.concatenate([p[0] for p in parts])
    owner = np.concatenate([np.full(p[0].size, k) for k, p in enumerate(parts)])
    col = np.concatenate([np.arange(p[0].size) for p in parts])
    rank = np.argsort(-sig, kind="stable")
    hsv = np.zeros(n)
    hsv[: sig.size] = sig[rank]
    r = choose_order(hsv, order, tolerance)
    lift = np.zeros((n, r))
    project = np.zeros((r, n))
    for j, k in enumerate(rank[:r]):  # the r largest, across the components
        s, t_c, s_c, idx = parts[owner[k]]
        lift[idx, j] = t_c[:, col[k]]
        project[j, idx] = s_c[col[k]]
    bound = 2.0 * math.fsum(hsv[r:].tolist())
    weights = {"innovation_weight": innovation_weight, "reset_weight": reset_weight}
    red = _reduced_gain(gain, lift, project, hsv, r, bound, weights, len(comps))
    return Reduction(red, hsv, r, bound, len(comps), int(comps[0].size), innovation_weight,
                     reset_weight, time.perf_counter() - t0)  # fmt: skip


def _check_wind_map(gain: GainFile) -> None:
    """The reduced gain's error model (onboard.error_model) reads block 0's wind rows as the ζ
    selector (Eq. (41c) with C_w̄ = I, synth.wind_map); a gain whose Z_map is not that is refused."""
    bs, n_p, wi = gain.meta.block_size, gain.n_p, list(gain.meta.wind_state_indices)
    block = np.zeros((N_WIND, bs))
    if len(wi) == N_WIND:
        block[:, wi] = np.eye(N_WIND)
    if len(wi) != N_WIND or not np.array_equal(gain.Z_map, np.kron(np.eye(n_p), block)):
        raise ConfigError("the gain's Z_map is not the wind-state selector of its blocks (Eq. 41c)")


def _reduced_gain(
    gain: GainFile, lift: Array, project: Array, hsv: Array, r: int, bound: float,
    weights: dict[str, float], n_components: int,
) -> GainFile:  # fmt: skip
    """The schema-4 gain of the truncation (onboard.gain_file), with the full gain's evidence."""
    phi_r = project @ (gain.Phi @ lift)
    meta = dataclasses.replace(
        gain.meta,
        arrays_sha256="",
        created_utc="",
        reduced={
            "order": r,
            "full_states": gain.n_states,
            "hsv": [float(v) for v in hsv],
            "bound": bound,
            "bound_meaning": "2 x the dropped Hankel singular values: H-inf norm of the error in "
            "[Z_0; sqrt(<phi_j^2>) Z_j; w C x] per unit [du; dy; resets] (offline_synth/reduce.py)",
            "method": "discrete balanced truncation, square-root, per component of Phi",
            **weights,
            "components": n_components,
            "full_arrays_sha256": gain.meta.arrays_sha256,
        },
    )
    return GainFile(
        Phi=phi_r, Gamma_u=project @ gain.Gamma_u, Gamma_y=project @ gain.Gamma_y,
        Z_map=gain.Z_map @ lift, norms=gain.norms, multi_indices=gain.multi_indices,
        x_trim=gain.x_trim, u_trim=gain.u_trim, meta=meta, extra=dict(gain.extra),
        lift=lift, project=project,
    )  # fmt: skip


def _response(phi: Array, g: Array, w: Array, zs: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """W (zI − Φ)⁻¹ G at each z of ``zs`` (len(zs), p, m): modal, W V diag(1/(z − λ)) V⁻¹ G, when
    the eigenvectors are well conditioned (cond V < 1e8), else a complex solve per z."""
    lam, v = np.linalg.eig(phi)
    if np.linalg.cond(v) < 1e8:
        wv, vg = w @ v, np.linalg.solve(v, g)
        d = 1.0 / (zs[:, None] - lam[None, :])
        return np.array([(wv * d_f) @ vg for d_f in d])
    eye = np.eye(phi.shape[0])
    return np.array([w @ np.linalg.solve(z * eye - phi, g) for z in zs])


def error_norm_sweep(full: GainFile, reduced: GainFile, n_freq: int = 400) -> tuple[float, float]:
    """The largest ‖W (zI − Φ)⁻¹G − W_r (zI − Φ_r)⁻¹G_r‖₂ over ``n_freq`` frequencies
    z = e^{iωT} (0 and log-spaced from 1e-4 rad/s to Nyquist): a lower estimate of the H∞ norm
    of the error from the inputs [Δu; Δy] (not the reset directions), which the a-priori bound
    must exceed. Per component of Φ (each reduced state belongs to one). Returns (norm, ω)."""
    assert reduced.lift is not None and reduced.project is not None
    w_red = reduced.meta.reduced.get("innovation_weight", 1.0)
    g = np.hstack([full.Gamma_u, full.Gamma_y])
    w = output_rows(full, float(w_red))
    g_r = np.hstack([reduced.Gamma_u, reduced.Gamma_y])
    w_r = w @ reduced.lift  # W T (the same rows as the reduced gain's Z_map T, C T)
    t = 1.0 / full.meta.rate_hz
    omegas = np.concatenate([[0.0], np.geomspace(1e-4, math.pi / t, n_freq - 1)])
    zs = np.exp(1j * omegas * t)
    err = np.zeros((omegas.size, w.shape[0], g.shape[1]), dtype=complex)
    phi, phi_r = np.asarray(full.Phi), np.asarray(reduced.Phi)
    for idx in components(phi):
        if not np.any(g[idx]) or not np.any(w[:, idx]):
            continue
        err += _response(phi[np.ix_(idx, idx)], g[idx], w[:, idx], zs)
        ridx = np.flatnonzero(np.any(reduced.lift[idx] != 0, axis=0))
        if ridx.size:
            err -= _response(phi_r[np.ix_(ridx, ridx)], g_r[ridx], w_r[:, ridx], zs)
    norms = np.linalg.norm(err, ord=2, axis=(1, 2))
    k = int(np.argmax(norms))
    return float(norms[k]), float(omegas[k])
