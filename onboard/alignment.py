"""Stream alignment: the newest sample of each stream, on a clock that only goes forward.

Each stream (attitude, position, actuators, body rates) keeps its newest sample; its time
(autopilot ``time_boot_us``) must strictly increase: duplicates and reordered samples are
counted and dropped (and noted on the stream's health); a backwards jump of more than
``reboot_jump_s`` is an autopilot reboot (:meth:`StreamAlignment.reboot`): every stream is
reset and the run clock continues across the outage (receive clock), keeping the steps on the
old run-time grid (:meth:`StreamAlignment.resume`). The run clock: run time = boot time +
offset - the first sample's boot time (rows are timed from the first sample). Also kept here:
which actuator stream is used, and VFR_HUD's airspeed with the boot time it stands for.

One clock (issue #17 item 2): a sample off its stream's clock (back by more than
``reboot_jump_s``, or ahead by more than ``max_gap_s``) is not believed alone
(:meth:`StreamAlignment.off_clock`): it is held as a suspect and dropped (the estimator counts
it in ``bad_values``). It is confirmed only by the evidence of another stream: a sample of a
different stream (attitude, position, actuators, rates) off the clock the same way, near it
(boot time within ``max_gap_s``) and within ``CONFIRM_WINDOW_S`` (2 s) of receive time; or,
for a clock going back, a SYSTEM_TIME whose time_boot_ms went back by more than
``reboot_jump_s`` within that window (live links: a replay only counts SYSTEM_TIME). Then it is a
reboot (back) or a link gap (ahead: later samples near the new time are taken at once). More
samples of the suspect's own stream confirm nothing (they are dropped too, the first suspect
kept); a sample of that stream on its old clock refutes it. So ATTITUDE frames a day ahead or
10 s back, one or several, move nothing, and a real reboot (all streams back together) costs
the samples of one stream until another stream's first. Without receive times (ULog) the
boot-time window alone applies.

What the estimator does with a reboot's outage (invalid rows, wind states carried or not) and
with a gap (skipped steps) is its own (onboard.estimator); which samples make a step invalid
is the gate's (onboard.gating).
"""

from __future__ import annotations

import math

from onboard.records import ActuatorOutputs, VfrHud
from onboard.stream_health import HealthConfig, StreamHealth

#: Receive-time window (s) within which another stream's (or SYSTEM_TIME's) evidence confirms
#: a sample off the clock (off_clock).
CONFIRM_WINDOW_S = 2.0

#: The streams the filter steps on (each has a StreamHealth), and the body-rate stream.
STEP_STREAMS = ("attitude", "position", "actuators")
STREAMS = (*STEP_STREAMS, "rates")


def _near(a: float | None, b: float | None) -> bool:
    """Receive times within CONFIRM_WINDOW_S (either unknown: True, the boot-time window decides)."""
    return a is None or b is None or abs(a - b) <= CONFIRM_WINDOW_S


class Stream:
    """One stream's newest sample (a record), its time (s since boot) and measured period."""

    __slots__ = ("dt_ema", "last_t", "sample")

    def __init__(self) -> None:
        self.last_t: float | None = None
        self.sample: object | None = None
        self.dt_ema: float | None = None  # measured period (EMA of sample intervals)


