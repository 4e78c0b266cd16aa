"""Sans-I/O MAVLink decoder: bytes in, typed records out (in the manner of h11).

The I/O side (UDP/TCP/serial protocol, tlog reader) only calls :meth:`Decoder.feed` with
the bytes it got and the time it got them; nothing here reads or writes anything.

Framing is done here, payload decoding by pymavlink (``ardupilotmega`` v2 dialect, which
includes ``common``, so PX4 and ArduPilot streams both parse). pymavlink's own
``parse_char``/``parse_buffer`` (``robust_parsing=True``) was checked and not used for
framing, because:

* after a candidate frame fails (bad CRC, bad length) it drops the whole candidate length,
  so a junk 0xFD/0xFE byte with a large "length" swallows the good frames behind it;
* a frame with a message id it does not know is returned as a message without any CRC
  check, so junk that starts with 0xFD almost always "decodes" as an unknown message.

Here a candidate frame that does not verify (unknown id, bad CRC, bad structure) costs
one byte: scanning resumes at the byte after its start marker, so no verified frame is
ever lost behind junk, and every discarded byte is counted. Each step consumes at least
one byte, so junk cannot make it hang, and the buffer never holds more than one frame.

Counters (``Decoder.counters``, all ints):

``bytes_in``            bytes fed
``junk_bytes``          bytes discarded outside any verified frame
``frames_ok``           frames that verified (CRC, and signature when a key is set) and decoded
``bad_crc``             candidates of a known message id whose CRC did not match
``bad_data``            candidates with an impossible header (incompat flags) or a payload
                        pymavlink could not unpack
``unknown_msgid``       candidates whose message id is not in the dialect (the CRC cannot be
                        checked without the message's CRC_EXTRA, so they are not trusted)
``unsupported_type``    verified frames of a message this runtime does not use
``nan_field``           records rejected because a needed field was NaN, inf or absurd
``epoch_time``          records rejected because their time field is a Unix time, not boot time
``not_updated``         HIGHRES_IMU frames whose gyro fields are flagged as not updated
``lost``                frames missing according to the per-(sysid, compid) sequence numbers
``duplicate``           frames repeating the previous sequence number of their sender
``reordered``           frames arriving after a later one, filling a gap counted as lost
                        (``lost`` is decreased again: it counts frames never seen)
``seq_reset``           senders that restarted their sequence numbers (reboot)
``signed``              signed frames seen
``signed_no_key``       signed frames accepted without checking (no key given)
``bad_signature``       signed frames rejected (wrong signature or replayed timestamp)
``unsigned_rejected``   unsigned frames rejected because a key is set and unsigned is not allowed
``truncated``           a candidate frame left incomplete at :meth:`Decoder.close` (0 or 1
                        per close)

Sequence numbers are tracked per (sysid, compid) by this module: pymavlink's
``packet_loss()`` counts a duplicate as 255 lost frames. Duplicates and reordered frames
are counted, not dropped: dropping by time is the alignment stage's job.
"""

from __future__ import annotations

import binascii
import hashlib
import math
import operator
import re
import struct
from collections import deque, namedtuple
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as _mav

from onboard.fastpath.vectorized import struct_dtype
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    BodyRates,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    PositionNed,
    Received,
    Record,
    SystemTime,
    VfrHud,
    positional_maker,
)

COUNTER_KEYS: tuple[str, ...] = (
    "bytes_in",
    "junk_bytes",
    "frames_ok",
    "bad_crc",
    "bad_data",
    "unknown_msgid",
    "unsupported_type",
    "nan_field",
    "epoch_time",
    "not_updated",
    "lost",
    "duplicate",
    "reordered",
    "seq_reset",
    "signed",
    "signed_no_key",
    "bad_signature",
    "unsigned_rejected",
    "truncated",
)

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
_HEADER_V1 = 6
_HEADER_V2 = 10
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01
_MAGIC_RE = re.compile(b"[\xfd\xfe]")

# Physical plausibility limits ("absurd" values are rejected like NaN).
MAX_ANGLE_RAD = 2.0 * math.pi + 1e-3  # some autopilots send yaw in [0, 2π)
MAX_PITCH_RAD = 0.5 * math.pi + 1e-3
MAX_RATE_RADPS = 50.0  # above any MEMS gyro's range (2000 °/s ≈ 34.9 rad/s)
MAX_POS_M = 1.0e7
MAX_SPEED_MPS = 1000.0
MAX_WIND_MPS = 100.0
QUAT_NORM_TOL = 0.1
# MAVLink "time_usec" is Unix time when this large (≥ 2001-09-09), boot time otherwise.
_UNIX_TIME_MIN_US = 1_000_000_000_000_000
_HIGHRES_GYRO_BITS = 0b111000  # HIGHRES_IMU fields_updated: xgyro, ygyro, zgyro
_WRAP32_US = 1 << 32
_TS_LEN = 8  # a tlog record: 8-byte receive time before the frame
_TS = struct.Struct(">Q")  # big-endian uint64, µs since the Unix epoch


