"""The nonlinear fixed-wing model f(x, u, w; theta) of Eq. (11)-(15). Pure functions, no I/O.

State (Eq. 15): x = [X_N X_E X_D  phi theta psi  u_r v_r w_r  p q r]
  position NED (m), Euler angles 3-2-1 (rad), air-relative velocity in body axes (m/s),
  body angular velocity (rad/s).
Input: u = [delta_T (0-1), delta_a, delta_e, delta_r (rad)].  Wind: w = [w_N w_E w_D] (m/s).
theta: the aerodynamic coefficients in `COEFFICIENT_NAMES` order (Table 5's 23 first, then the
schema-2 terms of docs/airframe-schema.md; for the MTD those are 0 and add exact zeros).

Everything is written so that a complex-valued state works (complex-step derivatives in
`linearize`): no arctan2, no abs, no branches on state values (the electric motor's rpm is
found on the real parts, then one complex Newton step carries the derivative: see `_rpm`).
`sitl` integrates the same `derivatives`, with the wind-rate term that Eq. (13c) drops.

f is linear in theta (Eq. 22) except through C_m_alpha_dot: alpha_dot comes from u_r_dot and
w_r_dot, which the other coefficients move, so f is affine in each theta_i alone (the others
fixed) and `linearize` takes its sensitivities at the mean (exact partials) when C_m_alpha_dot
is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe, Propulsion

STATE_NAMES: tuple[str, ...] = (
    "X_N", "X_E", "X_D", "phi", "theta", "psi", "u_r", "v_r", "w_r", "p", "q", "r",
)  # fmt: skip
STATE_UNITS: tuple[str, ...] = (
    "m", "m", "m", "rad", "rad", "rad", "m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s",
)  # fmt: skip
#: Names used in Table 3 for the derivative of each state.
DERIVATIVE_NAMES: tuple[str, ...] = tuple(f"d{n}/dt" for n in STATE_NAMES)
INPUT_NAMES: tuple[str, ...] = ("delta_T", "delta_a", "delta_e", "delta_r")
INPUT_UNITS: tuple[str, ...] = ("1", "rad", "rad", "rad")
WIND_NAMES: tuple[str, ...] = ("w_N", "w_E", "w_D")
N_STATES, N_INPUTS, N_WIND = 12, 4, 3
IDX = {name: i for i, name in enumerate(COEFFICIENT_NAMES)}


@dataclass(frozen=True)
class ModelConstants:
    """What the dynamics need from an airframe, as plain floats and arrays.

    n_props, prop_diameter_m, ct0, j0 and max_rev_per_s are the linear_ct_j model's (the MTD);
    `propulsion` holds every model's constants.
    """

    mass_kg: float
    inertia_kg_m2: np.ndarray
    inertia_inv: np.ndarray
    chord_m: float
    span_m: float
    area_m2: float
    gravity_mps2: float
    n_props: int
    prop_diameter_m: float
    ct0: float
    j0: float
    max_rev_per_s: float
    propulsion: Propulsion | None = None

    @classmethod
    def from_airframe(cls, af: Airframe) -> ModelConstants:
        return cls(
            mass_kg=af.mass_kg,
            inertia_kg_m2=af.inertia_kg_m2,
            inertia_inv=np.linalg.inv(af.inertia_kg_m2),
            chord_m=af.chord_m,
            span_m=af.span_m,
            area_m2=af.area_m2,
            gravity_mps2=af.trim.gravity_mps2,
            n_props=af.propulsion.n_props,
            prop_diameter_m=af.propulsion.diameter_m,
            ct0=af.propulsion.ct0,
            j0=af.propulsion.j0,
            max_rev_per_s=af.propulsion.max_rev_per_s,
            propulsion=af.propulsion,
        )

    @property
    def prop(self) -> Propulsion:
        if self.propulsion is not None:
            return self.propulsion
        return Propulsion("linear_ct_j", self.n_props, self.prop_diameter_m, self.ct0, self.j0,
                          self.max_rev_per_s)  # fmt: skip

    @property
    def legacy(self) -> bool:
        """The MTD's propulsion: linear_ct_j along body x through the CG, no torque."""
        p = self.prop
        return p.model == "linear_ct_j" and p.along_body_x


