"""Typed configuration of ``python -m onboard``: frozen dataclasses, loaded from a TOML file.

The file holds the same settings as the command-line flags; a flag given on the command
line overrides the file. Every key is optional; unknown keys and values of the wrong type
are errors (one line naming the key, exit status 2). Relative paths in a file are taken
relative to the file's directory (so a systemd unit can point at ``/etc/windgpc/onboard.toml``
holding ``gain = "mtd_gpc_va.npz"``); relative paths on the command line relative to the
working directory. Layout (see ``deploy/onboard.example.toml``)::

    gain = "/etc/windgpc/mtd_gpc_va.npz"  # default: the shipped MTD gPC gain (with airspeed)
    gain_key = ""                         # refuse gains not signed with this key (synth --sign-key):
                                          # a key file (32 bytes / 64 hex digits) or 64 hex digits
    gain_max_mb = 512.0                   # cap on the gain file's uncompressed size (MB)
    fallback_gain = ""                    # no-airspeed gain beside an airspeed gain; default: the
                                          # gain's companion (X_va.npz -> X.npz); "none": no fallback
    duration_s = 0                        # run: stop after this many seconds (0 = run until stopped)
    summary_json = ""                     # write the end-of-run summary as JSON here
    status_interval_s = 0                 # run: print rates/rows to stderr every N s (0 = never)

    [link]          # run only
    connect = "udpin:127.0.0.1:14540"     # udpin:/udpout:/tcp:HOST:PORT, /dev/ttyACM0[:BAUD]
    via = "pymavlink"                     # or "mavsdk"
    sysid = 1                             # our own MAVLink ids (HEARTBEAT, requests)
    compid = 191
    outage_after_s = 2.0                  # no data this long (wall clock): one invalid row per
                                          # step ("link: no data for 2.0 s"); 0 = never

    [input]         # which input is trusted (issue #17)
    target_sysid = 0                      # the vehicle's MAVLink sysid (0: the first fixed-wing autopilot)
    target_compid = 0                     # its compid (0: that system's first autopilot)
    require_signing_key = ""              # read only frames signed with this key (64 hex digits / key file)

    [streams]       # run only: SET_MESSAGE_INTERVAL requests (0 = do not request)
    attitude_hz = 50.0
    local_position_hz = 30.0
    servo_output_hz = 10.0
    vfr_hud_hz = 10.0                     # airspeed; requested only when the gain measures it
    heartbeat_hz = 1.0
    request = true

    [output]
    csv = "est.csv"                       # "-" = stdout
    jsonl = ""
    wind_cov = "udpout:127.0.0.1:14550"
    wind_cov_sysid = 1
    wind_cov_compid = 191
    wind_cov_signing_key = ""             # MAVLink2 signing: 64 hex digits or a key file (32 bytes / hex)
    wind_cov_link_id = 0                  # signing link id (0..255)
    rerun = ""                            # FILE.rrd | spawn | connect | connect=URL | serve
    fsync = false

    [queues]
    intake_batches = 256                  # I/O -> estimator (batches = datagrams / reads)
    sink_rows = 1024                      # estimator -> each network/rerun sink

    [estimator]     # each key optional; absent = the estimator's default (shown); ranges:
                    # ESTIMATOR_RANGES below (outside: one line naming key, value, range; exit 2)
    stale_periods = 4.0
    min_stale_s = 0.1
    reboot_jump_s = 1.0
    max_gap_s = 5.0
    max_bank_deg = 15.0
    max_yaw_rate_dps = 6.0
    max_pitch_dev_deg = 15.0
    max_heading_dev_deg = 20.0
    min_speed_fraction = 0.6
    settle_s = 0.5
    min_rate_fraction = 0.5               # a stream below this fraction of its requested (live) or
                                          # established (logs) rate makes the step invalid; (0, 0.9];
                                          # it clears at (1 + f) / 2 (0.75 for 0.5)
    max_link_fault_fraction = 0.1         # more duplicated/reordered samples than this: invalid
                                          # (1 = accept a deliberately redundant, duplicating link)
    rate_window_s = 0.5                   # shortest window of both checks (onboard/stream_health.py)
    heading_residual = true               # take the second-order motion of a heading off the
                                          # segment's out of the position perturbation (README)
    airspeed_stuck_s = 3.0                # with a fallback gain: airspeed within resolution this
    airspeed_resolution_mps = 0.05        # long while groundspeed / throttle move: stuck
    airspeed_wind_margin_mps = 6.0        # airspeed vs |v_ground - wind| further: implausible
    airspeed_recover_s = 5.0              # airspeed good this long: back to the airspeed gain
    airspeed_blend_s = 2.0                # a switch whose estimates differ > 0.3 m/s blends this long
    converged_sigma_h_mps = 1.0           # a row is valid only when its total horizontal 1-sigma is
                                          # below this ("converging: ..." rows otherwise; issue #14)
    convergence_gate = true               # false: no such gate (rows valid as soon as the filter runs)
    prior_wind_sigma_mps = 10.0           # 1-sigma of the unknown wind at the start (per axis)
    floor_h_mps = 0.021                   # the total covariance's empirical terms (onboard/error_cov.py):
    floor_h_per_turb = 0.036              # model-error floor a_h, b_h, a_v, b_v and transient
    floor_v_mps = 0.019                   # inflation; the defaults shown are the MTD's; a gain
    floor_v_per_turb = 0.44               # carrying its own (extra["uncertainty_terms"],
    transient_inflation_h = 1.5           # bench/uncertainty_fit.py) uses them unless a key here
    transient_inflation_v = 0.38          # is set (each key wins on its own; 0 allowed)
    consistency_check = true              # false: no model-consistency verdict (issue #18)
    consistency_window_s = 20.0           # the windowed NIS's window of straight-flight time
    consistency_invalidate = true         # false: a mismatch is reported, its rows stay valid
    nis_bound_attitude = 6.0              # windowed mean NIS above which a group is a mismatch
    nis_bound_rates = 42.0                # (onboard/consistency.py; 0: the group is not judged)
    nis_bound_airspeed = 5.0
    nis_bound_position = 0.0              # 0: reported, not judged (the default: README)
    actuator_check = true                 # false: no paired tests of the actuator map (issue #18)
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from onboard.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    from onboard.estimator import EstimatorConfig

    _D = TypeVar("_D", bound=DataclassInstance)

VIA_CHOICES = ("pymavlink", "mavsdk")


@dataclass(frozen=True)
class LinkConfig:
    """The live link: URL, library, and our own MAVLink ids (companion computer)."""

    connect: str | None = None
    via: str = "pymavlink"
    sysid: int = 1
    compid: int = 191
    outage_after_s: float = 2.0  # no data this long (wall clock): invalid "link" rows; 0: never


@dataclass(frozen=True)
class InputConfig:
    """Which MAVLink input is trusted (issue #17): the vehicle (``target_sysid``/``target_compid``,
    0 = found: the first fixed-wing autopilot; compid 0 with a sysid: that system's first
    autopilot) and signing (``require_signing_key``: 64 hex digits or a key file; only frames
    signed with it are read, live and replay)."""

    target_sysid: int = 0
    target_compid: int = 0
    require_signing_key: str | None = None


@dataclass(frozen=True)
class StreamConfig:
    """Rates requested from the autopilot with SET_MESSAGE_INTERVAL (Hz; 0: not requested)."""

    attitude_hz: float = 50.0
    local_position_hz: float = 30.0
    servo_output_hz: float = 10.0
    heartbeat_hz: float = 1.0
    vfr_hud_hz: float = 10.0  # requested only when the gain measures the airspeed
    request: bool = True


@dataclass(frozen=True)
class OutputConfig:
    """Sinks. ``csv``/``jsonl``: a path or ``-`` (stdout); ``rerun``: ``FILE.rrd``, ``spawn``,
    ``connect``, ``connect=URL`` or ``serve``; ``wind_cov``: ``udpout:HOST:PORT``."""

    csv: str | None = None
    jsonl: str | None = None
    wind_cov: str | None = None
    wind_cov_sysid: int = 1
    wind_cov_compid: int = 191
    wind_cov_signing_key: str | None = None  # 64 hex digits or a key file; None: unsigned
    wind_cov_link_id: int = 0
    rerun: str | None = None
    fsync: bool = False


@dataclass(frozen=True)
class QueueConfig:
    """Queue bounds: batches between I/O and the estimator, rows per network/rerun sink."""

    intake_batches: int = 256
    sink_rows: int = 1024


@dataclass(frozen=True)
class EstimatorSettings:
    """User-facing estimator settings (angles in degrees); ``None`` keeps the estimator's
    own default (:class:`onboard.estimator.EstimatorConfig`, :class:`onboard.frames.EnvelopeConfig`)."""

    stale_periods: float | None = None
    min_stale_s: float | None = None
    reboot_jump_s: float | None = None
    max_gap_s: float | None = None
    max_bank_deg: float | None = None
    max_yaw_rate_dps: float | None = None
    max_pitch_dev_deg: float | None = None
    max_heading_dev_deg: float | None = None
    min_speed_fraction: float | None = None
    settle_s: float | None = None
    min_rate_fraction: float | None = None
    max_link_fault_fraction: float | None = None
    rate_window_s: float | None = None
    heading_residual: bool | None = None
    airspeed_stuck_s: float | None = None
    airspeed_resolution_mps: float | None = None
    airspeed_wind_margin_mps: float | None = None
    airspeed_recover_s: float | None = None
    airspeed_blend_s: float | None = None
    converged_sigma_h_mps: float | None = None
    convergence_gate: bool | None = None
    prior_wind_sigma_mps: float | None = None
    floor_h_mps: float | None = None
    floor_h_per_turb: float | None = None
    floor_v_mps: float | None = None
    floor_v_per_turb: float | None = None
    transient_inflation_h: float | None = None
    transient_inflation_v: float | None = None
    consistency_check: bool | None = None
    consistency_window_s: float | None = None
    consistency_invalidate: bool | None = None
    nis_bound_attitude: float | None = None
    nis_bound_rates: float | None = None
    nis_bound_airspeed: float | None = None
    nis_bound_position: float | None = None
    actuator_check: bool | None = None


@dataclass(frozen=True)
class OnboardConfig:
    """Everything ``replay`` and ``run`` need besides the log path."""

    gain: str | None = None
    gain_key: str | None = None  # refuse a gain without a valid HMAC signature with this key
    gain_max_mb: float = 512.0  # cap on a gain file's uncompressed size (MB)
    fallback_gain: str | None = None  # None: the gain's companion by name; "none": no fallback
    duration_s: float | None = None
    summary_json: str | None = None
    status_interval_s: float = 0.0
    link: LinkConfig = field(default_factory=LinkConfig)
    input: InputConfig = field(default_factory=InputConfig)
    streams: StreamConfig = field(default_factory=StreamConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    queues: QueueConfig = field(default_factory=QueueConfig)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)


#: The range (lo, hi] of each numeric [estimator] setting, with its unit (issue #17 item 8): a
#: value outside is a one-line error naming the key, the value and the range (exit 2). The
#: bounds are where a setting stops meaning what its name says (a bank limit beyond 90°, a
#: fraction above 1) or where a window would hold more than its bounded memory; a key not
#: listed must be > 0.
ESTIMATOR_RANGES: dict[str, tuple[float, float, str]] = {
    "stale_periods": (0.0, 100.0, ""),
    "min_stale_s": (0.0, 60.0, " s"),
    "reboot_jump_s": (0.0, 3600.0, " s"),
    "max_gap_s": (0.0, 3600.0, " s"),
    "max_bank_deg": (0.0, 90.0, " deg"),
    "max_yaw_rate_dps": (0.0, 360.0, " deg/s"),
    "max_pitch_dev_deg": (0.0, 90.0, " deg"),
    "max_heading_dev_deg": (0.0, 180.0, " deg"),
    "min_speed_fraction": (0.0, 1.0, ""),
    "settle_s": (0.0, 600.0, " s"),
    # the slow-stream limit; it clears at (1 + f) / 2 (onboard/stream_health.py): at most 0.9,
    # so that the hysteresis band (1 - f) / 2 stays >= 5 % of the rate
    "min_rate_fraction": (0.0, 0.9, ""),
    "max_link_fault_fraction": (0.0, 1.0, ""),
    "rate_window_s": (0.0, 60.0, " s"),
    "airspeed_stuck_s": (0.0, 600.0, " s"),
    "airspeed_resolution_mps": (0.0, 10.0, " m/s"),
    "airspeed_wind_margin_mps": (0.0, 100.0, " m/s"),
    "airspeed_recover_s": (0.0, 600.0, " s"),
    "airspeed_blend_s": (0.0, 60.0, " s"),
    "converged_sigma_h_mps": (0.0, 100.0, " m/s"),
    "prior_wind_sigma_mps": (0.0, 100.0, " m/s"),
    # the empirical terms (onboard.error_cov.TERM_LIMITS, the same caps as a gain's): 0 allowed
    "floor_h_mps": (-1e-9, 10.0, " m/s"),
    "floor_h_per_turb": (-1e-9, 10.0, ""),
    "floor_v_mps": (-1e-9, 10.0, " m/s"),
    "floor_v_per_turb": (-1e-9, 10.0, ""),
    "transient_inflation_h": (-1e-9, 100.0, ""),
    "transient_inflation_v": (-1e-9, 100.0, ""),
    "consistency_window_s": (5.0, 600.0, " s"),
    "nis_bound_attitude": (-1e-9, 1e9, ""),
    "nis_bound_rates": (-1e-9, 1e9, ""),
    "nis_bound_airspeed": (-1e-9, 1e9, ""),
    "nis_bound_position": (-1e-9, 1e9, ""),
}
#: The longest ``duration_s`` (s): a year.
MAX_DURATION_S = 31_536_000.0

_SECTIONS: dict[str, type[DataclassInstance]] = {
    "link": LinkConfig,
    "input": InputConfig,
    "streams": StreamConfig,
    "output": OutputConfig,
    "queues": QueueConfig,
    "estimator": EstimatorSettings,
}
# Keys holding file paths (resolved relative to the config file's directory).
_PATH_KEYS = {"gain", "summary_json", "output.csv", "output.jsonl"}


def _type_name(tp: object) -> str:
    s = str(tp)
    return {"float": "a number", "int": "an integer", "bool": "true or false"}.get(s, "a string")


def _coerce(key: str, value: object, tp: object) -> bool | int | float | str | None:
    """Check one TOML value against the field's annotation (a string under PEP 563)."""
    t = str(tp)
    base = t.replace(" | None", "")
    if value is None and "None" in t:
        return None
    if base == "bool":
        if isinstance(value, bool):
            return value
    elif base == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif base == "float":
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(float(value)):
                raise ConfigError(f"config key '{key}': must be finite, got {value!r}")
            return float(value)
    elif base == "str":
        if isinstance(value, str):
            return value if value or "None" not in t else None
    raise ConfigError(f"config key '{key}': expected {_type_name(base)}, got {value!r}")


