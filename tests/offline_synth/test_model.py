"""Issue #2: the MTD model, trim, linearization and the uncertainty map (Table 3)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, load_airframe
from offline_synth.dynamics import ModelConstants, R_ned_from_body, derivatives
from offline_synth.linearize import complex_step_jacobian, linearize
from offline_synth.report import TABLE3
from offline_synth.trim import trim


@pytest.fixture(scope="module")
def af():
    return load_airframe()


@pytest.fixture(scope="module")
def lin(af):
    return linearize(af)


def test_trim_residual_below_1e9(af):
    # Source: definition of an equilibrium -- f(x_e, u_e) equals the steady kinematics.
    tr = trim(af)
    assert tr.residual_norm <= 1e-9
    assert 0.0 < tr.u[0] < 1.0 and abs(tr.u[2]) < af.actuators.surface_max_rad
    # Closed form, level wings-level trim (pitch = alpha, q = 0): the body-x force balance
    # T + qbar S C_X(alpha, de) - m g sin(alpha) = 0 with C_X of Eq. (11a), Table 5's means.
    th = dict(zip(COEFFICIENT_NAMES, af.theta_mean, strict=True))
    a, de = tr.alpha_rad, tr.u[2]
    c_x = th["CX0"] + th["CXa"] * a + th["CXa2"] * a**2 + th["CXde"] * de
    qbar_s = 0.5 * tr.rho_kg_m3 * tr.airspeed_mps**2 * af.area_m2
    balance = af.mass_kg * af.trim.gravity_mps2 * np.sin(a) - qbar_s * c_x
    assert tr.thrust_N == pytest.approx(balance, rel=1e-6)
    # C_X0 > 0 makes the axial force forward at trim, so the thrust is negative (a windmilling
    # propeller): about -1.1 N, the calibration target of offline_synth/data/mtd.toml [propulsion].
    assert -1.3 < tr.thrust_N < -0.9


def test_trim_calibration_of_propeller(af):
    # Source: airframe file calibration target dT/du_r = -0.77 N/(m/s) (issue #2 facts).
    tr = trim(af)
    assert tr.dthrust_du_r == pytest.approx(-0.77, rel=0.01)


def test_rotation_is_orthonormal_and_matches_eq5():
    # Source: Eq. (5) composed from elementary rotations.
    phi, th, psi = 0.3, -0.2, 1.1

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    R = R_ned_from_body(phi, th, psi)
    np.testing.assert_allclose(R, rz(psi) @ ry(th) @ rx(phi), atol=1e-15)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)


def _central_fd(fun, z0, h):
    cols = []
    for j in range(z0.size):
        dz = np.zeros_like(z0)
        dz[j] = h
        cols.append((fun(z0 + dz) - fun(z0 - dz)) / (2 * h))
    return np.stack(cols, axis=1)


def test_jacobians_match_central_finite_differences(af, lin):
    # Source: central finite differences of f (truncation O(h^2) ~ 1e-8 relative at h = 1e-5).
    mc = ModelConstants.from_airframe(af)
    tr = lin.trim
    th, rho, w0 = af.theta_mean, tr.rho_kg_m3, np.zeros(3)
    A_fd = _central_fd(lambda x: derivatives(x, tr.u, w0, th, rho, mc), tr.x, 1e-5)
    B_fd = _central_fd(lambda u: derivatives(tr.x, u, w0, th, rho, mc), tr.u, 1e-6)
    P_fd = _central_fd(lambda w: derivatives(tr.x, tr.u, w, th, rho, mc), w0, 1e-5)
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.Pi, P_fd, rtol=1e-6, atol=1e-7)
    # Eq. (13a): the wind enters only the position kinematics, Pi = [I; 0].
    np.testing.assert_allclose(lin.Pi, np.vstack([np.eye(3), np.zeros((9, 3))]), atol=1e-12)


def test_sensitivities_match_finite_differences_in_theta(af, lin):
    # Source: central differences of the complex-step A with respect to each theta_i.
    mc = ModelConstants.from_airframe(af)
    tr = lin.trim
    for i in (0, 4, 9, 13, 17, 20):  # a spread of coefficients over every axis
        h = 1e-3 * max(abs(af.theta_mean[i]), 1e-2)
        tp, tm = af.theta_mean.copy(), af.theta_mean.copy()
        tp[i] += h
        tm[i] -= h
        Ap = complex_step_jacobian(
            lambda x, t=tp: derivatives(x, tr.u, np.zeros(3), t, 1.225, mc), tr.x
        )
        Am = complex_step_jacobian(
            lambda x, t=tm: derivatives(x, tr.u, np.zeros(3), t, 1.225, mc), tr.x
        )
        np.testing.assert_allclose(lin.dA[i], (Ap - Am) / (2 * h), rtol=1e-6, atol=1e-9)


def test_sigma_formula_against_monte_carlo(af, lin):
    # Source: Monte Carlo over theta ~ N(mu, sigma^2) of Table 5, 20 000 draws; each draw's A is
    # the complex-step Jacobian at the same (mean) trim. Checks Eq. (25)-(26) within 3 %.
    mc = ModelConstants.from_airframe(af)
    tr = lin.trim
    rng = np.random.default_rng(20260)
    n = 20_000
    cols = range(6, 12)  # only the dynamic columns carry uncertainty in this model
    samples = np.empty((n, 12, 6))
    for k in range(n):
        th = af.sample_theta(rng)
        for jj, j in enumerate(cols):
            x = tr.x.astype(complex)
            x[j] += 1e-30j
            samples[k, :, jj] = np.imag(derivatives(x, tr.u, np.zeros(3), th, 1.225, mc)) / 1e-30
    mc_std = samples.std(axis=0, ddof=1)
    mc_mean = samples.mean(axis=0)
    # Mean: A is affine in theta (Eq. (22)), so E[A(theta)] = A(mu) exactly and the Monte
    # Carlo mean is A(mu) plus noise of standard error se = sigma_MC / sqrt(n). The bound is
    # Z_BOUND = 4 standard errors because 14 entries are tested at once: at 3 SE a correct
    # model would fail one of them with probability 1 - (1 - erfc(3/sqrt 2))^14 = 3.7 %, at
    # 4 SE with 0.09 % (asserted below, so the bound and its justification cannot drift apart).
    z_bound = 4.0
    assert 1 - (1 - math.erfc(z_bound / math.sqrt(2))) ** len(TABLE3) < 1e-3
    # Sigma: the entries are linear in Gaussian theta, hence Gaussian; the sample standard
    # deviation's relative standard error is 1/sqrt(2(n-1)) = 0.5 %, so 3 % is 6 of them.
    for (row, col), _ in TABLE3.items():
        jj = col - 7
        assert lin.A_std[row - 1, col - 1] == pytest.approx(mc_std[row - 1, jj], rel=0.03)
        se = mc_std[row - 1, jj] / np.sqrt(n)
        assert abs(lin.A[row - 1, col - 1] - mc_mean[row - 1, jj]) < z_bound * se + 1e-12


@pytest.mark.parametrize(("row", "col"), sorted(TABLE3))
def test_table3_reproduced(lin, row, col):
    # Source: the paper's Table 3. Tolerances from issue #2: mean within 3 % (or 0.01 absolute
    # where |mean| < 0.3), sigma within 10 % (A(9,7)'s sigma comes out ~ -8 %: see airframe file).
    ref_mean, ref_std = TABLE3[(row, col)]
    mean, std = lin.A[row - 1, col - 1], lin.A_std[row - 1, col - 1]
    if abs(ref_mean) < 0.3:
        assert abs(mean - ref_mean) <= 0.01
    else:
        assert mean == pytest.approx(ref_mean, rel=0.03)
    assert std == pytest.approx(ref_std, rel=0.10)


def test_model_is_affine_in_theta(af, lin):
    # Source: Eq. (22) -- f is linear in the coefficients, so A(theta) = A(mu) + sum dA_i dtheta_i
    # holds exactly for any theta, not only to first order.
    mc = ModelConstants.from_airframe(af)
    tr = lin.trim
    th = af.sample_theta(np.random.default_rng(7)) * 3.0
    A_direct = complex_step_jacobian(
        lambda x: derivatives(x, tr.u, np.zeros(3), th, 1.225, mc), tr.x
    )
    np.testing.assert_allclose(lin.A_at(th), A_direct, rtol=1e-10, atol=1e-10)


def test_wind_rate_term(af, lin):
    # Source: v_r = v - R_BI w (body-axis air-relative velocity), so d v_r/dt gains the term
    # -R_BI w_dot: the air-relative velocity changes when the wind does, not only through
    # the forces; only the v_r rows (7-9) of f change.
    mc = ModelConstants.from_airframe(af)
    tr = lin.trim
    x = tr.x.copy()
    x[3], x[5] = 0.2, 0.7
    wdot = np.array([0.3, -0.1, 0.05])
    base = derivatives(x, tr.u, np.zeros(3), af.theta_mean, 1.225, mc)
    full = derivatives(x, tr.u, np.zeros(3), af.theta_mean, 1.225, mc, wdot_ned=wdot)
    np.testing.assert_allclose(full[6:9] - base[6:9], -R_ned_from_body(0.2, x[4], 0.7).T @ wdot)
    np.testing.assert_array_equal(
        full[[0, 1, 2, 3, 4, 5, 9, 10, 11]], base[[0, 1, 2, 3, 4, 5, 9, 10, 11]]
    )


def test_actuator_mapping_round_trip(af):
    # Source: the airframe file's AERT mapping (1500 us = 0 rad, +-500 us = +-0.35 rad).
    amap = af.actuators
    pwm = amap.inputs_to_pwm([0.25, 0.1, -0.2, 0.35])
    assert pwm[3] == pwm[4] == pytest.approx(1250.0)
    assert pwm[1] == pytest.approx(1500 - 0.2 / 0.35 * 500)
    np.testing.assert_allclose(amap.pwm_to_inputs(pwm), [0.25, 0.1, -0.2, 0.35], atol=1e-12)


def test_coefficient_order_is_table5(af):
    # Source: Table 5 row order.
    assert [c.name for c in af.coefficients] == list(COEFFICIENT_NAMES)
    assert af.theta_mean[0] == 0.009 and af.theta_std[13] == 0.547


def test_linearize_cli_json_lists_all_table3_entries():
    # Source: issue #2 acceptance -- the JSON report holds all 14 Table 3 entries.
    out = subprocess.run(
        [sys.executable, "-m", "offline_synth", "linearize", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(out.stdout)
    got = {(e["row"], e["col"]) for e in data["entries"]}
    assert set(TABLE3) <= got
    assert data["trim"]["residual_norm"] <= 1e-9
    assert {"row", "col", "mean", "std", "cv"} <= set(data["entries"][0])
