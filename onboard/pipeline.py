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
* **Network and rerun sinks** each sit behind a :class:`~onboard.sinks.queued.QueuedSink`: a bounded
  ``queue.Queue`` of ``sink_rows`` rows and a worker thread, so a slow or blocking sink
  (a rerun viewer that stalls, a full socket buffer) cannot stall the event loop. A full
  queue drops the row and counts it; memory stays bounded. A sink whose ``write`` raises
  is disabled (its error is reported in the summary) and the run continues.
* **Stop**: end of the log, ``--duration``, the link closing, or SIGINT/SIGTERM
  (:func:`install_stop_signals`). The source is stopped first, the rows of the records
  already queued are computed and written, then every sink is closed (flushed). A second
  signal cancels the draining.
* **Link outages** (live only; issue #17 item 11): a wall-clock watchdog writes one invalid row
  per step period ("link: no data for 2.0 s", on the run clock) once no record has come for
  ``outage_after_s``; the steps it wrote are not written again when data returns
  (:meth:`Pipeline._link_watchdog`, ``Estimator.outage_step``).
* **Rates** per message type: :class:`~onboard.rates.RateMeter`, over a sliding window and over the whole
  run. Live links meter records as they arrive (before the queue: the rates the autopilot
  actually delivers); a replay meters the records it reads, on the log's receive clock
  (tlog) or the autopilot clock (ULog).

No I/O library is imported here; the sources live in :mod:`onboard.sources`. The summary a run
returns is built and formatted in :mod:`onboard.summary`.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import time
from collections.abc import AsyncIterable, Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TextIO, runtime_checkable

from onboard.errors import OnboardError
from onboard.estimator import Estimator
from onboard.fastpath.columns import ColumnBatch
from onboard.rates import RateMeter
from onboard.record_kinds import record_kind, record_time_s
from onboard.records import ActuatorOutputs, Attitude, BodyRates, PositionNed, Received, ReplayBatch
from onboard.rows import EstimateRow
from onboard.sinks.base import BatchSink, Sink
from onboard.sinks.queued import QueuedSink, one_line_error, sink_name
from onboard.summary import build_summary

#: What the intake queue carries: a live link's records (one datagram / read), a replay's
#: batch (its rates with it) or a tlog's clean stretch as columns. None ends the estimator task.
IntakeBatch = list[Received] | ReplayBatch | ColumnBatch

#: MAVLink messages whose records :meth:`Estimator.feed` only counts (``counters.records``):
#: they feed no stream and no state. (ATTITUDE_QUATERNION: the estimator reads only its reset
#: counter, which MAVLink does not carry.) A tlog replay has the reader check and count them
#: without building them (:meth:`TlogReader.replay_batches`); that feeding them changes
#: nothing else is checked in tests/onboard/test_pipeline.py.
COUNT_ONLY_MESSAGES: frozenset[str] = frozenset(
    {"ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "COMMAND_ACK", "WIND", "WIND_COV"}
)


#: The records the estimator steps on: the link watchdog's clock (a link that still carries
#: HEARTBEAT or VFR_HUD but none of these is an outage for the estimate).
_STEP_RECORDS: frozenset[type] = frozenset({Attitude, PositionNed, ActuatorOutputs, BodyRates})


class OutputError(OnboardError):
    """A file sink could not be written (disk full, stdout closed)."""

    exit_status = 6


# ---------------------------------------------------------------------------- sources
@runtime_checkable
class BatchedReplay(Protocol):
    """A log that hands a replay its records in batches, with the rate-meter times of each
    (:meth:`onboard.sources.tlog.TlogReader.replay_batches`): the records of the messages in
    ``count_only`` are checked and counted, not built; with ``columns``, clean stretches come
    as ColumnBatch. Iterating the batches gives what iterating the log gives (less the
    count-only records)."""

    def replay_batches(
        self, batch_size: int, count_only: Collection[str] = (), columns: bool = False
    ) -> Iterable[ReplayBatch | ColumnBatch]: ...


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
    # live: after this long (wall clock) without a record, one invalid row per step period
    # ("link: no data for 2.0 s") until data returns (issue #17 item 11); 0: never
    outage_after_s: float = 2.0
    # replay: messages of COUNT_ONLY_MESSAGES to build after all (a WIND_COV sink needs
    # GLOBAL_POSITION_INT for its wind_alt; the columnar replay then ends a batch at each one)
    replay_builds: frozenset[str] = frozenset()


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
    :meth:`run_live` once; both return the summary dict (:func:`onboard.summary.format_summary`).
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
        self.queued = [QueuedSink(s, maxsize=self.cfg.sink_rows, name=sink_name(s))
                       for s in queued_sinks]
        self._status_stream = status_stream if status_stream is not None else sys.stderr
        self._q: asyncio.Queue[IntakeBatch | None] | None = None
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
        self.last_intake_mono: float | None = None  # wall (monotonic) time of the last live batch
        self.outage_rows = 0  # invalid rows the link watchdog wrote

    # -- intake ------------------------------------------------------------------------
    def _queue(self) -> asyncio.Queue[IntakeBatch | None]:
        if self._q is None:
            self._q = asyncio.Queue(maxsize=self.cfg.intake_batches)
        return self._q

    def deliver(self, batch: list[Received]) -> None:
        """Non-blocking hand-off for live links: drops (and counts) when the queue is full."""
        if not batch:
            return
        if any(type(it.record) in _STEP_RECORDS for it in batch):  # (HEARTBEATs alone: still an outage)
            self.last_intake_mono = time.monotonic()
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
        while True:
            batch = await q.get()
            if batch is None:
                return
            if isinstance(batch, ColumnBatch):
                self._take_columns(batch)
            elif isinstance(batch, ReplayBatch):
                self._take_replay(batch)
            else:
                self._take_records(batch)

    def _take_records(self, batch: list[Received]) -> None:
        """A live link's records (or a replay's without batches): metered here, one by one."""
        self.records_in += len(batch)
        feed, emit = self.estimator.feed, self._emit
        meter, rates = self._meter_intake, self.rates
        for item in batch:
            if meter:
                t = record_time_s(item)
                if t is not None:
                    rates.note(record_kind(item.record), t)
            for row in feed(item):
                emit(row)

    def _take_replay(self, batch: ReplayBatch) -> None:
        """A tlog replay's batch: its rates come with it; its count-only records only counted."""
        items = batch.items
        est = self.estimator
        self.records_in += len(items) + batch.skipped
        est.counters.records += batch.skipped  # what feed() of each would have counted
        if self._meter_intake:
            for kind, times in batch.rate_times.items():
                self.rates.note_many(kind, times)
        feed, emit = est.feed, self._emit
        for item in items:
            rows = feed(item)
            if rows:
                for row in rows:
                    emit(row)

    def _take_columns(self, batch: ColumnBatch) -> None:
        """A tlog replay's clean stretch, as columns: Estimator.feed_columns, its rows in bursts;
        the records one by one where it declines (it then changes nothing)."""
        est = self.estimator
        self.records_in += len(batch) + batch.skipped
        est.counters.records += batch.skipped
        if self._meter_intake:
            for kind, times in batch.rate_times.items():
                self.rates.note_many(kind, times)
        if est.feed_columns(batch, self._emit_many) is None:
            feed, emit = est.feed, self._emit
            for item in batch.records():
                for row in feed(item):
                    emit(row)

    def _emit(self, row: EstimateRow) -> None:
        for s in self.file_sinks:
            try:
                s.write(row)
            except (OSError, ValueError) as exc:
                raise OutputError(f"cannot write output ({sink_name(s)}): {one_line_error(exc)}") from None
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
            try:
                if isinstance(s, BatchSink):
                    s.write_many(rows)
                else:
                    for row in rows:
                        s.write(row)
            except (OSError, ValueError) as exc:
                raise OutputError(f"cannot write output ({sink_name(s)}): {one_line_error(exc)}") from None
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
                errors.append(f"closing {sink_name(s)}: {one_line_error(exc)}")
        for qs in self.queued:
            qs.close()
        return errors

    # -- runs -----------------------------------------------------------------------------
    async def run_replay(
        self,
        records: Iterable[Received] | AsyncIterable[Received] | BatchedReplay,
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

    async def _produce(self, records: Iterable[Received] | AsyncIterable[Received] | BatchedReplay,
                       stop: _StopRequest, consumer: asyncio.Task[None]) -> None:
        n = self.cfg.replay_batch
        batch: list[Received] = []
        if isinstance(records, BatchedReplay):  # a tlog: batches with rates, count-only records not built
            count_only = COUNT_ONLY_MESSAGES - self.cfg.replay_builds
            for b in records.replay_batches(n, count_only, columns=self.cfg.replay_columns):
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

    async def _put_or_stop(self, batch: IntakeBatch, stop: _StopRequest,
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
        watchdog: asyncio.Task[None] | None = None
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
            if self.cfg.outage_after_s > 0:
                watchdog = asyncio.create_task(self._link_watchdog(), name="link-watchdog")
            waits = {
                asyncio.ensure_future(stop.event.wait()): "signal",
                asyncio.ensure_future(source.closed.wait()): "link closed",
                consumer: "estimator stopped",
            }
            if watchdog is not None:  # (its rows go to the file sinks: an OutputError ends the run)
                waits[watchdog] = "estimator stopped"
            timeout = None if duration_s is None else max(0.0, duration_s - (time.monotonic() - t0))
            done, pending = await asyncio.wait(set(waits), timeout=timeout,
                                               return_when=asyncio.FIRST_COMPLETED)
            for f in pending:
                if f is not consumer and f is not watchdog:
                    f.cancel()
            if not done:
                stop.set("duration reached")
            elif stop.reason is None and stop.event.is_set():
                stop.set("stop requested")
            elif consumer in done or watchdog in done:
                for task in (consumer, watchdog):
                    if task is not None and task in done:
                        task.result()  # raises the task's error (e.g. OutputError)
                stop.set("estimator stopped")
            elif stop.reason is None:
                stop.set(f"link closed: {source.error}" if source.error else "link closed")
            if status is not None:
                status.cancel()
            if watchdog is not None:
                watchdog.cancel()
            await source.close()
            await self._finish(consumer)
        finally:
            if restore:
                restore()
            if status is not None:
                status.cancel()
            if watchdog is not None:
                watchdog.cancel()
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
        summary["link_outage_rows"] = self.outage_rows
        summary["errors"] = errors
        return summary

    async def _link_watchdog(self) -> None:
        """Live link outages (issue #17 item 11): once no record has come for ``outage_after_s``
        of wall time (and the queue is empty), one invalid row per step period of wall time
        ("link: no data for X s", on the run clock: Estimator.outage_step), until data returns;
        those steps are then not written again. One row per step, not one per second: the rows
        stay the step grid every reader expects (as a reboot's outage rows), and the steps the
        data would have taken are exactly the ones written. Invalid rows are never sent as
        WIND_COV. The rows are written between the estimator task's batches (one event loop)."""
        est = self.estimator
        period = est.period_s
        after = self.cfg.outage_after_s
        q = self._queue()
        written_since: float | None = None  # the last intake time the rows so far are for
        n_written = 0
        while True:
            await asyncio.sleep(period)
            last = self.last_intake_mono
            if last is None or not q.empty():
                continue
            silent = time.monotonic() - last
            if silent < after:
                continue
            if written_since != last:
                written_since, n_written = last, 0
            due = int((silent - after) / period) + 1
            rows = []
            while n_written < due:
                row = est.outage_step(f"link: no data for {after + n_written * period:.1f} s")
                if row is None:
                    break
                rows.append(row)
                n_written += 1
            if rows:
                self._emit_many(rows)
                self.outage_rows += len(rows)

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
        return build_summary(
            mode, description, reason, elapsed_s, estimator=self.estimator.summary(),
            file_sinks=self.file_sinks, queued=self.queued, records_in=self.records_in,
            rows_written=self.rows_written, rows_valid=self.rows_valid, rates=self.rates,
            intake_dropped_batches=self.intake_dropped_batches,
            intake_dropped_records=self.intake_dropped_records, intake_max_queued=self.intake_max_queued,
        )  # fmt: skip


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
