"""Issue #15 item 1: the wider airframe schema leaves every MTD result as it was.

Source of every expected value: tests/offline_synth/data/mtd_baseline_b1eda6d.npz, recorded by
tests/offline_synth/data/make_mtd_baseline.py from the code at commit
b1eda6d1026a910b359b586dbf1344aa3a7b8603, before the schema grew (23 coefficients, one surface
limit, no mixing). Tolerance 1e-12 relative to each array's largest entry (the brief's bound;
measured: bit for bit on this machine). The new coefficients are 0 for the MTD; their
sensitivities are new, so only the first 23 slices of dA, dB, dPi are compared.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from offline_synth.airframe import COEFFICIENT_NAMES, TABLE5_NAMES, load_airframe
from offline_synth.dynamics import ModelConstants, derivatives
from offline_synth.linearize import linearize
from offline_synth.trim import trim
from onboard.estimator_types import EstimatorConfig
from onboard.gain_file import read_gain_file
from onboard.measurement import MeasurementBuilder
from sitl.vehicle import FastConstants, Vehicle, derivatives_fast, specific_force_body

REPO = Path(__file__).resolve().parents[2]
BASE = np.load(Path(__file__).with_name("data") / "mtd_baseline_b1eda6d.npz")
N_EXTRA = len(COEFFICIENT_NAMES) - len(TABLE5_NAMES)


def _close(got: np.ndarray, ref: np.ndarray, what: str) -> None:
    got, ref = np.asarray(got, dtype=float), np.asarray(ref, dtype=float)
    assert got.shape == ref.shape, what
    scale = max(float(np.abs(ref).max()), 1e-300)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * scale, err_msg=what)


def _theta(t23: np.ndarray) -> np.ndarray:
    return np.r_[t23, np.zeros(N_EXTRA)]


@pytest.fixture(scope="module")
def af():  # type: ignore[no-untyped-def]
    return load_airframe()


def test_baseline_is_from_the_commit_before_the_schema() -> None:
    assert BASE["commit"].tobytes().decode() == "b1eda6d1026a910b359b586dbf1344aa3a7b8603"


@pytest.mark.parametrize("case", ["v20_3", "v18", "v25", "draw99"])
def test_mtd_trim_unchanged(af, case: str) -> None:  # type: ignore[no-untyped-def]
    kw = {"v18": {"airspeed_mps": 18.0}, "v25": {"airspeed_mps": 25.0}}.get(case, {})
    theta = _theta(BASE["draw99_theta"]) if case == "draw99" else None
    tr = trim(af, theta, **kw)  # type: ignore[arg-type]
    _close(tr.x, BASE[f"trim_{case}_x"], "x")
    _close(tr.u, BASE[f"trim_{case}_u"], "u")
    ref = BASE[f"trim_{case}_scalars"]
    _close(np.array([tr.alpha_rad, tr.thrust_N, tr.dthrust_du_r]), ref[:3], "alpha, thrust, dT/du")
    assert tr.residual_norm <= 1e-9 and tr.iterations == int(ref[4])
    assert tr.beta_rad == 0.0 and tr.u[1] == 0.0 and tr.u[3] == 0.0  # the symmetric trim


def test_mtd_linearization_unchanged(af) -> None:  # type: ignore[no-untyped-def]
    lin = linearize(af)
    for k in ("A", "B", "Pi"):
        _close(getattr(lin, k), BASE[f"lin_{k}"], k)
    for k in ("dA", "dB", "dPi"):
        got = getattr(lin, k)
        assert got.shape[0] == len(COEFFICIENT_NAMES)
        _close(got[: len(TABLE5_NAMES)], BASE[f"lin_{k}"], k)


def test_mtd_model_and_draws_unchanged(af) -> None:  # type: ignore[no-untyped-def]
    """The shared model at random states (Table 5 draws, wind, wind rate) and the draws
    themselves: Airframe.sample_theta draws for the 23 declared coefficients only."""
    mc = ModelConstants.from_airframe(af)
    x, u, w, wd, th = (BASE[k] for k in ("rand_x", "rand_u", "rand_w", "rand_wdot", "rand_theta"))
    for i in range(x.shape[0]):
        _close(derivatives(x[i], u[i], w[i], _theta(th[i]), 1.225, mc), BASE["rand_f"][i], "f")
        _close(derivatives(x[i], u[i], w[i], _theta(th[i]), 1.1, mc, wdot_ned=wd[i]),
               BASE["rand_f_wdot"][i], "f with wdot")  # fmt: skip
    first = af.sample_theta(np.random.default_rng(7))
    _close(first[:23], BASE["draws"][0], "draw")
    assert not np.any(first[23:])


def test_sitl_vehicle_unchanged(af) -> None:  # type: ignore[no-untyped-def]
    """sitl's fast model, its specific force and a 10 s RK4 flight with wind and a saturating
    rudder command, sampled every second (see make_mtd_baseline.py)."""
    fc = FastConstants.from_model(ModelConstants.from_airframe(af))
    x, u, w, wd, th = (BASE[k] for k in ("rand_x", "rand_u", "rand_w", "rand_wdot", "rand_theta"))
    for i in range(x.shape[0]):
        got = derivatives_fast(list(x[i]), list(u[i]), list(w[i]), list(wd[i]), list(_theta(th[i])), 1.1, fc)
        _close(np.array(got), BASE["rand_fast"][i], "derivatives_fast")
        _close(np.array(specific_force_body(list(x[i]), list(u[i]), list(th[i]), 1.1, fc)),
               BASE["rand_sf"][i], "specific force")  # fmt: skip
    tr = trim(af)
    veh = Vehicle(af, af.theta_mean, tr.x, tr.u)
    traj = []
    for k in range(1000):
        t = 0.01 * k
        u_cmd = [tr.u[0] + 0.1 * np.sin(0.7 * t), 0.05 * np.sin(1.3 * t),
                 tr.u[2] + 0.03 * np.cos(0.9 * t), 0.4 * np.sin(0.5 * t)]  # fmt: skip
        w0 = [2 * np.sin(0.3 * t), 1.0, 0.2 * np.cos(t)]
        w1 = [2 * np.sin(0.3 * (t + 0.01)), 1.0, 0.2 * np.cos(t + 0.01)]
        veh.step(u_cmd, w0, w1, 0.01)
        if k % 100 == 99:
            traj.append([*veh.x, *veh.u_act, *veh.specific_force_body()])
    _close(np.array(traj), BASE["vehicle_traj"], "trajectory")


def test_pwm_maps_unchanged(af) -> None:  # type: ignore[no-untyped-def]
    """The MTD's PWM outputs (what sitl writes) and the shipped v2 gain's PWM -> inputs (what
    the runtime reads) are what they were, bit for bit: the v2 arithmetic is kept."""
    amap = af.actuators
    np.testing.assert_array_equal(np.array([amap.inputs_to_pwm(u) for u in BASE["amap_u"]]),
                                  BASE["amap_pwm"])  # fmt: skip
    _close(np.array([amap.pwm_to_inputs(p) for p in BASE["amap_pwm_in"]]), BASE["amap_inputs"], "inputs")
    gain = read_gain_file(REPO / "onboard" / "data" / "mtd_gpc.npz")
    assert gain.meta.schema_version == 2
    mb = MeasurementBuilder(gain, EstimatorConfig(), 0.02)
    np.testing.assert_array_equal(np.array([mb.inputs_of(list(p), False) for p in BASE["amap_pwm_in"]]),
                                  BASE["meas_pwm"])  # fmt: skip
    np.testing.assert_array_equal(np.array([mb.inputs_of(list(p), True) for p in BASE["meas_norm_in"]]),
                                  BASE["meas_norm"])  # fmt: skip
    assert amap.to_dict() == dict(gain.meta.actuator_mapping)  # the MTD's map: still the v2 form
