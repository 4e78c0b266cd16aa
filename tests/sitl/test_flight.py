"""Closed-loop flights: holding speed and height, staying on the passes, the truth record, the
tlog's message rates."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, load_airframe
from sitl.mavlink_out import DEFAULT_RATES_HZ
from sitl.scenario import FlightConfig, fly
from sitl.truth import COLUMNS

PASS_LENGTH_M = 800.0
SKIP_AFTER_TURN_M = 150.0  # turn-exit transient excluded from the cross-track bound


def _rows(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def passes_flight(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Four passes (two laps, ~235 s) in moderate turbulence with a 3.6 m/s mean wind."""
    d = tmp_path_factory.mktemp("passes")
    cfg = FlightConfig(
        scenario="passes", seed=1, duration_s=240.0, turbulence="moderate",
        wind_ned_mps=(3.0, -2.0, 0.0), pass_length_m=PASS_LENGTH_M,
        tlog_path=str(d / "p.tlog"), truth_path=str(d / "p.csv"),
    )  # fmt: skip
    return cfg, fly(cfg)


def test_still_air_closed_loop_holds_airspeed_and_altitude() -> None:
    """Still air, nominal theta, autopilot on a 1.6 km straight for 60 s, with the default
    sensor noise. Expected: the commanded 20.3 m/s (airframe trim) and 76 m held within
    0.3 m/s and 0.5 m, cross-track within 0.5 m (the flight starts trimmed on the line)."""
    s = fly(FlightConfig(turbulence="none", duration_s=60.0, pass_length_m=1600.0))
    assert abs(s.airspeed_mean_mps - 20.3) < 0.3 and s.airspeed_std_mps < 0.3
    assert abs(s.altitude_mean_m - 76.0) < 0.5 and s.altitude_std_m < 0.5
    assert s.max_abs_cross_track_straight_m < 0.5


def test_passes_stay_on_their_lines_in_moderate_turbulence(passes_flight) -> None:  # type: ignore[no-untyped-def]
    """Expected (issue #4): cross-track error on the straight passes under a few metres in
    moderate turbulence (MIL-F-8785C, W20 = 30 kt). Bound: |xte| < 4 m, rms < 1.5 m, past the
    first 150 m of each pass. Also all four passes are flown (segments 0 and 2, twice each)."""
    cfg, _s = passes_flight
    rows = _rows(cfg.truth_path)
    half = PASS_LENGTH_M / 2
    xt = []
    entries = 0
    prev = None
    for r in rows:
        seg = int(r["segment"])
        if seg != prev and seg in (0, 2):
            entries += 1
        prev = seg
        if r["segment_kind"] != "straight":
            continue
        n = float(r["X_N_m"])
        into = (n + half) if seg == 0 else (half - n)
        if into > SKIP_AFTER_TURN_M:
            xt.append(float(r["cross_track_m"]))
    xt_a = np.abs(np.array(xt))
    assert entries >= 4
    assert xt_a.max() < 4.0
    assert np.sqrt(np.mean(xt_a**2)) < 1.5


