"""The one table of message limits and accept rules: when a verified frame becomes a record.

A frame whose CRC (and signature) verified is still rejected when a value the runtime needs
is NaN, infinite or physically absurd (counter ``nan_field``), when its time field is a Unix
time instead of a boot time (``epoch_time``), or when HIGHRES_IMU flags its gyro fields as
not updated (``not_updated``). :data:`RULES` says, per message id, which payload fields the
message's record is made of (in the order its converter and its checks take them) and the
checks, in two forms side by side:

* ``check`` (scalar, one field tuple): raises :class:`Reject` with the counter name, else
  returns the record's boot time (µs) as the message gives it (None: the message has none).
  The per-frame path (``Decoder.feed``), the verified tlog path (``Decoder.feed_tlog``,
  ``feed_frame_at``) and the converters (:mod:`onboard.mavlink.conversion`) call it;
* ``ok`` (vectorised, one array per field): the rows ``check`` accepts, for the columnar
  replay (``onboard.fastpath.columns``), which ends a batch before the first rejected row and
  leaves it to the per-record paths to count. ``-L <= v <= L`` is the finiteness-and-limit
  test of both forms (False for NaN and ±inf). Equality of the two forms:
  tests/onboard/test_replay_columns.py; every path against the table:
  tests/onboard/test_decode_limits.py.

The order of the checks within a message decides the counter when several fail; it is the
order the converters have always checked in (e.g. HIGHRES_IMU: not_updated, then nan_field,
then epoch_time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as _mav

# Physical plausibility limits ("absurd" values are rejected like NaN).
MAX_ANGLE_RAD = 2.0 * math.pi + 1e-3  # some autopilots send yaw in [0, 2π)
MAX_PITCH_RAD = 0.5 * math.pi + 1e-3
MAX_RATE_RADPS = 50.0  # above any MEMS gyro's range (2000 °/s ≈ 34.9 rad/s)
MAX_POS_M = 1.0e7
MAX_SPEED_MPS = 1000.0
MAX_WIND_MPS = 100.0
MAX_WIND_DIR_DEG = 720.0
MAX_LAT_DEG = 90.0
MAX_LON_DEG = 180.0
QUAT_NORM_TOL = 0.1
Q_LIM = 1.0 + QUAT_NORM_TOL  # each quaternion component
# MAVLink "time_usec" is Unix time when this large (≥ 2001-09-09), boot time otherwise.
UNIX_TIME_MIN_US = 1_000_000_000_000_000
HIGHRES_GYRO_BITS = 0b111000  # HIGHRES_IMU fields_updated: xgyro, ygyro, zgyro
HIGHRES_ACC_BITS = 0b000111  # HIGHRES_IMU fields_updated: xacc, yacc, zacc
WRAP32_US = 1 << 32  # SERVO_OUTPUT_RAW's time_usec is a uint32: it wraps every 71.6 min

# The counters a rejected record is counted under (onboard.mavlink.decode's COUNTER_KEYS).
NAN_FIELD = "nan_field"
EPOCH_TIME = "epoch_time"
NOT_UPDATED = "not_updated"

Fields = tuple[Any, ...]  # a message's payload fields, as RULES[msgid].fields names them
Columns = list[NDArray[Any]]  # the same fields of many frames, one array each
Check = Callable[[Fields], int | None]
OkMany = Callable[[Columns], NDArray[np.bool_]]
BootMany = Callable[[Columns], NDArray[np.int64]]


class Reject(Exception):
    """A record could not be made from a verified frame; ``kind`` is the counter."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


def _in(a: NDArray[Any], lim: float) -> NDArray[np.bool_]:
    return (-lim <= a) & (a <= lim)  # False for NaN and beyond ±lim, as `-L <= v <= L`


# -- the hot messages of a replay: scalar and vectorised forms together ---------------------


def check_attitude(v: Fields) -> int:
    tb, roll, pitch, yaw, p, q, r = v
    if not (
        -MAX_ANGLE_RAD <= roll <= MAX_ANGLE_RAD and -MAX_ANGLE_RAD <= yaw <= MAX_ANGLE_RAD
        and -MAX_PITCH_RAD <= pitch <= MAX_PITCH_RAD and -MAX_RATE_RADPS <= p <= MAX_RATE_RADPS
        and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS
    ):  # fmt: skip
        raise Reject(NAN_FIELD)
    return tb * 1000  # (an int: a uint32 field)


def ok_attitude(f: Columns) -> NDArray[np.bool_]:
    _, roll, pitch, yaw, p, q, r = f
    ang, pit, rate = MAX_ANGLE_RAD, MAX_PITCH_RAD, MAX_RATE_RADPS
    return _in(roll, ang) & _in(yaw, ang) & _in(pitch, pit) & _in(p, rate) & _in(q, rate) & _in(r, rate)