class _Reject(Exception):
    """A record could not be made from a verified frame; ``kind`` is the counter."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


def _finite(*values: float, limit: float = math.inf) -> None:
    for v in values:
        if not (math.isfinite(v) and abs(v) <= limit):
            raise _Reject("nan_field")


def _boot_us_from_usec(time_usec: int) -> int:
    if time_usec >= _UNIX_TIME_MIN_US:
        raise _Reject("epoch_time")
    return int(time_usec)


def _attitude(m: Any) -> Attitude:
    _finite(m.roll, m.yaw, limit=MAX_ANGLE_RAD)
    _finite(m.pitch, limit=MAX_PITCH_RAD)
    _finite(m.rollspeed, m.pitchspeed, m.yawspeed, limit=MAX_RATE_RADPS)
    return Attitude(
        time_boot_us=int(m.time_boot_ms) * 1000,
        roll_rad=m.roll,
        pitch_rad=m.pitch,
        yaw_rad=m.yaw,
        rollspeed_radps=m.rollspeed,
        pitchspeed_radps=m.pitchspeed,
        yawspeed_radps=m.yawspeed,
    )


def _attitude_quaternion(m: Any) -> AttitudeQuaternion:
    q = (m.q1, m.q2, m.q3, m.q4)
    _finite(*q, limit=1.0 + QUAT_NORM_TOL)
    if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > QUAT_NORM_TOL:
        raise _Reject("nan_field")
    _finite(m.rollspeed, m.pitchspeed, m.yawspeed, limit=MAX_RATE_RADPS)
    return AttitudeQuaternion(
        time_boot_us=int(m.time_boot_ms) * 1000,
        q_wxyz=q,
        rollspeed_radps=m.rollspeed,
        pitchspeed_radps=m.pitchspeed,
        yawspeed_radps=m.yawspeed,
        reset_counter=None,
    )


def _highres_imu(m: Any) -> BodyRates:
    if (int(m.fields_updated) & _HIGHRES_GYRO_BITS) != _HIGHRES_GYRO_BITS:
        raise _Reject("not_updated")
    _finite(m.xgyro, m.ygyro, m.zgyro, limit=MAX_RATE_RADPS)
    return BodyRates(
        time_boot_us=_boot_us_from_usec(m.time_usec),
        p_radps=m.xgyro,
        q_radps=m.ygyro,
        r_radps=m.zgyro,
        source="HIGHRES_IMU",
    )


def _local_position_ned(m: Any) -> PositionNed:
    _finite(m.x, m.y, m.z, limit=MAX_POS_M)
    _finite(m.vx, m.vy, m.vz, limit=MAX_SPEED_MPS)
    return PositionNed(
        time_boot_us=int(m.time_boot_ms) * 1000,
        x_m=m.x,
        y_m=m.y,
        z_m=m.z,
        vx_mps=m.vx,
        vy_mps=m.vy,
        vz_mps=m.vz,
    )


def _global_position_int(m: Any) -> GlobalPosition:
    lat, lon = m.lat * 1e-7, m.lon * 1e-7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise _Reject("nan_field")
    hdg = int(m.hdg)
    return GlobalPosition(
        time_boot_us=int(m.time_boot_ms) * 1000,
        lat_deg=lat,
        lon_deg=lon,
        alt_msl_m=m.alt * 1e-3,
        alt_rel_m=m.relative_alt * 1e-3,
        vn_mps=m.vx * 1e-2,
        ve_mps=m.vy * 1e-2,
        vd_mps=m.vz * 1e-2,
        heading_deg=None if hdg == 65535 else hdg * 1e-2,
    )


def _servo_output_raw(m: Any) -> ActuatorOutputs:
    outputs = tuple(float(getattr(m, f"servo{i}_raw")) for i in range(1, 17))
    return ActuatorOutputs(
        time_boot_us=_boot_us_from_usec(m.time_usec),
        outputs=outputs,
        normalized=False,
        port=int(m.port),
        source="SERVO_OUTPUT_RAW",
    )


def _heartbeat(m: Any) -> Heartbeat:
    h = m.get_header()
    return Heartbeat(
        sysid=int(h.srcSystem),
        compid=int(h.srcComponent),
        mav_type=int(m.type),
        autopilot=int(m.autopilot),
        base_mode=int(m.base_mode),
        custom_mode=int(m.custom_mode),
        system_status=int(m.system_status),
    )


def _vfr_hud(m: Any) -> VfrHud:
    _finite(m.airspeed, m.groundspeed, m.climb, limit=MAX_SPEED_MPS)
    _finite(m.alt, limit=MAX_POS_M)
    return VfrHud(
        airspeed_mps=m.airspeed,
        groundspeed_mps=m.groundspeed,
        heading_deg=float(m.heading),
        throttle_pct=float(m.throttle),
        alt_m=m.alt,
        climb_mps=m.climb,
    )


def _wind_cov(m: Any) -> AutopilotWind:
    # PX4 sends NaN wind_z when it does not estimate vertical wind.
    _finite(m.wind_x, m.wind_y, limit=MAX_WIND_MPS)
    wind_d = m.wind_z if math.isfinite(m.wind_z) else None
    if wind_d is not None:
        _finite(wind_d, limit=MAX_WIND_MPS)
    return AutopilotWind(
        time_boot_us=_boot_us_from_usec(m.time_usec),
        wind_n_mps=m.wind_x,
        wind_e_mps=m.wind_y,
        wind_d_mps=wind_d,
        var_n_m2ps2=None,
        var_e_m2ps2=None,
        source="WIND_COV",
    )


def _wind_ardupilot(m: Any) -> AutopilotWind:
    """ArduPilot WIND: ``direction`` is where the wind comes FROM (deg, clockwise from
    north), ``speed`` its speed in the ground plane; ``speed_z`` is ArduPilot's wind.z
    (NED, down positive). The velocity the air moves with is the opposite of the "from"
    direction: v_NED = -speed [cos(dir), sin(dir)]."""
    _finite(m.direction, limit=720.0)
    _finite(m.speed, m.speed_z, limit=MAX_WIND_MPS)
    d = math.radians(m.direction)
    return AutopilotWind(
        time_boot_us=None,
        wind_n_mps=-m.speed * math.cos(d),
        wind_e_mps=-m.speed * math.sin(d),
        wind_d_mps=m.speed_z,
        var_n_m2ps2=None,
        var_e_m2ps2=None,
        source="WIND",
    )


def _command_ack(m: Any) -> CommandAck:
    return CommandAck(command=int(m.command), result=int(m.result))


def _system_time(m: Any) -> SystemTime:
    return SystemTime(time_unix_us=int(m.time_unix_usec), time_boot_us=int(m.time_boot_ms) * 1000)


_CONVERTERS: dict[int, Callable[[Any], Record]] = {
    _mav.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    _mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    _mav.MAVLINK_MSG_ID_HIGHRES_IMU: _highres_imu,
    _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    _mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    _mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _servo_output_raw,
    _mav.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    _mav.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    _mav.MAVLINK_MSG_ID_WIND_COV: _wind_cov,
    _mav.MAVLINK_MSG_ID_WIND: _wind_ardupilot,
    _mav.MAVLINK_MSG_ID_COMMAND_ACK: _command_ack,
    _mav.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
}

SUPPORTED_MESSAGES: frozenset[str] = frozenset(_mav.mavlink_map[i].msgname for i in _CONVERTERS)
_MSG_NAMES: dict[int, str] = {i: t.msgname for i, t in _mav.mavlink_map.items()}


class _Layout:
    """Payload → fields of one message type, exactly as pymavlink's ``MAVLink.decode`` does it
    (zero-pad a trimmed MAVLink2 payload or a MAVLink1 one without extensions to the full
    size, unpack with the message's struct, reorder from wire order to field order, arrays as
    lists, strings cut at the first NUL), without its second CRC computation, its header
    object and its message object: the fields come back as a named tuple, which the
    converters read by attribute like the pymavlink message."""

    __slots__ = ("_build", "_size", "_unpacker")

    def __init__(self, msgtype: Any) -> None:
        self._unpacker = msgtype.unpacker
        self._size = msgtype.unpacker.size
        make = namedtuple(f"{msgtype.msgname}_fields", msgtype.fieldnames)._make  # type: ignore[misc,attr-defined]
        lengths, orders = list(msgtype.lengths), list(msgtype.orders)
        if sum(lengths) == len(lengths) and "s" not in msgtype.unpacker.format:
            pick = operator.itemgetter(*orders)
            self._build: Callable[[tuple[Any, ...]], Any] = (
                (lambda t: make(pick(t))) if len(orders) > 1 else (lambda t: make((pick(t),)))
            )
        else:
            spans = [(sum(lengths[:o]), lengths[o]) for o in orders]

            def build(t: tuple[Any, ...]) -> Any:
                vals: list[Any] = []
                for tip, n in spans:
                    f = t[tip]
                    if isinstance(f, bytes):
                        vals.append(f.rstrip(b"\x00"))
                    else:
                        vals.append(f if n == 1 else list(t[tip : tip + n]))
                return make(vals)

            self._build = build

    def fields(self, frame: bytearray, signed: bool) -> Any:
        head = _HEADER_V1 if frame[0] == MAGIC_V1 else _HEADER_V2
        end = len(frame) - 2 - (_SIGNATURE_LEN if signed else 0)
        if end - head >= self._size:
            return self._build(self._unpacker.unpack_from(frame, head))
        return self._build(self._unpacker.unpack(bytes(frame[head:end]).ljust(self._size, b"\0")))


# HEARTBEAT's converter reads the header from pymavlink's message object: decoded by pymavlink.
_LAYOUT_IDS = frozenset(_CONVERTERS) - {_mav.MAVLINK_MSG_ID_HEARTBEAT}
_LAYOUTS: dict[int, _Layout] = {}  # built on first use (import time)


def frame_length(buf: bytes | bytearray, i: int) -> int | None:
    """Total length of the candidate frame starting at ``buf[i]`` (a start marker), or
    ``None`` when its header is not complete yet; -1 when the header is impossible
    (MAVLink2 incompat flags other than "signed")."""
    n = len(buf) - i
    if buf[i] == MAGIC_V1:
        if n < 2:
            return None
        return buf[i + 1] + _HEADER_V1 + 2
    if n < 3:
        return None
    incompat = buf[i + 2]
    if incompat & ~_IFLAG_SIGNED:
        return -1
    signed = _SIGNATURE_LEN if incompat & _IFLAG_SIGNED else 0
    return buf[i + 1] + _HEADER_V2 + 2 + signed


def _msgid_of(frame: bytearray | bytes) -> int:
    if frame[0] == MAGIC_V1:
        return frame[5]
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


# MAVLink's checksum is CRC-16/MCRF4XX ("X.25"): polynomial 0x1021 bit-reflected (0x8408),
# init 0xFFFF, no final xor. A reflected CRC of the bytes b equals the bit-reversed
# non-reflected CRC (same polynomial, bit-reversed init: 0xFFFF) of the bit-reversed bytes,
# and binascii.crc_hqx is that non-reflected CRC-CCITT in C. So: reverse the bits of every
# byte (bytes.translate), crc_hqx, and compare with the stored CRC whose two bytes are also
# bit-reversed -- byte-swapped, since reversing 16 bits also swaps the bytes. Equality with
# pymavlink's x25crc is checked in tests/onboard/test_decode.py.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_CRC_EXTRA_REV: dict[int, bytes] = {
    i: bytes((_REV8[t.crc_extra],)) for i, t in _mav.mavlink_map.items()
}


def x25crc(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum, without CRC_EXTRA), as pymavlink's
    ``x25crc(data).crc``."""
    c = binascii.crc_hqx(bytes(data).translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def frame_crc_ok(frame: bytearray | bytes) -> bool | None:
    """CRC check of a complete candidate frame; ``None`` if its message id is unknown
    (the CRC_EXTRA seed is then unknown and the frame cannot be verified)."""
    extra = _CRC_EXTRA_REV.get(_msgid_of(frame))
    if extra is None:
        return None
    signed = frame[0] == MAGIC_V2 and bool(frame[2] & _IFLAG_SIGNED)
    crc_end = len(frame) - 2 - (_SIGNATURE_LEN if signed else 0)
    if crc_end < 6:
        return False
    rev = frame.translate(_REV8)  # every byte bit-reversed (see above)
    c = binascii.crc_hqx(extra, binascii.crc_hqx(memoryview(rev)[1:crc_end], 0xFFFF))
    return c == (rev[crc_end] << 8) | rev[crc_end + 1]


# -- fast path ---------------------------------------------------------------------------
# The messages of a replay's hot loop, converted straight from the unpacked payload tuple:
# the same checks and values as the converters above (``_finite(v, limit=L)`` is
# ``-L <= v <= L``: False for NaN and ±inf), without the named tuple of fields and with the
# records built by writing their slots (records.positional_maker). Each ``_fast_*`` takes
# the fields it needs, in the order of ``_FAST_FIELDS``; a ``_check_*`` runs a converter's
# checks only and returns the record's boot time (µs), for records that are only counted.
# Equality with the converters above: tests/onboard/test_decode_fast.py.

_make_attitude = positional_maker(Attitude)
_make_attitude_q = positional_maker(AttitudeQuaternion)
_make_body_rates = positional_maker(BodyRates)
_make_position = positional_maker(PositionNed)
_make_global = positional_maker(GlobalPosition)
_make_actuators = positional_maker(ActuatorOutputs)
_make_vfr_hud = positional_maker(VfrHud)
_make_system_time = positional_maker(SystemTime)
_make_received = positional_maker(Received)
_Q_LIM = 1.0 + QUAT_NORM_TOL


def _fast_attitude(v: tuple[Any, ...]) -> Attitude:
    tb, roll, pitch, yaw, p, q, r = v
    if not (
        -MAX_ANGLE_RAD <= roll <= MAX_ANGLE_RAD and -MAX_ANGLE_RAD <= yaw <= MAX_ANGLE_RAD
        and -MAX_PITCH_RAD <= pitch <= MAX_PITCH_RAD and -MAX_RATE_RADPS <= p <= MAX_RATE_RADPS
        and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS
    ):  # fmt: skip
        raise _Reject("nan_field")
    return _make_attitude(tb * 1000, roll, pitch, yaw, p, q, r)


def _check_attitude_quaternion(v: tuple[Any, ...]) -> int:
    tb, q1, q2, q3, q4, p, q, r = v
    if not (-_Q_LIM <= q1 <= _Q_LIM and -_Q_LIM <= q2 <= _Q_LIM and -_Q_LIM <= q3 <= _Q_LIM
            and -_Q_LIM <= q4 <= _Q_LIM):  # fmt: skip
        raise _Reject("nan_field")
    if abs(math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4) - 1.0) > QUAT_NORM_TOL:
        raise _Reject("nan_field")
    if not (-MAX_RATE_RADPS <= p <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS
            and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS):  # fmt: skip
        raise _Reject("nan_field")
    return int(tb * 1000)


