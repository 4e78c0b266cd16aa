"""The study command (issue #6; `python -m study`, issue #13): a small, fast study end to end,
its bad-argument path, and the pointer left where the command used to be."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from offline_synth.cli import main as offline_synth_main
from study.cli import main as cli_main
from study.config import StudyConfig, synth_config
from study.metrics import METRICS, PAPER_TABLE4, pct_reduction
from study.run import run_study
from study.truth import summarize_truth

REPO = Path(__file__).resolve().parents[2]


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
    assert cc["samples"] == 24 and cc["unstable"] == _unstable_draws(cfg, 24)
    assert set(cc["monte_carlo"]) == set(cc["gpc_analysis"]) == set(METRICS)
    e = j["mean_wind_error"]["whole_flight"]
    assert set(e) == {"nominal", "blockwise"}
    assert all(math.isfinite(v) for v in e["nominal"]["rms_ned_mps"])
    md = (out / "report.md").read_text()
    assert "## Table 4" in md and "H∞ gPC (reported)" in md and "Monte Carlo / gPC analysis" in md
    assert {f["file"] for f in j["figures"]} == names - {"report.md", "report.json"}


def _filters(cfg: StudyConfig) -> tuple[Any, Any]:
    """The study's nominal synthesis and its gPC design (the uncertain model) for cfg."""
    from offline_synth.airframe import load_airframe
    from offline_synth.synth import synthesize_gain

    af = load_airframe(None)
    nom = synthesize_gain(af, synth_config(cfg, "blockwise", nominal=True))
    return nom, synthesize_gain(af, synth_config(cfg, "blockwise")).design


def _unstable_draws(cfg: StudyConfig, n: int, seed: int | None = None) -> int:
    """How many of the study's n Monte Carlo draws give an unstable nominal filter, computed
    directly: the same draws (offline_synth.analysis draws i.i.d. standard normal xi, (n, n_xi),
    from default_rng(seed), hermite family), A(xi) - K C assembled from the gPC design's A terms
    (Eq. 55) and tested by the spectral radius of its exact discretization at the filter rate,
    rho(expm(A dt)) >= 1 (the filter diverges), a route independent of the analysis' eigenvalue
    test of A itself."""
    from scipy.linalg import expm

    nom, design = _filters(cfg)
    aug, K = design.aug, nom.result.K
    A0 = aug.A - K @ aug.C
    terms = []
    for Ak in design.model.A_list:
        T = np.zeros_like(A0)
        T[: Ak.shape[0], : Ak.shape[1]] = Ak
        terms.append(T)
    xis = np.random.default_rng(cfg.seed if seed is None else seed).standard_normal((n, len(terms)))
    dt = 1.0 / nom.gain.meta.rate_hz
    rho = [max(abs(np.linalg.eigvals(expm((A0 + sum(x * T for x, T in zip(xi, terms))) * dt))))
           for xi in xis]  # fmt: skip
    return sum(r >= 1.0 for r in rho)


def test_monte_carlo_unstable_count_is_the_direct_spectral_radius_count():
    """The small study's 24 draws are all stable (the count is checked above, and is 0: about
    1 draw in 10 000 is unstable for these designs, offline_synth/analysis.py); here, with
    enough draws for some to be past the boundary, the count the study reports (the Monte
    Carlo's n_unstable) against the direct count of _unstable_draws on the same draws
    (seed 5, 20 000 draws: measured 4), on a 0.1 s synthetic flight (the count does not
    depend on the inputs)."""
    from offline_synth.analysis import monte_carlo_analysis, synthetic_flight

    cfg = StudyConfig(out_dir=".", sitl="passes", order=1)
    nom, design = _filters(cfg)
    fl = synthetic_flight(design, np.random.default_rng(0), duration_s=0.1)
    mc = monte_carlo_analysis(design, nom.result.K, fl.u, fl.y, nom.gain.meta.rate_hz, 20_000,
                              np.random.default_rng(5), workers=1)  # fmt: skip
    expected = _unstable_draws(cfg, 20_000, seed=5)
    assert expected > 0  # the comparison is not 0 == 0
    assert mc.n_unstable == expected


def test_onboard_filter_step_on_a_segment_matches_the_offline_reported_variance():
    """run_on_segment (onboard's WindFilter, from rest) against analysis.reported_variance (the
    Galerkin observer discretized offline): two implementations of Eq. (42) + Eq. (31) on the
    same perturbations must agree to round-off (both are exact ZOH at the gain's rate)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.analysis import reported_variance, synthetic_flight
    from offline_synth.synth import synthesize_gain
    from study.segments import SegmentData, run_on_segment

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
        (["--sitl", "nowhere", "--out", "{tmp}/o"], "unknown sitl scenario"),
        (["--sitl", "passes", "--samples", "1", "--out", "{tmp}/o"], "--samples must be >= 2"),
        (["--flight", "{tmp}/missing.tlog", "--out", "{tmp}/o"], "no such flight log"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    """CLI contract (study.cli): a user error is one line on stderr and exit status 2."""
    rc = cli_main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("study: error:") and needle in err
    assert not (tmp_path / "o").exists()  # nothing written on a bad argument


def test_offline_synth_study_points_to_python_m_study(tmp_path, capsys):
    """The study left offline_synth (issue #13): its old command is one line naming the new
    one, exit status 2, nothing run or written."""
    rc = offline_synth_main(["study", "--sitl", "passes", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("offline_synth: error:") and "python -m study" in err
    assert not (tmp_path / "o").exists()


def _run_module(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", *argv], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def test_python_m_study_help_and_the_moved_command():
    """The entry points as a user runs them: `python -m study --help` explains every option of
    the old subcommand (exit 0); `python -m offline_synth study ...` exits 2 with the pointer."""
    h = _run_module("study", "--help")
    assert h.returncode == 0 and h.stdout.startswith("usage: python -m study")
    for opt in ("--flight", "--sitl", "--truth", "--seed", "--duration", "--params", "--samples",
                "--uncertain", "--uncertain-params", "--order", "--solver", "--formulation",
                "--gain-nominal", "--gain-gpc", "--workers", "--scheduler", "--truth-flights",
                "--no-progress", "--out"):  # fmt: skip
        assert opt in h.stdout
    old = _run_module("offline_synth", "study", "--sitl", "passes", "--out", "/nonexistent/o")
    assert old.returncode == 2 and old.stdout == ""
    assert old.stderr.count("\n") == 1 and "python -m study" in old.stderr
