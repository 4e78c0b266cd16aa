"""The windgpc inputs of a JSBSim aircraft, its surfaces, and the default PWM map.

windgpc's inputs are u = (delta_T, delta_a, delta_e, delta_r) with the MTD's signs
(offline_synth/data/mtd.toml, `[actuators]`): +delta_e trailing edge down (nose down),
+delta_a right aileron down (a left-roll moment), +delta_r a nose-left moment, delta_T in 0..1.

A JSBSim model of the OpenFlightSim layout names its surfaces `AilL`, `AilR`, `Elev`, `Rud`,
`RudevL`, `RudevR` (ruddervators), `FlapL`, `FlapR`; a positive surface deflection is trailing
edge down for ailerons, elevator and ruddervators and nose-left for the rudder (the models'
own aero derivatives, offline_synth/data/jsbsim/PROVENANCE.md "Effectors"). So each surface's deflection is a
fixed mix of (delta_a, delta_e, delta_r), `SURFACE_MIX` below:

    AilR = delta_a,  AilL = -delta_a,  Elev = delta_e,  Rud = delta_r,
    RudevL = delta_e + delta_r,  RudevR = delta_e - delta_r,  flaps held at 0,

and back, by least squares over the mixed surfaces (the pseudo-inverse of that mix):
delta_a = (AilR - AilL)/2, delta_e = Elev or (RudevL + RudevR)/2, delta_r = Rud or
(RudevL - RudevR)/2.

The PWM map (`default_pwm_map`, issue #15): the MTD's AERT channel order, aileron on output
1, elevator 2, rudder 3, throttle 4 (and 5 for a second motor); a V-tail puts its left
ruddervator on 2 and its right one on 3, each carrying delta_e +- delta_r. PWM 1000..2000 us;
a surface channel is 1500 us +- 500 us over the full deflection limit read from the model's
actuator (`clipto`), above 1500 us for a positive value in the signs above; throttle 0..1 over
1000..2000 us. `PwmMap.to_dict()` is what the truth sidecar records.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

#: Surface name -> its deflection per (delta_a, delta_e, delta_r), radian per radian.
SURFACE_MIX: dict[str, tuple[float, float, float]] = {
    "AilL": (-1.0, 0.0, 0.0),
    "AilR": (1.0, 0.0, 0.0),
    "Elev": (0.0, 1.0, 0.0),
    "Rud": (0.0, 0.0, 1.0),
    "RudevL": (0.0, 1.0, 1.0),
    "RudevR": (0.0, 1.0, -1.0),
    "FlapL": (0.0, 0.0, 0.0),
    "FlapR": (0.0, 0.0, 0.0),
}
PWM_MIN_US, PWM_MAX_US, PWM_CENTER_US = 1000.0, 2000.0, 1500.0


@dataclass(frozen=True)
class PwmChannel:
    """One autopilot output: PWM = center + half * (mix . u) / limit_rad (a surface), or
    pwm_min + (pwm_max - pwm_min) * u[0] (a motor). `mix` weighs u = (dT, da, de, dr)."""

    output: int  # 1-based autopilot output
    name: str  # aileron | elevator | rudder | ruddervator_left | ruddervator_right | motor
    mix: tuple[float, float, float, float]
    limit_rad: float  # full deflection at +-500 us (a surface); 0 for a motor
    surfaces: tuple[str, ...]  # the JSBSim surfaces it drives (empty for a motor)


@dataclass(frozen=True)
class PwmMap:
    """Outputs 1..n of an aircraft, PWM range and centre (us)."""

    channels: tuple[PwmChannel, ...]
    pwm_min_us: float = PWM_MIN_US
    pwm_max_us: float = PWM_MAX_US
    pwm_center_us: float = PWM_CENTER_US

    @property
    def n_outputs(self) -> int:
        return max(c.output for c in self.channels)

    def pwm(self, u: Sequence[float]) -> tuple[float, ...]:
        """u = (dT, da, de, dr) -> PWM of outputs 1..n_outputs (unused ones at pwm_min), clipped."""
        out = [self.pwm_min_us] * self.n_outputs
        half = 0.5 * (self.pwm_max_us - self.pwm_min_us)
        for c in self.channels:
            v = c.mix[0] * u[0] + c.mix[1] * u[1] + c.mix[2] * u[2] + c.mix[3] * u[3]
            if c.limit_rad > 0:
                p = self.pwm_center_us + half * v / c.limit_rad
            else:
                p = self.pwm_min_us + (self.pwm_max_us - self.pwm_min_us) * v
            out[c.output - 1] = min(max(p, self.pwm_min_us), self.pwm_max_us)
        return tuple(out)

    def to_dict(self) -> dict[str, Any]:
        return {
            "order": "AERT (MTD): aileron 1, elevator 2, rudder 3, throttle 4, second motor 5",
            "pwm_min_us": self.pwm_min_us,
            "pwm_max_us": self.pwm_max_us,
            "pwm_center_us": self.pwm_center_us,
            "signs": "above center: +delta_e trailing edge down (nose down), +delta_a right "
            "aileron down (left roll), +delta_r nose left; ruddervators: trailing edge down",
            "channels": [
                {
                    "output": c.output,
                    "name": c.name,
                    "mix_dT_da_de_dr": list(c.mix),
                    "limit_rad": c.limit_rad,
                    "surfaces": list(c.surfaces),
                }
                for c in self.channels
            ],
        }


def default_pwm_map(surface_limits_rad: dict[str, float], n_motors: int) -> PwmMap:
    """The AERT map (module docstring) for surfaces {name: symmetric limit (rad)}."""
    names = set(surface_limits_rad)
    ail = tuple(s for s in ("AilL", "AilR") if s in names)
    ch: list[PwmChannel] = []
    if ail:
        ch.append(PwmChannel(1, "aileron", (0.0, 1.0, 0.0, 0.0),
                             min(surface_limits_rad[s] for s in ail), ail))  # fmt: skip
    if {"RudevL", "RudevR"} <= names:
        ch.append(PwmChannel(2, "ruddervator_left", (0.0, 0.0, 1.0, 1.0),
                             surface_limits_rad["RudevL"], ("RudevL",)))  # fmt: skip
        ch.append(PwmChannel(3, "ruddervator_right", (0.0, 0.0, 1.0, -1.0),
                             surface_limits_rad["RudevR"], ("RudevR",)))  # fmt: skip
    else:
        if "Elev" in names:
            ch.append(PwmChannel(2, "elevator", (0.0, 0.0, 1.0, 0.0), surface_limits_rad["Elev"], ("Elev",)))
        if "Rud" in names:
            ch.append(PwmChannel(3, "rudder", (0.0, 0.0, 0.0, 1.0), surface_limits_rad["Rud"], ("Rud",)))
    for k in range(max(n_motors, 1)):
        ch.append(PwmChannel(4 + k, "motor", (1.0, 0.0, 0.0, 0.0), 0.0, ()))
    return PwmMap(tuple(ch))