def _build(cls: type[_D], data: Mapping[str, Any], prefix: str) -> _D:
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if k not in known:
            raise ConfigError(f"unknown config key '{key}'")
        if k in _SECTIONS and prefix == "":
            if not isinstance(v, dict):
                raise ConfigError(f"config key '{key}': expected a table [{k}]")
            kwargs[k] = _build(_SECTIONS[k], v, f"{k}.")
            continue
        if isinstance(v, dict):
            raise ConfigError(f"config key '{key}': expected a value, got a table")
        kwargs[k] = _coerce(key, v, known[k].type)
    return cls(**kwargs)


def _resolve_paths(cfg: OnboardConfig, base: Path) -> OnboardConfig:
    def fix(p: str | None) -> str | None:
        if p is None or p == "-" or os.path.isabs(p):
            return p
        return str(base / p)

    gk = cfg.gain_key
    if gk is not None and not _looks_hex_key(gk):
        gk = fix(gk)  # a key file
    out = replace(cfg, gain=fix(cfg.gain), summary_json=fix(cfg.summary_json), gain_key=gk)
    if out.fallback_gain not in (None, "", "none"):
        out = replace(out, fallback_gain=fix(out.fallback_gain))
    o = out.output
    rr = o.rerun
    if rr is not None and rr.endswith(".rrd"):
        rr = fix(rr)
    key = o.wind_cov_signing_key
    if key is not None and not _looks_hex_key(key):
        key = fix(key)  # a key file
    in_key = out.input.require_signing_key
    if in_key is not None and not _looks_hex_key(in_key):
        out = replace(out, input=replace(out.input, require_signing_key=fix(in_key)))  # a key file
    return replace(out, output=replace(o, csv=fix(o.csv), jsonl=fix(o.jsonl), rerun=rr,
                                       wind_cov_signing_key=key))