def check_attitude_quaternion(v: Fields) -> int:
    tb, q1, q2, q3, q4, p, q, r = v
    if not (-Q_LIM <= q1 <= Q_LIM and -Q_LIM <= q2 <= Q_LIM and -Q_LIM <= q3 <= Q_LIM
            and -Q_LIM <= q4 <= Q_LIM):  # fmt: skip
        raise Reject(NAN_FIELD)
    if abs(math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4) - 1.0) > QUAT_NORM_TOL:
        raise Reject(NAN_FIELD)
    if not (-MAX_RATE_RADPS <= p <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS
            and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS):  # fmt: skip
        raise Reject(NAN_FIELD)
    return tb * 1000  # (an int: a uint32 field)


def ok_attitude_quaternion(f: Columns) -> NDArray[np.bool_]:
    _, q1, q2, q3, q4, p, q, r = f
    q1, q2, q3, q4 = (x.astype(np.float64) for x in (q1, q2, q3, q4))
    norm = np.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
    rate = MAX_RATE_RADPS
    return (
        _in(q1, Q_LIM) & _in(q2, Q_LIM) & _in(q3, Q_LIM) & _in(q4, Q_LIM)
        & (np.abs(norm - 1.0) <= QUAT_NORM_TOL)
        & _in(p, rate) & _in(q, rate) & _in(r, rate)
    )  # fmt: skip


def check_highres_imu(v: Fields) -> int:
    tu, p, q, r, updated = v[:5]
    if (updated & HIGHRES_GYRO_BITS) != HIGHRES_GYRO_BITS:
        raise Reject(NOT_UPDATED)
    if not (-MAX_RATE_RADPS <= p <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS
            and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS):  # fmt: skip
        raise Reject(NAN_FIELD)
    if tu >= UNIX_TIME_MIN_US:
        raise Reject(EPOCH_TIME)
    return tu  # type: ignore[no-any-return]


def ok_highres_imu(f: Columns) -> NDArray[np.bool_]:
    tu, p, q, r, updated = f[:5]
    bits, rate = HIGHRES_GYRO_BITS, MAX_RATE_RADPS
    return ((updated & bits) == bits) & _in(p, rate) & _in(q, rate) & _in(r, rate) & (tu < UNIX_TIME_MIN_US)


def check_local_position_ned(v: Fields) -> int:
    tb, x, y, z, vx, vy, vz = v
    if not (
        -MAX_POS_M <= x <= MAX_POS_M and -MAX_POS_M <= y <= MAX_POS_M and -MAX_POS_M <= z <= MAX_POS_M
        and -MAX_SPEED_MPS <= vx <= MAX_SPEED_MPS and -MAX_SPEED_MPS <= vy <= MAX_SPEED_MPS
        and -MAX_SPEED_MPS <= vz <= MAX_SPEED_MPS
    ):  # fmt: skip
        raise Reject(NAN_FIELD)
    return tb * 1000  # (an int: a uint32 field)


def ok_local_position_ned(f: Columns) -> NDArray[np.bool_]:
    _, x, y, z, vx, vy, vz = f
    pos, spd = MAX_POS_M, MAX_SPEED_MPS
    return _in(x, pos) & _in(y, pos) & _in(z, pos) & _in(vx, spd) & _in(vy, spd) & _in(vz, spd)


def check_global_position_int(v: Fields) -> int:
    lat, lon = v[1] * 1e-7, v[2] * 1e-7
    if abs(lat) > MAX_LAT_DEG or abs(lon) > MAX_LON_DEG:
        raise Reject(NAN_FIELD)
    return v[0] * 1000  # type: ignore[no-any-return]


def ok_global_position_int(f: Columns) -> NDArray[np.bool_]:
    lat, lon = f[1] * 1e-7, f[2] * 1e-7
    return (np.abs(lat) <= MAX_LAT_DEG) & (np.abs(lon) <= MAX_LON_DEG)


def check_servo_output_raw(v: Fields) -> int:
    tu = v[0]  # uint32: the decoder unwraps it against the sender's boot time
    if tu >= UNIX_TIME_MIN_US:
        raise Reject(EPOCH_TIME)
    return tu  # type: ignore[no-any-return]


def ok_servo_output_raw(f: Columns) -> NDArray[np.bool_]:
    return np.asarray(f[0] < UNIX_TIME_MIN_US)


def check_vfr_hud(v: Fields) -> None:
    airspeed, groundspeed, _, _, alt, climb = v
    if not (
        -MAX_SPEED_MPS <= airspeed <= MAX_SPEED_MPS and -MAX_SPEED_MPS <= groundspeed <= MAX_SPEED_MPS
        and -MAX_SPEED_MPS <= climb <= MAX_SPEED_MPS and -MAX_POS_M <= alt <= MAX_POS_M
    ):  # fmt: skip
        raise Reject(NAN_FIELD)


def ok_vfr_hud(f: Columns) -> NDArray[np.bool_]:
    air, ground, _, _, alt, climb = f
    spd = MAX_SPEED_MPS
    return _in(air, spd) & _in(ground, spd) & _in(climb, spd) & _in(alt, MAX_POS_M)


def check_system_time(v: Fields) -> int:
    return int(v[1]) * 1000  # no limits: the wall clock it gives is only reported


def ok_always(f: Columns) -> NDArray[np.bool_]:
    return np.ones(f[0].shape, dtype=bool)