def R_ned_from_body(phi, theta, psi) -> np.ndarray:  # type: ignore[no-untyped-def]
    """R_IB of Eq. (5): exp([e3x] psi) exp([e2x] theta) exp([e1x] phi)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def euler_rate_matrix(phi, theta) -> np.ndarray:  # type: ignore[no-untyped-def]
    """L_IB of Eq. (8): Theta_dot = L_IB(Theta) omega."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    return np.array(
        [
            [1.0, sf * tt, cf * tt],
            [0.0, cf, -sf],
            [0.0, sf / ct, cf / ct],
        ]
    )


def thrust_N(delta_T, u_r, rho: float, mc: ModelConstants):  # type: ignore[no-untyped-def]
    """Total thrust (N) along the thrust line at throttle delta_T and axial airspeed u_r.

    linear_ct_j (the MTD's twin static propeller, see its airframe file's [propulsion] notes):
    n = delta_T n_max, J = u_r/(n D), C_T = ct0 (1 - J/j0),
    T = n_props rho n^2 D^4 C_T = n_props rho D^3 ct0 n (n D - u_r / j0)   (no 1/n singularity).
    Other models: `thrust_torque`.
    """
    if mc.prop.model == "linear_ct_j":
        n = delta_T * mc.max_rev_per_s
        d = mc.prop_diameter_m
        return mc.n_props * rho * d**3 * mc.ct0 * n * (n * d - u_r / mc.j0)
    return thrust_torque(delta_T, u_r, rho, mc)[0]


def _poly3(c: tuple[float, ...]) -> tuple[float, float, float]:
    return (*c, 0.0, 0.0, 0.0)[:3]  # type: ignore[return-value]


def _rpm(delta_T, v, rho: float, p: Propulsion):  # type: ignore[no-untyped-def]
    """Rev/s of a constant-power motor: the largest root of rho D^5 n^3 C_P(J) = delta_T P_max,
    i.e. g(n) = a3 n^3 + a2 n^2 + a1 n - P = 0 with C_P(J) = cp0 + cp1 J + cp2 J^2, J = v/(n D).

    Newton on the real parts from Fujiwara's bound on the roots (g is increasing and convex
    right of it, so the iterates fall monotonically to the largest root), then one Newton step
    in the given (possibly complex) arithmetic from that root: its imaginary part is the
    implicit derivative dn = -dg / g'(n) (complex step through a solve).
    """
    d = p.diameter_m
    cp0, cp1, cp2 = _poly3(p.cp)
    a3, a2, a1 = rho * cp0 * d**5, rho * cp1 * d**4 * v, rho * cp2 * d**3 * v * v
    power = delta_T * p.max_power_W
    r3, r2, r1, rp = (float(np.real(c)) for c in (a3, a2, a1, power))
    n = 2.0 * max(abs(r2 / r3), math.sqrt(abs(r1 / r3)), (abs(rp) / (2.0 * r3)) ** (1.0 / 3.0)) + 1e-9
    for _ in range(200):
        g = ((r3 * n + r2) * n + r1) * n - rp
        dg = (3.0 * r3 * n + 2.0 * r2) * n + r1
        if dg <= 0.0:
            break
        step = g / dg
        n -= step
        if abs(step) <= 1e-14 * max(n, 1.0):
            break
    dg = (3.0 * r3 * n + 2.0 * r2) * n + r1
    return n - (((a3 * n + a2) * n + a1) * n - power) / dg


def _bilinear(xs: tuple[float, ...], ys: tuple[float, ...], z: tuple[tuple[float, ...], ...], x, y):  # type: ignore[no-untyped-def]
    """z(x, y) bilinear in the table's cell (chosen on the real parts; the edge cells extend
    linearly beyond the table), so analytic within a cell: complex steps work."""
    i = min(max(int(np.searchsorted(xs, float(np.real(x)))) - 1, 0), len(xs) - 2)
    j = min(max(int(np.searchsorted(ys, float(np.real(y)))) - 1, 0), len(ys) - 2)
    t = (x - xs[i]) / (xs[i + 1] - xs[i])
    s = (y - ys[j]) / (ys[j + 1] - ys[j])
    return ((1 - t) * (1 - s) * z[i][j] + t * (1 - s) * z[i + 1][j]
            + (1 - t) * s * z[i][j + 1] + t * s * z[i + 1][j + 1])  # fmt: skip


