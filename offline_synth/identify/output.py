"""What identify writes: the airframe file, the JSON report and the printed summary.

The airframe file is the base's own TOML text with each identified coefficient's line in its
``[coefficients]`` table replaced (mean = the estimate, std = its sigma, Gaussian; the old
values in a comment), the thrust coefficients of its ``[propulsion]`` table (``ct0`` or
``ct``) times the identified thrust scale when one is written, and a header saying how it was
made; everything else (mass, geometry, actuators, trim, the coefficients not identified) is the
base's, byte for byte. It
is loaded back (offline_synth.airframe.load_airframe) and trimmed before identify reports
success, so a file identify writes always feeds ``synth``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from offline_synth.errors import IdentifyError
from offline_synth.identify.axial import BLOCK_S as AXIAL_BLOCK_S
from offline_synth.identify.run import IdentifyResult, ServoFit

REPORT_FORMAT = "windgpc-identify-report/2"  # /2: "axial" and "thrust_scale" (/1 had neither)
_BUILTIN = Path(__file__).resolve().parent.parent / "data" / "mtd.toml"


def base_text(result: IdentifyResult) -> str:
    src = result.base.source
    path = _BUILTIN if src.startswith("builtin:") else Path(src)
    return path.read_text(encoding="utf-8")


def _servo_text(group: str, sf: ServoFit) -> str:
    st, sd, sw = sf.sigma
    m = sf.model
    return (f"{group.replace('_', '+')}: lag {m.tau_s * 1000:.1f} +- {st * 1000:.1f} ms after a delay "
            f"{m.delay_s * 1000:.1f} +- {sd * 1000:.1f} ms, backlash {math.degrees(m.backlash_rad):.2f} "
            f"+- {math.degrees(sw):.2f} deg")  # fmt: skip


def _num(x: float) -> str:
    v = float(f"{x:.6g}")
    return repr(v + 0.0)


def _scaled_thrust_line(line: str, scale: float) -> str | None:
    """``ct0 = x`` or ``ct = [..]`` of the [propulsion] table times ``scale``; None for another line."""
    m = re.match(r"^(\s*)(ct0|ct)\s*=\s*([^#]*?)\s*(#.*)?$", line)
    if m is None:
        return None
    old = m.group(3)
    vals = [float(v) for v in old.strip("[]").split(",") if v.strip()]
    new = [_num(v * scale) for v in vals]
    rhs = f"[{', '.join(new)}]" if old.startswith("[") else new[0]
    return f"{m.group(1)}{m.group(2)} = {rhs}  # identified thrust scale {scale:.4f}; base {old}"


def airframe_text(result: IdentifyResult, command: str) -> str:
    """The identified airframe file (module docstring)."""
    text = base_text(result)
    lines = text.splitlines()
    in_coef = in_prop = False
    done: set[str] = set()
    ts = result.thrust_scale
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("["):
            in_coef = s.split("#")[0].strip() == "[coefficients]"
            in_prop = s.split("#")[0].strip() == "[propulsion]"
            continue
        if in_prop and ts is not None and ts.written:
            new = _scaled_thrust_line(line, ts.scale)
            if new is not None:
                lines[i] = new
                done.add("thrust")
            continue
        if not in_coef:
            continue
        m = re.match(r"^\s*([A-Za-z0-9_]+)\s*=\s*\{", line)
        if m is None:
            continue
        c = result.coefficients.get(m.group(1))
        if c is None or not c.identified:
            continue
        lines[i] = (
            f'{c.name:<4} = {{ mean = {_num(c.estimate)}, std = {_num(c.sigma)}, family = "gaussian" }}'
            f"  # identified; base mean {_num(c.base_mean)}, std {_num(c.base_sigma)}"
        )
        done.add(c.name)
    missing = [c.name for c in result.coefficients.values() if c.identified and c.name not in done]
    if ts is not None and ts.written and "thrust" not in done:
        missing.append("the thrust scale (no ct0 or ct line in [propulsion])")
    if missing:
        raise IdentifyError(
            f"{result.base.source}: no line for {', '.join(missing)} in its [coefficients] table"
        )
    lags = "; ".join(_servo_text(g, sf) for g, sf in result.servo.items())
    ident = ", ".join(sorted(done - {"thrust"})) or "none"
    header = [
        f"# Identified by `{command}`",
        f"# from {len(result.logs)} log(s): "
        + "; ".join(f"{Path(p).name} ({d:.0f} s, {n} maneuvers)" for p, d, n in result.logs),
        f"# base: {result.base.name} ({result.base.source}, sha256 {result.base.sha256[:12]})",
        f"# identified: {ident}; every other value is the base's. Servo lag: {lags}.",
        *(
            [f"# thrust: the base's times {ts.scale:.4f} +- {ts.sigma:.4f} (the axial force balance)."]
            if ts is not None and ts.written
            else []
        ),
        "# Report: the --report JSON (fit quality, correlations, what could not be identified and why).",
        "",
    ]
    return "\n".join(header + lines) + "\n"


def report_dict(result: IdentifyResult, command: str) -> dict[str, Any]:
    def fin(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    eqs = {}
    for name, e in result.equations.items():
        f = e.fit
        k = [i for i, p in enumerate(e.params) if not p.startswith("bias")]
        eqs[name] = {
            "windows": e.n_windows,
            "bins": e.n_bins,
            "r_squared": fin(f.r_squared),
            "residual_fraction": fin(math.sqrt(max(1.0 - f.r_squared, 0.0))),  # |residual| / |y - mean|
            "residual_spectrum_max_over_min": fin(f.spectrum_ratio),
            "parameters": {
                e.params[i]: {
                    "estimate": float(f.theta[i]),
                    "sigma": float(f.sigma[i]),
                    "colour_factor": float(f.colour_factor[i]),
                }
                for i in k
            },
        }
    return {
        "format": REPORT_FORMAT,
        "command": command,
        "base": {"name": result.base.name, "source": result.base.source, "sha256": result.base.sha256},
        "logs": [{"path": p, "duration_s": d, "maneuvers": n} for p, d, n in result.logs],
        "maneuvers": [
            {"log": p, "axis": a, "t_start_s": t0, "t_end_s": t1} for p, a, t0, t1 in result.windows
        ],
        "band_hz": [result.config.f_min_hz, result.config.f_max_hz],
        "servo": {
            g: {
                "lag_s": sf.model.tau_s,
                "lag_sigma_s": sf.sigma[0],
                "delay_s": sf.model.delay_s,
                "delay_sigma_s": sf.sigma[1],
                "backlash_rad": sf.model.backlash_rad,
                "backlash_sigma_rad": sf.sigma[2],
            }
            for g, sf in result.servo.items()
        },
        "equations": eqs,
        "coefficients": {
            c.name: {
                "estimate": c.estimate,
                "sigma": c.sigma,
                "identified": c.identified,
                "base_mean": c.base_mean,
                "base_sigma": c.base_sigma,
                "reason": c.reason,
                "fitted": fin(c.fitted),
                "fitted_sigma": fin(c.fitted_sigma),
            }
            for c in result.coefficients.values()
        },
        "correlations": [{"a": a, "b": b, "r": r} for a, b, r in result.correlations],
        "axial": _axial_dict(result),
        "incidence": None
        if (inc := result.incidence) is None
        else {
            "blocks": inc.n_blocks,
            "alpha_offset_rad": inc.offset_rad,
            "alpha_offset_sigma_rad": inc.offset_sigma_rad,
            "dCZ0": inc.dCZ0,
            "dCZ0_sigma": inc.dCZ0_sigma,
            "residual_lag1_correlation": inc.ar1,
            "winds_ned_mps": [list(w) for w in inc.winds_ned_mps],
            "logs_not_used": list(inc.skipped),
        },
        "side_force": None
        if (sd := result.sideslip) is None
        else {
            "method": sd.method,
            "windows": sd.n_windows,
            "bins": sd.n_bins,
            "r_squared": sd.r_squared,
            "CYb": sd.CYb,
            "CYb_sigma": sd.CYb_sigma,
            "CYb_sigma_fit": sd.CYb_sigma_fit,
            "CYb_sigma_wind": sd.CYb_sigma_wind,
            "colour_factor": sd.colour_factor,
            "parameters": {p: {"estimate": sd.value(p)[0], "sigma_fit": sd.value(p)[1]} for p in sd.params},
            "winds_ned_mps": [[float(x) for x in w.wind_ned_mps] for w in sd.winds],
        },
        "thrust_scale": None
        if (t := result.thrust_scale) is None
        else {"scale": t.scale, "sigma": t.sigma, "written": t.written, "reason": t.reason},
    }


def _axial_dict(result: IdentifyResult) -> dict[str, Any] | None:
    ax = result.axial
    if ax is None:
        return None
    return {
        "blocks": ax.n_blocks,
        "block_s": AXIAL_BLOCK_S,
        "r_squared": ax.r_squared,
        "residual_rms_N": ax.residual_rms_N,
        "residual_lag1_correlation": ax.ar1,
        "throttle_spread": ax.throttle_spread,
        "mean_thrust_N": ax.thrust_N,
        "parameters": {
            p: {
                "estimate": float(ax.theta[i]),
                "sigma": float(ax.sigma[i]),
                "sigma_from_base": float(np.sqrt(ax.cov_base[i, i])),
            }
            for i, p in enumerate(ax.params)
        },
        "thrust_scale_reason": ax.kt_reason,
    }


def summary_text(result: IdentifyResult) -> str:
    out = []
    for p, d, n in result.logs:
        out.append(f"{p}: {d:.0f} s, {n} maneuver windows")
    for g, sf in result.servo.items():
        out.append("servo " + _servo_text(g, sf))
    for name, e in result.equations.items():
        cf = e.fit.colour_factor
        out.append(
            f"{name} equation: {e.n_windows} windows, {e.n_bins} bins, R^2 {e.fit.r_squared:.4f}, residual "
            f"spectrum max/min {e.fit.spectrum_ratio:.1f} (1 = white), sigma x{cf.min():.2f}-{cf.max():.2f} "
            "for coloured residuals"
        )
    if (ax := result.axial) is not None:
        d, sd = ax.value("dCX0")
        kt = "k_T {:.4f} +- {:.4f}".format(*ax.value("k_T")) if "k_T" in ax.params else ax.kt_reason
        out.append(
            f"axial balance: {ax.n_blocks} blocks of {AXIAL_BLOCK_S:g} s, R^2 {ax.r_squared:.4f}, residual "
            f"{ax.residual_rms_N:.3f} N RMS; drag offset {d:+.4f} +- {sd:.4f}, thrust scale {kt}"
        )
    if (inc := result.incidence) is not None:
        out.append(
            f"lift constant: the stand-in alpha {math.degrees(inc.offset_rad):+.2f} +- "
            f"{math.degrees(inc.offset_sigma_rad):.2f} deg from the flight path's over {inc.n_blocks} "
            f"blocks: dCZ0 {inc.dCZ0:+.4f} +- {inc.dCZ0_sigma:.4f}"
        )
    if (ss := result.sideslip) is not None:
        out.append(
            f"side force ({ss.method.upper()}, kinematic sideslip): {ss.n_windows} windows, {ss.n_bins} "
            f"bins, R^2 {ss.r_squared:.2f}; CYb {ss.CYb:.4f} +- {ss.CYb_sigma:.4f} (the wind's part "
            f"{ss.CYb_sigma_wind:.4f})"
        )
    if (ts := result.thrust_scale) is not None:
        out.append(f"thrust scale {ts.scale:.4f} +- {ts.sigma:.4f}: {'written' if ts.written else ts.reason}")
    out.append(f"{'coef':<5} {'estimate':>10} {'sigma':>9}   {'base':>9} {'base sd':>8}  status")
    for c in result.coefficients.values():
        if c.identified:
            status = "identified"
        elif c.fitted is not None:
            status = f"kept base (flight gives {c.fitted:.4g} +- {c.fitted_sigma:.2g}): {c.reason}"
        else:
            status = "kept base: " + c.reason
        nums = f"{c.estimate:>10.5g} {c.sigma:>9.3g}   {c.base_mean:>9.4g} {c.base_sigma:>8.3g}"
        out.append(f"{c.name:<5} {nums}  {status}")
    for a, b, r in result.correlations:
        out.append(f"correlated: {a} and {b}, r = {r:+.3f}")
    return "\n".join(out)


def write_outputs(result: IdentifyResult, out: str, report: str | None, command: str) -> None:
    """Write the airframe file (checked by loading and trimming it) and the report."""
    from offline_synth.airframe import load_airframe
    from offline_synth.errors import WindGpcSynthError
    from offline_synth.trim import trim

    text = airframe_text(result, command)
    tmp = Path(out).with_name(Path(out).name + ".part")
    try:
        tmp.write_text(text, encoding="utf-8")
        try:
            trim(load_airframe(str(tmp)))
        except WindGpcSynthError as exc:
            raise IdentifyError(f"the identified airframe does not load or trim: {exc}") from None
        tmp.replace(out)
        if report is not None:
            Path(report).write_text(
                json.dumps(report_dict(result, command), indent=2) + "\n", encoding="utf-8"
            )
    except OSError as exc:
        raise IdentifyError(f"cannot write {exc.filename or out}: {exc.strerror or exc}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
