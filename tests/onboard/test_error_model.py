"""The error system of the running filter and its covariance (onboard.error_model, error_cov,
turbulence; issue #14 item 1 and 2).

Sources of the expected values: scipy's expm and Lyapunov solvers (independent
implementations of the same definitions); a Monte Carlo of the same linear system (its own
standard error stated); the closed form of a first-order process through a first-order
high-pass; MIL-HDBK-1797's formulas as sitl implements them.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sl

from onboard.error_cov import ErrorCovariance, UncertaintyConfig, model_for
from onboard.error_model import (
    DrydenLengths,
    SensorNoiseModel,
    build_error_model,
    expm,
    gust_shaping,
    lyap_continuous,
    van_loan,
)
from onboard.gain_file import read_gain_file
from onboard.turbulence import TurbulenceConfig, TurbulenceEstimator

DATA = Path(__file__).resolve().parents[2] / "onboard" / "data"
RB_VAR = np.array([4e-4] * 3 + [1e-6] * 3 + [0.04, 1.1, 1.1] + [9e-6] * 3)


@pytest.fixture(scope="module")
def nominal():
    return read_gain_file(DATA / "mtd_nominal_va.npz")


@pytest.fixture(scope="module")
def gpc():
    return read_gain_file(DATA / "mtd_gpc_va.npz")


def test_expm_van_loan_and_lyapunov_against_scipy() -> None:
    rng = np.random.default_rng(1)
    for scale in (0.01, 1.0, 30.0):
        a = scale * rng.standard_normal((9, 9))
        want = sl.expm(a)
        assert np.abs(expm(a) - want).max() <= 1e-11 * np.abs(want).max()
    a = -np.diag([0.5, 2.0, 9.0]) + 0.3 * rng.standard_normal((3, 3))
    b = rng.standard_normal((3, 2))
    phi, q = van_loan(a, b, 0.7)
    # Q_d = ∫₀ᵗ e^{Aτ} B Bᵀ e^{Aᵀτ} dτ by Simpson's rule on 2001 nodes (error ~1e-12 here)
    tau = np.linspace(0.0, 0.7, 2001)
    vals = np.array([sl.expm(a * s) @ b @ b.T @ sl.expm(a * s).T for s in tau])
    w = np.ones(tau.size)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    q_ref = np.tensordot(w, vals, axes=1) * (tau[1] - tau[0]) / 3.0
    np.testing.assert_allclose(phi, sl.expm(0.7 * a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-9)
    p = lyap_continuous(a, b @ b.T)
    np.testing.assert_allclose(p, sl.solve_continuous_lyapunov(a, -b @ b.T), rtol=0, atol=1e-12)


def test_steady_state_equals_the_discrete_lyapunov_solution(gpc) -> None:
    """P∞ (doubling, numpy; stored in float32) against scipy's solve_discrete_lyapunov of the
    same F and Q (float32 rounding: 1e-6 of the largest entry)."""
    system: list[np.ndarray] = []
    m = build_error_model(gpc, SensorNoiseModel(), 76.0, 0.05, system)
    f, qs = system[0], system[1:]
    for p, q in zip((m.P_g, m.P_n, m.P_m), qs, strict=True):
        ref = sl.solve_discrete_lyapunov(f, q)
        assert np.abs(ref - p).max() <= 1e-6 * np.abs(ref).max()
        assert np.all(np.linalg.eigvalsh(ref) > -1e-10 * np.abs(ref).max())  # P ⪰ 0
    for k in (1, 2, 3, 25, 77, 1000):  # F^k from the stored powers
        ref = np.linalg.matrix_power(f, k)
        assert np.abs(m.power(k) - ref).max() <= 1e-5 * max(1.0, np.abs(ref).max())


def test_dryden_lengths_and_shaping_match_mil_hdbk_1797() -> None:
    """The lengths and σ_u/σ_w as sitl's field (sitl/wind.py, MIL-F-8785C low altitude); the
    shaping's stationary output variances (σ_u/σ_w)², (σ_v/σ_w)², 1 (its C_s scaling)."""
    from sitl.wind import dryden_low_altitude

    for alt in (5.0, 76.0, 300.0, 800.0):
        d, ref = DrydenLengths.at(alt), dryden_low_altitude(alt, "moderate")
        assert d.L_u_m == pytest.approx(ref.L_u_m, rel=1e-12)
        assert d.L_w_m == pytest.approx(ref.L_w_m, rel=1e-12)
        assert d.ratio_uw == pytest.approx(ref.sigma_u_mps / ref.sigma_w_mps, rel=1e-12)
        a_s, b_s, c_s = gust_shaping(20.3, d)
        p = sl.solve_continuous_lyapunov(a_s, -b_s @ b_s.T)
        np.testing.assert_allclose(np.diag(c_s @ p @ c_s.T), [d.ratio_uw**2, d.ratio_uw**2, 1.0], rtol=1e-10)


