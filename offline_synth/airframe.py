"""Airframe file (TOML) -> typed, validated `Airframe`.

The file format: docs/airframe-schema.md (every key, unit, frame, sign and default), with the
shipped MTD file `offline_synth/data/mtd.toml` as the schema-1 example. Schema 1 is Table 5's
model; schema 2 (issue #15 item 1) adds Beard & McLain's coefficients and the terms JSBSim's
small UAVs need, propulsion models, the thrust line and the per-surface actuator map with
mixing. Every field is checked; an error names the file, the key and the reason
(`AirframeError`).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from offline_synth.errors import AirframeError
from onboard.gain_file import InputMap, MappingError, Surface

#: The 23 aerodynamic coefficients of Eq. (11), in the order of Table 5 (airframe schema 1).
TABLE5_NAMES: tuple[str, ...] = (
    "CX0", "CXa", "CXa2", "CXde",
    "CZ0", "CZa", "CZq",
    "Cm0", "Cma", "Cmq", "Cmde",
    "CYb", "CYp", "CYr", "CYda", "CYdr",
    "Clb", "Clp", "Clda",
    "Cnb", "Cnr", "Cnda", "Cndr",
)  # fmt: skip
#: Beyond Table 5 (airframe schema 2, issue #15 item 1; docs/airframe-schema.md): Beard &
#: McLain's small fixed-wing set (Small Unmanned Aircraft, ch. 4, lift and drag in stability
#: axes) and the terms JSBSim's small UAVs need. Absent ones are 0: the MTD's model.
EXTRA_NAMES: tuple[str, ...] = (
    "CXq", "CZde",
    "CL0", "CLa", "CLq", "CLde",
    "CD0", "CDa", "CDa2", "CDq", "CDde", "CDb2",
    "CY0", "Cl0", "Clr", "Cldr", "Cn0", "Cnp",
    "Cmad",
)  # fmt: skip
#: theta: every coefficient, Table 5's first (so theta[:23] is the paper's vector).
COEFFICIENT_NAMES: tuple[str, ...] = TABLE5_NAMES + EXTRA_NAMES
FAMILIES = ("gaussian", "uniform")
SCHEMA_VERSION = 2
READS_SCHEMAS = (1, 2)
PROPULSION_MODELS = ("linear_ct_j", "propeller", "electric", "thrust_table")


@dataclass(frozen=True)
class Coefficient:
    """One aerodynamic coefficient: mean, 1-sigma and distribution family.

    For `uniform`, the support is mean +- sqrt(3) * std (same mean and variance). `declared`:
    the file gives it (an absent one is 0 and certain, and `sample_theta` draws nothing for it).
    """

    name: str
    mean: float
    std: float
    family: str
    declared: bool = True


@dataclass(frozen=True)
class Propulsion:
    """The propulsion model (docs/airframe-schema.md; the equations in offline_synth.dynamics).

    linear_ct_j (the MTD): n = dT max_rev_per_s, C_T(J) = ct0 (1 - J/j0);
    propeller: n = dT max_rev_per_s (a constant-speed-ratio motor), C_T(J) = sum ct[k] J^k,
      torque from C_P(J) = sum cp[k] J^k (k <= 2);
    electric: a constant-power motor, shaft power dT max_power_W per propeller, n from
      rho n^3 D^5 C_P(J) = P, thrust from C_T(J);
    thrust_table: T(dT, u_r) per propeller, bilinear in the table (linear beyond its edges).
    All: n_props equal propellers at one throttle, the thrust line pitched up by
    thrust_angle_rad through thrust_offset_m (body frame from the CG), the propellers' torque
    reacting on the airframe about the thrust line against their spin (+1: clockwise seen from
    behind; 0: none, e.g. counter-rotating pairs).
    """

    model: str
    n_props: int
    diameter_m: float
    ct0: float = 0.0
    j0: float = math.inf
    max_rev_per_s: float = 0.0
    ct: tuple[float, ...] = ()
    cp: tuple[float, ...] = ()
    max_power_W: float = 0.0
    table_throttle: tuple[float, ...] = ()
    table_airspeed_mps: tuple[float, ...] = ()
    table_thrust_N: tuple[tuple[float, ...], ...] = ()
    table_torque_Nm: tuple[tuple[float, ...], ...] = ()
    thrust_angle_rad: float = 0.0
    thrust_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spin: float = 0.0

    @property
    def has_torque(self) -> bool:
        return self.spin != 0.0 and (bool(self.cp) or bool(self.table_torque_Nm))

    @property
    def along_body_x(self) -> bool:
        """Thrust along body x through the CG, no torque: the MTD's propulsion geometry."""
        return self.thrust_angle_rad == 0.0 and not any(self.thrust_offset_m) and not self.has_torque


