"""Message rates per kind (MAVLink message or ULog topic), over a sliding window and over the
whole run: what a live link measures as records arrive and what a replay meters on the log's
clock (the pipeline's summary ``rates_hz``).

Memory is bounded whatever the clock does (issue #17 item 7): a kind's sample more than the
window older than the newest of that kind (its clock went back: logs concatenated, a restarted
receive clock) restarts that kind's window instead of piling up behind it, and each kind's
window holds at most :data:`MAX_WINDOW_SAMPLES` samples (a frozen clock). A rate from too little
evidence is not given (issue #17 item 9): ``mean_hz`` needs a span of at least
:data:`MIN_RATE_SPAN_S` (five COMMAND_ACKs within a millisecond are a count, not "10027.3 Hz").
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

#: Each kind's window keeps at most this many samples (a 4 kHz stream over the pipeline's 5 s
#: window; beyond, ``window_hz`` is a lower bound). Bounds memory under a frozen or hostile
#: clock: about 32 bytes a sample.
MAX_WINDOW_SAMPLES = 20_000
#: ``mean_hz`` is None for a kind whose samples span less than this (s): a burst is a count.
MIN_RATE_SPAN_S = 1.0


class _Kind:
    """One kind's samples: the window, the count, and its current run (since its clock last
    went back by more than the window)."""

    __slots__ = ("closed_span", "count", "first", "hi", "last", "lo", "times")

    def __init__(self, t: float) -> None:
        self.times: deque[float] = deque(maxlen=MAX_WINDOW_SAMPLES)
        self.count = 0
        self.closed_span = 0.0  # the spans (last - first) of the runs before this one
        self.first = self.last = self.lo = self.hi = t  # of the current run

    def restart(self, t: float) -> None:
        self.closed_span += self.last - self.first
        self.times.clear()
        self.first = self.last = self.lo = self.hi = t


class RateMeter:
    """Message rates per kind, over a sliding window and over the whole run.

    ``note(kind, t_s)`` with any monotonic-ish clock in seconds. For each kind:
    ``count``; ``mean_hz`` = (count - 1) / span, span = last - first (summed over the kind's
    runs, below), None below 2 samples or a span under MIN_RATE_SPAN_S; ``window_hz`` =
    samples in (now - window_s, now] / min(window_s, now - start), where ``now`` is the
    latest time noted for any kind and ``start`` the first: a stream that stopped decays to 0
    instead of keeping its old rate.

    A run: a kind's sample more than ``window_s`` older than the newest of its run starts a
    new run of that kind (``restarts`` counts them); ``now`` and ``start`` are taken over the
    kinds' current runs. On a clock that never goes back by more than the window, one run.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        if not window_s > 0:
            raise ValueError("window_s must be > 0")
        self.window_s = float(window_s)
        self._kinds: dict[str, _Kind] = {}
        self.restarts = 0

    def note(self, kind: str, t_s: float) -> None:
        k = self._kinds.get(kind)
        if k is None:
            k = self._kinds[kind] = _Kind(t_s)
        elif t_s < k.hi - self.window_s:
            self.restarts += 1
            k.restart(t_s)
        d = k.times
        d.append(t_s)
        k.count += 1
        k.last = t_s
        if t_s < k.lo:
            k.lo = t_s
        if t_s > k.hi:
            k.hi = t_s
        lo = k.hi - self.window_s
        while d[0] <= lo:  # (t_s itself is > lo)
            d.popleft()

    def note_many(self, kind: str, times: Sequence[float]) -> None:
        """``note(kind, t)`` for each t of ``times`` in turn, at once: the same counts, runs,
        and :meth:`rates`. Only the window's deque may hold a few more old samples, which
        ``rates`` does not count."""
        if not times:
            return
        w = self.window_s
        k = self._kinds.get(kind)
        lo_t, hi_t = min(times), max(times)
        ref = hi_t if k is None or hi_t > k.hi else k.hi
        if lo_t < ref - w:  # a batch longer than the window, or the clock goes back in it
            a = np.asarray(times, dtype=float)
            run_max = np.maximum.accumulate(a)
            if k is not None:
                run_max = np.maximum(run_max, k.hi)
            if bool((a < run_max - w).any()):
                for t in times:  # the kind's clock goes back by more than the window: one by one
                    self.note(kind, t)
                return
        if k is None:
            k = self._kinds[kind] = _Kind(times[0])
        d = k.times
        d.extend(times)
        k.count += len(times)
        k.last = times[-1]
        if lo_t < k.lo:
            k.lo = lo_t
        if hi_t > k.hi:
            k.hi = hi_t
        lo = k.hi - w
        while d and d[0] <= lo:
            d.popleft()

    def count(self, kind: str) -> int:
        k = self._kinds.get(kind)
        return k.count if k is not None else 0

    def rates(self, now_s: float | None = None) -> dict[str, dict[str, float | int | None]]:
        """``{kind: {"count", "mean_hz", "window_hz"}}``; ``now_s`` defaults to the latest note."""
        out: dict[str, dict[str, float | int | None]] = {}
        if not self._kinds:
            return out
        now = max(k.hi for k in self._kinds.values()) if now_s is None else now_s
        start = min(k.lo for k in self._kinds.values())
        span = min(self.window_s, now - start)
        lo = now - self.window_s
        for kind, k in sorted(self._kinds.items()):
            n = k.count
            dt = k.closed_span + (k.last - k.first)
            in_window = sum(1 for t in k.times if t > lo)
            out[kind] = {
                "count": n,
                "mean_hz": (n - 1) / dt if n >= 2 and dt >= MIN_RATE_SPAN_S else None,
                "window_hz": in_window / span if span > 0 else None,
            }
        return out
