"""asyncio wiring of the runtime: source → bounded queue → estimator → sinks.

::

    live link (UDP/TCP/serial/MAVSDK)                      file sinks (CSV, JSONL)
      datagram/read → Decoder → deliver(batch) ─┐          written in the estimator task,
                                                 ▼          synchronously, flushed per row
    log replay (tlog/ULog iterator) ──await put──► intake queue ──► estimator task ─┤
                                       (bounded, in batches)                        ▼
                                                              network/rerun sinks: one bounded
                                                              queue + worker thread each

Decisions (issue #5 items 2 and 5):

* **Intake queue**: an ``asyncio.Queue`` bounded to ``intake_batches`` batches. A live
  link calls :meth:`Pipeline.deliver` from its I/O callback with the records of one
  datagram / read: it never blocks; when the queue is full the batch is dropped and its
  records counted (``drops.intake_records``). A replay awaits :meth:`Pipeline.put`
  instead: a file can wait, so a replay never drops.
* **File sinks** (CSV, JSON lines) are written synchronously in the estimator task and
  flushed per row by the sinks: they are fast, and a row must never be lost to a queue.
  A tlog replay's clean stretches come as columns (:class:`~onboard.fastpath.columns.ColumnBatch`,
  ``Estimator.feed_columns``): their rows come in bursts of at most ~500 filter steps,
  written with one ``write_many`` each. If one fails (disk full, closed stdout) the run stops
  with :class:`OutputError`.
* **Network and rerun sinks** each sit behind a :class:`QueuedSink`: a bounded
  ``queue.Queue`` of ``sink_rows`` rows and a worker thread, so a slow or blocking sink
  (a rerun viewer that stalls, a full socket buffer) cannot stall the event loop. A full
  queue drops the row and counts it; memory stays bounded. A sink whose ``write`` raises
  is disabled (its error is reported in the summary) and the run continues.
* **Stop**: end of the log, ``--duration``, the link closing, or SIGINT/SIGTERM
  (:func:`install_stop_signals`). The source is stopped first, the rows of the records
  already queued are computed and written, then every sink is closed (flushed). A second
  signal cancels the draining.
* **Rates** per message type: :class:`RateMeter`, over a sliding window and over the whole
  run. Live links meter records as they arrive (before the queue: the rates the autopilot
  actually delivers); a replay meters the records it reads, on the log's receive clock
  (tlog) or the autopilot clock (ULog).

No I/O library is imported here; the sources live in :mod:`onboard.sources`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import AsyncIterable, Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TextIO, runtime_checkable

from onboard.errors import OnboardError
from onboard.estimator import Estimator
from onboard.fastpath.columns import ColumnBatch
from onboard.records import (
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    PositionNed,
    Received,
    Record,
    ReplayBatch,
    SystemTime,
    VehicleStatus,
    VfrHud,
)
from onboard.sinks.base import EstimateRow, Sink

# MAVLink message name of each record type (ULog records use the same names, so the
# summary of a replay reads like that of a live run); records with a ``source`` field
# (BodyRates, ActuatorOutputs, AutopilotWind) are named by it.
_MESSAGE_NAME: dict[type, str] = {
    Attitude: "ATTITUDE",
    AttitudeQuaternion: "ATTITUDE_QUATERNION",
    PositionNed: "LOCAL_POSITION_NED",
    GlobalPosition: "GLOBAL_POSITION_INT",
    Heartbeat: "HEARTBEAT",
    VfrHud: "VFR_HUD",
    CommandAck: "COMMAND_ACK",
    SystemTime: "SYSTEM_TIME",
    VehicleStatus: "vehicle_status",
}


#: MAVLink messages whose records :meth:`Estimator.feed` only counts (``counters.records``):
#: they feed no stream and no state. (ATTITUDE_QUATERNION: the estimator reads only its reset
#: counter, which MAVLink does not carry.) A tlog replay has the reader check and count them
#: without building them (:meth:`TlogReader.replay_batches`); that feeding them changes
#: nothing else is checked in tests/onboard/test_pipeline.py.
COUNT_ONLY_MESSAGES: frozenset[str] = frozenset(
    {"ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "COMMAND_ACK", "WIND", "WIND_COV"}
)


class OutputError(OnboardError):
    """A file sink could not be written (disk full, stdout closed)."""

    exit_status = 6


def record_kind(rec: Record) -> str:
    """The message (or ULog topic) a record came from, e.g. ``ATTITUDE``, ``SERVO_OUTPUT_RAW``."""
    if not isinstance(rec, AutopilotWind):
        src = getattr(rec, "source", None)
        if isinstance(src, str) and src:
            return src
    elif rec.source:
        return rec.source
    return _MESSAGE_NAME.get(type(rec), type(rec).__name__)


def record_time_s(item: Received) -> float | None:
    """Receive time if known (tlog, live), else the autopilot time (ULog)."""
    if item.recv_time_s is not None:
        return item.recv_time_s
    t = getattr(item.record, "time_boot_us", None)
    return t * 1e-6 if isinstance(t, int) else None


# ---------------------------------------------------------------------------- rates
class RateMeter:
    """Message rates per kind, over a sliding window and over the whole run.

    ``note(kind, t_s)`` with any monotonic-ish clock in seconds. For each kind:
    ``count``; ``mean_hz`` = (count - 1) / (last - first) (None below 2 samples);
    ``window_hz`` = samples in (now - window_s, now] / min(window_s, now - start), where
    ``now`` is the latest time noted for any kind and ``start`` the first: a stream that
    stopped decays to 0 instead of keeping its old rate.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        if not window_s > 0:
            raise ValueError("window_s must be > 0")
        self.window_s = float(window_s)
        self._times: dict[str, deque[float]] = {}
        self._count: dict[str, int] = {}
        self._first: dict[str, float] = {}
        self._last: dict[str, float] = {}
        self._start: float | None = None
        self._now: float | None = None

    def note(self, kind: str, t_s: float) -> None:
        d = self._times.get(kind)
        if d is None:
            d = self._times[kind] = deque()
            self._count[kind] = 0
            self._first[kind] = t_s
        d.append(t_s)
        self._count[kind] += 1
        self._last[kind] = t_s
        if self._start is None or t_s < self._start:
            self._start = t_s
        if self._now is None or t_s > self._now:
            self._now = t_s
        lo = self._now - self.window_s
        while d and d[0] <= lo:
            d.popleft()

    def note_many(self, kind: str, times: Sequence[float]) -> None:
        """``note(kind, t)`` for each t of ``times`` in turn, at once: the same counts, first
        and last times, and :meth:`rates` (at the latest time noted). Only the window's
        deque may hold a few more old samples, which ``rates`` does not count."""
        if not times:
            return
        d = self._times.get(kind)
        if d is None:
            d = self._times[kind] = deque()
            self._count[kind] = 0
            self._first[kind] = times[0]
        d.extend(times)
        self._count[kind] += len(times)
        self._last[kind] = times[-1]
        lo_t, hi_t = min(times), max(times)
        if self._start is None or lo_t < self._start:
            self._start = lo_t
        if self._now is None or hi_t > self._now:
            self._now = hi_t
        lo = self._now - self.window_s
        while d and d[0] <= lo:
            d.popleft()

    def count(self, kind: str) -> int:
        return self._count.get(kind, 0)

    def rates(self, now_s: float | None = None) -> dict[str, dict[str, float | int | None]]:
        """``{kind: {"count", "mean_hz", "window_hz"}}``; ``now_s`` defaults to the latest note."""
        now = self._now if now_s is None else now_s
        out: dict[str, dict[str, float | int | None]] = {}
        if now is None or self._start is None:
            return out
        span = min(self.window_s, now - self._start)
        lo = now - self.window_s
        for kind, d in sorted(self._times.items()):
            n = self._count[kind]
            dt = self._last[kind] - self._first[kind]
            in_window = sum(1 for t in d if t > lo)
            out[kind] = {
                "count": n,
                "mean_hz": (n - 1) / dt if n >= 2 and dt > 0 else None,
                "window_hz": in_window / span if span > 0 else None,
            }
        return out


