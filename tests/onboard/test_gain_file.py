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
    CHECKSUM_KEY,
    META_KEY,
    SCHEMA_VERSION,
    GainFile,
    arrays_sha256,
    graded_lex_multi_indices,
    hermite_norms,
    meta_checksum,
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
             drop: str | None = None, resum: bool = False) -> None:
    """Re-save an archive with some members changed (to build bad files on purpose).
    ``resum``: also recompute both checksums (an attacker who knows the format), so that the
    checks behind them are reached."""
    with np.load(src, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    doc = json.loads(members[META_KEY].tobytes().decode())
    doc.update(meta or {})
    members.update(arrays or {})
    if resum:
        doc["arrays_sha256"] = arrays_sha256({k: v for k, v in members.items() if k in ARRAY_NAMES})
    members[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    if resum:
        members[CHECKSUM_KEY] = np.frombuffer(
            meta_checksum(members[META_KEY].tobytes()).encode(), dtype=np.uint8)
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
    members[CHECKSUM_KEY] = np.frombuffer(meta_checksum(members[META_KEY].tobytes()).encode(),
                                          dtype=np.uint8)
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


# ---------------------------------------------------------------- issue #17 item 5: trusted gain files
def _members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.mark.parametrize("edit", [{"rate_hz": 10.0}, {"trim_airspeed_mps": 12.0},
                                  {"airframe_sha256": "0" * 64}])
def test_metadata_edit_alone_gives_bad_checksum(tmp_path: Path, written: tuple[Path, GainFile],
                                                edit: dict) -> None:
    """Attack (issue #17): editing only meta_json kept "checksum OK" (rate 50 -> 10 Hz, trim
    airspeed 12 m/s, another airframe hash). Schema 2's checksum covers the metadata bytes."""
    path, _ = written
    bad = tmp_path / "edited.npz"
    _rewrite(path, bad, meta=edit)
    _assert_one_line_error(bad, "bad checksum")


def _phi_scaled(tmp_path: Path, gain: GainFile, factor: float) -> Path:
    import dataclasses

    bad = tmp_path / f"phi_x{factor:g}.npz"
    write_gain_file(bad, dataclasses.replace(gain, Phi=gain.Phi * factor))
    return bad


@pytest.mark.parametrize("factor", [1.03, 1.5])
def test_unstable_phi_refused(tmp_path: Path, factor: float) -> None:
    """Attack: Phi x 1.03 written with write_gain_file was read and ran (rows up to 1.9e42
    m/s); x 1.5 gave exit 1. synthetic_gain scales Phi to spectral radius 0.994 (the shipped
    gPC gain's, 0.99389), so x factor gives 0.994 factor (1.024, 1.491): eigenvalues scale
    with the matrix."""
    gain = synthetic_gain(np.random.default_rng(1234), n_xi=2, order=2, block_size=6,
                          spectral_radius=0.994)
    bad = _phi_scaled(tmp_path, gain, factor)
    err = _assert_one_line_error(bad, "Phi is unstable")
    assert f"spectral radius {0.994 * factor:.4f}" in str(err)
    read_gain_file(_phi_scaled(tmp_path, gain, 1.0))  # x 1: radius 0.994, readable


def test_stability_bound_by_squaring_matches_eigvals() -> None:
    """The large-n path (Gelfand bounds by repeated squaring) decides as eigvals does."""
    from onboard import gain_format as gf

    rng = np.random.default_rng(3)
    a = rng.standard_normal((40, 40))
    a *= 1.0 / max(abs(np.linalg.eigvals(a)))  # spectral radius 1 exactly (closed form)
    old = gf._EIGVALS_MAX_N
    try:
        gf._EIGVALS_MAX_N = 10
        assert gf._stability_problem(a * 0.98) is None
        assert "unstable" in (gf._stability_problem(a * 1.05) or "")
    finally:
        gf._EIGVALS_MAX_N = old


def _npy_header_member(shape: tuple[int, ...]) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_2_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_huge_npy_header_refused_before_allocation(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    """Attack: an .npy header declaring 8 TB gave MemoryError. Phi declared (10**6, 10**6)
    <f8 = 8e12 bytes (the attack's own arithmetic) while the member holds a few bytes."""
    import zipfile

    path, _ = written
    bad = tmp_path / "huge.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "Phi.npy":
                data = _npy_header_member((10**6, 10**6)) + b"\0" * 64
            dst.writestr(info.filename, data)
    _assert_one_line_error(bad, "header declares shape (1000000, 1000000)")


def test_zip_bomb_refused_from_the_directory(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    """Attack: a 2 MB zip bomb took 15 s and 4.2 GB before "bad checksum". Here a 64 MB
    member of zeros (deflates to ~64 kB) with a 16 MB cap: refused from the zip directory."""
    import zipfile

    path, _ = written
    bad = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != "Phi.npy":
                dst.writestr(info.filename, src.read(info))
        with dst.open("Phi.npy", "w", force_zip64=True) as fh:
            fh.write(_npy_header_member((4096, 2048)))
            chunk = b"\0" * (1 << 20)
            for _ in range(64):
                fh.write(chunk)
    _assert_one_line_error(bad, "too large", max_bytes=16_000_000)


def test_deeply_nested_metadata_refused(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    """Attack: deeply nested metadata gave RecursionError. 100 000 nested lists in 'extra'."""
    path, _ = written
    members = _members(path)
    text = members[META_KEY].tobytes().decode()
    text = text[:-1] + ', "zz": ' + "[" * 100_000 + "]" * 100_000 + "}"
    members[META_KEY] = np.frombuffer(text.encode(), dtype=np.uint8)
    members[CHECKSUM_KEY] = np.frombuffer(meta_checksum(text.encode()).encode(), dtype=np.uint8)
    bad = tmp_path / "deep.npz"
    with bad.open("wb") as fh:
        np.savez_compressed(fh, **members)
    _assert_one_line_error(bad, "nests deeper than")


@pytest.mark.parametrize(("edit", "fragment"), [
    ({"actuator_mapping": {}}, "actuator_mapping"),
    ({"actuator_mapping": {"throttle": [4]}}, "actuator_mapping 'aileron'"),
    ({"rate_hz": "50"}, "'rate_hz' must be a finite number"),
    ({"block_size": 6.5}, "'block_size' must be an integer"),
    ({"state_names": ["a", 3]}, "'state_names' must be a list of strings"),
    ({"input_names": ["u0"]}, "Gamma_u must have shape"),
    ({"measurement_names": []}, "Gamma_y must have shape"),
])
def test_malformed_metadata_refused(tmp_path: Path, written: tuple[Path, GainFile], edit: dict,
                                    fragment: str) -> None:
    """Attack: an empty actuator map gave KeyError (exit 1) at the first step. Re-checksummed,
    so only the type/shape checks can see these."""
    path, _ = written
    bad = tmp_path / "meta.npz"
    _rewrite(path, bad, meta=edit, resum=True)
    _assert_one_line_error(bad, fragment)


def test_nonfinite_array_refused(tmp_path: Path, written: tuple[Path, GainFile]) -> None:
    path, wrote = written
    phi = wrote.Phi.copy()
    phi[0, 0] = np.nan
    bad = tmp_path / "nan.npz"
    _rewrite(path, bad, arrays={"Phi": phi}, resum=True)
    _assert_one_line_error(bad, "non-finite")


def test_version_1_file_is_read_with_a_warning(tmp_path: Path, written: tuple[Path, GainFile],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Readers keep reading schema 1 (no checksum member), with one warning line."""
    path, wrote = written
    members = _members(path)
    del members[CHECKSUM_KEY]
    doc = json.loads(members[META_KEY].tobytes().decode())
    doc["schema_version"] = 1
    members[META_KEY] = np.frombuffer(json.dumps(doc, sort_keys=True).encode(), dtype=np.uint8)
    v1 = tmp_path / "v1.npz"
    with v1.open("wb") as fh:
        np.savez_compressed(fh, **members)
    got = read_gain_file(v1)
    assert np.array_equal(got.Phi, wrote.Phi) and got.meta.schema_version == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "schema version 1" in err[0] and "not the metadata" in err[0]
    _assert_one_line_error(v1, "schema version 1 cannot be signed", key=b"k" * 32)


def test_signature(tmp_path: Path, gain: GainFile) -> None:
    """HMAC-SHA-256 over the checksum (hmac module: the closed form is hmac.new)."""
    import hashlib
    import hmac

    from onboard.gain_file import SIGNATURE_KEY

    key, other = bytes(range(32)), b"\xff" * 32
    signed, plain = tmp_path / "signed.npz", tmp_path / "plain.npz"
    write_gain_file(signed, gain, sign_key=key)
    write_gain_file(plain, gain)
    m = _members(signed)
    assert m[SIGNATURE_KEY].tobytes().decode() == hmac.new(
        key, m[CHECKSUM_KEY].tobytes(), hashlib.sha256).hexdigest()
    read_gain_file(signed, key=key)
    read_gain_file(signed)  # no key asked: a signature is not required
    _assert_one_line_error(signed, "bad signature", key=other)
    _assert_one_line_error(plain, "not signed", key=key)


def test_gain_key_formats(tmp_path: Path) -> None:
    from onboard.errors import ConfigError
    from onboard.gain_file import load_gain_key

    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    hx = tmp_path / "hex.key"
    hx.write_text(bytes(range(32)).hex() + "\n")
    assert load_gain_key(str(raw)) == load_gain_key(str(hx)) == bytes(range(32))
    assert load_gain_key(bytes(range(32)).hex()) == bytes(range(32))
    (tmp_path / "short.key").write_bytes(b"x" * 31)
    with pytest.raises(ConfigError, match="32 raw bytes"):
        load_gain_key(str(tmp_path / "short.key"))
