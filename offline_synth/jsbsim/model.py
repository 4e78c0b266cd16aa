"""Load, set, step and evaluate a JSBSim aircraft; SI units and named frames at the boundary.

The only module that touches the `jsbsim` package (imported when an aircraft is loaded, so the
rest of windgpc imports without it). JSBSim works in ft, lbf, slug and radians; every value
crossing this boundary is SI with its frame in the name: NED (local north-east-down about the
origin given at load), body FRD (x forward, y right, z down). Constants: 1 ft = 0.3048 m,
1 lbf = 4.4482216152605 N, 1 slug = 14.593902937206 kg, 1 slug ft^2 = 1 lbf ft s^2 =
1.3558179483314 kg m^2.

Position: JSBSim integrates on the WGS-84 ellipsoid. NED here is the local tangent plane about
the origin to first order in n/R, with the WGS-84 meridian and prime-vertical radii at the
origin latitude (the inverse of sitl.sensors.ned_to_geodetic): n = dlat R_M, e = dlon R_N
cos(lat0), d = -(altitude above sea level). The terrain is put at sea level: JSBSim takes the
MIL-F-8785C turbulence scale lengths from the altitude above sea level, so the low-altitude
model then holds at the height flown (offline_synth/data/jsbsim/PROVENANCE.md).

What JSBSim does that this module works around (offline_synth/data/jsbsim/PROVENANCE.md):
  * its own trim fails on these electric-motor models (the propeller restarts at 0 rpm, where
    power / shaft speed is unbounded): see flown_trim.py; the propeller speed is a state no
    property sets, so it is kept across `reset` (JSBSim keeps it over run_ic);
  * run_ic zeroes the atmosphere's wind: `reset` sets the wind after it and runs the models
    once with integration suspended (dt = 0), so forces and air data agree with the wind;
  * the actuators (lag, delay, hysteresis) are bypassed during `reset` and `evaluate` by
    JSBSim's trim status (FGActuator passes its input straight through then), so a reset or an
    evaluation puts each surface exactly at its command;
  * `evaluate` freezes the airframe (the four FGPropagate integrators set to 0, "none") and
    runs the models until the propeller speed settles: forces and moments at any state, no
    flying.

Forces are the body-axis sums JSBSim's FGAerodynamics / FGPropulsion give, moments about the CG
(JSBSim transfers the aerodynamic reference point's moment to the CG itself); the specific
force is the total non-gravitational force over the mass (what an accelerometer at the CG
reads).
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import re
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offline_synth.errors import ConfigError
from offline_synth.jsbsim.mixing import SURFACE_MIX, PwmMap, default_pwm_map

FT_M = 0.3048
LBF_N = 4.4482216152605
SLUG_KG = 14.593902937206364
SLUGFT2_KGM2 = 1.3558179483314004
LBFFT_NM = LBF_N * FT_M
SLUG_FT3_KG_M3 = SLUG_KG / FT_M**3
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

DATA_ROOT = Path(__file__).resolve().parents[1] / "data" / "jsbsim"
SHIPPED_AIRCRAFT: tuple[str, ...] = ("Rascal110", "Talon")
#: JSBSim's Milspec (Dryden, MIL-F-8785C) settings for each windgpc turbulence level:
#: (windspeed_at_20ft_AGL-fps, severity); the 20-ft winds are sitl.wind's 15/30/45 kt.
TURBULENCE_MILSPEC: dict[str, tuple[float, int]] = {
    "none": (0.0, 0),
    "light": (25.0, 3),
    "moderate": (50.0, 4),
    "severe": (75.0, 6),
}
#: The FGPropagate integrator selectors (0 = none: the state is not advanced).
_INTEGRATORS = (
    "simulation/integrator/rate/rotational",
    "simulation/integrator/rate/translational",
    "simulation/integrator/position/rotational",
    "simulation/integrator/position/translational",
)
MESSAGES: deque[str] = deque(maxlen=500)  # what JSBSim printed (it is kept off stdout)
_LOGGER: Any = None

Vec3 = tuple[float, float, float]


def jsbsim_available() -> bool:
    """True when the optional `jsbsim` package can be imported."""
    return importlib.util.find_spec("jsbsim") is not None


def _jsbsim() -> Any:
    """Import jsbsim and route its messages into `MESSAGES` (once per process)."""
    global _LOGGER
    try:
        import jsbsim
    except ImportError:
        raise ConfigError("JSBSim is not installed: pip install 'windgpc[jsbsim]' (jsbsim 1.3)") from None
    if _LOGGER is None:

        class _Collect(jsbsim.FGLogger):  # type: ignore[misc, name-defined]
            def set_level(self, level: Any) -> None:
                pass

            def message(self, msg: str) -> None:
                if msg.strip():
                    MESSAGES.append(msg.strip())

            def flush(self) -> None:
                pass

            def file_location(self, filename: str, line: int) -> None:
                pass

            def format(self, fmt: Any) -> None:
                pass

        _LOGGER = _Collect()
        jsbsim.set_logger(_LOGGER)
    return jsbsim


# ------------------------------------------------------------------ what the model files say


@dataclass(frozen=True)
class SurfaceSpec:
    """One control surface: its JSBSim properties, actuator and windgpc mix."""

    name: str  # AilL, AilR, Elev, Rud, RudevL, RudevR, FlapL, FlapR
    command_property: str  # fcs/cmd<name>_ext_rad (added after the model's mixer)
    position_property: str  # fcs/pos<name>_rad (after the actuator)
    min_rad: float  # the actuator's clipto
    max_rad: float
    lag_radps: float
    delay_s: float
    hysteresis_rad: float
    mix_da_de_dr: tuple[float, float, float]  # deflection per (delta_a, delta_e, delta_r)

    @property
    def limit_rad(self) -> float:
        """Symmetric full deflection: the smaller clip magnitude."""
        return min(abs(self.min_rad), abs(self.max_rad))


@dataclass(frozen=True)
class AircraftInfo:
    """A loaded model's identity, geometry, mass properties and effectors (SI)."""

    name: str
    directory: str
    files_sha256: str  # over every file of the aircraft directory (relative path + bytes)
    mass_kg: float
    inertia_body_kg_m2: tuple[Vec3, Vec3, Vec3]  # about the CG, body axes
    wing_area_m2: float
    span_m: float
    chord_m: float
    cruise_airspeed_mps: float  # initCruise.xml's vt
    surfaces: tuple[SurfaceSpec, ...]
    throttle_property: str
    n_motors: int

    def pwm_map(self) -> PwmMap:
        """The default PWM map (mixing.default_pwm_map) of this aircraft."""
        return default_pwm_map({s.name: s.limit_rad for s in self.surfaces}, self.n_motors)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "directory": self.directory,
            "files_sha256": self.files_sha256,
            "mass_kg": self.mass_kg,
            "inertia_body_kg_m2": [list(r) for r in self.inertia_body_kg_m2],
            "wing_area_m2": self.wing_area_m2,
            "span_m": self.span_m,
            "chord_m": self.chord_m,
            "cruise_airspeed_mps": self.cruise_airspeed_mps,
            "n_motors": self.n_motors,
            "surfaces": [
                {
                    "name": s.name,
                    "min_rad": s.min_rad,
                    "max_rad": s.max_rad,
                    "lag_radps": s.lag_radps,
                    "delay_s": s.delay_s,
                    "hysteresis_rad": s.hysteresis_rad,
                    "mix_da_de_dr": list(s.mix_da_de_dr),
                }
                for s in self.surfaces
            ],
        }


