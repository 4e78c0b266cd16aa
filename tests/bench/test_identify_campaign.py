"""bench/identify_campaign.py's pure parts (issue #16 Acceptance): its statistics on hand-made
numbers whose answers are worked out by hand in each test, the true-θ airframe file it writes,
the synth options it reads from a gain's synth_config, and its end-to-end verdict. Nothing is
flown, identified or synthesized."""

from __future__ import annotations

import math
from importlib import resources
from types import ModuleType
from typing import Any

import pytest

from tests.bench_scripts import load_bench

ic: ModuleType = load_bench("identify_campaign")


def test_coverage_counts_errors_within_two_sigma() -> None:
    # |e| <= 2σ: 0.1 <= 0.2 yes, 0.3 <= 0.2 no, 0.5 <= 0.6 yes, 2.5 <= 2.0 no -> 2 of 4
    assert ic.coverage([0.1, -0.3, 0.5, 2.5], [0.1, 0.1, 0.3, 1.0]) == 0.5
    assert ic.coverage([0.2], [0.1]) == 1.0  # the boundary |e| = 2σ counts as inside
    assert math.isnan(ic.coverage([], []))


def test_sigma_ratio_is_median_sigma_over_sample_std() -> None:
    # e = -1, 0, 1: sample std sqrt((1 + 0 + 1) / (3 - 1)) = 1; median σ of 0.5, 2, 7 = 2
    assert ic.sigma_ratio([0.5, 2.0, 7.0], [-1.0, 0.0, 1.0]) == pytest.approx(2.0)
    # e = 1, 3: mean 2, sample std sqrt((1 + 1) / 1) = sqrt 2; median σ of 1, 2 = 1.5
    assert ic.sigma_ratio([1.0, 2.0], [1.0, 3.0]) == pytest.approx(1.5 / math.sqrt(2.0))
    assert math.isnan(ic.sigma_ratio([1.0], [0.3]))  # one error has no spread
    assert ic.sigma_ratio([1.0, 1.0], [0.5, 0.5]) == math.inf  # no spread, sigma > 0
    assert math.isnan(ic.sigma_ratio([0.0, 0.0], [0.0, 0.0]))  # 0 / 0: a coefficient with σ 0


def test_rms_ratio_counts_the_bias() -> None:
    # e = 3, 4: RMS about zero sqrt((9 + 16) / 2) = sqrt(12.5) (the sample std would be 0.71);
    # median σ of 1, 3 = 2
    assert ic.rms_ratio([1.0, 3.0], [3.0, 4.0]) == pytest.approx(2.0 / math.sqrt(12.5))
    assert math.isnan(ic.rms_ratio([1.0], [0.0]))  # no error at all: no ratio
    assert math.isnan(ic.rms_ratio([], []))


def test_median_relative_error() -> None:
    # |1.1 - 1| / 1 = 0.1, 0 / 2 = 0, |2.7 - 3| / 3 = 0.1 -> median 0.1
    assert ic.median_rel_error([1.1, 2.0, 2.7], [1.0, 2.0, 3.0]) == pytest.approx(0.1)
    assert ic.median_rel_error([-0.9], [-1.0]) == pytest.approx(0.1)  # relative to |truth|
    assert math.isnan(ic.median_rel_error([], []))


def _pair(name: str, seed: int, est: float, sigma: float, truth: float, identified: bool = True) -> Any:
    return ic.Pair(name, seed, est, sigma, truth, identified, 0.5)


def test_coefficient_stats_and_goals() -> None:
    # Cma identified in 3 flights: errors -0.01, 0, +0.01 (sample std 0.01), σ 0.01, 0.02, 0.03
    # (median 0.02: ratio 2.0, inside [0.5, 2]); relative errors 0.02, 0, 0.02 (median 0.02 <= 0.1);
    # a 4th flight kept the base value (not identified) with error 1.1 > 2σ = 1.0: not covered.
    ps = [_pair("Cma", 1, -0.51, 0.01, -0.5), _pair("Cma", 2, -0.5, 0.02, -0.5),
          _pair("Cma", 3, -0.49, 0.03, -0.5), _pair("Cma", 4, 0.6, 0.5, -0.5, identified=False)]  # fmt: skip
    s = ic.coefficient_stats("Cma", ps)
    assert (s.flights, s.identified) == (4, 3)
    assert s.median_rel_err_identified == pytest.approx(0.02)
    assert s.sigma_ratio_identified == pytest.approx(2.0)
    assert s.coverage_identified == 1.0 and s.coverage_all == 0.75
    assert (s.rel_err_goal, s.sigma_ratio_goal) == ("pass", "pass")
    # the same errors with σ ten times larger: ratio 20, outside [0.5, 2]
    big = [ic.Pair(p.name, p.seed, p.estimate, 10 * p.sigma, p.truth, p.identified, 0.5) for p in ps]
    assert ic.coefficient_stats("Cma", big).sigma_ratio_goal == "FAIL"
    # the relative-error goal is on the file's value, also a kept base value: |-0.12 + 0.1| / 0.1
    # = 0.2 > 0.1 fails, |-4.436 + 4.43| / 4.43 = 0.0014 passes; a non-key coefficient has none
    kept = [_pair("Cnr", 1, -0.12, 0.03, -0.1, identified=False)]
    assert ic.coefficient_stats("Cnr", kept).rel_err_goal == "FAIL"
    assert ic.coefficient_stats("Cnr", kept).sigma_ratio_goal == "-"
    assert ic.coefficient_stats("CZa", [_pair("CZa", 1, -4.436, 0.015, -4.43, False)]).rel_err_goal == "pass"
    assert ic.coefficient_stats("CYp", [_pair("CYp", 1, 0.3, 0.1, 0.2)]).rel_err_goal == "-"
    # identified in fewer than 3 flights: the spread is not judged
    assert ic.coefficient_stats("Cma", ps[:2]).sigma_ratio_goal == "n/a"