def thrust_torque(delta_T, v, rho: float, mc: ModelConstants):  # type: ignore[no-untyped-def]
    """(T, Q): total thrust (N) along the thrust line and total shaft torque (N m) of the
    n_props propellers at throttle delta_T and axial airspeed v (m/s). Per propeller, with
    n rev/s, J = v/(n D) and C(J) = c0 + c1 J + c2 J^2 multiplied out (no 1/n singularity):
      T = rho D^4 n^2 C_T(J) = rho (ct0 D^4 n^2 + ct1 D^3 n v + ct2 D^2 v^2),
      Q = rho D^5 n^2 C_P(J) / (2 pi)   (the shaft power over 2 pi n);
    propeller: n = delta_T max_rev_per_s; electric: n from `_rpm` (shaft power delta_T
    max_power_W); thrust_table: T and Q per propeller from the tables; linear_ct_j: Q = 0.
    """
    p = mc.prop
    if p.model == "thrust_table":
        t = _bilinear(p.table_throttle, p.table_airspeed_mps, p.table_thrust_N, delta_T, v)
        q = (_bilinear(p.table_throttle, p.table_airspeed_mps, p.table_torque_Nm, delta_T, v)
             if p.table_torque_Nm else 0.0 * t)  # fmt: skip
        return p.n_props * t, p.n_props * q
    if p.model == "linear_ct_j":
        return thrust_N(delta_T, v, rho, mc), 0.0 * delta_T
    n = delta_T * p.max_rev_per_s if p.model == "propeller" else _rpm(delta_T, v, rho, p)
    d = p.diameter_m
    ct0, ct1, ct2 = _poly3(p.ct)
    cp0, cp1, cp2 = _poly3(p.cp)
    t = rho * (ct0 * d**4 * n * n + ct1 * d**3 * n * v + ct2 * d**2 * v * v)
    q = rho * (cp0 * d**5 * n * n + cp1 * d**4 * n * v + cp2 * d**3 * v * v) / (2.0 * math.pi)
    return p.n_props * t, p.n_props * q


def propulsion_force_moment(delta_T, x, rho: float, mc: ModelConstants):  # type: ignore[no-untyped-def]
    """Body-axis force (N) and moment about the CG (N m) of the propulsion, Eq. (10) widened.

    Thrust line e_T = [cos eps, 0, -sin eps] (eps: thrust_angle_rad, + nose-up), through r_T
    (thrust_offset_m, body FRD from the CG); axial airspeed v = v_r . e_T;
    F = T e_T, M = r_T x F - spin Q e_T (the airframe's reaction to the propellers' torque:
    spin +1 turns clockwise seen from behind, i.e. positive about e_T, and rolls the airframe left).
    """
    p = mc.prop
    ce, se = math.cos(p.thrust_angle_rad), math.sin(p.thrust_angle_rad)
    v = x[6] * ce - x[8] * se
    thrust, torque = thrust_torque(delta_T, v, rho, mc)
    f = np.array([thrust * ce, 0.0 * thrust, -thrust * se])
    rx, ry, rz = p.thrust_offset_m
    m = np.array([ry * f[2] - rz * f[1], rz * f[0] - rx * f[2], rx * f[1] - ry * f[0]])
    if p.spin != 0.0:
        m = m - p.spin * torque * np.array([ce, 0.0, -se])
    return f, m


