"""The asyncio pipeline and the live links.

Expected values come from the estimator itself fed the same records directly (the pipeline
must not change, drop or reorder anything), from a recorded byte sequence replayed as a
tlog (a live run over UDP/TCP/serial must give the same rows, to 1e-9), from the MAVLink
definition of SET_MESSAGE_INTERVAL (command 511, param1 message id, param2 interval µs),
and from counting (rates of a stream sent at a known period, drops of a blocked sink).

The "autopilot" here is a thread with a socket (or a pty) sending a synthetic straight
flight with a turn, encoded by pymavlink (``make_flight``), and answering COMMAND_LONGs.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from onboard.error_cov import UncertaintyConfig
from onboard.estimator import Estimator, EstimatorConfig
from onboard.gain_file import GainFile, read_gain_file, write_gain_file
from onboard.pipeline import Pipeline, PipelineConfig
from onboard.rates import RateMeter
from onboard.records import Received
from onboard.rows import EstimateRow
from onboard.sinks import JsonlSink
from onboard.sinks.jsonl_sink import parse_jsonl_line
from onboard.sinks.queued import QueuedSink
from onboard.sources.live import open_link, parse_link_url, stream_plan
from onboard.sources.tlog import read_tlog
from onboard.summary import format_summary


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def nominal_gain_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A nominal MTD gain synthesized once per session (< 1 s)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.synth import SynthConfig, synthesize_gain

    out = synthesize_gain(load_airframe(), SynthConfig(uncertain_kind="none"))
    path = tmp_path_factory.mktemp("gain") / "mtd_nominal.npz"
    write_gain_file(path, out.gain)
    return path


@pytest.fixture(scope="session")
def gain(nominal_gain_path: Path) -> GainFile:
    return read_gain_file(nominal_gain_path)


# ---------------------------------------------------------------------------- synthetic flight
@dataclass
class Flight:
    """Datagrams (each: the frames due at one attitude tick) and their frames."""

    datagrams: list[bytes] = field(default_factory=list)
    frames: list[list[bytes]] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return sum(len(f) for f in self.frames)

    def write_tlog(self, path: Path, t0_unix_s: float = 1.7e9) -> None:
        """tlog records: 8-byte big-endian receive time (µs since the epoch) + one frame."""
        with path.open("wb") as f:
            for k, frames in enumerate(self.frames):
                ts = round((t0_unix_s + 0.02 * k) * 1e6)
                for fr in frames:
                    f.write(struct.pack(">Q", ts) + fr)


def make_flight(gain: GainFile, duration_s: float = 12.0, *, turn: tuple[float, float] = (5.0, 7.0),
                boot_s: float = 100.0, seed: int = 0) -> Flight:
    """A fixed-wing flight near the gain's trim: straight at 30°, a 30° bank turn between
    ``turn`` times (yaw rate 0.3 rad/s), straight again. ATTITUDE 50 Hz, LOCAL_POSITION_NED
    25 Hz, SERVO_OUTPUT_RAW 10 Hz, HEARTBEAT 1 Hz (fixed wing, PX4), small random
    perturbations (seeded). PWMs invert the gain file's actuator mapping at the trim input."""
    rng = np.random.default_rng(seed)
    m = gain.meta.actuator_mapping
    v = gain.meta.trim_airspeed_mps
    theta0 = float(gain.x_trim[4])
    u = np.array(gain.u_trim, dtype=float)
    half = 0.5 * (m["pwm_max_us"] - m["pwm_min_us"])
    mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)

    def pk(msg: Any) -> bytes:  # pack() does not advance the sequence number (send() does)
        b = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return b

    fl = Flight()
    psi = math.radians(30.0)
    x = y = 0.0
    z = -80.0
    dt = 0.02
    n = round(duration_s / dt)
    for k in range(n):
        t = k * dt
        in_turn = turn[0] <= t < turn[1]
        r = 0.3 if in_turn else 0.0
        phi = math.radians(30.0) if in_turn else 0.01 * rng.standard_normal()
        psi = (psi + r * dt + math.pi) % (2 * math.pi) - math.pi
        theta = theta0 + 0.005 * rng.standard_normal()
        x += v * math.cos(psi) * dt
        y += v * math.sin(psi) * dt
        tb_ms = round((boot_s + t) * 1000)
        frames = [pk(mav.attitude_encode(tb_ms, phi, theta, psi, 0.01 * rng.standard_normal(),
                                         0.01 * rng.standard_normal(), r))]
        if k % 2 == 0:
            frames.append(pk(mav.local_position_ned_encode(
                tb_ms, x, y, z + 0.1 * rng.standard_normal(), v * math.cos(psi), v * math.sin(psi),
                0.0)))
        if k % 5 == 0:
            pwm = [0] * 16
            for ch in m["throttle"]:
                pwm[ch - 1] = round(m["pwm_min_us"] + u[0] * (m["pwm_max_us"] - m["pwm_min_us"]))
            for i, name in enumerate(("aileron", "elevator", "rudder"), start=1):
                defl = u[i] + 0.01 * rng.standard_normal()
                for ch in m[name]:
                    pwm[ch - 1] = round(m["pwm_center_us"] + defl / m["surface_max_rad"] * half
                                        * m[f"{name}_sign"])
            frames.append(pk(mav.servo_output_raw_encode(tb_ms * 1000, 0, *pwm)))
        if k % 50 == 0:
            frames.append(pk(mav.heartbeat_encode(mav2.MAV_TYPE_FIXED_WING, mav2.MAV_AUTOPILOT_PX4,
                                                  0, 0, mav2.MAV_STATE_ACTIVE)))
        fl.frames.append(frames)
        fl.datagrams.append(b"".join(frames))
    return fl


