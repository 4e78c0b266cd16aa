"""Issue #15 item 1: the wider airframe schema (docs/airframe-schema.md) in the model, trim,
linearization, gPC and synthesis.

Sources: the definitions in docs/airframe-schema.md (each coefficient's term; the propulsion
equations), central finite differences of the nonlinear model (truncation O(h^2), bounds
stated per test), closed forms (r x F, the power balance, bilinear interpolation), and
numpy.roots for the electric motor's operating point.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, TABLE5_NAMES, load_airframe, parse_airframe
from offline_synth.dynamics import (
    IDX,
    ModelConstants,
    _rpm,
    derivatives,
    forces_moments,
    propulsion_force_moment,
    thrust_torque,
)
from offline_synth.errors import AirframeError
from offline_synth.linearize import complex_step_jacobian, linearize
from offline_synth.synth import SynthConfig, synthesize_gain
from offline_synth.trim import trim
from offline_synth.uncertainty import params_model
from onboard.gain_file import read_gain_file, write_gain_file
from sitl.vehicle import ActuatorConfig, FastConstants, Vehicle, derivatives_fast, specific_force_body
from tests.offline_synth import airframes as AF


def _af(text: str, name: str = "test"):  # type: ignore[no-untyped-def]
    return parse_airframe(text, name, "0" * 64)


@pytest.fixture(scope="module")
def mtd():  # type: ignore[no-untyped-def]
    return load_airframe()


@pytest.fixture(scope="module")
def wide():  # type: ignore[no-untyped-def]
    """Every schema-2 coefficient nonzero, a propeller with torque on an offset, tilted line."""
    return _af(AF.schema2(coefficients=AF.WIDE_COEFFICIENTS, propulsion=AF.PROPELLER), "wide")


# ---------------------------------------------------------------- each term as its definition


def _state(V: float, alpha: float, beta: float, p: float, q: float, r: float) -> np.ndarray:
    x = np.zeros(12)
    x[6:9] = V * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta),
                           math.sin(alpha) * math.cos(beta)])  # fmt: skip
    x[9:12] = p, q, r
    return x


V0, A0, B0, P0, Q0, R0 = 19.0, 0.07, -0.05, 0.3, -0.2, 0.25
U0 = np.array([0.6, 0.04, -0.03, 0.05])


def _coeffs(theta: np.ndarray, mc: ModelConstants, V: float = V0, alpha: float = A0,
            beta: float = B0, p: float = P0, q: float = Q0, r: float = R0,
            u: np.ndarray = U0) -> dict[str, float]:  # fmt: skip
    """Body-axis force/moment coefficients of forces_moments (no thrust), and C_L, C_D rotated
    back into stability axes: C_L = C_X sin a - C_Z cos a, C_D = -C_X cos a - C_Z sin a."""
    f, m = forces_moments(_state(V, alpha, beta, p, q, r), u, theta, 1.2, mc, thrust=False)
    qs = 0.5 * 1.2 * V * V * mc.area_m2
    cx, cy, cz = f / qs
    cl, cm, cn = m[0] / (qs * mc.span_m), m[1] / (qs * mc.chord_m), m[2] / (qs * mc.span_m)
    sa, ca = math.sin(alpha), math.cos(alpha)
    return {"X": cx, "Y": cy, "Z": cz, "l": cl, "m": cm, "n": cn,
            "L": cx * sa - cz * ca, "D": -cx * ca - cz * sa}  # fmt: skip


# coefficient -> (output coefficient, variable, d output / d variable per unit coefficient)
# variables: None (the value itself), alpha, beta, phat, qhat, rhat, da, de, dr
TERMS: dict[str, tuple[str, str | None, object]] = {
    "CX0": ("X", None, 1.0), "CXa": ("X", "alpha", 1.0), "CXa2": ("X", "alpha", 2 * A0),
    "CXde": ("X", "de", 1.0), "CXq": ("X", "qhat", 1.0),
    "CZ0": ("Z", None, 1.0), "CZa": ("Z", "alpha", 1.0), "CZq": ("Z", "qhat", 1.0),
    "CZde": ("Z", "de", 1.0),
    "CL0": ("L", None, 1.0), "CLa": ("L", "alpha", 1.0), "CLq": ("L", "qhat", 1.0),
    "CLde": ("L", "de", 1.0),
    "CD0": ("D", None, 1.0), "CDa": ("D", "alpha", 1.0), "CDa2": ("D", "alpha", 2 * A0),
    "CDq": ("D", "qhat", 1.0), "CDde": ("D", "de", 1.0), "CDb2": ("D", "beta", 2 * B0),
    "Cm0": ("m", None, 1.0), "Cma": ("m", "alpha", 1.0), "Cmq": ("m", "qhat", 1.0),
    "Cmde": ("m", "de", 1.0),
    "CY0": ("Y", None, 1.0), "CYb": ("Y", "beta", 1.0), "CYp": ("Y", "phat", 1.0),
    "CYr": ("Y", "rhat", 1.0), "CYda": ("Y", "da", 1.0), "CYdr": ("Y", "dr", 1.0),
    "Cl0": ("l", None, 1.0), "Clb": ("l", "beta", 1.0), "Clp": ("l", "phat", 1.0),
    "Clr": ("l", "rhat", 1.0), "Clda": ("l", "da", 1.0), "Cldr": ("l", "dr", 1.0),
    "Cn0": ("n", None, 1.0), "Cnb": ("n", "beta", 1.0), "Cnp": ("n", "phat", 1.0),
    "Cnr": ("n", "rhat", 1.0), "Cnda": ("n", "da", 1.0), "Cndr": ("n", "dr", 1.0),
}  # fmt: skip


def test_every_coefficient_has_a_term_test() -> None:
    assert set(TERMS) | {"Cmad"} == set(COEFFICIENT_NAMES)


@pytest.mark.parametrize("name", sorted(TERMS))
def test_each_coefficient_enters_as_its_definition(mtd, name: str) -> None:  # type: ignore[no-untyped-def]
    """d C_out / d variable = the coefficient (e.g. dC_m/d de = C_m_de), by central finite
    differences of forces_moments with the other coefficients at random nonzero values (every
    term present, so no term leaks into another's output); h = 1e-6, the terms are at most
    quadratic so the bound 1e-7 is round-off. Constants: C_out itself with only that term."""
    mc = ModelConstants.from_airframe(mtd)
    rng = np.random.default_rng(sum(map(ord, name)))
    out, var, slope = TERMS[name]
    theta = np.zeros(len(COEFFICIENT_NAMES))
    if var is None:
        theta[IDX[name]] = 0.37
        assert _coeffs(theta, mc)[out] == pytest.approx(0.37, rel=1e-12)
        return
    theta = rng.uniform(-0.5, 0.5, len(COEFFICIENT_NAMES))
    theta[IDX["Cmad"]] = 0.0  # alpha_dot is the dynamics' (tested below), not forces_moments'
    h = 1e-6
    b, c = mc.span_m, mc.chord_m

    def at(th: np.ndarray, d: float) -> float:
        kw: dict[str, object] = {}
        u = U0.copy()
        if var == "alpha":
            kw["alpha"] = A0 + d
        elif var == "beta":
            kw["beta"] = B0 + d
        elif var == "phat":
            kw["p"] = P0 + d * 2 * V0 / b
        elif var == "qhat":
            kw["q"] = Q0 + d * 2 * V0 / c
        elif var == "rhat":
            kw["r"] = R0 + d * 2 * V0 / b
        else:
            u[{"da": 1, "de": 2, "dr": 3}[var]] += d
        return _coeffs(th, mc, u=u, **kw)[out]  # type: ignore[arg-type]

    def slope_of(th: np.ndarray) -> float:
        return (at(th, h) - at(th, -h)) / (2 * h)

    others = theta.copy()
    others[IDX[name]] = 0.0  # the same output's other terms in the same variable, taken off
    expect = theta[IDX[name]] * float(slope)  # type: ignore[arg-type]
    assert slope_of(theta) - slope_of(others) == pytest.approx(expect, rel=1e-7, abs=1e-9)
    if name in ("Cmde", "Clda", "Cndr", "Cldr", "Cnp", "Clr"):  # alone in its variable: literally
        assert slope_of(theta) == pytest.approx(expect, rel=1e-7, abs=1e-9)  # dC_m/d de = C_m_de


def test_forces_are_linear_in_theta(mtd) -> None:  # type: ignore[no-untyped-def]
    """Eq. (22) holds for every schema term of forces_moments: F(theta) - F(0) is the sum of
    the one-coefficient differences (round-off: 1e-12 of the largest)."""
    mc = ModelConstants.from_airframe(mtd)
    theta = np.random.default_rng(5).uniform(-0.5, 0.5, len(COEFFICIENT_NAMES))
    x = _state(V0, A0, B0, P0, Q0, R0)
    f0, m0 = forces_moments(x, U0, np.zeros_like(theta), 1.2, mc)
    f, m = forces_moments(x, U0, theta, 1.2, mc)
    fs, ms = np.zeros(3), np.zeros(3)
    for i in range(theta.size):
        e = np.zeros_like(theta)
        e[i] = theta[i]
        fi, mi = forces_moments(x, U0, e, 1.2, mc)
        fs, ms = fs + fi - f0, ms + mi - m0
    np.testing.assert_allclose(f - f0, fs, atol=1e-12 * np.abs(f).max())
    np.testing.assert_allclose(m - m0, ms, atol=1e-12 * np.abs(m).max())


def test_cm_alpha_dot_enters_the_pitch_acceleration(mtd) -> None:  # type: ignore[no-untyped-def]
    """C_m_alpha_dot: q_dot gains Iyy^-1 qbar S c Cmad (alpha_dot c / 2V) (the inverse inertia's
    y row: pitch is not coupled to roll and yaw), with alpha_dot from central differences of
    alpha = arctan(w_r/u_r) along x_dot (h = 1e-6 s, bound 1e-6 relative); p_dot, r_dot and
    the rest of x_dot do not change."""
    mc = ModelConstants.from_airframe(mtd)
    theta = mtd.theta_mean.copy()
    x = _state(V0, A0, B0, P0, Q0, R0)
    x[3], x[4] = 0.2, 0.1
    w, wd = np.array([1.0, -2.0, 0.3]), np.array([0.4, 0.1, -0.2])
    base = derivatives(x, U0, w, theta, 1.2, mc, wdot_ned=wd)
    theta[IDX["Cmad"]] = -4.0
    got = derivatives(x, U0, w, theta, 1.2, mc, wdot_ned=wd)
    h = 1e-6
    alpha = lambda z: math.atan(z[8] / z[6])  # noqa: E731
    alpha_dot = (alpha(x + h * base) - alpha(x - h * base)) / (2 * h)
    qs = 0.5 * 1.2 * V0**2 * mc.area_m2
    expect = mc.inertia_inv[1, 1] * qs * mc.chord_m * -4.0 * alpha_dot * mc.chord_m / (2 * V0)
    assert got[10] - base[10] == pytest.approx(expect, rel=1e-6)
    np.testing.assert_array_equal(np.delete(got, 10), np.delete(base, 10))


# ---------------------------------------------------------------- propulsion


def _j_form(prop, n: float, v: float, rho: float) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """T = n_props rho n^2 D^4 C_T(J), Q = n_props rho n^2 D^5 C_P(J) / 2pi, J = v/(nD)."""
    d = prop.diameter_m
    j = v / (n * d)
    ct = sum(c * j**k for k, c in enumerate(prop.ct))
    cp = sum(c * j**k for k, c in enumerate(prop.cp))
    return (prop.n_props * rho * n * n * d**4 * ct, prop.n_props * rho * n * n * d**5 * cp / (2 * math.pi))


def test_thrust_line_offset_angle_and_torque(wide) -> None:  # type: ignore[no-untyped-def]
    """The propeller model's force is T e_T, e_T = [cos eps, 0, -sin eps], its moment
    r_T x F - spin Q e_T (closed forms), T and Q from C_T(J), C_P(J) with J = v/(n D),
    v = v_r . e_T and n = dT max_rev_per_s; the torque of a clockwise (spin +1) propeller
    rolls the airframe left."""
    mc = ModelConstants.from_airframe(wide)
    p = wide.propulsion
    x = _state(V0, A0, B0, P0, Q0, R0)
    f, m = propulsion_force_moment(0.7, x, 1.2, mc)
    eps = p.thrust_angle_rad
    e_t = np.array([math.cos(eps), 0.0, -math.sin(eps)])
    T, Q = _j_form(p, 0.7 * p.max_rev_per_s, float(x[6:9] @ e_t), 1.2)
    np.testing.assert_allclose(f, T * e_t, rtol=1e-12)
    np.testing.assert_allclose(
        m, np.cross(p.thrust_offset_m, T * e_t) - p.spin * Q * e_t, rtol=1e-12, atol=1e-15
    )
    assert Q > 0 and p.spin == 1.0
    _, m_torque = propulsion_force_moment(
        0.7,
        x,
        1.2,
        ModelConstants.from_airframe(
            _af(
                AF.schema2(
                    propulsion=AF.PROPELLER.replace(
                        "thrust_angle_rad = 0.05", "thrust_angle_rad = 0.0"
                    ).replace("thrust_offset_m = [0.10, 0.02, 0.05]", "thrust_offset_m = [0.0, 0.0, 0.0]")
                )
            )
        ),
    )
    assert m_torque[0] < 0 and m_torque[1] == 0 and m_torque[2] == 0


def test_electric_motor_holds_its_power(tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Constant power: rho n^3 D^5 C_P(J) = dT P_max, n the largest real root (numpy.roots of
    the cubic), shaft power 2 pi n Q = dT P_max per propeller, and T from C_T(J); rpm is not
    proportional to throttle, and the complex step through the solve gives dn/d(dT) =
    P_max / (dP/dn) (implicit function theorem; 1e-9)."""
    af = _af(AF.schema2(propulsion=AF.ELECTRIC))
    p, mc = af.propulsion, ModelConstants.from_airframe(af)
    d, rho, v = p.diameter_m, 1.2, 18.0
    ns = []
    for dt in (0.2, 0.5, 1.0):
        n = float(np.real(_rpm(dt, v, rho, p)))
        cp0, cp1, cp2 = p.cp
        roots = np.roots(
            [rho * cp0 * d**5, rho * cp1 * d**4 * v, rho * cp2 * d**3 * v * v, -dt * p.max_power_W]
        )
        assert n == pytest.approx(max(r.real for r in roots if abs(r.imag) < 1e-9), rel=1e-10)
        T, Q = thrust_torque(dt, v, rho, mc)
        T_ref, Q_ref = _j_form(p, n, v, rho)
        assert (T, Q) == pytest.approx((T_ref, Q_ref), rel=1e-10)
        assert 2 * math.pi * n * Q / p.n_props == pytest.approx(dt * p.max_power_W, rel=1e-10)
        g_prime = 3 * rho * cp0 * d**5 * n**2 + 2 * rho * cp1 * d**4 * v * n + rho * cp2 * d**3 * v * v
        dn = np.imag(_rpm(dt + 1e-30j, v, rho, p)) / 1e-30
        assert dn == pytest.approx(p.max_power_W / g_prime, rel=1e-9)
        ns.append(n)
    assert not ns[1] / ns[0] == pytest.approx(2.5, rel=0.05)  # not n ~ throttle


def test_thrust_table_is_bilinear() -> None:
    """At the nodes the table's values; at a cell centre the mean of its corners; beyond the
    last airspeed the edge cell extended linearly (closed forms); times n_props."""
    af = _af(AF.schema2(propulsion=AF.TABLE))
    p, mc = af.propulsion, ModelConstants.from_airframe(af)
    for i, dt in enumerate(p.table_throttle):
        for j, v in enumerate(p.table_airspeed_mps):
            T, Q = thrust_torque(dt, v, 1.2, mc)
            assert (T, Q) == pytest.approx(
                (2 * p.table_thrust_N[i][j], 2 * p.table_torque_Nm[i][j]), abs=1e-12
            )
    T, _ = thrust_torque(0.75, 15.0, 1.2, mc)
    z = p.table_thrust_N
    assert T == pytest.approx(2 * (z[1][1] + z[1][2] + z[2][1] + z[2][2]) / 4, rel=1e-12)
    T, _ = thrust_torque(1.0, 36.0, 1.2, mc)
    assert T == pytest.approx(2 * (z[2][3] + 0.6 * (z[2][3] - z[2][2])), rel=1e-12)


# ---------------------------------------------------------------- trim and linearization


def _central_fd(fun, z0, h):  # type: ignore[no-untyped-def]
    cols = []
    for j in range(z0.size):
        dz = np.zeros_like(z0)
        dz[j] = h
        cols.append((fun(z0 + dz) - fun(z0 - dz)) / (2 * h))
    return np.stack(cols, axis=1)


CASES = {
    "CLde only": AF.schema2(coefficients="CLde = 0.3\n"),
    "wide, propeller": AF.schema2(coefficients=AF.WIDE_COEFFICIENTS, propulsion=AF.PROPELLER),
    "wide, electric": AF.schema2(coefficients=AF.WIDE_COEFFICIENTS, propulsion=AF.ELECTRIC),
    "thrust table": AF.schema2(propulsion=AF.TABLE),
    "v-tail": AF.schema2(coefficients="CLde = 0.3\n", actuators=AF.VTAIL),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_new_airframes_trim_and_linearize(case: str) -> None:
    """Trim is an equilibrium (residual <= 1e-9: f equals the steady kinematics) with the
    lateral balances closed by beta, da, dr where the airframe is asymmetric; A, B and Pi
    equal central finite differences of the nonlinear model (h = 1e-5 / 1e-6: truncation
    ~1e-8, bounds as test_model.py's); dA/dtheta_i equals central differences of the
    complex-step A in theta_i, for the new terms and Cmad's bilinear case (1e-6)."""
    af = _af(CASES[case], case)
    tr = trim(af)
    assert tr.residual_norm <= 1e-9 and 0 < tr.u[0] < 1
    symmetric = "wide" not in case and "table" not in case
    assert (tr.beta_rad == 0.0 and tr.u[1] == 0.0 and tr.u[3] == 0.0) == symmetric
    lin = linearize(af, tr)
    mc = ModelConstants.from_airframe(af)
    th, rho, w0 = af.theta_mean, tr.rho_kg_m3, np.zeros(3)
    A_fd = _central_fd(lambda x: derivatives(x, tr.u, w0, th, rho, mc), tr.x, 1e-5)
    B_fd = _central_fd(lambda u: derivatives(tr.x, u, w0, th, rho, mc), tr.u, 1e-6)
    P_fd = _central_fd(lambda w: derivatives(tr.x, tr.u, w, th, rho, mc), w0, 1e-5)
    np.testing.assert_allclose(lin.A, A_fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(lin.B, B_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin.Pi, P_fd, rtol=1e-6, atol=1e-7)
    for name in ("CLde", "CL0", "CDa2", "Cmad", "Cnp", "CZ0"):
        i = IDX[name]
        h = 1e-4
        tp, tm = th.copy(), th.copy()
        tp[i] += h
        tm[i] -= h
        Ap = complex_step_jacobian(lambda x, t=tp: derivatives(x, tr.u, w0, t, rho, mc), tr.x)
        Am = complex_step_jacobian(lambda x, t=tm: derivatives(x, tr.u, w0, t, rho, mc), tr.x)
        np.testing.assert_allclose(lin.dA[i], (Ap - Am) / (2 * h), rtol=1e-6, atol=1e-8, err_msg=name)


def test_trim_respects_each_surface_limit() -> None:
    """A surface limit below the trim deflection is refused, naming the surface: the MTD's
    elevator trims at 0.0129 rad; at an elevator limit of 0.01 rad it cannot."""
    text = AF.schema2().replace(
        "surface_max_rad = 0.35\n", "surface_max_rad = 0.35\nelevator_max_rad = 0.01\n"
    )
    af = _af(text)
    from offline_synth.errors import TrimError

    with pytest.raises(TrimError, match=r"elevator 0\.013 rad beyond the surface limit"):
        trim(af)


# ---------------------------------------------------------------- gPC and synthesis


def test_any_coefficient_can_be_uncertain(wide) -> None:  # type: ignore[no-untyped-def]
    """params_model over new terms: A(xi) = A at theta = mu + s xi (the complex-step Jacobian
    at the same trim), exact for CLde (f is linear in it; 1e-10) and first order for Cmad
    (bilinear: the error is O(s^2), checked at xi = 1e-3 against 1e-10 relative)."""
    lin = linearize(wide)
    model = params_model(lin, ["CLde", "CXq", "Cmad"], "legendre")
    assert model.labels == ("CLde", "CXq", "Cmad")
    mc = ModelConstants.from_airframe(wide)
    tr = lin.trim
    for xi in (np.array([0.7, -0.4, 0.0]), np.array([0.0, 0.0, 1e-3])):
        th = wide.theta_mean.copy()
        for k, name in enumerate(model.labels):
            th[IDX[name]] += model.scales[k] * xi[k]
        A = complex_step_jacobian(
            lambda x, t=th: derivatives(x, tr.u, np.zeros(3), t, tr.rho_kg_m3, mc), tr.x
        )
        np.testing.assert_allclose(model.A_at(xi), A, rtol=0, atol=1e-10 * np.abs(A).max())
    assert model.scales[0] == pytest.approx(math.sqrt(3) * 0.05)  # legendre: sqrt(3) sigma


def test_synthesis_of_a_v_tail_airframe_with_uncertain_new_terms(tmp_path: Path) -> None:
    """The whole pipeline on a schema-2 airframe: gPC over CLde and Cmad, the Riccati route,
    a stable observer, and a schema-3 gain whose actuator map is the airframe's V-tail (the
    surfaces form), read back equal."""
    af = _af(AF.schema2(coefficients=AF.WIDE_COEFFICIENTS, actuators=AF.VTAIL), "vtail-wide")
    out = synthesize_gain(af, SynthConfig(uncertain_kind="params", params=("CLde", "Cmad"), order=1))
    assert out.observer.spectral_radius < 1.0 and out.result.gamma > 0
    path = tmp_path / "g.npz"
    write_gain_file(path, out.gain)
    back = read_gain_file(path)
    assert back.meta.schema_version == 3 and back.meta.uncertain_set == ("CLde", "Cmad")
    assert back.meta.actuator_mapping == af.actuators.to_dict()
    assert [s["name"] for s in back.meta.actuator_mapping["surfaces"]] == [
        "aileron",
        "ruddervator_left",
        "ruddervator_right",
    ]


# ---------------------------------------------------------------- sitl flies the same model


def test_sitl_integrates_the_schema_terms(wide) -> None:  # type: ignore[no-untyped-def]
    """sitl's vehicle uses the shared model for every schema term: derivatives_fast and the
    specific force equal offline_synth.dynamics (the same function: 1e-15), and a trimmed
    wide airframe stays trimmed over 2 s of RK4 (|dV| < 1e-6 m/s: an equilibrium)."""
    mc = ModelConstants.from_airframe(wide)
    fc = FastConstants.from_model(mc)
    assert not fc.table5
    x = _state(V0, A0, B0, P0, Q0, R0)
    w, wd = [1.0, 2.0, -0.5], [0.1, 0.0, 0.2]
    got = derivatives_fast(list(x), list(U0), w, wd, list(wide.theta_mean), 1.2, fc)
    ref = derivatives(x, U0, np.array(w), wide.theta_mean, 1.2, mc, wdot_ned=np.array(wd))
    np.testing.assert_allclose(got, ref, rtol=1e-15, atol=1e-15)
    sf = specific_force_body(list(x), list(U0), list(wide.theta_mean), 1.2, fc)
    np.testing.assert_allclose(
        sf, forces_moments(x, U0, wide.theta_mean, 1.2, mc)[0] / mc.mass_kg, rtol=1e-15
    )
    tr = trim(wide)
    veh = Vehicle(wide, wide.theta_mean, tr.x, tr.u)
    for _ in range(200):
        veh.step(list(tr.u), [0.0] * 3, [0.0] * 3, 0.01)
    assert abs(veh.airspeed_mps - tr.airspeed_mps) < 1e-6


def test_generic_propeller_flies_as_the_mtd(mtd) -> None:  # type: ignore[no-untyped-def]
    """The MTD's linear_ct_j propeller written as the generic `propeller` model (ct = [ct0,
    -ct0/j0]: the same C_T(J)) goes through the shared model instead of sitl's transcription;
    10 s of RK4 with wind and command changes give the same states (1e-9 relative: round-off
    of two arrangements of one formula, through a stable closed loop of trims)."""
    prop = AF.MTD_AS_PROPELLER
    af = _af(AF.schema2(propulsion=prop))
    assert not FastConstants.from_model(ModelConstants.from_airframe(af)).table5
    trs = trim(mtd), trim(af)
    np.testing.assert_allclose(trs[0].x, trs[1].x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(trs[0].u, trs[1].u, rtol=1e-12, atol=1e-14)
    assert trs[1].dthrust_dthrottle_N == pytest.approx(trs[0].dthrust_dthrottle_N, rel=1e-9)
    assert trs[1].dthrust_du_r == pytest.approx(trs[0].dthrust_du_r, rel=1e-9)
    vehs = [Vehicle(a, a.theta_mean, t.x, t.u) for a, t in ((mtd, trs[0]), (af, trs[1]))]
    for k in range(1000):
        t = 0.01 * k
        u = [trs[0].u[0] + 0.1 * math.sin(0.7 * t), 0.05 * math.sin(1.3 * t), trs[0].u[2], 0.1 * math.sin(t)]
        for v in vehs:
            v.step(u, [2 * math.sin(0.3 * t), 1.0, 0.0], [2 * math.sin(0.3 * (t + 0.01)), 1.0, 0.0], 0.01)
    np.testing.assert_allclose(vehs[1].x, vehs[0].x, rtol=1e-9, atol=1e-9)


def test_sitl_limits_each_surface_and_unmixes_a_v_tail() -> None:
    """Per-surface limits (the Talon's: ailerons 0.524, elevator 0.262 rad) clip each input;
    a V-tail's ruddervators are clipped as surfaces and un-mixed: de = dr = 0.2 puts 0.4 rad
    on the left ruddervator, held at 0.35, and 0 on the right, so de = dr = 0.175 (closed
    form: (s_L + s_R)/2, (s_L - s_R)/2); ActuatorConfig.surface_max_rad caps every surface."""
    limits = "surface_max_rad = 0.35\naileron_max_rad = 0.524\nelevator_max_rad = 0.262\n"
    text = AF.schema2().replace("surface_max_rad = 0.35\n", limits)
    af = _af(text)
    veh = Vehicle(af, af.theta_mean, trim(af).x, trim(af).u)
    assert veh.limit([1.5, 1.0, -1.0, 1.0]) == [1.0, 0.524, -0.262, 0.35]
    af_v = _af(AF.schema2(actuators=AF.VTAIL))
    veh = Vehicle(af_v, af_v.theta_mean, trim(af_v).x, trim(af_v).u)
    assert veh.limit([0.5, 0.1, 0.2, 0.2]) == pytest.approx([0.5, 0.1, 0.175, 0.175], abs=1e-15)
    assert veh.limit([0.5, 0.1, 0.1, 0.05]) == pytest.approx([0.5, 0.1, 0.1, 0.05], abs=1e-15)
    assert veh.limit([0.5, 0.9, 0.0, 0.0])[1] == 0.524  # the aileron's own limit
    capped = Vehicle(
        af_v, af_v.theta_mean, trim(af_v).x, trim(af_v).u, actuators=ActuatorConfig(surface_max_rad=0.2)
    )
    assert capped.limit([0.5, 0.9, 0.3, 0.0]) == pytest.approx([0.5, 0.2, 0.2, 0.0], abs=1e-15)


# ---------------------------------------------------------------- the file


def test_schema_2_reads_the_mtd_as_schema_1() -> None:
    """The MTD's text with schema = 2 is the same airframe (the schema-2 reader is a superset):
    the same coefficients, the same trim bit for bit."""
    a, b = load_airframe(), _af(AF.schema2())
    np.testing.assert_array_equal(a.theta_mean, b.theta_mean)
    np.testing.assert_array_equal(trim(a).x, trim(b).x)
    assert a.actuators.to_dict() == b.actuators.to_dict()


def test_undeclared_coefficients_are_not_drawn() -> None:
    """sample_theta draws one normal per declared coefficient: the MTD's 23 draws equal the
    wide airframe's first 23 only where the wide file declares nothing more before them; an
    undeclared coefficient stays 0."""
    af = _af(AF.schema2(coefficients="CLde = { mean = 0.2, std = 0.1 }\n"))
    d = af.sample_theta(np.random.default_rng(3))
    ref = np.random.default_rng(3).standard_normal(24)
    np.testing.assert_allclose(d[:23], af.theta_mean[:23] + af.theta_std[:23] * ref[:23], rtol=1e-15)
    assert d[IDX["CLde"]] == pytest.approx(0.2 + 0.1 * ref[23], rel=1e-15)
    assert not np.any(np.delete(d[23:], IDX["CLde"] - 23))
    assert len(TABLE5_NAMES) == 23


BAD = [
    (
        "schema 1 knows Table 5 only",
        lambda: AF.MTD.replace("Cndr = {", 'CLde = { mean = 0.1, std = 0.0, family = "gaussian" }\nCndr = {'),
        "coefficients.CLde",
        "unknown coefficient",
    ),
    (
        "unknown key",
        lambda: AF.schema2().replace("[geometry]", "[geometry]\nwingspan = 2.0"),
        "geometry.wingspan",
        "unknown key",
    ),
    (
        "torque without cp",
        lambda: AF.schema2(propulsion=AF.PROPELLER.replace("cp = [0.05, -0.02, -0.05]\n", "")),
        "propulsion.spin",
        "needs the power coefficients cp",
    ),
    (
        "spin value",
        lambda: AF.schema2(propulsion=AF.PROPELLER.replace("spin = 1", "spin = 2")),
        "propulsion.spin",
        "must be 1",
    ),
    (
        "table shape",
        lambda: AF.schema2(propulsion=AF.TABLE.replace("[16.0, 13.0, 9.5, 6.0]", "[16.0]")),
        "propulsion.thrust_N",
        "finite numbers",
    ),
    (
        "dependent mix",
        lambda: AF.schema2(actuators=AF.VTAIL.replace("rudder = -1.0", "rudder = 1.0")),
        "actuators.surface",
        "cannot un-mix rudder: its mix column is a combination of aileron, elevator",
    ),
    (
        "shared output",
        lambda: AF.schema2(actuators=AF.VTAIL.replace("outputs = [3]", "outputs = [4]")),
        "actuators.surface",
        "output 4 drives both throttle",
    ),
    (
        "electric cp0",
        lambda: AF.schema2(propulsion=AF.ELECTRIC.replace("cp = [0.05,", "cp = [-0.05,")),
        "propulsion.cp",
        "must be > 0",
    ),
]


@pytest.mark.parametrize(("what", "text", "key", "reason"), BAD, ids=[b[0] for b in BAD])
def test_bad_schema_2_files_name_the_key(what: str, text, key: str, reason: str) -> None:  # type: ignore[no-untyped-def]
    """Source: the schema (docs/airframe-schema.md): one line naming file, key and reason."""
    with pytest.raises(AirframeError) as info:
        _af(text(), "bad.toml")
    msg = str(info.value)
    assert "\n" not in msg and f"bad.toml: {key}: " in msg and reason in msg, msg
