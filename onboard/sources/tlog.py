"""Replay of MAVLink telemetry logs (``.tlog``, as written by MAVProxy, QGroundControl,
Mission Planner and pymavlink).

A tlog is a sequence of records ``[8-byte big-endian receive time, µs since the Unix
epoch][one MAVLink frame]``. This reader splits the records (it needs only the start
marker and length byte of each frame) and feeds each frame, with its receive time, to the
same sans-I/O :class:`~onboard.mavlink.decode.Decoder` the live link uses, so both paths
give the same records. The file is read in chunks; nothing is loaded whole.

When the record structure breaks (a corrupted length byte, bytes missing), the reader
searches for the next position that looks like a record (a start marker after a
timestamp within a day of the last good one, and a frame whose CRC verifies) and counts
the bytes it skipped; the skipped bytes are still fed to the decoder (stamped with the
last good receive time), which counts them by kind and recovers any whole frame in them.
A truncated last record is counted, not fatal.
"""

from __future__ import annotations

import binascii
import os
from collections.abc import Collection, Iterator
from pathlib import Path

from onboard.errors import LogError
from onboard.fastpath.columns import ColumnBatch, decode_columns
from onboard.mavlink.decode import Decoder
from onboard.mavlink.framing import (
    CRC_EXTRA_REV,
    MAGIC_RE,
    MAGIC_V1,
    MAGIC_V2,
    MSG_NAMES,
    REV8,
    TS,
    TS_LEN,
    frame_crc_ok,
    frame_length,
)
from onboard.mavlink.verification import SourceFilter
from onboard.records import Received, ReplayBatch

_TS_LEN = TS_LEN  # the receive time: big-endian uint64, µs since the Unix epoch (framing.TS)
_TS = TS
_MAX_TS_STEP_US = 86_400 * 1_000_000  # resync: a record within a day of the last good one
_CHUNK = 1 << 20
_MAGIC_RE = MAGIC_RE
_ITER_BATCH = 64  # records per batch behind the record-by-record iterator
_COLUMNS_CHUNKS = 2  # a columnar replay reads this many chunks at a time
_COLUMNS_BACK_OFF = 16 * 1024  # bytes: the first back-off after a columnar miss (doubles)

TLOG_COUNTER_KEYS: tuple[str, ...] = (
    "tlog_records",
    "tlog_resync",
    "tlog_skipped_bytes",
    "tlog_truncated_tail",
    "tlog_time_backwards",
)


