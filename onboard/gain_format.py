"""The gain file's container: its names, size caps and the checks that run before anything is
allocated (the zip directory, each member's .npy header, the metadata JSON), plus the
stability test of Φ. The format itself, the typed GainFile and the reader and writer that use
these checks: onboard.gain_file (which re-exports the names here; import them from there).

This module imports numpy and the standard library only.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from onboard.actuators import mapping_problem
from onboard.errors import GainFileError

SCHEMA_VERSION = 3
"""The schema version written for a full (not reduced) gain (1: the checksum covers the arrays
only; 2: a ``checksum`` member covers the metadata too, optional ``signature``; 3: the actuator
mapping may also be the surfaces form of onboard.actuators: per-surface limits, mixing, several
motors. The checksum and signature are version 2's)."""

REDUCED_SCHEMA_VERSION = 4
"""The version of a reduced-order gain (issue #19 item 4: offline_synth/reduce.py), the newest
this module reads: the members ``lift`` and ``project`` and the metadata key ``reduced``
(onboard.gain_file). Full gains are still written as version 3, so that older readers keep
reading them."""

CHECKSUM_KEY = "checksum"

SIGNATURE_KEY = "signature"

DEFAULT_MAX_MB = 512.0
"""Default cap on the uncompressed size of a gain file (sum of its members), in MB (10⁶ B).
The largest gain the synthesis makes (4 140 states: Φ alone is 137 MB) fits."""

MAX_COMPRESSION_RATIO = 1100.0
"""Cap on a member's uncompressed/compressed size. Deflate cannot exceed ~1032:1; a sparse
Z_map of a large gPC gain comes close (the shipped 150-state one is 164:1)."""

MAX_META_BYTES = 1 << 20

MAX_META_DEPTH = 32

_EIGVALS_MAX_N = 1500  # above: Gelfand bounds by repeated squaring first (see _stability_problem)

FLOAT_ARRAYS: tuple[str, ...] = ("Phi", "Gamma_u", "Gamma_y", "Z_map", "norms", "x_trim", "u_trim")

INT_ARRAYS: tuple[str, ...] = ("multi_indices",)

REDUCED_ARRAYS: tuple[str, ...] = ("lift", "project")
"""The members of a reduced gain only (schema version 4), float64 like FLOAT_ARRAYS."""

ARRAY_NAMES: tuple[str, ...] = tuple(sorted(FLOAT_ARRAYS + INT_ARRAYS))

META_KEY = "meta_json"

N_WIND = 3  # wind components per gPC coefficient (track-frame x, y, z)

_ZIP_MAGIC = b"PK\x03\x04"

_EMPTY_ZIP_MAGIC = b"PK\x05\x06"


# -- read ------------------------------------------------------------------------------------
def _fail(path: Path, reason: str) -> GainFileError:
    return GainFileError(f"gain file {path}: {reason}")



def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__



_READ_ERRORS = (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError, KeyError,
                NotImplementedError, RuntimeError)



def _open_zip(p: Path) -> zipfile.ZipFile:
    if not p.exists():
        raise _fail(p, "not found")
    if not p.is_file():
        raise _fail(p, "not a regular file")
    with p.open("rb") as fh:
        head = fh.read(4)
    if not zipfile.is_zipfile(p):
        if head in (_ZIP_MAGIC, _EMPTY_ZIP_MAGIC):
            raise _fail(p, "truncated or corrupt zip archive (cannot read its directory)")
        raise _fail(p, "not a .npz (zip) archive")
    try:
        return zipfile.ZipFile(p)
    except _READ_ERRORS as exc:
        raise _fail(p, f"unreadable archive ({_one_line(exc)})") from exc



_KNOWN_MEMBERS = frozenset((*ARRAY_NAMES, *REDUCED_ARRAYS, META_KEY, CHECKSUM_KEY, SIGNATURE_KEY))



def _directory(p: Path, zf: zipfile.ZipFile, max_bytes: int) -> dict[str, zipfile.ZipInfo]:
    """Member name (without ``.npy``) -> ZipInfo, after the size and ratio caps."""
    members: dict[str, zipfile.ZipInfo] = {}
    total = 0
    for info in zf.infolist():
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        if name not in _KNOWN_MEMBERS:
            raise _fail(p, f"unexpected archive member '{info.filename[:40]}'")
        if name in members:
            raise _fail(p, f"duplicate archive member '{info.filename}'")
        members[name] = info
        total += info.file_size
        if info.file_size > max_bytes or total > max_bytes:
            raise _fail(p, f"too large: members declare {total / 1e6:.6g} MB uncompressed, cap "
                           f"{max_bytes / 1e6:g} MB (--gain-max-mb)")
        if info.file_size > (1 << 16) and info.file_size > MAX_COMPRESSION_RATIO * max(info.compress_size, 1):
            raise _fail(p, f"member '{name}' compression ratio "
                           f"{info.file_size / max(info.compress_size, 1):.0f}:1 exceeds "
                           f"{MAX_COMPRESSION_RATIO:g}:1 (zip bomb?)")
    if META_KEY in members and members[META_KEY].file_size > MAX_META_BYTES:
        raise _fail(p, f"metadata is {members[META_KEY].file_size} bytes, cap {MAX_META_BYTES}")
    for name in (CHECKSUM_KEY, SIGNATURE_KEY):
        if name in members and members[name].file_size > 4096:
            raise _fail(p, f"member '{name}' is {members[name].file_size} bytes")
    return members



def _header(p: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str
            ) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """(shape, dtype) of a member from its .npy header, checked against its declared size."""
    fmt = np.lib.format
    try:
        with zf.open(info) as fp:
            version = fmt.read_magic(fp)
            if version == (1, 0):
                shape, _fortran, dtype = fmt.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, _fortran, dtype = fmt.read_array_header_2_0(fp)
            else:
                raise ValueError(f"unsupported .npy version {version}")
            offset = fp.tell()
    except _READ_ERRORS as exc:
        raise _fail(p, f"corrupt archive member '{name}' ({_one_line(exc)})") from exc
    if dtype.hasobject or dtype.kind not in "fiu" or dtype.itemsize > 8 or dtype.shape:
        raise _fail(p, f"array '{name}' has non-numeric dtype {dtype}")
    count = math.prod(shape)
    if count * dtype.itemsize != info.file_size - offset:
        raise _fail(p, f"array '{name}' header declares shape {shape} ({count * dtype.itemsize} "
                       f"bytes) but the member holds {info.file_size - offset} bytes")
    return tuple(int(d) for d in shape), dtype



def _read_member(p: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> NDArray[Any]:
    try:
        with zf.open(info) as fp:
            return np.asarray(np.lib.format.read_array(fp, allow_pickle=False))
    except MemoryError:
        raise _fail(p, f"cannot allocate array '{name}' ({info.file_size} bytes)") from None
    except _READ_ERRORS as exc:
        raise _fail(p, f"corrupt archive member '{name}' ({_one_line(exc)})") from exc



def _json_depth(text: str) -> int:
    """Deepest bracket nesting of a JSON text (brackets inside strings are not counted)."""
    depth = deepest = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest



def _parse_meta(p: Path, raw: bytes) -> dict[str, Any]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(p, f"metadata is not valid UTF-8 JSON ({_one_line(exc)})") from exc
    if _json_depth(text) > MAX_META_DEPTH:
        raise _fail(p, f"metadata nests deeper than {MAX_META_DEPTH} levels")
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise _fail(p, f"metadata is not valid UTF-8 JSON ({_one_line(exc)})") from exc
    if not isinstance(doc, dict):
        raise _fail(p, "metadata is not a JSON object")
    return doc



def _check_schema(p: Path, doc: Mapping[str, Any]) -> int:
    version = doc.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise _fail(p, f"bad schema_version {version!r}")
    if version > REDUCED_SCHEMA_VERSION:
        raise _fail(
            p,
            f"unknown schema_version {version} (this reader supports up to {REDUCED_SCHEMA_VERSION}); "
            "upgrade windgpc",
        )
    return version



_STR_FIELDS = ("airframe_name", "airframe_sha256", "heading_convention", "basis_family",
               "method", "formulation", "windgpc_version", "created_utc", "arrays_sha256")



_NUM_FIELDS = ("trim_airspeed_mps", "trim_rho_kgpm3", "rate_hz", "gamma", "gamma_opt")



_INT_FIELDS = ("order", "block_size", "schema_version")



_STR_LIST_FIELDS = ("state_names", "state_units", "input_names", "input_units",
                    "measurement_names", "measurement_units", "uncertain_set")



def _is_num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)



def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)



