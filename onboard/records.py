"""Typed samples produced by every input source (live MAVLink, tlog, ULog).

No pymavlink or pyulog object ever leaves the module that parses it: sources convert
to the frozen dataclasses below. Conventions:

* Times are integers in microseconds since autopilot boot (``time_boot_us``) where the
  message carries such a time; messages without one (VFR_HUD, HEARTBEAT, WIND, ...) rely on
  the receive time in the :class:`Received` wrapper.
* Frames: NED is North-East-Down (local tangent frame of the autopilot's EKF); body axes
  are forward-right-down (FRD). Angles in radians unless the name says ``_deg``.
* Quaternions are Hamilton, scalar first (w, x, y, z), rotating body vectors into NED
  (the MAVLink ATTITUDE_QUATERNION and PX4 ``vehicle_attitude.q`` convention).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar


@dataclass(frozen=True, slots=True)
class Attitude:
    """Euler angles (ZYX: yaw, then pitch, then roll) of the body FRD frame w.r.t. NED.

    Body rates are in the body frame; ``None`` when the source has none (ULog
    ``vehicle_attitude`` from PX4 >= v1.10 dropped them: use :class:`BodyRates`).
    """

    time_boot_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_radps: float | None
    pitchspeed_radps: float | None
    yawspeed_radps: float | None


@dataclass(frozen=True, slots=True)
class AttitudeQuaternion:
    """Attitude quaternion (w, x, y, z), body FRD -> NED; ``reset_counter`` is the EKF's
    quaternion reset counter (ULog ``quat_reset_counter``), ``None`` over MAVLink."""

    time_boot_us: int
    q_wxyz: tuple[float, float, float, float]
    rollspeed_radps: float | None
    pitchspeed_radps: float | None
    yawspeed_radps: float | None
    reset_counter: int | None


@dataclass(frozen=True, slots=True)
class BodyRates:
    """Body angular rates p, q, r (FRD) in rad/s. ``source`` names the message/topic
    (``HIGHRES_IMU``, ``vehicle_angular_velocity``, ``vehicle_attitude``, ``sensor_combined``)."""

    time_boot_us: int
    p_radps: float
    q_radps: float
    r_radps: float
    source: str
    #: the accelerometer's specific force (body FRD, m/s^2) when the message carries it
    #: (HIGHRES_IMU flagging xacc..zacc updated, ULog sensor_combined); None otherwise
    accel_frd_mps2: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class PositionNed:
    """EKF local position and velocity in NED, metres and m/s (LOCAL_POSITION_NED,
    ULog ``vehicle_local_position``)."""

    time_boot_us: int
    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT converted to SI: degrees, metres (AMSL and above home), NED m/s."""

    time_boot_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_rel_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    heading_deg: float | None


@dataclass(frozen=True, slots=True)
class ActuatorOutputs:
    """Actuator outputs of one output group.

    ``normalized`` False: ``outputs`` are PWM pulse widths in microseconds
    (SERVO_OUTPUT_RAW, ULog ``actuator_outputs``). ``normalized`` True: normalized commands
    (ULog ``actuator_servos`` in [-1, 1], ``actuator_motors`` in [0, 1] (or [-1, 1] when
    reversible), ``actuator_controls_0`` = [roll, pitch, yaw, throttle, ...]); a NaN there
    means "channel unused / disarmed" (PX4's own convention), it is kept as is.
    ``port`` is the SERVO_OUTPUT_RAW port or the ULog multi-instance id; ``source`` the
    message or topic name.
    """

    time_boot_us: int
    outputs: tuple[float, ...]
    normalized: bool
    port: int
    source: str


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT; ``mav_type`` and ``autopilot`` are MAV_TYPE / MAV_AUTOPILOT enum values."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int


@dataclass(frozen=True, slots=True)
class VfrHud:
    """VFR_HUD. The MAVLink message has no time field (``time_boot_us`` None: use
    ``Received.recv_time_s``); a ULog airspeed topic read as VfrHud carries its timestamp
    and only the airspeed: its other fields are NaN (not carried by that source)."""

    airspeed_mps: float
    groundspeed_mps: float
    heading_deg: float
    throttle_pct: float
    alt_m: float
    climb_mps: float
    time_boot_us: int | None = None


