"""JSON-lines sink: one JSON object per row, same fields as the CSV plus the covariance.

Keys: ``time_s`` (s since first sample), ``valid`` (bool), ``wind_n``, ``wind_e``,
``wind_d`` (m/s, NED), ``var_n``, ``var_e``, ``var_d`` (m²/s²), ``reason`` (str),
``cov_ned`` (3×3 list of lists, m²/s², NED) and ``parametric`` (bool; False = no
parameter variance available, nominal filter). Since JSON-lines version 2 (issue #17 item 10),
a valid row not from the airspeed gain alone (a no-airspeed fallback gain runs beside it) also
has ``airspeed`` ("ok", "none", "stale", "stuck", "implausible": the airspeed's status) and
``gain`` ("airspeed", "no-airspeed", "blend": the filter the row is from); a row without them
is from the airspeed gain with a good airspeed, or from a run without a fallback (version 1).

Non-finite numbers (invalid rows) are written as JSON ``null`` so that every line is strict
JSON; readers map null back to NaN (:func:`parse_jsonl_line` does). Floats use Python's
shortest round-trip text. Each line (a replay: each burst) is one unbuffered write of whole
lines: a full disk leaves the file ending at the last whole line.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any, TextIO

import numpy as np

from onboard.rows import EstimateRow
from onboard.sinks.base import LineOutput

_NUM_KEYS = ("wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def row_to_json_dict(row: EstimateRow) -> dict[str, Any]:
    w, v = row.wind_ned_mps, row.var_ned_m2ps2
    return {
        "time_s": row.time_s,
        "valid": row.valid,
        "wind_n": _num(w[0]), "wind_e": _num(w[1]), "wind_d": _num(w[2]),
        "var_n": _num(v[0]), "var_e": _num(v[1]), "var_d": _num(v[2]),
        "reason": row.reason,
        "cov_ned": [[_num(c) for c in r] for r in row.cov_ned],
        "parametric": row.parametric,
        **({} if row.airspeed is None else {"airspeed": row.airspeed, "gain": row.gain}),
    }


def parse_jsonl_line(line: str) -> EstimateRow:
    """Inverse of the sink's encoding (null → NaN)."""
    d = json.loads(line)

    def f(x: Any) -> float:
        return math.nan if x is None else float(x)

    cov = np.array([[f(c) for c in r] for r in d["cov_ned"]])
    return EstimateRow(
        time_s=d["time_s"],
        valid=d["valid"],
        wind_ned_mps=np.array([f(d[k]) for k in _NUM_KEYS[:3]]),
        var_ned_m2ps2=np.array([f(d[k]) for k in _NUM_KEYS[3:]]),
        cov_ned=cov,
        reason=d["reason"],
        parametric=d["parametric"],
        airspeed=d.get("airspeed"),
        gain=d.get("gain"),
    )


class JsonlSink:
    """Writes rows to a path, an open text stream, or stdout (``None`` / ``"-"``); lines
    written whole (:class:`~onboard.sinks.base.LineOutput`)."""

    def __init__(
        self, dest: str | os.PathLike[str] | TextIO | None = None, *, fsync: bool = False
    ) -> None:
        self._out = LineOutput(dest, fsync=fsync)
        self._closed = False
        self.rows_written = 0

    def write(self, row: EstimateRow) -> None:
        if self._closed:
            raise ValueError("JsonlSink is closed")
        text = json.dumps(row_to_json_dict(row), allow_nan=False, separators=(",", ":"))
        self._out.write(text + "\n")
        self.rows_written += 1

    def write_many(self, rows: Sequence[EstimateRow]) -> None:
        """write() of each row, in one write of their lines."""
        if self._closed:
            raise ValueError("JsonlSink is closed")
        dumps = json.dumps
        self._out.write("".join(dumps(row_to_json_dict(r), allow_nan=False, separators=(",", ":")) + "\n"
                                for r in rows))  # fmt: skip
        self.rows_written += len(rows)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._out.close()

    def __enter__(self) -> JsonlSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
