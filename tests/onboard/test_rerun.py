"""`python -m onboard replay LOG --rerun x.rrd`: the file reads back through rerun's own reader
(``rerun.chunk.RrdReader``: chunks as Arrow record batches; ``rerun.dataframe`` is gone since
0.41 and the DataFusion reader needs an extra package) with the entity paths, row counts,
times and values the rerun sink documents (onboard/sinks/rerun_sink.py, module table).

Expected values: the rows of the estimator fed the same log directly
(tests/onboard/test_pipeline.py::direct_rows) and the same replay's CSV; counts follow the
sink's documented rules (every row on ``validity``; valid rows on ``wind/*``; reason
transitions on ``validity/reason``; rows with a position on ``track/position``; arrows on
valid rows with a position at least 2 s apart).
"""

from __future__ import annotations

import csv
import itertools
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from onboard.gain_file import GainFile
from tests.onboard import test_pipeline as tp
from tests.onboard.test_pipeline import NO_GATE, direct_rows, make_flight

nominal_gain_path = tp.nominal_gain_path
gain = tp.gain

REPO = Path(__file__).resolve().parents[2]
ARROW_PERIOD_S = 2.0  # RerunSink default arrow_period_s


def _read_rrd(path: Path) -> tuple[dict[str, list[dict[str, Any]]], Any]:
    """entity path -> temporal rows ({'time_ns': int, column: value}), and the reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    rows: dict[str, list[dict[str, Any]]] = {}
    for chunk in reader.stream():
        if chunk.is_static or chunk.entity_path.startswith("/__"):
            continue
        rb = chunk.to_record_batch()
        times = rb.column("time").cast("int64").to_pylist()  # duration[ns]
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names
                if n not in ("time", "log_time", "rerun.controls.RowId")}
        for k, t_ns in enumerate(times):
            rows.setdefault(chunk.entity_path.lstrip("/"), []).append(
                {"time_ns": t_ns, **{n: v[k] for n, v in cols.items()}})
    for v in rows.values():
        v.sort(key=lambda r: r["time_ns"])
    return rows, reader


def _ns(t_s: float) -> int:
    return round(t_s * 1e9)


def test_replay_rerun_file_reads_back(tmp_path: Path, nominal_gain_path: Path, gain: GainFile) -> None:
    pytest.importorskip("rerun")
    log = tmp_path / "f.tlog"
    make_flight(gain, 8.0).write_tlog(log)  # straight, a 30° bank turn at 5-7 s, straight
    ref = direct_rows(gain, log, NO_GATE)  # (the gate off: an 8 s flight does not converge)
    rrd, out = tmp_path / "x.rrd", tmp_path / "e.csv"
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", str(log), "--gain", str(nominal_gain_path),
                        "--rerun", str(rrd), "--out", str(out), "--no-convergence-gate"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    with out.open(newline="") as f:
        csv_rows = list(csv.DictReader(f))
    assert len(csv_rows) == len(ref)

    ents, reader = _read_rrd(rrd)
    valid = [x for x in ref if x.valid]
    assert 0 < len(valid) < len(ref)  # the turn gives invalid rows
    transitions, last = [], ""
    for x in ref:
        reason = "" if x.valid else x.reason
        if reason != last:
            transitions.append((x.time_s, reason or "valid"))
            last = reason
    with_pos = [x for x in ref if x.position_ned_m is not None]
    arrows, last_t = [], -math.inf
    for x in with_pos:
        if x.valid and x.time_s - last_t >= ARROW_PERIOD_S:
            arrows.append(x)
            last_t = x.time_s
    # The gaps (issue #17 item 12; attack: rerun drew a straight line across invalid
    # stretches, 0 Clear rows): a Clear of each wind series at the first invalid row after
    # valid ones, so the plot breaks there.
    clears = [x.time_s for prev, x in itertools.pairwise(ref) if prev.valid and not x.valid]
    assert clears  # the turn
    expected = {f"wind/{c}{s}": len(valid) + len(clears)
                for c in "ned" for s in ("", "_plus2sigma", "_minus2sigma")}
    # the total ±2σ band (issue #14): every valid row has a total covariance; the turbulence σ
    expected |= {f"wind/{c}_total{s}": len(valid) + len(clears)
                 for c in "ned" for s in ("_plus2sigma", "_minus2sigma")}
    expected |= {f"turbulence/sigma_{a}": len(valid) for a in ("horiz", "vert")}
    expected |= {"validity": len(ref), "validity/reason": len(transitions),
                 "track/position": len(with_pos), "track/wind": len(arrows)}
    # the consistency monitor (issue #18): each group's windowed NIS and the ratio, where set
    cons = [x.consistency for x in ref if x.consistency is not None]
    for j, g in enumerate(("position", "attitude", "rates", "airspeed")):
        n_g = sum(c.nis[j] is not None for c in cons)
        if n_g:
            expected[f"consistency/nis_{g}"] = n_g
    if any(c.ratio is not None for c in cons):
        expected["consistency/ratio"] = sum(c.ratio is not None for c in cons)
    assert {k: len(v) for k, v in ents.items()} == expected

    # Times and values: validity for every row, the mean wind and ±2σ of the valid rows.
    assert [e["time_ns"] for e in ents["validity"]] == [_ns(float(c["time_s"])) for c in csv_rows]
    assert [e["Scalars:scalars"][0] for e in ents["validity"]] == [float(c["valid"]) for c in csv_rows]
    for path in expected:
        if path.startswith("wind/"):
            cleared = [e["time_ns"] for e in ents[path] if "Clear:is_recursive" in e]
            assert cleared == [_ns(t) for t in clears], path
            ents[path] = [e for e in ents[path] if "Clear:is_recursive" not in e]
    for i, c in enumerate("ned"):
        mean = [e["Scalars:scalars"][0] for e in ents[f"wind/{c}"]]
        assert [e["time_ns"] for e in ents[f"wind/{c}"]] == [_ns(x.time_s) for x in valid]
        assert mean == pytest.approx([float(x.wind_ned_mps[i]) for x in valid], abs=1e-12)
        two_sigma = [2 * math.sqrt(max(float(x.var_ned_m2ps2[i]), 0.0)) for x in valid]
        plus = [e["Scalars:scalars"][0] for e in ents[f"wind/{c}_plus2sigma"]]
        minus = [e["Scalars:scalars"][0] for e in ents[f"wind/{c}_minus2sigma"]]
        assert plus == pytest.approx([m + s for m, s in zip(mean, two_sigma)], abs=1e-12)
        assert minus == pytest.approx([m - s for m, s in zip(mean, two_sigma)], abs=1e-12)
    assert [(e["time_ns"], e["TextLog:text"][0]) for e in ents["validity/reason"]] == [
        (_ns(t), text) for t, text in transitions]
    pos = [e["Points3D:positions"][0] for e in ents["track/position"]]
    assert pos == [pytest.approx([float(v) for v in x.position_ned_m], abs=1e-4)  # float32
                   for x in with_pos if x.position_ned_m is not None]
    assert reader.blueprints(), "blueprint missing from the .rrd"
    (rec,) = reader.recordings()
    assert "windgpc" in repr(rec)  # the application id
