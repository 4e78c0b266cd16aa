"""Issue #14 item 3: the total error covariance and the turbulence estimate in every sink.

Expected values and their sources:
- CSV version 2: the header and column meanings in onboard/sinks/csv_sink.py's docstring; a
  version-1 line written out literally from the version-1 format (the nine columns before
  issue #14), so the first nine columns are shown unchanged; ``csv.writer`` (Python's csv
  module) as the judge of quoting, ``csv.reader`` / ``csv.DictReader`` as the parser.
- JSON lines version 3: the keys in onboard/sinks/jsonl_sink.py's docstring; literal
  version-1 and version-2 lines as the previous docstring defined them.
- WIND_COV: pymavlink's decoder of the sent datagrams as the peer; horiz_accuracy =
  sqrt(λ_max) of the north-east block computed here by ``numpy.linalg.eigvalsh`` (not the
  sink's closed form); var_horiz / var_vert the 1-σ form (m/s) that the message definition
  gives the fields ("variability and accuracy fields in terms of standard deviation
  (1-STD)", units m/s), of the row's turbulence variances; float32 fields: rel 1e-6.
- rerun: the .rrd file read back with ``rerun.chunk.RrdReader``; the values are the mapping
  in onboard/sinks/rerun_sink.py's table (mean ± 2·sqrt(var), sqrt of the turbulence
  variances), the counts its rules.
"""

from __future__ import annotations

import csv
import io
import json
import math
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.rows import EstimateRow
from onboard.sinks.csv_sink import CSV_HEADER, CSV_HEADER_V1, CsvSink, csv_fields, csv_line, csv_version
from onboard.sinks.jsonl_sink import JsonlSink, parse_jsonl_line, row_to_json_dict
from onboard.sinks.mavlink_sink import MavlinkWindCovSink

F32: dict[str, Any] = {"rel": 1e-6, "abs": 1e-7}  # WIND_COV's fields are float32

# A total covariance with a north-east correlation (so λ_max differs from either diagonal
# entry): P_h = [[0.5, 0.3], [0.3, 0.2]], P_dd = 0.04, and a small parametric part.
P_TOTAL = np.array([[0.5, 0.3, 0.01], [0.3, 0.2, -0.02], [0.01, -0.02, 0.04]])
P_PARAM = np.diag([0.0016, 0.0009, 0.0004])


def _valid(t: float = 0.5, **kw: Any) -> EstimateRow:
    return EstimateRow.from_cov(t, [1.5, -2.25, 0.125], P_PARAM, True, **kw)


def _converging(t: float = 0.25) -> EstimateRow:
    """An invalid row that keeps the filter's wind and covariances (issue #14 item 4)."""
    return EstimateRow(time_s=t, valid=False, wind_ned_mps=np.array([4.0, 1.0, -0.5]),
                       var_ned_m2ps2=np.diag(P_PARAM).copy(), cov_ned=P_PARAM,
                       reason="converging: sigma_h 3.2 m/s", parametric=True,
                       cov_total_ned=np.diag([6.0, 4.24, 1.0]), turb_var_horiz_m2ps2=2.25,
                       turb_var_vert_m2ps2=0.81)  # fmt: skip


def _rows() -> list[EstimateRow]:
    """Valid with a total covariance and turbulence, valid without (None), a converging row,
    an invalid row (NaN everything), and one whose reason has a comma and a quote."""
    return [
        _valid(0.5, cov_total_ned=P_TOTAL, turb_var_horiz_m2ps2=1.44, turb_var_vert_m2ps2=0.36),
        _valid(0.52),
        _converging(0.54),
        EstimateRow.invalid(0.56, "turn: bank 31 deg > 10 deg"),
        EstimateRow.invalid(0.58, 'stale stream, attitude "x"'),
    ]


# -- CSV version 2 --------------------------------------------------------------------------
def test_csv_header_is_version_2_and_readers_tell_the_versions_apart() -> None:
    assert CSV_HEADER_V1 == ("time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e",
                             "var_d", "reason")  # fmt: skip
    assert CSV_HEADER == (*CSV_HEADER_V1, "var_total_n", "var_total_e", "var_total_d")
    assert csv_version(CSV_HEADER_V1) == 1 and csv_version(list(CSV_HEADER)) == 2
    with pytest.raises(ValueError, match="not a windgpc estimate CSV header"):
        csv_version(CSV_HEADER[:10])
    out = io.StringIO()
    CsvSink(out).close()
    assert out.getvalue() == ",".join(CSV_HEADER) + "\n"


