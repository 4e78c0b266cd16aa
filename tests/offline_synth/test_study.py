"""The study command (issue #6): a small, fast study end to end, and its bad-argument path."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offline_synth.cli import main as cli_main
from offline_synth.study import (
    METRICS,
    PAPER_TABLE4,
    StudyConfig,
    pct_reduction,
    run_study,
    summarize_truth,
)


def test_small_study_writes_every_file_with_the_expected_keys(tmp_path):
    """A 28 s sitl flight (rows >= 20 s into a segment are scored), order 1, 24 Monte Carlo
    draws, one formulation: every output exists.

    Expected keys: Table 4's layout (Max, RMS, Avg of w_N, w_E, w_D per filter, % Delta from the
    nominal filter; the paper's Table 4). Expected values: the % Delta recomputed by its closed
    form 100 (nom - gPC) / nom from the stored variances; the Monte Carlo counts add up.
    """
    out = tmp_path / "study"
    cfg = StudyConfig(
        out_dir=str(out), sitl="passes", seed=3, duration_s=28.0, samples=24, order=1,
        formulations=("blockwise",), workers=1, progress=False, n_trajectories=4, high_order=2,
    )  # fmt: skip
    r = run_study(cfg)
    names = {"report.md", "report.json", "fig3_mc_nominal.png", "fig5_mean_wind.png",
             "fig6_var_n.png", "fig7_var_e.png", "fig8_var_d.png"}  # fmt: skip
    assert names <= {p.name for p in out.iterdir()}
    for png in names - {"report.md", "report.json"}:
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    j = json.loads((out / "report.json").read_text())
    assert j["format"] == r["format"] == "windgpc-study/1"
    assert {"table4", "crosscheck", "mean_wind_error", "timing_s", "figures", "segment"} <= set(j)
    assert set(j["table4"]["blockwise"]) >= {"label", "gamma", "gain_norm", "nominal", "gpc", "pct_reduction"}
    assert j["components"] == ["w_N", "w_E", "w_D"]  # passes flies north: a N-S segment
    t = j["table4"]["blockwise"]
    for who in ("nominal", "gpc", "pct_reduction"):
        assert set(t[who]) == set(METRICS) == set(PAPER_TABLE4["nominal"])
        assert all(len(t[who][m]) == 3 for m in METRICS)
    for m in METRICS:
        for a, b, p in zip(t["nominal"][m], t["gpc"][m], t["pct_reduction"][m]):
            if p is not None:
                assert p == pytest.approx(100.0 * (a - b) / a, rel=1e-9)
    assert t["nominal"]["avg"][0] > 0.0  # the longitudinal entries move w_N (along track)
    cc = j["crosscheck"]
    assert cc["samples"] == 24 and 0 <= cc["unstable"] <= 24
    assert set(cc["monte_carlo"]) == set(cc["gpc_analysis"]) == set(METRICS)
    e = j["mean_wind_error"]["whole_flight"]
    assert set(e) == {"nominal", "blockwise"}
    assert all(math.isfinite(v) for v in e["nominal"]["rms_ned_mps"])
    md = (out / "report.md").read_text()
    assert "## Table 4" in md and "H∞ gPC (reported)" in md and "Monte Carlo / gPC analysis" in md
    assert {f["file"] for f in j["figures"]} == names - {"report.md", "report.json"}


def test_onboard_filter_step_on_a_segment_matches_the_offline_reported_variance():
    """run_on_segment (onboard's WindFilter, from rest) against analysis.reported_variance (the
    Galerkin observer discretized offline): two implementations of Eq. (42) + Eq. (31) on the
    same perturbations must agree to round-off (both are exact ZOH at the gain's rate)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.analysis import reported_variance, synthetic_flight
    from offline_synth.study import SegmentData, run_on_segment, synth_config
    from offline_synth.synth import synthesize_gain

    cfg = StudyConfig(out_dir=".", sitl="passes", order=1)
    o = synthesize_gain(load_airframe(None), synth_config(cfg, "blockwise"))
    fl = synthetic_flight(o.design, np.random.default_rng(5), duration_s=10.0)
    seg = SegmentData(0, fl.time_s, fl.u, fl.y, np.eye(3), 0.0)
    mean, var = run_on_segment(o.gain, seg)
    ref = reported_variance(o.design, o.result.K, fl.u, fl.y, o.gain.meta.rate_hz)
    np.testing.assert_allclose(mean, ref.mean_mps, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var, ref.var_m2ps2, rtol=1e-6, atol=1e-12)


def test_truth_summary_spread_and_reported_sigma_closed_form():
    """summarize_truth on hand-made flights: spread = sample std across flights at each step
    (closed form: errors +-a give variance 2a^2/(2-1) = 2a^2 ... for two flights (a, -a)),
    reported sigma = sqrt(mean reported variance)."""
    a = 0.3
    flights = [
        {"seed": s, "condition": "c", "filters": {"f": {"k": [0, 5], "err": [[e, 0, 0], [e, 0, 0]],
                                                        "var": [[0.04, 0, 0], [0.04, 0, 0]]}}}
        for s, e in ((1, a), (2, -a))
    ]  # fmt: skip
    r = summarize_truth(flights)["c"]["filters"]["f"]
    assert r["spread_sigma_mps"][0] == pytest.approx(math.sqrt(2 * a * a))  # var([a, -a], ddof=1)
    assert r["reported_sigma_mps"][0] == pytest.approx(0.2)
    assert r["bias_mps"][0] == pytest.approx(0.0)
    assert r["hrms_mps"] == pytest.approx(a)
    assert pct_reduction({"max": [2.0], "rms": [1.0], "avg": [4.0]},
                         {"max": [1.0], "rms": [1.0], "avg": [3.0]})["avg"] == [25.0]  # fmt: skip


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["study", "--sitl", "nowhere", "--out", "{tmp}/o"], "unknown sitl scenario"),
        (["study", "--sitl", "passes", "--samples", "1", "--out", "{tmp}/o"], "--samples must be >= 2"),
        (["study", "--flight", "{tmp}/missing.tlog", "--out", "{tmp}/o"], "no such flight log"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    """CLI contract (offline_synth.cli): a user error is one line on stderr and exit status 2."""
    rc = cli_main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("offline_synth: error:") and needle in err
    assert not (tmp_path / "o").exists()  # nothing written on a bad argument
