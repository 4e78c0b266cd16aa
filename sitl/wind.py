"""Wind for the simulator: mean (bulk) wind plus Dryden turbulence, frozen along the flight path.

Reynolds decomposition of Assumption 2, Eq. (4): w(t) = w_bar(t) + delta_w(t).

Turbulence: the Dryden form of MIL-F-8785C / MIL-HDBK-1797 for low altitude (h < 1000 ft),
scale lengths and intensities from altitude h (in feet inside the formulas):

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    W20 (wind speed at 20 ft) = 15 / 30 / 45 kt for light / moderate / severe.

Spectra in the spatial frequency Omega (rad/m), frozen field (Taylor, Eq. (3) with dW/dt = 0):
    Phi_u(Omega) = sigma_u^2 (2 L_u / pi) / (1 + (L_u Omega)^2)
    Phi_v(Omega) = sigma_v^2 (L_v / pi) (1 + 3 (L_v Omega)^2) / (1 + (L_v Omega)^2)^2   (w alike)
with correlation functions of the separation xi (m):
    R_u(xi) = sigma_u^2 exp(-xi / L_u)
    R_v(xi) = sigma_v^2 (1 - xi / (2 L_v)) exp(-xi / L_v)

Both are realized exactly (no discretization error) as linear filters of white noise *in
distance*: the aircraft advances by ds = V_air dt through the frozen field each step and the
filter states are propagated by their exact transition over ds with the exact process-noise
covariance. Components are longitudinal (along the air-relative track), lateral (to the right)
and vertical (down); they are rotated into NED with the current heading.

The truth also carries the total wind passed through a first-order low-pass filter with cutoff
`lowpass_cutoff_hz` (the quantity the estimator's mean-wind model, Eq. (18)-(19), tracks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
KT_TO_MPS = 0.514444
#: MIL-F-8785C wind speed at 20 ft for each turbulence level (knots).
W20_KT: dict[str, float] = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}
TURBULENCE_LEVELS: tuple[str, ...] = tuple(W20_KT)


@dataclass(frozen=True)
class DrydenParameters:
    """Scale lengths (m) and 1-sigma intensities (m/s) of the three turbulence components."""

    L_u_m: float
    L_v_m: float
    L_w_m: float
    sigma_u_mps: float
    sigma_v_mps: float
    sigma_w_mps: float


def dryden_low_altitude(altitude_m: float, level: str) -> DrydenParameters:
    """MIL-F-8785C low-altitude scale lengths and intensities at `altitude_m` above ground."""
    if level not in W20_KT:
        raise ValueError(f"turbulence level must be one of {', '.join(W20_KT)}; got {level!r}")
    h_ft = min(max(altitude_m * FT_PER_M, 10.0), 1000.0)  # the form holds for 10 <= h <= 1000 ft
    k = 0.177 + 0.000823 * h_ft
    L_u_ft = h_ft / k**1.2
    sigma_w = 0.1 * W20_KT[level] * KT_TO_MPS
    sigma_u = sigma_w / k**0.4
    return DrydenParameters(
        L_u_m=L_u_ft * M_PER_FT,
        L_v_m=L_u_ft * M_PER_FT,
        L_w_m=h_ft * M_PER_FT,
        sigma_u_mps=sigma_u,
        sigma_v_mps=sigma_u,
        sigma_w_mps=sigma_w,
    )


def longitudinal_correlation(xi_m: np.ndarray, sigma: float, L: float) -> np.ndarray:
    """R_u(xi) = sigma^2 exp(-xi/L) (closed form of the Dryden longitudinal spectrum)."""
    return sigma**2 * np.exp(-np.abs(xi_m) / L)


def transverse_correlation(xi_m: np.ndarray, sigma: float, L: float) -> np.ndarray:
    """R_v(xi) = sigma^2 (1 - xi/(2L)) exp(-xi/L) (closed form of the Dryden transverse spectrum)."""
    a = np.abs(xi_m)
    return sigma**2 * (1.0 - a / (2.0 * L)) * np.exp(-a / L)


class _FirstOrderSpatial:
    """Longitudinal Dryden component: dx/ds = -x/L + sigma sqrt(2/L) eta(s), output x."""

    def __init__(self, sigma: float, L: float, rng: np.random.Generator) -> None:
        self.sigma, self.L, self.rng = sigma, L, rng
        self.x = sigma * float(rng.standard_normal()) if sigma > 0 else 0.0

    def advance(self, ds: float) -> float:
        if self.sigma <= 0.0:
            return 0.0
        a = math.exp(-ds / self.L)
        self.x = a * self.x + self.sigma * math.sqrt(max(1.0 - a * a, 0.0)) * float(
            self.rng.standard_normal()
        )
        return self.x


class _SecondOrderSpatial:
    """Transverse Dryden component as a double pole at -1/L in distance.

    z1' = -z1/L + eta,  z2' = -z2/L + z1,  output y = c1 z1 + c2 z2 with
    c1 = k sqrt(3) a, c2 = k a^2 (1 - sqrt(3)), a = 1/L, which is the transfer function
    k a (sqrt(3) s + a) / (s + a)^2 proportional to (1 + sqrt(3) L s) / (1 + L s)^2.
    k is set so that the stationary output variance is sigma^2. The transition over ds is
    exp(A ds) = e^{-a ds} [[1, 0], [ds, 1]] and the noise covariance is the closed-form
    integral of e^{-2 a t} [[1, t], [t, t^2]] over 0..ds.
    """

    def __init__(self, sigma: float, L: float, rng: np.random.Generator) -> None:
        self.sigma, self.L, self.rng = sigma, L, rng
        a = 1.0 / L
        # Stationary covariance of (z1, z2) for unit-intensity noise (Lyapunov, closed form).
        p11 = 1.0 / (2 * a)
        p12 = 1.0 / (4 * a * a)
        p22 = 1.0 / (4 * a**3)
        c1_0, c2_0 = math.sqrt(3.0) * a, a * a * (1.0 - math.sqrt(3.0))
        var0 = c1_0 * c1_0 * p11 + 2 * c1_0 * c2_0 * p12 + c2_0 * c2_0 * p22
        k = sigma / math.sqrt(var0) if sigma > 0 else 0.0
        self.c1, self.c2 = k * c1_0, k * c2_0
        self.a = a
        if sigma > 0:
            cov = np.array([[p11, p12], [p12, p22]])
            z = np.linalg.cholesky(cov) @ rng.standard_normal(2)
            self.z1, self.z2 = float(z[0]), float(z[1])
        else:
            self.z1 = self.z2 = 0.0

    def advance(self, ds: float) -> float:
        if self.sigma <= 0.0:
            return 0.0
        a = self.a
        e = math.exp(-a * ds)
        z1 = e * self.z1
        z2 = e * (ds * self.z1 + self.z2)
        # Q = int_0^ds e^{-2at} [[1, t], [t, t^2]] dt
        b = 2 * a
        e2 = math.exp(-b * ds)
        q11 = (1 - e2) / b
        q12 = (1 - e2 * (1 + b * ds)) / b**2
        q22 = (2 - e2 * (2 + 2 * b * ds + (b * ds) ** 2)) / b**3
        l11 = math.sqrt(max(q11, 0.0))
        l21 = q12 / l11 if l11 > 0 else 0.0
        l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
        n1, n2 = float(self.rng.standard_normal()), float(self.rng.standard_normal())
        self.z1 = z1 + l11 * n1
        self.z2 = z2 + l21 * n1 + l22 * n2
        return self.c1 * self.z1 + self.c2 * self.z2


class DrydenField:
    """Frozen Dryden field sampled along the path: `advance(ds)` -> (u, v, w) gust (m/s)."""

    def __init__(self, params: DrydenParameters, rng: np.random.Generator) -> None:
        self.params = params
        self._u = _FirstOrderSpatial(params.sigma_u_mps, params.L_u_m, rng)
        self._v = _SecondOrderSpatial(params.sigma_v_mps, params.L_v_m, rng)
        self._w = _SecondOrderSpatial(params.sigma_w_mps, params.L_w_m, rng)
        self.last = (self._u.x, self._v.c1 * self._v.z1 + self._v.c2 * self._v.z2,
                     self._w.c1 * self._w.z1 + self._w.c2 * self._w.z2)  # fmt: skip

    def advance(self, ds_m: float) -> tuple[float, float, float]:
        self.last = (self._u.advance(ds_m), self._v.advance(ds_m), self._w.advance(ds_m))
        return self.last


@dataclass(frozen=True)
class WindConfig:
    """Mean wind (NED, m/s) with an optional constant drift (m/s per s), turbulence level,
    the altitude the Dryden parameters are taken at, and the truth low-pass cutoff."""

    mean_wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mean_wind_drift_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = "none"
    turbulence_altitude_m: float = 76.0
    lowpass_cutoff_hz: float = 0.05


@dataclass(frozen=True)
class WindSample:
    """Wind at one instant (NED, m/s): total, bulk mean, and the low-passed total."""

    total_ned_mps: tuple[float, float, float]
    mean_ned_mps: tuple[float, float, float]
    lowpass_ned_mps: tuple[float, float, float]


class WindModel:
    """Steps the wind with the aircraft: mean + rotated Dryden gust, and the low-passed total.

    `step(t, dt, airspeed, heading)` advances the frozen field by airspeed*dt and returns the
    new total wind; `rate_ned` is the constant wind rate over the last step (what the vehicle's
    full Eq. (13c) needs, -R_BI w_dot).
    """

    def __init__(self, config: WindConfig, rng: np.random.Generator) -> None:
        if config.lowpass_cutoff_hz <= 0:
            raise ValueError("lowpass_cutoff_hz must be > 0")
        self.config = config
        self.params = dryden_low_altitude(config.turbulence_altitude_m, config.turbulence)
        self.field = DrydenField(self.params, rng)
        self._tau_s = 1.0 / (2.0 * math.pi * config.lowpass_cutoff_hz)
        self.total = self._total(0.0, 0.0, self.field.last)
        self.lowpass = list(self.total)
        self.rate_ned = (0.0, 0.0, 0.0)

    def mean_at(self, t_s: float) -> tuple[float, float, float]:
        m, d = self.config.mean_wind_ned_mps, self.config.mean_wind_drift_ned_mps2
        return (m[0] + d[0] * t_s, m[1] + d[1] * t_s, m[2] + d[2] * t_s)

    def _total(self, t_s: float, heading_rad: float, gust: tuple[float, float, float]):  # type: ignore[no-untyped-def]
        m = self.mean_at(t_s)
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        gu, gv, gw = gust
        return (m[0] + c * gu - s * gv, m[1] + s * gu + c * gv, m[2] + gw)

    def step(self, t_next_s: float, dt_s: float, airspeed_mps: float, heading_rad: float):  # type: ignore[no-untyped-def]
        """Advance to t_next_s; returns the total wind there (NED, m/s)."""
        gust = self.field.advance(max(airspeed_mps, 0.0) * dt_s)
        new = self._total(t_next_s, heading_rad, gust)
        self.rate_ned = tuple((n - o) / dt_s for n, o in zip(new, self.total))
        a = math.exp(-dt_s / self._tau_s)  # exact first-order low-pass over the step
        # The total wind is linear over the step (that is what rate_ned says), so use the
        # exact response to a ramp input of a first-order lag.
        for i in range(3):
            w0, w1 = self.total[i], new[i]
            slope = (w1 - w0) / dt_s
            lp = self.lowpass[i]
            self.lowpass[i] = w1 - slope * self._tau_s + (lp - w0 + slope * self._tau_s) * a
        self.total = new
        return new

    def sample(self, t_s: float) -> WindSample:
        return WindSample(
            total_ned_mps=tuple(self.total),  # type: ignore[arg-type]
            mean_ned_mps=self.mean_at(t_s),
            lowpass_ned_mps=tuple(self.lowpass),  # type: ignore[arg-type]
        )
