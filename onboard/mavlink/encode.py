"""Sans-I/O MAVLink2 encoding: functions that return the bytes of one frame.

Frames are packed by pymavlink's ``ardupilotmega`` v2 dialect (always MAVLink 2, whatever
``MAVLINK20`` says: that variable only matters to ``mavutil``) with a ``MAVLink`` object
whose file is ``None``: nothing is written anywhere, the caller sends the bytes.

WIND_COV (id 231) mapping, following the message definition (common.xml: "despite the name,
this message does not actually contain any covariances but instead variability and accuracy
fields in terms of standard deviation (1-STD)"; every field below is in m/s but wind_alt):

=================  =================================================================
``time_usec``      the estimate's time, µs since autopilot boot
``wind_x/y/z``     wind mean, NED (North, East, Down), m/s
``horiz_accuracy`` "horizontal speed 1-STD accuracy". With the estimate's total error
                   covariance P (``cov_total_ned_m2ps2``, issue #14): sqrt(λ_max(P_h)),
                   P_h its 2×2 north-east block, i.e. the 1-σ of the horizontal error
                   in its worst direction (the largest of u·P_h·u over unit vectors u).
                   The definition names one number for a 2-D error; the worst direction
                   is chosen because a consumer reads it as the 1-σ of any horizontal
                   component (a crosswind, a headwind), and no component's 1-σ exceeds
                   it (the per-axis σ_n, σ_e and the mean-direction sqrt(tr P_h / 2)
                   are all ≤ it). Closed form of a symmetric 2×2 [[a, b], [b, c]]:
                   λ_max = (a + c)/2 + sqrt(((a − c)/2)² + b²).
                   Without a total covariance (``None``: a row that has none) the
                   fallback is the parametric diagonal ``var_ned_m2ps2``, as before
                   issue #14: sqrt(var_n + var_e), the RMS length of the horizontal
                   error vector.
``vert_accuracy``  "vertical speed 1-STD accuracy": sqrt(P_dd) of the total covariance,
                   else (fallback) sqrt(var_d) of the parametric diagonal
``var_horiz``      "variability of wind in XY, 1-STD estimated from a 1 Hz low-passed
``var_vert``       wind estimate" (m/s): the *variability* of the wind (turbulence), not
                   the uncertainty of the estimate, which has its own fields above. The
                   caller passes a 1-σ (the WIND_COV sink: sqrt of the turbulence
                   estimate's variance per horizontal axis, and vertically); NaN
                   ("unknown", as the definition allows) when there is none. PX4
                   itself puts var_n + var_e there; we do not, since that is the
                   accuracy.
``wind_alt``       altitude AMSL of the estimate, m (NaN if unknown)
=================  =================================================================

An accuracy whose variance is not finite or negative is 0, the definition's "unknown".

``wind_cov_message`` is the only place this mapping is written; ``encode_wind_cov``,
:class:`Encoder` and the WIND_COV sink (``onboard.sinks.mavlink_sink``) all go through it.

Signing (MAVLink2, optional): pass a :class:`Signing`; the 48-bit timestamp (10 µs units
since 2015-01-01) must increase from frame to frame on a link, which
:class:`Encoder` takes care of. A receiver accepts a new signed stream only if its
timestamp is at most a minute behind the receiver's own clock, so a live sender passes its
wall clock (``now_unix_s``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as _mav

MAV_TYPE_ONBOARD_CONTROLLER = _mav.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_INVALID = _mav.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE = _mav.MAV_STATE_ACTIVE
MAV_CMD_SET_MESSAGE_INTERVAL = _mav.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_COMP_ID_ONBOARD_COMPUTER = _mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191

# MAVLink2 signing epoch: 2015-01-01T00:00:00Z in Unix seconds.
SIGNING_EPOCH_UNIX_S = 1_420_070_400


@dataclass(frozen=True, slots=True)
class Signing:
    """MAVLink2 signing parameters for one frame: 32-byte secret key, link id (0-255) and
    timestamp in units of 10 µs since 2015-01-01 (48 bits)."""

    secret_key: bytes
    link_id: int
    timestamp_10us: int

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError("MAVLink2 signing key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("signing link_id must be in 0..255")
        if not 0 <= self.timestamp_10us < 1 << 48:
            raise ValueError("signing timestamp must fit in 48 bits")


def signing_timestamp_from_unix(unix_time_s: float) -> int:
    """MAVLink2 signing timestamp (10 µs units since 2015-01-01) for a Unix time."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def _packer(sysid: int, compid: int) -> _mav.MAVLink:
    """A pymavlink ``MAVLink`` object used only as a packer (file ``None``: no I/O)."""
    if not (0 <= sysid <= 255 and 0 <= compid <= 255):
        raise ValueError("sysid and compid must be in 0..255")
    return _mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _pack_with(mav: _mav.MAVLink, msg: _mav.MAVLink_message, seq: int, signing: Signing | None) -> bytes:
    """Pack ``msg`` with packer ``mav`` (its source ids), sequence ``seq`` and optional
    signing. The packer's state is set from the arguments every time, so one packer can
    be reused frame after frame (creating one costs about as much as packing a frame)."""
    mav.seq = seq % 256
    if signing is not None:
        mav.signing.secret_key = signing.secret_key
        mav.signing.link_id = signing.link_id
        mav.signing.timestamp = signing.timestamp_10us
        mav.signing.sign_outgoing = True
    else:
        mav.signing.secret_key = None
        mav.signing.sign_outgoing = False
    return bytes(msg.pack(mav))