class TlogReader:
    """Iterable over the records of one tlog. ``counters`` holds the decoder's counters
    (see :mod:`onboard.mavlink.decode`) plus ``tlog_*`` ones; ``msg_counts`` the verified
    frames by message name. Both are complete once iteration has finished."""

    def __init__(
        self, path: str | os.PathLike[str], *, chunk_size: int = _CHUNK,
        target: tuple[int | None, int | None] | None = (None, None),
        signing_key: bytes | None = None,
    ) -> None:  # fmt: skip
        """``target``: (sysid, compid) of the vehicle to read, None for "find it" (the first
        fixed-wing autopilot: verification.SourceFilter); ``target=None``: every sender's
        records (no filter). ``signing_key``: only frames signed with it are read."""
        self.path = Path(path)
        self._chunk_size = max(int(chunk_size), 64)
        _check_file(self.path)
        self._target = target
        self._signing_key = signing_key
        self._decoder = self._new_decoder()
        self._tlog = dict.fromkeys(TLOG_COUNTER_KEYS, 0)
        if not self._has_a_frame():
            raise LogError(f"{self.path}: not a MAVLink telemetry log (no valid MAVLink frame in it)")

    def _new_decoder(self) -> Decoder:
        t = self._target
        source = None if t is None else SourceFilter(*t)
        key = self._signing_key
        return Decoder(source=source, signing_key=key, accept_unsigned=key is None)

    @property
    def counters(self) -> dict[str, int]:
        return {**self._decoder.counters, **self._tlog}

    @property
    def senders(self) -> dict[str, object]:
        """The vehicle read and the frames and records of every other sender (Decoder.senders)."""
        return self._decoder.senders

    @property
    def msg_counts(self) -> dict[str, int]:
        return self._decoder.msg_counts

    def __iter__(self) -> Iterator[Received]:
        self._decoder = self._new_decoder()
        self._tlog = dict.fromkeys(TLOG_COUNTER_KEYS, 0)
        for batch in self._batches(self._decoder, self._tlog, _ITER_BATCH):
            assert isinstance(batch, list)
            yield from batch

    def replay_batches(
        self, batch_size: int, count_only: Collection[str] = (), columns: bool = False
    ) -> Iterator[ReplayBatch | ColumnBatch]:
        """The records in batches of about ``batch_size``, for a replay that meters rates.

        The records of the messages named in ``count_only`` are decoded and checked as usual
        (and counted in ``counters``/``msg_counts``) but not built: a batch only counts them
        (``skipped``). Each batch also carries the rate-meter time of each of its records,
        skipped or not (:class:`~onboard.records.ReplayBatch`). Iterating the batches' items
        gives what iterating the reader gives, less the skipped records. With ``columns``, the
        clean stretches of the log come as :class:`~onboard.fastpath.columns.ColumnBatch`
        instead (``records()`` gives their items), each with its own skipped count and rate times.
        """
        self._decoder = decoder = self._new_decoder()
        self._tlog = dict.fromkeys(TLOG_COUNTER_KEYS, 0)
        names = {n: i for i, n in MSG_NAMES.items()}
        decoder.count_only = frozenset(names[k] for k in count_only if k in names)
        decoder.rate_times = {}
        for items in self._batches(decoder, self._tlog, max(1, int(batch_size)), columns=columns):
            if isinstance(items, ColumnBatch):  # (its own skipped count and rate times)
                decoder.skipped_records = 0
                yield items
                continue
            batch = ReplayBatch(items, decoder.skipped_records, decoder.rate_times)
            decoder.skipped_records = 0
            decoder.rate_times = {}
            yield batch
        if decoder.skipped_records or decoder.rate_times:  # (none left: every batch takes them)
            yield ReplayBatch([], decoder.skipped_records, decoder.rate_times)

    def _has_a_frame(self) -> bool:
        scratch = Decoder()
        for _ in self._batches(scratch, dict.fromkeys(TLOG_COUNTER_KEYS, 0), 1, stop_early=True):
            return True
        return scratch.counters["frames_ok"] > 0

    def _batches(
        self, decoder: Decoder, counts: dict[str, int], batch_size: int, stop_early: bool = False,
        columns: bool = False,
    ) -> Iterator[list[Received] | ColumnBatch]:
        """The records, in lists of at least ``batch_size`` (the last one may be shorter); with
        ``stop_early``, stop at the first verified frame (its records are yielded); with
        ``columns``, the clean stretches as ColumnBatch (same records, in log order)."""
        buf = bytearray()
        pos = 0
        skipped = 0  # bytes skipped since the last good record
        last_ts: int | None = None
        out: list[Received] = []
        base = 0  # file offset of buf[0]
        retry_columns = 0  # file offset before which decode_columns finds no clean stretch
        back_off = _COLUMNS_BACK_OFF
        crc_hqx = binascii.crc_hqx
        unpack_ts = _TS.unpack_from
        extras = CRC_EXTRA_REV
        try:
            f = self.path.open("rb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {exc.strerror}") from None
        with f:
            eof = False
            while not eof:
                # (columns: bigger reads, the whole-array work per batch is amortized over more records)
                chunk = f.read(self._chunk_size * (_COLUMNS_CHUNKS if columns else 1))
                eof = not chunk
                buf += chunk
                n = len(buf)
                # Every byte bit-reversed, once per chunk, for the CRC of the frames read in
                # place (as frame_crc_ok does per frame; see onboard.mavlink.framing): from where the
                # per-record paths first need it (a columnar replay takes most of a chunk before).
                rev: bytearray | None = None
                revm = memoryview(b"")
                while True:
                    if not skipped and not stop_early:  # the common case, many records at once
                        if columns and pos + base >= retry_columns:  # clean stretches as columns
                            pos, last_ts, cb, retry = decode_columns(decoder, buf, pos, last_ts, counts)
                            # a file offset (buf moves); after a miss, back off exponentially: a log
                            # with frequent faults is read record by record at little extra cost
                            back_off = _COLUMNS_BACK_OFF if cb is not None else back_off * 2
                            retry_columns = retry + base + (0 if cb is not None else back_off)
                            if cb is not None:
                                if out or decoder.rate_times or decoder.skipped_records:
                                    yield out  # (the records before it, and their rate times)
                                    out = []
                                yield cb
                                continue
                        if rev is None:
                            rev, revm = _reversed_from(buf, pos)
                        pos, last_ts = decoder.feed_tlog(buf, rev, pos, last_ts, counts, out, batch_size)
                        if len(out) >= batch_size:
                            yield out
                            out = []
                            continue
                    # The common case inline (one record), as _next_record finds it: a whole record at pos
                    # whose frame's CRC verifies (or whose message id is unknown), i.e. what
                    # frame_length and frame_crc_ok say, computed in place.
                    if rev is None:
                        rev, revm = _reversed_from(buf, pos)
                    fs = pos + _TS_LEN
                    end = 0
                    crc: bool | None = False
                    if not skipped and fs + 3 <= n:
                        magic = buf[fs]
                        if magic == MAGIC_V2:
                            incompat = buf[fs + 2]
                            if not incompat & ~1:
                                end = fs + buf[fs + 1] + 12
                                crc_end = end - 2
                                if incompat & 1:
                                    end += 13
                                if end <= n:
                                    extra = extras.get(buf[fs + 7] | (buf[fs + 8] << 8) | (buf[fs + 9] << 16))
                                    crc = None if extra is None else (
                                        crc_hqx(extra, crc_hqx(revm[fs + 1 : crc_end], 0xFFFF))
                                        == (rev[crc_end] << 8) | rev[crc_end + 1])  # fmt: skip
                        elif magic == MAGIC_V1:
                            end = fs + buf[fs + 1] + 8
                            if end <= n:
                                crc_end = end - 2
                                extra = extras.get(buf[fs + 5])
                                crc = None if extra is None else (
                                    crc_hqx(extra, crc_hqx(revm[fs + 1 : crc_end], 0xFFFF))
                                    == (rev[crc_end] << 8) | rev[crc_end + 1])  # fmt: skip
                    if crc is not False:
                        counts["tlog_records"] += 1
                        ts = unpack_ts(buf, pos)[0]  # int.from_bytes(buf[pos:fs], "big")
                        if last_ts is not None and ts < last_ts:
                            counts["tlog_time_backwards"] += 1
                        last_ts = ts
                        pos = end
                        if crc:
                            decoder.feed_frame_at(buf, fs, end, ts * 1e-6, out)
                        else:
                            out.extend(decoder.feed_frame(buf[fs:end], ts * 1e-6, False))
                        if stop_early and decoder.counters["frames_ok"] > 0:
                            if out:
                                yield out
                            return
                        if len(out) >= batch_size:
                            yield out
                            out = []
                        continue
                    step = _next_record(buf, pos, last_ts, eof, skipped > 0)
                    if isinstance(step, int):
                        out.extend(decoder.feed(buf[pos:step], _seconds(last_ts)))
                        skipped += step - pos
                        pos = step
                        break
                    start, flen, ts, crc_ok = step
                    if start > pos or skipped:
                        # The bytes between records go to the decoder too, which counts
                        # (or recovers) what is in them.
                        out.extend(decoder.feed(buf[pos:start], _seconds(last_ts)))
                        skipped += start - pos
                        counts["tlog_resync"] += 1
                        counts["tlog_skipped_bytes"] += skipped
                        skipped = 0
                    counts["tlog_records"] += 1
                    if last_ts is not None and ts < last_ts:
                        counts["tlog_time_backwards"] += 1
                    last_ts = ts
                    pos = start + _TS_LEN + flen
                    out.extend(decoder.feed_frame(buf[start + _TS_LEN : pos], ts * 1e-6, crc_ok))
                    if stop_early and decoder.counters["frames_ok"] > 0:
                        if out:
                            yield out
                        return
                    if len(out) >= batch_size:
                        yield out
                        out = []
                del revm, rev
                if pos:
                    del buf[:pos]
                    base += pos
                    pos = 0
            if buf:
                counts["tlog_truncated_tail"] += 1
                out.extend(decoder.feed(buf, _seconds(last_ts)))
            counts["tlog_skipped_bytes"] += skipped + len(buf)
            out.extend(decoder.close())
            if out:
                yield out


