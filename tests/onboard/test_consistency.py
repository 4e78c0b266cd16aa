"""The model-consistency check from the innovations (issue #18, onboard.consistency).

Sources of the expected values:
- closed form: the error system of the running filter (onboard.error_model) simulated as a
  linear Gaussian system; its innovations' NIS is χ²(m) with the model's own S, and their lag-1
  covariance is the model's Λ (Bar-Shalom, Li & Kirubarajan 2001, §5.4);
- the actuator map's definition (onboard.actuators): a flipped aileron sign inverts the roll
  input the filter is fed, so the predicted roll rate is wrong and the rate group's NIS rises;
- the summary's text and JSON: the monitor's own fields.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from onboard.consistency import GROUPS, ConsistencyConfig, ConsistencyMonitor, summary_line
from onboard.error_cov import UncertaintyConfig, model_for
from onboard.error_model import ErrorModel, SensorNoiseModel, build_error_model
from onboard.gain_file import GainFile, measured_state_indices, read_gain_file, write_gain_file

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "onboard" / "data"
SIGMA_W2 = 1.0
Q_M = UncertaintyConfig().mean_wind_walk_m2ps3


def _psd_factor(q: np.ndarray) -> np.ndarray:
    """A factor L with L Lᵀ = q for a PSD (possibly singular) q."""
    w, v = np.linalg.eigh(0.5 * (q + q.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


def _simulate(
    gain: GainFile, chains: int, steps: int, rng: np.random.Generator
) -> tuple[np.ndarray, ErrorModel]:
    """Innovations ν_k = −C E_k + v_k of the linear error system (module docstring of
    onboard.error_model) from its stationary state: (steps, chains, n_y), and the model."""
    system: list[np.ndarray] = []
    m = build_error_model(gain, SensorNoiseModel(), 76.0, 0.05, system)
    f, q_g, _, q_m = system
    n, nz = gain.n_states, m.n_z
    r = SensorNoiseModel().variances(gain.n_y)
    sel = measured_state_indices(gain)
    assert sel is not None
    lf = _psd_factor(SIGMA_W2 * q_g + Q_M * q_m)  # the τ forcing (gust and mean-wind walk)
    p = m.steady(SIGMA_W2, Q_M)
    z = rng.standard_normal((chains, nz)) @ _psd_factor(p).T
    nus = np.empty((steps, chains, gain.n_y))
    gy = gain.Gamma_y
    for k in range(steps):
        v = rng.standard_normal((chains, gain.n_y)) * np.sqrt(r)
        nus[k] = -z[:, sel] + v
        z_next = z @ f.T + rng.standard_normal((chains, nz)) @ lf.T
        z_next[:, :n] += v @ gy.T  # the same v_k enters E_{k+1} through Γ_y
        z = z_next
    return nus, m


@pytest.fixture(scope="module")
def nominal_va() -> GainFile:
    return read_gain_file(DATA / "mtd_nominal_va.npz")


def test_nis_of_the_linear_model_is_chi2(nominal_va: GainFile) -> None:
    """Each group's NIS with the model's S, over 4000 independent chains of the linear error
    system at stationarity, is χ²(m_g): its mean is m_g (within 4 Monte Carlo standard errors,
    √(2 m_g / 4000)) and a Kolmogorov-Smirnov test against χ²(m_g) does not reject (p > 1e-3).
    The lag-1 covariance of the innovations matches the model's Λ (closed form) within 4
    standard errors of the sample covariance."""
    rng = np.random.default_rng(18)
    chains = 4000
    nus, m = _simulate(nominal_va, chains, 40, rng)
    assert m.innovation is not None
    s = m.innovation.covariance(SIGMA_W2, Q_M)
    lam = m.innovation.lag1_covariance(SIGMA_W2, Q_M)
    nu, nu_next = nus[-2], nus[-1]
    for _, idx in GROUPS:
        idx_l = list(idx)
        w = np.linalg.inv(s[np.ix_(idx_l, idx_l)])
        q = np.einsum("ci,ij,cj->c", nu[:, idx_l], w, nu[:, idx_l])
        dof = len(idx_l)
        assert abs(q.mean() - dof) < 4 * math.sqrt(2 * dof / chains), (idx, q.mean())
        assert stats.kstest(q, stats.chi2(dof).cdf).pvalue > 1e-3, idx
    emp = nu_next.T @ nu / chains
    sd = np.sqrt(np.outer(np.diag(s), np.diag(s)) / chains)  # ≥ the sample covariance's s.e.
    assert np.all(np.abs(emp - lam) < 4 * sd * math.sqrt(2.0))


def test_monitor_window_of_the_linear_model_reads_one(nominal_va: GainFile) -> None:
    """The monitor's windowed mean NIS per dimension, fed innovations of the linear model, is 1
    per group (its expectation, closed form) within 0.15 over one 20 s window pooled over 16
    chains; no chain is a mismatch at bounds of 3 (a window mean of 3 per dimension is many
    standard deviations out for a window of 1000 steps, even correlated)."""
    rng = np.random.default_rng(7)
    nus, m = _simulate(nominal_va, 16, 1150, rng)
    cfg = ConsistencyConfig(bound_attitude=3.0, bound_rates=3.0, bound_airspeed=3.0, bound_position=3.0)
    means = []
    rate = nominal_va.meta.rate_hz
    for c in range(nus.shape[1]):
        mon = ConsistencyMonitor(None, nominal_va.n_y, rate, cfg, Q_M)
        mon.start_segment(0.0, m.innovation)
        state = None
        for k in range(nus.shape[0]):
            state = mon.update(k / rate, nus[k, c], SIGMA_W2)
        assert state is not None and state.status == "consistent"
        assert state.window_s == pytest.approx(20.0)
        means.append(state.nis)
    pooled = np.mean(np.array(means, dtype=float), axis=0)
    assert np.all(np.abs(pooled - 1.0) < 0.15), pooled


def test_monitor_skips_segment_starts_and_flags_a_bias(nominal_va: GainFile) -> None:
    """Innovations 10 standard deviations off on the rates (a constant bias: q ≈ 100 per
    dimension) give a mismatch on the rates once the window holds min_window_s, and none of the
    first skip_s of a segment is used (closed form: the step counts)."""
    m = model_for(nominal_va, UncertaintyConfig(), 76.0)
    assert m.innovation is not None
    s = m.innovation.covariance(0.0, Q_M)
    nu = np.zeros(nominal_va.n_y)
    nu[6:9] = 10.0 * np.sqrt(np.diag(s)[6:9])
    cfg = ConsistencyConfig()
    rate = nominal_va.meta.rate_hz
    mon = ConsistencyMonitor(None, nominal_va.n_y, rate, cfg, Q_M)
    mon.start_segment(1.0, m.innovation)
    states = [mon.update(1.0 + k / rate, nu, 0.0) for k in range(int(12 * rate))]
    skipped = round(cfg.skip_s * rate)
    assert mon.checked_steps == len(states) - skipped
    first = next(i for i, st in enumerate(states) if st.status == "mismatch")
    assert first == skipped + round(cfg.min_window_s * rate) - 1
    reason = states[first].reason
    assert reason is not None and reason.startswith("model mismatch: rates, NIS")
    assert states[-1].nis[2] is not None and states[-1].nis[2] > 50
    summary = mon.summary("g.npz", "MTD")
    assert summary["verdict"] == "model mismatch"
    assert summary["first_mismatch_checked_s"] == pytest.approx(cfg.min_window_s, abs=1.0 / rate)
    assert "suggestion" in summary
    line = summary_line(summary)
    assert line.startswith("model mismatch after 5.0 s of straight flight (rates ×1)"), line


def _wrong_gain(tmp: Path, name: str, **mapping: object) -> Path:
    """The shipped airspeed gain and its no-airspeed companion with their actuator map changed
    (a user's wiring mistake), written beside each other so that the runtime pairs them."""
    for src, suffix in (("mtd_gpc_va.npz", "_va.npz"), ("mtd_gpc.npz", ".npz")):
        g = read_gain_file(DATA / src)
        am = {**dict(g.meta.actuator_mapping), **mapping}
        write_gain_file(
            tmp / f"{name}{suffix}",
            dataclasses.replace(g, meta=dataclasses.replace(g.meta, actuator_mapping=am)),
        )
    return tmp / f"{name}_va.npz"


def _replay(tlog: Path, gain: Path, tmp: Path) -> tuple[dict[str, Any], list[dict[str, Any]], str]:
    out = tmp / (gain.stem + ".jsonl")
    summ = tmp / (gain.stem + ".json")
    proc = subprocess.run(
        [sys.executable, "-m", "onboard", "replay", str(tlog), "--gain", str(gain), "--jsonl", str(out),
         "--summary-json", str(summ)],
        capture_output=True, text=True, cwd=REPO, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    return json.loads(summ.read_text()), rows, proc.stderr


def test_wrong_aileron_sign_is_flagged_on_a_sitl_flight(box120_tlog: Path, tmp_path: Path) -> None:
    """The same 120 s sitl flight (θ drawn from Table 5, light turbulence) replayed with the
    shipped gain is "model consistent" (no mismatch row), and with the aileron's sign flipped in
    the gain's actuator map it is "model mismatch" (the rates' NIS or the aileron's rival map,
    whichever passes its bound first, within 30 s of checked time): its rows after the verdict are
    invalid with the reason, the summary line says so, and the JSON lines carry the NIS."""
    summ_ok, rows_ok, err_ok = _replay(box120_tlog, DATA / "mtd_gpc_va.npz", tmp_path)
    con_ok = summ_ok["estimator"]["consistency"]
    assert con_ok["verdict"] == "model consistent", con_ok
    assert not any(str(r["reason"]).startswith("model mismatch") for r in rows_ok)
    assert "model consistency: model consistent" in err_ok
    checked = [r for r in rows_ok if "consistency" in r]
    assert checked and all(set(r["nis"]) == {"position", "attitude", "rates", "airspeed"} for r in checked)

    wrong = _wrong_gain(tmp_path, "mtd_wrong_ail", aileron_sign=-1.0)
    summ, rows, err = _replay(box120_tlog, wrong, tmp_path)
    con = summ["estimator"]["consistency"]
    assert con["verdict"] == "model mismatch", con
    # caught by the rates' NIS or, first, by the sequential test of the aileron's rival map
    assert set(con["trips"]) & {"rates", "actuators: aileron sign reversed"}, con["trips"]
    assert con["first_mismatch_checked_s"] <= 30.0
    bad = [r for r in rows if str(r["reason"]).startswith("model mismatch: ")]
    assert bad and all(not r["valid"] and r["consistency"] == "mismatch" and r["nis_ratio"] > 1 for r in bad)
    assert "model mismatch after" in err and "--gain FILE" in err
    assert summ["estimator"]["mismatch_rows"] == len(bad)
    # the turbulence estimate is the same on both (it is not fitted to the innovations)
    tv = [r["turb_var_vert"] for r in rows if r.get("turb_var_vert") is not None]
    tv_ok = [r["turb_var_vert"] for r in rows_ok if r.get("turb_var_vert") is not None]
    assert tv == tv_ok


def test_report_only_keeps_rows_valid(box120_tlog: Path, tmp_path: Path) -> None:
    """--consistency-report-only: the verdict is reported, the rows' validity is what it is
    without the check (the same valid rows as --no-consistency-check)."""
    wrong = _wrong_gain(tmp_path, "mtd_wrong_ail2", aileron_sign=-1.0)
    outs = []
    for flag in ("--consistency-report-only", "--no-consistency-check"):
        out = tmp_path / f"{flag}.jsonl"
        proc = subprocess.run(
            [sys.executable, "-m", "onboard", "replay", str(box120_tlog), "--gain", str(wrong), "--jsonl",
             str(out), flag], capture_output=True, text=True, cwd=REPO, timeout=300, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        outs.append([json.loads(x) for x in out.read_text().splitlines()])
    assert [r["valid"] for r in outs[0]] == [r["valid"] for r in outs[1]]
    assert any(r.get("consistency") == "mismatch" for r in outs[0])
    assert not any("consistency" in r for r in outs[1])


def test_a_gain_carries_its_own_bounds(nominal_va: GainFile, tmp_path: Path) -> None:
    """A gain's metadata ``extra["consistency_bounds"]`` sets the bounds of the groups the
    config does not; a config key wins over it; malformed entries (a string, a negative) are
    ignored; the summary says where the bounds came from."""
    from onboard.config import EstimatorSettings, estimator_config
    from onboard.consistency import GAIN_BOUNDS_KEY
    from onboard.estimator import Estimator

    own = {"rates": 300.0, "airspeed": 7.0, "attitude": "x", "position": -1.0}
    g = dataclasses.replace(nominal_va, extra={**dict(nominal_va.extra), GAIN_BOUNDS_KEY: own})
    write_gain_file(tmp_path / "g.npz", g)
    g2 = read_gain_file(tmp_path / "g.npz")
    default = ConsistencyConfig()
    est = Estimator(g2, estimator_config(EstimatorSettings()))
    c = est.consistency.cfg
    assert (c.bound_rates, c.bound_attitude, c.bound_airspeed, c.bound_position) == (
        300.0, default.bound_attitude, 7.0, default.bound_position)  # fmt: skip
    assert est.summary()["consistency"]["bounds_source"] == "gain file"  # type: ignore[index]
    est = Estimator(g2, estimator_config(EstimatorSettings(nis_bound_rates=50.0)))
    assert est.consistency.cfg.bound_rates == 50.0
    assert est.summary()["consistency"]["bounds_source"] == "gain file + config"  # type: ignore[index]
    est = Estimator(nominal_va, estimator_config(EstimatorSettings(nis_bound_rates=50.0)))
    assert est.summary()["consistency"]["bounds_source"] == "config"  # type: ignore[index]


def test_actuator_rivals_closed_form(nominal_va: GainFile) -> None:
    """The paired statistic of onboard.actuator_check, exactly: with innovations equal to what a
    rival predicts away (ν = C δ_h, the rival is the truth and noise-free) D_h = +E_h (z = 1);
    with ν = 0 (the map in use is the truth) D_h = −E_h (z = −1); δ_h follows its recursion
    δ⁺ = Φ₀ δ + Γ_u0 (M_h − I) Δu (checked against the recursion written out)."""
    from onboard.actuator_check import ActuatorCheck, hypotheses

    sel = measured_state_indices(nominal_va)
    assert sel is not None
    act = ActuatorCheck(nominal_va, sel)
    assert act.available and act.n == 6
    bs = nominal_va.meta.block_size
    rng = np.random.default_rng(3)
    w = np.diag(rng.uniform(0.5, 2.0, nominal_va.n_y))
    phi0, gu0 = nominal_va.Phi[:bs, :bs], nominal_va.Gamma_u[:bs]
    ref = np.zeros((bs, act.n))
    for _ in range(30):
        du = rng.standard_normal(4) * 0.01
        d0, e0 = act.step(np.zeros(nominal_va.n_y), w, du)
        np.testing.assert_allclose(d0, -np.array(e0), rtol=1e-12, atol=1e-300)
        ref = phi0 @ ref + np.stack([gu0 @ (m - np.eye(4)) @ du for _, m in hypotheses()], axis=1)
    np.testing.assert_allclose(act._delta, ref, rtol=1e-10, atol=1e-15)
    for h in range(act.n):
        nu = act._delta[sel, h].copy()
        saved = act._delta.copy()
        d, e = act.step(nu, w, np.zeros(4))
        assert e[h] > 0 and d[h] == pytest.approx(e[h], rel=1e-12)
        act._delta = saved


def test_wrong_rudder_sign_is_flagged_by_the_actuator_test(box120_tlog: Path, tmp_path: Path) -> None:
    """A reversed rudder, which the NIS of a light-turbulence flight does not reach its bound on,
    is caught by its rival map: the mismatch's reason names it, within 30 s of checked time; the
    shipped gain's actuator maps all stay below their bounds on the same flight."""
    summ_ok, _, _ = _replay(box120_tlog, DATA / "mtd_gpc_va.npz", tmp_path)
    con_ok = summ_ok["estimator"]["consistency"]
    bounds = con_ok["actuator_z_bounds"]
    assert all(z is None or z < bounds[k] for k, z in con_ok["actuator_max_z"].items()), con_ok
    wrong = _wrong_gain(tmp_path, "mtd_wrong_rud", rudder_sign=-1.0)
    summ, rows, err = _replay(box120_tlog, wrong, tmp_path)
    con = summ["estimator"]["consistency"]
    assert con["verdict"] == "model mismatch" and con["first_mismatch_checked_s"] <= 30.0, con
    assert con["actuator_max_z"]["rudder_sign"] > bounds["rudder_sign"]
    assert any("rudder sign reversed fits the motion better" in str(r["reason"]) for r in rows)
    assert "actuators: rudder sign reversed" in err
