"""Issue #15, the JSBSim aircraft's along-track error: the benches that find its source and make
the gains that remove it (bench/jsbsim_error_sources.py, `offline_synth synth --rate-noise`, e2e_accuracy's
--onboard-args).

Expected values and their sources:
  * the variant copies: the shipped XML text itself (how many aero-rate and hysteresis entries
    it has), counted here;
  * without turbulence the no-rotation copy is the same model: JSBSim's aero rates are the body
    rates less the turbulence rates (FGAuxiliary), so with turbulence off both read the same
    numbers and give the same forces and moments (to round-off);
  * with turbulence, after one step from one state and seed, the two differ by the aero
    moment's response to the turbulence rates alone, in closed form from the rate derivatives
    of the model's fitted airframe (rascal110.toml, held to JSBSim by test_jsbsim_fit.py):
    ΔL = q S b (Clp p^ + Clr r^), ΔM = q S c Cmq q^, ΔN = q S b (Cnp p^ + Cnr r^) with
    p^ = -p_g b / 2V (and alike); the Rascal110's rate terms are linear in its XML (Aero.xml);
  * at the rate-noise weight a shipped gain records (its synth_config) the gain script's gains
    are the shipped ones (made by the README's commands), array for array (to the synthesis's
    round-off across BLAS threads);
  * the rate path into the wind: the steady along-track wind-error σ a white rate noise causes,
    from onboard.error_model's closed-form Lyapunov solution (H P_n Hᵀ).
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np
import pytest

from offline_synth.jsbsim.model import DATA_ROOT
from tests.bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[2]


_bench = load_bench


SOURCES = _bench("jsbsim_error_sources")
VARIANTS, variant_aircraft = SOURCES.VARIANTS, SOURCES.variant_aircraft
onboard_extra = _bench("e2e_accuracy").onboard_extra
AERO_RATE = re.compile(r"velocities/([pqr])-aero-rad_sec")


def _xml_text(d: Path) -> dict[str, str]:
    return {p.relative_to(d).as_posix(): p.read_text() for p in sorted(d.rglob("*.xml"))}


@pytest.mark.parametrize("name", ["Rascal110", "Talon"])
@pytest.mark.parametrize("variant", [v for v, (edits, _) in VARIANTS.items() if edits])
def test_variant_copies_edit_only_what_they_say(tmp_path: Path, name: str, variant: str) -> None:
    shipped = _xml_text(DATA_ROOT / "aircraft" / name)
    copy = Path(variant_aircraft(name, variant, tmp_path))
    assert copy.name == name and copy.parent.parent.parent == tmp_path  # DIR/<name>.xml layout kept
    edited = _xml_text(copy)
    assert edited.keys() == shipped.keys()
    kept_axes = {"no-rotation": "", "pitch-rotation": "q", "roll-yaw-rotation": "pr", "no-hysteresis": "pqr"}
    for f, text in shipped.items():
        axes = [m.group(1) for m in AERO_RATE.finditer(text)]
        new_axes = [m.group(1) for m in AERO_RATE.finditer(edited[f])]
        assert new_axes == [a for a in axes if a in kept_axes[variant]]
        for a in "pqr":  # an aero rate dropped is the body rate, entry for entry
            dropped = sum(1 for x in axes if x == a and a not in kept_axes[variant])
            assert (
                edited[f].count(f"velocities/{a}-rad_sec") == text.count(f"velocities/{a}-rad_sec") + dropped
            )
        widths = re.findall(r"<hysteresis_width>([^<]*)</hysteresis_width>", edited[f])
        if variant == "no-hysteresis":
            assert all(float(w) == 0.0 for w in widths)
            assert len(widths) == text.count("<hysteresis_width>")
        else:
            assert edited[f].count("<hysteresis_width>") == text.count("<hysteresis_width>")
    if variant == "no-hysteresis":
        assert any("<hysteresis_width>" in t for t in shipped.values())  # the edit did something


def test_onboard_args_are_split_and_the_bench_options_refused(capsys: pytest.CaptureFixture[str]) -> None:
    p = argparse.ArgumentParser(prog="e2e")
    assert onboard_extra("--config 'a b.toml' --no-convergence-gate", p) == [
        "--config", "a b.toml", "--no-convergence-gate"]  # fmt: skip
    assert onboard_extra("", p) == []
    for bad in ("--gain g.npz", "--out=x.csv", "--summary-json s", "--connect udpin:1"):
        with pytest.raises(SystemExit) as e:
            onboard_extra(bad, p)
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith("e2e: error: --onboard-args may not set --"), err


def _pair(tmp_path: Path, name: str):  # type: ignore[no-untyped-def]
    """The shipped model and its no-rotation copy (skipped without the optional jsbsim)."""
    pytest.importorskip("jsbsim")
    from offline_synth.jsbsim import load_aircraft

    return load_aircraft(name), load_aircraft(variant_aircraft(name, "no-rotation", tmp_path))


def test_no_rotation_copy_is_the_same_model_without_turbulence(tmp_path: Path) -> None:
    from offline_synth.jsbsim import FlightState

    shipped, copy = _pair(tmp_path, "Rascal110")
    base = FlightState.level(15.0, math.radians(2.82))
    rates = FlightState(base.position_ned_m, base.euler_rad, base.velocity_air_body_mps, (0.2, 0.1, 0.15))
    for state in (base, rates):
        a = shipped.evaluate(state, (0.16, 0.01, math.radians(-6.0), -0.01))
        b = copy.evaluate(state, (0.16, 0.01, math.radians(-6.0), -0.01))
        for x, y in (
            (a.force_aero_body_N, b.force_aero_body_N),
            (a.moment_aero_body_Nm, b.moment_aero_body_Nm),
        ):
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12)
        assert max(abs(m) for m in a.moment_aero_body_Nm) > 0.1  # the rates do move the moments


def test_rotational_turbulence_reaches_only_the_shipped_model(tmp_path: Path) -> None:
    from offline_synth.airframe import load_airframe
    from offline_synth.jsbsim import FlightState

    shipped, copy = _pair(tmp_path, "Rascal110")
    out = []
    for ac in (shipped, copy):
        ac.set_turbulence("moderate", 12345)
        # throttle 0: a propeller at rest has no torque to spin it up (model.py, JSBSim's electric engine)
        ac.reset(FlightState.level(15.0, math.radians(2.82)), (0.0, 0.0, math.radians(-6.0), 0.0))
        ac.step()
        out.append(ac.read())
    a, b = out
    assert a.state12() == b.state12() and a.wind_total_ned_mps == b.wind_total_ned_mps  # same draw
    p_g, q_g, r_g = a.turbulence_rates_body_radps
    assert min(abs(p_g), abs(q_g), abs(r_g)) > 1e-3  # JSBSim's Milspec has rotational components
    co = {
        c.name: c.mean
        for c in load_airframe(REPO / "offline_synth/data/airframes/rascal110.toml").coefficients
    }
    info = shipped.info
    v, s, span, chord = a.airspeed_mps, info.wing_area_m2, info.span_m, info.chord_m
    qbar = 0.5 * a.rho_kg_m3 * v * v
    ph, qh, rh = -p_g * span / (2 * v), -q_g * chord / (2 * v), -r_g * span / (2 * v)
    expected = (qbar * s * span * (co["Clp"] * ph + co["Clr"] * rh), qbar * s * chord * co["Cmq"] * qh,
                qbar * s * span * (co["Cnp"] * ph + co["Cnr"] * rh))  # fmt: skip
    got = [x - y for x, y in zip(a.moment_aero_body_Nm, b.moment_aero_body_Nm, strict=True)]
    # 2 %: the fit's Cmq standard error is 0.6 % (rascal110.toml), Clp/Clr/Cnr are exact
    assert got == pytest.approx(expected, rel=0.02)
    assert a.force_aero_body_N == pytest.approx(b.force_aero_body_N, abs=1e-9)  # rates move no force


def _recorded_rate_noise(gain: Path) -> float:
    """The rate-noise weight a gain was synthesised with (its synth_config)."""
    from onboard.gain_file import read_gain_file

    return float(read_gain_file(gain).extra["synth_config"]["augment"]["noise_rate_radps"])


@pytest.fixture(scope="module")
def rascal_gains(tmp_path_factory: pytest.TempPathFactory) -> dict[float, Path]:
    """The Rascal110 gains `python -m offline_synth synth ... --rate-noise W` makes (the README's
    commands), at the MTD's weight, at 0.05 rad/s and at the shipped gain's own recorded weight."""
    from offline_synth.cli import main

    out: dict[float, Path] = {}
    shipped = _recorded_rate_noise(REPO / "onboard" / "data" / "rascal110_gpc_va.npz")
    toml = str(REPO / "offline_synth" / "data" / "airframes" / "rascal110.toml")
    for noise in dict.fromkeys((0.005, 0.05, shipped)):
        d = tmp_path_factory.mktemp(f"rate{noise:g}")
        for extra, name in ((["--airspeed"], "rascal110_gpc_va.npz"), ([], "rascal110_gpc.npz")):
            argv = ["synth", "--airframe", toml, *extra, "--rate-noise", repr(noise), "--out", str(d / name)]
            assert main(argv) == 0
        out[noise] = d
    return out


def test_synth_command_makes_the_shipped_gains(rascal_gains: dict[float, Path]) -> None:
    for f in ("rascal110_gpc_va.npz", "rascal110_gpc.npz"):
        shipped_path = REPO / "onboard" / "data" / f
        made = np.load(rascal_gains[_recorded_rate_noise(shipped_path)] / f)
        shipped = np.load(shipped_path)
        numeric = [k for k in shipped.files if shipped[k].dtype.kind in "fc"]
        assert numeric and set(numeric) <= set(made.files)
        for k in numeric:  # equal here; 1e-10 between BLAS thread counts (the synthesis's round-off)
            assert np.allclose(made[k], shipped[k], rtol=1e-8, atol=1e-9), (f, k)


def test_rate_noise_weight_cuts_the_rate_path_into_the_wind(rascal_gains: dict[float, Path]) -> None:
    from onboard.error_model import SensorNoiseModel, build_error_model
    from onboard.gain_file import read_gain_file

    only_rates = SensorNoiseModel(position_m=1e-9, attitude_rad=1e-9, rate_radps=0.05, airspeed_mps=1e-9)

    def along_sigma(noise: float) -> float:
        m = build_error_model(
            read_gain_file(rascal_gains[noise] / "rascal110_gpc_va.npz"), only_rates, 76.0, 0.05
        )
        return math.sqrt(m.hph[1][0, 0])  # track frame: row 0 is along the track

    before, after = along_sigma(0.005), along_sigma(0.05)
    # measured 0.052 and 0.001 m/s per 0.05 rad/s of white rate noise at 50 Hz (README notes)
    assert before > 0.03 and after < before / 10.0
