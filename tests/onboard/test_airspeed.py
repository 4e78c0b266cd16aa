"""The airspeed measurement (beyond the paper): `synth --airspeed` gains and the runtime side.

The paper measures y = [X, Theta, omega]. The shipped runtime defaults (onboard/data/
mtd_*_va.npz) add Delta V_a from VFR_HUD.airspeed, which removes the along-track bias an
autopilot's slow airspeed drift causes (bench/e2e_accuracy.py has the figures).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from offline_synth.augment import AIRSPEED_STATE, AugmentConfig, augment, measurement_matrix
from onboard.estimator import Estimator
from onboard.gain_file import GainFile, read_gain_file
from onboard.records import Received, VfrHud
from onboard.sources.tlog import read_tlog
from sitl.scenario import FlightConfig, fly


def _shipped(name: str) -> GainFile:
    return read_gain_file(str(resources.files("onboard").joinpath(f"data/{name}")))


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> list[Received]:
    """A 40 s sitl flight of the nonlinear model (light turbulence), as the runtime reads it."""
    d = tmp_path_factory.mktemp("aspd")
    fly(FlightConfig(scenario="passes", seed=3, duration_s=40.0, turbulence="light",
                     tlog_path=str(d / "f.tlog")))  # fmt: skip
    return list(read_tlog(d / "f.tlog"))


def test_measurement_row_is_u_r_with_its_noise_weight() -> None:
    # Source: the definition in offline_synth.augment: Delta V_a = Delta u_r at trim (w_0/V
    # = sin(alpha_0) dropped), noise weight noise_airspeed_mps; the first 9 rows are the paper's.
    C9, C10 = measurement_matrix(False), measurement_matrix(True)
    assert C9.shape == (9, 12) and C10.shape == (10, 12)
    np.testing.assert_array_equal(C10[:9], C9)
    assert C10[9, AIRSPEED_STATE] == 1.0 and C10[9].sum() == 1.0
    A, B, Pi = np.eye(12) * -1.0, np.zeros((12, 4)), np.zeros((12, 3))
    cfg = AugmentConfig(measure_airspeed=True, noise_airspeed_mps=0.7)
    sys = augment(A, B, Pi, cfg)
    assert sys.C.shape == (10, 15)
    assert np.isclose(np.abs(sys.F[9]).max(), 0.7) and np.count_nonzero(sys.F[9]) == 1
    assert cfg.measurement_names()[-1] == "V_a"


def test_shipped_defaults_measure_airspeed() -> None:
    # Source: onboard/cli.py SHIPPED_GAIN; the paper's gains stay beside them.
    for name in ("mtd_gpc_va.npz", "mtd_nominal_va.npz"):
        g = _shipped(name)
        assert g.n_y == 10 and g.meta.measurement_names[-1] == "V_a", name
    assert _shipped("mtd_gpc.npz").n_y == 9


def _run(gain: GainFile, recs: list[Received]) -> list:  # type: ignore[type-arg]
    est = Estimator(gain)
    return est.feed_many(recs)


def test_airspeed_gain_steps_on_vfr_hud(records: list[Received]) -> None:
    # Source: the flight is straight and level after its start, so most steps are valid with
    # VFR_HUD present (10 Hz in sitl), and every one is invalid without it.
    gain = _shipped("mtd_gpc_va.npz")
    rows = _run(gain, records)
    n_valid = sum(r.valid for r in rows)
    assert n_valid > 0.5 * len(rows)
    no_hud = [r for r in records if not isinstance(r.record, VfrHud)]
    rows2 = _run(gain, no_hud)
    assert len(rows2) == len(rows)
    assert not any(r.valid for r in rows2)
    assert {r.reason for r in rows2 if r.reason.startswith("no data yet: airspeed")}


def test_airspeed_stops_makes_steps_stale(records: list[Received]) -> None:
    # Source: EstimatorConfig.airspeed_stale_s = 1 s. VFR_HUD cut after 20 s of flight: the
    # steps more than 1 s later are invalid "stale: airspeed"; the paper's gain does not care.
    gain = _shipped("mtd_gpc_va.npz")
    t_cut = None
    kept = []
    for r in records:
        t = getattr(r.record, "time_boot_us", None)
        if t_cut is None and isinstance(t, int):
            t_cut = t + 20_000_000
        if isinstance(r.record, VfrHud) and last_t(kept) > (t_cut or 0):
            continue
        kept.append(r)
    rows = _run(gain, kept)
    late = [r for r in rows if r.time_s > 21.2]
    assert late and all(not r.valid and r.reason.startswith("stale: airspeed") for r in late)
    rows_paper = _run(_shipped("mtd_gpc.npz"), kept)
    assert any(r.valid for r in rows_paper if r.time_s > 21.2)


def last_t(recs: list[Received]) -> int:
    for r in reversed(recs):
        t = getattr(r.record, "time_boot_us", None)
        if isinstance(t, int):
            return t
    return 0


def test_ulog_airspeed_topic_is_read(tmp_path: Path) -> None:
    # Source: the ULog reader maps airspeed_validated / airspeed .true_airspeed_m_s to VfrHud
    # with the topic's timestamp; checked on the real PX4 logs that have it (skip otherwise).
    real = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
    logs = sorted(real.glob("*.ulg")) if real.is_dir() else []
    if not logs:
        pytest.skip("../shared/data/real is absent")
    from onboard.errors import LogError
    from onboard.sources.ulog import read_ulog

    found = False
    for p in logs:
        try:
            src = read_ulog(p)
            recs = [r.record for r in src]
        except LogError:  # a corrupt log: the reader's own tests cover it
            continue
        hud = [r for r in recs if isinstance(r, VfrHud)]
        if hud:
            found = True
            assert all(isinstance(h.time_boot_us, int) for h in hud)
            assert all(np.isfinite(h.airspeed_mps) for h in hud)
    if not found:
        pytest.skip("no real ULog with an airspeed topic")