def aero_coefficients(alpha, beta, p_hat, q_hat, r_hat, u, theta, alpha_dot_hat=0.0):  # type: ignore[no-untyped-def]
    """Eq. (11a)-(11f) without thrust, widened: returns body-axis (C_X, C_Y, C_Z, C_l, C_m, C_n).

    Table 5's body-axis terms (the MTD's; each sum in the paper's order, then the new terms:
    exact zeros when absent), plus lift and drag in stability axes (Beard & McLain eq. 4.19):
      C_L = CL0 + CLa a + CLq q^ + CLde de,
      C_D = CD0 + CDa a + CDa2 a^2 + CDq q^ + CDde de + CDb2 b^2,
      C_X += -C_D cos a + C_L sin a,   C_Z += -C_D sin a - C_L cos a;
    C_Y = CY0 + CYb b + CYp p^ + CYr r^ + CYda da + CYdr dr,
    C_l = Cl0 + Clb b + Clp p^ + Clr r^ + Clda da + Cldr dr,
    C_m = Cm0 + Cma a + Cmq q^ + Cmde de + Cmad a_dot^,
    C_n = Cn0 + Cnb b + Cnp p^ + Cnr r^ + Cnda da + Cndr dr,
    with p^ = p b/2V, q^ = q c/2V, r^ = r b/2V, a_dot^ = alpha_dot c/2V.
    Linear in theta (Eq. 22): every term is one coefficient times a function of (x, u).
    """
    t = theta
    da, de, dr = u[1], u[2], u[3]
    c_x = t[IDX["CX0"]] + t[IDX["CXa"]] * alpha + t[IDX["CXa2"]] * alpha**2 + t[IDX["CXde"]] * de
    c_z = t[IDX["CZ0"]] + t[IDX["CZa"]] * alpha + t[IDX["CZq"]] * q_hat
    c_m = t[IDX["Cm0"]] + t[IDX["Cma"]] * alpha + t[IDX["Cmq"]] * q_hat + t[IDX["Cmde"]] * de
    c_y = (
        t[IDX["CYb"]] * beta
        + t[IDX["CYp"]] * p_hat
        + t[IDX["CYr"]] * r_hat
        + t[IDX["CYda"]] * da
        + t[IDX["CYdr"]] * dr
    )
    c_l = t[IDX["Clb"]] * beta + t[IDX["Clp"]] * p_hat + t[IDX["Clda"]] * da
    c_n = t[IDX["Cnb"]] * beta + t[IDX["Cnr"]] * r_hat + t[IDX["Cnda"]] * da + t[IDX["Cndr"]] * dr
    if len(t) == len(IDX):  # the schema-2 terms (a 23-vector is Table 5's model alone)
        c_lift = t[IDX["CL0"]] + t[IDX["CLa"]] * alpha + t[IDX["CLq"]] * q_hat + t[IDX["CLde"]] * de
        c_drag = (t[IDX["CD0"]] + t[IDX["CDa"]] * alpha + t[IDX["CDa2"]] * alpha**2
                  + t[IDX["CDq"]] * q_hat + t[IDX["CDde"]] * de + t[IDX["CDb2"]] * beta**2)  # fmt: skip
        ca, sa = np.cos(alpha), np.sin(alpha)
        c_x = c_x + t[IDX["CXq"]] * q_hat + (-c_drag * ca + c_lift * sa)
        c_z = c_z + t[IDX["CZde"]] * de + (-c_drag * sa - c_lift * ca)
        c_m = c_m + t[IDX["Cmad"]] * alpha_dot_hat
        c_y = c_y + t[IDX["CY0"]]
        c_l = c_l + t[IDX["Cl0"]] + t[IDX["Clr"]] * r_hat + t[IDX["Cldr"]] * dr
        c_n = c_n + t[IDX["Cn0"]] + t[IDX["Cnp"]] * p_hat
    return c_x, c_y, c_z, c_l, c_m, c_n


