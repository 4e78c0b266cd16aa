"""Fuzz inputs and the harness shared by tests/reliability/test_fuzz.py (a bounded sample) and
bench/fuzz.py (>= 100 000 inputs).

Every input goes through :func:`run_decoder` / :func:`run_tlog` / :func:`run_ulog`, which
return an :class:`Outcome`: ``escaped`` (an exception other than the documented one got out),
``hang`` (the input took longer than its time bound: a SIGALRM timer interrupts it), or the
kinds it was rejected for (the decoder's / readers' own counters that went up), plus
``bad_record`` when a record that came out carries a non-finite or absurd value (the decoder
promises it never does: onboard/mavlink/decode.py rejects them as ``nan_field``).

Input kinds (the issue's list): random bytes, flipped bits, bad CRC, truncated frames,
over-long frames (length byte larger than the payload), unknown message ids, signed frames
without the key (and with a wrong key), NaN/inf/absurd field values; mutated tlog and ULog
files (bit flips, truncation, deleted / duplicated / random blocks, corrupt timestamps).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.errors import LogError
from onboard.mavlink.decode import Decoder
from onboard.mavlink.limits import (
    MAX_ANGLE_RAD,
    MAX_POS_M,
    MAX_RATE_RADPS,
    MAX_SPEED_MPS,
    MAX_WIND_MPS,
)
from onboard.records import VfrHud

REJECT_KEYS = ("junk_bytes", "bad_crc", "bad_data", "unknown_msgid", "unsupported_type", "nan_field",
               "epoch_time", "not_updated", "signed_no_key", "bad_signature", "unsigned_rejected",
               "truncated", "lost", "duplicate", "reordered", "seq_reset")  # fmt: skip
DECODER_KINDS = ("random", "bitflip", "bad_crc", "truncated", "overlong", "unknown_id", "signed_no_key",
                 "signed_wrong_key", "absurd_values", "mixed")  # fmt: skip
FILE_MUTATIONS = ("bitflip", "truncate", "delete_block", "duplicate_block", "random_block", "timestamps")
TIME_BOUND_S = 2.0  # per input (a 64 kB decoder input takes ~0.1 s; a ULog parse ~1 s)


class Hang(Exception):
    pass


@dataclass
class Outcome:
    escaped: str | None = None
    hang: bool = False
    rejected: dict[str, int] = field(default_factory=dict)
    records: int = 0
    bad_record: str | None = None
    log_error: str | None = None
    seconds: float = 0.0


@contextlib.contextmanager
def time_bound(seconds: float) -> Iterator[None]:
    """Raise Hang in the main thread after `seconds` (SIGALRM); a no-op elsewhere."""
    try:
        old = signal.signal(signal.SIGALRM, _alarm)
    except ValueError:  # not the main thread
        yield
        return
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _alarm(signum: int, frame: object) -> None:
    raise Hang()


_LIMITS = {"roll_rad": MAX_ANGLE_RAD, "pitch_rad": MAX_ANGLE_RAD, "yaw_rad": MAX_ANGLE_RAD,
           "rollspeed_radps": MAX_RATE_RADPS, "pitchspeed_radps": MAX_RATE_RADPS,
           "yawspeed_radps": MAX_RATE_RADPS, "p_radps": MAX_RATE_RADPS, "q_radps": MAX_RATE_RADPS,
           "r_radps": MAX_RATE_RADPS, "x_m": MAX_POS_M, "y_m": MAX_POS_M, "z_m": MAX_POS_M,
           "vx_mps": MAX_SPEED_MPS, "vy_mps": MAX_SPEED_MPS, "vz_mps": MAX_SPEED_MPS,
           "airspeed_mps": MAX_SPEED_MPS, "groundspeed_mps": MAX_SPEED_MPS,
           "wind_n_mps": MAX_WIND_MPS, "wind_e_mps": MAX_WIND_MPS, "lat_deg": 90.0, "lon_deg": 180.0}


def record_problem(rec: object) -> str | None:
    """A field of a record that is NaN/inf or beyond the decoder's documented limits."""
    for f in dataclasses.fields(rec):  # type: ignore[arg-type]
        v = getattr(rec, f.name)
        if isinstance(v, float):
            # NaN by design: WIND's vertical component, and the VfrHud fields a ULog airspeed
            # topic does not carry (onboard/records.py VfrHud); a finite value is still checked.
            hud_nan = isinstance(rec, VfrHud) and f.name != "airspeed_mps" and math.isnan(v)
            if not math.isfinite(v) and not (f.name == "wind_d_mps" or hud_nan):
                return f"{type(rec).__name__}.{f.name}={v}"
            lim = _LIMITS.get(f.name)
            if lim is not None and abs(v) > lim:
                return f"{type(rec).__name__}.{f.name}={v}"
        elif isinstance(v, tuple) and f.name == "q_wxyz":
            if not all(math.isfinite(c) and abs(c) <= 1.1 for c in v):
                return f"{type(rec).__name__}.q={v}"
    return None