@dataclass(frozen=True)
class ActuatorMap(InputMap):
    """Which autopilot outputs (1-based) drive each input, and the PWM <-> input maps
    (onboard.actuators.InputMap: the runtime's own map, so the two cannot differ)."""

    @property
    def surface_max_rad(self) -> float:
        """The largest surface deflection at full command (each surface has its own)."""
        return max(s.max_rad for s in self.surfaces)

    def _unit(self, k: int) -> tuple[int, ...]:
        return tuple(c for s in self.surfaces if s.mix == tuple(float(i == k) for i in range(3))
                     for c in s.outputs)  # fmt: skip

    @property
    def aileron(self) -> tuple[int, ...]:
        """Outputs of the surfaces that move with delta_a alone (a mixed surface is not listed)."""
        return self._unit(0)

    @property
    def elevator(self) -> tuple[int, ...]:
        return self._unit(1)

    @property
    def rudder(self) -> tuple[int, ...]:
        return self._unit(2)

    def pwm_to_inputs(self, pwm_us: Sequence[float]) -> np.ndarray:
        """PWM of outputs 1..n (index 0 is output 1) -> u = [dT, da, de, dr] (1, rad)."""
        u = self.inputs_of(pwm_us, False)
        if u is None:
            raise ValueError(f"{len(pwm_us)} outputs do not reach output {self.n_outputs}")
        return np.array(u)

    def inputs_to_pwm(self, u: Sequence[float]) -> np.ndarray:
        """u = [dT, da, de, dr] -> PWM of outputs 1..n_outputs (unused outputs at pwm_min)."""
        return self.pwm_of(u)

    def to_dict(self) -> dict[str, Any]:
        """The gain file's ``actuator_mapping`` (the v2 form when it can say the map)."""
        return self.to_mapping()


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
    coefficients: tuple[Coefficient, ...]  # in COEFFICIENT_NAMES order, every one
    propulsion: Propulsion
    actuators: ActuatorMap
    trim: TrimCondition
    source: str  # path of the file, or "builtin:mtd"
    sha256: str  # of the file's bytes
    schema: int = SCHEMA_VERSION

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
        """One draw of all coefficients from their (independent) distributions.

        One standard normal per declared coefficient, in schema order, then the uniform ones
        redrawn: for the MTD the 23 of Table 5, so the draws are what they were before the
        schema grew. An undeclared coefficient stays at its mean (0, sigma 0).
        """
        theta = self.theta_mean
        idx = np.array([i for i, c in enumerate(self.coefficients) if c.declared], dtype=int)
        mean, std = theta[idx], self.theta_std[idx]
        z = rng.standard_normal(mean.size)
        uni = np.array([self.coefficients[i].family == "uniform" for i in idx], dtype=bool)
        z[uni] = rng.uniform(-math.sqrt(3.0), math.sqrt(3.0), int(uni.sum()))
        theta[idx] = mean + std * z
        return theta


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

    def has(self, name: str) -> bool:
        return name in self.table

    def numbers(self, name: str, lo: int, hi: int) -> tuple[float, ...]:
        """A list of lo..hi finite numbers."""
        value = self.raw(name)
        if not isinstance(value, list) or not lo <= len(value) <= hi or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
        ):
            raise self.fail(name, f"expected a list of {lo}..{hi} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def grid(self, name: str, rows: int, cols: int) -> tuple[tuple[float, ...], ...]:
        value = self.raw(name)
        if not isinstance(value, list) or len(value) != rows:
            raise self.fail(name, f"expected {rows} rows (one per throttle), got {value!r:.60}")
        out = []
        for row in value:
            if not isinstance(row, list) or len(row) != cols or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in row
            ):
                raise self.fail(name, f"each row must hold {cols} finite numbers (one per airspeed)")
            out.append(tuple(float(v) for v in row))
        return tuple(out)

    def only(self, known: Sequence[str], schema: int) -> None:
        """Refuse keys this table does not have (schema 2; schema 1 ignored extra keys)."""
        if schema < 2:
            return
        unknown = sorted(set(self.table) - set(known))
        if unknown:
            raise self.fail(unknown[0], f"unknown key (known here: {', '.join(known)})")


