"""The flight through onboard's front end, and onboard's filter step on one segment.

`replay` runs onboard.estimator.Estimator (stream alignment, segments, trim referencing, the
filter step) over a flight's records and, on request, captures every perturbation (du, dy) it
feeds the filter through the estimator's public observer (FilterStepInput), one SegmentData per
valid straight segment. The study works on the longest (`longest_segment`: the paper's
"results data segment", Fig. 4), where the perturbations are in one track frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.gain_file import GainFile
from onboard.records import Received
from study.errors import FlightError

if TYPE_CHECKING:
    from onboard.estimator import FilterStepInput


@dataclass(frozen=True)
class SegmentData:
    """The perturbations onboard's front end fed the filter on one straight segment.

    boot_s (n,): autopilot time of each step; du (n, 4), dy (n, 9): filter inputs (track frame);
    R_ned_from_track: the segment's rotation; heading_deg its heading.
    """

    index: int
    boot_s: np.ndarray
    du: np.ndarray
    dy: np.ndarray
    R_ned_from_track: np.ndarray
    heading_deg: float

    @property
    def duration_s(self) -> float:
        return float(self.boot_s[-1] - self.boot_s[0]) if self.boot_s.size else 0.0

    def north_south(self, tol_deg: float = 10.0) -> bool:
        h = self.heading_deg % 180.0
        return min(h, 180.0 - h) <= tol_deg


@dataclass(frozen=True)
class FilterTrace:
    """Every row of one onboard replay: boot_s, valid, wind_ned_mps, var_ned_m2ps2, age_s
    (seconds into the row's valid segment, 0 where invalid), the estimator's summary and
    var_total_ned_m2ps2 (the diagonal of each row's total error covariance, issue #14; NaN
    where a row has none)."""

    boot_s: np.ndarray
    valid: np.ndarray
    wind_ned_mps: np.ndarray
    var_ned_m2ps2: np.ndarray
    age_s: np.ndarray
    summary: dict[str, Any]
    var_total_ned_m2ps2: np.ndarray | None = None


def read_records(path: str) -> list[Received]:
    """Decode a .tlog or .ulg flight log; an unreadable one is a FlightError (one line)."""
    from onboard.errors import OnboardError
    from onboard.sources.tlog import read_tlog

    try:
        if path.lower().endswith(".ulg"):
            from onboard.sources.ulog import read_ulog

            return list(read_ulog(path))
        return list(read_tlog(path))
    except OnboardError as exc:
        raise FlightError(str(exc)) from None


def replay(
    records: Sequence[Received], gain: GainFile, record: bool = False
) -> tuple[FilterTrace, list[SegmentData]]:
    """Run onboard's Estimator (the runtime's front end and filter step) over the records.

    With `record`, the (du, dy) of every filter step are captured (the estimator's public
    observer, onboard.estimator.FilterStepInput) and returned per segment.
    """
    from onboard.config import OnboardConfig, estimator_config
    from onboard.estimator import Estimator
    from sitl.score import segment_age

    steps: list[FilterStepInput] = []
    est = Estimator(gain, estimator_config(OnboardConfig().estimator),
                    observer=steps.append if record else None)  # fmt: skip
    rows = est.feed_many(records)
    n = len(rows)
    boot = np.array([math.nan if r.time_usec is None else r.time_usec * 1e-6 for r in rows]).reshape(n)
    valid = np.array([r.valid for r in rows], dtype=bool)
    wind = np.array([r.wind_ned_mps for r in rows]).reshape(n, 3)
    var = np.array([r.var_ned_m2ps2 for r in rows]).reshape(n, 3)
    var_total = np.array([r.var_total_ned_m2ps2 for r in rows]).reshape(n, 3)
    age, _ = segment_age(boot, valid.astype(float))
    trace = FilterTrace(boot, valid, wind, var, age, est.summary(), var_total)
    return trace, (_segments(steps) if record else [])


def _segments(steps: Sequence[FilterStepInput]) -> list[SegmentData]:
    """Group the recorded filter steps by segment, each at its own autopilot time (a step's row
    may be invalid: "converging", issue #14 item 4)."""
    ids = np.array([s.segment for s in steps])
    sboot = np.array([s.time_usec * 1e-6 for s in steps], dtype=float)
    segs: list[SegmentData] = []
    for sid in np.unique(ids):
        sel = np.flatnonzero(ids == sid)
        first = steps[int(sel[0])]
        segs.append(
            SegmentData(
                int(sid),
                sboot[sel],
                np.array([steps[i].du for i in sel.tolist()], dtype=float),
                np.array([steps[i].dy for i in sel.tolist()], dtype=float),
                first.R_ned_from_track,
                math.degrees(first.psi_s_rad) % 360.0,
            )
        )
    return segs


def longest_segment(segs: Sequence[SegmentData]) -> SegmentData:
    """The study's results segment: the valid straight with the most filter steps."""
    if not segs:
        raise FlightError("the flight has no valid straight segment to study (no valid filter step)")
    return max(segs, key=lambda s: s.boot_s.size)


def run_on_segment(gain: GainFile, seg: SegmentData) -> tuple[np.ndarray, np.ndarray]:
    """onboard's filter step from rest over one segment: (mean wind NED (n, 3), track-frame
    variance (n, 3)) as the filter reports them (Eq. 30-31)."""
    from onboard.filter import WindFilter

    f = WindFilter(gain)
    mean = np.empty((seg.boot_s.size, 3))
    var = np.empty((seg.boot_s.size, 3))
    for k in range(seg.boot_s.size):
        e = f.step(seg.du[k], seg.dy[k])
        mean[k] = seg.R_ned_from_track @ e.wind_track_mps
        var[k] = np.diag(e.cov_track_m2ps2)
    return mean, var
