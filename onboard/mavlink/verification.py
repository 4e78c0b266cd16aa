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
import math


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

    The rule (issue #17 item 9): a forward gap of g <= ``CONFIRM`` (8) frames is g ``lost`` at
    once. A number that jumps further ahead (g 9..127) is not believed alone: it is held
    (``pending``) and the next frame decides. If that one goes on
    ahead of it (1..127), the sender's numbering did jump: g ``lost`` (plus any lost between
    the two), and the missing numbers are remembered. If it goes on from the
    old numbering instead (the next number, a missing one, a duplicate) or fits neither, the
    held frame was ``out_of_sequence`` (a forged or second stream under the same ids: not a
    loss). So a spoofed stream interleaving with the real one counts out_of_sequence, never
    lost; a real loss is counted one frame later. A missing number arriving later is
    ``reordered`` and no longer lost; any other number at most 127 behind the newest is a
    ``duplicate``. Three such "behind" frames in a row mean the sender restarted its numbering
    (reboot, new link): the three are un-counted, the tracker restarts there, and
    ``seq_reset`` is counted.

    Floods (bursts of 256 or more lost frames): the 8-bit number wraps, so the numbers alone
    see only d = (seq - expected) mod 256 of them. The receive time resolves the wraps. The
    tracker keeps the sender's mean frame interval (``dt_ema``: each window of at least
    ``REFRESH`` (50) frames and ``WINDOW_S`` (2 s) gives span / frames, silences included;
    the windows are averaged, weight 0.3 for the newest), the longest interval of the last two
    windows (``gap_hi``: a sender whose frames arrive in bursts, a tlog of a SITL for one, has
    ordinary silences of a second) and the receive time of its newest frame (``t``). A frame
    after a silence of dt s has

        n = max(0, round((dt / dt_ema - 1 - d) / 256))

    wraps: dt / dt_ema intervals mean dt / dt_ema - 1 frames sent in between, d + 256 n of them
    lost. The guards: only once the interval is established (after the first window;
    ``quiet_s`` is infinite before), only when dt >= ``quiet_s`` = max(``WRAP_SILENCE`` (129)
    intervals, ``BURST_FACTOR`` (3) x gap_hi) (below 129 intervals, n is 0 for every d >= 0:
    the rounding needs dt / dt_ema - 1 - d > 128), and never for a frame numbered below
    ``RESTART_BELOW`` (8) (a sender numbers from 0 after a reboot: that stays a ``seq_reset``
    or a short loss, as without times). Those d + 256 n frames are ``lost`` at once (a
    silence that long is not a forged number). A silence, or a receive time going back,
    starts a new window. Limits: the count is right while the interval's error times the
    frames lost stays under 128 frames (5 % of 1 000 frames: 50); a sender that was silent
    rather than lost (paused, its frames buffered and delivered late) reads as lost; 8 in
    256 floods ending on a number below 8 count d only; the columnar tlog path
    (onboard.fastpath.columns) sets ``last`` without times, which makes ``t`` unknown (the
    next frame starts a new window), so a flood right after a columnar batch counts d only,
    as before.

    The common case, the next number with nothing pending, is ``seq == (seq_ + 1) & 0xFF and
    not missing and not streak and pending < 0`` and, with a receive time ``recv``,
    ``0 <= recv - t < quiet_s``: callers on a hot path test it in line and then only set
    ``seq``, ``t`` and the interval (see onboard.mavlink.decode.Decoder._take).
    """

    __slots__ = ("countdown", "dt_ema", "gap_hi", "gap_prev", "gap_win", "missing", "n_win",
                 "pending", "quiet_s", "seq", "streak", "t", "t_anchor")  # fmt: skip
    _RESYNC_AFTER = 3
    CONFIRM = 8  # a forward gap up to this many frames is lost at once; a longer one is held
    REFRESH = 50  # frames between looks at the window (and at least the frames of one window)
    WINDOW_S = 2.0  # the shortest window (s) of receive time for the mean frame interval
    WRAP_SILENCE = 129  # intervals of silence below which no wrap can be hidden
    BURST_FACTOR = 3.0  # a silence must be this many times the longest recent interval
    RESTART_BELOW = 8  # a number below this after a silence may be a restart: no wraps

    def __init__(self, seq: int, recv: float | None = None) -> None:
        self.seq = seq  # the sender's newest number
        self.missing: set[int] = set()
        self.streak: list[dict[str, int]] = []
        self.pending = -1  # a number that jumped ahead, held until the next frame (-1: none)
        self.t = math.nan if recv is None else recv  # receive time of the newest frame
        self.t_anchor = self.t  # receive time of the window's first frame
        self.n_win = 0  # frames of the window, REFRESH at a time
        self.countdown = self.REFRESH  # frames until the window is looked at
        self.gap_win = self.gap_prev = self.gap_hi = 0.0  # longest interval: window, previous
        self.dt_ema = math.nan  # the sender's mean frame interval (s)
        self.quiet_s = math.inf  # a silence this long may hide wraps (inf: not established)

    @property
    def last(self) -> int:
        """The sender's newest number. Set from outside (the columnar path, without receive
        times), ``t`` is unknown: the next frame starts a new window."""
        return self.seq

    @last.setter
    def last(self, seq: int) -> None:
        self.seq = seq
        self.t = math.nan

    def _restart(self, seq: int) -> None:
        self.seq = seq
        self.missing = set()
        self.streak = []
        self.pending = -1

    def refresh(self) -> None:
        """Every REFRESH ordinary frames: a window of WINDOW_S s or more gives the interval."""
        self.countdown = self.REFRESH
        self.n_win += self.REFRESH
        span = self.t - self.t_anchor
        if not span >= self.WINDOW_S:
            return
        dt = span / self.n_win
        self.dt_ema = dt if math.isnan(self.dt_ema) else 0.7 * self.dt_ema + 0.3 * dt
        self.gap_hi = max(self.gap_win, self.gap_prev)
        self.gap_prev, self.gap_win = self.gap_win, 0.0
        self.quiet_s = max(self.WRAP_SILENCE * self.dt_ema, self.BURST_FACTOR * self.gap_hi)
        self.t_anchor, self.n_win = self.t, 0

    def _timing(self, recv: float | None) -> float:
        """The silence before this frame (NaN: unknown) and the timing taken on to it."""
        if recv is None:
            return math.nan
        dt = recv - self.t
        self.t = recv
        if 0.0 <= dt < self.quiet_s:  # an ordinary interval (NaN: the time was unknown)
            if dt > self.gap_win:
                self.gap_win = dt
            self.countdown -= 1
            if not self.countdown:
                self.refresh()
        else:  # a silence, unknown or back: a new window
            self.t_anchor, self.n_win, self.countdown, self.gap_win = recv, 0, self.REFRESH, 0.0
        return dt

    def wraps(self, seq: int, dt: float) -> int:
        """The wraps of the number hidden by a silence of ``dt`` s (see the class docstring)."""
        if not dt >= self.quiet_s or seq < self.RESTART_BELOW:
            return 0
        d = (seq - self.seq - 1) % 256
        return max(0, round((dt / self.dt_ema - 1 - d) / 256))

    def update(self, seq: int, recv: float | None = None) -> dict[str, int]:
        """Take the number ``seq`` (received at ``recv``); return the counter changes it makes."""
        out: dict[str, int] = {}
        wraps = self.wraps(seq, self._timing(recv))
        held = self.pending
        if held >= 0:
            self.pending = -1
            ahead = (seq - held) % 256
            if 1 <= ahead < 128:  # it goes on ahead of the held number: the jump was real
                lost = self._advance(held) + self._advance(seq) + 256 * wraps
                return {"lost": lost} if lost else {}
            out["out_of_sequence"] = 1
        gap = (seq - self.seq - 1) % 256  # frames missing between the newest and this one
        if wraps:  # a flood: the silence says how many wraps the number hides
            out["lost"] = out.get("lost", 0) + 256 * wraps + self._advance(seq)
            return out
        if gap == 0:
            self._advance(seq)
            return out
        if gap <= self.CONFIRM:  # a short gap: lost at once (a reordered frame then fills it)
            out["lost"] = out.get("lost", 0) + self._advance(seq)
            return out
        if gap < 128:
            self.pending = seq
            return out
        if seq in self.missing:
            self.missing.discard(seq)
            delta = {"reordered": 1, "lost": -1}
        else:
            delta = {"duplicate": 1}
        self.streak.append(delta)
        if len(self.streak) < self._RESYNC_AFTER:
            for kind, v in delta.items():
                out[kind] = out.get(kind, 0) + v
            return out
        undo: dict[str, int] = {"seq_reset": 1}
        for d in self.streak[:-1]:
            for kind, v in d.items():
                undo[kind] = undo.get(kind, 0) - v
        self._restart(seq)
        for kind, v in out.items():
            undo[kind] = undo.get(kind, 0) + v
        return undo

    def _advance(self, seq: int) -> int:
        """``seq`` is the sender's newest number: the gap to it is lost (returned), its
        missing numbers remembered (for reordering) while within 127."""
        gap = (seq - self.seq - 1) % 256
        self.streak = []
        self.seq = seq
        if gap:
            self.missing.update((seq - 1 - k) % 256 for k in range(gap))
        if self.missing:
            self.missing = {m for m in self.missing if 0 < (seq - m) % 256 < 128}
        return gap


def track_seq(trackers: dict[tuple[int, int], SeqTracker], key: tuple[int, int], seq: int,
              counters: dict[str, int], recv: float | None = None) -> None:  # fmt: skip
    """Take sender ``key``'s number ``seq`` (received at ``recv``) into its tracker (a new
    sender: a new tracker)."""
    tracker = trackers.get(key)
    if tracker is None:
        trackers[key] = SeqTracker(seq, recv)
        return
    for kind, delta in tracker.update(seq, recv).items():
        counters[kind] += delta


#: MAV_TYPEs of a fixed-wing airframe (fixed wing, the VTOL variants): the autopilot to lock onto.
FIXED_WING_TYPES = frozenset({1, 19, 20, 21, 22, 23, 24, 25})
MAV_AUTOPILOT_INVALID = 8


class SourceFilter:
    """One vehicle (issue #17 item 1): the (sysid, compid) whose records are used; every other
    sender's frames are counted (:attr:`others`) and dropped before alignment.

    The target is configured (``sysid`` and ``compid``: locked from the start; ``sysid`` alone:
    the first autopilot of that system) or found: the first HEARTBEAT of a fixed-wing or VTOL
    autopilot component (MAV_TYPE in :data:`FIXED_WING_TYPES`, autopilot not
    MAV_AUTOPILOT_INVALID) locks onto its sender. Until then, the records of one provisional
    sender pass: the first (allowed) sender of a record other than HEARTBEAT or of a HEARTBEAT of
    an autopilot of another type (a log of one quadrotor: its rows say "not in fixed-wing
    flight"); a fixed-wing autopilot's HEARTBEAT then takes over. A log without any HEARTBEAT
    is so still read. A GCS (autopilot invalid) never becomes the target.
    """

    __slots__ = ("_want_compid", "_want_sysid", "locked", "others", "target")

    def __init__(self, sysid: int | None = None, compid: int | None = None) -> None:
        self._want_sysid, self._want_compid = sysid, compid
        self.locked = sysid is not None and compid is not None
        self.target: tuple[int, int] | None = (sysid, compid) if self.locked else None  # type: ignore[assignment]
        self.others: dict[tuple[int, int], list[int]] = {}  # sender: [frames, records]

    def allowed(self, key: tuple[int, int]) -> bool:
        """Whether ``key`` may become the target (the configured sysid / compid)."""
        return ((self._want_sysid is None or key[0] == self._want_sysid)
                and (self._want_compid is None or key[1] == self._want_compid))  # fmt: skip

    def heartbeat(self, key: tuple[int, int], mav_type: int, autopilot: int) -> bool:
        """A HEARTBEAT from ``key`` before the lock: locks when it qualifies; True if it passes."""
        if not self.allowed(key) or autopilot == MAV_AUTOPILOT_INVALID:
            return False
        if mav_type in FIXED_WING_TYPES or self._want_sysid is not None:  # (a named system: any type)
            self.target, self.locked = key, True
            return True
        if self.target is None:
            self.target = key  # provisional (a log of one quadrotor: its rows say why they are invalid)
        return key == self.target

    def stream(self, key: tuple[int, int]) -> bool:
        """A record other than HEARTBEAT from ``key`` before the lock: True if it passes."""
        if self.target is None and self.allowed(key):
            self.target = key  # provisional
        return key == self.target

    def other(self, key: tuple[int, int], record: bool) -> None:
        """Count a frame of a sender that is not the target (``record``: it is of a message the
        runtime uses)."""
        c = self.others.get(key)
        if c is None:
            self.others[key] = c = [0, 0]
        c[0] += 1
        if record:
            c[1] += 1

    def as_dict(self) -> dict[str, object]:
        """The summary's ``senders``: the target and the frames and records of every other."""
        t = self.target
        return {
            "target": None if t is None else f"{t[0]}:{t[1]}",
            "locked": self.locked,
            "others": {f"{s}:{c}": {"frames": v[0], "records": v[1]}
                       for (s, c), v in sorted(self.others.items())},
        }
