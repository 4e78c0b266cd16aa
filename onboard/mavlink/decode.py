"""Sans-I/O MAVLink decoder: bytes in, typed records out (in the manner of h11).

The I/O side (UDP/TCP/serial protocol, tlog reader) only calls :meth:`Decoder.feed` with
the bytes it got and the time it got them; nothing here reads or writes anything.

The decoder is the bookkeeping of one link; the concepts it puts together are modules of
their own: :mod:`~onboard.mavlink.framing` (frame markers, lengths, header, X.25 CRC, tlog
record framing), :mod:`~onboard.mavlink.verification` (signing, per-sender sequence
numbers), :mod:`~onboard.mavlink.limits` (the one table of accept rules and plausibility
limits, with the counter of each reject) and :mod:`~onboard.mavlink.conversion` (payload ->
record, from the dialect's payload layouts: ``ardupilotmega`` v2, which includes ``common``,
so PX4 and ArduPilot streams both parse). pymavlink's own ``parse_char``/``parse_buffer``
(``robust_parsing=True``) was checked and not used for framing, because:

* after a candidate frame fails (bad CRC, bad length) it drops the whole candidate length,
  so a junk 0xFD/0xFE byte with a large "length" swallows the good frames behind it;
* a frame with a message id it does not know is returned as a message without any CRC
  check, so junk that starts with 0xFD almost always "decodes" as an unknown message.

Here a candidate frame that does not verify (unknown id, bad CRC, bad structure) costs
one byte: scanning resumes at the byte after its start marker, so no verified frame is
ever lost behind junk, and every discarded byte is counted. Each step consumes at least
one byte, so junk cannot make it hang, and the buffer never holds more than one frame.

Counters (``Decoder.counters``, all ints):

``bytes_in``            bytes fed
``junk_bytes``          bytes discarded outside any verified frame
``frames_ok``           frames that verified (CRC, and signature when a key is set) and decoded
``bad_crc``             candidates of a known message id whose CRC did not match
``bad_data``            candidates with an impossible header (incompat flags), or a frame that
                        cannot be complete (a verified frame starts inside it)
``unknown_msgid``       candidates whose message id is not in the dialect (the CRC cannot be
                        checked without the message's CRC_EXTRA, so they are not trusted)
``unsupported_type``    verified frames of a message this runtime does not use
``nan_field``           records rejected because a needed field was NaN, inf or absurd
``epoch_time``          records rejected because their time field is a Unix time, not boot time
``not_updated``         HIGHRES_IMU frames whose gyro fields are flagged as not updated
``lost``                frames missing according to the per-(sysid, compid) sequence numbers
                        (a silence of the sender resolves the 8-bit wraps of a flood, by its
                        frame rate and the receive times: verification.SeqTracker)
``duplicate``           frames repeating the previous sequence number of their sender
``reordered``           frames arriving after a later one, filling a gap counted as lost
                        (``lost`` is decreased again: it counts frames never seen)
``seq_reset``           senders that restarted their sequence numbers (reboot)
``signed``              signed frames seen
``signed_no_key``       signed frames accepted without checking (no key given)
``bad_signature``       signed frames rejected (wrong signature or replayed timestamp)
``unsigned_rejected``   unsigned frames rejected because a key is set and unsigned is not allowed
``other_sender``        verified frames of a sender that is not the target vehicle (not returned;
                        per sender in :attr:`Decoder.senders`; verification.SourceFilter)
``out_of_sequence``     frames whose sequence number fits neither their sender's sequence nor a
                        loss (a forged or second stream under the same ids; verification.SeqTracker)
``truncated``           a candidate frame left incomplete at :meth:`Decoder.close` (0 or 1
                        per close)

Every verified frame, whichever path brought it (the byte stream, ``feed_frame_at``,
``feed_tlog``), is taken by one method, :meth:`Decoder._take`: counters, message counts,
sequence numbers, conversion, boot times, rate times. The paths differ only in how they find
and verify frames.
"""

from __future__ import annotations

import binascii
from collections import deque
from dataclasses import replace

