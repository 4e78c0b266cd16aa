"""sitl's JSBSim engine and offline_synth's JSBSim loader/evaluator (issue #15, item 2).

Skipped without the optional `jsbsim` package. Expected values and their sources:
  * flown trims: the table "Trim and flight figures" of offline_synth/data/jsbsim/PROVENANCE.md
    (JSBSim 1.3.3, 200 Hz, 76 m at sea level, 40 s settling, 5 s means); tolerances below;
  * geometry and mass: the same document's header (6.58 kg / 2.80 m, 3.19 kg / 2.15 m) and the
    models' Mass.xml / Metrics.xml;
  * the low-pass of a constant wind is that constant (closed form of a first-order lag started
    at its input);
  * PWM: the closed form of mixing.default_pwm_map, 1500 + 500 delta / limit;
  * signs: the windgpc conventions of offline_synth/jsbsim/mixing.py and static stability
    (d Cm / d alpha < 0), by finite differences of JSBSim's own force and moment evaluation.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("jsbsim")

from offline_synth.jsbsim import FlightState, load_aircraft, trim_by_flying
from offline_synth.jsbsim.model import DATA_ROOT, SHIPPED_AIRCRAFT
from sitl.flight import fly
from sitl.scenario import FlightConfig

REPO = Path(__file__).resolve().parents[2]

#: PROVENANCE.md "Trim and flight figures": airspeed (m/s), alpha (deg), throttle, elevator (deg).
FLOWN = {"Rascal110": (15.00, 2.82, 0.161, -6.06), "Talon": (12.00, 2.84, 0.080, -13.6)}
#: Tolerances: alpha 0.1 deg, throttle 0.003, elevator 0.3 deg (the actuator hysteresis is 1-2 deg
#: wide and keeps a limit cycle of about 1 deg going, which the 10-s mean averages), airspeed 0.05.
TOL = (0.05, 0.1, 0.003, 0.3)


@pytest.mark.parametrize(("name", "mass_kg", "span_m", "tail"), [
    ("Rascal110", 6.58, 2.80, {"Elev", "Rud"}), ("Talon", 3.19, 2.15, {"RudevL", "RudevR"}),
])  # fmt: skip
def test_models_load_from_package_data(name: str, mass_kg: float, span_m: float, tail: set[str]) -> None:
    ac = load_aircraft(name)
    d = Path(ac.info.directory)
    assert d == DATA_ROOT / "aircraft" / name
    assert DATA_ROOT == REPO / "offline_synth" / "data" / "jsbsim"  # in the package, not ../shared
    assert (DATA_ROOT / "LICENSE-OpenFlightSim").is_file() and (DATA_ROOT / "PROVENANCE.md").is_file()
    assert ac.info.mass_kg == pytest.approx(mass_kg, abs=0.01)
    assert ac.info.span_m == pytest.approx(span_m, abs=0.01)
    names = {s.name for s in ac.info.surfaces}
    assert {"AilL", "AilR"} | tail <= names
    # every surface's actuator clips at +-30 deg (Effectors.xml clipto)
    assert all(s.limit_rad == pytest.approx(math.radians(30.0)) for s in ac.info.surfaces)
    assert set(SHIPPED_AIRCRAFT) == {"Rascal110", "Talon"}


@pytest.mark.parametrize("name", sorted(FLOWN))
def test_trim_by_flying_meets_the_flown_trims(name: str) -> None:
    ac = load_aircraft(name)
    tr = trim_by_flying(ac)
    V, alpha_deg, throttle, de_deg = FLOWN[name]
    assert tr.airspeed_mps == pytest.approx(V, abs=TOL[0])
    assert math.degrees(tr.alpha_rad) == pytest.approx(alpha_deg, abs=TOL[1])
    assert tr.throttle == pytest.approx(throttle, abs=TOL[2])
    assert math.degrees(tr.elevator_rad) == pytest.approx(de_deg, abs=TOL[3])
    assert abs(tr.climb_rate_mps) < 0.05 and abs(tr.altitude_m - 76.0) < 0.5  # level


def test_evaluator_forces_are_finite_and_signs_are_windgpcs() -> None:
    ac = load_aircraft("Rascal110")
    V, a0 = 15.0, math.radians(2.82)
    u0 = (0.161, 0.0, math.radians(-6.06), 0.0)

    def ev(alpha: float = a0, u: tuple[float, float, float, float] = u0):  # type: ignore[no-untyped-def]
        return ac.evaluate(FlightState.level(V, alpha), u)

    base = ev()
    for v in (*base.force_total_body_N, *base.moment_total_body_Nm, base.thrust_N, base.rpm):
        assert math.isfinite(v)
    # PROVENANCE.md: 4540 rpm and 16.4 N of thrust at this trim
    assert base.rpm == pytest.approx(4540, abs=30) and base.thrust_N == pytest.approx(16.4, abs=0.3)
    # surfaces exactly at their commands (the actuators are bypassed while evaluating)
    assert base.inputs_actual[2] == pytest.approx(u0[2], abs=1e-12)
    da = 0.05
    m_up, m_dn = ev(a0 + da).moment_aero_body_Nm[1], ev(a0 - da).moment_aero_body_Nm[1]
    assert m_up < base.moment_aero_body_Nm[1] < m_dn  # Cm falls with alpha: statically stable
    lift_up, lift_dn = -ev(a0 + da).force_aero_body_N[2], -ev(a0 - da).force_aero_body_N[2]
    assert lift_up > lift_dn
    for i, axis, what in ((2, 1, "+de pitches nose down"), (1, 0, "+da rolls left"), (3, 2, "+dr yaws left")):
        u = list(u0)
        u[i] += 0.05
        up = (u[0], u[1], u[2], u[3])
        assert ev(u=up).moment_aero_body_Nm[axis] < base.moment_aero_body_Nm[axis], what
    down = (u0[0], u0[1], u0[2] - 0.05, u0[3])
    assert ev(u=down).moment_aero_body_Nm[1] > base.moment_aero_body_Nm[1]  # and back: sign change


def test_pwm_map_is_aert_with_the_vtail_mixed() -> None:
    lim = math.radians(30.0)
    r = load_aircraft("Rascal110").info.pwm_map()
    t = load_aircraft("Talon").info.pwm_map()
    u = (0.25, 0.1, -0.2, 0.05)
    assert r.pwm(u) == pytest.approx(
        (1500 + 500 * 0.1 / lim, 1500 - 500 * 0.2 / lim, 1500 + 500 * 0.05 / lim, 1250)
    )
    # Talon: output 2 the left ruddervator (de + dr), 3 the right one (de - dr)
    assert t.pwm(u) == pytest.approx(
        (1500 + 500 * 0.1 / lim, 1500 - 500 * 0.15 / lim, 1500 - 500 * 0.25 / lim, 1250)
    )
    assert [c["name"] for c in t.to_dict()["channels"]] == [
        "aileron",
        "ruddervator_left",
        "ruddervator_right",
        "motor",
    ]


def _read_truth(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("model", ["jsbsim", "sitl"])
def test_still_air_lowpass_is_the_mean_wind(tmp_path: Path, model: str) -> None:
    truth = tmp_path / "t.csv"
    cfg = FlightConfig(engine="jsbsim", aircraft="Talon", turbulence="none", turbulence_model=model,
                       wind_ned_mps=(3.0, -2.0, 0.0), duration_s=20.0, truth_path=str(truth))  # fmt: skip
    fly(cfg)
    rows = _read_truth(truth)
    assert len(rows) == 1001
    for row in rows:
        for ax in "ned":
            mean = float(row[f"wind_mean_{ax}_mps"])
            assert float(row[f"wind_lowpass_{ax}_mps"]) == pytest.approx(mean, abs=2e-6)
            assert float(row[f"wind_total_{ax}_mps"]) == pytest.approx(mean, abs=2e-6)
    meta = json.loads(truth.with_suffix(".json").read_text())
    assert meta["format"] == "windgpc-sitl-truth/2" and meta["engine"] == "jsbsim"
    assert meta["actuator_pwm_map"]["channels"][1]["name"] == "ruddervator_left"
    assert meta["wind"]["turbulence_model"]["model"] == model


@pytest.mark.parametrize("model", ["jsbsim", "sitl"])
def test_turbulence_models_both_shake_the_aircraft(tmp_path: Path, model: str) -> None:
    truth = tmp_path / "t.csv"
    fly(FlightConfig(engine="jsbsim", aircraft="Rascal110", turbulence="moderate", turbulence_model=model,
                     duration_s=20.0, truth_path=str(truth)))  # fmt: skip
    rows = _read_truth(truth)
    gust = [float(r["wind_total_e_mps"]) - float(r["wind_mean_e_mps"]) for r in rows]
    m = sum(gust) / len(gust)
    # moderate Dryden at 76 m: sigma_u = sigma_v ~ 1.9 m/s, sigma_w 1.5 m/s (sitl/wind.py); 20 s
    # holds about one correlation length, so only a loose floor
    assert math.sqrt(sum((g - m) ** 2 for g in gust) / len(gust)) > 0.2
    # the low-passed wind is smoother than the total
    lp = [float(r["wind_lowpass_e_mps"]) for r in rows]
    assert max(abs(b - a) for a, b in itertools.pairwise(lp)) < max(
        abs(b - a) for a, b in itertools.pairwise(gust)
    )


def test_cli_fly_jsbsim_writes_a_tlog_onboard_replays(tmp_path: Path) -> None:
    tlog, truth = tmp_path / "f.tlog", tmp_path / "f.csv"
    fly_argv = ["--engine", "jsbsim", "--aircraft", "Rascal110", "--duration", "25", "--scenario", "box",
                "--turbulence", "light", "--tlog", str(tlog), "--truth", str(truth)]  # fmt: skip
    p = subprocess.run([sys.executable, "-m", "sitl", "fly", *fly_argv], cwd=REPO, capture_output=True,
                       text=True, timeout=240)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "JSBSim Rascal110" in p.stdout and tlog.stat().st_size > 0
    est, summary = tmp_path / "e.csv", tmp_path / "s.json"
    replay_argv = [str(tlog), "--out", str(est), "--summary-json", str(summary)]
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", *replay_argv], cwd=REPO,
                       capture_output=True, text=True, timeout=240)  # fmt: skip
    # With the MTD gain the rows are refused or wrong (issue #18); the replay must run through.
    assert r.returncode == 0 or (r.stderr.count("\n") == 1 and "Traceback" not in r.stderr), r.stderr
    assert json.loads(summary.read_text())["rows_written"] == 25 * 50 + 1


@pytest.mark.parametrize("argv", [
    ["--engine", "jsbsim", "--aircraft", "NoSuchPlane"],
    ["--aircraft", "Talon"],
    ["--engine", "jsbsim", "--params", "sampled"],
    ["--turbulence-model", "sitl"],
])  # fmt: skip
def test_cli_bad_jsbsim_options_are_one_line(argv: list[str]) -> None:
    p = subprocess.run([sys.executable, "-m", "sitl", "fly", "--duration", "1", *argv], cwd=REPO,
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2
    assert p.stderr.startswith("sitl: error: ") and p.stderr.count("\n") == 1, p.stderr
