"""The calibration bench's scoring (study/calibration.py; bench/calibration.py flies and replays):
coverage, NEES, the reliability curve, the bootstrap over flights, the alignment of rows with the
truth and the goals, on synthetic rows whose answers are known in closed form. No flight is
flown; every Monte Carlo tolerance is stated with its standard error."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest

from onboard.rows import EstimateRow
from onboard.sinks.jsonl_sink import row_to_json_dict
from study.calibration import (
    RELIABILITY_LEVELS,
    at_least,
    evaluate_goals,
    expected_coverage,
    flight_sums,
    fmt_est,
    nees_3d,
    normal_k,
    overlaps,
    ratio_estimate,
    resample_weights,
    settled_mask,
    summarize_calibration,
    summarize_group,
    table_from_dicts,
    truth_errors,
)

SIGMA = np.array([0.3, 0.5, 0.1])  # true error σ per component (m/s)
P1, P2 = 2 * NormalDist().cdf(1) - 1, 2 * NormalDist().cdf(2) - 1  # 0.6827, 0.9545


def gaussian_flights(rng, flights, rows, reported_scale=1.0, param_scale=1.0, cov=None):
    """score_flight-like {"all", "settled"} sums of flights with Gaussian errors of σ = SIGMA (or
    of covariance `cov`), reporting σ·reported_scale as the total σ and σ·param_scale as the
    parametric one."""
    out = []
    for _ in range(flights):
        if cov is None:
            e = rng.standard_normal((rows, 3)) * SIGMA
            C = np.diag(SIGMA**2)
        else:
            e = rng.standard_normal((rows, 3)) @ np.linalg.cholesky(cov).T
            C = cov
        valid = np.ones(rows, dtype=bool)
        var_t = np.tile(np.diag(C) * reported_scale**2, (rows, 1))
        cov_t = np.tile(C * reported_scale**2, (rows, 1, 1))
        var_p = np.tile(np.diag(C) * param_scale**2, (rows, 1))
        s = flight_sums(e, valid, var_t, cov_t, var_p)
        out.append({"all": s, "settled": s})
    return out


def test_calibrated_gaussian_errors_cover_as_the_normal_law():
    """Errors N(0, σ²) with σ reported: coverage ±1σ = 2Φ(1) − 1 = 0.6827, ±2σ = 0.9545, NEES 1
    (E z² = 1), 3-D NEES 1 (χ²₃ / 3). Tolerance: 4 Monte Carlo standard errors of iid rows,
    sqrt(p(1 − p)/N) for a coverage and sqrt(2/N) for a NEES (Var z² = 2), N the rows pooled."""
    F, n = 40, 1500
    g = summarize_group(gaussian_flights(np.random.default_rng(1), F, n), np.random.default_rng(2), 1000)
    t = g["all"]["total"]
    N = 3 * F * n
    for key, p in (("coverage_1sigma", P1), ("coverage_2sigma", P2)):
        assert t[key]["pooled"]["est"] == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / N))
        for c in "NED":
            assert t[key][c]["est"] == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / (N / 3)))
    for c in "NED":
        assert t["nees"][c]["est"] == pytest.approx(1.0, abs=4 * math.sqrt(2 / (N / 3)))
    assert t["nees_3d"]["est"] == pytest.approx(1.0, abs=4 * math.sqrt(2 / N))  # Var(χ²₃/3) = 2/3 per row
    # mean σ and RMS: the reported σ exactly; the RMS within 4 SE (SE of an RMS: σ/sqrt(2N))
    for i, c in enumerate("NED"):
        assert t["mean_sigma_mps"][c]["est"] == pytest.approx(SIGMA[i], rel=1e-12)
        assert g["all"]["rms_error_mps"][c]["est"] == pytest.approx(
            SIGMA[i], abs=4 * SIGMA[i] / math.sqrt(2 * N / 3)
        )
    # reliability: observed = expected at every level, within 4 SE
    for p, o in zip(RELIABILITY_LEVELS, t["reliability"]["observed"]):
        assert o["est"] == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / N))
    # the bootstrap over flights of iid flights estimates the binomial SE; its own relative
    # sampling error is about 1/sqrt(2F) = 11 % (F = 40 flights): within 40 %
    se = t["coverage_2sigma"]["pooled"]["se"]
    assert se == pytest.approx(math.sqrt(P2 * (1 - P2) / N), rel=0.4)


def test_halved_sigma_covers_as_the_closed_form():
    """Reported σ = true σ / 2: ±2σ covers |z| <= 1, 2Φ(1) − 1 = 0.6827; ±1σ covers |z| <= 1/2,
    2Φ(0.5) − 1 = 0.3829; NEES 4; the reliability curve 2Φ(z_p / 2) − 1. The parametric σ, here
    2× the true σ, is scored separately: ±1σ = 2Φ(2) − 1 = 0.9545. 4 SE as above."""
    F, n = 30, 1000
    N = 3 * F * n
    g = summarize_group(gaussian_flights(np.random.default_rng(3), F, n, reported_scale=0.5, param_scale=2.0),
                        np.random.default_rng(4), 1000)  # fmt: skip
    t, p = g["all"]["total"], g["all"]["parametric"]
    tol = lambda q: 4 * math.sqrt(q * (1 - q) / N)  # noqa: E731
    assert t["coverage_2sigma"]["pooled"]["est"] == pytest.approx(P1, abs=tol(P1))
    q = 2 * NormalDist().cdf(0.5) - 1
    assert t["coverage_1sigma"]["pooled"]["est"] == pytest.approx(q, abs=tol(q))
    assert t["nees"]["pooled"]["est"] == pytest.approx(4.0, abs=4 * 4 * math.sqrt(2 / N))
    for lv, o in zip(RELIABILITY_LEVELS, t["reliability"]["observed"]):
        q = expected_coverage(normal_k(lv), 0.5)
        assert o["est"] == pytest.approx(q, abs=tol(q))
    assert p["coverage_1sigma"]["pooled"]["est"] == pytest.approx(P2, abs=tol(P2))
    assert p["nees"]["pooled"]["est"] == pytest.approx(0.25, abs=4 * 0.25 * math.sqrt(2 / N))


def test_nees_3d_uses_the_full_covariance():
    """Correlated errors e = L z (Σ = L Lᵀ, correlation 0.8 between N and E): eᵀΣ⁻¹e / 3 has
    mean 1 (χ²₃ / 3), within 4 SE = 4 sqrt(2 / (3 N)); the per-component NEES ignore the
    correlation and are 1 each too. A singular or non-finite Σ gives NaN (left out)."""
    cov = np.array([[0.09, 0.8 * 0.3 * 0.5, 0.0], [0.8 * 0.3 * 0.5, 0.25, 0.0], [0.0, 0.0, 0.01]])
    F, n = 20, 2000
    g = summarize_group(
        gaussian_flights(np.random.default_rng(5), F, n, cov=cov), np.random.default_rng(6), 1000
    )
    assert g["all"]["total"]["nees_3d"]["est"] == pytest.approx(1.0, abs=4 * math.sqrt(2 / (3 * F * n)))
    e = np.array([[1.0, 0.0, 0.0], [1.0, 2.0, 3.0], [0.5, 0.0, 0.0]])
    C = np.array([np.diag([4.0, 1.0, 1.0]), np.diag([1.0, 0.0, 1.0]), np.full((3, 3), math.nan)])
    q = nees_3d(e, C)
    assert q[0] == pytest.approx(0.25) and math.isnan(q[1]) and math.isnan(q[2])  # 1²/4; singular; NaN


def test_bootstrap_se_of_a_mean_is_the_closed_form():
    """For a mean of one number per flight (ratio Σx / Σ1) the ideal bootstrap's SE is
    σ̂/√F with σ̂² = Σ(x − x̄)²/F (Efron & Tibshirani 1993, eq. 6.4). B = 20 000 resamples: the
    Monte Carlo error of the bootstrap's own SE is about 1/sqrt(2B) = 0.5 %: within 3 %."""
    rng = np.random.default_rng(7)
    x = rng.normal(2.0, 0.7, size=40)
    e = ratio_estimate(x, np.ones_like(x), resample_weights(x.size, 20000, np.random.default_rng(8)))
    assert e["est"] == pytest.approx(x.mean(), rel=1e-12)
    assert e["se"] == pytest.approx(np.std(x, ddof=0) / math.sqrt(x.size), rel=0.03)
    W = resample_weights(5, 3, np.random.default_rng(0))
    assert W.shape == (3, 5) and (W.sum(axis=1) == 5).all()  # each resample: 5 flights drawn