#: The estimator without the convergence gate (issue #14 item 4): the synthetic flights here last
#: a few seconds, less than the filter needs to converge from its 10 m/s wind prior, and these
#: tests are about the pipeline, not the gate (tests/onboard/test_convergence.py is).
NO_GATE = EstimatorConfig(uncertainty=UncertaintyConfig(converged_sigma_h_mps=None))


def direct_rows(gain: GainFile, tlog: Path, cfg: EstimatorConfig | None = None) -> list[EstimateRow]:
    """Reference: every record of the tlog fed straight to the Estimator."""
    est = Estimator(gain, cfg)
    return est.feed_many(read_tlog(tlog))


def assert_same_rows(a: list[EstimateRow], b: list[EstimateRow], tol: float = 1e-9) -> None:
    assert len(a) == len(b), (len(a), len(b))
    for ra, rb in zip(a, b):
        assert ra.valid == rb.valid and ra.reason == rb.reason
        assert abs(ra.time_s - rb.time_s) <= tol
        for fa, fb in ((ra.wind_ned_mps, rb.wind_ned_mps), (ra.var_ned_m2ps2, rb.var_ned_m2ps2),
                       (ra.cov_ned, rb.cov_ned)):
            np.testing.assert_allclose(fa, fb, rtol=0, atol=tol, equal_nan=True)


class ListSink:
    def __init__(self) -> None:
        self.rows: list[EstimateRow] = []
        self.closed = False

    def write(self, row: EstimateRow) -> None:
        self.rows.append(row)

    def close(self) -> None:
        self.closed = True


