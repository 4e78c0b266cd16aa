"""The estimator core, without I/O: typed records in, one EstimateRow per filter step out.

The Estimator composes three concepts and steps the filter (issue #5 item 2, issue #13 item 3):
- stream alignment (onboard.alignment): each stream keeps its newest sample, its time must
  strictly increase (duplicates and reordered samples are counted and dropped); a backwards
  jump of more than `reboot_jump_s` is an autopilot reboot: every stream is reset, the run
  clock continues across the outage (receive clock) and the outage's steps are written here as
  invalid "autopilot reboot" rows; the wind states are carried across an outage of at most
  `carry_wind_max_s` (else the filter restarts);
- validity gating (onboard.gating): vehicle type, EKF resets, stale streams (older than
  `stale_periods` of their own period), stream health (onboard.stream_health), envelope and
  settling; each invalid step is a row with its reason;
- the measurement builder (onboard.measurement): du and dy of a valid step (trim reference,
  track-frame perturbations, airspeed, heading residual).
Stepping: the filter steps at the gain file's fixed rate on the autopilot's clock: step k is at
t_k = k / rate; a step is taken once any stream's time has reached t_k, using the newest sample
of each stream; a gap longer than `max_gap_s` in every stream skips the missing steps (counted)
instead of writing thousands of invalid rows. After an invalid step, straight flight held for
`settle_s` starts a new segment: rigid-body states reset, wind states carried (the air did not
move), rotated into the new track frame. Frames and validity: see `onboard.frames`. Each valid
step: x+ = Phi x + Gamma_u du + Gamma_y dy (Eq. (42)).

Degraded airspeed (issue #17 item 10): with an airspeed gain (V_a the 10th measurement) and its
no-airspeed companion (`fallback`), both filters run (onboard.filter.FilterPair; the
no-airspeed one on dy[0:9] at every valid step, the airspeed one while its airspeed is good);
onboard.gating.AirspeedCheck says "ok", "none", "stale", "stuck" or "implausible" at each step,
and the rows come from the airspeed filter while it is ok (and again once it has been ok for
`airspeed_recover_s`), from the no-airspeed one otherwise, blended over `airspeed_blend_s` when
the two differ by more than 0.3 m/s at the switch (see _airspeed).

`feed` is the definition of what the estimator does; `feed_columns` (onboard.fastpath.feed) is
an optimisation of it for a tlog replay's clean stretches (the same rows and state).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import TypeVar

import numpy as np

from onboard.actuator_check import ActuatorCheck
from onboard.alignment import StreamAlignment
from onboard.consistency import ConsistencyMonitor
from onboard.error_cov import ErrorCovariance
from onboard.estimator_types import (
    Counters,
    EstimatorConfig,
    FilterStepInput,
    Measured,
    StepUncertainty,
    attach_consistency,
    attach_uncertainty,
    mark_airspeed,
)
from onboard.fastpath.columns import ColumnBatch
from onboard.fastpath.feed import ColumnView, Deferred, feed_columns
from onboard.filter import FilterPair, WindFilter
from onboard.frames import Segment, start_segment
from onboard.gain_file import GainFile, measured_state_indices
from onboard.gating import AirspeedCheck, ValidityGate
from onboard.measurement import MeasurementBuilder
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    BodyRates,
    GlobalPosition,
    Heartbeat,
    PositionNed,
    Received,
    SystemTime,
    VehicleStatus,
    VfrHud,
)
from onboard.rows import EstimateRow, invalid_step_row, step_row
from onboard.turbulence import TurbulenceEstimator

__all__ = ["Counters", "Estimator", "EstimatorConfig", "FilterStepInput"]

#: Stream of each stream record type (what _stream_of says of an instance of exactly that type).
_STREAM_OF_TYPE: dict[type, str] = {
    Attitude: "attitude", PositionNed: "position", ActuatorOutputs: "actuators", BodyRates: "rates",
}  # fmt: skip
_JUMP_STREAMS = frozenset({"attitude", "position"})  # the streams ValidityGate.check_jump checks
_R = TypeVar("_R")


class Estimator:
    """Feed `Received` records; get the EstimateRows of the steps they complete."""

    def __init__(
        self, gain: GainFile, cfg: EstimatorConfig | None = None,
        observer: Callable[[FilterStepInput], None] | None = None, fallback: GainFile | None = None,
    ) -> None:
        """`observer`, if given, is called with the FilterStepInput of every filter step, in
        order, before the step (the study records (du, dy) per segment with it). `fallback`:
        the no-airspeed companion of an airspeed gain (fallback_problem: ValueError if it is
        not one), run beside it (see _airspeed)."""
        self.gain = gain
        self.gain_label = f"{gain.meta.airframe_name} gain"  # the summary's name for it (the CLI: its file)
        self._observer = observer
        self.cfg = cfg = cfg or EstimatorConfig()
        self.filter = WindFilter(gain)
        self.period_s = 1.0 / gain.meta.rate_hz
        self.counters = Counters()
        self._parametric = not gain.is_nominal
        self.align = StreamAlignment(cfg.health, cfg.expected_rate_hz, self.period_s)
        self.meas = meas = MeasurementBuilder(gain, cfg, self.period_s)
        self.gate = ValidityGate(cfg, self.align, self.counters, self.period_s, meas.theta_trim, meas.v_trim)
        streams = self.align.streams
        self._att, self._pos, self._act = streams["attitude"], streams["position"], streams["actuators"]
        self._rates_stream = streams["rates"]
        self._next_k: int | None = None  # index of the next step to take (None: none taken yet)
        # AMSL altitude of the local frame's z = 0 (m): GLOBAL_POSITION_INT.alt + the newest
        # LOCAL_POSITION_NED z; a valid row's alt_msl_m is this - z (WIND_COV.wind_alt). Only a
        # live link builds GLOBAL_POSITION_INT records (a replay counts them only: no cost there).
        self.amsl_of_z0_m: float | None = None
        self._segment: Segment | None = None
        # feed_columns (onboard.fastpath.feed): the valid steps deferred, and the batch's columns
        self._deferred: Deferred | None = None
        self._colview: ColumnView | None = None
        # The no-airspeed fallback (issue #17 item 10): FilterPair, AirspeedCheck (onboard.gating)
        self._pair: FilterPair | None = None
        self._air: AirspeedCheck | None = None
        self.fallback_gain = fallback if meas.use_airspeed else None
        if fallback is not None and meas.use_airspeed:
            why = fallback_problem(gain, fallback)
            if why is not None:
                raise ValueError(why)
            blend = max(1, round(cfg.airspeed_blend_s / self.period_s))
            self._pair = FilterPair(self.filter, WindFilter(fallback), blend)
            self._air = AirspeedCheck(cfg, meas.v_trim)
        self._va_step = True  # this step steps the airspeed filter
        self._want = 0  # the filter this step's row should come from (0 airspeed, 1 none)
        self._air_status = "ok"
        self._va_behind = False  # the airspeed filter missed steps: re-seed it when it is back
        self._ok_since: float | None = None  # boot time since the airspeed is good
        self._recover_s = cfg.airspeed_recover_s
        self._wind_every = max(1, round(AirspeedCheck.WIND_CHECK_EVERY_S * gain.meta.rate_hz))
        self.airspeed_steps: dict[str, int] = {}  # valid steps by airspeed status
        self._na_start = 0  # counters.valid_steps when the no-airspeed filter (re)started
        # The total error covariance (issue #14): one tracker per filter, the turbulence estimate
        ucfg = cfg.uncertainty
        self._cov = ErrorCovariance(gain, ucfg)
        self._cov_na = ErrorCovariance(fallback, ucfg) if self._pair is not None and fallback else None
        self.turbulence = TurbulenceEstimator(ucfg.turbulence, self.period_s, meas.v_trim, 76.0,
                                              ucfg.noise.airspeed_mps)  # fmt: skip
        self._limit = ucfg.converged_sigma_h_mps
        ccfg = cfg.consistency.for_gain(gain.extra)  # the innovations' check (issue #18)
        sel = measured_state_indices(gain)
        act = ActuatorCheck(gain, sel) if sel is not None and ccfg.actuator_check else None
        self.consistency = ConsistencyMonitor(None, gain.n_y, gain.meta.rate_hz, ccfg,
                                              ucfg.mean_wind_walk_m2ps3, act)  # fmt: skip
        self._zeta_fresh = True  # the filters' wind states are zero (start, or a restart)
        self._seed_pending = False
        self._seed_va = True  # the segment's first sample has a good airspeed
        self._tri: np.ndarray | None = None  # the wind triangle at the segment's first sample (NED)
        bs, names = gain.meta.block_size, list(gain.meta.state_names)
        self._zeta0 = np.array(gain.meta.wind_state_indices, dtype=np.intp)
        u0, w0 = float(gain.x_trim[names.index("u_r")]), float(gain.x_trim[names.index("w_r")])
        v0 = math.hypot(u0, w0)
        self._air_dir_body = (u0 / v0, w0 / v0)  # the trim's air velocity direction (body x, z)
        assert bs > 0
        self._seed_idx = _seed_indices(gain)

    @property
    def t_origin_s(self) -> float | None:
        """Autopilot time (s since boot) of the first sample: row time 0."""
        return self.align.t_origin_s

    # ------------------------------------------------------------------ input records
    def feed(self, item: Received) -> list[EstimateRow]:
        rec = item.record
        self.counters.records += 1
        al = self.align
        key = _STREAM_OF_TYPE.get(type(rec))  # the stream records, by type (_stream_of)
        if key is None:
            if isinstance(rec, Heartbeat):
                self.gate.note_heartbeat(rec)
                return []
            if isinstance(rec, VehicleStatus):
                self.gate.note_status(rec)
                return []
            if isinstance(rec, VfrHud):
                al.note_vfr_hud(rec)
                return []
            if isinstance(rec, AttitudeQuaternion):
                self.gate.check_quat_reset(rec)
                return []
            if isinstance(rec, SystemTime):  # (evidence of a reboot: alignment.off_clock)
                al.note_system_time(rec.time_boot_us * 1e-6, item.recv_time_s, self.cfg.reboot_jump_s)
                return []
            if isinstance(rec, GlobalPosition):
                pos = self._pos.sample
                if isinstance(pos, PositionNed) and math.isfinite(off := rec.alt_msl_m + pos.z_m):
                    self.amsl_of_z0_m = off
                return []
            key = self._stream_of(rec)
            if key is None:
                return []
        if key == "actuators" and not al.accept_actuators(rec):  # type: ignore[arg-type]
            return []
        t_us = getattr(rec, "time_boot_us", None)
        if not isinstance(t_us, int):
            self.counters.bad_values += 1
            return []
        t = t_us * 1e-6
        stream = al.streams[key]
        rows: list[EstimateRow] = []
        last_t = stream.last_t
        if last_t is not None and t <= last_t:
            if last_t - t > self.cfg.reboot_jump_s:
                if not al.off_clock(key, t, True, self.cfg.max_gap_s, item.recv_time_s):  # one clock:
                    self.counters.bad_values += 1  # a lone sample is dropped (alignment)
                    return []
                self._reboot(item.recv_time_s)
                last_t = None
            else:
                dup, reord = al.drop(key, stream, t)
                self.counters.duplicates += dup
                self.counters.reordered += reord
                return []
        elif last_t is not None and t - last_t > self.cfg.max_gap_s and not al.off_clock(
                key, t, False, self.cfg.max_gap_s, item.recv_time_s):  # fmt: skip
            self.counters.bad_values += 1
            return []
        elif al.clock_suspect is not None and al.clock_suspect[0] == key:
            al.clock_suspect = None  # its stream goes on on its clock: the suspect was a bad value
        if al.t_origin_s is None:
            al.t_origin_s = t
        if al.resume_run_s is not None:  # first sample after a reboot: keep run time monotonic
            self.meas.shift_clock(al.resume(t))  # (the trim mean's start, on the new clock)
            rows.extend(self._outage_rows(t))
        next_k = self._next_k
        if (next_k is None or (last_k := math.floor(t / self.period_s + 1e-9)) >= next_k
                or (last_k - next_k) * self.period_s > self.cfg.max_gap_s):  # fmt: skip
            rows.extend(self._flush_to(t, self._step))
        if key in _JUMP_STREAMS and last_t is not None and t - last_t <= self.cfg.jump_check_max_dt_s:
            self.gate.check_jump(stream.sample, rec, t - last_t)
        al.take(key, stream, rec, t, item.recv_time_s)
        return rows

    def feed_many(self, items: Iterable[Received]) -> list[EstimateRow]:
        out: list[EstimateRow] = []
        for it in items:
            out.extend(self.feed(it))
        return out

    def feed_columns(
        self, batch: ColumnBatch, emit: Callable[[list[EstimateRow]], None] | None = None
    ) -> list[EstimateRow] | None:
        """:meth:`feed` of every record of a ColumnBatch, in log order, without building them:
        onboard.fastpath.feed.feed_columns (None: declined, nothing changed; feed
        ``batch.records()`` then)."""
        return feed_columns(self, batch, emit)

    @staticmethod
    def _stream_of(rec: object) -> str | None:
        if isinstance(rec, Attitude):
            return "attitude"
        if isinstance(rec, PositionNed):
            return "position"
        if isinstance(rec, ActuatorOutputs):
            return "actuators"
        if isinstance(rec, BodyRates):
            return "rates"
        return None

    def stream_rates(self) -> dict[str, dict[str, float | None]]:
        """Expected (requested) and established rate of each stream the filter steps on (Hz)."""
        return self.align.stream_rates()

    def summary(self) -> dict[str, object]:
        """Counters, plus the autopilot time (s since boot) of the first sample: row time 0."""
        out = {**self.counters.as_dict(), "first_sample_boot_s": self.align.t_origin_s}
        pair = self._pair
        if pair is not None:
            out["airspeed"] = {**pair.summary(self.period_s), "status_steps": dict(self.airspeed_steps)}
        m = self.gain.meta
        out["consistency"] = self.consistency.summary(self.gain_label, m.airframe_name)
        unc: dict[str, object] = dict(self._cov.summary())  # the total covariance's empirical terms
        if self._cov_na is not None:
            unc["fallback"] = self._cov_na.summary()
        out["uncertainty"] = unc
        return out

    # ------------------------------------------------------------------ reboots
    def _reboot(self, recv_s: float | None = None) -> None:
        """The autopilot's clock went back: it rebooted (StreamAlignment.reboot). The outage's
        steps are written as invalid rows ("autopilot reboot") when it is shorter than
        max_gap_s (like a link gap), skipped and counted otherwise (_outage_rows). The wind
        states are carried when the outage is known and at most carry_wind_max_s, else the
        filter restarts."""
        self.counters.reboots += 1
        outage = self.align.reboot(recv_s, self._next_k)
        if outage is None or outage > self.cfg.carry_wind_max_s:
            self.filter.reset()
            self._cov.reset()
            self.consistency.restart()
            self._zeta_fresh = True
            if self._pair is not None:
                self._pair.na.reset()
                self._na_start = self.counters.valid_steps
            if self._cov_na is not None:
                self._cov_na.reset()
            self._segment = None
        else:  # the wind carried: the trackers' clock restarts, the outage is their next gap
            for tr in (self._cov, self._cov_na):
                if tr is not None:
                    tr.note_clock_restart(outage)
        # else: keep the state and the old segment; _new_segment carries the wind states (rotated)
        self.gate.restart()
        self.turbulence.restart()
        self._next_k = None
        # boot times of the old clock mean nothing on the new one (the airspeed's, alignment)
        self._ok_since = None
        self.amsl_of_z0_m = None
        if self._air is not None:
            self._air.restart()
        if self._pair is not None:
            self._pair.restart()

    def _outage_rows(self, t: float) -> list[EstimateRow]:
        """Invalid rows for the steps of a reboot's outage (see _reboot), on the run clock."""
        al = self.align
        if al.outage is None:
            return []
        last_run, old_offset, outage = al.outage
        al.outage = None
        first_new_run = math.ceil(t / self.period_s - 1e-9) * self.period_s + al.offset_s
        n = max(0, round((first_new_run - last_run) / self.period_s) - 1)
        if n * self.period_s > self.cfg.max_gap_s:
            self.counters.skipped_steps += n
            return []
        what = f"no data for {outage:.1f} s" if outage is not None else "boot time went back"
        rows = []
        for j in range(1, n + 1):
            t_old = last_run + j * self.period_s - old_offset  # on the old boot clock
            self.counters.steps += 1
            row = self._invalid(t_old + old_offset - al.offset_s, f"autopilot reboot: {what}")
            rows.append(replace(row, time_usec=round(t_old * 1e6)))
        return rows

    def outage_step(self, reason: str) -> EstimateRow | None:
        """A live link silent on the wall clock (the pipeline's watchdog, issue #17 item 11): the
        next step as an invalid row with ``reason``, on the run clock (boot time: the step grid
        continued); None before the first step. The step is taken: data that returns later does
        not write it again (its steps start after it)."""
        if self._next_k is None:
            return None
        t = self._next_k * self.period_s
        self._next_k += 1
        self.counters.steps += 1
        return self._invalid(t, reason)

    # ------------------------------------------------------------------ stepping
    def _flush_to(self, t: float, step: Callable[[float], _R]) -> list[_R]:
        """Take every step t_k <= t that has not been taken, each with ``step`` (_step; the
        columnar replay's deferring one)."""
        if self._next_k is None:
            self._next_k = math.ceil(t / self.period_s - 1e-9)
        rows = []
        last_k = math.floor(t / self.period_s + 1e-9)
        if (last_k - self._next_k) * self.period_s > self.cfg.max_gap_s:
            skip = last_k - self._next_k
            self.counters.skipped_steps += skip
            self._next_k = last_k
        while self._next_k <= last_k:
            rows.append(step(self._next_k * self.period_s))
            self._next_k += 1
        return rows

    def _invalid(self, t: float, reason: str) -> EstimateRow:
        self.gate.note_invalid(reason)
        return invalid_step_row(self.align.run_time(t), reason, self._parametric, round(t * 1e6))

    def _step(self, t: float) -> EstimateRow:
        """The step at boot time ``t``: its invalid row, or the filter stepped and its row."""
        m = self._measure(t)
        if isinstance(m, EstimateRow):
            return m
        du, dy, x_m, y_m, z_m, unc = m
        pair = self._pair
        if pair is not None:  # both filters (FilterPair): the row from the one _airspeed chose
            wind, cov, src = pair.step_ned(du, dy, self._va_step, self._want)
            row = step_row(self.align.run_time(t), wind, cov, self._parametric,
                           np.array([x_m, y_m, z_m]), round(t * 1e6),
                           None if self.amsl_of_z0_m is None else self.amsl_of_z0_m - z_m)  # fmt: skip
            if src or self._air_status != "ok":
                mark_airspeed(row, self._air_status, src)
            if attach_uncertainty(row, unc, src):
                self.counters.note_converging()
            self._check(row, t, self.filter.innovation if self._va_step else None, unc, du)
            return row
        # w_NED = R_z(psi_s) w_T and R Sigma R^T, the rotation folded into the filter's output rows
        wind, cov = self.filter.step_ned(du, dy)
        # wind, cov and X are this step's own: handed over, not copied (cov.diagonal(), what
        # np.diag(cov) returns, is a read-only view of cov).
        row = step_row(
            self.align.run_time(t), wind, cov, self._parametric, np.array([x_m, y_m, z_m]), round(t * 1e6),
            None if self.amsl_of_z0_m is None else self.amsl_of_z0_m - z_m,
        )
        if attach_uncertainty(row, unc, 0):
            self.counters.note_converging()
        self._check(row, t, self.filter.innovation, unc, du)
        return row

    def _check(self, row: EstimateRow, t: float, nu: np.ndarray | None, unc: StepUncertainty,
               du: Sequence[float] | np.ndarray) -> None:  # fmt: skip
        """The consistency monitor's step (onboard.consistency) and the row's verdict."""
        c = self.consistency
        if c.available:
            st = c.update(t, nu, unc.var_vert_m2ps2, np.asarray(du, dtype=np.float64))
            attach_consistency(row, st, c.cfg.invalidate, self.counters)

    def _measure(self, t: float) -> EstimateRow | Measured:
        """A step up to the filter: its invalid row (ValidityGate's reasons and the samples'
        own), or what the filter is fed (MeasurementBuilder), the observer told. Reads the
        newest samples from the records, or from the columns under feed_columns (_colview)."""
        self.counters.steps += 1
        gate = self.gate
        why = gate.stream_problem(t)
        if why is not None:
            return self._invalid(t, why)
        meas, al = self.meas, self.align
        cv = self._colview
        ia, ip, iu = cv.newest[:3] if cv is not None else (-1, -1, -1)
        if ia >= 0:  # (feed_columns: the newest samples' fields from the columns, not built)
            assert cv is not None
            roll, pitch, yaw, p, q, r = cv.att[ia]
            pqr: tuple[float, float, float] | None = (p, q, r)
        else:
            att = self._att.sample
            assert isinstance(att, Attitude)
            roll, pitch, yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
            pqr = meas.rates(att, self._rates_stream.sample)
        if pqr is None:
            return self._invalid(t, "no body rates")
        airspeed = al.airspeed
        if meas.use_airspeed and self._pair is None:
            why = gate.airspeed_problem(t, airspeed, al.airspeed_boot_s)
            if why is not None:
                return self._invalid(t, why)
        if iu >= 0:
            assert cv is not None
            if iu != cv.act_i:
                cv.act_i, cv.act_u = iu, meas.inputs_of(cv.act[iu], False)
            u = cv.act_u
        else:
            act = self._act.sample
            assert isinstance(act, ActuatorOutputs)
            u = meas.inputs(act)
        if u is None:
            return self._invalid(t, "actuator outputs do not cover the mapped channels")
        if ip >= 0:
            assert cv is not None
            x_m, y_m, z_m, vx, vy, vz = cv.pos[ip]
        else:
            pos = self._pos.sample
            assert isinstance(pos, PositionNed)
            x_m, y_m, z_m, vx, vy, vz = pos.x_m, pos.y_m, pos.z_m, pos.vx_mps, pos.vy_mps, pos.vz_mps
        speed_vw = None
        if self._pair is not None:  # (None: the airspeed is not good; the fallback's step)
            airspeed = self._airspeed(t, airspeed, u[0], vx, vy)
            if airspeed is None and self._air_status != "none":
                speed_vw = self._air_speed(vx, vy)
        speed = airspeed if airspeed is not None else math.hypot(vx, vy) if speed_vw is None else speed_vw
        why = gate.envelope_problem(roll, pitch, yaw, pqr[2], speed, self._segment)
        if why:
            return self._invalid(t, why)
        if not gate.was_valid:
            # Straight again: wait settle_s, then start a new segment (rigid-body perturbation
            # states reset, the wind states carried across, rotated: _new_segment).
            if gate.settling(t):
                return self._invalid(t, "settling: straight flight not yet held")
            self._seed_va = airspeed is not None
            # (the airspeed of an airspeed gain only: checked by the gate or AirspeedCheck)
            self._tri = (None if airspeed is None or not meas.use_airspeed
                         else self._wind_triangle(airspeed, roll, pitch, yaw, vx, vy, vz))  # fmt: skip
            self._new_segment(t, yaw, np.array([x_m, y_m, z_m]))
        seg = self._segment
        assert seg is not None
        du, dy = meas.build(seg, t, u, x_m, y_m, z_m, roll, pitch, yaw, pqr, airspeed)
        # Finite entries only (NaN or inf in any one makes the sum non-finite; a finite sum of
        # huge entries that overflows is checked entry by entry).
        if not math.isfinite(sum(dy) + sum(du)) and not all(map(math.isfinite, dy + du)):
            self.counters.bad_values += 1
            return self._invalid(t, "non-finite measurement")
        if self._seed_pending:
            self._seed(dy)
        unc = self._uncertainty(t, airspeed)
        self.counters.valid_steps += 1
        if not self._va_step:  # (a FilterPair step without the airspeed filter: re-seed it later)
            self._va_behind = True
        if self._observer is not None:
            self._observer(FilterStepInput(self.counters.segments, round(t * 1e6), tuple(du), tuple(dy),
                                           seg.R_ned_from_track, seg.psi_s))  # fmt: skip
        return du, dy, x_m, y_m, z_m, unc

    def _wind_triangle(self, va: float, roll: float, pitch: float, yaw: float,
                       vx: float, vy: float, vz: float) -> np.ndarray:  # fmt: skip
        """w = v_ground − R_NED←body v_air, the air velocity along the trim's direction (no
        sideslip, the trim's α): the start's wind to within the sideslip's and α's error and
        the gust (the error covariance's prior says how much: error_cov._prior)."""
        cx, cz = self._air_dir_body
        ub, wb = va * cx, va * cz
        cph, sph = math.cos(roll), math.sin(roll)
        cth, sth = math.cos(pitch), math.sin(pitch)
        cps, sps = math.cos(yaw), math.sin(yaw)
        # R_NED←body applied to (ub, 0, wb) (ZYX Euler angles)
        n = cth * cps * ub + (cph * sth * cps + sph * sps) * wb
        e = cth * sps * ub + (cph * sth * sps - sph * cps) * wb
        d = -sth * ub + cph * cth * wb
        return np.array([vx - n, vy - e, vz - d])

    def _seed(self, dy: list[float]) -> None:
        """A segment's first step: the measured rigid-body states of block 0 of each filter
        from this sample (issue #14 item 1: the filter starts at the aircraft's state, not at
        trim); the deferred steps of feed_columns were run at _new_segment."""
        self._seed_pending = False
        idx, rows = self._seed_idx
        if not self._seed_va and rows and rows[-1] == 9:  # no good airspeed: u_r stays at trim
            idx, rows = idx[:-1], rows[:-1]
        vals = [dy[i] for i in rows]
        self.filter.seed_states(idx, vals)
        if self._pair is not None:
            self._pair.na.seed_states(idx, vals)

    def _uncertainty(self, t: float, airspeed: float | None) -> StepUncertainty:
        """This step's turbulence estimate and noise-driven covariances (onboard.error_cov), and
        whether its row is still converging (the row's filter's total horizontal 1-σ above
        the configured limit)."""
        sw2 = self.turbulence.update(airspeed if self.meas.use_airspeed else None)
        va = self._cov.step(t, sw2) if self._va_step else None
        cna = self._cov_na
        na = cna.step(t, sw2) if cna is not None else None
        return StepUncertainty(va, na, self.turbulence.var_horiz_m2ps2, sw2, self._limit)

    def _airspeed(
        self, t: float, airspeed: float | None, throttle: float, vx: float, vy: float
    ) -> float | None:
        """With a fallback gain: the airspeed's status at this step (AirspeedCheck), which
        filters step (``_va_step``: the airspeed one only on a good airspeed) and which one the
        row reports (``_want``: the airspeed filter while the airspeed is good, and again once
        it has been good for ``airspeed_recover_s``; the no-airspeed one otherwise). The
        airspeed to use (None when it is not good)."""
        air, pair = self._air, self._pair
        assert air is not None and pair is not None
        d = self._deferred
        ran = self.counters.valid_steps - self._na_start  # the no-airspeed filter's steps
        if (airspeed is not None and self.gate.was_valid and ran * self.period_s >= air.WIND_CHECK_AFTER_S
                and round(t / self.period_s) % self._wind_every == 0):  # fmt: skip
            if d is not None:  # (feed_columns: the no-airspeed filter's deferred steps first)
                d.run_na(pair)
            assert pair.last_na is not None
            w = pair.last_na[0]
            air.inconsistent(airspeed, vx, vy, float(w[0]), float(w[1]))
        status = air.check(t, airspeed, self.align.airspeed_boot_s, math.hypot(vx, vy), throttle)
        self._air_status = status
        steps = self.airspeed_steps
        steps[status] = steps.get(status, 0) + 1
        if status != "ok":
            self._ok_since = None
            self._va_step, self._want = False, 1  # (_va_behind: set if the step is taken)
            return None
        if self._va_behind:  # back: the airspeed filter starts from the no-airspeed one's state
            if d is not None and d.n:
                d.run(self.filter)
            pair.reseed()
            if self._cov_na is not None:
                self._cov.copy_from(self._cov_na)
            self._va_behind = False
        if self._ok_since is None:
            self._ok_since = t
        self._va_step = True
        self._want = 0 if pair.source != 1 or t - self._ok_since >= self._recover_s - 1e-9 else 1
        return airspeed

    def _air_speed(self, vx: float, vy: float) -> float | None:
        """The envelope's speed when the airspeed has failed in flight: |v_ground - w|, with
        the no-airspeed filter's wind (its deferred steps run first); None before its first
        step (the groundspeed then, as without an airspeed)."""
        pair = self._pair
        assert pair is not None
        d = self._deferred
        if d is not None:
            d.run_na(pair)
        if pair.last_na is None:
            return None
        w = pair.last_na[0]
        return math.hypot(vx - float(w[0]), vy - float(w[1]))

    def _new_segment(self, t: float, psi: float, X: np.ndarray) -> None:
        d = self._deferred
        if d is not None and d.n:  # (feed_columns) the state is read below: run them first
            d.run(self.filter)
        old = self._segment
        new = start_segment(t, psi, X)
        filters = [self.filter] if self._pair is None else [self.filter, self._pair.na]
        if old is not None:
            # Carry the wind states: rotate every coefficient's zeta from the old track frame
            # into the new one (the wind is a vector; only its components change).
            Rrel = new.R_ned_from_track.T @ old.R_ned_from_track
            bs = self.gain.meta.block_size
            idx = list(self.gain.meta.wind_state_indices)
            for f in filters:
                x = np.array(f.state, dtype=float)
                for j in range(self.gain.n_p):
                    sl = [j * bs + i for i in idx]
                    x[sl] = Rrel @ x[sl]
                f.reset(x)
        fresh = self._zeta_fresh and self._tri is not None
        self._zeta_fresh = False
        for f in filters:
            f.reset_rigid_body()
            f.set_track_heading(new.cos_psi, new.sin_psi)
            if fresh:  # the filter starts from zero: its mean wind from the wind triangle
                assert self._tri is not None
                f.seed_states(self._zeta0, (new.R_ned_from_track.T @ self._tri).tolist())
        self._seed_pending = True
        self._start_covariances(t, new, float(X[2]), fresh)
        model = self._cov.model
        self.consistency.start_segment(t, None if model is None else model.innovation)
        self.meas.new_segment()
        self._segment = new
        self.gate.was_valid = True
        self.counters.segments += 1


    def _start_covariances(self, t: float, seg: Segment, z_m: float, fresh_tri: bool) -> None:
        """The error covariance trackers at a new segment (onboard.error_cov): block 0's
        rigid-body prior is the measurement noise for the states _seed sets, the Dryden
        variance (plus (0.3 m/s)² for the trim's α) for v_r and w_r, and σ_u² + 1 m²/s² for
        u_r without an airspeed."""
        tb = self.turbulence
        sw2 = tb.sigma_w2
        ucfg = self.cfg.uncertainty
        alt = ucfg.altitude_m if ucfg.altitude_m is not None else max(-z_m, 3.0)
        tb.set_altitude(alt, self.meas.v_trim)
        nz = ucfg.noise
        for tr, g in ((self._cov, self.gain), (self._cov_na, self.fallback_gain)):
            if tr is None or g is None:
                continue
            rb = [nz.position_m**2] * 3 + [nz.attitude_rad**2] * 3
            seeded_u = self.meas.use_airspeed and self._seed_va
            rb += [nz.airspeed_mps**2 if seeded_u else tb.var_horiz_m2ps2 + 1.0]
            rb += [tb.var_horiz_m2ps2 + 0.09, sw2 + 0.09] + [nz.rate_radps**2] * 3
            prior = None
            if tr.fresh and fresh_tri:  # (_new_segment seeded ζ from the triangle)
                ang = ucfg.triangle_angle_sigma_rad * self.meas.v_trim
                h = ang * ang + nz.airspeed_mps**2
                prior = np.array([h, h, ang * ang])
            tr.start_segment(t, seg.cos_psi, seg.sin_psi, alt, np.array(rb), sw2, prior)


