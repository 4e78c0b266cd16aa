"""Sinks: CSV, JSON lines, MAVLink WIND_COV (bytes and loopback UDP), rerun .rrd.

Expected values are the rows given to the sinks (round trips), the WIND_COV mapping written
in onboard/sinks/mavlink_sink.py (field values: tests/onboard/test_wind_cov.py), and pymavlink's own
decoder as the peer.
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

from onboard.errors import ConfigError, ConnectionError_
from onboard.rows import EstimateRow
from onboard.sinks import CSV_HEADER, CsvSink, FanOut, JsonlSink, Sink
from onboard.sinks.csv_sink import CSV_HEADER_V1
from onboard.sinks.jsonl_sink import parse_jsonl_line
from onboard.sinks.mavlink_sink import MavlinkWindCovSink


def _rows(count: int = 12, seed: int = 0) -> list[EstimateRow]:
    """Valid rows with random wind/covariance; rows 4, 5 invalid (a turn), row 9 other reason."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(count):
        t = k / 50.0
        pos = [10.0 * k, 0.5 * k, -80.0]
        if k in (4, 5):
            rows.append(EstimateRow.invalid(t, "turn: bank 31 deg > 10 deg", position_ned_m=pos))
        elif k == 9:
            rows.append(EstimateRow.invalid(t, "stale stream, attitude", position_ned_m=pos))
        else:
            a = rng.standard_normal((3, 3)) * 0.1
            rows.append(EstimateRow.from_cov(t, rng.standard_normal(3) * 3, a @ a.T, True,
                                             position_ned_m=pos))
    return rows


def _same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# -- CSV -------------------------------------------------------------------------------------
def test_csv_header_and_exact_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "est.csv"
    rows = _rows()
    with CsvSink(path) as sink:
        for r in rows:
            sink.write(r)
    lines = path.read_text().splitlines()
    assert lines[0] == ("time_s,valid,wind_n,wind_e,wind_d,var_n,var_e,var_d,reason,"
                        "var_total_n,var_total_e,var_total_d")
    assert tuple(lines[0].split(",")) == CSV_HEADER
    parsed = list(csv.DictReader(io.StringIO(path.read_text())))
    assert len(parsed) == len(rows)
    for r, p in zip(rows, parsed, strict=True):
        assert float(p["time_s"]) == r.time_s
        assert p["valid"] == ("1" if r.valid else "0")
        values = [float(p[k]) for k in ("wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")]
        for got, want in zip(values, [*r.wind_ned_mps, *r.var_ned_m2ps2], strict=True):
            assert _same_float(got, float(want))  # repr precision: exact
        assert p["reason"] == r.reason  # a comma in a reason is quoted, not a new column
    assert parsed[4]["wind_n"] == "nan" and parsed[4]["valid"] == "0"


def test_csv_rows_readable_after_each_write_without_close(tmp_path: Path) -> None:
    """Kill safety: after every write another reader sees all rows so far (no close)."""
    path = tmp_path / "live.csv"
    sink = CsvSink(path)
    assert path.read_text() == ",".join(CSV_HEADER) + "\n"
    for k, r in enumerate(_rows()):
        sink.write(r)
        with path.open() as fh:
            assert len(fh.read().splitlines()) == k + 2
    sink.close()
    sink.close()  # idempotent


def test_csv_to_stdout(capsys: pytest.CaptureFixture[str]) -> None:
    sink = CsvSink("-")
    sink.write(_rows(1)[0])
    sink.close()
    out = capsys.readouterr().out.splitlines()
    assert out[0] == ",".join(CSV_HEADER) and len(out) == 2


def test_csv_unwritable_path_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot open output"):
        CsvSink(tmp_path / "no" / "such" / "dir.csv")


# -- JSON lines -----------------------------------------------------------------------------
def test_jsonl_strict_json_and_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "est.jsonl"
    rows = _rows()
    sink = JsonlSink(path)
    for k, r in enumerate(rows):
        sink.write(r)
        assert len(path.read_text().splitlines()) == k + 1  # flushed per row

    def no_nan(name: str) -> None:
        raise AssertionError(f"non-standard JSON constant {name}")

    lines = path.read_text().splitlines()
    sink.close()
    for r, line in zip(rows, lines, strict=True):
        d = json.loads(line, parse_constant=no_nan)
        assert set(d) == {*CSV_HEADER_V1, "cov_ned", "parametric", "cov_total", "cov_parametric",
                          "turb_var_horiz", "turb_var_vert"}  # JSON lines v3
        assert d["valid"] is r.valid and d["parametric"] is r.parametric
        back = parse_jsonl_line(line)
        assert back.time_s == r.time_s and back.reason == r.reason
        np.testing.assert_array_equal(back.wind_ned_mps, r.wind_ned_mps)
        np.testing.assert_array_equal(back.var_ned_m2ps2, r.var_ned_m2ps2)
        np.testing.assert_array_equal(back.cov_ned, r.cov_ned)


