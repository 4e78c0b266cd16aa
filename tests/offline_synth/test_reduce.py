"""The reduced-order filter (issue #19 item 4): offline_synth/reduce.py's balanced truncation.

Expected values and their sources:
- Hankel singular values: sqrt(eig(P Q)) with P, Q from scipy's solve_discrete_lyapunov on the
  whole (undecomposed) system (the definition; Zhou, Doyle & Glover, Robust and Optimal
  Control, §7.1, discrete case §21).
- the a-priori bound 2 Σ_{i>r} σ_i (Al-Saggaf & Franklin 1987) against the H∞ norm of G − G_r
  found independently: a frequency sweep of the stacked error system (zI − [Φ 0; 0 Φ_r])⁻¹ on
  the unit circle, refined around its peaks by a bounded scalar search; and the lower bound
  σ_{r+1} ≤ ‖G − G_r‖∞ that holds for any order-r approximation (Glover 1984, Hankel norm).
- r = n of a minimal system: G_r is G in other coordinates (a similarity), so the outputs of
  a simulation from zero are equal to rounding.
"""

from __future__ import annotations

import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from offline_synth.errors import ConfigError
from offline_synth.reduce import components, output_rows, reduce_gain
from onboard.filter import simulate
from onboard.gain_file import GainFile, read_gain_file, synthetic_gain, write_gain_file

SHIPPED = Path(str(resources.files("onboard").joinpath("data/mtd_gpc_va.npz")))


@pytest.fixture(scope="module")
def shipped() -> GainFile:
    return read_gain_file(SHIPPED)


def _sweep_hinf(phi: np.ndarray, g: np.ndarray, w: np.ndarray, rate_hz: float) -> float:
    """max_ω ‖W (e^{iωT} I − Φ)⁻¹ G‖₂: a grid of 1500 frequencies, then the 5 largest refined."""
    t = 1.0 / rate_hz
    n = phi.shape[0]

    def gain_at(om: float) -> float:
        z = np.exp(1j * om * t)
        return float(np.linalg.norm(w @ np.linalg.solve(z * np.eye(n) - phi, g), 2))

    grid = np.concatenate([[0.0], np.geomspace(1e-5, np.pi / t, 1499)])
    vals = np.array([gain_at(om) for om in grid])
    best = float(vals.max())
    for k in np.argsort(-vals)[:5]:
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        res = scipy.optimize.minimize_scalar(lambda om: -gain_at(om), bounds=(lo, hi), method="bounded")
        best = max(best, -float(res.fun))
    return best


