"""``python -m onboard``: exit statuses, one-line errors, replay of logs, a live run over UDP
loopback stopped by SIGTERM or --duration, the config file, and import lightness.

Expected values: the exit statuses documented in onboard/errors.py and the --help text;
rows equal to the estimator fed the same records directly (tests/onboard/test_pipeline.py
helpers); the CSV header of the issue; WIND_COV mapping from onboard/mavlink/encode.py.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from onboard.gain_file import GainFile
from tests.onboard import test_pipeline as tp
from tests.onboard.test_pipeline import FakeAutopilot, direct_rows, make_flight

# Session fixtures shared with test_pipeline (one gain synthesis per session).
nominal_gain_path = tp.nominal_gain_path
gain = tp.gain

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
HEADER = ("time_s,valid,wind_n,wind_e,wind_d,var_n,var_e,var_d,reason,"  # CSV version 2
          "var_total_n,var_total_e,var_total_d")
HEAVY = ("scipy", "cvxpy", "offline_synth", "sitl", "rerun", "mavsdk", "pyulog")


def onboard(*args: str, timeout: float = 120, **kw: Any) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PY, "-m", "onboard", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, **kw)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _close(a: str, b: str, tol: float = 1e-9) -> bool:
    x, y = float(a), float(b)
    return (math.isnan(x) and math.isnan(y)) or abs(x - y) <= tol


def assert_same_csv(a: list[dict[str, str]], b: list[dict[str, str]]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra["valid"] == rb["valid"] and ra["reason"] == rb["reason"]
        for k in ("time_s", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d"):
            assert _close(ra[k], rb[k]), (k, ra, rb)


def one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


# ---------------------------------------------------------------------------- errors
def test_unknown_option_exit_2() -> None:
    r = onboard("replay", "--bogus", "x.tlog")
    assert r.returncode == 2
    assert "--bogus" in one_line_error(r.stderr)


def test_no_command_and_help() -> None:
    r = onboard()
    assert r.returncode == 2
    h = onboard("--help")
    assert h.returncode == 0 and "exit status" in h.stdout
    for cmd in ("replay", "run"):
        h = onboard(cmd, "--help")
        assert h.returncode == 0
        assert "exit status" in h.stdout and " 3 " in h.stdout and " 4 " in h.stdout


def test_bad_gain_path_exit_3(tmp_path: Path) -> None:
    log = tmp_path / "x.tlog"
    log.write_bytes(b"\x00" * 10)
    r = onboard("replay", str(log), "--gain", str(tmp_path / "missing.npz"))
    assert r.returncode == 3
    assert "missing.npz" in one_line_error(r.stderr)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    r = onboard("replay", str(log), "--gain", str(bad))
    assert r.returncode == 3
    one_line_error(r.stderr)


def test_bad_log_exit_4(tmp_path: Path, nominal_gain_path: Path) -> None:
    g = str(nominal_gain_path)
    for name, content in (("missing.tlog", None), ("empty.tlog", b""), ("junk.tlog", os.urandom(4000)),
                          ("junk.ulg", b"ULog\x01\x12\x35" + b"\x00" * 20)):
        p = tmp_path / name
        if content is not None:
            p.write_bytes(content)
        out = tmp_path / f"{name}.csv"
        r = onboard("replay", str(p), "--gain", g, "--out", str(out))
        assert r.returncode == 4, (name, r.stderr)
        assert name in one_line_error(r.stderr)
        assert not out.exists()  # inputs are checked before any output is created


def test_bad_output_dir_exit_2(tmp_path: Path, nominal_gain_path: Path, gain: GainFile) -> None:
    log = tmp_path / "f.tlog"
    make_flight(gain, 1.0).write_tlog(log)
    r = onboard("replay", str(log), "--gain", str(nominal_gain_path), "--out",
                str(tmp_path / "no" / "such" / "dir.csv"))
    assert r.returncode == 2
    one_line_error(r.stderr)


def test_shipped_gain_default(tmp_path: Path, gain: GainFile) -> None:
    """Without --gain the shipped onboard/data/mtd_gpc.npz is used; while it is not there
    (before the lead generates it) the error is exit 3, one line, naming the file."""
    log = tmp_path / "f.tlog"
    make_flight(gain, 1.0).write_tlog(log)
    shipped = REPO / "onboard" / "data" / "mtd_gpc.npz"
    r = onboard("replay", str(log), "--out", str(tmp_path / "o.csv"))
    if shipped.is_file():
        assert r.returncode == 0, r.stderr
    else:
        assert r.returncode == 3
        assert "mtd_gpc.npz" in one_line_error(r.stderr)


# ---------------------------------------------------------------------------- replay
def test_replay_csv_equals_direct_estimator(tmp_path: Path, nominal_gain_path: Path,
                                            gain: GainFile) -> None:
    """CSV from the CLI = the estimator's rows; JSONL too; --out - goes to stdout with the
    summary on stderr; the summary JSON counts match. (The CLI takes the tlog's clean stretches
    as columns, whose filter steps are batched: equal to rounding, 1e-12 here on winds of a
    few m/s; the issue's "same estimates" is 1e-9. Times, validity and reasons: exactly.)"""
    log = tmp_path / "f.tlog"
    make_flight(gain, 8.0).write_tlog(log)
    ref = direct_rows(gain, log)
    out, js, summ = tmp_path / "e.csv", tmp_path / "e.jsonl", tmp_path / "s.json"
    r = onboard("replay", str(log), "--gain", str(nominal_gain_path), "--out", str(out),
                "--jsonl", str(js), "--summary-json", str(summ))
    assert r.returncode == 0, r.stderr
    assert out.read_text().splitlines()[0] == HEADER
    rows = read_csv(out)
    assert len(rows) == len(ref)
    for row, rr in zip(rows, ref):
        assert (row["valid"] == "1") == rr.valid and row["reason"] == rr.reason
        assert _close(row["time_s"], repr(rr.time_s), 0.0)
        assert _close(row["wind_n"], repr(float(rr.wind_ned_mps[0])), 1e-12)
        assert _close(row["var_e"], repr(float(rr.var_ned_m2ps2[1])), 1e-12)
    assert len(js.read_text().splitlines()) == len(ref)
    s = json.loads(summ.read_text())
    assert s["rows_written"] == len(ref) and s["rows_valid"] == sum(r.valid for r in ref)
    assert "rows written" in r.stderr
    r2 = onboard("replay", str(log), "--gain", str(nominal_gain_path), "--out", "-")
    assert r2.returncode == 0
    assert r2.stdout == out.read_text()
    assert "rows written" in r2.stderr and HEADER not in r2.stderr


# `replay --rerun x.rrd` reading back (entity paths, row counts, times, values):
# tests/onboard/test_rerun.py.


def _real_logs() -> list[Path]:
    d = REPO / ".." / "shared" / "data" / "real"
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.suffix in (".tlog", ".ulg"))


