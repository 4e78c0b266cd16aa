"""Columnar decoding of tlog records: the replay's fast path, for the clean stretches of a log.

A tlog replay is decode-bound in Python: building one record object per frame costs more than
the frame's whole share of the filter. :func:`decode_columns` takes the longest run of *clean*
records from a position of the tlog reader's buffer (at most ``max_frames``) and returns them
as columns (:class:`ColumnBatch`), never building a per-frame object:

1. framing: each record's 8-byte big-endian receive time and frame (MAVLink2 without
   incompatibility flags, or MAVLink1), of a message id of the dialect, whole in the buffer;
2. per (start marker, message id, length), all at once (:mod:`onboard.fastpath.vectorized`):
   the CRC (with the message's CRC_EXTRA), the payload unpacked (zero-padded when trimmed),
   and the accept rules, in their vectorised form (``ok`` of :data:`onboard.mavlink.limits.RULES`,
   next to the scalar form the per-record converters run: one table, the same limits; NaN
   fails every comparison);
3. the run ends before the first record that is not clean: a CRC that fails, a value a
   converter would reject, a sequence number that is not the sender's next one (the
   per-record path counts lost / duplicate / reordered frames), a timed message outside
   the hot set, or bytes that do not frame. The caller leaves that record to the
   per-record paths (``Decoder.feed_tlog`` and the tlog reader's general path), which count it.

Everything else is what the per-record path does to the decoder: counters, message counts,
sequence trackers, latest boot times per sender (SERVO_OUTPUT_RAW's uint32 time is unwrapped
against them), receive-time bookkeeping, count-only messages, rate times. Messages outside
the hot set (HEARTBEAT, COMMAND_ACK, ...) are decoded one by one as the general path decodes
them. ``ColumnBatch.records()`` builds the records the per-record path would have returned,
in log order (for an estimator that cannot take the columns): equality in
tests/onboard/test_replay_columns.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from onboard.fastpath.vectorized import crc_many
from onboard.mavlink.conversion import FAST, record_of_frame
from onboard.mavlink.framing import CRC_EXTRA, HEADER_V1, HEADER_V2, MAGIC_V1, MAGIC_V2, MSG_NAMES, TS_LEN
from onboard.mavlink.limits import COLUMNAR_IDS, HIGHRES_ACC_BITS, RULES, WRAP32_US, OkMany
from onboard.mavlink.verification import SeqTracker
from onboard.records import ActuatorOutputs, Attitude, BodyRates, PositionNed, Received, Record, VfrHud

if TYPE_CHECKING:
    from onboard.mavlink.decode import Decoder

ColumnRecord = Attitude | PositionNed | ActuatorOutputs | BodyRates | VfrHud  # a column's records
# Kinds of a ColumnBatch's records (``kinds``): the four streams, VFR_HUD, others (``extra``).
K_ATTITUDE, K_POSITION, K_ACTUATORS, K_RATES, K_VFR, K_EXTRA = range(6)
COLUMN_FRAMES = 65536  # records framed per call (at most: the reader's buffer ends first)
COLUMN_MIN = 256  # fewer: the per-record path is as fast
_MAX_WINDOW = 1 << 18  # bytes framed at once by _frame


@dataclass(eq=False)
class StreamColumns:
    """One kind's records of a batch, as arrays (their values: the record fields')."""

    t_us: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, np.int64))  # time_boot_us
    # the record's other fields, one column each, as float64 (exact for the float32 and integer
    # payload fields); actuators: the outputs, and their port in `port`
    vals: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 0)))
    port: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, np.int64))
    # receive times (s) and (sysid, compid, seq) rows, as arrays: only a fallback builds records
    recv_s: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    header: NDArray[np.int64] = field(default_factory=lambda: np.empty((0, 3), dtype=np.int64))


@dataclass(eq=False)
class ColumnBatch:
    """Clean tlog records as columns (see the module docstring).

    ``kinds``, ``index``: the kind and the index within its kind of every record, in log
    order; ``cols``: the
    columns of each kind K_ATTITUDE..K_VFR (vals: Attitude roll, pitch, yaw, p, q, r;
    PositionNed x..vz; ActuatorOutputs outputs (tuples), port; BodyRates p, q, r;
    VfrHud airspeed, groundspeed, heading, throttle, alt, climb); ``extra``: the other
    records, built; ``skipped``/``rate_times`` as in :class:`~onboard.records.ReplayBatch`.
    """

    kinds: NDArray[np.int64]
    index: NDArray[np.int64]
    cols: tuple[StreamColumns, ...]
    extra: list[Received]
    skipped: int = 0
    rate_times: dict[str, list[float]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.kinds.size)

    def record(self, kind: int, j: int) -> Received:
        """The Received the per-record path returns for record j of a kind."""
        if kind == K_EXTRA:
            return self.extra[j]
        c = self.cols[kind]
        sysid, compid, seq = c.header[j].tolist()
        return Received(self.sample(kind, j), sysid, compid, seq, float(c.recv_s[j]))

    def sample(self, kind: int, j: int) -> ColumnRecord:
        """The record (without its Received) of record j of a kind other than K_EXTRA."""
        c = self.cols[kind]
        v = c.vals[j].tolist()  # Python floats, as the per-record converters give them
        if kind == K_ATTITUDE:
            rec: ColumnRecord = Attitude(int(c.t_us[j]), *v)
        elif kind == K_POSITION:
            rec = PositionNed(int(c.t_us[j]), *v)
        elif kind == K_ACTUATORS:
            rec = ActuatorOutputs(int(c.t_us[j]), tuple(v), False, int(c.port[j]), "SERVO_OUTPUT_RAW")
        elif kind == K_RATES:
            acc = (v[3], v[4], v[5]) if math.isfinite(v[3] + v[4] + v[5]) else None
            rec = BodyRates(int(c.t_us[j]), v[0], v[1], v[2], "HIGHRES_IMU", acc)
        else:
            rec = VfrHud(v[0], v[1], v[2], v[3], v[4], v[5], None)
        return rec

    def records(self) -> list[Received]:
        """Every record, built, in log order (what the per-record path returns)."""
        return [self.record(k, j) for k, j in zip(self.kinds.tolist(), self.index.tolist(), strict=True)]


# -- the hot messages: their accept rules (the vectorised ones of onboard.mavlink.limits) ----
@dataclass(frozen=True)
class _Hot:
    kind: int  # K_* of its records, or -1: only checked and counted (count-only messages)
    ok: OkMany  # accepted rows, from the picked fields: limits.RULES[msgid].ok


def _hot_table() -> dict[int, _Hot]:
    """The messages with a vectorised rule (limits.COLUMNAR_IDS), with the kind of their column."""
    kind_of = {"ATTITUDE": K_ATTITUDE, "HIGHRES_IMU": K_RATES, "LOCAL_POSITION_NED": K_POSITION,
               "SERVO_OUTPUT_RAW": K_ACTUATORS, "VFR_HUD": K_VFR}  # fmt: skip
    kinds = {msgid: kind_of[MSG_NAMES[msgid]] for msgid in COLUMNAR_IDS if MSG_NAMES[msgid] in kind_of}
    table = {}
    for msgid in sorted(COLUMNAR_IDS):
        ok = RULES[msgid].ok
        assert ok is not None
        table[msgid] = _Hot(kinds.get(msgid, -1), ok)
    return table


_HOT: dict[int, _Hot] | None = None
_KNOWN: NDArray[np.bool_] | None = None  # message ids of the dialect, as a lookup table


def decode_columns(
    dec: Decoder,
    buf: bytearray,
    pos: int,
    last_ts: int | None,
    counts: dict[str, int],
    max_frames: int = COLUMN_FRAMES,
) -> tuple[int, int | None, ColumnBatch | None, int]:
    """The clean records from ``buf[pos]`` on, as columns, with the decoder (and the tlog
    reader's ``counts``) updated as the per-record path updates them. Returns (position of
    the next record, its predecessor's receive time µs, the batch or None when there are
    fewer than COLUMN_MIN clean records here: nothing was taken then, and the position
    before which the caller should not try again: the end of what was framed, so that a
    log with frequent faults costs one framing pass, not one per fault)."""
    global _HOT, _KNOWN
    if _HOT is None:
        _HOT = _hot_table()
    if dec._buf or dec._key is not None:  # (the per-record paths' condition)
        return pos, last_ts, None, pos + 1
    if _KNOWN is None:
        _KNOWN = np.zeros(max(MSG_NAMES) + 1, dtype=bool)
        _KNOWN[list(MSG_NAMES)] = True
    starts, ends, mids = _frame(buf, pos, max_frames, _KNOWN)
    if len(starts) < COLUMN_MIN:
        return pos, last_ts, None, (int(ends[-1]) if ends.size else pos) + 1
    view = np.frombuffer(buf, dtype=np.uint8)
    try:
        plan = _Plan(view, buf, starts, ends, mids, dec, _HOT)
    finally:
        del view  # (the reader resizes buf later: no export may outlive this call)
    if plan.no_target:  # the vehicle is not known yet: the per-record paths find it, then retry
        return pos, last_ts, None, pos + 1
    if plan.n_take < COLUMN_MIN:  # not clean near pos: the per-record paths take what was framed
        return pos, last_ts, None, int(ends[-1]) + 1
    end, ts, batch = plan.commit(dec, counts, last_ts)
    return end, ts, batch, end


def _frame(
    buf: bytearray, pos: int, max_frames: int, known: NDArray[np.bool_]
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.int64]]:
    """Record starts, frame ends and message ids of the whole, unsigned records from pos.

    For the offsets of a window of the buffer whose frame byte is a start marker, at once:
    where the record starting there ends (a MAVLink2 frame without incompatibility flags, or
    a MAVLink1 frame, whole in the buffer); then the chain of records from pos through them
    (_walk), window after window (the first one small: a log with frequent faults costs little)."""
    n = len(buf)
    starts: list[NDArray[np.intp]] = []  # per window
    ends: list[NDArray[np.intp]] = []
    count = 0
    p = pos
    window = COLUMN_MIN * 64
    view = np.frombuffer(buf, dtype=np.uint8)
    try:
        while count < max_frames:
            lo = p + TS_LEN
            m = min(n - lo - 2, window)  # offsets whose frame's first three bytes are in buf
            if m <= 0:
                break
            magic = view[lo : lo + m]
            c = np.flatnonzero((magic == MAGIC_V2) | (magic == MAGIC_V1))  # offsets (from p) of markers
            v2 = magic[c] == MAGIC_V2
            end = lo + c + view[lo + 1 + c] + np.where(v2, HEADER_V2 + 2, HEADER_V1 + 2)  # (intp)
            ok = (~v2 | (view[lo + 2 + c] == 0)) & (end <= n)  # no incompatibility flags; whole
            cand, tgt = c[ok], end[ok] - p  # offsets relative to p (the window's first record)
            path, i, broken = _walk(cand, tgt, m, max_frames - count)
            starts.append(cand[path] + p)
            ends.append(tgt[path] + p)
            count += path.size
            p += i
            if broken or count >= max_frames:
                break
            window = min(window * 4, _MAX_WINDOW)  # (its temporaries: a few arrays of this many ints)
        if not count:
            return np.empty(0, np.intp), np.empty(0, np.intp), np.empty(0, np.int64)
        st, en = np.concatenate(starts), np.concatenate(ends)
        fs = st + TS_LEN
        v2 = view[fs] == MAGIC_V2
        top = n - 1  # (a MAVLink1 frame's bytes 7-9 may lie past the buffer: clamped, not used)
        mid = np.where(
            v2,
            view[np.minimum(fs + 7, top)].astype(np.int64)
            | (view[np.minimum(fs + 8, top)].astype(np.int64) << 8)
            | (view[np.minimum(fs + 9, top)].astype(np.int64) << 16),
            view[fs + 5].astype(np.int64),
        )
    finally:
        del view
    unknown = np.flatnonzero((mid >= known.size) | ~known[np.minimum(mid, known.size - 1)])
    k = int(unknown[0]) if unknown.size else st.size
    return st[:k], en[:k], mid[:k]


def _rows(view: NDArray[np.uint8], starts: NDArray[np.intp], width: int) -> NDArray[np.uint8]:
    """The bytes view[s : s + width] of each start s, as the rows of a new (len(starts), width)
    array: rows of a sliding-window view of the buffer, picked (whole rows copied)."""
    windows = np.lib.stride_tricks.as_strided(view, (view.size - width + 1, width), (1, 1), writeable=False)
    return windows[starts]


def _senders(sender: NDArray[np.int64]) -> list[int]:
    """The distinct values (sysid << 8 | compid, 16 bits) of ``sender``, ascending: np.unique's
    answer by counting (no sort or hash of every row)."""
    return np.flatnonzero(np.bincount(sender, minlength=1)).tolist() if sender.size else []


def _walk(
    cand: NDArray[np.intp], tgt: NDArray[np.intp], m: int, limit: int
) -> tuple[NDArray[np.intp], int, bool]:
    """The chain of records from offset 0: ``cand`` are the offsets (ascending) that hold a
    frame, ``tgt`` the offset of the record after each. Returns the indices into cand of at
    most ``limit`` records, up to the first offset without a frame (broken: True) or past
    the window (>= m), and that next offset.

    The walk is x_{i+1} = tgt(x_i). It is found by pointer doubling instead of one step at a
    time: J_0 is the successor's index in cand (or STOP), J_{k+1} = J_k[J_k]; from the start,
    each level k (top down) inserts J_k of every node found so far after it, which lists
    x_0, x_1, ... x_{2^K - 1} in order; the chain is the part before the first STOP (absorbing)."""
    if not cand.size or cand[0] != 0:
        return np.empty(0, np.intp), 0, True
    n_c = cand.size
    stop = n_c
    at = np.minimum(np.searchsorted(cand, tgt), n_c - 1)
    succ = np.append(np.where((tgt < m) & (cand[at] == tgt), at, stop), stop)
    levels = [succ]
    while (1 << len(levels)) <= min(n_c, limit):
        j = levels[-1]
        levels.append(j[j])
    path = np.zeros(1, dtype=np.intp)
    for j in reversed(levels):
        path = np.stack([path, j[path]], axis=1).ravel()
    n = int(np.count_nonzero(path != stop))
    if n > limit:  # (max_frames reached)
        return path[:limit], int(tgt[path[limit - 1]]), False
    i = int(tgt[path[n - 1]])
    return path[:n], i, i < m and n < limit  # (limit records taken: not broken, as one at a time)


class _Plan:
    """The whole-array work of decode_columns (see the module docstring), then its commit."""

    def __init__(
        self,
        view: NDArray[np.uint8],
        buf: bytearray,
        starts: NDArray[np.intp],
        ends: NDArray[np.intp],
        mids: NDArray[np.int64],
        dec: Decoder,
        hot: dict[int, _Hot],
    ) -> None:
        self.starts, self.ends, self.mids = starts, ends, mids
        n = len(starts)
        fs = starts + TS_LEN
        flen = ends - fs
        self.flen = flen
        v2 = view[fs] == MAGIC_V2
        self.ts = _rows(view, starts, TS_LEN).view(">u8").ravel().astype(np.uint64)
        seq_off = np.where(v2, 4, 2)
        self.seq = view[fs + seq_off].astype(np.int64)
        self.sysid = view[fs + seq_off + 1].astype(np.int64)
        self.compid = view[fs + seq_off + 2].astype(np.int64)
        n_take = n
        self.fields: dict[
            int, tuple[NDArray[np.intp], list[NDArray[Any]]]
        ] = {}  # msgid: (rows, picked fields)
        self.rare: list[tuple[int, Record | None]] = []  # (row, record) of messages outside FAST
        key = (mids << 10 | flen) * 2 + v2
        order = np.argsort(key, kind="stable")
        bounds = np.flatnonzero(np.diff(key[order])) + 1
        for idx in np.split(order, bounds):
            i0 = int(idx[0])
            length = int(flen[i0])
            msgid = int(mids[i0])
            f0 = fs[idx]
            # the CRC span (after the marker, before the CRC)
            body = _rows(view, f0 + 1, length - 3)
            stored = view[f0 + length - 2].astype(np.uint32) | (view[f0 + length - 1].astype(np.uint32) << 8)
            bad = np.flatnonzero(crc_many(body, CRC_EXTRA[msgid]) != stored)
            if bad.size:
                n_take = min(n_take, int(idx[bad[0]]))
            fast = FAST.get(msgid)
            if fast is None:  # HEARTBEAT, COMMAND_ACK, ...: one by one, as the general path
                for i in idx.tolist():
                    rec = record_of_frame(bytes(buf[int(starts[i]) + TS_LEN : int(ends[i])]))
                    if rec is None or getattr(rec, "time_boot_us", None) is not None:
                        n_take = min(n_take, i)  # rejected, or timed (boot-time bookkeeping): per record
                    self.rare.append((i, rec))
                continue
            if fast.convert is None:
                continue  # verified and counted only
            h = hot.get(msgid)
            if h is None or fast.dtype is None or (h.kind < 0 and msgid not in dec.count_only):
                # (every converted fast message is hot; a checked-only one that is to be built
                # has no column: the batch ends before it, the per-record paths build it)
                n_take = min(n_take, i0)
                continue
            head = HEADER_V2 if v2[i0] else HEADER_V1
            plen = length - head - 2
            size = fast.size
            payload = body[:, head - 1 : head - 1 + min(plen, size)]
            if plen < size:  # a trimmed MAVLink2 payload / MAVLink1 without extensions: zero-padded
                payload = np.concatenate(
                    [payload, np.zeros((payload.shape[0], size - plen), np.uint8)], axis=1
                )
            arr = np.ascontiguousarray(payload).view(fast.dtype).ravel()
            picked = [arr[f"f{k}"] for k in fast.pick_index]
            bad = np.flatnonzero(~h.ok(picked))
            if bad.size:
                n_take = min(n_take, int(idx[bad[0]]))
            prior = self.fields.get(msgid)  # (another length of the same message: appended)
            if prior is None:
                self.fields[msgid] = (idx, picked)
            else:
                self.fields[msgid] = (
                    np.concatenate([prior[0], idx]),
                    [np.concatenate([a, b]) for a, b in zip(prior[1], picked, strict=True)],
                )
        # sequence numbers: each sender's next one, continuing its tracker
        sender = self.sysid << 8 | self.compid
        for s in _senders(sender):
            rows = np.flatnonzero(sender == s)
            seqs = self.seq[rows]
            jumps = np.flatnonzero((seqs[1:] - seqs[:-1]) % 256 != 1)
            if jumps.size:
                n_take = min(n_take, int(rows[jumps[0] + 1]))
            tracker = dec._seq.get((s >> 8, s & 0xFF))
            if tracker is not None and not (
                int(seqs[0]) == (tracker.last + 1) & 0xFF and not tracker.missing and not tracker.streak
                and tracker.pending < 0
            ):
                n_take = min(n_take, int(rows[0]))
        # one vehicle (decode.Decoder.source): only the locked target's frames go as columns
        src = dec.source
        if src is not None and src.target is None and n_take > 0:
            # no sender yet: the first record's, as the per-record path takes it (SourceFilter.stream)
            lay = FAST.get(int(mids[0]))
            if mids[0] != 0 and lay is not None and lay.convert is not None:
                src.stream((int(self.sysid[0]), int(self.compid[0])))
        self.no_target = src is not None and src.target is None
        if self.no_target:
            n_take = 0  # (a HEARTBEAT, a message outside FAST or another system first: record by record)
        elif src is not None and src.target is not None:
            foreign = np.flatnonzero(sender != (src.target[0] << 8 | src.target[1]))
            if foreign.size:
                n_take = min(n_take, int(foreign[0]))
            if not src.locked:  # (a provisional target: a HEARTBEAT may lock it, record by record)
                hb = np.flatnonzero(mids == 0)
                if hb.size:
                    n_take = min(n_take, int(hb[0]))
        self.n_take = n_take
        self.dec_last_boot = dict(dec._last_boot_us)

    def commit(
        self, dec: Decoder, counts: dict[str, int], last_ts: int | None
    ) -> tuple[int, int, ColumnBatch]:
        """Take the first n_take records into the decoder and a batch."""
        n = self.n_take
        ts = self.ts[:n]
        recv = ts.astype(np.float64) * 1e-6  # ts * 1e-6, as the per-record path
        c = dec._counters
        c["bytes_in"] += int(self.flen[:n].sum())
        c["frames_ok"] += n
        counts["tlog_records"] += n
        last = int(ts[-1])
        back = int(np.count_nonzero(ts[1:] < ts[:-1]))  # each time against its predecessor's
        counts["tlog_time_backwards"] += back + int(last_ts is not None and int(ts[0]) < last_ts)
        names = MSG_NAMES
        mids = self.mids[:n]
        uniq, cnt = np.unique(mids, return_counts=True)
        msg_counts = dec._msg_counts
        for msgid, k in zip(uniq.tolist(), cnt.tolist(), strict=True):
            name = names[msgid]
            msg_counts[name] = msg_counts.get(name, 0) + k
            fast = FAST.get(msgid)
            if fast is not None and fast.convert is None:
                c["unsupported_type"] += k
        # sequence trackers: the last number of each sender (a new sender: a tracker at its first)
        sender = (self.sysid[:n] << 8) | self.compid[:n]
        for s in _senders(sender):
            rows = np.flatnonzero(sender == s)
            k = (s >> 8, s & 0xFF)
            if k not in dec._seq:
                dec._seq[k] = SeqTracker(int(self.seq[rows[0]]))
            dec._seq[k].last = int(self.seq[rows[-1]])
        # receive-time bookkeeping: as after feed_tlog took these frames
        dec._buf_start += int(self.flen[:n].sum())
        dec._chunks.clear()
        dec._chunks.append((dec._buf_start - int(self.flen[n - 1]), float(recv[n - 1])))
        batch = self._batch(dec, n, recv, sender)
        return int(self.ends[n - 1]), last, batch

    def _batch(
        self, dec: Decoder, n: int, recv_np: NDArray[np.float64], sender: NDArray[np.int64]
    ) -> ColumnBatch:
        count_only = dec.count_only
        times: dict[str, list[float]] = {}
        cols = tuple(StreamColumns() for _ in range(K_VFR + 1))
        kind_of = np.full(n, -1, dtype=np.int64)  # K_* of each row, -1 none
        index_of = np.zeros(n, dtype=np.int64)
        skipped = 0
        # boot times per sender, for SERVO_OUTPUT_RAW's unwrap: the timed rows (boot µs), in log order
        boot_rows: list[NDArray[np.intp]] = []
        boot_us: list[NDArray[np.int64]] = []
        wrap = WRAP32_US
        for msgid, (rows, picked) in self.fields.items():
            boot_many = RULES[msgid].boot_many
            if boot_many is not None:  # (a timed message: what its check returns, per row)
                keep = rows < n
                boot_rows.append(rows[keep])
                boot_us.append(boot_many([a[keep] for a in picked]))
        all_rows = np.concatenate(boot_rows) if boot_rows else np.empty(0, np.intp)
        all_boot = np.concatenate(boot_us) if boot_us else np.empty(0, np.int64)
        srt = np.argsort(all_rows, kind="stable")
        all_rows, all_boot = all_rows[srt], all_boot[srt]
        for msgid, (rows, picked) in self.fields.items():
            keep = rows < n
            rows = rows[keep]
            if not rows.size:
                continue
            srt = np.argsort(rows, kind="stable")
            rows = rows[srt]
            picked = [a[keep][srt] for a in picked]
            fast = FAST[msgid]
            name = fast.name
            times[name] = recv_np[rows].tolist()
            assert _HOT is not None  # (built by decode_columns)
            hot = _HOT[msgid]
            if msgid in count_only:
                skipped += rows.size
                continue
            kind = hot.kind
            col = cols[kind]
            kind_of[rows] = kind
            index_of[rows] = np.arange(rows.size)
            col.recv_s = recv_np[rows]
            col.header = np.stack([self.sysid[rows], self.compid[rows], self.seq[rows]], axis=1)
            if kind == K_ATTITUDE or kind == K_POSITION:
                col.t_us = picked[0].astype(np.int64) * 1000
                col.vals = np.stack([a.astype(np.float64) for a in picked[1:]], axis=1)
            elif kind == K_RATES:  # p, q, r, then the specific force (NaN: not flagged updated)
                col.t_us = picked[0].astype(np.int64)
                acc_ok = (picked[4].astype(np.int64) & HIGHRES_ACC_BITS) == HIGHRES_ACC_BITS
                acc = [np.where(acc_ok, a.astype(np.float64), np.nan) for a in picked[5:8]]
                col.vals = np.stack([a.astype(np.float64) for a in picked[1:4]] + acc, axis=1)
            elif kind == K_ACTUATORS:
                t = picked[0].astype(np.int64)
                ref = _latest_boot(
                    rows,
                    sender[rows],
                    all_rows,
                    all_boot,
                    sender[all_rows] if all_rows.size else np.empty(0, np.int64),
                    self.dec_last_boot,
                )
                k = np.where(ref >= 0, np.rint((ref - t) / wrap), 0).astype(np.int64)
                col.t_us = t + np.maximum(k, 0) * wrap
                outputs = np.stack([a.astype(np.float64) for a in picked[2:]], axis=1)
                col.vals = outputs
                col.port = picked[1].astype(np.int64)
            else:  # K_VFR
                col.vals = np.stack([a.astype(np.float64) for a in picked], axis=1)
        extra: list[Received] = []
        for i, rec in sorted(self.rare, key=lambda r: r[0]):
            if i >= n:
                continue
            name = MSG_NAMES[int(self.mids[i])]
            times.setdefault(name, []).append(float(recv_np[i]))
            if int(self.mids[i]) in count_only:
                skipped += 1
                continue
            assert rec is not None  # (a rejected one ends the batch before it: n_take)
            kind_of[i] = K_EXTRA
            index_of[i] = len(extra)
            extra.append(
                Received(rec, int(self.sysid[i]), int(self.compid[i]), int(self.seq[i]), float(recv_np[i]))
            )
        # last boot time per sender (what the per-record path leaves): the last timed row of each
        for s in _senders(sender):
            sel = np.flatnonzero(sender[all_rows] == s) if all_rows.size else np.empty(0, np.intp)
            if sel.size:
                dec._last_boot_us[(s >> 8, s & 0xFF)] = int(all_boot[sel[-1]])
        sel = np.flatnonzero(kind_of >= 0)
        return ColumnBatch(kind_of[sel], index_of[sel], cols, extra, skipped, times)


def _latest_boot(
    rows: NDArray[np.intp],
    senders: NDArray[np.int64],
    boot_rows: NDArray[np.intp],
    boot_us: NDArray[np.int64],
    boot_senders: NDArray[np.int64],
    before: dict[tuple[int, int], int],
) -> NDArray[np.int64]:
    """For each row, the latest boot time (µs) of a timed row of the same sender before it,
    else the sender's boot time from before the batch; -1 when there is none."""
    out = np.full(rows.shape, -1, dtype=np.int64)
    for s in _senders(senders):
        mine = senders == s
        sel = boot_senders == s
        br, bu = boot_rows[sel], boot_us[sel]
        j = np.searchsorted(br, rows[mine]) - 1
        prior = before.get((s >> 8, s & 0xFF), -1)
        out[mine] = np.where(j >= 0, bu[np.maximum(j, 0)] if bu.size else prior, prior)
    return out
