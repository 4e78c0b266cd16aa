"""sitl's JSBSim engine: the same flight as the MTD's (scenario.py), flown by a JSBSim aircraft.

`fly_jsbsim(cfg)` is `scenario.fly` with the truth vehicle replaced by a JSBSim model loaded
through `offline_synth.jsbsim` (a shipped Rascal110 or Talon, or a directory): the same
scenarios and path, the same PX4-like autopilot (sitl.autopilot) acting on JSBSim's state, the
same sensor noise (sitl.sensors), MAVLink streams (sitl.mavlink_out), link faults, UDP, tlog
and truth file (sitl.truth, the same columns).

1. Trim by flying (offline_synth.jsbsim.flown_trim; JSBSim's own trim fails on these
   electric motors): straight and level in still air at the start of the path's course, at
   `airspeed_mps` or the model's cruise airspeed. The propeller keeps its speed; the aircraft
   is then put at the start of the path, crabbed into the wind, at that trim.
2. The autopilot is tuned on the JSBSim aircraft, as sitl tunes it on the nominal MTD
   (`scenario.nominal_tuning`): the trim, and the control effectiveness and rate damping of
   the frozen-airframe evaluator at trim (`jsbsim_tuning`); its gains are sitl's, but for
   throttle_min (`jsbsim_gains`).
3. Each step (dt 5 ms): the autopilot's u = (dT, da, de, dr) goes to the model's surfaces
   through offline_synth.jsbsim.mixing; the wind is set; JSBSim runs one step. JSBSim's
   order (FGFDMExec: propagate first, then the forces at the new state) makes a command set
   after reading the state at t act from t + dt: one step of latency, on top of the models'
   own 20 ms actuator delay.
4. Wind (`turbulence_model`): "jsbsim": JSBSim's Milspec Dryden turbulence (turb-type 3,
   20-ft wind 25/50/75 ft/s and severity 3/4/6 for light/moderate/severe: sitl.wind's
   15/30/45 kt), with its rotational components, on top of sitl's mean wind and drift; "sitl":
   sitl's frozen Dryden field (sitl.wind.WindModel, the MTD's), fed to JSBSim as its wind.
   Either way the truth's low-passed wind is sitl.wind.WindModel's (the MTD's code): for
   JSBSim's turbulence the model's frozen field is replaced by `_JsbsimGust`, which hands it
   JSBSim's gust instead, so the same exact ramp-input low-pass runs on the wind the aircraft met.
5. SERVO_OUTPUT_RAW: offline_synth.jsbsim.mixing.default_pwm_map (the MTD's AERT order, the
   model's deflection limits); the sidecar records it under "actuator_pwm_map".

The truth file's columns are the MTD's (sitl/truth.py): the 12 states with (u, v, w)_r relative
to the air (turbulence included), actual inputs from the surface positions (delta_a etc. by the
mixing's least squares) and the throttle position. The sidecar's format is
windgpc-sitl-truth/2: /1's keys, with "theta"/"theta_nominal" empty (JSBSim has no windgpc
coefficients), plus "engine", "aircraft", "flown_trim", "actuator_pwm_map" and the
turbulence model.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from offline_synth.jsbsim import FlightState, FlownTrim, JsbsimAircraft, load_aircraft, trim_by_flying
from offline_synth.jsbsim.flown_trim import effectiveness
from offline_synth.jsbsim.model import TURBULENCE_MILSPEC
from sitl.autopilot import Autopilot, AutopilotGains, Nominal, Path
from sitl.errors import ScenarioError
from sitl.excitation import Excitation
from sitl.mavlink_out import MavlinkOut, Sink, UdpLink, VehicleOutputs
from sitl.scenario import (
    ENGINE_FIELDS,
    FlightConfig,
    FlightSummary,
    LoopRecord,
    build_path,
    excitation_for,
    excite,
    flight_io,
)
from sitl.sensors import Sensors
from sitl.truth import TruthWriter
from sitl.wind import WindConfig, WindModel

G0 = 9.80665


class _JsbsimGust:
    """Stands in for WindModel's frozen Dryden field: `advance` returns the gust JSBSim made,
    in the heading axes WindModel rotates from (longitudinal, lateral-right, down), so that
    WindModel's total (mean + rotated gust) is JSBSim's total wind and its low-pass runs on it."""

    def __init__(self) -> None:
        self.gust_ned_mps = (0.0, 0.0, 0.0)
        self.heading_rad = 0.0
        self.last = (0.0, 0.0, 0.0)

    def set(self, gust_ned_mps: tuple[float, float, float], heading_rad: float) -> None:
        self.gust_ned_mps, self.heading_rad = gust_ned_mps, heading_rad

    def advance(self, ds_m: float) -> tuple[float, float, float]:
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        gn, ge, gd = self.gust_ned_mps
        self.last = (c * gn + s * ge, -s * gn + c * ge, gd)
        return self.last


def jsbsim_gains(base: AutopilotGains) -> AutopilotGains:
    """sitl's gains for a JSBSim aircraft: throttle_min 0. The MTD's 0.35 keeps its propeller
    model on the monotone branch of its thrust law; an electric motor has no such branch, and
    the shipped aircraft trim at 0.161 (Rascal110) and 0.080 (Talon). The attitude and rate
    loops need nothing per aircraft: they are in angular-acceleration units divided by the
    aircraft's own effectiveness, with its damping fed forward (jsbsim_tuning)."""
    return replace(base, throttle_min=0.0)


