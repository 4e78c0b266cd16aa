"""Scenarios (paths) and the flight loop: truth vehicle + wind + autopilot + sensors + MAVLink.

Scenarios (positions NED relative to home, the ground station):
  passes  the paper's flight: north-south straight passes at 76 m above home at about 20 m/s,
          turning (semicircles) between them; a racetrack whose legs run at E = -R (north)
          and E = +R (south), so four passes take two laps. The flight keeps lapping.
  box     a square with rounded corners (four 90-degree turns a lap).
  loiter  a circle about home (turning all the time).
  identify  the passes racetrack with identification maneuvers on its straight legs (3-2-1-1 on
          elevator, aileron and rudder, a throttle doublet; sitl/excitation.py) and the streams
          identification needs at its rates (mavlink_out.IDENTIFY_RATES_HZ).

`fly(config)` runs one flight in-process and returns a `FlightSummary`; `stream_udp(config)`
is the same with a UDP link (PX4 SITL's onboard port by default) and wall-clock pacing.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from offline_synth.airframe import COEFFICIENT_NAMES, ActuatorMap, Airframe, load_airframe
from offline_synth.errors import TrimError
from offline_synth.trim import TrimResult, trim
from sitl.autopilot import Arc, Autopilot, AutopilotGains, Line, Nominal, Path
from sitl.errors import ParameterDrawError, ScenarioError
from sitl.excitation import Excitation, ExcitationConfig
from sitl.faults import FaultInjector, FaultSpec
from sitl.mavlink_out import IDENTIFY_RATES_HZ, IDENTIFY_TICK_HZ, MavlinkOut, Sink, UdpLink, VehicleOutputs
from sitl.sensors import Home, SensorNoise, Sensors
from sitl.tlog import TlogWriter
from sitl.truth import TruthWriter
from sitl.vehicle import ActuatorConfig, Vehicle
from sitl.wind import TURBULENCE_LEVELS, WindConfig, WindModel

SCENARIOS: tuple[str, ...] = ("passes", "box", "loiter", "identify")
PARAM_MODES: tuple[str, ...] = ("nominal", "sampled")
#: windgpc: the shared nonlinear model (sitl.vehicle); jsbsim: a JSBSim aircraft (sitl/engine_jsbsim.py)
ENGINES: tuple[str, ...] = ("windgpc", "jsbsim")
#: Whose turbulence a JSBSim flight meets: JSBSim's own Milspec Dryden (with its rotational
#: components) or sitl's frozen Dryden field (sitl.wind), fed to JSBSim as its wind.
TURBULENCE_MODELS: tuple[str, ...] = ("jsbsim", "sitl")
#: FlightConfig fields of the engine choice; the MTD's sidecar leaves them out (unchanged bytes).
ENGINE_FIELDS: tuple[str, ...] = ("engine", "aircraft", "turbulence_model")
DEFAULT_EPOCH_UNIX_US = 1_700_000_000_000_000  # fixed so that fast runs are reproducible


@dataclass(frozen=True)
class FlightConfig:
    """Everything one flight depends on. Units and frames in the names."""

    scenario: str = "passes"
    seed: int = 1
    duration_s: float = 300.0
    dt_s: float = 0.005  # RK4 step (200 Hz)
    turbulence: str = "moderate"
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_drift_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lowpass_cutoff_hz: float = 0.05
    params: str = "nominal"  # nominal | sampled (Table 5 draw, redrawn until it trims)
    max_draws: int = 100
    airframe_path: str | None = None
    altitude_m: float = 76.0  # above home
    airspeed_mps: float | None = None  # None: the airframe's trim airspeed
    pass_length_m: float = 800.0
    turn_radius_m: float = 120.0
    box_side_m: float = 500.0
    loiter_radius_m: float = 150.0
    sensor_noise: SensorNoise = field(default_factory=SensorNoise)
    estimator_rate_hz: float = 100.0
    home: Home = field(default_factory=Home)
    actuators: ActuatorConfig | None = None
    gains: AutopilotGains = field(default_factory=AutopilotGains)
    autopilot: bool = True  # False: hold the trim inputs (open loop)
    tlog_path: str | None = None
    truth_path: str | None = None
    truth_rate_hz: float = 50.0
    udp_target: tuple[str, int] | None = None
    udp_bind: tuple[str, int] = ("127.0.0.1", 0)
    realtime: bool = False
    speed: float = 1.0  # with realtime: pace at this multiple of the wall clock
    epoch_unix_us: int | None = None  # None: fixed epoch when fast, wall clock when realtime
    faults: tuple[FaultSpec, ...] = ()  # sitl.faults: injected link / autopilot faults
    engine: str = "windgpc"  # ENGINES; fly it with sitl.flight.fly
    aircraft: str | None = None  # jsbsim: a shipped name (Rascal110, Talon) or a directory
    turbulence_model: str = "jsbsim"  # jsbsim engine only: TURBULENCE_MODELS

    def validate(self) -> None:
        if self.engine not in ENGINES:
            raise ScenarioError(f"unknown engine {self.engine!r} (choose from {', '.join(ENGINES)})")
        if self.turbulence_model not in TURBULENCE_MODELS:
            raise ScenarioError(f"unknown turbulence model {self.turbulence_model!r} "
                                f"(choose from {', '.join(TURBULENCE_MODELS)})")  # fmt: skip
        if self.engine == "jsbsim" and (self.params != "nominal" or self.airframe_path is not None):
            raise ScenarioError("a JSBSim aircraft flies its own model: --params sampled and --airframe "
                                "are for the windgpc engine")  # fmt: skip
        if self.engine == "windgpc" and self.aircraft is not None:
            raise ScenarioError("--aircraft needs --engine jsbsim")
        if self.scenario not in SCENARIOS:
            raise ScenarioError(f"unknown scenario {self.scenario!r} (choose from {', '.join(SCENARIOS)})")
        if self.turbulence not in TURBULENCE_LEVELS:
            raise ScenarioError(
                f"unknown turbulence {self.turbulence!r} (choose from {', '.join(TURBULENCE_LEVELS)})"
            )
        if self.params not in PARAM_MODES:
            raise ScenarioError(f"params must be nominal or sampled, got {self.params!r}")
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ScenarioError(f"duration must be > 0 s, got {self.duration_s:g}")
        if not 0 < self.dt_s <= 0.005:
            raise ScenarioError(f"dt must be in (0, 0.005] s (RK4 at >= 200 Hz), got {self.dt_s}")
        if self.lowpass_cutoff_hz <= 0:
            raise ScenarioError("lowpass cutoff must be > 0 Hz")
        if self.truth_rate_hz <= 0 or self.estimator_rate_hz <= 0:
            raise ScenarioError("truth and estimator rates must be > 0 Hz")
        for name in ("pass_length_m", "turn_radius_m", "box_side_m", "loiter_radius_m"):
            if getattr(self, name) <= 0:
                raise ScenarioError(f"{name} must be > 0")
        if self.altitude_m <= 0:
            raise ScenarioError("altitude must be > 0 m above home")


@dataclass(frozen=True)
class TruthParameters:
    """The true aerodynamic coefficients and the trim they give."""

    theta: np.ndarray
    trim: TrimResult
    draws: int  # how many Table 5 draws it took (1 for nominal)


@dataclass(frozen=True)
class FlightSummary:
    """What a flight did (returned by `fly`)."""

    scenario: str
    seed: int
    duration_s: float
    steps: int
    wall_s: float
    speedup: float  # simulated seconds per wall-clock second
    draws: int
    theta: dict[str, float]
    messages_sent: dict[str, int]
    messages_received: dict[str, int]
    max_abs_cross_track_straight_m: float
    rms_cross_track_straight_m: float
    airspeed_mean_mps: float
    airspeed_std_mps: float
    altitude_mean_m: float
    altitude_std_m: float
    tlog_path: str | None
    truth_path: str | None
    sidecar_path: str | None
    udp_local: tuple[str, int] | None
    faults: dict[str, int] = field(default_factory=dict)  # what the fault injector did
    maneuvers: dict[str, int] = field(default_factory=dict)  # identify: completed maneuvers per axis


# ---------------------------------------------------------------- scenarios


def build_path(cfg: FlightConfig) -> Path:
    """The scenario's path (see the module docstring)."""
    if cfg.scenario in ("passes", "identify"):
        R, half = cfg.turn_radius_m, cfg.pass_length_m / 2
        return Path(
            [
                Line((-half, -R), (half, -R)),  # pass northbound
                Arc((half, 0.0), R, -math.pi / 2, math.pi),  # right turn at the north end
                Line((half, R), (-half, R)),  # pass southbound
                Arc((-half, 0.0), R, math.pi / 2, math.pi),  # right turn at the south end
            ]
        )
    if cfg.scenario == "box":
        s, r = cfg.box_side_m / 2, min(cfg.turn_radius_m, cfg.box_side_m / 3)
        a = s - r
        return Path(
            [
                Line((-a, -s), (a, -s)),
                Arc((a, -a), r, -math.pi / 2, math.pi / 2),
                Line((s, -a), (s, a)),
                Arc((a, a), r, 0.0, math.pi / 2),
                Line((a, s), (-a, s)),
                Arc((-a, a), r, math.pi / 2, math.pi / 2),
                Line((-s, a), (-s, -a)),
                Arc((-a, -a), r, math.pi, math.pi / 2),
            ]
        )
    if cfg.scenario == "loiter":
        return Path([Arc((0.0, 0.0), cfg.loiter_radius_m, math.pi, 2 * math.pi)])
    raise ScenarioError(f"unknown scenario {cfg.scenario!r}")


