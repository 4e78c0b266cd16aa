"""A flight log as the arrays identification needs, read through the runtime's own decoders.

A ``.tlog`` is read by :class:`onboard.sources.tlog.TlogReader` (the runtime's sans-IO MAVLink
decoder, its accept rules and its vehicle filter), a ``.ulg`` by
:func:`onboard.sources.ulog.read_ulog`; only their typed records (:mod:`onboard.records`) are
used here. The streams are put on one uniform time grid (``rate_hz``, default 200 Hz) by
linear interpolation over the span where all of them have data:

===========================  ==========================================================
attitude (roll, pitch, yaw)  ``Attitude`` (ATTITUDE, ULog ``vehicle_attitude``) or
                             ``AttitudeQuaternion`` converted to ZYX Euler angles
body rates p, q, r           ``BodyRates`` (HIGHRES_IMU, ULog gyro topics), else the attitude's
velocity NED                 ``PositionNed`` (LOCAL_POSITION_NED, ULog ``vehicle_local_position``)
airspeed                     ``VfrHud`` (VFR_HUD, ULog ``airspeed_validated``/``airspeed``)
inputs dT, da, de, dr        ``ActuatorOutputs`` through the base airframe's actuator map
===========================  ==========================================================

specific force              ``BodyRates.accel_frd_mps2`` (HIGHRES_IMU, ULog ``sensor_combined``)
                             when logged with the rates; else None, and identification takes it
                             from the velocity's exact derivative (offline_synth.identify.equations)

VFR_HUD carries no boot time: its receive time is put on the boot clock by the median offset
between receive and boot times of the records that carry both.

Every missing stream is a :class:`~offline_synth.errors.IdentifyError` naming it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from offline_synth.errors import IdentifyError
from onboard.errors import OnboardError
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    BodyRates,
    PositionNed,
    Received,
    VfrHud,
)

MIN_DURATION_S = 30.0  # shorter logs cannot hold a trimmed leg and a maneuver


class InputReader(Protocol):
    """What is used of the base airframe's ActuatorMap (onboard.actuators.InputMap)."""

    def inputs_of(
        self, out: Sequence[float], normalized: bool
    ) -> tuple[float, float, float, float] | None: ...


@dataclass(frozen=True)
class FlightLog:
    """One log on a uniform grid: times (s since boot), attitude (rad), body rates (rad/s),
    NED velocity (m/s), airspeed (m/s) and the inputs u = [dT, da, de, dr] (1, rad)."""

    path: str
    t_s: NDArray[np.float64]
    euler_rad: NDArray[np.float64]  # (n, 3) roll, pitch, yaw (yaw unwrapped)
    rates_radps: NDArray[np.float64]  # (n, 3) p, q, r
    vel_ned_mps: NDArray[np.float64]  # (n, 3)
    airspeed_mps: NDArray[np.float64]  # (n,)
    inputs: NDArray[np.float64]  # (n, 4) dT, da, de, dr
    rates_source: str
    accel_frd_mps2: NDArray[np.float64] | None = None  # (n, 3) the accelerometer's, when logged
    command_period_s: float = 0.0  # the actuator outputs' median sample period (0: not known)
    rates_period_s: float = 0.0  # the body rates' median sample period (0: not known)
    airspeed_period_s: float = 0.0  # the airspeed's median sample period (0: not known)

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


def _euler_of_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _records(path: Path) -> Iterable[Received]:
    from onboard.sources.logfile import open_log_file

    try:
        reader, _ = open_log_file(path)
        return list(reader)
    except OnboardError as exc:
        raise IdentifyError(str(exc)) from None


class _Streams:
    def __init__(self) -> None:
        self.att: list[tuple[float, float, float, float]] = []
        self.att_rates: list[tuple[float, float, float, float]] = []
        self.rates: list[tuple[float, float, float, float]] = []
        self.rate_src = ""
        self.acc: list[tuple[float, float, float, float]] = []
        self.vel: list[tuple[float, float, float, float]] = []
        self.air_boot: list[tuple[float, float]] = []
        self.air_recv: list[tuple[float, float]] = []
        self.act: list[tuple[float, tuple[float, ...], bool]] = []
        self.offsets: list[float] = []  # receive minus boot time (s) of timed records

    def add(self, rx: Received) -> None:
        r = rx.record
        t = getattr(r, "time_boot_us", None)
        ts = None if t is None else t * 1e-6
        if ts is not None and rx.recv_time_s is not None and len(self.offsets) < 20000:
            self.offsets.append(rx.recv_time_s - ts)
        if isinstance(r, Attitude):
            self.att.append((ts, r.roll_rad, r.pitch_rad, r.yaw_rad))  # type: ignore[arg-type]
            if (
                r.rollspeed_radps is not None
                and r.pitchspeed_radps is not None
                and r.yawspeed_radps is not None
            ):
                self.att_rates.append((ts, r.rollspeed_radps, r.pitchspeed_radps, r.yawspeed_radps))  # type: ignore[arg-type]
        elif isinstance(r, AttitudeQuaternion):
            self.att.append((ts, *_euler_of_quaternion(r.q_wxyz)))  # type: ignore[arg-type]
        elif isinstance(r, BodyRates):
            if not self.rate_src or r.source == self.rate_src:
                self.rate_src = r.source
                self.rates.append((ts, r.p_radps, r.q_radps, r.r_radps))  # type: ignore[arg-type]
                if r.accel_frd_mps2 is not None:
                    self.acc.append((ts, *r.accel_frd_mps2))  # type: ignore[arg-type]
        elif isinstance(r, PositionNed):
            self.vel.append((ts, r.vx_mps, r.vy_mps, r.vz_mps))  # type: ignore[arg-type]
        elif isinstance(r, VfrHud):
            if r.time_boot_us is not None:
                self.air_boot.append((r.time_boot_us * 1e-6, r.airspeed_mps))
            elif rx.recv_time_s is not None:
                self.air_recv.append((rx.recv_time_s, r.airspeed_mps))
        elif isinstance(r, ActuatorOutputs):
            self.act.append((ts, r.outputs, r.normalized))  # type: ignore[arg-type]


