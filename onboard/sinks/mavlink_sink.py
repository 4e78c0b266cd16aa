"""MAVLink WIND_COV (id 231) sink: the estimate back to the autopilot / ground station.

One definition of the message: the frames are built by :class:`onboard.mavlink.encode.Encoder`
(``wind_cov_message`` holds the field mapping, following the message definition). This module
only maps an :class:`EstimateRow` onto that encoder's arguments and sends the bytes:

================  =========================================================================
WIND_COV field    value
================  =========================================================================
time_usec         ``row.time_usec`` (µs since autopilot boot: the estimator sets it from the
                  autopilot's sample time), else ``round(row.time_s · 1e6)``
wind_x/y/z        mean wind N, E, D (m/s): the definition's x/y/z are NED
horiz_accuracy    sqrt(λ_max) of the north-east block of ``row.cov_total_ned`` (m/s): the
                  1-σ of the horizontal error in its worst direction, from the *total*
                  error covariance (noise-driven + parametric, issue #14; why the worst
                  direction: onboard.mavlink.encode). Fallback for a row without a total
                  covariance (``cov_total_ned`` None): the parametric variance as before,
                  sqrt(var_n + var_e)
vert_accuracy     sqrt(P_dd) of ``row.cov_total_ned`` (m/s); fallback sqrt(var_d)
var_horiz         sqrt(``row.turb_var_horiz_m2ps2``), sqrt(``row.turb_var_vert_m2ps2``)
var_vert          (m/s): the turbulence estimate as the definition's "variability of wind
                  in XY [Z], 1-STD" (the field is a standard deviation in m/s despite its
                  name); NaN ("unknown") when the row has no turbulence estimate
wind_alt          ``row.alt_msl_m`` (m, AMSL), NaN when unknown: on a live link the estimator
                  sets it from GLOBAL_POSITION_INT.alt (mm) through the local frame's
                  z (Estimator.amsl_of_z0_m); a replay leaves it NaN (there
                  GLOBAL_POSITION_INT is counted only, never built, for speed)
================  =========================================================================

For a nominal filter (``row.parametric`` False) without a total covariance the variances are
0 ("not computed"), so the accuracies are 0, which the definition reads as "unknown"; a
non-finite total covariance gives 0 too.

Invalid rows are **not sent** (counted in ``skipped_invalid``): a ground station then keeps
showing the last valid wind rather than NaN. That includes the "converging: sigma_h …" rows,
which carry a wind and a covariance but are not yet a promise.

Default source ids: sysid 1, compid 191 (MAV_COMP_ID_ONBOARD_COMPUTER): QGroundControl shows
the wind of messages whose sysid is the vehicle's, whatever the compid.

Signing (optional, MAVLink2): a 32-byte secret key and a link id (0-255). The key comes from
:func:`load_signing_key`: 64 hex digits, or a file holding the 32 raw bytes or 64 hex digits.
The signing timestamp follows the wall clock (a receiver refuses a new stream more than a
minute behind its own clock) and increases by at least one tick per frame.

Transport: plain non-blocking UDP datagrams to ``udpout:HOST:PORT`` (default
``udpout:127.0.0.1:14550``, loopback), from a socket connected to that destination: bound to
the local address the route to it uses (loopback for a loopback destination), never the
wildcard, receiving nothing from anyone else (and never read). A send that would block (OS
buffer full) or fails transiently is dropped and counted in ``dropped``; the sink never blocks the filter.
"""

from __future__ import annotations

import errno
import math
import socket
import time
from collections.abc import Callable
from typing import Any

from onboard.errors import ConfigError, ConnectionError_
from onboard.keys import KEY_BYTES, load_key
from onboard.mavlink.encode import Encoder
from onboard.rows import EstimateRow

DEFAULT_DESTINATION = "udpout:127.0.0.1:14550"
DEFAULT_SYSID = 1
DEFAULT_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
SIGNING_KEY_BYTES = KEY_BYTES


def load_signing_key(spec: str | bytes) -> bytes:
    """A MAVLink2 secret key: 32 bytes as given, or what :func:`onboard.keys.load_key` reads
    (64 hex digits, or a file of 32 raw bytes or 64 hex digits)."""
    if isinstance(spec, bytes):
        if len(spec) != SIGNING_KEY_BYTES:
            raise ConfigError(f"MAVLink2 signing key must be {SIGNING_KEY_BYTES} bytes, got {len(spec)}")
        return spec
    return load_key(spec, "signing key")


