"""Variance of any filter's wind estimate due to parameter uncertainty (Part 1 of the series).

The filter with gain K designed on one model, run with the uncertain model (Eq. 55):
    x_hat_dot(t, xi) = (A_A(xi) - K C_A) x_hat + B_A(xi) u + K y,   w_hat(t, xi) = C_w zeta(t, xi).
- `galerkin_analysis`: project Eq. (55) by Galerkin (Eq. 36-41) once, simulate it once (exact
  ZOH at the filter rate), and read mean and variance off the coefficients (Eq. 30-31).
- `monte_carlo_analysis`: draw xi, discretize and simulate Eq. (55) per draw (process pool,
  seeded, progress bar); draws whose A_A(xi) - K C_A is unstable are counted and left out of
  the statistics (about 0.3 % of Gaussian draws for the nominal MTD filter: a plain variance
  would explode on them).
Inputs u, y are the perturbation sequences the runtime feeds the filter, shape (T, n_u), (T, n_y).
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from offline_synth.discretize import zoh
from offline_synth.errors import ConfigError, SynthesisError
from offline_synth.gpc import Basis, galerkin_system, make_basis, unstack, variance
from offline_synth.synth import Design


@dataclass(frozen=True)
class VarianceSeries:
    """Mean and variance of the wind estimate over time (track frame), plus provenance."""

    method: str
    mean_mps: np.ndarray  # (T, 3)
    var_m2ps2: np.ndarray  # (T, 3)
    n_samples: int = 0
    n_unstable: int = 0
    seed: int | None = None

    @property
    def unstable_fraction(self) -> float:
        return self.n_unstable / self.n_samples if self.n_samples else 0.0

    def metrics(self) -> dict[str, list[float]]:
        """Table 4's metrics of each component: max, RMS and average variance."""
        v = self.var_m2ps2
        return {
            "max": [float(x) for x in v.max(axis=0)],
            "rms": [float(x) for x in np.sqrt((v**2).mean(axis=0))],
            "avg": [float(x) for x in v.mean(axis=0)],
        }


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
    zero_b = [np.zeros_like(Bin) for _ in terms]
    dummy = np.zeros((1, n_a))
    gs = galerkin_system(basis, Acl0, terms, Bin, zero_b, np.zeros((n_a, 1)), dummy,
                         np.zeros((1, 1)), dummy)  # fmt: skip
    Phi, Gam = zoh(gs.A, gs.B, 1.0 / rate_hz)
    X = _simulate(Phi, Gam, np.hstack([u, y]))
    coeffs = unstack(X, basis)  # (T, N_p, n_a)
    wind = coeffs[:, :, list(design.aug.wind_state_indices)]  # (T, N_p, 3)
    return VarianceSeries("galerkin", wind[:, 0, :].copy(), variance(wind, basis))


McJob = tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray, np.ndarray, float, list[int]]

_TIME_BLOCK = 256  # steps of forcing precomputed per GEMM
_CHUNK_DRAWS = 250  # draws simulated together (measured fastest on this machine)