def _looks_hex_key(text: str) -> bool:
    t = text.strip()
    return len(t) == 64 and all(c in "0123456789abcdefABCDEF" for c in t)


def load_config(path: str | os.PathLike[str] | None) -> OnboardConfig:
    """Read a TOML config file (``None``: the defaults). Errors are one line, exit 2."""
    if path is None:
        return validate(OnboardConfig())
    p = Path(path)
    try:
        text = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config file {p}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"config file {p}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"config file {p}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p}: bad TOML: {exc}") from None
    try:
        cfg = _build(OnboardConfig, data, "")
    except ConfigError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None
    cfg = _resolve_paths(cfg, p.resolve().parent)
    try:
        return validate(cfg)
    except ConfigError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None


def with_overrides(cfg: OnboardConfig, overrides: Mapping[str, Any]) -> OnboardConfig:
    """Apply ``{"gain": ..., "output.csv": ..., "link.connect": ...}``; ``None`` values are
    skipped (flag not given). The result is validated."""
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if value is None:
            continue
        sec, _, name = key.rpartition(".")
        if sec:
            if sec not in _SECTIONS or name not in {f.name for f in fields(_SECTIONS[sec])}:
                raise ConfigError(f"unknown config key '{key}'")
            sections.setdefault(sec, {})[name] = value
        else:
            if name not in {f.name for f in fields(OnboardConfig)} or name in _SECTIONS:
                raise ConfigError(f"unknown config key '{key}'")
            top[name] = value
    for sec, vals in sections.items():
        top[sec] = replace(getattr(cfg, sec), **vals)
    return validate(replace(cfg, **top))


