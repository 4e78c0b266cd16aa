"""identify: logs -> the airframe's coefficients with honest sigmas (issue #16).

1. read each log through the runtime's decoders (flight_log), find its maneuver windows
   (maneuvers);
2. per moment equation (pitch, roll, yaw: equations), stack the windows' Fourier bins in
   [f_min, f_max] and fit by complex least squares with the coloured-residual covariance
   (regression);
3. convert the fitted parameters to the airframe's coefficients with the base's force
   derivatives (equations.convert); each converted sigma by the delta method, over the fits'
   covariances and the base's force-derivative covariance (finite differences: the conversion
   is a sum of products);
4. the axial force balance on every block of steady or manoeuvring flight (axial): the drag's
   constant (CX0, or CD0 for a lift/drag file) and the thrust's scale k_T (the propulsion fit),
   with the base's propulsion model's shape, about the lift constant (CZ0 or CL0) that the
   stand-in alpha's offset from the flight path's gives (incidence); CYb from the side-force
   equation with the kinematic sideslip (sideslip), before step 3 so that Clb and Cnb carry it;
5. a coefficient is *identified* when the flight's sigma is below the base's: otherwise the
   log holds less information on it than the base file did, and it keeps its base mean and
   sigma, with the reason. The other force derivatives (CZa, the CX alpha terms, the CY
   rate and control terms) and the moments' constants keep their base values.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe
from offline_synth.errors import IdentifyError
from offline_synth.identify.axial import AxialFit, fit_axial, offset_target
from offline_synth.identify.equations import (
    FORCE_DERIVATIVES,
    BodySignals,
    PreparedEquation,
    ServoModel,
    body_signals,
    convert,
    force_derivative_cov,
    prepare_equation,
    servo_response,
)
from offline_synth.identify.flight_log import FlightLog, read_flight_log
from offline_synth.identify.incidence import IncidenceFit, fit_incidence
from offline_synth.identify.maneuvers import (
    BUSY_RAD,
    ManeuverConfig,
    Window,
    busy_spread,
    find_windows,
    segment_windows,
)
from offline_synth.identify.regression import Fit, fit_complex
from offline_synth.identify.sideslip import F_MAX_HZ as SIDESLIP_F_MAX_HZ
from offline_synth.identify.sideslip import SideslipResult, identify_sideslip
from offline_synth.trim import trim

# servo groupings: group -> (its equations, its surfaces). "joint": one servo model for every
# surface; "per-axis": the elevator's and the aileron and rudder's apart
SERVO_GROUPINGS: dict[str, dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "joint": {"surfaces": (("pitch", "roll", "yaw"), ("da", "de", "dr"))},
    "per-axis": {"elevator": (("pitch",), ("de",)), "aileron_rudder": (("roll", "yaw"), ("da", "dr"))},
}
TAU_GRID_S = np.arange(0.0, 0.1201, 0.01)
DELAY_GRID_S = np.arange(0.0, 0.0301, 0.005)
MIN_RATE_FACTOR = 5.0  # every stream at >= 5 x the band's top (2 Hz: 10 Hz)
CORRELATION_REPORTED = 0.95  # the shared servo timing correlates every estimate by ~0.9
MIN_R_SQUARED = 0.8  # an equation that explains less of the measured moment identifies nothing
# the side-force fit's least R^2: 0.29-0.90 on 40 sitl flights (the gust stays in its residual);
# JSBSim's Rascal110 in its own rotational (Milspec) turbulence: -0.11
SIDE_MIN_R_SQUARED = 0.2
BACKLASH_GRID_RAD = np.radians(np.arange(0.0, 3.01, 0.5))
SERVO_UNITS = (1e-3, 1e-3, 1e-3)  # s, s, rad: the servo search's scale (1 ms, 1 ms, 1 mrad)
SERVO_SIGMA_CAP = 10.0  # the largest sigma of a servo-model direction, in SERVO_UNITS (a flat likelihood)


@dataclass(frozen=True)
class IdentifyConfig:
    f_min_hz: float = 0.1
    f_max_hz: float = 2.0
    rate_hz: float = 200.0  # the grid every stream is put on (sitl's identify streams: 200 Hz)
    servo: ServoModel | None = None  # the surfaces' lag and delay; None: estimated per group
    servo_grouping: str = "joint"  # SERVO_GROUPINGS
    maneuvers: ManeuverConfig = field(default_factory=ManeuverConfig)


@dataclass(frozen=True)
class ServoFit:
    """A servo group's model and its covariance over (tau, delay, backlash) (zero when given)."""

    model: ServoModel
    cov: NDArray[np.float64]

    @property
    def sigma(self) -> tuple[float, float, float]:
        d = np.sqrt(np.diag(self.cov))
        return float(d[0]), float(d[1]), float(d[2])


