"""The columnar tlog replay (onboard.fastpath.columns, Estimator.feed_columns) gives what the
record-by-record replay gives.

References: pymavlink's ``x25crc`` for the whole-array CRC; ``struct.unpack`` for the numpy
payload dtypes; decode.py's per-record fast converters (``_fast_*``, ``_check_*``) for the
whole-array range checks; the tlog reader without columns (``replay_batches(columns=False)``:
the per-record decoder) for the decoded columns, counters and rate times; the pipeline
without columns (``PipelineConfig(replay_columns=False)``: ``Estimator.feed`` of every record)
for the rows and the summary. Rows agree to rounding (1e-12: the columnar path batches the
filter steps, Filter.step_many, whose sums are ordered differently), validity, reasons and
times exactly. Random inputs come from seeded numpy Generators.
"""

from __future__ import annotations

import asyncio
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.generator.mavcrc import x25crc

from onboard.cli import load_gain
from onboard.estimator import Estimator
from onboard.fastpath import columns
from onboard.fastpath.columns import ColumnBatch
from onboard.fastpath.vectorized import crc_many, struct_dtype
from onboard.mavlink.conversion import FAST as _FAST
from onboard.mavlink.limits import Reject as _Reject
from onboard.pipeline import COUNT_ONLY_MESSAGES, Pipeline, PipelineConfig
from onboard.records import Received
from onboard.rows import EstimateRow, invalid_step_row, step_row
from onboard.sources.tlog import read_tlog
from tests.onboard.test_replay_batches import _flight_with_damage, _ListSink, _message, _stream


def test_crc_many_equals_pymavlink_x25crc() -> None:
    rng = np.random.default_rng(21)
    for length in (1, 9, 37, 60):
        rows = rng.integers(0, 256, (40, length), dtype=np.uint8)
        extra = int(rng.integers(256))
        got = crc_many(rows, extra)
        for i in range(rows.shape[0]):
            ref = x25crc(bytes(rows[i]))
            ref.accumulate([extra])
            assert int(got[i]) == ref.crc


def test_struct_dtype_rows_equal_struct_unpack() -> None:
    """Every dialect payload format without strings: structured rows = struct.unpack tuples."""
    rng = np.random.default_rng(22)
    n_checked = 0
    for t in mav.mavlink_map.values():
        dt = struct_dtype(t.unpacker.format)
        if dt is None:
            assert "s" in t.unpacker.format or "c" in t.unpacker.format
            continue
        assert dt.itemsize == t.unpacker.size
        raw = rng.integers(0, 256, (20, dt.itemsize), dtype=np.uint8)
        head = min(4, dt.itemsize)
        raw[:10, :head] = rng.integers(0, 2, (10, head))  # some small values too
        rows = raw.view(dt).ravel().tolist()
        for i in range(raw.shape[0]):
            ref = t.unpacker.unpack(bytes(raw[i]))
            assert len(rows[i]) == len(ref)
            assert all((a == b) or (a != a and b != b) for a, b in zip(rows[i], ref, strict=True))
        n_checked += 1
    assert n_checked > 150


@pytest.mark.parametrize("msgid", sorted(columns._hot_table()))
def test_whole_array_checks_equal_the_converters(msgid: int) -> None:
    """_Hot.ok (accepted rows, on arrays) = the per-record converter not raising _Reject, on
    values that hit every check (NaN, ±inf, past and near the limits; seeded)."""
    rng = np.random.default_rng(23 + msgid)
    fast = _FAST[msgid]
    assert fast.dtype is not None and fast.convert is not None
    hot = columns._hot_table()[msgid]
    payloads = []
    for _ in range(400):
        m = _message(msgid, rng)
        payloads.append(m.pack(mav.MAVLink(None))[10:-2].ljust(fast.size, b"\0")[: fast.size])
    arr = np.frombuffer(b"".join(payloads), dtype=fast.dtype)
    ok = hot.ok([arr[f"f{k}"] for k in fast.pick_index])
    ref = []
    for p in payloads:
        fields = fast.pick(fast.unpacker.unpack(p))
        try:
            (fast.check or fast.convert)(fields)
            ref.append(True)
        except _Reject:
            ref.append(False)
    assert ok.tolist() == ref
    # (SYSTEM_TIME has no check; SERVO_OUTPUT_RAW's uint32 time can never be a Unix time)
    assert 0 < sum(ref) < len(ref) or msgid in (
        mav.MAVLINK_MSG_ID_SYSTEM_TIME,
        mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    )


