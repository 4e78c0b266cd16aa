"""`python -m offline_synth airframe --from-jsbsim` (issue #15 items 3-4): the fitted files' quality.

Skipped without the optional `jsbsim` package. Expected values and their sources:
  * flown trims: ../shared/data/jsbsim/README.md, "Trim and flight figures" (copied into
    offline_synth/data/jsbsim/PROVENANCE.md; JSBSim 1.3.3, 200 Hz, 76 m, 40 s settling, 5 s
    means): Rascal110 15.00 m/s, alpha 2.82 deg, throttle 0.161, elevator -6.06 deg; Talon
    12.00 m/s, 2.84 deg, 0.080, -13.6 deg. Tolerances, `TRIM_TOL`:
      - alpha 0.3 deg: the README's calm-air limit cycle (body rates up to 2 deg/s at periods
        near 1 s) swings the attitude by about 2 / (2 pi) = 0.3 deg;
      - elevator: the actuators' hysteresis half-width (README "Effectors": a commanded and the
        actual deflection differ by up to 1 deg on the Rascal110, 0.5 deg on the Talon);
      - throttle 0.01: the throttle of about 0.5 m/s of trim airspeed (the fitted files' trim
        throttle moves 0.023 per m/s on the Rascal110, 0.014 on the Talon).
  * derivatives: central finite differences of JSBSim's own frozen-airframe evaluation
    (`JsbsimAircraft.evaluate`) at windgpc's trim of the file, against offline_synth.linearize's
    A and B; tolerance 6 % of the derivative plus 0.2 % of the largest one of its row (for the
    near-zero ones): the fit's slopes are least squares over +-2h (alpha +-1 deg), the
    differences here +-0.25 deg, and the Talon's tables change slope at breakpoints 1.6 deg
    apart (4.1 % seen, d u_dot / d alpha; everything else within 2.5 %). A 15 % error in any one
    coefficient that a compared derivative carries (e.g. Talon's Cmq) fails it.
  * geometry the fit recovers: the models' Mass.xml, Metrics.xml, Propulsion.xml and engine
    files (thrust line 0.1016 m below the Rascal110's CG, 0.0254 m above the Talon's; 2000 W
    and 600 W motors; clockwise propellers, `sense` 1);
  * the Rascal110's moment transfer (closed form): its Aero.xml states C_m about a reference
    point 0.0254 m aft of and 0.1016 m below the CG, so about the CG
    C_m,cg = C_m,arp + (0.1016 C_X + 0.0254 C_Z) / c, and the rate terms no force depends on
    (Cmq -12, Cmad -7, Clp -0.4, Cnr -0.15 in Aero.xml) are unchanged by the transfer;
  * PWM: sitl's map (offline_synth.jsbsim.mixing.default_pwm_map), which the file must equal.
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("jsbsim")

from offline_synth.airframe import Airframe, load_airframe
from offline_synth.cli import main
from offline_synth.jsbsim import FlightState, JsbsimAircraft, load_aircraft
from offline_synth.jsbsim.fit import FitOptions, sigma_of
from offline_synth.linearize import linearize
from offline_synth.trim import trim
from onboard.estimator_types import EstimatorConfig
from onboard.gain_file import read_gain_file
from onboard.measurement import MeasurementBuilder

REPO = Path(__file__).resolve().parents[2]
AIRFRAMES = REPO / "offline_synth" / "data" / "airframes"
FILES = {"Rascal110": AIRFRAMES / "rascal110.toml", "Talon": AIRFRAMES / "talon.toml"}
#: README "Trim and flight figures": airspeed (m/s), alpha (deg), throttle, elevator (deg).
FLOWN = {"Rascal110": (15.00, 2.82, 0.161, -6.06), "Talon": (12.00, 2.84, 0.080, -13.6)}
#: Module docstring: alpha (deg), throttle, elevator (deg).
TRIM_TOL = {"Rascal110": (0.3, 0.01, 1.0), "Talon": (0.3, 0.01, 0.5)}
NAMES = ("Rascal110", "Talon")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    """Both aircraft fitted now, through the command line: {name: (file, stdout)}."""
    d = tmp_path_factory.mktemp("fit")
    out = {}
    for name in NAMES:
        path = d / f"{name}.toml"
        r = subprocess.run(
            [sys.executable, "-m", "offline_synth", "airframe", "--from-jsbsim", name, "--out", str(path)],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        out[name] = (path, r.stdout)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_command_reports_residuals_and_writes_them(fresh: dict[str, tuple[Path, str]], name: str) -> None:
    """stdout and the header give every fit's residual (RMS / range, a few % at most: the
    Rascal110's C_X carries its |beta|-shaped drag table, 3.2 %), the command and the sigma rule."""
    path, stdout = fresh[name]
    text = path.read_text()
    line = next(s for s in stdout.splitlines() if "fit residuals" in s)
    values = dict(part.strip().rsplit(" ", 2)[:2] for part in line.split(":", 1)[1].split(","))
    assert set(values) == {"C_X", "C_Y", "C_Z", "C_l", "C_m", "C_n", "thrust", "torque"}
    assert all(0.0 <= float(v) < 5.0 for v in values.values()), values
    assert f"# Made by: python -m offline_synth airframe --from-jsbsim {name} --out {path}" in text
    assert line.split(":", 1)[1].strip() in text
    assert "# Sigma: sigma = max(fraction |mean|, fraction floor, the fit's standard error)" in text


