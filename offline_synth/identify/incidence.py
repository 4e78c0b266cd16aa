"""The lift's constant: the angle of attack's level from the flight path, averaged over the log.

The moment equations and the axial balance take alpha from the measured normal force solved in
the base's C_Z (offline_synth.identify.axial.stand_in_alpha): gust-free, but its *level* is the
base's. A draw whose CZ0 differs from the base's by its Table 5 sigma (0.074) flies 1 deg from
where that stand-in puts it; the identified file then trims 1 deg off the flown attitude, the
gravity's share of the axial balance moves by m g 0.02 and the trim's thrust with it (one of the
campaign's draws had no trim at all: the thrust it asked for was below the propeller model's
least). The attitude measures alpha's level, gusts aside: with the air-relative velocity

    v_air_b = R_bn (v_ned - w),   w = (w_n, w_e, 0) constant per log,
    alpha_kin = atan2(v_air_b,z, v_air_b,x)                                   (Eq. (5), (12))

alpha_kin differs from the true alpha by the vertical gust over V, of zero mean. Over the log,

    CZ0 = CZ0_base + CZa (mean(alpha_stand_in - alpha_kin))

(C_Z(alpha_stand_in; theta_base) = C_Z(alpha; theta) to first order in the offset; for a
lift/drag file CL0 = base - dCZ0 / cos alpha_trim, from C_Z = -C_D sin a - C_L cos a). The wind w
is the side-force fit's (offline_synth.identify.sideslip.estimate_wind: the pitot against the
GNSS velocity along the body x axis, over the whole log); it needs the heading to turn (a
racetrack: both legs and the turns), and a log with one heading is not used. The sigma: the
blocks' (axial.BLOCK_S) scatter, corrected for
their lag-one correlation, times |CZa|, with CZa's own sigma times the offset. What it cannot
see: a pitch attitude bias of the autopilot (an IMU not levelled to the body axes); the report
gives the offset in degrees for the user to judge it against their AHRS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offline_synth.airframe import Airframe
from offline_synth.errors import IdentifyError
from offline_synth.identify.axial import ar1, block_means, log_alpha
from offline_synth.identify.equations import BodySignals
from offline_synth.identify.flight_log import FlightLog
from offline_synth.identify.sideslip import estimate_wind, kinematic_flow_angles


@dataclass(frozen=True)
class IncidenceFit:
    """The stand-in alpha's offset from the flight path's, and dCZ0 = CZa times it."""

    offset_rad: float  # mean(alpha_stand_in - alpha_kin)
    offset_sigma_rad: float
    dCZ0: float
    dCZ0_sigma: float
    n_blocks: int
    ar1: float
    winds_ned_mps: tuple[tuple[float, float, float], ...]  # per log used
    skipped: tuple[str, ...]  # a line per log not used


def fit_incidence(
    logs: Sequence[tuple[FlightLog, BodySignals]],
    af: Airframe,
    alpha_trim_rad: float,
    cza: tuple[float, float],
) -> IncidenceFit | None:
    """The offset over ``logs`` (module docstring); ``cza`` = (CZa, its sigma) at trim, the base's
    effective derivative. None when no log can be used (``skipped`` then lost: run says why)."""
    parts: list[NDArray[np.float64]] = []
    winds: list[tuple[float, float, float]] = []
    skipped: list[str] = []
    for li, (log, sig) in enumerate(logs):
        try:
            w = estimate_wind(log).wind_ned_mps
        except IdentifyError as exc:
            skipped.append(str(exc))
            continue
        a_s, _ = log_alpha(log, sig, af, af.theta_mean, alpha_trim_rad)
        d = block_means(a_s - kinematic_flow_angles(log, w)[0], log.dt_s)
        if len(d) == 0:
            skipped.append(f"{log.path}: shorter than a block")
            continue
        winds.append((float(w[0]), float(w[1]), float(w[2])))
        parts.append(np.column_stack([d, np.full(len(d), li)]))
    if not parts:
        return None
    b = np.concatenate(parts)
    d, which = b[:, 0], b[:, 1].astype(np.int64)
    mean = float(np.mean(d))
    res = d - mean
    r1 = ar1(res, which)
    s_mean = math.sqrt(float(res @ res) / max(len(d) - 1, 1) / len(d) * (1.0 + r1) / (1.0 - r1))
    k, sk = cza
    return IncidenceFit(
        offset_rad=mean,
        offset_sigma_rad=s_mean,
        dCZ0=k * mean,
        dCZ0_sigma=math.hypot(k * s_mean, sk * mean),
        n_blocks=len(d),
        ar1=r1,
        winds_ned_mps=tuple(winds),
        skipped=tuple(skipped),
    )