# ---------------------------------------------------------------------------- the fake autopilot
class FakeAutopilot:
    """Thread: sends HEARTBEATs to ``target`` until it hears from the runtime, then the
    flight's datagrams (paced), and ACKs every COMMAND_LONG it receives (MAV_RESULT_ACCEPTED)."""

    def __init__(self, flight: Flight, target: tuple[str, int] | None = None, *,
                 pace_every: int = 10, pace_s: float = 0.004, wait_for_peer: bool = True,
                 wait_for_request: bool = False) -> None:
        self.flight = flight
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.commands: list[Any] = []
        self.heartbeats_from_runtime: list[Any] = []
        self.sent_before: list[bytes] = []  # solicitation heartbeats (part of the recording)
        self.pace_every, self.pace_s = pace_every, pace_s
        self.wait_for_peer = wait_for_peer
        self.wait_for_request = wait_for_request
        self.done = threading.Event()
        self.stop = threading.Event()
        self.heard = threading.Event()
        self._mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def join(self) -> None:
        self.stop.set()
        self._thread.join(5)
        self.sock.close()

    def _poll(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, BlockingIOError, OSError):
                return
            if self.target is None:
                self.target = addr
            self.heard.set()
            parser = mav2.MAVLink(None)
            parser.robust_parsing = True
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG":
                    self.commands.append(msg)
                    ack = self._mav.command_ack_encode(msg.command, mav2.MAV_RESULT_ACCEPTED)
                    self.sock.sendto(ack.pack(self._mav), addr)
                    self._mav.seq = (self._mav.seq + 1) % 256
                elif msg.get_type() == "HEARTBEAT":
                    self.heartbeats_from_runtime.append(msg)
            self.sock.settimeout(0)

    def _run(self) -> None:
        try:
            if self.wait_for_peer:
                while not self._ready() and not self.stop.is_set():
                    # The flight's first datagram (which carries a HEARTBEAT) is re-sent
                    # until the runtime answers; the copies are recorded too.
                    if self.target is not None:
                        self.sock.sendto(self.flight.datagrams[0], self.target)
                        self.sent_before.append(self.flight.datagrams[0])
                    self.sock.settimeout(0.05)
                    self._poll()
                self.sock.settimeout(0)
                time.sleep(0.3)  # let the stream requests arrive first
                self._poll()
            for k, d in enumerate(self.flight.datagrams):
                if self.stop.is_set():
                    return
                assert self.target is not None
                self.sock.sendto(d, self.target)
                if k % self.pace_every == 0:
                    time.sleep(self.pace_s)
                    self._poll()
            self._poll()
        finally:
            self.done.set()

    def _ready(self) -> bool:
        if self.wait_for_request:
            return any(c.command == 511 for c in self.commands)
        return self.heard.is_set()

    def recording(self) -> Flight:
        """Everything sent, in order (solicitation copies first)."""
        fl = Flight()
        first = self.flight.frames[0]
        fl.frames = [first for _ in self.sent_before] + self.flight.frames
        fl.datagrams = list(self.sent_before) + self.flight.datagrams
        return fl