@pytest.mark.parametrize("log", _real_logs() or [None], ids=lambda p: p.name if p else "absent")
def test_replay_real_logs(log: Path | None, tmp_path: Path, nominal_gain_path: Path) -> None:
    """Every real log in ../shared/data/real: exit 0, one row per filter step (times on the
    50 Hz grid, steps skipped only across long gaps, as the estimator counts them), and
    every invalid row says why; no valid row at all comes with a warning."""
    if log is None:
        pytest.skip("../shared/data/real is absent (as in a user's clone)")
    out, summ = tmp_path / "e.csv", tmp_path / "s.json"
    r = onboard("replay", str(log), "--gain", str(nominal_gain_path), "--out", str(out),
                "--summary-json", str(summ), timeout=600)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rows = read_csv(out)
    s = json.loads(summ.read_text())
    assert len(rows) == s["rows_written"] == s["estimator"]["steps"] > 0
    period = 1 / 50.0
    times = [float(x["time_s"]) for x in rows]
    for a, b in itertools.pairwise(times):
        k = (b - a) / period
        assert b > a and abs(k - round(k)) < 1e-6
    for x in rows:
        if x["valid"] == "0":
            assert x["reason"].strip()
    if s["rows_valid"] == 0:
        assert "warning" in r.stderr


