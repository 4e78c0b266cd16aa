"""Validity gating: whether a step may feed the filter, and if not, why (its invalid reason).

A step is invalid, in this order of precedence (the first that applies is its reason):
- the vehicle is not in fixed-wing flight (HEARTBEAT / vehicle_status);
- an EKF reset was seen since the last step ("EKF reset: ..."): a position sample more than
  ``position_jump_m`` from where the previous one's velocity puts it, a yaw step more than
  ``yaw_jump_rad`` off the previous body rates, or a change of the quaternion reset counter;
- a stream has no sample yet, or its newest is older than ``stale_periods`` of its period
  (nominal, or measured when slower, capped at ``max_stale_s``);
- a stream delivers under half its expected rate or drops too many samples (``rate: ...``,
  ``link: ...``; onboard.stream_health);
- (the estimator's own: no body rates, no airspeed, actuator outputs not covering the mapping)
- out of the envelope (:meth:`ValidityGate.envelope_problem`: bank and yaw rate, low-passed
  over ``gate_tau_s`` so that turbulence flickering past a limit for a moment does not end a
  segment while a turn, which holds them there, does; pitch off trim; speed under a fraction
  of the trim airspeed; heading off the segment's; limits: onboard.frames.EnvelopeConfig);
- settling: straight flight not yet held for ``settle_s`` after any reason that ends it
  (turn, envelope, heading, EKF reset).
Every invalid step is counted by the head of its reason (``counters.invalid_reasons``).
"""

from __future__ import annotations

import math

from onboard.alignment import StreamAlignment
from onboard.estimator_types import Counters, EstimatorConfig
from onboard.frames import Segment, wrap_pi
from onboard.records import Attitude, AttitudeQuaternion, Heartbeat, PositionNed, VehicleStatus
from onboard.stream_health import first_problem

#: MAV_TYPEs whose airframe has fixed wings (fixed wing, VTOL variants).
_FIXED_WING_TYPES = {1, 19, 20, 21, 22, 23, 24, 25}
#: Invalid reasons that end straight flight (settling starts again once they clear).
_LEAVES_STRAIGHT = ("turn", "out of", "heading", "EKF reset")


