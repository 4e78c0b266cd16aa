"""Whole-array helpers of the columnar tlog path (:func:`onboard.fastpath.columns.decode_columns`).

Many frames of one message id and length are checked and unpacked at once, as numpy arrays:

- :func:`crc_many`: MAVLink's CRC-16/MCRF4XX ("X.25") of every row of a byte matrix, the
  accumulate step of the MAVLink specification (and pymavlink's ``x25crc.accumulate``)::

      tmp = b ^ (crc & 0xFF);  tmp ^= (tmp << 4) & 0xFF
      crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)      (mod 2^16)

  in its byte-at-a-time table form (tmp depends only on b ^ (crc & 0xFF)), applied column
  by column to all rows;

- :func:`struct_dtype`: the numpy dtype of a ``struct`` format (pymavlink's little-endian
  payload formats), one field per value ``struct.unpack`` returns, so that a structured
  array's ``tolist()`` rows are the tuples ``unpack`` gives (float32 fields become the same
  Python floats, integers the same ints).

Equality with the per-frame path (``binascii.crc_hqx``, ``struct.unpack_from``):
tests/onboard/test_replay_columns.py.
"""

from __future__ import annotations

import re

import numpy as np
from numpy.typing import NDArray

_STRUCT_TO_NUMPY = {
    "B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4",
    "Q": "<u8", "q": "<i8", "f": "<f4", "d": "<f8",
}  # fmt: skip
_TOKEN = re.compile(r"(\d*)([a-zA-Z])")


def _crc_table() -> NDArray[np.uint32]:
    """The accumulate step of one byte b on a CRC c with c's low byte zero, for each value of
    b ^ (c & 0xFF): the table of the byte-at-a-time form c' = (c >> 8) ^ T[(c ^ b) & 0xFF]."""
    t = np.arange(256, dtype=np.uint32)
    t ^= (t << 4) & 0xFF
    return np.asarray(((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF, dtype=np.uint32)


_TABLE = _crc_table()


def crc_many(rows: NDArray[np.uint8], crc_extra: int) -> NDArray[np.uint32]:
    """CRC of each row of ``rows`` (N, L) followed by the byte ``crc_extra``, init 0xFFFF."""
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.uint32)
    table = _TABLE
    for b in np.ascontiguousarray(rows.T):  # (L, N): one contiguous row per byte position
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return (crc >> 8) ^ table[(crc ^ crc_extra) & 0xFF]


def struct_dtype(fmt: str) -> np.dtype[np.void] | None:
    """The structured dtype of a little-endian ``struct`` format, fields ``f0, f1, ...`` in
    the order ``struct.unpack`` returns values; None for formats with strings or chars
    (``s``, ``c``), pad bytes or another byte order."""
    if not fmt.startswith("<"):
        return None
    fields: list[tuple[str, str]] = []
    for count, code in _TOKEN.findall(fmt[1:]):
        kind = _STRUCT_TO_NUMPY.get(code)
        if kind is None:
            return None
        fields.extend((f"f{len(fields)}", kind) for _ in range(int(count or 1)))
    return np.dtype(fields)
