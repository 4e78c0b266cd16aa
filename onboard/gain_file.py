"""The gain file: the one contract between `offline_synth` (writer) and `onboard` (reader).

One compact ``.npz`` archive (``numpy.savez_compressed``), read with ``allow_pickle=False``.
It holds the discrete-time observer at the runtime rate and the maps from its state to the
gPC coefficients of the wind (issue #3 item 6):

=================  ==================  ====================================================
array              shape               meaning
=================  ==================  ====================================================
``Phi``            (n, n)              x⁺ = Φ x + Γ_u Δu + Γ_y Δy (discretized Eq. (42))
``Gamma_u``        (n, n_u)            input map (ZOH of 𝓑_A, less 𝕂𝓓 if D ≠ 0, Eq. (42))
``Gamma_y``        (n, n_y)            measurement map (ZOH of 𝕂 restricted to the real,
                                        zeroth-coefficient measurement channels)
``Z_map``          (3 N_p, n)          state → gPC coefficients of the mean wind, Eq. (41c)
                                        (M_z⁻¹ 𝓛 rows of the wind), *coefficient-major*:
                                        rows 3j..3j+2 are the track-frame x, y, z wind
                                        components of coefficient j
``norms``          (N_p,)              ⟨φ_j²⟩, Eq. (31c)
``multi_indices``  (N_p, n_ξ) int64    graded lexicographic multi-indices, Table 1
``x_trim``         (n_x,) = (12,)      rigid-body trim state (SI units, see state names)
``u_trim``         (n_u,) = (4,)       trim actuator input
``meta_json``      (k,) uint8          UTF-8 bytes of the JSON metadata (no pickle)
=================  ==================  ====================================================

The state is made of N_p coefficient blocks of ``block_size`` states each (Eq. (36b):
X = vec(x_PCᵀ), coefficient-major); ``wind_state_indices`` are the indices *within a block*
of the low-pass wind states ζ (Eq. (19)), which the runtime keeps across a segment change
while it zeroes the rigid-body perturbation states of every block.

A nominal filter (no ξ) is the same schema with N_p = 1, ``multi_indices`` of shape (1, 0)
and ``norms == [1.0]``.

Checksum: ``arrays_sha256`` in the metadata is the SHA-256 over every array except
``meta_json``, taken in sorted name order, each contributing
``name + "\\0" + dtype.str + "\\0" + repr(shape) + "\\0"`` (ASCII) followed by its C-order bytes.
Arrays are stored canonically as little-endian float64 (``<f8``), ``multi_indices`` as
``<i8`` and ``meta_json`` as ``|u1``.

Schema version 2 (issue #17 item 5) adds the member ``checksum`` (``|u1``, 64 ASCII hex
digits): SHA-256 of ``b"windgpc gain file v2\\0"`` followed by the raw ``meta_json`` bytes.
The metadata holds ``arrays_sha256``, so the checksum covers metadata and arrays. The
optional member ``signature`` (``|u1``, 64 hex digits) is HMAC-SHA-256 keyed with a 32-byte
key over the 64 ASCII hex digits of ``checksum`` (``synth --sign-key``; the runtime's
``--gain-key`` refuses a gain without a valid one). Version 1 files (no ``checksum``: their
metadata is not covered) are still read, with a one-line warning on stderr.

Schema version 3 (issue #15 item 1) widens ``actuator_mapping``: besides version 2's form (one
output list, one ``surface_max_rad`` and one sign per surface input) it may be the surfaces
form, a limit, sign, outputs and mix row per surface (V-tails, split ailerons, elevons) and
any number of motors: onboard.actuators, which is also what reads the outputs back into
u = [dT, da, de, dr]. The checksum, its prefix and the signature are version 2's. Maps the
version 2 form can say are written in it; version 2 files read and step exactly as before.

Schema version 4 (issue #19 item 4) is a reduced-order gain (offline_synth/reduce.py: balanced
truncation of a full gain): ``Phi`` (r, r), ``Gamma_u`` (r, n_u), ``Gamma_y`` (r, n_y) and ``Z_map``
(3 N_p, r) act on r states x_r, and two more members map them to the full gPC state and back:
``lift`` T (n, r), x ≈ T x_r, and ``project`` S (r, n), x_r = S x, S T = I. The metadata key
``reduced`` holds the order r, ``full_states`` n, the n Hankel singular values ``hsv`` and the
a-priori bound 2 Σ_{i>r} σ_i (gain_format.reduced_meta_problem); ``block_size``, ``norms`` and
the names stay the full gain's. ``GainFile.n_states`` is n (the state the runtime sees:
onboard.filter lifts and projects), ``n_filter_states`` r. Full gains are still written as 3.

Before anything is allocated the reader checks the zip directory (known member names,
sizes under ``max_bytes`` in total, compression ratio) and every member's ``.npy`` header
(dtype, shape, size) against the metadata; metadata JSON is limited in size and nesting
depth and checked for types. After reading: the checksums, finite values, shapes, and a
stable Φ (spectral radius < 1).

Errors are :class:`onboard.errors.GainFileError` with a one-line message
``gain file <path>: <reason>``.

This module imports numpy and the standard library only.

The container's names, size caps and low-level checks (zip directory, .npy headers,
metadata JSON, stability of Φ) are in onboard.gain_format; the names are re-exported here.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import hmac
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from onboard.actuators import InputMap, MappingError, Surface, mapping_problem
from onboard.errors import GainFileError
from onboard.gain_format import (
    ARRAY_NAMES,
    CHECKSUM_KEY,
    DEFAULT_MAX_MB,
    FLOAT_ARRAYS,
    INT_ARRAYS,
    MAX_COMPRESSION_RATIO,
    MAX_META_BYTES,
    MAX_META_DEPTH,
    META_KEY,
    N_WIND,
    REDUCED_ARRAYS,
    REDUCED_SCHEMA_VERSION,
    SCHEMA_VERSION,
    SIGNATURE_KEY,
    _check_schema,
    _directory,
    _fail,
    _header,
    _header_problem,
    _meta_type_problem,
    _one_line,
    _open_zip,
    _parse_meta,
    _read_member,
    _small_text,
    _stability_problem,
    _warn,
)
from onboard.keys import KEY_BYTES, load_key

__all__ = [
    "ARRAY_NAMES", "CHECKSUM_KEY", "DEFAULT_MAX_MB", "FLOAT_ARRAYS", "INT_ARRAYS", "KEY_BYTES",
    "MAX_COMPRESSION_RATIO", "MAX_META_BYTES", "MAX_META_DEPTH", "META_KEY", "N_WIND",
    "REDUCED_ARRAYS", "REDUCED_SCHEMA_VERSION", "SCHEMA_VERSION", "SIGNATURE_KEY", "GainFile",
    "GainMeta", "InputMap", "MappingError",
    "Surface", "arrays_sha256", "block_rigid_body_indices", "gain_signature",
    "graded_lex_multi_indices", "hermite_norms", "load_gain_key", "mapping_problem",
    "meta_checksum", "names_with_units", "read_gain_file", "synthetic_gain", "write_gain_file",
]  # fmt: skip


_CHECKSUM_PREFIX = b"windgpc gain file v2\0"


@dataclass(frozen=True)
class GainMeta:
    """Typed metadata of a gain file (stored as JSON inside the archive).

    Units are in the field names; names/units tuples are per state of ONE coefficient block
    (length ``block_size``), per input (n_u) and per measurement (n_y).
    """

    airframe_name: str
    airframe_sha256: str
    trim_airspeed_mps: float
    trim_rho_kgpm3: float
    heading_convention: str
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    measurement_names: tuple[str, ...]
    measurement_units: tuple[str, ...]
    actuator_mapping: Mapping[str, Any]
    uncertain_set: tuple[str, ...]
    basis_family: str
    order: int
    rate_hz: float
    gamma: float
    gamma_opt: float
    method: str
    formulation: str
    regularization: Mapping[str, Any]
    block_size: int
    wind_state_indices: tuple[int, ...]
    windgpc_version: str
    created_utc: str = ""
    """UTC ISO-8601 creation time; filled by :func:`write_gain_file` when empty."""
    arrays_sha256: str = ""
    """Filled by :func:`write_gain_file`; verified by :func:`read_gain_file`."""
    schema_version: int = SCHEMA_VERSION
    reduced: Mapping[str, Any] = field(default_factory=dict)
    """A reduced gain's order, full_states, hsv, bound (module docstring); empty: a full gain."""

    def __post_init__(self) -> None:
        for name in (
            "state_names", "state_units", "input_names", "input_units",
            "measurement_names", "measurement_units", "uncertain_set",
        ):
            object.__setattr__(self, name, tuple(str(s) for s in getattr(self, name)))
        object.__setattr__(
            self, "wind_state_indices", tuple(int(i) for i in self.wind_state_indices)
        )
        object.__setattr__(self, "actuator_mapping", dict(self.actuator_mapping))
        object.__setattr__(self, "regularization", dict(self.regularization))
        object.__setattr__(self, "reduced", dict(self.reduced))
        for name in ("trim_airspeed_mps", "trim_rho_kgpm3", "rate_hz", "gamma", "gamma_opt"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("order", "block_size", "schema_version"):
            object.__setattr__(self, name, int(getattr(self, name)))

    def to_json_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        if not d["reduced"]:  # a full gain's metadata is version 3's, byte for byte
            del d["reduced"]
        return d

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> GainMeta:
        """Build from the JSON dict; raises KeyError naming the first missing key.

        Unknown keys (from a newer writer of the same schema version) are ignored.
        """
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name in d:
                kwargs[f.name] = d[f.name]
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise KeyError(f.name)
        return cls(**kwargs)


def _ro_array(a: ArrayLike, dtype: type) -> NDArray[Any]:
    out: NDArray[Any] = np.array(a, dtype=dtype, order="C", copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class GainFile:
    """Contents of a gain file. Arrays are copied to read-only canonical dtypes.

    Construction validates every shape; a bad combination raises GainFileError.
    """

    Phi: NDArray[np.float64]
    Gamma_u: NDArray[np.float64]
    Gamma_y: NDArray[np.float64]
    Z_map: NDArray[np.float64]
    norms: NDArray[np.float64]
    multi_indices: NDArray[np.int64]
    x_trim: NDArray[np.float64]
    u_trim: NDArray[np.float64]
    meta: GainMeta
    extra: Mapping[str, Any] = field(default_factory=dict)
    lift: NDArray[np.float64] | None = None  # T (n, r) of a reduced gain (module docstring)
    project: NDArray[np.float64] | None = None  # S (r, n)

    def __post_init__(self) -> None:
        for name in FLOAT_ARRAYS + REDUCED_ARRAYS:
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _ro_array(getattr(self, name), np.float64))
        mi = np.asarray(self.multi_indices)
        if mi.ndim == 2 and mi.size == 0:
            mi = mi.astype(np.int64)
        object.__setattr__(self, "multi_indices", _ro_array(mi, np.int64))
        object.__setattr__(self, "extra", dict(self.extra))
        reason = _shape_problem(self)
        if reason is not None:
            raise GainFileError(f"inconsistent gain: {reason}")

    # -- sizes ---------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """The gPC state's size n (block_size · N_p): the state the runtime sees. A reduced gain
        steps fewer (n_filter_states) and lifts them to these (onboard.filter)."""
        return int(self.Phi.shape[0] if self.lift is None else self.lift.shape[0])

    @property
    def n_filter_states(self) -> int:
        """The states the filter steps: n, or a reduced gain's order r."""
        return int(self.Phi.shape[0])

    @property
    def is_reduced(self) -> bool:
        return self.lift is not None

    @property
    def n_u(self) -> int:
        return int(self.Gamma_u.shape[1])

    @property
    def n_y(self) -> int:
        return int(self.Gamma_y.shape[1])

    @property
    def n_p(self) -> int:
        """Number of gPC coefficients N_p, Eq. (33)."""
        return int(self.norms.shape[0])

    @property
    def n_xi(self) -> int:
        return int(self.multi_indices.shape[1])

    @property
    def is_nominal(self) -> bool:
        """True for a filter without ξ (N_p = 1): it reports no parameter variance."""
        return self.n_p == 1

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The stored arrays by name (read-only views), without the metadata."""
        names = ARRAY_NAMES + (REDUCED_ARRAYS if self.is_reduced else ())
        return {name: getattr(self, name) for name in names}


def _shape_problem(g: GainFile) -> str | None:
    """First shape/content inconsistency of a gain, or None."""
    if g.Phi.ndim != 2 or g.Phi.shape[0] != g.Phi.shape[1] or g.Phi.shape[0] == 0:
        return f"Phi must be square n×n, got shape {g.Phi.shape}"
    n = g.Phi.shape[0]
    for name in ("Gamma_u", "Gamma_y"):
        a = getattr(g, name)
        if a.ndim != 2 or a.shape[0] != n:
            return f"{name} must have {n} rows, got shape {a.shape}"
    if g.norms.ndim != 1 or g.norms.shape[0] == 0:
        return f"norms must be a non-empty vector, got shape {g.norms.shape}"
    n_p = g.norms.shape[0]
    if g.Z_map.shape != (N_WIND * n_p, n):
        return f"Z_map must have shape {(N_WIND * n_p, n)}, got {g.Z_map.shape}"
    if g.multi_indices.ndim != 2 or g.multi_indices.shape[0] != n_p:
        return f"multi_indices must have {n_p} rows, got shape {g.multi_indices.shape}"
    if g.x_trim.ndim != 1:
        return f"x_trim must be a vector, got shape {g.x_trim.shape}"
    if g.u_trim.shape != (g.Gamma_u.shape[1],):
        return f"u_trim must have shape {(g.Gamma_u.shape[1],)}, got {g.u_trim.shape}"
    for name in FLOAT_ARRAYS:
        if not np.isfinite(getattr(g, name)).all():
            return f"{name} has non-finite entries"
    if not (g.norms > 0).all():
        return "norms ⟨φ_j²⟩ must be positive"
    if (g.multi_indices < 0).any():
        return "multi_indices must be non-negative"
    m = g.meta
    n_full = g.n_states
    if m.block_size <= 0 or m.block_size * n_p != n_full:
        return f"block_size {m.block_size} × N_p {n_p} != n {n_full}"
    if (g.lift is None) != (g.project is None) or (g.lift is None) != (not m.reduced):
        return "a reduced gain needs lift, project and the metadata 'reduced' together"
    if g.lift is not None and g.project is not None:
        if g.lift.shape != (n_full, n) or g.project.shape != (n, n_full):
            return f"lift, project must be {(n_full, n)}, {(n, n_full)}: {g.lift.shape}, {g.project.shape}"
        said = (m.reduced.get("order"), m.reduced.get("full_states"))
        if said != (n, n_full):
            return f"metadata 'reduced' says order {said[0]!r} of {said[1]!r}, the arrays {n} of {n_full}"
        for name in REDUCED_ARRAYS:
            if not np.isfinite(getattr(g, name)).all():
                return f"{name} has non-finite entries"
        if float(np.abs(g.project @ g.lift - np.eye(n)).max()) > 1e-6:  # S T = I
            return "project @ lift is not the identity"
    if len(m.state_names) != m.block_size or len(m.state_units) != m.block_size:
        return f"state_names/state_units must have block_size={m.block_size} entries"
    if len(m.input_names) != g.Gamma_u.shape[1] or len(m.input_units) != g.Gamma_u.shape[1]:
        return f"input_names/input_units must have n_u={g.Gamma_u.shape[1]} entries"
    n_y = g.Gamma_y.shape[1]
    if len(m.measurement_names) != n_y or len(m.measurement_units) != n_y:
        return f"measurement_names/measurement_units must have n_y={n_y} entries"
    wi = m.wind_state_indices
    if any(i < 0 or i >= m.block_size for i in wi) or len(set(wi)) != len(wi):
        return f"wind_state_indices {list(wi)} must be distinct and in [0, {m.block_size})"
    if not (math.isfinite(m.rate_hz) and m.rate_hz > 0):
        return f"rate_hz must be positive, got {m.rate_hz}"
    return None


# -- checksum ------------------------------------------------------------------------------
def _canonical(name: str, a: ArrayLike) -> NDArray[Any]:
    dtype = "<i8" if name in INT_ARRAYS else "<f8"
    return np.ascontiguousarray(np.asarray(a).astype(dtype, copy=False))


def arrays_sha256(arrays: Mapping[str, ArrayLike]) -> str:
    """SHA-256 (hex) over arrays in sorted name order: name, dtype, shape, C-order bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == META_KEY:
            continue
        a = _canonical(name, arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape!r}\0".encode("ascii"))
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


# -- write -----------------------------------------------------------------------------------
def _now_utc_iso() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _json_default(obj: object) -> object:
    """numpy scalars and arrays in metadata become plain JSON numbers and lists."""
    if isinstance(obj, np.generic | np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-serializable")


def meta_checksum(meta_bytes: bytes) -> str:
    """Schema-2 checksum (hex): SHA-256 of the prefix and the raw ``meta_json`` bytes."""
    return hashlib.sha256(_CHECKSUM_PREFIX + meta_bytes).hexdigest()


def gain_signature(key: bytes, checksum_hex: str) -> str:
    """HMAC-SHA-256 (hex) of the checksum's 64 ASCII hex digits."""
    return hmac.new(key, checksum_hex.encode("ascii"), hashlib.sha256).hexdigest()


def load_gain_key(spec: str) -> bytes:
    """A gain signing key (onboard.keys.load_key: 64 hex digits, or a file of 32 raw bytes
    or 64 hex digits; the WIND_COV key formats). ConfigError (one line, exit 2) otherwise."""
    return load_key(spec, "gain key")


def write_gain_file(
    path: str | os.PathLike[str], gain: GainFile, sign_key: bytes | None = None
) -> GainFile:
    """Write ``gain`` to ``path`` atomically (temp file + rename, no ``.npz`` suffix added).

    Fills ``meta.arrays_sha256`` (always recomputed) and ``meta.created_utc`` (when empty),
    writes the schema-2 ``checksum`` member and, with ``sign_key`` (32 bytes), the
    ``signature`` member; returns the GainFile as written, so ``read_gain_file(path) ==
    returned`` field by field.
    """
    p = Path(path)
    arrays = {name: _canonical(name, a) for name, a in gain.arrays().items()}
    meta = dataclasses.replace(
        gain.meta,
        arrays_sha256=arrays_sha256(arrays),
        created_utc=gain.meta.created_utc or _now_utc_iso(),
        schema_version=REDUCED_SCHEMA_VERSION if gain.is_reduced else SCHEMA_VERSION,
    )
    doc = meta.to_json_dict()
    doc["extra"] = dict(gain.extra)
    try:
        text = json.dumps(
            doc, sort_keys=True, allow_nan=False, ensure_ascii=False, default=_json_default
        )
    except (TypeError, ValueError) as exc:
        raise GainFileError(f"gain file {p}: metadata is not JSON-serializable ({exc})") from exc
    meta_bytes = text.encode("utf-8")
    arrays[META_KEY] = np.frombuffer(meta_bytes, dtype=np.uint8)
    checksum = meta_checksum(meta_bytes)
    arrays[CHECKSUM_KEY] = np.frombuffer(checksum.encode("ascii"), dtype=np.uint8)
    if sign_key is not None:
        if len(sign_key) != KEY_BYTES:
            raise GainFileError(f"gain file {p}: signing key must be {KEY_BYTES} bytes")
        sig = gain_signature(sign_key, checksum)
        arrays[SIGNATURE_KEY] = np.frombuffer(sig.encode("ascii"), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent or ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a gain file is meant to be shared
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dataclasses.replace(gain, meta=meta)


def read_gain_file(
    path: str | os.PathLike[str],
    expect_airframe_sha256: str | None = None,
    expect_rate_hz: float | None = None,
    *,
    key: bytes | None = None,
    max_bytes: int | None = None,
) -> GainFile:
    """Read and verify a gain file.

    Order of checks (first failure wins): file exists; is a zip; directory (known members,
    total uncompressed size ≤ ``max_bytes``, default ``DEFAULT_MAX_MB``; compression ratio);
    metadata size, depth, JSON; schema version; metadata types and keys; every array
    present and its .npy header against the metadata; schema-2 checksum over the metadata;
    signature (when ``key`` is given); only then are the arrays read: SHA-256 of the arrays,
    finite values and shapes, stable Φ; then the caller's expectations (airframe hash, rate
    within 1e-9 relative). A version-1 file (metadata not covered) is read with a warning
    on stderr, and refused when ``key`` is given (it cannot be signed).
    """
    p = Path(path)
    cap = int(DEFAULT_MAX_MB * 1e6) if max_bytes is None else int(max_bytes)
    zf = _open_zip(p)
    with zf:
        members = _directory(p, zf, cap)
        if META_KEY not in members:
            raise _fail(p, f"missing array '{META_KEY}'")
        shape, dtype = _header(p, zf, members[META_KEY], META_KEY)
        if dtype != np.uint8 or len(shape) != 1:
            raise _fail(p, f"'{META_KEY}' must be a uint8 vector, got {dtype} {shape}")
        meta_bytes = _read_member(p, zf, members[META_KEY], META_KEY).tobytes()
        doc = _parse_meta(p, meta_bytes)
        version = _check_schema(p, doc)
        problem = _meta_type_problem(doc)
        if problem is not None:
            raise _fail(p, f"bad metadata: {problem}")
        try:
            meta = GainMeta.from_json_dict(doc)
        except KeyError as exc:
            raise _fail(p, f"metadata lacks key '{exc.args[0]}'") from exc
        except (TypeError, ValueError, OverflowError) as exc:
            raise _fail(p, f"bad metadata ({_one_line(exc)})") from exc
        shapes: dict[str, tuple[int, ...]] = {}
        names = ARRAY_NAMES + (REDUCED_ARRAYS if meta.reduced else ())
        for name in REDUCED_ARRAYS:
            if name in members and not meta.reduced:
                raise _fail(p, f"member '{name}' without the metadata key 'reduced'")
        for name in names:
            if name not in members:
                raise _fail(p, f"missing array '{name}'")
            shapes[name] = _header(p, zf, members[name], name)[0]
        problem = _header_problem(meta, shapes)
        if problem is not None:
            raise _fail(p, f"inconsistent gain: {problem}")
        if version >= 2:
            if CHECKSUM_KEY not in members:
                raise _fail(p, f"schema version {version} without its '{CHECKSUM_KEY}' member")
            stored = _small_text(p, zf, members[CHECKSUM_KEY], CHECKSUM_KEY)
            computed = meta_checksum(meta_bytes)
            if not hmac.compare_digest(stored.encode(), computed.encode()):
                raise _fail(p, f"bad checksum: metadata hashes to {computed[:12]}…, the file says "
                               f"{stored[:12]}… (file corrupted or edited)")
            if key is not None:
                if SIGNATURE_KEY not in members:
                    raise _fail(p, "not signed (--gain-key requires a signed gain: synth --sign-key)")
                sig = _small_text(p, zf, members[SIGNATURE_KEY], SIGNATURE_KEY)
                if not hmac.compare_digest(sig.encode(), gain_signature(key, computed).encode()):
                    raise _fail(p, "bad signature (not signed with this --gain-key)")
        elif key is not None:
            raise _fail(p, "schema version 1 cannot be signed (--gain-key requires a signed "
                           "version-2 gain: re-run synth --sign-key)")
        arrays = {name: _read_member(p, zf, members[name], name) for name in names}
    if version < 2:
        _warn(f"gain file {p}: warning: schema version 1: the checksum covers the arrays only, "
              "not the metadata (re-write it with this windgpc to cover both)")
    computed = arrays_sha256(arrays)
    if computed != meta.arrays_sha256:
        raise _fail(
            p,
            f"bad checksum: arrays hash to {computed[:12]}…, metadata says "
            f"{str(meta.arrays_sha256)[:12]}… (file corrupted or edited)",
        )
    extra = doc.get("extra", {})
    try:
        gain = GainFile(**arrays, meta=meta, extra=extra if isinstance(extra, dict) else {})
    except GainFileError as exc:
        raise _fail(p, str(exc)) from exc
    problem = _stability_problem(gain.Phi)
    if problem is not None:
        raise _fail(p, problem)
    _check_expectations(p, gain, expect_airframe_sha256, expect_rate_hz)
    return gain


def _check_expectations(
    p: Path, gain: GainFile, airframe_sha256: str | None, rate_hz: float | None
) -> None:
    m = gain.meta
    if airframe_sha256 is not None and airframe_sha256 != m.airframe_sha256:
        raise _fail(
            p,
            f"airframe mismatch: gain was made for '{m.airframe_name}' "
            f"sha256 {m.airframe_sha256[:12]}…, expected {airframe_sha256[:12]}…",
        )
    if rate_hz is not None and not math.isclose(rate_hz, m.rate_hz, rel_tol=1e-9):
        raise _fail(p, f"rate mismatch: gain is discretized at {m.rate_hz:g} Hz, expected "
                       f"{rate_hz:g} Hz")


def block_rigid_body_indices(meta: GainMeta, n_p: int) -> NDArray[np.intp]:
    """Indices in the full state of every rigid-body (non-wind) state of every block."""
    wind = set(meta.wind_state_indices)
    local = [i for i in range(meta.block_size) if i not in wind]
    return np.array(
        [j * meta.block_size + i for j in range(n_p) for i in local], dtype=np.intp
    )


def measured_state_indices(gain: GainFile, lifted: bool = False) -> NDArray[np.intp] | None:
    """The block-0 state each measurement of ``gain`` is: C of Eq. (17b) is a selector, the
    airspeed row ΔV_a = Δu_r at trim (offline_synth.augment.measurement_matrix); None when a
    measurement is not one of the model's states (then the innovations are not available),
    and for a reduced gain unless ``lifted`` (its indices in the lifted state T x_r: a reduced
    state has no such selector, nor Φ's block 0, which onboard.actuator_check uses)."""
    if gain.is_reduced and not lifted:
        return None
    names = list(gain.meta.state_names[: gain.meta.block_size])
    out = []
    for m in gain.meta.measurement_names:
        s = "u_r" if m == "V_a" else m
        if s not in names:
            return None
        out.append(names.index(s))
    return np.array(out, dtype=np.intp)


def names_with_units(names: Sequence[str], units: Sequence[str]) -> list[str]:
    """``["u [m/s]", ...]`` for messages and plots."""
    return [f"{n} [{u}]" for n, u in zip(names, units, strict=True)]


# -- synthetic gains (tests, benchmarks, pipeline development) ---------------------------------
def graded_lex_multi_indices(n_xi: int, order: int) -> NDArray[np.int64]:
    """Multi-indices of total degree ≤ order in graded lexicographic order (Table 1)."""

    def of_degree(d: int, k: int) -> list[tuple[int, ...]]:
        if k == 0:
            return [()] if d == 0 else []
        return [(first, *rest) for first in range(d, -1, -1) for rest in of_degree(d - first, k - 1)]

    rows = [idx for d in range(order + 1) for idx in of_degree(d, n_xi)]
    return np.array(rows, dtype=np.int64).reshape(len(rows), n_xi)


def hermite_norms(multi_indices: NDArray[np.int64]) -> NDArray[np.float64]:
    """⟨φ_j²⟩ = Π_k j_k! for probabilists' Hermite polynomials (Eq. (54))."""
    return np.array([float(np.prod([math.factorial(int(i)) for i in row])) for row in multi_indices])


def synthetic_gain(
    rng: np.random.Generator,
    *,
    n_xi: int = 2,
    order: int = 2,
    block_size: int = 15,
    n_u: int = 4,
    n_y: int = 9,
    rate_hz: float = 50.0,
    spectral_radius: float = 0.97,
) -> GainFile:
    """A random but well-formed Hermite gPC gain (``n_xi=0`` gives a nominal one).

    Not a synthesized filter: a random Φ scaled to the given spectral radius (so stable),
    random Γ_u, Γ_y, and Z_map = I on the last three (wind ζ) states of each block, i.e.
    C_w̄ = I (Eq. (19c)) block by block. For tests of the file format, the step and the sinks.
    """
    mi = graded_lex_multi_indices(n_xi, order if n_xi > 0 else 0)
    n_p = mi.shape[0]
    n = block_size * n_p
    a = rng.standard_normal((n, n))
    phi = a * (spectral_radius / max(abs(np.linalg.eigvals(a))))
    wind_idx = tuple(range(block_size - N_WIND, block_size))
    z_map = np.zeros((N_WIND * n_p, n))
    for j in range(n_p):
        for k, i in enumerate(wind_idx):
            z_map[N_WIND * j + k, j * block_size + i] = 1.0
    meta = GainMeta(
        airframe_name="synthetic",
        airframe_sha256=hashlib.sha256(b"synthetic airframe").hexdigest(),
        trim_airspeed_mps=20.3,
        trim_rho_kgpm3=1.225,
        heading_convention="track frame: x along the segment course, y right, z down",
        state_names=tuple(f"s{i}" for i in range(block_size)),
        state_units=("-",) * block_size,
        input_names=tuple(f"u{i}" for i in range(n_u)),
        input_units=("-",) * n_u,
        measurement_names=tuple(f"y{i}" for i in range(n_y)),
        measurement_units=("-",) * n_y,
        actuator_mapping={
            "aileron": [1], "elevator": [2], "rudder": [3], "throttle": [4],
            "aileron_sign": 1.0, "elevator_sign": 1.0, "rudder_sign": 1.0,
            "pwm_min_us": 1000.0, "pwm_center_us": 1500.0, "pwm_max_us": 2000.0,
            "surface_max_rad": 0.35,
        },
        uncertain_set=tuple(f"xi{k}" for k in range(n_xi)),
        basis_family="hermite" if n_xi > 0 else "none",
        order=order if n_xi > 0 else 0,
        rate_hz=rate_hz,
        gamma=1.2,
        gamma_opt=1.0,
        method="synthetic",
        formulation="blockwise" if n_xi > 0 else "nominal",
        regularization={},
        block_size=block_size,
        wind_state_indices=wind_idx,
        windgpc_version="synthetic",
    )
    return GainFile(
        Phi=phi,
        Gamma_u=rng.standard_normal((n, n_u)) * 0.1,
        Gamma_y=rng.standard_normal((n, n_y)) * 0.1,
        Z_map=z_map,
        norms=hermite_norms(mi),
        multi_indices=mi,
        x_trim=np.r_[20.3, np.zeros(11)],
        u_trim=rng.uniform(0.0, 1.0, n_u),
        meta=meta,
    )