def test_csv_v2_line_is_the_v1_line_plus_the_total_variances() -> None:
    """Literal version-1 line of _valid() (the previous format: nine columns, repr floats, an
    empty reason); version 2 appends repr of P_TOTAL's diagonal, or nan without it."""
    v1 = "0.5,1,1.5,-2.25,0.125,0.0016,0.0009,0.0004,"
    assert csv_line(_valid(cov_total_ned=P_TOTAL)) == v1 + ",0.5,0.2,0.04\n"
    assert csv_line(_valid()) == v1 + ",nan,nan,nan\n"


def test_csv_fields_of_valid_invalid_and_converging_rows() -> None:
    rows = _rows()
    text = "".join(map(csv_line, rows))
    parsed = list(csv.DictReader(io.StringIO(",".join(CSV_HEADER) + "\n" + text)))
    assert len(parsed) == len(rows)
    for r, p in zip(rows, parsed, strict=True):
        assert list(p) == list(CSV_HEADER) and None not in p  # 12 fields on every line
        assert p["valid"] == ("1" if r.valid else "0") and p["reason"] == r.reason
        for k, col in enumerate(("var_total_n", "var_total_e", "var_total_d")):
            want = math.nan if r.cov_total_ned is None else float(r.cov_total_ned[k, k])
            got = float(p[col])
            assert (math.isnan(got) and math.isnan(want)) or got == want, (col, r)  # repr: exact
    valid, no_total, conv, turn, _ = parsed
    assert [valid[c] for c in CSV_HEADER[9:]] == ["0.5", "0.2", "0.04"]
    assert [no_total[c] for c in CSV_HEADER[9:]] == ["nan"] * 3
    # A converging row is invalid but writes what the filter says: its wind and both variances.
    assert conv["valid"] == "0" and float(conv["wind_n"]) == 4.0 and float(conv["var_n"]) == 0.0016
    assert [float(conv[c]) for c in CSV_HEADER[9:]] == [6.0, 4.24, 1.0]
    assert [turn[c] for c in CSV_HEADER[2:]] == ["nan"] * 6 + [turn["reason"]] + ["nan"] * 3


def test_csv_line_equals_csv_writer_of_csv_fields_with_a_comma_in_the_reason() -> None:
    """The fast line = csv.writer's line of the fields (minimal quoting), for every kind of
    row; the quoted reason keeps the three columns after it in place."""
    for r in _rows():
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(csv_fields(r))
        assert csv_line(r) == buf.getvalue(), r.reason
    comma = _rows()[-1]
    line = csv_line(comma)
    assert '"stale stream, attitude ""x"""' in line
    (fields,) = list(csv.reader(io.StringIO(line)))
    assert len(fields) == len(CSV_HEADER) and fields[8] == comma.reason and fields[9:] == ["nan"] * 3


def test_csv_sink_write_and_write_many_give_the_same_file(tmp_path: Path) -> None:
    rows = _rows()
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    with CsvSink(a) as one:
        for r in rows:
            one.write(r)
    with CsvSink(b) as many:
        many.write_many(rows)
    assert a.read_text() == b.read_text() == ",".join(CSV_HEADER) + "\n" + "".join(map(csv_line, rows))


# -- JSON lines version 3 ------------------------------------------------------------------
V3_KEYS = {"time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d", "reason",
           "cov_ned", "parametric", "cov_total", "cov_parametric", "turb_var_horiz",
           "turb_var_vert"}  # fmt: skip


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b, equal_nan=True))