def resolve_aircraft(name_or_dir: str | Path) -> Path:
    """A shipped name (Rascal110, Talon) or a directory DIR holding DIR/<basename>.xml."""
    text = str(name_or_dir)
    if text in SHIPPED_AIRCRAFT:
        return DATA_ROOT / "aircraft" / text
    d = Path(text).expanduser()
    if d.is_dir() and (d / f"{d.name}.xml").is_file():
        return d.resolve()
    raise ConfigError(
        f"unknown aircraft {text!r}: give one of {', '.join(SHIPPED_AIRCRAFT)} or a directory DIR "
        "holding DIR/<DIR's name>.xml (JSBSim layout, engines in DIR/Engines)"
    )


def _files_sha256(d: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in d.rglob("*") if q.is_file()):
        h.update(p.relative_to(d).as_posix().encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


def _parse(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f"cannot read JSBSim file {path}: {exc}") from None


def _number(el: ET.Element | None, default: float = 0.0) -> float:
    if el is None or el.text is None or not el.text.strip():
        return default
    return float(el.text.split()[0])


def _surface_specs(d: Path) -> list[SurfaceSpec]:
    """Actuators of the flight-control and system files the aircraft file names."""
    root = _parse(d / f"{d.name}.xml")
    files = [e.get("file") for e in root.iter() if e.tag in ("flight_control", "system") and e.get("file")]
    out: list[SurfaceSpec] = []
    for f in files:
        assert f is not None
        name = f if f.endswith(".xml") else f + ".xml"
        path = next((p for p in (d / name, d / "Systems" / name) if p.is_file()), None)
        if path is None:
            continue
        for act in _parse(path).iter("actuator"):
            m = re.fullmatch(r"fcs/pos(\w+)_rad", (act.findtext("output") or "").strip())
            if m is None or m.group(1) not in SURFACE_MIX:
                continue
            s = m.group(1)
            clip = act.find("clipto")
            lo = _number(clip.find("min") if clip is not None else None, -math.pi)
            hi = _number(clip.find("max") if clip is not None else None, math.pi)
            out.append(SurfaceSpec(
                name=s, command_property=f"fcs/cmd{s}_ext_rad", position_property=f"fcs/pos{s}_rad",
                min_rad=lo, max_rad=hi, lag_radps=_number(act.find("lag")),
                delay_s=_number(act.find("delay")), hysteresis_rad=_number(act.find("hysteresis_width")),
                mix_da_de_dr=SURFACE_MIX[s],
            ))  # fmt: skip
    return out


def _cruise_airspeed_mps(d: Path) -> float:
    p = d / "initCruise.xml"
    if not p.is_file():
        return 15.0
    vt = _parse(p).find("vt")
    unit = (vt.get("unit") or "FT/SEC").upper() if vt is not None else "FT/SEC"
    v = _number(vt, 15.0 / FT_M)
    return v if unit == "M/S" else v * 0.514444 if unit in ("KTS", "KT") else v * FT_M


# ------------------------------------------------------------------ state in, readings out


@dataclass(frozen=True)
class FlightState:
    """A state to put the aircraft in (SI; NED about the origin; body FRD)."""

    position_ned_m: Vec3
    euler_rad: Vec3  # roll, pitch, yaw (3-2-1)
    velocity_air_body_mps: Vec3  # (u_r, v_r, w_r): velocity relative to the air, body axes
    rates_body_radps: Vec3 = (0.0, 0.0, 0.0)
    wind_ned_mps: Vec3 = (0.0, 0.0, 0.0)  # the air's velocity

    @classmethod
    def level(
        cls,
        airspeed_mps: float,
        alpha_rad: float,
        *,
        altitude_m: float = 76.0,
        heading_rad: float = 0.0,
        beta_rad: float = 0.0,
        position_ne_m: tuple[float, float] = (0.0, 0.0),
        wind_ned_mps: Vec3 = (0.0, 0.0, 0.0),
    ) -> FlightState:
        """Wings level, pitch = alpha (level flight through the air), no rotation."""
        ca, sa, cb, sb = math.cos(alpha_rad), math.sin(alpha_rad), math.cos(beta_rad), math.sin(beta_rad)
        v = (airspeed_mps * ca * cb, airspeed_mps * sb, airspeed_mps * sa * cb)
        pos = (position_ne_m[0], position_ne_m[1], -altitude_m)
        return cls(pos, (0.0, alpha_rad, heading_rad), v, (0.0, 0.0, 0.0), wind_ned_mps)


@dataclass(frozen=True)
class Readout:
    """The aircraft at one instant (SI; NED about the origin; body FRD; moments about the CG)."""

    time_s: float
    position_ned_m: Vec3
    euler_rad: Vec3  # roll, pitch, yaw in (-pi, pi]
    velocity_ned_mps: Vec3  # relative to the ground
    velocity_air_body_mps: Vec3  # relative to the air (turbulence included)
    rates_body_radps: Vec3
    alpha_rad: float
    beta_rad: float
    airspeed_mps: float  # true airspeed
    rho_kg_m3: float
    force_aero_body_N: Vec3
    force_prop_body_N: Vec3
    force_total_body_N: Vec3  # aero + propulsion (+ gear); no gravity
    moment_aero_body_Nm: Vec3
    moment_prop_body_Nm: Vec3
    moment_total_body_Nm: Vec3
    specific_force_body_mps2: Vec3  # total force / mass (an accelerometer at the CG)
    accel_body_mps2: Vec3  # (u_dot, v_dot, w_dot) of the ground velocity in body axes
    angular_accel_body_radps2: Vec3  # (p_dot, q_dot, r_dot)
    surfaces_cmd_rad: tuple[float, ...]  # in AircraftInfo.surfaces order
    surfaces_pos_rad: tuple[float, ...]
    inputs_cmd: tuple[float, float, float, float]  # (dT, da, de, dr) commanded
    inputs_actual: tuple[float, float, float, float]  # (throttle position, from surface positions)
    rpm: float
    thrust_N: float
    wind_total_ned_mps: Vec3  # mean + turbulence, what the aircraft meets
    turbulence_rates_body_radps: Vec3  # JSBSim's rotational turbulence (p, q, r)

    def state12(self) -> list[float]:
        """windgpc's 12 states (offline_synth.dynamics.STATE_NAMES): NED, Euler, (u,v,w)_r, (p,q,r)."""
        return [*self.position_ned_m, *self.euler_rad, *self.velocity_air_body_mps, *self.rates_body_radps]


_READ = (
    "simulation/sim-time-sec",
    "position/lat-geod-rad", "position/long-gc-rad", "position/h-sl-ft",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
    "velocities/u-aero-fps", "velocities/v-aero-fps", "velocities/w-aero-fps",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
    "aero/alpha-rad", "aero/beta-rad", "velocities/vtrue-fps", "atmosphere/rho-slugs_ft3",
    "forces/fbx-aero-lbs", "forces/fby-aero-lbs", "forces/fbz-aero-lbs",
    "forces/fbx-prop-lbs", "forces/fby-prop-lbs", "forces/fbz-prop-lbs",
    "forces/fbx-total-lbs", "forces/fby-total-lbs", "forces/fbz-total-lbs",
    "moments/l-aero-lbsft", "moments/m-aero-lbsft", "moments/n-aero-lbsft",
    "moments/l-prop-lbsft", "moments/m-prop-lbsft", "moments/n-prop-lbsft",
    "moments/l-total-lbsft", "moments/m-total-lbsft", "moments/n-total-lbsft",
    "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2", "accelerations/wdot-ft_sec2",
    "accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
    "inertia/mass-slugs", "fcs/throttle-pos-norm",
    "propulsion/engine/propeller-rpm", "propulsion/engine/thrust-lbs",
    "atmosphere/total-wind-north-fps", "atmosphere/total-wind-east-fps", "atmosphere/total-wind-down-fps",
    "atmosphere/p-turb-rad_sec", "atmosphere/q-turb-rad_sec", "atmosphere/r-turb-rad_sec",
)  # fmt: skip


def _radii(lat0_rad: float) -> tuple[float, float]:
    """WGS-84 meridian and prime-vertical radii of curvature at lat0 (m)."""
    s = math.sin(lat0_rad)
    rn = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
    return rn * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s), rn


