"""CSV sink.

Header (exactly), CSV version 2 (issue #14)::

    time_s,valid,wind_n,wind_e,wind_d,var_n,var_e,var_d,reason,var_total_n,var_total_e,var_total_d

The header is the version: its first nine columns are version 1's (unchanged meaning and
order), version 2 appends the last three (:data:`CSV_HEADER_V1`, :func:`csv_version`). A reader
that reads the columns by name (``csv.DictReader``) reads both.

Columns. ``time_s``: seconds since the first sample. ``valid``: 1 or 0. ``wind_*``: mean wind,
NED, m/s. ``var_*``: the *parametric* variance (the spread of the estimate due to the
airframe's parameter uncertainty only, gPC: ``EstimateRow.var_ned_m2ps2``), m²/s².
``reason``: why the row is invalid ("" when valid). ``var_total_*`` (since version 2): the
diagonal of the row's *total* error covariance (noise-driven + parametric:
``EstimateRow.cov_total_ned``), m²/s², the error bar to read the estimate with; ``nan`` when
the row has none.

Numbers are written with ``repr`` precision (shortest text that round-trips the float64), so
replay equality can be checked to 1e-9 and beyond. Invalid rows keep ``valid=0``, the reason,
and ``nan`` in the fields they have no number for (chosen over empty fields: every column
parses as a float); an invalid row that still carries the filter's numbers (a "converging: sigma_h
…" row: the wind and covariances are what the filter says, not a promise) writes them. A
reason with a comma, quote, CR or LF is quoted (``csv.writer``'s minimal quoting), so the
columns after it parse with the csv module. The off-diagonal covariances are not in the CSV
(use the JSON-lines sink).

Each row (a replay: each burst of rows) is one write of whole lines, unbuffered (optional
``fsync``), so a killed process loses at most the row being written and a full disk leaves
the file ending at the last whole row (issue #17 item 6).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TextIO

from onboard.rows import EstimateRow
from onboard.sinks.base import LineOutput, OutputWriteError, fmt_float

#: CSV version 2's header (what :class:`CsvSink` writes).
CSV_HEADER: tuple[str, ...] = (
    "time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d", "reason",
    "var_total_n", "var_total_e", "var_total_d",
)  # fmt: skip
#: CSV version 1's header (before issue #14): the first nine columns of version 2.
CSV_HEADER_V1: tuple[str, ...] = CSV_HEADER[:9]
_VERSIONS = {CSV_HEADER_V1: 1, CSV_HEADER: 2}


def csv_version(header: Sequence[str]) -> int:
    """The CSV version a header's fields name (1: nine columns, 2: twelve); ValueError with a
    one-line message for any other header."""
    version = _VERSIONS.get(tuple(header))
    if version is None:
        raise ValueError(f"not a windgpc estimate CSV header: {','.join(header)[:120]!r}")
    return version


def csv_fields(row: EstimateRow) -> list[str]:
    """The CSV fields of one row, as text, in header order (numbers: :func:`fmt_float`)."""
    w = row.wind_ned_mps.tolist()  # Python floats: repr(float(x)) of each, as fmt_float
    v = row.var_ned_m2ps2.tolist()
    t = row.var_total_ned_m2ps2.tolist()  # NaN when the row has no total covariance
    return [
        fmt_float(row.time_s),
        "1" if row.valid else "0",
        repr(w[0]), repr(w[1]), repr(w[2]),
        repr(v[0]), repr(v[1]), repr(v[2]),
        row.reason,
        repr(t[0]), repr(t[1]), repr(t[2]),
    ]  # fmt: skip


_NAN3 = "nan,nan,nan"
_NAN6 = ",".join(["nan"] * 6)


def csv_line(row: EstimateRow) -> str:
    """``csv.writer``'s line (``lineterminator="\\n"``) of :func:`csv_fields`, formatted directly:
    the reason quoted as the writer's minimal quoting does (a comma, quote, CR or LF in it).
    (The replay's hot path: f-strings of Python floats, no numpy call beyond ``tolist`` and
    the total covariance's ``diagonal`` view.)"""
    r = row.reason
    if r and ("," in r or '"' in r or "\n" in r or "\r" in r):
        r = '"' + r.replace('"', '""') + '"'
    c = row.cov_total_ned
    if c is None:
        total = _NAN3
    else:
        t0, t1, t2 = c.diagonal().tolist()  # (a view: 0.18 µs, the nested tolist 0.33 µs)
        total = f"{t0!r},{t1!r},{t2!r}"
    if row.valid:
        w0, w1, w2 = row.wind_ned_mps.tolist()
        v0, v1, v2 = row.var_ned_m2ps2.tolist()
        return f"{float(row.time_s)!r},1,{w0!r},{w1!r},{w2!r},{v0!r},{v1!r},{v2!r},{r},{total}\n"
    w = row.wind_ned_mps.tolist() + row.var_ned_m2ps2.tolist()
    if all(x != x for x in w):  # NaN everywhere (an invalid row's usual content)
        return f"{float(row.time_s)!r},0,{_NAN6},{r},{total}\n"
    return f"{float(row.time_s)!r},0,{','.join(map(repr, w))},{r},{total}\n"


class CsvSink:
    """Writes rows to a path, an open text stream, or stdout (``None`` / ``"-"``). Lines are
    written whole (:class:`~onboard.sinks.base.LineOutput`): a failed write leaves a file
    ending at the last whole row. An output whose header cannot be written is
    :class:`~onboard.sinks.base.OutputWriteError` (exit 6)."""

    def __init__(
        self, dest: str | os.PathLike[str] | TextIO | None = None, *, fsync: bool = False
    ) -> None:
        self._out = LineOutput(dest, fsync=fsync)
        self._closed = False
        self.rows_written = 0
        try:
            self._out.write(",".join(CSV_HEADER) + "\n")
        except OSError as exc:
            self._out.close()
            raise OutputWriteError(f"cannot write output {self._out.name}: {exc.strerror}") from None

    def write(self, row: EstimateRow) -> None:
        if self._closed:
            raise ValueError("CsvSink is closed")
        self._out.write(csv_line(row))
        self.rows_written += 1

    def write_many(self, rows: Sequence[EstimateRow]) -> None:
        """write() of each row, in one write of their lines: rows a replay has computed
        together are out together, none is held back."""
        if self._closed:
            raise ValueError("CsvSink is closed")
        self._out.write("".join(map(csv_line, rows)))
        self.rows_written += len(rows)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._out.close()

    def __enter__(self) -> CsvSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