def test_rows_within_a_flight_are_not_counted_as_independent():
    """Flights whose rows all share one error (a per-flight θ bias): the bootstrap over flights
    gives the SE of the coverage across F flights, sqrt(p(1 − p)/F), not the far smaller one of
    F·n independent rows. Each flight's 500 rows are covered all or none, with p = 0.5: the SE
    is 0.5/√F (within the bootstrap's 1/sqrt(2F) = 10 % sampling error: 35 %)."""
    F, n = 50, 500
    fl = []
    for f in range(F):
        e = np.full((n, 3), 0.5 if f % 2 else 3.0)  # σ = 1: covered at ±2σ iff |e| <= 2
        ones = np.ones((n, 3))
        s = flight_sums(e, np.ones(n, bool), ones, np.tile(np.eye(3), (n, 1, 1)), ones)
        fl.append({"all": s, "settled": s})
    c = summarize_group(fl, np.random.default_rng(9), 2000)["all"]["total"]["coverage_2sigma"]["pooled"]
    assert c["est"] == pytest.approx(0.5)
    assert c["se"] == pytest.approx(0.5 / math.sqrt(F), rel=0.35)


def _row(t, valid, wind=(0.0, 0.0, 0.0), cov_total=None, time_usec=None):
    if not valid:
        return EstimateRow.invalid(t, "converging: sigma_h 3.2 m/s", time_usec=time_usec)
    return EstimateRow.from_cov(t, wind, np.diag([0.01, 0.02, 0.03]), True, cov_total_ned=cov_total,
                                time_usec=time_usec)  # fmt: skip


