"""bench/calibration.py with `--engine jsbsim --aircraft NAME` (issue #15 Acceptance): the flights
it asks sitl for, its flight cache's key and its default gain and output directory.

Nothing is flown: the flight cache is checked against sidecar configs built the way sitl writes
them (sitl/scenario.py sidecar_meta: asdict(FlightConfig) less "home" and the ENGINE_FIELDS;
sitl/engine_jsbsim.py sidecar_meta_jsbsim: less "home" only).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from sitl.scenario import ENGINE_FIELDS, FlightConfig
from tests.bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[2]


def _bench() -> ModuleType:
    return load_bench("calibration")


cal = _bench()


def _write_cache(d: Path, cfg: FlightConfig) -> None:
    """The files _cached_flight looks for, the sidecar's config as sitl writes it."""
    d.mkdir(parents=True)
    c = {k: v for k, v in asdict(cfg).items() if k != "home"}
    if cfg.engine == "windgpc":
        c = {k: v for k, v in c.items() if k not in ENGINE_FIELDS}
    (d / "truth.json").write_text(json.dumps({"config": c}))
    (d / "truth.csv").write_text("time_boot_us\n0\n")
    (d / "flight.tlog").write_bytes(b"")


def _cfg(spec: Any, **kw: Any) -> FlightConfig:
    """The FlightConfig sitl flies for `spec` (bench/calibration.py fly: the same fields)."""
    return FlightConfig(scenario=spec.scenario, seed=spec.sitl_seed, duration_s=spec.duration_s,
                        turbulence=spec.level, wind_ned_mps=spec.wind_ned_mps,
                        lowpass_cutoff_hz=spec.lowpass_hz, **kw)  # fmt: skip


def test_jsbsim_flights_pair_with_the_mtds_and_ask_sitl_for_the_aircraft() -> None:
    args = (["passes", "box"], ["none", "moderate"], 2, 1000, 60.0, 0.05)
    mtd = cal.flight_specs(*args)
    jsb = cal.flight_specs(*args, "jsbsim", "Talon", "jsbsim")
    # the same winds and sitl seeds for every engine (the draw is keyed by scenario, level, seed only)
    assert [(s.wind_ned_mps, s.sitl_seed) for s in mtd] == [(s.wind_ned_mps, s.sitl_seed) for s in jsb]
    # the MTD's cache names are the ones earlier runs wrote; the JSBSim ones name the aircraft
    assert mtd[0].name == "passes-none-s1000-d60"
    assert jsb[0].name == "jsbsim-Talon-jsbsim-passes-none-s1000-d60"
    assert len({s.name for s in mtd + jsb}) == len(mtd) + len(jsb)
    assert mtd[0].engine_args() == ["--params", "sampled"]
    want = ["--engine", "jsbsim", "--aircraft", "Talon", "--turbulence-model", "jsbsim"]
    assert jsb[0].engine_args() == want


def test_the_flight_cache_is_keyed_by_engine_aircraft_and_turbulence_model(tmp_path: Path) -> None:
    args = (["passes"], ["moderate"], 1, 1000, 60.0, 0.05)
    mtd = cal.flight_specs(*args)[0]
    rascal = cal.flight_specs(*args, "jsbsim", "Rascal110", "jsbsim")[0]
    talon = cal.flight_specs(*args, "jsbsim", "Talon", "jsbsim")[0]
    rascal_sitl = cal.flight_specs(*args, "jsbsim", "Rascal110", "sitl")[0]
    d_r = tmp_path / "rascal"
    _write_cache(d_r, _cfg(rascal, engine="jsbsim", aircraft="Rascal110", turbulence_model="jsbsim"))
    assert cal._cached_flight(d_r, rascal)
    assert not cal._cached_flight(d_r, talon)
    assert not cal._cached_flight(d_r, rascal_sitl)
    assert not cal._cached_flight(d_r, mtd)
    d_m = tmp_path / "mtd"
    _write_cache(d_m, _cfg(mtd, params="sampled"))
    assert cal._cached_flight(d_m, mtd)
    assert not cal._cached_flight(d_m, rascal)


def test_jsbsim_defaults_to_the_aircrafts_gain_and_its_own_output_directory() -> None:
    a = cal.parse_args(["--engine", "jsbsim", "--aircraft", "Talon"])
    assert a.replay_extra == ["--gain", str(REPO / "onboard" / "data" / "talon_gpc_va.npz")]
    assert a.out == str(REPO / "out" / "calibration_jsbsim_talon")
    assert a.turbulence_model == "jsbsim"
    # the shipped gain's synth_config records its cutoff (offline_synth writes 0.05 Hz for both aircraft)
    assert a.lowpass_hz == pytest.approx(0.05)
    given = cal.parse_args(["--engine", "jsbsim", "--replay-args=--gain onboard/data/mtd_gpc_va.npz"])
    assert given.aircraft == "Rascal110" and given.replay_extra == ["--gain", "onboard/data/mtd_gpc_va.npz"]
    assert cal.parse_args([]).out == str(REPO / "out" / "calibration")


@pytest.mark.parametrize("argv", [["--aircraft", "Talon"], ["--turbulence-model", "sitl"],
                                  ["--engine", "jsbsim", "--aircraft", "NoSuchPlane"]])  # fmt: skip
def test_bad_engine_arguments_are_one_line_usage_errors(argv: list[str]) -> None:
    with pytest.raises(cal.UsageError):
        cal.parse_args(argv)
