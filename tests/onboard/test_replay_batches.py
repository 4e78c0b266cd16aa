"""The replay's fast paths give exactly what the general ones give.

References: the decoder's general path (``Decoder.feed``: pymavlink's field layout and the
converters) for the fast decoder path (``Decoder.feed_frame``/``feed_frame_at``); the
record-by-record reader (``iter(TlogReader)``) and a pipeline fed every record one by one
(``record_kind``/``record_time_s`` per record, ``Estimator.feed`` of every record) for
``TlogReader.replay_batches`` with count-only messages; repeated ``RateMeter.note`` for
``RateMeter.note_many``. Random inputs come from seeded numpy Generators.
"""

from __future__ import annotations

import asyncio
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.cli import load_gain
from onboard.estimator import Estimator
from onboard.mavlink.decode import _FAST_FIELDS, _MSG_NAMES, Decoder, frame_crc_ok
from onboard.pipeline import COUNT_ONLY_MESSAGES, Pipeline, PipelineConfig
from onboard.rates import RateMeter
from onboard.record_kinds import record_kind, record_time_s
from onboard.records import Received
from onboard.rows import EstimateRow
from onboard.sources.tlog import read_tlog

# Values that hit every check of the converters: NaN, ±inf, past the limits, near them.
_SPECIAL = (math.nan, math.inf, -math.inf, 1e9, -1e9, 60.0, 7.0, 1.2, -1.05, 0.0, 1.0)


def _value(ftype: str, rng: np.random.Generator) -> object:
    if ftype in ("float", "double"):
        if rng.random() < 0.15:
            return float(np.float32(_SPECIAL[int(rng.integers(len(_SPECIAL)))]))
        return float(np.float32(rng.standard_normal()))
    if ftype == "char":
        return "x"
    nbytes = int("".join(c for c in ftype if c.isdigit()) or 8) // 8
    raw = bytes(nbytes) if rng.random() < 0.3 else rng.bytes(nbytes)  # zeros: trimmed payloads
    return int.from_bytes(raw, "little", signed=not ftype.startswith("uint"))


def _message(msgid: int, rng: np.random.Generator) -> Any:
    t = mav.mavlink_map[msgid]
    args: list[object] = []
    for ftype, n in zip(t.fieldtypes, t.array_lengths, strict=True):
        args.append([_value(ftype, rng) for _ in range(n)] if n else _value(ftype, rng))
    m = t(*args)
    if msgid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION and rng.random() < 0.5:
        m.q1, m.q2, m.q3, m.q4 = (float(np.float32(c)) for c in rng.standard_normal(4) * 0.5)  # norm off
    if msgid == mav.MAVLINK_MSG_ID_HIGHRES_IMU and rng.random() < 0.7:
        m.fields_updated |= 0b111000  # mostly updated gyros (else every one is rejected)
    if msgid in (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_SYSTEM_TIME) and rng.random() < 0.8:
        m.time_usec = m.time_unix_usec = int(rng.integers(0, 10**12))  # boot time, not Unix time
    return m


def _stream(rng: np.random.Generator, n: int) -> list[bytearray]:
    ids = [*sorted(_FAST_FIELDS), mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_HOME_POSITION,
           mav.MAVLINK_MSG_ID_WIND]  # fmt: skip
    packers = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)}
    frames = []
    for k in range(n):
        p = packers[1 + int(rng.random() < 0.2)]
        p.seq = int(rng.integers(256)) if rng.random() < 0.05 else (p.seq + 1) % 256  # some lost
        msg = _message(ids[int(rng.integers(len(ids)))], rng)
        frames.append(bytearray(msg.pack(p, force_mavlink1=bool(k % 9 == 0) and msg.id < 256)))
    return frames


def test_fast_decoder_path_equals_the_general_path_on_bad_values() -> None:
    """feed_frame (fast path for the messages of _FAST_FIELDS) = feed (pymavlink layout and the
    converters), records and every counter, on values that the checks reject."""
    rng = np.random.default_rng(11)
    frames = _stream(rng, 3000)
    slow, fast = Decoder(), Decoder()
    got_slow: list[Received] = []
    got_fast: list[Received] = []
    for k, frame in enumerate(frames):
        t = 1000.0 + 0.01 * k if k % 13 else None  # also frames without a receive time
        got_slow.extend(slow.feed(bytes(frame), t))
        got_fast.extend(fast.feed_frame(bytearray(frame), t, frame_crc_ok(frame) is True))
    assert got_fast == got_slow
    assert fast.counters == slow.counters
    assert fast.msg_counts == slow.msg_counts
    c = slow.counters
    assert c["nan_field"] > 100 and c["not_updated"] > 10 and c["epoch_time"] > 10 and c["lost"] > 0
    assert len(got_slow) > 1000


