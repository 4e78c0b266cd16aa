"""The turbulence level, estimated online from the measured airspeed (issue #14 item 2).

The Dryden longitudinal gust u_g reaches the pitot directly: V_a = V + u_g + (vehicle response)
+ noise. Its variance, high-passed so that the autopilot's slow speed changes and the trim
drop out, gives σ_u, and σ_w = σ_u (σ_w/σ_u) by MIL-HDBK-1797's low-altitude ratio::

    h_k = V_a,k − lp_k,            lp_{k+1} = lp_k + (T/τ_h)(V_a,k − lp_k)      (high-pass, τ_h)
    s_k = s_{k−1} + b_k (h_k² − s_{k−1}),  b_k = max(T/τ_v, 1/(n₀ + k))          (running variance)
    σ_u² = c² max(s_k − σ_n², 0) / f_h,   f_h = τ_h / (τ_u + τ_h),  τ_u = L_u / V
    σ_w² = max(σ_u² (σ_w/σ_u)² − σ_ap², 0)

f_h is the part of a first-order (Dryden u) process's variance, correlation time τ_u, that passes
the first-order high-pass: ∫ 2τ_u/(1+ω²τ_u²) · ω²τ_h²/(1+ω²τ_h²) dω/2π = τ_h/(τ_u + τ_h).
c (``gain_correction``) corrects for what the autopilot's airspeed hold
takes out of the measured fluctuation (the vehicle response above); it is calibrated on the
bench (bench/calibration.py); σ_ap² (``autopilot_var_m2ps2``), what the estimate reads in still
air (the autopilot's own speed changes in its turns and climbs), is the other, fitted on the
same still-air flights (a mean of 0.07 m²/s² over six 180 s `passes` and `box` flights of
seeds 900-902; light, moderate and severe read 0.68, 2.50 and 5.57 against the true 0.60, 2.38
and 5.36: an offset, not a scale). The estimate starts at
a stated prior (``prior_sigma_w_mps``) worth n₀ = ``prior_weight_s``/T samples: b_k averages
the prior with the first samples (a mean over n₀ + k) until that is slower than the running
variance, so the estimate leaves the prior within seconds in still air and in severe turbulence.
Without an airspeed (a no-airspeed gain, a
failed pitot) the estimate holds its last value.

numpy-free, a few float operations a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.error_model import DrydenLengths


@dataclass(frozen=True)
class TurbulenceConfig:
    highpass_tau_s: float = 10.0  # τ_h
    variance_tau_s: float = 20.0  # τ_v, the running variance's time constant
    gain_correction: float = 1.9  # c, bench-calibrated (bench/calibration.py)
    prior_sigma_w_mps: float = 1.0  # σ_w before the data speak (≈ light-to-moderate)
    prior_weight_s: float = 5.0  # the prior counts as this many seconds of data
    autopilot_var_m2ps2: float = 0.08  # σ_ap², subtracted from σ_w² (bench-calibrated)
    max_sigma_w_mps: float = 5.0  # above severe (W20 = 45 kt: σ_w 2.3 m/s): a clamp, not a level


class TurbulenceEstimator:
    """σ_w² (m²/s²) from the airspeed, one update per filter step (module docstring)."""

    def __init__(self, cfg: TurbulenceConfig, period_s: float, v_trim_mps: float,
                 altitude_m: float, airspeed_noise_mps: float) -> None:  # fmt: skip
        self.cfg = cfg
        self._a = period_s / cfg.highpass_tau_s
        self._b = period_s / cfg.variance_tau_s
        self._n0 = max(1.0, cfg.prior_weight_s / period_s)
        self._noise_var = airspeed_noise_mps**2
        self.set_altitude(altitude_m, v_trim_mps)
        self.restart()

    def set_altitude(self, altitude_m: float, v_trim_mps: float) -> None:
        d = DrydenLengths.at(altitude_m)
        tau_u = d.L_u_m / v_trim_mps
        th = self.cfg.highpass_tau_s
        self._scale = self.cfg.gain_correction**2 * (tau_u + th) / th  # c² / f_h
        self.ratio_uw = d.ratio_uw  # σ_u / σ_w

    def restart(self) -> None:
        """Back to the prior (a reboot: the airspeed history means nothing now)."""
        self._lp: float | None = None
        self._n = self._n0  # samples the running variance holds (the prior's first)
        su2 = (self.cfg.prior_sigma_w_mps**2 + self.cfg.autopilot_var_m2ps2) * self.ratio_uw**2
        self._s = su2 / self._scale + self._noise_var  # the running variance that reads the prior
        self.sigma_w2 = self.cfg.prior_sigma_w_mps**2

    def update(self, airspeed_mps: float | None) -> float:
        """One step with this step's airspeed (None: not measured, the estimate held)."""
        if airspeed_mps is None or not math.isfinite(airspeed_mps):
            return self.sigma_w2
        lp = self._lp
        if lp is None:
            self._lp = airspeed_mps
            return self.sigma_w2
        h = airspeed_mps - lp
        self._lp = lp + self._a * h
        self._n += 1.0
        b = 1.0 / self._n
        self._s += (b if b > self._b else self._b) * (h * h - self._s)
        su2 = max(self._s - self._noise_var, 0.0) * self._scale
        sw2 = su2 / (self.ratio_uw * self.ratio_uw) - self.cfg.autopilot_var_m2ps2
        if sw2 < 0.0:
            sw2 = 0.0
        cap = self.cfg.max_sigma_w_mps**2
        self.sigma_w2 = sw2 if sw2 < cap else cap
        return self.sigma_w2

    @property
    def var_horiz_m2ps2(self) -> float:
        """σ_u² = σ_v² (m²/s²): the horizontal wind's variance about its mean, per axis."""
        return self.sigma_w2 * self.ratio_uw * self.ratio_uw