async def _wait_until(cond: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        await asyncio.sleep(0.02)
    return bool(cond())


# ---------------------------------------------------------------------------- replay
def test_replay_pipeline_equals_direct_estimator(gain: GainFile, tmp_path: Path) -> None:
    """Replay through queue + sinks = the same records fed to Estimator directly (to rounding,
    1e-12: a tlog replay takes clean stretches as columns and batches their filter steps;
    times, validity and reasons exactly)."""
    tlog = tmp_path / "f.tlog"
    make_flight(gain, 12.0).write_tlog(tlog)
    ref = direct_rows(gain, tlog, NO_GATE)
    assert any(r.valid for r in ref) and any(not r.valid for r in ref)  # the turn is invalid
    sink, queued = ListSink(), ListSink()
    pipe = Pipeline(Estimator(gain, NO_GATE), file_sinks=[sink], queued_sinks=[queued],
                    cfg=PipelineConfig(intake_batches=2, replay_batch=7))
    summary = asyncio.run(pipe.run_replay(read_tlog(tlog)))
    assert_same_rows(sink.rows, ref, tol=1e-12)
    assert_same_rows(queued.rows, ref, tol=1e-12)  # the queued sink was not slow: nothing dropped
    assert sink.closed and queued.closed
    assert summary["rows_written"] == len(ref)
    assert summary["rows_valid"] == sum(r.valid for r in ref)
    assert summary["drops"]["intake_records"] == 0
    # ATTITUDE every 20 ms of tlog receive time: 50 Hz (the recording's clock).
    assert summary["rates_hz"]["ATTITUDE"]["mean_hz"] == pytest.approx(50.0, rel=1e-6)
    assert summary["rates_hz"]["SERVO_OUTPUT_RAW"]["mean_hz"] == pytest.approx(10.0, rel=1e-6)
    text = format_summary(summary)
    assert "rows written" in text and "ATTITUDE" in text


def test_replay_from_async_iterator(gain: GainFile, tmp_path: Path) -> None:
    """An async iterator of Received is a valid source too (same rows)."""
    tlog = tmp_path / "f.tlog"
    make_flight(gain, 4.0, turn=(100.0, 100.0)).write_tlog(tlog)
    ref = direct_rows(gain, tlog)

    async def agen() -> Any:
        for item in read_tlog(tlog):
            yield item

    sink = ListSink()
    asyncio.run(Pipeline(Estimator(gain), [sink]).run_replay(agen()))
    assert_same_rows(sink.rows, ref, tol=0.0)


# ---------------------------------------------------------------------------- rates, queues
def test_rate_meter_window_and_mean() -> None:
    """A 50 Hz stream for 10 s then silence while a 1 Hz stream goes on for 5 s more:
    mean 50 Hz; window (5 s) of the stopped stream decays to 0; the 1 Hz one reads 1 Hz."""
    m = RateMeter(window_s=5.0)
    for k in range(500):
        m.note("A", k * 0.02)
    for k in range(16):
        m.note("H", float(k))
    r = m.rates()
    assert r["A"]["count"] == 500
    assert r["A"]["mean_hz"] == pytest.approx(50.0)
    assert r["A"]["window_hz"] == 0.0
    assert r["H"]["mean_hz"] == pytest.approx(1.0)
    assert r["H"]["window_hz"] == pytest.approx(5 / 5.0)  # samples at 11..15 in (10, 15]
    mid = RateMeter(window_s=2.0)
    for k in range(100):
        mid.note("A", k * 0.02)
    # Shorter than the window: the 100 samples over the 1.98 s since the first one.
    assert mid.rates()["A"]["window_hz"] == pytest.approx(100 / 1.98)


class BlockedSink:
    """A sink whose write blocks until released (a stalled rerun viewer / network)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.rows = 0
        self.closed = False

    def write(self, row: EstimateRow) -> None:
        self.release.wait(10)
        self.rows += 1

    def close(self) -> None:
        self.closed = True


def test_slow_sink_is_bounded_and_counts_drops() -> None:
    """5000 rows into a sink stuck in write(): the queue never holds more than its bound,
    every row is either written or counted as dropped, and nothing blocks the writer."""
    slow = BlockedSink()
    qs = QueuedSink(slow, maxsize=16)
    row = EstimateRow.invalid(0.0, "test")
    t0 = time.monotonic()
    for _ in range(5000):
        qs.write(row)
        assert qs.queued <= 16
    elapsed = time.monotonic() - t0
    slow.release.set()
    qs.close()
    assert slow.closed
    assert qs.max_queued <= 16
    assert qs.written + qs.dropped == 5000
    assert qs.dropped >= 5000 - 17  # at most the queue plus the row being written got through
    assert elapsed < 5  # never waited for the 10 s write (loose: not a timing assertion)


def test_failing_queued_sink_is_disabled_not_fatal(gain: GainFile, tmp_path: Path) -> None:
    class Boom(ListSink):
        def write(self, row: EstimateRow) -> None:
            raise OSError("network down")

    tlog = tmp_path / "f.tlog"
    make_flight(gain, 2.0).write_tlog(tlog)
    ok = ListSink()
    pipe = Pipeline(Estimator(gain), [ok], [Boom()])
    s = asyncio.run(pipe.run_replay(read_tlog(tlog)))
    assert len(ok.rows) == s["rows_written"] > 0
    assert any("network down" in str(v.get("error")) for v in s["sinks"].values())


def test_live_intake_drops_when_full(gain: GainFile) -> None:
    """deliver() never blocks: with a 3-batch queue and no consumer running, the 4th and
    later batches are dropped and their records counted."""
    pipe = Pipeline(Estimator(gain), cfg=PipelineConfig(intake_batches=3))

    async def go() -> None:
        rec = Received(record=None, sysid=1, compid=1, seq=0, recv_time_s=0.0)  # type: ignore[arg-type]
        for _ in range(10):
            pipe.deliver([rec, rec])

    asyncio.run(go())
    assert pipe.intake_dropped_batches == 7
    assert pipe.intake_dropped_records == 14
    assert pipe.intake_max_queued == 3


# ---------------------------------------------------------------------------- URLs
@pytest.mark.parametrize(("url", "kind", "host", "port", "device", "baud"), [
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540, "", 921600),
    ("udpin::14540", "udpin", "127.0.0.1", 14540, "", 921600),
    ("udpin:14540", "udpin", "127.0.0.1", 14540, "", 921600),
    ("udpout:10.0.0.2:14550", "udpout", "10.0.0.2", 14550, "", 921600),
    ("tcp:localhost:5760", "tcp", "localhost", 5760, "", 921600),
    ("/dev/ttyACM0", "serial", "", 0, "/dev/ttyACM0", 921600),
    ("/dev/ttyAMA0:57600", "serial", "", 0, "/dev/ttyAMA0", 57600),
    ("serial:/dev/ttyS1:115200", "serial", "", 0, "/dev/ttyS1", 115200),
])
def test_parse_link_url(url: str, kind: str, host: str, port: int, device: str, baud: int) -> None:
    u = parse_link_url(url)
    assert (u.kind, u.host, u.port, u.device, u.baud) == (kind, host, port, device, baud)


@pytest.mark.parametrize("url", ["udp-in:1", "tcp::5760", "udpout:host", "udpin:1.2.3.4:99999",
                                 "http://x", ""])
def test_parse_link_url_rejects(url: str) -> None:
    from onboard.errors import ConfigError

    with pytest.raises(ConfigError):
        parse_link_url(url)


# ---------------------------------------------------------------------------- live UDP
def _set_message_intervals(commands: list[Any]) -> dict[int, float]:
    return {int(c.param1): float(c.param2) for c in commands if c.command == 511}


@pytest.mark.network
def test_live_udpin_same_rows_as_replay_and_requests(gain: GainFile, tmp_path: Path) -> None:
    """udpin: the run answers the autopilot's HEARTBEAT with our HEARTBEAT and
    SET_MESSAGE_INTERVAL for ATTITUDE (30) at 50 Hz = 20000 µs, LOCAL_POSITION_NED (32) at
    30 Hz = 33333 µs, SERVO_OUTPUT_RAW (36) at 10 Hz = 100000 µs, HEARTBEAT (0) at 1 Hz,
    addressed to the autopilot (1, 1); the rows equal a replay of the bytes sent."""
    flight = make_flight(gain, 10.0)

    async def go() -> tuple[dict[str, Any], FakeAutopilot, list[EstimateRow]]:
        link = open_link("udpin:127.0.0.1:0", check_after_s=30.0, log=lambda s: None,
                         streams=stream_plan(50, 30, 10, 1))
        sink = ListSink()
        pipe = Pipeline(Estimator(gain), [sink])
        stop = asyncio.Event()
        ap = FakeAutopilot(flight)
        run = asyncio.create_task(pipe.run_live(link, stop_event=stop,
                                                on_open=lambda s: None))
        await _wait_until(lambda: link.local_address is not None, 5)
        assert link.local_address is not None
        ap.target = ("127.0.0.1", link.local_address[1])
        ap.start()
        total = None
        assert await _wait_until(lambda: ap.done.is_set(), 60)
        total = ap.recording().n_frames
        assert await _wait_until(lambda: link.decoder.counters["frames_ok"] >= total, 10)
        await asyncio.sleep(0.1)
        stop.set()
        summary = await run
        ap.join()
        return summary, ap, sink.rows

    summary, ap, rows = asyncio.run(go())
    rec = tmp_path / "sent.tlog"
    ap.recording().write_tlog(rec)
    ref = direct_rows(gain, rec)
    assert_same_rows(rows, ref, tol=1e-9)
    iv = _set_message_intervals(ap.commands)
    assert iv == {30: 20000.0, 32: 33333.0, 36: 100000.0, 0: 1000000.0}
    assert all((c.target_system, c.target_component) == (1, 1) for c in ap.commands)
    assert ap.heartbeats_from_runtime and ap.heartbeats_from_runtime[0].type == \
        mav2.MAV_TYPE_ONBOARD_CONTROLLER
    assert ap.heartbeats_from_runtime[0].get_srcComponent() == 191
    src = summary["source"]
    assert src["request_acks"].get("accepted") == 4
    assert src["autopilot"] == {"sysid": 1, "compid": 1, "mav_type": 1, "autopilot": 12}
    assert summary["stopped_by"] == "stop requested"
    assert summary["drops"]["intake_records"] == 0
    assert summary["rates_hz"]["ATTITUDE"]["count"] == sum(
        1 for fr in ap.recording().frames for f in fr if f[7] == 30)


@pytest.mark.network
def test_live_udpout_sends_heartbeat_first_and_receives(gain: GainFile) -> None:
    """udpout: the first datagram the autopilot sees is our HEARTBEAT (it learns our
    address from it); then its stream reaches the pipeline."""
    flight = make_flight(gain, 2.0)

    async def go() -> tuple[dict[str, Any], FakeAutopilot, int]:
        ap = FakeAutopilot(flight, None, wait_for_peer=True)
        link = open_link(f"udpout:127.0.0.1:{ap.port}", log=lambda s: None, heartbeat_period_s=0.1)
        sink = ListSink()
        pipe = Pipeline(Estimator(gain), [sink])
        stop = asyncio.Event()
        ap.start()
        run = asyncio.create_task(pipe.run_live(link, stop_event=stop))
        assert await _wait_until(lambda: ap.done.is_set(), 30)
        total = ap.recording().n_frames
        assert await _wait_until(lambda: link.decoder.counters["frames_ok"] >= total, 10)
        stop.set()
        s = await run
        ap.join()
        return s, ap, len(sink.rows)

    s, ap, nrows = asyncio.run(go())
    assert ap.heartbeats_from_runtime
    assert nrows == s["rows_written"] > 0
    assert s["source"]["decoder"]["frames_ok"] >= ap.recording().n_frames


@pytest.mark.network
def test_live_udpin_port_in_use_is_a_connection_error() -> None:
    """Binding a UDP port someone already holds must fail loudly (no SO_REUSEADDR)."""
    from onboard.errors import ConnectionError_

    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        link = open_link(f"udpin:127.0.0.1:{port}", log=lambda s: None)
        with pytest.raises(ConnectionError_, match="cannot listen"):
            asyncio.run(link.open(lambda b: None))
    finally:
        holder.close()


# ---------------------------------------------------------------------------- live TCP
@pytest.mark.network
def test_live_tcp_same_rows_and_link_closed(gain: GainFile, tmp_path: Path) -> None:
    """tcp: a server sends the flight's bytes and closes; the run ends by itself ("link
    closed") with the rows of a replay of the same bytes."""
    flight = make_flight(gain, 4.0)
    tlog = tmp_path / "f.tlog"
    flight.write_tlog(tlog)
    ref = direct_rows(gain, tlog)
    got_from_runtime = bytearray()

    async def go() -> dict[str, Any]:
        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            for k in range(0, len(flight.datagrams), 25):
                writer.write(b"".join(flight.datagrams[k:k + 25]))
                await writer.drain()
                with contextlib.suppress(TimeoutError):
                    got_from_runtime.extend(await asyncio.wait_for(reader.read(4096), 0.001))
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        sink = ListSink()
        link = open_link(f"tcp:127.0.0.1:{port}", log=lambda s: None)
        s = await Pipeline(Estimator(gain), [sink]).run_live(link)
        server.close()
        s["_rows"] = sink.rows
        return s

    s = asyncio.run(go())
    assert s["stopped_by"].startswith("link closed")
    assert_same_rows(s["_rows"], ref, tol=1e-9)
    parser = mav2.MAVLink(None)
    assert any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(bytes(got_from_runtime)) or [])


