"""Live MAVLink links (UDP in/out, TCP, serial) for asyncio; bytes go to the sans-I/O Decoder.

URLs (``--connect``):

====================================  =====================================================
``udpin:HOST:PORT``                    listen on HOST (default 127.0.0.1; ``0.0.0.0`` for
                                       every interface) — a companion computer, or PX4
                                       SITL's onboard port; replies go to the peer the
                                       autopilot's HEARTBEAT came from (a ``udpin`` link
                                       cannot send before it has heard a peer)
``udpout:HOST:PORT``                   send to HOST:PORT, starting with a HEARTBEAT so the
                                       autopilot learns our address; receive on the same socket,
                                       bound to the local address that routes to HOST
                                       (127.0.0.1 for a loopback peer, never the wildcard);
                                       datagrams from any other address are counted
                                       (``foreign_datagrams``) and dropped
``tcp:HOST:PORT``                      connect (e.g. a MAVLink router or SITL's TCP port)
``/dev/ttyACM0``, ``/dev/ttyAMA0:921600``, serial device, 8N1 raw, default 921600 baud
``serial:/dev/ttyS1:57600``            (PX4 TELEM2's default); read with ``add_reader``
                                       on POSIX (termios, no extra package), pyserial in a
                                       thread elsewhere
====================================  =====================================================

On every link, the companion computer (our ``sysid``/``compid``, default 1/191) sends a
HEARTBEAT at 1 Hz. When the autopilot is discovered (the decoder's target vehicle,
:class:`~onboard.mavlink.verification.SourceFilter`: ``target`` (sysid, compid) or the first
HEARTBEAT of a fixed-wing or VTOL autopilot; every other sender's frames are counted in
``senders`` and never delivered), the streams the filter needs are requested, from it only,
with MAV_CMD_SET_MESSAGE_INTERVAL: ATTITUDE (50 Hz or more), LOCAL_POSITION_NED (30 Hz),
SERVO_OUTPUT_RAW (10 Hz), HEARTBEAT (1 Hz). ``check_after_s`` later, each requested stream
arriving at less than half its rate is requested again (``max_request_rounds`` in all);
COMMAND_ACKs for the requests are counted by result.

Rates are measured per message type as records arrive (:class:`~onboard.rates.RateMeter`,
wall clock), before the pipeline's queue: these are the rates the link actually delivers.
Records keep the autopilot's timestamps (``time_boot_us``); ``recv_time_s`` is Unix time.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from onboard.errors import ConfigError, ConnectionError_
from onboard.mavlink.decode import Decoder
from onboard.mavlink.encode import Encoder
from onboard.mavlink.verification import SourceFilter
from onboard.rates import RateMeter
from onboard.record_kinds import record_kind
from onboard.records import CommandAck, Heartbeat, Received

MSG_ID = {"HEARTBEAT": 0, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32, "SERVO_OUTPUT_RAW": 36, "VFR_HUD": 74}
MAV_AUTOPILOT_INVALID = 8
MAV_CMD_SET_MESSAGE_INTERVAL = 511
DEFAULT_UDP_HOST = "127.0.0.1"
DEFAULT_BAUD = 921600
_READ_SIZE = 4096
_RCVBUF_BYTES = 4 << 20  # asked for; the kernel caps it at net.core.rmem_max
_MAX_TCP_WRITE_BUFFER = 64 << 10


@dataclass(frozen=True)
class LinkUrl:
    """A parsed ``--connect`` URL. ``kind``: udpin, udpout, tcp or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_link_url(url: str) -> LinkUrl:
    """``udpin:[HOST:]PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/X[:BAUD]``,
    ``serial:/dev/X[:BAUD]``. Raises ConfigError (exit 2) on anything else."""
    u = url.strip()
    if u.startswith("serial:"):
        u = u[len("serial:"):]
    if u.startswith(("/", "COM", "com")):
        dev, sep, baud_s = u.rpartition(":")
        if not sep or not baud_s.isdigit():
            dev, baud_s = u, str(DEFAULT_BAUD)
        if not dev:
            raise ConfigError(f"bad serial URL '{url}': expected /dev/DEVICE[:BAUD]")
        baud = int(baud_s)
        if baud <= 0:
            raise ConfigError(f"bad serial URL '{url}': baud rate must be positive")
        return LinkUrl("serial", device=dev, baud=baud)
    kind, sep, rest = u.partition(":")
    if not sep or kind not in ("udpin", "udpout", "udp", "tcp", "tcpout"):
        raise ConfigError(f"bad connection URL '{url}': expected udpin:HOST:PORT, udpout:HOST:PORT, "
                          "tcp:HOST:PORT or a serial device /dev/...[:BAUD]")
    kind = {"udp": "udpin", "tcpout": "tcp"}.get(kind, kind)
    host, sep, port_s = rest.rpartition(":")
    if not sep:
        host, port_s = "", rest
    host = host.strip("[]")
    if not port_s.isdigit() or not 0 <= int(port_s) < 65536 or (int(port_s) == 0 and kind != "udpin"):
        raise ConfigError(f"bad connection URL '{url}': bad port '{port_s}'")
    if not host:
        if kind != "udpin":
            raise ConfigError(f"bad connection URL '{url}': {kind} needs a host")
        host = DEFAULT_UDP_HOST
    return LinkUrl(kind, host=host, port=int(port_s))