def _coefficient(table: _Reader, name: str, schema: int) -> Coefficient:
    if schema >= 2 and not isinstance(table.table[name], Mapping):  # CLde = 0.3: a certain mean
        return Coefficient(name=name, mean=table.number(name), std=0.0, family="gaussian")
    c = table.sub(name)
    if schema < 2:
        return Coefficient(name=name, mean=c.number("mean"), std=c.number("std", nonneg=True),
                           family=c.string("family", FAMILIES))  # fmt: skip
    c.only(("mean", "std", "family"), schema)
    return Coefficient(
        name=name,
        mean=c.number("mean"),
        std=c.number("std", nonneg=True) if c.has("std") else 0.0,
        family=c.string("family", FAMILIES) if c.has("family") else "gaussian",
    )


def _coefficients(r: _Reader, schema: int) -> tuple[Coefficient, ...]:
    """Schema 1: Table 5's 23, each required; schema 2: any of COEFFICIENT_NAMES, absent = 0."""
    table = r.sub("coefficients")
    known = TABLE5_NAMES if schema < 2 else COEFFICIENT_NAMES
    unknown = sorted(set(table.table) - set(known))
    if unknown:
        extra = "; schema = 2 knows the rest of docs/airframe-schema.md" if schema < 2 else ""
        raise table.fail(unknown[0], f"unknown coefficient (known: {', '.join(known)}{extra})")
    out = []
    for name in COEFFICIENT_NAMES:
        if schema < 2 and name not in TABLE5_NAMES:
            out.append(Coefficient(name=name, mean=0.0, std=0.0, family="gaussian", declared=False))
        elif schema >= 2 and name not in table.table:
            out.append(Coefficient(name=name, mean=0.0, std=0.0, family="gaussian", declared=False))
        else:
            out.append(_coefficient(table, name, schema))
    return tuple(out)


def _inertia(m: _Reader, schema: int) -> np.ndarray:
    ixx = m.number("Ixx_kg_m2", positive=True)
    iyy = m.number("Iyy_kg_m2", positive=True)
    izz = m.number("Izz_kg_m2", positive=True)
    ixz = m.number("Ixz_kg_m2") if schema < 2 or m.has("Ixz_kg_m2") else 0.0
    tensor = np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])
    if np.min(np.linalg.eigvalsh(tensor)) <= 0.0:
        raise m.fail("Ixz_kg_m2", "inertia tensor is not positive definite")
    return tensor


_PROP_COMMON = ("model", "n_props", "thrust_angle_rad", "thrust_offset_m", "spin")
_PROP_KEYS = {
    "linear_ct_j": ("diameter_m", "ct0", "j0", "max_rev_per_s"),
    "propeller": ("diameter_m", "max_rev_per_s", "ct", "cp"),
    "electric": ("diameter_m", "max_power_W", "ct", "cp"),
    "thrust_table": ("throttle", "airspeed_mps", "thrust_N", "torque_Nm"),
}


def _ascending(p: _Reader, name: str) -> tuple[float, ...]:
    v = p.numbers(name, 2, 64)
    if any(b <= a for a, b in itertools.pairwise(v)):
        raise p.fail(name, "must be strictly increasing")
    return v