# ---------------------------------------------------------------------------- sinks
class QueuedSink:
    """A sink behind a bounded queue and its own worker thread.

    ``write`` never blocks: a full queue drops the row (``dropped``). If the wrapped
    sink's ``write`` raises, the sink is disabled: its error is kept in ``error`` and
    later rows are dropped. ``close`` lets the worker finish the queued rows (up to
    ``close_timeout_s``), then closes the wrapped sink.
    """

    _STOP = object()

    def __init__(self, sink: Sink, *, maxsize: int = 1024, name: str | None = None,
                 close_timeout_s: float = 5.0) -> None:
        self.sink = sink
        self.name = name or type(sink).__name__
        self.maxsize = int(maxsize)
        self._q: queue.Queue[object] = queue.Queue(maxsize=self.maxsize)
        self._close_timeout_s = close_timeout_s
        self.written = 0
        self.dropped = 0
        self.max_queued = 0
        self.error: str | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._work, name=f"sink-{self.name}", daemon=True)
        self._thread.start()

    def write(self, row: EstimateRow) -> None:
        if self._closed or self.error is not None:
            self.dropped += 1
            return
        try:
            self._q.put_nowait(row)
        except queue.Full:
            self.dropped += 1
            return
        n = self._q.qsize()
        if n > self.max_queued:
            self.max_queued = n

    @property
    def queued(self) -> int:
        return self._q.qsize()

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is self._STOP:
                return
            if self.error is not None:
                continue
            assert isinstance(item, EstimateRow)
            try:
                self.sink.write(item)
                self.written += 1
            except Exception as exc:
                self.error = _one_line(exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + self._close_timeout_s
        while True:
            try:
                self._q.put(self._STOP, timeout=0.05)
                break
            except queue.Full:
                if time.monotonic() > deadline or not self._thread.is_alive():
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))
        if self._thread.is_alive():
            self.error = self.error or f"did not finish within {self._close_timeout_s:g} s"
            # Rows still queued are lost; count them.
            self.dropped += self._q.qsize()
            return
        self.dropped += sum(1 for _ in iter(self._drain_one, None))
        try:
            self.sink.close()
        except Exception as exc:
            self.error = self.error or f"close: {_one_line(exc)}"

    def _drain_one(self) -> object | None:
        try:
            item = self._q.get_nowait()
        except queue.Empty:
            return None
        return None if item is self._STOP else item

    def stats(self) -> dict[str, Any]:
        return {"written": self.written, "dropped": self.dropped, "max_queued": self.max_queued,
                "queue_size": self.maxsize, "error": self.error}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _sink_name(sink: Sink) -> str:
    return str(getattr(sink, "description", "") or type(sink).__name__)


