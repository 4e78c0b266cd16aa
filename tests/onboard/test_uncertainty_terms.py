"""A gain's own empirical terms of the total covariance (issue #15, from #14's a_h, b_h, a_v, b_v,
κ_h, κ_v): the gain's ``extra["uncertainty_terms"]`` changes the covariance exactly as the closed
form in onboard/error_cov.py's docstring says, explicit config keys win over it, a malformed
entry is refused with one line, and bench/uncertainty_fit.py's reconstruction is that formula.

The closed form (error_cov module docstring), for a tracker stepped every step (N = 1)::

    Σ_k = R [ H P∞ Hᵀ + K G_k (P_s − P∞) G_kᵀ K + Σ_floor ] Rᵀ,   K = diag(κ_h, κ_h, κ_v),
    Σ_floor = diag(a_h² + b_h² σ_w², a_h² + b_h² σ_w², a_v² + b_v² σ_w²)

so with Σ⁰ the tracker with every term 0 (the steady part) and Σ¹ with κ = 1 and no floor
(Σ¹ − Σ⁰ the transient), Σ_k = Σ⁰ + (k kᵀ) ∘ (Σ¹ − Σ⁰) + Σ_floor (R_z mixes only N and E,
whose k are equal, and leaves the floor's horizontal part unchanged).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from onboard.config import estimator_config, load_config
from onboard.error_cov import GAIN_TERMS_KEY, TERM_NAMES, ErrorCovariance, UncertaintyConfig, gain_terms
from onboard.errors import ConfigError, GainFileError
from onboard.gain_file import GainFile, read_gain_file, write_gain_file
from tests.bench_scripts import load_bench
from tests.onboard import test_pipeline as tp
from tests.onboard.test_pipeline import make_flight

nominal_gain_path = tp.nominal_gain_path  # (session fixture: a nominal MTD gain, < 1 s)

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "onboard" / "data"
RB_VAR = np.array([4e-4] * 3 + [1e-6] * 3 + [0.04, 1.1, 1.1] + [9e-6] * 3)  # (test_error_model's)
THETA: dict[str, Any] = {
    "floor_h_mps": 0.05,
    "floor_h_per_turb": 0.1,
    "floor_v_mps": 0.03,
    "floor_v_per_turb": 0.2,
    "transient_inflation_h": 2.0,
    "transient_inflation_v": 0.5,
}
SW2 = 1.3  # σ_w² (m²/s²), held through the steps
PSI = 0.4  # the segment's heading (rad)


def _bench() -> ModuleType:
    return load_bench("uncertainty_fit")


@pytest.fixture(scope="module")
def plain() -> GainFile:
    return read_gain_file(DATA / "mtd_nominal_va.npz")


def with_terms(gain: GainFile, terms: Any) -> GainFile:
    return dataclasses.replace(gain, extra={**dict(gain.extra), GAIN_TERMS_KEY: terms})


def _run(gain: GainFile, cfg: UncertaintyConfig, steps: int = 300) -> np.ndarray:
    tr = ErrorCovariance(gain, cfg)
    tr.start_segment(10.0, math.cos(PSI), math.sin(PSI), 76.0, RB_VAR, SW2)
    out = []
    for k in range(steps):
        s = tr.step(10.0 + 0.02 * k, SW2)
        assert s is not None
        out.append(s.copy())
    return np.array(out)


EXACT = UncertaintyConfig(update_every_steps=1, converged_sigma_h_mps=None)
ZERO: dict[str, Any] = dict.fromkeys(TERM_NAMES, 0.0)


def _parts(plain: GainFile) -> tuple[np.ndarray, np.ndarray]:
    """Σ⁰ (every term 0) and Σ¹ − Σ⁰ (κ = 1, no floor) of the gain without terms."""
    s0 = _run(plain, dataclasses.replace(EXACT, **ZERO))
    s1 = _run(
        plain,
        dataclasses.replace(EXACT, **{**ZERO, "transient_inflation_h": 1.0, "transient_inflation_v": 1.0}),
    )
    return s0, s1 - s0


def _closed_form(s0: np.ndarray, trans: np.ndarray, th: dict[str, float]) -> np.ndarray:
    k = np.array([th["transient_inflation_h"]] * 2 + [th["transient_inflation_v"]])
    fh = th["floor_h_mps"] ** 2 + th["floor_h_per_turb"] ** 2 * SW2
    fv = th["floor_v_mps"] ** 2 + th["floor_v_per_turb"] ** 2 * SW2
    return s0 + trans * np.outer(k, k) + np.diag([fh, fh, fv])


def test_gain_terms_change_the_covariance_as_the_closed_form_says(plain: GainFile) -> None:
    s0, trans = _parts(plain)
    assert np.abs(trans[1]).max() > 1e-3 * np.abs(s0[1]).max()  # a transient to inflate
    got = _run(with_terms(plain, {**THETA, "source": "test"}), EXACT)
    want = _closed_form(s0, trans, THETA)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-15)
    # and not the defaults' covariance: the gain's terms are the ones in use
    default = _run(plain, EXACT)
    assert np.abs(default - got).max() > 1e-3


def test_the_fit_tools_reconstruction_is_the_runtimes_covariance(plain: GainFile) -> None:
    """bench/uncertainty_fit.py rebuilds Σ(θ) from three replays' (R0, R1, R2) covariances."""
    uf = _bench()
    s0, trans = _parts(plain)
    s2 = _run(plain, dataclasses.replace(EXACT, **{**ZERO, "floor_h_per_turb": 1.0, "floor_v_per_turb": 1.0}))
    sw2 = np.diagonal(s2 - s0, axis1=1, axis2=2).mean(axis=1)
    np.testing.assert_allclose(sw2, SW2, rtol=1e-9)  # R2 − R0 reads the held σ_w²
    f = {"cov0": s0, "trans": trans, "sw2": sw2}
    got = _run(with_terms(plain, THETA), EXACT)
    np.testing.assert_allclose(uf.total_cov(f, THETA), got, rtol=1e-9, atol=1e-15)