def forces_moments(x, u, theta, rho: float, mc: ModelConstants, *, thrust: bool = True,  # type: ignore[no-untyped-def]
                   alpha_dot=0.0):
    """Body-axis aerodynamic + propulsive force F (N) and moment M (N m) about the CG,
    Eq. (10)-(12); `alpha_dot` (rad/s) for the C_m_alpha_dot term (`derivatives` supplies it)."""
    u_r, v_r, w_r = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    airspeed = np.sqrt(u_r * u_r + v_r * v_r + w_r * w_r)  # V_r = ||v_r||
    alpha = np.arctan(w_r / u_r)  # Eq. (12), u_r > 0 in the model's envelope
    beta = np.arcsin(v_r / airspeed)
    b, c = mc.span_m, mc.chord_m
    p_hat, q_hat, r_hat = p * b / (2 * airspeed), q * c / (2 * airspeed), r * b / (2 * airspeed)
    c_x, c_y, c_z, c_l, c_m, c_n = aero_coefficients(
        alpha, beta, p_hat, q_hat, r_hat, u, theta, alpha_dot * c / (2 * airspeed)
    )
    qs = 0.5 * rho * airspeed**2 * mc.area_m2
    fx = qs * c_x
    if thrust and mc.legacy:  # the MTD: along body x through the CG (Eq. 10)
        fx = fx + thrust_N(u[0], u_r, rho, mc)
    force = np.array([fx, qs * c_y, qs * c_z])
    moment = np.array([qs * b * c_l, qs * c * c_m, qs * b * c_n])
    if thrust and not mc.legacy:
        f_t, m_t = propulsion_force_moment(u[0], x, rho, mc)
        force, moment = force + f_t, moment + m_t
    return force, moment


def uses_alpha_dot(theta) -> bool:  # type: ignore[no-untyped-def]
    """C_m_alpha_dot is nonzero in theta (f then depends on theta bilinearly: module docstring)."""
    return len(theta) == len(IDX) and theta[IDX["Cmad"]] != 0


def derivatives(x, u, w_ned, theta, rho: float, mc: ModelConstants, wdot_ned=None):  # type: ignore[no-untyped-def]
    """x_dot = f(x, u, w; theta), Eq. (13a)-(13d).

    With `wdot_ned` given, Eq. (13c) gets the term -R_BI w_dot that Assumption 1 drops
    (v_r = v - R_BI w, so d/dt v_r picks up -R_BI w_dot); `sitl` uses that full form so that
    gusts disturb the airframe.

    C_m_alpha_dot: alpha = arctan(w_r/u_r) (Eq. 12), so alpha_dot = (u_r w_r_dot - w_r u_r_dot)
    / (u_r^2 + w_r^2) from Eq. (13c), which the pitching moment does not enter: its term is
    added to the moment after, exactly (no iteration; with Cmad = 0 it adds exact zeros).
    """
    phi, th, psi = x[3], x[4], x[5]
    v_r = x[6:9]
    omega = x[9:12]
    R_ib = R_ned_from_body(phi, th, psi)
    force, moment = forces_moments(x, u, theta, rho, mc)
    xdot_pos = R_ib @ v_r + w_ned  # Eq. (13a)
    theta_dot = euler_rate_matrix(phi, th) @ omega  # Eq. (13b)
    g_body = mc.gravity_mps2 * R_ib[2, :]  # g R_BI e3 = g * (third row of R_IB)
    v_dot = np.cross(v_r, omega) + g_body + force / mc.mass_kg  # Eq. (13c)
    if wdot_ned is not None:
        v_dot = v_dot - R_ib.T @ wdot_ned
    if len(theta) == len(IDX):
        u_r, w_r = x[6], x[8]
        airspeed = np.sqrt(u_r * u_r + x[7] * x[7] + w_r * w_r)
        alpha_dot = (u_r * v_dot[2] - w_r * v_dot[0]) / (u_r * u_r + w_r * w_r)
        qsc = 0.5 * rho * airspeed**2 * mc.area_m2 * mc.chord_m
        c_mad = theta[IDX["Cmad"]] * alpha_dot * mc.chord_m / (2 * airspeed)
        moment = moment + np.array([0.0 * c_mad, qsc * c_mad, 0.0 * c_mad])
    I = mc.inertia_kg_m2
    omega_dot = mc.inertia_inv @ (np.cross(I @ omega, omega) + moment)  # Eq. (13d)
    return np.concatenate([xdot_pos, theta_dot, v_dot, omega_dot])
