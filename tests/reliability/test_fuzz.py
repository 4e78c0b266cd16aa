"""Fuzzing of the sans-I/O MAVLink decoder and of the tlog / ULog readers (issue #7 item 1): the
bounded CI sample; bench/fuzz.py runs >= 100 000 inputs of the same generators
(tests/reliability/fuzzlib.py).

Properties (the decoder's and readers' documented contracts, onboard/mavlink/decode.py and
onboard/sources/*.py): no exception escapes (the readers may raise only their one-line
LogError), no input takes longer than its time bound (a SIGALRM timer), nothing is left
pending after close, every byte fed is counted, no record carries a NaN/inf or absurd value,
and each kind of bad input is counted under its own counter (e.g. a wrong CRC as ``bad_crc``,
an unknown message id as ``unknown_msgid``, a signed frame without the key as
``signed_no_key``, with a wrong key as ``bad_signature``, NaN/absurd fields as ``nan_field``).
Tests of single cases (one bad CRC, one truncated frame, bit flips in a short stream) are in
tests/onboard/test_decode.py and test_sources.py and are not repeated here.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mavlink.decode import Decoder
from tests.reliability.fuzzlib import (
    DECODER_KINDS,
    FILE_MUTATIONS,
    FramePool,
    Tally,
    decoder_input,
    mutate,
    pack,
    record_problem,
    run_decoder,
    run_tlog,
    run_ulog,
)

# The counter each kind of bad input must show up under (onboard/mavlink/decode.py docstring).
EXPECTED_COUNTER = {
    "bad_crc": "bad_crc",
    "unknown_id": "unknown_msgid",
    "signed_no_key": "signed_no_key",
    "signed_wrong_key": "bad_signature",
    "absurd_values": "nan_field",
    "truncated": "truncated",
    "overlong": "bad_crc",
    "random": "junk_bytes",
    "mixed": "junk_bytes",
}


@pytest.fixture(scope="module")
def pool() -> FramePool:
    return FramePool(np.random.default_rng(7), n=600)


@pytest.fixture(scope="module")
def sitl_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sitl.scenario import FlightConfig, fly

    path = tmp_path_factory.mktemp("fuzz") / "sitl.tlog"
    fly(FlightConfig(scenario="passes", seed=11, duration_s=4.0, turbulence="light", tlog_path=str(path)))
    return path


def _assert_clean(t: Tally) -> None:
    assert t.escaped == 0 and t.hangs == 0 and t.bad_records == 0, t.examples


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(DECODER_KINDS), seed=st.integers(0, 2**32 - 1), split=st.integers(1, 600))
def test_decoder_inputs_of_every_kind(pool: FramePool, kind: str, seed: int, split: int) -> None:
    rng = np.random.default_rng(seed)
    data, dec = decoder_input(kind, rng, pool)
    o = run_decoder(data, dec, split)
    assert o.escaped is None and not o.hang and o.bad_record is None, (kind, o)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=1500), split=st.integers(1, 300))
def test_decoder_arbitrary_bytes(data: bytes, split: int) -> None:
    o = run_decoder(data, Decoder(), split)
    assert o.escaped is None and not o.hang and o.bad_record is None, o


_float = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=120, deadline=None)
@given(vals=st.lists(_float, min_size=6, max_size=6), t_ms=st.integers(0, 2**32 - 1))
def test_attitude_with_any_float_fields_is_rejected_or_sane(vals: list[float], t_ms: int) -> None:
    """ATTITUDE with any float32 values (NaN, inf, 3e38, subnormals): either the record comes
    out with every value inside the decoder's limits, or it is counted as nan_field."""
    frame = pack(mav.MAVLink_attitude_message(t_ms, *vals), 0)
    dec = Decoder()
    out = dec.feed(frame) + dec.close()
    if out:
        assert record_problem(out[0].record) is None
    else:
        assert dec.counters["nan_field"] == 1
        assert any(not math.isfinite(v) or abs(v) > 1.5 for v in vals)  # some value was bad


