"""Identification maneuvers (issue #16): 3-2-1-1 inputs and doublets on straight, trimmed legs.

The scenario ``identify`` flies the ``passes`` racetrack with the autopilot engaged and adds,
on each straight leg, one axis at a time, an input sequence to the autopilot's own command
(where PX4's ``fw_autotune_attitude_control`` injects its signal: after the rate controller,
before the mixer), so the aircraft stays on its path between maneuvers:

* **3-2-1-1** (Morelli & Klein, *Aircraft System Identification*, 2nd ed., §9.4): pulses of
  +A, −A, +A, −A lasting 3Δt, 2Δt, Δt, Δt. Its spectrum is flat over roughly 0.3/(7Δt)…1.7/Δt
  rad/s, so Δt is chosen near 1.6/ω_n of the mode it excites (short period for the elevator,
  roll subsidence for the aileron, Dutch roll for the rudder).
* **Doublet**: +A for Δt, −A for Δt (zero mean): the throttle's, for the thrust and drag terms.

The sequence, per straight leg: ``settle_s`` of trimmed flight after the turn, then the next
maneuvers of the cycle (elevator, aileron, rudder, throttle, then again), each followed by
``gap_s`` for the autopilot to restore trim. A maneuver starts only if the leg has room for it
and its gap at the present ground speed; one that a turn cuts anyway is recorded as not
completed and flown again on the next leg. Amplitudes default to what a pilot flies by RC in
manual mode on a small UAV (2–5° of surface, 10 % throttle) and are clipped by each surface's
own limit in the vehicle model. Every maneuver flown is logged (axis, kind, amplitude, Δt,
start and end time, completed) for the truth sidecar.

Units: surface amplitudes rad (input order [δT, δa, δe, δr] as offline_synth.dynamics),
throttle as a fraction; times s of flight time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from sitl.errors import ScenarioError

#: Input index of each axis in u = [δT, δa, δe, δr]
AXES: dict[str, int] = {"throttle": 0, "aileron": 1, "elevator": 2, "rudder": 3}
KINDS: tuple[str, ...] = ("3211", "doublet")
#: The pulses of each kind: (length in Δt, sign)
_PULSES: dict[str, tuple[tuple[int, int], ...]] = {
    "3211": ((3, 1), (2, -1), (1, 1), (1, -1)),
    "doublet": ((1, 1), (1, -1)),
}


@dataclass(frozen=True)
class Maneuver:
    """One input sequence on one axis: ``kind`` of ``amplitude`` (rad, or throttle fraction)
    with unit pulse ``pulse_s`` (Δt)."""

    axis: str
    kind: str
    amplitude: float
    pulse_s: float

    def validate(self) -> None:
        if self.axis not in AXES:
            raise ScenarioError(f"unknown maneuver axis {self.axis!r} (choose from {', '.join(AXES)})")
        if self.kind not in KINDS:
            raise ScenarioError(f"unknown maneuver kind {self.kind!r} (choose from {', '.join(KINDS)})")
        limit = 0.3 if self.axis == "throttle" else math.radians(15.0)
        if not (0.0 < self.amplitude <= limit):
            raise ScenarioError(f"{self.axis} amplitude must be in (0, {limit:.3g}], got {self.amplitude!r}")
        if not (0.05 <= self.pulse_s <= 5.0):
            raise ScenarioError(f"maneuver pulse must be within 0.05-5 s, got {self.pulse_s!r}")

    @property
    def duration_s(self) -> float:
        return self.pulse_s * sum(n for n, _ in _PULSES[self.kind])

    def value(self, t_s: float) -> float:
        """The input added ``t_s`` after the start (0 outside the sequence)."""
        if t_s < 0.0:
            return 0.0
        edge = 0.0
        for n, sign in _PULSES[self.kind]:
            edge += n * self.pulse_s
            if t_s < edge:
                return sign * self.amplitude
        return 0.0


def default_maneuvers() -> tuple[Maneuver, ...]:
    """The cycle flown by default: 3-2-1-1 on elevator (±3°, Δt 0.3 s: the MTD's short period
    ω_n ≈ 5-6 rad/s), aileron (±4°, 0.3 s: roll subsidence ~1/0.2 s), rudder (±4°, 0.5 s: Dutch
    roll ω_n ≈ 3 rad/s), and a throttle doublet (±0.1, 2 s: the phugoid-free thrust response)."""
    return (
        Maneuver("elevator", "3211", math.radians(3.0), 0.3),
        Maneuver("aileron", "3211", math.radians(4.0), 0.3),
        Maneuver("rudder", "3211", math.radians(4.0), 0.5),
        Maneuver("throttle", "doublet", 0.10, 2.0),
    )


@dataclass(frozen=True)
class ExcitationConfig:
    """The identification sequence (module docstring)."""

    maneuvers: tuple[Maneuver, ...] = field(default_factory=default_maneuvers)
    settle_s: float = 5.0  # trimmed flight on each leg before its first maneuver
    gap_s: float = 6.0  # after each maneuver, for the autopilot to restore trim
    margin_s: float = 2.0  # a maneuver starts only with this much leg left after it and its gap

    def validate(self) -> None:
        if not self.maneuvers:
            raise ScenarioError("the identification sequence needs at least one maneuver")
        for m in self.maneuvers:
            m.validate()
        for name in ("settle_s", "gap_s", "margin_s"):
            v = getattr(self, name)
            if not (0.0 <= v <= 60.0):
                raise ScenarioError(f"{name} must be within 0-60 s, got {v!r}")


@dataclass(frozen=True)
class Flown:
    """A maneuver as flown: which one, when, and whether a turn cut it."""

    axis: str
    kind: str
    amplitude: float
    pulse_s: float
    t_start_s: float
    t_end_s: float
    completed: bool


class Excitation:
    """The sequencer: call ``update`` every simulation step with the autopilot's command."""

    def __init__(self, cfg: ExcitationConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self._next = 0  # index into the cycle
        self._leg_start: float | None = None
        self._free_at = 0.0  # earliest start of the next maneuver
        self._active: tuple[Maneuver, float] | None = None
        self.flown: list[Flown] = []

    def update(self, t_s: float, straight: bool, leg_left_s: float, u_cmd: list[float]) -> list[float]:
        """``u_cmd`` with the maneuver's input added. ``straight``: the autopilot is on a
        straight segment; ``leg_left_s``: time to its end at the present ground speed."""
        if not straight:
            if self._active is not None:
                self._finish(t_s, completed=False)
            self._leg_start = None
            return u_cmd
        if self._leg_start is None:
            self._leg_start = t_s
            self._free_at = max(self._free_at, t_s + self.cfg.settle_s)
        if self._active is None and t_s >= self._free_at:
            m = self.cfg.maneuvers[self._next]
            if leg_left_s >= m.duration_s + self.cfg.gap_s + self.cfg.margin_s:
                self._active = (m, t_s)
        if self._active is None:
            return u_cmd
        m, t0 = self._active
        if t_s - t0 >= m.duration_s:
            self._finish(t_s, completed=True)
            return u_cmd
        out = list(u_cmd)
        out[AXES[m.axis]] += m.value(t_s - t0)
        return out

    def _finish(self, t_s: float, completed: bool) -> None:
        assert self._active is not None
        m, t0 = self._active
        self.flown.append(Flown(m.axis, m.kind, m.amplitude, m.pulse_s, t0, t_s, completed))
        self._active = None
        self._free_at = t_s + self.cfg.gap_s
        if completed:
            self._next = (self._next + 1) % len(self.cfg.maneuvers)

    def sidecar(self) -> dict[str, object]:
        """The truth sidecar's ``excitation`` entry: the sequence and every maneuver flown."""
        return {
            "injected": "added to the autopilot's surface and throttle command (after the rate loops)",
            "settle_s": self.cfg.settle_s,
            "gap_s": self.cfg.gap_s,
            "cycle": [asdict(m) for m in self.cfg.maneuvers],
            "flown": [asdict(f) for f in self.flown],
        }
