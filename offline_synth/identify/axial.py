"""The axial force balance: the drag's constant and the thrust's scale, from steady flight.

The moment equations (offline_synth.identify.equations) see only what moves in their band
(0.1-2 Hz): a constant such as CX0 is not among them, yet it sets the trim (the throttle, the
pitch attitude) and so the wind estimate's linearization: with the base's CX0 kept, one of five
end-to-end draws of the campaign (bench/identify_campaign.py) lost 0.19 of its +-2 sigma
coverage, and the draw's true CX0 alone gave it back. The accelerometer measures the body-x
specific force, aerodynamic and propulsive together, gusts included (Eq. (1)'s translational
equations, Eq. (10)-(11)):

    m f_x = k_T T_x(dT, v) + qbar S [C_X(alpha, q^, de; theta_base) + dCX0] + n,

with T_x the base's propulsion model (offline_synth.dynamics.propulsion_force_moment: thrust
along its line, the body-x part) at the logged throttle and the axial airspeed v = V cos(alpha -
eps), qbar from the pitot, and alpha from the same gust-free stand-in as the moment equations:
the measured normal force, C_Z = (m f_z - T_z) / (qbar S), solved for alpha in the base's
C_Z(alpha, q^, de) (Newton). The two unknowns are the drag's offset dCX0 (CX0 = base + dCX0, or
for a lift/drag file CD0 = base - dCX0 / cos alpha_trim, from C_X = -C_D cos a + C_L sin a)
and the **thrust's scale** k_T (the propulsion fit: every model's thrust is linear in its thrust
coefficients ct0, ct or its thrust table, so k_T scales them). They separate only where the
throttle moves against the airspeed (the identify sequence's throttle doublets, the autopilot's
speed and height holds); a log whose throttle spreads less than ``MIN_THROTTLE_SPREAD`` fits
dCX0 alone with k_T = 1 (the base's thrust) and says so.

The equation is instantaneous, so it is fitted in the time domain on means over ``BLOCK_S``
blocks of every log (means of products are still linear in the unknowns): least squares, its
covariance corrected for the blocks' residual autocorrelation (lag one, AR(1): the variance
factor (1 + r) / (1 - r), Morelli & Klein's coloured-residual correction in its simplest
form), plus the base coefficients' uncertainty through alpha and C_X (delta method, one base
coefficient at a time, each moved by its sigma).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offline_synth.airframe import Airframe
from offline_synth.dynamics import ModelConstants, aero_coefficients, propulsion_force_moment
from offline_synth.identify.equations import BodySignals
from offline_synth.identify.flight_log import FlightLog

BLOCK_S = 2.0  # the blocks the balance is averaged over
MIN_THROTTLE_SPREAD = 0.05  # below it (the 5-95 % range of the blocks' throttle) k_T is not fitted
ALPHA_LIMIT_RAD = (
    0.35  # the stand-in alpha is clipped to +-20 deg (beyond it the base's model is not trusted)
)
AR1_CAP = 0.9  # the residual's lag-one correlation is capped there (factor 19)
MAX_KT_SIGMA = 0.1  # a thrust scale less certain than 10 % is not kept: the fit is redone with k_T = 1


@dataclass(frozen=True)
class AxialFit:
    """The axial balance's estimate, covariance and evidence. ``params`` = ("dCX0",) or
    ("dCX0", "k_T"); ``cov`` includes the base coefficients' part (``cov_base``)."""

    params: tuple[str, ...]
    theta: NDArray[np.float64]
    cov: NDArray[np.float64]
    cov_base: NDArray[np.float64]
    n_blocks: int
    r_squared: float  # of the measured axial force m f_x about its mean
    residual_rms_N: float
    ar1: float  # the blocks' residual lag-one correlation
    throttle_spread: float
    thrust_N: float  # the base's mean thrust over the blocks
    kt_reason: str  # "fitted", or why k_T is the base's (1)

    @property
    def sigma(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.cov))

    def value(self, name: str) -> tuple[float, float]:
        i = self.params.index(name)
        return float(self.theta[i]), float(self.sigma[i])


def _c_z(af: Airframe, theta: NDArray[np.float64], alpha, q_hat, de):  # type: ignore[no-untyped-def]
    z = np.zeros_like(alpha)
    return aero_coefficients(alpha, z, z, q_hat, z, [z, z, de, z], theta)


