"""Gain file: round trip and every bad-file case gives a one-line GainFileError.

Expected values come from the file-format definition in onboard/gain_file.py (the gain
written is the gain read back, bit for bit) and from closed forms (GLO order, Table 1;
N_p, Eq. (33); Hermite norms Π j_k!).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from onboard.errors import GainFileError
from onboard.gain_file import (
    ARRAY_NAMES,
    META_KEY,
    SCHEMA_VERSION,
    GainFile,
    arrays_sha256,
    graded_lex_multi_indices,
    hermite_norms,
    read_gain_file,
    synthetic_gain,
    write_gain_file,
)


@pytest.fixture
def gain() -> GainFile:
    return synthetic_gain(np.random.default_rng(1234), n_xi=2, order=2, block_size=6)


@pytest.fixture
def written(tmp_path: Path, gain: GainFile) -> tuple[Path, GainFile]:
    path = tmp_path / "gain.npz"
    return path, write_gain_file(path, gain)


def _rewrite(src: Path, dst: Path, *, arrays: dict | None = None, meta: dict | None = None,
             drop: str | None = None) -> None:
    """Re-save an archive with some members changed (to build bad files on purpose)."""
    with np.load(src, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    doc = json.loads(members[META_KEY].tobytes().decode())
    doc.update(meta or {})
    members[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    members.update(arrays or {})
    if drop:
        members.pop(drop)
    with dst.open("wb") as fh:
        np.savez_compressed(fh, **members)


def _assert_one_line_error(path: Path, fragment: str, **kw: object) -> GainFileError:
    with pytest.raises(GainFileError) as info:
        read_gain_file(path, **kw)  # type: ignore[arg-type]
    msg = str(info.value)
    assert "\n" not in msg
    assert str(path) in msg, msg
    assert fragment in msg, msg
    return info.value


def test_round_trip_is_exact(written: tuple[Path, GainFile]) -> None:
    path, wrote = written
    got = read_gain_file(path, expect_airframe_sha256=wrote.meta.airframe_sha256,
                         expect_rate_hz=50.0)
    for name in ARRAY_NAMES:
        a, b = getattr(got, name), getattr(wrote, name)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b), name
    assert got.meta == wrote.meta
    assert got.extra == wrote.extra
    assert got.meta.schema_version == SCHEMA_VERSION
    assert got.meta.arrays_sha256 == arrays_sha256(got.arrays())
    assert got.meta.created_utc.endswith("Z")
    assert not got.Phi.flags.writeable  # frozen all the way down


def test_extra_metadata_round_trips(tmp_path: Path, gain: GainFile) -> None:
    import dataclasses

    g = dataclasses.replace(gain, extra={"note": "δ test", "q": [1e-3, 2.5]})
    path = tmp_path / "g.npz"
    write_gain_file(path, g)
    assert read_gain_file(path).extra == {"note": "δ test", "q": [1e-3, 2.5]}


def test_nominal_gain_is_the_same_schema(tmp_path: Path) -> None:
    g = synthetic_gain(np.random.default_rng(5), n_xi=0, block_size=6)
    path = tmp_path / "nominal.npz"
    write_gain_file(path, g)
    got = read_gain_file(path)
    assert got.is_nominal and got.n_p == 1 and got.multi_indices.shape == (1, 0)
    assert not synthetic_gain(np.random.default_rng(5), n_xi=1, order=1).is_nominal


def test_glo_order_and_norms_closed_form() -> None:
    # Table 1 (its row 11 prints (2,1,1), degree 4: a typo; GLO gives (2,1,0)).
    mi = graded_lex_multi_indices(3, 2).tolist()
    assert mi == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [1, 1, 0],
                  [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2]]
    for n_xi, p in [(1, 3), (2, 2), (3, 2), (5, 2), (4, 3)]:  # Eq. (33)
        assert graded_lex_multi_indices(n_xi, p).shape[0] == math.comb(n_xi + p, p)
    assert hermite_norms(np.array([[0, 0], [2, 1], [0, 3]])).tolist() == [1.0, 2.0, 6.0]


def test_missing_file(tmp_path: Path) -> None:
    _assert_one_line_error(tmp_path / "nope.npz", "not found")


def test_not_a_zip(tmp_path: Path) -> None:
    path = tmp_path / "text.npz"
    path.write_text("time_s,valid\n0.0,1\n")
    _assert_one_line_error(path, "not a .npz (zip) archive")


def test_truncated_file(written: tuple[Path, GainFile]) -> None:
    path, _ = written
    data = path.read_bytes()
    for keep in (len(data) // 2, len(data) - 10, 100):
        path.write_bytes(data[:keep])
        _assert_one_line_error(path, "truncated or corrupt zip archive")


def test_flipped_byte_in_raw_file_is_caught(written: tuple[Path, GainFile]) -> None:
    # A flipped byte inside the compressed stream is caught by zip's CRC or zlib before
    # our checksum: still a GainFileError naming the file.
    path, _ = written
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(GainFileError) as info:
        read_gain_file(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_flipped_byte_in_array_gives_bad_checksum(tmp_path: Path,
                                                  written: tuple[Path, GainFile]) -> None:
    # One byte of Phi's data flipped, archive re-saved with the original metadata (so the
    # zip itself is valid): only the SHA-256 over the arrays can see it.
    path, wrote = written
    raw = bytearray(wrote.Phi.tobytes())
    raw[17] ^= 0x01
    phi = np.frombuffer(bytes(raw), dtype="<f8").reshape(wrote.Phi.shape)
    bad = tmp_path / "bad.npz"
    _rewrite(path, bad, arrays={"Phi": phi})
    _assert_one_line_error(bad, "bad checksum")


def test_missing_array(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    path, _ = written
    bad = tmp_path / "missing.npz"
    _rewrite(path, bad, drop="Gamma_y")
    _assert_one_line_error(bad, "missing array 'Gamma_y'")


def test_unknown_schema_version(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    path, _ = written
    bad = tmp_path / "future.npz"
    _rewrite(path, bad, meta={"schema_version": 999})
    _assert_one_line_error(bad, "unknown schema_version 999")


def test_missing_metadata_key(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    path, _ = written
    bad = tmp_path / "nokey.npz"
    with np.load(path, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    doc = json.loads(members[META_KEY].tobytes().decode())
    del doc["rate_hz"]
    members[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    with bad.open("wb") as fh:
        np.savez_compressed(fh, **members)
    _assert_one_line_error(bad, "metadata lacks key 'rate_hz'")


def test_airframe_mismatch(written: tuple[Path, GainFile]) -> None:
    path, _ = written
    _assert_one_line_error(path, "airframe mismatch", expect_airframe_sha256="0" * 64)


def test_rate_mismatch(written: tuple[Path, GainFile]) -> None:
    path, _ = written
    _assert_one_line_error(path, "rate mismatch", expect_rate_hz=100.0)


def test_inconsistent_shapes_refused(gain: GainFile) -> None:
    import dataclasses

    with pytest.raises(GainFileError, match="Z_map"):
        dataclasses.replace(gain, Z_map=gain.Z_map[:-1])
    with pytest.raises(GainFileError, match="block_size"):
        dataclasses.replace(gain, meta=dataclasses.replace(gain.meta, block_size=5))


def test_numpy_values_in_extra_become_json(tmp_path: Path, gain: GainFile) -> None:
    import dataclasses

    g = dataclasses.replace(gain, extra={"n": np.int64(3), "v": np.array([1.0, 2.0])})
    write_gain_file(tmp_path / "g.npz", g)
    assert read_gain_file(tmp_path / "g.npz").extra == {"n": 3, "v": [1.0, 2.0]}
    bad = dataclasses.replace(gain, extra={"x": float("inf")})
    with pytest.raises(GainFileError, match="not JSON-serializable"):
        write_gain_file(tmp_path / "h.npz", bad)
    assert not (tmp_path / "h.npz").exists()
