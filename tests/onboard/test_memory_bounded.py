"""Issue #17 item 7 (bounded memory) and the COMMAND_ACK rate of item 9.

Attack (reproduced on the code before the fix): on concatenated logs the RateMeter window
stopped trimming when the receive clock went back: replay peak RSS 75 MB for 1 copy of a
120 s sitl tlog, 120 MB for 30 (``cat a.tlog a.tlog ... > big.tlog``), and the "last window"
rates read 30x the real ones. And the summary printed ``COMMAND_ACK 10027.3`` Hz for 5 acks:
4 intervals over 0.4 ms.

Expected values: the attack's own arithmetic. N copies of one log have N times its count of
each message; the last window holds the last copy's last 5 s only, so it reads the log's own
rate (100 Hz ATTITUDE in the sitl log); the mean over runs is (N·n - 1) / (N·span) → the
log's mean. RSS: measured in a child process (ru_maxrss) replaying 1, 10 and 30 copies; the
bound, 20 MB more for 30 copies than for 1, is under half of the 45 MB the attack grew (the
replay's Python heap is flat: tracemalloc gives 26.2 MB at the end for 1 and for 10 copies;
the few MB left are the allocator's).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.rates import MAX_WINDOW_SAMPLES, MIN_RATE_SPAN_S, RateMeter
from onboard.summary import format_summary

REPO = Path(__file__).resolve().parents[2]


def _samples(m: RateMeter, kind: str) -> int:
    return len(m._kinds[kind].times)


def test_rate_window_restarts_when_the_clock_goes_back() -> None:
    """30 copies of 60 s at 50 Hz, each on the same clock: the window holds 5 s of samples."""
    m = RateMeter(window_s=5.0)
    times = [k * 0.02 for k in range(3000)]  # 0 .. 59.98 s
    for _ in range(30):
        m.note_many("ATTITUDE", times)
    assert _samples(m, "ATTITUDE") <= 5.0 * 50 + 1  # (before: 30 copies' worth, 90 000)
    r = m.rates()["ATTITUDE"]
    assert r["count"] == 90_000
    assert r["window_hz"] == pytest.approx(50.0, rel=0.01)  # (before: 1500)
    # runs: 30 spans of 59.98 s: (90000 - 1) / (30 * 59.98)
    assert r["mean_hz"] == pytest.approx((90_000 - 1) / (30 * 59.98))
    assert m.restarts == 29
    one = RateMeter(window_s=5.0)  # note() one by one gives the same
    for _ in range(30):
        for t in times:
            one.note("ATTITUDE", t)
    assert one.rates() == m.rates()


def test_rate_window_is_capped_under_a_frozen_clock() -> None:
    m = RateMeter(window_s=5.0)
    m.note_many("X", [7.0] * (MAX_WINDOW_SAMPLES + 5000))
    assert _samples(m, "X") == MAX_WINDOW_SAMPLES
    assert m.count("X") == MAX_WINDOW_SAMPLES + 5000


def test_command_ack_burst_is_a_count_not_a_rate() -> None:
    """5 acks 0.1 ms apart (the attack: 4 / 0.0004 s = 10 000 Hz) in a 10 s run."""
    m = RateMeter(window_s=5.0)
    for k in range(500):
        m.note("ATTITUDE", k * 0.02)
    for k in range(5):
        m.note("COMMAND_ACK", 3.0 + k * 1e-4)
    r = m.rates()
    assert r["COMMAND_ACK"]["count"] == 5 and r["COMMAND_ACK"]["mean_hz"] is None
    assert r["ATTITUDE"]["mean_hz"] == pytest.approx(50.0)
    # Two samples MIN_RATE_SPAN_S apart are a rate again: 1 / span.
    m.note("HEARTBEAT", 0.0)
    m.note("HEARTBEAT", MIN_RATE_SPAN_S)
    assert m.rates()["HEARTBEAT"]["mean_hz"] == pytest.approx(1.0 / MIN_RATE_SPAN_S)
    text = format_summary({"mode": "replay", "input": "x", "stopped_by": "end of log", "elapsed_s": 1.0,
                           "rows_written": 0, "rows_valid": 0, "rows_invalid": 0, "records_in": 0,
                           "rates_hz": m.rates()})
    assert "COMMAND_ACK ×5" in text and "10000" not in text


def _peak_rss_kb(log: Path) -> int:
    code = ("import resource, sys\nfrom onboard.cli import main\n"
            "rc = main(['replay', sys.argv[1], '--out', '/dev/null'])\n"
            "print('RSS', rc, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", code, str(log)], cwd=REPO, capture_output=True,
                       text=True, timeout=300, env=env)
    line = [x for x in p.stdout.splitlines() if x.startswith("RSS")][-1]
    _, rc, kb = line.split()
    assert rc == "0", p.stderr
    return int(kb)


def test_replay_rss_is_flat_in_log_length(tmp_path: Path, box120_tlog: Path) -> None:
    data = box120_tlog.read_bytes()  # a 120 s sitl tlog (tests/conftest.py)
    rss = {}
    for n in (1, 10, 30):
        big = tmp_path / f"big{n}.tlog"
        with big.open("wb") as f:
            for _ in range(n):
                f.write(data)
        rss[n] = _peak_rss_kb(big)
        big.unlink()
    # (before the fix: 75 MB -> 120 MB from 1 to 30 copies)
    assert rss[30] - rss[1] < 20_000, rss
    assert rss[30] - rss[10] < 12_000, rss