def _mc_chunk(args: McJob) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Simulate Eq. (55) for a batch of draws at once: x_d[k+1] = Phi_d x_d[k] + Gamma_d v[k].

    Returns the per-step sums of w and w^2 over the stable draws, and the stable/unstable counts.
    The forcing Gamma_d v[k] of a block of steps is one GEMM; the recursion is a batched matmul.
    """
    Acl0, Bin, terms, xis, inputs, dt, wind_idx = args
    n_draws = xis.shape[0]
    T = inputs.shape[0]
    Phis, Gams = [], []
    for i in range(n_draws):
        A = Acl0 + sum((x * Tk for x, Tk in zip(xis[i], terms)), np.zeros_like(Acl0))
        if np.max(np.linalg.eigvals(A).real) >= 0.0:
            continue
        Phi, Gam = zoh(A, Bin, dt)
        Phis.append(Phi)
        Gams.append(Gam)
    stable = len(Phis)
    s1 = np.zeros((T, 3))
    s2 = np.zeros((T, 3))
    if stable:
        n = Acl0.shape[0]
        P = np.stack(Phis)  # (d, n, n)
        G_flat = np.stack(Gams).reshape(stable * n, -1)  # (d n, m)
        x = np.zeros((stable, n, 1))
        for k0 in range(0, T, _TIME_BLOCK):
            block = inputs[k0 : k0 + _TIME_BLOCK]
            forcing = (G_flat @ block.T).reshape(stable, n, block.shape[0])  # (d, n, Tb)
            for kk in range(block.shape[0]):
                x = P @ x + forcing[:, :, kk : kk + 1]
                w = x[:, wind_idx, 0]
                s1[k0 + kk] = w.sum(axis=0)
                s2[k0 + kk] = (w * w).sum(axis=0)
    return s1, s2, stable, n_draws - stable


def _draws(family: str, n_samples: int, n_xi: int, rng: np.random.Generator, sampler: str) -> np.ndarray:
    """Standard variables xi (Gaussian for hermite, uniform on [-1, 1] for legendre).

    sampler "random": i.i.d. draws; "sobol": a scrambled Sobol sequence (seeded from rng) mapped
    through the inverse CDF, a quasi-Monte Carlo with a smaller error for smooth statistics.
    """
    if sampler == "random":
        if family == "legendre":
            return rng.uniform(-1.0, 1.0, (n_samples, n_xi))
        return rng.standard_normal((n_samples, n_xi))
    if sampler != "sobol":
        raise ConfigError(f"unknown sampler {sampler!r} (random, sobol)")
    from scipy.stats import norm, qmc

    seed = int(rng.integers(0, 2**63 - 1))
    with warnings.catch_warnings():  # balance is best at powers of 2; any n is still valid
        warnings.filterwarnings("ignore", message=".*balance properties of Sobol")
        unit = qmc.Sobol(d=n_xi, scramble=True, seed=seed).random(n_samples)
    if family == "legendre":
        return 2.0 * unit - 1.0
    return np.asarray(norm.ppf(np.clip(unit, 1e-16, 1.0 - 1e-16)))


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
) -> VarianceSeries:
    """Monte Carlo of Eq. (55) over xi (Gaussian or uniform, per the design's family).

    workers: processes (default min(cpu count, 8)); 1 runs in this process. sampler: "random"
    (i.i.d.) or "sobol" (scrambled quasi-Monte Carlo), see `_draws`.
    """
    if n_samples < 2:
        raise ConfigError(f"Monte Carlo needs at least 2 draws, got {n_samples}")
    Acl0, Bin, terms = _closed_loop_blocks(design, K)
    n_xi = len(terms)
    xis = _draws(design.config.family, n_samples, n_xi, rng, sampler)
    inputs = np.hstack([u, y])
    wind_idx = list(design.aug.wind_state_indices)
    workers = workers or min(os.cpu_count() or 1, 8)
    # chunks of <= _CHUNK_DRAWS draws: the batched (d, n, n) recursion stays in cache
    n_chunks = max(workers * 2, -(-n_samples // _CHUNK_DRAWS))
    chunks = np.array_split(xis, min(n_samples, n_chunks))
    jobs = [(Acl0, Bin, terms, c, inputs, 1.0 / rate_hz, wind_idx) for c in chunks if len(c)]
    T = inputs.shape[0]
    s1, s2 = np.zeros((T, 3)), np.zeros((T, 3))
    n_stable = n_unstable = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc="Monte Carlo", unit="draw")
    pool = ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        results = pool.map(_mc_chunk, jobs) if pool is not None else map(_mc_chunk, jobs)
        for job, (a, b, st, un) in zip(jobs, results):
            s1 += a
            s2 += b
            n_stable += st
            n_unstable += un
            if bar is not None:
                bar.update(len(job[3]))
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()
    if n_stable < 2:
        raise SynthesisError(
            f"Monte Carlo: only {n_stable} of {n_samples} draws give a stable A(xi) - K C"
        )
    mean = s1 / n_stable
    var = (s2 - n_stable * mean**2) / (n_stable - 1)
    return VarianceSeries("monte_carlo", mean, var, n_samples, n_unstable)