def test_sensor_noise_defaults_are_sitls() -> None:
    """onboard cannot import sitl: the same numbers, held equal here."""
    from sitl.sensors import SensorNoise

    s, n = SensorNoise(), SensorNoiseModel()
    assert (n.position_m, n.attitude_rad, n.rate_radps, n.airspeed_mps) == (
        s.position_m, s.attitude_rad, s.gyro_radps, s.airspeed_mps)  # fmt: skip


def _exact_tracker(gain, sw2: float) -> tuple[ErrorCovariance, UncertaintyConfig]:
    cfg = UncertaintyConfig(transient_inflation_h=1.0, transient_inflation_v=1.0, floor_h_mps=0.0,
                            floor_h_per_turb=0.0, floor_v_mps=0.0, floor_v_per_turb=0.0, update_every_steps=1,
                            converged_sigma_h_mps=None)  # fmt: skip
    tr = ErrorCovariance(gain, cfg)
    tr.start_segment(10.0, math.cos(0.4), math.sin(0.4), 76.0, RB_VAR, sw2)
    return tr, cfg


def test_closed_form_equals_the_recursion_and_a_monte_carlo(nominal) -> None:
    """Σ_k = R H [P∞ + F^k (P_s − P∞) F^kᵀ] Hᵀ Rᵀ against (a) the recursion P ← F P Fᵀ + Q
    (algebra: equal to rounding) and (b) a Monte Carlo of the same linear system,
    z ← F z + w, w ~ N(0, Q), z₀ ~ N(0, P_s): 4000 draws, a variance's relative standard
    error √(2/4000) = 2.2 %; the check is 5 of them (11 %)."""
    sw2, q_m = 1.54**2, UncertaintyConfig().mean_wind_walk_m2ps3
    tr, _ = _exact_tracker(nominal, sw2)
    m = model_for(nominal, tr.cfg, 76.0)
    q = m.steady(sw2, q_m) - m.F @ m.steady(sw2, q_m) @ m.F.T
    p = tr.current()
    r = np.array([[math.cos(0.4), -math.sin(0.4), 0], [math.sin(0.4), math.cos(0.4), 0], [0, 0, 1.0]])
    rng = np.random.default_rng(7)
    n_mc = 4000
    qe, qv = np.linalg.eigh(q)  # Q is singular (noise enters through few directions): its square root
    lq = qv * np.sqrt(np.clip(qe, 0.0, None))
    ev, evec = np.linalg.eigh(p)
    z = (evec * np.sqrt(np.clip(ev, 0, None))) @ rng.standard_normal((p.shape[0], n_mc))
    for k in range(1, 401):
        sig = tr.step(10.0 + 0.02 * k, sw2)
        assert sig is not None
        p = m.F @ p @ m.F.T + q
        z = m.F @ z + lq @ rng.standard_normal(z.shape)
        if k in (1, 10, 50, 150, 400):
            ref = r @ m.h @ p @ m.h.T @ r.T
            np.testing.assert_allclose(sig, ref, rtol=1e-5, atol=1e-7)  # float32 pieces
            e = r @ m.h @ z
            mc = np.var(e, axis=1)
            assert np.all(np.abs(mc / np.diag(ref) - 1.0) < 5 * math.sqrt(2.0 / n_mc)), (k, mc, np.diag(ref))


