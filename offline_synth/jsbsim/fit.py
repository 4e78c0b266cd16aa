"""A windgpc airframe (docs/airframe-schema.md, schema 2) fitted to a JSBSim model's own forces.

Issue #15 item 3. Reading coefficient names off a JSBSim XML gives the wrong aircraft (the
Rascal110 states lift, drag and side force in wind axes about a reference point 0.0254 m aft
of and 0.1016 m below the CG), so nothing here reads the aerodynamics: every coefficient is a
least-squares fit of what JSBSim itself computes, through the frozen-airframe evaluator
(`JsbsimAircraft.evaluate`: forces and moments about the CG at any state, the propeller settled).

1. The centre: the flown trim (`flown_trim.trim_by_flying`: straight and level in still air at
   the model's cruise airspeed), with beta = p = q = r = delta_a = delta_r = 0.
2. The aerodynamic design (`AERO_DESIGN`): the centre, then one variable at a time at -2h, -h,
   +h, +2h: alpha (h = 0.5 deg), beta (1 deg), p^ and r^ (0.01), q^ (0.005), delta_e,
   delta_a, delta_r (1 deg), the airspeed (1 m/s) and the bank angle (30 deg; it moves only
   gravity, so w_dot and with it alpha_dot, which separates C_m_alpha_dot from C_mq). Local:
   +-1 deg of alpha stays clear of the Rascal110's kink at alpha = 0 and spans at most two
   cells of the Talon's tables (breakpoints 1.6 deg apart).
3. Non-dimensional (SI, body FRD, moments about the CG; the model's own S, b, c-bar):
   C_F = F_aero / (q S), C_l = L / (q S b), C_m = M / (q S c), C_n = N / (q S b),
   q = rho V^2 / 2; p^ = p b / 2V, q^ = q c / 2V, r^ = r b / 2V, alpha_dot^ = alpha_dot c / 2V
   with alpha_dot = (u w_dot - w u_dot) / (u^2 + w^2) from the evaluator's accelerations
   (what JSBSim's own aero/alphadot-rad_sec is).
4. Least squares, per output, in windgpc's body-axis terms (offline_synth.dynamics):
     C_X = CX0 + CXa a + CXa2 a^2 + CXde de + CXq q^            - CDb2 b^2 cos a
     C_Z = CZ0 + CZa a + CZde de + CZq q^                       - CDb2 b^2 sin a
     C_m = Cm0 + Cma a + Cmq q^ + Cmde de + Cmad alpha_dot^
     C_Y = CY0 + CYb b + CYp p^ + CYr r^ + CYda da + CYdr dr     (C_l, C_n alike)
   C_X and C_Z without CDb2 on the points without sideslip first, then CDb2 (the drag due to
   sideslip, shared by both) on the sideslip points' residuals of both (`fit_aero`).
5. Propulsion: a grid of throttle (centre +-0.02, +-0.04) x airspeed (+-1, +-2 m/s) at the
   trim alpha. `electric` (default; JSBSim's electric engine is a constant-power motor): per
   propeller T = rho (ct0 D^4 n^2 + ct1 D^3 n v + ct2 D^2 v^2) and
   Q = rho (cp0 D^5 n^2 + cp1 D^4 n v + cp2 D^3 v^2) / 2 pi by least squares on the
   evaluator's rpm n, thrust T and torque Q (its roll moment), then max_power_W = the least
   squares of 2 pi n Q = delta_T P_max. The propeller's diameter D is the thruster file's
   (geometry; only ct_k D^(4-k) and cp_k D^(5-k) matter, so D fixes the scale of ct and cp
   only). `table`: the grid's thrust and torque as a thrust_table. The thrust line: its angle
   from the force's direction, its offset from the moments (M_y = z F_x - x F_z, M_z = -y F_x;
   x along the line is not observable and is 0); spin from the sign of the torque's roll.
6. Each coefficient's sigma: max(fraction |mean|, fraction floor, the fit's standard error)
   (defaults 20 %, floor 0.01: a near-zero coefficient gets 0.002), Gaussian. A mean within
   1e-9 of zero (the round-off of a symmetric model's asymmetries) is written 0.
7. Each fit's residual: the RMS over the design of (JSBSim's coefficient - windgpc's own
   `aero_coefficients` of the fitted file) over the range of JSBSim's coefficient on the
   design; for thrust and torque the same of the file's `thrust_torque` (fit_toml.residuals).

Mass, inertia and geometry are the loader's (JSBSim's own numbers); the airspeed is the flown
trim's, the density and gravity the evaluator's at the centre (gravity: its acceleration minus
its specific force at zero rates, i.e. JSBSim's gravity less the Earth's centripetal term).
The actuator map is the default PWM map (offline_synth.jsbsim.mixing, the one sitl's JSBSim
engine writes), or outputs given.
The TOML text, the residuals and the command are offline_synth.jsbsim.fit_toml's.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from offline_synth.errors import ConfigError
from offline_synth.jsbsim.flown_trim import FlownTrim, trim_by_flying
from offline_synth.jsbsim.mixing import PwmChannel, PwmMap
from offline_synth.jsbsim.model import FlightState, JsbsimAircraft, Readout

_DEG = math.pi / 180.0
PROPULSION_CHOICES = ("electric", "table")


@dataclass(frozen=True)
class Offset:
    """One design point: offsets from the centre (rad, non-dimensional rates, m/s, 1)."""

    alpha_rad: float = 0.0
    beta_rad: float = 0.0
    p_hat: float = 0.0
    q_hat: float = 0.0
    r_hat: float = 0.0
    da_rad: float = 0.0
    de_rad: float = 0.0
    dr_rad: float = 0.0
    airspeed_mps: float = 0.0
    bank_rad: float = 0.0
    throttle: float = 0.0


DESIGN_STEPS = {
    "alpha_rad": 0.5 * _DEG,
    "beta_rad": 1.0 * _DEG,
    "p_hat": 0.01,
    "q_hat": 0.005,
    "r_hat": 0.01,
    "de_rad": 1.0 * _DEG,
    "da_rad": 1.0 * _DEG,
    "dr_rad": 1.0 * _DEG,
    "airspeed_mps": 1.0,
    "bank_rad": 30.0 * _DEG,
}
#: Module docstring, 2.: the centre, then each variable at -2h, -h, +h, +2h.
AERO_DESIGN: tuple[Offset, ...] = (
    Offset(),
    *(Offset(**{k: m * h}) for k, h in DESIGN_STEPS.items() for m in (-2.0, -1.0, 1.0, 2.0)),
)
ZERO_BELOW = 1e-9  # |mean| below this is written 0 (round-off of a symmetric model)
PROP_THROTTLE_STEPS = (-0.04, -0.02, 0.0, 0.02, 0.04)
PROP_AIRSPEED_STEPS = (-2.0, -1.0, 0.0, 1.0, 2.0)


@dataclass(frozen=True)
class FitOptions:
    sigma_fraction: float = 0.2
    sigma_floor: float = 0.01
    propulsion: str = "electric"  # electric | table
    outputs: tuple[int, ...] | None = None  # aileron, elevator (or left ruddervator), rudder, motors

    def check(self) -> None:
        if not (0.0 < self.sigma_fraction <= 1.0):
            raise ConfigError(f"--sigma-fraction must be in (0, 1], got {self.sigma_fraction:g}")
        if not (0.0 <= self.sigma_floor <= 1.0):
            raise ConfigError(f"--sigma-floor must be in [0, 1], got {self.sigma_floor:g}")
        if self.propulsion not in PROPULSION_CHOICES:
            raise ConfigError(f"--propulsion must be one of {', '.join(PROPULSION_CHOICES)}")


@dataclass(frozen=True)
class Centre:
    """The fit's centre: the flown trim (SI)."""

    airspeed_mps: float
    alpha_rad: float
    throttle: float
    elevator_rad: float
    altitude_m: float
    rho_kg_m3: float
    gravity_mps2: float


