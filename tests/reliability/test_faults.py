"""Fault injection on the live path (issue #7 item 2): sitl (nonlinear MTD, light turbulence,
wind 3,-2,0 m/s, fixed seed) flies with one `--fault` and streams over UDP loopback, as fast as
it can, into `python -m onboard run` (a separate process, as `python -m sitl demo` does).

For every fault: the runtime never exits by itself (alive when the flight ends, exit 0 on
SIGTERM, no traceback), the CSV holds exactly one row per step taken (summary
`rows_written` == `estimator.steps` == CSV rows) and row times increase strictly. Then, per
fault:

* faults that lose data (link drop, stream stop, reboot, garbage, EKF reset): the rows inside
  the fault window are invalid with the reason named below, the first valid row comes within
  1 s of good data, and the wind estimate continues where it was (carried wind states: the
  first valid wind after the fault is within 1 m/s of the last one before it; a filter
  restarted from zero would be ~3.6 m/s off, the mean wind's magnitude);
* faults that lose nothing (duplicates, reordering, ignored rate requests): every row stays
  valid (the data is complete; invalidating it would throw good estimates away) and the fault
  is counted exactly (decoder counters against what the injector did, sitl/faults.py);
* throttling: rows inside the window are valid or "stale: ..." (the estimator's stale limit
  follows a stream's measured period, onboard/estimator.py), valid within 1 s after it, and
  every frame the injector withheld is counted as lost by the decoder.

Expected values come from the fault's definition in sitl/faults.py (start, duration, what is
sent) and the estimator's documented behaviour (onboard/estimator.py module docstring).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from sitl.demo import _free_udp_port, _wait_listening
from sitl.faults import parse_faults
from sitl.scenario import FlightConfig, FlightSummary, fly, message_ids

REPO = Path(__file__).resolve().parents[2]
NOMINAL_GAIN = REPO / "onboard" / "data" / "mtd_nominal.npz"
DURATION_S = 20.0
T_FAULT = 8.0
D_FAULT = 3.0
PERIOD_S = 0.02  # the shipped gains' 50 Hz step
RECOVERY_S = 1.0  # issue #7: valid estimates within 1 s of good data
CARRY_TOL_MPS = 1.0

pytestmark = [pytest.mark.network, pytest.mark.slow]


@dataclass
class Run:
    rows: list[dict[str, str]]
    summary: dict[str, Any]
    flight: FlightSummary
    alive_at_end: bool
    returncode: int
    stderr: str

    def t(self, r: dict[str, str]) -> float:
        return float(r["time_s"])

    def wind(self, r: dict[str, str]) -> tuple[float, float, float]:
        return (float(r["wind_n"]), float(r["wind_e"]), float(r["wind_d"]))


def fly_into_runtime(tmp_path: Path, faults: list[str], *, duration_s: float = DURATION_S,
                     extra: tuple[str, ...] = ()) -> Run:
    port = _free_udp_port()
    out, summ = tmp_path / "est.csv", tmp_path / "summary.json"
    cmd = [sys.executable, "-m", "onboard", "run", "--connect", f"udpin:127.0.0.1:{port}",
           "--gain", str(NOMINAL_GAIN), "--out", str(out), "--summary-json", str(summ), *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        _wait_listening(proc, port, 30.0)
        cfg = FlightConfig(scenario="passes", seed=3, duration_s=duration_s, turbulence="light",
                           wind_ned_mps=(3.0, -2.0, 0.0), udp_target=("127.0.0.1", port),
                           faults=parse_faults(faults, message_ids()))
        flight = fly(cfg)
        # Drain: until the CSV has not grown for 1 s.
        last, still = -1, time.monotonic()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            n = out.stat().st_size if out.exists() else 0
            if n != last:
                last, still = n, time.monotonic()
            elif time.monotonic() - still > 1.0:
                break
            time.sleep(0.05)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return Run(rows, json.loads(summ.read_text()), flight, alive, proc.returncode, err)


def check_common(run: Run) -> None:
    assert run.alive_at_end, run.stderr
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    s = run.summary
    assert s["stopped_by"] == "signal SIGTERM"
    assert len(run.rows) == s["rows_written"] == s["estimator"]["steps"]
    times = [run.t(r) for r in run.rows]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert all(r["reason"] for r in run.rows if r["valid"] == "0")  # never invalid without a reason
    assert s["drops"]["intake_records"] == 0


def window(run: Run, a: float, b: float) -> list[dict[str, str]]:
    return [r for r in run.rows if a <= run.t(r) <= b]


def check_outage(run: Run, start: float, end: float, reason: str) -> None:
    """Invalid with `reason` from one stale limit after `start` to `end`; valid within 1 s
    after `end`; the wind carried across."""
    inside = window(run, start + 0.15, end - PERIOD_S / 2)
    assert inside, "no rows inside the fault window"
    assert all(r["valid"] == "0" and r["reason"].startswith(reason) for r in inside), \
        {r["reason"] for r in inside}
    check_recovery(run, start, end)


def check_recovery(run: Run, start: float, end: float, *, carried: bool = True) -> None:
    before = [r for r in run.rows if run.t(r) < start and r["valid"] == "1"]
    after = [r for r in run.rows if run.t(r) >= end and r["valid"] == "1"]
    assert before and after
    assert run.t(after[0]) - end <= RECOVERY_S + 1e-6, (run.t(after[0]), end)
    w0, w1 = run.wind(before[-1]), run.wind(after[0])
    if carried:
        assert math.dist(w0, w1) < CARRY_TOL_MPS, (w0, w1)
    assert all(r["valid"] == "1" for r in window(run, run.t(after[0]), DURATION_S - 1.0))


def test_link_drop(tmp_path: Path) -> None:
    """Nothing sent for 3 s: on the autopilot clock the outage's steps are written when data
    comes back, invalid 'stale: attitude' (the fastest stream goes stale first)."""
    run = fly_into_runtime(tmp_path, [f"link-drop@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    assert run.flight.faults["dropped"] > 0
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "stale: attitude")


def test_stream_stop_with_heartbeat(tmp_path: Path) -> None:
    """LOCAL_POSITION_NED stops for 3 s while HEARTBEAT and attitude go on: 'stale: position';
    the decoder counts exactly the withheld frames as lost (sequence numbers)."""
    run = fly_into_runtime(tmp_path, [f"stream-stop@{T_FAULT}:{D_FAULT}:LOCAL_POSITION_NED"])
    check_common(run)
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "stale: position")
    assert run.summary["source"]["decoder"]["lost"] == run.flight.faults["dropped"]
    assert run.summary["rates_hz"]["HEARTBEAT"]["count"] >= DURATION_S * 0.5


def test_duplicated_packets(tmp_path: Path) -> None:
    """Every frame twice for 3 s: nothing is lost, so every row stays valid; the decoder
    counts each repeat as a duplicate and the estimator drops the repeated samples."""
    run = fly_into_runtime(tmp_path, [f"duplicate@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    dec = run.summary["source"]["decoder"]
    assert dec["duplicate"] == run.flight.faults["duplicated"] > 0
    assert run.summary["estimator"]["duplicates"] > 0
    assert all(r["valid"] == "1" for r in window(run, 1.0, DURATION_S - 1.0))


def test_reordered_packets(tmp_path: Path) -> None:
    """Consecutive frames of each message swapped for 3 s: the late (older) samples are
    dropped by the estimator, the rest stays valid (each stream still arrives at >= half rate,
    inside its stale limit)."""
    run = fly_into_runtime(tmp_path, [f"reorder@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    assert run.flight.faults["reordered"] > 0
    assert run.summary["source"]["decoder"]["reordered"] > 0
    assert run.summary["estimator"]["reordered"] > 0
    assert all(r["valid"] == "1" for r in window(run, 1.0, DURATION_S - 1.0))


def test_autopilot_reboot(tmp_path: Path) -> None:
    """Silent 3 s, then boot time and sequence numbers from 0: the estimator detects the
    backwards clock, writes the outage's steps as 'autopilot reboot' rows (run clock carried
    on the receive clock), then valid within 1 s of the first data, wind carried."""
    run = fly_into_runtime(tmp_path, [f"reboot@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    est = run.summary["estimator"]
    assert est["reboots"] == 1
    reboot_rows = [i for i, r in enumerate(run.rows) if r["reason"].startswith("autopilot reboot")]
    assert reboot_rows and reboot_rows == list(range(reboot_rows[0], reboot_rows[-1] + 1))
    first = run.rows[reboot_rows[0]]
    # The last step before the outage is at T_FAULT (the autopilot's clock before the reboot).
    assert abs(run.t(first) - (T_FAULT + PERIOD_S)) <= 2 * PERIOD_S
    resume = run.t(run.rows[reboot_rows[-1] + 1])  # first step on the new boot clock
    check_recovery(run, run.t(first), resume)
    assert run.summary["source"]["decoder"]["seq_reset"] + run.summary["source"]["decoder"]["lost"] >= 1


def test_ekf_reset(tmp_path: Path) -> None:
    """Position +30 m north and yaw +5 deg at once: one 'EKF reset' row, a new segment after
    settling (0.5 s), valid within 1 s, wind carried."""
    run = fly_into_runtime(tmp_path, [f"ekf-reset@{T_FAULT}"])
    check_common(run)
    resets = [r for r in run.rows if r["reason"].startswith("EKF reset")]
    assert resets and all(abs(run.t(r) - T_FAULT) <= 0.1 for r in resets)
    assert any("position jumped 30.0 m" in r["reason"] for r in resets)
    check_recovery(run, T_FAULT, T_FAULT + PERIOD_S)


def test_ekf_yaw_reset_only(tmp_path: Path) -> None:
    """A yaw-only EKF reset (5 deg, the quaternion with it) is detected from the yaw step
    that the body rates do not explain."""
    run = fly_into_runtime(tmp_path, [f"ekf-reset@{T_FAULT}:0,0,5"])
    check_common(run)
    resets = [r for r in run.rows if r["reason"].startswith("EKF reset")]
    yaw = [float(r["reason"].split("yaw jumped ")[1].split(" deg")[0]) for r in resets
           if "yaw jumped" in r["reason"]]
    # 5 deg injected; the detector subtracts the body rates' yaw over dt (small in straight flight)
    assert yaw and abs(yaw[0] - 5.0) <= 0.5, [r["reason"] for r in resets]
    check_recovery(run, T_FAULT, T_FAULT + PERIOD_S)


def test_rate_requests_ignored(tmp_path: Path) -> None:
    """SET_MESSAGE_INTERVAL acknowledged but without effect: ATTITUDE stays at sitl's default
    100 Hz instead of the 50 Hz asked; the runtime steps at its own 50 Hz and stays valid."""
    run = fly_into_runtime(tmp_path, ["rates-ignored"])
    check_common(run)
    src = run.summary["source"]
    assert src["request_acks"].get("accepted", 0) >= 4
    assert src["requests"]["ATTITUDE"]["rate_hz"] == 50.0
    n_att = src["msg_counts"]["ATTITUDE"]
    assert abs(n_att - 100.0 * DURATION_S) <= 5  # the default rate, not the 50 Hz requested
    assert all(r["valid"] == "1" for r in window(run, 1.0, DURATION_S - 1.0))


def test_throttled_streams(tmp_path: Path) -> None:
    """Every stream but HEARTBEAT decimated by 5 for 3 s (ATTITUDE 20 Hz, SERVO_OUTPUT_RAW
    2 Hz): rows inside are valid or 'stale: ...'; valid within 1 s after; the decoder counts
    every withheld frame as lost. Not asserted: that the wind is unchanged across the window:
    the estimator keeps stepping on the slower streams (by design: it serves real logs whose
    streams run at 2.5-4 Hz, onboard/estimator.py stale limits), and the estimate drifts
    (1.3 m/s over the 3 s in this flight; RELIABILITY.md)."""
    run = fly_into_runtime(tmp_path, [f"throttle@{T_FAULT}:{D_FAULT}:5"])
    check_common(run)
    inside = window(run, T_FAULT, T_FAULT + D_FAULT)
    assert any(r["valid"] == "0" for r in inside)  # the slower rate shows as stale first
    assert all(r["valid"] == "1" or r["reason"].startswith("stale:") for r in inside)
    assert run.summary["source"]["decoder"]["lost"] == run.flight.faults["throttled"] > 0
    check_recovery(run, T_FAULT, T_FAULT + D_FAULT, carried=False)


def test_garbage_burst(tmp_path: Path) -> None:
    """3 s of garbled frames plus junk with start markers: no frame is invented (every
    injected byte is discarded as junk), rows inside are 'stale: attitude', recovery within
    1 s, wind carried."""
    run = fly_into_runtime(tmp_path, [f"garbage@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    dec = run.summary["source"]["decoder"]
    assert dec["junk_bytes"] == run.flight.faults["junk_bytes"] > 0
    assert dec["bad_crc"] + dec["bad_data"] + dec["unknown_msgid"] > 0
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "stale: attitude")