@dataclass(frozen=True)
class CoefficientResult:
    name: str
    estimate: float
    sigma: float
    identified: bool
    base_mean: float
    base_sigma: float
    reason: str
    fitted: float | None = None  # the flight's value (before the base was kept), if fitted
    fitted_sigma: float | None = None


@dataclass(frozen=True)
class EquationResult:
    name: str
    params: tuple[str, ...]
    fit: Fit
    n_windows: int
    n_bins: int


@dataclass(frozen=True)
class IdentifyResult:
    coefficients: dict[str, CoefficientResult]
    equations: dict[str, EquationResult]
    logs: tuple[tuple[str, float, int], ...]  # (path, duration s, windows)
    windows: tuple[tuple[str, str, float, float], ...]  # (path, axis, start s, end s)
    correlations: tuple[tuple[str, str, float], ...]  # |r| >= CORRELATION_REPORTED, identified coefficients
    base: Airframe
    config: IdentifyConfig
    servo: dict[str, ServoFit]  # per group of SERVO_GROUPINGS[config.servo_grouping]
    axial: AxialFit | None = None  # the axial force balance (CX0 or CD0, the thrust scale)
    thrust_scale: ThrustScale | None = None
    incidence: IncidenceFit | None = None  # the lift's constant (CZ0 or CL0)
    sideslip: SideslipResult | None = None  # the side-force fit (CYb)


@dataclass(frozen=True)
class ThrustScale:
    """The propulsion fit: the base's thrust times ``scale`` (written to the file when
    ``written``; its sigma only in the header and report: the schema's propulsion is certain)."""

    scale: float
    sigma: float
    written: bool
    reason: str


Progress = Callable[[str], None]


def _read(
    paths: Sequence[str], base: Airframe, cfg: IdentifyConfig, progress: Progress | None
) -> list[tuple[FlightLog, list[Window]]]:
    logs = []
    for p in paths:
        if progress is not None:
            progress(f"reading {p}")
        logs.append(read_flight_log(p, base.actuators, cfg.rate_hz, MIN_RATE_FACTOR * cfg.f_max_hz))
    return _with_windows(logs, cfg)


def _with_windows(logs: Sequence[FlightLog], cfg: IdentifyConfig) -> list[tuple[FlightLog, list[Window]]]:
    """Each log's maneuver windows; an axis group with fewer than two whose inputs are busy
    (maneuvers.busy_spread >= BUSY_RAD) takes the whole log instead (segment_windows)."""
    out = []
    for log in logs:
        ws = find_windows(log.t_s, log.inputs, cfg.maneuvers)
        for axes, cols in ((("elevator",), (2,)), (("aileron", "rudder"), (1, 3))):
            if sum(w.axis in axes for w in ws) >= 2:
                continue
            if max(busy_spread(log.t_s, log.inputs[:, j], cfg.maneuvers) for j in cols) >= BUSY_RAD:
                ws = [w for w in ws if w.axis not in axes] + segment_windows(log.t_s, axes[0])
        out.append((log, sorted(ws, key=lambda w: w.k0)))
    if not any(w for _, w in out):
        raise IdentifyError(
            f"{', '.join(log.path for log in logs)}: no excitation: no maneuver found (every input stays "
            "within 1 deg (throttle 0.04) of its running median; fly the sequence of "
            "docs/identification-flight.md)"
        )
    return out


def _delta_cov(
    fun: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x: NDArray[np.float64],
    cov: NDArray[np.float64],
) -> NDArray[np.float64]:
    f0 = fun(x)
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        e = x.copy()
        e[i] += h
        J[:, i] = (fun(e) - f0) / h
    return J @ cov @ J.T  # type: ignore[no-any-return]


@dataclass(frozen=True)
class _Problem:
    """The logs, their signals and every equation's windows, transformed once."""

    logs: list[tuple[FlightLog, list[Window]]]
    signals: list[BodySignals]
    prepared: dict[str, PreparedEquation]
    missing: dict[str, str]
    groups: dict[str, tuple[tuple[str, ...], tuple[str, ...]]]  # the servo grouping


