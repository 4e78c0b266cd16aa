"""The sequential actuator test of the model-consistency monitor (issue #18, onboard.consistency,
onboard.actuator_check): Page's CUSUM of each rival map's per-step likelihood-ratio statistic
D_{h,b} per measurement group, accumulated over all checked time.

Sources of the expected values:
- Lindley's recursion G_k = max(0, G_{k−1} + D_k) written out step by step (the monitor sums a
  chunk at once);
- the rival test's closed form (onboard.actuator_check): with innovations equal to what rival h
  predicts away (ν = C δ_h: h is the truth, noise-free) D_{h,b} = +E_{h,b} every step, so its
  CUSUM is Σ E_{h,b} (it never returns to 0); with ν = 0 (the map in use is the truth)
  D = −E ≤ 0 and every CUSUM stays 0;
- JSON lines version 5 (onboard/sinks/jsonl_sink.py's docstring): the field written is the one
  read back; a version-4 line reads with no evidence;
- bench/consistency_fit.py's rule: bound = max(CUSUM_FLOOR, cusum margin × the largest G, rounded
  up to two significant digits).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from onboard.actuator_check import ActuatorCheck
from onboard.consistency import (
    ACTUATOR_KEYS,
    CUSUM_FLOOR,
    CUSUM_GROUPS,
    GAIN_BOUNDS_KEY,
    ConsistencyConfig,
    ConsistencyMonitor,
)
from onboard.error_cov import UncertaintyConfig, model_for
from onboard.error_model import InnovationModel
from onboard.gain_file import GainFile, measured_state_indices, read_gain_file
from tests.bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "onboard" / "data"
Q_M = UncertaintyConfig().mean_wind_walk_m2ps3
SIGMA_W2 = 0.5


@pytest.fixture(scope="module")
def nominal_va() -> GainFile:
    return read_gain_file(DATA / "mtd_nominal_va.npz")


@pytest.fixture(scope="module")
def innovation(nominal_va: GainFile) -> InnovationModel:
    m = model_for(nominal_va, UncertaintyConfig(), 76.0).innovation
    assert m is not None
    return m


def _blocks(gain: GainFile) -> list[tuple[int, int]]:
    # attitude, rates, airspeed in the gain's measurement order [X (3), Θ (3), ω (3), V_a]
    return [(3, 6), (6, 9), (9, 10)][: 2 + (gain.n_y > 9)]


def _weights(s: np.ndarray, blocks: list[tuple[int, int]]) -> np.ndarray:
    w = np.zeros_like(s)
    for a, b in blocks:
        w[a:b, a:b] = np.linalg.inv(s[a:b, a:b])
    return w


def test_chunked_cusum_is_lindleys_recursion() -> None:
    """The monitor's vectorised chunk update equals G_k = max(0, G_{k−1} + D_k) step by step,
    over chunks of uneven length (0, 1, 7 and 25 steps) and increments of either sign; the
    largest G kept is the largest at a chunk's end."""
    rng = np.random.default_rng(54)
    mon = ConsistencyMonitor(None, 10, 50.0, ConsistencyConfig(), Q_M)
    mon._cus = np.zeros((3, 6))
    mon.max_cusum = np.zeros((3, 6))
    g = np.zeros((3, 6))
    best = np.zeros((3, 6))
    for n in (7, 25, 0, 1, 25, 25, 3):
        d = rng.normal(-0.2, 1.0, (n, 3, 6))
        for k in range(n):
            g = np.maximum(0.0, g + d[k])
        if n:
            best = np.maximum(best, g)
        mon._cusum(d)
        np.testing.assert_allclose(mon._cus, g, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(mon.max_cusum, best, rtol=1e-12, atol=1e-12)


def _drive(gain: GainFile, model: InnovationModel, truth: int | None, steps: int, cfg: ConsistencyConfig,
           rng: np.random.Generator) -> tuple[ConsistencyMonitor, np.ndarray, list[str]]:  # fmt: skip
    """A monitor fed Δu (random surface inputs) and innovations ν = C δ_truth of a reference
    ActuatorCheck stepped on the same Δu (ν = 0 when truth is None), starting a segment at t=0;
    returns it, Σ E_{truth,b} over the steps from skip_s on (per group), and the statuses."""
    sel = measured_state_indices(gain)
    assert sel is not None
    ref = ActuatorCheck(gain, sel)
    mon = ConsistencyMonitor(None, gain.n_y, gain.meta.rate_hz, cfg, Q_M, ActuatorCheck(gain, sel))
    mon.start_segment(0.0, model)
    blocks = _blocks(gain)
    w = _weights(model.covariance(SIGMA_W2, Q_M), blocks)
    rate = gain.meta.rate_hz
    e_sum = np.zeros(len(blocks))
    statuses = []
    for k in range(steps):
        du = np.concatenate([[0.0], rng.standard_normal(3) * 0.02])
        nu = np.zeros(gain.n_y) if truth is None else ref._delta[sel, truth].copy()
        d, e = ref.run(nu[None, :], w, du[None, :], np.ones(1, dtype=bool), blocks)
        if truth is not None and k / rate >= cfg.skip_s:
            e_sum += e[0, :, truth]
            np.testing.assert_allclose(d[0, :, truth], e[0, :, truth], rtol=1e-9, atol=1e-300)
        statuses.append(mon.update(k / rate, nu, SIGMA_W2, du).status)
    mon._flush()
    return mon, e_sum, statuses


def test_cusum_of_the_true_rival_is_its_accumulated_energy(
    nominal_va: GainFile, innovation: InnovationModel
) -> None:
    """ν = C δ_h (rival h is the truth): the monitor's CUSUM of rival h on each group is
    Σ E_{h,b} (D = +E: closed form), from skip_s into the segment on; ν = 0 (the map in
    use is the truth): every CUSUM stays 0 (D = −E ≤ 0)."""
    cfg = ConsistencyConfig()
    h = ACTUATOR_KEYS.index("elevator_sign")
    mon, e_sum, _ = _drive(nominal_va, innovation, h, 600, cfg, np.random.default_rng(1))
    assert np.all(e_sum > 0)
    np.testing.assert_allclose(mon._cus[:, h], e_sum, rtol=1e-8)
    np.testing.assert_allclose(mon.max_cusum[:, h], e_sum, rtol=1e-8)
    mon0, _, statuses = _drive(nominal_va, innovation, None, 600, cfg, np.random.default_rng(1))
    assert np.all(mon0.max_cusum == 0.0)
    assert "mismatch" not in statuses


def test_the_sequential_test_trips_before_a_window_fills(
    nominal_va: GainFile, innovation: InnovationModel
) -> None:
    """With rival h the truth and its bound on the airspeed set to half of Σ E over 4 s, the rows
    are a mismatch before min_window_s (5 s) of checked time, when the window test could not yet
    decide; the reason names the rival and the group; the summary carries the largest G per
    rival and group and the bounds."""
    h = ACTUATOR_KEYS.index("elevator_sign")
    _, e_sum, _ = _drive(nominal_va, innovation, h, 200, ConsistencyConfig(), np.random.default_rng(2))
    bound = 0.5 * float(e_sum[2])  # Σ E_airspeed over its first 4 s (steps from skip_s = 3 s to 4 s)
    big = tuple((None, None, None) for _ in ACTUATOR_KEYS)
    cb = tuple((None, None, bound) if k == h else row for k, row in enumerate(big))
    cfg = ConsistencyConfig(actuator_cusum_bounds=cb)
    mon, _, statuses = _drive(nominal_va, innovation, h, 400, cfg, np.random.default_rng(2))
    first = statuses.index("mismatch")
    assert first < 200  # (a chunk's end after the CUSUM passed the bound: before 4 s)
    assert mon.first_mismatch_checked_s is not None and mon.first_mismatch_checked_s < cfg.min_window_s
    assert mon.trips == {"actuators: elevator sign reversed": 1}
    assert (
        mon._reason.startswith(
            "model mismatch: actuators, elevator sign reversed fits the motion better (evidence "
        )
        and "on the airspeed against bound" in mon._reason
    )
    summ = mon.summary("g.npz", "MTD")
    assert summ["actuator_cusum_bounds"]["elevator_sign"]["airspeed"] == bound  # type: ignore[index]
    assert summ["actuator_max_cusum"]["elevator_sign"]["airspeed"] >= bound  # type: ignore[index]
    assert summ["mismatch_s"] == pytest.approx((400 - first) / nominal_va.meta.rate_hz)


def test_evidence_carries_over_segments_and_a_restart_clears_it(
    nominal_va: GainFile, innovation: InnovationModel
) -> None:
    """A new segment keeps the CUSUMs (the evidence accumulates over all checked time; only the
    rivals' δ restart), a filter restart (a reboot) sets them to 0."""
    h = ACTUATOR_KEYS.index("rudder_sign")
    mon, _, _ = _drive(nominal_va, innovation, h, 300, ConsistencyConfig(), np.random.default_rng(3))
    before = mon._cus.copy()
    assert np.all(before[:, h] > 0)
    mon.start_segment(100.0, innovation)
    np.testing.assert_array_equal(mon._cus, before)
    mon.restart()
    assert np.all(mon._cus == 0.0)


def test_a_gain_carries_its_own_cusum_bounds(nominal_va: GainFile) -> None:
    """``extra["consistency_bounds"]["actuator_cusum"]`` sets the sequential test's bounds per
    rival and group; a malformed entry (a string, a negative, a missing rival) keeps the default."""
    base = ConsistencyConfig()
    own = {"actuator_cusum": {"elevator_sign": {"attitude": 10.0, "rates": "x", "airspeed": -1.0},
                              "rudder_sign": {"attitude": None, "rates": 5.0, "airspeed": 7.0}}}  # fmt: skip
    c = base.for_gain({GAIN_BOUNDS_KEY: own})
    e, r = ACTUATOR_KEYS.index("elevator_sign"), ACTUATOR_KEYS.index("rudder_sign")
    assert c.actuator_cusum_bounds[e] == (
        10.0,
        base.actuator_cusum_bounds[e][1],
        base.actuator_cusum_bounds[e][2],
    )
    assert c.actuator_cusum_bounds[r] == (None, 5.0, 7.0)
    a = ACTUATOR_KEYS.index("aileron_sign")
    assert c.actuator_cusum_bounds[a] == base.actuator_cusum_bounds[a]
    assert c.bounds_source == "gain file"
    assert len(CUSUM_GROUPS) == 3 and all(len(row) == 3 for row in base.actuator_cusum_bounds)


def test_jsonl_v5_carries_the_evidence_and_v4_lines_still_read(
    nominal_va: GainFile, innovation: InnovationModel
) -> None:
    """A row with the monitor's state is written with ``actuator_evidence`` (version 5) and read
    back with the same numbers; the same line without it (version 4) reads with none."""
    from onboard.rows import EstimateRow
    from onboard.sinks.jsonl_sink import parse_jsonl_line, row_to_json_dict

    h = ACTUATOR_KEYS.index("aileron_sign")
    mon, _, _ = _drive(nominal_va, innovation, h, 300, ConsistencyConfig(), np.random.default_rng(4))
    st = mon._state
    ev = st.actuator_evidence[h] if st.actuator_evidence else None
    assert ev is not None and ev > 0
    row = EstimateRow(time_s=1.0, valid=True, wind_ned_mps=np.zeros(3), var_ned_m2ps2=np.zeros(3), reason="",
                      cov_ned=np.zeros((3, 3)), parametric=True, consistency=st)  # fmt: skip
    d = row_to_json_dict(row)
    assert set(d["actuator_evidence"]) == set(ACTUATOR_KEYS)
    back = parse_jsonl_line(json.dumps(d))
    assert back.consistency is not None
    assert back.consistency.actuator_evidence == st.actuator_evidence
    del d["actuator_evidence"]
    v4 = parse_jsonl_line(json.dumps(d))
    assert v4.consistency is not None and v4.consistency.actuator_evidence == ()
    assert v4.consistency.actuator_z == back.consistency.actuator_z


def _fit_module() -> ModuleType:
    return load_bench("consistency_fit")


def test_fit_takes_the_cusum_bounds_from_the_replay_summaries(tmp_path: Path) -> None:
    """bench/consistency_fit.py: per rival and group, max(CUSUM_FLOOR, round_up(cusum margin ×
    the largest G over the flights' summaries)); a flight without a summary adds nothing."""
    fit = _fit_module()
    maxima = [{"elevator_sign": {"attitude": 10.0, "rates": 700.0, "airspeed": 201.0}},
              {"elevator_sign": {"attitude": 0.0, "rates": 1234.0, "airspeed": 150.0}}]  # fmt: skip
    paths = []
    for i, mc in enumerate([*maxima, None]):
        d = tmp_path / "flights" / f"f{i}"
        d.mkdir(parents=True)
        row = {"time_s": 1.0, "nis": {"attitude": 1.0, "rates": 2.0, "airspeed": 1.0}, "nis_ratio": 0.1}
        (d / "replay.jsonl").write_text(json.dumps(row) + "\n")
        if mc is not None:
            summ = {"estimator": {"consistency": {"actuator_max_cusum": mc}}}
            (d / "replay_summary.json").write_text(json.dumps(summ))
        paths.append(d / "replay.jsonl")
    res = fit.fit(paths, 1.5, False, 2.5)
    cb = res["actuator_cusum_bounds"]
    # 2.5 × 10 = 25 < the floor; 2.5 × 1234 = 3085 → 3100; 2.5 × 201 = 502.5 → 510
    assert cb["elevator_sign"] == {"attitude": CUSUM_FLOOR, "rates": 3100.0, "airspeed": 510.0}
    assert cb["aileron_sign"] == {"attitude": None, "rates": None, "airspeed": None}


def test_fitted_bounds_written_into_a_gain_are_read_back(nominal_va: GainFile, tmp_path: Path) -> None:
    """--write-gain stores the sequential test's bounds beside the others; the runtime's
    ConsistencyConfig.for_gain reads them back."""
    from onboard.gain_file import write_gain_file

    fit = _fit_module()
    p = tmp_path / "g.npz"
    write_gain_file(p, dataclasses.replace(nominal_va, extra=dict(nominal_va.extra)))
    cb = {k: {g: 100.0 + i for g in CUSUM_GROUPS} for i, k in enumerate(ACTUATOR_KEYS)}
    fit.write_gain(
        p, {"attitude": 6.0, "rates": 40.0, "airspeed": 5.0, "position": None, "actuator_cusum": cb}
    )
    c = ConsistencyConfig().for_gain(read_gain_file(p).extra)
    assert c.actuator_cusum_bounds == tuple((100.0 + i,) * 3 for i in range(len(ACTUATOR_KEYS)))
    assert c.bound_rates == 40.0


def test_fit_leaves_out_the_nis_of_windows_the_monitor_does_not_judge(tmp_path: Path) -> None:
    """A row can carry a verdict (the sequential test's) before its window holds min_window_s;
    its NIS is not judged then (ConsistencyMonitor._verdict), so the fit must not take it:
    bound = 1.5 × the largest NIS of the judged rows only (1.5 × 4 = 6.0, not 1.5 × 100)."""
    fit = _fit_module()
    d = tmp_path / "flights" / "f0"
    d.mkdir(parents=True)
    rows = [{"time_s": 1.0, "nis": {"attitude": 100.0}, "nis_ratio": 1.5, "nis_window_s": 3.0},
            {"time_s": 30.0, "nis": {"attitude": 4.0}, "nis_ratio": 0.5, "nis_window_s": 20.0}]  # fmt: skip
    (d / "replay.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    res = fit.fit([d / "replay.jsonl"], 1.5, False, 2.5)
    assert res["max"]["attitude"] == 4.0 and res["bounds"]["attitude"] == 6.0