@settings(max_examples=80, deadline=None)
@given(vals=st.lists(_float, min_size=6, max_size=6))
def test_local_position_with_any_float_fields_is_rejected_or_sane(vals: list[float]) -> None:
    frame = pack(mav.MAVLink_local_position_ned_message(1000, *vals), 0)
    dec = Decoder()
    out = dec.feed(frame) + dec.close()
    assert (len(out) == 1 and record_problem(out[0].record) is None) or dec.counters["nan_field"] == 1


def test_every_kind_of_bad_input_is_counted_by_kind(pool: FramePool) -> None:
    """30 inputs of each kind (fixed seed): each kind's own counter goes up in most inputs
    (not all: e.g. a 'bad_crc' input may draw no frame to corrupt), and every input of every
    kind is clean."""
    rng = np.random.default_rng(2024)
    for kind in DECODER_KINDS:
        t = Tally()
        for i in range(30):
            data, dec = decoder_input(kind, rng, pool)
            t.add(run_decoder(data, dec, int(rng.integers(1, 512))), f"{kind}#{i}")
        _assert_clean(t)
        want = EXPECTED_COUNTER.get(kind)
        if want is not None:
            assert t.inputs_rejected_by.get(want, 0) >= 10, (kind, t.inputs_rejected_by)
        if kind == "signed_wrong_key":
            assert t.records == 0  # nothing signed with another key gets through


@pytest.mark.parametrize("mutation", FILE_MUTATIONS)
def test_mutated_sitl_tlog(sitl_tlog: Path, tmp_path: Path, mutation: str) -> None:
    data = sitl_tlog.read_bytes()
    rng = np.random.default_rng(FILE_MUTATIONS.index(mutation))
    t = Tally()
    for i in range(4):
        p = tmp_path / f"m{i}.tlog"
        p.write_bytes(mutate(data, mutation, rng))
        t.add(run_tlog(p), f"{mutation}#{i}")
    _assert_clean(t)


def _real(pattern: str, real_data_dir: Path) -> list[Path]:
    files = sorted(real_data_dir.glob(pattern))
    if not files:
        pytest.skip(f"no {pattern} in {real_data_dir}")
    return files


def test_mutated_windows_of_real_tlogs(real_data_dir: Path, tmp_path: Path) -> None:
    """8..64 kB windows of the real tlogs (so most start mid-record), each mutated."""
    rng = np.random.default_rng(99)
    t = Tally()
    for f in _real("*.tlog", real_data_dir):
        data = f.read_bytes()
        for i, mutation in enumerate(FILE_MUTATIONS):
            w = int(rng.integers(8 << 10, 64 << 10))
            off = int(rng.integers(0, len(data) - w))
            p = tmp_path / f"{f.stem}_{i}.tlog"
            p.write_bytes(mutate(data[off : off + w], mutation, rng))
            t.add(run_tlog(p), f"{f.name}@{off}/{mutation}")
    _assert_clean(t)
    assert t.inputs_rejected_by.get("tlog_resync", 0) + t.log_errors > 0


def test_mutated_real_ulogs(real_data_dir: Path, tmp_path: Path) -> None:
    """The smallest real ULog, truncated, bit-flipped and with a random block: readable
    (counted) or a one-line LogError, never anything else."""
    pytest.importorskip("pyulog")
    f = min(_real("*.ulg", real_data_dir), key=lambda p: p.stat().st_size)
    data = f.read_bytes()
    rng = np.random.default_rng(5)
    t = Tally()
    for mutation in ("truncate", "bitflip", "random_block"):
        p = tmp_path / f"{mutation}.ulg"
        p.write_bytes(mutate(data, mutation, rng))
        t.add(run_ulog(p), f"{f.name}/{mutation}")
    _assert_clean(t)