# ---------------------------------------------------------------------------- frames
_ABSURD = (math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38)


def _val(rng: np.random.Generator, scale: float, absurd: bool) -> float:
    if absurd and rng.random() < 0.4:
        return float(_ABSURD[int(rng.integers(len(_ABSURD)))])
    return float(rng.normal(0.0, scale))


def random_message(rng: np.random.Generator, absurd: bool = False) -> mav.MAVLink_message:
    """A supported message with random (optionally NaN/inf/absurd) field values."""
    k = int(rng.integers(8))
    t_ms = int(rng.integers(0, 2**32))
    v = lambda s: _val(rng, s, absurd)  # noqa: E731
    if k == 0:
        return mav.MAVLink_attitude_message(t_ms, v(1), v(0.5), v(3), v(1), v(1), v(1))
    if k == 1:
        return mav.MAVLink_local_position_ned_message(t_ms, v(500), v(500), v(100), v(20), v(20), v(3))
    if k == 2:
        t_us = int(rng.integers(0, 2**32))
        pwm = [int(rng.integers(0, 65536)) for _ in range(16)]
        return mav.MAVLink_servo_output_raw_message(t_us, 0, *pwm)
    if k == 3:
        return mav.MAVLink_heartbeat_message(int(rng.integers(0, 40)), int(rng.integers(0, 20)),
                                             int(rng.integers(0, 256)), int(rng.integers(0, 2**32)),
                                             int(rng.integers(0, 9)), 3)  # fmt: skip
    if k == 4:
        t_us = int(rng.integers(0, 2**63))
        return mav.MAVLink_highres_imu_message(t_us, v(10), v(10), v(10), v(1), v(1), v(1), 0, 0, 0,
                                               1013, 0, 10, 20, int(rng.integers(0, 2**16)), 0)  # fmt: skip
    if k == 5:
        return mav.MAVLink_vfr_hud_message(v(20), v(20), int(rng.integers(0, 360)), 50, v(500), v(2))
    if k == 6:
        q = [v(0.5) for _ in range(4)]
        return mav.MAVLink_attitude_quaternion_message(t_ms, *q, v(1), v(1), v(1), [0, 0, 0, 0])
    return mav.MAVLink_global_position_int_message(
        t_ms, int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
        int(rng.integers(-2**31, 2**31)), 0, 0, 0, 0, int(rng.integers(0, 65536)))  # fmt: skip


_TX = mav.MAVLink(None, srcSystem=1, srcComponent=1)
_TX_SIGNED: dict[bytes, mav.MAVLink] = {}


def pack(msg: mav.MAVLink_message, seq: int, *, v1: bool = False, key: bytes | None = None,
         stamp: int = 1) -> bytes:
    tx = _TX
    if key is not None:
        tx = _TX_SIGNED.get(key)  # type: ignore[assignment]
        if tx is None:
            if len(_TX_SIGNED) > 8:
                _TX_SIGNED.clear()
            tx = _TX_SIGNED[key] = mav.MAVLink(None, srcSystem=1, srcComponent=1)
            tx.signing.secret_key = key
            tx.signing.sign_outgoing = True
            tx.signing.link_id = 0
        tx.signing.timestamp = stamp
    tx.seq = seq % 256
    return bytes(msg.pack(tx, force_mavlink1=v1))