@pytest.mark.parametrize("count_only", [COUNT_ONLY_MESSAGES, frozenset(
    {"ATTITUDE", "VFR_HUD", "SERVO_OUTPUT_RAW", "HEARTBEAT", "WIND"})], ids=["runtime", "others"])
def test_count_only_and_rate_times_equal_the_records_they_stand_for(count_only: frozenset[str]) -> None:
    """With count_only and rate_times set, a decoder returns the same records less those of
    the count-only messages, counts those, and gives each record's rate-meter time
    (pipeline.record_kind / record_time_s of the record the general path returns)."""
    rng = np.random.default_rng(12)
    frames = _stream(rng, 3000)
    ref, lean = Decoder(), Decoder()
    names = {n: i for i, n in _MSG_NAMES.items()}
    lean.count_only = frozenset(names[k] for k in count_only)
    lean.rate_times = {}
    got_ref: list[Received] = []
    got_lean: list[Received] = []
    for k, frame in enumerate(frames):
        t = 1000.0 + 0.01 * k if k % 13 else None
        got_ref.extend(ref.feed(bytes(frame), t))
        got_lean.extend(lean.feed_frame(bytearray(frame), t, frame_crc_ok(frame) is True))
    kept = [r for r in got_ref if record_kind(r.record) not in count_only]
    assert got_lean == kept
    assert lean.skipped_records == len(got_ref) - len(kept) > 100
    expected: dict[str, list[float]] = {}
    for r in got_ref:
        tr = record_time_s(r)
        if tr is not None:
            expected.setdefault(record_kind(r.record), []).append(tr)
    assert lean.rate_times == expected
    assert lean.counters == ref.counters and lean.msg_counts == ref.msg_counts


def test_rate_meter_note_many_equals_note() -> None:
    """note_many(kind, times) per batch = note(kind, t) per sample: counts, means, windows."""
    rng = np.random.default_rng(13)
    one, many = RateMeter(window_s=2.0), RateMeter(window_s=2.0)
    t = 0.0
    for _ in range(200):
        batch: dict[str, list[float]] = {}
        for _ in range(int(rng.integers(0, 30))):
            t += float(rng.exponential(0.01)) - (0.05 if rng.random() < 0.02 else 0.0)  # some back
            kind = ("A", "B", "C")[int(rng.integers(3))]
            one.note(kind, t)
            batch.setdefault(kind, []).append(t)
        for kind, times in batch.items():
            many.note_many(kind, times)
        assert many.rates() == one.rates()
    assert one.count("A") == many.count("A") > 500


def _flight_with_damage(tmp_path: Path) -> Path:
    """A 20 s sitl flight (every message sitl sends, count-only ones included), with some bytes
    damaged (seeded): resyncs, bad CRCs and recovered frames go through the slow paths too."""
    from sitl.scenario import FlightConfig, fly

    p = tmp_path / "f.tlog"
    fly(FlightConfig(scenario="passes", seed=5, duration_s=20.0, turbulence="light", tlog_path=str(p)))
    data = bytearray(p.read_bytes())
    rng = np.random.default_rng(14)
    for i in rng.choice(len(data), size=60, replace=False):
        data[int(i)] ^= int(rng.integers(1, 256))
    bad = tmp_path / "damaged.tlog"
    bad.write_bytes(bytes(data) + struct.pack(">Q", 1) + b"\xfd\x10")  # and a truncated tail
    return bad


def test_replay_batches_equal_the_record_iterator(tmp_path: Path) -> None:
    """Concatenated batch items = the reader's records less the count-only ones; counters,
    message counts, skipped counts and rate times agree with the records."""
    log = _flight_with_damage(tmp_path)
    reader = read_tlog(log)
    ref = list(reader)
    ref_counters, ref_counts = reader.counters, reader.msg_counts
    items: list[Received] = []
    skipped = 0
    times: dict[str, list[float]] = {}
    batches = list(reader.replay_batches(50, COUNT_ONLY_MESSAGES))
    assert all(len(b.items) >= 50 for b in batches[:-1])  # only the last one may be shorter
    for b in batches:
        items.extend(b.items)
        skipped += b.skipped
        for k, v in b.rate_times.items():
            times.setdefault(k, []).extend(v)
    assert items == [r for r in ref if record_kind(r.record) not in COUNT_ONLY_MESSAGES]
    assert skipped == len(ref) - len(items) > 1000
    assert reader.counters == ref_counters and reader.msg_counts == ref_counts
    assert ref_counters["bad_crc"] > 0 and ref_counters["tlog_resync"] > 0
    expected: dict[str, list[float]] = {}
    for r in ref:
        t = record_time_s(r)
        if t is not None:
            expected.setdefault(record_kind(r.record), []).append(t)
    assert times == expected


