"""The estimator core, without I/O: typed records in, one EstimateRow per filter step out.

Alignment (issue #5 item 2):
- each stream (attitude, position, actuators, body rates) keeps its newest sample; its time
  (autopilot `time_boot_us`) must strictly increase: duplicates and reordered samples are
  counted and dropped; a backwards jump of more than `reboot_jump_s` is an autopilot reboot:
  every stream is reset, the run clock continues across the outage (receive clock) and the
  outage's steps are written as invalid "autopilot reboot" rows; the wind states are carried
  across an outage of at most `carry_wind_max_s` (else the filter restarts);
- the filter steps at the gain file's fixed rate on the autopilot's clock: step k is at
  t_k = k / rate; a step is taken once any stream's time has reached t_k, using the newest
  sample of each stream; a stream whose newest sample is older than `stale_periods` of its
  own nominal period makes the step invalid (the filter does not step on stale data);
- a stream delivering under half its expected rate (requested on a live link, else its own
  established rate) or with more than 10 % duplicated/reordered samples in its window makes
  the step invalid ("rate: ...", "link: ..."; `onboard.stream_health`);
- a gap longer than `max_gap_s` in every stream skips the missing steps (counted) instead of
  writing thousands of invalid rows;
- an EKF reset (a position sample more than `position_jump_m` from where the previous one's
  velocity puts it, a yaw step more than `yaw_jump_rad` off the previous body rates, or a change
  of the quaternion reset counter) makes the step invalid ("EKF reset: ...") and starts a new
  segment after `settle_s`: rigid-body states reset, wind states carried (the air did not move).
Frames and validity: see `onboard.frames`. Each valid step: x+ = Phi x + Gamma_u du + Gamma_y dy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from onboard.filter import WindFilter
from onboard.frames import (
    EnvelopeConfig,
    Segment,
    envelope_violation,
    heading_residual_rates,
    measurement_perturbation,
    start_segment,
    wrap_pi,
)
from onboard.gain_file import GainFile
from onboard.fastpath.columns import (
    K_ACTUATORS,
    K_ATTITUDE,
    K_EXTRA,
    K_POSITION,
    K_RATES,
    K_VFR,
    ColumnBatch,
    StreamColumns,
)
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    BodyRates,
    Heartbeat,
    PositionNed,
    Received,
    VehicleStatus,
    VfrHud,
)
from onboard.sinks.base import EstimateRow, invalid_step_row, step_row, step_rows
from onboard.stream_health import HealthConfig, StreamHealth

MAV_TYPE_FIXED_WING = 1
#: MAV_TYPEs whose airframe has fixed wings (fixed wing, VTOL variants).
_FIXED_WING_TYPES = {1, 19, 20, 21, 22, 23, 24, 25}
_NAN3 = np.full(3, math.nan)
_ZERO33 = np.zeros((3, 3))
#: Stream of each stream record type (what _stream_of says of an instance of exactly that type).
_STREAM_OF_TYPE: dict[type, str] = {
    Attitude: "attitude", PositionNed: "position", ActuatorOutputs: "actuators", BodyRates: "rates",
}  # fmt: skip
#: feed_columns runs its deferred filter steps (and hands their rows over) this often at most
_DEFER_STEPS = 500
#: Invalid reasons that end straight flight (settling starts again once they clear).
_LEAVES_STRAIGHT = ("turn", "out of", "heading", "EKF reset")
_COLUMN_TYPES = (Attitude, PositionNed, ActuatorOutputs, BodyRates, VfrHud)  # a ColumnBatch's columns
_JUMP_STREAMS = frozenset({"attitude", "position"})  # the streams _check_jump checks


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
    input_trim_tau_s: float | None = 30.0  # None: perturb about the model's trim (see _trim_reference)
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
    # Autopilot reboot: wind states are carried across an outage (receive clock) up to this
    # long (the air mass does not change in seconds); longer or unknown: the filter restarts.
    carry_wind_max_s: float = 30.0
    # Delivered rate and link faults per stream (onboard.stream_health); expected rates per
    # stream ("attitude", "position", "actuators"): on a live link the rates requested.
    health: HealthConfig = field(default_factory=HealthConfig)
    expected_rate_hz: dict[str, float] = field(default_factory=dict)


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
    invalid_reasons: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


class _Stream:
    __slots__ = ("dt_ema", "last_t", "sample")

    def __init__(self) -> None:
        self.last_t: float | None = None
        self.sample: object | None = None
        self.dt_ema: float | None = None  # measured period (EMA of sample intervals)


class _ColumnView:
    """What _step reads of a ColumnBatch while feed_columns runs: the attitude, position and
    actuator rows (Python floats), the newest sample of each stream (``newest``, -1: from
    before the batch) and the inputs of the newest actuator sample (computed when it changes)."""

    __slots__ = ("act", "act_i", "act_u", "att", "newest", "pos")

    def __init__(self, batch: ColumnBatch, newest: list[int]) -> None:
        self.att: list[list[float]] = batch.cols[K_ATTITUDE].vals.tolist()
        self.pos: list[list[float]] = batch.cols[K_POSITION].vals.tolist()
        self.act: list[list[float]] = batch.cols[K_ACTUATORS].vals.tolist()  # (MAVLink: PWM, not normalized)
        self.newest = newest
        self.act_i = -1
        self.act_u: tuple[float, float, float, float] | None = None


class _Deferred:
    """The valid steps feed_columns has not run yet (see _step): [du; dy] of each, flat, and
    their rows' times and positions."""

    __slots__ = ("n", "t_usec", "times", "uy", "xyz")

    def __init__(self) -> None:
        self.n = 0
        self.uy: list[float] = []
        self.times: list[float] = []
        self.xyz: list[float] = []
        self.t_usec: list[int] = []


