"""The side-force equation with a kinematic sideslip: CYb, the scale the moment fits lack.

The moment equations (offline_synth.identify.equations) take the measured side force for beta,
so they give only ratios (Clb = kl CYb, Cnb = rho Clb) and keep the base's CYb error. A sensor
of beta's *scale* is the air-relative velocity rebuilt from GNSS velocity, attitude and a wind
w constant over the log (Eq. (5): R_bn = R_ned_from_body^T):

    v_air_b = R_bn (v_ned - w),      beta_k = asin(v_air_b,y / |v_air_b|).

The wind, by linear least squares of the body x-axis component against the pitot's airspeed V
over the whole log in flight (both headings of the racetrack and the turns), the cosines from
the previous pass's flow angles until w converges:

    e_x(t)^T w = e_x(t)^T v_ned(t) - V(t) cos(alpha_k) cos(beta_k),    e_x = R_ned_from_body[:, 0];

its covariance the sandwich with the residual's Bartlett-weighted autocovariance to WIND_LAG_S
(Newey & West 1987: the residual is turbulence, correlated over L / V ~ 12 s).

The side-force equation (Eq. (11b); the accelerometer's f_y, as the moment equations), per
aileron or rudder window (overlapping ones joined):

    m f_y = qbar S [CY0 + CYb beta_k + CYp p^ + CYr r^ + CYda da + CYdr dr] + sum_i c_i P_i(t) + v,

p^ = p b / 2V, r^ = r b / 2V, qbar from the pitot, da, dr the commands through the servo model
(equations.servo_response), P_i the window's Legendre polynomials of order <= ``detrend_order``;
Fourier-transformed (fourier.WindowTransform) over the windows' bins in [f_min, f_max].
beta_k - beta is the lateral gust / V (3-4 deg RMS in light sitl turbulence, against 0.9 deg of
beta): ordinary least squares on beta_k is biased by the gust (-34 % on 0.3-2 Hz, +42 % on
1-2 Hz, measured over 20 sitl flights), and so is every regressor the gust moves: beta_k, p^, r^
and, through the autopilot's rate loops, da and dr. Instruments free of the gust are the
*steps* of the surface commands (excitation_steps: a 3-2-1-1's or a doublet's jumps, which the
autopilot's continuous feedback does not make), through the servo model, times qbar S, each as
it is and through 1 / (1 + j w tau), tau in INSTRUMENT_LAGS_S (complex coefficients: the
response of beta to a step has its own gain and phase per bin), plus the exogenous CY0 and
polynomial columns. The estimator is LIML (limited-information maximum likelihood, the k-class
estimator with k the smallest root of det(Y^T M_1 Y - k Y^T M_Z Y) = 0, Y = [y, endogenous]
(Davidson & MacKinnon, Econometric Theory and Methods, 2004, sec. 12.5): two-stage least squares
(k = 1) keeps a finite-sample bias toward least squares with this many instruments: |CYb| 3 %
low on average over 20 sitl flights, the truth within 2 sigma in 80 %; LIML 0.4 %, 95 %), on the
bins weighted by 1 / sqrt(S_vv(f)) of a first unweighted fit's residual (S_vv the smoothed
residual spectrum of regression: the residual, mostly the gust, is red). Its covariance is
regression.fit_complex's coloured-residual sandwich with the k-class regressors and the
structural residual y - X theta. CYb's sigma adds the wind's:
the gradient d CYb / d w by central differences (WIND_STEP_MPS) through the whole chain, times
each log's wind covariance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.legendre import Legendre
from numpy.typing import NDArray

from offline_synth.airframe import Airframe
from offline_synth.dynamics import R_ned_from_body
from offline_synth.errors import IdentifyError
from offline_synth.identify.equations import ServoModel, body_signals, servo_response
from offline_synth.identify.flight_log import FlightLog
from offline_synth.identify.fourier import WindowTransform, window_frequencies_hz
from offline_synth.identify.maneuvers import Window, merge_overlapping
from offline_synth.identify.regression import Fit, fit_complex, smoothed_spectrum

SIDE_AXES = ("aileron", "rudder")  # the windows the side-force equation is fitted over
PARAMS = ("CY0", "CYb", "CYp", "CYr", "CYda", "CYdr")
# the wind covariance's Bartlett window (a few turbulence correlation times), the wind
# iteration's convergence, the central difference of CYb in each wind component
WIND_LAG_S, WIND_TOL_MPS, WIND_STEP_MPS = 30.0, 1e-12, 0.05
# a surface step: > 1 deg (maneuvers.FLOORS) and > 20 robust spreads of the command's changes
STEP_FLOOR_RAD, STEP_K = float(np.radians(1.0)), 20.0
INSTRUMENT_LAGS_S = (0.0, 0.3, 1.0)  # each step signal as it is and through 1 / (1 + j w tau)
ENDOGENOUS = ("CYb", "CYp", "CYr", "CYda", "CYdr")  # the regressors the gust moves
METHODS = ("liml", "2sls", "ols")
SPECTRUM_BAND_HZ = 0.15  # the residual spectrum's smoothing (regression.fit_complex's default)
# the defaults, chosen on 20 sitl identify flights (seeds 2000-2019, Table 5 draws, light turbulence)
F_MIN_HZ, F_MAX_HZ, DETREND_ORDER = 0.2, 2.0, 1


@dataclass(frozen=True)
class WindEstimate:
    """The constant wind of one log, NED (m/s), its covariance (m^2/s^2) and the residual RMS of
    the airspeed equation (m/s)."""

    wind_ned_mps: NDArray[np.float64]
    cov_ned_mps2: NDArray[np.float64]
    residual_rms_mps: float


@dataclass(frozen=True)
class SideslipResult:
    """The side-force fit: CYb with its sigma (the fit's coloured-residual covariance plus the
    wind's), every side-force parameter (PARAMS order) and their covariance (without the wind)."""

    CYb: float
    CYb_sigma: float
    CYb_sigma_fit: float  # the fit's alone (regression.fit_complex)
    CYb_sigma_wind: float  # what the wind estimate adds
    params: tuple[str, ...]
    estimate: NDArray[np.float64]
    cov: NDArray[np.float64]
    r_squared: float
    colour_factor: float  # CYb's corrected / white-residual sigma
    winds: tuple[WindEstimate, ...]  # one per log
    n_windows: int
    n_bins: int
    method: str

    def value(self, name: str) -> tuple[float, float]:  # (estimate, sigma of the fit) of ``name``
        i = self.params.index(name)
        return float(self.estimate[i]), float(np.sqrt(self.cov[i, i]))


def _body_axes(log: FlightLog) -> NDArray[np.float64]:
    """R_ned_from_body stacked (n, 3, 3): column j is body axis j in NED (Eq. (5))."""
    return np.asarray(R_ned_from_body(*log.euler_rad.T).transpose(2, 0, 1), dtype=float)


def kinematic_flow_angles(
    log: FlightLog, wind_ned_mps: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(alpha_k, beta_k) rad of v_air_b = R_bn (v_ned - w): atan2(w, u), asin(v / |v_air_b|)."""
    v = np.einsum("kji,kj->ki", _body_axes(log), log.vel_ned_mps - wind_ned_mps)
    speed = np.maximum(np.linalg.norm(v, axis=1), 1.0)
    return np.arctan2(v[:, 2], v[:, 0]), np.arcsin(np.clip(v[:, 1] / speed, -1.0, 1.0))


def estimate_wind(log: FlightLog, fit_down: bool = False) -> WindEstimate:
    """The log's constant wind (module docstring), the cosines iterated to WIND_TOL_MPS;
    ``fit_down``: the vertical component too (else 0: level flight barely moves e_x's down part)."""
    fly = log.airspeed_mps > 0.5 * np.median(log.airspeed_mps)  # in flight (not on the ground)
    ex = _body_axes(log)[fly, :, 0]  # body x in NED
    cols = [0, 1, 2] if fit_down else [0, 1]
    A = ex[:, cols]
    if np.linalg.cond(A.T @ A) > 1e8:
        raise IdentifyError(f"{log.path}: the wind is not observable: the log holds one heading (fly turns)")
    w = np.zeros(3)
    for _ in range(20):
        a, b = (x[fly] for x in kinematic_flow_angles(log, w))
        rhs = np.einsum("ki,ki->k", ex, log.vel_ned_mps[fly]) - log.airspeed_mps[fly] * np.cos(a) * np.cos(b)
        sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
        w_prev, w = w, np.zeros(3)
        w[cols] = sol
        if np.max(np.abs(w - w_prev)) < WIND_TOL_MPS:
            break
    e = rhs - A @ sol
    # the sandwich with the Bartlett-weighted residual autocovariance (Newey-West), by FFT
    n_lag = min(int(WIND_LAG_S / log.dt_s), len(e) - 1)
    g = A * e[:, None]
    G = np.fft.rfft(g, n=2 * len(e), axis=0)
    lags = np.fft.irfft(G[:, :, None] * np.conj(G[:, None, :]), axis=0)[: n_lag + 1]  # sum_k g_k+l g_k^T
    wgt = 1.0 - np.arange(n_lag + 1) / (n_lag + 1)
    meat = lags[0] + np.einsum("l,lij->ij", wgt[1:], lags[1:] + lags[1:].transpose(0, 2, 1))
    inv = np.linalg.inv(A.T @ A)
    cov = np.zeros((3, 3))
    cov[np.ix_(cols, cols)] = inv @ meat @ inv
    return WindEstimate(w, cov, float(np.sqrt(np.mean(e**2))))


def excitation_steps(u: NDArray[np.float64], t_s: NDArray[np.float64], command_period_s: float,
                     floor_rad: float = STEP_FLOOR_RAD) -> NDArray[np.float64]:  # fmt: skip
    """The step part of a surface command: the sum of its jumps over one command sample larger
    than max(``floor_rad``, STEP_K x the robust spread of all such changes), held from each jump on.
    A 3-2-1-1 or a doublet (docs/identification-flight.md) is such steps; the autopilot's own
    feedback moves the command by < 0.2 deg per 5 ms sample on a light-turbulence sitl flight."""
    dt = float(t_s[1] - t_s[0])
    n = max(1, round(command_period_s / dt)) if command_period_s > 0 else 1
    du = np.zeros_like(u)
    du[n:] = u[n:] - u[:-n]
    spread = 1.4826 * float(np.median(np.abs(du[n:])))
    big = np.abs(du) > max(floor_rad, STEP_K * spread)
    # a jump spread over the n grid samples of one command period counts once, at its largest sample
    keep = np.zeros_like(big)
    idx = np.flatnonzero(big)
    for group in np.split(idx, np.flatnonzero(np.diff(idx) > n) + 1) if idx.size else []:
        keep[group[np.argmax(np.abs(du[group]))]] = True
    return np.cumsum(np.where(keep, du, 0.0))  # type: ignore[no-any-return]


def merged_side_windows(windows: Sequence[Window]) -> list[tuple[int, int]]:
    """The samples [k0, k1) of the aileron and rudder windows, overlapping ones joined
    (maneuvers.merge_overlapping)."""
    return [(w.k0, w.k1) for w in merge_overlapping(windows, SIDE_AXES)]


@dataclass(frozen=True)
class _Win:  # one window's transforms
    log: int
    sl: slice
    T: WindowTransform
    y: NDArray[np.complex128]
    fixed: NDArray[np.complex128]  # CY0, CYp, CYr, CYda, CYdr columns
    poly: NDArray[np.complex128]  # the window's polynomial columns
    inst: NDArray[np.complex128]  # the excitation's instruments (qbar S x the surface's steps, filtered)
    qS: NDArray[np.float64]
    freqs: NDArray[np.float64]


def _prepare(
    logs: Sequence[tuple[FlightLog, Sequence[Window]]],
    base: Airframe,
    servo: ServoModel,
    f_min_hz: float,
    f_max_hz: float,
    detrend_order: int,
) -> list[_Win]:
    S, m = base.area_m2, base.mass_kg
    out = []
    for li, (log, windows) in enumerate(logs):
        sig = body_signals(log, base)  # qbar, p^, r^ and the velocity's derivative form as the moment fits'
        qS = sig.qbar * S
        da = servo_response(log.inputs[:, 1], log.dt_s, servo)
        dr = servo_response(log.inputs[:, 3], log.dt_s, servo)
        steps = [
            servo_response(excitation_steps(log.inputs[:, j], log.t_s, log.command_period_s), log.dt_s, servo)
            for j in (1, 3)
        ]
        p_hat, r_hat, one = sig.hats["p_hat"], sig.hats["r_hat"], sig.hats["one"]
        for k0, k1 in merged_side_windows(windows):
            sl = slice(k0, k1)
            t = log.t_s[sl]
            f = window_frequencies_hz(float(t[-1] - t[0]), f_min_hz, f_max_hz)
            if f.size == 0:
                continue
            T = WindowTransform(t, f)
            if sig.accel is not None:
                y = m * T.of(sig.accel[sl, 1])
            else:  # f = v_b' + omega x v_b - R_bn g (equations' docstring)
                y = m * (T.of_derivative(sig.vel_b[sl, 1]) + T.of(sig.coriolis_minus_g[sl, 1]))
            q = qS[sl]
            fixed = np.stack([T.of(q * x[sl]) for x in (one, p_hat, r_hat, da, dr)], axis=1)
            x = 2.0 * (t - t[0]) / (t[-1] - t[0]) - 1.0  # Legendre polynomials on the window
            poly = np.stack([T.of(Legendre.basis(i)(x)) for i in range(detrend_order + 1)], axis=1)
            inst = np.stack([T.of(q * (z[sl] - z[sl][0])) / (1.0 + 1j * T.w * tau)
                             for z in steps for tau in INSTRUMENT_LAGS_S], axis=1)  # fmt: skip
            out.append(_Win(li, sl, T, y, fixed, poly, inst, q, f))
    if not out:
        raise IdentifyError("side force: no aileron or rudder maneuver window in the band")
    return out


def _design(
    wins: Sequence[_Win], betas: Sequence[NDArray[np.float64]]
) -> tuple[NDArray[np.complex128], NDArray[np.complex128], NDArray[np.complex128], NDArray[np.float64]]:
    """(y, X, Z, freqs): X's columns PARAMS then each window's polynomials; Z the instruments."""
    n_poly = wins[0].poly.shape[1]
    n_bins = sum(len(w.y) for w in wins)
    p = len(PARAMS)
    X = np.zeros((n_bins, p + n_poly * len(wins)), dtype=complex)
    Z = np.zeros((n_bins, wins[0].inst.shape[1]), dtype=complex)
    row = 0
    for j, w in enumerate(wins):
        n = len(w.y)
        X[row : row + n, 0] = w.fixed[:, 0]
        X[row : row + n, 1] = w.T.of(w.qS * betas[w.log][w.sl])
        X[row : row + n, 2:p] = w.fixed[:, 1:]
        X[row : row + n, p + n_poly * j : p + n_poly * (j + 1)] = w.poly
        Z[row : row + n] = w.inst
        row += n
    return np.concatenate([w.y for w in wins]), X, Z, np.concatenate([w.freqs for w in wins])


def _real(M: NDArray[np.complex128]) -> NDArray[np.float64]:
    """Complex columns as real rows [Re; Im] with complex coefficients: [z, j z] per column."""
    return np.block([[M.real, -M.imag], [M.imag, M.real]])  # type: ignore[no-any-return]


def _orth(M: NDArray[np.float64]) -> NDArray[np.float64]:  # a basis of M's column span
    U, sv, _ = np.linalg.svd(M, full_matrices=False)
    return U[:, sv > sv[0] * 1e-10]  # type: ignore[no-any-return]


def _k_class(y: NDArray[np.complex128], X: NDArray[np.complex128], Z: NDArray[np.complex128],
             freqs: NDArray[np.float64], liml: bool,
             weights: NDArray[np.float64] | None = None) -> Fit:  # fmt: skip
    """LIML (``liml``) or two-stage least squares on the stacked real and imaginary rows, the
    bins weighted by ``weights``, with the coloured-residual sandwich (module docstring)."""
    endog = [PARAMS.index(k) for k in ENDOGENOUS]
    exog = [i for i in range(X.shape[1]) if i not in endog]
    w = np.ones(len(y)) if weights is None else weights
    w2 = np.concatenate([w, w])
    A = np.concatenate([X.real, X.imag]) * w2[:, None]
    b = np.concatenate([y.real, y.imag]) * w2
    U = _orth(np.concatenate([_real(Z * w[:, None]), A[:, exog]], axis=1))
    P_A = U @ (U.T @ A)  # the regressors projected on the instruments
    k = 1.0
    if liml:  # a regressor inside the instruments' span is its own instrument (exogenous)
        out = np.linalg.norm(A - P_A, axis=0) > 1e-8 * np.linalg.norm(A, axis=0)
        en = [i for i in endog if out[i]]
        Yv = np.concatenate([b[:, None], A[:, en]], axis=1)
        U1 = _orth(A[:, [i for i in range(A.shape[1]) if i not in en]])
        MZ, M1 = Yv - U @ (U.T @ Yv), Yv - U1 @ (U1.T @ Yv)
        k = float(np.min(np.linalg.eigvals(np.linalg.solve(Yv.T @ MZ, Yv.T @ M1)).real))
    Ak = A - k * (A - P_A)  # (I - k M_Z) A
    inv = np.linalg.pinv(Ak.T @ A)
    theta = inv @ (Ak.T @ b)
    e = b - A @ theta  # the structural residual
    n = len(y)
    ec = e[:n] + 1j * e[n:]
    dof = max(2 * n - A.shape[1], 1)
    S = smoothed_spectrum(freqs, np.abs(ec) ** 2 / 2.0, SPECTRUM_BAND_HZ) * 2 * n / dof
    meat = (Ak[:n].T * S) @ Ak[:n] + (Ak[n:].T * S) @ Ak[n:]
    cov = inv @ meat @ inv.T
    s2 = float(np.sum(e**2)) / dof
    ss = float(np.sum(np.abs((y - y.mean()) * w) ** 2))
    r2 = 1.0 - float(np.sum(e**2)) / ss if ss > 0 else float("nan")
    return Fit(theta, cov, s2 * inv @ (Ak.T @ Ak) @ inv.T, ec, r2, dof, float(S.max() / max(S.min(), 1e-300)))


def _solve(wins: Sequence[_Win], betas: Sequence[NDArray[np.float64]], method: str) -> Fit:
    y, X, Z, freqs = _design(wins, betas)
    if method == "ols":
        return fit_complex(y, X, freqs)
    if method not in METHODS:
        raise IdentifyError(f"side force: method {method!r}: choose from {', '.join(METHODS)}")
    if not np.any(Z):
        raise IdentifyError(
            "side force: no step in the aileron or rudder commands of the maneuver windows (the "
            "instruments are a 3-2-1-1's or a doublet's jumps: docs/identification-flight.md)"
        )
    liml = method == "liml"
    first = _k_class(y, X, Z, freqs, liml)  # unweighted, for the residual spectrum
    S = smoothed_spectrum(freqs, np.abs(first.residual) ** 2 / 2.0, SPECTRUM_BAND_HZ)
    return _k_class(y, X, Z, freqs, liml, 1.0 / np.sqrt(np.maximum(S, S.max() * 1e-12)))


def side_force_fit(
    logs: Sequence[tuple[FlightLog, Sequence[Window]]],
    base: Airframe,
    servo: ServoModel,
    betas_rad: Sequence[NDArray[np.float64]],
    f_min_hz: float = F_MIN_HZ,
    f_max_hz: float = F_MAX_HZ,
    detrend_order: int = DETREND_ORDER,
    method: str = "liml",
) -> Fit:
    """The side-force fit (PARAMS, then the polynomials) with ``betas_rad`` per log for beta (a
    simulation's true beta: the method's error apart from beta_k's gust)."""
    return _solve(_prepare(logs, base, servo, f_min_hz, f_max_hz, detrend_order), betas_rad, method)


def identify_sideslip(
    logs: Sequence[tuple[FlightLog, Sequence[Window]]],
    base: Airframe,
    servo: ServoModel,
    f_min_hz: float = F_MIN_HZ,
    f_max_hz: float = F_MAX_HZ,
    detrend_order: int = DETREND_ORDER,
    method: str = "liml",
) -> SideslipResult:
    """CYb and the side-force derivatives from the logs' aileron and rudder windows with each
    log's kinematic sideslip (module docstring). ``method``: liml, 2sls or ols (the last two for
    comparison: both biased by the gust, see the module docstring)."""
    wins = _prepare(logs, base, servo, f_min_hz, f_max_hz, detrend_order)
    winds = tuple(estimate_wind(log) for log, _ in logs)

    def fit_with(ws: Sequence[NDArray[np.float64]]) -> Fit:
        betas = [kinematic_flow_angles(log, w)[1] for (log, _), w in zip(logs, ws, strict=True)]
        return _solve(wins, betas, method)

    fit = fit_with([w.wind_ned_mps for w in winds])
    i = PARAMS.index("CYb")
    var_wind = 0.0
    ws0 = [w.wind_ned_mps for w in winds]
    for li, we in enumerate(winds):  # each log's wind, to first order
        grad = np.zeros(3)
        for k in np.flatnonzero(np.diag(we.cov_ned_mps2)):
            d = WIND_STEP_MPS * np.eye(3)[k]
            up = fit_with([x + d if j == li else x for j, x in enumerate(ws0)]).theta[i]
            dn = fit_with([x - d if j == li else x for j, x in enumerate(ws0)]).theta[i]
            grad[k] = (up - dn) / (2 * WIND_STEP_MPS)
        var_wind += float(grad @ we.cov_ned_mps2 @ grad)
    p, cyb_var = len(PARAMS), float(fit.cov[i, i])  # positional: SideslipResult's field order
    return SideslipResult(
        float(fit.theta[i]), float(np.sqrt(cyb_var + var_wind)), float(np.sqrt(cyb_var)),
        float(np.sqrt(var_wind)), PARAMS, fit.theta[:p].copy(), fit.cov[:p, :p].copy(), fit.r_squared,
        float(fit.colour_factor[i]), winds, len(wins), sum(len(w.y) for w in wins), method,
    )  # fmt: skip
