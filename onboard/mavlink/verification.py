"""Verification of frames beyond their CRC: MAVLink2 signing, and per-sender sequence numbers.

The CRC (with the message's CRC_EXTRA) is checked by :mod:`onboard.mavlink.framing`; what a
verified frame's values must satisfy by :mod:`onboard.mavlink.limits`. Here:

* :class:`SignatureCheck`: a signed frame's SHA-256 signature and its timestamp (which must
  increase per (link id, sysid, compid) stream); unsigned frames when a key is set;
* :class:`SeqTracker`: lost, duplicate and reordered frames per (sysid, compid), and senders
  that restarted their numbering. pymavlink's ``packet_loss()`` counts a duplicate as 255
  lost frames, so this is done here. Duplicates and reordered frames are counted, not
  dropped: dropping by time is the alignment stage's job.
"""

from __future__ import annotations

import hashlib


class SignatureCheck:
    """The signing policy of one link. ``key``: a 32-byte MAVLink2 secret key. Without one,
    signed frames are accepted unchecked (``signed_no_key``); with one, their signature and
    timestamp are checked (``bad_signature``), and unsigned frames are accepted only if
    ``accept_unsigned`` (else ``unsigned_rejected``)."""

    __slots__ = ("_accept_unsigned", "_timestamps", "key")

    def __init__(self, key: bytes | None, accept_unsigned: bool) -> None:
        if key is not None and len(key) != 32:
            raise ValueError("MAVLink2 signing key must be 32 bytes")
        self.key = key
        self._accept_unsigned = accept_unsigned
        self._timestamps: dict[tuple[int, int, int], int] = {}

    def ok(self, frame: bytearray, signed: bool, counters: dict[str, int]) -> bool:
        """True if the frame (CRC verified) is to be decoded; the counters say why not."""
        if signed:
            counters["signed"] += 1
        if self.key is None:
            if signed:
                counters["signed_no_key"] += 1
            return True
        if not signed:
            if self._accept_unsigned:
                return True
            counters["unsigned_rejected"] += 1
            return False
        digest = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        if digest != bytes(frame[-6:]) or timestamp <= self._timestamps.get(stream, -1):
            counters["bad_signature"] += 1
            return False
        self._timestamps[stream] = timestamp
        return True


class SeqTracker:
    """Sequence accounting for one sender (sysid, compid).

    A forward gap of g (1..127) counts g ``lost`` and remembers the missing numbers; one
    of those arriving later is ``reordered`` and no longer lost; any other number at most
    127 behind the newest is a ``duplicate``. Three such "behind" frames in a row mean the
    sender restarted its numbering (reboot, new link): the three are un-counted, the
    tracker restarts there, and ``seq_reset`` is counted.

    The common case, the next number with nothing pending, is ``seq == (last + 1) & 0xFF and
    not missing and not streak``: callers on a hot path test it in line and only set ``last``.
    """

    __slots__ = ("last", "missing", "streak")
    _RESYNC_AFTER = 3

    def __init__(self, seq: int) -> None:
        self.last = seq
        self.missing: set[int] = set()
        self.streak: list[dict[str, int]] = []

    def _restart(self, seq: int) -> None:
        self.last = seq
        self.missing = set()
        self.streak = []

    def update(self, seq: int) -> dict[str, int]:
        """Take the number ``seq``; return the counter changes it makes."""
        gap = (seq - self.last - 1) % 256  # frames missing between the newest and this one
        if gap < 128:
            self.streak = []
            self.last = seq
            if gap:
                self.missing.update((seq - 1 - k) % 256 for k in range(gap))
            if self.missing:
                self.missing = {m for m in self.missing if 0 < (seq - m) % 256 < 128}
            return {"lost": gap} if gap else {}
        if seq in self.missing:
            self.missing.discard(seq)
            delta = {"reordered": 1, "lost": -1}
        else:
            delta = {"duplicate": 1}
        self.streak.append(delta)
        if len(self.streak) < self._RESYNC_AFTER:
            return delta
        undo: dict[str, int] = {"seq_reset": 1}
        for d in self.streak[:-1]:
            for kind, v in d.items():
                undo[kind] = undo.get(kind, 0) - v
        self._restart(seq)
        return undo


def track_seq(trackers: dict[tuple[int, int], SeqTracker], key: tuple[int, int], seq: int,
              counters: dict[str, int]) -> None:  # fmt: skip
    """Take sender ``key``'s number ``seq`` into its tracker (a new sender: a new tracker)."""
    tracker = trackers.get(key)
    if tracker is None:
        trackers[key] = SeqTracker(seq)
        return
    if seq == (tracker.last + 1) & 0xFF and not tracker.missing and not tracker.streak:
        tracker.last = seq  # the next number, nothing pending: what update() does, no counts
        return
    for kind, delta in tracker.update(seq).items():
        counters[kind] += delta
