"""The onboard filter step against an offline simulation, a closed form and Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import hermite_e

from onboard.filter import WindFilter, simulate, wind_from_states
from onboard.gain_file import GainFile, synthetic_gain


@pytest.fixture
def gain() -> GainFile:
    return synthetic_gain(np.random.default_rng(7), n_xi=3, order=2, block_size=8)


def _inputs(gain: GainFile, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((steps, gain.n_u)), rng.standard_normal((steps, gain.n_y))


def test_step_equals_offline_simulation(gain: GainFile) -> None:
    """Step-by-step state and wind equal simulate()/wind_from_states() to 1e-12."""
    du, dy = _inputs(gain, 400, seed=1)
    x0 = np.random.default_rng(2).standard_normal(gain.n_states)
    expected = simulate(gain, du, dy, x0=x0)
    mean_exp, cov_exp = wind_from_states(gain, expected)
    f = WindFilter(gain)
    f.reset(x0)
    scale = np.abs(expected).max()
    for k in range(du.shape[0]):
        est = f.step(du[k], dy[k])
        np.testing.assert_allclose(f.state, expected[k], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(est.wind_track_mps, mean_exp[k], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(est.cov_track_m2ps2, cov_exp[k], rtol=1e-12,
                                   atol=1e-12 * scale**2)
        assert est.parametric
    assert f.n_steps == du.shape[0]


def test_step_matches_geometric_series_closed_form() -> None:
    """Constant input, diagonal Φ: x_T = (I − Φ^T)(I − Φ)⁻¹ (Γ_u u + Γ_y y), from x_0 = 0."""
    import dataclasses

    g = synthetic_gain(np.random.default_rng(3), n_xi=1, order=1, block_size=5)
    a = np.linspace(-0.9, 0.95, g.n_states)
    g = dataclasses.replace(g, Phi=np.diag(a))
    rng = np.random.default_rng(4)
    u, y = rng.standard_normal(g.n_u), rng.standard_normal(g.n_y)
    f = WindFilter(g)
    steps = 37
    for _ in range(steps):
        f.step(u, y)
    forcing = g.Gamma_u @ u + g.Gamma_y @ y
    expected = (1.0 - a**steps) / (1.0 - a) * forcing
    np.testing.assert_allclose(f.state, expected, rtol=1e-12, atol=1e-14)


def _phi_matrix(multi_indices: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """φ_j(ξ) = Π_k He_{j_k}(ξ_k) (Eq. (29), (54)), evaluated directly: (draws, N_p)."""
    out = np.ones((xi.shape[0], multi_indices.shape[0]))
    for j, row in enumerate(multi_indices):
        for k, degree in enumerate(row):
            coeffs = np.zeros(degree + 1)
            coeffs[degree] = 1.0
            out[:, j] *= hermite_e.hermeval(xi[:, k], coeffs)
    return out


def test_variance_formula_against_monte_carlo(gain: GainFile) -> None:
    """Σ_j ⟨φ_j²⟩ Z_j Z_jᵀ vs the sample covariance of Z(ξ) = Σ_j Z_j φ_j(ξ), 200k draws.

    Tolerance 2 % of each entry's scale sqrt(C_ii C_kk); the sampling error of a variance
    of a degree-2 Hermite expansion at 200k draws is ~0.5 %.
    """
    f = WindFilter(gain)
    f.reset(np.random.default_rng(11).standard_normal(gain.n_states))
    est = f.estimate()
    z = (gain.Z_map @ f.state).reshape(gain.n_p, 3)  # rows Z_jᵀ
    xi = np.random.default_rng(12).standard_normal((200_000, gain.n_xi))
    samples = _phi_matrix(gain.multi_indices, xi) @ z  # (draws, 3): Z(ξ)
    mc_cov = np.cov(samples, rowvar=False)
    scale = np.sqrt(np.outer(np.diag(mc_cov), np.diag(mc_cov)))
    assert np.all(np.abs(est.cov_track_m2ps2 - mc_cov) <= 0.02 * scale)
    np.testing.assert_allclose(est.var_track_m2ps2, np.diag(mc_cov), rtol=0.02)
    # Mean: E[φ_j] = 0 for j ≥ 1, so the mean is Z_0 (within 3 standard errors).
    se = np.sqrt(np.diag(mc_cov) / xi.shape[0])
    assert np.all(np.abs(samples.mean(axis=0) - est.wind_track_mps) <= 3 * se)


def test_reset_rigid_body_keeps_wind_states(gain: GainFile) -> None:
    f = WindFilter(gain)
    du, dy = _inputs(gain, 50, seed=5)
    for k in range(50):
        f.step(du[k], dy[k])
    before = f.state
    wind_before = f.estimate()
    f.reset_rigid_body()
    after = f.state
    bs = gain.meta.block_size
    wind_local = list(gain.meta.wind_state_indices)
    rigid_local = [i for i in range(bs) if i not in wind_local]
    for j in range(gain.n_p):
        np.testing.assert_array_equal(after[j * bs + np.array(wind_local)],
                                      before[j * bs + np.array(wind_local)])
        assert np.all(after[j * bs + np.array(rigid_local)] == 0.0)
    # Z_map reads only the wind states in the synthetic gain: the estimate is unchanged.
    np.testing.assert_array_equal(f.estimate().wind_track_mps, wind_before.wind_track_mps)
    np.testing.assert_array_equal(f.estimate().cov_track_m2ps2, wind_before.cov_track_m2ps2)


def test_nominal_reports_exactly_zero_variance_not_parametric() -> None:
    g = synthetic_gain(np.random.default_rng(9), n_xi=0, block_size=6)
    f = WindFilter(g)
    du, dy = _inputs(g, 20, seed=6)
    for k in range(20):
        est = f.step(du[k], dy[k])
    assert not est.parametric
    assert np.all(est.cov_track_m2ps2 == 0.0)
    assert np.any(est.wind_track_mps != 0.0)


def test_bad_inputs_refused(gain: GainFile) -> None:
    f = WindFilter(gain)
    with pytest.raises(ValueError, match="du"):
        f.step(np.zeros(gain.n_u + 1), np.zeros(gain.n_y))
    dy = np.zeros(gain.n_y)
    dy[2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        f.step(np.zeros(gain.n_u), dy)
    assert np.all(f.state == 0.0)  # a refused step does not touch the state
    with pytest.raises(ValueError, match="x0"):
        f.reset(np.zeros(3))


def test_estimate_is_immutable(gain: GainFile) -> None:
    est = WindFilter(gain).step(np.ones(gain.n_u), np.ones(gain.n_y))
    with pytest.raises(ValueError):
        est.wind_track_mps[0] = 1.0