def jsbsim_tuning(ac: JsbsimAircraft, trim: FlownTrim) -> Nominal:
    """The autopilot's Nominal of a JSBSim aircraft: its flown trim, and the effectiveness and
    damping of the frozen-airframe evaluator at that trim (offline_synth.jsbsim.flown_trim)."""
    V, a, b = trim.airspeed_mps, trim.alpha_rad, trim.beta_rad
    state = FlightState(
        (0.0, 0.0, -trim.altitude_m),
        (0.0, trim.pitch_rad, 0.0),
        (V * math.cos(a) * math.cos(b), V * math.sin(b), V * math.sin(a) * math.cos(b)),
    )
    e = effectiveness(ac, state, trim.inputs)
    return Nominal(
        throttle_trim=trim.throttle,
        elevator_trim_rad=trim.elevator_rad,
        pitch_trim_rad=trim.pitch_rad,
        airspeed_mps=V,
        throttle_per_gamma=G0 / e.thrust_accel_mps2,  # m g / (dT/d delta_T)
        roll_eff=e.roll_radps2,
        pitch_eff=e.pitch_radps2,
        yaw_eff=e.yaw_radps2,
        qbar_ref_pa=0.5 * trim.rho_kg_m3 * V * V,
        roll_damping_per_s=e.roll_damping_per_s,
        pitch_damping_per_s=e.pitch_damping_per_s,
    )


def start_state(path: Path, cfg: FlightConfig, trim: FlownTrim, wind0: tuple[float, ...]) -> FlightState:
    """The trim at the start of the path, crabbed into the wind (as scenario.initial_state)."""
    chi = float(path.course[0])
    V, a, b = trim.airspeed_mps, trim.alpha_rad, trim.beta_rad
    w_cross = -math.sin(chi) * wind0[0] + math.cos(chi) * wind0[1]
    psi = chi - math.asin(max(min(w_cross / V, 0.5), -0.5))
    return FlightState(
        (float(path.n[0]), float(path.e[0]), -cfg.altitude_m),
        (0.0, trim.pitch_rad, psi),
        (V * math.cos(a) * math.cos(b), V * math.sin(b), V * math.sin(a) * math.cos(b)),
        (0.0, 0.0, 0.0),
        (float(wind0[0]), float(wind0[1]), float(wind0[2])),
    )


def sidecar_meta_jsbsim(
    cfg: FlightConfig, ac: JsbsimAircraft, trim: FlownTrim, wind: WindModel, seed_jsbsim: int
) -> dict[str, object]:
    """The truth sidecar of a JSBSim flight (format windgpc-sitl-truth/2, module docstring)."""
    d = asdict(cfg)
    w20, severity = TURBULENCE_MILSPEC[cfg.turbulence]
    turb: dict[str, Any] = (
        {"model": "jsbsim", "turb_type": 3 if cfg.turbulence != "none" else 0,
         "windspeed_at_20ft_AGL_fps": w20, "severity": severity, "randomseed": seed_jsbsim,
         "rotational": "atmosphere/p-, q-, r-turb-rad_sec enter the aero through the aero rates"}
        if cfg.turbulence_model == "jsbsim"
        else {"model": "sitl", "dryden": asdict(wind.params)}
    )  # fmt: skip
    return {
        "format": "windgpc-sitl-truth/2",
        "engine": "jsbsim",
        "scenario": cfg.scenario,
        "seed": cfg.seed,
        "params": cfg.params,
        "draws": 1,
        "theta": {},
        "theta_nominal": {},
        "aircraft": ac.info.to_dict(),
        "flown_trim": trim.to_dict(),
        "actuator_pwm_map": ac.info.pwm_map().to_dict(),
        "wind": {
            "mean_ned_mps": list(cfg.wind_ned_mps),
            "drift_ned_mps2": list(cfg.wind_drift_ned_mps2),
            "turbulence": cfg.turbulence,
            "turbulence_model": turb,
            "lowpass_cutoff_hz": cfg.lowpass_cutoff_hz,
            "lowpass": "first order, 1/(tau s + 1), tau = 1/(2 pi f_c)",
        },
        "home": asdict(cfg.home),
        "config": {k: v for k, v in d.items() if k != "home"},
        "engine_fields": list(ENGINE_FIELDS),
    }