from onboard.mavlink.conversion import FAST, LAYOUTS, SUPPORTED_MESSAGES, Layout
from onboard.mavlink.framing import (
    HEADER_V1,
    HEADER_V2,
    IFLAG_SIGNED,
    MAGIC_RE,
    MAGIC_V1,
    MAGIC_V2,
    MSG_NAMES,
    SIGNATURE_LEN,
    TS,
    TS_LEN,
    frame_crc_ok,
    frame_length,
    header_of,
    msgid_of,
)
from onboard.mavlink.limits import (
    MAX_ANGLE_RAD,
    MAX_PITCH_RAD,
    MAX_POS_M,
    MAX_RATE_RADPS,
    MAX_SPEED_MPS,
    MAX_WIND_MPS,
    QUAT_NORM_TOL,
    RULES,
    WRAP32_US,
    Reject,
)
from onboard.mavlink.verification import SeqTracker, SignatureCheck, SourceFilter, track_seq
from onboard.records import ActuatorOutputs, Heartbeat, Received, positional_maker

__all__ = [
    "COUNTER_KEYS", "MAGIC_V1", "MAGIC_V2", "MAX_ANGLE_RAD", "MAX_PITCH_RAD", "MAX_POS_M", "MAX_RATE_RADPS",
    "MAX_SPEED_MPS", "MAX_WIND_MPS", "QUAT_NORM_TOL", "SUPPORTED_MESSAGES", "Decoder", "frame_crc_ok",
    "frame_length",
]  # fmt: skip

COUNTER_KEYS: tuple[str, ...] = (
    "bytes_in",
    "junk_bytes",
    "frames_ok",
    "bad_crc",
    "bad_data",
    "unknown_msgid",
    "unsupported_type",
    "nan_field",
    "epoch_time",
    "not_updated",
    "lost",
    "duplicate",
    "reordered",
    "seq_reset",
    "signed",
    "signed_no_key",
    "bad_signature",
    "unsigned_rejected",
    "truncated",
    "other_sender",
    "out_of_sequence",
)

_make_received = positional_maker(Received)

_FAST = FAST  # (conversion.FAST: the messages of feed_frame_at and feed_tlog)
# (names kept for the tests that import them from here)
_MSG_NAMES = MSG_NAMES
_FAST_FIELDS = {i: RULES[i].fields for i in _FAST if i in RULES}
_SeqTracker = SeqTracker
_HEARTBEAT = 0  # (MAVLINK_MSG_ID_HEARTBEAT)
_Reject = Reject


