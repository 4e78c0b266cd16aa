"""Straight-flight trim (Section II.C): the equilibrium about which the model is linearized.

Unknowns: angle of attack alpha, elevator delta_e and throttle delta_T, with wings level, no
sideslip, no rotation, heading north, still air, theta = alpha + gamma. Newton's method on the
three longitudinal force/moment balances with a complex-step Jacobian (exact to round-off);
the lateral balances hold identically at beta = p = r = delta_a = delta_r = 0 for this model.
The returned residual is the norm of the full 12-state x_dot minus the steady kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from offline_synth.airframe import Airframe
from offline_synth.dynamics import ModelConstants, derivatives, thrust_N
from offline_synth.errors import TrimError

_LONGITUDINAL = (6, 8, 10)  # u_r_dot, w_r_dot, q_dot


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

    def to_dict(self) -> dict[str, object]:
        return {
            "airspeed_mps": self.airspeed_mps,
            "rho_kg_m3": self.rho_kg_m3,
            "flight_path_rad": self.flight_path_rad,
            "alpha_rad": self.alpha_rad,
            "theta_rad": float(self.x[4]),
            "delta_T": float(self.u[0]),
            "delta_e_rad": float(self.u[2]),
            "thrust_N": self.thrust_N,
            "dthrust_du_r_N_per_mps": self.dthrust_du_r,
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
    """Trim for straight flight. Defaults come from the airframe's [trim] table and Table 5 means.

    Raises TrimError when no equilibrium exists within the actuator ranges (e.g. a parameter
    draw that needs more thrust, or more braking, than the propeller gives).
    """
    theta = af.theta_mean if theta is None else np.asarray(theta, dtype=float)
    v = af.trim.airspeed_mps if airspeed_mps is None else float(airspeed_mps)
    rho = af.trim.rho_kg_m3 if rho_kg_m3 is None else float(rho_kg_m3)
    gamma = af.trim.flight_path_rad if flight_path_rad is None else float(flight_path_rad)
    mc = ModelConstants.from_airframe(af)
    z = np.array([0.05, 0.0, 0.7])
    h = 1e-30
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        r = _residual(z, v, gamma, theta, rho, mc)
        jac = np.empty((3, 3))
        for k in range(3):
            zc = z.astype(complex)
            zc[k] += 1j * h
            jac[:, k] = np.imag(_residual(zc, v, gamma, theta, rho, mc)) / h
        try:
            step = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError:
            raise TrimError("trim Jacobian is singular; no straight-flight equilibrium") from None
        z = z + step
        if not np.all(np.isfinite(z)) or abs(z[0]) > 0.6:
            raise TrimError(f"trim diverged at {v:g} m/s (alpha left +-0.6 rad)")
        if np.max(np.abs(step)) < tol:
            break
    alpha, de, dt = (float(c) for c in z)
    x = _state(alpha, v, gamma).astype(float)
    u = np.array([dt, 0.0, de, 0.0])
    xdot = derivatives(x, u, np.zeros(3), theta, rho, mc)
    expected = np.zeros(12)
    expected[0], expected[2] = v * np.cos(gamma), -v * np.sin(gamma)
    residual = float(np.linalg.norm(xdot - expected))
    if residual > 1e-6:
        raise TrimError(f"trim did not converge at {v:g} m/s (residual {residual:.2e})")
    if not 0.0 <= dt <= 1.0:
        raise TrimError(f"trim needs throttle {dt:.3f} outside 0..1 at {v:g} m/s")
    if abs(de) > af.actuators.surface_max_rad:
        raise TrimError(f"trim needs elevator {de:.3f} rad beyond the surface limit")
    # Upper branch of T(delta_T): thrust must increase with throttle at trim.
    n = dt * mc.max_rev_per_s
    dT_dn = mc.n_props * rho * mc.prop_diameter_m**3 * mc.ct0 * (
        2 * n * mc.prop_diameter_m - x[6] / mc.j0
    )
    if dT_dn <= 0.0:
        raise TrimError(
            f"trim at {v:g} m/s is on the propeller's braking branch (thrust falls with throttle)"
        )
    d = mc.prop_diameter_m
    dthrust_du = -mc.n_props * rho * d**3 * mc.ct0 * n / mc.j0
    return TrimResult(
        x=x,
        u=u,
        airspeed_mps=v,
        rho_kg_m3=rho,
        flight_path_rad=gamma,
        alpha_rad=alpha,
        thrust_N=float(thrust_N(dt, x[6], rho, mc)),
        dthrust_du_r=float(dthrust_du),
        residual_norm=residual,
        iterations=it,
        theta=theta,
    )
