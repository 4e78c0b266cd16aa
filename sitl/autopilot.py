"""A small fixed-wing autopilot in the spirit of PX4's: L1 guidance, TECS-lite, attitude, rates.

Loops (all run every simulation step):
  * guidance (PX4 L1, Park-Deyst-How): lateral acceleration a = 2 V_g^2 sin(eta) / L1 toward a
    point L1 ahead along the path, L1 = period * damping * V_g / pi; roll setpoint
    phi = atan(a / g), limited. On an arc of radius R the same law gives a = V^2/R.
  * TECS-lite: altitude and airspeed errors set a climb-rate and an acceleration demand; the
    total energy rate error drives the throttle, the energy balance rate error drives pitch.
  * attitude: P on roll and pitch with coordinated-turn feedforward of the body rates.
  * rate dampers: PI on p, q, and P on r, scaled by dynamic pressure and control effectiveness
    of the *nominal* airframe (a tuned autopilot knows the nominal model, not the true theta).

Path: straight lines and circular arcs, sampled at `PATH_SPACING_M` into a polyline with
course and segment index. Positions are NED metres relative to home.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PATH_SPACING_M = 1.0


@dataclass(frozen=True)
class Line:
    """Straight segment from (n0, e0) to (n1, e1) (m, NED)."""

    start_ne_m: tuple[float, float]
    end_ne_m: tuple[float, float]
    kind: str = "straight"


@dataclass(frozen=True)
class Arc:
    """Circular arc about `center_ne_m`, radius (m), from `start_angle_rad` (bearing of the
    point from the centre, from north) sweeping `sweep_rad` (> 0 clockwise seen from above)."""

    center_ne_m: tuple[float, float]
    radius_m: float
    start_angle_rad: float
    sweep_rad: float
    kind: str = "turn"


Segment = Line | Arc


class Path:
    """A (closed or open) chain of segments, densely sampled for guidance."""

    def __init__(self, segments: Sequence[Segment], *, closed: bool = True) -> None:
        if not segments:
            raise ValueError("a path needs at least one segment")
        self.segments = tuple(segments)
        self.closed = closed
        pts: list[tuple[float, float]] = []
        seg_ids: list[int] = []
        for k, seg in enumerate(self.segments):
            for p in _sample(seg):
                pts.append(p)
                seg_ids.append(k)
        self.n = np.array([p[0] for p in pts])
        self.e = np.array([p[1] for p in pts])
        self.seg = np.array(seg_ids)
        dn = np.diff(np.append(self.n, self.n[0] if closed else self.n[-1]))
        de = np.diff(np.append(self.e, self.e[0] if closed else self.e[-1]))
        if not closed:
            dn[-1], de[-1] = dn[-2], de[-2]
        self.course = np.arctan2(de, dn)
        self.count = len(pts)
        # the last sample of each segment (a segment's samples are contiguous)
        self._seg_last = {int(k): int(i) for i, k in enumerate(self.seg)}

    def segment_kind(self, index: int) -> str:
        return self.segments[int(self.seg[index])].kind

    def remaining_in_segment_m(self, index: int) -> float:
        """Distance from sample `index` to the end of its segment (m, along the path)."""
        return (self._seg_last[int(self.seg[index])] - index) * PATH_SPACING_M

    def nearest(self, n: float, e: float, hint: int, window: int = 300) -> int:
        """Index of the nearest sample, searched forward (and a little back) from `hint`."""
        idx = (
            (hint + np.arange(-20, window)) % self.count
            if self.closed
            else np.clip(hint + np.arange(-20, window), 0, self.count - 1)
        )
        d2 = (self.n[idx] - n) ** 2 + (self.e[idx] - e) ** 2
        return int(idx[int(np.argmin(d2))])

    def nearest_global(self, n: float, e: float) -> int:
        return int(np.argmin((self.n - n) ** 2 + (self.e - e) ** 2))

    def ahead(self, index: int, distance_m: float) -> int:
        k = index + round(distance_m / PATH_SPACING_M)
        return k % self.count if self.closed else min(k, self.count - 1)

    def cross_track_m(self, n: float, e: float, index: int) -> float:
        """Signed distance from the path at sample `index` (positive: right of the course)."""
        c = self.course[index]
        dn, de = n - self.n[index], e - self.e[index]
        return float(-math.sin(c) * dn + math.cos(c) * de)


def _sample(seg: Segment) -> list[tuple[float, float]]:
    if isinstance(seg, Line):
        (n0, e0), (n1, e1) = seg.start_ne_m, seg.end_ne_m
        length = math.hypot(n1 - n0, e1 - e0)
        k = max(round(length / PATH_SPACING_M), 1)
        return [(n0 + (n1 - n0) * i / k, e0 + (e1 - e0) * i / k) for i in range(k)]
    length = abs(seg.sweep_rad) * seg.radius_m
    k = max(round(length / PATH_SPACING_M), 1)
    cn, ce = seg.center_ne_m
    out = []
    for i in range(k):
        a = seg.start_angle_rad + seg.sweep_rad * i / k
        out.append((cn + seg.radius_m * math.cos(a), ce + seg.radius_m * math.sin(a)))
    return out


@dataclass(frozen=True)
class AutopilotGains:
    """Gains and limits (PX4 parameter in brackets where one corresponds)."""

    l1_period_s: float = 12.0  # [FW_L1_PERIOD]
    l1_damping: float = 0.75  # [FW_L1_DAMPING]
    roll_limit_rad: float = math.radians(35.0)  # [FW_R_LIM]
    pitch_limit_rad: float = math.radians(20.0)
    roll_tc_s: float = 0.4  # [FW_R_TC]
    pitch_tc_s: float = 0.4  # [FW_P_TC]
    roll_rate_p: float = 12.0  # desired angular acceleration per rate error (1/s)
    roll_rate_i: float = 4.0
    pitch_rate_p: float = 10.0
    pitch_rate_i: float = 4.0
    yaw_rate_p: float = 6.0
    height_tc_s: float = 4.0  # climb demand = height error / tc [FW_T_ALT_TC]
    speed_tc_s: float = 3.0  # acceleration demand = speed error / tc
    max_climb_mps: float = 3.0
    max_accel_mps2: float = 2.0
    ste_damping: float = 1.0  # throttle per normalized STE-rate error, in throttle-to-energy units
    ste_integ: float = 0.3  # 1/s
    seb_damping: float = 0.6  # pitch per normalized SEB-rate error (rad per rad)
    seb_integ: float = 0.15  # 1/s
    throttle_min: float = 0.35  # [FW_THR_MIN]: keeps the propeller on its monotone branch
    throttle_max: float = 1.0


@dataclass(frozen=True)
class Nominal:
    """What the autopilot is tuned for: the nominal trim and control effectiveness."""

    throttle_trim: float
    elevator_trim_rad: float
    pitch_trim_rad: float
    airspeed_mps: float
    throttle_per_gamma: float  # m g / (dT/d delta_T): throttle change per unit energy rate / (V g)
    roll_eff: float  # angular acceleration per rad of aileron at q_bar_ref (1/s^2), signed
    pitch_eff: float
    yaw_eff: float
    qbar_ref_pa: float
    # The airframe's own rate damping at q_bar_ref (-d p_dot / d p, -d q_dot / d q; 1/s). When
    # set, the rate loops add it as feedforward of the commanded rate, so that a heavily damped
    # airframe (a light, long-winged one: the Talon's roll damping is ~46 /s) holds the
    # commanded rate without waiting for the integrator: p_dot = E da - D p with
    # da = (K e_p + i_p + D p_cmd) / E gives p_dot = (K + D)(p_cmd - p) + i_p, the feedback
    # gain on p staying K. 0 (the MTD): the loops as tuned for it, unchanged.
    roll_damping_per_s: float = 0.0
    pitch_damping_per_s: float = 0.0


class Autopilot:
    """State of the controllers (integrators, path index). `update` returns u_cmd."""

    def __init__(
        self,
        path: Path,
        altitude_m: float,
        airspeed_mps: float,
        nominal: Nominal,
        gains: AutopilotGains | None = None,
    ) -> None:
        self.path = path
        self.altitude_m = altitude_m
        self.airspeed_mps = airspeed_mps
        self.nom = nominal
        self.g = gains or AutopilotGains()
        self.index = 0
        self._located = False
        self.i_p = self.i_q = 0.0
        self.i_ste = self.i_seb = 0.0
        self.cross_track_m = 0.0
        self.segment = 0

    def preset_integrators(self, u_trim: Sequence[float] | np.ndarray, pitch_trim_rad: float) -> None:
        """Start in trimmed flight of the *true* airframe (the flight begins trimmed)."""
        span = self.nom.throttle_per_gamma * self.g.ste_damping
        self.i_ste = (u_trim[0] - self.nom.throttle_trim) / max(span, 1e-9)
        self.i_seb = (pitch_trim_rad - self.nom.pitch_trim_rad) / max(self.g.seb_damping, 1e-9)
        # elevator integrator in angular-acceleration units
        self.i_q = (u_trim[2] - self.nom.elevator_trim_rad) * self.nom.pitch_eff

    def update(
        self,
        x: Sequence[float],
        vel_ned: Sequence[float],
        airspeed_mps: float,
        accel_x_mps2: float,
        dt: float,
        rho: float,
    ) -> list[float]:
        g0 = 9.80665
        gn = self.g
        n, e, d = x[0], x[1], x[2]
        phi, th, psi = x[3], x[4], x[5]
        p, q, r = x[9], x[10], x[11]
        # ---------------- guidance (L1)
        if not self._located:
            self.index = self.path.nearest_global(n, e)
            self._located = True
        else:
            self.index = self.path.nearest(n, e, self.index)
        self.segment = int(self.path.seg[self.index])
        self.cross_track_m = self.path.cross_track_m(n, e, self.index)
        vg = math.hypot(vel_ned[0], vel_ned[1])
        vg = max(vg, 3.0)
        l1 = gn.l1_period_s * gn.l1_damping * vg / math.pi
        k = self.path.ahead(self.index, l1)
        tn, te = self.path.n[k] - n, self.path.e[k] - e
        bearing = math.atan2(te, tn)
        course = math.atan2(vel_ned[1], vel_ned[0])
        eta = math.atan2(math.sin(bearing - course), math.cos(bearing - course))
        eta = max(min(eta, math.pi / 2), -math.pi / 2)
        dist = max(math.hypot(tn, te), 1.0)
        a_lat = 2.0 * vg * vg * math.sin(eta) / dist
        phi_cmd = max(min(math.atan(a_lat / g0), gn.roll_limit_rad), -gn.roll_limit_rad)
        # ---------------- TECS-lite
        V = max(airspeed_mps, 5.0)
        h = -d
        hdot = -vel_ned[2]
        hdot_dem = max(min((self.altitude_m - h) / gn.height_tc_s, gn.max_climb_mps),
                       -gn.max_climb_mps)  # fmt: skip
        vdot_dem = max(min((self.airspeed_mps - V) / gn.speed_tc_s, gn.max_accel_mps2),
                       -gn.max_accel_mps2)  # fmt: skip
        gamma_dem, gamma = hdot_dem / V, hdot / V
        vdot = accel_x_mps2 - g0 * math.sin(th)  # accelerometer-derived speed rate
        ste_err = (gamma_dem - gamma) + (vdot_dem - vdot) / g0
        seb_err = (gamma_dem - gamma) - (vdot_dem - vdot) / g0
        thr_span = self.nom.throttle_per_gamma * gn.ste_damping
        thr_unsat = (
            self.nom.throttle_trim
            + self.nom.throttle_per_gamma * (gamma_dem + vdot_dem / g0)
            + thr_span * (ste_err + self.i_ste)
        )
        thr = min(max(thr_unsat, gn.throttle_min), gn.throttle_max)
        if thr == thr_unsat or (thr_unsat > thr) == (ste_err < 0):  # anti-windup
            self.i_ste += gn.ste_integ * ste_err * dt
        theta_unsat = (
            self.nom.pitch_trim_rad + (gamma_dem - vdot_dem / g0) + gn.seb_damping * (seb_err + self.i_seb)
        )
        theta_cmd = max(min(theta_unsat, gn.pitch_limit_rad), -gn.pitch_limit_rad)
        if theta_cmd == theta_unsat:
            self.i_seb += gn.seb_integ * seb_err * dt
        # ---------------- attitude (with coordinated-turn feedforward)
        cphi, sphi = math.cos(phi), math.sin(phi)
        psi_dot = g0 * math.tan(phi) / V
        p_cmd = (phi_cmd - phi) / gn.roll_tc_s - psi_dot * math.sin(th)
        q_cmd = (theta_cmd - th) / gn.pitch_tc_s * cphi + psi_dot * sphi * math.cos(th)
        r_cmd = psi_dot * cphi * math.cos(th)
        # ---------------- rate dampers, scaled by dynamic pressure
        qbar = max(0.5 * rho * V * V, 20.0)
        scale = self.nom.qbar_ref_pa / qbar
        ep, eq, er = p_cmd - p, q_cmd - q, r_cmd - r
        self.i_p = max(min(self.i_p + gn.roll_rate_i * ep * dt, 20.0), -20.0)
        self.i_q = max(min(self.i_q + gn.pitch_rate_i * eq * dt, 40.0), -40.0)
        if self.nom.roll_damping_per_s or self.nom.pitch_damping_per_s:
            # feedforward of the airframe's damping (Nominal), scaled like E by q_bar_ref/q_bar
            # (a first-order approximation: the damping grows with V, E with V^2)
            ff_p = self.nom.roll_damping_per_s * p_cmd
            ff_q = self.nom.pitch_damping_per_s * q_cmd
            da = (gn.roll_rate_p * ep + self.i_p + ff_p) / self.nom.roll_eff * scale
            de_trim = self.nom.elevator_trim_rad
            de = (gn.pitch_rate_p * eq + self.i_q + ff_q) / self.nom.pitch_eff * scale + de_trim
        else:
            da = (gn.roll_rate_p * ep + self.i_p) / self.nom.roll_eff * scale
            de = (gn.pitch_rate_p * eq + self.i_q) / self.nom.pitch_eff * scale + (self.nom.elevator_trim_rad)
        dr = gn.yaw_rate_p * er / self.nom.yaw_eff * scale
        del psi
        return [thr, da, de, dr]