class _ListSink:
    def __init__(self) -> None:
        self.rows: list[EstimateRow] = []

    def write(self, row: EstimateRow) -> None:
        self.rows.append(row)

    def close(self) -> None:
        pass


@pytest.mark.parametrize("gain_name", [None, "mtd_nominal_va.npz"])
def test_batched_replay_equals_a_record_by_record_replay(tmp_path: Path, gain_name: str | None) -> None:
    """The pipeline's tlog replay (batches, count-only records not built) = the pipeline fed
    every record one by one (a plain iterator): same rows, bit for bit, and the same summary
    (records, estimator counters, rates) -- so feeding the count-only records to the
    estimator changes nothing but its record count. (Record by record: the columnar replay is
    compared with it in test_replay_columns.py.)"""
    from onboard.cli import shipped_gain_path

    gain = load_gain(None if gain_name is None else str(shipped_gain_path(gain_name)))
    log = _flight_with_damage(tmp_path)
    runs = []
    for source in (read_tlog(log), iter(list(read_tlog(log)))):
        sink = _ListSink()
        pipe = Pipeline(Estimator(gain), [sink], cfg=PipelineConfig(replay_columns=False))
        summary = asyncio.run(pipe.run_replay(source))
        summary.pop("elapsed_s")
        runs.append((sink.rows, summary))
    (rows_a, sum_a), (rows_b, sum_b) = runs
    assert sum_a == sum_b
    assert len(rows_a) == len(rows_b) > 500 and sum_a["rows_valid"] > 0
    for a, b in zip(rows_a, rows_b, strict=True):
        assert (a.time_s, a.valid, a.reason, a.time_usec) == (b.time_s, b.valid, b.reason, b.time_usec)
        for fa, fb in ((a.wind_ned_mps, b.wind_ned_mps), (a.cov_ned, b.cov_ned)):
            assert fa.tobytes() == fb.tobytes()
    assert set(COUNT_ONLY_MESSAGES) & set(sum_a["rates_hz"])  # the flight has count-only messages


def test_handed_over_row_equals_the_constructed_one() -> None:
    """EstimateRow.handed_over = EstimateRow(...) (fields, values, read-only arrays), with the
    same refusals (reference: the dataclass constructor and its __post_init__)."""
    from onboard.rows import NAN3_RO, NAN33_RO

    rng = np.random.default_rng(15)
    w, v, c, x = rng.standard_normal(3), rng.random(3), rng.standard_normal((3, 3)), rng.standard_normal(3)
    ref = EstimateRow(time_s=1.5, valid=True, wind_ned_mps=w, var_ned_m2ps2=v, cov_ned=c, reason="",
                      parametric=True, position_ned_m=x, time_usec=1500000)  # fmt: skip
    got = EstimateRow.handed_over(1.5, True, w.copy(), v.copy(), c.copy(), "", True, x.copy(), 1500000)
    assert repr(got) == repr(ref) and list(vars(got)) == list(vars(ref))
    for name in ("wind_ned_mps", "var_ned_m2ps2", "cov_ned", "position_ned_m"):
        assert not getattr(got, name).flags.writeable
    bad = EstimateRow.handed_over(2.0, False, NAN3_RO, NAN3_RO, NAN33_RO, "stale: x", False)
    ref_bad = EstimateRow.invalid(2.0, "stale: x")
    assert repr(bad) == repr(ref_bad)
    with pytest.raises(ValueError):
        bad.wind_ned_mps.setflags(write=True)  # shared by every invalid row: stays read-only
    with pytest.raises(ValueError):
        EstimateRow.handed_over(1.0, True, NAN3_RO, v.copy(), c.copy(), "", True)  # valid needs a wind
    with pytest.raises(ValueError):
        EstimateRow.handed_over(1.0, False, w.copy(), v.copy(), c.copy(), "", True)  # invalid: a reason
    with pytest.raises(ValueError):
        EstimateRow.handed_over(1.0, True, w[:2].copy(), v.copy(), c.copy(), "", True)  # shape
    with pytest.raises(ValueError):
        EstimateRow.handed_over(1.0, True, w.copy(), v.copy(), c.copy(), "a\nb", True)  # one line
