"""The rows of many filter steps at once (the columnar replay's :func:`onboard.rows.step_row`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from onboard.rows import EstimateRow

_new = object.__new__


def step_rows(
    times_s: Sequence[float], winds: NDArray[np.float64], covs: NDArray[np.float64], parametric: bool,
    positions: NDArray[np.float64], times_usec: Sequence[int],
) -> list[EstimateRow]:  # fmt: skip
    """:func:`onboard.rows.step_row` of each of k steps, from the estimator's fresh (k, 3),
    (k, 3, 3) and (k, 3) float64 arrays: the rows hold read-only views of them (the blocks are
    made read-only). Not re-checked: dtype and shapes (WindFilter.step_many makes them so),
    valid and reason (constants); checked: the one invariant left of onboard.rows.check_row,
    a finite wind, for the whole block at once."""
    if not bool(np.isfinite(winds).all()):
        raise ValueError("a valid EstimateRow needs a finite wind_ned_mps")
    for a in (winds, covs, positions):
        a.setflags(write=False)
    rows = []
    new = _new
    for t, w, c, x, tu in zip(times_s, winds, covs, positions, times_usec, strict=True):
        row = new(EstimateRow)
        row.__dict__.update(
            time_s=t, valid=True, wind_ned_mps=w, var_ned_m2ps2=c.diagonal(), cov_ned=c, reason="",
            parametric=parametric, position_ned_m=x, time_usec=tu, alt_msl_m=None, airspeed=None, gain=None,
            cov_total_ned=None, turb_var_horiz_m2ps2=None, turb_var_vert_m2ps2=None, consistency=None,
        )  # fmt: skip
        rows.append(row)
    return rows