def stand_in_alpha(
    af: Airframe, theta: NDArray[np.float64], c_z: NDArray[np.float64], q_hat: NDArray[np.float64],
    de: NDArray[np.float64], alpha0: float,
) -> NDArray[np.float64]:  # fmt: skip
    """alpha with C_Z(alpha, q^, de; theta) = c_z, by Newton from alpha0 (secant slopes)."""
    a = np.full_like(c_z, alpha0)
    h = 1e-5
    for _ in range(8):
        f = _c_z(af, theta, a, q_hat, de)[2] - c_z
        d = (_c_z(af, theta, a + h, q_hat, de)[2] - _c_z(af, theta, a - h, q_hat, de)[2]) / (2 * h)
        a = np.clip(a - f / np.where(np.abs(d) > 1e-6, d, -1e-6), -ALPHA_LIMIT_RAD, ALPHA_LIMIT_RAD)
    return a  # type: ignore[no-any-return]


def _thrust_xz(af: Airframe, dT: NDArray[np.float64], v_air: NDArray[np.float64], alpha: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # fmt: skip
    """The base's propulsive force, body x and z (N), sample by sample."""
    mc = ModelConstants.from_airframe(af)
    rho = af.trim.rho_kg_m3
    x = np.zeros((12, len(dT)))
    x[6], x[8] = v_air * np.cos(alpha), v_air * np.sin(alpha)
    if af.propulsion.model in ("linear_ct_j", "propeller"):  # closed forms: vectorized
        f, _ = propulsion_force_moment(dT, x, rho, mc)
        return np.asarray(f[0], dtype=float), np.asarray(f[2], dtype=float)
    fx, fz = np.empty(len(dT)), np.empty(len(dT))
    for i in range(len(dT)):
        f, _ = propulsion_force_moment(float(dT[i]), x[:, i], rho, mc)
        fx[i], fz[i] = float(f[0]), float(f[2])
    return fx, fz


@dataclass(frozen=True)
class _Blocks:
    y: NDArray[np.float64]  # mean of m f_x - qbar S C_X(alpha; theta) - T_x, N
    qs: NDArray[np.float64]  # mean qbar S, N
    tx: NDArray[np.float64]  # mean T_x, N
    fx: NDArray[np.float64]  # mean m f_x, N
    dT: NDArray[np.float64]
    log: NDArray[np.int64]  # the log of each block (for the lag-one correlation)


def specific_force(sig: BodySignals, dt: float) -> NDArray[np.float64]:
    """The accelerometer's, else the velocity's derivative form (equations' docstring)."""
    if sig.accel is not None:
        return sig.accel
    return np.gradient(sig.vel_b, dt, axis=0) + sig.coriolis_minus_g  # type: ignore[no-any-return]


def log_alpha(
    log: FlightLog, sig: BodySignals, af: Airframe, theta: NDArray[np.float64], alpha0: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(the stand-in alpha, the base's thrust along body x) of every sample: the normal force
    with the base's thrust at the trim alpha, then once more at the stand-in's."""
    f = specific_force(sig, log.dt_s)
    V = np.maximum(log.airspeed_mps, 1.0)
    qs = sig.qbar * af.area_m2
    a = np.full(len(V), alpha0)
    for _ in range(2):
        tx, tz = _thrust_xz(af, sig.hats["dT"], V, a)
        a = stand_in_alpha(
            af, theta, (af.mass_kg * f[:, 2] - tz) / qs, sig.hats["q_hat"], sig.hats["de"], alpha0
        )
    return a, tx


def block_means(x: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
    """Means of ``x`` (samples along axis 0) over consecutive BLOCK_S blocks (the tail dropped)."""
    n = max(1, round(BLOCK_S / dt))
    nb = len(x) // n
    return x[: nb * n].reshape(nb, n, *x.shape[1:]).mean(axis=1)  # type: ignore[no-any-return]


def _blocks(
    logs: Sequence[tuple[FlightLog, BodySignals]], af: Airframe, theta: NDArray[np.float64], alpha0: float
) -> _Blocks:
    S, m = af.area_m2, af.mass_kg
    parts: list[NDArray[np.float64]] = []
    for li, (log, sig) in enumerate(logs):
        if len(block_means(log.t_s, log.dt_s)) == 0:
            continue
        f = specific_force(sig, log.dt_s)
        qs = sig.qbar * S
        dT, de = sig.hats["dT"], sig.hats["de"]
        a, tx = log_alpha(log, sig, af, theta, alpha0)
        z = np.zeros_like(a)
        c_x = aero_coefficients(a, z, z, sig.hats["q_hat"], z, [dT, z, de, z], theta)[0]
        rows = np.stack([m * f[:, 0] - qs * c_x - tx, qs, tx, m * f[:, 0], dT], axis=1)
        blk = block_means(rows, log.dt_s)
        parts.append(np.column_stack([blk, np.full(len(blk), li)]))
    if not parts:
        e = np.zeros(0)
        return _Blocks(e, e, e, e, e, np.zeros(0, dtype=np.int64))
    b = np.concatenate(parts)
    return _Blocks(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4], b[:, 5].astype(np.int64))


def _lsq(b: _Blocks, fit_kt: bool) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(theta, X, residual): y = qbar S dCX0 + (k_T - 1) T_x; theta reports k_T itself."""
    X = np.column_stack([b.qs, b.tx]) if fit_kt else b.qs[:, None]
    th = np.asarray(np.linalg.lstsq(X, b.y, rcond=None)[0], dtype=float)
    res = b.y - X @ th
    if fit_kt:
        th = th + np.array([0.0, 1.0])
    return th, X, res


def ar1(res: NDArray[np.float64], log: NDArray[np.int64]) -> float:
    """The lag-one correlation of block residuals within each log, clipped to [0, AR1_CAP]."""
    same = log[1:] == log[:-1]
    if not np.any(same) or float(res @ res) == 0.0:
        return 0.0
    r = float(np.sum(res[1:][same] * res[:-1][same]) / np.sum(res**2))
    return min(max(r, 0.0), AR1_CAP)


def fit_axial(
    logs: Sequence[tuple[FlightLog, BodySignals]],
    af: Airframe,
    alpha_trim_rad: float,
    theta: NDArray[np.float64] | None = None,
    theta_std: NDArray[np.float64] | None = None,
) -> AxialFit | None:
    """The axial balance of ``logs`` (module docstring) about the coefficients ``theta`` with
    sigmas ``theta_std`` (default: the base's; identify passes the lift constant it identified);
    None when no log holds a block."""
    th0 = af.theta_mean if theta is None else theta
    sd0 = af.theta_std if theta_std is None else theta_std
    b = _blocks(logs, af, th0, alpha_trim_rad)
    if b.y.size < 3:
        return None
    spread = float(np.percentile(b.dT, 95) - np.percentile(b.dT, 5))
    fit_kt = spread >= MIN_THROTTLE_SPREAD and b.y.size >= 6
    why = (
        "fitted"
        if fit_kt
        else (f"the throttle's spread {spread:.3f} is below {MIN_THROTTLE_SPREAD}: the base's thrust kept")
    )
    th, res, cov_fit, r1 = _fit_blocks(b, fit_kt)
    if fit_kt and math.sqrt(cov_fit[1, 1]) > MAX_KT_SIGMA:
        why = (
            f"the thrust scale's sigma {math.sqrt(cov_fit[1, 1]):.2f} is above {MAX_KT_SIGMA}: "
            "the base's thrust kept"
        )
        fit_kt = False
        th, res, cov_fit, r1 = _fit_blocks(b, fit_kt)
    # the base coefficients' part: each moved by its sigma (the fit is linear in the blocks)
    cov_base = np.zeros_like(cov_fit)
    for i, s in enumerate(sd0):
        if s == 0.0 or af.coefficients[i].name in ("CX0", "CD0"):
            continue
        e = th0.copy()
        e[i] += s
        d = _lsq(_blocks(logs, af, e, alpha_trim_rad), fit_kt)[0] - th
        cov_base += np.outer(d, d)
    tot = b.fx - b.fx.mean()
    r2 = 1.0 - float(res @ res) / float(tot @ tot) if float(tot @ tot) > 0 else 0.0
    return AxialFit(
        params=("dCX0", "k_T") if fit_kt else ("dCX0",),
        theta=th,
        cov=cov_fit + cov_base,
        cov_base=cov_base,
        n_blocks=int(b.y.size),
        r_squared=r2,
        residual_rms_N=float(np.sqrt(np.mean(res**2))),
        ar1=r1,
        throttle_spread=spread,
        thrust_N=float(np.mean(b.tx)),
        kt_reason=why,
    )


def _fit_blocks(
    b: _Blocks, fit_kt: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """(theta, residual, covariance, lag-one correlation) of the blocks' least squares."""
    th, X, res = _lsq(b, fit_kt)
    dof = max(b.y.size - X.shape[1], 1)
    r1 = ar1(res, b.log)
    cov = float(res @ res) / dof * np.linalg.inv(X.T @ X) * (1.0 + r1) / (1.0 - r1)
    return th, res, cov, r1


def offset_target(af: Airframe, body: str, wind: str, alpha_trim_rad: float) -> tuple[str, float] | None:
    """(coefficient, factor) a body-axis offset (dCX0, dCZ0) is written to: the body-axis constant
    ``body`` itself (CX0, CZ0), or the stability-axis one ``wind`` (CD0, CL0) with -1 / cos(alpha_trim)
    (C_X = -C_D cos a + C_L sin a, C_Z = -C_D sin a - C_L cos a); None if the base declares neither."""
    declared = {c.name for c in af.coefficients if c.declared}
    if body in declared:
        return body, 1.0
    if wind in declared:
        return wind, -1.0 / math.cos(alpha_trim_rad)
    return None