def _propulsion(p: _Reader, schema: int) -> Propulsion:
    model = p.string("model", PROPULSION_MODELS if schema >= 2 else ("linear_ct_j",))
    p.only((*_PROP_COMMON, *_PROP_KEYS[model]), schema)
    kw: dict[str, Any] = {"model": model}
    kw["n_props"] = p.integer("n_props", positive=True) if schema < 2 or p.has("n_props") else 1
    if schema >= 2:
        if p.has("thrust_angle_rad"):
            kw["thrust_angle_rad"] = p.number("thrust_angle_rad")
            if abs(kw["thrust_angle_rad"]) > 0.5:
                raise p.fail("thrust_angle_rad", "must be within +-0.5 rad")
        if p.has("thrust_offset_m"):
            off = p.numbers("thrust_offset_m", 3, 3)
            kw["thrust_offset_m"] = (off[0], off[1], off[2])
        if p.has("spin"):
            kw["spin"] = p.number("spin")
            if kw["spin"] not in (-1.0, 0.0, 1.0):
                raise p.fail("spin", "must be 1 (clockwise seen from behind), -1 or 0 (no torque)")
    if model == "thrust_table":
        thr, air = _ascending(p, "throttle"), _ascending(p, "airspeed_mps")
        kw.update(diameter_m=0.0, table_throttle=thr, table_airspeed_mps=air,
                  table_thrust_N=p.grid("thrust_N", len(thr), len(air)))  # fmt: skip
        if p.has("torque_Nm"):
            kw["table_torque_Nm"] = p.grid("torque_Nm", len(thr), len(air))
        return _with_torque(p, Propulsion(**kw))
    kw["diameter_m"] = p.number("diameter_m", positive=True)
    if model == "linear_ct_j":
        kw.update(ct0=p.number("ct0", positive=True), j0=p.number("j0", positive=True),
                  max_rev_per_s=p.number("max_rev_per_s", positive=True))  # fmt: skip
        return _with_torque(p, Propulsion(**kw))
    kw["ct"] = p.numbers("ct", 1, 3)
    if model == "propeller":
        kw["max_rev_per_s"] = p.number("max_rev_per_s", positive=True)
        kw["cp"] = p.numbers("cp", 1, 3) if p.has("cp") else ()
    else:
        kw["max_power_W"] = p.number("max_power_W", positive=True)
        kw["cp"] = p.numbers("cp", 1, 3)
        if kw["cp"][0] <= 0.0:
            raise p.fail("cp", "cp[0] (the static power coefficient) must be > 0")
    return _with_torque(p, Propulsion(**kw))


def _with_torque(p: _Reader, prop: Propulsion) -> Propulsion:
    if prop.spin != 0.0 and not prop.has_torque:
        need = {"thrust_table": "torque_Nm", "linear_ct_j": "another model (propeller: cp)"}
        raise p.fail("spin", f"propeller torque needs {need.get(prop.model, 'the power coefficients cp')}")
    return prop


_ACT_V2 = ("aileron", "elevator", "rudder", "throttle", "pwm_min_us", "pwm_max_us", "pwm_center_us",
           "surface_max_rad", "aileron_sign", "elevator_sign", "rudder_sign")  # fmt: skip
_ACT_LIMITS = ("aileron_max_rad", "elevator_max_rad", "rudder_max_rad")
_SURFACE_KEYS = ("name", "outputs", "max_rad", "sign", "mix")