@pytest.mark.parametrize("name", NAMES)
def test_shipped_file_is_the_command_output(fresh: dict[str, tuple[Path, str]], name: str) -> None:
    """The shipped file is what the command makes now (coefficients to 1e-5 relative: the
    file prints 6 significant digits), and its gains record it (airframe_sha256)."""
    new, old = load_airframe(fresh[name][0]), load_airframe(FILES[name])
    np.testing.assert_allclose(new.theta_mean, old.theta_mean, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(new.theta_std, old.theta_std, rtol=1e-5, atol=1e-9)
    pn, po = new.propulsion, old.propulsion
    np.testing.assert_allclose((*pn.ct, *pn.cp, pn.max_power_W), (*po.ct, *po.cp, po.max_power_W), rtol=1e-5)
    sha = hashlib.sha256(FILES[name].read_bytes()).hexdigest()
    for suffix in ("_gpc_va.npz", "_gpc.npz"):
        g = read_gain_file(REPO / "onboard" / "data" / f"{name.lower()}{suffix}")
        assert g.meta.airframe_name == name and g.meta.airframe_sha256 == sha
        assert ("V_a" in g.meta.measurement_names) == (suffix == "_gpc_va.npz")


@pytest.mark.parametrize("name", NAMES)
def test_trim_matches_the_flown_trim(name: str) -> None:
    """windgpc's trim of the file at the README's airspeed against the README's flown trim."""
    v, alpha, throttle, elevator = FLOWN[name]
    tol_a, tol_t, tol_e = TRIM_TOL[name]
    tr = trim(load_airframe(FILES[name]), airspeed_mps=v)
    assert math.degrees(tr.alpha_rad) == pytest.approx(alpha, abs=tol_a)
    assert tr.u[0] == pytest.approx(throttle, abs=tol_t)
    assert math.degrees(tr.u[2]) == pytest.approx(elevator, abs=tol_e)


def _accelerations(
    ac: JsbsimAircraft,
    af: Airframe,
    x: np.ndarray,
    u: np.ndarray,
    d_alpha: float = 0.0,
    d_beta: float = 0.0,
    d_rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
    d_u: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """JSBSim's (u, v, w)_dot and (p, q, r)_dot at windgpc's state x (still air) perturbed."""
    v = float(np.linalg.norm(x[6:9]))
    alpha = math.atan(x[8] / x[6]) + d_alpha
    beta = math.asin(x[7] / v) + d_beta
    vel = (v * math.cos(alpha) * math.cos(beta), v * math.sin(beta), v * math.sin(alpha) * math.cos(beta))
    state = FlightState((0.0, 0.0, -76.0), (0.0, float(x[4]), 0.0), vel, d_rates)
    r = ac.evaluate(state, tuple(float(u[i] + d_u[i]) for i in range(4)))
    return np.array([*r.accel_body_mps2, *r.angular_accel_body_radps2])


@pytest.mark.parametrize("name", NAMES)
def test_linearization_matches_jsbsim_finite_differences(name: str) -> None:
    """d(u_dot, w_dot, q_dot) / d(alpha, q, delta_e, delta_T) and d(v_dot, p_dot, r_dot) /
    d(beta, p, r, delta_a, delta_r) at trim: offline_synth.linearize of the file against
    central differences of JSBSim (module docstring). The couplings the schema has no place
    for (the propeller's gyroscopic moment, roll with alpha) are not compared."""
    af = load_airframe(FILES[name])
    lin = linearize(af)
    x, u = lin.trim.x, lin.trim.u
    ac = load_aircraft(name)
    v = float(np.linalg.norm(x[6:9]))
    a, b = lin.trim.alpha_rad, lin.trim.beta_rad
    A, B = lin.A[6:12], lin.B[6:12]
    ha, hb, hw, hu, ht = math.radians(0.25), math.radians(0.5), 0.05, math.radians(0.5), 0.01
    cases = {  # name: (JSBSim at +h minus at -h over 2h, windgpc's derivative, rows compared)
        "alpha": (
            lambda h: _accelerations(ac, af, x, u, d_alpha=h),
            ha,
            A[:, 6] * (-v * math.sin(a) * math.cos(b)) + A[:, 8] * v * math.cos(a) * math.cos(b),
            (0, 2, 4),
        ),
        "q": (lambda h: _accelerations(ac, af, x, u, d_rates=(0.0, h, 0.0)), hw, A[:, 10], (0, 2, 4)),
        "delta_e": (lambda h: _accelerations(ac, af, x, u, d_u=(0.0, 0.0, h, 0.0)), hu, B[:, 2], (0, 2, 4)),
        "delta_T": (lambda h: _accelerations(ac, af, x, u, d_u=(h, 0.0, 0.0, 0.0)), ht, B[:, 0], (0, 2, 4)),
        "beta": (
            lambda h: _accelerations(ac, af, x, u, d_beta=h),
            hb,
            A[:, 6] * (-v * math.cos(a) * math.sin(b))
            + A[:, 7] * v * math.cos(b)
            + A[:, 8] * (-v * math.sin(a) * math.sin(b)),
            (1, 3, 5),
        ),
        "p": (lambda h: _accelerations(ac, af, x, u, d_rates=(h, 0.0, 0.0)), hw, A[:, 9], (1, 3, 5)),
        "r": (lambda h: _accelerations(ac, af, x, u, d_rates=(0.0, 0.0, h)), hw, A[:, 11], (1, 3, 5)),
        "delta_a": (lambda h: _accelerations(ac, af, x, u, d_u=(0.0, h, 0.0, 0.0)), hu, B[:, 1], (1, 3, 5)),
        "delta_r": (lambda h: _accelerations(ac, af, x, u, d_u=(0.0, 0.0, 0.0, h)), hu, B[:, 3], (1, 3, 5)),
    }
    jsb, ours = {}, {}
    for k, (fn, h, d_windgpc, rows) in cases.items():
        d_jsbsim = (fn(h) - fn(-h)) / (2 * h)
        jsb[k], ours[k] = d_jsbsim[list(rows)], d_windgpc[list(rows)]
    for group in (("alpha", "q", "delta_e", "delta_T"), ("beta", "p", "r", "delta_a", "delta_r")):
        scale = np.max(np.abs(np.array([jsb[k] for k in group])), axis=0)  # per row
        for k in group:
            tol = 0.06 * np.abs(jsb[k]) + 0.002 * scale
            assert np.all(np.abs(ours[k] - jsb[k]) <= tol), (k, jsb[k], ours[k])


@pytest.mark.parametrize(
    ("name", "offset_z_m", "power_W"), [("Rascal110", 0.1016, 2000.0), ("Talon", -0.0254, 600.0)]
)
def test_propulsion_fit_recovers_the_model_geometry(name: str, offset_z_m: float, power_W: float) -> None:
    """Thrust line offset (Mass.xml CG vs Propulsion.xml thruster: 0.1016 m below the
    Rascal110's CG, 0.0254 m above the Talon's), the motors' power (Power110 2000 W, Power25
    600 W) and the clockwise propellers (sense 1: spin +1) from the evaluator alone (0.1 %)."""
    p = load_airframe(FILES[name]).propulsion
    assert p.model == "electric" and p.spin == 1.0 and p.thrust_angle_rad == 0.0
    assert p.thrust_offset_m[0] == 0.0 and p.thrust_offset_m[1] == 0.0
    assert p.thrust_offset_m[2] == pytest.approx(offset_z_m, rel=1e-3)
    assert p.max_power_W == pytest.approx(power_W, rel=1e-3)


def test_rascal110_moments_are_about_the_cg() -> None:
    """The reference-point offset moves Cma by (0.1016 dC_X/da + 0.0254 dC_Z/da) / c (module
    docstring; the fitted body-axis slopes at the trim alpha) and leaves the pure rate terms at
    Aero.xml's values (1 %): the fit is about the CG, not the XML's numbers."""
    af = load_airframe(FILES["Rascal110"])
    th = {c.name: c.mean for c in af.coefficients}
    a = trim(af).alpha_rad
    dcx, dcz = th["CXa"] + 2 * th["CXa2"] * a, th["CZa"]
    assert th["Cma"] == pytest.approx(-0.5 + (0.1016 * dcx + 0.0254 * dcz) / af.chord_m, rel=0.01)
    for k, xml in (("Cmq", -12.0), ("Cmad", -7.0), ("Clp", -0.4), ("Cnr", -0.15)):
        assert th[k] == pytest.approx(xml, rel=0.01), k
    assert abs(th["Cma"] + 0.5) > 0.2  # the XML's -0.5 is not the derivative about the CG


@pytest.mark.parametrize("name", NAMES)
def test_sigma_rule_and_pwm_map_are_sitls(name: str) -> None:
    """sigma >= max(0.2 |mean|, 0.002) (the rule, 6-digit rounding); the actuator map gives the
    PWM sitl's JSBSim engine writes (mixing.default_pwm_map, 1e-9 us) and reads them back;
    the gain's map is the same."""
    af = load_airframe(FILES[name])
    for c in af.coefficients:
        if c.declared:
            assert c.std >= sigma_of(c.mean, 0.0, FitOptions()) * (1 - 1e-5), c
    pwm_map = load_aircraft(name).info.pwm_map()
    g = read_gain_file(REPO / "onboard" / "data" / f"{name.lower()}_gpc_va.npz")
    mb = MeasurementBuilder(g, EstimatorConfig(), 1.0 / g.meta.rate_hz)
    rng = np.random.default_rng(15)
    for _ in range(20):
        u = [float(rng.uniform(0.0, 1.0)), *(float(v) for v in rng.uniform(-0.2, 0.2, 3))]
        ours, sitl = af.actuators.inputs_to_pwm(u), pwm_map.pwm(u)
        np.testing.assert_allclose(ours, sitl[: ours.size], atol=1e-9)
        back = mb.inputs_of(list(sitl), False)
        assert back is not None
        np.testing.assert_allclose(back, u, atol=1e-9)


def test_options_table_propulsion_and_channels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--propulsion table: the evaluated grid itself (thrust and torque residuals 0); --channels
    renumbers the outputs in the default map's order; the trim is the electric file's (1e-3)."""
    out = tmp_path / "talon_table.toml"
    assert (
        main(
            [
                "airframe",
                "--from-jsbsim",
                "Talon",
                "--out",
                str(out),
                "--propulsion",
                "table",
                "--channels",
                "5,6,7,8",
            ]
        )
        == 0
    )
    assert "thrust 0.00 %, torque 0.00 %" in capsys.readouterr().out
    af = load_airframe(out)
    assert af.propulsion.model == "thrust_table" and af.actuators.throttle == (8,)
    assert [s.outputs for s in af.actuators.surfaces] == [(5,), (6,), (7,)]
    tr, ref = trim(af), trim(load_airframe(FILES["Talon"]))
    assert tr.alpha_rad == pytest.approx(ref.alpha_rad, abs=1e-3)
    assert tr.u[0] == pytest.approx(ref.u[0], abs=1e-3)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--from-jsbsim", "NoSuchPlane"], "unknown aircraft 'NoSuchPlane'"),
        (["--from-jsbsim", "Talon", "--channels", "1,2,3"], "--channels needs 4 distinct outputs"),
        (["--from-jsbsim", "Talon", "--channels", "1,x"], "--channels: expected comma-separated"),
        (["--from-jsbsim", "Talon", "--sigma-fraction", "0"], "--sigma-fraction must be in (0, 1]"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "offline_synth", "airframe", *args, "--out", str(tmp_path / "x.toml")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("offline_synth: error: ") and message in lines[0]
    assert not (tmp_path / "x.toml").exists()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "offline_synth",
            "airframe",
            "--from-jsbsim",
            "Talon",
            "--out",
            str(tmp_path / "no" / "x.toml"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 2 and "is not a writable directory" in r.stderr
