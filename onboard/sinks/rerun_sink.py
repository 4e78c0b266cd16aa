"""rerun sink (rerun-sdk 0.41): an ``.rrd`` file, a spawned viewer, a viewer to connect to,
or a gRPC server a viewer connects to. ``rerun`` is imported only when a sink is created.

Entities, on the timeline ``time`` (a duration, seconds since the first sample):

====================================  ==========================================  ==========
entity                                 content                                    rows
====================================  ==========================================  ==========
``wind/n``, ``wind/e``, ``wind/d``     mean wind, NED (m/s)                        valid rows
``wind/{c}_plus2sigma``,               mean ± 2·sqrt(var) (m/s)                    valid rows
``wind/{c}_minus2sigma``
``validity``                           1.0 valid / 0.0 invalid                     every row
``validity/reason``                    TextLog when the reason changes             changes
``track/position``                     Points3D, vehicle NED position (m)          rows with a
                                                                                  position
``track/wind``                         Arrows3D at the position, wind × scale     valid rows
                                                                                  with a position,
                                                                                  ≥ arrow_period_s
                                                                                  apart
====================================  ==========================================  ==========

The 3D view shows the whole track (visible time range from −∞ to the cursor) in NED
(``ViewCoordinates.FRD`` on ``track``: x north/forward, y east/right, z down).

Blueprint: three time-series views (N, E, D, each mean with ±2σ lines), the 3D track with
wind arrows, and the validity view.

Any server we start binds 127.0.0.1: ``serve`` uses ``GrpcServerSink(bind_ip="127.0.0.1")``
(rerun's default is 0.0.0.0) and ``spawn`` starts the viewer itself with ``--bind 127.0.0.1``
(``rr.spawn`` cannot pass it). ``connect`` first checks that something listens on the
viewer's port, because ``connect_grpc`` with no viewer raises nothing and then delays exit by
about 10 s.

``rerun.dataframe`` is gone in 0.41; :func:`read_rrd_entity_counts` reads a file back with
``rerun.chunk.RrdReader``.
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

from onboard.errors import ConfigError, ConnectionError_, missing_dependency
from onboard.rows import EstimateRow

if TYPE_CHECKING:  # (rerun is imported only when a sink is created)
    import rerun.blueprint as rrb

APPLICATION_ID = "windgpc"
DEFAULT_VIEWER_PORT = 9876
_COMPONENTS = ("n", "e", "d")
_COLORS = {"n": (31, 119, 180), "e": (44, 160, 44), "d": (214, 39, 40)}
_WIND_SERIES = tuple(f"wind/{c}{s}" for c in _COMPONENTS for s in ("", "_plus2sigma", "_minus2sigma"))


def _import_rerun() -> ModuleType:
    try:
        import rerun as rr
    except ImportError:
        raise missing_dependency("rerun-sdk", "rerun", "the rerun sink") from None
    return rr


def make_blueprint() -> rrb.Blueprint:
    """N/E/D time series with ±2σ, the 3D track with wind arrows, validity."""
    import rerun.blueprint as rrb

    series = [
        rrb.TimeSeriesView(
            origin="wind",
            contents=[f"wind/{c}", f"wind/{c}_plus2sigma", f"wind/{c}_minus2sigma"],
            name=f"wind {c.upper()} (m/s) ± 2σ",
        )
        for c in _COMPONENTS
    ]
    whole_track = rrb.VisibleTimeRange(
        "time",
        start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*series),
            rrb.Vertical(
                rrb.Spatial3DView(origin="track", name="track (NED) and wind",
                                  time_ranges=whole_track),
                rrb.TimeSeriesView(origin="validity", name="validity (1 = valid)"),
                row_shares=[3, 1],
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def _wait_listening(host: str, port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.1)


class RerunSink:
    """Logs rows to a rerun RecordingStream. Create with one of the class methods."""

    def __init__(self, rec: Any, *, arrow_scale_m_per_mps: float = 5.0,
                 arrow_period_s: float = 2.0, description: str = "") -> None:
        self._rr = _import_rerun()
        self._rec = rec
        self._arrow_scale = float(arrow_scale_m_per_mps)
        self._arrow_period_s = float(arrow_period_s)
        self._last_arrow_t = -math.inf
        self._last_reason = ""
        self._series_drawn = False  # a wind value logged since the last Clear
        self.uri = ""
        self._closed = False
        self.description = description
        self.rows_written = 0
        self._log_static()

    # -- constructors ------------------------------------------------------------------------
    @classmethod
    def to_file(cls, path: str | os.PathLike[str], **kw: Any) -> RerunSink:
        """Write an ``.rrd`` file (with the blueprint)."""
        rr = _import_rerun()
        p = Path(path)
        if not p.parent.is_dir():
            raise ConfigError(f"cannot write rerun file {p}: directory does not exist")
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.save(str(p), default_blueprint=make_blueprint())
        return cls(rec, description=f"rerun file {p}", **kw)

    @classmethod
    def connect(cls, url: str | None = None, *, check_timeout_s: float = 1.0,
                **kw: Any) -> RerunSink:
        """Stream to a running viewer (default ``rerun+http://127.0.0.1:9876/proxy``)."""
        rr = _import_rerun()
        url = url or f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_PORT}/proxy"
        parsed = urlparse(url)
        host, port = parsed.hostname or "127.0.0.1", parsed.port or DEFAULT_VIEWER_PORT
        if not _wait_listening(host, port, check_timeout_s):
            raise ConnectionError_(f"no rerun viewer listening at {host}:{port} ({url})")
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.connect_grpc(url, default_blueprint=make_blueprint())
        return cls(rec, description=f"rerun viewer {url}", **kw)

    @classmethod
    def spawn(cls, port: int = DEFAULT_VIEWER_PORT, *, start_timeout_s: float = 10.0,
              **kw: Any) -> RerunSink:
        """Start a viewer bound to 127.0.0.1:port (unless one listens there) and connect."""
        if not _wait_listening("127.0.0.1", port, 0.0):
            exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which(
                "rerun"
            )
            if exe is None:
                raise ConfigError("cannot spawn a rerun viewer: no 'rerun' executable found")
            subprocess.Popen(
                [exe, "--bind", "127.0.0.1", "--port", str(port)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, start_new_session=True,
            )
        return cls.connect(f"rerun+http://127.0.0.1:{port}/proxy",
                           check_timeout_s=start_timeout_s, **kw)

    @classmethod
    def serve(cls, port: int = DEFAULT_VIEWER_PORT, **kw: Any) -> RerunSink:
        """Host a gRPC server on 127.0.0.1:port that viewers connect to (``rerun URI``)."""
        rr = _import_rerun()
        rec = rr.RecordingStream(APPLICATION_ID)
        server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=port)
        rec.set_sinks(server, default_blueprint=make_blueprint())
        sink = cls(rec, description=f"rerun server {server.uri}", **kw)
        sink.uri = server.uri
        return sink

    # -- logging -------------------------------------------------------------------------------
    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("track", rr.ViewCoordinates.FRD, static=True)
        sign = {"plus": "+", "minus": "−"}
        for c in _COMPONENTS:
            color = _COLORS[c]
            faint = (*color, 110)
            rec.log(f"wind/{c}", rr.SeriesLines(colors=[color], names=[f"w_{c}"],
                                                widths=[2.0]), static=True)
            for side in ("plus", "minus"):
                rec.log(f"wind/{c}_{side}2sigma",
                        rr.SeriesLines(colors=[faint], names=[f"w_{c} {sign[side]}2σ"],
                                       widths=[1.0]), static=True)
        rec.log("validity", rr.SeriesLines(colors=[(120, 120, 120)], names=["valid"]),
                static=True)

    def write(self, row: EstimateRow) -> None:
        if self._closed:
            raise ValueError("RerunSink is closed")
        rr, rec = self._rr, self._rec
        rec.set_time("time", duration=row.time_s)
        rec.log("validity", rr.Scalars(1.0 if row.valid else 0.0))
        reason = "" if row.valid else row.reason
        if reason != self._last_reason:  # log transitions only
            if reason:
                rec.log("validity/reason", rr.TextLog(reason, level="WARN"))
            else:
                rec.log("validity/reason", rr.TextLog("valid", level="INFO"))
            self._last_reason = reason
        if row.valid:
            for k, c in enumerate(_COMPONENTS):
                mean = float(row.wind_ned_mps[k])
                two_sigma = 2.0 * math.sqrt(max(float(row.var_ned_m2ps2[k]), 0.0))
                rec.log(f"wind/{c}", rr.Scalars(mean))
                rec.log(f"wind/{c}_plus2sigma", rr.Scalars(mean + two_sigma))
                rec.log(f"wind/{c}_minus2sigma", rr.Scalars(mean - two_sigma))
            self._series_drawn = True
        elif self._series_drawn:
            # The first invalid row after valid ones: a Clear of each wind series (rerun draws
            # a cleared stretch of a time series as a gap; the static styles stay), so an
            # invalid stretch (a turn, an outage) is not drawn as a straight line of estimates.
            clear = rr.Clear(recursive=False)
            for path in _WIND_SERIES:
                rec.log(path, clear)
            self._series_drawn = False
        if row.position_ned_m is not None:
            pos = [float(v) for v in row.position_ned_m]
            rec.log("track/position", rr.Points3D([pos], radii=[0.5]))
            if row.valid and row.time_s - self._last_arrow_t >= self._arrow_period_s:
                vec = [float(v) * self._arrow_scale for v in row.wind_ned_mps]
                rec.log("track/wind", rr.Arrows3D(origins=[pos], vectors=[vec]))
                self._last_arrow_t = row.time_s
        self.rows_written += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._rec.flush()
        self._rec.disconnect()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_rrd_entity_counts(path: str | os.PathLike[str]) -> dict[str, int]:
    """Rows per entity path (no leading ``/``) of the first recording in an ``.rrd`` file.

    Counts temporal data rows only (static rows such as styles and view coordinates, rerun's
    ``__properties``, and the ``Clear`` rows that break the wind series at invalid stretches
    are left out). Uses ``rerun.chunk.RrdReader`` (``rerun.dataframe`` is
    gone in 0.41).
    """
    _import_rerun()
    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"rerun file {p} not found")
    counts: dict[str, int] = {}
    for chunk in RrdReader(p).stream():
        if chunk.is_static:
            continue
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):
            continue
        n = chunk.num_rows
        rb = chunk.to_record_batch()
        if "Clear:is_recursive" in rb.schema.names:
            n -= len(rb) - rb.column("Clear:is_recursive").null_count
        if n:
            counts[entity] = counts.get(entity, 0) + n
    return counts
