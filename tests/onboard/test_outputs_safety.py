"""Issue #17 item 6: outputs never destroy inputs, share a file, or end in a partial line.

Attacks (reproduced on the code before the fix): ``replay v.tlog --out v.tlog`` left a 59-byte
CSV header where the 1.9 MB log was, with exit 0 (the same with --jsonl, and with --out naming
the gain file); ``--out F --jsonl F`` was accepted; ``--out /dev/full`` gave exit 2 with no path;
a disk filling mid-run left a partial last line and no --summary-json.

Expected values: the exit statuses of onboard/errors.py and the --help text (2: bad command
line, 6: an output could not be written); a refused run leaves every file byte-identical
(its SHA-256); the mid-run disk-full case uses a real 64 KiB tmpfs (``mount -t tmpfs``, root
only: skipped with the reason otherwise), so the kernel's own ENOSPC and short writes are
what the sink meets; the file then holds the header and whole CSV lines only, as many as the
summary says the CSV sink wrote.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
SHIPPED = REPO / "onboard" / "data" / "mtd_gpc_va.npz"


def onboard(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run([PY, "-m", "onboard", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env=env)


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def log(tmp_path: Path, box120_tlog: Path) -> Path:
    """A copy of a 120 s sitl tlog (the attack's victim, tests/conftest.py)."""
    p = tmp_path / "v.tlog"
    shutil.copy(box120_tlog, p)
    return p


@pytest.mark.parametrize("flag", ["--out", "--jsonl", "--summary-json"])
def test_output_naming_the_log_is_refused(log: Path, flag: str) -> None:
    before = sha(log)
    p = onboard("replay", str(log), flag, str(log))
    assert p.returncode == 2
    line = one_line(p.stderr)
    assert str(log) in line and "LOG" in line and flag in line
    assert sha(log) == before  # (before the fix: a 59-byte CSV header, exit 0)


def test_output_naming_the_gain_or_config_or_airframe_is_refused(log: Path, tmp_path: Path) -> None:
    gain = tmp_path / "g.npz"
    shutil.copy(SHIPPED, gain)
    cfg = tmp_path / "c.toml"
    cfg.write_text("[output]\nfsync = false\n")
    air = tmp_path / "a.toml"
    air.write_text("x = 1\n")
    for extra, victim, name in (
        (["--gain", str(gain)], gain, "--gain"),
        (["--config", str(cfg)], cfg, "--config"),
        (["--airframe", str(air)], air, "--airframe"),
    ):
        before = sha(victim)
        p = onboard("replay", str(log), *extra, "--jsonl", str(victim))
        assert p.returncode == 2, p.stderr
        line = one_line(p.stderr)
        assert name in line and "--jsonl" in line
        assert sha(victim) == before
    # The shipped gain (no --gain) is an input too.
    p = onboard("replay", str(log), "--out", str(SHIPPED))
    assert p.returncode == 2 and "--gain" in one_line(p.stderr)


def test_links_and_aliases_of_an_input_are_the_same_file(log: Path, tmp_path: Path) -> None:
    sym = tmp_path / "sym.csv"
    sym.symlink_to(log)
    hard = tmp_path / "hard.csv"
    os.link(log, hard)
    alias = tmp_path / "sub" / ".." / "v.tlog"
    (tmp_path / "sub").mkdir()
    before = sha(log)
    for out in (sym, hard, alias):
        p = onboard("replay", str(log), "--out", str(out))
        assert p.returncode == 2, (out, p.stderr)
        assert "LOG" in one_line(p.stderr)
    assert sha(log) == before


def test_two_outputs_cannot_share_a_file(log: Path, tmp_path: Path) -> None:
    f = tmp_path / "F"
    p = onboard("replay", str(log), "--out", str(f), "--jsonl", str(f))
    assert p.returncode == 2  # (before the fix: accepted, the two interleaved)
    line = one_line(p.stderr)
    assert "--out" in line and "--jsonl" in line
    assert not f.exists()
    p = onboard("replay", str(log), "--out", str(f), "--summary-json", str(f))
    assert p.returncode == 2 and "--summary-json" in one_line(p.stderr)
    p = onboard("replay", str(log), "--out", "-", "--jsonl", "-")
    assert p.returncode == 2 and "stdout" in one_line(p.stderr)
    # Two outputs to /dev/null destroy nothing: allowed.
    p = onboard("replay", str(log), "--out", "/dev/null", "--jsonl", "/dev/null")
    assert p.returncode == 0, p.stderr


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
@pytest.mark.parametrize("flag", ["--out", "--jsonl"])
def test_dev_full_is_exit_6_with_the_path_and_a_summary(flag: str, tmp_path: Path, box120_tlog: Path) -> None:
    LOG = box120_tlog
    summ = tmp_path / "s.json"
    p = onboard("replay", str(LOG), flag, "/dev/full", "--summary-json", str(summ))
    assert p.returncode == 6, p.stderr  # (before the fix: CSV exit 2 without the path)
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("python -m onboard: error:") and "/dev/full" in last
    s = json.loads(summ.read_text())
    assert s["exit_status"] == 6 and "/dev/full" in s["stopped_by"]


def test_disk_full_mid_run_leaves_whole_lines_and_a_summary(tmp_path: Path, box120_tlog: Path) -> None:
    LOG = box120_tlog
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    m = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if m.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {m.stderr.strip()}")
    try:
        for flag in ("--out", "--jsonl"):
            out = mnt / f"e.{flag[2:]}"
            summ = tmp_path / f"s{flag}.json"
            p = onboard("replay", str(LOG), flag, str(out), "--summary-json", str(summ))
            assert p.returncode == 6, p.stderr
            assert str(out) in p.stderr.strip().splitlines()[-1]
            data = out.read_bytes()
            assert data and data.endswith(b"\n")  # (before the fix: a partial last line)
            lines = data.decode().splitlines()
            s = json.loads(summ.read_text())  # (before the fix: not written)
            assert s["exit_status"] == 6
            if flag == "--out":
                assert lines[0].startswith("time_s,valid,")
                assert all(len(x.split(",")) == 12 for x in lines[1:])  # CSV v2
                rows = len(lines) - 1
            else:
                for x in lines:
                    json.loads(x)
                rows = len(lines)
            assert rows > 0
            assert s["rows_written"] == rows
            out.unlink()
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_line_output_cuts_a_failed_write_back_to_the_last_whole_line(tmp_path: Path) -> None:
    """The sink's own handling, without a full disk: RLIMIT_FSIZE makes the kernel write only
    the bytes under the limit (a short write), then EFBIG; the file must end at the last whole
    line. (In a child process: the limit and SIGXFSZ stay there.)"""
    code = r"""
import resource, signal, sys
from onboard.sinks.base import LineOutput
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))
out = LineOutput(sys.argv[1])
line = "x" * 99 + "\n"
n = 0
try:
    for _ in range(100):
        out.write(line * 3)
        n += 3
except OSError as exc:
    print(n, exc.errno, sys.argv[1] in str(exc))
out.close()
"""
    f = tmp_path / "o.txt"
    p = subprocess.run([PY, "-c", code, str(f)], cwd=REPO, capture_output=True, text=True, timeout=60)
    n, err, named = p.stdout.split()
    assert named == "True" and int(err) == 27  # EFBIG
    # 1000 bytes allowed: three writes of 300 (900 B) are whole, the fourth is cut back.
    assert int(n) == 9 and f.read_bytes() == (b"x" * 99 + b"\n") * 9


def test_summary_json_is_written_on_exits_3_and_4(tmp_path: Path) -> None:
    """An unusable gain (3) or log (4): --summary-json says so (before the fix: not written)."""
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a gain file")
    stand_in = tmp_path / "x.tlog"
    stand_in.write_bytes(b"\x00" * 100)
    for extra, status in ((["--gain", str(bad)], 3), ([], 4)):
        summ = tmp_path / f"s{status}.json"
        p = onboard("replay", str(stand_in), *extra, "--summary-json", str(summ))
        assert p.returncode == status, p.stderr
        s = json.loads(summ.read_text())
        assert s["exit_status"] == status and s["stopped_by"].startswith("error: ")
