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
* a link that duplicates or reorders (onboard/stream_health.py: more than 10 % of a stream's
  samples in its window dropped as duplicate or late): rows inside are invalid "link: ...",
  valid within 1 s after, wind carried, and the fault counted exactly (decoder counters
  against what the injector did, sitl/faults.py);
* throttling: rows inside are invalid "rate: ..." (a stream below half the rate the runtime
  requested, judged over its window: one window, 0.5 s, to detect) or "stale: ...", valid
  within 1 s after, wind carried, and every withheld frame counted as lost by the decoder;
* ignored rate requests: invalid "rate: ..." for as long as a stream runs below half the rate
  requested (here the whole flight); when the autopilot's own rates cover the request, the
  rows stay valid (nothing is missing).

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

from onboard.sources.tlog import TlogReader
from sitl.demo import _free_udp_port, _wait_listening
from sitl.faults import parse_faults
from sitl.scenario import FlightConfig, FlightSummary, fly, message_ids

REPO = Path(__file__).resolve().parents[2]
# The nominal gain with the airspeed: its filter starts at the wind triangle and converges in
# seconds (issue #14); the no-airspeed one starts from the 10 m/s prior and would not be valid
# before these 20 s flights' faults at 8 s.
NOMINAL_GAIN = REPO / "onboard" / "data" / "mtd_nominal_va.npz"
DURATION_S = 20.0
T_FAULT = 8.0
D_FAULT = 3.0
PERIOD_S = 0.02  # the shipped gains' 50 Hz step
RECOVERY_S = 1.0  # issue #7: the filter runs again within 1 s of good data
# issue #14 item 4: after a gap a row is valid only once the total horizontal 1-σ is back
# under the gate's limit (the gap grew the wind part, the rigid-body states restarted); with
# the wind carried across these 0.02-3 s faults that took 0.4-1.2 s more (measured on these
# flights, light turbulence), so: valid within 3 s, "converging" rows in between.
CONVERGED_S = 3.0
ONSET_S = 0.5  # the rate check's window at 50 Hz (onboard/stream_health.py, rate_window_s)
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
                     extra: tuple[str, ...] = (), tlog: bool = False) -> Run:
    """Fly with `faults` into a live runtime; `tlog`: also record what went over the link
    (sitl writes the tlog after the fault injector) to tmp_path/flight.tlog."""
    port = _free_udp_port()
    out, summ = tmp_path / "est.csv", tmp_path / "summary.json"
    tlog_path = str(tmp_path / "flight.tlog") if tlog else None
    cmd = [sys.executable, "-m", "onboard", "run", "--connect", f"udpin:127.0.0.1:{port}",
           "--gain", str(NOMINAL_GAIN), "--out", str(out), "--summary-json", str(summ), *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        _wait_listening(proc, port, 30.0)
        cfg = FlightConfig(scenario="passes", seed=3, duration_s=duration_s, turbulence="light",
                           wind_ned_mps=(3.0, -2.0, 0.0), udp_target=("127.0.0.1", port),
                           faults=parse_faults(faults, message_ids()), tlog_path=tlog_path)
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


def tlog_sequence_numbers(path: Path) -> list[int]:
    """The MAVLink 2 sequence number (header byte 4) of every frame of a sitl tlog, in order
    (sitl/tlog.py: an 8-byte timestamp before each frame; sitl sends unsigned MAVLink 2, so a
    frame is 10 header + LEN payload + 2 CRC bytes)."""
    data = path.read_bytes()
    seqs: list[int] = []
    i = 0
    while i < len(data):
        frame = data[i + 8:]
        assert frame[0] == 0xFD and frame[2] & 0x01 == 0, "not an unsigned MAVLink 2 frame"
        seqs.append(frame[4])
        i += 8 + 10 + frame[1] + 2
    assert i == len(data)
    return seqs


def expected_seq_counts_after_restart(last_seq: int) -> dict[str, int]:
    """What onboard's sequence tracker counts (onboard/mavlink/decode.py, `_SeqTracker`) when a
    sender's numbering goes ..., last_seq, 0, 1, 2, ... with nothing else missing: the forward
    gap to 0 is (0 - last_seq - 1) mod 256; under 128 it is that many frames `lost`; otherwise
    0, 1, 2 are "behind" frames, three in a row mean a restart: one `seq_reset`, the two
    provisional duplicates un-counted."""
    gap = (0 - last_seq - 1) % 256
    if gap < 128:
        return {"seq_reset": 0, "lost": gap, "duplicate": 0, "reordered": 0}
    return {"seq_reset": 1, "lost": 0, "duplicate": 0, "reordered": 0}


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


def _stepped(r: dict[str, str]) -> bool:
    """A filter step's row: valid, or still converging (its wind written, not promised)."""
    return r["valid"] == "1" or r["reason"].startswith("converging")


def check_recovery(run: Run, start: float, end: float, *, carried: bool = True) -> None:
    before = [r for r in run.rows if run.t(r) < start and r["valid"] == "1"]
    stepped = [r for r in run.rows if run.t(r) >= end and _stepped(r)]
    after = [r for r in run.rows if run.t(r) >= end and r["valid"] == "1"]
    assert before and stepped and after
    assert run.t(stepped[0]) - end <= RECOVERY_S + 1e-6, (run.t(stepped[0]), end)
    assert run.t(after[0]) - end <= CONVERGED_S + 1e-6, (run.t(after[0]), end)
    w0, w1 = run.wind(before[-1]), run.wind(stepped[0])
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
    """Every frame twice for 3 s: half of each stream's samples are repeats, so the rows are
    invalid "link: ... duplicated or reordered" while it lasts; the decoder counts each repeat
    as a duplicate; valid within 1 s after, wind carried."""
    run = fly_into_runtime(tmp_path, [f"duplicate@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    dec = run.summary["source"]["decoder"]
    assert dec["duplicate"] == run.flight.faults["duplicated"] > 0
    assert run.summary["estimator"]["duplicates"] > 0
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "link: ")


def test_reordered_packets(tmp_path: Path) -> None:
    """Consecutive frames of each message swapped for 3 s: the late (older) half of the
    samples are dropped, the rows are invalid "link: ..." while it lasts; valid within 1 s
    after, wind carried."""
    run = fly_into_runtime(tmp_path, [f"reorder@{T_FAULT}:{D_FAULT}"])
    check_common(run)
    assert run.flight.faults["reordered"] > 0
    assert run.summary["source"]["decoder"]["reordered"] > 0
    assert run.summary["estimator"]["reordered"] > 0
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "link: ")


def test_autopilot_reboot(tmp_path: Path) -> None:
    """Silent 3 s, then boot time and sequence numbers from 0: the estimator detects the
    backwards clock, writes the outage's steps as 'autopilot reboot' rows (run clock carried
    on the receive clock), then valid within 1 s of the first data, wind carried."""
    run = fly_into_runtime(tmp_path, [f"reboot@{T_FAULT}:{D_FAULT}"], tlog=True)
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
    # The fault's definition (sitl/faults.py, reboot@T:D): silent for D s, then the sequence
    # numbers restart at 0, once. The tlog (written after the injector) shows exactly one break
    # in the numbering, from the last frame before the outage to 0 (the frames withheld while
    # silent used up numbers, but the restart comes right after them). The decoder's counts
    # then follow from that last number (expected_seq_counts_after_restart); nothing else is
    # lost on loopback.
    seqs = tlog_sequence_numbers(tmp_path / "flight.tlog")
    breaks = [k for k in range(1, len(seqs)) if seqs[k] != (seqs[k - 1] + 1) % 256]
    assert len(breaks) == 1 and seqs[breaks[0]] == 0, breaks
    assert run.flight.faults["reboots"] == 1 and run.flight.faults["dropped"] > 0
    dec = run.summary["source"]["decoder"]
    expected = expected_seq_counts_after_restart(seqs[breaks[0] - 1])
    assert {k: dec[k] for k in expected} == expected, (seqs[breaks[0] - 1], dec)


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


def test_rate_requests_ignored_below_the_request(tmp_path: Path) -> None:
    """The runtime asks LOCAL_POSITION_NED at 100 Hz (config file); an autopilot that ignores
    the request keeps sending its default 30 Hz (sitl/mavlink_out.py), under half of it: every
    row after the rate check's first window is invalid "rate: position ... requested 100.0 Hz"
    for as long as it lasts (the whole flight). Without the fault the same request is served
    and the rows are valid (so the invalid window is the fault's, not the request's)."""
    (tmp_path / "ignored").mkdir()
    (tmp_path / "served").mkdir()
    conf = tmp_path / "onboard.toml"
    conf.write_text("[streams]\nlocal_position_hz = 100.0\n")
    ignored = fly_into_runtime(tmp_path / "ignored", ["rates-ignored"], extra=("--config", str(conf)))
    check_common(ignored)
    assert ignored.summary["source"]["requests"]["LOCAL_POSITION_NED"]["rate_hz"] == 100.0
    assert abs(ignored.summary["source"]["msg_counts"]["LOCAL_POSITION_NED"] - 30.0 * DURATION_S) <= 5
    inside = window(ignored, 2.0, DURATION_S - 1.0)
    assert inside and all(r["valid"] == "0" and r["reason"].startswith("rate: position")
                          and "requested 100.0 Hz" in r["reason"] for r in inside), \
        {r["reason"] for r in inside}
    served = fly_into_runtime(tmp_path / "served", [], extra=("--config", str(conf)))
    check_common(served)
    assert any(r["valid"] == "1" for r in window(served, 2.0, DURATION_S - 1.0))
    assert not any(r["reason"].startswith("rate:") for r in window(served, 2.0, DURATION_S - 1.0))


def test_rate_requests_ignored(tmp_path: Path) -> None:
    """SET_MESSAGE_INTERVAL acknowledged but without effect: ATTITUDE stays at sitl's default
    100 Hz instead of the 50 Hz asked (more than asked: nothing is missing); the runtime steps
    at its own 50 Hz and stays valid."""
    run = fly_into_runtime(tmp_path, ["rates-ignored"])
    check_common(run)
    src = run.summary["source"]
    assert src["request_acks"].get("accepted", 0) >= 4
    assert src["requests"]["ATTITUDE"]["rate_hz"] == 50.0
    n_att = src["msg_counts"]["ATTITUDE"]
    assert abs(n_att - 100.0 * DURATION_S) <= 5  # the default rate, not the 50 Hz requested
    # every step from 1 s on: the filter runs (valid, or converging at the start: issue #14)
    assert all(_stepped(r) for r in window(run, 1.0, DURATION_S - 1.0))
    assert all(r["valid"] == "1" for r in window(run, CONVERGED_S + 1.0, DURATION_S - 1.0))


def test_throttled_streams(tmp_path: Path) -> None:
    """Every stream but HEARTBEAT decimated by 5 for 3 s (ATTITUDE 10 Hz of the 50 Hz asked,
    SERVO_OUTPUT_RAW 2 Hz of 10): from one rate window after the start (ONSET_S) to the end
    the rows are invalid "rate: ..." or "stale: ..."; valid within 1 s after, wind carried (the
    filter did not step on the thinned data); every withheld frame counted as lost."""
    run = fly_into_runtime(tmp_path, [f"throttle@{T_FAULT}:{D_FAULT}:5"])
    check_common(run)
    inside = window(run, T_FAULT + ONSET_S, T_FAULT + D_FAULT - PERIOD_S / 2)
    assert inside and all(r["valid"] == "0" and r["reason"].startswith(("rate:", "stale:"))
                          for r in inside), {r["reason"] for r in inside}
    assert any(r["reason"].startswith("rate: attitude") for r in inside)
    assert run.summary["source"]["decoder"]["lost"] == run.flight.faults["throttled"] > 0
    check_recovery(run, T_FAULT, T_FAULT + D_FAULT)


def test_garbage_burst(tmp_path: Path) -> None:
    """3 s of garbled frames plus junk with start markers: no frame is invented (every
    injected byte that arrives is discarded as junk; exactly, on the tlog of the same bytes),
    rows inside are 'stale: attitude', recovery within 1 s, wind carried."""
    run = fly_into_runtime(tmp_path, [f"garbage@{T_FAULT}:{D_FAULT}"], tlog=True)
    check_common(run)
    dec = run.summary["source"]["decoder"]
    injected = run.flight.faults["junk_bytes"]
    # The same bytes replayed from the tlog sitl writes after the fault injector: every injected
    # byte is junk there too, plus the 8-byte tlog time stamps the reader skips inside the
    # garbled stretch (a whole number of them, at most one per garbled frame and one more).
    reader = TlogReader(tmp_path / "flight.tlog")
    for _ in reader:
        pass
    extra = reader.counters["junk_bytes"] - injected
    assert extra % 8 == 0 and 0 <= extra <= 8 * (run.flight.faults["garbled"] + 1)
    # Live, the flight runs as fast as it can into a UDP socket and a loaded machine drops
    # datagrams: at most the injected bytes are junk, and all of them but what the link lost.
    lost = reader.counters["bytes_in"] - extra - dec["bytes_in"]
    assert lost >= 0 and injected - lost <= dec["junk_bytes"] <= injected
    assert dec["bad_crc"] + dec["bad_data"] + dec["unknown_msgid"] > 0
    check_outage(run, T_FAULT, T_FAULT + D_FAULT, "stale: attitude")