def _fast_attitude_quaternion(v: tuple[Any, ...]) -> AttitudeQuaternion:
    t = _check_attitude_quaternion(v)
    return _make_attitude_q(t, v[1:5], v[5], v[6], v[7], None)


def _fast_highres_imu(v: tuple[Any, ...]) -> BodyRates:
    tu, p, q, r, updated = v
    if (updated & _HIGHRES_GYRO_BITS) != _HIGHRES_GYRO_BITS:
        raise _Reject("not_updated")
    if not (-MAX_RATE_RADPS <= p <= MAX_RATE_RADPS and -MAX_RATE_RADPS <= q <= MAX_RATE_RADPS
            and -MAX_RATE_RADPS <= r <= MAX_RATE_RADPS):  # fmt: skip
        raise _Reject("nan_field")
    if tu >= _UNIX_TIME_MIN_US:
        raise _Reject("epoch_time")
    return _make_body_rates(tu, p, q, r, "HIGHRES_IMU")


def _fast_local_position_ned(v: tuple[Any, ...]) -> PositionNed:
    tb, x, y, z, vx, vy, vz = v
    if not (
        -MAX_POS_M <= x <= MAX_POS_M and -MAX_POS_M <= y <= MAX_POS_M and -MAX_POS_M <= z <= MAX_POS_M
        and -MAX_SPEED_MPS <= vx <= MAX_SPEED_MPS and -MAX_SPEED_MPS <= vy <= MAX_SPEED_MPS
        and -MAX_SPEED_MPS <= vz <= MAX_SPEED_MPS
    ):  # fmt: skip
        raise _Reject("nan_field")
    return _make_position(tb * 1000, x, y, z, vx, vy, vz)


