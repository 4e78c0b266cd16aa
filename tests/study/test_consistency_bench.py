"""bench/consistency.py's scoring (issue #18 Acceptance) on synthetic JSON-lines rows of the v4
form (`checked_s`, `nis_ratio`, `consistency` on every row with a filter step; turns without):
the time to flag, the false-alarm fraction, the ROC sweep, the bootstrap, the goals, and the
wrong actuator maps. Nothing is flown or replayed; every expected value is in closed form."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from tests.bench_scripts import load_bench

REPO = Path(__file__).resolve().parents[2]
DT = 0.25  # s per filter step: a binary fraction, so that sums of steps are exact


def _bench() -> ModuleType:
    return load_bench("consistency")


cb = _bench()


def rows_of(ratios: Sequence[float | None], mismatch: Sequence[bool] | None = None, turn_every: int = 0,
            group: str = "rates", sigma2: float = 0.04) -> list[dict[str, Any]]:  # fmt: skip
    """JSON-lines rows: one filter step per ratio (None: the window is still short), checked_s =
    DT, 2 DT, ...; `mismatch` (default: ratio > 1) marks the verdict and its reason; a turn row
    (no filter step, no consistency fields) after every `turn_every` steps."""
    mismatch = mismatch if mismatch is not None else [r is not None and r > 1.0 for r in ratios]
    out: list[dict[str, Any]] = []
    t = 0.0
    for k, (r, m) in enumerate(zip(ratios, mismatch, strict=True)):
        t += DT
        reason = f"model mismatch: {group}, NIS {40 * (r or 0):.1f} against bound 40" if m else ""
        out.append({"time_s": t, "valid": not m, "reason": reason, "checked_s": (k + 1) * DT,
                    "nis_ratio": r, "nis_window_s": min(20.0, (k + 1) * DT), "turb_var_vert": sigma2,
                    "consistency": "mismatch" if m else ("checking" if r is None else "consistent"),
                    "nis": {"position": None, "attitude": None, "rates": r, "airspeed": None}})  # fmt: skip
        if turn_every and (k + 1) % turn_every == 0:
            t += DT
            out.append({"time_s": t, "valid": False, "reason": "turn", "turb_var_vert": 9.0})
    return out


def ramp(n: int, null_steps: int, per_unit: int) -> list[float | None]:
    """None for the first null_steps steps, then (k - null_steps) / per_unit: it exceeds 1 first at
    step null_steps + per_unit + 1 and s at step null_steps + floor(s per_unit) + 1."""
    return [None if k < null_steps else (k - null_steps) / per_unit for k in range(n)]


def test_a_ratio_crossing_one_flags_at_that_checked_time() -> None:
    rows = rows_of(ramp(600, 20, 50), turn_every=7)  # the turn rows carry no filter step
    t = cb.table_from_rows(rows)
    # the first step with ratio > 1 is k = 20 + 50 + 1 = 71: checked_s = 72 DT = 18 s
    assert cb.first_flag_s(t) == 72 * DT
    assert cb.first_flag_s(t, 1.0) == 72 * DT  # the sweep's s = 1 agrees with the verdict
    assert cb.first_group(t) == "rates"
    assert cb.step_time_s(t) == 600 * DT  # the turns add no filter-step time
    scales = np.array([0.5, 1.0, 2.0, 100.0])
    flagged_s, first = cb.roc_flight(t, scales)
    # ratio > s first at k = 20 + floor(50 s) + 1, checked_s = (k + 1) DT; never above 100 (max 11.58)
    np.testing.assert_array_equal(first, [(20 + 25 + 2) * DT, 72 * DT, (20 + 100 + 2) * DT, math.inf])
    # rows above s: the steps k > 20 + 50 s of the 600, each DT
    np.testing.assert_array_equal(flagged_s, [(599 - 45) * DT, (599 - 70) * DT, (599 - 120) * DT, 0.0])


def test_a_matched_flight_with_k_of_n_steps_flagged_gives_k_over_n() -> None:
    n, k = 400, 7
    ratios: list[float | None] = [0.3] * n
    flags = [False] * n
    for i in np.random.default_rng(3).choice(np.arange(30, n), size=k, replace=False):
        ratios[int(i)], flags[int(i)] = 1.5, True
    t = cb.table_from_rows(rows_of(ratios, flags, turn_every=5))
    assert cb.flagged_time_s(t) / cb.step_time_s(t) == k / n
    assert cb.flagged_time_s(t, 1.0) == k * DT
    assert cb.flagged_time_s(t, 2.0) == 0.0


def test_the_verdict_not_the_ratio_is_the_goals_flag() -> None:
    # the runtime's verdict counts (a ratio above 1 without a "mismatch" verdict is not flagged at s = None)
    ratios: list[float | None] = [None] * 10 + [2.0] * 10
    t = cb.table_from_rows(rows_of(ratios, [False] * 20))
    assert cb.first_flag_s(t) == math.inf and cb.flagged_time_s(t) == 0.0
    assert cb.first_flag_s(t, 1.0) == 11 * DT and cb.first_group(t) is None


def test_rows_without_the_monitor_have_no_filter_step_time() -> None:
    v3 = [{"time_s": 0.02 * i, "valid": True, "reason": "", "turb_var_vert": 0.1} for i in range(50)]
    t = cb.table_from_rows(v3)
    assert cb.step_time_s(t) == 0.0 and cb.first_flag_s(t) == math.inf
    assert math.isnan(cb.mean_sigma_w(t))  # σ_w is read on filter-step rows only


def test_sigma_w_is_the_mean_sqrt_of_the_vertical_variance_on_filter_steps() -> None:
    t = cb.table_from_rows(rows_of([0.5] * 20, sigma2=0.09, turn_every=3))  # turns: 9.0, left out
    assert cb.mean_sigma_w(t) == pytest.approx(0.3, rel=1e-15)


def test_bootstrap_ratio_pools_time_and_identical_flights_have_no_spread() -> None:
    W = cb.resample_weights(4, 1000, np.random.default_rng(0))
    e = cb.bootstrap_ratio(np.array([1.0, 0.0, 3.0, 0.0]), np.array([10.0, 10.0, 20.0, 60.0]), W)
    assert e["est"] == 4.0 / 100.0  # Σ num / Σ den, not the mean of the per-flight ratios
    assert e["lo"] <= e["est"] <= e["hi"]
    same = cb.bootstrap_ratio(
        np.full(5, 2.0), np.full(5, 100.0), cb.resample_weights(5, 1000, np.random.default_rng(1))
    )
    assert same["lo"] == pytest.approx(0.02, rel=1e-12) and same["hi"] == pytest.approx(0.02, rel=1e-12)


def _result(kind: str, role: str, flight: str, rows: list[dict[str, Any]], level: str = "none",
            right: str | None = None) -> dict[str, Any]:  # fmt: skip
    sc = cb.score_replay(rows, {}, None, cb.SCALES)
    return {"kind": kind, "role": role, "flight": flight, "level": level, "right_kind": right, **sc}


def test_summary_goals_from_synthetic_flights() -> None:
    n = 200  # 50 s of filter steps per flight
    quiet = [0.3] * n
    one_flag = [0.3] * 100 + [1.2] + [0.3] * (n - 101)  # 1 of 200 steps: 0.5 % of matched time
    results = [_result(cb.MATCHED, "matched", f"f{i}", rows_of(one_flag if i % 2 else quiet, sigma2=0.04),
                       level=("none", "severe")[i % 2]) for i in range(20)]  # fmt: skip
    # 19 of 20 wrong-gain replays flag at step 40 (checked 10.25 s), one only at step 140 (35.25 s)
    for i in range(20):
        at = 140 if i == 0 else 40
        results.append(
            _result(
                "mtd+wrong_aileron_sign",
                "mismatched",
                f"f{i}",
                rows_of([0.3] * at + [3.0] * (n - at), sigma2=0.0625),
                right=cb.MATCHED,
            )
        )
    s = cb.summarize(results, np.random.default_rng(0), 1000, cb.SCALES)
    assert s["matched"]["false_alarm"]["est"] == 10 / (20 * n)
    assert s["levels"]["none"]["false_alarm"]["est"] == 0.0
    assert s["levels"]["severe"]["false_alarm"]["est"] == 1 / n
    k = s["kinds"]["mtd+wrong_aileron_sign"]
    assert (k["detected"], k["flagged"]) == (19, 20)
    assert k["median_first_flag_s"] == 41 * DT and k["max_first_flag_s"] == 141 * DT
    assert k["groups"] == {"rates": 20}
    # σ_w of the same flights with the right gain sqrt(0.04) and the wrong one sqrt(0.0625)
    assert k["sigma_w_right_mps"] == pytest.approx(0.2) and k["sigma_w_wrong_mps"] == pytest.approx(0.25)
    assert k["sigma_w_ratio_max"] == pytest.approx(1.25) and k["sigma_w_pairs"] == 20
    assert [g["verdict"] for g in s["goals"]] == ["pass", "pass"]  # 0.25 % < 2 %; 19/20 = 95 % >= 95 %
    i1 = int(np.flatnonzero(cb.SCALES == 1.0)[0])
    assert s["roc"]["false_alarm"][i1] == 10 / (20 * n) and s["roc"]["detected"][i1] == 19 / 20
    assert s["roc"]["false_alarm"][-1] == 0.0 and s["roc"]["detected"][-1] == 0.0  # s = 100: nothing
    # a second late flight: 18 of 20 = 90 % fails the detection goal
    late = _result("mtd+wrong_aileron_sign", "mismatched", "f1", rows_of([0.3] * 150 + [3.0] * 50))
    s2 = cb.summarize([*results[:21], late, *results[22:]], np.random.default_rng(0), 1000, cb.SCALES)
    assert [g["verdict"] for g in s2["goals"]] == ["pass", "FAIL"]


def test_no_monitor_in_the_rows_is_na_not_pass() -> None:
    v3 = [{"time_s": 0.02 * i, "valid": True, "reason": ""} for i in range(50)]
    results = [_result(cb.MATCHED, "matched", "f0", v3), _result("x", "mismatched", "f0", v3)]
    s = cb.summarize(results, np.random.default_rng(0), 1000, cb.SCALES)
    assert [g["verdict"] for g in s["goals"]] == ["n/a", "n/a"]


def test_wrong_actuator_maps() -> None:
    from onboard.gain_file import read_gain_file

    m = dict(read_gain_file(cb.MTD_GAIN).meta.actuator_mapping)
    assert cb.wrong_mapping(m, "elevator_sign") == {**m, "elevator_sign": -m["elevator_sign"]}
    assert cb.wrong_mapping(m, "swap_aileron_rudder") == {**m, "aileron": m["rudder"], "rudder": m["aileron"]}
    assert cb.wrong_mapping(m, "swap_aileron_elevator") == {**m, "aileron": m["elevator"],
                                                            "elevator": m["aileron"]}  # fmt: skip
    with pytest.raises(cb.UsageError, match="unknown kind"):
        cb.wrong_mapping(m, "aileron_trim")
    with pytest.raises(cb.UsageError, match="v2 form"):
        cb.wrong_mapping({"surfaces": []}, "aileron_sign")


def test_wrong_gains_are_written_with_their_no_airspeed_companion(tmp_path: Path) -> None:
    from onboard.estimator import fallback_problem
    from onboard.gain_file import read_gain_file

    gains = cb.make_wrong_gains(tmp_path)
    assert sorted(gains) == sorted(f"mtd+wrong_{k}" for k in cb.WRONG_KINDS)
    va = read_gain_file(gains["mtd+wrong_rudder_sign"])
    fb = read_gain_file(tmp_path / "mtd_wrong_rudder_sign.npz")  # the runtime's companion by name
    assert va.meta.actuator_mapping["rudder_sign"] == -1.0
    assert fallback_problem(va, fb) is None
    np.testing.assert_array_equal(va.Gamma_u, read_gain_file(cb.MTD_GAIN).Gamma_u)  # only the map changed
