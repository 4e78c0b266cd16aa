"""The estimator's typed configuration, counters and observer record (onboard.estimator).

Their own module so that the estimator's parts (onboard.alignment, onboard.gating,
onboard.measurement, onboard.fastpath.feed) import them without importing the Estimator that
composes them: the imports run one way (ARCHITECTURE.md, "Packages and their rules").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from onboard.consistency import ConsistencyConfig, ConsistencyState
from onboard.error_cov import UncertaintyConfig
from onboard.frames import EnvelopeConfig
from onboard.rows import EstimateRow
from onboard.stream_health import HealthConfig

#: What _measure gives a step that may feed the filter: du, dy and the position X (m, NED), and
#: its StepUncertainty.
Measured = tuple[list[float], list[float], float, float, float, "StepUncertainty"]


@dataclass(frozen=True)
class StepUncertainty:
    """A step's noise-driven wind-error covariances (NED, 3×3, read-only; None: not available)
    of the filter (``va``) and of the no-airspeed fallback (``na``), the turbulence estimate
    (σ_u² = σ_v², σ_w², m²/s²), and the convergence gate's limit on the row's total horizontal
    1-σ (m/s; None: no gate)."""

    va: NDArray[np.float64] | None
    na: NDArray[np.float64] | None
    var_horiz_m2ps2: float
    var_vert_m2ps2: float
    limit_mps: float | None


@dataclass(frozen=True)
class EstimatorConfig:
    stale_periods: float = 4.0  # a stream is stale after this many of its nominal periods
    nominal_period_s: dict[str, float] = field(
        default_factory=lambda: {"attitude": 0.01, "position": 1 / 30, "actuators": 0.1}
    )
    min_stale_s: float = 0.1  # never call a stream stale sooner than this
    max_stale_s: float = 1.5  # a slow stream (low telemetry rate) is never trusted longer
    reboot_jump_s: float = 1.0
    max_gap_s: float = 5.0
    input_trim_tau_s: float | None = 30.0  # None: perturb about the model's trim (MeasurementBuilder.build)
    adapt_pitch_trim: bool = True
    # Remove from Delta X_T the second-order track-frame motion of a heading off psi_s
    # (frames.heading_residual_rates), integrated over the segment (trapezoid rule).
    heading_residual: bool = True
    gate_tau_s: float = 1.0  # time constant of the low-passed bank / yaw rate used for gating
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    position_jump_m: float = 5.0  # EKF reset: position off its dead-reckoned value by more
    yaw_jump_rad: float = math.radians(3.0)  # EKF reset: yaw step not explained by the rates
    jump_check_max_dt_s: float = 0.5  # only between samples closer than this
    airspeed_stale_s: float = 1.0  # with an airspeed gain: VFR_HUD (PX4: 4-10 Hz) older is stale
    # The airspeed checks with a fallback (no-airspeed) gain (onboard.gating.AirspeedCheck):
    # stuck: within airspeed_resolution_mps of one value for more than airspeed_stuck_s while
    # the groundspeed moved by more than 1 m/s or the throttle by more than 0.05 in that time;
    # implausible: NaN, outside [0.5, 2] V_trim, or further than airspeed_wind_margin_mps from
    # |v_ground - wind| (the no-airspeed filter's wind, checked every 5 s after 30 s).
    airspeed_stuck_s: float = 3.0
    airspeed_resolution_mps: float = 0.05
    airspeed_wind_margin_mps: float = 6.0
    airspeed_recover_s: float = 5.0  # good this long before the airspeed gain is used again
    airspeed_blend_s: float = 2.0  # a switch whose estimates differ by > 0.3 m/s is blended over this
    # Autopilot reboot: wind states are carried across an outage (receive clock) up to this
    # long (the air mass does not change in seconds); longer or unknown: the filter restarts.
    carry_wind_max_s: float = 30.0
    # Delivered rate and link faults per stream (onboard.stream_health); expected rates per
    # stream ("attitude", "position", "actuators"): on a live link the rates requested.
    health: HealthConfig = field(default_factory=HealthConfig)
    expected_rate_hz: dict[str, float] = field(default_factory=dict)
    # The total error covariance, the turbulence estimate and the convergence gate (issue #14)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    # The model-consistency check from the innovations (issue #18)
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)


@dataclass(frozen=True)
class FilterStepInput:
    """What one filter step is fed (the estimator's public observer, `Estimator(observer=...)`):
    the perturbations du (4) and dy (n_y) in the segment's track frame, the segment's index
    (counters.segments at the step), its rotation R_ned_from_track and heading psi_s (rad), and
    the autopilot time of the step."""

    segment: int
    time_usec: int
    du: tuple[float, ...]
    dy: tuple[float, ...]
    R_ned_from_track: NDArray[np.float64]
    psi_s_rad: float


@dataclass
class Counters:
    records: int = 0
    duplicates: int = 0
    reordered: int = 0
    reboots: int = 0
    steps: int = 0
    valid_steps: int = 0
    skipped_steps: int = 0
    segments: int = 0
    bad_values: int = 0
    ekf_resets: int = 0
    converging: int = 0  # filter steps whose row is invalid as "converging" (issue #14 item 4)
    mismatch_rows: int = 0  # filter steps whose row is invalid as "model mismatch" (issue #18)

    def note_converging(self) -> None:
        """A filter step's row invalid as "converging": counted, and under that reason."""
        self.converging += 1
        self.invalid_reasons["converging"] = self.invalid_reasons.get("converging", 0) + 1
    def note_mismatch(self, was_converging: bool) -> None:
        """A filter step's row invalid as "model mismatch" (counted under that reason only)."""
        self.mismatch_rows += 1
        r = self.invalid_reasons
        if was_converging:
            self.converging -= 1
            r["converging"] -= 1
        r["model mismatch"] = r.get("model mismatch", 0) + 1

    invalid_reasons: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


_GAIN_NAMES = ("airspeed", "no-airspeed", "blend")


def mark_airspeed(row: EstimateRow, status: str, src: int) -> None:
    """A valid row not from the airspeed filter alone, or with the airspeed not good (issue #17
    item 10): its ``airspeed`` status and ``gain`` (0 "airspeed", 1 "no-airspeed", 2 "blend"),
    set in the estimator's own fresh row (EstimateRow's fields; None: ok, the airspeed gain)."""
    row.__dict__.update(airspeed=status, gain=_GAIN_NAMES[src])


def attach_uncertainty(row: EstimateRow, u: StepUncertainty, src: int) -> bool:
    """Give a filter step's row its total covariance (the noise-driven part of the filter the
    row is from, ``src`` as FilterPair's: 0, 1, 2 = blend, plus the row's parametric one) and
    the turbulence estimate. The convergence gate (issue #14 item 4): when that total's
    horizontal 1-σ (the worst direction's: √ of the north-east block's largest eigenvalue) is
    above the limit, or the row has no total, the row becomes invalid "converging: sigma_h X
    m/s", its wind and covariances kept. True when it did (the caller counts it)."""
    noise = u.va if src == 0 else u.na if src == 1 else _larger(u.va, u.na)
    d = row.__dict__
    d["turb_var_horiz_m2ps2"] = u.var_horiz_m2ps2
    d["turb_var_vert_m2ps2"] = u.var_vert_m2ps2
    if noise is None:
        return False  # (no error model for this gain: onboard.error_cov.UncertaintyConfig.max_states)
    tot = row.cov_ned + noise
    tot.setflags(write=False)
    d["cov_total_ned"] = tot
    limit = u.limit_mps
    if limit is None:
        return False
    (a, b, _), (_, c, _) = tot[0].tolist(), tot[1].tolist()
    sh2 = 0.5 * (a + c) + math.sqrt(0.25 * (a - c) * (a - c) + b * b)
    if sh2 < limit * limit:
        return False
    d["valid"] = False
    d["reason"] = f"converging: sigma_h {math.sqrt(sh2):.1f} m/s"
    return True


def attach_consistency(row: EstimateRow, c: ConsistencyState, invalidate: bool, counters: Counters) -> None:
    """Give a filter step's row the consistency monitor's state (onboard.consistency); in a
    mismatch (and ``invalidate``) the row becomes invalid with the mismatch's reason, its wind
    and covariances kept (no WIND_COV is sent for it), counted (Counters.note_mismatch; out of
    "converging" if it was that)."""
    d = row.__dict__
    d["consistency"] = c
    if c.status != "mismatch" or not invalidate:
        return
    counters.note_mismatch(not d["valid"] and d["reason"].startswith("converging"))
    d["valid"] = False
    d["reason"] = c.reason


def _larger(a: NDArray[np.float64] | None, b: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    if a is None or b is None:
        return a if b is None else b
    return a if float(np.trace(a)) >= float(np.trace(b)) else b
