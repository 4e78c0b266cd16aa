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
from onboard.estimator import Estimator, FilterStepInput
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
    """The ULog reader maps airspeed_validated (else airspeed) .true_airspeed_m_s to VfrHud with
    the topic's timestamp: checked on the real PX4 logs that have it (skip otherwise).

    Source: pyulog's own decoding of the same topic (the reference ULog parser): the lowest
    instance of the first topic of onboard.sources.ulog.AIRSPEED_TOPICS present, its finite
    values within the reader's sanity limit (1000 m/s, 10 MAX_WIND_MPS), float32 widened to
    float64 (exact): the same (timestamp, airspeed) pairs, value for value."""
    real = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
    logs = sorted(real.glob("*.ulg")) if real.is_dir() else []
    if not logs:
        pytest.skip("../shared/data/real is absent")
    from pyulog import ULog

    from onboard.errors import LogError
    from onboard.sources.ulog import AIRSPEED_TOPICS, read_ulog

    found = False
    for p in logs:
        try:
            src = read_ulog(p)
            recs = [r.record for r in src]
        except LogError:  # a corrupt log: the reader's own tests cover it
            continue
        hud = [r for r in recs if isinstance(r, VfrHud)]
        if not hud:
            continue
        found = True
        ulog = ULog(str(p))
        topic = next(t for t in AIRSPEED_TOPICS if any(d.name == t for d in ulog.data_list))
        data = min((d for d in ulog.data_list if d.name == topic), key=lambda d: d.multi_id).data
        v = data["true_airspeed_m_s"].astype(np.float64)
        keep = np.isfinite(v) & (np.abs(v) <= 1000.0)
        expected = sorted(zip(data["timestamp"][keep].tolist(), v[keep].tolist(), strict=True))
        got = sorted((h.time_boot_us, h.airspeed_mps) for h in hud)
        assert got == expected, p.name
    if not found:
        pytest.skip("no real ULog with an airspeed topic")


def test_airspeed_perturbation_is_vfr_hud_minus_trim(records: list[Received]) -> None:
    """Every filter step of an airspeed gain is fed Delta V_a = V_a - V_trim (the 10th entry of
    dy), V_a the newest VFR_HUD airspeed fed before the step.

    Source, in closed form: the measurement's definition (offline_synth.augment: Delta V_a =
    Delta u_r at trim, the model's airspeed perturbation about V_trim = the gain's
    trim_airspeed_mps); the same float subtraction, so equal exactly."""
    gain = _shipped("mtd_gpc_va.npz")
    v_trim = gain.meta.trim_airspeed_mps
    newest: list[float] = []  # the airspeed of the newest VFR_HUD fed so far
    fed: list[tuple[float, float]] = []  # (dy[9], V_a newest at the step) of each filter step

    def observe(s: FilterStepInput) -> None:
        fed.append((s.dy[9], newest[-1]))

    est = Estimator(gain, observer=observe)
    for r in records:
        est.feed(r)
        if isinstance(r.record, VfrHud):
            newest.append(r.record.airspeed_mps)
    assert len(fed) == est.counters.valid_steps > 0.5 * est.counters.steps
    assert all(dva == va - v_trim for dva, va in fed)
    assert len({dva for dva, _ in fed}) > 10  # the airspeed varies in turbulence: not a constant
