"""Payload layout -> typed record (:mod:`onboard.records`), one converter per message.

Every message the runtime uses is converted from the tuple of the payload fields its rule
names (:data:`onboard.mavlink.limits.RULES`), in that order: the converter runs the rule's
scalar check (which raises :class:`~onboard.mavlink.limits.Reject` with the counter name)
and builds the record. No pymavlink message object is made: a :class:`Layout` unpacks the
payload with the message's ``struct`` (from the dialect, the way pymavlink's
``MAVLink.decode`` does: a trimmed MAVLink2 payload, or a MAVLink1 one without extensions,
zero-padded to the full size) and picks the fields from the wire-order tuple.
Field equality with pymavlink's decode: tests/onboard/test_decode_fast.py.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as _mav

from onboard.fastpath.vectorized import struct_dtype
from onboard.mavlink.framing import CRC_EXTRA_REV, SIGNATURE_LEN, header_of, is_signed, msgid_of
from onboard.mavlink.limits import (
    HIGHRES_ACC_BITS,
    RULES,
    Check,
    Fields,
    check_attitude,
    check_attitude_quaternion,
    check_global_position_int,
    check_highres_imu,
    check_local_position_ned,
    check_servo_output_raw,
    check_vfr_hud,
    check_wind,
    check_wind_cov,
)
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
    Record,
    SystemTime,
    VfrHud,
    positional_maker,
)

Converter = Callable[[Fields], Record]

_make_attitude = positional_maker(Attitude)
_make_attitude_q = positional_maker(AttitudeQuaternion)
_make_body_rates = positional_maker(BodyRates)
_make_position = positional_maker(PositionNed)
_make_global = positional_maker(GlobalPosition)
_make_actuators = positional_maker(ActuatorOutputs)
_make_vfr_hud = positional_maker(VfrHud)
_make_system_time = positional_maker(SystemTime)


def attitude(v: Fields) -> Attitude:
    t = check_attitude(v)
    return _make_attitude(t, v[1], v[2], v[3], v[4], v[5], v[6])


def attitude_quaternion(v: Fields) -> AttitudeQuaternion:
    t = check_attitude_quaternion(v)
    return _make_attitude_q(t, v[1:5], v[5], v[6], v[7], None)


def highres_imu(v: Fields) -> BodyRates:
    t = check_highres_imu(v)
    return _make_body_rates(t, v[1], v[2], v[3], "HIGHRES_IMU", highres_accel(v[4], v[5], v[6], v[7]))


def highres_accel(updated: int, ax: float, ay: float, az: float) -> tuple[float, float, float] | None:
    """HIGHRES_IMU's specific force when flagged updated and finite (else None)."""
    if (int(updated) & HIGHRES_ACC_BITS) != HIGHRES_ACC_BITS:
        return None
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        return None
    return (ax, ay, az)


def local_position_ned(v: Fields) -> PositionNed:
    t = check_local_position_ned(v)
    return _make_position(t, v[1], v[2], v[3], v[4], v[5], v[6])


def global_position_int(v: Fields) -> GlobalPosition:
    t = check_global_position_int(v)
    _, lat, lon, alt, rel, vx, vy, vz, hdg = v
    return _make_global(t, lat * 1e-7, lon * 1e-7, alt * 1e-3, rel * 1e-3, vx * 1e-2, vy * 1e-2, vz * 1e-2,
                        None if hdg == 65535 else hdg * 1e-2)  # fmt: skip


def servo_output_raw(v: Fields) -> ActuatorOutputs:
    outputs = tuple(map(float, v[2:]))
    t = check_servo_output_raw(v)
    return _make_actuators(t, outputs, False, v[1], "SERVO_OUTPUT_RAW")


def vfr_hud(v: Fields) -> VfrHud:
    check_vfr_hud(v)
    airspeed, groundspeed, heading, throttle, alt, climb = v
    return _make_vfr_hud(airspeed, groundspeed, float(heading), float(throttle), alt, climb, None)


def system_time(v: Fields) -> SystemTime:
    return _make_system_time(int(v[0]), int(v[1]) * 1000)


def heartbeat(v: Fields) -> Heartbeat:
    """``v``: the sender's (sysid, compid), then the payload fields."""
    sysid, compid, mav_type, autopilot, base_mode, custom_mode, system_status = v
    return Heartbeat(
        sysid=int(sysid),
        compid=int(compid),
        mav_type=int(mav_type),
        autopilot=int(autopilot),
        base_mode=int(base_mode),
        custom_mode=int(custom_mode),
        system_status=int(system_status),
    )


def wind_cov(v: Fields) -> AutopilotWind:
    t = check_wind_cov(v)
    _, wind_n, wind_e, wind_z = v
    return AutopilotWind(
        time_boot_us=t,
        wind_n_mps=wind_n,
        wind_e_mps=wind_e,
        wind_d_mps=wind_z if math.isfinite(wind_z) else None,  # PX4: NaN without vertical wind
        var_n_m2ps2=None,
        var_e_m2ps2=None,
        source="WIND_COV",
    )


def wind_ardupilot(v: Fields) -> AutopilotWind:
    """ArduPilot WIND: ``direction`` is where the wind comes FROM (deg, clockwise from
    north), ``speed`` its speed in the ground plane; ``speed_z`` is ArduPilot's wind.z
    (NED, down positive). The velocity the air moves with is the opposite of the "from"
    direction: v_NED = -speed [cos(dir), sin(dir)]."""
    check_wind(v)
    direction, speed, speed_z = v
    d = math.radians(direction)
    return AutopilotWind(
        time_boot_us=None,
        wind_n_mps=-speed * math.cos(d),
        wind_e_mps=-speed * math.sin(d),
        wind_d_mps=speed_z,
        var_n_m2ps2=None,
        var_e_m2ps2=None,
        source="WIND",
    )