def test_rows_are_aligned_with_the_truth_by_autopilot_time():
    """The truth's low-passed wind is a ramp w_N = 0.1 t_boot (exact under linear interpolation);
    the rows' time_s + first_sample_boot_s (12.3 s) is the autopilot time: error = estimate −
    0.1 (time_s + 12.3). A row with a time_usec key uses it instead; invalid rows and rows past the
    truth's end are not scored (NaN). Rows in the sink's own JSON encoding (row_to_json_dict)."""
    tt = np.arange(0.0, 60.0, 0.02)
    truth = {
        "time_boot_us": tt * 1e6,
        **{f"wind_lowpass_{c}_mps": k * tt for c, k in zip("ned", (0.1, 0.0, 0.0))},
    }
    rows = [_row(1.0, True, (5.0, 1.0, 0.0)), _row(2.0, False), _row(50.0, True, (1.0, 0.0, 0.0)),
            _row(3.0, True, (4.0, 0.0, 0.0), time_usec=40_000_000)]  # fmt: skip
    dicts = [row_to_json_dict(r) for r in rows]
    dicts[3]["time_usec"] = 40_000_000  # a writer that carries the autopilot time (JSON lines 3 does not)
    tab = table_from_dicts(dicts, first_sample_boot_s=12.3)
    e = truth_errors(tab, truth)
    assert e[0] == pytest.approx([5.0 - 0.1 * 13.3, 1.0, 0.0])
    assert np.isnan(e[1]).all() and np.isnan(e[2]).all()  # invalid; 62.3 s is past the truth's 59.98 s
    assert e[3][0] == pytest.approx(4.0 - 0.1 * 40.0)  # time_usec wins over time_s
    assert tab.var_parametric_ned_m2ps2[0] == pytest.approx([0.01, 0.02, 0.03])