def _table(rows: Sequence[Sequence[float]], what: str, path: Path) -> NDArray[np.float64]:
    a = np.array(rows, dtype=float)
    if a.ndim == 2:
        a = a[np.all(np.isfinite(a), axis=1)]
    if a.ndim != 2 or len(a) < 10:
        raise IdentifyError(f"{path}: no {what} in the log")
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
    return a[keep]


def _check_rates(p: Path, min_rate_hz: float, **streams: NDArray[np.float64]) -> None:
    for name, a in streams.items():
        rate = 1.0 / float(np.median(np.diff(a[:, 0])))
        if rate < min_rate_hz:
            raise IdentifyError(
                f"{p}: {name} at {rate:.1f} Hz: identification up to the band's top needs "
                f">= {min_rate_hz:.0f} Hz of "
                "attitude, rates, velocity, airspeed and actuator outputs (docs/identification-flight.md)"
            )


def read_flight_log(path: str | Path, actuators: InputReader, rate_hz: float = 200.0,
                    min_rate_hz: float = 0.0) -> FlightLog:  # fmt: skip
    """The log at ``path`` on a ``rate_hz`` grid; IdentifyError names what it lacks, or a stream
    slower than ``min_rate_hz``."""
    p = Path(path)
    s = _Streams()
    for rx in _records(p):
        s.add(rx)
    att = _table(s.att, "attitude (ATTITUDE / vehicle_attitude)", p)
    if s.rates:
        rates, rsrc = _table(s.rates, "body rates", p), s.rate_src
    elif s.att_rates:
        rates, rsrc = _table(s.att_rates, "body rates", p), "ATTITUDE"
    else:
        raise IdentifyError(f"{p}: no body rates in the log (HIGHRES_IMU, or ATTITUDE's rates)")
    vel = _table(s.vel, "velocity (LOCAL_POSITION_NED / vehicle_local_position)", p)
    air_rows = list(s.air_boot)
    if not air_rows and s.air_recv and s.offsets:
        off = float(np.median(s.offsets))
        air_rows = [(t - off, v) for t, v in s.air_recv]
    air = _table(air_rows, "airspeed (VFR_HUD / airspeed_validated): identification needs a pitot", p)
    if not s.act:
        raise IdentifyError(f"{p}: no actuator outputs in the log (SERVO_OUTPUT_RAW / actuator_outputs)")
    u_rows = []
    for t, out, norm in s.act:
        u = actuators.inputs_of(out, norm)
        if u is not None:
            u_rows.append((t, *u))
    act = _table(u_rows, "actuator outputs the base airframe's actuator map can read", p)
    _check_rates(
        p, min_rate_hz, attitude=att, body_rates=rates, velocity=vel, airspeed=air, actuator_outputs=act
    )
    t0 = max(a[0, 0] for a in (att, rates, vel, air, act))
    t1 = min(a[-1, 0] for a in (att, rates, vel, air, act))
    if not t1 - t0 >= MIN_DURATION_S:
        raise IdentifyError(
            f"{p}: too short: {max(t1 - t0, 0.0):.1f} s with every stream present (identification needs "
            f">= {MIN_DURATION_S:.0f} s: trimmed legs with maneuvers)"
        )
    dt = 1.0 / rate_hz
    t = t0 + dt * np.arange(int((t1 - t0) / dt) + 1)

    def on_grid(a: NDArray[np.float64], unwrap: Sequence[int] = ()) -> NDArray[np.float64]:
        cols = []
        for j in range(1, a.shape[1]):
            y = np.unwrap(a[:, j]) if j in unwrap else a[:, j]
            cols.append(np.interp(t, a[:, 0], y))
        return np.stack(cols, axis=1)

    acc = None
    if len(s.acc) >= 0.9 * len(
        rates
    ):  # the accelerometer rides with the rates (HIGHRES_IMU, sensor_combined)
        a = _table(s.acc, "specific force", p)
        if a[0, 0] <= t[0] and a[-1, 0] >= t[-1]:
            acc = on_grid(a)
    return FlightLog(
        path=str(p),
        t_s=t,
        euler_rad=on_grid(att, unwrap=(3,)),
        rates_radps=on_grid(rates),
        vel_ned_mps=on_grid(vel),
        airspeed_mps=on_grid(air)[:, 0],
        inputs=on_grid(act),
        rates_source=rsrc,
        accel_frd_mps2=acc,
        command_period_s=float(np.median(np.diff(act[:, 0]))),
        rates_period_s=float(np.median(np.diff(rates[:, 0]))),
        airspeed_period_s=float(np.median(np.diff(air[:, 0]))),
    )
