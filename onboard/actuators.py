"""The actuator map: autopilot outputs (PWM or normalized) <-> the model's inputs u = [dT, da, de, dr].

One implementation for every side: the runtime reads the inputs from the outputs with it
(onboard.measurement), offline_synth's airframe writes it into the gain file's metadata
(``actuator_mapping``) and sitl makes its outputs with it, so the mixing and its inverse cannot
drift apart. numpy and the standard library only.

Conventions (the MTD's, docs/airframe-schema.md): +dT more thrust (0..1); +de trailing edge
down (nose-down moment); +da right aileron down (left-roll moment); +dr nose-left moment.

A surface j (one servo, or several outputs driven together) deflects s_j (rad, in its own
positive sense) by its mix row: s_j = m_ja da + m_je de + m_jr dr. Its outputs carry
    PWM = pwm_center + sign_j s_j / max_j * (pwm_max - pwm_min) / 2       (clipped to the range)
so ``max_j`` is the surface's deflection at full command (PWM at pwm_max or pwm_min); a
normalized output (-1..1, PX4 actuator_servos) is sign_j s_j / max_j. Motors: dT = the mean of
the throttle outputs, 0..1 over pwm_min..pwm_max (normalized: 0..1 as given).

Reading outputs back (un-mixing): s_j from each surface's outputs (their mean), then the
least-squares inputs u = W s with W = pinv(M) over the inputs some surface moves (an input no
surface moves reads 0). W M = I whenever the mix separates the inputs, which the map checks, so
a V-tail's ruddervators give back the de and dr they were mixed from.

Two forms of the JSON mapping (both in gain files of schema 3; schema 1 and 2 have only the first):

- the v2 form: ``aileron``, ``elevator``, ``rudder``, ``throttle`` (output lists, 1-based),
  ``pwm_min_us``, ``pwm_center_us``, ``pwm_max_us``, one ``surface_max_rad`` and a sign per
  surface input (``aileron_sign``...): one surface per input, unit mix;
- the surfaces form: ``throttle``, the three PWM numbers and ``surfaces``, a list of
  ``{"name", "outputs", "max_rad", "sign", "mix": {"aileron", "elevator", "rudder"}}``.

Maps the v2 form can say (one surface per input, unit mix, one limit) are written in it, so the
MTD's gain metadata is what it was; the arithmetic of such maps is the v2 runtime's, to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The surface inputs, in the order of u[1:] (da, de, dr).
SURFACE_INPUTS: tuple[str, str, str] = ("aileron", "elevator", "rudder")
MAX_SURFACES = 16
MAX_OUTPUT = 255
_V2_NUM_KEYS = ("aileron_sign", "elevator_sign", "rudder_sign", "pwm_min_us", "pwm_max_us",
                "pwm_center_us", "surface_max_rad")  # fmt: skip

Inputs = tuple[float, float, float, float]
FloatSeq = Sequence[float] | np.ndarray


class MappingError(ValueError):
    """A malformed actuator mapping; the message starts with ``actuator_mapping``."""


@dataclass(frozen=True)
class Surface:
    """One control surface: its outputs (1-based, driven together), its deflection at full
    command (rad), the PWM sign (+1: above pwm_center is +s) and its mix row (da, de, dr)."""

    name: str
    outputs: tuple[int, ...]
    max_rad: float
    sign: float
    mix: tuple[float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "outputs": list(self.outputs),
            "max_rad": self.max_rad,
            "sign": self.sign,
            "mix": {k: v for k, v in zip(SURFACE_INPUTS, self.mix, strict=True) if v != 0.0},
        }


def _is_num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _outputs(v: object, what: str) -> tuple[int, ...]:
    if not (
        isinstance(v, list | tuple)
        and v
        and all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= MAX_OUTPUT for c in v)
    ):
        raise MappingError(f"actuator_mapping {what} must be a non-empty list of channels 1..{MAX_OUTPUT}")
    return tuple(int(c) for c in v)


def _mix3(values: Iterable[float]) -> tuple[float, float, float]:
    a, e, r = values
    return (a, e, r)


def _unmix(surfaces: Sequence[Surface]) -> tuple[tuple[float, ...], ...]:
    """W (3 x n_surfaces): least-squares inverse of the mix over the inputs that are moved."""
    M = np.array([s.mix for s in surfaces], dtype=float)
    used = [k for k in range(3) if np.any(M[:, k] != 0.0)]
    W = np.zeros((3, len(surfaces)))
    for j, k in enumerate(used):  # each moved input must add a direction to the mix
        if np.linalg.matrix_rank(M[:, used[: j + 1]]) <= j:
            before = ", ".join(SURFACE_INPUTS[i] for i in used[:j])
            raise MappingError(
                f"actuator_mapping 'surfaces' cannot un-mix {SURFACE_INPUTS[k]}: its "
                f"mix column is a combination of {before}'s"
            )
    if used:
        W[used, :] = np.linalg.pinv(M[:, used])
    return tuple(tuple(float(v) for v in row) for row in W)


@dataclass(frozen=True)
class InputMap:
    """The typed actuator map (see the module docstring). Construction checks what every form
    needs (PWM order, positive limits, a mix that un-mixes); ``strict`` adds what the surfaces
    form needs too (signs +-1, each output driving one thing)."""

    throttle: tuple[int, ...]
    pwm_min_us: float
    pwm_max_us: float
    pwm_center_us: float
    surfaces: tuple[Surface, ...]
    _W: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _simple: bool = field(init=False, repr=False, compare=False)
    _plan: tuple[tuple[int, ...], float, float] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.pwm_min_us < self.pwm_center_us < self.pwm_max_us:
            raise MappingError("actuator_mapping needs pwm_min_us < pwm_center_us < pwm_max_us")
        if not 1 <= len(self.surfaces) <= MAX_SURFACES:
            raise MappingError(f"actuator_mapping 'surfaces' must list 1..{MAX_SURFACES} surfaces")
        for s in self.surfaces:
            if not (s.max_rad > 0 and math.isfinite(s.max_rad)):
                raise MappingError(f"actuator_mapping surface '{s.name}' max_rad must be positive")
            if not any(s.mix):
                raise MappingError(f"actuator_mapping surface '{s.name}' mixes no input")
        object.__setattr__(self, "_W", _unmix(self.surfaces))
        # one surface per input with a unit mix: the v2 arithmetic, input by input
        simple = len(self.surfaces) == 3 and all(
            s.mix == tuple(1.0 if k == i else 0.0 for k in range(3)) for i, s in enumerate(self.surfaces)
        )
        object.__setattr__(self, "_simple", simple)
        one = simple and len(self.throttle) == 1 and all(len(s.outputs) == 1 for s in self.surfaces)
        plan = None
        if one:  # the common map: one output each (indices 0-based: throttle, aileron, elevator, rudder)
            idx = (self.throttle[0] - 1, *(s.outputs[0] - 1 for s in self.surfaces))
            plan = (idx, 0.5 * (self.pwm_max_us - self.pwm_min_us), self.pwm_max_us - self.pwm_min_us)
        object.__setattr__(self, "_plan", plan)

    def strict(self) -> InputMap:
        """Self, after the surfaces form's checks: signs +-1, no output driving two things."""
        seen: dict[int, str] = {c: "throttle" for c in self.throttle}
        for s in self.surfaces:
            if s.sign not in (1.0, -1.0):
                raise MappingError(f"actuator_mapping surface '{s.name}' sign must be 1.0 or -1.0")
            for c in s.outputs:
                if c in seen:
                    raise MappingError(
                        f"actuator_mapping output {c} drives both {seen[c]} and surface '{s.name}'"
                    )
                seen[c] = f"surface '{s.name}'"
        return self

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, m: Mapping[str, Any]) -> InputMap:
        """From either JSON form; MappingError names the first bad key."""
        if not isinstance(m, Mapping) or not m:
            raise MappingError("actuator_mapping must be a non-empty object")
        if "surfaces" not in m:
            for k in ("throttle", *SURFACE_INPUTS):
                _outputs(m.get(k), f"'{k}'")
            for k in _V2_NUM_KEYS:
                if not _is_num(m.get(k)):
                    raise MappingError(f"actuator_mapping '{k}' must be a finite number")
            if not m["pwm_min_us"] < m["pwm_center_us"] < m["pwm_max_us"]:
                raise MappingError("actuator_mapping needs pwm_min_us < pwm_center_us < pwm_max_us")
            if not m["surface_max_rad"] > 0:
                raise MappingError("actuator_mapping 'surface_max_rad' must be positive")
            surfaces = tuple(
                Surface(k, _outputs(m[k], f"'{k}'"), float(m["surface_max_rad"]),
                        float(m[f"{k}_sign"]), _mix3(1.0 if j == i else 0.0 for j in range(3)))
                for i, k in enumerate(SURFACE_INPUTS)
            )  # fmt: skip
            return cls(_outputs(m["throttle"], "'throttle'"), float(m["pwm_min_us"]),
                       float(m["pwm_max_us"]), float(m["pwm_center_us"]), surfaces)  # fmt: skip
        throttle = _outputs(m.get("throttle"), "'throttle'")
        for k in ("pwm_min_us", "pwm_max_us", "pwm_center_us"):
            if not _is_num(m.get(k)):
                raise MappingError(f"actuator_mapping '{k}' must be a finite number")
        raw = m["surfaces"]
        if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_SURFACES:
            raise MappingError(f"actuator_mapping 'surfaces' must be a list of 1..{MAX_SURFACES} objects")
        listed: list[Surface] = []
        for j, s in enumerate(raw):
            if not isinstance(s, Mapping):
                raise MappingError(f"actuator_mapping surfaces[{j}] must be an object")
            name = s.get("name", f"surface{j + 1}")
            if not isinstance(name, str) or not name or len(name) > 64:
                raise MappingError(f"actuator_mapping surfaces[{j}] 'name' must be a short string")
            for k in ("max_rad", "sign"):
                if not _is_num(s.get(k)):
                    raise MappingError(f"actuator_mapping surface '{name}' '{k}' must be a finite number")
            mix = s.get("mix")
            if (
                not isinstance(mix, Mapping)
                or not set(mix) <= set(SURFACE_INPUTS)
                or not all(_is_num(v) for v in mix.values())
            ):
                raise MappingError(
                    f"actuator_mapping surface '{name}' 'mix' must map some of "
                    f"{', '.join(SURFACE_INPUTS)} to finite numbers"
                )
            listed.append(
                Surface(
                    name,
                    _outputs(s.get("outputs"), f"surface '{name}' 'outputs'"),
                    float(s["max_rad"]),
                    float(s["sign"]),
                    _mix3(float(mix.get(k, 0.0)) for k in SURFACE_INPUTS),
                )
            )
        return cls(throttle, float(m["pwm_min_us"]), float(m["pwm_max_us"]),
                   float(m["pwm_center_us"]), tuple(listed)).strict()  # fmt: skip

    @property
    def v2_expressible(self) -> bool:
        """One surface per input, unit mix, one limit: the v2 form says it exactly."""
        return self._simple and len({s.max_rad for s in self.surfaces}) == 1

    def to_mapping(self) -> dict[str, Any]:
        """The JSON mapping: the v2 form when it can say the map, the surfaces form otherwise."""
        if self.v2_expressible:
            a, e, r = self.surfaces
            return {
                "aileron": list(a.outputs), "elevator": list(e.outputs), "rudder": list(r.outputs),
                "throttle": list(self.throttle), "pwm_min_us": self.pwm_min_us,
                "pwm_max_us": self.pwm_max_us, "pwm_center_us": self.pwm_center_us,
                "surface_max_rad": a.max_rad, "aileron_sign": a.sign, "elevator_sign": e.sign,
                "rudder_sign": r.sign,
            }  # fmt: skip
        return {
            "throttle": list(self.throttle), "pwm_min_us": self.pwm_min_us,
            "pwm_max_us": self.pwm_max_us, "pwm_center_us": self.pwm_center_us,
            "surfaces": [s.to_dict() for s in self.surfaces],
        }  # fmt: skip

    # -- sizes and limits ------------------------------------------------------------------
    @property
    def n_outputs(self) -> int:
        return max((*self.throttle, *(c for s in self.surfaces for c in s.outputs)))

    @property
    def unmix_matrix(self) -> np.ndarray:
        """W (3 x n_surfaces): (da, de, dr) = W s."""
        return np.array(self._W)

    @property
    def mix_matrix(self) -> np.ndarray:
        """M (n_surfaces x 3): s = M (da, de, dr)."""
        return np.array([s.mix for s in self.surfaces])

    def input_limits_rad(self) -> tuple[float, float, float]:
        """The largest |da|, |de|, |dr| each alone can reach (the others at 0), from the limits."""
        out = []
        for k in range(3):
            lims = [s.max_rad / abs(s.mix[k]) for s in self.surfaces if s.mix[k] != 0.0]
            out.append(min(lims) if lims else 0.0)
        return out[0], out[1], out[2]

    def deflections(self, u: FloatSeq) -> tuple[float, ...]:
        """Each surface's deflection s = M (da, de, dr) (rad)."""
        return tuple(s.mix[0] * u[1] + s.mix[1] * u[2] + s.mix[2] * u[3] for s in self.surfaces)

    def limit_surfaces(self, u: FloatSeq, cap_rad: float = math.inf) -> tuple[float, float, float]:
        """(da, de, dr) after every surface is held within min(its max_rad, cap_rad): for one
        surface per input an input clip; with mixing the clipped deflections un-mixed."""
        if self._simple:
            out = []
            for i, s in enumerate(self.surfaces, start=1):
                lim = min(s.max_rad, cap_rad)
                out.append(min(max(u[i], -lim), lim))
            return out[0], out[1], out[2]
        s_clip = [min(max(d, -min(s.max_rad, cap_rad)), min(s.max_rad, cap_rad))
                  for d, s in zip(self.deflections(u), self.surfaces, strict=True)]  # fmt: skip
        W = self._W
        da, de, dr = (sum(w * d for w, d in zip(row, s_clip, strict=True)) for row in W)
        return da, de, dr

    # -- outputs <-> inputs ----------------------------------------------------------------
    def pwm_of(self, u: FloatSeq) -> np.ndarray:
        """u = [dT, da, de, dr] -> PWM of outputs 1..n_outputs (unused outputs at pwm_min)."""
        out = np.full(self.n_outputs, self.pwm_min_us)
        span = self.pwm_max_us - self.pwm_min_us
        half = 0.5 * span
        for c in self.throttle:
            out[c - 1] = self.pwm_min_us + float(u[0]) * span
        if self._simple:
            defl: Sequence[float] = [float(u[1]), float(u[2]), float(u[3])]
        else:
            defl = self.deflections([float(v) for v in u])
        for s, rad in zip(self.surfaces, defl, strict=True):
            for c in s.outputs:
                out[c - 1] = self.pwm_center_us + s.sign * rad / s.max_rad * half
        return np.clip(out, self.pwm_min_us, self.pwm_max_us)

    def inputs_of(self, out: FloatSeq, normalized: bool) -> Inputs | None:
        """Outputs (index 0 is output 1; PWM in us, or normalized) -> u = [dT, da, de, dr];
        None when ``out`` does not reach the highest mapped output."""
        if self.n_outputs > len(out):
            return None
        pmin, pmax, pc = self.pwm_min_us, self.pwm_max_us, self.pwm_center_us
        plan = self._plan
        if plan is not None and not normalized:
            # one output each (the common mapping): the loop below, in line (0 + x: its sum)
            (it, ia, ie, ir), half, span = plan
            a, e, r = self.surfaces
            return (
                ((0 + out[it]) - pmin) / span,
                ((0 + out[ia]) - pc) / half * a.max_rad * a.sign,
                ((0 + out[ie]) - pc) / half * e.max_rad * e.sign,
                ((0 + out[ir]) - pc) / half * r.max_rad * r.sign,
            )
        means = []  # of the throttle and each surface's outputs: sum(...) / len(...)
        for ch in (self.throttle, *(s.outputs for s in self.surfaces)):
            total: float = 0  # an int, as sum() starts
            for c in ch:
                total += out[c - 1]
            means.append(total / len(ch))
        if normalized:  # surfaces -1..1, motors 0..1 (PX4 actuator_servos / _motors)
            thr = means[0]
            surf = [mean * s.max_rad * s.sign for mean, s in zip(means[1:], self.surfaces, strict=True)]
        else:
            half = 0.5 * (pmax - pmin)
            thr = (means[0] - pmin) / (pmax - pmin)
            surf = [(mean - pc) / half * s.max_rad * s.sign
                    for mean, s in zip(means[1:], self.surfaces, strict=True)]  # fmt: skip
        if self._simple:
            return (thr, surf[0], surf[1], surf[2])
        W = self._W
        da, de, dr = (sum(w * d for w, d in zip(row, surf, strict=True)) for row in W)
        return (thr, da, de, dr)


def mapping_problem(m: object) -> str | None:
    """The first problem of a JSON actuator mapping (either form), or None."""
    if not isinstance(m, Mapping):
        return "metadata key 'actuator_mapping' must be a non-empty object"
    try:
        InputMap.from_mapping(m)
    except MappingError as exc:
        return str(exc)
    return None