def _error_system(full: GainFile, red: GainFile, wc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    assert red.lift is not None
    g = np.hstack([full.Gamma_u, full.Gamma_y])
    w = output_rows(full, wc)
    g_r = np.hstack([red.Gamma_u, red.Gamma_y])
    n, r = full.n_states, red.n_filter_states
    phi_e = np.zeros((n + r, n + r))
    phi_e[:n, :n], phi_e[n:, n:] = full.Phi, red.Phi
    return phi_e, np.vstack([g, g_r]), np.hstack([w, -w @ red.lift])


def test_hankel_singular_values_match_scipy_lyapunov(shipped: GainFile) -> None:
    red = reduce_gain(shipped, order=20, reset_weight=0.0)
    g = np.hstack([shipped.Gamma_u, shipped.Gamma_y])
    w = output_rows(shipped, 1.0)
    p = scipy.linalg.solve_discrete_lyapunov(shipped.Phi, g @ g.T)
    q = scipy.linalg.solve_discrete_lyapunov(shipped.Phi.T, w.T @ w)
    ref = np.sort(np.sqrt(np.abs(np.linalg.eigvals(p @ q))))[::-1]
    # eig(PQ) resolves σ_i² only to about eps·σ₁² (σ_i ≈ 1e-8 σ₁): the large ones to 1e-6
    # relative, the ones above 1e-5 σ₁ to 1e-8 σ₁ absolute
    big, mid = ref > 1e-3 * ref[0], ref > 1e-5 * ref[0]
    assert big.sum() >= 10 and mid.sum() >= 20
    np.testing.assert_allclose(red.hsv[: big.sum()], ref[big], rtol=1e-6)
    np.testing.assert_allclose(red.hsv[: mid.sum()], ref[mid], rtol=0, atol=1e-8 * ref[0])
    assert red.bound == pytest.approx(2.0 * red.hsv[20:].sum(), rel=1e-12)


@pytest.mark.parametrize("order", [6, 14, 24])
def test_bound_holds_against_the_swept_hinf_norm(shipped: GainFile, order: int) -> None:
    red = reduce_gain(shipped, order=order, reset_weight=0.0)
    norm = _sweep_hinf(*_error_system(shipped, red.gain, 1.0), shipped.meta.rate_hz)
    sigma_next = red.hsv[red.order]
    assert sigma_next * (1 - 1e-3) <= norm <= red.bound * (1 + 1e-9)


def test_bound_with_reset_directions_still_bounds_the_input_error(shipped: GainFile) -> None:
    """The reset directions only add inputs to the balanced system: its bound covers G's part."""
    red = reduce_gain(shipped, order=40)
    norm = _sweep_hinf(*_error_system(shipped, red.gain, 1.0), shipped.meta.rate_hz)
    assert norm <= red.bound


def test_full_order_of_a_minimal_system_reproduces_the_filter() -> None:
    rng = np.random.default_rng(3)
    gain = synthetic_gain(rng, n_xi=1, order=1, block_size=6, n_u=2, n_y=3)  # 12 states
    red = reduce_gain(gain, order=gain.n_states, reset_weight=0.0)
    assert red.order == gain.n_states and red.bound == 0.0
    du = rng.standard_normal((200, 2))
    dy = rng.standard_normal((200, 3))
    x = simulate(gain, du, dy)
    xr = simulate(red.gain, du, dy)
    np.testing.assert_allclose(xr @ red.gain.Z_map.T, x @ gain.Z_map.T, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(xr @ red.gain.lift.T, x, rtol=1e-7, atol=1e-8)  # type: ignore[union-attr]


def test_tolerance_picks_the_fewest_states_and_components_split_phi(shipped: GainFile) -> None:
    red = reduce_gain(shipped, tolerance=0.05, reset_weight=0.0)
    h = red.hsv
    assert 2 * h[red.order :].sum() <= 0.05 < 2 * h[red.order - 1 :].sum()
    phi = np.zeros((5, 5))
    phi[0, 3] = phi[3, 0] = phi[1, 1] = phi[2, 4] = 0.5
    assert sorted(map(list, components(phi))) == [[0, 3], [1], [2, 4]]


def test_bad_requests_are_one_line_errors(shipped: GainFile) -> None:
    with pytest.raises(ConfigError, match="--order must be"):
        reduce_gain(shipped, order=10_000)
    with pytest.raises(ConfigError, match="exactly one"):
        reduce_gain(shipped, order=3, tolerance=0.1)
    red = reduce_gain(shipped, order=10)
    with pytest.raises(ConfigError, match="already reduced"):
        reduce_gain(red.gain, order=5)


def test_cli_writes_a_gain_the_runtime_reads(tmp_path: Path) -> None:
    out = tmp_path / "r.npz"
    cmd = [sys.executable, "-m", "offline_synth", "reduce", str(SHIPPED), "--order", "30", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert "30 of 150 states" in r.stdout and "bound" in r.stdout
    g = read_gain_file(out)
    assert g.is_reduced and g.meta.schema_version == 4 and g.meta.reduced["order"] == 30
    bad = subprocess.run([*cmd[:4], str(tmp_path / "none.npz"), "--order", "3", "--out", str(out)],
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "not found" in bad.stderr
    again = subprocess.run([*cmd[:4], str(out), "--order", "3", "--out", str(tmp_path / "x.npz")],
                           capture_output=True, text=True, check=False)  # fmt: skip
    assert again.returncode == 2 and "already reduced" in again.stderr
    h = subprocess.run([*cmd[:4], "--help"], capture_output=True, text=True, check=False)
    assert h.returncode == 0 and "--tolerance" in h.stdout


def test_replay_of_the_reduced_gain_follows_the_full_one(shipped: GainFile, tmp_path: Path,
                                                         box120_tlog: Path) -> None:  # fmt: skip
    """The runtime with a reduced gain (the 150-state shipped gain at 40 states, the default
    reset weight; its lifted error model gives the total covariance and the consistency check):
    the same valid rows; the wind mean within 0.005 m/s, the parametric and the total σ within
    0.01 m/s of the full gain's on a 120 s sitl flight. (Tolerances: 10x and 6x what a 300 s
    passes flight, seed 7, θ drawn, moderate turbulence, measured: 4.8e-4 and 1.7e-3 m/s.)"""
    import csv

    import onboard.cli

    red = reduce_gain(shipped, order=40)
    path = tmp_path / "r.npz"
    write_gain_file(path, red.gain)
    rows = []
    for g in (SHIPPED, path):
        out = tmp_path / f"{g.stem}.csv"
        rc = onboard.cli.main(["replay", str(box120_tlog), "--gain", str(g), "--fallback-gain", "none",
                               "--out", str(out)])  # fmt: skip
        assert rc == 0
        with out.open() as fh:
            rows.append(list(csv.DictReader(fh)))
    a, b = rows
    assert [r["valid"] for r in a] == [r["valid"] for r in b]
    valid = [i for i, r in enumerate(a) if r["valid"] == "1"]
    assert len(valid) > 1000
    for c in "ned":
        dm = max(abs(float(a[i][f"wind_{c}"]) - float(b[i][f"wind_{c}"])) for i in valid)
        ds = max(abs(float(a[i][f"var_{c}"]) ** 0.5 - float(b[i][f"var_{c}"]) ** 0.5) for i in valid)
        dt = max(
            abs(float(a[i][f"var_total_{c}"]) ** 0.5 - float(b[i][f"var_total_{c}"]) ** 0.5) for i in valid
        )
        assert dm < 0.005 and ds < 0.01 and dt < 0.01, (c, dm, ds, dt)


def test_error_norm_sweep_agrees_with_the_refined_sweep(shipped: GainFile) -> None:
    """reduce.error_norm_sweep (modal, 400 frequencies) is a lower estimate of the refined
    sweep above (1500 frequencies, peaks refined) and close to it."""
    from offline_synth.reduce import error_norm_sweep

    red = reduce_gain(shipped, order=14, reset_weight=0.0)
    ref = _sweep_hinf(*_error_system(shipped, red.gain, 1.0), shipped.meta.rate_hz)
    got, _ = error_norm_sweep(shipped, red.gain)
    assert 0.9 * ref <= got <= ref * (1 + 1e-6)
