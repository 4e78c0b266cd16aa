"""Shared test fixtures: where ../shared is (tests that need it skip cleanly when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = (REPO / ".." / "shared").resolve()
REAL_DATA = SHARED / "data" / "real"


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/data/real is absent (as in a user's clone)")
    return REAL_DATA


@pytest.fixture(scope="session")
def box120_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 120 s sitl tlog flown once per test session (box, seed 2, light turbulence, θ drawn
    from Table 5): the flight of bench/replay_identity's box120.tlog. About 6 s to fly."""
    from sitl.scenario import FlightConfig, fly

    out = tmp_path_factory.mktemp("sitl") / "box120.tlog"
    fly(FlightConfig(scenario="box", seed=2, duration_s=120.0, turbulence="light", params="sampled",
                     tlog_path=str(out), truth_path=str(out.with_suffix(".csv"))))  # fmt: skip
    return out


@pytest.fixture(scope="session")
def no_airspeed_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60 s sitl tlog without any VFR_HUD (the sitl fault no-airspeed@0; passes, seed 5,
    light turbulence), flown once per test session."""
    from sitl.faults import parse_faults
    from sitl.scenario import FlightConfig, fly

    p = tmp_path_factory.mktemp("nopitot") / "f.tlog"
    fly(FlightConfig(scenario="passes", seed=5, duration_s=60.0, turbulence="light", tlog_path=str(p),
                     faults=parse_faults(["no-airspeed@0"])))  # fmt: skip
    return p