def test_jsonl_v3_round_trip(tmp_path: Path) -> None:
    rows = _rows()
    with_nan = P_TOTAL.copy()
    with_nan[2, 2] = math.nan  # a non-finite entry is a null entry, the matrix stays
    rows.append(_valid(0.6, cov_total_ned=with_nan, turb_var_horiz_m2ps2=0.5))
    path = tmp_path / "e.jsonl"
    with JsonlSink(path) as sink:
        sink.write_many(rows[:2])
        for r in rows[2:]:
            sink.write(r)

    def no_constant(name: str) -> None:
        raise AssertionError(f"non-standard JSON constant {name}")

    lines = path.read_text().splitlines()
    assert len(lines) == len(rows)
    for r, line in zip(rows, lines, strict=True):
        d = json.loads(line, parse_constant=no_constant)
        assert set(d) == V3_KEYS
        assert d["cov_parametric"] == d["cov_ned"]  # the same numbers, kept for version 2
        back = parse_jsonl_line(line)
        assert back.time_s == r.time_s and back.valid is r.valid and back.reason == r.reason
        for got, want in ((back.wind_ned_mps, r.wind_ned_mps), (back.var_ned_m2ps2, r.var_ned_m2ps2),
                          (back.cov_ned, r.cov_ned), (back.cov_total_ned, r.cov_total_ned)):  # fmt: skip
            assert _same(got, want), r
        assert back.turb_var_horiz_m2ps2 == r.turb_var_horiz_m2ps2
        assert back.turb_var_vert_m2ps2 == r.turb_var_vert_m2ps2
    first, no_total, conv = (json.loads(x) for x in lines[:3])
    assert first["cov_total"] == P_TOTAL.tolist() and first["turb_var_horiz"] == 1.44
    assert no_total["cov_total"] is None and no_total["turb_var_vert"] is None  # present, null
    assert conv["valid"] is False and conv["cov_total"][1][1] == 4.24 and conv["wind_n"] == 4.0
    assert json.loads(lines[-1])["cov_total"][2] == [0.01, -0.02, None]
    fallback = EstimateRow.from_cov(1.0, [1.0, 2.0, 0.0], P_PARAM, True, airspeed="stale", gain="blend")
    assert set(row_to_json_dict(fallback)) == V3_KEYS | {"airspeed", "gain"}


def test_jsonl_v1_and_v2_lines_still_parse() -> None:
    """Lines of the formats before issue #14 (jsonl_sink docstring of version 2): no
    cov_total, no turbulence; they read back with cov_total_ned and the turbulence None."""
    v1 = ('{"time_s":1.5,"valid":true,"wind_n":3.0,"wind_e":-1.0,"wind_d":0.25,"var_n":0.04,'
          '"var_e":0.09,"var_d":0.01,"reason":"","cov_ned":[[0.04,0.0,0.0],[0.0,0.09,0.0],'
          '[0.0,0.0,0.01]],"parametric":true}')  # fmt: skip
    v2 = ('{"time_s":2.0,"valid":true,"wind_n":1.0,"wind_e":2.0,"wind_d":0.0,"var_n":0.0,'
          '"var_e":0.0,"var_d":0.0,"reason":"","cov_ned":[[0.0,0.0,0.0],[0.0,0.0,0.0],'
          '[0.0,0.0,0.0]],"parametric":false,"airspeed":"none","gain":"no-airspeed"}')  # fmt: skip
    v1_invalid = ('{"time_s":2.02,"valid":false,"wind_n":null,"wind_e":null,"wind_d":null,'
                  '"var_n":null,"var_e":null,"var_d":null,"reason":"turn: bank 31 deg",'
                  '"cov_ned":[[null,null,null],[null,null,null],[null,null,null]],'
                  '"parametric":false}')  # fmt: skip
    a, b, c = map(parse_jsonl_line, (v1, v2, v1_invalid))
    assert a.valid and a.wind_ned_mps.tolist() == [3.0, -1.0, 0.25] and a.cov_ned[1, 1] == 0.09
    assert b.airspeed == "none" and b.gain == "no-airspeed" and not b.parametric
    assert not c.valid and c.reason == "turn: bank 31 deg" and np.isnan(c.cov_ned).all()
    for r in (a, b, c):
        assert r.cov_total_ned is None and np.isnan(r.var_total_ned_m2ps2).all()
        assert r.turb_var_horiz_m2ps2 is None and r.turb_var_vert_m2ps2 is None


