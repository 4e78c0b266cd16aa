"""The airframe TOML of a JSBSim fit (offline_synth.jsbsim.fit), its residuals and its trim.

`build_airframe(fit, command)` writes the schema-2 text (docs/airframe-schema.md), reads it back
with offline_synth.airframe.parse_airframe (so the numbers checked are the file's), computes
each fit's residual with windgpc's own model of that file (offline_synth.dynamics:
`aero_coefficients`, `thrust_torque`) against JSBSim's evaluations, trims it
(offline_synth.trim), and returns the final text with all of that in its header comment.
The text has no date or host in it: the same model and options give the same bytes (the
airframe's identity in a gain file is its SHA-256).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe, parse_airframe
from offline_synth.dynamics import ModelConstants, aero_coefficients, thrust_torque
from offline_synth.errors import ConfigError
from offline_synth.jsbsim.fit import (
    AERO_DESIGN,
    DESIGN_STEPS,
    PROP_AIRSPEED_STEPS,
    PROP_THROTTLE_STEPS,
    FitOptions,
    JsbsimFit,
    fit_jsbsim,
)
from offline_synth.jsbsim.model import load_aircraft
from offline_synth.trim import TrimResult, trim

AERO_OUTPUTS = ("C_X", "C_Y", "C_Z", "C_l", "C_m", "C_n")
SIGMA_RULE = (
    "sigma = max(fraction |mean|, fraction floor, the fit's standard error), Gaussian "
    "(fraction {f:g}, floor {fl:g})"
)


@dataclass(frozen=True)
class Residuals:
    """RMS of (JSBSim - the fitted file) over the range of JSBSim's values on the design (1)."""

    aero: dict[str, float]  # C_X .. C_n
    thrust: float
    torque: float

    def items(self) -> list[tuple[str, float]]:
        return [*self.aero.items(), ("thrust", self.thrust), ("torque", self.torque)]

    def line(self) -> str:
        return ", ".join(f"{k} {100 * v:.2f} %" for k, v in self.items())


def _rel_rms(jsb: np.ndarray, model: np.ndarray) -> float:
    span = float(np.max(jsb) - np.min(jsb))
    rms = float(np.sqrt(np.mean((jsb - model) ** 2)))
    return rms / span if span > 0 else (0.0 if rms == 0 else math.inf)


def residuals(fit: JsbsimFit, af: Airframe) -> Residuals:
    """Module docstring: each fit's residual, with windgpc's own model of the file."""
    s, theta = fit.aero, af.theta_mean
    model = np.array(
        [
            aero_coefficients(
                s.alpha_rad[i],
                s.beta_rad[i],
                s.p_hat[i],
                s.q_hat[i],
                s.r_hat[i],
                s.inputs[i],
                theta,
                s.alpha_dot_hat[i],
            )
            for i in range(s.alpha_rad.size)
        ],
        dtype=float,
    )
    aero = {k: _rel_rms(s.coefficients[:, j], model[:, j]) for j, k in enumerate(AERO_OUTPUTS)}
    mc = ModelConstants.from_airframe(af)
    p = fit.prop
    tq = (
        np.array(
            [
                thrust_torque(p.throttle[i], p.axial_mps[i], fit.centre.rho_kg_m3, mc)
                for i in range(p.throttle.size)
            ],
            dtype=float,
        )
        / af.propulsion.n_props
    )
    return Residuals(aero, _rel_rms(p.thrust_N, tq[:, 0]), _rel_rms(p.torque_Nm, tq[:, 1]))


def _num(x: float) -> str:
    """Six significant digits, always a TOML float."""
    v = float(f"{x:.6g}")
    return repr(v + 0.0)


def _list(xs: tuple[float, ...]) -> str:
    return "[" + ", ".join(_num(x) for x in xs) + "]"