def _wrap(a: float) -> float:
    return a - 2.0 * math.pi if a > math.pi else a


def _r_body_from_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_BI (3-2-1): body components of a NED vector (the transpose of Eq. (5)'s R_IB)."""
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))  # fmt: skip
    return np.array(
        [
            [ct * cp, ct * sp, -st],
            [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
            [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
        ]
    )


class JsbsimAircraft:
    """One JSBSim model in flight. Build it with `load_aircraft`; see the module docstring."""

    def __init__(self, fdm: Any, info: AircraftInfo, dt_s: float, origin_lat_deg: float,
                 origin_lon_deg: float) -> None:  # fmt: skip
        self._fdm = fdm
        self.info = info
        self.dt_s = dt_s
        self.origin_lat_rad = math.radians(origin_lat_deg)
        self.origin_lon_rad = math.radians(origin_lon_deg)
        self._rm, self._rn = _radii(self.origin_lat_rad)
        pm = fdm.get_property_manager()

        def node(name: str) -> Any:
            n = pm.get_node(name, False)
            if n is None:
                raise ConfigError(f"JSBSim model {info.name}: no property {name}")
            return n

        self._node = node
        self._get = [node(p).get_double_value for p in _READ]
        self._cmd = [node(s.command_property).set_double_value for s in info.surfaces]
        self._get_cmd = [node(s.command_property).get_double_value for s in info.surfaces]
        self._get_pos = [node(s.position_property).get_double_value for s in info.surfaces]
        self._throttle = node(info.throttle_property).set_double_value
        self._wind = [node(f"atmosphere/wind-{a}-fps").set_double_value for a in ("north", "east", "down")]
        mix = np.array([s.mix_da_de_dr for s in info.surfaces]).reshape(-1, 3)
        self._mix = [tuple(float(v) for v in row) for row in mix]
        self._unmix = np.linalg.pinv(mix) if mix.size else np.zeros((3, 0))
        self._u_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._wind_ned: Vec3 = (0.0, 0.0, 0.0)
        self._turbulence = ("none", 0)

    # ---------------------------------------------------------------- inputs
    def set_inputs(self, u: Sequence[float]) -> None:
        """Command u = (dT, da, de, dr) (windgpc's signs, mixing.py) to the throttle and surfaces."""
        self._u_cmd = (float(u[0]), float(u[1]), float(u[2]), float(u[3]))
        self._throttle(min(max(self._u_cmd[0], 0.0), 1.0))
        da, de, dr = self._u_cmd[1], self._u_cmd[2], self._u_cmd[3]
        for set_, (ka, ke, kr) in zip(self._cmd, self._mix):
            set_(ka * da + ke * de + kr * dr)

    def set_surface_commands(self, rad: dict[str, float]) -> None:
        """Command single surfaces by name (rad), on top of `set_inputs` (e.g. one aileron)."""
        names = [s.name for s in self.info.surfaces]
        for k, v in rad.items():
            if k not in names:
                raise ConfigError(f"{self.info.name} has no surface {k!r} (has {', '.join(names)})")
            self._cmd[names.index(k)](float(v))

    def set_wind(self, wind_ned_mps: Sequence[float]) -> None:
        """The steady wind (the air's velocity, NED); JSBSim's turbulence adds to it."""
        self._wind_ned = (float(wind_ned_mps[0]), float(wind_ned_mps[1]), float(wind_ned_mps[2]))
        for set_, w in zip(self._wind, self._wind_ned):
            set_(w / FT_M)

    def set_turbulence(self, level: str, seed: int) -> None:
        """JSBSim's Milspec Dryden turbulence (turb-type 3) at a windgpc level, seeded."""
        if level not in TURBULENCE_MILSPEC:
            raise ConfigError(f"turbulence must be one of {', '.join(TURBULENCE_MILSPEC)}, got {level!r}")
        w20, severity = TURBULENCE_MILSPEC[level]
        f = self._fdm
        f["simulation/randomseed"] = int(seed) % 2_147_483_647
        f["atmosphere/turb-type"] = 3 if level != "none" else 0
        f["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20
        f["atmosphere/turbulence/milspec/severity"] = severity
        self._turbulence = (level, int(seed))

    # ---------------------------------------------------------------- state
    def reset(self, state: FlightState, u: Sequence[float]) -> Readout:
        """Put the aircraft in `state` with inputs u, surfaces exactly at their commands; the
        propeller keeps its speed (module docstring). Returns the readout there."""
        f = self._fdm
        f.set_trim_status(True)
        try:
            n, e, d = state.position_ned_m
            phi, theta, psi = state.euler_rad
            w_body = _r_body_from_ned(phi, theta, psi) @ np.array(state.wind_ned_mps, dtype=float)
            v = np.array(state.velocity_air_body_mps, dtype=float) + w_body  # ground velocity, body
            f["ic/terrain-elevation-ft"] = 0.0
            f["ic/lat-geod-rad"] = self.origin_lat_rad + n / self._rm
            f["ic/long-gc-rad"] = self.origin_lon_rad + e / (self._rn * math.cos(self.origin_lat_rad))
            f["ic/h-sl-ft"] = -d / FT_M
            f["ic/phi-rad"], f["ic/theta-rad"], f["ic/psi-true-rad"] = phi, theta, psi
            f["ic/u-fps"], f["ic/v-fps"], f["ic/w-fps"] = (float(c) / FT_M for c in v)
            p, q, r = state.rates_body_radps
            f["ic/p-rad_sec"], f["ic/q-rad_sec"], f["ic/r-rad_sec"] = p, q, r
            self.set_inputs(u)
            if not f.run_ic():
                raise ConfigError(f"JSBSim could not initialise {self.info.name} at {state}")
            self.set_wind(state.wind_ned_mps)  # run_ic zeroed it
            f.suspend_integration()
            f.run()  # dt = 0: forces, air data and surfaces at this state and wind
            f.resume_integration()
        finally:
            f.set_trim_status(False)
        return self.read()

    def step(self, n: int = 1) -> None:
        """Advance n steps of dt_s."""
        run = self._fdm.run
        for _ in range(n):
            run()

    @property
    def rpm(self) -> float:
        return float(self._fdm["propulsion/engine/propeller-rpm"])

    def read(self) -> Readout:
        g = [fn() for fn in self._get]
        ft, lbf, mom = FT_M, LBF_N, LBFFT_NM
        mass = g[44] * SLUG_KG
        tot = (g[26] * lbf, g[27] * lbf, g[28] * lbf)
        cmd = tuple(fn() for fn in self._get_cmd)
        pos = tuple(fn() for fn in self._get_pos)
        ua = self._unmix @ np.array(pos) if pos else np.zeros(3)
        return Readout(
            time_s=g[0],
            position_ned_m=(
                (g[1] - self.origin_lat_rad) * self._rm,
                (g[2] - self.origin_lon_rad) * self._rn * math.cos(self.origin_lat_rad),
                -g[3] * ft,
            ),
            euler_rad=(g[4], g[5], _wrap(g[6])),
            velocity_ned_mps=(g[7] * ft, g[8] * ft, g[9] * ft),
            velocity_air_body_mps=(g[10] * ft, g[11] * ft, g[12] * ft),
            rates_body_radps=(g[13], g[14], g[15]),
            alpha_rad=g[16],
            beta_rad=g[17],
            airspeed_mps=g[18] * ft,
            rho_kg_m3=g[19] * SLUG_FT3_KG_M3,
            force_aero_body_N=(g[20] * lbf, g[21] * lbf, g[22] * lbf),
            force_prop_body_N=(g[23] * lbf, g[24] * lbf, g[25] * lbf),
            force_total_body_N=tot,
            moment_aero_body_Nm=(g[29] * mom, g[30] * mom, g[31] * mom),
            moment_prop_body_Nm=(g[32] * mom, g[33] * mom, g[34] * mom),
            moment_total_body_Nm=(g[35] * mom, g[36] * mom, g[37] * mom),
            specific_force_body_mps2=(tot[0] / mass, tot[1] / mass, tot[2] / mass),
            accel_body_mps2=(g[38] * ft, g[39] * ft, g[40] * ft),
            angular_accel_body_radps2=(g[41], g[42], g[43]),
            surfaces_cmd_rad=cmd,
            surfaces_pos_rad=pos,
            inputs_cmd=self._u_cmd,
            inputs_actual=(g[45], float(ua[0]), float(ua[1]), float(ua[2])),
            rpm=g[46],
            thrust_N=g[47] * lbf,
            wind_total_ned_mps=(g[48] * ft, g[49] * ft, g[50] * ft),
            turbulence_rates_body_radps=(g[51], g[52], g[53]),
        )

    def evaluate(
        self,
        state: FlightState,
        u: Sequence[float],
        *,
        surfaces_rad: dict[str, float] | None = None,
        settle_max_s: float = 5.0,
        rpm_tol: float = 1e-3,
    ) -> Readout:
        """Forces and moments at `state` with inputs u (and single-surface overrides), the
        airframe frozen and the propeller settled at this throttle and airspeed (its speed
        changes by < rpm_tol per step). Turbulence is off while evaluating; the aircraft is left
        at `state` (reset it before flying on)."""
        f = self._fdm
        saved = [f[p] for p in _INTEGRATORS]
        turb = f["atmosphere/turb-type"]
        f["atmosphere/turb-type"] = 0
        try:
            self.reset(state, u)
            if surfaces_rad:
                self.set_surface_commands(surfaces_rad)
            for p in _INTEGRATORS:
                f[p] = 0
            f.set_trim_status(True)
            thr = min(max(float(u[0]), 0.0), 1.0)
            steps = max(round(settle_max_s / self.dt_s), 1)
            rpm_node = self._node("propulsion/engine/propeller-rpm").get_double_value
            if thr > 0.0 and rpm_node() < 1.0:  # start the motor: ramp the throttle up from zero
                ramp = max(round(0.5 / self.dt_s), 1)
                for k in range(1, ramp + 1):
                    self._throttle(thr * k / ramp)
                    f.run()
            last = rpm_node()
            for _ in range(steps):
                f.run()
                now = rpm_node()
                if abs(now - last) < rpm_tol:
                    break
                last = now
            return self.read()
        finally:
            for p, v in zip(_INTEGRATORS, saved):
                f[p] = v
            f["atmosphere/turb-type"] = turb
            f.set_trim_status(False)


def load_aircraft(
    name_or_dir: str | Path,
    *,
    dt_s: float = 0.005,
    origin_lat_deg: float = 0.0,
    origin_lon_deg: float = 0.0,
) -> JsbsimAircraft:
    """Load a shipped aircraft by name (SHIPPED_AIRCRAFT) or a JSBSim aircraft directory."""
    if not 0.0 < dt_s <= 0.02:
        raise ConfigError(f"JSBSim step must be in (0, 0.02] s, got {dt_s}")
    d = resolve_aircraft(name_or_dir)
    jsbsim = _jsbsim()
    fdm = jsbsim.FGFDMExec(str(DATA_ROOT))
    fdm.set_debug_level(0)
    fdm.set_aircraft_path(str(d.parent))
    try:
        ok = fdm.load_model(d.name)
    except Exception as exc:  # JSBSim raises its own BaseError / RuntimeError types
        raise ConfigError(
            f"JSBSim cannot load {d}: {str(exc).splitlines()[0] if str(exc) else exc}"
        ) from None
    if not ok:
        raise ConfigError(f"JSBSim cannot load {d} (see its messages)")
    fdm.set_dt(dt_s)
    fdm["ic/terrain-elevation-ft"] = 0.0
    fdm["ic/h-sl-ft"] = 76.0 / FT_M
    fdm["ic/u-fps"] = _cruise_airspeed_mps(d) / FT_M
    if not fdm.run_ic():
        raise ConfigError(f"JSBSim could not initialise {d}")
    specs = _surface_specs(d)
    pm = fdm.get_property_manager()
    specs = [s for s in specs if pm.get_node(s.command_property, False) is not None]
    roles = np.array([s.mix_da_de_dr for s in specs]).reshape(-1, 3)
    if (
        len(specs) == 0
        or np.linalg.matrix_rank(roles) < 2
        or not np.any(roles[:, 0])
        or not np.any(roles[:, 1])
    ):
        raise ConfigError(
            f"{d}: no ailerons and elevator (or ruddervators) found: windgpc drives the surfaces "
            f"AilL/AilR, Elev, Rud or RudevL/RudevR through fcs/cmd<surface>_ext_rad"
        )
    throttle = "fcs/cmdMotor_ext_nd" if pm.get_node("fcs/cmdMotor_ext_nd", False) else "fcs/throttle-cmd-norm"
    # the elements of JSBSim's inertia matrix about the CG (FGMassBalance::GetJ)
    ax = "xyz"
    i = [[fdm[f"inertia/i{ax[min(a, b)]}{ax[max(a, b)]}-slugs_ft2"] * SLUGFT2_KGM2 for b in range(3)]
         for a in range(3)]  # fmt: skip
    info = AircraftInfo(
        name=d.name,
        directory=str(d),
        files_sha256=_files_sha256(d),
        mass_kg=fdm["inertia/mass-slugs"] * SLUG_KG,
        inertia_body_kg_m2=tuple(tuple(r) for r in i),  # type: ignore[arg-type]
        wing_area_m2=fdm["metrics/Sw-sqft"] * FT_M**2,
        span_m=fdm["metrics/bw-ft"] * FT_M,
        chord_m=fdm["metrics/cbarw-ft"] * FT_M,
        cruise_airspeed_mps=_cruise_airspeed_mps(d),
        surfaces=tuple(specs),
        throttle_property=throttle,
        n_motors=int(fdm.get_propulsion().get_num_engines()),
    )
    return JsbsimAircraft(fdm, info, dt_s, origin_lat_deg, origin_lon_deg)
