"""Variance of any filter's wind estimate due to parameter uncertainty (Part 1 of the series).

The filter with gain K designed on one model, run with the uncertain model (Eq. 55):
    x_hat_dot(t, xi) = (A_A(xi) - K C_A) x_hat + B_A(xi) u + K y,   w_hat(t, xi) = C_w zeta(t, xi).
- `galerkin_analysis`: project Eq. (55) by Galerkin (Eq. 36-41) once, simulate it once (exact
  ZOH at the filter rate), and read mean and variance off the coefficients (Eq. 30-31).
- `monte_carlo_analysis`: draw xi, simulate Eq. (55) per draw (exact ZOH; all draws of a chunk
  at once in modal coordinates, process pool, seeded, progress bar) and return the sample
  variance with the standard error of each metric. Draws whose A_A(xi) - K C_A is unstable are
  counted and, by default, left out of the statistics. The draws are made up front from the
  one Generator and split into chunks by their count alone, and the chunk sums are added in
  chunk order, so the result is the same bit for bit in this process, on a process pool or on
  any `concurrent.futures.Executor` (e.g. Dask distributed's `Client.get_executor()`).
Uncertain physical coefficients (uncertainty.params_model) move B as well as A: the xi-terms of
B_A(xi) enter both analyses (Eq. 55 has B_A(xi) u).
Inputs u, y are the perturbation sequences the runtime feeds the filter, shape (T, n_u), (T, n_y).

What the comparison of the two can and cannot show (measured on `synthetic_flight`, the nominal
Riccati gain of onboard/data/mtd_nominal.npz, uncertain A(7,7), A(9,7), A(11,7)):
- Gaussian xi (hermite, the paper's case): the metrics are dominated by the tails. Draws
  near the stability boundary of A(xi) - K C (41 of 400 000 are past it) carry the variance:
  the single largest of 2 000 draws holds 17 % of the average variance, the top 20 hold 50 %.
  The jackknife standard error of a 2 000-draw Monte Carlo is then 8-19 % of the metric (two
  seeds; even 16 384 scrambled-Sobol draws leave 3-5 %), so a 5 % comparison cannot be
  resolved; and the Hermite expansion converges slowly to a tail-dominated function: w_N
  average variance vs a 16 384-draw stable-draw QMC: p = 2 -25 %, p = 3 -13 %, p = 4 -5 %,
  p = 5 +4 %; at p = 6 the Galerkin system itself is unstable (its Gauss nodes reach
  |xi| ~ 4, where A(xi) - K C is). The LMI nominal gain (1.2 gamma*) is worse, not better
  (p = 2: -35 %). None of this is a defect of either method: the Gaussian model puts
  probability on unstable filters.
- Uniform xi with the same sigma (legendre, xi_k on [-1, 1] scaled by sqrt(3) sigma_k; no
  draw unstable): both are well defined and converge. Plain Monte Carlo with 2 000 draws still
  has a 4-5.5 % standard error on these metrics (a 5 % test against it is a coin flip), the
  randomized QMC (8 scramblings x 256 Sobol points) 0.3-0.5 %. gPC vs a 16 384-draw QMC:
  p = 1 -30 %, p = 2 -7 %, p = 3 -1.4 %, p = 4 -0.3 %, p = 5 -0.05 %: order 3 is needed for
  5 % (bench/bench_analysis.py).
- The cross-track (E) wind estimate has zero variance: the uncertain entries are longitudinal
  and the nominal design is decoupled; relative errors of it are meaningless.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from offline_synth.discretize import zoh
from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.gpc import Basis, galerkin_system, make_basis, unstack, variance
from offline_synth.synth import Design

METRIC_NAMES = ("max", "rms", "avg")


@dataclass(frozen=True)
class VarianceSeries:
    """Mean and variance of the wind estimate over time (track frame), plus provenance."""

    method: str
    mean_mps: np.ndarray  # (T, 3)
    var_m2ps2: np.ndarray  # (T, 3)
    n_samples: int = 0
    n_unstable: int = 0
    seed: int | None = None
    metric_stderr: np.ndarray | None = None  # (3 metrics, 3 components), Monte Carlo only

    @property
    def unstable_fraction(self) -> float:
        return self.n_unstable / self.n_samples if self.n_samples else 0.0

    def metrics(self) -> dict[str, list[float]]:
        """Table 4's metrics of each component: max, RMS and average variance over time."""
        m = _metric_array(self.var_m2ps2)
        return {name: [float(x) for x in m[i]] for i, name in enumerate(METRIC_NAMES)}

    def metrics_stderr(self) -> dict[str, list[float]] | None:
        """Standard error of each metric (Monte Carlo sampling error), or None."""
        if self.metric_stderr is None:
            return None
        return {name: [float(x) for x in self.metric_stderr[i]] for i, name in enumerate(METRIC_NAMES)}


