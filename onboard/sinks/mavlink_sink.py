"""MAVLink WIND_COV (id 231) sink: the estimate back to the autopilot / ground station.

Field mapping from an :class:`EstimateRow` (NED, SI):

================  =========================================================================
WIND_COV field    value
================  =========================================================================
time_usec         ``row.time_usec`` if given, else ``round(row.time_s · 1e6)``
wind_x/y/z        mean wind N, E, D (m/s) — the definition's x/y/z are NED
var_horiz         var_n + var_e (m²/s²)
var_vert          var_d (m²/s²)
wind_alt          ``row.alt_msl_m`` (m, MSL), NaN when unknown
horiz_accuracy    sqrt(var_n + var_e) (m/s): 1-σ of the horizontal estimate
vert_accuracy     sqrt(var_d) (m/s): 1-σ of the vertical estimate
================  =========================================================================

The message definition calls var_horiz/var_vert the 1-σ *variability* of a 1 Hz low-passed
wind (units m/s) and horiz/vert_accuracy the 1-σ accuracy. We have no variability estimate;
like PX4 itself, which fills var_horiz with a sum of variances (variance_north +
variance_east), we put the sums of variances there, and the 1-σ of our parametric-uncertainty
estimate in the accuracy fields. For a nominal filter (no parameter variance) these are 0.

Invalid rows are **not sent** (counted in ``skipped_invalid``): a ground station then keeps
showing the last valid wind rather than NaN.

Default source ids: sysid 1, compid 191 (MAV_COMP_ID_ONBOARD_COMPUTER): QGroundControl shows
the wind of messages whose sysid is the vehicle's, whatever the compid.

Transport: plain non-blocking UDP datagrams to ``udpout:HOST:PORT`` (default
``udpout:127.0.0.1:14550``, loopback). A send that would block (OS buffer full) or fails
transiently is dropped and counted in ``dropped``; the sink never blocks the filter.

The message encoder here is private (``_pack_wind_cov``, pymavlink's own packer writing into
a bytes-capturing file object). ``onboard.mavlink.encode.encode_wind_cov`` is a separate
encoder; the two must agree on the mapping above before one replaces the other.
"""

from __future__ import annotations

import errno
import math
import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from onboard.errors import ConfigError, ConnectionError_
from onboard.sinks.base import EstimateRow

DEFAULT_DESTINATION = "udpout:127.0.0.1:14550"
DEFAULT_SYSID = 1
DEFAULT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


@dataclass(frozen=True)
class WindCovFields:
    """The WIND_COV payload, in the message's own field names and units."""

    time_usec: int
    wind_x: float
    wind_y: float
    wind_z: float
    var_horiz: float
    var_vert: float
    wind_alt: float
    horiz_accuracy: float
    vert_accuracy: float


def wind_cov_fields(row: EstimateRow) -> WindCovFields:
    """Map a (valid) row to WIND_COV fields (see the module table)."""
    var_n, var_e, var_d = (float(v) for v in row.var_ned_m2ps2)
    var_h = var_n + var_e
    time_usec = row.time_usec if row.time_usec is not None else round(row.time_s * 1e6)
    return WindCovFields(
        time_usec=max(int(time_usec), 0),
        wind_x=float(row.wind_ned_mps[0]),
        wind_y=float(row.wind_ned_mps[1]),
        wind_z=float(row.wind_ned_mps[2]),
        var_horiz=var_h,
        var_vert=var_d,
        wind_alt=math.nan if row.alt_msl_m is None else float(row.alt_msl_m),
        horiz_accuracy=math.sqrt(max(var_h, 0.0)),
        vert_accuracy=math.sqrt(max(var_d, 0.0)),
    )


class _Capture:
    """File-like object that keeps the last bytes pymavlink writes."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, data: bytes) -> None:
        self.last = bytes(data)


class _WindCovPacker:
    """Packs WIND_COV frames (MAVLink 2) with one sequence counter per sink."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._capture = _Capture()
        self._mav = mavlink2.MAVLink(self._capture, srcSystem=sysid, srcComponent=compid)

    def pack(self, f: WindCovFields) -> bytes:
        self._mav.wind_cov_send(
            f.time_usec, f.wind_x, f.wind_y, f.wind_z, f.var_horiz, f.var_vert,
            f.wind_alt, f.horiz_accuracy, f.vert_accuracy,
        )
        return self._capture.last


def _pack_wind_cov(f: WindCovFields, sysid: int, compid: int, seq: int = 0) -> bytes:
    """One WIND_COV frame with the given source ids and sequence number."""
    packer = _WindCovPacker(sysid, compid)
    packer._mav.seq = seq % 256
    return packer.pack(f)


def parse_udpout(url: str) -> tuple[str, int]:
    """``udpout:HOST:PORT`` → (host, port); ConfigError otherwise."""
    scheme, _, rest = url.partition(":")
    host, _, port_s = rest.rpartition(":")
    if scheme != "udpout" or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ConfigError(f"bad WIND_COV destination '{url}': expected udpout:HOST:PORT")
    return host, int(port_s)


class MavlinkWindCovSink:
    """Sends one WIND_COV datagram per valid row; never blocks."""

    def __init__(
        self,
        destination: str = DEFAULT_DESTINATION,
        *,
        sysid: int = DEFAULT_SYSID,
        compid: int = DEFAULT_COMPID,
    ) -> None:
        if not (0 < sysid < 256 and 0 <= compid < 256):
            raise ConfigError(f"bad MAVLink ids sysid={sysid} compid={compid}")
        host, port = parse_udpout(destination)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ConnectionError_(f"cannot resolve WIND_COV host '{host}': {exc}") from exc
        family, _, _, _, addr = infos[0]
        self._addr = addr
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._packer = _WindCovPacker(sysid, compid)
        self.sysid = sysid
        self.compid = compid
        self.sent = 0
        self.dropped = 0
        self.skipped_invalid = 0
        self._closed = False

    def write(self, row: EstimateRow) -> None:
        if self._closed:
            raise ValueError("MavlinkWindCovSink is closed")
        if not row.valid:
            self.skipped_invalid += 1
            return
        frame = self._packer.pack(wind_cov_fields(row))
        try:
            self._sock.sendto(frame, self._addr)
            self.sent += 1
        except BlockingIOError:
            self.dropped += 1
        except OSError as exc:
            # ENOBUFS (buffer full), ECONNREFUSED (ICMP from a previous datagram: nobody
            # listening yet), ENETUNREACH...: drop and count, never stop the filter.
            if exc.errno in (errno.ENOBUFS, errno.ECONNREFUSED, errno.ENETUNREACH,
                             errno.EHOSTUNREACH, errno.EAGAIN):
                self.dropped += 1
            else:
                raise

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> MavlinkWindCovSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