def _read(
    log: Path, cols: bool, count_only: frozenset[str] = COUNT_ONLY_MESSAGES
) -> tuple[list[Received], int, dict[str, list[float]], Any, Any, int]:
    reader = read_tlog(log)
    items: list[Received] = []
    skipped = n_batches = 0
    times: dict[str, list[float]] = {}
    for b in reader.replay_batches(256, count_only, columns=cols):
        if isinstance(b, ColumnBatch):
            n_batches += 1
            items.extend(b.records())
        else:
            items.extend(b.items)
        skipped += b.skipped
        for k, v in b.rate_times.items():
            times.setdefault(k, []).extend(v)
    return items, skipped, times, reader.counters, reader.msg_counts, n_batches


def _random_tlog(path: Path, n: int, seed: int) -> Path:
    """Random frames of every hot message and others, with bad values and lost numbers
    (test_replay_batches._stream), as tlog records 10 ms apart."""
    frames = _stream(np.random.default_rng(seed), n)
    path.write_bytes(
        b"".join(
            struct.pack(">Q", 1_700_000_000_000_000 + 10_000 * k) + bytes(f) for k, f in enumerate(frames)
        )
    )
    return path


def test_columns_equal_the_per_record_decoder(tmp_path: Path) -> None:
    """Records (ColumnBatch.records()), skipped counts, rate times, counters and message
    counts of a replay with columns = without, on a sitl flight (as columns), the same with
    damaged bytes (mostly record by record) and random frames (bad values, lost frames)."""
    damaged = _flight_with_damage(tmp_path)
    for log, min_batches in (
        (tmp_path / "f.tlog", 1),
        (damaged, 0),
        (_random_tlog(tmp_path / "r.tlog", 4000, 24), 0),
    ):
        a, b = _read(log, False), _read(log, True)
        assert b[0] == a[0] and len(a[0]) > 1000
        assert b[1:5] == a[1:5]
        assert b[5] >= min_batches and a[5] == 0
    # nothing count-only: the checked-only messages (ATTITUDE_QUATERNION, GLOBAL_POSITION_INT,
    # SYSTEM_TIME) are built, by the per-record paths (they have no column)
    a, b = _read(tmp_path / "f.tlog", False, frozenset()), _read(tmp_path / "f.tlog", True, frozenset())
    assert b[0] == a[0] and b[1:5] == a[1:5] and a[1] == 0


def _replay(log: Path, gain_name: str | None, cols: bool) -> tuple[list[EstimateRow], dict[str, Any]]:
    from onboard.cli import shipped_gain_path

    gain = load_gain(None if gain_name is None else str(shipped_gain_path(gain_name)))
    sink = _ListSink()
    pipe = Pipeline(Estimator(gain), [sink], cfg=PipelineConfig(replay_columns=cols))
    summary = asyncio.run(pipe.run_replay(read_tlog(log)))
    summary.pop("elapsed_s")
    return sink.rows, summary