@dataclass(frozen=True)
class FlightSequence:
    """Perturbation sequences a filter is fed (about the trim point, track frame).

    time_s (T,); u (T, 4) inputs [delta_T 1, delta_a/e/r rad]; y (T, 9) measurements
    [X m, Theta rad, omega rad/s] with noise; wind_ned_mps (T, 3) the true wind perturbation.
    """

    time_s: np.ndarray
    u: np.ndarray
    y: np.ndarray
    wind_ned_mps: np.ndarray


def _attitude_hold(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """An LQR state feedback u = -K_c x holding attitude, airspeed and rates (a stand-in for
    the autopilot; positions get a small weight so the Riccati equation is well posed)."""
    import scipy.linalg as sla

    Q = np.diag([1e-4] * 3 + [10.0, 10.0, 1.0] + [1.0] * 6)
    R = np.diag([10.0, 100.0, 100.0, 100.0])
    X = sla.solve_continuous_are(A, B, Q, R)
    return np.asarray(np.linalg.solve(R, B.T @ X))


def synthetic_flight(
    design: Design, rng: np.random.Generator, duration_s: float = 60.0, rate_hz: float = 50.0
) -> FlightSequence:
    """A documented synthetic flight of the nominal linear aircraft (Eq. 16) at `rate_hz`.

    x' = A x + B u + Pi w (exact ZOH), u = -K_c x + u_cmd under an LQR attitude/airspeed hold,
    u_cmd: elevator doublet +-2 deg at 5-7 s, aileron doublet +-3 deg at 15-19 s, rudder
    doublet +-2 deg at 25-27 s, throttle step +0.05 from 35 s; wind perturbation (NED, m/s)
    w = (3 sin(2 pi t / 40), 2 sin(2 pi t / 25 + 1), 0.5 sin(2 pi t / 30)); y = C x + noise
    with the augmented model's noise weights (seeded). The same sequence drives every analysis
    so that methods are compared on one input.
    """
    A, B, Pi = design.model.A0, design.model.B0, design.model.Pi0
    dt = 1.0 / rate_hz
    n_t = round(duration_s * rate_hz)
    t = np.arange(n_t) * dt
    Kc = _attitude_hold(A, B)
    deg = np.pi / 180.0
    cmd = np.zeros((n_t, B.shape[1]))
    cmd[:, 2] = 2 * deg * (((t >= 5) & (t < 6)) * 1.0 - ((t >= 6) & (t < 7)))
    cmd[:, 1] = 3 * deg * (((t >= 15) & (t < 17)) * 1.0 - ((t >= 17) & (t < 19)))
    cmd[:, 3] = 2 * deg * (((t >= 25) & (t < 26)) * 1.0 - ((t >= 26) & (t < 27)))
    cmd[:, 0] = 0.05 * (t >= 35)
    wind = np.stack(
        [3.0 * np.sin(2 * np.pi * t / 40), 2.0 * np.sin(2 * np.pi * t / 25 + 1.0),
         0.5 * np.sin(2 * np.pi * t / 30)], axis=1,
    )  # fmt: skip
    Phi, Gam = zoh(A - B @ Kc, np.hstack([B, Pi]), dt)
    x = np.zeros(A.shape[0])
    xs = np.empty((n_t, A.shape[0]))
    us = np.empty((n_t, B.shape[1]))
    for k in range(n_t):
        us[k] = cmd[k] - Kc @ x
        xs[k] = x
        x = Phi @ x + Gam @ np.concatenate([cmd[k], wind[k]])
    C = design.aug.C[:, : A.shape[0]]
    noise_std = np.sqrt(np.diag(design.aug.F @ design.aug.F.T))
    y = xs @ C.T + rng.standard_normal((n_t, C.shape[0])) * noise_std
    return FlightSequence(t, us, y, wind)


def reported_variance(
    design: Design, K: np.ndarray, u: np.ndarray, y: np.ndarray, rate_hz: float
) -> VarianceSeries:
    """The variance a gPC filter (gain K on the design's Galerkin system) reports for itself:
    run the observer (A - K C, [B, K_0]) on the real u, y (the higher-coefficient measurements
    are zero) and read Eq. (31) off its wind coefficients."""
    gs = design.galerkin
    n_y = design.n_y
    Phi, Gam = zoh(gs.A - K @ gs.C, np.hstack([gs.B, K[:, :n_y]]), 1.0 / rate_hz)
    X = _simulate(Phi, Gam, np.hstack([u, y]))
    coeffs = unstack(X, design.basis)
    wind = coeffs[:, :, list(design.aug.wind_state_indices)]
    return VarianceSeries("reported", wind[:, 0, :].copy(), variance(wind, design.basis))


def _closed_loop_blocks(design: Design, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """A0 - K C, [B_A, K] and the uncertain terms of A_A(xi) for the n_a-state filter."""
    aug = design.aug
    n_a = aug.A.shape[0]
    Acl0 = aug.A - K @ aug.C
    Bin = np.hstack([aug.B, K])
    terms = []
    for Ak in design.model.A_list:
        T = np.zeros((n_a, n_a))
        T[: Ak.shape[0], : Ak.shape[1]] = Ak
        terms.append(T)
    return Acl0, Bin, terms


def _input_terms(design: Design, n_y: int) -> list[np.ndarray] | None:
    """The xi-terms of [B_A(xi), K] (Eq. 55): [B_k, 0] padded for the zeta states, or None when
    no term moves B (uncertain A entries, the paper's case)."""
    if not any(np.any(Bk != 0) for Bk in design.model.B_list):
        return None
    n_a, n_u = design.aug.B.shape
    out = []
    for Bk in design.model.B_list:
        T = np.zeros((n_a, n_u + n_y))
        T[: Bk.shape[0], : Bk.shape[1]] = Bk
        out.append(T)
    return out


def _simulate(Phi: np.ndarray, Gam: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    forcing = inputs @ Gam.T
    x = np.zeros(Phi.shape[0])
    out = np.empty((inputs.shape[0], Phi.shape[0]))
    for k in range(inputs.shape[0]):
        x = Phi @ x + forcing[k]
        out[k] = x
    return out


def galerkin_analysis(
    design: Design, K: np.ndarray, u: np.ndarray, y: np.ndarray, rate_hz: float, order: int | None = None
) -> VarianceSeries:
    """gPC analysis of a (nominal, n_a-state) filter gain K in one run of its Galerkin system."""
    Acl0, Bin, terms = _closed_loop_blocks(design, K)
    basis: Basis = make_basis(design.model.n_xi, design.config.order if order is None else order,
                              design.config.family)  # fmt: skip
    n_a = Acl0.shape[0]
    b_terms = _input_terms(design, K.shape[1])
    zero_b = [np.zeros_like(Bin) for _ in terms] if b_terms is None else b_terms
    dummy = np.zeros((1, n_a))
    gs = galerkin_system(basis, Acl0, terms, Bin, zero_b, np.zeros((n_a, 1)), dummy,
                         np.zeros((1, 1)), dummy)  # fmt: skip
    Phi, Gam = zoh(gs.A, gs.B, 1.0 / rate_hz)
    X = _simulate(Phi, Gam, np.hstack([u, y]))
    coeffs = unstack(X, basis)  # (T, N_p, n_a)
    wind = coeffs[:, :, list(design.aug.wind_state_indices)]  # (T, N_p, 3)
    return VarianceSeries("galerkin", wind[:, 0, :].copy(), variance(wind, basis))


_COND_MAX = 1e8  # eigenvector condition number above which a draw takes the direct route
_TIME_BLOCK = 128  # steps of forcing precomputed per GEMM
_CHUNK_DRAWS = 500  # draws simulated together (at most)
_MIN_CHUNKS = 8  # chunks of a run (enough for 8 workers); the split depends on n_samples only
_GROUPS = 20  # independent groups of random draws, for the jackknife standard error
_SOBOL_REPLICATES = 8  # independent scramblings of the Sobol sequence (randomized QMC error)


@dataclass(frozen=True)
class _McJob:
    Acl0: np.ndarray
    Bin: np.ndarray
    terms: list[np.ndarray]
    xis: np.ndarray  # (d, n_xi)
    groups: np.ndarray  # (d,) int, replicate group of each draw
    n_groups: int
    inputs: np.ndarray  # (T, m)
    dt: float
    wind_idx: list[int]
    w_ref: np.ndarray  # (T, 3) nominal (xi = 0) wind estimate, subtracted before summing
    include_unstable: bool
    bterms: list[np.ndarray] | None = None  # xi-terms of Bin (uncertain B), None: Bin is certain


@dataclass(frozen=True)
class _McSums:
    s1: np.ndarray  # (G, T, 3) sums of (w - w_ref) over the used draws of each group
    s2: np.ndarray  # (G, T, 3) sums of (w - w_ref)^2
    n_used: np.ndarray  # (G,) draws in the statistics
    n_unstable: int  # draws with A(xi) - K C unstable (left out unless include_unstable)
    n_direct: int  # draws simulated by the direct route (ill-conditioned eigenvectors)


def _simulate_direct(A: np.ndarray, Bin: np.ndarray, inputs: np.ndarray, dt: float,
                     wind_idx: list[int]) -> np.ndarray:
    """Wind estimate (T, 3) of x[k+1] = Phi x[k] + Gamma v[k] (exact ZOH by expm), out[k] = x[k+1]."""
    Phi, Gam = zoh(A, Bin, dt)
    return _simulate(Phi, Gam, inputs)[:, wind_idx]


def _modal_blocks(lam: np.ndarray, V: np.ndarray, Bin: np.ndarray, inputs: np.ndarray, dt: float,
                  wind_idx: list[int]) -> Iterator[tuple[int, np.ndarray]]:
    """Wind estimates of d draws at once in modal coordinates, one block of steps at a time:
    yields (k0, w) with w (tb, d, 3) the estimates at steps k0 .. k0 + tb - 1. Bin is (n, m),
    or (d, n, m) when the input matrix differs per draw.

    A = V diag(lam) V^-1 (diagonalizable) gives the exact ZOH
        Phi = V diag(e^{lam dt}) V^-1,  Gamma = V diag((e^{lam dt} - 1) / lam) V^-1 B,
    so with x = V z every mode is a first-order recursion z_i[k+1] = e^{lam_i dt} z_i[k] + g_i[k],
    g = diag((e^{lam dt} - 1)/lam) V^-1 B v[k]; the wind is Re(C_w V z). The per-step work is an
    elementwise complex multiply-add over (d, n) instead of d dense (n, n) products; the forcing
    of a block of steps is one real GEMM whose output is read as complex in place. Memory is
    O(block x d x n), independent of the run length.
    """
    d, n = lam.shape
    ldt = lam * dt
    small = np.abs(ldt) < 1e-8
    phi1 = np.where(small, dt * (1.0 + 0.5 * ldt), np.expm1(ldt) / np.where(small, 1.0, lam))
    lam_d = np.exp(ldt)  # (d, n)
    Gm = phi1[:, :, None] * np.linalg.solve(V, np.broadcast_to(Bin, (d, *Bin.shape[-2:])))  # (d, n, m)
    # (m, d n 2) real: input -> interleaved (Re, Im) of every mode of every draw
    G_pair = np.ascontiguousarray(np.stack([Gm.real, Gm.imag], axis=-1).transpose(2, 0, 1, 3))
    G_pair = G_pair.reshape(Gm.shape[2], d * n * 2)
    CV = V[:, wind_idx, :]  # (d, 3, n): Re(CV z) = [Re CV, -Im CV] . [Re z, Im z]
    W = np.ascontiguousarray(np.stack([CV.real, -CV.imag], axis=-1).reshape(d, 3, 2 * n).transpose(0, 2, 1))
    z = np.zeros((d, n), dtype=np.complex128)
    for k0 in range(0, inputs.shape[0], _TIME_BLOCK):
        block = inputs[k0 : k0 + _TIME_BLOCK]
        tb = block.shape[0]
        g = (block @ G_pair).view(np.complex128).reshape(tb, d, n)
        for kk in range(tb):  # g[kk] <- z[k0 + kk + 1], in place
            z *= lam_d
            z += g[kk]
            g[kk] = z
        Zf = g.view(np.float64).reshape(tb, d, 2 * n)
        yield k0, np.matmul(Zf.transpose(1, 0, 2), W).transpose(1, 0, 2)


def _simulate_modal(lam: np.ndarray, V: np.ndarray, Bin: np.ndarray, inputs: np.ndarray, dt: float,
                    wind_idx: list[int]) -> np.ndarray:
    """Wind estimates (T, d, 3) of d draws (`_modal_blocks` collected)."""
    out = np.empty((inputs.shape[0], lam.shape[0], 3))
    for k0, w in _modal_blocks(lam, V, Bin, inputs, dt, wind_idx):
        out[k0 : k0 + w.shape[0]] = w
    return out


def _mc_chunk(job: _McJob) -> _McSums:
    """Simulate Eq. (55) for a batch of draws: x_d[k+1] = Phi_d x_d[k] + Gamma_d v[k].

    One batched eigendecomposition of A(xi_d) - K C gives the stability test and the modal
    simulation (`_modal_blocks`); draws whose eigenvector matrix is ill-conditioned
    (cond > _COND_MAX, near-defective) are simulated by the direct route (expm ZOH). Returns
    the per-group sums of w - w_ref and (w - w_ref)^2 over the used draws.
    """
    d = job.xis.shape[0]
    T = job.inputs.shape[0]
    A = job.Acl0[None, :, :] + np.einsum("dk,kij->dij", job.xis, np.stack(job.terms))
    # [B_A(xi_d), K] per draw where B is uncertain (physical coefficients), else one Bin
    Bin = job.Bin if job.bterms is None else (
        job.Bin[None, :, :] + np.einsum("dk,kij->dij", job.xis, np.stack(job.bterms)))  # fmt: skip
    lam, V = np.linalg.eig(A)
    unstable = lam.real.max(axis=1) >= 0.0
    use = np.ones(d, dtype=bool) if job.include_unstable else ~unstable
    cond = np.linalg.cond(V)
    modal = use & np.isfinite(cond) & (cond < _COND_MAX)
    direct = use & ~modal
    G = job.n_groups
    s1 = np.zeros((G, T, 3))
    s2 = np.zeros((G, T, 3))
    if modal.any():
        onehot = np.zeros((int(modal.sum()), G))
        onehot[np.arange(onehot.shape[0]), job.groups[modal]] = 1.0
        Bm = Bin if job.bterms is None else Bin[modal]
        for k0, w in _modal_blocks(lam[modal], V[modal], Bm, job.inputs, job.dt, job.wind_idx):
            tb = w.shape[0]
            dev = np.ascontiguousarray((w - job.w_ref[k0 : k0 + tb, None, :]).transpose(0, 2, 1))
            s1[:, k0 : k0 + tb] += (dev @ onehot).transpose(2, 0, 1)  # (tb, 3, d) @ (d, G)
            s2[:, k0 : k0 + tb] += ((dev * dev) @ onehot).transpose(2, 0, 1)
    for i in np.flatnonzero(direct):
        Bi = Bin if job.bterms is None else Bin[i]
        dev1 = _simulate_direct(A[i], Bi, job.inputs, job.dt, job.wind_idx) - job.w_ref
        s1[job.groups[i]] += dev1
        s2[job.groups[i]] += dev1**2
    n_used = np.bincount(job.groups[use], minlength=G)
    return _McSums(s1, s2, n_used, int(unstable.sum()), int(direct.sum()))


def _draws(
    family: str, n_samples: int, n_xi: int, rng: np.random.Generator, sampler: str
) -> tuple[np.ndarray, np.ndarray, int]:
    """Standard variables xi (Gaussian for hermite, uniform on [-1, 1] for legendre), with the
    replicate group of each draw and the number of groups.

    sampler "random": i.i.d. draws, assigned round-robin to _GROUPS groups (for the jackknife);
    "sobol": _SOBOL_REPLICATES independently scrambled Sobol sequences (seeded from rng) of
    n_samples / R points each, mapped through the inverse CDF -- a randomized quasi-Monte
    Carlo with a much smaller error for smooth statistics; each scrambling is one group.
    """
    if sampler == "random":
        if family == "legendre":
            xis = rng.uniform(-1.0, 1.0, (n_samples, n_xi))
        else:
            xis = rng.standard_normal((n_samples, n_xi))
        return xis, np.arange(n_samples) % _GROUPS, min(_GROUPS, n_samples)
    if sampler != "sobol":
        raise ConfigError(f"unknown sampler {sampler!r} (random, sobol)")
    from scipy.stats import norm, qmc

    reps = min(_SOBOL_REPLICATES, n_samples)
    sizes = [len(s) for s in np.array_split(np.arange(n_samples), reps)]
    parts = []
    for size in sizes:
        seed = int(rng.integers(0, 2**63 - 1))
        with warnings.catch_warnings():  # balance is best at powers of 2; any n is still valid
            warnings.filterwarnings("ignore", message=".*balance properties of Sobol")
            parts.append(qmc.Sobol(d=n_xi, scramble=True, seed=seed).random(size))
    unit = np.vstack(parts)
    groups = np.repeat(np.arange(reps), sizes)
    if family == "legendre":
        return 2.0 * unit - 1.0, groups, reps
    return np.asarray(norm.ppf(np.clip(unit, 1e-16, 1.0 - 1e-16))), groups, reps


def _variance_from_sums(s1: np.ndarray, s2: np.ndarray, n: int, w_ref: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Mean and unbiased variance from shifted sums (the shift w_ref avoids cancellation)."""
    dmean = s1 / n
    var = (s2 - n * dmean**2) / (n - 1)
    return w_ref + dmean, np.maximum(var, 0.0)


def _metric_array(var: np.ndarray) -> np.ndarray:
    """(3 metrics, 3 components): max, RMS, average of the variance over time (Table 4)."""
    return np.stack([var.max(axis=0), np.sqrt((var**2).mean(axis=0)), var.mean(axis=0)])


def monte_carlo_analysis(
    design: Design,
    K: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    rate_hz: float,
    n_samples: int,
    rng: np.random.Generator,
    *,
    workers: int | None = None,
    progress: bool = False,
    sampler: str = "random",
    include_unstable: bool = False,
    executor: Executor | None = None,
) -> VarianceSeries:
    """Monte Carlo of Eq. (55) over xi (Gaussian or uniform, per the design's family).

    workers: processes (default min(cpu count, 8)); 1 runs in this process. executor: run the
    chunks on this `concurrent.futures.Executor` instead (e.g. Dask distributed's
    `Client.get_executor()`; workers is then ignored): the same result bit for bit, because
    the draws, the chunks and the order of the sums do not depend on who runs them. sampler: "random"
    (i.i.d.) or "sobol" (randomized quasi-Monte Carlo), see `_draws`. include_unstable: keep the
    draws whose A(xi) - K C is unstable in the statistics (they are finite over a finite run;
    this is the quantity the Hermite gPC expansion approximates) instead of leaving them out.
    The result carries the standard error of each metric: the jackknife over _GROUPS groups of
    i.i.d. draws, or the spread of the independently scrambled Sobol replicates.
    """
    if n_samples < 2:
        raise ConfigError(f"Monte Carlo needs at least 2 draws, got {n_samples}")
    Acl0, Bin, terms = _closed_loop_blocks(design, K)
    n_xi = len(terms)
    if n_xi == 0:
        raise ConfigError("Monte Carlo needs an uncertain design (no xi in a nominal design)")
    xis, groups, n_groups = _draws(design.config.family, n_samples, n_xi, rng, sampler)
    inputs = np.hstack([u, y])
    dt = 1.0 / rate_hz
    wind_idx = list(design.aug.wind_state_indices)
    w_ref = _simulate_direct(Acl0, Bin, inputs, dt, wind_idx)
    workers = workers or min(os.cpu_count() or 1, 8)
    # the split depends on n_samples only (never on workers or the executor): same sums, same bits
    n_chunks = max(_MIN_CHUNKS, -(-n_samples // _CHUNK_DRAWS))
    bounds = np.array_split(np.arange(n_samples), min(n_samples, n_chunks))
    bterms = _input_terms(design, K.shape[1])
    jobs = [
        _McJob(Acl0, Bin, terms, xis[b], groups[b], n_groups, inputs, dt, wind_idx, w_ref,
               include_unstable, bterms)
        for b in bounds if len(b)
    ]  # fmt: skip
    T = inputs.shape[0]
    s1 = np.zeros((n_groups, T, 3))
    s2 = np.zeros((n_groups, T, 3))
    n_used = np.zeros(n_groups, dtype=np.int64)
    n_unstable = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc="Monte Carlo", unit="draw")
    pool = ProcessPoolExecutor(max_workers=workers) if executor is None and workers > 1 else None
    ex = executor if executor is not None else pool
    try:
        if ex is None:
            results = []
            for job in jobs:
                results.append(_mc_chunk(job))
                if bar is not None:
                    bar.update(len(job.xis))
        else:
            futs = [ex.submit(_mc_chunk, job) for job in jobs]
            size = {id(f): len(j.xis) for f, j in zip(futs, jobs)}
            for f in as_completed(futs):  # progress as chunks finish; the sums below in chunk order
                if bar is not None:
                    bar.update(size[id(f)])
            results = [f.result() for f in futs]
        for res in results:
            s1 += res.s1
            s2 += res.s2
            n_used += res.n_used
            n_unstable += res.n_unstable
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()
    n_tot = int(n_used.sum())
    if n_tot < 2:
        raise SynthesisError(
            f"Monte Carlo: only {n_tot} of {n_samples} draws give a stable A(xi) - K C"
        )
    mean, var = _variance_from_sums(s1.sum(axis=0), s2.sum(axis=0), n_tot, w_ref)
    stderr = _metric_stderr(s1, s2, n_used, w_ref, sampler)
    return VarianceSeries("monte_carlo", mean, var, n_samples, n_unstable, None, stderr)


def _metric_stderr(s1: np.ndarray, s2: np.ndarray, n_used: np.ndarray, w_ref: np.ndarray,
                   sampler: str) -> np.ndarray | None:
    """Standard error (3 metrics, 3 components) of the metrics of the pooled variance.

    random: delete-one-group jackknife, se^2 = (G-1)/G sum_g (theta_(-g) - mean)^2;
    sobol: replicate estimates theta_g of each scrambling, se = std(theta_g) / sqrt(R).
    """
    G = s1.shape[0]
    ok = n_used >= 2 if sampler == "sobol" else np.ones(G, dtype=bool)
    if ok.sum() < 2:
        return None
    S1, S2, N = s1.sum(axis=0), s2.sum(axis=0), int(n_used.sum())
    thetas = []
    for g in np.flatnonzero(ok):
        if sampler == "sobol":
            a, b, n = s1[g], s2[g], int(n_used[g])
        else:
            a, b, n = S1 - s1[g], S2 - s2[g], N - int(n_used[g])
        if n < 2:
            continue
        thetas.append(_metric_array(_variance_from_sums(a, b, n, w_ref)[1]))
    th = np.array(thetas)
    k = th.shape[0]
    if k < 2:
        return None
    if sampler == "sobol":
        return np.asarray(th.std(axis=0, ddof=1) / np.sqrt(k))
    return np.asarray(np.sqrt((k - 1) / k * ((th - th.mean(axis=0)) ** 2).sum(axis=0)))
