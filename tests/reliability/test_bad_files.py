"""Bad files through the command line (issue #7 item 3): each kind gives one line on stderr
(`python -m onboard: error: ...`, no traceback) and the exit status documented in
`python -m onboard --help` (onboard/cli.py EXIT_STATUSES): 3 for a gain file that cannot be
used, 4 for a log that cannot be read; a log that is partly good (truncated) or has no
fixed-wing flight is replayed (exit 0) with a warning, and its rows say why they are invalid.

Unit-level gain-file checks (every way the archive can be corrupt) are in
tests/onboard/test_gain_file.py, the missing / empty / random-bytes log cases in
tests/onboard/test_cli.py; these tests cover the remaining kinds end to end, including the
`run` command (a bad gain must stop it before it opens the link).
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.gain_file import META_KEY, synthetic_gain, write_gain_file

REPO = Path(__file__).resolve().parents[2]
NOMINAL = REPO / "onboard" / "data" / "mtd_nominal.npz"
AIRFRAME = REPO / "offline_synth" / "data" / "mtd.toml"


def onboard(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "onboard", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def one_line_error(r: subprocess.CompletedProcess[str]) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("python -m onboard: error:"), lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-s sitl flight (nonlinear MTD, light turbulence)."""
    from sitl.scenario import FlightConfig, fly

    path = tmp_path_factory.mktemp("bad") / "flight.tlog"
    fly(FlightConfig(scenario="passes", seed=4, duration_s=6.0, turbulence="light", tlog_path=str(path)))
    return path