@dataclass(frozen=True)
class FittedCoefficient:
    name: str
    mean: float
    std_error: float  # the least squares' own standard error
    sigma: float  # the rule of the module docstring, 6.


@dataclass(frozen=True)
class FittedPropulsion:
    """The [propulsion] table's values (docs/airframe-schema.md) and the grid they came from."""

    model: str  # electric | thrust_table
    n_props: int
    diameter_m: float
    ct: tuple[float, ...]
    cp: tuple[float, ...]
    max_power_W: float
    thrust_angle_rad: float
    thrust_offset_m: tuple[float, float, float]
    spin: float
    table_throttle: tuple[float, ...] = ()
    table_airspeed_mps: tuple[float, ...] = ()
    table_thrust_N: tuple[tuple[float, ...], ...] = ()
    table_torque_Nm: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class AeroSamples:
    """The design's regressors and JSBSim's coefficients (one row per design point)."""

    alpha_rad: np.ndarray
    beta_rad: np.ndarray
    p_hat: np.ndarray
    q_hat: np.ndarray
    r_hat: np.ndarray
    alpha_dot_hat: np.ndarray
    inputs: np.ndarray  # (n, 4): dT, da, de, dr
    coefficients: np.ndarray  # (n, 6): C_X, C_Y, C_Z, C_l, C_m, C_n


