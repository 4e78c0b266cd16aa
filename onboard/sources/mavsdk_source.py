"""``--via mavsdk``: the live link through MAVSDK 4.1 (ctypes ``libcmavsdk``), imported lazily.

MAVSDK's telemetry plugin drops the autopilot's timestamps on its angular-rate and
position streams (it hands over values without ``time_boot_ms`` / ``time_usec``, and the
estimator aligns the streams on those times), so this source uses MAVSDK's raw-message interface,
the **MavlinkDirect** plugin: ``subscribe_message("")`` hands over every message with its
header ids and its fields as JSON (``time_boot_ms``, ``time_usec`` included), and
``send_message`` sends ours.

Conversion at the boundary, so no MAVSDK object leaves this module: each message of a
type the runtime uses (:data:`onboard.mavlink.decode.SUPPORTED_MESSAGES`) is rebuilt as a
pymavlink message from its JSON fields (NaN and ``null`` → NaN), packed as a MAVLink 2
frame with the sender's sysid/compid and fed to the same sans-I/O Decoder as the other
links, so the records, their validation and the counters are those of every other path.
What MAVSDK does not hand over: the sequence numbers (each frame gets the next number for
its sender, so the decoder's ``lost``/``duplicate``/``reordered`` counters stay 0 on this
path and say nothing about the link) and frames with a bad CRC (dropped inside MAVSDK).

Agreement with a replay (issue #17, measured on loopback with sitl's 40 s light-turbulence
flight and its tlog): the rows of ``run --via mavsdk`` equal those of a replay of the same
samples, 0 validity mismatches and at most 2.3e-16 m/s. A replay of the whole tlog differs
only when the link joined late: the filter then starts at the first sample it got (here 7 s
into the flight: 30 rows "no data yet" / "settling" where the replay is valid, 0.60 m/s
median and 2.5 m/s max over the first 10 s, under 0.08 m/s after 20 s), the start-up
transient of any link that joins a flight in progress, not something MAVSDK drops.

Threads: MAVSDK calls back on its own thread; the callback converts and puts the frame
into a bounded ``queue.Queue`` (a full queue drops and counts: MAVSDK's own subscription
queues are unbounded, this one is not) and wakes the event loop, which drains it into the
Decoder and the pipeline.

Discovery: MAVSDK finds an autopilot on a HEARTBEAT from compid 1 (``first_autopilot``,
retried each second until found). Our identity (``sysid``/``compid``, default 1/191) is
given to MAVSDK, which sends its HEARTBEAT at 1 Hz itself. The stream requests are
COMMAND_LONG / SET_MESSAGE_INTERVAL sent with ``send_message`` (not ``send_command``,
which blocks 2 s per command waiting for its ack): the acks come back as messages and are
counted like on the pymavlink links. MAVSDK's own log lines (it prints to stdout, which
may carry the CSV) are redirected: warnings and errors to our log, the rest dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import queue
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mav

from onboard.errors import ConnectionError_, missing_dependency
from onboard.mavlink.decode import SUPPORTED_MESSAGES
from onboard.sources.live import LinkUrl, MavlinkLink, StreamRequest, parse_link_url

_FRAME_QUEUE = 4096
_DISCOVERY_POLL_S = 1.0


def mavsdk_url(url: LinkUrl) -> str:
    """Our URL in MAVSDK's syntax (``udpin://``, ``udpout://``, ``tcpout://``, ``serial://``)."""
    if url.kind == "serial":
        return f"serial://{url.device}:{url.baud}"
    scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout"}[url.kind]
    host = f"[{url.host}]" if ":" in url.host else url.host
    return f"{scheme}://{host}:{url.port}"


def _num(v: Any, integer: bool) -> int | float:
    """A MAVSDK JSON field value as pymavlink packs it (a missing one: 0, or NaN for a float)."""
    if v is None:
        return 0 if integer else math.nan
    if integer:
        return int(v)
    return float(v)


class _Repacker:
    """JSON fields of one message → the bytes of an equivalent MAVLink 2 frame."""

    def __init__(self) -> None:
        self._mavs: dict[tuple[int, int], Any] = {}
        self._ids = {name: mid for mid, cls in _mav.mavlink_map.items()
                     if (name := cls.msgname) in SUPPORTED_MESSAGES}

    def wanted(self, name: str) -> bool:
        return name in self._ids

    def frame(self, name: str, sysid: int, compid: int, fields_json: str) -> bytes:
        cls = _mav.mavlink_map[self._ids[name]]
        fields = json.loads(fields_json)
        args = []
        for fname, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths):
            integer = not ftype.startswith(("float", "double"))
            v = fields.get(fname)
            if ftype == "char":
                args.append((v or "").encode("utf-8") if isinstance(v, str) else (v or b""))
            elif alen:
                seq = list(v) if isinstance(v, list | tuple) else []
                seq = (seq + [None] * alen)[:alen]
                args.append([_num(x, integer) for x in seq])
            else:
                args.append(_num(v, integer))
        msg = cls(*args)
        key = (sysid & 0xFF, compid & 0xFF)
        mav = self._mavs.get(key)
        if mav is None:
            mav = self._mavs[key] = _mav.MAVLink(None, srcSystem=key[0], srcComponent=key[1])
        return bytes(msg.pack(mav))