class Estimator:
    """Feed `Received` records; get the EstimateRows of the steps they complete."""

    def __init__(
        self, gain: GainFile, cfg: EstimatorConfig | None = None,
        observer: Callable[[FilterStepInput], None] | None = None,
    ) -> None:
        """`observer`, if given, is called with the FilterStepInput of every filter step, in
        order, before the step (the study records (du, dy) per segment with it)."""
        self.gain = gain
        self._observer = observer
        self.cfg = cfg or EstimatorConfig()
        self.filter = WindFilter(gain)
        self.period_s = 1.0 / gain.meta.rate_hz
        self.v_trim = gain.meta.trim_airspeed_mps
        self.theta_trim = float(gain.x_trim[4])
        self.u_trim = np.array(gain.u_trim, dtype=float)
        self.u_trim_f: tuple[float, ...] = tuple(self.u_trim.tolist())
        self.amap = dict(gain.meta.actuator_mapping)
        self.counters = Counters()
        self._parametric = not gain.is_nominal
        self.t_origin_s: float | None = None  # first sample: rows are timed from here
        self._streams = {k: _Stream() for k in ("attitude", "position", "actuators", "rates")}
        self._next_k: int | None = None
        self._offset_s = 0.0  # run time = boot time + offset (changes at each reboot)
        self._resume_run_s: float | None = None
        self._segment: Segment | None = None
        self._straight_since: float | None = None
        self._was_valid = False
        self._vehicle_ok: bool | None = None  # None: unknown (no heartbeat / status yet)
        self._airspeed: float | None = None
        self._act_key: tuple[str, int] | None = None
        self._gate: list[float] | None = None  # low-passed [bank, yaw rate] for gating
        self._u_ref: list[float] | None = None  # running [u, theta] trim (see _trim_reference)
        self._u_ref_t0 = 0.0
        self._heading_res = [0.0, 0.0, 0.0, 0.0]  # integral along, cross (m); last rates (m/s)
        # Beyond the paper: a gain synthesized with the airspeed as 10th measurement
        # (`synth --airspeed`) takes Delta V_a = VFR_HUD.airspeed - V_trim.
        self._use_airspeed = gain.n_y == 10 and gain.meta.measurement_names[9] == "V_a"
        self._airspeed_boot_s: float | None = None  # boot time of the newest sample at its arrival
        self._ekf_reset: str | None = None  # reason of an EKF reset seen since the last step
        self._quat_reset_counter: int | None = None
        self._last_recv_s: float | None = None  # receive time of the newest stream sample
        self._outage: tuple[float, float, float | None] | None = None  # see _reboot
        # feed_columns: valid steps deferred (their rows are ints, indices into _done until run)
        self._deferred: _Deferred | None = None
        self._colview: _ColumnView | None = None  # (feed_columns)
        self._deferred_base = 0
        self._done: dict[int, EstimateRow] = {}
        self._inputs_plan: tuple[object, int, tuple[tuple[int, ...], ...], tuple[float, ...]] | None = None
        self._stale_s = {
            k: max(self.cfg.min_stale_s, self.cfg.stale_periods * p)
            for k, p in self.cfg.nominal_period_s.items()
        }
        self._health = {
            k: StreamHealth(self.cfg.health, self.cfg.expected_rate_hz.get(k))
            for k in ("attitude", "position", "actuators")
        }
        # _step's staleness test: (name, stream, nominal stale limit) of the streams it steps on
        self._stale_items = [
            (k, self._streams[k], self._stale_s[k]) for k in ("attitude", "position", "actuators")
        ]
        self._stale_cfg = (self.cfg.stale_periods, self.cfg.max_stale_s)
        self._last_act: ActuatorOutputs | None = None  # _inputs of the newest actuator sample, kept
        self._last_u: tuple[float, float, float, float] | None = None

    # ------------------------------------------------------------------ input records
    def feed(self, item: Received) -> list[EstimateRow]:
        rec = item.record
        self.counters.records += 1
        key = _STREAM_OF_TYPE.get(type(rec))  # the stream records, by type (_stream_of)
        if key is None:
            if isinstance(rec, Heartbeat):
                if rec.compid == 1 or self._vehicle_ok is None:
                    self._vehicle_ok = rec.mav_type in _FIXED_WING_TYPES
                return []
            if isinstance(rec, VehicleStatus):
                if rec.fixed_wing is not None:
                    self._vehicle_ok = bool(rec.fixed_wing) and not bool(rec.in_transition)
                return []
            if isinstance(rec, VfrHud):
                # VFR_HUD has no time field: it is as new as the newest timed sample seen with it.
                self._airspeed = rec.airspeed_mps if math.isfinite(rec.airspeed_mps) else None
                self._airspeed_boot_s = (
                    self._streams["attitude"].last_t if rec.time_boot_us is None else rec.time_boot_us * 1e-6
                )
                return []
            if isinstance(rec, AttitudeQuaternion):
                self._check_quat_reset(rec)
                return []
            key = self._stream_of(rec)
            if key is None:
                return []
        if key == "actuators" and not self._accept_actuators(rec):  # type: ignore[arg-type]
            return []
        t_us = getattr(rec, "time_boot_us", None)
        if not isinstance(t_us, int):
            self.counters.bad_values += 1
            return []
        t = t_us * 1e-6
        stream = self._streams[key]
        rows: list[EstimateRow] = []
        if stream.last_t is not None and t <= stream.last_t:
            if stream.last_t - t > self.cfg.reboot_jump_s:
                self._reboot(item.recv_time_s)
            elif t == stream.last_t:
                self.counters.duplicates += 1
                self._note_dropped(key, stream.last_t)
                return []
            else:
                self.counters.reordered += 1
                self._note_dropped(key, stream.last_t)
                return []
        if self.t_origin_s is None:
            self.t_origin_s = t
        if self._resume_run_s is not None:  # first sample after a reboot: keep run time monotonic
            # The new offset keeps the steps on the old run-time grid (offset mod period kept).
            old_offset = self._offset_s
            self._offset_s = old_offset + self.period_s * round(
                (self._resume_run_s - t - old_offset) / self.period_s)
            self._u_ref_t0 += old_offset - self._offset_s  # the trim mean's start, on the new clock
            self._resume_run_s = None
            rows.extend(self._outage_rows(t))
        next_k = self._next_k
        if (next_k is None or (last_k := math.floor(t / self.period_s + 1e-9)) >= next_k
                or (last_k - next_k) * self.period_s > self.cfg.max_gap_s):  # fmt: skip
            rows.extend(self._flush_to(t))
        dt = None if stream.last_t is None else t - stream.last_t
        if dt is not None:
            stream.dt_ema = dt if stream.dt_ema is None else 0.95 * stream.dt_ema + 0.05 * dt
        health = self._health.get(key)
        if health is not None:
            health.accepted(t, dt)
        if (key in _JUMP_STREAMS and stream.last_t is not None
                and t - stream.last_t <= self.cfg.jump_check_max_dt_s):  # fmt: skip
            self._check_jump(stream.sample, rec, t - stream.last_t)
        stream.last_t = t
        stream.sample = rec
        self._last_recv_s = item.recv_time_s
        return rows

    # ------------------------------------------------------------------ columns (tlog replay)
    def feed_columns(
        self, batch: ColumnBatch, emit: Callable[[list[EstimateRow]], None] | None = None
    ) -> list[EstimateRow] | None:
        """:meth:`feed` of every record of a ColumnBatch, in log order, without building them.

        Taken only where the per-record path would do nothing the columns cannot: no pending
        reboot; every stream's times strictly after its newest sample (no duplicate, reordered
        or rebooted sample); one actuator stream, the one in use; no EKF-reset jump (the same
        tests as _check_jump, with a 1 % margin on their limits). Otherwise returns None and
        changes nothing: feed ``batch.records()`` then. Each stream sample updates the stream
        as feed does (period EMA, health, time); a step reads the newest samples' fields from
        the columns (_ColumnView), the records are built at the end; VFR_HUD and the other
        records as in feed. Rows: those feed returns, in
        order: returned, or handed to ``emit`` in lists as they are done (every _DEFER_STEPS
        valid steps at most: memory stays bounded) and [] returned. Same rows and state as
        feeding the records: tests/onboard/test_replay_columns.py."""
        if self._resume_run_s is not None or self._outage is not None or not self._columns_ok(batch):
            return None
        cols = batch.cols
        streams = [self._streams[k] for k in ("attitude", "position", "actuators", "rates")]
        healths = [self._health.get(k) for k in ("attitude", "position", "actuators", "rates")]
        secs_a = [np.multiply(c.t_us, 1e-6, dtype=np.float64) for c in cols[:K_VFR]]  # t_us * 1e-6, as feed
        secs = [a.tolist() for a in secs_a]
        newest = [-1, -1, -1, -1]  # index of each stream's newest sample in this batch (-1: before it)
        built = [-1, -1, -1, -1]
        rows: list[EstimateRow] = []
        out: list[EstimateRow] = []
        act = cols[K_ACTUATORS]
        if act.t_us.size and self._act_key is None:
            self._act_key = ("SERVO_OUTPUT_RAW", int(act.port[0]))
        self._deferred, self._deferred_base, self._done = _Deferred(), 0, {}
        self._colview = _ColumnView(batch, newest)

        def hand_over() -> None:  # the deferred steps run, every row so far out, in order
            self._run_deferred()
            done = self._done
            ready = [done[r] if type(r) is int else r for r in rows]  # type: ignore[index]
            rows.clear()
            done.clear()
            if emit is None:
                out.extend(ready)
            elif ready:
                emit(ready)

        try:
            self._feed_columns(batch, streams, healths, secs_a, secs, newest, built, rows, hand_over)
            hand_over()
        finally:
            self._deferred = None
            self._done = {}
            self._colview = None
        kinds, index = batch.kinds, batch.index
        last = np.flatnonzero(kinds < K_VFR)
        if last.size:  # the receive time of the newest stream sample
            p = int(last[-1])
            self._last_recv_s = float(cols[int(kinds[p])].recv_s[int(index[p])])
        return out

    def _feed_columns(
        self, batch: ColumnBatch, streams: list[_Stream], healths: list[StreamHealth | None],
        secs_a: list[NDArray[np.float64]], secs: list[list[float]], newest: list[int], built: list[int],
        rows: list[EstimateRow], hand_over: Callable[[], None],
    ) -> None:  # fmt: skip
        """feed_columns' loop (see there), over events instead of records (secs_a: each stream's
        sample times, s; secs: the same as lists).

        The events are the records that take steps (triggers) and the records fed one by one
        (``extra``: heartbeats and the like, which change no stream). A stream record is a
        trigger when floor(t / period + 1e-9) exceeds that of every stream record before it
        and next_k - 1 (next_k: the next step, carried from before the batch; none: the first
        stream record triggers): after each step, next_k is that value + 1 (_flush_to), so
        feed's test ``floor(...) >= next_k`` holds exactly there. Between events nothing reads the
        streams, so each is brought up to its newest sample before the event at once: its
        time, its period EMA (feed's recursion, over the batch beforehand), its health
        (every sample, in order: StreamHealth.accepted_many), VFR_HUD's airspeed."""
        cols = batch.cols
        period = self.period_s
        kinds, index = batch.kinds, batch.index
        if not kinds.size:
            return
        pos = [np.flatnonzero(kinds == k) for k in range(K_EXTRA + 1)]  # each kind's records, in order
        t_all = np.full(kinds.size, -np.inf)
        for k in range(K_VFR):
            t_all[pos[k]] = secs_a[k][index[pos[k]]]
        k_all = np.floor(t_all / period + 1e-9)
        before = np.empty_like(k_all)  # the largest step index of the stream records before each
        before[0] = -np.inf if self._next_k is None else self._next_k - 1
        np.maximum.accumulate(k_all[:-1], out=before[1:])
        np.maximum(before[1:], before[0], out=before[1:])
        trig = np.flatnonzero(k_all > before)
        events = np.union1d(trig, pos[K_EXTRA])
        is_trig = np.isin(events, trig).tolist()
        # newest sample of each kind before each event (-1: none in this batch)
        upto = [(np.searchsorted(pos[k], events) - 1).tolist() for k in range(K_VFR + 1)]
        att_stream = streams[K_ATTITUDE]
        if self.t_origin_s is None:
            first = np.flatnonzero(kinds < K_VFR)
            if first.size:
                self.t_origin_s = float(t_all[first[0]])
        emas = [_period_emas(secs[k], streams[k].last_t, streams[k].dt_ema) for k in range(K_VFR)]
        vfr_air = cols[K_VFR].vals[:, 0].tolist() if cols[K_VFR].vals.size else []
        # each VFR_HUD's time: the newest attitude sample's at its arrival (it has no time field)
        att_at_vfr = (np.searchsorted(pos[K_ATTITUDE], pos[K_VFR]) - 1).tolist()
        t_att, att_t0 = secs[K_ATTITUDE], att_stream.last_t
        vfr_seen = -1
        t_event = t_all[events].tolist()  # (the time of each trigger)
        extra_of = index[events].tolist()  # (the index in batch.extra of each other event)
        extra = batch.extra

        def advance(e: int) -> None:  # every kind up to its newest record before event e
            nonlocal vfr_seen
            for k in range(K_VFR):
                j = upto[k][e]
                i = newest[k]
                if j > i:
                    s = streams[k]
                    h = healths[k]
                    if h is not None:
                        h.accepted_many(secs[k][i + 1 : j + 1], s.last_t)
                    s.last_t = secs[k][j]
                    s.dt_ema = emas[k][j]
                    newest[k] = j
                    if s.sample is None and k < K_RATES:  # (_step's "no data yet" test reads it)
                        s.sample = batch.sample(k, j)
                        built[k] = j
            j = upto[K_VFR][e]
            if j > vfr_seen:
                vfr_seen = j
                a = vfr_air[j]
                self._airspeed = a if math.isfinite(a) else None
                i = att_at_vfr[j]
                self._airspeed_boot_s = t_att[i] if i >= 0 else att_t0

        for e in range(events.size):
            advance(e)
            if is_trig[e]:  # (_step reads the newest samples from the columns: _ColumnView)
                rows.extend(self._flush_to(t_event[e]))
                if self._deferred is not None and self._deferred.n >= _DEFER_STEPS:
                    hand_over()
            else:
                rows.extend(self.feed(extra[extra_of[e]]))
        upto = [[pos[k].size - 1] for k in range(K_VFR + 1)]  # the end: every record taken
        advance(0)
        self.counters.records += int(np.count_nonzero(kinds <= K_VFR))
        for k in range(4):
            if newest[k] != built[k] and newest[k] >= 0:
                streams[k].sample = batch.sample(k, newest[k])

    def _columns_ok(self, batch: ColumnBatch) -> bool:
        """The checks of feed_columns (see there); and that no record fed one by one (``extra``)
        is a stream or VFR_HUD record (_feed_columns steps only at stream records)."""
        if any(isinstance(it.record, _COLUMN_TYPES) for it in batch.extra):
            return False
        cols = batch.cols
        for kind, key in ((K_ATTITUDE, "attitude"), (K_POSITION, "position"), (K_ACTUATORS, "actuators"),
                          (K_RATES, "rates")):  # fmt: skip
            t = cols[kind].t_us
            if not t.size:
                continue
            last = self._streams[key].last_t
            if last is not None and int(t[0]) * 1e-6 <= last:
                return False
            if t.size > 1 and bool((np.diff(t) <= 0).any()):
                return False
        act = cols[K_ACTUATORS]
        if act.t_us.size:
            ports = set(act.port.tolist())
            if len(ports) != 1:
                return False
            act_key = ("SERVO_OUTPUT_RAW", next(iter(ports)))
            if self._act_key is None:
                if not any(math.isfinite(v) and v != 0.0 for v in act.vals[0].tolist()):
                    return False
            elif act_key != self._act_key:
                return False
        return not self._jump_possible(cols[K_POSITION], "position") and not self._jump_possible(
            cols[K_ATTITUDE], "attitude")

    def _jump_possible(self, c: StreamColumns, key: str) -> bool:
        """Whether _check_jump could note an EKF reset between consecutive samples of c (and
        the stream's newest sample before them): its tests on arrays, limits less 1 %."""
        if not c.t_us.size:
            return False
        t = c.t_us * 1e-6
        v = list(c.vals.T)
        prev = self._streams[key].sample
        if prev is not None:
            last_t = self._streams[key].last_t
            assert last_t is not None
            t = np.concatenate([[last_t], t])
            if key == "position":
                assert isinstance(prev, PositionNed)
                head = [prev.x_m, prev.y_m, prev.z_m, prev.vx_mps, prev.vy_mps, prev.vz_mps]
            else:
                assert isinstance(prev, Attitude)
                p0, q0, r0 = prev.rollspeed_radps, prev.pitchspeed_radps, prev.yawspeed_radps
                if p0 is None or q0 is None or r0 is None:
                    return True
                head = [prev.roll_rad, prev.pitch_rad, prev.yaw_rad, p0, q0, r0]
            v = [np.concatenate([[h], x]) for h, x in zip(head, v, strict=True)]
        if t.size < 2:
            return False
        dt = np.diff(t)
        near = dt <= self.cfg.jump_check_max_dt_s
        if key == "position":
            x, y, z, vx, vy, vz = v
            ex = x[:-1] + 0.5 * (vx[:-1] + vx[1:]) * dt - x[1:]
            ey = y[:-1] + 0.5 * (vy[:-1] + vy[1:]) * dt - y[1:]
            ez = z[:-1] + 0.5 * (vz[:-1] + vz[1:]) * dt - z[1:]
            err = np.sqrt(ex * ex + ey * ey + ez * ez)
            return bool((near & ~(err <= 0.99 * self.cfg.position_jump_m)).any())
        roll, pitch, yaw, _, q, r = v
        c_ = np.cos(pitch)
        term = (q * np.sin(roll) + r * np.cos(roll)) / np.where(np.abs(c_) < 0.1, 1.0, c_)
        checked = near & (np.abs(c_[:-1]) >= 0.1) & (np.abs(c_[1:]) >= 0.1)
        psidot = 0.5 * (term[:-1] + term[1:])
        d = yaw[1:] - yaw[:-1] - psidot * dt
        err = np.abs((d + math.pi) % (2.0 * math.pi) - math.pi)
        return bool((checked & ~(err <= 0.99 * self.cfg.yaw_jump_rad)).any())

    def _note_dropped(self, key: str, t_newest: float) -> None:
        health = self._health.get(key)
        if health is not None:
            health.dropped_at(t_newest)

    def stream_rates(self) -> dict[str, dict[str, float | None]]:
        """Expected (requested) and established rate of each stream the filter steps on (Hz)."""
        return {k: h.as_dict() for k, h in self._health.items()}

    def _note_ekf_reset(self, reason: str) -> None:
        self.counters.ekf_resets += 1
        self._ekf_reset = reason

    def _check_quat_reset(self, rec: AttitudeQuaternion) -> None:
        c = rec.reset_counter
        if c is None:
            return
        if self._quat_reset_counter is not None and c != self._quat_reset_counter:
            self._note_ekf_reset(f"EKF reset: quaternion reset counter {self._quat_reset_counter} -> {c}")
        self._quat_reset_counter = c

    def _check_jump(self, prev: object, rec: object, dt: float) -> None:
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

    def feed_many(self, items: Iterable[Received]) -> list[EstimateRow]:
        out: list[EstimateRow] = []
        for it in items:
            out.extend(self.feed(it))
        return out

    def _accept_actuators(self, rec: ActuatorOutputs) -> bool:
        """Use one actuator stream: the first (source, port) that drives any output.

        A log may carry several (PX4 actuator_outputs instances, servos and motors topics;
        MAVLink SERVO_OUTPUT_RAW ports 0 and 1); mixing them would step on unrelated data.
        """
        key = (rec.source, rec.port)
        if self._act_key is None:
            if not any(math.isfinite(v) and v != 0.0 for v in rec.outputs):
                return False
            self._act_key = key
        return key == self._act_key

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

    def _reboot(self, recv_s: float | None = None) -> None:
        """The autopilot's clock went back: it rebooted. The run clock continues across the
        outage, measured on the receive clock when known (live links, tlogs; else one period);
        the outage's steps are written as invalid rows ("autopilot reboot") when it is shorter
        than max_gap_s (like a link gap), skipped and counted otherwise. The wind states are
        carried when the outage is known and at most carry_wind_max_s, else the filter restarts."""
        self.counters.reboots += 1
        last = max((s.last_t for s in self._streams.values() if s.last_t is not None), default=0.0)
        outage = None
        if recv_s is not None and self._last_recv_s is not None and recv_s >= self._last_recv_s:
            outage = recv_s - self._last_recv_s
        self._resume_run_s = last + self._offset_s + max(self.period_s, outage or 0.0)
        self._outage = None
        if self._next_k is not None:  # (run time of the last step taken, old offset, outage)
            self._outage = ((self._next_k - 1) * self.period_s + self._offset_s, self._offset_s,
                            outage)  # fmt: skip
        for s in self._streams.values():
            s.last_t, s.sample = None, None
        for h in self._health.values():
            h.restart()
        if outage is None or outage > self.cfg.carry_wind_max_s:
            self.filter.reset()
            self._segment = None
        # else: keep the state and the old segment; _new_segment carries the wind states (rotated)
        self._gate = None
        self._straight_since = None
        self._was_valid = False
        self._next_k = None

    def _outage_rows(self, t: float) -> list[EstimateRow]:
        """Invalid rows for the steps of a reboot's outage (see _reboot), on the run clock."""
        if self._outage is None:
            return []
        last_run, old_offset, outage = self._outage
        self._outage = None
        first_new_run = math.ceil(t / self.period_s - 1e-9) * self.period_s + self._offset_s
        n = max(0, round((first_new_run - last_run) / self.period_s) - 1)
        if n * self.period_s > self.cfg.max_gap_s:
            self.counters.skipped_steps += n
            return []
        what = f"no data for {outage:.1f} s" if outage is not None else "boot time went back"
        rows = []
        for j in range(1, n + 1):
            t_old = last_run + j * self.period_s - old_offset  # on the old boot clock
            self.counters.steps += 1
            row = self._invalid(t_old + old_offset - self._offset_s, f"autopilot reboot: {what}")
            rows.append(replace(row, time_usec=round(t_old * 1e6)))
        return rows

    # ------------------------------------------------------------------ stepping
    def _flush_to(self, t: float) -> list[EstimateRow]:
        """Take every step t_k <= t that has not been taken."""
        if self._next_k is None:
            self._next_k = math.ceil(t / self.period_s - 1e-9)
        rows = []
        last_k = math.floor(t / self.period_s + 1e-9)
        if (last_k - self._next_k) * self.period_s > self.cfg.max_gap_s:
            skip = last_k - self._next_k
            self.counters.skipped_steps += skip
            self._next_k = last_k
        while self._next_k <= last_k:
            rows.append(self._step(self._next_k * self.period_s))
            self._next_k += 1
        return rows

    def _invalid(self, t: float, reason: str) -> EstimateRow:
        head = reason.partition(":")[0]
        reasons = self.counters.invalid_reasons
        reasons[head] = reasons.get(head, 0) + 1
        self._was_valid = False
        if reason.startswith(_LEAVES_STRAIGHT):
            self._straight_since = None
        return invalid_step_row(self._row_time(t), reason, self._parametric, round(t * 1e6))

    def _row_time(self, t: float) -> float:
        return t + self._offset_s - (self.t_origin_s or 0.0)

    def _step(self, t: float) -> EstimateRow:
        self.counters.steps += 1
        # Every stream's health is judged at every step (its hysteresis needs each verdict).
        unhealthy = None
        for key, health in self._health.items():
            why = health.problem(key, t)
            unhealthy = unhealthy or why
        if self._vehicle_ok is False:
            return self._invalid(t, "vehicle is not in fixed-wing flight")
        if self._ekf_reset is not None:
            reason, self._ekf_reset = self._ekf_reset, None
            return self._invalid(t, reason)
        stale_periods, max_stale = self._stale_cfg
        for key, s, stale_s in self._stale_items:
            if s.sample is None:
                return self._invalid(t, f"no data yet: {key}")
            assert s.last_t is not None
            # stale_periods of the stream's period: nominal, or measured when slower (capped):
            # min(max(stale_s, measured), max_stale), without the builtins' call overhead
            measured = stale_periods * (s.dt_ema or 0.0)
            limit = measured if measured > stale_s else stale_s
            if limit > max_stale:
                limit = max_stale
            if t - s.last_t > limit:
                return self._invalid(t, f"stale: {key} ({t - s.last_t:.2f} s old)")
        if unhealthy is not None:
            return self._invalid(t, unhealthy)
        cv = self._colview
        ia, ip, iu = cv.newest[:3] if cv is not None else (-1, -1, -1)
        if ia >= 0:  # (feed_columns: the newest samples' fields from the columns, not built)
            assert cv is not None
            roll, pitch, yaw, p, q, r = cv.att[ia]
            pqr: tuple[float, float, float] | None = (p, q, r)
        else:
            att = self._stale_items[0][1].sample
            assert isinstance(att, Attitude)
            roll, pitch, yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
            pqr = self._rates(att)
        if pqr is None:
            return self._invalid(t, "no body rates")
        if self._use_airspeed:
            if self._airspeed is None or self._airspeed_boot_s is None:
                return self._invalid(t, "no data yet: airspeed (VFR_HUD)")
            if t - self._airspeed_boot_s > self.cfg.airspeed_stale_s:
                return self._invalid(t, f"stale: airspeed ({t - self._airspeed_boot_s:.2f} s old)")
        if iu >= 0:
            assert cv is not None
            if iu != cv.act_i:
                cv.act_i, cv.act_u = iu, self._inputs_of(cv.act[iu], False)
            u = cv.act_u
        else:
            act = self._stale_items[2][1].sample
            assert isinstance(act, ActuatorOutputs)
            if act is self._last_act:  # (records are immutable: 10 Hz actuators, 50 Hz steps)
                u = self._last_u
            else:
                u = self._last_u = self._inputs(act)
                self._last_act = act
        if u is None:
            return self._invalid(t, "actuator outputs do not cover the mapped channels")
        if ip >= 0:
            assert cv is not None
            x_m, y_m, z_m, vx, vy, _ = cv.pos[ip]
        else:
            pos = self._stale_items[1][1].sample
            assert isinstance(pos, PositionNed)
            x_m, y_m, z_m, vx, vy = pos.x_m, pos.y_m, pos.z_m, pos.vx_mps, pos.vy_mps
        speed = self._airspeed if self._airspeed is not None else math.hypot(vx, vy)
        # Gate on bank and yaw rate low-passed over `gate_tau_s`: turbulence makes them flicker
        # past the limits for a moment; a turn holds them there.
        a = min(1.0, self.period_s / self.cfg.gate_tau_s)
        gate = self._gate
        if gate is None:
            self._gate = gate = [roll, pqr[2]]
        else:
            gate[0] += a * (roll - gate[0])
            gate[1] += a * (pqr[2] - gate[1])
        why = envelope_violation(
            gate[0], pitch, yaw, gate[1], speed, self.theta_trim, self.v_trim,
            self.cfg.envelope, self._segment if self._was_valid else None,
        )  # fmt: skip
        if why:
            return self._invalid(t, why)
        if not self._was_valid:
            # Straight again: wait settle_s, then start a new segment (DESIGN.md: reset the
            # rigid-body perturbation states, carry the wind states across, rotated).
            if self._straight_since is None:
                self._straight_since = t
            if t - self._straight_since < self.cfg.envelope.settle_s - 1e-9:
                return self._invalid(t, "settling: straight flight not yet held")
            self._new_segment(t, yaw, np.array([x_m, y_m, z_m]))
        seg = self._segment
        assert seg is not None
        u_ref, theta_ref = self._trim_reference(t, u, pitch)
        dy = measurement_perturbation(seg, t, x_m, y_m, z_m, roll, pitch, yaw, pqr, theta_ref, self.v_trim)
        if self._use_airspeed:
            assert self._airspeed is not None
            dy.append(self._airspeed - self.v_trim)  # Delta V_a ~ Delta u_r (offline_synth.augment)
        if self.cfg.heading_residual:
            # The segment's steps are consecutive valid ones (an invalid step ends the segment):
            # trapezoid from its start, where dpsi = 0.
            h = self._heading_res
            ra, rc = heading_residual_rates(dy[5], self.v_trim)
            if seg.t0_s < t:
                h[0] += 0.5 * self.period_s * (ra + h[2])
                h[1] += 0.5 * self.period_s * (rc + h[3])
            h[2], h[3] = ra, rc
            dy[0] -= h[0]
            dy[1] -= h[1]
        du = [u[0] - u_ref[0], u[1] - u_ref[1], u[2] - u_ref[2], u[3] - u_ref[3]]
        # Finite entries only (NaN or inf in any one makes the sum non-finite; a finite sum of
        # huge entries that overflows is checked entry by entry).
        if not math.isfinite(sum(dy) + sum(du)) and not all(map(math.isfinite, dy + du)):
            self.counters.bad_values += 1
            return self._invalid(t, "non-finite measurement")
        self.counters.valid_steps += 1
        if self._observer is not None:
            self._observer(FilterStepInput(self.counters.segments, round(t * 1e6), tuple(du), tuple(dy),
                                           seg.R_ned_from_track, seg.psi_s))  # fmt: skip
        d = self._deferred
        if d is not None:  # (feed_columns: the filter steps of a batch at once)
            d.uy += du
            d.uy += dy
            d.times.append(self._row_time(t))
            d.xyz += (x_m, y_m, z_m)
            d.t_usec.append(round(t * 1e6))
            d.n += 1
            return d.n - 1 + self._deferred_base  # type: ignore[return-value]
        # w_NED = R_z(psi_s) w_T and R Sigma R^T, the rotation folded into the filter's output rows
        wind, cov = self.filter.step_ned(du, dy)
        # wind, cov and X are this step's own: handed over, not copied (cov.diagonal(), what
        # np.diag(cov) returns, is a read-only view of cov).
        return step_row(
            self._row_time(t), wind, cov, self._parametric, np.array([x_m, y_m, z_m]), round(t * 1e6)
        )

    def _trim_reference(
        self, t: float, u: tuple[float, float, float, float], theta: float
    ) -> tuple[Sequence[float], float]:
        """The input and pitch trim that the perturbations are taken about.

        With `input_trim_tau_s` None: the model's trim (u_trim, theta_trim). Otherwise the
        running mean, in valid flight, of the actuator commands and (with `adapt_pitch_trim`) of
        the pitch angle: a cumulative mean for the first tau seconds, then an exponential one.
        Why: the real aircraft's trim throttle, elevator and angle of attack differ from the
        model's whenever its coefficients do (Table 5). The model reads a throttle offset of 0.1
        as a 4 m/s airspeed change (A(7,7) is only -0.2 1/s) and a pitch offset of 5 mrad as a
        0.25 m/s one (through g), i.e. as wind. Referencing to their own means removes those
        biases, at the price of assuming the aircraft holds its trim airspeed and altitude on
        average (an airspeed- and altitude-holding autopilot does): the *mean* vertical wind is
        then not observable, only its variations.
        """
        tau = self.cfg.input_trim_tau_s
        if tau is None:
            return self.u_trim_f, self.theta_trim
        ref = self._u_ref
        if ref is None:
            self._u_ref = ref = [*u, theta]
            self._u_ref_t0 = t
        else:
            # ref += min(a, 1) (r - ref) per entry, r = [u, theta]
            a = min(self.period_s / min(tau, max(self.period_s, t - self._u_ref_t0)), 1.0)
            ref[0] += a * (u[0] - ref[0])
            ref[1] += a * (u[1] - ref[1])
            ref[2] += a * (u[2] - ref[2])
            ref[3] += a * (u[3] - ref[3])
            ref[4] += a * (theta - ref[4])
        theta_ref = ref[4] if self.cfg.adapt_pitch_trim else self.theta_trim
        return ref, theta_ref

    def _run_deferred(self) -> None:
        """The filter steps feed_columns deferred (see _step), at once: their rows into _done."""
        d = self._deferred
        if d is None or not d.n:
            return
        uy = np.fromiter(d.uy, np.float64, len(d.uy)).reshape(d.n, -1)
        xyz = np.fromiter(d.xyz, np.float64, len(d.xyz)).reshape(d.n, 3)
        means, covs = self.filter.step_many(uy)
        rows = step_rows(d.times, means, covs, self._parametric, xyz, d.t_usec)
        base = self._deferred_base
        self._done.update(zip(range(base, base + d.n), rows, strict=True))
        self._deferred_base += d.n
        self._deferred = _Deferred()

    def _new_segment(self, t: float, psi: float, X: np.ndarray) -> None:
        if self._deferred is not None and self._deferred.n:  # the state is read below: run them first
            self._run_deferred()
        old = self._segment
        new = start_segment(t, psi, X)
        if old is not None:
            # Carry the wind states: rotate every coefficient's zeta from the old track frame
            # into the new one (the wind is a vector; only its components change).
            Rrel = new.R_ned_from_track.T @ old.R_ned_from_track
            x = np.array(self.filter.state, dtype=float)
            bs = self.gain.meta.block_size
            idx = list(self.gain.meta.wind_state_indices)
            for j in range(self.gain.n_p):
                sl = [j * bs + i for i in idx]
                x[sl] = Rrel @ x[sl]
            self.filter.reset(x)
        self.filter.reset_rigid_body()
        self.filter.set_track_heading(new.cos_psi, new.sin_psi)
        self._heading_res = [0.0, 0.0, 0.0, 0.0]
        self._segment = new
        self._was_valid = True
        self.counters.segments += 1

    def _rates(self, att: Attitude) -> tuple[float, float, float] | None:
        r = self._streams["rates"].sample
        if isinstance(r, BodyRates) and att.rollspeed_radps is None:
            return (r.p_radps, r.q_radps, r.r_radps)
        if att.rollspeed_radps is None or att.pitchspeed_radps is None or att.yawspeed_radps is None:
            return None
        return (att.rollspeed_radps, att.pitchspeed_radps, att.yawspeed_radps)

    def _inputs(self, act: ActuatorOutputs) -> tuple[float, float, float, float] | None:
        """Actuator outputs -> u = [dT, da, de, dr] with the gain file's mapping."""
        return self._inputs_of(act.outputs, act.normalized)

    def _inputs_of(self, out: Sequence[float], normalized: bool) -> tuple[float, float, float, float] | None:
        """_inputs of an ActuatorOutputs' ``outputs`` and ``normalized``."""
        m = self.amap
        plan = self._inputs_plan
        if plan is None or plan[0] is not m:  # the mapping's constants, once per mapping
            chans = [*m["aileron"], *m["elevator"], *m["rudder"], *m["throttle"]]
            idx = tuple(tuple(c - 1 for c in m[k]) for k in ("throttle", "aileron", "elevator", "rudder"))
            signs = tuple(m[f"{k}_sign"] for k in ("aileron", "elevator", "rudder"))
            self._inputs_plan = plan = (m, max(chans), idx, signs)
        _, max_chan, idx, signs = plan
        if max_chan > len(out):
            return None
        pmin, pmax, pc = m["pwm_min_us"], m["pwm_max_us"], m["pwm_center_us"]
        smax = m["surface_max_rad"]
        if not normalized and len(idx[0]) == len(idx[1]) == len(idx[2]) == len(idx[3]) == 1:
            # one channel each (the common mapping): the loop below, in line (0 + x: its sum)
            half = 0.5 * (pmax - pmin)
            sa, se, sr = signs
            return (
                ((0 + out[idx[0][0]]) - pmin) / (pmax - pmin),
                ((0 + out[idx[1][0]]) - pc) / half * smax * sa,
                ((0 + out[idx[2][0]]) - pc) / half * smax * se,
                ((0 + out[idx[3][0]]) - pc) / half * smax * sr,
            )

        means = []  # of the throttle, aileron, elevator, rudder channels: sum(...) / len(...)
        for ch in idx:
            total: float = 0  # an int, as sum() starts
            for i in ch:
                total += out[i]
            means.append(total / len(ch))
        if normalized:  # surfaces -1..1, motors 0..1 (PX4 actuator_servos / _motors)
            thr = means[0]
            surf = [mean * smax * sign for mean, sign in zip(means[1:], signs, strict=True)]
        else:
            half = 0.5 * (pmax - pmin)
            thr = (means[0] - pmin) / (pmax - pmin)
            surf = [(mean - pc) / half * smax * sign for mean, sign in zip(means[1:], signs, strict=True)]
        return (thr, surf[0], surf[1], surf[2])

    def summary(self) -> dict[str, object]:
        """Counters, plus the autopilot time (s since boot) of the first sample: row time 0."""
        return {**self.counters.as_dict(), "first_sample_boot_s": self.t_origin_s}


def _period_emas(ts: list[float], last_t: float | None, ema: float | None) -> list[float | None]:
    """A stream's period EMA after each sample of ts, as feed updates it (from the stream's
    newest time and EMA before them)."""
    out: list[float | None] = []
    add = out.append
    for t in ts:
        if last_t is not None:
            dt = t - last_t
            ema = dt if ema is None else 0.95 * ema + 0.05 * dt
        add(ema)
        last_t = t
    return out