def _prepare(logs: Sequence[tuple[FlightLog, list[Window]]], base: Airframe, cfg: IdentifyConfig) -> _Problem:
    signals = [body_signals(log, base) for log, _ in logs]
    data = [(log, sig, w) for (log, w), sig in zip(logs, signals, strict=True)]
    prepared: dict[str, PreparedEquation] = {}
    missing: dict[str, str] = {}
    for name in ("pitch", "roll", "yaw"):
        pe = prepare_equation(name, data, base, cfg.f_min_hz, cfg.f_max_hz)
        if pe is None:
            missing[name] = f"no {'elevator' if name == 'pitch' else 'aileron or rudder'} maneuver in the log"
        else:
            prepared[name] = pe
    if cfg.servo_grouping not in SERVO_GROUPINGS:
        raise IdentifyError(
            f"servo grouping {cfg.servo_grouping!r}: choose from {', '.join(SERVO_GROUPINGS)}"
        )
    return _Problem(list(logs), signals, prepared, missing, SERVO_GROUPINGS[cfg.servo_grouping])


def _fit(
    pb: _Problem, servos: dict[str, ServoModel], names: Sequence[str] | None = None
) -> dict[str, EquationResult]:
    """Each equation (of ``names``) fitted with its group's servo model."""
    surfaces = []
    for (log, _), sig in zip(pb.logs, pb.signals, strict=True):
        d: dict[str, NDArray[np.float64]] = {}
        for g, (_, names_g) in pb.groups.items():
            for k in names_g:
                d[k] = servo_response(sig.hats[k], log.dt_s, servos[g])
        surfaces.append(d)
    out = {}
    for name, pe in pb.prepared.items():
        if names is not None and name not in names:
            continue
        ed = pe.data(surfaces)
        out[name] = EquationResult(
            name, ed.params, fit_complex(ed.y, ed.X, ed.freqs_hz, noise=ed.noise), ed.n_windows, len(ed.y)
        )
    return out


def _profile_nll(eqs: dict[str, EquationResult], s2: dict[str, float] | None = None) -> float:
    """-log L of the equations, profiled over each one's residual variance (complex Gaussian
    bins: n log s^2 + const); with ``s2`` (each equation's residual variance per bin, held
    fixed) the bins' -log L at that variance, sum (|e|^2 - noise_ssr) / s^2: the residual without
    the regressors' noise (regression.Fit.noise_ssr), whose share would pull the servo model with
    the bias the fits correct, at the likelihood's curvature."""
    if s2 is None:
        return float(sum(e.n_bins * np.log(np.mean(np.abs(e.fit.residual) ** 2)) for e in eqs.values()))
    return float(sum((np.sum(np.abs(e.fit.residual) ** 2) - e.fit.noise_ssr) / s2[k] for k, e in eqs.items()))