def _reversed_from(buf: bytearray, pos: int) -> tuple[bytearray, memoryview]:
    """buf with every byte from pos on bit-reversed (zeros before pos, never read), and a view."""
    rev = bytearray(pos)
    rev += buf[pos:].translate(REV8)
    return rev, memoryview(rev)


def read_tlog(path: str | os.PathLike[str]) -> TlogReader:
    """Open a tlog for replay. Raises :class:`~onboard.errors.LogError` (one line) for a
    missing, unreadable or empty file, or one with no valid MAVLink frame in it."""
    return TlogReader(path)


def _seconds(ts_us: int | None) -> float | None:
    return None if ts_us is None else ts_us * 1e-6


def _check_file(path: Path) -> None:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a telemetry log")
    if size == 0:
        raise LogError(f"{path}: empty file")


def _plausible(buf: bytearray, p: int, last_ts: int | None) -> bool:
    """A record may start at ``p``: a start marker after the timestamp, and a timestamp
    within a day of the last good one (any timestamp when there is none yet)."""
    if buf[p + _TS_LEN] not in (MAGIC_V1, MAGIC_V2):
        return False
    if last_ts is None:
        return True
    ts = int.from_bytes(buf[p : p + _TS_LEN], "big")
    return abs(ts - last_ts) <= _MAX_TS_STEP_US


