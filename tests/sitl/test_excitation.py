"""The identify scenario's maneuvers (sitl/excitation.py, issue #16 item 1).

Expected values: the 3-2-1-1 and doublet waveforms in closed form (Morelli & Klein §9.4: pulses
3, 2, 1, 1 Δt of alternating sign); the sequencer's rules (settle, gap, room on the leg, a cut
maneuver flown again) on a synthetic racetrack; the flights against their own "passes" twin
(same seed: bit-identical truth until the first maneuver, then exactly +A on the commanded
surface at its first step).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from sitl.errors import ScenarioError
from sitl.excitation import Excitation, ExcitationConfig, Maneuver, default_maneuvers
from sitl.flight import fly
from sitl.mavlink_out import IDENTIFY_RATES_HZ
from sitl.scenario import FlightConfig


def test_3211_waveform_closed_form() -> None:
    a, dt = 0.05, 0.3
    m = Maneuver("elevator", "3211", a, dt)
    assert m.duration_s == pytest.approx(7 * dt)
    # the middle of each unit pulse: +,+,+,-,-,+,-
    mids = [m.value((i + 0.5) * dt) for i in range(7)]
    assert mids == [a, a, a, -a, -a, a, -a]
    assert m.value(-1e-9) == 0.0 and m.value(7 * dt + 1e-9) == 0.0
    # integral (3 - 2 + 1 - 1) A dt = A dt, by a fine Riemann sum
    t = np.arange(0.0, 8 * dt, 1e-4)
    assert np.sum([m.value(float(x)) for x in t]) * 1e-4 == pytest.approx(a * dt, abs=1e-3 * a)


def test_doublet_has_zero_mean() -> None:
    m = Maneuver("throttle", "doublet", 0.1, 2.0)
    assert m.duration_s == pytest.approx(4.0)
    assert m.value(1.0) == 0.1 and m.value(3.0) == -0.1
    t = np.arange(0.0, 5.0, 1e-3)
    assert abs(np.sum([m.value(float(x)) for x in t]) * 1e-3) < 1e-3


@pytest.mark.parametrize(
    "bad, match",
    [
        (Maneuver("flaps", "3211", 0.05, 0.3), "unknown maneuver axis"),
        (Maneuver("elevator", "chirp", 0.05, 0.3), "unknown maneuver kind"),
        (Maneuver("elevator", "3211", 0.5, 0.3), "elevator amplitude"),
        (Maneuver("throttle", "doublet", -0.1, 2.0), "throttle amplitude"),
        (Maneuver("rudder", "3211", 0.05, 0.0), "pulse"),
    ],
)
def test_bad_maneuvers_are_refused(bad: Maneuver, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        Excitation(ExcitationConfig(maneuvers=(bad,)))


def _drive(exc: Excitation, legs: list[tuple[float, float]], t_end: float, rate_hz: float = 100.0,
           leg_left_bias_s: float = 0.0) -> list[tuple[float, list[float]]]:  # fmt: skip
    """Step the sequencer on straight legs [(start, end)] (turns between), u_cmd = 0."""
    out = []
    for k in range(round(t_end * rate_hz)):
        t = k / rate_hz
        leg = next(((a, b) for a, b in legs if a <= t < b), None)
        left = (leg[1] - t + leg_left_bias_s) if leg else 0.0
        out.append((t, exc.update(t, leg is not None, left, [0.0, 0.0, 0.0, 0.0])))
    return out


def test_sequencer_settles_gaps_and_stays_on_the_straights() -> None:
    cfg = ExcitationConfig()
    exc = Excitation(cfg)
    legs = [(0.0, 40.0), (50.0, 90.0), (100.0, 140.0)]
    u = _drive(exc, legs, 140.0)
    assert exc.flown and all(f.completed for f in exc.flown)
    for f in exc.flown:
        start, end = next((a, b) for a, b in legs if a <= f.t_start_s < b)
        assert f.t_start_s >= start + cfg.settle_s - 1e-9  # settled after the turn
        assert f.t_end_s + cfg.gap_s + cfg.margin_s <= end + 0.02  # room left on the leg
    for f0, f1 in zip(exc.flown, exc.flown[1:], strict=False):
        assert f1.t_start_s - f0.t_end_s >= cfg.gap_s - 1e-9
    # the cycle's order, one axis at a time, and nothing added in the turns
    axes = [f.axis for f in exc.flown]
    cycle = [m.axis for m in default_maneuvers()]
    assert axes == [cycle[i % len(cycle)] for i in range(len(axes))]
    for t, v in u:
        active = [f for f in exc.flown if f.t_start_s <= t < f.t_end_s]
        assert sum(x != 0.0 for x in v) == (1 if active else 0)


def test_a_maneuver_cut_by_a_turn_is_flown_again() -> None:
    exc = Excitation(ExcitationConfig(maneuvers=(Maneuver("rudder", "3211", 0.07, 0.5),)))
    # the leg ends 20 s earlier than the sequencer is told: the turn cuts the maneuver
    _drive(exc, [(0.0, 7.0), (20.0, 60.0)], 60.0, leg_left_bias_s=20.0)
    first = exc.flown[0]
    assert not first.completed and first.t_end_s == pytest.approx(7.0)
    assert exc.flown[1].completed and exc.flown[1].axis == "rudder"


def _truth(path: str) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k not in ("segment_kind",)}


@pytest.mark.slow
def test_identify_flight_against_its_passes_twin(tmp_path) -> None:  # type: ignore[no-untyped-def]
    base = FlightConfig(scenario="passes", seed=4, duration_s=60.0, turbulence="light", params="sampled",
                        truth_path=str(tmp_path / "p.csv"))  # fmt: skip
    fly(base)
    s = fly(replace(base, scenario="identify", truth_path=str(tmp_path / "i.csv")))
    p, i = _truth(str(tmp_path / "p.csv")), _truth(str(tmp_path / "i.csv"))
    meta = json.loads((tmp_path / "i.json").read_text())
    flown = meta["excitation"]["flown"]
    assert [f["axis"] for f in flown[:3]] == ["elevator", "aileron", "rudder"]
    assert all(f["completed"] for f in flown)
    assert s.maneuvers["elevator"] >= 1 and s.maneuvers["aileron"] >= 1
    t0 = flown[0]["t_start_s"]
    before = p["t_s"] < t0 - 1e-9
    for k in ("X_N_m", "theta_rad", "q_radps", "cmd_delta_e_rad"):
        np.testing.assert_array_equal(i[k][before], p[k][before])  # same seed, same flight
    k0 = int(np.argmax(i["t_s"] >= t0 - 1e-9))
    amp = flown[0]["amplitude"]
    step = i["cmd_delta_e_rad"][k0] - p["cmd_delta_e_rad"][k0]
    assert step == pytest.approx(amp, abs=1e-8)  # the CSV keeps 9 digits
    # the aircraft answers: a pitch-rate swing well above the twin's in the same seconds
    w = (i["t_s"] >= t0) & (i["t_s"] <= flown[0]["t_end_s"] + 1.0)
    assert np.ptp(i["q_radps"][w]) > 3 * np.ptp(p["q_radps"][w])
    # and stays a flyable aircraft: bank, pitch and track held
    assert np.max(np.abs(i["phi_rad"])) < math.radians(35.0)
    assert np.max(np.abs(i["theta_rad"] - np.median(i["theta_rad"]))) < math.radians(10.0)
    assert s.max_abs_cross_track_straight_m < 10.0
    # the streams identification needs, at its rates (SERVO_OUTPUT_RAW and HIGHRES_IMU at the
    # 200 Hz control rate, ATTITUDE still 100 Hz)
    assert s.messages_sent["SERVO_OUTPUT_RAW"] == pytest.approx(200 * 60, rel=0.02)
    assert s.messages_sent["HIGHRES_IMU"] == pytest.approx(200 * 60, rel=0.02)
    assert s.messages_sent["ATTITUDE"] == pytest.approx(100 * 60, rel=0.02)
    assert min(IDENTIFY_RATES_HZ.values()) >= 0.0


@pytest.mark.slow
def test_identify_on_a_jsbsim_aircraft(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("jsbsim")
    cfg = FlightConfig(scenario="identify", engine="jsbsim", aircraft="Rascal110", seed=2, duration_s=30.0,
                       turbulence="light", truth_path=str(tmp_path / "j.csv"))  # fmt: skip
    s = fly(cfg)
    meta = json.loads((tmp_path / "j.json").read_text())
    assert meta["engine"] == "jsbsim"
    assert [f["axis"] for f in meta["excitation"]["flown"]][:2] == ["elevator", "aileron"]
    assert s.maneuvers.get("elevator") == 1
    assert s.messages_sent["SERVO_OUTPUT_RAW"] == pytest.approx(200 * 30, rel=0.02)