def _meta_type_problem(doc: Mapping[str, Any]) -> str | None:
    """First wrong type in the metadata JSON (before GainMeta would coerce it), or None."""
    for k in _STR_FIELDS:
        if k in doc and not isinstance(doc[k], str):
            return f"metadata key '{k}' must be a string"
    for k in _NUM_FIELDS:
        if k in doc and not _is_num(doc[k]):
            return f"metadata key '{k}' must be a finite number"
    for k in _INT_FIELDS:
        if k in doc and not _is_int(doc[k]):
            return f"metadata key '{k}' must be an integer"
    for k in _STR_LIST_FIELDS:
        if k in doc and not (isinstance(doc[k], list) and all(isinstance(s, str) for s in doc[k])):
            return f"metadata key '{k}' must be a list of strings"
    w = doc.get("wind_state_indices", [])
    if not (isinstance(w, list) and all(_is_int(i) for i in w)):
        return "metadata key 'wind_state_indices' must be a list of integers"
    for k in ("regularization", "extra"):
        if k in doc and not isinstance(doc[k], dict):
            return f"metadata key '{k}' must be an object"
    if "reduced" in doc:
        problem = reduced_meta_problem(doc["reduced"], doc.get("schema_version"))
        if problem is not None:
            return problem
    if "actuator_mapping" not in doc:
        return None
    m = doc["actuator_mapping"]
    if not isinstance(m, dict) or not m:
        return "metadata key 'actuator_mapping' must be a non-empty object"
    if "surfaces" in m and doc.get("schema_version", SCHEMA_VERSION) < 3:
        return "actuator_mapping 'surfaces' needs schema_version 3"
    return mapping_problem(m)