# -- WIND_COV -------------------------------------------------------------------------------
def _received_wind_cov(rows: list[EstimateRow]) -> tuple[list[Any], MavlinkWindCovSink]:
    """Send the rows through the sink to a loopback UDP socket; pymavlink decodes them."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    port = rx.getsockname()[1]
    try:
        with MavlinkWindCovSink(f"udpout:127.0.0.1:{port}") as sink:
            for r in rows:
                sink.write(r)
        mav = mavlink2.MAVLink(None)
        msgs: list[Any] = []
        for _ in range(sink.sent):
            msgs += mav.parse_buffer(rx.recv(512)) or []
    finally:
        rx.close()
    return msgs, sink


def test_wind_cov_carries_the_total_sigma_and_the_turbulence() -> None:
    total = _valid(1.0, cov_total_ned=P_TOTAL, turb_var_horiz_m2ps2=1.44, turb_var_vert_m2ps2=0.36)
    fallback = _valid(1.02)  # no total covariance, no turbulence
    bad_total = _valid(1.04, cov_total_ned=np.full((3, 3), math.nan), turb_var_horiz_m2ps2=math.nan)
    msgs, sink = _received_wind_cov(
        [total, _converging(1.01), fallback, bad_total, EstimateRow.invalid(1.05, "turn: bank 31 deg")]
    )
    assert sink.sent == 3 and sink.skipped_invalid == 2  # converging rows are not sent
    assert [m.get_type() for m in msgs] == ["WIND_COV"] * 3
    m, f, b = msgs
    assert m.time_usec == 1_000_000 and f.time_usec == 1_020_000
    lam_max = float(np.linalg.eigvalsh(P_TOTAL[:2, :2])[-1])
    assert lam_max == pytest.approx(0.35 + math.hypot(0.15, 0.3))  # (a+c)/2 + hypot((a-c)/2, b)
    assert m.horiz_accuracy == pytest.approx(math.sqrt(lam_max), **F32)
    assert m.horiz_accuracy > math.sqrt(max(P_TOTAL[0, 0], P_TOTAL[1, 1]))  # worst direction
    assert m.vert_accuracy == pytest.approx(0.2, **F32)  # sqrt(P_dd)
    assert m.var_horiz == pytest.approx(1.2, **F32) and m.var_vert == pytest.approx(0.6, **F32)
    assert (m.wind_x, m.wind_y, m.wind_z) == (pytest.approx(1.5, **F32), pytest.approx(-2.25, **F32),
                                              pytest.approx(0.125, **F32))  # fmt: skip
    # Fallback without a total covariance: the parametric variance as before issue #14.
    assert f.horiz_accuracy == pytest.approx(math.sqrt(0.0016 + 0.0009), **F32)
    assert f.vert_accuracy == pytest.approx(0.02, **F32)
    assert math.isnan(f.var_horiz) and math.isnan(f.var_vert)
    # A non-finite total covariance is "unknown" (0), never the parametric one; NaN turbulence.
    assert b.horiz_accuracy == 0.0 and b.vert_accuracy == 0.0
    assert math.isnan(b.var_horiz) and math.isnan(b.var_vert)


# -- rerun ----------------------------------------------------------------------------------
def _read_rrd(path: Path) -> dict[str, list[tuple[int, str, Any]]]:
    """entity -> sorted (time_ns, column, value) of its temporal rows."""
    from rerun.chunk import RrdReader

    out: dict[str, list[tuple[int, str, Any]]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static or chunk.entity_path.startswith("/__"):
            continue
        rb = chunk.to_record_batch()
        times = rb.column("time").cast("int64").to_pylist()
        for name in rb.schema.names:
            if name in ("time", "log_time", "rerun.controls.RowId"):
                continue
            for t, v in zip(times, rb.column(name).to_pylist(), strict=True):
                if v is not None:
                    out.setdefault(chunk.entity_path.lstrip("/"), []).append((t, name, v))
    for v in out.values():
        v.sort(key=lambda x: (x[0], x[1]))
    return out


def _rerun_rows() -> list[EstimateRow]:
    """Valid rows with a total covariance (times 0..0.1), a converging row and a turn (not
    drawn: a Clear), valid rows again, the last without a total covariance."""
    rng = np.random.default_rng(14)
    rows = []
    for k in range(12):
        t = 0.02 * k
        pos = [10.0 * k, 0.5 * k, -80.0]
        if k == 6:
            rows.append(_converging(t))
        elif k == 7:
            rows.append(EstimateRow.invalid(t, "turn: bank 31 deg", position_ned_m=pos))
        else:
            a = rng.standard_normal((3, 3)) * 0.3
            rows.append(EstimateRow.from_cov(
                t, rng.standard_normal(3) * 3, np.diag(rng.uniform(0.001, 0.01, 3)), True,
                position_ned_m=pos, cov_total_ned=None if k == 11 else a @ a.T + 0.1 * np.eye(3),
                turb_var_horiz_m2ps2=float(rng.uniform(0.5, 2.0)), turb_var_vert_m2ps2=0.25))  # fmt: skip
    return rows


@pytest.mark.parametrize("batch_rows", [1, 5, 256])
def test_rerun_draws_the_total_and_parametric_bands_and_the_turbulence(
    tmp_path: Path, batch_rows: int
) -> None:
    pytest.importorskip("rerun")
    from onboard.sinks.rerun_sink import RerunSink, read_rrd_entity_counts

    rows = _rerun_rows()
    path = tmp_path / "e.rrd"
    with RerunSink.to_file(path, batch_rows=batch_rows, clock=lambda: 0.0) as sink:
        for r in rows:
            sink.write(r)
    ents = _read_rrd(path)
    valid = [r for r in rows if r.valid]
    with_total = [r for r in valid if r.cov_total_ned is not None]
    clear_ns = round(rows[6].time_s * 1e9)  # the first invalid row after valid ones

    def series(path: str) -> list[tuple[int, float]]:
        return [(t, v[0]) for t, col, v in ents[path] if col == "Scalars:scalars"]

    for k, c in enumerate("ned"):
        assert series(f"wind/{c}") == [(round(r.time_s * 1e9), float(r.wind_ned_mps[k])) for r in valid]
        for suffix, sign in (("_plus2sigma", 1.0), ("_minus2sigma", -1.0)):
            par = [(round(r.time_s * 1e9), float(r.wind_ned_mps[k])
                    + sign * 2.0 * math.sqrt(r.var_ned_m2ps2[k])) for r in valid]  # fmt: skip
            tot = [(round(r.time_s * 1e9), float(r.wind_ned_mps[k])
                    + sign * 2.0 * math.sqrt(r.var_total_ned_m2ps2[k])) for r in with_total]  # fmt: skip
            assert series(f"wind/{c}{suffix}") == par  # float64 scalars, the same arithmetic
            assert series(f"wind/{c}_total{suffix}") == tot
        for p in (f"wind/{c}", f"wind/{c}_plus2sigma", f"wind/{c}_total_minus2sigma"):
            assert [t for t, col, _ in ents[p] if col == "Clear:is_recursive"] == [clear_ns], p
    # The turbulence σ on every row that has an estimate (the converging row too).
    turb = [r for r in rows if r.turb_var_horiz_m2ps2 is not None]
    assert series("turbulence/sigma_horiz") == [
        (round(r.time_s * 1e9), math.sqrt(r.turb_var_horiz_m2ps2 or 0.0)) for r in turb
    ]
    assert series("turbulence/sigma_vert") == [  # sqrt(0.25); the converging row's sqrt(0.81)
        (round(r.time_s * 1e9), 0.9 if k == 6 else 0.5) for k, r in enumerate(turb)
    ]
    counts = read_rrd_entity_counts(path)
    assert counts["validity"] == len(rows) and counts["validity/reason"] == 3
    assert counts["wind/n_total_plus2sigma"] == len(with_total) == len(valid) - 1
    assert counts["track/position"] == len(rows) - 1  # the converging row has no position


def test_rerun_batching_settings_are_checked(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from onboard.errors import ConfigError
    from onboard.sinks.rerun_sink import RerunSink

    for kw in ({"batch_rows": 0}, {"flush_period_s": -1.0}, {"flush_period_s": math.nan}):
        with pytest.raises(ConfigError, match="bad rerun batching"):
            RerunSink.to_file(tmp_path / "x.rrd", **kw)