def validate(cfg: OnboardConfig) -> OnboardConfig:
    """Range checks, one line naming the key. Normalizes ``duration_s`` 0 to ``None``."""
    if cfg.link.via not in VIA_CHOICES:
        raise ConfigError(f"config key 'link.via': expected one of {', '.join(VIA_CHOICES)}, "
                          f"got {cfg.link.via!r}")
    for key in ("link.sysid", "output.wind_cov_sysid"):
        v = _get_int(cfg, key)
        if not 1 <= v <= 255:
            raise ConfigError(f"config key '{key}': must be in 1..255, got {v}")
    for key in ("input.target_sysid", "input.target_compid"):
        v = _get_int(cfg, key)
        if not 0 <= v <= 255:
            raise ConfigError(f"config key '{key}': must be in 0..255 (0: found), got {v}")
    for key in ("link.compid", "output.wind_cov_compid", "output.wind_cov_link_id"):
        v = _get_int(cfg, key)
        if not 0 <= v <= 255:
            raise ConfigError(f"config key '{key}': must be in 0..255, got {v}")
    for f in fields(StreamConfig):
        if f.name.endswith("_hz"):
            v = getattr(cfg.streams, f.name)
            if not 0 <= v <= 1000:
                raise ConfigError(f"config key 'streams.{f.name}': must be in 0..1000 Hz, got {v}")
    for key in ("queues.intake_batches", "queues.sink_rows"):
        v = _get_int(cfg, key)
        if not 1 <= v <= 1_000_000:
            raise ConfigError(f"config key '{key}': must be in 1..1000000, got {v}")
    for f in fields(EstimatorSettings):
        v = getattr(cfg.estimator, f.name)
        if v is None or isinstance(v, bool):
            continue
        lo, hi, unit = ESTIMATOR_RANGES.get(f.name, (0.0, math.inf, ""))
        if not lo < v <= hi:
            raise ConfigError(f"config key 'estimator.{f.name}': must be in ({lo:g}, {hi:g}]{unit}, got {v}")
    if cfg.duration_s is not None and not 0 <= cfg.duration_s <= MAX_DURATION_S:
        raise ConfigError(f"config key 'duration_s': must be in 0..{MAX_DURATION_S:g} s "
                          f"(0: until stopped), got {cfg.duration_s}")
    if not 0 < cfg.gain_max_mb <= 65536:
        raise ConfigError(f"config key 'gain_max_mb': must be in (0, 65536] MB, got {cfg.gain_max_mb}")
    if not 0 <= cfg.link.outage_after_s <= 3600:
        raise ConfigError(f"config key 'link.outage_after_s': must be in 0..3600 s (0: never), "
                          f"got {cfg.link.outage_after_s}")
    if not 0 <= cfg.status_interval_s <= 86400:
        raise ConfigError(f"config key 'status_interval_s': must be in 0..86400 s (0: never), "
                          f"got {cfg.status_interval_s}")
    if cfg.output.csv == "-" and cfg.output.jsonl == "-":
        raise ConfigError("config keys 'output.csv' and 'output.jsonl' cannot both be '-' (stdout)")
    rr = cfg.output.rerun
    if rr is not None and not (rr.endswith(".rrd") or rr in ("spawn", "connect", "serve")
                               or rr.startswith("connect=")):
        raise ConfigError(f"config key 'output.rerun': expected FILE.rrd, spawn, connect, "
                          f"connect=URL or serve, got {rr!r}")
    if cfg.duration_s == 0:
        cfg = replace(cfg, duration_s=None)
    return cfg