def test_pooled_coverage_over_pairs() -> None:
    # covered: |0.1| <= 0.2 yes, |0.5| <= 0.2 no, |0.1| <= 1.0 (not identified) yes -> 2 of 3;
    # identified only: 1 of 2
    ps = [_pair("A", 1, 1.1, 0.1, 1.0), _pair("B", 1, 1.5, 0.1, 1.0), _pair("C", 1, 1.1, 0.5, 1.0, False)]
    assert ic.pooled_coverage(ps) == (pytest.approx(2 / 3), 3)
    assert ic.pooled_coverage(ps, identified_only=True) == (0.5, 2)


def test_pairs_of_reads_the_report_contract() -> None:
    rep = {"format": "windgpc-identify-report/2", "coefficients": {
        "Cma": {"estimate": -0.45, "sigma": 0.01, "identified": True, "base_mean": -0.444,
                "base_sigma": 0.027,
                "reason": ""},
        "CZ9": {"estimate": 1.0, "sigma": 0.1, "identified": True, "base_mean": 0.0, "base_sigma": 0.0,
                "reason": ""}}}  # fmt: skip
    (p,) = ic.pairs_of(rep, {"Cma": -0.44}, 7)  # CZ9 has no truth: no pair
    assert (p.name, p.seed, p.estimate, p.sigma, p.truth, p.identified, p.base_sigma) == (
        "Cma", 7, -0.45, 0.01, -0.44, True, 0.027)  # fmt: skip
    rep1 = {**rep, "format": "windgpc-identify-report/1"}  # the previous format: still read
    assert len(ic.pairs_of(rep1, {"Cma": -0.44}, 7)) == 1
    with pytest.raises(ValueError, match="report format"):
        ic.pairs_of({"format": "other/9", "coefficients": {}}, {}, 7)


def test_with_means_replaces_only_the_means() -> None:
    from offline_synth.airframe import load_airframe, parse_airframe

    text = resources.files("offline_synth").joinpath("data/mtd.toml").read_text()
    new = ic.with_means(text, {"Cma": -0.4567891234, "CX0": 0.0123})
    base, af = load_airframe(None), parse_airframe(new, "test", "0" * 64)
    got = {c.name: c for c in af.coefficients}
    assert got["Cma"].mean == -0.4567891234 and got["CX0"].mean == 0.0123
    for c in base.coefficients:  # every std kept, every other mean unchanged
        assert got[c.name].std == c.std
        if c.name not in ("Cma", "CX0"):
            assert got[c.name].mean == c.mean
    assert af.mass_kg == base.mass_kg
    with pytest.raises(ValueError, match="Cfoo"):
        ic.with_means(text, {"Cfoo": 1.0})


def test_synth_args_reproduce_the_shipped_gain_options() -> None:
    from offline_synth.cli import build_parser

    cfg = ic.gain_config(ic.MTD_GAIN)
    args = ic.synth_args(cfg)
    ns = build_parser().parse_args(["synth", *args, "--out", "g.npz"])  # the synth CLI accepts them
    assert ns.airspeed is True and ns.solver == "dense" and ns.order == 2 and ns.cutoff == 0.05
    assert args[args.index("--uncertain") + 1 :][:3] == ["7,7", "9,7", "11,7"]


def test_e2e_verdict() -> None:
    # RMS ratio 0.55 / 0.5 = 1.1 (within 20 %), coverage differences 0.02, 0.02 (within 0.05)
    assert ic.e2e_verdict(0.55, 0.5, (0.90, 0.93), (0.92, 0.95))
    assert not ic.e2e_verdict(0.65, 0.5, (0.92, 0.95), (0.92, 0.95))  # ratio 1.3
    assert not ic.e2e_verdict(0.35, 0.5, (0.92, 0.95), (0.92, 0.95))  # ratio 0.7
    assert not ic.e2e_verdict(0.5, 0.5, (0.86, 0.95), (0.92, 0.95))  # N coverage 0.06 apart
    assert not ic.e2e_verdict(math.nan, 0.5, (0.92, 0.95), (0.92, 0.95))  # no valid row


def test_bad_usage_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert ic.main(["--jobs", "3"]) == 2
    assert ic.main(["--flights", "4", "--e2e", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["identify_campaign: error: --jobs must be 1 or 2, got 3",
                   "identify_campaign: error: --e2e must be in 0..--flights (4), got 5"]  # fmt: skip
    assert ic.json_ready({"x": (math.nan, 1.0)}) == {"x": [None, 1.0]}


def test_e2e_table_judges_against_the_same_sigma_reference() -> None:
    # identified 0.81 vs the same-sigma reference 0.84 (within 0.05: pass) and vs the base-sigma
    # one 0.94 (0.13 apart: FAIL), as on draw 2003 of the campaign
    sc = {"hrms_all_mps": 0.47, "valid_rows": 10, "rows": 12}
    row = {"seed": 2003, "true": {**sc, "coverage2_ne": [0.94, 0.89]},
           "true_identified_sigma": {**sc, "coverage2_ne": [0.84, 0.88]},
           "identified": {**sc, "coverage2_ne": [0.81, 0.88]},
           "ok": True, "ok_vs_base_sigma": False}  # fmt: skip
    line = ic.e2e_table([row])[-1]
    assert "| 0.84,0.88 | 0.81,0.88 | pass |" in line and line.rstrip().endswith("| FAIL | 10 / 10 of 12 |")
