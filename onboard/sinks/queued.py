"""A sink behind a bounded queue and its own worker thread (network and rerun sinks): a slow
or blocking sink (a rerun viewer that stalls, a full socket buffer) cannot stall the event loop.
"""

from __future__ import annotations

import queue
import threading
import time

from onboard.rows import EstimateRow
from onboard.sinks.base import Sink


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
                self.error = one_line_error(exc)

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
            self.error = self.error or f"close: {one_line_error(exc)}"

    def _drain_one(self) -> object | None:
        try:
            item = self._q.get_nowait()
        except queue.Empty:
            return None
        return None if item is self._STOP else item

    def stats(self) -> dict[str, int | str | None]:
        return {"written": self.written, "dropped": self.dropped, "max_queued": self.max_queued,
                "queue_size": self.maxsize, "error": self.error}


def one_line_error(exc: BaseException) -> str:
    """``Type: first line of the message`` (the summary's and the run's error text)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def sink_name(sink: Sink) -> str:
    """The name a sink is reported by in the summary (its ``description``, else its class)."""
    return str(getattr(sink, "description", "") or type(sink).__name__)