@dataclass(frozen=True)
class PropSamples:
    throttle: np.ndarray
    axial_mps: np.ndarray
    rev_per_s: np.ndarray
    thrust_N: np.ndarray  # per propeller
    torque_Nm: np.ndarray  # per propeller
    force_body_N: np.ndarray  # (n, 3), total
    moment_body_Nm: np.ndarray  # (n, 3), total


@dataclass(frozen=True)
class JsbsimFit:
    """Everything `airframe --from-jsbsim` writes (fit_toml.airframe_toml)."""

    aircraft: str
    directory: str
    files_sha256: str
    jsbsim_version: str
    flown: FlownTrim
    centre: Centre
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float, float]  # Ixx, Iyy, Izz, Ixz
    products_ignored_kg_m2: tuple[float, float]  # Ixy, Iyz (windgpc's tensor has no place)
    chord_m: float
    span_m: float
    area_m2: float
    coefficients: tuple[FittedCoefficient, ...]
    propulsion: FittedPropulsion
    pwm_map: PwmMap
    options: FitOptions
    aero: AeroSamples = field(repr=False)
    prop: PropSamples = field(repr=False)
    n_evaluations: int = 0


# ------------------------------------------------------------------ states and evaluations


def design_state(c: Centre, o: Offset, span_m: float, chord_m: float) -> FlightState:
    """Level through the air (pitch = alpha), heading north, at the centre's altitude."""
    v = c.airspeed_mps + o.airspeed_mps
    a, b = c.alpha_rad + o.alpha_rad, o.beta_rad
    vel = (v * math.cos(a) * math.cos(b), v * math.sin(b), v * math.sin(a) * math.cos(b))
    rates = (o.p_hat * 2 * v / span_m, o.q_hat * 2 * v / chord_m, o.r_hat * 2 * v / span_m)
    return FlightState((0.0, 0.0, -c.altitude_m), (o.bank_rad, a, 0.0), vel, rates)


def design_inputs(c: Centre, o: Offset) -> tuple[float, float, float, float]:
    return (c.throttle + o.throttle, o.da_rad, c.elevator_rad + o.de_rad, o.dr_rad)


def _air_data(r: Readout, span_m: float, chord_m: float) -> tuple[float, ...]:
    """(alpha, beta, p^, q^, r^, alpha_dot^, qbar) of a readout (module docstring, 3.)."""
    u, v, w = r.velocity_air_body_mps
    ud, _, wd = r.accel_body_mps2
    vt = math.sqrt(u * u + v * v + w * w)
    alpha, beta = math.atan(w / u), math.asin(v / vt)
    p, q, rr = r.rates_body_radps
    alpha_dot = (u * wd - w * ud) / (u * u + w * w)
    return (
        alpha,
        beta,
        p * span_m / (2 * vt),
        q * chord_m / (2 * vt),
        rr * span_m / (2 * vt),
        alpha_dot * chord_m / (2 * vt),
        0.5 * r.rho_kg_m3 * vt * vt,
    )