def true_parameters(
    af: Airframe, params: str, rng: np.random.Generator, max_draws: int, airspeed_mps: float
) -> TruthParameters:
    """Nominal theta, or Table 5 draws until one trims at `airspeed_mps` (counting draws)."""
    if params == "nominal":
        return TruthParameters(af.theta_mean, trim(af, airspeed_mps=airspeed_mps), 1)
    for k in range(1, max_draws + 1):
        theta = af.sample_theta(rng)
        try:
            return TruthParameters(theta, trim(af, theta, airspeed_mps=airspeed_mps), k)
        except TrimError:
            continue
    raise ParameterDrawError(f"no trimmable Table 5 draw in {max_draws} draws")


def _declared(af: Airframe, theta: Iterable[float]) -> dict[str, float]:
    """θ by name, the coefficients the airframe file declares only (the schema's others are 0)."""
    return {c.name: float(v) for c, v in zip(af.coefficients, theta, strict=True) if c.declared}


def nominal_tuning(af: Airframe, tr: TrimResult) -> Nominal:
    """Trim and control effectiveness of the nominal airframe (what the autopilot is tuned on)."""
    th = dict(zip(COEFFICIENT_NAMES, af.theta_mean))
    rho, V = tr.rho_kg_m3, tr.airspeed_mps
    qbar = 0.5 * rho * V * V
    dT_dthr = tr.dthrust_dthrottle_N  # (any propulsion model: offline_synth.trim)
    I = af.inertia_kg_m2
    S, b, c = af.area_m2, af.span_m, af.chord_m
    return Nominal(
        throttle_trim=float(tr.u[0]),
        elevator_trim_rad=float(tr.u[2]),
        pitch_trim_rad=float(tr.x[4]),
        airspeed_mps=V,
        throttle_per_gamma=af.mass_kg * af.trim.gravity_mps2 / dT_dthr,
        roll_eff=qbar * S * b * th["Clda"] / I[0, 0],
        pitch_eff=qbar * S * c * th["Cmde"] / I[1, 1],
        yaw_eff=qbar * S * b * th["Cndr"] / I[2, 2],
        qbar_ref_pa=qbar,
    )


