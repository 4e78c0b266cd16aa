"""Truth vehicle: the shared nonlinear model, Eq. (11)-(13), integrated by fixed-step RK4.

`derivatives_fast` is a float-only scalar transcription of `offline_synth.dynamics.derivatives`
(same equations, same order of operations where it matters) with the wind-rate term of the full
Eq. (13c), -R_BI w_dot, that Assumption 1 drops. It exists only for speed (the numpy version
costs ~70 us a call, this one ~10 us); tests/sitl/test_vehicle.py checks that the two agree to
1e-12 on random states, so there is one model. It transcribes Table 5's model (the MTD's:
linear_ct_j propulsion along body x); an airframe or a theta that uses any other term of the
schema (docs/airframe-schema.md: lift and drag, C_m_alpha_dot, the thrust line, other
propulsion) is integrated by `offline_synth.dynamics.derivatives` itself, the same model.

Actuators: first-order lag toward the (limited) command, exact over each step, then held
constant over the RK4 step. The limit is the airframe's actuator map: each surface within its
own deflection limit (and ActuatorConfig.surface_max_rad), mixed surfaces (a V-tail) clipped
surface by surface and un-mixed. The wind is linear over each step (total wind at both ends),
so w(t) and w_dot enter the RK4 stages consistently.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, TABLE5_NAMES, ActuatorMap, Airframe
from offline_synth.dynamics import ModelConstants, derivatives, forces_moments

FloatSeq = Sequence[float] | np.ndarray

# derivatives_fast indexes theta by position: it relies on Table 5's order.
_EXPECTED_ORDER = (
    "CX0", "CXa", "CXa2", "CXde", "CZ0", "CZa", "CZq", "Cm0", "Cma", "Cmq", "Cmde",
    "CYb", "CYp", "CYr", "CYda", "CYdr", "Clb", "Clp", "Clda", "Cnb", "Cnr", "Cnda", "Cndr",
)  # fmt: skip
if tuple(TABLE5_NAMES) != _EXPECTED_ORDER or COEFFICIENT_NAMES[:23] != TABLE5_NAMES:  # pragma: no cover
    raise ImportError("offline_synth.airframe.COEFFICIENT_NAMES changed order; update sitl.vehicle")


@dataclass(frozen=True)
class FastConstants:
    """ModelConstants as plain floats for `derivatives_fast`."""

    mass_kg: float
    I: tuple[tuple[float, float, float], ...]
    Iinv: tuple[tuple[float, float, float], ...]
    chord_m: float
    span_m: float
    area_m2: float
    gravity_mps2: float
    prop_k: float  # n_props * D^3 * ct0
    prop_d_m: float
    j0: float
    max_rev_per_s: float
    model: ModelConstants | None = None  # for the schema's other terms (`derivatives` itself)
    table5: bool = True  # the propulsion is Table 5's model's (linear_ct_j along body x)

    @classmethod
    def from_model(cls, mc: ModelConstants) -> FastConstants:
        def t3(a: np.ndarray) -> tuple[tuple[float, float, float], ...]:
            return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[misc]

        return cls(
            mass_kg=float(mc.mass_kg),
            I=t3(mc.inertia_kg_m2),
            Iinv=t3(mc.inertia_inv),
            chord_m=float(mc.chord_m),
            span_m=float(mc.span_m),
            area_m2=float(mc.area_m2),
            gravity_mps2=float(mc.gravity_mps2),
            prop_k=float(mc.n_props * mc.prop_diameter_m**3 * mc.ct0),
            prop_d_m=float(mc.prop_diameter_m),
            j0=float(mc.j0),
            max_rev_per_s=float(mc.max_rev_per_s),
            model=mc,
            table5=mc.legacy,
        )


def _table5(th: Sequence[float], c: FastConstants) -> bool:
    """True when Table 5's transcription below is the whole model for (theta, constants)."""
    return c.table5 and not any(th[23:])


def _full(x: Sequence[float], u: Sequence[float], w: Sequence[float], wdot: Sequence[float] | None,
          th: Sequence[float], rho: float, c: FastConstants) -> list[float]:
    if c.model is None:  # pragma: no cover - from_model always sets it
        raise ValueError("FastConstants without its ModelConstants cannot integrate schema-2 terms")
    wd = None if wdot is None else np.asarray(wdot, dtype=float)
    f = derivatives(np.asarray(x, dtype=float), np.asarray(u, dtype=float), np.asarray(w, dtype=float),
                    np.asarray(th, dtype=float), rho, c.model, wdot_ned=wd)  # fmt: skip
    return [float(v) for v in f]


