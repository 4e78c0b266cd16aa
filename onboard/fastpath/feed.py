"""Estimator.feed of a ColumnBatch's records without building them: the columnar replay's
estimator side (see onboard.fastpath).

Taken only where the per-record path would do nothing the columns cannot: no pending reboot;
every stream's times strictly after its newest sample (no duplicate, reordered or rebooted
sample); one actuator stream, the one in use; no EKF-reset jump (the same tests as
ValidityGate.check_jump, with a 1 % margin on their limits). Otherwise :func:`feed_columns`
returns None and changes nothing: the caller feeds ``batch.records()`` then. Each stream
sample updates the stream as feed does (period EMA, health, time); a step reads the newest
samples' fields from the columns (:class:`ColumnView`), the records are built at the end;
VFR_HUD and the other records as in feed. The valid steps' filter steps are deferred
(:class:`Deferred`) and run many at once (WindFilter.step_many), every _DEFER_STEPS at most
and before anything reads the filter state (a new segment). Same rows and state as feeding
the records: tests/onboard/test_replay_columns.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from onboard.alignment import Stream, StreamAlignment
from onboard.estimator_types import (
    Counters,
    EstimatorConfig,
    Measured,
    StepUncertainty,
    attach_uncertainty,
    mark_airspeed,
)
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
from onboard.fastpath.rows import step_rows
from onboard.filter import FilterPair, WindFilter
from onboard.records import ActuatorOutputs, Attitude, BodyRates, PositionNed, Received, VfrHud
from onboard.rows import EstimateRow
from onboard.stream_health import StreamHealth

_R = TypeVar("_R")


class Estimator(Protocol):
    """What the columnar feed reads and sets of an onboard.estimator.Estimator (a Protocol, so
    that this optimisation imports nothing of the estimator that calls it: no import cycle).
    The underscored members are the estimator's stepping state, shared with this module only."""

    align: StreamAlignment
    cfg: EstimatorConfig
    counters: Counters
    filter: WindFilter
    period_s: float
    _parametric: bool
    _next_k: int | None
    _deferred: Deferred | None
    _colview: ColumnView | None
    _pair: FilterPair | None
    _va_step: bool
    _want: int
    _air_status: str

    def feed(self, item: Received) -> list[EstimateRow]: ...

    def _flush_to(self, t: float, step: Callable[[float], _R]) -> list[_R]: ...

    def _measure(self, t: float) -> EstimateRow | Measured: ...

    def _check(
        self, row: EstimateRow, t: float, nu: NDArray[np.float64] | None, unc: StepUncertainty,
        du: NDArray[np.float64],
    ) -> None: ...

#: feed_columns runs its deferred filter steps (and hands their rows over) this often at most
_DEFER_STEPS = 500
_COLUMN_TYPES = (Attitude, PositionNed, ActuatorOutputs, BodyRates, VfrHud)  # a ColumnBatch's columns
_STREAM_KEYS = ("attitude", "position", "actuators", "rates")  # in column order (K_ATTITUDE ...)


class ColumnView:
    """What Estimator._measure reads of a ColumnBatch while feed_columns runs: the attitude,
    position and actuator rows (Python floats), the newest sample of each stream (``newest``,
    -1: from before the batch) and the inputs of the newest actuator sample (computed when it
    changes)."""

    __slots__ = ("act", "act_i", "act_u", "att", "newest", "pos")

    def __init__(self, batch: ColumnBatch, newest: list[int]) -> None:
        self.att: list[list[float]] = batch.cols[K_ATTITUDE].vals.tolist()
        self.pos: list[list[float]] = batch.cols[K_POSITION].vals.tolist()
        self.act: list[list[float]] = batch.cols[K_ACTUATORS].vals.tolist()  # (MAVLink: PWM, not normalized)
        self.newest = newest
        self.act_i = -1
        self.act_u: tuple[float, float, float, float] | None = None