def test_truth_record_and_sidecar(passes_flight) -> None:  # type: ignore[no-untyped-def]
    """The CSV has the documented columns at the configured 50 Hz; the low-passed wind is the
    first-order filter 1/(tau s + 1), tau = 1/(2 pi 0.05 Hz), of the total: recomputed here
    from the 50 Hz total column (exact recursion for an input linear between rows) it agrees
    within 0.05 m/s; the mean column is the commanded mean wind; the sidecar holds theta,
    seed, scenario and the number of draws."""
    cfg, s = passes_flight
    rows = _rows(cfg.truth_path)
    assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == 240 * 50 + 1
    tot = np.array([[float(r[f"wind_total_{c}_mps"]) for c in "ned"] for r in rows])
    lp = np.array([[float(r[f"wind_lowpass_{c}_mps"]) for c in "ned"] for r in rows])
    mean = np.array([[float(r[f"wind_mean_{c}_mps"]) for c in "ned"] for r in rows])
    np.testing.assert_allclose(mean, np.tile([3.0, -2.0, 0.0], (len(rows), 1)))
    tau, h = 1.0 / (2 * np.pi * 0.05), 1.0 / 50.0
    a = np.exp(-h / tau)
    ref = np.empty_like(lp)
    ref[0] = lp[0]
    for k in range(1, len(lp)):
        slope = (tot[k] - tot[k - 1]) / h
        ref[k] = tot[k] - slope * tau + (ref[k - 1] - tot[k - 1] + slope * tau) * a
    assert np.max(np.abs(ref - lp)) < 0.05
    assert np.all(lp.std(axis=0) < tot.std(axis=0))
    meta = json.loads(Path(s.sidecar_path).read_text())
    assert meta["scenario"] == "passes" and meta["seed"] == 1 and meta["draws"] == 1
    # params "nominal" (FlightConfig's default): the true theta is the airframe's Table 5
    # means (sitl/scenario.py true_parameters -> Airframe.theta_mean, read from the shipped
    # offline_synth/data/mtd.toml), one draw; e.g. Cma = -0.444, the paper's Table 5 mean.
    af = load_airframe()
    # (the coefficients the file declares: Table 5's 23; the wider schema's others are 0, unlisted)
    nominal = {n: float(v) for n, v, c in zip(COEFFICIENT_NAMES, af.theta_mean, af.coefficients, strict=True)
               if c.declared}  # fmt: skip
    assert len(nominal) == 23
    assert meta["theta"] == meta["theta_nominal"] == nominal == s.theta
    assert nominal["Cma"] == -0.444
    assert meta["wind"]["lowpass_cutoff_hz"] == 0.05


def test_sampled_parameters_record_draws(tmp_path: Path) -> None:
    """--params sampled: theta differs from Table 5's means, the sidecar records the draws
    (>= 1) and the seed reproduces the same theta."""
    cfg = FlightConfig(params="sampled", seed=5, duration_s=2.0, truth_path=str(tmp_path / "t.csv"))
    s1, s2 = fly(cfg), fly(cfg)
    assert s1.sidecar_path is not None
    meta = json.loads(Path(s1.sidecar_path).read_text())
    assert meta["draws"] >= 1 and meta["draws"] == s1.draws
    assert s1.theta == s2.theta
    assert meta["theta"]["Cmq"] != pytest.approx(-14.02, abs=1e-9)


def test_tlog_rates_read_back_by_pymavlink(passes_flight, mavutil_v2: ModuleType) -> None:  # type: ignore[no-untyped-def]
    """pymavlink's mavutil reads the .tlog (8-byte big-endian us timestamp + frame); every
    stream appears at its nominal rate of issue #4 within 10 % (rate = count / tlog span),
    all from sysid 1 compid 1, as MAVLink 2 frames."""
    mavutil = mavutil_v2  # MAVLink 2 `common` dialect (tests/sitl/conftest.py)
    cfg, _s = passes_flight
    conn = mavutil.mavlink_connection(cfg.tlog_path)
    counts: dict[str, int] = {}
    first = last = None
    while True:
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            pytest.fail("bad data in tlog")
        assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
        assert m.get_msgbuf()[0] == 0xFD  # the MAVLink 2 start marker (MAVLink 1: 0xFE)
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        t = m._timestamp
        first = t if first is None else first
        last = t
    conn.close()
    assert first is not None and last is not None
    span = last - first
    assert span == pytest.approx(240.0, abs=0.1)
    from pymavlink.dialects.v20 import common as mav

    for mid, hz in DEFAULT_RATES_HZ.items():
        name = mav.mavlink_map[mid].msgname
        if hz == 0:
            assert name not in counts
            continue
        rate = counts.get(name, 0) / span
        assert rate == pytest.approx(hz, rel=0.10), name