def fly_jsbsim(
    cfg: FlightConfig,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[tuple[str, int] | None], None] | None = None,
    extra_sinks: tuple[Sink, ...] = (),
) -> FlightSummary:
    """Fly `cfg` (engine jsbsim) in-process; outputs as scenario.fly's."""
    cfg.validate()
    ac = load_aircraft(cfg.aircraft or "Rascal110", dt_s=cfg.dt_s, origin_lat_deg=cfg.home.lat_deg,
                       origin_lon_deg=cfg.home.lon_deg)  # fmt: skip
    ss = np.random.SeedSequence(cfg.seed)
    _rng_theta, rng_wind, rng_sens = (np.random.default_rng(s) for s in ss.spawn(3))
    path = build_path(cfg)
    trim = trim_by_flying(ac, airspeed_mps=cfg.airspeed_mps, altitude_m=cfg.altitude_m,
                          heading_rad=float(path.course[0]))  # fmt: skip
    nom = jsbsim_tuning(ac, trim)
    own = cfg.turbulence_model == "jsbsim"
    wind = WindModel(
        WindConfig(
            mean_wind_ned_mps=cfg.wind_ned_mps,
            mean_wind_drift_ned_mps2=cfg.wind_drift_ned_mps2,
            turbulence="none" if own else cfg.turbulence,
            turbulence_altitude_m=cfg.altitude_m,
            lowpass_cutoff_hz=cfg.lowpass_cutoff_hz,
        ),
        rng_wind,
    )
    gust = _JsbsimGust()
    seed_jsbsim = int(rng_wind.integers(1, 2**31 - 1))
    if own:
        wind.field = gust  # type: ignore[assignment]
        ac.set_turbulence(cfg.turbulence, seed_jsbsim)
    else:
        ac.set_turbulence("none", seed_jsbsim)
    r0 = ac.reset(start_state(path, cfg, trim, wind.total), trim.inputs)
    ap = Autopilot(path, cfg.altitude_m, trim.airspeed_mps, nom, jsbsim_gains(cfg.gains))
    ap.preset_integrators(trim.inputs, trim.pitch_rad)
    sensors = Sensors(cfg.sensor_noise, cfg.home, rng_sens)
    with flight_io(cfg, actuators=None, airspeed_trim_mps=trim.airspeed_mps,
                   extra_sinks=extra_sinks, on_ready=on_ready) as io:  # fmt: skip
        exc = excitation_for(cfg)
        summary = _loop(cfg, ac, r0, ap, wind, gust if own else None, sensors, io.out, io.truth, io.udp,
                        path, stop, exc)  # fmt: skip
        return io.summary(summary, lambda: sidecar_meta_jsbsim(cfg, ac, trim, wind, seed_jsbsim), exc)


def _loop(  # type: ignore[no-untyped-def]
    cfg: FlightConfig,
    ac: JsbsimAircraft,
    r,
    ap: Autopilot,
    wind: WindModel,
    gust: _JsbsimGust | None,
    sensors: Sensors,
    out: MavlinkOut,
    truth: TruthWriter | None,
    udp: UdpLink | None,
    path: Path,
    stop: threading.Event | None,
    exc: Excitation | None = None,
):
    """scenario._loop's schedule and record (scenario.LoopRecord) on the JSBSim aircraft."""
    pwm_map = ac.info.pwm_map()
    u_cmd = list(r.inputs_cmd)
    rec = LoopRecord(cfg)
    dt, steps = rec.dt, rec.steps
    k = 0
    for k in range(steps + 1):
        if stop is not None and stop.is_set():
            break
        t = k * dt
        t_us = round(t * 1e6)
        x = r.state12()
        vel = r.velocity_ned_mps
        if cfg.autopilot:
            u_cmd = ap.update(x, vel, r.airspeed_mps, r.specific_force_body_mps2[0], dt, r.rho_kg_m3)
            u_cmd = excite(exc, ap, path, t, vel, u_cmd)
        if k % rec.est_every == 0:
            est = sensors.measure(t_us, x, vel, r.specific_force_body_mps2, r.airspeed_mps, r.rho_kg_m3)
            out.tick(t_us, est, VehicleOutputs(tuple(u_cmd), pwm_map.pwm(u_cmd)))  # type: ignore[arg-type]
        rec.poll(k, udp, out)
        kind = rec.segment(ap, path)
        rec.sample(k, t, t_us, x, r.inputs_actual, u_cmd, r.airspeed_mps, wind, truth, ap, kind)
        if k == steps:
            break
        ac.set_inputs(u_cmd)
        psi = x[5]
        if gust is None:  # sitl's field: the wind at t + dt is JSBSim's wind for that step
            ac.set_wind(wind.step(t + dt, dt, r.airspeed_mps, psi))
            ac.step()
            r = ac.read()
        else:  # JSBSim's turbulence on sitl's mean wind; WindModel low-passes what JSBSim made
            mean = wind.mean_at(t + dt)
            ac.set_wind(mean)
            ac.step()
            r = ac.read()
            w = r.wind_total_ned_mps
            gust.set((w[0] - mean[0], w[1] - mean[1], w[2] - mean[2]), psi)
            wind.step(t + dt, dt, r.airspeed_mps, psi)
        if not all(math.isfinite(v) for v in r.velocity_air_body_mps) or r.airspeed_mps <= 1.0:
            raise ScenarioError(f"the aircraft departed controlled flight at t = {t:.2f} s")
        rec.pace(t + dt)
    return rec.result(k, out, 1, {})
