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
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from offline_synth.discretize import zoh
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


def _mc_chunk(
    args: tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray, np.ndarray, float, list[int]],
):  # type: ignore[no-untyped-def]
    """Simulate Eq. (55) for a batch of draws at once: x_d[k+1] = Phi_d x_d[k] + Gamma_d v[k]."""
    Acl0, Bin, terms, xis, inputs, dt, wind_idx = args
    n = xis.shape[0]
    T = inputs.shape[0]
    Phis, Gams = [], []
    for i in range(n):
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
        P = np.stack(Phis)  # (d, n, n)
        forcing = np.einsum("dij,tj->tdi", np.stack(Gams), inputs)  # (T, d, n)
        x = np.zeros((stable, Acl0.shape[0]))
        for k in range(T):
            x = np.einsum("dij,dj->di", P, x) + forcing[k]
            w = x[:, wind_idx]
            s1[k] = w.sum(axis=0)
            s2[k] = (w * w).sum(axis=0)
    return s1, s2, stable, n - stable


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
) -> VarianceSeries:
    """Monte Carlo of Eq. (55) over xi (Gaussian or uniform, per the design's family)."""
    Acl0, Bin, terms = _closed_loop_blocks(design, K)
    n_xi = len(terms)
    if design.config.family == "legendre":
        xis = rng.uniform(-1.0, 1.0, (n_samples, n_xi))
    else:
        xis = rng.standard_normal((n_samples, n_xi))
    inputs = np.hstack([u, y])
    wind_idx = list(design.aug.wind_state_indices)
    workers = workers or min(os.cpu_count() or 1, 8)
    chunks = np.array_split(xis, max(1, min(n_samples, workers * 4)))
    jobs = [(Acl0, Bin, terms, c, inputs, 1.0 / rate_hz, wind_idx) for c in chunks if len(c)]
    T = inputs.shape[0]
    s1, s2 = np.zeros((T, 3)), np.zeros((T, 3))
    n_stable = n_unstable = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc="Monte Carlo", unit="draw")
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for job, (a, b, st, un) in zip(jobs, pool.map(_mc_chunk, jobs)):
            s1 += a
            s2 += b
            n_stable += st
            n_unstable += un
            if bar is not None:
                bar.update(len(job[3]))
    if bar is not None:
        bar.close()
    if n_stable < 2:
        raise ValueError("fewer than two stable Monte Carlo draws")
    mean = s1 / n_stable
    var = (s2 - n_stable * mean**2) / (n_stable - 1)
    return VarianceSeries("monte_carlo", mean, var, n_samples, n_unstable)