def aero_samples(ac: JsbsimAircraft, c: Centre, design: Sequence[Offset] = AERO_DESIGN) -> AeroSamples:
    """Evaluate the design and non-dimensionalise JSBSim's aerodynamic forces and moments."""
    info = ac.info
    b, cb, s = info.span_m, info.chord_m, info.wing_area_m2
    rows, inputs, coefs = [], [], []
    for o in design:
        u = design_inputs(c, o)
        r = ac.evaluate(design_state(c, o, b, cb), u)
        alpha, beta, ph, qh, rh, adh, qbar = _air_data(r, b, cb)
        f, m = r.force_aero_body_N, r.moment_aero_body_Nm
        qs = qbar * s
        rows.append((alpha, beta, ph, qh, rh, adh))
        inputs.append(u)
        coefs.append((f[0] / qs, f[1] / qs, f[2] / qs, m[0] / (qs * b), m[1] / (qs * cb), m[2] / (qs * b)))
    a = np.array(rows)
    return AeroSamples(
        a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], np.array(inputs), np.array(coefs)
    )


def prop_samples(ac: JsbsimAircraft, c: Centre) -> PropSamples:
    """The throttle x airspeed grid (module docstring, 5.), at the trim alpha, zero rates."""
    n = max(ac.info.n_motors, 1)
    rows, forces, moments = [], [], []
    for dv in PROP_AIRSPEED_STEPS:
        for dt in PROP_THROTTLE_STEPS:
            o = Offset(airspeed_mps=dv, throttle=dt)
            r = ac.evaluate(design_state(c, o, ac.info.span_m, ac.info.chord_m), design_inputs(c, o))
            f, m = r.force_prop_body_N, r.moment_prop_body_Nm
            rows.append((c.throttle + dt, r.velocity_air_body_mps[0], r.rpm / 60.0))
            forces.append(f)
            moments.append(m)
    a, fa, ma = np.array(rows), np.array(forces), np.array(moments)
    return PropSamples(
        a[:, 0], a[:, 1], a[:, 2], np.linalg.norm(fa, axis=1) / n, np.abs(ma[:, 0]) / n, fa, ma
    )


# ------------------------------------------------------------------ least squares


