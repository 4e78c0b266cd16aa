"""The moment equations identification fits, in the frequency domain, free of the gusts.

The wind is unknown and turbulent, so the flow angles alpha and beta are not measured (a
reconstruction from GNSS velocity minus a per-leg wind differs from the true alpha by the gust's
w / V: 2.2 deg RMS in light sitl turbulence, while the 3-2-1-1 moves the true alpha 0.5 deg).
What *is* measured, gusts included, is the aerodynamic force: the specific force f (body axes)
is the exact derivative of the body velocity (Eq. (1)'s translational equations)

    f = v_b' + omega x v_b - R_bn g_ned,         v_b = R_bn v_ned,

and the accelerometer measures it directly (preferred when logged: the derivative form is a
difference of large terms for the small lateral force, and its errors attenuate Clb / CYb by
~10 % on a light-turbulence sitl flight). The force coefficients C_Z = m f_z / (qbar S),
C_Y = m f_y / (qbar S) stand in for alpha and beta: the force is the flow-angle sensor. With the
moments from Euler's equation M = I omega' + omega x I omega (I: the base's inertia tensor):

pitch  M_y = k (c m f_z) + qbar S c [Cm0' + Cmq' q^ + Cmde' de] + b_w,       k = Cma / CZa
roll   M_x = kl (b m f_y) + qbar S b [Cl0' + Clp' p^ + Clr' r^ + Clda' da + Cldr' dr] + b_w,
                                                                        kl = Clb / CYb
yaw    M_z = rho M_x + qbar S b [Cn0' + Cnp' p^ + Cnr' r^ + Cnda' da + Cndr' dr] + b_w,
                                                                        rho = Cnb / Clb

(b_w a bias per window, for what is constant over it: propeller moments; p^ = p b / 2V,
q^ = q c / 2V, r^ = r b / 2V with V the pitot's airspeed). The constants Cm0' = Cm0 - k CZ0,
... multiply qbar, which the gusts move by +-10 % in light turbulence: a per-window constant
alone would leave that in the residual, and k takes up part of it (11 % low on a light-
turbulence sitl flight without the term).
Substituting alpha = (C_Z - CZ0 - CZq q^ - CZde de) / CZa into C_m (Eq. (11)) and beta likewise
into C_l, then C_l into C_n, gives the primed coefficients: Cmq = Cmq' + k CZq, Cmde = Cmde' +
k CZde, Cma = k CZa; Clp = Clp' + kl CYp, ..., Clb = kl CYb; Cnr = Cnr' + rho Clr, ...,
Cnb = rho Clb. The force derivatives (CZa, CZq, CZde, CYb, CYp, ...) are the base airframe's,
taken as the effective derivatives of its aerodynamic model at trim (so a schema-2 file's lift
and drag terms count); their sigma enters every converted coefficient's sigma. A roll-moment
term the base's model does not have (schema 1: Clr, Cldr) is exactly 0 in the conversion.

Noisy regressors: the pitot's airspeed scales every qbar column (qbar = rho V^2 / 2, the hats
c / 2V) and the gyros' rates are the hats; their white noise biases the fit towards zero
(regression's errors in variables). Each window's N = E[dX^H dX] per bin, to first order:

    N_ij = sum_s S_s sum_t h_is(t) h_js(t) dt^2 / dt,      h_is = d column_i(t) / d signal_s(t),

(S_s the noise's two-sided spectral density at low frequency, s = V, p, q, r; for the qbar
columns h_iV = 2 qbar L / V x the regressor (1, dT, surface) and qbar L / V x the hat, for a
hat h_iw = qbar L len / 2V), summed over the window's bins. S_s is measured on the log
(sensor_noise_psd): the level of the stream's spectrum in NOISE_BAND x its sample rate, above
the aircraft's motion (light sitl turbulence: 5-15 % of the noise's level there), through the
linear interpolation onto the grid (sinc^4) when the stream is slower than the grid. Not
corrected (their effect measured below 0.1 %): the accelerometer in the ratio column (its
spectrum is the surfaces' motion up to the control rate, not noise) and the yaw ratio column
M_x (the gyros' derivative).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter, lfilter_zi, welch

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe
from offline_synth.dynamics import R_ned_from_body, aero_coefficients
from offline_synth.identify.flight_log import FlightLog
from offline_synth.identify.fourier import WindowTransform, window_frequencies_hz
from offline_synth.identify.maneuvers import Window, merge_overlapping

# effective force derivatives of the base model: (force index in aero_coefficients, variable)
FORCE_DERIVATIVES = ("CZ_a", "CZ_q", "CZ_de", "CY_b", "CY_p", "CY_r", "CY_da", "CY_dr")
EQUATION_AXES = {
    "pitch": ("elevator", "throttle"),
    "roll": ("aileron", "rudder"),
    "yaw": ("aileron", "rudder"),
}
# (parameter name, regressor) of each equation after the ratio parameter
REGRESSORS = {
    "pitch": ("one", "q_hat", "de"),
    "roll": ("one", "p_hat", "r_hat", "da", "dr"),
    "yaw": ("one", "p_hat", "r_hat", "da", "dr"),
}
RATIO = {"pitch": "k_m", "roll": "k_l", "yaw": "k_n"}
HAT_RATE = {"p_hat": 0, "q_hat": 1, "r_hat": 2}  # the gyro axis of each non-dimensional rate
NOISE_BAND = (0.15, 0.3)  # x the stream's sample rate: where a stream's spectrum is its noise's
NOISE_SOURCES = ("V", "p", "q", "r")


@dataclass(frozen=True)
class EquationData:
    """One equation's stacked complex data: y = X theta (+ a bias per window)."""

    name: str
    y: NDArray[np.complex128]
    X: NDArray[np.complex128]  # (n_bins, n_params): ratio, regressors, then one bias per window
    params: tuple[str, ...]
    freqs_hz: NDArray[np.float64]
    n_windows: int
    noise: NDArray[np.float64] | None = None  # N = E[dA^T dA] of the regressors (module docstring)