@dataclass(frozen=True)
class StreamRequest:
    """One SET_MESSAGE_INTERVAL request: message name, id and rate."""

    name: str
    msg_id: int
    rate_hz: float

    @property
    def interval_us(self) -> int:
        return round(1e6 / self.rate_hz)


def stream_plan(attitude_hz: float = 50.0, local_position_hz: float = 30.0,
                servo_output_hz: float = 10.0, heartbeat_hz: float = 1.0,
                vfr_hud_hz: float = 0.0) -> tuple[StreamRequest, ...]:
    """The requests for the filter's inputs (a rate of 0 leaves that stream alone)."""
    rates = (("ATTITUDE", attitude_hz), ("LOCAL_POSITION_NED", local_position_hz),
             ("SERVO_OUTPUT_RAW", servo_output_hz), ("HEARTBEAT", heartbeat_hz),
             ("VFR_HUD", vfr_hud_hz))
    return tuple(StreamRequest(n, MSG_ID[n], float(r)) for n, r in rates if r > 0)


Log = Callable[[str], None]


def _stderr(msg: str) -> None:
    print(f"onboard: {msg}", file=sys.stderr, flush=True)


class MavlinkLink:
    """Transport-independent part of a live link (see the module docstring).

    Subclasses implement ``_open_transport``, ``_send_raw`` and ``_close_transport`` and
    call :meth:`_on_bytes` with what they read.
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        streams: tuple[StreamRequest, ...] = stream_plan(),
        request_streams: bool = True,
        sysid: int = 1,
        compid: int = 191,
        heartbeat_period_s: float = 1.0,
        check_after_s: float = 2.0,
        max_request_rounds: int = 3,
        no_data_warning_s: float = 5.0,
        rate_window_s: float = 5.0,
        log: Log = _stderr,
        target: tuple[int | None, int | None] = (None, None),
        signing_key: bytes | None = None,
    ) -> None:
        """``target``: the autopilot's (sysid, compid), None for "the first fixed-wing autopilot"
        (verification.SourceFilter); ``signing_key``: only frames signed with it are taken."""
        self.url = url
        self.description = str(url)
        self.streams = streams
        self.request_streams = request_streams
        self.decoder = Decoder(source=SourceFilter(*target), signing_key=signing_key,
                               accept_unsigned=signing_key is None)
        self.encoder = Encoder(sysid=sysid, compid=compid)
        self.sysid, self.compid = sysid, compid
        self.heartbeat_period_s = heartbeat_period_s
        self.check_after_s = check_after_s
        self.max_request_rounds = max_request_rounds
        self.no_data_warning_s = no_data_warning_s
        self.rates = RateMeter(rate_window_s)
        self.log = log
        self.closed = asyncio.Event()
        self.error: str | None = None
        self.target: tuple[int, int] | None = None  # autopilot (sysid, compid)
        self.autopilot_info: dict[str, int] = {}
        self.requests_sent: dict[str, int] = {s.name: 0 for s in streams}
        self.acks: dict[str, int] = {}
        self.sent = {"heartbeat": 0, "command": 0, "dropped": 0}
        self.bytes_in = 0
        self.local_address: tuple[str, int] | None = None  # UDP: the bound address
        self._deliver: Callable[[list[Received]], None] | None = None
        self._target_found = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self._closing = False

    # -- lifecycle -------------------------------------------------------------------------
    async def open(self, deliver: Callable[[list[Received]], None]) -> None:
        self._deliver = deliver
        await self._open_transport()
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name="heartbeat"),
            asyncio.create_task(self._watchdog(), name="no-data-watchdog"),
        ]
        if self.request_streams and self.streams:
            self._tasks.append(asyncio.create_task(self._request_loop(), name="stream-requests"))

    async def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await self._close_transport()
        self.decoder.close()

    def _ended(self, why: str) -> None:
        """The link ended by itself (EOF, device error)."""
        if not self._closing and not self.closed.is_set():
            self.error = why
            self.closed.set()

    # -- receive ---------------------------------------------------------------------------
    def _on_bytes(self, data: bytes, peer: Any = None) -> None:
        self.bytes_in += len(data)
        now = time.time()
        mono = time.monotonic()
        items = self.decoder.feed(data, now)
        if not items:
            return
        for it in items:
            rec = it.record
            self.rates.note(record_kind(rec), mono)
            if isinstance(rec, Heartbeat):
                self._on_heartbeat(rec, peer)
            elif isinstance(rec, CommandAck) and rec.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                key = {0: "accepted", 1: "temporarily_rejected", 2: "denied", 3: "unsupported",
                       4: "failed", 5: "in_progress"}.get(rec.result, f"result_{rec.result}")
                self.acks[key] = self.acks.get(key, 0) + 1
        if self._deliver is not None:
            self._deliver(items)

    def _on_heartbeat(self, hb: Heartbeat, peer: Any) -> None:
        if self.target is not None or hb.autopilot == MAV_AUTOPILOT_INVALID:
            return
        src = self.decoder.source  # (the decoder returns only the vehicle's heartbeats)
        if src is not None and not (src.locked and src.target == (hb.sysid, hb.compid)):
            return
        if (hb.sysid, hb.compid) == (self.sysid, self.compid):
            return
        self.target = (hb.sysid, hb.compid)
        self.autopilot_info = {"sysid": hb.sysid, "compid": hb.compid, "mav_type": hb.mav_type,
                               "autopilot": hb.autopilot}
        self._set_peer(peer)
        self._send_heartbeat()  # at once: a udpin link could not send one before now
        self.log(f"autopilot found: sysid {hb.sysid} compid {hb.compid} "
                 f"(MAV_TYPE {hb.mav_type}, MAV_AUTOPILOT {hb.autopilot}) on {self.description}")
        self._target_found.set()

    def _set_peer(self, peer: Any) -> None:
        """udpin: the autopilot's address becomes the reply address."""

    # -- send ------------------------------------------------------------------------------
    def send(self, frame: bytes) -> bool:
        ok = self._send_raw(frame)
        if not ok:
            self.sent["dropped"] += 1
        return ok

    def _send_heartbeat(self) -> None:
        if self.send(self.encoder.heartbeat(now_unix_s=time.time())):
            self.sent["heartbeat"] += 1

    async def _heartbeat_loop(self) -> None:
        while True:
            if self._can_send():
                self._send_heartbeat()
            await asyncio.sleep(self.heartbeat_period_s)

    def _can_send(self) -> bool:
        """False while a udpin link has heard no peer yet."""
        return True

    async def _request_loop(self) -> None:
        await self._target_found.wait()
        assert self.target is not None
        todo = list(self.streams)
        for _ in range(self.max_request_rounds):
            before = {s.name: self.rates.count(s.name) for s in self.streams}
            t0 = time.monotonic()
            for s in todo:
                if self._send_interval_request(s, self.target):
                    self.requests_sent[s.name] += 1
                    self.sent["command"] += 1
            await asyncio.sleep(self.check_after_s)
            dt = time.monotonic() - t0
            todo = [s for s in self.streams
                    if self.rates.count(s.name) - before[s.name] < 0.5 * s.rate_hz * dt]
            if not todo:
                return
        self.log("streams below half the requested rate after "
                 f"{self.max_request_rounds} requests: {', '.join(s.name for s in todo)}")

    def _send_interval_request(self, s: StreamRequest, target: tuple[int, int]) -> bool:
        frame = self.encoder.set_message_interval(s.msg_id, s.interval_us, *target,
                                                  now_unix_s=time.time())
        return self.send(frame)

    async def _watchdog(self) -> None:
        await asyncio.sleep(self.no_data_warning_s)
        if self.bytes_in == 0:
            self.log(f"no MAVLink data on {self.description} after {self.no_data_warning_s:g} s "
                     "(still waiting)")

    # -- summary ---------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        return {
            "link": self.description,
            "via": "pymavlink",
            "autopilot": dict(self.autopilot_info),
            "bytes_in": self.bytes_in,
            "decoder": self.decoder.counters,
            "msg_counts": self.decoder.msg_counts,
            "senders": self.decoder.senders,
            "requests": {s.name: {"rate_hz": s.rate_hz, "sent": self.requests_sent[s.name]}
                         for s in self.streams} if self.request_streams else {},
            "request_acks": dict(self.acks),
            "sent": dict(self.sent),
            "rates_hz": self.rates.rates(time.monotonic()),
            "error": self.error,
        }

    # -- transport hooks -------------------------------------------------------------------
    async def _open_transport(self) -> None:
        raise NotImplementedError

    def _send_raw(self, frame: bytes) -> bool:
        raise NotImplementedError

    async def _close_transport(self) -> None:
        raise NotImplementedError