def _pack(msg: _mav.MAVLink_message, sysid: int, compid: int, seq: int, signing: Signing | None) -> bytes:
    return _pack_with(_packer(sysid, compid), msg, seq, signing)


def _accuracy_1sigma(var_m2ps2: float) -> float:
    """sqrt(variance); 0 (the definition's "unknown") for a NaN or negative variance."""
    return math.sqrt(var_m2ps2) if math.isfinite(var_m2ps2) and var_m2ps2 >= 0 else 0.0


def horizontal_accuracy_1sigma(cov_ne_m2ps2: tuple[float, float, float, float]) -> float:
    """sqrt(λ_max) of the 2×2 north-east block (P_nn, P_ne, P_en, P_ee), m/s: the 1-σ of the
    horizontal error in its worst direction. λ_max of the symmetric part [[a, b], [b, c]],
    b = (P_ne + P_en)/2: (a + c)/2 + hypot((a − c)/2, b) (the larger root of the
    characteristic polynomial λ² − (a + c)λ + ac − b²). 0 ("unknown") when not finite."""
    a, ne, en, c = (float(x) for x in cov_ne_m2ps2)
    b = 0.5 * (ne + en)
    return _accuracy_1sigma(0.5 * (a + c) + math.hypot(0.5 * (a - c), b))


#: A 3×3 covariance as rows (a tuple of tuples or ``ndarray.tolist()``), m²/s².
CovNed = Sequence[Sequence[float]]


def wind_cov_message(
    *,
    time_boot_us: int,
    wind_ned_mps: tuple[float, float, float],
    var_ned_m2ps2: tuple[float, float, float],
    cov_total_ned_m2ps2: CovNed | None = None,
    variability_horiz_mps: float = math.nan,
    variability_vert_mps: float = math.nan,
    wind_alt_msl_m: float = math.nan,
) -> _mav.MAVLink_wind_cov_message:
    """The pymavlink WIND_COV message object: the one place the field mapping (module
    docstring) is written down. Used by :func:`encode_wind_cov`, :class:`Encoder` and so
    by the WIND_COV sink (``onboard.sinks.mavlink_sink``). The accuracies come from
    ``cov_total_ned_m2ps2`` (3×3, NED) when given, else (fallback) from ``var_ned_m2ps2``."""
    wn, we, wd = (float(w) for w in wind_ned_mps)
    if cov_total_ned_m2ps2 is not None:
        (p_nn, p_ne, _), (p_en, p_ee, _), (_, _, p_dd) = cov_total_ned_m2ps2
        horiz = horizontal_accuracy_1sigma((p_nn, p_ne, p_en, p_ee))
        vert = _accuracy_1sigma(float(p_dd))
    else:
        var_n, var_e, var_d = (float(v) for v in var_ned_m2ps2)
        horiz = _accuracy_1sigma(var_n + var_e)  # RMS length of the horizontal error vector
        vert = _accuracy_1sigma(var_d)
    return _mav.MAVLink_wind_cov_message(
        max(int(time_boot_us), 0),
        wn,
        we,
        wd,
        float(variability_horiz_mps),
        float(variability_vert_mps),
        float(wind_alt_msl_m),
        horiz,  # horiz_accuracy
        vert,  # vert_accuracy
    )


def encode_wind_cov(
    *,
    time_boot_us: int,
    wind_ned_mps: tuple[float, float, float],
    var_ned_m2ps2: tuple[float, float, float],
    cov_total_ned_m2ps2: CovNed | None = None,
    sysid: int = 1,
    compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
    seq: int = 0,
    variability_horiz_mps: float = math.nan,
    variability_vert_mps: float = math.nan,
    wind_alt_msl_m: float = math.nan,
    signing: Signing | None = None,
) -> bytes:
    """One WIND_COV frame (mapping in the module docstring). ``cov_total_ned_m2ps2`` is the
    estimate's total error covariance (3×3, NED, m²/s²) or None; ``var_ned_m2ps2`` the
    parametric diagonal (N, E, D), m²/s², the fallback without it; a NaN variance gives an
    accuracy of 0 ("unknown" in the definition)."""
    msg = wind_cov_message(
        time_boot_us=time_boot_us,
        wind_ned_mps=wind_ned_mps,
        var_ned_m2ps2=var_ned_m2ps2,
        cov_total_ned_m2ps2=cov_total_ned_m2ps2,
        variability_horiz_mps=variability_horiz_mps,
        variability_vert_mps=variability_vert_mps,
        wind_alt_msl_m=wind_alt_msl_m,
    )
    return _pack(msg, sysid, compid, seq, signing)