def initial_state(path: Path, cfg: FlightConfig, tr: TrimResult, wind0: tuple[float, ...]):  # type: ignore[no-untyped-def]
    """Trimmed flight at the start of the path, crabbed into the wind to track the course."""
    chi = float(path.course[0])
    V = tr.airspeed_mps
    w_cross = -math.sin(chi) * wind0[0] + math.cos(chi) * wind0[1]
    psi = chi - math.asin(max(min(w_cross / V, 0.5), -0.5))
    x = [float(v) for v in tr.x]
    x[0], x[1], x[2] = float(path.n[0]), float(path.e[0]), -cfg.altitude_m
    x[5] = psi
    return x


def sidecar_meta(cfg: FlightConfig, af: Airframe, tp: TruthParameters, wind: WindModel) -> dict[str, object]:
    d = asdict(cfg)
    return {
        "format": "windgpc-sitl-truth/1",
        "scenario": cfg.scenario,
        "seed": cfg.seed,
        "params": cfg.params,
        "draws": tp.draws,
        "theta": _declared(af, tp.theta),
        "theta_nominal": _declared(af, af.theta_mean),
        "trim": tp.trim.to_dict(),
        "airframe": {"name": af.name, "source": af.source, "sha256": af.sha256},
        "wind": {
            "mean_ned_mps": list(cfg.wind_ned_mps),
            "drift_ned_mps2": list(cfg.wind_drift_ned_mps2),
            "turbulence": cfg.turbulence,
            "lowpass_cutoff_hz": cfg.lowpass_cutoff_hz,
            "lowpass": "first order, 1/(tau s + 1), tau = 1/(2 pi f_c)",
            "dryden": asdict(wind.params),
        },
        "home": asdict(cfg.home),
        "config": {k: v for k, v in d.items() if k not in ("home", *ENGINE_FIELDS)},
    }