@pytest.mark.network
def test_live_tcp_refused_is_a_connection_error() -> None:
    from onboard.errors import ConnectionError_

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    link = open_link(f"tcp:127.0.0.1:{port}", log=lambda s: None)
    with pytest.raises(ConnectionError_, match="cannot connect"):
        asyncio.run(link.open(lambda b: None))


# ---------------------------------------------------------------------------- live serial
@pytest.mark.skipif(os.name != "posix", reason="pty needs POSIX")
def test_live_serial_over_a_pty(gain: GainFile, tmp_path: Path) -> None:
    """Serial through a pseudo-terminal: the flight's bytes written on the master side give
    the replay's rows; our HEARTBEAT and stream requests come out on the master side."""
    import tty

    flight = make_flight(gain, 3.0)
    tlog = tmp_path / "f.tlog"
    flight.write_tlog(tlog)
    ref = direct_rows(gain, tlog)
    master, slave = os.openpty()
    tty.setraw(master)
    dev = os.ttyname(slave)
    out = bytearray()

    def writer() -> None:
        for k in range(0, len(flight.datagrams), 5):
            os.write(master, b"".join(flight.datagrams[k:k + 5]))
            time.sleep(0.002)
            with contextlib.suppress(BlockingIOError, OSError):
                os.set_blocking(master, False)
                out.extend(os.read(master, 65536))

    async def go() -> dict[str, Any]:
        link = open_link(f"{dev}:115200", log=lambda s: None, check_after_s=30.0)
        sink = ListSink()
        stop = asyncio.Event()
        run = asyncio.create_task(Pipeline(Estimator(gain), [sink]).run_live(link, stop_event=stop))
        await asyncio.sleep(0.2)
        th = threading.Thread(target=writer)
        th.start()
        while th.is_alive():
            await asyncio.sleep(0.02)
        total = flight.n_frames
        assert await _wait_until(lambda: link.decoder.counters["frames_ok"] >= total, 10)
        stop.set()
        s = await run
        s["_rows"] = sink.rows
        return s

    try:
        s = asyncio.run(go())
    finally:
        os.close(master)
        os.close(slave)
    assert_same_rows(s["_rows"], ref, tol=1e-9)
    msgs = mav2.MAVLink(None).parse_buffer(bytes(out)) or []
    kinds = {m.get_type() for m in msgs}
    assert "HEARTBEAT" in kinds and "COMMAND_LONG" in kinds