class ValidityGate:
    """The validity state between steps (vehicle type, pending EKF reset, low-passed gating
    signals, straight-flight timer, whether the last step was valid) and its checks."""

    def __init__(
        self, cfg: EstimatorConfig, align: StreamAlignment, counters: Counters, period_s: float,
        theta_trim: float, v_trim: float,
    ) -> None:  # fmt: skip
        self.cfg = cfg
        self.counters = counters
        self._health_items = tuple(align.health.items())
        self.theta_trim, self.v_trim = theta_trim, v_trim  # the envelope's centre (the model's trim)
        self.vehicle_ok: bool | None = None  # None: unknown (no heartbeat / status yet)
        self.ekf_reset: str | None = None  # reason of an EKF reset seen since the last step
        self._quat_reset_counter: int | None = None
        self.lowpass: list[float] | None = None  # low-passed [bank, yaw rate] for gating
        self._lowpass_a = min(1.0, period_s / cfg.gate_tau_s)
        self.straight_since: float | None = None
        self.was_valid = False
        stale_s = {k: max(cfg.min_stale_s, cfg.stale_periods * p) for k, p in cfg.nominal_period_s.items()}
        # the staleness test: (name, stream, nominal stale limit) of the streams the filter steps on
        self.stale_items = [
            (k, align.streams[k], stale_s[k]) for k in ("attitude", "position", "actuators")
        ]
        self._stale_cfg = (cfg.stale_periods, cfg.max_stale_s)

    # ------------------------------------------------------------------ records
    def note_heartbeat(self, rec: Heartbeat) -> None:
        if rec.compid == 1 or self.vehicle_ok is None:
            self.vehicle_ok = rec.mav_type in _FIXED_WING_TYPES

    def note_status(self, rec: VehicleStatus) -> None:
        if rec.fixed_wing is not None:
            self.vehicle_ok = bool(rec.fixed_wing) and not bool(rec.in_transition)

    def _note_ekf_reset(self, reason: str) -> None:
        """Note an EKF reset for the next step. Several seen before one step (a position and a
        yaw reset in one datagram) are all kept: "EKF reset: position jumped 30.0 m; yaw
        jumped 5.0 deg" (the last one used to overwrite the first)."""
        self.counters.ekf_resets += 1
        pending = self.ekf_reset
        self.ekf_reset = reason if pending is None else f"{pending}; {reason.removeprefix('EKF reset: ')}"

    def check_quat_reset(self, rec: AttitudeQuaternion) -> None:
        c = rec.reset_counter
        if c is None:
            return
        if self._quat_reset_counter is not None and c != self._quat_reset_counter:
            self._note_ekf_reset(f"EKF reset: quaternion reset counter {self._quat_reset_counter} -> {c}")
        self._quat_reset_counter = c

    def check_jump(self, prev: object, rec: object, dt: float) -> None:
        """EKF reset detection between consecutive samples of one stream (dt <= jump_check_max_dt_s).

        Position: the new sample against the previous one moved by the mean of the two
        velocities over dt (trapezoid dead reckoning; its error is a dt^2/2, under 0.4 m for
        a = 3 m/s^2, dt = 0.5 s). Yaw: the step against psi_dot = (q sin phi + r cos phi) / cos theta
        of the two samples' rates (skipped when the attitude carries no rates).
        """
        if isinstance(prev, PositionNed) and isinstance(rec, PositionNed):
            pred = (
                prev.x_m + 0.5 * (prev.vx_mps + rec.vx_mps) * dt,
                prev.y_m + 0.5 * (prev.vy_mps + rec.vy_mps) * dt,
                prev.z_m + 0.5 * (prev.vz_mps + rec.vz_mps) * dt,
            )
            err = math.dist(pred, (rec.x_m, rec.y_m, rec.z_m))
            if err > self.cfg.position_jump_m:
                self._note_ekf_reset(f"EKF reset: position jumped {err:.1f} m")
        elif isinstance(prev, Attitude) and isinstance(rec, Attitude):
            if (prev.pitchspeed_radps is None or prev.yawspeed_radps is None
                    or rec.pitchspeed_radps is None or rec.yawspeed_radps is None):  # fmt: skip
                return
            psidot = 0.0
            for a in (prev, rec):
                assert a.pitchspeed_radps is not None and a.yawspeed_radps is not None
                c = math.cos(a.pitch_rad)
                if abs(c) < 0.1:
                    return
                q_sin = a.pitchspeed_radps * math.sin(a.roll_rad)
                psidot += 0.5 * (q_sin + a.yawspeed_radps * math.cos(a.roll_rad)) / c
            err = abs(wrap_pi(rec.yaw_rad - prev.yaw_rad - psidot * dt))
            if err > self.cfg.yaw_jump_rad:
                self._note_ekf_reset(f"EKF reset: yaw jumped {math.degrees(err):.1f} deg")

    # ------------------------------------------------------------------ steps
    def stream_problem(self, t: float) -> str | None:
        """The reason a step at boot time ``t`` is invalid before its samples are read: vehicle,
        EKF reset (consumed), no data / stale, stream health (judged for every stream at every
        step: its hysteresis needs each verdict). None: the streams may be read."""
        unhealthy = first_problem(self._health_items, t)
        if self.vehicle_ok is False:
            return "vehicle is not in fixed-wing flight"
        if self.ekf_reset is not None:
            reason, self.ekf_reset = self.ekf_reset, None
            return reason
        stale_periods, max_stale = self._stale_cfg
        for key, s, stale_s in self.stale_items:
            if s.sample is None:
                return f"no data yet: {key}"
            assert s.last_t is not None
            # stale_periods of the stream's period: nominal, or measured when slower (capped):
            # min(max(stale_s, measured), max_stale), without the builtins' call overhead
            measured = stale_periods * (s.dt_ema or 0.0)
            limit = measured if measured > stale_s else stale_s
            if limit > max_stale:
                limit = max_stale
            if t - s.last_t > limit:
                return f"stale: {key} ({t - s.last_t:.2f} s old)"
        return unhealthy

    def airspeed_problem(self, t: float, airspeed: float | None, airspeed_boot_s: float | None) -> str | None:
        """With an airspeed measurement and no fallback gain: no VFR_HUD yet (or NaN), or older
        than ``airspeed_stale_s``."""
        if airspeed is None or airspeed_boot_s is None:
            return "no data yet: airspeed (VFR_HUD); no fallback gain"
        if t - airspeed_boot_s > self.cfg.airspeed_stale_s:
            return f"stale: airspeed ({t - airspeed_boot_s:.2f} s old)"
        return None

    def envelope_problem(
        self, roll: float, pitch: float, yaw: float, yaw_rate: float, speed_mps: float,
        segment: Segment | None,
    ) -> str:  # fmt: skip
        """'' inside the model's envelope, else a one-line reason: bank and yaw rate low-passed
        over ``gate_tau_s`` (updated here, once per step that gets this far), pitch off the
        trim, speed under ``min_speed_fraction`` of the trim airspeed, and (while the steps
        are valid) the heading off the segment's psi_s."""
        a = self._lowpass_a
        gate = self.lowpass
        if gate is None:
            self.lowpass = gate = [roll, yaw_rate]
        else:
            gate[0] += a * (roll - gate[0])
            gate[1] += a * (yaw_rate - gate[1])
        phi, r = gate
        cfg = self.cfg.envelope
        if abs(phi) > cfg.max_bank_rad:
            return f"turn: bank {math.degrees(phi):.1f} deg"
        if abs(r) > cfg.max_yaw_rate_radps:
            return f"turn: yaw rate {math.degrees(r):.1f} deg/s"
        if abs(pitch - self.theta_trim) > cfg.max_pitch_dev_rad:
            return f"out of envelope: pitch {math.degrees(pitch):.1f} deg"
        v_trim = self.v_trim
        if speed_mps < cfg.min_speed_fraction * v_trim:
            return f"out of envelope: speed {speed_mps:.1f} m/s (fixed-wing model needs ~{v_trim:.1f})"
        if (self.was_valid and segment is not None
                and abs(wrap_pi(yaw - segment.psi_s)) > cfg.max_heading_dev_rad):  # fmt: skip
            return "heading left the segment"
        return ""

    def settling(self, t: float) -> bool:
        """After an invalid step: whether straight flight has not yet been held ``settle_s``
        (the timer starts at the first step that gets this far)."""
        if self.straight_since is None:
            self.straight_since = t
        return t - self.straight_since < self.cfg.envelope.settle_s - 1e-9

    def note_invalid(self, reason: str) -> None:
        """An invalid step: counted by its reason's head; a reason that ends straight flight
        restarts the settling timer."""
        head = reason.partition(":")[0]
        reasons = self.counters.invalid_reasons
        reasons[head] = reasons.get(head, 0) + 1
        self.was_valid = False
        if reason.startswith(_LEAVES_STRAIGHT):
            self.straight_since = None

    def restart(self) -> None:
        """An autopilot reboot: the gating signals and the straight-flight timer start again."""
        self.lowpass = None
        self.straight_since = None
        self.was_valid = False


