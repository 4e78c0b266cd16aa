"""JSON-lines sink: one JSON object per row, the CSV's numbers plus the covariances.

The version of a line is its set of keys (there is no version key); :func:`parse_jsonl_line`
reads versions 1 to 5.

Version 1 keys: ``time_s`` (s since first sample), ``valid`` (bool), ``wind_n``, ``wind_e``,
``wind_d`` (m/s, NED), ``var_n``, ``var_e``, ``var_d`` (m²/s², the parametric variance: the
diagonal of ``cov_ned``), ``reason`` (str), ``cov_ned`` (3×3 list of lists, m²/s², NED: the
*parametric* covariance, the spread of the estimate due to the airframe's parameter
uncertainty only, gPC) and ``parametric`` (bool; False = no parameter variance available,
nominal filter: its zeros mean "not computed").

Version 2 (issue #17 item 10): a valid row not from the airspeed gain alone (a no-airspeed
fallback gain runs beside it) also has ``airspeed`` ("ok", "none", "stale", "stuck",
"implausible": the airspeed's status) and ``gain`` ("airspeed", "no-airspeed", "blend": the
filter the row is from); a row without them is from the airspeed gain with a good airspeed,
or from a run without a fallback (so a version-2 line without them reads as version 1's).

Version 3 (issue #14): every line also has
``cov_total`` (3×3, m²/s², NED: the *total* error covariance of the wind estimate,
noise-driven + parametric, ``EstimateRow.cov_total_ned``: the error bar to read the estimate
with; ``null`` when the row has none, a ``null`` entry where a number is not finite),
``cov_parametric`` (3×3, m²/s², the same numbers as ``cov_ned``, which stays for version-2
readers), ``turb_var_horiz`` and ``turb_var_vert`` (m²/s²: the turbulence estimate, the
wind's variance about its mean per horizontal axis and vertically; ``null`` when not
estimated). A version-1 or version-2 line reads back with ``cov_total_ned`` and the
turbulence None. An invalid "converging: sigma_h …" row keeps the filter's wind and covariances
(what the filter says, not a promise).

Version 4 (issue #18): a row with a filter step (valid, "converging: …" or "model mismatch: …")
also has the model-consistency monitor's state (``EstimateRow.consistency``, onboard.consistency):
``nis`` ({"position", "attitude", "rates", "airspeed"}: the windowed mean normalised innovation
squared per dimension of each group, ``null`` for a group not measured or an empty window),
``nis_ratio`` (the largest nis / bound of the judged groups: a mismatch above 1; ``null`` while
checking), ``nis_window_s`` (s of filter steps in the window), ``checked_s`` (s of filter steps
checked since the start), ``nis_lag1`` (per group, the standardised innovations' lag-1
correlation over the window), ``actuator_z`` and ``actuator_energy`` ({"aileron_sign",
"elevator_sign", "rudder_sign", "swap_aileron_rudder", "swap_aileron_elevator",
"swap_elevator_rudder"}: each rival actuator map's z, ``null`` where the window does not decide
it, and its mean energy E: onboard.actuator_check; absent when the check does not run) and
``consistency`` ("checking", "consistent", "mismatch"). Rows
without a filter step (turns, stale streams) and lines of versions 1–3 read back with
``consistency`` None.

Version 5 (issue #18, the sequential actuator test): a row with ``actuator_z`` also has
``actuator_evidence`` (the same keys: each rival map's CUSUM evidence as a fraction of its
bound, the largest over the groups; above 1 the rows are a mismatch; ``null`` where no group
is judged). A version-4 line reads back with ``actuator_evidence`` empty.

Non-finite numbers (invalid rows) are written as JSON ``null`` so that every line is strict
JSON; readers map null back to NaN (:func:`parse_jsonl_line` does; a ``null`` turbulence
reads back as None). Floats use Python's shortest round-trip text. Each line (a replay: each
burst) is one unbuffered write of whole lines: a full disk leaves the file ending at the
last whole line.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any, TextIO

import numpy as np

from onboard.consistency import ACTUATOR_KEYS, GROUP_NAMES, ConsistencyState
from onboard.rows import EstimateRow
from onboard.sinks.base import LineOutput

_NUM_KEYS = ("wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")
_isfinite = math.isfinite


def _num(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if _isfinite(x) else None


def _matrix(c: np.ndarray) -> list[list[float | None]]:
    """A 3×3 array as lists of Python floats, None where not finite."""
    return [[x if _isfinite(x) else None for x in r] for r in c.tolist()]


def row_to_json_dict(row: EstimateRow) -> dict[str, Any]:
    """The JSON object of one row (version 5; the module docstring lists the keys)."""
    w, v = row.wind_ned_mps.tolist(), row.var_ned_m2ps2.tolist()
    cov = _matrix(row.cov_ned)
    total = row.cov_total_ned
    c = row.consistency
    d: dict[str, Any] = {
        "time_s": row.time_s,
        "valid": row.valid,
        "wind_n": _num(w[0]), "wind_e": _num(w[1]), "wind_d": _num(w[2]),
        "var_n": _num(v[0]), "var_e": _num(v[1]), "var_d": _num(v[2]),
        "reason": row.reason,
        "cov_ned": cov,
        "parametric": row.parametric,
        "cov_total": None if total is None else _matrix(total),
        "cov_parametric": cov,
        "turb_var_horiz": _num(row.turb_var_horiz_m2ps2),
        "turb_var_vert": _num(row.turb_var_vert_m2ps2),
        **({} if row.airspeed is None else {"airspeed": row.airspeed, "gain": row.gain}),
    }  # fmt: skip
    if c is not None:
        d["nis"] = {g: _num(x) for g, x in zip(GROUP_NAMES, c.nis, strict=True)}
        d["nis_ratio"] = _num(c.ratio)
        d["nis_window_s"] = c.window_s
        d["checked_s"] = c.checked_s
        d["nis_lag1"] = {g: _num(x) for g, x in zip(GROUP_NAMES, c.lag1, strict=True)}
        if c.actuator_z:
            d["actuator_z"] = {k: _num(x) for k, x in zip(ACTUATOR_KEYS, c.actuator_z, strict=True)}
            d["actuator_energy"] = {k: _num(x) for k, x in zip(ACTUATOR_KEYS, c.actuator_energy, strict=True)}
            if c.actuator_evidence:
                d["actuator_evidence"] = {
                    k: _num(x) for k, x in zip(ACTUATOR_KEYS, c.actuator_evidence, strict=True)
                }
        d["consistency"] = c.status
    return d


def _consistency(d: dict[str, Any]) -> ConsistencyState | None:
    """A version-4 or -5 line's monitor state (None for a line without one)."""
    status = d.get("consistency")
    if status is None:
        return None
    nis, lag = d.get("nis") or {}, d.get("nis_lag1") or {}

    def opt(x: Any) -> float | None:
        return None if x is None else float(x)

    reason = d["reason"] if status == "mismatch" and d["reason"].startswith("model mismatch") else None
    az, ae, av = d.get("actuator_z"), d.get("actuator_energy"), d.get("actuator_evidence")
    return ConsistencyState(
        nis=tuple(opt(nis.get(g)) for g in GROUP_NAMES), ratio=opt(d.get("nis_ratio")),
        window_s=float(d.get("nis_window_s") or 0.0), checked_s=float(d.get("checked_s") or 0.0),
        lag1=tuple(opt(lag.get(g)) for g in GROUP_NAMES), status=str(status), reason=reason,
        actuator_z=() if not az else tuple(opt(az.get(k)) for k in ACTUATOR_KEYS),
        actuator_energy=() if not ae else tuple(float(ae.get(k) or 0.0) for k in ACTUATOR_KEYS),
        actuator_evidence=() if not av else tuple(opt(av.get(k)) for k in ACTUATOR_KEYS),
    )  # fmt: skip


def parse_jsonl_line(line: str) -> EstimateRow:
    """Inverse of the sink's encoding (null → NaN; a null turbulence → None), for lines of
    versions 1 to 5 (a line without ``cov_total`` gives ``cov_total_ned`` None, one without
    ``consistency`` a row whose ``consistency`` is None)."""
    d = json.loads(line)

    def f(x: Any) -> float:
        return math.nan if x is None else float(x)

    def opt(x: Any) -> float | None:
        return None if x is None else float(x)

    cov = np.array([[f(c) for c in r] for r in d["cov_ned"]])
    total = d.get("cov_total")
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
        cov_total_ned=None if total is None else np.array([[f(c) for c in r] for r in total]),
        turb_var_horiz_m2ps2=opt(d.get("turb_var_horiz")),
        turb_var_vert_m2ps2=opt(d.get("turb_var_vert")),
        consistency=_consistency(d),
    )


class JsonlSink:
    """Writes rows to a path, an open text stream, or stdout (``None`` / ``"-"``); lines
    written whole (:class:`~onboard.sinks.base.LineOutput`)."""

    def __init__(self, dest: str | os.PathLike[str] | TextIO | None = None, *, fsync: bool = False) -> None:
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