class Deferred:
    """The valid steps feed_columns has not run yet: [du; dy] of each, flat, and their rows'
    times and positions. :meth:`step` is the step feed_columns takes (Estimator._step with the
    filter step deferred): it returns the invalid row, or None for a deferred valid step, whose
    row :meth:`run` appends to ``done``; the deferred rows come out in the order of the Nones."""

    __slots__ = ("_est", "_measure", "align", "done", "n", "na_done", "na_out", "pair", "parametric",
                 "status", "times", "unc", "uy", "va_step", "want", "xyz")  # fmt: skip

    def __init__(self, est: Estimator) -> None:
        self._est = est
        self._measure = est._measure
        self.align = est.align
        self.parametric = est._parametric
        self.pair = est._pair
        self.done: list[EstimateRow] = []
        self._clear()

    def _clear(self) -> None:
        self.n = 0
        self.uy: list[float] = []
        self.times: list[float] = []  # boot time of each step (s)
        self.xyz: list[float] = []
        self.unc: list[StepUncertainty] = []
        # with a FilterPair: per step, whether the airspeed filter steps, the source wanted and
        # the airspeed status; the no-airspeed filter's outputs of the first na_done steps
        self.va_step: list[bool] = []
        self.want: list[int] = []
        self.status: list[str] = []
        self.na_done = 0
        self.na_out: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []

    def step(self, t: float) -> EstimateRow | None:
        m = self._measure(t)
        if isinstance(m, EstimateRow):
            return m
        du, dy, x_m, y_m, z_m, unc = m
        self.unc.append(unc)
        self.uy += du
        self.uy += dy
        self.times.append(t)
        self.xyz += (x_m, y_m, z_m)
        self.n += 1
        if self.pair is not None:
            est = self._est
            self.va_step.append(est._va_step)
            self.want.append(est._want)
            self.status.append(est._air_status)
        return None

    def _uy(self) -> NDArray[np.float64]:
        return np.fromiter(self.uy, np.float64, len(self.uy)).reshape(self.n, -1)

    def run_na(self, pair: FilterPair) -> None:
        """The no-airspeed filter's deferred steps only (its wind is read: the airspeed check),
        the airspeed filter's left deferred (its step_many blocks as without the fallback)."""
        if self.na_done < self.n:
            w = len(self.uy) // self.n
            new = self.uy[self.na_done * w :]
            part = np.fromiter(new, np.float64, len(new)).reshape(-1, w)[:, : pair.n_uy_na]
            mn, cn = pair.na.step_many(np.ascontiguousarray(part))
            pair.na_steps += part.shape[0]
            pair.last_na = (mn[-1], cn[-1])
            self.na_out.append((mn, cn))
            self.na_done = self.n

    def run(self, filt: WindFilter) -> None:
        """The filter steps deferred so far, at once: their rows onto ``done``. (Their row
        times: StreamAlignment.run_time of each, with the offset and origin of their steps: a
        ColumnBatch holds no reboot, and its first stream sample sets the origin.)"""
        if not self.n:
            return
        uy = self._uy()
        xyz = np.fromiter(self.xyz, np.float64, len(self.xyz)).reshape(self.n, 3)
        pair = self.pair
        srcs: list[int] = []
        nus: list[NDArray[np.float64] | None]
        if pair is None:
            means, covs = filt.step_many(uy)
            nus = list(filt.innovations) if filt.innovations is not None else [None] * self.n
        else:
            self.run_na(pair)
            na = self.na_out[0] if len(self.na_out) == 1 else (
                np.concatenate([m for m, _ in self.na_out]), np.concatenate([c for _, c in self.na_out]))
            means, covs, srcs = pair.step_many(uy, self.va_step, self.want, na)
            nus = self._va_innovations(pair)
        offset, origin = self.align.offset_s, self.align.t_origin_s or 0.0
        run_times = [t + offset - origin for t in self.times]  # StreamAlignment.run_time
        t_usec = [round(t * 1e6) for t in self.times]
        rows = step_rows(run_times, means, covs, self.parametric, xyz, t_usec)
        est = self._est
        if pair is not None:
            for row, src, st, u in zip(rows, srcs, self.status, self.unc, strict=True):
                if src or st != "ok":
                    mark_airspeed(row, st, src)
                if attach_uncertainty(row, u, src):
                    est.counters.note_converging()
        else:
            for row, u in zip(rows, self.unc, strict=True):
                if attach_uncertainty(row, u, 0):
                    est.counters.note_converging()
        n_u = est.filter.gain.n_u
        for row, t, nu, u, du in zip(rows, self.times, nus, self.unc, uy[:, :n_u], strict=True):
            est._check(row, t, nu, u, du)  # (the consistency monitor's steps, in order)
        self.done += rows
        self._clear()


    def _va_innovations(self, pair: FilterPair) -> list[NDArray[np.float64] | None]:
        """The airspeed filter's innovation of each deferred step (None where it did not step:
        the consistency monitor watches the gain's own filter), from its step_many."""
        nu = pair.va.innovations
        steps = [i for i, s in enumerate(self.va_step) if s]
        out: list[NDArray[np.float64] | None] = [None] * self.n
        if nu is None or not steps:
            return out
        for j, i in enumerate(steps):
            out[i] = nu[j]
        return out