class MavsdkLink(MavlinkLink):
    """A live link through MAVSDK's MavlinkDirect plugin (see the module docstring)."""

    def __init__(self, url: LinkUrl, **kw: Any) -> None:
        super().__init__(url, **kw)
        self.description = f"{url} via mavsdk"
        self._mavsdk: Any = None
        self._config: Any = None
        self._log_routed = False
        self._system: Any = None
        self._direct: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._frames: queue.Queue[tuple[bytes, float]] = queue.Queue(maxsize=_FRAME_QUEUE)
        self._wake_lock = threading.Lock()
        self._wake_pending = False
        self.mavsdk_counters = {"messages": 0, "converted": 0, "ignored": 0, "queue_dropped": 0,
                                "convert_errors": 0}
        self._discovery: asyncio.Task[None] | None = None
        self.mavsdk_version = ""

    # -- open / close ---------------------------------------------------------------------
    async def _open_transport(self) -> None:
        try:
            import mavsdk
            from mavsdk import Configuration, Mavsdk
        except ImportError:
            raise missing_dependency("mavsdk", "mavsdk", "--via mavsdk") from None
        self._loop = asyncio.get_running_loop()
        self._route_mavsdk_log(mavsdk)
        self._repack = _Repacker()
        self._config = Configuration.create_manual(self.sysid, self.compid, True)
        self._mavsdk = Mavsdk(self._config)
        self.mavsdk_version = self._mavsdk.version()
        result = await self._loop.run_in_executor(None, self._mavsdk.add_any_connection,
                                                  mavsdk_url(self.url))
        if int(result) != 0:
            self._destroy()
            raise ConnectionError_(f"MAVSDK cannot open {self.url} ({mavsdk_url(self.url)}): "
                                   f"{getattr(result, 'name', result)}")
        self._discovery = asyncio.create_task(self._discover(), name="mavsdk-discovery")

    def _route_mavsdk_log(self, mavsdk: Any) -> None:
        log = self.log

        def on_log(level: Any, message: str, _file: str | None, _line: int) -> bool:
            if int(level) >= 2:  # WARN, ERROR
                log(f"mavsdk: {message}")
            return True  # never MAVSDK's default printing (stdout)

        with contextlib.suppress(Exception):
            mavsdk.log_subscribe(on_log)
            self._log_routed = True

    async def _discover(self) -> None:
        """Wait (without a blocked thread, so that close() can end it) for the autopilot."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def on_result(system: Any) -> None:  # MAVSDK's callback thread
            def put() -> None:
                if not fut.done():
                    fut.set_result(system)

            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(put)

        handle = self._mavsdk.first_autopilot_async(-1.0, on_result)
        try:
            system = await fut
        finally:
            if self._mavsdk is not None:
                self._mavsdk.cancel_first_autopilot(handle)
        if system is None or self._closing:
            return
        self._system = system
        self._direct = MavlinkDirect(system)
        self._direct.subscribe_message("", self._on_message)

    def _destroy(self) -> None:
        # Plugin first (its destroy() unsubscribes), then the system, MAVSDK, its config.
        for obj in (self._direct, self._system, self._mavsdk, self._config):
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.destroy()
        self._direct = self._system = self._mavsdk = self._config = None
        if self._log_routed:
            import mavsdk

            with contextlib.suppress(Exception):
                mavsdk.log_unsubscribe()
            self._log_routed = False

    async def _close_transport(self) -> None:
        if self._discovery is not None:
            self._discovery.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._discovery
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, self._destroy)
        self._drain()

    # -- receive (MAVSDK thread → loop) ---------------------------------------------------
    def _on_message(self, msg: Any, _user_data: Any) -> None:
        c = self.mavsdk_counters
        c["messages"] += 1
        name = msg.message_name
        if not self._repack.wanted(name):
            c["ignored"] += 1
            return
        try:
            frame = self._repack.frame(name, int(msg.system_id), int(msg.component_id), msg.fields_json)
        except Exception:
            c["convert_errors"] += 1
            return
        try:
            self._frames.put_nowait((frame, time.time()))
        except queue.Full:
            c["queue_dropped"] += 1
            return
        c["converted"] += 1
        with self._wake_lock:
            if self._wake_pending or self._loop is None:
                return
            self._wake_pending = True
        with contextlib.suppress(RuntimeError):  # loop closed during shutdown
            self._loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        with self._wake_lock:
            self._wake_pending = False
        while True:
            try:
                frame, _t = self._frames.get_nowait()
            except queue.Empty:
                return
            self._on_bytes(frame)

    # -- send ----------------------------------------------------------------------------
    async def _heartbeat_loop(self) -> None:
        """MAVSDK sends our HEARTBEAT itself (``always_send_heartbeats``)."""

    def _send_heartbeat(self) -> None:
        """MAVSDK sends our HEARTBEAT itself."""

    def _send_raw(self, frame: bytes) -> bool:
        return False  # raw bytes cannot go through MAVSDK; see _send_interval_request

    def _send_interval_request(self, s: StreamRequest, target: tuple[int, int]) -> bool:
        if self._direct is None:
            return False
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        fields = {"target_system": target[0], "target_component": target[1],
                  "command": 511, "confirmation": 0, "param1": float(s.msg_id),
                  "param2": float(s.interval_us), "param3": 0.0, "param4": 0.0,
                  "param5": 0.0, "param6": 0.0, "param7": 0.0}
        msg = MavlinkMessage("COMMAND_LONG", self.sysid, self.compid, target[0], target[1],
                             json.dumps(fields))
        try:
            self._direct.send_message(msg)
        except Exception:
            return False
        return True

    def summary(self) -> dict[str, Any]:
        s = super().summary()
        s["via"] = "mavsdk"
        s["mavsdk"] = {"version": self.mavsdk_version, "url": mavsdk_url(self.url),
                       **self.mavsdk_counters}
        return s


def open_mavsdk_link(url: str | LinkUrl, **kw: Any) -> MavsdkLink:
    """A MAVSDK link (``await link.open(deliver)`` connects). Same keywords as
    :class:`~onboard.sources.live.MavlinkLink`."""
    u = parse_link_url(url) if isinstance(url, str) else url
    return MavsdkLink(u, **kw)