def reduced_meta_problem(red: object, version: object) -> str | None:
    """First problem of a reduced gain's ``reduced`` metadata (onboard.gain_file), or None:
    an object with the integers ``order`` (r ≥ 1) and ``full_states`` (n ≥ r), ``hsv`` the
    n Hankel singular values (finite, ≥ 0, non-increasing) and ``bound`` = 2 Σ_{i>r} σ_i, needing
    schema version 4."""
    if not isinstance(red, dict):
        return "metadata key 'reduced' must be an object"
    if not (_is_int(version) and version >= REDUCED_SCHEMA_VERSION):  # type: ignore[operator]
        return f"metadata key 'reduced' needs schema_version {REDUCED_SCHEMA_VERSION}"
    r, n, hsv, bound = red.get("order"), red.get("full_states"), red.get("hsv"), red.get("bound")
    if not (_is_int(r) and _is_int(n) and 1 <= r <= n):  # type: ignore[operator]
        return f"reduced 'order', 'full_states' must be integers, 1 <= order <= full_states: {r!r}, {n!r}"
    if not (isinstance(hsv, list) and len(hsv) == n and all(_is_num(v) and v >= 0 for v in hsv)):
        return f"reduced 'hsv' must be {n} finite numbers >= 0"
    if any(b > a for a, b in itertools.pairwise(hsv)):
        return "reduced 'hsv' must be non-increasing"
    if not (isinstance(bound, int | float) and _is_num(bound) and bound >= 0):
        return "reduced 'bound' must be a finite number >= 0"
    tail = 2.0 * math.fsum(hsv[r:])
    if not math.isclose(bound, tail, rel_tol=1e-9, abs_tol=1e-300):
        return f"reduced 'bound' {bound!r} is not 2 x the dropped Hankel singular values ({tail!r})"
    return None


def _header_problem(meta: Any, shapes: Mapping[str, tuple[int, ...]]) -> str | None:
    """Shapes declared by the .npy headers against the metadata (an onboard.gain_file.GainMeta),
    before any allocation."""
    norms = shapes["norms"]
    if len(norms) != 1 or norms[0] == 0:
        return f"norms must be a non-empty vector, got shape {norms}"
    n_p = norms[0]
    bs = meta.block_size
    if bs <= 0:
        return f"block_size must be positive, got {bs}"
    n_full = bs * n_p
    n = int(meta.reduced["order"]) if meta.reduced else n_full
    n_u, n_y = len(meta.input_names), len(meta.measurement_names)
    expect = {
        "Phi": (n, n), "Gamma_u": (n, n_u), "Gamma_y": (n, n_y), "Z_map": (N_WIND * n_p, n),
        "u_trim": (n_u,), "multi_indices": (n_p, len(meta.uncertain_set)),
    }
    if meta.reduced:
        expect.update(lift=(n_full, n), project=(n, n_full))
    for name, shape in expect.items():
        if shapes[name] != shape:
            return (f"{name} must have shape {shape} (block_size {bs}, N_p {n_p}, {n_u} inputs, "
                    f"{n_y} measurements), its header declares {shapes[name]}")
    if len(shapes["x_trim"]) != 1:
        return f"x_trim must be a vector, got shape {shapes['x_trim']}"
    return None