def _check_global_position_int(v: tuple[Any, ...]) -> int:
    lat, lon = v[1] * 1e-7, v[2] * 1e-7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise _Reject("nan_field")
    return int(v[0] * 1000)


def _fast_global_position_int(v: tuple[Any, ...]) -> GlobalPosition:
    _, lat, lon, alt, rel, vx, vy, vz, hdg = v
    t = _check_global_position_int(v)
    return _make_global(t, lat * 1e-7, lon * 1e-7, alt * 1e-3, rel * 1e-3, vx * 1e-2, vy * 1e-2, vz * 1e-2,
                        None if hdg == 65535 else hdg * 1e-2)  # fmt: skip


def _fast_servo_output_raw(v: tuple[Any, ...]) -> ActuatorOutputs:
    outputs = tuple(map(float, v[2:]))
    tu = v[0]
    if tu >= _UNIX_TIME_MIN_US:
        raise _Reject("epoch_time")
    return _make_actuators(tu, outputs, False, v[1], "SERVO_OUTPUT_RAW")


def _fast_vfr_hud(v: tuple[Any, ...]) -> VfrHud:
    airspeed, groundspeed, heading, throttle, alt, climb = v
    if not (
        -MAX_SPEED_MPS <= airspeed <= MAX_SPEED_MPS and -MAX_SPEED_MPS <= groundspeed <= MAX_SPEED_MPS
        and -MAX_SPEED_MPS <= climb <= MAX_SPEED_MPS and -MAX_POS_M <= alt <= MAX_POS_M
    ):  # fmt: skip
        raise _Reject("nan_field")
    return _make_vfr_hud(airspeed, groundspeed, float(heading), float(throttle), alt, climb, None)


def _check_system_time(v: tuple[Any, ...]) -> int:
    return int(v[1]) * 1000


def _fast_system_time(v: tuple[Any, ...]) -> SystemTime:
    return _make_system_time(int(v[0]), int(v[1]) * 1000)


_SERVOS = tuple(f"servo{i}_raw" for i in range(1, 17))
# msgid: (fields, fast converter, check-only converter or None, boot-time kind: 0 none, 1 the
# record's time_boot_us, 2 SERVO_OUTPUT_RAW's uint32 time to unwrap)
_FastSpec = tuple[tuple[str, ...], Callable[[Any], Record], Callable[[Any], int] | None, int]
_FAST_FIELDS: dict[int, _FastSpec] = {
    _mav.MAVLINK_MSG_ID_ATTITUDE: (
        ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
        _fast_attitude, None, 1),
    _mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (
        ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
        _fast_attitude_quaternion, _check_attitude_quaternion, 1),
    _mav.MAVLINK_MSG_ID_HIGHRES_IMU: (
        ("time_usec", "xgyro", "ygyro", "zgyro", "fields_updated"), _fast_highres_imu, None, 1),
    _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (
        ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"), _fast_local_position_ned, None, 1),
    _mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
        ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg"),
        _fast_global_position_int, _check_global_position_int, 1),
    _mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (("time_usec", "port", *_SERVOS), _fast_servo_output_raw, None, 2),
    _mav.MAVLINK_MSG_ID_VFR_HUD: (
        ("airspeed", "groundspeed", "heading", "throttle", "alt", "climb"), _fast_vfr_hud, None, 0),
    _mav.MAVLINK_MSG_ID_SYSTEM_TIME: (
        ("time_unix_usec", "time_boot_ms"), _fast_system_time, _check_system_time, 1),
}  # fmt: skip