# ---------------------------------------------------------------------------- UDP
class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: _UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.
        self.link.icmp_errors += 1


class _UdpLink(MavlinkLink):
    def __init__(self, url: LinkUrl, **kw: Any) -> None:
        super().__init__(url, **kw)
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: Any = None
        self.icmp_errors = 0
        self.foreign_datagrams = 0  # udpout: datagrams from another address than the peer (dropped)
        self._peer_only = False

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        if self.peer is None:
            self.peer = addr
        elif self._peer_only and tuple(addr[:2]) != tuple(self.peer[:2]):
            self.foreign_datagrams += 1
            return
        self._on_bytes(data, addr)

    def _set_peer(self, peer: Any) -> None:
        if peer is not None:
            self.peer = peer

    def _can_send(self) -> bool:
        return self.peer is not None

    def _send_raw(self, frame: bytes) -> bool:
        if self.transport is None or self.peer is None or self.transport.is_closing():
            return False
        try:
            self.transport.sendto(frame, self.peer)
        except OSError:
            return False
        return True

    async def _close_transport(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _socket(self, host: str, port: int, bind: bool) -> socket.socket:
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ConnectionError_(f"cannot resolve '{host}' for {self.description}: "
                                   f"{exc.strerror}") from None
        family, _, _, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
        if bind:
            try:
                sock.bind(addr)  # no SO_REUSEADDR: a port in use is an error, not a silent split
            except OSError as exc:
                sock.close()
                raise ConnectionError_(f"cannot listen on {self.description}: {exc.strerror}") from None
        sock.setblocking(False)
        self._target_addr = addr
        return sock

    def summary(self) -> dict[str, Any]:
        s = super().summary()
        s["peer"] = None if self.peer is None else f"{self.peer[0]}:{self.peer[1]}"
        s["local_address"] = None if self.local_address is None else \
            f"{self.local_address[0]}:{self.local_address[1]}"
        s["icmp_errors"] = self.icmp_errors
        s["foreign_datagrams"] = self.foreign_datagrams
        return s


class UdpInLink(_UdpLink):
    """``udpin:HOST:PORT``: bind and wait for the autopilot."""

    async def _open_transport(self) -> None:
        sock = self._socket(self.url.host, self.url.port, bind=True)
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _DatagramProtocol(self), sock=sock)
        name = sock.getsockname()
        self.local_address = (name[0], name[1])
        self.description = f"udpin:{name[0]}:{name[1]}"


