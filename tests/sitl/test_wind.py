"""Dryden turbulence (MIL-F-8785C low altitude) and the truth low-pass."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.wind import (
    DrydenField,
    WindConfig,
    WindModel,
    dryden_low_altitude,
    longitudinal_correlation,
    transverse_correlation,
)


def test_low_altitude_parameters_from_the_spec() -> None:
    """Expected: MIL-F-8785C formulas evaluated by hand at h = 76 m = 249.3 ft, moderate
    (W20 = 30 kt): k = 0.177 + 0.000823 h; L_u = h / k^1.2; sigma_w = 3 kt; sigma_u = sigma_w/k^0.4."""
    p = dryden_low_altitude(76.0, "moderate")
    h = 76.0 / 0.3048
    k = 0.177 + 0.000823 * h
    assert p.L_w_m == pytest.approx(76.0)
    assert p.L_u_m == pytest.approx(h / k**1.2 * 0.3048)
    assert p.sigma_w_mps == pytest.approx(3.0 * 0.514444)
    assert p.sigma_u_mps == pytest.approx(3.0 * 0.514444 / k**0.4)
    assert dryden_low_altitude(76.0, "none").sigma_u_mps == 0.0


def _acf(x: np.ndarray, max_lag: int) -> np.ndarray:
    x = x - x.mean()
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    r = np.fft.irfft(f * np.conj(f))[: max_lag + 1]
    return r / (n - np.arange(max_lag + 1))


@pytest.mark.parametrize("component", ["u", "v", "w"])
def test_dryden_variance_and_correlation_length(component: str) -> None:
    """Expected (closed form of the Dryden spectra): variance sigma^2, and the correlation
    length found by fitting the closed-form autocorrelation (longitudinal e^{-xi/L},
    transverse (1 - xi/2L) e^{-xi/L}) to the sample one over 0..3L equals L; both within
    10 % over 4000 scale lengths of path. Also the sample autocorrelation at xi = L matches
    the closed form within 0.05."""
    p = dryden_low_altitude(76.0, "moderate")
    field = DrydenField(p, np.random.default_rng(11))
    L = {"u": p.L_u_m, "v": p.L_v_m, "w": p.L_w_m}[component]
    sigma = {"u": p.sigma_u_mps, "v": p.sigma_v_mps, "w": p.sigma_w_mps}[component]
    ds = L / 25.0
    n = 25 * 4000
    idx = "uvw".index(component)
    y = np.array([field.advance(ds)[idx] for _ in range(n)])
    assert np.var(y) == pytest.approx(sigma**2, rel=0.10)
    r = _acf(y, 3 * 25)
    rho = r / r[0]
    xi = np.arange(len(rho)) * ds
    corr = longitudinal_correlation if component == "u" else transverse_correlation
    grid = L * np.linspace(0.5, 1.5, 401)
    cost = [np.sum((corr(xi, 1.0, g) - rho) ** 2) for g in grid]
    L_fit = grid[int(np.argmin(cost))]
    assert L_fit == pytest.approx(L, rel=0.10)
    assert rho[25] == pytest.approx(corr(np.array([L]), 1.0, L)[0], abs=0.05)


def test_lowpass_of_a_sinusoid_has_first_order_gain() -> None:
    """Expected: a first-order low-pass 1/(tau s + 1), tau = 1/(2 pi f_c), has gain
    1/sqrt(1 + (f/f_c)^2). The total wind is made a 0.2 Hz sinusoid by setting the mean wind
    of a turbulence-free model every step; the steady-state amplitude must match within 2 %."""
    wm = WindModel(WindConfig(turbulence="none", lowpass_cutoff_hz=0.05), np.random.default_rng(0))
    f, dt = 0.2, 0.005
    out = []
    for k in range(int(200 / dt)):
        t = (k + 1) * dt
        target = math.sin(2 * math.pi * f * t)
        wm.config = WindConfig(mean_wind_ned_mps=(target, 0.0, 0.0), turbulence="none",
                               lowpass_cutoff_hz=0.05)  # fmt: skip
        wm.step(t, dt, 20.0, 0.0)
        out.append(wm.lowpass[0])
    tail = np.array(out[-int(50 / dt) :])
    amp = (tail.max() - tail.min()) / 2
    assert amp == pytest.approx(1 / math.sqrt(1 + (f / 0.05) ** 2), rel=0.02)