# -- the other messages (per record only) ----------------------------------------------------


def check_wind_cov(v: Fields) -> int:
    # PX4 sends NaN wind_z when it does not estimate vertical wind: allowed, not checked.
    tu, wn, we, wd = v
    if not (-MAX_WIND_MPS <= wn <= MAX_WIND_MPS and -MAX_WIND_MPS <= we <= MAX_WIND_MPS):
        raise Reject(NAN_FIELD)
    if math.isfinite(wd) and not -MAX_WIND_MPS <= wd <= MAX_WIND_MPS:
        raise Reject(NAN_FIELD)
    if tu >= UNIX_TIME_MIN_US:
        raise Reject(EPOCH_TIME)
    return tu  # type: ignore[no-any-return]


def check_wind(v: Fields) -> None:
    direction, speed, speed_z = v
    if not (-MAX_WIND_DIR_DEG <= direction <= MAX_WIND_DIR_DEG and -MAX_WIND_MPS <= speed <= MAX_WIND_MPS
            and -MAX_WIND_MPS <= speed_z <= MAX_WIND_MPS):  # fmt: skip
        raise Reject(NAN_FIELD)


def check_nothing(v: Fields) -> None:
    return None


# The boot time (µs) of many records, as their check returns it for one (timed messages).
def boot_from_ms(f: Columns) -> NDArray[np.int64]:
    return f[0].astype(np.int64) * 1000  # time_boot_ms, the first field


def boot_from_us(f: Columns) -> NDArray[np.int64]:
    return f[0].astype(np.int64)  # time_usec, the first field


def boot_from_ms_second(f: Columns) -> NDArray[np.int64]:
    return f[1].astype(np.int64) * 1000  # SYSTEM_TIME's time_boot_ms


@dataclass(frozen=True)
class Rule:
    """How one message becomes a record (see the module docstring).

    ``fields``: the payload fields the record is made of, in the order ``check``, ``ok`` and
    the converter take them; ``check``/``ok``: the scalar and vectorised accept rules (``ok``
    None: the columnar replay does not take the message); ``timed``: what the record's time
    is (0 none, 1 the sender's boot time, 2 SERVO_OUTPUT_RAW's uint32 boot time, unwrapped);
    ``boot_many``: the boot times ``check`` returns, of many rows (timed 1, columnar);
    ``sender``: the converter also takes the frame's (sysid, compid), before the fields."""

    fields: tuple[str, ...]
    check: Check
    ok: OkMany | None = None
    timed: int = 0
    boot_many: BootMany | None = None
    sender: bool = False


_SERVOS = tuple(f"servo{i}_raw" for i in range(1, 17))

RULES: dict[int, Rule] = {
    _mav.MAVLINK_MSG_ID_ATTITUDE: Rule(
        ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
        check_attitude, ok_attitude, timed=1, boot_many=boot_from_ms),
    _mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: Rule(
        ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
        check_attitude_quaternion, ok_attitude_quaternion, timed=1, boot_many=boot_from_ms),
    _mav.MAVLINK_MSG_ID_HIGHRES_IMU: Rule(
        ("time_usec", "xgyro", "ygyro", "zgyro", "fields_updated", "xacc", "yacc", "zacc"),
        check_highres_imu, ok_highres_imu, timed=1, boot_many=boot_from_us),
    _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: Rule(
        ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"), check_local_position_ned, ok_local_position_ned,
        timed=1, boot_many=boot_from_ms),
    _mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Rule(
        ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg"),
        check_global_position_int, ok_global_position_int, timed=1, boot_many=boot_from_ms),
    _mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: Rule(
        ("time_usec", "port", *_SERVOS), check_servo_output_raw, ok_servo_output_raw, timed=2),
    _mav.MAVLINK_MSG_ID_VFR_HUD: Rule(
        ("airspeed", "groundspeed", "heading", "throttle", "alt", "climb"), check_vfr_hud, ok_vfr_hud),
    _mav.MAVLINK_MSG_ID_SYSTEM_TIME: Rule(
        ("time_unix_usec", "time_boot_ms"),
        check_system_time, ok_always, timed=1, boot_many=boot_from_ms_second),
    _mav.MAVLINK_MSG_ID_HEARTBEAT: Rule(
        ("type", "autopilot", "base_mode", "custom_mode", "system_status"), check_nothing, sender=True),
    _mav.MAVLINK_MSG_ID_WIND_COV: Rule(("time_usec", "wind_x", "wind_y", "wind_z"), check_wind_cov, timed=1),
    _mav.MAVLINK_MSG_ID_WIND: Rule(("direction", "speed", "speed_z"), check_wind),
    _mav.MAVLINK_MSG_ID_COMMAND_ACK: Rule(("command", "result"), check_nothing),
}  # fmt: skip

# The messages the columnar replay takes (a vectorised rule each).
COLUMNAR_IDS: frozenset[int] = frozenset(i for i, r in RULES.items() if r.ok is not None)
if any(RULES[i].timed == 1 and RULES[i].boot_many is None for i in COLUMNAR_IDS):
    raise AssertionError("a timed columnar message needs its boot times of many rows (boot_many)")