def test_held_value_is_conservative(gpc) -> None:
    """Updated every N steps and held: never below the exact value (the transient decays)."""
    sw2 = 1.0
    exact, cfg = _exact_tracker(gpc, sw2)
    held = ErrorCovariance(gpc, replace(cfg, update_every_steps=25))
    held.start_segment(10.0, math.cos(0.4), math.sin(0.4), 76.0, RB_VAR, sw2)
    for k in range(1, 600):
        a, b = exact.step(10.0 + 0.02 * k, sw2), held.step(10.0 + 0.02 * k, sw2)
        assert a is not None and b is not None
        assert np.all(np.diag(b) >= np.diag(a) * (1 - 1e-12))


def test_prior_start_is_the_stated_prior_and_a_gap_grows_the_wind_part(gpc) -> None:
    """At the first step the wind σ is at least the 10 m/s prior (less one step's decay); a new
    segment after a 20 s gap has a larger wind σ than the last step before it."""
    cfg = UncertaintyConfig(
        transient_inflation_h=1.0, transient_inflation_v=1.0, converged_sigma_h_mps=None, update_every_steps=1
    )
    tr = ErrorCovariance(gpc, cfg)
    tr.start_segment(10.0, 1.0, 0.0, 76.0, RB_VAR, 1.0)
    s0 = tr.step(10.0, 1.0)
    assert s0 is not None and np.all(np.sqrt(np.diag(s0)) > 9.0)
    last = s0
    for k in range(1, 3000):
        s = tr.step(10.0 + 0.02 * k, 1.0)
        assert s is not None
        last = s
    assert math.sqrt(last[0, 0]) < 0.5
    tr.start_segment(10.0 + 0.02 * 3000 + 20.0, 0.0, 1.0, 76.0, RB_VAR, 1.0)
    after = tr.step(10.0 + 0.02 * 3000 + 20.0, 1.0)
    assert after is not None and np.trace(after) > np.trace(last)


def test_turbulence_estimate_of_a_first_order_gust() -> None:
    """Airspeed = V + u_g + noise with u_g a first-order (Dryden u) process of σ_u and time
    constant τ_u = L_u / V (exact discretisation). With no autopilot correction (c = 1) the
    estimate reads σ_w = σ_u / (σ_u/σ_w): the high-pass fraction τ_h/(τ_u + τ_h) is the closed
    form for a first-order process through a first-order high-pass. The mean estimate over
    4000 s (after 200 s): the variance of a process with correlation time ~6 s measured over
    4000 s has a relative standard error of √(2·6/4000) ≈ 5.5 %, 2.7 % in σ; the check is 10 %."""
    v, dt, alt = 20.0, 0.02, 76.0
    d = DrydenLengths.at(alt)
    tau_u = d.L_u_m / v
    cfg = TurbulenceConfig(gain_correction=1.0, autopilot_var_m2ps2=0.0)
    est = TurbulenceEstimator(cfg, dt, v, alt, 0.2)
    rng = np.random.default_rng(3)
    sigma_w = 1.5
    su = sigma_w * d.ratio_uw
    a = math.exp(-dt / tau_u)
    u = 0.0
    out = []
    for _ in range(200_000):
        u = a * u + su * math.sqrt(1 - a * a) * rng.standard_normal()
        out.append(est.update(v + u + 0.2 * rng.standard_normal()))
    got = math.sqrt(float(np.mean(out[10_000:])))
    assert got == pytest.approx(sigma_w, rel=0.10)
    assert est.update(None) == out[-1]  # no airspeed: held
