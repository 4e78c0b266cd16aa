"""Airframe file (TOML) -> typed, validated `Airframe`.

The file format is documented by the shipped MTD file, `offline_synth/data/mtd.toml`. Every
field is checked; an error names the file, the key and the reason (`AirframeError`).
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from offline_synth.errors import AirframeError

#: Aerodynamic coefficients of Eq. (11), in the order of Table 5.
COEFFICIENT_NAMES: tuple[str, ...] = (
    "CX0", "CXa", "CXa2", "CXde",
    "CZ0", "CZa", "CZq",
    "Cm0", "Cma", "Cmq", "Cmde",
    "CYb", "CYp", "CYr", "CYda", "CYdr",
    "Clb", "Clp", "Clda",
    "Cnb", "Cnr", "Cnda", "Cndr",
)  # fmt: skip
FAMILIES = ("gaussian", "uniform")
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class Coefficient:
    """One aerodynamic coefficient of Table 5: mean, 1-sigma and distribution family.

    For `uniform`, the support is mean +- sqrt(3) * std (same mean and variance).
    """

    name: str
    mean: float
    std: float
    family: str


@dataclass(frozen=True)
class Propulsion:
    """Static twin-propeller model: T = n_props rho n^2 D^4 ct0 (1 - J/j0), J = u_r/(n D)."""

    model: str
    n_props: int
    diameter_m: float
    ct0: float
    j0: float
    max_rev_per_s: float


@dataclass(frozen=True)
class ActuatorMap:
    """Which autopilot outputs (1-based) drive each input, and the PWM <-> input maps."""

    aileron: tuple[int, ...]
    elevator: tuple[int, ...]
    rudder: tuple[int, ...]
    throttle: tuple[int, ...]
    pwm_min_us: float
    pwm_max_us: float
    pwm_center_us: float
    surface_max_rad: float
    aileron_sign: float
    elevator_sign: float
    rudder_sign: float

    @property
    def n_outputs(self) -> int:
        return max((*self.aileron, *self.elevator, *self.rudder, *self.throttle))

    def _surface(self, pwm: float, sign: float) -> float:
        half = 0.5 * (self.pwm_max_us - self.pwm_min_us)
        return sign * self.surface_max_rad * (pwm - self.pwm_center_us) / half

    def _surface_pwm(self, rad: float, sign: float) -> float:
        half = 0.5 * (self.pwm_max_us - self.pwm_min_us)
        return self.pwm_center_us + sign * rad / self.surface_max_rad * half

    def pwm_to_inputs(self, pwm_us: Sequence[float]) -> np.ndarray:
        """PWM of outputs 1..n (index 0 is output 1) -> u = [dT, da, de, dr] (1, rad)."""

        def mean(channels: tuple[int, ...]) -> float:
            return float(np.mean([pwm_us[c - 1] for c in channels]))

        span = self.pwm_max_us - self.pwm_min_us
        throttle = (mean(self.throttle) - self.pwm_min_us) / span
        return np.array(
            [
                throttle,
                self._surface(mean(self.aileron), self.aileron_sign),
                self._surface(mean(self.elevator), self.elevator_sign),
                self._surface(mean(self.rudder), self.rudder_sign),
            ]
        )

    def inputs_to_pwm(self, u: Sequence[float]) -> np.ndarray:
        """u = [dT, da, de, dr] -> PWM of outputs 1..n_outputs (unused outputs at pwm_min)."""
        out = np.full(self.n_outputs, self.pwm_min_us)
        span = self.pwm_max_us - self.pwm_min_us
        for c in self.throttle:
            out[c - 1] = self.pwm_min_us + float(u[0]) * span
        for c in self.aileron:
            out[c - 1] = self._surface_pwm(float(u[1]), self.aileron_sign)
        for c in self.elevator:
            out[c - 1] = self._surface_pwm(float(u[2]), self.elevator_sign)
        for c in self.rudder:
            out[c - 1] = self._surface_pwm(float(u[3]), self.rudder_sign)
        return np.clip(out, self.pwm_min_us, self.pwm_max_us)

    def to_dict(self) -> dict[str, Any]:
        return {
            "aileron": list(self.aileron),
            "elevator": list(self.elevator),
            "rudder": list(self.rudder),
            "throttle": list(self.throttle),
            "pwm_min_us": self.pwm_min_us,
            "pwm_max_us": self.pwm_max_us,
            "pwm_center_us": self.pwm_center_us,
            "surface_max_rad": self.surface_max_rad,
            "aileron_sign": self.aileron_sign,
            "elevator_sign": self.elevator_sign,
            "rudder_sign": self.rudder_sign,
        }


@dataclass(frozen=True)
class TrimCondition:
    """Straight flight at a given true airspeed, air density and flight-path angle."""

    airspeed_mps: float
    rho_kg_m3: float
    flight_path_rad: float
    gravity_mps2: float


@dataclass(frozen=True)
class Airframe:
    name: str
    description: str
    mass_kg: float
    inertia_kg_m2: np.ndarray  # 3x3 body-axis tensor at the CG, -Ixz off the diagonal
    chord_m: float
    span_m: float
    area_m2: float
    coefficients: tuple[Coefficient, ...]  # in COEFFICIENT_NAMES order
    propulsion: Propulsion
    actuators: ActuatorMap
    trim: TrimCondition
    source: str  # path of the file, or "builtin:mtd"
    sha256: str  # of the file's bytes

    @property
    def theta_mean(self) -> np.ndarray:
        return np.array([c.mean for c in self.coefficients])

    @property
    def theta_std(self) -> np.ndarray:
        return np.array([c.std for c in self.coefficients])

    @property
    def theta_family(self) -> tuple[str, ...]:
        return tuple(c.family for c in self.coefficients)

    def sample_theta(self, rng: np.random.Generator) -> np.ndarray:
        """One draw of all coefficients from their (independent) distributions."""
        mean, std = self.theta_mean, self.theta_std
        z = rng.standard_normal(mean.size)
        uni = np.array([f == "uniform" for f in self.theta_family])
        z[uni] = rng.uniform(-math.sqrt(3.0), math.sqrt(3.0), int(uni.sum()))
        return mean + std * z


# ---------------------------------------------------------------- loading and validation


class _Reader:
    """Typed access to a TOML table with errors that name the file and the dotted key."""

    def __init__(self, path: str, table: Mapping[str, Any], prefix: str = "") -> None:
        self.path, self.table, self.prefix = path, table, prefix

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def fail(self, name: str, reason: str) -> AirframeError:
        return AirframeError(self.path, self.key(name), reason)

    def sub(self, name: str) -> _Reader:
        value = self.table.get(name)
        if value is None:
            raise self.fail(name, "missing table")
        if not isinstance(value, Mapping):
            raise self.fail(name, f"expected a table, got {type(value).__name__}")
        return _Reader(self.path, value, f"{self.key(name)}.")

    def raw(self, name: str) -> object:
        """The value as TOML gave it (any TOML type): the typed readers below narrow it."""
        if name not in self.table:
            raise self.fail(name, "missing key")
        return self.table[name]

    def number(self, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(name, f"expected a number, got {type(value).__name__} {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(name, f"must be finite, got {x!r}")
        if positive and x <= 0.0:
            raise self.fail(name, f"must be > 0, got {x!r}")
        if nonneg and x < 0.0:
            raise self.fail(name, f"must be >= 0, got {x!r}")
        return x

    def integer(self, name: str, *, positive: bool = False) -> int:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, f"expected an integer, got {type(value).__name__} {value!r}")
        if positive and value <= 0:
            raise self.fail(name, f"must be > 0, got {value!r}")
        return int(value)

    def string(self, name: str, choices: Sequence[str] | None = None) -> str:
        value = self.raw(name)
        if not isinstance(value, str):
            raise self.fail(name, f"expected a string, got {type(value).__name__} {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(name, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def channels(self, name: str) -> tuple[int, ...]:
        value = self.raw(name)
        if (
            not isinstance(value, list)
            or not value
            or not all(isinstance(c, int) and not isinstance(c, bool) for c in value)
        ):
            raise self.fail(name, f"expected a non-empty list of output numbers, got {value!r}")
        if any(c < 1 or c > 16 for c in value):
            raise self.fail(name, f"output numbers are 1..16, got {value!r}")
        return tuple(value)


def _coefficients(r: _Reader) -> tuple[Coefficient, ...]:
    table = r.sub("coefficients")
    unknown = sorted(set(table.table) - set(COEFFICIENT_NAMES))
    if unknown:
        raise table.fail(unknown[0], f"unknown coefficient (known: {', '.join(COEFFICIENT_NAMES)})")
    out = []
    for name in COEFFICIENT_NAMES:
        c = table.sub(name)
        out.append(
            Coefficient(
                name=name,
                mean=c.number("mean"),
                std=c.number("std", nonneg=True),
                family=c.string("family", FAMILIES),
            )
        )
    return tuple(out)


def _inertia(m: _Reader) -> np.ndarray:
    ixx = m.number("Ixx_kg_m2", positive=True)
    iyy = m.number("Iyy_kg_m2", positive=True)
    izz = m.number("Izz_kg_m2", positive=True)
    ixz = m.number("Ixz_kg_m2")
    tensor = np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])
    if np.min(np.linalg.eigvalsh(tensor)) <= 0.0:
        raise m.fail("Ixz_kg_m2", "inertia tensor is not positive definite")
    return tensor


def parse_airframe(text: str, source: str, sha256: str) -> Airframe:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(source, "<file>", f"not valid TOML: {exc}") from None
    r = _Reader(source, data)
    schema = r.integer("schema", positive=True)
    if schema != SCHEMA_VERSION:
        raise r.fail("schema", f"unsupported schema {schema} (this version reads {SCHEMA_VERSION})")
    m, g, p, a, t = r.sub("mass_properties"), r.sub("geometry"), r.sub("propulsion"), \
        r.sub("actuators"), r.sub("trim")  # fmt: skip
    propulsion = Propulsion(
        model=p.string("model", ("linear_ct_j",)),
        n_props=p.integer("n_props", positive=True),
        diameter_m=p.number("diameter_m", positive=True),
        ct0=p.number("ct0", positive=True),
        j0=p.number("j0", positive=True),
        max_rev_per_s=p.number("max_rev_per_s", positive=True),
    )
    actuators = ActuatorMap(
        aileron=a.channels("aileron"),
        elevator=a.channels("elevator"),
        rudder=a.channels("rudder"),
        throttle=a.channels("throttle"),
        pwm_min_us=a.number("pwm_min_us", positive=True),
        pwm_max_us=a.number("pwm_max_us", positive=True),
        pwm_center_us=a.number("pwm_center_us", positive=True),
        surface_max_rad=a.number("surface_max_rad", positive=True),
        aileron_sign=a.number("aileron_sign"),
        elevator_sign=a.number("elevator_sign"),
        rudder_sign=a.number("rudder_sign"),
    )
    if not actuators.pwm_min_us < actuators.pwm_center_us < actuators.pwm_max_us:
        raise a.fail("pwm_center_us", "need pwm_min_us < pwm_center_us < pwm_max_us")
    for key in ("aileron_sign", "elevator_sign", "rudder_sign"):
        if abs(getattr(actuators, key)) != 1.0:
            raise a.fail(key, "must be 1.0 or -1.0")
    trim = TrimCondition(
        airspeed_mps=t.number("airspeed_mps", positive=True),
        rho_kg_m3=t.number("rho_kg_m3", positive=True),
        flight_path_rad=t.number("flight_path_rad"),
        gravity_mps2=t.number("gravity_mps2", positive=True),
    )
    if abs(trim.flight_path_rad) > 0.5:
        raise t.fail("flight_path_rad", "must be within +-0.5 rad")
    return Airframe(
        name=r.string("name"),
        description=str(data.get("description", "")),
        mass_kg=m.number("mass_kg", positive=True),
        inertia_kg_m2=_inertia(m),
        chord_m=g.number("chord_m", positive=True),
        span_m=g.number("span_m", positive=True),
        area_m2=g.number("area_m2", positive=True),
        coefficients=_coefficients(r),
        propulsion=propulsion,
        actuators=actuators,
        trim=trim,
        source=source,
        sha256=sha256,
    )


def load_airframe(path: str | Path | None = None) -> Airframe:
    """Read and validate an airframe file; `None` gives the shipped MTD airframe."""
    if path is None:
        raw = resources.files("offline_synth").joinpath("data/mtd.toml").read_bytes()
        source = "builtin:mtd"
    else:
        source = str(path)
        try:
            raw = Path(path).read_bytes()
        except OSError as exc:
            raise AirframeError(source, "<file>", exc.strerror or str(exc)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise AirframeError(source, "<file>", "not UTF-8 text") from None
    return parse_airframe(text, source, hashlib.sha256(raw).hexdigest())