def _seed_indices(gain: GainFile) -> tuple[np.ndarray, list[int]]:
    """Block 0's states that a measurement reads directly (the fixed-wing C of Eq. (17b):
    X, Θ, ω, and V_a ≈ u_r) and the measurement rows that give them."""
    states = list(gain.meta.state_names)
    idx, rows = [], []
    for i, name in enumerate(gain.meta.measurement_names):
        s = "u_r" if name == "V_a" else name
        if s in states[: gain.meta.block_size]:
            idx.append(states.index(s))
            rows.append(i)
    return np.array(idx, dtype=np.intp), rows


def fallback_problem(gain: GainFile, fallback: GainFile) -> str | None:
    """Why ``fallback`` cannot be ``gain``'s no-airspeed companion (None: it can): the same
    state space, inputs, rate, trim and airframe, and the first nine measurements of ``gain``
    without the airspeed."""
    g, f = gain.meta, fallback.meta
    if f.measurement_names != g.measurement_names[:9] or "V_a" in f.measurement_names:
        return f"fallback gain measures {list(f.measurement_names)}, not the gain's first nine without V_a"
    same = (
        fallback.n_states == gain.n_states and fallback.n_u == gain.n_u and fallback.n_p == gain.n_p
        and f.rate_hz == g.rate_hz and f.trim_airspeed_mps == g.trim_airspeed_mps
        and f.block_size == g.block_size and tuple(f.wind_state_indices) == tuple(g.wind_state_indices)
        and bool(np.array_equal(fallback.x_trim, gain.x_trim))
        and bool(np.array_equal(fallback.u_trim, gain.u_trim))
        and dict(f.actuator_mapping) == dict(g.actuator_mapping)
    )  # fmt: skip
    if not same:
        return ("fallback gain is not the same airframe, trim, rate and state space as the gain "
                "(states, inputs, gPC terms, rate, trim, actuator mapping must match)")  # fmt: skip
    return None