class UdpOutLink(_UdpLink):
    """``udpout:HOST:PORT``: send to the autopilot first (HEARTBEAT), receive on the same socket."""

    async def _open_transport(self) -> None:
        sock = self._socket(self.url.host, self.url.port, bind=False)
        self.peer = self._target_addr
        self._peer_only = True  # replies only from the peer we send to (others counted, dropped)
        try:
            # bound to the local address that routes to the peer (127.0.0.1 for a loopback
            # peer), never the wildcard: the address a connected probe socket gets
            with socket.socket(sock.family, socket.SOCK_DGRAM) as probe:
                probe.connect(self.peer)
                local = probe.getsockname()[0]
            sock.bind((local, 0))
        except OSError as exc:
            sock.close()
            raise ConnectionError_(f"cannot reach {self.description}: {exc.strerror}") from None
        try:
            sock.sendto(self.encoder.heartbeat(now_unix_s=time.time()), self.peer)
            self.sent["heartbeat"] += 1
        except OSError as exc:
            sock.close()
            raise ConnectionError_(f"cannot send to {self.description}: {exc.strerror}") from None
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _DatagramProtocol(self), sock=sock)
        name = sock.getsockname()
        self.local_address = (name[0], name[1])

    def _set_peer(self, peer: Any) -> None:
        """udpout keeps sending to the configured address."""