def _assert_same(a: list[EstimateRow], b: list[EstimateRow]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.time_s, x.valid, x.reason, x.time_usec) == (y.time_s, y.valid, y.reason, y.time_usec)
        if x.valid:
            np.testing.assert_allclose(x.wind_ned_mps, y.wind_ned_mps, rtol=0, atol=1e-12)
            np.testing.assert_allclose(x.cov_ned, y.cov_ned, rtol=1e-9, atol=1e-15)
            assert x.position_ned_m is not None and y.position_ned_m is not None
            assert x.position_ned_m.tobytes() == y.position_ned_m.tobytes()
        # the total covariance and the turbulence estimate (issue #14), valid and converging rows
        assert (x.cov_total_ned is None) == (y.cov_total_ned is None)
        if x.cov_total_ned is not None:
            assert x.valid or x.reason.startswith(("converging", "model mismatch"))
            np.testing.assert_allclose(x.cov_total_ned, y.cov_total_ned, rtol=1e-9, atol=1e-15)
        assert x.turb_var_horiz_m2ps2 == y.turb_var_horiz_m2ps2
        assert x.turb_var_vert_m2ps2 == y.turb_var_vert_m2ps2
        # the consistency monitor's state (issue #18): the same, its NIS to rounding (the
        # columns' innovations come from the lifted system's outputs, not x[sel] directly)
        cx, cy = x.consistency, y.consistency
        assert (cx is None) == (cy is None)
        if cx is not None and cy is not None:
            assert (cx.status, cx.window_s, cx.checked_s) == (cy.status, cy.window_s, cy.checked_s)
            assert cx.reason == cy.reason
            for u, v in ((cx.nis, cy.nis), (cx.lag1, cy.lag1), ((cx.ratio,), (cy.ratio,))):
                assert [a is None for a in u] == [b is None for b in v]
                np.testing.assert_allclose([a for a in u if a is not None], [b for b in v if b is not None],
                                           rtol=1e-9, atol=1e-12)  # fmt: skip