class StreamAlignment:
    """The streams' newest samples, their health's sample record, the run clock across reboots,
    the actuator stream in use and the airspeed (see the module docstring)."""

    def __init__(self, health: HealthConfig, expected_rate_hz: dict[str, float], period_s: float) -> None:
        self.period_s = period_s
        self.streams = {k: Stream() for k in STREAMS}
        self.health = {k: StreamHealth(health, expected_rate_hz.get(k)) for k in STEP_STREAMS}
        self.t_origin_s: float | None = None  # first sample: rows are timed from here
        self.offset_s = 0.0  # run time = boot time + offset (changes at each reboot)
        self.resume_run_s: float | None = None  # set by reboot until the first sample after it
        # (run time of the last step taken, offset then, outage (s) or None): see reboot
        self.outage: tuple[float, float, float | None] | None = None
        self.last_recv_s: float | None = None  # receive time of the newest stream sample
        self.act_key: tuple[str, int] | None = None
        self.airspeed: float | None = None
        self.airspeed_boot_s: float | None = None  # boot time of the newest sample at its arrival
        # off_clock: (stream, time, back, receive time) of a sample off its stream's clock, held
        self.clock_suspect: tuple[str, float, bool, float | None] | None = None
        self._jumped_to: float | None = None  # the time of the latest confirmed jump ahead
        self._systime: float | None = None  # SYSTEM_TIME's newest boot time
        self._systime_back: tuple[float | None, float] | None = None  # (receive, boot time) of one gone back

    def take(self, key: str, stream: Stream, rec: object, t: float, recv_s: float | None) -> None:
        """A new sample of ``stream`` (time ``t`` after its newest): its period EMA, its health,
        then it is the newest."""
        last = stream.last_t
        if last is not None:
            dt = t - last
            stream.dt_ema = dt if stream.dt_ema is None else 0.95 * stream.dt_ema + 0.05 * dt
        health = self.health.get(key)
        if health is not None:
            health.accepted(t, None if last is None else t - last)
        stream.last_t = t
        stream.sample = rec
        self.last_recv_s = recv_s

    def drop(self, key: str, stream: Stream, t: float) -> tuple[int, int]:
        """A sample of ``stream`` at or before its newest (not a reboot): noted on its health;
        returns (duplicates, reordered) to count: (1, 0) or (0, 1)."""
        assert stream.last_t is not None
        health = self.health.get(key)
        if health is not None:
            health.dropped_at(stream.last_t)
        return (1, 0) if t == stream.last_t else (0, 1)

    def off_clock(self, key: str, t: float, back: bool, window_s: float, recv_s: float | None = None) -> bool:
        """A sample of stream ``key`` at ``t`` (received at ``recv_s``), off its stream's clock
        (``back``: behind by more than reboot_jump_s, else ahead by more than max_gap_s). True:
        confirmed (a reboot or a gap: take it); False: held as the suspect, to be dropped (see
        the module docstring)."""
        if not back and self._jumped_to is not None and abs(t - self._jumped_to) <= window_s:
            return True  # (near a confirmed jump ahead: the other streams following it)
        if not back and any(s.last_t is not None and abs(t - s.last_t) <= window_s
                            for k, s in self.streams.items() if k != key):  # fmt: skip
            return True  # (the other streams are on that clock already: this one paused, catching up)
        st = self._systime_back
        if back and st is not None and abs(t - st[1]) <= window_s and _near(recv_s, st[0]):
            self.clock_suspect = self._systime_back = None  # (SYSTEM_TIME went back too)
            return True
        s = self.clock_suspect
        if s is not None and s[2] == back and abs(t - s[1]) <= window_s and _near(recv_s, s[3]):
            if s[0] == key:
                return False  # (its own stream again: no evidence; the first suspect kept)
            self.clock_suspect = None
            self._jumped_to = None if back else t
            return True
        self.clock_suspect = (key, t, back, recv_s)
        return False

    def note_system_time(self, t: float, recv_s: float | None, reboot_jump_s: float) -> None:
        """SYSTEM_TIME's boot time ``t``: one gone back by more than ``reboot_jump_s`` is
        evidence of a reboot for off_clock (within CONFIRM_WINDOW_S of receive time)."""
        if self._systime is not None and self._systime - t > reboot_jump_s:
            self._systime_back = (recv_s, t)
        self._systime = t

    def note_vfr_hud(self, rec: VfrHud) -> None:
        """VFR_HUD has no time field: it is as new as the newest timed sample seen with it."""
        self.airspeed = rec.airspeed_mps if math.isfinite(rec.airspeed_mps) else None
        self.airspeed_boot_s = (
            self.streams["attitude"].last_t if rec.time_boot_us is None else rec.time_boot_us * 1e-6
        )

    def accept_actuators(self, rec: ActuatorOutputs) -> bool:
        """Use one actuator stream: the first (source, port) that drives any output.

        A log may carry several (PX4 actuator_outputs instances, servos and motors topics;
        MAVLink SERVO_OUTPUT_RAW ports 0 and 1); mixing them would step on unrelated data.
        """
        key = (rec.source, rec.port)
        if self.act_key is None:
            if not any(math.isfinite(v) and v != 0.0 for v in rec.outputs):
                return False
            self.act_key = key
        return key == self.act_key

    def run_time(self, t: float) -> float:
        """The run time (row time) of boot time ``t``."""
        return t + self.offset_s - (self.t_origin_s or 0.0)

    def reboot(self, recv_s: float | None, next_k: int | None) -> float | None:
        """The autopilot's clock went back: it rebooted. Returns the outage (s, receive clock)
        when known (live links, tlogs), else None (then one period). Notes where the run clock
        resumes (:meth:`resume`) and, when a step was taken (``next_k``: the next step's index),
        the outage for the estimator's outage rows; every stream and its health restart."""
        last = max((s.last_t for s in self.streams.values() if s.last_t is not None), default=0.0)
        outage = None
        if recv_s is not None and self.last_recv_s is not None and recv_s >= self.last_recv_s:
            outage = recv_s - self.last_recv_s
        self.resume_run_s = last + self.offset_s + max(self.period_s, outage or 0.0)
        self.outage = None
        if next_k is not None:  # (run time of the last step taken, old offset, outage)
            self.outage = ((next_k - 1) * self.period_s + self.offset_s, self.offset_s, outage)
        for s in self.streams.values():
            s.last_t, s.sample = None, None
        for h in self.health.values():
            h.restart()
        # boot times of the old clock mean nothing on the new one
        self.airspeed = self.airspeed_boot_s = None
        self.clock_suspect = self._jumped_to = self._systime_back = None
        self._systime = None
        return outage

    def resume(self, t: float) -> float:
        """The first sample after a reboot (boot time ``t``): the new offset keeps run time
        monotonic and the steps on the old run-time grid (offset mod period kept). Returns the
        clock shift, old offset - new (what times noted on the run clock move by)."""
        assert self.resume_run_s is not None
        old_offset = self.offset_s
        period = self.period_s
        self.offset_s = old_offset + period * round((self.resume_run_s - t - old_offset) / period)
        self.resume_run_s = None
        return old_offset - self.offset_s

    def stream_rates(self) -> dict[str, dict[str, float | None]]:
        """Expected (requested) and established rate of each stream the filter steps on (Hz)."""
        return {k: h.as_dict() for k, h in self.health.items()}