def command_ack(v: Fields) -> CommandAck:
    return CommandAck(command=int(v[0]), result=int(v[1]))


CONVERTERS: dict[int, Converter] = {
    _mav.MAVLINK_MSG_ID_ATTITUDE: attitude,
    _mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    _mav.MAVLINK_MSG_ID_HIGHRES_IMU: highres_imu,
    _mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    _mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    _mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    _mav.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    _mav.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    _mav.MAVLINK_MSG_ID_WIND_COV: wind_cov,
    _mav.MAVLINK_MSG_ID_WIND: wind_ardupilot,
    _mav.MAVLINK_MSG_ID_COMMAND_ACK: command_ack,
    _mav.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
}
if set(CONVERTERS) != set(RULES):
    raise AssertionError("every converted message has a rule in onboard.mavlink.limits, and only those")

SUPPORTED_MESSAGES: frozenset[str] = frozenset(_mav.mavlink_map[i].msgname for i in CONVERTERS)


class Layout:
    """One message id's payload: its ``struct``, the fields its rule picks from the unpacked
    (wire-order) tuple, its converter (None for a message this runtime does not use: such
    frames are verified and counted, not unpacked), and what the decoder needs besides:
    ``check`` (the rule's check, for a timed message whose records are only counted: it
    returns the boot time), ``timed`` and ``sender`` (limits.Rule), ``dtype`` (the payload's
    numpy dtype, for the columnar replay) and ``pick_index`` (what ``pick`` takes)."""

    __slots__ = (
        "check", "convert", "crc_extra_rev", "dtype", "msgid", "name", "pick", "pick_index", "sender", "size",
        "timed", "unpacker",
    )  # fmt: skip

    def __init__(self, msgid: int) -> None:
        t = _mav.mavlink_map[msgid]
        self.msgid = msgid
        self.name: str = t.msgname
        self.crc_extra_rev: bytes = CRC_EXTRA_REV[msgid]
        self.unpacker = t.unpacker
        self.size: int = t.unpacker.size
        rule = RULES.get(msgid)
        self.convert: Converter | None = CONVERTERS.get(msgid)
        self.check: Check | None = None
        self.timed = 0
        self.sender = False
        self.pick: Callable[[tuple[object, ...]], Fields] = tuple
        self.pick_index: tuple[int, ...] = ()  # what pick takes from the unpacked tuple
        self.dtype: np.dtype[np.void] | None = None  # the payload's numpy dtype (onboard.fastpath)
        if rule is None:
            return
        self.timed, self.sender = rule.timed, rule.sender
        if self.timed == 1:
            self.check = rule.check
        lengths, orders = list(t.lengths), list(t.orders)
        if "s" in t.unpacker.format:
            raise AssertionError(f"{t.msgname}: string fields are not converted")
        index = []  # position in the unpacked (wire order) tuple of each field
        for name in rule.fields:
            w = orders[t.fieldnames.index(name)]
            if lengths[w] != 1:
                raise AssertionError(f"{t.msgname}.{name}: array fields are not converted")
            index.append(sum(lengths[:w]))
        pick = operator.itemgetter(*index)
        self.pick = pick if len(index) > 1 else (lambda u: (pick(u),))
        self.pick_index = tuple(index)
        self.dtype = struct_dtype(t.unpacker.format)

    def fields(self, buf: bytes | bytearray, head: int, crc_end: int) -> Fields:
        """The rule's fields of the payload ``buf[head:crc_end]`` (the frame read in place)."""
        size = self.size
        if crc_end - head >= size:
            return self.pick(self.unpacker.unpack_from(buf, head))
        # a trimmed MAVLink2 payload / a MAVLink1 one without extensions: zero-padded
        return self.pick(self.unpacker.unpack(bytes(buf[head:crc_end]).ljust(size, b"\0")))


# Every message id of the dialect (built at import: the tables are small).
LAYOUTS: dict[int, Layout] = {i: Layout(i) for i in _mav.mavlink_map}
# The messages of the verified fast paths (Decoder.feed_frame_at, Decoder.feed_tlog, the columnar
# replay): the hot messages of a replay (a vectorised rule each) and the dialect's messages this
# runtime does not use (verified, counted, not decoded). HEARTBEAT, WIND, WIND_COV and COMMAND_ACK
# take the general path (Decoder._decode_verified); the columnar replay builds them one by one.
FAST: dict[int, Layout] = {i: lay for i, lay in LAYOUTS.items() if i not in RULES or RULES[i].ok is not None}


def record_of_frame(frame: bytes | bytearray) -> Record | None:
    """The record a verified frame makes, without any decoder bookkeeping (the columnar
    replay's messages outside its columns); None where the decoder makes none (a message it
    does not use, or rejected: the per-record paths count those)."""
    lay = LAYOUTS.get(msgid_of(frame))
    if lay is None or lay.convert is None:
        return None
    head, _, sysid, compid = header_of(frame)
    crc_end = len(frame) - 2 - (SIGNATURE_LEN if is_signed(frame) else 0)
    try:
        fields = lay.fields(frame, head, crc_end)
        return lay.convert((sysid, compid, *fields) if lay.sender else fields)
    except Exception:  # rejected (Reject) or a field of an unexpected type
        return None