def _assert_same_summary(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Summaries equal, exactly but for the consistency section's NIS figures (to rounding, as
    in _assert_same)."""
    a, b = dict(a), dict(b)
    ea, eb = dict(a.pop("estimator")), dict(b.pop("estimator"))
    ca, cb = ea.pop("consistency"), eb.pop("consistency")
    assert (a, ea) == (b, eb)
    num = ("max_nis", "max_ratio", "lag1_model")
    assert {k: v for k, v in ca.items() if k not in num} == {k: v for k, v in cb.items() if k not in num}
    for k in num:
        va = list(ca[k].values()) if isinstance(ca[k], dict) else [ca[k]]
        vb = list(cb[k].values()) if isinstance(cb[k], dict) else [cb[k]]
        assert [x is None for x in va] == [x is None for x in vb]
        fa, fb = [x for x in va if x is not None], [x for x in vb if x is not None]
        np.testing.assert_allclose(fa, fb, rtol=1e-9)


def _faulty(src: Path, dst: Path) -> Path:
    """src's records with faults the columns must leave to feed: a duplicated run of records
    (duplicates), two swapped records (reordered), and a jump of the boot clock (a reboot)."""
    data = src.read_bytes()
    recs: list[bytes] = []
    p = 0
    while p + 10 < len(data):
        n = data[p + 9] + (12 if data[p + 8] == 0xFD else 8)
        recs.append(data[p : p + 8 + n])
        p += 8 + n
    k = len(recs)
    recs[k // 4 : k // 4] = recs[k // 4 - 40 : k // 4]  # duplicates (and sequence numbers)
    recs[k // 2], recs[k // 2 + 7] = recs[k // 2 + 7], recs[k // 2]  # reordered
    dst.write_bytes(b"".join(recs) + b"".join(recs[: k // 5]))  # the start again: a reboot
    return dst


@pytest.mark.parametrize("gain_name", [None, "mtd_nominal_va.npz"])
def test_columnar_replay_equals_the_record_by_record_replay(tmp_path: Path, gain_name: str | None) -> None:
    """Rows (1e-12) and summary (exactly: records, estimator counters and stream rates, rates,
    decoder counters) of a pipeline replay with columns = without, on a damaged sitl flight
    and on one with duplicates, a reordered pair and a reboot."""
    damaged = _flight_with_damage(tmp_path)  # (and its clean original, f.tlog)
    for log in (damaged, _faulty(tmp_path / "f.tlog", tmp_path / "faulty.tlog")):
        rows_a, sum_a = _replay(log, gain_name, False)
        rows_b, sum_b = _replay(log, gain_name, True)
        _assert_same_summary(sum_b, sum_a)
        _assert_same(rows_b, rows_a)
        assert sum_a["rows_valid"] > 100
    assert sum_a["estimator"]["duplicates"] > 0 and sum_a["estimator"]["reboots"] > 0


def test_columnar_replay_equals_record_by_record_on_real_tlogs(real_data_dir: Path) -> None:
    logs = sorted(real_data_dir.glob("*.tlog"))
    if not logs:
        pytest.skip("no tlog in ../shared/data/real")
    for log in logs:
        rows_a, sum_a = _replay(log, None, False)
        rows_b, sum_b = _replay(log, None, True)
        _assert_same_summary(sum_b, sum_a)
        _assert_same(rows_b, rows_a)


def test_feed_columns_declines_what_it_cannot_take() -> None:
    """A batch whose attitude times go back (a reordered sample) is not taken: None, state
    unchanged, and feeding its records then gives what feed gives."""
    gain = load_gain(None)
    log_rows: list[EstimateRow] = []
    est = Estimator(gain)
    cols = tuple(columns.StreamColumns() for _ in range(5))
    att = cols[columns.K_ATTITUDE]
    att.t_us = np.array([1_000_000, 1_020_000, 1_010_000])
    att.vals = np.zeros((3, 6))
    att.recv_s = np.array([1.0, 1.02, 1.03])
    att.header = np.array([(1, 1, i) for i in range(3)])
    batch = ColumnBatch(np.full(3, columns.K_ATTITUDE), np.arange(3), cols, [])
    before = est.summary()
    assert est.feed_columns(batch) is None
    assert est.summary() == before
    for item in batch.records():
        log_rows.extend(est.feed(item))
    assert est.counters.reordered == 1


def test_step_rows_equal_handed_over_rows() -> None:
    """step_row / invalid_step_row = EstimateRow.handed_over (fields, values, read-only arrays)."""
    from onboard.rows import NAN3_RO, NAN33_RO

    rng = np.random.default_rng(25)
    w, c, x = rng.standard_normal(3), rng.standard_normal((3, 3)), rng.standard_normal(3)
    ref = EstimateRow.handed_over(1.5, True, w.copy(), c.copy().diagonal(), c.copy(), "", True, x.copy(), 7)
    got = step_row(1.5, w.copy(), c.copy(), True, x.copy(), 7)
    assert repr(got) == repr(ref) and list(vars(got)) == list(vars(ref))
    for name in ("wind_ned_mps", "var_ned_m2ps2", "cov_ned", "position_ned_m"):
        assert not getattr(got, name).flags.writeable
    bad = invalid_step_row(2.0, "stale: x", False, 9)
    assert repr(bad) == repr(
        EstimateRow.handed_over(2.0, False, NAN3_RO, NAN3_RO, NAN33_RO, "stale: x", False, None, 9)
    )
    with pytest.raises(ValueError):
        step_row(1.0, np.full(3, np.nan), c.copy(), True, x.copy(), 1)
    with pytest.raises(ValueError):
        invalid_step_row(1.0, "", True, 1)


@pytest.mark.parametrize(("gain_name", "k"), [(None, 300), (None, 5), (None, 64), ("mtd_nominal_va.npz", 77)])
def test_step_many_equals_step_ned_step_by_step(gain_name: str | None, k: int) -> None:
    """Filter.step_many (the lifted recursion, 16 steps per block, and the rest step by step)
    = step_ned k times: states, means, covariances to rounding (reference: the per-step
    product [x+; z] = O [x; du; dy], Eq. (42), (41c)); k below, at and between multiples of
    the block; two calls in a row, the second after a heading change."""
    from onboard.filter import WindFilter

    shipped = Path(__file__).parents[2] / "onboard" / "data"
    gain = load_gain(None if gain_name is None else str(shipped / gain_name))
    rng = np.random.default_rng(26)
    one, many = WindFilter(gain), WindFilter(gain)
    for psi in (0.7, -2.1):
        uy = rng.standard_normal((k, gain.n_u + gain.n_y)) * 0.1
        for f in (one, many):
            f.set_track_heading(np.cos(psi), np.sin(psi))
        ref = [one.step_ned(list(r[: gain.n_u]), list(r[gain.n_u :])) for r in uy.tolist()]
        means, covs = many.step_many(uy)
        scale = max(float(np.abs(np.array([m for m, _ in ref])).max()), 1e-3)
        np.testing.assert_allclose(means, np.array([m for m, _ in ref]), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(covs, np.array([c for _, c in ref]), rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(many.state, one.state, rtol=0, atol=1e-12 * float(np.abs(one.state).max()))
    assert many.n_steps == one.n_steps == 2 * k


def test_write_many_equals_write(tmp_path: Path) -> None:
    """CsvSink / JsonlSink.write_many(rows) writes what write(row) of each writes."""
    from onboard.sinks.csv_sink import CsvSink
    from onboard.sinks.jsonl_sink import JsonlSink

    rng = np.random.default_rng(27)
    rows = []
    for k in range(50):
        if k % 3 == 0:
            rows.append(invalid_step_row(0.02 * k, "rate: position 3.0 Hz, established 30.0 Hz", True, k))
        else:
            w, c, x = rng.standard_normal(3), np.diag(rng.random(3)), rng.standard_normal(3)
            rows.append(step_row(0.02 * k, w, c, True, x, k))
    for cls in (CsvSink, JsonlSink):
        a, b = tmp_path / f"a{cls.__name__}", tmp_path / f"b{cls.__name__}"
        with cls(a) as one:
            for r in rows:
                one.write(r)
        with cls(b) as many:
            many.write_many(rows[:20])
            many.write_many(rows[20:])
        assert b.read_text() == a.read_text() and a.read_text().count("\n") >= 50


def _walk_reference(nxt: np.ndarray, m: int, limit: int) -> tuple[list[int], int, bool]:
    """The chain walked one record at a time (what columns._walk finds by pointer doubling)."""
    rel: list[int] = []
    i = 0
    for _ in range(limit):
        j = int(nxt[i])
        if j < 0:
            return rel, i, True
        rel.append(i)
        i = j
        if i >= m:
            return rel, i, False
    return rel, i, False


def test_walk_taking_exactly_limit_records_is_not_broken() -> None:
    """The limit reached at an offset without a frame: not broken (the one-at-a-time walk's
    answer; the framing stops for the limit, not for a fault)."""
    nxt = np.full(100, -1, dtype=np.int32)
    nxt[0], nxt[5] = 5, 10
    cand = np.flatnonzero(nxt >= 0)
    path, i_next, broken = columns._walk(cand, nxt[cand].astype(np.intp), 100, 2)
    assert (cand[path].tolist(), i_next, broken) == _walk_reference(nxt, 100, 2) == ([0, 5], 10, False)


def test_walk_equals_the_record_by_record_walk() -> None:
    """columns._walk (pointer doubling) = following nxt one record at a time, on random chains
    (seeded) with breaks, decoy offsets, exits past the window and small limits."""
    rng = np.random.default_rng(27)
    for trial in range(300):
        m = int(rng.integers(1, 400))
        nxt = np.full(m, -1, dtype=np.int32)
        decoys = rng.random(m) < 0.3  # offsets with a frame off the chain
        nxt[decoys] = (np.flatnonzero(decoys) + rng.integers(1, 40, int(decoys.sum()))).astype(np.int32)
        i = 0
        while i < m and rng.random() > 0.01:  # the chain, with a break now and then
            nxt[i] = i + int(rng.integers(1, 30))
            i = int(nxt[i])
        limit = int(rng.integers(1, 50)) if trial % 3 == 0 else 10**6
        cand = np.flatnonzero(nxt >= 0)
        path, i_next, broken = columns._walk(cand, nxt[cand].astype(np.intp), m, limit)
        ref = _walk_reference(nxt, m, limit)
        assert (cand[path].tolist(), i_next, broken) == ref, trial