@dataclass(frozen=True, slots=True)
class AutopilotWind:
    """The autopilot's own wind estimate (a peer, not a truth), wind velocity in NED
    (direction the air moves TO), m/s.

    Sources: PX4 WIND_COV (``time_boot_us`` from time_usec, no per-axis variance: ``None``),
    ArduPilot WIND (no time field: ``time_boot_us`` None; converted from "direction the wind
    comes FROM, deg" and horizontal speed: wind_n = -speed cos(dir), wind_e = -speed sin(dir),
    wind_d = speed_z), ULog ``wind`` / ``wind_estimate`` / ``estimator_wind`` (variances in
    m²/s², no vertical wind: ``wind_d_mps`` None).
    """

    time_boot_us: int | None
    wind_n_mps: float
    wind_e_mps: float
    wind_d_mps: float | None
    var_n_m2ps2: float | None
    var_e_m2ps2: float | None
    source: str


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: ``command`` is the MAV_CMD acknowledged, ``result`` a MAV_RESULT."""

    command: int
    result: int


@dataclass(frozen=True, slots=True)
class SystemTime:
    """SYSTEM_TIME: the autopilot's Unix time (0 if unknown) at a boot time."""

    time_unix_us: int
    time_boot_us: int


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """ULog ``vehicle_status`` (there is no HEARTBEAT in a ULog): ``mav_type`` is the
    MAV_TYPE PX4 reports (``system_type``), ``fixed_wing`` True when PX4 flies it as a
    fixed wing (``vehicle_type`` == 2, or ``not is_rotary_wing`` on old logs), ``None``
    when unknown."""

    time_boot_us: int
    mav_type: int | None
    armed: bool
    fixed_wing: bool | None
    in_transition: bool | None


Record = (
    Attitude
    | AttitudeQuaternion
    | BodyRates
    | PositionNed
    | GlobalPosition
    | ActuatorOutputs
    | Heartbeat
    | VfrHud
    | AutopilotWind
    | CommandAck
    | SystemTime
    | VehicleStatus
)


@dataclass(frozen=True, slots=True)
class Received:
    """One record with where it came from.

    ``sysid``/``compid``/``seq`` are the MAVLink header's (0, 0, None for ULog);
    ``recv_time_s`` is the receive time given by the I/O side (tlog: the 8-byte timestamp
    before the frame, Unix seconds; live: whatever clock the caller passes), ``None`` if
    not known (ULog).
    """

    record: Record
    sysid: int
    compid: int
    seq: int | None
    recv_time_s: float | None


@dataclass(frozen=True, slots=True)
class ReplayBatch:
    """A batch of a log replay for the estimator (:meth:`TlogReader.replay_batches`).

    ``items``: the records to feed, in log order. ``skipped``: records of message types
    the caller asked to have only counted (decoded and checked like the others, not built).
    ``rate_times``: for every record of the batch, ``items`` and skipped ones, the time the
    rate meter notes it at (``recv_time_s``, else the record's boot time; none if neither),
    by message name, in log order within each name.
    """

    items: list[Received]
    skipped: int = 0
    rate_times: dict[str, list[float]] = field(default_factory=dict)


_T = TypeVar("_T")


def positional_maker(cls: type[_T]) -> Callable[..., _T]:
    """A constructor of the frozen slots dataclass ``cls`` taking every field positionally,
    in declaration order: its own generated ``__init__``. (Writing the slots through their
    member descriptors from generated code is ~1.5 us per record faster, ~2 % of a replay,
    but needs ``exec``, which tests/reliability/test_safe_defaults.py rules out; a Python loop
    over the descriptors is slower than ``__init__``.)"""
    return cls


def euler_from_quaternion_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of a unit quaternion body -> NED.

    roll = atan2(2(wx + yz), 1 - 2(x² + y²)), pitch = asin(2(wy - zx)) (clipped to ±1),
    yaw = atan2(2(wz + xy), 1 - 2(y² + z²)); the same as PX4's ``matrix::Eulerf(q)`` away
    from pitch = ±90°.
    """
    s = 2.0 * (w * y - z * x)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