class _Fast:
    """How the fast path handles one message id: unpack, pick the fields, convert (or only
    count it: ``convert`` None for a message this runtime does not use)."""

    __slots__ = (
        "check", "convert", "crc_extra_rev", "dtype", "msgid", "name", "pick", "pick_index", "size", "timed",
        "unpacker",
    )  # fmt: skip

    def __init__(self, msgid: int) -> None:
        t = _mav.mavlink_map[msgid]
        self.msgid = msgid
        self.name: str = t.msgname
        self.crc_extra_rev: bytes = _CRC_EXTRA_REV[msgid]
        self.unpacker: Any = t.unpacker
        self.size: int = t.unpacker.size
        spec = _FAST_FIELDS.get(msgid)
        self.convert: Callable[[Any], Record] | None = None
        self.check: Callable[[Any], int] | None = None
        self.timed = 0
        self.pick: Callable[[tuple[Any, ...]], tuple[Any, ...]] = tuple
        self.pick_index: tuple[int, ...] = ()  # what pick takes from the unpacked tuple
        self.dtype: np.dtype[np.void] | None = None  # the payload's numpy dtype (onboard.columnar)
        if spec is not None:
            names, self.convert, self.check, self.timed = spec
            if self.check is not None and self.timed != 1:
                raise AssertionError(f"{t.msgname}: a check-only converter returns a boot time")
            lengths, orders = list(t.lengths), list(t.orders)
            if "s" in t.unpacker.format:
                raise AssertionError(f"{t.msgname}: string fields are not handled by the fast path")
            index = []  # position in the unpacked (wire order) tuple of each field
            for name in names:
                w = orders[t.fieldnames.index(name)]
                if lengths[w] != 1:
                    raise AssertionError(f"{t.msgname}.{name}: arrays are not handled by the fast path")
                index.append(sum(lengths[:w]))
            self.pick = operator.itemgetter(*index)
            self.pick_index = tuple(index)
            self.dtype = struct_dtype(t.unpacker.format)


# Message ids the fast path takes: those above, and the dialect's messages this runtime does
# not use (verified, counted, not decoded). HEARTBEAT, WIND, WIND_COV and COMMAND_ACK take
# the general path (_decode_verified).
_FAST: dict[int, _Fast] = {
    i: _Fast(i) for i in _mav.mavlink_map if i in _FAST_FIELDS or i not in _CONVERTERS
}