def _get_int(cfg: OnboardConfig, key: str) -> int:
    """The integer setting at dotted ``key`` (e.g. ``link.sysid``)."""
    obj: object = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    assert isinstance(obj, int)  # (_coerce made it so)
    return obj


def estimator_config(s: EstimatorSettings) -> EstimatorConfig:
    """The :class:`onboard.estimator.EstimatorConfig` for these settings (imported here,
    lazily, so that loading a config stays cheap)."""
    from onboard.estimator import EstimatorConfig
    from onboard.frames import EnvelopeConfig
    from onboard.stream_health import HealthConfig

    env_keys = {
        "max_bank_deg": ("max_bank_rad", math.radians),
        "max_yaw_rate_dps": ("max_yaw_rate_radps", math.radians),
        "max_pitch_dev_deg": ("max_pitch_dev_rad", math.radians),
        "max_heading_dev_deg": ("max_heading_dev_rad", math.radians),
        "min_speed_fraction": ("min_speed_fraction", float),
        "settle_s": ("settle_s", float),
    }
    health_keys = ("min_rate_fraction", "max_link_fault_fraction", "rate_window_s")
    unc_keys = ("converged_sigma_h_mps", "convergence_gate", "prior_wind_sigma_mps", "floor_h_mps",
                "floor_h_per_turb", "floor_v_mps", "floor_v_per_turb", "transient_inflation_h",
                "transient_inflation_v")  # fmt: skip
    con_keys = {"consistency_check": "enabled", "consistency_window_s": "window_s",
                "consistency_invalidate": "invalidate", "nis_bound_attitude": "bound_attitude",
                "nis_bound_rates": "bound_rates", "nis_bound_airspeed": "bound_airspeed",
                "nis_bound_position": "bound_position", "actuator_check": "actuator_check"}  # fmt: skip
    con_kw: dict[str, Any] = {}
    unc_kw: dict[str, Any] = {}
    env_kw: dict[str, float] = {}
    health_kw: dict[str, float] = {}
    est_kw: dict[str, Any] = {}
    for f in fields(EstimatorSettings):
        v = getattr(s, f.name)
        if v is None:
            continue
        if f.name in env_keys:
            name, conv = env_keys[f.name]
            env_kw[name] = conv(v)
        elif f.name in health_keys:
            health_kw[f.name] = float(v)
        elif f.name in unc_keys:
            unc_kw[f.name] = v
        elif f.name in con_keys:
            name = con_keys[f.name]
            con_kw[name] = v if isinstance(v, bool) else (float(v) if v > 0 or name == "window_s" else None)
        else:
            est_kw[f.name] = v if isinstance(v, bool) else float(v)
    from onboard.error_cov import UncertaintyConfig

    gate_on = unc_kw.pop("convergence_gate", True)
    unc = UncertaintyConfig()
    if "converged_sigma_h_mps" in unc_kw:
        unc = dataclasses.replace(unc, converged_sigma_h_mps=float(unc_kw["converged_sigma_h_mps"]))
    if "prior_wind_sigma_mps" in unc_kw:
        unc = dataclasses.replace(unc, prior_wind_sigma_mps=float(unc_kw["prior_wind_sigma_mps"]))
    if not gate_on:
        unc = dataclasses.replace(unc, converged_sigma_h_mps=None)
    from onboard.error_cov import TERM_NAMES

    terms: dict[str, Any] = {k: float(unc_kw[k]) for k in TERM_NAMES if k in unc_kw}
    if terms:  # the keys set here win over a gain's own terms (UncertaintyConfig.for_gain)
        unc = dataclasses.replace(unc, explicit=frozenset(terms), terms_source="config", **terms)
    from onboard.consistency import ConsistencyConfig

    con_kw["explicit"] = frozenset(k for k in con_kw if k.startswith("bound_"))
    return EstimatorConfig(envelope=EnvelopeConfig(**env_kw), health=HealthConfig(**health_kw),
                           uncertainty=unc, consistency=ConsistencyConfig(**con_kw), **est_kw)  # fmt: skip


def as_dict(cfg: OnboardConfig) -> dict[str, Any]:
    """Plain-dict view (for the summary / debugging)."""
    return dataclasses.asdict(cfg)