def test_row_validation() -> None:
    with pytest.raises(ValueError, match="reason"):
        EstimateRow.invalid(0.0, "")
    with pytest.raises(ValueError, match="finite"):
        EstimateRow.from_cov(0.0, [np.nan, 0, 0], np.eye(3), True)
    with pytest.raises(ValueError, match="one line"):
        EstimateRow.invalid(0.0, "a\nb")


def test_fanout_writes_all_and_protocol() -> None:
    a, b = io.StringIO(), io.StringIO()
    sinks: list[Sink] = [CsvSink(a), JsonlSink(b)]
    assert all(isinstance(s, Sink) for s in sinks)
    with FanOut(sinks) as fan:
        for r in _rows(3):
            fan.write(r)
    assert len(a.getvalue().splitlines()) == 4 and len(b.getvalue().splitlines()) == 3


# -- MAVLink WIND_COV -------------------------------------------------------------------------
def _decode_all(data: bytes) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    return mav.parse_buffer(data) or []


# The WIND_COV field mapping (one encoder, onboard/mavlink/encode.py) and signing are tested in
# tests/onboard/test_wind_cov.py; here: the sink's transport.


def _free_udp_receiver() -> socket.socket:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    return rx


@pytest.mark.network
def test_wind_cov_over_loopback_udp() -> None:
    rx = _free_udp_receiver()
    port = rx.getsockname()[1]
    rows = _rows(8)  # rows 4, 5 invalid: not sent
    with rx, MavlinkWindCovSink(f"udpout:127.0.0.1:{port}", sysid=1, compid=191) as sink:
        for r in rows:
            sink.write(r)
        valid = [r for r in rows if r.valid]
        got = [_decode_all(rx.recv(2048))[0] for _ in valid]
        assert sink.sent == len(valid) and sink.skipped_invalid == 2 and sink.dropped == 0
    for seq, (msg, r) in enumerate(zip(got, valid, strict=True)):
        assert msg.get_srcSystem() == 1 and msg.get_srcComponent() == 191
        assert msg.get_seq() == seq  # one counter per sink
        assert msg.wind_x == pytest.approx(r.wind_ned_mps[0], rel=1e-6, abs=1e-6)
        assert msg.time_usec == round(r.time_s * 1e6)


def test_wind_cov_full_buffer_drops_and_counts() -> None:
    class FullSocket:
        def sendto(self, data: bytes, addr: object) -> int:
            raise BlockingIOError

        def close(self) -> None:
            pass

    sink = MavlinkWindCovSink("udpout:127.0.0.1:9")
    sink._sock.close()
    sink._sock = FullSocket()  # type: ignore[assignment]
    for r in _rows(3):
        sink.write(r)
    assert sink.dropped == 3 and sink.sent == 0
    sink.close()


def test_wind_cov_destination_checked() -> None:
    for bad in ("udpin:0.0.0.0:14550", "udpout:127.0.0.1", "udpout::14550", "tcp:1.2.3.4:5"):
        with pytest.raises(ConfigError, match="udpout:HOST:PORT"):
            MavlinkWindCovSink(bad)


# -- rerun -----------------------------------------------------------------------------------
def test_rerun_file_reads_back_with_entity_counts(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from onboard.sinks.rerun_sink import RerunSink, read_rrd_entity_counts

    rows = _rows(12)
    path = tmp_path / "est.rrd"
    with RerunSink.to_file(path, arrow_period_s=0.095) as sink:
        for r in rows:
            sink.write(r)
    counts = read_rrd_entity_counts(path)
    n_valid = sum(r.valid for r in rows)
    expected = {f"wind/{c}{s}": n_valid for c in "ned"
                for s in ("", "_plus2sigma", "_minus2sigma")}
    expected["validity"] = len(rows)
    # transitions: valid→turn (4), turn→valid (6), valid→stale (9), stale→valid (10)
    expected["validity/reason"] = 4
    expected["track/position"] = len(rows)
    # arrows on valid rows at least 0.095 s apart: t = 0, 0.12 (k=6), 0.22 (k=11)
    expected["track/wind"] = 3
    assert counts == expected
    assert RrdReader(path).blueprints(), "blueprint missing from the .rrd"


def test_rerun_serve_binds_loopback_only() -> None:
    from onboard.sinks.rerun_sink import RerunSink

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    sink = RerunSink.serve(port)
    try:
        tcp = Path("/proc/net/tcp")
        if tcp.exists():
            listening = [line.split()[1] for line in tcp.read_text().splitlines()[1:]
                         if line.split()[1].endswith(f":{port:04X}") and line.split()[3] == "0A"]
            assert listening == ["0100007F:" + f"{port:04X}"], listening
        sink.write(_rows(1)[0])
    finally:
        sink.close()


def test_rerun_connect_without_viewer_fails_fast() -> None:
    from onboard.sinks.rerun_sink import RerunSink

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(ConnectionError_, match="no rerun viewer listening"):
        RerunSink.connect(f"rerun+http://127.0.0.1:{port}/proxy", check_timeout_s=0.1)