class Decoder:
    """Incremental MAVLink decoder. Feed it bytes; it returns typed records.

    ``signing_key``: a 32-byte MAVLink2 secret key. Without one, signed frames are
    accepted unchecked and counted (``signed_no_key``); with one, their signature and
    timestamp are checked, and unsigned frames are accepted only if ``accept_unsigned``.

    Never raises on any input bytes. State is per instance; one decoder per link.
    """

    def __init__(self, *, signing_key: bytes | None = None, accept_unsigned: bool = True) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("MAVLink2 signing key must be 32 bytes")
        self._mav = _mav.MAVLink(None)
        self._mav.robust_parsing = True
        self._key = signing_key
        self._accept_unsigned = accept_unsigned
        self._sig_timestamps: dict[tuple[int, int, int], int] = {}
        self._buf = bytearray()
        self._buf_start = 0  # stream offset of self._buf[0]
        self._chunks: deque[tuple[int, float | None]] = deque()  # (stream offset, recv time)
        self._counters: dict[str, int] = dict.fromkeys(COUNTER_KEYS, 0)
        self._msg_counts: dict[str, int] = {}
        self._seq: dict[tuple[int, int], _SeqTracker] = {}
        self._last_boot_us: dict[tuple[int, int], int] = {}
        # Replay mode (TlogReader.replay_batches): records of these message ids are checked and
        # counted (skipped_records) but not returned; when rate_times is a dict, every record's
        # rate-meter time (receive time, else boot time) is appended to it by message name.
        self.count_only: frozenset[int] = frozenset()
        self.rate_times: dict[str, list[float]] | None = None
        self.skipped_records = 0

    @property
    def counters(self) -> dict[str, int]:
        """A copy of the counters (keys: :data:`COUNTER_KEYS`)."""
        return dict(self._counters)

    @property
    def msg_counts(self) -> dict[str, int]:
        """Verified frames by message name (e.g. ``{"ATTITUDE": 328, ...}``)."""
        return dict(self._msg_counts)

    @property
    def pending_bytes(self) -> int:
        """Bytes held waiting for the rest of a frame (at most one frame)."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview, recv_time_s: float | None = None) -> list[Received]:
        """Add bytes received at ``recv_time_s``; return the records completed by them.

        A frame's ``recv_time_s`` is that of the feed call that brought its first byte.
        """
        if len(data) == 0:
            return []
        self._counters["bytes_in"] += len(data)
        self._chunks.append((self._buf_start + len(self._buf), recv_time_s))
        self._buf += data
        return self._drain(final=False)

    def feed_frame(self, frame: bytearray, recv_time_s: float | None, crc_ok: bool) -> list[Received]:
        """Exactly ``feed(frame, recv_time_s)`` for the bytes of one candidate frame (a tlog
        record's), faster when nothing is pending and the caller has verified the frame's
        CRC (``crc_ok``: :func:`frame_crc_ok` returned True): no buffering, no search for the
        start marker, no second CRC computation."""
        if self._buf or not crc_ok:
            return self.feed(frame, recv_time_s)
        out: list[Received] = []
        self.feed_frame_at(frame, 0, len(frame), recv_time_s, out)
        return out

    def feed_frame_at(
        self, buf: bytearray, fs: int, end: int, recv_time_s: float | None, out: list[Received]
    ) -> None:
        """``out.extend(feed_frame(buf[fs:end], recv_time_s, True))``: the frame ``buf[fs:end]``,
        whose CRC the caller has verified, read where it is (the tlog reader's buffer). Unsigned
        frames of the messages in ``_FAST`` are decoded here, the others by the general path."""
        fast = None
        if not self._buf and self._key is None:
            if buf[fs] == MAGIC_V2:
                if not buf[fs + 2] & _IFLAG_SIGNED:
                    fast = _FAST.get(buf[fs + 7] | (buf[fs + 8] << 8) | (buf[fs + 9] << 16))
                    head, seq, sysid, compid = fs + _HEADER_V2, buf[fs + 4], buf[fs + 5], buf[fs + 6]
            else:
                fast = _FAST.get(buf[fs + 5])
                head, seq, sysid, compid = fs + _HEADER_V1, buf[fs + 2], buf[fs + 3], buf[fs + 4]
        if fast is None:
            out.extend(self._feed_verified_frame(buf[fs:end], recv_time_s))
            return
        # What _feed_verified_frame does for a frame that verifies, in line: the frame's bytes
        # are consumed; its chunk is the only one left (nothing was pending).
        c = self._counters
        c["bytes_in"] += end - fs
        start = self._buf_start
        self._buf_start = start + (end - fs)
        chunks = self._chunks
        chunks.clear()
        chunks.append((start, recv_time_s))
        c["frames_ok"] += 1
        name = fast.name
        counts = self._msg_counts
        counts[name] = counts.get(name, 0) + 1
        key = (sysid, compid)
        tracker = self._seq.get(key)
        if (tracker is not None and seq == (tracker.last + 1) & 0xFF and not tracker.missing
                and not tracker.streak):  # fmt: skip
            tracker.last = seq  # the next number, nothing pending (as _track_seq)
        else:
            self._track_seq(key, seq)
        convert = fast.convert
        if convert is None:
            c["unsupported_type"] += 1
            return
        size = fast.size
        if end - 2 - head >= size:
            fields = fast.pick(fast.unpacker.unpack_from(buf, head))
        else:  # a trimmed MAVLink2 payload / a MAVLink1 one without extensions: zero-padded
            fields = fast.pick(fast.unpacker.unpack(bytes(buf[head : end - 2]).ljust(size, b"\0")))
        skip = fast.msgid in self.count_only
        check = fast.check
        try:
            if skip and check is not None:  # only counted: the checks, not the record
                t = check(fields)
                self._last_boot_us[key] = t
                self.skipped_records += 1
                times = self.rate_times
                if times is not None:
                    _note(times, name, recv_time_s if recv_time_s is not None else t * 1e-6)
                return
            record: Any = convert(fields)
        except _Reject as r:
            c[r.kind] += 1
            return
        except Exception:  # a field of an unexpected type (as _accept)
            c["nan_field"] += 1
            return
        timed = fast.timed
        if timed == 1:
            self._last_boot_us[key] = record.time_boot_us
        elif timed == 2:
            record = self._unwrap_time(record, key)
        times = self.rate_times
        if times is not None:
            rt = recv_time_s if recv_time_s is not None else (record.time_boot_us * 1e-6 if timed else None)
            if rt is not None:
                lst = times.get(name)
                if lst is None:
                    times[name] = [rt]
                else:
                    lst.append(rt)
        if skip:
            self.skipped_records += 1
            return
        out.append(_make_received(record, sysid, compid, seq, recv_time_s))

    def feed_tlog(
        self, buf: bytearray, rev: bytes | bytearray, pos: int, last_ts: int | None,
        counts: dict[str, int], out: list[Received], limit: int,
    ) -> tuple[int, int | None]:  # fmt: skip
        """The tlog reader's common case, many records per call: from ``buf[pos]`` on, each
        whole record (8-byte big-endian receive time, µs, then a frame) whose frame is
        unsigned, of a message in ``_FAST`` and whose CRC verifies is decoded as
        ``feed_frame_at`` decodes it, its records appended to ``out``, and counted in the
        reader's ``counts`` (``tlog_records``, ``tlog_time_backwards``; ``last_ts`` is the
        previous record's time). ``rev`` is ``buf`` with every byte from ``pos`` on
        bit-reversed (the CRC). Stops at the first record that is not such a one (left for
        the general path), at the end of ``buf``, or once ``out`` holds ``limit`` records.
        Returns (position of the next record, its predecessor's time)."""
        if self._buf or self._key is not None:
            return pos, last_ts
        n = len(buf)
        revm = memoryview(rev)
        crc_hqx = binascii.crc_hqx
        unpack_ts = _TS.unpack_from
        fasts = _FAST
        c = self._counters
        msg_counts = self._msg_counts
        seqs = self._seq
        last_boot = self._last_boot_us
        count_only = self.count_only
        times = self.rate_times
        make_received = _make_received
        buf_start = self._buf_start
        n_bytes = n_ok = n_unsupported = n_records = n_backwards = n_skipped = 0
        last_chunk = None
        try:
            while pos + _TS_LEN + 3 <= n:
                fs = pos + _TS_LEN
                magic = buf[fs]
                if magic == MAGIC_V2:
                    if buf[fs + 2]:  # signed, or incompatible flags: the general path
                        break
                    end = fs + buf[fs + 1] + _HEADER_V2 + 2
                    if end > n:
                        break
                    fast = fasts.get(buf[fs + 7] | (buf[fs + 8] << 8) | (buf[fs + 9] << 16))
                    head, seq, sysid, compid = fs + _HEADER_V2, buf[fs + 4], buf[fs + 5], buf[fs + 6]
                elif magic == MAGIC_V1:
                    end = fs + buf[fs + 1] + _HEADER_V1 + 2
                    if end > n:
                        break
                    fast = fasts.get(buf[fs + 5])
                    head, seq, sysid, compid = fs + _HEADER_V1, buf[fs + 2], buf[fs + 3], buf[fs + 4]
                else:
                    break
                if fast is None:
                    break
                crc_end = end - 2  # CRC as frame_crc_ok computes it
                if crc_hqx(fast.crc_extra_rev, crc_hqx(revm[fs + 1 : crc_end], 0xFFFF)) != (
                        (rev[crc_end] << 8) | rev[crc_end + 1]):  # fmt: skip
                    break
                # A record whose frame verified: as the tlog reader and feed_frame_at take it.
                ts = unpack_ts(buf, pos)[0]
                n_records += 1
                if last_ts is not None and ts < last_ts:
                    n_backwards += 1
                last_ts = ts
                pos = end
                recv = ts * 1e-6
                last_chunk = (buf_start, recv)
                buf_start += end - fs
                n_bytes += end - fs
                n_ok += 1
                name = fast.name
                msg_counts[name] = msg_counts.get(name, 0) + 1
                key = (sysid, compid)
                tracker = seqs.get(key)
                if (tracker is not None and seq == (tracker.last + 1) & 0xFF and not tracker.missing
                        and not tracker.streak):  # fmt: skip
                    tracker.last = seq
                else:
                    self._track_seq(key, seq)
                convert = fast.convert
                if convert is None:
                    n_unsupported += 1
                    continue
                size = fast.size
                if crc_end - head >= size:
                    fields = fast.pick(fast.unpacker.unpack_from(buf, head))
                else:
                    fields = fast.pick(fast.unpacker.unpack(bytes(buf[head:crc_end]).ljust(size, b"\0")))
                skip = fast.msgid in count_only
                try:
                    if skip and fast.check is not None:
                        last_boot[key] = fast.check(fields)
                        n_skipped += 1
                        if times is not None:
                            lst = times.get(name)
                            if lst is None:
                                times[name] = [recv]
                            else:
                                lst.append(recv)
                        continue
                    record: Any = convert(fields)
                except _Reject as r:
                    c[r.kind] += 1
                    continue
                except Exception:  # a field of an unexpected type (as _accept)
                    c["nan_field"] += 1
                    continue
                timed = fast.timed
                if timed == 1:
                    last_boot[key] = record.time_boot_us
                elif timed == 2:
                    record = self._unwrap_time(record, key)
                if times is not None:
                    lst = times.get(name)
                    if lst is None:
                        times[name] = [recv]
                    else:
                        lst.append(recv)
                if skip:
                    n_skipped += 1
                    continue
                out.append(make_received(record, sysid, compid, seq, recv))
                if len(out) >= limit:
                    break
        finally:
            c["bytes_in"] += n_bytes
            c["frames_ok"] += n_ok
            c["unsupported_type"] += n_unsupported
            counts["tlog_records"] += n_records
            counts["tlog_time_backwards"] += n_backwards
            self.skipped_records += n_skipped
            if last_chunk is not None:
                self._buf_start = buf_start
                self._chunks.clear()
                self._chunks.append(last_chunk)
        return pos, last_ts

    def _feed_verified_frame(self, frame: bytearray, recv_time_s: float | None) -> list[Received]:
        """feed_frame for a frame whose CRC verified, nothing pending, by the general path."""
        if self._buf:
            return self.feed(frame, recv_time_s)
        self._counters["bytes_in"] += len(frame)
        start = self._buf_start
        self._chunks.append((start, recv_time_s))
        out: list[Received] = []
        if self._decode_verified(frame, start, out):
            self._buf_start = start + len(frame)
        else:  # its start marker is dropped (counted): scan the rest as feed would
            self._buf += frame
            del self._buf[:1]
            self._buf_start = start + 1
            out.extend(self._drain(final=False))
        while len(self._chunks) > 1 and self._chunks[1][0] <= self._buf_start:
            self._chunks.popleft()
        return out

    def close(self) -> list[Received]:
        """End of stream: decode what can still be decoded; each candidate frame left
        incomplete is counted as ``truncated`` (its bytes as junk)."""
        return self._drain(final=True)

    def _drain(self, final: bool) -> list[Received]:
        out: list[Received] = []
        consumed = self._scan(out, final)
        if consumed:
            del self._buf[:consumed]
            self._buf_start += consumed
        while len(self._chunks) > 1 and self._chunks[1][0] <= self._buf_start:
            self._chunks.popleft()
        return out

    # -- framing -----------------------------------------------------------------------

    def _scan(self, out: list[Received], final: bool) -> int:
        """Decode every complete candidate in the buffer; return bytes consumed.

        An incomplete candidate is waited for, unless the stream has ended (``final``) or
        a verified frame starts inside it: then it cannot be a frame (a real frame's
        payload would have to contain a whole frame whose CRC matches by chance, p ≈ 2⁻¹⁶),
        so its marker is dropped; frames behind a junk marker are not held back.
        """
        buf = self._buf
        n = len(buf)
        i = 0
        truncated_seen = False
        while i < n:
            match = _MAGIC_RE.search(buf, i)
            if match is None:
                self._counters["junk_bytes"] += n - i
                return n
            j = match.start()
            if j > i:
                self._counters["junk_bytes"] += j - i
                i = j
            flen = frame_length(buf, i)
            if flen is not None and flen < 0:
                self._reject_byte("bad_data")
                i += 1
                continue
            if flen is None or n - i < flen:
                if final:
                    # Only the first incomplete candidate counts as a truncated frame;
                    # markers inside it are just junk bytes.
                    if truncated_seen:
                        self._counters["junk_bytes"] += 1
                    else:
                        self._reject_byte("truncated")
                        truncated_seen = True
                elif self._verified_frame_after(i):
                    self._reject_byte("bad_data")
                else:
                    return i
                i += 1
                continue
            if self._try_frame(buf[i : i + flen], self._buf_start + i, out):
                i += flen
            else:
                i += 1
        return i

    def _verified_frame_after(self, i: int) -> bool:
        """True if a complete frame with a good CRC starts after ``buf[i]``."""
        buf = self._buf
        n = len(buf)
        for match in _MAGIC_RE.finditer(buf, i + 1):
            k = match.start()
            flen = frame_length(buf, k)
            if flen is not None and 0 < flen <= n - k and frame_crc_ok(buf[k : k + flen]):
                return True
        return False

    def _reject_byte(self, kind: str) -> None:
        self._counters[kind] += 1
        self._counters["junk_bytes"] += 1

    def _recv_time_at(self, offset: int) -> float | None:
        chunks = self._chunks
        while len(chunks) > 1 and chunks[1][0] <= offset:
            chunks.popleft()
        return chunks[0][1] if chunks else None

    def _try_frame(self, frame: bytearray, offset: int, out: list[Received]) -> bool:
        """Verify and decode one candidate. True if the frame was verified (its bytes are
        consumed), False if only its start marker is to be dropped."""
        crc = frame_crc_ok(frame)
        if crc is None:
            self._reject_byte("unknown_msgid")
            return False
        if not crc:
            self._reject_byte("bad_crc")
            return False
        return self._decode_verified(frame, offset, out)

    def _decode_verified(self, frame: bytearray, offset: int, out: list[Received]) -> bool:
        """The rest of :meth:`_try_frame`, for a frame whose CRC verified."""
        signed = frame[0] == MAGIC_V2 and bool(frame[2] & _IFLAG_SIGNED)
        if not self._signature_ok(frame, signed):
            return True  # the frame is intact (CRC good): consume it, counted as rejected
        msgid = _msgid_of(frame)
        try:
            msg = self._message_fields(frame, msgid, signed)
        except Exception:  # pymavlink raises MAVError, struct.error, ...: never escape
            self._reject_byte("bad_data")
            return False
        self._accept(msg, msgid, frame, offset, out)
        return True

    def _message_fields(self, frame: bytearray, msgid: int, signed: bool) -> Any:
        """The fields of a verified frame (a named tuple of pymavlink's layout, or pymavlink's
        message), None for a message this runtime does not use (only counted: not decoded).
        Raises what pymavlink raises on a frame it cannot decode."""
        layout = _LAYOUTS.get(msgid)
        if layout is None and msgid in _LAYOUT_IDS:
            layout = _LAYOUTS[msgid] = _Layout(_mav.mavlink_map[msgid])
        if layout is not None:
            return layout.fields(frame, signed)
        if msgid in _CONVERTERS:
            return self._mav.decode(frame)
        return None

    def _record_of_verified(self, frame: bytes) -> Record | None:
        """The record :meth:`_decode_verified` makes of an unsigned frame whose CRC verified,
        without any bookkeeping (onboard.fastpath.columns); None where it would make none."""
        msgid = _msgid_of(frame)
        try:
            msg = self._message_fields(bytearray(frame), msgid, False)
            convert = _CONVERTERS.get(msgid)
            return None if convert is None or msg is None else convert(msg)
        except Exception:  # rejected (_Reject) or undecodable: the per-record path counts it
            return None

    def _signature_ok(self, frame: bytearray, signed: bool) -> bool:
        c = self._counters
        if signed:
            c["signed"] += 1
        if self._key is None:
            if signed:
                c["signed_no_key"] += 1
            return True
        if not signed:
            if self._accept_unsigned:
                return True
            c["unsigned_rejected"] += 1
            return False
        digest = hashlib.sha256(self._key + bytes(frame[:-6])).digest()[:6]
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        if digest != bytes(frame[-6:]) or timestamp <= self._sig_timestamps.get(stream, -1):
            c["bad_signature"] += 1
            return False
        self._sig_timestamps[stream] = timestamp
        return True

    # -- records -----------------------------------------------------------------------

    def _accept(self, msg: Any, msgid: int, frame: bytearray, offset: int, out: list[Received]) -> None:
        c = self._counters
        c["frames_ok"] += 1
        name = _MSG_NAMES[msgid]
        self._msg_counts[name] = self._msg_counts.get(name, 0) + 1
        if frame[0] == MAGIC_V1:  # header: magic, len, seq, sysid, compid (v1); v2 adds flags
            seq, sysid, compid = frame[2], frame[3], frame[4]
        else:
            seq, sysid, compid = frame[4], frame[5], frame[6]
        self._track_seq((sysid, compid), seq)
        convert = _CONVERTERS.get(msgid)
        if convert is None or msg is None:
            c["unsupported_type"] += 1
            return
        try:
            record = convert(msg)
        except _Reject as r:
            c[r.kind] += 1
            return
        except Exception:  # a field pymavlink decoded but of an unexpected type
            c["nan_field"] += 1
            return
        record = self._unwrap_time(record, key=(sysid, compid))
        recv = self._recv_time_at(offset)
        times = self.rate_times
        if times is not None:  # the time the pipeline's rate meter notes (pipeline.record_time_s)
            t = getattr(record, "time_boot_us", None)
            if recv is not None:
                _note(times, _MSG_NAMES[msgid], recv)
            elif isinstance(t, int):
                _note(times, _MSG_NAMES[msgid], t * 1e-6)
        if msgid in self.count_only:
            self.skipped_records += 1
            return
        out.append(Received(record, sysid, compid, seq, recv))

    def _unwrap_time(self, record: Record, key: tuple[int, int]) -> Record:
        """SERVO_OUTPUT_RAW.time_usec is a uint32 (wraps every 71.6 min): unwrap it to the
        64-bit boot time closest to the sender's latest boot time from other messages."""
        t = getattr(record, "time_boot_us", None)
        if t is None:
            return record
        if isinstance(record, ActuatorOutputs) and record.source == "SERVO_OUTPUT_RAW":
            ref = self._last_boot_us.get(key)
            if ref is not None:
                k = round((ref - t) / _WRAP32_US)
                t_full = t + max(k, 0) * _WRAP32_US
                if t_full != t:
                    record = replace(record, time_boot_us=t_full)
            return record
        self._last_boot_us[key] = t
        return record

    def _track_seq(self, key: tuple[int, int], seq: int) -> None:
        tracker = self._seq.get(key)
        if tracker is None:
            self._seq[key] = _SeqTracker(seq)
            return
        if seq == (tracker.last + 1) & 0xFF and not tracker.missing and not tracker.streak:
            tracker.last = seq  # the next number, nothing pending: what update() does, no counts
            return
        for kind, delta in tracker.update(seq).items():
            self._counters[kind] += delta


def _note(times: dict[str, list[float]], name: str, t: float) -> None:
    lst = times.get(name)
    if lst is None:
        times[name] = [t]
    else:
        lst.append(t)


class _SeqTracker:
    """Sequence accounting for one sender (sysid, compid).

    A forward gap of g (1..127) counts g ``lost`` and remembers the missing numbers; one
    of those arriving later is ``reordered`` and no longer lost; any other number at most
    127 behind the newest is a ``duplicate``. Three such "behind" frames in a row mean the
    sender restarted its numbering (reboot, new link): the three are un-counted, the
    tracker restarts there, and ``seq_reset`` is counted.
    """

    _RESYNC_AFTER = 3

    def __init__(self, seq: int) -> None:
        self.last = seq
        self.missing: set[int] = set()
        self.streak: list[dict[str, int]] = []

    def _restart(self, seq: int) -> None:
        self.last = seq
        self.missing = set()
        self.streak = []

    def update(self, seq: int) -> dict[str, int]:
        gap = (seq - self.last - 1) % 256  # frames missing between the newest and this one
        if gap < 128:
            self.streak = []
            self.last = seq
            if gap:
                self.missing.update((seq - 1 - k) % 256 for k in range(gap))
            if self.missing:
                self.missing = {m for m in self.missing if 0 < (seq - m) % 256 < 128}
            return {"lost": gap} if gap else {}
        if seq in self.missing:
            self.missing.discard(seq)
            delta = {"reordered": 1, "lost": -1}
        else:
            delta = {"duplicate": 1}
        self.streak.append(delta)
        if len(self.streak) < self._RESYNC_AFTER:
            return delta
        undo: dict[str, int] = {"seq_reset": 1}
        for d in self.streak[:-1]:
            for kind, v in d.items():
                undo[kind] = undo.get(kind, 0) - v
        self._restart(seq)
        return undo