def _diagonal_blocks(phi: NDArray[np.float64]) -> list[NDArray[np.intp]] | None:
    """The index sets of the connected components of a sparse Φ's nonzero pattern (Φ is block
    diagonal in them after a permutation: a structured-route gain, offline_synth/synth.py
    discretize_by_blocks), when there are several, each at most _EIGVALS_MAX_N; else None.
    Label propagation with pointer jumping (numpy only)."""
    n = phi.shape[0]
    if np.count_nonzero(phi) > n * n // 4:
        return None
    rows, cols = np.nonzero(phi)
    labels = np.arange(n)
    for _ in range(n):
        low = np.minimum(labels[rows], labels[cols])
        new = labels.copy()
        np.minimum.at(new, rows, low)
        np.minimum.at(new, cols, low)
        new = new[new]
        if np.array_equal(new, labels):
            break
        labels = new
    roots, inverse = np.unique(labels, return_inverse=True)
    if roots.size < 2:
        return None
    order = np.argsort(inverse, kind="stable")
    blocks = np.split(order, np.cumsum(np.bincount(inverse))[:-1])
    return blocks if max(b.size for b in blocks) <= _EIGVALS_MAX_N else None


def _stability_problem(phi: NDArray[np.float64]) -> str | None:
    """None when the spectral radius ρ(Φ) < 1; else the reason.

    Cheapest first: ρ ≤ min(‖Φ‖₁, ‖Φ‖_∞) (O(n²)). Up to ``_EIGVALS_MAX_N`` states
    ``numpy.linalg.eigvals`` (the shipped 150-state gPC gain: ~8 ms). Larger and block
    diagonal after a permutation (_diagonal_blocks: the 22-coefficient MTD gain, 227 blocks of
    at most 528 states, ~1 s): each block so. Otherwise Gelfand's bounds by repeated squaring,
    ρ ≤ ‖Φᵏ‖^(1/k) (stable) and ρ ≥ (|tr Φᵏ|/n)^(1/k) (unstable), k = 2, 4, … 4096 (one n×n
    product each), and eigvals only if neither decides."""
    a = np.abs(phi)
    if min(float(a.sum(axis=0).max()), float(a.sum(axis=1).max())) < 1.0:
        return None
    n = phi.shape[0]
    if n > _EIGVALS_MAX_N:
        blocks = _diagonal_blocks(phi)
        if blocks is not None:  # ρ(Φ) = max over the blocks of a block-diagonal Φ (permuted)
            for idx in blocks:
                problem = _stability_problem(np.ascontiguousarray(phi[np.ix_(idx, idx)]))
                if problem is not None:
                    return problem
            return None
        m = phi
        log_scale = 0.0
        k = 1
        for _ in range(12):
            b = m @ m
            k *= 2
            s = float(np.abs(b).sum(axis=1).max())
            if s == 0.0:
                return None
            if (math.log(s) + 2.0 * log_scale) / k < 0.0:
                return None
            tr = abs(float(np.trace(b)))
            if tr > 0.0 and (math.log(tr) - math.log(n) + 2.0 * log_scale) / k >= 0.0:
                low = math.exp((math.log(tr) - math.log(n) + 2.0 * log_scale) / k)
                return f"Phi is unstable: spectral radius >= {low:.6g} (the filter would diverge)"
            m = b / s
            log_scale = 2.0 * log_scale + math.log(s)
    try:
        rho = float(np.max(np.abs(np.linalg.eigvals(phi))))
    except np.linalg.LinAlgError as exc:
        return f"Phi eigenvalues did not converge ({_one_line(exc)})"
    if not rho < 1.0:
        return f"Phi is unstable: spectral radius {rho:.6f} >= 1 (the filter would diverge)"
    return None



def _warn(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)



def _small_text(p: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> str:
    shape, dtype = _header(p, zf, info, name)
    if dtype != np.uint8 or len(shape) != 1:
        raise _fail(p, f"'{name}' must be a uint8 vector, got {dtype} {shape}")
    return _read_member(p, zf, info, name).tobytes().decode("ascii", errors="replace")