#: What AirspeedCheck.check says of the airspeed at a step (the JSON-lines key "airspeed").
AIRSPEED_STATUSES = ("ok", "none", "stale", "stuck", "implausible")


class AirspeedCheck:
    """Whether VFR_HUD's airspeed may feed the airspeed gain at a step, when a no-airspeed
    (fallback) gain runs beside it (issue #17 item 10). :meth:`check` gives one of
    AIRSPEED_STATUSES:

    - ``none``: no VFR_HUD seen in this run (a log or link without airspeed);
    - ``stale``: the newest is older than ``airspeed_stale_s``;
    - ``implausible``: NaN, negative or outside [0.5, 2] V_trim; or (:meth:`inconsistent`,
      every WIND_CHECK_EVERY_S in straight flight) further than ``airspeed_wind_margin_mps``
      from |v_ground - w| with the no-airspeed filter's wind w, horizontal, once that filter
      has run 30 s;
    - ``stuck``: within ``airspeed_resolution_mps`` of one value for more than
      ``airspeed_stuck_s`` while the groundspeed changed by more than ``STUCK_GROUNDSPEED_MPS``
      or the throttle by more than ``STUCK_THROTTLE`` (a live pitot moves with them);
    - ``ok`` otherwise."""

    STUCK_GROUNDSPEED_MPS = 1.0
    STUCK_THROTTLE = 0.05
    WIND_CHECK_AFTER_S = 30.0
    WIND_CHECK_EVERY_S = 5.0

    def __init__(self, cfg: EstimatorConfig, v_trim: float) -> None:
        self.lo, self.hi = 0.5 * v_trim, 2.0 * v_trim
        self.stale_s = cfg.airspeed_stale_s
        self.res = cfg.airspeed_resolution_mps
        self.stuck_s = cfg.airspeed_stuck_s
        self.margin = cfg.airspeed_wind_margin_mps
        # stuck detector: the value held, since when, and the groundspeed / throttle range since
        self._ref: float | None = None
        self._t0 = 0.0
        self._span = [0.0, 0.0, 0.0, 0.0]  # groundspeed min, max; throttle min, max
        self.wind_bad = False  # the last wind-consistency verdict (inconsistent)

    def restart(self) -> None:
        """An autopilot reboot: the stuck detector's times are boot times of the old clock."""
        self._ref = None
        self.wind_bad = False

    def check(self, t: float, airspeed: float | None, airspeed_boot_s: float | None,
              groundspeed: float, throttle: float) -> str:  # fmt: skip
        if airspeed_boot_s is None:
            return "none"
        if t - airspeed_boot_s > self.stale_s:
            return "stale"
        if airspeed is None or not self.lo <= airspeed <= self.hi:  # (None: NaN, alignment)
            self._ref = None
            return "implausible"
        span = self._span
        if self._ref is None or abs(airspeed - self._ref) > self.res:
            self._ref, self._t0 = airspeed, t
            span[0] = span[1] = groundspeed
            span[2] = span[3] = throttle
        else:
            if groundspeed < span[0]:
                span[0] = groundspeed
            elif groundspeed > span[1]:
                span[1] = groundspeed
            if throttle < span[2]:
                span[2] = throttle
            elif throttle > span[3]:
                span[3] = throttle
            moved = span[1] - span[0] > self.STUCK_GROUNDSPEED_MPS or span[3] - span[2] > self.STUCK_THROTTLE
            if t - self._t0 > self.stuck_s and moved:
                return "stuck"
        return "implausible" if self.wind_bad else "ok"

    def inconsistent(
        self, airspeed: float | None, vx: float, vy: float, wind_n: float, wind_e: float
    ) -> bool:
        """The wind-consistency test (kept in ``wind_bad`` until the next one): the horizontal
        air-relative speed |v_ground - w| against the airspeed."""
        air = math.hypot(vx - wind_n, vy - wind_e)
        self.wind_bad = airspeed is not None and abs(air - airspeed) > self.margin
        return self.wind_bad