# ---------------------------------------------------------------------------- TCP
class TcpLink(MavlinkLink):
    """``tcp:HOST:PORT``: a client connection."""

    connect_timeout_s = 5.0

    def __init__(self, url: LinkUrl, **kw: Any) -> None:
        super().__init__(url, **kw)
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task[None] | None = None

    async def _open_transport(self) -> None:
        try:
            reader, self._writer = await asyncio.wait_for(
                asyncio.open_connection(self.url.host, self.url.port), self.connect_timeout_s)
        except TimeoutError:
            raise ConnectionError_(f"cannot connect to {self.description}: timed out") from None
        except OSError as exc:
            raise ConnectionError_(f"cannot connect to {self.description}: "
                                   f"{exc.strerror or exc}") from None
        self._reader_task = asyncio.create_task(self._read(reader), name="tcp-reader")

    async def _read(self, reader: asyncio.StreamReader) -> None:
        try:
            while True:
                data = await reader.read(_READ_SIZE)
                if not data:
                    self._ended("connection closed by the peer")
                    return
                self._on_bytes(data)
        except OSError as exc:
            self._ended(f"connection error: {exc.strerror or exc}")

    def _send_raw(self, frame: bytes) -> bool:
        w = self._writer
        if w is None or w.is_closing():
            return False
        if w.transport.get_write_buffer_size() > _MAX_TCP_WRITE_BUFFER:
            return False
        w.write(frame)
        return True

    async def _close_transport(self) -> None:
        if self._reader_task is not None:
            self._reader_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader_task
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._writer.wait_closed(), 1.0)