def _next_record(
    buf: bytearray, pos: int, last_ts: int | None, eof: bool, resync: bool
) -> tuple[int, int, int, bool] | int:
    """Find the next complete record at or after ``pos``. The timestamp is checked
    against ``last_ts`` except at ``pos`` itself when not ``resync`` (the structure is
    trusted while it holds).

    Returns (record start, frame length, timestamp µs, CRC verified -- False when the
    message id is unknown so the CRC cannot be checked), or, when more data is needed (or
    at ``eof`` nothing complete is left), the position to resume from: the bytes before it
    cannot start a record.
    """
    n = len(buf)
    p = pos
    while p + _TS_LEN + 3 <= n:
        if _plausible(buf, p, last_ts if (resync or p != pos) else None):
            flen = frame_length(buf, p + _TS_LEN)
            if flen is not None and flen > 0:
                end = p + _TS_LEN + flen
                if end <= n:
                    crc = frame_crc_ok(buf[p + _TS_LEN : end])
                    if crc is not False:
                        return p, flen, int.from_bytes(buf[p : p + _TS_LEN], "big"), crc is True
                elif not eof:
                    return p
        match = _MAGIC_RE.search(buf, p + _TS_LEN + 1)
        if match is None:
            return max(pos, n - _TS_LEN - 2)
        p = match.start() - _TS_LEN
    return max(pos, p if p < n else n)
