"""Record the MTD baseline that tests/offline_synth/test_mtd_baseline.py holds the code to.

Run once, at commit b1eda6d1026a910b359b586dbf1344aa3a7b8603 (before the wider airframe schema
of issue #15 item 1), from the repository root:

    OPENBLAS_NUM_THREADS=1 .venv/bin/python tests/offline_synth/data/make_mtd_baseline.py

It writes tests/offline_synth/data/mtd_baseline_b1eda6d.npz: the MTD trim (at 20.3, 18 and
25 m/s, and for one Table 5 draw), the linearization (A, B, Pi and their sensitivities to the
23 coefficients), the shared model at random states, five Table 5 draws, sitl's fast model and
a 10 s RK4 integration, and the PWM <-> input maps of the airframe and of the runtime.
Re-running it on later code is how a deliberate change of a baseline would be recorded.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from offline_synth.airframe import load_airframe
from offline_synth.dynamics import ModelConstants, derivatives
from offline_synth.linearize import linearize
from offline_synth.trim import trim
from onboard.estimator_types import EstimatorConfig
from onboard.gain_file import read_gain_file
from onboard.measurement import MeasurementBuilder
from sitl.vehicle import FastConstants, Vehicle, derivatives_fast, specific_force_body

REPO = Path(__file__).resolve().parents[3]


def main() -> None:
    af = load_airframe()
    mc = ModelConstants.from_airframe(af)
    out: dict[str, np.ndarray] = {}
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.strip()
    out["commit"] = np.frombuffer(commit.encode(), dtype=np.uint8)
    trims = {"v20_3": trim(af), "v18": trim(af, airspeed_mps=18.0), "v25": trim(af, airspeed_mps=25.0)}
    th_draw = af.sample_theta(np.random.default_rng(99))
    trims["draw99"] = trim(af, th_draw)
    out["draw99_theta"] = th_draw
    for k, tr in trims.items():
        out[f"trim_{k}_x"], out[f"trim_{k}_u"] = tr.x, tr.u
        out[f"trim_{k}_scalars"] = np.array(
            [tr.alpha_rad, tr.thrust_N, tr.dthrust_du_r, tr.residual_norm, tr.iterations]
        )
    lin = linearize(af)
    for k in ("A", "B", "Pi", "dA", "dB", "dPi"):
        out[f"lin_{k}"] = getattr(lin, k)
    rng = np.random.default_rng(1234)
    n = 6
    xs, us, ws, wds, ths = [], [], [], [], []
    for _ in range(n):
        x = np.r_[
            rng.normal(0, 50, 3),
            rng.normal(0, 0.4, 3),
            20 + rng.normal(0, 2),
            rng.normal(0, 1.5, 2),
            rng.normal(0, 0.5, 3),
        ]
        xs.append(x)
        us.append(np.r_[rng.uniform(0.2, 0.9), rng.normal(0, 0.1, 3)])
        ws.append(rng.normal(0, 3, 3))
        wds.append(rng.normal(0, 1, 3))
        ths.append(af.sample_theta(rng))
    out["rand_x"], out["rand_u"], out["rand_w"] = np.array(xs), np.array(us), np.array(ws)
    out["rand_wdot"], out["rand_theta"] = np.array(wds), np.array(ths)
    out["rand_f"] = np.array([derivatives(xs[i], us[i], ws[i], ths[i], 1.225, mc) for i in range(n)])
    out["rand_f_wdot"] = np.array(
        [derivatives(xs[i], us[i], ws[i], ths[i], 1.1, mc, wdot_ned=wds[i]) for i in range(n)]
    )
    fc = FastConstants.from_model(mc)
    out["rand_fast"] = np.array(
        [
            derivatives_fast(list(xs[i]), list(us[i]), list(ws[i]), list(wds[i]), list(ths[i]), 1.1, fc)
            for i in range(n)
        ]
    )
    out["rand_sf"] = np.array(
        [specific_force_body(list(xs[i]), list(us[i]), list(ths[i]), 1.1, fc) for i in range(n)]
    )
    out["draws"] = np.array(
        [af.sample_theta(np.random.default_rng(7)) for _ in range(1)]
        + [af.sample_theta(rng) for _ in range(4)]
    )
    tr = trims["v20_3"]
    veh = Vehicle(af, af.theta_mean, tr.x, tr.u)
    traj = []
    for k in range(1000):
        t = 0.01 * k
        u_cmd = [
            tr.u[0] + 0.1 * np.sin(0.7 * t),
            0.05 * np.sin(1.3 * t),
            tr.u[2] + 0.03 * np.cos(0.9 * t),
            0.4 * np.sin(0.5 * t),
        ]  # the rudder command saturates at 0.35 rad
        w0 = [2 * np.sin(0.3 * t), 1.0, 0.2 * np.cos(t)]
        w1 = [2 * np.sin(0.3 * (t + 0.01)), 1.0, 0.2 * np.cos(t + 0.01)]
        veh.step(u_cmd, w0, w1, 0.01)
        if k % 100 == 99:
            traj.append([*veh.x, *veh.u_act, *veh.specific_force_body()])
    out["vehicle_traj"] = np.array(traj)
    u_list = np.array(
        [[0.25, 0.1, -0.2, 0.35], [0.0, -0.35, 0.35, 0.0], [1.0, 0.01, -0.02, 0.03], [0.5, 0.5, -0.5, 0.2]]
    )
    out["amap_u"] = u_list
    out["amap_pwm"] = np.array([af.actuators.inputs_to_pwm(u) for u in u_list])
    pwms = rng.uniform(1000, 2000, (8, 8))
    out["amap_pwm_in"] = pwms
    out["amap_inputs"] = np.array([af.actuators.pwm_to_inputs(p) for p in pwms])
    gain = read_gain_file(REPO / "onboard" / "data" / "mtd_gpc.npz")
    mb = MeasurementBuilder(gain, EstimatorConfig(), 0.02)
    out["meas_pwm"] = np.array([mb.inputs_of(list(p), False) for p in pwms])
    norm = rng.uniform(-1, 1, (8, 8))
    out["meas_norm_in"] = norm
    out["meas_norm"] = np.array([mb.inputs_of(list(p), True) for p in norm])
    path = Path(__file__).with_name("mtd_baseline_b1eda6d.npz")
    np.savez_compressed(path, **out)
    print(f"wrote {path} ({path.stat().st_size} bytes) at {commit}")


if __name__ == "__main__":
    main()