# ---------------------------------------------------------------- what both engines share
# (scenario.fly here and engine_jsbsim.fly_jsbsim: the outputs, the loop's schedule and record)


@dataclass(frozen=True)
class FlightIO:
    """A flight's open outputs (`flight_io`): the MAVLink streams, truth writer and UDP link."""

    cfg: FlightConfig
    out: MavlinkOut
    truth: TruthWriter | None
    udp: UdpLink | None
    injector: FaultInjector | None

    def summary(
        self,
        loop: dict[str, Any],
        sidecar_meta: Callable[[], dict[str, object]],
        excitation: Excitation | None = None,
    ) -> FlightSummary:
        """The FlightSummary of the loop's record; writes the truth sidecar (`sidecar_meta()`,
        with the maneuvers flown under "excitation" for the identify scenario)."""
        sidecar = None
        if self.truth is not None:
            meta = sidecar_meta()
            if excitation is not None:
                meta["excitation"] = excitation.sidecar()
            sidecar = str(self.truth.write_sidecar(meta))
        done: dict[str, int] = {}
        for f in excitation.flown if excitation is not None else ():
            if f.completed:
                done[f.axis] = done.get(f.axis, 0) + 1
        return FlightSummary(
            **loop,
            tlog_path=self.cfg.tlog_path,
            truth_path=self.cfg.truth_path,
            sidecar_path=sidecar,
            udp_local=self.udp.local_address if self.udp else None,
            faults=dict(self.injector.counts) if self.injector is not None else {},
            maneuvers=done,
        )