def _body(fit: JsbsimFit) -> str:
    """The file's tables (no header)."""
    ixx, iyy, izz, ixz = fit.inertia_kg_m2
    by_name = {c.name: c for c in fit.coefficients}
    lines = [
        "schema = 2",
        f'name = "{fit.aircraft}"',
        f'description = "JSBSim model {fit.aircraft}, fitted to its own forces and moments '
        f'(python -m offline_synth airframe --from-jsbsim)"',
        "",
        "[mass_properties]            # the JSBSim model's (about its CG, body axes)",
        f"mass_kg = {_num(fit.mass_kg)}",
        f"Ixx_kg_m2 = {_num(ixx)}",
        f"Iyy_kg_m2 = {_num(iyy)}",
        f"Izz_kg_m2 = {_num(izz)}",
        f"Ixz_kg_m2 = {_num(ixz)}",
        "",
        "[geometry]                   # the JSBSim model's metrics: c-bar, b, S",
        f"chord_m = {_num(fit.chord_m)}",
        f"span_m = {_num(fit.span_m)}",
        f"area_m2 = {_num(fit.area_m2)}",
        "",
        "# mean: the least-squares fit; std: the sigma rule above; se: the fit's standard error",
        "[coefficients]",
    ]
    for name in COEFFICIENT_NAMES:
        if name in by_name:
            c = by_name[name]
            lines.append(
                f'{name:<4} = {{ mean = {_num(c.mean)}, std = {_num(c.sigma)}, family = "gaussian" }}'
                f"  # se {c.std_error:.2g}"
            )
    p = fit.propulsion
    lines += ["", "[propulsion]", f'model = "{p.model}"', f"n_props = {p.n_props}"]
    if p.model == "electric":
        lines += [
            f"diameter_m = {_num(p.diameter_m)}          # the thruster file's",
            f"ct = {_list(p.ct)}",
            f"cp = {_list(p.cp)}",
            f"max_power_W = {_num(p.max_power_W)}",
        ]
    else:
        lines += [
            f"throttle = {_list(p.table_throttle)}",
            f"airspeed_mps = {_list(p.table_airspeed_mps)}",
            "thrust_N = [" + ", ".join(_list(r) for r in p.table_thrust_N) + "]",
            "torque_Nm = [" + ", ".join(_list(r) for r in p.table_torque_Nm) + "]",
        ]
    eps = p.thrust_angle_rad if abs(p.thrust_angle_rad) > 1e-9 else 0.0
    off = tuple(v if abs(v) > 1e-9 else 0.0 for v in p.thrust_offset_m)
    lines += [
        f"thrust_angle_rad = {_num(eps)}",
        f"thrust_offset_m = {_list(off)}  # from the CG, body FRD",
        f"spin = {int(p.spin)}",
    ]
    m = fit.pwm_map
    motors = [ch.output for ch in m.channels if ch.limit_rad <= 0.0]
    lines += [
        "",
        "# the PWM map sitl's JSBSim engine writes (offline_synth.jsbsim.mixing.default_pwm_map)"
        if fit.options.outputs is None
        else "# the default PWM map on the outputs given (--channels)",
        "[actuators]",
        f"throttle = {motors}",
        f"pwm_min_us = {_num(m.pwm_min_us)}",
        f"pwm_max_us = {_num(m.pwm_max_us)}",
        f"pwm_center_us = {_num(m.pwm_center_us)}",
    ]
    for ch in m.channels:
        if ch.limit_rad <= 0.0:
            continue
        mix = ", ".join(
            f"{k} = {_num(v)}"
            for k, v in zip(("aileron", "elevator", "rudder"), ch.mix[1:], strict=True)
            if v != 0.0
        )
        lines += [
            "",
            "[[actuators.surface]]",
            f'name = "{ch.name}"        # JSBSim {", ".join(ch.surfaces)}',
            f"outputs = [{ch.output}]",
            f"max_rad = {ch.limit_rad!r}",
            "sign = 1.0",
            f"mix = {{ {mix} }}",
        ]
    ctr = fit.centre
    lines += [
        "",
        "[trim]                       # the flown trim's airspeed and air; the evaluator's gravity",
        f"airspeed_mps = {_num(ctr.airspeed_mps)}",
        f"rho_kg_m3 = {_num(ctr.rho_kg_m3)}",
        "flight_path_rad = 0.0",
        f"gravity_mps2 = {_num(ctr.gravity_mps2)}",
        "",
    ]
    return "\n".join(lines)


