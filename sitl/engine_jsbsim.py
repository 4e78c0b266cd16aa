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
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from offline_synth.jsbsim import FlightState, FlownTrim, JsbsimAircraft, load_aircraft, trim_by_flying
from offline_synth.jsbsim.flown_trim import effectiveness
from offline_synth.jsbsim.model import TURBULENCE_MILSPEC
from sitl.autopilot import Autopilot, AutopilotGains, Nominal, Path
from sitl.errors import ScenarioError
from sitl.faults import FaultInjector
from sitl.mavlink_out import MavlinkOut, Sink, UdpLink, VehicleOutputs
from sitl.scenario import (
    DEFAULT_EPOCH_UNIX_US,
    ENGINE_FIELDS,
    FlightConfig,
    FlightSummary,
    build_path,
    message_ids,
)
from sitl.sensors import Sensors
from sitl.tlog import TlogWriter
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
    epoch = cfg.epoch_unix_us
    if epoch is None:
        epoch = int(time.time() * 1e6) if cfg.realtime else DEFAULT_EPOCH_UNIX_US
    tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path else None
    truth: TruthWriter | None = None
    udp: UdpLink | None = None
    try:
        truth = TruthWriter(cfg.truth_path) if cfg.truth_path else None
        udp = UdpLink(cfg.udp_target, cfg.udp_bind) if cfg.udp_target else None
        sinks: list[Sink] = list(extra_sinks)
        if tlog is not None:
            sinks.append(tlog.write)
        if udp is not None:
            sinks.append(udp.send)
        injector = None
        if cfg.faults:
            injector = FaultInjector(cfg.faults, np.random.default_rng([cfg.seed, 0xFA17]), message_ids())
        out = MavlinkOut(cfg.home, None, epoch, sinks, faults=injector, airspeed_trim_mps=trim.airspeed_mps)
        if on_ready is not None:
            on_ready(udp.local_address if udp else None)
        summary = _loop(cfg, ac, r0, ap, wind, gust if own else None, sensors, out, truth, udp, path, stop)
        sidecar = None
        if truth is not None:
            sidecar = str(truth.write_sidecar(sidecar_meta_jsbsim(cfg, ac, trim, wind, seed_jsbsim)))
        return FlightSummary(
            **summary,
            tlog_path=cfg.tlog_path,
            truth_path=cfg.truth_path,
            sidecar_path=sidecar,
            udp_local=udp.local_address if udp else None,
            faults=dict(injector.counts) if injector is not None else {},
        )
    finally:
        if tlog is not None:
            tlog.close()
        if truth is not None:
            truth.close()
        if udp is not None:
            udp.close()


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
):
    """scenario._loop's schedule (estimator, truth, UDP polling) on the JSBSim aircraft."""
    from pymavlink.dialects.v20 import common as mav

    dt = cfg.dt_s
    steps = round(cfg.duration_s / dt)
    est_every = max(round(1.0 / (cfg.estimator_rate_hz * dt)), 1)
    truth_every = max(round(1.0 / (cfg.truth_rate_hz * dt)), 1)
    poll_every = max(round(0.01 / dt), 1)
    pwm_map = ac.info.pwm_map()
    u_cmd = list(r.inputs_cmd)
    xt_straight: list[float] = []
    aspd: list[float] = []
    alt: list[float] = []
    wall0 = time.perf_counter()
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
        if k % est_every == 0:
            est = sensors.measure(t_us, x, vel, r.specific_force_body_mps2, r.airspeed_mps, r.rho_kg_m3)
            out.tick(t_us, est, VehicleOutputs(tuple(u_cmd), pwm_map.pwm(u_cmd)))  # type: ignore[arg-type]
        if udp is not None and k % poll_every == 0:
            for data in udp.receive():
                out.handle(data)
        if cfg.autopilot:
            kind = path.segment_kind(ap.index)
            if kind == "straight":
                xt_straight.append(ap.cross_track_m)
        else:
            kind = "open_loop"
        if k % truth_every == 0:
            aspd.append(r.airspeed_mps)
            alt.append(-x[2])
            if truth is not None:
                ws = wind.sample(t)
                truth.row(
                    t, t_us, ws.total_ned_mps, ws.mean_ned_mps, ws.lowpass_ned_mps,
                    x, r.inputs_actual, u_cmd, r.airspeed_mps,
                    ap.segment, kind, ap.cross_track_m,
                )  # fmt: skip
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
        if cfg.realtime:
            ahead = (t + dt) / cfg.speed - (time.perf_counter() - wall0)
            if ahead > 0.002:
                time.sleep(ahead)
    wall = time.perf_counter() - wall0
    names = {v: k_.replace("MAVLINK_MSG_ID_", "") for k_, v in vars(mav).items()
             if k_.startswith("MAVLINK_MSG_ID_") and isinstance(v, int)}  # fmt: skip
    xt = np.abs(np.array(xt_straight)) if xt_straight else np.zeros(1)
    sim_t = k * dt
    return {
        "scenario": cfg.scenario,
        "seed": cfg.seed,
        "duration_s": sim_t,
        "steps": k,
        "wall_s": wall,
        "speedup": sim_t / wall if wall > 0 else math.inf,
        "draws": 1,
        "theta": {},
        "messages_sent": {names.get(m, str(m)): c for m, c in sorted(out.sent.items())},
        "messages_received": dict(out.received),
        "max_abs_cross_track_straight_m": float(np.max(xt)),
        "rms_cross_track_straight_m": float(np.sqrt(np.mean(xt**2))),
        "airspeed_mean_mps": float(np.mean(aspd)),
        "airspeed_std_mps": float(np.std(aspd)),
        "altitude_mean_m": float(np.mean(alt)),
        "altitude_std_m": float(np.std(alt)),
    }