@contextmanager
def flight_io(
    cfg: FlightConfig,
    *,
    actuators: ActuatorMap | None,
    airspeed_trim_mps: float,
    extra_sinks: tuple[Sink, ...] = (),
    on_ready: Callable[[tuple[str, int] | None], None] | None = None,
) -> Iterator[FlightIO]:
    """Open the flight's tlog, truth writer, UDP link, fault injector and MavlinkOut (as `cfg`
    asks), call `on_ready(local_udp_address)`, and close them all on the way out."""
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
            # Its own stream (the seed's other streams are unchanged by adding faults).
            injector = FaultInjector(cfg.faults, np.random.default_rng([cfg.seed, 0xFA17]), message_ids())
        rates = IDENTIFY_RATES_HZ if cfg.scenario == "identify" else None
        out = MavlinkOut(
            cfg.home, actuators, epoch, sinks, rates_hz=rates, faults=injector,
            airspeed_trim_mps=airspeed_trim_mps,
        )  # fmt: skip
        if on_ready is not None:
            on_ready(udp.local_address if udp else None)
        yield FlightIO(cfg, out, truth, udp, injector)
    finally:
        if tlog is not None:
            tlog.close()
        if truth is not None:
            truth.close()
        if udp is not None:
            udp.close()


class LoopRecord:
    """The flight loop's schedule (steps, estimator / truth / UDP-poll periods, wall-clock
    pacing) and what it records (cross-track on straights, airspeed and altitude at the truth
    rate), for either engine. Make it just before the loop: it starts the wall clock."""

    def __init__(self, cfg: FlightConfig) -> None:
        self.cfg = cfg
        dt = self.dt = cfg.dt_s
        self.steps = round(cfg.duration_s / dt)
        # identify: the streams tick at the control rate, so SERVO_OUTPUT_RAW carries every command
        rate = cfg.estimator_rate_hz
        if cfg.scenario == "identify":
            rate = max(rate, IDENTIFY_TICK_HZ)
        self.est_every = max(round(1.0 / (rate * dt)), 1)
        self.truth_every = max(round(1.0 / (cfg.truth_rate_hz * dt)), 1)
        self.poll_every = max(round(0.01 / dt), 1)
        self.xt_straight: list[float] = []
        self.aspd: list[float] = []
        self.alt: list[float] = []
        self.wall0 = time.perf_counter()

    def poll(self, k: int, udp: UdpLink | None, out: MavlinkOut) -> None:
        """Hand what came in over UDP to `out` (every 10 ms)."""
        if udp is not None and k % self.poll_every == 0:
            for data in udp.receive():
                out.handle(data)

    def segment(self, ap: Autopilot, path: Path) -> str:
        """The segment kind the truth row gets; records the cross-track on straights."""
        if not self.cfg.autopilot:
            return "open_loop"
        kind = path.segment_kind(ap.index)
        if kind == "straight":
            self.xt_straight.append(ap.cross_track_m)
        return kind

    def sample(  # type: ignore[no-untyped-def]
        self, k: int, t: float, t_us: int, x, u_act, u_cmd, airspeed_mps: float,
        wind: WindModel, truth: TruthWriter | None, ap: Autopilot, kind: str,
    ) -> None:  # fmt: skip
        """At the truth rate: record airspeed and altitude, and write the truth row."""
        if k % self.truth_every == 0:
            self.aspd.append(airspeed_mps)
            self.alt.append(-x[2])
            if truth is not None:
                ws = wind.sample(t)
                truth.row(
                    t, t_us, ws.total_ned_mps, ws.mean_ned_mps, ws.lowpass_ned_mps,
                    x, u_act, u_cmd, airspeed_mps,
                    ap.segment, kind, ap.cross_track_m,
                )  # fmt: skip

    def pace(self, t_next: float) -> None:
        """With `realtime`: sleep until the wall clock reaches `t_next` (over `speed`)."""
        if self.cfg.realtime:
            ahead = t_next / self.cfg.speed - (time.perf_counter() - self.wall0)
            if ahead > 0.002:
                time.sleep(ahead)

    def result(self, k: int, out: MavlinkOut, draws: int, theta: dict[str, float]) -> dict[str, Any]:
        """FlightSummary's fields of the loop (all but the outputs), `k` steps flown."""
        from pymavlink.dialects.v20 import common as mav

        wall = time.perf_counter() - self.wall0
        names = {v: k_.replace("MAVLINK_MSG_ID_", "") for k_, v in vars(mav).items()
                 if k_.startswith("MAVLINK_MSG_ID_") and isinstance(v, int)}  # fmt: skip
        xt = np.abs(np.array(self.xt_straight)) if self.xt_straight else np.zeros(1)
        sim_t = k * self.dt
        return {
            "scenario": self.cfg.scenario,
            "seed": self.cfg.seed,
            "duration_s": sim_t,
            "steps": k,
            "wall_s": wall,
            "speedup": sim_t / wall if wall > 0 else math.inf,
            "draws": draws,
            "theta": theta,
            "messages_sent": {names.get(m, str(m)): c for m, c in sorted(out.sent.items())},
            "messages_received": dict(out.received),
            "max_abs_cross_track_straight_m": float(np.max(xt)),
            "rms_cross_track_straight_m": float(np.sqrt(np.mean(xt**2))),
            "airspeed_mean_mps": float(np.mean(self.aspd)),
            "airspeed_std_mps": float(np.std(self.aspd)),
            "altitude_mean_m": float(np.mean(self.alt)),
            "altitude_std_m": float(np.std(self.alt)),
        }


