"""The no-airspeed fallback gain (issue #17 item 10): a log without VFR_HUD, and an airspeed that
stops, sticks or goes implausible, with the default (airspeed) gain.

Attacks: a log without VFR_HUD gave, with the default gain, only "no data yet: airspeed"
rows; nothing fell back when the pitot failed. Sources of the expected values: the replay of
the same log with the paper's no-airspeed gain mtd_gpc.npz (the same filter: rows equal), the
detectors' own definitions (onboard.gating.AirspeedCheck: the thresholds of EstimatorConfig),
and the linear blend's arithmetic (onboard.filter.FilterPair).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onboard.cli import load_fallback, load_gain, shipped_gain_path
from onboard.config import OnboardConfig
from onboard.errors import GainFileError
from onboard.estimator import Estimator, fallback_problem
from onboard.estimator_types import EstimatorConfig
from onboard.filter import FilterPair, WindFilter
from onboard.gating import AirspeedCheck
from onboard.pipeline import Pipeline, PipelineConfig
from onboard.rows import EstimateRow
from onboard.sinks.jsonl_sink import parse_jsonl_line, row_to_json_dict
from onboard.sources.tlog import read_tlog
from tests.onboard.test_replay_batches import _ListSink

V_TRIM = 20.3  # the shipped gains' trim airspeed (gain meta trim_airspeed_mps)


def _gain(name: str) -> Any:
    return load_gain(str(shipped_gain_path(name)))


def _replay(log: Path, est: Estimator, cols: bool = True) -> tuple[list[EstimateRow], dict[str, Any]]:
    sink = _ListSink()
    pipe = Pipeline(est, [sink], cfg=PipelineConfig(replay_columns=cols))
    summary = asyncio.run(pipe.run_replay(read_tlog(log)))
    return sink.rows, summary


def test_no_vfr_hud_uses_the_fallback_gain_from_the_start(no_airspeed_tlog: Path) -> None:
    """Attack: every row "no data yet: airspeed". Now: the rows of the default gain with its
    fallback equal those of --gain mtd_gpc.npz on the same log (<= 1e-12; the reasons equal
    too), valid rows > 0, each marked airspeed "none", gain "no-airspeed"; both replay paths."""
    va, na = _gain("mtd_gpc_va.npz"), _gain("mtd_gpc.npz")
    ref, _ = _replay(no_airspeed_tlog, Estimator(na))
    for cols in (True, False):
        rows, summary = _replay(no_airspeed_tlog, Estimator(va, fallback=na), cols)
        assert len(rows) == len(ref)
        assert sum(r.valid for r in rows) == sum(r.valid for r in ref) > 1000
        for a, b in zip(rows, ref, strict=True):
            assert (a.time_s, a.valid, a.reason) == (b.time_s, b.valid, b.reason)
            if a.valid:
                np.testing.assert_allclose(a.wind_ned_mps, b.wind_ned_mps, rtol=0, atol=1e-12)
                np.testing.assert_allclose(a.cov_ned, b.cov_ned, rtol=0, atol=1e-12)
                assert (a.airspeed, a.gain) == ("none", "no-airspeed")
        air = summary["estimator"]["airspeed"]
        assert air["switches"] == 0 and air["time_on_airspeed_gain_s"] == 0
        # every filter step on the fallback: the valid rows and those still converging (issue #14)
        steps = summary["rows_valid"] + summary["estimator"]["converging"]
        assert air["time_on_fallback_gain_s"] == pytest.approx(0.02 * steps)


def test_no_vfr_hud_without_fallback_says_why(no_airspeed_tlog: Path) -> None:
    """No fallback gain: the old behaviour, every row invalid, now with the reason naming it."""
    rows, _ = _replay(no_airspeed_tlog, Estimator(_gain("mtd_gpc_va.npz")))
    assert not any(r.valid for r in rows)
    assert sum(r.reason == "no data yet: airspeed (VFR_HUD); no fallback gain" for r in rows) > 2000


# ------------------------------------------------------------------ the detectors
def _check(**kw: float) -> AirspeedCheck:
    return AirspeedCheck(EstimatorConfig(**kw), V_TRIM)


def test_stale_and_none() -> None:
    c = _check()
    assert c.check(10.0, 20.0, None, 20.0, 0.5) == "none"  # no VFR_HUD seen
    assert c.check(10.0, 20.0, 9.5, 20.0, 0.5) == "ok"
    assert c.check(10.0, 20.0, 8.9, 20.0, 0.5) == "stale"  # 1.1 s > airspeed_stale_s 1.0


@pytest.mark.parametrize("airspeed", [None, -1.0, 0.0, 0.49 * V_TRIM, 2.01 * V_TRIM, math.inf])
def test_implausible_values(airspeed: float | None) -> None:
    """NaN (the alignment's None), negative, outside [0.5, 2] V_trim."""
    assert _check().check(10.0, airspeed, 10.0, 20.0, 0.5) == "implausible"


def test_plausible_bounds() -> None:
    c = _check()
    assert c.check(10.0, 0.5 * V_TRIM, 10.0, 20.0, 0.5) == "ok"
    assert c.check(10.02, 2.0 * V_TRIM, 10.02, 20.0, 0.5) == "ok"


def test_stuck_while_the_groundspeed_changes() -> None:
    """Constant airspeed (within 0.05 m/s) for more than 3 s while the groundspeed ramps 1 m/s/s:
    stuck from the first step past 3 s; a noisy airspeed (0.2 m/s steps) never is."""
    c = _check()
    out = [c.check(0.02 * k, 20.0 + 0.01 * (k % 2), 0.02 * k, 18.0 + 0.02 * k, 0.5) for k in range(200)]
    first = out.index("stuck")
    assert set(out[:first]) == {"ok"} and set(out[first:]) == {"stuck"}
    assert first == 151  # t = 3.02 s > airspeed_stuck_s 3.0 (groundspeed moved 3 m/s > 1)
    c = _check()
    out = [c.check(0.02 * k, 20.0 + 0.2 * (k % 2), 0.02 * k, 18.0 + 0.02 * k, 0.5) for k in range(400)]
    assert set(out) == {"ok"}


def test_a_reboot_forgets_the_old_clocks_airspeed() -> None:
    """Found in review: the airspeed's boot time and the stuck detector's start are boot times;
    an autopilot reboot (the clock back to ~0) left them on the old clock, so a pitot that sent
    nothing after the reboot was never "stale" (t - airspeed_boot_s < 0) and a stuck one never
    "stuck" (t - t0 < 0) until the new clock passed the old times. After
    StreamAlignment.reboot and AirspeedCheck.restart: "none" until a VFR_HUD of the new clock,
    and the stuck detector starts again from the first sample (3.02 s, as above)."""
    from onboard.alignment import StreamAlignment

    cfg = EstimatorConfig()
    al = StreamAlignment(cfg.health, cfg.expected_rate_hz, 0.02)
    al.airspeed, al.airspeed_boot_s = 20.0, 1000.0
    al.reboot(None, None)
    assert (al.airspeed, al.airspeed_boot_s) == (None, None)
    c = _check()
    out = [c.check(995.0 + 0.02 * k, 20.0, 995.0 + 0.02 * k, 18.0 + 0.02 * k, 0.5) for k in range(200)]
    assert out[-1] == "stuck"
    c.restart()  # the reboot: the same stuck value on the new clock, from t = 0
    out = [c.check(0.02 * k, 20.0, 0.02 * k, 18.0 + 0.02 * k, 0.5) for k in range(200)]
    assert out.index("stuck") == 151  # (before the fix: "ok" until the new clock passed 995 s)


def test_constant_airspeed_in_steady_flight_is_not_stuck() -> None:
    """Nothing moved (groundspeed and throttle constant): a constant airspeed is plausible."""
    c = _check()
    assert {c.check(0.02 * k, 20.0, 0.02 * k, 20.0, 0.5) for k in range(1000)} == {"ok"}
    c = _check()  # the throttle moving by 0.06 > 0.05 makes it stuck
    out = [c.check(0.02 * k, 20.0, 0.02 * k, 20.0, 0.5 + 0.06 * (k > 100)) for k in range(200)]
    assert out[-1] == "stuck" and out[150] == "ok"


def test_wind_inconsistency() -> None:
    """|v_ground - w| = |(30, 0) - (0, 0)| = 30 m/s against an airspeed of 20: 10 > 6 m/s."""
    c = _check()
    assert c.inconsistent(20.0, 30.0, 0.0, 0.0, 0.0)
    assert c.check(1.0, 20.0, 1.0, 30.0, 0.5) == "implausible"
    assert not c.inconsistent(20.0, 30.0, 0.0, 10.0, 1.0)  # |(20, -1)| = 20.02
    assert c.check(1.02, 20.0, 1.02, 30.0, 0.5) == "ok"


# ------------------------------------------------------------------ the switch
def test_blend_is_linear_and_bounded() -> None:
    """A switch between estimates 1 m/s apart (> 0.3) is blended: row i of N = 100 steps is
    old + i/(N+1) (new - old) (convex), so no row moves more than 1/101 m/s; a switch of
    0.2 m/s (<= 0.3) is not blended."""
    g = _gain("mtd_nominal_va.npz")
    pair = FilterPair(WindFilter(g), WindFilter(_gain("mtd_nominal.npz")), 100)
    z, c0 = np.zeros(3), np.zeros((3, 3))
    one = np.array([1.0, 0.0, 0.0])
    assert pair.select(0, z, c0, one, c0)[2] == 0  # first step: the airspeed filter
    means = [pair.select(1, None, None, one, c0)[0][0] for _ in range(101)]
    assert pair.switches == 1 and pair.jumps == [1.0]
    np.testing.assert_allclose(means[:100], np.arange(1, 101) / 101, rtol=0, atol=1e-15)
    assert means[100] == 1.0
    pair.select(0, one + np.array([0.2, 0.0, 0.0]), c0, one, c0)
    assert pair.jumps[-1] == pytest.approx(0.2) and pair.blend_left == 0


def test_fallback_must_be_the_companion() -> None:
    va, na = _gain("mtd_gpc_va.npz"), _gain("mtd_gpc.npz")
    assert fallback_problem(va, na) is None
    assert "V_a" in str(fallback_problem(va, va))
    assert "state space" in str(fallback_problem(va, _gain("mtd_nominal.npz")))
    with pytest.raises(ValueError, match="state space"):
        Estimator(va, fallback=_gain("mtd_nominal.npz"))


def test_cli_finds_the_companion_by_name(tmp_path: Path) -> None:
    va = _gain("mtd_gpc_va.npz")
    fb = load_fallback(OnboardConfig(), va)
    assert fb is not None and fb.n_y == 9
    assert load_fallback(OnboardConfig(fallback_gain="none"), va) is None
    assert load_fallback(OnboardConfig(), _gain("mtd_gpc.npz")) is None  # no airspeed: none needed
    lone = tmp_path / "lone_va.npz"
    lone.write_bytes(shipped_gain_path("mtd_gpc_va.npz").read_bytes())
    assert load_fallback(OnboardConfig(gain=str(lone)), va) is None  # no lone.npz beside it
    bad = str(shipped_gain_path("mtd_nominal.npz"))
    with pytest.raises(GainFileError, match="state space"):
        load_fallback(OnboardConfig(fallback_gain=bad), va)


def test_jsonl_carries_the_airspeed_fields() -> None:
    row = EstimateRow.from_cov(1.0, [1.0, 2.0, 0.0], np.eye(3), True)
    assert "airspeed" not in row_to_json_dict(row)  # version 1 lines: unchanged
    row.__dict__.update(airspeed="stuck", gain="blend")
    d = row_to_json_dict(row)
    assert (d["airspeed"], d["gain"]) == ("stuck", "blend")
    import json

    back = parse_jsonl_line(json.dumps(d))
    assert (back.airspeed, back.gain) == ("stuck", "blend")