def _lstsq(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(coefficients, standard errors): s^2 (X'X)^-1 with s^2 = RSS / (n - k)."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ coef
    dof = max(X.shape[0] - X.shape[1], 1)
    cov = float(res @ res) / dof * np.linalg.pinv(X.T @ X)
    return coef, np.sqrt(np.maximum(np.diag(cov), 0.0))


def fit_aero(s: AeroSamples) -> dict[str, tuple[float, float]]:
    """{name: (mean, standard error)} of module docstring, 4."""
    a, b = s.alpha_rad, s.beta_rad
    da, de, dr = s.inputs[:, 1], s.inputs[:, 2], s.inputs[:, 3]
    one = np.ones_like(a)
    out: dict[str, tuple[float, float]] = {}
    # C_X and C_Z on the points without sideslip, then CDb2 (shared by both) on the residuals
    # of the sideslip points: JSBSim's drag due to sideslip may be |beta|-shaped (the
    # Rascal110's table), which a beta^2 term fitted with the rest would bend into CX0.
    flat = np.abs(b) < 1e-9
    residual = []
    for col, names, cols in (
        (0, ("CX0", "CXa", "CXa2", "CXde", "CXq"), (one, a, a * a, de, s.q_hat)),
        (2, ("CZ0", "CZa", "CZde", "CZq"), (one, a, de, s.q_hat)),
    ):
        X = np.column_stack(cols)
        coef, se = _lstsq(X[flat], s.coefficients[flat, col])
        out.update({n: (float(c), float(e)) for n, c, e in zip(names, coef, se, strict=True)})
        residual.append((s.coefficients[:, col] - X @ coef)[~flat])
    bb, ca, sa = (b * b)[~flat], np.cos(a)[~flat], np.sin(a)[~flat]
    coef, se = _lstsq(np.concatenate([-bb * ca, -bb * sa])[:, None], np.concatenate(residual))
    out["CDb2"] = (float(coef[0]), float(se[0]))
    coef, se = _lstsq(np.column_stack([one, a, s.q_hat, de, s.alpha_dot_hat]), s.coefficients[:, 4])
    for k, name in enumerate(("Cm0", "Cma", "Cmq", "Cmde", "Cmad")):
        out[name] = (float(coef[k]), float(se[k]))
    lat = np.column_stack([one, b, s.p_hat, s.r_hat, da, dr])
    for col, axis in ((1, "CY"), (3, "Cl"), (5, "Cn")):
        coef, se = _lstsq(lat, s.coefficients[:, col])
        for k, suffix in enumerate(("0", "b", "p", "r", "da", "dr")):
            out[axis + suffix] = (float(coef[k]), float(se[k]))
    return out


def thruster_diameter_m(directory: str | Path) -> float | None:
    """The first propeller's diameter (m) from the model's propulsion and thruster files, or None."""
    d = Path(directory)

    def parse(p: Path) -> ET.Element | None:
        try:
            return ET.parse(p).getroot() if p.is_file() else None
        except (OSError, ET.ParseError):
            return None

    root = parse(d / f"{d.name}.xml")
    prop = root.find("propulsion") if root is not None else None
    if prop is not None and prop.get("file"):
        name = str(prop.get("file"))
        prop = parse(d / (name if name.endswith(".xml") else name + ".xml"))
    thr = prop.find(".//thruster") if prop is not None else None
    if thr is None or not thr.get("file"):
        return None
    name = str(thr.get("file"))
    name = name if name.endswith(".xml") else name + ".xml"
    el = next((e for e in (parse(d / "Engines" / name), parse(d / name)) if e is not None), None)
    dia = el.find("diameter") if el is not None else None
    if dia is None or not (dia.text or "").strip():
        return None
    unit = (dia.get("unit") or "IN").upper()
    scale = {"IN": 0.0254, "FT": 0.3048, "M": 1.0, "CM": 0.01, "MM": 0.001}.get(unit)
    return None if scale is None else float(dia.text.split()[0]) * scale  # type: ignore[union-attr]


def fit_propulsion(
    ps: PropSamples, rho: float, n_props: int, model: str, diameter_m: float | None
) -> FittedPropulsion:
    """Module docstring, 5."""
    f, m = ps.force_body_N, ps.moment_body_Nm
    eps = float(np.mean(np.arctan2(-f[:, 2], f[:, 0])))
    # moment of a force T e_T through r: M_y = z F_x - x F_z, M_z = x F_y - y F_x (x = 0 here)
    z_off = float(np.sum(m[:, 1] * f[:, 0]) / np.sum(f[:, 0] ** 2))
    y_off = float(-np.sum(m[:, 2] * f[:, 0]) / np.sum(f[:, 0] ** 2))
    roll = float(np.mean(m[:, 0]))
    spin = 0.0 if abs(roll) < 1e-9 else -math.copysign(1.0, roll)  # M_x = -spin Q
    base = FittedPropulsion("", n_props, 0.0, (), (), 0.0, eps, (0.0, y_off, z_off), spin)
    if model == "table":
        thr = tuple(float(t) for t in np.unique(np.round(ps.throttle, 12)))
        air = tuple(float(v) for v in np.unique(np.round(ps.axial_mps, 9)))
        shape = (len(air), len(thr))  # the grid runs throttle fastest (prop_samples)
        t_grid = ps.thrust_N.reshape(shape).T
        q_grid = ps.torque_Nm.reshape(shape).T
        return replace(
            base,
            model="thrust_table",
            table_throttle=thr,
            table_airspeed_mps=air,
            table_thrust_N=tuple(tuple(float(v) for v in row) for row in t_grid),
            table_torque_Nm=tuple(tuple(float(v) for v in row) for row in q_grid),
        )
    if diameter_m is None or diameter_m <= 0.0:
        raise ConfigError("no propeller diameter in the model's thruster file: use --propulsion table")
    d, n, v = diameter_m, ps.rev_per_s, ps.axial_mps
    ct, _ = _lstsq(rho * np.column_stack([d**4 * n * n, d**3 * n * v, d**2 * v * v]), ps.thrust_N)
    cp, _ = _lstsq(
        rho * np.column_stack([d**5 * n * n, d**4 * n * v, d**3 * v * v]) / (2 * math.pi), ps.torque_Nm
    )
    power = 2 * math.pi * n * ps.torque_Nm
    p_max = float(np.sum(ps.throttle * power) / np.sum(ps.throttle**2))
    if cp[0] <= 0.0 or p_max <= 0.0:
        raise ConfigError("the propeller's power fit is not a constant-power motor: use --propulsion table")
    return replace(
        base,
        model="electric",
        diameter_m=d,
        ct=tuple(float(c) for c in ct),
        cp=tuple(float(c) for c in cp),
        max_power_W=p_max,
    )


def sigma_of(mean: float, std_error: float, opts: FitOptions) -> float:
    """Module docstring, 6.: max(fraction |mean|, fraction floor, standard error)."""
    return max(opts.sigma_fraction * max(abs(mean), opts.sigma_floor), std_error)


def pwm_map_with_outputs(base: PwmMap, outputs: tuple[int, ...] | None) -> PwmMap:
    """The default map with its outputs renumbered: aileron, elevator (left ruddervator), rudder
    (right ruddervator), then the motors, in that order."""
    if outputs is None:
        return base
    if len(outputs) != len(base.channels) or len(set(outputs)) != len(outputs):
        names = ", ".join(ch.name for ch in base.channels)
        raise ConfigError(
            f"--channels needs {len(base.channels)} distinct outputs ({names}), got "
            f"{','.join(map(str, outputs))}"
        )
    if any(not 1 <= k <= 16 for k in outputs):
        raise ConfigError(f"--channels: outputs are 1..16, got {','.join(map(str, outputs))}")
    chans: list[PwmChannel] = [replace(ch, output=k) for ch, k in zip(base.channels, outputs, strict=True)]
    return replace(base, channels=tuple(chans))


def jsbsim_version() -> str:
    try:
        from importlib.metadata import version

        return version("jsbsim")
    except Exception:  # not installed as a distribution
        return "unknown"


def fit_jsbsim(ac: JsbsimAircraft, opts: FitOptions, flown: FlownTrim | None = None) -> JsbsimFit:
    """Fly the trim (unless given), evaluate the designs, fit (module docstring)."""
    opts.check()
    info = ac.info
    flown = trim_by_flying(ac) if flown is None else flown
    c0 = Centre(
        flown.airspeed_mps,
        flown.alpha_rad,
        flown.throttle,
        flown.elevator_rad,
        flown.altitude_m,
        flown.rho_kg_m3,
        9.80665,
    )
    r0 = ac.evaluate(design_state(c0, Offset(), info.span_m, info.chord_m), design_inputs(c0, Offset()))
    g_body = np.array(r0.accel_body_mps2) - np.array(r0.specific_force_body_mps2)  # zero rates
    centre = replace(c0, gravity_mps2=float(np.linalg.norm(g_body)), rho_kg_m3=r0.rho_kg_m3)
    aero = aero_samples(ac, centre)
    prop = prop_samples(ac, centre)
    fitted = fit_aero(aero)
    # a mean within 1e-9 of 0 is JSBSim's round-off (a symmetric model's asymmetries): written 0
    fitted = {k: (0.0 if abs(mean) < ZERO_BELOW else mean, se) for k, (mean, se) in fitted.items()}
    coefs = tuple(
        FittedCoefficient(k, mean, se, sigma_of(mean, se, opts)) for k, (mean, se) in fitted.items()
    )
    propulsion = fit_propulsion(
        prop, centre.rho_kg_m3, max(info.n_motors, 1), opts.propulsion, thruster_diameter_m(info.directory)
    )
    inertia = info.inertia_body_kg_m2
    return JsbsimFit(
        aircraft=info.name,
        directory=info.directory,
        files_sha256=info.files_sha256,
        jsbsim_version=jsbsim_version(),
        flown=flown,
        centre=centre,
        mass_kg=info.mass_kg,
        # loader: the inertia/i..-slugs_ft2 properties, Ixz as JSBSim's positive product
        inertia_kg_m2=(inertia[0][0], inertia[1][1], inertia[2][2], inertia[0][2] + 0.0),
        products_ignored_kg_m2=(inertia[0][1] + 0.0, inertia[1][2] + 0.0),
        chord_m=info.chord_m,
        span_m=info.span_m,
        area_m2=info.wing_area_m2,
        coefficients=coefs,
        propulsion=propulsion,
        pwm_map=pwm_map_with_outputs(info.pwm_map(), opts.outputs),
        options=opts,
        aero=aero,
        prop=prop,
        n_evaluations=1 + len(AERO_DESIGN) + len(PROP_THROTTLE_STEPS) * len(PROP_AIRSPEED_STEPS),
    )
