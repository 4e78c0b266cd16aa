"""`python -m offline_synth identify` (issue #16 items 2-3).

Expected values and their sources:
- the model's own flight (the nonlinear Eq. (13) flown open loop by RK4 through 3-2-1-1s of
  2 deg, noise-free): the identified moment coefficients are the airframe's own (Table 5 means)
  within 2 % (the finite Fourier transforms' Euler sums at 100 Hz, O((w dt)^2) at 2 Hz: 1.6e-2
  at most); with a known 40 ms first-order servo between the logged command and the surface,
  the estimated lag is 40 ms within 2 ms. Not the *linear* model's simulation, which the issue
  names: identify's equations carry the pitot's qbar(t) (the gusts move it by +-10 %), and an
  open-loop linear flight, whose qbar is the trim's, differs from them at O(dV / V) (8-12 %
  on Cm* in a 120 s flight, measured): it would test the linearization, not identify;
- the axial balance on the model's own flight with a throttle 3-2-1-1 (the accelerometer is the
  model's force / m, Eq. (10)-(11)): CX0 within 1e-3 and the thrust scale 1 within 1 %, or
  1 / 0.8 against a base whose ct0 is 0.8 of the flight's (thrust is linear in ct0); the lift
  constant from the flight path's alpha: 0, or +0.05 against a base 0.05 lower (C_Z linear in alpha);
- a sitl identification flight (the nonlinear model, a Table 5 draw, light turbulence, through
  a real tlog): the draw's own coefficients (its truth sidecar) within 3 reported sigma and 10 %;
- bad logs: the message names what is missing (no excitation, too short, no airspeed, no
  actuator outputs), one line, exit status 2.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, Airframe, load_airframe
from offline_synth.cli import main
from offline_synth.dynamics import ModelConstants, R_ned_from_body, derivatives, forces_moments
from offline_synth.identify.axial import fit_axial
from offline_synth.identify.equations import ServoModel, body_signals, servo_response
from offline_synth.identify.flight_log import FlightLog
from offline_synth.identify.incidence import fit_incidence
from offline_synth.identify.run import IdentifyConfig, identify, identify_logs
from offline_synth.trim import trim
from sitl.faults import parse_faults
from sitl.flight import fly
from sitl.scenario import FlightConfig, message_ids

MOMENT_COEFFS = ("Cma", "Cmq", "Cmde", "Clp", "Clda", "Cnr", "Cndr")


def _3211(t: np.ndarray, t0: float, dt: float, amp: float) -> np.ndarray:
    k = np.floor((t - t0) / dt)
    sign = np.select([(k >= 0) & (k < 3), (k >= 3) & (k < 5), k == 5, k == 6], [1.0, -1.0, 1.0, -1.0], 0.0)
    return amp * sign


def _model_flight(servo_tau_s: float = 0.0, backlash_rad: float = 0.0, throttle: float = 0.0) -> FlightLog:
    """The MTD's nonlinear model (Eq. (13), offline_synth.dynamics.derivatives) flown open loop
    from its trim through 3-2-1-1s of 2 deg, in still air, noise-free: RK4 at 5 ms, each input
    held over its 10 ms log sample. The identify equations are this model's (module docstring
    of offline_synth.identify.equations), so it must give back its own coefficients."""
    af = load_airframe(None)
    tr = trim(af)
    mc = ModelConstants.from_airframe(af)
    dt, n = 0.01, 9001
    t = dt * np.arange(n)
    amp = math.radians(2.0)
    du = np.zeros((n, 4))
    for t0 in (10.0, 40.0, 70.0):
        du[:, 2] += _3211(t, t0, 0.3, amp)
        du[:, 1] += _3211(t, t0 + 10.0, 0.3, amp)
        du[:, 3] += _3211(t, t0 + 20.0, 0.5, amp)
        du[:, 0] += _3211(t, t0 + 25.0, 1.0, throttle)  # a throttle 3-2-1-1 of `throttle`
    surf = du.copy()  # the surfaces; du is the command the log holds
    for j in (1, 2, 3):
        surf[:, j] = servo_response(du[:, j], dt, ServoModel(servo_tau_s, 0.0, backlash_rad))
    w0 = np.zeros(3)
    x = np.empty((n, 12))
    x[0] = tr.x
    h = dt / 2
    for k in range(n - 1):
        xk, uk = x[k], tr.u + surf[k]
        for _ in range(2):
            k1 = derivatives(xk, uk, w0, tr.theta, tr.rho_kg_m3, mc)
            k2 = derivatives(xk + h / 2 * k1, uk, w0, tr.theta, tr.rho_kg_m3, mc)
            k3 = derivatives(xk + h / 2 * k2, uk, w0, tr.theta, tr.rho_kg_m3, mc)
            k4 = derivatives(xk + h * k3, uk, w0, tr.theta, tr.rho_kg_m3, mc)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k + 1] = xk
    u = tr.u + surf
    acc = np.array([forces_moments(x[k], u[k], tr.theta, tr.rho_kg_m3, mc)[0] for k in range(n)]) / af.mass_kg
    R = R_ned_from_body(x[:, 3], x[:, 4], x[:, 5]).transpose(2, 0, 1)
    vel = np.einsum("kij,kj->ki", R, x[:, 6:9])  # still air: ground velocity = R v_r
    return FlightLog(
        "model-flight",
        t,
        x[:, 3:6],
        x[:, 9:12],
        vel,
        np.linalg.norm(x[:, 6:9], axis=1),
        tr.u + du,
        "model",
        acc,
    )


def test_model_flight_gives_back_its_own_coefficients() -> None:
    af = load_airframe(None)
    # the model holds each logged command for its 10 ms sample: a delay of half a sample
    res = identify_logs([_model_flight()], af, IdentifyConfig(servo=ServoModel(0.0, 0.005)))
    truth = {c.name: c.mean for c in af.coefficients}
    for name in (*MOMENT_COEFFS, "Clb", "Cnb"):
        c = res.coefficients[name]
        assert c.fitted is not None
        assert c.fitted == pytest.approx(truth[name], rel=0.02), name
    assert res.coefficients["Cnda"].fitted == pytest.approx(truth["Cnda"], abs=0.002)
    for e in res.equations.values():
        assert e.fit.r_squared > 0.999


def test_axial_balance_gives_back_the_drag_constant_and_the_thrust_scale() -> None:
    """The model's own flight with a throttle 3-2-1-1 of 0.1: the axial balance is the model's
    Eq. (10)-(11) exactly (the accelerometer is the model's force / m), so with the flight's own
    airframe as the base CX0 comes back within 1e-3 and the thrust scale is 1 within 1 %; with
    a base whose ct0 is 0.8 of the flight's (T is linear in ct0: offline_synth.dynamics.thrust_N)
    the scale is 1 / 0.8 and CX0 unchanged. Without throttle motion the scale is not fitted."""
    af = load_airframe(None)
    at = trim(af).alpha_rad
    log = _model_flight(throttle=0.1)
    fit = fit_axial([(log, body_signals(log, af))], af, at)
    assert fit is not None and fit.params == ("dCX0", "k_T")
    assert fit.value("dCX0")[0] == pytest.approx(0.0, abs=1e-3)
    assert fit.value("k_T")[0] == pytest.approx(1.0, rel=0.01)
    weak = replace(af, propulsion=replace(af.propulsion, ct0=0.8 * af.propulsion.ct0))
    fit = fit_axial([(log, body_signals(log, weak))], weak, at)
    assert fit is not None
    assert fit.value("k_T")[0] == pytest.approx(1.25, rel=0.01)
    assert fit.value("dCX0")[0] == pytest.approx(0.0, abs=1e-3)
    still = _model_flight()
    fit = fit_axial([(still, body_signals(still, af))], af, at)
    assert fit is not None and fit.params == ("dCX0",) and "throttle" in fit.kt_reason
    assert fit.value("dCX0")[0] == pytest.approx(0.0, abs=1e-3)


def test_lift_constant_from_the_flight_path() -> None:
    """The model's own flight in still air: the kinematic alpha is the true one, and the
    stand-in's is too with the flight's own airframe, so dCZ0 = 0 (within 2e-3, the accelerometer
    being the model's force); against a base whose CZ0 is 0.05 lower, C_Z linear in alpha makes
    the stand-in's offset exactly (CZ0 - CZ0_base) / CZa, so dCZ0 = +0.05 (within 2e-3)."""
    af = load_airframe(None)
    at = trim(af).alpha_rad
    log = _model_flight()
    cza = (af.coefficients[COEFFICIENT_NAMES.index("CZa")].mean, 0.0)
    inc = fit_incidence([(log, body_signals(log, af))], af, at, cza)
    assert inc is not None and inc.dCZ0 == pytest.approx(0.0, abs=2e-3)
    assert inc.dCZ0_sigma < 0.01
    low = _with_mean(af, "CZ0", af.coefficients[COEFFICIENT_NAMES.index("CZ0")].mean - 0.05)
    inc = fit_incidence([(log, body_signals(log, low))], low, trim(low).alpha_rad, cza)
    assert inc is not None and inc.dCZ0 == pytest.approx(0.05, abs=2e-3)


def _with_mean(af: Airframe, name: str, mean: float) -> Airframe:
    i = COEFFICIENT_NAMES.index(name)
    cs = list(af.coefficients)
    cs[i] = replace(cs[i], mean=mean)
    return replace(af, coefficients=tuple(cs))


def test_servo_lag_is_estimated() -> None:
    af = load_airframe(None)
    res = identify_logs([_model_flight(servo_tau_s=0.04)], af)
    for g, sf in res.servo.items():
        # the lag, and half of the 10 ms sample the model flight holds each command for
        assert sf.model.tau_s == pytest.approx(0.04, abs=0.002), g
        assert sf.model.delay_s == pytest.approx(0.005, abs=0.001), g
        assert 0.0 < sf.sigma[0] < 0.005 and 0.0 < sf.sigma[1] < 0.005
    truth = {c.name: c.mean for c in af.coefficients}
    for name in MOMENT_COEFFS:
        assert res.coefficients[name].fitted == pytest.approx(truth[name], rel=0.03), name


@pytest.fixture(scope="module")
def sitl_identify(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ident")
    cfg = FlightConfig(
        scenario="identify",
        seed=2000,
        duration_s=300.0,
        turbulence="light",
        params="sampled",
        tlog_path=str(d / "id.tlog"),
        truth_path=str(d / "id.csv"),
        truth_rate_hz=5.0,
    )
    fly(cfg)
    return d


def test_sitl_flight_identifies_its_draw(sitl_identify: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = sitl_identify
    assert (
        main(["identify", str(d / "id.tlog"), "--out", str(d / "id.toml"), "--report", str(d / "r.json")])
        == 0
    )
    out = capsys.readouterr().out
    assert "identified" in out and "wrote" in out
    truth = json.loads((d / "id.json").read_text())["theta"]
    rep = json.loads((d / "r.json").read_text())
    assert rep["format"] == "windgpc-identify-report/2"
    for name in MOMENT_COEFFS:
        c = rep["coefficients"][name]
        assert c["identified"], name
        err = c["estimate"] - truth[name]
        assert abs(err) <= 3 * c["sigma"], (name, c, truth[name])
        assert abs(err) <= 0.10 * abs(truth[name]), name
    c = rep["coefficients"]["CZa"]  # no flow angle's scale: the base's, said so
    assert not c["identified"] and "flow angles" in c["reason"]
    for name in ("CYb", "Clb", "Cnb", "CZ0"):  # the side-force fit (beta's scale), the flight path's alpha
        c = rep["coefficients"][name]
        assert c["identified"] and abs(c["estimate"] - truth[name]) <= 3 * c["sigma"], (name, c, truth[name])
    # the axial balance: CX0 within 3 sigma of the draw's, the thrust (the base's: sitl flies the
    # base's propulsion) within 3 sigma of 1, and the scale written into [propulsion]
    c = rep["coefficients"]["CX0"]
    assert c["identified"] and abs(c["estimate"] - truth["CX0"]) <= 3 * c["sigma"], (c, truth["CX0"])
    ts = rep["thrust_scale"]
    assert ts["written"] and abs(ts["scale"] - 1.0) <= 3 * ts["sigma"], ts
    # the written airframe loads, carries the estimates and feeds synth's first stage (trim)
    af = load_airframe(str(d / "id.toml"))
    by = {c.name: c for c in af.coefficients}
    assert by["Cmq"].mean == pytest.approx(rep["coefficients"]["Cmq"]["estimate"], rel=1e-5)
    assert by["CZa"].mean == -4.436  # the base's, untouched
    assert af.propulsion.ct0 == pytest.approx(0.11 * ts["scale"], rel=1e-5)


def _flight(tmp: Path, name: str, **kw: object) -> str:
    faults = kw.pop("faults", ())
    cfg = FlightConfig(
        scenario=str(kw.pop("scenario", "identify")),
        seed=3,
        duration_s=float(kw.pop("duration_s", 60.0)),  # type: ignore[arg-type]
        turbulence="light",
        tlog_path=str(tmp / f"{name}.tlog"),
        faults=parse_faults(faults, message_ids()),
    )  # type: ignore[arg-type]
    fly(cfg)
    return str(tmp / f"{name}.tlog")


@pytest.mark.parametrize(
    "name, kw, match",
    [
        # a passes flight at the default rates (SERVO_OUTPUT_RAW 10 Hz): a band to 1 Hz reads it
        ("still", {"scenario": "passes", "args": ("--band", "0.1,1.0")}, "no excitation"),
        ("still10hz", {"scenario": "passes"}, "actuator_outputs at 10.0 Hz"),
        ("short", {"duration_s": 20.0}, "too short"),
        ("nopitot", {"faults": ("no-airspeed@0",)}, "airspeed"),
        ("noservo", {"faults": ("stream-stop@0:100:SERVO_OUTPUT_RAW",)}, "actuator outputs"),
        ("slow", {"faults": ("throttle@0:100:25",)}, "Hz: identification up to the band's top needs"),
    ],
)
def test_bad_logs_name_what_is_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, kw: dict[str, object], match: str
) -> None:
    args = tuple(kw.pop("args", ()))  # type: ignore[call-overload]
    log = _flight(tmp_path, name, **kw)
    assert main(["identify", log, "--out", str(tmp_path / "x.toml"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and err.count("\n") == 0 and "Traceback" not in err
    assert not (tmp_path / "x.toml").exists()


def test_unreadable_inputs_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00" * 1000)
    for argv, match in (
        (["identify", str(tmp_path / "missing.tlog"), "--out", "x.toml"], "no such file"),
        (["identify", str(junk), "--out", "x.toml"], "not a MAVLink"),
        (["identify", str(junk), "--out", "x.toml", "--band", "2,1"], "--band"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert match in err and err.count("\n") == 0, err


def test_sitl_log_read_through_the_runtime_decoders(sitl_identify: Path) -> None:
    from offline_synth.identify.flight_log import read_flight_log

    af = load_airframe(None)
    log = read_flight_log(sitl_identify / "id.tlog", af.actuators)
    assert log.rates_source == "HIGHRES_IMU" and log.accel_frd_mps2 is not None
    assert (
        log.duration_s > 290
        and log.dt_s == pytest.approx(0.005)
        and log.command_period_s == pytest.approx(0.005)
    )
    # level flight: the accelerometer's z reads about -g (the specific force of lift)
    assert float(np.median(log.accel_frd_mps2[:, 2])) == pytest.approx(-9.81, abs=0.5)
    res = identify(
        [str(sitl_identify / "id.tlog")], af, replace(IdentifyConfig(), servo=ServoModel(0.04, 0.0025))
    )
    assert {g: sf.model for g, sf in res.servo.items()} == {g: ServoModel(0.04, 0.0025) for g in res.servo}


REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real is not beside the repository")
def test_a_real_low_rate_log_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The ArduPlane Carbon-Z tlog streams ATTITUDE at ~2.5 Hz (its provenance file): too slow
    for a 2 Hz band; before this rule identify wrote garbage 'identified' from it (R^2 0.15)."""
    log = REAL / "alfa_carbonZ_2018-07-18-15-53-31_engine_failure.tlog"
    assert main(["identify", str(log), "--out", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert "attitude at 2.5 Hz" in err and not (tmp_path / "x.toml").exists()


def test_coloured_residual_covariance_matches_monte_carlo() -> None:
    """regression.fit_complex's sigma against the spread of its own estimates over 2 000 draws of
    a residual whose spectrum rises 10x across the band (a coloured residual): within 10 %
    (the Monte Carlo's own error on a standard deviation from 2 000 draws: 1.6 %); the white-
    residual sigma misses it, and for white residuals both agree."""
    from offline_synth.identify.regression import fit_complex

    rng = np.random.default_rng(7)
    n = 200
    f = np.linspace(0.1, 2.0, n)
    X = rng.normal(size=(n, 3)) + 1j * rng.normal(size=(n, 3))
    X[:, 2] *= f**2  # a regressor whose power sits where the residual's does
    theta = np.array([1.0, -2.0, 0.5])
    for shape, coloured in ((np.ones(n), False), (np.sqrt(1.0 + 9.0 * (f - 0.1) / 1.9), True)):
        est, sig, sig_w = [], [], []
        for _ in range(2000):
            v = shape * (rng.normal(size=n) + 1j * rng.normal(size=n)) * 0.1
            fit = fit_complex(X @ theta + v, X, f)
            est.append(fit.theta)
            sig.append(fit.sigma)
            sig_w.append(np.sqrt(np.diag(fit.cov_white)))
        spread = np.std(np.array(est), axis=0)
        assert np.median(sig, axis=0) == pytest.approx(spread, rel=0.10), coloured
        if coloured:
            assert np.median(sig_w, axis=0)[2] < 0.85 * spread[2]


def test_backlash_is_the_play_operator() -> None:
    """Closed form: a triangle wave of amplitude A through a play of width w comes out with
    amplitude A - w/2, flat for w of travel after each reversal."""
    from offline_synth.identify.equations import backlash

    t = np.linspace(0.0, 4.0, 4001)
    x = 2.0 * np.abs((t % 2.0) - 1.0) - 1.0  # triangle, amplitude 1, slope 2
    y = backlash(x, 0.5)
    assert y[2000:].max() == pytest.approx(0.75, abs=1e-3) and y[2000:].min() == pytest.approx(
        -0.75, abs=1e-3
    )
    assert np.all(np.abs(x - y) <= 0.25 + 1e-12)


def test_servo_backlash_is_estimated() -> None:
    """The model's own flight through a 30 ms lag and a 1.5 deg backlash (logged: the commands)."""
    af = load_airframe(None)
    res = identify_logs([_model_flight(servo_tau_s=0.03, backlash_rad=math.radians(1.5))], af)
    (sf,) = res.servo.values()
    assert math.degrees(sf.model.backlash_rad) == pytest.approx(1.5, abs=0.2)
    truth = {c.name: c.mean for c in af.coefficients}
    for name in MOMENT_COEFFS:
        assert res.coefficients[name].fitted == pytest.approx(truth[name], rel=0.03), name


def test_busy_inputs_use_the_whole_log() -> None:
    """An axis whose inputs the autopilot keeps busy (spread >= 1 deg) and that holds fewer than
    two distinct maneuvers is fitted over the whole log in 8 s segments."""
    from offline_synth.identify.maneuvers import busy_spread, segment_windows
    from offline_synth.identify.run import _with_windows

    log = _model_flight()
    rng = np.random.default_rng(3)
    u = log.inputs.copy()
    u[:, 1] += rng.normal(0.0, math.radians(3.0), len(u))  # a busy aileron
    u[:, 3] = np.median(u[:, 3])  # no rudder maneuver
    busy = replace(log, inputs=u)
    assert busy_spread(busy.t_s, u[:, 1]) > math.radians(1.0)
    ((_, ws),) = _with_windows([busy], IdentifyConfig())
    lateral = [w for w in ws if w.axis in ("aileron", "rudder")]
    assert len(lateral) == len(segment_windows(busy.t_s, "aileron")) == int(busy.duration_s // 8.0)
    assert sum(w.axis == "elevator" for w in ws) == 3  # the elevator's own maneuvers, kept


def test_noisy_regressors_bias_compensated() -> None:
    """Errors in variables, closed form: regressors X0 + dX with circular complex noise of known
    covariance C per bin (N = n C) shrink ordinary least squares to E[theta] ~ (A0^T A0 + N)^-1
    A0^T A0 theta; fit_complex with ``noise=N`` gives theta back. 400 draws: the mean within 4
    of its standard errors (Monte Carlo), and the plain fit's shrinkage as the closed form's
    within 10 %."""
    from offline_synth.identify.regression import fit_complex

    rng = np.random.default_rng(11)
    n = 300
    f = np.linspace(0.1, 2.0, n)
    X0 = rng.normal(size=(n, 2)) + 1j * rng.normal(size=(n, 2))
    X0[:, 1] = 0.95 * X0[:, 0] + 0.3 * X0[:, 1]  # nearly collinear, as rate and surface columns
    theta = np.array([1.0, -2.0])
    L = np.array([[0.25, 0.0], [0.1, 0.2]])  # dX = (n_re + j n_im) L^T / sqrt(2): C = L L^T
    C = L @ L.T
    A0 = np.concatenate([X0.real, X0.imag])
    shrink = np.linalg.solve(A0.T @ A0 + n * C, A0.T @ A0 @ theta)
    plain, corr = [], []
    for _ in range(400):
        dX = ((rng.normal(size=(n, 2)) + 1j * rng.normal(size=(n, 2))) @ L.T) / np.sqrt(2.0)
        y = X0 @ theta + 0.05 * (rng.normal(size=n) + 1j * rng.normal(size=n))
        plain.append(fit_complex(y, X0 + dX, f).theta)
        corr.append(fit_complex(y, X0 + dX, f, noise=n * C).theta)
    pm, cm = np.mean(plain, axis=0), np.mean(corr, axis=0)
    se = np.std(corr, axis=0, ddof=1) / np.sqrt(len(corr))
    assert np.all(np.abs(cm - theta) < 4 * se)
    assert pm - theta == pytest.approx(shrink - theta, rel=0.10)
    assert np.all(np.abs(pm - theta) > 10 * se)  # the bias it corrects is real


def test_noise_psd_of_white_and_interpolated_noise() -> None:
    """equations.noise_psd: white noise of sigma on the grid's own 200 Hz (density sigma^2 dt),
    and white noise sampled at 50 Hz and linearly interpolated onto it (sigma^2 T at low
    frequency), over 300 s, within 10 % (the median Welch average's scatter over ~50 bins and
    ~230 segments: ~2 %); a slow signal alone (0.5 Hz, 1 rad) reads ~0."""
    from offline_synth.identify.equations import noise_psd

    rng = np.random.default_rng(5)
    dt, n = 0.005, 60000
    t = dt * np.arange(n)
    assert noise_psd(0.003 * rng.normal(size=n), dt, dt) == pytest.approx(0.003**2 * dt, rel=0.10)
    k = np.arange(0, n, 4)
    slow = np.interp(np.arange(n), k, 0.2 * rng.normal(size=k.size))
    assert noise_psd(slow, dt, 4 * dt) == pytest.approx(0.2**2 * 4 * dt, rel=0.10)
    assert noise_psd(np.sin(2 * np.pi * 0.5 * t), dt, dt) < 1e-3 * 0.003**2 * dt