def _servo_search(pb: _Problem, group: str, progress: Progress | None) -> ServoFit:
    """A servo group's (tau, delay, backlash) at the minimum of its equations' profile likelihood:
    the best point of TAU_GRID_S x DELAY_GRID_S without backlash, then the best of BACKLASH_GRID_RAD
    there, refined together by Nelder-Mead; the covariance is the inverse of the likelihood's
    Hessian there (central differences, in SERVO_UNITS). Why estimated: the moments split between
    the rate and the surface regressors, which the rate loops make nearly collinear, by timing
    (on a sitl flight Cmq moves ~3 % per ms)."""
    from scipy.optimize import minimize

    names = pb.groups[group][0]
    others = {g: ServoModel() for g in pb.groups}

    s2: dict[str, float] | None = None  # the residual variances, fixed after the first grid

    def nll(v: Sequence[float]) -> float:
        m = ServoModel(abs(float(v[0])), abs(float(v[1])), abs(float(v[2])))
        return _profile_nll(_fit(pb, {**others, group: m}, names), s2)

    if progress is not None:
        n = len(TAU_GRID_S) * len(DELAY_GRID_S) + (len(BACKLASH_GRID_RAD) - 1) * len(TAU_GRID_S[::3]) * len(
            DELAY_GRID_S[::2]
        )
        progress(f"servo model of the {group.replace('_', ' and ')} ({n} points, then refined)")
    _, t0, d0 = min((nll((t, d, 0.0)), t, d) for t in TAU_GRID_S for d in DELAY_GRID_S)
    eq0 = _fit(pb, {**others, group: ServoModel(t0, d0, 0.0)}, names)
    s2 = {k: float(np.mean(np.abs(e.fit.residual) ** 2)) for k, e in eq0.items()}
    _, t0, d0 = min((nll((t, d, 0.0)), t, d) for t in TAU_GRID_S for d in DELAY_GRID_S)
    # backlash trades off against lag and delay: a coarse joint grid over the three
    coarse = [(nll((t, d, w)), t, d, w) for w in BACKLASH_GRID_RAD[1:] for t in TAU_GRID_S[::3]
              for d in DELAY_GRID_S[::2]]  # fmt: skip
    best = min([(nll((t0, d0, 0.0)), t0, d0, 0.0), *coarse])
    _, t0, d0, w0 = best
    u = np.array(SERVO_UNITS)

    def nll_scaled(z: NDArray[np.float64]) -> float:
        return nll(z * u)

    z0 = np.array([t0, d0, w0]) / u
    simplex = [z0, *(z0 + step for step in np.diag([5.0, 2.5, 2.0]))]
    res = minimize(nll_scaled, z0, method="Nelder-Mead",
                   options={"xatol": 1e-2, "fatol": 1e-4, "initial_simplex": simplex})  # fmt: skip
    z = np.abs(res.x)
    # the Hessian by central differences (step 1 unit) about c, moved off the bounds (>= 0); the
    # diagonal by c +- 1 (c +- 2 would cross 0 for c < 2, where nll's |v| folds it back onto c)
    c = np.maximum(z, 1.0)
    H = np.zeros((3, 3))
    E = np.eye(3)
    f_c = nll_scaled(c)
    for i in range(3):
        H[i, i] = nll_scaled(c + E[i]) - 2.0 * f_c + nll_scaled(c - E[i])
        for j in range(i + 1, 3):
            H[i, j] = H[j, i] = (
                nll_scaled(c + E[i] + E[j]) - nll_scaled(c + E[i] - E[j])
                - nll_scaled(c - E[i] + E[j]) + nll_scaled(c - E[i] - E[j])
            ) / 4.0  # fmt: skip
    # lag, delay and backlash trade off (all act as phase at low frequency): along such a ridge
    # the curvature is ~0 and the coefficients barely move; its sigma is capped at SERVO_SIGMA_CAP
    lam, V = np.linalg.eigh(H)
    var = np.where(lam > 1.0 / SERVO_SIGMA_CAP**2, 1.0 / np.maximum(lam, 1e-300), SERVO_SIGMA_CAP**2)
    cov = (V @ np.diag(var) @ V.T) * np.outer(u, u)
    x = z * u
    return ServoFit(ServoModel(float(x[0]), float(x[1]), float(x[2])), cov)


def _converted(
    eqs: dict[str, EquationResult],
    fd_mean: NDArray[np.float64],
    fd_cov: NDArray[np.float64],
    declared: set[str],
) -> tuple[list[str], dict[str, float], NDArray[np.float64]]:
    """(names, values, covariance) of the airframe coefficients the equations give: the
    conversion (equations.convert) of every non-bias parameter and the force derivatives, its
    covariance by the delta method over the fits' covariances (independent fits) and fd_cov."""
    names: list[str] = []
    vals: list[float] = []
    blocks: list[NDArray[np.float64]] = []
    for er in eqs.values():
        k = [i for i, p in enumerate(er.params) if not p.startswith("bias")]
        names += [er.params[i] for i in k]
        vals += [float(er.fit.theta[i]) for i in k]
        blocks.append(er.fit.cov[np.ix_(k, k)])
    n_est = len(names)
    x = np.array(vals + list(fd_mean))
    cov = np.zeros((x.size, x.size))
    r = 0
    for b in blocks:
        cov[r : r + len(b), r : r + len(b)] = b
        r += len(b)
    cov[n_est:, n_est:] = fd_cov

    def fun_dict(v: NDArray[np.float64]) -> dict[str, float]:
        est = dict(zip(names, v[:n_est], strict=True))
        fd = dict(zip(FORCE_DERIVATIVES, v[n_est:], strict=True))
        return convert(est, fd, declared)

    out0 = fun_dict(x)
    conv = [k for k in out0 if k in declared]
    if not conv:
        return [], out0, np.zeros((0, 0))
    return conv, out0, _delta_cov(lambda v: np.array([fun_dict(v)[k] for k in conv]), x, cov)


