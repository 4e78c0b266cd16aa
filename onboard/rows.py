"""The estimator's output: one EstimateRow per filter step, valid or not, and its invariants.

The core owns this type (issue #13 item 3): the estimator makes the rows, every sink
(onboard.sinks) receives them. Frames and units: NED (north, east, down), m/s for the wind,
m²/s² for (co)variances, ``time_s`` in seconds since the first sample of the run (the estimator
defines the origin; sinks write it as given so replay and live runs of the same log give the
same rows).

Invariants (:func:`check_row`, the one place they are checked; every constructor goes through
it): a one-line ``reason``; a valid row has a finite wind; an invalid row has a reason; the
arrays are float64 of shapes (3,), (3,), (3, 3) (and (3,) for the position) and read-only.
The fast constructors of the per-step path (:func:`step_row`, :func:`invalid_step_row`, and
the columnar replay's ``onboard.fastpath.rows.step_rows``) skip only the shape, dtype and
constant-field checks that their caller establishes by construction (they say which).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from onboard.consistency import ConsistencyState

_NAN3 = (math.nan, math.nan, math.nan)
_F64 = np.dtype(np.float64)
_isfinite = math.isfinite
_new = object.__new__


def check_row(valid: bool, wind_ned_mps: Sequence[float], reason: str) -> None:
    """Raise ValueError unless (valid, wind, reason) make a row: a one-line reason, a finite
    wind when valid, a non-empty reason when invalid. (A sum of finite entries is finite
    unless it overflows: the entries are checked one by one only then, or when it is not.)"""
    if "\n" in reason or "\r" in reason:
        raise ValueError("EstimateRow.reason must be one line")
    if valid:
        if not _isfinite(sum(wind_ned_mps)) and not all(map(_isfinite, wind_ned_mps)):
            raise ValueError("a valid EstimateRow needs a finite wind_ned_mps")
    elif not reason:
        raise ValueError("an invalid EstimateRow needs a reason")


def _ro(a: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """A read-only float64 copy of ``a`` (``np.array(a, dtype=float64, copy=True)``)."""
    if type(a) is np.ndarray and a.dtype is _F64:
        out = a.copy("K")  # what np.array(a, copy=True) does, without its argument parsing
    else:
        out = np.array(a, dtype=np.float64, copy=True)
    if out.shape != shape:
        raise ValueError(f"EstimateRow.{name} must have shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


def _read_only_view(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a[...]  # a view of a read-only array cannot be made writeable


#: Read-only NaN arrays for the invalid rows of EstimateRow.handed_over (shared by all of them).
NAN3_RO = _read_only_view(np.full(3, math.nan))
NAN33_RO = _read_only_view(np.full((3, 3), math.nan))


@dataclass(frozen=True)
class EstimateRow:
    """One output row.

    wind_ned_mps: mean wind (N, E, D), m/s; NaN when invalid.
    var_ned_m2ps2: variance of each component from parametric uncertainty, m²/s².
    cov_ned: full 3×3 covariance in NED, m²/s² (var_ned_m2ps2 is its diagonal).
    reason: why the row is invalid ("" when valid; never empty when invalid).
    parametric: False when no parameter variance is available (nominal filter): the zero
        variance then means "not computed", not "certain".
    position_ned_m: optional vehicle position (N, E, D) for the 3D track (rerun sink).
    time_usec: optional MAVLink timestamp for WIND_COV (default round(time_s·1e6)).
    alt_msl_m: optional altitude (MSL) for WIND_COV.wind_alt (NaN when unknown).
    airspeed, gain: with a no-airspeed fallback gain (issue #17 item 10), on a valid row not
        from the airspeed gain alone or with the airspeed not good: the airspeed's status
        ("ok", "none", "stale", "stuck", "implausible") and the gain the row is from
        ("airspeed", "no-airspeed", "blend"); None (the default): ok, the airspeed gain.
    cov_total_ned: the total error covariance of the wind estimate (issue #14), 3×3 m²/s²,
        NED: the noise-driven part (turbulence, sensor noise, the start and segment
        transients: onboard.error_cov) plus the parametric one (``cov_ned``). None when not
        computed (an invalid row before the filter ran, or a gain too large for it).
    turb_var_horiz_m2ps2, turb_var_vert_m2ps2: the turbulence estimate (onboard.turbulence),
        the variance of the wind about its mean per horizontal axis (σ_u² = σ_v²) and
        vertically (σ_w²), m²/s²: WIND_COV's var_horiz / var_vert. None when not estimated.
    consistency: the model-consistency monitor's state at the row's filter step (issue #18,
        onboard.consistency: the windowed NIS per group, the verdict); None without a step.
    """

    time_s: float
    valid: bool
    wind_ned_mps: NDArray[np.float64]
    var_ned_m2ps2: NDArray[np.float64]
    cov_ned: NDArray[np.float64]
    reason: str
    parametric: bool
    position_ned_m: NDArray[np.float64] | None = None
    time_usec: int | None = None
    alt_msl_m: float | None = None
    airspeed: str | None = None
    gain: str | None = None
    cov_total_ned: NDArray[np.float64] | None = None
    turb_var_horiz_m2ps2: float | None = None
    turb_var_vert_m2ps2: float | None = None
    consistency: ConsistencyState | None = None

    def __post_init__(self) -> None:
        # Normalized in the instance dict (what object.__setattr__ does on a frozen dataclass).
        d = self.__dict__
        d["time_s"] = float(self.time_s)
        d["valid"] = valid = bool(self.valid)
        d["parametric"] = bool(self.parametric)
        d["wind_ned_mps"] = wind = _ro(self.wind_ned_mps, (3,), "wind_ned_mps")
        d["var_ned_m2ps2"] = _ro(self.var_ned_m2ps2, (3,), "var_ned_m2ps2")
        d["cov_ned"] = _ro(self.cov_ned, (3, 3), "cov_ned")
        if self.position_ned_m is not None:
            d["position_ned_m"] = _ro(self.position_ned_m, (3,), "position_ned_m")
        if self.cov_total_ned is not None:
            d["cov_total_ned"] = _ro(self.cov_total_ned, (3, 3), "cov_total_ned")
        check_row(valid, wind.tolist(), self.reason)

    @classmethod
    def handed_over(
        cls,
        time_s: float,
        valid: bool,
        wind_ned_mps: NDArray[np.float64],
        var_ned_m2ps2: NDArray[np.float64],
        cov_ned: NDArray[np.float64],
        reason: str,
        parametric: bool,
        position_ned_m: NDArray[np.float64] | None = None,
        time_usec: int | None = None,
        alt_msl_m: float | None = None,
    ) -> EstimateRow:
        """The row ``EstimateRow(...)`` makes, for float64 arrays of the right shapes that the
        caller hands over (it keeps no reference it writes through): they are made read-only
        where they are instead of copied (the estimator's per-step path). Same checks."""
        for a, shape in ((wind_ned_mps, (3,)), (var_ned_m2ps2, (3,)), (cov_ned, (3, 3)),
                         (NAN3_RO if position_ned_m is None else position_ned_m, (3,))):  # fmt: skip
            if type(a) is not np.ndarray or a.dtype is not _F64 or a.shape != shape:
                raise ValueError(f"EstimateRow.handed_over: a float64 array of shape {shape} expected")
            a.setflags(write=False)
        check_row(valid, wind_ned_mps.tolist(), reason)
        row = _new(cls)
        row.__dict__.update(
            time_s=float(time_s), valid=bool(valid), wind_ned_mps=wind_ned_mps, var_ned_m2ps2=var_ned_m2ps2,
            cov_ned=cov_ned, reason=reason, parametric=bool(parametric), position_ned_m=position_ned_m,
            time_usec=time_usec, alt_msl_m=alt_msl_m, airspeed=None, gain=None,
            cov_total_ned=None, turb_var_horiz_m2ps2=None, turb_var_vert_m2ps2=None, consistency=None,
        )  # fmt: skip
        return row

    @property
    def var_total_ned_m2ps2(self) -> NDArray[np.float64]:
        """Diagonal of ``cov_total_ned`` (NaN when it is None), m²/s²."""
        c = self.cov_total_ned
        return NAN3_RO if c is None else c.diagonal()

    @classmethod
    def from_cov(
        cls,
        time_s: float,
        wind_ned_mps: ArrayLike,
        cov_ned: ArrayLike,
        parametric: bool,
        **optional: Any,
    ) -> EstimateRow:
        """A valid row; the variances are the covariance's diagonal."""
        cov = np.asarray(cov_ned, dtype=np.float64)
        return cls(
            time_s=time_s,
            valid=True,
            wind_ned_mps=np.asarray(wind_ned_mps, dtype=np.float64),
            var_ned_m2ps2=np.diag(cov).copy() if cov.shape == (3, 3) else cov,
            cov_ned=cov,
            reason="",
            parametric=parametric,
            **optional,
        )

    @classmethod
    def invalid(cls, time_s: float, reason: str, **optional: Any) -> EstimateRow:
        """An invalid row: NaN wind, variance and covariance, with its reason."""
        return cls(
            time_s=time_s,
            valid=False,
            wind_ned_mps=np.array(_NAN3),
            var_ned_m2ps2=np.array(_NAN3),
            cov_ned=np.full((3, 3), math.nan),
            reason=reason,
            parametric=False,
            **optional,
        )


def step_row(
    time_s: float, wind_ned_mps: NDArray[np.float64], cov_ned: NDArray[np.float64], parametric: bool,
    position_ned_m: NDArray[np.float64], time_usec: int, alt_msl_m: float | None = None,
) -> EstimateRow:  # fmt: skip
    """The valid row ``EstimateRow.handed_over`` makes of the estimator's own fresh float64
    arrays (wind (3,), covariance (3, 3), position (3,)), made read-only where they are, the
    variance a read-only view of the covariance's diagonal. Not re-checked: the arrays' dtype
    and shapes (WindFilter.step_ned and the estimator make them so) and time_s a float;
    checked (check_row): the finite wind."""
    check_row(True, wind_ned_mps.tolist(), "")
    wind_ned_mps.setflags(write=False)
    cov_ned.setflags(write=False)
    position_ned_m.setflags(write=False)
    row = _new(EstimateRow)
    row.__dict__.update(
        time_s=time_s, valid=True, wind_ned_mps=wind_ned_mps, var_ned_m2ps2=cov_ned.diagonal(),
        cov_ned=cov_ned, reason="", parametric=parametric, position_ned_m=position_ned_m,
        time_usec=time_usec, alt_msl_m=alt_msl_m, airspeed=None, gain=None,
            cov_total_ned=None, turb_var_horiz_m2ps2=None, turb_var_vert_m2ps2=None, consistency=None,
    )  # fmt: skip
    return row


def invalid_step_row(time_s: float, reason: str, parametric: bool, time_usec: int) -> EstimateRow:
    """The invalid row ``EstimateRow.handed_over`` makes with the shared read-only NaN arrays
    (no position). Not re-checked: the arrays (module constants); checked (check_row): a
    one-line, non-empty reason."""
    check_row(False, _NAN3, reason)
    row = _new(EstimateRow)
    row.__dict__.update(
        time_s=time_s, valid=False, wind_ned_mps=NAN3_RO, var_ned_m2ps2=NAN3_RO, cov_ned=NAN33_RO,
        reason=reason, parametric=parametric, position_ned_m=None, time_usec=time_usec, alt_msl_m=None,
        airspeed=None, gain=None,
            cov_total_ned=None, turb_var_horiz_m2ps2=None, turb_var_vert_m2ps2=None, consistency=None,
    )  # fmt: skip
    return row
