"""Where a log holds excitation: maneuver windows found from the inputs alone.

A real log has no sidecar saying when the pilot flew a 3-2-1-1, so the windows come from the
inputs u = [dT, da, de, dr]: an input is *active* where it departs from its running median
(over ``baseline_s``) by more than its threshold, max(``k_mad`` x its robust spread, the floor:
1 deg for a surface, 0.04 for the throttle, well above what the autopilot's own loops move in
light turbulence, well below the documented maneuvers' +-3 deg / +-0.1,
docs/identification-flight.md). Active stretches closer than ``merge_s`` join; one of at least
``min_active_s`` becomes a window from ``lead_s`` before it to ``tail_s`` after it (the free
response), clipped to the log.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter

AXES = ("throttle", "aileron", "elevator", "rudder")  # the columns of FlightLog.inputs
FLOORS = (0.04, np.radians(1.0), np.radians(1.0), np.radians(1.0))


@dataclass(frozen=True)
class ManeuverConfig:
    baseline_s: float = 8.0
    k_mad: float = 6.0
    merge_s: float = 1.0
    min_active_s: float = 0.4
    lead_s: float = 1.0
    tail_s: float = 4.0


@dataclass(frozen=True)
class Window:
    """Samples [k0, k1) of one log, excited on ``axis``; ``peak`` is the largest departure."""

    axis: str
    k0: int
    k1: int
    t_start_s: float
    t_end_s: float
    peak: float


def _stretches(active: NDArray[np.bool_], merge_n: int) -> list[tuple[int, int]]:
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return []
    out = []
    start = prev = int(idx[0])
    for i in idx[1:]:
        i = int(i)
        if i - prev > merge_n:
            out.append((start, prev + 1))
            start = i
        prev = i
    out.append((start, prev + 1))
    return out


def find_windows(
    t_s: NDArray[np.float64], inputs: NDArray[np.float64], cfg: ManeuverConfig = ManeuverConfig()
) -> list[Window]:
    """The maneuver windows of every axis, in time order."""
    dt = float(t_s[1] - t_s[0])
    n = len(t_s)
    size = max(3, int(cfg.baseline_s / dt) | 1)
    out: list[Window] = []
    for j, axis in enumerate(AXES):
        x = inputs[:, j]
        dev = np.abs(x - median_filter(x, size=size, mode="nearest"))
        spread = 1.4826 * float(np.median(dev))
        thr = max(cfg.k_mad * spread, float(FLOORS[j]))
        for a, b in _stretches(dev > thr, int(cfg.merge_s / dt)):
            if (b - a) * dt < cfg.min_active_s:
                continue
            k0 = max(0, a - int(cfg.lead_s / dt))
            k1 = min(n, b + int(cfg.tail_s / dt))
            out.append(Window(axis, k0, k1, float(t_s[k0]), float(t_s[k1 - 1]), float(dev[a:b].max())))
    return sorted(out, key=lambda w: w.k0)


BUSY_RAD = np.radians(1.0)  # an input whose autopilot activity alone has this robust spread is busy


def busy_spread(
    t_s: NDArray[np.float64], x: NDArray[np.float64], cfg: ManeuverConfig = ManeuverConfig()
) -> float:
    """The robust spread (1.4826 MAD) of an input about its running median."""
    dt = float(t_s[1] - t_s[0])
    size = max(3, int(cfg.baseline_s / dt) | 1)
    return 1.4826 * float(np.median(np.abs(x - median_filter(x, size=size, mode="nearest"))))


def segment_windows(t_s: NDArray[np.float64], axis: str, seg_s: float = 8.0) -> list[Window]:
    """The whole log as consecutive ``seg_s`` windows of ``axis``: for inputs so busy with the
    autopilot's own activity (a JSBSim Rascal110 in light turbulence: 2.5 deg RMS of aileron) that
    maneuvers cannot be told apart, and excite the aircraft anyway."""
    dt = float(t_s[1] - t_s[0])
    n = int(seg_s / dt)
    return [
        Window(axis, k, k + n, float(t_s[k]), float(t_s[k + n - 1]), 0.0)
        for k in range(0, len(t_s) - n + 1, n)
    ]


def merge_overlapping(windows: Sequence[Window], axes: Sequence[str]) -> list[Window]:
    """The windows of ``axes``, overlapping ones joined into one (the first one's axis, the
    larger peak): the autopilot's roll response to a rudder 3-2-1-1 is found as an aileron window
    inside the rudder's (26 times on the 20 sitl campaign flights), and the same samples in two
    windows would count their bins twice in a fit and halve their variance."""
    out: list[Window] = []
    for w in sorted((w for w in windows if w.axis in axes), key=lambda w: w.k0):
        if out and w.k0 < out[-1].k1:
            o = out[-1]
            if w.k1 > o.k1:
                o = replace(o, k1=w.k1, t_end_s=w.t_end_s)
            out[-1] = replace(o, peak=max(o.peak, w.peak))
        else:
            out.append(w)
    return out