# ---------------------------------------------------------------------------- serial
def _termios_speed(baud: int) -> int:
    import termios

    speed = getattr(termios, f"B{baud}", None)
    if speed is None:
        raise ConfigError(f"serial baud rate {baud} is not supported by this system")
    return int(speed)


def open_serial_fd(device: str, baud: int) -> int:
    """Open a serial device non-blocking, raw 8N1, no flow control (POSIX termios)."""
    import termios

    speed = _termios_speed(baud)
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise ConnectionError_(f"cannot open serial device {device}: {exc.strerror}") from None
    try:
        if os.isatty(fd):
            iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(fd)
            iflag = 0
            oflag = 0
            lflag = 0
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
            cflag |= termios.CS8 | termios.CLOCAL | termios.CREAD
            cc[termios.VMIN] = 0
            cc[termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
    except (OSError, termios.error) as exc:
        os.close(fd)
        raise ConnectionError_(f"cannot configure serial device {device}: {exc}") from None
    return fd


class SerialLink(MavlinkLink):
    """A serial device. POSIX: termios + ``loop.add_reader`` (no extra package); elsewhere
    pyserial read in a thread (``pip install pyserial``)."""

    def __init__(self, url: LinkUrl, **kw: Any) -> None:
        super().__init__(url, **kw)
        self._fd: int | None = None
        self._serial: Any = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def _open_transport(self) -> None:
        self._loop = asyncio.get_running_loop()
        if os.name == "posix":
            self._fd = open_serial_fd(self.url.device, self.url.baud)
            self._loop.add_reader(self._fd, self._readable)
            return
        self._open_pyserial()

    def _readable(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, _READ_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EAGAIN:
                return
            self._stop_reading()
            self._ended(f"serial read error: {exc.strerror}")
            return
        if not data:
            return  # no data (VMIN 0); a pty whose master closed raises EIO instead
        self._on_bytes(data)

    def _stop_reading(self) -> None:
        if self._fd is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)

    def _open_pyserial(self) -> None:  # pragma: no cover - non-POSIX only
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError:
            raise ConnectionError_("serial links on this system need pyserial: "
                                   "pip install pyserial") from None
        try:
            self._serial = serial.Serial(self.url.device, self.url.baud, timeout=0.1)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise ConnectionError_(f"cannot open serial device {self.url.device}: {exc}") from None
        self._thread = threading.Thread(target=self._pyserial_reader, daemon=True, name="serial-reader")
        self._thread.start()

    def _pyserial_reader(self) -> None:  # pragma: no cover - non-POSIX only
        assert self._loop is not None
        while not self._closing:
            try:
                data = self._serial.read(_READ_SIZE)
            except Exception as exc:
                self._loop.call_soon_threadsafe(self._ended, f"serial read error: {exc}")
                return
            if data:
                self._loop.call_soon_threadsafe(self._on_bytes, bytes(data))

    def _send_raw(self, frame: bytes) -> bool:
        try:
            if self._fd is not None:
                return os.write(self._fd, frame) == len(frame)
            if self._serial is not None:  # pragma: no cover - non-POSIX only
                self._serial.write(frame)
                return True
        except OSError:
            return False
        return False

    async def _close_transport(self) -> None:
        self._stop_reading()
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
        if self._serial is not None:  # pragma: no cover - non-POSIX only
            with contextlib.suppress(Exception):
                self._serial.close()
        if self._thread is not None:  # pragma: no cover
            self._thread.join(1.0)


def open_link(url: str | LinkUrl, **kw: Any) -> MavlinkLink:
    """The link object for a URL (not yet opened: ``await link.open(deliver)``).
    Keyword arguments go to :class:`MavlinkLink`."""
    u = parse_link_url(url) if isinstance(url, str) else url
    cls: type[MavlinkLink] = {"udpin": UdpInLink, "udpout": UdpOutLink, "tcp": TcpLink,
                              "serial": SerialLink}[u.kind]
    return cls(u, **kw)