# ---------------------------------------------------------------------------- sources
@runtime_checkable
class LiveSource(Protocol):
    """What :meth:`Pipeline.run_live` drives (``onboard.sources.live``, ``mavsdk_source``).

    ``open(deliver)`` connects and starts calling ``deliver(batch)`` from the event loop
    with the records of each datagram / read (never blocking); it raises
    :class:`~onboard.errors.ConnectionError_` when the link cannot be opened.
    ``closed`` is set when the link ends by itself (TCP EOF, device unplugged), with
    ``error`` saying why. ``close()`` stops it. ``summary()``: counters, requests and
    measured rates.
    """

    description: str
    closed: asyncio.Event
    error: str | None

    async def open(self, deliver: Callable[[list[Received]], None]) -> None: ...

    async def close(self) -> None: ...

    def summary(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class PipelineConfig:
    """Bounds and periods. ``status_interval_s`` 0: no periodic status line."""

    intake_batches: int = 256
    sink_rows: int = 1024
    replay_batch: int = 256
    # a tlog replay takes the log's clean stretches as columns (onboard.fastpath.columns): the
    # same rows, several times faster; False: record by record (tests compare the two)
    replay_columns: bool = True
    rate_window_s: float = 5.0
    status_interval_s: float = 0.0


class _StopRequest:
    """Why the run stopped (first reason wins) and the event the tasks wait on."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.reason: str | None = None
        self.signals = 0

    def set(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason
        self.event.set()


class Pipeline:
    """One run: an :class:`Estimator`, file sinks, queued sinks.

    ``file_sinks`` are written synchronously (must be fast and must not drop);
    ``queued_sinks`` are wrapped in :class:`QueuedSink`. Use :meth:`run_replay` or
    :meth:`run_live` once; both return the summary dict (see :func:`format_summary`).
    """

    def __init__(
        self,
        estimator: Estimator,
        file_sinks: Sequence[Sink] = (),
        queued_sinks: Sequence[Sink] = (),
        cfg: PipelineConfig | None = None,
        *,
        status_stream: TextIO | None = None,
    ) -> None:
        self.estimator = estimator
        self.cfg = cfg or PipelineConfig()
        self.file_sinks = list(file_sinks)
        self.queued = [QueuedSink(s, maxsize=self.cfg.sink_rows, name=_sink_name(s))
                       for s in queued_sinks]
        self._status_stream = status_stream if status_stream is not None else sys.stderr
        self._q: asyncio.Queue[list[Received] | ReplayBatch | ColumnBatch | None] | None = None
        self.rows_written = 0
        self.rows_valid = 0
        self.records_in = 0
        self.intake_dropped_batches = 0
        self.intake_dropped_records = 0
        self.intake_max_queued = 0
        self.rates = RateMeter(self.cfg.rate_window_s)
        self._meter_intake = False
        self._stop: _StopRequest | None = None
        self._sinks_closed = False
        self.last_row: EstimateRow | None = None

    # -- intake ------------------------------------------------------------------------
    def _queue(self) -> asyncio.Queue[list[Received] | ReplayBatch | ColumnBatch | None]:
        if self._q is None:
            self._q = asyncio.Queue(maxsize=self.cfg.intake_batches)
        return self._q

    def deliver(self, batch: list[Received]) -> None:
        """Non-blocking hand-off for live links: drops (and counts) when the queue is full."""
        if not batch:
            return
        q = self._queue()
        try:
            q.put_nowait(batch)
        except asyncio.QueueFull:
            self.intake_dropped_batches += 1
            self.intake_dropped_records += len(batch)
            return
        if q.qsize() > self.intake_max_queued:
            self.intake_max_queued = q.qsize()

    async def put(self, batch: list[Received]) -> None:
        """Blocking hand-off for replays (waits while the queue is full)."""
        if batch:
            await self._queue().put(batch)

    # -- estimator task -------------------------------------------------------------------
    async def _consume(self) -> None:
        q = self._queue()
        est = self.estimator
        feed = est.feed
        emit = self._emit
        meter = self._meter_intake
        rates = self.rates
        while True:
            batch = await q.get()
            if batch is None:
                return
            if type(batch) is ColumnBatch:  # a tlog replay's clean stretch, as columns
                self.records_in += len(batch) + batch.skipped
                est.counters.records += batch.skipped
                if meter:
                    for kind, times in batch.rate_times.items():
                        rates.note_many(kind, times)
                if est.feed_columns(batch, self._emit_many) is None:  # (it cannot: the records one by one)
                    for item in batch.records():
                        for row in feed(item):
                            emit(row)
                continue
            if type(batch) is ReplayBatch:  # a tlog replay: rates come with the batch
                items = batch.items
                self.records_in += len(items) + batch.skipped
                est.counters.records += batch.skipped  # what feed() of each would have counted
                if meter:
                    for kind, times in batch.rate_times.items():
                        rates.note_many(kind, times)
                for item in items:
                    rows = feed(item)
                    if rows:
                        for row in rows:
                            emit(row)
                continue
            assert isinstance(batch, list)
            self.records_in += len(batch)
            for item in batch:
                if meter:
                    t = record_time_s(item)
                    if t is not None:
                        rates.note(record_kind(item.record), t)
                for row in feed(item):
                    emit(row)

    def _emit(self, row: EstimateRow) -> None:
        for s in self.file_sinks:
            try:
                s.write(row)
            except (OSError, ValueError) as exc:
                raise OutputError(f"cannot write output ({_sink_name(s)}): {_one_line(exc)}") from None
        for qs in self.queued:
            qs.write(row)
        self.rows_written += 1
        if row.valid:
            self.rows_valid += 1
        self.last_row = row

    def _emit_many(self, rows: list[EstimateRow]) -> None:
        """_emit of each row; a file sink with ``write_many`` gets them in one call."""
        if not rows:
            return
        for s in self.file_sinks:
            many = getattr(s, "write_many", None)
            try:
                if many is not None:
                    many(rows)
                else:
                    for row in rows:
                        s.write(row)
            except (OSError, ValueError) as exc:
                raise OutputError(f"cannot write output ({_sink_name(s)}): {_one_line(exc)}") from None
        for qs in self.queued:
            for row in rows:
                qs.write(row)
        self.rows_written += len(rows)
        self.rows_valid += sum(1 for r in rows if r.valid)
        self.last_row = rows[-1]

    def close_sinks(self) -> list[str]:
        """Close every sink (idempotent); returns one-line errors (file sinks first)."""
        if self._sinks_closed:
            return []
        self._sinks_closed = True
        errors: list[str] = []
        for s in self.file_sinks:
            try:
                s.close()
            except Exception as exc:
                errors.append(f"closing {_sink_name(s)}: {_one_line(exc)}")
        for qs in self.queued:
            qs.close()
        return errors

    # -- runs -----------------------------------------------------------------------------
    async def run_replay(
        self,
        records: Iterable[Received] | AsyncIterable[Received],
        *,
        description: str = "replay",
        source_counters: Callable[[], Mapping[str, Any]] | None = None,
        handle_signals: bool = False,
    ) -> dict[str, Any]:
        """Replay every record (no drops); stops early on a signal."""
        self._meter_intake = True
        stop = self._stop = _StopRequest()
        t0 = time.monotonic()
        consumer = asyncio.create_task(self._consume(), name="estimator")
        restore = install_stop_signals(stop, consumer) if handle_signals else None
        reason = "end of log"
        try:
            await self._produce(records, stop, consumer)
            await self._finish(consumer)
            reason = stop.reason or reason
        finally:
            if restore:
                restore()
            errors = self.close_sinks()
        summary = self._summary("replay", description, reason, time.monotonic() - t0)
        if source_counters is not None:
            summary["source"] = dict(source_counters())
        summary["errors"] = errors
        return summary

    async def _produce(self, records: Iterable[Received] | AsyncIterable[Received],
                       stop: _StopRequest, consumer: asyncio.Task[None]) -> None:
        n = self.cfg.replay_batch
        batch: list[Received] = []
        batches = getattr(records, "replay_batches", None)
        if batches is not None:  # a tlog: batches with their rates, count-only records not built
            for b in batches(n, COUNT_ONLY_MESSAGES, columns=self.cfg.replay_columns):
                if not await self._put_or_stop(b, stop, consumer):
                    return
            return
        if isinstance(records, AsyncIterable):
            async for item in records:
                batch.append(item)
                if len(batch) >= n:
                    if not await self._put_or_stop(batch, stop, consumer):
                        return
                    batch = []
        else:
            for item in records:
                batch.append(item)
                if len(batch) >= n:
                    if not await self._put_or_stop(batch, stop, consumer):
                        return
                    batch = []
        if batch and not stop.event.is_set():
            await self._put_or_stop(batch, stop, consumer)

    async def _put_or_stop(self, batch: list[Received] | ReplayBatch | ColumnBatch, stop: _StopRequest,
                           consumer: asyncio.Task[None]) -> bool:
        if stop.event.is_set():
            return False
        if consumer.done():  # the estimator task failed: surface its error
            consumer.result()
            return False
        q = self._queue()
        if not q.full():
            q.put_nowait(batch)
            await asyncio.sleep(0)
            return True
        put = asyncio.ensure_future(q.put(batch))
        halt = asyncio.ensure_future(stop.event.wait())
        try:
            done, _ = await asyncio.wait({put, consumer, halt}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            halt.cancel()
        if put not in done:
            put.cancel()
            if consumer in done:
                consumer.result()
            return False
        return True

    async def _finish(self, consumer: asyncio.Task[None]) -> None:
        """Let the estimator task compute the rows of what is queued, then end it."""
        if consumer.done():
            consumer.result()
            return
        q = self._queue()
        while True:
            try:
                q.put_nowait(None)
                break
            except asyncio.QueueFull:
                await asyncio.sleep(0.001)
                if consumer.done():
                    break
        try:
            await consumer
        except asyncio.CancelledError:
            if self._stop is None or self._stop.signals < 2:
                raise

    async def run_live(
        self,
        source: LiveSource,
        *,
        duration_s: float | None = None,
        handle_signals: bool = False,
        on_open: Callable[[LiveSource], None] | None = None,
        stop_event: asyncio.Event | None = None,
    ) -> dict[str, Any]:
        """Open the link, run until ``duration_s`` (wall clock), a signal, ``stop_event``,
        or the link closing, then drain and close. Raises the source's ConnectionError_
        on open."""
        stop = self._stop = _StopRequest()
        if stop_event is not None:
            stop.event = stop_event
        t0 = time.monotonic()
        consumer = asyncio.create_task(self._consume(), name="estimator")
        restore = install_stop_signals(stop, consumer) if handle_signals else None
        status: asyncio.Task[None] | None = None
        errors: list[str] = []
        try:
            try:
                await source.open(self.deliver)
            except BaseException:
                consumer.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await consumer
                raise
            if on_open is not None:
                on_open(source)
            if self.cfg.status_interval_s > 0:
                status = asyncio.create_task(self._status_loop(source), name="status")
            waits = {
                asyncio.ensure_future(stop.event.wait()): "signal",
                asyncio.ensure_future(source.closed.wait()): "link closed",
                consumer: "estimator stopped",
            }
            timeout = None if duration_s is None else max(0.0, duration_s - (time.monotonic() - t0))
            done, pending = await asyncio.wait(set(waits), timeout=timeout,
                                               return_when=asyncio.FIRST_COMPLETED)
            for f in pending:
                if f is not consumer:
                    f.cancel()
            if not done:
                stop.set("duration reached")
            elif stop.reason is None and stop.event.is_set():
                stop.set("stop requested")
            elif consumer in done:
                consumer.result()  # raises the estimator task's error (e.g. OutputError)
                stop.set("estimator stopped")
            elif stop.reason is None:
                stop.set(f"link closed: {source.error}" if source.error else "link closed")
            if status is not None:
                status.cancel()
            await source.close()
            await self._finish(consumer)
        finally:
            if restore:
                restore()
            if status is not None:
                status.cancel()
            if not consumer.done():
                consumer.cancel()
            errors = self.close_sinks()
        summary = self._summary("live", source.description, stop.reason or "stopped",
                                time.monotonic() - t0)
        link = source.summary()
        rates = link.pop("rates_hz", None)
        if rates is not None:
            summary["rates_hz"] = rates
        summary["source"] = link
        summary["errors"] = errors
        return summary

    async def _status_loop(self, source: LiveSource) -> None:
        while True:
            await asyncio.sleep(self.cfg.status_interval_s)
            rates = source.summary().get("rates_hz", {})
            text = ", ".join(f"{k} {v['window_hz']:.1f} Hz" for k, v in sorted(rates.items())
                             if v.get("window_hz") is not None)
            print(f"onboard: rows {self.rows_written} (valid {self.rows_valid}), "
                  f"dropped {self.intake_dropped_records}; {text}",
                  file=self._status_stream, flush=True)

    # -- summary ---------------------------------------------------------------------------
    def _summary(self, mode: str, description: str, reason: str, elapsed_s: float) -> dict[str, Any]:
        est = self.estimator.summary()
        sinks = {_sink_name(s): {"written": getattr(s, "rows_written", None), "dropped": 0}
                 for s in self.file_sinks}
        for qs in self.queued:
            sinks[qs.name] = qs.stats()
        return {
            "mode": mode,
            "input": description,
            "stopped_by": reason,
            "elapsed_s": elapsed_s,
            "records_in": self.records_in,
            "rows_written": self.rows_written,
            "rows_valid": self.rows_valid,
            "rows_invalid": self.rows_written - self.rows_valid,
            "invalid_reasons": dict(est.get("invalid_reasons", {}) or {}),  # type: ignore[call-overload]
            "rates_hz": self.rates.rates(),
            "estimator": est,
            "drops": {
                "intake_batches": self.intake_dropped_batches,
                "intake_records": self.intake_dropped_records,
                "intake_max_queued": self.intake_max_queued,
                "sinks": {qs.name: qs.dropped for qs in self.queued},
            },
            "sinks": sinks,
        }


# ---------------------------------------------------------------------------- signals
def install_stop_signals(stop: _StopRequest, consumer: asyncio.Task[None] | None = None
                         ) -> Callable[[], None]:
    """SIGINT/SIGTERM set the stop request; a second one cancels the draining estimator
    task. Returns a function that restores the previous handlers."""
    loop = asyncio.get_running_loop()
    installed: list[int] = []

    def on_signal(signum: int) -> None:
        stop.signals += 1
        stop.set(f"signal {signal.Signals(signum).name}")
        if stop.signals >= 2 and consumer is not None and not consumer.done():
            consumer.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, on_signal, int(sig))
            installed.append(int(sig))
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread / Windows
            pass

    def restore() -> None:
        for sig in installed:
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(sig)

    return restore


# ---------------------------------------------------------------------------- summary text
def _fmt_rate(v: float | int | None) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.1f}"


def format_summary(s: Mapping[str, Any]) -> str:
    """The end-of-run summary printed to stderr (a few lines)."""
    lines = [
        f"onboard {s['mode']}: {s['input']} — stopped by {s['stopped_by']} after {s['elapsed_s']:.1f} s",
        f"  rows written {s['rows_written']} (valid {s['rows_valid']}, invalid {s['rows_invalid']}); "
        f"records {s['records_in']}",
    ]
    reasons = s.get("invalid_reasons") or {}
    if reasons:
        top = sorted(reasons.items(), key=lambda kv: -kv[1])[:6]
        lines.append("  invalid: " + "; ".join(f"{k} ×{v}" for k, v in top))
    rates = s.get("rates_hz") or {}
    if rates:
        lines.append("  rates (Hz, mean / last window): " + ", ".join(
            f"{k} {_fmt_rate(v.get('mean_hz'))}/{_fmt_rate(v.get('window_hz'))}"
            for k, v in sorted(rates.items())))
    src = s.get("source") or {}
    dec = src.get("decoder") if isinstance(src.get("decoder"), Mapping) else src
    if isinstance(dec, Mapping):
        keys = ("frames_ok", "bad_crc", "lost", "duplicate", "reordered", "junk_bytes")
        shown = [f"{k} {dec[k]}" for k in keys if k in dec]
        if shown:
            lines.append("  decoder: " + ", ".join(shown))
    req = src.get("requests") if isinstance(src, Mapping) else None
    if req:
        lines.append("  requested: " + ", ".join(f"{k} {v['rate_hz']:g} Hz (sent {v['sent']})"
                                                 for k, v in req.items()))
    est = s.get("estimator") or {}
    est_keys = ("steps", "valid_steps", "segments", "duplicates", "reordered", "reboots",
                "skipped_steps", "bad_values")
    lines.append("  estimator: " + ", ".join(f"{k} {est[k]}" for k in est_keys if k in est))
    d = s.get("drops") or {}
    sink_drops = d.get("sinks") or {}
    lines.append(f"  drops: intake {d.get('intake_records', 0)} records"
                 + "".join(f", {k} {v} rows" for k, v in sink_drops.items()))
    for name, st in (s.get("sinks") or {}).items():
        if st.get("error"):
            lines.append(f"  warning: sink {name}: {st['error']}")
    for w in s.get("warnings") or []:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
