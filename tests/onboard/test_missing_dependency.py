"""Issue #17 item 12: a missing optional dependency exits with one documented status.

Attack (before): the same situation gave three statuses: ``--rerun`` 2 (ConfigError), a ULog
4 (LogError), ``--via mavsdk`` 5 (ConnectionError_). Now all three exit 7
(onboard.errors.MissingDependencyError, documented in onboard/errors.py and ``--help``) with
one line naming the pip install. The import is made to fail the way Python does when a
package is absent: ``sys.modules[name] = None`` makes ``import name`` raise ImportError
(the import system's documented behaviour), in a child process so this one is untouched.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.errors import MissingDependencyError

REPO = Path(__file__).resolve().parents[2]


def _run_without(module: str, argv: list[str]) -> subprocess.CompletedProcess[str]:
    code = ("import sys\n"
            f"for m in [k for k in sys.modules if k == {module!r} or k.startswith({module!r} + '.')]:\n"
            "    del sys.modules[m]\n"
            f"sys.modules[{module!r}] = None\n"
            "from onboard.cli import main\n"
            f"sys.exit(main({argv!r}))\n")  # fmt: skip
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def _check(proc: subprocess.CompletedProcess[str], extra: str) -> None:
    assert proc.returncode == MissingDependencyError.exit_status == 7, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("python -m onboard: error")]
    assert len(lines) == 1, proc.stderr  # (other lines: warnings, e.g. about the gain file)
    assert f"pip install 'windgpc[{extra}]'" in lines[0]
    assert "Traceback" not in proc.stderr


def _tlog(tmp_path: Path) -> Path:
    out = tmp_path / "f.tlog"
    subprocess.run([sys.executable, "-m", "sitl", "fly", "--duration", "5", "--tlog", str(out)],
                   cwd=REPO, check=True, capture_output=True, timeout=120)
    return out


def test_ulog_without_pyulog_exits_7(tmp_path: Path) -> None:
    ulg = tmp_path / "flight.ulg"
    ulg.write_bytes(b"ULog\x01\x12\x35" + b"\x01" + bytes(8))  # the ULog magic, version 1
    _check(_run_without("pyulog", ["replay", str(ulg), "--out", str(tmp_path / "o.csv")]), "ulog")


def test_rerun_without_rerun_sdk_exits_7(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    proc = _run_without("rerun", ["replay", str(_tlog(tmp_path)), "--out", str(tmp_path / "o.csv"),
                                  "--rerun", str(tmp_path / "o.rrd")])
    _check(proc, "rerun")


@pytest.mark.network
def test_via_mavsdk_without_mavsdk_exits_7() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    proc = _run_without("mavsdk", ["run", "--connect", f"udpin:127.0.0.1:{port}", "--via", "mavsdk",
                                   "--duration", "2", "--out", "/dev/null"])
    _check(proc, "mavsdk")
