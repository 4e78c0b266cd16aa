"""MAVLink framing: where a frame starts and ends, its header, its checksum; tlog records.

Everything here is about bytes only (no record, no decoder state), so that every decoding
path (the decoder's byte stream, its tlog fast path, the tlog reader's inline common case
and the columnar replay, ``onboard.fastpath.columns``) reads the same constants:

* a frame starts with a marker, ``MAGIC_V1`` (0xFE) or ``MAGIC_V2`` (0xFD), then the payload
  length; a MAVLink1 header is 6 bytes (marker, len, seq, sysid, compid, msgid), a MAVLink2
  header 10 (marker, len, incompat flags, compat flags, seq, sysid, compid, msgid: 3 bytes,
  little-endian); the payload, then the 2-byte CRC, then (MAVLink2, incompat flag 0x01) a
  13-byte signature;
* the CRC is CRC-16/MCRF4XX ("X.25") of the bytes after the marker up to the CRC, followed by
  the message's CRC_EXTRA byte (the dialect's, ``ardupilotmega`` v2 with ``common``);
* a tlog record is an 8-byte big-endian receive time (µs since the Unix epoch), then a frame.
"""

from __future__ import annotations

import binascii
import re
import struct

from pymavlink.dialects.v20 import ardupilotmega as _mav

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_V1 = 6
HEADER_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAGIC_RE = re.compile(b"[\xfd\xfe]")
TS_LEN = 8  # a tlog record: 8-byte receive time before the frame
TS = struct.Struct(">Q")  # big-endian uint64, µs since the Unix epoch

# The dialect's message ids and names (every id with a known CRC_EXTRA).
MSG_NAMES: dict[int, str] = {i: t.msgname for i, t in _mav.mavlink_map.items()}


def frame_length(buf: bytes | bytearray, i: int) -> int | None:
    """Total length of the candidate frame starting at ``buf[i]`` (a start marker), or
    ``None`` when its header is not complete yet; -1 when the header is impossible
    (MAVLink2 incompat flags other than "signed")."""
    n = len(buf) - i
    if buf[i] == MAGIC_V1:
        if n < 2:
            return None
        return buf[i + 1] + HEADER_V1 + 2
    if n < 3:
        return None
    incompat = buf[i + 2]
    if incompat & ~IFLAG_SIGNED:
        return -1
    signed = SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0
    return buf[i + 1] + HEADER_V2 + 2 + signed


def msgid_of(frame: bytearray | bytes) -> int:
    """The message id of a frame (its header complete)."""
    if frame[0] == MAGIC_V1:
        return frame[5]
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def is_signed(frame: bytearray | bytes) -> bool:
    return frame[0] == MAGIC_V2 and bool(frame[2] & IFLAG_SIGNED)


def header_of(frame: bytearray | bytes) -> tuple[int, int, int, int]:
    """(header length, seq, sysid, compid) of a frame."""
    if frame[0] == MAGIC_V1:
        return HEADER_V1, frame[2], frame[3], frame[4]
    return HEADER_V2, frame[4], frame[5], frame[6]


# MAVLink's checksum is CRC-16/MCRF4XX ("X.25"): polynomial 0x1021 bit-reflected (0x8408),
# init 0xFFFF, no final xor. A reflected CRC of the bytes b equals the bit-reversed
# non-reflected CRC (same polynomial, bit-reversed init: 0xFFFF) of the bit-reversed bytes,
# and binascii.crc_hqx is that non-reflected CRC-CCITT in C. So: reverse the bits of every
# byte (bytes.translate), crc_hqx, and compare with the stored CRC whose two bytes are also
# bit-reversed -- byte-swapped, since reversing 16 bits also swaps the bytes. Equality with
# pymavlink's x25crc is checked in tests/onboard/test_decode_fast.py.
REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
CRC_EXTRA: dict[int, int] = {i: t.crc_extra for i, t in _mav.mavlink_map.items()}
CRC_EXTRA_REV: dict[int, bytes] = {i: bytes((REV8[e],)) for i, e in CRC_EXTRA.items()}


def x25crc(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum, without CRC_EXTRA), as pymavlink's
    ``x25crc(data).crc``."""
    c = binascii.crc_hqx(bytes(data).translate(REV8), 0xFFFF)
    return (REV8[c & 0xFF] << 8) | REV8[c >> 8]


def frame_crc_ok(frame: bytearray | bytes) -> bool | None:
    """CRC check of a complete candidate frame; ``None`` if its message id is unknown
    (the CRC_EXTRA seed is then unknown and the frame cannot be verified)."""
    extra = CRC_EXTRA_REV.get(msgid_of(frame))
    if extra is None:
        return None
    signed = frame[0] == MAGIC_V2 and frame[2] & IFLAG_SIGNED  # (is_signed, in line: per candidate)
    crc_end = len(frame) - 2 - (SIGNATURE_LEN if signed else 0)
    if crc_end < 6:
        return False
    rev = frame.translate(REV8)  # every byte bit-reversed (see above)
    c = binascii.crc_hqx(extra, binascii.crc_hqx(memoryview(rev)[1:crc_end], 0xFFFF))
    return c == (rev[crc_end] << 8) | rev[crc_end + 1]
