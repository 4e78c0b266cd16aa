"""Per-stream health on the autopilot's clock: the rate a stream delivers, and link faults.

Issue #7 item 2. The estimator's stale limit (``onboard.estimator``) catches a stream that
stops; it follows a stream's measured period so that logs whose telemetry runs at 2.5-4 Hz
still give estimates. That leaves two faults it cannot see, both judged here over a sliding
window of the autopilot's time:

- **slow**: a stream delivers fewer than ``min_rate_fraction`` of the samples its *expected*
  rate gives in the window. Expected is the rate the runtime requested on a live link
  (SET_MESSAGE_INTERVAL: the user's declared need), else the stream's own *established* rate:
  an EMA of its windowed rate with time constant ``baseline_tau_s``, so that a throttled or
  decimated link (seconds) is flagged while a permanent change of the telemetry rate (a
  minute) is adopted. The window is ``max(rate_window_s, window_periods / expected)``: a
  2.5 Hz log stream is judged on 4 samples, a 50 Hz one on 0.5 s.
- **link fault**: more than ``max_link_fault_fraction`` of a stream's samples in the window
  were duplicates or arrived after a newer one (the estimator drops both: a reordered sample
  is a lost sample, and a link that duplicates or reorders is not delivering what was sent).
  Set it to 1 for a deliberately redundant link (two radios forwarding every packet).

A stream is only judged after it has been seen for one full window. A slow stream is cleared
when it is back above ``clear_rate_fraction`` (hysteresis: a stream whose count sits at the
limit does not flicker between valid and invalid), by default ``(1 + min_rate_fraction) / 2``
(0.75 for the default 0.5; always above the limit, so the band never inverts: issue #17
item 8), about 0.75 of a window after its rate is restored (0.4 s at 50 Hz, 0.6 s at 10 Hz).
The window deques are capped (``maxlen``, :data:`MAX_WINDOW_SAMPLES`): memory stays bounded
whatever the clock does (issue #17 item 7).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

#: Most samples a stream's window holds: 60 s (the largest ``rate_window_s``) at 1 kHz.
MAX_WINDOW_SAMPLES = 65_536


@dataclass(frozen=True)
class HealthConfig:
    """``clear_rate_fraction`` NaN (the default): ``(1 + min_rate_fraction) / 2``, halfway
    between the slow limit and the full rate (issue #17 item 8: a fixed 0.75 inverted the
    hysteresis for a limit above it). The default limit 0.5 clears at 0.75, as before."""

    rate_window_s: float = 0.5
    window_periods: float = 8.0
    min_rate_fraction: float = 0.5
    clear_rate_fraction: float = math.nan  # hysteresis: a slow stream is cleared at this fraction
    baseline_tau_s: float = 30.0
    max_link_fault_fraction: float = 0.1

    def __post_init__(self) -> None:
        f = self.min_rate_fraction
        if not 0.0 < f < 1.0:
            raise ValueError(f"min_rate_fraction must be in (0, 1), got {f}")
        if math.isnan(self.clear_rate_fraction):
            object.__setattr__(self, "clear_rate_fraction", (1.0 + f) / 2.0)
        elif not f <= self.clear_rate_fraction <= 1.0:
            raise ValueError(f"clear_rate_fraction must be in [min_rate_fraction, 1], "
                             f"got {self.clear_rate_fraction}")


class StreamHealth:
    """The samples of one stream in the current window, its established rate and its drops."""

    __slots__ = ("baseline_hz", "cfg", "dropped", "expected_hz", "slow", "t_first", "times", "w")

    def __init__(self, cfg: HealthConfig, expected_hz: float | None = None) -> None:
        self.cfg = cfg
        self.expected_hz = expected_hz if expected_hz and expected_hz > 0 else None
        self.times: deque[float] = deque(maxlen=MAX_WINDOW_SAMPLES)  # accepted samples (autopilot s)
        # duplicates / reordered, at the stream's newest time
        self.dropped: deque[float] = deque(maxlen=MAX_WINDOW_SAMPLES)
        self.baseline_hz: float | None = None
        self.t_first: float | None = None
        self.slow = False  # flagged slow: cleared only at clear_rate_fraction (no flicker)
        self.w = self.window_s()  # the window (s): changes only with the established rate

    def restart(self) -> None:
        """The autopilot's clock restarted (reboot): forget the window, keep the rates."""
        self.times.clear()
        self.dropped.clear()
        self.t_first = None
        self.slow = False

    def window_s(self) -> float:
        ref = self.expected_hz or self.baseline_hz
        w = self.cfg.rate_window_s
        return max(w, self.cfg.window_periods / ref) if ref else w

    def accepted(self, t: float, dt: float | None) -> None:
        """A sample at time t (s), dt after the previous one (None for the first)."""
        if self.t_first is None:
            self.t_first = t
        times = self.times
        times.append(t)
        w = self.w
        t_min = t - w
        while times[0] <= t_min:  # (_trim, in line: t itself is never trimmed)
            times.popleft()
        if self.dropped:
            _trim(self.dropped, t_min)
        if t - self.t_first >= w:
            rate = len(times) / w
            base = self.baseline_hz
            if base is None:
                self.baseline_hz = base = rate
            elif dt is not None:
                cfg = self.cfg
                self.baseline_hz = base = base + min(1.0, dt / cfg.baseline_tau_s) * (rate - base)
            if self.expected_hz is None:  # window_s(), in line
                cfg = self.cfg
                w = cfg.rate_window_s
                self.w = max(w, cfg.window_periods / base) if base else w

    def accepted_many(self, ts: Sequence[float], t_prev: float | None) -> None:
        """:meth:`accepted` of each sample of ts in turn (dt from the one before; t_prev: the
        stream's newest sample before them, None for none), in one call (a replay's bulk)."""
        # accepted's body, in line (the same operations in the same order)
        times, dropped, cfg = self.times, self.dropped, self.cfg
        fixed_w = self.expected_hz is not None
        rate_w, periods, tau = cfg.rate_window_s, cfg.window_periods, cfg.baseline_tau_s
        w, base, t_first = self.w, self.baseline_hz, self.t_first
        for t in ts:
            if t_first is None:
                t_first = t
            times.append(t)
            t_min = t - w
            while times[0] <= t_min:
                times.popleft()
            if dropped:
                _trim(dropped, t_min)
            if t - t_first >= w:
                rate = len(times) / w
                if base is None:
                    base = rate
                elif t_prev is not None:
                    f = (t - t_prev) / tau
                    base = base + (f if f < 1.0 else 1.0) * (rate - base)  # min(1, f)
                if not fixed_w:
                    f = periods / base if base else rate_w
                    w = f if f > rate_w else rate_w  # max(rate_w, f)
            t_prev = t
        self.w, self.baseline_hz, self.t_first = w, base, t_first

    def dropped_at(self, t_newest: float) -> None:
        """A duplicate or reordered sample arrived while the newest was at t_newest (s)."""
        self.dropped.append(t_newest)

    def problem(self, name: str, t: float) -> str | None:
        """Why the stream cannot be trusted at step time t (s), or None."""
        return first_problem(((name, self),), t)

    def as_dict(self) -> dict[str, float | None]:
        return {"expected_hz": self.expected_hz, "established_hz": self.baseline_hz}