def test_missing_total_covariance_is_reported_as_na():
    """Rows without cov_total (JSON lines version 2; today's runtime before issue #14 lands):
    the total-σ figures and the coverage goals are n/a, the parametric σ is still scored. With
    cov_total (version 3), its diagonal is the total variance."""
    d2 = [row_to_json_dict(_row(t, True)) for t in (0.0, 0.02)]
    for d in d2:
        d.pop("cov_total", None)
    tab = table_from_dicts(d2, 0.0)
    assert not tab.has_total and np.isnan(tab.var_total_ned_m2ps2).all()
    C = np.diag([0.04, 0.09, 0.16])
    d3 = row_to_json_dict(_row(0.0, True, cov_total=C))
    d3["cov_total"] = C.tolist()  # the version-3 key (whether or not this sink writes it yet)
    t3 = table_from_dicts([d3], 0.0)
    assert t3.has_total and t3.var_total_ned_m2ps2[0] == pytest.approx([0.04, 0.09, 0.16])
    n = 200
    e = np.random.default_rng(10).standard_normal((n, 3)) * 0.1
    nan3 = np.full((n, 3), math.nan)
    s = flight_sums(e, np.ones(n, bool), nan3, np.full((n, 3, 3), math.nan), np.full((n, 3), 0.01))
    res = [{"scenario": "passes", "level": "moderate", "sums": {"all": s, "settled": s}}]
    summ = summarize_calibration(res, np.random.default_rng(0), 1000)
    t = summ["levels"]["moderate"]["all"]["total"]
    assert (
        math.isnan(t["coverage_2sigma"]["pooled"]["est"]) and fmt_est(t["coverage_2sigma"]["pooled"]) == "n/a"
    )
    par = summ["levels"]["moderate"]["all"]["parametric"]["coverage_1sigma"]["pooled"]["est"]
    assert par == pytest.approx(P1, abs=4 * math.sqrt(P1 * (1 - P1) / (3 * n)))
    verdicts = {g["goal"].split(" coverage")[0]: g["verdict"] for g in evaluate_goals(summ)["moderate"]}
    assert verdicts["pooled ±2σ"] == verdicts["pooled ±1σ"] == "n/a"
    assert [g["verdict"] for g in evaluate_goals(summ)["moderate"]][-1] == "pass"  # 100 % valid >= 50 %


def test_settled_subset_and_valid_fraction():
    """Rows at 50 Hz, valid on [0, 30) s and [31, 61) s, invalid in between: the rows >= 20 s
    into their valid run are [20, 30) and [51, 61): 2 × 500 rows; the valid fraction is
    3000 / 3050 of the flight's rows."""
    t = np.arange(3050) * 0.02
    valid = (t < 30.0 - 1e-9) | (t >= 31.0 - 1e-9)
    keys = ("wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")
    rows = [
        {"time_s": x, "valid": bool(v), **dict.fromkeys(keys, 0.0 if v else None)} for x, v in zip(t, valid)
    ]
    tab = table_from_dicts(rows, 0.0)
    assert int(settled_mask(tab).sum()) == 1000
    s = flight_sums(np.zeros((t.size, 3)), valid, np.ones((t.size, 3)), np.tile(np.eye(3), (t.size, 1, 1)),
                    np.ones((t.size, 3)))  # fmt: skip
    assert float(s["valid_fraction"]) == pytest.approx(3000 / 3050)


def test_goal_windows_overlap_estimate_plus_minus_two_se():
    """A level passes when [lo, hi] and est ± 2 SE overlap: 0.88 ± 0.01 touches 0.90 (pass),
    0.87 ± 0.01 does not (FAIL), 0.99 ± 0.004 reaches 0.982 (FAIL: > 0.98), NaN is n/a."""
    assert overlaps({"est": 0.88, "se": 0.01}, 0.90, 0.98) is True
    assert overlaps({"est": 0.87, "se": 0.01}, 0.90, 0.98) is False
    assert overlaps({"est": 0.99, "se": 0.004}, 0.90, 0.98) is False
    assert overlaps({"est": math.nan, "se": math.nan}, 0.90, 0.98) is None
    # the component floor compares the estimate itself: 0.84 ± 0.02 is below 0.85 (FAIL)
    assert at_least({"est": 0.84, "se": 0.02}, 0.85) is False and at_least({"est": 0.85, "se": 0.0}, 0.85)
    assert normal_k(P1) == pytest.approx(1.0, abs=1e-9) and normal_k(0.95) == pytest.approx(
        1.959964, abs=1e-6
    )