# ---------------------------------------------------------------------------- live run
def _start_run(*args: str) -> tuple[subprocess.Popen[str], int]:
    """Start `run` on udpin:127.0.0.1:0 and read the port it bound from its stderr."""
    p = subprocess.Popen([PY, "-m", "onboard", "run", "--connect", "udpin:127.0.0.1:0", *args],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        if not line:
            break
        if "listening on udpin:" in line:
            return p, int(line.strip().rsplit(":", 1)[1])
    p.kill()
    raise AssertionError(f"run did not start: {p.communicate()}")


def _count_lines(path: Path) -> int:
    try:
        return len(path.read_text().splitlines())
    except FileNotFoundError:
        return 0


@pytest.mark.network
def test_live_run_sigterm_same_rows_as_replay_and_wind_cov(tmp_path: Path, nominal_gain_path: Path,
                                                          gain: GainFile) -> None:
    """A live run over UDP loopback, stopped by SIGTERM once every row is written: exit 0,
    the CSV equals `replay` of the bytes sent (1e-9), the autopilot got the stream
    requests, and WIND_COV arrives with the configured sysid/compid, one per valid row."""
    flight = make_flight(gain, 8.0)
    wc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wc.bind(("127.0.0.1", 0))
    wc.settimeout(0.2)
    collected: list[Any] = []
    stop_collecting = threading.Event()

    def collect() -> None:
        parser = mav2.MAVLink(None)
        while not stop_collecting.is_set():
            try:
                data = wc.recv(4096)
            except (TimeoutError, OSError):
                continue
            collected.extend(parser.parse_buffer(data) or [])

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    out, summ = tmp_path / "live.csv", tmp_path / "s.json"
    # (the convergence gate off: an 8 s flight does not converge from the 10 m/s wind prior)
    proc, port = _start_run("--gain", str(nominal_gain_path), "--out", str(out),
                            "--summary-json", str(summ), "--no-convergence-gate",
                            "--wind-cov", f"udpout:127.0.0.1:{wc.getsockname()[1]}",
                            "--wind-cov-sysid", "7", "--wind-cov-compid", "158")
    ap = FakeAutopilot(flight, ("127.0.0.1", port)).start()
    try:
        assert ap.done.wait(60)
        rec = tmp_path / "sent.tlog"
        ap.recording().write_tlog(rec)
        ref_out = tmp_path / "replay.csv"
        r = onboard("replay", str(rec), "--gain", str(nominal_gain_path), "--out", str(ref_out),
                    "--no-convergence-gate")
        assert r.returncode == 0, r.stderr
        want = _count_lines(ref_out)
        deadline = time.monotonic() + 30
        while _count_lines(out) < want and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        ap.join()
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.3)
        stop_collecting.set()
    assert proc.returncode == 0, err
    assert "signal SIGTERM" in err and "Traceback" not in err
    assert_same_csv(read_csv(out), read_csv(ref_out))
    s = json.loads(summ.read_text())
    assert s["stopped_by"] == "signal SIGTERM"
    assert set(s["source"]["requests"]) == {"ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "HEARTBEAT"}
    assert {int(c.param1) for c in ap.commands if c.command == 511} == {30, 32, 36, 0}
    n_valid = sum(1 for x in read_csv(out) if x["valid"] == "1")
    assert n_valid > 0
    collector.join(5)
    wc.close()
    got = [m for m in collected if m.get_type() == "WIND_COV"]
    st = s["sinks"][next(k for k in s["sinks"] if k.startswith("wind_cov"))]
    assert st["dropped"] == 0 and st["error"] is None
    assert len(got) == n_valid  # invalid rows are not sent (onboard/sinks/mavlink_sink.py)
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (7, 158) for m in got)


@pytest.mark.network
def test_live_run_duration_stops(tmp_path: Path, nominal_gain_path: Path) -> None:
    """--duration 1 with nobody sending: exit 0, summary says why, CSV has its header."""
    out, summ = tmp_path / "e.csv", tmp_path / "s.json"
    r = onboard("run", "--connect", "udpin:127.0.0.1:0", "--gain", str(nominal_gain_path),
                "--out", str(out), "--duration", "1", "--summary-json", str(summ), timeout=60)
    assert r.returncode == 0, r.stderr
    assert json.loads(summ.read_text())["stopped_by"] == "duration reached"
    assert out.read_text().splitlines() == [HEADER]


