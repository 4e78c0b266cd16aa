"""Track frame, nominal track and validity of the LTI model: how a real flight is mapped onto it.

The linear model is about straight, level flight heading north at the trim airspeed in still
air (Eq. 17). A real flight is a sequence of straight segments in other directions, joined by
turns. For each segment:
- the track frame T is the NED frame rotated about down by the segment heading psi_s (the yaw
  when the segment starts, so a crab angle in a crosswind shows up as drift, which is what the
  filter turns into wind);
- the nominal track starts where the segment starts, X_nom(t) = X_0 + R_z(psi_s) [V_trim (t - t_0), 0, 0];
- measurement perturbations: Delta X = R_z(psi_s)^T (X - X_nom), Delta phi = phi,
  Delta theta = theta - theta_trim, Delta psi = wrap(psi - psi_s), body rates as they are;
- the wind estimate (and covariance) comes back to NED as w_NED = R_z(psi_s) w_T, R Sigma R^T.
The model is valid only near that condition: bank, yaw rate, pitch and heading departures past
the limits of EnvelopeConfig mark a step invalid with the reason (the checks:
onboard.gating.ValidityGate.envelope_problem), and a new segment starts once the flight has
been straight again for `settle_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def R_ned_from_track(psi_s: float) -> np.ndarray:
    """Rotation about the down axis by the segment heading."""
    c, s = math.cos(psi_s), math.sin(psi_s)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class EnvelopeConfig:
    """Limits of the straight-and-level envelope the LTI model stands for."""

    max_bank_rad: float = math.radians(15.0)
    max_yaw_rate_radps: float = math.radians(6.0)
    max_pitch_dev_rad: float = math.radians(15.0)
    max_heading_dev_rad: float = math.radians(20.0)
    min_speed_fraction: float = 0.6  # of the trim airspeed (ground speed where no airspeed)
    settle_s: float = 0.5


@dataclass(frozen=True)
class Segment:
    t0_s: float
    psi_s: float
    X0_ned_m: np.ndarray
    R_ned_from_track: np.ndarray
    cos_psi: float = 1.0  # cos(psi_s), sin(psi_s): R_ned_from_track's entries, as floats
    sin_psi: float = 0.0
    X0_floats: tuple[float, float, float] = (0.0, 0.0, 0.0)  # X0_ned_m, as floats


def start_segment(t_s: float, psi: float, X_ned: np.ndarray) -> Segment:
    R = R_ned_from_track(psi)
    X0 = np.array(X_ned, dtype=float)
    x0, y0, z0 = X0.tolist()
    return Segment(t_s, psi, X0, R, float(R[0, 0]), float(R[1, 0]), (x0, y0, z0))


def heading_residual_rates(dpsi: float, v_mps: float) -> tuple[float, float]:
    """Track-frame velocity the linear model leaves out when the heading is off psi_s (m/s).

    The aircraft moves at V along its heading, i.e. V [cos dpsi, sin dpsi] in the track frame;
    the model (linear about psi_s, Eq. (17)) has V [1, dpsi]. The difference,
    V [cos dpsi - 1, sin dpsi - dpsi] ~ V [-dpsi^2 / 2, -dpsi^3 / 6], integrated over the
    segment, is what Delta X_T holds beyond the model: uncorrected, the along-track part reads
    as a headwind of V dpsi^2 / 2 (0.3 m/s at dpsi = 10 deg, V = 20 m/s).
    """
    return v_mps * (math.cos(dpsi) - 1.0), v_mps * (math.sin(dpsi) - dpsi)


def measurement_perturbation(
    seg: Segment, t_s: float, x_m: float, y_m: float, z_m: float, phi: float, theta: float, psi: float,
    pqr: tuple[float, float, float], theta_trim: float, v_trim: float,
) -> list[float]:  # fmt: skip
    """Delta y = [Delta X_T (3), Delta phi, Delta theta, Delta psi, p, q, r] (9 floats).

    Delta X_T = R_z(psi_s)^T (X - X_0) - [V_trim (t - t_0), 0, 0], on floats (R_z^T: rows
    [c, s, 0], [-s, c, 0], [0, 0, 1]).
    """
    x0, y0, z0 = seg.X0_floats
    dn, de = x_m - x0, y_m - y0
    c, s = seg.cos_psi, seg.sin_psi
    return [
        c * dn + s * de - v_trim * (t_s - seg.t0_s), c * de - s * dn, z_m - z0,
        phi, theta - theta_trim, wrap_pi(psi - seg.psi_s), pqr[0], pqr[1], pqr[2],
    ]  # fmt: skip
