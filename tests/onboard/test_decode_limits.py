"""Every decoding path takes its accept rules and limits from the one table (onboard.mavlink.limits).

For each rule, a frame that breaks it is rejected under the same counter by the general
per-frame path (``Decoder.feed``), the verified tlog path (``Decoder.feed_tlog``) and the
columnar replay (``onboard.fastpath.columns``: its vectorised rule rejects the row, the batch
ends before it and the per-record path counts it); and tightening a limit in the table (a
monkeypatch of onboard.mavlink.limits) changes all of them, so none holds a copy.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.fastpath import columns
from onboard.fastpath.columns import ColumnBatch
from onboard.mavlink import limits
from onboard.mavlink.conversion import FAST, LAYOUTS
from onboard.mavlink.decode import Decoder
from onboard.mavlink.framing import REV8, TS
from onboard.sources.tlog import read_tlog

_CLEAN_BEFORE = columns.COLUMN_MIN + 44  # clean records before the bad one: a column batch


def _message(msgid: int, **values: float) -> object:
    """A plausible message of msgid (every rule satisfied), with ``values`` set."""
    base: dict[int, dict[str, float]] = {
        mav.MAVLINK_MSG_ID_ATTITUDE: dict(roll=0.1, pitch=0.05, yaw=1.0, rollspeed=0.01, pitchspeed=0.0,
                                          yawspeed=0.02),
        mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: dict(q1=1.0, q2=0.0, q3=0.0, q4=0.0),
        mav.MAVLINK_MSG_ID_HIGHRES_IMU: dict(time_usec=5_000_000, xgyro=0.01, fields_updated=0b111000),
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: dict(x=10.0, vx=15.0),
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: dict(lat=473_000_000, lon=85_000_000),
        mav.MAVLINK_MSG_ID_VFR_HUD: dict(airspeed=15.0, groundspeed=14.0, alt=500.0),
        mav.MAVLINK_MSG_ID_WIND_COV: dict(time_usec=5_000_000, wind_x=3.0, wind_y=-2.0),
        mav.MAVLINK_MSG_ID_WIND: dict(direction=90.0, speed=3.0),
    }  # fmt: skip
    t = mav.mavlink_map[msgid]
    m = t(*[[0] * n if n else 0 for n in t.array_lengths])
    for k, v in {**base.get(msgid, {}), **values}.items():
        setattr(m, k, v)
    if hasattr(m, "time_boot_ms"):
        m.time_boot_ms = 5000
    return m


# (message, field values that break one rule, the counter it is rejected under)
VIOLATIONS = [
    (mav.MAVLINK_MSG_ID_ATTITUDE, {"roll": 7.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_ATTITUDE, {"pitch": 1.7}, "nan_field"),
    (mav.MAVLINK_MSG_ID_ATTITUDE, {"yawspeed": 60.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_ATTITUDE, {"yaw": math.nan}, "nan_field"),
    (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, {"q1": 0.5, "q2": 0.5, "q3": 0.5}, "nan_field"),  # norm
    (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, {"q2": math.inf}, "nan_field"),
    (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, {"rollspeed": -60.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_HIGHRES_IMU, {"fields_updated": 0b011000}, "not_updated"),
    (mav.MAVLINK_MSG_ID_HIGHRES_IMU, {"zgyro": 60.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_HIGHRES_IMU, {"time_usec": 1_700_000_000_000_000}, "epoch_time"),
    (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, {"z": 2e7}, "nan_field"),
    (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, {"vy": 2000.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, {"lat": 950_000_000}, "nan_field"),
    (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, {"lon": -1_850_000_000}, "nan_field"),
    (mav.MAVLINK_MSG_ID_VFR_HUD, {"airspeed": 2000.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_VFR_HUD, {"alt": 2e7}, "nan_field"),
    (mav.MAVLINK_MSG_ID_WIND_COV, {"wind_y": 200.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_WIND_COV, {"time_usec": 1_700_000_000_000_000}, "epoch_time"),
    (mav.MAVLINK_MSG_ID_WIND, {"speed": 200.0}, "nan_field"),
    (mav.MAVLINK_MSG_ID_WIND, {"direction": 1000.0}, "nan_field"),
]

# (a limit of the table, tightened to, a message and field value within the old limit only)
TIGHTENED = [
    ("MAX_ANGLE_RAD", 1.0, mav.MAVLINK_MSG_ID_ATTITUDE, {"roll": 1.5}),
    ("MAX_PITCH_RAD", 0.2, mav.MAVLINK_MSG_ID_ATTITUDE, {"pitch": 0.5}),
    ("MAX_RATE_RADPS", 1.0, mav.MAVLINK_MSG_ID_ATTITUDE, {"rollspeed": 2.0}),
    ("MAX_RATE_RADPS", 1.0, mav.MAVLINK_MSG_ID_HIGHRES_IMU, {"ygyro": 2.0}),
    ("MAX_RATE_RADPS", 1.0, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, {"yawspeed": 2.0}),
    ("QUAT_NORM_TOL", 0.01, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, {"q1": 0.95}),
    ("MAX_POS_M", 100.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, {"x": 200.0}),
    ("MAX_SPEED_MPS", 10.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, {"vz": 20.0}),
    ("MAX_SPEED_MPS", 10.0, mav.MAVLINK_MSG_ID_VFR_HUD, {"climb": 20.0}),
    ("MAX_POS_M", 100.0, mav.MAVLINK_MSG_ID_VFR_HUD, {"alt": 200.0}),
    ("MAX_LAT_DEG", 40.0, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, {}),
    ("UNIX_TIME_MIN_US", 1_000_000, mav.MAVLINK_MSG_ID_HIGHRES_IMU, {}),
    ("MAX_WIND_MPS", 1.0, mav.MAVLINK_MSG_ID_WIND_COV, {}),
    ("MAX_WIND_MPS", 1.0, mav.MAVLINK_MSG_ID_WIND, {}),
]


def _frame(msg: object, seq: int) -> bytes:
    p = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    p.seq = seq % 256
    return bytes(msg.pack(p))  # type: ignore[attr-defined]


def _counter_by_feed(msg: object) -> dict[str, int]:
    dec = Decoder()
    dec.feed(_frame(msg, 0), 1.0)
    dec.close()
    assert dec.counters["frames_ok"] == 1
    return dec.counters


def _counter_by_feed_tlog(msg: object) -> dict[str, int]:
    """Decoder.feed_tlog on one tlog record; it must take the record (a message of its set)."""
    buf = bytearray(TS.pack(1_700_000_000_000_000) + _frame(msg, 0))
    dec = Decoder()
    counts = {"tlog_records": 0, "tlog_time_backwards": 0}
    out: list[object] = []
    pos, _ = dec.feed_tlog(buf, buf.translate(REV8), 0, None, counts, out, 1 << 20)  # type: ignore[arg-type]
    assert pos == len(buf) and counts["tlog_records"] == 1 and dec.counters["frames_ok"] == 1
    return dec.counters


def _rule_accepts_many(msgid: int, msg: object) -> bool:
    """The columnar replay's rule (columns._hot_table) on the frame's payload, as an array row."""
    lay = FAST[msgid]
    assert lay.dtype is not None
    payload = _frame(msg, 0)[10:-2].ljust(lay.size, b"\0")[: lay.size]
    arr = np.frombuffer(payload, dtype=lay.dtype)
    return bool(columns._hot_table()[msgid].ok([arr[f"f{k}"] for k in lay.pick_index])[0])


def _replay_columns(tmp_path: Path, msgid: int, bad: object) -> tuple[dict[str, int], int, int]:
    """A tlog of clean ATTITUDE records, ``bad`` after _CLEAN_BEFORE of them, more clean ones
    behind: (the reader's counters, records in column batches, records in all)."""
    frames = [_frame(_message(mav.MAVLINK_MSG_ID_ATTITUDE), k) for k in range(_CLEAN_BEFORE)]
    frames.append(_frame(bad, _CLEAN_BEFORE))
    frames += [_frame(_message(mav.MAVLINK_MSG_ID_ATTITUDE), k) for k in range(_CLEAN_BEFORE + 1, 700)]
    log = tmp_path / "rule.tlog"
    log.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + 10_000 * k) + f
                             for k, f in enumerate(frames)))  # fmt: skip
    reader = read_tlog(log)
    in_columns = total = 0
    for b in reader.replay_batches(256, (), columns=True):
        n = len(b) if isinstance(b, ColumnBatch) else len(b.items)
        in_columns += n if isinstance(b, ColumnBatch) else 0
        total += n
    return reader.counters, in_columns, total