def effective_force_derivatives(
    af: Airframe, theta: NDArray[np.float64], alpha_rad: float
) -> NDArray[np.float64]:
    """FORCE_DERIVATIVES of the aerodynamic model at (alpha, beta = 0, rates 0), by central
    differences (exact for the terms linear in each variable)."""
    h = 1e-4

    def c(
        a: float = 0.0,
        b: float = 0.0,
        p: float = 0.0,
        q: float = 0.0,
        r: float = 0.0,
        da: float = 0.0,
        de: float = 0.0,
        dr: float = 0.0,
    ) -> NDArray[np.float64]:
        return np.asarray(aero_coefficients(alpha_rad + a, b, p, q, r, [0.0, da, de, dr], theta), dtype=float)

    def d(i: int, **kw: float) -> float:
        k, v = next(iter(kw.items()))
        return float((c(**{k: v})[i] - c(**{k: -v})[i]) / (2 * v))

    return np.array(
        [d(2, a=h), d(2, q=h), d(2, de=h), d(1, b=h), d(1, p=h), d(1, r=h), d(1, da=h), d(1, dr=h)]
    )


def force_derivative_cov(af: Airframe, alpha_rad: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(mean, covariance) of the effective force derivatives under the base's coefficient sigmas
    (the derivatives are linear in theta: the Jacobian by unit differences is exact)."""
    th = af.theta_mean
    mean = effective_force_derivatives(af, th, alpha_rad)
    J = np.zeros((mean.size, th.size))
    for i in range(th.size):
        e = th.copy()
        e[i] += 1.0
        J[:, i] = effective_force_derivatives(af, e, alpha_rad) - mean
    return mean, J @ np.diag(af.theta_std**2) @ J.T


@dataclass(frozen=True)
class ServoModel:
    """The path from a logged surface command to the surface: a first-order lag ``tau_s``
    (tau d' + d = u) after a pure delay ``delay_s``. The delay takes what a lag cannot: the
    command's sample-and-hold (half a sample), the autopilot's output latency and any offset
    between the command's and the IMU's time stamps; with only a lag, a 40 ms servo behind a
    10 ms hold biases Cm* by 8-18 % on the model's own flight (measured). ``backlash_rad``: the
    width of a dead band (hysteresis) the surface sits in until the command leaves it, as a
    linkage's free play or JSBSim's ``<hysteresis_width>`` (2 deg on the shipped Rascal110:
    without it the fitted control and damping derivatives come out at about half the
    aircraft's)."""

    tau_s: float = 0.0
    delay_s: float = 0.0
    backlash_rad: float = 0.0


def backlash(x: NDArray[np.float64], width: float) -> NDArray[np.float64]:
    """The play operator of width ``width``: y follows x only when x leaves [y - w/2, y + w/2]."""
    h = 0.5 * width
    out = np.empty_like(x)
    y = float(x[0])
    for i, v in enumerate(x.tolist()):
        if v - y > h:
            y = v - h
        elif y - v > h:
            y = v + h
        out[i] = y
    return out


def servo_response(x: NDArray[np.float64], dt: float, servo: ServoModel) -> NDArray[np.float64]:
    """The surface of command samples ``x`` through ``servo``: the lag by the bilinear (Tustin)
    discretization of 1 / (1 + tau s) (no delay of its own at low frequency; its phase is the
    continuous lag's within 1 % below 0.1 of the sample rate), from rest at x[0]; then the delay
    by linear interpolation (the first sample held before the log starts); then the backlash."""
    y = x
    if servo.tau_s > 0.0:
        k = 2.0 * servo.tau_s / dt
        b_, a_ = [1.0 / (1.0 + k), 1.0 / (1.0 + k)], [1.0, (1.0 - k) / (1.0 + k)]
        y, _ = lfilter(b_, a_, x, zi=lfilter_zi(b_, a_) * x[0])
    if servo.delay_s > 0.0:
        n = np.arange(len(y), dtype=float)
        y = np.interp(n - servo.delay_s / dt, n, y)
    if servo.backlash_rad > 0.0:
        y = backlash(y, servo.backlash_rad)
    return y  # type: ignore[no-any-return]


SURFACES = ("da", "de", "dr")


@dataclass(frozen=True)
class BodySignals:
    """Per-log time series the equations are built from (body axes)."""

    vel_b: NDArray[np.float64]  # (n, 3) body velocity, m/s
    coriolis_minus_g: NDArray[np.float64]  # (n, 3) omega x v_b - R_bn g, m/s^2
    omega: NDArray[np.float64]  # (n, 3)
    gyro_term: NDArray[np.float64]  # (n, 3) omega x I omega, N m
    qbar: NDArray[np.float64]  # (n,) Pa
    hats: dict[str, NDArray[np.float64]]  # one, p_hat, q_hat, r_hat, dT, and the surface commands
    accel: NDArray[np.float64] | None  # (n, 3) the accelerometer's specific force, if logged
    noise_psd: dict[str, float] | None = None  # NOISE_SOURCES' spectral densities (sensor_noise_psd)


def noise_psd(x: NDArray[np.float64], dt_s: float, period_s: float) -> float:
    """The two-sided low-frequency spectral density (unit^2 s) of the white noise on a stream
    sampled every ``period_s`` and put on the ``dt_s`` grid: the median-averaged Welch spectrum
    over NOISE_BAND x the stream's rate, divided by the linear interpolation's sinc^4 (period >
    1.5 grid steps; a stream on the grid's own rate is white there); 0 when the band is not
    below the grid's Nyquist frequency."""
    T = max(period_s, dt_s)
    lo, hi = NOISE_BAND[0] / T, NOISE_BAND[1] / T
    nper = min(len(x), 512)
    if hi > 0.5 / dt_s or nper < 64:
        return 0.0
    f, P = welch(x, fs=1.0 / dt_s, nperseg=nper, detrend="linear", average="median")
    m = (f >= lo) & (f <= hi)
    if not m.any():
        return 0.0
    resp = np.sinc(f[m] * T) ** 4 if T > 1.5 * dt_s else np.ones(int(m.sum()))
    return float(np.mean(P[m] / resp) / 2.0)  # welch is one-sided


def sensor_noise_psd(log: FlightLog) -> dict[str, float]:
    """NOISE_SOURCES' spectral densities on ``log`` (airspeed, the three gyro rates)."""
    dt = log.dt_s
    out = {"V": noise_psd(log.airspeed_mps, dt, log.airspeed_period_s)}
    for k, j in (("p", 0), ("q", 1), ("r", 2)):
        out[k] = noise_psd(log.rates_radps[:, j], dt, log.rates_period_s)
    return out


def body_signals(log: FlightLog, af: Airframe) -> BodySignals:
    """The equations' signals of ``log`` (the surfaces as commanded: see PreparedEquation)."""
    R = R_ned_from_body(*log.euler_rad.T).transpose(2, 0, 1)  # Eq. (5), stacked (n, 3, 3)
    vel_b = np.einsum("kji,kj->ki", R, log.vel_ned_mps)
    g_b = np.einsum("kji,j->ki", R, np.array([0.0, 0.0, af.trim.gravity_mps2]))
    w = log.rates_radps
    I = af.inertia_kg_m2
    V = np.maximum(log.airspeed_mps, 1.0)
    qbar = 0.5 * af.trim.rho_kg_m3 * V**2
    hats = {
        "p_hat": w[:, 0] * af.span_m / (2 * V),
        "q_hat": w[:, 1] * af.chord_m / (2 * V),
        "r_hat": w[:, 2] * af.span_m / (2 * V),
        "c_over_2V": af.chord_m / (2 * V),
        "dT": log.inputs[:, 0],
        "one": np.ones(len(V)),
        "da": log.inputs[:, 1],
        "de": log.inputs[:, 2],
        "dr": log.inputs[:, 3],
    }
    acc, psd = log.accel_frd_mps2, sensor_noise_psd(log)
    return BodySignals(vel_b, np.cross(w, vel_b) - g_b, w, np.cross(w, w @ I.T), qbar, hats, acc, psd)


@dataclass(frozen=True)
class _PreparedWindow:
    log: int
    sl: slice
    transform: WindowTransform
    y: NDArray[np.complex128]
    fixed: NDArray[np.complex128]  # ratio, then the non-surface regressors (REGRESSORS order)
    bias: NDArray[np.complex128]
    qbar_L: NDArray[np.float64]  # qbar S L over the window (the surfaces' factor)
    freqs_hz: NDArray[np.float64]
    # (S_s, h_s): each noise source's density and the fixed columns' sensitivities (n_reg, n);
    # the airspeed's first (its surface rows are filled in by data)
    noise: tuple[tuple[float, NDArray[np.float64]], ...] = ()
    dcol_dV: NDArray[np.float64] | None = None  # 2 qbar S L / V: a surface column's d/dV per rad


@dataclass(frozen=True)
class PreparedEquation:
    """One equation's windows transformed once; :meth:`data` adds the surfaces through a servo
    model (the only part that changes while the servo model is searched)."""

    name: str
    windows: tuple[_PreparedWindow, ...]
    regs: tuple[str, ...]  # REGRESSORS[name], plus "ad_hat" in pitch when the base has Cmad

    def data(self, surfaces: Sequence[dict[str, NDArray[np.float64]]]) -> EquationData:
        """The stacked equation with ``surfaces[log][name]``, the surface deflections of each log."""
        regs = self.regs
        n_reg = 1 + len(regs)
        nw = len(self.windows)
        n_bins = sum(len(w.y) for w in self.windows)
        X = np.zeros((n_bins, n_reg + nw), dtype=complex)
        row = 0
        for j, w in enumerate(self.windows):
            n = len(w.y)
            k = 0
            X[row : row + n, 0] = w.fixed[:, 0]
            for i, r in enumerate(regs):
                if r in SURFACES:
                    X[row : row + n, 1 + i] = w.transform.of(w.qbar_L * surfaces[w.log][r][w.sl])
                else:
                    k += 1
                    X[row : row + n, 1 + i] = w.fixed[:, k]
            X[row : row + n, n_reg + j] = w.bias
            row += n
        params = (RATIO[self.name], *(f"{self.name}:{r}" for r in regs), *(f"bias{j}" for j in range(nw)))
        y = np.concatenate([w.y for w in self.windows])
        fs = np.concatenate([w.freqs_hz for w in self.windows])
        return EquationData(self.name, y, X, params, fs, nw, self._noise(surfaces, n_reg + nw))

    def _noise(self, surfaces: Sequence[dict[str, NDArray[np.float64]]], n_cols: int) -> NDArray[np.float64]:
        """N = E[dA^T dA] over the windows' bins (module docstring), (n_cols, n_cols)."""
        N = np.zeros((n_cols, n_cols))
        for w in self.windows:
            for k, (psd, h) in enumerate(w.noise):
                if psd <= 0.0:
                    continue
                if k == 0 and w.dcol_dV is not None:  # the airspeed: the surface columns' rows
                    h = h.copy()
                    for i, r in enumerate(self.regs):
                        if r in SURFACES:
                            h[1 + i] = w.dcol_dV * surfaces[w.log][r][w.sl]
                m = h.shape[0]
                N[:m, :m] += len(w.y) * psd * (h @ h.T) * w.transform.dt
        return N


def prepare_equation(
    name: str,
    logs: Sequence[tuple[FlightLog, BodySignals, list[Window]]],
    af: Airframe,
    f_min_hz: float,
    f_max_hz: float,
) -> PreparedEquation | None:
    """The equation's windows (those of its axes), transformed; None without any."""
    axes = EQUATION_AXES[name]
    regs = REGRESSORS[name]
    if name == "pitch" and (af.propulsion.thrust_angle_rad != 0.0 or af.propulsion.thrust_offset_m[2] != 0.0):
        regs = (*regs, "dT")  # the thrust's own pitching moment (an offset or tilted thrust line)
    if name == "pitch" and any(co.name == "Cmad" and co.declared for co in af.coefficients):
        regs = (*regs, "ad_hat")
    I = af.inertia_kg_m2
    S, c, b, m = af.area_m2, af.chord_m, af.span_m, af.mass_kg
    out = []
    for li, (log, sig, windows) in enumerate(logs):
        for win in merge_overlapping(windows, axes):  # the same samples once
            sl = slice(win.k0, win.k1)
            t = log.t_s[sl]
            f = window_frequencies_hz(float(t[-1] - t[0]), f_min_hz, f_max_hz)
            if f.size == 0:
                continue
            T = WindowTransform(t, f)
            M = (T.of_derivative(sig.omega[sl]) @ I.T) + T.of(sig.gyro_term[sl])  # FT of I w' + w x I w
            if sig.accel is not None:  # the accelerometer's specific force
                spec = T.of(sig.accel[sl])
            else:  # f = v_b' + omega x v_b - R_bn g, the derivative transformed exactly
                spec = T.of_derivative(sig.vel_b[sl]) + T.of(sig.coriolis_minus_g[sl])
            if name == "pitch":
                y, ratio, L = M[:, 1], c * m * spec[:, 2], S * c
            elif name == "roll":
                y, ratio, L = M[:, 0], b * m * spec[:, 1], S * b
            else:
                y, ratio, L = M[:, 2], M[:, 0], S * b
            qL = sig.qbar[sl] * L
            cols = [ratio]
            for r in regs:
                if (
                    r == "ad_hat"
                ):  # Cmad alpha_dot c / 2V, alpha_dot = C_Z' / CZa: (Cmad / CZa) c m f_z' c / 2V
                    cols.append(_alpha_dot_column(T, sig, sl, c * m, ratio))
                elif r not in SURFACES:
                    cols.append(T.of(qL * sig.hats[r][sl]))
            fixed = np.stack(cols, axis=1)
            V = np.maximum(log.airspeed_mps[sl], 1.0)  # as body_signals
            noise = _noise_sensitivities(sig, sl, regs, qL, V, c, b)
            ones = T.of(np.ones(len(t)))
            out.append(_PreparedWindow(li, sl, T, y, fixed, ones, qL, f, noise, 2.0 * qL / V))
    return PreparedEquation(name, tuple(out), regs) if out else None


def _noise_sensitivities(
    sig: BodySignals, sl: slice, regs: Sequence[str], qL: NDArray[np.float64], V: NDArray[np.float64],
    chord_m: float, span_m: float,
) -> tuple[tuple[float, NDArray[np.float64]], ...]:  # fmt: skip
    """(S_s, h_s) per NOISE_SOURCES (the airspeed first): d column / d signal over the window, the
    ratio column's row and the surfaces' rows 0 (module docstring); () without the densities."""
    if sig.noise_psd is None:
        return ()
    n = sl.stop - sl.start
    hV = np.zeros((1 + len(regs), n))
    hw = {k: np.zeros((1 + len(regs), n)) for k in "pqr"}
    for i, r in enumerate(regs):
        if r in ("one", "dT"):  # qbar L x: d/dV = 2 qbar L / V x
            hV[1 + i] = 2.0 * qL / V * sig.hats[r][sl]
        elif r in HAT_RATE:  # qbar L w len / 2V: d/dV = qbar L / V x hat, d/dw = qbar L len / 2V
            hV[1 + i] = qL / V * sig.hats[r][sl]
            hw["pqr"[HAT_RATE[r]]][1 + i] = qL * (chord_m if r == "q_hat" else span_m) / (2.0 * V)
    return ((sig.noise_psd["V"], hV), *((sig.noise_psd[k], hw[k]) for k in "pqr"))


def _alpha_dot_column(T: WindowTransform, sig: BodySignals, sl: slice, cm: float,
                      ratio: NDArray[np.complex128]) -> NDArray[np.complex128]:  # fmt: skip
    """FT of c m f_z' (c / 2V): with the accelerometer, the exact transform of the derivative of
    c m f_z (c / 2V) (the dV/dt part it adds is second order); without it, j w times the ratio
    column at the window's mean c / 2V."""
    half_chord_time = sig.hats["c_over_2V"][sl]
    if sig.accel is not None:
        return T.of_derivative(cm * sig.accel[sl, 2] * half_chord_time)
    out: NDArray[np.complex128] = np.asarray(
        1j * T.w * ratio * float(np.mean(half_chord_time)), dtype=complex
    )
    return out


# ---- the conversion to the airframe's coefficients --------------------------------------------
def convert(est: dict[str, float], fd: dict[str, float], declared: set[str]) -> dict[str, float]:
    """Airframe coefficients from the equations' parameters ``est`` and the base's effective force
    derivatives ``fd`` (module docstring). Only the coefficients the equations fitted are returned."""
    out: dict[str, float] = {}
    if "k_m" in est:
        k = est["k_m"]
        out["Cma"] = k * fd["CZ_a"]
        out["Cmq"] = est["pitch:q_hat"] + k * fd["CZ_q"]
        out["Cmde"] = est["pitch:de"] + k * fd["CZ_de"]
        if "pitch:ad_hat" in est:
            out["Cmad"] = est["pitch:ad_hat"] * fd["CZ_a"]
    if "k_l" in est:
        kl = est["k_l"]
        out["Clb"] = kl * fd["CY_b"]
        out["Clp"] = est["roll:p_hat"] + kl * fd["CY_p"]
        out["Clr"] = est["roll:r_hat"] + kl * fd["CY_r"]
        out["Clda"] = est["roll:da"] + kl * fd["CY_da"]
        out["Cldr"] = est["roll:dr"] + kl * fd["CY_dr"]
    if "k_n" in est and "k_l" in est:
        rho = est["k_n"]
        clr = out["Clr"] if "Clr" in declared else 0.0
        cldr = out["Cldr"] if "Cldr" in declared else 0.0
        out["Cnb"] = rho * out["Clb"]
        out["Cnp"] = est["yaw:p_hat"] + rho * out["Clp"]
        out["Cnr"] = est["yaw:r_hat"] + rho * clr
        out["Cnda"] = est["yaw:da"] + rho * out["Clda"]
        out["Cndr"] = est["yaw:dr"] + rho * cldr
    return {k: v for k, v in out.items() if k in COEFFICIENT_NAMES}
