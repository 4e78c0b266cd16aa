"""The sitl faults `pitot` and `no-airspeed` (issue #17 item 10), and the runtime's switch to
the no-airspeed gain on a flight with a failing pitot.

Attack: nothing fell back when the pitot failed in flight. Acceptance (the issue): a sitl
flight with the pitot fault (light turbulence, passes) keeps valid rows through the switch,
and the wind does not jump by more than 0.3 m/s at the switch. Sources: the fault's own
definition (stuck at its value at START for D s, then NaN) read back from the tlog with
pymavlink's decoder; the switch's figures from the replay's rows.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path
from typing import Any

import pytest

from onboard.cli import load_gain, shipped_gain_path
from onboard.estimator import Estimator
from onboard.pipeline import Pipeline, PipelineConfig
from onboard.rows import EstimateRow
from onboard.sources.tlog import read_tlog
from sitl.faults import FaultError, FaultSpec, parse_fault, parse_faults
from sitl.scenario import FlightConfig, fly
from tests.onboard.test_replay_batches import _ListSink

FAULT_AT_S = 90.0
STUCK_S = 15.0


def test_parse_pitot_and_no_airspeed() -> None:
    assert parse_fault("pitot@100") == FaultSpec("pitot", 100.0, 20.0)
    assert parse_fault("pitot@100:5") == FaultSpec("pitot", 100.0, 5.0)
    f = parse_fault("no-airspeed@0")
    assert f.kind == "no-airspeed" and f.active(1e9) and str(f) == "no-airspeed@0"
    for bad in ("pitot", "pitot@1:2:3", "pitot@1:-1", "no-airspeed@0:5", "no-airspeed"):
        with pytest.raises(FaultError):
            parse_fault(bad)


def _vfr_airspeeds(tlog: Path) -> list[tuple[float, float]]:
    """(boot time of the newest ATTITUDE, VFR_HUD.airspeed) of each VFR_HUD, by pymavlink."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    t = 0.0
    out = []
    while (msg := m.recv_match(type=["ATTITUDE", "VFR_HUD"])) is not None:
        if msg.get_type() == "ATTITUDE":
            t = msg.time_boot_ms * 1e-3
        else:
            out.append((t, float(msg.airspeed)))
    return out


@pytest.fixture(scope="module")
def pitot_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("pitot") / "f.tlog"
    faults = parse_faults([f"pitot@{FAULT_AT_S:g}:{STUCK_S:g}"])
    fly(FlightConfig(scenario="passes", seed=3, duration_s=125.0, turbulence="light",
                     wind_ned_mps=(4.0, -3.0, 0.0), tlog_path=str(p), faults=faults))  # fmt: skip
    return p


def test_pitot_fault_sticks_then_nan(pitot_flight: Path) -> None:
    vfr = _vfr_airspeeds(pitot_flight)
    before = [a for t, a in vfr if t < FAULT_AT_S - 0.1]
    stuck = [a for t, a in vfr if FAULT_AT_S + 0.1 < t < FAULT_AT_S + STUCK_S - 0.1]
    after = [a for t, a in vfr if t > FAULT_AT_S + STUCK_S + 0.1]
    assert len(set(before)) > 100  # a live, noisy pitot
    assert len(stuck) > 100 and len(set(stuck)) == 1  # one value: its value at START
    assert after and all(math.isnan(a) for a in after)


def test_no_airspeed_fault_sends_no_vfr_hud(tmp_path: Path) -> None:
    p = tmp_path / "n.tlog"
    fly(FlightConfig(scenario="passes", seed=1, duration_s=5.0, tlog_path=str(p),
                     faults=parse_faults(["no-airspeed@0"])))  # fmt: skip
    assert _vfr_airspeeds(p) == []
    assert read_tlog(p).msg_counts.get("ATTITUDE", 1) > 0


def _replay(log: Path, cols: bool) -> tuple[list[EstimateRow], dict[str, Any]]:
    va = load_gain(str(shipped_gain_path("mtd_gpc_va.npz")))
    na = load_gain(str(shipped_gain_path("mtd_gpc.npz")))
    sink = _ListSink()
    pipe = Pipeline(Estimator(va, fallback=na), [sink], cfg=PipelineConfig(replay_columns=cols))
    return sink.rows, asyncio.run(pipe.run_replay(read_tlog(log)))


def test_switch_on_pitot_failure_keeps_valid_rows_without_a_jump(pitot_flight: Path) -> None:
    """The replay of the pitot flight with the default gain and its fallback: one switch
    (stuck, some 3 s after the fault), the rows valid for 2 s either side of it, no change
    between consecutive rows there above 0.3 m/s; after the NaN the airspeed is not good
    ("stale": the decoder refuses a NaN airspeed) and the rows stay on the no-airspeed gain.
    The columnar replay gives the same rows as the record-by-record one."""
    rows, summary = _replay(pitot_flight, True)
    air = summary["estimator"]["airspeed"]
    assert air["switches"] == 1 and air["status_steps"]["stuck"] > 0
    first = next(i for i, r in enumerate(rows) if r.gain is not None)
    assert rows[first].airspeed == "stuck" and rows[first].gain in ("blend", "no-airspeed")
    near = rows[first - 100 : first + 100]  # 2 s either side at 50 Hz
    assert all(r.valid for r in near)
    steps = [math.dist(a.wind_ned_mps[:2], b.wind_ned_mps[:2]) for a, b in itertools.pairwise(near)]
    assert max(steps) <= 0.3
    assert air["max_switch_jump_mps"] is not None and air["max_switch_jump_mps"] < 3.0
    late = [r for r in rows if r.valid and r.time_s > FAULT_AT_S + STUCK_S + 2.0]
    assert late and all(r.gain == "no-airspeed" and r.airspeed in ("stale", "implausible") for r in late)
    ref, _ = _replay(pitot_flight, False)
    assert len(ref) == len(rows)
    for a, b in zip(rows, ref, strict=True):
        assert (a.valid, a.reason, a.airspeed, a.gain) == (b.valid, b.reason, b.airspeed, b.gain)
        if a.valid:
            assert max(abs(a.wind_ned_mps - b.wind_ned_mps)) <= 1e-12
