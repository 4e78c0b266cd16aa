"""ValidityGate: the EKF-reset evidence seen between two steps is all kept.

A position reset and a yaw reset noted before one step (they can come in one datagram on a live
link, in either order) used to leave only the last one's reason: tests/reliability/test_faults.py's
ekf-reset fault then read "yaw jumped" alone about one run in ten. The expected values below are
the closed forms of ValidityGate.check_jump: a position 30 m off its dead-reckoned value, and a
yaw step of 5 deg with zero body rates.
"""

from __future__ import annotations

import math

from onboard.alignment import StreamAlignment
from onboard.estimator_types import Counters, EstimatorConfig
from onboard.gating import ValidityGate
from onboard.records import Attitude, PositionNed


def _gate() -> tuple[ValidityGate, Counters]:
    cfg = EstimatorConfig()
    counters = Counters()
    align = StreamAlignment(cfg.health, cfg.expected_rate_hz, 0.02)
    return ValidityGate(cfg, align, counters, 0.02, 0.05, 20.3), counters


def _pos(t_us: int, x: float) -> PositionNed:
    return PositionNed(time_boot_us=t_us, x_m=x, y_m=0.0, z_m=-50.0, vx_mps=0.0, vy_mps=0.0, vz_mps=0.0)


def _att(t_us: int, yaw_deg: float) -> Attitude:
    return Attitude(t_us, 0.0, 0.0, math.radians(yaw_deg), 0.0, 0.0, 0.0)


def test_position_and_yaw_resets_before_one_step_are_both_reported() -> None:
    for order in ("position first", "yaw first"):
        gate, counters = _gate()
        jumps = [(_pos(0, 0.0), _pos(20_000, 30.0)), (_att(0, 0.0), _att(20_000, 5.0))]
        for prev, rec in jumps if order == "position first" else jumps[::-1]:
            gate.check_jump(prev, rec, 0.02)
        reason = gate.stream_problem(0.04)
        assert reason is not None and reason.startswith("EKF reset: "), (order, reason)
        assert "position jumped 30.0 m" in reason and "yaw jumped 5.0 deg" in reason, (order, reason)
        assert counters.ekf_resets == 2
        assert gate.ekf_reset is None  # consumed by the step


def test_one_reset_reads_as_before() -> None:
    gate, _ = _gate()
    gate.check_jump(_pos(0, 0.0), _pos(20_000, 30.0), 0.02)
    assert gate.stream_problem(0.04) == "EKF reset: position jumped 30.0 m"