def test_the_fit_tools_gate_is_the_runtimes() -> None:
    """σ_h² = the NE block's larger eigenvalue (estimator_types.attach_uncertainty), against
    numpy's eigvalsh on random covariances."""
    uf = _bench()
    rng = np.random.default_rng(4)
    a = rng.standard_normal((500, 3, 3)) * 0.7
    cov = a @ np.swapaxes(a, 1, 2)
    sh2 = np.linalg.eigvalsh(cov[:, :2, :2])[:, -1]
    valid0 = rng.random(500) < 0.8
    np.testing.assert_array_equal(uf.gate(cov, valid0, 1.0), valid0 & (sh2 < 1.0))
    np.testing.assert_array_equal(uf.gate(cov, valid0, None), valid0)


def _estimator_unc(tmp_path: Path, text: str) -> UncertaintyConfig:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return estimator_config(load_config(p).estimator).uncertainty


def test_config_keys_win_over_the_gains_terms(plain: GainFile, tmp_path: Path) -> None:
    g = with_terms(plain, THETA)
    ucfg = _estimator_unc(tmp_path, "[estimator]\nfloor_h_mps = 0.5\ntransient_inflation_v = 0\n")
    tr = ErrorCovariance(g, ucfg)
    want = {**THETA, "floor_h_mps": 0.5, "transient_inflation_v": 0.0}
    assert tr.cfg.terms() == want
    assert tr.summary()["terms_source"] == "gain file + config"
    assert ErrorCovariance(g, UncertaintyConfig()).summary() == {
        "terms": THETA,
        "terms_source": "gain file",
        "gain_terms_fit": None,
    }
    # a gain without terms: the config's keys over the MTD's defaults
    d = UncertaintyConfig().terms()
    assert ErrorCovariance(plain, ucfg).cfg.terms() == {**d, "floor_h_mps": 0.5, "transient_inflation_v": 0.0}
    assert ErrorCovariance(plain, ucfg).summary()["terms_source"] == "config"
    assert ErrorCovariance(plain, UncertaintyConfig()).summary()["terms_source"] == "defaults"
    # config keys equal to the gain's terms: the same covariance as the gain alone
    all_keys = "[estimator]\n" + "".join(f"{k} = {v!r}\n" for k, v in THETA.items())
    via_cfg = dataclasses.replace(
        _estimator_unc(tmp_path, all_keys), update_every_steps=1, converged_sigma_h_mps=None
    )
    np.testing.assert_array_equal(_run(plain, via_cfg), _run(g, EXACT))


