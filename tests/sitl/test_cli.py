"""CLI: bad arguments give one line on stderr and exit 2; negative wind values parse."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sitl.cli import build_parser, config_from_args, main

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
    """DESIGN.md trap: `--wind -3,5,0` must not be taken for an option."""
    for argv in (["fly", "--wind", "-3,5,0"], ["fly", "--wind=-3,5,0"]):
        from sitl.cli import _glue_negative_values

        a = build_parser().parse_args(_glue_negative_values(argv))
        assert config_from_args(a).wind_ned_mps == (-3.0, 5.0, 0.0)


def test_module_entry_point_exit_code_and_help() -> None:
    """`python -m sitl` as a user runs it: --help exits 0, a bad scenario exits 2 with one line."""
    ok = subprocess.run([sys.executable, "-m", "sitl", "fly", "--help"], cwd=REPO,
                        capture_output=True, text=True, timeout=60)  # fmt: skip
    assert ok.returncode == 0 and "--scenario" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "sitl", "fly", "--scenario", "x"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_fly_writes_outputs(tmp_path: Path) -> None:
    """A short `fly` with every output: exit 0, tlog, CSV and JSON written."""
    t, c = tmp_path / "o.tlog", tmp_path / "o.csv"
    rc = main(["fly", "--duration", "2", "--tlog", str(t), "--truth", str(c), "--wind",
               "-3,5,0", "--scenario", "box"])  # fmt: skip
    assert rc == 0 and t.stat().st_size > 0 and c.stat().st_size > 0
    assert c.with_suffix(".json").exists()