def encode_command_long(
    command: int,
    params: tuple[float, ...] = (),
    *,
    target_system: int,
    target_component: int,
    confirmation: int = 0,
    sysid: int = 1,
    compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
    seq: int = 0,
    signing: Signing | None = None,
) -> bytes:
    """COMMAND_LONG with up to 7 params (missing ones are 0)."""
    if len(params) > 7:
        raise ValueError("COMMAND_LONG takes at most 7 params")
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    mav = _mav.MAVLink(None)
    msg = mav.command_long_encode(target_system, target_component, int(command), int(confirmation), *p)
    return _pack(msg, sysid, compid, seq, signing)


def encode_set_message_interval(
    msg_id: int,
    interval_us: int,
    target_system: int,
    target_component: int,
    *,
    sysid: int = 1,
    compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
    seq: int = 0,
    signing: Signing | None = None,
) -> bytes:
    """MAV_CMD_SET_MESSAGE_INTERVAL (511) as COMMAND_LONG: param1 message id, param2 the
    interval in µs (-1 disables the stream, 0 restores the default rate)."""
    return encode_command_long(
        MAV_CMD_SET_MESSAGE_INTERVAL,
        (float(msg_id), float(interval_us)),
        target_system=target_system,
        target_component=target_component,
        sysid=sysid,
        compid=compid,
        seq=seq,
        signing=signing,
    )


def encode_heartbeat(
    *,
    sysid: int = 1,
    compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
    seq: int = 0,
    system_status: int = MAV_STATE_ACTIVE,
    signing: Signing | None = None,
) -> bytes:
    """The companion computer's HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER,
    MAV_AUTOPILOT_INVALID (not a flight controller), base/custom mode 0."""
    mav = _mav.MAVLink(None)
    msg = mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, int(system_status))
    return _pack(msg, sysid, compid, seq, signing)


class Encoder:
    """Per-link sending state: source ids, the sequence number, and (optionally) the
    signing key, link id and a strictly increasing signing timestamp. Still no I/O:
    methods return bytes.

    ``signing_time_s`` is the Unix time used to start the signing timestamp (the caller
    passes its clock's reading; each frame then advances it by at least one tick).
    """

    def __init__(
        self,
        *,
        sysid: int = 1,
        compid: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing_key: bytes | None = None,
        link_id: int = 0,
        signing_time_s: float = SIGNING_EPOCH_UNIX_S,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self._mav = _packer(sysid, compid)
        self._seq = 0
        self._key = signing_key
        self._link_id = link_id
        self._sig_ts = signing_timestamp_from_unix(signing_time_s)
        if signing_key is not None:
            Signing(signing_key, link_id, self._sig_ts)  # validate early

    def _next(self, now_unix_s: float | None) -> tuple[int, Signing | None]:
        seq = self._seq
        self._seq = (self._seq + 1) % 256
        if self._key is None:
            return seq, None
        ts = self._sig_ts + 1
        if now_unix_s is not None:
            ts = max(ts, signing_timestamp_from_unix(now_unix_s))
        self._sig_ts = ts
        return seq, Signing(self._key, self._link_id, ts)

    def wind_cov(
        self,
        *,
        time_boot_us: int,
        wind_ned_mps: tuple[float, float, float],
        var_ned_m2ps2: tuple[float, float, float],
        cov_total_ned_m2ps2: CovNed | None = None,
        variability_horiz_mps: float = math.nan,
        variability_vert_mps: float = math.nan,
        wind_alt_msl_m: float = math.nan,
        now_unix_s: float | None = None,
    ) -> bytes:
        seq, signing = self._next(now_unix_s)
        msg = wind_cov_message(
            time_boot_us=time_boot_us,
            wind_ned_mps=wind_ned_mps,
            var_ned_m2ps2=var_ned_m2ps2,
            cov_total_ned_m2ps2=cov_total_ned_m2ps2,
            variability_horiz_mps=variability_horiz_mps,
            variability_vert_mps=variability_vert_mps,
            wind_alt_msl_m=wind_alt_msl_m,
        )
        return _pack_with(self._mav, msg, seq, signing)

    def heartbeat(self, *, now_unix_s: float | None = None) -> bytes:
        seq, signing = self._next(now_unix_s)
        return encode_heartbeat(sysid=self.sysid, compid=self.compid, seq=seq, signing=signing)

    def set_message_interval(
        self,
        msg_id: int,
        interval_us: int,
        target_system: int,
        target_component: int,
        *,
        now_unix_s: float | None = None,
    ) -> bytes:
        seq, signing = self._next(now_unix_s)
        return encode_set_message_interval(
            msg_id,
            interval_us,
            target_system,
            target_component,
            sysid=self.sysid,
            compid=self.compid,
            seq=seq,
            signing=signing,
        )

    def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (),
        *,
        target_system: int,
        target_component: int,
        now_unix_s: float | None = None,
    ) -> bytes:
        seq, signing = self._next(now_unix_s)
        return encode_command_long(
            command,
            params,
            target_system=target_system,
            target_component=target_component,
            sysid=self.sysid,
            compid=self.compid,
            seq=seq,
            signing=signing,
        )