@pytest.mark.parametrize(
    ("terms", "needle"),
    [
        ({**THETA, "floor_h_mps": -0.01}, "'floor_h_mps' must be a number in [0, 10]"),
        ({**THETA, "floor_v_per_turb": math.nan}, "'floor_v_per_turb' must be a number"),
        ({**THETA, "transient_inflation_h": math.inf}, "'transient_inflation_h' must be a number"),
        ({**THETA, "floor_h_per_turb": "0.1"}, "'floor_h_per_turb' must be a number"),
        ({**THETA, "transient_inflation_v": True}, "'transient_inflation_v' must be a number"),
        ({**THETA, "floor_v_mps": 11.0}, "'floor_v_mps' must be a number in [0, 10]"),
        ({**THETA, "floor_hh_mps": 0.1}, "unknown key 'floor_hh_mps'"),
        ({k: v for k, v in THETA.items() if k != "floor_v_mps"}, "missing 'floor_v_mps'"),
        ({**THETA, "source": 3}, "'source' must be a string"),
        ([0.1] * 6, "must be an object"),
    ],
)
def test_malformed_terms_are_refused_in_one_line(plain: GainFile, terms: Any, needle: str) -> None:
    g = with_terms(plain, terms)
    for call in (lambda: gain_terms(g.extra, "mtd"), lambda: ErrorCovariance(g, UncertaintyConfig())):
        with pytest.raises(GainFileError) as exc:
            call()
        msg = str(exc.value)
        assert needle in msg and "uncertainty_terms" in msg and "\n" not in msg


def test_a_negative_config_term_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"estimator\.floor_h_mps"):
        _estimator_unc(tmp_path, "[estimator]\nfloor_h_mps = -0.1\n")
    assert _estimator_unc(tmp_path, "[estimator]\nfloor_h_mps = 0\n").floor_h_mps == 0.0


def _replay(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "onboard", "replay", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _cov_rows(path: Path) -> list[Any]:
    return [json.loads(line)["cov_total"] for line in path.read_text().splitlines()]


def test_replay_uses_the_gains_terms_and_refuses_a_tampered_entry(
    nominal_gain_path: Path, tmp_path: Path
) -> None:
    """Through the CLI: a gain carrying terms gives the rows the covariance of the same terms set
    as config keys (and not the defaults'); a gain file rewritten with a negative term (its
    checksum valid) exits 3 with one line."""
    g = read_gain_file(nominal_gain_path)
    log = tmp_path / "f.tlog"
    make_flight(g, 8.0).write_tlog(log)
    own = tmp_path / "own.npz"
    write_gain_file(own, with_terms(g, {**THETA, "source": "test"}))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[estimator]\n" + "".join(f"{k} = {v!r}\n" for k, v in THETA.items()))
    outs = {}
    plain_args = ["--gain", str(nominal_gain_path)]
    runs = {"gain": ["--gain", str(own)], "config": [*plain_args, "--config", str(cfg)], "plain": plain_args}
    for tag, extra in runs.items():
        jl = tmp_path / f"{tag}.jsonl"
        r = _replay(str(log), "--jsonl", str(jl), "--out", str(tmp_path / f"{tag}.csv"), *extra)
        assert r.returncode == 0, r.stderr
        outs[tag] = _cov_rows(jl)
    assert any(c is not None for c in outs["gain"])
    assert outs["gain"] == outs["config"]
    assert outs["gain"] != outs["plain"]
    bad = tmp_path / "bad.npz"
    write_gain_file(bad, with_terms(g, {**THETA, "floor_h_mps": -1.0}))
    r = _replay(str(log), "--gain", str(bad), "--out", str(tmp_path / "bad.csv"))
    assert r.returncode == 3
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "uncertainty_terms" in lines[0] and "'floor_h_mps'" in lines[0], r.stderr


def test_the_calibration_bench_reports_where_the_terms_came_from(
    nominal_gain_path: Path, tmp_path: Path
) -> None:
    """bench/calibration.py's report meta: the terms its replays use and their source, the
    runtime's own rule (UncertaintyConfig.for_gain with the --config keys)."""
    spec = importlib.util.spec_from_file_location(
        "bench_calibration_terms", REPO / "bench" / "calibration.py"
    )
    assert spec is not None and spec.loader is not None
    cal = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = cal
    spec.loader.exec_module(cal)
    own = tmp_path / "own.npz"
    write_gain_file(own, with_terms(read_gain_file(nominal_gain_path), {**THETA, "source": "fit X"}))
    t = cal.terms_in_use([], str(own))
    assert t == {**THETA, "source": "gain file", "fit": "fit X"}
    cfg = tmp_path / "c.toml"
    cfg.write_text("[estimator]\nfloor_v_mps = 0.25\n")
    t = cal.terms_in_use(["--config", str(cfg)], str(own))
    assert t == {**THETA, "floor_v_mps": 0.25, "source": "gain file + config", "fit": "fit X"}
    t = cal.terms_in_use([], str(nominal_gain_path))
    assert t == {**UncertaintyConfig().terms(), "source": "defaults", "fit": None}
    assert (
        "from the gain file (fit X): a_h 0.05"
        in cal._terms_lines({**THETA, "source": "gain file", "fit": "fit X"})[0]
    )