@pytest.mark.network
def test_run_via_mavsdk_duration_clean_exit(tmp_path: Path, nominal_gain_path: Path) -> None:
    """--via mavsdk with nobody sending, --duration 1.5: exit 0 (MAVSDK torn down without a
    crash while its autopilot discovery is still waiting), stdout holds only the CSV
    (MAVSDK's own log lines must not reach it)."""
    pytest.importorskip("mavsdk")
    from tests.onboard.test_pipeline import _free_udp_port

    r = onboard("run", "--connect", f"udpin:127.0.0.1:{_free_udp_port()}", "--via", "mavsdk",
                "--gain", str(nominal_gain_path), "--out", "-", "--duration", "1.5", timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [HEADER]
    assert "via mavsdk" in r.stderr and "duration reached" in r.stderr


def test_run_needs_connect_and_bad_url(nominal_gain_path: Path) -> None:
    r = onboard("run", "--gain", str(nominal_gain_path))
    assert r.returncode == 2 and "--connect" in one_line_error(r.stderr)
    r = onboard("run", "--connect", "bogus:1", "--gain", str(nominal_gain_path))
    assert r.returncode == 2 and "bogus:1" in one_line_error(r.stderr)
    r = onboard("run", "--connect", "udpin:127.0.0.1:0", "--duration", "-3", "--gain",
                str(nominal_gain_path))
    assert r.returncode == 2
    one_line_error(r.stderr)


@pytest.mark.network
def test_run_port_in_use_exit_5(nominal_gain_path: Path) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    try:
        r = onboard("run", "--connect", f"udpin:127.0.0.1:{holder.getsockname()[1]}", "--gain",
                    str(nominal_gain_path), "--out", os.devnull, "--duration", "5")
    finally:
        holder.close()
    assert r.returncode == 5
    assert "cannot listen" in one_line_error(r.stderr)


def test_run_tcp_refused_exit_5(nominal_gain_path: Path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    r = onboard("run", "--connect", f"tcp:127.0.0.1:{port}", "--gain", str(nominal_gain_path),
                "--out", os.devnull, "--duration", "5")
    assert r.returncode == 5
    one_line_error(r.stderr)


# ---------------------------------------------------------------------------- config
def test_config_file_and_overrides(tmp_path: Path, nominal_gain_path: Path, gain: GainFile) -> None:
    """Settings from TOML (relative paths from the file's directory); a flag overrides it;
    an unknown key or a wrong type is exit 2 naming the key."""
    log = tmp_path / "f.tlog"
    make_flight(gain, 2.0).write_tlog(log)
    cfgdir = tmp_path / "etc"
    cfgdir.mkdir()
    (cfgdir / "g.npz").write_bytes(nominal_gain_path.read_bytes())
    cfg = cfgdir / "onboard.toml"
    cfg.write_text('gain = "g.npz"\n[output]\ncsv = "from_config.csv"\n'
                   '[estimator]\nmax_bank_deg = 10.0\n')
    r = onboard("replay", str(log), "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert (cfgdir / "from_config.csv").read_text().splitlines()[0] == HEADER
    over = tmp_path / "flag.csv"
    r = onboard("replay", str(log), "--config", str(cfg), "--out", str(over))
    assert r.returncode == 0 and over.is_file()
    for text, key in (('[output]\ncsvv = "x"\n', "output.csvv"), ('duration_s = "long"\n', "duration_s"),
                      ('[link]\nvia = "carrier pigeon"\n', "link.via"), ("[output\n", "bad TOML"),
                      ('[queues]\nsink_rows = 0\n', "queues.sink_rows")):
        cfg.write_text(text)
        r = onboard("replay", str(log), "--config", str(cfg))
        assert r.returncode == 2, text
        assert key in one_line_error(r.stderr)


def test_config_module_types() -> None:
    from onboard.config import estimator_config, load_config, with_overrides
    from onboard.errors import ConfigError

    c = with_overrides(load_config(None), {"output.csv": "a.csv", "link.connect": "udpin::1",
                                           "estimator.max_bank_deg": 10.0, "duration_s": 0.0})
    assert c.output.csv == "a.csv" and c.duration_s is None
    ec = estimator_config(c.estimator)
    assert ec.envelope.max_bank_rad == pytest.approx(math.radians(10.0))
    with pytest.raises(ConfigError, match="nope"):
        with_overrides(c, {"output.nope": 1})
    example = REPO / "deploy" / "onboard.example.toml"
    e = load_config(example)  # the shipped example is valid
    assert e.link.connect and e.output.wind_cov


# ---------------------------------------------------------------------------- import lightness
def _imported(args: list[str]) -> set[str]:
    r = subprocess.run([PY, "-X", "importtime", "-m", "onboard", *args], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    mods = set()
    for line in r.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            name = line.rsplit("|", 1)[1].strip()
            mods.add(name.split(".")[0])
    assert mods, r.stderr[-500:]
    return mods


def test_import_lightness(tmp_path: Path, nominal_gain_path: Path, gain: GainFile) -> None:
    """--help and a tlog replay import none of scipy, cvxpy, offline_synth, sitl, rerun,
    mavsdk, pyulog (python -X importtime lists every module imported)."""
    assert not (_imported(["--help"]) & set(HEAVY))
    log = tmp_path / "f.tlog"
    make_flight(gain, 1.0).write_tlog(log)
    mods = _imported(["replay", str(log), "--gain", str(nominal_gain_path), "--out", os.devnull])
    assert "numpy" in mods and "pymavlink" in mods
    assert not (mods & set(HEAVY)), mods & set(HEAVY)