def identify(
    paths: Sequence[str],
    base: Airframe,
    cfg: IdentifyConfig = IdentifyConfig(),
    progress: Progress | None = None,
) -> IdentifyResult:
    """Identify the moment coefficients from the logs at ``paths`` (module docstring)."""
    return identify_logs(_read(paths, base, cfg, progress), base, cfg, progress)


def identify_logs(
    logs: Sequence[tuple[FlightLog, list[Window]]] | Sequence[FlightLog],
    base: Airframe,
    cfg: IdentifyConfig = IdentifyConfig(),
    progress: Progress | None = None,
) -> IdentifyResult:
    """identify() of logs already read (FlightLog, with or without their windows)."""
    items: list[tuple[FlightLog, list[Window]]] = (
        _with_windows([lg for lg in logs if isinstance(lg, FlightLog)], cfg)
        if logs and isinstance(logs[0], FlightLog)
        else [lw for lw in logs if isinstance(lw, tuple)]
    )
    alpha_trim = trim(base).alpha_rad
    fd_mean, fd_cov = force_derivative_cov(base, alpha_trim)
    declared = {c.name for c in base.coefficients if c.declared}
    pb = _prepare(items, base, cfg)
    if cfg.servo is None:
        servo = {
            g: _servo_search(pb, g, progress)
            for g in pb.groups
            if any(e in pb.prepared for e in pb.groups[g][0])
        }
    else:
        servo = {g: ServoFit(cfg.servo, np.zeros((3, 3))) for g in pb.groups}
    models = {g: servo[g].model if g in servo else ServoModel() for g in pb.groups}
    if progress is not None:
        progress("fitting the pitch, roll and yaw equations")
    eqs = _fit(pb, models)
    missing = pb.missing
    side, side_why = _sideslip(pb, items, base, models, cfg, progress)
    roll_r2 = eqs["roll"].fit.r_squared if "roll" in eqs else float("nan")
    side_result = _side_result(side, base, roll_r2) if side is not None else None
    if side is not None and side_result is not None and side_result.identified:
        # beta's scale from the side-force fit: CY_b's mean and sigma in every conversion (Clb, Cnb)
        j = FORCE_DERIVATIVES.index("CY_b")
        fd_mean, fd_cov = fd_mean.copy(), fd_cov.copy()
        fd_mean[j] = side.CYb
        fd_cov[j, :] = fd_cov[:, j] = 0.0
        fd_cov[j, j] = side.CYb_sigma**2
    conv_names, out0, conv_cov = _converted(eqs, fd_mean, fd_cov, declared)
    for g, sf in servo.items():  # each servo model's own uncertainty, to first order
        if not conv_names or not np.any(sf.cov):
            continue
        J = np.zeros((len(conv_names), 3))
        m = sf.model
        v0 = np.array([m.tau_s, m.delay_s, m.backlash_rad])
        for i, h in enumerate(SERVO_UNITS):
            hi, lo = v0.copy(), v0.copy()
            hi[i] += h
            lo[i] = max(lo[i] - h, 0.0)
            up = _converted(_fit(pb, {**models, g: ServoModel(*hi)}), fd_mean, fd_cov, declared)[1]
            dn = _converted(_fit(pb, {**models, g: ServoModel(*lo)}), fd_mean, fd_cov, declared)[1]
            J[:, i] = [(up[k] - dn[k]) / (hi[i] - lo[i]) for k in conv_names]
        conv_cov = conv_cov + J @ sf.cov @ J.T
    if progress is not None:
        progress("fitting the lift's constant and the axial force balance")
    steady_logs = [(log, sig) for (log, _), sig in zip(pb.logs, pb.signals, strict=True)]
    ja = FORCE_DERIVATIVES.index("CZ_a")
    incidence = fit_incidence(
        steady_logs, base, alpha_trim, (float(fd_mean[ja]), float(np.sqrt(fd_cov[ja, ja])))
    )
    lift_result, theta1, std1 = _lift_result(incidence, base, alpha_trim)
    axial = fit_axial(steady_logs, base, alpha_trim, theta1, std1)
    axial_results, thrust_scale = _axial_results(axial, base, alpha_trim)
    axial_results.update(lift_result)
    if side_result is not None:
        axial_results["CYb"] = side_result
    elif side_why:
        c = base.coefficients[COEFFICIENT_NAMES.index("CYb")]
        axial_results["CYb"] = CoefficientResult("CYb", c.mean, c.std, False, c.mean, c.std, side_why)
    results: dict[str, CoefficientResult] = {}
    for c in base.coefficients:
        if not c.declared:
            continue
        if c.name in axial_results:
            results[c.name] = axial_results[c.name]
        elif c.name in conv_names:
            i = conv_names.index(c.name)
            est, sig = out0[c.name], float(np.sqrt(conv_cov[i, i]))
            poor = [e for e in _depends_on(c.name) if eqs[e].fit.r_squared < MIN_R_SQUARED]
            if poor:
                r2 = ", ".join(f"{e} R^2 {eqs[e].fit.r_squared:.2f}" for e in poor)
                why = f"the fit does not hold ({r2} < {MIN_R_SQUARED}: the log or the base's model is wrong)"
                results[c.name] = CoefficientResult(
                    c.name, c.mean, c.std, False, c.mean, c.std, why, est, sig
                )
            elif sig < c.std or c.std == 0.0:
                results[c.name] = CoefficientResult(
                    c.name, est, sig, True, c.mean, c.std, "identified", est, sig
                )
            else:
                results[c.name] = CoefficientResult(
                    c.name,
                    c.mean,
                    c.std,
                    False,
                    c.mean,
                    c.std,
                    f"the flight's sigma {sig:.3g} is not below the base's {c.std:.3g}",
                    est,
                    sig,
                )
        else:
            eq = _equation_of(c.name)
            reason = missing.get(eq, "") if eq else ""
            reason = reason or "not in the moment equations or the axial balance (needs the flow angles)"
            results[c.name] = CoefficientResult(c.name, c.mean, c.std, False, c.mean, c.std, reason)
    corr: list[tuple[str, str, float]] = []
    if conv_names:
        s = np.sqrt(np.diag(conv_cov))
        R = conv_cov / np.outer(s, s)
        for i in range(len(conv_names)):
            for j in range(i + 1, len(conv_names)):
                a, b = conv_names[i], conv_names[j]
                if results[a].identified and results[b].identified and abs(R[i, j]) >= CORRELATION_REPORTED:
                    corr.append((a, b, float(R[i, j])))
    return IdentifyResult(
        coefficients=results,
        equations=eqs,
        logs=tuple((log.path, log.duration_s, len(w)) for log, w in items),
        windows=tuple((log.path, w.axis, w.t_start_s, w.t_end_s) for log, ws in items for w in ws),
        correlations=tuple(corr),
        base=base,
        config=cfg,
        servo=servo,
        axial=axial,
        thrust_scale=thrust_scale,
        incidence=incidence,
        sideslip=side,
    )