def test_serial_missing_device_is_a_connection_error() -> None:
    from onboard.errors import ConnectionError_

    link = open_link("/dev/does-not-exist-windgpc:57600", log=lambda s: None)
    with pytest.raises(ConnectionError_, match="cannot open serial device"):
        asyncio.run(link.open(lambda b: None))


# ---------------------------------------------------------------------------- JSONL end to end
def test_replay_jsonl_file_sink_round_trip(gain: GainFile, tmp_path: Path) -> None:
    """The JSONL file written by the pipeline parses back to the estimator's rows (to rounding:
    see test_replay_pipeline_equals_direct_estimator)."""
    tlog = tmp_path / "f.tlog"
    make_flight(gain, 6.0).write_tlog(tlog)
    ref = direct_rows(gain, tlog)
    out = tmp_path / "e.jsonl"
    asyncio.run(Pipeline(Estimator(gain), [JsonlSink(out)]).run_replay(read_tlog(tlog)))
    back = [parse_jsonl_line(line) for line in out.read_text().splitlines()]
    assert_same_rows(back, ref, tol=1e-12)


def _iter_frames(fl: Flight) -> Iterator[bytes]:
    for fr in fl.frames:
        yield from fr


# ---------------------------------------------------------------------------- MAVSDK
def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return int(port)