class FramePool:
    """Pre-encoded frames (packing with pymavlink costs more than decoding): plain (MAVLink 2
    and a tenth MAVLink 1), with NaN/inf/absurd values, and signed with random keys."""

    def __init__(self, rng: np.random.Generator, n: int = 3000) -> None:
        self.plain = [pack(random_message(rng), s, v1=bool(rng.random() < 0.1)) for s in range(n)]
        self.absurd = [pack(random_message(rng, absurd=True), s) for s in range(n // 2)]
        self.signed: list[list[bytes]] = []
        for _ in range(4):
            key = rng.integers(0, 256, 32, dtype=np.uint8).tobytes()
            self.signed.append([pack(random_message(rng), s, key=key, stamp=1000 + s) for s in range(n // 6)])

    def pick(self, frames: list[bytes], rng: np.random.Generator, k: int) -> list[bytes]:
        i = int(rng.integers(0, max(len(frames) - k, 1)))
        return frames[i : i + k]


def decoder_input(kind: str, rng: np.random.Generator, pool: FramePool) -> tuple[bytes, Decoder]:
    """(bytes, a decoder to feed them to) of the given kind."""
    if kind == "random":
        data = rng.integers(0, 256, int(rng.integers(0, 768)), dtype=np.uint8)
        markers = rng.random(data.size) < 0.05
        data[markers] = 0xFD
        return data.tobytes(), Decoder()
    k = int(rng.integers(1, 7))
    frames = pool.pick(pool.plain, rng, k)
    if kind == "bitflip":
        buf = bytearray(b"".join(frames))
        for _ in range(int(rng.integers(1, 16))):
            buf[int(rng.integers(len(buf)))] ^= 1 << int(rng.integers(8))
        return bytes(buf), Decoder()
    if kind == "bad_crc":
        out = []
        for f in frames:
            b = bytearray(f)
            if rng.random() < 0.5:
                b[-1] ^= int(rng.integers(1, 256))
            out.append(bytes(b))
        return b"".join(out), Decoder()
    if kind == "truncated":
        out = [f[: int(rng.integers(1, len(f)))] if rng.random() < 0.4 else f for f in frames]
        return b"".join(out), Decoder()
    if kind == "overlong":
        out = []
        for f in frames:
            b = bytearray(f)
            if rng.random() < 0.5:
                b[1] = min(255, b[1] + int(rng.integers(1, 200)))  # length byte larger than the payload
                b += rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
            out.append(bytes(b))
        return b"".join(out), Decoder()
    if kind == "unknown_id":
        out = []
        for f in frames:
            b = bytearray(f)
            if b[0] == 0xFD and rng.random() < 0.5:
                mid = int(rng.integers(1 << 16, 1 << 24))  # far outside the dialect
                b[7:10] = mid.to_bytes(3, "little")
            out.append(bytes(b))
        return b"".join(out), Decoder()
    if kind in ("signed_no_key", "signed_wrong_key"):
        signed = pool.signed[int(rng.integers(len(pool.signed)))]
        dec = Decoder() if kind == "signed_no_key" else Decoder(signing_key=bytes(32))
        return b"".join(pool.pick(signed, rng, k)), dec
    if kind == "absurd_values":
        return b"".join(pool.pick(pool.absurd, rng, k)), Decoder()
    if kind == "mixed":
        out = []
        for f in frames:
            out.append(f)
            if rng.random() < 0.3:
                junk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)
                junk[rng.random(junk.size) < 0.1] = 0xFE
                out.append(junk.tobytes())
        return b"".join(out), Decoder()
    raise ValueError(kind)


def run_decoder(data: bytes, dec: Decoder, split: int, bound_s: float = TIME_BOUND_S) -> Outcome:
    o = Outcome()
    t0 = time.perf_counter()
    out = []
    try:
        with time_bound(bound_s):
            for i in range(0, len(data), max(split, 1)):
                out.extend(dec.feed(data[i : i + split]))
            out.extend(dec.close())
    except Hang:
        o.hang = True
    except Exception as exc:  # counting what escapes is the point
        o.escaped = f"{type(exc).__name__}: {exc}"
    o.seconds = time.perf_counter() - t0
    c = dec.counters
    o.rejected = {k: c[k] for k in REJECT_KEYS if c.get(k)}
    o.records = len(out)
    if dec.pending_bytes != 0 and o.escaped is None and not o.hang:
        o.escaped = f"pending bytes after close: {dec.pending_bytes}"
    if c["bytes_in"] != len(data) and o.escaped is None and not o.hang:
        o.escaped = f"bytes_in {c['bytes_in']} != {len(data)}"
    for r in out:
        p = record_problem(r.record)
        if p:
            o.bad_record = p
            break
    return o


# ---------------------------------------------------------------------------- files
def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    n = len(b)
    if n == 0:
        return bytes(b)
    if kind == "bitflip":
        for _ in range(int(rng.integers(1, 64))):
            b[int(rng.integers(n))] ^= 1 << int(rng.integers(8))
    elif kind == "truncate":
        b = b[: int(rng.integers(0, n))]
    elif kind == "delete_block":
        i = int(rng.integers(n))
        del b[i : i + int(rng.integers(1, 4096))]
    elif kind == "duplicate_block":
        i = int(rng.integers(n))
        blk = b[i : i + int(rng.integers(1, 4096))]
        j = int(rng.integers(n))
        b[j:j] = blk
    elif kind == "random_block":
        i = int(rng.integers(n))
        k = int(rng.integers(1, 4096))
        b[i : i + k] = rng.integers(0, 256, k, dtype=np.uint8).tobytes()
    elif kind == "timestamps":  # tlog: 8-byte big-endian µs timestamps before each frame
        for _ in range(int(rng.integers(1, 32))):
            i = int(rng.integers(max(n - 8, 1)))
            b[i : i + 8] = struct.pack(">Q", int(rng.integers(0, 2**63)))
    else:
        raise ValueError(kind)
    return bytes(b)


def _run_reader(path: Path, reader: Callable[[Path], object], bound_s: float) -> Outcome:
    o = Outcome()
    t0 = time.perf_counter()
    try:
        with time_bound(bound_s):
            r = reader(path)
            n = 0
            for item in r:  # type: ignore[attr-defined]
                n += 1
                p = record_problem(item.record)
                if p and o.bad_record is None:
                    o.bad_record = p
            o.records = n
            c = getattr(r, "counters", {}) or {}
            o.rejected = {k: int(v) for k, v in c.items() if v and k not in ("frames_ok", "bytes_in",
                          "tlog_records", "records")}  # fmt: skip
    except LogError as exc:
        o.log_error = str(exc).splitlines()[0] if str(exc) else "LogError"
        if "\n" in str(exc):
            o.escaped = "LogError message has more than one line"
    except Hang:
        o.hang = True
    except Exception as exc:  # counted, see Outcome
        o.escaped = f"{type(exc).__name__}: {exc}"
    o.seconds = time.perf_counter() - t0
    return o


def run_tlog(path: Path, bound_s: float = TIME_BOUND_S) -> Outcome:
    from onboard.sources.tlog import read_tlog

    return _run_reader(path, read_tlog, bound_s)


def run_ulog(path: Path, bound_s: float = 30.0) -> Outcome:
    from onboard.sources.ulog import read_ulog

    return _run_reader(path, read_ulog, bound_s)


def scratch_dir() -> Path:
    """A RAM-backed directory for mutated files when there is one."""
    for d in ("/dev/shm",):
        if os.path.isdir(d) and os.access(d, os.W_OK):
            return Path(d)
    import tempfile

    return Path(tempfile.gettempdir())


@dataclass
class Tally:
    """Counts over many inputs: inputs, escaped, hangs, bad records, inputs rejected by kind."""

    inputs: int = 0
    escaped: int = 0
    hangs: int = 0
    bad_records: int = 0
    log_errors: int = 0
    records: int = 0
    max_seconds: float = 0.0
    inputs_rejected_by: dict[str, int] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)

    def add(self, o: Outcome, label: str) -> None:
        self.inputs += 1
        self.records += o.records
        self.max_seconds = max(self.max_seconds, o.seconds)
        for k in o.rejected:
            self.inputs_rejected_by[k] = self.inputs_rejected_by.get(k, 0) + 1
        if o.log_error is not None:
            self.log_errors += 1
        bad = None
        if o.escaped is not None:
            self.escaped += 1
            bad = o.escaped
        if o.hang:
            self.hangs += 1
            bad = "hang"
        if o.bad_record is not None:
            self.bad_records += 1
            bad = o.bad_record
        if bad and len(self.examples) < 10:
            self.examples.append(f"{label}: {bad}")
