"""rerun sink (rerun-sdk >= 0.41; 0.47 here): an ``.rrd`` file, a spawned viewer, a viewer to
connect to, or a gRPC server a viewer connects to. ``rerun`` is imported only when a sink is
created.

Entities, on the timeline ``time`` (a duration, seconds since the first sample):

======================================  =========================================  ===========
entity                                  content                                    rows
======================================  =========================================  ===========
``wind/n``, ``wind/e``, ``wind/d``      mean wind, NED (m/s)                       valid rows
``wind/{c}_total_plus2sigma``,          mean ± 2·sqrt(var_total): the band of the  valid rows
``wind/{c}_total_minus2sigma``          *total* error covariance (noise-driven +   with a total
                                        parametric, issue #14), the error bar      covariance
``wind/{c}_plus2sigma``,                mean ± 2·sqrt(var): the *parametric* band  valid rows
``wind/{c}_minus2sigma``                (parameter uncertainty only, gPC)
``turbulence/sigma_horiz``,             the turbulence estimate as a 1-σ (m/s):    rows with a
``turbulence/sigma_vert``               sqrt(turb_var_horiz), sqrt(turb_var_vert)  turbulence
                                                                                   estimate
``consistency/nis_{group}``,            the windowed mean NIS per group and the    rows with a
``consistency/ratio``                   verdict's ratio (issue #18; > 1 mismatch)  filter step
``validity``                            1.0 valid / 0.0 invalid                    every row
``validity/reason``                     TextLog when the reason changes            changes
``track/position``                      Points3D, vehicle NED position (m)         rows with a
                                                                                   position
``track/wind``                          Arrows3D at the position, wind × scale     valid rows
                                                                                   with a
                                                                                   position,
                                                                                   ≥ arrow_period_s
                                                                                   apart
======================================  =========================================  ===========

The wind series are drawn for valid rows only (an invalid "converging: sigma_h …" row is not
drawn: it is not a promise); the first invalid row after valid ones logs a ``Clear`` of each
wind series drawn since the last one, so rerun breaks the lines there.

The 3D view shows the whole track (visible time range from −∞ to the cursor) in NED
(``ViewCoordinates.FRD`` on ``track``: x north/forward, y east/right, z down).

Blueprint: three time-series views (N, E, D, each mean with the total and the parametric
±2σ lines), the 3D track with wind arrows, the turbulence σ and the validity view.

Cost: rows are buffered and sent as columns (``RecordingStream.send_columns``, one call per
entity) every ``batch_rows`` rows or once ``flush_period_s`` of wall clock has passed since
the last send (checked at each row; ``close`` sends the rest). Measured with rerun 0.47 on
5 000 rows into a file: one ``rr.log`` per entity and row cost 827 µs per row for the eleven
entities before issue #14 (about 45 µs a call); batched, the 21 entities cost 25 µs per row
in batches of 256 (a replay) and 370 µs per row in batches of 10 (a live link at 50 Hz,
flushed every 0.2 s: a send costs ~0.2 ms whatever its length). A live viewer sees the
rows at most ``flush_period_s`` late while rows arrive.

Any server we start binds 127.0.0.1: ``serve`` uses ``GrpcServerSink(bind_ip="127.0.0.1")``
(rerun's default is 0.0.0.0) and ``spawn`` starts the viewer itself with ``--bind 127.0.0.1``
(``rr.spawn`` cannot pass it). ``connect`` first checks that something listens on the
viewer's port, because ``connect_grpc`` with no viewer raises nothing and then delays exit by
about 10 s.

``rerun.dataframe`` is gone since 0.41; :func:`read_rrd_entity_counts` reads a file back with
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
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import numpy as np

from onboard.consistency import GROUP_NAMES
from onboard.errors import ConfigError, ConnectionError_, missing_dependency
from onboard.rows import EstimateRow

if TYPE_CHECKING:  # (rerun is imported only when a sink is created)
    import rerun.blueprint as rrb

APPLICATION_ID = "windgpc"
DEFAULT_VIEWER_PORT = 9876
_COMPONENTS = ("n", "e", "d")
_COLORS = {"n": (31, 119, 180), "e": (44, 160, 44), "d": (214, 39, 40)}
_PARAMETRIC_BAND = ("_plus2sigma", "_minus2sigma")
_TOTAL_BAND = ("_total_plus2sigma", "_total_minus2sigma")
_WIND_SERIES = tuple(f"wind/{c}{s}" for c in _COMPONENTS for s in ("", *_PARAMETRIC_BAND))
_TOTAL_SERIES = tuple(f"wind/{c}{s}" for c in _COMPONENTS for s in _TOTAL_BAND)
_TURBULENCE = ("turbulence/sigma_horiz", "turbulence/sigma_vert")
_NIS = tuple(f"consistency/nis_{g}" for g in GROUP_NAMES)
_RATIO = "consistency/ratio"


def _import_rerun() -> ModuleType:
    try:
        import rerun as rr
    except ImportError:
        raise missing_dependency("rerun-sdk", "rerun", "the rerun sink") from None
    return rr


def make_blueprint() -> rrb.Blueprint:
    """N/E/D time series with the total and parametric ±2σ, the 3D track with wind arrows,
    the turbulence σ, validity."""
    import rerun.blueprint as rrb

    series = [
        rrb.TimeSeriesView(
            origin="wind",
            contents=[f"wind/{c}", *(f"wind/{c}{s}" for s in (*_TOTAL_BAND, *_PARAMETRIC_BAND))],
            name=f"wind {c.upper()} (m/s) ± 2σ total, parametric",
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
                rrb.TimeSeriesView(origin="turbulence", name="turbulence σ (m/s)"),
                rrb.TimeSeriesView(origin="consistency", name="model consistency: windowed NIS, ratio"),
                rrb.TimeSeriesView(origin="validity", name="validity (1 = valid)"),
                row_shares=[3, 1, 1, 1],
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
    """Logs rows to a rerun RecordingStream, in batches (module docstring: Cost). Create with
    one of the class methods. ``batch_rows`` and ``flush_period_s`` (wall clock, ``clock``)
    say when the buffered rows are sent."""

    def __init__(self, rec: Any, *, arrow_scale_m_per_mps: float = 5.0,
                 arrow_period_s: float = 2.0, description: str = "", batch_rows: int = 256,
                 flush_period_s: float = 0.2,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        if batch_rows < 1 or not flush_period_s >= 0.0:
            raise ConfigError(f"bad rerun batching: batch_rows {batch_rows} (>= 1), "
                              f"flush_period_s {flush_period_s} (>= 0)")
        self._rr = _import_rerun()
        self._rec = rec
        self._arrow_scale = float(arrow_scale_m_per_mps)
        self._arrow_period_s = float(arrow_period_s)
        self._batch_rows = int(batch_rows)
        self._flush_period_s = float(flush_period_s)
        self._clock = clock
        self._last_send = clock()
        self._last_arrow_t = -math.inf
        self._last_reason = ""
        self._series_drawn = False  # a wind value logged since the last Clear
        self._total_drawn = False  # a total-band value logged since the last Clear
        # The buffer: entity -> (times, values) of scalars; entity -> times of Clears; the
        # reason transitions, the positions and the arrows.
        self._scalars: dict[str, tuple[list[float], list[float]]] = {
            p: ([], []) for p in ("validity", *_WIND_SERIES, *_TOTAL_SERIES, *_TURBULENCE, *_NIS, _RATIO)}
        self._clears: dict[str, list[float]] = {p: [] for p in (*_WIND_SERIES, *_TOTAL_SERIES)}
        self._texts: tuple[list[float], list[str], list[str]] = ([], [], [])
        self._positions: tuple[list[float], list[list[float]]] = ([], [])
        self._arrows: tuple[list[float], list[list[float]], list[list[float]]] = ([], [], [])
        self._buffered = 0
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
        # rerun-sdk 0.47 renamed GrpcServerSink to RelayServerSink (the old name is a deprecated
        # alias); the extra allows >= 0.41, which has only the old one
        server_sink = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
        server = server_sink(bind_ip="127.0.0.1", port=port)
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
            rec.log(f"wind/{c}", rr.SeriesLines(colors=[color], names=[f"w_{c}"],
                                                widths=[2.0]), static=True)
            for side in ("plus", "minus"):
                rec.log(f"wind/{c}_total_{side}2sigma",
                        rr.SeriesLines(colors=[(*color, 170)], widths=[1.5],
                                       names=[f"w_{c} {sign[side]}2σ total"]), static=True)
                rec.log(f"wind/{c}_{side}2sigma",
                        rr.SeriesLines(colors=[(*color, 90)], widths=[1.0],
                                       names=[f"w_{c} {sign[side]}2σ parametric"]), static=True)
        for path, name, color in ((_TURBULENCE[0], "σ_u = σ_v (horizontal)", (148, 103, 189)),
                                  (_TURBULENCE[1], "σ_w (vertical)", (140, 86, 75))):
            rec.log(path, rr.SeriesLines(colors=[color], names=[name]), static=True)
        for path, g, color in zip(_NIS, GROUP_NAMES, ((31, 119, 180), (44, 160, 44), (214, 39, 40),
                                                       (255, 127, 14)), strict=True):  # fmt: skip
            rec.log(path, rr.SeriesLines(colors=[color], names=[f"NIS {g}"]), static=True)
        rec.log(_RATIO, rr.SeriesLines(colors=[(0, 0, 0)], names=["ratio (> 1: mismatch)"], widths=[2.0]),
                static=True)
        rec.log("validity", rr.SeriesLines(colors=[(120, 120, 120)], names=["valid"]),
                static=True)

    def write(self, row: EstimateRow) -> None:
        """Buffer the row's values (the module table); send the buffer when it is due."""
        if self._closed:
            raise ValueError("RerunSink is closed")
        t = row.time_s
        sc = self._scalars
        v_t, v_x = sc["validity"]
        v_t.append(t)
        v_x.append(1.0 if row.valid else 0.0)
        reason = "" if row.valid else row.reason
        if reason != self._last_reason:  # log transitions only
            self._texts[0].append(t)
            self._texts[1].append(reason or "valid")
            self._texts[2].append("WARN" if reason else "INFO")
            self._last_reason = reason
        if row.valid:
            wind = row.wind_ned_mps.tolist()
            var = row.var_ned_m2ps2.tolist()
            total = row.cov_total_ned
            var_total = None if total is None else total.diagonal().tolist()
            for k, c in enumerate(_COMPONENTS):
                mean = wind[k]
                two_sigma = 2.0 * math.sqrt(max(var[k], 0.0))  # (a NaN variance stays NaN)
                for suffix, value in (("", mean), ("_plus2sigma", mean + two_sigma),
                                      ("_minus2sigma", mean - two_sigma)):
                    ts, xs = sc[f"wind/{c}{suffix}"]
                    ts.append(t)
                    xs.append(value)
                if var_total is not None:
                    two_total = 2.0 * math.sqrt(max(var_total[k], 0.0))
                    for suffix, value in (("_total_plus2sigma", mean + two_total),
                                          ("_total_minus2sigma", mean - two_total)):
                        ts, xs = sc[f"wind/{c}{suffix}"]
                        ts.append(t)
                        xs.append(value)
            self._series_drawn = True
            self._total_drawn = self._total_drawn or var_total is not None
        elif self._series_drawn:
            # The first invalid row after valid ones: a Clear of each wind series (rerun draws
            # a cleared stretch of a time series as a gap; the static styles stay), so an
            # invalid stretch (a turn, an outage) is not drawn as a straight line of estimates.
            for path in _WIND_SERIES + (_TOTAL_SERIES if self._total_drawn else ()):
                self._clears[path].append(t)
            self._series_drawn = self._total_drawn = False
        for path, var_turb in zip(_TURBULENCE, (row.turb_var_horiz_m2ps2, row.turb_var_vert_m2ps2)):
            if var_turb is not None and var_turb >= 0.0:  # (False for NaN)
                ts, xs = sc[path]
                ts.append(t)
                xs.append(math.sqrt(var_turb))
        con = row.consistency
        if con is not None:
            for path, x in zip(_NIS, con.nis, strict=True):
                if x is not None:
                    ts, xs = sc[path]
                    ts.append(t)
                    xs.append(x)
            if con.ratio is not None:
                ts, xs = sc[_RATIO]
                ts.append(t)
                xs.append(con.ratio)
        if row.position_ned_m is not None:
            pos = row.position_ned_m.tolist()
            self._positions[0].append(t)
            self._positions[1].append(pos)
            if row.valid and t - self._last_arrow_t >= self._arrow_period_s:
                self._arrows[0].append(t)
                self._arrows[1].append(pos)
                self._arrows[2].append([w * self._arrow_scale for w in row.wind_ned_mps.tolist()])
                self._last_arrow_t = t
        self.rows_written += 1
        self._buffered += 1
        if self._buffered >= self._batch_rows or self._clock() - self._last_send >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Send the buffered rows (one ``send_columns`` per entity with data) and empty it."""
        rr, rec = self._rr, self._rec

        def send(path: str, times: list[float], columns: Any) -> None:
            rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=np.array(times))],
                             columns=columns)  # (an array: converted at once, a list per element)

        for path, (ts, xs) in self._scalars.items():
            if ts:
                send(path, ts, rr.Scalars.columns(scalars=np.array(xs)))
                ts.clear()
                xs.clear()
        for path, ts in self._clears.items():
            if ts:
                send(path, ts, rr.Clear.columns(is_recursive=[False] * len(ts)))
                ts.clear()
        tt, text, level = self._texts
        if tt:
            send("validity/reason", tt, rr.TextLog.columns(text=text, level=level))
        tp, pos = self._positions
        if tp:
            send("track/position", tp, rr.Points3D.columns(positions=pos, radii=[0.5] * len(tp)))
        ta, origins, vectors = self._arrows
        if ta:
            send("track/wind", ta, rr.Arrows3D.columns(origins=origins, vectors=vectors))
        for buf in (*self._texts, *self._positions, *self._arrows):
            buf.clear()
        self._buffered = 0
        self._last_send = self._clock()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
        finally:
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