def _rewrite_gain(dst: Path, *, meta: dict[str, object] | None = None, flip_phi: bool = False) -> Path:
    with np.load(NOMINAL, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    doc = json.loads(members[META_KEY].tobytes().decode())
    doc.update(meta or {})
    members[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    if flip_phi:
        phi = members["Phi"].copy()
        phi.flat[3] = np.nextafter(phi.flat[3], np.inf)  # one ulp: only the checksum sees it
        members["Phi"] = phi
    with dst.open("wb") as fh:
        np.savez_compressed(fh, **members)
    return dst


# ---------------------------------------------------------------------------- gain files (exit 3)
def test_help_documents_every_exit_status() -> None:
    r = onboard("--help")
    assert r.returncode == 0
    for status in ("0 ", "1 ", "2 ", "3 ", "4 ", "5 ", "6 "):
        assert f"\n  {status}" in r.stdout
    assert "airframe" in r.stdout and "1..200 Hz" in r.stdout


def test_truncated_gain_file_exit_3(tmp_path: Path, tlog: Path) -> None:
    bad = tmp_path / "cut.npz"
    bad.write_bytes(NOMINAL.read_bytes()[: NOMINAL.stat().st_size // 2])
    r = onboard("replay", str(tlog), "--gain", str(bad), "--out", str(tmp_path / "o.csv"))
    assert r.returncode == 3
    assert "cut.npz" in one_line_error(r) and "truncated or corrupt" in r.stderr
    assert not (tmp_path / "o.csv").exists()


def test_gain_with_wrong_checksum_exit_3(tmp_path: Path, tlog: Path) -> None:
    bad = _rewrite_gain(tmp_path / "sum.npz", flip_phi=True)
    r = onboard("replay", str(tlog), "--gain", str(bad))
    assert r.returncode == 3 and "bad checksum" in one_line_error(r)


def test_gain_with_unknown_schema_version_exit_3(tmp_path: Path, tlog: Path) -> None:
    bad = _rewrite_gain(tmp_path / "future.npz", meta={"schema_version": 99})
    r = onboard("replay", str(tlog), "--gain", str(bad))
    assert r.returncode == 3 and "unknown schema_version 99" in one_line_error(r)


def test_gain_for_another_airframe_exit_3(tmp_path: Path, tlog: Path) -> None:
    """--airframe names the vehicle's airframe file; the shipped gain records the SHA-256 of
    offline_synth/data/mtd.toml. The same file passes; one edited line does not."""
    ok = onboard("replay", str(tlog), "--gain", str(NOMINAL), "--airframe", str(AIRFRAME),
                 "--out", str(tmp_path / "ok.csv"))
    assert ok.returncode == 0, ok.stderr
    other = tmp_path / "other.toml"
    other.write_text(AIRFRAME.read_text().replace("MTD", "MTD-b", 1))
    r = onboard("replay", str(tlog), "--gain", str(NOMINAL), "--airframe", str(other))
    assert r.returncode == 3 and "airframe mismatch" in one_line_error(r)


def test_unreadable_airframe_file_is_a_usage_error_exit_2(tmp_path: Path, tlog: Path) -> None:
    r = onboard("replay", str(tlog), "--gain", str(NOMINAL), "--airframe", str(tmp_path / "none.toml"))
    assert r.returncode == 2 and "none.toml" in one_line_error(r)


@pytest.mark.parametrize("rate_hz", [500.0, 0.5])
def test_gain_at_a_rate_the_runtime_cannot_serve_exit_3(tmp_path: Path, tlog: Path, rate_hz: float) -> None:
    """A well-formed gain discretized at 500 Hz (above the 200 Hz the runtime serves) or 0.5 Hz."""
    bad = tmp_path / "fast.npz"
    write_gain_file(bad, synthetic_gain(np.random.default_rng(1), n_xi=0, rate_hz=rate_hz))
    r = onboard("replay", str(tlog), "--gain", str(bad))
    assert r.returncode == 3 and f"steps at {rate_hz:g} Hz" in one_line_error(r)


@pytest.mark.network
def test_run_with_a_bad_gain_stops_before_the_link_exit_3(tmp_path: Path) -> None:
    bad = _rewrite_gain(tmp_path / "future.npz", meta={"schema_version": 99})
    r = onboard("run", "--connect", "udpin:127.0.0.1:0", "--gain", str(bad), "--duration", "5")
    assert r.returncode == 3 and "unknown schema_version" in one_line_error(r)
    assert "listening" not in r.stderr


# ---------------------------------------------------------------------------- logs
def test_empty_log_exit_4(tmp_path: Path) -> None:
    for name in ("empty.tlog", "empty.ulg"):
        p = tmp_path / name
        p.write_bytes(b"")
        r = onboard("replay", str(p), "--gain", str(NOMINAL))
        assert r.returncode == 4 and "empty file" in one_line_error(r), name


def test_not_a_log_exit_4(tmp_path: Path) -> None:
    """A text file, a PNG header and a zip (a gain file given as the log)."""
    cases = {"notes.tlog": b"flight notes\n" * 50, "image.tlog": b"\x89PNG\r\n\x1a\n" + bytes(500),
             "gain.ulg": NOMINAL.read_bytes()}  # fmt: skip
    for name, content in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        r = onboard("replay", str(p), "--gain", str(NOMINAL))
        assert r.returncode == 4, (name, r.stderr)
        assert name in one_line_error(r)


def test_tlog_cut_in_its_header_exit_4(tmp_path: Path, tlog: Path) -> None:
    """Cut inside the first record (timestamp + a few bytes): no frame at all."""
    p = tmp_path / "cut.tlog"
    p.write_bytes(tlog.read_bytes()[:12])
    r = onboard("replay", str(p), "--gain", str(NOMINAL))
    assert r.returncode == 4 and "not a MAVLink telemetry log" in one_line_error(r)


def test_truncated_tlog_is_replayed_with_a_warning(tmp_path: Path, tlog: Path) -> None:
    """Cut in the middle of a record: every complete record before the cut is replayed
    (rows = steps), exit 0, and a warning says the log is truncated."""
    data = tlog.read_bytes()
    p = tmp_path / "half.tlog"
    p.write_bytes(data[: len(data) // 2 + 7])
    out, summ = tmp_path / "half.csv", tmp_path / "s.json"
    r = onboard("replay", str(p), "--gain", str(NOMINAL), "--out", str(out), "--summary-json", str(summ))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "is truncated" in r.stderr
    s = json.loads(summ.read_text())
    rows = out.read_text().splitlines()[1:]
    assert len(rows) == s["rows_written"] == s["estimator"]["steps"] > 0
    assert s["source"]["decoder"]["tlog_truncated_tail"] + s["source"]["decoder"]["truncated"] >= 1


def test_truncated_ulog_is_replayed_with_a_warning(real_data_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyulog")
    src = real_data_dir / "px4_quad_flight_esc_status_log.ulg"
    if not src.exists():
        pytest.skip("px4_quad_flight_esc_status_log.ulg absent")
    p = tmp_path / "half.ulg"
    p.write_bytes(src.read_bytes()[:300_000])
    r = onboard("replay", str(p), "--gain", str(NOMINAL), "--out", str(tmp_path / "u.csv"))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "is truncated" in r.stderr


def _retyped_tlog(src: Path, dst: Path, mav_type: int) -> Path:
    """The same tlog with every HEARTBEAT's MAV_TYPE changed (re-encoded with its sequence
    number): a multicopter flying the same data."""
    data = src.read_bytes()
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    i = 0
    while i + 8 < len(data):
        ts = data[i : i + 8]
        n = data[i + 9] + (12 if data[i + 8] == 0xFD else 8)
        frame = data[i + 8 : i + 8 + n]
        i += 8 + n
        msg = parser.parse_char(frame)
        if msg is not None and msg.get_type() == "HEARTBEAT":
            m = mav.MAVLink_heartbeat_message(mav_type, msg.autopilot, msg.base_mode, msg.custom_mode,
                                              msg.system_status, msg.mavlink_version)  # fmt: skip
            tx.seq = msg.get_seq()
            frame = m.pack(tx)
        out += ts + frame
    dst.write_bytes(bytes(out))
    return dst


def test_log_without_a_fixed_wing_flight_warns_and_every_row_says_why(tmp_path: Path, tlog: Path) -> None:
    """The sitl flight relabelled a quadrotor (MAV_TYPE 2): exit 0, a warning 'no usable
    fixed-wing flight', every row invalid with 'vehicle is not in fixed-wing flight'."""
    p = _retyped_tlog(tlog, tmp_path / "quad.tlog", 2)
    assert struct.unpack(">Q", p.read_bytes()[:8]) == struct.unpack(">Q", tlog.read_bytes()[:8])
    out = tmp_path / "q.csv"
    r = onboard("replay", str(p), "--gain", str(NOMINAL), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "no usable fixed-wing flight" in r.stderr
    rows = [ln.split(",") for ln in out.read_text().splitlines()[1:]]
    assert rows and all(x[1] == "0" for x in rows)
    assert sum(x[8].startswith("vehicle is not in fixed-wing flight") for x in rows) >= len(rows) - 1


# ------------------------------------------------------- issue #17 item 5: trusted gain files (exit 3)
def _gain_members(src: Path = NOMINAL) -> dict[str, np.ndarray]:
    with np.load(src, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _save(dst: Path, members: dict[str, np.ndarray]) -> Path:
    with dst.open("wb") as fh:
        np.savez_compressed(fh, **members)
    return dst


def _resummed(dst: Path, edit: dict[str, object]) -> Path:
    """The shipped nominal gain with a metadata edit and both checksums recomputed (an
    attacker who knows the format but not a signing key)."""
    from onboard.gain_file import CHECKSUM_KEY, meta_checksum

    m = _gain_members()
    doc = json.loads(m[META_KEY].tobytes().decode())
    doc.update(edit)
    m[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    m[CHECKSUM_KEY] = np.frombuffer(meta_checksum(m[META_KEY].tobytes()).encode(), dtype=np.uint8)
    return _save(dst, m)


def test_metadata_edit_exit_3(tmp_path: Path, tlog: Path) -> None:
    """Attack: rate 50 -> 10 Hz in meta_json only gave exit 0 and valid rows 14.2 m/s wrong."""
    bad = _rewrite_gain(tmp_path / "rate.npz", meta={"rate_hz": 10.0})
    r = onboard("replay", str(tlog), "--gain", str(bad), "--out", str(tmp_path / "o.csv"))
    assert r.returncode == 3 and "bad checksum" in one_line_error(r)
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("factor", [1.03, 1.5])
def test_unstable_phi_exit_3(tmp_path: Path, tlog: Path, factor: float) -> None:
    """Attack: Phi x 1.03 written with write_gain_file gave exit 0 and rows up to 1.9e42 m/s;
    x 1.5 exit 1. The shipped nominal gain's spectral radius is 0.99378 (numpy eigvals), so
    x factor gives 0.99378 factor: 1.0236, 1.4907."""
    import dataclasses

    from onboard.gain_file import read_gain_file

    g = read_gain_file(NOMINAL)
    rho = float(max(abs(np.linalg.eigvals(g.Phi))))
    bad = tmp_path / "unstable.npz"
    write_gain_file(bad, dataclasses.replace(g, Phi=g.Phi * factor))
    r = onboard("replay", str(tlog), "--gain", str(bad), "--out", str(tmp_path / "o.csv"))
    line = one_line_error(r)
    assert r.returncode == 3 and "Phi is unstable" in line and f"{rho * factor:.4f}" in line


def test_huge_npy_header_exit_3(tmp_path: Path, tlog: Path) -> None:
    """Attack: an .npy header declaring 8 TB ((10**6, 10**6) <f8) gave MemoryError, exit 1."""
    import io
    import zipfile

    bad = tmp_path / "huge.npz"
    hdr = io.BytesIO()
    np.lib.format.write_array_header_2_0(hdr, {"descr": "<f8", "fortran_order": False,
                                               "shape": (10**6, 10**6)})
    with zipfile.ZipFile(NOMINAL) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = hdr.getvalue() if info.filename == "Phi.npy" else src.read(info)
            dst.writestr(info.filename, data)
    r = onboard("replay", str(tlog), "--gain", str(bad))
    assert r.returncode == 3 and "header declares shape (1000000, 1000000)" in one_line_error(r)


def test_nested_metadata_and_empty_actuator_map_exit_3(tmp_path: Path, tlog: Path) -> None:
    """Attacks: deeply nested metadata gave RecursionError, an empty actuator map KeyError."""
    deep = _resummed(tmp_path / "deep.npz", {"extra": json.loads("[" * 900 + "]" * 900)})
    r = onboard("replay", str(tlog), "--gain", str(deep))
    assert r.returncode == 3 and "nests deeper than" in one_line_error(r)
    empty = _resummed(tmp_path / "empty.npz", {"actuator_mapping": {}})
    r = onboard("replay", str(tlog), "--gain", str(empty))
    assert r.returncode == 3 and "actuator_mapping" in one_line_error(r)


def test_gain_max_mb_exit_3(tmp_path: Path, tlog: Path) -> None:
    """The cap is read from the zip directory: the nominal gain is ~13 kB uncompressed."""
    r = onboard("replay", str(tlog), "--gain", str(NOMINAL), "--gain-max-mb", "0.001")
    assert r.returncode == 3 and "too large" in one_line_error(r)


def test_gain_key_refuses_unsigned_and_accepts_signed(tmp_path: Path, tlog: Path) -> None:
    from onboard.gain_file import read_gain_file

    key = tmp_path / "gain.key"
    key.write_bytes(bytes(range(32)))
    r = onboard("replay", str(tlog), "--gain", str(NOMINAL), "--gain-key", str(key))
    assert r.returncode == 3 and "not signed" in one_line_error(r)
    signed = tmp_path / "signed.npz"
    write_gain_file(signed, read_gain_file(NOMINAL), sign_key=bytes(range(32)))
    ok = onboard("replay", str(tlog), "--gain", str(signed), "--gain-key", str(key),
                 "--out", str(tmp_path / "ok.csv"))
    assert ok.returncode == 0, ok.stderr
    other = tmp_path / "other.key"
    other.write_text("ab" * 32)
    r = onboard("replay", str(tlog), "--gain", str(signed), "--gain-key", str(other))
    assert r.returncode == 3 and "bad signature" in one_line_error(r)
    (tmp_path / "short.key").write_bytes(b"x")
    r = onboard("replay", str(tlog), "--gain", str(signed), "--gain-key", str(tmp_path / "short.key"))
    assert r.returncode == 2 and "32 raw bytes" in one_line_error(r)