def test_truth_check_reports_total_sigma_beside_parametric_and_rms():
    """study.truth.summarize_truth (issue #14 item 5) on hand-made flights: errors ±a on N
    (a = 0.3), parametric variance 0.04 (σ 0.2), total variance 0.16 (σ 0.4): total σ 0.4, RMS
    error a = 0.3, every row inside ±2 total σ (0.3 <= 0.8, and 0 <= 0.8 on E and D). A flight
    scored before the runtime reported a total (no var_total key) gives n/a, in the table too."""
    from study.metrics import total_variance
    from study.report import truth_check_markdown
    from study.truth import summarize_truth

    a = 0.3

    def flight(seed, e, with_total):
        f = {"k": [0, 5], "err": [[e, 0, 0], [e, 0, 0]], "var": [[0.04, 0.01, 0.01]] * 2}
        if with_total:
            f["var_total"] = [[0.16, 0.16, 0.16]] * 2
        return {"seed": seed, "condition": "c", "filters": {"f": f}}

    r = summarize_truth([flight(1, a, True), flight(2, -a, True)])["c"]["filters"]["f"]
    assert r["reported_sigma_mps"][0] == pytest.approx(0.2)
    assert r["total_sigma_mps"] == pytest.approx([0.4, 0.4, 0.4])
    assert r["rms_error_mps"] == pytest.approx([a, 0.0, 0.0])
    assert r["total_coverage_2sigma"] == pytest.approx(1.0) and r["total_rows"] == 4
    old = summarize_truth([flight(1, a, False), flight(2, -a, False)])
    o = old["c"]["filters"]["f"]
    assert all(math.isnan(x) for x in o["total_sigma_mps"]) and math.isnan(o["total_coverage_2sigma"])
    row = truth_check_markdown({"conditions": old}).splitlines()[-1]
    assert row.count("| n/a |") == 2 and row.count("n/a") == 2  # total σ and the ±2σ coverage
    assert "| 0.300, 0, 0 |" in row  # the RMS error is there without the total

    class Trace:  # the two FilterTrace fields total_variance reads
        boot_s = np.zeros(2)
        var_total_ned_m2ps2 = np.array([[1.0, 2.0, 3.0], [math.nan] * 3])

    assert total_variance(Trace())[0] == pytest.approx([1.0, 2.0, 3.0])  # type: ignore[arg-type]
    del Trace.var_total_ned_m2ps2
    assert np.isnan(total_variance(Trace())).all()  # type: ignore[arg-type]


def test_study_mean_wind_error_scores_every_valid_row_beside_its_error_bars():
    """study.metrics.trace_error (the study's mean-wind error section): every valid row is
    scored (issue #14: no settling cut), the ≥ 20 s rows beside it. Hand-made trace at 1 Hz,
    valid for t = 0..29 s, estimate − truth = 0.1 m/s on N: RMS 0.1 on all 30 rows and on the
    10 settled ones (age 20..29 s); total variance 0.0016 (σ 0.04): N is outside ±2σ (0.1 >
    0.08), E and D (error 0) inside: 2/3 of the row components. Without the field: n/a (NaN)."""
    from study.metrics import trace_error
    from study.segments import FilterTrace

    t = np.arange(30.0)
    truth = {"time_boot_us": t * 1e6, **{f"wind_lowpass_{c}_mps": np.zeros(30) for c in "ned"}}
    wind = np.tile([0.1, 0.0, 0.0], (30, 1))
    tr = FilterTrace(t, np.ones(30, bool), wind, np.full((30, 3), 1e-4), t.copy(), {})
    r = trace_error(tr, truth)
    assert r["rows"] == 30 and r["rms_ned_mps"] == pytest.approx([0.1, 0.0, 0.0])
    assert r["settled"]["rows"] == 10 and r["settled"]["hrms_mps"] == pytest.approx(0.1)
    assert r["parametric_sigma_mps"] == pytest.approx([0.01] * 3)
    assert all(math.isnan(x) for x in r["total_sigma_mps"]) and math.isnan(r["total_coverage_2sigma"])

    class WithTotal:  # a trace that carries the rows' total variance (study.segments, issue #14)
        boot_s, valid, wind_ned_mps, var_ned_m2ps2, age_s = (
            tr.boot_s,
            tr.valid,
            wind,
            tr.var_ned_m2ps2,
            tr.age_s,
        )
        var_total_ned_m2ps2 = np.full((30, 3), 0.0016)

    r = trace_error(WithTotal(), truth)  # type: ignore[arg-type]
    assert r["total_sigma_mps"] == pytest.approx([0.04] * 3)
    assert r["total_coverage_2sigma"] == pytest.approx(2 / 3)