def excitation_for(cfg: FlightConfig) -> Excitation | None:
    """The identification sequencer of the identify scenario (flown with the autopilot), else None."""
    if cfg.scenario != "identify" or not cfg.autopilot:
        return None
    return Excitation(ExcitationConfig())


def excite(exc: Excitation | None, ap: Autopilot, path: Path, t: float, vel_ned: Any,
           u_cmd: list[float]) -> list[float]:  # fmt: skip
    """`u_cmd` with the identification maneuver's input added (unchanged without `exc`)."""
    if exc is None:
        return u_cmd
    straight = path.segment_kind(ap.index) == "straight"
    vg = max(math.hypot(float(vel_ned[0]), float(vel_ned[1])), 3.0)
    return exc.update(t, straight, path.remaining_in_segment_m(ap.index) / vg, u_cmd)


# ---------------------------------------------------------------- the flight loop


def fly(
    cfg: FlightConfig,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[tuple[str, int] | None], None] | None = None,
    extra_sinks: tuple[Sink, ...] = (),
) -> FlightSummary:
    """Fly one scenario in-process; writes the tlog / truth CSV / sidecar when paths are set,
    streams over UDP when `udp_target` is set. `stop` ends the flight early (checked every
    step); `on_ready(local_udp_address)` is called once the outputs are open. The windgpc
    engine only: sitl.flight.fly flies either engine."""
    cfg.validate()
    if cfg.engine != "windgpc":
        raise ScenarioError(f"scenario.fly flies the windgpc engine: fly {cfg.engine!r} with sitl.flight.fly")
    af = load_airframe(cfg.airframe_path)
    ss = np.random.SeedSequence(cfg.seed)
    rng_theta, rng_wind, rng_sens = (np.random.default_rng(s) for s in ss.spawn(3))
    V_ref = af.trim.airspeed_mps if cfg.airspeed_mps is None else float(cfg.airspeed_mps)
    tp = true_parameters(af, cfg.params, rng_theta, cfg.max_draws, V_ref)
    nom = nominal_tuning(af, trim(af, airspeed_mps=V_ref))
    wind = WindModel(
        WindConfig(
            mean_wind_ned_mps=cfg.wind_ned_mps,
            mean_wind_drift_ned_mps2=cfg.wind_drift_ned_mps2,
            turbulence=cfg.turbulence,
            turbulence_altitude_m=cfg.altitude_m,
            lowpass_cutoff_hz=cfg.lowpass_cutoff_hz,
        ),
        rng_wind,
    )
    path = build_path(cfg)
    x0 = initial_state(path, cfg, tp.trim, wind.total)
    act = cfg.actuators or ActuatorConfig(surface_max_rad=af.actuators.surface_max_rad)
    veh = Vehicle(af, tp.theta, x0, tp.trim.u, actuators=act)
    ap = Autopilot(path, cfg.altitude_m, V_ref, nom, cfg.gains)
    ap.preset_integrators(tp.trim.u, tp.trim.x[4])
    sensors = Sensors(cfg.sensor_noise, cfg.home, rng_sens)
    with flight_io(cfg, actuators=af.actuators, airspeed_trim_mps=tp.trim.airspeed_mps,
                   extra_sinks=extra_sinks, on_ready=on_ready) as io:  # fmt: skip
        exc = excitation_for(cfg)
        summary = _loop(cfg, af, tp, veh, ap, wind, sensors, io.out, io.truth, io.udp, path, stop, exc)
        return io.summary(summary, lambda: sidecar_meta(cfg, af, tp, wind), exc)


