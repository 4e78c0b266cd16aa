"""Fault injection on the simulated autopilot's MAVLink output (`python -m sitl fly --fault ...`).

A fault is written ``KIND@START[:ARG[:ARG]]``, times in simulated seconds since the start of
the flight (the autopilot's clock before any reboot). ``--fault`` may be given several times.

=========================  =========================================================================
``link-drop@T:D``          nothing at all is sent for D s from T (radio out of range, cable pulled)
``stream-stop@T:D:MSG``    message MSG (e.g. ``LOCAL_POSITION_NED``, ``SERVO_OUTPUT_RAW``,
                           ``ATTITUDE``) is not sent for D s; HEARTBEAT and the rest go on
``duplicate@T:D``          every frame is sent twice for D s (a router looping a packet)
``reorder@T:D``            for D s, consecutive frames of each message are swapped pairwise
                           (the later one arrives first)
``reboot@T[:D]``           the autopilot reboots at T: silent for D s (default 3), then its boot
                           time (``time_boot_ms``/``time_usec``) and sequence numbers restart at 0
                           and every requested message interval is forgotten (back to defaults)
``ekf-reset@T[:DN,DE,DYAW]``  the EKF resets at T: the reported position jumps by (DN, DE) m
                           (default 30,0) and the yaw by DYAW deg (default 5; the quaternion with
                           it); the offsets persist (it is the EKF's new solution)
``rates-ignored``          SET_MESSAGE_INTERVAL is acknowledged (MAV_RESULT_ACCEPTED) but has no
                           effect (no START: the whole flight)
``throttle@T:D:F``         for D s every stream except HEARTBEAT is decimated by the integer F
                           (a link or autopilot that cannot keep the requested rates)
``garbage@T:D``            for D s every frame is garbled (random bytes, same length) and a
                           burst of random junk bytes (with MAVLink start markers) follows it
``pitot@T[:D]``            the pitot fails at T: VFR_HUD's airspeed sticks at its value at T for
                           D s (default 20; an iced or blocked pitot), then reads NaN to the end
``no-airspeed@T``          no VFR_HUD at all from T on (``no-airspeed@0``: a flight without a
                           pitot, as the paper flew)
=========================  =========================================================================

The injector sits between the stream scheduler and the byte sinks (UDP and the tlog, which
therefore records what went over the faulty link). Random bytes come from a
``numpy.random.Generator`` given by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from sitl.errors import SitlError
from sitl.sensors import Estimate, euler_to_quaternion

FAULT_KINDS: tuple[str, ...] = (
    "link-drop", "stream-stop", "duplicate", "reorder", "reboot", "ekf-reset",
    "rates-ignored", "throttle", "garbage", "pitot", "no-airspeed",
)  # fmt: skip
DEFAULT_PITOT_STUCK_S = 20.0
_VFR_HUD_ID = 74
DEFAULT_REBOOT_OUTAGE_S = 3.0
#: The faults whose one argument is an optional duration: its name in the usage, its name in
#: errors, its default (s).
_OPTIONAL_DURATION: dict[str, tuple[str, str, float]] = {
    "reboot": ("OUTAGE_S", "outage", DEFAULT_REBOOT_OUTAGE_S),
    "pitot": ("STUCK_S", "stuck time", DEFAULT_PITOT_STUCK_S),
}
DEFAULT_EKF_JUMP = (30.0, 0.0, 5.0)  # north m, east m, yaw deg
_EARTH_RADIUS_M = 6_371_000.0
_HEARTBEAT_ID = 0
_COMMAND_ACK_ID = 77


class FaultError(SitlError):
    """A --fault specification that cannot be parsed."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault. ``start_s``/``duration_s`` in simulated seconds; ``message`` for
    stream-stop; ``factor`` for throttle; ``jump`` = (north m, east m, yaw deg) for ekf-reset."""

    kind: str
    start_s: float = 0.0
    duration_s: float = 0.0
    message: str = ""
    factor: int = 1
    jump: tuple[float, float, float] = DEFAULT_EKF_JUMP

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def __str__(self) -> str:
        k = self.kind
        if k == "rates-ignored":
            return k
        if k == "stream-stop":
            return f"{k}@{self.start_s:g}:{self.duration_s:g}:{self.message}"
        if k == "throttle":
            return f"{k}@{self.start_s:g}:{self.duration_s:g}:{self.factor}"
        if k == "ekf-reset":
            return f"{k}@{self.start_s:g}:" + ",".join(f"{v:g}" for v in self.jump)
        if k == "no-airspeed":
            return f"{k}@{self.start_s:g}"
        return f"{k}@{self.start_s:g}:{self.duration_s:g}"


def _num(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultError(f"bad {what} {text!r} in --fault {spec!r}") from None
    if not math.isfinite(v):
        raise FaultError(f"bad {what} {text!r} in --fault {spec!r}")
    return v


def parse_fault(spec: str, message_ids: dict[str, int] | None = None) -> FaultSpec:
    """Parse one ``KIND@START[:ARG[:ARG]]`` (see the module docstring); FaultError if bad."""
    s = spec.strip()
    kind, at, rest = s.partition("@")
    kind = kind.strip().lower()
    if kind not in FAULT_KINDS:
        raise FaultError(f"unknown fault {kind!r} in --fault {spec!r} (kinds: {', '.join(FAULT_KINDS)})")
    if kind == "rates-ignored":
        if at:
            raise FaultError(f"rates-ignored takes no time (whole flight), got --fault {spec!r}")
        return FaultSpec(kind)
    if not at:
        raise FaultError(f"--fault {spec!r} needs @START (simulated seconds)")
    parts = rest.split(":")
    start = _num(parts[0], "start time", spec)
    if start < 0:
        raise FaultError(f"start time must be >= 0 s in --fault {spec!r}")
    args = parts[1:]
    if kind in _OPTIONAL_DURATION:  # KIND@T[:SECONDS]
        arg, what, default = _OPTIONAL_DURATION[kind]
        if len(args) > 1:
            raise FaultError(f"{kind} takes @T[:{arg}], got --fault {spec!r}")
        d = _num(args[0], what, spec) if args else default
        if d < 0:
            raise FaultError(f"{what} must be >= 0 s in --fault {spec!r}")
        return FaultSpec(kind, start, d)
    if kind == "no-airspeed":
        if args:
            raise FaultError(f"no-airspeed takes @T only, got --fault {spec!r}")
        return FaultSpec(kind, start, math.inf)
    if kind == "ekf-reset":
        if len(args) > 1:
            raise FaultError(f"ekf-reset takes @T[:DN,DE,DYAW_DEG], got --fault {spec!r}")
        jump = DEFAULT_EKF_JUMP
        if args:
            vals = [_num(v, "jump", spec) for v in args[0].split(",")]
            if len(vals) != 3:
                raise FaultError(f"ekf-reset jump must be DN,DE,DYAW_DEG in --fault {spec!r}")
            jump = (vals[0], vals[1], vals[2])
        return FaultSpec(kind, start, 0.0, jump=jump)
    need = 2 if kind in ("stream-stop", "throttle") else 1
    if len(args) != need:
        form = {"stream-stop": "@T:D:MSG", "throttle": "@T:D:FACTOR"}.get(kind, "@T:D")
        raise FaultError(f"{kind} takes {form}, got --fault {spec!r}")
    d = _num(args[0], "duration", spec)
    if d <= 0:
        raise FaultError(f"duration must be > 0 s in --fault {spec!r}")
    if kind == "stream-stop":
        msg = args[1].strip().upper()
        if message_ids is not None and msg not in message_ids:
            raise FaultError(f"unknown message {msg!r} in --fault {spec!r} "
                             f"(streams: {', '.join(sorted(message_ids))})")  # fmt: skip
        return FaultSpec(kind, start, d, message=msg)
    if kind == "throttle":
        f = _num(args[1], "factor", spec)
        if f < 2 or f != int(f):
            raise FaultError(f"throttle factor must be an integer >= 2 in --fault {spec!r}")
        return FaultSpec(kind, start, d, factor=int(f))
    return FaultSpec(kind, start, d)


class RestartableOut(Protocol):
    """What the injector needs of the stream scheduler for a reboot."""

    def restart(self) -> None: ...


class FaultInjector:
    """Applies a set of faults. ``on_tick`` maps the true boot time and estimate to what the
    (faulty) autopilot reports; ``on_frame`` maps one encoded frame to the byte strings that
    actually go out (none, one, several). ``counts`` tallies what was done."""

    def __init__(
        self,
        faults: Sequence[FaultSpec],
        rng: np.random.Generator,
        message_ids: dict[str, int] | None = None,
    ) -> None:
        self.faults = tuple(faults)
        self.rng = rng
        self._ids = message_ids or {}
        self.ignores_rate_requests = any(f.kind == "rates-ignored" for f in self.faults)
        self._t_s = 0.0
        self._boot_offset_us = 0
        self._reboots_done: set[int] = set()
        self._ekf_done: set[int] = set()
        self._jump = (0.0, 0.0, 0.0)
        self._held: dict[int, bytes] = {}
        self._throttle_count: dict[int, int] = {}
        self._pitot_stuck: float | None = None  # the airspeed a failed pitot sticks at
        self.counts: dict[str, int] = {
            "dropped": 0, "duplicated": 0, "reordered": 0, "throttled": 0, "garbled": 0,
            "junk_bytes": 0, "reboots": 0, "ekf_resets": 0, "airspeed_faulty": 0,
        }  # fmt: skip

    # ---------------------------------------------------------------- time and estimate
    def on_tick(self, out: RestartableOut, time_boot_us: int, est: Estimate) -> tuple[int, Estimate]:
        t_s = time_boot_us * 1e-6
        self._t_s = t_s
        for i, f in enumerate(self.faults):
            if f.kind == "reboot" and i not in self._reboots_done and t_s >= f.end_s:
                self._reboots_done.add(i)
                self._boot_offset_us = time_boot_us
                self.counts["reboots"] += 1
                out.restart()
            elif f.kind == "ekf-reset" and i not in self._ekf_done and t_s >= f.start_s:
                self._ekf_done.add(i)
                j = self._jump
                self._jump = (j[0] + f.jump[0], j[1] + f.jump[1], j[2] + f.jump[2])
                self.counts["ekf_resets"] += 1
        if self._jump != (0.0, 0.0, 0.0):
            est = _shifted(est, self._jump)
        for f in self.faults:
            if f.kind == "pitot" and t_s >= f.start_s:
                if self._pitot_stuck is None:
                    self._pitot_stuck = est.airspeed_mps
                est = replace(est, airspeed_mps=self._pitot_stuck if t_s < f.end_s else math.nan)
                self.counts["airspeed_faulty"] += 1
                break
        return time_boot_us - self._boot_offset_us, est

    # ---------------------------------------------------------------- frames
    def _active(self, kind: str) -> list[FaultSpec]:
        return [f for f in self.faults if f.kind == kind and f.active(self._t_s)]

    def _silent(self) -> bool:
        """Link dropped, or the autopilot down for a reboot."""
        for f in self.faults:
            if f.kind in ("link-drop", "reboot") and f.active(self._t_s):
                return True
        return False

    def on_frame(self, frame: bytes, msg_id: int) -> list[bytes]:
        out: list[bytes] = []
        reorder = bool(self._active("reorder"))
        if self._held and not reorder:
            out.extend(self._held.values())
            self._held.clear()
        if self._silent():
            self.counts["dropped"] += 1 + len(out)
            return []
        for f in self._active("stream-stop"):
            if self._ids.get(f.message) == msg_id:
                self.counts["dropped"] += 1
                return out
        if msg_id == _VFR_HUD_ID and self._active("no-airspeed"):
            self.counts["dropped"] += 1
            return out
        if msg_id not in (_HEARTBEAT_ID, _COMMAND_ACK_ID):
            for f in self._active("throttle"):
                n = self._throttle_count.get(msg_id, 0)
                self._throttle_count[msg_id] = n + 1
                if n % f.factor:
                    self.counts["throttled"] += 1
                    return out
        frames = [frame]
        if reorder:
            held = self._held.pop(msg_id, None)
            if held is None:
                self._held[msg_id] = frame
                return out
            frames = [frame, held]
            self.counts["reordered"] += 1
        if self._active("duplicate"):
            frames = [x for g in frames for x in (g, g)]
            self.counts["duplicated"] += len(frames) // 2
        if self._active("garbage"):
            frames = [self._garble(g) for g in frames]
        out.extend(frames)
        return out

    def _garble(self, frame: bytes) -> bytes:
        """The frame's bytes replaced by random ones (same length, so the start marker and
        length are usually wrong too), then 16..256 junk bytes, a tenth of them start markers."""
        n_junk = int(self.rng.integers(16, 257))
        junk = self.rng.integers(0, 256, len(frame) + n_junk, dtype=np.uint8)
        markers = self.rng.random(junk.size) < 0.1
        junk[markers] = self.rng.choice(np.array([0xFD, 0xFE], dtype=np.uint8), int(markers.sum()))
        self.counts["garbled"] += 1
        self.counts["junk_bytes"] += junk.size
        return junk.tobytes()


def _shifted(est: Estimate, jump: tuple[float, float, float]) -> Estimate:
    """The estimate after an EKF reset: position moved by (north, east) m, yaw by deg."""
    dn, de, dyaw_deg = jump
    n, e, d = est.pos_ned_m
    r, p, y = est.euler_rad
    y2 = (y + math.radians(dyaw_deg) + math.pi) % (2.0 * math.pi) - math.pi
    lat = est.lat_deg + math.degrees(dn / _EARTH_RADIUS_M)
    lon = est.lon_deg + math.degrees(de / (_EARTH_RADIUS_M * math.cos(math.radians(est.lat_deg))))
    return replace(
        est, pos_ned_m=(n + dn, e + de, d), lat_deg=lat, lon_deg=lon, euler_rad=(r, p, y2),
        quaternion_wxyz=euler_to_quaternion(r, p, y2),
    )  # fmt: skip


def parse_faults(specs: Sequence[str], message_ids: dict[str, int] | None = None) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(s, message_ids) for s in specs)


FAULT_HELP = (
    "inject a fault, KIND@START[:ARG...] in simulated seconds (repeatable): "
    "link-drop@T:D; stream-stop@T:D:MSG (e.g. LOCAL_POSITION_NED, heartbeat continues); "
    "duplicate@T:D; reorder@T:D; reboot@T[:OUTAGE_S] (boot time and sequence restart at 0, "
    "default outage 3 s); ekf-reset@T[:DN,DE,DYAW_DEG] (default 30,0,5); rates-ignored "
    "(SET_MESSAGE_INTERVAL acked but ignored); throttle@T:D:FACTOR (streams decimated); "
    "garbage@T:D (frames garbled plus junk bytes); pitot@T[:STUCK_S] (airspeed stuck at its "
    "value at T for STUCK_S s, default 20, then NaN); no-airspeed@T (no VFR_HUD from T on; "
    "no-airspeed@0: a flight without a pitot)"
)
