"""Straight-flight trim (Section II.C): the equilibrium about which the model is linearized.

Unknowns: angle of attack alpha, elevator delta_e and throttle delta_T, with wings level, no
sideslip, no rotation, heading north, still air, theta = alpha + gamma. Newton's method on the
three longitudinal force/moment balances with a complex-step Jacobian (exact to round-off).
For a symmetric airframe (the MTD) the lateral balances then hold identically at
beta = p = r = delta_a = delta_r = 0, and that is the trim. Otherwise (C_Y0, C_l0, C_n0, a
thrust line off the plane of symmetry, propeller torque) a second Newton on all six balances
(u, v, w, p, q, r rates) adds sideslip beta, delta_a and delta_r, wings still level and
theta = alpha + arcsin(sin gamma / cos beta) (the flight-path angle of v_r = V [cos a cos b,
sin b, sin a cos b]). The returned residual is the norm of the full 12-state x_dot minus the
steady kinematics (position rates R_IB v_r, everything else 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from offline_synth.airframe import Airframe
from offline_synth.dynamics import ModelConstants, derivatives, thrust_N, thrust_torque
from offline_synth.errors import TrimError

_LONGITUDINAL = (6, 8, 10)  # u_r_dot, w_r_dot, q_dot
_ALL = (6, 8, 10, 7, 9, 11)  # and v_r_dot, p_dot, r_dot
_H = 1e-30


@dataclass(frozen=True)
class TrimResult:
    x: np.ndarray  # trim state (12), heading north, position at the origin
    u: np.ndarray  # trim input [delta_T, delta_a, delta_e, delta_r]
    airspeed_mps: float
    rho_kg_m3: float
    flight_path_rad: float
    alpha_rad: float
    thrust_N: float
    dthrust_du_r: float  # N/(m/s), the propeller's d T / d u_r at trim
    residual_norm: float  # || f(x, u) - steady kinematics ||_2
    iterations: int
    theta: np.ndarray = field(repr=False)  # coefficients the trim was computed for
    beta_rad: float = 0.0  # sideslip (0 for a symmetric airframe)
    dthrust_dthrottle_N: float = 0.0  # d T / d delta_T at trim (N per unit throttle)

    def to_dict(self) -> dict[str, object]:
        return {
            "airspeed_mps": self.airspeed_mps,
            "rho_kg_m3": self.rho_kg_m3,
            "flight_path_rad": self.flight_path_rad,
            "alpha_rad": self.alpha_rad,
            "theta_rad": float(self.x[4]),
            "delta_T": float(self.u[0]),
            "delta_e_rad": float(self.u[2]),
            "beta_rad": self.beta_rad,
            "delta_a_rad": float(self.u[1]),
            "delta_r_rad": float(self.u[3]),
            "thrust_N": self.thrust_N,
            "dthrust_du_r_N_per_mps": self.dthrust_du_r,
            "dthrust_dthrottle_N": self.dthrust_dthrottle_N,
            "residual_norm": self.residual_norm,
            "iterations": self.iterations,
            "x": [float(v) for v in self.x],
            "u": [float(v) for v in self.u],
        }


def _state(alpha, v: float, gamma: float):  # type: ignore[no-untyped-def]
    x = np.zeros(12, dtype=np.result_type(alpha, float))
    x[4] = alpha + gamma
    x[6] = v * np.cos(alpha)
    x[8] = v * np.sin(alpha)
    return x


def _residual(z, v: float, gamma: float, theta: np.ndarray, rho: float, mc: ModelConstants):  # type: ignore[no-untyped-def]
    alpha, de, dt = z[0], z[1], z[2]
    x = _state(alpha, v, gamma)
    u = np.array([dt, 0.0 * dt, de, 0.0 * dt])
    xdot = derivatives(x, u, np.zeros(3), theta, rho, mc)
    return xdot[list(_LONGITUDINAL)]


def _state6(z, v: float, gamma: float):  # type: ignore[no-untyped-def]
    alpha, beta = z[0], z[3]
    x = np.zeros(12, dtype=np.result_type(z, float))
    x[4] = alpha + np.arcsin(np.sin(gamma) / np.cos(beta))
    x[6] = v * np.cos(alpha) * np.cos(beta)
    x[7] = v * np.sin(beta)
    x[8] = v * np.sin(alpha) * np.cos(beta)
    return x


def _residual6(z, v: float, gamma: float, theta: np.ndarray, rho: float, mc: ModelConstants):  # type: ignore[no-untyped-def]
    u = np.array([z[2], z[4], z[1], z[5]])  # z = [alpha, de, dT, beta, da, dr]
    return derivatives(_state6(z, v, gamma), u, np.zeros(3), theta, rho, mc)[list(_ALL)]


def _newton(fun, z, v: float, max_iter: int, tol: float) -> tuple[np.ndarray, int]:  # type: ignore[no-untyped-def]
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        r = fun(z)
        jac = np.empty((z.size, z.size))
        for k in range(z.size):
            zc = z.astype(complex)
            zc[k] += 1j * _H
            jac[:, k] = np.imag(fun(zc)) / _H
        try:
            step = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError:
            raise TrimError("trim Jacobian is singular; no straight-flight equilibrium") from None
        z = z + step
        if not np.all(np.isfinite(z)) or abs(z[0]) > 0.6 or (z.size > 3 and abs(z[3]) > 0.6):
            raise TrimError(f"trim diverged at {v:g} m/s (alpha or beta left +-0.6 rad)")
        if np.max(np.abs(step)) < tol:
            break
    return z, it


def _thrust_slopes(dt: float, x: np.ndarray, rho: float, mc: ModelConstants) -> tuple[float, float]:
    """(dT/d delta_T, dT/du_r) at trim: closed forms for linear_ct_j, else by complex step."""
    p = mc.prop
    if p.model == "linear_ct_j":
        n = dt * mc.max_rev_per_s
        d = mc.prop_diameter_m
        dT_dthr = mc.n_props * rho * d**3 * mc.ct0 * (2 * n * d - x[6] / mc.j0) * mc.max_rev_per_s
        return float(dT_dthr), float(-mc.n_props * rho * d**3 * mc.ct0 * n / mc.j0)
    ce, se = np.cos(p.thrust_angle_rad), np.sin(p.thrust_angle_rad)
    v_ax = x[6] * ce - x[8] * se
    d_thr = np.imag(thrust_torque(dt + 1j * _H, v_ax, rho, mc)[0]) / _H
    d_v = np.imag(thrust_torque(dt, v_ax + 1j * _H, rho, mc)[0]) / _H
    return float(d_thr), float(d_v * ce)  # v_ax = u_r cos eps - w_r sin eps


def trim(
    af: Airframe,
    theta: np.ndarray | None = None,
    *,
    airspeed_mps: float | None = None,
    rho_kg_m3: float | None = None,
    flight_path_rad: float | None = None,
    tol: float = 1e-12,
    max_iter: int = 50,
) -> TrimResult:
    """Trim for straight flight. Defaults come from the airframe's [trim] table and its means.

    Raises TrimError when no equilibrium exists within the actuator ranges (e.g. a parameter
    draw that needs more thrust, or more braking, than the propeller gives).
    """
    theta = af.theta_mean if theta is None else np.asarray(theta, dtype=float)
    v = af.trim.airspeed_mps if airspeed_mps is None else float(airspeed_mps)
    rho = af.trim.rho_kg_m3 if rho_kg_m3 is None else float(rho_kg_m3)
    gamma = af.trim.flight_path_rad if flight_path_rad is None else float(flight_path_rad)
    mc = ModelConstants.from_airframe(af)
    z, it = _newton(lambda q: _residual(q, v, gamma, theta, rho, mc), np.array([0.05, 0.0, 0.7]),
                    v, max_iter, tol)  # fmt: skip
    alpha, de, dt = (float(c) for c in z)
    x = _state(alpha, v, gamma).astype(float)
    u = np.array([dt, 0.0, de, 0.0])
    beta = 0.0
    lateral = derivatives(x, u, np.zeros(3), theta, rho, mc)[[7, 9, 11]]
    if np.any(lateral != 0.0):  # an asymmetric airframe: all six balances
        z6, it6 = _newton(lambda q: _residual6(q, v, gamma, theta, rho, mc),
                          np.array([alpha, de, dt, 0.0, 0.0, 0.0]), v, max_iter, tol)  # fmt: skip
        it += it6
        alpha, de, dt, beta, da, dr = (float(c) for c in z6)
        x = _state6(z6, v, gamma).astype(float)
        u = np.array([dt, da, de, dr])
    xdot = derivatives(x, u, np.zeros(3), theta, rho, mc)
    expected = np.zeros(12)
    if beta == 0.0:
        expected[0], expected[2] = v * np.cos(gamma), -v * np.sin(gamma)
    else:
        expected[0:3] = xdot[0:3]  # R_IB v_r: the steady kinematics of a crabbed flight
    residual = float(np.linalg.norm(xdot - expected))
    if residual > 1e-6:
        raise TrimError(f"trim did not converge at {v:g} m/s (residual {residual:.2e})")
    if not 0.0 <= dt <= 1.0:
        raise TrimError(f"trim needs throttle {dt:.3f} outside 0..1 at {v:g} m/s")
    for s_rad, surf in zip(af.actuators.deflections(u), af.actuators.surfaces, strict=True):
        if abs(s_rad) > surf.max_rad:
            raise TrimError(f"trim needs {surf.name} {s_rad:.3f} rad beyond the surface limit "
                            f"({surf.max_rad:g} rad)")  # fmt: skip
    # Upper branch of T(delta_T): thrust must increase with throttle at trim.
    dT_dthr, dthrust_du = _thrust_slopes(dt, x, rho, mc)
    if dT_dthr <= 0.0:
        raise TrimError(
            f"trim at {v:g} m/s is on the propeller's braking branch (thrust falls with throttle)"
        )
    return TrimResult(
        x=x,
        u=u,
        airspeed_mps=v,
        rho_kg_m3=rho,
        flight_path_rad=gamma,
        alpha_rad=alpha,
        thrust_N=float(thrust_N(dt, x[6], rho, mc)) if mc.prop.along_body_x
        else float(thrust_torque(dt, x[6] * np.cos(mc.prop.thrust_angle_rad)
                                 - x[8] * np.sin(mc.prop.thrust_angle_rad), rho, mc)[0]),
        dthrust_du_r=dthrust_du,
        residual_norm=residual,
        iterations=it,
        theta=theta,
        beta_rad=beta,
        dthrust_dthrottle_N=dT_dthr,
    )