@pytest.mark.network
def test_live_via_mavsdk_same_rows_as_replay(gain: GainFile, tmp_path: Path) -> None:
    """--via mavsdk (MavlinkDirect raw messages, timestamps kept): the same rows as a
    replay of the bytes sent, and our SET_MESSAGE_INTERVAL requests reach the autopilot."""
    pytest.importorskip("mavsdk")
    from onboard.sources.mavsdk_source import open_mavsdk_link

    flight = make_flight(gain, 6.0)
    port = _free_udp_port()

    async def go() -> tuple[dict[str, Any], FakeAutopilot, list[EstimateRow]]:
        link = open_mavsdk_link(f"udpin:127.0.0.1:{port}", check_after_s=30.0, log=lambda s: None)
        sink = ListSink()
        stop = asyncio.Event()
        run = asyncio.create_task(Pipeline(Estimator(gain), [sink]).run_live(link, stop_event=stop))
        ap = FakeAutopilot(flight, ("127.0.0.1", port), wait_for_request=True)
        ap.start()
        assert await _wait_until(lambda: ap.done.is_set(), 60)
        total = flight.n_frames
        assert await _wait_until(lambda: link.decoder.counters["frames_ok"] >= total, 10)
        await asyncio.sleep(0.2)
        stop.set()
        s = await run
        ap.join()
        return s, ap, sink.rows

    s, ap, rows = asyncio.run(go())
    rec = tmp_path / "sent.tlog"
    ap.recording().write_tlog(rec)
    assert_same_rows(rows, direct_rows(gain, rec), tol=1e-9)
    iv = _set_message_intervals(ap.commands)
    assert {30, 32, 36, 0} <= set(iv)
    assert s["source"]["via"] == "mavsdk"
    assert s["source"]["mavsdk"]["queue_dropped"] == 0