def _header(fit: JsbsimFit, command: str, res: Residuals, tr: TrimResult) -> str:
    f, o = fit.flown, fit.options
    d = math.degrees
    steps = [  # alpha_rad 0.0087 -> "alpha 0.5 deg", airspeed_mps 1 -> "airspeed 1 m/s"
        f"{k[:-4]} {d(h):g} deg"
        if k.endswith("_rad")
        else f"{k[:-4]} {h:g} m/s"
        if k.endswith("_mps")
        else f"{k} {h:g}"
        for k, h in DESIGN_STEPS.items()
    ]
    ig = fit.products_ignored_kg_m2
    lines = [
        f"# {fit.aircraft}: a windgpc airframe (docs/airframe-schema.md, schema 2) fitted to JSBSim's own",
        "# forces and moments (issue #15 item 3; offline_synth/jsbsim/fit.py says how).",
        f"# Made by: {command}",
        f"# JSBSim {fit.jsbsim_version}; model {fit.aircraft}, files sha256 {fit.files_sha256[:16]}...",
        f"# Flown trim (flown_trim.trim_by_flying, {f.settle_s:g} s settle, {f.average_s:g} s mean): "
        f"V {f.airspeed_mps:.3f} m/s,",
        f"#   alpha {d(f.alpha_rad):.3f} deg, throttle {f.throttle:.4f}, "
        f"elevator {d(f.elevator_rad):.3f} deg, thrust {f.thrust_N:.2f} N, {f.rpm:.0f} rpm",
        f"# Fit: least squares over {fit.n_evaluations} frozen-airframe evaluations about that trim: "
        f"{len(AERO_DESIGN)} aerodynamic",
        "#   (each variable at -2h, -h, +h, +2h; h: " + ", ".join(steps[:5]) + ",",
        "#   " + ", ".join(steps[5:]) + ")",
        "#   and a propulsion grid of throttle "
        + "/".join(f"{t:+g}" for t in PROP_THROTTLE_STEPS)
        + " x airspeed "
        + "/".join(f"{v:+g}" for v in PROP_AIRSPEED_STEPS)
        + " m/s.",
        "# Residuals (RMS of JSBSim minus this file's model over the range of JSBSim's value on the",
        "# design):",
        f"#   {res.line()}",
        f"# Sigma: {SIGMA_RULE.format(f=o.sigma_fraction, fl=o.sigma_floor)}.",
        f"# windgpc's trim of this file (offline_synth.trim) at {tr.airspeed_mps:.3f} m/s: alpha "
        f"{d(tr.alpha_rad):.3f} deg, throttle {tr.u[0]:.4f},",
        f"#   elevator {d(tr.u[2]):.3f} deg, beta {d(tr.beta_rad):.3f} deg, aileron {d(tr.u[1]):.3f} deg, "
        f"rudder {d(tr.u[3]):.3f} deg, thrust {tr.thrust_N:.2f} N.",
        "# Not in the schema, so not here: the propeller's gyroscopic moment, and any dependence the",
        "# fit's regressors lack (e.g. lift on aileron, sideslip on pitch): they are in the residuals.",
    ]
    if any(ig):
        lines.append(
            f"# Ignored products of inertia (windgpc has Ixz only): Ixy {ig[0]:g}, Iyz {ig[1]:g} kg m^2."
        )
    return "\n".join(lines) + "\n\n"


def build_airframe(fit: JsbsimFit, command: str) -> tuple[str, Airframe, Residuals, TrimResult]:
    """The final text, the airframe it parses to, its residuals and its trim (module docstring)."""
    body = _body(fit)
    af = parse_airframe(body, f"<{fit.aircraft} fit>", "")
    res = residuals(fit, af)
    tr = trim(af)
    return _header(fit, command, res, tr) + body, af, res, tr


def _parse_channels(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--channels: expected comma-separated output numbers, got {text!r}") from None


def run_airframe_command(
    name_or_dir: str,
    out: str,
    *,
    sigma_fraction: float = 0.2,
    sigma_floor: float = 0.01,
    propulsion: str = "electric",
    channels: str | None = None,
) -> str:
    """`python -m offline_synth airframe --from-jsbsim`: fit, write `out`, return the report."""
    opts = FitOptions(sigma_fraction, sigma_floor, propulsion, _parse_channels(channels))
    opts.check()
    out_dir = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out_dir) or not os.access(out_dir, os.W_OK):
        raise ConfigError(f"cannot write {out}: {out_dir} is not a writable directory")
    command = f"python -m offline_synth airframe --from-jsbsim {name_or_dir} --out {out}"
    for flag, value, default in (
        ("--sigma-fraction", sigma_fraction, 0.2),
        ("--sigma-floor", sigma_floor, 0.01),
        ("--propulsion", propulsion, "electric"),
        ("--channels", channels, None),
    ):
        if value != default:
            command += f" {flag} {value}"
    t0 = time.perf_counter()
    ac = load_aircraft(name_or_dir)
    fit = fit_jsbsim(ac, opts)
    text, _, res, tr = build_airframe(fit, command)
    try:
        with open(out, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}") from None
    f, d = fit.flown, math.degrees
    return "\n".join(
        [
            f"airframe {out}: {fit.aircraft} fitted to JSBSim {fit.jsbsim_version} ({fit.n_evaluations} "
            f"evaluations, {time.perf_counter() - t0:.1f} s)",
            f"  flown trim:      V {f.airspeed_mps:.3f} m/s, alpha {d(f.alpha_rad):.3f} deg, throttle "
            f"{f.throttle:.4f}, elevator {d(f.elevator_rad):.3f} deg",
            f"  the file's trim: V {tr.airspeed_mps:.3f} m/s, alpha {d(tr.alpha_rad):.3f} deg, throttle "
            f"{tr.u[0]:.4f}, elevator {d(tr.u[2]):.3f} deg (beta {d(tr.beta_rad):.3f}, aileron "
            f"{d(tr.u[1]):.3f}, rudder {d(tr.u[3]):.3f} deg)",
            f"  fit residuals (RMS / range over the design): {res.line()}",
            f"  sigma: {SIGMA_RULE.format(f=opts.sigma_fraction, fl=opts.sigma_floor)}",
        ]
    )
