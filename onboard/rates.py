"""Message rates per kind (MAVLink message or ULog topic), over a sliding window and over the
whole run: what a live link measures as records arrive and what a replay meters on the log's
clock (the pipeline's summary ``rates_hz``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence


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