def _actuators(a: _Reader, schema: int) -> ActuatorMap:
    """Schema 1: the v2 form. Schema 2 also: per-input limits, or [[actuators.surface]] tables."""
    pwm = {}
    for k, default in (("pwm_min_us", 1000.0), ("pwm_max_us", 2000.0), ("pwm_center_us", 1500.0)):
        pwm[k] = a.number(k, positive=True) if schema < 2 or a.has(k) else default
    if not pwm["pwm_min_us"] < pwm["pwm_center_us"] < pwm["pwm_max_us"]:
        raise a.fail("pwm_center_us", "need pwm_min_us < pwm_center_us < pwm_max_us")
    throttle = a.channels("throttle")
    surfaces: list[Surface] = []
    if schema >= 2 and a.has("surface"):
        a.only(("throttle", "pwm_min_us", "pwm_max_us", "pwm_center_us", "surface"), schema)
        raw = a.raw("surface")
        if not isinstance(raw, list) or not raw or not all(isinstance(t, Mapping) for t in raw):
            raise a.fail("surface", "expected [[actuators.surface]] tables")
        for j, t in enumerate(raw):
            s = _Reader(a.path, t, f"{a.key('surface')}[{j}].")
            s.only(_SURFACE_KEYS, schema)
            mix = s.sub("mix")
            mix.only(("aileron", "elevator", "rudder"), schema)
            surfaces.append(Surface(
                name=s.string("name") if s.has("name") else f"surface{j + 1}",
                outputs=s.channels("outputs"),
                max_rad=s.number("max_rad", positive=True),
                sign=s.number("sign") if s.has("sign") else 1.0,
                mix=tuple(mix.number(k) if mix.has(k) else 0.0 for k in ("aileron", "elevator", "rudder")),  # type: ignore[arg-type]
            ))  # fmt: skip
    else:
        a.only((*_ACT_V2, *_ACT_LIMITS), schema)
        smax = a.number("surface_max_rad", positive=True)
        for i, k in enumerate(("aileron", "elevator", "rudder")):
            sign = a.number(f"{k}_sign") if schema < 2 or a.has(f"{k}_sign") else 1.0
            if abs(sign) != 1.0:
                raise a.fail(f"{k}_sign", "must be 1.0 or -1.0")
            lim = a.number(f"{k}_max_rad", positive=True) if schema >= 2 and a.has(f"{k}_max_rad") else smax
            surfaces.append(Surface(k, a.channels(k), lim, sign, tuple(float(j == i) for j in range(3))))  # type: ignore[arg-type]
    try:
        amap = ActuatorMap(throttle, pwm["pwm_min_us"], pwm["pwm_max_us"], pwm["pwm_center_us"],
                           tuple(surfaces))  # fmt: skip
        return amap.strict() if schema >= 2 else amap  # type: ignore[return-value]
    except MappingError as exc:
        raise a.fail("surface" if a.has("surface") else "throttle",
                     str(exc).removeprefix("actuator_mapping ")) from None


def parse_airframe(text: str, source: str, sha256: str) -> Airframe:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(source, "<file>", f"not valid TOML: {exc}") from None
    r = _Reader(source, data)
    schema = r.integer("schema", positive=True)
    if schema not in READS_SCHEMAS:
        raise r.fail("schema", f"unsupported schema {schema} (this version reads "
                               f"{', '.join(map(str, READS_SCHEMAS))})")  # fmt: skip
    r.only(("schema", "name", "description", "mass_properties", "geometry", "coefficients",
            "propulsion", "actuators", "trim"), schema)  # fmt: skip
    m, g, p, a, t = r.sub("mass_properties"), r.sub("geometry"), r.sub("propulsion"), \
        r.sub("actuators"), r.sub("trim")  # fmt: skip
    m.only(("mass_kg", "Ixx_kg_m2", "Iyy_kg_m2", "Izz_kg_m2", "Ixz_kg_m2"), schema)
    g.only(("chord_m", "span_m", "area_m2"), schema)
    t.only(("airspeed_mps", "rho_kg_m3", "flight_path_rad", "gravity_mps2"), schema)
    trim = TrimCondition(
        airspeed_mps=t.number("airspeed_mps", positive=True),
        rho_kg_m3=t.number("rho_kg_m3", positive=True),
        flight_path_rad=t.number("flight_path_rad") if schema < 2 or t.has("flight_path_rad") else 0.0,
        gravity_mps2=t.number("gravity_mps2", positive=True) if schema < 2 or t.has("gravity_mps2")
        else 9.80665,
    )  # fmt: skip
    if abs(trim.flight_path_rad) > 0.5:
        raise t.fail("flight_path_rad", "must be within +-0.5 rad")
    return Airframe(
        name=r.string("name"),
        description=str(data.get("description", "")),
        mass_kg=m.number("mass_kg", positive=True),
        inertia_kg_m2=_inertia(m, schema),
        chord_m=g.number("chord_m", positive=True),
        span_m=g.number("span_m", positive=True),
        area_m2=g.number("area_m2", positive=True),
        coefficients=_coefficients(r, schema),
        propulsion=_propulsion(p, schema),
        actuators=_actuators(a, schema),
        trim=trim,
        source=source,
        sha256=sha256,
        schema=schema,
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
