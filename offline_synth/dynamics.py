"""The nonlinear fixed-wing model f(x, u, w; theta) of Eq. (11)-(15). Pure functions, no I/O.

State (Eq. 15): x = [X_N X_E X_D  phi theta psi  u_r v_r w_r  p q r]
  position NED (m), Euler angles 3-2-1 (rad), air-relative velocity in body axes (m/s),
  body angular velocity (rad/s).
Input: u = [delta_T (0-1), delta_a, delta_e, delta_r (rad)].  Wind: w = [w_N w_E w_D] (m/s).
theta: the 23 aerodynamic coefficients of Table 5 in `COEFFICIENT_NAMES` order.

Everything is written so that a complex-valued state works (complex-step derivatives in
`linearize`): no arctan2, no abs, no branches on state values.
`sitl` integrates the same `derivatives`, with the wind-rate term that Eq. (13c) drops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe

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
    """What the dynamics need from an airframe, as plain floats and arrays."""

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
        )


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
    """Twin static propeller along body x (see the airframe file's [propulsion] notes).

    n = delta_T n_max, J = u_r/(n D), C_T = ct0 (1 - J/j0),
    T = n_props rho n^2 D^4 C_T = n_props rho D^3 ct0 n (n D - u_r / j0)   (no 1/n singularity).
    """
    n = delta_T * mc.max_rev_per_s
    d = mc.prop_diameter_m
    return mc.n_props * rho * d**3 * mc.ct0 * n * (n * d - u_r / mc.j0)


def aero_coefficients(alpha, beta, p_hat, q_hat, r_hat, u, theta):  # type: ignore[no-untyped-def]
    """Eq. (11a)-(11f) without thrust: returns (C_X, C_Y, C_Z, C_l, C_m, C_n).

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
    return c_x, c_y, c_z, c_l, c_m, c_n


def forces_moments(x, u, theta, rho: float, mc: ModelConstants, *, thrust: bool = True):  # type: ignore[no-untyped-def]
    """Body-axis aerodynamic + propulsive force F (N) and moment M (N m), Eq. (10)-(12)."""
    u_r, v_r, w_r = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    airspeed = np.sqrt(u_r * u_r + v_r * v_r + w_r * w_r)  # V_r = ||v_r||
    alpha = np.arctan(w_r / u_r)  # Eq. (12), u_r > 0 in the model's envelope
    beta = np.arcsin(v_r / airspeed)
    b, c = mc.span_m, mc.chord_m
    p_hat, q_hat, r_hat = p * b / (2 * airspeed), q * c / (2 * airspeed), r * b / (2 * airspeed)
    c_x, c_y, c_z, c_l, c_m, c_n = aero_coefficients(alpha, beta, p_hat, q_hat, r_hat, u, theta)
    qs = 0.5 * rho * airspeed**2 * mc.area_m2
    fx = qs * c_x
    if thrust:
        fx = fx + thrust_N(u[0], u_r, rho, mc)
    force = np.array([fx, qs * c_y, qs * c_z])
    moment = np.array([qs * b * c_l, qs * c * c_m, qs * b * c_n])
    return force, moment


def derivatives(x, u, w_ned, theta, rho: float, mc: ModelConstants, wdot_ned=None):  # type: ignore[no-untyped-def]
    """x_dot = f(x, u, w; theta), Eq. (13a)-(13d).

    With `wdot_ned` given, Eq. (13c) gets the term -R_BI w_dot that Assumption 1 drops
    (v_r = v - R_BI w, so d/dt v_r picks up -R_BI w_dot); `sitl` uses that full form so that
    gusts disturb the airframe.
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
    I = mc.inertia_kg_m2
    omega_dot = mc.inertia_inv @ (np.cross(I @ omega, omega) + moment)  # Eq. (13d)
    return np.concatenate([xdot_pos, theta_dot, v_dot, omega_dot])
