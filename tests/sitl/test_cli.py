"""CLI: bad arguments give one line on stderr and exit 2; negative wind values parse."""

from __future__ import annotations

import csv
import json
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.cli import build_parser, main
from sitl.mavlink_out import COMPID, DEFAULT_RATES_HZ, SYSID
from sitl.options import config_from_args, glue_negative_values
from sitl.scenario import DEFAULT_EPOCH_UNIX_US
from sitl.truth import COLUMNS

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["fly", "--scenario", "nope"], "unknown scenario"),
        (["fly", "--duration", "-5"], "--duration must be > 0"),
        (["fly", "--tlog", "/nonexistent-dir/x.tlog"], "cannot write tlog"),
        (["fly", "--truth", "/nonexistent-dir/x.csv"], "cannot write truth"),
        (["fly", "--turbulence", "hurricane"], "unknown turbulence"),
        (["fly", "--wind", "1,2"], "N,E,D"),
        (["fly", "--udp", "localhost"], "HOST:PORT"),
        (["fly", "--bogus"], "unrecognized arguments"),
        ([], "required"),
    ],
)
def test_bad_arguments_one_line_exit_2(args: list[str], needle: str, capsys) -> None:  # type: ignore[no-untyped-def]
    """Issue #4: unknown scenario, negative duration, unwritable path -> one-line error."""
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sitl: error:") and needle in err
    assert "Traceback" not in err


def test_negative_wind_both_spellings() -> None:
    """argparse takes a value starting with "-" for an option, so `--wind -3,5,0` would fail
    with "expected one argument"; both spellings must give the wind (-3, 5, 0)."""
    for argv in (["fly", "--wind", "-3,5,0"], ["fly", "--wind=-3,5,0"]):
        a = build_parser().parse_args(glue_negative_values(argv))
        assert config_from_args(a).wind_ned_mps == (-3.0, 5.0, 0.0)


def test_module_entry_point_exit_code_and_help() -> None:
    """`python -m sitl` as a user runs it: --help exits 0, a bad scenario exits 2 with one line."""
    ok = subprocess.run([sys.executable, "-m", "sitl", "fly", "--help"], cwd=REPO,
                        capture_output=True, text=True, timeout=60)  # fmt: skip
    assert ok.returncode == 0 and "--scenario" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "sitl", "fly", "--scenario", "x"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def _tlog_frames(path: Path) -> list[tuple[int, bytes]]:
    """(timestamp us, frame) of every record of a tlog (sitl/tlog.py: 8-byte big-endian
    timestamp, then one frame; sitl sends unsigned MAVLink 2: 10 header + LEN + 2 CRC bytes)."""
    data = path.read_bytes()
    out: list[tuple[int, bytes]] = []
    i = 0
    while i < len(data):
        (t_us,) = struct.unpack_from(">Q", data, i)
        n = 10 + data[i + 9] + 2
        out.append((t_us, data[i + 8:i + 8 + n]))
        i += 8 + n
    assert i == len(data)
    return out


def test_fly_writes_outputs(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A 2 s `fly` with every output: exit 0; the tlog decodes (pymavlink, strict CRC) to
    exactly the default streams at their configured rates, from sysid 1 compid 1; the truth
    CSV has the documented columns, one row per 1/50 s, the commanded mean wind; the sidecar
    records scenario, seed and wind; the command names the three files it wrote."""
    t, c = tmp_path / "o.tlog", tmp_path / "o.csv"
    duration_s, truth_hz = 2.0, 50.0
    rc = main(["fly", "--duration", "2", "--tlog", str(t), "--truth", str(c), "--wind",
               "-3,5,0", "--scenario", "box", "--truth-rate", "50"])  # fmt: skip
    assert rc == 0
    sidecar = c.with_suffix(".json")
    printed = capsys.readouterr().out
    assert all(f"wrote {p}" in printed for p in (t, c, sidecar))

    # tlog. Expected counts: sitl/mavlink_out.py DEFAULT_RATES_HZ, the simulator's configured
    # rates. A stream of interval I = round(1e6 / rate) us is due at 0, I, 2I, ... and sent at
    # the first 100 Hz estimator tick at or after that (sitl/scenario.py), ticks running from
    # 0 to the duration inclusive: floor(D / I) + 1 frames. Nothing else is sent (no link).
    frames = _tlog_frames(t)
    decoder = mav.MAVLink(None)
    msgs = []
    for _, frame in frames:
        got = decoder.parse_buffer(frame)  # robust_parsing off: a bad frame raises
        assert got is not None and len(got) == 1
        msgs.extend(got)
    d_us = round(duration_s * 1e6)
    expected = {mav.mavlink_map[mid].msgname: d_us // round(1e6 / hz) + 1
                for mid, hz in DEFAULT_RATES_HZ.items() if hz > 0}  # fmt: skip
    assert Counter(m.get_type() for m in msgs) == expected
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (SYSID, COMPID) for m in msgs)
    # Timestamps: the fixed epoch of a non-realtime flight plus the boot time.
    assert frames[0][0] == DEFAULT_EPOCH_UNIX_US and frames[-1][0] == DEFAULT_EPOCH_UNIX_US + d_us

    # truth CSV: a row every round(1/(rate dt)) RK4 steps from 0 to D inclusive: D rate + 1.
    with c.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == round(duration_s * truth_hz) + 1
    assert [float(r["t_s"]) for r in rows] == pytest.approx(
        [k / truth_hz for k in range(len(rows))], abs=1e-9)
    assert all(tuple(float(r[f"wind_mean_{x}_mps"]) for x in "ned") == (-3.0, 5.0, 0.0)
               for r in rows)  # fmt: skip
    meta = json.loads(sidecar.read_text())
    assert (meta["scenario"], meta["seed"], meta["params"]) == ("box", 1, "nominal")
    assert meta["wind"]["mean_ned_mps"] == [-3.0, 5.0, 0.0]
