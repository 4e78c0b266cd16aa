"""The heading residual (frames.heading_residual_rates, EstimatorConfig.heading_residual).

The linear model (Eq. (17), about the segment heading psi_s) moves the aircraft by V [1, dpsi]
in the track frame; it really moves by V [cos dpsi, sin dpsi]. Reference: closed forms of the
integrals for a synthetic straight flight in still air at the trim airspeed whose heading
turns slowly (3 deg/s, inside the envelope) by 12 deg after the segment has started, then
holds: the along-track measurement perturbation Delta X_T[0] the filter receives is, without
the correction, -V int (1 - cos dpsi) dt, and 0 with it (the model has nothing along track
for a heading offset); the cross-track one is V int dpsi dt with it (what the model has).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from onboard.cli import load_gain
from onboard.estimator import Estimator, EstimatorConfig
from onboard.frames import heading_residual_rates
from onboard.records import ActuatorOutputs, Attitude, PositionNed, Received, VfrHud

RATE_HZ = 50.0
T_TURN0, T_TURN1 = 4.0, 8.0  # the heading turns by DPSI between these times
DPSI = math.radians(12.0)
T_END = 28.0


def _heading(t: float, psi0: float) -> float:
    return psi0 + DPSI * min(max((t - T_TURN0) / (T_TURN1 - T_TURN0), 0.0), 1.0)


def _flight(gain: Any) -> list[Received]:
    """Records at 50 Hz: attitude (rates consistent with the heading), position and velocity
    integrated exactly (trapezoid, 1 ms substeps), airspeed V_trim, actuators at trim."""
    m = gain.meta.actuator_mapping
    v = gain.meta.trim_airspeed_mps
    theta = float(gain.x_trim[4])
    u = np.asarray(gain.u_trim, dtype=float)
    half = 0.5 * (m["pwm_max_us"] - m["pwm_min_us"])
    pwm = [1500.0] * 16
    for ch in m["throttle"]:
        pwm[ch - 1] = m["pwm_min_us"] + u[0] * (m["pwm_max_us"] - m["pwm_min_us"])
    for i, name in enumerate(("aileron", "elevator", "rudder"), start=1):
        for ch in m[name]:
            pwm[ch - 1] = m["pwm_center_us"] + u[i] / m["surface_max_rad"] * half * m[f"{name}_sign"]
    psi0 = math.radians(30.0)
    out: list[Received] = []
    x = y = 0.0
    boot_us = 100_000_000
    n = round(T_END * RATE_HZ)
    for k in range(n):
        t = k / RATE_HZ
        if k:
            for j in range(20):  # position: 1 ms trapezoid substeps of V [cos psi, sin psi]
                a, b = t - (20 - j) * 1e-3, t - (19 - j) * 1e-3
                pa, pb = _heading(a, psi0), _heading(b, psi0)
                x += 0.5e-3 * v * (math.cos(pa) + math.cos(pb))
                y += 0.5e-3 * v * (math.sin(pa) + math.sin(pb))
        psi = _heading(t, psi0)
        r = DPSI / (T_TURN1 - T_TURN0) if T_TURN0 <= t < T_TURN1 else 0.0
        tb = boot_us + round(t * 1e6)
        recv = 1_700_000_000.0 + t
        out.append(Received(Attitude(tb, 0.0, theta, psi, 0.0, 0.0, r), 1, 1, 0, recv))
        out.append(
            Received(PositionNed(tb, x, y, -100.0, v * math.cos(psi), v * math.sin(psi), 0.0), 1, 1, 0, recv)
        )
        out.append(Received(VfrHud(v, v, math.degrees(psi) % 360, 50.0, 100.0, 0.0), 1, 1, 0, recv))
        if k % 5 == 0:
            out.append(Received(ActuatorOutputs(tb, tuple(pwm), False, 0, "SERVO_OUTPUT_RAW"), 1, 1, 0, recv))
    return out


def _dy(correct: bool) -> list[tuple[float, list[float]]]:
    gain = load_gain(None)
    est = Estimator(gain, EstimatorConfig(heading_residual=correct))
    got: list[tuple[float, list[float]]] = []
    inner = est.filter.step_ned

    def step(du: list[float], dy: list[float]) -> Any:
        seg = est._segment
        assert seg is not None
        got.append((est.counters.segments, list(dy)))
        return inner(du, dy)

    est.filter.step_ned = step  # type: ignore[method-assign]
    rows = est.feed_many(_flight(gain))
    assert est.counters.valid_steps > 0.9 * len(rows)  # filter steps (valid or still converging)
    assert est.counters.segments == 1  # one straight segment, the heading change inside the envelope
    return got


def test_heading_residual_rates_closed_form() -> None:
    for d in (0.0, 0.05, -0.2, 0.35):
        a, c = heading_residual_rates(d, 20.0)
        assert a == 20.0 * (math.cos(d) - 1.0) and c == 20.0 * (math.sin(d) - d)
    a, c = heading_residual_rates(math.radians(10.0), 20.0)
    assert abs(a + 20.0 * math.radians(10.0) ** 2 / 2) < 2e-3  # ~ -V dpsi^2 / 2
    assert abs(c + 20.0 * math.radians(10.0) ** 3 / 6) < 1e-4  # ~ -V dpsi^3 / 6


def test_along_track_perturbation_without_and_with_the_correction() -> None:
    gain = load_gain(None)
    v = gain.meta.trim_airspeed_mps
    raw, corrected = _dy(False), _dy(True)
    assert len(raw) == len(corrected) > 1000
    # The segment starts at the first valid step, t0 (before the heading turns): the closed
    # form of the integrals from t0 to the last step.
    t0 = T_END - len(raw) / RATE_HZ + 1.0 / RATE_HZ
    t1 = T_END - 1.0 / RATE_HZ
    ts = np.linspace(t0, t1, 20001)
    dpsi = np.array([_heading(t, 0.0) for t in ts])
    along = -v * np.trapezoid(1.0 - np.cos(dpsi), ts)  # about -V dpsi^2/2 (t1 - T_TURN1) - ...
    cross = v * np.trapezoid(dpsi, ts)
    assert along < -8.0  # ~ -9 m: what the uncorrected filter reads as a ~0.45 m/s headwind
    assert abs(raw[-1][1][0] - along) < 0.02 * abs(along)
    assert abs(corrected[-1][1][0]) < 0.02  # m: the model's along-track motion, nothing
    assert abs(corrected[-1][1][1] - cross) < 0.01 * abs(cross)
    assert max(abs(d[1][0]) for d in corrected) < 0.02
