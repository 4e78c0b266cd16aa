"""The decoder's fast paths give exactly what the straightforward ones give.

Reference for each: pymavlink itself (its ``x25crc`` checksum and its ``MAVLink.decode``
field values), and the decoder's general byte-stream path (``Decoder.feed``) for
``Decoder.feed_frame``, which the tlog reader uses. Random inputs come from a seeded
numpy Generator.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mavlink.conversion import CONVERTERS as _CONVERTERS
from onboard.mavlink.conversion import Layout as _Layout
from onboard.mavlink.decode import Decoder
from onboard.mavlink.framing import frame_crc_ok, x25crc
from onboard.mavlink.limits import RULES


def _reference_crc_ok(frame: bytearray) -> bool | None:
    """frame_crc_ok as written with pymavlink's x25crc (the decoder's first version)."""
    msgid = frame[5] if frame[0] == 0xFE else frame[7] | (frame[8] << 8) | (frame[9] << 16)
    msgtype = mav.mavlink_map.get(msgid)
    if msgtype is None:
        return None
    signed = frame[0] == 0xFD and bool(frame[2] & 0x01)
    crc_end = len(frame) - 2 - (13 if signed else 0)
    if crc_end < 6:
        return False
    crcbuf = frame[1:crc_end]
    crcbuf.append(msgtype.crc_extra)
    return bool(mav.x25crc(crcbuf).crc == struct.unpack_from("<H", frame, crc_end)[0])


def _pack(msg: object, seq: int, v1: bool = False) -> bytearray:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m.seq = seq
    return bytearray(msg.pack(m, force_mavlink1=v1))  # type: ignore[attr-defined]


def _random_message(msgid: int, rng: np.random.Generator) -> object:
    """A message of type msgid with random field values of the field's wire type."""
    t = mav.mavlink_map[msgid]
    args: list[object] = []
    for name, ftype, n in zip(t.fieldnames, t.fieldtypes, t.array_lengths, strict=True):
        def one(ftype: str = ftype) -> object:
            if ftype in ("float", "double"):
                return float(np.float32(rng.standard_normal()))
            if ftype == "char":
                return "x"
            nbytes = int("".join(c for c in ftype if c.isdigit()) or 8) // 8
            # zeros now and then, so MAVLink2 trims trailing zero bytes of the payload
            raw = bytes(nbytes) if rng.random() < 0.3 else rng.bytes(nbytes)
            return int.from_bytes(raw, "little", signed=not ftype.startswith("uint"))
        args.append([one() for _ in range(n)] if n else one())
        del name
    return t(*args)


def test_x25crc_equals_pymavlinks() -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        data = rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
        assert x25crc(data) == mav.x25crc(data).crc


def test_frame_crc_ok_equals_the_pymavlink_reference_on_real_and_damaged_frames() -> None:
    rng = np.random.default_rng(2)
    checked = 0
    for msgid in sorted(_CONVERTERS):
        for v1 in (False, True):
            frame = _pack(_random_message(msgid, rng), seq=int(rng.integers(256)), v1=v1)
            assert frame_crc_ok(frame) is True
            for _ in range(20):
                bad = bytearray(frame)
                k = int(rng.integers(1, len(bad)))  # keep the start marker
                bad[k] ^= 1 << int(rng.integers(8))
                assert frame_crc_ok(bad) == _reference_crc_ok(bad)
                checked += 1
    assert checked == len(_CONVERTERS) * 2 * 20


@pytest.mark.parametrize("msgid", sorted(_CONVERTERS))
@pytest.mark.parametrize("v1", [False, True])
def test_layout_fields_equal_pymavlink_decode(msgid: int, v1: bool) -> None:
    """The fields a converter reads (limits.RULES, in that order) as the Layout unpacks them
    = pymavlink's decode of the same frame, trimmed MAVLink2 payloads and MAVLink1 included."""
    rng = np.random.default_rng(msgid)
    layout = _Layout(msgid)
    dec = mav.MAVLink(None)
    for _ in range(30):
        frame = _pack(_random_message(msgid, rng), seq=0, v1=v1)
        ref = dec.decode(bytearray(frame))
        got = layout.fields(frame, 6 if v1 else 10, len(frame) - 2)
        names = RULES[msgid].fields
        assert len(got) == len(names)
        for name, value in zip(names, got, strict=True):
            assert value == getattr(ref, name), name


def test_feed_frame_equals_feed_on_a_stream_with_damaged_and_unknown_frames() -> None:
    rng = np.random.default_rng(3)
    frames: list[bytearray] = []
    ids = [*sorted(_CONVERTERS), mav.MAVLINK_MSG_ID_HOME_POSITION]
    for k in range(400):
        msgid = ids[int(rng.integers(len(ids)))] if k % 7 else mav.MAVLINK_MSG_ID_ATTITUDE
        frame = _pack(_random_message(msgid, rng), seq=k % 256, v1=bool(k % 11 == 0))
        if k % 37 == 5:
            frame[int(rng.integers(1, len(frame)))] ^= 0x10  # bad CRC (or a bad length)
        if k % 53 == 9:
            frame[7] = 0xEE  # an unknown message id: CRC cannot be checked
        frames.append(frame)
    slow, fast = Decoder(), Decoder()
    got_slow, got_fast = [], []
    for k, frame in enumerate(frames):
        t = 0.01 * k
        got_slow.extend(slow.feed(bytes(frame), t))
        got_fast.extend(fast.feed_frame(bytearray(frame), t, frame_crc_ok(frame) is True))
    got_slow.extend(slow.close())
    got_fast.extend(fast.close())
    assert got_fast == got_slow
    assert fast.counters == slow.counters
    assert fast.msg_counts == slow.msg_counts
    assert slow.counters["bad_crc"] > 0 and slow.counters["unknown_msgid"] > 0