def derivatives_fast(
    x: Sequence[float],
    u: Sequence[float],
    w: Sequence[float],
    wdot: Sequence[float],
    th: Sequence[float],
    rho: float,
    c: FastConstants,
) -> list[float]:
    """x_dot of Eq. (13a)-(13d) with the full (13c): ... - R_BI w_dot. Floats only."""
    if not _table5(th, c):
        return _full(x, u, w, wdot, th, rho, c)
    phi, tht, psi = x[3], x[4], x[5]
    ur, vr, wr = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(tht), math.sin(tht)
    cp, sp = math.cos(psi), math.sin(psi)
    # R_IB, Eq. (5)
    r11, r12, r13 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r21, r22, r23 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    r31, r32, r33 = -st, sf * ct, cf * ct
    # Eq. (12) and the non-dimensional rates
    V = math.sqrt(ur * ur + vr * vr + wr * wr)
    alpha = math.atan(wr / ur)
    beta = math.asin(vr / V)
    b, cb = c.span_m, c.chord_m
    ph, qh, rh = p * b / (2 * V), q * cb / (2 * V), r * b / (2 * V)
    dT, da, de, dr = u[0], u[1], u[2], u[3]
    # Eq. (11a)-(11f)
    cx = th[0] + th[1] * alpha + th[2] * alpha**2 + th[3] * de
    cz = th[4] + th[5] * alpha + th[6] * qh
    cm = th[7] + th[8] * alpha + th[9] * qh + th[10] * de
    cy = th[11] * beta + th[12] * ph + th[13] * rh + th[14] * da + th[15] * dr
    cl = th[16] * beta + th[17] * ph + th[18] * da
    cn = th[19] * beta + th[20] * rh + th[21] * da + th[22] * dr
    qs = 0.5 * rho * V**2 * c.area_m2
    n = dT * c.max_rev_per_s
    thrust = c.prop_k * rho * n * (n * c.prop_d_m - ur / c.j0)
    fx, fy, fz = qs * cx + thrust, qs * cy, qs * cz
    ml, mm, mn = qs * b * cl, qs * cb * cm, qs * b * cn
    # Eq. (13a)
    xn = r11 * ur + r12 * vr + r13 * wr + w[0]
    xe = r21 * ur + r22 * vr + r23 * wr + w[1]
    xd = r31 * ur + r32 * vr + r33 * wr + w[2]
    # Eq. (13b)
    tt = st / ct
    phid = p + sf * tt * q + cf * tt * r
    thd = cf * q - sf * r
    psid = sf / ct * q + cf / ct * r
    # Eq. (13c) + the wind-rate term -R_BI w_dot
    g, m = c.gravity_mps2, c.mass_kg
    wn, we, wd = wdot[0], wdot[1], wdot[2]
    udot = (vr * r - wr * q) + g * r31 + fx / m - (r11 * wn + r21 * we + r31 * wd)
    vdot = (wr * p - ur * r) + g * r32 + fy / m - (r12 * wn + r22 * we + r32 * wd)
    wdot_ = (ur * q - vr * p) + g * r33 + fz / m - (r13 * wn + r23 * we + r33 * wd)
    # Eq. (13d): I^-1 ((I w) x w + M)
    I, Ii = c.I, c.Iinv
    h1 = I[0][0] * p + I[0][1] * q + I[0][2] * r
    h2 = I[1][0] * p + I[1][1] * q + I[1][2] * r
    h3 = I[2][0] * p + I[2][1] * q + I[2][2] * r
    m1 = h2 * r - h3 * q + ml
    m2 = h3 * p - h1 * r + mm
    m3 = h1 * q - h2 * p + mn
    pd = Ii[0][0] * m1 + Ii[0][1] * m2 + Ii[0][2] * m3
    qd = Ii[1][0] * m1 + Ii[1][1] * m2 + Ii[1][2] * m3
    rd = Ii[2][0] * m1 + Ii[2][1] * m2 + Ii[2][2] * m3
    return [xn, xe, xd, phid, thd, psid, udot, vdot, wdot_, pd, qd, rd]


def specific_force_body(
    x: Sequence[float], u: Sequence[float], th: Sequence[float], rho: float, c: FastConstants
) -> tuple[float, float, float]:
    """Aerodynamic + propulsive force over mass in body axes (m/s^2): what an accelerometer
    measures (Eq. (10)-(11))."""
    if not _table5(th, c):
        assert c.model is not None
        f, _ = forces_moments(np.asarray(x, dtype=float), np.asarray(u, dtype=float),
                              np.asarray(th, dtype=float), rho, c.model)  # fmt: skip
        return (float(f[0]) / c.mass_kg, float(f[1]) / c.mass_kg, float(f[2]) / c.mass_kg)
    ur, vr, wr = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    V = math.sqrt(ur * ur + vr * vr + wr * wr)
    alpha = math.atan(wr / ur)
    beta = math.asin(vr / V)
    b, cb = c.span_m, c.chord_m
    ph, qh, rh = p * b / (2 * V), q * cb / (2 * V), r * b / (2 * V)
    dT, da, de, dr = u[0], u[1], u[2], u[3]
    cx = th[0] + th[1] * alpha + th[2] * alpha**2 + th[3] * de
    cz = th[4] + th[5] * alpha + th[6] * qh
    cy = th[11] * beta + th[12] * ph + th[13] * rh + th[14] * da + th[15] * dr
    qs = 0.5 * rho * V**2 * c.area_m2
    n = dT * c.max_rev_per_s
    thrust = c.prop_k * rho * n * (n * c.prop_d_m - ur / c.j0)
    m = c.mass_kg
    return ((qs * cx + thrust) / m, qs * cy / m, qs * cz / m)