def _sideslip(
    pb: _Problem,
    items: Sequence[tuple[FlightLog, list[Window]]],
    base: Airframe,
    models: dict[str, ServoModel],
    cfg: IdentifyConfig,
    progress: Progress | None,
) -> tuple[SideslipResult | None, str]:
    """The side-force fit with the kinematic sideslip (sideslip), or why there is none."""
    if "roll" not in pb.prepared:
        return None, ""
    if progress is not None:
        progress("fitting the side force against the kinematic sideslip")
    g = next(k for k, (names, _) in pb.groups.items() if "roll" in names)
    try:
        return identify_sideslip(items, base, models[g], f_max_hz=min(SIDESLIP_F_MAX_HZ, cfg.f_max_hz)), ""
    except IdentifyError as exc:
        return None, f"no side-force fit: {exc}"


def _side_result(side: SideslipResult, base: Airframe, roll_r2: float) -> CoefficientResult:
    """CYb's result: identified when the side-force fit explains at least SIDE_MIN_R_SQUARED of
    the side force (its R^2 is low by nature: the gust is in the residual), the roll equation
    holds (MIN_R_SQUARED) and the sigma is below the base's."""
    c = base.coefficients[COEFFICIENT_NAMES.index("CYb")]
    est, sig = side.CYb, side.CYb_sigma
    if not (side.r_squared >= SIDE_MIN_R_SQUARED and roll_r2 >= MIN_R_SQUARED):
        why = (f"the fit does not hold (side force R^2 {side.r_squared:.2f}, >= {SIDE_MIN_R_SQUARED} needed; "
               f"roll R^2 {roll_r2:.2f}, >= {MIN_R_SQUARED} needed)")  # fmt: skip
        return CoefficientResult("CYb", c.mean, c.std, False, c.mean, c.std, why, est, sig)
    if sig < c.std or c.std == 0.0:
        return CoefficientResult("CYb", est, sig, True, c.mean, c.std, "identified", est, sig)
    why = f"the flight's sigma {sig:.3g} is not below the base's {c.std:.3g}"
    return CoefficientResult("CYb", c.mean, c.std, False, c.mean, c.std, why, est, sig)