class Decoder:
    """Incremental MAVLink decoder. Feed it bytes; it returns typed records.

    ``signing_key``: a 32-byte MAVLink2 secret key. Without one, signed frames are
    accepted unchecked and counted (``signed_no_key``); with one, their signature and
    timestamp are checked, and unsigned frames are accepted only if ``accept_unsigned``.

    ``source``: the vehicle whose records are returned (:class:`SourceFilter`: the configured
    or first fixed-wing autopilot); the frames of every other sender are counted, not returned.
    None (the default of a bare decoder): every sender's records. The runtime's readers (tlog,
    live links) always pass one.

    Never raises on any input bytes. State is per instance; one decoder per link.
    """

    def __init__(self, *, signing_key: bytes | None = None, accept_unsigned: bool = True,
                 source: SourceFilter | None = None) -> None:  # fmt: skip
        self._signing = SignatureCheck(signing_key, accept_unsigned)
        self.source = source
        self._key = signing_key  # (the fast paths are for links without a key)
        self._buf = bytearray()
        self._buf_start = 0  # stream offset of self._buf[0]
        self._chunks: deque[tuple[int, float | None]] = deque()  # (stream offset, recv time)
        self._counters: dict[str, int] = dict.fromkeys(COUNTER_KEYS, 0)
        self._msg_counts: dict[str, int] = {}
        self._seq: dict[tuple[int, int], SeqTracker] = {}
        self._last_boot_us: dict[tuple[int, int], int] = {}
        # Replay mode (TlogReader.replay_batches): records of these message ids are checked and
        # counted (skipped_records) but not returned; when rate_times is a dict, every record's
        # rate-meter time (receive time, else boot time) is appended to it by message name.
        self.count_only: frozenset[int] = frozenset()
        self.rate_times: dict[str, list[float]] | None = None
        self.skipped_records = 0

    @property
    def counters(self) -> dict[str, int]:
        """A copy of the counters (keys: :data:`COUNTER_KEYS`)."""
        return dict(self._counters)

    @property
    def senders(self) -> dict[str, object]:
        """The target vehicle and the frames and records of every other sender."""
        return {} if self.source is None else self.source.as_dict()

    @property
    def msg_counts(self) -> dict[str, int]:
        """Verified frames by message name (e.g. ``{"ATTITUDE": 328, ...}``)."""
        return dict(self._msg_counts)

    @property
    def pending_bytes(self) -> int:
        """Bytes held waiting for the rest of a frame (at most one frame)."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview, recv_time_s: float | None = None) -> list[Received]:
        """Add bytes received at ``recv_time_s``; return the records completed by them.

        A frame's ``recv_time_s`` is that of the feed call that brought its first byte.
        """
        if len(data) == 0:
            return []
        self._counters["bytes_in"] += len(data)
        self._chunks.append((self._buf_start + len(self._buf), recv_time_s))
        self._buf += data
        return self._drain(final=False)

    def feed_frame(self, frame: bytearray, recv_time_s: float | None, crc_ok: bool) -> list[Received]:
        """Exactly ``feed(frame, recv_time_s)`` for the bytes of one candidate frame (a tlog
        record's), faster when nothing is pending and the caller has verified the frame's
        CRC (``crc_ok``: :func:`frame_crc_ok` returned True): no buffering, no search for the
        start marker, no second CRC computation."""
        if self._buf or not crc_ok:
            return self.feed(frame, recv_time_s)
        out: list[Received] = []
        self.feed_frame_at(frame, 0, len(frame), recv_time_s, out)
        return out

    def feed_frame_at(
        self, buf: bytearray, fs: int, end: int, recv_time_s: float | None, out: list[Received]
    ) -> None:
        """``out.extend(feed_frame(buf[fs:end], recv_time_s, True))``: the frame ``buf[fs:end]``,
        whose CRC the caller has verified, read where it is (the tlog reader's buffer). Unsigned
        frames of the messages in ``_FAST`` are taken here, the others by the general path."""
        lay = None
        if not self._buf and self._key is None:
            if buf[fs] == MAGIC_V2:
                if not buf[fs + 2] & IFLAG_SIGNED:
                    lay = _FAST.get(buf[fs + 7] | (buf[fs + 8] << 8) | (buf[fs + 9] << 16))
                    head, seq, sysid, compid = fs + HEADER_V2, buf[fs + 4], buf[fs + 5], buf[fs + 6]
            else:
                lay = _FAST.get(buf[fs + 5])
                head, seq, sysid, compid = fs + HEADER_V1, buf[fs + 2], buf[fs + 3], buf[fs + 4]
        if lay is None:
            out.extend(self._feed_verified_frame(buf[fs:end], recv_time_s))
            return
        # What _feed_verified_frame does for a frame that verifies: the frame's bytes are
        # consumed; its chunk is the only one left (nothing was pending).
        self._counters["bytes_in"] += end - fs
        start = self._buf_start
        self._buf_start = start + (end - fs)
        chunks = self._chunks
        chunks.clear()
        chunks.append((start, recv_time_s))
        self._take(lay, buf, head, end - 2, sysid, compid, seq, recv_time_s, out)

    def feed_tlog(
        self, buf: bytearray, rev: bytes | bytearray, pos: int, last_ts: int | None,
        counts: dict[str, int], out: list[Received], limit: int,
    ) -> tuple[int, int | None]:  # fmt: skip
        """The tlog reader's common case, many records per call: from ``buf[pos]`` on, each
        whole record (8-byte big-endian receive time, µs, then a frame) whose frame is
        unsigned, of a message in ``_FAST`` and whose CRC verifies is taken as
        ``feed_frame_at`` takes it, its records appended to ``out``, and counted in the
        reader's ``counts`` (``tlog_records``, ``tlog_time_backwards``; ``last_ts`` is the
        previous record's time). ``rev`` is ``buf`` with every byte from ``pos`` on
        bit-reversed (the CRC). Stops at the first record that is not such a one (left for
        the general path), at the end of ``buf``, or once ``out`` holds ``limit`` records.
        Returns (position of the next record, its predecessor's time)."""
        if self._buf or self._key is not None:
            return pos, last_ts
        n = len(buf)
        revm = memoryview(rev)
        crc_hqx = binascii.crc_hqx
        unpack_ts = TS.unpack_from
        fasts = _FAST
        take = self._take
        buf_start = self._buf_start
        n_bytes = n_records = n_backwards = 0
        last_chunk = None
        try:
            while pos + TS_LEN + 3 <= n:
                fs = pos + TS_LEN
                magic = buf[fs]
                if magic == MAGIC_V2:
                    if buf[fs + 2]:  # signed, or incompatible flags: the general path
                        break
                    end = fs + buf[fs + 1] + HEADER_V2 + 2
                    if end > n:
                        break
                    lay = fasts.get(buf[fs + 7] | (buf[fs + 8] << 8) | (buf[fs + 9] << 16))
                    head, seq, sysid, compid = fs + HEADER_V2, buf[fs + 4], buf[fs + 5], buf[fs + 6]
                elif magic == MAGIC_V1:
                    end = fs + buf[fs + 1] + HEADER_V1 + 2
                    if end > n:
                        break
                    lay = fasts.get(buf[fs + 5])
                    head, seq, sysid, compid = fs + HEADER_V1, buf[fs + 2], buf[fs + 3], buf[fs + 4]
                else:
                    break
                if lay is None:
                    break
                crc_end = end - 2  # CRC as frame_crc_ok computes it
                if crc_hqx(lay.crc_extra_rev, crc_hqx(revm[fs + 1 : crc_end], 0xFFFF)) != (
                        (rev[crc_end] << 8) | rev[crc_end + 1]):  # fmt: skip
                    break
                # A record whose frame verified: as the tlog reader and feed_frame_at take it.
                ts = unpack_ts(buf, pos)[0]
                n_records += 1
                if last_ts is not None and ts < last_ts:
                    n_backwards += 1
                last_ts = ts
                pos = end
                recv = ts * 1e-6
                last_chunk = (buf_start, recv)
                buf_start += end - fs
                n_bytes += end - fs
                take(lay, buf, head, crc_end, sysid, compid, seq, recv, out)
                if len(out) >= limit:
                    break
        finally:
            self._counters["bytes_in"] += n_bytes
            counts["tlog_records"] += n_records
            counts["tlog_time_backwards"] += n_backwards
            if last_chunk is not None:
                self._buf_start = buf_start
                self._chunks.clear()
                self._chunks.append(last_chunk)
        return pos, last_ts

    def _feed_verified_frame(self, frame: bytearray, recv_time_s: float | None) -> list[Received]:
        """feed_frame for a frame whose CRC verified, nothing pending, by the general path."""
        if self._buf:
            return self.feed(frame, recv_time_s)
        self._counters["bytes_in"] += len(frame)
        start = self._buf_start
        self._chunks.append((start, recv_time_s))
        out: list[Received] = []
        if self._decode_verified(frame, start, out):
            self._buf_start = start + len(frame)
        else:  # its start marker is dropped (counted): scan the rest as feed would
            self._buf += frame
            del self._buf[:1]
            self._buf_start = start + 1
            out.extend(self._drain(final=False))
        while len(self._chunks) > 1 and self._chunks[1][0] <= self._buf_start:
            self._chunks.popleft()
        return out

    def close(self) -> list[Received]:
        """End of stream: decode what can still be decoded; each candidate frame left
        incomplete is counted as ``truncated`` (its bytes as junk)."""
        return self._drain(final=True)

    def _drain(self, final: bool) -> list[Received]:
        out: list[Received] = []
        consumed = self._scan(out, final)
        if consumed:
            del self._buf[:consumed]
            self._buf_start += consumed
        while len(self._chunks) > 1 and self._chunks[1][0] <= self._buf_start:
            self._chunks.popleft()
        return out

    # -- the byte stream -------------------------------------------------------------------

    def _scan(self, out: list[Received], final: bool) -> int:
        """Decode every complete candidate in the buffer; return bytes consumed.

        An incomplete candidate is waited for, unless the stream has ended (``final``) or
        a verified frame starts inside it: then it cannot be a frame (a real frame's
        payload would have to contain a whole frame whose CRC matches by chance, p ≈ 2⁻¹⁶),
        so its marker is dropped; frames behind a junk marker are not held back.
        """
        buf = self._buf
        n = len(buf)
        i = 0
        truncated_seen = False
        while i < n:
            match = MAGIC_RE.search(buf, i)
            if match is None:
                self._counters["junk_bytes"] += n - i
                return n
            j = match.start()
            if j > i:
                self._counters["junk_bytes"] += j - i
                i = j
            flen = frame_length(buf, i)
            if flen is not None and flen < 0:
                self._reject_byte("bad_data")
                i += 1
                continue
            if flen is None or n - i < flen:
                if final:
                    # Only the first incomplete candidate counts as a truncated frame;
                    # markers inside it are just junk bytes.
                    if truncated_seen:
                        self._counters["junk_bytes"] += 1
                    else:
                        self._reject_byte("truncated")
                        truncated_seen = True
                elif self._verified_frame_after(i):
                    self._reject_byte("bad_data")
                else:
                    return i
                i += 1
                continue
            if self._try_frame(buf[i : i + flen], self._buf_start + i, out):
                i += flen
            else:
                i += 1
        return i

    def _verified_frame_after(self, i: int) -> bool:
        """True if a complete frame with a good CRC starts after ``buf[i]``."""
        buf = self._buf
        n = len(buf)
        for match in MAGIC_RE.finditer(buf, i + 1):
            k = match.start()
            flen = frame_length(buf, k)
            if flen is not None and 0 < flen <= n - k and frame_crc_ok(buf[k : k + flen]):
                return True
        return False

    def _reject_byte(self, kind: str) -> None:
        self._counters[kind] += 1
        self._counters["junk_bytes"] += 1

    def _recv_time_at(self, offset: int) -> float | None:
        chunks = self._chunks
        while len(chunks) > 1 and chunks[1][0] <= offset:
            chunks.popleft()
        return chunks[0][1] if chunks else None

    def _try_frame(self, frame: bytearray, offset: int, out: list[Received]) -> bool:
        """Verify and decode one candidate. True if the frame was verified (its bytes are
        consumed), False if only its start marker is to be dropped."""
        crc = frame_crc_ok(frame)
        if crc is None:
            self._reject_byte("unknown_msgid")
            return False
        if not crc:
            self._reject_byte("bad_crc")
            return False
        return self._decode_verified(frame, offset, out)

    def _decode_verified(self, frame: bytearray, offset: int, out: list[Received]) -> bool:
        """The rest of :meth:`_try_frame`, for a frame whose CRC verified: the signature, then
        :meth:`_take`. True: the frame is consumed (also when its signature is rejected: it is
        intact, counted as rejected)."""
        signed = frame[0] == MAGIC_V2 and bool(frame[2] & IFLAG_SIGNED)
        if not self._signing.ok(frame, signed, self._counters):
            return True
        head, seq, sysid, compid = header_of(frame)
        crc_end = len(frame) - 2 - (SIGNATURE_LEN if signed else 0)
        lay = LAYOUTS[msgid_of(frame)]  # (a verified CRC: a message id of the dialect)
        self._take(lay, frame, head, crc_end, sysid, compid, seq, self._recv_time_at(offset), out)
        return True

    # -- a verified frame ------------------------------------------------------------------

    def _take(
        self, lay: Layout, buf: bytes | bytearray, head: int, crc_end: int, sysid: int, compid: int,
        seq: int, recv: float | None, out: list[Received],
    ) -> None:  # fmt: skip
        """Everything the decoder does with a verified frame (payload ``buf[head:crc_end]``),
        whichever path found it: counters, message counts, the sender's sequence number, the
        record (limits.RULES via the converter; rejects counted under the rule's counter), the
        sender's latest boot time (SERVO_OUTPUT_RAW's uint32 time unwrapped against it), rate
        times, count-only messages (checked, not built, when the check gives the boot time)."""
        c = self._counters
        c["frames_ok"] += 1
        name = lay.name
        counts = self._msg_counts
        counts[name] = counts.get(name, 0) + 1
        key = (sysid, compid)
        tracker = self._seq.get(key)
        if (tracker is not None and seq == (tracker.seq + 1) & 0xFF and not tracker.missing
                and not tracker.streak and tracker.pending < 0
                and (recv is None or 0.0 <= (dt := recv - tracker.t) < tracker.quiet_s)):  # fmt: skip
            tracker.seq = seq  # the next number, nothing pending, no silence: as SeqTracker.update
            if recv is not None:  # (and its _timing), in line
                tracker.t = recv
                if dt > tracker.gap_win:
                    tracker.gap_win = dt
                tracker.countdown -= 1
                if not tracker.countdown:
                    tracker.refresh()
        else:
            track_seq(self._seq, key, seq, c, recv)
        convert = lay.convert
        src = self.source
        if src is not None and (key != src.target or not src.locked):  # another sender, or no lock yet
            if src.locked or (lay.msgid != _HEARTBEAT and convert is not None and not src.stream(key)):
                src.other(key, convert is not None)
                c["other_sender"] += 1
                return
        if convert is None:
            c["unsupported_type"] += 1
            return
        fields = lay.fields(buf, head, crc_end)
        skip = lay.msgid in self.count_only
        check = lay.check
        times = self.rate_times
        try:
            if skip and check is not None:  # only counted: the checks, not the record
                t = check(fields)
                self._last_boot_us[key] = t  # type: ignore[assignment]  # (timed: an int)
                self.skipped_records += 1
                if times is not None:
                    _note(times, name, recv if recv is not None else t * 1e-6)  # type: ignore[operator]
                return
            record = convert((sysid, compid, *fields) if lay.sender else fields)
            if (src is not None and not src.locked and type(record) is Heartbeat
                    and not src.heartbeat(key, record.mav_type, record.autopilot)):  # fmt: skip
                src.other(key, True)
                c["other_sender"] += 1
                return
        except Reject as r:
            c[r.kind] += 1
            return
        except Exception:  # a field of an unexpected type
            c["nan_field"] += 1
            return
        timed = lay.timed
        if timed == 1:
            self._last_boot_us[key] = record.time_boot_us  # type: ignore[union-attr,assignment]
        elif timed == 2:
            record = self._unwrap_time(record, key)  # type: ignore[arg-type]
        if times is not None:  # the time the pipeline's rate meter notes (onboard.record_kinds.record_time_s)
            rt = recv if recv is not None else (record.time_boot_us * 1e-6 if timed else None)  # type: ignore[union-attr,operator]
            if rt is not None:
                _note(times, name, rt)
        if skip:
            self.skipped_records += 1
            return
        out.append(_make_received(record, sysid, compid, seq, recv))

    def _unwrap_time(self, record: ActuatorOutputs, key: tuple[int, int]) -> ActuatorOutputs:
        """SERVO_OUTPUT_RAW.time_usec is a uint32 (wraps every 71.6 min): unwrap it to the
        64-bit boot time closest to the sender's latest boot time from other messages."""
        t = record.time_boot_us
        ref = self._last_boot_us.get(key)
        if ref is not None and t is not None:
            k = round((ref - t) / WRAP32_US)
            t_full = t + max(k, 0) * WRAP32_US
            if t_full != t:
                record = replace(record, time_boot_us=t_full)
        return record


def _note(times: dict[str, list[float]], name: str, t: float) -> None:
    lst = times.get(name)
    if lst is None:
        times[name] = [t]
    else:
        lst.append(t)
