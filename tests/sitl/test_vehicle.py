"""Truth vehicle: the fast scalar model equals the shared one; trim holds; doublet ~ linear model."""

from __future__ import annotations

import numpy as np
import pytest

from offline_synth.airframe import load_airframe
from offline_synth.dynamics import ModelConstants, derivatives
from offline_synth.trim import trim
from sitl.vehicle import ActuatorConfig, FastConstants, Vehicle, derivatives_fast


@pytest.fixture(scope="module")
def af():  # type: ignore[no-untyped-def]
    return load_airframe()


def test_fast_derivatives_equal_shared_model(af) -> None:  # type: ignore[no-untyped-def]
    """Expected: offline_synth.dynamics.derivatives (Eq. 13 with -R_BI w_dot) on 200 random
    states, inputs, winds, wind rates and Table 5 draws; agreement to 1e-12 (round-off)."""
    rng = np.random.default_rng(7)
    mc = ModelConstants.from_airframe(af)
    fc = FastConstants.from_model(mc)
    for _ in range(200):
        x = np.concatenate([
            rng.normal(0, 100, 3), rng.uniform(-0.8, 0.8, 3) * [1, 0.6, 4],
            [rng.uniform(12, 30)], rng.normal(0, 2, 2), rng.normal(0, 0.5, 3),
        ])  # fmt: skip
        u = np.array([rng.uniform(0, 1), *rng.uniform(-0.35, 0.35, 3)])
        w, wd = rng.normal(0, 5, 3), rng.normal(0, 3, 3)
        th = af.sample_theta(rng)
        rho = rng.uniform(1.0, 1.3)
        ref = derivatives(x, u, w, th, rho, mc, wdot_ned=wd)
        got = np.array(derivatives_fast(list(x), list(u), list(w), list(wd), list(th), rho, fc))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_trimmed_open_loop_still_air_holds_60s(af) -> None:  # type: ignore[no-untyped-def]
    """Trim inputs held, nominal theta, no wind: an equilibrium of Eq. (13) (trim residual
    ~1e-15), so RK4 must keep airspeed and altitude to integration round-off for 60 s."""
    tr = trim(af)
    x0 = tr.x.copy()
    x0[2] = -76.0
    veh = Vehicle(af, af.theta_mean, x0, tr.u)
    zero = (0.0, 0.0, 0.0)
    for _ in range(int(60 / 0.005)):
        veh.step(tr.u, zero, zero, 0.005)
    assert abs(veh.airspeed_mps - tr.airspeed_mps) < 1e-6
    assert abs(-veh.x[2] - 76.0) < 1e-4
    assert abs(veh.x[0] - 60 * tr.airspeed_mps) < 1e-3  # flew north at V for 60 s


def test_elevator_doublet_matches_linear_model(af) -> None:  # type: ignore[no-untyped-def]
    """Autopilot off, +-0.005 rad elevator doublet (1 s each way) from trim, no actuator lag.
    Expected: the linear model A, B of offline_synth.linearize (Eq. 16-17, complex-step
    Jacobians at trim) integrated with the same RK4 and input; at this amplitude the nonlinear
    response of u_r, w_r, q and theta agrees within 5 % of its peak over 6 s."""
    from offline_synth.linearize import linearize

    tr = trim(af)
    lin = linearize(af, tr)
    A, B = lin.A, lin.B
    act = ActuatorConfig(throttle_tau_s=0.0, surface_tau_s=0.0)
    veh = Vehicle(af, af.theta_mean, tr.x, tr.u, actuators=act)
    dt, n = 0.005, int(6.0 / 0.005)
    amp = 0.005

    def du(t: float) -> np.ndarray:
        d = np.zeros(4)
        d[2] = amp if 0.5 <= t < 1.5 else (-amp if 1.5 <= t < 2.5 else 0.0)
        return d

    def f_lin(dx: np.ndarray, d: np.ndarray) -> np.ndarray:
        return A @ dx + B @ d

    dx = np.zeros(12)
    zero = (0.0, 0.0, 0.0)
    nl, li = [], []
    for k in range(n):
        d = du(k * dt)
        veh.step(tr.u + d, zero, zero, dt)
        k1 = f_lin(dx, d)
        k2 = f_lin(dx + 0.5 * dt * k1, d)
        k3 = f_lin(dx + 0.5 * dt * k2, d)
        k4 = f_lin(dx + dt * k3, d)
        dx = dx + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        nl.append(np.array(veh.x) - tr.x)
        li.append(dx.copy())
    nl_a, li_a = np.array(nl), np.array(li)
    for i in (4, 6, 8, 10):  # theta, u_r, w_r, q
        peak = np.max(np.abs(li_a[:, i]))
        assert peak > 0
        assert np.max(np.abs(nl_a[:, i] - li_a[:, i])) < 0.05 * peak, i