def _lift_result(
    inc: IncidenceFit | None, base: Airframe, alpha_trim: float
) -> tuple[dict[str, CoefficientResult], NDArray[np.float64], NDArray[np.float64]]:
    """The lift constant's result (incidence) and the coefficients and sigmas the axial balance
    is then fitted about (the base's, with the lift constant identified if it is)."""
    th, sd = base.theta_mean.copy(), base.theta_std.copy()
    target = offset_target(base, "CZ0", "CL0", alpha_trim)
    if inc is None or target is None:
        return {}, th, sd
    name, factor = target
    i = COEFFICIENT_NAMES.index(name)
    c = base.coefficients[i]
    est, sig = c.mean + factor * inc.dCZ0, abs(factor) * inc.dCZ0_sigma
    if sig < c.std or c.std == 0.0:
        th[i], sd[i] = est, sig
        return {name: CoefficientResult(name, est, sig, True, c.mean, c.std, "identified", est, sig)}, th, sd
    why = f"the flight's sigma {sig:.3g} is not below the base's {c.std:.3g}"
    return {name: CoefficientResult(name, c.mean, c.std, False, c.mean, c.std, why, est, sig)}, th, sd


def _axial_results(
    ax: AxialFit | None, base: Airframe, alpha_trim: float
) -> tuple[dict[str, CoefficientResult], ThrustScale | None]:
    """The drag constant's result and the thrust scale from the axial balance (axial); the
    scale is written only with an identified drag constant (the two are one joint estimate)."""
    target = offset_target(base, "CX0", "CD0", alpha_trim)
    if ax is None or target is None:
        return {}, None
    name, factor = target
    c = base.coefficients[COEFFICIENT_NAMES.index(name)]
    d, sd = ax.value("dCX0")
    est, sig = c.mean + factor * d, abs(factor) * sd
    if ax.r_squared < MIN_R_SQUARED:
        why = (f"the axial balance does not hold (R^2 {ax.r_squared:.2f} < {MIN_R_SQUARED}: the log or the "
               "base's model is wrong)")  # fmt: skip
        ok = False
    elif sig < c.std or c.std == 0.0:
        why, ok = "identified", True
    else:
        why, ok = f"the flight's sigma {sig:.3g} is not below the base's {c.std:.3g}", False
    res = CoefficientResult(
        name, est if ok else c.mean, sig if ok else c.std, ok, c.mean, c.std, why, est, sig
    )
    scale = None
    if "k_T" in ax.params:
        k, sk = ax.value("k_T")
        if not ok:
            scale = ThrustScale(k, sk, False, f"not written: {name} is not identified ({why})")
        elif base.propulsion.model == "thrust_table":
            scale = ThrustScale(k, sk, False, "not written: scale the thrust table by it by hand")
        else:
            scale = ThrustScale(k, sk, True, "identified")
    return {name: res}, scale


def _depends_on(name: str) -> tuple[str, ...]:
    """The equations a converted coefficient comes from (equations.convert)."""
    eq = _equation_of(name)
    return ("roll", "yaw") if eq == "yaw" else (eq,) if eq else ()


def _equation_of(name: str) -> str | None:
    if name in ("Cma", "Cmq", "Cmde", "Cmad"):
        return "pitch"
    if name in ("Clb", "Clp", "Clr", "Clda", "Cldr"):
        return "roll"
    if name in ("Cnb", "Cnp", "Cnr", "Cnda", "Cndr"):
        return "yaw"
    return None


__all__ = ["COEFFICIENT_NAMES", "IdentifyConfig", "IdentifyResult", "identify"]