@dataclass(frozen=True)
class ActuatorConfig:
    """First-order lag time constants (s) and limits. A time constant of 0 means no lag.

    `surface_max_rad` caps every surface; each is also held within its own limit from the
    airframe's actuator map (`Vehicle.limit`)."""

    throttle_tau_s: float = 0.10
    surface_tau_s: float = 0.04
    throttle_min: float = 0.0
    throttle_max: float = 1.0
    surface_max_rad: float = 0.35


class Vehicle:
    """Truth state x (12, Eq. (15)), actuator positions u_act (4) and the RK4 step."""

    def __init__(
        self,
        af: Airframe,
        theta: np.ndarray,
        x0: FloatSeq,
        u0: FloatSeq,
        *,
        rho_kg_m3: float | None = None,
        actuators: ActuatorConfig | None = None,
    ) -> None:
        self.theta = tuple(float(v) for v in theta)
        self.rho = float(af.trim.rho_kg_m3 if rho_kg_m3 is None else rho_kg_m3)
        self.c = FastConstants.from_model(ModelConstants.from_airframe(af))
        self.act = actuators or ActuatorConfig(surface_max_rad=af.actuators.surface_max_rad)
        self.amap: ActuatorMap = af.actuators
        self.x = [float(v) for v in x0]
        self.u_act = self.limit([float(v) for v in u0])

    def limit(self, u: FloatSeq) -> list[float]:
        """The command within the throttle range and every surface's limit (the actuator map's,
        capped by ActuatorConfig.surface_max_rad; a mixed surface clipped and un-mixed)."""
        a = self.act
        da, de, dr = self.amap.limit_surfaces(u, a.surface_max_rad)
        return [min(max(u[0], a.throttle_min), a.throttle_max), da, de, dr]

    def _actuate(self, u_cmd: FloatSeq, dt: float) -> None:
        cmd = self.limit(u_cmd)
        taus = (self.act.throttle_tau_s, self.act.surface_tau_s, self.act.surface_tau_s,
                self.act.surface_tau_s)  # fmt: skip
        for i in range(4):
            tau = taus[i]
            k = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)
            self.u_act[i] += k * (cmd[i] - self.u_act[i])

    def step(
        self,
        u_cmd: FloatSeq,
        w0: Sequence[float],
        w1: Sequence[float],
        dt: float,
    ) -> None:
        """Advance dt with the wind linear from w0 (start) to w1 (end) of the step."""
        self._actuate(u_cmd, dt)
        wd = [(w1[i] - w0[i]) / dt for i in range(3)]
        wm = [0.5 * (w0[i] + w1[i]) for i in range(3)]
        u, th, rho, c = self.u_act, self.theta, self.rho, self.c
        x = self.x
        k1 = derivatives_fast(x, u, w0, wd, th, rho, c)
        x2 = [x[i] + 0.5 * dt * k1[i] for i in range(12)]
        k2 = derivatives_fast(x2, u, wm, wd, th, rho, c)
        x3 = [x[i] + 0.5 * dt * k2[i] for i in range(12)]
        k3 = derivatives_fast(x3, u, wm, wd, th, rho, c)
        x4 = [x[i] + dt * k3[i] for i in range(12)]
        k4 = derivatives_fast(x4, u, w1, wd, th, rho, c)
        self.x = [x[i] + dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(12)]
        # keep the heading in (-pi, pi]
        psi = self.x[5]
        if psi > math.pi or psi <= -math.pi:
            self.x[5] = math.atan2(math.sin(psi), math.cos(psi))

    # ---- derived quantities (truth)
    @property
    def airspeed_mps(self) -> float:
        x = self.x
        return math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2)

    def velocity_ned(self, w: Sequence[float]) -> tuple[float, float, float]:
        """Inertial velocity (Eq. (13a)): R_IB v_r + w."""
        k = derivatives_fast(self.x, self.u_act, w, (0.0, 0.0, 0.0), self.theta, self.rho, self.c)
        return (k[0], k[1], k[2])

    def specific_force_body(self) -> tuple[float, float, float]:
        return specific_force_body(self.x, self.u_act, self.theta, self.rho, self.c)