def feed_columns(
    est: Estimator, batch: ColumnBatch, emit: Callable[[list[EstimateRow]], None] | None = None
) -> list[EstimateRow] | None:
    """:meth:`Estimator.feed` of every record of ``batch``, in log order, without building them
    (see the module docstring). Rows: those feed returns, in order: returned, or handed to
    ``emit`` in lists as they are done (every _DEFER_STEPS valid steps at most: memory stays
    bounded) and [] returned. None: declined, nothing changed."""
    al = est.align
    if al.resume_run_s is not None or al.outage is not None or not _columns_ok(est, batch):
        return None
    cols = batch.cols
    streams = [al.streams[k] for k in _STREAM_KEYS]
    healths = [al.health.get(k) for k in _STREAM_KEYS]
    secs_a = [np.multiply(c.t_us, 1e-6, dtype=np.float64) for c in cols[:K_VFR]]  # t_us * 1e-6, as feed
    secs = [a.tolist() for a in secs_a]
    newest = [-1, -1, -1, -1]  # index of each stream's newest sample in this batch (-1: before it)
    built = [-1, -1, -1, -1]
    rows: list[EstimateRow | None] = []  # None: a deferred step's row (Deferred.done, in order)
    out: list[EstimateRow] = []
    act = cols[K_ACTUATORS]
    if act.t_us.size and al.act_key is None:
        al.act_key = ("SERVO_OUTPUT_RAW", int(act.port[0]))
    d = est._deferred = Deferred(est)
    est._colview = ColumnView(batch, newest)

    def hand_over() -> None:  # the deferred steps run, every row so far out, in order
        d.run(est.filter)
        done = iter(d.done)
        ready = [next(done) if r is None else r for r in rows]
        rows.clear()
        d.done.clear()
        if emit is None:
            out.extend(ready)
        elif ready:
            emit(ready)

    try:
        _feed_columns(est, d, batch, streams, healths, secs_a, secs, newest, built, rows, hand_over)
        hand_over()
    finally:
        est._deferred = None
        est._colview = None
    kinds, index = batch.kinds, batch.index
    last = np.flatnonzero(kinds < K_VFR)
    if last.size:  # the receive time of the newest stream sample
        p = int(last[-1])
        al.last_recv_s = float(cols[int(kinds[p])].recv_s[int(index[p])])
    return out