def _reject_everywhere(tmp_path: Path, msgid: int, msg: object) -> set[str]:
    """The counters that rose, by every path (asserted equal across the paths)."""
    keys = ("nan_field", "epoch_time", "not_updated")
    by_feed = {k for k in keys if _counter_by_feed(msg)[k]}
    assert len(by_feed) <= 1
    if msgid in FAST:  # the verified tlog path takes this message
        tlog = _counter_by_feed_tlog(msg)
        assert {k for k in keys if tlog[k]} == by_feed
    counters, in_columns, total = _replay_columns(tmp_path, msgid, msg)
    assert {k for k in keys if counters[k]} == by_feed
    assert total == 700 - len(by_feed) and in_columns >= columns.COLUMN_MIN
    if msgid in limits.COLUMNAR_IDS:
        assert _rule_accepts_many(msgid, msg) == (not by_feed)
    return by_feed


@pytest.mark.parametrize(("msgid", "values", "counter"), VIOLATIONS)
def test_a_frame_breaking_a_rule_is_rejected_under_the_same_counter_by_every_path(
    tmp_path: Path, msgid: int, values: dict[str, float], counter: str
) -> None:
    assert _reject_everywhere(tmp_path, msgid, _message(msgid)) == set()  # the base message is clean
    assert _reject_everywhere(tmp_path, msgid, _message(msgid, **values)) == {counter}


@pytest.mark.parametrize(("name", "tight", "msgid", "values"), TIGHTENED)
def test_a_limit_tightened_in_the_table_is_tightened_for_every_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, tight: float, msgid: int,
    values: dict[str, float],
) -> None:  # fmt: skip
    msg = _message(msgid, **values)
    assert _reject_everywhere(tmp_path, msgid, msg) == set()
    monkeypatch.setattr(limits, name, tight)
    if name == "QUAT_NORM_TOL":
        monkeypatch.setattr(limits, "Q_LIM", 1.0 + tight)
    expected = "epoch_time" if name == "UNIX_TIME_MIN_US" else "nan_field"
    assert _reject_everywhere(tmp_path, msgid, msg) == {expected}


def test_the_columnar_rules_are_the_tables() -> None:
    """The columnar replay's table is limits.RULES' vectorised rules, for the same messages."""
    hot = columns._hot_table()
    assert set(hot) == set(limits.COLUMNAR_IDS)
    for msgid, h in hot.items():
        assert h.ok is limits.RULES[msgid].ok
        assert LAYOUTS[msgid].pick_index and FAST[msgid] is LAYOUTS[msgid]
