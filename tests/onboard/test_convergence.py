"""Convergence gating on sitl flights (issue #14 item 4): no row is valid before the filter has
converged, at the start, after each turn, and after a reboot that restarts the filter.

The expected behaviour's source: the gate's definition (a row is valid only when its total
horizontal 1-σ, the largest eigenvalue of the north-east block of cov_total_ned, is below the
limit, 1.0 m/s by default) and the error covariance's prior: with an airspeed, the wind
triangle's error at the first sample (the gust about the low-passed wind, σ_u ≈ 1.5 m/s at the
turbulence prior σ_w = 1 m/s); without one, 10 m/s per axis.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from onboard.cli import load_gain
from onboard.estimator import Estimator
from onboard.rows import EstimateRow
from onboard.sources.tlog import read_tlog

LIMIT = 1.0
DATA = Path(__file__).resolve().parents[2] / "onboard" / "data"


def _sigma_h(row: EstimateRow) -> float:
    c = row.cov_total_ned
    assert c is not None
    return math.sqrt(float(np.linalg.eigvalsh(c[:2, :2]).max()))


def _replay(tlog: Path, gain_name: str | None = None) -> tuple[list[EstimateRow], Estimator]:
    gain = load_gain(None if gain_name is None else str(DATA / gain_name))
    est = Estimator(gain)
    return est.feed_many(read_tlog(tlog)), est


def test_start_converges_before_the_first_valid_row(box120_tlog: Path) -> None:
    """The first filter steps are "converging: sigma_h X m/s" rows (wind kept, total covariance
    written), σ_h falling from the wind triangle's prior; the first valid row and every valid
    row after it has σ_h below the limit; the valid rows still cover much of the flight."""
    rows, est = _replay(box120_tlog)
    stepped = [r for r in rows if r.valid or r.reason.startswith("converging")]
    first = stepped[0]
    assert first.reason.startswith("converging: sigma_h ") and first.reason.endswith(" m/s")
    assert 1.2 < _sigma_h(first) < 3.0  # the triangle's prior, σ_u ≈ 1.5 m/s
    assert np.all(np.isfinite(first.wind_ned_mps))  # the estimate is kept, not promised
    conv = []
    for r in stepped:
        if r.valid:
            break
        conv.append(_sigma_h(r))
    assert len(conv) > 10
    # it falls (the transient decays; the turbulence estimate and the parametric part move it
    # a little between the 0.5 s updates)
    every = conv[::25]
    assert all(b <= 1.05 * a for a, b in itertools.pairwise(every)) and conv[-1] < conv[0]
    for r in rows:
        if r.valid:
            assert _sigma_h(r) < LIMIT
            assert r.cov_total_ned is not None and r.turb_var_vert_m2ps2 is not None
        elif r.reason.startswith("converging"):
            assert float(r.reason.split()[2]) >= LIMIT - 0.05  # the reason's σ_h (one decimal)
    # (this light-turbulence box: 48 % of its rows valid, 16 % converging, 34 % in its turns;
    # the issue's ≥ 50 % goal is for moderate `passes`, on bench/calibration.py)
    assert sum(r.valid for r in rows) > 0.4 * len(rows)
    assert est.counters.converging == len(conv) + sum(
        1 for r in rows[rows.index(stepped[len(conv)]) :] if r.reason.startswith("converging"))  # fmt: skip


def test_turn_grows_the_wind_uncertainty_and_carries_it(box120_tlog: Path) -> None:
    """A box: each turn ends a segment. The first row of the next segment has a larger total
    horizontal σ than the last row before the turn (the turn's gap grew the wind part and the
    rigid-body states restarted), but the wind is carried: it is valid again well before the
    start's convergence time."""
    rows, _ = _replay(box120_tlog)
    start_steps = next(i for i, r in enumerate(rows) if r.valid)
    seen = 0
    for i in range(1, len(rows)):
        prev, cur = rows[i - 1], rows[i]
        if prev.cov_total_ned is None and cur.cov_total_ned is not None:  # a new segment
            j = i - 1
            while j >= 0 and rows[j].cov_total_ned is None:
                j -= 1
            if j < start_steps:
                continue
            before = rows[j]
            assert _sigma_h(cur) > _sigma_h(before)
            k = i
            while k < len(rows) and not rows[k].valid:
                k += 1
            if k < len(rows):
                assert k - i < start_steps
            seen += 1
    assert seen >= 3


@pytest.fixture(scope="module")
def reboot_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """90 s of `passes`, light turbulence, the autopilot silent for 35 s at 40 s (a reboot
    longer than carry_wind_max_s, 30 s: the filter restarts)."""
    from sitl.faults import parse_faults
    from sitl.scenario import FlightConfig, fly

    p = tmp_path_factory.mktemp("reboot") / "f.tlog"
    fly(FlightConfig(scenario="passes", seed=4, duration_s=90.0, turbulence="light", tlog_path=str(p),
                     faults=parse_faults(["reboot@40:35"])))  # fmt: skip
    return p


def test_a_restart_after_a_reboot_converges_again(reboot_tlog: Path) -> None:
    rows, est = _replay(reboot_tlog)
    assert est.counters.reboots == 1
    t_reboot = next(r.time_s for r in rows if r.reason.startswith("autopilot reboot")) if any(
        r.reason.startswith("autopilot reboot") for r in rows) else 40.0  # fmt: skip
    after = [r for r in rows if r.time_s > t_reboot and (r.valid or r.reason.startswith("converging"))]
    assert after and after[0].reason.startswith("converging")
    assert _sigma_h(after[0]) > LIMIT  # back at the prior: the filter restarted


def test_without_an_airspeed_the_start_is_the_10_mps_prior(no_airspeed_tlog: Path) -> None:
    """No airspeed, no wind triangle: the no-airspeed gain's first row's σ_h is about the
    10 m/s prior (times the transient inflation, less one step of decay), and it still
    converges within the flight."""
    rows, _ = _replay(no_airspeed_tlog, "mtd_gpc.npz")
    stepped = [r for r in rows if r.valid or r.reason.startswith("converging")]
    assert _sigma_h(stepped[0]) > 9.0
    assert any(r.valid for r in rows)
    assert all(_sigma_h(r) < LIMIT for r in rows if r.valid)