def _sigma(var_m2ps2: float | None) -> float:
    """sqrt of a variance (m²/s² -> m/s); NaN (WIND_COV's "unknown") for None, NaN or < 0."""
    if var_m2ps2 is None or not var_m2ps2 >= 0.0:
        return math.nan
    return math.sqrt(var_m2ps2)


def wind_cov_arguments(row: EstimateRow) -> dict[str, Any]:
    """The encoder's arguments for a (valid) row (see the module table)."""
    time_usec = row.time_usec if row.time_usec is not None else round(row.time_s * 1e6)
    total = row.cov_total_ned
    return {
        "time_boot_us": max(int(time_usec), 0),
        "wind_ned_mps": tuple(row.wind_ned_mps.tolist()),
        "var_ned_m2ps2": tuple(row.var_ned_m2ps2.tolist()),
        "cov_total_ned_m2ps2": None if total is None else total.tolist(),
        "variability_horiz_mps": _sigma(row.turb_var_horiz_m2ps2),
        "variability_vert_mps": _sigma(row.turb_var_vert_m2ps2),
        "wind_alt_msl_m": math.nan if row.alt_msl_m is None else float(row.alt_msl_m),
    }


def parse_udpout(url: str) -> tuple[str, int]:
    """``udpout:HOST:PORT`` → (host, port); ConfigError otherwise."""
    scheme, _, rest = url.partition(":")
    host, _, port_s = rest.rpartition(":")
    if scheme != "udpout" or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ConfigError(f"bad WIND_COV destination '{url}': expected udpout:HOST:PORT")
    return host, int(port_s)


class MavlinkWindCovSink:
    """Sends one WIND_COV datagram per valid row; never blocks.

    ``signing_key`` (32 bytes, or anything :func:`load_signing_key` reads) turns on MAVLink2
    signing with ``link_id``; ``clock`` is the wall clock (Unix seconds) the signing
    timestamp follows."""

    def __init__(
        self,
        destination: str = DEFAULT_DESTINATION,
        *,
        sysid: int = DEFAULT_SYSID,
        compid: int = DEFAULT_COMPID,
        signing_key: bytes | str | None = None,
        link_id: int = 0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not (0 < sysid < 256 and 0 <= compid < 256):
            raise ConfigError(f"bad MAVLink ids sysid={sysid} compid={compid}")
        if not 0 <= link_id <= 255:
            raise ConfigError(f"bad MAVLink2 signing link id {link_id}: must be in 0..255")
        key = None if signing_key is None else load_signing_key(signing_key)
        host, port = parse_udpout(destination)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ConnectionError_(f"cannot resolve WIND_COV host '{host}': {exc}") from exc
        family, _, _, _, addr = infos[0]
        self._clock = clock
        self._encoder = Encoder(sysid=sysid, compid=compid, signing_key=key, link_id=link_id,
                                signing_time_s=clock())
        self._addr = addr
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            # connect(): the socket is bound to the local address the route to the destination
            # uses (127.0.0.1 for a loopback destination), never the wildcard, and the kernel
            # delivers it datagrams from the destination only; it is never read. (A sendto on
            # an unbound socket bound it to 0.0.0.0, reachable by anyone: issue #17 item 4.)
            self._sock.connect(addr)
        except OSError as exc:
            self._sock.close()
            raise ConnectionError_(f"cannot open the WIND_COV socket to {host}:{port}: "
                                   f"{exc.strerror or exc}") from None
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)  # (the kernel's minimum)
        self._sock.setblocking(False)
        self.sysid = sysid
        self.compid = compid
        self.signed = key is not None
        self.link_id = link_id
        self.sent = 0
        self.dropped = 0
        self.skipped_invalid = 0
        self._closed = False

    def frame(self, row: EstimateRow) -> bytes:
        """The next WIND_COV frame for a valid row (advances the sequence number)."""
        return self._encoder.wind_cov(**wind_cov_arguments(row),
                                      now_unix_s=self._clock() if self.signed else None)

    def write(self, row: EstimateRow) -> None:
        if self._closed:
            raise ValueError("MavlinkWindCovSink is closed")
        if not row.valid:
            self.skipped_invalid += 1
            return
        frame = self.frame(row)
        try:
            self._sock.sendto(frame, self._addr)  # (= send: the socket is connected to _addr)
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