def _feed_columns(
    est: Estimator, d: Deferred, batch: ColumnBatch, streams: list[Stream],
    healths: list[StreamHealth | None], secs_a: list[NDArray[np.float64]], secs: list[list[float]],
    newest: list[int], built: list[int], rows: list[EstimateRow | None], hand_over: Callable[[], None],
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
    al = est.align
    cols = batch.cols
    period = est.period_s
    kinds, index = batch.kinds, batch.index
    if not kinds.size:
        return
    pos = [np.flatnonzero(kinds == k) for k in range(K_EXTRA + 1)]  # each kind's records, in order
    t_all = np.full(kinds.size, -np.inf)
    for k in range(K_VFR):
        t_all[pos[k]] = secs_a[k][index[pos[k]]]
    k_all = np.floor(t_all / period + 1e-9)
    before = np.empty_like(k_all)  # the largest step index of the stream records before each
    before[0] = -np.inf if est._next_k is None else est._next_k - 1
    np.maximum.accumulate(k_all[:-1], out=before[1:])
    np.maximum(before[1:], before[0], out=before[1:])
    trig = np.flatnonzero(k_all > before)
    events = np.union1d(trig, pos[K_EXTRA])
    is_trig = np.isin(events, trig).tolist()
    # newest sample of each kind before each event (-1: none in this batch)
    upto = [(np.searchsorted(pos[k], events) - 1).tolist() for k in range(K_VFR + 1)]
    att_stream = streams[K_ATTITUDE]
    if al.t_origin_s is None:
        first = np.flatnonzero(kinds < K_VFR)
        if first.size:
            al.t_origin_s = float(t_all[first[0]])
    emas = [_period_emas(secs[k], streams[k].last_t, streams[k].dt_ema) for k in range(K_VFR)]
    vfr_air = cols[K_VFR].vals[:, 0].tolist() if cols[K_VFR].vals.size else []
    # each VFR_HUD's time: the newest attitude sample's at its arrival (it has no time field)
    att_at_vfr = (np.searchsorted(pos[K_ATTITUDE], pos[K_VFR]) - 1).tolist()
    t_att, att_t0 = secs[K_ATTITUDE], att_stream.last_t
    vfr_seen = -1
    t_event = t_all[events].tolist()  # (the time of each trigger)
    extra_of = index[events].tolist()  # (the index in batch.extra of each other event)
    extra = batch.extra
    step, flush_to, feed = d.step, est._flush_to, est.feed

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
                if s.sample is None and k < K_RATES:  # (the gate's "no data yet" test reads it)
                    s.sample = batch.sample(k, j)
                    built[k] = j
        j = upto[K_VFR][e]
        if j > vfr_seen:
            vfr_seen = j
            a = vfr_air[j]
            al.airspeed = a if math.isfinite(a) else None
            i = att_at_vfr[j]
            al.airspeed_boot_s = t_att[i] if i >= 0 else att_t0

    for e in range(events.size):
        advance(e)
        if is_trig[e]:  # (_measure reads the newest samples from the columns: ColumnView)
            rows.extend(flush_to(t_event[e], step))
            if d.n >= _DEFER_STEPS:
                hand_over()
        else:
            rows.extend(feed(extra[extra_of[e]]))  # (no stream record: never steps, _columns_ok)
    upto = [[pos[k].size - 1] for k in range(K_VFR + 1)]  # the end: every record taken
    advance(0)
    est.counters.records += int(np.count_nonzero(kinds <= K_VFR))
    for k in range(4):
        if newest[k] != built[k] and newest[k] >= 0:
            streams[k].sample = batch.sample(k, newest[k])


def _columns_ok(est: Estimator, batch: ColumnBatch) -> bool:
    """The checks of feed_columns (see there); and that no record fed one by one (``extra``)
    is a stream or VFR_HUD record (_feed_columns steps only at stream records)."""
    if any(isinstance(it.record, _COLUMN_TYPES) for it in batch.extra):
        return False
    al = est.align
    if al.clock_suspect is not None:  # (a sample held off its clock: record by record)
        return False
    max_gap_s = est.cfg.max_gap_s
    max_gap_us = max_gap_s * 1e6
    cols = batch.cols
    for kind, key in ((K_ATTITUDE, "attitude"), (K_POSITION, "position"), (K_ACTUATORS, "actuators"),
                      (K_RATES, "rates")):  # fmt: skip
        t = cols[kind].t_us
        if not t.size:
            continue
        last = al.streams[key].last_t
        if last is not None and int(t[0]) * 1e-6 <= last:
            return False
        if t.size > 1 and bool((np.diff(t) <= 0).any()):
            return False
        # a jump ahead of more than max_gap_s: the per-record path's one-clock check (alignment.off_clock)
        if (last is not None and int(t[0]) * 1e-6 - last > max_gap_s) or (
                t.size > 1 and bool((np.diff(t) > max_gap_us).any())):  # fmt: skip
            return False
    act = cols[K_ACTUATORS]
    if act.t_us.size:
        ports = set(act.port.tolist())
        if len(ports) != 1:
            return False
        act_key = ("SERVO_OUTPUT_RAW", next(iter(ports)))
        if al.act_key is None:
            if not any(math.isfinite(v) and v != 0.0 for v in act.vals[0].tolist()):
                return False
        elif act_key != al.act_key:
            return False
    return not _jump_possible(est, cols[K_POSITION], "position") and not _jump_possible(
        est, cols[K_ATTITUDE], "attitude")


def _jump_possible(est: Estimator, c: StreamColumns, key: str) -> bool:
    """Whether ValidityGate.check_jump could note an EKF reset between consecutive samples of c
    (and the stream's newest sample before them): its tests on arrays, limits less 1 %."""
    if not c.t_us.size:
        return False
    cfg = est.cfg
    t = c.t_us * 1e-6
    v = list(c.vals.T)
    stream = est.align.streams[key]
    prev = stream.sample
    if prev is not None:
        last_t = stream.last_t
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
    near = dt <= cfg.jump_check_max_dt_s
    if key == "position":
        x, y, z, vx, vy, vz = v
        ex = x[:-1] + 0.5 * (vx[:-1] + vx[1:]) * dt - x[1:]
        ey = y[:-1] + 0.5 * (vy[:-1] + vy[1:]) * dt - y[1:]
        ez = z[:-1] + 0.5 * (vz[:-1] + vz[1:]) * dt - z[1:]
        err = np.sqrt(ex * ex + ey * ey + ez * ez)
        return bool((near & ~(err <= 0.99 * cfg.position_jump_m)).any())
    roll, pitch, yaw, _, q, r = v
    c_ = np.cos(pitch)
    term = (q * np.sin(roll) + r * np.cos(roll)) / np.where(np.abs(c_) < 0.1, 1.0, c_)
    checked = near & (np.abs(c_[:-1]) >= 0.1) & (np.abs(c_[1:]) >= 0.1)
    psidot = 0.5 * (term[:-1] + term[1:])
    d = yaw[1:] - yaw[:-1] - psidot * dt
    err = np.abs((d + math.pi) % (2.0 * math.pi) - math.pi)
    return bool((checked & ~(err <= 0.99 * cfg.yaw_jump_rad)).any())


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