def first_problem(judged: Sequence[tuple[str, StreamHealth]], t: float) -> str | None:
    """The first problem of the streams ``judged`` ((name, health) pairs) at step time t (s):
    :meth:`StreamHealth.problem` of each in turn, in one call (the estimator's every step).
    Every stream is judged (its hysteresis needs each verdict); the reasons after the first
    are not written out."""
    first = None
    for name, h in judged:
        t_first = h.t_first
        if t_first is None:
            continue
        w = h.w
        times = h.times
        t_min = t - w
        while times and times[0] <= t_min:  # later steps are later: never needed again
            times.popleft()
        if t - t_first < w:
            continue
        n = len(times)
        n_bad = 0
        if h.dropped:
            _trim(h.dropped, t_min)
            n_bad = len(h.dropped)
        cfg = h.cfg
        if n_bad and n_bad > cfg.max_link_fault_fraction * (n + n_bad):
            if first is None:
                first = f"link: {name} {100.0 * n_bad / (n + n_bad):.0f} % of samples duplicated or reordered"
            continue
        expected = h.expected_hz or h.baseline_hz
        if expected is None:
            continue
        rate = n / w
        limit = cfg.clear_rate_fraction if h.slow else cfg.min_rate_fraction
        h.slow = slow = rate < limit * expected
        if slow and first is None:
            what = "requested" if h.expected_hz is not None else "established"
            first = f"rate: {name} {rate:.1f} Hz, {what} {expected:.1f} Hz"
    return first


def _trim(q: deque[float], t_min: float) -> None:
    while q and q[0] <= t_min:
        q.popleft()
