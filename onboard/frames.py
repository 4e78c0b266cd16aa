"""Track frame, nominal track and validity of the LTI model (DESIGN.md, "Runtime design problems").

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
configurable limits mark a step invalid with the reason, and a new segment starts once the
flight has been straight again for `settle_s`.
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


def envelope_violation(
    phi: float, theta: float, psi: float, r: float, speed_mps: float | None,
    theta_trim: float, v_trim: float, cfg: EnvelopeConfig, segment: Segment | None,
) -> str:  # fmt: skip
    """'' inside the envelope, else a one-line reason."""
    if abs(phi) > cfg.max_bank_rad:
        return f"turn: bank {math.degrees(phi):.1f} deg"
    if abs(r) > cfg.max_yaw_rate_radps:
        return f"turn: yaw rate {math.degrees(r):.1f} deg/s"
    if abs(theta - theta_trim) > cfg.max_pitch_dev_rad:
        return f"out of envelope: pitch {math.degrees(theta):.1f} deg"
    if speed_mps is not None and speed_mps < cfg.min_speed_fraction * v_trim:
        return f"out of envelope: speed {speed_mps:.1f} m/s (fixed-wing model needs ~{v_trim:.1f})"
    if segment is not None and abs(wrap_pi(psi - segment.psi_s)) > cfg.max_heading_dev_rad:
        return "heading left the segment"
    return ""


def start_segment(t_s: float, psi: float, X_ned: np.ndarray) -> Segment:
    return Segment(t_s, psi, np.array(X_ned, dtype=float), R_ned_from_track(psi))


def measurement_perturbation(
    seg: Segment, t_s: float, X_ned: np.ndarray, phi: float, theta: float, psi: float,
    pqr: tuple[float, float, float], theta_trim: float, v_trim: float, out: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Delta y = [Delta X_T (3), Delta phi, Delta theta, Delta psi, p, q, r] into `out` (9)."""
    R = seg.R_ned_from_track
    d = np.asarray(X_ned) - seg.X0_ned_m
    out[0:3] = R.T @ d
    out[0] -= v_trim * (t_s - seg.t0_s)
    out[3] = phi
    out[4] = theta - theta_trim
    out[5] = wrap_pi(psi - seg.psi_s)
    out[6], out[7], out[8] = pqr
    return out