def _loop(  # type: ignore[no-untyped-def]
    cfg: FlightConfig,
    af: Airframe,
    tp: TruthParameters,
    veh: Vehicle,
    ap: Autopilot,
    wind: WindModel,
    sensors: Sensors,
    out: MavlinkOut,
    truth: TruthWriter | None,
    udp: UdpLink | None,
    path: Path,
    stop: threading.Event | None,
    exc: Excitation | None = None,
):
    u_trim = [float(v) for v in tp.trim.u]
    u_cmd = list(u_trim)
    rho = veh.rho
    rec = LoopRecord(cfg)
    dt, steps = rec.dt, rec.steps
    est = None
    k = 0
    for k in range(steps + 1):
        if stop is not None and stop.is_set():
            break
        t = k * dt
        t_us = round(t * 1e6)
        w0 = wind.total
        vel = veh.velocity_ned(w0)
        if cfg.autopilot:
            f_body = veh.specific_force_body()
            u_cmd = excite(exc, ap, path, t, vel, ap.update(veh.x, vel, veh.airspeed_mps, f_body[0], dt, rho))
        if k % rec.est_every == 0:
            f_body = veh.specific_force_body()
            est = sensors.measure(t_us, veh.x, vel, f_body, veh.airspeed_mps, rho)
            pwm = tuple(float(v) for v in af.actuators.inputs_to_pwm(veh.limit(u_cmd)))
            out.tick(t_us, est, VehicleOutputs(tuple(u_cmd), pwm))  # type: ignore[arg-type]
        rec.poll(k, udp, out)
        kind = rec.segment(ap, path)
        rec.sample(k, t, t_us, veh.x, veh.u_act, u_cmd, veh.airspeed_mps, wind, truth, ap, kind)
        if k == steps:
            break
        w1 = wind.step(t + dt, dt, veh.airspeed_mps, veh.x[5])
        veh.step(u_cmd, w0, w1, dt)
        if not all(math.isfinite(v) for v in veh.x) or veh.x[6] <= 1.0:
            raise ScenarioError(f"the aircraft departed controlled flight at t = {t:.2f} s")
        rec.pace(t + dt)
    return rec.result(k, out, tp.draws, _declared(af, tp.theta))


def message_ids() -> dict[str, int]:
    """MAVLink message name -> id for the streams sitl sends (for fault specs)."""
    from pymavlink.dialects.v20 import common as mav

    from sitl.mavlink_out import DEFAULT_RATES_HZ

    return {mav.mavlink_map[i].msgname: i for i in DEFAULT_RATES_HZ if i in mav.mavlink_map}


def stream_udp(
    cfg: FlightConfig,
    target: tuple[str, int] = ("127.0.0.1", 14540),
    *,
    realtime: bool = True,
    stop: threading.Event | None = None,
    on_ready: Callable[[tuple[str, int] | None], None] | None = None,
) -> FlightSummary:
    """Fly `cfg` streaming MAVLink to `target` over UDP (wall-clock paced by default)."""
    from dataclasses import replace

    return fly(replace(cfg, udp_target=target, realtime=realtime), stop=stop, on_ready=on_ready)


def default_output_dir_ok(path: str) -> bool:
    """True when `path`'s directory exists and is writable (for CLI messages)."""
    p = FsPath(path).expanduser().resolve().parent
    return p.is_dir()
