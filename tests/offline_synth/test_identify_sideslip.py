"""The side-force fit with a kinematic sideslip (offline_synth.identify.sideslip, issue #16).

Expected values and their sources:
- a level circle flown in a constant wind with a constant sideslip: the wind and the sideslip
  are given back exactly (closed form: the wind equation is exact there, to rounding);
- a 3-2-1-1 added to a slowly varying feedback command: its steps are the 3-2-1-1 (closed form);
- the MTD's own nonlinear model flown open loop in still air (test_identify._model_flight): the
  kinematic sideslip is the true one, so the side-force fit gives back the airframe's CYb
  (Table 5's mean) within 2 % (the finite Fourier transforms' Euler sums: the budget of
  test_identify's moment test) and a zero wind (to rounding);
- a linear lateral model in a Gauss-Markov gust with a yaw damper (the gust is in beta_k and,
  through the damper, in r and dr), 12 realizations of a seeded Generator (Monte Carlo): LIML
  with the step instruments is unbiased (mean relative error within 3.5 %, 3 standard errors of
  the 4 % spread measured) and its sigma honest (RMS of (estimate - truth) / sigma within a
  factor 2 of 1: the issue's criterion). This toy gust barely biases least squares (-1 %); the
  sitl flights' gust does (-34 % to +42 % by band, module docstring), which is why LIML is used.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, load_airframe
from offline_synth.identify.equations import ServoModel
from offline_synth.identify.flight_log import FlightLog
from offline_synth.identify.maneuvers import Window
from offline_synth.identify.run import IdentifyConfig, _side_result, _with_windows
from offline_synth.identify.sideslip import (
    PARAMS,
    SideslipResult,
    estimate_wind,
    excitation_steps,
    identify_sideslip,
    kinematic_flow_angles,
)
from tests.offline_synth.test_identify import _3211, _model_flight


def _log(t: np.ndarray, psi: np.ndarray, vel: np.ndarray, V: np.ndarray, **kw: np.ndarray) -> FlightLog:
    n = len(t)
    euler = np.stack([np.zeros(n), np.zeros(n), psi], axis=1)
    return FlightLog(
        "synthetic",
        t,
        euler,
        kw.get("rates", np.zeros((n, 3))),
        vel,
        V,
        kw.get("inputs", np.zeros((n, 4))),
        "synthetic",
        kw.get("accel"),
        0.005,
    )


def test_wind_and_sideslip_of_a_circle_in_a_constant_wind() -> None:
    t = 0.005 * np.arange(24001)  # 120 s: two turns of a level circle
    V, beta, w = 20.0, math.radians(3.0), np.array([3.0, -2.0, 0.0])
    psi = 2 * np.pi * t / 60.0
    chi = psi + beta  # the air-relative velocity's heading
    vel = np.stack([V * np.cos(chi), V * np.sin(chi), np.zeros_like(t)], axis=1) + w
    log = _log(t, psi, vel, np.full_like(t, V))
    we = estimate_wind(log)
    assert we.wind_ned_mps == pytest.approx(w, abs=1e-9)
    assert we.residual_rms_mps < 1e-9
    assert np.all(np.abs(kinematic_flow_angles(log, we.wind_ned_mps)[1] - beta) < 1e-9)


def test_excitation_steps_are_the_3211_under_feedback() -> None:
    t = np.asarray(0.005 * np.arange(4000), dtype=np.float64)
    exc = _3211(t, 5.0, 0.5, math.radians(4.0))
    feedback = math.radians(2.0) * np.sin(2 * np.pi * 0.5 * t)  # 0.03 deg per 5 ms sample at most
    steps = excitation_steps(exc + feedback, t, 0.005)
    assert steps == pytest.approx(exc, abs=math.radians(0.05))


def test_model_flight_gives_back_its_cyb() -> None:
    af = load_airframe(None)
    [(log, windows)] = _with_windows([_model_flight()], IdentifyConfig())
    truth = {c.name: c.mean for c in af.coefficients}["CYb"]
    for method in ("liml", "ols"):  # still air: no gust, so least squares holds too
        res = identify_sideslip([(log, windows)], af, ServoModel(0.0, 0.005), method=method)
        assert res.CYb == pytest.approx(truth, rel=0.02), method
        assert np.all(np.abs(res.winds[0].wind_ned_mps) < 1e-9)
        assert res.n_windows == 5  # the aileron and rudder 3-2-1-1s


def _gusty_lateral_flight(rng: np.random.Generator, cyb: float) -> tuple[FlightLog, list[Window]]:
    """Yaw and sideslip of a linear airframe in a lateral gust g (Gauss-Markov, 12 s, 3 deg RMS of
    beta), the rudder 3-2-1-1s added to a yaw damper dr = e - 0.5 r, on a 10 m/s wind-free circle:
    beta = beta_k - g, r' = 4 beta - 1.5 r - 3 dr, beta_k' = f_y / V - r,
    f_y = qbar S / m (CYb beta + CYr r^ + CYdr dr)."""
    af = load_airframe(None)
    dt, n, V = 0.005, 24000, 20.0
    t = dt * np.arange(n)
    qsm = 0.5 * af.trim.rho_kg_m3 * V**2 * af.area_m2 / af.mass_kg
    cyr, cydr = 0.23, 0.136
    exc = np.sum([_3211(t, t0, 0.5, math.radians(4.0)) for t0 in np.arange(2.0, 120.0, 10.0)], axis=0)
    a, s = math.exp(-dt / 12.0), math.radians(3.0)
    g = np.empty(n)
    g[0] = s * rng.standard_normal()
    for k in range(n - 1):
        g[k + 1] = a * g[k] + s * math.sqrt(1 - a * a) * rng.standard_normal()
    r, bk = np.zeros(n), np.zeros(n)
    dr, fy = np.zeros(n), np.zeros(n)
    for k in range(n):
        dr[k] = exc[k] - 0.5 * r[k]
        beta = bk[k] - g[k]
        fy[k] = qsm * (cyb * beta + cyr * r[k] * af.span_m / (2 * V) + cydr * dr[k])
        if k + 1 < n:
            r[k + 1] = r[k] + dt * (4.0 * beta - 1.5 * r[k] - 3.0 * dr[k])
            bk[k + 1] = bk[k] + dt * (fy[k] / V - r[k])
    chi = 2 * np.pi * t / 60.0 + np.cumsum(r) * dt
    psi = chi - bk
    vel = np.stack([V * np.cos(chi), V * np.sin(chi), np.zeros(n)], axis=1)
    rates = np.stack([np.zeros(n), np.zeros(n), r], axis=1)
    inputs = np.stack([np.zeros(n), np.zeros(n), np.zeros(n), dr], axis=1)
    accel = np.stack([np.zeros(n), fy, np.zeros(n)], axis=1)
    log = _log(t, psi, vel, np.full(n, V), rates=rates, inputs=inputs, accel=accel)
    windows = [Window("rudder", int((t0 - 1.0) / dt), int((t0 + 8.0) / dt), t0 - 1.0, t0 + 8.0, 0.07)
               for t0 in np.arange(2.0, 120.0, 10.0)]  # fmt: skip
    return log, windows


def test_liml_in_a_gust_with_feedback_is_unbiased_with_an_honest_sigma() -> None:
    af = load_airframe(None)
    cyb = -0.41
    rng = np.random.default_rng(16)
    rel, z = [], []
    for _ in range(12):
        log, windows = _gusty_lateral_flight(rng, cyb)
        res = identify_sideslip([(log, windows)], af, ServoModel(), method="liml")
        rel.append(res.CYb / cyb - 1.0)
        z.append((res.CYb - cyb) / res.CYb_sigma)
    assert abs(float(np.mean(rel))) < 0.035
    assert 0.5 < math.sqrt(float(np.mean(np.square(z)))) < 2.0


def test_a_side_force_fit_that_does_not_hold_identifies_nothing() -> None:
    """run._side_result's guard (its thresholds: SIDE_MIN_R_SQUARED for the side force, whose R^2
    was 0.29-0.90 on 40 sitl flights and -0.11 in JSBSim's rotational turbulence; MIN_R_SQUARED
    for the roll equation): a fit below either keeps the base's CYb and says why."""
    af = load_airframe(None)
    base_cyb = af.coefficients[COEFFICIENT_NAMES.index("CYb")].mean

    def fit(r2: float) -> SideslipResult:
        return SideslipResult(-0.3, 0.01, 0.01, 0.0, PARAMS, np.zeros(len(PARAMS)), np.eye(len(PARAMS)),
                              r2, 1.0, (), 4, 50, "liml")  # fmt: skip

    ok = _side_result(fit(0.5), af, 0.99)
    assert ok.identified and ok.estimate == -0.3
    bad = _side_result(fit(-0.11), af, 0.99)
    assert not bad.identified and bad.estimate == base_cyb and "side force R^2 -0.11" in bad.reason
    assert bad.fitted == -0.3  # the flight's value is still reported
    assert not _side_result(fit(0.5), af, 0.47).identified
